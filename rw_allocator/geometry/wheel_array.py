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

"""Reaction-wheel array geometry: spin axes and per-wheel limits in the body frame B."""

from __future__ import annotations

import math
from typing import Iterable, List, Optional, Sequence, Tuple, Union

import numpy as np

from rw_allocator.geometry.linalg import (
    limit_range, per_wheel, PLANE_TOL, rank as axes_rank, rank_band, SPAN_TOL,
    unresolved_geometry)

#: Symmetry-axis names accepted by :meth:`WheelArray.symmetric`.
SYMMETRY_AXES = ('x', 'y', 'z')

KINDS = ('momentum', 'torque')


def check_kind(kind: str) -> str:
    """
    Validate an envelope kind.

    :param kind: ``'momentum'`` or ``'torque'``
    :return: the kind
    :raises ValueError: for any other value
    """
    if kind not in KINDS:
        raise ValueError(f"kind must be 'momentum' or 'torque', got {kind!r}")
    return kind


class WheelArray:
    """
    An array of n reaction wheels: unit spin axes in the body frame and their limits.

    The distribution matrix of the paper (Eq. 3) is ``W = axes.T`` (3 x n): a vector of wheel
    momenta ``h_wheels`` [N m s] gives the total wheel momentum ``H_B = W @ h_wheels``, and wheel
    torques ``u`` [N m] give ``W @ u``.

    Instances are immutable plain values (equal and hashable by names, axes and limits) and
    cache nothing: what is built from an array (envelopes, facet tables, W*_ij, null-space
    bases) belongs to whoever built it (an allocator, a configured step, the runtime).
    """

    def __init__(self, axes, h_max=1.0, tau_max=1.0,
                 names: Optional[Sequence[str]] = None,
                 allow_rank_deficient: bool = False):
        """
        Build a wheel array.

        :param axes: spin axes, shape (n, 3), one row per wheel, body frame; normalized on input
        :param h_max: momentum limit [N m s], scalar or one value per wheel
        :param tau_max: torque limit [N m], scalar or one value per wheel
        :param names: wheel names (default ``rw1`` .. ``rwn``), unique
        :param allow_rank_deficient: accept axes that do not span 3-D (fewer than three
            independent axes, e.g. after wheel failures); the allocator then reaches only the
            spanned subspace and reports the lost axes
        :raises ValueError: naming every field that is wrong and what it got, including what
            the package cannot resolve (``rw_allocator.geometry.linalg``): a limit outside
            [LIMIT_MIN, LIMIT_MAX] or limits of one kind more than LIMIT_RATIO_MAX apart; two
            axes, or a wheel and the plane of two others, whose sine lies in [DEFECT_SINE,
            RESOLUTION_SINE); a rank-3 array whose smallest relative singular value lies in
            [DEFECT_SINE, SPAN_TOL)
        """
        reasons = []
        try:
            raw = np.array(axes, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f'axes must be numbers, shape (n, 3), got {axes!r}') from None
        if raw.ndim == 1 and raw.size % 3 == 0 and raw.size > 0:
            raw = raw.reshape(-1, 3)
        if raw.ndim != 2 or raw.shape[1] != 3:
            raise ValueError(f'axes must have shape (n, 3), got shape {raw.shape}')
        n = raw.shape[0]
        min_wheels = 1 if allow_rank_deficient else 3
        if n < min_wheels:
            reasons.append(f'axes must have at least {min_wheels} wheels (n >= {min_wheels}), '
                           f'got {n}')
        nonfinite = [k for k in range(n) if not np.all(np.isfinite(raw[k]))]
        if nonfinite:
            reasons.append(f'axes must be finite, wheel(s) {nonfinite} contain NaN or Inf')
        # scale each row by its largest component first: no overflow or underflow in the norm
        big = np.zeros(n)
        finite = [k for k in range(n) if k not in nonfinite]
        big[finite] = np.max(np.abs(raw[finite]), axis=1) if finite else 0.0
        zero = [k for k in finite if not big[k] > 0.0]
        if zero:
            reasons.append(f'axes must have non-zero length, wheel(s) {zero} have length 0')
        h_arr = per_wheel(h_max, n, 'h_max', 'N m s', reasons)
        t_arr = per_wheel(tau_max, n, 'tau_max', 'N m', reasons)
        for arr, field, unit in ((h_arr, 'h_max', 'N m s'), (t_arr, 'tau_max', 'N m')):
            if np.all(np.isfinite(arr)) and np.all(arr > 0.0):
                limit_range(arr, field, unit, reasons)
        if names is None:
            names = [f'rw{k + 1}' for k in range(n)]
        names = tuple(str(s) for s in names)
        if len(names) != n:
            reasons.append(f'names must have {n} entries (one per wheel), got {len(names)}')
        elif len(set(names)) != n:
            dup = sorted({s for s in names if names.count(s) > 1})
            reasons.append(f'names must be unique, repeated: {dup}')
        unit = np.zeros_like(raw)
        good = [k for k in range(n) if k not in nonfinite and k not in zero]
        # rows of moderate size as they are (unit input stays bit-identical), others scaled
        # by their largest component first
        pre = np.where((big[good] > 1e-150) & (big[good] < 1e150), 1.0, big[good])
        scaled = raw[good] / pre[:, None]
        unit[good] = scaled / np.linalg.norm(scaled, axis=1)[:, None]
        rank = 0
        if n and not nonfinite and not zero:
            rank = self._check_geometry(unit, allow_rank_deficient, reasons)
        if reasons:
            raise ValueError('invalid wheel array: ' + '; '.join(reasons))
        unit.setflags(write=False)
        h_arr.setflags(write=False)
        t_arr.setflags(write=False)
        self._axes = unit
        self._h_max = h_arr
        self._tau_max = t_arr
        self._names = names
        self._rank = rank
        # + 0.0 turns -0.0 into 0.0, which == (array_equal) does not tell apart either
        self._hash = hash((names, (unit + 0.0).tobytes(), (h_arr + 0.0).tobytes(),
                           (t_arr + 0.0).tobytes()))

    @staticmethod
    def _check_geometry(unit: np.ndarray, allow_rank_deficient: bool,
                        reasons: List[str]) -> int:
        """
        Return the rank of unit axes; append what cannot be resolved (the refused band).

        :param unit: unit spin axes, (n, 3)
        :param allow_rank_deficient: accept an array of rank 1 or 2 (not one nearly coplanar)
        :param reasons: the gathered validation errors, appended to
        :return: the rank of the axes at :data:`SPAN_TOL`
        """
        reasons.extend(unresolved_geometry(unit))
        rank = axes_rank(unit, SPAN_TOL)
        n = unit.shape[0]
        if not allow_rank_deficient and n >= 3:
            near = rank_band(unit)
            if near:
                reasons.append(
                    f'axes must span 3-D with a smallest relative singular value of at least '
                    f'{SPAN_TOL:g}, got {near:.3g}: the array is nearly coplanar (it can barely '
                    f'act along one body axis)')
            elif rank < 3:
                reasons.append(
                    f'axes must span 3-D (rank 3), got rank {rank}: the array cannot produce '
                    f'torque about every body axis')
        return rank

    # ------------------------------------------------------------------ constructors
    @classmethod
    def symmetric(cls, n: int, elevation_deg: float, h_max=1.0, tau_max=1.0,
                  axis: str = 'x', names: Optional[Sequence[str]] = None) -> 'WheelArray':
        """
        Build the paper's symmetric array: n wheels evenly spaced in azimuth about an axis.

        Wheel k (0-based) sits at azimuth ``az = 2 pi k / n`` with spin axis
        ``[sin(eta), cos(eta) sin(az), cos(eta) cos(az)]`` in (symmetry, p, q) coordinates, which
        reproduces the paper's Eqs. 23, 28 and 34 for ``axis='x'``; for ``'y'`` and ``'z'`` the
        components are permuted cyclically (JWST's array has its symmetry axis on z).

        :param n: number of wheels (>= 3)
        :param elevation_deg: elevation eta of each spin axis above the plane normal to the
            symmetry axis [deg]
        :param h_max: momentum limit [N m s], scalar or per wheel
        :param tau_max: torque limit [N m], scalar or per wheel
        :param axis: symmetry axis, ``'x'``, ``'y'`` or ``'z'``
        :param names: optional wheel names
        :return: the wheel array
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 3:
            raise ValueError(f'n (symmetric count) must be an integer >= 3, got {n!r}')
        try:
            eta = math.radians(float(elevation_deg))
        except (TypeError, ValueError):
            raise ValueError(
                f'elevation_deg must be a number [deg], got {elevation_deg!r}') from None
        if not (math.isfinite(eta) and abs(eta) < math.pi / 2):
            raise ValueError(f'elevation_deg must be finite and in (-90, 90) [deg], '
                             f'got {elevation_deg!r}')
        if math.sin(eta) == 0.0:
            raise ValueError('elevation_deg must be non-zero: at 0 deg every spin axis lies in '
                             'the plane normal to the symmetry axis (rank 2)')
        if axis not in SYMMETRY_AXES:
            raise ValueError(f"axis (symmetry axis) must be one of 'x', 'y', 'z', got {axis!r}")
        az = 2.0 * math.pi * np.arange(n) / n
        base = np.column_stack([np.full(n, math.sin(eta)),
                                math.cos(eta) * np.sin(az),
                                math.cos(eta) * np.cos(az)])
        shift = SYMMETRY_AXES.index(axis)
        axes = np.roll(base, shift, axis=1)
        return cls(axes, h_max=h_max, tau_max=tau_max, names=names)

    def without(self, wheel: Union[int, str, Iterable[Union[int, str]]],
                allow_rank_deficient: bool = False) -> 'WheelArray':
        """
        Return the array with one or more wheels removed (e.g. a failed wheel).

        :param wheel: index (0-based) or name, or an iterable of them
        :param allow_rank_deficient: see :class:`WheelArray`
        :return: a new array of the remaining wheels, names and limits kept
        """
        if isinstance(wheel, (int, np.integer, str)):
            wheel = [wheel]
        drop = {self.index(w) for w in wheel}
        keep = [k for k in range(self.n) if k not in drop]
        return self.subset(keep, allow_rank_deficient=allow_rank_deficient)

    def subset(self, keep: Sequence[int], allow_rank_deficient: bool = False) -> 'WheelArray':
        """
        Return the array made of the wheels with the given indices, in that order.

        :param keep: 0-based wheel indices
        :param allow_rank_deficient: see :class:`WheelArray`
        :return: the sub-array
        """
        keep = list(keep)
        return WheelArray(self._axes[keep], self._h_max[keep], self._tau_max[keep],
                          names=[self._names[k] for k in keep],
                          allow_rank_deficient=allow_rank_deficient)

    def index(self, wheel: Union[int, str]) -> int:
        """
        Return the 0-based index of a wheel given by index or name.

        :param wheel: index or name
        :return: the index
        :raises ValueError: for an unknown name or an index out of range
        """
        if isinstance(wheel, str):
            if wheel not in self._names:
                raise ValueError(f'unknown wheel name {wheel!r}, wheels are {list(self._names)}')
            return self._names.index(wheel)
        k = int(wheel)
        if not 0 <= k < self.n:
            raise ValueError(f'wheel index must be in 0..{self.n - 1}, got {wheel!r}')
        return k

    # ------------------------------------------------------------------ properties
    @property
    def n(self) -> int:
        """Return the number of wheels."""
        return self._axes.shape[0]

    @property
    def axes(self) -> np.ndarray:
        """Return the unit spin axes, shape (n, 3), body frame (read-only)."""
        return self._axes

    @property
    def W(self) -> np.ndarray:  # noqa: N802  (the paper's name)
        """Return the distribution matrix W = [w_1 ... w_n], shape (3, n) (paper Eq. 3)."""
        return self._axes.T

    @property
    def h_max(self) -> np.ndarray:
        """Return the per-wheel momentum limits [N m s], shape (n,)."""
        return self._h_max

    @property
    def tau_max(self) -> np.ndarray:
        """Return the per-wheel torque limits [N m], shape (n,)."""
        return self._tau_max

    @property
    def names(self) -> Tuple[str, ...]:
        """Return the wheel names, in configured order."""
        return self._names

    @property
    def rank(self) -> int:
        """Return the rank of W at SPAN_TOL: 3 for an array that controls every body axis."""
        return self._rank

    def limits(self, kind: str) -> np.ndarray:
        """
        Return the per-wheel limits for an envelope kind.

        :param kind: ``'momentum'`` (h_max [N m s]) or ``'torque'`` (tau_max [N m])
        :return: shape (n,)
        """
        return self._h_max if check_kind(kind) == 'momentum' else self._tau_max

    def is_defective(self, tol: float = PLANE_TOL) -> bool:
        """
        Tell whether the paper's non-defect assumption fails.

        :param tol: tolerance on the triple products and on |w_i x w_j|
        :return: True if two axes are parallel or any three are coplanar
        """
        a = self._axes
        n = self.n
        for i in range(n):
            for j in range(i + 1, n):
                c = np.cross(a[i], a[j])
                nc = np.linalg.norm(c)
                if nc < tol:
                    return True
                t = a @ (c / nc)
                t[[i, j]] = 1.0
                if np.any(np.abs(t) < tol):
                    return True
        return False

    def generators(self, kind: str) -> np.ndarray:
        """
        Return the zonotope generators ``L_k w_k`` of an envelope kind.

        :param kind: ``'momentum'`` (h_max [N m s]) or ``'torque'`` (tau_max [N m])
        :return: shape (n, 3)
        """
        return self._axes * self.limits(kind)[:, None]

    def __repr__(self) -> str:
        """Return a short description."""
        return f'WheelArray(n={self.n}, rank={self.rank}, names={list(self._names)})'

    def __eq__(self, other) -> bool:
        """Compare geometry, limits and names."""
        if not isinstance(other, WheelArray):
            return NotImplemented
        return (self._names == other._names and np.array_equal(self._axes, other._axes)
                and np.array_equal(self._h_max, other._h_max)
                and np.array_equal(self._tau_max, other._tau_max))

    def __hash__(self) -> int:
        """Hash geometry, limits and names (consistent with ``==``)."""
        return self._hash
