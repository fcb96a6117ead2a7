# Copyright 2026 rw_allocator maintainers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
The allocation step under real wheels' limits, against independent truth.

Truth: an LP (scipy HiGHS) for the largest scale along a command within the bounds and for the
minimax on control axes, ``numpy.linalg.pinv`` for L2 on control axes, the null space of W
(``scipy.linalg.null_space``) for speed targets, and Basilisk's wheel-torque limiting
(``applied_torque``, itself checked against Basilisk's equations in test_wheel_model.py):
an allocation that respects the bounds is delivered unchanged.
"""

import math

import numpy as np
import pytest
from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.step import AllocationStep, StepInputError, StepInputs, StepSettings
from rw_allocator.control.wheel_limits import (
    applied_torque, BOUND_MOMENTUM, BOUND_POWER, BOUND_SPEED, torque_bounds, WheelLimits)
from rw_allocator.geometry.wheel_array import WheelArray
from scipy.linalg import null_space
from scipy.optimize import linprog

ETA = 35.26438968
TAU = 0.2          # [N m]
H_MAX = 4.0        # [N m s]
J = 0.02           # [kg m^2]; h_max at 200 rad/s
DT = 0.02          # [s]


def six(settings=StepSettings(), **limits):
    """Build the paper's six-wheel array, its limits and step."""
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX, tau_max=TAU)
    lim = WheelLimits.of(6, max_torque=TAU, max_momentum=H_MAX, inertia=J, **limits)
    return arr, lim, AllocationStep(arr, J, None, settings, limits=lim)


def lp_scale(A, c, lo, hi):
    """Largest s in [0, 1] with A u = s c, lo <= u <= hi (HiGHS)."""
    n = A.shape[1]
    res = linprog(np.r_[np.zeros(n), -1.0], A_eq=np.c_[A, -c[:, None]],
                  b_eq=np.zeros(A.shape[0]), bounds=list(zip(lo, hi)) + [(0.0, 1.0)],
                  method='highs')
    assert res.status == 0
    return float(res.x[-1])


def lp_minimax(A, y, tau):
    """Return min t s.t. A u = y, |u_k| <= t tau_k (HiGHS)."""
    n = A.shape[1]
    a_ub = np.block([[np.eye(n), -tau[:, None]], [-np.eye(n), -tau[:, None]]])
    res = linprog(np.r_[np.zeros(n), 1.0], A_ub=a_ub, b_ub=np.zeros(2 * n),
                  A_eq=np.c_[A, np.zeros(A.shape[0])], b_eq=y,
                  bounds=[(None, None)] * n + [(0.0, None)], method='highs')
    assert res.status == 0
    return float(res.x[-1])


def angle(a, b):
    """Angle between two vectors [rad], accurate near 0 (0 when one of them is zero)."""
    if not np.any(a) or not np.any(b):
        return 0.0
    return math.atan2(float(np.linalg.norm(np.cross(a, b))), float(a @ b))


