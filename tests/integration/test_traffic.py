"""Traffic runs in real SUMO (libsumo): determinism, collisions, calibration, the assist."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from assist.avoidance import AvoidanceParams
from assist.threat import ThreatParams
from service.scenario import load_scenario, parse_scenario, with_overrides
from service.studies.simulator import study1
from service.sumo_adapter import SumoError, SumoSim
from service.traffic import RunConfig, run

pytestmark = pytest.mark.sumo

REPORT_STUDY1_COLLISIONS = {"P1": 10, "P2": 1, "P3": 19, "P4": 13}  # of 24, without the system


def short_motorway(**hazard):
    s = load_scenario("motorway-hazards")
    data = s.model_dump()
    data["duration_s"] = 150.0
    data["warmup_s"] = 20.0
    data["hazard"].update({"rate_per_veh_h": 4.0, **hazard})
    return parse_scenario(data, source="test")


def test_same_inputs_give_identical_results():
    s = short_motorway()
    cfg = RunConfig(scenario=s, penetration_rate=0.5, mu=0.7, variant="auto", seed=11)
    a, b = run(cfg), run(cfg)
    drop = {"wall_time_s"}
    assert {k: v for k, v in a.summary.items() if k not in drop} == {
        k: v for k, v in b.summary.items() if k not in drop
    }
    pd.testing.assert_frame_equal(a.events, b.events)
    assert a.summary["hazards"] >= 3  # the run exercised hazard events
    assert a.summary["vehicle_km"] > 100.0
    # A different seed is a different run.
    c = run(RunConfig(scenario=s, penetration_rate=0.5, mu=0.7, variant="auto", seed=12))
    assert c.events.to_dict() != a.events.to_dict()


_HASH_SEED_RUN = """
from service.scenario import load_scenario, parse_scenario
from service.traffic import RunConfig, run
s = load_scenario("paper-ds1")
data = s.model_dump()
data["drivers"] = {"evasion_probability": 0.0}
s = parse_scenario(data, source="test")
r = run(RunConfig(scenario=s, penetration_rate=0.0, mu=0.6, variant="off", seed=3,
                  pattern=s.pair_study.patterns[2]))
print(r.events.to_json(orient="values"))
print(r.collisions.to_json(orient="values"))
print(r.summary["collisions"])
"""


def test_results_do_not_depend_on_the_processs_string_hash_seed():
    # Study 1's P3 pairs without the system: many steps where a hazard vehicle and its
    # responder, both controlled, collide and leave together. The rows they finish must come
    # in the same order in any process, not in the order a set of their ids iterates.
    outs = []
    for hash_seed in ("1", "2", "3"):
        proc = subprocess.run(
            [sys.executable, "-c", _HASH_SEED_RUN],
            capture_output=True,
            text=True,
            timeout=300,
            env={**os.environ, "PYTHONHASHSEED": hash_seed},
        )
        assert proc.returncode == 0, proc.stderr[-2000:]
        outs.append(proc.stdout)
    assert int(outs[0].split()[-1]) >= 5  # collisions between controlled vehicles happened
    assert outs[1] == outs[0]
    assert outs[2] == outs[0]


def test_our_collisions_match_sumos_where_sumo_can_see_them():
    # Study 1 without the system, nobody steering: every collision is a same-lane rear-end one,
    # which SUMO's lane model detects too.
    s = load_scenario("paper-ds1")
    data = s.model_dump()
    data["drivers"] = {"evasion_probability": 0.0}
    s = parse_scenario(data, source="test")
    pattern = s.pair_study.patterns[2]
    r = run(
        RunConfig(scenario=s, penetration_rate=0.0, mu=0.6, variant="off", seed=3, pattern=pattern)
    )
    ours = {
        frozenset(p) for p in zip(r.collisions["vehicle_a"], r.collisions["vehicle_b"], strict=True)
    }
    theirs = {
        frozenset(p)
        for p in zip(r.sumo_collisions["collider"], r.sumo_collisions["victim"], strict=True)
    }
    assert len(ours) >= 5
    assert ours == theirs
    assert (r.collisions["type"] == "rear_end").all()
    # Collided vehicles left the road: each responder collided at most once.
    assert r.collisions["vehicle_a"].is_unique


@pytest.fixture(scope="module")
def study1_rows():
    return study1(seed=1)


def test_calibrated_drivers_reproduce_the_reports_human_collisions(study1_rows):
    off = {r["pattern"]: r["collisions"] for r in study1_rows if r["variant"] == "off"}
    # Each pattern's count is inside the 99 % binomial range of the report's proportion (the
    # fit itself, and study 1 with many drivers against it: tests/integration/test_driver_fit).
    assert set(off) == set(REPORT_STUDY1_COLLISIONS)
    for pattern, count in off.items():
        lo, hi = stats.binom.interval(0.99, 24, max(REPORT_STUDY1_COLLISIONS[pattern], 0.5) / 24)
        assert lo <= count <= hi, (pattern, count)


def test_automatic_avoidance_prevents_most_study1_collisions(study1_rows):
    off = sum(r["collisions"] for r in study1_rows if r["variant"] == "off")
    auto = sum(r["collisions"] for r in study1_rows if r["variant"] == "auto")
    activations = sum(r["auto_activations"] for r in study1_rows if r["variant"] == "auto")
    assert off >= 20
    assert auto <= off // 4
    assert activations >= off  # it acted for (at least) the drivers who would have crashed
    # While steering around, the avoidance stays inside the friction circle.
    assert all(r["utilisation_max_mean"] <= 1.0 + 1e-9 for r in study1_rows)


def _study1_at_two_step_lengths(drivers: int) -> tuple[list[dict], list[dict]]:
    """Study 1 without the system at 0.1 s and 0.05 s steps; each pattern's collisions are
    asserted to agree within sampling error (Fisher's exact test, p > 0.05)."""
    coarse = study1(seed=5, drivers=drivers, variants=("off",))
    fine = study1(seed=5, drivers=drivers, variants=("off",), step_length_s=0.05)
    for a, b in zip(coarse, fine, strict=True):
        table = [[a["collisions"], drivers - a["collisions"]],
                 [b["collisions"], drivers - b["collisions"]]]  # fmt: skip
        assert stats.fisher_exact(table).pvalue > 0.05, (a["pattern"], a, b)
    return coarse, fine


def test_results_do_not_hinge_on_the_step_length():
    coarse, fine = _study1_at_two_step_lengths(24)
    total_a = sum(r["collisions"] for r in coarse)
    total_b = sum(r["collisions"] for r in fine)
    assert abs(total_a - total_b) <= 8


@pytest.mark.slow
def test_with_many_drivers_no_pattern_of_study1_hinges_on_the_step_length():
    """With 96 drivers a pattern; before the brake lights were dated to the step they came on,
    coarser steps reacted a step later (P4: 62 collisions at 0.1 s against 44 at 0.05 s)."""
    _study1_at_two_step_lengths(96)


def test_guidance_makes_the_automatic_system_act_less_often():
    s = with_overrides(load_scenario("paper-ds2"), drivers=12)
    pattern = s.pair_study.patterns[0]
    auto = run(
        RunConfig(scenario=s, penetration_rate=1.0, mu=0.6, variant="auto", seed=2, pattern=pattern)
    )
    guided = run(
        RunConfig(
            scenario=s, penetration_rate=1.0, mu=0.6, variant="guided", seed=2, pattern=pattern
        )
    )
    assert guided.summary["guidance_activations"] > 0
    assert guided.summary["auto_activations"] < auto.summary["auto_activations"]
    # Guided drivers respond earlier (the haptic cue is felt before the visual one is acted on).
    assert guided.events["response_time_s"].mean() < auto.events["response_time_s"].mean()


def cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "service.cli", *args], capture_output=True, text=True, timeout=300
    )


