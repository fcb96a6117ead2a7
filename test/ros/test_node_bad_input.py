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
Bad input to ``allocator_node`` over real DDS: it never crashes and never publishes NaN/Inf.

Every rejected input is dropped (a rejected command gets no wheel command), counted by kind in
``/diagnostics`` (``rejected.<kind>``) and raises an ERROR status; the node keeps what it had
(the next command equals the core step with the last good wheel speeds). The harness checks
every number the node publishes for finiteness, and the module's node must stop cleanly on
SIGINT at the end. Header stamps: the stale-tach test runs before the stamp tests, which leave
later stamps behind on their topics (a zero stamp, used everywhere else, means "now").
"""

from collections import Counter
import math
from pathlib import Path
import time

import numpy as np
import pytest
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.qos import QoSProfile
from rclpy.time import Time
from ros_harness import core, FIELD, file_params, REPLY_TIMEOUT
from rw_allocator.config.params_file import load_config
from rw_allocator.runtime.allocator_runtime import build_step
from rw_allocator.runtime.status import INPUT_FAULTS, SCALED_COMMANDS as SCALED
from sensor_msgs.msg import JointState

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
SIX = file_params(ROOT / 'config' / 'six_wheel.yaml')
NAMES = ['rw_a', 'rw_b', 'rw_c', 'rw_d', 'rw_e', 'rw_f']
# tach_timeout 2 s (not the file's 0.5 s): a rejection's ERROR status now comes with the
# diagnostics timer (5 Hz), and a test sends a few before it checks the good speeds are used
PARAMS = {**SIX, 'wheel_names': NAMES, 'tach_timeout': 2.0}     # stamp_tolerance 0.1 s
OK, WARN, ERROR = 0, 1, 2
NAN, INF = math.nan, math.inf

#: Rejections this module caused, by kind (the node's counters must end up equal).
SENT: Counter = Counter()


@pytest.fixture(scope='module')
def rig(launch):
    """Return the module's running node and its configuration."""
    rig = launch(PARAMS)
    rig.cfg = load_config(rig.params_file)
    return rig


def counters(client):
    """Read the node's ``rejected.*`` and ``scaled_commands`` counters from the last status."""
    client.flush()
    if not client.diags:
        client.latest_diag()
    d = client.diags[-1]
    return {**{k: d.rejected(k) for k in INPUT_FAULTS}, SCALED: d.count(SCALED)}


def rejected(client, kind, send, command=False):
    """
    Send one bad input and check it is counted under ``kind`` with an ERROR status.

    :param send: publishes the bad input
    :param command: the input is a torque command: check that it gets no wheel command
    :return: the ERROR status
    """
    before = counters(client)[kind]
    n0 = len(client.diags)
    if command:
        client.command_dropped(send)
    else:
        send()
    d = client.wait_diag(lambda d: d.level == ERROR and d.rejected(kind) == before + 1,
                         since=n0)
    assert f'rejected input ({kind}: ' in d.message, d.message
    SENT[kind] += 1
    return d


def good_speeds(rig, seed):
    """Send good wheel speeds and wait until the node uses them."""
    speeds = np.random.default_rng(seed).uniform(-150.0, 150.0, 6)
    rig.client.send_speeds(speeds, NAMES)
    return speeds


def assert_still_uses(rig, speeds, torque_B=(0.04, -0.03, 0.02)):
    """Check that the next command equals the core step with these wheel speeds."""
    reply = rig.client.command(torque_B)
    np.testing.assert_allclose(reply.u, core(rig.cfg, torque_B, speeds)[0], rtol=0, atol=1e-12)
    assert reply['tach_fresh'] == 1.0
    return reply


# ---------------------------------------------------------------------- NaN and Inf
@pytest.mark.parametrize('value', [NAN, INF, -INF])
@pytest.mark.parametrize('axis', [0, 1, 2])
def test_nonfinite_torque_command_is_dropped_with_error(rig, axis, value):
    torque_B = [0.01, 0.02, 0.03]
    torque_B[axis] = value
    rejected(rig.client, 'nonfinite', lambda: rig.client.publish_torque(torque_B),
             command=True)


