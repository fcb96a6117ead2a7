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
The closed-loop simulator, its scenarios and the ``simulate`` command.

Truth: conservation laws and closed forms (inertial momentum, the viscous decay of a free
wheel, its energy balance), scipy's Rotation for attitudes, an LP (scipy HiGHS) for envelope
capacities and the minimax distribution, and the discrete-time solution of the null-space
loop; never the simulator's own bookkeeping alone.
"""

import argparse
import functools
import json
import math

from lp_truth import lp_capacity
import numpy as np
import pytest
from rw_allocator.allocation.envelope import Envelope
from rw_allocator.allocation.laws import allocate_linf
from rw_allocator.control.step import StepSettings
from rw_allocator.control.wheel_limits import BOUND_POWER, BOUND_SPEED, WheelLimits
from rw_allocator.geometry.wheel_array import WheelArray
from rw_allocator.sim.controller import SlewGains
from rw_allocator.sim.dynamics import Plant
from rw_allocator.sim.loop import Scenario, simulate, WheelFailure
from rw_allocator.sim.result import (
    load_result, SLEW_DONE_DEG, STATE_COLUMNS, summary_notes, summary_table)
from rw_allocator.sim.scenarios import (
    apply_config, default_array, get_scenario, INERTIA_B, list_scenarios, STANDARD_SLEWS)
from rw_allocator.tools.cli.main import main as rw_allocator_main
from rw_allocator.tools.cli.simulate import add_simulate_parser, build_runs, run_simulate
from scipy.spatial.transform import Rotation

J = 0.02
H_MAX = 4.0
TAU_MAX = 0.2


@functools.lru_cache(maxsize=None)
def run(name, law='linf', blend_k=0.0, **kw):
    """Run a library scenario once per module (several tests read the same run)."""
    return get_scenario(name, law=law, blend_k=blend_k, **kw).run()


def inertial_momentum(res):
    """R(q) (I_B omega + W h) from the recorded state, scipy's rotation as the truth."""
    R = Rotation.from_quat(res.q).as_matrix()            # scalar-last, body to inertial
    L_B = res.omega_B @ res.plant.inertia_B.T + res.h @ res.plant.W.T
    return np.einsum('kij,kj->ki', R, L_B)


# ---------------------------------------------------------------------- momentum, energy
@pytest.mark.parametrize('viscous, coulomb, static, failure', [
    (0.0, 0.0, 0.0, None),           # frictionless
    (1e-4, 5e-3, 0.0, None),         # strong friction (internal: must not change L)
    (1e-4, 5e-3, 8e-3, None),        # and a Stribeck peak
    (1e-4, 5e-3, 0.0, 'no_torque'),  # friction and a wheel failure mid-run
    (1e-4, 5e-3, 0.0, 'stuck'),      # a wheel seizes: its inertia moves with the body
    (1e-4, 5e-3, 0.0, 'degraded'),   # a wheel gives 30 % of its torque
])
def test_momentum_conserved_without_external_torque(viscous, coulomb, static, failure):
    rng = np.random.default_rng(1)
    fails = (WheelFailure(time=20.0, wheel=2, kind=failure, factor=0.3,
                          detection_delay=math.inf),) if failure else ()
    res = simulate(Scenario(
        name='momentum', array=default_array(), wheel_inertia=J, inertia_B=INERTIA_B,
        viscous_friction=viscous, coulomb_friction=coulomb, static_friction=static,
        stribeck_speed=2.0 if static else 0.0, settings=StepSettings(),
        duration=60.0, dt=0.1, substeps=2, initial_omega_B=(0.02, -0.01, 0.015),
        initial_wheel_speeds=tuple(rng.uniform(-120, 120, 6)), slew_axis_B=(0.6, -0.8, 0.0),
        slew_angle_deg=40.0, failures=fails))
    L = inertial_momentum(res)
    L0 = np.linalg.norm(L[0])
    assert L0 > 10.0                                      # a real test: |L| of order 10 N m s
    assert np.max(np.linalg.norm(L - L[0], axis=1)) / L0 <= 1e-9
    assert res.summary()['max_momentum_error'] <= 1e-9
    # the wheels did work: torques applied, wheel momenta changed by far more than 1e-9
    assert np.max(np.abs(res.u_applied)) > 0.1
    assert np.max(np.abs(res.h - res.h[0])) > 0.5
    after = res.t >= 20.0
    if failure == 'stuck':
        # the relative speed stays where it was when the wheel seized (RK4 keeps it exactly
        # up to rounding), while the wheel's absolute momentum follows the body
        w2 = res.wheel_speeds[after, 2]
        np.testing.assert_allclose(w2, w2[0], rtol=1e-12)
        assert np.ptp(res.h[after, 2]) > 1e-6
        assert np.all(res.u_applied[after, 2] == 0.0)
    if failure == 'degraded':
        # 30 % of what Basilisk's limiting lets through of a command never told of the fault
        limited = res.plant.applied_torque(res.u_cmd[after], res.wheel_speeds[after])
        assert np.max(np.abs(res.u_cmd[after, 2])) > 0.05
        k = np.abs(res.u_cmd[after, 2]) > 0.01
        np.testing.assert_allclose(res.u_applied[after, 2][k] / limited[k, 2], 0.3, rtol=1e-12)


