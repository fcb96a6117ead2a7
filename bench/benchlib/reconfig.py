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
The reconfiguration schedule of bench_reconfig.py and the figures it reads off a run.

Plain Python and numpy (no rclpy): the schedule is a list of :class:`Change` values, each
the parameters one request sets over the node's parameter services; the figures split the
commands of a run into those sent before the first change and those sent during a change
(from its request until its reply plus a window).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, List, Mapping, Sequence, Tuple

import numpy as np

#: The kinds of change, in the order a round makes them.
KINDS = ('geometry', 'law', 'enabled', 'limits', 'blend_k')

#: The laws a round sets, one after the other (``config/six_wheel.yaml`` starts on linf).
LAW_CYCLE = ('l2', 'blend', 'linf')

#: Words that mark a loss counter of the node in /diagnostics or the status fields.
LOSS_WORDS = ('lost', 'superseded', 'dropped')


@dataclass(frozen=True)
class Change:
    """One parameter request: what it sets, and whether all at once."""

    kind: str                                   #: one of :data:`KINDS`
    values: Tuple[Tuple[str, object], ...]      #: (parameter name, value), in request order
    atomic: bool = False                        #: ``set_parameters_atomically``

    def label(self) -> str:
        """Return e.g. ``allocation_law=l2`` (for logs and errors)."""
        return ', '.join(f'{name}={value!r}' for name, value in self.values)


def schedule(rounds: int, wheels: int = 6, other_wheels: int = 5) -> List[Change]:
    """
    Build the changes of a run: ``rounds`` rounds, each one change of every kind and more.

    A round changes the wheel count (``symmetric.count`` with ``enabled: []`` in one atomic
    request, since a per-wheel list of the old length does not fit the new count; even rounds
    go to ``other_wheels``, odd rounds back), the law (:data:`LAW_CYCLE`), one wheel off,
    the torque limit (``max_torque``), every wheel on, ``blend_k``, and in odd rounds
    ``enabled: []``. With an even number of rounds the run ends on the starting geometry.

    :param rounds: number of rounds (each gives every kind at least once)
    :param wheels: wheel count of the starting configuration
    :param other_wheels: the wheel count the geometry changes go to and back from
    :return: the changes, in order
    """
    out: List[Change] = []
    for i in range(rounds):
        n = other_wheels if i % 2 == 0 else wheels
        off = [True] * n
        off[i % n] = False
        out += [
            Change('geometry', (('symmetric.count', n), ('enabled', [])), atomic=True),
            Change('law', (('allocation_law', LAW_CYCLE[i % len(LAW_CYCLE)]),)),
            Change('enabled', (('enabled', off),)),
            Change('limits', (('max_torque', [0.15 if i % 2 == 0 else 0.2]),)),
            Change('enabled', (('enabled', [True] * n),)),
            Change('blend_k', (('blend_k', round(0.1 + 0.08 * i, 2)),)),
        ]
        if i % 2 == 1:
            out.append(Change('enabled', (('enabled', []),)))
    return out


def kind_counts(changes: Sequence[Change]) -> Dict[str, int]:
    """
    Count the changes of each kind.

    :param changes: from :func:`schedule`
    :return: {kind: count}, every kind of :data:`KINDS`
    """
    return {kind: sum(c.kind == kind for c in changes) for kind in KINDS}


def in_windows(t_ns: np.ndarray, windows: Sequence[Tuple[int, int]]) -> np.ndarray:
    """
    Tell which times fall in any of the windows.

    :param t_ns: times [ns], any order
    :param windows: (start, end) [ns] each, start <= end, in increasing order, not overlapping
    :return: boolean mask like ``t_ns``
    """
    t = np.asarray(t_ns, dtype=np.int64)
    if not len(windows):
        return np.zeros(t.shape, dtype=bool)
    starts = np.array([w[0] for w in windows], dtype=np.int64)
    ends = np.array([w[1] for w in windows], dtype=np.int64)
    k = np.searchsorted(starts, t, side='right') - 1
    return (k >= 0) & (t <= ends[np.maximum(k, 0)])


def latency_figures(latency_ms: np.ndarray) -> Dict[str, float]:
    """
    Median, 99th percentile and maximum of a set of latencies.

    :param latency_ms: latencies [ms] (answered commands only)
    :return: {'p50', 'p99', 'max'} [ms], NaN when there are none
    """
    lat = np.asarray(latency_ms, dtype=float)
    if not lat.size:
        return {'p50': float('nan'), 'p99': float('nan'), 'max': float('nan')}
    return {'p50': float(np.median(lat)), 'p99': float(np.percentile(lat, 99)),
            'max': float(lat.max())}


def loss_counters(values: Mapping[str, object]) -> Dict[str, int]:
    """
    Pick the node's loss counters out of a status: integer values under a key with a loss word.

    A key such as ``lost_axes`` (a list, not a count) is left out by its value.

    :param values: /diagnostics key-values or status fields {name: value}
    :return: {key: count} of the keys that contain a word of :data:`LOSS_WORDS`
    """
    out = {}
    for key, value in values.items():
        if not any(word in key for word in LOSS_WORDS):
            continue
        try:
            count = float(value)
        except (TypeError, ValueError):
            continue
        if count.is_integer():
            out[key] = int(count)
    return out
