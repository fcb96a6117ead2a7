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
Small exact solvers (numpy only): NNLS and least-distance programming.

Lawson and Hanson, *Solving Least Squares Problems* (1974), Ch. 23: the least-distance
problem ``min |x| s.t. G x >= h`` reduces to one non-negative least-squares problem. The sizes
here are a few null-space coordinates and a few dozen constraints, so an active-set method ends
in a handful of small solves.
"""

from __future__ import annotations

import math
from typing import Optional, Tuple

import numpy as np

#: Relative tolerance of :func:`least_distance`: a constraint holds when it is met to this
#: fraction of the largest right-hand side plus the solution's norm (rows of unit norm).
LDP_TOL = 1e-9


def nnls(A: np.ndarray, b: np.ndarray, max_iter: Optional[int] = None) -> np.ndarray:
    """
    Non-negative least squares ``min |A x - b| s.t. x >= 0`` (Lawson-Hanson active set).

    The tolerances are relative (to ``|A|_1 |b|`` for the dual, a variable leaves the passive
    set when it reaches zero), so that ``nnls(s A, t b) == nnls(A, b) t / s`` up to rounding.

    :param A: (m, n)
    :param b: (m,)
    :param max_iter: outer iterations at most (default 3 n)
    :return: x (n,)
    """
    m, n = A.shape
    max_iter = 3 * n if max_iter is None else max_iter
    x = np.zeros(n)
    passive = np.zeros(n, dtype=bool)
    tol = 10.0 * np.finfo(float).eps * np.linalg.norm(A, 1) * np.linalg.norm(b) * max(m, n)
    w = A.T @ (b - A @ x)
    for _ in range(max_iter):
        cand = np.where(passive, -np.inf, w)
        j = int(np.argmax(cand))
        if cand[j] <= tol:
            break
        passive[j] = True
        for _ in range(n + 1):
            z = np.zeros(n)
            cols = np.nonzero(passive)[0]
            z[cols] = np.linalg.lstsq(A[:, cols], b, rcond=None)[0]
            if np.all(z[cols] > 0.0):
                break
            neg = cols[z[cols] <= 0.0]
            gap = x[neg] - z[neg]
            step = gap > 0.0
            if step.any():
                # the variable that reaches zero first leaves the passive set, exactly
                ratio = x[neg][step] / gap[step]
                x = x + float(ratio.min()) * (z - x)
                x[neg[step][int(np.argmin(ratio))]] = 0.0
            passive &= x > 0.0
            x[~passive] = 0.0
        x = z
        w = A.T @ (b - A @ x)
    return x


def least_distance(G: np.ndarray, h: np.ndarray) -> Tuple[np.ndarray, bool]:
    """
    Least-distance programming: ``min |x| s.t. G x >= h``.

    Scale-free: each row is first scaled to unit norm (its right-hand side with it) and the
    right-hand sides by a power of two to at most 1, so that rows in different units (speeds,
    momenta) weigh alike and ``least_distance(G, s h) == s least_distance(G, h)`` for any
    s > 0. A solution is accepted when every constraint holds to :data:`LDP_TOL` relative to
    the largest right-hand side and the solution, never to an absolute floor.

    :param G: (q, m) constraint rows, finite
    :param h: (q,) right-hand sides, finite
    :return: (x (m,), feasible); x = 0 when every constraint already holds at the origin
    """
    q, m = G.shape
    if q == 0 or np.all(h <= 0.0):
        return np.zeros(m), True
    norm = np.linalg.norm(G, axis=1)
    if np.any(h[norm == 0.0] > 0.0):             # 0 >= h_i > 0: no x can help
        return np.zeros(m), False
    keep = norm > 0.0
    Gn = G[keep] / norm[keep, None]
    e = math.frexp(float(np.max(np.abs(h[keep] / norm[keep]))))[1]
    hn = np.ldexp(h[keep] / norm[keep], -e)       # largest |hn| in [0.5, 1)
    E = np.vstack([Gn.T, hn[None, :]])            # (m + 1, q)
    f = np.zeros(m + 1)
    f[m] = 1.0
    u = nnls(E, f)
    r = E @ u - f
    if abs(r[m]) <= LDP_TOL:                      # |r| = 0: the constraints are inconsistent
        return np.zeros(m), False
    y = -r[:m] / r[m]
    feasible = bool(np.all(Gn @ y >= hn - LDP_TOL * (1.0 + np.linalg.norm(y))))
    return np.ldexp(y, e), feasible
