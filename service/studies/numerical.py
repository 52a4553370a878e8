"""The report's numerical study: two vehicles, no traffic, automatic avoidance.

Leader: xp(0) = 20 m, 30 km/h, +0.9 m/s^2, yp(0) = 1 m; at 5 s it switches to -1.96 m/s^2
(0.2 G) and at 7.0 s to -5.88 m/s^2 (0.6 G). Ego: xf(0) = 0, 20 km/h, +1.8 m/s^2, yf(0) = 0;
its driver brakes at 4.9 m/s^2 (0.5 G) from 6.8 s. wp = wf = 1.8 m, mu = 0.8, delays 0.01 s,
indices capped at 10 m/s^2, automatic avoidance when DCA > mu g.

Every control step (dt = 0.01 s, the report's delay) the indices are recomputed from the current
state and the avoidance law decides; the ego is a bicycle model (or a point mass) tracking the
commanded lateral acceleration. After the intervention the driver keeps braking and steers the
lateral velocity back to zero.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd

from assist.avoidance import ActivationIndex, AvoidanceParams, Mode, Side, avoidance_step
from assist.constants import G_MPS2
from assist.friction import utilisation, workload
from assist.threat import ThreatParams, capped, compute_threat
from assist.vehicle import (
    BicycleState,
    PointMassState,
    VehicleParams,
    bicycle_from_front,
    bicycle_step,
    front_lateral_velocity,
    front_position,
    point_mass_step,
    steer_for_lateral_accel,
)


class VehicleModel(enum.Enum):
    """Ego vehicle model."""

    BICYCLE = "bicycle"
    POINT_MASS = "point-mass"


@dataclass(frozen=True)
class NumericalStudy:
    """Inputs of the numerical study (defaults: the report's values)."""

    dt_s: float = 0.01
    duration_s: float = 10.0
    mu: float = 0.8
    leader_x0_m: float = 20.0
    leader_v0_mps: float = 30.0 / 3.6
    leader_a0_mps2: float = 0.9
    leader_y_m: float = 1.0
    leader_decel1_t_s: float = 5.0
    leader_decel1_mps2: float = -0.2 * G_MPS2
    leader_decel2_t_s: float = 7.0
    leader_decel2_mps2: float = -0.6 * G_MPS2
    ego_x0_m: float = 0.0
    ego_v0_mps: float = 20.0 / 3.6
    ego_a0_mps2: float = 1.8
    ego_y0_m: float = 0.0
    driver_brake_t_s: float = 6.8
    driver_brake_mps2: float = -0.5 * G_MPS2
    leader_length_m: float = 4.5
    leader_width_m: float = 1.8
    vehicle_model: VehicleModel = VehicleModel.BICYCLE
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    threat: ThreatParams = field(default_factory=ThreatParams)
    avoidance: AvoidanceParams = field(default_factory=AvoidanceParams.numerical_study)
    system: bool = True
    """False: the report's "w/o system" condition (the driver alone, no automatic avoidance)."""
    driver_lateral_gain_per_s: float = 1.0
    """After the intervention the driver cancels lateral velocity: ay = -k vy [1/s]."""
    graze_tolerance_m: float = 0.01
    """Lateral overlap of the front-end centre below which a pass counts as a graze, not a
    collision [m]: at ~1.4 m/s of lateral speed one 0.01 s step moves the ego 1.4 cm, so the
    discrete simulation resolves the pass offset only to about that."""

    def __post_init__(self) -> None:
        if not 0.0005 <= self.dt_s <= 0.1:
            raise ValueError(f"dt_s must be in [0.0005, 0.1] s, got {self.dt_s}")
        if not 0.0 < self.duration_s <= 120.0:
            raise ValueError(f"duration_s must be in (0, 120] s, got {self.duration_s}")
        if not 0.0 < self.mu <= 1.2:
            raise ValueError(f"mu must be in (0, 1.2], got {self.mu}")


@dataclass(frozen=True)
class StudyResult:
    """Time series and summary of one study run."""

    timeseries: pd.DataFrame
    summary: dict[str, Any]


def _leader_accel(study: NumericalStudy, t_s: float) -> float:
    if t_s >= study.leader_decel2_t_s:
        return study.leader_decel2_mps2
    if t_s >= study.leader_decel1_t_s:
        return study.leader_decel1_mps2
    return study.leader_a0_mps2


def _driver_accel(study: NumericalStudy, t_s: float) -> float:
    return study.driver_brake_mps2 if t_s >= study.driver_brake_t_s else study.ego_a0_mps2


def run_numerical_study(study: NumericalStudy | None = None) -> StudyResult:
    """Simulate the study and return its time series and summary.

    The loop is over time (two vehicles); all assist functions are the vectorised ones the
    traffic runs use, here on batches of one.
    """
    s = study or NumericalStudy()
    veh = s.vehicle
    one = np.ones(1)
    bicycle = s.vehicle_model is VehicleModel.BICYCLE
    bstate: BicycleState = bicycle_from_front(
        s.ego_x0_m * one, s.ego_y0_m * one, s.ego_v0_mps * one, veh
    )
    bstate = bstate._replace(ax_mps2=s.ego_a0_mps2 * one)
    pstate = PointMassState(
        s.ego_x0_m * one,
        s.ego_y0_m * one,
        s.ego_v0_mps * one,
        0.0 * one,
        s.ego_a0_mps2 * one,
        0.0 * one,
    )
    xp, vp, ap = s.leader_x0_m, s.leader_v0_mps, s.leader_a0_mps2
    active = np.zeros(1, dtype=np.bool_)
    side = np.zeros(1, dtype=np.int8)
    vy_prev = 0.0
    rows: list[dict[str, float | str | bool]] = []
    n_steps = round(s.duration_s / s.dt_s)
    for k in range(n_steps + 1):
        t = k * s.dt_s
        # Measured ego state (front-end centre).
        if bicycle:
            xf_a, yf_a = front_position(bstate, veh)
            xf, yf = float(xf_a[0]), float(yf_a[0])
            vf, af = float(bstate.vx_mps[0]), float(bstate.ax_mps2[0])
            vy = float(front_lateral_velocity(bstate, veh)[0])
            ay_body = float(bstate.ay_mps2[0])
        else:
            xf, yf = float(pstate.x_m[0]), float(pstate.y_m[0])
            vf, af, vy = float(pstate.vx_mps[0]), float(pstate.ax_mps2[0]), float(pstate.vy_mps[0])
            ay_body = float(pstate.ay_mps2[0])
        # Lateral acceleration of the front-end centre (what LACA's ary sees), by differencing.
        ay_meas = (vy - vy_prev) / s.dt_s if k > 0 else 0.0
        vy_prev = vy
        ap = _leader_accel(s, t) if vp > 0.0 else 0.0
        raw = compute_threat(
            xf - xp, yf - s.leader_y_m, vf, vp, af, ap, vy, ay_meas, 0.0,
            veh.width_m, s.leader_width_m, s.threat.uncapped(),
        )  # fmt: skip
        idx = capped(raw, s.threat.cap_mps2)  # what is reported; the law decides on raw
        index = raw.dca if s.avoidance.activation_index is ActivationIndex.DCA else raw.odca
        cmd = avoidance_step(
            active=active,
            side=side,
            index_mps2=index.reshape(1) if s.system else np.full(1, -np.inf),
            laca_right_mps2=raw.laca_right.reshape(1),
            laca_left_mps2=raw.laca_left.reshape(1),
            xr_m=np.asarray([xf - xp]),
            mu=s.mu,
            params=s.avoidance,
        )
        active, side = cmd.active, cmd.side
        if bool(active[0]):
            ax_cmd, ay_cmd = float(cmd.ax_cmd_mps2[0]), float(cmd.ay_cmd_mps2[0])
        else:
            ax_cmd = _driver_accel(s, t)
            ay_cmd = -s.driver_lateral_gain_per_s * vy if k > 0 and t > s.driver_brake_t_s else 0.0
        ahead = xf - xp < 0.0
        alongside = not ahead and xf - xp <= s.leader_length_m + veh.length_m
        half_w = 0.5 * (veh.width_m + s.leader_width_m)
        crashed = alongside and abs(yf - s.leader_y_m) < half_w - s.graze_tolerance_m
        rows.append(
            {
                "time_s": t,
                "xf_m": xf,
                "yf_m": yf,
                "xp_m": xp,
                "yp_m": s.leader_y_m,
                "vf_mps": vf,
                "vp_mps": vp,
                "xr_m": xf - xp,
                "yr_m": yf - s.leader_y_m,
                # Indices describe the leader only while it is ahead.
                "dca_mps2": float(idx.dca) if ahead else np.nan,
                "odca_mps2": float(idx.odca) if ahead else np.nan,
                "pdca_mps2": float(idx.pdca) if ahead else np.nan,
                "laca_right_mps2": float(idx.laca_right) if ahead else np.nan,
                "laca_left_mps2": float(idx.laca_left) if ahead else np.nan,
                "ax_mps2": af,
                "ay_mps2": ay_body,
                "ay_front_mps2": ay_meas,
                "ax_cmd_mps2": ax_cmd,
                "ay_cmd_mps2": ay_cmd,
                "utilisation": float(utilisation(af, ay_body, s.mu)),
                "workload": float(workload(af, ay_body)),
                "mode": Mode(int(cmd.mode[0])).name.lower(),
                "side": Side(int(cmd.side[0])).name.lower(),
                "alongside": alongside,
                "collision": crashed,
            }
        )
        if crashed:
            break  # the footprints overlap: the run ends at the impact
        # Advance the leader exactly (it stops and stays stopped).
        t_move = min(s.dt_s, vp / -ap) if ap < 0.0 else s.dt_s
        xp += vp * t_move + 0.5 * ap * t_move * t_move
        vp = max(vp + ap * t_move, 0.0)
        # Advance the ego.
        if bicycle:
            delta = steer_for_lateral_accel(bstate, ay_cmd * one, veh)
            bstate = bicycle_step(bstate, ax_cmd * one, delta, s.mu, s.dt_s, veh)
        else:
            pstate = point_mass_step(pstate, ax_cmd * one, ay_cmd * one, s.mu, s.dt_s)
    ts = pd.DataFrame(rows)
    return StudyResult(ts, summarise(ts, s))


def summarise(ts: pd.DataFrame, study: NumericalStudy) -> dict[str, Any]:
    """The study's summary: activation, pass time and side, offset at the pass, collision."""
    auto = ts["mode"].str.startswith("auto")
    crash = ts["collision"].to_numpy()
    passed = (ts["xr_m"] >= 0.0) & ~ts["collision"]
    activation = float(ts.loc[auto, "time_s"].iloc[0]) if auto.any() else None
    if passed.any():
        i = int(np.argmax(passed.to_numpy()))
        # Interpolate the crossing of xr = 0 between the two samples around it.
        if i > 0:
            x0, x1 = ts["xr_m"].iloc[i - 1], ts["xr_m"].iloc[i]
            frac = float(-x0 / (x1 - x0)) if x1 != x0 else 0.0
        else:
            frac = 1.0
            x0 = x1 = 0.0
        j = max(i - 1, 0)
        pass_t = float(ts["time_s"].iloc[j] + frac * (ts["time_s"].iloc[i] - ts["time_s"].iloc[j]))
        yr = float(ts["yr_m"].iloc[j] + frac * (ts["yr_m"].iloc[i] - ts["yr_m"].iloc[j]))
        pass_side: str | None = "right" if yr < 0.0 else "left"
    else:
        pass_t, yr, pass_side = None, None, None  # type: ignore[assignment]
    # Lateral clearance of the front-end centre while the vehicles overlap longitudinally:
    # |yr| - w/2 (negative = overlap), including the interpolated crossing of xr = 0.
    half_w = 0.5 * (study.vehicle.width_m + study.leader_width_m)
    side_by_side = np.abs(ts.loc[ts["alongside"] & ~ts["collision"], "yr_m"].to_numpy()) - half_w
    candidates = list(side_by_side) + ([abs(yr) - half_w] if yr is not None else [])
    clearance = float(min(candidates)) if candidates else float("inf")
    return {
        "activation_time_s": activation,
        "pass_time_s": pass_t,
        "pass_side": pass_side,
        "yr_at_pass_m": yr,
        "collision": bool(crash.any() or clearance < -study.graze_tolerance_m),
        "collision_time_s": float(ts["time_s"].iloc[-1]) if crash.any() else None,
        "impact_speed_mps": float(ts["vf_mps"].iloc[-1] - ts["vp_mps"].iloc[-1])
        if crash.any()
        else None,
        "min_lateral_clearance_m": clearance,
        "max_utilisation": float(ts["utilisation"].max()),
        "max_workload": float(ts["workload"].max()),
        "max_dca_mps2": float(ts["dca_mps2"].max()),
        "vehicle_model": study.vehicle_model.value,
        "activation_rule": f"{study.avoidance.activation_index.value} > "
        f"{study.avoidance.activation_factor:g} mu g",
        "mu": study.mu,
        "dt_s": study.dt_s,
    }