def test_free_wheel_viscous_decay_matches_closed_form():
    # one wheel along the body x (a principal axis), the body free: the relative speed decays
    # as exp(-c (1/J + 1/I_x) t), the lost energy is the friction work int c Omega^2 dt
    c = 2e-3
    I_x = 5.0
    arr = WheelArray(np.eye(3), h_max=100.0, tau_max=1.0)
    omega0 = 100.0
    res = simulate(Scenario(
        name='free wheel', array=arr, wheel_inertia=J, inertia_B=np.diag([I_x, 7.0, 9.0]),
        viscous_friction=c, coulomb_friction=0.0, settings=StepSettings(null_gain=0.0),
        duration=40.0, dt=0.1, substeps=4, initial_wheel_speeds=(omega0, 0.0, 0.0),
        control='off'))
    assert np.all(res.u_cmd == 0.0)
    lam = c * (1.0 / J + 1.0 / I_x)
    expect = omega0 * np.exp(-lam * res.t)
    np.testing.assert_allclose(res.wheel_speeds[:, 0], expect, rtol=1e-8)
    assert res.wheel_speeds[-1, 0] < 0.1 * omega0                 # decayed by > 10x
    np.testing.assert_allclose(res.wheel_speeds[:, 1:], 0.0, atol=1e-12)
    # momentum: the body takes what the wheel loses
    L = res.omega_B[:, 0] * I_x + res.h[:, 0]
    np.testing.assert_allclose(L, J * omega0, rtol=1e-12)
    # energy: monotone, and the loss is the closed-form friction work
    assert np.all(np.diff(res.energy) <= 1e-15)
    work = c * omega0 ** 2 * (1.0 - np.exp(-2.0 * lam * res.t)) / (2.0 * lam)
    np.testing.assert_allclose(res.energy[0] - res.energy, work, rtol=1e-6, atol=1e-12)


def test_coulomb_friction_decelerates_at_constant_rate():
    f = 1e-3
    I_x = 5.0
    arr = WheelArray(np.eye(3), h_max=100.0, tau_max=1.0)
    res = simulate(Scenario(
        name='coulomb', array=arr, wheel_inertia=J, inertia_B=np.diag([I_x, 7.0, 9.0]),
        viscous_friction=0.0, coulomb_friction=f, limit_cycle_speed=1e-3,
        settings=StepSettings(null_gain=0.0), duration=20.0, dt=0.1,
        initial_wheel_speeds=(50.0, 0.0, 0.0), control='off'))
    # beyond the limit-cycle ramp Basilisk's Coulomb term is f sign(Omega):
    # dOmega/dt = -f (1/J + 1/I_x)
    expect = 50.0 - f * (1.0 / J + 1.0 / I_x) * res.t
    np.testing.assert_allclose(res.wheel_speeds[:, 0], expect, rtol=1e-9)


# ---------------------------------------------------------------------- standard slews
@pytest.mark.slow
@pytest.mark.parametrize('name', STANDARD_SLEWS)   # each standard rest-to-rest slew, L-inf
def test_standard_slew_completes(name):
    sc = get_scenario(name)
    res = run(name)
    s = res.summary()
    assert s['slew_time_s'] is not None and s['slew_time_s'] < sc.duration
    assert s['final_error_deg'] < SLEW_DONE_DEG
    # independent check of the end attitude: scipy's rotation of the slew
    target = Rotation.from_rotvec(math.radians(sc.slew_angle_deg) * np.array(sc.slew_axis_B))
    miss = (target.inv() * Rotation.from_quat(res.q[-1])).magnitude()
    assert math.degrees(miss) < SLEW_DONE_DEG
    # the quaternion stays unit
    assert np.max(np.abs(np.linalg.norm(res.q, axis=1) - 1.0)) <= 1e-12
    # the wheels stay inside their limits; the momentum margin stays near the slew margin
    assert s['peak_speed_fraction'] <= 1.0
    assert s['peak_torque_fraction'] <= 1.0 + 1e-12
    assert s['min_momentum_margin'] > 0.05
    assert s['max_momentum_error'] <= 1e-9
    # the acceleration command left the torque envelope (it is scaled back along itself:
    # -W u of the wheel commands; the report's achieved torque adds the modelled friction)
    assert s['min_torque_margin'] < 0.0
    cmd, ach = res.torque_B_cmd, -(res.u_cmd @ res.plant.W.T)
    sat = res.torque_utilization > 1.0
    cos = np.einsum('ki,ki->k', cmd[sat], ach[sat]) / (
        np.linalg.norm(cmd[sat], axis=1) * np.linalg.norm(ach[sat], axis=1))
    assert np.min(cos) > 1.0 - 1e-12


@pytest.mark.slow
def test_wheel6_failure_completes_on_five():
    sc = get_scenario('slew90_wheel6_fails')
    res = run('slew90_wheel6_fails')
    s = res.summary()
    t_fail = sc.failures[0].time
    assert s['slew_time_s'] is not None and s['slew_time_s'] > t_fail
    assert s['final_error_deg'] < SLEW_DONE_DEG
    assert s['failed_wheels'] == [5]
    assert s['enabled_wheels_final'] == [0, 1, 2, 3, 4]
    after = res.t >= t_fail
    assert np.all(res.u_applied[after, 5] == 0.0)        # exactly no torque
    assert np.all(res.u_cmd[after, 5] == 0.0)            # and no command once rebuilt
    assert np.max(np.abs(res.u_applied[~after, 5])) > 0.1  # it did work before
    # it coasts: only friction changes its momentum, so |h| decays slowly and monotonically
    h6 = np.abs(res.h[after, 5])
    assert np.all(np.diff(h6) <= 0.0) and h6[-1] > 0.5 * h6[0]
    # the others take over and stay inside their limits
    assert s['peak_speed_fraction'] <= 1.0
    assert np.max(np.linalg.norm(inertial_momentum(res) - inertial_momentum(res)[0],
                                 axis=1)) <= 1e-9 * max(1.0, np.max(np.abs(res.h)))


