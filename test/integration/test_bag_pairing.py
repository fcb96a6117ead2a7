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
Replays that never mislead: answers paired by header stamp, inputs in stamp order at any lag.

The bags are written with rosbags (:class:`~rw_allocator.bag.storage.BagWriter`) as a
recorder that matched late or fell behind would have written them.
"""

import json
from pathlib import Path

from bag_data import closed_loop, SIX
import numpy as np
import pytest
from rw_allocator.bag.compare import COMPARED
from rw_allocator.bag.messages import deserialize, joint_state, serialize, vector3_stamped
from rw_allocator.bag.replay import replay
from rw_allocator.bag.replay_order import FUTURE_STAMP_KEY
from rw_allocator.bag.storage import BagWriter, iter_messages, open_bag
from rw_allocator.config.params_file import load_config
from rw_allocator.runtime.topics import JOINT_STATE, VECTOR3_STAMPED
from rw_allocator.tools.cli.main import main

#: Answers the late recorder missed at the start, per topic.
MISSED = {'/wheel_torque_commands': 18, '/wheel_commands': 17}
MISSED_OTHERS = 18

#: How much later than the node the late recorder logged each answer [ns] (over one tick).
RECORDER_DELAY_NS = 30_000_000


@pytest.fixture(scope='module')
def run():
    """Simulate the closed-loop run the bags are made of (3 s, 151 ticks)."""
    return closed_loop()


@pytest.fixture(scope='module')
def recorded(run, tmp_path_factory) -> Path:
    """Return a bag of the run's inputs, the node's ~/config and every answer it gave."""
    tmp = tmp_path_factory.mktemp('rec')
    replay(run.write(tmp / 'in'), tmp / 'recorded', load_config(SIX))
    return tmp / 'recorded'


def rewrite(src: Path, dst: Path, change) -> Path:
    """
    Copy a bag, each message through ``change(topic, t_ns, msgtype, raw, index on topic)``.

    ``change`` returns None to leave the message out, else (log time, raw bytes); the copy
    is written in log-time order.
    """
    reader = open_bag(src)
    seen, out = {}, []
    try:
        for c, t, raw in iter_messages(reader):
            k = seen[c.topic] = seen.get(c.topic, -1) + 1
            got = change(c.topic, t, c.msgtype, raw, k)
            if got is not None:
                out.append((got[0], c.topic, c.msgtype, got[1]))
    finally:
        reader.close()
    out.sort(key=lambda m: m[0])
    with BagWriter(dst) as w:
        for t, topic, msgtype, raw in out:
            w.write(topic, msgtype, t, raw)
    return dst


def is_answer(topic: str) -> bool:
    """Tell whether a bag topic is one of the compared outputs."""
    return topic.lstrip('/') in COMPARED


def late_recorder(topic, t, msgtype, raw, k):
    """Keep a message as a late recorder would: not the first answers, the others 30 ms late."""
    if not is_answer(topic):
        return t, raw
    if k < MISSED.get(topic, MISSED_OTHERS):
        return None
    return t + RECORDER_DELAY_NS, raw


def cli(capsys, *argv):
    """Run rw-allocator in-process: (exit status, stdout, stderr)."""
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    assert 'Traceback' not in out + err
    return rc, out, err


def compare_json(capsys, bag: Path, *extra):
    """Replay a bag with --compare --json: (exit status, {topic: row}, document, stderr)."""
    out_bag = bag.parent / f'{bag.name}_again{len(list(bag.parent.iterdir()))}'
    rc, out, err = cli(capsys, 'replay', bag, out_bag, '--compare', '--json', *extra)
    assert out, err
    doc = json.loads(out)
    return rc, {r['topic']: r for r in doc['compare']}, doc, err


def test_a_recorder_that_missed_the_first_answers_compares_equal_by_stamp(
        run, recorded, tmp_path, capsys):
    """Every answer the late recorder has pairs with its own command's replay: 0 diff."""
    late = rewrite(recorded, tmp_path / 'late', late_recorder)
    rc, rows, doc, err = compare_json(capsys, late)
    assert rc == 0, err
    assert doc['compare_failures'] == []
    n = run.torque_B.shape[0]
    for topic in ('/wheel_torque_commands', '/wheel_commands', '/allocation_status',
                  '/allocation_fields', '/wheel_status', '/commanded_torque'):
        r = rows[topic]
        missed = MISSED.get(topic, MISSED_OTHERS)
        assert r['method'] == 'stamp', r
        assert (r['recorded'], r['replayed'], r['matched']) == (n - missed, n, n - missed), r
        assert (r['recorded_only'], r['replayed_only']) == (0, missed), r
        assert r['max_abs_diff'] == 0.0, r
    # the table says the same, on one row per topic
    rc, out, err = cli(capsys, 'replay', late, tmp_path / 'table', '--compare')
    assert rc == 0 and err == '', err
    row = next(ln.split() for ln in out.splitlines() if ln.strip().startswith('/wheel_torque'))
    assert row[1:9] == [str(n - 18), str(n), str(n - 18), '0.000e+00', '-', '0', '18',
                        'identical']
    # paired by position or by log time these answers would differ: the test has teeth
    reader = open_bag(late)
    try:
        conns = [c for c in reader.connections if c.topic == '/wheel_torque_commands']
        late_u = np.array([deserialize(raw, c.msgtype).data
                           for c, _, raw in iter_messages(reader, conns)])
    finally:
        reader.close()
    replayed = replay(late, None).wheel_torques
    assert np.abs(late_u - replayed[:late_u.shape[0]]).max() > 1e-6     # by position
    assert np.abs(late_u[:-1] - replayed[19:]).max() > 1e-6     # latest at or before, 30 ms
    assert np.array_equal(late_u, replayed[18:])                # by stamp


