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
Command latency of ``allocator_node`` while its configuration changes, against before.

The installed ``allocator_node`` runs as its own process (``--ros-args --params-file
config/six_wheel.yaml``, loopback only, a private ROS_DOMAIN_ID). The harness publishes
``torque_command`` at a fixed rate from a thread of its own, each command stamped uniquely
(its send time), and matches every ``wheel_commands`` answer by its ``header.stamp``. After
a warm-up second and a quiet spell ("before"), it makes the changes of
:func:`benchlib.reconfig.schedule` over the node's parameter services, one after the other:
the allocation law (linf / l2 / blend), one wheel off and on and ``enabled: []``, the torque
limit ``max_torque``, ``blend_k``, and the wheel count (``symmetric.count`` 6 -> 5 -> 6,
with ``enabled: []`` in one ``set_parameters_atomically`` request).

A command is "during" a change when it is sent between the change's request and its reply
plus :data:`WINDOW_S`; the next change is requested :data:`GAP_S` after that window. Rows:
one per rate and node, side by side in one run: commands sent, unanswered (in all, which
counts the commands between two windows too, before, and during the changes), p50 / p99 /
max latency before and during, max during / p99 before, the change replies, and the node's
own loss counters in /diagnostics (keys with ``lost``, ``superseded`` or ``dropped``; ``-``
when the node has none). The targets: 0 unanswered, max during <= 3x p99 before, and
<= 20 ms at 200 Hz. A benchmark, not a test: it reports PASS / MISS and never fails on a
figure.

``--flood N S`` measures a parameter flood instead: the node keeps a ``state_file``, and after
the warm-up the harness sends commands for ``S`` seconds with no change ("no flood"), then for
``S`` seconds more while it requests ``N`` accepted changes (``max_torque`` 0.2 <-> 0.19, each a
new configuration with its envelopes, markers and state-file write), evenly spaced and
without waiting for the replies, as a careless or hostile peer would. Rows: command latency
p50 / p99 / max and unanswered of both spells side by side, the changes accepted, their reply
times, and how many writes of the state file they took.

``--tree PATH`` (repeatable) adds the node of another checkout (its ``.venv``'s
``allocator_node``, or its sources on this interpreter when it has no ``.venv``, and its
``config/six_wheel.yaml``), ``--node-cmd CMD`` any command that
starts the node (the ``--ros-args --params-file`` arguments are appended), so that a
before/after runs in one invocation; ``--only`` drops this tree's own row.

    .venv/bin/python bench/bench_reconfig.py [--quick] [--markdown] [--rate HZ ...]
        [--tree PATH] [--node-cmd CMD] [--domain ID] [--flood N S]
