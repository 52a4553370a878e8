"""docker/: the compose file checked against the settings the processes read (no Docker engine
here), the Dockerfile's promises, and the same topology as local processes (`service.topology`:
a Zenoh router, `dask scheduler`, two `dask worker`s, `fleetsafe serve`) end to end: a campaign
submitted over HTTP runs on the Dask workers and its live telemetry arrives through the
router."""

from __future__ import annotations

import json
import os
import re
import shlex
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx
import psutil
import pytest

from service.assist_config import AssistSettings
from service.settings import Settings, SettingsError, load_settings
from service.telemetry import TelemetrySettings
from service.topology import (
    COMPOSE_FILE,
    ComposePorts,
    Topology,
    TopologyError,
    interpolate,
    load_compose,
    service_command,
    service_environment,
)

ROOT = Path(__file__).resolve().parents[2]
DOCKERFILE = ROOT / "docker" / "Dockerfile"
KEY = "deploy-test-key-0123456789"


def setting_names() -> dict[str, type]:
    """Every environment variable a fleetsafe process reads as a setting -> its model."""
    names: dict[str, type] = {}
    for model in (Settings, TelemetrySettings, AssistSettings):
        prefix = model.model_config.get("env_prefix", "")
        for field in model.model_fields:
            names[(prefix + field).upper()] = model
    return names


def compose_env_values(compose: dict, service: str, variables: dict[str, str]) -> dict[str, str]:
    return {k: interpolate(v, variables) for k, v in service_environment(compose, service).items()}


# --------------------------------------------------------------------------- compose, statically
def test_the_compose_file_has_the_topology_and_consistent_ports():
    compose = load_compose()
    services = compose["services"]
    assert set(services) == {"zenohd", "scheduler", "worker", "service"}
    ports = ComposePorts.of(compose)
    assert (ports.zenoh, ports.scheduler, ports.http) == (7447, 8786, 8000)
    assert services["zenohd"]["image"].startswith("eclipse/zenoh:")
    assert "--no-multicast-scouting" in service_command(compose, "zenohd")
    # Two Dask workers, one simulation each, connected to the scheduler's port.
    assert services["worker"]["deploy"]["replicas"] == 2
    worker = service_command(compose, "worker")
    assert worker[:2] == ["dask", "worker"] and f"tcp://scheduler:{ports.scheduler}" in worker
    assert worker[worker.index("--nthreads") + 1] == "1"
    assert service_command(compose, "scheduler")[:2] == ["dask", "scheduler"]
    assert service_command(compose, "service")[:2] == ["fleetsafe", "serve"]
    # Published ports map to the ports the processes listen on.
    assert services["service"]["ports"] == [f"{ports.http}:{ports.http}"]
    assert services["zenohd"]["ports"] == [f"{ports.zenoh}:{ports.zenoh}"]
    assert str(ports.scheduler) in [str(p) for p in services["scheduler"]["expose"]]
    assert str(ports.scheduler) in " ".join(services["scheduler"]["healthcheck"]["test"])
    # Addresses in the settings name the compose services and their ports.
    env = {name: service_environment(compose, name) for name in services}
    assert env["service"]["FLEETSAFE_DASK_ADDRESS"] == f"tcp://scheduler:{ports.scheduler}"
    for name in ("service", "worker"):
        assert env[name]["FLEETSAFE_ZENOH_CONNECT"] == f"tcp/zenohd:{ports.zenoh}"
        assert env[name]["FLEETSAFE_TELEMETRY"] == "on"
    assert env["service"]["FLEETSAFE_DATA_DIR"] in [
        v.split(":", 1)[1] for v in services["service"]["volumes"]
    ]
    for name in ("service", "worker"):
        deps = services[name]["depends_on"]
        assert deps["scheduler"]["condition"] == "service_healthy" and "zenohd" in deps
    # The service gets longer than its own shutdown grace before Docker kills it.
    grace = float(env["service"]["FLEETSAFE_SHUTDOWN_GRACE_S"])
    assert float(services["service"]["stop_grace_period"].rstrip("s")) > grace


def test_every_fleetsafe_variable_in_compose_is_a_valid_setting(monkeypatch):
    compose = load_compose()
    known = setting_names()
    seen = set()
    for name in compose["services"]:
        values = compose_env_values(compose, name, {"FLEETSAFE_API_KEYS": KEY})
        for var in values:
            if var.startswith("FLEETSAFE_"):
                assert var in known, f"{name}: {var} is not a setting of the service"
                assert not var.startswith("FLEETSAFE_FAULT_"), "a test hook in the deployment"
                seen.add(var)
        # The values pass the settings models, as the processes would load them.
        for var in list(known):
            monkeypatch.delenv(var, raising=False)
        for var, value in values.items():
            monkeypatch.setenv(var, value)
        if name == "service":
            s = load_settings()
            assert s.dask_address == values["FLEETSAFE_DASK_ADDRESS"]
            assert str(s.data_dir) == "/data" and s.key_list() == [KEY]
        t = TelemetrySettings()
        assert t.telemetry == "on" or name in ("zenohd", "scheduler")
        AssistSettings()
    # ${VAR} interpolations only pass on settings (or give their defaults).
    text = COMPOSE_FILE.read_text()
    for var in re.findall(r"\$\{([A-Za-z_][A-Za-z0-9_]*)", text):
        assert var in known, f"${{{var}}} is not a setting"
    assert {"FLEETSAFE_DASK_ADDRESS", "FLEETSAFE_ZENOH_CONNECT", "FLEETSAFE_API_KEYS"} <= seen
    # A wrong value would be refused by name: the check above has teeth.
    monkeypatch.setenv("FLEETSAFE_MAX_ATTEMPTS", "0")
    with pytest.raises(SettingsError, match="FLEETSAFE_MAX_ATTEMPTS"):
        load_settings()


