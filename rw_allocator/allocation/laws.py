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

import functools
import math
from typing import Tuple

import numpy as np

# The result record and the batch kernel live in their own modules; their public names are
# re-exported here, where callers import them from.
from rw_allocator.allocation.batch import (
    direct_batch as _direct_batch, frozen as _frozen, peak_fraction as _peak)
from rw_allocator.allocation.minimax import BLOCK, MinimaxLevel, top_level
from rw_allocator.allocation.result import (
    Allocation, NEAR_BOUNDARY, SATURATION_TOL, Single, UTILIZATION_MAX)
from rw_allocator.geometry.linalg import (
    complement, orthonormal_basis, pseudo_inverse, SPAN_TOL)
from rw_allocator.geometry.wheel_array import check_kind, WheelArray

__all__ = [
    'allocate_blend', 'allocate_l2', 'allocate_linf', 'Allocation', 'ALLOCATOR_CACHE_SIZE',
    'allocator', 'BLOCK', 'BlendAllocator', 'clear_allocators', 'HUGE', 'L2Allocator', 'LAWS',
    'LinfAllocator', 'NEAR_BOUNDARY', 'REFINE_TOL', 'SATURATION_TOL', 'Single',
    'UTILIZATION_MAX', 'VALUE_MAX',
]

#: Above this magnitude a command is first scaled by a power of two (exactly), so that no
#: product of the allocation overflows for any finite command (limits in
#: [LIMIT_MIN, LIMIT_MAX] of ``rw_allocator.geometry.linalg``).
HUGE = 1e100

#: Largest error ``max_f |W W*_f - I|`` (on the reachable subspace) of an array's facet
#: table applied as it is; about 1e-15 for a well-conditioned array. A nearly collinear one
#: (every axis within ~1e-3 rad of a line) has W*_f with entries 1e8 times the result, which
#: cancel when applied, and a table error up to 4e-9: its L-inf (and blend) allocators add
#: one step of iterative refinement on the same facet, ``x += W*_f (H - W x)``, which brings
#: ``W x = H`` back to about 1e-13 relative at twice the per-command cost (such arrays only).
REFINE_TOL = 1e-12

LAWS = ('linf', 'l2', 'blend')


