"""Longitudinal kinematics with no reversing, and the exact piecewise contact time.

A vehicle with speed v [m/s] and constant acceleration a [m/s^2] that brakes (a < 0) stops at
t = v / |a| and stays stopped: no prediction here ever moves a vehicle backwards.
"""

from __future__ import annotations

import numpy as np

from assist._types import ArrayLike, FloatArray, as_float


def stop_time(v_mps: ArrayLike, a_mps2: ArrayLike) -> FloatArray:
    """Time [s] until a vehicle at speed v under constant acceleration a stops.

    0 for a vehicle already at rest that is not accelerating; inf for one that never stops.
    """
    v = np.maximum(as_float(v_mps), 0.0)
    a = as_float(a_mps2)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(a < 0.0, v / -a, np.inf)
    return np.asarray(np.where((v <= 0.0) & (a <= 0.0), 0.0, t), dtype=np.float64)


def advance(v_mps: ArrayLike, a_mps2: ArrayLike, t_s: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Displacement [m] and speed [m/s] after t_s under constant acceleration, never reversing."""
    v = np.maximum(as_float(v_mps), 0.0)
    a = as_float(a_mps2)
    t_stop = stop_time(v, a)
    t_req = as_float(t_s)
    t = np.minimum(t_req, t_stop)
    dx = v * t + 0.5 * a * t * t
    # Past the stop event the speed is exactly zero (no rounding residue of v + a t).
    v_t = np.where(t_req >= t_stop, 0.0, np.maximum(v + a * t, 0.0))
    return np.asarray(dx, dtype=np.float64), np.asarray(v_t, dtype=np.float64)


def _segment_root(gap_m: FloatArray, vr_mps: FloatArray, ar_mps2: FloatArray) -> FloatArray:
    """First s >= 0 with gap - vr s - ar s^2 / 2 = 0 (inf when none), via the stable root.

    The root 2 gap / (vr + sqrt(vr^2 + 2 ar gap)) avoids the cancellation of the textbook form
    when ar is small.
    """
    disc = vr_mps * vr_mps + 2.0 * ar_mps2 * gap_m
    den = vr_mps + np.sqrt(np.maximum(disc, 0.0))
    ok = (disc >= 0.0) & (den > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(ok, 2.0 * gap_m / den, np.inf)
    return np.asarray(np.where(gap_m <= 0.0, 0.0, s), dtype=np.float64)


def contact_time(
    gap_m: ArrayLike,
    vf_mps: ArrayLike,
    af_mps2: ArrayLike,
    vp_mps: ArrayLike,
    ap_mps2: ArrayLike,
) -> FloatArray:
    """First time [s] at which the gap D = xp - xf reaches zero, both accelerations held.

    Each braking vehicle stops and stays stopped, so the relative motion is quadratic on at most
    three segments separated by the two stop events; the root is solved exactly on each segment
    (no time stepping). 0 when the gap is already closed, inf when it never closes.
    """
    gap = as_float(gap_m)
    vf = np.maximum(as_float(vf_mps), 0.0)
    vp = np.maximum(as_float(vp_mps), 0.0)
    af = as_float(af_mps2)
    ap = as_float(ap_mps2)
    gap, vf, vp, af, ap = np.broadcast_arrays(gap, vf, vp, af, ap)
    tsf = stop_time(vf, af)
    tsp = stop_time(vp, ap)
    t_mid = np.minimum(tsf, tsp)
    t_last = np.maximum(tsf, tsp)
    result = np.full(gap.shape, np.inf)
    # Segment 0 starts now, at the initial state (a vehicle at rest with a <= 0 has ts = 0).
    af0 = np.where(tsf <= 0.0, 0.0, af)
    ap0 = np.where(tsp <= 0.0, 0.0, ap)
    s = _segment_root(gap, vf - vp, af0 - ap0)
    result = np.where(s <= t_mid, s, result)
    for t0, t1 in ((t_mid, t_last), (t_last, np.full(gap.shape, np.inf))):
        reached = np.isfinite(t0) & np.isinf(result)
        if not reached.any():
            break
        t0_finite = np.where(reached, t0, 0.0)
        # State at the segment start (exact; past its stop event a vehicle is at rest).
        tf = np.minimum(t0_finite, tsf)
        tp = np.minimum(t0_finite, tsp)
        stopped_f = t0_finite >= tsf
        stopped_p = t0_finite >= tsp
        d0 = gap - (vf * tf + 0.5 * af * tf * tf) + (vp * tp + 0.5 * ap * tp * tp)
        vf0 = np.where(stopped_f, 0.0, np.maximum(vf + af * t0_finite, 0.0))
        vp0 = np.where(stopped_p, 0.0, np.maximum(vp + ap * t0_finite, 0.0))
        ar0 = np.where(stopped_f, 0.0, af) - np.where(stopped_p, 0.0, ap)
        length = np.where(reached, t1 - t0_finite, -1.0)
        s = _segment_root(d0, vf0 - vp0, ar0)
        hit = reached & (s <= length)
        result = np.where(hit, t0 + s, result)
    return result
