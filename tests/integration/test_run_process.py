"""Warm run processes for real: `python -m service.worker --serve` children running real
libsumo simulations one after the other (`service.run_process`)."""

from __future__ import annotations

import time

import psutil
import pytest

from service.campaign import RunSpec, run_in_child
from service.run_process import RunFailed, close_idle, warm_processes
from service.settings import SettingsError, load_settings

pytestmark = pytest.mark.sumo


def spec(**kw) -> dict:
    base = {"scenario": "motorway-hazards", "penetration_rate": 0.5, "mu": 0.8,
            "variant": "guided", "seed": 2, "duration_s": 70.0,
            "hazard_rate_per_veh_h": 40.0}  # fmt: skip
    return RunSpec.model_validate({**base, **kw}).model_dump(mode="json")


def run_pid(s: dict) -> int:
    """Run ``s``; return the process id of the child that ran it."""
    seen: list[int] = []
    run_in_child(s, on_start=lambda proc: seen.append(proc.pid))
    return seen[-1]


def without_wall_time(out: dict) -> dict:
    return {**out, "summary": {k: v for k, v in out["summary"].items() if k != "wall_time_s"}}


@pytest.fixture(autouse=True)
def _no_telemetry_and_no_children_left(monkeypatch):
    monkeypatch.setenv("FLEETSAFE_TELEMETRY", "off")
    yield
    close_idle()


def test_a_warm_process_gives_the_results_of_a_fresh_one(monkeypatch):
    target = spec()

    pids = []
    for other in (spec(scenario="paper-ds1", penetration_rate=1.0, mu=0.6, variant="auto",
                       seed=3, pattern="P3", duration_s=None, hazard_rate_per_veh_h=None),
                  spec(seed=5, penetration_rate=1.0)):  # fmt: skip
        run_in_child(other)  # a pair study (several simulations) and a busy motorway first
        pids += warm_processes()
    after_others = run_in_child(target)
    pids += warm_processes()
    assert len(set(pids)) == 1  # one child ran all three
    monkeypatch.setenv("FLEETSAFE_RUNS_PER_PROCESS", "1")
    fresh = run_in_child(target)
    assert warm_processes() == []  # a fresh process for that run, ended after it
    assert after_others["summary"]["hazards"] >= 3
    assert without_wall_time(after_others) == without_wall_time(fresh)


def test_a_failed_run_ends_its_process_and_the_next_run_gets_a_fresh_one():
    run_in_child(spec(duration_s=65.0))
    (first,) = warm_processes()
    with pytest.raises(RunFailed) as err:
        run_in_child(spec(duration_s=30.0))  # shorter than the scenario's warm-up
    message = str(err.value)
    assert "exited with code 1" in message and "ScenarioError" in message
    assert "warmup_s" in message  # the worker's own reason
    assert not psutil.pid_exists(first) and warm_processes() == []
    out = run_in_child(spec())
    (second,) = warm_processes()
    assert second != first
    assert out["summary"]["vehicle_km"] > 0


def test_a_changed_environment_or_the_run_limit_starts_a_fresh_process(monkeypatch):
    short = spec(duration_s=65.0)

    a, b = run_pid(short), run_pid(short)
    monkeypatch.setenv("FLEETSAFE_ASSIST_LATERAL_MARGIN_M", "0.6")  # read by the child
    c = run_pid(short)
    monkeypatch.setenv("FLEETSAFE_RUNS_PER_PROCESS", "2")
    d1, d2 = run_pid(short), run_pid(short)
    assert warm_processes() == []  # its second run: ended after it
    d3 = run_pid(short)
    assert a == b  # the same child ran both
    assert c != b  # the environment changed: a new child
    assert d1 != c and d1 == d2 and d3 != d2  # two runs a child, then a new one


