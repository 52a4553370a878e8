"""Vehicle models: steady-state gain, friction circle, no reversing, front-end geometry."""

from __future__ import annotations

import numpy as np
import pytest

from assist.constants import G_MPS2
from assist.friction import utilisation
from assist.vehicle import (
    PointMassState,
    VehicleParams,
    bicycle_from_front,
    bicycle_step,
    front_lateral_velocity,
    front_position,
    point_mass_step,
    rear_lateral_velocity,
    steer_for_lateral_accel,
    steering_wheel_gain,
    wheel_gain,
)

VEH = VehicleParams()


def run_constant_steer(speed, delta, mu=1.2, seconds=8.0, dt=0.01):
    st = bicycle_from_front(np.zeros(len(speed)), 0.0, speed, VEH)
    for _ in range(round(seconds / dt)):
        st = bicycle_step(st, 0.0, delta, mu, dt, VEH)
    return st


def test_simulated_steady_state_matches_the_analytic_gain():
    speeds = np.array([10.0, 20.0, 30.0])
    delta = np.full(3, 0.01)  # small front wheel angle [rad]: linear range
    st = run_constant_steer(speeds, delta)
    # Speed is held (ax = 0), so the steady state is the linear one.
    np.testing.assert_allclose(st.ay_mps2, wheel_gain(speeds, VEH) * delta, rtol=2e-3)
    np.testing.assert_allclose(st.vx_mps * st.r_radps, st.ay_mps2, rtol=2e-3)


def test_steering_wheel_gain_formula():
    v = 20.0
    a = VEH.stability_factor_s2pm2
    assert a > 0.0  # the default car understeers
    expected = v**2 / ((1.0 + a * v**2) * VEH.wheelbase_m * VEH.steering_ratio)
    np.testing.assert_allclose(steering_wheel_gain(v, VEH), expected)


def test_tyre_forces_respect_the_friction_circle():
    # A violent steering input at speed on a slippery road: the lateral acceleration the tyres
    # can deliver is bounded by mu g, with or without braking.
    mu = 0.3
    st = bicycle_from_front(np.zeros(2), 0.0, np.array([25.0, 25.0]), VEH)
    worst = 0.0
    for _ in range(150):
        st = bicycle_step(st, np.array([0.0, -0.25 * G_MPS2]), 0.3, mu, 0.01, VEH)
        worst = max(worst, float(np.max(np.hypot(st.ay_mps2, st.ax_mps2))))
    assert worst <= mu * G_MPS2 * (1 + 1e-9)


def test_tracking_a_lateral_acceleration_through_the_steering():
    st = bicycle_from_front(np.zeros(1), 0.0, np.array([20.0]), VEH)
    for _ in range(200):
        delta = steer_for_lateral_accel(st, -2.0, VEH)
        st = bicycle_step(st, 0.0, delta, 0.8, 0.01, VEH)
    np.testing.assert_allclose(st.ay_mps2, -2.0, atol=0.02)


def test_braking_vehicles_stop_and_stay_stopped():
    st = bicycle_from_front(np.zeros(1), 0.0, np.array([5.0]), VEH)
    for _ in range(300):
        st = bicycle_step(st, -6.0, 0.0, 0.8, 0.01, VEH)
    assert st.vx_mps[0] == 0.0
    x_stop = front_position(st, VEH)[0][0]
    np.testing.assert_allclose(x_stop, 25.0 / (2 * 6.0), atol=0.05)
    pm = PointMassState(*(np.zeros(1) for _ in range(6)))._replace(vx_mps=np.array([5.0]))
    for _ in range(300):
        pm = point_mass_step(pm, -6.0, 0.0, 0.8, 0.01)
    assert pm.vx_mps[0] == 0.0
    np.testing.assert_allclose(pm.x_m[0], 25.0 / 12.0, rtol=1e-12)


