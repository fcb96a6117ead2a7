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

Numbers only: the caller decodes the messages (:mod:`.messages`) into (log time, values)
series; :func:`compare_outputs` pairs and differences them, :func:`format_compare` prints the
``--compare`` table.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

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


def clock_dependent(label: str) -> bool:
    """
    Tell whether a compared element depends on the live clock (left out).

    :param label: an element name, e.g. ``'tach_age'`` or ``'position.tach_age'``
    :return: True for the tach age, by itself or as a JointState field
    """
    return label == CLOCK_DEPENDENT or label.endswith('.' + CLOCK_DEPENDENT)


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
    method: str                   #: 'order' (equal counts) or 'time' (nearest earlier)
    unit: str = ''                #: unit of the values
    skipped: Tuple[str, ...] = ()     #: elements left out (e.g. the clock-dependent tach_age)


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


def _match(rec_t: np.ndarray, new_t: np.ndarray) -> Tuple[List[Tuple[int, int]], str]:
    """Pair recorded with replayed messages: by order if counts agree, else by time."""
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


def compare_outputs(recorded: Dict[str, List[Tuple[int, np.ndarray]]],
                    replayed: Dict[str, Tuple[np.ndarray, np.ndarray]],
                    labels: Dict[str, Sequence[str]], topic_prefix: str, start_ns: int,
                    recorded_labels: Optional[Dict[str, Sequence[str]]] = None
                    ) -> List[CompareRow]:
    """
    Compare replayed outputs with the ones recorded in the input bag, per topic.

    Messages pair up by order when both have as many, else each recorded message pairs with
    the latest replayed one at or before its log time (a recorder logs a command after the
    node received its input). Elements pair up by name where the recording names them (a
    recording of a node version with other status fields compares on the common ones);
    ``tach_age`` is left out (it depends on the live clock).

    :param recorded: {relative topic: [(log time [ns], values)]} from the input bag
    :param replayed: {relative topic: (log times, values)} from the replay
    :param labels: {relative topic: names of the replayed elements}
    :param topic_prefix: namespace prefix of the topics (for the row names)
    :param start_ns: bag start [ns] (times are reported from it)
    :param recorded_labels: {relative topic: element names of the recorded messages}
    :return: one row per compared topic
    """
    rows = []
    for topic in COMPARED:
        rec_t, rec_v = stack_series(recorded.get(topic, []))
        new_t, new_v = replayed.get(topic, (np.zeros(0, dtype=np.int64), np.zeros((0, 0))))
        pairs, method = _match(rec_t, new_t)
        skipped: List[str] = []
        best, at, where = math.nan, math.nan, ''
        if pairs:
            i_idx = np.array([p[0] for p in pairs])
            j_idx = np.array([p[1] for p in pairs])
            a, b, names, skipped = _align(
                rec_v[i_idx], new_v[j_idx], list(labels.get(topic, ())),
                list((recorded_labels or {}).get(topic) or ()))
            d = np.abs(a - b)
            d[np.isnan(a) & np.isnan(b)] = 0.0
            d[np.isnan(d)] = np.inf             # a missing element is a difference
            best = 0.0
            if d.size:
                k, e = np.unravel_index(int(np.argmax(d)), d.shape)
                best = float(d[k, e])
                at = (int(rec_t[i_idx[k]]) - start_ns) * 1e-9
                where = names[e]
        rows.append(CompareRow(topic_prefix + '/' + topic, int(rec_t.size), int(new_t.size),
                               len(pairs), best, at, where, method, UNITS[topic],
                               tuple(skipped)))
    return rows


def format_compare(rows: Sequence[CompareRow], input_path: Path) -> str:
    """
    Format the ``--compare`` table.

    :param rows: from :func:`compare_outputs`
    :param input_path: the input bag (named in the title)
    :return: the text
    """
    width = max(len('topic'), *(len(r.topic) for r in rows))
    lines = [f'compare with the commands recorded in {input_path}:',
             f'  {"topic":<{width}}  {"recorded":>8}  {"replayed":>8}  {"matched":>7}  '
             f'{"max |diff|":>10}  {"at [s]":>9}  where']
    for r in rows:
        if not (r.recorded or r.replayed):
            continue
        if r.matched:
            diff = f'{r.max_abs_diff:10.3e}'
            exact = r.max_abs_diff == 0.0
            at = f'{"-":>9}' if exact else f'{r.at_s:9.3f}'
            where = 'identical' if exact else r.where + (f' [{r.unit}]' if r.unit else '')
            if r.method == 'time':
                where += ', matched by time'
            if r.skipped:
                where += f' ({", ".join(r.skipped)} not compared)'
        else:
            diff, at = f'{"-":>10}', f'{"-":>9}'
            where = 'nothing recorded' if not r.recorded else 'nothing replayed'
        lines.append(f'  {r.topic:<{width}}  {r.recorded:>8}  {r.replayed:>8}  {r.matched:>7}  '
                     f'{diff}  {at}  {where}')
    return '\n'.join(lines)
