"""Campaigns: a grid of runs (scenario x penetration rates x mu x variants x seeds).

A campaign spec (JSON over HTTP, TOML on the CLI; the same fields) expands to run specs; each
run executes in a child process (`python -m service.worker`, libsumo holds one simulation per
process) started by an executor: a local pool of worker threads (default, one per core) or a
Dask distributed cluster, whose workers start the same child process. The same campaign gives
identical results on either, because each run is deterministic in its spec.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import threading
import time
import tomllib
import uuid
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor, wait
from pathlib import Path
from typing import Annotated, Any, Literal, Protocol

from pydantic import (
    BaseModel,
    ConfigDict,
    Discriminator,
    Field,
    Tag,
    ValidationError,
    field_validator,
)

from service.assist_values import AssistValues
from service.cores import usable_cores
from service.run_process import PRESTART_WAIT_S, RunHandle, close_idle, prestart_threads
from service.run_process import RunFailed as RunFailed  # re-exported: run_in_child raises it

log = logging.getLogger("fleetsafe.campaign")

MAX_RUNS_DEFAULT = 10_000
"""Largest grid a campaign may expand to unless configured otherwise [runs]."""
RUN_TIMEOUT_S = 3600.0
"""Wall-clock limit of one run in its child process [s]."""

Variant = Literal["off", "auto", "guided"]


def _seeds_kind(value: Any) -> str | None:
    """Which form of ``seeds`` a value is: a count, a list, or neither (True is no count)."""
    if isinstance(value, list):
        return "seed_list"
    if isinstance(value, int) and not isinstance(value, bool):
        return "seed_count"
    return None


SEEDS_ACCEPTED = (
    "a seed count (an integer from 1 to 10000: seeds 1..n) or a list of 1 to 10000 distinct "
    "seeds (integers from 0 to 2147483647)"
)
Seeds = Annotated[
    Annotated[Annotated[int, Field(ge=1, le=10_000)], Tag("seed_count")]
    | Annotated[
        Annotated[
            list[Annotated[int, Field(ge=0, le=2**31 - 1)]],
            Field(min_length=1, max_length=10_000),
        ],
        Tag("seed_list"),
    ],
    Discriminator(
        _seeds_kind,
        custom_error_type="seeds_type",
        custom_error_message=f"Input should be {SEEDS_ACCEPTED}",
    ),
]
"""A seed count or an explicit list (errors name one form: the one the value has)."""
_SEEDS_TAGS = ("seed_count", "seed_list")


class CampaignError(ValueError):
    """A campaign spec that cannot be accepted; the message names the field and the range."""

    def __init__(self, message: str, *, field: str = "") -> None:
        super().__init__(message)
        self.field = field
        """The offending field (dotted path), or "grid" for the size of the grid."""


class RunSpec(BaseModel):
    """One run of a campaign: everything that determines its result."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    scenario: str
    penetration_rate: float
    mu: float
    variant: Variant
    seed: int
    pattern: str | None = None
    duration_s: float | None = None
    hazard_rate_per_veh_h: float | None = None
    assist: AssistValues | None = None
    """What the assist does in the run: recorded when its campaign is created
    (`service.runner.submit_campaign`, the submitting process's FLEETSAFE_ASSIST_*, the same for
    every run of the campaign); None: those of the process that hands it to an executor (see
    `with_assist`). Not part of the key: a campaign's runs all have the same."""

    def key(self) -> str:
        """A stable, human-readable key, unique within a campaign."""
        parts = [
            self.scenario,
            f"p{self.penetration_rate:g}",
            f"mu{self.mu:g}",
            self.variant,
            f"s{self.seed}",
        ]
        if self.pattern:
            parts.append(self.pattern)
        return "/".join(parts)