def test_run_command_prints_the_summary_and_writes_events(tmp_path):
    proc = cli("run", "paper-ds1", "--pattern", "P3", "--variant", "auto", "--penetration", "1",
               "--json", "--out", str(tmp_path))  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    keys = {"collisions", "hazards", "auto_activations", "guidance_activations"}
    keys |= {"utilisation_max", "utilisation_mean", "workload_max", "workload_mean"}
    keys |= {"odca_max", "laca_max", "vehicle_km"}
    assert keys <= set(summary)
    assert summary["hazards"] == 24 and summary["auto_activations"] > 0
    events = pd.read_parquet(tmp_path / "events.parquet")
    assert len(events) == 24 and (events["equipped"]).all()
    assert (
        json.loads((tmp_path / "summary.json").read_text())["collisions"] == summary["collisions"]
    )


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["run", "motorway-hazards", "--penetration", "1.5"], "--penetration must be in [0, 1]"),
        (["run", "motorway-hazards", "--mu", "0"], "--mu must be in (0, 1.2]"),
        (["run", "motorway-hazards", "--mu", "3"], "--mu must be in (0, 1.2]"),
        (["run", "motorway-hazards", "--duration", "-5"], "--duration must be in (0, 86400]"),
        (["run", "no-such-scenario"], "motorway-hazards"),
        (["run", "paper-ds1", "--pattern", "P9"], "--pattern must be one of P1, P2, P3, P4"),
    ],
)
def test_bad_parameters_are_refused_before_sumo_starts(args, message):
    proc = cli(*args)
    assert proc.returncode == 2
    assert message in proc.stderr


def test_a_sumo_error_ends_the_run_with_sumos_message(tmp_path):
    bad = tmp_path / "broken.net.xml"
    bad.write_text("<net><edge id='x'></net>")
    with pytest.raises(SumoError, match="SUMO did not start"):
        SumoSim(net_file=bad, route_file=None, step_length_s=0.1, seed=1, end_s=10)


@pytest.mark.parametrize(("lane", "side"), [(0, "left"), (2, "right")])
def test_avoidance_never_steers_off_the_road(lane, side):
    # In the outer lanes only one side has a lane to move into.
    s = load_scenario("paper-ds1")
    data = s.model_dump()
    data["pair_study"].update({"lane_index": lane, "drivers": 11})
    s = parse_scenario(data, source="test")
    pattern = s.pair_study.patterns[2]
    r = run(
        RunConfig(scenario=s, penetration_rate=1.0, mu=0.6, variant="auto", seed=1, pattern=pattern)
    )
    acted = r.events[r.events["auto_activations"] > 0]
    assert len(acted) >= 5
    assert set(acted["avoidance_side"]) == {side}


