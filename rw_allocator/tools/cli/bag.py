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
The bag subcommands of ``rw-allocator``: ``replay``, ``play`` and ``record``.

::

    rw-allocator replay IN_BAG OUT_BAG [--params-file FILE] [--law l2] [--compare]
    rw-allocator play IN_BAG [--rate R] [--topics T ...] [--wait-for-subscribers S]
    rw-allocator record OUT_BAG --topics T ... [--duration S] [--use-sim-time]

``replay`` runs offline (no DDS, no rclpy: :mod:`rw_allocator.bag`). ``play`` and ``record``
stand in for ``ros2 bag play`` / ``ros2 bag record`` (neither ros2cli nor rosbag2 is on
PyPI); they import rclpy inside their handlers, so ``replay`` and ``--help`` never load it.
Errors print one line, ``rw-allocator: error: ...``, and exit with 2; warnings print
``rw-allocator: warning: ...`` on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import signal
import sys
import threading
import time
from typing import Any, Dict, List, Optional

from rw_allocator.allocation.laws import LAWS

PROG = 'rw-allocator'

#: Exit status for an error in the arguments, the configuration or a bag.
EXIT_USAGE = 2

#: Storage plugins (:data:`rw_allocator.bag.STORAGES`; rosbags is imported only when needed).
STORAGES = ('mcap', 'sqlite3')

#: Exit status after Ctrl-C during ``replay`` (nothing written).
EXIT_INTERRUPTED = 130


class _Error(Exception):
    """A one-line error: exit status 2."""


def _error(text: str) -> int:
    print(f'{PROG}: error: {text}', file=sys.stderr)
    return EXIT_USAGE


def _warn(text: str) -> None:
    print(f'{PROG}: warning: {text}', file=sys.stderr, flush=True)


def _info(cmd: str, text: str) -> None:
    print(f'{PROG} {cmd}: {text}', flush=True)


def _positive(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text!r}')
    return x


