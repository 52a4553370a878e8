"""Threat indices: DCA / ODCA / PDCA, LACA right and left, TTC and time headway.

All functions are vectorised over vehicles (shape (n,)) and accept scalars. Inputs follow
SPEC.md: xr = xf - xp (negative while following, gap D = -xr), relative quantities are ego
minus leader, lateral is left positive, accelerations are signed (negative = braking).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from assist._types import ArrayLike, FloatArray, as_float
from assist.constants import DEFAULT_CAP_MPS2, DEFAULT_DELAY_S, POTENTIAL_DECEL_MPS2
from assist.kinematics import advance, contact_time


@dataclass(frozen=True)
class ThreatParams:
    """Parameters of the threat indices."""

    delay_brake_s: float = DEFAULT_DELAY_S
    """T_D,a: braking reaction/actuation delay used by DCA [s]."""
    delay_steer_s: float = DEFAULT_DELAY_S
    """T_L,a: steering reaction/actuation delay used by LACA [s]."""
    cap_mps2: float = DEFAULT_CAP_MPS2
    """Cap on reported DCA and |LACA| [m/s^2] (inf: none). It is for reporting: where a
    decision compares an index with a level that may lie above the cap (mu g > cap from mu
    ~1.02), the indices are computed uncapped (`uncapped`) and clipped for the rest
    (`capped`), since a value at the cap only says "the cap or more"."""
    potential_decel_mps2: float = POTENTIAL_DECEL_MPS2
    """Leader deceleration assumed by PDCA [m/s^2], positive."""
    lateral_margin_m: float = 0.0
    """Clearance LACA adds to w/2 [m]: 0 is the report's formula (the front-end centres pass
    exactly w/2 apart); fleetsafe's traffic runs can add room for the yawed body."""

    def uncapped(self) -> ThreatParams:
        """The same parameters without a cap (contact inside the delay: DCA inf, LACA +-inf)."""
        return replace(self, cap_mps2=math.inf)

    def __post_init__(self) -> None:
        for name in ("delay_brake_s", "delay_steer_s"):
            if not 0.0 <= getattr(self, name) <= 5.0:
                raise ValueError(f"{name} must be in [0, 5] s, got {getattr(self, name)}")
        if not self.cap_mps2 > 0.0:
            raise ValueError(f"cap_mps2 must be > 0 m/s^2, got {self.cap_mps2}")
        if not 0.0 <= self.lateral_margin_m <= 2.0:
            raise ValueError(f"lateral_margin_m must be in [0, 2] m, got {self.lateral_margin_m}")
        if not self.potential_decel_mps2 > 0.0:
            raise ValueError(
                f"potential_decel_mps2 must be > 0 m/s^2, got {self.potential_decel_mps2}"
            )


def dca(
    xr_m: ArrayLike,
    vf_mps: ArrayLike,
    vp_mps: ArrayLike,
    af_mps2: ArrayLike,
    ap_mps2: ArrayLike,
    *,
    delay_s: float = DEFAULT_DELAY_S,
    cap_mps2: float = DEFAULT_CAP_MPS2,
    contact_time_s: ArrayLike | None = None,
) -> FloatArray:
    """Deceleration for Collision Avoidance [m/s^2, positive = braking needed].

    The smallest constant deceleration the ego must apply from t = delay_s on so that the gap
    never becomes negative, when during the delay the ego keeps its current acceleration af and
    the leader keeps ap throughout (ap is the *assumed* leader acceleration: measured for ODCA,
    potential for PDCA). Closed form (SPEC.md, reconstructed), with the state after the delay
    D_T, vf_T, vp_T, vr_T = vf_T - vp_T:

    - contact inside the delay (t_c <= T, or D_T <= 0) -> +cap; ego stopped after the delay
      -> 0;
    - leader not braking (ap >= 0): max(vr_T, 0)^2 / (2 D_T) - ap (may be negative);
    - leader braking, speeds equalise before it stops (vr_T > 0, 2 D_T / vr_T <= vp_T / |ap|):
      vr_T^2 / (2 D_T) + |ap|;
    - otherwise the ego stops behind the leader's rest point: vf_T^2 / (2 (D_T + S_p)),
      S_p = vp_T^2 / (2 |ap|).

    The result is clipped to [-cap, cap]. ``contact_time_s`` may pass a precomputed
    `contact_time` for the same inputs (it is only used to detect contact inside the delay).
    """
    xr = as_float(xr_m)
    vf = np.maximum(as_float(vf_mps), 0.0)
    vp = np.maximum(as_float(vp_mps), 0.0)
    af = as_float(af_mps2)
    ap = as_float(ap_mps2)
    gap = -xr
    dxf, vf_t = advance(vf, af, delay_s)
    dxp, vp_t = advance(vp, ap, delay_s)
    gap_t = gap - dxf + dxp
    t_c = contact_time(gap, vf, af, vp, ap) if contact_time_s is None else as_float(contact_time_s)
    # The gap after the delay says so too: at a contact a hair past the delay, rounding can
    # leave D_T <= 0 with t_c > T, where the closed forms below would divide by it.
    contact_in_delay = (t_c <= delay_s) | (gap_t <= 0.0)
    vr_t = vf_t - vp_t
    dec_p = -ap  # leader deceleration, > 0 when braking
    with np.errstate(divide="ignore", invalid="ignore"):
        vr_pos = np.maximum(vr_t, 0.0)
        free = vr_pos * vr_pos / (2.0 * gap_t) - ap
        equalise = (vr_t > 0.0) & (2.0 * gap_t * dec_p <= vr_t * vp_t)
        to_equal = vr_t * vr_t / (2.0 * gap_t) + dec_p
        s_p = vp_t * vp_t / (2.0 * dec_p)
        to_stop = vf_t * vf_t / (2.0 * (gap_t + s_p))
    braking = np.where(equalise, to_equal, to_stop)
    out = np.where(ap >= 0.0, free, braking)
    out = np.where(vf_t <= 0.0, 0.0, out)
    out = np.where(contact_in_delay, cap_mps2, out)
    return np.asarray(np.clip(out, -cap_mps2, cap_mps2), dtype=np.float64)


