"""Compiled forms of `assist` functions (and of the run's event geometry) for the run's hot
path, equal to them bit for bit.

`assist/` states the physics in numpy over arrays of vehicles. Where a function is called on
a handful of vehicles many times a step, numpy's per-call cost (~1 us an operation) is the
whole cost: `assist.vehicle.bicycle_step` makes ~700 numpy calls a control step (20 explicit
sub-steps of ~35 operations) on the 4-8 vehicles of a hazard event, ~0.8 ms. Here the same
operations, in the same order, run compiled by numba as one loop over the vehicles per
sub-step: ~25 us a call. Likewise `compute_threat` (contact time, DCA / ODCA, PDCA, LACA,
TTC and THW of a pair in one pass), `avoidance_step` (the automatic avoidance law with its
friction-circle saturation) and `path_and_sides` (each event vehicle's obstacle and free
sides, `service.event_geometry`). The numpy form stays the definition; tests compare the two on
every branch, bit for bit (signed zeros included), and run results do not change.
`control_commands` and `control_measures` are the event vehicles' whole control step around
the bicycle model (`service.traffic.TrafficRun._control_py` is its numpy definition: ~50
numpy calls and ten assist functions, ~0.55 ms a step on 4-8 vehicles, against ~0.3 ms with
these two kernels, the bicycle model on their rows, and what stays with numpy); a test runs
both on dense hazards and compares every event row, sample and run event bit for bit.
That holds for finite inputs (the runs have no others): where a NaN goes in, a NaN comes out
where numpy gives one, but its sign bit may differ when two NaNs meet in one operation.

numba is imported, and the kernels compiled (or loaded from numba's on-disk cache, see
``NUMBA_CACHE_DIR``), on the first call, not at import.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from assist._types import ArrayLike, FloatArray, as_float
from assist.avoidance import (
    HOLD_LATERAL_SHARE,
    AvoidanceCommand,
    AvoidanceParams,
    Mode,
    Side,
)
from assist.constants import G_MPS2
from assist.guidance import CooperationState
from assist.threat import ThreatIndices, ThreatKernels, ThreatParams
from assist.vehicle import (
    KINEMATIC_BELOW_MPS,
    MAX_SUBSTEP_S,
    MAX_WHEEL_ANGLE_RAD,
    BicycleState,
    VehicleParams,
)
from service import event_geometry
from service.event_geometry import PathAndSides


def bicycle_step(
    state: BicycleState,
    ax_cmd_mps2: ArrayLike,
    delta_rad: ArrayLike,
    mu: ArrayLike,
    dt_s: float,
    vehicle: VehicleParams,
) -> BicycleState:
    """`assist.vehicle.bicycle_step`, with the sub-steps compiled: same arguments, same values
    to the last bit; every field has the shape of all inputs broadcast together."""
    fields = [as_float(v) for v in state[:6]]
    mu_a, delta_in, ax_in = as_float(mu), as_float(delta_rad), as_float(ax_cmd_mps2)
    shape = _broadcast_shape({f.shape for f in fields}, mu_a.shape, delta_in.shape, ax_in.shape)
    n = math.prod(shape)

    def flat(a: FloatArray) -> FloatArray:
        # The rows below take a 0-d value or a (n,) vector as they are (numpy's broadcast_to
        # costs more than the whole compiled step on a handful of vehicles).
        if a.shape == shape or a.ndim == 0:
            return a if a.ndim <= 1 else a.reshape(n)
        return np.broadcast_to(a, shape).reshape(n)

    # Six state rows, advanced in place; the seventh receives the lateral acceleration [m/s^2].
    buf = np.empty((7, n), dtype=np.float64)
    for row, f in enumerate(fields):
        buf[row] = flat(f)
    # Per vehicle: longitudinal command [m/s^2], front wheel angle [rad], its tangent (taken
    # here by numpy: libm's tan, which the compiled code would call, differs from numpy's in
    # the last bit for some angles), mu [-], friction limit mu g [m/s^2].
    par = np.empty((5, n), dtype=np.float64)
    par[3] = flat(mu_a)
    np.multiply(par[3], G_MPS2, out=par[4])
    np.clip(flat(delta_in), -MAX_WHEEL_ANGLE_RAD, MAX_WHEEL_ANGLE_RAD, out=par[1])
    np.tan(par[1], out=par[2])
    par[0] = np.clip(flat(ax_in), -par[4], par[4])
    _kernels()["bicycle"](buf, par, *_constants(vehicle, dt_s))
    x, y, psi, vx, vy, r, ay = (buf[i].reshape(shape) for i in range(7))
    ax_eff = (vx - fields[3]) / dt_s
    return BicycleState(x, y, psi, vx, vy, r, np.asarray(ax_eff, np.float64), ay)


def _broadcast_shape(shapes: set[tuple[int, ...]], *more: tuple[int, ...]) -> tuple[int, ...]:
    """np.broadcast_shapes of the shapes, without calling it when there is one shape besides
    scalars' (the usual case here, where it costs more than a compiled kernel)."""
    shapes = shapes.union(more)
    shapes.discard(())
    if len(shapes) <= 1:
        return shapes.pop() if shapes else ()
    return tuple(np.broadcast_shapes(*shapes))


def _flat_inputs(
    *values: ArrayLike, also: tuple[tuple[int, ...], ...] = ()
) -> tuple[list[FloatArray], tuple[int, ...]]:
    """The inputs broadcast together (and with the shapes ``also``, of a caller's other
    inputs) as C-contiguous, writable float64 vectors (one compiled specialisation for every
    caller: numba compiles read-only arrays separately), and the broadcast shape."""
    arrays = [as_float(v) for v in values]
    shape = _broadcast_shape({a.shape for a in arrays}, *also)
    n = math.prod(shape)
    flat = [
        a.reshape(-1)
        if a.shape == shape and a.flags.c_contiguous and a.flags.writeable
        else np.full(n, a)
        if a.ndim == 0
        else np.array(np.broadcast_to(a, shape), dtype=np.float64, order="C").reshape(-1)
        for a in arrays
    ]
    return flat, shape


@functools.lru_cache(maxsize=32)
def _constants(vehicle: VehicleParams, dt_s: float) -> tuple[int, FloatArray]:
    """The number of sub-steps in dt_s (as `assist.vehicle.bicycle_step` counts them) and
    their scalars: h [s], m [kg], I_z [kg m^2], l_f, l_r, L [m], C_f, C_r [N/rad], static
    axle loads F_zf, F_zr [N], kinematic-model speed [m/s]."""
    n_sub = max(1, int(np.ceil(dt_s / MAX_SUBSTEP_S - 1e-9)))
    m, lf, lr, wb = vehicle.mass_kg, vehicle.lf_m, vehicle.lr_m, vehicle.wheelbase_m
    consts = np.array(
        [
            dt_s / n_sub, m, vehicle.yaw_inertia_kgm2, lf, lr, wb,
            vehicle.cf_n_per_rad, vehicle.cr_n_per_rad,
            m * G_MPS2 * lr / wb, m * G_MPS2 * lf / wb, KINEMATIC_BELOW_MPS,
        ],
        dtype=np.float64,
    )  # fmt: skip
    consts.setflags(write=False)
    return n_sub, consts


def _bicycle_substeps(buf: Any, par: Any, n_sub: int, k: Any) -> None:  # pragma: no cover
    """The sub-step loop of `assist.vehicle.bicycle_step` per vehicle, operation for operation
    (runs compiled).

    numpy's maximum / minimum return the second operand on ties and propagate NaN, and its
    clip with array bounds is minimum(maximum(x, lo), hi); `_max`, `_min` and `_clip` do the
    same, so signed zeros come out as numpy's do (and NaN where numpy gives NaN).
    """
    h, m, iz, lf, lr, wb, cf, cr = k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7]
    fz_f, fz_r, v_kin = k[8], k[9], k[10]
    for i in range(buf.shape[1]):
        x, y, psi = buf[0, i], buf[1, i], buf[2, i]
        vx, vy, r = buf[3, i], buf[4, i], buf[5, i]
        ay_sum = 0.0
        cmd, d, tan_d, mu_i, lim = par[0, i], par[1, i], par[2, i], par[3, i], par[4, i]
        cap_f, cap_r = mu_i * fz_f, mu_i * fz_r
        for _ in range(n_sub):
            ax = 0.0 if (vx <= 0.0 and cmd <= 0.0) else cmd
            fx_f = m * ax * lr / wb
            fx_r = m * ax * lf / wb
            v_safe = _max(vx, v_kin)
            fyf = cf * (d - (vy + lf * r) / v_safe)
            fyr = -cr * (vy - lr * r) / v_safe
            n_f = math.sqrt(fx_f * fx_f + fyf * fyf)
            n_r = math.sqrt(fx_r * fx_r + fyr * fyr)
            s_f = cap_f / n_f if n_f > cap_f else 1.0
            s_r = cap_r / n_r if n_r > cap_r else 1.0
            fyf, fyr = fyf * s_f, fyr * s_r
            ax_dyn = (fx_f * s_f + fx_r * s_r) / m if (s_f < 1.0 or s_r < 1.0) else ax
            ay_dyn = (fyf + fyr) / m
            vy_dot = ay_dyn - v_safe * r
            r_dot = (lf * fyf - lr * fyr) / iz
            ay_room = math.sqrt(_max(lim * lim - ax * ax, 0.0))
            vx_floor = _max(vx, 1e-3)
            r_kin = _clip(vx * tan_d / wb, -ay_room / vx_floor, ay_room / vx_floor)
            if vx >= v_kin:  # dynamic single track
                vy_new, r_new = vy + h * vy_dot, r + h * r_dot
                ay_sum, ax_used = ay_sum + ay_dyn, ax_dyn
            else:  # kinematic single track
                vy_new, r_new = r_kin * lr, r_kin
                ay_sum, ax_used = ay_sum + vx * r_kin, ax
            vx_new = _max(vx + h * ax_used, 0.0)
            c, s = math.cos(psi), math.sin(psi)
            x = x + h * (vx * c - vy * s)
            y = y + h * (vx * s + vy * c)
            psi = psi + h * r
            vx, vy, r = vx_new, vy_new, r_new
        buf[0, i], buf[1, i], buf[2, i] = x, y, psi
        buf[3, i], buf[4, i], buf[5, i], buf[6, i] = vx, vy, r, ay_sum / n_sub