@pytest.mark.slow
@pytest.mark.parametrize('name', [
    'slew30_z',      # small slew, torque-limited acceleration: L2 has 75 % of the torque
    'slew90_skew',   # mid-size slew about [1, 1, 1]
    'slew90_x',      # about the symmetry axis, where L2 reaches the L-inf capacity
])
def test_linf_not_slower_than_l2(name):
    lin = run(name).summary()
    l2 = run(name, 'l2').summary()
    blend = run(name, 'blend', 0.3).summary()
    # the wheels saturate in torque during the acceleration, with either law
    for s in (lin, l2, blend):
        assert s['peak_torque_fraction'] == pytest.approx(1.0, abs=1e-9)
        assert s['slew_time_s'] is not None
    assert lin['slew_time_s'] <= l2['slew_time_s']
    assert lin['slew_time_s'] <= blend['slew_time_s'] <= l2['slew_time_s']
    if name != 'slew90_x':
        assert lin['slew_time_s'] < 0.95 * l2['slew_time_s']


# ---------------------------------------------------------------------- Fig. 6 loop
@pytest.mark.parametrize('disabled', [
    None,   # six wheels: three null-space dimensions
    2,      # wheel 3 disabled: it keeps its momentum, the other five converge
])
def test_fig6_loop_converges_to_linf_distribution(disabled):
    rng = np.random.default_rng(7)
    arr = default_array()
    speeds0 = rng.normal(size=6) * 8.0
    enabled = np.ones(6, dtype=bool)
    if disabled is not None:
        enabled[disabled] = False
    gain, dt = 0.5, 0.1
    res = simulate(Scenario(                               # no friction
        name='fig6', array=arr, wheel_inertia=J, inertia_B=INERTIA_B, viscous_friction=0.0,
        coulomb_friction=0.0, settings=StepSettings(null_gain=gain), duration=20.0, dt=dt,
        control='off', initial_wheel_speeds=tuple(speeds0), enabled=tuple(enabled)))
    h0 = J * speeds0
    sub = arr.subset(np.nonzero(enabled)[0])
    target = h0.copy()
    target[enabled] = allocate_linf(sub, sub.W @ h0[enabled])
    # minimax truth: the LP's capacity along H puts the largest wheel at the L-inf level
    H = sub.W @ h0[enabled]
    assert np.max(np.abs(target[enabled])) == pytest.approx(
        H_MAX * np.linalg.norm(H) / lp_capacity(sub.W, sub.h_max, H), rel=1e-9)
    assert np.all(res.null_space_scale == 1.0)              # never torque-limited here
    err = np.linalg.norm(res.h - target, axis=1)
    k = np.arange(len(res.t))
    np.testing.assert_allclose(err, err[0] * (1.0 - gain * dt) ** k, rtol=1e-6, atol=1e-14)
    rate = -np.polyfit(res.t[:100], np.log(err[:100]), 1)[0]
    assert rate == pytest.approx(-math.log(1.0 - gain * dt) / dt, rel=1e-6)
    assert rate == pytest.approx(gain, rel=0.05)            # ~ the gain
    assert err[-1] < 1e-4 * err[0]
    # through the null space only: total wheel momentum and the body untouched
    np.testing.assert_allclose(res.h @ arr.W.T, np.tile(arr.W @ h0, (len(res.t), 1)),
                               atol=1e-12)
    assert np.max(np.abs(res.omega_B)) <= 1e-15
    if disabled is not None:
        assert np.all(res.u_cmd[:, disabled] == 0.0)
        assert np.all(res.h[:, disabled] == h0[disabled])


@pytest.mark.parametrize('enabled', [
    None,                   # all six wheels
    (1, 1, 0, 1, 1, 1),     # wheel 3 disabled: nothing may leak through it
])
def test_null_space_feedback_leaves_body_torque_unchanged(enabled):
    rng = np.random.default_rng(8)
    speeds0 = tuple(rng.uniform(-100, 100, 6))
    runs = [simulate(Scenario(                             # friction off: same body load
        name='null space', array=default_array(), wheel_inertia=J, inertia_B=INERTIA_B,
        viscous_friction=0.0, coulomb_friction=0.0, settings=StepSettings(null_gain=g),
        duration=40.0, dt=0.1, slew_axis_B=(0.0, 0.6, 0.8), slew_angle_deg=30.0,
        initial_wheel_speeds=speeds0, enabled=enabled)) for g in (0.0, 0.5)]
    off, on = runs
    assert np.max(on.null_space_norm) > 1e-2                # the feedback did act
    W = on.plant.W
    assert np.max(np.abs(on.null_space_torque @ W.T)) <= 1e-12
    np.testing.assert_allclose(on.torque_B_alloc, off.torque_B_alloc, atol=1e-12)
    np.testing.assert_allclose(on.omega_B, off.omega_B, atol=1e-12)
    np.testing.assert_allclose(on.q, off.q, atol=1e-12)
    if enabled is not None:
        assert np.all(on.u_cmd[:, 2] == 0.0)
        assert np.all(on.u_applied[:, 2] == 0.0)
        assert np.all(on.null_space_torque[:, 2] == 0.0)


