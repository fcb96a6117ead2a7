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
Live replay through the running node equals the offline replay (``@pytest.mark.ros``).

``allocator_node`` (``use_sim_time``), ``rw-allocator record`` and ``rw-allocator play`` run
as subprocesses on this module's own ROS domain, loopback only. Every wait is a bounded wait
for a line a subprocess prints (or for its exit), never a bare sleep.
"""

import json
import os
from pathlib import Path
import re
import signal

from bag_data import closed_loop, mcap_crcs, read_topic, ROOT, SIX, Tool
import numpy as np
import pytest
from ros_harness import allocate_domain_id, assert_clean_exit, NodeProcess
from rosbags.rosbag2 import Reader
from rw_allocator.bag.integrity import read_metadata
from rw_allocator.bag.messages import deserialize, joint_state, values_of, vector3_stamped
from rw_allocator.bag.replay import replay
from rw_allocator.bag.storage import BagWriter, iter_messages, open_bag, write_inputs_bag
from rw_allocator.config.params_file import load_config
from rw_allocator.runtime.status import STATUS_NAMES
from rw_allocator.runtime.topics import JOINT_STATE, VECTOR3_STAMPED
from rw_allocator.tools.cli.main import main
import yaml

pytestmark = pytest.mark.ros

#: Longest wait for discovery (node up, recorder matched) [s].
READY_TIMEOUT = 20.0

#: Longest wait for the recorder to have every expected message after play ends [s].
DRAIN_TIMEOUT = 20.0


@pytest.fixture(scope='module')
def domain() -> int:
    """Return this module's ROS domain id (never 0)."""
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    return allocate_domain_id(__name__)


