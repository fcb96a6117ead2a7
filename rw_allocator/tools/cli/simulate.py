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
import json
import math
from pathlib import Path
import sys
from typing import Any, Dict, List, Optional, Sequence

from rw_allocator.allocation.laws import LAWS
from rw_allocator.sim.scenarios import apply_config, get_scenario, list_scenarios, Scenario

PROG = 'rw-allocator'

#: Exit status for an error in the arguments or the configuration.
EXIT_USAGE = 2

#: Blend factor of ``--law blend`` and ``--compare`` when neither --k nor --config gives one.
DEFAULT_BLEND_K = 0.3

#: (summary key, label, unit, format) of the text output, in order.
SUMMARY_ROWS = (
    ('slew_time_s', 'slew time to 0.01 deg', 's', '.1f'),
    ('final_error_deg', 'final attitude error', 'deg', '.2e'),
    ('peak_speed_fraction', 'peak wheel speed / limit', '', '.3f'),
    ('peak_torque_fraction', 'peak wheel torque / tau_max', '', '.3f'),
    ('min_torque_margin', 'min torque margin (command)', '', '.3f'),
    ('time_torque_saturated_s', 'time command outside torque envelope', 's', '.1f'),
    ('min_momentum_margin', 'min momentum margin', '', '.3f'),
    ('min_speed_separation', 'min speed separation', 'rad/s', '.3f'),
    ('final_speed_separation', 'final speed separation', 'rad/s', '.3f'),
    ('time_in_zero_band_s', 'time a wheel is in the zero band', 's', '.1f'),
    ('max_unallocated_torque', 'max unallocated torque', 'N m', '.3f'),
    ('max_null_space_torque', 'max null-space torque', 'N m', '.3f'),
    ('time_to_saturation_s', 'time to momentum saturation', 's', '.1f'),
    ('final_momentum_headroom', 'final momentum headroom', '', '.3f'),
    ('max_momentum_error', 'max momentum conservation error', 'rel', '.1e'),
)


class _Error(Exception):
    """An argument or configuration error: one line, exit status 2."""


def _unit_interval(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None
    if not (math.isfinite(x) and 0.0 <= x <= 1.0):
        raise argparse.ArgumentTypeError(f'must be in [0, 1], got {text!r}')
    return x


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
                    'null-space tachometer feedback, paper Fig. 6) and the dynamics, then '
                    'print the summary. Scenarios: ' + ', '.join(list_scenarios()) + '.')
    p.add_argument('scenario', metavar='SCENARIO', nargs='?',
                   help='scenario name (--list prints them with a description)')
    p.add_argument('--config', metavar='PARAMS.yaml',
                   help='ROS 2 parameter file of the node: its wheels, limits, inertias, '
                        'enabled flags, law and null-space settings replace those of the '
                        'scenario')
    p.add_argument('--law', choices=LAWS, default=None,
                   help='allocation law (default: allocation_law of --config, else linf)')
    p.add_argument('--k', type=_unit_interval, default=None, metavar='K',
                   help=f'blend factor in [0, 1] for --law blend and --compare (default: the '
                        f'blend_k of --config, else {DEFAULT_BLEND_K})')
    p.add_argument('--plot', metavar='DIR',
                   help='write wheel speed, torque, margin, attitude error and momentum '
                        'envelope PNGs into DIR (one sub-directory per law with --compare)')
    p.add_argument('--json', action='store_true', help='print JSON instead of a table')
    p.add_argument('--compare', action='store_true',
                   help='run linf, l2 and blend side by side and print one table')
    p.add_argument('--list', action='store_true', help='list the scenarios and exit')
    p.set_defaults(func=run_simulate)
    return p


# ---------------------------------------------------------------------- helpers
def _fmt(value: Any, fmt: str) -> str:
    if value is None:
        return '-'
    if isinstance(value, float):
        return format(value, fmt)
    return str(value)


def _label(label: str, unit: str) -> str:
    return f'{label} [{unit}]' if unit else label


def _law_name(summary: Dict[str, Any]) -> str:
    if summary['law'] == 'blend':
        return f'blend k={summary["blend_k"]:g}'
    return summary['law']


