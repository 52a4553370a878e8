"""Vehicle models for an intervening ego: a point mass and a linear bicycle model with yaw.

Both integrate a batch of vehicles (arrays of shape (n,)) over one control step with sub-steps,
respect the tyre friction circle, and report the position of the *front-end centre*, which is
what the threat indices (eq. 1) and collision checks see. Coordinates are road-fixed: x along
the road, y lateral (left positive); psi is the heading relative to the road (left positive).

Bicycle model (linear single track, axle cornering stiffnesses C_f, C_r [N/rad]):

    m (v_y' + v_x r) = F_yf + F_yr,        I_z r' = l_f F_yf - l_r F_yr,
    F_yf = C_f (delta - (v_y + l_f r) / v_x),  F_yr = -C_r (v_y - l_r r) / v_x,

with each axle's force demand (its share of the commanded longitudinal force and its linear
lateral force) scaled onto its friction circle mu F_z along its own direction when it exceeds
it (axle loads from the static weight split): a wheel braking at the limit under ABS still
corners, at the cost of some of its braking. The reported accelerations are the step's means
(a_x from the speed change, a_y over the sub-steps), so they stay inside the circle. Its
steady-state gain from front wheel angle to lateral acceleration is V^2 / ((1 + A V^2) L)
with the stability factor A = m (l_r C_r - l_f C_f) / (L^2 C_f C_r); dividing by the
steering ratio n_sw gives G_ay(0) from steering-wheel angle, used by the haptic guidance. Below
``KINEMATIC_BELOW_MPS`` the dynamic equations are singular and the kinematic single-track model
is used instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from assist._types import ArrayLike, FloatArray, as_float
from assist.constants import G_MPS2
from assist.friction import friction_limit, saturate

KINEMATIC_BELOW_MPS = 2.0
"""Speed below which the bicycle model switches to kinematic steering [m/s]."""
MAX_SUBSTEP_S = 0.005
"""Longest integration sub-step of the bicycle model [s]."""
MAX_WHEEL_ANGLE_RAD = 0.6
"""Mechanical limit of the front wheel angle [rad]."""


@dataclass(frozen=True)
class VehicleParams:
    """A mid-size passenger car (values typical of the C/D segment)."""

    mass_kg: float = 1500.0
    """Vehicle mass m [kg]."""
    yaw_inertia_kgm2: float = 2500.0
    """Yaw moment of inertia I_z [kg m^2]."""
    lf_m: float = 1.2
    """Centre of gravity to front axle l_f [m]."""
    lr_m: float = 1.5
    """Centre of gravity to rear axle l_r [m]."""
    cf_n_per_rad: float = 80_000.0
    """Front axle cornering stiffness C_f [N/rad]."""
    cr_n_per_rad: float = 90_000.0
    """Rear axle cornering stiffness C_r [N/rad]."""
    steering_ratio: float = 16.0
    """Steering-wheel angle per front wheel angle n_sw [-]."""
    front_overhang_m: float = 0.9
    """Front axle to front end [m]."""
    length_m: float = 4.5
    """Overall length [m]."""
    width_m: float = 1.8
    """Overall width [m]."""

    def __post_init__(self) -> None:
        for name in ("mass_kg", "yaw_inertia_kgm2", "lf_m", "lr_m", "cf_n_per_rad"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.cr_n_per_rad > 0.0 or not self.steering_ratio > 0.0:
            raise ValueError("cr_n_per_rad and steering_ratio must be > 0")

    @property
    def wheelbase_m(self) -> float:
        """Wheelbase L [m]."""
        return self.lf_m + self.lr_m

    @property
    def cg_to_front_m(self) -> float:
        """Centre of gravity to the front-end centre [m]."""
        return self.lf_m + self.front_overhang_m

    @property
    def stability_factor_s2pm2(self) -> float:
        """Stability factor A [s^2/m^2] (> 0: understeer)."""
        wb = self.wheelbase_m
        return (
            self.mass_kg
            * (self.lr_m * self.cr_n_per_rad - self.lf_m * self.cf_n_per_rad)
            / (wb * wb * self.cf_n_per_rad * self.cr_n_per_rad)
        )


def wheel_gain(speed_mps: ArrayLike, vehicle: VehicleParams) -> FloatArray:
    """Steady-state gain from front wheel angle to lateral acceleration [m/s^2 per rad]."""
    v = as_float(speed_mps)
    v2 = v * v
    a = vehicle.stability_factor_s2pm2
    return np.asarray(v2 / ((1.0 + a * v2) * vehicle.wheelbase_m), dtype=np.float64)


def steering_wheel_gain(speed_mps: ArrayLike, vehicle: VehicleParams) -> FloatArray:
    """G_ay(0): steady-state gain from steering-wheel angle to lateral acceleration.

    V^2 / ((1 + A V^2) L n_sw) [m/s^2 per rad of steering-wheel angle].
    """
    return np.asarray(wheel_gain(speed_mps, vehicle) / vehicle.steering_ratio, dtype=np.float64)


class PointMassState(NamedTuple):
    """Point-mass state of a batch; the point is the front-end centre."""

    x_m: FloatArray
    y_m: FloatArray
    vx_mps: FloatArray
    vy_mps: FloatArray
    ax_mps2: FloatArray
    """Acceleration applied over the last step [m/s^2]."""
    ay_mps2: FloatArray


def point_mass_step(
    state: PointMassState,
    ax_cmd_mps2: ArrayLike,
    ay_cmd_mps2: ArrayLike,
    mu: ArrayLike,
    dt_s: float,
) -> PointMassState:
    """Advance a point mass by dt with the command saturated onto the friction circle.

    Longitudinal motion never reverses (a braking vehicle stops and stays stopped). Lateral
    motion is integrated exactly for the constant command while the vehicle rolls forward: a
    car's tyres make lateral force on command only while they roll. A vehicle at rest (speed 0)
    gets no lateral command (its longitudinal one has the whole friction budget, unless it still
    slides). A lateral velocity left when the vehicle stops (within a step, or at rest from the
    start) slides out against the tyres' friction, mu g, so the vehicle stops sideways too (and
    cannot drive off before that: the slide has the whole friction budget). The reported
    accelerations are the means over the step (the velocity changes over dt; the commanded ones
    while the vehicle rolls the whole step), all inside the friction circle.

    Not modelled: the lateral acceleration a low speed allows (v^2 over the smallest turning
    radius). With a lateral command at mu g or more, lateral priority leaves a rolling vehicle
    no longitudinal budget, so one that has just driven off crawls and moves sideways.
    """
    vx = state.vx_mps
    vy0 = state.vy_mps
    rolls = vx > 0.0
    # At rest: no lateral command; and while still sliding sideways no grip to drive off with.
    ay_req = np.where(rolls, ay_cmd_mps2, 0.0)
    ax_req = np.where(rolls | (vy0 == 0.0), ax_cmd_mps2, np.minimum(ax_cmd_mps2, 0.0))
    ax, ay = saturate(ax_req, ay_req, mu, lateral_priority=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_stop = np.where(ax < 0.0, vx / -ax, np.inf)
    t_move = np.minimum(dt_s, t_stop)
    x = state.x_m + vx * t_move + 0.5 * ax * t_move * t_move
    # Stopped within the step: exactly 0 (vx + ax t_stop may round to a hair above it).
    vx_new = np.where(t_move < dt_s, 0.0, np.maximum(vx + ax * t_move, 0.0))
    ax_eff = np.where(t_move < dt_s, -vx / dt_s, ax)
    # The command acts for the part of the step during which the vehicle rolls forward [s].
    t_roll = np.where(rolls, t_move, 0.0)
    vy_r = vy0 + ay * t_roll
    y_r = state.y_m + vy0 * t_roll + 0.5 * ay * t_roll * t_roll
    # At rest at the end of the step: what lateral velocity is left slides out at mu g.
    stopped = vx_new <= 0.0
    mu_g = as_float(mu) * G_MPS2
    with np.errstate(divide="ignore", invalid="ignore"):
        t_slide = np.where(stopped, np.fmin(dt_s - t_roll, np.abs(vy_r) / mu_g), 0.0)
    sign = np.sign(vy_r)
    y = y_r + vy_r * t_slide - 0.5 * sign * mu_g * t_slide * t_slide
    slid_out = stopped & (t_slide * mu_g >= np.abs(vy_r))
    vy = np.where(slid_out, 0.0, vy_r - sign * mu_g * t_slide)
    # The mean lateral acceleration over a step not rolled whole, kept inside the circle
    # against rounding.
    limit = friction_limit(mu)
    room = np.sqrt(np.maximum(limit * limit - ax_eff * ax_eff, 0.0))
    ay_eff = np.where(t_roll >= dt_s, ay, np.clip((vy - vy0) / dt_s, -room, room))
    return PointMassState(
        x, y, vx_new, vy, np.asarray(ax_eff, dtype=np.float64), np.asarray(ay_eff, dtype=np.float64)
    )


class BicycleState(NamedTuple):
    """Bicycle-model state of a batch (centre of gravity, road-fixed axes)."""

    x_cg_m: FloatArray
    y_cg_m: FloatArray
    psi_rad: FloatArray
    """Heading relative to the road, left positive [rad]."""
    vx_mps: FloatArray
    """Longitudinal body speed [m/s] (>= 0)."""
    vy_mps: FloatArray
    """Lateral body velocity [m/s]."""
    r_radps: FloatArray
    """Yaw rate [rad/s]."""
    ax_mps2: FloatArray
    """Longitudinal acceleration over the last step [m/s^2]."""
    ay_mps2: FloatArray
    """Lateral (body) acceleration v_y' + v_x r, the mean over the last step [m/s^2] (fed
    back as the current value by `steer_for_lateral_accel`: a lag of about half a step)."""


def bicycle_from_front(
    x_front_m: ArrayLike,
    y_front_m: ArrayLike,
    speed_mps: ArrayLike,
    vehicle: VehicleParams,
    psi_rad: ArrayLike = 0.0,
) -> BicycleState:
    """A bicycle state driving straight whose front-end centre is at (x_front, y_front)."""
    xf, yf, v, psi = np.broadcast_arrays(
        as_float(x_front_m), as_float(y_front_m), as_float(speed_mps), as_float(psi_rad)
    )
    d = vehicle.cg_to_front_m
    z = np.zeros_like(xf)
    return BicycleState(
        xf - d * np.cos(psi),
        yf - d * np.sin(psi),
        psi.copy(),
        v.copy(),
        z,
        z.copy(),
        z.copy(),
        z.copy(),
    )


def front_position(state: BicycleState, vehicle: VehicleParams) -> tuple[FloatArray, FloatArray]:
    """Road-fixed position of the front-end centre (x, y) [m]."""
    d = vehicle.cg_to_front_m
    return state.x_cg_m + d * np.cos(state.psi_rad), state.y_cg_m + d * np.sin(state.psi_rad)


def front_lateral_velocity(state: BicycleState, vehicle: VehicleParams) -> FloatArray:
    """Road-fixed lateral velocity of the front-end centre [m/s]."""
    d = vehicle.cg_to_front_m
    c, s = np.cos(state.psi_rad), np.sin(state.psi_rad)
    return np.asarray(state.vx_mps * s + (state.vy_mps + d * state.r_radps) * c, dtype=np.float64)


def rear_lateral_velocity(
    state: BicycleState,
    vehicle: VehicleParams,
    length_m: ArrayLike,
    path_yaw_rate_radps: ArrayLike = 0.0,
) -> FloatArray:
    """Road-fixed lateral velocity of the rear-end centre [m/s] (the leader reference point).

    The rear end lies ``length_m - cg_to_front_m`` behind the centre of gravity, so its body
    lateral velocity is vy + (cg_to_front - length) r. A vehicle whose front-end centre follows
    a scripted path (heading along the path, `path_yaw_rate_radps` its rate of turn, vy = r = 0
    in its state) turns about its front end: its rear moves sideways at -length * rate in the
    body frame. Unlike the front, the rear of a weaving vehicle lags its path.
    """
    d = vehicle.cg_to_front_m
    c, s = np.cos(state.psi_rad), np.sin(state.psi_rad)
    length = as_float(length_m)
    body = state.vy_mps + (d - length) * state.r_radps - length * as_float(path_yaw_rate_radps)
    return np.asarray(state.vx_mps * s + body * c, dtype=np.float64)


def steer_for_lateral_accel(
    state: BicycleState,
    ay_target_mps2: ArrayLike,
    vehicle: VehicleParams,
    *,
    feedback_gain: float = 0.5,
) -> FloatArray:
    """Front wheel angle [rad] to track a target lateral acceleration.

    Feed-forward through the inverse steady-state gain plus proportional feedback on the
    lateral-acceleration error (``feedback_gain`` times the error, through the same gain).
    """
    target = as_float(ay_target_mps2)
    v = np.maximum(state.vx_mps, KINEMATIC_BELOW_MPS)
    gain = wheel_gain(v, vehicle)
    delta = (target + feedback_gain * (target - state.ay_mps2)) / gain
    return np.asarray(np.clip(delta, -MAX_WHEEL_ANGLE_RAD, MAX_WHEEL_ANGLE_RAD), dtype=np.float64)


def bicycle_step(
    state: BicycleState,
    ax_cmd_mps2: ArrayLike,
    delta_rad: ArrayLike,
    mu: ArrayLike,
    dt_s: float,
    vehicle: VehicleParams,
) -> BicycleState:
    """Advance the bicycle model by dt (explicit sub-steps of at most MAX_SUBSTEP_S)."""
    m, iz = vehicle.mass_kg, vehicle.yaw_inertia_kgm2
    lf, lr, wb = vehicle.lf_m, vehicle.lr_m, vehicle.wheelbase_m
    cf, cr = vehicle.cf_n_per_rad, vehicle.cr_n_per_rad
    mu_a = as_float(mu)
    delta = np.clip(as_float(delta_rad), -MAX_WHEEL_ANGLE_RAD, MAX_WHEEL_ANGLE_RAD)
    limit = mu_a * G_MPS2
    ax_cmd = np.clip(as_float(ax_cmd_mps2), -limit, limit)
    fz_f, fz_r = m * G_MPS2 * lr / wb, m * G_MPS2 * lf / wb
    n_sub = max(1, int(np.ceil(dt_s / MAX_SUBSTEP_S - 1e-9)))
    h = dt_s / n_sub
    x, y, psi, vx, vy, r = (
        state.x_cg_m,
        state.y_cg_m,
        state.psi_rad,
        state.vx_mps,
        state.vy_mps,
        state.r_radps,
    )
    vx0 = vx
    ay_sum = np.zeros_like(vx)
    cap_f, cap_r = mu_a * fz_f, mu_a * fz_r
    for _ in range(n_sub):
        ax = np.where((vx <= 0.0) & (ax_cmd <= 0.0), 0.0, ax_cmd)
        fx_f, fx_r = m * ax * lr / wb, m * ax * lf / wb
        dynamic = vx >= KINEMATIC_BELOW_MPS
        v_safe = np.maximum(vx, KINEMATIC_BELOW_MPS)
        fyf = cf * (delta - (vy + lf * r) / v_safe)
        fyr = -cr * (vy - lr * r) / v_safe
        # Each axle's force demand, scaled onto its friction circle along its own direction
        # (a wheel braking under ABS still corners): braking and cornering share the grip.
        n_f = np.sqrt(fx_f * fx_f + fyf * fyf)
        n_r = np.sqrt(fx_r * fx_r + fyr * fyr)
        s_f = np.where(n_f > cap_f, cap_f / np.where(n_f > cap_f, n_f, 1.0), 1.0)
        s_r = np.where(n_r > cap_r, cap_r / np.where(n_r > cap_r, n_r, 1.0), 1.0)
        fyf, fyr = fyf * s_f, fyr * s_r
        # Unsaturated, the car gets its command exactly.
        ax_dyn = np.where((s_f < 1.0) | (s_r < 1.0), (fx_f * s_f + fx_r * s_r) / m, ax)
        ay_dyn = (fyf + fyr) / m
        vy_dot = ay_dyn - v_safe * r
        r_dot = (lf * fyf - lr * fyr) / iz
        # Kinematic single track at low speed: yaw rate follows the steering directly, with
        # the lateral acceleration vx r kept inside what the friction circle leaves.
        ay_room = np.sqrt(np.maximum(limit * limit - ax * ax, 0.0))
        r_kin = vx * np.tan(delta) / wb
        r_kin = np.clip(r_kin, -ay_room / np.maximum(vx, 1e-3), ay_room / np.maximum(vx, 1e-3))
        vy_new = np.where(dynamic, vy + h * vy_dot, r_kin * lr)
        r_new = np.where(dynamic, r + h * r_dot, r_kin)
        ay_sum = ay_sum + np.where(dynamic, ay_dyn, vx * r_kin)
        vx_new = np.maximum(vx + h * np.where(dynamic, ax_dyn, ax), 0.0)
        c, s = np.cos(psi), np.sin(psi)
        x = x + h * (vx * c - vy * s)
        y = y + h * (vx * s + vy * c)
        psi = psi + h * r
        vx, vy, r = vx_new, vy_new, r_new
    ax_eff = (vx - vx0) / dt_s
    ay = ay_sum / n_sub  # the step's mean, as ax_eff is: the pair stays inside the circle
    return BicycleState(
        np.asarray(x, dtype=np.float64),
        np.asarray(y, dtype=np.float64),
        np.asarray(psi, dtype=np.float64),
        np.asarray(vx, dtype=np.float64),
        np.asarray(vy, dtype=np.float64),
        np.asarray(r, dtype=np.float64),
        np.asarray(ax_eff, dtype=np.float64),
        np.asarray(ay, dtype=np.float64),
    )
