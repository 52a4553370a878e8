"""Declarative traffic scenarios: TOML files validated into frozen pydantic models.

A scenario names a SUMO network (``sumo_nets``), the traffic on it (vehicle types and flows),
the random hazards (hard-braking events) injected during a run, overrides of the human driver
population (`assist.driver.DriverPopulation`), optionally a *pair study* (the report's
driving-simulator studies: independent leader/ego pairs), and the run defaults (penetration
rate of the assist, road friction mu, assist variant, seed).

Built-in scenarios live in ``sumo_nets/scenarios/<name>.toml``::

    from service.scenario import load_scenario, write_route_file

    s = load_scenario("motorway-hazards")          # or a path to any .toml file
    write_route_file(s, Path("out/run.rou.xml"), mu=s.defaults.mu)

Every problem is reported as a `ScenarioError` (a `ValueError`) whose message names the file,
the field path (``hazard.decel_mps2``, ``demand[0].route``) and, for numbers, the accepted
range. Values are validated strictly: a TOML string is not accepted where a number is expected.

Units are SI throughout (m, s, m/s, m/s^2); g = 9.8 m/s^2.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import re
import tomllib
import types
import typing
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal

import annotated_types
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

if TYPE_CHECKING:
    from assist.driver import DriverPopulation

__all__ = [
    "BUILTIN_DIR",
    "Defaults",
    "Flow",
    "HazardModel",
    "NetworkName",
    "PairPattern",
    "PairStudy",
    "Scenario",
    "ScenarioError",
    "Variant",
    "VehicleType",
    "builtin_names",
    "list_scenarios",
    "load_scenario",
    "parse_scenario",
    "with_overrides",
    "write_route_file",
]

G_MPS2 = 9.8
"""Gravitational acceleration [m/s^2] (same value as ``assist.constants.G_MPS2``)."""

MU_MAX = 1.2
"""Largest accepted road friction coefficient [-]; the accepted range of mu is (0, MU_MAX]."""

BUILTIN_DIR: Path = Path(__file__).resolve().parent.parent / "sumo_nets" / "scenarios"
"""Folder of the built-in scenario files (``<name>.toml``)."""

Variant = Literal["off", "auto", "guided"]
"""Assist variant: none, automatic brake-and-steer avoidance, haptic guidance."""

NetworkName = Literal["motorway3", "motorway2_onramp", "arterial"]
"""Networks of ``sumo_nets``."""

_SLUG = re.compile(r"^[a-z0-9][a-z0-9-]{0,63}$")
_DEPART_LANE_WORDS = ("random", "best", "free", "allowed")
_DEPART_SPEED_WORDS = ("max", "desired", "avg", "random")
_MIX_ID = "mix"
"""Id of the vTypeDistribution written when a scenario has more than one vehicle type."""
_SHARE_TOLERANCE = 1e-6


MAX_WEAVE_HEADING_RAD = 0.3
"""Largest heading [rad] (~17 degrees) a weaving hazard vehicle's path may ask for: its
front follows a sine of amplitude A and wavelength v T (speed times period), whose slope
reaches 2 pi A / (v T); beyond this a car at that speed could not follow it."""
RANDOM_LATERAL_AMPLITUDE_FACTORS = (0.5, 1.0)
RANDOM_LATERAL_PERIOD_FACTORS = (0.7, 1.3)
"""A pair study's random lateral patterns scale the pattern's amplitude and period by factors
drawn uniformly from these ranges (`TrafficRun._insert_pairs`)."""
MAX_WEAVE_LATERAL_ACCEL_MPS2 = 1.2 * G_MPS2
"""Largest lateral acceleration [m/s^2] the path may ask for at its onset speed: 1.2 g, the
grip of the best road fleetsafe models (mu <= 1.2)."""
_WEAVE_CURVATURE_FACTOR = 1.5854
"""Peak curvature of the ramped-in path (`TrafficRun._script_hazard_lateral`) over the plain
sine's A k^2."""


