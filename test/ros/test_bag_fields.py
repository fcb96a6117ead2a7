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
Every documented output field, by its name, from a recorded bag read by an independent reader.

A GNC engineer plots the node's outputs by name (PlotJuggler shows
``/allocation_fields/<name>/position``). A live ``allocator_node`` in ``/sc1`` is recorded
with ``rw-allocator record --node``; the bag is then decoded with ``mcap-ros2-support`` (not
rosbags, not this package) and every status field of the table in ``docs/status.md``
(generated from ``STATUS_FIELDS`` by ``status_table_markdown``) is extracted from
``allocation_fields`` by its name and from ``allocation_status`` at its documented position;
``wheel_commands`` and ``wheel_status`` by wheel name; the three body-torque vectors; all
paired by header stamp.
"""

import os
from pathlib import Path
import re
import signal

from bag_data import SIX, Tool
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest
from ros_harness import allocate_domain_id, AllocatorClient, assert_clean_exit, NodeProcess
from rw_allocator.config.params_file import load_config
from rw_allocator.runtime.status import STATUS_NAMES, status_table_markdown
from rw_allocator.tools.doc_tables import generated_table

pytestmark = pytest.mark.ros

NODE = '/sc1/allocator_node'

#: Longest wait for discovery and for the recorder to have every answer [s].
TIMEOUT = 20.0

#: Torque commands [N m]: small, large (beyond the envelope: scaled) and zero.
COMMANDS = ((0.01, -0.02, 0.005), (0.3, 0.4, -0.5), (0.0, 0.0, 0.0), (-0.05, 0.0, 0.02))


@pytest.fixture(scope='module')
def domain() -> int:
    """Return this module's ROS domain id (never 0)."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return allocate_domain_id(__name__)


def documented_fields() -> list:
    """Return the field names of the status table of docs/status.md, in order (column 2)."""
    page = (Path(__file__).resolve().parents[2] / 'docs' / 'status.md').read_text(
        encoding='utf-8')
    assert generated_table(page) == status_table_markdown()
    rows = [ln for ln in generated_table(page).splitlines()[2:] if ln.startswith('|')]
    return [re.match(r'\|\s*(\d+)\s*\|\s*`([a-z_0-9]+)`', ln).group(2) for ln in rows]


def stamp_ns(header) -> int:
    """Header stamp of a decoded message [ns]."""
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def record_live(domain: int, tmp_path) -> tuple:
    """Run the node, record it with ``--node``, send speeds and COMMANDS; return the bag."""
    node = NodeProcess(SIX, domain, tmp_path / 'node.log', ['-r', '__ns:=/sc1'])
    rec = client = None
    try:
        rec = Tool(['record', tmp_path / 'bag', '--node', NODE, '--progress'], domain)
        rec.wait_for_line(r'record: ready', TIMEOUT)
        client = AllocatorClient(domain, namespace='/sc1')
        client.wait_for_node(node)
        speeds = np.array([150.0, -80.0, 40.0, 310.0, -220.0, 10.0])    # rad/s, distinct
        client.send_speeds(speeds, load_config(SIX).wheel_names)
        stamps = []
        for torque_B in COMMANDS:
            stamp = client.stamp()
            client.command(torque_B, stamp=stamp)
            stamps.append(stamp.sec * 1_000_000_000 + stamp.nanosec)
        n = len(client.torques)
        rec.wait_for_line(rf'/sc1/allocation_fields={n}\b', TIMEOUT)
        assert rec.finish(signal.SIGINT) == 0, rec.text()
        assert_clean_exit(node)
    finally:
        if client is not None:
            client.close()
        if rec is not None:
            rec.kill()
        node.kill()
    return tmp_path / 'bag' / 'bag.mcap', n, speeds, stamps


