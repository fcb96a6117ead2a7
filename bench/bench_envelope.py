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
Envelope benchmark: configure-time cost of the facet tables beside a brute-force convex hull.

Run from the repository root::

    PYTHONPATH=. python3 bench/bench_envelope.py [--quick] [--markdown] [--hull-max-n N]

For n = 4 .. 24 wheels with seeded random axes (one generator per n, so a row does not depend
on which other rows run) it times, interleaved inside each repeat and on a fresh
:class:`WheelArray` every time so that nothing is cached:

- ``WheelArray(axes)`` alone,
- ``Envelope(WheelArray(axes), 'momentum')`` (array, facet table, pair table and vertices),
- ``LinfAllocator(array)`` on a fresh array (the facet table and W*_ij matrices only),

beside the reference: scipy.spatial.ConvexHull (Qhull) of all 2^n projected hypercube vertices
``sum_k +-h_max_k w_k``, generating those points included. The hull runs while n is at most
``--hull-max-n`` and the previous hull took at most 5 s. Both vertex counts are printed with
the general-position count n (n - 1) + 2, and the largest distance between the two vertex sets.
"""

from __future__ import annotations

from benchlib import (fmt_ratio, machine_report, median, parse_args, print_report, Table,
                      time_once, verdict)
import numpy as np
from rw_allocator import LinfAllocator, WheelArray
from rw_allocator.allocation.envelope import Envelope
from rw_allocator.allocation.laws import clear_allocators
from scipy.spatial import cKDTree, ConvexHull

SIZES = tuple(range(4, 25))

#: Target (informational): envelope of a 24-wheel array.
TARGET_N = 24
TARGET_MS = 50.0

#: Stop running the hull once one took longer than this [s].
HULL_BUDGET_S = 5.0

FULL = {'repeats': 15, 'hull_repeats': 5, 'hull_max_n': 24}
QUICK = {'repeats': 3, 'hull_repeats': 1, 'hull_max_n': 12}


def hypercube_image(generators: np.ndarray) -> np.ndarray:
    """
    Return all 2^n points ``sum_k s_k g_k``, s_k = +-1 (the projected hypercube vertices).

    :param generators: ``h_max_k w_k``, shape (n, 3)
    :return: shape (2^n, 3)
    """
    pts = np.zeros((1, 3))
    for g in generators:
        pts = np.concatenate([pts + g, pts - g])
    return pts


def brute_hull(generators: np.ndarray):
    """
    Compute the envelope the brute-force way: Qhull over every projected vertex.

    :param generators: shape (n, 3)
    :return: the hull's vertex points, shape (V, 3)
    """
    pts = hypercube_image(generators)
    hull = ConvexHull(pts)
    return pts[hull.vertices]


def set_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Hausdorff distance between two finite point sets."""
    return float(max(cKDTree(b).query(a)[0].max(), cKDTree(a).query(b)[0].max()))


def main(argv=None) -> int:
    """
    Run the envelope benchmark and print its table.

    :param argv: command-line arguments (default ``sys.argv[1:]``)
    :return: 0
    """
    def extra(parser):
        parser.add_argument('--hull-max-n', type=int, default=None,
                            help='largest n for the brute-force hull (default 24, 12 with '
                                 f'--quick; it also stops after a hull over {HULL_BUDGET_S:g} s)')
    args = parse_args('Benchmark envelope construction against a brute-force convex hull.',
                      argv, extra)
    cfg = dict(QUICK if args.quick else FULL)
    if args.hull_max_n is not None:
        cfg['hull_max_n'] = args.hull_max_n
    settings = dict(cfg, sizes=f'{SIZES[0]}..{SIZES[-1]}', seed=args.seed, quick=args.quick)
    print_report(machine_report('rw_allocator envelope benchmark', settings), args.markdown)

    table = Table(
        f"Envelope build: median ms over {cfg['repeats']} repeats (hull: up to "
        f"{cfg['hull_repeats']} runs), fresh array every repeat",
        ['n', 'facet pairs', 'vertices', 'hull vertices', 'n(n-1)+2', 'max dist',
         'WheelArray()', 'envelope()', 'LinfAllocator()', 'hull (Qhull)', 'hull/envelope'],
        notes=['envelope() = Envelope(WheelArray(axes), "momentum"), array construction '
               'included; LinfAllocator() on a fresh array, array construction excluded;',
               'hull = ConvexHull of the 2^n projected hypercube vertices, generating them '
               'included; facet pairs: the envelope has twice as many facets;',
               'max dist = Hausdorff distance between the two vertex sets.'])
    hull_on = True
    env_ms = {}
    for n in SIZES:
        rng = np.random.default_rng([args.seed, n])
        axes = rng.standard_normal((n, 3))
        samples = {'array': [], 'envelope': [], 'linf': []}
        for _ in range(cfg['repeats']):
            samples['array'].append(time_once(lambda: WheelArray(axes)))
            clear_allocators()           # an equal array would reuse the cached facet table
            samples['envelope'].append(time_once(lambda: Envelope(WheelArray(axes), 'momentum')))
            fresh = WheelArray(axes)
            samples['linf'].append(time_once(lambda: LinfAllocator(fresh)))
        ms = {k: median(v) * 1e3 for k, v in samples.items()}
        env_ms[n] = ms['envelope']
        array = WheelArray(axes)
        env = Envelope(array, 'momentum')
        hull_cells = ['-', '-', '-', '-']
        if hull_on and n <= cfg['hull_max_n']:
            gens = array.axes * array.h_max[:, None]
            runs = []
            verts = None
            for _ in range(cfg['hull_repeats']):
                holder = []
                runs.append(time_once(lambda: holder.append(brute_hull(gens))))
                verts = holder[0]
                if sum(runs) > HULL_BUDGET_S / 2:
                    break
            hull_ms = median(runs) * 1e3
            hull_cells = [f'{len(verts)}', f'{set_distance(env.vertices, verts):.1e}',
                          f'{hull_ms:,.1f}', fmt_ratio(hull_ms / ms['envelope'])]
            if min(runs) > HULL_BUDGET_S:
                hull_on = False
        table.add(n, len(env.normals), env.vertices.shape[0], hull_cells[0], n * (n - 1) + 2,
                  hull_cells[1], f"{ms['array']:.2f}", f"{ms['envelope']:.2f}",
                  f"{ms['linf']:.2f}", hull_cells[2], hull_cells[3])
    table.show(args.markdown)

    target = Table('Target (informational; the exit code is 0 either way)',
                   ['target', 'measured', 'result'])
    target.add(f'n = {TARGET_N} envelope() < {TARGET_MS:g} ms', f'{env_ms[TARGET_N]:.2f} ms',
               verdict(env_ms[TARGET_N] < TARGET_MS))
    target.show(args.markdown)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
