"""Faults for real: worker processes dying inside a run (`os._exit`, SIGSEGV) through
`fleetsafe campaign run`, a Dask worker killed with `kill -9` mid-campaign (real `dask scheduler`
and two `dask worker` processes), and the Zenoh router going away and coming back while a
campaign runs. Nothing finished is lost, nothing is counted twice."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import psutil
import pytest

from service.campaign import DaskExecutor, LocalExecutor, parse_campaign
from service.runner import CampaignRunner, submit_campaign
from service.stats import campaign_statistics, results_json
from service.store import Store
from service.topology import free_port
from service.worker import FAULT_EXIT_CODE, FaultSettings, plan_fault

pytestmark = pytest.mark.sumo

ROOT = Path(__file__).resolve().parents[2]


def spec_toml(path: Path, *, seeds: int, duration_s: float, penetration: str = "[0.5]") -> Path:
    path.write_text(
        f'name = "faults"\nscenario = "motorway-hazards"\npenetration_rates = {penetration}\n'
        f'mu = [0.8]\nvariants = ["auto"]\nseeds = {seeds}\nduration_s = {duration_s}\n'
        "hazard_rate_per_veh_h = 20.0\n"
    )
    return path


def campaign_run(spec: Path, data: Path, out: Path, env: dict[str, str], workers: int = 2):
    return subprocess.run(
        [sys.executable, "-m", "service.cli", "campaign", "run", str(spec), "--workers",
         str(workers), "--data", str(data), "--out", str(out), "--json"],
        cwd=ROOT, env={**os.environ, **env}, capture_output=True, text=True, timeout=180,
    )  # fmt: skip


def running_child(worker_pid: int, never: str = "the run never started") -> list[psutil.Process]:
    """The run child(ren) of a worker process, once one has been simulating for a second."""
    victim = psutil.Process(worker_pid)
    deadline = time.monotonic() + 60
    while True:
        kids = [p for p in victim.children() if "service.worker" in " ".join(p.cmdline())]
        if kids and time.time() - kids[0].create_time() > 1.0:
            return kids
        assert time.monotonic() < deadline, never
        time.sleep(0.05)


def runs_by_seed(data: Path) -> dict[int, dict]:
    with Store(data) as store:
        ((c,), _) = store.list_campaigns()
        runs, _ = store.list_runs(c["id"], limit=1000)
        return {r["spec"]["seed"]: r for r in runs}


def without_wall_time(summary: dict) -> dict:
    return {k: v for k, v in summary.items() if k != "wall_time_s"}


# --------------------------------------------------------------------------- the hook itself
def test_the_fault_plan_matches_globs_counts_attempts_and_draws_reproducibly(tmp_path):
    key = "motorway-hazards/p0.5/mu0.8/auto/s2"
    assert plan_fault(key, FaultSettings()) is None  # unset: never
    assert plan_fault(key, FaultSettings(run="*/s3")) is None
    f = plan_fault(key, FaultSettings(run="*/s2", kind="segv", at_step=7))
    assert f is not None and (f.kind, f.at_step) == ("segv", 7)
    # Only the first two attempts of each matching run, counted in a shared folder.
    times = FaultSettings(run="*", times=2, state_dir=tmp_path / "state")
    assert [plan_fault(key, times) is not None for _ in range(4)] == [True, True, False, False]
    assert plan_fault(key.replace("s2", "s9"), times) is not None  # its own count
    with pytest.raises(ValueError, match="FLEETSAFE_FAULT_STATE_DIR"):
        plan_fault(key, FaultSettings(run="*", times=1))
    # A probability draws per (seed, key): about that share of runs, the same ones each time.
    half = FaultSettings(run="*", probability=0.3, seed=11)
    keys = [f"motorway-hazards/p0.5/mu0.8/auto/s{i}" for i in range(1, 401)]
    hits = [plan_fault(k, half) is not None for k in keys]
    assert hits == [plan_fault(k, half) is not None for k in keys]
    assert 0.22 < sum(hits) / len(hits) < 0.38  # 400 draws of p = 0.3: sd 0.023
    other = [plan_fault(k, FaultSettings(run="*", probability=0.3, seed=12)) for k in keys]
    assert hits != [o is not None for o in other]
    with pytest.raises(ValueError):
        FaultSettings(probability=1.5)


# --------------------------------------------------------------------------- a worker dies
def test_a_worker_that_dies_inside_a_run_is_retried_then_marked_failed(tmp_path):
    """Seed 2's worker process exits (os._exit) at step 10 of every attempt: after 3 attempts
    the run is failed with the reason, the campaign completes, seed 1 is counted once. Then
    seed 1's first attempt dies by SIGSEGV (as a crash in libsumo would end it) and its retry
    gives the very summary of the run that never failed."""
    spec = spec_toml(tmp_path / "c.toml", seeds=2, duration_s=70.0)
    base = {"FLEETSAFE_TELEMETRY": "off"}
    r = campaign_run(
        spec, tmp_path / "d1", tmp_path / "o1", {**base, "FLEETSAFE_FAULT_RUN": "*/s2"}
    )
    assert r.returncode == 0, r.stderr
    payload = json.loads(r.stdout)
    assert payload["campaign"]["status"] == "done"
    counts = payload["campaign"]["counts"]
    assert counts["done"] == 1 and counts["failed"] == 1
    assert [row["runs"] for row in payload["rows"]] == [1]  # only the finished run counts
    runs = runs_by_seed(tmp_path / "d1")
    assert runs[2]["status"] == "failed" and runs[2]["attempts"] == 3
    assert f"exited with code {FAULT_EXIT_CODE}" in runs[2]["error"]
    assert "fault injection" in runs[2]["error"]  # the reason from the worker's stderr
    assert runs[1]["status"] == "done" and runs[1]["attempts"] == 1

    state = tmp_path / "state"
    env = {**base, "FLEETSAFE_FAULT_RUN": "*/s1", "FLEETSAFE_FAULT_KIND": "segv",
           "FLEETSAFE_FAULT_TIMES": "1", "FLEETSAFE_FAULT_STATE_DIR": str(state)}  # fmt: skip
    r2 = campaign_run(spec, tmp_path / "d2", tmp_path / "o2", env)
    assert r2.returncode == 0, r2.stderr
    again = runs_by_seed(tmp_path / "d2")
    assert again[1]["status"] == "done" and again[1]["attempts"] == 2
    assert again[2]["status"] == "done" and again[2]["attempts"] == 1
    assert len(list(state.iterdir())) == 2  # the attempt that died and its retry
    assert without_wall_time(again[1]["summary"]) == without_wall_time(runs[1]["summary"])
    assert json.loads(r2.stdout)["campaign"]["counts"]["failed"] == 0


def test_a_campaign_whose_every_run_failed_is_failed_and_the_command_says_so(tmp_path):
    spec = spec_toml(tmp_path / "c.toml", seeds=2, duration_s=70.0)
    env = {"FLEETSAFE_TELEMETRY": "off", "FLEETSAFE_FAULT_RUN": "*", "FLEETSAFE_MAX_ATTEMPTS": "1"}
    r = campaign_run(spec, tmp_path / "d", tmp_path / "o", env)
    assert r.returncode == 1, r.stderr
    assert "every run failed" in r.stderr
    payload = json.loads(r.stdout)
    assert payload["campaign"]["status"] == "failed"
    assert payload["campaign"]["counts"]["failed"] == 2 and payload["rows"] == []


# --------------------------------------------------------------------------- a Dask worker dies
def _in_process(data: Path, spec: dict, executor, *, during=None) -> tuple[dict, list[dict]]:
    store = Store(data)
    runner = CampaignRunner(store=store, executor=executor)
    cid = submit_campaign(store, parse_campaign(spec))
    runner.start()
    try:
        if during is not None:
            during(store, cid)
        record = runner.wait(cid, timeout_s=180)
    finally:
        runner.stop()
        executor.shutdown()
    table = campaign_statistics(store.campaign_run_table(cid), store.campaign_event_table(cid))
    runs, _ = store.list_runs(cid, limit=1000)
    store.close()
    return record, [results_json(record, table)["rows"], runs]


def test_a_dask_worker_killed_mid_campaign_has_its_runs_rescheduled(
    tmp_path, monkeypatch, dask_cluster
):
    monkeypatch.setenv("FLEETSAFE_TELEMETRY", "off")
    spec = {"name": "dask-kill", "scenario": "motorway-hazards", "penetration_rates": [1.0],
            "mu": [0.8], "variants": ["auto"], "seeds": 3, "duration_s": 120.0,
            "hazard_rate_per_veh_h": 20.0}  # fmt: skip
    worker = ["--nthreads", "1", "--no-nanny"]
    cluster = dask_cluster(*([*worker, "--name", f"w{i}"] for i in (1, 2)), n_workers=2)
    workers = cluster.workers
    ex = DaskExecutor(cluster.address)
    killed: dict[str, object] = {}

    def kill_one_mid_run(store: Store, cid: str) -> None:
        kids = running_child(workers[0].pid, "w1 never ran a run")
        killed["running"] = store.get_campaign(cid)["counts"]["running"]
        os.kill(workers[0].pid, signal.SIGKILL)
        workers[0].wait(10)
        # Its run's process dies with it: no orphan goes on simulating.
        _gone, alive = psutil.wait_procs(kids, timeout=5)
        killed["orphans"] = len(alive)

    record, (rows, runs) = _in_process(tmp_path / "dask", spec, ex, during=kill_one_mid_run)
    assert killed["running"] >= 1 and killed["orphans"] == 0
    assert record["status"] == "done"
    assert record["counts"]["done"] == 3 and record["counts"]["failed"] == 0
    # The rescheduled run ran again from its start: the same results as without the kill.
    _, (ref_rows, ref_runs) = _in_process(tmp_path / "ref", spec, LocalExecutor(2))
    assert rows == ref_rows
    ref = {r["key"]: without_wall_time(r["summary"]) for r in ref_runs}
    for r in runs:
        got = without_wall_time(r["summary"])
        diff = {k: (got.get(k), ref[r["key"]].get(k)) for k in got if got[k] != ref[r["key"]][k]}
        assert not diff, f"{r['key']}: {diff}"


def test_cancelling_a_campaign_on_dask_stops_its_running_run(tmp_path, monkeypatch, dask_cluster):
    # Cancelling a Dask future does not stop a task that has started: the run's child on the
    # worker is killed where it runs, and the worker's slot is free again at once.
    monkeypatch.setenv("FLEETSAFE_TELEMETRY", "off")
    spec = {
        "name": "dask-cancel",
        "scenario": "motorway-hazards",
        "penetration_rates": [1.0],
        "mu": [0.8],
        "variants": ["auto"],
        "seeds": 1,
    }  # the whole reference, 600 s: ~5 s a run
    cluster = dask_cluster(["--nthreads", "1", "--no-nanny", "--name", "w1"], n_workers=1)
    ex = DaskExecutor(cluster.address)
    store = Store(tmp_path)
    runner = CampaignRunner(store=store, executor=ex, poll_s=0.05)
    cid = submit_campaign(store, parse_campaign(spec))
    runner.start()
    try:
        kids = running_child(cluster.workers[0].pid, "the run never started")
        store.cancel_campaign(cid)
        _gone, alive = psutil.wait_procs(kids, timeout=2.5)
        record = runner.wait(cid, timeout_s=30)
    finally:
        runner.stop()
        ex.shutdown()
        store.close()
    assert alive == []  # stopped, not left to finish its ~5 s
    assert record["status"] == "cancelled" and record["counts"]["done"] == 0


def test_the_dask_executors_shutdown_stops_the_runs_in_flight(tmp_path, monkeypatch, dask_cluster):
    # Closing the client releases the futures but not a started task's child: shutdown stops
    # the runs still in flight where they run (a stopped service re-queues them).
    monkeypatch.setenv("FLEETSAFE_TELEMETRY", "off")
    cluster = dask_cluster(["--nthreads", "1", "--no-nanny", "--name", "w1"], n_workers=1)
    ex = DaskExecutor(cluster.address)
    spec = {
        "scenario": "motorway-hazards",
        "penetration_rate": 1.0,
        "mu": 0.8,
        "variant": "auto",
        "seed": 1,
    }  # the whole reference, 600 s: ~5 s a run
    ex.submit(spec, "c1")
    kids = running_child(cluster.workers[0].pid, "the run never started")
    ex.shutdown()
    _gone, alive = psutil.wait_procs(kids, timeout=2.5)
    assert alive == []


_CLIENT = """
import sys, time
from service.campaign import DaskExecutor
ex = DaskExecutor(sys.argv[1])
ex.submit({"scenario": "motorway-hazards", "penetration_rate": 1.0, "mu": 0.8,
           "variant": "auto", "seed": 1, "duration_s": 3000.0}, "c1")
