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
Where the time of an allocation goes: the pieces of the fast path, timed one by one.

Run from the repository root::

    PYTHONPATH=. python3 bench/profile_fast_path.py [--quick] [--markdown] [--n 6]

Unlike the other bench scripts this one reaches into the allocator's internals, so that each
step of ``values`` and ``allocate`` can be timed alone: it wraps an internal method for one
call of the public method, records the arguments it got, and re-times it with them (so the
internal signatures may change); a step whose method is gone is printed as ``n/a``. Beside the
steps it times the numpy building blocks they are made of, on the same shapes, and a few
candidate rewrites of the two hot paths, written here as plain functions (prototypes, not the
package's code) and checked against ``LinfAllocator.values`` before they are timed.

Every row of a table is measured interleaved with the others inside each repeat; a cell is the
median over repeats.
"""

from __future__ import annotations

import cProfile
import io
import pstats

from benchlib import (machine_report, median, parse_args, print_report, Table, time_calls,
                      time_once)
import numpy as np
from rw_allocator import LinfAllocator, WheelArray
from rw_allocator.allocation import laws
from rw_allocator.allocation.envelope import Envelope
from rw_allocator.geometry.linalg import pseudo_inverse

ELEVATION_DEG = 35.26

FULL = {'commands': 2000, 'repeats': 15, 'batch': 10 ** 6, 'batch_repeats': 7, 'block': 4096,
        'block_repeats': 41}
QUICK = {'commands': 200, 'repeats': 3, 'batch': 10 ** 5, 'batch_repeats': 2, 'block': 4096,
         'block_repeats': 3}


def measure(rows, repeats: int, per_call):
    """
    Time named pieces interleaved and return their medians.

    :param rows: list of (name, callable or None); None is reported as n/a
    :param repeats: repeats; every row is timed once per repeat
    :param per_call: function (callable) -> ns for one measurement of a row
    :return: dict name -> median ns (None where n/a)
    """
    samples = {name: [] for name, _ in rows}
    for _ in range(repeats):
        for name, fn in rows:
            if fn is not None:
                samples[name].append(per_call(fn))
    return {name: (median(v) if v else None) for name, v in samples.items()}


def table_of(title, result, total_key, notes=()):
    """Build a table of pieces with their share of the row named ``total_key``."""
    table = Table(title, ['piece', 'ns', 'share'], notes=notes)
    total = result.get(total_key)
    for name, ns in result.items():
        if ns is None:
            table.add(name, *(('', '') if name.endswith(':') else ('n/a', 'n/a')))
        else:
            share = f'{100 * ns / total:.0f}%' if total else '-'
            table.add(name, f'{ns:,.1f}', share)
    return table


# ---------------------------------------------------------------------- prototypes
class SingleProto:
    """
    Candidate single-command fast path: the same facet selection, fewer numpy calls.

    W*_f is stored pre-multiplied by the limits (``LinfAllocator.w_star``), so there is no
    ``x * limits`` pass; the facet is chosen with the ndarray *methods* ``argmax``/``argmin``
    (numpy 2's ``np.argmax`` function costs about 1 us of dispatch on a 15-element vector) and
    the mat-vecs use ``ndarray.dot`` (cheaper to call than ``@`` for tiny operands).
    Valid for arrays whose facets are all parallelograms (``level.all_leaves``).
    """

    def __init__(self, linf: LinfAllocator):
        """Take the configure-time products of an allocator."""
        self.w = np.ascontiguousarray(linf.level.w)
        self.w_star = np.ascontiguousarray(linf.w_star)
        self.w2 = np.vstack([self.w, -self.w])
        self.w_star2 = np.concatenate([self.w_star, self.w_star])

    def abs_argmax(self, c):
        """Select the facet with ``abs(p).argmax()``."""
        c = np.asarray(c, dtype=float)
        p = self.w.dot(c)
        return self.w_star[abs(p).argmax()].dot(c)

    def stacked(self, c):
        """One argmax over ``[w; -w]`` and a table ``[W*; W*]`` indexed by it (no branch)."""
        c = np.asarray(c, dtype=float)
        return self.w_star2[self.w2.dot(c).argmax()].dot(c)

    def max_min(self, c):
        """Select from ``argmax``/``argmin`` of the signed projections (no ``abs``)."""
        c = np.asarray(c, dtype=float)
        p = self.w.dot(c)
        f = p.argmax()
        g = p.argmin()
        if -p[g] > p[f]:
            f = g
        return self.w_star[f].dot(c)


class BatchProto:
    """
    Candidate batch path (per block): F-major projections, packed-key argmax, ``np.take``.

    ``|w_f . y|`` is non-negative, so its IEEE bit pattern orders like an int64. Clearing the
    low ``ceil(log2 F)`` mantissa bits and writing the facet's rank there turns argmax into a
    plain ``np.maximum.reduce`` over axis 0 of an (F, N) array, which numpy vectorizes across N
    (``argmax(axis=1)`` on (N, F) instead loops over rows). The low bits change |w_f . y| by at
    most 2^(bits - 52) relative, so only facets tied to ~1e-14 can swap: on their common edge
    both give the same wheel values (the law is continuous), so the result does not change
    beyond rounding. Lower facet index wins exact ties, as with ``argmax``.
    """

    def __init__(self, linf: LinfAllocator):
        """Take the configure-time products of an allocator."""
        self.w = np.ascontiguousarray(linf.level.w)
        self.w_star = np.ascontiguousarray(linf.w_star)
        n_f = self.w.shape[0]
        bits = max(1, int(np.ceil(np.log2(n_f))))
        self.n_f = n_f
        self.mask = np.int64((1 << bits) - 1)
        self.keys = (n_f - 1 - np.arange(n_f)).astype(np.int64)[:, None]

    def facets(self, y):
        """Active facet index of each row of y (N, 3)."""
        key = np.abs(self.w @ y.T).view(np.int64)
        key &= ~self.mask
        key |= self.keys
        return (self.n_f - 1) - (np.maximum.reduce(key, axis=0) & self.mask)

    def block(self, y):
        """Wheel values of one block of commands y (N, 3)."""
        return np.einsum('nkj,nj->nk', np.take(self.w_star, self.facets(y), axis=0), y)

    def values(self, y, block=4096):
        """Wheel values of a batch, block by block."""
        out = np.empty((y.shape[0], self.w_star.shape[1]))
        for lo in range(0, y.shape[0], block):
            out[lo:lo + block] = self.block(y[lo:lo + block])
        return out


# ---------------------------------------------------------------------- sections
def spy(obj, name, call):
    """
    Run ``call()`` with ``obj.name`` wrapped and return what its first call received.

    This keeps the piece timings independent of the internal signatures: a piece is re-run
    with exactly the arguments the public method passed it.

    :return: (the original callable, args, kwargs), or None if there is no such attribute or
        ``call`` never reached it
    """
    orig = getattr(obj, name, None)
    if orig is None:
        return None
    seen = []

    def wrapper(*args, **kwargs):
        if not seen:
            seen.append((args, kwargs))
        return orig(*args, **kwargs)

    own = name in vars(obj)        # a module's function or an instance attribute: put back
    setattr(obj, name, wrapper)
    try:
        call()
    finally:
        if own:
            setattr(obj, name, orig)
        else:
            delattr(obj, name)
    return (orig, *seen[0]) if seen else None


def replay(spied, per_item=True):
    """Turn a :func:`spy` record into a callable that repeats the call (None stays None)."""
    if spied is None:
        return None
    fn, args, kwargs = spied
    if per_item:
        return lambda _: fn(*args, **kwargs)
    return lambda: fn(*args, **kwargs)


def single_section(cfg, n, rng, markdown):
    """Time the pieces of values() and allocate() for one command."""
    array = WheelArray.symmetric(n, ELEVATION_DEG)
    linf = LinfAllocator(array)
    cmds = list(rng.standard_normal((cfg['commands'], 3)) * 0.5 * Envelope(array).min_capacity)
    y = cmds[0]
    lvl = linf.level
    n_f = lvl.w.shape[0]
    w = np.ascontiguousarray(lvl.w)
    w2 = np.vstack([w, -w])
    p2 = w2 @ y
    f2 = int(p2.argmax())
    f = f2 % n_f
    mats = np.ascontiguousarray(lvl.matrices)
    x = mats[f] @ y
    limits = np.asarray(linf.limits)
    single = SingleProto(linf)
    protos = [single.abs_argmax, single.max_min, single.stacked] if lvl.all_leaves else []
    for proto in protos:
        worst = max(float(np.max(np.abs(proto(c) - linf.values(c)))) for c in cmds)
        if worst > 1e-12:
            raise AssertionError(f'prototype {proto.__name__} disagrees with values(): {worst}')

    def each(fn):
        return lambda _: fn()

    rows = [
        ('values(H) total', linf.values),
        ('  single(H) total', replay(spy(linf, 'single', lambda: linf.values(y)))),
        ('    _one(H) (facet choice + W*_f)', replay(spy(linf, '_one', lambda: linf.values(y)))),
        ('allocate(H) total', linf.allocate),
        ('  _prepare(H)', replay(spy(linf, '_prepare', lambda: linf.allocate(y)))),
        ('  _reachable(c)', replay(spy(linf, '_reachable', lambda: linf.allocate(y)))),
        ('  _one(y) (facet selection, values)',
         replay(spy(linf, '_one', lambda: linf.allocate(y)))),
        ('  _finish(...) (result object)', replay(spy(linf, '_finish', lambda: linf.allocate(y)))),
        ('pinv @ H (L2 floor)', pseudo_inverse(array.W).__matmul__),
        ('building blocks:', None),
        ('  np.asarray(H, dtype=float)', lambda c: np.asarray(c, dtype=float)),
        (f'  w2 @ H  ({2 * n_f}x3 mat-vec, @ operator)', w2.__matmul__),
        ('  w2.dot(H)  (same, ndarray.dot)', w2.dot),
        ('  proj.argmax()  (method)', each(p2.argmax)),
        ('  np.argmax(proj)  (function)', each(lambda: np.argmax(p2))),
        ('  int(f2), float(proj[f2]), leaf[f]',
         each(lambda: (int(f2), float(p2[f2]), lvl.leaf[f]))),
        (f'  matrices[f] @ H  ({n}x3, @)', lambda c: mats[f] @ c),
        (f'  matrices[f].dot(H)  ({n}x3, dot)', lambda c: mats[f].dot(c)),
        ('  x * limits', each(lambda: x * limits)),
        ('candidate rewrites (prototypes):', None),
    ]
    names = {'abs_argmax': 'abs(w.dot(H)).argmax(); W*[f].dot(H)',
             'max_min': 'w.dot(H) argmax/argmin; W*[f].dot(H)',
             'stacked': 'w2.dot(H).argmax(); W*2[f2].dot(H)'}
    for proto in protos:
        rows.append(('  ' + names[proto.__name__], proto))
    result = measure(rows, cfg['repeats'], lambda fn: time_calls(fn, cmds))
    overhead = median(time_calls(lambda c: None, cmds) for _ in range(cfg['repeats']))
    table_of(f'Single command, n = {n} (F = {n_f} facet pairs): median ns per call, '
             f"{cfg['commands']} commands x {cfg['repeats']} repeats",
             result, 'values(H) total',
             notes=[f'Python loop overhead {overhead:.0f} ns is included in every row; '
                    'share = of values(H) total; W* = LinfAllocator.w_star (limits folded in),',
                    'w2 = [w; -w], W*2 = [W*; W*]. Prototypes are checked against values() '
                    'first (max diff <= 1e-12).']).show(markdown)
    profile_allocate(linf, cmds, markdown)


def profile_allocate(linf, cmds, markdown):
    """Print cProfile's top functions (own time) of allocate() on single commands."""
    prof = cProfile.Profile()
    prof.enable()
    for c in cmds:
        linf.allocate(c)
    prof.disable()
    stream = io.StringIO()
    stats = pstats.Stats(prof, stream=stream)
    table = Table(f'cProfile of allocate(H), {len(cmds)} single commands: top functions by '
                  'own time (the profiler inflates small calls)',
                  ['function', 'calls / command', 'own us / command', 'cum us / command'])
    entries = sorted(stats.stats.items(), key=lambda kv: kv[1][2], reverse=True)[:12]
    for (path, line, name), (_, ncalls, tottime, cumtime, _) in entries:
        where = f"{path.split('/')[-1]}:{line}({name})" if line else name
        table.add(where, f'{ncalls / len(cmds):.0f}', f'{tottime * 1e6 / len(cmds):.2f}',
                  f'{cumtime * 1e6 / len(cmds):.2f}')
    table.show(markdown)


def batch_section(cfg, n, rng, markdown):
    """Time the pieces of values() and allocate() on a batch, and the batch prototype."""
    array = WheelArray.symmetric(n, ELEVATION_DEG)
    linf = LinfAllocator(array)
    lvl = linf.level
    big = rng.standard_normal((cfg['batch'], 3)) * 0.5 * Envelope(array).min_capacity
    count = cfg['batch']
    proto = BatchProto(linf)
    diff = float(np.max(np.abs(proto.values(big) - linf.values(big))))
    if diff > 1e-12:
        raise AssertionError(f'batch prototype disagrees with values(): {diff}')
    x = lvl.solve(big)[0]
    limits = np.asarray(linf.limits)
    pinv_t = np.ascontiguousarray(pseudo_inverse(array.W).T)

    def batch_spy(obj, name, call):
        return replay(spy(obj, name, call), per_item=False)

    rows = [
        ('values(H) total', lambda: linf.values(big)),
        ('  _direct_batch (grouped products)',
         batch_spy(laws, '_direct_batch', lambda: linf.values(big))),
        ('  level.solve(H) (previous path)', lambda: lvl.solve(big, signed=False)),
        ('  x * limits', lambda: x * limits),
        ('allocate(H) total', lambda: linf.allocate(big)),
        ('  _prepare(H)', batch_spy(linf, '_prepare', lambda: linf.allocate(big))),
        ('  _many(y)', batch_spy(linf, '_many', lambda: linf.allocate(big))),
        ('  _finish(...) (result arrays)',
         batch_spy(linf, '_finish', lambda: linf.allocate(big))),
        ('H @ pinv.T (L2 floor)', lambda: big @ pinv_t),
        ('prototype batch values (blocks of 4096)', lambda: proto.values(big)),
    ]
    result = measure(rows, cfg['batch_repeats'], lambda fn: time_once(fn) * 1e9 / count)
    table_of(f'Batch, n = {n}: {count:,} commands, median ns per command over '
             f"{cfg['batch_repeats']} runs", result, 'values(H) total',
             notes=['share = of values(H) total. The prototype is checked against values() '
                    f'first (max diff {diff:.1e}).']).show(markdown)

    blk = cfg['block']
    y = np.ascontiguousarray(big[:blk])
    n_f = lvl.w.shape[0]
    w = np.ascontiguousarray(lvl.w)
    w2 = np.vstack([w, -w])
    proj = y @ w.T
    f = np.abs(proj).argmax(axis=1)
    f2 = np.where(proj[np.arange(blk), f] < 0, f + n_f, f)
    mats = np.ascontiguousarray(lvl.matrices)
    gathered = mats[f]
    rows = [
        ('values(y) total (one block)', lambda: linf.values(y)),
        ('  select(y) (facet choice)', batch_spy(lvl, 'select', lambda: linf.values(y))),
        ('building blocks:', None),
        (f'  w2 @ y.T  ({2 * n_f}, B) projections', lambda: w2 @ y.T),
        (f'  w @ y.T  ({n_f}, B) projections', lambda: w @ y.T),
        ('  y @ w.T  (B, F) projections', lambda: y @ w.T),
        ('  np.abs (B, F)', lambda: np.abs(proj)),
        ('  argmax(axis=1) on (B, F)', lambda: np.abs(proj).argmax(axis=1)),
        ('  np.where(f2 >= F, f2 - F, f2)', lambda: np.where(f2 >= n_f, f2 - n_f, f2)),
        ("  einsum('bj,bj->b', w[f], y)  (signed t)", lambda: np.einsum('bj,bj->b', w[f], y)),
        ('  matrices[f]  (fancy-index gather)', lambda: mats[f]),
        ('  np.take(matrices, f, axis=0)', lambda: np.take(mats, f, axis=0)),
        ("  einsum('nkj,nj->nk', M[f], y)", lambda: np.einsum('nkj,nj->nk', gathered, y)),
        ('candidate rewrite (prototype):', None),
        ('  block total', lambda: proto.block(y)),
        ('  |w @ y.T| packed-key argmax (F rows)', lambda: proto.facets(y)),
    ]
    result = measure(rows, cfg['block_repeats'], lambda fn: time_once(fn) * 1e9 / blk)
    table_of(f'One block of {blk} commands, n = {n}: median ns per command over '
             f"{cfg['block_repeats']} runs", result, 'values(y) total (one block)',
             notes=['share = of values(y) total.']).show(markdown)


def main(argv=None) -> int:
    """
    Profile the single-command and batch paths and print where the time goes.

    :param argv: command-line arguments (default ``sys.argv[1:]``)
    :return: 0
    """
    def extra(parser):
        parser.add_argument('--n', type=int, default=6, help='wheel count (default 6)')
    args = parse_args('Time the pieces of the allocation fast path.', argv, extra)
    cfg = QUICK if args.quick else FULL
    rng = np.random.default_rng(args.seed)
    settings = dict(cfg, n=args.n, seed=args.seed, quick=args.quick)
    print_report(machine_report('rw_allocator fast-path profile', settings), args.markdown)
    single_section(cfg, args.n, rng, args.markdown)
    batch_section(cfg, args.n, rng, args.markdown)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
