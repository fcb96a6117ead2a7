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
``colcon build`` of a copy of this tree, with the colcon of the project's venv.

colcon runs ament_python's ``setup.py install`` with the Python it runs on, so the installed
scripts get the venv's interpreter (numpy, rclpy) as their shebang. After
``source install/setup.bash`` (and nothing else: the venv's ``bin`` is not on PATH)
``rw-allocator`` and ``allocator_node`` must be the installed ones, import the installed
package, and the node must come up in a namespace with a shipped config (``/**:`` keys) and
stop on SIGINT.
"""

from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from ros_harness import allocate_domain_id, ros_env
from std_msgs.msg import String
import yaml

ROOT = Path(__file__).resolve().parents[2]
VENV_BIN = Path(sys.executable).parent
COLCON = shutil.which('colcon', path=str(VENV_BIN))

#: What a fresh clone does not have: never copied into the workspace.
NOT_SOURCE = shutil.ignore_patterns('.git', '.venv', 'out', 'build', 'install', 'log',
                                    '__pycache__', '.pytest_cache', '*.egg-info')

#: A shell that knows only the system PATH, then the workspace's setup script.
SOURCED = 'source install/setup.bash && '

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(COLCON is None, reason=f'colcon is not installed next to '
                       f'{sys.executable} (make venv installs it from requirements-dev.txt)'),
]


@pytest.fixture(scope='module')
def workspace(tmp_path_factory) -> Path:
    """Copy the tree to <ws>/src/rw_allocator and ``colcon build`` it; return <ws>."""
    ws = tmp_path_factory.mktemp('colcon_ws')
    shutil.copytree(ROOT, ws / 'src' / 'rw_allocator', ignore=NOT_SOURCE)
    env = ros_env(allocate_domain_id('test_colcon'))
    env['PATH'] = f'{VENV_BIN}:/usr/bin:/bin'
    res = subprocess.run([COLCON, 'build', '--event-handlers', 'console_direct+'], cwd=ws,
                         env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    assert (ws / 'install' / 'setup.bash').is_file()
    return ws


def _clean_env(domain_id: int) -> dict:
    """Environment of a user shell: system PATH only, no venv, no PYTHONPATH."""
    env = ros_env(domain_id)
    env['PATH'] = '/usr/bin:/bin'
    for var in ('PYTHONPATH', 'VIRTUAL_ENV', 'AMENT_PREFIX_PATH', 'COLCON_PREFIX_PATH'):
        env.pop(var, None)
    return env


def _bash(ws: Path, script: str, domain_id: int) -> subprocess.CompletedProcess:
    return subprocess.run(['bash', '-c', SOURCED + script], cwd=ws, env=_clean_env(domain_id),
                          capture_output=True, text=True, timeout=60)


def test_colcon_install_is_on_path_and_runs_on_the_venv_python(workspace):
    domain = allocate_domain_id('test_colcon')
    install = workspace / 'install' / 'rw_allocator'
    res = _bash(workspace, 'command -v rw-allocator; command -v allocator_node', domain)
    assert res.returncode == 0, res.stdout + res.stderr
    found = res.stdout.split()
    assert found == [str(install / 'lib' / 'rw_allocator' / exe)
                     for exe in ('rw-allocator', 'allocator_node')], res.stdout
    # the venv's interpreter, so numpy and rclpy import; the installed copy of the package
    shebang = (install / 'lib' / 'rw_allocator' / 'allocator_node').read_text().splitlines()[0]
    assert Path(shebang[2:]).parent == VENV_BIN, shebang
    res = _bash(workspace, f'{shebang[2:]} -c "import numpy, rclpy, rw_allocator; '
                f'print(rw_allocator.__file__)"', domain)
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.strip().startswith(str(install)), res.stdout
    res = _bash(workspace, 'rw-allocator --help', domain)
    assert res.returncode == 0 and res.stdout.startswith('usage: rw-allocator'), (
        res.stdout + res.stderr)
    assert (install / 'share' / 'rw_allocator' / 'config' / 'diagnostic_aggregator.yaml'
            ).is_file()


def _wait_for_config(domain_id: int, topic: str, proc: subprocess.Popen, log: Path,
                     timeout: float = 30.0) -> dict:
    """Subscribe to the node's transient-local ``~/config`` and return its YAML, parsed."""
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    try:
        node = rclpy.create_node('colcon_test_listener', context=context)
        executor = SingleThreadedExecutor(context=context)
        executor.add_node(node)
        got = []
        qos = QoSProfile(depth=1, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
        node.create_subscription(String, topic, lambda m: got.append(m.data), qos)
        deadline = time.monotonic() + timeout
        while not got and time.monotonic() < deadline and proc.poll() is None:
            executor.spin_once(timeout_sec=0.05)
        assert got, f'no {topic} within {timeout} s (exit {proc.poll()}):\n{log.read_text()}'
        executor.shutdown(timeout_sec=0.0)
        node.destroy_node()
        return yaml.safe_load(got[0])
    finally:
        context.try_shutdown()


@pytest.mark.ros
def test_colcon_installed_node_comes_up_in_a_namespace_with_a_shipped_config(
        workspace, tmp_path):
    domain = allocate_domain_id('test_colcon')
    cfg = 'install/rw_allocator/share/rw_allocator/config/four_pyramid.yaml'
    log = tmp_path / 'node.log'
    with open(log, 'wb') as out:
        proc = subprocess.Popen(
            ['bash', '-c', SOURCED + f'exec allocator_node --ros-args -r __ns:=/sc1 '
             f'--params-file {cfg}'], cwd=workspace, env=_clean_env(domain),
            stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT)
        try:
            doc = _wait_for_config(domain, '/sc1/allocator_node/config', proc, log)
            # the /**: file applied under the namespace: four wheels, not the built-in six
            assert doc['node'] == '/sc1/allocator_node'
            assert doc['parameters']['symmetric.count'] == 4
            proc.send_signal(signal.SIGINT)
            assert proc.wait(timeout=15) == 0, log.read_text()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    assert 'Traceback' not in log.read_text()