# ---------------------------------------------------------------------- separation
@pytest.mark.parametrize('speeds0, sep, band', [
    ([50.0] * 6, 10.0, 0.0),                             # equal speeds get separated
    ([0.0] * 6, 10.0, 15.0),                             # all at rest: separated, out of band
    ([60.0, -70.0, 80.0, 2.0, 90.0, -100.0], 0.0, 15.0),  # one wheel near zero: pushed out
])
def test_separation_and_zero_band(speeds0, sep, band):
    res = simulate(Scenario(
        name='separation', array=default_array(), wheel_inertia=J, inertia_B=INERTIA_B,
        viscous_friction=0.0, coulomb_friction=0.0,
        settings=StepSettings(min_speed_separation=sep, zero_speed_band=band), duration=40.0,
        dt=0.1, control='off', initial_wheel_speeds=tuple(speeds0)))
    plant = res.plant
    w = np.sort(res.wheel_speeds[-1])
    if sep > 0:
        assert res.min_speed_separation[0] < sep
        assert np.min(np.diff(w)) >= sep * (1 - 1e-4)
    if band > 0:
        assert res.wheels_in_zero_band[0] >= 1
        # the target sits on the band edge and the loop approaches it from inside, so the
        # step may still count a wheel as in the band at 1 - 1e-6 of it: check the speeds
        assert np.min(np.abs(w)) >= band * (1 - 1e-4)
    assert res.separation_ok[-1]
    np.testing.assert_allclose(res.h @ plant.W.T, np.tile(plant.W @ res.h[0], (len(res.t), 1)),
                               atol=1e-12)
    assert np.max(np.abs(res.omega_B)) <= 1e-14


@pytest.mark.slow
def test_separation_scenario_cruise():
    res = run('slew90_separation')
    s = res.summary()
    assert s['slew_time_s'] is not None
    cruise = res.momentum_utilization > 0.85        # the slew's cruise, wheels near 180 rad/s
    assert np.sum(cruise) * res.dt > 100.0
    settled = cruise & (res.t > res.t[np.argmax(cruise)] + 20.0)    # 10 loop time constants
    assert np.sum(settled) * res.dt > 80.0
    assert np.min(res.min_speed_separation[settled]) >= 9.9
    assert np.all(res.wheels_in_zero_band[cruise] == 0)
    assert s['peak_speed_fraction'] <= 1.0


@pytest.mark.slow
def test_separation_scenario_rest_out_of_band():
    res = run('slew90_separation')
    done = res.t > res.summary()['slew_time_s']
    assert np.all(res.wheels_in_zero_band[done] == 0)


# ---------------------------------------------------------------------- momentum build-up
@pytest.mark.slow
@pytest.mark.parametrize('law, gain, capacity', [
    ('linf', 0.5, 'linf'),   # L-inf torque, L-inf momentum feedback: saturates at C_linf
    ('l2', 0.0, 'l2'),       # pure L2 (no feedback): saturates at the L2 capacity
    ('l2', 0.5, 'l2'),       # L2 torque with L2 momentum feedback (the law's own target)
])
def test_momentum_buildup_time_to_saturation(law, gain, capacity):
    sc = get_scenario('momentum_buildup', law=law, null_gain=gain, duration=320.0)
    res = run('momentum_buildup', law, 0.0, null_gain=gain, duration=320.0)
    d = np.array(sc.disturbance_B)
    W = sc.array.W
    if capacity == 'linf':
        cap = lp_capacity(W, sc.h_max, d)
    else:
        cap = 1.0 / np.max(np.abs(np.linalg.pinv(W) @ (d / np.linalg.norm(d))) / sc.h_max)
    expect = cap / np.linalg.norm(d)
    s = res.summary()
    assert s['time_to_saturation_s'] == pytest.approx(expect, rel=0.01)
    # wheels never exceed h_max: relative speed (what the allocator and the drive limit)
    frac = J * np.abs(res.wheel_speeds) / H_MAX
    assert np.max(frac) <= 1.0 + 1e-9
    assert s['peak_speed_fraction'] <= 1.0 + 1e-9
    # before saturation the attitude holds (the PD's offset tau / (I k_p k_d) is 0.014 deg
    # about the weakest axis); the step predicted a finite time left
    before = res.t < 0.9 * expect
    assert np.max(res.error_deg[before]) < 0.02
    assert np.all(np.isfinite(res.time_to_saturation[(res.t > 20) & before]))
    assert s['final_momentum_headroom'] < 0.05     # at (or, pure L2, near) the envelope edge


@pytest.mark.parametrize('delay, fresh', [
    (0.0, True),    # live tachometers: feedback on
    (0.3, True),    # 0.3 s old, within tach_timeout 0.5 s
    (1.0, False),   # older than tach_timeout: the step turns the feedback off
])
def test_tach_delay_and_staleness(delay, fresh):
    res = run('null_space_settle', tach_delay=delay, duration=10.0, coulomb_friction=0.0,
              viscous_friction=0.0)
    assert np.all(res.tach_fresh == fresh)
    if fresh:
        assert np.max(res.null_space_norm) > 0.1
    else:
        assert np.all(res.null_space_torque == 0.0)
        np.testing.assert_allclose(res.h, np.tile(res.h[0], (len(res.t), 1)), atol=1e-9)


