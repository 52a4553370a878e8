"""Vehicle footprints as oriented rectangles, and their overlap (separating-axis test)."""

from __future__ import annotations

import numpy as np

from assist._types import ArrayLike, BoolArray, FloatArray, as_float


def _half_extent_on(
    axis_x: FloatArray, axis_y: FloatArray, psi: FloatArray, half_l: FloatArray, half_w: FloatArray
) -> FloatArray:
    """Half-length of a rectangle's projection onto a unit axis."""
    c, s = np.cos(psi), np.sin(psi)
    return np.asarray(
        half_l * np.abs(axis_x * c + axis_y * s) + half_w * np.abs(-axis_x * s + axis_y * c),
        dtype=np.float64,
    )


def footprints_overlap(
    xa_m: ArrayLike,
    ya_m: ArrayLike,
    psi_a_rad: ArrayLike,
    length_a_m: ArrayLike,
    width_a_m: ArrayLike,
    xb_m: ArrayLike,
    yb_m: ArrayLike,
    psi_b_rad: ArrayLike,
    length_b_m: ArrayLike,
    width_b_m: ArrayLike,
) -> BoolArray:
    """True where rectangle A (centre, heading, length, width) overlaps rectangle B.

    Partial lateral overlap counts; rectangles that only touch along an edge do not.
    """
    xa, ya, pa = as_float(xa_m), as_float(ya_m), as_float(psi_a_rad)
    xb, yb, pb = as_float(xb_m), as_float(yb_m), as_float(psi_b_rad)
    hla, hwa = 0.5 * as_float(length_a_m), 0.5 * as_float(width_a_m)
    hlb, hwb = 0.5 * as_float(length_b_m), 0.5 * as_float(width_b_m)
    dx, dy = xb - xa, yb - ya
    overlap = np.ones(np.broadcast_shapes(dx.shape, pa.shape, pb.shape), dtype=np.bool_)
    for psi in (pa, pb):
        for ux, uy in ((np.cos(psi), np.sin(psi)), (-np.sin(psi), np.cos(psi))):
            dist = np.abs(dx * ux + dy * uy)
            reach = _half_extent_on(ux, uy, pa, hla, hwa) + _half_extent_on(ux, uy, pb, hlb, hwb)
            overlap &= dist < reach
    return overlap
