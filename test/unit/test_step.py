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
The allocation step (rw_allocator.control.step) against independent truth.

Truth: an LP (scipy HiGHS) for the largest torque or momentum along a direction, the paper's
own null vectors (Eqs. 44-45, 1-based wheel numbers, Eq. 34 wheel order, which is what
``WheelArray.symmetric(n, eta)`` builds), ``numpy.linalg.pinv`` for L2, and the defining
equations of the laws (``W u = -torque_B``); never the step itself.
"""

import math

from lp_truth import lp_capacity
import numpy as np
import pytest
from rw_allocator.allocation.laws import allocate_linf, allocator
from rw_allocator.control.step import (
    AllocationStep, SAT_DISABLED, SAT_MOMENTUM, StepInputs, StepSettings, StepState)
from rw_allocator.geometry.linalg import null_space
from rw_allocator.geometry.wheel_array import WheelArray

ETA = 35.26438968
TAU_MAX = 0.2      # [N m]
H_MAX = 4.0        # [N m s]
J = 0.02           # [kg m^2]


def six(enabled=None, **kw):
    """Build the paper's six-wheel array and its step (project default limits)."""
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX, tau_max=TAU_MAX)
    return arr, AllocationStep(arr, J, enabled, StepSettings(**kw))


def random_dirs(rng, count):
    d = rng.normal(size=(count, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# ---------------------------------------------------------------------- inside the envelope
@pytest.mark.parametrize('law, k, with_tach', [
    ('linf', 0.0, False),   # pure feed-forward, minimax law
    ('linf', 0.0, True),    # feed-forward plus null-space tachometer feedback
    ('l2', 0.0, False),     # pseudo-inverse law
    ('l2', 0.0, True),      # pseudo-inverse plus feedback
    ('blend', 0.3, True),   # Eq. 46 blend plus feedback
])
def test_inside_envelope_body_torque_exact(law, k, with_tach):
    arr, step = six(law=law, blend_k=k)
    W = arr.W
    pinv = np.linalg.pinv(W)
    rng = np.random.default_rng(11)
    for d in random_dirs(rng, 40):
        # the law's own capacity along -d (W u = -torque_B): LP for L-inf, W+ row test for L2
        if law == 'l2':
            cap = 1.0 / np.max(np.abs(pinv @ -d) / TAU_MAX)
        else:
            cap = lp_capacity(W, arr.tau_max, -d)
        torque_B = d * cap * rng.uniform(0.05, 0.95) * (0.7 if law == 'blend' else 1.0)
        speeds = rng.uniform(-150, 150, 6) if with_tach else None
        u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0))
        assert np.max(np.abs(W @ u + torque_B)) <= 1e-12 * max(1.0, np.linalg.norm(torque_B))
        assert np.all(np.abs(u) <= TAU_MAX * (1 + 1e-12))
        assert np.linalg.norm(rep.unallocated_torque_B) <= 1e-12
        np.testing.assert_allclose(rep.achieved_torque_B, torque_B, atol=1e-13)
        if law != 'blend':
            assert rep.torque_utilization <= 1.0 + 1e-12


# ---------------------------------------------------------------------- outside the envelope
@pytest.mark.parametrize('law, factor', [
    ('linf', 1.2),   # just outside the minimax envelope
    ('linf', 20.0),  # far outside (a slew law's acceleration command)
    ('l2', 1.5),     # outside the pseudo-inverse's own (smaller) envelope
])
def test_outside_envelope_scaled_along_direction(law, factor):
    arr, step = six(law=law)
    W = arr.W
    pinv = np.linalg.pinv(W)
    rng = np.random.default_rng(12)
    for d in random_dirs(rng, 30):
        if law == 'l2':
            cap = 1.0 / np.max(np.abs(pinv @ -d) / TAU_MAX)
        else:
            cap = lp_capacity(W, arr.tau_max, -d)
        torque_B = d * cap * factor
        u, _, rep = step.step(StepInputs(torque_B=torque_B))
        achieved = -(W @ u)
        # along the command's own direction, at the envelope edge
        assert np.linalg.norm(np.cross(achieved, d)) <= 1e-12
        assert achieved @ d == pytest.approx(cap, rel=1e-9)
        np.testing.assert_allclose(rep.unallocated_torque_B, torque_B - achieved, atol=1e-13)
        assert np.linalg.norm(rep.unallocated_torque_B) == pytest.approx(
            cap * (factor - 1.0), rel=1e-9)
        if law == 'linf':
            assert rep.torque_utilization == pytest.approx(factor, rel=1e-9)
        assert np.max(np.abs(u)) == pytest.approx(TAU_MAX, rel=1e-12)


