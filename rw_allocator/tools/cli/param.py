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
``rw-allocator param``: a running node's parameters, like ``ros2 param`` (not on PyPI).

::

    rw-allocator param list NODE [PREFIX ...] [--types]
    rw-allocator param get NODE NAME [NAME ...] [--json]
    rw-allocator param set NODE NAME VALUE [NAME VALUE ...]
    rw-allocator param set-atomic NODE NAME VALUE [NAME VALUE ...]
    rw-allocator param dump NODE [--output FILE]

Exit status 0 when done, 1 when the node refused a change (its reason, verbatim, on one
line), 2 for bad arguments, a node that is not found or does not answer in time. The rclpy
side is :mod:`rw_allocator.ros.param_tool`, imported only when the subcommand runs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from rw_allocator.tools.cli.common import (
    MAX_WAIT_S, Parser, positive, refused, UsageError, within)
from rw_allocator.tools.cli.names import node_name

#: What each action of ``param`` does (its help).
ACTIONS = {
    'list': 'list the parameter names (optionally under prefixes)',
    'get': 'print parameter values, one "name: value" line each (YAML)',
    'set': 'set parameters one by one (set_parameters): each is accepted or refused alone',
    'set-atomic': 'set parameters all together or none (set_parameters_atomically)',
    'dump': 'print every parameter as a params file keyed /**: (loadable with --params-file)',
}


def add_service_options(p: argparse.ArgumentParser) -> None:
    """
    Add the options every service-calling subcommand shares: the node and the timeouts.

    :param p: a subcommand's parser
    """
    p.add_argument('node', metavar='NODE', type=node_name,
                   help='the node, with its namespace (e.g. /sc1/allocator_node)')
    p.add_argument('--timeout', type=positive, default=5.0, metavar='S',
                   help="longest wait for the node's services to appear [s] (default 5)")
    p.add_argument('--call-timeout', type=positive, default=10.0, metavar='S',
                   help='longest wait for one answer [s] (default 10)')


def add_param_parser(subparsers: Any) -> argparse.ArgumentParser:
    """
    Register the ``param`` subcommand and its actions.

    :param subparsers: the object ``ArgumentParser.add_subparsers()`` returned
    :return: the subcommand's parser
    """
    p = subparsers.add_parser(
        'param', help="list, get, set or dump a running node's parameters",
        description="A running node's parameters over the standard rcl_interfaces "
                    'services, like ros2 param. VALUE is YAML (0.5, [1, 0, 0], true, linf) '
                    "converted to the parameter's declared type. Exit status: 0 done, 1 "
                    'refused by the node (its reason on one line), 2 bad arguments or node '
                    'not found.')
    actions = p.add_subparsers(dest='action', metavar='ACTION', parser_class=Parser)
    actions.required = True
    for name, text in ACTIONS.items():
        a = actions.add_parser(name, help=text, description=text[0].upper() + text[1:] + '.')
        add_service_options(a)
        if name == 'list':
            a.add_argument('prefixes', nargs='*', metavar='PREFIX',
                           help='only parameters under these prefixes (e.g. qos)')
            a.add_argument('--types', action='store_true', help='print each type too')
        elif name == 'get':
            a.add_argument('names', nargs='+', metavar='NAME', help='parameter names')
            a.add_argument('--json', action='store_true', help='print one JSON object')
        elif name == 'dump':
            a.add_argument('--output', metavar='FILE', help='write the file (default: print)')
        else:
            a.add_argument('pairs', nargs='+', metavar='NAME VALUE',
                           help='parameter names and values, in pairs')
        a.set_defaults(func=run_param)
    return p


def check_service_options(args: argparse.Namespace) -> None:
    """
    Refuse timeouts longer than :data:`~rw_allocator.tools.cli.common.MAX_WAIT_S`.

    :param args: the parsed arguments of a subcommand with :func:`add_service_options`
    :raises UsageError: a timeout out of range
    """
    within('--timeout', args.timeout, 0.0, MAX_WAIT_S)
    within('--call-timeout', args.call_timeout, 0.0, MAX_WAIT_S)


def run_param(args: argparse.Namespace) -> int:
    """
    Run ``rw-allocator param ACTION``.

    :param args: the parsed arguments
    :return: exit status 0, or 1 when the node refused a change
    :raises UsageError: bad arguments, node not found, no answer in time, unknown parameter
    """
    check_service_options(args)
    from rw_allocator.ros import param_tool
    try:
        pairs = (param_tool.name_value_pairs(args.pairs)
                 if args.action in ('set', 'set-atomic') else [])
        with param_tool.ParamTool(args.node, discovery_timeout_s=args.timeout,
                                  call_timeout_s=args.call_timeout) as tool:
            return _act(tool, args, pairs)
    except param_tool.Refused as exc:
        return refused(param_tool.absolute_node_name(args.node), str(exc))
    except param_tool.ToolError as exc:
        raise UsageError(str(exc)) from None


def _act(tool: Any, args: argparse.Namespace, pairs: Any) -> int:
    """Do one action with a connected tool."""
    from rw_allocator.ros.param_tool import format_value, Refused, TYPE_NAMES
    if args.action == 'list':
        names = tool.names(args.prefixes)
        types = tool.types(names) if args.types else {}
        for n in names:
            print(f'{n}  ({TYPE_NAMES.get(types[n], "?")})' if args.types else n)
    elif args.action == 'get':
        values = tool.get(args.names)
        if args.json:
            print(json.dumps(values, indent=2))
        for n, v in ({} if args.json else values).items():
            print(f'{n}: {format_value(v)}')
    elif args.action == 'set':
        status = 0
        for name, ok, reason in tool.set_each(pairs):
            if ok:
                print(f'set {name}')
            else:
                status = refused(tool.target, f'{name}: {reason}')
        return status
    elif args.action == 'set-atomic':
        ok, reason = tool.set_atomically(pairs)
        if not ok:
            raise Refused(reason)
        print(f'set {", ".join(n for n, _ in pairs)} (atomically)')
    else:
        text = tool.dump()
        if args.output:
            try:
                Path(args.output).write_text(text, encoding='utf-8')
            except OSError as exc:
                raise UsageError(f'cannot write {args.output}: {exc.strerror}') from None
        else:
            print(text, end='')
    return 0
