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
The wheel health monitor (rw_allocator.control.health) on injected failures.

Truth: independent single wheels written out here, ``J dOmega/dt = k u + friction(Omega)``
with Basilisk's plain friction branch ``friction = -(sign(Omega) f_C + c Omega)``, integrated
by explicit Euler with 100 steps per reading, a failure switched on at a known time (``k = 0``
no torque, ``k = 0.5`` a 50 % torque loss, or the speed frozen: stuck), and a tachometer with
seeded Gaussian noise and quantization. The monitor gets what a node has: the noisy, quantized
speeds and the commanded torque; never the truth.
"""

import math

import numpy as np
import pytest
from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.health import (
    HEALTH_FAILED, HEALTH_MODES, HEALTH_NAMES, HEALTH_OK, HEALTH_SUSPECT, HealthMonitor,
    HealthSettings)
from rw_allocator.control.wheel_limits import applied_torque, WheelLimits

J = 0.02           # [kg m^2]
TAU_MAX = 0.2      # [N m]
F_C = 1e-3         # Coulomb friction [N m]
C_V = 5e-6         # viscous friction [N m s/rad]
DT = 0.1           # tachometer period [s]
NOISE = 0.01       # tachometer noise, 1 sigma [rad/s]
QUANTUM = 0.005    # tachometer quantization [rad/s]
T_FAIL = 20.0      # failure time [s]


def monitor(n, **settings):
    """Build the monitor of n wheels with the test's wheel and friction constants."""
    limits = WheelLimits.of(n, max_torque=TAU_MAX, max_momentum=4.0, inertia=J)
    friction = FrictionModel.of(n, coulomb=F_C, viscous=C_V)
    return HealthMonitor(HealthSettings(mode='report', **settings), limits, friction)


def commands(n, t, amplitude=0.1):
    """Slew-like wheel torque commands [N m]: phases apart, wheel 0 at its peak at T_FAIL."""
    return amplitude * np.cos(0.3 * (t - T_FAIL) + 1.1 * np.arange(n))


def run(mon, factor, stuck=(), duration=60.0, amplitude=0.1, noise=NOISE, quantum=QUANTUM,
        seed=7, speeds0=None, delivered_extra=0.0):
    """
    Integrate n independent wheels and feed the monitor every reading.

    :param mon: the monitor under test
    :param factor: (n,) delivered fraction of the command after T_FAIL (1: healthy)
    :param stuck: wheels whose speed freezes at T_FAIL
    :param delivered_extra: torque a wheel delivers on top of the command after T_FAIL [N m]
    :return: times (K,), statuses (K, n), effectiveness (K, n), residual (K, n), newly
        failed events [(t, wheel)]
    """
    n = mon.n
    rng = np.random.default_rng(seed)
    omega = np.linspace(-60.0, 80.0, n) if speeds0 is None else np.array(speeds0, float)
    state = mon.initial()
    u = np.zeros(n)
    steps = int(round(duration / DT))
    status = np.zeros((steps + 1, n), dtype=int)
    eff = np.zeros((steps + 1, n))
    res = np.zeros((steps + 1, n))
    events = []
    frozen = np.zeros(n, dtype=bool)
    for k in range(steps + 1):
        t = k * DT
        tach = omega + noise * rng.standard_normal(n)
        if quantum:
            tach = quantum * np.round(tach / quantum)
        state, verdict = mon.update(state, t, tach, u, np.ones(n, dtype=bool))
        status[k], eff[k], res[k] = verdict.status, verdict.effectiveness, verdict.residual
        events += [(t, w) for w in verdict.newly_failed]
        u = commands(n, t, amplitude)
        failed = t >= T_FAIL - 1e-9
        gain = np.asarray(factor, float) if failed else np.ones(n)
        extra = delivered_extra if failed else 0.0
        frozen[list(stuck)] = failed
        omega = np.where(frozen, omega, euler(omega, gain * u + extra))
    return np.arange(steps + 1) * DT, status, eff, res, events


#: Euler substeps per tachometer period of :func:`euler`.
SUBSTEPS = 100