def perturb(k_answer: int, delta: float):
    """Change answer ``k_answer`` (wheel_torque_commands and the effort of wheel_commands)."""
    def change(topic, t, msgtype, raw, k):
        if topic in ('/wheel_torque_commands', '/wheel_commands') and k == k_answer:
            msg = deserialize(raw, msgtype)
            name = 'data' if topic == '/wheel_torque_commands' else 'effort'
            values = getattr(msg, name).copy()
            values[2] += delta
            setattr(msg, name, values)
            raw = serialize(msg, msgtype)
        return t, raw
    return change


def test_a_perturbed_answer_fails_the_compare(recorded, tmp_path, capsys):
    """One answer 1e-6 N m off: exit 1 with the reason on one line; within --tolerance, 0."""
    bad = rewrite(recorded, tmp_path / 'bad', perturb(40, 1e-6))
    rc, rows, doc, err = compare_json(capsys, bad)
    assert rc == 1 and err.count('\n') == 1, err
    assert rows['/wheel_torque_commands']['max_abs_diff'] == pytest.approx(1e-6, rel=1e-6)
    assert rows['/wheel_torque_commands']['where'] == 'rw3'
    assert rows['/wheel_torque_commands']['recorded_only'] == 0
    assert err.startswith('rw-allocator: compare: the replay differs from the recording: '
                          '/wheel_torque_commands differs by 1.000e-06 at 0.810 s (rw3) > '
                          'tolerance 0'), err
    assert len(doc['compare_failures']) == 2        # wheel_torque_commands, wheel_commands
    rc, _, _, err = compare_json(capsys, bad, '--tolerance', '2e-6')
    assert rc == 0 and err == '', err


def test_a_recorded_answer_without_a_replayed_partner_fails_the_compare(
        run, recorded, tmp_path, capsys):
    """An answer to a command the bag lacks (no replay can pair it): exit 1, named."""
    gone = int(run.torque_t_ns[60])

    def drop_command(topic, t, msgtype, raw, k):
        return None if topic == '/torque_command' and t == gone else (t, raw)

    bag = rewrite(recorded, tmp_path / 'unpaired', drop_command)
    rc, rows, doc, err = compare_json(capsys, bag)
    assert rc == 1 and err.count('\n') == 1, err
    r = rows['/wheel_torque_commands']
    assert (r['recorded_only'], r['replayed_only'], r['max_abs_diff']) == (1, 0, 0.0), r
    assert ('/wheel_torque_commands: 1 recorded message(s) with no replayed partner'
            in err), err


def lagged_inputs_bag(run, path: Path, lag_ns) -> Path:
    """Write the run's inputs with log time = stamp + lag_ns(k, topic), in log-time order."""
    msgs = []
    for k in range(run.torque_B.shape[0]):
        ts, tc = int(run.speeds_t_ns[k]), int(run.torque_t_ns[k])
        msgs.append((ts + lag_ns(k, 'speeds'), '/wheel_speeds', JOINT_STATE,
                     joint_state(run.names, run.wheel_speeds[k], ts)))
        msgs.append((tc + lag_ns(k, 'torque'), '/torque_command', VECTOR3_STAMPED,
                     vector3_stamped(run.torque_B[k], tc)))
    msgs.sort(key=lambda m: m[0])
    with BagWriter(path) as w:
        for t, topic, msgtype, msg in msgs:
            w.write_msg(topic, msgtype, t, msg)
    return path