def contact_time(
    gap_m: ArrayLike, vf_mps: ArrayLike, af_mps2: ArrayLike, vp_mps: ArrayLike, ap_mps2: ArrayLike
) -> FloatArray:
    """`assist.kinematics.contact_time`, compiled (same values to the last bit)."""
    flat, shape = _flat_inputs(gap_m, vf_mps, af_mps2, vp_mps, ap_mps2)
    out = np.empty(flat[0].size)
    _kernels()["contact"](*flat, out)
    return out.reshape(shape)


def dca(
    xr_m: ArrayLike,
    vf_mps: ArrayLike,
    vp_mps: ArrayLike,
    af_mps2: ArrayLike,
    ap_mps2: ArrayLike,
    *,
    delay_s: float,
    cap_mps2: float,
    contact_time_s: ArrayLike | None = None,
) -> FloatArray:
    """`assist.threat.dca`, compiled (same values to the last bit); the contact time is
    computed in the same pass unless given. ``delay_s`` and ``cap_mps2`` are scalars here
    (as `compute_threat` and `pdca` pass them)."""
    given = contact_time_s is not None
    t_c = contact_time_s if contact_time_s is not None else 0.0
    flat, shape = _flat_inputs(xr_m, vf_mps, vp_mps, af_mps2, ap_mps2, t_c)
    out = np.empty(flat[0].size)
    _kernels()["dca"](*flat, given, float(delay_s), float(cap_mps2), out)
    return out.reshape(shape)


_DEFAULT_AVOIDANCE = AvoidanceParams()
_DEFAULT_THREAT = ThreatParams()
_ROOM = 1.0 - 4.0 * np.finfo(np.float64).eps
"""`assist.friction.saturate`'s margin inside the friction circle (the same float)."""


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
    params: AvoidanceParams = _DEFAULT_AVOIDANCE,
) -> AvoidanceCommand:
    """`assist.avoidance.avoidance_step`, compiled: same arguments, same values to the last bit;
    every field has the shape of all inputs broadcast together."""
    others = (active, side, has_leader, free_right, free_left)
    floats, shape = _flat_inputs(
        index_mps2, laca_right_mps2, laca_left_mps2, xr_m, mu,
        also=tuple(np.shape(a) for a in others),
    )  # fmt: skip
    n = floats[0].size

    def flat(a: ArrayLike, dtype: Any) -> Any:
        v = np.asarray(a, dtype=dtype)
        if v.shape != shape:
            v = np.broadcast_to(v, shape)
        return np.ascontiguousarray(v).reshape(n)

    was = flat(active, np.bool_)
    side_in = flat(side, np.int8)
    started = np.empty(n, dtype=np.bool_)
    running = np.empty(n, dtype=np.bool_)
    ints = np.empty((2, n), dtype=np.int8)  # side, mode
    out = np.empty((2, n), dtype=np.float64)  # ax, ay commands [m/s^2]
    _kernels()["avoidance"](
        *floats, was, flat(has_leader, np.bool_), flat(free_right, np.bool_),
        flat(free_left, np.bool_), side_in, started, running, ints, out,
        float(params.activation_factor), G_MPS2, _ROOM,
    )  # fmt: skip
    return AvoidanceCommand(
        active=running.reshape(shape),
        started=started.reshape(shape),
        ended=(was & ~running).reshape(shape),
        side=ints[0].reshape(shape),
        mode=ints[1].reshape(shape),
        ax_cmd_mps2=out[0].reshape(shape),
        ay_cmd_mps2=out[1].reshape(shape),
    )


def _avoidance_kernel(
    index: Any,
    right: Any,
    left: Any,
    xr: Any,
    mu: Any,
    active: Any,
    has_leader: Any,
    free_right: Any,
    free_left: Any,
    side: Any,
    started_out: Any,
    running: Any,
    ints: Any,
    out: Any,
    factor: float,
    g: float,
    room: float,
) -> None:  # pragma: no cover - runs compiled
    """`assist.avoidance.avoidance_step` per ego, operation for operation (with
    `assist.friction.saturate`'s lateral-priority branch)."""
    none, r_side, l_side = _SIDE_NONE, _SIDE_RIGHT, _SIDE_LEFT
    for i in range(index.size):
        limit = mu[i] * g
        was, leader = active[i], has_leader[i]
        passed = xr[i] >= 0.0
        started = (not was) and leader and (not passed) and (index[i] > factor * limit)
        run = (was or started) and leader and (not passed)
        ok_r = (abs(right[i]) <= limit) and free_right[i]
        ok_l = (abs(left[i]) <= limit) and free_left[i]
        if ok_r and ok_l:
            fresh = r_side if abs(right[i]) <= abs(left[i]) else l_side
        elif ok_r:
            fresh = r_side
        elif ok_l:
            fresh = l_side
        else:
            fresh = none
        prev = side[i]
        keep = (prev == r_side and ok_r) or (prev == l_side and ok_l)
        chosen = prev if keep else fresh
        if not run:
            chosen = none
        steer = chosen != none
        ay = right[i] if chosen == r_side else (left[i] if chosen == l_side else 0.0)
        ax = -limit if (run and not steer) else 0.0
        ax_s, ay_s = _inside_lateral(ax, ay, mu[i] * g * room)
        out[0, i] = ax_s if run else 0.0
        out[1, i] = ay_s if run else 0.0
        started_out[i] = started
        running[i] = run
        ints[0, i] = chosen
        if run:
            ints[1, i] = _MODE_STEER if steer else _MODE_BRAKE
        else:
            ints[1, i] = _MODE_MANUAL


_SIDE_NONE, _SIDE_RIGHT, _SIDE_LEFT = int(Side.NONE), int(Side.RIGHT), int(Side.LEFT)
_MODE_MANUAL, _MODE_STEER = int(Mode.MANUAL), int(Mode.AUTO_STEER)
_MODE_BRAKE = int(Mode.AUTO_BRAKE)
_COOP_AGREED = int(CooperationState.DRIVER_LEADS_AGREED)
_COOP_CONFLICT = int(CooperationState.CONFLICT)
_COOP_SYSTEM = int(CooperationState.SYSTEM_LEADS)
_COOP_NONE = int(CooperationState.NO_LEAD)


KERNELS = ThreatKernels(contact_time=contact_time, dca=dca)
"""The compiled contact time and DCA, for `assist.threat.compute_threat(..., kernels=KERNELS)`
(and ``pdca(..., dca_fn=dca)``)."""


def _stop_time_py(v: float, a: float) -> float:  # pragma: no cover - runs compiled
    """`assist.kinematics.stop_time` of one vehicle."""
    v = _max(v, 0.0)
    t = v / -a if a < 0.0 else math.inf
    return 0.0 if (v <= 0.0 and a <= 0.0) else t


def _segment_root_py(gap: float, vr: float, ar: float) -> float:  # pragma: no cover
    """`assist.kinematics._segment_root` of one pair."""
    disc = vr * vr + 2.0 * ar * gap
    den = vr + math.sqrt(_max(disc, 0.0))
    s = 2.0 * gap / den if (disc >= 0.0 and den > 0.0) else math.inf
    return 0.0 if gap <= 0.0 else s


def _contact_one_py(
    gap: float, vf: float, af: float, vp: float, ap: float
) -> float:  # pragma: no cover - runs compiled
    """`assist.kinematics.contact_time` of one pair, operation for operation."""
    vf = _max(vf, 0.0)
    vp = _max(vp, 0.0)
    tsf = _stop_time(vf, af)
    tsp = _stop_time(vp, ap)
    t_mid = _min(tsf, tsp)
    t_last = _max(tsf, tsp)
    af0 = 0.0 if tsf <= 0.0 else af
    ap0 = 0.0 if tsp <= 0.0 else ap
    s = _segment_root(gap, vf - vp, af0 - ap0)
    result = s if s <= t_mid else math.inf
    for seg in range(2):
        t0 = t_mid if seg == 0 else t_last
        t1 = t_last if seg == 0 else math.inf
        # A pair not reaching this segment's start does not reach the next one either.
        if not (math.isfinite(t0) and math.isinf(result)):
            break
        tf = _min(t0, tsf)
        tp = _min(t0, tsp)
        stopped_f = t0 >= tsf
        stopped_p = t0 >= tsp
        d0 = gap - (vf * tf + 0.5 * af * tf * tf) + (vp * tp + 0.5 * ap * tp * tp)
        vf0 = 0.0 if stopped_f else _max(vf + af * t0, 0.0)
        vp0 = 0.0 if stopped_p else _max(vp + ap * t0, 0.0)
        ar0 = (0.0 if stopped_f else af) - (0.0 if stopped_p else ap)
        s = _segment_root(d0, vf0 - vp0, ar0)
        if s <= t1 - t0:
            result = t0 + s
    return result


def _contact_kernel(gap: Any, vf: Any, af: Any, vp: Any, ap: Any, out: Any) -> None:
    for i in range(out.size):  # pragma: no cover - runs compiled
        out[i] = _contact_one(gap[i], vf[i], af[i], vp[i], ap[i])