# ---------------------------------------------------------------------- disabled wheels
@pytest.mark.parametrize('disabled', [
    (5,),      # the paper's failed wheel 6
    (0,),      # wheel 1
    (1, 4),    # two failed wheels: four left, still rank 3
])
def test_disabled_wheel_gets_exactly_zero(disabled):
    en = np.ones(6, dtype=bool)
    en[list(disabled)] = False
    arr, step = six(enabled=en)
    W = arr.W
    rng = np.random.default_rng(13)
    for d in random_dirs(rng, 30):
        cap = lp_capacity(W[:, en], arr.tau_max[en], -d)
        for frac in (0.5, 3.0):     # inside, outside the remaining wheels' envelope
            torque_B = d * cap * frac
            speeds = rng.uniform(-150, 150, 6)
            u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds,
                                             tach_age=0.0))
            for k in disabled:
                assert u[k] == 0.0
                assert rep.null_space_torque[k] == 0.0
                assert rep.saturation[k] == SAT_DISABLED
            achieved = -(W @ u)
            if frac < 1:
                assert np.max(np.abs(achieved - torque_B)) <= 1e-12
            else:
                assert achieved @ d == pytest.approx(cap, rel=1e-9)


# ---------------------------------------------------------------------- null-space torque
@pytest.mark.parametrize('enabled, frac', [
    (None, 0.5),                 # six wheels, command inside the envelope
    (None, 0.98),                # six wheels, little headroom left for the feedback
    (None, 4.0),                 # six wheels, saturated feed-forward
    ((1, 1, 1, 1, 1, 0), 0.5),   # wheel 6 disabled
    ((1, 1, 0, 1, 1, 0), 0.5),   # wheels 3 and 6 disabled: four wheels, one null vector
])
def test_null_space_torque_in_null_space_and_within_limits(enabled, frac):
    en = np.ones(6, dtype=bool) if enabled is None else np.array(enabled, dtype=bool)
    arr, step = six(enabled=en)
    W = arr.W
    rng = np.random.default_rng(14)
    for d in random_dirs(rng, 30):
        cap = lp_capacity(W[:, en], arr.tau_max[en], -d)
        torque_B = d * cap * frac
        speeds = rng.uniform(-190, 190, 6)
        u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds,
                                         tach_age=0.0))
        u_ff, _, rep_ff = step.step(StepInputs(torque_B=torque_B))     # no tach: no feedback
        assert np.all(rep_ff.null_space_torque == 0.0)
        ns = rep.null_space_torque
        assert np.max(np.abs(W @ ns)) <= 1e-12
        np.testing.assert_allclose(u - u_ff, ns, atol=1e-15)
        assert np.all(np.abs(u) <= arr.tau_max * (1 + 1e-12))
        assert np.all(ns[~en] == 0.0)
        assert 0.0 <= rep.null_space_scale <= 1.0


# ---------------------------------------------------------------------- the paper's null vectors
U0 = np.array([1, -1, 1, -1, 1, -1]) / math.sqrt(6)       # Eq. 45a
U14 = np.array([0, 1, -1, 0, 1, -1]) / 2.0                 # Eq. 45b
U25 = np.array([-1, 0, 1, -1, 0, 1]) / 2.0                 # Eq. 45c
U36 = np.array([1, -1, 0, 1, -1, 0]) / 2.0                 # Eq. 45d
U6 = np.array([1, -3, 4, -3, 1, 0]) / 6.0                  # Eq. 45j
P4 = np.array([1, -1, 1, -1]) / 2.0                        # Eq. 44


@pytest.mark.parametrize('n, enabled, vectors', [
    (4, None, [P4]),                                       # Eq. 44, four wheels
    (6, None, [U0, U14, U25]),                             # Eq. 45: u0 and two of u14, u25, u36
    (6, None, [U0, U25, U36]),                             # any two of them
    (6, (1, 1, 1, 1, 1, 0), [U6, U36]),                    # failed wheel 6: u6 and u36
])
def test_null_space_basis_matches_paper(n, enabled, vectors):
    arr = WheelArray.symmetric(n, ETA, h_max=H_MAX, tau_max=TAU_MAX)
    step = AllocationStep(arr, J, enabled)
    N = step.null_space_basis()
    en = np.ones(n, dtype=bool) if enabled is None else np.array(enabled, dtype=bool)
    P = np.column_stack(vectors)
    # the paper's vectors are null vectors of this wheel order (checks the numbering)
    assert np.max(np.abs(arr.W @ P)) <= 1e-12
    assert N.shape == (n, en.sum() - 3)
    np.testing.assert_allclose(N.T @ N, np.eye(N.shape[1]), atol=1e-12)
    assert np.max(np.abs(arr.W @ N)) <= 1e-12
    assert np.all(N[~en] == 0.0)
    Q, _ = np.linalg.qr(P)
    np.testing.assert_allclose(N @ N.T, Q @ Q.T, atol=1e-12)