def test_bad_runs_per_process_is_refused_with_the_range(monkeypatch):
    monkeypatch.setenv("FLEETSAFE_RUNS_PER_PROCESS", "0")
    with pytest.raises(RunFailed, match=r"FLEETSAFE_RUNS_PER_PROCESS='0'.*1 to 100000"):
        run_in_child(spec())
    assert warm_processes() == []
    monkeypatch.setenv("FLEETSAFE_RUNS_PER_PROCESS", "many")
    with pytest.raises(SettingsError, match=r"FLEETSAFE_RUNS_PER_PROCESS='many'.*1 to 100000"):
        load_settings()  # the service and the CLI stop at their start


def test_a_run_past_its_time_limit_is_stopped_and_its_process_ended():
    with pytest.raises(RunFailed, match="time limit of 1 s"):
        run_in_child(spec(duration_s=600.0), timeout_s=1.0)
    assert warm_processes() == []


def test_close_idle_ends_the_idle_children():
    run_in_child(spec(duration_s=65.0))
    (pid,) = warm_processes()
    assert psutil.Process(pid).status() != "zombie"
    assert close_idle() == 1
    assert not psutil.pid_exists(pid)
    assert warm_processes() == []


def test_a_stop_reaches_only_its_own_run_of_the_warm_child():
    from service.campaign import stop_run

    handles = []
    first = spec(duration_s=65.0)
    run_in_child(first, on_start=handles.append, attempt="first-attempt")
    (pid,) = warm_processes()
    # A cancel that comes after its run ended stops nothing: the child's next run goes on,
    # and so does a later attempt at the same run (a retry, or re-queued after a restart).
    assert handles[0].kill() is False and stop_run("first-attempt") is False
    out = run_in_child(spec(duration_s=66.0), on_start=handles.append)
    again = run_in_child(first)
    assert warm_processes() == [pid] and out["summary"]["vehicle_km"] > 0
    assert again["summary"]["vehicle_km"] > 0
    # A stop asked for before the attempt starts here (a Dask cancel racing its task) stops
    # it at its start; the child ends with it.
    late = spec(duration_s=67.0)
    stop_run("late-attempt")
    with pytest.raises(RunFailed, match=r"signal 9|stopped before it started"):
        run_in_child(late, attempt="late-attempt")
    assert not psutil.pid_exists(pid)


def test_bytes_that_are_not_text_on_a_childs_stderr_do_not_stall_its_run(monkeypatch, tmp_path):
    # A child whose stderr starts with bytes that are not UTF-8 and then writes more than a
    # pipe holds (64 KiB): were its reader to stop at the first of them, the child would block
    # on the full pipe before its run and the run would end at its time limit.
    (tmp_path / "sitecustomize.py").write_text(
        "import os\n"
        "os.write(2, b'\\xff\\xfe\\x80 not text\\n' + b'x' * 199 + b'\\n')\n"
        "for _ in range(1000):\n"
        "    os.write(2, b'y' * 199 + b'\\n')\n"
    )
    monkeypatch.setenv("PYTHONPATH", str(tmp_path))
    out = run_in_child(spec(duration_s=65.0), timeout_s=30.0)
    assert out["summary"]["vehicle_km"] > 0


def test_a_stop_before_the_start_holds_when_the_warm_child_had_died_unseen(monkeypatch):
    import os
    import signal

    from service.campaign import stop_run
    from service.run_process import RunProcess

    run_in_child(spec(duration_s=65.0))
    (pid,) = warm_processes()
    os.kill(pid, signal.SIGKILL)
    while psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:  # dead, its pipes closed
        time.sleep(0.01)
    seen = []
    alive = RunProcess.alive

    def dead_but_unseen_once(self):  # the child died just after the check said alive
        seen.append(1)
        return True if len(seen) == 1 else alive(self)

    monkeypatch.setattr(RunProcess, "alive", dead_but_unseen_once)
    stop_run("early-attempt")
    with pytest.raises(RunFailed, match=r"signal 9|stopped before it started"):
        run_in_child(spec(duration_s=66.0), attempt="early-attempt")  # in a fresh child