def test_traci_and_libsumo_give_the_same_run():
    s = with_overrides(load_scenario("paper-ds1"), drivers=4)
    pattern = s.pair_study.patterns[2]
    base = dict(scenario=s, penetration_rate=1.0, mu=0.6, variant="auto", seed=4, pattern=pattern)
    a = run(RunConfig(**base))
    b = run(RunConfig(**base, traci=True))
    pd.testing.assert_frame_equal(a.events, b.events)
    # Traffic with a hazard vehicle drawn among the step's rows (the same rows, in the same
    # order, from either backend) and its responders.
    s = short_motorway(rate_per_veh_h=0.0, times_s=[25.0])
    s = with_overrides(s, duration_s=30.0)
    base = dict(scenario=s, penetration_rate=0.5, mu=0.8, variant="guided", seed=3)
    a = run(RunConfig(**base))
    b = run(RunConfig(**base, traci=True))
    assert a.summary["hazards"] == 1
    pd.testing.assert_frame_equal(a.events, b.events)
    drop = {"wall_time_s"}
    assert {k: v for k, v in a.summary.items() if k not in drop} == {
        k: v for k, v in b.summary.items() if k not in drop
    }


class _Recorder:
    """Telemetry that selects every vehicle of every step and keeps what it is given."""

    def __init__(self) -> None:
        self.steps: list[dict] = []
        self.events: list[tuple[str, dict]] = []

    def wants_step(self, step_index, any_intervening=False):
        return True

    def needs_threat(self, step_index):
        return True

    def select(self, step_index, equipped, odca, ttc, intervening):
        return np.arange(len(equipped))

    def step(self, t_s, step_index, v, *, n_vehicles=None, selected=False, hold=False, **_):
        self.steps.append({k: np.array(x, copy=True) for k, x in v.items()})

    def event(self, kind, payload):
        payload = json.loads(json.dumps(payload, default=str))
        payload.get("summary", {}).pop("wall_time_s", None)  # run_end: the one clock reading
        self.events.append((kind, payload))


@pytest.mark.parametrize(
    ("variant", "mu", "penetration", "auto_avoidance", "report_params"),
    [
        ("guided", 0.8, 1.0, True, False),
        ("auto", 0.35, 0.5, True, False),
        ("guided", 0.5, 1.0, False, False),
        ("off", 0.8, 1.0, True, False),
        ("guided", 0.7, 0.7, True, True),
        ("auto", 1.15, 1.0, True, False),  # mu g above the indices' cap
    ],
)
def test_compiled_control_step_equals_its_numpy_definition(
    variant, mu, penetration, auto_avoidance, report_params, monkeypatch
):
    """The compiled control step gives the numpy definition's values to the last bit: the
    event rows, collisions, summary, every published sample and every run event of 70 s of
    dense hazards (interventions, guidance, conflicts and collisions included; and without
    the assist, where only the human model drives)."""
    from service.traffic import TrafficRun

    s = with_overrides(load_scenario("motorway-hazards"), duration_s=70.0,
                       hazard_rate_per_veh_h=40.0)  # fmt: skip
    extra = {}
    if report_params:  # the report's DCA activation and its LACA without lateral margin
        extra = {"threat": ThreatParams(), "avoidance": AvoidanceParams.numerical_study()}
    cfg = RunConfig(scenario=s, penetration_rate=penetration, mu=mu, variant=variant, seed=3,
                    auto_avoidance=auto_avoidance, **extra)  # fmt: skip
    import service.traffic as traffic_module

    holds = []  # rows of the numpy run's lane-holding brake fallback
    hold = traffic_module.lane_hold_brake
    monkeypatch.setattr(
        traffic_module, "lane_hold_brake", lambda y, *a: holds.append(len(y)) or hold(y, *a)
    )
    out = {}
    for compiled in (True, False):
        rec = _Recorder()
        tr = TrafficRun(cfg, rec)
        tr.compiled_control = compiled
        calls = []
        py = tr._control_py
        tr._control_py = lambda *a, py=py, calls=calls: calls.append(1) or py(*a)
        res = tr.run()
        assert (len(calls) > 0) is not compiled  # the path under test ran
        out[compiled] = (res, rec)
    (a, ra), (b, rb) = out[True], out[False]
    assert len(a.events) >= 5 and a.summary["hazards"] >= 3
    assert bool(holds) is (auto_avoidance and variant != "off")  # the fallback was compared
    pd.testing.assert_frame_equal(a.events, b.events, check_exact=True)
    for name in a.events.columns:  # the frames' check takes -0.0 for 0.0: compare the bits
        if a.events[name].dtype.kind == "f":
            assert a.events[name].to_numpy().tobytes() == b.events[name].to_numpy().tobytes()
    pd.testing.assert_frame_equal(a.collisions, b.collisions, check_exact=True)
    drop = {"wall_time_s"}
    assert {k: v for k, v in a.summary.items() if k not in drop} == {
        k: v for k, v in b.summary.items() if k not in drop
    }
    assert ra.events == rb.events
    assert len(ra.steps) == len(rb.steps) > 0
    for x, y in zip(ra.steps, rb.steps, strict=True):
        assert x.keys() == y.keys()
        for key in x:
            assert x[key].dtype == y[key].dtype, key
            if x[key].dtype.kind == "f":
                assert x[key].tobytes() == y[key].tobytes(), key
            else:
                np.testing.assert_array_equal(x[key], y[key], err_msg=key)
    if variant == "guided":
        kinds = {k for k, _ in ra.events}
        assert "hazard_start" in kinds