def _check_weave(amp_m: float, period_s: float, speed_mps: float, what: str) -> None:
    """Refuse a weave (amplitude, period at ``speed_mps``) whose path turns the vehicle more
    than `MAX_WEAVE_HEADING_RAD` off the road's direction, or asks for more lateral
    acceleration than `MAX_WEAVE_LATERAL_ACCEL_MPS2`. ``what`` says where speed and period
    come from, for the message."""
    if amp_m <= 0.0:
        return
    if speed_mps <= 0.0:
        raise ValueError(f"lateral_amplitude_m > 0 needs a speed to weave at: {what} > 0 m/s")
    omega = 2.0 * math.pi / period_s  # [rad/s] at the onset speed
    heading = math.atan(amp_m * omega / speed_mps)
    accel = _WEAVE_CURVATURE_FACTOR * amp_m * omega * omega  # v^2 k^2 A: v cancels [m/s^2]
    most_heading = math.tan(MAX_WEAVE_HEADING_RAD) * speed_mps / omega
    most_accel = MAX_WEAVE_LATERAL_ACCEL_MPS2 / (_WEAVE_CURVATURE_FACTOR * omega * omega)
    most = math.floor(min(most_heading, most_accel) * 1000.0) / 1000.0
    where = f"a weave of {amp_m:g} m with a {period_s:g} s period at {speed_mps:g} m/s ({what})"
    if heading > MAX_WEAVE_HEADING_RAD:
        raise ValueError(
            f"lateral_amplitude_m: {where} turns the vehicle {math.degrees(heading):.1f} "
            f"degrees off the road, more than {math.degrees(MAX_WEAVE_HEADING_RAD):.1f}; "
            f"lateral_amplitude_m must be in [0, {most:g}] there, or lateral_period_s longer"
        )
    if accel > MAX_WEAVE_LATERAL_ACCEL_MPS2:
        raise ValueError(
            f"lateral_amplitude_m: {where} asks for {accel:.1f} m/s^2 of lateral acceleration, "
            f"more than {MAX_WEAVE_LATERAL_ACCEL_MPS2:.2f} (1.2 g, the best grip modelled); "
            f"lateral_amplitude_m must be in [0, {most:g}] there, or lateral_period_s longer"
        )


class ScenarioError(ValueError):
    """An invalid or unreadable scenario; the message names the file and the field path."""


class _Frozen(BaseModel):
    """Base of all scenario models: immutable, no unknown keys, strict types, finite numbers."""

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True, allow_inf_nan=False)


class VehicleType(_Frozen):
    """A SUMO vehicle type (Krauss car-following) and its share of the generated traffic."""

    id: Annotated[str, Field(pattern=r"^[A-Za-z0-9_]+$")]
    share: Annotated[float, Field(gt=0.0, le=1.0)]
    """Share of this type in every flow [-]; the shares of all types sum to 1."""
    length_m: Annotated[float, Field(ge=2.0, le=20.0)] = 4.5
    width_m: Annotated[float, Field(ge=1.0, le=3.0)] = 1.8
    accel_mps2: Annotated[float, Field(gt=0.0, le=6.0)] = 2.6
    decel_mps2: Annotated[float, Field(gt=0.0, le=12.0)] = 4.5
    """Comfortable deceleration of SUMO's car-following [m/s^2] (limited to mu g at run time)."""
    emergency_decel_mps2: Annotated[float, Field(gt=0.0, le=12.0)] = 9.0
    """Largest deceleration SUMO may use [m/s^2] (limited to mu g at run time)."""
    max_speed_mps: Annotated[float, Field(gt=0.0, le=70.0)] = 36.0
    tau_s: Annotated[float, Field(ge=0.3, le=3.0)] = 1.2
    """Desired time headway of the car-following model [s]."""
    sigma: Annotated[float, Field(ge=0.0, le=1.0)] = 0.5
    """Krauss driver imperfection [-]."""
    speed_factor: Annotated[float, Field(gt=0.5, le=1.5)] = 1.0
    """Mean of the per-vehicle speed factor (standard deviation 0.1) [-]."""

    @model_validator(mode="after")
    def _emergency_not_below_comfort(self) -> VehicleType:
        if self.emergency_decel_mps2 < self.decel_mps2:
            raise ValueError(
                f"emergency_decel_mps2 ({self.emergency_decel_mps2:g}) must be at least "
                f"decel_mps2 ({self.decel_mps2:g})"
            )
        return self


