"""Warm run processes: the child processes that execute runs, kept for a thread's next runs.

libsumo holds one simulation per process at a time, so runs execute in child processes
(`python -m service.worker --serve`). Starting one costs ~2 s on the reference run beside
the run's ~3.6 s: the interpreter and the imports, numba's cache of the compiled kernels, the
native reader, the scenario's network tables and the first SUMO start. Each thread that runs
runs (a local executor's worker thread, a Dask worker's task thread) therefore keeps its child
for the next run and sends it one job after the other. The results are the same as in a fresh
process: a run depends only on its spec (a test runs one after others in a warm process and
alone in a fresh one and compares every value).

A child is replaced (the next run starts a fresh one) when:
- its run failed, timed out or was cancelled (the child has ended: nothing of a failed
  simulation is left for the next run);
- the parent's ``FLEETSAFE_*`` settings changed since it started (the child reads them;
  other variables that change in the parent, as libraries set their own, do not count:
  `settings_of`);
- it has run `runs_per_process` runs (``FLEETSAFE_RUNS_PER_PROCESS``, default
  `RUNS_PER_PROCESS`; 1: a fresh process for every run).

A thread may start its child ahead of its first run (`prestart`; the service does so for
every local worker at its start, `campaign run` and `regress` for as many as their runs will
use): the child loads what a run needs while the parent does its own start.

Every child dies with the thread that started it (``PR_SET_PDEATHSIG``, see `service.worker`)
and ends when its stdin closes; `close_idle` ends the idle ones now (an executor's shutdown).
"""

from __future__ import annotations

import collections
import contextlib
import itertools
import json
import logging
import os
import subprocess
import sys
import threading
from collections.abc import Callable
from concurrent.futures import Executor, Future
from pathlib import Path
from typing import Any

RUNS_PER_PROCESS = 50
"""Runs one child executes before it is replaced (a bound on whatever a simulation leaves in
memory), unless ``FLEETSAFE_RUNS_PER_PROCESS`` says otherwise."""
_RUNS_PER_PROCESS_MAX = 100_000
_STDERR_LINES = 50
"""Lines of a child's stderr kept for the reason of a failure."""
_CLOSE_WAIT_S = 5.0

ROOT = str(Path(__file__).resolve().parent.parent)


class RunFailed(RuntimeError):
    """A run's child process failed; the message carries its reason."""


def runs_per_process(environ: dict[str, str] | None = None) -> int:
    """``FLEETSAFE_RUNS_PER_PROCESS`` (1..100000), or `RUNS_PER_PROCESS` when unset."""
    env = os.environ if environ is None else environ
    text = env.get("FLEETSAFE_RUNS_PER_PROCESS", "").strip()
    if not text:
        return RUNS_PER_PROCESS
    try:
        n = int(text)
    except ValueError:
        n = 0
    if not 1 <= n <= _RUNS_PER_PROCESS_MAX:
        raise RunFailed(
            f"FLEETSAFE_RUNS_PER_PROCESS={text!r}: must be an integer from 1 to "
            f"{_RUNS_PER_PROCESS_MAX} (1: a fresh process for every run)"
        )
    return n


def child_environment() -> dict[str, str]:
    """The environment a child runs with: this process's, with the project importable, a
    fixed string-hash seed (a run's results do not depend on it: a safeguard) and the memory
    allocator of ``FLEETSAFE_ALLOCATOR`` preloaded (`service.allocator`; RunFailed naming
    the variable for a bad value)."""
    from service.allocator import AllocatorError, preloaded

    env = dict(os.environ)
    env["PYTHONPATH"] = ROOT + os.pathsep + env.get("PYTHONPATH", "")
    env["PYTHONHASHSEED"] = "0"
    try:
        return preloaded(env)
    except AllocatorError as exc:
        raise RunFailed(str(exc)) from None


def settings_of(env: dict[str, str]) -> dict[str, str]:
    """The part of an environment whose change replaces a warm child: the ``FLEETSAFE_*``
    settings its runs read (any case, as pydantic-settings reads them). The packages the
    parent imports set variables of their own as they load (polars its allocator's
    ``_RJEM_MALLOC_CONF``, sumolib ``SUMO_HOME`` and ``PROJ_LIB``), the values a child
    sets for itself, so a change of any other variable is not a reason: a child keeps the
    environment it started with."""
    return {k.upper(): v for k, v in env.items() if k.upper().startswith("FLEETSAFE_")}