def _non_negative(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None
    if not (math.isfinite(x) and x >= 0):
        raise argparse.ArgumentTypeError(f'must be a finite number >= 0, got {text!r}')
    return x


def _unit_interval(text: str) -> float:
    x = _non_negative(text)
    if x > 1.0:
        raise argparse.ArgumentTypeError(f'must be in [0, 1], got {text!r}')
    return x


def add_bag_parsers(subparsers) -> None:
    """
    Register the ``replay``, ``play`` and ``record`` subcommands.

    Each parser's default ``func`` is its handler (``func(args) -> exit status``).

    :param subparsers: the object ``ArgumentParser.add_subparsers()`` returned
    """
    rep = subparsers.add_parser(
        'replay', help='re-allocate the commands of a bag offline, into a new bag',
        description='Re-allocate every recorded torque_command / momentum_command of a '
                    'rosbag2 bag with the recorded wheel speeds, offline and '
                    'deterministically, through the same allocation step the node runs (its '
                    'input rules: stamp checks, tach age, feed-forward timeout, wheel_enabled '
                    "and the node's own /parameter_events, momentum-mode timer), each "
                    'stamped input at its header stamp, wheel speeds before a command stamped '
                    'at the same time. Writes a new bag with the inputs '
                    'plus wheel_torque_commands, wheel_speed_commands (momentum mode), '
                    'allocation_status and /diagnostics. No DDS needed.')
    rep.add_argument('input', metavar='INPUT_BAG', help='rosbag2 bag directory to replay')
    rep.add_argument('output', metavar='OUTPUT_BAG',
                     help='bag directory to create (must not exist); written only when '
                          'complete')
    rep.add_argument('--params-file', metavar='FILE',
                     help='ROS 2 parameter file of the node (default: the parameter '
                          'defaults, as a node started without one)')
    rep.add_argument('--law', choices=LAWS, default=None,
                     help='allocation law (default: allocation_law of --params-file)')
    rep.add_argument('--k', type=_unit_interval, default=None, metavar='K',
                     help='blend factor in [0, 1] (default: blend_k of --params-file)')
    rep.add_argument('--namespace', default='', metavar='NS',
                     help="the node's namespace in the bag (default: none, /torque_command)")
    rep.add_argument('--storage', choices=STORAGES, default=None,
                     help='storage of the output bag (default: that of the input)')
    rep.add_argument('--compare', action='store_true',
                     help='print, per output topic, how many messages matched the ones '
                          'recorded in the input bag and the largest |difference|')
    rep.add_argument('--keep-recorded', action='store_true',
                     help='keep the outputs recorded in the input bag, renamed '
                          '/recorded/<topic> (default: left out, replaced by the replay)')
    rep.add_argument('--strict', action='store_true',
                     help='fail on any warning about the bag (undecodable messages, topics '
                          'that cannot be copied, no wheel speeds)')
    rep.add_argument('--json', action='store_true', help='print one JSON document instead')
    rep.set_defaults(func=run_replay)

    play = subparsers.add_parser(
        'play', help="publish a bag's messages over DDS with their original timing",
        description="Publish a bag's messages over DDS with their original timing (scaled "
                    'by --rate), like ros2 bag play, so that a live node can be driven from '
                    'a bag. Publishes /clock at the bag times (for nodes with use_sim_time), '
                    'before every message and at --clock-rate in between.')
    play.add_argument('input', metavar='INPUT_BAG', help='rosbag2 bag directory')
    play.add_argument('--rate', type=_positive, default=1.0, metavar='R',
                      help='playback speed factor (default 1: real time)')
    play.add_argument('--topics', nargs='+', metavar='TOPIC',
                      help='play only these topics (default: all)')
    play.add_argument('--clock-rate', type=_non_negative, default=100.0, metavar='HZ',
                      help='also publish /clock at this wall-clock rate between messages '
                           '(default 100; 0: only before each message)')
    play.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    play.add_argument('--delay', type=_non_negative, default=0.0, metavar='S',
                      help='wait this long [s] before the first message, publishing /clock '
                           'at the start time (so sim-time nodes have a clock)')
    play.add_argument('--wait-for-subscribers', type=_non_negative, default=0.0,
                      metavar='S',
                      help='wait up to S seconds until every publisher (/clock included) '
                           'has a matched subscription')
    play.add_argument('--lockstep', metavar='IN_TOPIC:REPLY_TOPIC',
                      help='after each message on IN_TOPIC, wait for one message on '
                           'REPLY_TOPIC before going on (e.g. torque_command:'
                           'wheel_torque_commands): the node then takes every input in '
                           'bag order even when it or this player falls behind')
    play.add_argument('--lockstep-timeout', type=_positive, default=5.0, metavar='S',
                      help='longest wait for one reply [s] (default 5)')
    play.add_argument('--qos-depth', type=int, default=1000, metavar='N',
                      help='history depth of the publishers (default 1000, reliable)')
    play.set_defaults(func=run_play)

    rec = subparsers.add_parser(
        'record', help='record topics into a bag, like ros2 bag record',
        description='Subscribe to topics (each as soon as a publisher appears, with QoS '
                    'matching it) and record them into a rosbag2 bag, like ros2 bag record. '
                    'Stops on Ctrl-C, SIGTERM or after --duration; the bag appears at '
                    'OUTPUT_BAG, with its metadata.yaml, only when finished.')
    rec.add_argument('output', metavar='OUTPUT_BAG', help='bag directory to create')
    rec.add_argument('--topics', nargs='+', required=True, metavar='TOPIC',
                     help='topics to record')
    rec.add_argument('--storage', choices=STORAGES, default='mcap',
                     help='storage plugin (default mcap)')
    rec.add_argument('--duration', type=_positive, default=None, metavar='S',
                     help='stop after S seconds (wall clock)')
    rec.add_argument('--use-sim-time', action='store_true',
                     help='log times from /clock (messages that come before the first '
                          '/clock are logged at its time)')
    rec.add_argument('--progress', action='store_true',
                     help='print the message counts whenever they change (at most 5 per s)')
    rec.set_defaults(func=run_record)


# ---------------------------------------------------------------------- replay
def _replay_json(result: Any) -> Dict[str, Any]:
    def num(x):
        return float(x) if math.isfinite(x) else None

    return {
        'input': str(result.input_path),
        'output': None if result.output_path is None else str(result.output_path),
        'config_id': result.config_id,
        'law': result.law,
        'storage': result.storage,
        'namespace': result.namespace,
        'torque_steps': result.torque_steps,
        'momentum_steps': result.momentum_steps,
        'counts': result.counts,
        'warnings': result.warnings,
        'rejected': result.rejected,
        'undecodable': result.undecodable,
        'compare': [{'topic': r.topic, 'recorded': r.recorded, 'replayed': r.replayed,
                     'matched': r.matched, 'max_abs_diff': num(r.max_abs_diff),
                     'at_s': num(r.at_s), 'where': r.where, 'method': r.method,
                     'unit': r.unit, 'not_compared': list(r.skipped)}
                    for r in result.compare],
    }


def run_replay(args: argparse.Namespace) -> int:
    """
    Run ``rw-allocator replay``.

    :param args: the parsed arguments
    :return: exit status (0, 2 for an error, 130 when interrupted)
    """
    from rw_allocator.bag import compare, messages, replay
    try:
        cfg = replay.load_replay_config(args.params_file, args.law, args.k)
    except ValueError as exc:
        return _error(str(exc))
    if args.k is not None and cfg.law != 'blend':
        return _error(f'--k applies to --law blend only, the law is {cfg.law!r}')
    try:
        result = replay.replay(args.input, args.output, cfg, namespace=args.namespace,
                               storage=args.storage, compare=args.compare, strict=args.strict,
                               keep_recorded=args.keep_recorded,
                               warn=None if args.json else _warn)
    except messages.BagError as exc:
        return _error(str(exc))
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted, no output bag written', file=sys.stderr)
        return EXIT_INTERRUPTED
    if args.json:
        print(json.dumps(_replay_json(result), indent=2))
        return 0
    print(replay.format_summary(result))
    if args.compare:
        print(compare.format_compare(result.compare, result.input_path))
    return 0


# ---------------------------------------------------------------------- rclpy helpers
def message_class(msgtype: str):
    """
    Import the rclpy message class of a type name such as ``'std_msgs/msg/Float64MultiArray'``.

    :param msgtype: ``pkg/msg/Name``
    :return: the class
    :raises _Error: the package is not installed or has no such message
    """
    parts = msgtype.split('/')
    if len(parts) != 3 or not all(parts):
        raise _Error(f'not a message type name: {msgtype!r} (expected pkg/msg/Name)')
    try:
        from rosidl_runtime_py.utilities import get_message
    except ImportError:
        get_message = None
    try:
        if get_message is not None:
            return get_message(msgtype)
        return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])
    except (ImportError, AttributeError, ValueError):
        raise _Error(f'message type {msgtype} is not installed (its Python package '
                     f'{parts[0]} is missing or has no {parts[2]})') from None


