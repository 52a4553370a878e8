"""The collision check of a run (`TrafficRun._collisions`) on hand-made footprints: its logic
alone, SUMO stood in for by the arrays it reads and a recorder of the vehicles it removes."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from service.traffic import TrafficRun, _Event, _Table

LENGTH_M, WIDTH_M = 5.0, 1.8


def check(front_x_m: list[float], order: list[int]) -> tuple[TrafficRun, list, list[str]]:
    """Hazard vehicle h and its responders r1, r2 in one lane, heading +x, fronts at
    ``front_x_m``; ``order`` is the order of their rows in the step's arrays and the table."""
    names = ["h", "r1", "r2"]
    ids = [names[k] for k in order]
    x = np.array([front_x_m[k] for k in order])
    n = len(ids)
    arr = SimpleNamespace(
        ids=ids, x_m=x, y_m=np.zeros(n), length_m=np.full(n, LENGTH_M),
        width_m=np.full(n, WIDTH_M), speed_mps=np.array([[0.0, 8.0, 10.0][k] for k in order]),
        heading=lambda: (np.ones(n), np.zeros(n)),
    )  # fmt: skip
    table = _Table()
    table.append(
        ids,
        {
            "length": np.full(n, LENGTH_M), "u_x": np.ones(n), "u_y": np.zeros(n),
            "event": np.zeros(n, np.int64), "m_collision": np.zeros(n, np.bool_),
            "m_ctype": np.full(n, "", dtype=object),
        },
    )  # fmt: skip
    run = TrafficRun.__new__(TrafficRun)  # the check's state only, no simulation
    run.ctl = table
    run.events = [_Event(0, 0.0, "h", ["r1", "r2"], "random")]
    run.collisions, run.equipped, run.tel, run._removed_now = [], {}, None, set()
    removed: list[str] = []
    run.sim = SimpleNamespace(remove=removed.append, time_s=1.0)
    finished: list = []
    run._finish_row = lambda i, outcome_if_none: finished.append(
        (table.vid[i], bool(table["m_collision"][i]), table["m_ctype"][i])
    )
    run._collisions(arr, {v: i for i, v in enumerate(ids)}, 1.0, [])
    return run, finished, removed


@pytest.mark.parametrize("order", [[0, 1, 2], [2, 1, 0], [1, 2, 0]])
def test_a_chain_closing_up_in_one_step_records_both_contacts(order):
    # r1's front 0.5 m into h's rear, r2's 0.3 m into r1's, in the same step: two collisions,
    # the primary one (h, first responder) and the secondary one, whatever the rows' order.
    run, finished, removed = check([10.0, 5.5, 0.8], order)
    pairs = {(c["vehicle_a"], c["vehicle_b"]): c for c in run.collisions}
    assert set(pairs) == {("r1", "h"), ("r2", "r1")}
    assert not pairs[("r1", "h")]["secondary"] and pairs[("r2", "r1")]["secondary"]
    assert all(c["type"] == "rear_end" for c in run.collisions)
    assert run.events[0].collisions == 2
    assert sorted(finished) == [("h", True, "rear_end"), ("r1", True, "rear_end"),
                                ("r2", True, "rear_end")]  # fmt: skip
    assert sorted(removed) == ["h", "r1", "r2"]  # each once
    assert len(run.ctl) == 0


def test_vehicles_apart_are_not_collisions_and_stay_controlled():
    # 0.2 m between h's rear and r1's front, 0.5 m between r1's rear and r2's front.
    run, finished, removed = check([10.0, 4.8, -0.7], [0, 1, 2])
    assert run.collisions == [] and finished == [] and removed == []
    assert run.ctl.vid == ["h", "r1", "r2"]