def _advance_py(v: float, a: float, t_req: float) -> tuple[float, float]:  # pragma: no cover
    """`assist.kinematics.advance` of one vehicle."""
    v = _max(v, 0.0)
    t_stop = _stop_time(v, a)
    t = _min(t_req, t_stop)
    dx = v * t + 0.5 * a * t * t
    v_t = 0.0 if t_req >= t_stop else _max(v + a * t, 0.0)
    return dx, v_t


def _dca_one_py(
    xr: float,
    vf_in: float,
    vp_in: float,
    a_f: float,
    a_p: float,
    t_c_in: float,
    given: bool,
    delay: float,
    cap: float,
) -> float:  # pragma: no cover - runs compiled
    """`assist.threat.dca` of one pair, operation for operation (the branches numpy computes
    everywhere and selects with where are computed here only where selected: the same IEEE
    operations, so the same values); the contact time is ``t_c_in`` if ``given``."""
    vf = _max(vf_in, 0.0)
    vp = _max(vp_in, 0.0)
    gap = -xr
    dxf, vf_t = _advance(vf, a_f, delay)
    dxp, vp_t = _advance(vp, a_p, delay)
    gap_t = gap - dxf + dxp
    t_c = t_c_in if given else _contact_one(gap, vf, a_f, vp, a_p)
    vr_t = vf_t - vp_t
    dec_p = -a_p
    if t_c <= delay or gap_t <= 0.0:
        res = cap
    elif vf_t <= 0.0:
        res = 0.0
    elif a_p >= 0.0:
        vr_pos = _max(vr_t, 0.0)
        res = vr_pos * vr_pos / (2.0 * gap_t) - a_p
    elif vr_t > 0.0 and 2.0 * gap_t * dec_p <= vr_t * vp_t:
        res = vr_t * vr_t / (2.0 * gap_t) + dec_p
    else:
        s_p = vp_t * vp_t / (2.0 * dec_p)
        res = vf_t * vf_t / (2.0 * (gap_t + s_p))
    return _clip(res, -cap, cap)


def monitor_indices(
    gap_m: FloatArray,
    vf_mps: FloatArray,
    vp_mps: FloatArray,
    af_mps2: FloatArray,
    ap_mps2: FloatArray,
    params: ThreatParams,
    ttc_hist: np.ndarray,
) -> tuple[FloatArray, FloatArray, FloatArray, float | None]:
    """`service.traffic.monitor_odca_ttc` (ODCA, TTC and contact time [m/s^2, s, s] of
    same-lane pairs) and the run's statistics of them in one compiled pass: ``ttc_hist``
    (201 int64 bins of 0.05 s, the last for 10 s and more) counts the TTC of every pair with a
    positive gap, and the result's last item is the largest ODCA among those (NaN if one is
    NaN, as numpy's max gives it; None when no gap is positive). The same values to the last
    bit, and the same counts, as the numpy form."""
    n = gap_m.size
    out = np.empty((3, n))
    stat = np.empty(2)
    _kernels()["monitor"](
        gap_m, vf_mps, vp_mps, af_mps2, ap_mps2, float(params.delay_brake_s),
        float(params.cap_mps2), out, ttc_hist, stat,
    )  # fmt: skip
    return out[0], out[1], out[2], (float(stat[1]) if stat[0] > 0.0 else None)


def footprints_overlap(
    xa_m: FloatArray,
    ya_m: FloatArray,
    psi_a_rad: FloatArray,
    length_a_m: FloatArray,
    width_a_m: FloatArray,
    xb_m: FloatArray,
    yb_m: FloatArray,
    psi_b_rad: FloatArray,
    length_b_m: FloatArray,
    width_b_m: FloatArray,
) -> np.ndarray:
    """`assist.geometry.footprints_overlap` of pairs (ten (m,) arrays, rectangle A of pair i
    against rectangle B of pair i), compiled: the same values to the last bit. numpy takes the
    headings' cosines and sines (once each, where the numpy form takes them 8 times), the
    kernel the separating-axis test."""
    xa, ya, pa, la, wa, xb, yb, pb, lb, wb = (
        np.ascontiguousarray(a, dtype=np.float64)
        for a in (xa_m, ya_m, psi_a_rad, length_a_m, width_a_m, xb_m, yb_m, psi_b_rad,
                  length_b_m, width_b_m)
    )  # fmt: skip
    trig = np.empty((4, xa.size))
    np.cos(pa, out=trig[0])
    np.sin(pa, out=trig[1])
    np.cos(pb, out=trig[2])
    np.sin(pb, out=trig[3])
    out = np.empty(xa.size, dtype=np.bool_)
    _kernels()["footprints"](xa, ya, la, wa, xb, yb, lb, wb, trig, out)
    return out


def _footprints_kernel(
    xa: Any,
    ya: Any,
    la: Any,
    wa: Any,
    xb: Any,
    yb: Any,
    lb: Any,
    wb: Any,
    trig: Any,
    out: Any,
) -> None:  # pragma: no cover - runs compiled
    for i in range(xa.size):
        ca, sa, cb, sb = trig[0, i], trig[1, i], trig[2, i], trig[3, i]
        hla, hwa, hlb, hwb = 0.5 * la[i], 0.5 * wa[i], 0.5 * lb[i], 0.5 * wb[i]
        dx, dy = xb[i] - xa[i], yb[i] - ya[i]
        ok = True
        # The axes in the numpy form's order: A's (cos, sin), (-sin, cos), then B's.
        for axis in range(4):
            c, s = (ca, sa) if axis < 2 else (cb, sb)
            if axis % 2 == 0:
                ux, uy = c, s
            else:
                ux, uy = -s, c
            dist = abs(dx * ux + dy * uy)
            reach_a = hla * abs(ux * ca + uy * sa) + hwa * abs(-ux * sa + uy * ca)
            reach_b = hlb * abs(ux * cb + uy * sb) + hwb * abs(-ux * sb + uy * cb)
            ok = ok and dist < reach_a + reach_b
        out[i] = ok


def contact_candidates(
    x_m: FloatArray,
    y_m: FloatArray,
    hx: FloatArray,
    hy: FloatArray,
    length_m: FloatArray,
    ego_row: np.ndarray,
    ego_length_m: FloatArray,
    skip: np.ndarray,
) -> tuple[FloatArray, FloatArray, np.ndarray, np.ndarray]:
    """`service.event_geometry.contact_candidates` compiled (one pass over the vehicles per
    controlled vehicle, no (K, N) arrays): the same centres to the last bit, the same pairs in
    the same order (a pair at the search's edge may differ in the distance's last bit; no
    overlap lies there: see `CONTACT_SEARCH_MARGIN_M`)."""
    veh = [np.ascontiguousarray(a, dtype=np.float64) for a in (x_m, y_m, hx, hy, length_m)]
    rows = np.ascontiguousarray(ego_row, dtype=np.int64)
    ego_len = np.ascontiguousarray(ego_length_m, dtype=np.float64)
    n, k = veh[0].size, rows.size
    cxy = np.empty((2, n))
    pairs = np.empty((2, k * n), dtype=np.int64)
    m = _kernels()["contacts"](
        *veh, rows, ego_len, np.ascontiguousarray(skip, dtype=np.bool_),
        float(event_geometry.CONTACT_SEARCH_MARGIN_M), cxy, pairs,
    )  # fmt: skip
    return cxy[0], cxy[1], pairs[0, :m], pairs[1, :m]


def _contacts_kernel(
    x: Any,
    y: Any,
    hx: Any,
    hy: Any,
    length: Any,
    rows: Any,
    ego_len: Any,
    skip: Any,
    margin: float,
    cxy: Any,
    pairs: Any,
) -> int:  # pragma: no cover - runs compiled
    n = x.size
    for j in range(n):
        cxy[0, j] = x[j] - 0.5 * length[j] * hx[j]
        cxy[1, j] = y[j] - 0.5 * length[j] * hy[j]
    m = 0
    for i in range(rows.size):
        a = rows[i]
        ax, ay, la = cxy[0, a], cxy[1, a], ego_len[i]
        for j in range(n):
            if j == a or skip[j]:
                continue
            if math.hypot(ax - cxy[0, j], ay - cxy[1, j]) < 0.5 * (la + length[j]) + margin:
                pairs[0, m] = i
                pairs[1, m] = j
                m += 1
    return m


