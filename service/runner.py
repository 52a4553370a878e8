"""The campaign dispatcher: claims queued runs from the store and feeds an executor.

The same code path serves the REST service and `fleetsafe campaign run` (in-process): runs are
claimed atomically from the store, executed by the executor (a local pool or Dask), and their
results committed atomically; a run that fails is re-queued until ``max_attempts``, then marked
failed with its reason. After a crash, `Store.requeue_interrupted` puts runs that were running
back in the queue; a run already committed is never committed twice.

A graceful stop (`CampaignRunner.stop` with ``grace_s``, what the service does on SIGTERM) stops
claiming, lets the running runs finish for up to ``grace_s`` and puts those still running back
in the queue without counting the attempt (`Store.requeue_runs`); their processes are then
killed by the executor's shutdown and their failures ignored.

Store outages (a database locked by another connection for longer than its busy timeout, a
full disk) never stop the dispatcher: an error of the store or the executor in a dispatch step
is logged and the step is tried again at the next poll, waiting longer (``poll_s`` doubled per
failed step, up to ``max_backoff_s``) while the errors repeat. A run whose result (or failure
reason) cannot be committed keeps it in memory and the dispatcher commits it when the store
works again (same backoff); meanwhile the run still counts as in flight (`inflight`), so the
executor is not given more runs than it has workers. `healthy` and `last_error` tell whether
the last dispatch step and every commit succeeded.

Every run's start and end is logged (logger "fleetsafe.runner") with ``campaign_id``,
``run_id``, ``run_key``, ``attempt``, and at the end ``outcome`` (done, failed, retried,
interrupted) and ``duration_s``; ``on_run_end(outcome, duration_s)`` feeds the metrics. Store
errors are logged at warning when they start, then at most every ``WARN_EVERY_S`` while they
last, and at info when the store works again.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from typing import Any

from service.campaign import CampaignSpec, Executor, expand
from service.store import Store, StoreError

log = logging.getLogger("fleetsafe.runner")

MAX_ATTEMPTS = 3
"""Attempts per run before it is marked failed."""
MAX_BACKOFF_S = 5.0
"""Longest wait between two dispatch steps while the store (or the executor) fails [s]."""
WARN_EVERY_S = 60.0
"""While the same failure repeats, it is logged at warning at most this often [s]."""


def submit_campaign(store: Store, spec: CampaignSpec) -> str:
    """Record a campaign and its grid of queued runs; return its id. Every run records this
    process's assist settings (`RunSpec.assist`): the campaign's runs use them wherever and
    whenever they execute."""
    from service.assist_config import submitter_assist

    assist = submitter_assist()
    runs = [
        (rs.key(), rs.model_copy(update={"assist": assist}).model_dump()) for rs in expand(spec)
    ]
    return store.create_campaign(name=spec.name, spec=spec.model_dump(), runs=runs)


@dataclass
class _Commit:
    """What a finished run attempt writes to the store: its result, or its failure."""

    run: dict[str, Any]
    duration_s: float
    abandoned: bool
    outcome: str
    """done, retried or failed."""
    result: dict[str, Any] | None = None
    """The executor's result (``summary``, ``events``) when the run succeeded."""
    error: str = ""
    """The failure's reason otherwise."""
    tries: int = 0
    """Failed tries to commit it."""
    warned_at: float = field(default=-float("inf"))


def _describe(exc: BaseException) -> str:
    return str(exc) or type(exc).__name__


