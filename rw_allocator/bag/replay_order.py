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
The order a replay hands the allocator its inputs in: the order their senders meant.

A recorder's log time says when the recorder got a message, which across topics need not be
the order the sender meant; inputs with a header stamp are reordered by it (within
:data:`REORDER_WINDOW_NS`), and inputs of the same time are taken in the node's subscription
order (:data:`NODE_ORDER`).
"""

from __future__ import annotations

import heapq
import struct
from typing import Any, Dict, Iterator, List, Tuple

from rw_allocator.runtime import topics
from rw_allocator.runtime.inputs import NS


#: Role of the allocator's own ``/parameter_events`` among its inputs.
PARAMETER_EVENTS_ROLE = 'parameter_events'

#: Inputs stamped at the same time are handled in the order the node creates its
#: subscriptions (:data:`~rw_allocator.runtime.topics.SUBSCRIPTION_ORDER`), its own
#: ``/parameter_events`` after them.
NODE_ORDER = {**{topic: k for k, topic in enumerate(topics.SUBSCRIPTION_ORDER)},
              PARAMETER_EVENTS_ROLE: len(topics.SUBSCRIPTION_ORDER) + 2}

#: Inputs whose header stamp orders them (a recorder's log time says when the recorder got
#: a message, which across topics need not be the order the sender meant).
STAMPED_ROLES = (topics.WHEEL_SPEEDS, topics.WHEEL_SPEED_TARGETS, topics.TORQUE_FEEDFORWARD,
                 topics.TORQUE_COMMAND, topics.MOMENTUM_COMMAND, PARAMETER_EVENTS_ROLE)

#: How far a message's log time may lag its stamp and still be reordered [ns] (a recorder
#: that falls behind a simulation running faster than real time logs late).
REORDER_WINDOW_NS = 10_000_000_000


def _cdr_stamp(raw: bytes) -> int:
    """Header stamp [ns] of a message whose first field is std_msgs/Header (0 if unreadable)."""
    try:
        sec, nsec = struct.unpack_from('<iI' if raw[1] else '>iI', raw, 4)
    except (struct.error, IndexError):
        return 0
    return sec * NS + nsec


def node_order(messages: Iterator[Tuple[Any, int, bytes]], roles: Dict[int, str],
               tolerance_ns: int = 0) -> Iterator[Tuple[Any, int, bytes, int]]:
    """
    Hand the allocator its inputs in the order their senders meant.

    A stamped input (see :data:`STAMPED_ROLES`) counts at its header stamp, anything else at
    its log time; ties go in the node's subscription order (tach before command). So each
    command meets the wheel speeds stamped at or before it even where the recorder logged the
    speeds later (two topics, no order between them), and is handled at its stamp, as a
    node that keeps up would. A stamp later than the log time plus ``tolerance_ns`` does not
    count (the message is handled at its log time, where the node's future-stamp check sees
    it). Yields (connection, log time, raw, handling time) through a reorder window of
    :data:`REORDER_WINDOW_NS`.
    """
    heap: List[Tuple[int, int, int, Tuple[Any, int, bytes]]] = []
    seq = 0
    for item in messages:
        conn, t, raw = item
        role = roles.get(conn.id)
        eff = t
        if role in STAMPED_ROLES:
            stamp = _cdr_stamp(raw)
            if 0 < stamp <= t + tolerance_ns and stamp > t - REORDER_WINDOW_NS:
                eff = stamp
        heapq.heappush(heap, (eff, NODE_ORDER.get(role, -2), seq, item))
        seq += 1
        while heap and heap[0][0] + REORDER_WINDOW_NS <= t:
            eff, _, _, (conn, t_log, raw) = heapq.heappop(heap)
            yield conn, t_log, raw, eff
    while heap:
        eff, _, _, (conn, t_log, raw) = heapq.heappop(heap)
        yield conn, t_log, raw, eff
