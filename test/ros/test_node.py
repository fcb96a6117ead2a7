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
``allocator_node`` over real DDS: its wheel commands are the core step's, bit for bit.

One node (config/six_wheel.yaml with named wheels) serves the module; the truth model is
``build_step(load_config(params_file))`` built from the same file, stepped with the same
torque and wheel speeds. Tests that change parameters put them back.
"""

import ast
import itertools
import math
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_harness import (allocate_domain_id, assert_clean_exit, core, FIELD, file_params,
                         run_node_to_exit, write_params)
from rw_allocator.config.config import config_from_parameters
from rw_allocator.config.params_file import load_config, load_params_file
from rw_allocator.control.step import StepInputs, StepState
from rw_allocator.runtime.allocator_runtime import build_step
from rw_allocator.runtime.state_file import encode_state
from rw_allocator.runtime.status import (INPUT_FAULTS, STATUS_FIELDS, STATUS_LABEL,
                                         status_values)
from rw_allocator.runtime.topics import ALLOCATION_STATUS
import yaml

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
SIX_FILE = ROOT / 'config' / 'six_wheel.yaml'
INVALID_FILE = ROOT / 'test' / 'data' / 'invalid_example.yaml'
SIX = file_params(SIX_FILE)
NAMES = ['rw_a', 'rw_b', 'rw_c', 'rw_d', 'rw_e', 'rw_f']
# The default array with named wheels, a speed separation to keep (the null-space target then
# goes through the least-distance problem) and a tach timeout that a slow CI machine cannot hit.
PARAMS = {**SIX, 'wheel_names': NAMES, 'tach_timeout': 5.0,
          'null_space': {**SIX['null_space'], 'min_speed_separation': 2.0}}
OK, WARN, ERROR = 0, 1, 2
TAU_MAX = 0.2


@pytest.fixture(scope='module')
def rig(launch):
    """Return the module's running node (with its client) and its configuration."""
    rig = launch(PARAMS)
    rig.cfg = load_config(rig.params_file)
    return rig


def config_with(rig, **changes):
    """Return the configuration of the node's file with some parameters changed."""
    values = load_params_file(rig.params_file)
    values.update(changes)
    return config_from_parameters(values)


def assert_matches_core(reply, cfg, torque_B, speeds=None):
    """Check that the node's wheel command and status equal the core step's (tach age aside)."""
    u, report = core(cfg, torque_B, speeds)
    assert reply.u.shape == u.shape
    np.testing.assert_allclose(reply.u, u, rtol=0.0, atol=1e-12)
    age = reply['tach_age']
    expect = np.array(status_values(report, age if speeds is not None else math.inf))
    np.testing.assert_allclose(reply.status, expect, rtol=0.0, atol=1e-12)
    if speeds is not None:
        assert reply['tach_fresh'] == 1.0 and 0.0 <= age < cfg.tach_timeout
        assert reply['tach_age_valid'] == 1.0
    else:                                 # no sentinel: 0 and its validity flag 0
        assert reply['tach_fresh'] == 0.0 and age == 0.0 and reply['tach_age_valid'] == 0.0
    return u, report


def random_speeds(rng, n=6):
    """Wheel speeds [rad/s] below the momentum limit, with a unique smallest gap."""
    return rng.uniform(-150.0, 150.0, n)


def unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.linalg.norm(v)


def set_enabled(rig, flags):
    """Set ``enabled`` through the plain SetParameters service and check it was taken."""
    res = rig.client.set_parameters([Parameter('enabled', Parameter.Type.BOOL_ARRAY,
                                               [bool(f) for f in flags])])
    assert res[0].successful, res[0].reason


def min_capacity(rig, wheels):
    """
    Smallest torque capacity [N m] of the enabled wheels, measured through the node.

    The smallest capacity of a zonotope is the distance to its nearest facet, reached along
    that facet's normal; the facet normals are the cross products of pairs of spin axes.
    """
    axes = np.asarray(rig.cfg.axes)
    caps = []
    for i, j in itertools.combinations(wheels, 2):
        d = unit(np.cross(axes[i], axes[j]))
        reply = rig.client.command(0.1 * d)
        caps.append(0.1 / reply['torque_utilization'])
    return min(caps)