def summary_table(summaries: Sequence[Dict[str, Any]]) -> str:
    """
    Format one or more run summaries as a text table, one column per run.

    :param summaries: :meth:`SimResult.summary` dicts
    :return: the table
    """
    labels = [_label(row[1], row[2]) for row in SUMMARY_ROWS]
    width = max(len(s) for s in labels)
    heads = [_law_name(s) for s in summaries]
    cells = [[_fmt(s.get(row[0]), row[3]) for s in summaries] for row in SUMMARY_ROWS]
    colw = [max(len(heads[j]), *(len(c[j]) for c in cells)) for j in range(len(summaries))]
    lines = [f'{"":<{width}}  ' + '  '.join(f'{h:>{w}}' for h, w in zip(heads, colw))]
    for label, row in zip(labels, cells):
        lines.append(f'{label:<{width}}  ' + '  '.join(f'{c:>{w}}' for c, w in zip(row, colw)))
    failed = summaries[0].get('failed_wheels') if summaries else None
    if failed:
        lines.append(f'{"failed wheels (0-based)":<{width}}  {failed}')
    return '\n'.join(lines)


def _load_config(path: str):
    try:
        from rw_allocator.config.params_file import load_config
    except ImportError as exc:
        print(f'{PROG}: warning: --config ignored, rw_allocator.config.params_file.load_config is '
              f'not available ({exc})', file=sys.stderr)
        return None
    try:
        return load_config(path)
    except ValueError as exc:
        raise _Error(str(exc)) from None


def _scenario(args) -> Scenario:
    name = args.scenario
    if name is None:
        raise _Error(f'simulate needs a SCENARIO; known scenarios: {", ".join(list_scenarios())}')
    if name not in list_scenarios():
        raise _Error(f'unknown scenario {name!r}; known scenarios: '
                     f'{", ".join(list_scenarios())}')
    sc = get_scenario(name)
    if args.config:
        cfg = _load_config(args.config)
        if cfg is not None:
            try:
                sc = apply_config(sc, cfg)
            except ValueError as exc:
                raise _Error(f'{args.config}: {exc}') from None
    return sc


def _runs(args, sc: Scenario) -> List[Scenario]:
    base_k = sc.settings.blend_k if args.config else DEFAULT_BLEND_K
    k = base_k if args.k is None else args.k
    if args.compare:
        if args.law is not None:
            raise _Error('--compare runs linf, l2 and blend: drop --law')
        return [sc.with_law('linf'), sc.with_law('l2'), sc.with_law('blend', k)]
    law = args.law or sc.settings.law
    if args.k is not None and law != 'blend':
        raise _Error(f'--k applies to --law blend (and --compare) only, the law is {law!r}')
    return [sc.with_law(law, k if law == 'blend' else None)]


def _list_text() -> str:
    names = list_scenarios()
    width = max(len(n) for n in names)
    return '\n'.join(f'{n:<{width}}  {get_scenario(n).description}' for n in names)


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
        sc = _scenario(args)
        runs = _runs(args, sc)
        results = [r.run() for r in runs]
        summaries = [r.summary() for r in results]
        plots: Dict[str, List[str]] = {}
        if args.plot:
            try:
                from rw_allocator.tools.plots.sim import write_plots
            except ImportError as exc:
                raise _Error(f'--plot needs matplotlib ({exc})') from None
            for res, s in zip(results, summaries):
                out = Path(args.plot) / s['law'] if len(results) > 1 else Path(args.plot)
                try:
                    plots[_law_name(s)] = [str(p) for p in write_plots(res, out)]
                except (OSError, ValueError) as exc:
                    raise _Error(f'cannot write --plot {out}: {exc}') from None
        if args.json:
            doc: Dict[str, Any] = {'scenario': sc.name, 'description': sc.description}
            if args.config:
                doc['config'] = args.config
            if len(summaries) > 1:
                doc['runs'] = {_law_name(s): s for s in summaries}
            else:
                doc['summary'] = summaries[0]
            if plots:
                doc['plots'] = plots
            print(json.dumps(doc, indent=2))
        else:
            head = f'scenario {sc.name}: {sc.description}'
            if args.config:
                head += f' (wheels and settings from {args.config})'
            print(head)
            print(summary_table(summaries))
            for law, files in plots.items():
                print(f'plots ({law}): {", ".join(files)}')
        return 0
    except _Error as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except ValueError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return EXIT_USAGE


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
