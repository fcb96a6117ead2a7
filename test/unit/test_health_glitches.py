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
The health monitor against bad tachometer samples: a glitch is an outlier, not evidence.

Healthy wheels, every reading exact but the glitches; default settings (loss_threshold 0.3,
persistence 1 s, filter_time 0.5 s). The runtime cases run the whole rule in process
(:class:`AllocatorRuntime`, ``health.mode`` disable: a failure would be a ParameterRequest that
disables the wheel and the node would keep it in its state file). The real failures next to
them (a wheel that seizes, one that loses its torque) must still be caught within
``persistence`` and two readings.
"""

from types import SimpleNamespace

import numpy as np
import pytest
from rw_allocator.config.config import config_from_parameters
from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.health import (HEALTH_FAILED, HEALTH_OK, HEALTH_SUSPECT,
                                         HealthMonitor, HealthSettings)
from rw_allocator.control.wheel_limits import applied_torque, WheelLimits
from rw_allocator.runtime.allocator_runtime import (AllocatorRuntime, CommandOutput, NS,
                                                    ParameterRequest, StatusOutput)
from rw_allocator.runtime.status import STATUS_INDEX

T0 = 1_700_000_000 * NS
NAMES = ('rw1', 'rw2', 'rw3', 'rw4', 'rw5', 'rw6')
COAST = np.array([150.0, -120.0, 90.0, -60.0, 30.0, 170.0])   #: healthy coasting [rad/s]


def stamp(t_ns):
    return SimpleNamespace(sec=t_ns // NS, nanosec=t_ns % NS)


def speeds_msg(values, t_ns):
    return SimpleNamespace(header=stamp_header(t_ns), name=list(NAMES),
                           velocity=[float(v) for v in values])


def stamp_header(t_ns):
    return SimpleNamespace(stamp=stamp(t_ns))


def torque_msg(t_ns):
    return SimpleNamespace(header=stamp_header(t_ns), vector=SimpleNamespace(x=0.0, y=0.0,
                                                                             z=0.0))


def coast(hz, seconds, glitches, gain=0.0, **params):
    """
    Fly six healthy wheels through the runtime in ``health.mode`` disable.

    Each tick: a zero torque command, whose answer the wheels take until the next tick
    (without null-space feedback, ``gain`` 0, they coast: zero wheel torques), then the
    tachometer, exact except the ``glitches`` ({tick: {wheel: reading}}).

    :return: (the runtime, every output, the time of the last tick [ns])
    """
    rt = AllocatorRuntime(config_from_parameters(
        {'health.mode': 'disable', 'null_space.gain': gain, **params}), T0)
    step, out, t, omega = int(round(NS / hz)), [], T0, COAST.copy()
    for k in range(int(round(seconds * hz))):
        t = T0 + (k + 1) * step
        answer = rt.handle_torque(t, torque_msg(t))
        out += answer
        (cmd,) = outputs_of(answer, CommandOutput)
        omega = omega + applied_torque(cmd.torques, omega, rt.config.wheel_limits) / (
            rt.config.inertia * hz)
        reading = omega.copy()
        for wheel, value in glitches.get(k, {}).items():
            reading[wheel] = value
        out += rt.handle_joint_state(t, speeds_msg(reading, t))
    return rt, out, t


def outputs_of(out, kind):
    return [o for o in out if isinstance(o, kind)]


def assert_all_healthy(rt, out):
    assert not outputs_of(out, ParameterRequest)           # nothing disabled, nothing persisted
    assert rt.config.enabled.all()
    assert rt.snapshot.health.status.tolist() == [HEALTH_OK] * 6


def test_a_single_zero_reading_at_10_hz_fails_no_wheel():
    # rw1 at 150 rad/s reads 0 once: it failed 0.9 s later and was disabled
    rt, out, t = coast(10.0, 5.0, {20: {0: 0.0}})
    assert_all_healthy(rt, out)
    assert rt.snapshot.health.outliers.tolist() == [1, 0, 0, 0, 0, 0]
    kv = rt.diagnostics_at(t).key_values
    assert kv['health_outliers'] == '1'
    assert kv['health.rw1'].startswith('ok (') and kv['health.rw1'].endswith(', outliers 1)')
    (last, *_) = outputs_of(out, StatusOutput)[-1:]
    assert last.values[STATUS_INDEX['health_outliers']] == 1.0
    before, _ = rt.reset_counters(t + 1)
    assert before['health_outliers'] == 1
    assert rt.diagnostics_at(t + 2).key_values['health_outliers'] == '0'


@pytest.mark.parametrize('spike', [300.0, -300.0])
def test_a_single_spike_at_50_hz_fails_no_wheel(spike):
    rt, out, _ = coast(50.0, 4.0, {100: {5: COAST[5] + spike}})
    assert_all_healthy(rt, out)
    assert rt.snapshot.health.outliers.tolist() == [0, 0, 0, 0, 0, 1]


def test_a_spike_beyond_speed_plausibility_is_rejected_before_the_monitor_sees_it():
    # 1e6 rad/s is beyond speed_plausibility x max_speed: the reading is refused at the
    # input (rejected.implausible), so the monitor has no outlier to count
    rt, out, t = coast(50.0, 4.0, {100: {5: COAST[5] + 1e6}})
    assert_all_healthy(rt, out)
    assert rt.snapshot.health.outliers.tolist() == [0] * 6
    assert rt.diagnostics_at(t).key_values['rejected.implausible'] == '1'


@pytest.mark.parametrize('gain', [0.0, 0.5])
def test_five_isolated_glitches_disable_no_wheel(gain):
    # one glitch on each of five wheels, 2 s apart: it left 3 healthy wheels disabled and 2
    # more latched failed (the other wheels could not lose a body axis); coasting, and with
    # the null-space feedback driving the wheels
    glitches = {20: {0: 0.0}, 40: {1: 0.0}, 60: {2: 400.0}, 80: {3: -250.0}, 100: {4: 0.0}}
    rt, out, _ = coast(10.0, 12.0, glitches, gain=gain)
    assert_all_healthy(rt, out)
    assert rt.snapshot.health.outliers.tolist() == [1, 1, 1, 1, 1, 0]


def test_a_burst_shorter_than_persistence_fails_no_wheel():
    # nine readings (0.9 s at 10 Hz) of 0 rad/s in a row: suspect at most, never failed
    rt, out, _ = coast(10.0, 5.0, {k: {0: 0.0} for k in range(20, 29)})
    assert_all_healthy(rt, out)
    assert rt.snapshot.health.outliers.tolist() == [9, 0, 0, 0, 0, 0]


def test_a_wheel_that_reads_zero_for_persistence_fails():
    # the same wheel seized (or its tachometer lost it): readings beyond its physics for 1 s
    rt, out, _ = coast(10.0, 5.0, {k: {0: 0.0} for k in range(20, 50)})
    (req,) = outputs_of(out, ParameterRequest)
    assert dict(req.changes) == {'enabled': [False, True, True, True, True, True]}
    # the last accepted reading was at tick 19 (t = 2.0 s); failed at 3.0 s, tick 29
    assert req.t_ns == T0 + 30 * NS // 10


# ------------------------------------------------------------------ the monitor alone
J, TAU_MAX = 0.02, 0.2


def monitor(n=1, **settings):
    limits = WheelLimits.of(n, max_torque=TAU_MAX, max_momentum=4.0, inertia=J)
    return HealthMonitor(HealthSettings(mode='report', **settings), limits,
                         FrictionModel.of(n, coulomb=1e-3, viscous=5e-6))


def coasting(mon, seconds, omega=100.0, hz=10.0):
    """Feed the monitor a wheel coasting on its modelled friction; return (state, t, speed)."""
    on = np.ones(1, dtype=bool)
    state, t = mon.initial(), 0.0
    for k in range(int(round(seconds * hz)) + 1):
        t = k / hz
        state, _ = mon.update(state, t, np.array([omega]), np.zeros(1), on)
        omega += -(1e-3 + 5e-6 * omega) / hz / J
    return state, t, omega


def test_outlier_bound_is_twice_max_torque_plus_the_resolution():
    mon = monitor()
    rate, delta = mon.outlier_bound
    assert rate.tolist() == [0.4] and delta.tolist() == [pytest.approx(0.05 * 0.2 * 0.5)]
    on = np.ones(1, dtype=bool)
    state, t, omega = coasting(mon, 1.5)        # an anchor established for persistence
    # 0.1 s at up to 0.4 N m and 0.005 N m s: 2.25 rad/s on 0.02 kg m^2, plus the friction
    friction = -(1e-3 + 5e-6 * state.speeds[0]) * 0.1 / J
    base = state.speeds[0] + friction
    inside, v = mon.update(state, t + 0.1, np.array([base + 2.24]), np.zeros(1), on)
    assert v.outliers.tolist() == [0] and inside.stamp[0] == t + 0.1
    beyond, v = mon.update(state, t + 0.1, np.array([base - 2.26]), np.zeros(1), on)
    assert v.outliers.tolist() == [1] and beyond.stamp[0] == t      # the anchor is kept
    assert v.status[0] == HEALTH_SUSPECT


def test_an_anchor_not_yet_established_gives_way_to_the_newer_reading():
    # the very first readings glitched: the true ones that follow must not be outliers for
    # ever (nor fail the wheel)
    mon = monitor()
    on = np.ones(1, dtype=bool)
    state, events = mon.initial(), []
    for k in range(60):
        reading = 0.0 if k < 3 else 100.0
        state, v = mon.update(state, k * 0.1, np.array([reading]), np.zeros(1), on)
        events += v.newly_failed
    assert events == [] and v.status[0] == HEALTH_OK and state.outliers[0] == 1


def test_the_reading_after_an_outlier_is_judged_from_the_last_accepted_one():
    mon = monitor(persistence=0.0)                     # any evidence beyond fails at once
    on = np.ones(1, dtype=bool)
    omega, u, state = 50.0, 0.1, mon.initial()
    for k in range(30):                                # 0.1 N m held: 0.5 rad/s a reading
        t = 0.1 * k
        reading = 0.0 if k == 10 else omega
        state, v = mon.update(state, t, np.array([reading]), np.array([u]), on)
        assert v.status[0] != HEALTH_FAILED, k
        omega += (u - 1e-3 - 5e-6 * omega) * 0.1 / J
    assert state.outliers.tolist() == [1]


def test_a_seized_wheel_fails_within_persistence_and_two_readings():
    for hz in (10.0, 50.0):
        mon = monitor()
        on = np.ones(1, dtype=bool)
        state, events = mon.initial(), []
        for k in range(int(5 * hz)):
            t = k / hz
            reading = 150.0 if t < 2.0 - 1e-9 else 0.0       # seized between two readings
            state, v = mon.update(state, t, np.array([reading]), np.zeros(1), on)
            events += [t for _ in v.newly_failed]
        assert len(events) == 1 and 2.0 + 1.0 - 1.0 / hz <= events[0] <= 2.0 + 1.0 + 2 / hz


def test_a_total_torque_loss_fails_within_persistence_and_two_readings():
    for hz in (10.0, 50.0):
        for u in (0.1, 0.2):
            mon = monitor()
            on = np.ones(1, dtype=bool)
            state, omega, events = mon.initial(), 20.0, []
            for k in range(int(5 * hz)):
                t = k / hz
                state, v = mon.update(state, t, np.array([omega]), np.array([u]), on)
                events += [t for _ in v.newly_failed]
                delivered = u if t < 2.0 - 1e-9 else 0.0      # lost after the reading at 2 s
                omega += (delivered - 1e-3 - 5e-6 * omega) / hz / J
            assert len(events) == 1, (hz, u)
            assert 3.0 - 1e-9 <= events[0] <= 3.0 + 2 / hz + 1e-9, (hz, u, events)
