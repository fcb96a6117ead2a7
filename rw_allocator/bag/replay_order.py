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
the order the sender meant; inputs with a header stamp are reordered by it, and inputs of the
same time are taken in the node's subscription order (:data:`NODE_ORDER`). How far a log time
may trail its stamp is measured on the bag (:func:`stamp_lag`): a recorder that fell behind
by 15 s reorders over 15 s. A recorder on ``/clock`` that logged inputs before their stamps
(its clock trailed the node's) is read from the node's own record: the commands it answered,
and its diagnostics when they show that it refused no input as stamped in the future.
"""

from __future__ import annotations

from dataclasses import dataclass
import heapq
import struct
from typing import Any, Dict, Iterable, Iterator, List, Optional, Tuple

from rw_allocator.bag.messages import deserialize, MessageError
from rw_allocator.runtime import topics
from rw_allocator.runtime.inputs import NS
from rw_allocator.runtime.status import counter_key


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


@dataclass(frozen=True)
class StampLag:
    """How far the log times of a bag's stamped inputs trail their header stamps."""

    max_ns: int = 0             #: the largest log time - stamp [ns] (0: none later)
    median_ns: int = 0          #: the median [ns]
    count: int = 0              #: stamped inputs measured
    #: the earliest stamp handled as such (not later than its log time + the tolerance)
    first_stamp_ns: Optional[int] = None
    #: how far the recorder's clock trailed the stamps of commands the node answered [ns]
    #: (a recorder on /clock that took it late): a stamp that much ahead is no future stamp
    lead_ns: int = 0


#: Role of the recorded ``wheel_commands`` among the connections :func:`stamp_lag` reads: the
#: stamps of the commands the node answered.
ANSWERS_ROLE = 'recorded_answers'

#: The command inputs (each answered by a ``wheel_commands`` of its stamp).
COMMAND_ROLES = (topics.TORQUE_COMMAND, topics.MOMENTUM_COMMAND)

#: Role of the recorded node's ``/diagnostics`` among the connections :func:`stamp_lag` reads.
DIAGNOSTICS_ROLE = 'recorded_diagnostics'

#: The diagnostics key of the node's count of inputs refused as stamped in the future.
FUTURE_STAMP_KEY = counter_key('future_stamp')


def _future_refused(raw: bytes, status_name: str) -> Optional[int]:
    """Return the recorded node's count of future stamps in one DiagnosticArray (None: none)."""
    try:
        msg = deserialize(raw, topics.DIAGNOSTIC_ARRAY)
    except MessageError:
        return None
    for st in msg.status:
        if st.name == status_name:
            for kv in st.values:
                if kv.key == FUTURE_STAMP_KEY:
                    try:
                        return int(kv.value)
                    except ValueError:
                        return None
    return None


def _cdr_stamp(raw: bytes) -> int:
    """Header stamp [ns] of a message whose first field is std_msgs/Header (0 if unreadable)."""
    try:
        sec, nsec = struct.unpack_from('<iI' if raw[1] else '>iI', raw, 4)
    except (struct.error, IndexError):
        return 0
    return sec * NS + nsec


def stamp_lag(messages: Iterable[Tuple[Any, int, bytes]], roles: Dict[int, str],
              tolerance_ns: int = 0, status_name: str = '') -> StampLag:
    """
    Measure how far the log times of the stamped inputs trail their header stamps.

    A command logged before its stamp that the node answered (a recorded ``wheel_commands``
    of its stamp, role :data:`ANSWERS_ROLE`) shows the recorder's clock trailing the node's:
    the largest such lead widens ``tolerance_ns`` for every input. So does any input's, when
    the node's recorded diagnostics (role :data:`DIAGNOSTICS_ROLE`, status ``status_name``)
    show that it refused no future stamp and the input's stamp is neither beyond the last
    command it answered nor beyond the last diagnostics (which count the refusals up to
    their stamp): the node took it, so the recorder logged it early.

    :param messages: (connection, log time [ns], raw) of the bag (any order)
    :param roles: the role of each input connection id (see :data:`STAMPED_ROLES`), and
        :data:`ANSWERS_ROLE` for the recorded ``wheel_commands``
    :param tolerance_ns: how far a stamp may be later than its log time [ns] (as
        :func:`node_order` takes it)
    :param status_name: the recorded node's diagnostics status name
        (``'<node>: allocation'``)
    :return: the largest and the median lag (a stamp later than its log time counts 0), the
        earliest stamp :func:`node_order` hands over, and the recorder's clock lead
    """
    answered = set()
    stamped: List[Tuple[str, int, int]] = []
    counted = refused = False               # the node's future-stamp counts, as recorded
    vouched = 0                             # stamp of the last diagnostics that count them
    for conn, t, raw in messages:
        role = roles.get(conn.id)
        if role == DIAGNOSTICS_ROLE:
            count = _future_refused(raw, status_name)
            if count is not None:
                counted, refused = True, refused or count > 0
                vouched = max(vouched, _cdr_stamp(raw))
        elif role == ANSWERS_ROLE or role in STAMPED_ROLES:
            stamp = _cdr_stamp(raw)
            if stamp > 0 and role == ANSWERS_ROLE:
                answered.add(stamp)
            elif stamp > 0:
                stamped.append((role, t, stamp))
    lead = max([s - t for role, t, s in stamped if role in COMMAND_ROLES and s in answered]
               + [0])
    if answered and counted and not refused:
        last = min(max(answered), vouched) + tolerance_ns
        lead = max([lead] + [s - t for _, t, s in stamped if s <= last])
    lags = sorted(max(0, t - s) for _, t, s in stamped if s <= t + tolerance_ns + lead)
    if not lags:
        return StampLag(lead_ns=lead)
    first = min(s for _, t, s in stamped if s <= t + tolerance_ns + lead)
    return StampLag(lags[-1], lags[len(lags) // 2], len(lags), first, lead)


def node_order(messages: Iterator[Tuple[Any, int, bytes]], roles: Dict[int, str],
               tolerance_ns: int = 0,
               window_ns: int = 0) -> Iterator[Tuple[Any, int, bytes, int]]:
    """
    Hand the allocator its inputs in the order their senders meant.

    A stamped input (see :data:`STAMPED_ROLES`) counts at its header stamp, anything else at
    its log time; ties go in the node's subscription order (tach before command). So each
    command meets the wheel speeds stamped at or before it even where the recorder logged the
    speeds later (two topics, no order between them), and is handled at its stamp, as a
    node that keeps up would. A stamp later than the log time plus ``tolerance_ns`` does not
    count (the message is handled at its log time, where the node's future-stamp check sees
    it), nor does one older than the log time minus ``window_ns``. Yields (connection, log
    time, raw, handling time) through a reorder window of ``window_ns``: with the bag's
    :attr:`StampLag.max_ns`, every stamped input is handled at its stamp, in stamp order.

    :param messages: (connection, log time [ns], raw) in log-time order
    :param roles: the role of each input connection id
    :param tolerance_ns: how far a stamp may be later than its log time [ns]
    :param window_ns: how far a log time may trail its stamp [ns]
    :return: iterator of (connection, log time [ns], raw, handling time [ns])
    """
    heap: List[Tuple[int, int, int, Tuple[Any, int, bytes]]] = []
    seq = 0
    for item in messages:
        conn, t, raw = item
        role = roles.get(conn.id)
        eff = t
        if role in STAMPED_ROLES:
            stamp = _cdr_stamp(raw)
            if 0 < stamp <= t + tolerance_ns and stamp >= t - window_ns:
                eff = stamp
        heapq.heappush(heap, (eff, NODE_ORDER.get(role, -2), seq, item))
        seq += 1
        while heap and heap[0][0] + window_ns < t:      # nothing later can come before it
            eff, _, _, (conn, t_log, raw) = heapq.heappop(heap)
            yield conn, t_log, raw, eff
    while heap:
        eff, _, _, (conn, t_log, raw) = heapq.heappop(heap)
        yield conn, t_log, raw, eff