def euler(omega, drive):
    """
    Advance free wheels over one period DT by SUBSTEPS explicit Euler steps.

    ``J dOmega/dt = drive - F_C sign(Omega) - C_V Omega``. While the sign of a wheel's speed
    stays the same, the Euler steps are the affine recurrence ``w <- r w + b`` (r = 1 - C_V h
    / J), whose m-th term has a closed form; its terms move monotonically from w_0 to w_m, so
    the sign holds throughout when w_0 and w_m share it. A wheel that reaches or crosses zero
    within the period takes the steps one by one.

    :param omega: speeds [rad/s], (n,)
    :param drive: torque on each wheel besides friction [N m], (n,)
    :return: the speeds after DT [rad/s], (n,)
    """
    h = DT / SUBSTEPS
    r = 1.0 - C_V * h / J
    rm = r ** SUBSTEPS
    b = (drive - np.sign(omega) * F_C) * h / J
    out = rm * omega + b * (1.0 - rm) / (1.0 - r)
    cross = np.sign(out) != np.sign(omega)
    if cross.any() or not np.all(omega):
        slow = cross | (omega == 0.0)
        w = omega[slow]
        d = np.broadcast_to(drive, omega.shape)[slow]
        for _ in range(SUBSTEPS):
            w = w + (d - (np.sign(w) * F_C + C_V * w)) / J * h
        out[slow] = w
    return out


def test_nominal_wheels_stay_ok_with_noise_and_quantization():
    mon = monitor(6)
    t, status, eff, res, events = run(mon, np.ones(6), duration=200.0)
    assert events == []
    assert np.all(status == HEALTH_OK)
    settled = eff[t > 5.0]
    assert np.all(np.isfinite(settled))       # the sines excite every wheel after the start
    assert np.max(np.abs(settled - 1.0)) < 0.1
    assert np.max(np.abs(res[t > 5.0])) < 0.01 * TAU_MAX


@pytest.mark.parametrize('factor, stuck, expected', [
    (0.0, (), 0.0),      # no torque: the wheel coasts on friction
    (1.0, (0,), 0.0),    # stuck: the speed is frozen whatever the command
    (0.5, (), 0.5),      # a 50 % torque loss
])
def test_injected_failure_detected_within_persistence_plus_filter(factor, stuck, expected):
    mon = monitor(3)
    gains = np.ones(3)
    gains[0] = factor
    t, status, eff, _, events = run(mon, gains, stuck)
    assert [w for _, w in events] == [0]
    t_detect = events[0][0]
    # persistence 1 s, plus the time the window (filter_time 0.5 s) needs to fall below 0.7
    assert T_FAIL + 1.0 <= t_detect <= T_FAIL + 1.0 + 2 * 0.5 + DT + 1e-9
    assert np.all(status[t < T_FAIL, 0] == HEALTH_OK)
    assert np.all(status[t >= t_detect - 1e-9, 0] == HEALTH_FAILED)   # latched
    # suspect first: the time beyond counts from the residual's onset (the last reading
    # before the loss), so the wheel shows suspect within two readings of it
    suspect = t[status[:, 0] == HEALTH_SUSPECT]
    assert suspect.size and t_detect - suspect[0] >= 1.0 - 1e-9 - 2 * DT
    later = eff[t > T_FAIL + 5.0, 0]
    assert np.nanmax(np.abs(later - expected)) < 0.1
    assert np.all(status[:, 1:] == HEALTH_OK)                          # the others healthy


def power_limited_run(model: bool):
    """
    One wheel at about 100 rad/s behind a 5 W power limit, commanded +-0.2 N m.

    Truth (Basilisk's power limit, written out): the wheel gets ``sign(u) P / |Omega|`` when
    ``|u Omega| >= P``, else u. The monitor gets the modelled applied torque (``model``) or
    the raw command.
    """
    power = 5.0                                          # [W]
    limits = WheelLimits.of(1, max_torque=TAU_MAX, max_momentum=4.0, inertia=J,
                            power_limit=power)
    mon = HealthMonitor(HealthSettings(), limits, FrictionModel.of(1, coulomb=F_C, viscous=C_V))
    rng = np.random.default_rng(3)
    omega, state, given, events = np.array([100.0]), mon.initial(), np.zeros(1), []
    for k in range(301):
        tach = QUANTUM * np.round((omega + NOISE * rng.standard_normal(1)) / QUANTUM)
        state, verdict = mon.update(state, k * DT, tach, given, np.ones(1, dtype=bool))
        events += verdict.newly_failed
        u = np.array([TAU_MAX * math.cos(0.3 * k * DT)])
        given = applied_torque(u, tach, limits) if model else u
        delivered = np.where(np.abs(u * omega) >= power, np.sign(u) * power / np.abs(omega), u)
        omega = euler(omega, delivered)
    return events, verdict.effectiveness[0]


def test_power_limited_wheel_is_healthy_with_the_modelled_applied_torque():
    events, eff = power_limited_run(model=True)
    assert events == []
    assert eff == pytest.approx(1.0, abs=0.05)


def test_power_limited_wheel_fails_against_the_raw_command():
    events, eff = power_limited_run(model=False)   # why u_applied must be the model
    assert events == [0]
    assert eff < 0.5


