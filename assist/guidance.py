"""Haptic steering guidance with pseudo-power conflict detection.

Activation (eq. 8, reconstructed): guide when min(|LACA_R|, |LACA_L|) > alpha mu g and
PDCA > beta mu g (alpha = 0.1, beta = 0.3 as found by trial in the report).

Torque: tau_das = K(w) * sat_9Nm(k_tau * delta*), where delta* = LACA / G_ay(0) is the
steering-wheel angle that produces the chosen LACA in steady state (linear bicycle model, see
`assist.vehicle.steering_wheel_gain`) and K is the conflict gain.

Conflict detection by pseudo-power (Nishimura, Wada, Sugiyama 2015): p_c = tau_c v_y for the
driver and p_das = tau_das v_y for the system (torque [N m] times vehicle lateral velocity
[m/s]); the pseudo-works w_c, w_das [N m^2] are their integrals over a moving window. A positive
pseudo-work means that agent's torque drives the lateral motion that happens; negative means it
opposes it. fleetsafe's choices (the report's values were not recovered):

- window 0.5 s: long enough to average steering noise at 10 Hz control, short against the
  ~1-2 s of an evasive manoeuvre;
- eps1 = 0.05 N m^2: the pseudo-work an agent must exceed to count as *leading*; 1 N m of torque
  at 0.1 m/s of lane-keeping drift for 0.5 s gives 0.05 N m^2;
- eps2 = 0.05 N m^2: how far below zero a pseudo-work must be to count as *resisting*.

Cooperation states (checked in this order):

- II  (driver leads, system resists: *conflict*): w_c > eps1, w_c >= w_das and w_das < -eps2;
- I   (driver leads, system agrees): w_c > eps1 and w_c >= w_das;
- III (system leads): w_das > eps1;
- IV  (no clear lead): otherwise.

Conflict gain: with the conflict magnitude c = min(w_c - eps1, -w_das - eps2) clipped at 0
(c > 0 exactly in state II), K = K_floor + (1 - K_floor) exp(-c / c_0), K_floor = 0.2,
c_0 = 0.2 N m^2: K = 1 without conflict, continuous, and fading toward the floor as the
conflict grows. A floor above zero keeps a weak cue, so a driver who resists by mistake still
feels the suggested direction.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from assist._types import ArrayLike, BoolArray, FloatArray, IntArray, as_float
from assist.constants import G_MPS2
from assist.vehicle import VehicleParams, steering_wheel_gain


class CooperationState(enum.IntEnum):
    """Driver-system cooperation state from the pseudo-works."""

    DRIVER_LEADS_AGREED = 1
    """State I: the driver leads, the system agrees."""
    CONFLICT = 2
    """State II: the driver leads, the system resists (conflict)."""
    SYSTEM_LEADS = 3
    """State III: the system leads."""
    NO_LEAD = 4
    """State IV: no clear lead."""


@dataclass(frozen=True)
class GuidanceParams:
    """Parameters of the haptic guidance and its conflict resolution."""

    alpha: float = 0.1
    """Activation: min |LACA| above alpha mu g [-]."""
    beta: float = 0.3
    """Activation: PDCA above beta mu g [-]."""
    torque_gain_nm_per_rad: float = 20.0
    """k_tau: torque per steering-wheel angle needed [N m/rad]."""
    torque_max_nm: float = 9.0
    """Saturation of the guidance torque [N m]."""
    window_s: float = 0.5
    """Moving window of the pseudo-works [s]."""
    eps1_nm2: float = 0.05
    """Pseudo-work an agent must exceed to lead [N m^2]."""
    eps2_nm2: float = 0.05
    """Negative pseudo-work beyond which an agent resists [N m^2]."""
    gain_floor: float = 0.2
    """K_floor: lowest conflict gain [-]."""
    conflict_scale_nm2: float = 0.2
    """c_0: conflict magnitude over which K falls by 1/e of its range [N m^2]."""

    def __post_init__(self) -> None:
        checks = {
            "alpha": 0.0 <= self.alpha <= 1.0,
            "beta": 0.0 <= self.beta <= 1.0,
            "torque_gain_nm_per_rad": self.torque_gain_nm_per_rad > 0.0,
            "torque_max_nm": self.torque_max_nm > 0.0,
            "window_s": 0.0 < self.window_s <= 10.0,
            "eps1_nm2": self.eps1_nm2 >= 0.0,
            "eps2_nm2": self.eps2_nm2 >= 0.0,
            "gain_floor": 0.0 <= self.gain_floor <= 1.0,
            "conflict_scale_nm2": self.conflict_scale_nm2 > 0.0,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid GuidanceParams field(s): {', '.join(bad)}")


def guidance_active(
    laca_right_mps2: ArrayLike,
    laca_left_mps2: ArrayLike,
    pdca_mps2: ArrayLike,
    mu: ArrayLike,
    params: GuidanceParams = GuidanceParams(),
) -> BoolArray:
    """Eq. 8: min(|LACA_R|, |LACA_L|) > alpha mu g and PDCA > beta mu g."""
    limit = as_float(mu) * G_MPS2
    need = np.minimum(np.abs(as_float(laca_right_mps2)), np.abs(as_float(laca_left_mps2)))
    return np.asarray(
        (need > params.alpha * limit) & (as_float(pdca_mps2) > params.beta * limit),
        dtype=np.bool_,
    )


def chosen_laca(laca_right_mps2: ArrayLike, laca_left_mps2: ArrayLike) -> FloatArray:
    """The LACA of the direction with the smaller magnitude [m/s^2] (right on a tie)."""
    right = as_float(laca_right_mps2)
    left = as_float(laca_left_mps2)
    return np.asarray(np.where(np.abs(right) <= np.abs(left), right, left), dtype=np.float64)


def guidance_torque(
    laca_target_mps2: ArrayLike,
    speed_mps: ArrayLike,
    active: ArrayLike,
    gain: ArrayLike,
    vehicle: VehicleParams,
    params: GuidanceParams = GuidanceParams(),
) -> FloatArray:
    """Guidance torque tau_das [N m, left +]: K * sat(k_tau * LACA / G_ay(0)); 0 when inactive."""
    g_sw = steering_wheel_gain(np.maximum(as_float(speed_mps), 1.0), vehicle)
    delta_sw = as_float(laca_target_mps2) / g_sw
    tau = np.clip(
        params.torque_gain_nm_per_rad * delta_sw, -params.torque_max_nm, params.torque_max_nm
    )
    return np.asarray(np.where(active, as_float(gain) * tau, 0.0), dtype=np.float64)


class PseudoWork(NamedTuple):
    """Moving-window pseudo-work accumulator for a batch: ring buffers of power samples."""

    p_c: FloatArray
    """Driver pseudo-power samples, shape (n, window_steps) [N m^2/s]."""
    p_das: FloatArray
    """System pseudo-power samples, shape (n, window_steps) [N m^2/s]."""
    head: int
    """Index of the slot the next sample is written to."""


def pseudo_work_init(n: int, dt_s: float, params: GuidanceParams = GuidanceParams()) -> PseudoWork:
    """An empty accumulator for n vehicles at control step dt_s."""
    steps = max(1, round(params.window_s / dt_s))
    return PseudoWork(np.zeros((n, steps)), np.zeros((n, steps)), 0)


def pseudo_work_update(
    acc: PseudoWork,
    tau_c_nm: ArrayLike,
    tau_das_nm: ArrayLike,
    v_lat_mps: ArrayLike,
    dt_s: float,
) -> tuple[PseudoWork, FloatArray, FloatArray]:
    """Add one step's pseudo-powers; return the new accumulator and (w_c, w_das) [N m^2]."""
    v = as_float(v_lat_mps)
    p_c = acc.p_c.copy()
    p_das = acc.p_das.copy()
    p_c[:, acc.head] = as_float(tau_c_nm) * v
    p_das[:, acc.head] = as_float(tau_das_nm) * v
    new = PseudoWork(p_c, p_das, (acc.head + 1) % p_c.shape[1])
    return (
        new,
        np.asarray(p_c.sum(axis=1) * dt_s, dtype=np.float64),
        np.asarray(p_das.sum(axis=1) * dt_s, dtype=np.float64),
    )


