"""The compiled bicycle model equals assist's numpy form bit for bit (run results rest on it)."""

from __future__ import annotations

import numpy as np
import pytest

from assist import vehicle as numpy_form
from assist.vehicle import BicycleState, VehicleParams, bicycle_from_front
from service.compiled import bicycle_step

VEH = VehicleParams()


def _random_batch(rng: np.random.Generator, n: int) -> BicycleState:
    """States around every branch of the model: stopped, kinematic (< 2 m/s), the switch
    speed itself, dynamic; commands that saturate the friction circle; steering at the stop."""
    vx = rng.choice([0.0, 0.5, 1.99, 2.0, 2.01, 10.0, 30.0], n) * rng.uniform(0.5, 1.5, n)
    vx *= rng.random(n) > 0.1
    return BicycleState(
        rng.normal(0, 100, n), rng.normal(0, 3, n), rng.normal(0, 0.2, n), vx,
        rng.normal(0, 1, n), rng.normal(0, 0.5, n), rng.normal(0, 3, n), rng.normal(0, 3, n),
    )  # fmt: skip


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(a.view(np.int64), b.view(np.int64))


def test_compiled_substeps_equal_the_numpy_form_bit_for_bit():
    rng = np.random.default_rng(7)
    compared = kinematic = saturated = radial = 0
    for trial in range(400):
        n = int(rng.integers(1, 12))
        st = _random_batch(rng, n)
        ax = rng.normal(-3.0, 6.0, n)
        delta = rng.normal(0.0, 0.3, n)
        mu = rng.uniform(0.1, 1.0, n) if trial % 3 == 0 else float(rng.choice([0.2, 0.4, 1.0]))
        dt = 0.1 if trial % 4 else 0.013  # 3 sub-steps of 4.33 ms: not a multiple of 5 ms
        for _ in range(4):
            fast = bicycle_step(st, ax, delta, mu, dt, VEH)
            ref = numpy_form.bicycle_step(st, ax, delta, mu, dt, VEH)
            for name, a, b in zip(BicycleState._fields, fast, ref, strict=True):
                assert _same_bits(a, b), (trial, name, a, b)
                compared += a.size
            kinematic += int(np.count_nonzero((st.vx_mps > 0) & (st.vx_mps < 2.0)))
            saturated += int(np.count_nonzero(np.abs(ax) > np.asarray(mu) * 9.81))
            # The front axle's demand outside its friction circle: the radial scaling.
            fz_f = VEH.mass_kg * 9.81 * VEH.lr_m / VEH.wheelbase_m
            fx_f = fz_f * np.clip(ax, -np.asarray(mu) * 9.81, np.asarray(mu) * 9.81) / 9.81
            slip = np.clip(delta, -0.6, 0.6) - (st.vy_mps + VEH.lf_m * st.r_radps) / np.maximum(
                st.vx_mps, 2.0
            )
            demand = np.hypot(fx_f, VEH.cf_n_per_rad * slip)
            radial += int(np.count_nonzero((st.vx_mps >= 2.0) & (demand > np.asarray(mu) * fz_f)))
            st = ref
    # The comparison covered the branches it is meant to.
    assert compared > 20_000 and kinematic > 500 and saturated > 500 and radial > 500


def test_compiled_step_broadcasts_its_inputs():
    # Every field comes back in the shape of all inputs broadcast together (the numpy form
    # keeps a field 0-d when it depends on 0-d inputs only); the values are the same.
    st = bicycle_from_front(0.0, 0.0, 20.0, VEH)  # 0-d state
    cases = ((-3.0, np.array([0.0, 0.05, -0.05])), (np.array([-1.0, 1.0]), 0.02), (-3.0, 0.02))
    for ax, delta in cases:
        fast = bicycle_step(st, ax, delta, 0.8, 0.1, VEH)
        ref = numpy_form.bicycle_step(st, ax, delta, 0.8, 0.1, VEH)
        shape = np.broadcast_shapes(np.shape(ax), np.shape(delta))
        for a, b in zip(fast, ref, strict=True):
            assert _same_bits(a, np.broadcast_to(b, shape).copy())


