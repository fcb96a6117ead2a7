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
Live reconfiguration of ``allocator_node`` through its parameter services, over real DDS.

SetParameters sets one parameter at a time (each must make a valid configuration with the
others as they are); SetParametersAtomically validates the whole request at once. Whatever
is rejected leaves the node on its old configuration: the next command still equals the old
core step. The module's node starts from a file written with YAML integers where doubles are
meant; after every test the file's configuration is put back atomically.
"""

import math

import numpy as np
import pytest
from rcl_interfaces.msg import ParameterType
from ros_harness import assert_clean_exit, FIELD, param
from rw_allocator.config.config import config_from_parameters
from rw_allocator.config.params_file import load_config, load_params_file
from rw_allocator.config.table import MAGIC_ELEVATION_DEG
from rw_allocator.control.step import StepInputs, StepState
from rw_allocator.geometry.wheel_array import WheelArray
from rw_allocator.runtime.allocator_runtime import build_step
from rw_allocator.runtime.state_file import read_state

pytestmark = pytest.mark.ros

NAMES = ['rw1', 'rw2', 'rw3', 'rw4', 'rw5', 'rw6']
# Six wheels with integer axes and integer limits and rates, as a YAML file may write them.
PARAMS = {
    'wheel_names': NAMES,
    'wheel_axes': [1, 0, 0, 0, 1, 0, 0, 0, 1, 1, 1, 1, 1, -1, 0, 0, 1, -1],
    'max_torque': [0.2, 0.2, 0.25, 0.2, 0.15, 0.2],
    'max_momentum': [4],
    'wheel_inertia': [0.02],
    'enabled': [True] * 6,
    'control_rate_hz': 50,
    'tach_timeout': 5,
    'null_space': {'gain': 1},
}
SYMMETRIC_AXES = [float(x) for x in
                  np.ravel(WheelArray.symmetric(6, MAGIC_ELEVATION_DEG, axis='x').axes)]
FOUR = {                                   # a four-wheel pyramid: a different wheel count
    'wheel_names': ['p1', 'p2', 'p3', 'p4'],
    'wheel_axes': [float(x) for x in
                   np.ravel(WheelArray.symmetric(4, MAGIC_ELEVATION_DEG, axis='z').axes)],
    'max_torque': [0.1, 0.1, 0.1, 0.1],
    'enabled': [True] * 4,
}


def file_values():
    """Return the node's file as flat, validated values (integers turned into doubles)."""
    cfg = config_from_parameters({
        k: v for k, v in PARAMS.items() if k != 'null_space'} | {'null_space.gain': 1.0})
    return cfg.parameters()


#: What the tests change, as the file has it: put back after every test.
RESET = ('wheel_names', 'wheel_axes', 'max_torque', 'max_momentum', 'wheel_inertia', 'enabled',
         'blend_k', 'allocation_law', 'control_rate_hz', 'symmetric.count')


@pytest.fixture(scope='module')
def rig(launch):
    """Return the module's running node and the configuration of its file."""
    rig = launch(PARAMS)
    rig.cfg = load_config(rig.params_file)
    return rig


@pytest.fixture(autouse=True)
def restore(rig):
    """Put the file's configuration back after each test, atomically."""
    yield
    values = file_values()
    res = rig.client.set_parameters_atomically([param(k, list(values[k]) if isinstance(
        values[k], tuple) else values[k]) for k in RESET])
    assert res.successful, res.reason


def config_with(**changes):
    """Return the file's configuration with some parameters changed."""
    values = dict(file_values())
    values.update(changes)
    return config_from_parameters(values)


def expect(cfg, torque_B, speeds):
    """Return the core step's wheel torques for a torque and fresh wheel speeds."""
    inputs = StepInputs(torque_B=np.asarray(torque_B, float), tach_age=0.0,
                        wheel_speeds=None if speeds is None else np.asarray(speeds, float))
    return build_step(cfg).step(inputs, StepState())[0]


def check_command(rig, cfg, speeds, torque_B=(0.03, -0.08, 0.05)):
    """Send a command and compare the answer with the core step of ``cfg``."""
    reply = rig.client.command(torque_B)
    assert reply.u.size == cfg.n
    np.testing.assert_allclose(reply.u, expect(cfg, torque_B, speeds), rtol=0, atol=1e-12)
    return reply


