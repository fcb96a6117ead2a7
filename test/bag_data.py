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
Input bags of the bag tests, from a short closed-loop simulator run (no ROS); the CLI tool.

The run is the ``null_space_settle`` scenario on the six-wheel configuration with a constant
disturbance: the wheels start off their L-inf distribution, so the null-space tachometer
feedback is active on every tick and the wheel commands depend on the recorded wheel speeds.
Tick k (period ``dt`` = 1 / control_rate_hz = 20 ms) logs ``/wheel_speeds`` at
``T0 + k dt`` and ``/torque_command`` at ``T0 + k dt + dt / 2``, each stamped with its log
time, so the tach age of every command is ``dt / 2`` (10 ms, fresh) and a live node has
10 ms of play time between the two topics (it takes a ready ``torque_command`` before a
ready ``wheel_speeds``, so they must not pile up).

:class:`Tool` runs ``rw-allocator`` as a subprocess on a test domain (the live bag tests and
the param / lifecycle tests), its output collected by threads, every wait bounded.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
import queue
import re
import shutil
import struct
import subprocess
import sys
import threading
import time
from typing import Dict, Optional, Sequence
import zlib

import numpy as np
from rw_allocator.bag.messages import deserialize
from rw_allocator.bag.storage import iter_messages, open_bag, write_inputs_bag
from rw_allocator.config.config import AllocatorConfig
from rw_allocator.config.params_file import load_config
from rw_allocator.control.step import StepInputs, StepState
from rw_allocator.runtime.allocator_runtime import build_step

ROOT = Path(__file__).resolve().parents[1]
SIX = ROOT / 'config' / 'six_wheel.yaml'

#: Log time of the first tick [ns]: a plausible epoch time, far from 0.
T0_NS = 1_700_000_000 * 1_000_000_000

#: Constant disturbance of the run [N m] (the controller's torque command is not zero).
DISTURBANCE_B = (0.05, -0.02, 0.03)


@dataclass
class Run:
    """A closed-loop run's allocator inputs, and the wheel commands the loop used."""

    config: AllocatorConfig
    speeds_t_ns: np.ndarray        #: (N,) log times of the wheel speeds
    wheel_speeds: np.ndarray       #: (N, n) [rad/s]
    torque_t_ns: np.ndarray        #: (N,) log times of the torque commands
    torque_B: np.ndarray           #: (N, 3) [N m]
    u_loop: np.ndarray             #: (N, n) the simulator's wheel commands [N m]

    @property
    def names(self) -> Sequence[str]:
        """Return the wheel names."""
        return self.config.wheel_names

    def write(self, path: Path, storage: str = 'mcap', stamped: bool = True) -> Path:
        """
        Write the inputs as a bag.

        :param path: bag directory to create
        :param storage: ``'mcap'`` or ``'sqlite3'``
        :param stamped: header stamps = log times (else zero stamps)
        :return: ``path``
        """
        return write_inputs_bag(
            path, self.names, speeds_t_ns=self.speeds_t_ns, wheel_speeds_rad_s=self.wheel_speeds,
            torque_t_ns=self.torque_t_ns, torque_B=self.torque_B, storage=storage,
            stamped=stamped)


@dataclass
class McapCrcs:
    """The CRCs of an mcap file and its messages per topic, as the independent reader sees them."""

    chunks: Sequence[int]          #: uncompressed CRC of each chunk (validated when non-zero)
    data: int                      #: data-section CRC (validated when non-zero)
    summary: int                   #: summary CRC stored in the footer
    summary_valid: bool            #: it equals the CRC-32 the mcap spec defines
    counts: Dict[str, int]         #: messages per topic, read with CRC validation