def test_compiled_step_leaves_its_inputs_alone():
    st = bicycle_from_front(np.zeros(3), 0.0, np.array([5.0, 15.0, 25.0]), VEH)
    before = [a.copy() for a in st]
    bicycle_step(st, np.full(3, -4.0), np.full(3, 0.02), 0.8, 0.1, VEH)
    for a, b in zip(st, before, strict=True):
        np.testing.assert_array_equal(a, b)


def _pairs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, ...]:
    """(ego, leader) pairs around every case of DCA and the contact time: gap closed, ego or
    leader at rest, braking to a stop inside or after the delay, accelerating, equal speeds."""

    def pick(*vals: float) -> np.ndarray:
        return rng.choice(vals, n) * rng.uniform(0.3, 1.5, n)

    xr = -np.abs(rng.normal(20, 25, n)) * (rng.random(n) > 0.05) + (rng.random(n) < 0.03) * 2.0
    vf, vp = pick(0.0, 5.0, 15.0, 30.0), pick(0.0, 5.0, 15.0, 30.0)
    af = pick(0.0, -1.0, -8.0, 2.0) * (rng.random(n) > 0.1)
    ap = pick(0.0, -1.0, -8.0, 2.0) * (rng.random(n) > 0.1)
    lateral = [rng.normal(0, s, n) for s in (1.5, 0.5, 1.0, 1.0)]
    return (
        xr,
        lateral[0],
        vf,
        vp,
        af,
        ap,
        *lateral[1:],
        rng.uniform(1.6, 2.0, n),
        rng.uniform(1.6, 2.5, n),
    )


def test_compiled_threat_indices_equal_assists_bit_for_bit():
    from assist import kinematics, threat
    from service import compiled

    rng = np.random.default_rng(11)
    seen_contact = seen_free = seen_steer = seen_in_delay = 0
    for trial in range(150):
        args = _pairs(rng, int(rng.integers(1, 2000)))
        xr, vf, vp, af, ap = args[0], args[2], args[3], args[4], args[5]
        t_ref = kinematics.contact_time(-xr, vf, af, vp, ap)
        assert _same_bits(compiled.contact_time(-xr, vf, af, vp, ap), t_ref)
        params = threat.ThreatParams(
            delay_brake_s=float(rng.choice([0.0, 0.2, 0.5])),
            delay_steer_s=float(rng.choice([0.0, 0.2, 0.5])),
            lateral_margin_m=float(rng.choice([0.0, 0.3])),
        )
        ref = threat.compute_threat(*args, params)
        # The compiled kernels inside assist's function, and the one-pass compiled function.
        kernels = threat.compute_threat(*args, params, kernels=compiled.KERNELS)
        whole = compiled.compute_threat(*args, params)
        for name in ref._fields:
            assert _same_bits(getattr(kernels, name), getattr(ref, name)), (trial, name)
            assert _same_bits(getattr(whole, name), getattr(ref, name)), (trial, name)
        # Uncapped, then clipped (what the avoidance law and the rest of a run take): the
        # capped values to the bit, in both forms; a value at the cap was the cap or more.
        raw = threat.compute_threat(*args, params.uncapped())
        raw_c = compiled.compute_threat(*args, params.uncapped())
        for name in ref._fields:
            assert _same_bits(getattr(raw_c, name), getattr(raw, name)), (trial, name)
        for back in (threat.capped(raw, params.cap_mps2), threat.capped(raw_c, params.cap_mps2)):
            for name in ref._fields:
                assert _same_bits(getattr(back, name), getattr(ref, name)), (trial, name)
        assert np.all(raw.laca_left[ref.laca_left == params.cap_mps2] >= params.cap_mps2)
        seen_contact += int(np.count_nonzero(np.isfinite(t_ref) & (t_ref > 0)))
        seen_free += int(np.count_nonzero(ap >= 0))
        steer = np.isfinite(ref.laca_right) & (np.abs(ref.laca_right) < params.cap_mps2)
        seen_steer += int(np.count_nonzero(steer & (ref.laca_right != 0.0)))
        seen_in_delay += int(np.count_nonzero(ref.laca_left == params.cap_mps2))
    assert seen_contact > 1000 and seen_free > 1000
    assert seen_steer > 1000 and seen_in_delay > 100


