"""A bounded load test (the full one is `python -m api.loadtest`, 50 clients for 60 s): 10
concurrent clients submit one-run campaigns and poll them for 10 s against a real server with
real SUMO runs; no request fails, latency stays bounded, and the store is intact afterwards."""

from __future__ import annotations

import json

import pytest

from api.loadtest import run_load

pytestmark = pytest.mark.sumo


def test_ten_clients_for_ten_seconds(tmp_path):
    report = run_load(clients=10, seconds=10.0, workers=2, data_dir=tmp_path / "data",
                      drain_s=240.0)  # fmt: skip
    print(json.dumps(report, indent=2))
    assert report["error_count"] == 0, report["errors"]
    assert report["campaigns_accepted"] >= 10  # every client got at least one in
    assert report["store"]["runs_done"] == report["campaigns_accepted"]
    failed = [name for name, ok in report["store"]["checks"].items() if not ok]
    assert not failed, failed
    # 2 shared cores, both busy with SUMO runs: a bound that catches a stalled server
    assert report["latency"]["all"]["p99_ms"] < 5000
    assert report["ok"]
