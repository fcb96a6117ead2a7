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
Compare the outputs of a replay with the ones recorded in the input bag, per topic.

Numbers only: the caller decodes the messages (:mod:`.messages`) into :class:`Series` (log
time, header stamp, values); :func:`compare_outputs` pairs and differences them,
:func:`format_compare` prints the ``--compare`` table and :func:`compare_failures` says why
a comparison fails (``--compare`` exits 1).

An answer pairs with its replay by the header stamp of the command that produced it: the
node stamps ``wheel_commands``, the status JointStates and the torque vectors with it. The
unstamped arrays take the stamp of the stamped message published with them, found in the
recording by their values (:data:`CARRIERS`): ``wheel_torque_commands`` is the ``effort`` of
a ``wheel_commands``, ``wheel_speed_commands`` its ``velocity``, ``allocation_status`` the
``position`` of an ``allocation_fields``. So a recording that missed answers (a recorder
that matched late, or fell behind) pairs what it has with the same commands' replays.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from pathlib import Path
from typing import Dict, List, Sequence, Tuple

import numpy as np
from rw_allocator.runtime.topics import (
    ACHIEVED_TORQUE, ALLOCATION_FIELDS, ALLOCATION_STATUS, COMMANDED_TORQUE,
    UNALLOCATED_TORQUE, WHEEL_BOUNDS, WHEEL_COMMANDS, WHEEL_HEALTH, WHEEL_SPEED_COMMANDS,
    WHEEL_STATUS, WHEEL_TORQUE_COMMANDS)

#: Output topics a replay compares with a recording, in print order, and their units.
UNITS = {
    WHEEL_TORQUE_COMMANDS: 'N m',
    WHEEL_COMMANDS: 'effort N m, velocity rad/s',
    WHEEL_SPEED_COMMANDS: 'rad/s',
    ALLOCATION_STATUS: '',
    ALLOCATION_FIELDS: '',
    WHEEL_STATUS: 'position, velocity 1, effort N m',
    COMMANDED_TORQUE: 'N m',
    ACHIEVED_TORQUE: 'N m',
    UNALLOCATED_TORQUE: 'N m',
    WHEEL_BOUNDS: 'position, velocity, effort N m',
    WHEEL_HEALTH: 'position code, velocity 1, effort N m',
}

#: The compared topics (relative names), in print order.
COMPARED = tuple(UNITS)

#: The status field left out of comparisons: it depends on the live clock.
CLOCK_DEPENDENT = 'tach_age'

#: Unstamped outputs and the stamped one published with them: {topic: (carrier, the
#: carrier's element prefix that holds the same numbers)}.
CARRIERS = {
    WHEEL_TORQUE_COMMANDS: (WHEEL_COMMANDS, 'effort.'),
    WHEEL_SPEED_COMMANDS: (WHEEL_COMMANDS, 'velocity.'),
    ALLOCATION_STATUS: (ALLOCATION_FIELDS, 'position.'),
}

#: A message's header stamp when it has none, or none could be found [ns].
NO_STAMP = -1

#: How many carrier messages on either side (in log time) are searched for the one
#: published with an unstamped message.
CARRIER_REACH = 64


def clock_dependent(label: str) -> bool:
    """
    Tell whether a compared element depends on the live clock (left out).

    :param label: an element name, e.g. ``'tach_age'`` or ``'position.tach_age'``
    :return: True for the tach age, by itself or as a JointState field
    """
    return label == CLOCK_DEPENDENT or label.endswith('.' + CLOCK_DEPENDENT)