def test_lane_pair_threat_is_compute_threat_of_same_lane_pairs_bit_for_bit():
    """The telemetry's same-lane indices (`lane_pair_threat`: no lateral inputs, gaps for
    ``xr``) are `compute_threat`'s, from inputs of any length, views and ints included."""
    from assist import threat
    from service import compiled

    rng = np.random.default_rng(12)
    for trial in range(80):
        n = int(rng.integers(1, 300)) if trial else 1
        xr, _, vf, vp, af, ap, _, _, _, wf, wp = _pairs(rng, n)
        params = threat.ThreatParams(
            delay_brake_s=float(rng.choice([0.0, 0.2, 0.5])),
            delay_steer_s=float(rng.choice([0.0, 0.2, 0.5])),
            lateral_margin_m=float(rng.choice([0.0, 0.3])),
        )
        gap = -xr
        ref = compiled.compute_threat(xr, 0.0, vf, vp, af, ap, 0.0, 0.0, 0.0, wf, wp, params)
        # A strided view and int widths: converted, not misread.
        wide = np.repeat(wf, 2)[::2]
        got = compiled.lane_pair_threat(gap, vf, vp, af, ap, wide, np.rint(wp).astype(int), params)
        ref_w = compiled.compute_threat(
            xr, 0.0, vf, vp, af, ap, 0.0, 0.0, 0.0, wf, np.rint(wp), params
        )
        assert got.shape == (6, n)
        for row, name in enumerate(("dca", "pdca", "laca_right", "laca_left", "ttc", "thw")):
            assert _same_bits(got[row], getattr(ref_w, name)), (trial, name)
        assert _same_bits(got[0], ref.odca)  # DCA does not depend on the widths
    # Its zeros stay zeros (the kernel never writes its inputs).
    assert not compiled._ZEROS.any()
    # Vectors of different lengths are refused (the kernel would read past the shorter).
    with pytest.raises(ValueError, match="one length"):
        compiled.lane_pair_threat(gap, vf, vp, af, ap[:-1] if n > 1 else ap[:0], wf, wp)


def test_warm_fills_the_cache_a_container_starts_with(tmp_path):
    # The Docker build runs warm() with NUMBA_CACHE_DIR set; a later process loads from there.
    import os
    import subprocess
    import sys

    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path)}
    code = "from service.compiled import warm; warm()"
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=300)
    index = sorted(p.name for p in tmp_path.rglob("*.nbi"))
    assert any("_bicycle_substeps" in n for n in index)
    assert any("_dca_kernel" in n for n in index) and any("_contact_kernel" in n for n in index)
    assert any("_threat_kernel" in n for n in index)
    assert any("_avoidance_kernel" in n for n in index)
    assert any("_path_sides_kernel" in n for n in index)
    assert any("_encode_rows_py" in n for n in index)


def _avoidance_batch(rng: np.random.Generator, n: int, trial: int) -> dict[str, object]:
    """Inputs around every branch of the law: starting (index above and below the level),
    running, passing the leader (xr >= 0, -0.0 included), losing it, keeping or switching the
    side, no feasible side (braking at the limit), LACA exactly at the limit, scalar mu."""
    from assist.avoidance import AvoidanceParams

    mu = rng.uniform(0.1, 1.2, n) if trial % 2 else float(rng.uniform(0.1, 1.2))
    lim = np.asarray(mu) * 9.80665
    right = -rng.uniform(0.0, 1.5, n) * lim
    right = np.where(rng.random(n) < 0.1, -lim, right)
    left = np.where(rng.random(n) < 0.1, lim, rng.uniform(0.0, 1.5, n) * lim)
    xr = np.where(rng.random(n) < 0.1, rng.choice([0.0, -0.0, 1.0], n), rng.uniform(-30.0, -0.1, n))
    return {
        "active": rng.random(n) < 0.5,
        "side": rng.choice([-1, 0, 1], n).astype(np.int8),
        "index_mps2": rng.uniform(0.0, 2.0, n) * lim,
        "laca_right_mps2": right,
        "laca_left_mps2": left,
        "xr_m": xr,
        "mu": mu,
        "has_leader": rng.random(n) < 0.9,
        "free_right": rng.random(n) < 0.7,
        "free_left": rng.random(n) < 0.7,
        "params": AvoidanceParams(activation_factor=float(rng.choice([0.5, 0.95, 1.0]))),
    }


