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

"""Offline bag replay (``rw-allocator replay``): no DDS, real rosbag2 bags (mcap, sqlite3)."""

import json
import math
from pathlib import Path
import re
import shutil
import sqlite3
import subprocess
import sys

from bag_data import allocate, closed_loop, mcap_crcs, read_topic, ROOT, Run, SIX, T0_NS
from conftest import FUZZ
import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.serde import SerdeError
from rw_allocator.bag import storage as bag_storage
from rw_allocator.bag.base import BagError, DamagedBagError
from rw_allocator.bag.integrity import DIGEST_KEY
from rw_allocator.bag.messages import (
    deserialize, joint_state, MessageError, normalize_cdr, serialize, string, TYPESTORE,
    uint8_array, vector3_stamped)
from rw_allocator.bag.replay import load_replay_config, replay
from rw_allocator.bag.storage import (
    BAG_VERSION, BagWriter, iter_messages, open_bag, verify_bag, write_inputs_bag)
from rw_allocator.config.config import config_from_parameters
from rw_allocator.config.params_file import load_config
from rw_allocator.control.step import StepInputs, StepState
from rw_allocator.control.wheel_limits import applied_torque
from rw_allocator.runtime.allocator_runtime import (AllocatorRuntime, build_step, CommandOutput,
                                                    StatusOutput, vector_of)
from rw_allocator.runtime.config_topic import config_from_yaml, config_yaml
from rw_allocator.runtime.status import STATUS_NAMES
from rw_allocator.runtime.topics import (
    DIAGNOSTIC_ARRAY, JOINT_STATE, STRING, UINT8_ARRAY, VECTOR3_STAMPED)
from rw_allocator.tools.cli.main import main
import yaml

STORAGES = ('mcap', 'sqlite3')
DT_NS = 20_000_000


@pytest.fixture(scope='module')
def run():
    """Return the closed-loop run every input bag is made from (3 s, 151 ticks)."""
    return closed_loop()


@pytest.fixture(scope='module', params=STORAGES)
def input_bag(request, run, tmp_path_factory) -> Path:
    """Return the run's inputs as a bag, once per storage plugin."""
    return run.write(tmp_path_factory.mktemp('in') / f'in_{request.param}', request.param)


def cli(capsys, *argv):
    """Run rw-allocator in-process: (exit status, stdout, stderr)."""
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert 'Traceback' not in out + err
    return rc, out, err


def leftovers(directory: Path) -> list:
    """Return the hidden partial bags left in a directory (there must be none)."""
    return sorted(p.name for p in directory.iterdir() if p.name.endswith('.partial'))


def write_params(path: Path, **params) -> Path:
    """Write a ROS 2 parameter file: six_wheel.yaml with some parameters replaced."""
    doc = yaml.safe_load(SIX.read_text())
    section = next(iter(doc.values()))['ros__parameters']       # keyed /**: (any node)
    for name, value in params.items():
        keys = name.split('.')
        d = section
        for k in keys[:-1]:
            d = d.setdefault(k, {})
        d[keys[-1]] = value
    path.write_text(yaml.safe_dump(doc), encoding='utf-8')
    return path


def custom_bag(path: Path, messages, storage: str = 'mcap', topics=None) -> Path:
    """
    Write a bag from (topic, msgtype, t_ns, raw bytes or rosbags message) tuples.

    :param topics: extra connections (topic, msgtype, msgdef, digest) to register first
    """
    with BagWriter(path, storage) as w:
        for topic, msgtype, msgdef, digest in topics or ():
            w.add_topic(topic, msgtype, msgdef=msgdef, digest=digest)
        for topic, msgtype, t, data in messages:
            if isinstance(data, bytes):
                w.write(topic, msgtype, t, data)
            else:
                w.write_msg(topic, msgtype, t, data)
    return path


def run_messages(run, ticks=None):
    """Return the run's inputs as custom_bag tuples (the first ``ticks`` ticks)."""
    out = []
    for k in range(run.torque_B.shape[0] if ticks is None else ticks):
        out.append(('/wheel_speeds', JOINT_STATE, int(run.speeds_t_ns[k]),
                    joint_state(run.names, run.wheel_speeds[k], int(run.speeds_t_ns[k]))))
        out.append(('/torque_command', VECTOR3_STAMPED, int(run.torque_t_ns[k]),
                    vector3_stamped(run.torque_B[k], int(run.torque_t_ns[k]))))
    return out


# ---------------------------------------------------------------------- the replay
def test_replay_reproduces_the_closed_loop(run, input_bag, tmp_path):
    """Offline replay gives, bit for bit, the commands the simulator's allocator gave."""
    cfg = load_config(SIX)
    res = replay(input_bag, tmp_path / 'out', cfg)
    n_ticks = run.torque_B.shape[0]
    assert res.torque_steps == n_ticks and res.momentum_steps == 0
    assert res.warnings == []
    assert np.array_equal(res.wheel_torques, run.u_loop)
    # the null-space feedback is really in play: the commands depend on the wheel speeds
    assert np.abs(res.wheel_torques - allocate(cfg, run, tach=False)).max() > 1e-3
    t, u = read_topic(tmp_path / 'out', '/wheel_torque_commands')
    assert np.array_equal(u, run.u_loop)
    assert np.array_equal(t, run.torque_t_ns)          # logged when the command came
    t_s, status = read_topic(tmp_path / 'out', '/allocation_status')
    assert np.array_equal(t_s, run.torque_t_ns)
    fields = list(STATUS_NAMES)
    assert status.shape == (n_ticks, len(fields))
    age = status[:, fields.index('tach_age')]
    assert np.allclose(age, 0.01, rtol=0, atol=1e-12)  # command time - tach stamp
    assert np.all(status[:, fields.index('tach_fresh')] == 1.0)
    assert res.storage == input_bag.name.split('_')[1]


def test_output_bag_is_a_complete_rosbag2_bag(run, input_bag, tmp_path):
    """metadata.yaml is there, rosbags reads it, and the inputs are copied byte for byte."""
    out = tmp_path / 'out'
    res = replay(input_bag, out, load_config(SIX))
    storage = input_bag.name.split('_')[1]
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == storage
    assert meta['relative_file_paths'] == [f'out.{"mcap" if storage == "mcap" else "db3"}']
    assert meta['version'] == BAG_VERSION
    assert meta['custom_data']['rw_allocator.config_id'] == res.config_id
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in meta['topics_with_message_count']}
    n_ticks = run.torque_B.shape[0]
    assert counts['/wheel_torque_commands'] == counts['/allocation_status'] == n_ticks
    assert counts['/wheel_speeds'] == counts['/torque_command'] == n_ticks
    assert counts['/diagnostics'] >= 3 * 5            # 5 Hz over 3 s, plus level changes
    assert leftovers(tmp_path) == []
    with Reader(out) as reader, Reader(input_bag) as original:
        assert reader.message_count == sum(counts.values())
        assert reader.start_time == T0_NS
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types['/diagnostics'] == DIAGNOSTIC_ARRAY
        assert all(c.msgdef.data for c in reader.connections)   # self-describing bag
        copied = [(c.topic, t, raw) for c, t, raw in reader.messages()
                  if c.topic in ('/wheel_speeds', '/torque_command')]
        assert copied == [(c.topic, t, raw) for c, t, raw in original.messages()]
        diag = [deserialize(raw, c.msgtype) for c, t, raw in reader.messages()
                if c.topic == '/diagnostics']
    values = {kv.key: kv.value for kv in diag[-1].status[0].values}
    assert values['config_id'] == res.config_id and values['mode'] == 'torque'
    assert diag[-1].status[0].name == '/allocator_node: allocation'


