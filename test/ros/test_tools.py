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
``rw-allocator param``, ``lifecycle`` and ``allocate --body-torque`` against a real node.

PyPI has no ros2cli: the tools call the standard rcl_interfaces and
lifecycle_msgs services of ``allocator_node`` / ``allocator_lifecycle_node``, started as
subprocesses in ``/sc1`` on this module's own domain. Exit status 0 done, 1 refused by the
node (with its reason, verbatim), 2 usage or node not found. Every wait is bounded.
"""

import json
import os
import subprocess

from bag_data import cli_executable, SIX
import numpy as np
import pytest
from rclpy.parameter import Parameter
from ros_harness import (allocate_domain_id, AllocatorClient, assert_clean_exit, NodeProcess,
                         ros_env)
from rw_allocator.config.config import NO_GEOMETRY
from rw_allocator.config.params_file import load_config, load_params_file
from rw_allocator.config.table import PARAMETERS
from rw_allocator.tools.cli.main import main
import yaml

pytestmark = pytest.mark.ros

NODE = '/sc1/allocator_node'
IN_SC1 = ['-r', '__ns:=/sc1']


@pytest.fixture(scope='module')
def domain() -> int:
    """Return this module's ROS domain id (never 0)."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return allocate_domain_id(__name__)


def cli(domain: int, *args, timeout: float = 60.0) -> subprocess.CompletedProcess:
    """Run ``rw-allocator ARGS`` to its end on the domain (stdout, stderr as text)."""
    return subprocess.run([cli_executable(), *[str(a) for a in args]], env=ros_env(domain),
                          stdin=subprocess.DEVNULL, capture_output=True, text=True,
                          timeout=timeout)


def ok(done: subprocess.CompletedProcess) -> str:
    """Check a tool run succeeded without a word on stderr; return its stdout."""
    assert done.returncode == 0 and done.stderr == '', (done.returncode, done.stderr)
    return done.stdout


def test_lifecycle_drives_the_lifecycle_node_through_every_state(domain, tmp_path):
    """get, list and every transition of allocator_lifecycle_node; a wrong one is refused."""
    node = NodeProcess(SIX, domain, tmp_path / 'node.log', IN_SC1,
                       executable='allocator_lifecycle_node')
    try:
        assert ok(cli(domain, 'lifecycle', NODE, 'get', '--timeout', 20)) == 'unconfigured\n'
        assert ok(cli(domain, 'lifecycle', NODE, 'list')).splitlines() == [
            'configure -> configuring', 'shutdown -> shuttingdown']
        done = cli(domain, 'lifecycle', NODE, 'activate')
        assert done.returncode == 1 and done.stdout == ''
        assert done.stderr == (f"rw-allocator: refused by {NODE}: no 'activate' transition "
                               f"from state 'unconfigured' (available: configure, shutdown)\n")
        assert ok(cli(domain, 'lifecycle', NODE, 'configure')) == 'inactive\n'
        assert ok(cli(domain, 'lifecycle', NODE, 'activate')) == 'active\n'
        client = AllocatorClient(domain, namespace='/sc1')
        try:                                    # active: the node answers commands
            client.wait_for_node(node)
            u = client.command([0.01, 0.0, 0.0]).u
            assert u.shape == (6,) and np.abs(u).max() > 0
        finally:
            client.close()
        assert ok(cli(domain, 'lifecycle', NODE, 'deactivate')) == 'inactive\n'
        assert ok(cli(domain, 'lifecycle', NODE, 'cleanup')) == 'unconfigured\n'
        assert ok(cli(domain, 'lifecycle', NODE, 'shutdown')) == 'finalized\n'
    finally:
        out = node.output()
        node.kill()
    assert 'Traceback' not in out, out


