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
The wheel model: Basilisk's motor-torque limiting and friction, the per-tick torque bounds.

Truth: Basilisk's ReactionWheelStateEffector equations written out here again, one wheel at
a time in scalar Python as the C++ has them (ConfigureRWRequests, updateContributions,
computeDerivatives), and scipy's solve_ivp for the single-wheel dynamics; never the vectorized
code under test.
"""

import math

import numpy as np
import pytest
from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.wheel_limits import (
    applied_torque, BOUND_MOMENTUM, BOUND_NAMES, BOUND_POWER, BOUND_SPEED, BOUND_TORQUE,
    torque_bounds, WheelLimits)
from rw_allocator.geometry.wheel_array import WheelArray
from rw_allocator.sim.dynamics import Plant
from scipy.integrate import solve_ivp

J = 0.02


# ---------------------------------------------------------------------- Basilisk, scalar
def bsk_configure(u, omega, u_max, u_min, p_max, omega_max):
    """ReactionWheelStateEffector::ConfigureRWRequests for one wheel."""
    if u_max > 0:
        if u > u_max:
            u = u_max
        elif u < -u_max:
            u = -u_max
    if abs(u) < u_min:
        u = 0.0
    if p_max > 0:
        if abs(u * omega) >= p_max:
            u = math.copysign(p_max / omega, u)
    if abs(omega) >= omega_max and omega_max > 0.0 and omega * u >= 0.0:
        u = 0.0
    return u


def bsk_friction(omega, omega_before, flag, f_c, f_s, beta, c_v, w_lc):
    """ReactionWheelStateEffector::updateContributions friction for one wheel: (torque, flag)."""
    omega, omega_before = float(omega), float(omega_before)
    if abs(omega) < 0.10 * w_lc and beta > 0:
        flag = 1
    sign_w = (omega > 0) - (omega < 0)
    dw = omega - omega_before
    sign_dw = (dw > 0) - (dw < 0)
    flag = 1 if (flag == 1 and abs(sign_w - sign_dw) < 2 and beta > 0) else 0
    if flag == 1:
        def strib(w):
            return (math.sqrt(2.0 * math.e) * (f_s - f_c) * math.exp(-(w / beta) ** 2 / 2.0)
                    * w / (beta * math.sqrt(2.0)) + f_c * math.tanh(w * 10.0 / beta) + c_v * w)
        force, force_lc = strib(omega), strib(w_lc)
    else:
        force = sign_w * f_c + c_v * omega
        force_lc = f_c + c_v * w_lc
    if abs(omega) < w_lc:
        force = force_lc / w_lc * omega
    return -force, flag


def limits1(**kw):
    base = {'max_torque': 0.2, 'max_momentum': 4.0, 'inertia': J}
    base.update(kw)
    return WheelLimits.of(1, **base)


# ---------------------------------------------------------------------- applied torque
@pytest.mark.parametrize('u, omega, kw, expect', [
    (0.3, 10.0, {}, 0.2),                                   # torque clip at u_max
    (-0.3, 10.0, {}, -0.2),                                 # torque clip, negative
    (0.004, 10.0, {'min_torque': 0.005}, 0.0),              # inside the deadband
    (0.005, 10.0, {'min_torque': 0.005}, 0.005),            # at the deadband edge: kept
    (0.2, 100.0, {'power_limit': 10.0}, 0.1),               # power: P / |Omega|
    (-0.2, 100.0, {'power_limit': 10.0}, -0.1),             # power, braking side
    (0.2, -100.0, {'power_limit': 10.0}, 0.1),              # power, negative speed: sign of u
    (0.05, 100.0, {'power_limit': 10.0}, 0.05),             # below the power limit
    (0.2, 0.0, {'power_limit': 10.0}, 0.2),                 # power at rest: no limit
    (0.1, 150.0, {'max_speed': 150.0}, 0.0),                # at max_speed, outward: 0
    (-0.1, 150.0, {'max_speed': 150.0}, -0.1),              # at max_speed, inward: kept
    (-0.1, -151.0, {'max_speed': 150.0}, 0.0),              # beyond, negative, outward
    (0.1, 149.0, {'max_speed': 150.0}, 0.1),                # below max_speed
    (0.3, 200.0, {'power_limit': 30.0, 'max_speed': 190.0}, 0.0),   # clip, power, then speed
])
def test_applied_torque_single_wheel_cases(u, omega, kw, expect):
    lim = limits1(**kw)
    got = applied_torque(np.array([u]), np.array([omega]), lim)[0]
    truth = bsk_configure(u, omega, 0.2, kw.get('min_torque', 0.0), kw.get('power_limit', 0.0),
                          kw.get('max_speed', 0.0))
    assert got == truth == pytest.approx(expect, rel=1e-15, abs=0.0)


def test_applied_torque_matches_basilisk_on_random_wheels():
    rng = np.random.default_rng(11)
    n = 2000
    lim = WheelLimits.of(
        n, max_torque=rng.uniform(0.05, 0.5, n), max_momentum=rng.uniform(1, 10, n),
        inertia=rng.uniform(0.01, 0.1, n),
        min_torque=np.where(rng.random(n) < 0.5, rng.uniform(0, 0.02, n), 0.0),
        power_limit=np.where(rng.random(n) < 0.7, rng.uniform(1, 40, n), 0.0),
        max_speed=np.where(rng.random(n) < 0.7, rng.uniform(50, 300, n), 0.0))
    u = rng.uniform(-0.6, 0.6, n)
    speeds = rng.uniform(-320, 320, n)
    speeds[::7] = lim.max_speed[::7] * np.sign(speeds[::7])       # exactly at the limit
    got = applied_torque(u, speeds, lim)
    truth = [bsk_configure(u[k], speeds[k], lim.max_torque[k], lim.min_torque[k],
                           lim.power_limit[k], lim.max_speed[k]) for k in range(n)]
    np.testing.assert_array_equal(got, truth)
    assert np.sum(got == 0.0) > 100 and np.sum(np.abs(got) < np.abs(u)) > 500   # limits bit


# ---------------------------------------------------------------------- bounds
@pytest.mark.parametrize('omega, kw, lo, hi, lo_by, hi_by', [
    # at rest, no dynamic limit: +-max_torque
    (0.0, {}, -0.2, 0.2, BOUND_TORQUE, BOUND_TORQUE),
    # power 10 W at 100 rad/s: braking P/|Omega| = 0.1; speeding up u (100 + 5 u) = 10
    (100.0, {'power_limit': 10.0}, -0.1, 2 * 10.0 / (100 + math.sqrt(1e4 + 200.0)),
     BOUND_POWER, BOUND_POWER),
    # at max_speed: only braking
    (150.0, {'max_speed': 150.0}, -0.2, 0.0, BOUND_TORQUE, BOUND_SPEED),
    # 0.5 rad/s below max_speed: J * 0.5 / 0.1 = 0.1 N m outward (negative speed: lower side)
    (-149.5, {'max_speed': 150.0}, -0.1, 0.2, BOUND_SPEED, BOUND_TORQUE),
    # momentum: (4 - 0.02 * 199) / 0.1 = 0.2 exactly ties max_torque: the torque is named
    (199.0, {}, -0.2, 0.2, BOUND_TORQUE, BOUND_TORQUE),
    # momentum: (4 - 0.02 * 199.5) / 0.1 = 0.1
    (199.5, {}, -0.2, 0.1, BOUND_TORQUE, BOUND_MOMENTUM),
    # max_speed beyond the momentum limit's speed: the momentum is the tighter cap
    (199.5, {'max_speed': 250.0}, -0.2, 0.1, BOUND_TORQUE, BOUND_MOMENTUM),
])
def test_torque_bounds_single_wheel_cases(omega, kw, lo, hi, lo_by, hi_by):
    b = torque_bounds(limits1(**kw), np.array([omega]), 0.1)
    assert b.lo[0] == pytest.approx(lo, rel=1e-12, abs=1e-15)
    assert b.hi[0] == pytest.approx(hi, rel=1e-12, abs=1e-15)
    assert (BOUND_NAMES[b.lo_by[0]], BOUND_NAMES[b.hi_by[0]]) == (BOUND_NAMES[lo_by],
                                                                  BOUND_NAMES[hi_by])
    assert b.measured and b.static == (lo_by == hi_by == BOUND_TORQUE)
    assert not b.lo.flags.writeable and not b.hi.flags.writeable


def test_static_bounds_without_speeds():
    lim = limits1(power_limit=5.0, max_speed=100.0)
    b = torque_bounds(lim, None, 0.1)
    assert (b.lo[0], b.hi[0], b.measured, b.static) == (-0.2, 0.2, False, True)
    assert b.lo_by[0] == b.hi_by[0] == BOUND_TORQUE


@pytest.mark.parametrize('regime', [
    'near_max_speed',   # speeds within a few rad/s of max_speed, both signs
    'power',            # power-limited at high speed
    'momentum',         # one-sided at the momentum limit
    'mixed',            # anything, deadband on
])
def test_every_torque_in_the_box_is_delivered_unchanged(regime):
    rng = np.random.default_rng({'near_max_speed': 1, 'power': 2, 'momentum': 3,
                                 'mixed': 4}[regime])
    n, dt = 6, 0.1
    lim = WheelLimits.of(n, max_torque=rng.uniform(0.1, 0.3, n), max_momentum=4.0,
                         inertia=J, power_limit=rng.uniform(5, 20, n) if regime != 'momentum'
                         else 0.0, max_speed=180.0 if regime != 'momentum' else 0.0,
                         min_torque=0.004 if regime == 'mixed' else 0.0)
    seen = set()
    for _ in range(300):
        sign = rng.choice([-1.0, 1.0], n)
        if regime == 'near_max_speed':
            speeds = sign * (180.0 - rng.uniform(-1.0, 3.0, n))
        elif regime == 'power':
            speeds = sign * rng.uniform(60.0, 175.0, n)
        elif regime == 'momentum':
            speeds = sign * (200.0 - rng.uniform(-0.5, 1.5, n))
        else:
            speeds = rng.uniform(-200.0, 200.0, n)
        b = torque_bounds(lim, speeds, dt)
        assert np.all(b.lo <= 0.0) and np.all(b.hi >= 0.0)
        corners = [b.lo, b.hi, np.zeros(n)]
        for u in corners + [rng.uniform(b.lo, b.hi) for _ in range(5)]:
            if regime == 'mixed':
                u = np.where(np.abs(u) < lim.min_torque, 0.0, u)    # the step's deadband rule
            got = applied_torque(u, speeds, lim)
            np.testing.assert_allclose(got, u, rtol=1e-14, atol=0.0)
            out = u * np.sign(speeds) > 0.0
            end = np.abs(speeds) + np.abs(u) * dt / J          # speed at the end of dt
            assert np.all(end[out] <= 180.0 * (1 + 1e-12) if regime != 'momentum'
                          else J * end[out] <= 4.0 * (1 + 1e-12))
            if regime in ('power', 'near_max_speed'):
                # the held torque's power stays within the limit for the whole period
                peak = np.where(out, end, np.abs(speeds)) * np.abs(u)
                assert np.all(peak <= lim.power_limit * (1 + 1e-12))
        seen.update(np.where(speeds > 0, b.hi_by, b.lo_by).tolist())     # the outward side
    # the regime's limit did bind
    assert {'near_max_speed': BOUND_SPEED, 'power': BOUND_POWER, 'momentum': BOUND_MOMENTUM,
            'mixed': BOUND_TORQUE}[regime] in seen


@pytest.mark.parametrize('kw, match', [
    # every reason at once: negative torque, deadband above the torque, wrong count
    ({'max_torque': -1.0, 'min_torque': 0.3, 'power_limit': [1.0, 2.0]},
     r'max_torque must be finite and > 0 .*power_limit must have 1 or 3 values'),
    # deadband at or above max_torque: the wheel could never be commanded
    ({'min_torque': 0.2}, r'min_torque must be below max_torque .*wheel\(s\) \[0, 1, 2\]'),
    # negative speed limit
    ({'max_speed': -5.0}, r'max_speed must be finite and >= 0 \[rad/s\]'),
])
def test_wheel_limits_validation(kw, match):
    base = {'max_torque': 0.2, 'max_momentum': 4.0, 'inertia': J}
    base.update(kw)
    with pytest.raises(ValueError, match=match):
        WheelLimits.of(3, **base)


def test_subsets_keep_the_order():
    lim = WheelLimits.of(3, max_torque=[0.1, 0.2, 0.3], max_momentum=4.0, inertia=J,
                         max_speed=[10.0, 20.0, 30.0])
    sub = lim.subset([2, 0])
    assert sub.max_torque.tolist() == [0.3, 0.1] and sub.max_speed.tolist() == [30.0, 10.0]
    b = torque_bounds(sub, np.array([29.9, 0.0]), 0.1)
    assert b.hi[0] == pytest.approx(J * 0.1 / 0.1, rel=1e-9)        # its own speed room
    fr = FrictionModel.of(3, coulomb=[1e-3, 2e-3, 3e-3]).subset([1])
    assert fr.coulomb.tolist() == [2e-3] and fr.n == 1
    with pytest.raises(ValueError, match='invalid friction model: viscous must be finite'):
        FrictionModel.of(2, viscous=-1.0)


# ---------------------------------------------------------------------- friction
FRICTION_CASES = [
    # (fCoulomb, fStatic, betaStatic, cViscous, omegaLimitCycle)
    (1e-3, 0.0, 0.0, 5e-6, 1e-4),     # Coulomb + viscous, Basilisk's limit-cycle speed
    (1e-3, 0.0, 0.0, 0.0, 0.05),      # Coulomb only, a wide linear ramp through zero
    (2e-3, 4e-3, 2.0, 2e-5, 0.05),    # Stribeck peak 4 mN m at 2 rad/s, viscous
    (0.0, 0.0, 0.0, 1e-4, 1e-4),      # viscous only
]


@pytest.mark.parametrize('f_c, f_s, beta, c_v, w_lc', FRICTION_CASES)
def test_friction_follows_basilisk_along_a_speed_history(f_c, f_s, beta, c_v, w_lc):
    # a wheel spun up from rest, slowed through zero and spun up the other way, with the
    # Stribeck flag carried from one update to the next as Basilisk does
    fr = FrictionModel.of(1, coulomb=f_c, static=f_s, stribeck_speed=beta, viscous=c_v,
                          limit_cycle_speed=w_lc)
    history = np.concatenate([np.linspace(0.0, 8.0, 60), np.linspace(8.0, -6.0, 90),
                              np.linspace(-6.0, -6.5, 5)])
    flag_t, flag = 0, np.zeros(1, dtype=bool)
    before = history[0]
    branches = set()
    for w in history:
        truth, flag_t = bsk_friction(w, before, flag_t, f_c, f_s, beta, c_v, w_lc)
        flag = fr.next_stribeck(flag, np.array([w]), np.array([before]))
        assert bool(flag[0]) == bool(flag_t)
        got = fr.torque(np.array([w]), flag)[0]
        assert got == pytest.approx(truth, rel=1e-13, abs=1e-18)
        branches.add(flag_t)
        before = w
    if beta > 0:
        assert branches == {0, 1}          # Stribeck while speeding up, plain once slowing


def test_stribeck_peak_is_the_static_friction():
    f_c, f_s, beta = 2e-3, 4e-3, 2.0
    fr = FrictionModel.of(1, coulomb=f_c, static=f_s, stribeck_speed=beta)
    w = np.linspace(0.01, 10.0, 20001)
    f = np.array([-fr.torque(np.array([x]))[0] for x in w[::50]])
    k = int(np.argmax(f))
    assert w[::50][k] == pytest.approx(beta, rel=0.05)
    # at W = beta: (fS - fC) exactly from the Stribeck term, + fC tanh(10)
    at = -fr.torque(np.array([beta]))[0]
    assert at == pytest.approx(f_s - f_c + f_c * math.tanh(10.0), rel=1e-14)
    assert -fr.torque(np.array([200.0]))[0] == pytest.approx(f_c, rel=1e-12)
    assert fr.active and not FrictionModel.of(3).active


# ---------------------------------------------------------------------- plant vs Basilisk ODE
@pytest.mark.parametrize('case', [
    'power',      # spun up under a 4 W power limit
    'speed',      # driven into a 60 rad/s speed limit
    'deadband',   # a command inside the deadband does nothing but friction
    'stribeck',   # spun up from rest through the Stribeck peak, then coasting down
])
def test_single_wheel_plant_matches_basilisk_equations(case):
    # one wheel along body x; Basilisk: Js dOmega/dt = u_current + frictionTorque - Js
    # gs . domega_BN/dt with I_x domega_x/dt = -(u_current + frictionTorque) (the hub)
    I_x, dt, steps = 3.0, 0.05, 400
    kw = {'power': {'power_limit': 4.0}, 'speed': {'max_speed': 60.0},
          'deadband': {'min_torque': 0.01}, 'stribeck': {}}[case]
    f_kw = ({'coulomb': 2e-3, 'static': 5e-3, 'stribeck_speed': 1.5, 'viscous': 1e-5,
             'limit_cycle_speed': 0.05} if case == 'stribeck'
            else {'coulomb': 1e-3, 'viscous': 5e-6, 'limit_cycle_speed': 0.05})
    u_cmd = {'power': 0.2, 'speed': 0.2, 'deadband': 0.008, 'stribeck': 0.05}[case]
    arr = WheelArray(np.eye(3), h_max=100.0, tau_max=0.2)
    lim = WheelLimits.of(3, max_torque=0.2, max_momentum=100.0, inertia=J,
                         **{k: [v, 0.0, 0.0] for k, v in kw.items()})
    fr = FrictionModel.of(3, **{k: ([v, 1.0, 1.0] if k == 'limit_cycle_speed' else [v, 0, 0])
                                for k, v in f_kw.items()})
    plant = Plant(arr, J, np.diag([I_x, 5.0, 6.0]), limits=lim, friction=fr)
    x = plant.pack(np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.array([0.0, 0.0, 0.0]))
    # start beyond the linear ramp through zero (Stribeck: at rest, where its flag is set): a
    # kink inside an RK4 step is the integrator's error, not the model's
    omega0 = {'power': 2.0, 'speed': 2.0, 'deadband': 5.0, 'stribeck': 1e-3}[case]
    x = plant.pack(x[0:4], np.zeros(3), np.array([J * omega0, 0.0, 0.0]))
    flags = np.zeros(3, dtype=bool)
    before = plant.relative_speeds(x[4:7], x[7:10])
    w_truth, flag_t, before_t = omega0, 0, omega0
    sim, truth = [], []
    for k in range(steps):
        u = np.array([u_cmd if (case != 'stribeck' or k < 200) else 0.0, 0.0, 0.0])
        speeds = plant.relative_speeds(x[4:7], x[7:10])
        flags = fr.next_stribeck(flags, speeds, before)
        before = speeds
        ua = plant.applied_torque(u, speeds)
        x = plant.rk4(x, dt, ua, np.zeros(3), flags)
        sim.append(plant.relative_speeds(x[4:7], x[7:10])[0])
        # truth: Basilisk's command update, then its ODE at tight tolerance with u held
        u_t = bsk_configure(u[0], w_truth, 0.2, kw.get('min_torque', 0.0),
                            kw.get('power_limit', 0.0), kw.get('max_speed', 0.0))
        _, flag_t = bsk_friction(w_truth, before_t, flag_t, *[f_kw.get(n, 0.0) for n in (
            'coulomb', 'static', 'stribeck_speed', 'viscous')], f_kw['limit_cycle_speed'])
        before_t = w_truth

        def rhs(_, y, u_t=u_t, flag_t=flag_t, b=before_t):
            f, _ = bsk_friction(y[0], y[0], flag_t, *[f_kw.get(n, 0.0) for n in (
                'coulomb', 'static', 'stribeck_speed', 'viscous')], f_kw['limit_cycle_speed'])
            tq = u_t + f
            return [tq / J + tq / I_x]

        sol = solve_ivp(rhs, (0.0, dt), [w_truth], rtol=1e-12, atol=1e-12, method='DOP853')
        w_truth = float(sol.y[0, -1])
        truth.append(w_truth)
    sim, truth = np.array(sim), np.array(truth)
    # to 1e-6 of the speed range: the RK4 step that crosses the kink of the friction's linear
    # ramp at omegaLimitCycle (Stribeck case, from rest) is 3e-7 of it, the rest ~1e-15
    np.testing.assert_allclose(sim, truth, rtol=1e-6, atol=1e-6 * np.max(np.abs(truth)))
    if case == 'power':
        # u Omega = P once limited: the speed grows like sqrt(2 P t / J_eff)
        assert np.max(sim) > 4.0 / 0.2 * 2
    if case == 'speed':
        assert np.max(sim) <= 60.0 + 0.2 * dt * (1 / J + 1 / I_x) and sim[-1] >= 59.0
    if case == 'deadband':
        assert np.all(np.diff(sim) < 0.0)                 # friction only: coasting down
    if case == 'stribeck':
        assert np.max(sim) > 10.0 and np.all(np.diff(sim[200:]) < 0.0)   # then coasting down
        assert not flags[0]                # decelerating: Basilisk left the Stribeck branch
