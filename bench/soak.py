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
Soak of ``allocator_node`` over real DDS: good commands at 200 Hz among random bad inputs.

The node runs as its own process (loopback only, a ROS_DOMAIN_ID of its own) from the
installed executable with a parameter file. This process publishes good ``torque_command``
messages at a fixed rate, each one identified by its x component (X0 + DX k; the node's answer
gives it back exactly, since W u = -torque_B for a command inside the envelope, null-space
torque included), and between them random bad inputs: NaN and huge commands, speed arrays of
the wrong length, JointStates with missing, duplicate or NaN entries, ``wheel_enabled`` of the
wrong length, and parameter changes, valid (law, blend factor, gain, a wheel disabled and
enabled again) and invalid (out of range, wrong length, unknown law). Good wheel speeds go out
at 20 Hz.

It prints one table: good commands sent, replies lost to good commands, crashes (the node
exited), the node's RSS growth from the end of the first minute to the end (MB), median and
max latency; the targets are 0 lost, 0 crashes, < 5 MB; it exits 1 when one is missed (and
when the node does not stop cleanly on SIGINT).

    .venv/bin/python bench/soak.py [--duration S] [--rate HZ] [--domain ID] [--seed N]
"""

import argparse
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from typing import List, Optional, Tuple

from benchlib import ros_env
import numpy as np
from rw_allocator import WheelArray
import yaml

NAMES = [f'rw{k}' for k in range(1, 7)]
#: x component of good command k: X0 + DX k [N m] (inside every law's envelope for 10^6 k)
X0, DX = -0.02, 1e-8
#: Largest |y|, |z| of a good command [N m].
YZ = 0.02
#: RSS growth target [MB].
RSS_LIMIT_MB = 5.0
#: Share of ticks that also send one bad input.
BAD_SHARE = 0.25
#: Period of the parameter changes [s].
PARAM_PERIOD_S = 1.0
#: Valid changes (each keeps every good command inside the envelope) and invalid ones.
VALID = [{'allocation_law': 'l2'}, {'allocation_law': 'blend', 'blend_k': 0.4},
         {'allocation_law': 'linf'}, {'null_space.gain': 2.0}, {'null_space.gain': 0.5},
         {'enabled': [True, True, True, True, False, True]}, {'enabled': [True] * 6}]
INVALID = [{'blend_k': 2.0}, {'max_torque': [-1.0]}, {'max_torque': [0.1, 0.2]},
           {'allocation_law': 'l3'}, {'diagnostics_rate_hz': 1e6},
           {'wheel_axes': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]}, {'enabled': [False]}]


def rss_mb(pid: int) -> float:
    """
    Return the resident set size of a process.

    :param pid: the process id
    :return: VmRSS [MB]
    """
    with open(f'/proc/{pid}/status', encoding='ascii') as f:
        for line in f:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f'no VmRSS for pid {pid}')


def start_node(workdir: Path, domain: int) -> subprocess.Popen:
    """
    Start ``allocator_node`` with the six-wheel defaults and the wheel names.

    :param workdir: where the parameter file and the log go
    :param domain: its ROS_DOMAIN_ID
    :return: the process
    """
    params = workdir / 'params.yaml'
    params.write_text(yaml.safe_dump({'allocator_node': {'ros__parameters': {
        'wheel_names': NAMES, 'tach_timeout': 1.0, 'qos.depth': 100}}}), encoding='utf-8')
    exe = shutil.which('allocator_node', path=str(Path(sys.executable).parent))
    log = open(workdir / 'node.log', 'wb')
    return subprocess.Popen([exe or 'allocator_node', '--ros-args', '--params-file', str(params)],
                            env=ros_env(domain), stdin=subprocess.DEVNULL, stdout=log,
                            stderr=subprocess.STDOUT)


class Harness:
    """This process's side: publishers, the answer matcher and the parameter client."""

    def __init__(self, domain: int, seed: int):
        """
        Make the rclpy context, node and topics on ``domain``.

        :param domain: the node's ROS_DOMAIN_ID
        :param seed: seed of every random choice
        """
        import rclpy
        from geometry_msgs.msg import Vector3Stamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.parameter_client import AsyncParameterClient
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray, UInt8MultiArray
        self.rclpy = rclpy
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node('soak_harness', context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        qos = QoSProfile(depth=100)
        self.Vector3Stamped, self.JointState = Vector3Stamped, JointState
        self.Float64MultiArray, self.UInt8MultiArray = Float64MultiArray, UInt8MultiArray
        self.pub_torque = self.node.create_publisher(Vector3Stamped, 'torque_command', qos)
        self.pub_joint = self.node.create_publisher(JointState, 'wheel_speeds', qos)
        self.pub_array = self.node.create_publisher(Float64MultiArray, 'wheel_speeds_array', qos)
        self.pub_enabled = self.node.create_publisher(UInt8MultiArray, 'wheel_enabled', qos)
        self.params = AsyncParameterClient(self.node, 'allocator_node')
        self.W = WheelArray.symmetric(6, 35.26438968).W
        self.rng = np.random.default_rng(seed)
        self.sent_ns = {}                     #: good command k -> send time [ns]
        self.yz = {}                          #: good command k -> (y, z) [N m]
        self.recv_ns = {}                     #: good command k -> answer time [ns]
        self.other_answers = 0                #: answers to huge commands
        self.param_results = {'accepted': 0, 'refused': 0, 'unanswered': 0}
        self._futures = []
        self.node.create_subscription(Float64MultiArray, 'wheel_torque_commands',
                                      self._on_answer, qos)

    def _on_answer(self, msg) -> None:
        t = time.perf_counter_ns()
        u = np.asarray(msg.data)
        if u.shape != (6,):
            self.other_answers += 1
            return
        torque = -(self.W @ u)
        k = int(round((torque[0] - X0) / DX))
        yz = self.yz.get(k)
        if yz is not None and abs(torque[0] - (X0 + DX * k)) < 0.25 * DX and (
                np.allclose(torque[1:], yz, rtol=0.0, atol=1e-12)):
            self.recv_ns.setdefault(k, t)
        else:
            self.other_answers += 1

    def wait_for_node(self, proc: subprocess.Popen, timeout: float = 30.0) -> None:
        """Wait until the node's topics and parameter services match."""
        deadline = time.monotonic() + timeout
        while not (self.pub_torque.get_subscription_count() >= 1
                   and self.node.count_publishers('wheel_torque_commands') >= 1
                   and self.params.services_are_ready()):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError('allocator_node did not come up')
            self.executor.spin_once(timeout_sec=0.05)

    # ------------------------------------------------------------------ inputs
    def vector(self, x: float, y: float, z: float):
        """Return a Vector3Stamped (zero stamp: "now")."""
        m = self.Vector3Stamped()
        m.vector.x, m.vector.y, m.vector.z = float(x), float(y), float(z)
        return m

    def good(self, k: int) -> None:
        """Publish good command k."""
        y, z = self.rng.uniform(-YZ, YZ, size=2)
        self.yz[k] = (float(y), float(z))
        self.sent_ns[k] = time.perf_counter_ns()
        self.pub_torque.publish(self.vector(X0 + DX * k, y, z))

    def speeds(self, k: int) -> None:
        """Publish good wheel speeds [rad/s]."""
        w = [50.0, 20.0, -30.0, 40.0, -10.0, 25.0]
        self.pub_joint.publish(self.JointState(name=NAMES, velocity=[x + 1e-3 * (k % 100)
                                                                     for x in w]))

    def bad(self) -> None:
        """Publish one random bad input."""
        kind = int(self.rng.integers(0, 8))
        w = [float(x) for x in self.rng.normal(scale=50.0, size=6)]
        if kind == 0:
            self.pub_torque.publish(self.vector(float('nan'), 0.0, 0.0))
        elif kind == 1:
            self.pub_torque.publish(self.vector(1e30, -1e30, 1e300))   # answered, scaled
        elif kind == 2:
            self.pub_array.publish(self.Float64MultiArray(data=w[:4]))
        elif kind == 3:
            self.pub_joint.publish(self.JointState(name=NAMES[:5], velocity=w[:5]))
        elif kind == 4:
            self.pub_joint.publish(self.JointState(name=NAMES + ['rw1'], velocity=w + [1.0]))
        elif kind == 5:
            self.pub_joint.publish(self.JointState(name=NAMES, velocity=w[:5] + [float('inf')]))
        elif kind == 6:
            self.pub_enabled.publish(self.UInt8MultiArray(data=[1, 1, 1]))
        else:
            self.pub_torque.publish(self.vector(0.0, float('-inf'), 0.0))

    def change_parameters(self, valid: bool) -> None:
        """Send one parameter change (not waited for; the answers are counted)."""
        from rclpy.parameter import Parameter
        pool = VALID if valid else INVALID
        change = pool[int(self.rng.integers(0, len(pool)))]
        params = []
        for name, value in change.items():
            if isinstance(value, list):
                kind = (Parameter.Type.BOOL_ARRAY if isinstance(value[0], bool)
                        else Parameter.Type.DOUBLE_ARRAY)
                params.append(Parameter(name, kind, value))
            else:
                params.append(Parameter(name, value=value))
        self._futures.append(self.params.set_parameters_atomically(params))

    def count_parameter_answers(self) -> None:
        """Count the answered parameter changes."""
        for f in self._futures:
            if not f.done():
                self.param_results['unanswered'] += 1
            elif f.result().result.successful:
                self.param_results['accepted'] += 1
            else:
                self.param_results['refused'] += 1

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.ctx)