"""

import argparse
import os
from pathlib import Path
import shlex
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Optional, Sequence, Tuple

from bench_node_latency import _executor, _stop, DRAIN_S
from benchlib import fmt_ratio, machine_report, parse_args, print_report, ros_env, Table, \
    verdict
from benchlib.reconfig import Change, in_windows, kind_counts, latency_figures, \
    loss_counters, schedule
import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: how long after a change's reply its commands still count as "during" it [s]
WINDOW_S = 0.1

#: quiet time between one change's window and the next request [s]
GAP_S = 0.1

#: warm-up before anything is measured [s]
WARM_S = 1.0

#: the targets: max during / p99 before, and max during at 200 Hz [ms]
TARGET_RATIO, TARGET_MAX_200_MS = 3.0, 20.0

#: longest wait for one parameter reply [s]
REPLY_TIMEOUT_S = 30.0


def node_command(tree: Optional[Path] = None, cmd: Optional[str] = None) -> List[str]:
    """
    Return the command line that starts a node on ``config/six_wheel.yaml``.

    :param tree: a checkout (None: this tree's interpreter's node); its own ``.venv``'s
        ``allocator_node``, or, when it has none, its sources on this interpreter
        (``PYTHONPATH=tree python -m rw_allocator.ros.allocator_node``)
    :param cmd: a command of its own (``--ros-args --params-file ...`` is appended)
    :return: the argument list
    """
    if cmd is not None:
        args = shlex.split(cmd)
        params = ROOT / 'config' / 'six_wheel.yaml'
    else:
        root = ROOT if tree is None else Path(tree).resolve()
        params = root / 'config' / 'six_wheel.yaml'
        bindir = Path(sys.executable).parent if tree is None else root / '.venv' / 'bin'
        exe = shutil.which('allocator_node', path=str(bindir))
        if exe is not None:
            args = [exe]
        elif (root / 'rw_allocator' / 'ros' / 'allocator_node.py').is_file():
            # run from the tree (``-m`` puts the working directory first on the path, for
            # the node and for its preparer process alike)
            args = ['env', '-C', str(root), f'PYTHONPATH={root}', sys.executable, '-m',
                    'rw_allocator.ros.allocator_node']
        else:
            raise SystemExit(f'no allocator_node in {bindir} and no sources in {root}')
    return args + ['--ros-args', '--params-file', str(params)]


class Stamped:
    """
    The commands of one run and their answers, by stamp.

    The sender thread appends (send time, stamp); the executor's callback records the
    arrival of each ``wheel_commands`` whose stamp is one of ours (repeats are counted).
    """

    def __init__(self):
        """Start empty."""
        self.sent_ns: List[int] = []               #: send time [ns, perf_counter] per command
        self.stamps: List[int] = []                #: header stamp [ns] per command
        self.index: Dict[int, int] = {}            #: stamp -> command number
        self.arrived_ns: Dict[int, int] = {}       #: command number -> first arrival
        self.repeats = 0                           #: answers to an already answered command

    def on_joint(self, msg) -> None:
        """Take a ``wheel_commands``: its stamp names the command."""
        t = time.perf_counter_ns()
        k = self.index.get(msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        if k is None:
            return
        if k in self.arrived_ns:
            self.repeats += 1
        else:
            self.arrived_ns[k] = t


def _send(rate_hz: float, pub, cmds: Stamped, stop: threading.Event, seed: int) -> None:
    """
    Publish torque commands paced by the monotonic clock until ``stop`` is set.

    Each is stamped with its send time (wall clock, strictly increasing); the torques are
    random and well inside the envelope of every configuration of the schedule.
    """
    from geometry_msgs.msg import Vector3Stamped

    rng = np.random.default_rng(seed)
    period = 1e9 / rate_hz
    last = 0
    t0 = time.perf_counter_ns()
    k = 0
    while not stop.is_set():
        left = t0 + k * period - time.perf_counter_ns()
        if left > 0:
            time.sleep(left * 1e-9)    # no busy wait: the receiver needs the GIL
        m = Vector3Stamped()
        m.vector.x, m.vector.y, m.vector.z = (float(x) for x in rng.normal(scale=0.05, size=3))
        last = max(time.time_ns(), last + 1)
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(last, 1_000_000_000)
        cmds.index[last] = k
        cmds.stamps.append(last)
        cmds.sent_ns.append(time.perf_counter_ns())
        pub.publish(m)
        k += 1


def _spin_for(ex, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        ex.spin_once(timeout_sec=0.005)


def _request(client, change: Change):
    from rclpy.parameter import Parameter

    params = []
    for name, value in change.values:
        if isinstance(value, list) and not value:    # an empty list has no type of its own
            params.append(Parameter(name, Parameter.Type.BOOL_ARRAY, []))
        else:
            params.append(Parameter(name, value=value))
    if change.atomic:
        return client.set_parameters_atomically(params)
    return client.set_parameters(params)


def _succeeded(response, atomic: bool) -> Tuple[bool, str]:
    results = [response.result] if atomic else list(response.results)
    bad = [r.reason for r in results if not r.successful]
    return not bad, '; '.join(bad)


def measure(label: str, cmd: List[str], rate_hz: float, changes: Sequence[Change],
            before_s: float, domain: int, seed: int) -> dict:
    """
    Run one node at one rate: warm-up, the quiet spell, the changes, the drain.

    :param label: the row's node label
    :param cmd: the node's command line
    :param rate_hz: command rate [Hz]
    :param changes: the changes, in order
    :param before_s: length of the quiet spell before the first change [s]
    :param domain: ROS_DOMAIN_ID of the node and the harness
    :param seed: seed of the commands
    :return: the figures of the row
    """
    ex, pub, cmds, diags, client, close = _harness(label, cmd, domain)
    stop = threading.Event()
    sender = threading.Thread(target=_send, args=(rate_hz, pub, cmds, stop, seed), daemon=True)
    windows: List[Tuple[int, int]] = []
    replies_ms: List[float] = []
    rejected: List[str] = []
    try:
        sender.start()
        _spin_for(ex, WARM_S)
        n_warm = len(cmds.sent_ns)
        _spin_for(ex, before_s)
        for change in changes:
            t_req = time.perf_counter_ns()
            future = _request(client, change)
            end = time.monotonic() + REPLY_TIMEOUT_S
            while not future.done() and time.monotonic() < end:
                ex.spin_once(timeout_sec=0.001)
            t_rep = time.perf_counter_ns()
            windows.append((t_req, t_rep + int(WINDOW_S * 1e9)))
            replies_ms.append((t_rep - t_req) * 1e-6)
            ok, reason = (_succeeded(future.result(), change.atomic) if future.done()
                          else (False, 'no reply'))
            if not ok:
                rejected.append(f'{change.label()}: {reason}')
            _spin_for(ex, WINDOW_S + GAP_S)
        stop.set()
        sender.join()
        drain = time.monotonic() + DRAIN_S
        while len(cmds.arrived_ns) < len(cmds.sent_ns) and time.monotonic() < drain:
            ex.spin_once(timeout_sec=0.01)
        n_diag = len(diags)
        drain = time.monotonic() + 2.0     # one more /diagnostics (5 Hz): the final counters
        while len(diags) == n_diag and time.monotonic() < drain:
            ex.spin_once(timeout_sec=0.01)
    finally:
        stop.set()
        close()
    return figures(label, rate_hz, cmds, n_warm, windows, replies_ms, rejected,
                   diags[-1] if diags else {})


def _harness(label: str, cmd: List[str], domain: int):
    """Start the node and the harness node; wait for discovery. Return what the runs use."""
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import Vector3Stamped
    from rclpy.parameter_client import AsyncParameterClient
    from rclpy.qos import QoSProfile, QoSReliabilityPolicy
    from sensor_msgs.msg import JointState

    log = tempfile.TemporaryFile()        # the node's output: a file never blocks it
    procs = [subprocess.Popen(cmd, env=ros_env(domain), stdin=subprocess.DEVNULL, stdout=log,
                              stderr=subprocess.STDOUT)]
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('reconfig_harness', context=ctx)
    ex = _executor(context=ctx)
    ex.add_node(node)
    # the node's own QoS on the command; a deep history on the answers, so that the
    # harness never drops one of them itself
    pub = node.create_publisher(Vector3Stamped, 'torque_command',
                                QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE))
    cmds = Stamped()
    node.create_subscription(JointState, 'wheel_commands', cmds.on_joint,
                             QoSProfile(depth=1000, reliability=QoSReliabilityPolicy.RELIABLE))
    diags: List[Dict[str, str]] = []
    node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diags.append(
        {kv.key: kv.value for s in m.status for kv in s.values}), QoSProfile(depth=10))
    client = AsyncParameterClient(node, 'allocator_node')
    deadline = time.monotonic() + 30.0
    while not (pub.get_subscription_count() and node.count_publishers('wheel_commands')
               and client.services_are_ready()):
        if procs[0].poll() is not None or time.monotonic() > deadline:
            log.seek(0)
            text = log.read().decode(errors='replace')[-2000:]
            node.destroy_node()
            rclpy.shutdown(context=ctx)
            _stop(procs)
            raise RuntimeError(f'{label}: no discovery within 30 s:\n{text}')
        ex.spin_once(timeout_sec=0.05)

    def close() -> None:
        node.destroy_node()
        rclpy.shutdown(context=ctx)
        _stop(procs)
        log.close()
    return ex, pub, cmds, diags, client, close


def measure_flood(label: str, cmd: List[str], rate_hz: float, count: int, seconds: float,
                  domain: int, seed: int) -> dict:
    """
    Run one node with a state file: a spell without changes, then one with a flood of them.

    :param label: the row's node label
    :param cmd: the node's command line (``-p state_file:=...`` is appended)
    :param rate_hz: command rate [Hz]
    :param count: changes requested during the flood
    :param seconds: length of each spell [s]
    :param domain: ROS_DOMAIN_ID of the node and the harness
    :param seed: seed of the commands
    :return: the figures of the row
    """
    from rclpy.parameter import Parameter

    folder = tempfile.TemporaryDirectory()
    state = Path(folder.name) / 'state.json'
    ex, pub, cmds, diags, client, close = _harness(
        label, cmd + ['-p', f'state_file:={state}'], domain)
    stop = threading.Event()
    sender = threading.Thread(target=_send, args=(rate_hz, pub, cmds, stop, seed), daemon=True)
    futures, sent_at, replied = [], [], {}
    writes = []
    try:
        sender.start()
        _spin_for(ex, WARM_S)
        n_warm = len(cmds.sent_ns)
        t_quiet = time.perf_counter_ns()
        _spin_for(ex, seconds)
        t_flood = time.perf_counter_ns()
        period_ns = seconds * 1e9 / count
        last_mtime = None
        while len(futures) < count or any(not f.done() for f in futures):
            now = time.perf_counter_ns()
            if len(futures) < count and now >= t_flood + len(futures) * period_ns:
                value = [0.19] if len(futures) % 2 == 0 else [0.2]
                futures.append(client.set_parameters([Parameter('max_torque', value=value)]))
                sent_at.append(now)
            ex.spin_once(timeout_sec=0.001)
            for k, f in enumerate(futures):
                if f.done() and k not in replied:
                    replied[k] = time.perf_counter_ns()
            try:
                mtime = state.stat().st_mtime_ns
            except FileNotFoundError:
                mtime = None
            if mtime is not None and mtime != last_mtime:
                writes.append(mtime)
                last_mtime = mtime
            if now - t_flood > (seconds + REPLY_TIMEOUT_S) * 1e9:
                break
        t_end = max(replied.values(), default=time.perf_counter_ns())
        stop.set()
        sender.join()
        drain = time.monotonic() + DRAIN_S
        while len(cmds.arrived_ns) < len(cmds.sent_ns) and time.monotonic() < drain:
            ex.spin_once(timeout_sec=0.01)
    finally:
        stop.set()
        close()
        folder.cleanup()
    results = [f.result().results[0] for f in futures if f.done()]
    accepted = sum(1 for r in results if r.successful)
    superseded = sum(1 for r in results if r.reason.startswith('superseded'))
    sent = np.array(cmds.sent_ns[n_warm:], dtype=np.int64)
    ks = np.arange(n_warm, n_warm + sent.size)
    answered = np.array([k in cmds.arrived_ns for k in ks], dtype=bool)
    lat = (np.array([cmds.arrived_ns.get(int(k), 0) for k in ks], dtype=np.int64) - sent) * 1e-6
    quiet = (sent >= t_quiet) & (sent < t_flood)
    flood = (sent >= t_flood) & (sent <= t_end)
    reply_ms = [(replied[k] - sent_at[k]) * 1e-6 for k in replied]
    return {'node': label, 'rate_hz': rate_hz, 'requested': count, 'accepted': accepted,
            'superseded': superseded, 'unreplied': count - len(results),
            'flood_s': (t_end - t_flood) * 1e-9, 'writes': len(writes),
            'quiet': latency_figures(lat[quiet & answered]),
            'flood': latency_figures(lat[flood & answered]),
            'sent_quiet': int(quiet.sum()), 'lost_quiet': int((quiet & ~answered).sum()),
            'sent_flood': int(flood.sum()), 'lost_flood': int((flood & ~answered).sum()),
            'reply_ms': latency_figures(reply_ms)}


FLOOD_HEAD = ('rate', 'node', 'changes accepted / superseded / unreplied of requested',
              'flood length [s]',
              'state-file writes', 'no flood p50 / p99 / max [ms]',
              'flood p50 / p99 / max [ms]', 'unanswered no flood', 'unanswered flood',
              'flood p50 / no flood p50', 'change reply p50 / max [ms]')


def _flood_cells(r: dict) -> List[str]:
    q, f, rep = r['quiet'], r['flood'], r['reply_ms']
    return [f'{r["rate_hz"]:.0f} Hz', r['node'],
            f'{r["accepted"]} / {r["superseded"]} / {r["unreplied"]} of {r["requested"]}',
            f'{r["flood_s"]:.1f}', str(r['writes']),
            f'{q["p50"]:.2f} / {q["p99"]:.2f} / {q["max"]:.2f}',
            f'{f["p50"]:.2f} / {f["p99"]:.2f} / {f["max"]:.2f}',
            f'{r["lost_quiet"]} of {r["sent_quiet"]}', f'{r["lost_flood"]} of {r["sent_flood"]}',
            fmt_ratio(f['p50'] / q['p50']), f'{rep["p50"]:.0f} / {rep["max"]:.0f}']


def figures(label: str, rate_hz: float, cmds: Stamped, n_warm: int,
            windows: Sequence[Tuple[int, int]], replies_ms: Sequence[float],
            rejected: Sequence[str], diag: Dict[str, str]) -> dict:
    """
    Split a run's commands into before / during and compute the row's figures.

    :param label: the node's label
    :param rate_hz: command rate [Hz]
    :param cmds: the commands and answers
    :param n_warm: commands of the warm-up (not measured)
    :param windows: (request, reply + window) [ns, perf_counter] of each change
    :param replies_ms: reply time of each change [ms]
    :param rejected: the changes the node refused, with its reasons
    :param diag: the node's last /diagnostics key-values
    :return: the row
    """
    sent = np.array(cmds.sent_ns[n_warm:], dtype=np.int64)
    ks = np.arange(n_warm, n_warm + sent.size)
    answered = np.array([k in cmds.arrived_ns for k in ks], dtype=bool)
    lat = np.array([cmds.arrived_ns.get(int(k), 0) for k in ks], dtype=np.int64) - sent
    during = in_windows(sent, windows)
    before = sent < windows[0][0] if windows else np.ones(sent.shape, dtype=bool)
    fig_before = latency_figures(lat[before & answered] * 1e-6)
    fig_during = latency_figures(lat[during & answered] * 1e-6)
    return {'node': label, 'rate_hz': rate_hz, 'sent': int(sent.size),
            'unanswered': int((~answered).sum()),
            'unanswered_before': int((before & ~answered).sum()),
            'sent_before': int(before.sum()),
            'unanswered_during': int((during & ~answered).sum()),
            'sent_during': int(during.sum()), 'repeats': cmds.repeats,
            'before': fig_before, 'during': fig_during,
            'ratio': fig_during['max'] / fig_before['p99'],
            'reply_ms': latency_figures(replies_ms), 'changes': len(replies_ms),
            'rejected': list(rejected), 'counters': loss_counters(diag)}


HEAD = ('rate', 'node', 'sent', 'unanswered', 'unanswered before', 'unanswered during',
        'p50 before [ms]',
        'p99 before [ms]', 'max before [ms]', 'p50 during [ms]', 'p99 during [ms]',
        'max during [ms]', 'max during / p99 before', 'change reply p50 / max [ms]',
        'node-counted losses')


def _cells(r: dict) -> List[str]:
    b, d, rep = r['before'], r['during'], r['reply_ms']
    counters = ', '.join(f'{k} {v}' for k, v in sorted(r['counters'].items())) or '-'
    return [f'{r["rate_hz"]:.0f} Hz', r['node'], f'{r["sent"]:,}', f'{r["unanswered"]:,}',
            f'{r["unanswered_before"]:,} of {r["sent_before"]:,}',
            f'{r["unanswered_during"]:,} of {r["sent_during"]:,}', f'{b["p50"]:.2f}',
            f'{b["p99"]:.2f}', f'{b["max"]:.2f}', f'{d["p50"]:.2f}', f'{d["p99"]:.2f}',
            f'{d["max"]:.2f}', fmt_ratio(r['ratio']),
            f'{rep["p50"]:.0f} / {rep["max"]:.0f}', counters]


def _targets(r: dict) -> str:
    ok = [verdict(r['unanswered'] == 0 and r['repeats'] == 0),
          verdict(r['ratio'] <= TARGET_RATIO)]
    if r['rate_hz'] == 200.0:
        ok.append(verdict(r['during']['max'] <= TARGET_MAX_200_MS))
    return ' / '.join(ok)


def _parse(argv: Optional[Sequence[str]]) -> argparse.Namespace:
    def extra(ap: argparse.ArgumentParser) -> None:
        ap.add_argument('--rate', type=float, nargs='+', default=[200.0, 1000.0],
                        help='command rates [Hz] (default 200 1000)')
        ap.add_argument('--tree', action='append', default=[], type=Path, metavar='PATH',
                        help="another checkout's node (its .venv), a row of its own "
                             '(repeatable)')
        ap.add_argument('--node-cmd', action='append', default=[], metavar='CMD',
                        help='a command that starts the node, a row of its own (repeatable)')
        ap.add_argument('--only', action='store_true',
                        help="run the --tree / --node-cmd rows only, not this tree's node")
        ap.add_argument('--rounds', type=int, default=None,
                        help='rounds of changes (default 10, --quick 2): each one change of '
                             'every kind')
        ap.add_argument('--domain', type=int, default=231, help='ROS_DOMAIN_ID (default 231)')
        ap.add_argument('--flood', nargs=2, type=float, metavar=('N', 'S'), default=None,
                        help='measure a flood of N accepted changes in S seconds with the '
                             'state file on, against S seconds without (e.g. 300 20)')

    return parse_args(__doc__.strip().splitlines()[0], argv, extra)


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run every node at every rate, print the table and the targets."""
    args = _parse(argv)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(args.domain)
    rounds = args.rounds or (2 if args.quick else 10)
    before_s = 2.0 if args.quick else 5.0
    changes = schedule(rounds)
    nodes = [] if args.only else [('this tree', node_command())]
    nodes += [(str(t), node_command(tree=t)) for t in args.tree]
    nodes += [(c, node_command(cmd=c)) for c in args.node_cmd]
    if not nodes:
        raise SystemExit('--only needs a --tree or a --node-cmd')
    if args.flood is not None:
        return _flood_main(args, nodes)
    counts = kind_counts(changes)
    print_report(machine_report('Command latency during reconfiguration (bench_reconfig.py)', {
        'rates': ' '.join(f'{r:g} Hz' for r in args.rate), 'before': f'{before_s:g} s',
        'changes': f'{len(changes)} (' + ', '.join(f'{k} {v}' for k, v in counts.items()) + ')',
        'during': f'request .. reply + {WINDOW_S * 1e3:.0f} ms',
        'domain': args.domain, 'seed': args.seed}), args.markdown)
    for label, cmd in nodes:
        print(f'{label}: {" ".join(cmd)}')
    print()
    rows = []
    for rate in args.rate:
        for label, cmd in nodes:
            rows.append(measure(label, cmd, rate, changes, before_s, args.domain, args.seed))
    table = Table('Answers to torque_command (wheel_commands by stamp), before vs during the '
                  'changes', HEAD + ('targets',), notes=[
                      'targets: 0 unanswered / max during <= '
                      f'{TARGET_RATIO:g}x p99 before / max during <= {TARGET_MAX_200_MS:g} ms '
                      '(200 Hz); PASS or MISS, informational.',
                      'The machine may be shared: compare rows of one run, not runs.'])
    for r in rows:
        table.add(*_cells(r), _targets(r))
    table.show(args.markdown)
    for r in rows:
        for reason in r['rejected']:
            print(f'{r["node"]} at {r["rate_hz"]:g} Hz refused {reason}')
        if r['repeats']:
            print(f'{r["node"]} at {r["rate_hz"]:g} Hz answered {r["repeats"]} command(s) twice')
    return 0