def _inside_friction_circle(pm: PointMassState, mu: float) -> bool:
    return bool(np.all(np.hypot(pm.ax_mps2, pm.ay_mps2) <= mu * G_MPS2 * (1.0 + 1e-12)))


def test_a_point_mass_moves_sideways_only_while_it_rolls():
    """Tyres make lateral force on command only while rolling: a standing point mass given a
    lateral command stays where it is, and a lateral drift at rest slides out at mu g."""
    mu = 0.8
    standing = PointMassState(*(np.zeros(2) for _ in range(6)))._replace(
        vy_mps=np.array([0.0, 0.5])  # at rest, one with a lateral drift of 0.5 m/s
    )
    for _ in range(50):
        prev = standing
        standing = point_mass_step(standing, np.array([0.0, -3.0]), 4.0, mu, 0.01)
        assert _inside_friction_circle(standing, mu)
        np.testing.assert_allclose(standing.ay_mps2, (standing.vy_mps - prev.vy_mps) / 0.01)
    np.testing.assert_array_equal(standing.x_m, 0.0)
    np.testing.assert_array_equal(standing.vy_mps, 0.0)
    assert standing.y_m[0] == 0.0
    np.testing.assert_allclose(standing.y_m[1], 0.5**2 / (2 * mu * G_MPS2), rtol=1e-12)


@pytest.mark.parametrize("vx0", [1.0, 0.06])  # 0.06 m/s: stops at the end of the first step
def test_a_point_mass_braking_to_a_stop_moves_sideways_until_it_stops(vx0: float):
    """Braking at 6 m/s^2 while commanding 2 m/s^2 to the left (mu 1): the command acts until
    the stop, then the lateral velocity left slides out at mu g; every reported acceleration
    is the velocity change over its step, inside the friction circle."""
    pm = PointMassState(*(np.zeros(1) for _ in range(6)))._replace(vx_mps=np.array([vx0]))
    ys = []
    for _ in range(100):
        prev = pm
        pm = point_mass_step(pm, -6.0, 2.0, 1.0, 0.01)
        ys.append(pm.y_m[0])
        assert _inside_friction_circle(pm, 1.0)
        np.testing.assert_allclose(pm.ay_mps2, (pm.vy_mps - prev.vy_mps) / 0.01, atol=1e-9)
        np.testing.assert_allclose(pm.ax_mps2, (pm.vx_mps - prev.vx_mps) / 0.01, atol=1e-9)
    t_stop = vx0 / 6.0
    vy_stop = 2.0 * t_stop
    expected = 0.5 * 2.0 * t_stop**2 + vy_stop**2 / (2 * G_MPS2)
    np.testing.assert_allclose(pm.y_m, expected, rtol=1e-9)
    assert pm.vx_mps[0] == 0.0 and pm.vy_mps[0] == 0.0 and ys[40] == ys[-1]


def test_a_point_mass_at_rest_gives_its_longitudinal_command_the_whole_budget():
    """At rest a lateral command at mu g or more (which lateral priority would give the whole
    budget) does not keep the vehicle from driving off."""
    pm = point_mass_step(PointMassState(*(np.zeros(1) for _ in range(6))), 2.0, 8.0, 0.8, 0.01)
    assert pm.ax_mps2[0] == 2.0 and pm.vx_mps[0] == 2.0 * 0.01
    assert pm.y_m[0] == 0.0 and pm.vy_mps[0] == 0.0


def test_a_point_mass_sliding_sideways_at_rest_drives_off_once_the_slide_ends():
    """The slide has the whole friction budget: a throttle command waits until it is over."""
    mu = 0.8
    pm = PointMassState(*(np.zeros(1) for _ in range(6)))._replace(vy_mps=np.array([1.0]))
    t_out = 1.0 / (mu * G_MPS2)  # the slide lasts vy / (mu g)
    steps = 0
    while pm.vy_mps[0] != 0.0:
        pm = point_mass_step(pm, 2.0, 0.0, mu, 0.01)
        steps += 1
        assert pm.vx_mps[0] == 0.0 or pm.vy_mps[0] == 0.0
    assert steps == int(np.ceil(t_out / 0.01))
    np.testing.assert_allclose(pm.y_m, 1.0 / (2 * mu * G_MPS2), rtol=1e-12)
    pm = point_mass_step(pm, 2.0, 0.0, mu, 0.01)
    assert pm.vx_mps[0] == 2.0 * 0.01  # then it drives off


