"""The dispatcher through store outages: a database locked by another connection for longer
than the store's busy timeout (a real second SQLite connection holding ``BEGIN IMMEDIATE``,
with the busy timeout shortened to 50 ms), a store that fails for a while, an executor that
refuses a run. The dispatcher must survive, keep every finished result until it is committed,
commit nothing twice, and dispatch what was queued meanwhile."""

from __future__ import annotations

import logging
import sqlite3
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fake_executor import EVENTS, FakeExecutor

import service.store as store_mod
from service.campaign import parse_campaign
from service.runner import CampaignRunner, submit_campaign
from service.store import Store, StoreError

ONE_RUN = {
    "name": "one",
    "scenario": "motorway-hazards",
    "penetration_rates": [0.5],
    "mu": [0.8],
    "variants": ["auto"],
    "seeds": 1,
}


@pytest.fixture
def store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Store]:
    """A real store whose connections give up on a locked database after 50 ms, not 30 s."""
    monkeypatch.setattr(store_mod, "BUSY_TIMEOUT_S", 0.05)
    s = Store(tmp_path)
    yield s
    s.close()


class Lock:
    """A second connection to the store's database holding its write lock. Taken and released
    from any thread (an executor's callback, a timer): the two steps of each happen under one
    mutex, so a release racing the teardown's rolls back once."""

    def __init__(self, store: Store) -> None:
        self.conn = sqlite3.connect(store.path, isolation_level=None, check_same_thread=False)
        self.held = threading.Event()
        self._mutex = threading.Lock()

    def take(self) -> None:
        with self._mutex:
            self.conn.execute("BEGIN IMMEDIATE")
            self.held.set()

    def release(self) -> None:
        with self._mutex:
            if self.held.is_set():
                self.conn.execute("ROLLBACK")
                self.held.clear()

    def close(self) -> None:
        self.release()
        self.conn.close()


@pytest.fixture
def lock(store: Store) -> Iterator[Lock]:
    lk = Lock(store)
    yield lk
    lk.close()


@pytest.fixture
def make_runner(store: Store) -> Iterator[Callable[..., CampaignRunner]]:
    """CampaignRunner(store=store, poll_s=0.01, ...); each is stopped before the store closes
    (whatever the test's outcome: a dispatcher must not query a closed store)."""
    made: list[CampaignRunner] = []

    def make(**kw: Any) -> CampaignRunner:
        runner = CampaignRunner(**{"store": store, "poll_s": 0.01, **kw})
        made.append(runner)
        return runner

    yield make
    for runner in made:
        runner.stop()


def until(cond: Callable[[], object], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.005)


def records(caplog: pytest.LogCaptureFixture, level: int, text: str) -> list[logging.LogRecord]:
    return [
        r
        for r in caplog.records
        if r.name == "fleetsafe.runner" and r.levelno == level and text in r.getMessage()
    ]


def spy_finish_run(store: Store, monkeypatch: pytest.MonkeyPatch) -> list[tuple[int, bool]]:
    """Record what each real `Store.finish_run` returned (True: it stored the result)."""
    done: list[tuple[int, bool]] = []
    real = store.finish_run

    def finish_run(run_id: int, **kw: Any) -> bool:
        fresh = real(run_id, **kw)
        done.append((run_id, fresh))
        return fresh

    monkeypatch.setattr(store, "finish_run", finish_run)
    return done


def alive(runner: CampaignRunner) -> bool:
    return runner._thread is not None and runner._thread.is_alive()


