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
The closed-loop ROS 2 demo end to end: sim_node + allocator_node + recorder on real DDS.

The demo (shortened to just past the wheel failure) must finish cleanly, its summary must match
the same scenario simulated in-process through the core (the same step, behind DDS), every
answer must carry its command's stamp (one answer per command: no re-sent commands), the
failed wheel must get exactly 0 after the operator's parameter change, the tachometer must
report the applied torque, the bag must hold every topic the processes publish
(``~/wheel_bounds`` included, one per command), the output must explain the torque direction
error that the plant's uncompensated friction causes, and the offline replay of its bag (no
params file: the bag's ``~/config``) must reproduce the recorded wheel commands.
"""

import json
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
from ros_harness import allocate_domain_id, ros_env
from rw_allocator.bag.messages import deserialize
from rw_allocator.bag.storage import iter_messages, open_bag
from rw_allocator.runtime import topics
from rw_allocator.sim.result import load_result
from rw_allocator.sim.scenarios import get_scenario
from rw_allocator.tools.demo import demo_topics, friction_note

DURATION = 110.0            # s of simulated time: the failure is at 95 s

CONFIG = Path(__file__).resolve().parents[2] / 'config'


@pytest.mark.parametrize('scenario, config, explained', [
    # the plant has friction, six_wheel.yaml models none: the note explains the error
    ('slew90_wheel6_fails', 'six_wheel.yaml', True),
    # the allocator models the friction and feeds it forward: nothing to explain
    ('slew90_wheel6_fails', 'six_wheel_real_wheels.yaml', False),
    # a plant without friction: nothing to explain
    ('power_limited', 'six_wheel.yaml', False),
])
def test_the_direction_error_of_uncompensated_friction_is_explained(
        scenario, config, explained):
    note = friction_note(scenario, CONFIG / config, {'max_direction_error_inside_deg': 2.08})
    assert (note is not None) == explained
    if explained:
        assert note.startswith('max torque direction error, inside envelope 2.1 deg: the '
                               'simulated wheels have bearing friction (Coulomb 0.001 N m, '
                               'viscous 5e-06 N m s/rad) and six_wheel.yaml does not model it')


def test_the_demo_records_every_topic_the_processes_publish():
    published = {'/clock', '/torque_command', '/wheel_speeds', '/attitude', '/body_rate',
                 '/attitude_error', '/parameter_events', '/diagnostics'}
    published |= {'/' + name for name in topics.OUTPUT_TOPICS if not name.startswith('/')}
    published -= {'/wheel_speed_commands'}                   # momentum mode only
    private = {topics.private('/allocator_node', name) for name in topics.PRIVATE_OUTPUT_TOPICS}
    health = '/allocator_node/wheel_health'
    assert set(demo_topics(health=True)) == published | private
    assert set(demo_topics(health=False)) == published | private - {health}
    assert len(demo_topics(health=True)) == len(published | private)


def _cli(*args, env, timeout=240):
    return subprocess.run([sys.executable, '-m', 'rw_allocator', *args], env=env,
                          capture_output=True, text=True, timeout=timeout)


def _messages(path: Path, topic: str):
    """Return (header stamp [ns], message) of every message on a topic of a bag."""
    reader = open_bag(path)
    out = []
    try:
        for conn, t, raw in iter_messages(reader):
            if conn.topic == topic:
                msg = deserialize(raw, conn.msgtype)
                stamp = getattr(msg, 'header', None)
                out.append((stamp.stamp.sec * 10**9 + stamp.stamp.nanosec if stamp else None,
                            msg))
    finally:
        reader.close()
    return out


def _topics(path: Path) -> set:
    """Return the topics of a bag that hold at least one message."""
    reader = open_bag(path)
    try:
        return {conn.topic for conn, _, _ in iter_messages(reader)}
    finally:
        reader.close()


def _commands(path: Path):
    return np.array([m.data for _, m in _messages(path, '/wheel_torque_commands')], dtype=float)


@pytest.mark.ros
@pytest.mark.slow
def test_demo_runs_records_and_replays(tmp_path):
    env = ros_env(allocate_domain_id('test_demo'))
    out = tmp_path / 'demo'
    res = _cli('demo', '--out', str(out), '--duration', str(DURATION), env=env)
    assert res.returncode == 0, res.stdout + res.stderr
    assert 'Traceback' not in res.stdout + res.stderr
    assert 'demo: done' in res.stdout
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['failed_wheels'] == [5]
    # the run sim_node saved (what the demo plotted) is the ROS run, whole
    saved = load_result(out / 'result.npz')
    assert saved.name == 'slew90_wheel6_fails (ROS 2, allocator_node)'
    assert saved.summary() == summary
    for name in ('wheel_speeds', 'wheel_torques', 'margins', 'attitude_error',
                 'momentum_envelope'):
        assert (out / f'{name}.png').stat().st_size > 10_000
    # the same scenario in-process: the ROS loop is the core loop with the step behind DDS
    local = get_scenario('slew90_wheel6_fails', duration=DURATION).run().summary()
    for key in ('peak_speed_fraction', 'min_momentum_margin', 'final_error_deg'):
        assert summary[key] == pytest.approx(local[key], rel=1e-6, abs=1e-9), key
    # one command per tick, one answer per command, paired by stamp
    ticks = int(round(DURATION / 0.1)) + 1
    sent = [t for t, _ in _messages(out / 'bag', '/torque_command')]
    answers = _messages(out / 'bag', '/wheel_commands')
    assert len(sent) == len(set(sent)) == ticks
    assert [t for t, _ in answers] == sent
    assert "answers computed from an earlier tick's wheel speeds: 0" in res.stdout
    # every topic: the private per-step outputs too, one per command, stamped as its answer
    bounds = _messages(out / 'bag', '/allocator_node/wheel_bounds')
    assert [t for t, _ in bounds] == sent
    assert all(list(m.name) == ['rw1', 'rw2', 'rw3', 'rw4', 'rw5', 'rw6']
               and max(m.position) <= 0.0 <= min(m.velocity) for _, m in bounds)
    assert list(bounds[0][1].position) == [-0.2] * 6        # max_torque of six_wheel.yaml
    assert _topics(out / 'bag') >= {
        '/clock', '/torque_command', '/wheel_speeds', '/attitude', '/body_rate',
        '/attitude_error', '/wheel_torque_commands', '/wheel_commands', '/allocation_status',
        '/allocation_fields', '/wheel_status', '/commanded_torque', '/achieved_torque',
        '/unallocated_torque', '/diagnostics', '/parameter_events', '/allocator_node/config',
        '/allocator_node/envelope_markers', '/allocator_node/wheel_bounds'}
    # the direction error inside the envelope is the plant's friction, and the output says so
    inside = summary['max_direction_error_inside_deg']
    assert inside > 0.1
    assert (f'note: max torque direction error, inside envelope {inside:.1f} deg: the simulated '
            f'wheels have bearing friction') in res.stdout
    assert 'six_wheel.yaml does not model it' in res.stdout
    recorded = _commands(out / 'bag')
    assert recorded.shape == (ticks, 6) and np.all(np.isfinite(recorded))
    np.testing.assert_array_equal(np.array([m.effort for _, m in answers]), recorded)
    np.testing.assert_array_equal(recorded, saved.u_cmd)
    assert np.all(recorded[-100:, 5] == 0.0)
    assert np.any(recorded[:900, 5] != 0.0)
    # wheel_speeds effort is the torque applied over the period before
    efforts = np.array([m.effort for _, m in _messages(out / 'bag', '/wheel_speeds')])
    np.testing.assert_array_equal(efforts[0], np.zeros(6))
    np.testing.assert_array_equal(efforts[1:], saved.u_applied[:-1])
    assert np.max(np.abs(efforts)) > 0.1
    # offline replay of the bag, with the configuration the bag carries, reproduces them all
    rep = _cli('replay', str(out / 'bag'), str(tmp_path / 'replayed'), env=env)
    assert rep.returncode == 0, rep.stdout + rep.stderr
    np.testing.assert_array_equal(_commands(tmp_path / 'replayed'), recorded)
