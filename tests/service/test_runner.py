"""The dispatcher's logic above the executor (a fake executor; the real ones are integration
tests): retries, failure reasons, completion, cancellation."""

from __future__ import annotations

import threading
import time
from concurrent.futures import Future

from fake_executor import FakeExecutor

from service.campaign import parse_campaign
from service.runner import CampaignRunner, submit_campaign
from service.store import Store

SPEC = {
    "name": "fake",
    "scenario": "motorway-hazards",
    "penetration_rates": [0.0, 0.5],
    "mu": [0.8],
    "variants": ["auto"],
    "seeds": 2,
}


def run_with(executor, tmp_path, max_attempts=3):
    store = Store(tmp_path)
    runner = CampaignRunner(store=store, executor=executor, max_attempts=max_attempts, poll_s=0.01)
    cid = submit_campaign(store, parse_campaign(SPEC))
    runner.start()
    try:
        record = runner.wait(cid, timeout_s=20)
    finally:
        runner.stop()
    return store, cid, record


def wait_until(done, what: str, timeout_s: float = 10.0) -> None:
    """Poll ``done()`` every 10 ms until it is true; fail naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not done():
        assert time.monotonic() < deadline, f"{what} did not happen within {timeout_s} s"
        time.sleep(0.01)


def test_failing_runs_are_retried_then_failed_with_their_reason(tmp_path):
    ex = FakeExecutor(crash={2})
    store, cid, record = run_with(ex, tmp_path, max_attempts=3)
    assert record["counts"]["done"] == 2 and record["counts"]["failed"] == 2
    failed, _ = store.list_runs(cid, status="failed")
    assert all("signal 9" in r["error"] and r["attempts"] == 3 for r in failed)
    # Each crashing run was tried exactly three times, each good run once.
    seeds = [c["seed"] for c in ex.calls]
    assert seeds.count(2) == 6 and seeds.count(1) == 2
    assert record["status"] == "done"  # the campaign completes without the failed runs


def test_cancelling_stops_running_runs_and_queues_nothing_more(tmp_path):
    ex = FakeExecutor(hold=True)
    store = Store(tmp_path)
    runner = CampaignRunner(store=store, executor=ex, poll_s=0.01)
    cid = submit_campaign(store, parse_campaign(SPEC))
    runner.start()
    try:
        while len(ex.calls) < 2:
            pass
        store.cancel_campaign(cid)
        record = runner.wait(cid, timeout_s=10)
    finally:
        runner.stop()
    assert len(ex.cancelled) == 2  # both running runs were told to stop
    assert len(ex.calls) == 2  # nothing else was started
    assert record["counts"]["done"] == 0 and record["status"] == "cancelled"


def test_a_graceful_stop_stores_what_finishes_in_time_and_requeues_the_rest(tmp_path):
    ex = FakeExecutor(hold=True)
    store = Store(tmp_path)
    ended: list[str] = []
    runner = CampaignRunner(
        store=store, executor=ex, poll_s=0.01, on_run_end=lambda outcome, s: ended.append(outcome)
    )
    cid = submit_campaign(store, parse_campaign(SPEC))
    runner.start()
    wait_until(lambda: len(ex.pending) >= 2, "two runs started")
    # One run finishes during the grace, the other is still running when it ends.
    threading.Timer(0.1, ex.pending[0].set_result,
                    [{"summary": {"hazards": 1}, "events": [{"x": 1}]}]).start()  # fmt: skip
    requeued = runner.stop(grace_s=0.5)
    assert len(requeued) == 1
    for fut in ex.pending[1:]:  # the executor's shutdown kills the process: it fails
        fut.set_exception(RuntimeError("the worker process died (signal 9)"))
    runs, _ = store.list_runs(cid)
    by_id = {r["id"]: r for r in runs}
    assert by_id[requeued[0]]["status"] == "queued" and by_id[requeued[0]]["attempts"] == 0
    assert "shut down" in by_id[requeued[0]]["error"]
    assert sum(r["status"] == "done" for r in runs) == 1
    assert sum(r["status"] == "queued" for r in runs) == 3  # nothing failed, nothing lost
    assert sorted(ended) == ["done", "interrupted"]


def test_a_stop_without_grace_leaves_the_running_runs_to_the_next_start(tmp_path):
    # FLEETSAFE_SHUTDOWN_GRACE_S=0, or Ctrl-C on `campaign run`: the executor's shutdown then
    # kills the runs' processes. That is no failure of theirs: no error, none failed (each was
    # on its last attempt here), and the next start queues them again.
    ex = FakeExecutor(hold=True)
    store = Store(tmp_path)
    runner = CampaignRunner(store=store, executor=ex, poll_s=0.01, max_attempts=1)
    cid = submit_campaign(store, parse_campaign(SPEC))
    runner.start()
    wait_until(lambda: len(ex.pending) >= 2, "two runs started")
    assert runner.stop(grace_s=0) == []
    for fut in ex.pending:
        fut.set_exception(RuntimeError("the worker process died (signal 9)"))
    time.sleep(0.2)  # the futures' callbacks have run
    runs, _ = store.list_runs(cid)
    running = [r for r in runs if r["status"] == "running"]
    assert len(running) == 2 and all(r["error"] is None for r in running)
    assert sum(r["status"] == "queued" for r in runs) == 2
    assert store.get_campaign(cid)["status"] not in ("failed", "done")
    assert store.requeue_interrupted() == 2
    assert all(r["status"] == "queued" for r in store.list_runs(cid)[0])


def test_a_dispatcher_given_its_campaigns_leaves_the_others_queued(tmp_path):
    # `fleetsafe campaign run --data DIR` and `fleetsafe regress --data DIR` on a store that
    # holds other queued campaigns (e.g. the API's, with dispatching off) run only their own.
    ex = FakeExecutor()
    store = Store(tmp_path)
    other = submit_campaign(store, parse_campaign({**SPEC, "name": "other"}))
    mine = submit_campaign(store, parse_campaign(SPEC))
    runner = CampaignRunner(store=store, executor=ex, poll_s=0.01, campaigns=[mine])
    runner.start()
    try:
        record = runner.wait(mine, timeout_s=20)
    finally:
        runner.stop()
    assert record["counts"]["done"] == 4
    runs, _ = store.list_runs(other)
    assert [(r["status"], r["attempts"]) for r in runs] == [("queued", 0)] * 4
    assert len(ex.calls) == 4


def test_cancelling_a_campaign_stops_only_its_own_run_of_an_equal_spec(tmp_path, monkeypatch):
    # Two campaigns with the same grid point (a resubmission): cancelling one must not kill
    # the other's run of the equal spec. The real local executor, its child a `sleep`.
    import subprocess

    import service.campaign as campaign_mod
    from service.campaign import LocalExecutor, RunFailed

    def fake_child(spec, *, campaign, on_start, **_):
        proc = subprocess.Popen(["sleep", "1.5"])
        on_start(proc)
        if proc.wait() != 0:
            raise RunFailed(f"the worker process died (signal {-proc.returncode})")
        return {"summary": {"hazards": 1, "collisions": 0}, "events": []}

    monkeypatch.setattr(campaign_mod, "run_in_child", fake_child)
    one = {**SPEC, "penetration_rates": [0.5], "seeds": 1}
    store = Store(tmp_path)
    ex = LocalExecutor(2)
    runner = CampaignRunner(store=store, executor=ex, poll_s=0.02)
    a = submit_campaign(store, parse_campaign({**one, "name": "a"}))
    b = submit_campaign(store, parse_campaign({**one, "name": "b"}))
    runner.start()
    try:
        wait_until(lambda: runner.inflight >= 2, "two runs in flight")
        store.cancel_campaign(a)
        record_b = runner.wait(b, timeout_s=20)
        record_a = runner.wait(a, timeout_s=20)
    finally:
        runner.stop()
        ex.shutdown()
    (run_b,), _ = store.list_runs(b)
    assert record_b["status"] == "done" and (run_b["status"], run_b["attempts"]) == ("done", 1)
    assert record_a["status"] == "cancelled" and record_a["counts"]["done"] == 0


def test_runs_claimed_while_the_dispatcher_stops_go_back_to_the_queue(tmp_path):
    # The claim waited on a locked store longer than stop() waits for the dispatcher: what it
    # then returns is re-queued (the attempt not counted), not launched.
    ex = FakeExecutor(hold=True)
    store = Store(tmp_path)
    cid = submit_campaign(store, parse_campaign(SPEC))
    runner = CampaignRunner(store=store, executor=ex, poll_s=0.01)
    real_claim = store.claim_runs

    def slow_claim(**kw):
        runner._stop.set()  # stop() gave up waiting while this claim was in the store
        return real_claim(**kw)

    store.claim_runs = slow_claim  # type: ignore[method-assign]
    runner.start()
    runner._thread.join(10)
    assert not runner._thread.is_alive()
    runs, _ = store.list_runs(cid)
    assert ex.calls == []
    assert [(r["status"], r["attempts"]) for r in runs] == [("queued", 0)] * 4


class _FailOnceThenHold(FakeExecutor):
    """The first attempt fails from another thread (as a real executor's callback comes);
    every later attempt is held until cancelled."""

    def submit(self, spec, campaign="local"):
        with self.lock:
            self.calls.append(spec)
            first = len(self.calls) == 1
        fut = Future()
        if first:
            threading.Timer(0.05, fut.set_exception, (RuntimeError("worker died"),)).start()
        else:
            self.pending.append(fut)
        return fut


def test_a_failed_attempts_end_never_takes_the_record_of_its_retry(tmp_path):
    # The failure is committed as a retry first; the dispatcher may launch the retry while
    # the failed attempt's callback still reports progress (here slowly). That callback must
    # leave the retry's records alone: the retry stays counted and can be cancelled.
    ex = _FailOnceThenHold(workers=2)
    store = Store(tmp_path)
    slow = threading.Event()

    def progress(cid, counts):
        if not slow.is_set():
            slow.set()
            time.sleep(0.5)

    runner = CampaignRunner(store=store, executor=ex, poll_s=0.01, on_progress=progress)
    spec = {**SPEC, "penetration_rates": [0.5], "seeds": 1}
    cid = submit_campaign(store, parse_campaign(spec))
    runner.start()
    try:
        wait_until(lambda: len(ex.calls) >= 2, "the retry's launch")
        time.sleep(0.8)  # the first attempt's callback has ended
        assert runner.inflight == 1
        store.cancel_campaign(cid)
        record = runner.wait(cid, timeout_s=10)
    finally:
        runner.stop()
    assert len(ex.cancelled) == 1 and ex.pending[0].done()  # the retry was stopped
    assert record["status"] == "cancelled" and record["counts"]["done"] == 0


def test_a_campaigns_runs_keep_the_assist_settings_it_was_created_with(tmp_path, monkeypatch):
    """The runs record the settings of the process that created the campaign; a later start
    under other settings (a restart of the service) runs them with those they recorded."""
    monkeypatch.setenv("FLEETSAFE_ASSIST_ACTIVATION_FACTOR", "0.8")
    store = Store(tmp_path)
    cid = submit_campaign(store, parse_campaign(SPEC))
    monkeypatch.setenv("FLEETSAFE_ASSIST_ACTIVATION_FACTOR", "1.5")
    monkeypatch.setenv("FLEETSAFE_ASSIST_AUTO_AVOIDANCE", "false")
    ex = FakeExecutor()
    runner = CampaignRunner(store=store, executor=ex, poll_s=0.01)
    runner.start()
    try:
        assert runner.wait(cid, timeout_s=20)["counts"]["done"] == 4
    finally:
        runner.stop()
    assert len(ex.calls) == 4
    for spec in ex.calls:
        assert spec["assist"] == {
            "auto_avoidance": True, "activation_factor": 0.8, "lateral_margin_m": 0.3,
        }  # fmt: skip
    stored, _ = store.list_runs(cid)
    assert all(r["spec"]["assist"]["activation_factor"] == 0.8 for r in stored)


def test_wait_sees_a_runs_end_at_once_and_reads_the_store_only_every_poll_between(tmp_path):
    # `campaign run` waits on its runner: the last run's end must reach it when it is
    # committed, not up to a poll interval later; between ends it reads every poll_s only.
    ex = FakeExecutor(hold=True)  # the test ends the runs
    store = Store(tmp_path)
    runner = CampaignRunner(store=store, executor=ex, poll_s=5.0)
    cid = submit_campaign(store, parse_campaign(SPEC))  # 4 runs, 2 at a time
    reads: list[float] = []  # the waiting thread's reads of the store (not the dispatcher's)
    real_get = store.get_campaign

    def counted_get(campaign_id):
        if threading.current_thread().name == "waiter":
            reads.append(time.monotonic())
        return real_get(campaign_id)

    store.get_campaign = counted_get  # type: ignore[method-assign]
    parked: dict[str, int | None] = {"seen": None}  # the count the waiter waits past, if it does
    real_wait_end = runner.wait_run_end

    def watched(seen, timeout_s):
        parked["seen"] = seen
        try:
            return real_wait_end(seen, timeout_s)
        finally:
            parked["seen"] = None

    runner.wait_run_end = watched  # type: ignore[method-assign]
    returned: list[tuple[float, dict]] = []

    def wait() -> None:
        record = runner.wait(cid, timeout_s=30)
        returned.append((time.monotonic(), record))

    waiter = threading.Thread(target=wait, name="waiter", daemon=True)
    result = {"summary": {"hazards": 1, "collisions": 0}, "events": []}
    runner.start()
    try:
        waiter.start()
        for batch in (0, 2):
            wait_until(lambda b=batch: len(ex.pending) == b + 2, "the next two launches")
            wait_until(lambda: parked["seen"] == runner.run_ends(), "the waiter waiting")
            n_reads = len(reads)
            time.sleep(1.0)  # nothing ends: no read in between (poll_s is 5 s)
            assert len(reads) == n_reads, f"{len(reads) - n_reads} reads while nothing ended"
            t_end = time.monotonic()
            for fut in ex.pending[batch : batch + 2]:
                fut.set_result(result)
        waiter.join(10)
        assert not waiter.is_alive()
    finally:
        for fut in ex.pending:  # whatever the assertions left running ends
            if not fut.done():
                fut.set_result(result)
        runner.stop()
    t_returned, record = returned[0]
    assert record["counts"]["done"] == 4
    assert t_returned - t_end < 0.5, f"wait returned {t_returned - t_end:.2f} s after the end"


class _BadResults(FakeExecutor):
    """Results of another shape (as a worker of another version might send): no summary."""

    def submit(self, spec, campaign="local"):
        with self.lock:
            self.calls.append(spec)
        fut = Future()
        fut.set_result({"events": []})
        return fut


def test_a_run_whose_end_cannot_be_recorded_fails_with_the_reason_and_the_campaign_ends(
    tmp_path,
):
    # Left "running" in the store, the campaign would never end and wait() never return.
    store, cid, record = run_with(_BadResults(), tmp_path, max_attempts=3)
    assert record["counts"]["failed"] == 4 and record["status"] == "failed"
    failed, _ = store.list_runs(cid, status="failed")
    assert all("could not be recorded: KeyError" in r["error"] for r in failed), failed


def test_an_abandoned_runs_unrecordable_end_leaves_it_queued_to_run_again(tmp_path):
    # A graceful stop put the run back in the queue; its late result of another shape must
    # not fail it for good (nor one the dispatcher relaunched meanwhile).
    ex = FakeExecutor(hold=True)
    store = Store(tmp_path)
    runner = CampaignRunner(store=store, executor=ex, poll_s=0.01)
    cid = submit_campaign(store, parse_campaign(SPEC))
    runner.start()
    wait_until(lambda: len(ex.pending) >= 2, "two runs started")
    requeued = runner.stop(grace_s=0.1)
    assert len(requeued) == 2
    for fut in ex.pending:
        fut.set_result({"events": []})  # no summary: its end cannot be recorded
    runs, _ = store.list_runs(cid)
    assert [r["status"] for r in runs] == ["queued"] * 4, runs
