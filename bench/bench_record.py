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
Sustained messages per second ``rw-allocator record`` takes without falling behind.

Real DDS, loopback only, a private ROS_DOMAIN_ID. This process publishes the node's own
topics (``wheel_speeds``, ``torque_command``, ``wheel_torque_commands``, ``wheel_commands``,
``allocation_status``, ``wheel_status``, ``commanded_torque``, ``achieved_torque``: reliable,
depth 1000, the node's message types and sizes on six wheels), round robin, at stepped
offered rates; each step records with a fresh ``rw-allocator record --topics ...`` process
(the installed command), started and announced "ready" before the first message, stopped
with SIGINT once its counts stop growing. Every message is stamped with its wall-clock
publication time (the arrays carry it in their first element), so the bag gives each
message's lag (log time - publication). Rows: offered msg/s, published, recorded, recorded
msg/s over the publishing time, lag p50 / max, the lag's growth (median over the last
second - over the first), lost (published - recorded) and what the recorder reported
itself. A rate is sustained when nothing is lost and the lag does not grow by more than
:data:`GROWTH_OK_S`. A benchmark, not a test: it never fails on a figure.

    .venv/bin/python bench/bench_record.py [--rates 1000 2000 5000 8000] [--seconds 5]
        [--storage mcap] [--domain 215] [--markdown] [--tree PATH]
