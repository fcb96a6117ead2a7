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
Real wheels over real DDS: the wheel-limit, target and health parameters, topics and outputs.

The node runs as its own process (the installed executable with a params file); the
reference for every answer is the allocation step of the same configuration called in this
process. The health test closes the loop here: a wheel plant integrates the applied torque
(Basilisk's limiting) of every answer, except one stuck wheel.
"""

import math

import numpy as np
import pytest
from rclpy.qos import QoSProfile
from ros_harness import FIELD, param
from rw_allocator.config.config import config_from_parameters
from rw_allocator.config.params_file import load_config
from rw_allocator.control.step import StepInputs, StepState
from rw_allocator.control.wheel_limits import applied_torque, torque_bounds
from rw_allocator.runtime.allocator_runtime import build_step
from rw_allocator.runtime.state_file import read_state
from sensor_msgs.msg import JointState

pytestmark = pytest.mark.ros

NAMES = ['rw1', 'rw2', 'rw3', 'rw4', 'rw5', 'rw6']
PARAMS = {
    'wheel_names': NAMES,
    'wheel_axes': [1, 0, 0, 0, 1, 0, 0, 0, 1, 1, 1, 1, 1, -1, 0, 0, 1, -1],
    'max_torque': [0.2],
    'max_momentum': [4.0],
    'wheel_inertia': [0.02],
    'control_rate_hz': 50.0,
    'tach_timeout': 5.0,
    'null_space': {'gain': 1.0},
}
SPEEDS = np.array([12.0, -30.0, 45.0, -5.0, 60.0, -71.0])      #: [rad/s], unique gaps
TORQUE_B = (0.03, -0.08, 0.05)                                 #: [N m]


class Extra:
    """The real-wheel topics of one client: speed targets out, bounds and health in."""

    def __init__(self, client):
        node = client.node
        self.client = client
        qos = QoSProfile(depth=50)
        self.targets = node.create_publisher(JointState, 'wheel_speed_targets', qos)
        self.bounds, self.health = [], []
        self.subs = [
            node.create_subscription(JointState, '/allocator_node/wheel_bounds',
                                     self.bounds.append, qos),
            node.create_subscription(JointState, '/allocator_node/wheel_health',
                                     self.health.append, qos)]

    def command(self, torque_B):
        """Send a command; return its reply and the wheel_bounds of the same step."""
        n_b = len(self.bounds)
        reply = self.client.command(torque_B)
        assert self.client.spin_until(lambda: len(self.bounds) > n_b), 'no wheel_bounds'
        return reply, self.bounds[n_b]

    def wait_bounds_matched(self) -> None:
        """Wait until the node publishes wheel_bounds to this client (it does so lazily)."""
        def seen():
            self.client.publish_torque([0.0, 0.0, 0.0])
            return bool(self.bounds)
        assert self.client.spin_until(seen, 10.0), 'the node never sent ~/wheel_bounds'
        self.client.flush()

    def close(self) -> None:
        node = self.client.node
        for s in self.subs:
            node.destroy_subscription(s)
        node.destroy_publisher(self.targets)


@pytest.fixture(scope='module')
def rig(launch):
    """Return the module's running node, its file's configuration and the extra topics."""
    rig = launch(PARAMS)
    rig.cfg = load_config(rig.params_file)
    rig.extra = Extra(rig.client)
    rig.extra.wait_bounds_matched()
    yield rig
    rig.extra.close()


@pytest.fixture(autouse=True)
def restore(rig):
    """Put the file's power limit and targets back after each test."""
    yield
    res = rig.client.set_parameters_atomically([param('power_limit', [0.0]),
                                                param('wheel_speed_targets', [])])
    assert res.successful, res.reason


def expect(cfg, torque_B, speeds, targets=None):
    """Return the core step's torques: fresh speeds, the control period, speed targets."""
    inputs = StepInputs(torque_B=np.asarray(torque_B, float), tach_age=0.0,
                        wheel_speeds=np.asarray(speeds, float), dt=1.0 / cfg.control_rate_hz,
                        wheel_speed_targets=None if targets is None else np.asarray(targets))
    return build_step(cfg).step(inputs, StepState())[0]


def test_a_wrong_new_parameter_set_is_rejected_with_every_reason(rig):
    res = rig.client.set_parameters_atomically([
        param('min_torque', [0.5]), param('control_axes', [1.0, 0.0, 0.0, 2.0, 0.0, 0.0]),
        param('wheel_speed_targets', [1.0, 2.0]), param('health.loss_threshold', 1.0),
        param('friction.coulomb', [0.01]), param('friction.static', [0.005])])
    assert not res.successful
    for part in ('min_torque must be below max_torque [N m] (the wheel could never be '
                 'commanded), wheel(s) [0, 1, 2, 3, 4, 5]',
                 'control_axes rows must be linearly independent, got 2 rows of rank 1',
                 'wheel_speed_targets must have 0 or 6 values (one per wheel), got 2',
                 'health.loss_threshold must be in (0, 1), got 1.0',
                 'friction.static must be 0 or at least friction.coulomb'):
        assert part in res.reason, (part, res.reason)
    # nothing applied: the next answer is the file's configuration's
    rig.client.send_speeds(SPEEDS, NAMES)
    reply, _ = rig.extra.command(TORQUE_B)
    np.testing.assert_allclose(reply.u, expect(rig.cfg, TORQUE_B, SPEEDS), rtol=0,
                               atol=1e-12)


def test_a_live_power_limit_change_alters_the_bounds_in_the_status(rig):
    client = rig.client
    client.send_speeds(SPEEDS, NAMES)
    reply, bounds = rig.extra.command(TORQUE_B)
    assert list(bounds.name) == NAMES
    np.testing.assert_array_equal(bounds.velocity, torque_bounds(rig.cfg.wheel_limits, SPEEDS,
                                                                 0.02).hi)
    assert reply['bounds_measured'] == 1.0 and reply['bounded_wheels'] == 0.0
    # no null-space feedback, a zero command, and the speeds again: the wheels then hold zero
    # torque, so the bounds are those of SPEEDS themselves (the node predicts the speeds from
    # the torques held since the reading)
    res = client.set_parameters([param('power_limit', [2.0]), param('null_space.gain', 0.0)])
    assert all(r.successful for r in res), [r.reason for r in res]
    cfg = config_from_parameters({**rig.cfg.parameters(), 'power_limit': (2.0,),
                                  'null_space.gain': 0.0})
    assert not np.any(client.command([0.0, 0.0, 0.0]).u)
    client.send_speeds(SPEEDS, NAMES)
    reply, bounds = rig.extra.command(TORQUE_B)
    res = client.set_parameters([param('null_space.gain', PARAMS['null_space']['gain'])])
    assert res[0].successful, res[0].reason
    want = torque_bounds(cfg.wheel_limits, SPEEDS, 0.02)
    np.testing.assert_array_equal(bounds.velocity, want.hi)
    np.testing.assert_array_equal(bounds.position, want.lo)
    # 2 W is below max_torque 0.2 N m above 10 rad/s: every wheel but rw4 on both sides
    assert np.all((want.hi < 0.2) == (np.abs(SPEEDS) > 10.0))
    np.testing.assert_allclose(reply.u, expect(cfg, TORQUE_B, SPEEDS), rtol=0, atol=1e-12)
    assert np.all((want.lo <= reply.u) & (reply.u <= want.hi))
    diag = client.wait_diag(lambda d: 'bounds.rw6' in d.values
                            and 'power_limit' in d.values['bounds.rw6'])
    assert diag.values['bounds.rw4'] == '-0.2 0.2 N m (lower: max_torque, upper: max_torque)'


def test_wheel_speed_targets_on_the_topic_reach_the_step(rig):
    client = rig.client
    client.send_speeds(SPEEDS, NAMES)
    targets = np.array([20.0, -25.0, 40.0, -10.0, 55.0, -65.0])
    order = [5, 2, 0, 4, 1, 3]                       # names matched in any order
    rig.extra.targets.publish(JointState(name=[NAMES[k] for k in order],
                                         velocity=[float(targets[k]) for k in order]))

    def taken():
        return client.statuses and client.statuses[-1][FIELD['target_projection_valid']] == 1.0
    assert client.spin_until(taken, poll=lambda: client.publish_torque([0, 0, 0]),
                             every=0.05), 'the node did not take the speed targets'
    client.flush()
    reply, _ = rig.extra.command(TORQUE_B)
    np.testing.assert_allclose(reply.u, expect(rig.cfg, TORQUE_B, SPEEDS, targets), rtol=0,
                               atol=1e-12)
    assert not np.allclose(reply.u, expect(rig.cfg, TORQUE_B, SPEEDS), rtol=0, atol=1e-9)


def test_health_disable_reconfigures_and_persists(launch_fresh, tmp_path):
    state = tmp_path / 'state.json'
    rig = launch_fresh({**PARAMS, 'state_file': str(state), 'health': {
        'mode': 'disable', 'persistence': 0.5}})
    client = rig.client
    cfg = load_config(rig.params_file)
    omega, stuck = SPEEDS.copy(), 2                 # rw3 does not follow its torque
    flags = [True, True, False, True, True, True]
    t_prev, u_prev, k = None, None, 0

    def disabled():
        return client.get_parameters(['enabled'])['enabled'] == flags

    while not (k % 25 == 0 and disabled()):
        assert k < 2000, 'the health monitor never disabled rw3'
        stamp = client.stamp()
        t = stamp.sec + stamp.nanosec * 1e-9
        if u_prev is not None:                       # the plant between two readings
            omega = omega + applied_torque(u_prev, omega, cfg.wheel_limits) / cfg.inertia * (
                t - t_prev)
            omega[stuck] = SPEEDS[stuck]
        client.publish_joint_state(NAMES, omega, stamp)
        phase = 2.0 * math.pi * k / 50.0
        u_prev = client.command(0.12 * np.array([math.sin(phase), math.cos(0.7 * phase),
                                                 math.sin(1.3 * phase)])).u
        t_prev, k = t, k + 1
    # persisted like any accepted change: written off the command path, once in force
    assert client.spin_until(lambda: read_state(state) == {'enabled': flags}, 10.0), \
        read_state(state)
    diag = client.wait_diag(lambda d: 'disabled by the health monitor: rw3' in d.message)
    assert diag.values['health_disabled_wheels'] == 'rw3'
    assert client.command(TORQUE_B).u[stuck] == 0.0
    log = rig.proc.output()
    assert log.count('health monitor: wheel(s) rw3 failed (torque not delivered): '
                     'disabled') == 1, log