def pdca(
    xr_m: ArrayLike,
    vf_mps: ArrayLike,
    vp_mps: ArrayLike,
    af_mps2: ArrayLike,
    ap_mps2: ArrayLike,
    *,
    delay_s: float = DEFAULT_DELAY_S,
    cap_mps2: float = DEFAULT_CAP_MPS2,
    potential_decel_mps2: float = POTENTIAL_DECEL_MPS2,
    dca_fn: Callable[..., FloatArray] | None = None,
) -> FloatArray:
    """Potential DCA [m/s^2]: DCA with the leader assumed to brake at 0.6 G from now on.

    The assumed leader acceleration is min(ap, -0.6 G), so PDCA >= ODCA always. ``dca_fn``
    may replace `dca` by an equivalent (see `ThreatKernels`).
    """
    ap_assumed = np.minimum(as_float(ap_mps2), -potential_decel_mps2)
    fn = dca if dca_fn is None else dca_fn
    return fn(xr_m, vf_mps, vp_mps, af_mps2, ap_assumed, delay_s=delay_s, cap_mps2=cap_mps2)


def laca(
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
    *,
    delay_s: float = DEFAULT_DELAY_S,
    cap_mps2: float = DEFAULT_CAP_MPS2,
    lateral_margin_m: float = 0.0,
    contact_time_s: ArrayLike | None = None,
) -> tuple[FloatArray, FloatArray]:
    """Lateral Acceleration for Collision Avoidance (right, left) [m/s^2, signed, left +].

    The ego acceleration, applied from t = delay_s until the longitudinal contact time t_c, that
    brings the relative lateral offset to exactly -w/2 (pass on the right) or +w/2 (left), where
    w = wf + wp. During the delay the relative lateral motion keeps vry and ary; afterwards the
    leader keeps its lateral acceleration apy. t_c holds both longitudinal accelerations
    (af, ap), braking vehicles stopping (see `contact_time`).

    - no lateral overlap after the delay (|yr_T| >= w/2) or no contact: 0 both ways;
    - contact inside the delay: -cap (right) and +cap (left);
    - otherwise, tau = t_c - T: a = apy + 2 (+-w/2 - yr_T - vry_T tau) / tau^2.

    Both results are clipped to [-cap, cap]. ``lateral_margin_m`` > 0 aims at w/2 + margin
    instead, and counts as overlap up to w/2 + margin (an extension; the report's formula is
    margin 0).
    """
    yr = as_float(yr_m)
    vry = as_float(vry_mps)
    ary = as_float(ary_mps2)
    apy = as_float(apy_mps2)
    half_w = 0.5 * (as_float(wf_m) + as_float(wp_m))
    t = delay_s
    yr_t = yr + vry * t + 0.5 * ary * t * t
    vry_t = vry + ary * t
    # The margin widens the pair for the overlap test too: between w/2 and w/2 + margin the
    # target is not yet reached, so the steering must not let go there.
    overlap = np.abs(yr_t) < half_w + lateral_margin_m
    t_c = (
        contact_time(-as_float(xr_m), vf_mps, af_mps2, vp_mps, ap_mps2)
        if contact_time_s is None
        else as_float(contact_time_s)
    )
    no_steer = ~overlap | ~np.isfinite(t_c)
    in_delay = t_c <= t
    tau = t_c - t
    target = half_w + lateral_margin_m
    with np.errstate(divide="ignore", invalid="ignore"):
        a_right = apy + 2.0 * (-target - yr_t - vry_t * tau) / (tau * tau)
        a_left = apy + 2.0 * (target - yr_t - vry_t * tau) / (tau * tau)
    right = np.where(no_steer, 0.0, np.where(in_delay, -cap_mps2, a_right))
    left = np.where(no_steer, 0.0, np.where(in_delay, cap_mps2, a_left))
    return (
        np.asarray(np.clip(right, -cap_mps2, cap_mps2), dtype=np.float64),
        np.asarray(np.clip(left, -cap_mps2, cap_mps2), dtype=np.float64),
    )