def mcap_crcs(path: Path) -> McapCrcs:
    """
    Read an mcap file with the ``mcap`` library (not rosbags), validating every CRC it can.

    ``mcap`` validates chunk and data-section CRCs itself (``CRCValidationError``); the
    summary CRC it does not, so it is recomputed here from the spec: CRC-32 of the bytes from
    the summary start through the footer's ``summary_offset_start`` field.

    :param path: the ``.mcap`` file
    :return: what it found
    """
    from mcap.reader import make_reader
    from mcap.records import Chunk, DataEnd, Footer
    from mcap.stream_reader import breakup_chunk, StreamReader
    chunks, data_crc, footer = [], None, None
    with open(path, 'rb') as f:
        for rec in StreamReader(f, validate_crcs=True, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                breakup_chunk(rec, validate_crc=True)
                chunks.append(rec.uncompressed_crc)
            elif isinstance(rec, DataEnd):
                data_crc = rec.data_section_crc
            elif isinstance(rec, Footer):
                footer = rec
    raw = Path(path).read_bytes()
    footer_at = len(raw) - 8 - 29
    assert struct.unpack_from('<QQI', raw, footer_at + 9) == (
        footer.summary_start, footer.summary_offset_start, footer.summary_crc)
    valid = zlib.crc32(raw[footer.summary_start or footer_at:footer_at + 25]) == \
        footer.summary_crc
    counts: Dict[str, int] = {}
    with open(path, 'rb') as f:
        for _, channel, _ in make_reader(f, validate_crcs=True).iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return McapCrcs(chunks, data_crc, footer.summary_crc, valid, counts)


def closed_loop(duration_s: float = 3.0, params_file: Path = SIX) -> Run:
    """
    Simulate the closed loop and collect the allocator's inputs.

    :param duration_s: simulated time [s]
    :param params_file: the node configuration the simulator runs on
    :return: the run
    """
    from rw_allocator.sim.scenarios import apply_config, get_scenario
    cfg = load_config(params_file)
    sc = apply_config(get_scenario('null_space_settle', duration=duration_s,
                                   disturbance_B=DISTURBANCE_B), cfg)
    res = sc.run()
    dt_ns = int(round(res.dt * 1e9))
    t = T0_NS + np.arange(res.t.size, dtype=np.int64) * dt_ns
    return Run(cfg, t, np.array(res.wheel_speeds), t + dt_ns // 2, np.array(res.torque_B_cmd),
               np.array(res.u_cmd))


def allocate(config: AllocatorConfig, run: Run, tach: bool = True,
             tach_age: Optional[float] = None) -> np.ndarray:
    """
    Allocate the run's torque commands with the core's step directly (the reference).

    :param config: the configuration
    :param run: the run (its wheel speeds reach each command 10 ms old)
    :param tach: hand the wheel speeds to the step
    :param tach_age: tach age [s] (default: the run's, torque time - speeds time)
    :return: (N, n) wheel torques [N m]
    """
    step = build_step(config)
    state = StepState()
    out = []
    for k in range(run.torque_B.shape[0]):
        age = (int(run.torque_t_ns[k]) - int(run.speeds_t_ns[k])) * 1e-9
        kw = {'wheel_speeds': run.wheel_speeds[k],
              'tach_age': age if tach_age is None else tach_age} if tach else {}
        u, state, _ = step.step(StepInputs(torque_B=run.torque_B[k], **kw), state)
        out.append(u)
    return np.array(out)


def read_topic(path: Path, topic: str) -> tuple:
    """
    Read one Float64MultiArray topic of a bag.

    :param path: the bag
    :param topic: e.g. ``'/wheel_torque_commands'``
    :return: (log times [ns] (k,), values (k, m))
    """
    reader = open_bag(path)
    try:
        conns = [c for c in reader.connections if c.topic == topic]
        rows = [(t, np.asarray(deserialize(raw, c.msgtype).data, dtype=float))
                for c, t, raw in iter_messages(reader, conns)] if conns else []
    finally:
        reader.close()
    if not rows:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 0))
    return np.array([r[0] for r in rows]), np.vstack([r[1] for r in rows])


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
        from ros_harness import ros_env         # rclpy: only for the tests that start DDS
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