def world_placement(
    x_cg_m: FloatArray,
    y_cg_m: FloatArray,
    psi_rad: FloatArray,
    cg_to_front_m: float,
    o_x_m: FloatArray,
    o_y_m: FloatArray,
    u_x: FloatArray,
    u_y: FloatArray,
    x_now_m: FloatArray,
    y_now_m: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """`service.event_geometry.world_placement` compiled: same arguments ((K,) arrays), same
    values to the last bit."""
    cols = [
        np.ascontiguousarray(a, dtype=np.float64)
        for a in (x_cg_m, y_cg_m, psi_rad, o_x_m, o_y_m, u_x, u_y, x_now_m, y_now_m)
    ]
    out = np.empty((5, cols[0].size))
    _kernels()["placement"](*cols, float(cg_to_front_m), out)
    return out[0], out[1], out[2], out[3], out[4]


def _placement_kernel(
    xcg: Any,
    ycg: Any,
    psi: Any,
    ox: Any,
    oy: Any,
    ux: Any,
    uy: Any,
    x_now: Any,
    y_now: Any,
    dcg: float,
    out: Any,
) -> None:  # pragma: no cover - runs compiled
    for i in range(xcg.size):
        c, s = math.cos(psi[i]), math.sin(psi[i])
        xf = xcg[i] + dcg * c
        yf = ycg[i] + dcg * s
        out[0, i] = ox[i] + xf * ux[i] - yf * uy[i]
        out[1, i] = oy[i] + xf * uy[i] + yf * ux[i]
        out[2, i] = c * ux[i] - s * uy[i]
        out[3, i] = c * uy[i] + s * ux[i]
        d_now = -(x_now[i] - ox[i]) * uy[i] + (y_now[i] - oy[i]) * ux[i]
        out[4, i] = yf - d_now


def hazard_paths(
    state: BicycleState,
    hazard: np.ndarray,
    path: tuple[FloatArray, ...],
    t_next_s: float,
    dt_s: float,
    cg_to_front_m: float,
    stopped_mps: float,
) -> tuple[BicycleState, FloatArray, FloatArray, FloatArray, FloatArray]:
    """`service.traffic.TrafficRun._script_hazard_lateral_py` compiled: the hazard vehicles'
    state on their scripted sideways paths. ``path``: the event table's ``lat_amp``,
    ``lat_period``, ``brake_at``, ``duration``, ``d_start``, ``w_k``, ``w_x0``, ``w_out``
    columns. Returns the new state (every row: the others' unchanged), ``r_path`` and the new
    ``w_k``, ``w_x0``, ``w_out``; the same values to the last bit (numpy takes the arctangent
    of the paths' slopes between the two kernels)."""
    st = np.array(state, dtype=np.float64)  # (8, k): the state's fields in their order
    cols = np.array(path, dtype=np.float64)  # (8, k)
    k = st.shape[1]
    haz = np.ascontiguousarray(hazard, dtype=np.bool_)
    work = np.empty((_HP_ROWS, k))
    flags = np.zeros((2, k), dtype=np.bool_)  # on the weave, stopped on it
    ker = _kernels()
    times = (float(t_next_s), float(dt_s), float(cg_to_front_m), float(stopped_mps))
    ker["paths_a"](st, haz, cols, *times, work, flags)
    psi_path = np.arctan(work[_HP_SLOPE])
    out = np.empty((9, k))
    ker["paths_b"](st, haz, cols, work, flags, psi_path, float(cg_to_front_m), out)
    new = BicycleState(out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7])
    return new, out[8], work[_HP_WK], work[_HP_WX0], work[_HP_WOUT]


(_HP_XF, _HP_YF, _HP_WK, _HP_WX0, _HP_WOUT, _HP_SLOPE, _HP_CURL, _HP_ENV, _HP_SN) = range(9)
_HP_ROWS = 9
"""Rows of `hazard_paths`' work array (its columns' rows of ``path``: 0 ``lat_amp``, 1
``lat_period``, 2 ``brake_at``, 3 ``duration``, 4 ``d_start``, 5 ``w_k``, 6 ``w_x0``, 7
``w_out``; the state's: `BicycleState`'s fields)."""


def _paths_a_kernel(
    st: Any,
    hazard: Any,
    cols: Any,
    t_next: float,
    dt: float,
    dcg: float,
    stopped: float,
    work: Any,
    flags: Any,
) -> None:  # pragma: no cover - runs compiled
    for i in range(st.shape[1]):
        psi, v = st[2, i], st[3, i]
        xf = st[0, i] + dcg * math.cos(psi)
        yf = st[1, i] + dcg * math.sin(psi)
        amp = cols[0, i]
        wk, wx0, wout = cols[5, i], cols[6, i], cols[7, i]
        slope = curl = env = sn = 0.0
        since = t_next - cols[2, i]
        if hazard[i] and amp != 0.0:  # a weave
            if since > 0.0 and wx0 != wx0:  # its origin, once
                t_b = _min(since, dt)
                v_b = _max(v - st[6, i] * t_b, stopped)
                wk = 2.0 * math.pi / (v_b * cols[1, i])
                back = 0.5 * (v + v_b) * t_b + v_b * (since - t_b)
                wx0 = xf - back
            begun = wx0 == wx0
            kk = wk if begun else 1.0
            u = xf - wx0 if begun else 0.0
            if begun and since >= cols[3, i] and math.isinf(wout):
                wout = u
            u_r = math.pi / kk
            g_in, g_in1, g_in2 = _ramp3((u) / u_r, u_r)
            g_out, g_out1, g_out2 = _ramp3((u - wout) / u_r, u_r)
            env = g_in * (1.0 - g_out)
            env1 = g_in1 * (1.0 - g_out) - g_in * g_out1
            env2 = g_in2 * (1.0 - g_out) - 2.0 * g_in1 * g_out1 - g_in * g_out2
            flags[0, i] = begun and v > stopped and u < wout + u_r
            flags[1, i] = v <= stopped
            sn, cs = math.sin(kk * u), math.cos(kk * u)
            slope = amp * (env1 * sn + env * kk * cs)
            curl = amp * (env2 * sn + 2.0 * env1 * kk * cs - env * kk * kk * sn)
        work[_HP_XF, i], work[_HP_YF, i] = xf, yf
        work[_HP_WK, i], work[_HP_WX0, i], work[_HP_WOUT, i] = wk, wx0, wout
        work[_HP_SLOPE, i], work[_HP_CURL, i] = slope, curl
        work[_HP_ENV, i], work[_HP_SN, i] = env, sn


def _paths_b_kernel(
    st: Any,
    hazard: Any,
    cols: Any,
    work: Any,
    flags: Any,
    psi_path: Any,
    dcg: float,
    out: Any,
) -> None:  # pragma: no cover - runs compiled
    for i in range(st.shape[1]):
        out[8, i] = 0.0  # r_path
        if not hazard[i]:
            for f in range(8):
                out[f, i] = st[f, i]
            continue
        v, yf = st[3, i], work[_HP_YF, i]
        p, d_ref, lat = 0.0, yf, 0.0  # straight: its lateral position, along the road
        if flags[0, i]:  # on the weave
            p = psi_path[i]
            slope = work[_HP_SLOPE, i]
            rate = work[_HP_CURL, i] * v * math.cos(p) / (1.0 + slope * slope)
            d_ref = cols[4, i] + cols[0, i] * work[_HP_ENV, i] * work[_HP_SN, i]
            lat = v * rate
            out[8, i] = rate
        elif cols[0, i] != 0.0 and flags[1, i]:  # stopped: the heading it has
            p = st[2, i]
        out[0, i] = work[_HP_XF, i] - dcg * math.cos(p)
        out[1, i] = d_ref - dcg * math.sin(p)
        out[2, i], out[3, i] = p, v
        out[4, i], out[5, i], out[6, i], out[7, i] = 0.0, 0.0, st[6, i], lat


def _ramp3_py(q: float, scale: float) -> tuple[float, float, float]:  # pragma: no cover
    q = 0.0 if q < 0.0 else (1.0 if q > 1.0 else q)  # np.clip with scalar bounds: q itself
    g = q * q * q * (10.0 + q * (6.0 * q - 15.0))
    g1 = 30.0 * q * q * (1.0 - q) * (1.0 - q) / scale
    g2 = 60.0 * q * (1.0 - q) * (1.0 - 2.0 * q) / (scale * scale)
    return g, g1, g2


def _monitor_kernel(
    gap: Any,
    vf: Any,
    vp: Any,
    af: Any,
    ap: Any,
    delay: float,
    cap: float,
    out: Any,
    hist: Any,
    stat: Any,
) -> None:  # pragma: no cover - runs compiled
    n_ok = 0
    top = 0.0
    for i in range(gap.size):
        xr = -gap[i]
        t_c = _contact_one(-xr, vf[i], af[i], vp[i], ap[i])
        odca = _dca_one(xr, vf[i], vp[i], af[i], ap[i], t_c, True, delay, cap)
        g = -xr
        vr = vf[i] - vp[i]
        ttc = g / vr if vr > 0.0 else np.inf
        if g <= 0.0:
            ttc = 0.0
        out[0, i] = odca
        out[1, i] = ttc
        out[2, i] = t_c
        if gap[i] > 0.0:
            if n_ok == 0 or odca != odca or (top == top and odca > top):
                top = odca  # as numpy's max: NaN from the first NaN on
            n_ok += 1
            b = int((ttc if ttc < 1e3 else 1e3) / 0.05)
            hist[b if b < 200 else 200] += 1
    stat[0] = n_ok
    stat[1] = top


def _dca_kernel(
    xr: Any,
    vf_in: Any,
    vp_in: Any,
    af: Any,
    ap: Any,
    t_c_in: Any,
    given: bool,
    delay: float,
    cap: float,
    out: Any,
) -> None:  # pragma: no cover - runs compiled
    """`assist.threat.dca` per pair."""
    for i in range(out.size):
        out[i] = _dca_one(xr[i], vf_in[i], vp_in[i], af[i], ap[i], t_c_in[i], given, delay, cap)


def compute_threat(
    xr_m: ArrayLike,
    yr_m: ArrayLike,
    vf_mps: ArrayLike,
    vp_mps: ArrayLike,
    af_mps2: ArrayLike,
    ap_mps2: ArrayLike,
    vry_mps: ArrayLike,
    ary_mps2: ArrayLike,
    apy_mps2: ArrayLike,
    wf_m: ArrayLike,
    wp_m: ArrayLike,
    params: ThreatParams = _DEFAULT_THREAT,
) -> ThreatIndices:
    """`assist.threat.compute_threat`, compiled as one pass per pair (contact time, DCA / ODCA,
    PDCA, LACA right and left, TTC, THW): same arguments, same values to the last bit."""
    flat, shape = _flat_inputs(
        xr_m, yr_m, vf_mps, vp_mps, af_mps2, ap_mps2, vry_mps, ary_mps2, apy_mps2, wf_m, wp_m
    )
    out = np.empty((6, flat[0].size), dtype=np.float64)
    p = params
    _kernels()["threat"](
        *flat, float(p.delay_brake_s), float(p.delay_steer_s), float(p.cap_mps2),
        float(p.potential_decel_mps2), float(p.lateral_margin_m), out,
    )  # fmt: skip
    o, pd, right, left, ttc_s, thw_s = (out[i].reshape(shape) for i in range(6))
    return ThreatIndices(
        dca=o, odca=o.copy(), pdca=pd, laca_right=right, laca_left=left, ttc=ttc_s, thw=thw_s
    )