def read_independently(path) -> dict:
    """Decode every message of the mcap file with mcap-ros2-support: {topic: [message]}."""
    topics = {}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()], validate_crcs=True)
        for _, channel, _, msg in reader.iter_decoded_messages():
            topics.setdefault(channel.topic, []).append(msg)
    return topics


def test_every_documented_field_by_name_from_a_recorded_bag(domain, tmp_path):
    """allocation_fields by name = allocation_status at the documented position, and more."""
    cfg = load_config(SIX)
    path, n, speeds, stamps = record_live(domain, tmp_path)
    msgs = read_independently(path)
    names = documented_fields()
    assert names == list(STATUS_NAMES) and len(names) >= 20
    assert msgs[NODE + '/config'][0].data.startswith(f'node: {NODE}\n')
    fields = msgs['/sc1/allocation_fields']
    status = msgs['/sc1/allocation_status']
    commands = msgs['/sc1/wheel_commands']
    arrays = msgs['/sc1/wheel_torque_commands']
    wheel_status = msgs['/sc1/wheel_status']
    vectors = {t: msgs[f'/sc1/{t}_torque'] for t in ('commanded', 'achieved', 'unallocated')}
    assert len(fields) == len(status) == len(commands) == len(arrays) == n
    assert len(wheel_status) == n and all(len(v) == n for v in vectors.values())
    assert status[0].layout.dim[0].label == 'status'
    by_stamp = {}
    for k in range(n):
        f = fields[k]
        value = dict(zip(f.name, f.position))
        assert list(f.name) == names and f.velocity == [] and f.effort == []
        for pos, name in enumerate(names):                  # position = the table's row
            assert value[name] == status[k].data[pos], name
        assert all(np.isfinite(list(value.values())))
        t = stamp_ns(f.header)
        assert stamp_ns(commands[k].header) == stamp_ns(wheel_status[k].header) == t
        assert all(stamp_ns(v[k].header) == t and v[k].header.frame_id == 'body'
                   for v in vectors.values())
        # wheel_commands / wheel_status by wheel name
        effort = dict(zip(commands[k].name, commands[k].effort))
        assert list(commands[k].name) == list(cfg.wheel_names) and commands[k].velocity == []
        u = np.array([effort[w] for w in cfg.wheel_names])
        assert np.array_equal(u, np.asarray(arrays[k].data))
        ws = wheel_status[k]
        assert list(ws.name) == list(cfg.wheel_names)
        assert np.allclose(dict(zip(ws.name, ws.position))['rw1'], u[0] / cfg.tau_max[0],
                           rtol=1e-12, atol=0)
        vec = {name: np.array([v[k].vector.x, v[k].vector.y, v[k].vector.z])
               for name, v in vectors.items()}
        assert np.allclose(vec['achieved'], -(cfg.array().W @ u), rtol=1e-12, atol=1e-15)
        assert np.allclose(vec['achieved'] + vec['unallocated'], vec['commanded'],
                           rtol=1e-12, atol=1e-15)
        by_stamp[t] = (value, vec, ws)
    # the stamped commands: found by their stamps, each field meaning what it says
    for stamp, torque_B in zip(stamps, COMMANDS):
        value, vec, ws = by_stamp[stamp]
        assert np.array_equal(vec['commanded'], np.array(torque_B))
        assert value['mode'] == 1.0 and value['tach_fresh'] == 1.0
        assert value['momentum_valid'] == 1.0 and value['separation_valid'] == 1.0
        assert value['min_speed_separation'] == pytest.approx(30.0, rel=1e-12)
        assert np.allclose(dict(zip(ws.name, ws.velocity))['rw4'],
                           cfg.inertia[3] * speeds[3] / cfg.h_max[3], rtol=1e-12)
        scaled = np.linalg.norm(torque_B) > 0.5
        assert value['scaled'] == float(scaled)
        assert (value['torque_utilization'] > 1.0) == scaled
        assert (value['unallocated_norm'] > 1e-6) == scaled
        assert value['facet_valid'] == float(any(torque_B))