def cooperation_state(
    w_c_nm2: ArrayLike,
    w_das_nm2: ArrayLike,
    params: GuidanceParams = GuidanceParams(),
) -> IntArray:
    """Classify the cooperation state (CooperationState values) from the pseudo-works."""
    w_c = as_float(w_c_nm2)
    w_das = as_float(w_das_nm2)
    driver_leads = (w_c > params.eps1_nm2) & (w_c >= w_das)
    resists = w_das < -params.eps2_nm2
    state = np.where(
        driver_leads,
        np.where(resists, CooperationState.CONFLICT, CooperationState.DRIVER_LEADS_AGREED),
        np.where(w_das > params.eps1_nm2, CooperationState.SYSTEM_LEADS, CooperationState.NO_LEAD),
    )
    return np.asarray(state, dtype=np.int8)


def conflict_gain(
    w_c_nm2: ArrayLike,
    w_das_nm2: ArrayLike,
    params: GuidanceParams = GuidanceParams(),
) -> FloatArray:
    """Conflict gain K in [K_floor, 1]: 1 without conflict, falling as the conflict grows."""
    w_c = as_float(w_c_nm2)
    w_das = as_float(w_das_nm2)
    c = np.maximum(np.minimum(w_c - params.eps1_nm2, -w_das - params.eps2_nm2), 0.0)
    floor = params.gain_floor
    return np.asarray(
        floor + (1.0 - floor) * np.exp(-c / params.conflict_scale_nm2), dtype=np.float64
    )
