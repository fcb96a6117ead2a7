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
Record topics from DDS into a rosbag2 bag (``rw-allocator record``).

A stand-in for ``ros2 bag record``: each topic is subscribed as soon as a publisher appears,
with a QoS that matches every publisher (transient local when every publisher is, so a latched
topic such as the node's ``~/config`` is recorded even when it was published before the
recorder started), and its raw CDR bytes (re-encoded the way rosbags
writes them) go into a :class:`rw_allocator.bag.storage.BagWriter`. The caller owns the
writer: it commits the bag when :func:`record` returns and aborts it on an exception. Stops on
SIGINT, SIGTERM (:class:`rw_allocator.ros.spin.Shutdown`) or after a duration.

Besides named topics, :class:`TopicFilter` can take every topic of the graph (``--all``) or
those whose name matches a regular expression (``--regex``): the graph is then searched for
new topics for as long as the recording runs, and "ready" is announced once the named topics
are subscribed and a discovery window has passed.

The recorder says whether it kept up (:class:`KeepUp`): its lag is the time from a message's
publication (the DDS source timestamp) to the moment it is written, and a message it could not
keep up with is one its subscription's history dropped before it was taken (a gap in the
publisher's sequence numbers). Both are reported when it ends and written into the bag's
``custom_data`` (:data:`KEEP_UP_KEYS`). Every wake-up of the executor takes what is queued on
the subscription, up to :data:`TAKE_BATCH` messages, so that a burst costs one executor
round, not one per message.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import math
import re
import time
from typing import Any, Callable, Dict, List, Optional, Pattern, Sequence, Tuple

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rw_allocator.bag import messages
from rw_allocator.bag.storage import BagWriter
from rw_allocator.ros.bag_bridge import (
    message_class, MessageTypeError, qos_record, start_node, subscription_qos)
from rw_allocator.ros.spin import finish, Shutdown

#: History depth of the subscriptions.
DEPTH = 1000

#: How often the graph is searched for topics not subscribed yet [s].
DISCOVERY_PERIOD_S = 0.05

#: Longest single wait of the executor [s].
SPIN_TIMEOUT_S = 0.02

#: Shortest interval between two progress lines [s].
PROGRESS_PERIOD_S = 0.2

#: How long the graph is searched before an open-ended recording (--all, --regex) is
#: announced ready [s]; topics that appear later are still recorded.
DISCOVERY_WINDOW_S = 1.0

#: Most messages taken from one subscription per executor wake-up.
TAKE_BATCH = 256

#: Longest the recorder takes what is still queued after a stop [s].
STOP_DRAIN_S = 2.0

#: The bag's ``custom_data`` keys of :class:`KeepUp`.
KEEP_UP_KEYS = {'received': 'rw_allocator.record.received',
                'lost': 'rw_allocator.record.lost',
                'lost_by_topic': 'rw_allocator.record.lost_by_topic',
                'lag_p50_s': 'rw_allocator.record.lag_p50_s',
                'lag_max_s': 'rw_allocator.record.lag_max_s'}

#: Bins of the lag histogram per factor 10 (the p50 is good to 10 ** (1 / 20), 12 %).
_LAG_BINS_PER_DECADE = 20