def _wait_until_loaded(pid: int, timeout_s: float = 60.0) -> None:
    """Wait until the child ``pid`` has libsumo and the native reader mapped and has stopped
    using CPU time (it waits for a job on its stdin)."""
    child = psutil.Process(pid)
    t0 = time.monotonic()
    last = -1.0
    while time.monotonic() - t0 < timeout_s:
        paths = {m.path for m in child.memory_maps()}
        cpu = sum(child.cpu_times()[:2])
        loaded = any("_libsumo" in p for p in paths) and any("native_read" in p for p in paths)
        if loaded and cpu == last:
            return
        last = cpu
        time.sleep(0.5)
    raise AssertionError(f"child {pid} did not load and go idle within {timeout_s} s")


def test_a_prestarted_child_loads_ahead_and_takes_the_threads_first_run(monkeypatch):
    from service.run_process import prestart

    prestart()
    (pid,) = warm_processes()
    _wait_until_loaded(pid)  # before any job was sent to it
    prestart()  # this thread has a child a run can take: no second one
    assert warm_processes() == [pid]
    target = spec(duration_s=65.0)
    seen: list[int] = []
    ahead = run_in_child(target, on_start=lambda proc: seen.append(proc.pid))
    assert seen == [pid]  # the thread's first run, in the child that loaded ahead
    monkeypatch.setenv("FLEETSAFE_RUNS_PER_PROCESS", "1")
    fresh = run_in_child(target)  # a child that loads on its run's demand
    assert without_wall_time(ahead) == without_wall_time(fresh)
    assert ahead["summary"]["vehicle_km"] > 0


def test_a_variable_a_library_sets_keeps_the_child_and_a_setting_does_not(monkeypatch):
    short = spec(duration_s=65.0)
    a = run_pid(short)
    monkeypatch.setenv("_RJEM_MALLOC_CONF", "dirty_decay_ms:500")  # as importing polars does
    b = run_pid(short)
    monkeypatch.setenv("FLEETSAFE_ASSIST_ACTIVATION_FACTOR", "0.9")  # read by the child
    c = run_pid(short)
    assert a == b and c != b


def test_a_child_that_took_no_job_is_ended_at_once():
    from service.run_process import prestart

    prestart()
    (pid,) = warm_processes()
    t0 = time.monotonic()
    assert close_idle() == 1  # still loading: not waited for
    assert time.monotonic() - t0 < 0.75
    assert not psutil.pid_exists(pid) and warm_processes() == []


def _children(n: int, timeout_s: float = 10.0) -> list[int]:
    """This process's warm children once there are ``n`` (the pool starts them)."""
    t0 = time.monotonic()
    while len(pids := warm_processes()) < n and time.monotonic() - t0 < timeout_s:
        time.sleep(0.01)
    time.sleep(0.2)  # and no more come
    pids = warm_processes()
    assert len(pids) == n, pids
    return pids


def test_an_executor_prestarts_one_child_per_thread_its_runs_use():
    from concurrent.futures import wait

    from service.campaign import LocalExecutor

    ex = LocalExecutor(2)
    try:
        ex.prestart(1)
        (one,) = _children(1)
        ex.prestart(8)  # as many as the pool has threads: one more, on the other thread
        pids = _children(2)
        assert one in pids
        futures = [ex.submit(spec(duration_s=65.0, seed=s)) for s in (1, 2, 3)]
        wait(futures)
        assert all(f.result()["summary"]["vehicle_km"] > 0 for f in futures)
        assert sorted(warm_processes()) == sorted(pids)  # the runs took the prestarted ones
    finally:
        ex.shutdown()
    assert warm_processes() == []


def workers_alive() -> list[int]:
    """This process's live `service.worker` children."""
    return [
        p.pid for p in psutil.Process().children()
        if p.is_running() and p.status() != psutil.STATUS_ZOMBIE
        and "service.worker" in " ".join(p.cmdline())
    ]  # fmt: skip


def test_a_shutdown_right_after_prestart_leaves_no_child():
    from service.campaign import LocalExecutor

    for _ in range(3):
        ex = LocalExecutor(2)
        ex.prestart(2)
        ex.shutdown()  # while the children are starting
    time.sleep(1.0)
    assert workers_alive() == [] and warm_processes() == []