def _qos_to_rclpy(profiles, depth: int):
    """Make publisher QoS for recorded offered profiles: reliable, durability as recorded."""
    from rw_allocator.bag import messages
    from rclpy.qos import (QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile,
                           QoSReliabilityPolicy)
    transient = bool(profiles) and all(
        p.durability == messages.QosDurability.TRANSIENT_LOCAL for p in profiles)
    return QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=QoSReliabilityPolicy.RELIABLE,
                      durability=(QoSDurabilityPolicy.TRANSIENT_LOCAL if transient
                                  else QoSDurabilityPolicy.VOLATILE))


def _qos_from_rclpy(qos) -> Any:
    """Convert an rclpy QoSProfile into a rosbags Qos record (for offered_qos_profiles)."""
    from rw_allocator.bag import messages

    def t(d):
        ns = int(d.nanoseconds)
        return messages.QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    try:
        return messages.Qos(messages.QosHistory(int(qos.history)), int(qos.depth),
                            messages.QosReliability(int(qos.reliability)),
                            messages.QosDurability(int(qos.durability)), t(qos.deadline),
                            t(qos.lifespan), messages.QosLiveliness(int(qos.liveliness)),
                            t(qos.liveliness_lease_duration),
                            bool(qos.avoid_ros_namespace_conventions))
    except (ValueError, TypeError, AttributeError):
        return messages.default_qos()