@dataclass
class KeepUp:
    """Whether the recorder kept up: its lag behind the publishers and what it lost."""

    received: int = 0                           #: messages taken
    lost: Dict[str, int] = field(default_factory=dict)    #: dropped before taken, per topic
    lag_max_ns: int = 0                         #: largest publication-to-write time [ns]
    _bins: Dict[int, int] = field(default_factory=dict)
    _last_seq: Dict[Tuple[str, bytes], int] = field(default_factory=dict)

    def add(self, topic: str, now_ns: int, info: Optional[Dict[str, Any]]) -> None:
        """
        Count one message taken at ``now_ns`` (wall clock) with its DDS message info.

        :param topic: its topic
        :param now_ns: when it is written [ns since the epoch]
        :param info: rclpy's message info (source timestamp, sequence number, publisher)
        """
        self.received += 1
        if not info:
            return
        lag = now_ns - int(info.get('source_timestamp') or now_ns)
        if lag > self.lag_max_ns:
            self.lag_max_ns = lag
        k = int(math.floor(math.log10(lag) * _LAG_BINS_PER_DECADE)) if lag > 0 else -1
        self._bins[k] = self._bins.get(k, 0) + 1
        seq = info.get('publication_sequence_number')
        gid = (info.get('publisher_gid') or {}).get('data')
        if seq is None or gid is None:
            return
        key = (topic, bytes(gid))
        last = self._last_seq.get(key)
        if last is not None and seq > last + 1:
            self.lost[topic] = self.lost.get(topic, 0) + seq - last - 1
        if last is None or seq > last:
            self._last_seq[key] = seq

    @property
    def lost_total(self) -> int:
        """Return the messages lost on every topic."""
        return sum(self.lost.values())

    @property
    def lag_p50_ns(self) -> int:
        """Return the median lag [ns] (to the histogram's 12 %; 0 with no message)."""
        total = sum(self._bins.values())
        seen = 0
        for k in sorted(self._bins):
            seen += self._bins[k]
            if 2 * seen >= total:
                return 0 if k < 0 else int(10 ** ((k + 0.5) / _LAG_BINS_PER_DECADE))
        return 0

    def custom_data(self) -> Dict[str, str]:
        """Return the bag's ``custom_data`` entries (:data:`KEEP_UP_KEYS`)."""
        return {KEEP_UP_KEYS['received']: str(self.received),
                KEEP_UP_KEYS['lost']: str(self.lost_total),
                KEEP_UP_KEYS['lost_by_topic']: json.dumps(self.lost, sort_keys=True),
                KEEP_UP_KEYS['lag_p50_s']: f'{self.lag_p50_ns * 1e-9:.6f}',
                KEEP_UP_KEYS['lag_max_s']: f'{self.lag_max_ns * 1e-9:.6f}'}

    def describe(self) -> str:
        """Say it on one line."""
        lost = (f'{self.lost_total} message(s) lost that the recorder could not keep up with '
                f'({", ".join(f"{t} {n}" for t, n in sorted(self.lost.items()))})'
                if self.lost_total else '0 messages lost')
        return (f'{self.received} message(s) taken, lag behind the publishers p50 '
                f'{self.lag_p50_ns * 1e-6:.1f} ms, max {self.lag_max_ns * 1e-6:.1f} ms; {lost}')


@dataclass(frozen=True)
class TopicFilter:
    """
    Which topics to record: named ones, optional ones, every one, those matching a regex.

    The recording is "ready" once every named topic is subscribed and matched with a
    publisher; optional topics (a node's inputs, which nobody may publish yet), ``every`` and
    ``regex`` are recorded as they appear, after a discovery window.
    """

    names: Tuple[str, ...] = ()                 #: absolute topic names, needed for "ready"
    optional: Tuple[str, ...] = ()              #: absolute topic names, when they appear
    every: bool = False                         #: every topic that appears (--all)
    regex: Optional[Pattern[str]] = None        #: topics whose name it matches (re.search)

    @property
    def open_ended(self) -> bool:
        """Tell whether topics beyond the named ones are wanted (search the graph all along)."""
        return self.every or self.regex is not None or bool(self.optional)

    def wants(self, topic: str) -> bool:
        """
        Tell whether a topic is to be recorded.

        :param topic: an absolute topic name
        :return: True if named or optional, or ``every``, or ``regex`` matches it
        """
        return (topic in self.names or topic in self.optional or self.every
                or (self.regex is not None and self.regex.search(topic) is not None))

    @classmethod
    def of(cls, names: Sequence[str] = (), optional: Sequence[str] = (),
           every: bool = False, regex: Optional[str] = None) -> 'TopicFilter':
        """
        Build a filter from command-line values.

        :param names: absolute topic names (needed for "ready")
        :param optional: absolute topic names recorded when they appear
        :param every: every topic
        :param regex: a Python regular expression
        :return: the filter
        :raises re.error: the expression does not compile
        """
        return cls(tuple(names), tuple(t for t in optional if t not in names), every,
                   re.compile(regex) if regex is not None else None)


@dataclass
class RecordStats:
    """What happened to the messages that were not written at their arrival time."""

    before_clock: int = 0   #: arrived before the first /clock, written at its time
    unclocked: int = 0      #: arrived, but no /clock ever did: not written
    keep_up: KeepUp = field(default_factory=KeepUp)   #: lag and losses