class CampaignSpec(BaseModel):
    """What a user asks for; expands to the grid of runs."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: Annotated[str, Field(min_length=1, max_length=100, pattern=r"^[A-Za-z0-9 _.-]+$")]
    scenario: Annotated[str, Field(min_length=1, max_length=64)]
    penetration_rates: Annotated[
        list[Annotated[float, Field(ge=0.0, le=1.0, allow_inf_nan=False)]], Field(min_length=1)
    ]
    mu: Annotated[
        list[Annotated[float, Field(gt=0.0, le=1.2, allow_inf_nan=False)]], Field(min_length=1)
    ]
    variants: Annotated[list[Variant], Field(min_length=1)]
    seeds: Seeds
    duration_s: Annotated[float, Field(gt=0.0, le=86_400.0, allow_inf_nan=False)] | None = None
    hazard_rate_per_veh_h: (
        Annotated[float, Field(ge=0.0, le=1000.0, allow_inf_nan=False)] | None
    ) = None

    @field_validator("variants")
    @classmethod
    def _unique(cls, v: list[Any]) -> list[Any]:
        if len(set(v)) != len(v):
            raise ValueError("values must be unique")
        return v

    @field_validator("penetration_rates", "mu")
    @classmethod
    def _unique_in_keys(cls, v: list[float]) -> list[float]:
        """Unique as the run keys write them (`RunSpec.key`: 6 significant digits); -0.0 is
        0.0 (the same runs, which "%g" would write as "-0")."""
        v = [x + 0.0 for x in v]
        seen: dict[str, float] = {}
        for x in v:
            text = f"{x:g}"
            if text in seen:
                if seen[text] == x:
                    raise ValueError("values must be unique")
                raise ValueError(
                    f"values must differ in their first 6 significant digits (run keys write "
                    f"them so): {seen[text]!r} and {x!r} both read {text}"
                )
            seen[text] = x
        return v

    @field_validator("duration_s", "hazard_rate_per_veh_h")
    @classmethod
    def _no_negative_zero(cls, v: float | None) -> float | None:
        return None if v is None else v + 0.0

    @field_validator("seeds")
    @classmethod
    def _unique_seeds(cls, v: int | list[int]) -> int | list[int]:
        if isinstance(v, list) and len(set(v)) != len(v):
            raise ValueError("seeds must be unique")
        return v

    def seed_list(self) -> list[int]:
        """Explicit seeds: a count n means seeds 1..n."""
        return list(range(1, self.seeds + 1)) if isinstance(self.seeds, int) else list(self.seeds)

    def grid_size(self, patterns: int = 1) -> int:
        return (
            len(self.penetration_rates)
            * len(self.mu)
            * len(self.variants)
            * len(self.seed_list())
            * patterns
        )


_NUMBER_ERRORS = frozenset({
    "greater_than", "greater_than_equal", "less_than", "less_than_equal", "finite_number",
    "float_type", "float_parsing", "int_type", "int_parsing", "int_from_float",
})  # fmt: skip


def _number(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(float(x))


@functools.cache
def _accepted_ranges() -> dict[str, str]:
    """Field of `CampaignSpec` -> its accepted numbers, as its JSON schema bounds them."""
    out = {"seeds": SEEDS_ACCEPTED}
    for name, prop in CampaignSpec.model_json_schema()["properties"].items():
        if name in out:
            continue
        prop = next((p for p in prop.get("anyOf", []) if p.get("type") != "null"), prop)
        prop = prop.get("items", prop)
        lo = (
            f"{_number(prop['exclusiveMinimum'])} < "
            if "exclusiveMinimum" in prop
            else f"{_number(prop['minimum'])} <= "
            if "minimum" in prop
            else ""
        )
        hi = (
            f" < {_number(prop['exclusiveMaximum'])}"
            if "exclusiveMaximum" in prop
            else f" <= {_number(prop['maximum'])}"
            if "maximum" in prop
            else ""
        )
        if lo or hi:
            out[name] = f"a finite number, {lo}{name}{hi}"
    return out


def describe_errors(errors: list[Any], *, skip: tuple[str, ...] = ()) -> list[dict[str, str]]:
    """Pydantic errors of a campaign spec as {"field", "message"}: the field a dotted path
    (leading ``skip`` parts such as FastAPI's "body" left out, and the form ``seeds`` took,
    which only pydantic knows), and a message about a number given the field's accepted range."""
    out = []
    for err in errors:
        loc = [str(p) for p in err["loc"]]
        while loc and loc[0] in skip:
            loc = loc[1:]
        loc = [
            p for i, p in enumerate(loc) if not (i == 1 and loc[0] == "seeds" and p in _SEEDS_TAGS)
        ]
        message = str(err["msg"])
        accepted = _accepted_ranges().get(loc[0]) if loc else None
        if accepted and err.get("type") in _NUMBER_ERRORS:
            message = f"{message} (accepted: {accepted})"
        out.append({"field": ".".join(loc), "message": message})
    return out