def test_paper_null_vector_relations():
    # Sec. V: u14 + u25 + u36 = 0, u0 orthogonal to all three, u6 orthogonal to u36
    np.testing.assert_allclose(U14 + U25 + U36, 0.0, atol=1e-15)
    for v in (U14, U25, U36):
        assert abs(U0 @ v) < 1e-15
    assert abs(U6 @ U36) < 1e-15


# ---------------------------------------------------------------------- the blend
@pytest.mark.parametrize('n, kind', [
    (4, 'torque'),      # one null vector
    (5, 'torque'),      # two
    (6, 'torque'),      # three
    (6, 'momentum'),    # the same for the momentum law (Eq. 46)
])
def test_blend_columns_lie_in_null_space(n, kind):
    arr = WheelArray.symmetric(n, ETA, h_max=H_MAX, tau_max=TAU_MAX)
    W = arr.W
    pinv = np.linalg.pinv(W)
    w_star = allocator(arr, 'linf', kind).w_star
    assert w_star.shape[1:] == (n, 3)
    for f in range(w_star.shape[0]):
        assert np.max(np.abs(W @ (w_star[f] - pinv))) <= 1e-12


def test_blend_step_is_a_null_space_offset_of_linf():
    arr, lin = six(law='linf')
    _, ble = six(law='blend', blend_k=0.3)
    rng = np.random.default_rng(15)
    for d in random_dirs(rng, 20):
        torque_B = 0.2 * d
        u1, _, _ = lin.step(StepInputs(torque_B=torque_B))
        u2, _, _ = ble.step(StepInputs(torque_B=torque_B))
        assert np.max(np.abs(arr.W @ (u2 - u1))) <= 1e-12
        # Eq. 46 evaluated directly
        u_expect = 0.7 * u1 + 0.3 * (np.linalg.pinv(arr.W) @ -torque_B)
        np.testing.assert_allclose(u2, u_expect, atol=1e-14)


# ---------------------------------------------------------------------- momentum mode
def test_momentum_mode_commands_and_derivative_torque():
    arr, step = six()
    W = arr.W
    rng = np.random.default_rng(16)
    H1 = np.array([1.0, -2.0, 0.5])
    h_meas = allocate_linf(arr, H1) + 0.01 * rng.normal(size=6)
    h1 = allocate_linf(arr, H1)
    # L-inf truth: the largest wheel is the LP minimum of max|h| (minimax)
    assert np.max(np.abs(h1)) * lp_capacity(W, arr.h_max, H1) / np.linalg.norm(H1) \
        == pytest.approx(H_MAX, rel=1e-9)
    dt = 0.1
    u, state, rep = step.step(StepInputs(momentum_B=H1, wheel_speeds=h_meas / J, tach_age=0.0,
                                         dt=dt))
    assert rep.mode == 'momentum'
    np.testing.assert_allclose(rep.momentum_commands, h1, atol=1e-14)
    np.testing.assert_allclose(rep.speed_commands, h1 / J, atol=1e-12)
    np.testing.assert_allclose(u, (h1 - h_meas) / dt, atol=1e-13)    # first tick: from h_meas
    H2 = H1 + np.array([0.01, 0.005, -0.002])
    u2, state2, rep2 = step.step(StepInputs(momentum_B=H2, dt=dt), state)
    h2 = allocate_linf(arr, H2)
    np.testing.assert_allclose(rep2.momentum_commands, h2, atol=1e-14)
    np.testing.assert_allclose(u2, (h2 - h1) / dt, atol=1e-12)        # derivative torque
    np.testing.assert_allclose(state2.momentum_command, h2)
    # torque 'none': commands only
    _, none = six(momentum_torque='none')
    u3, _, rep3 = none.step(StepInputs(momentum_B=H2, dt=dt), state)
    assert np.all(u3 == 0.0)
    np.testing.assert_allclose(rep3.momentum_commands, h2, atol=1e-14)


