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
``rw-allocator lifecycle``: a managed node's state, like ``ros2 lifecycle`` (not on PyPI).

::

    rw-allocator lifecycle NODE get
    rw-allocator lifecycle NODE list
    rw-allocator lifecycle NODE configure|activate|deactivate|cleanup|shutdown

Exit status 0 when done, 1 when the node refused the transition (not offered in its state,
or its callback failed: the node's logged reason on one line), 2 for bad arguments or a node
that is not found or does not answer in time. The rclpy side is
:mod:`rw_allocator.ros.lifecycle_tool`, imported only when the subcommand runs.
"""

from __future__ import annotations

import argparse
from typing import Any

from rw_allocator.tools.cli.common import refused, UsageError
from rw_allocator.tools.cli.param import add_service_options, check_service_options

#: The actions of ``lifecycle``: reading the state, then the transitions.
ACTIONS = ('get', 'list', 'configure', 'activate', 'deactivate', 'cleanup', 'shutdown')


def add_lifecycle_parser(subparsers: Any) -> argparse.ArgumentParser:
    """
    Register the ``lifecycle`` subcommand.

    :param subparsers: the object ``ArgumentParser.add_subparsers()`` returned
    :return: the subcommand's parser (its default ``func`` is :func:`run_lifecycle`)
    """
    p = subparsers.add_parser(
        'lifecycle', help="get or change a managed node's lifecycle state",
        description="Get or change a managed (lifecycle) node's state over the standard "
                    'lifecycle_msgs services, like ros2 lifecycle: get prints the state, '
                    'list the transitions it offers (-> goal state), and configure, '
                    'activate, deactivate, cleanup, shutdown run one transition and print '
                    'the state reached. Exit status: 0 done, 1 refused by the node (the '
                    'transition is not offered in its state, or it failed: the reason the '
                    'node logged), 2 bad arguments or node not found.')
    add_service_options(p)
    p.add_argument('action', choices=ACTIONS, metavar='ACTION',
                   help=f'one of {", ".join(ACTIONS)}')
    p.set_defaults(func=run_lifecycle)
    return p


def run_lifecycle(args: argparse.Namespace) -> int:
    """
    Run ``rw-allocator lifecycle NODE ACTION``.

    :param args: the parsed arguments
    :return: exit status 0, or 1 when the node refused the transition
    :raises UsageError: node not found (not a managed node, not running) or no answer
    """
    check_service_options(args)
    from rw_allocator.ros.lifecycle_tool import LifecycleTool
    from rw_allocator.ros.param_tool import absolute_node_name, Refused, ToolError
    try:
        with LifecycleTool(args.node, discovery_timeout_s=args.timeout,
                           call_timeout_s=args.call_timeout) as tool:
            if args.action == 'get':
                print(tool.state())
            elif args.action == 'list':
                for label, goal in tool.transitions():
                    print(f'{label} -> {goal}')
            else:
                print(tool.change(args.action))
    except Refused as exc:
        return refused(absolute_node_name(args.node), str(exc))
    except ToolError as exc:
        raise UsageError(str(exc)) from None
    return 0
