"""Tests of the declarative scenario layer (`service.scenario`).

The built-in scenarios load and validate; their route files are accepted by a real SUMO
(libsumo) with the decelerations limited to mu g; bad inputs are refused with the field path,
the accepted range and the file named, before anything is written or started.
"""

from __future__ import annotations

import dataclasses
import textwrap
from collections import Counter
from pathlib import Path

import pytest

from assist.driver import DriverPopulation
from service.scenario import (
    BUILTIN_DIR,
    Scenario,
    ScenarioError,
    builtin_names,
    list_scenarios,
    load_scenario,
    parse_scenario,
    with_overrides,
    write_route_file,
)

BUILTINS = ["arterial-queues", "motorway-hazards", "onramp-merge", "paper-ds1", "paper-ds2"]
G_MPS2 = 9.8

# A minimal valid scenario; {top} takes extra top-level keys, {tables} extra tables.
BASE_TOML = """\
name = "tiny"
description = "A tiny test scenario"
network = "{network}"
duration_s = {duration}
{top}
[[demand]]
route = {route}
vehicles_per_hour = 1000.0
{tables}
"""


def _write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def _case(
    tmp_path: Path,
    *,
    network: str = "motorway3",
    duration: str = "60.0",
    route: str = '["main"]',
    top: str = "",
    tables: str = "",
) -> Path:
    text = BASE_TOML.format(
        network=network, duration=duration, route=route, top=top, tables=textwrap.dedent(tables)
    )
    return _write(tmp_path, text)


def _refused(path: Path, *fragments: str) -> str:
    """Load *path*, expect a ScenarioError naming the file and every fragment."""
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert str(path) in message
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    return message


# --------------------------------------------------------------------------- built-ins


def test_builtin_names_are_the_five_scenarios() -> None:
    assert builtin_names() == BUILTINS
    assert sorted(p.stem for p in BUILTIN_DIR.glob("*.toml")) == BUILTINS


@pytest.mark.parametrize("name", BUILTINS)
def test_builtin_loads_and_validates(name: str) -> None:
    s = load_scenario(name)
    assert isinstance(s, Scenario)
    assert s.name == name
    assert s.description.strip() and "\n" not in s.description
    # The same file loaded by path gives the same scenario.
    assert load_scenario(BUILTIN_DIR / f"{name}.toml") == s
    assert load_scenario(str(BUILTIN_DIR / f"{name}.toml")) == s
    assert isinstance(s.driver_population(), DriverPopulation)
    if s.pair_study is None:
        assert s.demand
        assert s.warmup_s > 0
    else:
        assert s.defaults.variant == "off"


def test_list_scenarios_matches_names() -> None:
    assert [s.name for s in list_scenarios()] == BUILTINS


def test_paper_study_numbers() -> None:
    ds1 = load_scenario("paper-ds1")
    assert ds1.network == "motorway3" and ds1.demand == []
    assert ds1.pair_study is not None
    assert ds1.pair_study.time_headway_s == 1.3
    assert ds1.pair_study.drivers == 24
    assert ds1.defaults.mu == 0.6
    patterns = {p.name: (p.speed_mps, p.decel_mps2) for p in ds1.pair_study.patterns}
    kmh = 1 / 3.6
    assert patterns.keys() == {"P1", "P2", "P3", "P4"}
    for name, (speed_kmh, g_level) in {
        "P1": (50, 0.4),
        "P2": (80, 0.4),
        "P3": (50, 0.55),
        "P4": (80, 0.55),
    }.items():
        assert patterns[name][0] == pytest.approx(speed_kmh * kmh, abs=1e-4)
        assert patterns[name][1] == pytest.approx(g_level * G_MPS2, abs=1e-9)

    ds2 = load_scenario("paper-ds2")
    assert ds2.pair_study is not None
    assert ds2.pair_study.time_headway_s == 1.5
    assert ds2.pair_study.random_lateral_patterns == 6
    assert [p.name for p in ds2.pair_study.patterns] == ["mu0.6", "mu0.8"]
    assert all(p.lateral_amplitude_m == 0.8 for p in ds2.pair_study.patterns)
    # The side task slows reactions: median reaction time above the default population's.
    assert ds2.driver_population().reaction_time_median_s == 1.96
    assert DriverPopulation().reaction_time_median_s < 1.96