def fresh_speeds(rig, seed, names=NAMES):
    """Send random wheel speeds and wait until the node uses them."""
    speeds = np.random.default_rng(seed).uniform(-100.0, 100.0, len(names))
    rig.client.send_speeds(speeds, names)
    return speeds


# ---------------------------------------------------------------------- start-up
def test_integer_lists_in_the_file_are_taken_as_doubles(rig):
    client = rig.client
    names = ['wheel_axes', 'max_momentum', 'control_rate_hz', 'tach_timeout',
             'null_space.gain']
    assert client.get_parameter_types(names) == [
        ParameterType.PARAMETER_DOUBLE_ARRAY, ParameterType.PARAMETER_DOUBLE_ARRAY,
        ParameterType.PARAMETER_DOUBLE, ParameterType.PARAMETER_DOUBLE,
        ParameterType.PARAMETER_DOUBLE]
    got = client.get_parameters(names)
    assert got['wheel_axes'] == [float(x) for x in PARAMS['wheel_axes']]
    assert got['max_momentum'] == [4.0] and got['control_rate_hz'] == 50.0
    assert all(isinstance(x, float) for x in got['wheel_axes'])
    speeds = fresh_speeds(rig, 1)
    check_command(rig, rig.cfg, speeds)


def test_string_and_bool_arrays_keep_their_types(rig):
    assert rig.client.get_parameter_types(['wheel_names', 'enabled']) == [
        ParameterType.PARAMETER_STRING_ARRAY, ParameterType.PARAMETER_BOOL_ARRAY]


# ---------------------------------------------------------------------- one at a time
def test_a_single_max_torque_change_is_safe_and_used_next(rig):
    speeds = fresh_speeds(rig, 2)
    res = rig.client.set_parameters([param('max_torque', [0.1])])
    assert res[0].successful, res[0].reason
    check_command(rig, config_with(max_torque=(0.1,)), speeds, (0.3, 0.1, -0.2))
    res = rig.client.set_parameters([param('max_torque', [0.3, 0.2, 0.1, 0.2, 0.3, 0.2])])
    assert res[0].successful, res[0].reason
    check_command(rig, config_with(max_torque=(0.3, 0.2, 0.1, 0.2, 0.3, 0.2)), speeds)


def test_a_single_enabled_change_is_safe_and_used_next(rig):
    speeds = fresh_speeds(rig, 3)
    flags = [True, True, True, True, False, True]
    res = rig.client.set_parameters([param('enabled', flags)])
    assert res[0].successful, res[0].reason
    reply = check_command(rig, config_with(enabled=tuple(flags)), speeds)
    assert reply.u[4] == 0.0


def test_a_live_axes_change_is_used_next(rig):
    speeds = fresh_speeds(rig, 4)
    res = rig.client.set_parameters([param('wheel_axes', SYMMETRIC_AXES)])
    assert res[0].successful, res[0].reason
    cfg = config_with(wheel_axes=tuple(SYMMETRIC_AXES))
    check_command(rig, cfg, speeds)
    d = rig.client.wait_diag(lambda d: d.values['config_id'] == cfg.config_id)
    assert d.values['rank'] == '3'
    # integers over the service too: stored as doubles
    axes = [0, 0, 1, 0, 1, 0, 1, 0, 0, 1, 1, 0, 0, 1, 1, 1, 0, 1]
    res = rig.client.set_parameters([param('wheel_axes', axes)])
    assert res[0].successful, res[0].reason
    assert rig.client.get_parameter_types(['wheel_axes']) == [
        ParameterType.PARAMETER_DOUBLE_ARRAY]
    check_command(rig, config_with(wheel_axes=tuple(float(x) for x in axes)), speeds)