def test_point_mass_steps_of_random_rows_keep_the_rules():
    """Random states and commands (moving, stopping, at rest, sliding): reported accelerations
    inside the friction circle and equal to the velocity changes; no reversing; a vehicle
    at rest at the end of a step that stopped within it has speed exactly 0."""
    rng = np.random.default_rng(7)
    n = 50_000
    mu = rng.uniform(0.1, 1.2, n)
    st = PointMassState(
        np.zeros(n), np.zeros(n),
        np.where(rng.random(n) < 0.3, 0.0, rng.uniform(0.0, 2.0, n)),
        np.where(rng.random(n) < 0.5, 0.0, rng.uniform(-1.5, 1.5, n)),
        np.zeros(n), np.zeros(n),
    )  # fmt: skip
    ax_cmd, ay_cmd = rng.uniform(-12.0, 4.0, n), rng.uniform(-12.0, 12.0, n)
    out = point_mass_step(st, ax_cmd, ay_cmd, mu, 0.01)
    assert np.all(utilisation(out.ax_mps2, out.ay_mps2, mu) <= 1.0)
    np.testing.assert_allclose(out.ax_mps2, (out.vx_mps - st.vx_mps) / 0.01, atol=1e-9)
    np.testing.assert_allclose(out.ay_mps2, (out.vy_mps - st.vy_mps) / 0.01, atol=1e-9)
    assert np.all(out.vx_mps >= 0.0) and np.all(out.x_m >= 0.0)
    braking_to_rest = (st.vx_mps > 0.0) & (ax_cmd < 0.0) & (out.x_m < st.vx_mps * 0.01)
    stopped = braking_to_rest & (out.vx_mps < 1e-9)
    assert stopped.any() and np.all(out.vx_mps[stopped] == 0.0)
    # At rest from the start: no lateral command acts, a drift only shrinks.
    rest = st.vx_mps == 0.0
    assert np.all(np.abs(out.vy_mps[rest]) <= np.abs(st.vy_mps[rest]))
    assert np.all(np.sign(out.vy_mps[rest]) * np.sign(st.vy_mps[rest]) >= 0.0)


def test_front_end_geometry():
    st = bicycle_from_front(np.array([10.0]), np.array([1.0]), np.array([15.0]), VEH, psi_rad=0.1)
    x, y = front_position(st, VEH)
    np.testing.assert_allclose([x[0], y[0]], [10.0, 1.0])
    # A yawed car moving straight along its heading: the front moves laterally at v sin(psi).
    np.testing.assert_allclose(front_lateral_velocity(st, VEH), 15.0 * np.sin(0.1))


def test_low_speed_is_finite():
    st = bicycle_from_front(np.zeros(1), 0.0, np.array([0.5]), VEH)
    for _ in range(100):
        st = bicycle_step(st, -1.0, 0.4, 0.8, 0.01, VEH)
    assert np.all(np.isfinite(np.concatenate(st)))