print("submitted", flush=True)
time.sleep(600)
"""


def test_a_service_killed_with_kill_9_leaves_no_run_going_on_the_dask_workers(
    monkeypatch, dask_cluster
):
    # Its client gone, the scheduler releases its task; the worker cannot interrupt the
    # task's thread, so the run's child must notice and end (a 3000 s run: ~40 s here).
    monkeypatch.setenv("FLEETSAFE_TELEMETRY", "off")
    cluster = dask_cluster(["--nthreads", "1", "--no-nanny", "--name", "w1"], n_workers=1)
    client = subprocess.Popen(
        [sys.executable, "-c", _CLIENT, cluster.address], cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)}, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert client.stdout is not None and client.stdout.readline().strip() == "submitted"
        kids = running_child(cluster.workers[0].pid, "the run never started")
        client.kill()
        client.wait(10)
        _gone, alive = psutil.wait_procs(kids, timeout=15)
    finally:
        if client.poll() is None:
            client.kill()
    assert alive == []  # stopped, not left to simulate for its 3000 s


def test_a_run_stopped_at_shutdown_runs_again_after_a_restart(tmp_path, monkeypatch, dask_cluster):
    # shutdown stops a run in flight where it runs, and the other workers remember the stop
    # for a while (a cancel may race its task's start there). The run re-queued by the next
    # start (the same run of the same campaign) is another attempt: no worker may stop it.
    monkeypatch.setenv("FLEETSAFE_TELEMETRY", "off")
    worker = ["--nthreads", "1", "--no-nanny"]
    cluster = dask_cluster(*([*worker, "--name", f"w{i}"] for i in (1, 2)), n_workers=2)
    spec = {"scenario": "motorway-hazards", "penetration_rate": 1.0, "mu": 0.8,
            "variant": "auto", "seed": 1, "duration_s": 200.0}  # fmt: skip
    ex = DaskExecutor(cluster.address)
    ex.submit(spec, "c1")
    procs = [psutil.Process(w.pid) for w in cluster.workers]
    deadline = time.monotonic() + 60
    while not any("service.worker" in " ".join(k.cmdline()) for p in procs for k in p.children()):
        assert time.monotonic() < deadline, "the run never started"
        time.sleep(0.05)
    ex.shutdown()
    again = DaskExecutor(cluster.address)
    try:  # two attempts at once: one on each worker
        futures = [again.submit(spec, "c1"), again.submit(dict(spec), "c1")]
        results = [f.result(timeout=120) for f in futures]
    finally:
        again.shutdown()
    assert all(r["summary"]["vehicle_km"] > 0 for r in results)


# --------------------------------------------------------------------------- Zenoh goes away
class Collector:
    """A client session on the router collecting every fleetsafe sample with its arrival time."""

    def __init__(self, endpoint: str) -> None:
        import zenoh

        import service.telemetry as tm

        cfg = tm.zenoh_config(tm.TelemetrySettings(zenoh_connect=endpoint), role="run")
        self.got: list[tuple[float, str, dict]] = []
        self._lock = threading.Lock()
        deadline = time.monotonic() + 20
        while True:
            try:
                self.session = zenoh.open(cfg)
                break
            except Exception:
                assert time.monotonic() < deadline, "no Zenoh session"
                time.sleep(0.2)
        self.sub = self.session.declare_subscriber("fleetsafe/**", self._on)

    def _on(self, sample) -> None:
        with self._lock:
            self.got.append((time.monotonic(), str(sample.key_expr),
                             json.loads(sample.payload.to_string())))  # fmt: skip

    def since(self, t: float) -> list[tuple[str, dict]]:
        with self._lock:
            return [(k, d) for ts, k, d in self.got if ts > t]

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def wait_for(cond, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.1)


def start_router(endpoint: str, log: Path) -> subprocess.Popen[bytes]:
    before = log.read_text().count("listening") if log.exists() else 0
    with open(log, "ab") as f:
        proc = subprocess.Popen(
            [sys.executable, "-m", "service.topology", "router", "--listen", endpoint],
            cwd=ROOT, stdout=f, stderr=f,
        )  # fmt: skip
    wait_for(lambda: log.read_text().count("listening") > before, 30, "the Zenoh router")
    return proc


def test_the_zenoh_router_going_away_and_coming_back(tmp_path):
    """A campaign runs with its telemetry going through a separate router (as in compose); the
    router is killed mid-campaign and restarted on the same endpoint 2 s later: the runs go on
    (every run done), and samples, events and campaign progress flow again afterwards."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    log = tmp_path / "router.log"
    router = start_router(endpoint, log)
    spec = spec_toml(tmp_path / "c.toml", seeds=4, duration_s=120.0, penetration="[1.0]")
    env = {**os.environ, "FLEETSAFE_ZENOH_CONNECT": endpoint}
    collector = Collector(endpoint)
    cmd = [sys.executable, "-m", "service.cli", "campaign", "run", str(spec), "--workers", "1",
           "--data", str(tmp_path / "data"), "--out", str(tmp_path / "out"), "--json"]  # fmt: skip
    camp = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        wait_for(lambda: any("/vehicle/" in k for k, _ in collector.since(0)), 60, "samples")
        first_runs = {k.split("/")[2] for k, _ in collector.since(0) if "/vehicle/" in k}
        router.kill()
        router.wait(10)
        time.sleep(2.0)
        assert camp.poll() is None, "the campaign stopped with the router"
        router = start_router(endpoint, log)
        t_up = time.monotonic()
        wait_for(lambda: any("/vehicle/" in k for k, _ in collector.since(t_up)), 60,
                 "samples after the router came back")  # fmt: skip
        stdout, stderr = camp.communicate(timeout=120)
    finally:
        if camp.poll() is None:
            camp.kill()
        collector.close()
        router.terminate()
        router.wait(10)
    assert camp.returncode == 0, stderr.decode()[-2000:]
    record = json.loads(stdout)["campaign"]
    assert record["counts"]["done"] == 4 and record["counts"]["failed"] == 0
    after = collector.since(t_up)
    # Telemetry resumed: threat samples of runs after the restart, their run_end events, and
    # the campaign's progress up to its end.
    later_runs = {k.split("/")[2] for k, _ in after if "/vehicle/" in k}
    assert later_runs and later_runs - first_runs
    ends = [d for k, d in after if k.endswith("/event/run_end")]
    assert ends and all(d["schema"] == "fleetsafe.telemetry/1" for d in ends)
    progress = [d["counts"] for k, d in after if k.endswith("/progress")]
    assert progress and progress[-1]["done"] == 4


