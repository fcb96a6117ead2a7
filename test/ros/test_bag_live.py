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

import os
from pathlib import Path
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time

from bag_data import closed_loop, mcap_crcs, read_topic, SIX
import numpy as np
import pytest
from ros_harness import allocate_domain_id, assert_clean_exit, NodeProcess, ros_env
from rosbags.rosbag2 import Reader
from rw_allocator.bag.replay import replay
from rw_allocator.bag.storage import write_inputs_bag
from rw_allocator.config.params_file import load_config
from rw_allocator.runtime.status import status_fields
import yaml

pytestmark = pytest.mark.ros

#: Longest wait for discovery (node up, recorder matched) [s].
READY_TIMEOUT = 20.0

#: Longest wait for the recorder to have every expected message after play ends [s].
DRAIN_TIMEOUT = 20.0


def cli_executable() -> str:
    """Find the installed ``rw-allocator`` script, next to this interpreter first."""
    exe = shutil.which('rw-allocator', path=str(Path(sys.executable).parent))
    exe = exe or shutil.which('rw-allocator')
    assert exe, 'rw-allocator is not installed (pip install -e . in the venv)'
    return exe


class Tool:
    """An ``rw-allocator`` subprocess whose stdout lines are collected by a thread."""

    def __init__(self, args, domain_id: int):
        """Start ``rw-allocator ARGS`` on the domain."""
        self.args = [str(a) for a in args]
        self.proc = subprocess.Popen([cli_executable(), *self.args], env=ros_env(domain_id),
                                     stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)
        self.lines: 'queue.Queue[str]' = queue.Queue()
        self.out = []
        self.err = []
        self._threads = [threading.Thread(target=self._pump, args=(self.proc.stdout, True),
                                          daemon=True),
                         threading.Thread(target=self._pump, args=(self.proc.stderr, False),
                                          daemon=True)]
        for t in self._threads:
            t.start()

    def _pump(self, stream, is_out: bool) -> None:
        for line in stream:
            (self.out if is_out else self.err).append(line)
            if is_out:
                self.lines.put(line)

    def wait_for_line(self, pattern: str, timeout: float) -> re.Match:
        """Wait until a stdout line matches; fail with the output after ``timeout``."""
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0 or (self.proc.poll() is not None and self.lines.empty()):
                raise AssertionError(f'no line matching {pattern!r} from rw-allocator '
                                     f'{" ".join(self.args)} within {timeout} s:\n'
                                     f'{self.text()}')
            try:
                line = self.lines.get(timeout=min(remaining, 0.1))
            except queue.Empty:
                continue
            m = re.search(pattern, line)
            if m:
                return m

    def finish(self, sig=None, timeout: float = 15.0) -> int:
        """Send ``sig`` (if given) and wait for the exit; returns the exit status."""
        if sig is not None and self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            rc = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5.0)
            raise AssertionError(f'rw-allocator {" ".join(self.args)} did not exit within '
                                 f'{timeout} s:\n{self.text()}') from None
        for t in self._threads:
            t.join(timeout=5.0)
        return rc

    def text(self) -> str:
        """Return what it printed so far (stdout, then stderr)."""
        return ''.join(self.out) + ''.join(self.err)

    def kill(self) -> None:
        """Kill it if it still runs (cleanup after a failure)."""
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=5.0)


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
    doc['allocator_node']['ros__parameters']['qos'] = {'depth': 1000}   # lags loses nothing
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
    fields = status_fields(run.names)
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
