"""The C++ bulk reader (service/native_read.py) against libsumo's Python getters, on real
simulations: the same values to the last bit, the same runs, and a clean fallback where it
cannot be built."""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from service import native_read
from service.native_read import ALL_ACCEL, NO_ACCEL, PAIRS_ACCEL, NativeReader
from service.scenario import load_scenario, parse_scenario
from service.sumo_adapter import SumoSim
from service.traffic import RunConfig, run, write_route_file

pytestmark = pytest.mark.sumo


def _scenario(duration_s: float = 90.0):
    s = load_scenario("motorway-hazards")
    data = s.model_dump()
    data["duration_s"] = duration_s
    data["warmup_s"] = 10.0
    data["hazard"].update({"rate_per_veh_h": 6.0})
    return parse_scenario(data, source="test")


def _sim(tmp_path: Path, scenario=None) -> SumoSim:
    from sumo_nets import network_path

    s = scenario or _scenario()
    routes = write_route_file(s, tmp_path / "routes.rou.xml", mu=0.8)
    return SumoSim(
        net_file=network_path(s.network),
        route_file=routes,
        step_length_s=s.step_length_s,
        seed=3,
        end_s=s.duration_s,
    )


def test_the_reader_builds_here_and_is_cached(tmp_path: Path) -> None:
    # Left by builders that were killed (one long ago, one that may still be compiling).
    cache = tmp_path / "cache"
    cache.mkdir()
    old, recent = cache / ".native_read-killed.so", cache / ".native_read-running.so"
    for f in (old, recent):
        f.write_bytes(b"partial")
    past = time.time() - 3 * 3600
    os.utime(old, (past, past))
    first = native_read.build(cache)
    assert first.is_file() and first.parent == cache
    assert not old.exists() and recent.exists()  # the stale one removed, the other kept
    recent.unlink()
    mtime = first.stat().st_mtime_ns
    again = native_read.build(tmp_path / "cache")
    assert again == first and again.stat().st_mtime_ns == mtime  # not compiled a second time
    assert not [p for p in first.parent.iterdir() if p.name.startswith(".native_read-")]


def _sorted_leaders(arr) -> tuple[np.ndarray, np.ndarray]:
    """The rows sorted by (lane, position) and each one's same-lane leader, from the values."""
    order = np.lexsort((arr.lane_pos_m, arr.lane_code))
    leader = np.full(arr.n, -1, dtype=np.int64)
    for a, b in itertools.pairwise(order.tolist()):
        if arr.lane_code[a] == arr.lane_code[b]:
            leader[a] = b
    return order, leader


