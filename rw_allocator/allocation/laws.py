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
Distribution laws: exact L-inf (minimax), L2 (pseudo-inverse) and their blend (paper Eq. 46).

The same laws serve momentum (``kind='momentum'``: ``H_B`` [N m s] -> wheel momenta
[N m s], limits ``h_max``) and torque (``kind='torque'``: ``W u`` [N m] -> wheel torques
[N m], limits ``tau_max``, paper Eq. 47). The vector distributed is always ``W @ values``; the
sign convention of a body-torque command (``W u = -torque_B``) belongs to the caller.
"""

from __future__ import annotations

from dataclasses import dataclass
import functools

import numpy as np

from rw_allocator.allocation.minimax import BLOCK, MinimaxLevel, top_level
from rw_allocator.geometry.linalg import complement, orthonormal_basis, pseudo_inverse
from rw_allocator.geometry.wheel_array import check_kind, WheelArray

#: A wheel whose |value| is within this fraction of its limit counts as saturated.
SATURATION_TOL = 1e-9

LAWS = ('linf', 'l2', 'blend')


@dataclass(slots=True)
class Allocation:
    """
    What an allocation achieved and what it could not (treat as read-only).

    Array fields have a leading batch axis N when the command was a batch (N, 3). The
    derived quantities (achieved, unallocated, saturation, facet pair) are computed on access,
    so the per-command cost is only what the caller reads.
    """

    law: str                     #: 'linf', 'l2' or 'blend'
    kind: str                    #: 'momentum' or 'torque'
    values: np.ndarray           #: (n,) wheel momenta [N m s] or torques [N m]
    command: np.ndarray          #: (3,) the vector asked for, W-space [N m s] or [N m]
    utilization: np.ndarray      #: envelope fraction of the command, max_f |w_f . command|
    peak_fraction: np.ndarray    #: max_k |values_k| / L_k after any scaling (H0 / L)
    scale: np.ndarray            #: factor applied to the command (1, or < 1 when saturated)
    facet: np.ndarray            #: active facet pair of the envelope (index), -1 for L2
    facet_side: np.ndarray       #: +1 or -1: which of the two parallel facets, 0 for L2
    limits: np.ndarray           #: (n,) the limits used [N m s] or [N m]
    W: np.ndarray                #: (3, n) distribution matrix
    pair_table: np.ndarray       #: (F + 1, 2) ordered pair per facet (last row: none)
    projector: object = None     #: projector onto the reachable subspace, None at rank 3

    @property
    def achieved(self) -> np.ndarray:
        """Return W @ values, the vector the wheels deliver."""
        return self.values @ self.W.T

    @property
    def unallocated(self) -> np.ndarray:
        """Return command - achieved: what the wheels could not deliver."""
        return self.command - self.achieved

    @property
    def saturated(self) -> np.ndarray:
        """Return per wheel whether it sits at its limit (bool, (n,))."""
        return np.abs(self.values) >= self.limits * (1.0 - SATURATION_TOL)

    @property
    def facet_pair(self) -> np.ndarray:
        """
        Return the paper's ordered facet pair (i, j), 0-based, of the active facet.

        ``(-1, -1)`` for the L2 law and for zonogon facets of three or more coplanar wheels.
        """
        pairs = self.pair_table[self.facet]
        side = np.asarray(self.facet_side)
        if side.ndim == 0:
            return pairs[::-1].copy() if side < 0 else pairs.copy()
        pairs = pairs.copy()
        pairs[side < 0] = pairs[side < 0][:, ::-1]
        return pairs

    @property
    def margin(self) -> np.ndarray:
        """Return the distance to the envelope edge along the command, 1 - utilization."""
        return 1.0 - self.utilization

    @property
    def lost(self) -> np.ndarray:
        """Return the part of the command along axes the wheels cannot act on (rank < 3)."""
        if self.projector is None:
            return np.zeros_like(self.command)
        return self.command - self.command @ self.projector

    @property
    def within_envelope(self) -> np.ndarray:
        """
        Tell whether the wheels can deliver the whole command.

        True when the utilization is at most 1 and no part of the command lies along a lost
        axis of a rank-deficient array.
        """
        inside = self.utilization <= 1.0 + SATURATION_TOL
        if self.projector is None:
            return inside
        lost = np.linalg.norm(self.lost, axis=-1)
        return inside & (lost <= 1e-9 * np.maximum(1.0, np.linalg.norm(self.command, axis=-1)))


class _Law:
    """Shared configure-time data and result assembly of the distribution laws."""

    law = ''

    def __init__(self, array: WheelArray, kind: str = 'momentum'):
        check_kind(kind)
        self.array = array
        self.kind = kind
        self.limits = array.limits(kind)
        self.generators = array.generators(kind)
        self.level: MinimaxLevel = top_level(self.generators)
        basis = orthonormal_basis(array.axes)
        #: projector onto the reachable subspace (identity for a rank-3 array)
        self.projector = basis.T @ basis if basis.shape[0] < 3 else None
        #: unit vectors the array cannot act along (shape (3 - rank, 3))
        self.lost_axes = complement(basis)
        self._pinv = pseudo_inverse(array.W)
        self._W = array.W
        self._pairs = self._pair_lookup()

    def _prepare(self, command) -> np.ndarray:
        c = np.asarray(command, dtype=float)
        if c.shape[-1:] != (3,) or c.ndim > 2:
            raise ValueError(f'command must have shape (3,) or (N, 3), got shape {c.shape}')
        if not np.isfinite(c).all():
            raise ValueError('command must be finite (no NaN or Inf)')
        return c

    def _reachable(self, c: np.ndarray) -> np.ndarray:
        return c if self.projector is None else c @ self.projector

    def _linf(self, y: np.ndarray):
        """Minimax fractions, active facet and signed utilization, for (3,) or (N, 3)."""
        if y.ndim == 1:
            x, f, ts = self.level.solve1(y)
            return x, np.intp(f), ts
        return self.level.solve(y)

    def _finish(self, c, values, saturate, util, facet, side) -> Allocation:
        peak = (np.abs(values) / self.limits).max(axis=-1)
        if c.ndim == 1:
            util, peak, facet, side = float(util), float(peak), int(facet), int(side)
            scale = 1.0
            if saturate and peak > 1.0:
                scale = 1.0 / peak
                values = values * scale
                peak = 1.0
        else:
            scale = np.ones(c.shape[0])
            if saturate:
                over = peak > 1.0
                scale[over] = 1.0 / peak[over]
                values = values * scale[:, None]
                peak = np.minimum(peak, 1.0)
            side = side.astype(np.int8)
        return Allocation(self.law, self.kind, values, c, util, peak, scale, facet, side,
                          self.limits, self._W, self._pairs, self.projector)

    def _pair_lookup(self) -> np.ndarray:
        """
        Ordered pair (a, b) per facet with (w_a x w_b) along the canonical normal.

        The last row, (-1, -1), serves laws and facets without a parallelogram pair.
        """
        lvl = self.level
        out = np.full((len(lvl.free) + 1, 2), -1, dtype=int)
        if lvl.dim != 3:
            return out
        a = self.array.axes
        for f, free in enumerate(lvl.free):
            if len(free) == 2:
                i, j = free
                if np.cross(a[i], a[j]) @ lvl.normals[f] < 0:
                    i, j = j, i
                out[f] = (i, j)
        out.setflags(write=False)
        return out

    def utilization(self, c: np.ndarray) -> np.ndarray:
        """
        Envelope fraction of commands (see :meth:`Envelope.utilization`).

        :param c: shape (3,) or (N, 3)
        :return: scalar or (N,)
        """
        return np.max(np.abs(self._reachable(c) @ self.level.w.T), axis=-1)


class LinfAllocator(_Law):
    """
    Exact minimax (L-inf) distribution by facet selection (paper Eqs. 11-15, 20).

    The configure-time products are the facet vectors w_ij and one matrix W*_ij per pair of
    parallel facets; :meth:`allocate` selects the facet by ``max |w_ij . H|`` and applies its
    matrix. For any command ``W @ values == command`` (the part outside the span of a
    rank-deficient array excepted); ``utilization > 1`` says the wheels cannot deliver it.
    """

    law = 'linf'

    def __init__(self, array: WheelArray, kind: str = 'momentum'):
        """
        Build the facet tables of an array (configure time).

        :param array: the wheel array
        :param kind: ``'momentum'`` (limits h_max) or ``'torque'`` (limits tau_max)
        """
        super().__init__(array, kind)
        self._direct = None
        if self.level.all_leaves and self.projector is None:
            ws = self.w_star
            self._direct = np.concatenate([ws, ws])
            self._direct.setflags(write=False)

    @property
    def w_star(self) -> np.ndarray:
        """
        W*_ij per pair of parallel facets, shape (F, n, 3), in physical units (paper Eq. 15).

        ``values = w_star[f] @ command`` on facet pair f. Zonogon facets of defective arrays
        (three or more coplanar axes) have no single matrix: their rows hold only the
        saturated wheels; the allocator recurses into the facet plane for them.
        """
        return self.limits[None, :, None] * self.level.matrices

    def allocate(self, command, saturate: bool = False) -> Allocation:
        """
        Distribute a vector over the wheels with the minimax (L-inf) law.

        :param command: total wheel momentum [N m s] or W-space torque [N m], (3,) or (N, 3)
        :param saturate: scale a command outside the envelope back to the boundary along its
            own direction (never per-wheel clipping, which would turn it); the rest is reported
            as ``unallocated``
        :return: the allocation and what it could not do
        """
        c = self._prepare(command)
        x, facet, ts = self._linf(self._reachable(c))
        return self._finish(c, x * self.limits, saturate, np.abs(ts), facet, np.sign(ts))

    def values(self, command, saturate: bool = False) -> np.ndarray:
        """
        Return only the wheel values of :meth:`allocate` (the fast path).

        :param command: (3,) or (N, 3) [N m s] or [N m]
        :param saturate: see :meth:`allocate`
        :return: (n,) or (N, n)
        """
        c = np.asarray(command, dtype=float)
        if c.ndim == 1:
            if self._direct is not None:
                # every facet a parallelogram: one argmax and one W*_ij (limits folded in)
                f2 = self.level._w2.dot(c).argmax()
                h = self._direct[f2].dot(c)
                if saturate:
                    t = self.level._w2[f2].dot(c)
                    if t > 1.0:
                        h = h / t
                return h
            x, _, ts = self.level.solve1(c if self.projector is None else self.projector @ c)
            if saturate and abs(ts) > 1.0:
                x = x / abs(ts)
            return x * self.limits
        if self._direct is not None:
            return self._batch_direct(c, saturate)
        x, _, ts = self.level.solve(self._reachable(c), signed=saturate)
        if saturate:
            t = np.abs(ts)
            over = t > 1.0
            x[over] /= t[over, None]
        x *= self.limits
        return x

    def _batch_direct(self, c: np.ndarray, saturate: bool) -> np.ndarray:
        """Batch of a rank-3 array whose facets are all parallelograms: W*_ij in blocks."""
        lvl = self.level
        ws = self._direct[:lvl.w.shape[0]]
        out = np.empty((c.shape[0], self.array.n))
        for lo in range(0, c.shape[0], BLOCK):
            yb = c[lo:lo + BLOCK]
            f = lvl.select(yb)
            ob = out[lo:lo + BLOCK]
            np.einsum('nkj,nj->nk', np.take(ws, f, axis=0), yb, out=ob)
            if saturate:
                t = np.abs(np.einsum('bj,bj->b', np.take(lvl.w, f, axis=0), yb))
                over = t > 1.0
                ob[over] /= t[over, None]
        return out


class L2Allocator(_Law):
    """Pseudo-inverse (L2) distribution ``values = W+ command`` (paper Eqs. 21-22)."""

    law = 'l2'

    def allocate(self, command, saturate: bool = False) -> Allocation:
        """
        Distribute a vector with the minimum-norm (L2) law.

        :param command: (3,) or (N, 3) [N m s] or [N m]
        :param saturate: scale back along the command until no wheel exceeds its limit
        :return: the allocation
        """
        c = self._prepare(command)
        none = np.full(c.shape[:-1], -1, dtype=np.intp)
        return self._finish(c, c @ self._pinv.T, saturate, self.utilization(c), none,
                            np.zeros(c.shape[:-1]))

    def values(self, command, saturate: bool = False) -> np.ndarray:
        """
        Return only the wheel values of :meth:`allocate`.

        :param command: (3,) or (N, 3)
        :param saturate: see :meth:`allocate`
        :return: (n,) or (N, n)
        """
        return self.allocate(command, saturate).values


class BlendAllocator(LinfAllocator):
    """
    The L-inf/L2 blend ``(1 - k) W*_ij H + k W+ H`` (paper Eq. 46), 0 <= k <= 1.

    Every column of ``W*_ij - W+`` lies in null(W), so the blend is a null-space offset of the
    L-inf distribution that separates wheel speeds at the cost of some capacity.
    """

    law = 'blend'

    def __init__(self, array: WheelArray, k: float, kind: str = 'momentum'):
        """
        Build the blend.

        :param array: the wheel array
        :param k: blend factor, 0 (pure L-inf) to 1 (pure L2)
        :param kind: ``'momentum'`` or ``'torque'``
        """
        if isinstance(k, bool) or not (
                isinstance(k, (int, float, np.floating, np.integer)) and 0.0 <= float(k) <= 1.0):
            raise ValueError(f'blend k must be a number in [0, 1], got {k!r}')
        super().__init__(array, kind)
        self.k = float(k)

    def allocate(self, command, saturate: bool = False) -> Allocation:
        """
        Distribute a vector with the blend law.

        :param command: (3,) or (N, 3) [N m s] or [N m]
        :param saturate: scale back along the command until no wheel exceeds its limit
        :return: the allocation
        """
        c = self._prepare(command)
        x, facet, ts = self._linf(self._reachable(c))
        values = (1.0 - self.k) * x * self.limits + self.k * (c @ self._pinv.T)
        return self._finish(c, values, saturate, np.abs(ts), facet, np.sign(ts))

    def values(self, command, saturate: bool = False) -> np.ndarray:
        """
        Return only the wheel values of :meth:`allocate`.

        :param command: (3,) or (N, 3)
        :param saturate: see :meth:`allocate`
        :return: (n,) or (N, n)
        """
        return self.allocate(command, saturate).values


def allocator(array: WheelArray, law: str = 'linf', kind: str = 'momentum',
              k: float = 0.0) -> _Law:
    """
    Return the allocator of a law for an array, built once per (array, law, kind, k).

    The last :data:`ALLOCATOR_CACHE_SIZE` allocators are kept here (arrays are values:
    equal arrays share one), so that the function forms below cost configure time once.

    :param array: the wheel array
    :param law: ``'linf'``, ``'l2'`` or ``'blend'``
    :param kind: ``'momentum'`` or ``'torque'``
    :param k: blend factor for ``law='blend'``
    :return: the allocator
    """
    if law not in LAWS:
        raise ValueError(f"law must be one of 'linf', 'l2', 'blend', got {law!r}")
    check_kind(kind)
    return _allocator(array, law, kind, float(k) if law == 'blend' else 0.0)


#: Configured allocators kept by :func:`allocator`.
ALLOCATOR_CACHE_SIZE = 64


@functools.lru_cache(maxsize=ALLOCATOR_CACHE_SIZE)
def _allocator(array: WheelArray, law: str, kind: str, k: float) -> _Law:
    if law == 'linf':
        return LinfAllocator(array, kind)
    if law == 'l2':
        return L2Allocator(array, kind)
    return BlendAllocator(array, k, kind)


def allocate_linf(array: WheelArray, command, kind: str = 'momentum',
                  saturate: bool = False) -> np.ndarray:
    """
    Exact minimax (L-inf) wheel values for a command (paper Eq. 15).

    :param array: the wheel array
    :param command: (3,) or (N, 3), total wheel momentum [N m s] or torque [N m]
    :param kind: ``'momentum'`` (limits h_max) or ``'torque'`` (limits tau_max)
    :param saturate: scale commands outside the envelope back to it along their direction
    :return: wheel values, (n,) or (N, n)
    """
    return allocator(array, 'linf', kind).values(command, saturate)


def allocate_l2(array: WheelArray, command, kind: str = 'momentum',
                saturate: bool = False) -> np.ndarray:
    """
    Pseudo-inverse (L2) wheel values ``W+ command`` (paper Eq. 21).

    :param array: the wheel array
    :param command: (3,) or (N, 3)
    :param kind: limits used when ``saturate`` is set
    :param saturate: scale back until no wheel exceeds its limit
    :return: wheel values, (n,) or (N, n)
    """
    return allocator(array, 'l2', kind).values(command, saturate)


def allocate_blend(array: WheelArray, command, k: float, kind: str = 'momentum',
                   saturate: bool = False) -> np.ndarray:
    """
    Blend of the L-inf and L2 laws (paper Eq. 46).

    :param array: the wheel array
    :param command: (3,) or (N, 3)
    :param k: blend factor in [0, 1]
    :param kind: ``'momentum'`` or ``'torque'``
    :param saturate: scale back until no wheel exceeds its limit
    :return: wheel values, (n,) or (N, n)
    """
    return allocator(array, 'blend', kind, k).values(command, saturate)
