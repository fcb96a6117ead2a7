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
Allocation benchmark: exact L-inf (minimax) beside the L2 pseudo-inverse and an independent LP.

Run from the repository root::

    PYTHONPATH=. python3 bench/bench_allocation.py [--quick] [--markdown]

Three tables, every number measured in this one run:

1. Single-command latency at n = 4, 6, 12 (the paper's symmetric arrays, eta = 35.26 deg):
   ``LinfAllocator.values`` (fast path), ``LinfAllocator.allocate`` (full result), ``pinv @ H``,
   ``L2Allocator.values`` and scipy's HiGHS LP ``min t s.t. W h = H, |h_k| <= t L_k``. The
   methods are interleaved inside each repeat, so machine noise hits them alike; each cell is
   the median over repeats of the mean time per command over a fixed set of seeded commands
   (Python loop overhead included, printed once). Correctness beside it: the largest
   ``|t_ours - t_LP|`` and ``||W h - H||`` over every command.
2. Capacity gain: L-inf capacity over L2 capacity along seeded unit directions, and the
   worst-direction capacities of both laws.
3. Batch throughput at n = 6 of every law through the function forms of the README
   (``allocate_linf(array, H)``, ``allocate_l2``, ``allocate_blend``, with and without
   ``saturate``) and the full ``allocate`` results, beside the numpy floor ``H @ pinv.T``, the
   previous L-inf batch path (a per-row gather of W*_f and an einsum) and a bench-only
   compiled C kernel (bench/benchlib/linf_kernel.c, built with the system compiler if there is
   one), all interleaved in each repeat, with medians, minima and ratios.

The targets are printed with PASS/MISS; they are informational and the exit code is 0.
"""

from __future__ import annotations


import ctypes

from benchlib import (compile_c, fmt_int, fmt_ratio, fmt_sci, machine_report, median,
                      parse_args, print_report, Table, time_calls, time_once, unit_vectors,
                      verdict)
import numpy as np
from rw_allocator import (allocate_blend, allocate_l2, allocate_linf, allocator, L2Allocator,
                          LinfAllocator, WheelArray)
from rw_allocator.allocation.envelope import Envelope
from rw_allocator.allocation.minimax import BLOCK
from rw_allocator.geometry.linalg import pseudo_inverse
from scipy.optimize import linprog

#: Spin-axis elevation of the paper's symmetric arrays (most nearly spherical envelope) [deg].
ELEVATION_DEG = 35.26

SIZES = (4, 6, 12)
BATCH_N = 6

#: Targets (informational).
TARGET_SINGLE_NS = 5000.0
TARGET_LP_RATIO = 500.0
TARGET_BATCH_NS = 50.0

FULL = {'commands': 2000, 'repeats': 15, 'lp_commands': 200, 'directions': 20000,
        'batch': 10 ** 6, 'batch_repeats': 9}
QUICK = {'commands': 200, 'repeats': 3, 'lp_commands': 20, 'directions': 2000,
         'batch': 10 ** 5, 'batch_repeats': 2}


class LinfLP:
    """The independent reference: ``min t`` s.t. ``W h = H``, ``|h_k| <= t L_k`` (HiGHS)."""

    def __init__(self, array: WheelArray):
        """
        Build the constant parts of the LP once; only ``b_eq`` changes per command.

        :param array: the wheel array (momentum limits are used)
        """
        n = array.n
        lim = np.asarray(array.h_max, dtype=float)
        eye = np.eye(n)
        self.n = n
        self.c = np.zeros(n + 1)
        self.c[-1] = 1.0
        self.a_eq = np.hstack([array.W, np.zeros((3, 1))])
        self.a_ub = np.vstack([np.hstack([eye, -lim[:, None]]), np.hstack([-eye, -lim[:, None]])])
        self.b_ub = np.zeros(2 * n)
        self.bounds = [(None, None)] * n + [(0.0, None)]

    def solve(self, command: np.ndarray):
        """
        Solve one command.

        :param command: (3,) [N m s]
        :return: (wheel values (n,), t)
        """
        res = linprog(self.c, A_ub=self.a_ub, b_ub=self.b_ub, A_eq=self.a_eq, b_eq=command,
                      bounds=self.bounds, method='highs')
        if res.status != 0:
            raise RuntimeError(f'LP failed on {command}: {res.message}')
        return res.x[:self.n], float(res.x[-1])


def random_commands(array: WheelArray, count: int, rng: np.random.Generator) -> np.ndarray:
    """
    Draw commands with uniform directions and magnitudes up to 1.2 times the envelope.

    :param array: the wheel array
    :param count: number of commands
    :param rng: random generator
    :return: (count, 3) [N m s]; about one in six lies outside the envelope
    """
    u = unit_vectors(count, rng)
    reach = Envelope(array, 'momentum').capacity(u)
    return u * (reach * rng.uniform(0.0, 1.2, count))[:, None]


def single_command(cfg: dict, rng: np.random.Generator, markdown: bool) -> dict:
    """Measure and print single-command latency; return the n = 6 numbers for the targets."""
    loop = [None] * cfg['commands']
    overhead = median(time_calls(lambda h: None, loop) for _ in range(cfg['repeats']))
    table = Table(
        f"Single command: median ns per command ({cfg['commands']} commands x "
        f"{cfg['repeats']} repeats; LP: {cfg['lp_commands']} commands)",
        ['n', 'values', 'allocate', 'pinv @ H', 'L2.values', 'LP (HiGHS)', 'LP/values',
         'allocate/values', 'values/pinv', 'max|t - t_LP|', 'max||W h - H||'],
        notes=['values = LinfAllocator.values (fast path), allocate = LinfAllocator.allocate '
               '(full result), pinv @ H with a precomputed W+, L2.values = L2Allocator.values.',
               f'Python loop overhead, included in every cell: {overhead:.0f} ns per command.',
               'Correctness columns: over every command; t = max_k |h_k| / h_max_k.'])
    results = {}
    for n in SIZES:
        array = WheelArray.symmetric(n, ELEVATION_DEG)
        linf = LinfAllocator(array)
        l2 = L2Allocator(array)
        pinv = pseudo_inverse(array.W)
        lp = LinfLP(array)
        cmds = list(random_commands(array, cfg['commands'], rng))
        lp_cmds = cmds[:cfg['lp_commands']]
        methods = {
            'values': (linf.values, cmds),
            'allocate': (linf.allocate, cmds),
            'pinv': (pinv.__matmul__, cmds),
            'l2': (l2.values, cmds),
            'lp': (lp.solve, lp_cmds),
        }
        samples = {k: [] for k in methods}
        for _ in range(cfg['repeats']):
            for key, (fn, args) in methods.items():
                samples[key].append(time_calls(fn, args))
        ns = {k: median(v) for k, v in samples.items()}
        # correctness over every command, against the LP
        lim = array.h_max
        err_t = 0.0
        err_res = 0.0
        for h_cmd in cmds:
            x = linf.values(h_cmd)
            _, t_lp = lp.solve(h_cmd)
            err_t = max(err_t, abs(float(np.max(np.abs(x) / lim)) - t_lp))
            err_res = max(err_res, float(np.linalg.norm(array.W @ x - h_cmd)))
        table.add(n, fmt_int(ns['values']), fmt_int(ns['allocate']), fmt_int(ns['pinv']),
                  fmt_int(ns['l2']), fmt_int(ns['lp']), fmt_ratio(ns['lp'] / ns['values']),
                  fmt_ratio(ns['allocate'] / ns['values']),
                  fmt_ratio(ns['values'] / ns['pinv']), fmt_sci(err_t), fmt_sci(err_res))
        results[n] = ns
    table.show(markdown)
    return results[BATCH_N]


def capacity_gain(cfg: dict, rng: np.random.Generator, markdown: bool) -> None:
    """Print how much farther the exact L-inf law reaches than the pseudo-inverse."""
    u = unit_vectors(cfg['directions'], rng)
    table = Table(
        f"Capacity gain: L-inf capacity / L2 capacity over {cfg['directions']} seeded "
        f'directions (units of one wheel h_max)',
        ['n', 'min', 'median', 'max', 'L-inf min cap', 'L2 min cap', 'worst-dir ratio',
         'sampled L-inf min'],
        notes=['min/median/max: of capacity(u) / l2_capacity(u) over the directions; '
               'worst-dir ratio = envelope.min_capacity / envelope.l2_min_capacity;',
               'sampled L-inf min: the smallest L-inf capacity among the directions '
               '(>= the exact min cap).'])
    for n in SIZES:
        env = Envelope(WheelArray.symmetric(n, ELEVATION_DEG), 'momentum')
        cap = env.capacity(u)
        ratio = cap / env.l2_capacity(u)
        table.add(n, f'{ratio.min():.3f}', f'{np.median(ratio):.3f}', f'{ratio.max():.3f}',
                  f'{env.min_capacity:.4f}', f'{env.l2_min_capacity:.4f}',
                  f'{env.min_capacity / env.l2_min_capacity:.3f}', f'{cap.min():.4f}')
    table.show(markdown)


class CompiledLinf:
    """
    Bench-only compiled L-inf batch kernel (bench/benchlib/linf_kernel.c through ctypes).

    It shows what a compiled kernel would buy; the package stays numpy only.
    """

    def __init__(self, linf: LinfAllocator):
        """
        Compile the kernel and keep the allocator's facet table (None members if no compiler).

        :param linf: a rank-3 allocator whose facets are all parallelograms
        """
        self.lib, self.how = compile_c('linf_kernel.c')
        self.w = np.ascontiguousarray(linf.level.w)
        self.w_star = np.ascontiguousarray(linf.w_star)
        if self.lib is not None:
            ptr = ctypes.POINTER(ctypes.c_double)
            self.lib.linf_batch.argtypes = [ptr, ctypes.c_long, ptr, ctypes.c_long, ptr,
                                            ctypes.c_long, ptr, ctypes.c_int]
            self.lib.linf_batch.restype = None

    def values(self, commands: np.ndarray, saturate: bool = False) -> np.ndarray:
        """
        Wheel values of a batch.

        :param commands: (N, 3) C-contiguous float64
        :param saturate: scale rows outside the envelope back to it
        :return: (N, n)
        """
        rows = commands.shape[0]
        n_f, n, _ = self.w_star.shape
        out = np.empty((rows, n))
        ptr = ctypes.POINTER(ctypes.c_double)
        self.lib.linf_batch(commands.ctypes.data_as(ptr), rows, self.w.ctypes.data_as(ptr), n_f,
                            self.w_star.ctypes.data_as(ptr), n, out.ctypes.data_as(ptr),
                            int(saturate))
        return out


def gather_einsum(linf: LinfAllocator, commands: np.ndarray) -> np.ndarray:
    """
    Run the previous batch L-inf path (the reference the new one is measured against).

    Per block of :data:`BLOCK` rows: the facet of each row, the (n, 3) matrix W*_f of each row
    gathered with ``np.take`` and contracted with an einsum over the tiny axes.

    :param linf: a rank-3 allocator whose facets are all parallelograms
    :param commands: (N, 3)
    :return: (N, n) wheel values
    """
    w_star = linf.w_star
    out = np.empty((commands.shape[0], w_star.shape[1]))
    for lo in range(0, commands.shape[0], BLOCK):
        yb = commands[lo:lo + BLOCK]
        np.einsum('nkj,nj->nk', np.take(w_star, linf.level.select(yb), axis=0), yb,
                  out=out[lo:lo + BLOCK])
    return out


def batch(cfg: dict, rng: np.random.Generator, markdown: bool) -> dict:
    """Measure and print batch throughput of every law at n = 6; return ns per command."""
    array = WheelArray.symmetric(BATCH_N, ELEVATION_DEG)
    linf = allocator(array, 'linf')
    l2 = allocator(array, 'l2')
    blend = allocator(array, 'blend', k=0.3)
    pinv_t = np.ascontiguousarray(pseudo_inverse(array.W).T)
    cmds = random_commands(array, cfg['batch'], rng)
    compiled = CompiledLinf(linf)
    methods = {
        'floor': ('H @ pinv.T (numpy floor: one GEMM)', lambda: cmds @ pinv_t),
        'l2': ('allocate_l2(array, H)', lambda: allocate_l2(array, cmds)),
        'l2_sat': ('allocate_l2(array, H, saturate=True)',
                   lambda: allocate_l2(array, cmds, saturate=True)),
        'linf': ('allocate_linf(array, H)  (README call)', lambda: allocate_linf(array, cmds)),
        'linf_sat': ('allocate_linf(array, H, saturate=True)',
                     lambda: allocate_linf(array, cmds, saturate=True)),
        'blend': ('allocate_blend(array, H, 0.3)', lambda: allocate_blend(array, cmds, 0.3)),
        'allocate': ('LinfAllocator.allocate(H)  (full result)', lambda: linf.allocate(cmds)),
        'l2_allocate': ('L2Allocator.allocate(H)  (full result)', lambda: l2.allocate(cmds)),
        'einsum': ('previous L-inf path: per-row W*_f gather + einsum',
                   lambda: gather_einsum(linf, cmds)),
    }
    if compiled.lib is not None:
        methods['compiled'] = ('compiled C kernel (bench-only prototype, ctypes)',
                               lambda: compiled.values(cmds))
    samples = {k: [] for k in methods}
    for _ in range(cfg['batch_repeats']):
        for key, (_, fn) in methods.items():
            samples[key].append(time_once(fn) * 1e9 / cfg['batch'])
    ns = {k: median(v) for k, v in samples.items()}
    x = linf.values(cmds)
    checks = {
        'max||W h - H|| (L-inf)': float(np.max(np.linalg.norm(x @ array.W.T - cmds, axis=1))),
        'max|allocate.values - values|': float(np.max(np.abs(linf.allocate(cmds).values - x))),
        'max|previous path - values|': float(np.max(np.abs(gather_einsum(linf, cmds) - x))),
        'max|L2 - H @ pinv.T|': float(np.max(np.abs(l2.values(cmds) - cmds @ pinv_t))),
        'max|blend - (0.7 L-inf + 0.3 L2)|': float(np.max(np.abs(
            blend.values(cmds) - (0.7 * x + 0.3 * (cmds @ pinv_t))))),
    }
    if compiled.lib is not None:
        checks['max|compiled - values|'] = float(np.max(np.abs(compiled.values(cmds) - x)))
    sample = cmds[:min(1000, cfg['batch'])]
    checks[f'max|batch - single| (first {len(sample)})'] = float(np.max(np.abs(
        np.array([linf.single(h)[0] for h in sample]) - x[:len(sample)])))
    table = Table(
        f"Batch at n = {BATCH_N}: {cfg['batch']:,} commands in one (N, 3) array, median of "
        f"{cfg['batch_repeats']} runs (interleaved)",
        ['call', 'ns / command', 'min ns', 'x floor', 'x L-inf', 'M commands / s'],
        notes=['x floor = over H @ pinv.T; x L-inf = over allocate_linf(array, H).',
               'Checks: ' + '; '.join(f'{k} = {v:.1e}' for k, v in checks.items()) + '.',
               'compiled: ' + compiled.how])
    for key, (label, _) in methods.items():
        table.add(label, f'{ns[key]:.1f}', f'{min(samples[key]):.1f}',
                  fmt_ratio(ns[key] / ns['floor']), fmt_ratio(ns[key] / ns['linf']),
                  f'{1e3 / ns[key]:.1f}')
    table.show(markdown)
    return ns


def targets(single: dict, batch_ns: dict, markdown: bool) -> None:
    """Print the targets and whether this run met them (informational only)."""
    table = Table('Targets (informational; the exit code is 0 either way)',
                  ['target', 'measured', 'result'])
    table.add(f'single command n = {BATCH_N}, values(): < {TARGET_SINGLE_NS / 1e3:g} us',
              f"{single['values'] / 1e3:.2f} us", verdict(single['values'] < TARGET_SINGLE_NS))
    ratio = single['lp'] / single['values']
    table.add(f'single command n = {BATCH_N}: >= {TARGET_LP_RATIO:g}x faster than the LP',
              fmt_ratio(ratio), verdict(ratio >= TARGET_LP_RATIO))
    table.add(f'batch n = {BATCH_N}, allocate_linf(array, H): <= {TARGET_BATCH_NS:g} ns / '
              f'command', f"{batch_ns['linf']:.1f} ns",
              verdict(batch_ns['linf'] <= TARGET_BATCH_NS))
    cheapest = min(('l2', 'linf', 'blend'), key=batch_ns.get)
    table.add(f'batch n = {BATCH_N}: L2 is the cheapest law', f'cheapest: {cheapest}',
              verdict(cheapest == 'l2'))
    table.show(markdown)


def main(argv=None) -> int:
    """
    Run the allocation benchmark and print its tables.

    :param argv: command-line arguments (default ``sys.argv[1:]``)
    :return: 0
    """
    args = parse_args('Benchmark the exact L-inf allocator against L2 and an LP.', argv)
    cfg = QUICK if args.quick else FULL
    rng = np.random.default_rng(args.seed)
    settings = dict(cfg, seed=args.seed, quick=args.quick, elevation_deg=ELEVATION_DEG)
    print_report(machine_report('rw_allocator allocation benchmark', settings), args.markdown)
    single = single_command(cfg, rng, args.markdown)
    capacity_gain(cfg, rng, args.markdown)
    batch_ns = batch(cfg, rng, args.markdown)
    targets(single, batch_ns, args.markdown)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
