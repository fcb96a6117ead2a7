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
- SIGTERM while a SetParametersAtomically is in flight: a clean exit (0, no traceback), and
  after the restart the configuration is the whole old one or the whole new one.
- Peers that go away: a commanding node and a tachometer publisher destroyed mid-stream; the
  node keeps running, diagnostics report the stale tachometer, a new publisher is served.

Waits are bounded polls that spin the test node (never bare sleeps).
"""

import signal
import time

from geometry_msgs.msg import Vector3Stamped
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile
from ros_harness import assert_clean_exit, core, FIELD, NodeProcess, run_node_to_exit
from rw_allocator.config.config import config_from_parameters
from rw_allocator.config.params_file import load_config
from rw_allocator.config.table import MAGIC_ELEVATION_DEG
from rw_allocator.geometry.wheel_array import WheelArray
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
SIX = {'wheel_names': NAMES, 'wheel_axes': [], 'max_torque': [0.2], 'max_momentum': [4.0],
       'enabled': [True] * 6, 'allocation_law': 'linf', 'blend_k': 0.0}


def typed(name, value):
    """Build a parameter, arrays typed explicitly (an empty list has no type of its own)."""
    if isinstance(value, list):
        kind = {'wheel_names': Parameter.Type.STRING_ARRAY, 'enabled': Parameter.Type.BOOL_ARRAY
                }.get(name, Parameter.Type.DOUBLE_ARRAY)
        return Parameter(name, kind, value)
    return Parameter(name, value=value)


def params_with_state(tmp_path, **extra):
    """Return node parameters with a state file in the test's directory."""
    return dict({'wheel_names': NAMES, 'state_file': str(tmp_path / 'state.json'),
                 'tach_timeout': 0.5}, **extra)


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
        (result,) = client.set_parameters([typed('enabled', DISABLED)])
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
    (result,) = rig.client.set_parameters([typed('enabled', DISABLED)])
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
@pytest.mark.parametrize('delay_s', [0.0, 0.003, 0.02, 0.2])
def test_sigterm_during_an_atomic_change_gives_the_old_or_the_new_configuration(
        launch_fresh, tmp_path, delay_s):
    rig = launch_fresh(params_with_state(tmp_path))
    client = rig.client
    future = client.params.set_parameters_atomically(
        [typed(name, value) for name, value in FOUR.items()])
    start = time.monotonic()
    client.spin_until(lambda: time.monotonic() - start >= delay_s, timeout=delay_s + 1.0)
    rig.proc.proc.send_signal(signal.SIGTERM)
    rc = wait_exit(rig.proc)
    out = rig.proc.output()
    assert rc == 0 and 'Traceback' not in out, f'exit {rc}:\n{out}'
    client.spin_until(future.done, timeout=0.5)          # answered or not: either is fine

    proc = restart(rig, tmp_path / 'restarted.log')
    try:
        now = client.get_parameters(list(FOUR))
        matches = [name for name, want in (('old', SIX), ('new', FOUR))
                   if all(now[k] == want[k] for k in FOUR)]
        assert len(matches) == 1, f'a mix of the old and the new configuration: {now}'
        n = len(now['wheel_names'])
        reply = client.command(TORQUE_B)
        assert reply.u.shape == (n,)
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
    rig = launch_fresh({'wheel_names': NAMES, 'tach_timeout': 0.3})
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