def test_a_result_refused_by_a_locked_database_is_committed_once_it_is_free(
    make_runner: Callable[..., CampaignRunner],
    store: Store,
    lock: Lock,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
) -> None:
    # The review's reproduction: one worker, campaign A's run finishes while another connection
    # holds the write lock; campaign B waits in the queue for the worker.
    caplog.set_level(logging.DEBUG, logger="fleetsafe.runner")
    ex = FakeExecutor(workers=1, on_submit=lambda n: lock.take() if n == 1 else None)
    ended: list[str] = []
    runner = make_runner(executor=ex, on_run_end=lambda o, s: ended.append(o))
    committed = spy_finish_run(store, monkeypatch)
    a = submit_campaign(store, parse_campaign({**ONE_RUN, "name": "a"}))
    b = submit_campaign(store, parse_campaign({**ONE_RUN, "name": "b"}))
    runner.start()
    until(lambda: runner.uncommitted == 1)
    until(lambda: records(caplog, logging.DEBUG, "not committed again"))  # tried again
    assert alive(runner) and not runner.healthy
    assert "locked" in (runner.last_error or "")
    assert runner.inflight == 1  # the kept result holds the only worker
    (run_a,), _ = store.list_runs(a)
    (run_b,), _ = store.list_runs(b)
    assert (run_a["status"], run_b["status"]) == ("running", "queued")
    lock.release()
    record_a = runner.wait(a, timeout_s=10)
    record_b = runner.wait(b, timeout_s=10)
    assert alive(runner)
    runner.stop()
    (run_a,), _ = store.list_runs(a)
    (run_b,), _ = store.list_runs(b)
    assert record_a["status"] == record_b["status"] == "done"
    assert (run_a["status"], run_a["attempts"], run_a["error"]) == ("done", 1, None)
    assert run_a["summary"] == {"hazards": 1, "collisions": 0}
    assert (run_b["status"], run_b["attempts"]) == ("done", 1)
    assert len(store.campaign_event_table(a)) == len(EVENTS)
    # Nothing ran or was committed twice; each run ended once.
    assert len(ex.calls) == 2
    assert [fresh for rid, fresh in committed if rid == run_a["id"]] == [True]
    assert [fresh for rid, fresh in committed if rid == run_b["id"]] == [True]
    assert ended == ["done", "done"]
    # Logged at warning once however often it was tried, then its commit at info.
    assert len(records(caplog, logging.WARNING, "not committed")) == 1
    (late,) = records(caplog, logging.INFO, "committed after")
    assert late.tries >= 2  # type: ignore[attr-defined]
    assert runner.healthy and runner.last_error is None and runner.inflight == 0


def test_the_dispatcher_survives_a_locked_database_while_claiming(
    make_runner: Callable[..., CampaignRunner],
    store: Store,
    lock: Lock,
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.DEBUG, logger="fleetsafe.runner")
    ex = FakeExecutor()
    runner = make_runner(executor=ex, max_backoff_s=0.2)
    a = submit_campaign(store, parse_campaign({**ONE_RUN, "name": "a"}))
    b = submit_campaign(store, parse_campaign({**ONE_RUN, "name": "b"}))
    lock.take()
    runner.start()
    until(lambda: len(records(caplog, logging.DEBUG, "dispatch failed again")) >= 2)
    assert alive(runner) and not runner.healthy
    assert "locked" in (runner.last_error or "")
    for cid in (a, b):
        (run,), _ = store.list_runs(cid)
        assert (run["status"], run["attempts"]) == ("queued", 0)
    lock.release()
    records_ = [runner.wait(cid, timeout_s=10) for cid in (a, b)]
    assert alive(runner)
    runner.stop()
    assert [r["status"] for r in records_] == ["done", "done"]
    for cid in (a, b):
        (run,), _ = store.list_runs(cid)
        assert (run["status"], run["attempts"]) == ("done", 1)
    assert len(ex.calls) == 2
    (warning,) = records(caplog, logging.WARNING, "dispatch failed")
    assert "locked" in warning.error  # type: ignore[attr-defined]
    assert len(records(caplog, logging.INFO, "dispatch works again")) == 1
    assert runner.healthy


def test_a_failure_refused_by_a_locked_database_keeps_its_reason_and_retry(
    make_runner: Callable[..., CampaignRunner], store: Store, lock: Lock
) -> None:
    ex = FakeExecutor(crash={1}, on_submit=lambda n: lock.take() if n == 1 else None)
    ended: list[str] = []
    runner = make_runner(executor=ex, max_attempts=2, on_run_end=lambda o, s: ended.append(o))
    cid = submit_campaign(store, parse_campaign(ONE_RUN))
    runner.start()
    until(lambda: runner.uncommitted == 1)
    time.sleep(0.2)
    assert alive(runner) and len(ex.calls) == 1
    lock.release()
    record = runner.wait(cid, timeout_s=10)
    assert alive(runner)
    runner.stop()
    (run,), _ = store.list_runs(cid)
    assert record["status"] == "failed" and record["counts"]["failed"] == 1
    assert (run["status"], run["attempts"]) == ("failed", 2)
    assert "signal 9" in run["error"]
    assert len(ex.calls) == 2 and ended == ["retried", "failed"]


