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
Property tests of the wheel health monitor (hypothesis): glitches never fail a wheel, losses do.

Traces: one wheel (J 0.02 kg m^2, max_torque 0.2 N m, the node's defaults; modelled Coulomb
and viscous friction, the true friction 0.5 to 1.5 times it), at a tachometer rate of 2 to
100 Hz, from a speed of -180 to 180 rad/s, coasting or driven by a constant or slowly turning
torque up to max_torque, for 9 s, exact readings except the corruption; default monitor
settings (persistence 1 s), or a random persistence and loss threshold.

Properties:

* any single reading replaced by any value (0, a spike of any size and sign, a value a
  little off) never fails the wheel;
* any burst of readings spanning less than ``persistence`` (the tachometer reading 0, a
  constant, its last reading stuck, or a fixed offset) never fails the wheel;
* a total loss of a torque of at least half max_torque, held, is detected within
  ``persistence`` plus two tachometer periods of the loss;
* a wheel that seizes (its speed 0 from one reading on) is detected within
  ``persistence`` plus two periods when it was spinning faster than the outlier bound over
  ``persistence`` (``(2 max_torque persistence + delta) / J``, 20.25 rad/s; a slower one is
  caught on its residual, later).

``make test`` (profile ci) runs a fixed sample; ``make fuzz`` (FUZZ) runs 20 times more.
"""

import math

from conftest import FUZZ
from hypothesis import given, settings, strategies as st
import numpy as np
import pytest
from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.health import HealthMonitor, HealthSettings
from rw_allocator.control.wheel_limits import WheelLimits

pytestmark = pytest.mark.fuzzable

EXAMPLES = 1000 if FUZZ else 50
J, TAU_MAX = 0.02, 0.2
COULOMB, VISCOUS = 1e-3, 5e-6
DURATION = 9.0          #: [s]
T_EVENT = 4.0           #: glitch or failure time [s]


def monitor(**settings):
    limits = WheelLimits.of(1, max_torque=TAU_MAX, max_momentum=8.0, inertia=J)
    return HealthMonitor(HealthSettings(mode='report', **settings), limits,
                         FrictionModel.of(1, coulomb=COULOMB, viscous=VISCOUS))


@st.composite
def traces(draw):
    """Draw a healthy wheel's trace: rate, speeds, the torque held before each reading."""
    hz = draw(st.sampled_from([2.0, 5.0, 10.0, 20.0, 50.0, 100.0]))
    omega = draw(st.floats(-180.0, 180.0))
    scale = draw(st.floats(0.5, 1.5))
    kind = draw(st.sampled_from(['coast', 'constant', 'turning']))
    amp = draw(st.floats(-TAU_MAX, TAU_MAX))
    freq = draw(st.floats(0.01, 0.3))
    n = int(round(DURATION * hz)) + 1
    speeds, torques = np.empty(n), np.zeros(n)
    h = 1.0 / hz / 8
    for k in range(n):
        speeds[k] = omega
        t = k / hz
        u = 0.0 if kind == 'coast' else (
            amp if kind == 'constant' else amp * math.cos(2.0 * math.pi * freq * t))
        u = float(np.clip(u - 0.001 * omega, -TAU_MAX, TAU_MAX))   # a slow speed hold
        for _ in range(8):
            omega += (u - scale * (COULOMB * np.sign(omega) + VISCOUS * omega)) * h / J
        if k + 1 < n:
            torques[k + 1] = u
    return hz, speeds, torques


def fly(mon, hz, readings, torques):
    """Feed every reading; return the times the wheel turned failed."""
    on = np.ones(1, dtype=bool)
    state, events = mon.initial(), []
    for k in range(readings.shape[0]):
        state, v = mon.update(state, k / hz, readings[k:k + 1], torques[k:k + 1], on)
        events += [k / hz for _ in v.newly_failed]
    return events


values = st.one_of(st.just(0.0), st.floats(-1e6, 1e6), st.floats(-5.0, 5.0),
                   st.sampled_from([300.0, -300.0, 1e12, -1e12]))