def _send(h: Harness, rate: float, count: int, stop: threading.Event) -> None:
    """
    Publish ``count`` good commands at ``rate``, speeds at a tenth of it, bad inputs among them.

    :param h: the harness
    :param rate: good command rate [Hz]
    :param count: good commands to send
    :param stop: set to stop early
    """
    period = 1e9 / rate
    t0 = time.perf_counter_ns()
    for k in range(count):
        if stop.is_set():
            return
        left = t0 + k * period - time.perf_counter_ns()
        if left > 0:
            time.sleep(left * 1e-9)             # no busy wait: the receiver needs the GIL
        if k % 10 == 0:
            h.speeds(k)
        h.good(k)
        if h.rng.random() < BAD_SHARE:
            h.bad()


def _drive(h: Harness, proc: subprocess.Popen, duration: float, rate: float
           ) -> Tuple[List[Tuple[float, float]], List[int]]:
    """
    Send for ``duration`` while spinning for the answers, sampling RSS and changing parameters.

    :param h: the harness (its node matched with the allocator)
    :param proc: the node's process
    :param duration: length [s]
    :param rate: good command rate [Hz]
    :return: (RSS samples (time since start [s], MB), exit codes of a crashed node)
    """
    stop = threading.Event()
    rss: List[Tuple[float, float]] = []
    crashed: List[int] = []
    t_start = time.monotonic()
    th = threading.Thread(target=_send, args=(h, rate, int(duration * rate), stop),
                          daemon=True)
    th.start()
    next_rss = next_param = time.monotonic()
    valid = True
    try:
        while th.is_alive():
            h.executor.spin_once(timeout_sec=0.01)
            now = time.monotonic()
            if now >= next_rss:
                if proc.poll() is not None:
                    crashed.append(proc.returncode)
                    break
                rss.append((now - t_start, rss_mb(proc.pid)))
                next_rss = now + 1.0
            if now >= next_param:
                h.change_parameters(valid)
                valid = not valid
                next_param = now + PARAM_PERIOD_S
    finally:
        stop.set()
        th.join()
    drain = time.monotonic() + 3.0
    while len(h.recv_ns) < len(h.sent_ns) and time.monotonic() < drain:
        h.executor.spin_once(timeout_sec=0.01)
    h.count_parameter_answers()
    if proc.poll() is not None and not crashed:
        crashed.append(proc.returncode)
    if not crashed:
        rss.append((time.monotonic() - t_start, rss_mb(proc.pid)))
    return rss, crashed


