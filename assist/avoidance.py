"""Automatic brake-and-steer avoidance: the per-step decision for a batch of equipped egos.

The law (SPEC.md "Automatic avoidance law"), evaluated afresh every control step:

1. Activation: when the activation index (DCA in the report's numerical study, ODCA in its
   later experiments; both are the same closed form evaluated with the leader's measured
   acceleration) exceeds ``activation_factor * mu * g`` (1.0 in the numerical study, 0.95 in the
   experiments), braking alone can no longer avoid the collision: the longitudinal command is 0.
2. Steering: among the directions that are *feasible* (|LACA| <= mu g and the caller's
   free-space mask says the target space is free), the one with the smaller |LACA| is chosen and
   its LACA is the target lateral acceleration. Once a side is chosen it is kept while it stays
   feasible (a flip mid-manoeuvre would undo the lateral motion already gained); if it becomes
   infeasible and the other side is feasible, the law switches.
3. If no direction is feasible, the ego brakes at the friction limit (-mu g, ay = 0): this
   fallback is fleetsafe's, not the report's. In traffic it also holds the lane
   (`lane_hold_brake`): straight on, a car that had turned toward a side no longer free kept
   its heading and drove off the road.
4. The intervention ends when the ego's front passes the leader's rear (xr >= 0) or the ego
   loses its leader; control returns to the driver. While it runs, driver brake and throttle
   inputs are ignored (the caller applies ``ax_cmd``/``ay_cmd`` instead of the driver's).

Every command is saturated onto the friction circle (lateral priority).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from assist._types import ArrayLike, BoolArray, FloatArray, IntArray, as_float
from assist.constants import G_MPS2
from assist.friction import saturate


class Side(enum.IntEnum):
    """Avoidance direction; the value is the sign of the lateral acceleration (left +)."""

    NONE = 0
    RIGHT = -1
    LEFT = 1


class Mode(enum.IntEnum):
    """Who controls the vehicle this step."""

    MANUAL = 0
    GUIDANCE = 1
    AUTO_STEER = 2
    AUTO_BRAKE = 3


class ActivationIndex(enum.Enum):
    """Which index the activation level is compared to (the report used both)."""

    DCA = "dca"
    ODCA = "odca"


@dataclass(frozen=True)
class AvoidanceParams:
    """Parameters of the automatic avoidance law."""

    activation_index: ActivationIndex = ActivationIndex.ODCA
    """Index compared with the activation level (DCA: numerical study; ODCA: experiments)."""
    activation_factor: float = 0.95
    """Activation level as a fraction of mu g [-] (1.0 numerical study, 0.95 experiments)."""

    def __post_init__(self) -> None:
        if not 0.1 <= self.activation_factor <= 2.0:
            raise ValueError(
                f"activation_factor must be in [0.1, 2.0] (fraction of mu g), "
                f"got {self.activation_factor}"
            )

    @classmethod
    def numerical_study(cls) -> AvoidanceParams:
        """The report's first numerical study: DCA > mu g."""
        return cls(activation_index=ActivationIndex.DCA, activation_factor=1.0)

    @classmethod
    def experiments(cls) -> AvoidanceParams:
        """The report's simulator experiments: ODCA > 0.95 mu g."""
        return cls(activation_index=ActivationIndex.ODCA, activation_factor=0.95)


class AvoidanceCommand(NamedTuple):
    """Result of one step of the law for a batch; each field has shape (n,)."""

    active: BoolArray
    """The automatic intervention is running after this step (latched state to pass back)."""
    started: BoolArray
    """The intervention started at this step."""
    ended: BoolArray
    """The intervention ended at this step (ego passed the leader, or leader lost)."""
    side: IntArray
    """Chosen side (Side values); NONE when braking or inactive. Pass back next step."""
    mode: IntArray
    """Mode values: MANUAL, AUTO_STEER or AUTO_BRAKE."""
    ax_cmd_mps2: FloatArray
    """Longitudinal acceleration command [m/s^2] (meaningful where active)."""
    ay_cmd_mps2: FloatArray
    """Target lateral acceleration [m/s^2] (meaningful where active)."""


