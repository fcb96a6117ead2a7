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

# ---------------------------------------------------------------- numerical limits
# One place for every bound of the package (see docs/algorithm.md, "Numerical limits").
# Geometry and scale are separate: every geometric test (parallel axes, a wheel in a facet
# plane, the rank) uses the unit axes only, as a sine or a singular value relative to the
# largest one; the limits only scale.

#: Below this, unit axes are parallel (the sine of their angle), a wheel lies in the plane of
#: two others (the triple product w_k . (w_i x w_j), whose rounding error does not grow as
#: the pair closes) or an array is rank deficient (relative singular value): equal up to the
#: rounding of their input, handled as an exact defect. It is this small because treating
#: a near-defect as exact moves the optimum by about this much times the limit ratio.
DEFECT_SINE = 1e-14

#: Smallest sine the package resolves (about 0.2 arcsec, far below any mount accuracy): an
#: angle between two axes, a wheel out of the plane of two others (the sine of its angle to
#: that plane) or a relative singular value between the defect and this is ambiguous and
#: refused by :class:`WheelArray`.
RESOLUTION_SINE = 1e-6

#: Where the algorithm splits "in a plane" / "parallel" from "not" on a sine: inside the
#: refused band, above the in-plane sine of an exact defect (DEFECT_SINE over the smallest
#: resolved pair sine, 1e-8), so that every test classifies a validated array the same way.
PLANE_TOL = 1e-7

#: Relative singular value below which a direction is not spanned, for the spans of facet
#: planes and lines inside the minimax recursion (exact defects are far below it).
RANK_TOL = 1e-8

#: Smallest relative singular value of the unit axes that counts toward the span of an array
#: (its rank, reachable subspace and lost axes): a body direction along which the array has
#: less than this fraction of its best conditioning is lost (measured: W h = H to 1e-9
#: needs about 2e-5; a rank-3 array below it is refused, see :func:`rank_band`).
SPAN_TOL = 1e-4

#: Smallest and largest limit (h_max [N m s], tau_max [N m]) a wheel array accepts.
LIMIT_MIN = 1e-100
LIMIT_MAX = 1e100

#: Largest ratio of the largest to the smallest limit of one kind within an array.
LIMIT_RATIO_MAX = 1e6


def rank(vectors: np.ndarray, tol: float = RANK_TOL) -> int:
    """
    Return the rank of some vectors (rows), with the package's relative tolerance.

    :param vectors: shape (k, 3)
    :param tol: singular values below tol * (largest singular value) count as zero
    :return: 0 .. 3
    """
    v = np.asarray(vectors, dtype=float)
    if v.shape[0] == 0:
        return 0
    sv = np.linalg.svd(v, compute_uv=False)
    return int(np.sum(sv > tol * sv[0])) if sv[0] > 0.0 else 0


def orthonormal_basis(vectors: np.ndarray, tol: float = RANK_TOL) -> np.ndarray:
    """
    Return an orthonormal basis of the span of some vectors.

    :param vectors: shape (k, 3); pass unit axes (not limit-scaled generators) so that the
        rank depends on the geometry only
    :param tol: relative singular-value threshold (as :func:`rank`)
    :return: shape (r, 3), r = rank
    """
    v = np.asarray(vectors, dtype=float)
    if v.shape[0] == 0:
        return np.zeros((0, 3))
    _, s, vt = np.linalg.svd(v)
    r = int(np.sum(s > tol * s[0])) if s[0] > 0.0 else 0
    return vt[:r].copy()


def unresolved_geometry(axes: np.ndarray) -> List[str]:
    """
    Find the pairs and planes of unit axes the package cannot resolve (the refused band).

    Two axes whose sine is below :data:`DEFECT_SINE` are parallel (a defect the allocation
    handles exactly); one in [DEFECT_SINE, RESOLUTION_SINE) is ambiguous. A wheel k lies in
    the plane of a resolved pair (i, j) when ``|w_k . (w_i x w_j)| < DEFECT_SINE`` and is
    clearly out of it when its sine ``|w_k . (w_i x w_j)| / |w_i x w_j|`` is at least
    RESOLUTION_SINE; in between it is ambiguous.

    :param axes: unit spin axes, shape (n, 3)
    :return: one reason per kind of ambiguity (empty when the geometry is resolved)
    """
    a = np.asarray(axes, dtype=float)
    n = a.shape[0]
    if n < 2:
        return []
    i, j = np.triu_indices(n, 1)
    c = np.cross(a[i], a[j])
    s = np.linalg.norm(c, axis=1)
    reasons = []
    band = (s >= DEFECT_SINE) & (s < RESOLUTION_SINE)
    if band.any():
        bad = [(int(p), int(q), float(x)) for p, q, x in zip(i[band], j[band], s[band])][:5]
        reasons.append(
            f'axes must be parallel (sine < {DEFECT_SINE:g}) or at least {RESOLUTION_SINE:g} '
            f'rad apart: wheel pair(s) (0-based) with their sine {bad}')
    ok = s >= RESOLUTION_SINE
    if ok.any() and n > 2:
        det = np.abs(c[ok] @ a.T)                               # (pairs, n) triple products
        det[np.arange(det.shape[0]), i[ok]] = 0.0
        det[np.arange(det.shape[0]), j[ok]] = 0.0
        t = det / s[ok, None]                                   # sine out of the pair's plane
        hit = np.argwhere((det >= DEFECT_SINE) & (t < RESOLUTION_SINE))
        if hit.size:
            bad = [(int(i[ok][p]), int(j[ok][p]), int(k), float(t[p, k]))
                   for p, k in hit[:5]]
            reasons.append(
                f'a wheel must lie in the plane of two others (triple product < '
                f'{DEFECT_SINE:g}) or at least {RESOLUTION_SINE:g} rad out of it: (pair, wheel, '
                f'sine) {bad}')
    return reasons