def ttc(xr_m: ArrayLike, vf_mps: ArrayLike, vp_mps: ArrayLike) -> FloatArray:
    """Time to collision [s] at constant speeds: gap / closing speed; inf when not closing."""
    gap = -as_float(xr_m)
    vr = as_float(vf_mps) - as_float(vp_mps)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(vr > 0.0, gap / vr, np.inf)
    return np.asarray(np.where(gap <= 0.0, 0.0, out), dtype=np.float64)


def thw(xr_m: ArrayLike, vf_mps: ArrayLike) -> FloatArray:
    """Time headway [s]: gap / ego speed; inf for a stopped ego."""
    gap = -as_float(xr_m)
    vf = as_float(vf_mps)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = np.where(vf > 0.0, gap / vf, np.inf)
    return np.asarray(np.where(gap <= 0.0, 0.0, out), dtype=np.float64)


class ThreatIndices(NamedTuple):
    """All threat indices of a batch of (ego, leader) pairs; each field has shape (n,)."""

    dca: FloatArray
    """DCA with the leader's measured acceleration [m/s^2] (equal to ODCA by construction)."""
    odca: FloatArray
    """Overt DCA: leader keeps its measured acceleration [m/s^2]."""
    pdca: FloatArray
    """Potential DCA: leader assumed to brake at 0.6 G [m/s^2]."""
    laca_right: FloatArray
    """LACA to pass on the right [m/s^2, signed]."""
    laca_left: FloatArray
    """LACA to pass on the left [m/s^2, signed]."""
    ttc: FloatArray
    """Time to collision at constant speeds [s]."""
    thw: FloatArray
    """Time headway [s]."""


def capped(idx: ThreatIndices, cap_mps2: float) -> ThreatIndices:
    """``idx`` computed without a cap, as `compute_threat` gives it with ``cap_mps2``: DCA, ODCA,
    PDCA and LACA clipped to [-cap, cap] (which is all the cap does: the same values to the
    bit); TTC and THW as they are."""

    def clip(a: FloatArray) -> FloatArray:
        return np.clip(a, -cap_mps2, cap_mps2)

    return idx._replace(
        dca=clip(idx.dca),
        odca=clip(idx.odca),
        pdca=clip(idx.pdca),
        laca_right=clip(idx.laca_right),
        laca_left=clip(idx.laca_left),
    )


class ThreatKernels(NamedTuple):
    """The functions `compute_threat` computes contact times and DCA with: this module's numpy
    ones by default; a caller may pass equivalents that give the same values faster on its
    arrays (the traffic runs pass compiled ones)."""

    contact_time: Callable[..., FloatArray]
    """Called as `assist.kinematics.contact_time`."""
    dca: Callable[..., FloatArray]
    """Called as `dca` (keyword arguments delay_s, cap_mps2 and contact_time_s)."""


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
    params: ThreatParams = ThreatParams(),
    kernels: ThreatKernels | None = None,
) -> ThreatIndices:
    """Every threat index for a batch of pairs, broadcast to a common shape (``kernels``: see
    `ThreatKernels`)."""
    k = ThreatKernels(contact_time, dca) if kernels is None else kernels
    xr, yr, vf, vp, af, ap, vry, ary, apy, wf, wp = np.broadcast_arrays(
        *(
            as_float(v)
            for v in (
                xr_m,
                yr_m,
                vf_mps,
                vp_mps,
                af_mps2,
                ap_mps2,
                vry_mps,
                ary_mps2,
                apy_mps2,
                wf_m,
                wp_m,
            )
        )
    )
    t_c = k.contact_time(-xr, vf, af, vp, ap)
    o = k.dca(
        xr,
        vf,
        vp,
        af,
        ap,
        delay_s=params.delay_brake_s,
        cap_mps2=params.cap_mps2,
        contact_time_s=t_c,
    )
    p = pdca(
        xr,
        vf,
        vp,
        af,
        ap,
        delay_s=params.delay_brake_s,
        cap_mps2=params.cap_mps2,
        potential_decel_mps2=params.potential_decel_mps2,
        dca_fn=k.dca,
    )
    right, left = laca(
        xr,
        yr,
        vf,
        vp,
        af,
        ap,
        vry,
        ary,
        apy,
        wf,
        wp,
        delay_s=params.delay_steer_s,
        cap_mps2=params.cap_mps2,
        lateral_margin_m=params.lateral_margin_m,
        contact_time_s=t_c,
    )
    return ThreatIndices(
        dca=o,
        odca=o.copy(),
        pdca=p,
        laca_right=right,
        laca_left=left,
        ttc=ttc(xr, vf, vp),
        thw=thw(xr, vf),
    )