def _equal(a: object, b: object) -> bool:
    x, y = np.asarray(a), np.asarray(b)
    if x.shape != y.shape or x.dtype != y.dtype:
        return False
    return _same_bits(x, y) if x.dtype == np.float64 else bool(np.array_equal(x, y))


def test_compiled_avoidance_step_equals_the_numpy_form_bit_for_bit():
    from assist import avoidance as numpy_avoidance
    from assist.avoidance import Mode, Side
    from service.compiled import avoidance_step

    rng = np.random.default_rng(11)
    seen: dict[str, int] = {"started": 0, "ended": 0, "brake": 0, "steer": 0, "switched": 0}
    for trial in range(1500):
        n = int(rng.integers(1, 10))
        kw = _avoidance_batch(rng, n, trial)
        fast = avoidance_step(**kw)  # type: ignore[arg-type]
        ref = numpy_avoidance.avoidance_step(**kw)  # type: ignore[arg-type]
        for name, a, b in zip(fast._fields, fast, ref, strict=True):
            assert _equal(a, b), (trial, name, a, b)
        seen["started"] += int(ref.started.sum())
        seen["ended"] += int(ref.ended.sum())
        seen["brake"] += int((ref.mode == Mode.AUTO_BRAKE).sum())
        seen["steer"] += int((ref.mode == Mode.AUTO_STEER).sum())
        prev = np.asarray(kw["side"])
        kept = (prev != Side.NONE) & (ref.side != Side.NONE)
        seen["switched"] += int((kept & (ref.side != prev)).sum())
    # The comparison covered the branches it is meant to.
    assert min(seen.values()) > 50, seen


def test_compiled_avoidance_step_broadcasts_like_the_numpy_form():
    from assist import avoidance as numpy_avoidance
    from service.compiled import avoidance_step

    cases = [
        {"index_mps2": 9.0, "laca_right_mps2": -3.0, "laca_left_mps2": 4.0, "xr_m": -5.0},
        {"index_mps2": np.array([9.0, 1.0, 9.0]), "laca_right_mps2": -3.0,
         "laca_left_mps2": np.array([2.0, 4.0, 9.0]), "xr_m": -5.0,
         "free_right": [False, True, False]},
    ]  # fmt: skip
    for case in cases:
        kw = {"active": False, "side": 0, "mu": 0.8, **case}
        fast = avoidance_step(**kw)  # type: ignore[arg-type]
        ref = numpy_avoidance.avoidance_step(**kw)  # type: ignore[arg-type]
        for name, a, b in zip(fast._fields, fast, ref, strict=True):
            assert _equal(a, b), (name, a, b)


