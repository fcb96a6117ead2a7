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
Exact minimax (L-inf) distribution over a zonotope, by facet selection (paper Sec. III).

The available wheel momenta (or torques) fill the zonotope ``Z = {sum_k x_k g_k : |x_k| <= 1}``
with generators ``g_k = L_k w_k`` (limit times unit spin axis). For a command ``y`` the minimax
fraction ``t = min max_k |x_k|`` over ``sum_k x_k g_k = y`` is the gauge of Z at y. It is
``t = max_f |w_f . y|`` over the facet pairs f, where ``w_f = m_f / d_f`` is the facet normal
over its distance (paper Eqs. 13 and 20), and on the active facet every wheel not parallel to
the facet plane is saturated at ``x_k = t sign(g_k . m_f)`` (paper Eq. 14).

When the paper's non-defect assumption holds, exactly two wheels lie in each facet plane and
their values follow from a 2 x 2 solve: the whole map is one precomputed matrix ``W*_f``
(paper Eq. 15). When three or more axes are coplanar (or two are parallel) the facet is a
zonogon spanned by all its in-plane wheels. The same argument then applies one dimension lower
to the residual inside that plane, and once more on a line: :class:`MinimaxLevel` is that
recursion. Every path of facet choices that ends in a determined set of wheels is stored as one
matrix, so a command costs a few dot products at any depth. The result is the exact minimax and,
among the minimax solutions, the one that also minimizes the largest of the remaining
(unsaturated) wheels: a lexicographic minimax, unique and continuous in y.
"""

from __future__ import annotations

from typing import Dict, Optional, Tuple

import numpy as np

from rw_allocator.geometry.linalg import (
    cross_accurate, orthonormal_basis, PLANE_TOL, SPAN_TOL)

__all__ = ['BLOCK', 'MinimaxLevel', 'PLANE_TOL', 'top_level']

#: Rows per block in batch evaluation (keeps the gathered matrices in cache).
BLOCK = 4096


class MinimaxLevel:
    """
    Minimax distribution of a vector over the wheels that span one subspace.

    Built once per wheel configuration (configure time); :meth:`solve` and :meth:`solve1`
    apply it (per tick).
    """

    def __init__(self, axes: np.ndarray, limits: np.ndarray, members: np.ndarray,
                 basis: np.ndarray):
        """
        Build the facet table of the zonotope of the wheels ``members`` in ``span(basis)``.

        Geometry and scale are kept apart: facet normals and in-plane tests use the unit axes
        only (scale-free, :data:`PLANE_TOL` on a sine), the limits only scale distances and
        fractions. A validated :class:`WheelArray` has no sine in the refused band around
        :data:`PLANE_TOL`, so every classification here is unambiguous.

        :param axes: unit spin axes of all n wheels of the array, shape (n, 3)
        :param limits: limits L_k of all n wheels, shape (n,) (the generators are L_k w_k)
        :param members: indices of the wheels of this subproblem
        :param basis: orthonormal basis (r, 3) of the subspace they span, 1 <= r <= 3
        """
        axes = np.asarray(axes, dtype=float)
        limits = np.asarray(limits, dtype=float)
        g_all = axes * limits[:, None]
        self.n_total = g_all.shape[0]
        self.members = np.array(members, dtype=int)
        self.basis = np.array(basis, dtype=float)
        self.dim = self.basis.shape[0]
        g = g_all[self.members]
        g_hat = axes[self.members]
        lim = limits[self.members]
        normals, in_plane = self._facets(g_hat)
        a_hat = normals @ g_hat.T                              # (F, s) sines, scale-free
        sign_m = np.where(in_plane, 0.0, np.sign(a_hat))
        d = np.sum(np.abs(a_hat) * lim * ~in_plane, axis=1)
        n_f = normals.shape[0]
        self.normals = normals                                 # (F, 3) unit
        self.distances = d                                     # (F,) physical
        self.w = normals / d[:, None]                          # (F, 3)
        self.v = sign_m @ g                                    # (F, 3) Eq. 8 with limits
        self.signs = np.zeros((n_f, self.n_total))             # saturation sign per wheel
        self.signs[:, self.members] = sign_m
        self.free = [tuple(int(k) for k in self.members[in_plane[f]]) for f in range(n_f)]
        self.leaf = np.array([len(p) == self.dim - 1 for p in self.free], dtype=bool)
        self.residual = np.eye(3)[None, :, :] - self.v[:, :, None] * self.w[:, None, :]
        # x = matrices[f] @ y: the saturated wheels (Eq. 14) plus, for leaves, the free ones
        self.matrices = self.signs[:, :, None] * self.w[:, None, :]
        self.children: Dict[int, MinimaxLevel] = {}
        leaves = [f for f in range(n_f) if self.leaf[f] and self.free[f]]
        if leaves:
            # all leaves of one level have dim - 1 free wheels: one stacked pseudo-inverse
            # (unit axes, then divided by the limits: the same at any scale)
            free = np.array([self.free[f] for f in leaves])           # (K, p)
            gp = np.transpose(axes[free], (0, 2, 1))                  # (K, 3, p)
            sol = np.linalg.pinv(gp) @ self.residual[leaves]          # (K, p, 3)
            self.matrices[np.array(leaves)[:, None], free] = sol / limits[free][:, :, None]
        for f in range(n_f):
            if not self.leaf[f]:
                free = list(self.free[f])
                sub = orthonormal_basis(axes[free])
                self.children[f] = MinimaxLevel(axes, limits, np.array(free), sub)
        self.all_leaves = bool(np.all(self.leaf))
        bits = max(1, int(np.ceil(np.log2(max(n_f, 2)))))
        self._low = np.int64((1 << bits) - 1)
        # clears the sign bit (|w_f . y|) and the low bits that will hold the facet index
        self._keep = np.int64(0x7FFFFFFFFFFFFFFF & ~((1 << bits) - 1))
        self._tag = np.arange(n_f, dtype=np.int64)[:, None]
        #: both facets of each parallel pair, so that one argmax without abs selects the facet
        #: of a single command: row f is facet f on the +normal side, row f + F the -normal one
        self.w2 = np.vstack([self.w, -self.w])
        for arr in (self.members, self.basis, self.normals, self.distances, self.w, self.v,
                    self.signs, self.residual, self.matrices, self.w2):
            arr.setflags(write=False)

    # ------------------------------------------------------------------ construction
    def _facets(self, g_hat: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """
        Facet normals in the subspace and the wheels in each facet plane.

        A candidate normal is perpendicular to dim - 1 non-parallel unit axes; two candidates
        are the same facet iff the same wheels lie in their planes (a combinatorial merge, free
        of a second angle tolerance). Each facet keeps the candidate of its best-conditioned
        pair (the largest cross product), whose direction is the most accurate.

        :param g_hat: unit axes of the members, (s, 3)
        :return: (unit normals (F, 3) with a canonical sign, in-plane mask (F, s))
        """
        if self.dim == 1:
            c = self.basis[:1].copy()
            norm = np.ones(1)
        else:
            if self.dim == 2:
                plane_normal = np.cross(self.basis[0], self.basis[1])
                c = np.cross(plane_normal[None, :], g_hat)
            else:
                s = g_hat.shape[0]
                i, j = np.triu_indices(s, 1)
                # accurate to eps relative even for close axes: the normal must not lean out
                # of the pair's plane (it would leak into W x and move with an ulp of an axis)
                c = cross_accurate(g_hat[i], g_hat[j])
            norm = np.linalg.norm(c, axis=1)
            keep = norm > PLANE_TOL
            c, norm = c[keep] / norm[keep, None], norm[keep]
        in_plane = np.abs(c @ g_hat.T) < PLANE_TOL
        # group by in-plane set; within a group the best-conditioned candidate first
        order = np.argsort(-norm, kind='stable')
        _, first = np.unique(in_plane[order], axis=0, return_index=True)
        pick = np.sort(order[first])
        m = c[pick]
        # canonical sign: first clearly non-zero component positive
        lead = np.argmax(np.abs(m) > 1e-6, axis=1)
        flip = np.sign(m[np.arange(m.shape[0]), lead])
        return m * flip[:, None], in_plane[pick]

    # ------------------------------------------------------------------ application
    def solve1(self, y: np.ndarray) -> Tuple[np.ndarray, int, float]:
        """
        Minimax fractions for one vector in the subspace.

        :param y: shape (3,), in span(basis)
        :return: (x shape (n_total,) with |x_k| <= t, active facet index, signed w_f . y)
        """
        proj = self.w2.dot(y)
        f2 = int(proj.argmax())
        n_f = self.w.shape[0]
        if f2 < n_f:
            f, ts = f2, float(proj[f2])
        else:
            f, ts = f2 - n_f, -float(proj[f2])
        if self.leaf[f]:
            return self.matrices[f].dot(y), f, ts
        x, _, _ = self.children[f].solve1(self.residual[f].dot(y))
        return x + ts * self.signs[f], f, ts

    def solve(self, y: np.ndarray, signed: bool = True
              ) -> Tuple[np.ndarray, np.ndarray, Optional[np.ndarray]]:
        """
        Minimax fractions for a batch of vectors in the subspace.

        :param y: shape (N, 3)
        :param signed: also return ``w_f . y`` (needed for utilization and saturation)
        :return: (x (N, n_total), active facet index (N,), signed w_f . y (N,) or None)
        """
        n_rows = y.shape[0]
        x = np.empty((n_rows, self.n_total))
        facet = np.empty(n_rows, dtype=np.intp)
        ts = np.empty(n_rows) if (signed or not self.all_leaves) else None
        for lo in range(0, n_rows, BLOCK):
            hi = min(lo + BLOCK, n_rows)
            yb = y[lo:hi]
            f = self.select(yb)
            facet[lo:hi] = f
            np.einsum('nkj,nj->nk', np.take(self.matrices, f, axis=0), yb, out=x[lo:hi])
            if ts is not None:
                ts[lo:hi] = np.einsum('bj,bj->b', np.take(self.w, f, axis=0), yb)
            if not self.all_leaves:
                self._recurse(yb, f, ts[lo:hi], x[lo:hi])
        return x, facet, ts

    def select(self, y: np.ndarray, scratch: Optional[np.ndarray] = None) -> np.ndarray:
        """
        Active facet pair of a batch: ``argmax_f |w_f . y|``.

        One matrix product and one vectorized reduction: the facet index is packed into the
        low mantissa bits of the non-negative projections, whose int64 view orders like the
        floats, so a plain column maximum yields the arg-maximum. The packing perturbs a
        projection by at most 2^(bits - 52) relative; that only decides between facets tied
        to that precision, which give the same minimax distribution.

        :param y: shape (B, 3)
        :param scratch: float64 (F, B) C-contiguous work array for the projections, reused by
            a caller that selects block after block (default: a new one)
        :return: (B,) facet index in 0 .. F - 1
        """
        if scratch is None:
            proj = self.w.dot(y.T)                             # (F, B)
        else:
            proj = np.dot(self.w, y.T, out=scratch)
        tagged = proj.view(np.int64)
        tagged &= self._keep                                   # abs, low bits cleared
        tagged |= self._tag
        return tagged.max(axis=0) & self._low

    def _recurse(self, y, f, ts, x):
        """Solve the rows whose facet is a zonogon inside that facet's plane."""
        for fi, child in self.children.items():
            rows = np.nonzero(f == fi)[0]
            if rows.size == 0:
                continue
            xc, _, _ = child.solve(y[rows] @ self.residual[fi].T)
            x[rows] = xc + ts[rows, None] * self.signs[fi][None, :]


def top_level(axes: np.ndarray, limits: np.ndarray,
              basis: Optional[np.ndarray] = None) -> Optional[MinimaxLevel]:
    """
    Build the top minimax level of an array (any rank from 1 to 3).

    :param axes: unit spin axes, shape (n, 3)
    :param limits: limits L_k, shape (n,)
    :param basis: orthonormal basis of the span of the axes, shape (r, 3), if the caller has
        it (default: computed here, from the unit axes at SPAN_TOL)
    :return: the level, spanning the column space of W (None if the axes span nothing)
    """
    axes = np.asarray(axes, dtype=float)
    if basis is None:
        basis = orthonormal_basis(axes, SPAN_TOL)
    if basis.shape[0] == 0:
        return None
    if basis.shape[0] == 3:
        basis = np.eye(3)
    return MinimaxLevel(axes, limits, np.arange(axes.shape[0]), basis)