@pytest.mark.parametrize('build, match', [
    # inertia not positive definite
    (lambda: Plant(default_array(), J, np.diag([1.0, -1.0, 1.0])), 'inertia_B must be'),
    # wheel inertia of the wrong length
    (lambda: Plant(default_array(), [J, J], INERTIA_B),
     r'invalid plant: wheel_inertia must have 1 or 6 values \(one per wheel\), got 2'),
    # negative friction, a deadband above the torque limit: both reasons at once
    (lambda: Scenario(name='bad', viscous_friction=-1.0, min_torque=0.5),
     r"invalid scenario 'bad': invalid wheel limits: min_torque must be below max_torque .*"
     r'invalid friction model: viscous must be finite and >= 0'),
    # limits that are not the plant's array
    (lambda: Plant(default_array(), J, INERTIA_B,
                   limits=WheelLimits.of(6, max_torque=0.3, max_momentum=H_MAX, inertia=J)),
     r"invalid plant: limits.max_torque must be the plant's max_torque"),
    # an unknown failure kind and a factor out of range
    (lambda: WheelFailure(10.0, 1, kind='melted', factor=1.5),
     r"invalid wheel failure: failure kind must be one of 'no_torque', 'stuck', 'degraded', "
     r"got 'melted'; failure factor must be in \[0, 1\)"),
    # negative tachometer noise
    (lambda: Scenario(name='bad', tach_noise=-0.1), r'tach_noise must be finite and >= 0'),
    # a failure of a wheel the array does not have
    (lambda: Scenario(name='bad', duration=1.0, failures=(WheelFailure(1.0, 6),)),
     r'failure wheel index must be in 0\.\.5'),
    # unknown control mode
    (lambda: Scenario(name='bad', duration=1.0, control='auto'), 'control must be'),
    # initial wheel speeds of the wrong length, and a non-positive control period
    (lambda: Scenario(name='bad', initial_wheel_speeds=(1.0, 2.0), dt=0.0),
     r"invalid scenario 'bad': dt must be finite and > 0 .*; initial_wheel_speeds must have "
     r'6 values'),
    # gains out of range
    (lambda: SlewGains(k_p=0.0, momentum_margin=1.5), 'k_p must be .*; momentum_margin'),
])
def test_invalid_inputs(build, match):
    with pytest.raises(ValueError, match=match):
        build()


# ---------------------------------------------------------------------- library, CLI, plots
def test_library_and_overrides():
    names = list_scenarios()
    assert set(STANDARD_SLEWS) <= set(names)
    for n in ('slew90_wheel6_fails', 'momentum_buildup', 'slew90_separation'):
        assert n in names
    sc = get_scenario('slew90_skew', law='blend', blend_k=0.3, null_gain=0.1, k_p=0.1,
                      duration=10.0)
    assert (sc.law, sc.settings.blend_k, sc.settings.null_gain) == ('blend', 0.3, 0.1)
    assert sc.gains == SlewGains(k_p=0.1) and sc.duration == 10.0
    with pytest.raises(ValueError, match='unknown scenario .nope.; known scenarios: slew30_z'):
        get_scenario('nope')
    with pytest.raises(ValueError, match='unknown scenario field'):
        get_scenario('slew30_z', warp=9)
    fail = get_scenario('slew90_wheel6_fails').failures
    assert len(fail) == 1 and fail[0].wheel == 5


def cli(argv):
    parser = argparse.ArgumentParser(prog='rw-allocator')
    sub = parser.add_subparsers(dest='command')
    add_simulate_parser(sub)
    args = parser.parse_args(['simulate', *argv])
    return run_simulate(args)