_ZEROS = np.zeros(0)
"""Zeros for `lane_pair_threat`'s lateral inputs (grown as needed; never written)."""


def lane_pair_threat(
    gap_m: FloatArray,
    vf_mps: FloatArray,
    vp_mps: FloatArray,
    af_mps2: FloatArray,
    ap_mps2: FloatArray,
    wf_m: FloatArray,
    wp_m: FloatArray,
    params: ThreatParams = _DEFAULT_THREAT,
) -> FloatArray:
    """`compute_threat` of same-lane pairs (``xr_m = -gap_m``, no lateral offset, speed or
    acceleration) given as float64 vectors of one length, as a (6, n) array: DCA (= ODCA),
    PDCA, LACA right and left, TTC and THW, rows in that order. The same kernel on the same
    values as `compute_threat`, without its broadcasting of scalar inputs (~50 us of a
    published step's ~2 monitored rows)."""
    global _ZEROS
    n = gap_m.size
    zeros = _ZEROS  # this call's: another thread may grow the shared one meanwhile
    if zeros.size < n:
        zeros = _ZEROS = np.zeros(max(n, 2 * zeros.size, 64))
    zero = zeros[:n]
    vectors = [
        a if a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable
        else np.ascontiguousarray(a, dtype=np.float64).copy()
        for a in (vf_mps, vp_mps, af_mps2, ap_mps2, wf_m, wp_m)
    ]  # fmt: skip
    if any(a.shape != (n,) for a in vectors) or gap_m.shape != (n,):
        raise ValueError("lane_pair_threat takes vectors of one length")
    vf, vp, af, ap, wf, wp = vectors
    out = np.empty((6, n), dtype=np.float64)
    p = params
    _kernels()["threat"](
        np.negative(gap_m, dtype=np.float64), zero, vf, vp, af, ap, zero, zero, zero, wf, wp,
        float(p.delay_brake_s), float(p.delay_steer_s), float(p.cap_mps2),
        float(p.potential_decel_mps2), float(p.lateral_margin_m), out,
    )  # fmt: skip
    return out


def _threat_kernel(
    xr: Any,
    yr: Any,
    vf: Any,
    vp: Any,
    af: Any,
    ap: Any,
    vry: Any,
    ary: Any,
    apy: Any,
    wf: Any,
    wp: Any,
    delay_b: float,
    delay_s: float,
    cap: float,
    pot: float,
    margin: float,
    out: Any,
) -> None:  # pragma: no cover - runs compiled
    """`assist.threat.compute_threat` per pair: `contact_time`, `dca`, `pdca`, `laca`, `ttc`
    and `thw`, operation for operation."""
    for i in range(xr.size):
        gap = -xr[i]
        t_c = _contact_one(gap, vf[i], af[i], vp[i], ap[i])
        o = _dca_one(xr[i], vf[i], vp[i], af[i], ap[i], t_c, True, delay_b, cap)
        ap_assumed = _min(ap[i], -pot)
        pd = _dca_one(xr[i], vf[i], vp[i], af[i], ap_assumed, 0.0, False, delay_b, cap)
        # LACA (the steering delay; the contact time with the measured accelerations).
        t = delay_s
        half_w = 0.5 * (wf[i] + wp[i])
        yr_t = yr[i] + vry[i] * t + 0.5 * ary[i] * t * t
        vry_t = vry[i] + ary[i] * t
        overlap = abs(yr_t) < half_w + margin  # `assist.threat.laca`: the margin widens it
        if (not overlap) or (not math.isfinite(t_c)):
            right = 0.0
            left = 0.0
        elif t_c <= t:
            right = -cap
            left = cap
        else:
            tau = t_c - t
            target = half_w + margin
            right = apy[i] + 2.0 * (-target - yr_t - vry_t * tau) / (tau * tau)
            left = apy[i] + 2.0 * (target - yr_t - vry_t * tau) / (tau * tau)
        # TTC and THW at constant speeds.
        vr = vf[i] - vp[i]
        ttc_v = gap / vr if vr > 0.0 else math.inf
        thw_v = gap / vf[i] if vf[i] > 0.0 else math.inf
        out[0, i] = o
        out[1, i] = pd
        out[2, i] = _clip(right, -cap, cap)
        out[3, i] = _clip(left, -cap, cap)
        out[4, i] = 0.0 if gap <= 0.0 else ttc_v
        out[5, i] = 0.0 if gap <= 0.0 else thw_v


def path_and_sides(
    x_m: FloatArray,
    y_m: FloatArray,
    hx: FloatArray,
    hy: FloatArray,
    length_m: FloatArray,
    width_m: FloatArray,
    speed_mps: FloatArray,
    o_x_m: FloatArray,
    o_y_m: FloatArray,
    u_x: FloatArray,
    u_y: FloatArray,
    xf_m: FloatArray,
    yf_m: FloatArray,
    ego_width_m: FloatArray,
    ego_length_m: FloatArray,
    lane_width_m: FloatArray,
    ego_row: np.ndarray,
) -> PathAndSides:
    """`service.event_geometry.path_and_sides` compiled (one pass over the vehicles per
    controlled vehicle, no (K, N) arrays): same arguments, same values to the last bit."""
    k = len(ego_row)
    n_v = (x_m, y_m, hx, hy, length_m, width_m, speed_mps)
    k_v = (o_x_m, o_y_m, u_x, u_y, xf_m, yf_m, ego_width_m, ego_length_m, lane_width_m)
    veh = [np.ascontiguousarray(a, dtype=np.float64) for a in n_v]
    ego = [
        np.ascontiguousarray(a if np.shape(a) == (k,) else np.broadcast_to(a, (k,)), np.float64)
        for a in k_v
    ]
    rows = np.ascontiguousarray(ego_row, dtype=np.int64)
    out = np.empty((4, k), dtype=np.float64)
    iout = np.empty((4, k), dtype=np.int64)
    g = event_geometry
    _kernels()["path_sides"](
        *veh, *ego, rows, float(g.LATERAL_PATH_MARGIN_M), float(g.ADJACENT_BEHIND_M),
        float(g.SIDE_MIN_OFFSET_M), float(g.SIDE_AHEAD_CAP_M), float(g.SIDE_AHEAD_NO_LEADER_M),
        float(g.SIDE_PAST_OBSTACLE_M), out, iout,
    )  # fmt: skip
    return PathAndSides(
        iout[0], iout[1] != 0, out[0], out[1], out[2], out[3], iout[2] != 0, iout[3] != 0
    )


def _path_sides_kernel(
    x: Any,
    y: Any,
    hx: Any,
    hy: Any,
    length: Any,
    width: Any,
    speed: Any,
    ox: Any,
    oy: Any,
    ux: Any,
    uy: Any,
    xf: Any,
    yf: Any,
    ew: Any,
    elen: Any,
    lw: Any,
    me: Any,
    margin: float,
    behind: float,
    side_min: float,
    ahead_cap: float,
    ahead_none: float,
    past: float,
    out: Any,
    iout: Any,
) -> None:  # pragma: no cover - runs compiled
    n = x.size
    for i in range(me.size):
        oxi, oyi, uxi, uyi, xfi, yfi, ewi = ox[i], oy[i], ux[i], uy[i], xf[i], yf[i], ew[i]
        # Obstacle: the first vehicle with the smallest dx among those in path (numpy's argmin
        # over a row of dx, inf where not in path; row 0 when none is).
        best = np.inf
        bj = 0
        for j in range(n):
            if j == me[i]:
                continue
            rx = x[j] - length[j] * hx[j] - oxi
            ry = y[j] - length[j] * hy[j] - oyi
            dx = (rx * uxi + ry * uyi) - xfi
            dy = yfi - (-rx * uyi + ry * uxi)
            if abs(dy) < 0.5 * (ewi + width[j]) + margin and dx > -0.5 and dx < best:
                best = dx
                bj = j
        has = math.isfinite(best)
        gap = best if has else np.inf
        rx = x[bj] - length[bj] * hx[bj] - oxi
        ry = y[bj] - length[bj] * hy[bj] - oyi
        out[0, i] = gap
        out[1, i] = -rx * uyi + ry * uxi
        out[2, i] = speed[bj] * (hx[bj] * uxi + hy[bj] * uyi)
        out[3, i] = speed[bj] * (-hx[bj] * uyi + hy[bj] * uxi)
        iout[0, i] = bj
        iout[1, i] = 1 if has else 0
        # Sides: any other vehicle overlapping the stretch, beside the ego within the band.
        ahead = (gap if gap < ahead_cap else ahead_cap) if has else ahead_none
        lo = xfi - elen[i] - behind
        hi = xfi + ahead + past
        left = 0
        right = 0
        for j in range(n):
            if j == me[i] or (has and j == bj):
                continue
            rx = x[j] - length[j] * hx[j] - oxi
            ry = y[j] - length[j] * hy[j] - oyi
            s_front = (x[j] - oxi) * uxi + (y[j] - oyi) * uyi
            s_rear = rx * uxi + ry * uyi
            if s_front > lo and s_rear < hi:
                lat = (-rx * uyi + ry * uxi) - yfi
                band = lw[i] + 0.5 * (ewi + width[j])
                if lat > side_min and lat < band:
                    left = 1
                if lat < -side_min and lat > -band:
                    right = 1
        iout[2, i] = left
        iout[3, i] = right