# ---------------------------------------------------------------------- the core, bit for bit
def test_wheel_commands_equal_the_core_step(rig):
    rng = np.random.default_rng(20260517)
    client, cfg = rig.client, rig.cfg
    # before any wheel speeds: feed-forward only (this test runs first on the module's node)
    for torque_B in ([0.0, 0.0, 0.0], [0.1, -0.05, 0.02], *rng.normal(size=(4, 3)) * 0.2):
        assert_matches_core(client.command(torque_B), cfg, torque_B)
    # with fresh wheel speeds: feed-forward plus null-space feedback; commands inside and
    # outside the envelope (its smallest capacity is 8/3 * 0.2 = 0.533 N m)
    for _ in range(8):
        speeds = random_speeds(rng)
        client.send_speeds(speeds, NAMES)
        for scale in (0.01, 0.1, 0.5, 2.0):
            torque_B = scale * unit(rng.normal(size=3))
            assert_matches_core(client.command(torque_B), cfg, torque_B, speeds)


def test_wheel_speeds_array_is_the_same_input(rig):
    rng = np.random.default_rng(7)
    speeds = random_speeds(rng)
    rig.client.send_speeds(speeds, array=True)
    for torque_B in rng.normal(size=(3, 3)) * 0.1:
        assert_matches_core(rig.client.command(torque_B), rig.cfg, torque_B, speeds)


def test_joint_state_names_are_matched_in_any_order(rig):
    rng = np.random.default_rng(11)
    speeds = random_speeds(rng)
    torque_B = [0.05, -0.12, 0.07]
    # the order must matter, or this test would prove nothing
    other = core(rig.cfg, torque_B, speeds[::-1])[0]
    assert np.abs(other - core(rig.cfg, torque_B, speeds)[0]).max() > 1e-3
    for order in ([5, 4, 3, 2, 1, 0], list(rng.permutation(6))):
        rig.client.send_speeds(speeds, NAMES, order=order)
        assert_matches_core(rig.client.command(torque_B), rig.cfg, torque_B, speeds)
    # other joints in the same JointState are ignored
    speeds2 = speeds + 0.5 * np.arange(6)
    rig.client.send_speeds(speeds2, NAMES, order=[2, 0, 1, 3, 5, 4],
                           extra=[('gimbal', 1.0), ('antenna', 2.0)])
    assert_matches_core(rig.client.command(torque_B), rig.cfg, torque_B, speeds2)


def test_status_array_has_fixed_positions_and_a_short_label(rig):
    # the names are not repeated in every message, and the positions do not
    # depend on the wheel count (scalars only)
    rig.client.command([0.01, 0.0, 0.0])
    assert rig.client.status_labels[-1] == STATUS_LABEL == 'status'
    assert len(rig.client.statuses[-1]) == len(STATUS_FIELDS)
    assert ALLOCATION_STATUS == 'allocation_status'


def test_feedforward_is_added_until_it_times_out(rig):
    client = rig.client
    speeds = random_speeds(np.random.default_rng(3))
    client.send_speeds(speeds, NAMES)
    ff = np.array([0.02, -0.01, 0.03])
    client.publish_feedforward(ff)
    # synchronize: a zero command has zero utilization until the feed-forward is in
    n0 = len(client.statuses)
    assert client.spin_until(
        lambda: any(s[FIELD['torque_utilization']] > 0 for s in client.statuses[n0:]),
        poll=lambda: client.publish_torque([0, 0, 0]), every=0.05)
    client.flush()
    torque_B = np.array([0.1, 0.05, -0.02])
    reply = client.command(torque_B)
    np.testing.assert_allclose(reply.u, core(rig.cfg, torque_B + ff, speeds)[0], rtol=0,
                               atol=1e-12)
    # feedforward_timeout (0.5 s) later it is not added
    n1 = len(client.statuses)
    assert client.spin_until(
        lambda: any(s[FIELD['torque_utilization']] == 0 for s in client.statuses[n1:]),
        timeout=5.0, poll=lambda: client.publish_torque([0, 0, 0]), every=0.05)
    client.flush()
    assert_matches_core(client.command(torque_B), rig.cfg, torque_B, speeds)


