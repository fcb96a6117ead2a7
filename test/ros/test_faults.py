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
Faults of the process and of its peers, over real DDS: the node as its own process.

- ``kill -9`` with a ``state_file``: a wheel disabled at run time (``wheel_enabled``, or the
  parameter service) stays disabled after the restart (exactly 0 command), and the log says
  the saved state was re-applied; a torn state file refuses startup (one line, exit 2).
- SIGTERM around a SetParametersAtomically (sent before it, with it, 3 ms after it, when the
  node announces the change on ``/parameter_events`` (so it has the request; its post-set
  hook applies and saves it, the answer is not back yet), and after the answer): a clean exit
  (0, no traceback); after the restart the configuration is the whole old one or the whole
  new one, the new one whenever the change was announced or answered before the signal, and
  the node's command is that configuration's.
- Peers that go away: a commanding node and a tachometer publisher destroyed mid-stream; the
  node keeps running, diagnostics report the stale tachometer, a new publisher is served.

Waits are bounded polls that spin the test node (never bare sleeps).
"""

import signal
import time

from geometry_msgs.msg import Vector3Stamped
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterEvent
import rclpy
from rclpy.qos import qos_profile_parameter_events, QoSProfile
from ros_harness import (assert_clean_exit, core, FIELD, NodeProcess, param,
                         run_node_to_exit)
from rw_allocator.config.config import config_from_parameters
from rw_allocator.config.params_file import load_config
from rw_allocator.config.table import MAGIC_ELEVATION_DEG
from rw_allocator.geometry.wheel_array import WheelArray
from rw_allocator.runtime.allocator_runtime import NODE_NAME
from sensor_msgs.msg import JointState

pytestmark = pytest.mark.ros

NAMES = ['rw1', 'rw2', 'rw3', 'rw4', 'rw5', 'rw6']
TORQUE_B = (0.03, -0.08, 0.05)          #: inside the envelope [N m]
DISABLED = [True, True, True, True, False, True]    #: wheel 5 failed
#: Longest wait for a node to exit after a signal [s].
EXIT_TIMEOUT = 15.0
#: The four-wheel configuration an atomic change switches to (every wheel field differs).
FOUR = {
    'wheel_names': ['p1', 'p2', 'p3', 'p4'],
    'wheel_axes': [float(x) for x in
                   np.ravel(WheelArray.symmetric(4, MAGIC_ELEVATION_DEG, axis='z').axes)],
    'max_torque': [0.1, 0.12, 0.14, 0.16],
    'max_momentum': [2.0],
    'enabled': [True, True, True, False],
    'allocation_law': 'blend',
    'blend_k': 0.25,
}
#: The fields FOUR changes, as the old configuration has them.
# the geometry is given
SIX = {'wheel_names': NAMES, 'symmetric': {'count': 6}, 'max_torque': [0.2],
       'max_momentum': [4.0], 'enabled': [True] * 6, 'allocation_law': 'linf', 'blend_k': 0.0}


def params_with_state(tmp_path, **extra):
    """Return node parameters (the default geometry, given) with a state file."""
    return dict({'wheel_names': NAMES, 'symmetric': {'count': 6},
                 'state_file': str(tmp_path / 'state.json'), 'tach_timeout': 0.5}, **extra)


def wait_exit(proc: NodeProcess, timeout: float = EXIT_TIMEOUT) -> int:
    """Wait for the node's process to end; return its exit status."""
    proc.returncode = proc.proc.wait(timeout=timeout)
    return proc.returncode


def restart(rig, log_path) -> NodeProcess:
    """Start the node again with the same parameter file on the same domain; wait for it."""
    proc = NodeProcess(rig.params_file, rig.client.domain_id, log_path)
    try:
        rig.client.wait_for_node(proc)
    except BaseException:
        proc.kill()
        raise
    return proc


def wait_for_file(client, path, timeout: float = 5.0) -> bytes:
    """Spin until the state file exists; return its bytes."""
    assert client.spin_until(path.exists, timeout), f'{path} was not written'
    return path.read_bytes()