def parse_campaign(
    data: Any, *, source: str = "campaign", max_runs: int = MAX_RUNS_DEFAULT
) -> CampaignSpec:
    """Validate a campaign spec (dict from JSON or TOML) and its grid; CampaignError if bad."""
    from service.scenario import ScenarioError, load_scenario, with_overrides

    try:  # the types as written: a TOML or JSON true is not a seed count, "0.8" no number
        spec = CampaignSpec.model_validate(data, strict=True)
    except ValidationError as exc:
        errors = describe_errors(exc.errors())
        raise CampaignError(
            f"{source}: invalid campaign: "
            + "; ".join(f"{e['field']}: {e['message']}" for e in errors),
            field=errors[0]["field"] if errors else "",
        ) from None
    try:
        scenario = load_scenario(spec.scenario)
    except ScenarioError as exc:
        raise CampaignError(f"{source}: scenario: {exc}", field="scenario") from None
    # Each override checked on its own, so that an error names the field that was given.
    for name, value in (
        ("duration_s", spec.duration_s),
        ("hazard_rate_per_veh_h", spec.hazard_rate_per_veh_h),
    ):
        try:
            scenario = with_overrides(scenario, **{name: value})
        except ScenarioError as exc:
            raise CampaignError(f"{source}: {name}: {exc}", field=name) from None
    patterns = len(scenario.pair_study.patterns) if scenario.pair_study else 1
    n = spec.grid_size(patterns)
    if n > max_runs:
        raise CampaignError(
            f"{source}: the grid has {n} runs, more than the limit of {max_runs} "
            "(penetration_rates x mu x variants x seeds"
            + (" x patterns" if patterns > 1 else "")
            + "); split the campaign or raise FLEETSAFE_MAX_RUNS",
            field="grid",
        )
    return spec


def load_campaign_file(path: Path, *, max_runs: int = MAX_RUNS_DEFAULT) -> CampaignSpec:
    """Read a campaign spec from a TOML file."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise CampaignError(f"{path}: cannot read the campaign file: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise CampaignError(f"{path}: not UTF-8 text (a TOML file is): {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise CampaignError(f"{path}: not valid TOML: {exc}") from None
    return parse_campaign(data, source=str(path), max_runs=max_runs)


def expand(spec: CampaignSpec) -> list[RunSpec]:
    """The campaign's runs, in a deterministic order (pair studies: one run per pattern)."""
    from service.scenario import load_scenario

    scenario = load_scenario(spec.scenario)
    patterns: list[str | None] = (
        [p.name for p in scenario.pair_study.patterns] if scenario.pair_study else [None]
    )
    return [
        RunSpec(
            scenario=spec.scenario,
            penetration_rate=p,
            mu=mu,
            variant=v,
            seed=seed,
            pattern=pat,
            duration_s=spec.duration_s,
            hazard_rate_per_veh_h=spec.hazard_rate_per_veh_h,
        )
        for v in spec.variants
        for mu in spec.mu
        for p in spec.penetration_rates
        for seed in spec.seed_list()
        for pat in patterns
    ]


# --------------------------------------------------------------------------- one run
class _StepHook:
    """The run's telemetry with a callback at every simulation step (`TrafficRun` asks the
    telemetry ``wants_step`` once per step); everything else goes to the telemetry."""

    def __init__(self, tel: Any, on_step: Callable[[int], None]) -> None:
        self._tel = tel
        self._on_step = on_step

    def wants_step(self, step_index: int, any_intervening: bool = False) -> bool:
        self._on_step(step_index)
        return bool(self._tel.wants_step(step_index, any_intervening))

    def __getattr__(self, name: str) -> Any:
        return getattr(self._tel, name)