class Flow(_Frozen):
    """A SUMO flow: vehicles inserted at a constant rate on one route."""

    route: Annotated[list[str], Field(min_length=1)]
    """Edge ids in driving order; every edge exists in the network and follows the previous."""
    vehicles_per_hour: Annotated[float, Field(gt=0.0, le=20000.0)]
    """Total insertion rate over all lanes [veh/h]."""
    depart_lane: str = "best"
    """"random" | "best" | "free" | "allowed" | a lane index of the first edge, as text."""
    depart_speed: str = "desired"
    """"max" | "desired" | "avg" | "random" | a non-negative speed [m/s], as text."""
    begin_s: Annotated[float, Field(ge=0.0)] = 0.0
    end_s: Annotated[float, Field(gt=0.0)] | None = None
    """End of the flow [s]; None: the scenario duration."""

    @field_validator("depart_lane")
    @classmethod
    def _check_depart_lane(cls, value: str) -> str:
        if value in _DEPART_LANE_WORDS or re.fullmatch(r"[0-9]+", value):
            return value
        raise ValueError(
            f"{value!r} is not one of {', '.join(_DEPART_LANE_WORDS)} "
            "or a non-negative integer lane index"
        )

    @field_validator("depart_speed")
    @classmethod
    def _check_depart_speed(cls, value: str) -> str:
        if value in _DEPART_SPEED_WORDS:
            return value
        try:
            speed = float(value)
        except ValueError:
            speed = math.nan
        if math.isfinite(speed) and speed >= 0.0 and value.strip() == value:
            return value
        raise ValueError(
            f"{value!r} is not one of {', '.join(_DEPART_SPEED_WORDS)} "
            "or a non-negative speed in m/s"
        )


class PairPattern(_Frozen):
    """One leader braking pattern of a pair study."""

    name: Annotated[str, Field(min_length=1, max_length=64)]
    speed_mps: Annotated[float, Field(gt=0.0, le=50.0)]
    """Speed of leader and ego before the hazard [m/s]."""
    decel_mps2: Annotated[float, Field(gt=0.0, le=12.0)]
    """Leader braking level [m/s^2]."""
    lateral_amplitude_m: Annotated[float, Field(ge=0.0, le=3.0)] = 0.0
    """Amplitude of the leader's sideways motion while braking [m] (study 2): its front
    follows a road-fixed sine path from the brake onset on, the amplitude ramped in over the
    first half wavelength (see `TrafficRun._script_hazard_lateral`)."""
    lateral_period_s: Annotated[float, Field(ge=0.5, le=20.0)] = 4.0
    """Period of that motion at the speed the braking starts from [s] (the path's wavelength
    is that speed times the period: a braking leader weaves ever more slowly)."""
    mu: Annotated[float, Field(gt=0.0, le=1.2)] | None = None
    """Road friction this pattern belongs to (study 2 runs each pattern on its own road);
    None: the run's mu."""


class PairStudy(_Frozen):
    """The report's driving-simulator studies: independent (leader, ego) pairs, one per driver."""

    time_headway_s: Annotated[float, Field(gt=0.0, le=10.0)]
    """Time headway of the ego behind its leader when the hazard starts [s]."""
    patterns: Annotated[list[PairPattern], Field(min_length=1)]
    drivers: Annotated[int, Field(ge=1, le=1000)] = 24
    lane_index: Annotated[int, Field(ge=0)] = 1
    """Lane of the pairs (motorway3: 1 = centre lane); must exist in the network."""
    pair_spacing_m: Annotated[float, Field(gt=50.0, le=2000.0)] = 400.0
    """Distance between consecutive pairs, large enough that they never interact [m]."""
    hazard_at_s: Annotated[float, Field(ge=0.5, le=600.0)] = 5.0
    """Time at which the leaders start braking [s]; before the scenario's end."""
    random_lateral_patterns: Annotated[int, Field(ge=0, le=20)] = 0
    """Study 2: number of random leader steering patterns (0: none)."""
    sequential_trials: bool = True
    """The patterns are successive trials of the same drivers, in order (study 1): a later
    pattern meets drivers who expect the hazard (see DriverPopulation.practice_factor_per_trial).
    False: every pattern is a first encounter."""

    @model_validator(mode="after")
    def _unique_pattern_names(self) -> PairStudy:
        names = [p.name for p in self.patterns]
        duplicates = sorted({n for n in names if names.count(n) > 1})
        if duplicates:
            raise ValueError(f"pattern names must be unique; repeated: {', '.join(duplicates)}")
        return self

    @model_validator(mode="after")
    def _drivable_weaves(self) -> PairStudy:
        # Random lateral patterns draw periods down to a factor of the pattern's.
        shortest = RANDOM_LATERAL_PERIOD_FACTORS[0] if self.random_lateral_patterns > 0 else 1.0
        for p in self.patterns:
            what = f"pattern {p.name}: its speed_mps"
            if shortest < 1.0:
                what += (
                    f", its lateral_period_s {p.lateral_period_s:g} s times {shortest:g}, the "
                    "shortest random_lateral_patterns draw"
                )
            _check_weave(p.lateral_amplitude_m, shortest * p.lateral_period_s, p.speed_mps, what)
        return self