def _stop_node(proc: subprocess.Popen) -> Optional[int]:
    """Stop the node with SIGINT (kill it after 15 s); return its exit code, None if it crashed."""
    if proc.poll() is not None:
        return None
    proc.send_signal(signal.SIGINT)
    try:
        return proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return None


def soak(duration: float, rate: float, domain: int, seed: int, workdir: Path) -> dict:
    """
    Run the soak.

    :param duration: length [s]
    :param rate: good command rate [Hz]
    :param domain: ROS_DOMAIN_ID of the node and this process
    :param seed: seed of the random inputs
    :param workdir: where the node's parameter file and log go
    :return: the figures of the table
    """
    os.environ.update(ros_env(domain))
    proc = start_node(workdir, domain)
    h = Harness(domain, seed)
    rss: List[Tuple[float, float]] = []
    crashed: List[int] = []
    try:
        h.wait_for_node(proc)
        for _ in range(20):                     # warm up: every path once
            h.executor.spin_once(timeout_sec=0.01)
        rss, crashed = _drive(h, proc, duration, rate)
    finally:
        h.close()
        rc = _stop_node(proc)
    lat = np.array([h.recv_ns[k] - h.sent_ns[k] for k in h.recv_ns]) * 1e-3
    ref_t = min(60.0, duration / 2)
    ref = next((mb for t, mb in rss if t >= ref_t), rss[0][1] if rss else float('nan'))
    end = rss[-1][1] if rss else float('nan')
    log = (workdir / 'node.log').read_text(encoding='utf-8', errors='replace')
    return {'good_sent': len(h.sent_ns), 'lost': len(h.sent_ns) - len(h.recv_ns),
            'crashes': len(crashed), 'exit_on_sigint': rc,
            'traceback': 'Traceback' in log, 'rss_ref_mb': ref, 'rss_end_mb': end,
            'rss_growth_mb': end - ref, 'rss_ref_s': ref_t,
            'median_us': float(np.median(lat)) if lat.size else float('nan'),
            'max_us': float(lat.max()) if lat.size else float('nan'),
            'other_answers': h.other_answers, 'params': h.param_results,
            'duration_s': duration, 'rate_hz': rate}