class _Stop:
    """SIGINT / SIGTERM set an event (handlers installed in the main thread)."""

    def __init__(self):
        self.event = threading.Event()
        self.signal: Optional[int] = None
        self._old = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handler)

    def _handler(self, signum, frame) -> None:
        self.signal = signum
        self.event.set()

    def restore(self) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _start_ros(name: str, sim_time: bool = False):
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.signals import SignalHandlerOptions
    context = rclpy.Context()
    rclpy.init(args=[], context=context, signal_handler_options=SignalHandlerOptions.NO)
    overrides = [Parameter('use_sim_time', value=True)] if sim_time else None
    node = rclpy.create_node(name, context=context, parameter_overrides=overrides,
                             start_parameter_services=False, enable_rosout=False)
    return context, node


def _stop_ros(context, node) -> None:
    try:
        if node is not None:
            node.destroy_node()
    finally:
        context.try_shutdown()


# ---------------------------------------------------------------------- play
def _parse_lockstep(text: str):
    from rw_allocator.bag import storage
    cmd, sep, reply = text.partition(':')
    if not sep or not cmd.strip() or not reply.strip():
        raise _Error(f'--lockstep takes IN_TOPIC:REPLY_TOPIC, got {text!r}')
    return storage._norm_topic(cmd.strip()), storage._norm_topic(reply.strip())


def run_play(args: argparse.Namespace) -> int:
    """
    Run ``rw-allocator play``.

    :param args: the parsed arguments
    :return: exit status (0, also when stopped by a signal; 2 for an error)
    """
    from rw_allocator.bag import messages, storage
    if args.qos_depth < 1:
        return _error(f'--qos-depth must be >= 1, got {args.qos_depth}')
    try:
        lockstep = _parse_lockstep(args.lockstep) if args.lockstep else None
        reader = storage.open_bag(args.input)
    except (_Error, messages.BagError) as exc:
        return _error(str(exc))
    stop = _Stop()
    context = node = None
    try:
        conns = _select(reader, args.topics)
        classes = {}
        for c in conns:
            topic = storage._norm_topic(c.topic)
            try:
                classes[topic] = message_class(c.msgtype)
            except _Error as exc:
                if args.topics:
                    raise
                _warn(f'not playing {topic}: {exc}')
        conns = [c for c in conns if storage._norm_topic(c.topic) in classes]
        if not conns:
            raise _Error(f'nothing to play in {args.input}')
        if lockstep and lockstep[0] not in classes:
            raise _Error(f'--lockstep: {lockstep[0]} is not among the played topics '
                         f'({", ".join(sorted(classes))})')
        has_clock = '/clock' in classes
        if has_clock and not args.no_clock:
            _info('play', 'the bag has /clock: playing it as recorded')
        context, node = _start_ros('rw_allocator_play')
        pubs = {}
        for c in conns:
            topic = storage._norm_topic(c.topic)
            if topic not in pubs:
                pubs[topic] = node.create_publisher(
                    classes[topic], topic,
                    _qos_to_rclpy(c.ext.offered_qos_profiles, args.qos_depth))
        clock_pub = None
        if not args.no_clock and not has_clock:
            from rosgraph_msgs.msg import Clock
            clock_pub = node.create_publisher(Clock, '/clock', _qos_to_rclpy([], 10))
        _Player(node, context, pubs, clock_pub, args, stop, lockstep).run(reader, conns)
    except (_Error, messages.BagError) as exc:
        return _error(str(exc))
    finally:
        stop.restore()
        reader.close()
        if context is not None:
            _stop_ros(context, node)
    return 0


def _select(reader, topics: Optional[List[str]]):
    from rw_allocator.bag import storage
    conns = list(reader.connections)
    if not topics:
        return conns
    wanted = {storage._norm_topic(t) for t in topics}
    have = {storage._norm_topic(c.topic) for c in conns}
    missing = sorted(wanted - have)
    if missing:
        raise _Error(f'{reader.path} has no topic(s) {", ".join(missing)} (topics: '
                     f'{", ".join(sorted(have)) or "none"})')
    return [c for c in conns if storage._norm_topic(c.topic) in wanted]


