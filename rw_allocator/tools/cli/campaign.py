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
The ``rw-allocator campaign`` subcommand: thousands of closed-loop runs on Dask.

::

    rw-allocator campaign SPEC.yaml --out DIR [--workers N | --scheduler tcp://host:8786]
                          [--resume] [--runs N] [--seed S]
    rw-allocator campaign DIR --rerun ID [--plot]

A bad campaign file prints one line per reason and exits with 2, before anything runs.
Ctrl-C stops the cluster, keeps the rows so far and exits with 130 (``--resume`` completes
the table). The campaign extra (``pip install rw_allocator[campaign]``: dask, distributed,
pandas, pyarrow) is imported only here.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
import sys

from rw_allocator.tools.cli.common import error, EXIT_INTERRUPTED, EXIT_USAGE, PROG


def _int_at_least(low: int):
    """Return an argparse type: an integer >= ``low``."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            v = low - 1
        if v < low:
            raise argparse.ArgumentTypeError(f'an integer >= {low}, got {text!r}')
        return v
    return parse


_positive_int = _int_at_least(1)
_seed = _int_at_least(0)


def add_campaign_parser(subparsers) -> argparse.ArgumentParser:
    """
    Register the ``campaign`` subcommand.

    :param subparsers: the object ``ArgumentParser.add_subparsers()`` returned
    :return: the subcommand's parser (its ``func`` is :func:`run_campaign_command`)
    """
    p = subparsers.add_parser(
        'campaign', help='run a campaign of dispersed closed-loop runs on Dask',
        description='Run every run of a campaign file (a base configuration, a scenario, '
                    'dispersions and a grid, requirements) on an embedded local Dask cluster '
                    'or an existing one, and write DIR/runs.parquet (one row per run), '
                    'DIR/summary.md and the plots. With a campaign directory and --rerun, '
                    'simulate one of its runs again alone.')
    p.add_argument('spec', metavar='SPEC.yaml|DIR',
                   help='the campaign file (or, with --rerun, a campaign directory)')
    p.add_argument('--out', metavar='DIR', help='output directory (with SPEC.yaml)')
    where = p.add_mutually_exclusive_group()
    where.add_argument('--workers', type=_positive_int, default=None, metavar='N',
                       help='worker processes of the local cluster (default: the cores)')
    where.add_argument('--scheduler', metavar='ADDR',
                       help='use the Dask cluster at ADDR (tcp://host:8786); start nothing')
    p.add_argument('--resume', action='store_true',
                   help='run only the runs not yet in DIR')
    p.add_argument('--runs', type=_positive_int, default=None, metavar='N',
                   help="runs per grid cell (default: the file's runs)")
    p.add_argument('--seed', type=_seed, default=None, metavar='S',
                   help="the campaign's seed (default: the file's seed)")
    p.add_argument('--rerun', type=int, default=None, metavar='ID',
                   help='simulate run ID of the campaign directory again and print its summary')
    p.add_argument('--plot', action='store_true',
                   help='with --rerun: write its plots into DIR/rerun-ID')
    p.set_defaults(func=run_campaign_command)
    return p


def _rerun(args: argparse.Namespace) -> int:
    from rw_allocator.campaign.engine import CampaignError, spec_of_dir
    from rw_allocator.campaign.execute import figures, rerun
    from rw_allocator.sim.result import summary_table
    try:
        spec = spec_of_dir(Path(args.spec))
        run, result = rerun(spec, args.rerun)
    except (CampaignError, ValueError) as exc:
        return error(str(exc))
    print(f'campaign {spec.name}, run {run.run_id} (seed {run.seed}): '
          + ', '.join(f'{k}={v}' for k, v in run.values.items()))
    print(summary_table([result.summary()]))
    print(json.dumps(figures(result)))
    if args.plot:
        from rw_allocator.tools.cli.simulate import write_run_plots
        (files,) = write_run_plots([result], str(Path(args.spec) / f'rerun-{run.run_id}')
                                   ).values()
        print('plots: ' + ', '.join(files))
    return 0


def run_campaign_command(args: argparse.Namespace) -> int:
    """
    Run ``rw-allocator campaign``.

    :param args: parsed arguments of the parser :func:`add_campaign_parser` built
    :return: 0 when every run ran (a run that failed its requirements is still a row), 1
        when some runs ended with an error, 2 for a bad campaign file or arguments, 130 on
        Ctrl-C
    """
    try:
        from rw_allocator.campaign.engine import CampaignError, run_campaign
        from rw_allocator.campaign.spec import load_spec, SpecError
    except ImportError as exc:
        return error(f'campaign needs the campaign extra (pip install '
                     f'"rw_allocator[campaign]"): {exc}')
    if args.rerun is not None:
        if args.out or args.resume or args.runs or args.seed is not None:
            return error('--rerun takes a campaign directory and --plot only')
        return _rerun(args)
    if args.plot:
        return error('--plot applies to --rerun')
    if not args.out:
        return error('campaign needs --out DIR')
    try:
        spec = load_spec(args.spec, runs=args.runs, seed=args.seed)
    except SpecError as exc:
        for why in exc.reasons:
            error(f'{exc.origin}: {why}')
        return EXIT_USAGE
    try:
        result = run_campaign(spec, out=args.out, workers=args.workers,
                              scheduler=args.scheduler, resume=args.resume)
    except KeyboardInterrupt:
        print(f'{PROG}: interrupted: the runs so far are in {args.out}; --resume completes '
              f'the table', file=sys.stderr)
        return EXIT_INTERRUPTED
    except CampaignError as exc:
        return error(str(exc))
    print(f'campaign {spec.name}: {result.runs} runs in {result.out} ({result.ran} run now, '
          f'{result.wall_s:.1f} s on {result.workers} worker(s)); passed {result.passed}, '
          f'errors {result.errors}')
    for f in result.files:
        print(f'  {f}')
    return 1 if result.errors else 0


__all__ = ['add_campaign_parser', 'run_campaign_command']
