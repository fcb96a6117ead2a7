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
``rw-allocator record``: record topics into a rosbag2 bag, like ``ros2 bag record``.

::

    rw-allocator record OUT_BAG --topics T ... [--duration S] [--use-sim-time]
    rw-allocator record OUT_BAG --node /sc1/allocator_node [--topics T ...]
    rw-allocator record OUT_BAG --all | --regex RE

The bag is written atomically (:class:`rw_allocator.bag.storage.BagWriter`): it appears at
OUTPUT_BAG, with its metadata.yaml, only when finished and read back whole (every topic's
count as written, mcap CRCs valid). The DDS side is
:mod:`rw_allocator.ros.bag_recorder`, imported only when the subcommand runs.
"""

from __future__ import annotations

import argparse
import re
from typing import Any, List, Sequence, Tuple

from rw_allocator.bag.base import BagError, normalize_topic, STORAGES
from rw_allocator.runtime import topics as node_topics
from rw_allocator.tools.cli.common import info, MAX_WAIT_S, positive, UsageError, warn, within
from rw_allocator.tools.cli.names import node_name, topic_name


def add_record_parser(subparsers: Any) -> argparse.ArgumentParser:
    """
    Register the ``record`` subcommand.

    :param subparsers: the object ``ArgumentParser.add_subparsers()`` returned
    :return: the subcommand's parser (its default ``func`` is :func:`run_record`)
    """
    p = subparsers.add_parser(
        'record', help='record topics into a bag, like ros2 bag record',
        description='Subscribe to topics (each as soon as a publisher appears, with QoS '
                    'matching it) and record them into a rosbag2 bag, like ros2 bag record. '
                    'Stops on Ctrl-C, SIGTERM or after --duration; the bag appears at '
                    'OUTPUT_BAG, with its metadata.yaml, only when finished and read back '
                    'whole (per-topic counts as written, mcap CRCs valid; else exit 2). '
                    'Latched (transient local) topics such as the ~/config of a node are '
                    'recorded with a transient-local subscription: their last message is '
                    'in the bag even if it was published before the recording started.')
    p.add_argument('output', metavar='OUTPUT_BAG', help='bag directory to create')
    p.add_argument('--topics', nargs='+', default=[], metavar='TOPIC', type=topic_name,
                   help='topics to record')
    p.add_argument('--node', action='append', default=[], metavar='NODE', type=node_name,
                   help='record every topic of an allocator node (repeatable): its inputs '
                        'and outputs in its namespace, /diagnostics, /parameter_events and '
                        'its latched NODE/config and NODE/envelope_markers (what replay '
                        'needs to run without a params file)')
    p.add_argument('--all', action='store_true',
                   help='record every topic, those there within the first second and those '
                        'that appear later')
    p.add_argument('--regex', metavar='RE',
                   help='record every topic whose name matches the Python regular '
                        'expression RE (re.search), as they appear')
    p.add_argument('--storage', choices=STORAGES, default='mcap',
                   help='storage plugin (default mcap)')
    p.add_argument('--duration', type=positive, default=None, metavar='S',
                   help='stop after S seconds (wall clock)')
    p.add_argument('--use-sim-time', action='store_true',
                   help='log times from /clock (messages that come before the first '
                        '/clock are logged at its time)')
    p.add_argument('--progress', action='store_true',
                   help='print the message counts whenever they change (at most 5 per s)')
    p.set_defaults(func=run_record)
    return p


def _unique_topics(topics: Sequence[str]) -> List[str]:
    """Make the names absolute and drop repeats, keeping the order."""
    names: List[str] = []
    for t in topics:
        name = normalize_topic(t.strip())
        if name not in names:
            names.append(name)
    return names


def node_topics_of(node: str) -> Tuple[List[str], List[str]]:
    """
    List the topics of an allocator node: what it publishes, and its inputs.

    :param node: the node, e.g. ``/sc1/allocator_node``
    :return: (its outputs and latched private topics, which it publishes as soon as it is
        active; its inputs and ``/parameter_events``, which may have no publisher yet), as
        absolute names
    :raises UsageError: not a node name
    """
    fqn = normalize_topic(node.strip().rstrip('/'))
    if fqn == '/':
        raise UsageError(f'--node takes a node name (e.g. /sc1/allocator_node), got {node!r}')
    ns = fqn.rsplit('/', 1)[0]

    def absolute(names: Sequence[str]) -> List[str]:
        return [t if t.startswith('/') else f'{ns}/{t}' for t in names]

    outputs = absolute(list(node_topics.OUTPUT_TOPICS))
    outputs += [node_topics.private(fqn, t) for t in node_topics.PRIVATE_OUTPUT_TOPICS]
    return outputs, absolute(list(node_topics.INPUT_TOPICS)) + [node_topics.PARAMETER_EVENTS]


def run_record(args: argparse.Namespace) -> int:
    """
    Run ``rw-allocator record``.

    :param args: the parsed arguments
    :return: exit status 0 when stopped by a signal or --duration
    :raises UsageError: the bag cannot be created, or recording failed (no bag is written),
        or the bag does not read back as written (counts per topic, CRCs: kept as
        ``OUTPUT_BAG.unverified``)
    """
    if args.duration is not None:
        within('--duration', args.duration, 0.0, 366 * MAX_WAIT_S)
    named = _unique_topics(args.topics)
    of_nodes = [node_topics_of(n) for n in args.node]
    required = _unique_topics([*named, *(t for out, _ in of_nodes for t in out)])
    optional = _unique_topics([t for _, inputs in of_nodes for t in inputs])
    configs = [t for t in required if t.endswith('/' + node_topics.CONFIG)]
    if not required and not args.all and args.regex is None:
        raise UsageError('nothing to record: give --topics, --node, --all or --regex')
    try:
        re.compile(args.regex or '')
    except re.error as exc:
        raise UsageError(f'--regex {args.regex!r} is not a regular expression: {exc}') from None
    from rw_allocator.bag.storage import BagWriter
    from rw_allocator.ros.bag_recorder import record, TopicFilter
    wanted = TopicFilter.of(required, optional, args.all, args.regex)
    try:
        with BagWriter(args.output, args.storage) as writer:    # aborted on an exception
            stats = record(writer, wanted, lambda text: info('record', text), warn,
                           duration_s=args.duration, use_sim_time=args.use_sim_time,
                           progress=args.progress)
    except BagError as exc:
        raise UsageError(str(exc)) from None
    except Exception as exc:
        raise UsageError(f'recording failed, no bag written: {type(exc).__name__}: '
                         f'{exc}') from None
    keep = stats.keep_up
    if keep.lost_total:
        warn(f"the recorder could not keep up: {keep.describe()} (in the bag's custom_data)")
    else:
        info('record', f'kept up: {keep.describe()}')
    counts = ', '.join(f'{t} {n}' for t, n in writer.counts.items()) or 'nothing'
    info('record', f'wrote {args.output} ({args.storage}): {counts}')
    info('record', f'verified {args.output}: {writer.verified}')
    for t in named:
        if t not in writer.counts:
            warn(f'{t} was never published: not in the bag')
    for t in configs:
        if not writer.counts.get(t) and t not in named:
            warn(f'{t} was never published: replay of this bag needs --params-file')
    if stats.before_clock:
        warn(f'{stats.before_clock} message(s) arrived before the first /clock: logged at '
             f'the time of the first /clock (--use-sim-time)')
    if stats.unclocked:
        warn(f'{stats.unclocked} message(s) arrived but no /clock ever did: not recorded '
             f'(--use-sim-time)')
    return 0