def avoidance_step(
    *,
    active: ArrayLike,
    side: ArrayLike,
    index_mps2: ArrayLike,
    laca_right_mps2: ArrayLike,
    laca_left_mps2: ArrayLike,
    xr_m: ArrayLike,
    mu: ArrayLike,
    has_leader: ArrayLike = True,
    free_right: ArrayLike = True,
    free_left: ArrayLike = True,
    params: AvoidanceParams = AvoidanceParams(),
) -> AvoidanceCommand:
    """One step of the automatic avoidance law for a batch of equipped egos.

    ``active`` and ``side`` are the state returned by the previous step (False / Side.NONE at
    start). ``index_mps2`` is the activation index (DCA or ODCA, per ``params``),
    ``free_right`` / ``free_left`` are the caller's adjacent-space masks (True where that side is
    free of vehicles in conflict; the report's road had no other traffic, so they default True).
    """
    index = as_float(index_mps2)
    right = as_float(laca_right_mps2)
    left = as_float(laca_left_mps2)
    limit = as_float(mu) * G_MPS2
    active_prev = np.asarray(active, dtype=np.bool_)
    side_prev = np.asarray(side, dtype=np.int8)
    leader = np.asarray(has_leader, dtype=np.bool_)
    passed = as_float(xr_m) >= 0.0
    shape = np.broadcast_shapes(index.shape, right.shape, active_prev.shape, limit.shape)

    started = ~active_prev & leader & ~passed & (index > params.activation_factor * limit)
    running = (active_prev | started) & leader & ~passed
    ended = active_prev & ~running

    ok_right = (np.abs(right) <= limit) & np.asarray(free_right, dtype=np.bool_)
    ok_left = (np.abs(left) <= limit) & np.asarray(free_left, dtype=np.bool_)
    prefer_right = np.abs(right) <= np.abs(left)
    fresh = np.where(
        ok_right & ok_left,
        np.where(prefer_right, Side.RIGHT, Side.LEFT),
        np.where(ok_right, Side.RIGHT, np.where(ok_left, Side.LEFT, Side.NONE)),
    )
    keep = ((side_prev == Side.RIGHT) & ok_right) | ((side_prev == Side.LEFT) & ok_left)
    chosen = np.where(keep, side_prev, fresh)
    chosen = np.where(running, chosen, Side.NONE).astype(np.int8)

    steer = chosen != Side.NONE
    ay = np.where(chosen == Side.RIGHT, right, np.where(chosen == Side.LEFT, left, 0.0))
    ax = np.where(running & ~steer, -limit, 0.0)
    ax, ay = saturate(ax, ay, np.broadcast_to(as_float(mu), shape), lateral_priority=True)
    ax = np.where(running, ax, 0.0)
    ay = np.where(running, ay, 0.0)
    mode = np.where(running, np.where(steer, Mode.AUTO_STEER, Mode.AUTO_BRAKE), Mode.MANUAL).astype(
        np.int8
    )
    return AvoidanceCommand(
        active=np.broadcast_to(running, shape).copy(),
        started=np.broadcast_to(started, shape).copy(),
        ended=np.broadcast_to(ended, shape).copy(),
        side=np.broadcast_to(chosen, shape).copy(),
        mode=np.broadcast_to(mode, shape).copy(),
        ax_cmd_mps2=np.broadcast_to(ax, shape).astype(np.float64),
        ay_cmd_mps2=np.broadcast_to(ay, shape).astype(np.float64),
    )


HOLD_LATERAL_SHARE = 0.5
"""Largest lateral acceleration the lane-holding brake fallback uses, as a share of mu g [-]:
the braking keeps at least sqrt(1 - 0.5^2) = 87 % of mu g."""


def lane_hold_brake(
    offset_m: ArrayLike,
    lateral_velocity_mps: ArrayLike,
    lane_lo_m: ArrayLike,
    lane_hi_m: ArrayLike,
    lane_width_m: ArrayLike,
    mu: ArrayLike,
) -> tuple[FloatArray, FloatArray]:
    """The brake fallback holding the lane: (ax [m/s^2], ay [m/s^2, left +]).

    The lateral target is the centre of the lane the front is in now (not the one it is
    heading into: that may be the lane whose side just closed), kept between the centres of the
    road's outermost lanes ``lane_lo_m`` / ``lane_hi_m``; ``offset_m`` is the front's lateral
    offset from the lane it started in. The law is the driver model's lane keeping PD (1 rad/s,
    damping ~0.9), its lateral acceleration at most ``HOLD_LATERAL_SHARE`` mu g; the braking is
    what the friction circle leaves (`assist.friction.saturate`, lateral priority). At a lane
    centre, heading along the road, it is the plain fallback's (-mu g, 0).
    """
    y = as_float(offset_m)
    vy = as_float(lateral_velocity_mps)
    lim = as_float(mu) * G_MPS2
    lw = as_float(lane_width_m)
    centre = np.clip(np.rint(y / lw) * lw, lane_lo_m, lane_hi_m)
    share = HOLD_LATERAL_SHARE * lim
    ay = np.clip(1.0 * (centre - y) - 1.8 * vy, -share, share)
    return saturate(-lim, ay, mu, lateral_priority=True)
