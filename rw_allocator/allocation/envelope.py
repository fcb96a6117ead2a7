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
Torque and momentum envelopes of a wheel array: the projected hypercube (paper Sec. II).

All lengths are physical: [N m s] for ``kind='momentum'`` (limits ``h_max``), [N m] for
``kind='torque'`` (limits ``tau_max``). With every limit equal to 1 the numbers are the paper's
(units of one wheel).
"""

from __future__ import annotations

from dataclasses import dataclass
import functools
from typing import Dict, List, Tuple

import numpy as np

from rw_allocator.allocation.laws import allocator
from rw_allocator.allocation.minimax import MinimaxLevel, PLANE_TOL
from rw_allocator.geometry.linalg import cross_accurate
from rw_allocator.geometry.wheel_array import check_kind, WheelArray


@dataclass(frozen=True)
class PairTable:
    """
    The paper's per-facet quantities for every ordered pair (i, j), i != j (Eqs. 4-10, 13, 18).

    Row r describes facet ij (the one on the side of ``w_i x w_j``); facet ji is row
    ``reverse[r]``. Rows of parallel pairs (no facet) hold NaN vectors and ``parallel=True``.
    """

    i: np.ndarray                 #: (M,) first wheel (0-based)
    j: np.ndarray                 #: (M,) second wheel
    n: np.ndarray                 #: (M, 3) unit normal (w_i x w_j) / |w_i x w_j|, Eq. 4
    v: np.ndarray                 #: (M, 3) sum_k L_k w_k sign(w_k . n_ij), Eq. 8 [limit unit]
    d: np.ndarray                 #: (M,) facet distance v . n = sum_k L_k |w_k . n|, Eq. 10
    w: np.ndarray                 #: (M, 3) n_ij / d_ij, Eq. 13 [1 / limit unit]
    g: np.ndarray                 #: (M,) g_ij of Eq. 18 (dimensionless, per unit of L_i)
    normal_on_facet: np.ndarray   #: (M,) the point d_ij n_ij lies on the facet
    parallel: np.ndarray          #: (M,) w_i and w_j are parallel (no facet)
    coplanar: np.ndarray          #: (M,) some third axis lies in the ij plane (zonogon facet)
    facet: np.ndarray             #: (M,) index of the merged facet pair, -1 if parallel
    reverse: np.ndarray           #: (M,) row of the ji facet

    def row(self, i: int, j: int) -> int:
        """
        Return the row of the ordered pair (i, j).

        :param i: first wheel (0-based)
        :param j: second wheel (0-based)
        :return: row index
        """
        hit = np.nonzero((self.i == i) & (self.j == j))[0]
        if hit.size == 0:
            raise ValueError(f'no ordered pair ({i}, {j}) in this array')
        return int(hit[0])


class Envelope:
    """
    The envelope of a wheel array: facets, vertices, structure and capacities.

    Built once per array and kind (configure time); the caller keeps it. The facet table
    and W+ are those of the array's L-inf allocator (:func:`allocator`, kept there), so an
    envelope and an allocator of the same array share one facet table.
    """

    def __init__(self, array: WheelArray, kind: str = 'momentum'):
        """
        Build every facet and vertex of the envelope (configure time).

        :param array: the wheel array (rank 3)
        :param kind: ``'momentum'`` or ``'torque'``
        """
        check_kind(kind)
        if array.rank != 3:
            raise ValueError(f'an envelope needs axes that span 3-D, got rank {array.rank}')
        self.array = array
        self.kind = kind
        self.limits = array.limits(kind)
        self.generators = array.generators(kind)
        linf = allocator(array, 'linf', kind)
        self.level: MinimaxLevel = linf.level
        #: the pseudo-inverse W+ (paper Eq. 22), for the L2 capacities
        self.pinv = linf.pinv
        self._linf = linf
        lvl = self.level
        self.normals = lvl.normals          #: (F, 3) one unit normal per pair of parallel facets
        self.distances = lvl.distances      #: (F,) distance of those facets from the origin
        self.w = lvl.w                      #: (F, 3) normal / distance (Eq. 13)
        self.free_wheels = lvl.free         #: wheels lying in each facet plane
        self.pairs = self._pair_table()
        self.vertices, self.vertex_signs, self.vertex_facets = self._vertices()
        f = int(np.argmin(self.distances))
        self.min_capacity = float(self.distances[f])
        self.worst_direction = self.normals[f].copy()

    # ------------------------------------------------------------------ capacities
    def utilization(self, vec) -> np.ndarray:
        """
        Fraction of the envelope a vector uses along its own direction.

        ``max_f |w_f . H|``: 1.0 on the boundary, above 1 outside (the wheels cannot deliver
        it). It equals the L-inf distribution's largest wheel fraction ``max_k |h_k| / L_k``.

        :param vec: momentum [N m s] or torque [N m], shape (3,) or (N, 3)
        :return: scalar or (N,)
        """
        return self._linf.utilization(vec)

    def capacity(self, direction) -> np.ndarray:
        """
        Largest magnitude the array can reach along a direction.

        :param direction: shape (3,) or (N, 3), any non-zero length
        :return: [N m s] or [N m], scalar or (N,)
        """
        u = np.asarray(direction, dtype=float)
        u = u / np.linalg.norm(u, axis=-1, keepdims=True)
        return 1.0 / self.utilization(u)

    def l2_capacity(self, direction) -> np.ndarray:
        """
        Largest magnitude the pseudo-inverse (L2) law reaches along a direction.

        :param direction: shape (3,) or (N, 3)
        :return: [N m s] or [N m], scalar or (N,)
        """
        u = np.asarray(direction, dtype=float)
        u = u / np.linalg.norm(u, axis=-1, keepdims=True)
        frac = np.abs(u @ self.pinv.T) / self.limits
        return 1.0 / np.max(frac, axis=-1)

    @property
    def l2_min_capacity(self) -> float:
        """Smallest L2 capacity over all directions: ``min_k L_k / |row_k(W+)|``."""
        return float(np.min(self.limits / np.linalg.norm(self.pinv, axis=1)))

    @property
    def l2_worst_direction(self) -> np.ndarray:
        """Direction of the smallest L2 capacity (unit vector)."""
        rows = self.pinv
        k = int(np.argmax(np.linalg.norm(rows, axis=1) / self.limits))
        return rows[k] / np.linalg.norm(rows[k])

    def structure(self) -> Dict[int, int]:
        """
        Count the vertices by the number of facets that meet there (paper Sec. II).

        :return: {number of facets meeting at a vertex: number of such vertices}
        """
        counts, num = np.unique(self.vertex_facets, return_counts=True)
        return {int(c): int(k) for c, k in zip(counts, num)}

    def facet_polygons(self) -> List[Tuple[np.ndarray, np.ndarray]]:
        """
        Build every facet of the envelope as a convex polygon.

        Each pair of parallel facets gives two polygons, one per side. A polygon is made of the
        envelope vertices ``x`` on its plane (``n . x == d``), ordered counter-clockwise about the
        outward normal, by angle around their centroid.

        :return: [(outward unit normal (3,), vertices (k, 3) in envelope units), ...], 2 F items
        """
        return [(side * self.normals[f], pts) for (f, side), pts in self._polygons.items()]

    def triangles(self) -> np.ndarray:
        """
        Split the surface of the envelope into triangles: every facet polygon, fanned out.

        Vertices are exactly :attr:`vertices` (the same numbers, no rounding), each triangle
        counter-clockwise seen from outside, so its right-hand normal points outward (what a
        renderer's back-face culling expects). A parallelogram facet gives two triangles.

        :return: (m, 3, 3): triangle, corner, xyz [N m] or [N m s]
        """
        return np.concatenate([_fan(pts) for pts in self._polygons.values()])

    def facet_of_pair(self, i: int, j: int) -> int:
        """
        Return the facet (index into :attr:`normals`) whose plane the pair (i, j) spans.

        :param i: first wheel (0-based, this envelope's array)
        :param j: second wheel (0-based), not parallel to ``i``
        :return: facet index
        :raises ValueError: for a pair that spans no facet (parallel axes) or is unknown
        """
        row = self.pairs.row(i, j)
        if self.pairs.parallel[row]:
            raise ValueError(f'wheels {i} and {j} are parallel: they span no facet')
        return int(self.pairs.facet[row])

    def facet_triangles(self, i: int, j: int, direction) -> np.ndarray:
        """
        Return the facet of the pair (i, j) on the side a direction points to, as triangles.

        This is the facet a command along ``direction`` meets when the minimax law selected
        the pair (i, j) (``StepReport.active_facet``): of the two parallel facets of the
        pair, the one whose outward normal has a positive projection on ``direction``.

        :param i: first wheel (0-based, this envelope's array)
        :param j: second wheel (0-based)
        :param direction: any non-zero vector along the command (3,) (a zero projection
            takes the facet on the side of ``+n``)
        :return: (k, 3, 3) triangles as :meth:`triangles` gives them (2 for a parallelogram)
        """
        f = self.facet_of_pair(i, j)
        side = -1.0 if float(np.dot(self.normals[f], direction)) < 0.0 else 1.0
        return _fan(self._polygons[(f, side)])

    @functools.cached_property
    def _polygons(self) -> Dict[Tuple[int, float], np.ndarray]:
        """Facet polygons by (facet, side +-1.0): vertices counter-clockwise about the normal."""
        return {key: self.vertices[idx] for key, idx in self.polygon_indices.items()}

    @functools.cached_property
    def polygon_indices(self) -> Dict[Tuple[int, float], np.ndarray]:
        """
        Facet polygons as indices into :attr:`vertices` (and :attr:`vertex_signs`).

        Keyed by (facet, side +-1.0), counter-clockwise about the outward normal
        ``side * normals[facet]``; :class:`BoxEnvelope` reuses them for any box of wheel values.

        :return: {(facet, side): (k,) vertex indices}
        """
        verts = self.vertices
        # on a plane to PLANE_TOL of the envelope's size: scale-free, as the facet tests
        scale = float(np.max(np.abs(verts)))
        out = {}
        for f, (normal, dist) in enumerate(zip(self.normals, self.distances)):
            for side in (1.0, -1.0):
                m = side * normal
                idx = np.nonzero(np.abs(verts @ m - dist) <= PLANE_TOL * scale)[0]
                if idx.size < 3:
                    continue
                pts = verts[idx]
                c = pts.mean(axis=0)
                e1 = pts[0] - c
                e1 /= np.linalg.norm(e1)
                e2 = np.cross(m, e1)
                ang = np.arctan2((pts - c) @ e2, (pts - c) @ e1)
                out[(f, side)] = idx[np.argsort(ang)]
        return out

    # ------------------------------------------------------------------ construction
    def _pair_table(self) -> PairTable:
        a = self.array.axes
        lim = self.limits
        n = a.shape[0]
        i, j = np.nonzero(~np.eye(n, dtype=bool))
        c = cross_accurate(a[i], a[j])                         # the allocator's normals
        s = np.linalg.norm(c, axis=1)
        parallel = s < PLANE_TOL
        with np.errstate(invalid='ignore', divide='ignore'):
            nrm = c / s[:, None]
        nrm[parallel] = np.nan
        t = nrm @ a.T                                          # (M, n) triple products
        t[np.arange(len(i)), i] = 0.0
        t[np.arange(len(i)), j] = 0.0
        small = np.abs(t) < PLANE_TOL
        sgn = np.where(small, 0.0, np.sign(t))
        coplanar = ~parallel & (np.sum(small, axis=1) > 2)
        v = (sgn * lim) @ a
        d = np.sum(np.abs(t) * lim * ~small, axis=1)
        with np.errstate(invalid='ignore', divide='ignore'):
            w = nrm / d[:, None]
            cij = np.einsum('mk,mk->m', a[i], a[j])
            wi_v = np.einsum('mk,mk->m', a[i], v)
            wj_v = np.einsum('mk,mk->m', a[j], v)
            g = (wi_v - cij * wj_v) / (s ** 2) / lim[i]
        # the normal point d n lies on the facet iff it is not outside the envelope
        util = np.max(np.abs((d[:, None] * nrm) @ self.w.T), axis=1)
        on_facet = ~parallel & (util <= 1.0 + 1e-9)
        facet = np.full(len(i), -1)
        ok = ~parallel
        facet[ok] = np.argmax(np.abs(nrm[ok] @ self.normals.T), axis=1)
        reverse = (j * (n - 1) + np.where(i < j, i, i - 1))
        for arr in (nrm, v, d, w, g):
            arr.setflags(write=False)
        return PairTable(i=i, j=j, n=nrm, v=v, d=d, w=w, g=g, normal_on_facet=on_facet,
                         parallel=parallel, coplanar=coplanar, facet=facet, reverse=reverse)

    def _vertices(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Vertices of every facet polygon, merged: (points, sign vectors, facets at each)."""
        g = self.generators
        lvl = self.level
        rows = []
        pairs = [f for f, free in enumerate(lvl.free) if len(free) == 2]
        if pairs:
            # parallelogram facets, all at once: the four sign pairs of the two free wheels
            free = np.array([lvl.free[f] for f in pairs])              # (K, 2)
            base = np.concatenate([lvl.signs[pairs], -lvl.signs[pairs]])  # (2K, n)
            free = np.concatenate([free, free])
            corners = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]], dtype=float)
            s = np.repeat(base[:, None, :], 4, axis=1)                 # (2K, 4, n)
            k = np.arange(free.shape[0])
            for c in range(4):
                s[k, c, free[:, 0]] = corners[c, 0]
                s[k, c, free[:, 1]] = corners[c, 1]
            rows.append(s.reshape(-1, g.shape[0]))
        for f in range(len(lvl.free)):
            if len(lvl.free[f]) == 2:
                continue
            free = list(lvl.free[f])
            corners = _zonogon_signs(g[free], lvl.normals[f])
            for side in (1.0, -1.0):
                s = np.repeat(side * lvl.signs[f][None, :], corners.shape[0], axis=0)
                s[:, free] = corners
                rows.append(s)
        signs = np.concatenate(rows).astype(np.int8)
        uniq, count = np.unique(signs, axis=0, return_counts=True)
        return uniq.astype(float) @ g, uniq, count


