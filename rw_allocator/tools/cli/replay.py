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
``rw-allocator replay``: re-allocate the commands of a bag offline, into a new bag.

::

    rw-allocator replay IN_BAG OUT_BAG [--params-file FILE [--ignore-bag-config]] [--law l2]
                        [--compare] [--strict] [--allow-partial]

Without ``--params-file`` the configuration is the one the node published on ``~/config``
and the bag recorded; with one, its ``config_id`` must be the bag's (else exit 2, one line
naming both) unless ``--ignore-bag-config``.

No DDS and no rclpy (:mod:`rw_allocator.bag.replay`); rosbags is imported only when the
subcommand runs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, Dict, Sequence

from rw_allocator.allocation.laws import LAWS
from rw_allocator.bag.base import BagError, STORAGES
from rw_allocator.tools.cli.common import (
    add_node_argument, EXIT_DIFFERS, EXIT_INTERRUPTED, non_negative, PROG, unit_interval,
    UsageError, warn)
from rw_allocator.tools.cli.names import namespace


def add_replay_parser(subparsers: Any) -> argparse.ArgumentParser:
    """
    Register the ``replay`` subcommand.

    :param subparsers: the object ``ArgumentParser.add_subparsers()`` returned
    :return: the subcommand's parser (its default ``func`` is :func:`run_replay`)
    """
    p = subparsers.add_parser(
        'replay', help='re-allocate the commands of a bag offline, into a new bag',
        description='Re-allocate every recorded torque_command / momentum_command of a '
                    'rosbag2 bag with the recorded wheel speeds, offline and '
                    'deterministically, through the same allocation step the node runs (its '
                    'input rules: stamp checks, tach age, feed-forward timeout, wheel speed '
                    "targets, wheel_enabled and the node's own /parameter_events, "
                    'momentum-mode timer, wheel health monitor), each '
                    'stamped input at its header stamp, wheel speeds before a command stamped '
                    'at the same time. The configuration is the one the node published on '
                    '<node>/config, recorded in the bag, unless --params-file is given. '
                    'Writes a new bag with the inputs plus every output the node publishes '
                    '(wheel_torque_commands, wheel_commands, wheel_speed_commands in momentum '
                    'mode, allocation_status, allocation_fields, wheel_status, '
                    'commanded/achieved/unallocated_torque, /diagnostics, <node>/config, '
                    '<node>/wheel_bounds, <node>/wheel_health with health.mode on; not the '
                    'envelope markers). No DDS needed.')
    p.add_argument('input', metavar='INPUT_BAG', help='rosbag2 bag directory to replay')
    p.add_argument('output', metavar='OUTPUT_BAG',
                   help='bag directory to create (must not exist); written only when '
                        'complete')
    p.add_argument('--params-file', metavar='FILE',
                   help="ROS 2 parameter file of the node (default: the node's configuration "
                        'recorded in the bag, <node>/config; a bag without one needs this). '
                        'Its config_id must be that of the configuration in the bag')
    p.add_argument('--ignore-bag-config', action='store_true',
                   help='replay with --params-file even when its config_id differs from that '
                        'of the configuration in the bag (e.g. to try other wheels on the same '
                        'commands)')
    p.add_argument('--law', choices=LAWS, default=None,
                   help='allocation law (default: allocation_law of the configuration)')
    p.add_argument('--k', type=unit_interval, default=None, metavar='K',
                   help='blend factor in [0, 1] (default: blend_k of the configuration)')
    p.add_argument('--namespace', default='', metavar='NS', type=namespace,
                   help="the node's namespace in the bag (default: none, /torque_command)")
    p.add_argument('--storage', choices=STORAGES, default=None,
                   help='storage of the output bag (default: that of the input)')
    p.add_argument('--compare', action='store_true',
                   help='print, per output topic, how many messages paired by header stamp '
                        'with the ones recorded in the input bag, how many are on one side '
                        'only, and the largest |difference|. Exit status 1 when a difference '
                        'exceeds --tolerance or a recorded message has no replayed partner '
                        '(the reasons on one line on stderr), 0 when the replay reproduces the '
                        'recording, 2 for an error')
    p.add_argument('--tolerance', type=non_negative, default=0.0, metavar='TOL',
                   help='largest |difference| --compare accepts, in the unit of each topic '
                        '(default 0: bit for bit)')
    p.add_argument('--keep-recorded', action='store_true',
                   help='keep the outputs recorded in the input bag, renamed '
                        '/recorded/<topic> (default: left out, replaced by the replay)')
    p.add_argument('--strict', action='store_true',
                   help='fail on any warning about the bag (undecodable messages, topics '
                        'that cannot be copied, no wheel speeds)')
    p.add_argument('--allow-partial', action='store_true',
                   help='replay a damaged input bag as far as it reads: by default, '
                        'messages read that differ from what the bag says it holds '
                        '(metadata.yaml counts per topic, mcap CRCs and statistics, '
                        'message checksums) or a storage error part way through fail with '
                        'exit 2 and no output; with this flag they are a warning, and the '
                        'summary gives the partial counts (read N of M per topic)')
    p.add_argument('--json', action='store_true', help='print one JSON document instead')
    p.set_defaults(func=run_replay)
    add_node_argument(p)
    return p


