"""Human driver model for hazard events: perception, reaction, braking, evasion, guidance.

A parameterised, seeded population; each driver is a set of traits drawn once
(`sample_drivers`), and `driver_step` advances a batch of drivers by one control step.

Perception. A driver perceives a hazard when the leader brakes harder than
``brake_light_threshold_mps2`` (brake lights plus visible deceleration; dated to the start of
the step the leader's braking is seen over, when its brake lights came on) or the time to
collision falls below ``ttc_perceive_s`` (looming). A guidance torque above
``torque_perceive_nm`` is a haptic cue, perceived on its own.

Reaction. The driver responds ``reaction_time_s`` after the visual stimulus, or
``haptic_reaction_s`` after the haptic cue, whichever comes first. Reaction times are
log-normal (median ``reaction_time_median_s``, log-sd ``reaction_time_log_sd``, floor
``reaction_time_min_s``), the usual shape for brake reaction times to surprise events
(Green 2000 reports medians of ~1.0-1.5 s for unexpected obstacles); the haptic reaction is the
visual one times ``haptic_reaction_factor`` (reactions to tactile cues are faster).

Braking. Once responding, the brake is applied with a jerk ``brake_jerk_mps3`` up to the
driver's brake level (normal, mean ``brake_level_mean_mps2``, sd ``brake_level_sd_mps2``),
limited by the road to mu g.

Evasion. A fraction ``evasion_probability`` of drivers also steer, to a side drawn at random,
aiming at one lane width of lateral offset with at most their evasion lateral acceleration; the
lateral intent is a PD law on the offset. Other drivers keep their lane: the centre of the lane
the car is heading into (its position 1 s ahead), so a car pushed sideways by an avoidance
manoeuvre settles in the new lane instead of swinging back.

Steering and guidance torque. The steering column is quasi-static: the guidance torque
tau_das and the driver torque tau_c together hold the steering-wheel angle delta against the
steering-system stiffness k_s (tau_c + tau_das = k_s delta). The driver holds an intended angle
delta_i with arm stiffness K_arm, tau_c = k_s delta_i + K_arm (delta_i - delta), which gives

    delta = delta_i + tau_das / (k_s + K_arm)
    tau_c = k_s delta_i - K_arm tau_das / (k_s + K_arm).

A *compliant* driver holds the wheel lightly (small K_arm) and so follows the torque; an
*intending* driver holds it firmly toward their own intent and resists a torque that disagrees,
which the pseudo-power logic of `assist.guidance` detects as state II.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from assist._types import ArrayLike, BoolArray, FloatArray, IntArray, as_float
from assist.constants import G_MPS2


@dataclass(frozen=True)
class DriverPopulation:
    """Distribution of human driver traits (defaults: the calibrated population)."""

    reaction_time_median_s: float = 1.66
    """Median visual brake reaction time to a surprise braking leader [s]."""
    reaction_time_log_sd: float = 0.164
    """Standard deviation of log reaction time [-]."""
    reaction_time_min_s: float = 0.4
    """Shortest reaction time drawn [s]."""
    haptic_reaction_factor: float = 0.7
    """Reaction to a haptic cue relative to the visual reaction [-]."""
    practice_factor_per_trial: float = 0.937
    """Reaction time multiplier per earlier trial of the same driver in a study [-]
    (expectancy: a driver who has met a braking leader before responds faster)."""
    brake_level_mean_mps2: float = 7.5
    """Mean chosen brake deceleration [m/s^2] (the road limits it to mu g)."""
    brake_level_sd_mps2: float = 1.0
    """Standard deviation of the chosen brake deceleration [m/s^2]."""
    brake_level_min_mps2: float = 2.0
    """Weakest chosen brake deceleration [m/s^2]."""
    brake_jerk_mps3: float = 20.0
    """Rate at which the brake builds up [m/s^3]."""
    evasion_probability: float = 0.1
    """Share of drivers who also steer away [-]."""
    evasion_lat_accel_mean_mps2: float = 3.0
    """Mean largest lateral acceleration of an evasion [m/s^2]."""
    evasion_lat_accel_sd_mps2: float = 1.0
    """Its standard deviation [m/s^2]."""
    compliance_probability: float = 0.8
    """Share of drivers who follow a guidance torque (the rest hold their own intent) [-]."""
    arm_stiffness_compliant_nm_per_rad: float = 2.0
    """Arm stiffness K_arm of a compliant driver [N m/rad]."""
    arm_stiffness_intending_nm_per_rad: float = 40.0
    """Arm stiffness K_arm of an intending driver [N m/rad]."""
    steering_stiffness_nm_per_rad: float = 20.0
    """Steering-system stiffness k_s seen at the steering wheel [N m/rad]."""
    brake_light_threshold_mps2: float = 1.0
    """Leader deceleration that a driver perceives as a braking event [m/s^2]."""
    ttc_perceive_s: float = 4.0
    """Time to collision below which looming alone alerts the driver [s]."""
    torque_perceive_nm: float = 0.5
    """Guidance torque that a driver feels [N m]."""
    lane_width_m: float = 3.5
    """Lane width [m] of a road without a network (`driver_step`'s default): an evading driver
    aims one lane over, a driver keeps to the lane centres. Traffic runs use their road's."""

    def __post_init__(self) -> None:
        checks = {
            "reaction_time_median_s": 0.05 <= self.reaction_time_median_s <= 5.0,
            "reaction_time_log_sd": 0.0 <= self.reaction_time_log_sd <= 2.0,
            "reaction_time_min_s": 0.0 <= self.reaction_time_min_s <= 5.0,
            "haptic_reaction_factor": 0.0 < self.haptic_reaction_factor <= 2.0,
            "practice_factor_per_trial": 0.1 <= self.practice_factor_per_trial <= 1.5,
            "brake_level_mean_mps2": 0.0 < self.brake_level_mean_mps2 <= 15.0,
            "brake_level_sd_mps2": self.brake_level_sd_mps2 >= 0.0,
            "brake_jerk_mps3": self.brake_jerk_mps3 > 0.0,
            "evasion_probability": 0.0 <= self.evasion_probability <= 1.0,
            "compliance_probability": 0.0 <= self.compliance_probability <= 1.0,
            "steering_stiffness_nm_per_rad": self.steering_stiffness_nm_per_rad > 0.0,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"invalid DriverPopulation field(s): {', '.join(bad)}")


class DriverTraits(NamedTuple):
    """Traits of a batch of drivers, each field of shape (n,)."""

    reaction_time_s: FloatArray
    haptic_reaction_s: FloatArray
    brake_level_mps2: FloatArray
    """Chosen brake deceleration, positive [m/s^2]."""
    evades: BoolArray
    evasion_side: IntArray
    """+1 left, -1 right."""
    evasion_lat_accel_mps2: FloatArray
    compliant: BoolArray
    arm_stiffness_nm_per_rad: FloatArray


def sample_drivers(
    n: int,
    population: DriverPopulation = DriverPopulation(),
    *,
    rng: np.random.Generator,
    trial: int = 0,
) -> DriverTraits:
    """Draw n drivers from the population (deterministic for a seeded generator).

    ``trial`` is how many braking events of the same study each driver has met before; it
    shortens the reaction time by ``practice_factor_per_trial`` per earlier trial.
    """
    p = population
    rt = np.maximum(
        p.reaction_time_median_s * np.exp(p.reaction_time_log_sd * rng.standard_normal(n)),
        p.reaction_time_min_s,
    )
    rt = rt * p.practice_factor_per_trial**trial
    brake = np.maximum(
        rng.normal(p.brake_level_mean_mps2, p.brake_level_sd_mps2, n), p.brake_level_min_mps2
    )
    evades = rng.random(n) < p.evasion_probability
    side = np.where(rng.random(n) < 0.5, -1, 1).astype(np.int8)
    lat = np.maximum(rng.normal(p.evasion_lat_accel_mean_mps2, p.evasion_lat_accel_sd_mps2, n), 0.5)
    compliant = rng.random(n) < p.compliance_probability
    arm = np.where(
        compliant, p.arm_stiffness_compliant_nm_per_rad, p.arm_stiffness_intending_nm_per_rad
    )
    return DriverTraits(
        reaction_time_s=rt,
        haptic_reaction_s=rt * p.haptic_reaction_factor,
        brake_level_mps2=brake,
        evades=evades,
        evasion_side=side,
        evasion_lat_accel_mps2=lat,
        compliant=compliant,
        arm_stiffness_nm_per_rad=arm.astype(np.float64),
    )


class DriverState(NamedTuple):
    """Per-driver memory between steps, each field of shape (n,)."""

    stimulus_time_s: FloatArray
    """Time the visual stimulus came on [s] (inf: not yet): a brake light seen at t dates from
    t - dt (the step the leader's braking is seen over), looming from t."""
    haptic_time_s: FloatArray
    """Time the haptic cue was first felt [s] (inf: not yet)."""
    ax_mps2: FloatArray
    """Longitudinal acceleration commanded at the last step [m/s^2]."""


def driver_state_init(n: int, ax_mps2: ArrayLike = 0.0) -> DriverState:
    """Drivers that have perceived nothing yet."""
    return DriverState(
        np.full(n, np.inf), np.full(n, np.inf), np.broadcast_to(as_float(ax_mps2), (n,)).copy()
    )


class DriverCommand(NamedTuple):
    """What the drivers do this step, each field of shape (n,)."""

    ax_mps2: FloatArray
    """Longitudinal acceleration command [m/s^2]."""
    ay_intent_mps2: FloatArray
    """Lateral acceleration the driver intends [m/s^2, left +]."""
    responding: BoolArray
    """The driver has reacted to the hazard (braking / evading)."""


def driver_step(
    state: DriverState,
    traits: DriverTraits,
    *,
    t_s: float,
    dt_s: float,
    leader_accel_mps2: ArrayLike,
    ttc_s: ArrayLike,
    guidance_torque_nm: ArrayLike,
    ax_nominal_mps2: ArrayLike,
    lateral_offset_m: ArrayLike,
    lateral_velocity_mps: ArrayLike,
    mu: ArrayLike,
    population: DriverPopulation = DriverPopulation(),
    lane_lo_m: ArrayLike = -np.inf,
    lane_hi_m: ArrayLike = np.inf,
    lane_width_m: ArrayLike | None = None,
) -> tuple[DriverState, DriverCommand]:
    """One step of the driver model for a batch.

    ``leader_accel_mps2`` is the leader's acceleration over the step that just ended (from
    t - dt to t: what the state after a step holds), so a brake light it shows dates from
    t - dt. ``ax_nominal_mps2`` is what the driver would do without a hazard (car following / speed
    hold); ``lateral_offset_m`` is the offset from the lane centre the driver started in;
    ``lane_lo_m`` / ``lane_hi_m`` are the offsets of the centres of the road's outermost lanes
    (right, left) from it: the driver keeps to, and evades into, a lane that exists;
    ``lane_width_m`` the width of the lanes [m] (default the population's `lane_width_m`, for
    a road without a network: a traffic run passes its road's).
    """
    p = population
    # The leader's acceleration is that of the step just ended, so its brake lights came on
    # at that step's start (t - dt); looming is seen now. Dating the stimulus to the step it
    # came on keeps the reaction from depending on the step length.
    seen = np.where(as_float(leader_accel_mps2) < -p.brake_light_threshold_mps2, t_s - dt_s, np.inf)
    seen = np.where(as_float(ttc_s) < p.ttc_perceive_s, np.minimum(seen, t_s), seen)
    haptic = np.abs(as_float(guidance_torque_nm)) > p.torque_perceive_nm
    stim = np.where(np.isinf(state.stimulus_time_s), seen, state.stimulus_time_s)
    felt = np.where(np.isinf(state.haptic_time_s) & haptic, t_s, state.haptic_time_s)
    respond_at = np.minimum(stim + traits.reaction_time_s, felt + traits.haptic_reaction_s)
    responding = t_s >= respond_at

    target = -np.minimum(traits.brake_level_mps2, as_float(mu) * G_MPS2)
    ramp = np.maximum(np.minimum(state.ax_mps2, 0.0) - p.brake_jerk_mps3 * dt_s, target)
    ax = np.where(responding, ramp, as_float(ax_nominal_mps2))

    y = as_float(lateral_offset_m)
    vy = as_float(lateral_velocity_mps)
    # Lane keeping aims at the centre of the lane the car is heading into (its position 1 s
    # ahead), so a car pushed sideways (an avoidance manoeuvre) settles in the new lane.
    lw = p.lane_width_m if lane_width_m is None else as_float(lane_width_m)
    lane_keep = np.rint((y + 1.0 * vy) / lw) * lw
    y_target = np.where(responding & traits.evades, traits.evasion_side * lw, lane_keep)
    y_target = np.clip(y_target, as_float(lane_lo_m), as_float(lane_hi_m))
    # PD law on the lateral offset: natural frequency 1 rad/s, damping ratio ~0.9.
    ay = np.clip(
        1.0 * (y_target - y) - 1.8 * vy,
        -traits.evasion_lat_accel_mps2,
        traits.evasion_lat_accel_mps2,
    )
    return DriverState(stim, felt, ax), DriverCommand(ax, ay, responding)


def steering_interaction(
    delta_intent_rad: ArrayLike,
    guidance_torque_nm: ArrayLike,
    arm_stiffness_nm_per_rad: ArrayLike,
    steering_stiffness_nm_per_rad: float,
) -> tuple[FloatArray, FloatArray]:
    """Quasi-static steering column: (steering-wheel angle [rad], driver torque [N m]).

    delta = delta_i + tau_das / (k_s + K_arm) and tau_c = k_s delta_i - K_arm tau_das /
    (k_s + K_arm), so that tau_c + tau_das = k_s delta.
    """
    di = as_float(delta_intent_rad)
    tau = as_float(guidance_torque_nm)
    k_arm = as_float(arm_stiffness_nm_per_rad)
    k_s = steering_stiffness_nm_per_rad
    share = tau / (k_s + k_arm)
    return (
        np.asarray(di + share, dtype=np.float64),
        np.asarray(k_s * di - k_arm * share, dtype=np.float64),
    )
