"""Haptic guidance: activation, torque, pseudo-power states, conflict gain, closed loop."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from assist.constants import G_MPS2
from assist.driver import steering_interaction
from assist.guidance import (
    CooperationState,
    GuidanceParams,
    chosen_laca,
    conflict_gain,
    cooperation_state,
    guidance_active,
    guidance_torque,
    pseudo_work_init,
    pseudo_work_update,
)
from assist.vehicle import (
    VehicleParams,
    bicycle_from_front,
    bicycle_step,
    front_lateral_velocity,
    steering_wheel_gain,
)

P = GuidanceParams()
VEH = VehicleParams()


def test_activation_eq8():
    mu = 0.8
    lim = mu * G_MPS2
    # Both conditions needed.
    assert guidance_active(-0.2 * lim, 0.5 * lim, 0.31 * lim, mu)
    assert not guidance_active(-0.09 * lim, 0.5 * lim, 0.9 * lim, mu)  # steering need too small
    assert not guidance_active(-0.2 * lim, 0.5 * lim, 0.29 * lim, mu)  # PDCA too small
    np.testing.assert_array_equal(
        guidance_active([-0.2 * lim, -0.05 * lim], [1.0, 1.0], [5.0, 5.0], mu), [True, False]
    )


def test_torque_proportional_to_needed_wheel_angle_and_saturated():
    v = 20.0
    small = 0.3  # m/s^2
    tau = guidance_torque(small, v, True, 1.0, VEH)
    expected = P.torque_gain_nm_per_rad * small / steering_wheel_gain(v, VEH)
    np.testing.assert_allclose(tau, expected)
    assert 0.0 < tau < P.torque_max_nm
    assert guidance_torque(-8.0, v, True, 1.0, VEH) == -P.torque_max_nm
    assert guidance_torque(-8.0, v, True, 0.5, VEH) == -0.5 * P.torque_max_nm
    assert guidance_torque(-8.0, v, False, 1.0, VEH) == 0.0
    np.testing.assert_array_equal(chosen_laca([-1.0, -3.0], [2.0, 2.0]), [-1.0, 2.0])


works = st.floats(-5.0, 5.0, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(works, works)
def test_gain_is_one_without_conflict_and_below_one_exactly_in_state_ii(w_c, w_das):
    state = cooperation_state(w_c, w_das)
    k = conflict_gain(w_c, w_das)
    assert P.gain_floor <= k <= 1.0
    if state != CooperationState.CONFLICT:
        assert k == 1.0
    elif min(w_c - P.eps1_nm2, -w_das - P.eps2_nm2) > 1e-6:
        assert k < 1.0


def test_gain_falls_continuously_toward_the_floor_as_conflict_grows():
    w = np.linspace(0.0, 10.0, 2001)
    k = conflict_gain(w + P.eps1_nm2, -w - P.eps2_nm2)
    assert k[0] == 1.0
    assert np.all(np.diff(k) <= 0.0) and np.all(np.diff(k[:400]) < 0.0)
    # No jumps: the slope is bounded by (1 - floor) / c_0, so a 5 mN m^2 step moves K < 0.025.
    assert np.max(np.abs(np.diff(k))) < 0.025
    np.testing.assert_allclose(k[-1], P.gain_floor, atol=1e-6)


def test_cooperation_states():
    e1, e2 = P.eps1_nm2, P.eps2_nm2
    assert cooperation_state(1.0, 0.5) == CooperationState.DRIVER_LEADS_AGREED
    assert cooperation_state(1.0, -0.5) == CooperationState.CONFLICT
    assert cooperation_state(0.2, 1.0) == CooperationState.SYSTEM_LEADS
    assert cooperation_state(-0.5, 1.0) == CooperationState.SYSTEM_LEADS
    assert cooperation_state(0.5 * e1, -0.5 * e2) == CooperationState.NO_LEAD


def test_pseudo_work_is_a_moving_window_integral():
    dt = 0.1
    acc = pseudo_work_init(2, dt)
    steps = acc.p_c.shape[1]
    assert steps == round(P.window_s / dt)
    for _ in range(3 * steps):
        acc, w_c, w_das = pseudo_work_update(acc, [2.0, 0.0], [-1.0, 0.0], [0.5, 0.5], dt)
    # Constant powers: the window integral is power times window length.
    np.testing.assert_allclose(w_c, [2.0 * 0.5 * P.window_s, 0.0])
    np.testing.assert_allclose(w_das, [-1.0 * 0.5 * P.window_s, 0.0])
    for _ in range(steps):
        acc, w_c, w_das = pseudo_work_update(acc, 0.0, 0.0, 0.5, dt)
    np.testing.assert_allclose(w_c, 0.0, atol=1e-15)  # old samples have left the window


def closed_loop(delta_intent_sw_rad, arm_stiffness, seconds=2.0, dt=0.01):
    """Guidance pushing to the right (LACA -2 m/s^2) against a driver at 20 m/s."""
    ks = 20.0
    stt = bicycle_from_front(np.zeros(1), 0.0, np.array([20.0]), VEH)
    acc = pseudo_work_init(1, dt)
    k = np.ones(1)
    states, gains = [], []
    for _ in range(round(seconds / dt)):
        tau = guidance_torque(-2.0, stt.vx_mps, True, k, VEH)
        delta_sw, tau_c = steering_interaction(delta_intent_sw_rad, tau, arm_stiffness, ks)
        stt = bicycle_step(stt, 0.0, delta_sw / VEH.steering_ratio, 0.8, dt, VEH)
        acc, w_c, w_das = pseudo_work_update(acc, tau_c, tau, front_lateral_velocity(stt, VEH), dt)
        k = conflict_gain(w_c, w_das)
        states.append(int(cooperation_state(w_c, w_das)[0]))
        gains.append(float(k[0]))
    return np.array(states), np.array(gains), stt


def test_compliant_driver_follows_and_sees_no_conflict():
    states, gains, stt = closed_loop(0.0, 2.0)
    assert not np.any(states == CooperationState.CONFLICT)
    assert np.all(gains == 1.0)
    assert front_lateral_velocity(stt, VEH)[0] < -0.5  # moved right, as guided
    assert np.mean(states[50:] == CooperationState.SYSTEM_LEADS) > 0.9


def test_intending_driver_resisting_is_detected_and_the_torque_backs_off():
    # The driver firmly steers left (0.2 rad at the wheel) against guidance to the right.
    states, gains, stt = closed_loop(0.2, 40.0)
    assert front_lateral_velocity(stt, VEH)[0] > 0.2  # the driver prevails
    late = states[100:]
    assert np.mean(late == CooperationState.CONFLICT) > 0.9
    assert gains[-1] < 0.5
    assert gains[0] == 1.0


def test_steering_column_torque_balance():
    rng = np.random.default_rng(0)
    di, tau, k_arm = rng.normal(0, 0.2, 50), rng.normal(0, 5, 50), rng.uniform(1, 50, 50)
    delta, tau_c = steering_interaction(di, tau, k_arm, 20.0)
    np.testing.assert_allclose(tau_c + tau, 20.0 * delta)
    # Without a guidance torque the wheel sits at the driver's intent.
    d0, _ = steering_interaction(di, 0.0, k_arm, 20.0)
    np.testing.assert_allclose(d0, di)