# ---------------------------------------------------------------------- kill -9
@pytest.mark.parametrize('via', ['wheel_enabled', 'parameter_service'])
def test_a_disabled_wheel_stays_disabled_after_kill_9(launch_fresh, tmp_path, via):
    rig = launch_fresh(params_with_state(tmp_path))
    client = rig.client
    if via == 'wheel_enabled':
        client.publish_enabled([int(f) for f in DISABLED])
        client.wait_parameter('enabled', DISABLED)
    else:
        (result,) = client.set_parameters([param('enabled', DISABLED)])
        assert result.successful, result.reason
    wait_for_file(client, tmp_path / 'state.json')
    assert client.command(TORQUE_B).u[4] == 0.0
    rig.proc.proc.send_signal(signal.SIGKILL)
    assert wait_exit(rig.proc) == -signal.SIGKILL

    proc = restart(rig, tmp_path / 'restarted.log')
    try:
        assert client.get_parameters(['enabled'])['enabled'] == DISABLED
        reply = client.command(TORQUE_B)
        assert reply.u[4] == 0.0                          # exactly: the wheel is dead
        cfg = config_from_parameters(dict(load_config(rig.params_file).parameters(),
                                          enabled=DISABLED))
        np.testing.assert_allclose(reply.u, core(cfg, TORQUE_B)[0], rtol=1e-12, atol=0.0)
        lines = [ln for ln in proc.output().splitlines() if 're-applied' in ln]
        assert len(lines) == 1 and 'enabled=' in lines[0] and 'state.json' in lines[0], (
            proc.output())
    finally:
        out = assert_clean_exit(proc)
    assert 'Traceback' not in out


@pytest.mark.parametrize('cut', [
    0,              # an empty file
    1,              # the first byte only
    0.5,            # half of it
    0.9,            # nine tenths
    -2,             # all but the closing brace (and the newline)
])
def test_a_torn_state_file_refuses_startup(launch_fresh, tmp_path, cut):
    rig = launch_fresh(params_with_state(tmp_path))
    (result,) = rig.client.set_parameters([param('enabled', DISABLED)])
    assert result.successful, result.reason
    path = tmp_path / 'state.json'
    data = wait_for_file(rig.client, path)
    assert_clean_exit(rig.proc)
    keep = int(len(data) * cut) if isinstance(cut, float) else cut if cut >= 0 else len(data) + cut
    path.write_bytes(data[:keep])
    run = run_node_to_exit(rig.params_file, rig.client.domain_id)
    out = run.stdout + run.stderr
    assert run.returncode == 2, out
    assert 'Traceback' not in out, out
    ours = [ln for ln in out.splitlines() if ln.startswith('allocator_node: error: ')]
    assert len(ours) == 1 and 'state_file' in ours[0] and str(path) in ours[0], out
    assert path.read_bytes() == data[:keep]              # refused, not "repaired"


# ---------------------------------------------------------------------- SIGTERM
def _watch_events(client) -> list:
    """Subscribe to the allocator's ``/parameter_events``; return the list they are added to."""
    events = []
    sub = client.node.create_subscription(
        ParameterEvent, '/parameter_events',
        lambda e: events.append(e) if e.node.endswith(NODE_NAME) else None,
        qos_profile_parameter_events)
    assert client.spin_until(lambda: sub.get_publisher_count() >= 2, timeout=10.0), (
        "the node's /parameter_events were not matched")
    return events


