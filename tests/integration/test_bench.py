"""The benchmark harness runs on a tiny scenario and writes every figure (benchmarks are not
tests: this checks the harness, not the speed)."""

from __future__ import annotations

import json
import math
import os
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.sumo

ROOT = Path(__file__).resolve().parents[2]


def test_quick_bench_writes_every_figure_with_ratios_to_plain_sumo(tmp_path: Path) -> None:
    out = tmp_path / "results.json"
    # The run processes' allocator as a fresh machine has it (auto: mimalloc, installed with
    # fleetsafe on Linux), whatever the calling shell preloads or asks for.
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", "FLEETSAFE_ALLOCATOR")}
    proc = subprocess.run(
        [sys.executable, "-m", "bench", "--quick", "--repeat", "1", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=150, env=env,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(out.read_text())
    assert r["schema"] == "fleetsafe.bench/1" and r["quick"] is True and r["repeat"] == 1
    assert r["machine"]["cores"] >= 1 and r["machine"]["cpu_model"]
    assert r["scenario"]["name"] == "motorway-hazards" and r["scenario"]["duration_s"] == 70.0
    fig = r["figures"]
    base = fig["plain_sumo_s"]["median"]
    assert base > 0 and len(fig["plain_sumo_s"]["samples"]) == 1
    assert math.isclose(fig["ssm_sumo_s"]["ratio"], fig["ssm_sumo_s"]["median"] / base)
    # Plain sumo under the run processes' allocator too (mimalloc, a dependency on Linux).
    assert r["machine"]["run_allocator"] == "mimalloc"
    pre = fig["plain_sumo_run_allocator_s"]
    assert "libmimalloc" in pre["ld_preload"] and len(pre["samples"]) == 1
    assert math.isclose(pre["ratio"], pre["median"] / base)
    # The bare libsumo clients, each against the plain sumo timed before it; the reading one
    # reads every vehicle every step: as many vehicle-steps as a run of the same demand (the
    # run's hazards, in the last 10 s, change its traffic a little).
    client = fig["libsumo_client"]
    for mode in ("step", "read"):
        c = client[mode]
        assert c["median"] > 0 and len(c["floor_s"]) == 1
        assert math.isclose(c["ratio"], c["samples"][0] / c["floor_s"][0]), mode
    assert 0.8 < client["read"]["vehicle_steps"] / runs_vehicle_steps(fig) < 1.2
    # The runs' floors: plain sumo timed right before every run (12 configurations and the 2
    # without the hazard model, once).
    floor = fig["plain_sumo_paired_s"]
    assert len(floor["samples"]) == 14 and min(floor["samples"]) > 0
    runs = {(x["penetration"], x["telemetry"]): x for x in fig["fleetsafe_runs"]}
    assert set(runs) == {
        (p, t) for p in (0.0, 0.1, 0.5, 1.0) for t in ("off", "default", "everything")
    }
    for (p, t), x in runs.items():
        assert x["median"] > 0 and len(x["floor_s"]) == 1 and x["floor_s"][0] in floor["samples"]
        assert math.isclose(x["ratio"], x["samples"][0] / x["floor_s"][0]), (p, t)
        assert x["hazards"] >= 1  # the tiny scenario still exercises hazard events
        if t == "off":
            assert x["published_samples"] == 0 and x["received_samples"] == 0
        else:
            assert x["published_samples"] > 0
            # The one subscriber receives what was published; vehicle samples may drop under
            # congestion by design (a loaded machine), so only most of them are required.
            assert x["received_samples"] >= 0.5 * x["published_samples"], (p, t)
            assert x["received_samples"] <= x["published_samples"], (p, t)
    # Without the hazard model: no event, so no collision, and the default telemetry has no
    # intervening vehicle to publish every step (fewer samples than with the hazards; in the
    # tiny scenario's calm traffic often none: no equipped vehicle under threat).
    calm = {(x["penetration"], x["telemetry"]): x for x in fig["fleetsafe_runs_no_hazards"]}
    assert set(calm) == {(0.0, "off"), (0.1, "default")}
    for (p, t), x in calm.items():
        assert x["hazard_model"] is False and x["hazards"] == 0 and x["collisions"] == 0, (p, t)
        assert len(x["floor_s"]) == 1 and x["floor_s"][0] in floor["samples"]
        assert math.isclose(x["ratio"], x["samples"][0] / x["floor_s"][0]), (p, t)
    assert calm[(0.0, "off")]["published_samples"] == 0
    assert (
        0
        <= calm[(0.1, "default")]["published_samples"]
        < runs[(0.1, "default")]["published_samples"]
    )
    assert all(x["hazard_model"] is True for x in fig["fleetsafe_runs"])
    # Everything every step publishes one sample per vehicle per step.
    every = runs[(1.0, "everything")]
    assert every["published_samples"] == every["vehicle_steps"]
    assert runs[(1.0, "default")]["published_samples"] < every["published_samples"]
    c = fig["campaign"]
    assert c["runs"] == 2 and c["workers_1_s"]["median"] > 0 and c["workers_2_s"]["median"] > 0
    # The speed-up is the median of each round's 1-worker over 2-worker time.
    rounds = [
        a / b for a, b in zip(c["workers_1_s"]["samples"], c["workers_2_s"]["samples"], strict=True)
    ]
    assert c["speedup_samples"] == pytest.approx(rounds, abs=2e-3)
    assert c["speedup_2_over_1"] == pytest.approx(statistics.median(rounds), rel=1e-3)
    assert math.isclose(
        c["speedup_of_medians"], c["workers_1_s"]["median"] / c["workers_2_s"]["median"]
    )
    # The serial parts: the first run starts after the command does, the last ends before it.
    for w in ("1", "2"):
        walls = c[f"workers_{w}_s"]["samples"]
        for b, a, wall in zip(c["before_first_run_s"][w]["samples"],
                              c["after_last_run_s"][w]["samples"], walls, strict=True):  # fmt: skip
            assert 0.0 < b and 0.0 < a and b + a < wall
    # Each campaign's wall time per run against one plain sumo run (the runs' floors).
    for w in (1, 2):
        per_run = c[f"workers_{w}_s"]["median"] / c["runs"]
        assert math.isclose(c[f"per_run_over_plain_sumo_{w}"], per_run / floor["median"])
    th = fig["threat"]
    assert th["rows"] == 10_000 and math.isclose(th["rows_per_s"], 10_000 / th["total_s"]["median"])
    mem = th["in_memory"]  # this machine has /dev/shm
    assert math.isclose(mem["rows_per_s"], 10_000 / mem["total_s"]["median"])
    assert len(mem["total_s"]["samples"]) == len(th["total_s"]["samples"])
    api = fig["api"]
    assert api["clients"] == 3 and api["campaigns_done"] == 3 and not api["errors"]
    assert 0 < api["all"]["p50_ms"] <= api["all"]["p99_ms"]
    names = {t["name"] for t in r["targets"]}
    assert names == {"ratio_p1_default", "ratio_p0.1_default", "ssm_over_p1_default",
                     "campaign_speedup", "threat_rows_per_s"}  # fmt: skip
    assert "plain sumo" in proc.stdout and "target ratio_p1_default" in proc.stdout
    # The run figures drawn next to the JSON.
    png = out.with_suffix(".png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def runs_vehicle_steps(fig: dict) -> int:
    """Vehicle-steps of the run at penetration 0 with telemetry off (the same traffic as the
    clients' until the first hazard)."""
    return next(
        x["vehicle_steps"] for x in fig["fleetsafe_runs"]
        if x["penetration"] == 0.0 and x["telemetry"] == "off"
    )  # fmt: skip


def test_plot_refuses_a_file_that_is_not_bench_results(tmp_path: Path) -> None:
    bad = tmp_path / "results.json"
    bad.write_text('{"figures": {}}')
    proc = subprocess.run(
        [sys.executable, "-m", "bench.plot", str(bad)],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2 and "not a results file of `python -m bench`" in proc.stderr
    assert not bad.with_suffix(".png").exists()


def test_split_monitoring_indices_equal_compute_threat() -> None:
    # Monitoring computes ODCA/TTC for every pair, and every index (compiled compute_threat)
    # only for published rows; its ODCA/TTC must be exactly compute_threat's values (ties,
    # stops, contact in the delay, negative gaps, zero speeds included), and the published
    # rows' indices those of the whole batch.
    from assist.threat import ThreatParams, compute_threat
    from service import compiled
    from service.traffic import TRAFFIC_LATERAL_MARGIN_M, monitor_odca_ttc

    rng = np.random.default_rng(7)
    n = 4000
    gap = np.concatenate([rng.uniform(-1.0, 80.0, n - 4), [0.0, -0.0, 1e-9, 200.0]])
    vf = np.where(rng.random(n) < 0.1, 0.0, rng.uniform(0.0, 40.0, n))
    vp = np.where(rng.random(n) < 0.1, 0.0, rng.uniform(0.0, 40.0, n))
    af = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(-9.0, 3.0, n))
    ap = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(-9.0, 3.0, n))
    wf, wp = rng.uniform(1.6, 2.2, n), rng.uniform(1.6, 2.6, n)
    for params in (ThreatParams(), ThreatParams(lateral_margin_m=TRAFFIC_LATERAL_MARGIN_M)):
        ref = compute_threat(-gap, 0.0, vf, vp, af, ap, 0.0, 0.0, 0.0, wf, wp, params)
        odca, ttc, _ = monitor_odca_ttc(gap, vf, vp, af, ap, params)
        np.testing.assert_array_equal(odca, ref.odca)
        np.testing.assert_array_equal(ttc, ref.ttc)
        # Row subsets (published rows only) give the same values as the whole batch.
        j = rng.choice(n, 50, replace=False)
        sub = compiled.compute_threat(
            -gap[j], 0.0, vf[j], vp[j], af[j], ap[j], 0.0, 0.0, 0.0, wf[j], wp[j], params
        )
        for name in ref._fields:
            np.testing.assert_array_equal(getattr(sub, name), getattr(ref, name)[j], name)
    assert (ref.odca == 10.0).any() and (ref.odca == 0.0).any()  # the cap and stop branches ran


def test_profile_shows_the_step_loop_and_writes_html(tmp_path: Path) -> None:
    out = tmp_path / "profile.html"
    proc = subprocess.run(
        [sys.executable, "-m", "bench.profile", "--quick", "--telemetry", "default",
         "--penetration", "0.5", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    # The call tree reaches into the parts of the step loop, telemetry included.
    for part in ("TrafficRun._step", "SumoSim.step", "TrafficRun._publish"):
        assert part in proc.stdout, part
    assert "70.0 s simulated" in proc.stdout
    assert out.stat().st_size > 10_000 and "<html" in out.read_text()[:2000].lower()


def test_profile_refuses_a_penetration_outside_its_range(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "bench.profile", "--penetration", "1.5",
         "--out", str(tmp_path / "p.html")],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert "--penetration must be in [0, 1]" in proc.stderr
    assert not (tmp_path / "p.html").exists()


def test_zenoh_put_cost_counts_every_put_in_bursts_and_back_to_back() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "bench.zenoh_put", "--bursts", "30", "--sizes", "1,4",
         "--gap-ms", "0.2", "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    r = json.loads(proc.stdout)
    assert set(r["burst"]) == {"1", "4"}
    assert r["burst"]["1"]["puts"] == 30 and r["burst"]["4"]["puts"] == 120
    assert r["back_to_back"]["puts"] == 120 and r["published"] == 270
    for f in (*r["burst"].values(), r["back_to_back"]):
        # CPU time of the publishing thread cannot exceed its wall time by more than the
        # clocks' resolution; both are spent (a put is not free).
        assert 0 < f["cpu_us"] <= f["wall_us"] + 5.0, f
    # The subscriber of the benchmark process sees the puts (DROP may lose a few under load).
    assert 0.5 * r["published"] <= r["received"] <= r["published"]


def test_zenoh_put_refuses_a_burst_size_outside_its_range() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "bench.zenoh_put", "--sizes", "0,5"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2 and "--sizes: each burst size must be in [1, 1000]" in proc.stderr


def _results(ratio: float, met: bool, cpu: str = "AMD EPYC") -> dict:
    run = {"penetration": 1.0, "telemetry": "default", "hazard_model": True, "median": 2.0 * ratio,
           "ratio": ratio}  # fmt: skip
    return {
        "schema": "fleetsafe.bench/1",
        "machine": {"cpu_model": cpu, "cores": 2},
        "figures": {"plain_sumo_s": {"median": 2.0}, "fleetsafe_runs": [run]},
        "targets": [
            {"name": "ratio_p1_default", "value": ratio, "target": 2.0, "higher_is_better": False,
             "met": met}
        ],
    }  # fmt: skip


def test_compare_gives_each_figures_ratio_change_and_the_targets(tmp_path: Path) -> None:
    from bench.compare import compare

    cmp = compare(_results(2.5, False), _results(2.0, True))
    (run,) = [f for f in cmp["figures"] if f["figure"] == "fleetsafe p=1, telemetry default"]
    assert (run["before_ratio"], run["after_ratio"]) == (2.5, 2.0)
    assert math.isclose(run["ratio_change"], -0.2)
    (t,) = cmp["targets"]
    assert (t["before_met"], t["after_met"], t["want"]) == (False, True, 2.0)
    # Runs under different allocators are told apart (a file without the field: the system's).
    under = _results(2.0, True)
    under["machine"]["run_allocator"] = "mimalloc"
    under["figures"]["plain_sumo_run_allocator_s"] = {"median": 1.84, "ratio": 0.92}
    cmp = compare(_results(2.5, False), under)
    assert cmp["run_allocators"] == ["system", "mimalloc"]
    (pre,) = [f for f in cmp["figures"] if f["figure"] == "plain sumo under the runs' allocator"]
    assert (pre["before_ratio"], pre["after_ratio"]) == (None, 0.92)
    # The command: the committed results against themselves change nothing; a file that is
    # not a benchmark's results exits 2 naming it.
    committed = ROOT / "bench" / "results.json"
    proc = subprocess.run(
        [sys.executable, "-m", "bench.compare", str(committed), str(committed), "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    changes = [f["ratio_change"] for f in json.loads(proc.stdout)["figures"]]
    assert changes and all(c in (None, 0.0) for c in changes)
    bad = tmp_path / "other.json"
    bad.write_text('{"schema": "something else"}')
    proc = subprocess.run(
        [sys.executable, "-m", "bench.compare", str(committed), str(bad)],
        cwd=ROOT, capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2 and f"{bad}: not a benchmark results file" in proc.stderr
