"""Operations of a real server running a real (tiny) campaign: Prometheus metrics at /metrics
agree with the store, and the JSON log lines carry the campaign and run ids."""

from __future__ import annotations

import json
import time

import httpx
import pytest
from prometheus_client.parser import text_string_to_metric_families

from api.process import ServerProcess

pytestmark = pytest.mark.sumo

KEY = "ops-key"
SPEC = {"name": "ops", "scenario": "motorway-hazards", "penetration_rates": [0.0, 0.5],
        "mu": [0.8], "variants": ["auto"], "seeds": 1, "duration_s": 61.0}  # fmt: skip


def samples(text: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    out = {}
    for fam in text_string_to_metric_families(text):
        for s in fam.samples:
            out[(s.name, tuple(sorted(s.labels.items())))] = s.value
    return out


def test_metrics_and_json_logs_of_a_campaign(tmp_path):
    env = {"FLEETSAFE_TELEMETRY": "off", "FLEETSAFE_API_KEYS": KEY, "FLEETSAFE_WORKERS": "2"}
    with ServerProcess(tmp_path / "data", env=env) as s:
        r = httpx.post(f"{s.url}/campaigns", json=SPEC, headers={"Authorization": f"Bearer {KEY}"})
        assert r.status_code == 202
        cid = r.json()["id"]
        deadline = time.monotonic() + 120
        while httpx.get(f"{s.url}/campaigns/{cid}").json()["status"] != "done":
            assert time.monotonic() < deadline, "the campaign did not finish"
            time.sleep(0.3)
        m = httpx.get(f"{s.url}/metrics")
        assert m.headers["content-type"].startswith("text/plain")
        got = samples(m.text)
    assert got[("fleetsafe_runs", (("status", "done"),))] == 2
    for status in ("queued", "running", "failed", "cancelled"):
        assert got[("fleetsafe_runs", (("status", status),))] == 0
    assert got[("fleetsafe_campaigns", (("status", "done"),))] == 1
    assert got[("fleetsafe_campaigns_count", ())] == 1
    n = got[("fleetsafe_run_duration_seconds_count", (("outcome", "done"),))]
    total_s = got[("fleetsafe_run_duration_seconds_sum", (("outcome", "done"),))]
    assert n == 2 and 0.2 < total_s / n < 60  # a real SUMO run of 61 s simulated time
    poll = (("method", "GET"), ("route", "/campaigns/{campaign_id}"), ("status", "200"))
    polls = got[("fleetsafe_http_requests_total", poll)]
    assert polls >= 1  # routes are templates, never raw paths

    records = []
    for line in s.text().splitlines():
        if line.startswith("{"):
            records.append(json.loads(line))
    assert records and all({"time", "level", "logger", "message"} <= set(r) for r in records)
    submitted = [r for r in records if r["message"] == "campaign submitted"]
    assert submitted[0]["campaign_id"] == cid and submitted[0]["runs"] == 2
    started = [r for r in records if r["message"] == "run started"]
    done = [r for r in records if r["message"] == "run done"]
    assert {r["campaign_id"] for r in started + done} == {cid}
    assert len({r["run_id"] for r in done}) == 2 and all(r["duration_s"] > 0 for r in done)
    assert {r["run_key"] for r in done} == {
        "motorway-hazards/p0/mu0.8/auto/s1", "motorway-hazards/p0.5/mu0.8/auto/s1",
    }  # fmt: skip
    assert any(r["message"] == "campaign finished" and r["campaign_id"] == cid for r in records)
    assert any(r["logger"] == "uvicorn.access" for r in records)  # uvicorn's lines are JSON too