def execute_run(
    spec: dict[str, Any],
    *,
    campaign: str = "local",
    on_step: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Run one RunSpec in this process; return {"summary": ..., "events": [...]} (JSON-able).

    ``campaign`` names the campaign the run belongs to ("local" outside one). ``on_step`` is
    called with the step index at every simulation step (the worker's fault-injection hook).
    The run uses the spec's assist settings (`RunSpec.assist`; the executors always give
    them), or this process's FLEETSAFE_ASSIST_* where it has none.

    This is what the child process executes; everything it returns is plain data.
    """
    from service.assist_config import run_config_overrides
    from service.run_output import jsonable_summary
    from service.scenario import load_scenario, with_overrides
    from service.traffic import RunConfig, run

    rs = RunSpec.model_validate(spec)
    scenario = with_overrides(
        load_scenario(rs.scenario),
        duration_s=rs.duration_s,
        hazard_rate_per_veh_h=rs.hazard_rate_per_veh_h,
    )
    pattern = None
    if scenario.pair_study is not None:
        by_name = {p.name: p for p in scenario.pair_study.patterns}
        pattern = by_name[rs.pattern or scenario.pair_study.patterns[0].name]
    from service.telemetry import open_run_telemetry

    # Live samples to the Zenoh endpoint (FLEETSAFE_TELEMETRY=off: none); they never slow a run.
    tel = open_run_telemetry(campaign=campaign, run=rs.key())
    try:
        result = run(
            RunConfig(
                scenario=scenario,
                penetration_rate=rs.penetration_rate,
                mu=rs.mu,
                variant=rs.variant,
                seed=rs.seed,
                pattern=pattern,
                **run_config_overrides(rs.assist),  # None: this process's
            ),
            tel if on_step is None else _StepHook(tel, on_step),
        )
    finally:
        tel.close()
    events = json.loads(result.events.to_json(orient="records"))
    return {"summary": jsonable_summary(result.summary), "events": events}


def run_in_child(
    spec: dict[str, Any],
    *,
    campaign: str = "local",
    timeout_s: float = RUN_TIMEOUT_S,
    on_start: Callable[[RunHandle], None] | None = None,
    attempt: str | None = None,
) -> dict[str, Any]:
    """Execute one run in a child process: this thread's warm run process
    (`python -m service.worker --serve`, see `service.run_process`: started on the thread's
    first run, kept for its next ones, replaced after a failure).

    The same function runs on Dask workers, so both executors isolate libsumo the same way.
    A crash, a non-zero exit or a time-out raises RunFailed with the reason. ``on_start``
    receives the run's `RunHandle` (the local executor keeps it so that a cancel can stop the
    run: its child ends, and the thread's next run starts a fresh one; a cancel that comes
    after the run ended stops nothing). ``attempt`` names this attempt for `stop_run` (default:
    a name of its own, see `attempt_key`); a `stop_run` of it that came before its start (a
    Dask cancel racing the task) stops it at its start. The child dies with the thread
    that started it (a killed service or Dask worker leaves no run behind, see
    `service.worker`); on a Dask worker it also ends within `TASK_WATCH_S` once the worker no
    longer wants its task (its client, the service, killed), and it runs with a fixed
    PYTHONHASHSEED (a run's results do not depend on it; a safeguard).
    """
    from service.run_process import run_job

    key = attempt_key(spec, campaign) if attempt is None else attempt
    task = _dask_task()

    stop_asked: list[bool] = []  # kept across a second start (the first child had ended)

    def started(handle: RunHandle) -> None:
        with _RUNNING_LOCK:
            _RUNNING[key] = handle
            if _STOPPED.pop(key, None) is not None:
                stop_asked.append(True)
        if on_start is not None:
            on_start(handle)
        if stop_asked:
            handle.kill()  # cancelled before it started here
        elif task is not None:
            threading.Thread(
                target=_stop_when_unwanted, args=(*task, handle), name="fleetsafe-task-watch",
                daemon=True,
            ).start()  # fmt: skip

    job = {"spec": spec, "campaign": campaign, "parent": os.getpid()}
    try:
        return run_job(job, timeout_s=timeout_s, on_start=started)
    finally:
        with _RUNNING_LOCK:
            _RUNNING.pop(key, None)


_WANTED_TASK_STATES = frozenset({"executing", "long-running", "resumed"})
TASK_WATCH_S = 1.0
"""How often a run on a Dask worker checks that its task is still wanted [s]."""


def _dask_task() -> tuple[Any, Any] | None:
    """The Dask worker and the key of the task this thread executes; None outside a task."""
    try:
        from distributed import get_worker

        worker = get_worker()
        return worker, worker.get_current_task()
    except (ImportError, ValueError, KeyError):
        return None


def _stop_when_unwanted(worker: Any, task_key: Any, handle: RunHandle) -> None:
    """End the run's child once the worker no longer wants its task. A task that has started
    goes on when its client is gone (a service killed with kill -9: the scheduler releases
    what it asked for, and the worker marks the task cancelled but cannot interrupt its
    thread); without this its simulation would go on to its time limit, holding the slot."""
    while handle.poll() is None:
        ts = worker.state.tasks.get(task_key)
        if ts is None or ts.state not in _WANTED_TASK_STATES:
            log.info("run stopped: its Dask task is no longer wanted (%s)", task_key)
            handle.kill()
            return
        time.sleep(TASK_WATCH_S)


def run_key(spec: dict[str, Any], campaign: str) -> str:
    """What names one run of one campaign among those running (an equal spec of another
    campaign is another run)."""
    return json.dumps([campaign, spec], sort_keys=True)


def with_assist(spec: dict[str, Any]) -> dict[str, Any]:
    """``spec`` with its assist settings: its own, or where it has none this process's
    FLEETSAFE_ASSIST_* (`service.assist_config.submitter_assist`), so that the process that
    executes the run never uses its own environment (a Dask worker started with other
    values)."""
    if spec.get("assist") is not None:
        return spec
    from service.assist_config import submitter_assist

    return {**spec, "assist": submitter_assist().model_dump()}


def attempt_key(spec: dict[str, Any], campaign: str) -> str:
    """A name of one attempt at a run, unique to it: what `stop_run` stops. A stop is
    remembered for a while where the attempt is not running (on every other Dask worker); an
    attempt key never names the run's later attempts (a retry, or the run re-queued after a
    restart), which that memory would otherwise stop at their start."""
    return f"{run_key(spec, campaign)}#{uuid.uuid4().hex}"


_RUNNING: dict[str, RunHandle] = {}
"""`attempt_key` -> the handle of the job running it, in this process (a Dask worker's, or the
service's)."""
_STOPPED: dict[str, float] = {}
"""`attempt_key` -> when `stop_run` asked for it while it was not running here (yet): a run that
starts within `_STOP_HOLD_S` after that is stopped at its start."""
_STOP_HOLD_S = 120.0
_RUNNING_LOCK = threading.Lock()


def stop_run(key: str) -> bool:
    """Stop the attempt ``key`` (`attempt_key`) in this process: kill its child if it runs
    here, else remember the key for a while (what a cancel runs on every Dask worker:
    cancelling a Dask future does not stop a task that has started, and the task may be
    starting). True if a child was killed."""
    now = time.monotonic()
    with _RUNNING_LOCK:
        handle = _RUNNING.get(key)
        for k in [k for k, at in _STOPPED.items() if now - at > _STOP_HOLD_S]:
            del _STOPPED[k]
        if handle is None:
            _STOPPED[key] = now
    return handle.kill() if handle is not None else False


def stop_runs(keys: list[str]) -> int:
    """`stop_run` each key; return how many children were killed."""
    return sum(stop_run(k) for k in keys)


# --------------------------------------------------------------------------- executors
class Executor(Protocol):
    """Runs run specs somewhere and hands back futures of their results."""

    def submit(self, spec: dict[str, Any], campaign: str = "local") -> Future[dict[str, Any]]: ...

    def cancel(self, spec: dict[str, Any], campaign: str = "local") -> None:
        """Stop the run of this spec of this campaign if it is running (best effort; an equal
        spec of another campaign runs on)."""

    def shutdown(self) -> None: ...

    @property
    def workers(self) -> int: ...


class LocalExecutor:
    """A pool of worker threads, each running one child process at a time (default)."""

    def __init__(self, workers: int | None = None) -> None:
        self._workers = workers or usable_cores()
        self._pool = ThreadPoolExecutor(self._workers, thread_name_prefix="fleetsafe-run")
        self._procs: dict[str, RunHandle] = {}
        self._barriers: list[threading.Barrier] = []
        self._prestarts: list[Future[None]] = []
        self._lock = threading.Lock()
        self._closed = False
        """Set by `shutdown`: a run whose child starts after it is killed at once."""

    @property
    def workers(self) -> int:
        return self._workers

    def prestart(self, runs: int) -> None:
        """Start the warm run processes of as many worker threads as ``runs`` will use (at most
        `workers`) now, one per thread: each loads what a run needs while this process goes
        on, so that the first runs start warm. The runs' results do not depend on it. Call
        it before the first `submit` (its tasks wait for one another on the pool's threads,
        and runs submitted meanwhile wait behind them)."""
        n = min(runs, self._workers)
        if n <= 0 or self._closed:
            return
        with self._lock:
            together, tasks = prestart_threads(self._pool, n, closed=lambda: self._closed)
            self._barriers.append(together)
            self._prestarts.extend(tasks)

    def submit(self, spec: dict[str, Any], campaign: str = "local") -> Future[dict[str, Any]]:
        key = run_key(spec, campaign)
        job_spec = with_assist(spec)  # read now, in the submitting thread

        def keep(handle: RunHandle) -> None:
            with self._lock:
                closed = self._closed
                if not closed:
                    self._procs[key] = handle
            if closed:  # shut down while this run's child was starting: it goes too
                handle.kill()

        def job() -> dict[str, Any]:
            if self._closed:  # picked up after shutdown: start no child
                raise RuntimeError("the local executor was shut down")
            try:
                return run_in_child(job_spec, campaign=campaign, on_start=keep)
            finally:
                with self._lock:
                    self._procs.pop(key, None)

        return self._pool.submit(job)

    def cancel(self, spec: dict[str, Any], campaign: str = "local") -> None:
        with self._lock:
            handle = self._procs.get(run_key(spec, campaign))
        if handle is not None:
            handle.kill()  # only while that run is the one its child runs

    def shutdown(self) -> None:
        """Kill the runs' children (those starting now as well) and drop the queued runs."""
        with self._lock:
            self._closed = True
            handles = list(self._procs.values())
            barriers, prestarts = list(self._barriers), list(self._prestarts)
        for handle in handles:
            handle.kill()
        self._pool.shutdown(wait=False, cancel_futures=True)
        for together in barriers:
            together.abort()  # a prestart task cancelled in the queue cannot fill it
        wait(prestarts, timeout=PRESTART_WAIT_S)  # children of prestarts end with their task
        close_idle()  # the warm run processes waiting for a next run


DASK_RESULT_WAIT_S = 30.0
"""Longest wait [s] for a finished Dask future's result in its callback (the result is a small
dict already on a worker: milliseconds on a live cluster)."""


def settle_from_dask(fut: Future[dict[str, Any]], d: Any, *, closing: bool) -> None:
    """Hand a finished Dask future ``d``'s outcome to ``fut``; runs in Dask's callback thread.

    That thread is one per process, shared by every future of every client, and
    ``d.result()`` waits for a coroutine on its client's event loop. A client closed while the
    callback runs never runs it: without a limit the wait lasted for ever, and every later
    callback in the process waited behind it (a new executor's runs finished on the cluster,
    their futures never did; at exit, the interpreter waits for the thread). So an executor
    that is shutting down (``closing``) takes no result (the run is interrupted: RunFailed),
    and otherwise the wait is bounded by `DASK_RESULT_WAIT_S`."""
    if closing:
        fut.set_exception(RunFailed("the executor shut down before the run's result came"))
        return
    try:
        result = d.result(timeout=DASK_RESULT_WAIT_S)
    except BaseException as exc:
        fut.set_exception(exc)
    else:
        fut.set_result(result)


class DaskExecutor:
    """A Dask distributed cluster (`dask scheduler` + `dask worker`) at an address.

    Each run is one task (``pure=False``: never merged with an equal one) that starts the
    run's child process on a worker. A worker that dies (``kill -9``, a lost machine) takes its
    running tasks with it; the scheduler reschedules them on the workers left (the child
    process dies with its worker, see `service.worker`), so the run completes once, with the
    result it would have had. A task whose workers died ``distributed.scheduler.allowed-failures``
    times (default 3) fails with KilledWorker, which the dispatcher counts as a failed attempt.
    A future is released as soon as its result is taken, so the cluster keeps no finished
    result (a lost worker makes the scheduler recompute only what is still wanted).

    ``workers`` follows the cluster as workers join and leave (`dask worker` processes started
    or stopped, `docker compose up --scale worker=N`), refreshed at most every
    ``WORKERS_REFRESH_S``.
    """

    WORKERS_REFRESH_S = 2.0
    """Longest age of the cached worker count [s]."""

    def __init__(self, address: str) -> None:
        from distributed import Client

        self._client = Client(address, timeout=30)
        self._futures: dict[str, tuple[Any, str]] = {}
        """`run_key` -> the Dask future of its attempt in flight and the `attempt_key`."""
        self._lock = threading.Lock()
        self._closing = False
        """Set by `shutdown` before the client closes: the futures' callbacks then take no
        result (see `settle_from_dask`)."""
        self._workers = 1
        self._workers_at = -float("inf")
        self._refresh_workers()

    def _refresh_workers(self) -> None:
        try:
            info = self._client.scheduler_info(n_workers=-1)
        except Exception:  # scheduler unreachable for now: keep the last count
            return
        threads = sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values())
        self._workers = max(1, threads)
        self._workers_at = time.monotonic()

    @property
    def workers(self) -> int:
        """Worker threads of the cluster (at least 1): how many runs can be in flight."""
        if time.monotonic() - self._workers_at > self.WORKERS_REFRESH_S:
            self._refresh_workers()
        return self._workers

    def prestart(self, runs: int) -> None:
        """Nothing to start here: each Dask worker thread starts its run process on its
        first run (see `run_in_child`)."""

    def submit(self, spec: dict[str, Any], campaign: str = "local") -> Future[dict[str, Any]]:
        fut: Future[dict[str, Any]] = Future()
        key = run_key(spec, campaign)
        attempt = attempt_key(spec, campaign)  # not Dask's `key=`: the task's own name
        dfut = self._client.submit(
            run_in_child, with_assist(spec), campaign=campaign, attempt=attempt, pure=False
        )
        with self._lock:
            self._futures[key] = (dfut, attempt)

        def done(d: Any) -> None:
            try:
                settle_from_dask(fut, d, closing=self._closing)
            finally:
                with self._lock:
                    if self._futures.get(key, (None,))[0] is d:
                        del self._futures[key]
                d.release()

        dfut.add_done_callback(done)
        return fut

    def cancel(self, spec: dict[str, Any], campaign: str = "local") -> None:
        key = run_key(spec, campaign)
        with self._lock:
            entry = self._futures.pop(key, None)
        if entry is None:
            return
        dfut, attempt = entry
        dfut.cancel()  # a task not started yet never starts
        try:  # one that runs: its child is killed where it runs
            self._client.run(stop_run, attempt)
        except Exception as exc:  # best effort: the run's time limit still holds
            log.warning("cancel: could not reach the Dask workers: %s", exc)

    def worker_versions(self) -> dict[str, dict[str, Any]]:
        """What produces this cluster's results: `service.versions.code_versions` as each
        worker process reports it (its packages, the commit of its source tree; its own
        FLEETSAFE_ASSIST_* settings, which its runs do not use: they carry the submitter's),
        by worker address; empty when none answers."""
        from service.versions import code_versions

        try:
            got: dict[str, dict[str, Any]] = self._client.run(code_versions)
        except Exception as exc:  # a cluster gone: nothing to report
            log.warning("could not ask the Dask workers for their versions: %s", exc)
            return {}
        return got

    def shutdown(self) -> None:
        """Stop the runs still in flight where they run (a started task's child would go on
        after the client closes), then close the client."""
        with self._lock:
            attempts = [attempt for _, attempt in self._futures.values()]
            self._closing = True
        if attempts:
            try:
                self._client.run(stop_runs, attempts)
            except Exception as exc:  # best effort: the runs' time limit still holds
                log.warning("shutdown: could not reach the Dask workers: %s", exc)
        self._client.close()