def test_a_control_rate_change_sets_the_momentum_step(rig):
    client = rig.client
    res = client.set_parameters([param('control_rate_hz', 100)])     # an integer, too
    assert res[0].successful, res[0].reason
    cfg = config_with(control_rate_hz=100.0)
    step = build_step(cfg)
    # wheels at the L-inf distribution of H0, commanded to H0 plus a little: the first
    # momentum tick's torque is (h_cmd - h_measured) / dt, well inside the torque limits
    H0 = np.array([0.5, -0.2, 0.3])
    h0 = step.step(StepInputs(momentum_B=H0), StepState())[2].momentum_commands
    speeds = h0 / np.asarray(cfg.inertia)
    client.send_speeds(speeds, NAMES)
    H = H0 + np.array([0.002, 0.001, -0.001])
    u, _, _ = step.step(StepInputs(momentum_B=H, wheel_speeds=speeds, tach_age=0.0, dt=0.01),
                        StepState())
    u50, _, _ = step.step(StepInputs(momentum_B=H, wheel_speeds=speeds, tach_age=0.0,
                                     dt=0.02), StepState())
    assert np.abs(u / np.asarray(cfg.tau_max)).max() < 1.0 and np.abs(u - u50).max() > 1e-3
    n_u = len(client.torques)
    client.publish_momentum(H)
    assert client.spin_until(lambda: len(client.torques) > n_u)
    client.publish_torque([0.0, 0.0, 0.0])            # back to torque mode
    assert client.spin_until(lambda: client.statuses[-1][FIELD['mode']] == 1.0)
    client.flush(quiet=0.1)
    np.testing.assert_allclose(client.torques[n_u], u, rtol=0, atol=1e-12)


# ---------------------------------------------------------------------- the wheel count
def test_changing_the_wheel_count_needs_the_atomic_service(rig):
    client = rig.client
    speeds = fresh_speeds(rig, 5)
    change = [param(k, v) for k, v in FOUR.items()]
    # one at a time, each of them contradicts the five others still in force
    results = client.set_parameters(change)
    assert [r.successful for r in results] == [False] * 4
    for (name, _), r in zip(FOUR.items(), results):
        assert r.reason.startswith('invalid configuration: '), r.reason
    assert 'wheel_names must have 0 or 6 values' in results[0].reason
    assert 'wheel_names must have 0 or 4 values' in results[1].reason
    assert client.get_parameters(['wheel_names'])['wheel_names'] == NAMES
    check_command(rig, rig.cfg, speeds)                 # still the six wheels
    # all together: accepted, and the next command has four wheels
    res = client.set_parameters_atomically(change)
    assert res.successful, res.reason
    cfg4 = config_with(**{k: tuple(v) for k, v in FOUR.items()})
    check_command(rig, cfg4, None)                      # no speeds of these wheels yet
    speeds4 = fresh_speeds(rig, 6, FOUR['wheel_names'])
    check_command(rig, cfg4, speeds4)
    d = client.wait_diag(lambda d: d.values['config_id'] == cfg4.config_id)
    assert d.values['enabled_wheels'] == 'p1 p2 p3 p4'
    assert client.get_parameters(['wheel_names'])['wheel_names'] == FOUR['wheel_names']


EIGHT = {                                  # eight wheels: more than the file's six
    'wheel_names': [f'e{k}' for k in range(1, 9)],
    'wheel_axes': [float(x) for x in
                   np.ravel(WheelArray.symmetric(8, MAGIC_ELEVATION_DEG, axis='x').axes)],
    'max_torque': [0.2],
    'enabled': [True] * 8,
}


FIVE = {                                   # five wheels: one less, explicit axes
    'wheel_names': ['f1', 'f2', 'f3', 'f4', 'f5'],
    'wheel_axes': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, -1.0, 1.0, 1.0],
    'max_torque': [0.2],
    'enabled': [True] * 5,
}
SYMMETRIC_EIGHT = {                        # symmetric.count 8 with the default names
    'wheel_names': [], 'wheel_axes': [], 'symmetric.count': 8, 'max_torque': [0.2],
    'enabled': [],
}


@pytest.mark.parametrize('change', [EIGHT, FOUR, FIVE, SYMMETRIC_EIGHT],
                         ids=['6 to 8 wheels', '6 to 4 wheels', '6 to 5 wheels',
                              'symmetric.count 8'])