def test_momentum_mode_speed_commands_equal_the_core(rig):
    client, cfg = rig.client, rig.cfg
    speeds = random_speeds(np.random.default_rng(5))
    client.send_speeds(speeds, NAMES)
    H = np.array([0.5, -0.3, 0.2])
    n_u, n_s, n_w = len(client.torques), len(client.statuses), len(client.speed_cmds)
    client.publish_momentum(H)
    assert client.spin_until(lambda: len(client.speed_cmds) >= n_w + 3
                             and len(client.statuses) >= n_s + 3)
    # leave momentum mode: a torque command switches back (the answer has mode 1)
    client.publish_torque([0.0, 0.0, 0.0])
    assert client.spin_until(lambda: client.statuses[-1][FIELD['mode']] == 1.0)
    client.flush(quiet=0.1)
    assert client.statuses[-1][FIELD['mode']] == 1.0
    # the truth model: the first tick starts from the measured momenta, the next from the
    # previous command (a constant command: zero torque)
    dt = 1.0 / cfg.control_rate_hz
    state = StepState()
    step = build_step(cfg)
    for k in range(3):
        u, state, report = step.step(StepInputs(momentum_B=H, wheel_speeds=speeds,
                                                tach_age=0.0, dt=dt), state)
        assert client.statuses[n_s + k][FIELD['mode']] == 2.0
        np.testing.assert_allclose(client.speed_cmds[n_w + k], report.speed_commands,
                                   rtol=0, atol=1e-12)
        np.testing.assert_allclose(client.torques[n_u + k], u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(build_step(cfg).array.W
                               @ (report.speed_commands * np.asarray(cfg.inertia)), H,
                               rtol=0, atol=1e-12)


# ---------------------------------------------------------------------- diagnostics
def test_diagnostics_levels_and_contents(rig):
    client, cfg = rig.client, rig.cfg
    client.send_speeds(random_speeds(np.random.default_rng(9)), NAMES)
    client.command([0.05, 0.02, -0.03])                   # well inside: OK
    d = client.wait_diag(lambda d: True)
    assert d.level == OK, d.message
    # named after the node, hardware_id = the wheel assembly
    assert d.name == '/allocator_node: allocation'
    assert d.hardware_id == 'reaction_wheel_assembly' and d.values['config_id'] == cfg.config_id
    assert d.values['law'] == 'linf' and d.values['rank'] == '3'
    assert d.values['enabled_wheels'] == ' '.join(NAMES)
    assert d.values['disabled_wheels'] == '' and d.values['lost_axes'] == '[]'
    assert d.values['mode'] == 'torque' and d.values['tach_deadline_missed'] == 'False'
    for kind in INPUT_FAULTS:
        assert int(d.values[f'rejected.{kind}']) >= 0
    assert 'rejected.out_of_envelope' not in d.values      # answered, not rejected
    before = int(d.values['scaled_commands'])
    client.command([2.0, 0.0, 0.0])                       # outside: WARN
    d = client.wait_diag(lambda d: d.level == WARN)
    assert 'outside the envelope' in d.message
    assert int(d.values['scaled_commands']) == before + 1
    n0 = len(client.diags)
    client.command_dropped(lambda: client.publish_torque([math.nan, 0.0, 0.0]))
    d = client.wait_diag(lambda d: d.level == ERROR, since=n0)   # rejected input: ERROR
    assert 'rejected input (nonfinite' in d.message
    client.command([0.05, 0.02, -0.03])
    assert client.wait_diag(lambda d: d.level == OK).rejected('nonfinite') == (
        d.rejected('nonfinite'))


def test_torque_outside_the_envelope_is_scaled_along_its_direction(rig):
    client, cfg = rig.client, rig.cfg
    W = build_step(cfg).array.W
    for scale in (1.0, 10.0, 1e3):
        torque_B = scale * unit([0.3, -0.8, 0.5])
        reply = client.command(torque_B)
        u, report = core(cfg, torque_B)
        np.testing.assert_allclose(reply.u, u, rtol=0, atol=1e-12)
        util = reply['torque_utilization']
        assert util > 1.0
        assert np.abs(reply.u).max() <= TAU_MAX * (1 + 1e-12)
        achieved = -(W @ reply.u)
        np.testing.assert_allclose(achieved, torque_B / util, rtol=1e-9, atol=1e-12)
        assert reply['unallocated_norm'] == pytest.approx(
            np.linalg.norm(torque_B - achieved), rel=1e-9)
        assert reply['scaled'] == 1.0


# ---------------------------------------------------------------------- wheel failure
def test_disabled_wheel_gets_exactly_zero_and_capacity_drops_to_five_eighths(rig):
    client = rig.client
    rng = np.random.default_rng(13)
    full = min_capacity(rig, range(6))
    assert math.isclose(full, 8.0 / 3.0 * TAU_MAX, rel_tol=1e-9)
    try:
        set_enabled(rig, [True] * 5 + [False])            # rw_f fails
        cfg5 = config_with(rig, enabled=[True] * 5 + [False])
        speeds = random_speeds(rng)
        client.send_speeds(speeds, NAMES, enabled=cfg5.enabled)
        for torque_B in (*(rng.normal(size=(4, 3)) * 0.2), [1.0, 1.0, 1.0]):
            reply = client.command(torque_B)
            assert reply.u[5] == 0.0                      # exactly
            assert_matches_core(reply, cfg5, torque_B, speeds)
        five = min_capacity(rig, range(5))
        assert math.isclose(five, 5.0 / 3.0 * TAU_MAX, rel_tol=1e-9)
        assert math.isclose(five / full, 5.0 / 8.0, rel_tol=1e-9)
        d = client.wait_diag(lambda d: d.values['disabled_wheels'] == 'rw_f')
        assert d.level == WARN and 'disabled: rw_f' in d.message
        assert d.values['enabled_wheels'] == 'rw_a rw_b rw_c rw_d rw_e'
        assert d.values['config_id'] == cfg5.config_id
    finally:
        set_enabled(rig, [True] * 6)
    assert client.command([0.0, 0.0, 0.1]).u[5] != 0.0


def test_wheel_enabled_topic_takes_effect_on_the_next_command(rig):
    client = rig.client
    speeds = random_speeds(np.random.default_rng(17))
    client.send_speeds(speeds, NAMES)
    try:
        client.publish_enabled([1, 1, 0, 1, 1, 1])
        client.wait_parameter('enabled', [True, True, False, True, True, True])
        cfg = config_with(rig, enabled=[True, True, False, True, True, True])
        torque_B = [0.1, 0.2, -0.1]
        reply = client.command(torque_B)
        assert reply.u[2] == 0.0
        assert_matches_core(reply, cfg, torque_B, speeds)
        d = client.wait_diag(lambda d: d.values['disabled_wheels'] == 'rw_c')
        assert d.level == WARN
    finally:
        client.publish_enabled([1] * 6)
        client.wait_parameter('enabled', [True] * 6)
    assert client.command([0.1, 0.2, -0.1]).u[2] != 0.0


@pytest.mark.parametrize('enabled, rank', [
    ([True, False, False, True, False, False], 2),    # rw_a, rw_d: both spin axes in xz
    ([True, False, False, False, False, False], 1),   # one wheel: one axis left
    ([False] * 6, 0),                                 # nothing left: everything unallocated
])
def test_lost_axes_allocate_what_is_reachable_and_report_error(rig, enabled, rank):
    client = rig.client
    speeds = random_speeds(np.random.default_rng(19))
    client.send_speeds(speeds, NAMES)                 # all wheels on: a unique fingerprint
    cfg = config_with(rig, enabled=enabled)
    assert cfg.active_rank == rank
    W = build_step(cfg).array.W
    off = ~np.asarray(enabled)
    try:
        set_enabled(rig, enabled)
        for torque_B in ([0.05, 0.05, 0.05], [0.0, 0.3, 0.0], [-1.0, 2.0, 0.5]):
            reply = client.command(torque_B)
            assert np.all(np.isfinite(reply.u))
            assert np.all(reply.u[off] == 0.0)
            assert np.abs(reply.u).max() <= TAU_MAX * (1 + 1e-12)
            u, _ = assert_matches_core(reply, cfg, torque_B, speeds)
            # nothing lands on a lost axis, and all of the command's part along it is
            # reported unallocated
            achieved = -(W @ reply.u)
            unallocated = np.asarray(torque_B) - achieved
            assert reply['unallocated_norm'] == pytest.approx(np.linalg.norm(unallocated),
                                                              rel=1e-9, abs=1e-12)
            for axis in cfg.lost_axes:
                assert abs(axis @ achieved) <= 1e-12
                assert math.isclose(axis @ unallocated, axis @ np.asarray(torque_B),
                                    abs_tol=1e-12)
        if rank == 2:                                  # in reach: allocated exactly
            reply = client.command([0.05, 0.0, 0.05])
            np.testing.assert_allclose(-(W @ reply.u), [0.05, 0.0, 0.05], atol=1e-12)
        d = client.wait_diag(lambda d: d.values['rank'] == str(rank))
        assert d.level == ERROR and f'{3 - rank} body axis(es) lost' in d.message
        lost = np.array(ast.literal_eval(d.values['lost_axes']))
        np.testing.assert_allclose(np.abs(lost), np.abs(np.asarray(cfg.lost_axes)),
                                   atol=1e-6)
        if rank == 2:
            np.testing.assert_allclose(np.abs(lost), [[0.0, 1.0, 0.0]], atol=1e-6)
        assert d.values['disabled_wheels'] == ' '.join(
            n for n, e in zip(NAMES, enabled) if not e)
    finally:
        set_enabled(rig, [True] * 6)


# ---------------------------------------------------------------------- process life
def test_sigint_stops_the_node_cleanly_even_in_momentum_mode(launch_fresh):
    rig = launch_fresh(PARAMS)
    client = rig.client
    n_w = len(client.speed_cmds)
    client.publish_momentum([0.2, 0.1, 0.0])          # the 50 Hz control timer runs
    assert client.spin_until(lambda: len(client.speed_cmds) >= n_w + 2)
    out = assert_clean_exit(rig.proc)
    assert '6 wheels (6 enabled, rank 3)' in out


@pytest.mark.parametrize('delay_ms', [0, 1, 3, 7])
def test_sigint_while_messages_are_arriving_exits_cleanly(launch_fresh, delay_ms):
    # SIGINT lands while the node takes messages and builds wait sets: rclpy's handler shuts
    # the context down from another thread; neither may end in a traceback
    rig = launch_fresh(PARAMS)
    client = rig.client
    client.publish_momentum([0.2, 0.1, 0.0])
    for _ in range(100):
        client.publish_torque([0.01, 0.0, 0.0])
    client.spin_until(lambda: False, timeout=delay_ms * 1e-3)
    assert_clean_exit(rig.proc)


@pytest.fixture(scope='module')
def spare_domain():
    """Return a domain of its own for nodes that must refuse to start."""
    return allocate_domain_id('rw_allocator invalid parameter files')


@pytest.mark.parametrize('name, content, names', [
    # the repository's negative example: every reason, the rclpy range checks included
    ('invalid_example', None, ['wheel_axes', 'max_torque', 'max_momentum', 'allocation_law',
                               'blend_k', 'tach_timeout', 'qos.depth']),
    ('rclpy range', {'blend_k': 1.5}, ['blend_k']),
    ('rclpy type', {'symmetric': {'count': 6.5}}, ['symmetric.count']),
    ('rank 2 axes', {'wheel_axes': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, 0.0]},
     ['wheel_axes']),
    ('NaN in an array', {'max_momentum': [4.0, math.nan]}, ['max_momentum']),
    ('negative limit', {'max_torque': [-0.2]}, ['max_torque']),
    # the step refused it after the checks passed: a traceback and exit 1
    ('inertia ratio', {'wheel_inertia': [1.0] * 5 + [1e-10]}, ['wheel_inertia']),
    ('lengths', {'wheel_names': ['a', 'b']}, ['wheel_names']),
    ('YAML syntax', 'allocator_node:\n  ros__parameters:\n    max_torque: [0.2\n',
     ['params file']),
    ('missing file', 'missing', ['params file']),
])
def test_invalid_params_file_exits_nonzero_with_one_error_line(
        tmp_path, spare_domain, name, content, names):
    path = tmp_path / 'params.yaml'
    if content is None:
        path = INVALID_FILE
    elif content == 'missing':
        path = tmp_path / 'no_such_file.yaml'
    elif isinstance(content, str):
        path.write_text(content, encoding='utf-8')
    else:
        write_params(path, content)
    run = run_node_to_exit(path, spare_domain)
    out = run.stdout + run.stderr
    assert run.returncode == 2, out
    assert 'Traceback' not in out, out
    ours = [line for line in out.splitlines() if line.startswith('allocator_node: error: ')]
    assert len(ours) == 1, out
    # rcl itself logs one line before it gives up on a file it cannot parse
    others = [line for line in out.splitlines() if line.strip() and line not in ours
              and not line.endswith('[rcl]: Failed to parse global arguments')]
    assert others == [], out
    for param in names:
        assert param in ours[0], (param, ours[0])