# ---------------------------------------------------------------- the event control step
# `service.traffic.TrafficRun._control` in two compiled parts around the bicycle model: the
# commands (front lateral velocity, leader quantities, `compute_threat`, `avoidance_step`,
# `guidance_active`, `guidance_torque`, `driver_step`, `steering_interaction`,
# `steer_for_lateral_accel`) and the cooperation state with the run's measures. What calls
# exp, hypot or arctan2 stays with numpy (`conflict_gain`, `utilisation`, `workload`, the
# hazard vehicles' scripted path): numpy's SIMD forms of those differ from libm's in the last
# bit for a few percent of the values. sin, cos and sqrt agree.

CONTROL_PARAMS = (
    "mu",
    "lim",
    "acting",
    "guided",
    "delay_brake",
    "delay_steer",
    "cap",
    "potential",
    "margin",
    "factor",
    "alpha_lim",
    "beta_lim",
    "torque_gain",
    "torque_max",
    "cg_to_front",
    "wheelbase",
    "stability",
    "steering_ratio",
    "brake_light",
    "ttc_perceive",
    "torque_perceive",
    "jerk_dt",
    "k_s",
    "eps1",
    "eps2",
    "dt",
    "kinematic_below",
    "max_wheel_angle",
)
"""The scalars of `control_commands` and `control_measures`, in the order of their vector."""
(
    _C_MU, _C_LIM, _C_ACTING, _C_GUIDED, _C_DELAY_B, _C_DELAY_S, _C_CAP, _C_POT, _C_MARGIN,
    _C_FACTOR, _C_ALPHA_LIM, _C_BETA_LIM, _C_TGAIN, _C_TMAX, _C_DCG, _C_WB, _C_STAB, _C_RATIO,
    _C_BLT, _C_TTCP, _C_TORQP, _C_JERK_DT, _C_KS, _C_EPS1, _C_EPS2, _C_DT,
    _C_KIN, _C_MAX_WHEEL,
) = range(len(CONTROL_PARAMS))  # fmt: skip

COMMAND_FLOATS = (
    "ax", "delta", "dca", "pdca", "laca_right", "laca_left", "ttc", "tau", "tau_c", "vlat",
    "stimulus_time", "haptic_time", "ax_driver", "vlat_rear",
)  # fmt: skip
"""Rows of `control_commands`' float output."""
COMMAND_FLAGS = ("g_on", "auto", "acting", "running", "started", "ended", "responding")
"""Rows of its boolean output (and one int8 row: the avoidance side)."""


def control_params(
    *,
    mu: float,
    acting: bool,
    guided: bool,
    threat: ThreatParams,
    avoidance: AvoidanceParams,
    guidance: Any,
    vehicle: VehicleParams,
    population: Any,
    dt_s: float,
) -> FloatArray:
    """The scalar vector of a run's control step (`CONTROL_PARAMS`), each value computed as
    the numpy definition computes it (``alpha * limit`` is the product of the same floats:
    mu g is one double whether numpy or Python multiplies)."""
    lim = mu * G_MPS2
    values = {
        "mu": mu, "lim": lim, "acting": float(acting), "guided": float(guided),
        "delay_brake": threat.delay_brake_s, "delay_steer": threat.delay_steer_s,
        "cap": threat.cap_mps2, "potential": threat.potential_decel_mps2,
        "margin": threat.lateral_margin_m, "factor": avoidance.activation_factor,
        "alpha_lim": guidance.alpha * lim, "beta_lim": guidance.beta * lim,
        "torque_gain": guidance.torque_gain_nm_per_rad, "torque_max": guidance.torque_max_nm,
        "cg_to_front": vehicle.cg_to_front_m, "wheelbase": vehicle.wheelbase_m,
        "stability": vehicle.stability_factor_s2pm2, "steering_ratio": vehicle.steering_ratio,
        "brake_light": population.brake_light_threshold_mps2,
        "ttc_perceive": population.ttc_perceive_s,
        "torque_perceive": population.torque_perceive_nm,
        "jerk_dt": population.brake_jerk_mps3 * dt_s,
        "k_s": population.steering_stiffness_nm_per_rad, "eps1": guidance.eps1_nm2,
        "eps2": guidance.eps2_nm2, "dt": dt_s, "kinematic_below": KINEMATIC_BELOW_MPS,
        "max_wheel_angle": MAX_WHEEL_ANGLE_RAD,
    }  # fmt: skip
    return np.array([float(values[name]) for name in CONTROL_PARAMS], dtype=np.float64)


class ControlCommands(NamedTuple):
    """One control step's commands (`control_commands`)."""

    floats: FloatArray
    """Rows `COMMAND_FLOATS`, one value per controlled vehicle."""
    flags: np.ndarray
    """Rows `COMMAND_FLAGS` (bool)."""
    side: np.ndarray
    """The avoidance side (int8, `assist.avoidance.Side`)."""
    bicycle_rows: FloatArray
    """(7, K): the bicycle model's state rows x, y, psi, vx, vy, r and a row for ay."""
    bicycle_par: FloatArray
    """(5, K): clipped ax command, clipped wheel angle, its tangent (empty), mu, mu g."""


def control_commands(
    arrays: tuple[np.ndarray, ...], t_s: float, params: FloatArray
) -> ControlCommands:
    """The commands of a control step (`_commands_kernel`; ``arrays`` its arguments ``x`` to
    ``lane_w``, each of shape (K,))."""
    k = arrays[0].size
    out = ControlCommands(
        np.empty((len(COMMAND_FLOATS), k)), np.empty((len(COMMAND_FLAGS), k), dtype=np.bool_),
        np.empty(k, dtype=np.int8), np.empty((7, k)), np.empty((5, k)),
    )  # fmt: skip
    _kernels()["commands"](*arrays, float(t_s), params, *out)
    return out


def bicycle_step_rows(
    cmd: ControlCommands, vx0_mps: FloatArray, dt_s: float, vehicle: VehicleParams
) -> BicycleState:
    """`bicycle_step` of the control step's commands, on the rows `control_commands` laid out
    (the same values as `bicycle_step(state, ax, delta, mu, dt_s, vehicle)`)."""
    buf, par = cmd.bicycle_rows, cmd.bicycle_par
    np.tan(par[1], out=par[2])
    _kernels()["bicycle"](buf, par, *_constants(vehicle, dt_s))
    ax_eff = (buf[3] - vx0_mps) / dt_s
    return BicycleState(buf[0], buf[1], buf[2], buf[3], buf[4], buf[5], ax_eff, buf[6])


def control_measures(
    commands: ControlCommands,
    arrays: tuple[np.ndarray, ...],
    t_s: float,
    params: FloatArray,
    columns: tuple[np.ndarray, ...],
) -> tuple[np.ndarray, float]:
    """The cooperation state of every controlled vehicle and the step's largest chosen |LACA|
    (`_measures_kernel`; ``arrays`` its inputs ``has`` to ``w_das``, ``columns`` the table's
    columns it updates in place, ``m_min_gap`` to ``av_side``)."""
    fo, bo, side = commands.floats, commands.flags, commands.side
    coop = np.empty(fo.shape[1], dtype=np.int8)
    laca_max = _kernels()["measures"](fo, bo, side, *arrays, float(t_s), params, *columns, coop)
    return coop, float(laca_max)


def _wheel_gain_py(v: float, stab: float, wb: float) -> float:  # pragma: no cover - compiled
    """`assist.vehicle.wheel_gain` of one speed."""
    v2 = v * v
    return v2 / ((1.0 + stab * v2) * wb)


_wheel_gain: Callable[[float, float, float], float] = _wheel_gain_py


