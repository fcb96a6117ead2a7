#!/usr/bin/env python3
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
What a campaign costs beyond its simulations, side by side in one run.

Usage::

    python3 bench/bench_campaign.py [--runs 200] [--memory-runs 1000] [--markdown]

Prints:

* the simulator's cost per tick at n = 6 (CPU time of ``simulate()`` over its ticks, median
  of the scenarios timed), the floor of every campaign;
* the floor: the same N short runs called directly in a loop (``run_one``, no Dask);
* the campaign (``run_campaign``) of those N runs on an embedded cluster of 1 and of 2
  workers: wall time per run, the overhead per run against the floor (as a fraction of one
  run's cost) and the speed-up from 1 to 2 workers;
* the memory of each worker over ``--memory-runs`` very short runs (RSS at the start and at
  the end, and its growth).

The machine's own noise shows in the ratios: run it on a quiet machine and read ratios.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path
import statistics
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SHORT = """
campaign: bench_{name}
scenario: slew30_z
runs: {runs}
seed: 5
base:
  parameters: {{control_rate_hz: 10.0}}
parameters:
  scenario.slew_axis_B: {{sphere: true}}
  scenario.slew_angle_deg: {{uniform: [5.0, 30.0]}}
  scenario.initial_wheel_speeds: {{normal: [0.0, 20.0], per_wheel: true}}
  scenario.duration: {duration}
"""


def spec(name: str, runs: int, duration: float):
    from rw_allocator.campaign.spec import spec_from_dict
    import yaml
    return spec_from_dict(yaml.safe_load(SHORT.format(name=name, runs=runs,
                                                      duration=duration)), origin=name)


def tick_cost() -> list:
    """Return (scenario, ticks, CPU ms per tick) for a few library scenarios."""
    from rw_allocator.sim.loop import simulate
    from rw_allocator.sim.scenarios import get_scenario
    rows = []
    for name in ('slew30_z', 'slew90_skew', 'slew90_wheel6_fails', 'power_limited'):
        sc = get_scenario(name)
        start = time.process_time()
        r = simulate(sc)
        rows.append((name, len(r.t), (time.process_time() - start) / len(r.t) * 1e3))
    return rows


def floor(sp) -> float:
    """Return the wall time of the runs called directly in a loop [s]."""
    from rw_allocator.campaign.execute import run_one
    start = time.perf_counter()
    for i in range(sp.total_runs):
        run_one(sp, sp.run(i))
    return time.perf_counter() - start


def campaign(sp, workers: int) -> float:
    """Return the wall time of the campaign on ``workers`` local workers [s], cluster start aside."""
    from distributed import Client
    from rw_allocator.campaign.engine import local_cluster, run_campaign
    cluster = local_cluster(workers, dashboard=False)
    client = Client(cluster)
    try:
        client.run(lambda: __import__('rw_allocator.campaign.execute'))   # warm imports
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            run_campaign(sp, client, out=out, progress=None, report=False)
            return time.perf_counter() - start
    finally:
        client.close()
        cluster.close()


def memory(sp, workers: int = 2):
    """Return per worker (RSS at start, RSS at end) [MB] over the campaign."""
    from distributed import Client
    from rw_allocator.campaign.engine import local_cluster, run_campaign

    def rss():
        import psutil
        return psutil.Process().memory_info().rss / 2 ** 20

    cluster = local_cluster(workers, dashboard=False)
    client = Client(cluster)
    try:
        warm = spec('warm', 20, 2.0)
        with tempfile.TemporaryDirectory() as out:
            run_campaign(warm, client, out=out, progress=None, report=False)
        before = client.run(rss)
        with tempfile.TemporaryDirectory() as out:
            run_campaign(sp, client, out=out, progress=None, report=False)
        after = client.run(rss)
        return [(before[w], after[w]) for w in sorted(before)]
    finally:
        client.close()
        cluster.close()


def table(rows, head, markdown: bool) -> str:
    if markdown:
        return '\n'.join(['| ' + ' | '.join(head) + ' |', '|' + '---|' * len(head)]
                         + ['| ' + ' | '.join(r) + ' |' for r in rows])
    width = [max(len(str(c)) for c in col) for col in zip(head, *rows)]
    return '\n'.join('  '.join(str(c).rjust(w) for c, w in zip(r, width))
                     for r in [head] + rows)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=200, help='short runs timed (default 200)')
    parser.add_argument('--duration', type=float, default=20.0,
                        help='simulated seconds of a short run (default 20: 201 ticks)')
    parser.add_argument('--memory-runs', type=int, default=1000)
    parser.add_argument('--markdown', action='store_true')
    args = parser.parse_args(argv)
    print(f'# bench_campaign: {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}, '
          f'python {sys.version.split()[0]}')
    ticks = tick_cost()
    print(table([[n, str(k), f'{ms:.3f}'] for n, k, ms in ticks],
                ['scenario (n = 6)', 'ticks', 'CPU ms per tick'], args.markdown))
    print(f'median: {statistics.median(ms for _, _, ms in ticks):.3f} ms per tick\n')
    sp = spec('short', args.runs, args.duration)
    direct = floor(sp)
    one = campaign(sp, 1)
    two = campaign(sp, 2)
    per = direct / args.runs
    rows = [['direct loop (floor)', f'{direct:.2f}', f'{per * 1e3:.1f}', '-', '-'],
            ['campaign, 1 worker', f'{one:.2f}', f'{one / args.runs * 1e3:.1f}',
             f'{(one - direct) / args.runs * 1e3:.1f}',
             f'{(one - direct) / direct * 100:.1f} %'],
            ['campaign, 2 workers', f'{two:.2f}', f'{two / args.runs * 1e3:.1f}',
             f'{(2 * two - direct) / args.runs * 1e3:.1f}',
             f'{(2 * two - direct) / direct * 100:.1f} %']]
    print(table(rows, [f'{args.runs} runs of {args.duration:g} s', 'wall s', 'ms per run',
                       'overhead ms per run (x workers)', 'overhead / run cost'],
                args.markdown))
    print(f'speed-up 1 -> 2 workers: {one / two:.2f}x\n')
    mem = memory(spec('memory', args.memory_runs, 2.0))
    print(table([[f'worker {k}', f'{a:.0f}', f'{b:.0f}', f'{b - a:+.1f}']
                 for k, (a, b) in enumerate(mem)],
                [f'{args.memory_runs} runs', 'RSS start MB', 'RSS end MB', 'growth MB'],
                args.markdown))
    return 0


if __name__ == '__main__':
    sys.exit(main())