class _Law:
    """
    Shared configure-time data and result assembly of the distribution laws.

    A law provides ``_raw1(c) -> (values, utilization, row f2 of level.w2 or None)`` for one
    command and ``_raw(c) -> (values, utilization, facet, side)`` for one or many, both on
    commands of magnitude at most :data:`HUGE`; this class scales larger commands by a power of
    two, saturates and clips.
    """

    law = ''

    def __init__(self, array: WheelArray, kind: str = 'momentum'):
        check_kind(kind)
        self.array = array
        self.kind = kind
        self.limits = array.limits(kind)
        self._neg_limits = _frozen(-self.limits)
        self.generators = _frozen(array.generators(kind))
        basis = orthonormal_basis(array.axes, SPAN_TOL)
        self.level: MinimaxLevel = top_level(array.axes, self.limits, basis)
        #: projector onto the reachable subspace (None for a rank-3 array: the identity)
        self.projector = _frozen(basis.T @ basis) if basis.shape[0] < 3 else None
        #: unit vectors the array cannot act along (shape (3 - rank, 3))
        self.lost_axes = _frozen(complement(basis))
        #: the pseudo-inverse W+ (paper Eq. 22), shape (n, 3)
        self.pinv = pseudo_inverse(array.W)
        self._pinv_t = _frozen(np.ascontiguousarray(self.pinv.T))
        self._W = array.W
        self._pairs = self._pair_lookup()
        n_f = self._pairs.shape[0] - 1
        # facet pair per row f2 of level.w2 (the -normal side names the pair reversed)
        self._pair2 = ([(int(i), int(j)) for i, j in self._pairs[:n_f]]
                       + [(int(j), int(i)) for i, j in self._pairs[:n_f]] + [(-1, -1)])

    def _prepare(self, command) -> np.ndarray:
        try:
            c = np.asarray(command, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'command must be numbers, shape (3,) or (N, 3), '
                             f'got {command!r}') from None
        if c.shape[-1:] != (3,) or c.ndim > 2:
            raise ValueError(f'command must have shape (3,) or (N, 3), got shape {c.shape}')
        finite = np.isfinite(c)
        if not finite.all():
            if c.ndim == 1:
                raise ValueError('command must be finite (no NaN or Inf)')
            rows = np.nonzero(~finite.all(axis=1))[0]
            raise ValueError(f'command must be finite (no NaN or Inf): row(s) '
                             f'{rows[:10].tolist()} of {c.shape[0]}')
        return c

    def _reachable(self, c: np.ndarray) -> np.ndarray:
        return c if self.projector is None else c @ self.projector

    def single(self, command: np.ndarray, saturate: bool = False) -> Single:
        """
        Distribute one command: the fast path :meth:`values` and the allocation step use.

        :param command: (3,) total wheel momentum [N m s] or W-space torque [N m], finite
            (not checked here: see :meth:`allocate`); any magnitude
        :param saturate: scale a command the law cannot deliver back along its own direction
            until its largest wheel is at its limit; the fractions are then clipped to the
            limits, so that no wheel exceeds its limit by rounding
        :return: (wheel values (n,) [N m s] or [N m], the law's utilization (its largest
            unscaled wheel fraction; for L-inf ``max_f |w_f . command|``, the envelope gauge),
            active facet pair (i, j) of this array's wheels or (-1, -1) for L2 and for a
            zonogon facet)
        :raises ValueError: when ``saturate`` is off and a value exceeds :data:`VALUE_MAX`
        """
        c = np.asarray(command, dtype=float)
        big = max(map(abs, c.tolist()))             # a third of np.abs(c).max() per tick
        if big > HUGE:
            e = math.frexp(big)[1]
            h, u, f2 = self._raw1(np.ldexp(c, -e))
            util = _ldexp_capped(u, e)
            if saturate and util > 1.0:
                h = np.clip(h / u, -self.limits, self.limits)
            else:
                with np.errstate(over='ignore'):
                    h = _unscaled(np.ldexp(h, e))
            return h, util, self._pair2[f2]
        h, u, f2 = self._raw1(c)
        if saturate and u > NEAR_BOUNDARY:
            # clipped from just below the boundary too: a largest fraction may exceed the
            # gauge by rounding (facets tied to a few ulps); np.clip's values (limits > 0) at
            # half its cost
            h = np.minimum(np.maximum(h / max(u, 1.0), self._neg_limits), self.limits)
        return h, float(u), self._pair2[f2]

    def allocate(self, command, saturate: bool = False) -> Allocation:
        """
        Distribute a vector over the wheels with this law.

        :param command: total wheel momentum [N m s] or W-space torque [N m], (3,) or (N, 3),
            finite, any magnitude
        :param saturate: scale a command the law cannot deliver back along its own direction
            (never per-wheel clipping, which would turn it) until its largest wheel is at its
            limit, then clip the fractions to the limits (rounding only); the rest is reported
            as ``unallocated``
        :return: the allocation and what it could not do
        :raises ValueError: for a wrong shape, a non-finite value (naming the rows of a
            batch), or, without ``saturate``, a value above :data:`VALUE_MAX`
        """
        c = self._prepare(command)
        cs, e = _normalized(c)
        values, util_s, facet, side = self._raw(cs)
        util = util_s if e is None else _ldexp_capped(util_s, e)
        if c.ndim == 1:
            util, facet, side = float(util), int(facet), int(side)
            scale = 1.0
            if saturate and util > 1.0:
                # values / util_s is the boundary distribution, whatever the exponent e
                values = np.clip(values / util_s, -self.limits, self.limits)
                scale = 1.0 / util
            else:
                if e is not None:
                    with np.errstate(over='ignore'):
                        values = _unscaled(np.ldexp(values, e))
                if saturate and util > NEAR_BOUNDARY:
                    # inside, never scaled up: only a rounding above a limit is clipped
                    values = np.clip(values, -self.limits, self.limits)
        else:
            over = util > 1.0 if saturate else np.zeros(c.shape[0], dtype=bool)
            scale = np.ones(c.shape[0])
            if over.any():
                values[over] = np.clip(values[over] / util_s[over, None], -self.limits,
                                       self.limits)
                scale[over] = 1.0 / util[over]
            if saturate:
                near = ~over & (util > NEAR_BOUNDARY)
                values[near] = np.clip(values[near], -self.limits, self.limits)
            if e is not None:
                keep = ~over & (e != 0)
                with np.errstate(over='ignore'):
                    values[keep] = np.ldexp(values[keep], e[keep, None])
                _unscaled(values)
            side = np.asarray(side).astype(np.int8)
        if e is None:
            peak = _peak(values, self.limits)
        else:
            with np.errstate(over='ignore'):
                peak = _ldexp_capped(_peak(values, self.limits), 0)
        return Allocation(self.law, self.kind, values, c, util, peak, scale, facet, side,
                          self.limits, self._W, self._pairs, self.projector, self)

    def values(self, command, saturate: bool = False) -> np.ndarray:
        """
        Return only the wheel values of :meth:`allocate` (the fast path).

        One command takes :meth:`single`; a batch with a command above :data:`HUGE` takes
        :meth:`allocate` (its exact power-of-two scaling); any other batch the law's own
        kernel (``_batch_values``).

        :param command: (3,) or (N, 3) [N m s] or [N m]
        :param saturate: see :meth:`allocate`
        :return: (n,) or (N, n)
        """
        c = np.asarray(command, dtype=float)
        if c.ndim == 1:
            return self.single(c, saturate)[0]
        if c.size and (c.max() > HUGE or c.min() < -HUGE):
            return self.allocate(c, saturate).values
        return self._batch_values(c, saturate)

    def _batch_values(self, c: np.ndarray, saturate: bool) -> np.ndarray:
        """Wheel values of a batch of ordinary commands (each law's kernel)."""
        raise NotImplementedError

    def _pair_lookup(self) -> np.ndarray:
        """
        Ordered pair (a, b) per facet with (w_a x w_b) along the canonical normal.

        The last row, (-1, -1), serves laws and facets without a parallelogram pair.
        """
        lvl = self.level
        out = np.full((len(lvl.free) + 1, 2), -1, dtype=int)
        if lvl.dim == 3:
            a = self.array.axes
            for f, free in enumerate(lvl.free):
                if len(free) == 2:
                    i, j = free
                    if np.cross(a[i], a[j]) @ lvl.normals[f] < 0:
                        i, j = j, i
                    out[f] = (i, j)
        out.setflags(write=False)
        return out

    def _scale_to_limits(self, values: np.ndarray) -> np.ndarray:
        """Scale each row back along itself until no wheel exceeds its limit, then clip."""
        peak = _peak(values, self.limits)
        if values.ndim == 1:
            if peak > 1.0:
                return np.clip(values * (1.0 / peak), -self.limits, self.limits)
            return values
        over = peak > 1.0
        if over.any():
            values[over] = np.clip(values[over] * (1.0 / peak[over])[:, None],
                                   -self.limits, self.limits)
        return values

    def utilization(self, c: np.ndarray) -> np.ndarray:
        """
        L-inf envelope fraction of commands (see :meth:`Envelope.utilization`).

        :param c: shape (3,) or (N, 3), finite, any magnitude (at most :data:`UTILIZATION_MAX`)
        :return: float or (N,)
        """
        c = np.asarray(c, dtype=float)
        if c.ndim == 1 and c.size and max(map(abs, c.tolist())) <= HUGE:
            # one command, nothing to scale: its facet projections as floats (a third of the
            # numpy reductions' cost)
            return float(max(map(abs, self.level.w.dot(self._reachable(c)).tolist())))
        cs, e = _normalized(c)
        if c.ndim == 1:
            t = float(abs(self.level.w.dot(self._reachable(cs))).max())
        else:
            t = np.max(np.abs(self._reachable(cs) @ self.level.w.T), axis=-1)
        return t if e is None else _ldexp_capped(t, e)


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
        # a rank-3 array whose facets are all parallelograms: one W*_ij (limits folded in) per
        # row of level.w2, and W*_ij^T per facet pair for the batch products
        self._direct = None
        self._direct_t = None
        if self.level.all_leaves and self.projector is None:
            ws = self.w_star
            self._direct = _frozen(np.concatenate([ws, ws]))
            #: the same matrices as a list (a list item costs less than a view per command)
            self._direct_rows = list(self._direct)
            self._direct_t = _frozen(np.ascontiguousarray(np.transpose(ws, (0, 2, 1))))
        #: W*_ij (physical) per facet pair when one refinement step is needed, else None
        self._refine = None
        if self.level.all_leaves:
            ws = self.w_star
            p = np.eye(3) if self.projector is None else self.projector
            if np.abs(p @ (self._W @ ws) @ p - p).max() > REFINE_TOL:
                self._refine = _frozen(ws)

    @property
    def w_star(self) -> np.ndarray:
        """
        W*_ij per pair of parallel facets, shape (F, n, 3), in physical units (paper Eq. 15).

        ``values = w_star[f] @ command`` on facet pair f. Zonogon facets of defective arrays
        (three or more coplanar axes) have no single matrix: their rows hold only the
        saturated wheels; the allocator recurses into the facet plane for them.
        """
        return self.limits[None, :, None] * self.level.matrices

    def _one(self, c: np.ndarray) -> Tuple[np.ndarray, float, int]:
        """Minimax of one command: (values, utilization t >= 0, active row f2 of level.w2)."""
        if self._direct is not None:
            proj = self.level.w2.dot(c)
            f2 = proj.argmax()
            w_star = self._direct_rows[f2]
            x = w_star.dot(c)
            if self._refine is not None:
                x += w_star.dot(c - self._W.dot(x))
            return x, proj[f2], f2
        y = self._reachable(c)
        x, f, ts = self.level.solve1(y)
        x *= self.limits
        if self._refine is not None:
            x += self._refine[f].dot(self._reachable(y - self._W.dot(x)))
        return x, abs(ts), (f if ts >= 0.0 else f + self.level.w.shape[0])

    _raw1 = _one

    def _raw(self, c: np.ndarray):
        if c.ndim == 1:
            h, t, f2 = self._one(c)
            n_f = self.level.w.shape[0]
            side = 0 if t == 0.0 else (1 if f2 < n_f else -1)
            return h, t, f2 % n_f, side
        h, facet, ts = self._many(c)
        return h, np.abs(ts), facet, np.sign(ts)

    def _many(self, c: np.ndarray, saturate: bool = False, signed: bool = True):
        """Minimax of a batch: (values (N, n), facet (N,), signed w_f . c (N,)) (see signed)."""
        if self._direct is not None:
            return _direct_batch(self.level, self._direct_t, c, saturate, signed, self.limits,
                                 None if self._refine is None else self._W)
        y = self._reachable(c)
        x, facet, ts = self.level.solve(y, signed=signed or saturate or self._refine is not None)
        x *= self.limits
        if self._refine is not None:
            # an ill-conditioned facet table (see REFINE_TOL): one refinement step, same facets
            r = self._reachable(y - x @ self._W.T)
            x += np.einsum('nkj,nj->nk', np.take(self._refine, facet, axis=0), r)
        if saturate:
            t = np.abs(ts)
            over = t > 1.0
            x[over] /= t[over, None]
            near = t > NEAR_BOUNDARY
            x[near] = np.clip(x[near], -self.limits, self.limits)
        return x, facet, ts

    def _batch_values(self, c: np.ndarray, saturate: bool) -> np.ndarray:
        """Wheel values of a batch of ordinary commands (the grouped facet kernel)."""
        return self._many(c, saturate, signed=False)[0]