def test_live_replay_equals_offline_replay(domain, tmp_path):
    """
    Drive the node from a bag with ``play``, record it with ``record``: offline commands.

    ``play --lockstep torque_command:wheel_torque_commands`` waits for the node's answer to
    each command before it goes on, so the node takes every input in bag order even when a
    process falls behind (see the module docstring of ``bag_data``). Two recorders run at
    once: mcap with ``--use-sim-time`` stopped by SIGINT, sqlite3 on wall time stopped by
    SIGTERM. Both bags must hold the offline replay's wheel commands to 1e-12, and its status
    but the clock-dependent tach_age, in the same number and order.
    """
    run = closed_loop(duration_s=3.0)
    params = tmp_path / 'params.yaml'             # the same file for the node and offline:
    doc = yaml.safe_load(SIX.read_text())         # deep histories, so that a process that
    next(iter(doc.values()))['ros__parameters']['qos'] = {'depth': 1000}  # lags loses nothing
    params.write_text(yaml.safe_dump(doc), encoding='utf-8')
    in_bag = run.write(tmp_path / 'input', 'mcap')
    offline = replay(in_bag, tmp_path / 'offline', load_config(params))
    n_cmd = offline.torque_steps
    procs = []
    node = NodeProcess(params, domain, tmp_path / 'node.log', ['-p', 'use_sim_time:=true'])
    try:
        recorders = {}
        for storage, extra in (('mcap', ['--use-sim-time']), ('sqlite3', [])):
            recorders[storage] = Tool(
                ['record', tmp_path / f'live_{storage}', '--storage', storage, '--topics',
                 'wheel_torque_commands', 'allocation_status', '--progress', *extra], domain)
            procs.append(recorders[storage])
        for r in recorders.values():       # subscribed and matched with the node's publishers
            r.wait_for_line(r'record: ready', READY_TIMEOUT)
        play = Tool(['play', in_bag, '--topics', 'torque_command', 'wheel_speeds',
                     '--wait-for-subscribers', READY_TIMEOUT, '--delay', '0.5',
                     '--lockstep', 'torque_command:wheel_torque_commands'], domain)
        procs.append(play)
        assert play.finish(timeout=READY_TIMEOUT + 60.0) == 0, play.text()
        assert 'no subscriber' not in play.text() and 'without a reply' not in play.text()
        assert f'done: {2 * n_cmd} message(s)' in play.text(), play.text()
        for r in recorders.values():
            r.wait_for_line(rf'/wheel_torque_commands={n_cmd}\b', DRAIN_TIMEOUT)
        assert recorders['mcap'].finish(signal.SIGINT) == 0
        assert recorders['sqlite3'].finish(signal.SIGTERM) == 0
        assert node.alive, node.output()
        out = assert_clean_exit(node)
    finally:
        for p in procs:
            p.kill()
        node.kill()
    assert 'rejected' not in out, out
    fields = list(STATUS_NAMES)
    age = fields.index('tach_age')
    t_off, u_off = offline.outputs['wheel_torque_commands']
    _, s_off = offline.outputs['allocation_status']
    for storage, rec in recorders.items():
        text = rec.text()
        assert 'Traceback' not in text and 'never published' not in text, text
        live = tmp_path / f'live_{storage}'
        assert (live / 'metadata.yaml').exists()
        with Reader(live) as reader:                    # a complete rosbag2 bag
            assert {c.topic: c.msgcount for c in reader.connections} == {
                '/wheel_torque_commands': n_cmd, '/allocation_status': n_cmd}
        crcs = 'CRCs valid: 1/1 chunks, data, summary' if storage == 'mcap' else (
            'no CRCs in the sqlite3 format: counts and message checksums')
        assert (f'record: verified {live}: {2 * n_cmd} message(s) on 2 topic(s) read back, '
                f'counts match; {crcs}') in text, text
        # it kept up, says so, and the bag's metadata says it too
        assert f'record: kept up: {2 * n_cmd} message(s) taken' in text, text
        custom = read_metadata(live)['rosbag2_bagfile_information']['custom_data']
        assert custom['rw_allocator.record.received'] == str(2 * n_cmd)
        assert custom['rw_allocator.record.lost'] == '0'
        assert 0.0 < float(custom['rw_allocator.record.lag_max_s']) < DRAIN_TIMEOUT
        if storage == 'mcap':                           # and by the independent reader
            independent = mcap_crcs(live / 'live_mcap.mcap')
            assert all(independent.chunks) and independent.data and independent.summary_valid
            assert independent.counts == {'/wheel_torque_commands': n_cmd,
                                          '/allocation_status': n_cmd}
        t_live, u_live = read_topic(live, '/wheel_torque_commands')
        _, s_live = read_topic(live, '/allocation_status')
        assert u_live.shape == u_off.shape == (n_cmd, 6)
        assert np.abs(u_live - u_off).max() <= 1e-12
        assert np.array_equal(u_live, run.u_loop)       # and the simulator's, bit for bit
        keep = [k for k in range(len(fields)) if k != age]
        assert np.abs(s_live[:, keep] - s_off[:, keep]).max() <= 1e-12
        assert np.all(s_live[:, age] <= 0.02)           # fresh, about the 10 ms of the bag
        assert np.all(np.diff(t_live) >= 0)
        if storage == 'mcap':                           # /clock carried the bag's time
            assert abs(int(t_live[-1]) - int(t_off[-1])) <= 20_000_000
            assert np.all(t_live >= t_off[0])