def _flood_main(args: argparse.Namespace, nodes: Sequence[Tuple[str, List[str]]]) -> int:
    """Run ``--flood``: each node at each rate, no flood then the flood, one table."""
    count, seconds = int(args.flood[0]), float(args.flood[1])
    print_report(machine_report('Command latency under a parameter flood (bench_reconfig.py '
                                '--flood)', {
                                    'rates': ' '.join(f'{r:g} Hz' for r in args.rate),
                                    'flood': f'{count} changes of max_torque in {seconds:g} s, '
                                             'state_file on',
                                    'domain': args.domain, 'seed': args.seed}), args.markdown)
    for label, cmd in nodes:
        print(f'{label}: {" ".join(cmd)}')
    print()
    rows = [measure_flood(label, cmd, rate, count, seconds, args.domain, args.seed)
            for rate in args.rate for label, cmd in nodes]
    table = Table('Answers to torque_command (wheel_commands by stamp) without and with a '
                  'parameter flood', FLOOD_HEAD, notes=[
                      'flood: from the first request to the last reply.',
                      'The machine may be shared: compare rows of one run, not runs.'])
    for r in rows:
        table.add(*_flood_cells(r))
    table.show(args.markdown)
    return 0


if __name__ == '__main__':
    sys.exit(main())