def test_a_failed_configure_gives_the_nodes_reason(domain, tmp_path):
    """No geometry given: configure is refused (exit 1) with the node's reason, verbatim."""
    node = NodeProcess(None, domain, tmp_path / 'node.log', IN_SC1,
                       executable='allocator_lifecycle_node')
    try:
        done = cli(domain, 'lifecycle', NODE, 'configure', '--timeout', 20)
        assert done.returncode == 1, done.stderr
        assert done.stderr.count('\n') == 1
        assert done.stderr.startswith(f'rw-allocator: refused by {NODE}: configure failed, '
                                      f"the node is 'unconfigured': ")
        assert NO_GEOMETRY in done.stderr
        assert ok(cli(domain, 'lifecycle', NODE, 'get')) == 'unconfigured\n'
    finally:
        node.kill()


def test_tools_on_a_missing_node_exit_2_on_one_line(domain):
    """No such node: exit 2 within the discovery timeout, one line naming what is missing."""
    for argv in (['lifecycle', '/nobody', 'get'], ['param', 'list', '/nobody']):
        done = cli(domain, *argv, '--timeout', 0.5)
        assert done.returncode == 2 and done.stdout == ''
        assert done.stderr.count('\n') == 1
        assert done.stderr.startswith('rw-allocator: error: node /nobody not found: no '
                                      '/nobody/'), done.stderr


def test_param_list_get_set_set_atomic(domain, tmp_path):
    """Every table parameter listed; values typed as declared; refusals carry the reason."""
    node = NodeProcess(SIX, domain, tmp_path / 'node.log', IN_SC1)
    client = AllocatorClient(domain, namespace='/sc1')
    try:
        client.wait_for_node(node)
        names = ok(cli(domain, 'param', 'list', NODE)).split()
        assert {p.name for p in PARAMETERS} <= set(names)
        assert ok(cli(domain, 'param', 'get', NODE, 'allocation_law', 'blend_k')) == (
            'allocation_law: linf\nblend_k: 0.0\n')
        # an integer for a double parameter is what a user means: 1 -> 1.0
        assert ok(cli(domain, 'param', 'set', NODE, 'blend_k', '1')) == 'set blend_k\n'
        assert client.get_parameters(['blend_k']) == {'blend_k': 1.0}
        # the node validates the whole configuration: its reason, verbatim
        reason = client.set_parameters([Parameter('max_torque', value=[0.2, 0.2])])[0].reason
        assert 'max_torque' in reason
        done = cli(domain, 'param', 'set', NODE, 'max_torque', '[0.2, 0.2]')
        assert done.returncode == 1
        assert done.stderr == f'rw-allocator: refused by {NODE}: max_torque: {reason}\n'
        # atomically: all or nothing
        done = cli(domain, 'param', 'set-atomic', NODE, 'allocation_law', 'l2',
                   'max_torque', '[0.2, 0.2]')
        assert done.returncode == 1 and done.stderr.startswith(f'rw-allocator: refused by '
                                                               f'{NODE}: ')
        assert client.get_parameters(['allocation_law'])['allocation_law'] == 'linf'
        assert ok(cli(domain, 'param', 'set-atomic', NODE, 'allocation_law', 'l2',
                      'blend_k', '0.5')) == 'set allocation_law, blend_k (atomically)\n'
        assert client.get_parameters(['allocation_law', 'blend_k']) == {
            'allocation_law': 'l2', 'blend_k': 0.5}
        got = json.loads(ok(cli(domain, 'param', 'get', NODE, 'max_torque', '--json')))
        assert got == {'max_torque': client.get_parameters(['max_torque'])['max_torque']}
        # usage errors: exit 2, one line
        for argv, text in ((['get', NODE, 'no_such_parameter'],
                            f'{NODE} has no parameter no_such_parameter'),
                           (['set', NODE, 'no_such_parameter', '1'],
                            f'{NODE} has no parameter no_such_parameter'),
                           (['set-atomic', NODE, 'blend_k', '0.1', 'no_such_parameter', '1'],
                            f'{NODE} has no parameter no_such_parameter'),
                           (['set', NODE, 'blend_k', 'abc'], "'abc' is not a double value"),
                           (['set', NODE, 'blend_k'], 'expected NAME VALUE pairs')):
            done = cli(domain, 'param', *argv)
            assert done.returncode == 2 and done.stderr.count('\n') == 1, done.stderr
            assert text in done.stderr, done.stderr
        out = assert_clean_exit(node)
    finally:
        client.close()
        node.kill()
    assert 'Traceback' not in out, out