@pytest.mark.parametrize('storage', STORAGES)
def test_output_storage_can_differ_from_the_input(input_bag, tmp_path, storage):
    """--storage converts: an mcap input can give a sqlite3 output and the other way round."""
    replay(input_bag, tmp_path / 'out', load_config(SIX), storage=storage)
    meta = yaml.safe_load((tmp_path / 'out' / 'metadata.yaml').read_text())
    assert meta['rosbag2_bagfile_information']['storage_identifier'] == storage
    _, u = read_topic(tmp_path / 'out', '/wheel_torque_commands')
    assert u.shape == (151, 6)


def test_replay_is_deterministic(input_bag, tmp_path):
    """Two replays write the same messages at the same log times."""
    cfg = load_config(SIX)
    for name in ('a', 'b'):
        replay(input_bag, tmp_path / name, cfg)
    msgs = []
    for name in ('a', 'b'):
        with Reader(tmp_path / name) as reader:
            msgs.append([(c.topic, t, raw) for c, t, raw in reader.messages()])
    assert msgs[0] == msgs[1]


@pytest.mark.parametrize('params, law', [
    ({'allocation_law': 'l2'}, None),                  # another law in the file
    ({}, 'l2'),                                        # the same, from --law
    ({'allocation_law': 'blend', 'blend_k': 0.5}, None),   # the blend of the two
    ({'null_space.gain': 0.05}, None),                 # weaker null-space feedback
    ({'max_torque': [0.15]}, None),                    # smaller torque limits: saturation
    ({'tach_timeout': 0.005}, None),                   # 10 ms old tach data is stale
])
def test_other_params_change_the_commands_as_the_core_says(run, input_bag, tmp_path,
                                                           capsys, params, law):
    """Replay with another parameter file gives exactly AllocationStep's commands."""
    pfile = write_params(tmp_path / 'params.yaml', **params)
    cfg = load_replay_config(pfile, law)
    expected = allocate(cfg, run)
    res = replay(input_bag, tmp_path / 'out', cfg, compare=True)
    assert np.abs(res.wheel_torques - expected).max() <= 1e-12
    base = allocate(load_config(SIX), run)
    change = float(np.abs(res.wheel_torques - base).max())
    assert change > 1e-4
    if 'tach_timeout' in params:                       # stale: feed-forward only
        assert np.array_equal(res.wheel_torques, allocate(cfg, run, tach=False))
    # --compare against a bag that holds the six_wheel.yaml commands
    first = tmp_path / 'first'
    replay(input_bag, first, load_config(SIX))
    argv = ['replay', first, tmp_path / 'cmp', '--params-file', pfile, '--compare',
            '--ignore-bag-config']                     # other limits: another config_id
    rc, out, err = cli(capsys, *(argv + (['--law', law] if law else [])))
    assert rc == 1 and err.count('\n') == 1, err     # the commands differ: --compare fails
    assert '/wheel_torque_commands differs by' in err
    line = next(ln for ln in out.splitlines() if ln.strip().startswith('/wheel_torque'))
    cols = line.split()
    assert cols[1:4] == [str(run.torque_B.shape[0])] * 3        # recorded, replayed, matched
    assert float(cols[4]) == pytest.approx(change, rel=1e-3)


def test_compare_same_params_is_zero(input_bag, tmp_path, capsys):
    """Replaying a replay with the same parameters: every matched difference is 0."""
    replay(input_bag, tmp_path / 'first', load_config(SIX))
    rc, out, err = cli(capsys, 'replay', tmp_path / 'first', tmp_path / 'second',
                       '--params-file', SIX, '--compare', '--json')
    assert rc == 0, err
    doc = json.loads(out)
    rows = {r['topic']: r for r in doc['compare']}
    for topic in ('/wheel_torque_commands', '/wheel_commands', '/allocation_status',
                  '/allocation_fields', '/wheel_status', '/commanded_torque',
                  '/achieved_torque', '/unallocated_torque'):
        assert rows[topic]['matched'] == rows[topic]['recorded'] == 151, topic
        assert rows[topic]['max_abs_diff'] == 0.0, topic
    assert rows['/allocation_status']['not_compared'] == ['tach_age']
    assert rows['/wheel_speed_commands']['recorded'] == 0


def test_compare_finds_a_changed_element_by_name(input_bag, tmp_path, capsys):
    """A recording whose wheel_status differs in one wheel's effort: named in --compare."""
    replay(input_bag, tmp_path / 'first', load_config(SIX))
    bad = tmp_path / 'bad'
    reader = open_bag(tmp_path / 'first')
    try:
        with BagWriter(bad) as w:
            for c, t, raw in iter_messages(reader):
                if c.topic == '/wheel_status':
                    msg = deserialize(raw, c.msgtype)
                    msg.effort = msg.effort.copy()
                    msg.effort[2] += 1e-3           # rw3's null-space torque [N m]
                    raw = serialize(msg, c.msgtype)
                w.write(c.topic, c.msgtype, t, raw)
    finally:
        reader.close()
    rc, out, err = cli(capsys, 'replay', bad, tmp_path / 'again', '--params-file', SIX,
                       '--compare', '--json')
    assert rc == 1 and '/wheel_status differs by 1.000e-03' in err, err
    rows = {r['topic']: r for r in json.loads(out)['compare']}
    assert rows['/wheel_status']['max_abs_diff'] == pytest.approx(1e-3, rel=1e-9)
    assert rows['/wheel_status']['where'] == 'effort.rw3'
    assert rows['/wheel_torque_commands']['max_abs_diff'] == 0.0


def four_wheel_bag(path: Path, node: str = '/allocator_node', ns: str = '') -> tuple:
    """Write a four-wheel run's inputs after the node's ~/config, as a node publishes it."""
    four = ROOT / 'config' / 'four_pyramid.yaml'
    run4 = closed_loop(duration_s=1.0, params_file=four)
    cfg = load_config(four)
    msgs = [(f'{node}/config', STRING, T0_NS - 1_000_000, string(config_yaml(cfg, node)))]
    msgs += [(ns + topic, msgtype, t, msg) for topic, msgtype, t, msg in run_messages(run4)]
    return custom_bag(path, msgs), run4, cfg