@pytest.mark.parametrize('state, word', [
    (b'', 'empty file'),                                               # torn at byte 0
    (encode_state({'enabled': [True] * 5 + [False]})[:40], 'not valid JSON'),  # torn
    (encode_state({'enabled': [True] * 5 + [False]}).replace(b'false', b'true '),
     'checksum mismatch'),                                             # edited by hand
    (encode_state({'enabled': [True] * 4}), 'enabled must have 0 or 6 values'),  # other array
], ids=['empty', 'torn', 'edited', 'other wheels'])
def test_an_invalid_state_file_refuses_startup_with_one_error_line(
        tmp_path, spare_domain, state, word):
    # a file that cannot be trusted must not configure the wheels
    path = tmp_path / 'state.json'
    path.write_bytes(state)
    run = run_node_to_exit(write_params(tmp_path / 'params.yaml',
                                        {**SIX, 'state_file': str(path)}), spare_domain)
    out = run.stdout + run.stderr
    assert run.returncode == 2 and 'Traceback' not in out, out
    (line,) = [x for x in out.splitlines() if x.startswith('allocator_node: error: ')]
    assert line.startswith(f'allocator_node: error: invalid state_file: {path}: '), line
    assert word in line and 'remove the file to start from the parameters alone' in line


# ---------------------------------------------------------------------- outputs and names
def test_wheel_commands_carry_the_command_stamp_and_names(rig):
    client, cfg = rig.client, rig.cfg
    client.flush()
    for k, torque_B in enumerate(([0.05, 0.0, 0.01], [0.0, -0.1, 0.02])):
        stamp = client.stamp(-0.001 * (2 - k))
        n = len(client.wheel_commands)
        reply = client.command(torque_B, stamp=stamp)
        assert client.spin_until(lambda: len(client.wheel_commands) > n)
        t_ns, names, effort, velocity = client.wheel_commands[n]
        assert t_ns == stamp.sec * 10 ** 9 + stamp.nanosec       # paired by stamp
        assert names == NAMES and velocity.size == 0
        np.testing.assert_array_equal(effort, reply.u)
    # a zero stamp: stamped with the receive time instead
    n = len(client.wheel_commands)
    before = client.node.get_clock().now().nanoseconds
    client.command([0.01, 0.0, 0.0])
    assert client.spin_until(lambda: len(client.wheel_commands) > n)
    assert client.wheel_commands[n][0] >= before - int(cfg.stamp_tolerance * 1e9)