class HazardModel(_Frozen):
    """Random hard-braking events injected into the traffic."""

    rate_per_veh_h: Annotated[float, Field(ge=0.0, le=1000.0)] = 0.0
    """Poisson rate of random events per vehicle-hour on the road [1/(veh h)]."""
    times_s: list[Annotated[float, Field(ge=0.0)]] = []
    """Additional events at set times [s] (each before the scenario's end)."""
    decel_mps2: Annotated[float, Field(gt=0.0, le=12.0)] = 6.0
    """Mean braking level of the hazard vehicle [m/s^2] (limited by mu g at run time)."""
    decel_sd_mps2: Annotated[float, Field(ge=0.0, le=5.0)] = 1.0
    onset_speed_min_mps: Annotated[float, Field(ge=0.0, le=70.0)] = 15.0
    """Only vehicles at least this fast become hazard vehicles [m/s]."""
    duration_s: Annotated[float, Field(gt=0.0, le=60.0)] = 3.0
    """How long the hazard vehicle brakes [s] (it may stop earlier)."""
    lateral_amplitude_m: Annotated[float, Field(ge=0.0, le=3.0)] = 0.0
    """Amplitude of the hazard vehicle's sideways motion while braking [m] (as
    `PairPattern.lateral_amplitude_m`)."""
    lateral_period_s: Annotated[float, Field(ge=0.5, le=20.0)] = 4.0
    """Its period at the speed the braking starts from [s]."""
    responders: Annotated[int, Field(ge=1, le=10)] = 3
    """Followers behind the hazard vehicle driven by the human driver model."""
    max_follower_gap_m: Annotated[float, Field(gt=0.0, le=500.0)] = 80.0
    """Followers farther back than this do not respond [m]."""
    timeout_s: Annotated[float, Field(gt=0.0, le=300.0)] = 20.0
    """An event ends at the latest this long after it starts [s]."""
    min_separation_m: Annotated[float, Field(ge=0.0, le=5000.0)] = 300.0
    """No new event starts this close to an active one [m]."""
    min_room_ahead_m: Annotated[float, Field(ge=0.0, le=5000.0)] = 300.0
    """A vehicle becomes a hazard vehicle only with at least this much of its route ahead of
    its front [m]: closer to where it leaves the network, its event would run off the road's
    end (its vehicles "left") before it plays out, and count as a hazard without its
    outcome. 0: anywhere."""

    @model_validator(mode="after")
    def _drivable_weave(self) -> HazardModel:
        # Hazard vehicles are at least onset_speed_min_mps fast when they start braking.
        what = "onset_speed_min_mps: the slowest hazard vehicle"
        _check_weave(self.lateral_amplitude_m, self.lateral_period_s, self.onset_speed_min_mps,
                     what)  # fmt: skip
        return self


class Defaults(_Frozen):
    """Run settings used when the caller does not choose them."""

    penetration_rate: Annotated[float, Field(ge=0.0, le=1.0)] = 0.0
    """Share of vehicles carrying the assist [-]."""
    mu: Annotated[float, Field(gt=0.0, le=MU_MAX)] = 0.8
    """Road friction coefficient [-]."""
    variant: Variant = "off"
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 1


PAIR_STUDY_EDGE = "main"
"""The edge a pair study inserts its vehicles on and measures the road by (motorway3's)."""