class L2Allocator(_Law):
    """Pseudo-inverse (L2) distribution ``values = W+ command`` (paper Eqs. 21-22)."""

    law = 'l2'

    def _raw1(self, c: np.ndarray):
        h = self.pinv.dot(c)
        return h, _peak(h, self.limits), -1

    def _raw(self, c: np.ndarray):
        h = c @ self._pinv_t
        none = np.full(c.shape[:-1], -1, dtype=np.intp)
        return h, _peak(h, self.limits), none, np.zeros(c.shape[:-1])

    def _batch_values(self, c: np.ndarray, saturate: bool) -> np.ndarray:
        """Wheel values of a batch: one (N, 3) x (3, n) product (saturate: the peak per row)."""
        h = c @ self._pinv_t
        return self._scale_to_limits(h) if saturate else h


class BlendAllocator(LinfAllocator):
    """
    The L-inf/L2 blend ``(1 - k) W*_ij H + k W+ H`` (paper Eq. 46), 0 <= k <= 1.

    Every column of ``W*_ij - W+`` lies in null(W), so the blend is a null-space offset of the
    L-inf distribution that separates wheel speeds at the cost of some capacity. Its
    utilization is its own largest wheel fraction (above the L-inf gauge in general).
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

    def _raw1(self, c: np.ndarray):
        h, _, f2 = self._one(c)
        h = (1.0 - self.k) * h + self.k * self.pinv.dot(c)
        return h, _peak(h, self.limits), f2

    def _raw(self, c: np.ndarray):
        if c.ndim == 1:
            h, t, f2 = self._one(c)
            n_f = self.level.w.shape[0]
            side = 0 if t == 0.0 else (1 if f2 < n_f else -1)
            facet = f2 % n_f
        else:
            h, facet, ts = self._many(c)
            side = np.sign(ts)
        h = (1.0 - self.k) * h + self.k * (c @ self._pinv_t)
        return h, _peak(h, self.limits), facet, side

    def _batch_values(self, c: np.ndarray, saturate: bool) -> np.ndarray:
        """Wheel values of a batch: (1 - k) L-inf + k L2, scaled back as a whole."""
        h = (1.0 - self.k) * self._many(c, signed=False)[0] + self.k * (c @ self._pinv_t)
        return self._scale_to_limits(h) if saturate else h


def _normalized(c: np.ndarray):
    """
    Scale commands above :data:`HUGE` by a power of two (exact), row by row.

    :param c: (3,) or (N, 3), finite
    :return: (scaled commands, exponents (int or (N,) ints) or None when nothing was scaled)
    """
    if c.size == 0 or not (c.max() > HUGE or c.min() < -HUGE):
        return c, None
    if c.ndim == 1:
        e = math.frexp(float(np.abs(c).max()))[1]
        return np.ldexp(c, -e), e
    big = np.abs(c).max(axis=1)
    e = np.where(big > HUGE, np.frexp(big)[1], 0)
    return np.ldexp(c, -e[:, None]), e


def _ldexp_capped(t, e):
    """Return t 2^e, capped at :data:`UTILIZATION_MAX` (a float or an array)."""
    with np.errstate(over='ignore'):
        out = np.minimum(np.ldexp(t, e), UTILIZATION_MAX)
    return float(out) if np.ndim(out) == 0 else out


#: Largest |wheel value| an unsaturated allocation returns (so that W @ values stays finite).
VALUE_MAX = 1e300


def _unscaled(values: np.ndarray) -> np.ndarray:
    """Check that values scaled back to the command's magnitude stay below VALUE_MAX."""
    if not (np.abs(values) <= VALUE_MAX).all():
        raise ValueError('command too large for an unsaturated allocation: the wheel values '
                         f'exceed {VALUE_MAX:g} (use saturate=True)')
    return values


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


def clear_allocators() -> None:
    """Forget every allocator kept by :func:`allocator` (to time configure work, or free it)."""
    _allocator.cache_clear()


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
