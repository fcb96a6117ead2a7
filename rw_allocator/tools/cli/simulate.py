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
The ``rw-allocator simulate`` subcommand: closed-loop scenarios from the command line.

::

    rw-allocator simulate SCENARIO [--config PARAMS.yaml] [--law linf|l2|blend] [--k K]
                          [--plot DIR] [--json] [--compare]
    rw-allocator simulate --list

The main CLI registers it with :func:`add_simulate_parser` and dispatches to
:func:`run_simulate`. Errors print one line, ``rw-allocator: error: ...``, and return 2.
"""

from __future__ import annotations

import argparse
from dataclasses import asdict
import json
from pathlib import Path
import sys
from typing import Any, Dict, List, Optional, Sequence

from rw_allocator.allocation.laws import LAWS
from rw_allocator.config.params_file import load_config
from rw_allocator.sim.result import run_label, SimResult, summary_table
from rw_allocator.sim.scenarios import apply_config, get_scenario, list_scenarios, Scenario
from rw_allocator.tools.cli.common import (add_node_argument, error, PROG, unit_interval,
                                           UsageError)

#: Blend factor of ``--law blend`` and ``--compare`` when neither --k nor --config gives one.
DEFAULT_BLEND_K = 0.3


def add_simulate_parser(subparsers) -> argparse.ArgumentParser:
    """
    Register the ``simulate`` subcommand.

    :param subparsers: the object ``ArgumentParser.add_subparsers()`` returned
    :return: the subcommand's parser (its default ``func`` is :func:`run_simulate`)
    """
    p = subparsers.add_parser(
        'simulate', help='run a closed-loop slew scenario and summarize it',
        description='Simulate a rigid spacecraft with its reaction wheels in closed loop: an '
                    'eigen-axis slew law, the allocation step (L-inf torque feed-forward and '
                    'null-space tachometer feedback, paper Fig. 6, within the per-tick torque '
                    "bounds of the wheel speeds) and the dynamics with Basilisk's wheel "
                    'model (torque, deadband, power and speed limits, Coulomb, Stribeck and '
                    'viscous friction), then print the summary. Scenarios: '
                    + ', '.join(list_scenarios()) + '.')
    p.add_argument('scenario', metavar='SCENARIO', nargs='?',
                   help='scenario name (--list prints them with a description)')
    p.add_argument('--config', metavar='PARAMS.yaml',
                   help='ROS 2 parameter file of the node: its wheels, limits, inertias, '
                        'enabled flags, law and null-space settings replace those of the '
                        'scenario')
    add_node_argument(p)
    p.add_argument('--law', choices=LAWS, default=None,
                   help='allocation law (default: allocation_law of --config, else linf)')
    p.add_argument('--k', type=unit_interval, default=None, metavar='K',
                   help=f'blend factor in [0, 1] for --law blend and --compare (default: the '
                        f'blend_k of --config, else {DEFAULT_BLEND_K})')
    p.add_argument('--plot', metavar='DIR',
                   help='write wheel speed, torque, margin, attitude error, momentum '
                        'envelope, torque bounds and torque direction error PNGs into DIR '
                        '(one sub-directory per law with --compare)')
    p.add_argument('--json', action='store_true', help='print JSON instead of a table')
    p.add_argument('--compare', action='store_true',
                   help='run linf, l2 and blend side by side and print one table')
    p.add_argument('--list', action='store_true', help='list the scenarios and exit')
    p.set_defaults(func=run_simulate)
    return p


# ---------------------------------------------------------------------- helpers
def build_runs(args: argparse.Namespace) -> List[Scenario]:
    """
    Turn the parsed arguments into the scenarios to run (one, or three with ``--compare``).

    :param args: parsed arguments of the parser :func:`add_simulate_parser` built
    :return: the scenarios, on the wheels and step settings of ``--config`` when given
    :raises UsageError: unknown scenario, conflicting arguments, or a configuration that
        lacks a wheel the scenario fails
    :raises ValueError: an invalid configuration file (the message names it)
    """
    name = args.scenario
    if name is None or name not in list_scenarios():
        what = 'simulate needs a SCENARIO' if name is None else f'unknown scenario {name!r}'
        raise UsageError(f'{what}; known scenarios: {", ".join(list_scenarios())}')
    sc = get_scenario(name)
    if args.config:
        cfg = load_config(args.config, args.node)   # its ValueError names the file
        try:
            sc = apply_config(sc, cfg)
        except ValueError as exc:
            raise UsageError(f'{args.config}: {exc}') from None
    base_k = sc.settings.blend_k if args.config else DEFAULT_BLEND_K
    k = base_k if args.k is None else args.k
    if args.compare:
        if args.law is not None:
            raise UsageError('--compare runs linf, l2 and blend: drop --law')
        return [sc.with_law('linf'), sc.with_law('l2'), sc.with_law('blend', k)]
    law = args.law or sc.settings.law
    if args.k is not None and law != 'blend':
        raise UsageError(f'--k applies to --law blend (and --compare) only, the law is {law!r}')
    return [sc.with_law(law, k if law == 'blend' else None)]


def _list_text() -> str:
    names = list_scenarios()
    width = max(len(n) for n in names)
    return '\n'.join(f'{n:<{width}}  {get_scenario(n).description}' for n in names)


def write_run_plots(results: Sequence[SimResult], directory: str) -> Dict[str, List[str]]:
    """Plot each run into ``directory`` (one sub-directory per law for several runs)."""
    try:
        from rw_allocator.tools.plots.sim import write_plots
    except ImportError as exc:
        raise UsageError(f'--plot needs matplotlib ({exc})') from None
    plots: Dict[str, List[str]] = {}
    for res in results:
        out = Path(directory) / res.law if len(results) > 1 else Path(directory)
        try:
            plots[run_label(res.summary())] = [str(p) for p in write_plots(res, out)]
        except (OSError, ValueError) as exc:
            raise UsageError(f'cannot write --plot {out}: {exc}') from None
    return plots


def _json_doc(args, runs: Sequence[Scenario], summaries: Sequence[Dict[str, Any]],
              plots: Dict[str, List[str]]) -> Dict[str, Any]:
    """Build the ``--json`` document: scenario, summary (or runs), step settings used."""
    sc = runs[0]
    doc: Dict[str, Any] = {'scenario': sc.name, 'description': sc.description}
    if args.config:
        doc['config'] = args.config
    labels = [run_label(s) for s in summaries]
    if len(summaries) > 1:
        doc['runs'] = dict(zip(labels, summaries))
        doc['settings'] = {lb: asdict(r.settings) for lb, r in zip(labels, runs)}
    else:
        doc['summary'] = summaries[0]
        doc['settings'] = asdict(sc.settings)
    if plots:
        doc['plots'] = plots
    return doc


# ---------------------------------------------------------------------- entry point
def run_simulate(args: argparse.Namespace) -> int:
    """
    Run ``rw-allocator simulate``.

    :param args: parsed arguments of the parser :func:`add_simulate_parser` built
    :return: exit status: 0 on success, 2 for an unknown scenario, a bad configuration or
        conflicting arguments (one line on stderr)
    """
    try:
        if getattr(args, 'list', False):
            print(_list_text())
            return 0
        runs = build_runs(args)
        results = [r.run() for r in runs]
        summaries = [r.summary() for r in results]
        plots = write_run_plots(results, args.plot) if args.plot else {}
    except (UsageError, ValueError) as exc:
        return error(str(exc))
    if args.json:
        print(json.dumps(_json_doc(args, runs, summaries, plots), indent=2))
        return 0
    sc = runs[0]
    head = f'scenario {sc.name}: {sc.description}'
    if args.config:
        head += f' (wheels and settings from {args.config})'
    print(head)
    print(summary_table(summaries))
    for law, files in plots.items():
        print(f'plots ({law}): {", ".join(files)}')
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """
    Run the subcommand on its own (``python -m rw_allocator.tools.cli.simulate SCENARIO ...``).

    :param argv: arguments after ``simulate`` (default: ``sys.argv[1:]``)
    :return: exit status
    """
    parser = argparse.ArgumentParser(prog=PROG)
    sub = parser.add_subparsers(dest='command')
    add_simulate_parser(sub)
    args = parser.parse_args(['simulate', *(sys.argv[1:] if argv is None else argv)])
    return run_simulate(args)


if __name__ == '__main__':
    sys.exit(main())