# ---------------------------------------------------------------------- speed-dependent bounds
@pytest.mark.parametrize('case, limits, speed_scale', [
    ('power', {'power_limit': 12.0}, 150.0),             # P/|Omega| below tau_max
    ('near max_speed', {'max_speed': 160.0}, 159.9),     # outward side nearly closed
    ('momentum limit', {}, 199.99),                  # J |Omega| at h_max: one-sided
    ('all', {'power_limit': 20.0, 'max_speed': 170.0}, 165.0),
])
def test_bounded_step_is_delivered_exactly_along_the_command(case, limits, speed_scale):
    arr, lim, step = six(StepSettings(null_gain=0.0), **limits)
    rng = np.random.default_rng(11)
    seen = {'inside': 0, 'scaled': 0, 'bounded': 0}
    for _ in range(60):
        speeds = speed_scale * np.sign(rng.normal(size=6)) * rng.uniform(0.9995, 1.0, 6)
        speeds = np.clip(speeds, -(H_MAX / J) * (1 - 1e-9), H_MAX / J * (1 - 1e-9))
        d = rng.normal(size=3)
        torque_B = d / np.linalg.norm(d) * rng.uniform(0.01, 0.6)
        u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds,
                                         tach_age=0.0, dt=DT))
        lo, hi = rep.lower_bounds, rep.upper_bounds
        assert rep.bounds_measured
        assert np.all(u >= lo) and np.all(u <= hi)
        # Basilisk's wheel model delivers it unchanged (to the rounding of its own P / |Omega|
        # at a power bound: |u Omega| >= P_max returns that value again)
        np.testing.assert_allclose(applied_torque(u, speeds, lim), u, rtol=1e-15, atol=0)
        s = lp_scale(arr.W, -torque_B, lo, hi)
        achieved = -(arr.W @ u)
        np.testing.assert_allclose(achieved, s * torque_B, rtol=0,
                                   atol=1e-12 * np.linalg.norm(torque_B) + 1e-9 * abs(s))
        assert abs(angle(achieved, torque_B)) <= 1e-9 or s == 0.0
        if 0.0 < s < 1.0:
            assert rep.state_envelope_utilization == pytest.approx(1.0 / s, rel=1e-9)
        if s == 1.0:
            seen['inside'] += 1
            assert rep.state_envelope_utilization <= 1.0 + 1e-9
            assert np.linalg.norm(rep.unallocated_torque_B) <= 1e-12 * np.linalg.norm(torque_B)
        else:
            seen['scaled'] += 1
            assert rep.limiting_wheels
            assert rep.state_envelope_utilization > 1.0
        seen['bounded'] += bool(rep.bounded_wheels)
    assert seen['inside'] >= 5 and seen['scaled'] >= 5 and seen['bounded'] >= 10, seen


def test_bound_codes_name_the_limit_that_binds():
    arr, lim, step = six(StepSettings(null_gain=0.0), power_limit=12.0, max_speed=150.0)
    speeds = np.array([100.0, -149.99, 199.999, 10.0, -50.0, 0.0])
    _, _, rep = step.step(StepInputs(torque_B=np.zeros(3), wheel_speeds=speeds, tach_age=0.0,
                                     dt=DT))
    assert rep.upper_bound_by[0] == BOUND_POWER          # 12 W / 100 rad/s = 0.12 N m
    # the power at the end of the tick, u (|Omega| + u dt / J) <= P
    grow = 2 * 12.0 / (100.0 + math.sqrt(100.0 ** 2 + 4 * 12.0 * DT / J))
    assert rep.upper_bounds[0] == pytest.approx(grow, rel=1e-15)
    assert rep.lower_bounds[0] == pytest.approx(-0.12, rel=1e-15)   # slowing down: P / |Omega|
    assert rep.lower_bound_by[1] == BOUND_SPEED           # J (150 - 149.99) / dt
    assert rep.lower_bounds[1] == pytest.approx(-J * 0.01 / DT, rel=1e-9)
    assert rep.upper_bounds[2] == 0.0                     # beyond max_speed: outward closed
    assert rep.upper_bound_by[2] in (BOUND_SPEED, BOUND_MOMENTUM)
    assert rep.lower_bounds[2] == pytest.approx(-12.0 / 199.999, rel=1e-15)


def test_wheel_at_the_momentum_limit_still_gives_torque_inward():
    # a wheel at h_max is shut on its outward side only: it can still slow down
    arr, lim, step = six(StepSettings(null_gain=0.0))
    speeds = np.array([H_MAX / J, 10.0, -20.0, 30.0, -40.0, 50.0])
    torque_B = 0.1 * arr.W[:, 0]             # W u = -torque_B needs wheel 0 to slow down
    u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0))
    assert rep.upper_bounds[0] == 0.0 and rep.upper_bound_by[0] == BOUND_MOMENTUM
    assert u[0] < -1e-3
    np.testing.assert_allclose(-(arr.W @ u), torque_B, rtol=0, atol=1e-13)
    u, _, rep = step.step(StepInputs(torque_B=-torque_B, wheel_speeds=speeds, tach_age=0.0))
    assert u[0] <= 0.0 and 0 in rep.bounded_wheels
    np.testing.assert_allclose(-(arr.W @ u), -torque_B, rtol=0, atol=1e-13)


