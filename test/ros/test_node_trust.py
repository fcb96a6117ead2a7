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
``allocator_node`` among careless or hostile peers, over real DDS with the installed node.

Two node processes on one state file (the second refuses, naming the first), a file kept by
another node, the ``lock`` refusing a loosening over the parameter services, the options that
drop ``wheel_enabled`` and ``~/reset_counters``, the shipped SROS2 policy against the node's
real topics and services, ``--enclave`` with security off, and security on with a middleware
that has none: the node fails closed with one line.
"""

from pathlib import Path
import subprocess
import xml.etree.ElementTree as ElementTree

import pytest
from ros_harness import (allocate_domain_id, AllocatorClient, assert_clean_exit, file_params,
                         node_executable, NodeProcess, param, ros_env, write_params)
from rw_allocator.ros.deferred_parameters import SUPERSEDED
from rw_allocator.runtime import topics
from rw_allocator.runtime.allocator_runtime import NODE_NAME
from rw_allocator.runtime.state_file import read_state, StateFileError, StateLock, write_state

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
SIX = file_params(ROOT / 'config' / 'six_wheel.yaml')
POLICY = ROOT / 'config' / 'security' / 'allocator_node.policy.xml'
FQN = '/' + NODE_NAME

#: what rclpy itself adds to every lifecycle node (parameter and lifecycle services, type
#: descriptions, the log and parameter-event topics)
RCLPY_SERVICES = {f'{FQN}/{s}' for s in (
    'describe_parameters', 'get_parameter_types', 'get_parameters', 'list_parameters',
    'set_parameters', 'set_parameters_atomically', 'change_state', 'get_available_states',
    'get_available_transitions', 'get_state', 'get_transition_graph', 'get_type_description')}
RCLPY_PUBLISHED = {'/rosout', '/parameter_events', f'{FQN}/transition_event'}


def _absolute(name: str, node: str = FQN) -> str:
    if name.startswith('~'):
        return node + '/' + name.lstrip('~/')
    return name if name.startswith('/') else '/' + name


def _policy():
    """Read the shipped policy: (subscribed, published, services), absolute names."""
    root = ElementTree.parse(POLICY).getroot()
    (profile,) = root.iter('profile')
    assert (profile.get('ns'), profile.get('node')) == ('/', NODE_NAME)
    sub, pub, srv = set(), set(), set()
    for group in profile:
        names = {_absolute(x.text.strip()) for x in group}
        if group.tag == 'topics':
            (sub if group.get('subscribe') == 'ALLOW' else pub).update(names)
            assert (group.get('subscribe'), group.get('publish')).count('ALLOW') == 1
        else:
            assert group.tag == 'services' and group.get('reply') == 'ALLOW'
            assert group.get('request') is None          # the node calls no service
            srv.update(names)
    return sub, pub, srv


def _graph(client: AllocatorClient, node: str = NODE_NAME, ns: str = '/'):
    """Return the node's (subscribed, published, services) as seen here; None while unlisted."""
    from rclpy.node import NodeNameNonExistentError
    n = client.node
    try:
        return ({t for t, _ in n.get_subscriber_names_and_types_by_node(node, ns)},
                {t for t, _ in n.get_publisher_names_and_types_by_node(node, ns)},
                {s for s, _ in n.get_service_names_and_types_by_node(node, ns)})
    except NodeNameNonExistentError:    # the graph cache lists it again after an update
        return None


def test_the_policy_is_the_package_topic_table():
    sub, pub, srv = _policy()
    assert sub == {_absolute(t) for t in topics.INPUT_TOPICS} | {topics.CLOCK_TOPIC}
    assert pub == ({_absolute(t) for t in topics.OUTPUT_TOPICS} | RCLPY_PUBLISHED
                   | {topics.private(FQN, t) for t in topics.PRIVATE_OUTPUT_TOPICS})
    assert srv == RCLPY_SERVICES | {topics.private(FQN, topics.RESET_COUNTERS)}