class Scenario(_Frozen):
    """A complete, validated scenario (see the module docstring)."""

    name: Annotated[str, Field(pattern=_SLUG.pattern)]
    description: Annotated[str, Field(min_length=1, max_length=300)]
    """One line."""
    network: NetworkName
    duration_s: Annotated[float, Field(gt=0.0, le=86400.0)]
    """Simulated time [s]."""
    step_length_s: Annotated[float, Field(ge=0.01, le=1.0)] = 0.1
    """SUMO step length [s]: a whole number of milliseconds (SUMO's clock counts them)."""
    warmup_s: Annotated[float, Field(ge=0.0)] = 0.0
    """No random hazards before this time [s]; less than the duration."""
    vehicle_types: Annotated[list[VehicleType], Field(min_length=1)] = [
        VehicleType(id="car", share=1.0)
    ]
    demand: list[Flow] = []
    """Flows; may be empty only for a pair study."""
    hazard: HazardModel = HazardModel()
    drivers: dict[str, float] = {}
    """Overrides of `assist.driver.DriverPopulation` fields."""
    pair_study: PairStudy | None = None
    defaults: Defaults = Defaults()

    @field_validator("description")
    @classmethod
    def _one_line(cls, value: str) -> str:
        if "\n" in value or "\r" in value or not value.strip():
            raise ValueError("must be a single non-empty line")
        return value

    @field_validator("drivers")
    @classmethod
    def _check_drivers(cls, value: dict[str, float]) -> dict[str, float]:
        from assist.driver import DriverPopulation

        known = [f.name for f in dataclasses.fields(DriverPopulation)]
        unknown = sorted(set(value) - set(known))
        if unknown:
            raise ValueError(
                f"unknown DriverPopulation field(s) {', '.join(unknown)}; known: {', '.join(known)}"
            )
        problems = []
        for key, number in value.items():
            try:
                DriverPopulation(**{key: number})
            except (TypeError, ValueError) as exc:
                problems.append(
                    f"drivers.{key}: {number!r} refused by assist.driver.DriverPopulation "
                    f"({exc}; see its __post_init__ for the accepted ranges)"
                )
        if not problems:
            try:
                DriverPopulation(**value)
            except (TypeError, ValueError) as exc:
                problems.append(
                    f"drivers: the combination {value!r} is refused by "
                    f"assist.driver.DriverPopulation ({exc})"
                )
        if problems:
            raise ValueError("; ".join(problems))
        return value

    @model_validator(mode="after")
    def _check_consistency(self) -> Scenario:
        problems = [
            *self._check_times(),
            *self._check_vehicle_types(),
            *self._check_demand(),
            *self._check_pair_study(),
        ]
        if problems:
            raise ValueError("; ".join(problems))
        return self

    def _check_times(self) -> list[str]:
        problems: list[str] = []
        ms = self.step_length_s * 1000.0
        if abs(ms - round(ms)) > 1e-6:
            problems.append(
                f"step_length_s: {self.step_length_s:g} must be a whole number of milliseconds "
                "in [0.01, 1] (SUMO would step it rounded)"
            )
        if self.warmup_s >= self.duration_s:
            problems.append(
                f"warmup_s: {self.warmup_s:g} must be less than duration_s ({self.duration_s:g})"
            )
        for i, t in enumerate(self.hazard.times_s):
            if t >= self.duration_s:
                problems.append(
                    f"hazard.times_s[{i}]: {t:g} must be in [0, duration_s = {self.duration_s:g})"
                )
        for i, flow in enumerate(self.demand):
            end = self.duration_s if flow.end_s is None else flow.end_s
            if flow.end_s is not None and flow.end_s > self.duration_s:
                problems.append(
                    f"demand[{i}].end_s: {flow.end_s:g} must not exceed duration_s "
                    f"({self.duration_s:g})"
                )
            if flow.begin_s >= end:
                problems.append(
                    f"demand[{i}].begin_s: {flow.begin_s:g} must be less than the flow's end "
                    f"({end:g})"
                )
        return problems

    def _check_vehicle_types(self) -> list[str]:
        problems: list[str] = []
        total = math.fsum(t.share for t in self.vehicle_types)
        if abs(total - 1.0) > _SHARE_TOLERANCE:
            problems.append(
                f"vehicle_types: shares must sum to 1 (+-{_SHARE_TOLERANCE:g}), got {total:.9g}"
            )
        ids = [t.id for t in self.vehicle_types]
        duplicates = sorted({i for i in ids if ids.count(i) > 1})
        if duplicates:
            problems.append(f"vehicle_types: ids must be unique; repeated: {', '.join(duplicates)}")
        if len(ids) > 1 and _MIX_ID in ids:
            problems.append(
                f"vehicle_types: id {_MIX_ID!r} is reserved for the type mix of several types"
            )
        return problems

    def _check_demand(self) -> list[str]:
        if not self.demand:
            if self.pair_study is None:
                return ["demand: must not be empty unless pair_study is set"]
            return []
        net = _network_info(self.network)
        problems: list[str] = []
        for i, flow in enumerate(self.demand):
            missing = [e for e in flow.route if e not in net.lanes]
            if missing:
                problems.append(
                    f"demand[{i}].route: edge(s) {', '.join(map(repr, missing))} not in network "
                    f"{self.network} (edges: {', '.join(sorted(net.lanes))})"
                )
                continue
            for a, b in itertools.pairwise(flow.route):
                if b not in net.successors[a]:
                    problems.append(
                        f"demand[{i}].route: edge {b!r} does not follow {a!r} in network "
                        f"{self.network} (successors of {a!r}: "
                        f"{', '.join(sorted(net.successors[a])) or 'none'})"
                    )
            if flow.depart_lane.isdigit():
                lanes = net.lanes[flow.route[0]]
                if int(flow.depart_lane) >= lanes:
                    problems.append(
                        f"demand[{i}].depart_lane: lane {flow.depart_lane} does not exist on "
                        f"edge {flow.route[0]!r} (lanes 0..{lanes - 1})"
                    )
        return problems

    def _check_pair_study(self) -> list[str]:
        study = self.pair_study
        if study is None:
            return []
        problems: list[str] = []
        if study.hazard_at_s >= self.duration_s:
            problems.append(
                f"pair_study.hazard_at_s: {study.hazard_at_s:g} must be less than duration_s "
                f"({self.duration_s:g})"
            )
        edges = _network_info(self.network).lanes
        if PAIR_STUDY_EDGE not in edges:
            problems.append(
                f"pair_study: network {self.network} has no edge {PAIR_STUDY_EDGE!r}, on which "
                "pair studies insert their vehicles (use motorway3)"
            )
            return problems
        lanes = edges[PAIR_STUDY_EDGE]
        if study.lane_index >= lanes:
            problems.append(
                f"pair_study.lane_index: {study.lane_index} does not exist on edge "
                f"{PAIR_STUDY_EDGE!r} of network {self.network} (lanes 0..{lanes - 1})"
            )
        return problems

    def driver_population(self) -> DriverPopulation:
        """The human driver population of this scenario (defaults plus ``drivers`` overrides)."""
        from assist.driver import DriverPopulation

        return DriverPopulation(**self.drivers)