@dataclass
class Series:
    """The messages of one output topic: log times, header stamps and values."""

    t_ns: List[int] = field(default_factory=list)       #: log times [ns]
    stamps: List[int] = field(default_factory=list)     #: header stamps [ns] (NO_STAMP)
    values: List[np.ndarray] = field(default_factory=list)
    labels: List[str] = field(default_factory=list)     #: element names (of the first)

    def add(self, t_ns: int, stamp_ns: int, values: np.ndarray, labels: Sequence[str]) -> None:
        """
        Append one message.

        :param t_ns: log time [ns]
        :param stamp_ns: header stamp [ns] (:data:`NO_STAMP`: none)
        :param values: its numbers
        :param labels: their names
        """
        self.t_ns.append(int(t_ns))
        self.stamps.append(int(stamp_ns))
        self.values.append(values)
        if not self.labels:
            self.labels = list(labels)

    def rows(self) -> List[Tuple[int, np.ndarray]]:
        """Return the (log time, values) rows, for :func:`stack_series`."""
        return list(zip(self.t_ns, self.values))


@dataclass
class CompareRow:
    """How the replayed messages of one topic differ from those recorded in the input."""

    topic: str                    #: the topic
    recorded: int                 #: messages recorded in the input bag
    replayed: int                 #: messages the replay produced
    matched: int                  #: pairs compared
    max_abs_diff: float           #: largest |replayed - recorded| over matched pairs (nan: none)
    at_s: float                   #: its log time, from the bag start [s] (nan: none)
    where: str                    #: its element (wheel name or status field)
    #: 'stamp' (header stamps), 'order' (equal counts, no stamps) or 'time' (nearest earlier)
    method: str
    unit: str = ''                #: unit of the values
    skipped: Tuple[str, ...] = ()     #: elements left out (e.g. the clock-dependent tach_age)
    recorded_only: int = 0        #: recorded messages with no replayed partner
    replayed_only: int = 0        #: replayed messages with no recorded partner


def stack_series(rows: List[Tuple[int, np.ndarray]]) -> Tuple[np.ndarray, np.ndarray]:
    """
    Stack a topic's (log time, values) messages into arrays, NaN-padded to the widest.

    :param rows: [(log time [ns], values)]
    :return: log times (m,) and values (m, width)
    """
    if not rows:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 0))
    t = np.array([r[0] for r in rows], dtype=np.int64)
    width = max(r[1].size for r in rows)
    vals = np.full((len(rows), width), np.nan)
    for k, (_, v) in enumerate(rows):
        vals[k, :v.size] = v
    return t, vals


def _carried(values: np.ndarray, carrier: Series, prefix: str, k: int) -> bool:
    """Tell whether carrier message ``k`` holds exactly these numbers under ``prefix``."""
    names = carrier.labels
    part = np.array([v for v, n in zip(carrier.values[k], names) if n.startswith(prefix)])
    return part.shape == values.shape and bool(np.array_equal(part, values, equal_nan=True))


def stamp_through_carriers(series: Dict[str, Series]) -> None:
    """
    Give the recorded unstamped outputs the stamp of the message published with them.

    For each message of a :data:`CARRIERS` topic, the carrier message nearest in log time
    (within :data:`CARRIER_REACH` on either side) whose numbers are the same gives its stamp;
    a message no carrier holds keeps :data:`NO_STAMP`.

    :param series: {relative topic: recorded series}, changed in place
    """
    for topic, (carrier_topic, prefix) in CARRIERS.items():
        own, carrier = series.get(topic), series.get(carrier_topic)
        if own is None or carrier is None or not carrier.t_ns or not own.t_ns:
            continue
        times = np.asarray(carrier.t_ns, dtype=np.int64)
        used = set()
        for i, (t, values) in enumerate(zip(own.t_ns, own.values)):
            at = int(np.searchsorted(times, t))
            near = range(max(0, at - CARRIER_REACH), min(times.size, at + CARRIER_REACH))
            for k in sorted(near, key=lambda k: abs(int(times[k]) - t)):
                if k not in used and _carried(values, carrier, prefix, k):
                    used.add(k)
                    own.stamps[i] = carrier.stamps[k]
                    break