def test_the_policy_covers_exactly_the_running_node(launch_fresh):
    rig = launch_fresh(SIX)
    sub, pub, srv = _policy()
    sub -= {topics.CLOCK_TOPIC}                    # subscribed with use_sim_time only
    same = rig.client.spin_until(lambda: _graph(rig.client) == (sub, pub, srv), 10.0)
    seen = _graph(rig.client) or (set(), set(), set())
    assert same, ('the node and config/security/allocator_node.policy.xml differ: '
                  f'{[sorted(a ^ b) for a, b in zip(seen, (sub, pub, srv))]}')


def test_the_enclave_argument_passes_through_with_security_off(launch_fresh):
    rig = launch_fresh(SIX, ros_args=['--enclave', '/rw_allocator/allocator_node'])
    assert rig.client.command([0.05, 0.0, 0.0]) is not None
    assert 'enclave' not in rig.proc.output().lower()


def _error_lines(out: str):
    return [x for x in out.splitlines() if x.startswith(f'{NODE_NAME}: error: ')]


@pytest.mark.parametrize('keystore', ['none', 'enclave without security libraries'])
def test_security_enforced_fails_closed_with_one_line(tmp_path, keystore):
    env = dict(ros_env(allocate_domain_id('rw_allocator security')), ROS_SECURITY_ENABLE='true',
               ROS_SECURITY_STRATEGY='Enforce')
    env.pop('ROS_SECURITY_KEYSTORE', None)
    args = []
    if keystore != 'none':
        enclave = tmp_path / 'keystore' / 'enclaves' / 'rw_allocator' / NODE_NAME
        enclave.mkdir(parents=True)
        for name in ('identity_ca.cert.pem', 'cert.pem', 'key.pem', 'permissions_ca.cert.pem',
                     'governance.p7s', 'permissions.p7s'):
            (enclave / name).write_text('not a certificate\n')
        env['ROS_SECURITY_KEYSTORE'] = str(tmp_path / 'keystore')
        args = ['--enclave', f'/rw_allocator/{NODE_NAME}']
    params = write_params(tmp_path / 'params.yaml', SIX)
    run = subprocess.run([node_executable(), '--ros-args', '--params-file', str(params), *args],
                         env=env, stdin=subprocess.DEVNULL, capture_output=True, text=True,
                         timeout=60)
    out = run.stdout + run.stderr
    assert run.returncode == 2 and 'Traceback' not in out, out
    (line,) = _error_lines(out)
    assert line.startswith(f'{NODE_NAME}: error: DDS security is on (ROS_SECURITY_ENABLE=true, '
                           'ROS_SECURITY_STRATEGY=Enforce) and could not be set up, so the node '
                           'does not start: '), line


# ---------------------------------------------------------------------- the state file
def _run_to_exit(params_file: Path, domain: int, ros_args=()) -> str:
    run = subprocess.run([node_executable(), '--ros-args', '--params-file', str(params_file),
                          *ros_args], env=ros_env(domain), stdin=subprocess.DEVNULL,
                         capture_output=True, text=True, timeout=60)
    out = run.stdout + run.stderr
    assert run.returncode == 2 and 'Traceback' not in out, out
    (line,) = _error_lines(out)
    return line


