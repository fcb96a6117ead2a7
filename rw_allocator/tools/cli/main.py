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
The ``rw-allocator`` command: builds the parser and dispatches to one module per subcommand.

::

    rw-allocator envelope config/six_wheel.yaml [--kind torque] [--json] [--plot env.png]
    rw-allocator allocate config/six_wheel.yaml 1 2 3 [--kind torque] [--law l2] [--json]
    rw-allocator simulate SCENARIO [--config FILE] [--compare]
    rw-allocator replay IN_BAG OUT_BAG [--params-file FILE] [--compare]
    rw-allocator play IN_BAG [--rate R] [--lockstep IN:REPLY] [--remap FROM:=TO]
                      [--namespace NS]
    rw-allocator record OUT_BAG (--topics T ... | --node NODE | --all | --regex RE)
                        [--duration S]
    rw-allocator param list|get|set|set-atomic|dump NODE ...
    rw-allocator lifecycle NODE get|list|configure|activate|deactivate|cleanup|shutdown
    rw-allocator demo [--out DIR]
    rw-allocator campaign SPEC.yaml --out DIR [--workers N | --scheduler ADDR] [--resume]
    rw-allocator campaign DIR --rerun ID [--plot]

Each subcommand module (:mod:`~rw_allocator.tools.cli.envelope`, ``allocate``, ``simulate``,
``replay``, ``play``, ``record``, ``param``, ``lifecycle``, ``campaign``; ``demo`` from
:mod:`rw_allocator.tools.demo`) registers its parser with a ``func`` handler. Errors in a
file or the arguments print one line, ``rw-allocator: error: ...``, and exit with 2; a change
a node refused prints ``rw-allocator: refused by NODE: REASON`` and exits with 1. Building the
parser loads neither rclpy nor rosbags nor matplotlib: a handler imports what it needs.
"""

from __future__ import annotations

import argparse
import sys
from typing import Optional, Sequence

from rw_allocator.tools.cli.allocate import add_allocate_parser
from rw_allocator.tools.cli.campaign import add_campaign_parser
from rw_allocator.tools.cli.common import error, Parser, PROG, UsageError
from rw_allocator.tools.cli.envelope import add_envelope_parser
from rw_allocator.tools.cli.lifecycle import add_lifecycle_parser
from rw_allocator.tools.cli.param import add_param_parser
from rw_allocator.tools.cli.play import add_play_parser
from rw_allocator.tools.cli.record import add_record_parser
from rw_allocator.tools.cli.replay import add_replay_parser
from rw_allocator.tools.cli.simulate import add_simulate_parser
from rw_allocator.tools.demo import add_demo_parser


def build_parser() -> argparse.ArgumentParser:
    """
    Build the argument parser of ``rw-allocator``.

    :return: the parser, with the subcommands ``envelope``, ``allocate``, ``simulate``,
        ``demo``, ``replay``, ``play``, ``record``, ``param``, ``lifecycle`` and
        ``campaign``
    """
    parser = Parser(
        prog=PROG,
        description='Torque and momentum envelopes and exact L-inf (minimax) reaction-wheel '
                    'allocation (Markley et al.), from a ROS 2 parameter file.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', parser_class=Parser)
    sub.required = True
    for add in (add_envelope_parser, add_allocate_parser, add_simulate_parser,
                add_demo_parser, add_replay_parser, add_play_parser, add_record_parser,
                add_param_parser, add_lifecycle_parser, add_campaign_parser):
        add(sub)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """
    Run ``rw-allocator``.

    :param argv: arguments without the program name (default: ``sys.argv[1:]``)
    :return: exit status: 0 on success, 2 for an error in the configuration or the
        arguments or a node not found (one line on stderr), 1 when a node refused a change
        (its reason on one line) or for an unexpected internal error (one line too)
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return args.func(args)
    except UsageError as exc:
        return error(str(exc))
    except SystemExit as exc:                   # --help and --version
        return exc.code if isinstance(exc.code, int) else 0
    except BrokenPipeError:                     # e.g. `rw-allocator ... | head`
        return 0
    except Exception as exc:                    # never a traceback
        text = ' '.join(str(exc).split())       # one line, whatever the library said
        print(f'{PROG}: internal error: {type(exc).__name__}: {text}', file=sys.stderr)
        return 1