def test_twenty_percent_loss_is_not_a_failure():
    mon = monitor(2)
    t, status, eff, _, events = run(mon, np.array([0.8, 1.0]))
    assert events == []
    assert np.all(status != HEALTH_FAILED)
    assert np.nanmean(eff[t > T_FAIL + 5.0, 0]) == pytest.approx(0.8, rel=0.05)


def test_loss_threshold_decides():
    mon = monitor(2, loss_threshold=0.1)
    _, _, _, _, events = run(mon, np.array([0.8, 1.0]))
    assert [w for _, w in events] == [0]


def test_no_excitation_says_nothing():
    mon = monitor(2)
    t, status, eff, _, events = run(mon, np.zeros(2), amplitude=0.005)  # 2.5 % of max_torque
    assert events == []
    assert np.all(status == HEALTH_OK)
    assert np.all(np.isnan(eff))


def test_runaway_drive_flagged_from_the_residual_without_excitation():
    mon = monitor(2)
    t, status, eff, res, events = run(mon, np.ones(2), amplitude=0.0, delivered_extra=0.1)
    assert sorted(w for _, w in events) == [0, 1]
    assert np.all(np.isnan(eff))
    assert res[-1] == pytest.approx([0.1, 0.1], rel=0.05)


def test_persistence_zero_fails_at_the_second_reading_beyond():
    # no single reading fails a wheel, whatever the persistence: the first reading beyond
    # makes it suspect, the next one beyond fails it
    mon = monitor(1, persistence=0.0)
    t, status, _, _, events = run(mon, np.zeros(1))
    suspect = t[status[:, 0] == HEALTH_SUSPECT]
    assert suspect.size == 1 and events[0][0] == pytest.approx(suspect[0] + DT)
    assert T_FAIL < events[0][0] <= T_FAIL + 0.5 + DT


def test_coarse_quantization_alone_no_false_alarm():
    mon = monitor(6)
    _, status, eff, _, events = run(mon, np.ones(6), noise=0.0, quantum=0.05, duration=120.0)
    assert events == []
    assert np.all(status == HEALTH_OK)


def test_disabled_wheel_not_judged_and_failure_stays_latched():
    mon = monitor(2, persistence=0.0)
    state = mon.initial()
    on = np.array([True, True])
    state, _ = mon.update(state, 0.0, np.zeros(2), np.zeros(2), on)
    # wheel 0 gets 0.2 N m and does not move: failed at the second reading (no single one
    # fails a wheel); wheel 1 follows its torque
    state, v = mon.update(state, 0.1, np.array([0.0, 1.0]), np.array([0.2, 0.2]), on)
    assert v.newly_failed == () and list(v.status) == [HEALTH_SUSPECT, HEALTH_OK]
    state, v = mon.update(state, 0.2, np.array([0.0, 2.0]), np.array([0.2, 0.2]), on)
    assert v.newly_failed == (0,)
    assert list(v.status) == [HEALTH_FAILED, HEALTH_OK]
    off = np.array([False, False])
    state, v = mon.update(state, 0.3, np.array([0.0, 1.5]), np.array([0.0, 0.1]), off)
    assert v.newly_failed == ()
    assert list(v.status) == [HEALTH_FAILED, HEALTH_OK]      # wheel 1 did not follow: no matter
    assert np.all(np.isnan(v.effectiveness)) and np.all(v.residual == 0.0)
    state, v = mon.update(state, 0.4, np.array([0.0, 2.0]), np.array([0.1, 0.1]), on)
    assert v.newly_failed == ()
    assert list(v.status) == [HEALTH_FAILED, HEALTH_OK]


def test_first_reading_and_repeated_stamp_give_no_evidence():
    mon = monitor(1, persistence=0.0)
    state = mon.initial()
    on = np.ones(1, dtype=bool)
    state, v = mon.update(state, 5.0, np.array([3.0]), np.array([0.2]), on)
    assert np.isnan(v.effectiveness[0]) and v.status[0] == HEALTH_OK
    same, v = mon.update(state, 5.0, np.array([9.0]), np.array([0.2]), on)
    assert np.isnan(v.effectiveness[0]) and v.status[0] == HEALTH_OK
    assert same.speeds[0] == 3.0                        # the older reading is kept
    nan, v = mon.update(state, 5.1, np.array([math.nan]), np.array([0.2]), on)
    assert nan.speeds[0] == 3.0 and nan.stamp[0] == 5.0 and v.status[0] == HEALTH_OK