def _by_order_or_time(rec_t: np.ndarray,
                      new_t: np.ndarray) -> Tuple[List[Tuple[int, int]], str]:
    """Pair messages without stamps: by order if counts agree, else by time."""
    if rec_t.size == new_t.size:
        return [(k, k) for k in range(rec_t.size)], 'order'
    pairs = []
    j = -1
    last = -1
    for i, t in enumerate(rec_t):
        while j + 1 < new_t.size and new_t[j + 1] <= t:
            j += 1
        if j > last:
            pairs.append((i, j))
            last = j
    return pairs, 'time'


def _match(rec: Series, new: Series) -> Tuple[List[Tuple[int, int]], str]:
    """
    Pair recorded with replayed messages: by header stamp where the recording has them.

    Messages of one stamp pair in order. A topic whose recording has no stamp at all (an
    unstamped output recorded without its carrier) pairs by order or log time.
    """
    if not rec.stamps or all(s == NO_STAMP for s in rec.stamps):
        return _by_order_or_time(np.asarray(rec.t_ns, dtype=np.int64),
                                 np.asarray(new.t_ns, dtype=np.int64))
    waiting: Dict[int, List[int]] = {}
    for j, s in enumerate(new.stamps):
        waiting.setdefault(s, []).append(j)
    pairs = []
    for i, s in enumerate(rec.stamps):
        partners = waiting.get(s) if s != NO_STAMP else None
        if partners:
            pairs.append((i, partners.pop(0)))
    return pairs, 'stamp'


def _align(a: np.ndarray, b: np.ndarray, labels: List[str],
           rec_labels: List[str]) -> Tuple[np.ndarray, np.ndarray, List[str], List[str]]:
    """
    Line up recorded (a) and replayed (b) values by element name; pad what is missing.

    By name when the recording names as many elements as it has (elements in only one are
    skipped and counted); else by position, a missing element being NaN (an infinite
    difference). Clock-dependent elements are left out.
    """
    skipped: List[str] = []
    if rec_labels and len(rec_labels) == a.shape[1] and rec_labels != labels:
        common = [f for f in labels if f in rec_labels]
        only = len(set(labels) ^ set(rec_labels))
        if only:
            skipped.append(f'{only} element(s) not in both')
        a = a[:, [rec_labels.index(f) for f in common]]
        b = b[:, [labels.index(f) for f in common]]
        labels = common
    width = max(a.shape[1], b.shape[1])
    a = np.pad(a, ((0, 0), (0, width - a.shape[1])), constant_values=np.nan)
    b = np.pad(b, ((0, 0), (0, width - b.shape[1])), constant_values=np.nan)
    labels = labels + [f'[{e}]' for e in range(len(labels), width)]
    keep = [e for e, name in enumerate(labels) if not clock_dependent(name)]
    if len(keep) < width:
        skipped.insert(0, CLOCK_DEPENDENT)
    return a[:, keep], b[:, keep], [labels[e] for e in keep], skipped