def _event_scene(rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """A random motorway stretch: N vehicles on three 3.5 m lanes (some between lanes), K of
    them controlled, each with a road frame a little off the road's own and its front-end
    centre near (or, in some scenes, away from) where SUMO has it."""
    n = int(rng.integers(1, 40))
    k = int(rng.integers(1, min(n, 8) + 1))
    x = rng.uniform(0.0, 300.0, n)
    lane = rng.integers(-1, 2, n).astype(float)
    y = 3.5 * lane + rng.normal(0.0, 0.6 if rng.random() < 0.5 else 0.05, n)
    ang = rng.normal(0.0, 0.05, n)
    length, width = rng.uniform(3.5, 12.0, n), rng.uniform(1.6, 2.6, n)
    speed = rng.uniform(0.0, 40.0, n)
    me = rng.choice(n, k, replace=False)
    th = rng.normal(0.0, 0.02, k)
    ux, uy = np.cos(th), np.sin(th)
    ox, oy = x[me] - rng.uniform(0.0, 50.0, k), y[me] + rng.normal(0.0, 1.0, k)
    xf = (x[me] - ox) * ux + (y[me] - oy) * uy
    yf = -(x[me] - ox) * uy + (y[me] - oy) * ux
    if rng.random() < 0.3:
        xf = xf + rng.normal(0.0, 2.0, k)
    return (
        x, y, np.cos(ang), np.sin(ang), length, width, speed, ox, oy, ux, uy, xf, yf,
        width[me], length[me], np.full(k, 3.5), me,
    )  # fmt: skip


def test_compiled_path_and_sides_equal_the_numpy_form_bit_for_bit():
    from service import compiled
    from service import event_geometry as numpy_form

    rng = np.random.default_rng(11)
    leaders = alone = left = right = clear = 0
    for _ in range(1500):
        scene = _event_scene(rng)
        a = numpy_form.path_and_sides(*scene)
        b = compiled.path_and_sides(*scene)
        for name, u, v in zip(a._fields, a, b, strict=True):
            assert u.dtype == v.dtype and u.shape == v.shape, name
            same = _same_bits(u, v) if u.dtype == np.float64 else np.array_equal(u, v)
            assert same, (name, u, v)
        leaders += int(a.has_leader.sum())
        alone += int((~a.has_leader).sum())
        left += int(a.left_blocked.sum())
        right += int(a.right_blocked.sum())
        clear += int((~a.left_blocked & ~a.right_blocked).sum())
    # Every branch was taken many times: an obstacle or none, each side blocked, both clear.
    assert min(leaders, alone, left, right, clear) > 200, (leaders, alone, left, right, clear)


def test_path_and_sides_finds_the_nearest_vehicle_ahead_and_the_occupied_side():
    from service import compiled

    # Ego at x = 100 m in the middle lane, heading +x; a car 30 m ahead in its lane, one 60 m
    # ahead, one beside it in the left lane, one far behind in the right lane.
    x = np.array([100.0, 134.5, 164.5, 103.0, 20.0])  # front bumpers [m]
    y = np.array([0.0, 0.2, 0.0, 3.5, -3.5])
    one, zero = np.ones(5), np.zeros(5)
    length, width = np.full(5, 4.5), np.full(5, 1.8)
    speed = np.array([30.0, 20.0, 25.0, 30.0, 30.0])
    got = compiled.path_and_sides(
        x, y, one, zero, length, width, speed, np.array([0.0]), np.array([0.0]),
        np.array([1.0]), np.array([0.0]), np.array([100.0]), np.array([0.0]),
        np.array([1.8]), np.array([4.5]), np.array([3.5]), np.array([0]),
    )  # fmt: skip
    assert got.has_leader[0] and got.leader[0] == 1
    assert got.gap_m[0] == 134.5 - 4.5 - 100.0
    assert got.v_long_mps[0] == 20.0 and got.v_lat_mps[0] == 0.0
    assert got.left_blocked[0] and not got.right_blocked[0]


def test_compiled_monitoring_equals_the_numpy_form_and_its_statistics():
    from assist.threat import ThreatParams
    from service.compiled import monitor_indices
    from service.traffic import TRAFFIC_LATERAL_MARGIN_M, monitor_odca_ttc

    rng = np.random.default_rng(3)
    for trial in range(200):
        n = int(rng.integers(1, 400))
        gap = rng.uniform(-2.0, 120.0, n)
        gap[rng.random(n) < 0.05] = 0.0
        gap[rng.random(n) < 0.02] = -0.0
        vf = np.where(rng.random(n) < 0.1, 0.0, rng.uniform(0.0, 40.0, n))
        vp = np.where(rng.random(n) < 0.3, vf, rng.uniform(0.0, 40.0, n))  # ties: no closing
        af = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(-9.0, 3.0, n))
        ap = np.where(rng.random(n) < 0.2, 0.0, rng.uniform(-9.0, 3.0, n))
        params = ThreatParams(lateral_margin_m=TRAFFIC_LATERAL_MARGIN_M * (trial % 2))
        hist = np.zeros(201, dtype=np.int64)
        odca, ttc, t_c, top = monitor_indices(gap, vf, vp, af, ap, params, hist)
        # The definition: the numpy form and the run's statistics as numpy computes them.
        want = monitor_odca_ttc(gap, vf, vp, af, ap, params)
        for got, ref in zip((odca, ttc, t_c), want, strict=True):
            assert _same_bits(np.ascontiguousarray(got), ref)
        ok = gap > 0.0
        want_hist = np.zeros(201, dtype=np.int64)
        if ok.any():
            assert top is not None and _same_bits(np.array([top]), np.array([odca[ok].max()]))
            bins = np.minimum((np.minimum(ttc[ok], 1e3) / 0.05).astype(np.int64), 200)
            want_hist += np.bincount(bins, minlength=201)
        else:
            assert top is None
        np.testing.assert_array_equal(hist, want_hist)
    assert (ttc == np.inf).any() and (ttc == 0.0).any()