# --------------------------------------------------------------------------- network lookup


@dataclasses.dataclass(frozen=True)
class _NetInfo:
    lanes: dict[str, int]
    """Edge id -> number of lanes (normal edges only)."""
    successors: dict[str, frozenset[str]]
    """Edge id -> ids of the edges reachable through a junction connection."""


@functools.lru_cache(maxsize=8)
def _network_info(network: str) -> _NetInfo:
    """Edges, lane counts and successors of a ``sumo_nets`` network (read once per name)."""
    import sumolib

    from sumo_nets import network_path

    net = sumolib.net.readNet(str(network_path(network)))
    edges = net.getEdges()
    return _NetInfo(
        lanes={e.getID(): e.getLaneNumber() for e in edges},
        successors={e.getID(): frozenset(o.getID() for o in e.getOutgoing()) for e in edges},
    )


# --------------------------------------------------------------------------- error messages


def _unwrap(annotation: Any) -> Any:
    """The model or element type inside Annotated / Optional / list / dict annotations."""
    while True:
        origin = typing.get_origin(annotation)
        args = typing.get_args(annotation)
        if origin is Annotated:
            annotation = args[0]
        elif origin in (typing.Union, types.UnionType):
            rest = [a for a in args if a is not type(None)]
            annotation = rest[0] if len(rest) == 1 else annotation
            if len(rest) != 1:
                return annotation
        elif origin in (list, dict):
            annotation = args[-1]
        else:
            return annotation


def _constraints(metadata: Sequence[Any]) -> str:
    """Interval text such as ``(0, 12]`` for pydantic/annotated-types bounds ('' if none)."""
    low = high = None
    for item in metadata:
        if isinstance(item, annotated_types.Gt):
            low = f"({item.gt:g}"
        elif isinstance(item, annotated_types.Ge):
            low = f"[{item.ge:g}"
        elif isinstance(item, annotated_types.Lt):
            high = f"{item.lt:g})"
        elif isinstance(item, annotated_types.Le):
            high = f"{item.le:g}]"
    if low and high:
        return f"{low}, {high}"
    if low:
        return f"{'>' if low[0] == '(' else '>='} {low[1:]}"
    if high:
        return f"{'<' if high[-1] == ')' else '<='} {high[:-1]}"
    return ""