def test_momentum_mode_reports_the_rate_torque_it_scaled_back():
    # the report says what was asked and what was delivered, so a momentum rate beyond the
    # torque limits is visible (not torque_B = achieved, utilization 0, nothing unallocated)
    arr, step = six()
    h0 = allocate_linf(arr, np.array([0.1, 0.0, 0.0]))
    H1 = np.array([1.0, 0.5, -0.5])                    # 1 N m s in 10 ms: far above 0.2 N m
    dt = 0.01
    u, _, rep = step.step(StepInputs(momentum_B=H1, wheel_speeds=h0 / J, tach_age=0.0, dt=dt))
    diff = allocate_linf(arr, H1) - h0
    peak = np.max(np.abs(diff) / arr.tau_max)
    asked = -arr.W @ (diff / dt)                        # what the momentum law asked for
    np.testing.assert_allclose(rep.torque_B, asked, rtol=1e-12)
    assert rep.torque_utilization == pytest.approx(peak / dt, rel=1e-12) and peak / dt > 1.0
    np.testing.assert_allclose(rep.achieved_torque_B, -arr.W @ u, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rep.unallocated_torque_B, asked + arr.W @ u, rtol=1e-12)
    # scaled along the asked direction: the achieved torque is the rate torque over the peak
    np.testing.assert_allclose(rep.achieved_torque_B, asked * dt / peak, rtol=1e-12)
    assert 'torque scaled back' in ' '.join(rep.notes)
    # within the limits: nothing unallocated, utilization the rate's own peak fraction
    H2 = H1 + np.array([1e-4, 0.0, 0.0])
    state = StepState(momentum_command=allocate_linf(arr, H1))
    u2, _, rep2 = step.step(StepInputs(momentum_B=H2, dt=dt), state)
    small = allocate_linf(arr, H2) - allocate_linf(arr, H1)
    assert rep2.torque_utilization == pytest.approx(
        np.max(np.abs(small) / arr.tau_max) / dt, rel=1e-12) and rep2.torque_utilization < 1.0
    np.testing.assert_array_equal(rep2.torque_B, rep2.achieved_torque_B)
    assert np.all(rep2.unallocated_torque_B == 0.0)
    # a tiny dt: finite figures (capped), never an overflow
    _, _, rep3 = step.step(StepInputs(momentum_B=H1, wheel_speeds=h0 / J, tach_age=0.0,
                                      dt=1e-320))
    assert np.isfinite(rep3.torque_utilization) and np.all(np.isfinite(rep3.torque_B))


def test_a_speed_reading_changed_in_place_is_a_new_reading():
    # the step keeps what it built from a speed reading and compares the values, not the
    # object: a caller that refills one array gets the same torques as a fresh step
    _, step = six(min_speed_separation=5.0)
    _, fresh = six(min_speed_separation=5.0)
    rng = np.random.default_rng(61)
    speeds = rng.uniform(-60.0, 60.0, 6)
    torque_B = np.array([0.05, -0.02, 0.1])
    for _ in range(20):
        u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0))
        u_new, _, rep_new = AllocationStep(fresh.array, J, None, fresh.settings).step(
            StepInputs(torque_B=torque_B, wheel_speeds=speeds.copy(), tach_age=0.0))
        np.testing.assert_array_equal(u, u_new)
        np.testing.assert_array_equal(rep.null_space_torque, rep_new.null_space_torque)
        speeds[:] = rng.uniform(-60.0, 60.0, 6)            # the same object, new values
    bad = speeds.copy()
    step.step(StepInputs(torque_B=torque_B, wheel_speeds=bad, tach_age=0.0))
    bad[3] = math.nan                                       # checked again once changed
    with pytest.raises(ValueError, match='wheel_speeds must be 6 finite values'):
        step.step(StepInputs(torque_B=torque_B, wheel_speeds=bad, tach_age=0.0))


def test_momentum_mode_rate_limited_and_outside_envelope():
    arr, step = six()
    W = arr.W
    d = np.array([0.3, -0.8, 0.5])
    cap = lp_capacity(W, arr.h_max, d)
    H = 2.0 * cap * d / np.linalg.norm(d)          # twice the capacity
    u, state, rep = step.step(StepInputs(momentum_B=H, dt=0.1), StepState(np.zeros(6)))
    h_cmd = rep.momentum_commands
    assert np.max(np.abs(h_cmd)) == pytest.approx(H_MAX, rel=1e-12)
    np.testing.assert_allclose(W @ h_cmd, 0.5 * H, rtol=1e-9)   # scaled back along H
    assert any('outside the envelope' in s for s in rep.notes)
    # the jump from zero needs far more than tau_max: same direction, peak at tau_max
    assert np.max(np.abs(u)) == pytest.approx(TAU_MAX, rel=1e-12)
    np.testing.assert_allclose(u / np.linalg.norm(u), h_cmd / np.linalg.norm(h_cmd),
                               atol=1e-12)