@settings(max_examples=EXAMPLES)
@given(trace=traces(), value=values, offset=st.booleans(), when=st.floats(0.0, DURATION))
def test_no_single_reading_fails_a_healthy_wheel(trace, value, offset, when):
    hz, speeds, torques = trace
    readings = speeds.copy()
    k = min(int(when * hz), readings.shape[0] - 1)
    readings[k] = readings[k] + value if offset else value
    assert fly(monitor(), hz, readings, torques) == []


@settings(max_examples=EXAMPLES)
@given(trace=traces(), kind=st.sampled_from(['zero', 'constant', 'stuck', 'offset']),
       value=st.floats(-400.0, 400.0), length=st.floats(0.0, 1.0),
       persistence=st.sampled_from([None, 0.5, 1.0, 2.0]))
def test_no_burst_shorter_than_persistence_fails_a_healthy_wheel(trace, kind, value, length,
                                                                 persistence):
    hz, speeds, torques = trace
    p = 1.0 if persistence is None else persistence
    longest = int(math.ceil(p * hz)) - 1          # readings spanning less than persistence
    count = max(1, int(round(length * longest)))
    readings = speeds.copy()
    k0 = int(T_EVENT * hz)
    burst = slice(k0, k0 + count)
    if kind == 'zero':
        readings[burst] = 0.0
    elif kind == 'constant':
        readings[burst] = value
    elif kind == 'stuck':
        readings[burst] = readings[k0 - 1]
    else:
        readings[burst] += value
    mon = monitor() if persistence is None else monitor(persistence=p)
    assert fly(mon, hz, readings, torques) == []


@settings(max_examples=EXAMPLES)
@given(hz=st.sampled_from([5.0, 10.0, 20.0, 50.0, 100.0]), omega=st.floats(-150.0, 150.0),
       u=st.one_of(st.floats(0.5 * TAU_MAX, TAU_MAX), st.floats(-TAU_MAX, -0.5 * TAU_MAX)),
       persistence=st.sampled_from([0.5, 1.0, 2.0]), threshold=st.sampled_from([0.2, 0.3, 0.4]))
def test_a_total_torque_loss_is_detected_within_persistence_and_two_periods(
        hz, omega, u, persistence, threshold):
    n = int(round((T_EVENT + persistence + 1.0) * hz))
    speeds, torques = np.empty(n), np.full(n, u)
    torques[0] = 0.0
    h = 1.0 / hz / 8
    k_fail = int(T_EVENT * hz)                    # lost after the reading at T_EVENT
    for k in range(n):
        speeds[k] = omega
        delivered = u if k < k_fail else 0.0
        for _ in range(8):
            omega += (delivered - (COULOMB * np.sign(omega) + VISCOUS * omega)) * h / J
    events = fly(monitor(persistence=persistence, loss_threshold=threshold), hz, speeds,
                 torques)
    t_fail = k_fail / hz
    assert len(events) == 1
    assert t_fail + persistence - 1e-9 <= events[0] <= t_fail + persistence + 2.0 / hz + 1e-9


@settings(max_examples=EXAMPLES)
@given(hz=st.sampled_from([5.0, 10.0, 20.0, 50.0, 100.0]), omega=st.floats(25.0, 180.0),
       sign=st.sampled_from([-1.0, 1.0]))
def test_a_seized_wheel_is_detected_within_persistence_and_two_periods(hz, omega, sign):
    n = int(round((T_EVENT + 3.0) * hz))
    k_fail = int(T_EVENT * hz)
    speeds, omega = np.empty(n), sign * omega
    for k in range(n):                             # coasting until it seizes: no command
        speeds[k] = omega if k <= k_fail else 0.0
        omega -= (COULOMB * np.sign(omega) + VISCOUS * omega) / hz / J
    events = fly(monitor(), hz, speeds, np.zeros(n))
    assert len(events) == 1
    assert k_fail / hz + 1.0 - 1e-9 <= events[0] <= k_fail / hz + 1.0 + 2.0 / hz + 1e-9