def test_nonfinite_momentum_command_is_dropped(rig):
    client = rig.client
    n_w = len(client.speed_cmds)
    rejected(client, 'nonfinite', lambda: client.publish_momentum([0.1, NAN, 0.0]))
    rejected(client, 'nonfinite', lambda: client.publish_momentum([INF, 0.0, 0.0]))
    reply = client.command([0.0, 0.0, 0.0])
    assert reply['mode'] == 1.0                       # never went to momentum mode
    client.flush(quiet=0.1)
    assert len(client.speed_cmds) == n_w


def test_nonfinite_feedforward_is_dropped(rig):
    client = rig.client
    speeds = good_speeds(rig, 1)
    rejected(client, 'nonfinite', lambda: client.publish_feedforward([0.0, 0.0, -INF]))
    rejected(client, 'nonfinite', lambda: client.publish_feedforward([NAN, 0.0, 0.0]))
    assert_still_uses(rig, speeds)                    # nothing added to the command


def test_nonfinite_wheel_speeds_keep_the_last_good_ones(rig):
    client = rig.client
    speeds = good_speeds(rig, 2)
    before = counters(client)['nonfinite']
    bad = speeds.copy()
    bad[3] = NAN
    client.publish_joint_state(NAMES, bad)
    bad[3] = INF
    client.publish_joint_state(NAMES, bad)
    client.publish_speed_array(bad)
    client.flush()
    # at once, while the good speeds are younger than tach_timeout (the ERROR status of the
    # rejections comes with the diagnostics timer, not one per message)
    assert_still_uses(rig, speeds)
    d = client.wait_diag(lambda d: d.rejected('nonfinite') == before + 3)
    assert d.level == ERROR and 'rejected input (nonfinite: ' in d.message, d.message
    SENT['nonfinite'] += 3


def test_nonfinite_position_and_effort_are_not_used(rig):
    # the node reads only JointState.velocity: NaN elsewhere is not an error
    before = counters(rig.client)
    speeds = np.random.default_rng(3).uniform(-150.0, 150.0, 6)
    rig.client.send_speeds(speeds, NAMES, position=[NAN] * 6, effort=[INF] * 6)
    assert_still_uses(rig, speeds)
    assert counters(rig.client) == before


# ---------------------------------------------------------------------- names and lengths
def test_joint_state_whose_names_do_not_match_is_rejected(rig):
    client = rig.client
    speeds = good_speeds(rig, 4)
    rejected(client, 'joint_names',                   # one wheel missing
             lambda: client.publish_joint_state(NAMES[:5], speeds[:5]))
    rejected(client, 'joint_names',                   # one wheel renamed
             lambda: client.publish_joint_state(NAMES[:5] + ['rw_x'], speeds + 1.0))
    rejected(client, 'joint_names',                   # other joints only
             lambda: client.publish_joint_state(['j1', 'j2'], [1.0, 2.0]))
    rejected(client, 'joint_names', lambda: client.publish_joint_state([], []))
    assert_still_uses(rig, speeds)


def test_arrays_of_the_wrong_length_are_rejected(rig):
    client = rig.client
    speeds = good_speeds(rig, 5)
    rejected(client, 'wrong_length',                  # fewer velocities than names
             lambda: client.publish_joint_state(NAMES, speeds[:4]))
    rejected(client, 'wrong_length', lambda: client.publish_speed_array(speeds[:5]))
    rejected(client, 'wrong_length', lambda: client.publish_speed_array([*speeds, 1.0]))
    rejected(client, 'wrong_length', lambda: client.publish_speed_array([]))
    rejected(client, 'wrong_length', lambda: client.publish_enabled([1, 1, 0, 1, 1]))
    rejected(client, 'wrong_length', lambda: client.publish_enabled([1] * 7))
    assert client.get_parameters(['enabled'])['enabled'] == []
    assert_still_uses(rig, speeds)


# ---------------------------------------------------------------------- the envelope
@pytest.mark.parametrize('magnitude', [1.0, 10.0, 1e6, 1e300])
def test_torque_far_outside_the_envelope_is_scaled_along_its_direction(rig, magnitude):
    client = rig.client
    W = build_step(rig.cfg).array.W
    direction = np.array([-0.2, 0.9, 0.4]) / np.linalg.norm([-0.2, 0.9, 0.4])
    before = counters(client)[SCALED]
    n0 = len(client.diags)
    reply = client.command(magnitude * direction)
    util = reply['torque_utilization']
    assert util > 1.0 and math.isfinite(util)
    assert np.abs(reply.u).max() <= 0.2 * (1 + 1e-12)
    achieved = -(W @ reply.u)
    np.testing.assert_allclose(achieved / np.linalg.norm(achieved), direction, atol=1e-12)
    assert math.isclose(np.linalg.norm(achieved) * util, magnitude, rel_tol=1e-9)
    d = client.wait_diag(lambda d: d.count(SCALED) == before + 1, since=n0)
    assert d.level == WARN and 'outside the envelope' in d.message
    SENT[SCALED] += 1


