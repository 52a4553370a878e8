"""Closed-form threat indices checked against an independent brute-force simulation.

Everything a test compares against is computed here from first principles: each vehicle follows
piecewise-constant commanded accelerations and never reverses (a braking vehicle stops and stays
stopped), positions are evaluated on dense time grids of these analytic trajectories, the first
zero of the gap and the minimum gap are located on the grid and refined by zooming in, and the
horizon is extended until simple invariants decide the outcome for good:

- the ego is at rest and not accelerating: the gap never decreases again (leaders never reverse);
- the ego is not faster than the leader and the relative acceleration is <= 0: the gap never
  decreases again (a later stop event can only make things safer); "not faster" and "<= 0"
  allow 1e-9 of rounding noise, far below the 1e-3 resolution of the generated inputs;
- no stop event is left and the relative acceleration is > 0 (or 0 while closing): the gap
  will close (used only where the time of contact is not needed).

No expected value reuses `assist.kinematics.advance` / `stop_time` or any formula of the module
under test. The only SPEC.md formula used is the DCA branch condition, and only to label examples
by regime so that every branch is exercised (the labels never enter an expected value).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from assist.kinematics import contact_time
from assist.threat import dca, laca, pdca, thw, ttc

CAP = 10.0
POT = 0.6 * 9.8  # SPEC.md: PDCA assumes the leader brakes at 0.6 G
N_GRID = 4001  # samples per horizon chunk
N_ZOOM = 2001  # samples per zoom into a bracket
FIRST_CHUNK_S = 4.0
MAX_CHUNKS = 60

FAST = settings(max_examples=120, deadline=None)
# The branch-targeted strategies filter by regime on purpose (assume), which the health check
# flags under CI's derandomised profile; the tests still require their examples to run.
_FILTERING = [HealthCheck.filter_too_much, HealthCheck.too_slow]
SLOW = settings(max_examples=80, deadline=None, suppress_health_check=_FILTERING)
BISECT = settings(max_examples=60, deadline=None, suppress_health_check=_FILTERING)


# --------------------------------------------------------------------------------------------
# Brute force: analytic no-reversing trajectories on dense grids
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Motion:
    """A vehicle with initial speed v0 and commanded accelerations (t_start, accel), t_start
    increasing from 0; the speed never goes below zero (it stays at zero while accel <= 0)."""

    v0: float
    phases: tuple[tuple[float, float], ...]

    def phase_starts(self) -> list[tuple[float, float, float, float, float]]:
        """(t_start, t_end, x_start, v_start, accel) for every phase, by stepping through."""
        out = []
        x, v = 0.0, max(self.v0, 0.0)
        for k, (s, a) in enumerate(self.phases):
            e = self.phases[k + 1][0] if k + 1 < len(self.phases) else math.inf
            out.append((s, e, x, v, a))
            if math.isfinite(e):
                x, v, _ = _phase_eval(x, v, a, np.array([e - s]))
                x, v = float(x[0]), float(v[0])
        return out

    def state(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position, speed and effective acceleration at the times t (array)."""
        t = np.asarray(t, dtype=np.float64)
        x = np.zeros_like(t)
        v = np.zeros_like(t)
        a_eff = np.zeros_like(t)
        for s, e, x0, v0, a in self.phase_starts():
            m = (t >= s) & (t < e)
            if m.any():
                xi, vi, ai = _phase_eval(x0, v0, a, t[m] - s)
                x[m], v[m], a_eff[m] = xi, vi, ai
        return x, v, a_eff

    @property
    def last_switch(self) -> float:
        return self.phases[-1][0]


