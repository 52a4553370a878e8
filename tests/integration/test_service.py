"""The campaign service for real: uvicorn over HTTP, SQLite, kill -9 recovery, Dask cluster."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest

from service.campaign import DaskExecutor, LocalExecutor, parse_campaign
from service.runner import CampaignRunner, submit_campaign
from service.stats import campaign_statistics, results_json
from service.store import Store
from service.topology import free_port

pytestmark = pytest.mark.sumo

ROOT = Path(__file__).resolve().parents[2]
KEY = "test-key-123"
SMALL = {
    "name": "small",
    "scenario": "paper-ds1",
    "penetration_rates": [0.0, 1.0],
    "mu": [0.6],
    "variants": ["auto"],
    "seeds": [3],
}  # 2 penetration rates x 4 patterns = 8 runs


class Server:
    def __init__(self, data: Path, *, keys: str | None = KEY) -> None:
        self.data = data
        self.keys = keys
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        env = dict(os.environ, FLEETSAFE_DATA_DIR=str(self.data), FLEETSAFE_WORKERS="2")
        env.pop("FLEETSAFE_API_KEYS", None)
        if self.keys is not None:
            env["FLEETSAFE_API_KEYS"] = self.keys
        self.log = self.data.parent / f"server-{self.port}.log"
        self.data.parent.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, "-m", "uvicorn", "--factory", "api.app:create_app",
               "--host", "127.0.0.1", "--port", str(self.port)]  # fmt: skip
        with open(self.log, "ab") as log:
            self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=log)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(self.url + "/health", timeout=1).status_code == 200:
                    return
            except httpx.HTTPError:
                time.sleep(0.2)
        raise AssertionError("the server did not come up")

    def kill9(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()


@pytest.fixture
def server(tmp_path):
    s = Server(tmp_path / "data")
    s.start()
    yield s
    s.stop()


def auth() -> dict[str, str]:
    return {"Authorization": f"Bearer {KEY}"}


def wait_done(url: str, cid: str, timeout_s: float = 240) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        c = httpx.get(f"{url}/campaigns/{cid}", timeout=10).json()
        if c["progress"]["queued"] + c["progress"]["running"] == 0:
            return c
        time.sleep(0.5)
    raise AssertionError(f"campaign {cid} did not finish")


def in_process_results(data: Path, spec: dict, executor) -> list[dict]:
    """The campaign through the same store and dispatcher, without a server (and without
    telemetry: the results must not depend on it)."""
    os.environ["FLEETSAFE_TELEMETRY"] = "off"
    try:
        return _in_process_results(data, spec, executor)
    finally:
        os.environ.pop("FLEETSAFE_TELEMETRY", None)


def _in_process_results(data: Path, spec: dict, executor) -> list[dict]:
    store = Store(data)
    runner = CampaignRunner(store=store, executor=executor)
    cid = submit_campaign(store, parse_campaign(spec))
    runner.start()
    try:
        record = runner.wait(cid, timeout_s=300)
    finally:
        runner.stop()
        executor.shutdown()
    table = campaign_statistics(store.campaign_run_table(cid), store.campaign_event_table(cid))
    return results_json(record, table)["rows"]


def test_a_whole_campaign_over_http(server):
    r = httpx.post(f"{server.url}/campaigns", json=SMALL, headers=auth(), timeout=30)
    assert r.status_code == 202
    cid = r.json()["id"]
    assert r.headers["location"] == f"/campaigns/{cid}"
    c = wait_done(server.url, cid)
    assert c["status"] == "done" and c["progress"]["done"] == 8
    body = httpx.get(f"{server.url}/campaigns/{cid}/results", timeout=30).json()
    rows = body["rows"]
    assert body["campaign"]["id"] == cid
    assert {r["penetration_rate"] for r in rows} == {0.0, 1.0}
    for key in ("scenario", "variant", "mu", "penetration_rate", "runs", "vehicle_km", "hazards",
                "collisions", "collision_rate", "collision_rate_ci_low", "collision_rate_ci_high",
                "utilisation_mean", "utilisation_p95", "utilisation_max",
                "auto_activations_per_hazard"):  # fmt: skip
        assert key in rows[0]
    by_p = {r["penetration_rate"]: r for r in rows}
    # Everyone equipped: the automatic system acts and collisions fall against nobody equipped.
    assert by_p[1.0]["auto_activations_per_hazard"] > 0 == by_p[0.0]["auto_activations_per_hazard"]
    assert by_p[1.0]["collisions"] < by_p[0.0]["collisions"]
    csv = httpx.get(f"{server.url}/campaigns/{cid}/results?format=csv", timeout=30)
    assert csv.headers["content-type"].startswith("text/csv") and "collision_rate" in csv.text
    for accept, kind in (
        ("text/csv", "text/csv"),
        ("application/vnd.apache.parquet;q=0.9, */*", "application/vnd.apache.parquet"),
        ("*/*", "application/json"),
    ):
        got = httpx.get(f"{server.url}/campaigns/{cid}/results", headers={"accept": accept})
        assert got.headers["content-type"].startswith(kind), (accept, got.headers)
    assert httpx.get(f"{server.url}/campaigns/{cid}/results", headers={"accept": "text/csv"}).text \
        == csv.text  # fmt: skip
    png = httpx.get(f"{server.url}/campaigns/{cid}/plots/collision_rate.png", timeout=60)
    assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
    runs = httpx.get(f"{server.url}/campaigns/{cid}/runs?limit=3", timeout=10).json()
    assert runs["total"] == 8 and len(runs["items"]) == 3
    listed = httpx.get(f"{server.url}/campaigns?status=done", timeout=10).json()
    assert cid in [c["id"] for c in listed["items"]]


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({**SMALL, "penetration_rates": [1.5]}, "penetration_rates"),
        ({**SMALL, "mu": [0.0]}, "mu"),
        ({**SMALL, "mu": [3.0]}, "mu"),
        ({**SMALL, "seeds": -2}, "seeds"),
        ({**SMALL, "scenario": "no-such-scenario"}, "scenario"),
        ({**SMALL, "seeds": 10_000, "penetration_rates": [0, 0.5, 1]}, "grid"),
        ({k: v for k, v in SMALL.items() if k != "mu"}, "mu"),
    ],
)
def test_bad_campaigns_are_refused_and_nothing_is_stored(server, body, field):
    r = httpx.post(f"{server.url}/campaigns", json=body, headers=auth(), timeout=30)
    assert r.status_code == 422
    assert r.headers["content-type"].startswith("application/problem+json")
    assert field in json.dumps(r.json())
    assert httpx.get(f"{server.url}/campaigns", timeout=10).json()["total"] == 0


def test_writes_need_a_valid_key_and_unknown_ids_are_404(server):
    assert httpx.post(f"{server.url}/campaigns", json=SMALL, timeout=10).status_code == 401
    wrong = {"Authorization": "Bearer nope"}
    assert (
        httpx.post(f"{server.url}/campaigns", json=SMALL, headers=wrong, timeout=10).status_code
        == 401
    )
    r = httpx.get(f"{server.url}/campaigns/{'0' * 32}", timeout=10)
    assert r.status_code == 404 and r.headers["content-type"].startswith("application/problem+json")
    bad = httpx.post(
        f"{server.url}/campaigns",
        content=b"{not json",
        headers={**auth(), "content-type": "application/json"},
    )
    assert bad.status_code == 422


def test_kill_9_mid_campaign_then_restart_gives_the_uninterrupted_results(tmp_path):
    s = Server(tmp_path / "data")
    s.start()
    try:
        cid = httpx.post(f"{s.url}/campaigns", json=SMALL, headers=auth(), timeout=30).json()["id"]
        deadline = time.monotonic() + 120
        while httpx.get(f"{s.url}/campaigns/{cid}", timeout=10).json()["progress"]["done"] < 2:
            assert time.monotonic() < deadline
            time.sleep(0.2)
        s.kill9()
        s.start()
        c = wait_done(s.url, cid)
        assert c["progress"]["done"] == 8 and c["progress"]["failed"] == 0
        rows = httpx.get(f"{s.url}/campaigns/{cid}/results", timeout=30).json()["rows"]
    finally:
        s.stop()
    reference = in_process_results(tmp_path / "ref", SMALL, LocalExecutor(2))
    assert rows == reference


def test_a_dask_cluster_gives_the_same_results_as_the_local_pool(tmp_path, dask_cluster):
    cluster = dask_cluster(["--nthreads", "1", "--nworkers", "2"], n_workers=2)
    dask_rows = in_process_results(tmp_path / "dask", SMALL, DaskExecutor(cluster.address))
    local_rows = in_process_results(tmp_path / "local", SMALL, LocalExecutor(2))
    assert dask_rows == local_rows


def cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args], capture_output=True, text=True, cwd=ROOT,
        timeout=120,
    )  # fmt: skip


def test_campaign_commands_against_the_service(server, tmp_path):
    spec = tmp_path / "small.toml"
    spec.write_text(
        'name = "small"\nscenario = "paper-ds1"\npenetration_rates = [0.0, 1.0]\n'
        'mu = [0.6]\nvariants = ["auto"]\nseeds = [3]\n'
    )
    sub = cli("campaign", "submit", str(spec), "--url", server.url, "--key", KEY)
    assert sub.returncode == 0, sub.stderr
    cid = sub.stdout.strip()
    wait_done(server.url, cid)
    st = cli("campaign", "status", cid, "--url", server.url)
    assert json.loads(st.stdout)["status"] == "done"
    res = cli("campaign", "results", cid, "--url", server.url, "--format", "csv")
    assert res.returncode == 0 and res.stdout.startswith("scenario,")
    # A second campaign, cancelled at once: it ends cancelled and its runs stop.
    cid2 = cli("campaign", "submit", str(spec), "--url", server.url, "--key", KEY).stdout.strip()
    assert cli("campaign", "cancel", cid2, "--url", server.url, "--key", KEY).stdout.strip() == (
        "cancelled"
    )
    deadline = time.monotonic() + 30
    while True:
        c = httpx.get(f"{server.url}/campaigns/{cid2}", timeout=10).json()
        if c["progress"]["running"] == 0:
            break
        assert time.monotonic() < deadline, "cancelled runs kept running"
        time.sleep(0.3)
    assert c["status"] == "cancelled" and c["progress"]["done"] < 8
    assert cli("campaign", "status", "nope", "--url", server.url).returncode == 2
    assert cli("campaign", "submit", str(spec), "--url", server.url).returncode == 2  # no key


def test_a_key_is_created_at_first_start_and_only_its_hash_is_kept(tmp_path):
    s = Server(tmp_path / "data", keys=None)
    s.start()
    try:
        text = s.log.read_text()
        lines = [ln.strip() for ln in text.splitlines()]
        key = lines[lines.index(next(ln for ln in lines if "created an API key" in ln)) + 1]
        assert len(key) >= 32
        stored = (tmp_path / "data" / "api_keys.json").read_text()
        assert key not in stored
        assert json.loads(stored)["keys"][0]["scope"] == "admin"
        r = httpx.post(f"{s.url}/campaigns", json=SMALL, headers={"Authorization": f"Bearer {key}"})
        assert r.status_code == 202
        httpx.post(
            f"{s.url}/campaigns/{r.json()['id']}/cancel", headers={"Authorization": f"Bearer {key}"}
        )
    finally:
        s.stop()


def test_reads_can_require_a_key(tmp_path, monkeypatch):
    monkeypatch.setenv("FLEETSAFE_READS_NEED_KEY", "true")
    s = Server(tmp_path / "data")
    s.start()
    try:
        assert httpx.get(f"{s.url}/campaigns", timeout=10).status_code == 401
        assert httpx.get(f"{s.url}/campaigns", headers=auth(), timeout=10).status_code == 200
        assert httpx.get(f"{s.url}/health", timeout=10).status_code == 200  # liveness stays open
    finally:
        s.stop()