#: a command near float max is either refused (nonfinite_output) or answered scaled
FLAGS = ('nonfinite_output', SCALED)


def count_flag(client, before):
    """Wait until one of :data:`FLAGS` went up by one since ``before``; book it in SENT."""
    def flag(d, k):
        return d.count(SCALED) if k == SCALED else d.rejected(k)

    d = client.wait_diag(lambda d: sum(flag(d, k) - before[k] for k in FLAGS) == 1, since=0)
    SENT.update({k: flag(d, k) - before[k] for k in FLAGS})


def test_torque_near_float_max_never_gives_a_nonfinite_command(rig):
    client = rig.client
    before = counters(client)
    client.publish_torque([1e308, -1e308, 1e308])
    reply = client.command([0.01, 0.0, 0.0])          # the node still answers
    assert np.all(np.isfinite(reply.u))
    count_flag(client, before)                        # dropped or scaled, but flagged


def test_torque_near_float_max_is_scaled_like_any_other(rig):
    client = rig.client
    W = build_step(rig.cfg).array.W
    before = counters(client)
    direction = np.array([1.0, -1.0, 1.0]) / math.sqrt(3.0)
    n_u = len(client.torques)
    client.publish_torque(1e308 * direction)
    reply = client.command([0.0, 0.0, 0.0])           # returns at the first of the two replies
    count_flag(client, before)
    # both answered (the flag's diagnostic may come before the second reply)
    assert client.spin_until(lambda: len(client.torques) >= n_u + 2)
    client.flush()
    assert len(client.torques) == n_u + 2
    u = client.torques[n_u]
    achieved = -(W @ u)
    assert np.linalg.norm(achieved) > 0.1
    np.testing.assert_allclose(achieved / np.linalg.norm(achieved), direction, atol=1e-9)
    assert reply is not None


# ---------------------------------------------------------------------- tach age
def test_tach_older_than_the_timeout_by_stamp_turns_feedback_off_with_warn(rig):
    client = rig.client
    before = counters(client)
    speeds = np.random.default_rng(6).uniform(-150.0, 150.0, 6)
    # accepted (neither in the future nor before an earlier stamp), but 5 s old: the step
    # never sees them, so the status's tach_age (their age) tells they arrived
    client.publish_joint_state(NAMES, speeds, client.stamp(-5.0))
    n_s = len(client.statuses)
    assert client.spin_until(
        lambda: any(s[FIELD['tach_age']] >= 5.0 for s in client.statuses[n_s:]),
        poll=lambda: client.publish_torque([0.0, 0.0, 0.0]), every=0.05)
    client.flush()
    torque_B = [0.05, 0.1, -0.05]
    n0 = len(client.diags)
    reply = client.command(torque_B)
    assert reply['tach_fresh'] == 0.0 and reply['tach_age'] >= 5.0
    assert reply['null_space_torque_norm'] == 0.0 and reply['null_space_scale'] == 0.0
    np.testing.assert_allclose(reply.u, core(rig.cfg, torque_B, speeds, fresh=False)[0],
                               rtol=0, atol=1e-12)
    assert np.abs(reply.u - core(rig.cfg, torque_B, speeds)[0]).max() > 1e-6   # feedback off
    d = client.wait_diag(lambda d: d.level == WARN, since=n0)
    assert 'no fresh wheel speeds: null-space feedback and momentum limiting off' in d.message
    assert counters(client) == before
    # fresh speeds turn the feedback back on
    speeds = good_speeds(rig, 7)
    assert assert_still_uses(rig, speeds)['null_space_torque_norm'] > 0.0