def test_motorway_hazards_mix_and_rate() -> None:
    s = load_scenario("motorway-hazards")
    assert {t.id: t.share for t in s.vehicle_types} == {"car": 0.9, "van": 0.1}
    assert sum(f.vehicles_per_hour for f in s.demand) == 5400.0
    # ~250 vehicles on the road for ~540 s after the warm-up -> 5..15 events expected.
    vehicle_hours = 250 * (s.duration_s - s.warmup_s) / 3600
    assert 5 <= s.hazard.rate_per_veh_h * vehicle_hours <= 15
    assert s.defaults.variant == "auto" and s.defaults.penetration_rate == 0.25


# --------------------------------------------------------------------------- SUMO


@dataclasses.dataclass
class SumoRun:
    """What a short SUMO run reports."""

    departed: int
    """Vehicles that departed."""
    types: Counter[str]
    """Departed vehicles per vType id."""
    vtypes: dict[str, dict[str, float]]
    """vType id -> parameters as SUMO holds them."""


def _run_sumo(net: Path, rou: Path, log: Path, end_s: float = 30.0) -> SumoRun:
    """Run SUMO on *net*/*rou* for *end_s* seconds; departures, types and vType parameters."""
    libsumo = pytest.importorskip("libsumo")
    libsumo.start(
        [
            "sumo",
            "-n",
            str(net),
            "-r",
            str(rou),
            "--no-step-log",
            "true",
            "--step-length",
            "0.1",
            "--end",
            str(end_s),
            "--error-log",
            str(log),
        ]
    )
    try:
        departed = 0
        departed_types: Counter[str] = Counter()
        while libsumo.simulation.getTime() < end_s - 1e-9:
            libsumo.simulationStep()
            departed += libsumo.simulation.getDepartedNumber()
            for vid in libsumo.simulation.getDepartedIDList():
                departed_types[libsumo.vehicle.getTypeID(vid)] += 1
        vtypes = {
            tid: {
                "decel": libsumo.vehicletype.getDecel(tid),
                "emergency": libsumo.vehicletype.getEmergencyDecel(tid),
                "apparent": libsumo.vehicletype.getApparentDecel(tid),
                "length": libsumo.vehicletype.getLength(tid),
                "width": libsumo.vehicletype.getWidth(tid),
                "max_speed": libsumo.vehicletype.getMaxSpeed(tid),
                "tau": libsumo.vehicletype.getTau(tid),
                "sigma": libsumo.vehicletype.getImperfection(tid),
                "speed_dev": libsumo.vehicletype.getSpeedDeviation(tid),
            }
            for tid in libsumo.vehicletype.getIDList()
        }
    finally:
        libsumo.close()
    return SumoRun(departed=departed, types=departed_types, vtypes=vtypes)


@pytest.mark.sumo
@pytest.mark.parametrize("mu_choice", ["default", "low"])
@pytest.mark.parametrize("name", BUILTINS)
def test_route_file_accepted_by_sumo(name: str, mu_choice: str, tmp_path: Path) -> None:
    from sumo_nets import network_path

    s = load_scenario(name)
    # mu = 0.4 (3.92 m/s^2) limits every built-in type's comfortable deceleration.
    mu = s.defaults.mu if mu_choice == "default" else 0.4
    rou = write_route_file(s, tmp_path / f"{name}.rou.xml", mu=mu)
    log = tmp_path / "sumo.log"
    result = _run_sumo(network_path(s.network), rou, log)
    assert log.read_text(encoding="utf-8").strip() == ""  # no warnings, no errors

    vtypes = result.vtypes
    limit = mu * G_MPS2
    for t in s.vehicle_types:
        got = vtypes[t.id]
        assert got["decel"] == pytest.approx(min(t.decel_mps2, limit), abs=1e-9)
        assert got["apparent"] == pytest.approx(min(t.decel_mps2, limit), abs=1e-9)
        assert got["emergency"] == pytest.approx(min(t.emergency_decel_mps2, limit), abs=1e-9)
        assert got["length"] == pytest.approx(t.length_m)
        assert got["width"] == pytest.approx(t.width_m)
        assert got["max_speed"] == pytest.approx(t.max_speed_mps)
        assert got["tau"] == pytest.approx(t.tau_s)
        assert got["sigma"] == pytest.approx(t.sigma)
        assert got["speed_dev"] == pytest.approx(0.1)
    if mu_choice == "low":
        assert any(vtypes[t.id]["decel"] < t.decel_mps2 for t in s.vehicle_types)

    if s.demand:
        assert result.departed > 0
        types = result.types
        assert set(types) <= {t.id for t in s.vehicle_types}
        if len(s.vehicle_types) > 1:
            # SUMO's default seed is fixed, so this is deterministic: both types appear.
            assert set(types) == {t.id for t in s.vehicle_types}
    else:
        assert result.departed == 0