def test_stale_speeds_fall_back_to_static_limits_and_say_so():
    arr, lim, step = six(power_limit=5.0)
    speeds = np.full(6, 150.0)
    torque_B = np.array([0.3, 0.0, 0.0])
    u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=1.0))
    assert not rep.bounds_measured
    np.testing.assert_array_equal(rep.upper_bounds, lim.max_torque)
    assert any('static torque limits' in note for note in rep.notes)
    u_fresh, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0))
    assert rep.bounds_measured and np.max(np.abs(u_fresh)) <= 5.0 / 150.0 * (1 + 1e-15)
    assert np.max(np.abs(u)) > 5.0 / 150.0


# ---------------------------------------------------------------------- deadband
def test_deadband_leaves_no_wheel_between_zero_and_min_torque():
    arr, lim, step = six(StepSettings(null_gain=0.5), min_torque=0.03)
    rng = np.random.default_rng(5)
    dead_seen = 0
    for _ in range(80):
        speeds = rng.uniform(-150, 150, 6)
        torque_B = rng.normal(size=3) * rng.uniform(0.005, 0.1)
        u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0))
        a = np.abs(u)
        assert not np.any((a > 0.0) & (a < 0.03)), u
        np.testing.assert_allclose(applied_torque(u, speeds, lim), u, rtol=1e-15, atol=0)
        achieved = -(arr.W @ u)
        assert abs(angle(achieved, torque_B)) <= 1e-9
        dead_seen += any('deadband' in note for note in rep.notes)
    assert dead_seen >= 10


# ---------------------------------------------------------------------- friction feed-forward
def test_friction_feedforward_cancels_the_modelled_friction():
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX, tau_max=TAU)
    fr = FrictionModel.of(6, coulomb=0.004, static=0.006, stribeck_speed=2.0, viscous=2e-5)
    speeds = np.array([120.0, -80.0, 3.0, -1.0, 60.0, -150.0])
    torque_B = np.array([0.05, -0.02, 0.03])
    # Basilisk's Stribeck branch is used only by a wheel speeding up from rest: none here yet
    f = fr.torque(speeds, np.zeros(6, dtype=bool))
    on = AllocationStep(arr, J, None, StepSettings(null_gain=0.0, friction_feedforward=True),
                        friction=fr)
    u, _, rep = on.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0))
    np.testing.assert_allclose(rep.friction_torque, -f, rtol=1e-15)
    # the wheels' net torque u + friction delivers the command
    np.testing.assert_allclose(-(arr.W @ (u + f)), torque_B, rtol=0, atol=1e-14)
    np.testing.assert_allclose(rep.achieved_torque_B, torque_B, rtol=0, atol=1e-14)
    # (the state carries Basilisk's Stribeck flags from tick to tick)
    on_state = on.command(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0))[1]
    assert on_state.stribeck is not None and not on_state.stribeck.any()
    off = AllocationStep(arr, J, None, StepSettings(null_gain=0.0), friction=fr)
    u_off, _, rep_off = off.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds,
                                            tach_age=0.0))
    # without it the report says honestly what friction leaves of the command
    np.testing.assert_allclose(rep_off.achieved_torque_B, -(arr.W @ (u_off + f)), atol=1e-15)
    # W u = -torque_B, so what is not delivered is the friction's own body torque W f
    np.testing.assert_allclose(rep_off.unallocated_torque_B, arr.W @ f, rtol=0, atol=1e-15)
    assert np.linalg.norm(rep_off.unallocated_torque_B) > 1e-4


def test_friction_feedforward_stays_inside_the_bounds():
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX, tau_max=TAU)
    lim = WheelLimits.of(6, max_torque=TAU, max_momentum=H_MAX, inertia=J, power_limit=0.3)
    fr = FrictionModel.of(6, coulomb=0.01, viscous=1e-4)
    step = AllocationStep(arr, J, None, StepSettings(null_gain=0.0, friction_feedforward=True),
                          limits=lim, friction=fr)
    speeds = np.array([190.0, -185.0, 180.0, -175.0, 170.0, -165.0])   # friction ~ P/|Omega|
    u, _, rep = step.step(StepInputs(torque_B=np.array([0.2, 0.1, 0.0]), wheel_speeds=speeds,
                                     tach_age=0.0, dt=DT))
    assert np.all(u >= rep.lower_bounds) and np.all(u <= rep.upper_bounds)
    np.testing.assert_allclose(applied_torque(u, speeds, lim), u, rtol=1e-15, atol=0)