def _subscription_qos(node, topic: str, depth: int):
    """Subscription QoS that matches every publisher of a topic (as ros2 bag record does)."""
    from rclpy.qos import (QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile,
                           QoSReliabilityPolicy)
    infos = node.get_publishers_info_by_topic(topic)
    best_effort = any(int(i.qos_profile.reliability) == int(QoSReliabilityPolicy.BEST_EFFORT)
                      for i in infos)
    transient = bool(infos) and all(
        int(i.qos_profile.durability) == int(QoSDurabilityPolicy.TRANSIENT_LOCAL)
        for i in infos)
    qos = QoSProfile(
        history=QoSHistoryPolicy.KEEP_LAST, depth=depth,
        reliability=(QoSReliabilityPolicy.BEST_EFFORT if best_effort
                     else QoSReliabilityPolicy.RELIABLE),
        durability=(QoSDurabilityPolicy.TRANSIENT_LOCAL if transient
                    else QoSDurabilityPolicy.VOLATILE))
    return qos, infos


class _Player:
    """Publish a bag's messages on their (scaled) log times; optionally in lockstep."""

    def __init__(self, node, context, pubs, clock_pub, args, stop: _Stop, lockstep):
        self.node = node
        self.pubs = pubs
        self.clock_pub = clock_pub
        self.args = args
        self.stop = stop
        self.lockstep = lockstep
        self.replies = 0
        self.missed = 0
        self.reply_sub = None
        self.executor = None
        self.last_clock: Optional[int] = None
        if lockstep:
            from rclpy.executors import SingleThreadedExecutor
            self.executor = SingleThreadedExecutor(context=context)
            self.executor.add_node(node)

    def _pause(self, seconds: float) -> None:
        """Wait (spinning for lockstep replies), returning early on a stop signal."""
        if self.executor is None:
            self.stop.event.wait(max(seconds, 0.0))
            return
        end = time.monotonic() + seconds
        while not self.stop.event.is_set():
            left = end - time.monotonic()
            if left <= 0:
                break
            self.executor.spin_once(timeout_sec=min(left, 0.01))

    def _on_reply(self, data: bytes) -> None:
        self.replies += 1

    def _prepare(self) -> None:
        """Wait for subscribers (--wait-for-subscribers) and the lockstep reply topic."""
        args = self.args
        start = time.monotonic()
        limit = max(args.wait_for_subscribers, args.lockstep_timeout if self.lockstep else 0)
        everything = list(self.pubs.values()) + (
            [self.clock_pub] if self.clock_pub is not None else [])
        while not self.stop.event.is_set():
            waited = time.monotonic() - start
            if self.lockstep and self.reply_sub is None:
                graph = dict(self.node.get_topic_names_and_types())
                types = graph.get(self.lockstep[1])
                if types:
                    qos, _ = _subscription_qos(self.node, self.lockstep[1], 1000)
                    self.reply_sub = self.node.create_subscription(
                        message_class(types[0]), self.lockstep[1], self._on_reply, qos,
                        raw=True)
            lonely = []
            if waited < args.wait_for_subscribers:
                lonely = [p.topic_name for p in everything if p.get_subscription_count() < 1]
            unmatched = self.lockstep is not None and (
                self.reply_sub is None or self.reply_sub.get_publisher_count() < 1)
            if not lonely and not unmatched:
                break
            if waited >= limit:
                if lonely:
                    _warn(f'no subscriber after {args.wait_for_subscribers:g} s on: '
                          f'{", ".join(lonely)}; playing anyway')
                if unmatched:
                    raise _Error(f'--lockstep: nobody publishes {self.lockstep[1]} '
                                 f'(waited {limit:g} s)')
                break
            self._pause(0.02)

    def _clock(self, t_ns: int, force: bool = False) -> None:
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock
        if self.clock_pub is None:
            return
        if not force and self.last_clock is not None and t_ns <= self.last_clock:
            return
        self.clock_pub.publish(Clock(clock=Time(sec=t_ns // 1_000_000_000,
                                                nanosec=t_ns % 1_000_000_000)))
        self.last_clock = t_ns

    def _await_reply(self, before: int, t_ns: int, first_ns: int) -> None:
        end = time.monotonic() + self.args.lockstep_timeout
        while self.replies <= before and not self.stop.event.is_set():
            left = end - time.monotonic()
            if left <= 0:
                self.missed += 1
                if self.missed == 1:
                    _warn(f'--lockstep: no {self.lockstep[1]} within '
                          f'{self.args.lockstep_timeout:g} s of the {self.lockstep[0]} at '
                          f'{(t_ns - first_ns) * 1e-9:.3f} s; going on')
                return
            self.executor.spin_once(timeout_sec=min(left, 0.01))

    def run(self, reader, conns) -> None:
        """Play the messages of ``conns`` in log-time order."""
        from rw_allocator.bag import storage
        args = self.args
        self._prepare()
        period = 1.0 / args.clock_rate if args.clock_rate > 0 else None
        first = wall0 = None
        count = 0
        for c, t, raw in storage.iter_messages(reader, conns):
            if self.stop.event.is_set():
                break
            if first is None:
                first = t
                what = ', publishing /clock' if self.clock_pub else ''
                if self.lockstep:
                    what += f', in lockstep {self.lockstep[0]} -> {self.lockstep[1]}'
                _info('play', f'playing {len(self.pubs)} topic(s) from {args.input} at rate '
                              f'{args.rate:g}{what}')
                self._clock(t)
                end = time.monotonic() + args.delay
                while not self.stop.event.is_set() and time.monotonic() < end:
                    self._pause(min(period or args.delay, end - time.monotonic()))
                    self._clock(t, force=True)      # a clock for late subscribers
                wall0 = time.monotonic()
            target = wall0 + (t - first) * 1e-9 / args.rate
            while not self.stop.event.is_set():
                left = target - time.monotonic()
                if left <= 0:
                    break
                self._pause(min(left, period) if period else left)
                if period:
                    self._clock(min(first + int((time.monotonic() - wall0) * args.rate * 1e9),
                                    t))
            if self.stop.event.is_set():
                break
            self._clock(t)
            topic = storage._norm_topic(c.topic)
            before = self.replies
            self.pubs[topic].publish(raw)
            count += 1
            if self.lockstep and topic == self.lockstep[0]:
                self._await_reply(before, t, first)
        if self.executor is not None:
            self.executor.remove_node(self.node)
            self.executor.shutdown(timeout_sec=1.0)
        how = 'stopped by a signal after' if self.stop.event.is_set() else 'done:'
        span = 0.0 if wall0 is None else time.monotonic() - wall0
        note = f', {self.missed} without a reply' if self.missed else ''
        _info('play', f'{how} {count} message(s) in {span:.2f} s{note}')


