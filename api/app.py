"""The REST API: thin FastAPI routers over service/ (campaigns, results, scenarios, health).

Long-running work follows the usual pattern: `POST /campaigns` answers 202 Accepted with a
`Location`; poll `GET /campaigns/{id}`; results at `/campaigns/{id}/results` (JSON, CSV,
Parquet) and `/campaigns/{id}/plots/collision_rate.png`. Errors are application/problem+json
(RFC 9457) naming the offending field. Writes need an API key (`Authorization: Bearer KEY`).

Run it with `fleetsafe serve` or `uvicorn --factory api.app:create_app`.
"""

from __future__ import annotations

import hashlib
import hmac
import io
import secrets
import sys
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import Depends, FastAPI, Header, HTTPException, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.campaign import (
    CampaignError,
    CampaignSpec,
    DaskExecutor,
    LocalExecutor,
    parse_campaign,
)
from service.runner import CampaignRunner, submit_campaign
from service.settings import Settings, load_settings

PROBLEM = "application/problem+json"
KEYS_FILE = "api_keys.sha256"


def _hash(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def _load_key_hashes(settings: Settings) -> list[str]:
    """Hashes of the accepted keys; with none configured, create one and print it once."""
    hashes = [_hash(k) for k in settings.key_list()]
    path = Path(settings.data_dir) / KEYS_FILE
    if path.exists():
        hashes += [ln.strip() for ln in path.read_text().splitlines() if ln.strip()]
    if not hashes:
        key = secrets.token_urlsafe(32)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(_hash(key) + "\n")
        path.chmod(0o600)
        print(
            f"fleetsafe: created an API key (shown only now; its hash is in {path}):\n  {key}",
            file=sys.stderr,
            flush=True,
        )
        hashes = [_hash(key)]
    return hashes


def problem(status: int, title: str, detail: str, **extra: Any) -> JSONResponse:
    """An RFC 9457 problem response."""
    body = {"type": "about:blank", "title": title, "status": status, "detail": detail, **extra}
    return JSONResponse(body, status_code=status, media_type=PROBLEM)


class CampaignCreate(CampaignSpec):
    """Body of POST /campaigns: the campaign spec."""


class CampaignPublic(BaseModel):
    id: str
    name: str
    status: str
    spec: dict[str, Any]
    created_at: str
    updated_at: str
    progress: dict[str, int]
    eta_s: float | None = None


class CampaignList(BaseModel):
    items: list[CampaignPublic]
    total: int
    limit: int
    offset: int


class State:
    """What the lifespan builds and the routers use."""

    def __init__(self, settings: Settings) -> None:
        from service.store import Store

        self.settings = settings
        self.store = Store(settings.data_dir)
        self.store.requeue_interrupted()
        self.key_hashes = _load_key_hashes(settings)
        from service.telemetry import endpoint_owner

        # This process owns the Zenoh endpoint; its worker processes publish through it.
        self.hub = endpoint_owner()
        self.executor = (
            DaskExecutor(settings.dask_address)
            if settings.dask_address
            else LocalExecutor(settings.workers)
        )
        self.runner = CampaignRunner(
            store=self.store,
            executor=self.executor,
            max_attempts=settings.max_attempts,
            on_progress=self.hub.progress,
        )
        self.started = time.monotonic()

    def close(self) -> None:
        self.runner.stop()
        self.executor.shutdown()
        self.hub.close()
        self.store.close()


def get_state(request: Request) -> State:
    state: State = request.app.state.fleetsafe
    return state


StateDep = Annotated[State, Depends(get_state)]


def _check_key(state: State, authorization: str | None) -> None:
    if not authorization or not authorization.startswith("Bearer "):
        raise HTTPException(401, "an API key is needed: send 'Authorization: Bearer KEY'")
    given = _hash(authorization.removeprefix("Bearer ").strip())
    if not any(hmac.compare_digest(given, h) for h in state.key_hashes):
        raise HTTPException(403, "the API key is not accepted")


def require_write(state: StateDep, authorization: Annotated[str | None, Header()] = None) -> None:
    _check_key(state, authorization)


def require_read(state: StateDep, authorization: Annotated[str | None, Header()] = None) -> None:
    if state.settings.reads_need_key:
        _check_key(state, authorization)


def _public(state: State, c: dict[str, Any]) -> CampaignPublic:
    counts = c["counts"]
    eta = None
    if counts["done"] and (counts["queued"] or counts["running"]):
        runs, _ = state.store.list_runs(c["id"], status="done", limit=1000)
        durations = [r["summary"].get("wall_time_s", 0.0) for r in runs if r.get("summary")]
        if durations:
            per_run = sum(durations) / len(durations)
            eta = per_run * (counts["queued"] + counts["running"]) / state.executor.workers
    return CampaignPublic(
        id=c["id"],
        name=c["name"],
        status=c["status"],
        spec=c["spec"],
        created_at=c["created_at"],
        updated_at=c["updated_at"],
        progress=counts,
        eta_s=eta,
    )


def _campaign_or_404(state: State, campaign_id: str) -> dict[str, Any]:
    c = state.store.get_campaign(campaign_id)
    if c is None:
        raise HTTPException(404, f"no campaign with id {campaign_id!r}")
    return c


def create_app(settings: Settings | None = None) -> FastAPI:
    """The application; settings default to the environment (FLEETSAFE_*)."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        state = State(settings or load_settings())
        app.state.fleetsafe = state
        state.runner.start()
        try:
            yield
        finally:
            state.close()

    app = FastAPI(
        title="fleetsafe",
        version="0.1.0",
        summary="Traffic-level safety evaluation of a collision-avoidance assist in SUMO",
        lifespan=lifespan,
    )

    @app.middleware("http")
    async def limit_body(request: Request, call_next: Any) -> Any:
        limit = request.app.state.fleetsafe.settings.max_body_bytes
        length = request.headers.get("content-length")
        if length is not None and length.isdigit() and int(length) > limit:
            return problem(413, "Payload Too Large", f"request bodies are limited to {limit} bytes")
        return await call_next(request)

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        titles = {401: "Unauthorized", 403: "Forbidden", 404: "Not Found", 409: "Conflict"}
        return problem(exc.status_code, titles.get(exc.status_code, "Error"), str(exc.detail))

    @app.exception_handler(RequestValidationError)
    async def validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        errors = [
            {"field": ".".join(str(p) for p in e["loc"] if p != "body"), "message": e["msg"]}
            for e in exc.errors()
        ]
        detail = "; ".join(f"{e['field']}: {e['message']}" for e in errors)
        return problem(422, "Invalid request", detail, errors=errors)

    @app.get("/health")
    def health(state: StateDep) -> dict[str, Any]:
        return {
            "status": "ok",
            "uptime_s": round(time.monotonic() - state.started, 3),
            "workers": state.executor.workers,
            "running_runs": state.runner.inflight,
        }

    @app.get("/scenarios", dependencies=[Depends(require_read)])
    def scenarios() -> list[dict[str, Any]]:
        from service.scenario import list_scenarios

        return [
            {"name": s.name, "network": s.network, "description": s.description}
            for s in list_scenarios()
        ]

    @app.post(
        "/campaigns",
        status_code=202,
        response_model=CampaignPublic,
        dependencies=[Depends(require_write)],
    )
    def create_campaign(body: CampaignCreate, state: StateDep) -> Response:
        try:
            spec = parse_campaign(
                body.model_dump(), source="body", max_runs=state.settings.max_runs
            )
        except CampaignError as exc:
            return problem(422, "Invalid campaign", str(exc), errors=[{"field": exc.field}])
        cid = submit_campaign(state.store, spec)
        state.runner.wake()
        c = _campaign_or_404(state, cid)
        return JSONResponse(
            _public(state, c).model_dump(),
            status_code=202,
            headers={"Location": f"/campaigns/{cid}"},
        )

    @app.get("/campaigns", response_model=CampaignList, dependencies=[Depends(require_read)])
    def list_campaigns(
        state: StateDep,
        status: Literal["queued", "running", "done", "failed", "cancelled"] | None = None,
        limit: Annotated[int, Query(ge=1, le=500)] = 50,
        offset: Annotated[int, Query(ge=0)] = 0,
    ) -> CampaignList:
        items, total = state.store.list_campaigns(status=status, limit=limit, offset=offset)
        return CampaignList(
            items=[_public(state, c) for c in items], total=total, limit=limit, offset=offset
        )

    @app.get(
        "/campaigns/{campaign_id}",
        response_model=CampaignPublic,
        dependencies=[Depends(require_read)],
    )
    def get_campaign(campaign_id: str, state: StateDep) -> CampaignPublic:
        return _public(state, _campaign_or_404(state, campaign_id))

    @app.get("/campaigns/{campaign_id}/runs", dependencies=[Depends(require_read)])
    def list_runs(
        campaign_id: str,
        state: StateDep,
        status: Literal["queued", "running", "done", "failed", "cancelled"] | None = None,
        limit: Annotated[int, Query(ge=1, le=1000)] = 100,
        offset: Annotated[int, Query(ge=0)] = 0,
    ) -> dict[str, Any]:
        _campaign_or_404(state, campaign_id)
        runs, total = state.store.list_runs(campaign_id, status=status, limit=limit, offset=offset)
        return {"items": runs, "total": total, "limit": limit, "offset": offset}

    def _table(state: State, campaign_id: str) -> Any:
        from service.stats import campaign_statistics

        return campaign_statistics(
            state.store.campaign_run_table(campaign_id),
            state.store.campaign_event_table(campaign_id),
        )

    @app.get("/campaigns/{campaign_id}/results", dependencies=[Depends(require_read)])
    def results(
        campaign_id: str,
        state: StateDep,
        format: Literal["json", "csv", "parquet"] = "json",
    ) -> Response:
        from service.stats import results_json

        c = _campaign_or_404(state, campaign_id)
        table = _table(state, campaign_id)
        if format == "csv":
            return Response(table.to_csv(index=False), media_type="text/csv")
        if format == "parquet":
            buf = io.BytesIO()
            table.to_parquet(buf, index=False)
            return Response(buf.getvalue(), media_type="application/vnd.apache.parquet")
        return JSONResponse(results_json(c, table))

    @app.get("/campaigns/{campaign_id}/plots/{name}.png", dependencies=[Depends(require_read)])
    def plot(campaign_id: str, name: Literal["collision_rate"], state: StateDep) -> Response:
        import tempfile

        from service.plots import campaign_figure

        c = _campaign_or_404(state, campaign_id)
        table = _table(state, campaign_id)
        if not len(table):
            raise HTTPException(409, "the campaign has no finished runs to plot yet")
        with tempfile.TemporaryDirectory() as tmp:
            path = campaign_figure(table, Path(tmp) / "plot.png", title=c["name"])
            return Response(path.read_bytes(), media_type="image/png")

    @app.post(
        "/campaigns/{campaign_id}/cancel",
        response_model=CampaignPublic,
        dependencies=[Depends(require_write)],
    )
    def cancel(campaign_id: str, state: StateDep) -> CampaignPublic:
        _campaign_or_404(state, campaign_id)
        state.store.cancel_campaign(campaign_id)
        return _public(state, _campaign_or_404(state, campaign_id))

    return app