def _accepted_range(loc: Sequence[int | str]) -> str:
    """The accepted numeric range of the field at *loc* of a Scenario ('' if unknown)."""
    model: Any = Scenario
    metadata: list[Any] = []
    for part in loc:
        if isinstance(part, int):
            continue
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            return ""
        field = model.model_fields.get(part)
        if field is None:
            return ""
        metadata = list(field.metadata)
        annotation = field.annotation
        # Constraints of list elements (list[Annotated[float, Field(ge=0)]]).
        if typing.get_origin(annotation) is list:
            inner = typing.get_args(annotation)[0]
            if typing.get_origin(inner) is Annotated:
                for extra in typing.get_args(inner)[1:]:
                    metadata.extend(getattr(extra, "metadata", [extra]))
        model = _unwrap(annotation)
    return _constraints(metadata)


def _path(loc: Sequence[int | str]) -> str:
    """Field path text: ``demand[0].route``."""
    text = ""
    for part in loc:
        if isinstance(part, int):
            text += f"[{part}]"
        else:
            text += f".{part}" if text else str(part)
    return text


def _format_errors(exc: ValidationError) -> list[str]:
    """One line per pydantic error: field path, message, accepted range and the value given."""
    lines: list[str] = []
    for err in exc.errors(include_url=False):
        loc = tuple(p for p in err["loc"] if isinstance(p, int | str))
        msg = err["msg"].removeprefix("Value error, ")
        path = _path(loc)
        if not path or msg.startswith((f"{path}.", f"{path}[", f"{path}:")):
            # Cross-field checks (and ``drivers``): the message starts with the field paths.
            lines.extend(part.strip() for part in msg.split("; "))
            continue
        line = f"{path}: {msg}"
        accepted = _accepted_range(loc)
        if accepted and err["type"] not in ("extra_forbidden", "missing"):
            line += f" (accepted range {accepted})"
        if err["type"] not in ("missing", "extra_forbidden") and not isinstance(
            err.get("input"), Mapping | list
        ):
            line += f"; got {err.get('input')!r}"
        lines.append(line)
    return lines


# --------------------------------------------------------------------------- loading


def parse_scenario(data: Mapping[str, Any], *, source: str = "<data>") -> Scenario:
    """Validate a mapping (parsed TOML or JSON) into a Scenario.

    Raises:
        ScenarioError: naming *source* and every invalid field path.
    """
    try:
        return Scenario.model_validate(dict(data))
    except ValidationError as exc:
        lines = _format_errors(exc)
        raise ScenarioError(f"{source}: invalid scenario:\n  " + "\n  ".join(lines)) from None


def builtin_names() -> list[str]:
    """Names of the built-in scenarios (the stems of ``sumo_nets/scenarios/*.toml``), sorted."""
    return sorted(p.stem for p in BUILTIN_DIR.glob("*.toml"))