def test_four_wheel_bag_replays_without_a_params_file(domain, tmp_path, capsys):
    """
    A bag of a four-wheel node in /sc1 replays with the bag's own configuration.

    A four-wheel bag replayed against the six-wheel defaults must not give
    "max |diff| inf". The node publishes ``~/config`` (transient local) at activation;
    ``record --node`` subscribes to it with a transient-local subscription and so records it
    although it was published before the recorder started. ``replay`` without
    ``--params-file`` then uses it, and every compared output (wheel_torque_commands,
    wheel_commands, allocation_status, allocation_fields, wheel_status, the three torque
    vectors) equals the recording; a params file with other wheels is refused with both
    config ids unless ``--ignore-bag-config``. ``play --namespace`` moves the bag's root
    topics into /sc1.
    """
    four = ROOT / 'config' / 'four_pyramid.yaml'
    run = closed_loop(duration_s=2.0, params_file=four)
    in_bag = run.write(tmp_path / 'input', 'mcap')
    n_cmd = run.torque_B.shape[0]
    params = tmp_path / 'params.yaml'
    doc = yaml.safe_load(four.read_text())
    next(iter(doc.values()))['ros__parameters']['qos'] = {'depth': 1000}
    params.write_text(yaml.safe_dump(doc), encoding='utf-8')
    procs = []
    node = NodeProcess(params, domain, tmp_path / 'node.log',
                       ['-p', 'use_sim_time:=true', '-r', '__ns:=/sc1'])
    try:
        rec = Tool(['record', tmp_path / 'live', '--node', '/sc1/allocator_node',
                    '--use-sim-time', '--progress'], domain)
        procs.append(rec)
        rec.wait_for_line(r'subscribed to /sc1/allocator_node/config', READY_TIMEOUT)
        rec.wait_for_line(r'record: ready', READY_TIMEOUT)
        # the node and the recorder on every input: a recorder matched after the first
        # commands went out missed them (the replay then had no input for their answers)
        play = Tool(['play', in_bag, '--namespace', '/sc1', '--wait-for-subscribers',
                     READY_TIMEOUT, '--subscribers', '2', '--delay', '0.5',
                     '--lockstep', 'torque_command:wheel_torque_commands'], domain)
        procs.append(play)
        assert play.finish(timeout=READY_TIMEOUT + 60.0) == 0, play.text()
        assert '/torque_command -> /sc1/torque_command' in play.text()
        assert f'done: {2 * n_cmd} message(s)' in play.text(), play.text()
        rec.wait_for_line(rf'/sc1/allocation_fields={n_cmd}\b', DRAIN_TIMEOUT)
        assert rec.finish(signal.SIGINT) == 0, rec.text()
        out = assert_clean_exit(node)
    finally:
        for p in procs:
            p.kill()
        node.kill()
    assert 'rejected' not in out, out
    live = tmp_path / 'live'
    with Reader(live) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts['/sc1/allocator_node/config'] == 1, counts
    assert counts['/sc1/wheel_commands'] == counts['/sc1/wheel_status'] == n_cmd
    rc = main(['replay', str(live), str(tmp_path / 'again'), '--namespace', '/sc1',
               '--compare', '--json'])
    text, err = capsys.readouterr()
    assert rc == 0, err
    doc = json.loads(text)
    assert doc['config_source'] == '/sc1/allocator_node/config of the bag'
    assert doc['config_id'] == load_config(four).config_id and doc['node'] == '/sc1/allocator_node'
    rows = {r['topic']: r for r in doc['compare']}
    for topic in ('wheel_torque_commands', 'wheel_commands', 'allocation_status',
                  'allocation_fields', 'wheel_status', 'commanded_torque', 'achieved_torque',
                  'unallocated_torque'):
        r = rows['/sc1/' + topic]
        assert r['recorded'] == r['replayed'] == r['matched'] == n_cmd, r
        assert r['max_abs_diff'] <= 1e-12, r
    assert rows['/sc1/allocation_fields']['not_compared'] == ['tach_age']
    # another wheel configuration: refused, both ids named, nothing written
    rc = main(['replay', str(live), str(tmp_path / 'six'), '--namespace', '/sc1',
               '--params-file', str(SIX)])
    _, err = capsys.readouterr()
    six_id, four_id = load_config(SIX).config_id, load_config(four).config_id
    assert rc == 2 and err.count('\n') == 1 and six_id in err and four_id in err, err
    assert not (tmp_path / 'six').exists()
    rc = main(['replay', str(live), str(tmp_path / 'six'), '--namespace', '/sc1',
               '--params-file', str(SIX), '--ignore-bag-config'])
    assert rc == 0, capsys.readouterr().err


def test_record_duration_without_publishers(domain, tmp_path):
    """``record --duration``: stops by itself, finalizes an (empty) bag, names what it missed."""
    rec = Tool(['record', tmp_path / 'empty', '--topics', '/nobody_publishes_this',
                '--duration', '1.0'], domain)
    try:
        assert rec.finish(timeout=20.0) == 0, rec.text()
    finally:
        rec.kill()
    assert 'warning: /nobody_publishes_this was never published' in rec.text()
    with Reader(tmp_path / 'empty') as reader:
        assert reader.message_count == 0
    assert [p.name for p in tmp_path.iterdir()] == ['empty']


