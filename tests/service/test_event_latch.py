"""Which leader a running automatic intervention is against (`TrafficRun._latched_obstacles`),
on hand-made geometry: its logic alone, SUMO stood in for by the arrays it reads."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from assist.avoidance import AvoidanceParams
from assist.threat import ThreatParams
from assist.vehicle import VehicleParams, bicycle_from_front
from service.event_geometry import path_and_sides
from service.traffic import TrafficRun, _Table

LENGTH_M, WIDTH_M, MU = 4.5, 1.8, 0.8


def latched(h_rear_x_m: float, h_speed_mps: float, h_accel_mps2: float) -> tuple[str, TrafficRun]:
    """Ego R2 (front at 0, 1.2 m right of the hazard's line, 20 m/s) in an intervention
    against R1, which has moved out of its path to the left (rear 8 m ahead, 1 m left,
    15 m/s, braking at 6 m/s^2); the hazard vehicle H in the ego's path, rear at
    ``h_rear_x_m``. Returns the leader the step's geometry holds, and the run."""
    ids = ["R2", "R1", "H"]
    x = np.array([0.0, 8.0 + LENGTH_M, h_rear_x_m + LENGTH_M])  # front-end centres [m]
    y = np.array([-1.2, 1.0, 0.0])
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
                            "u_x": np.ones(1), "u_y": z})  # fmt: skip
    run._av_lead = {"R2": "R1"}
    st = bicycle_from_front(np.zeros(1), yf, np.array([20.0]), VehicleParams())
    out = run._latched_obstacles(arr, {v: i for i, v in enumerate(ids)}, st, xf, geo)
    return ids[int(out.leader[0])], run


def test_a_threat_in_the_path_takes_over_the_latch_from_a_leader_left_behind():
    # H 15 m ahead at 10 m/s, braking at 6 m/s^2: ODCA 8.65 against the level 0.95 mu g =
    # 7.45 m/s^2. Held on R1 (LACA 0 both ways: out of the path), the law would coast into H.
    leader, run = latched(15.0, 10.0, -6.0)
    assert leader == "H" and run._av_lead["R2"] == "H"


def test_a_harmless_vehicle_in_the_path_leaves_the_latch_on_its_leader():
    # H 200 m ahead at the ego's speed: no threat; the intervention stays against R1 until
    # the ego's front passes R1's rear (SPEC), as before.
    leader, run = latched(200.0, 20.0, 0.0)
    assert leader == "R1" and run._av_lead["R2"] == "R1"