@pytest.mark.parametrize('when', [
    'before',       # SIGTERM first, the request right after it
    0.0,            # the request, then SIGTERM at once
    0.003,          # 3 ms later
    'on_event',     # when the node announces the change: its post-set hook (apply, state
                    # file) runs, the service has not answered yet
    'answered',     # after the service answered
])
def test_sigterm_during_an_atomic_change_gives_the_old_or_the_new_configuration(
        launch_fresh, tmp_path, when):
    rig = launch_fresh(params_with_state(tmp_path))
    client = rig.client
    events = _watch_events(client)
    request = [param(name, value) for name, value in FOUR.items()]
    if when == 'before':
        rig.proc.proc.send_signal(signal.SIGTERM)
    future = client.params.set_parameters_atomically(request)
    if when == 'on_event':
        assert client.spin_until(lambda: events, timeout=10.0), 'the change was not announced'
    elif when == 'answered':
        assert client.spin_until(future.done, timeout=10.0), 'the change was not answered'
    elif when != 'before':
        start = time.monotonic()
        client.spin_until(lambda: time.monotonic() - start >= when, timeout=when + 1.0)
    announced, answered = bool(events), future.done()
    if when != 'before':
        rig.proc.proc.send_signal(signal.SIGTERM)
    rc = wait_exit(rig.proc)
    out = rig.proc.output()
    assert rc == 0 and 'Traceback' not in out, f'exit {rc}:\n{out}'
    if when == 'on_event':          # the request reached the node, its answer was not back
        assert events[0].changed_parameters and not answered, (events[0], answered)
    if answered:
        assert future.result().result.successful, future.result()

    proc = restart(rig, tmp_path / 'restarted.log')
    try:
        now = client.get_parameters(list(FOUR))
        old = {k: list(v) if isinstance(v, tuple) else v
               for k, v in load_config(rig.params_file).parameters().items()}
        matches = [name for name, want in (('old', old), ('new', FOUR))
                   if all(now[k] == want[k] for k in FOUR)]
        assert len(matches) == 1, f'a mix of the old and the new configuration: {now}'
        # announced or answered before the signal: the change was kept
        assert matches == ['new'] or not (announced or answered), (
            f'the change was {"answered" if answered else "announced"} before SIGTERM, '
            f'the restarted node has the old configuration')
        print(f'\nSIGTERM {when}: announced {announced}, answered {answered}: {matches[0]}')
        reply = client.command(TORQUE_B)
        assert reply.u.shape == (len(now['wheel_names']),)
        cfg = config_from_parameters(dict(load_config(rig.params_file).parameters(),
                                          **(FOUR if matches == ['new'] else {})))
        np.testing.assert_allclose(reply.u, core(cfg, TORQUE_B)[0], rtol=1e-12, atol=0.0)
        if matches == ['new']:
            assert reply.u[3] == 0.0
    finally:
        assert_clean_exit(proc)


# ---------------------------------------------------------------------- peers that go away
def _publishers(client, name):
    """Make a node of its own with a torque and a tach publisher; wait until both match."""
    node = rclpy.create_node(name, context=client.context)
    qos = QoSProfile(depth=50)
    pubs = (node.create_publisher(Vector3Stamped, 'torque_command', qos),
            node.create_publisher(JointState, 'wheel_speeds', qos))
    assert client.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs),
                             timeout=10.0), f'{name} not matched'
    return node, pubs


def _stream(client, pubs, count, speeds):
    """Publish speeds and commands at about 100 Hz; return the torque commands sent."""
    torque_pub, tach_pub = pubs
    sent = []
    for k in range(count):
        tach_pub.publish(JointState(name=NAMES, velocity=[float(w + k) for w in speeds]))
        msg = Vector3Stamped()
        msg.vector.x, msg.vector.y, msg.vector.z = 0.01 * (k % 5), -0.02, 0.03
        torque_pub.publish(msg)
        sent.append(msg)
        start = time.monotonic()
        client.spin_until(lambda: time.monotonic() - start >= 0.01, timeout=0.05)
    return sent


def test_publishers_that_disappear_mid_stream(launch_fresh, tmp_path):
    rig = launch_fresh({'wheel_names': NAMES, 'symmetric': {'count': 6}, 'tach_timeout': 0.3})
    client = rig.client
    speeds = [10.0, -25.0, 40.0, -55.0, 70.0, -85.0]
    node, pubs = _publishers(client, 'doomed_commander')
    n0 = len(client.torques)
    _stream(client, pubs, 20, speeds)
    client.spin_until(lambda: len(client.torques) >= n0 + 10)
    node.destroy_node()                                  # gone mid-stream
    assert len(client.torques) > n0, 'the stream was never answered'
    # the tachometer is silent now: the node runs on and says so
    diag = client.wait_diag(lambda d: d.values.get('tach_state') == 'stale', timeout=5.0)
    assert diag.level >= 1 and float(diag.values['tach_age_s']) > 0.3, diag
    assert 'stale' in diag.message or 'wheel speeds' in diag.message, diag
    assert rig.proc.alive, rig.proc.output()
    stale = client.command(TORQUE_B)
    assert stale['tach_fresh'] == 0.0
    # a new commander and tachometer are served (their first samples may go out before the
    # node's readers know the new writers: poll until a step uses the new speeds)
    node, pubs = _publishers(client, 'new_commander')
    try:
        s1 = len(client.statuses)
        assert client.spin_until(
            lambda: any(s[FIELD['tach_fresh']] == 1.0 for s in client.statuses[s1:]),
            timeout=10.0, poll=lambda: _stream(client, pubs, 1, speeds), every=0.05), (
            'the new publishers are not served')
    finally:
        node.destroy_node()
    assert rig.proc.alive, rig.proc.output()