def _resolve(name_or_path: str | Path) -> tuple[Path, bool]:
    """The file of a built-in name or a path, and whether it is a built-in."""
    if isinstance(name_or_path, Path):
        return name_or_path, False
    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text or "\\" in text:
        return Path(text), False
    names = builtin_names()
    if text not in names:
        raise ScenarioError(
            f"unknown scenario {text!r}; built-in scenarios: {', '.join(names)} "
            "(or give the path of a .toml file)"
        )
    return BUILTIN_DIR / f"{text}.toml", True


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a built-in scenario by name, or a scenario file by path, and validate it.

    Raises:
        ScenarioError: unknown name (the message lists the built-ins), unreadable file,
            malformed TOML (with line and column), or invalid content (field paths).
    """
    path, builtin = _resolve(name_or_path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario file: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{path}: not UTF-8 text: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{path}: malformed TOML: {exc}") from None
    scenario = parse_scenario(data, source=str(path))
    if builtin and scenario.name != path.stem:
        raise ScenarioError(
            f"{path}: name: {scenario.name!r} must equal the file name {path.stem!r}"
        )
    return scenario


def list_scenarios() -> list[Scenario]:
    """All built-in scenarios, in the order of `builtin_names`."""
    return [load_scenario(name) for name in builtin_names()]


def with_overrides(
    s: Scenario,
    *,
    duration_s: float | None = None,
    hazard_rate_per_veh_h: float | None = None,
    drivers: int | None = None,
    step_length_s: float | None = None,
    population: Mapping[str, float] | None = None,
) -> Scenario:
    """A validated copy of *s* with the given fields replaced (None: keep).

    ``drivers`` sets ``pair_study.drivers`` (the number of pairs) and needs a pair study.
    ``population`` overrides fields of the driver population (the scenario's ``drivers``
    table of `assist.driver.DriverPopulation` fields), on top of the scenario's own.

    Raises:
        ScenarioError: if the copy is invalid (e.g. a negative duration, or a warm-up that is no
            longer shorter than the duration).
    """
    data = s.model_dump()
    if duration_s is not None:
        data["duration_s"] = duration_s
    if step_length_s is not None:
        data["step_length_s"] = step_length_s
    if hazard_rate_per_veh_h is not None:
        data["hazard"]["rate_per_veh_h"] = hazard_rate_per_veh_h
    if drivers is not None:
        if data["pair_study"] is None:
            raise ScenarioError(
                f"scenario {s.name!r} (overrides): pair_study.drivers: the scenario has no "
                "pair study, so the number of drivers cannot be set"
            )
        data["pair_study"]["drivers"] = drivers
    if population:
        data["drivers"] = {**data["drivers"], **population}
    return parse_scenario(data, source=f"scenario {s.name!r} (overrides)")


# --------------------------------------------------------------------------- SUMO route file


def _num(value: float) -> str:
    """Compact, exact-enough number text for SUMO attributes."""
    return f"{value:.10g}"


def _check_mu(mu: float) -> None:
    if isinstance(mu, bool) or not isinstance(mu, int | float) or not 0.0 < mu <= MU_MAX:
        raise ScenarioError(f"mu: {mu!r} is outside the accepted range (0, {MU_MAX:g}]")


def _vtype_element(t: VehicleType, mu: float, *, probability: float | None) -> ET.Element:
    """``<vType>`` of a vehicle type, decelerations limited to the road's mu g."""
    limit_mps2 = mu * G_MPS2
    decel = min(t.decel_mps2, limit_mps2)
    attrs = {
        "id": t.id,
        "length": _num(t.length_m),
        "width": _num(t.width_m),
        "minGap": "2.5",
        "accel": _num(t.accel_mps2),
        "decel": _num(decel),
        "emergencyDecel": _num(min(t.emergency_decel_mps2, limit_mps2)),
        "apparentDecel": _num(decel),
        "maxSpeed": _num(t.max_speed_mps),
        "tau": _num(t.tau_s),
        "sigma": _num(t.sigma),
        "speedFactor": _num(t.speed_factor),
        "speedDev": "0.1",
        "carFollowModel": "Krauss",
    }
    if probability is not None:
        attrs["probability"] = _num(probability)
    return ET.Element("vType", attrs)


def write_route_file(s: Scenario, path: Path, *, mu: float) -> Path:
    """Write the SUMO route file of *s* for road friction *mu* and return its path.

    The file holds one ``<vType>`` per vehicle type (comfortable, apparent and emergency
    deceleration limited to mu g), wrapped in a ``<vTypeDistribution id="mix">`` with each
    type's share as ``probability`` when there are several types, and one ``<flow>`` per demand
    entry (id ``f<index in demand>``, type ``mix`` or the single type's id), sorted by begin
    time. A pair study without demand gets only the vehicle types; the run engine inserts the
    pairs through libsumo.

    Raises:
        ScenarioError: if *mu* is outside (0, 1.2] (nothing is written).
    """
    _check_mu(mu)
    root = ET.Element("routes")
    root.append(
        ET.Comment(
            f" fleetsafe scenario {s.name}: {s.description} (mu = {_num(mu)}) ".replace("--", "- -")
        )
    )
    if len(s.vehicle_types) == 1:
        root.append(_vtype_element(s.vehicle_types[0], mu, probability=None))
        flow_type = s.vehicle_types[0].id
    else:
        dist = ET.SubElement(root, "vTypeDistribution", {"id": _MIX_ID})
        for t in s.vehicle_types:
            dist.append(_vtype_element(t, mu, probability=t.share))
        flow_type = _MIX_ID
    order = sorted(range(len(s.demand)), key=lambda i: s.demand[i].begin_s)
    for i in order:
        flow = s.demand[i]
        end = s.duration_s if flow.end_s is None else flow.end_s
        element = ET.SubElement(
            root,
            "flow",
            {
                "id": f"f{i}",
                "type": flow_type,
                "begin": _num(flow.begin_s),
                "end": _num(end),
                "vehsPerHour": _num(flow.vehicles_per_hour),
                "departLane": flow.depart_lane,
                "departSpeed": flow.depart_speed,
            },
        )
        ET.SubElement(element, "route", {"edges": " ".join(flow.route)})
    ET.indent(root, space="    ")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(root).write(path, encoding="utf-8", xml_declaration=True)
    return path
