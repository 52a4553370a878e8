"""Traffic runs: SUMO traffic in which equipped vehicles run the assist every step.

One run = one libsumo simulation of a scenario at a penetration rate, road friction mu, assist
variant and seed. SUMO drives every vehicle except those in a *hazard event*:

- the **hazard vehicle** brakes hard (scripted level and duration, optional sideways motion);
- its **responders**, the follower chain behind it in its lane (up to ``hazard.responders``
  within ``hazard.max_follower_gap_m``), are driven by the human driver model of
  `assist.driver`, with SUMO's safety checks lifted (speed mode 0) so they can collide as real
  drivers do. An equipped responder's driver feels the guidance torque (variant ``guided``) and
  the automatic avoidance overrides them when it activates (``auto`` and ``guided``).

Controlled vehicles are integrated by fleetsafe with the bicycle model in a road frame fixed at
the event's start (origin at the hazard vehicle, u along its heading, n to its left) and placed
in SUMO with moveToXY every step; lane assignment follows their lateral position. When the event
ends they are handed back to SUMO.

Every equipped vehicle computes its threat indices every step against its lane leader
(vectorised over all equipped vehicles); SUMO-driven vehicles are collision-free by construction,
so only event participants can be endangered or saved, and only they are actuated.

Collisions are overlaps of the oriented-rectangle footprints of a controlled vehicle and any
other vehicle (partial lateral overlap included), classified rear-end (first contact mostly
front to rear) or side-swipe, and secondary when not between the hazard vehicle and its first
responder. Every contact of a step is recorded (a vehicle in two contacts of one step, in
both), then the collided vehicles are removed; the run goes on.
"""

from __future__ import annotations

import collections
import math
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from assist.avoidance import ActivationIndex, AvoidanceParams, Side, lane_hold_brake
from assist.constants import G_MPS2
from assist.driver import (
    DriverPopulation,
    DriverState,
    DriverTraits,
    driver_state_init,
    driver_step,
    sample_drivers,
    steering_interaction,
)
from assist.friction import utilisation, workload
from assist.guidance import (
    CooperationState,
    GuidanceParams,
    conflict_gain,
    cooperation_state,
    guidance_active,
    guidance_torque,
)
from assist.threat import ThreatParams, capped, ttc
from assist.vehicle import (
    BicycleState,
    VehicleParams,
    front_lateral_velocity,
    front_position,
    rear_lateral_velocity,
    steer_for_lateral_accel,
    steering_wheel_gain,
)
from service.assist_values import TRAFFIC_LATERAL_MARGIN_M as TRAFFIC_LATERAL_MARGIN_M
from service.compiled import (  # assist's functions, compiled: the same values to the bit
    avoidance_step,
    bicycle_step,
    bicycle_step_rows,
    compute_threat,
    contact_candidates,
    contact_time,
    control_commands,
    control_measures,
    control_params,
    dca,
    footprints_overlap,
    hazard_paths,
    lane_pair_threat,
    monitor_indices,
    path_and_sides,
    world_placement,
)
from service.event_geometry import PathAndSides, leader_geometry, sides_blocked
from service.native_read import ALL_ACCEL, NO_ACCEL, PAIRS_ACCEL
from service.scenario import (
    PAIR_STUDY_EDGE,
    RANDOM_LATERAL_AMPLITUDE_FACTORS,
    RANDOM_LATERAL_PERIOD_FACTORS,
    PairPattern,
    Scenario,
    write_route_file,
)
from service.sumo_adapter import LeaderPairs, SumoSim, VehicleArrays
from service.telemetry import (
    BOOL_FIELDS,
    BOOL_ROW,
    FLOAT_FIELDS,
    FLOAT_ROW,
    PublishPolicy,
    StepColumns,
)

ROLE_HAZARD = 0
ROLE_RESPONDER = 1
_SIDE_NONE = int(Side.NONE)
_CONFLICT = int(CooperationState.CONFLICT)
"""Plain ints of the enums compared with arrays every control step (numpy compares an enum
member through a slow path)."""
_THREAT_ROWS = np.array(
    [FLOAT_ROW[f] for f in ("dca", "odca", "pdca", "laca_right", "laca_left", "ttc_s", "gap_m")]
)
"""Rows of `StepColumns.floats` a monitored vehicle's threat indices and gap fill
(`_publish`)."""
CONTROL_FIELDS = (
    "dca", "odca", "pdca", "laca_right", "laca_left", "ttc_s", "gap_m", "utilisation",
    "guidance_torque_nm",
)  # fmt: skip
"""The float fields an event vehicle's control step gives its telemetry (`_control_report`'s
``floats``, rows in this order)."""
_CONTROL_ROWS = np.array([FLOAT_ROW[f] for f in CONTROL_FIELDS])
_NO_ROWS = np.zeros(0, dtype=np.int64)
_NO_VALUES = np.zeros(0)
"""No monitored row, and their (no) ODCA / TTC values, for `PublishPolicy.select_rows`."""
STOPPED_MPS = 0.1
"""Speed below which a vehicle counts as stopped [m/s]."""
READ_ALL_ACCEL_FROM = 0.5
"""From this penetration rate on, every vehicle's acceleration is read with the step (one C++
loop with speed and position, ~60-130 ns a vehicle in a run); below it, with any equipped
vehicle, only those of the monitored pairs' members (the equipped vehicles with a leader and
their leaders: ~20 % of the vehicles at 10 % penetration, ~45 % at 25 %), in the same C++ call
where it reads the lanes' order (with fewer vehicles than twice the lanes it does not, and
every acceleration is read on first use), and the others' on first use by row. The values
are the same."""
MONITOR_BATCH_ROWS = 2048
"""Monitoring (ODCA and TTC of every equipped vehicle) is computed over several steps at once,
up to this many (ego, leader) rows: numpy's per-call cost dominates at a few hundred rows, and
the run's statistics (a maximum and a histogram) do not depend on the grouping."""