def test_status_by_name_wheels_and_torque_vectors(rig):
    from geometry_msgs.msg import Vector3Stamped
    from sensor_msgs.msg import JointState
    client, cfg = rig.client, rig.cfg
    got = {t: [] for t in ('allocation_fields', 'wheel_status', 'commanded_torque',
                           'achieved_torque', 'unallocated_torque')}
    subs = [client.node.create_subscription(JointState, t, got[t].append, 10)
            for t in ('allocation_fields', 'wheel_status')]
    subs += [client.node.create_subscription(Vector3Stamped, t, got[t].append, 10)
             for t in ('commanded_torque', 'achieved_torque', 'unallocated_torque')]
    assert client.spin_until(lambda: all(s.get_publisher_count() for s in subs))
    # each end sees the match on its own: zero commands until the node serves every one
    assert client.spin_until(lambda: all(got.values()),
                             poll=lambda: client.publish_torque([0.0, 0.0, 0.0]), every=0.1)
    client.flush()
    speeds = random_speeds(np.random.default_rng(31))
    client.send_speeds(speeds, NAMES)
    torque_B = np.array([2.0, -0.5, 0.3])              # outside: something is unallocated
    stamp = client.stamp()
    reply = client.command(torque_B, stamp=stamp)

    def ours(topic):                                  # the message of this command, by stamp
        return next((m for m in got[topic] if (m.header.stamp.sec, m.header.stamp.nanosec)
                     == (stamp.sec, stamp.nanosec)), None)

    assert client.spin_until(lambda: all(ours(t) is not None for t in got))
    got = {t: [ours(t)] for t in got}
    u, report = core(cfg, torque_B, speeds)
    fields = got['allocation_fields'][0]
    assert list(fields.name) == [f.name for f in STATUS_FIELDS]
    np.testing.assert_array_equal(np.array(fields.position), reply.status)
    ws = got['wheel_status'][0]
    assert list(ws.name) == NAMES
    np.testing.assert_allclose(ws.position, u / np.asarray(cfg.tau_max), rtol=1e-12)
    np.testing.assert_allclose(ws.velocity, np.asarray(cfg.inertia) * speeds
                               / np.asarray(cfg.h_max), rtol=1e-12)
    np.testing.assert_allclose(ws.effort, report.null_space_torque, rtol=0, atol=1e-12)
    for topic, expect in (('commanded_torque', report.torque_B),
                          ('achieved_torque', report.achieved_torque_B),
                          ('unallocated_torque', report.unallocated_torque_B)):
        msg = got[topic][0]
        assert msg.header.frame_id == 'body'
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (stamp.sec, stamp.nanosec)
        np.testing.assert_allclose([msg.vector.x, msg.vector.y, msg.vector.z], expect,
                                   rtol=0, atol=1e-12)
    for s in subs:
        client.node.destroy_subscription(s)


