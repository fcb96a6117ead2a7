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
The torque box over a whole control period, against a sub-stepped plant.

Truth: ``wheel_plant`` (Basilisk's limiting at every effector update, the speed integrated
exactly between updates, and the continuous power check), never the package's own
``applied_torque``. A torque in the box of ``torque_bounds`` must be delivered at every
update of the period, the wheel driven through zero included, and keep the wheel within
``max_speed``, ``max_momentum`` and (at every instant) the power limit.
"""

import math

import numpy as np
import pytest
from rw_allocator.control.step import AllocationStep, StepInputs, StepSettings
from rw_allocator.control.wheel_limits import (
    BOUND_MOMENTUM, BOUND_POWER, BOUND_SPEED, torque_bounds, WheelLimits)
from rw_allocator.geometry.wheel_array import WheelArray
from wheel_plant import hold, violations

ETA = 35.26438968
TAU = 0.2          # [N m]
H_MAX = 4.0        # [N m s]
J = 0.02           # [kg m^2]
#: the shipped real-wheel limits (config/six_wheel_real_wheels.yaml)
SHIPPED = {'power_limit': 15.0, 'max_speed': 190.0}


def one(**kw):
    return WheelLimits.of(1, max_torque=TAU, max_momentum=H_MAX, inertia=J, **kw)


@pytest.mark.parametrize('omega, dt', [
    (-0.5, 10.0),      # 0.1 Hz: +0.2 N m would end at 99.5 rad/s drawing 19.9 W
    (-0.5, 20.0),      # 0.05 Hz: +0.2 N m would end at 199.5 rad/s, beyond max_speed
    (0.5, 10.0),       # the mirror image
    (-3.0, 8.0),       # 0.125 Hz, a little further from zero
    (-150.0, 100.0),   # fast: the reversed speed, not the power, binds
])
def test_a_wheel_driven_through_zero_stays_within_its_limits(omega, dt):
    lim = one(**SHIPPED)
    b = torque_bounds(lim, np.array([omega]), dt)
    u = float(b.hi[0] if omega < 0 else b.lo[0])        # the side that slows it down
    got = hold(u, omega, dt, 1000, inertia=J, u_max=TAU, p_max=15.0, omega_max=190.0)
    assert got.delivered
    assert got.peak_power <= 15.0 * (1 + 1e-12)
    assert got.peak_speed <= 190.0 * (1 + 1e-12)
    assert math.copysign(1.0, got.speed) != math.copysign(1.0, omega)    # it did reverse
    # and the bound is the largest such torque: 1e-9 more breaks a limit at the end
    assert abs(u) < TAU
    more = u * (1 + 1e-9)
    end = omega + more * dt / J
    assert abs(more) * abs(end) > 15.0 or abs(end) > 190.0


@pytest.mark.parametrize('omega, dt, side_by', [
    (-0.5, 10.0, BOUND_POWER),      # the end power u (u dt / J - |Omega|) = P binds
    (-150.0, 100.0, BOUND_SPEED),   # the reversed speed reaches max_speed first
])
def test_the_reversal_names_its_limit(omega, dt, side_by):
    b = torque_bounds(one(**SHIPPED), np.array([omega]), dt)
    assert int(b.hi_by[0]) == side_by


def test_the_reversal_names_the_momentum_limit_when_it_is_tighter():
    lim = one(power_limit=0.0, max_speed=0.0)
    b = torque_bounds(lim, np.array([-10.0]), 30.0)
    assert int(b.hi_by[0]) == BOUND_MOMENTUM
    assert b.hi[0] == pytest.approx((H_MAX + J * 10.0) / 30.0, rel=1e-15)


#: (what, speeds, power limit, max speed, dt)
REGIMES = [
    ('slow loop, near zero', (-5.0, 5.0), 15.0, 190.0, (1.0, 10.0, 20.0)),
    ('fast loop, near zero', (-0.05, 0.05), 15.0, 190.0, (0.02, 0.1)),
    ('near max_speed', (170.0, 195.0), 15.0, 190.0, (0.02, 0.5)),
    ('power-bound everywhere', (-190.0, 190.0), 3.0, 190.0, (0.02, 1.0, 10.0)),
    ('no speed limit, momentum', (-200.0, 200.0), 15.0, 0.0, (0.02, 1.0, 10.0)),
]


@pytest.mark.parametrize('updates', [1, 10, 200])
@pytest.mark.parametrize('what, span, power, w_max, dts', REGIMES)
def test_every_torque_in_the_box_holds_over_the_period(what, span, power, w_max, dts,
                                                       updates):
    rng = np.random.default_rng(181 + updates)
    n = 6
    lim = WheelLimits.of(n, max_torque=TAU, max_momentum=H_MAX, inertia=J,
                         power_limit=power, max_speed=w_max)
    bad = 0
    for _ in range(40):
        dt = float(rng.choice(dts))
        speeds = rng.uniform(*span, n)
        b = torque_bounds(lim, speeds, dt)
        for u in (b.lo, b.hi, rng.uniform(b.lo, b.hi)):
            bad += int(violations(u, speeds, dt, updates, lim).sum())
    assert bad == 0, what


def test_a_denormal_power_limit_at_rest_is_safe():
    # 4 P dt / J underflows to 0 at Omega = 0: the box is closed, never a ZeroDivisionError
    lim = one(power_limit=5e-324)
    b = torque_bounds(lim, np.array([0.0]), 0.02)
    assert b.lo[0] == 0.0 == b.hi[0] and int(b.hi_by[0]) == BOUND_POWER
    # the step answers (zero torque on that wheel) instead of raising
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX, tau_max=TAU)
    lim6 = WheelLimits.of(6, max_torque=TAU, max_momentum=H_MAX, inertia=J,
                          power_limit=5e-324)
    step = AllocationStep(arr, J, None, StepSettings(), limits=lim6)
    u, _, _ = step.step(StepInputs(torque_B=np.array([0.01, 0.0, 0.0]),
                                   wheel_speeds=np.zeros(6), tach_age=0.0))
    assert np.all(u == 0.0)


def test_the_step_holds_over_a_ten_second_period_on_random_commands():
    # the node at control_rate_hz 0.1 with the shipped limits: every command, its
    # feedback included, within the limits over the whole period
    arr = WheelArray.symmetric(6, ETA, h_max=H_MAX, tau_max=TAU)
    lim = WheelLimits.of(6, max_torque=TAU, max_momentum=H_MAX, inertia=J, **SHIPPED)
    step = AllocationStep(arr, J, None, StepSettings(), limits=lim)
    rng = np.random.default_rng(1810)
    bad = 0
    for _ in range(300):
        speeds = rng.uniform(-3.0, 3.0, 6)
        torque_B = rng.normal(size=3) * rng.uniform(0.01, 0.4)
        u, _, _ = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0,
                                       dt=10.0))
        bad += int(violations(u, speeds, 10.0, 10, lim).any())
    assert bad == 0


@pytest.mark.parametrize('below', [0, 1, 4, 20])     # ulps of max_speed below it
def test_a_speed_within_rounding_of_max_speed_has_no_outward_room(below):
    # a speed predicted from a reading and the torques since it sat 1 ulp below 190 rad/s,
    # where the wheel was at 190: an outward 8.9e-15 N m was allowed, and zeroed by the
    # wheel's own limiting
    w = 190.0
    for _ in range(below):
        w = math.nextafter(w, 0.0)
    b = torque_bounds(one(max_speed=190.0), np.array([w]), 0.1)
    assert b.hi[0] == 0.0 and b.lo[0] < 0.0
    room = torque_bounds(one(max_speed=190.0), np.array([189.999]), 0.1)
    assert room.hi[0] == pytest.approx(J * 0.001 / 0.1, rel=1e-6)     # real room is kept