def test_two_nodes_on_one_state_file_the_second_refuses_naming_the_holder(
        launch_fresh, tmp_path):
    state = tmp_path / 'state.json'
    params = {**SIX, 'state_file': str(state)}
    first = launch_fresh(params)
    (result,) = first.client.set_parameters([param('max_torque', [0.15])])
    assert result.successful, result.reason
    assert read_state(state) == {'max_torque': [0.15]}
    # a second process on the same file, while the first is configured
    domain = allocate_domain_id('rw_allocator second node')
    line = _run_to_exit(first.params_file, domain)
    assert f'{state}: in use by pid {first.proc.proc.pid} (node {FQN!r})' in line, line
    assert 'each node needs its own state_file' in line
    holder = (tmp_path / 'state.json.lock').read_text().split()
    assert holder == [str(first.proc.proc.pid), FQN]
    # under another name, after the first let go: the file is the first node's
    assert_clean_exit(first.proc)
    line = _run_to_exit(first.params_file, domain, ['-r', '__ns:=/sc2'])
    assert (f"{state}: kept by node {FQN!r}, not by this node '/sc2/{NODE_NAME}'") in line, line
    # the same name again: the lock was released at shutdown, the change re-applied
    again = launch_fresh(params)
    assert again.client.get_parameters(['max_torque'])['max_torque'] == [0.15]


# ---------------------------------------------------------------------- the lock
def test_tighten_only_refuses_a_loosening_and_takes_a_tightening(launch_fresh, tmp_path):
    state = tmp_path / 'state.json'
    rig = launch_fresh({**SIX, 'lock': 'tighten_only', 'state_file': str(state)})
    client = rig.client
    (up,) = client.set_parameters([param('max_torque', [5.0])])
    assert not up.successful
    assert 'refused by lock tighten_only: max_torque 5 above its start-up value 0.2' in up.reason
    rate = client.set_parameters_atomically([param('control_rate_hz', 5.0)])
    assert not rate.successful and 'refused by lock tighten_only: control_rate_hz' in rate.reason
    (down,) = client.set_parameters([param('max_torque', [0.1])])
    (law,) = client.set_parameters([param('allocation_law', 'l2')])
    assert down.successful and law.successful, (down.reason, law.reason)
    (back,) = client.set_parameters([param('max_torque', [0.2])])   # back to start-up: allowed
    assert back.successful, back.reason
    client.publish_enabled([1, 1, 1, 1, 1, 0])                      # a peer disables rw6
    assert client.spin_until(lambda: client.get_parameters(['enabled'])['enabled'] == [
        True] * 5 + [False], 10.0)
    assert client.spin_until(lambda: read_state(state).get('enabled') == [True] * 5 + [False],
                             10.0), read_state(state)              # kept, once written
    (lock,) = client.set_parameters([param('lock', 'none')])
    assert not lock.successful                                      # read-only


def test_frozen_takes_only_a_disable(launch_fresh):
    rig = launch_fresh({**SIX, 'lock': 'frozen'})
    client = rig.client
    (k,) = client.set_parameters([param('blend_k', 0.5)])
    assert not k.successful and k.reason.startswith('refused by lock frozen: blend_k cannot')
    (off,) = client.set_parameters([param('enabled', [True] * 5 + [False])])
    assert off.successful, off.reason
    (on,) = client.set_parameters([param('enabled', [True] * 6)])
    assert not on.successful and "enabled would enable ['rw6'] (disabled now)" in on.reason


def test_a_forged_state_file_that_loosens_is_refused_at_start(tmp_path):
    state = tmp_path / 'state.json'
    write_state(state, {'max_torque': [100.0]})
    params = write_params(tmp_path / 'params.yaml',
                          {**SIX, 'lock': 'tighten_only', 'state_file': str(state)})
    line = _run_to_exit(params, allocate_domain_id('rw_allocator forged state'))
    assert line.startswith(f'{NODE_NAME}: error: invalid state_file: {state}: the saved changes '
                           'loosen the parameters: refused by lock tighten_only: max_torque 100 '
                           'above its start-up value 0.2'), line