@pytest.mark.sumo
def test_flows_written_sorted_by_begin(tmp_path: Path) -> None:
    from sumo_nets import network_path

    path = _case(
        tmp_path,
        tables="""
        [[demand]]
        route = ["main"]
        vehicles_per_hour = 500.0
        begin_s = 5.0
        end_s = 20.0

        [[demand]]
        route = ["main"]
        vehicles_per_hour = 500.0
        begin_s = 2.0
        end_s = 30.0
        depart_lane = "2"
        depart_speed = "20.5"
        """,
    )
    s = load_scenario(path)
    rou = write_route_file(s, tmp_path / "r.rou.xml", mu=0.8)
    import xml.etree.ElementTree as ET

    flows = ET.parse(rou).getroot().findall("flow")
    assert [f.get("id") for f in flows] == ["f0", "f2", "f1"]
    assert [float(f.get("begin", "nan")) for f in flows] == [0.0, 2.0, 5.0]
    assert flows[1].get("departLane") == "2" and flows[1].get("departSpeed") == "20.5"
    log = tmp_path / "sumo.log"
    result = _run_sumo(network_path(s.network), rou, log)
    assert log.read_text(encoding="utf-8").strip() == ""
    assert result.departed > 0


# --------------------------------------------------------------------------- bad inputs


def test_minimal_case_is_valid(tmp_path: Path) -> None:
    s = load_scenario(_case(tmp_path))
    assert s.name == "tiny" and s.vehicle_types[0].id == "car"


def test_unknown_network_refused(tmp_path: Path) -> None:
    _refused(_case(tmp_path, network="autobahn"), "network", "motorway3")


@pytest.mark.parametrize(
    ("table", "value", "path", "accepted"),
    [
        ("defaults", "penetration_rate = 1.5", "defaults.penetration_rate", "[0, 1]"),
        ("defaults", "mu = 0.0", "defaults.mu", "(0, 1.2]"),
        ("defaults", "mu = 3.0", "defaults.mu", "(0, 1.2]"),
        ("hazard", "decel_mps2 = 15.0", "hazard.decel_mps2", "(0, 12]"),
        ("hazard", "rate_per_veh_h = -1.0", "hazard.rate_per_veh_h", "[0, 1000]"),
    ],
)
def test_out_of_range_refused(
    tmp_path: Path, table: str, value: str, path: str, accepted: str
) -> None:
    _refused(_case(tmp_path, tables=f"[{table}]\n{value}\n"), path, accepted)


@pytest.mark.parametrize(
    ("value", "fragments"),
    [
        # 2 pi 3 / (10 * 0.5) = 3.8: the path would turn the vehicle 75 degrees off the road.
        ("lateral_amplitude_m = 3.0\nlateral_period_s = 0.5\nonset_speed_min_mps = 10.0",
         ("hazard", "lateral_amplitude_m", "75.1 degrees", "more than 17.2",
          "lateral_amplitude_m must be in [0, 0.046]")),
        # 0.1 rad of heading, but 1.585 * 0.3 * (2 pi / 0.5)^2 = 75 m/s^2 sideways.
        ("lateral_amplitude_m = 0.3\nlateral_period_s = 0.5\nonset_speed_min_mps = 20.0",
         ("hazard", "lateral_amplitude_m", "75.1 m/s^2", "more than 11.76",
          "lateral_amplitude_m must be in [0, 0.046]")),
        ("lateral_amplitude_m = 0.5\nonset_speed_min_mps = 0.0",
         ("hazard", "lateral_amplitude_m > 0", "onset_speed_min_mps", "> 0 m/s")),
    ],
)  # fmt: skip
def test_a_weave_no_car_can_drive_is_refused(tmp_path: Path, value, fragments) -> None:
    _refused(_case(tmp_path, tables=f"[hazard]\n{value}\n"), *fragments)


def test_a_drivable_weave_is_accepted(tmp_path: Path) -> None:
    # 2 pi 1 / (15 * 4) = 0.105: 6 degrees.
    s = load_scenario(_case(tmp_path, tables="[hazard]\nlateral_amplitude_m = 1.0\n"))
    assert s.hazard.lateral_amplitude_m == 1.0