def test_reset_counters_returns_the_counts_and_zeroes_them(rig):
    from std_srvs.srv import Trigger
    client = rig.client
    client.command([2.0, 0.0, 0.0])                       # one more scaled command
    client.command_dropped(lambda: client.publish_torque([math.nan, 0.0, 0.0]))
    d = client.wait_diag(lambda d: int(d.values['scaled_commands']) > 0
                         and d.rejected('nonfinite') > 0)
    srv = client.node.create_client(Trigger, 'allocator_node/reset_counters')
    resp = client.call(srv, Trigger.Request())
    assert resp.success
    counts = dict(item.split(': ') for item in resp.message.split(', '))
    assert int(counts['scaled_commands']) >= int(d.values['scaled_commands'])
    assert int(counts['rejected.nonfinite']) >= d.rejected('nonfinite')
    client.command([0.01, 0.0, 0.0])
    d = client.wait_diag(lambda d: int(d.values['scaled_commands']) == 0)
    assert all(d.rejected(kind) == 0 for kind in INPUT_FAULTS)
    client.node.destroy_client(srv)


def test_a_namespace_with_the_shipped_config_works(launch_fresh):
    # the shipped file applies under any namespace (keyed /**:)
    from ros_harness import AllocatorClient, NodeProcess
    import tempfile
    client = AllocatorClient(allocate_domain_id('namespace sc1'), namespace='/sc1')
    log = Path(tempfile.mkdtemp()) / 'node.log'
    proc = NodeProcess(SIX_FILE, client.domain_id, log, ros_args=['-r', '__ns:=/sc1'])
    try:
        client.wait_for_node(proc)
        cfg = load_config(SIX_FILE)
        torque_B = [0.1, -0.05, 0.02]
        np.testing.assert_allclose(client.command(torque_B).u, core(cfg, torque_B)[0],
                                   rtol=0, atol=1e-12)
        d = client.wait_diag(lambda d: True)
        assert d.name == '/sc1/allocator_node: allocation'
        assert_clean_exit(proc)
    finally:
        proc.kill()
        client.close()


