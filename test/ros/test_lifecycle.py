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
The managed lifecycle over DDS: ``change_state`` / ``get_state`` services.

``allocator_lifecycle_node`` starts unconfigured and answers nothing; configure validates
(failure: stays unconfigured), activate makes outputs live, deactivate sends one zero-torque
command and then silence, cleanup goes back to unconfigured. The plain ``allocator_node``
has the same services and comes up active.
"""

from pathlib import Path
import signal

import numpy as np
import pytest
from rclpy.lifecycle import TransitionCallbackReturn
from ros_harness import (allocate_domain_id, AllocatorClient, assert_clean_exit, core,
                         file_params, NodeProcess, param, write_params)
from rw_allocator.config.params_file import load_config
from rw_allocator.runtime.state_file import read_state
from std_msgs.msg import String

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
SIX = file_params(ROOT / 'config' / 'six_wheel.yaml')


@pytest.fixture
def lifecycle(tmp_path):
    """Start ``allocator_lifecycle_node`` with the six-wheel file; yield (client, proc, file)."""
    client = AllocatorClient(allocate_domain_id('lifecycle' + tmp_path.name))
    params_file = write_params(tmp_path / 'params.yaml', {**SIX, 'tach_timeout': 5.0})
    proc = NodeProcess(params_file, client.domain_id, tmp_path / 'node.log',
                       executable='allocator_lifecycle_node')
    try:
        assert client.spin_until(lambda: client.params.services_are_ready()
                                 and client.change_state.service_is_ready(), 20.0), (
            proc.output())
        yield client, proc, params_file
        assert_clean_exit(proc)
    finally:
        proc.kill()
        client.close()


def quiet_for(client, seconds):
    """Spin for a while and return how many wheel_torque_commands arrived."""
    n = len(client.torques)
    client.spin_until(lambda: False, timeout=seconds)
    return len(client.torques) - n


def test_unconfigured_to_active_to_unconfigured(lifecycle):
    client, proc, params_file = lifecycle
    assert client.state() == 'unconfigured'
    # unconfigured: no topics, commands go unanswered
    client.publish_torque([0.1, 0.0, 0.0])
    assert quiet_for(client, 0.5) == 0
    assert client.transition('configure')
    assert client.state() == 'inactive'
    # inactive: subscribed but not answering
    assert client.spin_until(lambda: client.pub_torque.get_subscription_count() >= 1)
    client.publish_torque([0.1, 0.0, 0.0])
    assert quiet_for(client, 0.5) == 0
    # activate: ~/config (transient local) and answers equal to the core's
    config_msgs = []
    client.node.create_subscription(String, 'allocator_node/config', config_msgs.append,
                                    _latched())
    assert client.transition('activate')
    assert client.state() == 'active'
    assert client.spin_until(lambda: config_msgs)
    cfg = load_config(params_file)
    assert f'config_id: {cfg.config_id}' in config_msgs[-1].data
    torque_B = [0.05, -0.1, 0.02]
    reply = client.command(torque_B)
    np.testing.assert_allclose(reply.u, core(cfg, torque_B)[0], rtol=0, atol=1e-12)
    # deactivate: exactly one zero-torque command, then nothing
    client.flush()
    n = len(client.torques)
    assert client.transition('deactivate')
    assert client.state() == 'inactive'
    assert client.spin_until(lambda: len(client.torques) > n)
    for _ in range(5):
        client.publish_torque([0.1, 0.0, 0.0])
    client.spin_until(lambda: False, timeout=0.5)
    assert len(client.torques) == n + 1, client.torques[n:]
    assert np.all(client.torques[n] == 0.0) and client.torques[n].size == cfg.n
    stamp, names, effort, _ = client.wheel_commands[-1]
    assert names == list(cfg.wheel_names) and np.all(effort == 0.0) and stamp > 0
    # cleanup: back to unconfigured; configure + activate again answers again
    assert client.transition('cleanup')
    assert client.state() == 'unconfigured'
    assert client.transition('configure') and client.transition('activate')
    reply = client.command(torque_B)
    np.testing.assert_allclose(reply.u, core(cfg, torque_B)[0], rtol=0, atol=1e-12)


def test_configure_cleanup_cycles_over_dds_keep_the_node_answering(lifecycle):
    # on rclpy's EventsExecutor, 1 in 3 configure-cleanup-configure cycles took a QoS event
    # of a publisher the cleanup had destroyed (its subscriber matched it just before):
    # InvalidHandle or a crash, and the next transition went unanswered
    client, proc, params_file = lifecycle
    cfg = load_config(params_file)
    torque_B = [0.05, -0.1, 0.02]
    for cycle in range(8):
        assert client.transition('configure'), (cycle, proc.output())
        assert client.transition('cleanup'), (cycle, proc.output())
    assert client.transition('configure') and client.transition('activate'), proc.output()
    reply = client.command(torque_B)
    np.testing.assert_allclose(reply.u, core(cfg, torque_B)[0], rtol=0, atol=1e-12)
    assert proc.proc.poll() is None
    log = proc.output()
    assert 'InvalidHandle' not in log and 'Fatal Python error' not in log, log


def _latched():
    from rclpy.qos import QoSDurabilityPolicy, QoSProfile
    return QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)


def test_an_invalid_configuration_fails_configure_and_stays_unconfigured(lifecycle):
    client, proc, _ = lifecycle
    # while unconfigured each value is checked on its own: a negative limit is refused ...
    res = client.set_parameters([param('max_torque', [-0.2])])
    assert not res[0].successful and 'max_torque' in res[0].reason
    # ... but a value that only the whole can refuse (six axes, two limits) is taken
    res = client.set_parameters([param('max_torque', [0.2, 0.2])])
    assert res[0].successful, res[0].reason
    assert not client.transition('configure')
    assert client.state() == 'unconfigured'
    assert client.spin_until(lambda: 'configure failed: invalid configuration' in proc.output())
    assert 'max_torque' in proc.output()
    # fixed: configure succeeds
    assert client.set_parameters([param('max_torque', [0.2])])[0].successful
    assert client.transition('configure')
    assert client.state() == 'inactive'


def test_shutdown_from_active_sends_the_zero_command(lifecycle):
    client, proc, _ = lifecycle
    assert client.transition('configure') and client.transition('activate')
    client.command([0.1, 0.0, 0.0])
    client.flush()
    n = len(client.torques)
    assert client.transition('shutdown')
    assert client.state() == 'finalized'
    assert client.spin_until(lambda: len(client.torques) > n)
    assert np.all(client.torques[n] == 0.0)


def test_the_plain_node_comes_up_active_and_can_be_cycled(launch_fresh):
    rig = launch_fresh(SIX)
    client = rig.client
    assert client.state() == 'active'
    client.flush()
    n = len(client.torques)
    assert client.transition('deactivate')
    assert client.spin_until(lambda: len(client.torques) > n)
    assert np.all(client.torques[n] == 0.0)
    assert client.transition('activate')
    client.command([0.0, 0.1, 0.0])


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_signal_stops_an_active_node_with_one_zero_command(launch_fresh, sig):
    # the stop path goes through the shutdown transition: without it the wheels would keep
    # the last torque
    rig = launch_fresh(SIX)
    client = rig.client
    cfg = load_config(rig.params_file)
    assert np.any(client.command([0.1, 0.05, 0.0]).u != 0.0)
    client.flush()
    n, nc = len(client.torques), len(client.wheel_commands)
    rig.proc.proc.send_signal(sig)
    assert rig.proc.proc.wait(timeout=10.0) == 0, rig.proc.output()
    assert client.spin_until(lambda: len(client.torques) > n
                             and len(client.wheel_commands) > nc)
    client.flush()
    assert len(client.torques) == n + 1, client.torques[n:]
    np.testing.assert_array_equal(client.torques[n], np.zeros(cfg.n))
    _, names, effort, _ = client.wheel_commands[nc]
    assert names == list(cfg.wheel_names) and np.all(effort == 0.0) and effort.size == cfg.n


def test_wheel_health_received_while_inactive_is_kept(launch_fresh):
    # wheel_enabled is state: a wheel that fails while inactive must not come back on activate
    rig = launch_fresh(SIX)
    client = rig.client
    cfg = load_config(rig.params_file)
    assert client.transition('deactivate')
    assert client.spin_until(lambda: client.pub_enabled.get_subscription_count() >= 1)
    client.flush()
    n = len(client.torques)
    client.publish_enabled([0, 1, 1, 1, 1, 1])
    client.wait_parameter('enabled', [False, True, True, True, True, True])
    client.publish_torque([0.1, 0.0, 0.0])            # still inactive: not answered
    client.spin_until(lambda: False, timeout=0.5)
    assert len(client.torques) == n
    assert client.transition('activate')
    torque_B = [0.1, 0.0, 0.0]
    reply = client.command(torque_B)
    one_failed = load_config(write_params(rig.params_file.parent / 'failed.yaml', {
        **SIX, 'enabled': [False, True, True, True, True, True]}))
    assert reply.u[0] == 0.0
    np.testing.assert_allclose(reply.u, core(one_failed, torque_B)[0], rtol=0, atol=1e-12)
    assert not np.allclose(reply.u, core(cfg, torque_B)[0])


def test_an_inactive_node_reports_ok_inactive_at_the_diagnostics_rate(lifecycle):
    # a normally inactive node must not go stale in diagnostic_aggregator
    client, proc, params_file = lifecycle
    cfg = load_config(params_file)
    assert client.transition('configure')
    client.flush()
    n = len(client.diags)
    window = 2.0
    client.spin_until(lambda: False, timeout=window)
    got = client.diags[n:]
    # 5 Hz: about 10 in 2 s (discovery and scheduling slack)
    assert len(got) >= 0.6 * window * cfg.diagnostics_rate_hz, len(got)
    assert all(d.level == 0 and 'inactive' in d.message for d in got), got
    assert {d.name for d in got} == {'/allocator_node: allocation'}
    assert {d.hardware_id for d in got} == {cfg.wheel_assembly}
    # active: the allocator's own status takes over under the same name
    assert client.transition('activate')
    client.command([0.01, 0.0, 0.0])
    d = client.wait_diag(lambda d: 'inactive' not in d.message)
    assert d.name == '/allocator_node: allocation' and d.values['config_id'] == cfg.config_id


def test_a_value_set_while_unconfigured_wins_over_the_state_file(tmp_path):
    # configure must not overwrite it with the older saved value
    state_file = tmp_path / 'state.json'
    client = AllocatorClient(allocate_domain_id('lifecycle state' + tmp_path.name))
    params_file = write_params(tmp_path / 'params.yaml', {
        **SIX, 'tach_timeout': 5.0, 'state_file': str(state_file)})
    proc = NodeProcess(params_file, client.domain_id, tmp_path / 'node.log',
                       executable='allocator_lifecycle_node')
    try:
        assert client.spin_until(lambda: client.params.services_are_ready()
                                 and client.change_state.service_is_ready(), 20.0)
        assert client.transition('configure')
        assert client.set_parameters([param('max_torque', [0.1])])[0].successful  # saved
        assert client.transition('cleanup')
        assert client.set_parameters([param('max_torque', [0.15])])[0].successful
        assert client.transition('configure')
        assert client.get_parameters(['max_torque'])['max_torque'] == [0.15]
        assert read_state(state_file)['max_torque'] == [0.15]      # saved too
        log = proc.output()
        assert 'the values set while unconfigured replace the saved ones: max_torque' in log
        assert 'before the restart' not in log
        assert client.transition('activate')
        torque_B = [0.3, 0.0, 0.0]
        expected = load_config(write_params(tmp_path / 'expected.yaml', {
            **SIX, 'max_torque': [0.15]}))
        np.testing.assert_allclose(client.command(torque_B).u, core(expected, torque_B)[0],
                                   rtol=0, atol=1e-12)
        assert_clean_exit(proc)
    finally:
        proc.kill()
        client.close()


def _entity_counts(node):
    return (len(list(node.subscriptions)), len(list(node.timers)), len(list(node.services)),
            len(list(node.publishers)))


@pytest.mark.parametrize('executor', ['events', 'single'])
def test_configure_cleanup_cycles_leave_no_destroyed_entities(tmp_path, executor):
    # cleanup destroys the entities through the node: entity.destroy() alone leaves them
    # registered, and the SingleThreadedExecutor then raises InvalidHandle. In-process, with
    # either executor: allocator_node spins the EventsExecutor, allocator_lifecycle_node the
    # SingleThreadedExecutor (spin.make_executor).
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rw_allocator.ros import spin
    from rw_allocator.ros.allocator_node import AllocatorNode
    params_file = write_params(tmp_path / 'params.yaml', SIX)
    context = rclpy.Context()
    rclpy.init(args=['--ros-args', '--params-file', str(params_file)], context=context,
               domain_id=allocate_domain_id('lifecycle inproc' + tmp_path.name),
               signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = AllocatorNode(context=context)
    ex = (spin.make_executor(context) if executor == 'events'
          else SingleThreadedExecutor(context=context))
    try:
        ex.add_node(node)
        unconfigured = _entity_counts(node)
        counts = []
        for _ in range(3):
            assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
            assert node.trigger_activate() == TransitionCallbackReturn.SUCCESS
            ex.spin_once(timeout_sec=0.1)
            counts.append(_entity_counts(node))
            node.trigger_deactivate()
            node.trigger_cleanup()
            ex.spin_once(timeout_sec=0.1)            # raised InvalidHandle (single)
            assert _entity_counts(node) == unconfigured
        assert counts[0] == counts[1] == counts[2], counts
        # what configure creates: 7 subscriptions, 2 timers (the node's own parameter-worker
        # poll timer exists from construction on)
        assert counts[0][0] - unconfigured[0] == 7 and counts[0][1] - unconfigured[1] == 2
    finally:
        ex.shutdown(timeout_sec=1.0)
        node.destroy_node()
        context.try_shutdown()


def test_momentum_mode_ends_with_deactivate_and_is_not_resumed(lifecycle):
    # the runtime drops its momentum command on deactivate: after activate no control tick
    # runs until a new momentum_command arrives (never a stale momentum target)
    client, proc, _ = lifecycle
    assert client.transition('configure') and client.transition('activate')
    assert client.spin_until(lambda: client.pub_momentum.get_subscription_count() >= 1)
    client.publish_momentum([0.5, 0.0, 0.0])
    assert client.spin_until(lambda: len(client.torques) >= 3), proc.output()
    assert client.transition('deactivate')
    client.flush()
    assert client.transition('activate')
    assert quiet_for(client, 0.5) == 0
    client.publish_momentum([0.0, 0.5, 0.0])
    n = len(client.torques)
    assert client.spin_until(lambda: len(client.torques) >= n + 3), proc.output()