def _phase_eval(
    x0: float, v0: float, a: float, tau: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant commanded acceleration a for tau >= 0 from (x0, v0), never reversing."""
    if a < 0.0:
        t_stop = v0 / -a
        moving = tau < t_stop
        te = np.minimum(tau, t_stop)
        x = x0 + v0 * te + 0.5 * a * te * te
        v = np.where(moving, v0 + a * te, 0.0)
        a_eff = np.where(moving, a, 0.0)
    else:
        x = x0 + v0 * tau + 0.5 * a * tau * tau
        v = v0 + a * tau
        a_eff = np.full_like(tau, a)
    return x, v, a_eff


def ego_motion(vf: float, af: float, delay: float, d: float | None) -> Motion:
    """Ego keeping af; from t = delay on applying -d when d is given."""
    if d is None:
        return Motion(vf, ((0.0, af),))
    return Motion(vf, ((0.0, af), (delay, -d)))


def lead_motion(vp: float, ap: float) -> Motion:
    return Motion(vp, ((0.0, ap),))


@dataclass(frozen=True)
class Outcome:
    contact: bool
    t_contact: float  # first time the gap reaches 0 (nan if contact proven but not located)
    min_gap: float  # smallest gap seen before the contact (or over the whole future)


def _gap(gap0: float, ego: Motion, lead: Motion, t: np.ndarray) -> np.ndarray:
    return gap0 - ego.state(t)[0] + lead.state(t)[0]


def _zoom_min(gap0: float, ego: Motion, lead: Motion, lo: float, hi: float) -> tuple[float, float]:
    """Refined minimum of the gap in [lo, hi] (two dense zooms)."""
    for _ in range(2):
        ts = np.linspace(lo, hi, N_ZOOM)
        g = _gap(gap0, ego, lead, ts)
        i = int(np.argmin(g))
        lo, hi = ts[max(i - 1, 0)], ts[min(i + 1, N_ZOOM - 1)]
    return float(g[i]), float(ts[i])


def _zoom_root(gap0: float, ego: Motion, lead: Motion, lo: float, hi: float) -> float:
    """First time in [lo, hi] with gap <= 0, given gap(lo) > 0 >= gap(hi)."""
    for _ in range(4):
        ts = np.linspace(lo, hi, N_ZOOM)
        g = _gap(gap0, ego, lead, ts)
        j = int(np.flatnonzero(g <= 0.0)[0])
        if j == 0:
            return float(ts[0])
        lo, hi = ts[j - 1], ts[j]
    # finish by bisection
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if _gap(gap0, ego, lead, np.array([mid]))[0] <= 0.0:
            hi = mid
        else:
            lo = mid
    return float(hi)


EPS_V = 1e-9  # m/s: relative speeds below this are rounding noise of the trajectories
EPS_A = 1e-9  # m/s^2: likewise for relative accelerations (inputs are on a 1e-3 grid)


def _fate(ego: Motion, lead: Motion, t: float) -> str | None:
    """What the gap does for ever after t (no commanded change left): 'open' when it never
    decreases again, 'closing' when it decreases without bound, None when undecided yet."""
    _, ve, ae = (float(z[0]) for z in ego.state(np.array([t])))
    _, vl, al = (float(z[0]) for z in lead.state(np.array([t])))
    vr, ar = ve - vl, ae - al
    if (ve <= 0.0 and ae <= 0.0) or (vr <= EPS_V and ar <= EPS_A):
        return "open"
    no_events = not (ae < 0.0 and ve > 0.0) and not (al < 0.0 and vl > 0.0)
    if no_events and (ar > EPS_A or (ar >= -EPS_A and vr > EPS_V)):
        return "closing"
    return None


def simulate(gap0: float, ego: Motion, lead: Motion, *, need_time: bool = True) -> Outcome:
    """Brute-force scan of the gap over [0, inf): first contact and minimum gap."""
    if gap0 <= 0.0:
        return Outcome(True, 0.0, gap0)
    t0, length = 0.0, FIRST_CHUNK_S
    best = math.inf
    last_switch = max(ego.last_switch, lead.last_switch)
    for _ in range(MAX_CHUNKS):
        ts = np.linspace(t0, t0 + length, N_GRID)
        g = _gap(gap0, ego, lead, ts)
        bad = np.flatnonzero(g <= 0.0)
        stop = int(bad[0]) if bad.size else N_GRID
        if stop > 0:
            i = int(np.argmin(g[:stop]))
            gmin, tmin = _zoom_min(gap0, ego, lead, ts[max(i - 1, 0)], ts[min(i + 1, N_GRID - 1)])
            gmin = min(gmin, float(g[i]))
            if gmin <= 0.0:  # a dip between grid points
                lo = ts[max(i - 1, 0)]
                return Outcome(True, _zoom_root(gap0, ego, lead, lo, tmin), min(best, gmin))
            best = min(best, gmin)
        if bad.size:
            return Outcome(True, _zoom_root(gap0, ego, lead, ts[stop - 1], ts[stop]), best)
        te = float(ts[-1])
        fate = _fate(ego, lead, te) if te >= last_switch else None
        if fate == "open":
            return Outcome(False, math.inf, best)
        if fate == "closing" and not need_time:
            return Outcome(True, math.nan, best)
        t0, length = te, 2.0 * length
    raise AssertionError("brute force undecided")  # pragma: no cover


def min_gap_future(gap0: float, ego: Motion, lead: Motion) -> float:
    """Smallest gap over [0, inf), scanning on through any contact (-inf if it closes for good)."""
    t0, length = 0.0, FIRST_CHUNK_S
    best = math.inf
    last_switch = max(ego.last_switch, lead.last_switch)
    for _ in range(MAX_CHUNKS):
        ts = np.linspace(t0, t0 + length, N_GRID)
        g = _gap(gap0, ego, lead, ts)
        i = int(np.argmin(g))
        gmin, _ = _zoom_min(gap0, ego, lead, ts[max(i - 1, 0)], ts[min(i + 1, N_GRID - 1)])
        best = min(best, gmin, float(g[i]))
        te = float(ts[-1])
        fate = _fate(ego, lead, te) if te >= last_switch else None
        if fate == "open":
            return best  # the gap never decreases again
        if fate == "closing":
            return -math.inf  # the gap decreases without bound
        t0, length = te, 2.0 * length
    raise AssertionError("brute force undecided")  # pragma: no cover


def bf_contact_time(gap: float, vf: float, af: float, vp: float, ap: float) -> Outcome:
    return simulate(gap, ego_motion(vf, af, 0.0, None), lead_motion(vp, ap))


def bf_after_delay(v: float, a: float, t: float) -> tuple[float, float]:
    """Displacement and speed after t by fine explicit stepping (independent of Motion)."""
    n = max(1, math.ceil(t / 1e-4))
    h = t / n
    x = 0.0
    for _ in range(n):
        if v <= 0.0 and a <= 0.0:
            break
        if a < 0.0 and v + a * h < 0.0:
            x += v * v / (2.0 * -a)
            v = 0.0
            break
        x += v * h + 0.5 * a * h * h
        v += a * h
    return x, v


def bf_dca_state(gap, vf, vp, af, ap, delay):
    """State after the delay: D_T, vf_T, vp_T (fine stepping)."""
    dxf, vf_t = bf_after_delay(vf, af, delay)
    dxp, vp_t = bf_after_delay(vp, ap, delay)
    return gap - dxf + dxp, vf_t, vp_t


def bf_safe(gap, vf, vp, af, ap, delay, d) -> Outcome:
    return simulate(gap, ego_motion(vf, af, delay, d), lead_motion(vp, ap), need_time=False)


def bf_dca(gap, vf, vp, af, ap, delay, tol=1e-6) -> float:
    """Smallest d in [-cap, cap] for which the simulated gap never closes (bisection)."""
    if bf_safe(gap, vf, vp, af, ap, delay, -CAP).contact is False:
        return -CAP
    if bf_safe(gap, vf, vp, af, ap, delay, CAP).contact:
        return CAP
    lo, hi = -CAP, CAP
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if bf_safe(gap, vf, vp, af, ap, delay, mid).contact:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def scalar(x) -> float:
    return float(np.asarray(x))


# --------------------------------------------------------------------------------------------
# Sanity of the brute force itself (hand-checkable cases)
# --------------------------------------------------------------------------------------------


def test_brute_force_sanity():
    # constant speeds: 20 m at 5 m/s closing -> 4 s
    assert bf_contact_time(20.0, 15.0, 0.0, 10.0, 0.0).t_contact == pytest.approx(4.0, abs=1e-9)
    # leader at rest, ego 10 m/s braking 2 m/s^2 stops after 25 m: 30 m gap never closes
    out = bf_contact_time(30.0, 10.0, -2.0, 0.0, 0.0)
    assert not out.contact and out.min_gap == pytest.approx(5.0, abs=1e-9)
    # 24 m gap: 24 = 10 t - t^2 first at t = 4 s
    assert bf_contact_time(24.0, 10.0, -2.0, 0.0, 0.0).t_contact == pytest.approx(4.0, abs=1e-9)
    # leader braking 10 m/s at -5 stops after 10 m at 2 s; ego at 5 m/s, gap 5 -> 15 m at 3 s
    assert bf_contact_time(5.0, 5.0, 0.0, 10.0, -5.0).t_contact == pytest.approx(3.0, abs=1e-9)
    # DCA by bisection: leader at rest 25 m ahead, ego 10 m/s, no delay -> 2 m/s^2
    assert bf_dca(25.0, 10.0, 0.0, 0.0, 0.0, 0.0) == pytest.approx(2.0, abs=1e-5)
    # equal speeds and accelerations after a 10 ms delay: the gap stays 0.5 m (rounding of the
    # two trajectories must not read as a slow closing)
    same = min_gap_future(0.5, ego_motion(0.001, 0.001, 0.01, -0.001), lead_motion(0.001, 0.001))
    assert same == pytest.approx(0.5, abs=1e-12)
    # stepping helper
    assert bf_after_delay(10.0, -4.0, 5.0) == pytest.approx((12.5, 0.0))


# --------------------------------------------------------------------------------------------
# Strategies
# --------------------------------------------------------------------------------------------


def q(lo: float, hi: float, step: float = 1e-3) -> st.SearchStrategy[float]:
    """Floats in [lo, hi] on a physical resolution grid (mm, mm/s, mm/s^2, ms): sub-resolution
    values such as 1e-133 m/s^2 would only make times of 1e60 s that no float position can
    resolve, in the brute force as in any simulation."""
    return st.integers(round(lo / step), round(hi / step)).map(lambda k: k * step)


speeds = q(0.0, 40.0)
accels = q(-9.0, 3.0)
gaps = q(0.5, 100.0)
delays = st.one_of(st.just(0.0), st.just(0.01), q(0.0, 1.0))
widths = q(1.5, 2.6)


# --------------------------------------------------------------------------------------------
# 1. contact_time
# --------------------------------------------------------------------------------------------


def _check_contact(gap, vf, af, vp, ap):
    t_cf = scalar(contact_time(gap, vf, af, vp, ap))
    bf = bf_contact_time(gap, vf, af, vp, ap)
    if bf.contact:
        assert math.isfinite(t_cf), (bf, t_cf)
        assert t_cf == pytest.approx(bf.t_contact, rel=1e-7, abs=1e-7)
    else:
        # a gap that only grazes zero (within rounding) may count either way
        if bf.min_gap > 1e-7 * (1.0 + gap):
            assert t_cf == math.inf, (bf, t_cf)
    return t_cf, bf


def _kinds(gap, vf, af, vp, ap, bf: Outcome) -> set[str]:
    kinds = set()
    if gap <= 0.0:
        kinds.add("closed")
    if af == 0.0 and ap == 0.0:
        kinds.add("const")
    if af > 0.0:
        kinds.add("ego_accel")
    if ap < 0.0 and vp > 0.0 and bf.contact:
        kinds.add("contact_after_lead_stops" if bf.t_contact > vp / -ap else "contact_lead_moving")
    if af < 0.0 and not bf.contact:
        kinds.add("ego_stops_short")
    return kinds


@FAST
@given(gaps, speeds, accels, speeds, accels)
def test_contact_time_random(gap, vf, af, vp, ap):
    _, bf = _check_contact(gap, vf, af, vp, ap)
    for k in _kinds(gap, vf, af, vp, ap, bf):
        event(k)


@pytest.mark.parametrize(
    "kind",
    ["const", "ego_accel", "contact_lead_moving", "contact_after_lead_stops", "ego_stops_short"],
)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_contact_time_cases(kind, data):
    gap = data.draw(gaps)
    vp = data.draw(speeds)
    if kind == "const":
        af = ap = 0.0
        vf = data.draw(q(0.0, 40.0))
    elif kind == "ego_accel":
        af = data.draw(q(0.01, 3.0))
        ap = data.draw(accels)
        vf = data.draw(speeds)
    elif kind == "contact_lead_moving":
        vp = data.draw(q(5.0, 40.0))
        ap = data.draw(q(-4.0, -0.05))
        af = data.draw(q(-2.0, 3.0))
        vf = vp + data.draw(q(0.0, 20.0))
    elif kind == "contact_after_lead_stops":
        vp = data.draw(q(0.0, 20.0))
        ap = data.draw(q(-9.0, -1.0))
        af = data.draw(q(-2.0, 3.0))
        vf = data.draw(speeds)
    else:
        af = data.draw(q(-9.0, -0.05))
        ap = data.draw(q(-2.0, 3.0))
        vf = data.draw(q(0.0, 25.0))
    bf = bf_contact_time(gap, vf, af, vp, ap)
    assume(kind in _kinds(gap, vf, af, vp, ap, bf))
    t_cf, _ = _check_contact(gap, vf, af, vp, ap)
    if kind == "ego_stops_short":
        assume(bf.min_gap > 1e-6)
        assert t_cf == math.inf


@pytest.mark.parametrize(
    ("gap", "vf", "af", "vp", "ap"),
    [
        (0.5, 0.577, -2.173, 0.0, 0.0),  # ego stops after 0.077 m, leader at rest
        (0.5, 0.007, -0.05, 0.0, 0.0),  # ego stops after 0.49 mm
        (10.0, 0.577, -2.173, 3.0, -6.0),  # leader stops first, ego stops 10 m short
    ],
)
def test_contact_time_ego_stopping_short_of_stopped_leader_is_inf(gap, vf, af, vp, ap):
    """Both end at rest with the gap open: the gap can never close again."""
    stop_f = vf * vf / (2.0 * -af)
    stop_p = vp * vp / (2.0 * -ap) if ap < 0.0 else 0.0
    assert gap + stop_p - stop_f > 0.0  # premise, by hand
    assert not bf_contact_time(gap, vf, af, vp, ap).contact
    assert scalar(contact_time(gap, vf, af, vp, ap)) == math.inf


@FAST
@given(q(-50.0, 0.0), speeds, accels, speeds, accels)
def test_contact_time_gap_closed(gap, vf, af, vp, ap):
    assert scalar(contact_time(gap, vf, af, vp, ap)) == 0.0


# --------------------------------------------------------------------------------------------
# 2. DCA against brute force
# --------------------------------------------------------------------------------------------

DCA_REGIMES = ["lead_accel", "lead_const", "brake_equalise", "brake_stop"]


def _dca_regime(gap, vf, vp, af, ap, delay) -> str:
    bf = bf_contact_time(gap, vf, af, vp, ap)
    if bf.contact and bf.t_contact <= delay + 1e-9:
        return "contact_in_delay"
    d_t, vf_t, vp_t = bf_dca_state(gap, vf, vp, af, ap, delay)
    if vf_t <= 0.0:
        return "ego_stopped"
    if ap > 0.0:
        return "lead_accel"
    if ap == 0.0:
        return "lead_const"
    vr_t = vf_t - vp_t
    # speeds can equalise before the leader stops only if the ego is faster and the time to
    # close the relative speed at the rate that exactly touches (2 D / vr) comes before the
    # leader's stop
    if vr_t > 0.0 and vp_t > 0.0 and 2.0 * d_t / vr_t < vp_t / -ap:
        return "brake_equalise"
    return "brake_stop"


def _dca_draw(data, regime):
    gap = data.draw(gaps, label="gap")
    vf = data.draw(speeds, label="vf")
    vp = data.draw(speeds, label="vp")
    af = data.draw(accels, label="af")
    delay = data.draw(delays, label="delay")
    if regime == "lead_accel":
        ap = data.draw(q(0.001, 3.0), label="ap")
    elif regime == "lead_const":
        ap = 0.0
    elif regime == "brake_equalise":
        # a faster ego behind a long, gentle stop: the touch can happen while both move
        ap = data.draw(q(-4.0, -0.05), label="ap_gentle")
        vp = data.draw(q(5.0, 38.0), label="vp_fast")
        dv = data.draw(q(0.5, 40.0 - vp), label="dv")
        vf = vp + dv
        af = data.draw(q(-3.0, 3.0), label="af_mild")
        lo = max(0.5, dv * dv / (2.0 * (CAP - ap)))
        hi = min(100.0, dv * vp / (2.0 * -ap))
        assume(lo < hi)
        gap = round(lo + data.draw(q(0.0, 1.0), label="frac") * (hi - lo), 3)
    else:
        ap = data.draw(q(-9.0, -0.001), label="ap")
    return gap, vf, vp, af, ap, delay


def _touching_expected(regime, gap, vf, vp, af, ap, delay) -> bool:
    """Whether the gap actually touches 0 at the minimal deceleration (not asymptotic)."""
    if regime in ("lead_accel", "lead_const"):
        _, vf_t, vp_t = bf_dca_state(gap, vf, vp, af, ap, delay)
        return vf_t - vp_t > 1e-9
    return True


@pytest.mark.parametrize("regime", DCA_REGIMES)
@SLOW
@given(data=st.data())
def test_dca_is_minimal_safe_deceleration(regime, data):
    gap, vf, vp, af, ap, delay = _dca_draw(data, regime)
    assume(_dca_regime(gap, vf, vp, af, ap, delay) == regime)
    value = scalar(dca(-gap, vf, vp, af, ap, delay_s=delay, cap_mps2=CAP))
    assume(-CAP + 0.1 < value < CAP - 0.1)
    event(f"dca sign {'neg' if value < 0 else 'pos'}")

    # at DCA the gap may touch zero (within rounding) but never goes meaningfully below it
    at = min_gap_future(gap, ego_motion(vf, af, delay, value), lead_motion(vp, ap))
    tol = 1e-6 * (1.0 + gap)
    assert at >= -tol, f"DCA={value} lets the gap close: min gap {at}"
    if _touching_expected(regime, gap, vf, vp, af, ap, delay):
        assert at <= tol, f"DCA={value} is not minimal: min gap {at}"

    delta = 0.05
    less = bf_safe(gap, vf, vp, af, ap, delay, value - delta)
    assert less.contact, f"DCA - delta = {value - delta} avoids contact: {less}"
    more = simulate(gap, ego_motion(vf, af, delay, value + delta), lead_motion(vp, ap))
    assert not more.contact and more.min_gap > 0.0, more


@pytest.mark.parametrize("regime", DCA_REGIMES)
@BISECT
@given(data=st.data())
def test_dca_matches_bisection(regime, data):
    gap, vf, vp, af, ap, delay = _dca_draw(data, regime)
    assume(_dca_regime(gap, vf, vp, af, ap, delay) == regime)
    value = scalar(dca(-gap, vf, vp, af, ap, delay_s=delay, cap_mps2=CAP))
    expected = bf_dca(gap, vf, vp, af, ap, delay)
    assert value == pytest.approx(expected, abs=1e-4), (value, expected)


@FAST
@given(q(0.5, 20.0), q(5.0, 40.0), speeds, accels, accels, q(0.1, 1.0))
def test_dca_contact_inside_delay_is_cap(gap, vf, vp, af, ap, delay):
    bf = bf_contact_time(gap, vf, af, vp, ap)
    assume(bf.contact and bf.t_contact < delay - 1e-6)
    assert scalar(dca(-gap, vf, vp, af, ap, delay_s=delay, cap_mps2=CAP)) == CAP


def test_dca_at_a_contact_just_past_the_delay_is_cap_not_negative():
    # Contact a hair past T = 0.01 s (t_c = 0.010000000000000054 s), where rounding leaves the
    # gap after the delay at -3.5e-18 m: the closed forms would divide by it (-10 capped,
    # -7e13 uncapped: "no braking needed" at the moment of contact). Both forms give +cap.
    from service import compiled

    pair = (-1.2107396624448356e-4, 1.8146678376374226, 1.8127132613277208,
            1.5465904448898016, -0.4839736180594958)  # fmt: skip
    for cap in (CAP, math.inf):
        for fn in (dca, compiled.dca):
            assert scalar(fn(*pair, delay_s=0.01, cap_mps2=cap)) == cap, (fn, cap)
    idx = compiled.compute_threat(pair[0], 0.0, *pair[1:], 0.0, 0.0, 0.0, 1.8, 1.8)
    assert scalar(idx.dca) == scalar(idx.pdca) == CAP  # the default params: T = 0.01 s


@FAST
@given(gaps, q(0.0, 5.0), speeds, q(-9.0, 0.0), accels, delays)
def test_dca_ego_stopped_after_delay_is_zero(gap, vf, vp, af, ap, delay):
    bf = bf_contact_time(gap, vf, af, vp, ap)
    assume(not (bf.contact and bf.t_contact <= delay + 1e-6))
    _, vf_t, _ = bf_dca_state(gap, vf, vp, af, ap, delay)
    assume(vf_t <= 0.0)
    assert scalar(dca(-gap, vf, vp, af, ap, delay_s=delay, cap_mps2=CAP)) == 0.0
    # and zero deceleration is indeed safe: the stopped ego stays stopped
    assert not bf_safe(gap, vf, vp, af, ap, delay, 0.0).contact


@FAST
@given(q(-100.0, 100.0), speeds, speeds, accels, accels, delays)
def test_dca_within_cap(xr, vf, vp, af, ap, delay):
    value = scalar(dca(xr, vf, vp, af, ap, delay_s=delay, cap_mps2=CAP))
    assert -CAP <= value <= CAP and not math.isnan(value)


# --------------------------------------------------------------------------------------------
# 3. PDCA >= ODCA
# --------------------------------------------------------------------------------------------


@FAST
@given(q(-100.0, -0.5), speeds, speeds, accels, accels, delays)
def test_pdca_at_least_odca(xr, vf, vp, af, ap, delay):
    o = scalar(dca(xr, vf, vp, af, ap, delay_s=delay, cap_mps2=CAP))
    p = scalar(pdca(xr, vf, vp, af, ap, delay_s=delay, cap_mps2=CAP))
    assert p >= o - 1e-12, (p, o)
    # and it is DCA with the assumed leader deceleration
    q = scalar(dca(xr, vf, vp, af, min(ap, -POT), delay_s=delay, cap_mps2=CAP))
    assert p == pytest.approx(q, rel=1e-12, abs=1e-12)


# --------------------------------------------------------------------------------------------
# 4. LACA against brute force
# --------------------------------------------------------------------------------------------


def bf_lateral(yr, vry, ary, apy, a, delay, t_end, dt=1e-3):
    """Relative lateral offset at t_end by stepping: relative accel ary during the delay, then
    a - apy (ego absolute a, leader apy)."""

    def step(y, v, acc, duration):
        n = max(1, math.ceil(duration / dt))
        h = duration / n
        k = np.arange(n)
        vk = v + acc * h * k
        y = y + float(np.sum(vk * h + 0.5 * acc * h * h))
        return y, v + acc * duration

    y, v = yr, vry
    if delay > 0.0:
        y, v = step(y, v, ary, delay)
    if t_end > delay:
        y, v = step(y, v, a - apy, t_end - delay)
    return y


LACA_CASES = [
    "lead_not_braking",
    "brake_contact_moving",
    "brake_contact_stopped",
    "stopped_in_delay",
]


def _laca_draw(data, case):
    gap = data.draw(q(0.5, 60.0), label="gap")
    vp = data.draw(speeds, label="vp")
    vf = vp + data.draw(q(0.0, 25.0), label="dv")
    af = data.draw(accels, label="af")
    delay = data.draw(delays, label="delay")
    if case == "lead_not_braking":
        ap = data.draw(st.one_of(st.just(0.0), q(0.0, 3.0)), label="ap")
    elif case == "stopped_in_delay":
        vp = data.draw(q(0.0, 4.0), label="vp_small")
        vf = vp + data.draw(q(0.0, 25.0), label="dv2")
        ap = data.draw(q(-9.0, -4.0), label="ap")
        delay = data.draw(q(0.2, 1.0), label="delay_long")
    elif case == "brake_contact_moving":
        vp = data.draw(q(5.0, 40.0), label="vp_fast")
        vf = vp + data.draw(q(0.0, 25.0), label="dv2")
        ap = data.draw(q(-3.0, -0.05), label="ap")
        af = data.draw(q(-1.0, 3.0), label="af_mild")
    else:
        vp = data.draw(q(0.0, 15.0), label="vp_slow")
        vf = vp + data.draw(q(0.0, 25.0), label="dv2")
        ap = data.draw(q(-9.0, -2.0), label="ap")
        af = data.draw(q(-1.0, 3.0), label="af_mild")
    yr = data.draw(q(-2.5, 2.5), label="yr")
    vry = data.draw(q(-2.0, 2.0), label="vry")
    ary = data.draw(q(-3.0, 3.0), label="ary")
    apy = data.draw(q(-3.0, 3.0), label="apy")
    wf = data.draw(widths, label="wf")
    wp = data.draw(widths, label="wp")
    return gap, yr, vf, vp, af, ap, vry, ary, apy, wf, wp, delay


def _laca_case(gap, vf, vp, af, ap, delay, bf: Outcome) -> str | None:
    if ap >= 0.0:
        return "lead_not_braking"
    t_stop = vp / -ap
    if t_stop <= delay:
        return "stopped_in_delay"
    return "brake_contact_moving" if bf.t_contact < t_stop else "brake_contact_stopped"


@pytest.mark.parametrize("case", LACA_CASES)
@SLOW
@given(data=st.data())
def test_laca_reaches_edges_at_contact(case, data):
    gap, yr, vf, vp, af, ap, vry, ary, apy, wf, wp, delay = _laca_draw(data, case)
    half_w = 0.5 * (wf + wp)
    bf = bf_contact_time(gap, vf, af, vp, ap)
    assume(bf.contact and bf.t_contact > delay + 1e-3)
    assume(_laca_case(gap, vf, vp, af, ap, delay, bf) == case)
    yr_t = bf_lateral(yr, vry, ary, apy, 0.0, delay, delay)
    assume(abs(yr_t) < half_w - 1e-6)
    right, left = (
        scalar(z)
        for z in laca(-gap, yr, vf, vp, af, ap, vry, ary, apy, wf, wp, delay_s=delay, cap_mps2=CAP)
    )
    assert right <= left
    inside = [(v, s) for v, s in ((right, -half_w), (left, half_w)) if abs(v) < CAP]
    assume(inside)
    for value, target in inside:
        y_c = bf_lateral(yr, vry, ary, apy, value, delay, bf.t_contact)
        assert y_c == pytest.approx(target, abs=1e-5), (value, target, y_c, bf)
    # steering harder than needed overshoots the edge, less falls short (monotone in a)
    for value, target in inside:
        sign = 1.0 if target > 0 else -1.0
        y_more = bf_lateral(yr, vry, ary, apy, value + sign * 0.1, delay, bf.t_contact)
        assert sign * (y_more - target) > 0.0


def _mirror(gap, yr, vf, vp, af, ap, vry, ary, apy, wf, wp, delay):
    a = laca(-gap, yr, vf, vp, af, ap, vry, ary, apy, wf, wp, delay_s=delay, cap_mps2=CAP)
    b = laca(-gap, -yr, vf, vp, af, ap, -vry, -ary, -apy, wf, wp, delay_s=delay, cap_mps2=CAP)
    return [scalar(z) for z in a], [scalar(z) for z in b]


@FAST
@given(
    gaps,
    q(-4.0, 4.0),
    speeds,
    speeds,
    accels,
    accels,
    q(-3.0, 3.0),
    q(-3.0, 3.0),
    q(-3.0, 3.0),
    widths,
    widths,
    delays,
)
def test_laca_order_and_mirror(gap, yr, vf, vp, af, ap, vry, ary, apy, wf, wp, delay):
    (right, left), (right2, left2) = _mirror(gap, yr, vf, vp, af, ap, vry, ary, apy, wf, wp, delay)
    assert right <= left and right2 <= left2
    assert -CAP <= right <= CAP and -CAP <= left <= CAP
    assert right2 == pytest.approx(-left, rel=1e-12, abs=1e-12)
    assert left2 == pytest.approx(-right, rel=1e-12, abs=1e-12)


@FAST
@given(data=st.data())
def test_laca_zero_without_overlap_or_contact(data):
    gap, yr, vf, vp, af, ap, vry, ary, apy, wf, wp, delay = _laca_draw(data, "lead_not_braking")
    yr = data.draw(q(-6.0, 6.0), label="yr_wide")
    vf = data.draw(speeds, label="vf_any")
    ap = data.draw(accels, label="ap_any")
    half_w = 0.5 * (wf + wp)
    bf = bf_contact_time(gap, vf, af, vp, ap)
    yr_t = bf_lateral(yr, vry, ary, apy, 0.0, delay, delay)
    no_overlap = abs(yr_t) > half_w + 1e-6
    no_contact = not bf.contact and bf.min_gap > 1e-6
    assume(no_overlap or no_contact)
    event("no_overlap" if no_overlap else "no_contact")
    right, left = laca(-gap, yr, vf, vp, af, ap, vry, ary, apy, wf, wp, delay_s=delay, cap_mps2=CAP)
    assert scalar(right) == 0.0 and scalar(left) == 0.0


def test_laca_zero_for_ego_stopping_short_of_stopped_leader():
    """Ego 0.577 m/s braking at 2.173 m/s^2 stops after 7.7 cm, 50 cm behind a leader at rest
    that is moving sideways (apy = 1): no contact, so no steering is needed."""
    assert not bf_contact_time(0.5, 0.577, -2.173, 0.0, 0.0).contact
    right, left = laca(
        -0.5, 0.2, 0.577, 0.0, -2.173, 0.0, 0.0, 0.0, 1.0, 1.8, 1.8, delay_s=0.01, cap_mps2=CAP
    )
    assert (scalar(right), scalar(left)) == (0.0, 0.0)


@FAST
@given(
    q(0.5, 15.0),
    q(-0.5, 0.5),
    q(10.0, 40.0),
    q(0.0, 10.0),
    accels,
    accels,
    q(-1.0, 1.0),
    q(-1.0, 1.0),
    q(-3.0, 3.0),
    widths,
    widths,
    q(0.2, 1.0),
)
def test_laca_contact_inside_delay_is_cap(gap, yr, vf, vp, af, ap, vry, ary, apy, wf, wp, delay):
    bf = bf_contact_time(gap, vf, af, vp, ap)
    assume(bf.contact and bf.t_contact < delay - 1e-6)
    yr_t = bf_lateral(yr, vry, ary, apy, 0.0, delay, delay)
    assume(abs(yr_t) < 0.5 * (wf + wp) - 1e-6)
    right, left = laca(-gap, yr, vf, vp, af, ap, vry, ary, apy, wf, wp, delay_s=delay, cap_mps2=CAP)
    assert scalar(right) == -CAP and scalar(left) == CAP


# --------------------------------------------------------------------------------------------
# 5. vectorised == scalar
# --------------------------------------------------------------------------------------------


def _batch(rng: np.random.Generator, n: int = 200) -> dict[str, np.ndarray]:
    def pick(lo, hi, specials):
        x = rng.uniform(lo, hi, n)
        m = rng.random(n) < 0.15
        x[m] = rng.choice(specials, m.sum())
        return x

    return {
        "xr": pick(-100.0, 2.0, [0.0, -0.5, 1.0]),
        "yr": pick(-4.0, 4.0, [0.0, 1.8, -1.8]),
        "vf": pick(0.0, 40.0, [0.0]),
        "vp": pick(0.0, 40.0, [0.0]),
        "af": pick(-9.0, 3.0, [0.0, -5.88]),
        "ap": pick(-9.0, 3.0, [0.0, -5.88]),
        "vry": pick(-3.0, 3.0, [0.0]),
        "ary": pick(-3.0, 3.0, [0.0]),
        "apy": pick(-3.0, 3.0, [0.0]),
        "wf": pick(1.5, 2.6, [1.8]),
        "wp": pick(1.5, 2.6, [1.8]),
    }


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("delay", [0.0, 0.01, 0.6])
def test_vectorised_equals_scalar(seed, delay):
    b = _batch(np.random.default_rng(seed))
    kw = {"delay_s": delay, "cap_mps2": CAP}
    lon = ("xr", "vf", "vp", "af", "ap")
    lat = ("xr", "yr", "vf", "vp", "af", "ap", "vry", "ary", "apy", "wf", "wp")
    funcs = {
        "dca": lambda *a: dca(*a, **kw),
        "pdca": lambda *a: pdca(*a, **kw),
        "laca_r": lambda *a: laca(*a, **kw)[0],
        "laca_l": lambda *a: laca(*a, **kw)[1],
        "ttc": ttc,
        "thw": thw,
        "contact_time": lambda xr, vf, vp, af, ap: contact_time(-xr, vf, af, vp, ap),
    }
    args_of = {
        "dca": lon,
        "pdca": lon,
        "laca_r": lat,
        "laca_l": lat,
        "ttc": ("xr", "vf", "vp"),
        "thw": ("xr", "vf"),
        "contact_time": lon,
    }
    n = len(b["xr"])
    for name, f in funcs.items():
        keys = args_of[name]
        vec = np.asarray(f(*(b[k] for k in keys)))
        assert vec.shape == (n,), name
        assert not np.isnan(vec).any(), name
        one = np.array([scalar(f(*(float(b[k][i]) for k in keys))) for i in range(n)])
        assert np.array_equal(vec, one), (name, np.flatnonzero(vec != one))


# --------------------------------------------------------------------------------------------
# 6. TTC / THW
# --------------------------------------------------------------------------------------------


@FAST
@given(gaps, speeds, speeds)
def test_ttc_basics(gap, vf, vp):
    value = scalar(ttc(-gap, vf, vp))
    if vf <= vp:
        assert value == math.inf
    else:
        assert value == pytest.approx(gap / (vf - vp), rel=1e-12)
        # at constant speeds the brute-force contact time agrees
        bf = bf_contact_time(gap, vf, 0.0, vp, 0.0)
        assert value == pytest.approx(bf.t_contact, rel=1e-7, abs=1e-7)


@FAST
@given(gaps, speeds)
def test_thw_basics(gap, vf):
    value = scalar(thw(-gap, vf))
    if vf == 0.0:
        assert value == math.inf
    else:
        assert value == pytest.approx(gap / vf, rel=1e-12)


@pytest.mark.parametrize("yr", [1.85, -1.95, 2.05])
def test_laca_keeps_steering_inside_the_lateral_margin(yr):
    """With a lateral margin the target is w/2 + margin, and a pair whose offset after the
    delay lies between w/2 and w/2 + margin has not reached it: LACA still asks for the rest
    (toward the side the ego is on, and the whole way to the other side), while without the
    margin there is nothing to avoid. Before, the overlap test used w/2 alone, so the steering
    let go 0.3 m short of its target."""
    args = (-20.0, yr, 20.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.8, 1.8)
    right0, left0 = laca(*args, delay_s=0.2, cap_mps2=CAP)
    assert (scalar(right0), scalar(left0)) == (0.0, 0.0)
    right, left = laca(*args, delay_s=0.2, cap_mps2=CAP, lateral_margin_m=0.3)
    tau = 20.0 / 15.0 - 0.2  # contact at the constant closing speed, after the delay
    near = math.copysign(2.1, yr)  # w/2 + margin on the ego's side
    want_near = 2.0 * (near - yr) / tau**2
    want_far = 2.0 * (-near - yr) / tau**2
    got_near, got_far = (scalar(left), scalar(right)) if yr > 0 else (scalar(right), scalar(left))
    assert got_near == pytest.approx(want_near, rel=1e-12)
    assert got_far == pytest.approx(want_far, rel=1e-12)
    assert abs(got_near) < abs(got_far)