def test_tach_that_stops_goes_stale_after_the_timeout(rig):
    client = rig.client
    speeds = good_speeds(rig, 8)
    assert_still_uses(rig, speeds)
    n0 = len(client.statuses)
    assert client.spin_until(                         # tach_timeout is 2 s
        lambda: any(s[FIELD['tach_fresh']] == 0.0 for s in client.statuses[n0:]),
        timeout=8.0, poll=lambda: client.publish_torque([0.0, 0.0, 0.0]), every=0.05)
    client.flush()
    torque_B = [0.05, 0.1, -0.05]
    reply = client.command(torque_B)
    assert reply['tach_fresh'] == 0.0 and reply['tach_age'] > 2.0
    np.testing.assert_allclose(reply.u, core(rig.cfg, torque_B, speeds, fresh=False)[0],
                               rtol=0, atol=1e-12)
    assert client.wait_diag(lambda d: True).level == WARN


# ---------------------------------------------------------------------- stamps
def test_stamps_in_the_future_are_rejected(rig):
    client = rig.client
    speeds = good_speeds(rig, 9)
    rejected(client, 'future_stamp', lambda: client.publish_torque(
        [0.01, 0.0, 0.0], stamp=client.stamp(5.0)), command=True)
    rejected(client, 'future_stamp', lambda: client.publish_momentum(
        [0.1, 0.0, 0.0], stamp=client.stamp(5.0)))
    rejected(client, 'future_stamp', lambda: client.publish_feedforward(
        [0.1, 0.0, 0.0], stamp=client.stamp(5.0)))
    rejected(client, 'future_stamp', lambda: client.publish_joint_state(
        NAMES, speeds + 3.0, stamp=client.stamp(5.0)))
    assert_still_uses(rig, speeds)
    # within stamp_tolerance (0.1 s) of now: accepted
    reply = client.command([0.01, 0.0, 0.0], stamp=client.stamp(0.03))
    assert reply['mode'] == 1.0


def test_stamps_going_backwards_are_rejected(rig):
    client = rig.client
    client.command([0.01, 0.0, 0.0], stamp=client.stamp(0.0))
    rejected(client, 'stamp_backwards', lambda: client.publish_torque(
        [0.01, 0.0, 0.0], stamp=client.stamp(-1.0)), command=True)
    speeds = np.random.default_rng(10).uniform(-150.0, 150.0, 6)
    client.send_speeds(speeds, NAMES, stamp=client.stamp(0.0))
    rejected(client, 'stamp_backwards', lambda: client.publish_joint_state(
        NAMES, speeds + 2.0, stamp=client.stamp(-1.0)))
    assert_still_uses(rig, speeds)


# ---------------------------------------------------------------------- the QoS deadline
def test_tach_deadline_watchdog_turns_feedback_off(launch_fresh):
    rig = launch_fresh({**PARAMS, 'tach_timeout': 0.3, 'qos': {'tach_deadline': True}},
                       tach_deadline=0.2)
    client, cfg = rig.client, load_config(rig.params_file)
    # a publisher that offers no deadline does not match the node's subscription
    incompatible = []
    plain = client.node.create_publisher(
        JointState, 'wheel_speeds', QoSProfile(depth=10),
        event_callbacks=PublisherEventCallbacks(incompatible_qos=incompatible.append))
    assert client.spin_until(lambda: incompatible, timeout=10.0)
    assert plain.get_subscription_count() == 0, (
        client.node.get_node_names_and_namespaces(),
        [(i.node_name, i.qos_profile.deadline) for i in
         client.node.get_subscriptions_info_by_topic('wheel_speeds')], incompatible)
    assert client.spin_until(lambda: 'incompatible QoS' in rig.proc.output(), timeout=5.0)
    # the offering publisher's speeds are used ...
    speeds = np.random.default_rng(11).uniform(-150.0, 150.0, 6)
    client.send_speeds(speeds, NAMES)
    # ... until it falls silent for longer than the deadline
    d = client.wait_diag(lambda d: d.values['tach_deadline_missed'] == 'True')
    assert d.values['tach_age_s'] == 'none'          # no speeds since the deadline
    assert d.level == WARN and 'missed their QoS deadline' in d.message   # before a command
    torque_B = [0.05, 0.1, -0.05]
    n0 = len(client.diags)
    reply = client.command(torque_B)
    assert reply['tach_fresh'] == 0.0 and reply['null_space_torque_norm'] == 0.0
    np.testing.assert_allclose(reply.u, core(cfg, torque_B, speeds, fresh=False)[0], rtol=0,
                               atol=1e-12)
    # (a deadline event or timer tick between n0 and the step publishes a status of the
    # previous report, a zero-torque probe, first: wait for the status of this step)
    d = client.wait_diag(lambda d: d.level == WARN and 'mode' in d.values
                         and float(d.values['torque_utilization']) > 0.0, since=n0)
    assert 'no fresh wheel speeds' in d.message
    # speeds again: the watchdog clears
    client.send_speeds(speeds + 1.0, NAMES)
    reply = client.command(torque_B)
    assert reply['tach_fresh'] == 1.0
    np.testing.assert_allclose(reply.u, core(cfg, torque_B, speeds + 1.0)[0], rtol=0,
                               atol=1e-12)
    client.node.destroy_publisher(plain)