@pytest.mark.parametrize('ros_args', [
    [],                                   # no file at all
    ['-r', '__ns:=/sc1'],                 # a namespace and no file
    ['-p', 'symmetric.axis:=z', '-p', 'symmetric.elevation_deg:=30.0'],   # shape, no array
], ids=['no file', 'namespace, no file', 'symmetric shape only'])
def test_no_geometry_given_refuses_to_start_with_one_line(spare_domain, ros_args):
    run = run_node_to_exit(None, spare_domain, ros_args=ros_args)
    out = run.stdout + run.stderr
    assert run.returncode == 2, out
    lines = [line for line in out.splitlines() if line.strip()]
    assert lines == ['allocator_node: error: no wheel geometry given (wheel_axes or '
                     'symmetric.count): pass a params file keyed /**: or <node name>: '
                     '(config/six_wheel.yaml)'], out


def test_a_file_keyed_by_the_node_name_still_gives_the_geometry(tmp_path, launch_fresh):
    path = tmp_path / 'named.yaml'
    path.write_text(yaml.safe_dump({'allocator_node': {'ros__parameters': SIX}}),
                    encoding='utf-8')
    from ros_harness import AllocatorClient, NodeProcess
    client = AllocatorClient(allocate_domain_id('named file'))
    proc = NodeProcess(path, client.domain_id, tmp_path / 'node.log')
    try:
        client.wait_for_node(proc)
        assert_clean_exit(proc)
    finally:
        proc.kill()
        client.close()