def test_a_wheel_count_change_after_commands_keeps_the_node_alive(rig, change):
    # after a command, the diagnostics timer read the old report against the
    # new wheels (IndexError in status.py) and the node died
    client = rig.client
    speeds = fresh_speeds(rig, 9)
    check_command(rig, rig.cfg, speeds)
    check_command(rig, rig.cfg, speeds, (0.3, 0.3, 0.3))     # a saturated facet too
    res = client.set_parameters_atomically([param(k, v) for k, v in change.items()])
    assert res.successful, res.reason
    cfg = config_with(**{k: tuple(v) if isinstance(v, list) else v for k, v in change.items()})
    # two diagnostics periods (5 Hz) against the new wheels, before any command of theirs
    start = len(client.diags)
    client.wait_diag(lambda d: d.values['config_id'] == cfg.config_id, since=start)
    second = client.wait_diag(lambda d: d.values['config_id'] == cfg.config_id,
                              since=len(client.diags))
    assert 'mode' not in second.values                  # no report of the old wheels
    assert second.values['enabled_wheels'] == ' '.join(cfg.wheel_names)
    assert rig.proc.alive, rig.proc.output()
    reply = check_command(rig, cfg, None)                # answered with the new length
    # the status keeps its positions whatever the wheel count
    assert reply.u.size == cfg.n and reply.status.size == len(FIELD)
    assert rig.proc.alive


# ---------------------------------------------------------------------- invalid changes
NAN = math.nan
INVALID = [
    # (parameters, a word the reason must contain)
    ([('max_torque', [0.2, 0.2])], 'max_torque'),                      # wrong length
    ([('max_momentum', [4.0, NAN, 4.0, 4.0, 4.0, 4.0])], 'max_momentum'),   # NaN inside
    ([('wheel_axes', [1.0, 0.0, 0.0] * 3 + [0.0, 1.0, 0.0] * 3)], 'span 3-D'),  # rank 2
    ([('wheel_axes', [NAN] + [1.0] * 17)], 'wheel_axes'),              # NaN inside
    ([('wheel_axes', [1.0] * 8)], 'wheel_axes'),                       # not 3 per wheel
    ([('max_torque', [-0.1])], 'max_torque'),                          # negative limit
    ([('max_momentum', [0.0])], 'max_momentum'),                       # zero limit
    ([('wheel_inertia', [0.02, -0.02, 0.02, 0.02, 0.02, 0.02])], 'wheel_inertia'),
    ([('enabled', [True] * 5)], 'enabled'),                            # wrong length
    ([('wheel_names', ['a', 'b', 'c', 'd', 'e', 'a'])], 'wheel_names'),   # repeated
    ([('allocation_law', 'minimax')], 'allocation_law'),               # not a choice
    ([('blend_k', 1.5)], 'blend_k'),                                   # rclpy's range
    # rclpy's own type check: its reason does not name the parameter (the result is the
    # request's only one, or in request order)
    ([('allocation_law', 3)], 'Wrong parameter type'),
    ([('qos.depth', 5)], 'qos.depth'),                                 # read-only
    ([('tach_timeout', 0.0)], 'tach_timeout'),                         # must be > 0
    # every rate and timeout has an upper bound, in rclpy's range and the core's
    ([('diagnostics_rate_hz', 1e6)], 'diagnostics_rate_hz'),           # took 99 % of a core
    ([('control_rate_hz', 1e4)], 'control_rate_hz'),
    ([('tach_timeout', 1e6)], 'tach_timeout'),
    ([('feedforward_timeout', 1e3)], 'feedforward_timeout'),
    ([('state_file', '/tmp/elsewhere.json')], 'state_file'),           # read-only
]


@pytest.mark.parametrize('service', ['plain', 'atomic'])
def test_invalid_changes_are_rejected_and_the_old_configuration_stays(rig, service):
    client = rig.client
    speeds = fresh_speeds(rig, 7)
    before = client.get_parameters(list(RESET))
    for change, word in INVALID:
        params = [param(k, v) for k, v in change]
        if service == 'plain':
            res = client.set_parameters(params)[0]
        else:                         # with a valid change along: nothing of it applies
            res = client.set_parameters_atomically([param('max_torque', [0.05]), *params])
        assert not res.successful, change
        assert word in res.reason, (change, res.reason)
        after = client.get_parameters(list(RESET))
        assert after.keys() == before.keys()
        for k in before:
            assert str(after[k]) == str(before[k]), (change, k)
        check_command(rig, rig.cfg, speeds)
    assert rig.proc.alive