def test_update_is_pure_and_state_read_only():
    mon = monitor(3)
    state = mon.initial()
    on = np.ones(3, dtype=bool)
    state, _ = mon.update(state, 0.0, np.array([1.0, 2.0, 3.0]), np.zeros(3), on)
    before = {k: np.copy(v) for k, v in vars(state).items()}
    new, _ = mon.update(state, 0.1, np.array([1.0, 2.5, 3.0]), np.array([0.1, 0.1, 0.0]), on)
    for k, v in vars(state).items():
        np.testing.assert_array_equal(v, before[k])
        assert not v.flags.writeable
    again, _ = mon.update(state, 0.1, np.array([1.0, 2.5, 3.0]), np.array([0.1, 0.1, 0.0]), on)
    for k in vars(new):
        np.testing.assert_array_equal(getattr(new, k), getattr(again, k))
    assert mon.verdict(new).status.tolist() == new.status.tolist()


def test_codes_and_names_agree():
    assert HEALTH_NAMES[HEALTH_OK] == 'ok'
    assert HEALTH_NAMES[HEALTH_SUSPECT] == 'suspect'
    assert HEALTH_NAMES[HEALTH_FAILED] == 'failed'
    assert HEALTH_MODES == ('off', 'report', 'disable')


@pytest.mark.parametrize('field, value, match', [
    ('mode', 'auto', r"mode must be one of off, report, disable, got 'auto'"),
    ('loss_threshold', 0.0, r'loss_threshold must be in \(0, 1\)'),
    ('loss_threshold', 1.0, r'loss_threshold must be in \(0, 1\)'),
    ('persistence', -0.1, r'persistence must be finite and >= 0 \[s\], got -0.1'),
    ('persistence', math.inf, r'persistence must be finite'),
    ('filter_time', 0.0, r'filter_time must be finite and > 0 \[s\], got 0.0'),
    ('filter_time', math.nan, r'filter_time must be finite and > 0'),
    ('min_excitation', 0.0, r'min_excitation must be in \(0, 1\]'),
    ('min_excitation', 'x', r"min_excitation must be in \(0, 1\] \[-\], got 'x'"),
])
def test_settings_validation(field, value, match):
    with pytest.raises(ValueError, match=match):
        HealthSettings(**{field: value})


def test_settings_report_every_reason_at_once():
    with pytest.raises(ValueError, match=r'mode must .*; loss_threshold must .*; '
                                         r'filter_time must'):
        HealthSettings(mode='x', loss_threshold=2.0, filter_time=-1.0)


def test_shapes_checked():
    mon = monitor(3)
    with pytest.raises(ValueError, match=r'speeds must have shape \(3,\), got \(2,\)'):
        mon.update(mon.initial(), 0.0, np.zeros(2), np.zeros(3), np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match=r'u_applied must have shape \(3,\)'):
        mon.update(mon.initial(), 0.0, np.zeros(3), np.zeros(4), np.ones(3, dtype=bool))
    limits = WheelLimits.of(3, max_torque=TAU_MAX, max_momentum=4.0, inertia=J)
    with pytest.raises(ValueError, match=r'friction must describe the 3 wheels of the limits, '
                                         r'got 4 wheels'):
        HealthMonitor(HealthSettings(), limits, FrictionModel.of(4))


def test_one_reading_after_a_gap_counts_for_at_most_filter_time():
    mon = monitor(1)                                    # persistence 1 s, filter_time 0.5 s
    state = mon.initial()
    on = np.ones(1, dtype=bool)
    state, _ = mon.update(state, 0.0, np.array([10.0]), np.zeros(1), on)
    # a 3 s tach gap with 0.1 N m modelled and a wheel that did not move: one bad reading
    state, v = mon.update(state, 3.0, np.array([10.0]), np.array([0.1]), on)
    assert v.status[0] == HEALTH_SUSPECT and v.newly_failed == ()
    assert state.time_beyond[0] == pytest.approx(0.5)
    assert v.effectiveness[0] == pytest.approx(0.0, abs=0.02)    # the friction impulse


def test_jittered_readings_nominal():
    mon = monitor(3)
    rng = np.random.default_rng(11)
    state, omega, u, t = mon.initial(), np.array([20.0, -30.0, 5.0]), np.zeros(3), 0.0
    for _ in range(1000):
        state, v = mon.update(state, t, omega + NOISE * rng.standard_normal(3), u,
                              np.ones(3, dtype=bool))
        assert np.all(v.status == HEALTH_OK)
        dt = rng.uniform(0.05, 0.2)                      # tach period jitter [s]
        u = commands(3, t)
        omega = omega + (u - (np.sign(omega) * F_C + C_V * omega)) / J * dt   # u held
        t += dt
    assert np.nanmax(np.abs(v.effectiveness - 1.0)) < 0.1