def test_sigint_stops_the_node_cleanly(launch_fresh):
    # the stop is seen at once (the signal wakes the executor); how fast is a bench figure
    rig = launch_fresh(PARAMS)
    assert_clean_exit(rig.proc)


def test_each_rejection_kind_has_its_own_log_throttle(launch_fresh):
    # one shared call site hid the second kind for a second
    rig = launch_fresh(PARAMS)
    client = rig.client
    client.command_dropped(lambda: client.publish_torque([math.nan, 0.0, 0.0]))
    client.command_dropped(lambda: client.publish_torque([0.0, 0.0, 0.0],
                                                         stamp=client.stamp(100.0)))
    assert client.spin_until(lambda: 'rejected future_stamp' in rig.proc.output())
    assert 'rejected nonfinite' in rig.proc.output()


def test_a_late_status_subscriber_is_served_at_once(launch_fresh):
    # the "has subscribers" flags are cached (not asked on every step): the publisher's
    # matched event refreshes them, so a late subscriber does not wait for a diagnostics tick
    # (0.05 Hz here: the first tick is 20 s after the start, long after this test's end)
    from geometry_msgs.msg import Vector3Stamped
    from sensor_msgs.msg import JointState
    from rclpy.qos import QoSProfile
    rig = launch_fresh({**PARAMS, 'diagnostics_rate_hz': 0.05})
    client = rig.client
    client.command([0.01, 0.0, 0.0])                  # answered: nobody listens to these yet
    wheels, vectors = [], []
    subs = [client.node.create_subscription(JointState, 'wheel_status', wheels.append,
                                            QoSProfile(depth=10)),
            client.node.create_subscription(Vector3Stamped, 'achieved_torque', vectors.append,
                                            QoSProfile(depth=10))]
    assert client.spin_until(lambda: all(s.get_publisher_count() >= 1 for s in subs))
    # the node's side of the match follows: the command again every 0.1 s until it serves both
    torque_B = [0.05, -0.02, 0.01]
    assert client.spin_until(lambda: wheels and vectors,
                             poll=lambda: client.publish_torque(torque_B), every=0.1)
    cfg = load_config(rig.params_file)
    _, report = core(cfg, torque_B)
    v = vectors[-1].vector
    np.testing.assert_allclose([v.x, v.y, v.z], report.achieved_torque_B, rtol=0, atol=1e-12)
    assert wheels[-1].name == NAMES
