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
import math
import sys
import threading
from typing import Optional, Tuple

import numpy as np

from rw_allocator.allocation.minimax import BLOCK, MinimaxLevel, top_level
from rw_allocator.geometry.linalg import (
    complement, orthonormal_basis, pseudo_inverse, SPAN_TOL)
from rw_allocator.geometry.wheel_array import check_kind, WheelArray

#: A wheel whose |value| is within this fraction of its limit counts as saturated.
SATURATION_TOL = 1e-9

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

#: Above this utilization a saturated distribution is clipped to the limits (rounding only).
NEAR_BOUNDARY = 1.0 - 1e-6

#: Largest utilization reported: a command so far outside the envelope that its fraction
#: exceeds the float range reads as this (finite) value.
UTILIZATION_MAX = sys.float_info.max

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
    #: the law's own fraction of the command: the largest wheel fraction max_k |x_k| / L_k of
    #: its unscaled distribution (for L-inf the envelope gauge max_f |w_f . command|); above 1
    #: the law cannot deliver the command
    utilization: np.ndarray
    peak_fraction: np.ndarray    #: max_k |values_k| / L_k after any scaling (H0 / L)
    scale: np.ndarray            #: factor applied to the command (1, or < 1 when saturated)
    facet: np.ndarray            #: active facet pair of the envelope (index), -1 for L2
    facet_side: np.ndarray       #: +1 or -1: which of the two parallel facets, 0 for L2
    limits: np.ndarray           #: (n,) the limits used [N m s] or [N m]
    W: np.ndarray                #: (3, n) distribution matrix
    pair_table: np.ndarray       #: (F + 1, 2) ordered pair per facet (last row: none)
    projector: object = None     #: projector onto the reachable subspace, None at rank 3
    gauge: object = None         #: the allocator whose L-inf gauge envelope_utilization reads

    @property
    def envelope_utilization(self) -> np.ndarray:
        """
        Return the L-inf envelope gauge ``max_f |w_f . command|`` (computed on access).

        The same as :attr:`utilization` for the L-inf law; for L2 and blend it tells how far
        the command is from what any law could deliver.
        """
        if self.gauge is None or self.law == 'linf':
            return self.utilization
        return self.gauge.utilization(self.command)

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
        unit, lost = self._lost_scaled()
        # a lost part beyond the float range (up to sqrt 3 x float max) reads as float max
        with np.errstate(over='ignore'):
            return np.clip(lost * unit, -UTILIZATION_MAX, UTILIZATION_MAX)

    def _lost_scaled(self):
        """Return (each command's largest |component| or 1, the lost part in that unit)."""
        big = np.abs(self.command).max(axis=-1, keepdims=True)
        unit = np.where(big > 0.0, big, 1.0)
        c = self.command / unit
        return unit, c - c @ self.projector

    @property
    def within_envelope(self) -> np.ndarray:
        """
        Tell whether the wheels can deliver the whole command.

        True when the law's utilization is at most 1 (its own distribution fits the limits)
        and, for a rank-deficient array, no part of the command lies along a lost axis and the
        wheels deliver the rest to 1e-9 relative.
        """
        inside = self.utilization <= 1.0 + SATURATION_TOL
        if self.projector is None:
            return inside
        # rank-deficient: nothing along a lost axis, and no leakage out of the reachable
        # subspace (wheels off it by less than SPAN_TOL still act a little along it)
        # in units of each command's largest component: no norm overflows up to float max
        unit, lost_u = self._lost_scaled()
        c = self.command / unit
        size = 1e-9 * np.linalg.norm(c, axis=-1)
        lost = np.linalg.norm(lost_u, axis=-1)
        leak = np.linalg.norm(self.achieved / unit - c @ self.projector, axis=-1)
        return inside & (lost <= size) & (leak <= size)


#: A single-command result: (wheel values (n,), utilization, active facet pair (i, j)).
Single = Tuple[np.ndarray, float, Tuple[int, int]]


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
            # gauge by rounding (facets tied to a few ulps)
            h = np.clip(h / max(u, 1.0), -self.limits, self.limits)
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
            x = self._direct[f2].dot(c)
            if self._refine is not None:
                x += self._direct[f2].dot(c - self._W.dot(x))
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


def _peak(values: np.ndarray, limits: np.ndarray):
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


def _frozen(arr: np.ndarray) -> np.ndarray:
    """Mark a configure-time product read-only (allocators are shared by :func:`allocator`)."""
    arr.setflags(write=False)
    return arr


#: Rows per chunk of the grouped batch product (a few :data:`BLOCK` s of facet selection).
CHUNK = 2 * BLOCK

_RANK = _frozen(np.arange(CHUNK))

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


def _direct_batch(level: MinimaxLevel, w_star_t: np.ndarray, c: np.ndarray, saturate: bool,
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
