"""`LocalExecutor.prestart` with its child start replaced: what a failure there leaves."""

from __future__ import annotations

import logging

import pytest

import service.run_process
from service.campaign import LocalExecutor


def test_a_prestart_that_fails_is_logged_and_the_executor_still_runs_and_shuts_down(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def no_child() -> None:
        raise OSError("cannot start the worker process: no memory")

    monkeypatch.setattr(service.run_process, "prestart", no_child)
    caplog.set_level(logging.WARNING, logger="fleetsafe.run_process")
    ex = LocalExecutor(2)
    try:
        ex.prestart(2)
        # The pool's threads are free again for the runs (the prestarts ended).
        assert ex._pool.submit(lambda: 7).result(timeout=5) == 7
    finally:
        ex.shutdown()
    warned = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warned) == 2 and all("no memory" in m for m in warned), warned
