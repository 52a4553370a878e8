"""Graceful shutdown of a real server on SIGTERM, mid-campaign: with a long grace the running
runs finish and are stored; with a short one they go back in the queue without counting the
attempt. After restarts the campaign completes, every run is stored once, and the statistics
equal those of an uninterrupted run of the same campaign."""

from __future__ import annotations

import json
import os
import sqlite3
import time
from pathlib import Path

import httpx
import pytest

from api.process import ServerProcess
from service.campaign import LocalExecutor, parse_campaign
from service.runner import CampaignRunner, submit_campaign
from service.stats import campaign_statistics, results_json
from service.store import Store

pytestmark = pytest.mark.sumo

KEY = "shutdown-key"
SPEC = {"name": "sigterm", "scenario": "motorway-hazards", "penetration_rates": [0.0, 1.0],
        "mu": [0.8], "variants": ["auto"], "seeds": 3, "duration_s": 120.0}  # fmt: skip
# 6 runs of ~3 s each on 2 workers


def runs_of(data: Path) -> list[tuple]:
    with sqlite3.connect(data / "fleetsafe.sqlite3") as db:
        return db.execute("SELECT id, status, attempts, summary FROM runs ORDER BY id").fetchall()


def progress(s: ServerProcess, cid: str) -> dict[str, int]:
    return httpx.get(f"{s.url}/campaigns/{cid}", timeout=10).json()["progress"]


def wait_for(s: ServerProcess, cid: str, *, done: int, running: int = 0) -> None:
    deadline = time.monotonic() + 120
    while True:
        p = progress(s, cid)
        if p["done"] >= done and p["running"] >= running:
            return
        assert time.monotonic() < deadline, f"stuck at {p}"
        time.sleep(0.1)


def sigterm(s: ServerProcess) -> float:
    t0 = time.monotonic()
    code = s.terminate(timeout_s=60)
    # uvicorn re-raises the signal after its graceful shutdown: killed by SIGTERM, or 0
    assert code in (0, -15), s.text()[-3000:]
    return time.monotonic() - t0


def reference_rows(data: Path) -> list[dict]:
    os.environ["FLEETSAFE_TELEMETRY"] = "off"
    try:
        store = Store(data)
        executor = LocalExecutor(2)
        runner = CampaignRunner(store=store, executor=executor)
        cid = submit_campaign(store, parse_campaign(SPEC))
        runner.start()
        try:
            record = runner.wait(cid, timeout_s=300)
        finally:
            runner.stop()
            executor.shutdown()
        table = campaign_statistics(store.campaign_run_table(cid), store.campaign_event_table(cid))
        return results_json(record, table)["rows"]
    finally:
        os.environ.pop("FLEETSAFE_TELEMETRY", None)


def test_sigterm_finishes_or_requeues_running_runs_and_the_campaign_completes(tmp_path):
    data = tmp_path / "data"
    env = {"FLEETSAFE_TELEMETRY": "off", "FLEETSAFE_API_KEYS": KEY, "FLEETSAFE_WORKERS": "2"}

    # 1. A long grace: the runs running at SIGTERM finish and are stored before the exit.
    s = ServerProcess(data, env={**env, "FLEETSAFE_SHUTDOWN_GRACE_S": "60"})
    s.start()
    try:
        r = httpx.post(f"{s.url}/campaigns", json=SPEC, headers={"Authorization": f"Bearer {KEY}"})
        cid = r.json()["id"]
        wait_for(s, cid, done=0, running=2)
        at_signal = progress(s, cid)
        sigterm(s)
    finally:
        s.stop()
    rows = runs_of(data)
    assert not [r for r in rows if r[1] == "running"]
    done_after_first = sum(r[1] == "done" for r in rows)
    assert done_after_first >= at_signal["done"] + at_signal["running"]
    assert done_after_first < len(rows)  # queued runs did not start during the shutdown
    assert "no run was left running" in s.text()

    # 2. A short grace: the runs running at SIGTERM are put back in the queue, attempt unspent.
    s = ServerProcess(data, env={**env, "FLEETSAFE_SHUTDOWN_GRACE_S": "0.2"})
    s.start()
    try:
        wait_for(s, cid, done=done_after_first, running=1)
        took_s = sigterm(s)
    finally:
        s.stop()
    assert took_s < 15
    rows = runs_of(data)
    assert not [r for r in rows if r[1] == "running"]
    queued = [r for r in rows if r[1] == "queued"]
    assert queued and all(r[2] == 0 for r in queued)  # the interrupted attempt is not counted
    logs = [json.loads(ln) for ln in s.text().splitlines() if ln.startswith("{")]
    requeued = [r for r in logs if "re-queued after a grace" in r["message"]]
    assert requeued and requeued[0]["run_ids"]

    # 3. Restart: the campaign completes; each run was stored once and ran to the end once.
    s = ServerProcess(data, env=env)
    s.start()
    try:
        deadline = time.monotonic() + 180
        while (p := progress(s, cid))["done"] + p["failed"] < p["total"]:
            assert time.monotonic() < deadline
            time.sleep(0.3)
        assert p["done"] == 6 and p["failed"] == 0
        rows_http = httpx.get(f"{s.url}/campaigns/{cid}/results", timeout=30).json()["rows"]
    finally:
        s.stop()
    rows = runs_of(data)
    assert all(r[1] == "done" and r[2] == 1 and r[3] for r in rows)
    with sqlite3.connect(data / "fleetsafe.sqlite3") as db:
        per_run = db.execute("SELECT run_id, COUNT(*), MAX(seq) FROM run_events GROUP BY run_id")
        assert all(n == top + 1 for _, n, top in per_run)  # no event row stored twice
    assert sum(r["runs"] for r in rows_http) == 6
    assert rows_http == reference_rows(tmp_path / "reference")
