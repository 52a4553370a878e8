"""Human driver model: seeded traits, reaction, braking, haptic cue, evasion."""

from __future__ import annotations

import numpy as np
import pytest

from assist.constants import G_MPS2
from assist.driver import (
    DriverPopulation,
    driver_state_init,
    driver_step,
    sample_drivers,
)

POP = DriverPopulation()


def test_sampling_is_deterministic_per_seed():
    a = sample_drivers(100, rng=np.random.default_rng(5))
    b = sample_drivers(100, rng=np.random.default_rng(5))
    c = sample_drivers(100, rng=np.random.default_rng(6))
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a.reaction_time_s, c.reaction_time_s)


def test_population_statistics_match_the_parameters():
    t = sample_drivers(20_000, rng=np.random.default_rng(1))
    np.testing.assert_allclose(np.median(t.reaction_time_s), POP.reaction_time_median_s, rtol=0.03)
    assert t.reaction_time_s.min() >= POP.reaction_time_min_s
    np.testing.assert_allclose(t.evades.mean(), POP.evasion_probability, atol=0.01)
    np.testing.assert_allclose(t.compliant.mean(), POP.compliance_probability, atol=0.01)
    np.testing.assert_allclose(t.haptic_reaction_s, t.reaction_time_s * POP.haptic_reaction_factor)


def simulate(traits, *, torque=0.0, mu=0.8, seconds=4.0, dt=0.01, leader_brakes_at=0.5, y0=0.0,
             vy0=0.0, **lanes):  # fmt: skip
    n = len(traits.reaction_time_s)
    state = driver_state_init(n)
    log = []
    y = np.full(n, y0)
    vy = np.full(n, vy0)
    for k in range(round(seconds / dt)):
        t = k * dt
        # The state at t holds the leader's acceleration over the step just ended.
        ap = -6.0 if t - dt >= leader_brakes_at - 1e-9 else 0.0
        state, cmd = driver_step(
            state,
            traits,
            t_s=t,
            dt_s=dt,
            leader_accel_mps2=np.full(n, ap),
            ttc_s=np.full(n, np.inf),
            guidance_torque_nm=np.full(n, torque if t >= leader_brakes_at else 0.0),
            ax_nominal_mps2=np.zeros(n),
            lateral_offset_m=y,
            lateral_velocity_mps=vy,
            mu=mu,
            **lanes,
        )
        vy = vy + cmd.ay_intent_mps2 * dt
        y = y + vy * dt
        log.append((t, cmd.ax_mps2.copy(), cmd.responding.copy(), y.copy()))
    return log


def test_no_braking_before_the_reaction_time_then_braking_up_to_the_level():
    traits = sample_drivers(50, rng=np.random.default_rng(2))
    log = simulate(traits)
    onset = 0.5
    for t, ax, responding, _ in log:
        before = t < onset + traits.reaction_time_s - 1e-9
        assert np.all(ax[before] == 0.0)
        assert not np.any(responding[before])
    final = log[-1][1]
    responded = onset + traits.reaction_time_s < log[-1][0] - 1.0
    target = np.minimum(traits.brake_level_mps2, 0.8 * G_MPS2)
    np.testing.assert_allclose(final[responded], -target[responded])


def first_response_s(log, n):
    times = np.full(n, np.inf)
    for t, _, responding, _ in reversed(log):
        times[responding] = t
    return times


@pytest.mark.parametrize("dt", [0.01, 0.05, 0.1])
def test_the_response_comes_a_reaction_time_after_the_brake_lights_at_any_step_length(dt):
    """The leader's braking shows in the state one step after it began; the driver's reaction
    is timed from its start, so the response comes at the first step at or after onset + RT,
    whatever the step length (not a step later at coarser steps)."""
    traits = sample_drivers(200, rng=np.random.default_rng(9))
    onset = 0.5
    first = first_response_s(simulate(traits, dt=dt, leader_brakes_at=onset), 200)
    due = onset + traits.reaction_time_s
    assert np.all(first >= due - 1e-9)
    assert np.all(first < due + dt - 1e-9)