def _commands_kernel(
    x: Any,
    y: Any,
    psi: Any,
    vx: Any,
    vy: Any,
    r: Any,
    ax_st: Any,
    ay_st: Any,
    vy_prev: Any,
    length: Any,
    r_path: Any,
    vyr_prev: Any,
    width: Any,
    resp: Any,
    equipped: Any,
    av_active: Any,
    av_side: Any,
    gain: Any,
    d_start: Any,
    rt: Any,
    hrt: Any,
    brake_level: Any,
    evades: Any,
    evasion_side: Any,
    lat_max: Any,
    k_arm: Any,
    stim_prev: Any,
    felt_prev: Any,
    ax_prev: Any,
    lane_lo: Any,
    lane_hi: Any,
    brake_at: Any,
    duration: Any,
    decel: Any,
    has: Any,
    gap: Any,
    d_rear: Any,
    v_long: Any,
    v_lat: Any,
    lead_ctl: Any,
    accel_li: Any,
    width_li: Any,
    free_l: Any,
    free_r: Any,
    yf: Any,
    lane_w: Any,
    t: float,
    p: Any,
    fo: Any,
    bo: Any,
    side_out: Any,
    buf: Any,
    par: Any,
) -> None:  # pragma: no cover - runs compiled
    """`TrafficRun._control_py` from the leader quantities to the commands, operation for
    operation, per controlled vehicle (the literals of the numpy functions, such as the
    driver's lane-keeping gains 1.0 and 1.8 or `steer_for_lateral_accel`'s feedback gain 0.5,
    are repeated here: the test that runs both forms guards them; named constants come in
    ``p``, since numba freezes globals into its cache); ``buf`` and ``par`` receive the
    bicycle model's state rows and its per-vehicle command rows as `bicycle_step` lays them
    out (all but the tangent, which numpy takes: see `bicycle_step`)."""
    k = x.size
    dcg, dt, mu, lim = p[_C_DCG], p[_C_DT], p[_C_MU], p[_C_LIM]
    vlat = np.empty(k)
    ay_front = np.empty(k)
    vlat_rear = np.empty(k)
    ay_rear = np.empty(k)
    vf = np.empty(k)
    for i in range(k):
        c, s = math.cos(psi[i]), math.sin(psi[i])
        vlat[i] = vx[i] * s + (vy[i] + dcg * r[i]) * c
        ay_front[i] = (vlat[i] - vy_prev[i]) / dt
        # `assist.vehicle.rear_lateral_velocity`: the leader reference point.
        body = vy[i] + (dcg - length[i]) * r[i] - length[i] * r_path[i]
        vlat_rear[i] = vx[i] * s + body * c
        ay_rear[i] = (vlat_rear[i] - vyr_prev[i]) / dt
        vf[i] = vx[i] * c
    # compute_threat's inputs (controlled leaders report their model values).
    xr = np.empty(k)
    yr = np.empty(k)
    vp_in = np.empty(k)
    ap_in = np.empty(k)
    vry = np.empty(k)
    ary = np.empty(k)
    apy = np.empty(k)
    wp = np.empty(k)
    ap_m = np.empty(k)
    for i in range(k):
        j = lead_ctl[i]
        lc = j if j > 0 else 0
        own = j >= 0
        vp = vf[lc] if own else v_long[i]
        vpy = vlat_rear[lc] if own else v_lat[i]
        ap = ax_st[lc] if own else accel_li[i]
        apy[i] = ay_rear[lc] if own else 0.0
        h = has[i]
        xr[i] = -gap[i] if h else -1e3
        yr[i] = yf[i] - d_rear[i] if h else 0.0
        vp_in[i] = vp if h else vf[i]
        ap_in[i] = ap if h else 0.0
        vry[i] = vlat[i] - vpy if h else 0.0
        ary[i] = ay_front[i] - apy[i] if h else 0.0
        wp[i] = width_li[i] if h else 1.8
        ap_m[i] = ap_in[i]
    idx = np.empty((6, k))
    # Uncapped for the avoidance law's decisions (a level may lie above the cap), then capped
    # for everything else (`assist.threat.capped`: clipping is all the cap does).
    _threat_k(
        xr, yr, vf, vp_in, ax_st, ap_in, vry, ary, apy, width, wp, p[_C_DELAY_B],
        p[_C_DELAY_S], math.inf, p[_C_POT], p[_C_MARGIN], idx,
    )  # fmt: skip
    # Automatic avoidance.
    acting = np.empty(k, dtype=np.bool_)
    was = np.empty(k, dtype=np.bool_)
    index_v = np.empty(k)
    xr_av = np.empty(k)
    mu_v = np.full(k, mu)
    for i in range(k):
        acting[i] = resp[i] and equipped[i] and p[_C_ACTING] != 0.0
        was[i] = av_active[i] and acting[i]
        index_v[i] = idx[0, i] if acting[i] else -np.inf
        xr_av[i] = -gap[i] if has[i] else 1.0
    started = np.empty(k, dtype=np.bool_)
    running = np.empty(k, dtype=np.bool_)
    ints = np.empty((2, k), dtype=np.int8)
    cmd = np.empty((2, k))
    _avoid_k(
        index_v, idx[2], idx[3], xr_av, mu_v, was, has, free_r, free_l, av_side, started,
        running, ints, cmd, p[_C_FACTOR], G_MPS2, _ROOM,
    )  # fmt: skip
    cap_idx = p[_C_CAP]
    for row_c in range(4):  # DCA, PDCA, LACA right and left, capped from here on
        for i_c in range(k):
            idx[row_c, i_c] = _clip(idx[row_c, i_c], -cap_idx, cap_idx)
    wb, stab, ratio = p[_C_WB], p[_C_STAB], p[_C_RATIO]
    for i in range(k):
        responder = resp[i]
        auto = running[i] and acting[i]
        right, left, pd, ttc_i = idx[2, i], idx[3, i], idx[1, i], idx[4, i]
        # Haptic guidance (toward the feasible side with the smaller |LACA|).
        guiding = responder and equipped[i] and p[_C_GUIDED] != 0.0 and has[i] and not auto
        need = _min(abs(right), abs(left))
        g_on = guiding and (need > p[_C_ALPHA_LIM]) and (pd > p[_C_BETA_LIM])
        r_ok = free_r[i] and (abs(right) <= abs(left))
        target = right if (r_ok or not free_l[i]) else left
        g_on = g_on and (free_l[i] or free_r[i])
        g_sw = _wheel_gain(_max(vx[i], 1.0), stab, wb) / ratio
        tau0 = _clip(p[_C_TGAIN] * (target / g_sw), -p[_C_TMAX], p[_C_TMAX])
        tau = gain[i] * tau0 if g_on else 0.0
        # Human driver.
        lead_a = ap_m[i] if has[i] else 0.0
        ttc_d = ttc_i if has[i] else np.inf
        # The leader's brake lights came on at the start of the step its acceleration is of
        # (t - dt); looming is seen now (assist.driver.driver_step).
        seen = t - dt if lead_a < -p[_C_BLT] else np.inf
        seen = _min(seen, t) if ttc_d < p[_C_TTCP] else seen
        haptic = abs(tau) > p[_C_TORQP]
        stim = seen if math.isinf(stim_prev[i]) else stim_prev[i]
        felt = t if (math.isinf(felt_prev[i]) and haptic) else felt_prev[i]
        respond_at = _min(stim + rt[i], felt + hrt[i])
        responding = t >= respond_at
        target_b = -_min(brake_level[i], lim)
        ramp = _max(_min(ax_prev[i], 0.0) - p[_C_JERK_DT], target_b)
        ax_d = ramp if responding else 0.0
        yo = yf[i] - d_start[i]
        vyl = vlat[i]
        lw = lane_w[i]  # the width of the lane the event started in [m]
        lane_keep = np.rint((yo + 1.0 * vyl) / lw) * lw
        y_target = evasion_side[i] * lw if (responding and evades[i]) else lane_keep
        y_target = _clip(y_target, lane_lo[i], lane_hi[i])  # a lane that exists
        ay_i = _clip(1.0 * (y_target - yo) - 1.8 * vyl, -lat_max[i], lat_max[i])
        di = ay_i / g_sw
        share = tau / (p[_C_KS] + k_arm[i])
        delta_sw = di + share
        tau_c = p[_C_KS] * di - k_arm[i] * share
        delta_driver = delta_sw / ratio
        # Scripted hazard vehicles brake; responders follow the avoidance law or the driver.
        braking = (t >= brake_at[i]) and (t < brake_at[i] + duration[i])
        ax_h = -_min(decel[i], lim) if braking else 0.0
        v_s = _max(vx[i], p[_C_KIN])
        ax_c, ay_c = cmd[0, i], cmd[1, i]
        if auto and ints[0, i] == _SIDE_NONE:  # assist.avoidance.lane_hold_brake
            centre = _clip(np.rint(yo / lw) * lw, lane_lo[i], lane_hi[i])
            share = HOLD_LATERAL_SHARE * lim
            ay_c = _clip(1.0 * (centre - yo) - 1.8 * vyl, -share, share)
            ax_c, ay_c = _inside_lateral(-lim, ay_c, lim * _ROOM)
        d_auto = _clip(
            (ay_c + 0.5 * (ay_c - ay_st[i])) / _wheel_gain(v_s, stab, wb),
            -p[_C_MAX_WHEEL], p[_C_MAX_WHEEL],
        )  # fmt: skip
        if responder:
            ax = ax_c if auto else ax_d
            delta = d_auto if auto else delta_driver
        else:
            ax = ax_h
            delta = 0.0
        fo[0, i] = _max(ax, -lim)
        fo[1, i] = delta
        buf[0, i], buf[1, i], buf[2, i] = x[i], y[i], psi[i]
        buf[3, i], buf[4, i], buf[5, i] = vx[i], vy[i], r[i]
        par[3, i] = mu
        par[4, i] = lim
        par[1, i] = _clip(delta, -p[_C_MAX_WHEEL], p[_C_MAX_WHEEL])
        par[0, i] = _clip(fo[0, i], -par[4, i], par[4, i])
        fo[2, i] = idx[0, i]
        fo[3, i] = pd
        fo[4, i] = right
        fo[5, i] = left
        fo[6, i] = ttc_i
        fo[7, i] = tau
        fo[8, i] = tau_c
        fo[9, i] = vyl
        fo[10, i] = stim
        fo[11, i] = felt
        fo[12, i] = ax_d
        fo[13, i] = vlat_rear[i]
        bo[0, i] = g_on
        bo[1, i] = auto
        bo[2, i] = acting[i]
        bo[3, i] = running[i]
        bo[4, i] = started[i]
        bo[5, i] = was[i] and not running[i]
        bo[6, i] = responding
        side_out[i] = ints[0, i]


