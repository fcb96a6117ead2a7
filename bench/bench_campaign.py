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

    python3 bench/bench_campaign.py [--runs 200] [--repeats 3] [--memory-runs 1000] [--tree DIR]
        [--markdown]

Prints:

* the simulator's cost per tick at n = 6 (CPU time of ``simulate()`` over its ticks, in a
  fresh process per scenario set), the floor of every campaign; with ``--tree`` the same of
  another checkout, round after round beside it;
* the floor: the same N short runs called directly in a loop (``run_one``, no Dask);
* the campaign (``run_campaign``) of those N runs on an embedded cluster of 1 and of 2
  workers, cluster start aside: wall time per run; the overhead per run, measured within the
  campaign itself (its wall time times the workers, less the time the runs took where they
  ran, per run), as a fraction of one run's cost; the cost of a run in a worker against the
  loop's; the speed-up from 1 to 2 workers;
* the memory of each worker over ``--memory-runs`` very short runs (RSS at the start and at
  the end, and its growth).

Every figure but the memory is the median of ``--repeats`` rounds, the floor and the two
campaigns side by side in each round.
The machine's own noise shows in the ratios: run it on a quiet machine and read ratios.
"""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time
from typing import Sequence

from benchlib import median, Table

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
    """Return the short campaign of the benchmark: ``runs`` slews of ``duration`` [s]."""
    from rw_allocator.campaign.spec import spec_from_dict
    import yaml
    return spec_from_dict(yaml.safe_load(SHORT.format(name=name, runs=runs,
                                                      duration=duration)), origin=name)


SCENARIOS = ('slew30_z', 'slew90_skew', 'slew90_wheel6_fails', 'power_limited')

TICK_COST = """
import json, sys, time
sys.path.insert(0, sys.argv[1])
from rw_allocator.sim.loop import simulate
from rw_allocator.sim.scenarios import get_scenario
rows = []
for name in sys.argv[2:]:
    sc = get_scenario(name)
    start = time.process_time()
    r = simulate(sc)
    rows.append((name, len(r.t), (time.process_time() - start) / len(r.t) * 1e3))