def replay_json(result: Any, failures: Sequence[str] = ()) -> Dict[str, Any]:
    """
    Convert a replay result into the ``--json`` document (non-finite numbers as null).

    :param result: what :func:`rw_allocator.bag.replay.replay` returned
    :param failures: why ``--compare`` fails (:func:`~rw_allocator.bag.compare.compare_failures`)
    :return: a JSON-serializable document
    """
    def num(x: float) -> Any:
        return float(x) if math.isfinite(x) else None

    return {
        'input': str(result.input_path),
        'output': None if result.output_path is None else str(result.output_path),
        'config_id': result.config_id,
        'config_source': result.config_source,
        'node': result.node_name,
        'law': result.law,
        'storage': result.storage,
        'namespace': result.namespace,
        'torque_steps': result.torque_steps,
        'momentum_steps': result.momentum_steps,
        'counts': result.counts,
        'warnings': result.warnings,
        'rejected': result.rejected,
        'undecodable': result.undecodable,
        'read': result.read,
        'expected': result.expected,
        'damage': result.damage,
        'verified': result.verified,
        'stamp_lag': {'max_s': result.lag.max_ns * 1e-9, 'median_s': result.lag.median_ns * 1e-9,
                      'inputs': result.lag.count},
        'compare': [{'topic': r.topic, 'recorded': r.recorded, 'replayed': r.replayed,
                     'matched': r.matched, 'max_abs_diff': num(r.max_abs_diff),
                     'at_s': num(r.at_s), 'where': r.where, 'method': r.method,
                     'unit': r.unit, 'not_compared': list(r.skipped),
                     'recorded_only': r.recorded_only, 'replayed_only': r.replayed_only}
                    for r in result.compare],
        'compare_failures': list(failures),
    }


def _config(args: argparse.Namespace, replay: Any) -> Any:
    """
    Pick the configuration to replay with: the params file's, or the bag's with --law / --k.

    :param args: the parsed arguments
    :param replay: the :mod:`rw_allocator.bag.replay` module
    :return: the configuration, or None for the bag's unchanged
    :raises UsageError: a bad params file or override
    :raises BagError: --law / --k without a params file and the bag has no configuration
    """
    try:
        if args.params_file:
            return replay.load_replay_config(args.params_file, args.law, args.k,
                                             node_name=args.node, input_path=args.input,
                                             namespace=args.namespace)
        if args.law is None and args.k is None:
            return None
        bag = replay.read_bag_config(args.input, args.namespace)
        if bag is None:
            raise BagError(f'{args.input} has no <node>/config (recorded without the '
                           f"node's configuration): pass --params-file")
        return replay.with_overrides(bag.config, args.law, args.k)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def run_replay(args: argparse.Namespace) -> int:
    """
    Run ``rw-allocator replay``.

    :param args: the parsed arguments
    :return: exit status (0; 1 with ``--compare`` when the replay differs from the recording
        by more than ``--tolerance`` or a recorded answer has no replayed partner; 130 when
        interrupted: no output bag written)
    :raises UsageError: for a bad parameter file, ``--k`` without the blend law, a bad bag,
        a damaged input (without ``--allow-partial``), an output that does not verify
    """
    from rw_allocator.bag import compare, replay
    if args.ignore_bag_config and not args.params_file:
        raise UsageError('--ignore-bag-config needs --params-file (the configuration to use '
                         'instead of the one in the bag)')
    try:
        cfg = _config(args, replay)
        if cfg is not None and args.k is not None and cfg.law != 'blend':
            raise UsageError(f'--k applies to --law blend only, the law is {cfg.law!r}')
        result = replay.replay(args.input, args.output, cfg, namespace=args.namespace,
                               storage=args.storage, compare=args.compare, strict=args.strict,
                               keep_recorded=args.keep_recorded,
                               allow_partial=args.allow_partial,
                               ignore_bag_config=args.ignore_bag_config,
                               warn=None if args.json else warn)
    except BagError as exc:
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted, no output bag written', file=sys.stderr)
        return EXIT_INTERRUPTED
    failures = compare.compare_failures(result.compare, args.tolerance) if args.compare else []
    if args.json:
        print(json.dumps(replay_json(result, failures), indent=2))
    else:
        print(replay.format_summary(result))
        if args.compare:
            print(compare.format_compare(result.compare, result.input_path))
    if failures:
        print(f'{PROG}: compare: the replay differs from the recording: {"; ".join(failures)}',
              file=sys.stderr)
    return EXIT_DIFFERS if failures else 0