class BoxEnvelope:
    """
    The envelope of per-wheel boxes ``lo_k <= u_k <= hi_k`` (``lo <= 0 <= hi``): ``{W u}``.

    At the current wheel state (``torque_bounds`` of the measured speeds) this is the torque
    envelope the wheels can give now: a zonotope shifted and stretched from the static one,
    whose facet normals are the static envelope's (a zero-width wheel only removes facets), so
    its vertices are the static vertices' sign vectors applied to the box and its facets the
    static facets. The body torque ``-W u`` of a box is the envelope of the box
    ``[-hi, -lo]``. Lengths in the unit of the box ([N m] for torque bounds).
    """

    def __init__(self, envelope: Envelope, lo: np.ndarray, hi: np.ndarray):
        """
        Build the envelope of a box over the wheels of a static envelope.

        :param envelope: the static envelope of the same wheels (its structure is reused)
        :param lo: lower bounds (n,), <= 0 [N m] (or the envelope's unit)
        :param hi: upper bounds (n,), >= 0
        :raises ValueError: for a wrong shape, a non-finite value, ``lo > 0`` or ``hi < 0``
        """
        n = envelope.array.n
        lo = np.array(lo, dtype=float).reshape(-1)
        hi = np.array(hi, dtype=float).reshape(-1)
        reasons = []
        for name, v, bad in (('lo', lo, lo > 0.0), ('hi', hi, hi < 0.0)):
            if v.shape != (n,):
                reasons.append(f'{name} must have {n} values, got {v.size}')
            elif not np.all(np.isfinite(v)) or np.any(bad):
                reasons.append(f'{name} must be finite and {"<= 0" if name == "lo" else ">= 0"}'
                               f', got {v.tolist()}')
        if reasons:
            raise ValueError('invalid box: ' + '; '.join(reasons))
        for v in (lo, hi):
            v.setflags(write=False)
        self.envelope = envelope
        self.array = envelope.array
        self.lo = lo
        self.hi = hi
        s = envelope.vertex_signs
        picked = np.where(s > 0, hi, np.where(s < 0, lo, 0.5 * (lo + hi)))
        #: (m, 3) the static vertices' images (coincident where a wheel has zero width)
        self.vertices = picked @ envelope.array.axes
        #: (2F, 3) outward unit normals of every facet: the static normals, both sides
        self.normals = np.concatenate([envelope.normals, -envelope.normals])
        #: (2F,) support of the envelope along each normal (the facet plane's offset)
        self.offsets = self.support(self.normals)
        f = int(np.argmin(self.offsets))
        #: the distance from the origin to the boundary: the smallest capacity over all
        #: directions (the box contains 0, so >= 0), reached along :attr:`worst_direction`
        self.min_capacity = max(float(self.offsets[f]), 0.0)
        self.worst_direction = self.normals[f].copy()

    def support(self, normals: np.ndarray) -> np.ndarray:
        """
        Support function ``max_u m . W u`` over the box, for each row m.

        :param normals: directions (k, 3) or (3,)
        :return: (k,) or scalar
        """
        t = np.asarray(normals, dtype=float) @ self.array.axes.T
        return np.sum(np.maximum(t * self.hi, t * self.lo), axis=-1)

    def facet_polygons(self) -> List[Tuple[np.ndarray, np.ndarray]]:
        """
        Build every facet as a polygon, as :meth:`Envelope.facet_polygons` does.

        A facet whose in-plane wheels all have zero width collapses to a segment or a point
        (it is kept: it still bounds the set); repeated corners are dropped.

        :return: [(outward unit normal (3,), vertices (k, 3)), ...]
        """
        out = []
        for (f, side), idx in self.envelope.polygon_indices.items():
            pts = self.vertices[idx]
            keep = np.ones(len(pts), dtype=bool)
            keep[1:] = np.any(np.abs(np.diff(pts, axis=0)) > 0.0, axis=1)
            out.append((side * self.envelope.normals[f], pts[keep]))
        return out