def test_the_dispatcher_survives_a_store_error_while_checking_cancellations(
    make_runner: Callable[..., CampaignRunner], store: Store, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A fake of the layer below: the dispatcher's get_campaign fails three times (a full disk),
    # then works; the campaign's cancel still stops its running run.
    real = store.get_campaign
    failures = [0]

    def get_campaign(campaign_id: str) -> dict[str, Any] | None:
        if threading.current_thread().name == "fleetsafe-dispatch" and failures[0] < 3:
            failures[0] += 1
            raise StoreError("disk full writing fleetsafe.sqlite3 (database or disk is full)")
        return real(campaign_id)

    monkeypatch.setattr(store, "get_campaign", get_campaign)
    ex = FakeExecutor(hold=True)
    runner = make_runner(executor=ex, max_backoff_s=0.05)
    cid = submit_campaign(store, parse_campaign(ONE_RUN))
    runner.start()
    until(lambda: failures[0] == 3)
    assert alive(runner)
    store.cancel_campaign(cid)
    record = runner.wait(cid, timeout_s=10)
    assert alive(runner)
    runner.stop()
    assert len(ex.cancelled) == 1 and record["status"] == "cancelled"


def test_a_run_the_executor_refuses_is_a_failed_attempt_and_the_dispatcher_goes_on(
    make_runner: Callable[..., CampaignRunner],
    store: Store,
) -> None:
    ex = FakeExecutor(refuse=1)
    runner = make_runner(executor=ex, max_backoff_s=0.05)
    cid = submit_campaign(store, parse_campaign(ONE_RUN))
    runner.start()
    record = runner.wait(cid, timeout_s=10)
    assert alive(runner)
    runner.stop()
    (run,), _ = store.list_runs(cid)
    assert record["status"] == "done"
    assert (run["status"], run["attempts"]) == ("done", 2)  # the refused attempt counts


def test_a_result_still_refused_at_stop_is_left_running_for_the_next_start(
    make_runner: Callable[..., CampaignRunner],
    store: Store,
    lock: Lock,
    caplog: pytest.LogCaptureFixture,
) -> None:
    caplog.set_level(logging.INFO, logger="fleetsafe.runner")
    ex = FakeExecutor(on_submit=lambda n: lock.take() if n == 1 else None)
    runner = make_runner(executor=ex)
    cid = submit_campaign(store, parse_campaign(ONE_RUN))
    runner.start()
    until(lambda: runner.uncommitted == 1)
    assert runner.stop(grace_s=0.3) == []  # not re-queued: it finished
    assert records(caplog, logging.WARNING, "not committed: left running")
    lock.release()
    (run,), _ = store.list_runs(cid)
    assert (run["status"], run["attempts"]) == ("running", 1)
    assert store.requeue_interrupted() == 1  # what the next start does


def test_a_graceful_stop_commits_a_kept_result_once_the_database_is_free(
    make_runner: Callable[..., CampaignRunner],
    store: Store,
    lock: Lock,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    ex = FakeExecutor(on_submit=lambda n: lock.take() if n == 1 else None)
    runner = make_runner(executor=ex)
    committed = spy_finish_run(store, monkeypatch)
    cid = submit_campaign(store, parse_campaign(ONE_RUN))
    runner.start()
    until(lambda: runner.uncommitted == 1)
    threading.Timer(0.2, lock.release).start()
    assert runner.stop(grace_s=5) == []
    (run,), _ = store.list_runs(cid)
    assert (run["status"], run["attempts"]) == ("done", 1)
    assert [fresh for _, fresh in committed] == [True]
    assert runner.inflight == 0 and runner.healthy