def test_param_dump_is_a_params_file_for_any_namespace(domain, tmp_path):
    """``param dump`` writes /**: YAML; a node in /sc2 started with it has the same values."""
    node = NodeProcess(SIX, domain, tmp_path / 'node.log', IN_SC1)
    client = AllocatorClient(domain, namespace='/sc1')
    second = None
    try:
        client.wait_for_node(node)
        assert ok(cli(domain, 'param', 'set', NODE, 'allocation_law', 'blend',
                      'blend_k', '0.25')) == 'set allocation_law\nset blend_k\n'
        dump = tmp_path / 'dump.yaml'
        assert ok(cli(domain, 'param', 'dump', NODE, '--output', dump)) == ''
        assert list(yaml.safe_load(dump.read_text())) == ['/**']
        assert ok(cli(domain, 'param', 'dump', NODE)) == dump.read_text()
        table = [p.name for p in PARAMETERS]
        values = load_params_file(dump)
        live = client.get_parameters(table)
        empty = sorted(n for n, v in live.items() if v == [])     # rcl cannot type []
        assert empty and dump.read_text().splitlines()[0] == (
            f'# rw-allocator param dump {NODE}; empty lists left out (a params file cannot '
            f'type them): {", ".join(empty)}')
        assert {n: list(v) if isinstance(v, tuple) else v for n, v in values.items()
                if n in live} == {n: v for n, v in live.items() if n not in empty}
        assert load_config(dump).config_id == load_config(SIX).config_id
        second = NodeProcess(dump, domain, tmp_path / 'second.log', ['-r', '__ns:=/sc2'])
        got = ok(cli(domain, 'param', 'get', '/sc2/allocator_node', 'allocation_law',
                     'blend_k', '--timeout', 20))
        assert got == 'allocation_law: blend\nblend_k: 0.25\n'
    finally:
        client.close()
        node.kill()
        if second is not None:
            second.kill()


def allocate_json(capsys, *args) -> dict:
    """Run ``rw-allocator allocate ARGS --json`` in process (no DDS) and parse it."""
    rc = main(['allocate', str(SIX), '--json', *args])
    out, err = capsys.readouterr()
    assert rc == 0 and err == '', err
    return json.loads(out)


def test_allocate_body_torque_agrees_with_the_node(domain, tmp_path, capsys):
    """
    ``allocate --body-torque`` prints the wheel torques the node answers, no sign flip.

    X Y Z is what the node takes on torque_command (W u = -torque); without the flag, the
    same numbers are a W-space wheel-torque sum and the answer is the opposite.
    """
    node = NodeProcess(SIX, domain, tmp_path / 'node.log', IN_SC1)
    client = AllocatorClient(domain, namespace='/sc1')
    rng = np.random.default_rng(10)
    try:
        client.wait_for_node(node)
        for torque_B in rng.uniform(-0.2, 0.2, size=(4, 3)):
            u_node = client.command(torque_B).u
            xyz = [repr(float(x)) for x in torque_B]
            rep = allocate_json(capsys, '--body-torque', '--', *xyz)
            assert rep['within_envelope'] and rep['kind'] == 'torque'
            assert np.allclose(rep['values'], u_node, rtol=1e-12, atol=1e-15)
            assert np.allclose(rep['achieved_body_torque'], torque_B, rtol=1e-12, atol=1e-15)
            w_space = allocate_json(capsys, '--kind', 'torque', '--', *xyz)
            assert np.allclose(w_space['values'], -u_node, rtol=1e-12, atol=1e-15)
    finally:
        client.close()
        node.kill()