class CampaignRunner:
    """Keeps the executor busy with queued runs until stopped."""

    def __init__(
        self,
        *,
        store: Store,
        executor: Executor,
        max_attempts: int = MAX_ATTEMPTS,
        poll_s: float = 0.2,
        max_backoff_s: float = MAX_BACKOFF_S,
        on_progress: Callable[[str, dict[str, int]], None] | None = None,
        on_run_end: Callable[[str, float], None] | None = None,
        campaigns: list[str] | None = None,
    ) -> None:
        self.campaigns = None if campaigns is None else list(campaigns)
        """Only these campaigns' runs are claimed (in this order), e.g. the one a CLI command
        submitted: queued runs of other campaigns in the same store are left to their own
        dispatcher. None: every campaign's (the service)."""
        self.on_progress = on_progress
        self.on_run_end = on_run_end
        self.store = store
        self.executor = executor
        self.max_attempts = max_attempts
        self.poll_s = poll_s
        self.max_backoff_s = max_backoff_s
        self._inflight: dict[int, Future[dict[str, Any]]] = {}
        self._specs: dict[int, tuple[str, dict[str, Any]]] = {}
        self._started: dict[int, float] = {}
        self._abandoned: set[int] = set()
        self._uncommitted: dict[int, _Commit] = {}
        """Finished runs whose result the store refused so far (their ids stay in _inflight)."""
        self._commit_lock = threading.Lock()  # one thread at a time retries the commits
        self._step_failures = 0  # consecutive failed dispatch steps
        self._step_warned_at = -float("inf")
        self._step_error: str | None = None
        self._commit_error: str | None = None
        self._idle = threading.Condition(threading.Lock())
        self._ends = 0  # under _idle: bumped after each run end handled here (`run_ends`)
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(
                target=self._loop, name="fleetsafe-dispatch", daemon=True
            )
            self._thread.start()

    def stop(self, *, grace_s: float = 0.0) -> list[int]:
        """Stop dispatching; wait up to ``grace_s`` [s] for the running runs to finish, then put
        those still running back in the queue (attempt not counted). Returns their ids.

        With ``grace_s`` 0 (the default) nothing is waited for and nothing is requeued here:
        the runs still running stay "running" in the store (the failure the executor's
        shutdown gives them, killing their processes, is not recorded as theirs: no error, no
        run failed) and `Store.requeue_interrupted` at the next start puts them back in the
        queue, the attempt they started with counted, as after a crash.

        Results that the store refused so far are tried again during the grace. A result still
        not committed when the grace ends (or at a stop without grace) is given up: its run is
        left as the store has it, "running", not requeued here, and `Store.requeue_interrupted`
        at the next start puts it back in the queue (it runs again). The same holds for the
        runs to requeue if the store refuses `Store.requeue_runs` (their ids are returned all
        the same).
        """
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None
        if grace_s <= 0:
            with self._lock:
                self._abandoned.update(set(self._inflight) - set(self._uncommitted))
            self._log_uncommitted_at_stop()
            return []
        deadline = time.monotonic() + grace_s
        next_try, tries = time.monotonic(), 0
        while time.monotonic() < deadline:
            with self._lock:
                busy = len(self._inflight)
                waiting = len(self._uncommitted)
            if not busy:
                break
            if waiting and time.monotonic() >= next_try:
                if not self._retry_commits():
                    tries += 1
                    next_try = time.monotonic() + self._backoff_s(tries)
                continue
            with self._idle:
                self._idle.wait(min(0.1, max(0.0, deadline - time.monotonic())))
        with self._lock:
            left = sorted(set(self._inflight) - set(self._uncommitted))
            self._abandoned.update(left)
        self._log_uncommitted_at_stop()
        if left:
            try:
                n = self.store.requeue_runs(left, reason="re-queued: the service shut down")
            except StoreError as exc:
                log.warning(
                    "shutdown: %d running run(s) not re-queued (they stay running until the "
                    "next start re-queues them): %s",
                    len(left),
                    exc,
                    extra={"run_ids": left, "error": str(exc)},
                )
                return left
            log.warning(
                "shutdown: %d running run(s) re-queued after a grace of %g s",
                n,
                grace_s,
                extra={"run_ids": left},
            )
        else:
            log.info("shutdown: no run was left running")
        return left

    def wake(self) -> None:
        """New work was queued: dispatch now rather than at the next poll."""
        self._wake.set()

    @property
    def inflight(self) -> int:
        """Runs launched and not yet recorded: running, or finished with a result that waits to
        be committed (`uncommitted`)."""
        with self._lock:
            return len(self._inflight)

    @property
    def uncommitted(self) -> int:
        """Finished runs whose result (or failure) the store refused so far; retried."""
        with self._lock:
            return len(self._uncommitted)

    @property
    def last_error(self) -> str | None:
        """The store's (or the executor's) error while the dispatcher cannot do its work: its
        last dispatch step failed or a result waits to be committed. None when healthy."""
        with self._lock:
            if self._step_error is not None:
                return self._step_error
            return self._commit_error if self._uncommitted else None

    @property
    def healthy(self) -> bool:
        """The last dispatch step succeeded and no result waits to be committed."""
        return self.last_error is None

    # ------------------------------------------------------------------ dispatching
    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                ok = self._step()
            except Exception as exc:
                ok = False
                self._step_failed(exc)
            else:
                self._step_succeeded(ok)
            if ok:
                self._wake.wait(self.poll_s)
            else:  # back off: a wake (a run that ended, new work) does not cut it short
                self._stop.wait(self._backoff_s(self._step_failures))
            self._wake.clear()

    def _step(self) -> bool:
        """Commit what waits, stop cancelled runs, fill the executor. False: something failed
        and was logged (raises on a store or executor error)."""
        ok = self._retry_commits()
        self._stop_cancelled()
        free = self.executor.workers - self.inflight
        for cid in [None] if self.campaigns is None else self.campaigns:
            if free <= 0 or self._stop.is_set():
                break
            claimed = self.store.claim_runs(limit=free, campaign_id=cid)
            if self._stop.is_set() and claimed:
                # Stopped while the claim waited on the store (stop() waits only so long):
                # back in the queue, the attempt not counted, nothing launched.
                ids = [run["id"] for run in claimed]
                self.store.requeue_runs(ids, reason="re-queued: the dispatcher stopped")
                log.info("claimed as the dispatcher stopped: re-queued", extra={"run_ids": ids})
                break
            for run in claimed:
                ok = self._launch(run) and ok
                free -= 1
        return ok

    def _backoff_s(self, failures: int) -> float:
        if failures <= 0:
            return self.poll_s
        return min(self.max_backoff_s, max(self.poll_s, 0.01) * 2.0 ** min(failures, 30))

    def _step_failed(self, exc: Exception) -> None:
        self._step_failures += 1
        error = _describe(exc)
        with self._lock:
            self._step_error = error
        now = time.monotonic()
        extra = {"error": error, "failures": self._step_failures}
        exc_info = None if isinstance(exc, StoreError) else exc  # a bug: show where
        if self._step_failures == 1 or now - self._step_warned_at >= WARN_EVERY_S:
            self._step_warned_at = now
            log.warning(
                "dispatch failed (%d in a row; trying again in %g s): %s",
                self._step_failures,
                self._backoff_s(self._step_failures),
                error,
                extra=extra,
                exc_info=exc_info,
            )
        else:
            log.debug("dispatch failed again: %s", error, extra=extra)

    def _step_succeeded(self, ok: bool) -> None:
        """A dispatch step ran through; ``ok`` False: a commit or a launch failed (each logged
        its own failure), so the next step still backs off."""
        with self._lock:
            had_error = self._step_error is not None
            self._step_error = None
        if had_error:
            log.info(
                "dispatch works again after %d failed step(s)",
                self._step_failures,
                extra={"failures": self._step_failures},
            )
            self._step_warned_at = -float("inf")
        self._step_failures = 0 if ok else self._step_failures + 1

    @staticmethod
    def _ctx(run: dict[str, Any], **more: Any) -> dict[str, Any]:
        return {
            "campaign_id": run["campaign_id"],
            "run_id": run["id"],
            "run_key": run["key"],
            "attempt": run["attempts"],
            **more,
        }

    def _launch(self, run: dict[str, Any]) -> bool:
        """Hand a claimed run to the executor. One the executor refuses is a failed attempt (its
        reason recorded, retried as any failure); returns False then."""
        log.info("run started", extra=self._ctx(run))
        with self._lock:
            self._started[run["id"]] = time.monotonic()
        ok = True
        try:
            fut = self.executor.submit(run["spec"], run["campaign_id"])
        except Exception as exc:
            ok = False
            log.warning(
                "the executor refused a run: %s",
                _describe(exc),
                extra=self._ctx(run, error=_describe(exc)),
            )
            fut = Future[dict[str, Any]]()
            fut.set_exception(RuntimeError(f"the executor refused the run: {_describe(exc)}"))
        with self._lock:
            self._inflight[run["id"]] = fut
            self._specs[run["id"]] = (run["campaign_id"], run["spec"])
        fut.add_done_callback(functools.partial(self._finished, run))
        return ok

    def _finished(self, run: dict[str, Any], fut: Future[dict[str, Any]]) -> None:
        with self._lock:
            duration_s = time.monotonic() - self._started.pop(run["id"], time.monotonic())
            abandoned = run["id"] in self._abandoned
        kept: _Commit | None = None
        try:
            commit = self._record(run, fut, abandoned=abandoned, duration_s=duration_s)
            if commit is None:
                self._ended(run, "interrupted", duration_s, abandoned=abandoned)
            elif not self._commit(commit):
                kept = commit
        except Exception as exc:  # a bug: never out of the executor's callback unseen
            log.exception("run end not recorded", extra=self._ctx(run))
            if not abandoned:  # an abandoned run is back in the queue: it runs again
                self._fail_unrecorded(run, exc)
        finally:
            # Only now, after this callback's last use of the store: a graceful stop waits for
            # it, and the store must not be closed under a query of this thread.
            with self._lock:
                # Only this attempt's: once a failure is committed as a retry, the dispatcher
                # may already have launched the next attempt under the same run id.
                if kept is not None:  # still in flight until the dispatcher commits it
                    self._uncommitted[run["id"]] = kept
                if self._inflight.get(run["id"]) is fut:
                    self._specs.pop(run["id"], None)  # finished: nothing left to cancel
                    if kept is None:
                        self._inflight.pop(run["id"], None)
            with self._idle:
                self._ends += 1
                self._idle.notify_all()
        self._wake.set()

    def _fail_unrecorded(self, run: dict[str, Any], exc: Exception) -> None:
        """Fail a run whose end could not be recorded (a bug: a result of another shape, a value
        the store cannot write), with the reason: left "running" in the store, its campaign
        would never end and whoever waits for it would wait for ever. Only the attempt that
        ended, while the store still has it running (not a retry launched meanwhile)."""
        try:
            now = self.store.get_run(run["id"])
            if now is None or now["status"] != "running" or now["attempts"] != run["attempts"]:
                return
            self.store.fail_run(
                run["id"],
                error=f"its end could not be recorded: {type(exc).__name__}: {exc}",
                retry=False,
            )
        except Exception:
            log.exception("run left running in the store", extra=self._ctx(run))

    def _ended(
        self, run: dict[str, Any], outcome: str, duration_s: float, *, abandoned: bool
    ) -> None:
        if self.on_run_end is not None:
            try:
                self.on_run_end(outcome, duration_s)
            except Exception:  # metrics are best effort
                pass
        if not abandoned:
            try:
                self._report_progress(run)
            except StoreError as exc:  # progress is best effort
                log.debug("no progress report: %s", exc, extra=self._ctx(run, error=str(exc)))

    def _report_progress(self, run: dict[str, Any]) -> None:
        if self.on_progress is None:
            return
        c = self.store.get_campaign(run["campaign_id"])
        if c is None:
            return
        if c["status"] in ("done", "failed") and not (
            c["counts"]["queued"] or c["counts"]["running"]
        ):
            log.info(
                "campaign finished",
                extra={"campaign_id": c["id"], "status": c["status"], **c["counts"]},
            )
        try:
            self.on_progress(c["id"], dict(c["counts"]))
        except Exception:  # progress is best effort: it never stops the campaign
            pass

    def _record(
        self,
        run: dict[str, Any],
        fut: Future[dict[str, Any]],
        *,
        abandoned: bool,
        duration_s: float,
    ) -> _Commit | None:
        """What to commit of a run's result or failure; None: nothing (interrupted)."""
        try:
            result = fut.result()
        except Exception as exc:
            if abandoned:  # stopped by a graceful shutdown: already back in the queue
                log.info("run interrupted", extra=self._ctx(run, outcome="interrupted"))
                return None
            retry = run["attempts"] < self.max_attempts
            return _Commit(
                run=run,
                duration_s=duration_s,
                abandoned=abandoned,
                outcome="retried" if retry else "failed",
                error=_describe(exc),
            )
        return _Commit(
            run=run, duration_s=duration_s, abandoned=abandoned, outcome="done", result=result
        )

    def _commit(self, c: _Commit) -> bool:
        """Write a run's result or failure, log it, report its end. False: the store refused it
        (logged, rate-limited); keep it and try again."""
        run, duration_s = c.run, round(c.duration_s, 3)
        try:
            if c.result is None:
                self.store.fail_run(run["id"], error=c.error, retry=c.outcome == "retried")
            else:
                fresh = self.store.finish_run(
                    run["id"], summary=c.result["summary"], events=c.result["events"]
                )
        except StoreError as exc:
            if c.abandoned and c.result is not None:
                # finished just as the service stopped: the run is queued again and will rerun
                log.warning(
                    "run result not stored at shutdown", extra=self._ctx(run, error=str(exc))
                )
                self._ended(run, "interrupted", c.duration_s, abandoned=True)
                return True
            c.tries += 1
            with self._lock:
                self._commit_error = str(exc)
            now = time.monotonic()
            what = "result" if c.result is not None else "failure"
            extra = self._ctx(run, outcome=c.outcome, error=str(exc), tries=c.tries)
            if c.tries == 1 or now - c.warned_at >= WARN_EVERY_S:
                c.warned_at = now
                log.warning(
                    "run %s not committed (%d tries), kept to commit later: %s",
                    what,
                    c.tries,
                    exc,
                    extra=extra,
                )
            else:
                log.debug("run %s not committed again: %s", what, exc, extra=extra)
            return False
        if c.tries:
            log.info(
                "run %s committed after %d failed tries",
                "result" if c.result is not None else "failure",
                c.tries,
                extra=self._ctx(run, tries=c.tries),
            )
        if c.result is None:
            log.warning(
                "run failed",
                extra=self._ctx(run, outcome=c.outcome, duration_s=duration_s, error=c.error),
            )
        else:
            log.info(
                "run done",
                extra=self._ctx(run, outcome="done", duration_s=duration_s, stored=fresh),
            )
        self._ended(run, c.outcome, c.duration_s, abandoned=c.abandoned)
        return True

    def _uncommitted_now(self) -> list[_Commit]:
        with self._lock:
            return list(self._uncommitted.values())

    def _retry_commits(self) -> bool:
        """Try again to commit the results the store refused; True if none is left."""
        if not self._commit_lock.acquire(blocking=False):
            return False  # another thread is at it
        try:
            for c in self._uncommitted_now():
                try:
                    if not self._commit(c):
                        return False  # the store still fails: the others wait for the next try
                except Exception as exc:  # a bug, not the store: retrying would not help
                    log.exception("run end not recorded", extra=self._ctx(c.run))
                    if not c.abandoned:
                        self._fail_unrecorded(c.run, exc)
                with self._lock:
                    self._uncommitted.pop(c.run["id"], None)
                    self._inflight.pop(c.run["id"], None)
                with self._idle:
                    self._ends += 1
                    self._idle.notify_all()
            return True
        finally:
            self._commit_lock.release()

    def _log_uncommitted_at_stop(self) -> None:
        left = self._uncommitted_now()
        if left:
            ids = sorted(c.run["id"] for c in left)
            log.warning(
                "shutdown: %d finished run(s) not committed: left running in the store, "
                "re-queued at the next start",
                len(ids),
                extra={"run_ids": ids, "error": self.last_error},
            )

    def _stop_cancelled(self) -> None:
        """Kill the running runs of campaigns that were cancelled (they stop promptly)."""
        with self._lock:
            running = dict(self._specs)
        campaigns = {cid for cid, _ in running.values()}
        cancelled = set()
        for cid in campaigns:
            c = self.store.get_campaign(cid)
            if c is not None and c["status"] == "cancelled":
                cancelled.add(cid)
        for cid, spec in running.values():
            if cid in cancelled:
                self.executor.cancel(spec, cid)

    def run_ends(self) -> int:
        """A counter bumped after each run end this runner handles (committed, kept to commit
        later, or interrupted): compare it for a change only (`wait_run_end`)."""
        with self._idle:
            return self._ends

    def wait_run_end(self, seen: int, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` [s] for a run's end committed after ``seen`` (a count
        `run_ends` gave before the caller read the store); return the count now."""
        with self._idle:
            if self._ends == seen:
                self._idle.wait(timeout_s)
            return self._ends

    def wait(
        self,
        campaign_id: str,
        *,
        progress: Callable[[dict[str, Any]], None] | None = None,
        timeout_s: float | None = None,
    ) -> dict[str, Any]:
        """Block until the campaign has no queued or running runs; return its record.

        The store is read again as soon as one of this runner's runs has ended (its result
        committed), else every ``poll_s`` (runs another process ends, a cancel): the last
        run's end is seen at once, not up to a poll interval later."""
        t0 = time.monotonic()
        while True:
            seen = self.run_ends()
            c = self.store.get_campaign(campaign_id)
            if c is None:
                raise KeyError(campaign_id)
            if progress:
                progress(c)
            counts = c["counts"]
            if counts["queued"] + counts["running"] == 0:
                return c
            if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                raise TimeoutError(f"campaign {campaign_id} not finished after {timeout_s:g} s")
            wait_s = max(self.poll_s, 0.01)
            if timeout_s is not None:
                wait_s = min(wait_s, max(0.01, timeout_s - (time.monotonic() - t0)))
            self.wait_run_end(seen, wait_s)
