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

Every node runs as its own process on real DDS (loopback only, a private ROS_DOMAIN_ID) with
the same QoS and message types and the work in the subscription callback. The harness
publishes ``torque_command`` at a fixed rate, each command stamped uniquely (its send time),
and times every answer:

- ``wheel_torque_commands`` (the answer, Float64MultiArray) of every node. The relay copies
  the command's x, which carries its sequence number; the allocator's is paired with its
  ``wheel_commands`` by their identical torques.
- ``wheel_commands`` (JointState, the allocator only): matched by ``header.stamp``, which is
  the command's stamp.

Rows: ``relay`` (rclpy SingleThreadedExecutor: the issue's baseline), ``relay-events`` (the
same relay on ``rclpy.experimental.EventsExecutor``), ``allocator`` (the node from this tree,
``python -m rw_allocator.ros.allocator_node`` with ``config/six_wheel.yaml``) and, with
``--listener``, ``allocator+listener``: the allocator with a second process subscribed to
every per-step output (a recorder's load; it spins an EventsExecutor, as the package's
executables do); with ``--old DIR``, ``allocator-old``: the allocator of another tree (an
untouched copy of an earlier version) run the same way, interleaved with this one, for a
before/after in one run. The harness itself receives on an EventsExecutor too, so that taking
two answers per command never limits what is measured. With ``--repeat N`` the rows run
interleaved N times and each figure is the median over the runs (lost: the sum). The
allocator is fed wheel speeds with every 20th command, so its null-space feedback runs on
every command.

    .venv/bin/python bench/bench_node_latency.py [--quick] [--markdown] [--repeat N] [--old DIR]