# ---------------------------------------------------------------------- robustness
def test_a_joint_state_with_a_repeated_wheel_name_is_rejected(rig):
    # the repeated name's last value must not win: which reading is the wheel's is unknown
    client = rig.client
    speeds = good_speeds(rig, 13)
    before = counters(client)['joint_names']
    n0 = len(client.diags)
    client.publish_joint_state(NAMES + ['rw_c'], list(speeds) + [99.0])
    client.flush()
    assert_still_uses(rig, speeds)                    # not rw_c = 99 rad/s
    d = client.wait_diag(lambda d: d.rejected('joint_names') == before + 1, since=n0)
    assert "wheel_speeds repeats the name(s) ['rw_c']" in d.message and d.level == ERROR
    SENT['joint_names'] += 1


def test_stale_speeds_at_the_momentum_limit_stop_holding_the_wheels(rig):
    # speeds older than tach_timeout must not hold the wheels at the limit indefinitely
    client, cfg = rig.client, rig.cfg
    torque_B = [0.05, 0.1, -0.05]
    free = core(cfg, torque_B)[0]
    # every wheel beyond its momentum limit, driven further out (distinct: a fingerprint)
    at_limit = np.sign(free) * cfg.h_max / cfg.inertia * (1.0 + 0.01 * np.arange(1, 7))
    client.send_speeds(at_limit, NAMES)
    held = client.command(torque_B)
    assert held['tach_fresh'] == 1.0 and held['saturated_wheels'] == 6.0
    assert np.abs(held.u).max() < np.abs(free).max() * 1e-9
    # no wheel has outward headroom, so the envelope at this state does not hold
    # the command: scaled along its direction (to zero), and counted as scaled
    assert held['scaled'] == 1.0 and held['state_envelope_valid'] == 1.0
    SENT[SCALED] += 1
    n0 = len(client.statuses)
    assert client.spin_until(                         # tach_timeout is 2 s
        lambda: any(s[FIELD['tach_fresh']] == 0.0 for s in client.statuses[n0:]),
        timeout=8.0, poll=lambda: client.publish_torque([0.0, 0.0, 0.0]), every=0.05)
    client.flush()
    stale = client.command(torque_B)
    assert stale['tach_fresh'] == 0.0 and stale['saturated_wheels'] == 0.0
    np.testing.assert_array_equal(stale.u, free)      # as if no speeds had come
    d = client.wait_diag(lambda d: d.values.get('tach_state') == 'stale')
    assert 'tachometer stale' in d.message and d.level == WARN


