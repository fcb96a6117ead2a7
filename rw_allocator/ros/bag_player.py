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
Publish a bag's messages over DDS with their recorded timing (``rw-allocator play``).

A stand-in for ``ros2 bag play`` (neither ros2cli nor rosbag2 is on PyPI): the raw CDR bytes
of each message are published at its log time, scaled by a rate, with ``/clock`` at the bag
times for nodes with ``use_sim_time``. Topics can be renamed on the way (``--remap
FROM:=TO``) or moved into a namespace (``--namespace /sc1``: ``/torque_command`` is published
as ``/sc1/torque_command``; the global topics of :data:`GLOBAL_TOPICS` stay). In lockstep it
waits, after each message on one topic, for a reply on another, so that a node takes every
input in bag order even when it or the player falls behind. SIGINT and SIGTERM stop it
between two messages (:class:`rw_allocator.ros.spin.Shutdown`).
"""

from __future__ import annotations

from dataclasses import dataclass
import os
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

from builtin_interfaces.msg import Time
from rclpy.exceptions import InvalidNamespaceException, InvalidTopicNameException
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock
from rw_allocator.bag.base import normalize_namespace, normalize_topic
from rw_allocator.bag.storage import iter_messages, open_bag, verify_bag
from rw_allocator.ros.bag_bridge import (
    message_class, MessageTypeError, publisher_qos, start_node, subscription_qos)
from rw_allocator.ros.spin import finish, Shutdown
from rw_allocator.runtime import topics

#: Depth of the lockstep reply subscription.
REPLY_DEPTH = 1000

#: Topics that belong to the whole ROS graph, not to a node: ``--namespace`` leaves them.
GLOBAL_TOPICS = ('/clock', '/parameter_events', '/rosout', '/diagnostics', '/tf',
                 '/tf_static')


class PlayError(Exception):
    """The bag cannot be played as asked; the message says why, on one line."""


@dataclass(frozen=True)
class PlayOptions:
    """How to play a bag (the options of ``rw-allocator play``)."""

    rate: float = 1.0                           #: playback speed factor (1: real time)
    topics: Optional[Sequence[str]] = None      #: play only these topics (None: all)
    clock: bool = True                          #: publish /clock (unless the bag has it)
    clock_rate_hz: float = 100.0                #: /clock between messages [Hz] (0: none)
    delay_s: float = 0.0                        #: wait before the first message [s]
    wait_for_subscribers_s: float = 0.0         #: wait for a subscriber per publisher [s]
    #: matched subscriptions each bag topic's publisher waits for (/clock: one)
    subscribers: int = 1
    #: (input topic, reply topic) as published; relative names are in ``namespace``
    lockstep: Optional[Tuple[str, str]] = None
    lockstep_timeout_s: float = 5.0             #: longest wait for one reply [s]
    qos_depth: int = 1000                       #: history depth of the publishers
    #: bag topic -> published topic (relative TO names are in ``namespace``); wins over it
    remap: Optional[Dict[str, str]] = None
    namespace: str = ''                         #: publish the bag's topics under it


def resolve(name: str, namespace: str) -> str:
    """
    Resolve a topic name given on the command line: absolute as is, relative in a namespace.

    :param name: e.g. ``'torque_command'`` or ``'/clock'``
    :param namespace: e.g. ``'/sc1'`` (``''``: the root)
    :return: the absolute name
    """
    return name if name.startswith('/') else normalize_namespace(namespace) + '/' + name


def published_name(topic: str, options: PlayOptions) -> str:
    """
    Name a bag topic is published under: its ``--remap`` target, else moved into the namespace.

    :param topic: the bag's (absolute) topic name
    :param options: the remapping and the namespace
    :return: the absolute name to publish on
    """
    remap = options.remap or {}
    if topic in remap:
        return resolve(remap[topic], options.namespace)
    if topic in GLOBAL_TOPICS:
        return topic
    ns = normalize_namespace(options.namespace)
    if ns and topic.startswith(ns + '/'):      # recorded in that namespace already
        return topic
    return ns + topic


def _select(reader: Reader, options: PlayOptions) -> List[Any]:
    """Return the wanted connections; every wanted or remapped topic must be in the bag."""
    conns = list(reader.connections)
    have = {normalize_topic(c.topic) for c in conns}
    absent = sorted(set(options.remap or ()) - have)
    if absent:
        raise PlayError(f'--remap: {reader.path} has no topic(s) {", ".join(absent)} '
                        f'(topics: {", ".join(sorted(have)) or "none"})')
    if not options.topics:
        return conns
    wanted = {normalize_topic(t) for t in options.topics}
    missing = sorted(wanted - have)
    if missing:
        raise PlayError(f'{reader.path} has no topic(s) {", ".join(missing)} (topics: '
                        f'{", ".join(sorted(have)) or "none"})')
    return [c for c in conns if normalize_topic(c.topic) in wanted]


def _classes(conns: Sequence[Any], options: PlayOptions, warn: Callable[[str], None],
             where: os.PathLike) -> Dict[str, Any]:
    """Import the message class of each topic; leave out (with a warning) what is missing."""
    classes = {}
    for c in conns:
        topic = normalize_topic(c.topic)
        try:
            classes[topic] = message_class(c.msgtype)
        except MessageTypeError as exc:
            if options.topics:
                raise PlayError(str(exc)) from None
            warn(f'not playing {topic}: {exc}')
    if options.lockstep:
        # the node answers on the reply topic: the bag's own recording of it is not played
        # (it would answer every command itself, and mix old answers with the node's)
        reply = resolve(options.lockstep[1], options.namespace)
        for topic in [t for t in classes if published_name(t, options) == reply]:
            del classes[topic]
            warn(f'not playing {topic}: it is the --lockstep reply, the node publishes it')
    if not classes:
        raise PlayError(f'nothing to play in {where}')
    played = sorted(published_name(t, options) for t in classes)
    if options.lockstep and resolve(options.lockstep[0], options.namespace) not in played:
        raise PlayError(f'--lockstep: {resolve(options.lockstep[0], options.namespace)} is '
                        f'not among the played topics ({", ".join(played)})')
    return classes


def play(input_bag: os.PathLike, options: PlayOptions, info: Callable[[str], None],
         warn: Callable[[str], None]) -> int:
    """
    Play a bag over DDS.

    The bag, its topics and their message classes are checked before rclpy starts; the
    whole bag is read once first (:func:`~rw_allocator.bag.storage.verify_bag`: per-topic
    counts as its metadata says, mcap CRCs valid), so a damaged bag never drives a live node
    part way.

    :param input_bag: the rosbag2 bag directory
    :param options: how to play it
    :param info: prints a progress line
    :param warn: prints a warning
    :return: the number of messages published (also when stopped by a signal)
    :raises rw_allocator.bag.base.BagError: the bag cannot be read, or it is damaged
        (:class:`~rw_allocator.bag.base.DamagedBagError`)
    :raises PlayError: a wanted topic is missing, nothing can be played, or nobody publishes
        the lockstep reply topic
    """
    verify_bag(input_bag)
    reader = open_bag(input_bag)
    context = node = None
    try:
        with Shutdown() as shutdown:
            conns = _select(reader, options)
            classes = _classes(conns, options, warn, input_bag)
            conns = [c for c in conns if normalize_topic(c.topic) in classes]
            has_clock = topics.CLOCK_TOPIC in classes
            if has_clock and options.clock:
                info('the bag has /clock: playing it as recorded')
            context, node = start_node('rw_allocator_play')
            pubs = {}
            for c in conns:
                topic = normalize_topic(c.topic)
                if topic not in pubs:
                    name = published_name(topic, options)
                    try:
                        pubs[topic] = node.create_publisher(
                            classes[topic], name,
                            publisher_qos(c.ext.offered_qos_profiles, options.qos_depth))
                    except (InvalidTopicNameException, InvalidNamespaceException) as exc:
                        why = ' '.join(str(exc).split(':', 1)[-1].split())
                        raise PlayError(f'cannot publish {input_bag} topic {topic} as '
                                        f'{name}: {why.split(":")[0]}') from None
            moved = [f'{t} -> {p.topic_name}' for t, p in pubs.items() if p.topic_name != t]
            if moved:
                info(f'publishing {", ".join(moved)}')
            clock_pub = None
            if options.clock and not has_clock:
                clock_pub = node.create_publisher(Clock, topics.CLOCK_TOPIC,
                                                  publisher_qos([], 10))
            player = _Player(node, context, pubs, clock_pub, options, shutdown, info, warn)
            return player.run(reader, conns, input_bag)
    finally:
        reader.close()
        if context is not None:
            finish(context, [node])


class _Player:
    """Publish a bag's messages on their (scaled) log times; optionally in lockstep."""

    def __init__(self, node: Node, context: Any, pubs: Dict[str, Any], clock_pub: Any,
                 options: PlayOptions, shutdown: Shutdown, info: Callable[[str], None],
                 warn: Callable[[str], None]):
        self.node = node
        self.pubs = pubs
        self.clock_pub = clock_pub
        self.options = options
        self.stop = shutdown.event
        self.info = info
        self.warn = warn
        self.lockstep = None if options.lockstep is None else tuple(
            resolve(t, options.namespace) for t in options.lockstep)
        self.replies = 0
        self.missed = 0
        self.reply_sub = None
        self.executor = None
        self.last_clock: Optional[int] = None
        if self.lockstep:
            self.executor = SingleThreadedExecutor(context=context)
            self.executor.add_node(node)

    def _pause(self, seconds: float) -> None:
        """Wait (spinning for lockstep replies), returning early on a stop signal."""
        if self.executor is None:
            self.stop.wait(max(seconds, 0.0))
            return
        end = time.monotonic() + seconds
        while not self.stop.is_set():
            left = end - time.monotonic()
            if left <= 0:
                break
            self.executor.spin_once(timeout_sec=min(left, 0.01))

    def _on_reply(self, data: bytes) -> None:
        self.replies += 1

    def _subscribe_reply(self) -> None:
        """Subscribe to the lockstep reply topic once it appears in the graph."""
        types = dict(self.node.get_topic_names_and_types()).get(self.lockstep[1])
        if not types:
            return
        try:
            cls = message_class(types[0])
        except MessageTypeError as exc:
            raise PlayError(str(exc)) from None
        qos, _ = subscription_qos(self.node, self.lockstep[1], REPLY_DEPTH)
        self.reply_sub = self.node.create_subscription(cls, self.lockstep[1], self._on_reply,
                                                       qos, raw=True)

    def _prepare(self) -> None:
        """Wait for subscribers (wait_for_subscribers_s) and the lockstep reply topic."""
        opt = self.options
        start = time.monotonic()
        limit = max(opt.wait_for_subscribers_s, opt.lockstep_timeout_s if self.lockstep else 0)
        everything = list(self.pubs.values()) + (
            [self.clock_pub] if self.clock_pub is not None else [])
        while not self.stop.is_set():
            waited = time.monotonic() - start
            if self.lockstep and self.reply_sub is None:
                self._subscribe_reply()
            lonely = []
            if waited < opt.wait_for_subscribers_s:
                lonely = [p.topic_name for p in everything if p.get_subscription_count() < (
                    1 if p is self.clock_pub else opt.subscribers)]
            unmatched = self.lockstep is not None and (
                self.reply_sub is None or self.reply_sub.get_publisher_count() < 1)
            if not lonely and not unmatched:
                break
            if waited >= limit:
                if lonely:
                    self.warn(f'no subscriber after {opt.wait_for_subscribers_s:g} s on: '
                              f'{", ".join(lonely)}; playing anyway')
                if unmatched:
                    raise PlayError(f'--lockstep: nobody publishes {self.lockstep[1]} '
                                    f'(waited {limit:g} s)')
                break
            self._pause(0.02)

    def _clock(self, t_ns: int, force: bool = False) -> None:
        if self.clock_pub is None:
            return
        if not force and self.last_clock is not None and t_ns <= self.last_clock:
            return
        self.clock_pub.publish(Clock(clock=Time(sec=t_ns // 1_000_000_000,
                                                nanosec=t_ns % 1_000_000_000)))
        self.last_clock = t_ns

    def _await_reply(self, before: int, t_ns: int, first_ns: int) -> None:
        end = time.monotonic() + self.options.lockstep_timeout_s
        while self.replies <= before and not self.stop.is_set():
            left = end - time.monotonic()
            if left <= 0:
                self.missed += 1
                if self.missed == 1:
                    self.warn(f'--lockstep: no {self.lockstep[1]} within '
                              f'{self.options.lockstep_timeout_s:g} s of the '
                              f'{self.lockstep[0]} at {(t_ns - first_ns) * 1e-9:.3f} s; '
                              f'going on')
                return
            self.executor.spin_once(timeout_sec=min(left, 0.01))

    def _start(self, t_ns: int, input_bag: os.PathLike, period: Optional[float]) -> float:
        """Announce the playback, publish the first /clock, wait delay_s; return the wall t0."""
        opt = self.options
        what = ', publishing /clock' if self.clock_pub else ''
        if self.lockstep:
            what += f', in lockstep {self.lockstep[0]} -> {self.lockstep[1]}'
        self.info(f'playing {len(self.pubs)} topic(s) from {input_bag} at rate '
                  f'{opt.rate:g}{what}')
        self._clock(t_ns)
        end = time.monotonic() + opt.delay_s
        while not self.stop.is_set() and time.monotonic() < end:
            self._pause(min(period or opt.delay_s, end - time.monotonic()))
            self._clock(t_ns, force=True)       # a clock for late subscribers
        return time.monotonic()

    def run(self, reader: Reader, conns: Sequence[Any], input_bag: os.PathLike) -> int:
        """
        Play the messages of ``conns`` in log-time order.

        :param reader: the open bag
        :param conns: its connections to play
        :param input_bag: the bag's path (for the messages)
        :return: the number of messages published
        """
        opt = self.options
        self._prepare()
        period = 1.0 / opt.clock_rate_hz if opt.clock_rate_hz > 0 else None
        first = wall0 = None
        count = 0
        for c, t, raw in iter_messages(reader, conns):
            if self.stop.is_set():
                break
            if first is None:
                first = t
                wall0 = self._start(t, input_bag, period)
            target = wall0 + (t - first) * 1e-9 / opt.rate
            while not self.stop.is_set():
                left = target - time.monotonic()
                if left <= 0:
                    break
                self._pause(min(left, period) if period else left)
                if period:
                    self._clock(min(first + int((time.monotonic() - wall0) * opt.rate * 1e9),
                                    t))
            if self.stop.is_set():
                break
            self._clock(t)
            pub = self.pubs[normalize_topic(c.topic)]
            before = self.replies
            pub.publish(raw)
            count += 1
            if self.lockstep and pub.topic_name == self.lockstep[0]:
                self._await_reply(before, t, first)
        if self.executor is not None:
            self.executor.remove_node(self.node)
            self.executor.shutdown(timeout_sec=1.0)
        how = 'stopped by a signal after' if self.stop.is_set() else 'done:'
        span = 0.0 if wall0 is None else time.monotonic() - wall0
        note = f', {self.missed} without a reply' if self.missed else ''
        self.info(f'{how} {count} message(s) in {span:.2f} s{note}')
        return count