"""

import argparse
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time
from typing import Dict, List, Optional, Sequence, Tuple

from benchlib import ros_env
import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: x component of command k: X0 + DX k [N m] (inside the envelope for any k used here)
X0, DX = -0.1, 1e-5

#: the rows, in the order they run (allocator+listener only with --listener, allocator-old
#: only with --old)
KINDS = ('relay', 'relay-events', 'allocator-old', 'allocator', 'allocator+listener')

#: the tree whose allocator the ``allocator-old`` row runs (``--old``), None for none
OLD_TREE: Optional[Path] = None

#: how long the answers may trail the last command [s]
DRAIN_S = 2.0


def _cpu_seconds(pid: int) -> float:
    with open(f'/proc/{pid}/stat') as f:
        fields = f.read().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _start(kind: str, domain: int, node_env: Dict[str, str]) -> List[subprocess.Popen]:
    """
    Start the node of a row (and the listener): this tree's code, a private domain.

    :param kind: one of :data:`KINDS`
    :param domain: ROS_DOMAIN_ID
    :param node_env: extra environment of the allocator (``--env``)
    :return: the processes, the measured node first
    """
    env = ros_env(domain)
    tree = OLD_TREE if kind == 'allocator-old' else ROOT
    if tree is None:
        raise SystemExit('the allocator-old row needs --old DIR')
    env['PYTHONPATH'] = os.pathsep.join([str(tree)] + ([env['PYTHONPATH']]
                                                       if env.get('PYTHONPATH') else []))
    relay = [sys.executable, str(ROOT / 'bench' / 'relay_node.py')]
    if kind.startswith('relay'):
        cmds = [relay + ['--executor', 'events' if kind == 'relay-events' else 'single']]
    else:
        env.update(node_env)
        cmds = [[sys.executable, '-m', 'rw_allocator.ros.allocator_node', '--ros-args',
                 '--params-file', str(tree / 'config' / 'six_wheel.yaml')]]
        if kind == 'allocator+listener':
            cmds.append(relay + ['--listen', '--executor', 'events'])
    return [subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             text=True) for cmd in cmds]


def _stop(procs: List[subprocess.Popen]) -> None:
    for proc in procs:
        proc.send_signal(signal.SIGINT)
    for proc in procs:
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


class Answers:
    """
    Arrival times [ns, perf_counter] of the answers, by command number.

    The allocator publishes ``wheel_torque_commands`` before ``wheel_commands``; the first is
    held by its torques until the second (same torques, the command's stamp) names the
    command, so either may be lost without mispairing the other.
    """

    def __init__(self):
        """Start empty."""
        self.stamp_k: Dict[int, int] = {}          #: command stamp [ns] -> command number
        self.torques: Dict[int, int] = {}          #: command -> wheel_torque_commands arrival
        self.joint: Dict[int, int] = {}            #: command -> wheel_commands arrival
        self._held: Dict[tuple, int] = {}          #: torques -> arrival, command not yet known
        self._named: Dict[tuple, int] = {}         #: torques -> command (wheel_commands first)

    def on_relay(self, msg) -> None:
        """Take a relay's answer: x is the command's number."""
        self.torques[int(round((msg.data[0] - X0) / DX))] = time.perf_counter_ns()

    def on_torques(self, msg) -> None:
        """Take an allocator's ``wheel_torque_commands``."""
        t = time.perf_counter_ns()
        key = tuple(msg.data)
        k = self._named.pop(key, None)
        if k is None:
            self._held[key] = t
        else:
            self.torques[k] = t

    def on_joint(self, msg) -> None:
        """Take an allocator's ``wheel_commands``: its stamp names the command."""
        t = time.perf_counter_ns()
        k = self.stamp_k.get(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        if k is None:                              # not one of ours: nothing to pair
            return
        self.joint[k] = t
        key = tuple(msg.effort)
        held = self._held.pop(key, None)
        if held is None:
            self._named[key] = k
        else:
            self.torques[k] = held


def _send(msgs: list, n_warm: int, rate_hz: float, pubs: tuple, pid: int, sent: List[int],
          answers: Answers, cpu: List[Tuple[float, float]]) -> None:
    """
    Publish the commands paced by the monotonic clock, wheel speeds with every 20th.

    It runs in its own thread, so that the receiving executor never delays a send; each
    command is stamped with its send time (wall clock, strictly increasing); the node's CPU
    time is sampled after the warm-up and at the end.

    :param msgs: the commands
    :param n_warm: warm-up commands (the CPU sample starts after them)
    :param rate_hz: command rate [Hz]
    :param pubs: (torque_command publisher, wheel_speeds publisher, the JointState)
    :param pid: the node's process
    :param sent: send times [ns, perf_counter] (appended)
    :param answers: gets each command's stamp
    :param cpu: (CPU seconds, monotonic time [s]) at the start and the end (appended)
    """
    pub, tach, js = pubs
    period = 1e9 / rate_hz
    last = 0
    t0 = time.perf_counter_ns()
    for k, m in enumerate(msgs):
        if k == n_warm:
            cpu.append((_cpu_seconds(pid), time.monotonic()))
        if k % 20 == 0:
            tach.publish(js)
        left = t0 + k * period - time.perf_counter_ns()
        if left > 0:
            time.sleep(left * 1e-9)    # no busy wait: the receiver needs the GIL
        last = max(time.time_ns(), last + 1)
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(last, 1_000_000_000)
        answers.stamp_k[last] = k
        sent.append(time.perf_counter_ns())
        pub.publish(m)
    cpu.append((_cpu_seconds(pid), time.monotonic()))


def _executor(context):
    """Return the harness's executor: EventsExecutor (its receiving must not be the limit)."""
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:
        from rclpy.executors import SingleThreadedExecutor
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def _wait_for_discovery(kind: str, procs: List[subprocess.Popen], ex, node, pub) -> None:
    """Spin until the nodes and the harness see each other (30 s at most)."""
    deadline = time.monotonic() + 30.0
    listeners = 2 if kind == 'allocator+listener' else 1
    answer = 'wheel_torque_commands' if kind.startswith('relay') else 'wheel_commands'
    while (pub.get_subscription_count() == 0 or node.count_publishers(answer) == 0
           or node.count_subscribers(answer) < listeners):
        failed = [p for p in procs if p.poll() is not None]
        if failed or time.monotonic() > deadline:
            raise RuntimeError(f'{kind}: no discovery within 30 s: '
                               f'{" ".join(p.stderr.read() for p in failed or procs[:1])}')
        ex.spin_once(timeout_sec=0.05)


def _stats(sent: List[int], arrived: Dict[int, int], n_warm: int) -> Dict[str, float]:
    """Median and p99 latency [us] and the count lost, over the measured commands."""
    measured = [k for k in range(n_warm, len(sent)) if k in arrived]
    lat = np.array([arrived[k] - sent[k] for k in measured]) * 1e-3
    if not len(lat):
        return {'median_us': float('nan'), 'p99_us': float('nan'),
                'lost': len(sent) - n_warm}
    return {'median_us': float(np.median(lat)), 'p99_us': float(np.percentile(lat, 99)),
            'lost': len(sent) - n_warm - len(measured)}


def measure(kind: str, rate_hz: float, seconds: float, domain: int,
            node_env: Optional[Dict[str, str]] = None) -> dict:
    """
    Drive one node at a rate and time its answers.

    :param kind: one of :data:`KINDS`
    :param rate_hz: command rate [Hz]
    :param seconds: measuring time [s]
    :param domain: ROS_DOMAIN_ID for the nodes and the harness
    :param node_env: extra environment of the allocator process
    :return: kind, rate_hz, sent, cpu (fraction of one core), ``torques`` and (allocator)
        ``joint``: each a dict of median_us, p99_us, lost
    """
    import rclpy
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.qos import QoSProfile, QoSReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    procs = _start(kind, domain, node_env or {})
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('latency_harness', context=ctx)
    ex = _executor(context=ctx)
    ex.add_node(node)
    qos = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(Vector3Stamped, 'torque_command', qos)
    tach = node.create_publisher(JointState, 'wheel_speeds', qos)
    answers = Answers()
    relay = kind.startswith('relay')
    node.create_subscription(Float64MultiArray, 'wheel_torque_commands',
                             answers.on_relay if relay else answers.on_torques, qos)
    if not relay:
        node.create_subscription(JointState, 'wheel_commands', answers.on_joint, qos)
    try:
        _wait_for_discovery(kind, procs, ex, node, pub)
        js = JointState(name=[f'rw{k}' for k in range(1, 7)],
                        velocity=[50.0, 20.0, -30.0, 40.0, -10.0, 25.0], effort=[0.0] * 6)
        msgs, n_warm = _commands(rate_hz, seconds)
        sent: List[int] = []
        cpu: List[Tuple[float, float]] = []
        th = threading.Thread(target=_send, daemon=True, args=(
            msgs, n_warm, rate_hz, (pub, tach, js), procs[0].pid, sent, answers, cpu))
        th.start()
        while th.is_alive():
            ex.spin_once(timeout_sec=0.01)
        drain = time.monotonic() + DRAIN_S
        while (len(answers.torques) < len(sent) or (not relay and len(answers.joint) < len(
                sent))) and time.monotonic() < drain:
            ex.spin_once(timeout_sec=0.01)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        _stop(procs)
    res = {'kind': kind, 'rate_hz': rate_hz, 'sent': len(sent) - n_warm,
           'cpu': (cpu[1][0] - cpu[0][0]) / (cpu[1][1] - cpu[0][1]),
           'torques': _stats(sent, answers.torques, n_warm)}
    if not relay:
        res['joint'] = _stats(sent, answers.joint, n_warm)
    return res


def combine(runs: Sequence[dict]) -> dict:
    """
    Combine the runs of one row: medians of each figure over the runs, losses summed.

    :param runs: results of :func:`measure` for the same kind and rate
    :return: the same keys (sent and lost summed), plus ``runs``
    """
    out = {'kind': runs[0]['kind'], 'rate_hz': runs[0]['rate_hz'], 'runs': len(runs),
           'sent': sum(r['sent'] for r in runs),
           'cpu': float(np.median([r['cpu'] for r in runs]))}
    for topic in ('torques', 'joint'):
        if topic in runs[0]:
            out[topic] = {'median_us': float(np.median([r[topic]['median_us'] for r in runs])),
                          'p99_us': float(np.median([r[topic]['p99_us'] for r in runs])),
                          'lost': sum(r[topic]['lost'] for r in runs)}
    return out


HEAD = ('rate', 'node', 'median [us]', 'p99 [us]', 'sent', 'lost', 'node CPU',
        'median / relay', 'p99 / relay', 'median / relay-events', 'wheel_commands median [us]',
        'wheel_commands p99 [us]', 'wheel_commands lost')


def table_rows(rows: Sequence[dict]) -> List[List[str]]:
    """
    Format combined rows (one rate after the other) as table cells (:data:`HEAD` order).

    :param rows: results of :func:`combine`
    :return: one list of strings per row
    """
    base = {(r['rate_hz'], r['kind']): r['torques'] for r in rows}
    cells = []
    for r in rows:
        t = r['torques']
        relay = base.get((r['rate_hz'], 'relay'), t)
        events = base.get((r['rate_hz'], 'relay-events'))
        j = r.get('joint')
        cells.append([
            f'{r["rate_hz"]:.0f} Hz', r['kind'], f'{t["median_us"]:.0f}', f'{t["p99_us"]:.0f}',
            str(r['sent']), str(t['lost']), f'{100 * r["cpu"]:.0f} %',
            f'{t["median_us"] / relay["median_us"]:.2f}', f'{t["p99_us"] / relay["p99_us"]:.2f}',
            '-' if events is None else f'{t["median_us"] / events["median_us"]:.2f}',
            '-' if j is None else f'{j["median_us"]:.0f}',
            '-' if j is None else f'{j["p99_us"]:.0f}', '-' if j is None else str(j['lost'])])
    return cells


def _parse(argv: Optional[Sequence[str]]) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--quick', action='store_true', help='2 s per cell instead of 10 s')
    ap.add_argument('--markdown', action='store_true', help='print a Markdown table')
    ap.add_argument('--domain', type=int, default=91, help='ROS_DOMAIN_ID (default 91)')
    ap.add_argument('--repeat', type=int, default=1,
                    help='interleaved runs of every row; figures are medians over them')
    ap.add_argument('--rates', type=float, nargs='+', default=[200.0, 1000.0],
                    help='command rates [Hz] (default 200 1000)')
    ap.add_argument('--kinds', nargs='+', choices=KINDS, default=None,
                    help='rows to run (default all but allocator+listener)')
    ap.add_argument('--listener', action='store_true',
                    help='add the allocator+listener row (a recorder on every output)')
    ap.add_argument('--env', action='append', default=[], metavar='NAME=VALUE',
                    help='extra environment of the allocator process (repeatable)')
    ap.add_argument('--json', action='store_true', help='print the combined rows as JSON')
    ap.add_argument('--old', type=Path, default=None, metavar='DIR',
                    help='add the allocator-old row: the allocator of another tree (a copy '
                         'holding rw_allocator/ and config/), interleaved with this one')
    return ap.parse_args(argv)


def main(argv=None) -> int:
    """Run the rows at each rate (interleaved repeats) and print the table."""
    args = _parse(argv)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(args.domain)
    seconds = 2.0 if args.quick else 10.0
    global OLD_TREE
    OLD_TREE = None if args.old is None else args.old.resolve()
    kinds = args.kinds or [k for k in KINDS if (args.listener or k != 'allocator+listener')
                           and (OLD_TREE is not None or k != 'allocator-old')]
    node_env = dict(e.split('=', 1) for e in args.env)
    rows = []
    for rate in args.rates:
        runs = {kind: [] for kind in kinds}
        for _ in range(args.repeat):
            for kind in kinds:
                runs[kind].append(measure(kind, rate, seconds, args.domain, node_env))
        rows += [combine(runs[kind]) for kind in kinds]
    if args.json:
        print(json.dumps(rows))
        return 0
    print(f'Round trip torque_command -> wheel_torque_commands (and wheel_commands), '
          f'{seconds:.0f} s per cell, {args.repeat} run(s) per row, load average '
          f'{" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    cells = table_rows(rows)
    if args.markdown:
        print('| ' + ' | '.join(HEAD) + ' |')
        print('|' + '---|' * 2 + '---:|' * (len(HEAD) - 2))
        for c in cells:
            print('| ' + ' | '.join(c) + ' |')
    else:
        width = [max(len(h), *(len(c[i]) for c in cells)) for i, h in enumerate(HEAD)]
        for line in [list(HEAD)] + cells:
            print('  '.join(c.rjust(w) for c, w in zip(line, width)))
    return 0


if __name__ == '__main__':
    sys.exit(main())