def _weaving_pairs(variant, drivers=6, compiled=True, random_patterns=True, **event):
    """A pair run of study 2 (the leader brakes while weaving), with every control step's
    LACA inputs and the hazard vehicles' scripted states recorded; ``event`` overrides
    arguments of the events it opens (``duration``, ``decel``)."""
    import service.traffic as traffic

    s = with_overrides(load_scenario("paper-ds2"), drivers=drivers)
    if not random_patterns:
        study = s.pair_study.model_copy(update={"random_lateral_patterns": 0})
        s = s.model_copy(update={"pair_study": study})
    cfg = RunConfig(scenario=s, penetration_rate=1.0, mu=0.6, variant=variant, seed=1,
                    pattern=s.pair_study.patterns[0])  # fmt: skip
    tr = traffic.TrafficRun(cfg, None)
    tr.compiled_control = compiled
    steps, leads, hazards = [], {}, []
    geometry, script, open_event = tr._control_geometry, tr._script_hazard_lateral, tr._open_event
    if event:
        tr._open_event = lambda *a, **kw: open_event(*a, **{**kw, **event})

    def geo(*a):
        out = geometry(*a)
        leads["ctl"] = np.where(out[3].has_leader, out[4], -1)
        return out

    def scripted(st, t_next, hazard):
        new = script(st, t_next, hazard)
        c = tr.ctl
        dcg = cfg.vehicle.cg_to_front_m
        for i in np.flatnonzero(hazard):
            row = (new.psi_rad[i], new.vx_mps[i], c["r_path"][i], new.x_cg_m[i], new.y_cg_m[i])
            front = (new.x_cg_m[i] + dcg * np.cos(new.psi_rad[i]),
                     new.y_cg_m[i] + dcg * np.sin(new.psi_rad[i]))  # fmt: skip
            path = (c["lat_amp"][i], c["w_k"][i], c["w_x0"][i], c["d_start"][i], c["w_out"][i])
            hazards.append((c.vid[i], t_next, *row, *path, *front))
        return new

    def threat(xr, yr, vf, vp, af, ap, vry, *rest):
        ids = list(tr.ctl.vid)
        for i, j in enumerate(leads["ctl"].tolist()):
            steps.append((ids[i], tr.sim.time_s, ids[j] if j >= 0 else None, xr[i], yr[i], vry[i]))
        return compute_threat(xr, yr, vf, vp, af, ap, vry, *rest)

    compute_threat = traffic.compute_threat
    tr._control_geometry, tr._script_hazard_lateral = geo, scripted
    if not compiled:
        traffic.compute_threat = threat
    try:
        res = tr.run()
    finally:
        traffic.compute_threat = compute_threat
    return res, steps, hazards


def test_the_weaving_leader_stays_on_a_path_a_car_can_drive():
    """Study 2's leader weaves along a road-fixed path while it brakes: its heading stays
    within the path's slope (atan(A k), 0.1 rad here), turns from the road's direction without
    a jump (the weave's amplitude ramps in), and it stops on its path. A weave in time turned
    it across the road as it slowed (its heading reached ~70 degrees), and its heading jumped
    by 0.1 rad at the onset."""
    _, _, hazards = _weaving_pairs("off", drivers=3)
    h = pd.DataFrame(hazards, columns=HAZARD_COLUMNS)
    assert h["vid"].nunique() == 3 and (h["k"] > 0).any()
    bound = np.arctan(np.abs(h["amp"]) * h["k"])
    assert (h["psi"].abs() <= bound + 1e-12).all()
    assert h["psi"].abs().max() > 0.5 * bound.max()  # it does weave
    for _, one in h.groupby("vid"):
        stopped = one[one["vx"] <= 0.1]
        assert len(stopped) >= 2  # it stops, and then stays where and as it is
        assert stopped["x"].nunique() == 1 and stopped["y"].nunique() == 1
        assert (stopped["rate"] == 0.0).all()
        # Every step, from the one before the onset on, turns it at its rate of turn: the
        # heading's change over a step is the mean of the rates at its ends (a jump is not).
        assert _turns_at_its_rate(one) < 0.02  # rad/s (peak rate ~0.15)
        assert one["rate"].abs().max() < 0.5


HAZARD_COLUMNS = ["vid", "t", "psi", "vx", "rate", "x", "y", "amp", "k", "x0", "d_start",
                  "w_out", "x_front", "y_front"]  # fmt: skip


def _smootherstep(q):
    q = np.clip(q, 0.0, 1.0)
    return q**3 * (10.0 - 15.0 * q + 6.0 * q**2)