# ---------------------------------------------------------------------- speed targets
def test_speed_targets_reachable_ones_are_met_unreachable_ones_projected():
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX, tau_max=TAU)
    N = null_space(arr.W)
    rng = np.random.default_rng(3)
    speeds = rng.uniform(-50, 50, 6)
    gain = 0.5
    reachable = speeds + (N @ rng.normal(size=3)) * 10.0
    step = AllocationStep(arr, J, None, StepSettings(null_gain=gain), speed_targets=reachable)
    u, _, rep = step.step(StepInputs(wheel_speeds=speeds, tach_age=0.0))
    np.testing.assert_allclose(u, gain * J * (reachable - speeds), rtol=0, atol=1e-15)
    assert rep.target_projection_error <= 1e-12 * np.linalg.norm(reachable)
    # a target moving the total momentum is out of reach by exactly its range part
    v = rng.normal(size=3)
    off = reachable + (arr.W.T @ v) / J
    u, _, rep = step.step(StepInputs(wheel_speeds=speeds, tach_age=0.0,
                                     wheel_speed_targets=off))
    assert rep.target_projection_error == pytest.approx(np.linalg.norm(arr.W.T @ v) / J,
                                                        rel=1e-12)
    np.testing.assert_allclose(arr.W @ u, 0.0, atol=1e-15)          # never torques the body
    np.testing.assert_allclose(u, gain * J * (reachable - speeds), rtol=0, atol=1e-14)
    with pytest.raises(StepInputError, match='wheel_speed_targets must be 6 finite'):
        step.step(StepInputs(wheel_speeds=speeds, tach_age=0.0,
                             wheel_speed_targets=np.full(5, 1.0)))


def test_speed_targets_are_reached_in_closed_loop_on_the_wheels():
    # wheel dynamics J dOmega/dt = u with the body torque zero: the null-space loop converges
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX, tau_max=TAU)
    N = null_space(arr.W)
    speeds = np.array([20.0, -10.0, 5.0, 40.0, -30.0, 0.0])
    target = speeds + N @ np.array([30.0, -20.0, 10.0])
    step = AllocationStep(arr, J, None, StepSettings(null_gain=1.0), speed_targets=target)
    for _ in range(2000):
        u, _, _ = step.step(StepInputs(wheel_speeds=speeds, tach_age=0.0, dt=DT))
        speeds = speeds + u / J * DT
    np.testing.assert_allclose(speeds, target, rtol=0, atol=1e-6 * np.abs(target).max())


# ---------------------------------------------------------------------- control axes
@pytest.mark.parametrize('rows', [
    [[1.0, 0.0, 0.0]],
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],
    [[0.0, 0.6, 0.8], [1.0, 0.0, 0.0]],
])
def test_control_axes_allocate_only_their_components(rows):
    C = np.array(rows)
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX, tau_max=TAU)
    rng = np.random.default_rng(9)
    linf = AllocationStep(arr, J, None, StepSettings(null_gain=0.0), control_axes=C)
    l2 = AllocationStep(arr, J, None, StepSettings(law='l2', null_gain=0.0), control_axes=C)
    A = C @ arr.W
    for _ in range(20):
        torque_B = rng.normal(size=3) * 0.1
        u, _, rep = linf.step(StepInputs(torque_B=torque_B))
        np.testing.assert_allclose(A @ u, -C @ torque_B, rtol=0, atol=1e-13)
        assert np.max(np.abs(u) / TAU) == pytest.approx(lp_minimax(A, -C @ torque_B,
                                                                   arr.tau_max), rel=1e-9)
        assert np.linalg.norm(rep.unallocated_torque_B) <= 1e-13
        u2, _, _ = l2.step(StepInputs(torque_B=torque_B))
        np.testing.assert_allclose(u2, np.linalg.pinv(A) @ (-C @ torque_B), rtol=0,
                                   atol=1e-14)


