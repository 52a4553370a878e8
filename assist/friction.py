"""Tyre friction circle: workload, utilisation and saturation of a commanded acceleration.

With the whole car as one wheel, Fx = m ax, Fy = m ay and Fz = m g, so the tyre force stays
unsaturated while sqrt(ax^2 + ay^2) <= mu g.
"""

from __future__ import annotations

import numpy as np

from assist._types import ArrayLike, FloatArray, as_float
from assist.constants import G_MPS2


def workload(ax_mps2: ArrayLike, ay_mps2: ArrayLike) -> FloatArray:
    """Tyre workload W = sqrt(Fx^2 + Fy^2) / Fz [-] (independent of mu)."""
    return np.asarray(np.hypot(as_float(ax_mps2), as_float(ay_mps2)) / G_MPS2, dtype=np.float64)


def utilisation(ax_mps2: ArrayLike, ay_mps2: ArrayLike, mu: ArrayLike) -> FloatArray:
    """Friction utilisation eta = sqrt(ax^2 + ay^2) / (mu g) [-]; <= 1 means unsaturated."""
    return np.asarray(workload(ax_mps2, ay_mps2) / as_float(mu), dtype=np.float64)


def friction_limit(mu: ArrayLike) -> FloatArray:
    """The friction circle's radius mu g [m/s^2], a hair inside (4 ulp), so that
    `utilisation` of an acceleration of this magnitude is <= 1 exactly."""
    return np.asarray(as_float(mu) * G_MPS2 * (1.0 - 4.0 * np.finfo(np.float64).eps))


def saturate(
    ax_mps2: ArrayLike, ay_mps2: ArrayLike, mu: ArrayLike, *, lateral_priority: bool = False
) -> tuple[FloatArray, FloatArray]:
    """Bring a commanded (ax, ay) [m/s^2] inside the friction circle of radius mu g.

    Default: radial scaling (the direction of the command is kept). With lateral_priority the
    lateral command is kept (clipped to mu g) and the longitudinal one gets what is left,
    which is what an avoidance manoeuvre wants. Commands already inside are returned unchanged.
    """
    ax = as_float(ax_mps2)
    ay = as_float(ay_mps2)
    limit = friction_limit(mu)
    if lateral_priority:
        ay_s = np.clip(ay, -limit, limit)
        ax_room = np.sqrt(np.maximum(limit * limit - ay_s * ay_s, 0.0))
        return np.asarray(np.clip(ax, -ax_room, ax_room), dtype=np.float64), np.asarray(
            ay_s, dtype=np.float64
        )
    norm = np.hypot(ax, ay)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        scale = np.where(norm > limit, (limit / norm) * (1.0 - 4.0 * np.finfo(np.float64).eps), 1.0)
    return np.asarray(ax * scale, dtype=np.float64), np.asarray(ay * scale, dtype=np.float64)