def _turns_at_its_rate(one):
    """The largest gap [rad/s] between a vehicle's heading change over a step (while moving)
    and the mean of its rates of turn at the step's ends."""
    psi, t, rate = (one[c].to_numpy() for c in ("psi", "t", "rate"))
    moving = one["vx"].to_numpy()[1:] > 0.1
    gap = np.abs(np.diff(psi) / np.diff(t) - 0.5 * (rate[1:] + rate[:-1]))
    return float(np.max(gap[moving]))


def test_the_weave_has_the_pattern_s_wavelength_and_its_front_is_on_the_path():
    """The path's wavelength is the pattern's period at its speed (3 s at 60 km/h: 50 m), and
    the front-end centre is on d_start + A g(u / u_r) sin(k u) at every step, u_r = pi / k
    (braking gently, so that it weaves past the ramp before it stops)."""
    _, _, hazards = _weaving_pairs("off", drivers=2, random_patterns=False, decel=2.0)
    h = pd.DataFrame(hazards, columns=HAZARD_COLUMNS)
    h = h[~h["x0"].isna()]
    assert len(h) > 20
    np.testing.assert_allclose(h["k"], 2 * np.pi / (16.6667 * 3.0), rtol=1e-9)
    u = h["x_front"] - h["x0"]
    k = h["k"]
    path = h["d_start"] + h["amp"] * _smootherstep(u * k / np.pi) * np.sin(k * u)
    moving = h["vx"] > 0.1
    np.testing.assert_allclose(h["y_front"][moving], path[moving], rtol=0, atol=1e-9)
    assert (u[moving] > np.pi / k[moving]).any()  # past the ramp


def test_a_weave_that_ends_while_moving_ramps_out_to_its_lane_and_straightens():
    """Past the braking's duration (here 0.5 s, braking gently) the weave's amplitude ramps out
    over half a wavelength: no jump in the heading or its rate of turn, and the vehicle ends
    on d_start heading along the road (it used to snap its heading back at once)."""
    _, _, hazards = _weaving_pairs("off", drivers=2, duration=0.5, decel=2.0)
    h = pd.DataFrame(hazards, columns=HAZARD_COLUMNS)
    for _, one in h.groupby("vid"):
        assert np.isfinite(one["w_out"]).any()  # the ramp-out started
        assert _turns_at_its_rate(one) < 0.02  # rad/s
        after = one[(one["x_front"] - one["x0"] > one["w_out"] + np.pi / one["k"])]
        after = after[after["vx"] > 0.1]
        assert len(after) > 5  # it drives on past the weave
        assert (after["psi"] == 0.0).all() and (after["rate"] == 0.0).all()
        np.testing.assert_allclose(after["y_front"], after["d_start"], atol=1e-3)


@pytest.mark.parametrize("variant", ["off", "guided"])
def test_laca_sees_the_leader_rear_move_as_it_does(variant):
    """LACA's lateral inputs have the leader's rear-end centre as reference point (SPEC): the
    relative lateral velocity it is given is the rate of the relative lateral position it is
    given, behind a weaving leader. With the leader's front velocity instead (before), the
    two differed by up to 2 m/s, and by 1.5 m/s at the weave's onset, where the leader's
    heading jumped."""
    _, steps, _ = _weaving_pairs(variant, compiled=False)
    d = pd.DataFrame(steps, columns=["ego", "t", "leader", "xr", "yr", "vry"])
    errors = []
    for _, one in d[d["ego"].str.startswith("ego")].groupby("ego"):
        one = one.reset_index(drop=True)
        for i in range(1, len(one) - 1):
            a, b, c = one.iloc[i - 1], one.iloc[i], one.iloc[i + 1]
            if b["leader"] is None or not a["leader"] == b["leader"] == c["leader"]:
                continue
            if b["xr"] > -0.5:  # a gap ahead
                continue
            errors.append((c["yr"] - a["yr"]) / (c["t"] - a["t"]) - b["vry"])
    errors = np.abs(np.array(errors))
    assert len(errors) > 100
    assert np.quantile(errors, 0.95) < 0.05  # m/s
    if variant == "off":  # the weave's onset included (automatic steering's own step-to-step
        assert errors.max() < 0.5  # changes of the ego's lateral acceleration add to it)


def test_compiled_control_step_equals_its_numpy_definition_behind_a_weaving_leader():
    """The compiled control step and the numpy definition agree to the bit on study 2's
    weaving leaders too (the rear-end reference point, the scripted path's rate of turn)."""
    a = _weaving_pairs("guided", compiled=True)[0]
    b = _weaving_pairs("guided", compiled=False)[0]
    assert a.summary["auto_activations"] > 0 and a.summary["guidance_activations"] > 0
    pd.testing.assert_frame_equal(a.events, b.events, check_exact=True)
    for name in a.events.columns:
        if a.events[name].dtype.kind == "f":
            assert a.events[name].to_numpy().tobytes() == b.events[name].to_numpy().tobytes()