def _fan(polygon: np.ndarray) -> np.ndarray:
    """
    Split a convex polygon into triangles around its first vertex (orientation kept).

    :param polygon: (k, 3) vertices in order, k >= 3
    :return: (k - 2, 3, 3)
    """
    k = polygon.shape[0]
    return np.stack([np.repeat(polygon[:1], k - 2, axis=0), polygon[1:-1], polygon[2:]], axis=1)


def _zonogon_signs(g: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """
    Sign vectors of the vertices of the zonogon spanned by in-plane generators.

    :param g: in-plane generators, shape (p, 3), p >= 1
    :param normal: unit normal of the plane
    :return: shape (2 q, p) with entries +-1, q = number of distinct generator directions
    """
    b1 = g[0] / np.linalg.norm(g[0])
    b2 = np.cross(normal, b1)
    phi = np.arctan2(g @ b2, g @ b1)
    crit = np.mod(np.concatenate([phi + np.pi / 2, phi - np.pi / 2]), 2 * np.pi)
    crit = np.sort(crit)
    keep = np.concatenate([[True], np.diff(crit) > 1e-9])
    crit = crit[keep]
    if crit.size > 1 and crit[-1] - crit[0] > 2 * np.pi - 1e-9:
        crit = crit[:-1]
    mids = (crit + np.diff(np.concatenate([crit, crit[:1] + 2 * np.pi])) / 2)
    e = np.cos(mids)[:, None] * b1 + np.sin(mids)[:, None] * b2
    return np.sign(e @ g.T)