def report(r: dict) -> bool:
    """
    Print the table; tell whether every target was met.

    :param r: the figures of :func:`soak`
    :return: True when every target was met
    """
    clean = r['exit_on_sigint'] == 0 and not r['traceback']
    rows = [
        ('good commands sent', f'{r["good_sent"]}', 'printed', True),
        ('replies lost to good commands', f'{r["lost"]}', '0', r['lost'] == 0),
        ('crashes (node exit)', f'{r["crashes"]}', '0', r['crashes'] == 0),
        (f'RSS growth, {r["rss_ref_s"]:.0f} s to end [MB]',
         f'{r["rss_growth_mb"]:+.2f} ({r["rss_ref_mb"]:.1f} -> {r["rss_end_mb"]:.1f})',
         f'< {RSS_LIMIT_MB:.0f}', r['rss_growth_mb'] < RSS_LIMIT_MB),
        ('median latency [us]', f'{r["median_us"]:.0f}', 'printed', True),
        ('max latency [us]', f'{r["max_us"]:.0f}', 'printed', True),
        ('clean exit on SIGINT', f'exit {r["exit_on_sigint"]}, traceback '
         f'{"yes" if r["traceback"] else "no"}', 'exit 0, no', clean),
    ]
    p = r['params']
    print(f'Soak of allocator_node: {r["duration_s"]:.0f} s at {r["rate_hz"]:.0f} Hz, '
          f'{BAD_SHARE:.0%} of ticks with a bad input; parameter changes: {p["accepted"]} '
          f'accepted, {p["refused"]} refused, {p["unanswered"]} unanswered; '
          f'{r["other_answers"]} answers to huge commands')
    print(f'| {"figure":<34} | {"measured":<28} | {"target":<10} | ok |')
    print(f'|{"-" * 36}|{"-" * 30}|{"-" * 12}|----|')
    for name, value, target, ok in rows:
        print(f'| {name:<34} | {value:<28} | {target:<10} | {"yes" if ok else "NO":<2} |')
    return all(ok for *_, ok in rows)


def main(argv=None) -> int:
    """Run the soak and print its table; exit 1 when a target is missed."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--duration', type=float, default=600.0, help='length [s] (default 600)')
    ap.add_argument('--rate', type=float, default=200.0, help='good commands [Hz] (default 200)')
    ap.add_argument('--domain', type=int, default=93, help='ROS_DOMAIN_ID (default 93)')
    ap.add_argument('--seed', type=int, default=9, help='seed of the random inputs')
    args = ap.parse_args(argv)
    if args.domain == 0:
        ap.error('the default domain 0 is never used')
    with tempfile.TemporaryDirectory(prefix='rw_soak_') as tmp:
        r = soak(args.duration, args.rate, args.domain, args.seed, Path(tmp))
        ok = report(r)
        if not ok:
            log = (Path(tmp) / 'node.log').read_text(encoding='utf-8', errors='replace')
            print('node log (last lines):\n' + '\n'.join(log.splitlines()[-20:]))
    return 0 if ok else 1


if __name__ == '__main__':
    sys.exit(main())