@pytest.mark.parametrize("compiled", [True, False])
def test_event_measures_are_the_accelerations_each_step_applies(compiled):
    """A responder's friction utilisation, workload, peak deceleration and peak lateral
    acceleration are those of the accelerations its control steps apply, one sample per step.
    Before, each step measured the state it started from: the first sample was the zero an
    event starts with, and the last step's accelerations were never counted."""
    from service.traffic import TrafficRun

    s = with_overrides(load_scenario("paper-ds1"), drivers=3)
    cfg = RunConfig(scenario=s, penetration_rate=1.0, mu=0.6, variant="auto", seed=1,
                    pattern=s.pair_study.patterns[2])  # fmt: skip
    tr = TrafficRun(cfg, None)
    tr.compiled_control = compiled
    applied: dict[str, list[tuple[float, float]]] = {}
    script = tr._script_hazard_lateral

    def scripted(st, t_next, hazard):
        new = script(st, t_next, hazard)
        for i, vid in enumerate(tr.ctl.vid):
            if not hazard[i]:
                applied.setdefault(vid, []).append((new.ax_mps2[i], new.ay_mps2[i]))
        return new

    tr._script_hazard_lateral = scripted
    res = tr.run()
    assert len(res.events) == 3 and res.summary["auto_activations"] > 0
    for _, row in res.events.iterrows():
        a = np.array(applied[row["responder"]])
        assert len(a) == row["samples"]
        norm = np.hypot(a[:, 0], a[:, 1])
        assert row["utilisation_mean"] == pytest.approx(np.mean(norm) / (0.6 * 9.8), rel=1e-9)
        assert row["utilisation_max"] == pytest.approx(np.max(norm) / (0.6 * 9.8), rel=1e-9)
        assert row["workload_mean"] == pytest.approx(np.mean(norm) / 9.8, rel=1e-9)
        assert row["decel_max_mps2"] == pytest.approx(np.max(-a[:, 0]), rel=1e-12)
        assert row["lat_accel_max_mps2"] == pytest.approx(np.max(np.abs(a[:, 1])), rel=1e-12)
    # The run's means are over every responder sample: the workload is mu times the
    # utilisation (W = |a| / g, eta = |a| / (mu g)) at one road friction.
    every = np.concatenate([np.hypot(*np.array(v).T) for v in applied.values()])
    assert res.summary["utilisation_mean"] == pytest.approx(np.mean(every) / (0.6 * 9.8), rel=1e-9)
    assert res.summary["workload_mean"] == pytest.approx(np.mean(every) / 9.8, rel=1e-9)
    assert res.summary["workload_max"] == pytest.approx(np.max(every) / 9.8, rel=1e-9)


def test_a_vehicle_sumo_takes_off_the_network_leaves_its_event_and_the_run(monkeypatch):
    # A placement SUMO cannot map onto a lane (on the reference: past the end of the road)
    # takes the vehicle off its lanes without an error; SUMO then lists it on no lane for
    # the rest of the run. Its event row must end "left" and the vehicle be gone from the run.
    import libsumo

    from service.traffic import ROLE_RESPONDER, TrafficRun

    place = TrafficRun._place
    lost: dict[str, float] = {}
    seen_after: list[str] = []

    def place_then_lose_one(self, arr, me, st):
        place(self, arr, me, st)
        c = self.ctl
        if lost:
            seen_after.extend(v for v in arr.ids if v == lost["vid"])
            return
        age = self.sim.time_s - c["t_start"]
        responders = np.flatnonzero((c["role"] == ROLE_RESPONDER) & (age >= 1.0))
        if responders.size:
            vid = c.vid[int(responders[0])]
            libsumo.vehicle.moveToXY(vid, "", -1, 1e5, 1e5, keepRoute=2)  # overrides `place`
            lost.update(vid=vid, t=self.sim.time_s)

    monkeypatch.setattr(TrafficRun, "_place", place_then_lose_one)
    s = short_motorway(rate_per_veh_h=8.0)
    r = run(RunConfig(scenario=s, penetration_rate=0.5, mu=0.8, variant="guided", seed=2))
    assert lost, "no hazard event had a responder to lose"
    row = r.events[r.events["responder"] == lost["vid"]]
    assert row["outcome"].tolist() == ["left"]
    assert seen_after == [lost["vid"]]  # on no lane the step after, then gone


def test_each_scheduled_hazard_starts_once_at_its_step(monkeypatch):
    # Times at every tenth of a second over a stretch, and 0: SUMO's clock (ms / 1000) minus
    # the step length lands below such a time for about one in five of them, which started
    # those twice; 0 is the first step's (it never started before).
    times = [0.0] + [round(20.0 + 0.1 * k, 1) for k in range(40)]
    s = short_motorway(rate_per_veh_h=0.0, times_s=times)
    calls: list[float] = []
    import service.traffic as traffic

    original = traffic.TrafficRun._start_event

    def counted(self, arr, order, leader, t):
        calls.append(round(t, 6))
        return original(self, arr, order, leader, t)

    monkeypatch.setattr(traffic.TrafficRun, "_start_event", counted)
    run(RunConfig(scenario=s, penetration_rate=0.0, mu=0.8, variant="off", seed=1))
    assert calls == [0.1, *times[1:]]  # once each, in order, at the step of its time