def test_a_bag_with_its_config_replays_without_a_params_file(tmp_path, capsys):
    """The bag's ~/config is the default; a mismatch is refused."""
    bag, run4, cfg = four_wheel_bag(tmp_path / 'four')
    res = replay(bag, tmp_path / 'out')
    assert res.config_id == cfg.config_id and res.node_name == '/allocator_node'
    assert res.config_source == '/allocator_node/config of the bag'
    assert np.array_equal(res.wheel_torques, allocate(cfg, run4))
    assert np.array_equal(res.wheel_torques, run4.u_loop)
    reader = open_bag(tmp_path / 'out')                 # the replay publishes ~/config too
    try:
        conns = [c for c in reader.connections if c.topic == '/allocator_node/config']
        texts = [deserialize(raw, STRING).data for _, _, raw in iter_messages(reader, conns)]
    finally:
        reader.close()
    assert len(texts) == 1 and config_from_yaml(texts[0]) == (cfg, '/allocator_node')
    # the CLI without --params-file: the same; with the six-wheel file: exit 2, both ids
    rc, out, err = cli(capsys, 'replay', bag, tmp_path / 'cli')
    assert rc == 0 and '(/allocator_node/config of the bag)' in out, err
    six = load_config(SIX).config_id
    rc, out, err = cli(capsys, 'replay', bag, tmp_path / 'six', '--params-file', SIX)
    assert rc == 2 and err == (
        f'rw-allocator: error: {bag} was recorded with config_id {cfg.config_id} '
        f'(/allocator_node/config), the given configuration has config_id {six}: not '
        f"replaying (leave out --params-file to use the bag's, or pass "
        f'--ignore-bag-config)\n')
    assert not (tmp_path / 'six').exists()
    rc, out, err = cli(capsys, 'replay', bag, tmp_path / 'six', '--params-file', SIX,
                       '--ignore-bag-config', '--json')
    assert rc == 0 and json.loads(out)['config_id'] == six, err
    # --law without a params file changes the bag's configuration, not its wheels
    rc, out, err = cli(capsys, 'replay', bag, tmp_path / 'l2', '--law', 'l2', '--json')
    doc = json.loads(out)
    assert rc == 0 and doc['law'] == 'l2' and doc['config_id'] == cfg.config_id, err


def test_the_config_of_a_namespaced_node_is_found(tmp_path):
    """/sc1/alloc/config (a renamed node in /sc1) is the config of --namespace /sc1."""
    bag, run4, cfg = four_wheel_bag(tmp_path / 'four', '/sc1/alloc', '/sc1')
    res = replay(bag, None, namespace='/sc1')
    assert res.node_name == '/sc1/alloc' and res.config_id == cfg.config_id
    assert np.array_equal(res.wheel_torques, run4.u_loop)
    other, _, _ = four_wheel_bag(tmp_path / 'other', '/sc2/alloc', '/sc1')
    with pytest.raises(BagError, match=r'has no /sc1/<node>/config .*: pass --params-file'):
        replay(other, None, namespace='/sc1')


def test_keep_recorded(input_bag, tmp_path):
    """--keep-recorded keeps the input's outputs beside the new ones, under /recorded."""
    replay(input_bag, tmp_path / 'first', load_config(SIX))
    replay(tmp_path / 'first', tmp_path / 'second', load_config(SIX), keep_recorded=True)
    t_old, old = read_topic(tmp_path / 'second', '/recorded/wheel_torque_commands')
    t_new, new = read_topic(tmp_path / 'second', '/wheel_torque_commands')
    assert np.array_equal(old, new) and np.array_equal(t_old, t_new)


def test_zero_stamps_use_the_log_time(run, tmp_path):
    """Zero header stamps: the receive (log) time counts, so the result is the same."""
    p = run.write(tmp_path / 'zero', stamped=False)
    res = replay(p, tmp_path / 'out', load_config(SIX))
    assert np.array_equal(res.wheel_torques, run.u_loop)


def test_namespace(run, tmp_path, capsys):
    """A node run in a namespace: --namespace finds its topics; without, a clear error."""
    p = write_inputs_bag(tmp_path / 'ns', run.names, speeds_t_ns=run.speeds_t_ns[:20],
                         wheel_speeds_rad_s=run.wheel_speeds[:20],
                         torque_t_ns=run.torque_t_ns[:20], torque_B=run.torque_B[:20],
                         namespace='sat1')
    rc, out, err = cli(capsys, 'replay', p, tmp_path / 'out', '--params-file', SIX)
    assert rc == 2 and 'nothing to replay' in err and '/sat1/torque_command' in err
    assert '--namespace' in err and not (tmp_path / 'out').exists()
    rc, out, err = cli(capsys, 'replay', p, tmp_path / 'out', '--params-file', SIX,
                       '--namespace', '/sat1')
    assert rc == 0, err
    t, u = read_topic(tmp_path / 'out', '/sat1/wheel_torque_commands')
    assert np.array_equal(u, run.u_loop[:20])