def test_the_bounds_of_every_reading_are_torque_bounds_of_it():
    # the step skips torque_bounds for a reading far from every limit (one vector test):
    # whatever path, the report's bounds are those of torque_bounds at the momentum margin
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX, tau_max=TAU)
    margin = StepSettings().momentum_limit_margin
    rng = np.random.default_rng(21)
    for limits in ({'power_limit': 12.0, 'max_speed': 150.0}, {'power_limit': 30.0}, {}):
        lim = WheelLimits.of(6, max_torque=TAU, max_momentum=H_MAX, inertia=J, **limits)
        ref = WheelLimits.of(6, max_torque=TAU, max_momentum=H_MAX * (1 - margin), inertia=J,
                             **limits)
        step = AllocationStep(arr, J, None, StepSettings(), limits=lim)
        paths = set()
        for _ in range(300):
            speeds = rng.uniform(-1.0, 1.0, 6) * rng.choice([40.0, 60.0, 150.0, 200.0])
            if rng.random() < 0.3:                            # one wheel at h_max
                speeds[rng.integers(6)] = rng.choice([-1.0, 1.0]) * 199.9
            _, _, rep = step.step(StepInputs(torque_B=np.zeros(3), wheel_speeds=speeds,
                                             tach_age=0.0, dt=DT))
            b = torque_bounds(ref, speeds, DT)
            for got, want in ((rep.lower_bounds, b.lo), (rep.upper_bounds, b.hi),
                              (rep.lower_bound_by, b.lo_by), (rep.upper_bound_by, b.hi_by)):
                np.testing.assert_array_equal(got, want)
            paths.add(b.static)
        assert paths == {True, False}


# ---------------------------------------------------------------------- friction at the limits
def test_friction_a_wheel_cannot_cancel_is_taken_by_the_others():
    # wheel 0 at max_speed may not speed up, so its friction cannot be cancelled; left alone
    # its body torque would turn the delivered torque by 8.75 deg (0.02 N m command, 4 % of
    # the envelope); a disabled wheel still spinning has friction too
    arr = WheelArray.symmetric(6, 30.0, h_max=1.0, tau_max=0.2)
    lim = WheelLimits.of(6, max_torque=0.2, max_momentum=1.0, inertia=0.01, power_limit=12.0,
                         max_speed=95.0)
    fr = FrictionModel.of(6, coulomb=2e-3, viscous=2e-5)
    speeds = np.array([95.0, -30.0, 20.0, 40.0, -50.0, 10.0])
    torque_B = np.array([0.02, 0.0, 0.0])
    for enabled in (None, [True] * 5 + [False]):
        step = AllocationStep(arr, 0.01, enabled,
                              StepSettings(null_gain=0.0, friction_feedforward=True),
                              limits=lim, friction=fr)
        u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0,
                                         dt=0.1))
        assert rep.upper_bounds[0] == 0.0 and u[0] <= 0.0
        delivered = -(arr.W @ (applied_torque(u, speeds, lim) + fr.torque(speeds)))
        assert abs(angle(delivered, torque_B)) <= 1e-12
        np.testing.assert_allclose(delivered, torque_B, rtol=0, atol=1e-15)


def test_stribeck_flags_survive_a_stale_tick_and_a_momentum_tick():
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX, tau_max=TAU)
    fr = FrictionModel.of(6, coulomb=0.002, static=0.004, stribeck_speed=2.0)
    step = AllocationStep(arr, J, None, StepSettings(null_gain=0.0, friction_feedforward=True),
                          friction=fr)
    state = step.command(StepInputs(wheel_speeds=np.zeros(6), tach_age=0.0))[1]
    state = step.command(StepInputs(wheel_speeds=np.full(6, 0.5), tach_age=0.0), state)[1]
    assert state.stribeck.all()                           # speeding up from rest
    for stale in (StepInputs(wheel_speeds=np.full(6, 0.5), tach_age=9.0),
                  StepInputs(momentum_B=np.zeros(3), dt=0.02)):
        kept = step.command(stale, state)[1]
        np.testing.assert_array_equal(kept.stribeck, state.stribeck)
        np.testing.assert_array_equal(kept.speeds_before, state.speeds_before)
    state = step.command(StepInputs(wheel_speeds=np.full(6, 1.0), tach_age=0.0), kept)[1]
    assert state.stribeck.all()                           # still the Stribeck branch