@pytest.mark.parametrize("room_m", [400.0, 0.0])
def test_no_hazard_starts_closer_to_the_road_end_than_its_room(monkeypatch, room_m):
    # Once the road is full (~170 s), with many events: each hazard vehicle's remaining route
    # when its event opens. Without the rule some start within 400 m of the end, where their
    # events run off the road before they play out.
    s = short_motorway(rate_per_veh_h=10.0, min_room_ahead_m=room_m)
    s = parse_scenario({**s.model_dump(), "duration_s": 240.0, "warmup_s": 170.0}, source="test")
    import libsumo

    import service.traffic as traffic

    rest: list[float] = []
    original = traffic.TrafficRun._open_event

    def opened(self, arr, h, chain, **kw):
        if kw.get("pattern") == "random":
            vid = arr.ids[h]
            last = libsumo.vehicle.getRoute(vid)[-1]
            end = libsumo.lane.getLength(f"{last}_0")
            rest.append(libsumo.vehicle.getDrivingDistance(vid, last, end))
        return original(self, arr, h, chain, **kw)

    monkeypatch.setattr(traffic.TrafficRun, "_open_event", opened)
    run(RunConfig(scenario=s, penetration_rate=0.0, mu=0.8, variant="off", seed=3))
    assert len(rest) >= 5
    if room_m > 0:
        assert min(rest) >= room_m
    else:
        assert min(rest) < 400.0  # the rule is what keeps them away from the end


def test_the_route_rest_is_the_distance_to_where_each_route_leaves_the_network(tmp_path):
    # The on-ramp network's routes run over three edges (main line and ramp into the
    # acceleration lane, then the exit): each vehicle's rest is the rest of its lane plus, for
    # each later edge of its route, the junction's internal lane into it and the edge's length.
    # Exact below the bound asked for (SUMO's driving distance), and at or above it where the
    # lane alone is longer.
    import libsumo

    def link_length(edge: str, to: str) -> float:
        for lane in range(libsumo.edge.getLaneNumber(edge)):
            for link in libsumo.lane.getLinks(f"{edge}_{lane}"):
                if link[0].rsplit("_", 1)[0] == to:
                    return float(link[7])
        raise AssertionError(f"no link from {edge} to {to}")

    from service.traffic import write_route_file
    from sumo_nets import network_path

    s = load_scenario("onramp-merge")
    routes = write_route_file(s, tmp_path / "routes.rou.xml", mu=0.8)
    sim = SumoSim(net_file=network_path(s.network), route_file=routes, step_length_s=0.1,
                  seed=1, end_s=200.0)  # fmt: skip
    checked = multi_edge = 0
    try:
        for step in range(1500):
            sim.step()
            if step % 100 != 99:
                continue
            arr = sim.read()
            rows = np.flatnonzero(~arr.internal & ~arr.on_no_lane_at(slice(None)))
            want = []
            for i in rows.tolist():
                vid = arr.ids[i]
                route = list(libsumo.vehicle.getRoute(vid))
                k = libsumo.vehicle.getRouteIndex(vid)
                lane = arr.lane_of(i)
                later = sum(
                    link_length(a, b) + libsumo.lane.getLength(f"{b}_0")
                    for a, b in zip(route[k:], route[k + 1 :], strict=False)
                )
                want.append(libsumo.lane.getLength(lane) - arr.lane_pos_m[i] + later)
                multi_edge += int(k + 1 < len(route))
            want = np.array(want)
            exact = sim.route_rest_m(arr, rows, np.inf)
            np.testing.assert_allclose(exact, want, atol=1e-6)
            bounded = sim.route_rest_m(arr, rows, 300.0)
            np.testing.assert_allclose(bounded[want < 300.0], want[want < 300.0], atol=1e-6)
            assert (bounded[want >= 300.0] >= 300.0).all() and (bounded <= want + 1e-6).all()
            checked += rows.size
    finally:
        sim.close()
    assert checked > 300 and multi_edge > 100


def test_a_vehicle_removed_after_a_collision_is_never_a_hazard_in_that_step(monkeypatch):
    # The colliders leave the road in the step of their collision but stay rows of its arrays.
    # A chooser that picks such a row whenever one is offered finds none.
    import service.traffic as traffic

    removed: dict[float, set[str]] = {}
    offered: list[str] = []
    state: dict = {}
    real_remove = SumoSim.remove

    def remove(self, vid):
        removed.setdefault(round(self.time_s, 6), set()).add(vid)
        return real_remove(self, vid)

    class Chooser:
        def __init__(self, rng):
            self.rng = rng

        def choice(self, cand):
            run_, arr = state["run"], state["arr"]
            gone = removed.get(round(run_.sim.time_s, 6), set())
            for c in cand.tolist():
                if arr.ids[c] in gone:
                    offered.append(arr.ids[c])
                    return c
            return self.rng.choice(cand)

        def __getattr__(self, name):
            return getattr(self.rng, name)

    real_start = traffic.TrafficRun._start_event

    def start(self, arr, order, leader, t):
        state["run"], state["arr"] = self, arr
        if not isinstance(self.rng_hazard, Chooser):
            self.rng_hazard = Chooser(self.rng_hazard)
        return real_start(self, arr, order, leader, t)

    monkeypatch.setattr(SumoSim, "remove", remove)
    monkeypatch.setattr(traffic.TrafficRun, "_start_event", start)
    # A hazard start wanted at every step from 30 s; one responder (a collision ends the
    # event: no other event near) and no onset speed (a slow collider would qualify).
    s = short_motorway(
        rate_per_veh_h=0.0,
        times_s=[round(30.0 + 0.1 * k, 1) for k in range(1000)],
        responders=1,
        onset_speed_min_mps=0.0,
        min_separation_m=0.0,
        max_follower_gap_m=500.0,
    )
    run(RunConfig(scenario=s, penetration_rate=0.0, mu=0.8, variant="off", seed=2))
    assert len(removed) >= 3  # collisions happened, each in a step that also started a hazard
    assert offered == []


