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
The input rules: what makes a message acceptable, as functions that say why not.

Each check returns the accepted value or a :data:`Refusal` ``(kind, text)``, with ``kind`` one
of :data:`~rw_allocator.runtime.status.INPUT_FAULTS`; the runtime counts and reports it.
"""

from __future__ import annotations

from collections import Counter
import math
from types import MappingProxyType
from typing import Any, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from rw_allocator.runtime.inputs import MAX_JOINT_STATE_NAMES

#: Why an input is refused: (rejection kind, what was wrong).
Refusal = Tuple[str, str]


def finite_vector(topic: str, x: float, y: float, z: float) -> Optional[Refusal]:
    """
    Check a vector's three values: None when finite.

    :param topic: the input's topic
    :param x: first component
    :param y: second component
    :param z: third component
    """
    if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
        return None
    return 'nonfinite', f'{topic} has NaN or Inf: {[x, y, z]}'


def checked_stamp(stamps: Mapping[str, int], now: int, topic: str, ns: int,
                  tol_ns: int) -> Union[Mapping[str, int], Refusal]:
    """
    Check a header stamp: not ahead of now, not behind the previous one (within ``tol_ns``).

    :param stamps: the latest stamp seen by topic [ns]
    :param now: receive time [ns]
    :param topic: the input's topic
    :param ns: the header stamp [ns], 0 when unstamped (always accepted)
    :param tol_ns: the tolerance [ns] (``stamp_tolerance``)
    :return: the stamps with this one (the same mapping when unstamped), or the refusal
    """
    if ns == 0:
        return stamps
    if ns > now + tol_ns:
        return 'future_stamp', f'{topic} stamped {(ns - now) * 1e-9:.3f} s ahead'
    last = stamps.get(topic)
    if last is not None and ns < last - tol_ns:
        return ('stamp_backwards',
                f'{topic} stamped {(last - ns) * 1e-9:.3f} s before the previous one')
    if last is not None and ns <= last:
        return stamps
    new = dict(stamps)
    new[topic] = ns
    return MappingProxyType(new)


def velocities(names: Sequence[str], topic: str, msg: Any) -> Union[np.ndarray, Refusal]:
    """
    Return a JointState's velocities in configured wheel order, or why not.

    Every configured name must be there exactly once (others are ignored; no name may repeat,
    since which of two readings is the wheel's cannot be told), with one velocity per name,
    at most :data:`MAX_JOINT_STATE_NAMES` names.

    :param names: the configured wheel names
    :param topic: the input's topic
    :param msg: the JointState
    """
    if len(msg.name) > MAX_JOINT_STATE_NAMES:
        return 'joint_names', (f'{topic} has {len(msg.name)} names, more than '
                               f'{MAX_JOINT_STATE_NAMES}')
    given = list(msg.name)
    index = {name: k for k, name in enumerate(given)}
    if len(index) != len(given):
        repeated = sorted(name for name, c in Counter(given).items() if c > 1)
        return 'joint_names', f'{topic} repeats the name(s) {repeated}'
    missing = [name for name in names if name not in index]
    if missing:
        return 'joint_names', f'{topic} lacks {missing} (got {given})'
    if len(msg.velocity) != len(given):
        return 'wrong_length', (f'{topic} has {len(msg.velocity)} velocities for '
                                f'{len(given)} names')
    return np.asarray(msg.velocity, dtype=float)[[index[name] for name in names]]


def array_of(topic: str, data: Any, n: int) -> Union[np.ndarray, Refusal]:
    """
    Return ``n`` values of a multi-array in configured order, or why not.

    :param topic: the input's topic
    :param data: its ``data``
    :param n: the configured wheel count
    """
    values = np.asarray(data, dtype=float)
    if values.shape != (n,):
        return 'wrong_length', f'{topic} has {values.size} values, expected {n}'
    return values
