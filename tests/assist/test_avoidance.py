"""Automatic avoidance law: activation, side choice, fallback, end, latching."""

from __future__ import annotations

import numpy as np
import pytest

from assist.avoidance import AvoidanceParams, Mode, Side, avoidance_step, lane_hold_brake
from assist.constants import G_MPS2
from assist.friction import utilisation

MU = 0.8
LIMIT = MU * G_MPS2


def step(**kw):
    base = dict(
        active=np.zeros(1, bool),
        side=np.zeros(1, np.int8),
        index_mps2=np.array([LIMIT + 0.1]),
        laca_right_mps2=np.array([-1.5]),
        laca_left_mps2=np.array([4.0]),
        xr_m=np.array([-5.0]),
        mu=MU,
        params=AvoidanceParams.numerical_study(),
    )
    base.update(kw)
    return avoidance_step(**base)


def test_no_activation_below_the_level_and_activation_above():
    below = step(index_mps2=np.array([LIMIT - 1e-6]))
    assert not below.active[0] and below.mode[0] == Mode.MANUAL
    above = step()
    assert above.active[0] and above.started[0]
    assert above.mode[0] == Mode.AUTO_STEER


def test_experiment_rule_activates_at_095_mu_g():
    idx = np.array([0.96 * LIMIT])
    assert step(index_mps2=idx, params=AvoidanceParams.experiments()).active[0]
    assert not step(index_mps2=idx, params=AvoidanceParams.numerical_study()).active[0]


def test_steers_to_the_smaller_laca_with_zero_longitudinal_command():
    cmd = step()
    assert cmd.side[0] == Side.RIGHT
    assert cmd.ax_cmd_mps2[0] == 0.0
    assert cmd.ay_cmd_mps2[0] == -1.5
    cmd = step(laca_right_mps2=np.array([-5.0]), laca_left_mps2=np.array([2.0]))
    assert cmd.side[0] == Side.LEFT and cmd.ay_cmd_mps2[0] == 2.0


def test_occupied_side_is_not_chosen():
    cmd = step(free_right=np.array([False]))
    assert cmd.side[0] == Side.LEFT and cmd.ay_cmd_mps2[0] == 4.0


def test_infeasible_steering_falls_back_to_friction_limited_braking():
    cmd = step(laca_right_mps2=np.array([-9.0]), laca_left_mps2=np.array([10.0]))
    assert cmd.mode[0] == Mode.AUTO_BRAKE and cmd.side[0] == Side.NONE
    np.testing.assert_allclose(cmd.ax_cmd_mps2[0], -LIMIT, rtol=1e-12)
    assert cmd.ay_cmd_mps2[0] == 0.0
    # Both sides blocked by traffic: also braking.
    cmd = step(free_right=False, free_left=False)
    assert cmd.mode[0] == Mode.AUTO_BRAKE


def test_intervention_ends_when_the_front_passes_the_leader_rear_and_latches_before():
    first = step()
    # Next step the index has dropped below the level: the intervention continues (latched).
    second = step(active=first.active, side=first.side, index_mps2=np.array([0.0]))
    assert second.active[0] and not second.started[0]
    ended = step(active=second.active, side=second.side, xr_m=np.array([0.01]))
    assert not ended.active[0] and ended.ended[0] and ended.mode[0] == Mode.MANUAL
    assert ended.ax_cmd_mps2[0] == 0.0 and ended.ay_cmd_mps2[0] == 0.0


def test_chosen_side_is_kept_while_feasible():
    first = step(laca_right_mps2=np.array([-1.5]), laca_left_mps2=np.array([4.0]))
    # Left becomes the smaller one, but right is still feasible: keep right.
    again = step(
        active=first.active,
        side=first.side,
        laca_right_mps2=np.array([-3.0]),
        laca_left_mps2=np.array([2.0]),
    )
    assert again.side[0] == Side.RIGHT and again.ay_cmd_mps2[0] == -3.0
    # Right becomes blocked: switch left.
    switched = step(active=again.active, side=again.side, free_right=np.array([False]))
    assert switched.side[0] == Side.LEFT


def test_vectorised_equals_scalar():
    rng = np.random.default_rng(7)
    n = 200
    args = dict(
        active=rng.random(n) < 0.5,
        side=rng.choice([-1, 0, 1], n).astype(np.int8),
        index_mps2=rng.uniform(0, 10, n),
        laca_right_mps2=rng.uniform(-10, 2, n),
        laca_left_mps2=rng.uniform(-2, 10, n),
        xr_m=rng.uniform(-20, 1, n),
        mu=rng.uniform(0.2, 1.0, n),
        free_right=rng.random(n) < 0.8,
        free_left=rng.random(n) < 0.8,
    )
    batch = avoidance_step(**args)
    for i in range(n):
        one = avoidance_step(**{k: v[i] for k, v in args.items()})
        for field in batch._fields:
            assert getattr(one, field).item() == getattr(batch, field)[i], field
    assert np.all(utilisation(batch.ax_cmd_mps2, batch.ay_cmd_mps2, args["mu"]) <= 1.0)


def test_bad_activation_factor_is_refused():
    with pytest.raises(ValueError, match="activation_factor"):
        AvoidanceParams(activation_factor=0.0)


def test_the_brake_fallback_holds_the_lane_on_the_friction_circle():
    """In traffic the brake fallback holds the lane: at the lane centre heading along the road
    it brakes at mu g; a car drifting toward the road's edge is steered back (and brakes less,
    never below 87 % of mu g); a car in the road's outermost lanes is not sent toward a lane
    that does not exist. The pair stays inside the circle."""
    mu, lw = 0.8, 3.5
    lim = mu * G_MPS2
    y = np.array([0.0, -2.5, -2.0, 2.0, -2.0])  # front's offset from its start lane [m]
    vy = np.array([0.0, -2.2, -0.5, 0.5, -5.0])  # lateral velocity [m/s]
    lo = np.array([-3.5, -3.5, 0.0, -3.5, -3.5])  # the third is in the road's rightmost lane
    hi = np.array([3.5, 3.5, 3.5, 0.0, 3.5])  # the fourth in its leftmost
    ax, ay = lane_hold_brake(y, vy, lo, hi, lw, mu)
    assert np.all(utilisation(ax, ay, mu) <= 1.0)
    np.testing.assert_allclose(np.hypot(ax, ay), lim, rtol=1e-12)
    assert ax[0] == pytest.approx(-lim, rel=1e-12) and ay[0] == 0.0
    assert ay[1] > 0.0 and ax[1] > ax[0]  # back toward the road, braking less
    assert ay[2] > 0.0  # back into the rightmost lane, not on toward a lane right of it
    assert ay[3] < 0.0  # back into the leftmost lane
    assert ay[4] == pytest.approx(0.5 * lim) and ax[4] <= -0.86 * lim  # a hard drift: capped