def test_a_recorder_15_s_behind_replays_as_one_that_kept_up(run, tmp_path):
    """
    Log times 15 s and more behind the stamps, growing, tach logged after its command.

    Every answer equals the replay of the same inputs logged at their stamps.
    """
    def lag(k, topic):                  # 15 s, growing 20 ms a tick; the tach 35 ms later
        return 15_000_000_000 + 20_000_000 * k + (35_000_000 if topic == 'speeds' else 0)

    cfg = load_config(SIX)
    kept_up = replay(lagged_inputs_bag(run, tmp_path / 'kept_up', lambda k, t: 0), None, cfg)
    behind = replay(lagged_inputs_bag(run, tmp_path / 'behind', lag), None, cfg)
    assert behind.lag.max_ns == lag(run.torque_B.shape[0] - 1, 'speeds')
    assert kept_up.lag.max_ns == 0
    assert any('trail the header stamps by up to 18.035 s' in w for w in behind.warnings)
    assert behind.rejected == kept_up.rejected == {}
    assert behind.torque_steps == kept_up.torque_steps == run.torque_B.shape[0]
    for topic in COMPARED:
        np.testing.assert_array_equal(behind.outputs[topic][1], kept_up.outputs[topic][1],
                                      err_msg=topic)
    assert np.abs(behind.wheel_torques - run.u_loop).max() == 0.0


def replays_as_recorded(run, capsys, bag: Path) -> None:
    """Assert that ``replay --compare`` of a bag matches every recorded answer exactly."""
    rc, rows, doc, err = compare_json(capsys, bag)
    assert rc == 0, err
    assert doc['rejected'] == {}
    n = run.torque_B.shape[0]
    r = rows['/wheel_torque_commands']
    assert (r['matched'], r['recorded_only'], r['max_abs_diff']) == (n, 0, 0.0), r


def test_a_recorder_whose_clock_trailed_the_node_replays_what_the_node_answered(
        run, recorded, tmp_path, capsys):
    """
    Inputs logged 150 ms before their stamps (a recorder on /clock that took it late).

    The node answered every command: its recorded answers carry their stamps, so the replay
    takes the recorder's clock as trailing, not the commands as stamped in the future.
    Without recorded answers nothing says so, and the stamps are future stamps (refused).
    """
    early = 150_000_000                 # beyond stamp_tolerance (0.1 s)

    def trailing_clock(topic, t, msgtype, raw, k):
        return (t - early, raw) if topic in ('/wheel_speeds', '/torque_command') else (t, raw)

    replays_as_recorded(run, capsys, rewrite(recorded, tmp_path / 'trailing', trailing_clock))

    def no_answers(topic, t, msgtype, raw, k):
        return None if is_answer(topic) else trailing_clock(topic, t, msgtype, raw, k)

    res = replay(rewrite(recorded, tmp_path / 'unanswered', no_answers), None)
    assert res.rejected.get('future_stamp', 0) > 0, res.rejected


def test_tach_logged_before_its_stamps_replays_what_the_node_took(
        run, recorded, tmp_path, capsys):
    """
    Wheel speeds logged 150 ms before their stamps, the commands at theirs.

    A recorder on /clock that took a batch of tach while its own clock still waited in the
    executor; no answered command shows that lead. The node's recorded diagnostics show that it
    refused no future stamp, so it took every reading: the replay takes them at their stamps
    too. Without those diagnostics nothing says so, and the readings are future stamps; with
    diagnostics that show future stamps refused, or that end before the early readings, the
    same.
    """
    early = 150_000_000                 # beyond stamp_tolerance (0.1 s)

    def early_tach(topic, t, msgtype, raw, k):
        return (t - early, raw) if topic == '/wheel_speeds' else (t, raw)

    replays_as_recorded(run, capsys, rewrite(recorded, tmp_path / 'early_tach', early_tach))

    def undiagnosed(topic, t, msgtype, raw, k):
        return None if topic == '/diagnostics' else early_tach(topic, t, msgtype, raw, k)

    res = replay(rewrite(recorded, tmp_path / 'undiagnosed', undiagnosed), None)
    assert res.rejected.get('future_stamp', 0) > 0, res.rejected

    def refused(topic, t, msgtype, raw, k):
        if topic == '/diagnostics':
            raw = serialize(refusing(deserialize(raw, msgtype)), msgtype)
        return early_tach(topic, t, msgtype, raw, k)

    res = replay(rewrite(recorded, tmp_path / 'refused', refused), None)
    assert res.rejected.get('future_stamp', 0) > 0, res.rejected

    def unvouched(topic, t, msgtype, raw, k):
        # diagnostics up to 1.0 s (every 0.2 s), the readings from 1.5 s on early: nothing
        # counts what the node refused after its last diagnostics
        if topic == '/diagnostics':
            return (t, raw) if k < 5 else None
        return (t - early, raw) if topic == '/wheel_speeds' and k >= 75 else (t, raw)

    res = replay(rewrite(recorded, tmp_path / 'unvouched', unvouched), None)
    assert res.rejected.get('future_stamp', 0) > 0, res.rejected


def refusing(arr):
    """Return a DiagnosticArray whose allocator status counts one future stamp refused."""
    for st in arr.status:
        for kv in st.values:
            if kv.key == FUTURE_STAMP_KEY:
                kv.value = '1'
    return arr