def test_compiled_footprint_overlap_equals_the_numpy_form():
    """The collision check's separating-axis test, compiled, against `assist.geometry`'s on
    random pairs around contact: overlapping, apart, touching along an edge (not a collision),
    aligned and crossed headings."""
    from assist.geometry import footprints_overlap as numpy_form_overlap
    from service.compiled import footprints_overlap

    rng = np.random.default_rng(11)
    hits = misses = touching = 0
    for trial in range(300):
        m = int(rng.integers(1, 40))
        length_a, width_a = rng.uniform(3.5, 18.0, m), rng.uniform(1.6, 2.6, m)
        length_b, width_b = rng.uniform(3.5, 18.0, m), rng.uniform(1.6, 2.6, m)
        psi_a = rng.choice([0.0, np.pi / 2, -np.pi / 3], m) + rng.normal(0.0, 0.2, m) * (trial % 2)
        psi_b = psi_a + rng.normal(0.0, 0.3, m) * (rng.random(m) < 0.5)
        xa, ya = rng.normal(0.0, 500.0, m), rng.normal(0.0, 50.0, m)
        # B's centre at a distance around the sum of the half-lengths, along A's axis or beside.
        along = 0.5 * (length_a + length_b) * rng.uniform(0.6, 1.4, m)
        side = 0.5 * (width_a + width_b) * rng.uniform(0.0, 1.6, m) * (rng.random(m) < 0.5)
        xb = xa + along * np.cos(psi_a) - side * np.sin(psi_a)
        yb = ya + along * np.sin(psi_a) + side * np.cos(psi_a)
        edge = rng.random(m) < 0.2  # exactly touching end to end, same heading, axis-aligned
        psi_a[edge], psi_b[edge] = 0.0, 0.0
        ya[edge] = yb[edge] = 0.0
        xa[edge] = 0.0
        xb[edge] = 0.5 * (length_a[edge] + length_b[edge])
        args = (xa, ya, psi_a, length_a, width_a, xb, yb, psi_b, length_b, width_b)
        got = footprints_overlap(*args)
        want = numpy_form_overlap(*args)
        np.testing.assert_array_equal(got, want)
        assert not got[edge].any()
        hits += int(got.sum())
        misses += int((~got).sum())
        touching += int(edge.sum())
    assert hits > 500 and misses > 500 and touching > 200


def test_compiled_contact_candidates_equal_the_numpy_form():
    """The collision check's search for pairs to test, compiled, against
    `service.event_geometry.contact_candidates`: the same centres to the bit, the same pairs in
    the same order, with rows left out; and no overlapping pair of the scene is missed."""
    from assist.geometry import footprints_overlap as overlap
    from service import compiled
    from service import event_geometry as numpy_form

    rng = np.random.default_rng(5)
    found = skipped = 0
    for _ in range(800):
        x, y, hx, hy, length, width, *_, me = _event_scene(rng)
        x = x * rng.uniform(0.02, 1.0)  # some scenes dense enough to touch
        skip = rng.random(x.size) < 0.1
        args = (x, y, hx, hy, length, me, length[me], skip)
        cx, cy, ki, nj = numpy_form.contact_candidates(*args)
        got = compiled.contact_candidates(*args)
        assert _same_bits(cx, got[0]) and _same_bits(cy, got[1])
        np.testing.assert_array_equal(ki, got[2])
        np.testing.assert_array_equal(nj, got[3])
        assert not skip[nj].any() and not (me[ki] == nj).any()
        # Every overlapping pair (of a controlled vehicle with a vehicle not left out) is one.
        psi = np.arctan2(hy, hx)
        a, b = np.meshgrid(me, np.arange(x.size), indexing="ij")
        a, b = a.ravel(), b.ravel()
        hit = overlap(cx[a], cy[a], psi[a], length[a], width[a],
                      cx[b], cy[b], psi[b], length[b], width[b])  # fmt: skip
        hit &= (a != b) & ~skip[b]
        pairs = set(zip(me[ki].tolist(), nj.tolist(), strict=True))
        assert set(zip(a[hit].tolist(), b[hit].tolist(), strict=True)) <= pairs
        found += int(hit.sum())
        skipped += int(skip.sum())
    assert found > 100 and skipped > 100, (found, skipped)