# ---------------------------------------------------------------------- the node's rules
def test_momentum_mode_runs_on_the_control_timer(run, tmp_path):
    """A momentum command starts the control timer: one step per period, speed commands."""
    cfg = load_config(SIX)
    t_m = T0_NS + 5 * DT_NS + 3_000_000
    H = np.array([0.4, -0.2, 0.1])
    msgs = run_messages(run, 10)
    msgs.append(('/momentum_command', VECTOR3_STAMPED, t_m, vector3_stamped(H, t_m)))
    msgs.sort(key=lambda m: m[2])
    msgs = [m for m in msgs if m[0] != '/torque_command' or m[2] < t_m]
    p = custom_bag(tmp_path / 'mom', msgs)
    res = replay(p, tmp_path / 'out', cfg)
    t_u, u = read_topic(tmp_path / 'out', '/wheel_torque_commands')
    t_w, w = read_topic(tmp_path / 'out', '/wheel_speed_commands')
    ticks = t_w
    end = int(run.speeds_t_ns[9])
    assert np.array_equal(ticks, t_m + DT_NS * np.arange(1, (end - t_m) // DT_NS + 1))
    assert res.momentum_steps == ticks.size and res.torque_steps == 5
    # the core's momentum step with the same tach data, tick by tick
    step, state = build_step(cfg), StepState()
    for k, t in enumerate(ticks):
        j = int(np.searchsorted(run.speeds_t_ns, t, side='right')) - 1
        age = (int(t) - int(run.speeds_t_ns[j])) * 1e-9
        u_ref, state, rep = step.step(StepInputs(momentum_B=H, wheel_speeds=run.wheel_speeds[j],
                                                 tach_age=age, dt=0.02), state)
        assert np.abs(u[5 + k] - u_ref).max() <= 1e-12
        assert np.abs(w[k] - rep.speed_commands).max() <= 1e-12


def test_wheel_enabled_reconfigures_like_the_node(run, tmp_path):
    """wheel_enabled disables a wheel between two commands, as the `enabled` parameter."""
    t_e = int(run.speeds_t_ns[10]) + 1_000_000
    msgs = run_messages(run, 20)
    msgs.append(('/wheel_enabled', UINT8_ARRAY, t_e, uint8_array([1, 1, 1, 1, 1, 0])))
    msgs.append(('/wheel_enabled', UINT8_ARRAY, t_e + 1, uint8_array([1, 0])))
    msgs.sort(key=lambda m: m[2])
    res = replay(custom_bag(tmp_path / 'en', msgs), tmp_path / 'out', load_config(SIX))
    values = dict(load_config(SIX).parameters())
    values['enabled'] = [True] * 5 + [False]
    five = config_from_parameters(values)
    sub = Run(five, run.speeds_t_ns[10:20], run.wheel_speeds[10:20],
              run.torque_t_ns[10:20], run.torque_B[10:20], run.u_loop[10:20])
    assert np.abs(res.wheel_torques[10:] - allocate(five, sub)).max() <= 1e-12
    assert np.all(res.wheel_torques[10:, 5] == 0.0)
    assert np.array_equal(res.wheel_torques[:10], run.u_loop[:10])
    assert res.rejected == {'wrong_length': 1}
    assert any('rejected inputs' in w and 'wheel_enabled has 2 values' in w
               for w in res.warnings)


def test_rejected_inputs_are_counted_not_allocated(run, tmp_path):
    """A command stamped 1 s ahead and a NaN command are rejected, as the node does."""
    msgs = run_messages(run, 10)
    t_bad = int(run.torque_t_ns[9]) + 5_000_000
    msgs.append(('/torque_command', VECTOR3_STAMPED, t_bad,
                 vector3_stamped([0.01, 0, 0], t_bad + 1_000_000_000)))
    msgs.append(('/torque_command', VECTOR3_STAMPED, t_bad + 1,
                 vector3_stamped([math.nan, 0, 0], t_bad)))
    res = replay(custom_bag(tmp_path / 'bad', msgs), tmp_path / 'out', load_config(SIX))
    assert res.torque_steps == 10
    assert res.rejected == {'future_stamp': 1, 'nonfinite': 1}
    reader = open_bag(tmp_path / 'out')
    diags = [deserialize(raw, c.msgtype) for c, t, raw in iter_messages(reader)
             if c.topic == '/diagnostics' and t >= t_bad]
    reader.close()
    assert diags[0].status[0].level == 2 and 'future_stamp' in diags[0].status[0].message


# ---------------------------------------------------------------------- bad bags
def test_missing_command_topic_is_an_error(run, tmp_path, capsys):
    """A bag with wheel speeds only: exit 2, one line, no output bag."""
    msgs = [m for m in run_messages(run, 5) if m[0] == '/wheel_speeds']
    p = custom_bag(tmp_path / 'speeds_only', msgs)
    rc, out, err = cli(capsys, 'replay', p, tmp_path / 'out', '--params-file', SIX)
    assert rc == 2
    assert err.startswith('rw-allocator: error: nothing to replay') and err.count('\n') == 1
    assert '/wheel_speeds' in err                      # lists what the bag has
    assert not (tmp_path / 'out').exists() and leftovers(tmp_path) == []


def test_no_wheel_speeds_is_a_warning(run, tmp_path, capsys):
    """Commands without wheel speeds: a warning, feed-forward only, as the node without tach."""
    msgs = [m for m in run_messages(run, 30) if m[0] == '/torque_command']
    p = custom_bag(tmp_path / 'no_tach', msgs)
    rc, out, err = cli(capsys, 'replay', p, tmp_path / 'out', '--params-file', SIX)
    assert rc == 0
    assert 'rw-allocator: warning: no wheel speeds' in err
    t, u = read_topic(tmp_path / 'out', '/wheel_torque_commands')
    sub = Run(run.config, run.speeds_t_ns[:30], run.wheel_speeds[:30],
              run.torque_t_ns[:30], run.torque_B[:30], run.u_loop)
    assert np.array_equal(u, allocate(run.config, sub, tach=False))
    rc, out, err = cli(capsys, 'replay', p, tmp_path / 'strict', '--params-file', SIX,
                       '--strict')
    assert rc == 2 and 'no wheel speeds' in err and not (tmp_path / 'strict').exists()


@pytest.mark.parametrize('storage', STORAGES)
@pytest.mark.parametrize('garbage', [
    b'\x00\x01\x00\x00\x01\x02',                       # truncated Vector3Stamped
    b'\x07\x07\x00\x00' + bytes(40),                   # not a CDR encapsulation
    b'',                                               # empty
    b'\x00\x01\x00\x00' + bytes(8) + (1000).to_bytes(4, 'little') + bytes(8),  # frame_id
    # longer than the message: rosbags raises SerdeError (was an internal error, exit 1)
])
def test_corrupted_message_is_a_warning(run, tmp_path, capsys, storage, garbage):
    """Undecodable bytes: warned about and skipped (the node never sees them); --strict fails."""
    msgs = run_messages(run, 10)
    msgs[7] = (msgs[7][0], msgs[7][1], msgs[7][2], garbage)     # the 4th torque command
    p = custom_bag(tmp_path / 'corrupt', msgs, storage)
    rc, out, err = cli(capsys, 'replay', p, tmp_path / 'out', '--params-file', SIX)
    assert rc == 0
    assert 'warning: skipped 1 undecodable message(s) on /torque_command' in err
    t, u = read_topic(tmp_path / 'out', '/wheel_torque_commands')
    assert u.shape[0] == 9
    assert np.array_equal(np.delete(run.u_loop[:10], 3, axis=0), u)
    rc, out, err = cli(capsys, 'replay', p, tmp_path / 'strict', '--params-file', SIX,
                       '--strict')
    assert rc == 2 and 'undecodable' in err and '(--strict)' in err
    assert not (tmp_path / 'strict').exists() and leftovers(tmp_path) == []


@pytest.mark.parametrize('keep', [
    0.5,                    # half the file
    0.999,                  # only the end of the summary, the footer and the end magic gone
    -1,                     # one byte short of the end magic
])
def test_truncated_mcap_bag_is_an_error(run, tmp_path, capsys, keep):
    """A truncated storage file: exit 2 with one line saying so, no output bag."""
    p = run.write(tmp_path / 'damaged', 'mcap')
    f = p / 'damaged.mcap'
    data = f.read_bytes()
    f.write_bytes(data[:keep] if keep < 0 else data[:int(len(data) * keep)])
    rc, out, err = cli(capsys, 'replay', p, tmp_path / 'out', '--params-file', SIX,
                       '--allow-partial')
    assert rc == 2 and err.count('\n') == 1
    assert err.startswith(f'rw-allocator: error: {p} is damaged: damaged.mcap: the file is '
                          f'truncated: no mcap magic at its end; cannot open it')
    assert not (tmp_path / 'out').exists() and leftovers(tmp_path) == []
    with pytest.raises(DamagedBagError, match='truncated'):
        replay(p, None, load_config(SIX))


# ---------------------------------------------------------------------- damaged bags
def flipped(bag: Path, name: str, offset: int, bit: int, where: Path) -> Path:
    """Copy a bag to ``where`` with one bit of its storage file ``name`` flipped."""
    shutil.copytree(bag, where)
    f = where / name
    data = bytearray(f.read_bytes())
    data[offset] ^= 1 << bit
    f.write_bytes(bytes(data))
    return where


def big_bag(run: Run, path: Path) -> Path:
    """Write the run's inputs and a 20 kB /camera frame per tick: 3 mcap chunks of ~1 MB."""
    rng = np.random.default_rng(5)
    msgs = run_messages(run) + [
        ('/camera', UINT8_ARRAY, int(t) + 1, uint8_array(rng.integers(0, 256, 20_000)))
        for t in run.speeds_t_ns]
    msgs.sort(key=lambda m: m[2])
    return custom_bag(path, msgs)


def test_written_mcap_carries_crcs_the_mcap_reader_validates(run, tmp_path):
    """
    Chunk, data and summary CRCs are non-zero and valid by the independent ``mcap`` reader.

    rosbags 0.11.9 writes them all as 0; the package seals them after rosbags closes the
    file. ``mcap_ros2`` decodes the commands back to the run's values.
    """
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    bag = run.write(tmp_path / 'in', 'mcap')
    crcs = mcap_crcs(bag / 'in.mcap')
    assert crcs.chunks and all(crcs.chunks) and crcs.data and crcs.summary
    assert crcs.summary_valid
    assert crcs.counts == {'/wheel_speeds': 151, '/torque_command': 151}
    with open(bag / 'in.mcap', 'rb') as f:
        reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        got = [[m.vector.x, m.vector.y, m.vector.z] for _, _, _, m in
               reader.iter_decoded_messages(topics=['/torque_command'])]
    assert np.array_equal(np.array(got), run.torque_B)
    res = replay(bag, tmp_path / 'out', load_config(SIX))     # the replay's output bag too
    out = mcap_crcs(tmp_path / 'out' / 'out.mcap')
    assert all(out.chunks) and out.data and out.summary_valid
    assert out.counts == {t: n for t, n in res.counts.items() if n}
    assert res.verified == (f'{sum(res.counts.values())} message(s) on {len(res.counts)} '
                            f'topic(s) read back, '
                            f'counts match; CRCs valid: 1/1 chunks, data, summary')
    big = big_bag(run, tmp_path / 'big')
    assert len(mcap_crcs(big / 'big.mcap').chunks) == 3 and verify_bag(big).endswith(
        'CRCs valid: 3/3 chunks, data, summary')


@pytest.mark.fuzzable
def test_one_flipped_bit_anywhere_in_an_mcap_bag_fails_the_replay(run, tmp_path, capsys):
    """
    One bit flipped at a seeded random offset (and at the ends): exit 2, one line, no output.

    Before the CRCs and the count check, most flips replayed with exit 0 and lost commands
    (or crashed the replay).
    """
    bag = run.write(tmp_path / 'in', 'mcap')
    data = (bag / 'in.mcap').read_bytes()
    size = len(data)
    rng = np.random.default_rng(14)
    n = 2000 if FUZZ else 24
    flips = [(0, 0), (8, 0), (size // 2, 0), (size - 30, 0), (size - 1, 7),
             # ' ' -> '0' in the summary's QoS YAML: rosbags' error has several lines
             (data.rfind(b'liveliness: automatic') - 1, 4)]
    flips += [(int(o), int(b)) for o, b in zip(rng.integers(0, size, n), rng.integers(0, 8, n))]
    for offset, bit in flips:
        damaged = flipped(bag, 'in.mcap', offset, bit, tmp_path / 'bad')
        rc, out, err = cli(capsys, 'replay', damaged, tmp_path / 'out', '--params-file', SIX)
        assert rc == 2 and err.count('\n') == 1, (offset, err)
        assert err.startswith(f'rw-allocator: error: {damaged} is damaged: '), (offset, err)
        assert not (tmp_path / 'out').exists() and leftovers(tmp_path) == []
        shutil.rmtree(damaged)
    print(f'mcap bit flips: {len(flips)} tried, {len(flips)} detected (exit 2)')


def test_damaged_chunk_fails_unless_allow_partial(run, tmp_path, capsys):
    """
    A flipped bit in the last of 3 chunks: exit 2 naming the counts; --allow-partial replays.

    The replay of what was read is the intact replay's beginning, bit for bit; the mcap
    reader finds the same damage; ``play`` refuses the bag before it starts DDS.
    """
    from mcap.stream_reader import CRCValidationError
    bag = big_bag(run, tmp_path / 'big')
    size = (bag / 'big.mcap').stat().st_size
    damaged = flipped(bag, 'big.mcap', int(size * 0.8), 3, tmp_path / 'bad')
    with pytest.raises(CRCValidationError):
        mcap_crcs(damaged / 'big.mcap')
    rc, out, err = cli(capsys, 'replay', damaged, tmp_path / 'out', '--params-file', SIX,
                       '--strict')
    assert rc == 2 and err.count('\n') == 1
    m = re.search(r'message counts differ from metadata.yaml and mcap statistics: '
                  r'/camera read (\d+) of 151, /torque_command read (\d+) of 151, '
                  r'/wheel_speeds read (\d+) of 151 \(nothing written; --allow-partial', err)
    assert m and 'CRC mismatch in chunk 3' in err and 'the reader stopped: ' in err, err
    k = int(m.group(2))
    assert 0 < k < 151 and not (tmp_path / 'out').exists()
    rc, out, err = cli(capsys, 'replay', damaged, tmp_path / 'out', '--params-file', SIX,
                       '--allow-partial', '--strict')
    assert rc == 0
    assert f'PARTIAL input (--allow-partial), read /camera {m.group(1)} of 151, ' \
           f'/torque_command {k} of 151, /wheel_speeds {m.group(3)} of 151' in out
    assert 'warning: ' in err and 'is damaged: ' in err
    _, u = read_topic(tmp_path / 'out', '/wheel_torque_commands')
    assert np.array_equal(u, run.u_loop[:k])
    rc, out, err = cli(capsys, 'replay', damaged, tmp_path / 'json', '--params-file', SIX,
                       '--allow-partial', '--json')
    doc = json.loads(out)
    assert rc == 0 and doc['read']['/torque_command'] == k and doc['damage']
    assert doc['expected']['/torque_command'] == 151
    rc, out, err = cli(capsys, 'play', damaged)
    assert rc == 2 and f'{damaged} is damaged' in err


@pytest.mark.parametrize('damage, message', [
    ('delete_row', 'message counts differ from metadata.yaml: /torque_command read 150 of '
                   '151'),
    ('change_blob', f'message checksums differ ({DIGEST_KEY}): /torque_command'),
    ('truncate', 'database disk image is malformed'),
    ('timestamp_blob', 'a /torque_command message has a log time of type bytes'),  # crashed
    ('data_integer', 'and data of type int (damaged storage)'),    # was read as 5 zero bytes
])
def test_damaged_sqlite3_bag_fails_the_replay(run, tmp_path, capsys, damage, message):
    """sqlite3 has no CRCs: the per-topic counts and message checksums catch the damage."""
    bag = run.write(tmp_path / 'in', 'sqlite3')
    db = bag / 'in.db3'
    con = sqlite3.connect(db)
    row, blob = con.execute('SELECT m.id, m.data FROM messages m JOIN topics t ON '
                            "m.topic_id = t.id WHERE t.name = '/torque_command' "
                            'ORDER BY m.id LIMIT 1 OFFSET 100').fetchone()
    if damage == 'delete_row':
        con.execute('DELETE FROM messages WHERE id = ?', (row,))
    elif damage == 'change_blob':               # one bit of the command's z component
        blob = bytearray(blob)
        blob[-2] ^= 0x10
        con.execute('UPDATE messages SET data = ? WHERE id = ?', (bytes(blob), row))
    elif damage == 'timestamp_blob':            # sqlite3 keeps whatever type a cell has
        con.execute("UPDATE messages SET timestamp = X'00' WHERE id = ?", (row,))
    elif damage == 'data_integer':
        con.execute('UPDATE messages SET data = 5 WHERE id = ?', (row,))
    con.commit()
    con.close()
    if damage == 'truncate':
        db.write_bytes(db.read_bytes()[:db.stat().st_size // 2])
    rc, out, err = cli(capsys, 'replay', bag, tmp_path / 'out', '--params-file', SIX)
    assert rc == 2 and err.count('\n') == 1 and message in err, err
    assert not (tmp_path / 'out').exists() and leftovers(tmp_path) == []


@pytest.mark.fuzzable
def test_flipped_bits_in_a_sqlite3_bag_never_change_a_replay_silently(run, tmp_path):
    """
    One bit flipped at a seeded random offset of a db3: a BagError, or the very same replay.

    A flip in unused space (free pages, the db3's copy of the metadata) changes nothing that
    is read; every other is caught (counts, checksums, sqlite's own checks, CDR decoding).
    """
    bag = run.write(tmp_path / 'in', 'sqlite3')
    cfg = load_config(SIX)
    intact = replay(bag, None, cfg)
    size = (bag / 'in.db3').stat().st_size
    rng = np.random.default_rng(33)
    n = 1000 if FUZZ else 16
    failed = 0
    for k in range(n):
        damaged = flipped(bag, 'in.db3', int(rng.integers(size)), int(rng.integers(8)),
                          tmp_path / 'bad')
        try:
            res = replay(damaged, None, cfg, strict=True)
        except BagError:
            failed += 1
        else:
            assert res.read == intact.read and res.warnings == []
            for topic, (t, values) in intact.outputs.items():
                assert np.array_equal(res.outputs[topic][0], t)
                assert np.array_equal(res.outputs[topic][1], values)
        shutil.rmtree(damaged)
    print(f'sqlite3 bit flips: {n} tried, {failed} detected (BagError), {n - failed} in bytes '
          f'no replay reads (identical replay)')


@pytest.mark.parametrize('fault', ['lost_message', 'flipped_on_disk'])
def test_output_that_does_not_read_back_is_refused(input_bag, tmp_path, capsys, monkeypatch,
                                                   fault):
    """
    A storage that loses a message, or a disk that flips a bit: the read-back fails.

    replay exits 2 with one line; the bag is not at OUTPUT_BAG but kept as .unverified.
    """
    if fault == 'lost_message':
        original = bag_storage.Writer.write
        calls = {'n': 0}

        def lossy(self, conn, t, data):
            calls['n'] += 1
            if calls['n'] != 50:                # the 50th message never reaches the disk
                original(self, conn, t, data)

        monkeypatch.setattr(bag_storage.Writer, 'write', lossy)
        expected = r'message counts differ from written: /\S+ read (\d+) of (\d+)'
    else:
        seal = bag_storage.seal_mcap

        def seal_then_flip(path):
            n = seal(path)
            data = bytearray(Path(path).read_bytes())
            data[len(data) // 3] ^= 4
            Path(path).write_bytes(bytes(data))
            return n

        monkeypatch.setattr(bag_storage, 'seal_mcap', seal_then_flip)
        expected = 'CRC mismatch in chunk 1'
    rc, out, err = cli(capsys, 'replay', input_bag, tmp_path / 'out', '--params-file', SIX,
                       '--storage', 'mcap')
    assert rc == 2 and err.count('\n') == 1
    assert 'out is damaged: ' in err and 'failed verification after writing; kept as ' in err
    m = re.search(expected, err)
    assert m, err
    if fault == 'lost_message':
        assert int(m.group(1)) == int(m.group(2)) - 1
    assert not (tmp_path / 'out').exists() and leftovers(tmp_path) == []
    assert (tmp_path / 'out.unverified' / 'metadata.yaml').is_file()


def test_allocator_topic_of_another_type_is_an_error(tmp_path, capsys):
    """torque_command recorded as geometry_msgs/Vector3: exit 2, names both types."""
    T = TYPESTORE.types
    v = T['geometry_msgs/msg/Vector3'](x=0.1, y=0.0, z=0.0)
    p = custom_bag(tmp_path / 'wrong', [('/torque_command', 'geometry_msgs/msg/Vector3',
                                         T0_NS, v)])
    rc, out, err = cli(capsys, 'replay', p, tmp_path / 'out', '--params-file', SIX)
    assert rc == 2
    assert 'geometry_msgs/msg/Vector3,' in err and VECTOR3_STAMPED in err
    assert not (tmp_path / 'out').exists()


def test_unknown_type_is_copied_with_a_warning(run, tmp_path, capsys):
    """A topic of a type this store lacks: copied unchanged from its recorded definition."""
    msgdef = 'float64 level\nstring note\n'
    digest = 'RIHS01_' + '0' * 64
    raw = b'\x00\x01\x00\x00' + np.float64(3.5).tobytes() + b'\x03\x00\x00\x00hi\x00\x00'
    msgs = run_messages(run, 5) + [('/probe', 'my_msgs/msg/Probe', T0_NS + 1, raw)]
    msgs.sort(key=lambda m: m[2])
    p = custom_bag(tmp_path / 'unknown', msgs,
                   topics=[('/probe', 'my_msgs/msg/Probe', msgdef, digest)])
    rc, out, err = cli(capsys, 'replay', p, tmp_path / 'out', '--params-file', SIX)
    assert rc == 0
    assert 'warning: /probe has type my_msgs/msg/Probe, unknown here: copied unchanged' in err
    with Reader(tmp_path / 'out') as reader:
        probe = [(c, r) for c, t, r in reader.messages() if c.topic == '/probe']
    assert len(probe) == 1 and probe[0][1] == raw
    assert probe[0][0].msgdef.data == msgdef and probe[0][0].digest == digest


@pytest.mark.parametrize('make, message', [
    (lambda d: d / 'missing', 'bag not found'),
    (lambda d: (d / 'empty').mkdir() or d / 'empty', 'has no metadata.yaml'),
])
def test_not_a_bag_is_an_error(tmp_path, capsys, make, message):
    """A missing input or a directory that is not a bag: exit 2, one line."""
    rc, out, err = cli(capsys, 'replay', make(tmp_path), tmp_path / 'out')
    assert rc == 2 and message in err and err.count('\n') == 1


def test_existing_output_is_not_touched(input_bag, tmp_path, capsys):
    """The output must not exist; an existing one is left as it is."""
    (tmp_path / 'out').mkdir()
    (tmp_path / 'out' / 'keep.txt').write_text('mine')
    rc, out, err = cli(capsys, 'replay', input_bag, tmp_path / 'out')
    assert rc == 2 and 'exists already' in err
    assert [p.name for p in (tmp_path / 'out').iterdir()] == ['keep.txt']


def test_failure_while_writing_leaves_nothing(input_bag, tmp_path, monkeypatch):
    """An error (or Ctrl-C) in the middle of a replay removes the partial bag."""
    calls = {'n': 0}
    original = BagWriter.write

    def failing(self, *args):
        calls['n'] += 1
        if calls['n'] == 100:
            raise KeyboardInterrupt
        return original(self, *args)

    monkeypatch.setattr(BagWriter, 'write', failing)
    with pytest.raises(KeyboardInterrupt):
        replay(input_bag, tmp_path / 'out', load_config(SIX))
    assert calls['n'] == 100
    assert list(tmp_path.iterdir()) == []


def test_bad_params_file_is_an_error(input_bag, tmp_path, capsys):
    """An invalid parameter file or --k without blend: exit 2, nothing written."""
    bad = write_params(tmp_path / 'bad.yaml', max_torque=[0.2, 0.2])
    rc, out, err = cli(capsys, 'replay', input_bag, tmp_path / 'out', '--params-file', bad)
    assert rc == 2 and 'max_torque' in err
    rc, out, err = cli(capsys, 'replay', input_bag, tmp_path / 'out', '--params-file', SIX,
                       '--k', '0.5')
    assert rc == 2 and '--k applies to --law blend only' in err
    # a bag recorded without the node's ~/config: no silent defaults
    rc, out, err = cli(capsys, 'replay', input_bag, tmp_path / 'out')
    assert rc == 2 and err.count('\n') == 1
    assert 'has no /<node>/config' in err and 'pass --params-file' in err
    assert not (tmp_path / 'out').exists()


# ---------------------------------------------------------------------- CDR from rclpy
def test_rclpy_joint_state_bytes(tmp_path, run):
    """
    Bytes of an rclpy JointState without effort: rosbags rejects them, the replay reads them.

    (rclpy.serialization only: no DDS.)
    """
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState
    msgs = []
    for k in range(10):
        js = JointState(name=list(run.names), velocity=[float(x) for x in run.wheel_speeds[k]])
        t = int(run.speeds_t_ns[k])
        js.header.stamp.sec, js.header.stamp.nanosec = t // 10**9, t % 10**9
        raw = serialize_message(js)
        if k == 0:
            with pytest.raises(SerdeError):                  # the trap
                TYPESTORE.deserialize_cdr(raw, JOINT_STATE)
            fixed = normalize_cdr(raw, JOINT_STATE)    # what `record` writes
            TYPESTORE.deserialize_cdr(fixed, JOINT_STATE)
            back = deserialize_message(fixed, JointState)
            assert list(back.velocity) == list(js.velocity) and list(back.effort) == []
        msgs.append(('/wheel_speeds', JOINT_STATE, t, raw))
        msgs.append(('/torque_command', VECTOR3_STAMPED, int(run.torque_t_ns[k]),
                     vector3_stamped(run.torque_B[k], int(run.torque_t_ns[k]))))
    res = replay(custom_bag(tmp_path / 'rclpy', msgs), tmp_path / 'out', load_config(SIX))
    assert res.warnings == []
    assert np.array_equal(res.wheel_torques, run.u_loop[:10])


def test_deserialize_rejects_trailing_garbage():
    """More than the end padding after a message is corruption, not padding."""
    raw = serialize(vector3_stamped([1, 2, 3], 5), VECTOR3_STAMPED)
    assert vector_of(deserialize(raw + bytes(8), VECTOR3_STAMPED)).tolist() == [
        1.0, 2.0, 3.0]
    with pytest.raises(MessageError, match='bytes after the end'):
        deserialize(raw + bytes(16), VECTOR3_STAMPED)


# ---------------------------------------------------------------------- no DDS
def test_replay_needs_no_rclpy(input_bag, tmp_path):
    """The replay subcommand runs in a fresh interpreter without loading rclpy."""
    code = (
        'import sys\n'
        'from rw_allocator.tools.cli.main import main\n'
        f'rc = main(["replay", {str(input_bag)!r}, {str(tmp_path / "out")!r}, '
        f'"--params-file", {str(SIX)!r}])\n'
        'bad = sorted(m for m in sys.modules if m.split(".")[0] in '
        '("rclpy", "rosgraph_msgs", "std_msgs", "sensor_msgs", "geometry_msgs"))\n'
        'print(rc, bad)\n')
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().splitlines()[-1] == '0 []'
    assert 'Traceback' not in done.stderr


def test_play_and_record_check_their_arguments_before_dds(input_bag, tmp_path, capsys):
    """Bad arguments of play/record fail with one line before rclpy starts."""
    rc, out, err = cli(capsys, 'play', input_bag, '--topics', '/nope')
    assert rc == 2 and 'has no topic(s) /nope' in err
    rc, out, err = cli(capsys, 'play', tmp_path / 'missing')
    assert rc == 2 and 'bag not found' in err
    rc, out, err = cli(capsys, 'record', input_bag, '--topics', '/x')
    assert rc == 2 and 'exists already' in err
    rc, out, err = cli(capsys, 'play', input_bag, '--rate', '0')
    assert rc == 2 and 'must be a finite number > 0' in err


def test_storages_constant_matches():
    """The CLI's storage choices are the bag module's."""
    from rw_allocator.tools.cli import replay as bag_cli
    assert bag_cli.STORAGES == STORAGES


def test_a_params_file_of_the_bag_s_node_applies_to_its_replay(tmp_path):
    """A file keyed by the bag's node (/sc1/alloc) is read as that node's section."""
    bag, run4, cfg = four_wheel_bag(tmp_path / 'four', '/sc1/alloc', '/sc1')
    text = (ROOT / 'config' / 'four_pyramid.yaml').read_text(encoding='utf-8')
    both = tmp_path / 'both.yaml'                     # two named nodes: the bag's decides
    both.write_text(text.replace('/**:', '/sc1/alloc:') + text.replace('/**:', '/sc2/alloc:')
                    .replace("allocation_law: 'linf'", "allocation_law: 'l2'"), encoding='utf-8')
    assert "allocation_law: 'linf'" in text
    with pytest.raises(ValueError, match='no "ros__parameters" section for node '
                                         "'/allocator_node'"):
        load_replay_config(both)                      # no bag, no node: not the file's
    given = load_replay_config(both, input_path=bag, namespace='/sc1')
    assert given == cfg and given.law == 'linf'
    assert load_replay_config(both, node_name='/sc2/alloc', input_path=bag).law == 'l2'
    res = replay(bag, None, given, namespace='/sc1')
    assert res.node_name == '/sc1/alloc' and res.config_source == 'given'
    assert np.array_equal(res.wheel_torques, run4.u_loop)


def test_the_replay_keeps_to_the_status_rate_as_the_node(tmp_path):
    """status_rate_hz: the replay writes the statuses the node publishes, all the answers."""
    four = ROOT / 'config' / 'four_pyramid.yaml'
    run4 = closed_loop(duration_s=1.0, params_file=four)
    cfg = config_from_parameters({**load_config(four).parameters(), 'status_rate_hz': 10.0})
    msgs = [('/allocator_node/config', STRING, T0_NS - 1_000_000,
             string(config_yaml(cfg, '/allocator_node')))] + list(run_messages(run4))
    bag = custom_bag(tmp_path / 'in', msgs)
    replay(bag, tmp_path / 'out')
    answer_t, answers = read_topic(tmp_path / 'out', '/wheel_torque_commands')
    assert np.array_equal(answers, run4.u_loop) and len(answer_t) > 50   # every answer
    status_t, _ = read_topic(tmp_path / 'out', '/allocation_status')
    assert 8 <= len(status_t) <= 11 and np.all(np.diff(status_t) >= 100_000_000)   # 10 Hz
    assert set(status_t) <= set(answer_t)             # each with its step's time


# ---------------------------------------------------------------------- wheel limits and health
def _flown_inputs(cfg, seconds: float = 3.0, stuck: int = 2):
    """
    Fly a wheel plant against the runtime core: the bag's inputs and the core's statuses.

    Speeds (the plant, integrating the applied torque of each answer; one wheel stuck), a
    wheel_speed_targets JointState every 0.5 s (names reversed) and a torque command each
    20 ms tick, as custom_bag tuples; the core's StatusOutputs are what a node gives.
    """
    names = list(cfg.wheel_names)
    rt = AllocatorRuntime(cfg, T0_NS)
    omega = np.array([12.0, -30.0, 45.0, -5.0, 60.0, -70.0])
    rng = np.random.default_rng(11)
    msgs, statuses = [], []
    t = T0_NS
    for k in range(int(seconds * 50)):
        t += DT_NS
        speeds = joint_state(names, omega, t)
        msgs.append(('/wheel_speeds', JOINT_STATE, t, speeds))
        rt.handle_joint_state(t, speeds)
        if k % 25 == 0:
            targets = joint_state(names[::-1], rng.uniform(-50.0, 50.0, 6), t + 100_000)
            msgs.append(('/wheel_speed_targets', JOINT_STATE, t + 100_000, targets))
            assert not rt.handle_speed_targets(t + 100_000, targets)
        phase = 2.0 * math.pi * k / 50.0
        cmd = vector3_stamped(0.12 * np.array([math.sin(phase), math.cos(0.7 * phase),
                                               math.sin(1.3 * phase)]), t + 200_000)
        msgs.append(('/torque_command', VECTOR3_STAMPED, t + 200_000, cmd))
        out = rt.handle_torque(t + 200_000, cmd)
        (u,) = [o.torques for o in out if isinstance(o, CommandOutput)]
        statuses += [o for o in out if isinstance(o, StatusOutput)]
        omega = omega + applied_torque(u, omega, cfg.wheel_limits) / cfg.inertia * 0.02
        omega[stuck] = 45.0
    return msgs, statuses


def test_replay_of_bounds_targets_and_health_equals_the_live_core(tmp_path):
    values = dict(load_config(SIX).parameters())
    values.update({'power_limit': [3.0], 'max_speed': [150.0], 'health.mode': 'report',
                   'health.persistence': 0.5})
    cfg = config_from_parameters(values)
    msgs, live = _flown_inputs(cfg)
    res = replay(custom_bag(tmp_path / 'in', msgs), tmp_path / 'out', cfg)
    assert res.rejected == {}
    t_b, bounds = res.outputs['wheel_bounds']
    _, health = res.outputs['wheel_health']
    _, status_rows = res.outputs['allocation_status']
    assert bounds.shape == (len(live), 18) and health.shape == (len(live), 18)
    for k, st in enumerate(live):
        np.testing.assert_array_equal(bounds[k], np.concatenate(st.wheel_bounds_fields()[1:]))
        np.testing.assert_array_equal(health[k], np.concatenate(st.wheel_health_fields()[1:]))
        np.testing.assert_array_equal(status_rows[k], st.values)
    assert res.labels['wheel_bounds'][:2] == ['position.rw1', 'position.rw2']
    # the stuck wheel is found, the power limit binds, the targets were in force
    fields = dict(zip(STATUS_NAMES, status_rows[-1]))
    assert fields['failed_wheels'] == 1.0 and health[-1, 2] == 2.0
    assert fields['target_projection_valid'] == 1.0 and fields['bounds_measured'] == 1.0
    assert np.any(bounds[:, 6:12] < 0.2)
    # and a second replay of the written bag compares equal on every new output
    again = replay(tmp_path / 'out', None, cfg, compare=True)
    rows = {r.topic: r for r in again.compare}
    for topic in ('wheel_bounds', 'wheel_health', 'wheel_torque_commands', 'allocation_status'):
        row = rows['/' + topic]
        assert row.recorded == row.matched == len(live) and row.max_abs_diff == 0.0, row
