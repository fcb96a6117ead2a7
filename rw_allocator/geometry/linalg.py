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
The linear algebra of spin axes, one copy: rank, bases, complements, null spaces, broadcasting.

Every layer that needs the rank of some axes, an orthonormal basis of their span, the body
directions they cannot act along or a per-wheel limit broadcast to n values calls these, so
that the tolerances agree everywhere.
"""

from __future__ import annotations

import math
from typing import List

import numpy as np

#: Relative tolerance below which a singular value counts as zero (rank tests).
RANK_TOL = 1e-9


def rank(vectors: np.ndarray, tol: float = RANK_TOL) -> int:
    """
    Return the rank of some vectors (rows), with the package's tolerance.

    :param vectors: shape (k, 3)
    :param tol: singular values below tol * max(1, largest) count as zero
    :return: 0 .. 3
    """
    v = np.asarray(vectors, dtype=float)
    if v.shape[0] == 0:
        return 0
    sv = np.linalg.svd(v, compute_uv=False)
    return int(np.sum(sv > tol * max(1.0, sv[0])))


def orthonormal_basis(vectors: np.ndarray, tol: float = RANK_TOL) -> np.ndarray:
    """
    Return an orthonormal basis of the span of some vectors.

    :param vectors: shape (k, 3)
    :param tol: relative singular-value threshold (as :func:`rank`)
    :return: shape (r, 3), r = rank
    """
    v = np.asarray(vectors, dtype=float)
    if v.shape[0] == 0:
        return np.zeros((0, 3))
    _, s, vt = np.linalg.svd(v)
    r = int(np.sum(s > tol * max(1.0, s[0])))
    return vt[:r].copy()


def complement(basis: np.ndarray) -> np.ndarray:
    """
    Return an orthonormal basis of the orthogonal complement of span(basis) in R^3.

    :param basis: orthonormal rows, shape (r, 3)
    :return: shape (3 - r, 3)
    """
    if basis.shape[0] == 3:
        return np.zeros((0, 3))
    if basis.shape[0] == 0:
        return np.eye(3)
    _, _, vt = np.linalg.svd(basis, full_matrices=True)
    return vt[basis.shape[0]:].copy()


def lost_axes(axes: np.ndarray) -> np.ndarray:
    """
    Return the unit body directions some spin axes cannot act along.

    :param axes: shape (k, 3)
    :return: orthonormal rows, shape (3 - rank, 3) (empty when the axes span 3-D)
    """
    return complement(orthonormal_basis(axes))


def null_space(W: np.ndarray) -> np.ndarray:  # noqa: N803  (the paper's name)
    """
    Return an orthonormal basis of null(W).

    :param W: distribution matrix, shape (3, n)
    :return: columns N, shape (n, n - rank), with W @ N = 0 and N.T @ N = I
    """
    r = rank(W.T)
    _, _, vt = np.linalg.svd(W)
    ns = vt[r:].T.copy()
    ns.setflags(write=False)
    return ns


def pseudo_inverse(W: np.ndarray) -> np.ndarray:  # noqa: N803
    """
    Return the Moore-Penrose pseudo-inverse W+ (paper Eq. 22).

    :param W: distribution matrix, shape (3, n)
    :return: shape (n, 3), with W @ W+ = I on the spanned subspace
    """
    p = np.linalg.pinv(W, rcond=RANK_TOL)
    p.setflags(write=False)
    return p


def per_wheel(value, n: int, field: str, unit: str, reasons: List[str],
              allow_zero: bool = False) -> np.ndarray:
    """
    Broadcast a scalar or per-wheel value to shape (n,) and collect what is wrong with it.

    :param value: a number or n numbers
    :param n: number of wheels
    :param field: name for messages
    :param unit: unit for messages
    :param reasons: list the reasons are appended to
    :param allow_zero: accept 0 (>= 0) rather than only > 0
    :return: shape (n,) (NaN where the value could not be read)
    """
    raw = np.asarray(value)
    if raw.dtype == bool or raw.dtype.kind not in 'iuf':
        reasons.append(f'{field} must be numbers [{unit}], got {value!r}')
        return np.full(n, np.nan)
    arr = raw.astype(float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.size != n:
        reasons.append(f'{field} must have 1 or {n} values (one per wheel), got {arr.size}')
        return np.full(n, np.nan)
    bound = '>= 0' if allow_zero else '> 0'
    bad = [k for k in range(n) if not (math.isfinite(arr[k])
                                       and (arr[k] >= 0.0 if allow_zero else arr[k] > 0.0))]
    if bad:
        reasons.append(
            f'{field} must be finite and {bound} [{unit}], wheel(s) {bad} have '
            f'{[float(arr[k]) for k in bad]}')
    return arr