# ---------------------------------------------------------------------- record
def run_record(args: argparse.Namespace) -> int:
    """
    Run ``rw-allocator record``.

    :param args: the parsed arguments
    :return: exit status (0 when stopped by a signal or --duration; 2 for an error)
    """
    from rw_allocator.bag import messages, storage
    topics = []
    for t in args.topics:
        name = storage._norm_topic(t.strip())
        if name not in topics:
            topics.append(name)
    try:
        writer = storage.BagWriter(args.output, args.storage)
    except messages.BagError as exc:
        return _error(str(exc))
    stop = _Stop()
    context = node = None
    try:
        context, node = _start_ros('rw_allocator_record', args.use_sim_time)
        stats = _record(node, context, writer, topics, args, stop)
        subs = stats.pop('_subs')
        for s in subs:
            node.destroy_subscription(s)
        writer.commit()
    except BaseException as exc:
        writer.abort()
        if isinstance(exc, messages.BagError):
            return _error(str(exc))
        if isinstance(exc, Exception) and not isinstance(exc, KeyboardInterrupt):
            return _error(f'recording failed, no bag written: {type(exc).__name__}: {exc}')
        raise
    finally:
        stop.restore()
        if context is not None:
            _stop_ros(context, node)
    counts = ', '.join(f'{t} {n}' for t, n in writer.counts.items()) or 'nothing'
    _info('record', f'wrote {args.output} ({args.storage}): {counts}')
    for t in topics:
        if t not in writer.counts:
            _warn(f'{t} was never published: not in the bag')
    if stats['before_clock']:
        _warn(f'{stats["before_clock"]} message(s) arrived before the first /clock: logged at '
              f'the time of the first /clock (--use-sim-time)')
    if stats['unclocked']:
        _warn(f'{stats["unclocked"]} message(s) arrived but no /clock ever did: not recorded '
              f'(--use-sim-time)')
    return 0