def test_interpolation_follows_compose_rules():
    assert interpolate("${A:-x}", {}) == "x"
    assert interpolate("${A:-x}", {"A": ""}) == "x"
    assert interpolate("${A-x}", {"A": ""}) == ""
    assert interpolate("a$${A}b", {"A": "1"}) == "a${A}b"
    assert interpolate("${A}/${B:-2}", {"A": "1"}) == "1/2"
    with pytest.raises(TopologyError, match=r"\$\{A\} must be set: needed"):
        interpolate("${A:?needed}", {})


def dockerfile_instructions() -> list[tuple[str, str]]:
    text = DOCKERFILE.read_text().replace("\\\n", " ")
    out = []
    for line in text.splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            op, _, rest = line.partition(" ")
            out.append((op.upper(), rest.strip()))
    return out


def test_the_dockerfile_runs_the_service_unprivileged_with_a_health_check():
    ins = dockerfile_instructions()
    ops = [op for op, _ in ins]
    assert ins[0][0] == "FROM" and ins[0][1].startswith("python:3.11")
    users = [arg for op, arg in ins if op == "USER"]
    assert users and users[-1] not in ("root", "0")
    assert ops.index("USER") < ops.index("CMD")  # nothing runs as root
    useradd = next(arg for op, arg in ins if op == "RUN" and "useradd" in arg)
    assert users[-1] in useradd.split() and "chown" in useradd
    # Health check: GET /health on the port the service listens on (compose's port).
    port = ComposePorts.of(load_compose()).http
    (health,) = [arg for op, arg in ins if op == "HEALTHCHECK"]
    assert f"http://127.0.0.1:{port}/health" in health
    assert [arg for op, arg in ins if op == "EXPOSE"] == [str(port)]
    cmd = json.loads(next(arg for op, arg in ins if op == "CMD"))
    assert cmd[:2] == ["fleetsafe", "serve"] and cmd[cmd.index("--port") + 1] == str(port)
    # SUMO from the eclipse-sumo package: installed with the project, checked at build time.
    pyproject = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'"eclipse-sumo[<>=]', pyproject) and re.search(r'"libsumo[<>=]', pyproject)
    install = next(arg for op, arg in ins if op == "RUN" and "pip install" in arg)
    assert "sumo_binary()" in install and "--version" in install
    # The run's compiled parts are built into caches at build time (no compiler at run time).
    assert "compiled import warm" in install and "native_read import warm" in install
    env = " ".join(arg for op, arg in ins if op == "ENV")
    assert "NUMBA_CACHE_DIR=" in env and "FLEETSAFE_NATIVE_CACHE_DIR=" in env
    assert not any(op == "RUN" and re.search(r"apt-get install[^&]*\bsumo\b", a) for op, a in ins)
    # Everything COPY'd exists in the build context (the repository root).
    for op, arg in ins:
        if op == "COPY":
            *sources, _dest = shlex.split(arg)
            for src in sources:
                assert (ROOT / src).exists(), src


# --------------------------------------------------------------------------- end to end
class Collector:
    def __init__(self, endpoint: str) -> None:
        import zenoh

        import service.telemetry as tm

        cfg = tm.zenoh_config(tm.TelemetrySettings(zenoh_connect=endpoint), role="run")
        self.session = zenoh.open(cfg)
        self.got: list[tuple[str, dict]] = []
        self._lock = threading.Lock()
        self.sub = self.session.declare_subscriber("fleetsafe/**", self._on)

    def _on(self, sample) -> None:
        with self._lock:
            self.got.append((str(sample.key_expr), json.loads(sample.payload.to_string())))

    def samples(self) -> list[tuple[str, dict]]:
        with self._lock:
            return list(self.got)

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