def test_a_huge_command_under_active_bounds_is_scaled_not_an_overflow():
    arr, lim, step = six(StepSettings(null_gain=0.0), power_limit=6.0)
    speeds = np.array([150.0, -160.0, 170.0, -180.0, 190.0, -150.0])
    torque_B = np.array([1e308, 1e308, 0.0])
    u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0))
    assert np.all(np.isfinite(u)) and rep.state_envelope_utilization > 1e300
    assert abs(angle(-(arr.W @ u), torque_B / 1e308)) <= 1e-9     # (scaled: no overflow)


@pytest.mark.parametrize('dt', [0.0, -0.1, math.nan, math.inf])
def test_a_bad_dt_is_an_input_error(dt):
    arr, lim, step = six(power_limit=10.0)
    with pytest.raises(StepInputError, match=r'dt must be finite and > 0 \[s\]'):
        step.step(StepInputs(torque_B=np.zeros(3), wheel_speeds=np.full(6, 89.0),
                             tach_age=0.0, dt=dt))


@pytest.mark.parametrize('torque_B, limits', [
    ([math.nan, 0.0, 0.0], {}),                     # NaN, the paper's static limits
    ([0.0, math.inf, 0.0], {}),                     # Inf
    ([0.0, 0.0, -math.inf], {'power_limit': 6.0}),  # -Inf under active bounds
    ([math.nan, 0.0, 0.0], {'min_torque': 0.01}),   # NaN with a deadband
    ([0.1, 0.0], {}),                               # two values
])
def test_a_non_finite_or_misshapen_torque_is_an_input_error(torque_B, limits):
    arr, lim, step = six(**limits)
    for speeds in (None, np.full(6, 150.0)):
        with pytest.raises(StepInputError, match=r'torque_B must be 3 finite values \[N m\]'):
            step.step(StepInputs(torque_B=np.array(torque_B), wheel_speeds=speeds,
                                 tach_age=0.0))


def test_a_disabled_wheel_reports_no_bounds():
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX, tau_max=TAU)
    lim = WheelLimits.of(6, max_torque=TAU, max_momentum=H_MAX, inertia=J, power_limit=12.0)
    step = AllocationStep(arr, J, [True] * 5 + [False], StepSettings(), limits=lim)
    for inputs in (StepInputs(torque_B=np.array([0.1, 0.0, 0.0]),
                              wheel_speeds=np.full(6, 150.0), tach_age=0.0),
                   StepInputs(momentum_B=np.array([1.0, 0.0, 0.0]),
                              wheel_speeds=np.full(6, 150.0), tach_age=0.0)):
        _, _, rep = step.step(inputs)
        assert (rep.lower_bounds[5], rep.upper_bounds[5]) == (0.0, 0.0)
        assert rep.upper_bound_by[5] == 0 and rep.upper_bounds[0] < TAU


def deadband_reachable(W, c, lo, hi, m):
    """Tell whether some u with W u = c has every wheel at 0 or in [m, hi] / [lo, -m] (HiGHS)."""
    from scipy.optimize import Bounds, LinearConstraint, milp
    n = W.shape[1]
    # x = (up, un, z+, z-): u = up - un, m z+ <= up <= hi z+, m z- <= un <= -lo z-
    eye, zero = np.eye(n), np.zeros((n, n))
    rows = [np.hstack([W, -W, np.zeros((3, 2 * n))]),
            np.hstack([eye, zero, -np.diag(hi), zero]),
            np.hstack([-eye, zero, np.diag(np.full(n, m)), zero]),
            np.hstack([zero, eye, zero, np.diag(lo)]),
            np.hstack([zero, -eye, zero, np.diag(np.full(n, m))]),
            np.hstack([zero, zero, eye, eye])]
    lb = np.r_[c, np.full(4 * n, -np.inf), np.zeros(n)]
    ub = np.r_[c, np.zeros(4 * n), np.ones(n)]
    res = milp(np.zeros(4 * n), constraints=LinearConstraint(np.vstack(rows), lb, ub),
               integrality=np.r_[np.zeros(2 * n), np.ones(2 * n)],
               bounds=Bounds(np.zeros(4 * n), np.r_[hi, -lo, np.ones(2 * n)]))
    return res.status == 0