class RunHandle:
    """One job in a warm child, for whoever may stop it (a cancel): `kill` ends the child only
    while this job is the one it runs, never a later job of the same child."""

    def __init__(self, rp: RunProcess, token: int) -> None:
        self._rp, self._token = rp, token
        self.pid = rp.proc.pid

    def poll(self) -> int | None:
        """None while this job runs; otherwise the child's exit status (or 0: job over)."""
        return None if self._rp.running(self._token) else (self._rp.proc.poll() or 0)

    def kill(self) -> bool:
        """End the child if it still runs this job; True if it did."""
        return self._rp.kill_job(self._token)


class RunProcess:
    """One warm child: runs one job at a time, in the order they are sent."""

    def __init__(self, env: dict[str, str], *, warm: bool = False) -> None:
        self.env = env
        self.runs = 0
        """Runs it has finished."""
        self.busy = False
        self.closed = False
        self._timed_out = False
        self._job_lock = threading.Lock()
        self._job = 0  # the token of the job in progress, 0: none
        self._tokens = itertools.count(1)
        self._killed = 0  # the token of a job whose child `kill_job` ended
        self._stderr: collections.deque[str] = collections.deque(maxlen=_STDERR_LINES)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "service.worker", "--serve", *(["--warm"] if warm else [])],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            errors="replace",  # whatever bytes SUMO writes to stderr, its reader goes on
            cwd=ROOT,
            env=env,
        )
        self._drain = threading.Thread(
            target=self._read_stderr, name="fleetsafe-run-stderr", daemon=True
        )
        self._drain.start()

    def _read_stderr(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self._stderr.append(line.rstrip("\n"))

    def alive(self) -> bool:
        return not self.closed and self.proc.poll() is None

    def running(self, token: int) -> bool:
        with self._job_lock:
            return self._job == token

    def kill_job(self, token: int) -> bool:
        """Kill the child if job ``token`` is the one in progress (atomic with the job's end:
        a cancel arriving after its result never hits the child's next job)."""
        with self._job_lock:
            if self._job != token or self.proc.poll() is not None:
                return False
            self._killed = token
            self.proc.kill()
            return True

    def run(
        self,
        job: dict[str, Any],
        timeout_s: float,
        on_start: Callable[[RunHandle], None] | None = None,
    ) -> dict[str, Any] | None:
        """Send one job and wait for its result. None: the child had ended before it took
        the job (nothing started; send it to a fresh one). RunFailed: the run failed, timed
        out or its child was killed (the child has ended). ``on_start`` gets the job's
        `RunHandle` before the job is sent."""
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self._stderr.clear()
        with self._job_lock:
            self._job = token = next(self._tokens)
        try:
            if on_start is not None:
                on_start(RunHandle(self, token))
            try:
                self.proc.stdin.write(json.dumps(job) + "\n")
                self.proc.stdin.flush()
            except (BrokenPipeError, OSError, ValueError):
                self.close()
                if self._killed == token:
                    raise RunFailed("the run was stopped before it started") from None
                return None
            timer = threading.Timer(timeout_s, self._expire, (token,))
            timer.daemon = True
            timer.start()
            try:
                line = self.proc.stdout.readline()
            finally:
                timer.cancel()
        finally:
            with self._job_lock:
                self._job = 0
        if line:
            try:
                out: dict[str, Any] = json.loads(line)
            except json.JSONDecodeError:
                self.close()
                raise RunFailed("the worker process printed no result") from None
            self.runs += 1
            return out
        self.proc.wait()
        self._drain.join(_CLOSE_WAIT_S)
        self.closed = True
        if self._timed_out:
            raise RunFailed(f"the run exceeded its time limit of {timeout_s:g} s")
        code = self.proc.returncode
        tail = [ln for ln in self._stderr if ln.strip()][-3:]
        reason = " | ".join(tail)
        how = (
            f"the worker process died (signal {-code})"
            if code < 0
            else f"the worker process exited with code {code}"
        )
        raise RunFailed(f"{how}: {reason}" if reason else how)

    def _expire(self, token: int) -> None:
        with self._job_lock:
            if self._job != token or self.proc.poll() is not None:
                return  # that job is over: the child may be running the next one
            self._timed_out = True
            self.proc.kill()

    def close(self) -> None:
        """End the child: its stdin closed (it exits between runs), killed if it lingers. One
        that has taken no job yet is killed at once (it may still be warming up, and has
        nothing to finish)."""
        self.closed = True
        if self.runs == 0 and self._job == 0 and self.proc.poll() is None:
            self.proc.kill()
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
        except OSError:
            pass
        try:
            self.proc.wait(_CLOSE_WAIT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        if self.proc.stdout is not None:
            self.proc.stdout.close()


_local = threading.local()
_lock = threading.Lock()
_every: set[RunProcess] = set()


def _retire(rp: RunProcess) -> None:
    """Forget a child and end it (what has ended already is only reaped)."""
    with _lock:
        _every.discard(rp)
    rp.close()


def _take(env: dict[str, str], limit: int, *, warm: bool = False) -> RunProcess:
    """This thread's warm child for a run under ``env``, started or replaced as needed
    (``warm``: a child started here loads what a run needs before its first job)."""
    rp: RunProcess | None = getattr(_local, "proc", None)
    if rp is not None:
        with _lock:
            if rp.alive() and settings_of(rp.env) == settings_of(env) and rp.runs < limit:
                rp.busy = True
                return rp
        _retire(rp)
    rp = _local.proc = RunProcess(env, warm=warm)
    with _lock:
        rp.busy = True
        _every.add(rp)
    return rp


def prestart() -> None:
    """Start this thread's warm child now, ahead of its first run, if it has none that a run
    could take: the child loads what a run needs while it waits (``service.worker --warm``),
    so that the thread's first run starts warm (`service.campaign.LocalExecutor.prestart`
    calls it on the threads that its runs will use)."""
    env = child_environment()
    rp = _take(env, runs_per_process(env), warm=True)
    with _lock:
        rp.busy = False


PRESTART_WAIT_S = 10.0
"""Longest wait [s] of `prestart_threads`' tasks for one another (starting a child takes
milliseconds)."""

log = logging.getLogger("fleetsafe.run_process")


def prestart_threads(
    pool: Executor, n: int, *, closed: Callable[[], bool] = lambda: False
) -> tuple[threading.Barrier, list[Future[None]]]:
    """`prestart` on ``n`` threads of ``pool`` (a local executor's, a Dask worker's), one
    child per thread: ``n`` tasks that wait for one another (a pool thread done with its task
    would take the next one). A failure is logged; the runs then start their own children and
    fail with their errors. ``closed``: the owner shut down (no child is started, and one
    started meanwhile ends with its task). Returns the barrier (abort it to release the tasks)
    and the tasks."""
    together = threading.Barrier(n)

    def start() -> None:
        if closed():
            return
        try:
            prestart()
        except Exception as exc:
            log.warning("could not prestart a warm run process: %s", exc)
        finally:
            with contextlib.suppress(threading.BrokenBarrierError):
                together.wait(PRESTART_WAIT_S)
            if closed():
                close_own()

    return together, [pool.submit(start) for _ in range(n)]


def close_own() -> None:
    """End this thread's warm child if it has one that runs nothing."""
    rp: RunProcess | None = getattr(_local, "proc", None)
    if rp is None:
        return
    with _lock:
        if rp.busy:
            return
    _retire(rp)


def run_job(
    job: dict[str, Any],
    *,
    timeout_s: float,
    on_start: Callable[[RunHandle], None] | None = None,
) -> dict[str, Any]:
    """Execute one job in this thread's warm child (see the module docstring). ``on_start``
    gets the job's `RunHandle` (its `kill` stops this job only)."""
    env = child_environment()
    limit = runs_per_process(env)
    for _ in range(2):  # a child that had ended unseen gets one fresh successor
        rp = _take(env, limit)
        try:
            out = rp.run(job, timeout_s, on_start)
        except BaseException:
            _retire(rp)
            raise
        finally:
            rp.busy = False
        if out is None or rp.runs >= limit:
            _retire(rp)
        if out is not None:
            return out
    raise RunFailed("the worker process ended before it took the run")


def close_idle() -> int:
    """End every idle warm child of this process now; return how many were ended."""
    with _lock:
        idle = [rp for rp in _every if not rp.busy]
        for rp in idle:
            _every.discard(rp)
            rp.closed = True
    for rp in idle:
        rp.close()
    return len(idle)


def warm_processes() -> list[int]:
    """Process ids of this process's warm children (diagnostics, tests)."""
    with _lock:
        return [rp.proc.pid for rp in _every if rp.alive()]
