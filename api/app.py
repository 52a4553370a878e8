"""The REST API: thin FastAPI routers over service/ (campaigns, results, scenarios, health).

Long-running work follows the usual pattern: `POST /campaigns` answers 202 Accepted with a
`Location`; poll `GET /campaigns/{id}`; results at `/campaigns/{id}/results` (JSON, CSV,
Parquet) and `/campaigns/{id}/plots/collision_rate.png`. Errors are application/problem+json
(RFC 9457) naming the offending field, and the OpenAPI schema (`/openapi.json`) describes every
answer, errors included (a property-based test fuzzes the API against it).

Access: `Authorization: Bearer KEY` with a key of scope read, submit or admin
(`service/keys.py`, `fleetsafe keys ...`): no key or an unknown one -> 401, a key whose scope is
too low -> 403. Submitting and cancelling need submit; the key listing needs admin; reads need
read when FLEETSAFE_READS_NEED_KEY is set. `GET /health` is always open.

Operations: `GET /metrics` (Prometheus text), JSON log lines with campaign and run ids
(`service/logs.py`), request bodies limited to FLEETSAFE_MAX_BODY_BYTES (chunked ones too),
CORS closed unless FLEETSAFE_CORS_ORIGINS names origins, and on SIGTERM running runs get
FLEETSAFE_SHUTDOWN_GRACE_S to finish before they are put back in the queue. No endpoint reads or
serves a file whose path comes from a request.

Run it with `fleetsafe serve` or `uvicorn --factory api.app:create_app`.
"""

from __future__ import annotations

import asyncio
import io
import logging
import sys
import time
from collections.abc import AsyncIterator, Awaitable, Callable, MutableMapping
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import Depends, FastAPI, HTTPException, Query, Request
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.utils import get_openapi
from fastapi.responses import JSONResponse, Response
from fastapi.routing import APIRoute
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel, ConfigDict, Field, create_model
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.campaign import (
    CampaignError,
    CampaignSpec,
    DaskExecutor,
    LocalExecutor,
    describe_errors,
    parse_campaign,
)
from service.keys import KeyRecord, KeysError, KeyStore, allows
from service.logs import configure_logging
from service.metrics import CONTENT_TYPE as METRICS_CONTENT_TYPE
from service.metrics import ServiceMetrics
from service.runner import CampaignRunner, submit_campaign
from service.settings import Settings, SettingsError, load_settings
from service.store import Store, StoreError

PROBLEM = "application/problem+json"
CAMPAIGN_ID = r"^[0-9a-f]{32}$"
"""Campaign ids are 32 lowercase hex digits (anything else is refused with 422)."""
EXIT_BAD_SETTINGS = 2
EXIT_DATA_DIR = 73
"""Exit code when the data directory cannot be used at start (sysexits EX_CANTCREAT)."""

log = logging.getLogger("fleetsafe.api")
MAX_REPORTED_ERRORS = 20
"""Validation errors a 422 answer lists one by one; the rest are counted (``errors_omitted``)."""

Status = Literal["queued", "running", "done", "failed", "cancelled"]


class StartupError(RuntimeError):
    """The service cannot start; the message says why and what to do."""


class SchedulerError(StartupError):
    """No Dask scheduler answers at FLEETSAFE_DASK_ADDRESS (a setting that cannot be used)."""


# ---------------------------------------------------------------------------------- schemas
class ProblemField(BaseModel):
    field: str
    message: str = ""


class Problem(BaseModel):
    """An RFC 9457 problem (application/problem+json)."""

    type: str = "about:blank"
    title: str
    status: int
    detail: str
    errors: list[ProblemField] | None = None
    errors_omitted: int | None = None
    """Errors left out of ``errors`` (it lists the first 20), where there were more."""


def problem(
    status: int,
    title: str,
    detail: str,
    *,
    errors: list[dict[str, str]] | None = None,
    errors_omitted: int = 0,
    headers: dict[str, str] | None = None,
) -> JSONResponse:
    """An RFC 9457 problem response (``errors_omitted``: how many more errors than ``errors``
    lists there were, where there were more)."""
    body: dict[str, Any] = {"type": "about:blank", "title": title, "status": status}
    body["detail"] = detail
    if errors is not None:
        body["errors"] = [
            {"field": e.get("field", ""), "message": e.get("message", "")} for e in errors
        ]
    if errors_omitted:
        body["errors_omitted"] = errors_omitted
    return JSONResponse(body, status_code=status, media_type=PROBLEM, headers=headers)