def compare_outputs(recorded: Dict[str, Series], replayed: Dict[str, Series],
                    topic_prefix: str, start_ns: int) -> List[CompareRow]:
    """
    Compare replayed outputs with the ones recorded in the input bag, per topic.

    Messages pair up by the header stamp of the command that produced them (the unstamped
    arrays through their carrier, :func:`stamp_through_carriers`, called here on
    ``recorded``); a recorded message whose stamp the replay did not produce, and a replayed
    one the recording lacks, are counted on their side. A topic recorded without any stamp
    pairs by order (equal counts) or nearest earlier log time. Elements pair up by name where
    the recording names them (a recording of a node version with other status fields
    compares on the common ones); ``tach_age`` is left out (it depends on the live clock).

    :param recorded: {relative topic: series} from the input bag
    :param replayed: {relative topic: series} from the replay
    :param topic_prefix: namespace prefix of the topics (for the row names)
    :param start_ns: bag start [ns] (times are reported from it)
    :return: one row per compared topic
    """
    stamp_through_carriers(recorded)
    rows = []
    for topic in COMPARED:
        rec, new = recorded.get(topic, Series()), replayed.get(topic, Series())
        rec_t, rec_v = stack_series(rec.rows())
        _, new_v = stack_series(new.rows())
        pairs, method = _match(rec, new)
        skipped: List[str] = []
        best, at, where = math.nan, math.nan, ''
        if pairs:
            i_idx = np.array([p[0] for p in pairs])
            j_idx = np.array([p[1] for p in pairs])
            a, b, names, skipped = _align(rec_v[i_idx], new_v[j_idx], list(new.labels),
                                          list(rec.labels))
            d = np.abs(a - b)
            d[np.isnan(a) & np.isnan(b)] = 0.0
            d[np.isnan(d)] = np.inf             # a missing element is a difference
            best = 0.0
            if d.size:
                k, e = np.unravel_index(int(np.argmax(d)), d.shape)
                best = float(d[k, e])
                at = (int(rec_t[i_idx[k]]) - start_ns) * 1e-9
                where = names[e]
        rows.append(CompareRow(topic_prefix + '/' + topic, len(rec.t_ns), len(new.t_ns),
                               len(pairs), best, at, where, method, UNITS[topic],
                               tuple(skipped), len(rec.t_ns) - len(pairs),
                               len(new.t_ns) - len(pairs)))
    return rows


def compare_failures(rows: Sequence[CompareRow], tolerance: float = 0.0) -> List[str]:
    """
    Say why a comparison fails: a difference above the tolerance, a recorded answer unpaired.

    :param rows: from :func:`compare_outputs`
    :param tolerance: the largest |difference| accepted [unit of each topic]
    :return: one reason per failing topic (empty: the replay reproduces the recording)
    """
    reasons = []
    for r in rows:
        if r.matched and not r.max_abs_diff <= tolerance:
            reasons.append(f'{r.topic} differs by {r.max_abs_diff:.3e} at {r.at_s:.3f} s '
                           f'({r.where}) > tolerance {tolerance:g}')
        if r.recorded_only:
            reasons.append(f'{r.topic}: {r.recorded_only} recorded message(s) with no '
                           f'replayed partner')
    return reasons


def format_compare(rows: Sequence[CompareRow], input_path: Path) -> str:
    """
    Format the ``--compare`` table.

    :param rows: from :func:`compare_outputs`
    :param input_path: the input bag (named in the title)
    :return: the text
    """
    width = max(len('topic'), *(len(r.topic) for r in rows))
    lines = [f'compare with the commands recorded in {input_path} (paired by header stamp):',
             f'  {"topic":<{width}}  {"recorded":>8}  {"replayed":>8}  {"matched":>7}  '
             f'{"max |diff|":>10}  {"at [s]":>9}  {"rec only":>8}  {"rep only":>8}  where']
    for r in rows:
        if not (r.recorded or r.replayed):
            continue
        if r.matched:
            diff = f'{r.max_abs_diff:10.3e}'
            exact = r.max_abs_diff == 0.0
            at = f'{"-":>9}' if exact else f'{r.at_s:9.3f}'
            where = 'identical' if exact else r.where + (f' [{r.unit}]' if r.unit else '')
            if r.method != 'stamp':
                where += f', matched by {r.method} (no stamps recorded)'
            if r.skipped:
                where += f' ({", ".join(r.skipped)} not compared)'
        else:
            diff, at = f'{"-":>10}', f'{"-":>9}'
            where = ('nothing recorded' if not r.recorded else 'nothing replayed'
                     if not r.replayed else 'no common stamp')
        lines.append(f'  {r.topic:<{width}}  {r.recorded:>8}  {r.replayed:>8}  {r.matched:>7}  '
                     f'{diff}  {at}  {r.recorded_only:>8}  {r.replayed_only:>8}  {where}')
    return '\n'.join(lines)