@dataclass(frozen=True)
class RunConfig:
    """Everything that defines one run (deterministic: same config, same result)."""

    scenario: Scenario
    penetration_rate: float
    mu: float
    variant: str
    seed: int
    pattern: PairPattern | None = None
    """For pair studies: the leader braking pattern of this run."""
    gui: bool = False
    traci: bool = False
    """Drive SUMO through the TraCI client instead of libsumo (always so with the GUI)."""
    threat: ThreatParams = field(
        default_factory=lambda: ThreatParams(lateral_margin_m=TRAFFIC_LATERAL_MARGIN_M)
    )
    avoidance: AvoidanceParams = field(default_factory=AvoidanceParams.experiments)
    guidance: GuidanceParams = field(default_factory=GuidanceParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    auto_avoidance: bool = True
    """Whether equipped vehicles of the auto and guided variants run the automatic avoidance law
    (False: guidance only; a deliberately degraded assist for regression checks)."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.penetration_rate <= 1.0:
            raise ValueError(f"penetration_rate must be in [0, 1], got {self.penetration_rate}")
        if not 0.0 < self.mu <= 1.2:
            raise ValueError(f"mu must be in (0, 1.2], got {self.mu}")
        if self.variant not in ("off", "auto", "guided"):
            raise ValueError(f"variant must be one of off, auto, guided; got {self.variant!r}")
        if (
            isinstance(self.seed, bool)
            or not isinstance(self.seed, int | np.integer)
            or not 0 <= self.seed <= 2**31 - 1
        ):
            raise ValueError(f"seed must be an integer in [0, 2147483647], got {self.seed!r}")
        study = self.scenario.pair_study
        if study is not None and self.pattern is None:
            raise ValueError("a pair-study scenario needs a pattern")
        if study is None and self.pattern is not None:
            raise ValueError(
                f"pattern: scenario {self.scenario.name} is not a pair study; give no pattern"
            )
        if study is not None and self.pattern not in study.patterns:
            names = ", ".join(p.name for p in study.patterns)
            raise ValueError(
                f"pattern: {self.pattern.name!r} is not one of scenario "
                f"{self.scenario.name}'s patterns ({names})"
            )


@dataclass
class RunResult:
    """Summary, per-responder event rows, collision rows and SUMO's own collision reports."""

    summary: dict[str, Any]
    events: pd.DataFrame
    collisions: pd.DataFrame
    sumo_collisions: pd.DataFrame


class _Table:
    """Struct-of-arrays of the controlled vehicles (few: event participants only)."""

    def __init__(self) -> None:
        self.cols: dict[str, np.ndarray] = {}
        self.vid: list[str] = []

    def __len__(self) -> int:
        return len(self.vid)

    def append(self, vids: list[str], cols: dict[str, np.ndarray]) -> None:
        if not self.cols:
            self.cols = {k: np.asarray(v).copy() for k, v in cols.items()}
        else:
            for k in self.cols:
                self.cols[k] = np.concatenate([self.cols[k], np.asarray(cols[k])])
        self.vid.extend(vids)

    def keep(self, mask: np.ndarray) -> None:
        self.cols = {k: v[mask] for k, v in self.cols.items()}
        self.vid = [v for v, m in zip(self.vid, mask, strict=True) if m]

    def __getitem__(self, key: str) -> np.ndarray:
        return self.cols[key]

    def __setitem__(self, key: str, value: np.ndarray) -> None:
        # Stored as it is: the compiled control step updates some columns in place
        # (`control_measures`), so no two columns may share one array.
        self.cols[key] = np.asarray(value)

    def bicycle(self) -> BicycleState:
        return BicycleState(*(self.cols["b_" + f] for f in BicycleState._fields))

    def set_bicycle(self, st: BicycleState) -> None:
        for f, v in zip(BicycleState._fields, st, strict=True):
            self.cols["b_" + f] = v

    def traits(self) -> DriverTraits:
        return DriverTraits(*(self.cols["t_" + f] for f in DriverTraits._fields))

    def driver_state(self) -> DriverState:
        return DriverState(*(self.cols["d_" + f] for f in DriverState._fields))

    def set_driver_state(self, st: DriverState) -> None:
        for f, v in zip(DriverState._fields, st, strict=True):
            self.cols["d_" + f] = v


@dataclass
class _Event:
    event_id: int
    t_start_s: float
    hazard_vid: str
    responders: list[str]
    pattern: str
    collisions: int = 0


def monitor_odca_ttc(
    gap_m: np.ndarray,
    vf_mps: np.ndarray,
    vp_mps: np.ndarray,
    af_mps2: np.ndarray,
    ap_mps2: np.ndarray,
    params: ThreatParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ODCA, TTC and contact time [m/s^2, s, s] of same-lane pairs (no lateral offset or
    motion): the first part of `compute_threat`, the same operations on the same values."""
    xr = -gap_m
    t_c = contact_time(-xr, vf_mps, af_mps2, vp_mps, ap_mps2)
    odca = dca(
        xr, vf_mps, vp_mps, af_mps2, ap_mps2,
        delay_s=params.delay_brake_s, cap_mps2=params.cap_mps2, contact_time_s=t_c,
    )  # fmt: skip
    return odca, ttc(xr, vf_mps, vp_mps), t_c


class _Monitored:
    """This step's monitored pairs: rows ``sel`` of the step's arrays and their leaders
    ``ld``, the inputs of the indices and ODCA / TTC (the rest is computed for published rows
    only)."""

    def __init__(self, sel: np.ndarray, ld: np.ndarray, inputs: tuple[np.ndarray, ...]) -> None:
        self.sel, self.ld, self.inputs = sel, ld, inputs
        self.odca: np.ndarray | None = None
        self.ttc: np.ndarray | None = None


def _ramp(q: np.ndarray, scale: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ramp 10 q^3 - 15 q^4 + 6 q^5 from 0 (q <= 0) to 1 (q >= 1) of x = q * scale, and its
    first two derivatives in x (both 0 at either end)."""
    q = np.clip(q, 0.0, 1.0)
    g = q * q * q * (10.0 + q * (6.0 * q - 15.0))
    g1 = 30.0 * q * q * (1.0 - q) * (1.0 - q) / scale
    g2 = 60.0 * q * (1.0 - q) * (1.0 - 2.0 * q) / (scale * scale)
    return g, g1, g2


class TrafficRun:
    """One run; call `run()` once. ``telemetry`` (service.telemetry.RunTelemetry or
    NullTelemetry, or None) receives per-step vehicle samples and run events; the run calls its
    ``wants_step`` once per step and ``needs_threat`` on the steps it publishes, and picks the
    rows through its ``policy``'s `PublishPolicy.select_rows` where that can, else its
    ``select``)."""

    def __init__(self, cfg: RunConfig, telemetry: Any = None) -> None:
        self.cfg = cfg
        self.tel = telemetry
        self._mon: _Monitored | None = None
        self._pending: list[tuple[np.ndarray, ...]] = []
        self._pending_rows = 0
        self._eq_slot = np.zeros(1024, dtype=np.bool_)
        """Equipped flag by the adapter's vehicle slot (per-step lookups without a dict)."""
        self._last_ctl: dict[str, Any] | None = None
        s = cfg.scenario
        self.dt = s.step_length_s
        self.pop: DriverPopulation = s.driver_population()
        ss = np.random.SeedSequence(cfg.seed)
        streams = ss.spawn(4)
        self.rng_equip = np.random.default_rng(streams[0])
        self.rng_hazard = np.random.default_rng(streams[1])
        self.rng_driver = np.random.default_rng(streams[2])
        self.rng_pattern = np.random.default_rng(streams[3])
        self.equipped: dict[str, bool] = {}
        self.ctl = _Table()
        self.events: list[_Event] = []
        self.rows: list[dict[str, Any]] = []
        self.collisions: list[dict[str, Any]] = []
        self.ctl_head = 0
        self.window_steps = max(1, round(cfg.guidance.window_s / self.dt))
        self._ctl_params = control_params(
            mu=cfg.mu, acting=cfg.variant in ("auto", "guided") and cfg.auto_avoidance,
            guided=cfg.variant == "guided", threat=cfg.threat, avoidance=cfg.avoidance,
            guidance=cfg.guidance, vehicle=cfg.vehicle, population=self.pop, dt_s=self.dt,
        )  # fmt: skip
        """The scalars of the compiled control step (`service.compiled.control_params`)."""
        self.stats = {
            "vehicle_km": 0.0,
            "odca_max_mps2": 0.0,
            "laca_max_mps2": 0.0,
        }
        self.ttc_hist = np.zeros(201, dtype=np.int64)  # 0.05 s bins over [0, 10) s, + overflow
        self.step_count = 0
        self._removed_now: set[str] = set()
        """Vehicles taken off the road this step (collided): still rows of its arrays, never
        a hazard vehicle or a responder."""
        self._no_rows: StepColumns | None = None
        """The columns of a published step without a vehicle (shared: nothing changes them)."""
        self._av_lead: dict[str, str | None] = {}
        """Controlled vehicle -> the obstacle its automatic intervention is against (latched
        at the intervention's start; see `_latched_obstacles`)."""
        self._ctl_lanes: tuple[VehicleArrays, np.ndarray, list[tuple[str, int, int]]] | None = None
        """The controlled vehicles' (edge, lane index, lane count), as `_free_sides` found them
        for these arrays and rows (`_place` of the same step takes them)."""
        # The step of each scheduled hazard: the first whose time (k dt, SUMO's clock after
        # step k) is at or past it; a time of 0 is the first step's.
        self._scheduled: collections.Counter[int] = collections.Counter(
            max(1, math.ceil(ts / self.dt - 1e-9)) for ts in s.hazard.times_s
        )
        self.wall_s = 0.0
        self.sumo_collisions: list[dict[str, Any]] = []
        ps = s.pair_study
        # Position of this run's pattern in its study's trial order (expectancy).
        self.trial = (
            ps.patterns.index(cfg.pattern)
            if ps is not None and ps.sequential_trials and cfg.pattern
            else 0
        )

    # ------------------------------------------------------------------ run
    def run(self) -> RunResult:
        cfg, s = self.cfg, self.cfg.scenario

        t0 = time.perf_counter()
        ps = s.pair_study
        if ps is None:
            batches = [(0, 0)]
        else:
            per = max(1, int((self._road_length_m() - 300.0) // ps.pair_spacing_m))
            batches = [(b, min(per, ps.drivers - b)) for b in range(0, ps.drivers, per)]
        with tempfile.TemporaryDirectory(prefix="fleetsafe-run-") as tmp:
            routes = write_route_file(s, Path(tmp) / "routes.rou.xml", mu=cfg.mu)
            for first, count in batches:
                self._simulate(routes, first, count)
        self.wall_s = time.perf_counter() - t0
        result = self._result()
        if self.tel is not None:
            self.tel.event("run_end", {"summary": result.summary})
        return result

    def _road_length_m(self) -> float:
        import sumolib

        from sumo_nets import network_path

        net = sumolib.net.readNet(str(network_path(self.cfg.scenario.network)))
        return float(net.getEdge(PAIR_STUDY_EDGE).getLength())

    def _simulate(self, routes: Path, first_pair: int, n_pairs: int) -> None:
        """One SUMO simulation: the whole run, or one batch of a pair study."""
        from sumo_nets import network_path

        s = self.cfg.scenario
        sim = SumoSim(
            net_file=network_path(s.network),
            route_file=routes,
            step_length_s=self.dt,
            seed=self.cfg.seed,
            end_s=s.duration_s,
            gui=self.cfg.gui,
            traci=self.cfg.traci,
        )
        try:
            self.sim = sim
            p = self.cfg.penetration_rate
            sim.read_accel = (
                ALL_ACCEL if p >= READ_ALL_ACCEL_FROM else PAIRS_ACCEL if p > 0.0 else NO_ACCEL
            )
            if s.pair_study is not None:
                self._insert_pairs(first_pair, n_pairs)
            n_steps = round(s.duration_s / self.dt)
            monitored = self.cfg.penetration_rate > 0.0
            for _ in range(n_steps):
                sim.step()
                self._assign_equipment()
                # The monitored pairs come with the read where it can (equipped, by slot).
                self._step(sim.read(self._eq_slot if monitored else None))
                self.step_count += 1
                if s.pair_study is not None and not self.events_active():
                    break
            self._flush_monitor()
            self._end_all_events()
            # Consume pending moveToXY commands: libsumo keeps them across simulations.
            sim.step()
        finally:
            sim.close()
        self.sumo_collisions.extend(sim.sumo_collisions)

    def events_active(self) -> bool:
        return len(self.ctl) > 0

    # ------------------------------------------------------------------ one step
    def _step(self, arr: VehicleArrays) -> None:
        t = self.sim.time_s
        if self._removed_now:
            self._removed_now = set()
        self.stats["vehicle_km"] += float(arr.speed_mps.sum()) * self.dt / 1000.0
        order, leader = self._lane_leaders(arr)
        self._monitor(arr, leader)
        # Row of each vehicle in this step's arrays (built once; only event steps need it).
        index: dict[str, int] | None = None
        if len(self.ctl):
            index = dict(zip(arr.ids, range(arr.n), strict=True))
            off = self._drop_missing(arr, index)
            if len(self.ctl):
                self._collisions(arr, index, t, off)
            self._end_events(t)
        self._start_random_hazards(arr, order, leader, t)
        self._last_ctl = None
        if len(self.ctl):
            if index is None:
                index = dict(zip(arr.ids, range(arr.n), strict=True))
            self._control(arr, index, t)
        if self.tel is not None and self.tel.wants_step(self.step_count, bool(len(self.ctl))):
            self._publish(arr, t, index)
        self._mon = None

    def _assign_equipment(self) -> None:
        """Equip each newly departed vehicle with probability = penetration rate (seeded)."""
        new = [vid for vid in self.sim.departed if vid not in self.equipped]
        if new:
            draws = self.rng_equip.random(len(new)) < self.cfg.penetration_rate
            self.equipped.update(zip(new, draws.tolist(), strict=True))
            slots = np.array([self.sim.slot(v) for v in new], dtype=np.int64)
            if slots.max() >= self._eq_slot.size:
                grown = np.zeros(max(2 * self._eq_slot.size, int(slots.max()) + 1), np.bool_)
                grown[: self._eq_slot.size] = self._eq_slot
                self._eq_slot = grown
            self._eq_slot[slots] = draws

    def _equipped_rows(self, arr: VehicleArrays) -> np.ndarray:
        """Equipped flag of every vehicle of the step's arrays."""
        return self._eq_slot[arr.slot]

    @staticmethod
    def _lane_leaders(arr: VehicleArrays) -> tuple[np.ndarray, np.ndarray]:
        """Sorted order by (lane, position) and each vehicle's same-lane leader index (-1)."""
        n = arr.n
        if n == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        if arr.lane_order is not None:  # SUMO's lane lists, checked to be in this order
            return arr.lane_order
        code = arr.lane_code
        order = np.lexsort((arr.lane_pos_m, code))
        leader = np.full(n, -1, dtype=np.int64)
        same = code[order[1:]] == code[order[:-1]]
        leader[order[:-1][same]] = order[1:][same]
        return order, leader

    def _monitor(self, arr: VehicleArrays, leader: np.ndarray) -> None:
        """Threat indices of every equipped vehicle against its lane leader (statistics).

        The pairs are queued and ODCA / TTC computed for several steps at once (see
        `MONITOR_BATCH_ROWS`); a step that publishes telemetry computes its own at once."""
        if arr.n == 0 or self.cfg.penetration_rate == 0.0:
            return
        pairs = arr.leader_pairs  # read with the step (C++), else the same in numpy
        if pairs is None:
            pairs = self._leader_pairs(arr, leader)
        sel, ld = pairs.follower, pairs.leader
        k = sel.size
        if k == 0:
            return
        inputs = pairs[2:]  # gap, the two speeds and the two accelerations
        self._pending.append(inputs)
        self._pending_rows += k
        tel = self.tel
        if tel is not None and tel.needs_threat(self.step_count):
            mon = self._mon = _Monitored(sel, ld, inputs)
            odca, ttc_s, _ = self._flush_monitor()
            mon.odca, mon.ttc = odca[-k:], ttc_s[-k:]
        elif self._pending_rows >= MONITOR_BATCH_ROWS:
            self._flush_monitor()

    def _leader_pairs(self, arr: VehicleArrays, leader: np.ndarray) -> LeaderPairs:
        """The equipped vehicles with a lane leader and their pairs' values, in numpy: what
        `SumoSim.read` gives as `VehicleArrays.leader_pairs` where its C++ reader can."""
        sel = np.flatnonzero(self._equipped_rows(arr) & (leader >= 0))
        ld = leader[sel]
        gap = arr.lane_pos_m[ld] - arr.length_m[ld] - arr.lane_pos_m[sel]
        acc = arr.accel_at(np.concatenate([sel, ld]))
        k = sel.size
        return LeaderPairs(sel, ld, gap, arr.speed_mps[sel], arr.speed_mps[ld], acc[:k], acc[k:])

    def _flush_monitor(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """ODCA, TTC and contact time of the queued pairs; ODCA and TTC folded into the run's
        statistics (`monitor_odca_ttc`: the values `compute_threat` gives, without the indices
        the statistics do not use)."""
        if not self._pending:
            return np.zeros(0), np.zeros(0), np.zeros(0)
        parts = self._pending
        if len(parts) == 1:
            gap, vf, vp, af, ap = parts[0]
        else:
            gap, vf, vp, af, ap = (np.concatenate(c) for c in zip(*parts, strict=True))
        self._pending = []
        self._pending_rows = 0
        odca, ttc_s, t_c, top = monitor_indices(
            gap, vf, vp, af, ap, self.cfg.threat, self.ttc_hist
        )  # compiled: monitor_odca_ttc and the statistics below in one pass
        if top is not None:  # some gap > 0: ODCA's maximum over those
            self.stats["odca_max_mps2"] = max(self.stats["odca_max_mps2"], top)
        return odca, ttc_s, t_c

    def _publish(self, arr: VehicleArrays, t: float, index: dict[str, int] | None) -> None:
        """Telemetry of the vehicles the policy selects: SUMO state, monitoring indices (all
        of them computed here, for the selected rows only), event control."""
        n = arr.n
        tel = self.tel
        mon = self._mon
        c = self._last_ctl
        ctl_k: list[int] = []  # entries of `_last_ctl` whose vehicle is a row of this step
        ctl_i: list[int] = []  # ... and those rows
        if c is not None and index is not None:
            get = index.get
            for k, vid in enumerate(c["vid"]):
                i = get(vid, -1)
                if i >= 0:
                    ctl_k.append(k)
                    ctl_i.append(i)
        monitored = mon is not None and mon.odca is not None and mon.ttc is not None
        pol = getattr(tel, "policy", None)
        rows: np.ndarray | None = None
        if isinstance(pol, PublishPolicy):  # from the monitored rows alone, where it can
            picks = (_NO_ROWS, _NO_VALUES, _NO_VALUES)
            if monitored:
                assert mon is not None and mon.odca is not None and mon.ttc is not None
                picks = (mon.sel, mon.odca, mon.ttc)
            rows = pol.select_rows(self.step_count, *picks, ctl_i)
        if rows is None:
            odca = np.full(n, np.nan)
            ttc_all = np.full(n, np.nan)
            if monitored:
                assert mon is not None
                odca[mon.sel] = mon.odca
                ttc_all[mon.sel] = mon.ttc
            intervening = np.zeros(n, np.bool_)
            intervening[ctl_i] = True
            rows = tel.select(self.step_count, self._equipped_rows(arr), odca, ttc_all, intervening)
        m = rows.size
        if m == 0:  # no vehicle to publish: the k-th step's empty batch (a heartbeat), if one
            if self._no_rows is None:
                self._no_rows = StepColumns(
                    np.empty((len(FLOAT_FIELDS), 0)),
                    np.empty((len(BOOL_FIELDS), 0), dtype=np.bool_),
                    {"vehicle": [], "lane": [], "leader": [], "cooperation_state":
                     np.zeros(0, np.int8), "mode": []},
                )  # fmt: skip
            tel.step(t, self.step_count, self._no_rows, n_vehicles=n, selected=True, hold=True,
                     present=arr.ids)  # fmt: skip
            return
        x, y = arr.xy_at(rows)
        accel = arr.accel_at(rows)
        ids = arr.ids
        fl = np.full((len(FLOAT_FIELDS), m), np.nan)  # FLOAT_FIELDS' order (see StepColumns)
        fl[FLOAT_ROW["x_m"]] = x
        fl[FLOAT_ROW["y_m"]] = y
        fl[FLOAT_ROW["speed_mps"]] = arr.speed_mps[rows]
        fl[FLOAT_ROW["accel_mps2"]] = accel
        fl[FLOAT_ROW["utilisation"]] = np.abs(accel) / (self.cfg.mu * G_MPS2)
        fl[FLOAT_ROW["guidance_torque_nm"]] = 0.0
        flags = np.empty((len(BOOL_FIELDS), m), dtype=np.bool_)
        flags[BOOL_ROW["equipped"]] = self._eq_slot[arr.slot[rows]]
        leader: list[str | None] = [None] * m
        coop = np.zeros(m, np.int8)
        mode = ["manual"] * m
        flags[BOOL_ROW["intervening"]] = False  # and True for the control's rows, below
        if monitored:
            at = np.full(n, -1, dtype=np.int64)
            at[mon.sel] = np.arange(mon.sel.size)
            pos = at[rows]
            out = (pos >= 0).nonzero()[0]  # published rows that are monitored
            if out.size:
                j = pos[out]
                gap, vf, vp, af, ap = (a[j] for a in mon.inputs)
                # Every index of the published pairs (compiled: ODCA and TTC are the
                # monitoring's values, the rest computed for these rows only).
                # Rows DCA (= ODCA), PDCA, LACA right, LACA left, TTC, THW.
                tv = lane_pair_threat(
                    gap, vf, vp, af, ap, arr.width_m[mon.sel[j]], arr.width_m[mon.ld[j]],
                    self.cfg.threat,
                )  # fmt: skip
                fl[_THREAT_ROWS[:, None], out] = (tv[0], tv[0], tv[1], tv[2], tv[3], tv[4], gap)
                for r, i in zip(out.tolist(), mon.ld[j].tolist(), strict=True):
                    leader[r] = ids[i]
        if ctl_i:
            assert c is not None
            # Row of each present control entry among the published rows (the policies
            # publish every vehicle in an intervention; one left out gets no values).
            at_i = np.array(ctl_i, dtype=np.int64)
            r_of = np.minimum(np.searchsorted(rows, at_i), m - 1)
            if not np.array_equal(rows[r_of], at_i):
                kept = rows[r_of] == at_i
                r_of = r_of[kept]
                ctl_k = [k for k, ok in zip(ctl_k, kept.tolist(), strict=True) if ok]
            fl[_CONTROL_ROWS[:, None], r_of] = c["floats"][:, ctl_k]
            flags[BOOL_ROW["intervening"], r_of] = True
            coop[r_of] = c["cooperation_state"][ctl_k]
            c_mode, c_leader = c["mode"], c["leader"]
            for k, r in zip(ctl_k, r_of.tolist(), strict=True):
                mode[r] = c_mode[k]
                leader[r] = c_leader[k]
        v = StepColumns(
            fl,
            flags,
            {
                "vehicle": [ids[i] for i in rows.tolist()],
                "lane": arr.lane_ids_at(rows),
                "leader": leader,
                "cooperation_state": coop,
                "mode": mode,
            },
        )
        tel.step(t, self.step_count, v, n_vehicles=n, selected=True, hold=True, present=arr.ids)

    def _event(self, kind: str, payload: dict[str, Any]) -> None:
        if self.tel is not None:
            self.tel.event(kind, {"time_s": self.sim.time_s, **payload})

    # ------------------------------------------------------------------ hazards
    def _start_random_hazards(
        self, arr: VehicleArrays, order: np.ndarray, leader: np.ndarray, t: float
    ) -> None:
        hz = self.cfg.scenario.hazard
        due = self._scheduled.get(round(t / self.dt), 0) if self._scheduled else 0
        n_random = 0
        if hz.rate_per_veh_h > 0.0 and t >= self.cfg.scenario.warmup_s and arr.n:
            n_random = int(self.rng_hazard.poisson(hz.rate_per_veh_h * arr.n * self.dt / 3600.0))
        for _ in range(due + n_random):
            self._start_event(arr, order, leader, t)

    def _start_event(
        self, arr: VehicleArrays, order: np.ndarray, leader: np.ndarray, t: float
    ) -> None:
        hz = self.cfg.scenario.hazard
        n = arr.n
        follower = np.full(n, -1, dtype=np.int64)
        has = leader >= 0
        follower[leader[has]] = np.flatnonzero(has)
        ctl = self._ctl_set() | self._removed_now  # neither may be a hazard or a responder
        controlled = np.fromiter(map(ctl.__contains__, arr.ids), np.bool_, count=n)
        internal = arr.internal
        f_ok = follower >= 0
        gap = np.full(n, np.inf)
        fi = follower[f_ok]
        gap[f_ok] = arr.lane_pos_m[f_ok] - arr.length_m[f_ok] - arr.lane_pos_m[fi]
        eligible = (
            (arr.speed_mps >= hz.onset_speed_min_mps)
            & ~controlled
            & ~internal
            & ~arr.on_no_lane_at(slice(None))  # e.g. one dropped this step (and its follower)
            & (gap <= hz.max_follower_gap_m)
        )
        if len(self.ctl):
            hx = self.ctl["o_x"]
            hy = self.ctl["o_y"]
            d = np.hypot(arr.x_m[:, None] - hx[None, :], arr.y_m[:, None] - hy[None, :])
            eligible &= d.min(axis=1) > hz.min_separation_m
        if hz.min_room_ahead_m > 0.0:  # an event needs the road ahead to play out on
            rows = np.flatnonzero(eligible)
            rest = self.sim.route_rest_m(arr, rows, hz.min_room_ahead_m)
            eligible[rows[rest < hz.min_room_ahead_m]] = False
        cand = np.flatnonzero(eligible)
        if cand.size == 0:
            return
        h = int(self.rng_hazard.choice(cand))
        chain: list[int] = []
        j = h
        while len(chain) < hz.responders:
            f = int(follower[j])
            if f < 0 or controlled[f]:
                break
            g = arr.lane_pos_m[j] - arr.length_m[j] - arr.lane_pos_m[f]
            if g > hz.max_follower_gap_m:
                break
            chain.append(f)
            j = f
        decel = max(0.5, float(self.rng_hazard.normal(hz.decel_mps2, hz.decel_sd_mps2)))
        self._open_event(
            arr,
            h,
            chain,
            t_start=t,
            brake_at=t,
            decel=decel,
            duration=hz.duration_s,
            lat_amp=hz.lateral_amplitude_m,
            lat_period=hz.lateral_period_s,
            pattern="random",
            timeout=hz.timeout_s,
        )

    def _ctl_set(self) -> set[str]:
        return set(self.ctl.vid)

    def _open_event(
        self,
        arr: VehicleArrays,
        h: int,
        chain: list[int],
        *,
        t_start: float,
        brake_at: float,
        decel: float,
        duration: float,
        lat_amp: float,
        lat_period: float,
        pattern: str,
        timeout: float,
        lat_phase_sign: float = 1.0,
        speed_mps: float | None = None,
    ) -> None:
        """Take control of a hazard vehicle and its responders, in a shared road frame."""
        cfg = self.cfg
        members = [h, *chain]
        k = len(members)
        hx, hy = arr.heading()
        ux, uy = float(hx[h]), float(hy[h])
        ox, oy = float(arr.x_m[h]), float(arr.y_m[h])
        idx = np.asarray(members)
        rel_x, rel_y = arr.x_m[idx] - ox, arr.y_m[idx] - oy
        s_front = rel_x * ux + rel_y * uy
        d_front = -rel_x * uy + rel_y * ux
        psi = np.arctan2(-hx[idx] * uy + hy[idx] * ux, hx[idx] * ux + hy[idx] * uy)
        veh = cfg.vehicle
        dcg = veh.cg_to_front_m
        z = np.zeros(k)
        vx0 = arr.speed_mps[idx].copy() if speed_mps is None else np.full(k, speed_mps)
        # Its lateral velocity as it joins [m/s] (vy = r = 0: front and rear alike), so that
        # the first control step's lateral accelerations are its own, not a jump from 0.
        v_lat0 = vx0 * np.sin(psi)
        lane_lo, lane_hi = np.full(k, -np.inf), np.full(k, np.inf)
        # The width of the lane each starts in [m]: lane keeping, evasion and the road's
        # outermost lanes are counted in it (the lanes of an edge share one width here).
        lane_w = np.array([self.sim.lane_width(arr.lane_of(i)) for i in members])
        # Lanes left of the one each starts in (-1: on a junction's internal lane). Where an
        # edge gains or loses lanes, it is on the right (an on-ramp's acceleration lane: the
        # networks' edges are aligned at their left border), so this count names the same
        # lane on the next edge, where the SUMO lane index does not (`_free_sides`).
        rank0 = np.full(k, -1, np.int64)
        for j, i in enumerate(members):
            edge, lane, count = self.sim.lane_facts(arr.ids[i], arr.lane_of(i))
            if edge and not edge.startswith(":"):
                rank0[j] = count - 1 - lane
                lane_lo[j] = -lane * lane_w[j]
                lane_hi[j] = rank0[j] * lane_w[j]
        ev = _Event(
            event_id=len(self.events),
            t_start_s=t_start,
            hazard_vid=arr.ids[h],
            responders=[arr.ids[i] for i in chain],
            pattern=pattern,
        )
        self.events.append(ev)
        traits = sample_drivers(k, self.pop, rng=self.rng_driver, trial=self.trial)
        dstate = driver_state_init(k)
        eq = np.array([self.equipped.get(arr.ids[i], False) for i in members])
        eq[0] = False  # the hazard vehicle's own assist is not what is evaluated
        cols: dict[str, np.ndarray] = {
            "event": np.full(k, ev.event_id),
            "role": np.array([ROLE_HAZARD] + [ROLE_RESPONDER] * (k - 1)),
            "rank": np.arange(k),
            "equipped": eq,
            "o_x": np.full(k, ox),
            "o_y": np.full(k, oy),
            "u_x": np.full(k, ux),
            "u_y": np.full(k, uy),
            "length": arr.length_m[idx],
            "width": arr.width_m[idx],
            "d_start": d_front.copy(),
            "t_start": np.full(k, t_start),
            "timeout": np.full(k, timeout),
            "brake_at": np.full(k, brake_at),
            "decel": np.full(k, decel),
            "duration": np.full(k, duration),
            "lat_amp": np.full(k, lat_amp * lat_phase_sign),
            "lat_period": np.full(k, lat_period),
            "lane_w": lane_w,
            # The road's outermost lane centres from the lane each starts in [m] (in its lane's
            # width; unbounded on a junction's internal lane).
            "lane_lo": lane_lo,
            "lane_hi": lane_hi,
            "rank0": rank0,
            "b_x_cg_m": s_front - dcg * np.cos(psi),
            "b_y_cg_m": d_front - dcg * np.sin(psi),
            "b_psi_rad": psi,
            "b_vx_mps": vx0,
            "b_vy_mps": z.copy(),
            "b_r_radps": z.copy(),
            "b_ax_mps2": z.copy(),
            "b_ay_mps2": z.copy(),
            "av_active": np.zeros(k, np.bool_),
            "av_side": np.zeros(k, np.int8),
            "av_rank": np.full(k, -1, np.int64),  # lanes left of where an intervention started
            "gain": np.ones(k),
            "pw_c": np.zeros((k, self.window_steps)),
            "pw_das": np.zeros((k, self.window_steps)),
            "guid_prev": np.zeros(k, np.bool_),
            "vy_prev": v_lat0.copy(),  # front-end lateral velocity at the last step [m/s]
            "vyr_prev": v_lat0.copy(),  # rear-end lateral velocity at the last step [m/s]
            # A weaving hazard vehicle's path (`_script_hazard_lateral`): its rate of turn
            # [rad/s], its origin along the road [m] and its wavenumber [rad/m].
            "r_path": z.copy(),
            "w_x0": np.full(k, np.nan),
            "w_k": z.copy(),
            "w_out": np.full(k, np.inf),  # where along the path [m] it starts to ramp out
            # measures
            "m_min_gap": np.full(k, np.inf),
            "m_min_ttc": np.full(k, np.inf),
            "m_odca": np.zeros(k),
            "m_pdca": np.zeros(k),
            "m_laca": np.zeros(k),
            "m_util_max": z.copy(),
            "m_util_sum": z.copy(),
            "m_work_max": z.copy(),
            "m_work_sum": z.copy(),
            "m_n": z.copy(),
            "m_decel": z.copy(),
            "m_lat": z.copy(),
            "m_auto": z.copy(),
            "m_guid": z.copy(),
            "m_conflict": z.copy(),
            "m_response_t": np.full(k, np.nan),
            "m_collision": np.zeros(k, np.bool_),
            "m_side": np.zeros(k, np.int8),
            "m_ctype": np.full(k, "", dtype=object),
        }
        for f in DriverTraits._fields:
            cols["t_" + f] = getattr(traits, f)
        for f in DriverState._fields:
            cols["d_" + f] = getattr(dstate, f)
        for vid in (arr.ids[i] for i in members):
            self.sim.take_control(vid)
        self.ctl.append([arr.ids[i] for i in members], cols)
        self._event(
            "hazard_start",
            {"event_id": ev.event_id, "hazard_vehicle": ev.hazard_vid,
             "responders": ev.responders, "pattern": pattern, "decel_mps2": decel},
        )  # fmt: skip

    def _insert_pairs(self, first: int, n: int) -> None:
        """Pair studies: independent (leader, ego) pairs, controlled from the start."""
        ps = self.cfg.scenario.pair_study
        pat = self.cfg.pattern
        assert ps is not None and pat is not None
        vt = self.cfg.scenario.vehicle_types[0]
        ids: list[tuple[str, str]] = []
        for k in range(first, first + n):
            ego_pos = 50.0 + (k - first) * ps.pair_spacing_m
            lead_front = ego_pos + ps.time_headway_s * pat.speed_mps + vt.length_m
            ego, lead = f"ego{k:03d}", f"lead{k:03d}"
            for vid, pos in ((lead, lead_front), (ego, ego_pos)):
                self.sim.add_vehicle(
                    vid,
                    route_edges=[PAIR_STUDY_EDGE],
                    type_id=vt.id,
                    lane=ps.lane_index,
                    pos_m=pos,
                    speed_mps=0.0,  # always insertable; fleetsafe sets the speed at once
                )
            ids.append((lead, ego))
        self.sim.step()
        self._assign_equipment()
        arr = self.sim.read()
        index = dict(zip(arr.ids, range(arr.n), strict=True))
        n_lat = ps.random_lateral_patterns
        for lead, ego in ids:
            amp, period, sign = pat.lateral_amplitude_m, pat.lateral_period_s, 1.0
            name = pat.name
            if n_lat > 0:
                which = int(self.rng_pattern.integers(n_lat))
                rng = np.random.default_rng([self.cfg.seed, which])
                f_amp = float(rng.uniform(*RANDOM_LATERAL_AMPLITUDE_FACTORS))
                amp = pat.lateral_amplitude_m * f_amp
                period = pat.lateral_period_s * float(rng.uniform(*RANDOM_LATERAL_PERIOD_FACTORS))
                sign = float(rng.choice([-1.0, 1.0]))
                name = f"{pat.name}/steer{which + 1}"
            self._open_event(
                arr,
                index[lead],
                [index[ego]],
                t_start=self.sim.time_s,
                brake_at=ps.hazard_at_s,
                decel=pat.decel_mps2,
                duration=1e9,
                lat_amp=amp,
                lat_period=period,
                lat_phase_sign=sign,
                pattern=name,
                timeout=self.cfg.scenario.duration_s,
                speed_mps=pat.speed_mps,
            )
        self._control(arr, index, self.sim.time_s)

    # ------------------------------------------------------------------ control
    compiled_control = True
    """Whether `_control` runs the compiled control step (`service.compiled.control_commands`
    and `control_measures`) or `_control_py`, its numpy definition (the same values to the
    bit; the tests run both)."""

    def _control_geometry(
        self, arr: VehicleArrays, index: dict[str, int]
    ) -> tuple[np.ndarray, BicycleState, np.ndarray, PathAndSides, np.ndarray]:
        """Rows of the controlled vehicles, their model state, front-end lateral positions
        [m], the obstacles ahead and free sides, and the row of each obstacle in the table
        (-1: not controlled)."""
        c = self.ctl
        me = np.array([index[v] for v in c.vid])
        st = c.bicycle()
        xf, yf = front_position(st, self.cfg.vehicle)
        # Obstacle ahead in each controlled vehicle's path, and vehicles beside it.
        hx, hy = arr.heading()
        geo = path_and_sides(
            arr.x_m, arr.y_m, hx, hy, arr.length_m, arr.width_m, arr.speed_mps,
            c["o_x"], c["o_y"], c["u_x"], c["u_y"], xf, yf, c["width"], c["length"],
            c["lane_w"], me,
        )  # fmt: skip
        geo = self._latched_obstacles(arr, index, st, xf, geo, yf, me)
        row_ctl = np.full(arr.n, -1, dtype=np.int64)
        row_ctl[me] = np.arange(len(c))
        return me, st, yf, geo, row_ctl[geo.leader]

    def _latched_obstacles(
        self,
        arr: VehicleArrays,
        index: dict[str, int],
        st: BicycleState,
        xf: np.ndarray,
        geo: PathAndSides,
        yf: np.ndarray,
        me: np.ndarray,
    ) -> PathAndSides:
        """An automatic intervention is against the leader it started on: it ends when the
        ego's front passes that leader's rear (SPEC), or when that vehicle is gone. Once the
        ego is beside it (out of its path), the nearest vehicle in the path is another one,
        possibly hundreds of metres ahead; taken as the leader, it kept the intervention on
        (braking at the friction limit when no side was free) until the ego left the road.
        Rows whose intervention runs get that leader's geometry (as `path_and_sides` computes
        it: rear-bumper centre and velocity in the ego's road frame); the others latch the
        obstacle in their path for an intervention that starts at this step.

        Unless the vehicle in the path is itself a threat: where its activation index (ODCA
        against it, uncapped, its speed and acceleration as the law takes them: a controlled
        vehicle's model values) exceeds the activation level, the intervention latches it
        instead, as one starting at this step would. Held on the first leader, which the ego
        had moved out of the path of, LACA against it was 0 both ways and the law went on
        with neither brake nor steer (and the driver's brake ignored) into the vehicle in
        the path, one braking in its lane, until its front passed the first one's rear.

        The free sides of a row whose leader changes here, or is dropped (gone), are judged
        again against that leader, or none (`service.event_geometry.sides_blocked`); ``yf``
        and ``me`` are the rows' front-end lateral positions [m] and their rows in ``arr``."""
        c = self.ctl
        active = c["av_active"]
        ids = arr.ids
        li = geo.leader.copy()
        for i, (ego, on) in enumerate(zip(c.vid, active.tolist(), strict=True)):
            if not on:
                self._av_lead[ego] = ids[int(li[i])] if geo.has_leader[i] else None
        if not active.any():
            return geo
        lead = [self._av_lead.get(ego) for ego in c.vid]
        row = np.array(
            [index.get(v, -1) if (on and v is not None) else -1
             for v, on in zip(lead, active.tolist(), strict=True)],
            dtype=np.int64,
        )  # fmt: skip
        other = active & (row >= 0) & geo.has_leader & (row != li)
        if other.any():
            j = np.flatnonzero(other)
            threat = self._path_threat(arr, st, geo, j) > (
                self.cfg.avoidance.activation_factor * self.cfg.mu * G_MPS2
            )
            for i in j[threat].tolist():
                self._av_lead[c.vid[i]] = ids[int(li[i])]
                row[i] = li[i]
        swap = active & (row >= 0) & ~(geo.has_leader & (row == li))
        gone = active & (row < 0)
        if not (swap.any() or gone.any()):
            return geo
        has, gap = geo.has_leader.copy(), geo.gap_m.copy()
        d_rear, v_long, v_lat = geo.d_rear_m.copy(), geo.v_long_mps.copy(), geo.v_lat_mps.copy()
        has[gone], gap[gone] = False, np.inf
        hx, hy = arr.heading()
        if swap.any():
            j, r = np.flatnonzero(swap), row[swap]
            li[j], has[j] = r, True
            gap[j], d_rear[j], v_long[j], v_lat[j] = leader_geometry(
                arr.x_m[r], arr.y_m[r], hx[r], hy[r], arr.length_m[r], arr.speed_mps[r],
                c["o_x"][j], c["o_y"][j], c["u_x"][j], c["u_y"][j], xf[j],
            )  # fmt: skip
        # The sides again against the latched leader (or none): it, not the vehicle in the
        # path, is the obstacle LACA is computed against, so it blocks no side and the vehicle
        # in the path may; the stretch checked reaches past its rear.
        j = np.flatnonzero(swap | gone)
        left, right = geo.left_blocked.copy(), geo.right_blocked.copy()
        left[j], right[j] = sides_blocked(
            arr.x_m, arr.y_m, hx, hy, arr.length_m, arr.width_m, c["o_x"][j], c["o_y"][j],
            c["u_x"][j], c["u_y"][j], xf[j], yf[j], c["width"][j], c["length"][j],
            c["lane_w"][j], me[j], li[j], has[j], gap[j],
        )  # fmt: skip
        return geo._replace(
            leader=li, has_leader=has, gap_m=gap, d_rear_m=d_rear, v_long_mps=v_long,
            v_lat_mps=v_lat, left_blocked=left, right_blocked=right,
        )  # fmt: skip

    def _path_threat(
        self, arr: VehicleArrays, st: BicycleState, geo: PathAndSides, j: np.ndarray
    ) -> np.ndarray:
        """ODCA [m/s^2, uncapped] of controlled rows ``j`` against the obstacle in their path,
        the leader's speed and acceleration as `_control_py` takes them (a controlled
        leader's model values, else SUMO's)."""
        c = self.ctl
        li = geo.leader[j]
        vf = st.vx_mps * np.cos(st.psi_rad)
        ctl_row = {v: i for i, v in enumerate(c.vid)}
        lc = np.array([ctl_row.get(arr.ids[int(r)], -1) for r in li], dtype=np.int64)
        ctl = lc >= 0
        vp = np.where(ctl, vf[np.maximum(lc, 0)], geo.v_long_mps[j])
        ap = np.where(ctl, st.ax_mps2[np.maximum(lc, 0)], arr.accel_at(li))
        return dca(
            -geo.gap_m[j], vf[j], vp, st.ax_mps2[j], ap,
            delay_s=self.cfg.threat.delay_brake_s, cap_mps2=math.inf,
        )  # fmt: skip

    def _pseudo_work(
        self, tau_c: np.ndarray, tau: np.ndarray, vlat: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """This step's pseudo-powers into the windows; the windows' pseudo-works (w_c, w_das)."""
        c = self.ctl
        p_c = c["pw_c"].copy()
        p_das = c["pw_das"].copy()
        slot = self.ctl_head % self.window_steps
        p_c[:, slot] = tau_c * vlat
        p_das[:, slot] = tau * vlat
        self.ctl_head += 1
        c["pw_c"], c["pw_das"] = p_c, p_das
        return p_c.sum(axis=1) * self.dt, p_das.sum(axis=1) * self.dt

    def _control(self, arr: VehicleArrays, index: dict[str, int], t: float) -> None:
        """One control step of the event vehicles, compiled (see `_control_py`, the numpy
        definition: the same operations on the same values)."""
        if not self.compiled_control:
            self._control_py(arr, index, t)
            return
        cfg, c, veh, dt = self.cfg, self.ctl, self.cfg.vehicle, self.dt
        me, st, yf, geo, lead_ctl = self._control_geometry(arr, index)
        li, has_leader, gap = geo.leader, geo.has_leader, geo.gap_m
        free_left, free_right = self._free_sides(arr, me, geo)
        par = self._ctl_params
        cc = c.cols
        resp = cc["role"] == ROLE_RESPONDER
        commands = control_commands(
            (
                *st, cc["vy_prev"], cc["length"], cc["r_path"], cc["vyr_prev"], cc["width"],
                resp, cc["equipped"], cc["av_active"], cc["av_side"], cc["gain"], cc["d_start"],
                cc["t_reaction_time_s"], cc["t_haptic_reaction_s"], cc["t_brake_level_mps2"],
                cc["t_evades"], cc["t_evasion_side"], cc["t_evasion_lat_accel_mps2"],
                cc["t_arm_stiffness_nm_per_rad"], cc["d_stimulus_time_s"], cc["d_haptic_time_s"],
                cc["d_ax_mps2"], cc["lane_lo"], cc["lane_hi"], cc["brake_at"], cc["duration"],
                cc["decel"], has_leader, gap,
                geo.d_rear_m, geo.v_long_mps, geo.v_lat_mps, lead_ctl, arr.accel_at(li),
                arr.width_m[li], free_left, free_right, yf, cc["lane_w"],
            ),
            t,
            par,
        )  # fmt: skip
        _, _, dca_v, pdca_v, right, left, ttc_v, tau, tau_c, vlat, stim, felt, ax_d, _ = (
            commands.floats  # rows COMMAND_FLOATS
        )
        g_on, auto, acting, _, started, ended, _ = commands.flags  # rows COMMAND_FLAGS
        new = bicycle_step_rows(commands, st.vx_mps, dt, veh)
        new = self._script_hazard_lateral(new, t + dt, ~resp)
        w_c, w_das = self._pseudo_work(tau_c, tau, vlat)
        c["gain"] = np.where(g_on, conflict_gain(w_c, w_das, cfg.guidance), 1.0)
        # The step's own accelerations (the state after it): the tyre forces it applies.
        u = utilisation(new.ax_mps2, new.ay_mps2, cfg.mu)
        wl = workload(new.ax_mps2, new.ay_mps2)
        measured = ("m_min_gap", "m_min_ttc", "m_odca", "m_pdca", "m_laca", "m_util_max",
                    "m_util_sum", "m_work_max", "m_work_sum", "m_n", "m_decel", "m_lat",
                    "m_auto", "m_side", "m_guid", "m_conflict", "m_response_t", "guid_prev",
                    "vy_prev", "vyr_prev", "av_active", "av_side")  # fmt: skip
        coop, laca_max = control_measures(
            commands,
            (has_leader, gap, resp, new.ax_mps2, new.ay_mps2, u, wl, w_c, w_das),
            t,
            par,
            tuple(cc[name] for name in measured),
        )
        self.stats["laca_max_mps2"] = max(self.stats["laca_max_mps2"], laca_max)
        self._control_report(
            arr, li, has_leader, gap, (dca_v, dca_v.copy(), pdca_v, right, left, ttc_v), u, tau,
            g_on, coop, auto, started & acting, ended & acting, commands.side,
        )  # fmt: skip
        c.set_driver_state(DriverState(stim, felt, ax_d))
        c.set_bicycle(new)
        self._place(arr, me, new)

    def _control_report(
        self,
        arr: VehicleArrays,
        li: np.ndarray,
        has_leader: np.ndarray,
        gap: np.ndarray,
        indices: tuple[np.ndarray, ...],
        u: np.ndarray,
        tau: np.ndarray,
        g_on: np.ndarray,
        coop: np.ndarray,
        auto: np.ndarray,
        started: np.ndarray,
        ended: np.ndarray,
        side: np.ndarray,
    ) -> None:
        """The step's control values for telemetry (`_last_ctl`) and the interventions that
        started or ended (run events); nothing without telemetry."""
        if self.tel is None:
            return
        c = self.ctl
        dca_v, odca, pdca, right, left, ttc_s = indices
        ids = arr.ids
        lead_ids = [ids[j] for j in li.tolist()]
        self._last_ctl = {
            "vid": list(c.vid),
            # `CONTROL_FIELDS`' order
            "floats": np.array((
                dca_v, odca, pdca, right, left,
                np.where(has_leader, ttc_s, np.nan), np.where(has_leader, gap, np.nan),
                u, tau,
            )),
            "cooperation_state": np.where(g_on, coop, 0),
            "mode": ["automatic" if a else "guidance" if g else "manual"
                     for a, g in zip(auto.tolist(), g_on.tolist(), strict=True)],
            "leader": [v if h else None
                       for v, h in zip(lead_ids, has_leader.tolist(), strict=True)],
        }  # fmt: skip
        if started.any():
            for i in np.flatnonzero(started).tolist():
                name = Side(int(side[i])).name.lower()
                self._event(
                    "intervention_start",
                    {"vehicle": c.vid[i], "leader": lead_ids[i], "side": name},
                )
        if ended.any():
            for i in np.flatnonzero(ended).tolist():
                self._event("intervention_end", {"vehicle": c.vid[i]})

    def _control_py(self, arr: VehicleArrays, index: dict[str, int], t: float) -> None:
        """One control step of the event vehicles in numpy: the definition of `_control`."""
        cfg, c, veh, dt = self.cfg, self.ctl, self.cfg.vehicle, self.dt
        k = len(c)
        me, st, yf, geo, lead_ctl = self._control_geometry(arr, index)
        vlat = front_lateral_velocity(st, veh)
        # The leader reference point is its rear-end centre (SPEC): for a controlled leader
        # its model's rear, which lags the front of a weaving or steering vehicle.
        vlat_rear = rear_lateral_velocity(st, veh, c["length"], c["r_path"])
        li, has_leader, gap = geo.leader, geo.has_leader, geo.gap_m
        # Leader quantities (controlled leaders report their model values).
        lc = np.maximum(lead_ctl, 0)
        vf_model = st.vx_mps * np.cos(st.psi_rad)
        vp = np.where(lead_ctl >= 0, vf_model[lc], geo.v_long_mps)
        vpy = np.where(lead_ctl >= 0, vlat_rear[lc], geo.v_lat_mps)
        ap = np.where(lead_ctl >= 0, st.ax_mps2[lc], arr.accel_at(li))
        ay_front = (vlat - c["vy_prev"]) / dt
        ay_rear = (vlat_rear - c["vyr_prev"]) / dt
        apy = np.where(lead_ctl >= 0, ay_rear[lc], 0.0)
        vf = vf_model
        idx = compute_threat(
            np.where(has_leader, -gap, -1e3),
            np.where(has_leader, yf - geo.d_rear_m, 0.0),
            vf,
            np.where(has_leader, vp, vf),
            st.ax_mps2,
            np.where(has_leader, ap, 0.0),
            np.where(has_leader, vlat - vpy, 0.0),
            np.where(has_leader, ay_front - apy, 0.0),
            apy,
            c["width"],
            np.where(has_leader, arr.width_m[li], 1.8),
            cfg.threat.uncapped(),  # the avoidance law's decisions; the rest takes them capped
        )
        raw, idx = idx, capped(idx, cfg.threat.cap_mps2)
        resp = c["role"] == ROLE_RESPONDER
        mu = cfg.mu
        lim = mu * G_MPS2
        # Free space beside the ego: the side's lane exists and no other vehicle is there.
        free_left, free_right = self._free_sides(arr, me, geo)
        # Automatic avoidance.
        acting = resp & c["equipped"] & (cfg.variant in ("auto", "guided")) & cfg.auto_avoidance
        index_v = raw.dca if cfg.avoidance.activation_index is ActivationIndex.DCA else raw.odca
        cmd = avoidance_step(
            active=c["av_active"] & acting,
            side=c["av_side"],
            index_mps2=np.where(acting, index_v, -np.inf),
            laca_right_mps2=raw.laca_right,
            laca_left_mps2=raw.laca_left,
            xr_m=np.where(has_leader, -gap, 1.0),
            mu=mu,
            has_leader=has_leader,
            free_right=free_right,
            free_left=free_left,
            params=cfg.avoidance,
        )
        auto = cmd.active & acting
        # The brake fallback holds the lane (`assist.avoidance.lane_hold_brake`).
        hold = auto & (cmd.side == _SIDE_NONE)
        if hold.any():
            ax_hold, ay_hold = lane_hold_brake(
                yf - c["d_start"], vlat, c["lane_lo"], c["lane_hi"], c["lane_w"], mu
            )
            cmd = cmd._replace(
                ax_cmd_mps2=np.where(hold, ax_hold, cmd.ax_cmd_mps2),
                ay_cmd_mps2=np.where(hold, ay_hold, cmd.ay_cmd_mps2),
            )
        # Haptic guidance (toward the feasible side with the smaller |LACA|).
        guiding = resp & c["equipped"] & (cfg.variant == "guided") & has_leader & ~auto
        g_on = guiding & guidance_active(idx.laca_right, idx.laca_left, idx.pdca, mu, cfg.guidance)
        r_ok = free_right & (np.abs(idx.laca_right) <= np.abs(idx.laca_left))
        target = np.where(r_ok | ~free_left, idx.laca_right, idx.laca_left)
        g_on &= free_left | free_right
        tau = guidance_torque(target, st.vx_mps, g_on, c["gain"], veh, cfg.guidance)
        # Human drivers.
        ttc = idx.ttc
        dstate, dcmd = driver_step(
            c.driver_state(),
            c.traits(),
            t_s=t,
            dt_s=dt,
            leader_accel_mps2=np.where(has_leader, ap, 0.0),
            ttc_s=np.where(has_leader, ttc, np.inf),
            guidance_torque_nm=tau,
            ax_nominal_mps2=0.0,
            lateral_offset_m=yf - c["d_start"],
            lateral_velocity_mps=vlat,
            mu=mu,
            population=self.pop,
            lane_lo_m=c["lane_lo"],
            lane_hi_m=c["lane_hi"],
            lane_width_m=c["lane_w"],
        )
        g_sw = steering_wheel_gain(np.maximum(st.vx_mps, 1.0), veh)
        di = dcmd.ay_intent_mps2 / g_sw
        delta_sw, tau_c = steering_interaction(
            di, tau, c["t_arm_stiffness_nm_per_rad"], self.pop.steering_stiffness_nm_per_rad
        )
        delta_driver = delta_sw / veh.steering_ratio
        # Scripted hazard vehicles.
        braking = (t >= c["brake_at"]) & (t < c["brake_at"] + c["duration"])
        ax_h = np.where(braking, -np.minimum(c["decel"], lim), 0.0)
        delta_h = np.zeros(k)  # the hazard vehicle's lateral path is scripted below
        # Commands.
        ax = np.where(resp, np.where(auto, cmd.ax_cmd_mps2, dcmd.ax_mps2), ax_h)
        ax = np.maximum(ax, -lim)
        delta = np.where(
            resp,
            np.where(auto, steer_for_lateral_accel(st, cmd.ay_cmd_mps2, veh), delta_driver),
            delta_h,
        )
        new = bicycle_step(st, ax, delta, mu, dt, veh)
        new = self._script_hazard_lateral(new, t + dt, ~resp)
        # Pseudo-work and conflict gain.
        w_c, w_das = self._pseudo_work(tau_c, tau, vlat)
        coop = cooperation_state(w_c, w_das, cfg.guidance)
        c["gain"] = np.where(g_on, conflict_gain(w_c, w_das, cfg.guidance), 1.0)
        # Measures (responders), of the step's own accelerations (the state after it: the
        # state before holds the last step's, or the zeros an event starts with).
        u = utilisation(new.ax_mps2, new.ay_mps2, mu)
        wl = workload(new.ax_mps2, new.ay_mps2)
        ahead = has_leader & (gap > 0.0)
        c["m_min_gap"] = np.where(ahead, np.minimum(c["m_min_gap"], gap), c["m_min_gap"])
        c["m_min_ttc"] = np.where(ahead, np.minimum(c["m_min_ttc"], ttc), c["m_min_ttc"])
        c["m_odca"] = np.where(ahead, np.maximum(c["m_odca"], idx.odca), c["m_odca"])
        c["m_pdca"] = np.where(ahead, np.maximum(c["m_pdca"], idx.pdca), c["m_pdca"])
        chosen = np.minimum(np.abs(idx.laca_right), np.abs(idx.laca_left))
        c["m_laca"] = np.where(ahead, np.maximum(c["m_laca"], chosen), c["m_laca"])
        c["m_util_max"] = np.maximum(c["m_util_max"], u)
        c["m_util_sum"] = c["m_util_sum"] + u
        c["m_work_max"] = np.maximum(c["m_work_max"], wl)
        c["m_work_sum"] = c["m_work_sum"] + wl
        c["m_n"] = c["m_n"] + 1.0
        c["m_decel"] = np.maximum(c["m_decel"], -new.ax_mps2)
        c["m_lat"] = np.maximum(c["m_lat"], np.abs(new.ay_mps2))
        c["m_auto"] = c["m_auto"] + (cmd.started & acting)
        first_side = (c["m_side"] == _SIDE_NONE) & auto & (cmd.side != _SIDE_NONE)
        c["m_side"] = np.where(first_side, cmd.side, c["m_side"]).astype(np.int8)
        c["m_guid"] = c["m_guid"] + (g_on & ~c["guid_prev"])
        c["m_conflict"] = c["m_conflict"] + (g_on & (coop == _CONFLICT))
        first = np.isnan(c["m_response_t"]) & dcmd.responding
        c["m_response_t"] = np.where(first, t, c["m_response_t"])
        self.stats["laca_max_mps2"] = max(
            self.stats["laca_max_mps2"], float(np.max(np.where(ahead & resp, chosen, 0.0)))
        )
        self._control_report(
            arr, li, has_leader, gap,
            (idx.dca, idx.odca, idx.pdca, idx.laca_right, idx.laca_left, ttc), u, tau, g_on,
            coop, auto, cmd.started & acting, cmd.ended & acting, cmd.side,
        )  # fmt: skip
        c["guid_prev"] = g_on
        c["vy_prev"] = vlat
        c["vyr_prev"] = vlat_rear
        c["av_active"] = cmd.active & acting
        c["av_side"] = np.where(acting, cmd.side, _SIDE_NONE).astype(np.int8)
        c.set_driver_state(dstate)
        c.set_bicycle(new)
        self._place(arr, me, new)

    def _script_hazard_lateral(
        self, st: BicycleState, t_next: float, hazard: np.ndarray
    ) -> BicycleState:
        """`_script_hazard_lateral_py` compiled (with `compiled_control`): the same values."""
        if not self.compiled_control:
            return self._script_hazard_lateral_py(st, t_next, hazard)
        c = self.ctl
        if not hazard.any():
            c["r_path"] = np.zeros(len(c))
            return st
        path = ("lat_amp", "lat_period", "brake_at", "duration", "d_start", "w_k", "w_x0",
                "w_out")  # fmt: skip
        new, c["r_path"], c["w_k"], c["w_x0"], c["w_out"] = hazard_paths(
            st, hazard, tuple(c[name] for name in path), t_next, self.dt,
            self.cfg.vehicle.cg_to_front_m, STOPPED_MPS,
        )  # fmt: skip
        return new

    def _script_hazard_lateral_py(
        self, st: BicycleState, t_next: float, hazard: np.ndarray
    ) -> BicycleState:
        """Hazard vehicles follow their scripted sideways path exactly (kinematically).

        A hazard vehicle with a lateral amplitude A weaves from its brake onset on: its
        front-end centre follows the road-fixed path d_start + A G(u) sin(k u), u = x - x_b its
        distance along the road since the onset, k = 2 pi / (v_b T) the wavenumber of the
        period T at its speed v_b at the onset, and G an envelope that ramps the amplitude in
        over the first half wavelength and, past the braking's duration, out over the next
        half wavelength (the vehicle drives straight before and after: its heading and its
        rate of turn cannot jump). Its heading is the path's slope, so a braking vehicle
        weaves ever more slowly and stops on its path (a vehicle cannot move sideways at
        standstill; a weave in time turned it across the road as it slowed). The rate of turn
        d psi / dt [rad/s] goes to the ``r_path`` column, from which the rear end's lateral
        velocity follows (`rear_lateral_velocity`); the state keeps vy = r = 0, so that the
        bicycle model's next step moves the front along the heading, and its ``ay`` is the
        front end's lateral acceleration (v^2 times the path's curvature). After the weave it
        holds its lateral position, heading along the road, as a hazard vehicle without a
        lateral amplitude does throughout; once stopped it stays as it is.
        """
        c = self.ctl
        c["r_path"] = np.zeros(len(c))
        if not hazard.any():
            return st
        dcg = self.cfg.vehicle.cg_to_front_m
        xf, yf = front_position(st, self.cfg.vehicle)
        since = t_next - c["brake_at"]
        # Straight hazard vehicles: hold the lateral position, heading along the road.
        psi = np.zeros(len(c))
        d_ref = yf
        ay = np.zeros(len(c))
        weave = hazard & (c["lat_amp"] != 0.0)
        if weave.any():
            vx = st.vx_mps
            # The weave's origin, once: where the front was at the brake onset, and its speed
            # then (the step's acceleration taken back over the time since the onset).
            start = weave & (since > 0.0) & np.isnan(c["w_x0"])
            if start.any():
                # Braking lasted at most the step (an event may open after brake_at).
                t_b = np.minimum(since, self.dt)
                v_b = np.maximum(vx - st.ax_mps2 * t_b, STOPPED_MPS)
                c["w_k"] = np.where(start, 2.0 * math.pi / (v_b * c["lat_period"]), c["w_k"])
                back = 0.5 * (vx + v_b) * t_b + v_b * (since - t_b)
                c["w_x0"] = np.where(start, xf - back, c["w_x0"])
            begun = weave & ~np.isnan(c["w_x0"])
            amp = c["lat_amp"]
            k = np.where(begun, c["w_k"], 1.0)
            u = np.where(begun, xf - c["w_x0"], 0.0)
            # Past the braking's duration the amplitude ramps out over half a wavelength from
            # where the vehicle is then (w_out), so the path ends at d_start along the road.
            over = begun & (since >= c["duration"]) & np.isinf(c["w_out"])
            if over.any():
                c["w_out"] = np.where(over, u, c["w_out"])
            # The amplitude's envelope G = g((u) / u_r) (1 - g((u - w_out) / u_r)), u_r = pi / k
            # half a wavelength, g = 10 q^3 - 15 q^4 + 6 q^5, whose first two derivatives
            # vanish at both ends: the heading and its rate of turn start from 0, join the
            # sine's smoothly and end at 0.
            u_r = math.pi / k
            g_in, g_in1, g_in2 = _ramp(u / u_r, u_r)
            g_out, g_out1, g_out2 = _ramp((u - c["w_out"]) / u_r, u_r)
            env = g_in * (1.0 - g_out)
            env1 = g_in1 * (1.0 - g_out) - g_in * g_out1
            env2 = g_in2 * (1.0 - g_out) - 2.0 * g_in1 * g_out1 - g_in * g_out2
            on = begun & (vx > STOPPED_MPS) & (u < c["w_out"] + u_r)
            sn, cs = np.sin(k * u), np.cos(k * u)
            slope = amp * (env1 * sn + env * k * cs)  # dd / du
            curl = amp * (env2 * sn + 2.0 * env1 * k * cs - env * k * k * sn)  # d slope / du
            psi_path = np.arctan(slope)
            # d psi / dt = (d slope / du) (du / dt) / (1 + slope^2), du / dt = vx cos psi.
            rate = curl * vx * np.cos(psi_path) / (1.0 + slope * slope)
            d_ref = np.where(on, c["d_start"] + amp * env * sn, yf)
            # Stopped: the heading it has (past the weave's end: along the road).
            held = weave & (vx <= STOPPED_MPS)
            psi = np.where(on, psi_path, np.where(held, st.psi_rad, psi))
            ay = np.where(on, vx * rate, ay)
            c["r_path"] = np.where(on, rate, 0.0)
        x_cg = xf - dcg * np.cos(psi)
        y_cg = d_ref - dcg * np.sin(psi)
        return BicycleState(
            np.where(hazard, x_cg, st.x_cg_m),
            np.where(hazard, y_cg, st.y_cg_m),
            np.where(hazard, psi, st.psi_rad),
            st.vx_mps,
            np.where(hazard, 0.0, st.vy_mps),
            np.where(hazard, 0.0, st.r_radps),
            st.ax_mps2,
            np.where(hazard, ay, st.ay_mps2),
        )

    def _free_sides(
        self, arr: VehicleArrays, me: np.ndarray, geo: PathAndSides
    ) -> tuple[np.ndarray, np.ndarray]:
        """Whether each side has a lane and no vehicle in the space to move into (left, right;
        see `service.event_geometry` for what blocks a side).

        Lanes are counted from the road's left border (see ``rank0`` in `_open_event`), so
        that an edge that gains or loses a lane on its right keeps them apart. On an edge of
        the road (not a junction's), the road's outermost lane centres as seen from the lane
        each started in (``lane_lo`` / ``lane_hi``, the driver's and the lane-holding brake's
        bounds) are also set for the edge it is on now: past an on-ramp's end its right bound
        is the lane that goes on, not the one that ended."""
        facts_of, ids = self.sim.lane_facts, arr.ids
        rows = me.tolist()
        facts = [facts_of(ids[j], lane) for j, lane in zip(rows, arr.lane_ids_at(me), strict=True)]
        self._ctl_lanes = (arr, me, facts)  # for `_place`, later in the step
        # Per row: the lane index, the edge's lane count, and whether the edge is the road's
        # (not a junction's).
        nums = np.array(
            [(lane, n, bool(e) and not e.startswith(":")) for e, lane, n in facts], dtype=np.int64
        ).reshape(-1, 3)
        lane_idx, n_lanes, on_edge = nums[:, 0], nums[:, 1], nums[:, 2] != 0
        rank = n_lanes - 1 - lane_idx  # lanes left of the current one
        c = self.ctl
        known = on_edge & (c["rank0"] >= 0)
        if known.any():
            lo = -(n_lanes - 1 - c["rank0"]) * c["lane_w"]
            c["lane_lo"] = np.where(known, lo, c["lane_lo"])
        # A running intervention judges which lanes exist from the lane it started in: its
        # front entering the lane it avoids into must not make that side "no lane" (the side
        # was then dropped mid-manoeuvre for the friction-limit brake).
        rank = np.where(c["av_active"], c["av_rank"], rank)
        c["av_rank"] = rank
        return (
            (rank > 0) & ~geo.left_blocked,
            (rank < n_lanes - 1) & ~geo.right_blocked,
        )

    def _place(self, arr: VehicleArrays, me: np.ndarray, st: BicycleState) -> None:
        """Put every controlled vehicle where the model says, on the lane its position is in."""
        c, veh = self.ctl, self.cfg.vehicle
        # The front-end centre and heading in the network, and the front's move to the left
        # (compiled: `service.event_geometry.world_placement`).
        x, y, hx, hy, d_move = world_placement(
            st.x_cg_m, st.y_cg_m, st.psi_rad, veh.cg_to_front_m, c["o_x"], c["o_y"],
            c["u_x"], c["u_y"], arr.x_m[me], arr.y_m[me],
        )  # fmt: skip
        angle = np.degrees(np.arctan2(hx, hy)) % 360.0
        # Lateral position relative to the current lane centre after this step.
        lat_now = np.array([self.sim.lateral_offset(vid) for vid in c.vid])
        lat_next = lat_now + d_move
        shift = np.rint(lat_next / c["lane_w"]).astype(np.int64).tolist()
        x_l, y_l, angle_l, v_l = x.tolist(), y.tolist(), angle.tolist(), st.vx_mps.tolist()
        known = self._ctl_lanes
        if known is not None and known[0] is arr and known[1] is me:  # `_free_sides`'
            facts = known[2]
        else:
            facts = [self.sim.lane_facts(vid, lane)
                     for vid, lane in zip(c.vid, arr.lane_ids_at(me), strict=True)]  # fmt: skip
        self._ctl_lanes = None
        failed: list[int] = []
        for i, vid in enumerate(c.vid):
            edge, lane_now, count = facts[i]
            lane = min(max(lane_now + shift[i], 0), count - 1)
            ok = self.sim.place(
                vid,
                edge_id=edge,
                lane_index=lane,
                x_m=x_l[i],
                y_m=y_l[i],
                angle_deg=angle_l[i],
                speed_mps=v_l[i],
            )
            if not ok:
                failed.append(i)
        if failed:
            keep = np.ones(len(c), dtype=np.bool_)
            keep[failed] = False
            for i in failed:
                self._finish_row(i, outcome_if_none="released")
                self.sim.release(c.vid[i])
            c.keep(keep)

    # ------------------------------------------------------------------ collisions
    def _collisions(
        self, arr: VehicleArrays, index: dict[str, int], t: float, removed_rows: list[int]
    ) -> None:
        """Footprint overlaps of the controlled vehicles with any vehicle (``removed_rows``:
        rows removed from the simulation this step, left out)."""
        c = self.ctl
        me = np.array([index[v] for v in c.vid])
        hx, hy = arr.heading()
        skip = np.zeros(len(arr.ids), dtype=np.bool_)
        skip[removed_rows] = True
        # Footprint centres, and the pairs close enough to test (compiled).
        cx, cy, ki, nj = contact_candidates(
            arr.x_m, arr.y_m, hx, hy, arr.length_m, me, c["length"], skip
        )
        if ki.size == 0:
            return
        a = me[ki]
        both = np.concatenate([a, nj])  # headings of the tested rows only
        psi = np.arctan2(hy[both], hx[both])
        m = a.size
        hit = footprints_overlap(
            cx[a], cy[a], psi[:m], arr.length_m[a], arr.width_m[a],
            cx[nj], cy[nj], psi[m:], arr.length_m[nj], arr.width_m[nj],
        )  # fmt: skip
        if not hit.any():
            return
        ctl_pos = {v: i for i, v in enumerate(c.vid)}
        seen: set[frozenset[str]] = set()
        # In the order the pairs name them (a dict, not a set: a set's order of strings follows
        # the process's hash seed, and with it the order of the rows finished below).
        gone: dict[str, None] = {}
        for i, j in zip(ki[hit], nj[hit], strict=True):
            va, vb = c.vid[int(i)], arr.ids[int(j)]
            pair = frozenset((va, vb))
            if pair in seen:
                continue
            # A vehicle in two contacts of this step (a chain closing up: the hazard hit from
            # behind while its responder is hit in turn) is in both rows; its event row keeps
            # the type of the first. It leaves the road once, after the loop.
            seen.add(pair)
            # Who is behind: the one whose front is farther back along the frame's axis.
            ia, ib = index[va], index[vb]
            ux, uy = c["u_x"][i], c["u_y"][i]
            sa = arr.x_m[ia] * ux + arr.y_m[ia] * uy
            sb = arr.x_m[ib] * ux + arr.y_m[ib] * uy
            back, front = (ia, ib) if sa < sb else (ib, ia)
            long_pen = (arr.x_m[back] * ux + arr.y_m[back] * uy) - (
                (arr.x_m[front] - arr.length_m[front] * hx[front]) * ux
                + (arr.y_m[front] - arr.length_m[front] * hy[front]) * uy
            )
            lat_a = -arr.x_m[back] * uy + arr.y_m[back] * ux
            lat_b = -arr.x_m[front] * uy + arr.y_m[front] * ux
            lat_pen = 0.5 * (arr.width_m[back] + arr.width_m[front]) - abs(lat_a - lat_b)
            ctype = "rear_end" if long_pen <= lat_pen else "side_swipe"
            ev = self.events[int(c["event"][i])]
            primary = {ev.hazard_vid, ev.responders[0] if ev.responders else ""}
            secondary = not ({va, vb} <= primary)
            ev.collisions += 1
            self.collisions.append(
                {
                    "time_s": t,
                    "event_id": ev.event_id,
                    "vehicle_a": arr.ids[back],
                    "vehicle_b": arr.ids[front],
                    "type": ctype,
                    "secondary": secondary,
                    "speed_a_mps": float(arr.speed_mps[back]),
                    "speed_b_mps": float(arr.speed_mps[front]),
                    "relative_speed_mps": float(arr.speed_mps[back] - arr.speed_mps[front]),
                    "equipped_a": self.equipped.get(arr.ids[back], False),
                }
            )
            self._event("collision", dict(self.collisions[-1]))
            for v in (va, vb):
                p = ctl_pos.get(v)
                if p is not None and not c["m_collision"][p]:
                    c["m_collision"][p] = True
                    c["m_ctype"][p] = ctype
                gone[v] = None
        keep = np.ones(len(c), dtype=np.bool_)
        for v in gone:
            p = ctl_pos.get(v)
            if p is not None:
                self._finish_row(p, outcome_if_none="collision")
                keep[p] = False
            self.sim.remove(v)
        self._removed_now.update(gone)
        c.keep(keep)

    # ------------------------------------------------------------------ event ends
    def _drop_missing(self, arr: VehicleArrays, index: dict[str, int]) -> list[int]:
        """Controlled vehicles that left the network end their part of the event ("left").
        So do those SUMO took off the network without an error: a placement it could not map
        onto a lane (past the end of the road, say) leaves the vehicle listed on no lane, where
        it would stay for the rest of the run; it is removed. (A later placement SUMO can map
        would bring it back; the event's model does not turn back, so this is not waited for.)
        The vehicle stays a row of this step's arrays, at the point it was sent to: the rows
        of those removed are returned, for the collision check to leave out, and no vehicle
        on no lane is a hazard candidate (see `_start_event`)."""
        c = self.ctl
        rows = np.array([index.get(v, -1) for v in c.vid], dtype=np.int64)
        present = rows >= 0
        present[present] = ~arr.on_no_lane_at(rows[present])
        removed: list[int] = []
        if not present.all():
            for i in np.flatnonzero(~present).tolist():
                self._finish_row(i, outcome_if_none="left")
                if rows[i] >= 0:
                    self.sim.remove(c.vid[i])
                    removed.append(int(rows[i]))
            c.keep(present)
        return removed

    def _end_events(self, t: float) -> None:
        c = self.ctl
        if not len(c):
            return
        # An event ends at its timeout, or once its hazard has braked and all its vehicles
        # stand still (each event's times from its first row; a few rows: Python floats).
        event = c["event"].tolist()
        first: dict[int, tuple[float, float, float]] = {}
        moving: set[int] = set()
        for e, t0, b, tmo, v in zip(
            event, c["t_start"].tolist(), c["brake_at"].tolist(), c["timeout"].tolist(),
            c["b_vx_mps"].tolist(), strict=True,
        ):  # fmt: skip
            first.setdefault(int(e), (t0, b, tmo))
            if not v < STOPPED_MPS:
                moving.add(int(e))
        over = {
            e for e, (t0, b, tmo) in first.items()
            if t - t0 >= tmo or (e not in moving and t >= b)
        }  # fmt: skip
        done = np.array([int(e) in over for e in event], dtype=np.bool_)
        if over:
            for i in np.flatnonzero(done):
                self._finish_row(int(i), outcome_if_none="avoided")
                self.sim.release(c.vid[int(i)])
            c.keep(~done)

    def _end_all_events(self) -> None:
        """The simulation ends. A pair study's trial ends with it ("avoided" without a
        collision); in traffic an event still going (younger than its timeout) has no outcome
        yet: "unfinished", a censored event, unless it already had a collision."""
        c = self.ctl
        outcome = "avoided" if self.cfg.scenario.pair_study is not None else "unfinished"
        for i in range(len(c)):
            self._finish_row(i, outcome_if_none=outcome)
        c.keep(np.zeros(len(c), dtype=np.bool_))

    def _finish_row(self, i: int, *, outcome_if_none: str) -> None:
        c = self.ctl
        if c["role"][i] != ROLE_RESPONDER:
            return
        ev = self.events[int(c["event"][i])]
        n = max(float(c["m_n"][i]), 1.0)
        outcome = f"collision_{c['m_ctype'][i]}" if c["m_collision"][i] else outcome_if_none
        if outcome == "collision":
            outcome = "collision_unknown"
        if c["av_active"][i]:  # the event ends with the intervention still on: it ends too
            self._event("intervention_end", {"vehicle": c.vid[i], "outcome": outcome})
        self.rows.append(
            {
                "event_id": ev.event_id,
                "t_start_s": ev.t_start_s,
                "pattern": ev.pattern,
                "hazard_vehicle": ev.hazard_vid,
                "responder": c.vid[i],
                "rank": int(c["rank"][i]),
                "equipped": bool(c["equipped"][i]),
                "outcome": outcome,
                "collision": bool(c["m_collision"][i]),
                "min_gap_m": float(c["m_min_gap"][i]),
                "min_ttc_s": float(c["m_min_ttc"][i]),
                "odca_max_mps2": float(c["m_odca"][i]),
                "pdca_max_mps2": float(c["m_pdca"][i]),
                "laca_max_mps2": float(c["m_laca"][i]),
                "utilisation_max": float(c["m_util_max"][i]),
                "utilisation_mean": float(c["m_util_sum"][i]) / n,
                "workload_max": float(c["m_work_max"][i]),
                "workload_mean": float(c["m_work_sum"][i]) / n,
                "decel_max_mps2": float(c["m_decel"][i]),
                "lat_accel_max_mps2": float(c["m_lat"][i]),
                "auto_activations": int(c["m_auto"][i]),
                "avoidance_side": Side(int(c["m_side"][i])).name.lower(),
                "guidance_activations": int(c["m_guid"][i]),
                "conflict_share": float(c["m_conflict"][i]) / n,
                "reaction_time_s": float(c["t_reaction_time_s"][i]),
                "response_time_s": float(c["m_response_t"][i] - c["brake_at"][i]),
                "samples": int(c["m_n"][i]),
                "util_sum": float(c["m_util_sum"][i]),
            }
        )

    # ------------------------------------------------------------------ result
    def _result(self) -> RunResult:
        cfg = self.cfg
        ev = pd.DataFrame(self.rows)
        col = pd.DataFrame(
            self.collisions,
            columns=[
                "time_s", "event_id", "vehicle_a", "vehicle_b", "type", "secondary",
                "speed_a_mps", "speed_b_mps", "relative_speed_mps", "equipped_a",
            ],
        )  # fmt: skip
        by_type = col["type"].value_counts().to_dict() if len(col) else {}
        n_samples = float(ev["samples"].sum()) if len(ev) else 0.0
        cum = np.cumsum(self.ttc_hist)
        ttc_p5 = float(np.searchsorted(cum, 0.05 * cum[-1]) * 0.05) if cum[-1] > 0 else float("inf")
        summary: dict[str, Any] = {
            "scenario": cfg.scenario.name,
            "variant": cfg.variant,
            "penetration_rate": cfg.penetration_rate,
            "mu": cfg.mu,
            "seed": cfg.seed,
            "pattern": cfg.pattern.name if cfg.pattern else None,
            "duration_s": round(self.step_count * self.dt, 6),
            "hazards": len(self.events),
            "responders": len(ev),
            "collisions": len(col),
            "collisions_rear_end": int(by_type.get("rear_end", 0)),
            "collisions_side_swipe": int(by_type.get("side_swipe", 0)),
            "collisions_secondary": int(col["secondary"].sum()) if len(col) else 0,
            "auto_activations": int(ev["auto_activations"].sum()) if len(ev) else 0,
            "guidance_activations": int(ev["guidance_activations"].sum()) if len(ev) else 0,
            "utilisation_max": float(ev["utilisation_max"].max()) if len(ev) else 0.0,
            "utilisation_mean": float(ev["util_sum"].sum()) / n_samples if n_samples else 0.0,
            "workload_max": float(ev["workload_max"].max()) if len(ev) else 0.0,
            "workload_mean": float((ev["workload_mean"] * ev["samples"]).sum()) / n_samples
            if n_samples
            else 0.0,
            "odca_max": max(
                self.stats["odca_max_mps2"], float(ev["odca_max_mps2"].max()) if len(ev) else 0.0
            ),
            "laca_max": self.stats["laca_max_mps2"],
            "ttc_p5_s": ttc_p5,
            "conflict_share": float((ev["conflict_share"] * ev["samples"]).sum()) / n_samples
            if n_samples
            else 0.0,
            "vehicle_km": self.stats["vehicle_km"],
            "sumo_collisions": len(self.sumo_collisions),
            "wall_time_s": self.wall_s,
            "steps": self.step_count,
        }
        if len(ev):
            ev = ev.drop(columns=["util_sum"])
        return RunResult(summary, ev, col, pd.DataFrame(self.sumo_collisions))


def run(cfg: RunConfig, telemetry: Any = None) -> RunResult:
    """Run one simulation and return its result (``telemetry``: see TrafficRun)."""
    return TrafficRun(cfg, telemetry).run()