def test_atomic_is_all_or_nothing_and_plain_is_one_by_one(rig):
    client = rig.client
    speeds = fresh_speeds(rig, 8)
    bad_axes = [1.0, 0.0, 0.0] * 3 + [0.0, 0.0, 1.0] * 3
    res = client.set_parameters_atomically([param('max_torque', [0.1]),
                                            param('wheel_axes', bad_axes)])
    assert not res.successful and 'wheel_axes' in res.reason
    assert client.get_parameters(['max_torque'])['max_torque'] == PARAMS['max_torque']
    check_command(rig, rig.cfg, speeds)
    results = client.set_parameters([param('max_torque', [0.1]),
                                     param('wheel_axes', bad_axes)])
    assert [r.successful for r in results] == [True, False]
    assert client.get_parameters(['max_torque'])['max_torque'] == [0.1]
    check_command(rig, config_with(max_torque=(0.1,)), speeds)


# ---------------------------------------------------------------------- near-singular
@pytest.mark.parametrize('eps', [
    1e-3, 1e-8,                     # three nearly coplanar wheels: ill-conditioned
    1e-10, 0.0,                     # at and below the rank tolerance: one axis lost
])
def test_nearly_coplanar_wheels_never_blow_up(rig, eps):
    # whatever the core decides for such an array (what it cannot represent it
    # refuses at validation), the node decides the same, and then never blows up
    client = rig.client
    speeds = fresh_speeds(rig, 22)
    change = {'wheel_names': ['a', 'b', 'c', 'd'],
              'wheel_axes': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 1.0, 1.0, eps, 0.0, 0.0, 1.0],
              'max_torque': [0.2], 'enabled': [True, True, True, False]}
    res = client.set_parameters_atomically([param(k, v) for k, v in change.items()])
    try:
        cfg = config_with(**{k: tuple(v) for k, v in change.items()})
    except ValueError as exc:                  # refused: with the core's reason, nothing kept
        assert not res.successful and res.reason == str(exc)
        check_command(rig, rig.cfg, speeds)
        return
    assert res.successful, res.reason
    rng = np.random.default_rng(21)
    for torque_B in rng.normal(size=(6, 3)) * rng.choice([0.01, 0.1, 1.0, 10.0], (6, 1)):
        reply = check_command(rig, cfg, None, torque_B)
        assert np.all(np.isfinite(reply.u)) and np.all(np.isfinite(reply.status))
        assert np.abs(reply.u).max() <= 0.2 * (1 + 1e-12) and reply.u[3] == 0.0
    d = client.wait_diag(lambda d: d.values['config_id'] == cfg.config_id)
    assert d.values['rank'] == str(cfg.active_rank)
    assert (d.level == 2) == (cfg.active_rank < 3)


def test_file_values_match_the_loader(rig):
    assert load_params_file(rig.params_file)['max_momentum'] == [4]
    assert rig.cfg == config_with()


# ---------------------------------------------------------------------- state_file
def test_runtime_changes_survive_a_restart_through_the_state_file(launch_fresh, tmp_path):
    # a wheel disabled at run time must stay disabled after a restart
    state = tmp_path / 'state.json'
    params = {**PARAMS, 'state_file': str(state)}
    rig = launch_fresh(params)
    assert 'nothing saved yet' in rig.proc.output()
    flags = [True, True, False, True, True, True]
    rig.client.publish_enabled([1, 1, 0, 1, 1, 1])              # the topic
    rig.client.wait_parameter('enabled', flags)
    res = rig.client.set_parameters([param('max_torque', [0.15])])  # the service
    assert res[0].successful, res[0].reason
    assert read_state(state) == {'enabled': flags, 'max_torque': [0.15]}
    assert_clean_exit(rig.proc)
    again = launch_fresh(params)                                # same parameter file
    log = again.proc.output()
    assert ('re-applied the saved runtime changes: enabled=[True, True, '
            'False, True, True, True], max_torque=[0.15]') in log, log
    got = again.client.get_parameters(['enabled', 'max_torque', 'control_rate_hz'])
    assert got == {'enabled': flags, 'max_torque': [0.15], 'control_rate_hz': 50.0}
    reply = check_command(again, config_with(enabled=tuple(flags), max_torque=(0.15,)), None)
    assert reply.u[2] == 0.0                                   # still failed