def record(writer: BagWriter, topics: TopicFilter, info: Callable[[str], None],
           warn: Callable[[str], None], duration_s: Optional[float] = None,
           use_sim_time: bool = False, progress: bool = False) -> RecordStats:
    """
    Record topics into a bag writer until a signal or the duration ends it.

    :param writer: the open bag (the caller commits or aborts it)
    :param topics: the topics to record
    :param info: prints a progress line
    :param warn: prints a warning
    :param duration_s: stop after this long [s] (wall clock; None: only on a signal)
    :param use_sim_time: log times from /clock (messages before the first are logged at it)
    :param progress: print the message counts whenever they change (at most 5 per second)
    :return: the counts of late and unwritten messages, the lag and the losses (also written
        into the bag's ``custom_data``)
    """
    context = node = None
    try:
        with Shutdown() as shutdown:
            context, node = start_node('rw_allocator_record', use_sim_time)
            recorder = _Recorder(node, writer, topics, info, warn, use_sim_time)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            try:
                recorder.run(executor, shutdown, duration_s, progress)
                recorder.drain()
            finally:
                executor.remove_node(node)
                executor.shutdown(timeout_sec=1.0)
            for sub in recorder.subs.values():
                node.destroy_subscription(sub)
            for key, value in recorder.keep_up.custom_data().items():
                writer.set_custom_data(key, value)
            return RecordStats(recorder.before_clock, len(recorder.early), recorder.keep_up)
    finally:
        if context is not None:
            finish(context, [node])


