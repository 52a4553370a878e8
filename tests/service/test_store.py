"""The SQLite store: schema and migrations, run life cycle, exactly-once results, concurrency,
crash recovery and the errors a user can act on. Every test uses a real SQLite file."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pytest

import service.store as store_mod
from service.store import DB_FILENAME, SCHEMA_VERSION, Store, StoreError


def _runs(n: int, *, seeds_from: int = 0) -> list[tuple[str, dict[str, Any]]]:
    out = []
    for i in range(n):
        spec = {
            "scenario": "motorway-hazards",
            "penetration_rate": 0.25,
            "mu": 0.8,
            "variant": "auto",
            "seed": seeds_from + i,
        }
        out.append((f"run-{seeds_from + i}", spec))
    return out


def _summary(seed: int) -> dict[str, Any]:
    return {"seed": seed, "hazards": 3, "collisions": 1, "ttc_p5_s": 1.5}


def _events(seed: int, n: int = 2) -> list[dict[str, Any]]:
    return [{"event_id": j, "collision": j == 0, "samples": 10 + j, "seed": seed} for j in range(n)]


@pytest.fixture
def store(tmp_path: Path):
    s = Store(tmp_path / "data")
    yield s
    s.close()


# ------------------------------------------------------------------------- schema and migrations
def test_schema_version_recorded_and_wal_mode(tmp_path: Path) -> None:
    data = tmp_path / "a" / "b" / "data"  # parents are created
    with Store(data) as s:
        assert s.schema_version() == SCHEMA_VERSION == 1
    raw = sqlite3.connect(data / DB_FILENAME)
    try:
        assert raw.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone() == (
            str(SCHEMA_VERSION),
        )
        assert raw.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
    finally:
        raw.close()


def test_reopen_keeps_data(tmp_path: Path) -> None:
    with Store(tmp_path) as s:
        cid = s.create_campaign(name="grid", spec={"seeds": [1, 2]}, runs=_runs(2))
        (run,) = s.claim_runs(limit=1)
        assert s.finish_run(run["id"], summary=_summary(0), events=_events(0))
    with Store(tmp_path) as s:
        c = s.get_campaign(cid)
        assert c is not None
        assert c["name"] == "grid" and c["spec"] == {"seeds": [1, 2]}
        assert c["counts"] == {
            "queued": 1, "running": 0, "done": 1, "failed": 0, "cancelled": 0, "total": 2
        }  # fmt: skip
        assert len(s.campaign_event_table(cid)) == 2


def test_migration_from_version_0_database(tmp_path: Path) -> None:
    # A hand-made "version 0" database: an SQLite file without a meta table, with other data.
    raw = sqlite3.connect(tmp_path / DB_FILENAME)
    raw.execute("CREATE TABLE notes (txt TEXT)")
    raw.execute("INSERT INTO notes VALUES ('keep me')")
    raw.commit()
    raw.close()
    with Store(tmp_path) as s:
        assert s.schema_version() == SCHEMA_VERSION
        cid = s.create_campaign(name="x", spec={}, runs=_runs(1))
        assert s.get_campaign(cid) is not None
    raw = sqlite3.connect(tmp_path / DB_FILENAME)
    try:
        assert raw.execute("SELECT txt FROM notes").fetchall() == [("keep me",)]
    finally:
        raw.close()


def test_migrations_applied_in_order_and_keep_data(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    with Store(tmp_path / "old") as s:
        cid = s.create_campaign(name="before", spec={}, runs=_runs(2))
    v2 = ["ALTER TABLE runs ADD COLUMN worker TEXT", "UPDATE runs SET worker = 'nobody'"]
    monkeypatch.setattr(store_mod, "SCHEMA_VERSION", 2)
    monkeypatch.setattr(store_mod, "_MIGRATIONS", {**store_mod._MIGRATIONS, 2: v2})
    for data in (tmp_path / "old", tmp_path / "fresh"):  # 1 -> 2, and 0 -> 1 -> 2
        with Store(data) as s:
            assert s.schema_version() == 2
            cols = [r[1] for r in s._conn().execute("PRAGMA table_info(runs)")]
            assert "worker" in cols
    with Store(tmp_path / "old") as s:  # reopening at version 2 applies nothing again
        c = s.get_campaign(cid)
        assert c is not None and c["counts"]["queued"] == 2
        workers = s._conn().execute("SELECT DISTINCT worker FROM runs").fetchall()
        assert workers == [("nobody",)]


def test_newer_schema_is_refused(tmp_path: Path) -> None:
    Store(tmp_path).close()
    raw = sqlite3.connect(tmp_path / DB_FILENAME)
    raw.execute("UPDATE meta SET value = '99' WHERE key = 'schema_version'")
    raw.commit()
    raw.close()
    with pytest.raises(StoreError, match=r"schema version 99, newer than this fleetsafe"):
        Store(tmp_path)
    raw = sqlite3.connect(tmp_path / DB_FILENAME)
    try:  # untouched
        assert raw.execute("SELECT value FROM meta").fetchone() == ("99",)
    finally:
        raw.close()


# ------------------------------------------------------------------------------- run life cycle
def test_a_commit_that_fails_ends_its_transaction_and_the_store_goes_on(store: Store) -> None:
    # A COMMIT can fail (disk full, an I/O error; here a deferred foreign key) without SQLite
    # ending the transaction: left open, it would hold the write lock for good.
    cid = store.create_campaign(name="c", spec={}, runs=_runs(1))
    with pytest.raises(sqlite3.IntegrityError):
        with store._tx() as conn:
            conn.execute("PRAGMA defer_foreign_keys = ON")
            conn.execute("INSERT INTO run_events (run_id, seq, data) VALUES (999, 0, '{}')")
    assert not store._conn().in_transaction
    assert [r["key"] for r in store.claim_runs(limit=1)] == ["run-0"]  # this thread
    got: list[object] = []

    def other() -> None:  # another thread's connection takes the write lock at once
        other_store = Store(store.path.parent)
        try:
            got.append(other_store.cancel_campaign(cid))
        finally:
            other_store.close()

    t = threading.Thread(target=other)
    t.start()
    t.join(10)
    assert got and store.get_campaign(cid)["status"] == "cancelled"


def test_create_claim_finish_moves_counts_and_completes_campaign(store: Store) -> None:
    cid = store.create_campaign(name="c", spec={"n": 3}, runs=_runs(3))
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "queued"
    assert c["counts"]["queued"] == 3 and c["counts"]["total"] == 3
    assert c["created_at"].endswith("+00:00")

    first = store.claim_runs(limit=2)
    assert [r["key"] for r in first] == ["run-0", "run-1"]
    assert all(r["status"] == "running" and r["attempts"] == 1 for r in first)
    assert all(r["started_at"] is not None for r in first)
    assert first == store.list_runs(cid, status="running")[0]  # returned as stored
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "running"
    assert (c["counts"]["queued"], c["counts"]["running"]) == (1, 2)

    for r in first:
        assert store.finish_run(r["id"], summary=_summary(r["spec"]["seed"]), events=[])
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "running"  # one run still queued
    assert (c["counts"]["queued"], c["counts"]["running"], c["counts"]["done"]) == (1, 0, 2)

    (last,) = store.claim_runs(limit=5)
    assert store.claim_runs(limit=5) == []
    assert store.finish_run(last["id"], summary=_summary(2), events=_events(2))
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "done"
    assert c["counts"]["done"] == 3 and c["counts"]["total"] == 3
    runs, total = store.list_runs(cid, status="done")
    assert total == 3 and all(r["finished_at"] is not None for r in runs)
    assert runs[2]["summary"] == _summary(2)


def test_finishing_twice_stores_events_once(store: Store) -> None:
    cid = store.create_campaign(name="c", spec={}, runs=_runs(1))
    (run,) = store.claim_runs(limit=1)
    assert store.finish_run(run["id"], summary=_summary(0), events=_events(0, 3)) is True
    other = {"seed": 0, "hazards": 99}
    assert store.finish_run(run["id"], summary=other, events=_events(0, 5)) is False
    ev = store.campaign_event_table(cid)
    assert len(ev) == 3
    assert list(ev["event_id"]) == [0, 1, 2]
    runs, _ = store.list_runs(cid)
    assert runs[0]["summary"] == _summary(0)  # the first result stands
    assert len(store.campaign_run_table(cid)) == 1


def test_fail_with_and_without_retry(store: Store) -> None:
    cid = store.create_campaign(name="c", spec={}, runs=_runs(2))
    a, b = store.claim_runs(limit=2)
    store.fail_run(a["id"], error="sumo crashed", retry=True)
    runs, _ = store.list_runs(cid, status="queued")
    assert [(r["id"], r["attempts"]) for r in runs] == [(a["id"], 1)]

    (again,) = store.claim_runs(limit=1)
    assert again["id"] == a["id"] and again["attempts"] == 2
    store.fail_run(a["id"], error="sumo crashed twice", retry=False)
    failed, n_failed = store.list_runs(cid, status="failed")
    assert n_failed == 1 and failed[0]["error"] == "sumo crashed twice"
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "running"  # b still running

    assert store.finish_run(b["id"], summary=_summary(1), events=[])
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "done"
    assert (c["counts"]["done"], c["counts"]["failed"]) == (1, 1)
    store.fail_run(b["id"], error="late", retry=False)  # a done run stays done
    assert store.list_runs(cid, status="done")[1] == 1
    store.fail_run(a["id"], error="retry it later", retry=True)  # a failed run goes back
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "running" and c["counts"]["queued"] == 1


def test_a_campaign_whose_every_run_failed_is_failed(store: Store) -> None:
    cid = store.create_campaign(name="c", spec={}, runs=_runs(2))
    a, b = store.claim_runs(limit=2)
    store.fail_run(a["id"], error="sumo crashed", retry=False)
    store.fail_run(b["id"], error="sumo crashed", retry=False)
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "failed"  # not "done": nothing of it is done
    assert store.list_campaigns(status="failed")[1] == 1
    assert store.list_campaigns(status="done")[1] == 0
    store.fail_run(a["id"], error="retry it", retry=True)  # a retry reopens it
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "running"
    (again,) = store.claim_runs(limit=1)
    assert store.finish_run(again["id"], summary=_summary(0), events=[])
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "done" and c["counts"]["failed"] == 1


def test_a_cancelled_campaigns_run_killed_on_its_last_attempt_is_cancelled(store: Store) -> None:
    cid = store.create_campaign(name="c", spec={}, runs=_runs(1))
    (run,) = store.claim_runs(limit=1)
    assert store.cancel_campaign(cid)
    store.fail_run(run["id"], error="the worker process died (signal 9)", retry=False)
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "cancelled"
    assert (c["counts"]["cancelled"], c["counts"]["failed"]) == (1, 0)


def test_requeue_interrupted_after_a_crash(tmp_path: Path) -> None:
    crashed = Store(tmp_path)
    cid = crashed.create_campaign(name="c", spec={}, runs=_runs(3))
    claimed = crashed.claim_runs(limit=2)
    # The process "dies" here without closing; the service restarts with a new Store.
    with Store(tmp_path) as s:
        assert s.requeue_interrupted() == 2
        c = s.get_campaign(cid)
        assert c is not None and (c["counts"]["queued"], c["counts"]["running"]) == (3, 0)
        again = s.claim_runs(limit=3)
        assert [r["id"] for r in again[:2]] == [r["id"] for r in claimed]
        assert [r["attempts"] for r in again] == [2, 2, 1]
        assert s.requeue_interrupted() == 3
    crashed.close()


def test_cancel_moves_queued_runs_and_claim_skips_them(store: Store) -> None:
    cid = store.create_campaign(name="c", spec={}, runs=_runs(3))
    (running,) = store.claim_runs(limit=1)
    other = store.create_campaign(name="other", spec={}, runs=_runs(2, seeds_from=10))
    assert store.cancel_campaign(cid) is True
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "cancelled"
    assert (c["counts"]["cancelled"], c["counts"]["running"], c["counts"]["queued"]) == (2, 1, 0)

    claimed = store.claim_runs(limit=10)
    assert {r["campaign_id"] for r in claimed} == {other}
    assert store.claim_runs(limit=10, campaign_id=cid) == []
    assert store.cancel_campaign(cid) is False  # already finished
    assert store.cancel_campaign("no-such-id") is False

    assert store.finish_run(running["id"], summary=_summary(0), events=[])  # result kept
    c = store.get_campaign(cid)
    assert c is not None and c["status"] == "cancelled" and c["counts"]["done"] == 1


def test_claim_order_oldest_campaign_first_and_filter(store: Store) -> None:
    old = store.create_campaign(name="old", spec={}, runs=_runs(2))
    new = store.create_campaign(name="new", spec={}, runs=_runs(2))
    assert [r["campaign_id"] for r in store.claim_runs(limit=3)] == [old, old, new]
    (only,) = store.claim_runs(limit=5, campaign_id=new)
    assert only["campaign_id"] == new and only["key"] == "run-1"
    assert store.claim_runs(limit=0) == []


def test_large_campaign_claimed_in_one_call(store: Store) -> None:
    cid = store.create_campaign(name="big", spec={}, runs=_runs(2500))  # > SQLite's 999 variables
    assert len(store.claim_runs(limit=5000)) == 2500
    page, total = store.list_campaigns(limit=2000)
    assert total == 1 and page[0]["counts"]["running"] == 2500
    assert store.get_campaign(cid) == page[0]


def test_list_campaigns_newest_first_filter_and_paging(store: Store) -> None:
    ids = [store.create_campaign(name=f"c{i}", spec={}, runs=_runs(1)) for i in range(5)]
    store.cancel_campaign(ids[1])
    page, total = store.list_campaigns(limit=2, offset=1)
    assert total == 5 and [c["id"] for c in page] == [ids[3], ids[2]]
    cancelled, n = store.list_campaigns(status="cancelled")
    assert n == 1 and cancelled[0]["id"] == ids[1]
    assert cancelled[0]["counts"]["cancelled"] == 1
    runs, total = store.list_runs(ids[0], limit=0)
    assert runs == [] and total == 1
    with pytest.raises(ValueError, match="status"):
        store.list_campaigns(status="finished")
    with pytest.raises(KeyError):
        store.set_campaign_status("nope", "done")


def test_duplicate_run_keys_are_rejected(store: Store) -> None:
    runs = [*_runs(2), ("run-0", {"seed": 5})]
    with pytest.raises(ValueError, match="run-0"):
        store.create_campaign(name="c", spec={}, runs=runs)
    assert store.list_campaigns()[1] == 0


# ---------------------------------------------------------------------------------- concurrency
def test_concurrent_claims_from_threads_never_overlap(tmp_path: Path) -> None:
    shared = Store(tmp_path)
    cid = shared.create_campaign(name="c", spec={}, runs=_runs(120))
    own = Store(tmp_path)  # a second Store object (own connections) in the same process
    barrier = threading.Barrier(4)
    got: list[list[int]] = [[] for _ in range(4)]
    errors: list[BaseException] = []

    def worker(i: int) -> None:
        s = shared if i < 3 else own
        try:
            barrier.wait()
            while runs := s.claim_runs(limit=1 + i % 2):
                for r in runs:
                    got[i].append(r["id"])
                    time.sleep(0.0005)
                    assert s.finish_run(r["id"], summary=_summary(0), events=_events(0, 1))
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors
    ids = [i for g in got for i in g]
    assert len(ids) == len(set(ids)) == 120
    assert sum(1 for g in got if g) >= 2  # the claims really were concurrent
    c = shared.get_campaign(cid)
    assert c is not None and c["status"] == "done" and c["counts"]["done"] == 120
    assert len(shared.campaign_event_table(cid)) == 120
    shared.close()
    own.close()


def test_connections_of_ended_threads_are_closed(tmp_path: Path) -> None:
    # The API runs sync endpoints on worker threads that are discarded when idle and replaced by
    # new ones: each new thread opens a connection, and those of ended threads must not pile up.
    store = Store(tmp_path)
    cid = store.create_campaign(name="c", spec={}, runs=_runs(2))
    db = str(store.path.resolve())

    def db_fds() -> int:
        return sum(1 for f in psutil.Process().open_files() if f.path == db)

    before = db_fds()
    errors: list[BaseException] = []
    held_open = threading.Event()
    release = threading.Event()

    def long_lived() -> None:  # alive throughout: its connection must stay open and usable
        try:
            assert store.get_campaign(cid) is not None
            held_open.set()
            assert release.wait(timeout=60)
            assert store.get_campaign(cid) is not None
        except BaseException as exc:
            errors.append(exc)
            held_open.set()

    def short_lived() -> None:
        try:
            c = store.get_campaign(cid)
            assert c is not None and c["counts"]["total"] == 2
        except BaseException as exc:
            errors.append(exc)

    keeper = threading.Thread(target=long_lived)
    keeper.start()
    assert held_open.wait(timeout=60)
    for _ in range(30):  # one after another: each thread has ended before the next starts
        t = threading.Thread(target=short_lived)
        t.start()
        t.join(timeout=60)
    release.set()
    keeper.join(timeout=60)
    assert not errors
    # this thread's, the keeper's and the last short-lived thread's (closed by the next opener)
    assert len(store._conns) <= 3
    # + the keeper's, the last thread's and one descriptor SQLite keeps from a closed connection
    # for reuse while this process holds a lock on the file; without the fix: one per thread, ~30
    assert db_fds() <= before + 3
    assert store.get_campaign(cid) is not None  # this thread's connection still works
    store.close()
    assert store._conns == []
    assert db_fds() == 0


def _claim_worker(data_dir: str, barrier: Any, out: Any) -> None:
    """Child process: claim and finish runs until none is left; report the ids claimed."""
    s = Store(data_dir)
    mine: list[int] = []
    try:
        barrier.wait(timeout=60)
        while runs := s.claim_runs(limit=2):
            for r in runs:
                mine.append(r["id"])
                time.sleep(0.001)  # "runs" it: the write lock is free meanwhile, as in service
                s.finish_run(r["id"], summary=_summary(0), events=_events(0, 1))
    finally:
        s.close()
        out.put(mine)


def test_concurrent_claims_from_processes_never_overlap(tmp_path: Path) -> None:
    with Store(tmp_path) as s:
        cid = s.create_campaign(name="c", spec={}, runs=_runs(200))
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(2)
    out = ctx.Queue()
    procs = [ctx.Process(target=_claim_worker, args=(str(tmp_path), barrier, out)) for _ in "ab"]
    for p in procs:
        p.start()
    got = [out.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    ids = got[0] + got[1]
    assert len(ids) == len(set(ids)) == 200
    assert got[0] and got[1]  # both processes took part
    with Store(tmp_path) as s:
        c = s.get_campaign(cid)
        assert c is not None and c["status"] == "done" and c["counts"]["done"] == 200
        assert len(s.campaign_event_table(cid)) == 200


# ----------------------------------------------------------------------------- errors to act on
@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores permission bits")
def test_read_only_data_dir_gives_store_error(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(StoreError, match="FLEETSAFE_DATA_DIR") as info:
            Store(ro)
        assert str(ro) in str(info.value) and "not writable" in str(info.value)
        with pytest.raises(StoreError, match="cannot create data directory"):
            Store(ro / "sub")
    finally:
        ro.chmod(0o700)


def test_data_dir_that_is_a_file_gives_store_error(tmp_path: Path) -> None:
    f = tmp_path / "data"
    f.write_text("not a folder")
    with pytest.raises(StoreError, match="not a directory") as info:
        Store(f)
    assert str(f) in str(info.value) and "FLEETSAFE_DATA_DIR" in str(info.value)
    with pytest.raises(StoreError, match="FLEETSAFE_DATA_DIR"):
        Store(f / "sub")  # a folder below a file: fails for root too


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="needs Linux /proc")
def test_unwritable_dir_for_root_too_gives_store_error() -> None:
    # /proc exists and is a directory, but nobody (root included) can create files in it.
    with pytest.raises(StoreError, match="not writable") as info:
        Store("/proc")
    assert "/proc" in str(info.value) and "FLEETSAFE_DATA_DIR" in str(info.value)


def test_corrupt_database_gives_store_error(tmp_path: Path) -> None:
    (tmp_path / DB_FILENAME).write_bytes(b"this is not sqlite" * 100)
    with pytest.raises(StoreError, match="corrupt or not a fleetsafe database"):
        Store(tmp_path)


def test_disk_full_gives_store_error_and_writes_nothing(store: Store) -> None:
    conn = store._conn()
    pages = conn.execute("PRAGMA page_count").fetchone()[0]
    conn.execute(f"PRAGMA max_page_count = {pages + 2}")  # the "disk" is nearly full
    big = [(f"k{i}", {"payload": "x" * 2000}) for i in range(50)]
    with pytest.raises(StoreError, match="disk full"):
        store.create_campaign(name="big", spec={}, runs=big)
    assert store.list_campaigns()[1] == 0  # the campaign row was rolled back with its runs
    conn.execute("PRAGMA max_page_count = 1073741823")
    store.create_campaign(name="small", spec={}, runs=_runs(1))  # the store still works


def test_closed_store_raises(tmp_path: Path) -> None:
    s = Store(tmp_path)
    s.close()
    with pytest.raises(StoreError, match="closed"):
        s.list_campaigns()


# ------------------------------------------------------------------------------ values & tables
def test_non_finite_and_numpy_values_round_trip(store: Store) -> None:
    cid = store.create_campaign(name="c", spec={"mu": [0.5, math.inf]}, runs=_runs(1))
    (run,) = store.claim_runs(limit=1)
    summary = {
        "ttc_p5_s": math.inf,
        "neg": -math.inf,
        "odca_max": math.nan,
        "hazards": np.int64(4),
        "vehicle_km": np.float64(12.5),
    }
    events = [{"min_ttc_s": math.inf, "min_gap_m": math.nan, "collision": np.bool_(True)}]
    assert store.finish_run(run["id"], summary=summary, events=events)

    got = store.list_runs(cid)[0][0]["summary"]
    assert got["ttc_p5_s"] == math.inf and got["neg"] == -math.inf
    assert math.isnan(got["odca_max"])
    assert got["hazards"] == 4 and got["vehicle_km"] == 12.5
    c = store.get_campaign(cid)
    assert c is not None and c["spec"]["mu"] == [0.5, math.inf]
    table = store.campaign_run_table(cid)
    assert table.loc[0, "ttc_p5_s"] == math.inf and math.isnan(table.loc[0, "odca_max"])
    ev = store.campaign_event_table(cid)
    assert ev.loc[0, "min_ttc_s"] == math.inf and math.isnan(ev.loc[0, "min_gap_m"])
    assert bool(ev.loc[0, "collision"]) is True


def test_run_and_event_tables(store: Store) -> None:
    runs = [
        ("a", {"scenario": "s", "variant": "off", "mu": 0.8, "penetration_rate": 0.0, "seed": 1,
               "pattern": None, "extra": {"duration_s": 60}}),
        ("b", {"scenario": "s", "variant": "auto", "mu": 0.8, "penetration_rate": 0.5, "seed": 2,
               "pattern": None, "extra": {"duration_s": 60}}),
        ("c", {"scenario": "s", "variant": "auto", "mu": 0.8, "penetration_rate": 0.5, "seed": 3,
               "pattern": None, "extra": {"duration_s": 60}}),
    ]  # fmt: skip
    cid = store.create_campaign(name="c", spec={}, runs=runs)
    a, b, c = store.claim_runs(limit=3)
    # The summary repeats the identity fields; a wrong echo must not replace the spec's value.
    summary = {"scenario": "WRONG", "seed": 99, "hazards": 2, "collisions": 1}
    store.finish_run(a["id"], summary=summary, events=_events(1, 2))
    store.finish_run(b["id"], summary={"hazards": 1, "collisions": 0}, events=[])
    store.fail_run(c["id"], error="boom", retry=False)  # not in the tables

    t = store.campaign_run_table(cid)
    assert list(t["key"]) == ["a", "b"]
    assert list(t["run_id"]) == [a["id"], b["id"]]
    assert list(t["scenario"]) == ["s", "s"] and list(t["seed"]) == [1, 2]
    assert list(t["extra.duration_s"]) == [60, 60]
    assert list(t["hazards"]) == [2, 1]

    ev = store.campaign_event_table(cid)
    assert len(ev) == 2 and set(ev["run_id"]) == {a["id"]}
    assert list(ev["seed"]) == [1, 1]  # the run's seed, not the event's field of that name
    for col in ("scenario", "variant", "mu", "penetration_rate", "event_id", "samples"):
        assert col in ev.columns
    assert list(ev["samples"]) == [10, 11]

    empty = store.campaign_run_table("unknown")
    assert len(empty) == 0 and list(empty.columns) == ["run_id", "key"]
    assert len(store.campaign_event_table("unknown")) == 0
