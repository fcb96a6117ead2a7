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
The batch kernel of the L-inf law: many commands at once by grouped facet products.

:func:`direct_batch` serves :class:`~rw_allocator.allocation.laws.LinfAllocator` (and the
blend) for a batch (N, 3) on a rank-3 array whose facets are all parallelograms; its work
arrays are kept per thread. :func:`peak_fraction` is the largest wheel fraction of one row or
of each row of a batch.
"""

from __future__ import annotations

import threading
from typing import Optional, Tuple

import numpy as np

from rw_allocator.allocation.minimax import BLOCK, MinimaxLevel
from rw_allocator.allocation.result import NEAR_BOUNDARY

__all__ = ['CHUNK', 'direct_batch', 'frozen', 'peak_fraction']


def frozen(arr: np.ndarray) -> np.ndarray:
    """Mark a configure-time product read-only (the laws' allocators are shared)."""
    arr.setflags(write=False)
    return arr


#: Rows per chunk of the grouped batch product (a few :data:`BLOCK` s of facet selection).
CHUNK = 2 * BLOCK

_RANK = frozen(np.arange(CHUNK))

#: Work arrays of the batch path, per thread, reused from call to call: a fresh array of a
#: few hundred kB costs page faults on every call (about as much as the work itself).
_SCRATCH = threading.local()


def _work(name: str, shape: Tuple[int, ...], dtype=np.float64) -> np.ndarray:
    """
    Return this thread's work array of a name, shape and dtype (contents undefined).

    :param name: what it is for
    :param shape: its shape
    :param dtype: its dtype
    :return: the array, the same object on every call with the same arguments
    """
    pool = getattr(_SCRATCH, 'pool', None)
    if pool is None:
        pool = _SCRATCH.pool = {}
    k = (name, shape, np.dtype(dtype).str)
    arr = pool.get(k)
    if arr is None:
        arr = pool[k] = np.empty(shape, dtype=dtype)
    return arr


def direct_batch(level: MinimaxLevel, w_star_t: np.ndarray, c: np.ndarray, saturate: bool,
                 signed: bool, limits: np.ndarray, refine_w: Optional[np.ndarray] = None):
    """
    Batch minimax of a rank-3 array whose facets are all parallelograms.

    Per chunk: the facet of every row (:meth:`MinimaxLevel.select`, block by block), the rows
    grouped by facet with a stable counting sort, one (rows, 3) x (3, n) product per facet
    (W*_f^T, limits folded in) and the rows put back in order. Grouping turns the per-row
    gather-and-contract of a 3 x n matrix (an einsum over tiny axes) into a few BLAS products.

    :param level: the top minimax level (every facet a leaf)
    :param w_star_t: W*_f^T per facet pair, (F, 3, n)
    :param c: commands (N, 3)
    :param saturate: scale rows outside the envelope back to its boundary
    :param signed: also return the facets and ``w_f . c``
    :param limits: the limits (n,), to clip saturated rows to
    :param refine_w: W (3, n) for one step of iterative refinement per group (an
        ill-conditioned table, :data:`REFINE_TOL`), None for none
    :return: (values (N, n), facet (N,) or None, signed w_f . c (N,) or None)
    """
    rows = c.shape[0]
    n_f, _, n = w_star_t.shape
    # 8/16-bit facet keys: numpy sorts them stably by radix sort, in linear time
    key = _work('key', (CHUNK,), np.uint8 if n_f <= 256 else (
        np.uint16 if n_f <= 65536 else np.intp))
    back = _work('back', (CHUNK,), np.intp)
    ys_all = _work('ys', (CHUNK, 3))
    xs_all = _work('xs', (CHUNK, n))
    t_all = _work('t', (CHUNK,))
    proj = _work('proj', (n_f, BLOCK))
    out = np.empty((rows, n))
    facet = np.empty(rows, dtype=np.intp) if signed else None
    ts = np.empty(rows) if signed else None
    need_t = saturate or signed
    for lo in range(0, rows, CHUNK):
        yc = c[lo:lo + CHUNK]
        m = yc.shape[0]
        f = key[:m]
        for s in range(0, m, BLOCK):
            yb = yc[s:s + BLOCK]
            f[s:s + BLOCK] = level.select(yb, proj if yb.shape[0] == proj.shape[1] else None)
        order = np.argsort(f, kind='stable')
        ys = np.take(yc, order, axis=0, out=ys_all[:m])
        xs = xs_all[:m]
        t = t_all[:m]
        start = 0
        for g, end in enumerate(np.bincount(f, minlength=n_f).cumsum().tolist()):
            if end > start:
                np.dot(ys[start:end], w_star_t[g], out=xs[start:end])
                if refine_w is not None:
                    xs[start:end] += (ys[start:end] - xs[start:end] @ refine_w.T) @ w_star_t[g]
                if need_t:
                    np.dot(ys[start:end], level.w[g], out=t[start:end])
            start = end
        if saturate:
            ta = np.abs(t)
            over = ta > 1.0
            xs[over] /= ta[over, None]
            near = ta > NEAR_BOUNDARY             # rounding at the boundary: clip
            xs[near] = np.clip(xs[near], -limits, limits)
        inv = back[:m]
        inv[order] = _RANK[:m]
        np.take(xs, inv, axis=0, out=out[lo:lo + m])
        if signed:
            facet[lo:lo + m] = f
            np.take(t, inv, out=ts[lo:lo + m])
    return out, facet, ts


def peak_fraction(values: np.ndarray, limits: np.ndarray):
    """
    Largest wheel fraction ``max_k |values_k| / L_k`` of one row or of each row of a batch.

    :param values: (n,) or (N, n)
    :param limits: (n,)
    :return: float or (N,); for a batch, one pass per wheel over the column of a chunk that
        stays in cache (a numpy reduction along rows of n elements costs several times more)
    """
    if values.ndim == 1:
        return (np.abs(values) / limits).max()
    peak = np.empty(values.shape[0])
    for lo in range(0, values.shape[0], CHUNK):
        v = values[lo:lo + CHUNK]
        p = peak[lo:lo + CHUNK]
        np.divide(np.abs(v[:, 0]), limits[0], out=p)
        for k in range(1, v.shape[1]):
            np.maximum(p, np.abs(v[:, k]) / limits[k], out=p)
    return peak