def _measures_kernel(
    fo: Any,
    bo: Any,
    side: Any,
    has: Any,
    gap: Any,
    resp: Any,
    ax_st: Any,
    ay_st: Any,
    u: Any,
    wl: Any,
    w_c: Any,
    w_das: Any,
    t: float,
    p: Any,
    m_min_gap: Any,
    m_min_ttc: Any,
    m_odca: Any,
    m_pdca: Any,
    m_laca: Any,
    m_util_max: Any,
    m_util_sum: Any,
    m_work_max: Any,
    m_work_sum: Any,
    m_n: Any,
    m_decel: Any,
    m_lat: Any,
    m_auto: Any,
    m_side: Any,
    m_guid: Any,
    m_conflict: Any,
    m_response_t: Any,
    guid_prev: Any,
    vy_prev: Any,
    vyr_prev: Any,
    av_active: Any,
    av_side: Any,
    coop_out: Any,
) -> float:  # pragma: no cover - runs compiled
    """The cooperation state, the measures and the avoidance state of `_control_py`, per
    controlled vehicle (the table's columns updated in place); returns the step's largest
    chosen |LACA| of a responder with an obstacle ahead (0 when none)."""
    eps1, eps2 = p[_C_EPS1], p[_C_EPS2]
    laca_max = 0.0
    for i in range(fo.shape[1]):
        # cooperation_state
        leads = (w_c[i] > eps1) and (w_c[i] >= w_das[i])
        if leads:
            coop = _COOP_CONFLICT if w_das[i] < -eps2 else _COOP_AGREED
        else:
            coop = _COOP_SYSTEM if w_das[i] > eps1 else _COOP_NONE
        coop_out[i] = coop
        g_on, auto, acting, running, started = bo[0, i], bo[1, i], bo[2, i], bo[3, i], bo[4, i]
        ahead = has[i] and gap[i] > 0.0
        ttc_i, odca, pd = fo[6, i], fo[2, i], fo[3, i]
        chosen = _min(abs(fo[4, i]), abs(fo[5, i]))
        if ahead:
            m_min_gap[i] = _min(m_min_gap[i], gap[i])
            m_min_ttc[i] = _min(m_min_ttc[i], ttc_i)
            m_odca[i] = _max(m_odca[i], odca)
            m_pdca[i] = _max(m_pdca[i], pd)
            m_laca[i] = _max(m_laca[i], chosen)
        m_util_max[i] = _max(m_util_max[i], u[i])
        m_util_sum[i] = m_util_sum[i] + u[i]
        m_work_max[i] = _max(m_work_max[i], wl[i])
        m_work_sum[i] = m_work_sum[i] + wl[i]
        m_n[i] = m_n[i] + 1.0
        m_decel[i] = _max(m_decel[i], -ax_st[i])
        m_lat[i] = _max(m_lat[i], abs(ay_st[i]))
        m_auto[i] = m_auto[i] + (1.0 if (started and acting) else 0.0)
        if m_side[i] == _SIDE_NONE and auto and side[i] != _SIDE_NONE:
            m_side[i] = side[i]
        m_guid[i] = m_guid[i] + (1.0 if (g_on and not guid_prev[i]) else 0.0)
        m_conflict[i] = m_conflict[i] + (1.0 if (g_on and coop == _COOP_CONFLICT) else 0.0)
        if math.isnan(m_response_t[i]) and bo[6, i]:
            m_response_t[i] = t
        v = chosen if (ahead and resp[i]) else 0.0
        laca_max = v if i == 0 else _max(laca_max, v)
        guid_prev[i] = g_on
        vy_prev[i] = fo[9, i]
        vyr_prev[i] = fo[13, i]
        av_active[i] = running and acting
        av_side[i] = side[i] if acting else _SIDE_NONE
    return laca_max


def _max_py(a: float, b: float) -> float:  # pragma: no cover - runs compiled
    return a if (a > b or a != a) else b


def _min_py(a: float, b: float) -> float:  # pragma: no cover - runs compiled
    return a if (a < b or a != a) else b


def _clip_py(a: float, lo: float, hi: float) -> float:  # pragma: no cover - runs compiled
    # np.clip with array bounds (a signed zero at a zero bound of the other sign takes the
    # bound's; with scalar bounds numpy keeps ``a``'s, see `_ramp3_py`).
    return _min(_max(a, lo), hi)


def _inside_lateral_py(
    ax: float, ay: float, limit: float
) -> tuple[float, float]:  # pragma: no cover - runs compiled
    """`assist.friction.saturate`'s lateral-priority branch for one command (``limit``: mu g
    with its margin already applied): ay clipped to the circle, ax to what is left."""
    ay_s = _clip(ay, -limit, limit)
    ax_room = math.sqrt(_max(limit * limit - ay_s * ay_s, 0.0))
    return _clip(ax, -ax_room, ax_room), ay_s


_max: Callable[[float, float], float] = _max_py
_min: Callable[[float, float], float] = _min_py
_clip: Callable[[float, float, float], float] = _clip_py
_ramp3: Callable[[float, float], tuple[float, float, float]] = _ramp3_py
_inside_lateral: Callable[[float, float, float], tuple[float, float]] = _inside_lateral_py
_stop_time: Callable[[float, float], float] = _stop_time_py
_segment_root: Callable[[float, float, float], float] = _segment_root_py
_contact_one: Callable[[float, float, float, float, float], float] = _contact_one_py
_advance: Callable[[float, float, float], tuple[float, float]] = _advance_py
_dca_one: Callable[..., float] = _dca_one_py
_threat_k: Callable[..., None] = _threat_kernel
_avoid_k: Callable[..., None] = _avoidance_kernel


@functools.cache
def _kernels() -> dict[str, Any]:
    """Compile the kernels (numba imported here, on first use)."""
    global _max, _min, _clip, _inside_lateral, _stop_time, _segment_root, _contact_one
    global _advance, _dca_one
    global _threat_k, _avoid_k, _wheel_gain, _ramp3
    import numba

    # No fastmath: IEEE operations in the written order (no contraction into FMA, no
    # reassociation), which is what makes the results numpy's. Division by zero gives inf or
    # NaN as in numpy (error_model), not an exception.
    inline = numba.njit(cache=True, inline="always", error_model="numpy")
    _max, _min, _clip = inline(_max_py), inline(_min_py), inline(_clip_py)
    _inside_lateral = inline(_inside_lateral_py)
    _stop_time, _segment_root = inline(_stop_time_py), inline(_segment_root_py)
    _advance = inline(_advance_py)
    _contact_one = numba.njit(cache=True, error_model="numpy")(_contact_one_py)
    _dca_one = numba.njit(cache=True, error_model="numpy")(_dca_one_py)
    _wheel_gain = inline(_wheel_gain_py)
    _ramp3 = inline(_ramp3_py)
    jit = numba.njit(cache=True, error_model="numpy", nogil=True)
    kernels = {
        "bicycle": jit(_bicycle_substeps),
        "contact": jit(_contact_kernel),
        "dca": jit(_dca_kernel),
        "avoidance": jit(_avoidance_kernel),
        "threat": jit(_threat_kernel),
        "path_sides": jit(_path_sides_kernel),
        "monitor": jit(_monitor_kernel),
        "footprints": jit(_footprints_kernel),
        "contacts": jit(_contacts_kernel),
        "placement": jit(_placement_kernel),
        "paths_a": jit(_paths_a_kernel),
        "paths_b": jit(_paths_b_kernel),
    }
    # The control step calls the threat and avoidance kernels (compiled first).
    _threat_k, _avoid_k = kernels["threat"], kernels["avoidance"]
    kernels["commands"] = jit(_commands_kernel)
    kernels["measures"] = jit(_measures_kernel)
    return kernels


def warm_threat() -> None:
    """Load the kernel `compute_threat` runs (compiled, or from numba's cache)."""
    _kernels()


def _warm_control() -> None:
    """The control step's kernels, on the column types a run passes them (f float64, b bool,
    s int8 side, I int64)."""
    by_kind = {
        "f": np.ones(2), "b": np.zeros(2, dtype=np.bool_), "s": np.zeros(2, dtype=np.int8),
        "I": np.zeros(2, dtype=np.int64),
    }  # fmt: skip

    def arrays(kinds: str) -> tuple[np.ndarray, ...]:
        return tuple(by_kind[c].copy() for c in kinds)

    par = np.ones(len(CONTROL_PARAMS))
    commands = control_commands(arrays("fffffffffffffbbbsfffffbsffffffffffbffffIffbbff"), 0.0, par)
    control_measures(commands, arrays("bfbffffff"), 0.0, par, arrays("fffffffffffffsfffbffbs"))


def warm() -> None:
    """Compile every kernel now (or load it from numba's cache): a Docker build calls this so
    that containers start with the cache filled."""
    one = np.ones(2)
    contact_time(one, one, one, one, one)
    dca(one, one, one, one, one, delay_s=0.2, cap_mps2=10.0)
    dca(one, one, one, one, one, delay_s=0.2, cap_mps2=10.0, contact_time_s=one)
    bicycle_step(BicycleState(*(one for _ in range(8))), 0.0, 0.0, 0.8, 0.1, VehicleParams())
    compute_threat(-one, 0.0, one, one, one, one, 0.0, 0.0, 0.0, one, one)
    avoidance_step(
        active=[True, False], side=0, index_mps2=one, laca_right_mps2=-one, laca_left_mps2=one,
        xr_m=-one, mu=0.8,
    )  # fmt: skip
    _warm_control()
    monitor_indices(one, one, one, one, one, _DEFAULT_THREAT, np.zeros(201, dtype=np.int64))
    footprints_overlap(one, one, one, one, one, one, one, one, one, one)
    contact_candidates(one, one, one, one, one, np.arange(1), one[:1], np.zeros(2, np.bool_))
    world_placement(one, one, one, 1.0, one, one, one, one, one, one)
    hazard_paths(BicycleState(*(one for _ in range(8))), one > 0, (one,) * 8, 1.0, 0.1, 1.0, 0.1)
    from service import row_encoder

    row_encoder.warm()  # the telemetry's row writer
    path_and_sides(
        one, one, one, 0.0 * one, one, one, one, 0.0 * one, 0.0 * one, one, 0.0 * one, one,
        0.0 * one, one, one, one, np.arange(2),
    )  # fmt: skip
