"""How a Dask future's outcome reaches the executor's future (`service.campaign.settle_from_dask`),
with stand-ins for Dask's futures: the logic alone; the real cluster is in
tests/integration/test_faults.py and test_service.py."""

from __future__ import annotations

import threading
from concurrent.futures import Future

import pytest

from service.campaign import RunFailed, settle_from_dask


class ClosedLoopFuture:
    """A finished Dask future whose client closed while its callback ran: ``result()`` waits
    for a coroutine its event loop never runs, for ever without a timeout (what
    ``distributed.utils.sync`` does then), until the timeout with one."""

    def __init__(self) -> None:
        self.timeouts: list[float | None] = []

    def result(self, timeout: float | None = None) -> dict:
        self.timeouts.append(timeout)
        threading.Event().wait(timeout)  # nothing ever sets it
        raise TimeoutError(f"timed out after {timeout} s.")


class DoneFuture:
    def __init__(self, outcome: dict | BaseException) -> None:
        self.outcome = outcome
        self.calls = 0

    def result(self, timeout: float | None = None) -> dict:
        self.calls += 1
        if isinstance(self.outcome, BaseException):
            raise self.outcome
        return self.outcome


def settle_in_thread(d: object, *, closing: bool, wait_s: float) -> Future:
    fut: Future = Future()
    t = threading.Thread(target=settle_from_dask, args=(fut, d), kwargs={"closing": closing},
                         daemon=True)  # fmt: skip
    t.start()
    t.join(wait_s)
    assert not t.is_alive(), "the callback is still waiting: every later callback waits too"
    return fut


def test_a_result_that_never_comes_does_not_hold_the_callback_thread(monkeypatch):
    # Dask runs every future's callback on one thread per process: a callback that waits for
    # ever stops every later future of every client in the process from settling.
    monkeypatch.setattr("service.campaign.DASK_RESULT_WAIT_S", 0.2)
    d = ClosedLoopFuture()
    fut = settle_in_thread(d, closing=False, wait_s=10.0)
    assert d.timeouts == [0.2]
    assert isinstance(fut.exception(timeout=0), TimeoutError)


def test_a_shutting_down_executor_takes_no_result():
    d = ClosedLoopFuture()
    fut = settle_in_thread(d, closing=True, wait_s=10.0)
    assert d.timeouts == []  # its client is closing: never asked
    exc = fut.exception(timeout=0)
    assert isinstance(exc, RunFailed) and "shut down" in str(exc)


@pytest.mark.parametrize("outcome", [{"summary": {"hazards": 1}}, RunFailed("died (signal 9)")])
def test_a_live_client_passes_the_result_or_the_failure_on(outcome):
    d = DoneFuture(outcome)
    fut = settle_in_thread(d, closing=False, wait_s=10.0)
    assert d.calls == 1
    if isinstance(outcome, BaseException):
        assert fut.exception(timeout=0) is outcome
    else:
        assert fut.result(timeout=0) == outcome
