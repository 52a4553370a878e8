"""Child-process entry point of runs.

`python -m service.worker --serve` is a warm run process (what `service.campaign.run_in_child`
starts, see `service.run_process`): it reads one job {"spec": RunSpec, "campaign": id,
"parent": pid} per line on stdin and answers each with one line of JSON on stdout
({"summary": ..., "events": [...]}), running the simulations one after another (libsumo holds
one simulation at a time; each run starts and closes its own). It saves a run the
interpreter's start, the imports, numba's and the native reader's caches and the network's
tables (~2 s a run of the reference). Whatever else would write to stdout (SUMO's C++
included) goes to stderr. A run that fails ends the process with its reason on stderr and
exit code 1, so that nothing of a failed simulation is left for the next run; so does the end
of stdin. With ``--warm`` (a process started ahead of its first run, `service.run_process.prestart`)
it loads what a run needs (`warm_up`) before it reads the first job.

The process dies with the thread that started it (Linux: ``PR_SET_PDEATHSIG``; that thread
waits in `service.campaign.run_in_child` until the run ends, and a run whose parent is already
gone does not start): a Dask worker or a service killed with ``kill -9`` leaves no orphaned
simulation behind to publish telemetry for a run that is rescheduled.

Fault injection (a test hook; no effect unless set): the environment of the worker process
(inherited from the service or the Dask worker that starts it) may name runs that die inside
the simulation, as a SUMO crash would:

- ``FLEETSAFE_FAULT_RUN``: a glob (`fnmatch`) of run keys (`RunSpec.key`, e.g.
  ``motorway-hazards/p0.5/mu0.8/auto/s2``; ``*/s2`` matches seed 2 of any grid point); unset:
  no fault.
- ``FLEETSAFE_FAULT_KIND``: ``exit`` (``os._exit(70)``, the default) or ``segv`` (the process
  kills itself with SIGSEGV, as a crash in libsumo would end it).
- ``FLEETSAFE_FAULT_AT_STEP``: the simulation step (0.1 s each) at which it dies (default 10).
- ``FLEETSAFE_FAULT_PROBABILITY`` and ``FLEETSAFE_FAULT_SEED``: a matching run attempt dies
  with this probability (default 1), drawn from a generator seeded by (seed, run key, attempt
  number): the same settings hit the same attempts.
- ``FLEETSAFE_FAULT_TIMES`` with ``FLEETSAFE_FAULT_STATE_DIR``: only the first N attempts of
  each matching run are considered (later attempts run normally); attempts are counted by
  files created in that folder, so it must be shared by every process that runs attempts
  (processes on one machine).
"""

from __future__ import annotations

import ctypes
import fnmatch
import gc
import hashlib
import json
import os
import signal
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

FAULT_EXIT_CODE = 70
"""Exit status of a worker process that ``FLEETSAFE_FAULT_KIND=exit`` ends (EX_SOFTWARE)."""
_PR_SET_PDEATHSIG = 1


class FaultSettings(BaseSettings):
    """The fault-injection test hook (FLEETSAFE_FAULT_*; see the module docstring)."""

    model_config = SettingsConfigDict(env_prefix="FLEETSAFE_FAULT_", extra="ignore", frozen=True)

    run: str | None = None
    """Glob of the run keys hit; unset or empty: no fault."""
    kind: Literal["exit", "segv"] = "exit"
    """How the process dies: ``os._exit(70)`` or SIGSEGV."""
    at_step: Annotated[int, Field(ge=0, le=10_000_000)] = 10
    """Simulation step (0.1 s each) at which it dies [steps]."""
    probability: Annotated[float, Field(ge=0.0, le=1.0)] = 1.0
    """Probability that a matching attempt dies [0..1]."""
    seed: Annotated[int, Field(ge=0)] = 0
    """Seed of the draw."""
    times: Annotated[int, Field(ge=1, le=1000)] | None = None
    """Only the first N attempts of a matching run are considered (needs ``state_dir``)."""
    state_dir: Path | None = None
    """Folder counting the attempts of matching runs (shared by the processes that run them)."""


@dataclass(frozen=True)
class Fault:
    """A planned death of this process at a simulation step."""

    kind: Literal["exit", "segv"]
    at_step: int

    def on_step(self, step_index: int) -> None:
        """Called at every simulation step; ends the process at ``at_step``."""
        if step_index < self.at_step:
            return
        print(
            f"fault injection: the worker process dies ({self.kind}) at step {step_index}",
            file=sys.stderr,
            flush=True,
        )
        if self.kind == "segv":
            signal.signal(signal.SIGSEGV, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGSEGV)
        os._exit(FAULT_EXIT_CODE)