@pytest.mark.sumo
def test_the_local_topology_runs_a_campaign_with_live_telemetry_through_the_router(tmp_path):
    # One run's first attempt dies inside SUMO on its Dask worker (the fault hook in the
    # workers' environment): the service retries it and the campaign completes.
    faults = {
        "FLEETSAFE_FAULT_RUN": "*/p1/*/s2",
        "FLEETSAFE_FAULT_KIND": "segv",
        "FLEETSAFE_FAULT_TIMES": "1",
        "FLEETSAFE_FAULT_STATE_DIR": str(tmp_path / "fault"),
    }
    topo = Topology(tmp_path / "topo", api_key=KEY, extra_env=faults)
    assert topo.n_workers == 2  # the compose replicas
    with topo:
        # Each process got its compose environment, rewritten to this machine.
        svc_env = psutil.Process(topo.procs["service"].pid).environ()
        assert svc_env["FLEETSAFE_DASK_ADDRESS"] == topo.dask_address
        assert svc_env["FLEETSAFE_ZENOH_CONNECT"] == topo.zenoh_endpoint
        assert svc_env["FLEETSAFE_DATA_DIR"] == str(topo.data_dir)
        wenv = psutil.Process(topo.procs["worker-2"].pid).environ()
        assert wenv["FLEETSAFE_ZENOH_CONNECT"] == topo.zenoh_endpoint
        assert "FLEETSAFE_DATA_DIR" not in wenv
        health = httpx.get(topo.url + "/health", timeout=10).json()
        assert health["status"] == "ok" and health["workers"] == 2  # the Dask cluster's threads

        collector = Collector(topo.zenoh_endpoint)
        try:
            time.sleep(0.5)
            spec = {"name": "deploy", "scenario": "motorway-hazards",
                    "penetration_rates": [0.0, 1.0], "mu": [0.8], "variants": ["auto"],
                    "seeds": 2, "duration_s": 90.0, "hazard_rate_per_veh_h": 20.0}  # fmt: skip
            assert httpx.post(topo.url + "/campaigns", json=spec, timeout=30).status_code == 401
            r = httpx.post(topo.url + "/campaigns", json=spec, timeout=30,
                           headers={"Authorization": f"Bearer {KEY}"})  # fmt: skip
            assert r.status_code == 202, r.text
            cid = r.json()["id"]
            deadline = time.monotonic() + 150
            while True:
                c = httpx.get(f"{topo.url}/campaigns/{cid}", timeout=10).json()
                if c["progress"]["queued"] + c["progress"]["running"] == 0:
                    break
                assert time.monotonic() < deadline, f"campaign not finished: {c['progress']}"
                time.sleep(0.5)
            time.sleep(1.0)  # the last events and progress in flight
            got = collector.samples()
        finally:
            collector.close()
        assert c["status"] == "done" and c["progress"]["done"] == 4, c["progress"]
        rows = httpx.get(f"{topo.url}/campaigns/{cid}/results", timeout=30).json()["rows"]
        assert sorted(r["penetration_rate"] for r in rows) == [0.0, 1.0]
        assert all(r["runs"] == 2 for r in rows)
        runs = httpx.get(f"{topo.url}/campaigns/{cid}/runs", timeout=30).json()["items"]
        attempts = {r["key"]: r["attempts"] for r in runs}
        assert attempts.pop("motorway-hazards/p1/mu0.8/auto/s2") == 2
        assert set(attempts.values()) == {1}
        procs = dict(topo.procs)
    assert all(p.poll() is not None for p in procs.values())  # the topology stopped cleanly
    # Live telemetry of this campaign arrived through the router: vehicle samples of the runs
    # (from the Dask workers' run processes), every run's run_end, and the service's progress.
    mine = [(k, d) for k, d in got if k.split("/")[1] == cid]
    runs_seen = {k.split("/")[2] for k, _ in mine if "/vehicle/" in k}
    assert len(runs_seen) == 4
    ends = [d for k, d in mine if k.endswith("/event/run_end")]
    assert len(ends) == 4 and all(d["schema"] == "fleetsafe.telemetry/1" for d in ends)
    progress = [d["counts"] for k, d in mine if k == f"fleetsafe/{cid}/progress"]
    assert progress and progress[-1]["done"] == 4 and progress[-1]["total"] == 4


def test_the_topology_script_starts_and_stops_everything(tmp_path):
    """`python -m service.topology up`: prints its addresses once everything is up, serves
    /health, and on SIGTERM stops every process it started."""
    cmd = [sys.executable, "-m", "service.topology", "up", "--dir", str(tmp_path / "t"),
           "--workers", "1", "--api-key", KEY]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if not k.startswith("FLEETSAFE_")}
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, text=True)
    try:
        lines = {}
        while "logs" not in lines:
            line = proc.stdout.readline()
            assert line, f"the script ended early with code {proc.wait(10)}"
            name, _, value = line.strip().partition(" ")
            lines[name] = value.strip()
        children = psutil.Process(proc.pid).children()
        assert len(children) == 4  # router, scheduler, one worker, service
        health = httpx.get(lines["service"] + "/health", timeout=10).json()
        assert health["status"] == "ok" and health["workers"] == 1
        assert lines["zenoh"].startswith("tcp/127.0.0.1:") and "(1 workers)" in lines["dask"]
        everything = psutil.Process(proc.pid).children(recursive=True)  # with the Dask nanny's
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0
        _gone, alive = psutil.wait_procs(everything, timeout=10)
        assert not alive
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