class Progress(BaseModel):
    queued: int
    running: int
    done: int
    failed: int
    cancelled: int
    total: int


class CampaignPublic(BaseModel):
    id: str
    name: str
    status: Status
    spec: dict[str, Any]
    created_at: str
    updated_at: str
    progress: Progress
    eta_s: float | None = None


class CampaignList(BaseModel):
    items: list[CampaignPublic]
    total: int
    limit: int
    offset: int


class RunPublic(BaseModel):
    id: int
    campaign_id: str
    key: str
    spec: dict[str, Any]
    status: Status
    attempts: int
    error: str | None
    started_at: str | None
    finished_at: str | None
    summary: dict[str, Any] | None


class RunList(BaseModel):
    items: list[RunPublic]
    total: int
    limit: int
    offset: int


class ResultsPublic(BaseModel):
    """Statistics, one row per scenario x variant x mu x penetration (README lists the keys)."""

    campaign: dict[str, Any]
    rows: list[dict[str, Any]]
    columns: dict[str, str]


class ScenarioPublic(BaseModel):
    name: str
    network: str
    description: str


class Health(BaseModel):
    status: Literal["ok"]
    uptime_s: float
    workers: int
    running_runs: int
    dispatch: bool
    dispatch_error: str | None = None
    """While the dispatcher cannot do its work (the store refuses it, say), the error: it keeps
    trying and keeps the results it could not commit yet. Null when it works."""
    versions: dict[str, Any] = {}
    """fleetsafe, SUMO and libsumo versions, commit, dirty, python, assist settings (what this
    service's runs are produced by; `fleetsafe regress --url` records it)."""


class KeyPublic(BaseModel):
    id: str
    name: str
    scope: Literal["read", "submit", "admin"]
    created_at: str
    revoked_at: str | None
    source: Literal["file", "env"]


# ------------------------------------------------------------------------------------ state
class State:
    """What the lifespan builds and the routers use."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        self.store = Store(settings.data_dir)
        self.keys = KeyStore(settings.data_dir, settings.key_list())
        self.metrics = ServiceMetrics(self.store.status_counts)
        self.executor: LocalExecutor | DaskExecutor | None = None
        self.runner: CampaignRunner | None = None
        self.hub: Any = None
        if settings.dispatch:
            n = self.store.requeue_interrupted()
            if n:
                log.warning("re-queued %d run(s) left running by an earlier stop", n)
            from service.telemetry import endpoint_owner

            # This process owns the Zenoh endpoint; its worker processes publish through it.
            self.hub = endpoint_owner()
            self.executor = (
                DaskExecutor(settings.dask_address)
                if settings.dask_address
                else LocalExecutor(settings.workers)
            )
            # Every local worker's run process loads now, so that the first campaign runs warm.
            self.executor.prestart(self.executor.workers)
            self.runner = CampaignRunner(
                store=self.store,
                executor=self.executor,
                max_attempts=settings.max_attempts,
                on_progress=self.hub.progress,
                on_run_end=self.metrics.run_ended,
            )
        self.started = time.monotonic()
        from service.versions import code_versions

        self.versions = code_versions()
        """What this service's runs are produced by (reported by /health)."""

    @property
    def workers(self) -> int:
        return self.executor.workers if self.executor is not None else 0

    def close(self) -> None:
        """Graceful stop: running runs finish within the grace or go back in the queue."""
        if self.runner is not None:
            self.runner.stop(grace_s=self.settings.shutdown_grace_s)
        if self.executor is not None:
            self.executor.shutdown()
        if self.hub is not None:
            self.hub.close()
        self.store.close()
        log.info("service stopped")


