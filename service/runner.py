"""The campaign dispatcher: claims queued runs from the store and feeds an executor.

The same code path serves the REST service and `fleetsafe campaign run` (in-process): runs are
claimed atomically from the store, executed by the executor (a local pool or Dask), and their
results committed atomically; a run that fails is re-queued until ``max_attempts``, then marked
failed with its reason. After a crash, `Store.requeue_interrupted` puts runs that were running
back in the queue; a run already committed is never committed twice.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from service.campaign import CampaignSpec, Executor, expand
from service.store import Store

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
    ) -> None:
        self.on_progress = on_progress
        self.store = store
        self.executor = executor
        self.max_attempts = max_attempts
        self.poll_s = poll_s
        self._inflight: dict[int, Future[dict[str, Any]]] = {}
        self._specs: dict[int, tuple[str, dict[str, Any]]] = {}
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

    def stop(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
            self._thread = None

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
            if free > 0:
                for run in self.store.claim_runs(limit=free):
                    self._launch(run)
            self._wake.wait(self.poll_s)
            self._wake.clear()

    def _launch(self, run: dict[str, Any]) -> None:
        fut = self.executor.submit(run["spec"], run["campaign_id"])
        with self._lock:
            self._inflight[run["id"]] = fut
            self._specs[run["id"]] = (run["campaign_id"], run["spec"])
        fut.add_done_callback(lambda f, run=run: self._finished(run, f))

    def _finished(self, run: dict[str, Any], fut: Future[dict[str, Any]]) -> None:
        with self._lock:
            self._inflight.pop(run["id"], None)
            self._specs.pop(run["id"], None)
        try:
            result = fut.result()
        except Exception as exc:
            reason = str(exc) or type(exc).__name__
            self.store.fail_run(run["id"], error=reason, retry=run["attempts"] < self.max_attempts)
        else:
            self.store.finish_run(run["id"], summary=result["summary"], events=result["events"])
        if self.on_progress is not None:
            c = self.store.get_campaign(run["campaign_id"])
            if c is not None:
                try:
                    self.on_progress(c["id"], dict(c["counts"]))
                except Exception:  # progress is best effort: it never stops the campaign
                    pass
        self._wake.set()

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
                self.executor.cancel(spec)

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
