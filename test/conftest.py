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
Fixtures of the node tests (``@pytest.mark.ros``): one ROS domain per test module.

- ``ros_domain``: the module's domain id (never 0), ``ros_client``: the test process's rclpy
  context, node and topics on it (:class:`ros_harness.AllocatorClient`).
- ``launch(params)``: writes a parameter file, starts ``allocator_node`` on the module's
  domain, waits for discovery and returns a :class:`Rig`; at the end of the module the node
  gets SIGINT and must exit with 0 and no traceback.
- ``launch_fresh(params)``: the same on a domain, client and node of its own, stopped at the
  end of the test (for a node that must start clean or with read-only parameters).
"""

from __future__ import annotations

from dataclasses import dataclass
import os
from pathlib import Path
from typing import Any, Callable, Dict, List

from hypothesis import HealthCheck, settings
import pytest

# Before anything can start DDS in this process: loopback only.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

# Hypothesis profiles. `ci` (the default, `make test`): a fixed-seed sample, the same on
# every run, small enough for well under a minute per suite. `fuzz` (`make fuzz`): many
# more examples from a fresh seed; each suite scales its own sizes with FUZZ (see
# test/property/). HYPOTHESIS_PROFILE selects one.
settings.register_profile(
    'ci', derandomize=True, deadline=None, print_blob=True, database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
settings.register_profile(
    'fuzz', derandomize=False, deadline=None, print_blob=True, database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
PROFILE = os.environ.get('HYPOTHESIS_PROFILE', 'ci')
settings.load_profile(PROFILE)
#: True under `make fuzz`: suites read it to scale their example counts.
FUZZ = PROFILE == 'fuzz'


@dataclass
class Rig:
    """A running node and the test process's side of it."""

    client: Any               #: ros_harness.AllocatorClient
    proc: Any                 #: ros_harness.NodeProcess
    params_file: Path         #: the parameter file the node was started with
    params: Dict[str, Any]    #: what the file says


def _stop(procs: List[Any], clients: List[Any]) -> None:
    """Stop nodes (SIGINT, clean exit) and clients; raise the first failure at the end."""
    from ros_harness import assert_clean_exit
    errors = []
    for proc in procs:
        try:
            if proc.alive:
                assert_clean_exit(proc)
        except AssertionError as exc:
            errors.append(str(exc))
        finally:
            proc.kill()
    for client in clients:
        if client.nonfinite:
            errors.append(f'the node published non-finite numbers: {client.nonfinite[:5]}')
        client.close()
    assert not errors, '\n'.join(errors)


@pytest.fixture(scope='module')
def ros_domain(request) -> int:
    """Return the ROS domain id of this test module."""
    from ros_harness import allocate_domain_id
    return allocate_domain_id(request.module.__name__)


@pytest.fixture(scope='module')
def ros_client(ros_domain):
    """Return the test process's rclpy context and topics on the module's domain."""
    from ros_harness import AllocatorClient
    client = AllocatorClient(ros_domain)
    yield client
    client.close()


def _launcher(tmp: Path, procs: List[Any]) -> Callable[..., Rig]:
    from ros_harness import NodeProcess, write_params

    def launch(params: Dict[str, Any], client, ros_args=()) -> Rig:
        k = len(procs)
        params_file = write_params(tmp / f'params{k}.yaml', params)
        proc = NodeProcess(params_file, client.domain_id, tmp / f'node{k}.log', ros_args)
        procs.append(proc)
        try:
            client.wait_for_node(proc)
        except BaseException:
            proc.kill()
            raise
        return Rig(client=client, proc=proc, params_file=params_file, params=params)

    return launch


@pytest.fixture(scope='module')
def launch(ros_client, tmp_path_factory):
    """Start ``allocator_node`` on the module's domain; call it with the params, get a Rig."""
    procs: List[Any] = []
    start = _launcher(tmp_path_factory.mktemp('node'), procs)
    yield lambda params, ros_args=(): start(params, ros_client, ros_args)
    _stop(procs, [])
    assert not ros_client.nonfinite, (
        f'the node published non-finite numbers: {ros_client.nonfinite[:5]}')


@pytest.fixture
def launch_fresh(request, tmp_path):
    """
    Start a node on a domain and client of its own, stopped after the test.

    ``launch_fresh(params, ros_args=(), **client_options) -> Rig``; the options go to
    :class:`ros_harness.AllocatorClient` (e.g. ``tach_deadline``).
    """
    from ros_harness import allocate_domain_id, AllocatorClient
    procs: List[Any] = []
    clients: List[Any] = []
    start = _launcher(tmp_path, procs)

    def launch(params: Dict[str, Any], ros_args=(), **client_options) -> Rig:
        client = AllocatorClient(allocate_domain_id(request.node.nodeid + str(len(clients))),
                                 **client_options)
        clients.append(client)
        return start(params, client, ros_args)

    yield launch
    _stop(procs, clients)
