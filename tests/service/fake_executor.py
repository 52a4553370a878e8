"""The executor the dispatcher's unit tests run against (the real ones are integration tests).

Imported by tests/service/test_runner.py and test_runner_store_errors.py (pytest puts this
folder on the import path of its test modules)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

EVENTS = [{"x": 1}, {"x": 2}]
"""The event rows of every run it finishes."""


class FakeExecutor:
    """Finishes runs at once; ``on_submit(n)`` is called at the n-th submit before its result,
    ``refuse`` submits raise first, seeds in ``crash`` always fail like a dying worker, ``hold``
    keeps the futures pending (a cancel fails them)."""

    def __init__(
        self,
        workers: int = 2,
        *,
        crash: set[int] | None = None,
        hold: bool = False,
        refuse: int = 0,
        on_submit: Callable[[int], None] | None = None,
    ) -> None:
        self.workers = workers
        self.crash = crash or set()
        self.hold = hold
        self.refuse = refuse
        self.on_submit = on_submit
        self.calls: list[dict[str, Any]] = []
        self.cancelled: list[dict[str, Any]] = []
        self.pending: list[Future[dict[str, Any]]] = []
        self.lock = threading.Lock()

    def submit(self, spec: dict[str, Any], campaign: str = "local") -> Future[dict[str, Any]]:
        with self.lock:
            self.calls.append(spec)
            n = len(self.calls)
            if self.refuse:
                self.refuse -= 1
                raise RuntimeError("the Dask scheduler is unreachable")
        if self.on_submit is not None:
            self.on_submit(n)
        fut: Future[dict[str, Any]] = Future()
        if self.hold:
            self.pending.append(fut)
        elif spec["seed"] in self.crash:
            fut.set_exception(RuntimeError("the worker process died (signal 9)"))
        else:
            fut.set_result({"summary": {"hazards": 1, "collisions": 0}, "events": EVENTS})
        return fut

    def cancel(self, spec: dict[str, Any], campaign: str = "local") -> None:
        self.cancelled.append(spec)
        for fut in self.pending:
            if not fut.done():
                fut.set_exception(RuntimeError("cancelled"))

    def shutdown(self) -> None:
        pass