def rank_band(axes: np.ndarray) -> float:
    """
    Return the smallest relative singular value of unit axes if it lies in the refused band.

    :param axes: unit spin axes, shape (n, 3), n >= 3
    :return: sigma_3 / sigma_1 when in [DEFECT_SINE, SPAN_TOL), else 0.0
    """
    sv = np.linalg.svd(np.asarray(axes, dtype=float), compute_uv=False)
    if sv.size < 3 or not sv[0] > 0.0:
        return 0.0
    r = float(sv[2] / sv[0])
    return r if DEFECT_SINE <= r < SPAN_TOL else 0.0


def limit_range(arr: np.ndarray, field: str, unit: str, reasons: List[str]) -> None:
    """
    Check positive finite limits against the representable range and ratio.

    :param arr: per-wheel limits, shape (n,), already checked finite and > 0
    :param field: name for messages
    :param unit: unit for messages
    :param reasons: list the reasons are appended to
    """
    out = [k for k in range(arr.size) if not LIMIT_MIN <= arr[k] <= LIMIT_MAX]
    if out:
        reasons.append(f'{field} must be in [{LIMIT_MIN:g}, {LIMIT_MAX:g}] [{unit}], wheel(s) '
                       f'{out} have {[float(arr[k]) for k in out]}')
    elif arr.size and arr.max() > LIMIT_RATIO_MAX * arr.min():
        reasons.append(f'{field} must not differ by more than a factor {LIMIT_RATIO_MAX:g} '
                       f'between wheels, got {float(arr.min()):g} (wheel '
                       f'{int(arr.argmin())}) to {float(arr.max()):g} (wheel '
                       f'{int(arr.argmax())}) [{unit}]')


#: Veltkamp's splitting factor 2^27 + 1: splits a double into two 26-bit halves.
_SPLIT = 134217729.0


def _two_product(a: np.ndarray, b: np.ndarray):
    """
    Return the product a b and its rounding error exactly (Dekker), elementwise.

    :param a: factors of magnitude below 1e150 (no overflow in the splitting)
    :param b: factors, same shape
    :return: (fl(a b), e) with a b = fl(a b) + e exactly (barring underflow)
    """
    p = a * b
    ta = _SPLIT * a
    a_hi = ta - (ta - a)
    a_lo = a - a_hi
    tb = _SPLIT * b
    b_hi = tb - (tb - b)
    b_lo = b - b_hi
    return p, ((a_hi * b_hi - p) + a_hi * b_lo + a_lo * b_hi) + a_lo * b_lo


def cross_accurate(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """
    Return the cross product a x b accurate to a few ulps relative to its own length.

    ``np.cross`` of two unit vectors at a small angle s rounds each component to about eps
    absolute, so its direction is off by eps / s and the normal it gives leans out of the
    plane of a and b by that much; on a facet of two close axes that tilt moved the minimax
    result by 1e-9 relative (W h != H, a different result after an ulp of the axes). Each
    difference of products here is formed from the exact products (:func:`_two_product`),
    so the tilt stays at a few eps at any angle. Configure-time cost only.

    :param a: vectors, shape (..., 3), components of magnitude below 1e150 (unit axes)
    :param b: vectors, same shape (broadcast)
    :return: shape of the broadcast (..., 3)
    """
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    out = np.empty(a.shape)
    for k, (p, q) in enumerate(((1, 2), (2, 0), (0, 1))):
        x, ex = _two_product(a[..., p], b[..., q])
        y, ey = _two_product(a[..., q], b[..., p])
        out[..., k] = (x - y) + (ex - ey)
    return out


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

    :param axes: unit axes, shape (k, 3)
    :return: orthonormal rows, shape (3 - rank, 3) (empty when the axes span 3-D), the
        rank taken at :data:`SPAN_TOL`
    """
    return complement(orthonormal_basis(axes, SPAN_TOL))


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