def test_compiled_world_placement_equals_the_numpy_form_bit_for_bit():
    """Where a controlled vehicle is put in the network (front-end centre, heading, the
    front's lateral move), compiled, against `service.event_geometry.world_placement`; and
    what it means: the front is the model's front, mapped through the road frame."""
    from service import compiled
    from service import event_geometry as numpy_form

    rng = np.random.default_rng(9)
    for _ in range(300):
        k = int(rng.integers(1, 9))
        xcg, ycg = rng.uniform(-50.0, 400.0, k), rng.normal(0.0, 4.0, k)
        psi = rng.normal(0.0, 0.3, k)
        th = rng.uniform(-np.pi, np.pi, k)
        ux, uy = np.cos(th), np.sin(th)
        ox, oy = rng.normal(0.0, 1e3, k), rng.normal(0.0, 1e3, k)
        x_now, y_now = ox + rng.normal(0.0, 300.0, k), oy + rng.normal(0.0, 300.0, k)
        args = (xcg, ycg, psi, 2.1, ox, oy, ux, uy, x_now, y_now)
        want = numpy_form.world_placement(*args)
        got = compiled.world_placement(*args)
        for u, v in zip(want, got, strict=True):
            assert u.shape == v.shape == (k,) and _same_bits(u, v), (u, v)
        x, y, hx, hy, d_move = got
        xf, yf = xcg + 2.1 * np.cos(psi), ycg + 2.1 * np.sin(psi)
        np.testing.assert_allclose((x - ox) * ux + (y - oy) * uy, xf, atol=1e-9)
        np.testing.assert_allclose(np.hypot(hx, hy), 1.0)
        np.testing.assert_allclose(np.arctan2(hy, hx), np.angle(np.exp(1j * (th + psi))))
        d_now = -(x_now - ox) * uy + (y_now - oy) * ux
        np.testing.assert_allclose(d_now + d_move, yf, atol=1e-9)