def slow_bag(path: Path, n: int = 50) -> Path:
    """Write a bag of n wheel speed readings and n torque commands, 0.1 s apart (5 s)."""
    t = 1_000_000_000 + 100_000_000 * np.arange(n)
    return write_inputs_bag(path, ['rw1', 'rw2', 'rw3'], speeds_t_ns=t,
                            wheel_speeds_rad_s=np.zeros((n, 3)), torque_t_ns=t + 1,
                            torque_B=np.zeros((n, 3)))


def test_record_all_and_regex_take_topics_as_they_appear(domain, tmp_path):
    """
    ``record --all`` records every topic, ``--regex`` those it matches, both as they appear.

    The recorders start first (ready after their discovery window, with nothing to record);
    ``play --remap`` then brings up /wheel_speeds and /sc7/tc (the bag's /torque_command),
    which neither recorder had seen: each subscribes when they appear.
    """
    n = 10
    bag = slow_bag(tmp_path / 'slow', n)
    procs = []
    try:
        every = Tool(['record', tmp_path / 'all', '--all', '--progress'], domain)
        some = Tool(['record', tmp_path / 'some', '--regex', r'^/sc7/', '--progress'], domain)
        procs += [every, some]
        for r in (every, some):
            r.wait_for_line(r'record: ready', READY_TIMEOUT)
        # --wait-for-subscribers is met by the first recorder that subscribes; the delay
        # gives the other one its discovery too (on a loaded CI machine 1 s was not enough)
        play = Tool(['play', bag, '--no-clock', '--remap', '/torque_command:=/sc7/tc',
                     '--wait-for-subscribers', READY_TIMEOUT, '--delay', '3.0'], domain)
        procs.append(play)
        assert play.finish(timeout=READY_TIMEOUT + 30.0) == 0, play.text()
        assert 'publishing /torque_command -> /sc7/tc' in play.text()
        every.wait_for_line(rf'/sc7/tc={n}\b', DRAIN_TIMEOUT)
        some.wait_for_line(rf'/sc7/tc={n}\b', DRAIN_TIMEOUT)
        for r in (every, some):
            assert r.finish(signal.SIGINT) == 0, r.text()
    finally:
        for p in procs:
            p.kill()
    with Reader(tmp_path / 'all') as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts['/sc7/tc'] == counts['/wheel_speeds'] == n, counts
    with Reader(tmp_path / 'some') as reader:
        assert {c.topic: c.msgcount for c in reader.connections} == {'/sc7/tc': n}


def test_play_stops_on_sigterm(domain, tmp_path):
    """SIGTERM stops ``play`` between two messages: exit 0, the count of what it published."""
    play = Tool(['play', slow_bag(tmp_path / 'slow'), '--no-clock'], domain)
    try:
        play.wait_for_line(r'play: playing 2 topic\(s\)', READY_TIMEOUT)
        assert play.finish(signal.SIGTERM) == 0, play.text()
    finally:
        play.kill()
    m = re.search(r'stopped by a signal after (\d+) message\(s\)', play.text())
    assert m, play.text()
    assert int(m.group(1)) < 100                    # the 5 s bag of 100 was cut short
    assert 'Traceback' not in play.text()


def test_play_lockstep_without_a_replier_is_one_line(domain, tmp_path):
    """``--lockstep`` with nobody publishing the reply topic: one error line, exit 2."""
    play = Tool(['play', slow_bag(tmp_path / 'slow', 5), '--lockstep',
                 'torque_command:no_reply_here', '--lockstep-timeout', '0.5'], domain)
    try:
        rc = play.finish(timeout=20.0)
    finally:
        play.kill()
    err = ''.join(play.err)
    assert rc == 2, play.text()
    assert err == ('rw-allocator: error: --lockstep: nobody publishes /no_reply_here '
                   '(waited 0.5 s)\n'), err


