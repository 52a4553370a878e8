"""Compiled forms of `assist` functions for the run's hot path, equal to them bit for bit.

`assist/` states the physics in numpy over arrays of vehicles. Where a function is called on
a handful of vehicles many times a step, numpy's per-call cost (~1 us an operation) is the
whole cost: `assist.vehicle.bicycle_step` makes ~700 numpy calls a control step (20 explicit
sub-steps of ~35 operations) on the 4-8 vehicles of a hazard event, ~0.8 ms. Here the same
operations, in the same order, run compiled by numba as one loop over the vehicles per
sub-step: ~25 us a call. The numpy form stays the definition; tests compare the two on every
branch of the model, bit for bit (signed zeros included), and run results do not change.

numba is imported, and the kernels compiled (or loaded from numba's on-disk cache, see
``NUMBA_CACHE_DIR``), on the first call, not at import.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from assist._types import ArrayLike, FloatArray, as_float
from assist.constants import G_MPS2
from assist.vehicle import (
    KINEMATIC_BELOW_MPS,
    MAX_SUBSTEP_S,
    MAX_WHEEL_ANGLE_RAD,
    BicycleState,
    VehicleParams,
)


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
    shape = np.broadcast_shapes(*(f.shape for f in fields), mu_a.shape, delta_in.shape, ax_in.shape)
    n = math.prod(shape)
    n_sub = max(1, int(np.ceil(dt_s / MAX_SUBSTEP_S - 1e-9)))
    # Six state rows, advanced in place; the seventh receives the lateral acceleration [m/s^2].
    buf = np.empty((7, *shape), dtype=np.float64)
    for row, f in enumerate(fields):
        buf[row] = f
    # Per vehicle: longitudinal command [m/s^2], front wheel angle [rad], its tangent (taken
    # here by numpy: libm's tan, which the compiled code would call, differs from numpy's in
    # the last bit for some angles), mu [-], friction limit mu g [m/s^2].
    par = np.empty((5, *shape), dtype=np.float64)
    par[3] = mu_a
    np.multiply(par[3], G_MPS2, out=par[4])
    np.clip(delta_in, -MAX_WHEEL_ANGLE_RAD, MAX_WHEEL_ANGLE_RAD, out=par[1])
    np.tan(par[1], out=par[2])
    par[0] = np.clip(ax_in, -par[4], par[4])
    _kernels()["bicycle"](buf.reshape(7, n), par.reshape(5, n), n_sub, _constants(vehicle, dt_s))
    ax_eff = (buf[3] - fields[3]) / dt_s
    return BicycleState(
        buf[0], buf[1], buf[2], buf[3], buf[4], buf[5], np.asarray(ax_eff, np.float64), buf[6]
    )


@functools.lru_cache(maxsize=32)
def _constants(vehicle: VehicleParams, dt_s: float) -> FloatArray:
    """The sub-steps' scalars: h [s], m [kg], I_z [kg m^2], l_f, l_r, L [m], C_f, C_r
    [N/rad], static axle loads F_zf, F_zr [N], kinematic-model speed [m/s]."""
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
    return consts


def _bicycle_substeps(buf: Any, par: Any, n_sub: int, k: Any) -> None:  # pragma: no cover
    """The sub-step loop of `assist.vehicle.bicycle_step` per vehicle, operation for operation
    (runs compiled).

    numpy's maximum / minimum return the second operand on ties and propagate NaN, and its
    clip with array bounds is minimum(maximum(x, lo), hi); `_max`, `_min` and `_clip` do the
    same, so signed zeros and NaN come out as numpy's do.
    """
    h, m, iz, lf, lr, wb, cf, cr = k[0], k[1], k[2], k[3], k[4], k[5], k[6], k[7]
    fz_f, fz_r, v_kin = k[8], k[9], k[10]
    for i in range(buf.shape[1]):
        x, y, psi = buf[0, i], buf[1, i], buf[2, i]
        vx, vy, r = buf[3, i], buf[4, i], buf[5, i]
        ay = 0.0
        cmd, d, tan_d, mu_i, lim = par[0, i], par[1, i], par[2, i], par[3, i], par[4, i]
        for _ in range(n_sub):
            ax = 0.0 if (vx <= 0.0 and cmd <= 0.0) else cmd
            fx_f = m * ax * lr / wb
            fx_r = m * ax * lf / wb
            fy_max_f = math.sqrt(_max((mu_i * fz_f) * (mu_i * fz_f) - fx_f * fx_f, 0.0))
            fy_max_r = math.sqrt(_max((mu_i * fz_r) * (mu_i * fz_r) - fx_r * fx_r, 0.0))
            v_safe = _max(vx, v_kin)
            fyf = _clip(cf * (d - (vy + lf * r) / v_safe), -fy_max_f, fy_max_f)
            fyr = _clip(-cr * (vy - lr * r) / v_safe, -fy_max_r, fy_max_r)
            ay_dyn = (fyf + fyr) / m
            vy_dot = ay_dyn - v_safe * r
            r_dot = (lf * fyf - lr * fyr) / iz
            ay_room = math.sqrt(_max(lim * lim - ax * ax, 0.0))
            vx_floor = _max(vx, 1e-3)
            r_kin = _clip(vx * tan_d / wb, -ay_room / vx_floor, ay_room / vx_floor)
            if vx >= v_kin:  # dynamic single track
                vy_new, r_new, ay = vy + h * vy_dot, r + h * r_dot, ay_dyn
            else:  # kinematic single track
                vy_new, r_new, ay = r_kin * lr, r_kin, vx * r_kin
            vx_new = _max(vx + h * ax, 0.0)
            c, s = math.cos(psi), math.sin(psi)
            x = x + h * (vx * c - vy * s)
            y = y + h * (vx * s + vy * c)
            psi = psi + h * r
            vx, vy, r = vx_new, vy_new, r_new
        buf[0, i], buf[1, i], buf[2, i] = x, y, psi
        buf[3, i], buf[4, i], buf[5, i], buf[6, i] = vx, vy, r, ay


def _max_py(a: float, b: float) -> float:  # pragma: no cover - runs compiled
    return a if (a > b or a != a) else b


def _min_py(a: float, b: float) -> float:  # pragma: no cover - runs compiled
    return a if (a < b or a != a) else b


def _clip_py(a: float, lo: float, hi: float) -> float:  # pragma: no cover - runs compiled
    return _min(_max(a, lo), hi)


_max: Callable[[float, float], float] = _max_py
_min: Callable[[float, float], float] = _min_py
_clip: Callable[[float, float, float], float] = _clip_py


@functools.cache
def _kernels() -> dict[str, Any]:
    """Compile the kernels (numba imported here, on first use)."""
    global _max, _min, _clip
    import numba

    # No fastmath: IEEE operations in the written order (no contraction into FMA, no
    # reassociation), which is what makes the results numpy's.
    inline = numba.njit(cache=True, inline="always")
    _max, _min, _clip = inline(_max_py), inline(_min_py), inline(_clip_py)
    return {"bicycle": numba.njit(cache=True, error_model="numpy", nogil=True)(_bicycle_substeps)}
