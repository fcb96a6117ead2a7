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
Exact allocation under per-tick torque bounds ``lo_k <= u_k <= hi_k`` (``lo <= 0 <= hi``).

The wheel torques available this tick fill the box-zonotope ``Z = {W u : lo <= u <= hi}``, a
zonotope shifted off the origin. Its facet normals are those of the static zonotope of the
unit axes, whatever the box (a zero-width wheel only removes facets: the normal fan of a
summand is coarser), so the facet table of :class:`MinimaxLevel` built once serves every
tick: with ``A = normals @ axes.T`` (both signs, exact zeros for the wheels in a facet plane)
the envelope is ``{y : A_f . y <= G_f}``, ``G_f = sum_k max(A_fk hi_k, A_fk lo_k)``.

A command c is allocated as its reachable part ``y = P c`` (P the projector onto the span of
the wheel axes, on the control axes when given): on a rank-1 or rank-2 array the largest scale
is that of ``W u = s P c``, not ``s c``, and ``c - P c`` is lost. ``y`` is allocated in three
stages, each exact:

1. the largest scale: ``lambda = max_f (a_f . y) / G_f`` (the gauge of y in the current
   envelope), ``s = min(1, 1 / lambda)``;
2. the minimax ``t* = min max_k |u_k| / tau_k`` over ``W u = s y`` in the box: s y lies in the
   zonotope of ``B(t) = [max(lo, -t tau), min(hi, t tau)]`` iff ``a_f . s y <= g_f(t)`` for
   every facet, and ``g_f`` is concave, nondecreasing and piecewise linear with breakpoints
   ``hi_k / tau_k`` and ``-lo_k / tau_k``: every facet is evaluated at every breakpoint by one
   matrix product, inverted on its segment, and ``t* = max_f t_f``;
3. the wheels on the active facet: those out of its plane sit at the extreme of ``B(t*)`` on
   the side of ``A_fk``, those in it take the residual (a precomputed pseudo-inverse of the
   facet's two wheels, or, for a zonogon facet of a defective array, the same stages one level
   down inside the facet plane with the boxes ``B(t*)``).