# ---------------------------------------------------------------------- momentum limits
@pytest.mark.parametrize('seed', [21, 22, 23])   # three random command directions each
def test_wheel_at_momentum_limit_not_driven_out(seed):
    arr, step = six(null_gain=0.0)
    W = arr.W
    rng = np.random.default_rng(seed)
    for d in random_dirs(rng, 10):
        torque_B = -0.45 * d               # W u = 0.45 d
        u0, _, _ = step.step(StepInputs(torque_B=torque_B, wheel_speeds=np.zeros(6),
                                        tach_age=0.0))
        k = int(np.argmax(u0))             # the wheel this command drives most positive
        speeds = np.zeros(6)
        speeds[k] = H_MAX / J              # ... sits at +h_max
        u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds,
                                         tach_age=0.0))
        assert u[k] <= 0.0                 # never further out
        assert rep.saturation[k] == SAT_MOMENTUM
        # truth: LP with the wheel allowed inward only
        bounds = [(-TAU_MAX, TAU_MAX)] * 6
        bounds[k] = (-TAU_MAX, 0.0)
        cap = min(lp_capacity(W, arr.tau_max, d, bounds), 0.45)
        achieved = -(W @ u)
        assert achieved @ -d == pytest.approx(cap, rel=1e-9)
        assert np.linalg.norm(np.cross(achieved, d)) <= 1e-12
        np.testing.assert_allclose(rep.unallocated_torque_B, torque_B - achieved, atol=1e-13)
        # the opposite command drives the wheel inward: it is used, not blocked
        u_in, _, rep_in = step.step(StepInputs(torque_B=-torque_B, wheel_speeds=speeds,
                                               tach_age=0.0))
        assert u_in[k] < 0.0
        assert np.max(np.abs(W @ u_in - torque_B)) <= 1e-12


def test_time_to_saturation():
    arr, step = six(null_gain=0.0)
    torque_B = np.array([0.0, 0.0, -0.1])
    u0, _, _ = step.step(StepInputs(torque_B=torque_B, wheel_speeds=np.zeros(6),
                                    tach_age=0.0))
    speeds = 50.0 * np.sign(u0)            # every wheel moving outward at 50 rad/s
    u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0))
    out = (u * speeds > 0)
    expect = np.min((H_MAX - J * 50.0) / np.abs(u[out]))
    assert rep.time_to_saturation == pytest.approx(expect, rel=1e-12)


# ---------------------------------------------------------------------- stale tachometer
@pytest.mark.parametrize('age, fresh', [
    (0.0, True),     # just measured
    (0.5, True),     # exactly the timeout: still fresh (age <= timeout)
    (0.51, False),   # just past it
    (math.inf, False),   # never measured
])
def test_stale_tach_turns_feedback_off(age, fresh):
    arr, step = six(tach_timeout=0.5)
    torque_B = np.array([0.05, -0.02, 0.03])
    speeds = np.array([120.0, -40.0, 10.0, 80.0, -150.0, 30.0])   # far from L-inf
    u, _, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=age))
    u_ff, _, _ = step.step(StepInputs(torque_B=torque_B))
    assert rep.tach_fresh is fresh
    if fresh:
        assert np.linalg.norm(rep.null_space_torque) > 1e-3
    else:
        assert np.all(rep.null_space_torque == 0.0)
        np.testing.assert_array_equal(u, u_ff)
        assert any('stale' in s for s in rep.notes)


# ---------------------------------------------------------------------- separation target
@pytest.mark.parametrize('speeds, sep, band', [
    ([0.0] * 6, 10.0, 0.0),                           # at rest, ties broken by the spread
    ([0.0] * 6, 10.0, 15.0),                          # at rest, band too
    ([50.0] * 6, 10.0, 15.0),                         # all equal and spinning
    ([-80.0, -80.0, 30.0, 30.0, 120.0, 120.0], 5.0, 0.0),   # pairs of equal speeds
    ([0.0, 0.0, 0.0, 3.0, 0.0, 0.0], 0.0, 15.0),      # band only, one wheel slightly out
])
def test_separation_target_keeps_total_and_separates(speeds, sep, band):
    arr, step = six(min_speed_separation=sep, zero_speed_band=band)
    W = arr.W
    speeds = np.array(speeds)
    h = J * speeds
    target, (ok, k) = step.momentum_target(h, speeds=speeds)
    assert ok
    w = np.sort(target / J)
    assert np.min(np.diff(w)) >= sep * (1 - 1e-9)
    assert np.min(np.abs(w)) >= band * (1 - 1e-9)
    assert np.max(np.abs(W @ target - W @ h)) <= 1e-12
    assert np.all(np.abs(target) <= H_MAX * (1 + 1e-12))


