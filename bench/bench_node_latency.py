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
Round-trip latency of ``allocator_node`` beside a bare rclpy relay, in one run.

Both run as their own process on real DDS (loopback only, a private ROS_DOMAIN_ID) with the
same QoS and message types, rclpy's SingleThreadedExecutor and the work in the subscription
callback. The harness publishes ``torque_command`` at a fixed rate and times each
``wheel_torque_commands`` answer (one out per command, matched in order: reliable QoS keeps
them in order). It reports median and p99 latency, lost messages and the node's CPU share.
The allocator is fed wheel speeds once, so its null-space feedback runs on every command.

    .venv/bin/python bench/bench_node_latency.py [--quick] [--markdown]
"""

import argparse
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import threading
import time
from typing import List, Tuple

from benchlib import ros_env
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rw_allocator import WheelArray  # noqa: E402

#: x component of command k: X0 + DX k [N m] (inside the envelope for any k used here)
X0, DX = -0.1, 1e-5


def _cpu_seconds(pid: int) -> float:
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _start(kind: str, domain: int) -> subprocess.Popen:
    if kind == 'relay':
        cmd = [sys.executable, str(ROOT / 'bench' / 'relay_node.py')]
    else:
        exe = shutil.which('allocator_node', path=str(Path(sys.executable).parent))
        cmd = [exe or 'allocator_node', '--ros-args', '--params-file',
               str(ROOT / 'config' / 'six_wheel.yaml')]
    return subprocess.Popen(cmd, env=ros_env(domain), stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)


def _stop(proc: subprocess.Popen) -> None:
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _commands(rate_hz: float, seconds: float) -> Tuple[list, int]:
    """
    Build the commands of one cell: command k carries X0 + DX k in x, random y and z [N m].

    :param rate_hz: command rate [Hz]
    :param seconds: measuring time [s] (after one warm-up second)
    :return: (the Vector3Stamped messages, how many of them warm up)
    """
    from geometry_msgs.msg import Vector3Stamped

    rng = np.random.default_rng(7)
    n_warm = int(rate_hz)
    cmds = rng.normal(scale=0.1, size=(n_warm + int(rate_hz * seconds), 3))
    msgs = []
    for k, c in enumerate(cmds):
        m = Vector3Stamped()
        m.vector.x, m.vector.y, m.vector.z = X0 + DX * k, float(c[1]), float(c[2])
        msgs.append(m)
    return msgs, n_warm


def _send(msgs: list, n_warm: int, rate_hz: float, pubs: tuple, pid: int, sent: List[int],
          cpu: List[Tuple[float, float]]) -> None:
    """
    Publish the commands paced by the monotonic clock, wheel speeds with every 20th.

    It runs in its own thread, so that the receiving executor never delays a send; the node's
    CPU time is sampled after the warm-up and at the end.

    :param msgs: the commands
    :param n_warm: warm-up commands (the CPU sample starts after them)
    :param rate_hz: command rate [Hz]
    :param pubs: (torque_command publisher, wheel_speeds publisher, the JointState)
    :param pid: the node's process
    :param sent: send times [ns] (appended)
    :param cpu: (CPU seconds, monotonic time [s]) at the start and the end (appended)
    """
    pub, tach, js = pubs
    period = 1e9 / rate_hz
    t0 = time.perf_counter_ns()
    for k, m in enumerate(msgs):
        if k == n_warm:
            cpu.append((_cpu_seconds(pid), time.monotonic()))
        if k % 20 == 0:
            tach.publish(js)
        left = t0 + k * period - time.perf_counter_ns()
        if left > 0:
            time.sleep(left * 1e-9)    # no busy wait: the receiver needs the GIL
        sent.append(time.perf_counter_ns())
        pub.publish(m)
    cpu.append((_cpu_seconds(pid), time.monotonic()))


def _wait_for_discovery(kind: str, proc: subprocess.Popen, ex, node, pub) -> None:
    """Spin until the node and the harness see each other (30 s at most)."""
    deadline = time.monotonic() + 30.0
    while (pub.get_subscription_count() == 0
           or node.count_publishers('wheel_torque_commands') == 0):
        if time.monotonic() > deadline:
            raise RuntimeError(f'{kind}: no discovery within 30 s: {proc.stderr.read()}')
        ex.spin_once(timeout_sec=0.05)


def measure(kind: str, rate_hz: float, seconds: float, domain: int) -> dict:
    """
    Drive one node at a rate and time its answers.

    :param kind: 'relay' or 'allocator'
    :param rate_hz: command rate [Hz]
    :param seconds: measuring time [s]
    :param domain: ROS_DOMAIN_ID for the node and the harness
    :return: median_us, p99_us, sent, received, lost, cpu (fraction of one core)
    """
    import rclpy
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, QoSReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    proc = _start(kind, domain)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('latency_harness', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    qos = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Vector3Stamped, 'torque_command', qos)
    tach = node.create_publisher(JointState, 'wheel_speeds', qos)
    recv = {}
    # every command carries its sequence number in x; the answer gives it back: the relay
    # copies x, the allocator's wheel torques satisfy W u = -torque_B exactly (its null-space
    # term never changes W u), so x = -(W u)_x identifies the command even across a loss
    W = WheelArray.symmetric(6, 35.26438968).W

    def on_answer(m):
        t = time.perf_counter_ns()
        d = np.asarray(m.data)
        x = d[0] if kind == 'relay' else -(W[0] @ d)
        recv[int(round((x - X0) / DX))] = t

    node.create_subscription(Float64MultiArray, 'wheel_torque_commands', on_answer, qos)
    try:
        _wait_for_discovery(kind, proc, ex, node, pub)
        js = JointState(name=[f'rw{k}' for k in range(1, 7)],
                        velocity=[50.0, 20.0, -30.0, 40.0, -10.0, 25.0], effort=[0.0] * 6)
        msgs, n_warm = _commands(rate_hz, seconds)
        sent: List[int] = []
        cpu: List[Tuple[float, float]] = []
        th = threading.Thread(target=_send, daemon=True,
                              args=(msgs, n_warm, rate_hz, (pub, tach, js), proc.pid, sent, cpu))
        th.start()
        while th.is_alive():
            ex.spin_once(timeout_sec=0.01)
        n_sent = len(sent)
        drain = time.monotonic() + 2.0
        while len(recv) < n_sent and time.monotonic() < drain:
            ex.spin_once(timeout_sec=0.01)
        cpu_share = (cpu[1][0] - cpu[0][0]) / (cpu[1][1] - cpu[0][1])
        measured = [k for k in range(n_warm, n_sent) if k in recv]
        lat = np.array([recv[k] - sent[k] for k in measured]) * 1e-3
        got = n_warm + len(measured)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        _stop(proc)
    return {'median_us': float(np.median(lat)), 'p99_us': float(np.percentile(lat, 99)),
            'sent': n_sent - n_warm, 'received': got - n_warm, 'lost': n_sent - got,
            'cpu': cpu_share}


def main(argv=None) -> int:
    """Run the relay and the allocator at 200 Hz and 1 kHz and print the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--quick', action='store_true', help='2 s per cell instead of 10 s')
    ap.add_argument('--markdown', action='store_true', help='print a Markdown table')
    ap.add_argument('--domain', type=int, default=91, help='ROS_DOMAIN_ID (default 91)')
    args = ap.parse_args(argv)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(args.domain)
    seconds = 2.0 if args.quick else 10.0
    rows = []
    for rate in (200.0, 1000.0):
        res = {kind: measure(kind, rate, seconds, args.domain) for kind in ('relay', 'allocator')}
        rows.append((rate, res))
    print(f'Round trip torque_command -> wheel_torque_commands, {seconds:.0f} s per cell, '
          f'load average {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    sep = '|' if args.markdown else ' '
    head = ['rate', 'node', 'median [us]', 'p99 [us]', 'sent', 'lost', 'node CPU',
            'median / relay', 'p99 / relay']
    if args.markdown:
        print('| ' + ' | '.join(head) + ' |')
        print('|' + '---|' * len(head))
    else:
        print('  '.join(f'{h:>14}' for h in head))
    for rate, res in rows:
        base = res['relay']
        for kind in ('relay', 'allocator'):
            r = res[kind]
            cells = [f'{rate:.0f} Hz', kind, f'{r["median_us"]:.0f}', f'{r["p99_us"]:.0f}',
                     str(r['sent']), str(r['lost']), f'{100 * r["cpu"]:.0f} %',
                     f'{r["median_us"] / base["median_us"]:.2f}',
                     f'{r["p99_us"] / base["p99_us"]:.2f}']
            if args.markdown:
                print(f'{sep} ' + f' {sep} '.join(cells) + f' {sep}')
            else:
                print('  '.join(f'{c:>14}' for c in cells))
    return 0


if __name__ == '__main__':
    sys.exit(main())