def test_record_node_takes_a_best_effort_tachometer_that_comes_later(domain, tmp_path):
    """
    ``record --node``: an input topic with no publisher yet is recorded from any publisher.

    The node's own best-effort subscription puts ``wheel_speeds`` in the graph before anyone
    publishes it; a recorder that subscribed reliable then would never match a sensor-data
    (best effort) tachometer that came later: no wheel speeds in the bag.
    """
    from ros_harness import AllocatorClient
    from rclpy.qos import qos_profile_sensor_data
    node = NodeProcess(SIX, domain, tmp_path / 'node.log', ['-r', '__ns:=/sc1'])
    rec = None
    client = None
    try:
        rec = Tool(['record', tmp_path / 'bag', '--node', '/sc1/allocator_node',
                    '--progress'], domain)
        rec.wait_for_line(r'subscribed to /sc1/wheel_speeds', READY_TIMEOUT)
        rec.wait_for_line(r'record: ready', READY_TIMEOUT)
        client = AllocatorClient(domain, namespace='/sc1', tach_qos=qos_profile_sensor_data)
        assert client.spin_until(lambda: client.pub_joint.get_subscription_count() >= 2,
                                 READY_TIMEOUT)
        names = [f'rw{k}' for k in range(1, 7)]
        for _ in range(5):
            client.publish_joint_state(names, [10.0, 20.0, 30.0, 40.0, 50.0, 60.0])
            client.command([0.01, 0.02, 0.03])
        rec.wait_for_line(r'/sc1/wheel_speeds=5\b', DRAIN_TIMEOUT)
        assert rec.finish(signal.SIGINT) == 0, rec.text()
    finally:
        if client is not None:
            client.close()
        if rec is not None:
            rec.kill()
        node.kill()
    with Reader(tmp_path / 'bag') as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert (counts['/sc1/wheel_speeds'], counts['/sc1/torque_command']) == (5, 5), counts


def test_play_lockstep_never_answers_itself_from_a_recorded_node_bag(domain, tmp_path):
    """
    A bag of a node in /sc1 holds its answers; ``play --lockstep`` does not play them.

    Played, ``/sc1/wheel_torque_commands`` answered every command itself with no node
    running (and would mix old answers with a live node's); and ``--namespace /sc1`` moved
    the bag's /sc1 topics to /sc1/sc1.
    """
    run = closed_loop(duration_s=0.2)
    src = write_inputs_bag(tmp_path / 'in', run.names, speeds_t_ns=run.speeds_t_ns,
                           wheel_speeds_rad_s=run.wheel_speeds, torque_t_ns=run.torque_t_ns,
                           torque_B=run.torque_B, namespace='/sc1')
    bag = tmp_path / 'sc1'
    assert main(['replay', str(src), str(bag), '--namespace', '/sc1', '--params-file',
                 str(SIX)]) == 0
    play = Tool(['play', bag, '--no-clock', '--namespace', '/sc1', '--lockstep',
                 'torque_command:wheel_torque_commands', '--lockstep-timeout', '1'], domain)
    try:
        rc = play.finish(timeout=30.0)
    finally:
        play.kill()
    assert rc == 2, play.text()
    assert 'nobody publishes /sc1/wheel_torque_commands' in play.text(), play.text()
    assert ('not playing /sc1/wheel_torque_commands: it is the --lockstep reply'
            in play.text()), play.text()


def _joint_rows(path: Path, topic: str) -> np.ndarray:
    """Read a JointState topic of a bag as rows of position, velocity, effort."""
    reader = open_bag(path)
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        rows = [values_of(c.msgtype, deserialize(raw, c.msgtype))[0]
                for c, _, raw in iter_messages(reader, conns)]
    finally:
        reader.close()
    return np.vstack(rows) if rows else np.zeros((0, 0))