def preflight(settings: Settings) -> str | None:
    """Check that the service can start (data directory, store, keys); StartupError if not.

    Creates the store and, with no key configured anywhere, an admin key, which it returns
    (to be shown once).
    """
    try:
        Store(settings.data_dir).close()
        return KeyStore(settings.data_dir, settings.key_list()).ensure_one()
    except StoreError as exc:
        raise StartupError(str(exc)) from None
    except KeysError as exc:
        raise StartupError(str(exc)) from None
    except OSError as exc:
        raise StartupError(
            f"cannot write the API keys in {settings.data_dir} ({exc.strerror or exc}): set "
            "FLEETSAFE_DATA_DIR to a writable folder"
        ) from None


def check_scheduler(settings: Settings) -> None:
    """With dispatch on and FLEETSAFE_DASK_ADDRESS set, that a Dask scheduler answers there;
    SchedulerError saying what to do if not. It waits as long as a Dask client connecting does
    (``distributed.comm.timeouts.connect``, 30 s by default, the dispatcher's own wait), so a
    scheduler started beside the service has time to come up."""
    if not (settings.dispatch and settings.dask_address):
        return
    from distributed import Client

    address = settings.dask_address
    try:
        client = Client(address, set_as_default=False)
    except Exception as exc:  # any failure to connect (timeout, refused, TLS settings, ...)
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise SchedulerError(
            f"no Dask scheduler answers at FLEETSAFE_DASK_ADDRESS={address} ({reason}): start "
            "the scheduler (dask scheduler) or set FLEETSAFE_DASK_ADDRESS (--dask) to its "
            "address; unset, campaigns run in local worker processes"
        ) from None
    client.close()


def announce_key(settings: Settings, key: str) -> None:
    print(
        "fleetsafe: created an API key of scope admin (shown only now; its hash is in "
        f"{Path(settings.data_dir) / 'api_keys.json'}):\n  {key}",
        file=sys.stderr,
        flush=True,
    )


def get_state(request: Request) -> State:
    state: State = request.app.state.fleetsafe
    return state


StateDep = Annotated[State, Depends(get_state)]
_bearer = HTTPBearer(auto_error=False, description="an API key (`fleetsafe keys create`)")
BearerDep = Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]


def _authenticate(state: State, creds: HTTPAuthorizationCredentials | None) -> KeyRecord:
    challenge = {"WWW-Authenticate": "Bearer"}
    if creds is None or not creds.credentials:
        raise HTTPException(
            401, "an API key is needed: send 'Authorization: Bearer KEY'", headers=challenge
        )
    rec = state.keys.verify(creds.credentials)
    if rec is None:
        log.warning("request with an unknown or revoked API key")
        raise HTTPException(401, "the API key is unknown or revoked", headers=challenge)
    return rec


def need(scope: Literal["read", "submit", "admin"]) -> Callable[..., KeyRecord | None]:
    """A dependency requiring a key of at least ``scope`` (read: only if reads need a key)."""

    def check(state: StateDep, creds: BearerDep) -> KeyRecord | None:
        if scope == "read" and not state.settings.reads_need_key:
            return None
        rec = _authenticate(state, creds)
        if not allows(rec.scope, scope):
            log.warning("API key %s of scope %s refused for %s", rec.id, rec.scope, scope)
            raise HTTPException(
                403, f"this needs a key of scope {scope} or higher; the key {rec.id} is {rec.scope}"
            )
        return rec

    check.scope = scope  # type: ignore[attr-defined]  # read back by the schema builder
    return check


def _public(state: State, c: dict[str, Any]) -> CampaignPublic:
    counts = c["counts"]
    eta = None
    if state.workers and counts["done"] and (counts["queued"] or counts["running"]):
        runs, _ = state.store.list_runs(c["id"], status="done", limit=1000)
        durations = [r["summary"].get("wall_time_s", 0.0) for r in runs if r.get("summary")]
        if durations:
            per_run = sum(durations) / len(durations)
            eta = per_run * (counts["queued"] + counts["running"]) / state.workers
    return CampaignPublic(
        id=c["id"],
        name=c["name"],
        status=c["status"],
        spec=c["spec"],
        created_at=c["created_at"],
        updated_at=c["updated_at"],
        progress=Progress(**counts),
        eta_s=eta,
    )