With ``lo = -tau, hi = tau`` the stages reduce to the static L-inf law (``allocator(array,
'linf', 'torque')``), whose precomputed W*_ij that box then uses directly (the same result to
the bit, a third of the cost). Control axes (Basilisk's ``controlAxes_B``) restrict the
constraint to ``C W u = C c``: the allocation works on the axes projected with ``C^T C``
(wheels perpendicular to every control axis get u = 0), and :meth:`BoundedAllocator.l2` is
Basilisk's rwMotorTorque minimum-norm law on them.

Cost at n = 6 (numpy): about 7 us for the static box, 22-25 us for an active one.
"""

from __future__ import annotations

import math
from typing import Dict, List, Optional, Tuple

import numpy as np

from rw_allocator.allocation.laws import allocator, HUGE, REFINE_TOL, UTILIZATION_MAX
from rw_allocator.allocation.minimax import MinimaxLevel
from rw_allocator.geometry.linalg import (
    DEFECT_SINE, orthonormal_basis, PLANE_TOL, pseudo_inverse, RESOLUTION_SINE, SPAN_TOL,
    unresolved_geometry)
from rw_allocator.geometry.wheel_array import WheelArray

__all__ = ['BoundedAllocation', 'BoundedAllocator', 'Box']

#: A facet whose support is zero (every wheel out of its plane has zero width on that side)
#: stops a command only if ``a_f . y`` exceeds this fraction of max |y_i| (rounding below).
ZERO_TOL = 1e-13

#: A facet's support ``g_f(t)`` within this fraction of the target ``a_f . y`` reaches it: the
#: start of a flat segment is found whatever the rounding of its two ends.
REACH_TOL = 1e-14

#: Facets whose ratio ``(a_f . y) / G_f`` is within this fraction of the gauge all stop y.
TIE_TOL = 1e-12

#: A support increment below this [N m] is a flat segment (far below any real torque).
FLAT = 1e-200

_ZERO = np.zeros(1)


class BoundedAllocation:
    """
    What one bounded allocation achieved (treat as read-only).

    ``peak_fraction`` and ``limiting`` are computed on first access: a tick that only
    publishes ``u`` does not pay for them.
    """

    __slots__ = ('u', 'scale', 'utilization', 'facet', 'command', '_tau', '_peak', '_stop',
                 '_owner', '_limiting')

    def __init__(self, u: np.ndarray, scale: float, utilization: float,
                 facet: Tuple[int, int], command: np.ndarray, tau: np.ndarray,
                 stop: Optional[np.ndarray] = None, owner: Optional['BoundedAllocator'] = None):
        """
        Keep what an allocation achieved.

        :param u: (n,) wheel torques [N m], ``lo <= u <= hi`` exactly, ``C W u = scale y``
        :param scale: s in [0, 1]: the largest s for which ``C W u = s y`` is feasible
        :param utilization: lambda, the gauge of y in the current (shifted) envelope: inside
            iff <= 1, ``scale = min(1, 1 / lambda)``; 0 for y = 0; UTILIZATION_MAX when the
            envelope has no extent along y at all (scale 0)
        :param facet: two wheels of the active facet of the minimax stage, ordered like the
            static law's facet pair; (-1, -1) for a zonogon facet, a control subspace of
            dimension < 3 or y = 0
        :param command: (3,) y, the controlled part of the command on the reachable
            subspace [N m]
        :param tau: (n,) max_torque [N m] (the scale of peak_fraction)
        :param stop: rows of the facet table that stop y (when scale < 1), else None
        :param owner: the allocator whose facet table ``stop`` indexes
        """
        self.u = u
        self.scale = scale
        self.utilization = utilization
        self.facet = facet
        self.command = command
        self._tau = tau
        self._peak: Optional[float] = None
        self._stop = stop
        self._owner = owner
        self._limiting: Optional[Tuple[int, ...]] = None if stop is not None else ()

    @property
    def peak_fraction(self) -> float:
        """Return t* = max_k |u_k| / tau_k: the minimax value among the u that deliver s y."""
        if self._peak is None:
            self._peak = max(map(abs, (self.u / self._tau).tolist()))
        return self._peak

    @property
    def limiting(self) -> Tuple[int, ...]:
        """
        Return the wheels at a bound on the facet(s) that stop y, when scale < 1 (else ()).

        They bound the current envelope in this direction.
        """
        if self._limiting is None:
            self._limiting = self._owner._wheels_of(self._stop)
        return self._limiting

    @property
    def margin(self) -> float:
        """Return the distance to the current envelope's edge along y, 1 - utilization."""
        return 1.0 - self.utilization

    def __repr__(self) -> str:
        """Return the allocation's fields as text."""
        return (f'BoundedAllocation(u={self.u.tolist()}, scale={self.scale!r}, '
                f'utilization={self.utilization!r}, peak_fraction={self.peak_fraction!r}, '
                f'facet={self.facet}, limiting={self.limiting}, '
                f'command={self.command.tolist()})')


class _BoxLevel:
    """
    The per-tick form of one :class:`MinimaxLevel`: facet supports and reconstruction.

    All arrays span the n wheels of the array (zero columns for wheels outside this level),
    so that a child level works on the same vectors as its parent. A box is passed as
    ``hl = [hi, -lo, 0]`` (2n + 1,) >= 0 [N m]; its breakpoints are ``ab = hl / [tau, tau, 1]``.
    """

    def __init__(self, level: MinimaxLevel, unit: np.ndarray, gain: np.ndarray,
                 tau: np.ndarray):
        """
        Build the support and reconstruction tables of a level (configure time).

        :param level: the facet table of the level (its unit axes are ``unit``)
        :param unit: (n, 3) unit (control-projected) spin axes
        :param gain: (n,) |C^T C w_k|: torque along ``unit[k]`` per unit of u_k
        :param tau: (n,) max_torque [N m], the scale of the minimax fraction
        """
        n = unit.shape[0]
        n_f = level.normals.shape[0]
        self.n_f = n_f
        self.n2 = _frozen(np.vstack([level.normals, -level.normals]))      # (2F, 3)
        a = np.zeros((n_f, n))
        m = level.members
        a[:, m] = (level.normals @ unit[m].T) * gain[m]
        for f, free in enumerate(level.free):
            a[f, list(free)] = 0.0                                          # exact zeros
        a2 = np.vstack([a, -a])
        #: g(t) = min(t, ab) @ support: one product for both sides (last row: the 0 slot)
        self.support = _frozen(np.vstack([np.maximum(a2, 0.0).T * tau[:, None],
                                          np.maximum(-a2, 0.0).T * tau[:, None],
                                          np.zeros((1, 2 * n_f))]))
        #: per row: the slot of each wheel's extreme in the box [hb, -lb, 0] and its sign
        self.pick = _frozen(np.where(a2 > 0.0, np.arange(n), np.where(
            a2 < 0.0, np.arange(n) + n, 2 * n)))
        self.sign = _frozen(np.sign(a2))
        self.gen_t = _frozen(np.ascontiguousarray((unit * gain[:, None]).T))   # (3, n)
        self.leaf = level.leaf
        self.free = [tuple(int(k) for k in free) for free in level.free]
        self.pinv: Dict[int, np.ndarray] = {}
        for f, free in enumerate(self.free):
            if level.leaf[f] and free:
                # unit axes first, then the gains: the same at any scale
                idx = list(free)
                self.pinv[f] = _frozen(np.linalg.pinv(unit[idx].T) / gain[idx][:, None])
        self.free_idx = [np.array(free, dtype=int) for free in self.free]
        #: one step of iterative refinement on the facet for an ill-conditioned table
        self.refine = self._table_error(level.basis, tau) > REFINE_TOL
        self.children = {f: _BoxLevel(child, unit, gain, tau)
                         for f, child in level.children.items()}

    def _table_error(self, basis: np.ndarray, tau: np.ndarray) -> float:
        """
        Return ``max_f |P (W M_f) P - P|`` of the static box's maps ``u = M_f y`` (no refining).

        The same measure as the static L-inf law's (:data:`REFINE_TOL`): about 1e-15 for a
        well-conditioned array, up to 1e-8 for a nearly collinear one, whose facets then take
        one refinement step ``u_free += pinv (y - W u)``.

        :param basis: orthonormal basis of the level's subspace, (r, 3)
        :param tau: (n,) max_torque [N m]
        :return: the largest error over the leaf facets with free wheels (0.0 if none)
        """
        proj = basis.T @ basis
        n = self.gen_t.shape[1]
        top = self.support[:-1].sum(axis=0)              # G_f of the box [-tau, tau]
        worst = 0.0
        for row in range(2 * self.n_f):
            f = row % self.n_f
            if not (self.leaf[f] and self.free[f]) or top[row] <= 0.0:
                continue
            ext = self.pick[row] < 2 * n
            sat = np.zeros((n, 3))
            sat[ext] = (self.sign[row][ext] * tau[ext])[:, None] * (
                self.n2[row] / top[row])[None, :]
            m = sat.copy()
            m[self.free_idx[f]] = self.pinv[f] @ (np.eye(3) - self.gen_t @ sat)
            worst = max(worst, float(np.abs(proj @ (self.gen_t @ m) @ proj - proj).max()))
        return worst

    def curve(self, hl: np.ndarray, tau3: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return every facet's support g_f at every breakpoint of a box.

        :param hl: (2n + 1,) the box ``[hi, -lo, 0]`` [N m]
        :param tau3: (2n + 1,) ``[tau, tau, 1]`` [N m]
        :return: (breakpoints t (J,) ascending from 0, supports g (J, 2F) [N m]: row j is
            ``g_f(t_j)``, the last row G_f, the support of the box itself)
        """
        ab = hl / tau3
        t = ab.copy()
        t.sort()
        return t, np.minimum.outer(t, ab).dot(self.support)

    def minimax(self, b: np.ndarray, t: np.ndarray, g: np.ndarray,
                clamp: bool = True) -> Tuple[float, int]:
        """
        Return the smallest t with ``b_f <= g_f(t)`` on every facet, and the facet that sets it.

        :param b: (2F,) ``a_f . y`` [N m] of a vector inside the envelope
        :param t: breakpoints from :meth:`curve`
        :param g: supports from :meth:`curve`
        :param clamp: count a facet whose b_f rounds above its top G_f as reached there
            (needed where some G_f is 0, or for a residual inside a facet plane; a vector
            scaled onto the boundary by stage 1 has ``b_f <= G_f`` to an ulp or two)
        :return: (t*, active row of ``n2``; -1 when y = 0)
        """
        # reached within rounding of b_f: the start of a flat segment is found whatever the
        # rounding of its two ends
        need = b * (1.0 - REACH_TOL)
        if clamp:
            need = np.minimum(need, g[-1])
        # g is nondecreasing down each column: the rows with a facet short of need come
        # first, and the first breakpoint inside is the one after the last of them
        short = (g < need).ravel()
        last = short.size - 1 - int(short[::-1].argmax())
        if not short[last]:
            return 0.0, -1
        j = last // g.shape[1] + 1
        # t* lies on [t_(j-1), t_j], where every g_f is linear: the facet that needs the
        # largest part of it sets t* (one already inside at t_(j-1) needs <= 0 of it)
        g0 = g[j - 1]
        d = g[j] - g0
        row = int(((need - g0) / np.maximum(d, FLAT)).argmax())
        part = min(1.0, max(0.0, (float(b[row]) - float(g0[row])) / float(d[row])))
        t0 = float(t[j - 1])
        return t0 + part * (float(t[j]) - t0), row

    def build(self, y: np.ndarray, t: float, row: int, hl: np.ndarray,
              tau3: np.ndarray) -> np.ndarray:
        """
        Return the wheel torques that deliver y on an active facet at the minimax value t.

        :param y: (3,) vector on facet ``row`` of the zonotope of ``B(t)`` [N m]
        :param t: the minimax fraction
        :param row: active row of ``n2``
        :param hl: (2n + 1,) the box ``[hi, -lo, 0]`` [N m]
        :param tau3: (2n + 1,) ``[tau, tau, 1]`` [N m]
        :return: (n,) u [N m] in ``B(t)``, zero outside this level
        """
        # B(t) as [hb, -lb, 0] (t = inf: the whole box, on the boundary of the envelope)
        box = hl if t == math.inf else np.minimum(hl, t * tau3)
        u = box.take(self.pick[row]) * self.sign[row]
        f = row % self.n_f
        free = self.free[f]
        if not free:
            return u
        res = y - self.gen_t.dot(u)
        if self.leaf[f]:
            pinv = self.pinv[f]
            v = pinv.dot(res)
            if self.refine:
                u[self.free_idx[f]] = v
                v += pinv.dot(y - self.gen_t.dot(u))
            n = u.shape[0]
            edge = box.tolist()
            for k, x in zip(free, v.tolist()):
                u[k] = min(max(x, -edge[n + k]), edge[k])     # rounding only
            return u
        child = self.children[f]
        ts, g = child.curve(box, tau3)
        tc, rc = child.minimax(child.n2.dot(res), ts, g)
        if rc >= 0:
            u += child.build(res, tc, rc, box, tau3)
        return u


class Box:
    """
    The per-box products of a :class:`BoundedAllocator` (one tick's bounds, many commands).

    Built by :meth:`BoundedAllocator.box`: the box as ``[hi, -lo, 0]``, its facet supports
    ``G_f`` (stage 1), whether every wheel has room on both sides, and, on first need, the
    supports at every breakpoint (stage 2).
    """

    __slots__ = ('hl', 'top', 'room', 'lo_list', 'hi_list', '_level', '_tau3', '_curve')

    def __init__(self, owner: 'BoundedAllocator', lo: np.ndarray, hi: np.ndarray):
        """
        Build the products of one box.

        :param owner: the allocator whose facet table the supports use
        :param lo: (n,) lower bounds [N m], <= 0
        :param hi: (n,) upper bounds [N m], >= 0
        """
        self.lo_list, self.hi_list = lo.tolist(), hi.tolist()
        self._level, self._tau3 = owner._level_box, owner._tau3
        self.hl = owner._box(lo, hi)
        if self._level is None:
            self.top, self.room = _ZERO, False
        else:
            ab = self.hl / self._tau3
            self.room = min(ab[:-1].tolist()) > 0.0
            self.top = ab.dot(self._level.support)
        self._curve: Optional[Tuple[np.ndarray, np.ndarray]] = None

    def curve(self) -> Tuple[np.ndarray, np.ndarray]:
        """Return every facet's support at every breakpoint (:meth:`_BoxLevel.curve`), once."""
        if self._curve is None:
            self._curve = self._level.curve(self.hl, self._tau3)
        return self._curve


class BoundedAllocator:
    """
    Exact allocation of a torque under per-tick box bounds, keeping its direction.

    Built once per wheel configuration and set of control axes (configure time); :meth:`solve`
    applies it per tick to the bounds of that tick.
    """

    def __init__(self, array: WheelArray, control_axes: Optional[np.ndarray] = None):
        """
        Build the facet tables of the (control-projected) unit axes.

        :param array: the usable wheels (rank 1 to 3, defective allowed)
        :param control_axes: (m, 3) body-frame rows, m in 1..3, linearly independent
            (orthonormalized here, which does not change the constraint ``C W u = C c``);
            None: the three body axes. Wheels perpendicular to every control axis get u = 0.
        :raises ValueError: for control axes of a wrong shape, not finite or dependent, or
            that leave the projected axes in the package's refused band (naming them)
        """
        self.array = array
        self.n: int = array.n
        #: (n,) max_torque [N m]: the scale of the minimax fraction
        self.tau: np.ndarray = array.tau_max
        self._tau3 = _frozen(np.concatenate([self.tau, self.tau, [1.0]]))
        self._sign3 = _frozen(np.concatenate([np.ones(self.n), -np.ones(self.n), [1.0]]))
        self._shape = (self.n,)
        rows = _control_rows(control_axes)
        #: (n, 3) the static minimum-norm map of :meth:`l2`
        self._l2 = _frozen(pseudo_inverse(array.W) if rows is None else
                           pseudo_inverse(rows @ array.W) @ rows)
        #: the static L-inf law of the same facet table (control axes: None), for [-tau, tau]
        self._linf = allocator(array, 'linf', 'torque') if rows is None else None
        self._tau_l = self.tau.tolist()
        self._ntau_l = (-self.tau).tolist()
        level, unit, gain, self._reach = self._level(array, rows)
        self._level_box = None if level is None else _BoxLevel(level, unit, gain, self.tau)
        self._pairs = self._pair_names(level, unit)
        #: per row of the top level: the wheels out of its plane, ascending
        self._out_of_plane = [] if level is None else [
            tuple(int(k) for k in np.flatnonzero(row)) for row in self._level_box.sign]

    @staticmethod
    def _level(array: WheelArray, rows: Optional[np.ndarray]):
        """Return (top level or None, unit axes, gains, projector onto the reachable span)."""
        if rows is None:
            linf = allocator(array, 'linf', 'torque')          # its facet table, shared
            return linf.level, array.axes, np.ones(array.n), linf.projector
        # in the coordinates of C, then back: on the control line or plane to the last ulp
        # whatever the gain (a projected 3-vector divided by a small gain would leave it by
        # eps / gain and look unresolved)
        z = array.axes @ rows.T                                  # (n, m)
        gain = np.linalg.norm(z, axis=1)
        band = np.flatnonzero((gain >= DEFECT_SINE) & (gain < RESOLUTION_SINE))
        if band.size:
            raise ValueError(
                f'control_axes: each wheel must be perpendicular to the control subspace '
                f'(|C^T C w| < {DEFECT_SINE:g}) or at least {RESOLUTION_SINE:g} out of it: '
                f'wheel(s) {band.tolist()} have {gain[band].tolist()}')
        active = np.flatnonzero(gain >= PLANE_TOL)
        unit = np.zeros((array.n, 3))
        unit[active] = (z[active] / gain[active, None]) @ rows
        gain = np.where(gain >= PLANE_TOL, gain, 1.0)
        reasons = unresolved_geometry(unit[active])
        if reasons:
            raise ValueError('control_axes: the projected axes are unresolved: '
                             + '; '.join(reasons) + ' (wheel indices among the projected)')
        basis = orthonormal_basis(unit[active], SPAN_TOL)
        if basis.shape[0] == 0:
            return None, unit, gain, np.zeros((3, 3))
        if basis.shape[0] == rows.shape[0]:
            # the wheels reach the whole control subspace: C itself is the exact basis (one
            # from the projected axes would tilt by their rounding, eps / gain)
            basis = rows
        level = MinimaxLevel(unit, array.tau_max * gain, active, basis)
        return level, unit, gain, _frozen(basis.T @ basis)

    def _pair_names(self, level: Optional[MinimaxLevel], unit: np.ndarray) -> List:
        """Ordered pair (i, j), (w_i x w_j) along the row's normal, per row of n2."""
        if level is None:
            return []
        pairs = []
        for f, free in enumerate(level.free):
            if level.dim == 3 and len(free) == 2:
                i, j = free
                if np.cross(unit[i], unit[j]) @ level.normals[f] < 0.0:
                    i, j = j, i
                pairs.append((int(i), int(j)))
            else:
                pairs.append((-1, -1))
        return pairs + [(j, i) for i, j in pairs]

    # ------------------------------------------------------------------ per tick
    def _inputs(self, c, lo, hi) -> Tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """Return the checked inputs as float arrays and whether the box is [-tau, tau]."""
        try:
            c = np.asarray(c, dtype=float)
            lo = np.asarray(lo, dtype=float)
            hi = np.asarray(hi, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'c, lo and hi must be numbers, got c={c!r}, lo={lo!r}, '
                             f'hi={hi!r}') from None
        if c.shape != (3,) or lo.shape != self._shape or hi.shape != self._shape:
            raise ValueError(f'c must have shape (3,) and lo, hi shape ({self.n},), got '
                             f'{c.shape}, {lo.shape}, {hi.shape}')
        lo_l, hi_l = lo.tolist(), hi.tolist()
        if (not math.isfinite(sum(lo_l) + sum(hi_l) + sum(c.tolist())) or max(lo_l) > 0.0
                or min(hi_l) < 0.0):
            reasons = _box_reasons(c, lo, hi)
            if reasons:
                raise ValueError('; '.join(reasons))
        return c, lo, hi, self._linf is not None and hi_l == self._tau_l and lo_l == self._ntau_l

    def _command(self, c: np.ndarray) -> np.ndarray:
        """Return y: the controlled part of c on the reachable subspace [N m]."""
        return c.copy() if self._reach is None else self._reach.dot(c)

    def _box(self, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """Return the box as ``[hi, -lo, 0]`` (2n + 1,) [N m] (see :class:`_BoxLevel`)."""
        return np.concatenate((hi, lo, _ZERO)) * self._sign3

    def _gauge(self, y: np.ndarray, top: np.ndarray, room: bool):
        """
        Return (lambda, q, b = n2 . y, the row of lambda): stage 1.

        :param y: (3,) [N m], y != 0, magnitude at most HUGE
        :param top: G_f, the supports of the box [N m], (2F,)
        :param room: every wheel has room on both sides (then every G_f > 0)
        :return: lambda = max q with ``q_f = b_f / G_f``; lambda is inf, and q the mask of
            those facets, when a facet of zero support (every wheel out of its plane without
            room on that side) has y beyond it
        """
        lvl = self._level_box
        b = lvl.n2.dot(y)
        if room:                               # every wheel has room on both sides: G > 0
            q = b / top
        else:
            zero = top == 0.0
            q = b / np.where(zero, math.inf, top)
            stop = zero & (b > ZERO_TOL * max(map(abs, y.tolist())))
            if stop.any():
                return math.inf, stop, b, -1
        row = int(q.argmax())
        return float(q[row]), q, b, row

    def solve(self, c: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> BoundedAllocation:
        """
        Allocate a torque under box bounds: the largest scale, then the minimax.

        :param c: (3,) torque to distribute, ``W u = c`` (``c = -torque_B``) [N m], finite
        :param lo: (n,) lower bounds [N m], finite, <= 0
        :param hi: (n,) upper bounds [N m], finite, >= 0
        :return: the wheel torques and what they achieve
        :raises ValueError: naming the wrong input (shape, sign, non-finite values)
        """
        c, lo, hi, static = self._inputs(c, lo, hi)
        if static:
            y = self._command(c)
            if self._level_box is None or not y.any():
                return BoundedAllocation(np.zeros(self.n), 1.0, 0.0, (-1, -1), y, self.tau)
            return self._static(c, y)
        return self.solve_valid(c, lo, hi)

    def solve_valid(self, c: np.ndarray, lo: np.ndarray, hi: np.ndarray
                    ) -> BoundedAllocation:
        """
        Run :meth:`solve` on inputs the caller has checked (a step's own bounds), by the stages.

        :param c: (3,) float torque [N m], finite
        :param lo: (n,) float lower bounds [N m], finite, <= 0
        :param hi: (n,) float upper bounds [N m], finite, >= 0
        :return: as :meth:`solve` (the general stages, also for the box [-tau, tau])
        """
        return self.solve_in(c, self.box(lo, hi))

    def box(self, lo: np.ndarray, hi: np.ndarray) -> 'Box':
        """
        Return the per-box products of :meth:`solve_in` (built once for many commands).

        :param lo: (n,) float lower bounds [N m], finite, <= 0 (checked by the caller)
        :param hi: (n,) float upper bounds [N m], finite, >= 0
        :return: the box with its facet supports
        """
        return Box(self, lo, hi)

    def solve_in(self, c: np.ndarray, box: 'Box') -> BoundedAllocation:
        """
        Run :meth:`solve` within a box whose products are built (:meth:`box`).

        :param c: (3,) float torque [N m], finite
        :param box: from :meth:`box` of this allocator
        :return: as :meth:`solve`
        """
        y = self._command(c)
        lvl = self._level_box
        big = max(map(abs, y.tolist()))
        if lvl is None or big == 0.0:
            return BoundedAllocation(np.zeros(self.n), 1.0, 0.0, (-1, -1), y, self.tau)
        # stage 1 on y itself, or on y / 2^e for a command beyond HUGE (no overflow)
        e = math.frexp(big)[1] if big > HUGE else 0
        yn = np.ldexp(y, -e) if e else y
        hl = box.hl
        lam, q, b, row = self._gauge(yn, box.top, box.room)
        if lam == math.inf:                      # no extent along y: scale 0
            return BoundedAllocation(np.zeros(self.n), 0.0, UTILIZATION_MAX, (-1, -1), y,
                                     self.tau, q, self)
        if e:
            lam_n, lam = lam, _scaled_up(lam, e)
        else:
            lam_n = lam
        if lam > 1.0:
            # on the boundary, y / lambda, on the facet that stops it: every wheel out of its
            # plane sits at its bound, so stage 2 has nothing to choose there but the free
            # wheels in the plane (for a defective facet the child level's minimax within the
            # bounds; any t on that facet needs the whole box)
            u = lvl.build(yn / lam_n, math.inf, row, hl, self._tau3)
            return BoundedAllocation(u, 1.0 / lam, lam, self._pairs[row], y, self.tau,
                                     q >= lam_n * (1.0 - TIE_TOL), self)
        if self._linf is not None:
            # inside: the static law's distribution, if it fits the box, is the optimum (the
            # box only removes solutions), at a third of the cost of stages 2 and 3
            u, t, pair = self._linf.single(c, saturate=True)
            if t <= 1.0 and all(x <= h for x, h in zip(u.tolist(), box.hi_list)) and all(
                    x >= v for x, v in zip(u.tolist(), box.lo_list)):
                return BoundedAllocation(u, 1.0, lam, pair, y, self.tau)
        bs = lvl.n2.dot(y) if e else b
        t, g = box.curve()
        tstar, row = lvl.minimax(bs, t, g, clamp=not box.room)
        scale, ys = 1.0, y
        if row < 0:
            return BoundedAllocation(np.zeros(self.n), scale, lam, (-1, -1), y, self.tau)
        u = lvl.build(ys, tstar, row, hl, self._tau3)
        return BoundedAllocation(u, scale, lam, self._pairs[row], y, self.tau)

    def _static(self, c: np.ndarray, y: np.ndarray) -> BoundedAllocation:
        """
        Allocate within the static box [-tau, tau]: today's L-inf law, to the bit.

        Stages 1 to 3 reduce to it there (one segment [0, 1] per facet, t* = the gauge); its
        precomputed W*_ij cost a third of the general stages.

        :param c: (3,) torque [N m], y != 0
        :param y: its reachable part [N m]
        :return: the allocation, the limiting wheels from the same facet table
        """
        u, util, pair = self._linf.single(c, saturate=True)
        if util <= 1.0:
            return BoundedAllocation(u, 1.0, util, pair, y, self.tau)
        big = max(map(abs, y.tolist()))
        q = self._linf.level.w2.dot(y if big <= HUGE else y / big)
        return BoundedAllocation(u, 1.0 / util, util, pair, y, self.tau,
                                 q >= float(q[q.argmax()]) * (1.0 - TIE_TOL), self)

    def gauge(self, c: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
        """
        Return the gauge lambda of a torque in the current envelope (stage 1 of :meth:`solve`).

        :param c: (3,) torque, ``W u = c`` [N m], finite
        :param lo: (n,) lower bounds [N m], <= 0
        :param hi: (n,) upper bounds [N m], >= 0
        :return: lambda >= 0: inside iff <= 1 (0 for a zero or unreachable command,
            UTILIZATION_MAX when the envelope has no extent along it)
        :raises ValueError: as :meth:`solve`
        """
        c, lo, hi, static = self._inputs(c, lo, hi)
        y = self._command(c)
        big = max(map(abs, y.tolist()))
        if self._level_box is None or big == 0.0:
            return 0.0
        if static:
            return self._linf.single(c, saturate=True)[1]      # the same as solve's
        e = math.frexp(big)[1] if big > HUGE else 0
        box = Box(self, lo, hi)
        lam = self._gauge(np.ldexp(y, -e) if e else y, box.top, box.room)[0]
        if lam == math.inf:
            return UTILIZATION_MAX
        return _scaled_up(lam, e) if e else lam

    def l2(self, c: np.ndarray) -> np.ndarray:
        """
        Return the static minimum-norm u with ``C W u = C c`` (Basilisk rwMotorTorque).

        Basilisk's ``u = -(C G_s)^T (C G_s (C G_s)^T)^-1 C L_r`` in this package's sign
        convention (``W u = c``, ``c = -torque_B``), as a precomputed pseudo-inverse (also
        defined where ``C W`` loses rank). No bounds apply.

        :param c: (3,) torque [N m], finite
        :return: (n,) u [N m]
        :raises ValueError: for a wrong shape or a non-finite value
        """
        c = np.asarray(c, dtype=float)
        if c.shape != (3,) or not np.isfinite(c).all():
            raise ValueError(f'c must be 3 finite numbers [N m], got {c!r}')
        return self._l2.dot(c)

    def _wheels_of(self, rows: np.ndarray) -> Tuple[int, ...]:
        """Return the wheels out of the plane of some rows of n2 (each at a bound there)."""
        hit = np.flatnonzero(rows).tolist()
        if len(hit) == 1:
            return self._out_of_plane[hit[0]]
        return tuple(sorted(set().union(*(self._out_of_plane[r] for r in hit))))


def _scaled_up(lam: float, e: int) -> float:
    """Return ``lam * 2^e`` capped at UTILIZATION_MAX (``math.ldexp`` raises on overflow)."""
    if math.frexp(lam)[1] + e > 1024:
        return UTILIZATION_MAX
    return min(math.ldexp(lam, e), UTILIZATION_MAX)


def _control_rows(control_axes) -> Optional[np.ndarray]:
    """
    Return orthonormal rows C spanning the control axes (None: all of R^3).

    :param control_axes: (m, 3) rows, m in 1..3, or None
    :return: (m, 3) with C C^T = I, or None (three independent axes constrain everything)
    :raises ValueError: for a wrong shape, a non-finite value or dependent rows
    """
    if control_axes is None:
        return None
    try:
        rows = np.asarray(control_axes, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'control_axes must be numbers, got {control_axes!r}') from None
    if rows.ndim != 2 or rows.shape[1] != 3 or not 1 <= rows.shape[0] <= 3:
        raise ValueError(f'control_axes must have shape (m, 3) with m in 1..3, got shape '
                         f'{rows.shape}')
    if not np.isfinite(rows).all():
        raise ValueError('control_axes must be finite (no NaN or Inf)')
    sv = np.linalg.svd(rows, compute_uv=False)
    if not sv[-1] > SPAN_TOL * sv[0]:
        raise ValueError(f'control_axes must be linearly independent rows, got singular '
                         f'values {sv.tolist()}')
    if rows.shape[0] == 3:
        return None
    return orthonormal_basis(rows, SPAN_TOL)


def _box_reasons(c: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> List[str]:
    """Collect what is wrong with a command and its box (empty: only a sum overflowed)."""
    reasons = []
    if not np.isfinite(c).all():
        reasons.append(f'c must be finite (no NaN or Inf), got {c.tolist()}')
    for name, arr, ok in (('lo', lo, lo <= 0.0), ('hi', hi, hi >= 0.0)):
        bad = np.flatnonzero(~np.isfinite(arr) | ~ok)
        if bad.size:
            side = '<= 0' if name == 'lo' else '>= 0'
            reasons.append(f'{name} must be finite and {side} [N m], wheel(s) {bad.tolist()} '
                           f'have {arr[bad].tolist()}')
    return reasons


def _frozen(arr: np.ndarray) -> np.ndarray:
    """Mark a configure-time product read-only."""
    arr.setflags(write=False)
    return arr