def test_live_bounds_targets_and_health_equal_the_offline_replay(domain, tmp_path):
    """
    Real wheels through the running node: ~/wheel_bounds, ~/wheel_health and the answers.

    The closed loop's speeds and commands, plus a wheel_speed_targets JointState every
    0.5 s, go through the node with power and speed limits and the health monitor on
    (``play --lockstep``); what ``record`` took must be the offline replay's, message for
    message, to 1e-12.
    """
    run = closed_loop(duration_s=2.0)
    params = tmp_path / 'params.yaml'
    doc = yaml.safe_load(SIX.read_text())
    section = next(iter(doc.values()))['ros__parameters']
    section.update({'qos': {'depth': 1000}, 'power_limit': [3.0], 'max_speed': [150.0],
                    'health': {'mode': 'report', 'persistence': 0.5}})
    params.write_text(yaml.safe_dump(doc), encoding='utf-8')
    cfg = load_config(params)
    names = list(cfg.wheel_names)
    rng = np.random.default_rng(3)
    in_bag = tmp_path / 'input'
    with BagWriter(in_bag, 'mcap') as w:
        for topic, msgtype in (('/wheel_speeds', JOINT_STATE),
                               ('/wheel_speed_targets', JOINT_STATE),
                               ('/torque_command', VECTOR3_STAMPED)):
            w.add_topic(topic, msgtype)
        for k, (ts, tc) in enumerate(zip(run.speeds_t_ns.tolist(), run.torque_t_ns.tolist())):
            speeds = joint_state(names, run.wheel_speeds[k], ts)
            w.write_msg('/wheel_speeds', JOINT_STATE, ts, speeds)
            if k % 25 == 0:
                w.write_msg('/wheel_speed_targets', JOINT_STATE, ts + 1, joint_state(
                    names[::-1], rng.uniform(-50.0, 50.0, len(names)), ts + 1))
            w.write_msg('/torque_command', VECTOR3_STAMPED, tc,
                        vector3_stamped(run.torque_B[k], tc))
    offline = replay(in_bag, tmp_path / 'offline', cfg)
    assert offline.rejected == {}
    n_cmd = offline.torque_steps
    procs = []
    node = NodeProcess(params, domain, tmp_path / 'node.log', ['-p', 'use_sim_time:=true'])
    try:
        # --node subscribes to what the node publishes once the graph shows it (named
        # --topics subscribed at once, and on a loaded machine the node's publishers were
        # not matched yet when the 2 s of play were over: 0 recorded)
        rec = Tool(['record', tmp_path / 'live', '--node', '/allocator_node', '--progress',
                    '--use-sim-time'], domain)
        procs.append(rec)
        rec.wait_for_line(r'subscribed to /allocator_node/config', READY_TIMEOUT)
        rec.wait_for_line(r'record: ready', READY_TIMEOUT)
        play = Tool(['play', in_bag, '--topics', 'torque_command', 'wheel_speeds',
                     'wheel_speed_targets', '--wait-for-subscribers', READY_TIMEOUT,
                     '--delay', '0.5', '--lockstep', 'torque_command:wheel_torque_commands'],
                    domain)
        procs.append(play)
        assert play.finish(timeout=READY_TIMEOUT + 60.0) == 0, play.text()
        rec.wait_for_line(rf'wheel_bounds={n_cmd} .*wheel_health={n_cmd} '
                          rf'.*wheel_torque_commands={n_cmd}\b', DRAIN_TIMEOUT)
        assert rec.finish(signal.SIGINT) == 0
        out = assert_clean_exit(node)
    finally:
        for p in procs:
            p.kill()
        node.kill()
    assert 'rejected' not in out, out
    live = tmp_path / 'live'
    _, u_live = read_topic(live, '/wheel_torque_commands')
    assert np.abs(u_live - offline.outputs['wheel_torque_commands'][1]).max() <= 1e-12
    for topic in ('wheel_bounds', 'wheel_health'):
        rows = _joint_rows(live, f'/allocator_node/{topic}')
        assert rows.shape == offline.outputs[topic][1].shape == (n_cmd, 18), topic
        diff = np.abs(rows - offline.outputs[topic][1])
        assert diff.max() <= 1e-12, (topic, np.unravel_index(np.argmax(diff), diff.shape))
    # the bounds bind somewhere, the targets were in force
    assert np.any(offline.outputs['wheel_bounds'][1][:, 6:12] < 0.2)
    _, status = offline.outputs['allocation_status']
    assert status[-1, STATUS_NAMES.index('target_projection_valid')] == 1.0
