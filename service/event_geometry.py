"""What each vehicle of a hazard event sees: the obstacle in its path and whether a side is free.

Every step of an event, each controlled vehicle (few: the event's participants) looks at every
vehicle of the step (all N) in its own road frame: origin ``(o_x, o_y)`` [m] and unit vector
``(u_x, u_y)`` along the road at the event's start, so that ``s`` is the distance along the road
[m] and ``d`` the lateral offset, positive to the left [m] (SPEC.md's conventions).

- **Obstacle**: the nearest vehicle whose rear-bumper centre is ahead of the ego's front
  (``s_rear - xf > -0.5 m``) and laterally within half the two widths plus
  `LATERAL_PATH_MARGIN_M` of the ego's front-end centre; ``gap`` is ``s_rear - xf`` [m]
  (``inf``, and ``has_leader`` false, when there is none).
- **Free sides**: a vehicle blocks a side when its rear-centre lateral offset from the ego's
  front lies between 0.3 m and one lane width plus the two half widths on that side, and its
  longitudinal extent overlaps the stretch from `ADJACENT_BEHIND_M` behind the ego's rear to
  5 m past the obstacle's rear (the obstacle itself and the ego never block; for a running
  automatic intervention the obstacle is the leader it is latched on, and none once that
  leader is gone, see `sides_blocked`).

`path_and_sides` states this in numpy over (K, N) arrays: the definition.
`service.compiled.path_and_sides` is the same arithmetic in the same order, compiled (one
pass over the vehicles per ego instead of ~40 numpy calls on (K, N) arrays); tests compare the
two bit for bit and the runs use the compiled one.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from assist._types import FloatArray

LATERAL_PATH_MARGIN_M = 0.3
"""Extra lateral clearance [m] beyond the two half widths for a vehicle to count as in path."""
ADJACENT_BEHIND_M = 10.0
"""How far behind the ego's rear [m] an adjacent-lane vehicle still blocks that side."""
SIDE_MIN_OFFSET_M = 0.3
"""Lateral offset [m] below which a vehicle is not beside the ego but in its lane."""
SIDE_AHEAD_CAP_M = 200.0
"""The stretch checked beside the ego reaches at most this far ahead of its front [m]..."""
SIDE_AHEAD_NO_LEADER_M = 50.0
"""...and this far when nothing is in its path [m]."""
SIDE_PAST_OBSTACLE_M = 5.0
"""How far past the obstacle's rear [m] the checked stretch reaches."""


class PathAndSides(NamedTuple):
    """Per controlled vehicle (shape (K,))."""

    leader: np.ndarray
    """Row (in the step's arrays) of the obstacle ahead; 0 where there is none (int64)."""
    has_leader: np.ndarray
    """Whether there is an obstacle ahead (bool)."""
    gap_m: FloatArray
    """Obstacle rear minus ego front along the road [m]; inf where there is none."""
    d_rear_m: FloatArray
    """Lateral offset of the obstacle's rear-bumper centre [m] (row 0's where there is none)."""
    v_long_mps: FloatArray
    """Obstacle's velocity along the road [m/s] (row 0's where there is none)."""
    v_lat_mps: FloatArray
    """Obstacle's velocity across the road, positive left [m/s] (row 0's where none)."""
    left_blocked: np.ndarray
    """A vehicle occupies the space to the ego's left (bool)."""
    right_blocked: np.ndarray
    """A vehicle occupies the space to the ego's right (bool)."""