def test_a_dask_worker_with_the_preload_starts_its_run_processes_before_its_first_run(
    tmp_path, monkeypatch, dask_cluster
):
    # `--preload service.dask_preload`: each task thread's warm run process starts with the
    # worker, and the runs then execute in those (no process started for them).
    monkeypatch.setenv("FLEETSAFE_TELEMETRY", "off")
    cluster = dask_cluster(
        ["--nthreads", "2", "--no-nanny", "--preload", "service.dask_preload"], n_workers=1
    )
    worker = psutil.Process(cluster.workers[0].pid)

    def run_processes() -> set[int]:
        return {
            p.pid for p in worker.children()
            if p.is_running() and p.status() != psutil.STATUS_ZOMBIE
            and "service.worker" in " ".join(p.cmdline())
        }  # fmt: skip

    deadline = time.monotonic() + 30
    while len(before := run_processes()) < 2 and time.monotonic() < deadline:
        time.sleep(0.1)
    assert len(before) == 2, before  # one per thread, before any run was submitted
    spec = {"name": "dask-preload", "scenario": "motorway-hazards", "penetration_rates": [0.5],
            "mu": [0.8], "variants": ["guided"], "seeds": 2, "duration_s": 65.0}  # fmt: skip
    record, (_rows, runs) = _in_process(tmp_path / "d", spec, DaskExecutor(cluster.address))
    assert record["counts"]["done"] == 2 and all(r["summary"]["vehicle_km"] > 0 for r in runs)
    assert run_processes() == before