def test_separation_target_with_tach_noise_at_rest():
    arr, step = six(min_speed_separation=10.0)
    rng = np.random.default_rng(5)
    for _ in range(10):
        speeds = 1e-3 * rng.normal(size=6)
        _, (ok, _) = step.momentum_target(J * speeds, speeds=speeds)
        assert ok


def test_separation_target_near_rest_leaves_the_band():
    arr, step = six(min_speed_separation=10.0, zero_speed_band=15.0)
    speeds = np.array([-2.05, -2.11, -1.99, -0.83, 2.02, -1.64])   # from the slew scenario
    target, (ok, _) = step.momentum_target(J * speeds, speeds=speeds)
    assert np.min(np.abs(target / J)) >= 15.0 * (1 - 1e-9)


def test_cross_mode_settles_when_target_in_band():
    arr, step = six(zero_speed_band=15.0, zero_band_mode='cross')
    N = null_space(arr.W)
    h = N @ (N.T @ (J * np.array([0.5, -0.2, 0.1, 0.3, -0.4, -0.3])))   # W h = 0
    for _ in range(100):
        u, _, _ = step.step(StepInputs(torque_B=np.zeros(3), wheel_speeds=h / J, tach_age=0.0))
        h = h + 0.1 * u
    assert np.max(np.abs(u)) < 0.1 * TAU_MAX


# ---------------------------------------------------------------- honesty of L2 / blend
def _l2_worst(array):
    """Return the L2-worst direction from numpy's pinv (independent of the package)."""
    p = np.linalg.pinv(array.W)
    k = int(np.argmax(np.linalg.norm(p, axis=1) / array.tau_max))
    return p[k] / np.linalg.norm(p[k])


@pytest.mark.parametrize('law, k', [('l2', 0.0), ('blend', 0.5)])
@pytest.mark.parametrize('magnitude', [1e101, 1e200, 1.7e308])
def test_huge_l2_commands_never_exceed_a_limit(law, k, magnitude):
    # the huge-command path scales L2/blend values by their own peak, not the L-inf
    # utilization (which would publish 1.3333 N m, blend 1.1667, on a 1 N m wheel)
    array = WheelArray.symmetric(4, 35.0, tau_max=1.0)
    step = AllocationStep(array, J, settings=StepSettings(law=law, blend_k=k))
    u, _, report = step.step(StepInputs(torque_B=-magnitude * _l2_worst(array)))
    assert np.all(np.isfinite(u)) and np.max(np.abs(u)) == pytest.approx(1.0, rel=1e-12)
    assert np.max(np.abs(u)) <= 1.0 * (1.0 + 1e-12)
    assert math.isfinite(report.torque_utilization) and report.torque_utilization > 1e90


@pytest.mark.parametrize('law, k', [('l2', 0.0), ('blend', 0.5)])
def test_utilization_describes_the_law_actually_used(law, k):
    # at 0.85 of the L-inf envelope along the L2-worst direction the law delivers less than
    # asked: torque_utilization is the law's own (not 0.85)
    array = WheelArray.symmetric(4, 35.0, tau_max=1.0)
    d = _l2_worst(array)
    cap = lp_capacity(array.W, array.tau_max, d)         # L-inf capacity, from the LP
    step = AllocationStep(array, J, settings=StepSettings(law=law, blend_k=k))
    torque_B = 0.85 * cap * d
    u, _, report = step.step(StepInputs(torque_B=torque_B))
    w = np.linalg.pinv(array.W) @ (-torque_B)            # the law's own distribution
    h = w if law == 'l2' else (1 - k) * allocate_linf(array, -torque_B, 'torque') + k * w
    peak = float(np.max(np.abs(h) / array.tau_max))
    assert peak > 1.0
    assert report.torque_utilization == pytest.approx(peak, rel=1e-12)
    assert report.envelope_utilization == pytest.approx(0.85, rel=1e-9)
    assert report.torque_margin < 0.0
    # scaled back along the command: what is delivered is the command over the peak
    achieved = -array.W @ u
    assert np.linalg.norm(achieved - torque_B / peak) <= 1e-12 * np.linalg.norm(torque_B)
    assert np.linalg.norm(report.unallocated_torque_B) == pytest.approx(
        np.linalg.norm(torque_B) * (1 - 1 / peak), rel=1e-9)