class _Recorder:
    """Subscribe to topics as they appear and write what arrives."""

    def __init__(self, node: Node, writer: BagWriter, topics: TopicFilter,
                 info: Callable[[str], None], warn: Callable[[str], None],
                 use_sim_time: bool):
        self.node = node
        self.writer = writer
        self.topics = topics
        self.info = info
        self.warn = warn
        self.use_sim_time = use_sim_time
        self.subs: Dict[str, Any] = {}
        self.skipped: Dict[str, str] = {}
        #: each subscribed topic's message class and type name (to subscribe again)
        self.classes: Dict[str, Tuple[Any, str]] = {}
        #: topics a publisher with incompatible QoS joined since the last spin
        self.incompatible: set = set()
        self.early: List[Tuple[str, str, bytes]] = []    # before the first /clock
        self.before_clock = 0
        self.keep_up = KeepUp()
        self._clock = node.get_clock()

    def _write(self, topic: str, msgtype: str, data: bytes, info: Any) -> None:
        """Write one message that arrived (normalized CDR), at the node's clock."""
        wall = time.time_ns()
        t = self._clock.now().nanoseconds if self.use_sim_time else wall    # the same clock
        try:
            data = messages.normalize_cdr(data, msgtype)
        except messages.MessageError:
            pass                                # keep rclpy's bytes as they came
        self.keep_up.add(topic, wall, info)
        if self.use_sim_time and t == 0:        # no /clock yet: log it at the first one
            self.early.append((topic, msgtype, data))
            return
        self.flush(t)
        self.writer.write(topic, msgtype, t, data)

    def _take_queued(self, topic: str, msgtype: str, limit: int) -> int:
        """Take up to ``limit`` messages queued on a subscription; return how many."""
        sub = self.subs.get(topic)
        taken = 0
        while sub is not None and taken < limit:
            with sub.handle:
                got = sub.handle.take_message(sub.msg_type, sub.raw)
            if got is None:
                break
            self._write(topic, msgtype, got[0], got[1])
            taken += 1
        return taken

    def _callback(self, topic: str, msgtype: str) -> Callable[[bytes, Any], None]:
        def on_message(data: bytes, info: Any) -> None:
            self._write(topic, msgtype, data, info)
            self._take_queued(topic, msgtype, TAKE_BATCH - 1)
        return on_message

    def drain(self) -> None:
        """Take what is still queued on every subscription (at most :data:`STOP_DRAIN_S`)."""
        deadline = time.monotonic() + STOP_DRAIN_S
        busy = True
        while busy and time.monotonic() < deadline:
            busy = False
            for topic, (_, msgtype) in list(self.classes.items()):
                busy |= self._take_queued(topic, msgtype, TAKE_BATCH) > 0

    def flush(self, t_ns: int) -> None:
        """Write the messages that came before the first /clock at its time ``t_ns``."""
        if self.early:
            self.before_clock += len(self.early)
            for topic, msgtype, data in self.early:
                self.writer.write(topic, msgtype, t_ns, data)
            self.early.clear()

    def _subscribe(self, topic: str, types: Sequence[str]) -> None:
        """Subscribe to one topic that appeared in the graph (or note why not)."""
        msgtype = types[0]
        if len(types) > 1:
            self.warn(f'{topic} is published with several types {list(types)}: recording '
                      f'{msgtype}')
        if not messages.known_type(msgtype):
            self.skipped[topic] = msgtype
            self.warn(f'not recording {topic}: type {msgtype} is not in the Kilted type store')
            return
        try:
            cls = message_class(msgtype)
        except MessageTypeError as exc:
            self.skipped[topic] = msgtype
            self.warn(f'not recording {topic}: {exc}')
            return
        qos, infos = subscription_qos(self.node, topic, DEPTH)
        offered = [qos_record(i.qos_profile) for i in infos[:1]]
        self.writer.add_topic(topic, msgtype, qos=offered or [messages.default_qos()])
        self._create(topic, cls, msgtype, qos)
        self.info(f'subscribed to {topic} [{msgtype}]')

    def _create(self, topic: str, cls: Any, msgtype: str, qos: Any) -> None:
        """Subscribe; a publisher that comes later with incompatible QoS is noted."""
        # a topic with no publisher yet (an input the node subscribes to) is subscribed
        # reliable; a best-effort publisher that appears later does not match it, so the
        # subscription is made again with the QoS of the publishers then (_resubscribe)
        events = SubscriptionEventCallbacks(
            incompatible_qos=lambda info, t=topic: self.incompatible.add(t),
            use_default_callbacks=False)
        self.subs[topic] = self.node.create_subscription(
            cls, topic, self._callback(topic, msgtype), qos, raw=True,
            event_callbacks=events)
        self.classes[topic] = (cls, msgtype)

    def _resubscribe(self) -> None:
        """Subscribe again, matching every publisher, to topics an incompatible one joined."""
        for topic in sorted(self.incompatible):
            cls, msgtype = self.classes[topic]
            self.node.destroy_subscription(self.subs.pop(topic))
            qos, _ = subscription_qos(self.node, topic, DEPTH)
            self._create(topic, cls, msgtype, qos)
            self.info(f'subscribed to {topic} again, {qos.reliability.name.lower()}: a '
                      f'publisher with other QoS joined')
        self.incompatible.clear()

    def _discover(self) -> None:
        for topic, types in self.node.get_topic_names_and_types():
            if (topic not in self.subs and topic not in self.skipped
                    and self.topics.wants(topic)):
                self._subscribe(topic, types)

    def _named_done(self) -> bool:
        """Tell whether every named topic is subscribed (or known not recordable)."""
        return all(t in self.subs or t in self.skipped for t in self.topics.names)

    def _matched(self) -> bool:
        """Tell whether every subscription has matched the publishers the graph shows."""
        for topic, sub in self.subs.items():
            need = self.node.count_publishers(topic)
            if topic in self.topics.names:
                need = max(need, 1)
            if sub.get_publisher_count() < need:
                return False
        return True

    def _counts(self) -> str:
        return 'recorded ' + ' '.join(f'{t}={n}' for t, n in self.writer.counts.items())

    def run(self, executor: Any, shutdown: Shutdown, duration_s: Optional[float],
            progress: bool) -> None:
        """
        Discover, subscribe and spin until a stop is requested or the duration is over.

        :param executor: an executor with the node added
        :param shutdown: the stop flag
        :param duration_s: stop after this long [s] (None: only on a signal)
        :param progress: print the counts whenever they change
        """
        start = time.monotonic()
        next_discovery = 0.0
        ready = False
        last_progress = 0.0
        shown: Dict[str, int] = {}
        window = DISCOVERY_WINDOW_S if self.topics.open_ended else 0.0
        while not shutdown.requested:
            now = time.monotonic()
            if duration_s is not None and now - start >= duration_s:
                break
            if now >= next_discovery and (self.topics.open_ended or not self._named_done()):
                next_discovery = now + DISCOVERY_PERIOD_S
                self._discover()
            if not ready and now - start >= window and self._named_done() and self._matched():
                ready = True
                self.info(f'ready: recording {len(self.subs)} topic(s) into {self.writer.path}')
            executor.spin_once(timeout_sec=SPIN_TIMEOUT_S)
            if self.incompatible:
                self._resubscribe()
            if self.early and self.node.get_clock().now().nanoseconds:
                self.flush(self.node.get_clock().now().nanoseconds)
            due = now - last_progress >= PROGRESS_PERIOD_S
            if progress and due and shown != self.writer.counts:
                shown = dict(self.writer.counts)
                last_progress = now
                self.info(self._counts())
        if progress:
            self.info(self._counts())