def _query_range(request: Request, name: str) -> str | None:
    """The accepted range of the route's integer query parameter ``name`` ("an integer from 1
    to 500"), from its declared bounds; None for other parameters."""
    route = request.scope.get("route")
    dependant = getattr(route, "dependant", None)
    for param in getattr(dependant, "query_params", []):
        if param.name != name or param.field_info.annotation is not int:
            continue
        lo = hi = None
        for m in param.field_info.metadata:
            lo = getattr(m, "ge", lo)
            hi = getattr(m, "le", hi)
        if lo is not None and hi is not None:
            return f"an integer from {lo} to {hi}"
        if lo is not None:
            return f"an integer >= {lo}"
        return "an integer"
    return None


def _campaign_or_404(state: State, campaign_id: str) -> dict[str, Any]:
    c = state.store.get_campaign(campaign_id)
    if c is None:
        raise HTTPException(404, f"campaign_id: no campaign with id {campaign_id!r}")
    return c


def _campaign_results(state: State, campaign_id: str) -> tuple[dict[str, Any], Any]:
    """The campaign (404 if unknown) and its statistics table, both from one store snapshot.

    The campaign's counts, its run table and its event table are read in one transaction
    (`Store.campaign_snapshot`): read one after the other, a run finishing in between mixed
    its responders into the event-based columns but not into the run-based ones.
    """
    from service.stats import campaign_statistics

    c, runs, events = state.store.campaign_snapshot(campaign_id)
    if c is None:
        raise HTTPException(404, f"campaign_id: no campaign with id {campaign_id!r}")
    return c, campaign_statistics(runs, events)