# ---------------------------------------------------------------------- GNC integration
def test_config_topic_is_latched_and_follows_every_accepted_change(rig):
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile
    from rw_allocator.runtime.config_topic import config_from_yaml
    from std_msgs.msg import String
    client = rig.client
    got = []
    sub = client.node.create_subscription(
        String, 'allocator_node/config', got.append,
        QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL))
    # a late subscriber gets the configuration in force (the one kept message)
    assert client.spin_until(lambda: got, 10.0)
    cfg, node = config_from_yaml(got[-1].data)
    assert node == '/allocator_node' and cfg.config_id == rig.cfg.config_id
    try:
        assert client.set_parameters([param('max_torque', [0.1])])[0].successful
        expect = config_with(max_torque=(0.1,))
        assert client.spin_until(lambda: config_from_yaml(got[-1].data)[0].config_id
                                 == expect.config_id)
        # a refused change publishes nothing
        n = len(got)
        assert not client.set_parameters([param('max_torque', [-1.0])])[0].successful
        client.flush()
        assert len(got) == n
    finally:
        client.node.destroy_subscription(sub)


def test_declared_ranges_only_where_both_bounds_are_finite():
    # "> 0" parameters must not be declared [0, 1.8e308] (useless rqt sliders)
    from rw_allocator.config.table import PARAMETERS
    from rw_allocator.ros.allocator_node import descriptor
    for spec in PARAMETERS:
        d = descriptor(spec)
        ranges = list(d.floating_point_range) + list(d.integer_range)
        finite = (not spec.is_array and spec.min is not None and spec.max is not None
                  and math.isfinite(spec.min) and math.isfinite(spec.max))
        assert len(ranges) == (1 if finite else 0), spec.name
        for r in ranges:
            assert (r.from_value, r.to_value) == (spec.min, spec.max), spec.name
        assert ')., range' not in d.description, spec.name
    # one-sided bounds (a "> 0" time, a ">= 3" count) declare no range at all
    from rw_allocator.config.table import ParamSpec
    gt0 = ParamSpec('a_time', 'double', 1.0, 's', 'A time.', min=0.0, exclusive_min=True)
    ge3 = ParamSpec('a_count', 'integer', 6, '', 'A count.', min=3)
    assert list(descriptor(gt0).floating_point_range) == []
    assert list(descriptor(ge3).integer_range) == []
    assert descriptor(ge3).description.count('3') == 1      # the range text once


def test_use_sim_time_can_be_set_on_an_active_node(launch_fresh):
    # rclpy's own parameters pass by the runtime, which would refuse "unknown parameter(s)"
    rig = launch_fresh(PARAMS)
    client = rig.client
    sim_ns = 1_000 * 1_000_000_000                    # far from the wall clock
    res = client.set_parameters([param('use_sim_time', True)])
    assert res[0].successful, res[0].reason
    assert client.get_parameters(['use_sim_time'])['use_sim_time'] is True
    client.publish_clock(sim_ns)
    assert client.spin_until(lambda: client.pub_clock.get_subscription_count() >= 1)

    def on_sim_time():
        client.publish_clock(sim_ns)
        n = len(client.wheel_commands)
        client.command([0.01, 0.0, 0.0])              # stamp 0: stamped at receive time
        client.spin_until(lambda: len(client.wheel_commands) > n)
        return abs(client.wheel_commands[-1][0] - sim_ns) < 1_000_000_000
    assert client.spin_until(on_sim_time, 10.0)
    # the switch to ROS time is a clock change: handled (counted) once; the diagnostics
    # timer runs on the simulation clock (advanced here at the wall rate)
    t = [sim_ns]

    def advance():
        t[0] += 100_000_000
        client.publish_clock(t[0])
    found = client.spin_until(lambda: next((d for d in client.diags
                                            if d.count('clock_jumps') >= 1), None),
                              10.0, poll=advance, every=0.1)
    assert found is not None, client.diags[-1:]
    assert found.count('clock_jumps') == 1 and sim_ns <= found.t_ns <= t[0]