def _record(node, context, writer: Any, topics: List[str], args,
            stop: _Stop) -> Dict[str, Any]:
    from rclpy.executors import SingleThreadedExecutor
    from rw_allocator.bag import messages
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    subs: Dict[str, Any] = {}
    skipped: Dict[str, str] = {}
    stats = {'before_clock': 0, 'unclocked': 0, '_subs': []}
    early: List[tuple] = []                     # (topic, type, bytes) before the first /clock
    start = time.monotonic()
    next_discovery = 0.0
    ready = False
    last_progress = 0.0
    shown: Dict[str, int] = {}

    def callback(topic: str, msgtype: str):
        def on_message(data: bytes) -> None:
            t = node.get_clock().now().nanoseconds
            try:
                data = messages.normalize_cdr(data, msgtype)
            except messages.MessageError:
                pass                            # keep rclpy's bytes as they came
            if args.use_sim_time and t == 0:    # no /clock yet: log it at the first one
                early.append((topic, msgtype, data))
                return
            flush(t)
            writer.write(topic, msgtype, t, data)
        return on_message

    def flush(t: int) -> None:
        if early:
            stats['before_clock'] += len(early)
            for topic, msgtype, data in early:
                writer.write(topic, msgtype, t, data)
            early.clear()

    try:
        while not stop.event.is_set():
            now = time.monotonic()
            if args.duration is not None and now - start >= args.duration:
                break
            if now >= next_discovery and len(subs) + len(skipped) < len(topics):
                next_discovery = now + 0.05
                graph = dict(node.get_topic_names_and_types())
                for topic in topics:
                    if topic in subs or topic in skipped or topic not in graph:
                        continue
                    types = graph[topic]
                    msgtype = types[0]
                    if len(types) > 1:
                        _warn(f'{topic} is published with several types {types}: recording '
                              f'{msgtype}')
                    if not messages.known_type(msgtype):
                        skipped[topic] = msgtype
                        _warn(f'not recording {topic}: type {msgtype} is not in the Kilted '
                              f'type store')
                        continue
                    try:
                        cls = message_class(msgtype)
                    except _Error as exc:
                        skipped[topic] = msgtype
                        _warn(f'not recording {topic}: {exc}')
                        continue
                    qos, infos = _subscription_qos(node, topic, 1000)
                    offered = [_qos_from_rclpy(i.qos_profile) for i in infos[:1]]
                    writer.add_topic(topic, msgtype, qos=offered or [messages.default_qos()])
                    subs[topic] = node.create_subscription(
                        cls, topic, callback(topic, msgtype), qos, raw=True)
                    stats['_subs'].append(subs[topic])
                    _info('record', f'subscribed to {topic} [{msgtype}]')
            if not ready and len(subs) + len(skipped) == len(topics) and all(
                    s.get_publisher_count() > 0 for s in subs.values()):
                ready = True
                _info('record', f'ready: recording {len(subs)} topic(s) into {args.output}')
            executor.spin_once(timeout_sec=0.02)
            if early and node.get_clock().now().nanoseconds:
                flush(node.get_clock().now().nanoseconds)
            if args.progress and shown != writer.counts and now - last_progress >= 0.2:
                shown = dict(writer.counts)
                last_progress = now
                _info('record', 'recorded ' + ' '.join(f'{t}={n}' for t, n in shown.items()))
    finally:
        executor.remove_node(node)
        executor.shutdown(timeout_sec=1.0)
    stats['unclocked'] = len(early)
    if args.progress:
        _info('record', 'recorded ' + ' '.join(f'{t}={n}' for t, n in writer.counts.items()))
    return stats