def test_the_wheel_enabled_topic_and_the_reset_service_can_be_left_out(tmp_path):
    domain = allocate_domain_id('rw_allocator inputs off')
    params = write_params(tmp_path / 'params.yaml', {
        **SIX, 'wheel_enabled_topic': False, 'reset_counters_service': False})
    proc = NodeProcess(params, domain, tmp_path / 'node.log')
    client = AllocatorClient(domain)
    try:
        def up():
            assert proc.alive, proc.output()
            seen = _graph(client)
            if seen is None:
                return False
            sub, _, srv = seen
            return (f'{FQN}/set_parameters' in srv and '/torque_command' in sub
                    and client.pub_torque.get_subscription_count() >= 1
                    and client.sub_torque.get_publisher_count() >= 1
                    and client.sub_status.get_publisher_count() >= 1)
        assert client.spin_until(up, 20.0), proc.output()
        n = len(client.torques)           # answered (the status topics follow a subscriber)
        assert client.spin_until(lambda: len(client.torques) > n, 20.0, every=0.5,
                                 poll=lambda: client.publish_torque([0.05, 0.0, 0.0]))
        seen = client.spin_until(lambda: _graph(client))
        assert seen, 'allocator_node left the graph'
        sub, _, srv = seen
        assert '/wheel_enabled' not in sub and f'{FQN}/reset_counters' not in srv
        assert client.pub_enabled.get_subscription_count() == 0
        assert_clean_exit(proc)
    finally:
        proc.kill()
        client.close()


# ---------------------------------------------------------------------- parameter floods
def test_a_flood_of_changes_is_coalesced_the_latest_wins_and_every_request_is_answered(
        launch_fresh, tmp_path):
    state = tmp_path / 'state.json'
    rig = launch_fresh({**SIX, 'state_file': str(state)})
    client = rig.client
    values = [0.19 - 0.001 * k for k in range(40)]
    futures = []
    for v in values:       # a burst beyond the service's history depth (10) would be lost
        futures.append(client.params.set_parameters([param('max_torque', [v])]))
        client.spin_until(lambda: False, 0.02)
    assert client.spin_until(lambda: all(f.done() for f in futures), 60.0), 'not all answered'
    results = [f.result().results[0] for f in futures]
    superseded = [r for r in results if r.reason == SUPERSEDED]
    accepted = [r for r in results if r.successful]
    assert len(superseded) + len(accepted) == len(values), [r.reason for r in results]
    assert superseded and results[-1].successful            # the latest wins
    assert client.get_parameters(['max_torque'])['max_torque'] == [values[-1]]
    assert read_state(state) == {'max_torque': [values[-1]]}
    # a flood of wheel_enabled likewise: the last message is the state, nothing counted
    flags = [[1] * 6, [1, 1, 1, 1, 1, 0]] * 10 + [[1, 1, 1, 1, 0, 1]]
    for f in flags:
        client.publish_enabled(f)
    assert client.spin_until(lambda: client.get_parameters(['enabled'])['enabled'] == [
        True, True, True, True, False, True], 30.0)
    assert client.latest_diag().rejected('invalid_enable') == 0


def test_the_lock_is_held_from_configure_to_cleanup(tmp_path):
    state = tmp_path / 'state.json'
    client = AllocatorClient(allocate_domain_id('rw_allocator lock lifecycle'))
    params = write_params(tmp_path / 'params.yaml', {**SIX, 'state_file': str(state)})
    proc = NodeProcess(params, client.domain_id, tmp_path / 'node.log',
                       executable='allocator_lifecycle_node')
    try:
        assert client.spin_until(lambda: client.params.services_are_ready()
                                 and client.change_state.service_is_ready(), 20.0)
        StateLock(state).release()                     # unconfigured: nobody holds it
        assert client.transition('configure')
        with pytest.raises(StateFileError, match=rf'in use by pid {proc.proc.pid}'):
            StateLock(state)
        assert client.transition('cleanup')
        StateLock(state).release()                     # let go at cleanup
        assert client.transition('configure')          # and taken again
        with pytest.raises(StateFileError, match=r'in use by pid'):
            StateLock(state)
        assert_clean_exit(proc)
        StateLock(state).release()                     # and at shutdown
    finally:
        proc.kill()
        client.close()