# ------------------------------------------------------------------------------- middleware
Scope = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[MutableMapping[str, Any]]]
Send = Callable[[MutableMapping[str, Any]], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


async def _send_problem(send: Send, status: int, title: str, detail: str) -> None:
    resp = problem(status, title, detail)
    await send({"type": "http.response.start", "status": status, "headers": resp.raw_headers})
    await send({"type": "http.response.body", "body": resp.body})


class BodyLimit:
    """Refuse request bodies over ``limit`` bytes with 413, announced or chunked."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        headers = dict(scope["headers"])
        too_big = f"request bodies are limited to {self.limit} bytes (FLEETSAFE_MAX_BODY_BYTES)"
        length = headers.get(b"content-length")
        if length is not None:
            if not length.strip().isdigit():
                return await _send_problem(
                    send, 400, "Bad Request", "content-length must be a non-negative integer"
                )
            if int(length) > self.limit:
                return await _send_problem(send, 413, "Payload Too Large", too_big)
            return await self.app(scope, receive, send)
        if b"transfer-encoding" not in headers:
            return await self.app(scope, receive, send)
        chunks: list[bytes] = []
        size = 0
        while True:  # a chunked body: read it (up to the limit) before the app sees it
            msg = await receive()
            if msg["type"] == "http.disconnect":
                return None
            chunk = msg.get("body", b"")
            size += len(chunk)
            if size > self.limit:
                return await _send_problem(send, 413, "Payload Too Large", too_big)
            chunks.append(chunk)
            if not msg.get("more_body", False):
                break
        body = b"".join(chunks)
        done = False

        async def replay() -> MutableMapping[str, Any]:
            nonlocal done
            if not done:
                done = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        return await self.app(scope, replay, send)


class Instrument:
    """Request metrics (route template, never the raw path) and the API's response headers."""

    def __init__(self, app: ASGIApp, metrics: Callable[[], ServiceMetrics | None]) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        t0 = time.perf_counter()
        status = 500

        async def send_wrapped(msg: MutableMapping[str, Any]) -> None:
            nonlocal status
            if msg["type"] == "http.response.start":
                status = msg["status"]
                headers = list(msg.get("headers", []))
                headers.append((b"x-content-type-options", b"nosniff"))
                headers.append((b"cache-control", b"no-store"))
                msg["headers"] = headers
            await send(msg)

        try:
            await self.app(scope, receive, send_wrapped)
        finally:
            m = self.metrics()
            if m is not None:
                route = scope.get("route")
                name = getattr(route, "path", None) or "unmatched"
                m.request(scope.get("method", ""), name, status, time.perf_counter() - t0)


# ------------------------------------------------------------------------------ the schema
def _problem_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    what = {
        400: "Malformed request",
        401: "No API key, or an unknown or revoked one",
        403: "The API key's scope is too low",
        404: "No such campaign",
        409: "Not possible in the campaign's current state",
        413: "Request body too large",
        422: "Invalid input (the problem names the field)",
    }
    return {c: {"model": Problem, "description": what[c]} for c in codes}


COMMON = (400, 413, 422)
READ = (*COMMON, 401, 403)


def _route_scope(route: APIRoute) -> str | None:
    for dep in route.dependant.dependencies:
        scope = getattr(dep.call, "scope", None)
        if scope is not None:
            return str(scope)
    return None


def _openapi(app: FastAPI, settings: Settings) -> Callable[[], dict[str, Any]]:
    """The schema, with every error answer as application/problem+json and each operation's
    key scope (``x-scope``); open reads (the default) declare no security."""

    def build() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        schema = get_openapi(
            title=app.title, version=app.version, summary=app.summary, routes=app.routes
        )
        ref = {"$ref": "#/components/schemas/Problem"}
        for ops in schema.get("paths", {}).values():
            for op in ops.values():
                for code, resp in op.get("responses", {}).items():
                    if code.isdigit() and int(code) >= 400:
                        resp["content"] = {PROBLEM: {"schema": ref}}
        for route in app.routes:
            if not isinstance(route, APIRoute):
                continue
            scope = _route_scope(route)
            for method in route.methods:
                op = schema["paths"][route.path_format].get(method.lower())
                if op is None:
                    continue
                if scope is None or (scope == "read" and not settings.reads_need_key):
                    op.pop("security", None)
                    for code in ("401", "403"):
                        op["responses"].pop(code, None)
                if scope is not None:
                    op["x-scope"] = scope
        comps = schema.get("components", {}).get("schemas", {})
        comps.pop("HTTPValidationError", None)
        comps.pop("ValidationError", None)
        app.openapi_schema = schema
        return schema

    return build


_RESULT_TYPES = {"text/csv": "csv", "application/vnd.apache.parquet": "parquet",
                 "application/json": "json"}  # fmt: skip


def _results_format(accept: str) -> Literal["json", "csv", "parquet"]:
    """The results format an Accept header asks for: its first media type that is one of
    `_RESULT_TYPES` (q-values are not weighed), else JSON."""
    for part in accept.split(","):
        kind = _RESULT_TYPES.get(part.split(";")[0].strip().lower())
        if kind is not None:
            return kind  # type: ignore[return-value]
    return "json"


def _campaign_create_model() -> type[CampaignSpec]:
    """The body of POST /campaigns: the campaign spec, the scenario one of the built-ins (a
    scenario is never read from a path given in a request)."""
    from service.scenario import builtin_names

    class StrictSpec(CampaignSpec):
        # JSON types as declared: "0.8" is not a number, true is not a seed count
        model_config = ConfigDict(frozen=True, extra="forbid", strict=True)

    names = tuple(builtin_names())
    model: type[CampaignSpec] = create_model(
        "CampaignCreate",
        __base__=StrictSpec,
        scenario=(Literal[names], Field(description="a built-in scenario (GET /scenarios)")),  # type: ignore[valid-type]
    )
    return model


CampaignCreate = _campaign_create_model()
CampaignId = Annotated[str, PathParam(pattern=CAMPAIGN_ID, description="32 hex digits")]


# -------------------------------------------------------------------------------- the app
def create_app(settings: Settings | None = None) -> FastAPI:
    """The application; settings default to the environment (FLEETSAFE_*).

    Without ``settings`` (as `uvicorn --factory api.app:create_app` calls it), bad settings or
    an unusable data directory print one clear line and exit (codes 2 and 73) instead of a
    traceback; with them, `StartupError` / `SettingsError` are raised. Either way, a Dask
    scheduler that does not answer at FLEETSAFE_DASK_ADDRESS (`check_scheduler`) prints one
    line and exits with code 2, before uvicorn starts (a failure in its start-up would end in
    a traceback and uvicorn's exit code 3).
    """
    if settings is None:
        try:
            settings = load_settings()
            key = preflight(settings)
        except SettingsError as exc:
            print(f"fleetsafe: error: {exc}", file=sys.stderr, flush=True)
            raise SystemExit(EXIT_BAD_SETTINGS) from None
        except StartupError as exc:
            print(f"fleetsafe: error: {exc}", file=sys.stderr, flush=True)
            raise SystemExit(EXIT_DATA_DIR) from None
    else:
        key = preflight(settings)
    if key:
        announce_key(settings, key)
    try:
        check_scheduler(settings)
    except SchedulerError as exc:
        print(f"fleetsafe: error: {exc}", file=sys.stderr, flush=True)
        raise SystemExit(EXIT_BAD_SETTINGS) from None
    configure_logging(settings.log_format, settings.log_level)
    cfg = settings
    holder: dict[str, State] = {}

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        state = State(cfg)
        holder["state"] = state
        app.state.fleetsafe = state
        if state.runner is not None:
            state.runner.start()
        log.info(
            "service started",
            extra={
                "data_dir": str(cfg.data_dir),
                "workers": state.workers,
                "dispatch": cfg.dispatch,
            },
        )
        try:
            yield
        finally:
            log.info("service stopping", extra={"grace_s": cfg.shutdown_grace_s})
            await asyncio.to_thread(state.close)

    app = FastAPI(
        title="fleetsafe",
        version="0.2.0",
        summary="Traffic-level safety evaluation of a collision-avoidance assist in SUMO",
        lifespan=lifespan,
    )
    app.openapi = _openapi(app, settings)  # type: ignore[method-assign]
    origins = settings.origin_list()
    if origins:
        from fastapi.middleware.cors import CORSMiddleware

        app.add_middleware(
            CORSMiddleware,
            allow_origins=origins,
            allow_methods=["GET", "POST"],
            allow_headers=["Authorization", "Content-Type"],
            expose_headers=["Location"],
        )
    app.add_middleware(BodyLimit, limit=settings.max_body_bytes)
    app.add_middleware(
        Instrument, metrics=lambda: holder["state"].metrics if "state" in holder else None
    )

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        titles = {
            400: "Bad Request",
            401: "Unauthorized",
            403: "Forbidden",
            404: "Not Found",
            405: "Method Not Allowed",
            409: "Conflict",
        }
        detail = str(exc.detail)
        if exc.status_code == 404 and "route" not in request.scope:
            detail = "no endpoint at this path (the API is described at /docs)"
        extra: dict[str, Any] = {}
        if exc.status_code == 400 and detail == "There was an error parsing the body":
            # FastAPI's answer to a body it cannot decode at all (not UTF-8, nested too deep,
            # an integer too long to convert): say so, and name the body as the field.
            detail = "the body is not JSON this API can read (UTF-8 JSON, an object)"
            extra["errors"] = [{"field": "body", "message": detail}]
        return problem(
            exc.status_code,
            titles.get(exc.status_code, "Error"),
            detail,
            headers=dict(exc.headers or {}),
            **extra,
        )

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = []
        found = exc.errors()
        omitted = max(0, len(found) - MAX_REPORTED_ERRORS)  # a long list of bad values
        for e in found[:MAX_REPORTED_ERRORS]:
            loc = [str(p) for p in e["loc"]]
            if e.get("type") == "json_invalid" or loc in (["body"], ["body", "0"]):
                errors.append({"field": "body", "message": str(e["msg"])})
            elif loc[:1] == ["body"]:  # a campaign spec's: its accepted ranges told
                (named,) = describe_errors([e], skip=("body",))
                errors.append({"field": named["field"] or "body", "message": named["message"]})
            else:
                field = ".".join(p for p in loc if p not in ("query", "path"))
                message = str(e["msg"])
                accepted = _query_range(request, loc[-1]) if loc[:1] == ["query"] else None
                if accepted:
                    message = f"{message} (accepted: {accepted})"
                errors.append({"field": field or "body", "message": message})
        detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        if omitted:  # told as a count: every entry of `errors` names a field
            detail += f"; and {omitted} more errors"
        return problem(422, "Invalid request", detail, errors=errors, errors_omitted=omitted)

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception) -> JSONResponse:
        log.exception("unexpected error serving %s %s", request.method, request.url.path)
        return problem(500, "Internal Server Error", "an unexpected error; see the service log")

    @app.exception_handler(StoreError)
    async def store_error(request: Request, exc: StoreError) -> JSONResponse:
        log.error("store error: %s", exc)
        return problem(503, "Service Unavailable", str(exc))

    @app.get("/health", response_model=Health, tags=["operations"])
    def health(state: StateDep) -> Health:
        """Liveness and readiness (always open)."""
        return Health(
            status="ok",
            uptime_s=round(time.monotonic() - state.started, 3),
            workers=state.workers,
            running_runs=state.runner.inflight if state.runner else 0,
            dispatch=state.runner is not None,
            dispatch_error=state.runner.last_error if state.runner else None,
            versions=state.versions,
        )

    @app.get(
        "/metrics",
        response_class=Response,
        responses={
            200: {
                "content": {METRICS_CONTENT_TYPE: {"schema": {"type": "string"}}},
                "description": "Prometheus text format",
            },
            **_problem_responses(*READ),
        },
        dependencies=[Depends(need("read"))],
        tags=["operations"],
    )
    def metrics(state: StateDep) -> Response:
        """Prometheus metrics: runs by status, campaigns, run durations, request latencies."""
        state.metrics.inflight.set(state.runner.inflight if state.runner else 0)
        return Response(state.metrics.render(), media_type=METRICS_CONTENT_TYPE)

    @app.get(
        "/scenarios",
        response_model=list[ScenarioPublic],
        responses=_problem_responses(*READ),
        dependencies=[Depends(need("read"))],
    )
    def scenarios() -> list[ScenarioPublic]:
        """The built-in scenarios campaigns may use."""
        from service.scenario import list_scenarios

        return [
            ScenarioPublic(name=s.name, network=s.network, description=s.description)
            for s in list_scenarios()
        ]

    @app.post(
        "/campaigns",
        status_code=202,
        response_model=CampaignPublic,
        responses={
            202: {
                "description": "Accepted: the campaign is queued",
                "headers": {
                    "Location": {"schema": {"type": "string"}, "description": "the campaign's URL"}
                },
            },
            **_problem_responses(*READ),
        },
    )
    def create_campaign(
        body: CampaignCreate,  # type: ignore[valid-type]
        state: StateDep,
        key: Annotated[KeyRecord | None, Depends(need("submit"))],
    ) -> Response:
        """Submit a campaign (scope submit)."""
        try:
            spec = parse_campaign(
                body.model_dump(),  # type: ignore[attr-defined]
                source="body",
                max_runs=state.settings.max_runs,
            )
        except CampaignError as exc:
            return problem(
                422,
                "Invalid campaign",
                str(exc),
                errors=[{"field": exc.field or "body", "message": str(exc)}],
            )
        cid = submit_campaign(state.store, spec)
        if state.runner is not None:
            state.runner.wake()
        c = _campaign_or_404(state, cid)
        log.info(
            "campaign submitted",
            extra={
                "campaign_id": cid,
                "runs": c["counts"]["total"],
                "key_id": key.id if key else None,
            },
        )
        return JSONResponse(
            _public(state, c).model_dump(),
            status_code=202,
            headers={"Location": f"/campaigns/{cid}"},
        )

    @app.get(
        "/campaigns",
        response_model=CampaignList,
        responses=_problem_responses(*READ),
        dependencies=[Depends(need("read"))],
    )
    def list_campaigns(
        state: StateDep,
        status: Status | None = None,
        limit: Annotated[int, Query(ge=1, le=500)] = 50,
        offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    ) -> CampaignList:
        """Campaigns, newest first, one page."""
        items, total = state.store.list_campaigns(status=status, limit=limit, offset=offset)
        return CampaignList(
            items=[_public(state, c) for c in items], total=total, limit=limit, offset=offset
        )

    @app.get(
        "/campaigns/{campaign_id}",
        response_model=CampaignPublic,
        responses=_problem_responses(*READ, 404),
        dependencies=[Depends(need("read"))],
    )
    def get_campaign(campaign_id: CampaignId, state: StateDep) -> CampaignPublic:
        """A campaign: spec, status, progress counts and ETA [s]."""
        return _public(state, _campaign_or_404(state, campaign_id))

    @app.get(
        "/campaigns/{campaign_id}/runs",
        response_model=RunList,
        responses=_problem_responses(*READ, 404),
        dependencies=[Depends(need("read"))],
    )
    def list_runs(
        campaign_id: CampaignId,
        state: StateDep,
        status: Status | None = None,
        limit: Annotated[int, Query(ge=1, le=1000)] = 100,
        offset: Annotated[int, Query(ge=0, le=10**9)] = 0,
    ) -> RunList:
        """A campaign's runs in id order, one page."""
        _campaign_or_404(state, campaign_id)
        runs, total = state.store.list_runs(campaign_id, status=status, limit=limit, offset=offset)
        return RunList(
            items=[RunPublic(**r) for r in runs], total=total, limit=limit, offset=offset
        )

    @app.get(
        "/campaigns/{campaign_id}/results",
        response_model=ResultsPublic,
        responses={
            200: {
                "description": "Statistics as JSON, CSV or Parquet (`format`, or Accept)",
                "content": {
                    "text/csv": {"schema": {"type": "string"}},
                    "application/vnd.apache.parquet": {
                        "schema": {"type": "string", "format": "binary"}
                    },
                },
            },
            **_problem_responses(*READ, 404),
        },
        dependencies=[Depends(need("read"))],
    )
    def results(
        campaign_id: CampaignId,
        state: StateDep,
        request: Request,
        format: Literal["json", "csv", "parquet"] | None = None,
    ) -> Response:
        """The campaign's statistics so far (finished runs): `format`, else the first of CSV,
        Parquet and JSON that the Accept header names, else JSON."""
        from service.stats import results_json

        if format is None:
            format = _results_format(request.headers.get("accept", ""))
        c, table = _campaign_results(state, campaign_id)
        if format == "csv":
            return Response(table.to_csv(index=False), media_type="text/csv")
        if format == "parquet":
            buf = io.BytesIO()
            table.to_parquet(buf, index=False)
            return Response(buf.getvalue(), media_type="application/vnd.apache.parquet")
        return JSONResponse(results_json(c, table))

    @app.get(
        "/campaigns/{campaign_id}/plots/{name}.png",
        response_class=Response,
        responses={
            200: {
                "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
                "description": "The plot",
            },
            **_problem_responses(*READ, 404, 409),
        },
        dependencies=[Depends(need("read"))],
    )
    def plot(campaign_id: CampaignId, name: Literal["collision_rate"], state: StateDep) -> Response:
        """A plot of the statistics (no file name comes from input)."""
        import tempfile

        from service.plots import campaign_figure

        c, table = _campaign_results(state, campaign_id)
        if not len(table):
            raise HTTPException(409, "the campaign has no finished runs to plot yet")
        with tempfile.TemporaryDirectory() as tmp:  # a fixed name in a private folder
            path = campaign_figure(table, Path(tmp) / "plot.png", title=c["name"])
            return Response(path.read_bytes(), media_type="image/png")

    @app.post(
        "/campaigns/{campaign_id}/cancel",
        response_model=CampaignPublic,
        responses=_problem_responses(*READ, 404, 409),
    )
    def cancel(
        campaign_id: CampaignId,
        state: StateDep,
        key: Annotated[KeyRecord | None, Depends(need("submit"))],
    ) -> CampaignPublic:
        """Cancel a campaign (scope submit): queued runs never start, running ones stop. A
        campaign already cancelled answers as it is; one that is done or failed is 409."""
        _campaign_or_404(state, campaign_id)
        if state.store.cancel_campaign(campaign_id):
            log.info(
                "campaign cancelled",
                extra={"campaign_id": campaign_id, "key_id": key.id if key else None},
            )
        c = _campaign_or_404(state, campaign_id)
        if c["status"] in ("done", "failed"):
            raise HTTPException(
                409,
                f"campaign_id: campaign {campaign_id} is {c['status']}: only a queued or "
                "running campaign can be cancelled",
            )
        return _public(state, c)

    @app.get(
        "/keys",
        response_model=list[KeyPublic],
        responses=_problem_responses(*READ),
        dependencies=[Depends(need("admin"))],
        tags=["operations"],
    )
    def keys(state: StateDep) -> list[KeyPublic]:
        """The API keys (scope admin): ids, names, scopes, times; never a key or its hash."""
        return [KeyPublic(**r.public()) for r in state.keys.records()]

    return app