def test_cli_unknown_scenario(capsys):
    assert cli(['warp9']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1
    assert err[0].startswith("rw-allocator: error: unknown scenario 'warp9'; known scenarios:")
    assert 'slew90_wheel6_fails' in err[0]


def test_cli_json_and_compare(capsys):
    assert cli(['null_space_settle', '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc['summary']['law'] == 'linf'
    assert cli(['null_space_settle', '--compare', '--k', '0.3']) == 0
    out = capsys.readouterr().out
    assert 'linf' in out and 'l2' in out and 'blend k=0.3' in out
    assert cli(['null_space_settle', '--compare', '--law', 'l2']) == 2
    assert cli(['null_space_settle', '--law', 'l2', '--k', '0.3']) == 2


def test_cli_config(capsys, tmp_path):
    cfg = tmp_path / 'five.yaml'
    cfg.write_text('allocator_node:\n  ros__parameters:\n    enabled: [true, true, true, true, '
                   'true, false]\n    allocation_law: l2\n    control_rate_hz: 10.0\n')
    assert cli(['null_space_settle', '--config', str(cfg), '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc['summary']['law'] == 'l2'
    assert doc['summary']['enabled_wheels_final'] == [0, 1, 2, 3, 4]
    bad = tmp_path / 'bad.yaml'
    bad.write_text('allocator_node:\n  ros__parameters:\n    max_torque: [-1.0]\n')
    assert cli(['null_space_settle', '--config', str(bad)]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_plots_written(tmp_path):
    pytest.importorskip('matplotlib')
    from rw_allocator.tools.plots.sim import PLOT_FILES, write_plots
    res = get_scenario('slew90_wheel6_fails', duration=120.0).run()
    paths = write_plots(res, tmp_path / 'plots')
    assert [p.name for p in paths] == list(PLOT_FILES)
    for p in paths:
        assert p.stat().st_size > 10_000 and p.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    env = Envelope(default_array(), 'momentum')
    polys = [pts for _, pts in env.facet_polygons()]
    assert len(polys) == 2 * len(env.normals)
    # every facet polygon is planar on its facet and the polygons tile the whole surface
    for poly in polys:
        assert len(poly) >= 4
        spread = np.ptp(poly @ np.linalg.svd(poly - poly.mean(0))[2][-1])
        assert spread < 1e-9
    assert len({tuple(np.round(v, 9)) for p in polys for v in p}) == len(env.vertices)


@functools.lru_cache(maxsize=1)
def _failure_run():
    return get_scenario('slew90_wheel6_fails', duration=120.0).run()


def test_wheel_torque_plot_draws_the_commanded_lines_dashed_on_top():
    # the commanded lines are drawn over the applied ones, not hidden under them
    pytest.importorskip('matplotlib')
    from rw_allocator.tools.plots.sim import draw_wheel_torques
    res = _failure_run()
    ax = draw_wheel_torques(res).axes[0]
    n = res.plant.n
    data = [line for line in ax.lines if len(line.get_xdata()) == len(res.t)]
    applied, commanded = data[0::2], data[1::2]
    assert len(applied) == len(commanded) == n
    for k in range(n):
        np.testing.assert_array_equal(applied[k].get_ydata(), res.u_applied[:, k])
        np.testing.assert_array_equal(commanded[k].get_ydata(), res.u_cmd[:, k])
        assert commanded[k].get_linestyle() == '--' and applied[k].get_linestyle() == '-'
        assert commanded[k].get_zorder() > applied[k].get_zorder()
        assert commanded[k].get_linewidth() < applied[k].get_linewidth()
        assert commanded[k].get_color() == applied[k].get_color()
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert 'applied (solid)' in labels and 'commanded (dashed, on top)' in labels


def test_summary_explains_the_deliberate_over_command():
    # the summary says why it shows a command outside the envelope
    summary = _failure_run().summary()
    (note,) = summary_notes(summary)
    peak = 1.0 - summary['min_torque_margin']
    assert peak > 1.0 and summary['time_torque_saturated_s'] > 0.0
    assert note.startswith(f'The slew law over-commands the torque envelope on purpose (up to '
                           f'{peak:.2f} times')
    assert 'scales each such command back along its own direction' in note
    # no attitude control, nothing outside the envelope: nothing to explain
    assert summary_notes(get_scenario('null_space_settle', duration=10.0).run().summary()) == []


def test_envelope_plot_legend_names_both_hulls():
    # the two hulls (before and after the failure) have a legend
    pytest.importorskip('matplotlib')
    from rw_allocator.tools.plots.sim import draw_momentum_envelope
    res = _failure_run()
    labels = [t.get_text() for t in draw_momentum_envelope(res).axes[0].get_legend().get_texts()]
    assert labels[0] == 'envelope at the start (rw1, rw2, rw3, rw4, rw5, rw6)'
    assert labels[1] == ('envelope after the failure (rw1, rw2, rw3, rw4, rw5), shifted by the '
                         'failed wheel momentum')
    # without a failure there is one hull, and one legend entry for it
    plain = get_scenario('slew90_wheel6_fails', duration=20.0).run()
    labels = [t.get_text() for t in
              draw_momentum_envelope(plain).axes[0].get_legend().get_texts()]
    assert [x for x in labels if x.startswith('envelope')] == [
        'envelope at the start (rw1, rw2, rw3, rw4, rw5, rw6)']


# ---------------------------------------------------------------------- --config honours all
MARGIN_FILE = ('allocator_node:\n  ros__parameters:\n    control_rate_hz: 10.0\n'
               '    momentum_limit_margin: 0.05\n    momentum_torque: none\n')


def test_cli_config_reaches_every_step_setting(tmp_path):
    # regression: apply_config mapped config -> StepSettings a second time and dropped
    # momentum_limit_margin and momentum_torque (0.05 reached the scenario as 0.001)
    cfg = tmp_path / 'margin.yaml'
    cfg.write_text(MARGIN_FILE)
    parser = argparse.ArgumentParser(prog='rw-allocator')
    add_simulate_parser(parser.add_subparsers(dest='command'))
    for extra in ([], ['--compare']):          # the single run and each of the three laws
        runs = build_runs(parser.parse_args(['simulate', 'null_space_settle', '--config',
                                             str(cfg), *extra]))
        for sc in runs:
            assert sc.settings.momentum_limit_margin == 0.05
            assert sc.settings.momentum_torque == 'none'
            assert sc.dt == pytest.approx(0.1, rel=1e-15)
    assert [sc.law for sc in runs] == ['linf', 'l2', 'blend']
    # the library call the CLI uses, against the file's values and the table's defaults
    from rw_allocator.config.params_file import load_config
    st = apply_config(get_scenario('slew90_separation'), load_config(cfg)).settings
    assert (st.momentum_limit_margin, st.momentum_torque) == (0.05, 'none')
    assert (st.min_speed_separation, st.zero_speed_band) == (0.0, 0.0)   # config, not scenario


def test_command_line_config_reaches_the_scenario(tmp_path, capsys):
    cfg = tmp_path / 'margin.yaml'
    cfg.write_text(MARGIN_FILE)
    assert rw_allocator_main(['simulate', 'null_space_settle', '--config', str(cfg),
                              '--json']) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc['config'] == str(cfg)
    assert doc['settings']['momentum_limit_margin'] == 0.05
    assert doc['settings']['momentum_torque'] == 'none'
    assert rw_allocator_main(['simulate', 'null_space_settle', '--json']) == 0
    assert json.loads(capsys.readouterr().out)['settings']['momentum_limit_margin'] == 0.001


@pytest.mark.slow
def test_command_line_margin_holds_the_wheels_below_the_limit(tmp_path, capsys):
    # the physical effect: against a constant disturbance the wheels stop at
    # (1 - margin) h_max (one tick of tau_max beyond at most), not at h_max
    cfg = tmp_path / 'margin.yaml'
    cfg.write_text(MARGIN_FILE)
    assert rw_allocator_main(['simulate', 'momentum_buildup', '--config', str(cfg),
                              '--json']) == 0
    s = json.loads(capsys.readouterr().out)['summary']
    one_tick = TAU_MAX * 0.1 / H_MAX
    assert 0.95 - one_tick <= s['peak_speed_fraction'] <= 0.95 + one_tick


# ---------------------------------------------------------------------- saved runs, text
def test_saved_run_reads_back_identical(tmp_path):
    res = get_scenario('slew90_wheel6_fails', duration=100.0).run()   # failure at 95 s
    path = res.save(tmp_path / 'run.npz')
    back = load_result(path)
    assert back.summary() == res.summary()
    assert back.events == res.events and len(back.events) == 2
    assert back.name == res.name and back.settings == res.settings and back.dt == res.dt
    for name in STATE_COLUMNS + ('u_cmd', 'torque_B_cmd', 'torque_utilization',
                                 'null_space_torque', 'saturation', 'active_facet',
                                 'wheels_in_zero_band', 'tach_fresh', 'time_to_saturation'):
        a, b = getattr(res, name), getattr(back, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    for ra, rb in zip(res.reports, back.reports, strict=True):
        np.testing.assert_array_equal(ra.lost_axes, rb.lost_axes)
        assert (ra.mode, ra.notes, ra.wheels_in_zero_band, ra.active_facet) == (
            rb.mode, rb.notes, rb.wheels_in_zero_band, rb.active_facet)
    assert back.reports[-1].lost_axes.shape == (0, 3)     # five wheels still span 3-D
    np.testing.assert_allclose(back.plant.W, res.plant.W, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(back.plant.wheel_inertia, res.plant.wheel_inertia)
    with pytest.raises(ValueError, match='not a saved simulation run'):
        np.savez(tmp_path / 'other.npz', t=np.zeros(3))
        load_result(tmp_path / 'other.npz')


def test_summary_table_rows():
    s = {'law': 'blend', 'blend_k': 0.3, 'slew_time_s': 204.94, 'final_error_deg': None,
         'failed_wheels': [5]}
    lines = summary_table([s, dict(s, law='linf')]).splitlines()
    assert lines[0].split() == ['blend', 'k=0.3', 'linf']
    assert lines[1].split()[-2:] == ['204.9', '204.9']
    assert lines[2].split()[-2:] == ['-', '-']             # None prints as '-'
    assert lines[-1].split()[-1] == '[5]' and len(lines) == 20


# ---------------------------------------------------------------------- wheel limits, friction
def direction_error_deg(res):
    """
    Angle between commanded and delivered (-W dh/dt, from the plant's h) body torque.

    atan2 of |a x b| and a . b (arccos loses 1e-6 deg near 0); NaN where nothing was
    delivered (a command the current envelope cannot act along, scaled to zero).
    """
    delivered = -np.diff(res.h, axis=0) @ res.plant.W.T / res.dt     # over each period
    cmd = res.torque_B_cmd[:-1]
    ang = np.degrees(np.arctan2(np.linalg.norm(np.cross(cmd, delivered), axis=1),
                                np.einsum('ki,ki->k', cmd, delivered)))
    some = np.linalg.norm(delivered, axis=1) > 1e-9 * np.linalg.norm(cmd, axis=1)
    return np.where(some, ang, np.nan)


@pytest.mark.slow
def test_power_limited_slew_keeps_the_torque_direction():
    res = run('power_limited')
    s = res.summary()
    P = get_scenario('power_limited').power_limit
    assert s['slew_time_s'] is not None and s['final_error_deg'] < SLEW_DONE_DEG
    # the power limit bound a wheel for a good part of the slew (braking at speed)
    power = np.any((res.upper_bound_by == BOUND_POWER) | (res.lower_bound_by == BOUND_POWER),
                   axis=1)
    assert np.sum(power) * res.dt > 60.0 and s['time_speed_bounded_s'] > 60.0
    # the plant delivered what was commanded: motor power never beyond P, and the body torque
    # kept the command's direction, inside the current envelope and scaled back outside it
    assert np.max(np.abs(res.u_applied * res.wheel_speeds)) <= P * (1 + 1e-9)
    big = res.torque_utilization[:-1] >= 0.05
    ang = direction_error_deg(res)
    assert np.all(np.isfinite(ang[big])) and np.max(ang[big]) <= 1e-6
    assert s['max_direction_error_deg'] <= 1e-6
    inside = res.state_envelope_utilization[:-1] <= 1.0
    assert np.any(big & ~inside)               # the command left the current envelope, too
    np.testing.assert_allclose(res.u_applied[:-1], res.u_cmd[:-1], rtol=1e-12, atol=1e-15)
    # the power limit costs time against the same slew without it
    free = run('slew90_skew').summary()
    assert s['slew_time_s'] > free['slew_time_s'] * 1.05


@pytest.mark.slow
def test_near_max_speed_slew_never_passes_the_speed_limit():
    res = run('near_max_speed')
    s = res.summary()
    sc = get_scenario('near_max_speed')
    assert np.max(np.abs(res.wheel_speeds[0])) == pytest.approx(145.0, rel=1e-12)
    np.testing.assert_allclose(res.h[0] @ sc.array.W.T, 0.0, atol=1e-12)   # in null(W)
    assert s['slew_time_s'] is not None and s['final_error_deg'] < SLEW_DONE_DEG
    speed = (res.upper_bound_by == BOUND_SPEED) | (res.lower_bound_by == BOUND_SPEED)
    assert np.sum(np.any(speed, axis=1)) * res.dt > 10.0
    # within max_speed but for the body-rate part of the relative speed over one period
    # (the bounds take J dOmega = u dt), far below one tick of tau_max (1 rad/s)
    assert np.max(np.abs(res.wheel_speeds)) <= 150.0 + 0.02
    ang = direction_error_deg(res)[res.torque_utilization[:-1] >= 0.05]
    assert np.nanmax(ang) <= 1e-6
    # where nothing could be delivered the command lay outside what the bounds allow at all
    nothing = ~np.isfinite(ang)
    assert np.all(res.state_envelope_utilization[:-1][res.torque_utilization[:-1] >= 0.05]
                  [nothing] > 1e6)
    np.testing.assert_allclose(res.u_applied[:-1], res.u_cmd[:-1], rtol=1e-12, atol=1e-15)


@pytest.mark.slow
def test_friction_feedforward_turns_less_of_the_body_torque():
    on = run('friction').summary()
    off = run('friction', friction_feedforward=False).summary()
    for s in (on, off):
        assert s['slew_time_s'] is not None and s['final_error_deg'] < SLEW_DONE_DEG
    assert on['max_direction_error_deg'] < 0.7 * off['max_direction_error_deg']
    res = run('friction')
    ff = res.friction_feedforward
    assert np.nanmax(np.abs(ff)) > 3e-3              # it compensated the Stribeck peak
    # without the Stribeck term (Coulomb and viscous only) the compensation is near exact;
    # what is left is the speed change within one period (and zero crossings)
    plain = run('friction', static_friction=0.0, stribeck_speed=0.0).summary()
    plain_off = run('friction', static_friction=0.0, stribeck_speed=0.0,
                    friction_feedforward=False).summary()
    assert plain['max_direction_error_deg'] < 0.1 * plain_off['max_direction_error_deg']


def test_tachometer_noise_and_quantization_are_seeded():
    kw = {'duration': 5.0, 'coulomb_friction': 0.0, 'viscous_friction': 0.0,
          'tach_noise': 0.05, 'tach_quantization': 0.01}
    a = run('null_space_settle', **kw)
    b = run('null_space_settle', seed=1, **kw)
    again = get_scenario('null_space_settle', **kw).run()
    np.testing.assert_array_equal(a.wheel_speeds_measured, again.wheel_speeds_measured)
    assert not np.array_equal(a.wheel_speeds_measured, b.wheel_speeds_measured)
    q = a.wheel_speeds_measured / 0.01
    np.testing.assert_allclose(q, np.round(q), rtol=0, atol=1e-9)         # on the 0.01 grid
    err = a.wheel_speeds_measured - a.wheel_speeds
    assert np.std(err) == pytest.approx(math.sqrt(0.05 ** 2 + 0.01 ** 2 / 12), rel=0.1)
    assert abs(np.mean(err)) < 0.01
    clean = run('null_space_settle', duration=5.0, coulomb_friction=0.0, viscous_friction=0.0)
    np.testing.assert_array_equal(clean.wheel_speeds_measured, clean.wheel_speeds)


def test_bounds_and_direction_plots():
    pytest.importorskip('matplotlib')
    from rw_allocator.tools.plots.sim import draw_bounds, draw_torque_direction
    res = run('near_max_speed', duration=30.0)
    axes = draw_bounds(res).axes
    n = res.plant.n
    assert len(axes) == n                           # one panel per wheel
    for k, ax in enumerate(axes):
        lo, hi, cmd = [line.get_ydata() for line in ax.lines
                       if len(line.get_xdata()) == len(res.t)]
        np.testing.assert_array_equal(lo, res.lower_bounds[:, k])
        np.testing.assert_array_equal(hi, res.upper_bounds[:, k])
        np.testing.assert_array_equal(cmd, res.u_cmd[:, k])
    assert np.any(res.upper_bounds < 0.2) and np.any(res.lower_bounds > -0.2)   # bounds bit
    fig = draw_torque_direction(res)
    data = [line for line in fig.axes[0].lines if len(line.get_xdata()) == len(res.t)]
    np.testing.assert_array_equal(data[0].get_ydata(),
                                  np.maximum(res.torque_direction_error_deg, 1e-12))