@pytest.mark.parametrize('magnitude', [0.06, 0.12, 0.2])   # [N m]; min_torque 0.05
def test_a_command_the_deadband_holds_back_is_not_called_unreachable(magnitude):
    from rw_allocator.runtime.status import scaled, status_level
    from rw_allocator.config.config import config_from_parameters
    arr, lim, step = six(StepSettings(null_gain=0.0), min_torque=0.05)
    cfg = config_from_parameters({'min_torque': [0.05]})
    rng = np.random.default_rng(185)
    held_back = 0
    for _ in range(20):
        d = rng.normal(size=3)
        torque_B = magnitude * d / np.linalg.norm(d)
        u, _, rep = step.step(StepInputs(torque_B=torque_B))
        assert np.all((u == 0.0) | (np.abs(u) >= 0.05))          # never inside the deadband
        assert deadband_reachable(arr.W, -torque_B, -lim.max_torque, lim.max_torque, 0.05)
        # reachable, so never "outside the envelope"
        assert rep.state_envelope_utilization <= 1.0
        delivered = np.allclose(-(arr.W @ u), torque_B, atol=1e-12)
        if delivered:
            assert rep.deadband_scale == 1.0
            continue
        held_back += 1
        # held back: the gauge is the one in the bounds themselves
        assert rep.state_envelope_utilization == pytest.approx(
            lp_gauge(arr.W, -torque_B, -lim.max_torque, lim.max_torque), rel=1e-9)
        assert rep.deadband_scale < 1.0 and scaled(rep)
        assert any('the deadband holds wheel(s)' in note and 'not searched' in note
                   for note in rep.notes)
        level, message = status_level(rep, cfg, False)
        assert level == 'WARN' and 'inside the envelope at the current wheel state' in message
        assert 'outside' not in message
    if magnitude <= 0.12:                  # every wheel of the minimax inside the deadband
        assert held_back > 0


def lp_gauge(A, c, lo, hi):
    """Return the gauge of c in {A u: lo <= u <= hi}: 1 / the largest s (HiGHS)."""
    n = A.shape[1]
    res = linprog(np.r_[np.zeros(n), -1.0], A_eq=np.c_[A, -c[:, None]],
                  b_eq=np.zeros(A.shape[0]), bounds=list(zip(lo, hi)) + [(0.0, None)],
                  method='highs')
    assert res.status == 0
    return 1.0 / float(res.x[-1])


@pytest.mark.parametrize('law', ['linf', 'l2', 'blend'])
@pytest.mark.parametrize('magnitude', [1e3, 1e300, 1.7e308])
@pytest.mark.parametrize('limit', ['power', 'momentum'])
def test_a_huge_command_under_the_bounds_is_scaled_not_refused(law, magnitude, limit):
    # the report's L2 utilization of a 1e300 N m command overflowed the unsaturated law
    arr = WheelArray.symmetric(3, ETA, h_max=H_MAX, tau_max=TAU)
    extra = {'power_limit': 15.0} if limit == 'power' else {}
    lim = WheelLimits.of(3, max_torque=TAU, max_momentum=H_MAX, inertia=J, **extra)
    step = AllocationStep(arr, J, None, StepSettings(law=law, blend_k=0.5), limits=lim)
    # 15 W at 150 rad/s: 0.1 N m binds; 199.99 of 200 rad/s: 0.01 N m of momentum room
    speeds = np.full(3, 150.0 if limit == 'power' else 199.99)
    u, _, rep = step.step(StepInputs(torque_B=np.array([-magnitude, 0.3, 0.1]),
                                     wheel_speeds=speeds, tach_age=0.0, dt=0.02))
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= TAU)
    assert rep.torque_utilization > 1.0 and math.isfinite(rep.torque_utilization)
    assert rep.state_envelope_utilization > 1.0