def test_a_pair_study_weave_is_checked_at_its_speed_and_random_periods() -> None:
    ds2 = load_scenario("paper-ds2").model_dump()
    fast = ds2["pair_study"]["patterns"][0]
    fast.update(lateral_amplitude_m=3.0, speed_mps=10.0)  # 2 pi 3 / (10 * 0.7 * 3): 42 deg
    with pytest.raises(ScenarioError, match=r"2.1 s period.*pattern mu0.6.*0.7.*41.9 degrees"):
        parse_scenario(ds2)
    ds2["pair_study"]["random_lateral_patterns"] = 0  # 2 pi 3 / (10 * 3): 32 degrees
    with pytest.raises(ScenarioError, match=r"3 s period.*pattern mu0.6.*32.1 degrees"):
        parse_scenario(ds2)


def test_negative_duration_refused(tmp_path: Path) -> None:
    _refused(_case(tmp_path, duration="-5.0"), "duration_s", "(0, 86400]")


def test_string_for_number_refused(tmp_path: Path) -> None:
    _refused(_case(tmp_path, duration='"600"'), "duration_s", "valid number")


def test_shares_not_summing_to_one_refused(tmp_path: Path) -> None:
    tables = """
    [[vehicle_types]]
    id = "car"
    share = 0.7

    [[vehicle_types]]
    id = "van"
    share = 0.2
    """
    _refused(_case(tmp_path, tables=tables), "vehicle_types", "sum to 1", "0.9")


def test_unknown_edge_refused(tmp_path: Path) -> None:
    _refused(_case(tmp_path, route='["main", "nowhere"]'), "demand[0].route", "'nowhere'")


def test_disconnected_route_refused(tmp_path: Path) -> None:
    path = _case(tmp_path, network="motorway2_onramp", route='["mw_in", "mw_out"]')
    _refused(path, "demand[0].route", "'mw_out' does not follow 'mw_in'")


@pytest.mark.parametrize(
    ("lane", "fragment"), [("3", "lanes 0..2"), ("left", "non-negative integer lane index")]
)
def test_depart_lane_checked(tmp_path: Path, lane: str, fragment: str) -> None:
    tables = f"""
    [[demand]]
    route = ["main"]
    vehicles_per_hour = 1.0
    depart_lane = "{lane}"
    """
    _refused(_case(tmp_path, tables=tables), "demand[1].depart_lane", fragment)


def test_depart_speed_checked(tmp_path: Path) -> None:
    tables = """
    [[demand]]
    route = ["main"]
    vehicles_per_hour = 1.0
    depart_speed = "-3"
    """
    _refused(_case(tmp_path, tables=tables), "demand[1].depart_speed", "non-negative speed")


def test_unknown_driver_key_refused(tmp_path: Path) -> None:
    message = _refused(
        _case(tmp_path, tables="[drivers]\nreaction_time_mean_s = 1.0\n"),
        "drivers",
        "reaction_time_mean_s",
    )
    assert "reaction_time_median_s" in message  # the known keys are listed


def test_driver_override_out_of_range_refused(tmp_path: Path) -> None:
    tables = """
    [drivers]
    reaction_time_median_s = 9.0
    evasion_probability = 0.5
    """
    message = _refused(
        _case(tmp_path, tables=tables), "drivers.reaction_time_median_s: 9.0 refused"
    )
    assert "drivers.evasion_probability" not in message  # the valid override is not blamed


def test_malformed_toml_names_line(tmp_path: Path) -> None:
    path = _write(tmp_path, 'name = "x"\ndescription = "d"\nduration_s = = 5\n')
    _refused(path, "line 3", "TOML")


def test_unknown_scenario_name_lists_builtins() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario("no-such-scenario")
    for name in BUILTINS:
        assert name in str(info.value)


def test_missing_file_refused(tmp_path: Path) -> None:
    _refused(tmp_path / "absent.toml", "cannot read")


def test_extra_key_refused(tmp_path: Path) -> None:
    _refused(_case(tmp_path, top="colour = 'red'"), "colour", "Extra inputs")
    _refused(_case(tmp_path, tables="[hazard]\nrate = 1.0\n"), "hazard.rate", "Extra inputs")


def test_demand_needed_without_pair_study(tmp_path: Path) -> None:
    path = _write(
        tmp_path, 'name = "x"\ndescription = "d"\nnetwork = "motorway3"\nduration_s = 10.0\n'
    )
    _refused(path, "demand", "pair_study")