@pytest.mark.parametrize("command", ["campaign run", "regress"])
def test_a_set_up_that_fails_after_the_prestart_ends_the_children(monkeypatch, tmp_path, command):
    # The campaign's creation fails once the executor has started its run processes: the
    # command's error comes out, and no child is left loading or waiting for a run.
    from pathlib import Path

    import service.runner

    def fail(*a, **k):
        time.sleep(0.3)  # the child is on its way
        raise RuntimeError("the campaign could not be stored")

    monkeypatch.setattr(service.runner, "submit_campaign", fail)
    with pytest.raises(RuntimeError, match="could not be stored"):
        if command == "campaign run":
            from service.cli import main

            spec_file = tmp_path / "c.toml"
            spec_file.write_text(
                'name = "t"\nscenario = "motorway-hazards"\npenetration_rates = [0.5]\n'
                'mu = [0.8]\nvariants = ["guided"]\nseeds = 2\n'
            )
            main(["campaign", "run", str(spec_file), "--workers", "2", "--json",
                  "--data", str(tmp_path / "d")])  # fmt: skip
        else:
            from service.regress import load_suite, run_local

            root = Path(__file__).parents[2]
            loaded = load_suite(root / "regression" / "nightly.toml")
            run_local(loaded, list(loaded.suite.cases[:1]), workers=2, data_dir=tmp_path / "d")
    time.sleep(0.5)
    assert workers_alive() == [] and warm_processes() == []


def _maps_mimalloc(pid: int) -> bool:
    return any("libmimalloc" in m.path for m in psutil.Process(pid).memory_maps())


def test_the_run_processes_allocator_changes_no_result(monkeypatch):
    # mimalloc (the default where installed, a dependency on Linux) against the C library's
    # malloc: the same run gives the same values, every one of them.
    target = spec()
    monkeypatch.setenv("FLEETSAFE_ALLOCATOR", "mimalloc")
    pid = run_pid(target)
    assert _maps_mimalloc(pid)  # the warm child, still alive, has it mapped
    under_mimalloc = run_in_child(target)
    monkeypatch.setenv("FLEETSAFE_ALLOCATOR", "system")  # a changed setting: a fresh child
    pid = run_pid(target)
    assert not _maps_mimalloc(pid)
    under_system = run_in_child(target)
    assert under_mimalloc["summary"]["hazards"] >= 3
    assert without_wall_time(under_mimalloc) == without_wall_time(under_system)


def test_a_bad_allocator_is_refused_with_the_choices(monkeypatch):
    monkeypatch.setenv("FLEETSAFE_ALLOCATOR", "jemalloc")
    with pytest.raises(RunFailed, match=r"FLEETSAFE_ALLOCATOR='jemalloc'.*auto, mimalloc, system"):
        run_in_child(spec())
    assert warm_processes() == []
    with pytest.raises(SettingsError, match=r"FLEETSAFE_ALLOCATOR='jemalloc'"):
        load_settings()  # the service and the CLI stop at their start


def test_a_mimalloc_the_loader_could_not_load_fails_the_run_only_when_it_was_required(
    monkeypatch,
):
    # An allocator preloaded from outside is kept (nothing added beside it); where the loader
    # ignores it (a file gone), FLEETSAFE_ALLOCATOR=mimalloc fails the run saying so, and
    # auto runs it under the system's malloc.
    monkeypatch.setenv("LD_PRELOAD", "/nonexistent/libmimalloc.so")
    monkeypatch.setenv("FLEETSAFE_ALLOCATOR", "mimalloc")
    with pytest.raises(RunFailed, match="the loader did not load it"):
        run_in_child(spec(duration_s=65.0))
    assert warm_processes() == []
    monkeypatch.setenv("FLEETSAFE_ALLOCATOR", "auto")
    pid = run_pid(spec(duration_s=65.0))
    assert not _maps_mimalloc(pid)
