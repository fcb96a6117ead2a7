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
``rw-allocator play``: publish a bag's messages over DDS with their recorded timing.

::

    rw-allocator play IN_BAG [--rate R] [--topics T ...] [--wait-for-subscribers S]
                      [--remap FROM:=TO ...] [--namespace NS]

Stands in for ``ros2 bag play`` (neither ros2cli nor rosbag2 is on PyPI). The DDS side is
:mod:`rw_allocator.ros.bag_player`, imported only when the subcommand runs, so that
``--help`` and the other subcommands never load rclpy.
"""

from __future__ import annotations

import argparse
from typing import Any, Dict, Optional, Sequence, Tuple

from rw_allocator.bag.base import BagError, normalize_topic
from rw_allocator.tools.cli.common import (
    info, MAX_WAIT_S, non_negative, positive, UsageError, warn, within)
from rw_allocator.tools.cli.names import namespace, topic_name

#: The playback speed factors ``--rate`` takes (slower or faster than this is a mistake).
RATES = (1e-3, 1e3)

#: The fastest ``--clock-rate`` [Hz].
MAX_CLOCK_RATE_HZ = 10_000.0

#: The deepest publisher history ``--qos-depth`` takes.
MAX_QOS_DEPTH = 100_000


def add_play_parser(subparsers: Any) -> argparse.ArgumentParser:
    """
    Register the ``play`` subcommand.

    :param subparsers: the object ``ArgumentParser.add_subparsers()`` returned
    :return: the subcommand's parser (its default ``func`` is :func:`run_play`)
    """
    p = subparsers.add_parser(
        'play', help="publish a bag's messages over DDS with their original timing",
        description="Publish a bag's messages over DDS with their original timing (scaled "
                    'by --rate), like ros2 bag play, so that a live node can be driven from '
                    'a bag. Publishes /clock at the bag times (for nodes with use_sim_time), '
                    'before every message and at --clock-rate in between.')
    p.add_argument('input', metavar='INPUT_BAG', help='rosbag2 bag directory')
    p.add_argument('--rate', type=positive, default=1.0, metavar='R',
                   help=f'playback speed factor in [{RATES[0]:g}, {RATES[1]:g}] (default 1: '
                        f'real time)')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', type=topic_name,
                   help='play only these topics (default: all)')
    p.add_argument('--clock-rate', type=non_negative, default=100.0, metavar='HZ',
                   help='also publish /clock at this wall-clock rate between messages, at '
                        f'most {MAX_CLOCK_RATE_HZ:g} (default 100; 0: only before each message)')
    p.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    p.add_argument('--delay', type=non_negative, default=0.0, metavar='S',
                   help='wait this long [s] before the first message, publishing /clock '
                        'at the start time (so sim-time nodes have a clock)')
    p.add_argument('--wait-for-subscribers', type=non_negative, default=0.0, metavar='S',
                   help='wait up to S seconds until every publisher (/clock included) '
                        'has a matched subscription')
    p.add_argument('--subscribers', type=int, default=1, metavar='N',
                   help='with --wait-for-subscribers: the matched subscriptions each bag '
                        'topic waits for (e.g. 2: the node and a recorder; /clock: one)')
    p.add_argument('--lockstep', metavar='IN_TOPIC:REPLY_TOPIC',
                   help='after each message on IN_TOPIC, wait for one message on '
                        'REPLY_TOPIC before going on (e.g. torque_command:'
                        'wheel_torque_commands, names as published): the node then takes '
                        'every input in bag order even when it or this player falls behind')
    p.add_argument('--lockstep-timeout', type=positive, default=5.0, metavar='S',
                   help='longest wait for one reply [s] (default 5)')
    p.add_argument('--qos-depth', type=int, default=1000, metavar='N',
                   help=f'history depth of the publishers, 1 to {MAX_QOS_DEPTH} (default 1000, '
                        'reliable)')
    p.add_argument('--remap', action='append', metavar='FROM:=TO',
                   help="publish the bag's topic FROM as TO (repeatable; a relative TO is "
                        'in --namespace; wins over --namespace for that topic)')
    p.add_argument('--namespace', default='', metavar='NS', type=namespace,
                   help="publish the bag's topics under NS (/torque_command as "
                        '/NS/torque_command), e.g. to drive a node started with '
                        '-r __ns:=/NS; /clock, /parameter_events, /rosout, /diagnostics, '
                        '/tf and /tf_static stay global. Relative --lockstep names are in NS')
    p.set_defaults(func=run_play)
    return p


def parse_lockstep(text: str) -> Tuple[str, str]:
    """
    Parse ``--lockstep IN_TOPIC:REPLY_TOPIC``.

    :param text: the argument
    :return: the two topics as given (relative ones are resolved in ``--namespace``)
    :raises UsageError: not two non-empty names separated by ``:``
    """
    cmd, sep, reply = text.partition(':')
    if not sep or not cmd.strip() or not reply.strip():
        raise UsageError(f'--lockstep takes IN_TOPIC:REPLY_TOPIC, got {text!r}')
    return _topic('--lockstep', cmd), _topic('--lockstep', reply)


def _topic(option: str, text: str) -> str:
    """Check a topic name given inside an option's value."""
    try:
        return topic_name(text)
    except argparse.ArgumentTypeError as exc:
        raise UsageError(f'{option}: {exc}') from None