def test_native_reads_equal_the_python_getters_bit_for_bit(tmp_path: Path) -> None:
    sim = _sim(tmp_path)
    try:
        assert sim._native is not None, "the C++ reader should build on this machine"
        g = sim._get
        checked = 0
        read_all = 0
        ordered = 0
        paired = 0
        flags = np.random.default_rng(5).random(4096) < 0.4  # "equipped", by slot
        pairs_only = 0
        for step in range(700):
            sim.step()
            # None, every vehicle's or the pairs' accelerations with the step, in turn.
            sim.read_accel = mode = (NO_ACCEL, ALL_ACCEL, PAIRS_ACCEL)[step % 3]
            arr = sim.read(flags[: 10 + step // 20])  # slots past its end: not flagged
            ids = arr.ids
            if not ids:
                continue
            read_with_step = arr.accel_read()
            pairs = arr.leader_pairs
            if mode == ALL_ACCEL:
                assert read_with_step.all()
                read_all += 1
            elif mode == PAIRS_ACCEL and pairs is not None:
                # Only the pairs' members were read (each of them), the rest on first use.
                members = np.zeros(arr.n, dtype=np.bool_)
                members[pairs.follower] = members[pairs.leader] = True
                np.testing.assert_array_equal(read_with_step, members)
                pairs_only += int(0 < members.sum() < arr.n)
            else:
                assert not read_with_step.any()
            np.testing.assert_array_equal(arr.accel_at(np.arange(arr.n)), g.accel(ids))
            # Every step: speed, lane position, lane codes.
            np.testing.assert_array_equal(arr.speed_mps, np.maximum(g.floats(g.speed, ids), 0.0))
            np.testing.assert_array_equal(arr.lane_pos_m, g.floats(g.lane_position, ids))
            lanes = [str(arr.lane_of(i)) for i in range(arr.n)]
            assert lanes == [g.lane_id(v) for v in ids]
            # SUMO's lane lists, where they give it, are the (lane, position) sort of the rows,
            # and the next vehicle of a lane list is the same-lane leader.
            if arr.lane_order is not None:
                order, leader = arr.lane_order
                want_order, want_leader = _sorted_leaders(arr)
                np.testing.assert_array_equal(order, want_order)
                np.testing.assert_array_equal(leader, want_leader)
                ordered += 1
                # The flagged rows' pairs with their leaders, as the monitoring takes them.
                if mode != NO_ACCEL:
                    on = np.zeros(arr.n, dtype=np.bool_)
                    known = arr.slot < 10 + step // 20
                    on[known] = flags[arr.slot[known]]
                    sel = np.flatnonzero(on & (leader >= 0))
                    ld = leader[sel]
                    assert pairs is not None
                    np.testing.assert_array_equal(pairs.follower, sel)
                    np.testing.assert_array_equal(pairs.leader, ld)
                    gap = arr.lane_pos_m[ld] - arr.length_m[ld] - arr.lane_pos_m[sel]
                    acc = arr.accel_at(np.arange(arr.n))
                    for got, want in zip(
                        pairs[2:],
                        (gap, arr.speed_mps[sel], arr.speed_mps[ld], acc[sel], acc[ld]),
                        strict=True,
                    ):
                        assert got.view(np.int64).tolist() == want.view(np.int64).tolist()
                    paired += int(sel.size > 0 and (~known).any())
                else:
                    assert pairs is None  # the accelerations were not read with the step
            if step % 7 == 0:
                # Lazy values by row (a shuffled subset) and for every vehicle.
                rows = np.random.default_rng(step).permutation(arr.n)[: max(1, arr.n // 3)]
                want = g.accel([ids[i] for i in rows.tolist()])
                np.testing.assert_array_equal(arr.accel_at(rows), want)
                x, y = arr.xy_at(rows)
                xy, _ = g.geometry([ids[i] for i in rows.tolist()], angles=False)
                np.testing.assert_array_equal(np.c_[x, y], xy)
                xy_all, ang_all = g.geometry(ids)
                np.testing.assert_array_equal(arr.x_m, xy_all[:, 0])
                np.testing.assert_array_equal(arr.y_m, xy_all[:, 1])
                np.testing.assert_array_equal(arr.angle_deg, ang_all)
                np.testing.assert_array_equal(arr.accel_mps2, g.accel(ids))
                checked += 1
        assert checked >= 50 and read_all >= 200 and arr.n > 50  # a real, busy motorway
        assert ordered >= 600 and paired >= 100 and pairs_only >= 150
    finally:
        sim.close()


@contextlib.contextmanager
def _stepped(tmp_path: Path, steps: int) -> Iterator[tuple[SumoSim, NativeReader]]:
    """A simulation ``steps`` steps in, with its C++ reader; closed afterwards."""
    sim = _sim(tmp_path)
    try:
        for _ in range(steps):
            sim.step()
        assert sim._native is not None, "the C++ reader should build on this machine"
        yield sim, sim._native
    finally:
        sim.close()


def test_rows_outside_the_ids_fall_back_instead_of_reading_memory(tmp_path: Path) -> None:
    with _stepped(tmp_path, 200) as (sim, nat):
        arr = sim.read()
        assert arr.n > 0
        assert nat.accel(np.array([arr.n])) is None
        assert nat.accel(np.array([-1])) is None
        assert nat.geometry(np.array([0, arr.n + 5])) is None
        assert nat.accel(np.array([0])) is not None


def test_the_lane_order_is_given_only_where_the_positions_agree_with_it(tmp_path: Path) -> None:
    with _stepped(tmp_path, 300) as (sim, nat):
        arr = sim.read()
        assert arr.n > 30 and arr.lane_order is not None
        code, (order, leader) = nat.lanes(sim._empty, arr.lane_pos_m)
        np.testing.assert_array_equal(code, arr.lane_code)
        want_order, want_leader = _sorted_leaders(arr)
        np.testing.assert_array_equal(order, want_order)
        np.testing.assert_array_equal(leader, want_leader)
        # Two vehicles of a lane at the same position, one lane's positions reversed, a NaN:
        # the lists no longer give the sort of these positions, so no order is claimed.
        lane0 = order[arr.lane_code[order] == arr.lane_code[order[0]]]
        assert lane0.size >= 3
        tie = arr.lane_pos_m.copy()
        tie[lane0[1]] = tie[lane0[0]]
        rev = arr.lane_pos_m.copy()
        rev[lane0] = rev[lane0][::-1]
        nan = arr.lane_pos_m.copy()
        nan[lane0[-1]] = np.nan
        for pos in (tie, rev, nan):
            code_b, order_b = nat.lanes(sim._empty, pos)
            np.testing.assert_array_equal(code_b, arr.lane_code)  # the codes do not change
            assert order_b is None
        assert nat.lanes(sim._empty, arr.lane_pos_m[:-1]) is None  # not one per row


def test_vehicles_off_the_lanes_join_the_lane_order_as_the_whole_sort_places_them(
    tmp_path: Path,
) -> None:
    import libsumo

    with _stepped(tmp_path, 300) as (sim, _):
        arr = sim.read()
        ghosts = arr.ids[3:5]
        for vid in ghosts:  # a move SUMO cannot map takes a vehicle off its lanes, not out
            libsumo.vehicle.moveToXY(vid, "", -1, 1e5, 1e5, keepRoute=2)
        for _ in range(3):
            sim.step()
            arr = sim.read()
            rows = [arr.ids.index(v) for v in ghosts]
            assert [arr.lane_of(i) for i in rows] == ["", ""]
            assert sorted(np.flatnonzero(arr.on_no_lane_at(slice(None))).tolist()) == sorted(rows)
            assert arr.lane_order is not None
            order, leader = arr.lane_order
            want_order, want_leader = _sorted_leaders(arr)
            np.testing.assert_array_equal(order, want_order)
            np.testing.assert_array_equal(leader, want_leader)
            assert set(order[-2:].tolist()) == set(rows)


def _comparable(r) -> tuple[dict, pd.DataFrame]:
    summary = {k: v for k, v in r.summary.items() if k != "wall_time_s"}
    ev = r.events.sort_values(["event_id", "responder"]).reset_index(drop=True)
    return summary, ev


def test_runs_are_the_same_with_and_without_the_native_reader(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    s = _scenario(120.0)
    cfg = RunConfig(scenario=s, penetration_rate=0.5, mu=0.7, variant="guided", seed=5)
    with_native = run(cfg)
    monkeypatch.setenv("FLEETSAFE_NATIVE_READ", "off")
    without = run(cfg)
    a, b = _comparable(with_native), _comparable(without)
    assert a[0] == b[0]
    pd.testing.assert_frame_equal(a[1], b[1])
    assert a[0]["hazards"] >= 2 and a[0]["vehicle_km"] > 50.0


def test_without_a_compiler_runs_read_through_python_and_say_why(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    monkeypatch.setenv("FLEETSAFE_NATIVE_CACHE_DIR", str(tmp_path / "empty-cache"))
    monkeypatch.setenv("CXX", str(tmp_path / "no-such-compiler"))
    monkeypatch.setattr(native_read, "_warned", False)
    with caplog.at_level(logging.WARNING, logger="service.native_read"):
        assert native_read.load() is None
    assert "no C++ compiler" in caplog.text and "Python bindings" in caplog.text
    with pytest.raises(native_read.NativeUnavailable, match="install g\\+\\+ or set CXX"):
        native_read.build()
    sim = _sim(tmp_path)
    try:
        assert sim._native is None
        for _ in range(150):
            sim.step()
        arr = sim.read()
        assert arr.n > 0 and np.all(arr.speed_mps >= 0.0)
    finally:
        sim.close()


def test_an_unwritable_cache_is_named(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if os.geteuid() == 0:
        blocked = tmp_path / "a-file"  # root writes anywhere: a file where the folder should be
        blocked.write_text("")
        where = blocked / "cache"
    else:
        where = tmp_path / "ro"
        where.mkdir()
        where.chmod(0o500)
    with pytest.raises(native_read.NativeUnavailable, match="cannot write the cache"):
        native_read.build(where)


@pytest.mark.parametrize("value", ["maybe", "2"])
def test_a_bad_switch_value_names_the_variable(monkeypatch: pytest.MonkeyPatch, value: str) -> None:
    monkeypatch.setenv("FLEETSAFE_NATIVE_READ", value)
    with pytest.raises(ValueError, match="FLEETSAFE_NATIVE_READ must be 'on' or 'off'"):
        native_read.load()