def test_compiled_hazard_paths_equal_the_numpy_definition_bit_for_bit():
    """The hazard vehicles' scripted sideways paths, compiled (`service.compiled.
    hazard_paths`), against `TrafficRun._script_hazard_lateral_py` on random event tables:
    straight and weaving hazard vehicles, responders (unchanged), a weave's origin found at
    this step or earlier, its amplitude ramping in, out and both at once, stopped on it."""
    from types import SimpleNamespace

    from assist.vehicle import VehicleParams
    from service.traffic import STOPPED_MPS, TrafficRun, _Table

    rng = np.random.default_rng(21)
    veh, dt = VehicleParams(), 0.1
    seen = {"origin": 0, "ramp_in_and_out": 0, "stopped": 0, "straight": 0, "other": 0}
    for _ in range(400):
        k = int(rng.integers(1, 8))
        t_next = 10.0
        period = rng.uniform(1.0, 4.0, k)
        w_k = 2 * np.pi / (rng.uniform(5.0, 30.0, k) * period)
        u_r = np.pi / w_k
        xcg = rng.uniform(0.0, 300.0, k)
        xf = xcg + veh.cg_to_front_m  # about: the heading is small
        u = rng.uniform(-0.2, 3.0, k) * u_r
        found = rng.random(k) < 0.7
        w_x0 = np.where(found, xf - u, np.nan)
        w_out = np.where(rng.random(k) < 0.5, rng.uniform(-0.5, 1.0, k) * u, np.inf)
        vx = np.where(rng.random(k) < 0.15, rng.uniform(0.0, STOPPED_MPS, k),
                      rng.uniform(0.0, 35.0, k))  # fmt: skip
        st = BicycleState(
            xcg, rng.normal(0.0, 2.0, k), rng.normal(0.0, 0.05, k), vx, rng.normal(0.0, 0.3, k),
            rng.normal(0.0, 0.1, k), rng.uniform(-8.0, 1.0, k), rng.normal(0.0, 2.0, k),
        )  # fmt: skip
        amp = np.where(rng.random(k) < 0.75, rng.normal(0.0, 1.0, k), 0.0)
        hazard = rng.random(k) < 0.7
        cols = {
            "lat_amp": amp, "lat_period": period, "brake_at": t_next - rng.uniform(-0.5, 5, k),
            "duration": rng.uniform(0.0, 6.0, k), "d_start": rng.normal(0.0, 2.0, k),
            "w_k": np.where(found, w_k, 0.0), "w_x0": w_x0, "w_out": w_out,
            "r_path": np.full(k, 9.0),
        }  # fmt: skip
        outs = []
        for compiled in (True, False):
            table = _Table()
            table.append([f"v{i}" for i in range(k)], {n: a.copy() for n, a in cols.items()})
            run = SimpleNamespace(ctl=table, cfg=SimpleNamespace(vehicle=veh), dt=dt,
                                  compiled_control=compiled)  # fmt: skip
            run._script_hazard_lateral_py = TrafficRun._script_hazard_lateral_py.__get__(run)
            new = TrafficRun._script_hazard_lateral(run, st, t_next, hazard)
            outs.append((new, {n: table[n] for n in ("r_path", "w_k", "w_x0", "w_out")}))
        (a, ca), (b, cb) = outs
        for name, u_, v_ in zip(BicycleState._fields, a, b, strict=True):
            assert _same_bits(np.asarray(u_, float), np.asarray(v_, float)), name
        for name in ca:
            assert _same_bits(ca[name], cb[name]), name
        weave = hazard & (amp != 0.0)
        since = t_next - cols["brake_at"]
        seen["origin"] += int((weave & ~found & (since > 0)).sum())
        both = weave & found & (u > 0) & (u < u_r) & (u - w_out > 0) & (u - w_out < u_r)
        seen["ramp_in_and_out"] += int(both.sum())
        seen["stopped"] += int((weave & (vx <= STOPPED_MPS)).sum())
        seen["straight"] += int((hazard & (amp == 0.0)).sum())
        seen["other"] += int((~hazard).sum())
    assert min(seen.values()) > 30, seen


def test_the_compiled_ramp_clips_as_numpy_does_signed_zeros_included():
    from service.compiled import _ramp3_py
    from service.traffic import _ramp

    for q in (-0.0, 0.0, -1e-300, -3.0, 0.25, 1.0, 1.5, float("nan"), float("-inf")):
        want = _ramp(np.array([q]), np.array([2.0]))
        got = _ramp3_py(q, 2.0)
        for u, v in zip(want, got, strict=True):
            assert _same_bits(u, np.array([v])), (q, u, v)


def test_the_kernels_clip_is_numpys_with_array_bounds():
    # numpy's clip takes a signed zero at a zero bound differently with scalar bounds (it keeps
    # the value's sign) and with array bounds (the kernels' `_clip`, whose numpy forms clip
    # with arrays or with bounds that are not zero; the ramp's scalar form is tested above).
    from service.compiled import _clip_py

    vals = (-0.0, 0.0, -1.0, 1.0, 2.0, float("nan"), float("inf"), float("-inf"), 1e-300)
    for a in vals:
        for lo, hi in ((0.0, 1.0), (-0.0, 0.0), (-1.0, -0.0), (-2.0, 2.0), (0.0, 0.0)):
            want = np.clip(np.full(9, a), np.full(9, lo), np.full(9, hi))[:1]
            assert _same_bits(want, np.array([_clip_py(a, lo, hi)])), (a, lo, hi)