def test_momentum_mode_with_tiny_dt_and_huge_speeds_stays_finite():
    # with large limits the momentum path does not overflow (diff / dt, J * speeds)
    array = WheelArray.symmetric(4, 35.0, h_max=1e90, tau_max=0.2)
    step = AllocationStep(array, J)
    u, _, report = step.step(StepInputs(momentum_B=[1e90, -1e90, 5e89],
                                        wheel_speeds=np.full(4, 1e80), tach_age=0.0, dt=1e-300))
    assert np.all(np.isfinite(u)) and np.max(np.abs(u)) == pytest.approx(0.2, rel=1e-12)
    with pytest.raises(ValueError, match='wheel_speeds imply wheel momenta above 1e\\+100'):
        step.step(StepInputs(torque_B=np.ones(3), wheel_speeds=np.full(4, 1e300), tach_age=0.0))


# ---------------------------------------------------------------- null space at every scale
def _targets(scale, settings, draws=300):
    """Momentum targets of the six-wheel array with limits and inertia x scale, same speeds."""
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX * scale, tau_max=TAU_MAX * scale)
    step = AllocationStep(arr, J * scale, settings=settings)
    rng = np.random.default_rng(41)
    out = []
    for _ in range(draws):
        speeds = rng.uniform(-100.0, 100.0, 6)
        out.append(step.momentum_target(J * scale * speeds, speeds))
    ok = np.array([k for _, (k, _) in out])
    target = np.array([t for t, _ in out]) / scale
    return ok, target, arr.h_max


#: Separation settings of the scale-invariance cases.
SEPARATION = StepSettings(min_speed_separation=20.0, zero_speed_band=5.0)


@pytest.fixture(scope='session')
def unit_scale_targets():
    """Return the targets of the six-wheel array at scale 1: the reference of every scale."""
    return _targets(1.0, SEPARATION)


@pytest.mark.parametrize('scale', [1e-30, 1e-12, 1e-9, 1e-6, 1e6, 1e12, 1e30])
def test_separation_targets_are_scale_invariant(scale, unit_scale_targets):
    # the least-distance program has no absolute floor: momentum rows (N m s) at small limits
    # must not pass beyond h_max, and no scale may lose solutions
    ok_1, target_1, _ = unit_scale_targets
    ok_s, target_s, h_max = _targets(scale, SEPARATION)
    assert ok_1.sum() > 200
    np.testing.assert_array_equal(ok_s, ok_1)
    np.testing.assert_allclose(target_s[ok_s], target_1[ok_1], rtol=1e-9,
                               atol=1e-9 * H_MAX)
    assert np.all(np.abs(target_s[ok_s]) * scale <= h_max * (1.0 + 1e-12))
    speeds = np.sort(target_s[ok_s] / J, axis=1)
    assert np.all(np.diff(speeds, axis=1) >= 20.0 * (1.0 - 1e-9))
    assert np.all(np.abs(speeds) >= 5.0 * (1.0 - 1e-9))


#: A 9-wheel array with unequal limits (found by the property suite under `make fuzz`) whose
#: separated target puts wheel 3 on its momentum limit.
NINE_AXES = [[0.3635365676813111, 0.8642994867575062, 0.3476025908263671],
             [-0.7905711255738863, 0.5492416334746546, 0.2707968306072497],
             [-0.616361617317075, 0.6670578943701971, 0.4184878997733128],
             [0.4732900852896917, 0.04573437199029376, 0.879718626826288],
             [-0.82269028759918, -0.1819861337355423, -0.5385737997878917],
             [0.8969774524078379, 0.0594974703378604, -0.4380542214102498],
             [-0.9498845440455932, -0.312444417695568, 0.0098913514836395],
             [-0.165771813920267, 0.7783637317188347, 0.6055324985946785],
             [-0.8193359383881047, -0.5708755755216803, -0.05281758550401722]]
NINE_H = [12.810462697300466, 4.3914509379336231, 7580.5663420108331, 115.95095827026866,
          2.9071165924758371, 311.85953151922689, 1278.5933972325874, 283.14780822465542,
          4668.6446493304120]
NINE_TAU = [1.4400298900951138, 130.12389454881117, 68.761213344309482, 1.7758174391585810,
            367.54682588493313, 2573.5425548168228, 235.37702665084529, 10.974627565094529,
            2288.3691490014203]
NINE_J = [0.11607541167303329, 0.033435111959707428, 30.134529859595300, 0.59318932127181589,
          0.026085437724572825, 1.8940679356029997, 7.3655775816535316, 2.3558289093904072,
          20.040208860123517]
NINE_SPEEDS = [-22.029025203956067, 41.3304822200769, -82.37343123792284, -66.20836550800055,
               2.51949119109824, -19.081254230436898, 33.069336036343884, -33.42866244882994,
               -60.55624633100081]