def _attempt_number(state_dir: Path, key: str) -> int:
    """This attempt's number (0, 1, ...) for the run ``key``, claimed atomically in the folder."""
    state_dir.mkdir(parents=True, exist_ok=True)
    stem = hashlib.sha256(key.encode()).hexdigest()[:32]
    n = 0
    while True:
        try:
            fd = os.open(state_dir / f"{stem}.{n}", os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            n += 1
            continue
        os.write(fd, key.encode())
        os.close(fd)
        return n


def plan_fault(key: str, settings: FaultSettings | None = None) -> Fault | None:
    """The fault this attempt of the run ``key`` meets, or None (the usual case)."""
    s = settings or FaultSettings()
    if not s.run or not fnmatch.fnmatchcase(key, s.run):
        return None
    if s.times is not None and s.state_dir is None:
        raise ValueError("FLEETSAFE_FAULT_TIMES needs FLEETSAFE_FAULT_STATE_DIR (a folder)")
    attempt = _attempt_number(s.state_dir, key) if s.state_dir is not None else 0
    if s.times is not None and attempt >= s.times:
        return None
    if s.probability < 1.0:
        import numpy as np

        digest = hashlib.sha256(f"{s.seed}\0{key}\0{attempt}".encode()).digest()
        draw = np.random.default_rng(int.from_bytes(digest[:8], "little")).random()
        if draw >= s.probability:
            return None
    return Fault(kind=s.kind, at_step=s.at_step)


def die_with_parent() -> None:
    """Ask the kernel to kill this process when its parent dies (Linux; elsewhere nothing)."""
    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass


class _ParentGone(RuntimeError):
    """The process that asked for the run has ended (a run is not started for nobody)."""


def _execute(job: dict[str, Any]) -> dict[str, Any]:
    """One job: check the parent, plan the fault hook, run."""
    from service.campaign import RunSpec, execute_run

    parent = job.get("parent")
    if parent is not None and os.getppid() != int(parent):
        raise _ParentGone("the process that started the run is gone")
    key = RunSpec.model_validate(job["spec"]).key()
    try:
        settings = FaultSettings()
    except ValidationError as exc:
        msgs = "; ".join(
            "FLEETSAFE_FAULT_" + "_".join(str(p) for p in e["loc"]).upper() + f": {e['msg']}"
            for e in exc.errors()
        )
        raise ValueError(f"invalid fault-injection settings: {msgs}") from None
    fault = plan_fault(key, settings)
    on_step: Callable[[int], None] | None = fault.on_step if fault else None
    return execute_run(job["spec"], campaign=job.get("campaign", "local"), on_step=on_step)


def _fail(exc: Exception) -> int:
    msg = str(exc) if isinstance(exc, _ParentGone) else f"{type(exc).__name__}: {exc}"
    print(f"run failed: {msg}", file=sys.stderr, flush=True)
    return 1


def warm_up() -> None:
    """What a run loads on its first call, loaded now: the run's modules, libsumo, the native
    reader and every compiled kernel (from numba's cache, or compiled; ~2-4 s). For a process
    started ahead of its first run (``--warm``), while it waits. A failure here is only
    printed on stderr: the run that needs the part fails with its own error (and the
    parent shows the child's last stderr lines with it)."""
    try:
        import service.run_output
        import service.telemetry
        import service.traffic  # noqa: F401  (with it the scenario, the assist, numpy, pandas)
        from service import compiled, native_read
        from service.sumo_adapter import _backend

        _backend(False)  # libsumo
        native_read.load()
        compiled.warm()
    except Exception as exc:
        print(f"warm-up: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)


def serve(*, warm: bool = False) -> int:
    """The warm run process: one job per stdin line, one JSON result per stdout line
    (``warm``: `warm_up` first, before reading the first job)."""
    answers = os.fdopen(os.dup(1), "w", encoding="utf-8")
    os.dup2(2, 1)  # the rest of this process's stdout, C++ included, goes to stderr
    if warm:
        warm_up()
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            out = _execute(json.loads(line))
        except Exception as exc:
            return _fail(exc)
        answers.write(json.dumps(out) + "\n")
        answers.flush()
    return 0


def main(argv: list[str] | None = None) -> int:
    die_with_parent()
    args = sys.argv[1:] if argv is None else argv
    if args not in (["--serve"], ["--serve", "--warm"]):
        print("usage: python -m service.worker --serve [--warm]", file=sys.stderr)
        return 2
    from service.allocator import choice, not_loaded

    problem = not_loaded()
    if problem is not None:
        if choice() == "mimalloc":  # checked by the parent (`child_environment`)
            print(f"run failed: FLEETSAFE_ALLOCATOR=mimalloc: {problem}", file=sys.stderr)
            return 1  # no run without the allocator asked for
        print(f"warning: {problem}; running under the system's malloc", file=sys.stderr)
    return serve(warm=args[1:] == ["--warm"])


if __name__ == "__main__":
    code = main()
    # Frozen out of the garbage collector's reach, the objects still alive are not walked at
    # the exit (~0.3 s of CPU after a warm-up, while the campaign's own end runs, ~0.05 s).
    gc.freeze()
    raise SystemExit(code)
