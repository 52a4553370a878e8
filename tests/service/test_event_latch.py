"""Which leader a running automatic intervention is against (`TrafficRun._latched_obstacles`),
on hand-made geometry: its logic alone, SUMO stood in for by the arrays it reads."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from assist.avoidance import AvoidanceParams
from assist.threat import ThreatParams
from assist.vehicle import VehicleParams, bicycle_from_front
from service.event_geometry import PathAndSides, path_and_sides
from service.traffic import TrafficRun, _Table

LENGTH_M, WIDTH_M, MU = 4.5, 1.8, 0.8


def latched(
    h_rear_x_m: float, h_speed_mps: float, h_accel_mps2: float, h_y_m: float = 0.0
) -> tuple[str, TrafficRun, PathAndSides]:
    """Ego R2 (front at 0, 1.2 m right of the hazard's line, 20 m/s) in an intervention
    against R1, which has moved out of its path to the left (rear 8 m ahead, 1 m left,
    15 m/s, braking at 6 m/s^2); the hazard vehicle H in the ego's path, rear at
    ``h_rear_x_m``, ``h_y_m`` left of its line. Returns the leader the step's geometry holds,
    the run and that geometry."""
    ids = ["R2", "R1", "H"]
    x = np.array([0.0, 8.0 + LENGTH_M, h_rear_x_m + LENGTH_M])  # front-end centres [m]
    y = np.array([-1.2, 1.0, h_y_m])
    ones, n = np.ones(3), 3
    speed = np.array([20.0, 15.0, h_speed_mps])
    accel = np.array([0.0, -6.0, h_accel_mps2])
    arr = SimpleNamespace(
        ids=ids, x_m=x, y_m=y, length_m=np.full(n, LENGTH_M), width_m=np.full(n, WIDTH_M),
        speed_mps=speed, heading=lambda: (ones, np.zeros(n)), accel_at=lambda r: accel[r],
    )  # fmt: skip
    me, xf, yf = np.array([0]), np.array([0.0]), np.array([-1.2])
    z = np.zeros(1)
    geo = path_and_sides(
        x, y, ones, np.zeros(n), arr.length_m, arr.width_m, speed, z, z, np.ones(1), z, xf, yf,
        np.array([WIDTH_M]), np.array([LENGTH_M]), np.array([3.5]), me,
    )  # fmt: skip
    assert ids[int(geo.leader[0])] == "H"  # the vehicle in the ego's path
    run = TrafficRun.__new__(TrafficRun)  # the latch's state only, no simulation
    run.cfg = SimpleNamespace(avoidance=AvoidanceParams.experiments(), threat=ThreatParams(), mu=MU)
    run.ctl = _Table()
    run.ctl.append(["R2"], {"av_active": np.array([True]), "o_x": z, "o_y": z,
                            "u_x": np.ones(1), "u_y": z, "width": np.array([WIDTH_M]),
                            "length": np.array([LENGTH_M]), "lane_w": np.array([3.5])})  # fmt: skip
    run._av_lead = {"R2": "R1"}
    st = bicycle_from_front(np.zeros(1), yf, np.array([20.0]), VehicleParams())
    out = run._latched_obstacles(arr, {v: i for i, v in enumerate(ids)}, st, xf, geo, yf, me)
    return ids[int(out.leader[0])], run, out


def test_a_threat_in_the_path_takes_over_the_latch_from_a_leader_left_behind():
    # H 15 m ahead at 10 m/s, braking at 6 m/s^2: ODCA 8.65 against the level 0.95 mu g =
    # 7.45 m/s^2. Held on R1 (LACA 0 both ways: out of the path), the law would coast into H.
    leader, run, geo = latched(15.0, 10.0, -6.0)
    assert leader == "H" and run._av_lead["R2"] == "H"
    # H is the obstacle again (LACA against it): R1, 2.2 m left of the ego's front, blocks
    # the left.
    assert geo.left_blocked[0] and not geo.right_blocked[0]


def test_a_harmless_vehicle_in_the_path_leaves_the_latch_on_its_leader():
    # H 200 m ahead at the ego's speed: no threat; the intervention stays against R1 until
    # the ego's front passes R1's rear (SPEC), as before.
    leader, run, _ = latched(200.0, 20.0, 0.0)
    assert leader == "R1" and run._av_lead["R2"] == "R1"


def test_the_sides_are_judged_against_the_latched_leader_not_the_vehicle_in_the_path():
    # H 10 m ahead at the ego's speed (no threat), 0.8 m right of the ego's front: in its path,
    # and within the stretch beside the ego. The intervention stays against R1, so R1 is the
    # obstacle LACA is computed against and blocks no side, while H, not the obstacle, takes
    # the space to the right. (Judged against H, the vehicle in the path, the sides came out
    # the other way round: R1 blocking the left, the right free towards H.)
    leader, _, geo = latched(10.0, 20.0, 0.0, h_y_m=-2.0)
    assert leader == "R1"
    assert not geo.left_blocked[0] and geo.right_blocked[0]


def sides_on(start_lane: str, now_lane: str, *, active: bool) -> tuple[bool, bool, TrafficRun]:
    """`TrafficRun._free_sides` of one vehicle whose event started on ``start_lane`` and that
    is on ``now_lane`` now, nothing beside it, on the on-ramp network's lane counts (mw_in 2,
    accel 3: the ramp's lane added on the right, mw_out 2)."""
    counts = {"mw_in": 2, "accel": 3, "mw_out": 2}

    def edge_and_lane(vid: str, lane: str) -> tuple[str, int]:
        return lane.rpartition("_")[0], int(lane.rpartition("_")[2])

    def lane_facts(vid: str, lane: str) -> tuple[str, int, int]:
        edge, index = edge_and_lane(vid, lane)
        return edge, index, counts[edge]

    sim = SimpleNamespace(
        edge_and_lane=edge_and_lane, lane_count=counts.__getitem__, lane_facts=lane_facts
    )
    edge, lane = sim.edge_and_lane("e", start_lane)
    rank0 = counts[edge] - 1 - lane
    run = TrafficRun.__new__(TrafficRun)
    run.sim = sim
    run.ctl = _Table()
    run.ctl.append(["e"], {
        "av_active": np.array([active]), "av_rank": np.array([rank0]),
        "rank0": np.array([rank0]), "lane_w": np.array([3.5]),
        "lane_lo": np.array([-lane * 3.5]), "lane_hi": np.array([rank0 * 3.5]),
    })  # fmt: skip
    arr = SimpleNamespace(
        ids=["e"], lane_of=lambda i: now_lane, lane_ids_at=lambda rows: [now_lane for _ in rows]
    )
    geo = SimpleNamespace(left_blocked=np.array([False]), right_blocked=np.array([False]))
    left, right = run._free_sides(arr, np.array([0]), geo)
    return bool(left[0]), bool(right[0]), run


def test_lanes_are_counted_from_the_left_border_across_an_edge_that_gains_a_lane():
    # Avoiding from mw_in's left lane (index 1) onto accel, where the same lane is index 2 of
    # 3: still no lane on the left, one on the right (by the latched index 1 against accel's
    # 3 lanes the left side was free: the median).
    left, right, run = sides_on("mw_in_1", "accel_2", active=True)
    assert (left, right) == (False, True)
    # From accel's middle lane (the mainline's right lane) onto mw_out, where it is index 0:
    # no lane on the right any more (by the latched index 1 the right was free: the
    # acceleration lane, which has ended).
    left, right, run = sides_on("accel_1", "mw_out_0", active=True)
    assert (left, right) == (True, False)
    # The driver's bounds follow the edge: the start lane is now the rightmost.
    assert run.ctl["lane_lo"][0] == 0.0 and run.ctl["lane_hi"][0] == 3.5


def test_an_acceleration_lane_that_ends_moves_the_right_bound_left_of_the_start_lane():
    # Started in the acceleration lane (accel_0, two lanes to its left); on mw_out that lane
    # has ended: the rightmost lane centre is one lane to the left of where it started.
    left, right, run = sides_on("accel_0", "mw_out_0", active=False)
    assert (left, right) == (True, False)
    assert run.ctl["lane_lo"][0] == 3.5 and run.ctl["lane_hi"][0] == 7.0
    # On the edge it started on, nothing changes.
    left, right, run = sides_on("accel_0", "accel_0", active=False)
    assert (left, right) == (True, False)
    assert run.ctl["lane_lo"][0] == 0.0 and run.ctl["lane_hi"][0] == 7.0


def test_lane_facts_are_kept_only_for_lane_ids_that_name_edge_and_index() -> None:
    """`SumoSim.lane_facts` keeps (edge, index, lane count) by lane id where the id names
    them (`<edge>_<index>`, junction lanes too); a vehicle on no lane (id "") or an id that
    does not parse is asked from SUMO every time (its answer depends on the vehicle)."""
    from service.sumo_adapter import SumoSim

    asked: list[str] = []
    counts = {"mw_in": 2, ":J": 1, "ramp": 1}
    road = {"a": ("mw_in", 0), "b": ("ramp", 0)}

    def edge_and_lane(vid: str, lane: str) -> tuple[str, int]:
        head, _, index = lane.rpartition("_")
        if head and index.isdigit():
            return head, int(index)
        asked.append(vid)
        return road[vid]

    sim = SimpleNamespace(
        _lane_facts={}, edge_and_lane=edge_and_lane, lane_count=counts.__getitem__
    )
    facts = SumoSim.lane_facts
    assert facts(sim, "a", "mw_in_1") == ("mw_in", 1, 2)
    assert facts(sim, "b", "mw_in_1") == ("mw_in", 1, 2) and "mw_in_1" in sim._lane_facts
    assert facts(sim, "a", ":J_0") == (":J", 0, 1) and ":J_0" in sim._lane_facts
    assert facts(sim, "a", "") == ("mw_in", 0, 2)
    assert facts(sim, "b", "") == ("ramp", 0, 1)  # not the first vehicle's answer
    assert asked == ["a", "b"] and "" not in sim._lane_facts