"""

import argparse
import os
from pathlib import Path
import queue
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from typing import Dict, List, Optional, Sequence

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

#: The node's topics this bench publishes: (topic, kind), kind 'joint', 'vector' or 'array'.
TOPICS = (('wheel_speeds', 'joint'), ('torque_command', 'vector'),
          ('wheel_torque_commands', 'array'), ('wheel_commands', 'joint'),
          ('allocation_status', 'array'), ('wheel_status', 'joint'),
          ('commanded_torque', 'vector'), ('achieved_torque', 'vector'))

#: Largest growth of the median lag over a step that still counts as keeping up [s].
GROWTH_OK_S = 0.05

#: Longest wait for the recorder to be ready [s].
READY_TIMEOUT_S = 30.0

#: The recorder's counts must stay the same this long to count as drained [s].
QUIET_S = 1.0

#: Longest wait for the recorder to drain after publishing [s].
DRAIN_TIMEOUT_S = 30.0


def _templates():
    """Serialize one message per topic; return {topic: (publisher class, bytes, kind)}."""
    from geometry_msgs.msg import Vector3, Vector3Stamped
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    names = [f'rw{k}' for k in range(1, 7)]
    joint = JointState(name=names, position=[0.1] * 6, velocity=[10.0] * 6, effort=[0.01] * 6)
    vector = Vector3Stamped(vector=Vector3(x=0.01, y=0.02, z=0.03))
    array = Float64MultiArray(data=[0.0] * 24)
    made = {'joint': (JointState, joint), 'vector': (Vector3Stamped, vector),
            'array': (Float64MultiArray, array)}
    return {t: (made[k][0], bytearray(serialize_message(made[k][1])), k) for t, k in TOPICS}


def _stamp_at(kind: str) -> int:
    """Return the byte offset where the publication time goes in a message of this kind."""
    # CDR: 4-byte encapsulation header; a Header's stamp (int32 sec, uint32 nanosec) opens
    # JointState and Vector3Stamped; a Float64MultiArray with an empty layout has its data
    # (uint32 length, then 8-aligned float64s) after the layout's two uint32s
    return 4 if kind != 'array' else 20


def _stamp(buf: bytearray, kind: str, t_ns: int) -> None:
    at = _stamp_at(kind)
    if kind == 'array':
        struct.pack_into('<d', buf, at, float(t_ns))
    else:
        struct.pack_into('<iI', buf, at, t_ns // 1_000_000_000, t_ns % 1_000_000_000)


def _publication_time(raw: bytes, kind: str) -> int:
    at = _stamp_at(kind)
    if kind == 'array':
        return int(struct.unpack_from('<d', raw, at)[0])
    sec, nsec = struct.unpack_from('<iI', raw, at)
    return sec * 1_000_000_000 + nsec


class Recorder:
    """An ``rw-allocator record`` subprocess whose output lines are collected."""

    def __init__(self, bag: Path, storage: str, env: Dict[str, str], tree: Optional[Path]):
        exe = shutil.which('rw-allocator', path=str(Path(sys.executable).parent))
        cmd = [exe or 'rw-allocator']
        if tree is not None:                    # another checkout's sources, this interpreter
            cmd = [sys.executable, '-m', 'rw_allocator']
            env = dict(env, PYTHONPATH=str(tree))
        self.proc = subprocess.Popen(
            [*cmd, 'record', str(bag), '--storage', storage, '--progress',
             '--topics', *[t for t, _ in TOPICS]],
            env=env, cwd=None if tree is None else str(tree), stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.lines: 'queue.Queue[str]' = queue.Queue()
        self.text: List[str] = []
        self.last_change = time.monotonic()
        threading.Thread(target=self._pump, daemon=True).start()

    def _pump(self) -> None:
        for line in self.proc.stdout:
            self.text.append(line)
            self.last_change = time.monotonic()
            self.lines.put(line)

    def wait_for(self, word: str, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                if word in self.lines.get(timeout=0.1):
                    return True
            except queue.Empty:
                if self.proc.poll() is not None:
                    return False
        return False

    def stop(self) -> str:
        """Wait until the counts stop changing, SIGINT, and return the report line."""
        deadline = time.monotonic() + DRAIN_TIMEOUT_S
        while time.monotonic() < deadline and time.monotonic() - self.last_change < QUIET_S:
            time.sleep(0.05)
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=60.0)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        time.sleep(0.1)
        report = [ln for ln in self.text if 'kept up' in ln or 'could not keep up' in ln]
        return report[-1].strip() if report else '(no report of its own)'


def _publish(node, pubs, templates, rate: float, seconds: float) -> int:
    """Publish round robin at ``rate`` msg/s for ``seconds``; return how many."""
    order = [t for t, _ in TOPICS]
    period = 1.0 / rate
    start = time.perf_counter()
    n = 0
    end = start + seconds
    while True:
        now = time.perf_counter()
        if now >= end:
            return n
        due = int((now - start) / period) + 1
        while n < due:
            topic = order[n % len(order)]
            _, buf, kind = templates[topic]
            _stamp(buf, kind, time.time_ns())
            pubs[topic].publish(bytes(buf))
            n += 1
        time.sleep(min(0.001, max(0.0, start + n * period - time.perf_counter())))


def _read(bag: Path):
    """Return (log times, lags [ns], publication times) of every message in the bag."""
    sys.path.insert(0, str(ROOT))
    from rw_allocator.bag.storage import iter_messages, open_bag
    kinds = {'/' + t: k for t, k in TOPICS}
    t_log, lags, pub = [], [], []
    reader = open_bag(bag)
    try:
        for c, t, raw in iter_messages(reader):
            p = _publication_time(raw, kinds[c.topic])
            t_log.append(t)
            pub.append(p)
            lags.append(t - p)
    finally:
        reader.close()
    return np.array(t_log), np.array(lags), np.array(pub)


def run_step(node, pubs, templates, rate: float, seconds: float, storage: str,
             env: Dict[str, str], work: Path, tree: Optional[Path] = None) -> Dict[str, object]:
    """Record one offered rate (with the recorder of ``tree``, or this one); return its row."""
    bag = work / f'bag_{int(rate)}_{"tree" if tree else "this"}'
    rec = Recorder(bag, storage, env, tree)
    if not rec.wait_for('record: ready', READY_TIMEOUT_S):
        rec.proc.kill()
        return {'rate': rate, 'error': 'recorder not ready: ' + ''.join(rec.text[-3:])}
    t0 = time.time_ns()
    published = _publish(node, pubs, templates, rate, seconds)
    report = rec.stop()
    if not bag.exists():
        return {'rate': rate, 'error': 'no bag: ' + ''.join(rec.text[-3:])}
    _, lags, pub = _read(bag)
    rel = (pub - t0) * 1e-9
    first = lags[rel < 1.0]
    last = lags[rel > seconds - 1.0]
    growth = (np.median(last) - np.median(first)) * 1e-9 if first.size and last.size else 0.0
    shutil.rmtree(bag, ignore_errors=True)
    return {'rate': rate, 'tree': str(tree or 'this tree'), 'published': published,
            'recorded': int(lags.size),
            'recorded_rate': lags.size / seconds,
            'lag_p50_ms': float(np.median(lags)) * 1e-6 if lags.size else float('nan'),
            'lag_max_ms': float(lags.max()) * 1e-6 if lags.size else float('nan'),
            'growth_s': float(growth), 'lost': published - int(lags.size), 'report': report}


def format_rows(rows: Sequence[Dict[str, object]], markdown: bool) -> str:
    """Format the table (plain or markdown)."""
    head = ['recorder', 'offered msg/s', 'published', 'recorded', 'recorded msg/s', 'lag p50 ms',
            'lag max ms', 'lag growth s', 'lost', 'kept up']
    body = []
    for r in rows:
        if 'error' in r:
            body.append([str(r.get('tree', '')), f'{r["rate"]:.0f}', r['error']]
                        + [''] * (len(head) - 3))
            continue
        ok = r['lost'] == 0 and r['growth_s'] <= GROWTH_OK_S
        body.append([r['tree'], f'{r["rate"]:.0f}', str(r['published']), str(r['recorded']),
                     f'{r["recorded_rate"]:.0f}', f'{r["lag_p50_ms"]:.1f}',
                     f'{r["lag_max_ms"]:.1f}', f'{r["growth_s"]:+.3f}', str(r['lost']),
                     'yes' if ok else 'NO'])
    if markdown:
        lines = ['| ' + ' | '.join(head) + ' |', '|' + ' --- |' * len(head)]
        lines += ['| ' + ' | '.join(b) + ' |' for b in body]
    else:
        widths = [max(len(h), *(len(b[k]) for b in body)) for k, h in enumerate(head)]
        lines = ['  '.join(h.rjust(w) for h, w in zip(head, widths))]
        lines += ['  '.join(c.rjust(w) for c, w in zip(b, widths)) for b in body]
    reports = [f'  {r["tree"]}, {r["rate"]:.0f} msg/s: {r["report"]}'
               for r in rows if r.get('report')]
    return '\n'.join(lines + ['', "the recorder's own report:"] + reports)


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--rates', type=float, nargs='+', default=[1000, 2000, 5000, 8000],
                    help='offered rates [msg/s, all topics together]')
    ap.add_argument('--seconds', type=float, default=5.0, help='publishing time per rate [s]')
    ap.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    ap.add_argument('--domain', type=int, default=215, help='ROS_DOMAIN_ID (default 215)')
    ap.add_argument('--markdown', action='store_true', help='print a markdown table')
    ap.add_argument('--tree', type=Path, action='append', default=[],
                    help='also run the recorder of another checkout (its sources on this '
                         'interpreter), rate by rate beside this one (repeatable)')
    args = ap.parse_args(argv)
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(args.domain)
    import rclpy
    from rclpy.qos import QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_record_publisher', context=context)
    templates = _templates()
    qos = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=1000,
                     reliability=QoSReliabilityPolicy.RELIABLE)
    pubs = {t: node.create_publisher(cls, '/' + t, qos) for t, (cls, _, _) in templates.items()}
    rows = []
    work = Path(tempfile.mkdtemp(prefix='bench_record_'))
    try:
        for rate in args.rates:
            for tree in [None, *args.tree]:
                rows.append(run_step(node, pubs, templates, rate, args.seconds, args.storage,
                                     dict(os.environ), work, tree))
                print(f'# {rate:.0f} msg/s done ({tree or "this tree"})', file=sys.stderr,
                      flush=True)
    finally:
        node.destroy_node()
        rclpy.shutdown(context=context)
        shutil.rmtree(work, ignore_errors=True)
    print(f'rw-allocator record, {args.storage}, {len(TOPICS)} topics round robin, '
          f'{args.seconds:g} s per rate, {os.cpu_count()} cores')
    print(format_rows(rows, args.markdown))
    return 0


if __name__ == '__main__':
    sys.exit(main())
