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

Every run's start and end is logged (logger "fleetsafe.runner") with ``campaign_id``,
``run_id``, ``run_key``, ``attempt``, and at the end ``outcome`` (done, failed, retried,
interrupted) and ``duration_s``; ``on_run_end(outcome, duration_s)`` feeds the metrics.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from service.campaign import CampaignSpec, Executor, expand
from service.store import Store, StoreError

log = logging.getLogger("fleetsafe.runner")

MAX_ATTEMPTS = 3
"""Attempts per run before it is marked failed."""


def submit_campaign(store: Store, spec: CampaignSpec) -> str:
    """Record a campaign and its grid of queued runs; return its id."""
    runs = [(rs.key(), rs.model_dump()) for rs in expand(spec)]
    return store.create_campaign(name=spec.name, spec=spec.model_dump(), runs=runs)


class CampaignRunner:
    """Keeps the executor busy with queued runs until stopped."""

    def __init__(
        self,
        *,
        store: Store,
        executor: Executor,
        max_attempts: int = MAX_ATTEMPTS,
        poll_s: float = 0.2,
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
        self._inflight: dict[int, Future[dict[str, Any]]] = {}
        self._specs: dict[int, tuple[str, dict[str, Any]]] = {}
        self._started: dict[int, float] = {}
        self._abandoned: set[int] = set()
        self._idle = threading.Condition(threading.Lock())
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

        With ``grace_s`` 0 (the default) nothing is waited for and nothing is requeued here
        (`Store.requeue_interrupted` at the next start does it).
        """
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None
        if grace_s <= 0:
            return []
        deadline = time.monotonic() + grace_s
        with self._idle:
            while self.inflight and time.monotonic() < deadline:
                self._idle.wait(min(0.1, max(0.0, deadline - time.monotonic())))
        with self._lock:
            left = sorted(self._inflight)
            self._abandoned.update(left)
        if left:
            n = self.store.requeue_runs(left, reason="re-queued: the service shut down")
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
        with self._lock:
            return len(self._inflight)

    # ------------------------------------------------------------------ dispatching
    def _loop(self) -> None:
        while not self._stop.is_set():
            self._stop_cancelled()
            free = self.executor.workers - self.inflight
            for cid in [None] if self.campaigns is None else self.campaigns:
                if free <= 0:
                    break
                for run in self.store.claim_runs(limit=free, campaign_id=cid):
                    self._launch(run)
                    free -= 1
            self._wake.wait(self.poll_s)
            self._wake.clear()

    @staticmethod
    def _ctx(run: dict[str, Any], **more: Any) -> dict[str, Any]:
        return {
            "campaign_id": run["campaign_id"],
            "run_id": run["id"],
            "run_key": run["key"],
            "attempt": run["attempts"],
            **more,
        }

    def _launch(self, run: dict[str, Any]) -> None:
        log.info("run started", extra=self._ctx(run))
        with self._lock:
            self._started[run["id"]] = time.monotonic()
        fut = self.executor.submit(run["spec"], run["campaign_id"])
        with self._lock:
            self._inflight[run["id"]] = fut
            self._specs[run["id"]] = (run["campaign_id"], run["spec"])
        fut.add_done_callback(lambda f, run=run: self._finished(run, f))

    def _finished(self, run: dict[str, Any], fut: Future[dict[str, Any]]) -> None:
        with self._lock:
            duration_s = time.monotonic() - self._started.pop(run["id"], time.monotonic())
            abandoned = run["id"] in self._abandoned
        try:
            outcome = self._record(run, fut, abandoned=abandoned, duration_s=duration_s)
            if self.on_run_end is not None:
                try:
                    self.on_run_end(outcome, duration_s)
                except Exception:  # metrics are best effort
                    pass
            if not abandoned:
                self._report_progress(run)
        finally:
            # Only now, after this callback's last use of the store: a graceful stop waits for
            # it, and the store must not be closed under a query of this thread.
            with self._lock:
                self._inflight.pop(run["id"], None)
                self._specs.pop(run["id"], None)
            with self._idle:
                self._idle.notify_all()
        self._wake.set()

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
    ) -> str:
        """Commit a run's result or failure; return the outcome."""
        try:
            result = fut.result()
        except Exception as exc:
            if abandoned:  # stopped by a graceful shutdown: already back in the queue
                log.info("run interrupted", extra=self._ctx(run, outcome="interrupted"))
                return "interrupted"
            reason = str(exc) or type(exc).__name__
            retry = run["attempts"] < self.max_attempts
            outcome = "retried" if retry else "failed"
            self.store.fail_run(run["id"], error=reason, retry=retry)
            log.warning(
                "run failed",
                extra=self._ctx(
                    run, outcome=outcome, duration_s=round(duration_s, 3), error=reason
                ),
            )
            return outcome
        try:
            fresh = self.store.finish_run(
                run["id"], summary=result["summary"], events=result["events"]
            )
        except StoreError as exc:
            if not abandoned:
                raise
            # finished just as the service stopped: the run is queued again and will rerun
            log.warning("run result not stored at shutdown", extra=self._ctx(run, error=str(exc)))
            return "interrupted"
        log.info(
            "run done",
            extra=self._ctx(run, outcome="done", duration_s=round(duration_s, 3), stored=fresh),
        )
        return "done"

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

    def wait(
        self,
        campaign_id: str,
        *,
        progress: Callable[[dict[str, Any]], None] | None = None,
        timeout_s: float | None = None,
    ) -> dict[str, Any]:
        """Block until the campaign has no queued or running runs; return its record."""
        t0 = time.monotonic()
        while True:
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
            time.sleep(0.2)