def leader_geometry(
    x_m: FloatArray,
    y_m: FloatArray,
    hx: FloatArray,
    hy: FloatArray,
    length_m: FloatArray,
    speed_mps: FloatArray,
    o_x_m: FloatArray,
    o_y_m: FloatArray,
    u_x: FloatArray,
    u_y: FloatArray,
    xf_m: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Gap [m], rear-bumper lateral offset [m], velocity along and across the road [m/s] of
    given leaders (their rows' values, (K,)) in their egos' road frames (K,): the quantities
    `path_and_sides` reports for the obstacle it finds, for a leader named instead."""
    rx = x_m - length_m * hx - o_x_m
    ry = y_m - length_m * hy - o_y_m
    return (
        rx * u_x + ry * u_y - xf_m,
        -rx * u_y + ry * u_x,
        speed_mps * (hx * u_x + hy * u_y),
        speed_mps * (-hx * u_y + hy * u_x),
    )


def _rear_in_frames(
    x_m: FloatArray,
    y_m: FloatArray,
    hx: FloatArray,
    hy: FloatArray,
    length_m: FloatArray,
    o_x_m: FloatArray,
    o_y_m: FloatArray,
    u_x: FloatArray,
    u_y: FloatArray,
) -> tuple[FloatArray, FloatArray]:
    """Every vehicle's rear-bumper centre (N,) in each controlled vehicle's road frame (K,):
    along the road ``s`` and across it ``d`` [m], (K, N) each."""
    rx = x_m[None, :] - length_m[None, :] * hx[None, :] - o_x_m[:, None]
    ry = y_m[None, :] - length_m[None, :] * hy[None, :] - o_y_m[:, None]
    ux, uy = u_x[:, None], u_y[:, None]
    return rx * ux + ry * uy, -rx * uy + ry * ux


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
    """Obstacle and blocked sides of each controlled vehicle (numpy; see the module docstring).

    Vehicles (N,): front-bumper centre ``x_m, y_m`` [m], unit heading ``hx, hy``, length,
    width [m], speed [m/s]. Controlled vehicles (K,): road frame ``o_x_m, o_y_m, u_x, u_y``,
    front-end centre ``xf_m, yf_m`` in it [m], width, length and lane width [m], and their own
    row ``ego_row`` in the vehicles' arrays.
    """
    k = len(ego_row)
    ux, uy = u_x[:, None], u_y[:, None]
    s_rear, d_rear = _rear_in_frames(x_m, y_m, hx, hy, length_m, o_x_m, o_y_m, u_x, u_y)
    v_long = speed_mps[None, :] * (hx[None, :] * ux + hy[None, :] * uy)
    v_lat = speed_mps[None, :] * (-hx[None, :] * uy + hy[None, :] * ux)
    # Obstacle ahead in each controlled vehicle's path.
    width_sum = ego_width_m[:, None] + width_m[None, :]
    dx = s_rear - xf_m[:, None]
    dy = yf_m[:, None] - d_rear
    in_path = (np.abs(dy) < 0.5 * width_sum + LATERAL_PATH_MARGIN_M) & (dx > -0.5)
    in_path[np.arange(k), ego_row] = False
    dxm = np.where(in_path, dx, np.inf)
    li = np.argmin(dxm, axis=1)
    has_leader = np.isfinite(dxm[np.arange(k), li])
    gap = np.where(has_leader, dxm[np.arange(k), li], np.inf)
    left, right = sides_blocked(
        x_m, y_m, hx, hy, length_m, width_m, o_x_m, o_y_m, u_x, u_y, xf_m, yf_m,
        ego_width_m, ego_length_m, lane_width_m, ego_row, li, has_leader, gap,
    )  # fmt: skip
    rows = np.arange(k)
    return PathAndSides(
        li.astype(np.int64),
        has_leader,
        gap,
        d_rear[rows, li],
        v_long[rows, li],
        v_lat[rows, li],
        left,
        right,
    )


def sides_blocked(
    x_m: FloatArray,
    y_m: FloatArray,
    hx: FloatArray,
    hy: FloatArray,
    length_m: FloatArray,
    width_m: FloatArray,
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
    obstacle_row: np.ndarray,
    has_obstacle: np.ndarray,
    gap_m: FloatArray,
) -> tuple[np.ndarray, np.ndarray]:
    """Whether a vehicle occupies the space to each controlled vehicle's left and right (the
    free-sides rule of the module docstring), given its obstacle: row ``obstacle_row`` (K,)
    where ``has_obstacle``, ``gap_m`` ahead of its front [m]. The obstacle is the one the
    threat indices are computed against (LACA says whether passing it is possible), so it
    blocks no side; the stretch checked reaches past its rear. `path_and_sides` calls this with
    the vehicle it finds in the path; a running intervention latched on another leader
    (`service.traffic.TrafficRun._latched_obstacles`) calls it again with that leader. The
    arguments are `path_and_sides`' (vehicles (N,), controlled vehicles (K,))."""
    k = len(ego_row)
    s_rear, d_rear = _rear_in_frames(x_m, y_m, hx, hy, length_m, o_x_m, o_y_m, u_x, u_y)
    s_front = (x_m[None, :] - o_x_m[:, None]) * u_x[:, None] + (
        y_m[None, :] - o_y_m[:, None]
    ) * u_y[:, None]
    # Vehicles beside the ego over the stretch it would move along.
    ahead = np.where(has_obstacle, np.minimum(gap_m, SIDE_AHEAD_CAP_M), SIDE_AHEAD_NO_LEADER_M)
    lo = xf_m - ego_length_m - ADJACENT_BEHIND_M
    hi = xf_m + ahead + SIDE_PAST_OBSTACLE_M
    overlap_long = (s_front > lo[:, None]) & (s_rear < hi[:, None])
    lat = d_rear - yf_m[:, None]
    band = lane_width_m[:, None] + 0.5 * (ego_width_m[:, None] + width_m[None, :])
    others = np.ones_like(overlap_long)
    others[np.arange(k), ego_row] = False
    others[np.arange(k), obstacle_row] &= ~has_obstacle
    near = overlap_long & others
    left = (near & (lat > SIDE_MIN_OFFSET_M) & (lat < band)).any(axis=1)
    right = (near & (lat < -SIDE_MIN_OFFSET_M) & (lat > -band)).any(axis=1)
    return np.asarray(left), np.asarray(right)


CONTACT_SEARCH_MARGIN_M = 2.0
"""Beyond half the two lengths [m], how far apart two footprint centres may be and still be
tested for overlap: more than two half diagonals exceed half the two lengths for any road
vehicle (a half diagonal exceeds half the length by at most width^2 / (4 length), ~0.2 m for
a car, ~0.15 m for a truck), so no overlap is missed."""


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
    """Footprint centres (cx, cy) [m] of every vehicle (N,) (front-bumper centre ``(x_m,
    y_m)`` moved half the length back along the heading ``(hx, hy)``) and the pairs whose
    footprints may overlap: ``(ki, nj)``, controlled vehicle ``ki`` (its row ``ego_row[ki]``)
    and vehicle row ``nj``, whose centres are less than half the two lengths plus
    `CONTACT_SEARCH_MARGIN_M` apart, in row-major order (by ``ki``, then ``nj``). A vehicle is
    no candidate of its own, nor are the rows ``skip`` flags (bool (N,)).

    The numpy definition; `service.compiled.contact_candidates` is the same, compiled."""
    cx = x_m - 0.5 * length_m * hx
    cy = y_m - 0.5 * length_m * hy
    k = len(ego_row)
    near = (
        np.hypot(cx[ego_row][:, None] - cx[None, :], cy[ego_row][:, None] - cy[None, :])
        < 0.5 * (ego_length_m[:, None] + length_m[None, :]) + CONTACT_SEARCH_MARGIN_M
    )
    near[np.arange(k), ego_row] = False
    near[:, skip] = False
    ki, nj = np.nonzero(near)
    return cx, cy, ki, nj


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
    """Where a controlled vehicle goes in the network: its model state in its road frame
    (centre of gravity ``(x_cg_m, y_cg_m)`` [m], heading ``psi_rad`` [rad] from the frame's
    axis) as the front-end centre (x, y) [m] and the unit heading (hx, hy) in network
    coordinates, and how far the front moves to the left of the frame's axis [m] from where
    SUMO has it now (``(x_now_m, y_now_m)``, network coordinates).

    The numpy definition; `service.compiled.world_placement` is the same, compiled."""
    xf = x_cg_m + cg_to_front_m * np.cos(psi_rad)
    yf = y_cg_m + cg_to_front_m * np.sin(psi_rad)
    x = o_x_m + xf * u_x - yf * u_y
    y = o_y_m + xf * u_y + yf * u_x
    hx = np.cos(psi_rad) * u_x - np.sin(psi_rad) * u_y
    hy = np.cos(psi_rad) * u_y + np.sin(psi_rad) * u_x
    d_now = -(x_now_m - o_x_m) * u_y + (y_now_m - o_y_m) * u_x
    return x, y, hx, hy, yf - d_now