def test_run_config_refuses_a_pattern_or_seed_the_run_cannot_use():
    ds1, motorway = load_scenario("paper-ds1"), short_motorway()
    other = load_scenario("paper-ds2").pair_study.patterns[0]
    with pytest.raises(ValueError, match=r"pattern: .* is not one of scenario paper-ds1's"):
        RunConfig(scenario=ds1, penetration_rate=1.0, mu=0.6, variant="auto", seed=1,
                  pattern=other.model_copy(update={"name": "X"}))  # fmt: skip
    with pytest.raises(ValueError, match="not a pair study"):
        RunConfig(scenario=motorway, penetration_rate=1.0, mu=0.6, variant="auto", seed=1,
                  pattern=ds1.pair_study.patterns[0])  # fmt: skip
    for seed in (1.5, True, "3"):
        with pytest.raises(ValueError, match="seed must be an integer"):
            RunConfig(scenario=motorway, penetration_rate=1.0, mu=0.6, variant="auto", seed=seed)
    RunConfig(scenario=ds1, penetration_rate=1.0, mu=0.6, variant="auto", seed=np.int64(2),
              pattern=ds1.pair_study.patterns[1])  # fmt: skip


def test_an_event_still_going_when_the_run_ends_is_unfinished_not_avoided():
    # Dense hazards in the 10 s after the warm-up, each event running up to its 20 s timeout:
    # the run ends while some are still going. Their outcome is not known (censored), so they
    # must not count as avoided; an event older than its timeout never is "unfinished".
    s = with_overrides(load_scenario("motorway-hazards"), duration_s=70.0,
                       hazard_rate_per_veh_h=40.0)  # fmt: skip
    res = run(RunConfig(scenario=s, penetration_rate=0.5, mu=0.8, variant="guided", seed=3))
    ev = res.events
    unfinished = ev[ev["outcome"] == "unfinished"]
    assert len(unfinished) > 0
    assert (unfinished["t_start_s"] > s.duration_s - s.hazard.timeout_s).all()
    assert not unfinished["collision"].any()
    assert set(ev["outcome"]) <= {
        "avoided", "unfinished", "released", "left", "collision_rear_end", "collision_side_swipe",
        "collision_unknown",
    }  # fmt: skip


def test_every_intervention_that_starts_ends_once_in_the_telemetry():
    # An intervention ends when the avoidance law releases it, and also when its event ends
    # with it still on (the event's timeout, a collision, the vehicle leaving, the run's end):
    # then its end says the event's outcome.
    s = with_overrides(load_scenario("motorway-hazards"), duration_s=200.0,
                       hazard_rate_per_veh_h=20.0)  # fmt: skip
    rec = _Recorder()
    res = run(RunConfig(scenario=s, penetration_rate=1.0, mu=0.8, variant="auto", seed=2), rec)
    on: dict[str, int] = {}
    forced = 0
    for kind, payload in rec.events:
        if kind == "intervention_start":
            assert payload["vehicle"] not in on, payload  # no second start before an end
            on[payload["vehicle"]] = 1
        elif kind == "intervention_end":
            assert on.pop(payload["vehicle"], None) == 1, payload  # an end follows a start
            forced += "outcome" in payload
    assert on == {}  # none left open at the run's end
    starts = sum(k == "intervention_start" for k, _ in rec.events)
    assert starts >= 10 and forced >= 1 and res.summary["auto_activations"] >= starts


def test_the_automatic_system_keeps_study1s_drivers_on_the_road():
    # An intervention is against the leader it started on and ends when the ego's front passes
    # that leader's rear (SPEC). Taking whatever vehicle was next in the path as the leader
    # once the ego was beside its obstacle kept interventions braking at the friction limit
    # far past it, and 10 of 24 drivers of P3 (14 of P4) left the road.
    s = load_scenario("paper-ds1")
    for p in (s.pair_study.patterns[2], s.pair_study.patterns[3]):  # P3, P4
        cfg = RunConfig(scenario=s, penetration_rate=1.0, mu=0.6, variant="auto", seed=1,
                        pattern=p)  # fmt: skip
        ev = run(cfg).events
        assert (ev["auto_activations"] > 0).sum() >= 12, p.name
        assert set(ev["outcome"]) <= {"avoided", "collision_rear_end", "collision_side_swipe"}, (
            p.name, ev["outcome"].value_counts().to_dict(),
        )  # fmt: skip
        assert int(ev["collision"].sum()) <= 2, p.name