def test_a_nan_flood_gives_diagnostics_at_their_rate_not_one_per_message(launch_fresh):
    # a NaN flood must not send an ERROR /diagnostics per bad message (it would be ~470/s),
    # nor NaN alternating with outside- and inside-envelope commands, which changes the level
    # at every message, one per change (it would be 400 in 2 s at 5 Hz)
    client = launch_fresh(PARAMS).client          # diagnostics_rate_hz 5
    client.flush(quiet=0.3)
    good = ([10.0, -0.02, 0.03], [0.01, -0.02, 0.03])  # outside the envelope, inside
    n0, sent, start = len(client.diags), 0, time.monotonic()
    while time.monotonic() - start < 2.0:
        for k in range(4):
            client.publish_torque([NAN, 0.0, 0.0] if k % 2 == 0 else good[k // 2])
        sent += 4
        client.executor.spin_once(timeout_sec=0.01)
    during = client.diags[n0:]
    period_ns = 1e9 / 5.0
    span_ns = during[-1].t_ns - during[0].t_ns
    print(f'flood: {sent} commands in 2 s, {len(during)} /diagnostics in {span_ns * 1e-9:.2f} s')
    # bounded by the node's own stamps, not by the wall clock: one per period, plus two
    assert 0 < len(during) <= span_ns / period_ns + 2, [d.t_ns for d in during]
    # a period in which the loaded machine delivered no NaN may read WARN (the outside
    # commands); the level says what each period saw, so only "some ERROR" is certain
    assert any(d.level == ERROR for d in during)
    last = client.wait_diag(lambda d: d.level != ERROR)    # the flood is over: it clears
    assert last.rejected('nonfinite') > 0 and last.count(SCALED) > 0


def _sim_command(client, t_s, torque_B=(0.01, 0.0, 0.0), timeout=REPLY_TIMEOUT):
    """Set /clock to ``t_s`` and command with that stamp until the node answers."""
    stamp = Time(nanoseconds=int(t_s * 1e9)).to_msg()
    n_u, n_s = len(client.torques), len(client.statuses)

    def send():
        client.publish_clock(int(t_s * 1e9))
        client.publish_torque(torque_B, stamp)

    assert client.spin_until(lambda: len(client.torques) > n_u and len(client.statuses) > n_s,
                             timeout, poll=send, every=0.1), f'no answer at sim time {t_s} s'
    return client.statuses[-1]


def test_a_backward_sim_clock_jump_resets_stamps_and_tach(launch_fresh):
    # after /clock went back (simulator restart), stamped inputs must not be rejected as
    # stamp_backwards until the old high-water mark, nor silent tach read fresh
    client = launch_fresh({**PARAMS, 'use_sim_time': True}).client
    _sim_command(client, 100.0)
    client.publish_speed_array([10.0, 20.0, 30.0, 40.0, 50.0, 60.0])
    assert _sim_command(client, 100.1)[FIELD['tach_fresh']] == 1.0
    status = _sim_command(client, 10.0)                # the simulator restarts at 10 s
    assert status[FIELD['tach_fresh']] == 0.0         # the old speeds are not "fresh"
    t = [10.0]

    def tick():                                       # sim time runs: the timer ticks
        t[0] += 0.05
        client.publish_clock(int(t[0] * 1e9))

    assert client.spin_until(lambda: any(d.values.get('clock_jumps') == '1'
                                         for d in client.diags), 5.0, poll=tick, every=0.05)
    said = [d for d in client.diags if 'clock jumped back' in d.message]
    assert said and said[0].values['clock_jumps'] == '1'       # counted once
    assert said[0].rejected('stamp_backwards') == 0


# ---------------------------------------------------------------------- afterwards
def test_every_rejection_was_counted_by_kind_and_the_node_still_runs(rig):
    assert rig.proc.alive
    got = counters(rig.client)
    assert set(got) == set(INPUT_FAULTS) | {SCALED}
    for kind in got:
        assert got[kind] == SENT[kind], (kind, got, dict(SENT))
    speeds = good_speeds(rig, 12)
    assert_still_uses(rig, speeds)
    assert rig.client.nonfinite == []


@pytest.mark.parametrize('bad', ['nan', 'future stamp'])
def test_a_rejected_torque_command_does_not_stop_momentum_mode(launch_fresh, bad):
    # the control timer must not stop while the runtime stays in momentum mode: the speed
    # commands would stop
    rig = launch_fresh(PARAMS)
    client = rig.client
    rate = rig.params['control_rate_hz']
    n = len(client.speed_cmds)
    client.publish_momentum([0.0, 0.0, 0.1])
    assert client.spin_until(lambda: len(client.speed_cmds) > n + 5)
    if bad == 'nan':
        client.publish_torque([NAN, 0.0, 0.0])
    else:
        client.publish_torque([0.01, 0.0, 0.0], stamp=client.stamp(100.0))
    kind = 'nonfinite' if bad == 'nan' else 'future_stamp'
    assert client.spin_until(lambda: f'rejected {kind}' in rig.proc.output())
    n = len(client.speed_cmds)
    window = 1.0
    client.spin_until(lambda: False, timeout=window)
    assert len(client.speed_cmds) - n >= 0.5 * rate * window, len(client.speed_cmds) - n