def test_multiline_description_refused(tmp_path: Path) -> None:
    text = BASE_TOML.format(
        network="motorway3", duration="60.0", route='["main"]', top="", tables=""
    )
    text = text.replace('"A tiny test scenario"', '"""two\nlines"""')
    _refused(_write(tmp_path, text), "description", "single")


def test_cross_field_times_checked(tmp_path: Path) -> None:
    _refused(_case(tmp_path, top="warmup_s = 60.0"), "warmup_s", "less than duration_s")
    _refused(
        _case(tmp_path, tables="[hazard]\ntimes_s = [10.0, 61.0]\n"), "hazard.times_s[1]", "61"
    )


def test_builtin_name_must_match_file(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import service.scenario as module

    folder = tmp_path / "builtin"
    folder.mkdir()
    (folder / "other.toml").write_text(
        BASE_TOML.format(network="motorway3", duration="60.0", route='["main"]', top="", tables=""),
        encoding="utf-8",
    )
    monkeypatch.setattr(module, "BUILTIN_DIR", folder)
    with pytest.raises(ScenarioError, match="must equal the file name"):
        load_scenario("other")


@pytest.mark.parametrize("mu", [0.0, -0.1, 1.5, 3.0, float("nan")])
def test_write_route_file_refuses_bad_mu(mu: float, tmp_path: Path) -> None:
    s = load_scenario("motorway-hazards")
    target = tmp_path / "r.rou.xml"
    with pytest.raises(ScenarioError, match=r"mu: .*\(0, 1\.2\]"):
        write_route_file(s, target, mu=mu)
    assert not target.exists()  # nothing written, so nothing could be started


# --------------------------------------------------------------------------- overrides


def test_with_overrides_replaces_and_validates() -> None:
    s = load_scenario("motorway-hazards")
    t = with_overrides(s, duration_s=120.0, hazard_rate_per_veh_h=1.5, step_length_s=0.05)
    assert (t.duration_s, t.hazard.rate_per_veh_h, t.step_length_s) == (120.0, 1.5, 0.05)
    assert t.vehicle_types == s.vehicle_types and t.demand == s.demand
    assert s.duration_s == 600.0  # the original is unchanged
    assert with_overrides(s) == s

    with pytest.raises(ScenarioError, match="duration_s"):
        with_overrides(s, duration_s=-1.0)
    with pytest.raises(ScenarioError, match="warmup_s"):
        with_overrides(s, duration_s=30.0)  # warm-up of 60 s no longer fits
    with pytest.raises(ScenarioError, match=r"hazard\.rate_per_veh_h"):
        with_overrides(s, hazard_rate_per_veh_h=-0.1)
    with pytest.raises(ScenarioError, match="step_length_s"):
        with_overrides(s, step_length_s=5.0)
    with pytest.raises(ScenarioError, match=r"pair_study\.drivers"):
        with_overrides(s, drivers=10)


def test_with_overrides_drivers_of_pair_study() -> None:
    s = load_scenario("paper-ds1")
    t = with_overrides(s, drivers=4)
    assert t.pair_study is not None and t.pair_study.drivers == 4
    with pytest.raises(ScenarioError, match=r"pair_study\.drivers"):
        with_overrides(s, drivers=0)
    with pytest.raises(ScenarioError, match=r"pair_study\.hazard_at_s"):
        with_overrides(s, duration_s=4.0)  # the hazard at 5 s would never happen


def test_models_are_frozen() -> None:
    s = load_scenario("paper-ds1")
    with pytest.raises(ValueError):
        s.duration_s = 1.0


def test_a_step_length_sumo_cannot_step_is_refused(tmp_path: Path) -> None:
    # SUMO's clock counts milliseconds: 12.5 ms would be stepped as 13 ms while the vehicle
    # models integrated 12.5 ms, ~4 % apart.
    _refused(_case(tmp_path, top="step_length_s = 0.0125"), "step_length_s", "milliseconds")
    s = load_scenario(_case(tmp_path, top="step_length_s = 0.025"))
    assert s.step_length_s == 0.025


def test_a_pair_study_needs_the_edge_it_inserts_on() -> None:
    data = load_scenario("paper-ds1").model_dump()
    data["network"] = "arterial"
    with pytest.raises(ScenarioError, match="no edge 'main'"):
        parse_scenario(data, source="test")
    data = load_scenario("paper-ds1").model_dump()
    data["pair_study"]["lane_index"] = 3
    with pytest.raises(ScenarioError, match=r"pair_study\.lane_index: 3 .*lanes 0\.\.2"):
        parse_scenario(data, source="test")