@pytest.mark.parametrize('scale', [0.1, 10.0, 100.0])
def test_a_target_on_a_momentum_limit_is_the_same_at_every_scale(scale):
    # under `make fuzz`: the least-distance program meets |h| <= h_max to its own relative
    # tolerance; the check after it asked 1e-12 and refused the target at some scales only
    # (1.2e-12 over at 10x), which then fell back to another order 290 N m s away
    settings = StepSettings(min_speed_separation=1.0)
    J, speeds = np.array(NINE_J), np.array(NINE_SPEEDS)
    targets = []
    for s in (1.0, scale):
        arr = WheelArray(NINE_AXES, h_max=np.array(NINE_H) * s, tau_max=np.array(NINE_TAU) * s)
        target, (ok, k) = AllocationStep(arr, J * s, settings=settings).momentum_target(
            J * s * speeds, speeds)
        assert ok and k == 0.0
        assert np.all(np.abs(target) <= arr.h_max)
        targets.append(target / s)
    np.testing.assert_allclose(targets[1], targets[0], rtol=1e-9, atol=1e-9 * max(NINE_H))


@pytest.mark.parametrize('sep, band, mode', [
    (1e308, 0.0, 'avoid'),          # separation beyond any speed the wheels reach
    (0.0, 1e308, 'avoid'),          # band beyond any speed
    (1.7e308, 1.7e308, 'cross'),    # both, near the float maximum
    (1e4, 1e4, 'avoid'),            # the largest the table should accept: out of reach here
])
def test_huge_separation_settings_are_refused_by_the_target_not_overflowed(sep, band, mode):
    # at 1e308 nothing overflows inside the step (no RuntimeWarning)
    arr, step = six(min_speed_separation=sep, zero_speed_band=band, zero_band_mode=mode)
    speeds = np.random.default_rng(3).uniform(-100.0, 100.0, 6)
    with np.errstate(all='raise'):
        target, (ok, k) = step.momentum_target(J * speeds, speeds)
        u, _, report = step.step(StepInputs(torque_B=np.array([0.01, 0.0, 0.0]),
                                            wheel_speeds=speeds, tach_age=0.0))
    assert not ok and not report.separation_ok
    assert np.all(np.isfinite(target)) and np.all(np.abs(target) <= H_MAX * (1 + 1e-12))
    assert np.all(np.isfinite(u)) and np.all(np.abs(u) <= TAU_MAX * (1 + 1e-12))


# ---------------------------------------------------------------------- answer first
def _same_report(a, b):
    for name in a.__slots__:
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=name)
        elif isinstance(x, float) and math.isnan(x):
            assert math.isnan(y), name
        else:
            assert x == y, name


@pytest.mark.parametrize('inputs', [
    # torque mode with fresh speeds (null-space feedback and separation on)
    {'torque_B': np.array([0.05, -0.02, 0.1]), 'wheel_speeds': np.array(
        [10.0, -20.0, 30.0, 0.5, 50.0, -60.0]), 'tach_age': 0.01},
    # outside the envelope, wheels at their momentum limit: held, notes
    {'torque_B': np.array([2.0, 1.0, -1.0]), 'wheel_speeds': np.full(6, H_MAX / J),
     'tach_age': 0.0},
    # momentum mode
    {'momentum_B': np.array([0.3, 0.1, -0.2]), 'dt': 0.02},
    # idle: no command
    {},
])
def test_command_then_finish_is_the_step(inputs):
    # the answer goes out before the report is built; both halves equal step()
    _, step = six(min_speed_separation=5.0, zero_speed_band=2.0)
    u, state, report = step.step(StepInputs(**inputs), StepState())
    u2, state2, finish = step.command(StepInputs(**inputs), StepState())
    np.testing.assert_array_equal(u, u2)
    assert (state.momentum_command is None) == (state2.momentum_command is None)
    if state.momentum_command is not None:
        np.testing.assert_array_equal(state.momentum_command, state2.momentum_command)
    first, again = finish(), finish()
    _same_report(report, first)
    _same_report(first, again)                    # finishing twice adds no note twice
    assert first.wheel_torques is u2


def test_speeds_beyond_the_representable_momentum_or_not_finite_are_refused():
    _, step = six()
    big = np.full(6, 1e100 / J * 2.0)
    with pytest.raises(ValueError, match='wheel_speeds imply wheel momenta above 1e\\+100'):
        step.command(StepInputs(torque_B=np.zeros(3), wheel_speeds=big, tach_age=0.0))
    for bad in (math.nan, math.inf):
        speeds = np.zeros(6)
        speeds[2] = bad
        with pytest.raises(ValueError, match='wheel_speeds must be 6 finite values'):
            step.command(StepInputs(torque_B=np.zeros(3), wheel_speeds=speeds, tach_age=0.0))