def test_rear_lateral_velocity_is_the_rate_of_the_rear_end_centre():
    """The leader reference point (SPEC) is the rear-end centre: in a lane change its lateral
    velocity lags the front's, and it is the derivative of the rear's road-fixed position."""
    dt, length = 0.001, 4.5
    st = bicycle_from_front(np.zeros(2), 0.0, np.array([20.0, 6.0]), VEH)
    d = VEH.cg_to_front_m

    def y_rear(s):
        return s.y_cg_m + (d - length) * np.sin(s.psi_rad)

    worst, lag = 0.0, 0.0
    for i in range(1500):
        delta = 0.03 * np.sin(2.0 * np.pi * i * dt / 1.5)  # a weave of the wheels [rad]
        new = bicycle_step(st, 0.0, delta, 1.0, dt, VEH)
        rate = (y_rear(new) - y_rear(st)) / dt
        v0 = rear_lateral_velocity(st, VEH, length)
        v1 = rear_lateral_velocity(new, VEH, length)
        worst = max(worst, float(np.max(np.abs(rate - 0.5 * (v0 + v1)))))
        lag = max(lag, float(np.max(np.abs(front_lateral_velocity(st, VEH) - v0))))
        st = new
    assert worst < 2e-3  # m/s, the trapezoid's error at 1 ms steps
    assert lag > 0.1  # the front's lateral velocity is not the rear's


def test_rear_of_a_vehicle_turning_about_its_front_end():
    """A vehicle whose front follows a path (vy = r = 0 in its state, heading turning at the
    path's rate) swings its rear the other way: -length * rate across its body."""
    st = bicycle_from_front(np.zeros(3), 0.0, np.array([10.0, 10.0, 0.0]), VEH,
                            psi_rad=np.array([0.0, 0.1, 0.1]))  # fmt: skip
    rate = np.array([0.2, 0.0, 0.2])
    v = rear_lateral_velocity(st, VEH, 4.0, rate)
    np.testing.assert_allclose(v, [-0.8, 10.0 * np.sin(0.1), -0.8 * np.cos(0.1)], rtol=1e-12)
    np.testing.assert_allclose(front_lateral_velocity(st, VEH), [0.0, 10.0 * np.sin(0.1), 0.0])


def test_a_yawing_car_braking_at_the_limit_straightens_and_stops_on_its_course():
    """A car handed over mid-yaw (0.1 rad/s) that brakes at mu g with the wheel straight: its
    tyres still corner (each axle's demand is scaled onto its friction circle, as a wheel under
    ABS), so the yaw dies out and the car stops about v^2 / (2 mu g) ahead, close to its line;
    with the lateral force left only what the braking did not use, it kept yawing and slid
    sideways off its lane."""
    mu, v0 = 0.8, 25.0
    st = bicycle_from_front(np.zeros(1), 0.0, np.array([v0]), VEH)._replace(r_radps=np.array([0.1]))
    x0, y0 = front_position(st, VEH)
    for k in range(60):
        st = bicycle_step(st, -mu * G_MPS2, 0.0, mu, 0.1, VEH)
        if k == 9:  # 1 s on
            assert abs(st.r_radps[0]) < 0.02
    assert st.vx_mps[0] == 0.0
    x, y = front_position(st, VEH)
    assert abs(y[0] - y0[0]) < 1.0
    assert abs(st.psi_rad[0]) < 0.1
    stop = v0**2 / (2 * mu * G_MPS2)
    assert stop <= x[0] - x0[0] <= 1.1 * stop


def test_braking_and_cornering_share_the_grip():
    """At the limit, a steering demand takes some braking away (and gets lateral force),
    and the step's mean accelerations stay inside the circle."""
    mu = 0.6
    st = bicycle_from_front(np.zeros(2), 0.0, np.array([20.0, 20.0]), VEH)
    for _ in range(10):
        st = bicycle_step(st, -mu * G_MPS2, np.array([0.0, 0.05]), mu, 0.1, VEH)
        np.testing.assert_array_less(np.hypot(st.ax_mps2, st.ay_mps2), mu * G_MPS2 * (1 + 1e-9))
    straight, steered = 0, 1
    np.testing.assert_allclose(st.ax_mps2[straight], -mu * G_MPS2, rtol=1e-9)
    assert st.ax_mps2[steered] > st.ax_mps2[straight]  # brakes less
    assert abs(st.ay_mps2[steered]) > 1.0  # and turns