def parse_remaps(items: Optional[Sequence[str]]) -> Dict[str, str]:
    """
    Parse ``--remap FROM:=TO`` arguments.

    :param items: the arguments (None: none)
    :return: {bag topic (absolute): published name (as given)}
    :raises UsageError: not ``FROM:=TO`` with two names, or one FROM remapped twice
    """
    remap: Dict[str, str] = {}
    for text in items or ():
        src, sep, dst = text.partition(':=')
        src, dst = src.strip(), dst.strip()
        if not sep or not src or not dst or dst.endswith('/'):
            raise UsageError(f'--remap takes FROM:=TO, got {text!r}')
        src, dst = normalize_topic(_topic('--remap', src)), _topic('--remap', dst)
        if src in remap and remap[src] != dst:
            raise UsageError(f'--remap: {src} remapped twice ({remap[src]}, {dst})')
        remap[src] = dst
    return remap


def run_play(args: argparse.Namespace) -> int:
    """
    Run ``rw-allocator play``.

    :param args: the parsed arguments
    :return: exit status 0, also when stopped by a signal
    :raises UsageError: for a bad argument or bag, or a lockstep reply nobody publishes
    """
    if not 1 <= args.qos_depth <= MAX_QOS_DEPTH:
        raise UsageError(f'--qos-depth must be >= 1, got {args.qos_depth}' if args.qos_depth < 1
                         else f'--qos-depth must be <= {MAX_QOS_DEPTH}, got {args.qos_depth}')
    within('--rate', args.rate, *RATES)
    within('--subscribers', args.subscribers, 1, 1000)
    within('--clock-rate', args.clock_rate, 0.0, MAX_CLOCK_RATE_HZ)
    for option in ('delay', 'wait_for_subscribers', 'lockstep_timeout'):
        within('--' + option.replace('_', '-'), getattr(args, option), 0.0, MAX_WAIT_S)
    lockstep = parse_lockstep(args.lockstep) if args.lockstep else None
    remap = parse_remaps(args.remap)
    from rw_allocator.ros.bag_player import play, PlayError, PlayOptions
    options = PlayOptions(
        rate=args.rate, topics=args.topics, clock=not args.no_clock,
        clock_rate_hz=args.clock_rate, delay_s=args.delay,
        wait_for_subscribers_s=args.wait_for_subscribers, subscribers=args.subscribers,
        lockstep=lockstep,
        lockstep_timeout_s=args.lockstep_timeout, qos_depth=args.qos_depth, remap=remap,
        namespace=args.namespace)
    try:
        play(args.input, options, lambda text: info('play', text), warn)
    except (BagError, PlayError) as exc:
        raise UsageError(str(exc)) from None
    return 0