print(json.dumps(rows))
"""


def tick_cost(tree: Path = ROOT) -> list:
    """Return (scenario, ticks, CPU ms per tick) for a few library scenarios of a tree."""
    out = subprocess.run([sys.executable, '-c', TICK_COST, str(tree), *SCENARIOS],
                         capture_output=True, text=True, check=True).stdout
    return [tuple(r) for r in json.loads(out.splitlines()[-1])]


def floor(sp) -> float:
    """Return the wall time of the runs called directly in a loop [s]."""
    from rw_allocator.campaign.execute import run_one
    start = time.perf_counter()
    for i in range(sp.total_runs):
        run_one(sp, sp.run(i))
    return time.perf_counter() - start


def campaign(sp, workers: int):
    """
    Run the campaign on ``workers`` local workers, cluster start aside.

    :return: (wall time [s], the sum of the runs' own wall times where they ran [s])
    """
    from distributed import Client
    import pyarrow.parquet as pq
    from rw_allocator.campaign.engine import local_cluster, run_campaign
    cluster = local_cluster(workers, dashboard=False)
    client = Client(cluster)
    try:
        client.run(lambda: __import__('rw_allocator.campaign.execute'))   # warm imports
        with tempfile.TemporaryDirectory() as out:
            start = time.perf_counter()
            run_campaign(sp, client, out=out, progress=None, report=False)
            wall = time.perf_counter() - start
            runs = sum(pq.read_table(Path(out) / 'runs.parquet').column('wall_s').to_pylist())
            return wall, runs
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


def table(title: str, head: Sequence[str], rows: Sequence[Sequence[str]]) -> Table:
    """Return a :class:`benchlib.Table` of formatted rows."""
    t = Table(title, head)
    for r in rows:
        t.add(*r)
    return t


def main(argv=None) -> int:
    """Measure and print every table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--runs', type=int, default=200, help='short runs timed (default 200)')
    parser.add_argument('--duration', type=float, default=20.0,
                        help='simulated seconds of a short run (default 20: 201 ticks)')
    parser.add_argument('--repeats', type=int, default=3,
                        help='rounds of floor and campaigns (default 3: medians)')
    parser.add_argument('--memory-runs', type=int, default=1000)
    parser.add_argument('--tree', help='another checkout: its per-tick cost side by side')
    parser.add_argument('--markdown', action='store_true')
    args = parser.parse_args(argv)
    print(f'# bench_campaign: {os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}, '
          f'python {sys.version.split()[0]}')
    trees = [('this tree', ROOT)] + ([('other', Path(args.tree))] if args.tree else [])
    costs = {label: [] for label, _ in trees}
    for _ in range(args.repeats):             # side by side, round after round
        for label, tree in trees:
            costs[label].append(tick_cost(tree))
    head = ['scenario (n = 6)', 'ticks'] + [f'CPU ms per tick, {label}' for label, _ in trees]
    if args.tree:
        head.append('this / other')
    per_tick = {label: [median([r[k][2] for r in costs[label]]) for k in range(len(SCENARIOS))]
                for label, _ in trees}
    rows = []
    for k, (name, ticks, _) in enumerate(costs['this tree'][0]):
        row = [name, str(ticks)] + [f'{per_tick[label][k]:.3f}' for label, _ in trees]
        if args.tree:
            row.append(f'{per_tick["this tree"][k] / per_tick["other"][k]:.2f}')
        rows.append(row)
    print(table('CPU per tick', head, rows).render(args.markdown), end='')
    print('median over the scenarios: '
          + ', '.join(f'{label} {median(per_tick[label]):.3f} ms per tick'
                      for label, _ in trees) + f' (each the median of {args.repeats} rounds)\n')
    sp = spec('short', args.runs, args.duration)
    rounds = []
    for _ in range(args.repeats):
        rounds.append((floor(sp), campaign(sp, 1), campaign(sp, 2)))
    n = args.runs
    direct = median([r[0] for r in rounds])
    per = direct / n

    def med(f):
        return median([f(r) for r in rounds])

    rows = [['direct loop (floor)', f'{direct:.2f}', f'{per * 1e3:.1f}', '-', '-', '1.00']]
    for k, workers in ((1, 1), (2, 2)):
        wall = med(lambda r: r[k][0])
        over = med(lambda r: (workers * r[k][0] - r[k][1]) / n)
        frac = med(lambda r: (workers * r[k][0] - r[k][1]) / r[k][1])
        inside = med(lambda r: r[k][1] / r[0])
        rows.append([f'campaign, {workers} worker{"s" if workers > 1 else ""}', f'{wall:.2f}',
                     f'{wall / n * 1e3:.1f}', f'{over * 1e3:.2f}', f'{frac * 100:.1f} %',
                     f'{inside:.2f}'])
    print(table('the floor and the campaigns', [
        f'{n} runs of {args.duration:g} s', 'wall s', 'ms per run',
        'overhead ms per run (x workers)', 'overhead / run cost', 'run cost / floor'],
        rows).render(args.markdown), end='')
    print(f'speed-up 1 -> 2 workers: {med(lambda r: r[1][0] / r[2][0]):.2f}x '
          f'(median of {args.repeats} rounds: '
          f'{", ".join(f"{r[1][0] / r[2][0]:.2f}" for r in rounds)})\n')
    mem = memory(spec('memory', args.memory_runs, 2.0))
    print(table('worker memory', [f'{args.memory_runs} runs', 'RSS start MB', 'RSS end MB',
                                  'growth MB'],
                [[f'worker {k}', f'{a:.0f}', f'{b:.0f}', f'{b - a:+.1f}']
                 for k, (a, b) in enumerate(mem)]).render(args.markdown), end='')
    return 0


if __name__ == '__main__':
    sys.exit(main())