def test_braking_never_exceeds_the_road_friction():
    traits = sample_drivers(200, rng=np.random.default_rng(3))
    log = simulate(traits, mu=0.3)
    assert min(ax.min() for _, ax, _, _ in log) >= -0.3 * G_MPS2 - 1e-12


def test_a_haptic_cue_makes_drivers_respond_earlier():
    traits = sample_drivers(200, rng=np.random.default_rng(4))

    plain = first_response_s(simulate(traits), 200)
    cued = first_response_s(simulate(traits, torque=3.0), 200)
    assert np.all(cued <= plain)
    assert np.mean(cued < plain) > 0.9


def test_evading_drivers_move_about_one_lane_and_others_stay():
    traits = sample_drivers(100, rng=np.random.default_rng(8))
    log = simulate(traits, seconds=12.0)
    y = log[-1][3]
    ev = traits.evades
    assert ev.any() and (~ev).any()
    np.testing.assert_allclose(np.abs(y[ev]), POP.lane_width_m, atol=0.5)
    np.testing.assert_array_equal(np.sign(y[ev]), traits.evasion_side[ev])
    assert np.all(y[~ev] == 0.0)


def test_on_narrower_lanes_drivers_evade_and_keep_to_the_roads_lane_centres():
    # An urban road's 3.2 m lanes (the arterial network): evaders end one such lane over, not
    # at the population's 3.5 m, and a driver carried 2.9 m aside settles at the centre 3.2 m
    # over (with 3.5 m lanes the nearest centre would be 3.5 m, 0.3 m into the next lane).
    traits = sample_drivers(100, rng=np.random.default_rng(8))
    y = simulate(traits, seconds=12.0, lane_width_m=3.2)[-1][3]
    ev = traits.evades
    np.testing.assert_allclose(np.abs(y[ev]), 3.2, atol=0.3)
    assert np.all(np.abs(np.abs(y[ev]) - POP.lane_width_m) > 0.1)
    quiet = sample_drivers(
        20, DriverPopulation(evasion_probability=0.0), rng=np.random.default_rng(9)
    )
    kept = simulate(quiet, seconds=12.0, leader_brakes_at=99.0, y0=2.9, lane_width_m=3.2)
    np.testing.assert_allclose(kept[-1][3], 3.2, atol=0.05)


def test_bad_population_is_refused():
    with pytest.raises(ValueError, match="evasion_probability"):
        DriverPopulation(evasion_probability=1.5)


def test_drivers_keep_to_and_evade_into_lanes_that_exist():
    """A driver in the road's leftmost lane (no lane centre left of it: lane_hi_m = 0) evades
    to the right or stays, and one carried 2.5 m to the left of it (heading left, as after an
    avoidance) steers back into it; without the bounds the evaders to the left and the
    lane keeping (its target the centre 1 s ahead: a lane further left) left the road."""
    traits = sample_drivers(100, rng=np.random.default_rng(8))
    left = traits.evasion_side > 0
    assert (traits.evades & left).any() and (traits.evades & ~left).any()
    y = simulate(traits, seconds=12.0, lane_lo_m=-7.0, lane_hi_m=0.0)[-1][3]
    assert np.all(y <= 0.5)  # nobody left of the leftmost lane
    np.testing.assert_allclose(y[traits.evades & ~left], -POP.lane_width_m, atol=0.5)
    free = simulate(traits, seconds=12.0)[-1][3]
    assert np.all(free[traits.evades & left] > 3.0)  # without bounds: off this road
    quiet = sample_drivers(
        20, DriverPopulation(evasion_probability=0.0), rng=np.random.default_rng(9)
    )
    back = simulate(quiet, seconds=12.0, leader_brakes_at=99.0, y0=2.5, vy0=1.0, lane_hi_m=0.0)
    assert np.all(np.abs(back[-1][3]) < 0.3)  # back in its lane
    away = simulate(quiet, seconds=12.0, leader_brakes_at=99.0, y0=2.5, vy0=1.0)
    assert np.all(away[-1][3] > 3.0)  # without bounds: settles in a lane that is not there
