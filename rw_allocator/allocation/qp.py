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

from typing import Optional, Tuple

import numpy as np


def nnls(A: np.ndarray, b: np.ndarray, max_iter: Optional[int] = None) -> np.ndarray:
    """
    Non-negative least squares ``min |A x - b| s.t. x >= 0`` (Lawson-Hanson active set).

    :param A: (m, n)
    :param b: (m,)
    :param max_iter: outer iterations at most (default 3 n)
    :return: x (n,)
    """
    m, n = A.shape
    max_iter = 3 * n if max_iter is None else max_iter
    x = np.zeros(n)
    passive = np.zeros(n, dtype=bool)
    tol = 10.0 * np.finfo(float).eps * max(1.0, np.linalg.norm(A, 1)) * max(m, n)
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
            alpha = float(np.min(x[neg][gap > 0] / gap[gap > 0])) if np.any(gap > 0) else 0.0
            x = x + alpha * (z - x)
            passive &= ~(x <= tol)
            x[~passive] = 0.0
        x = z
        w = A.T @ (b - A @ x)
    return x


def least_distance(G: np.ndarray, h: np.ndarray) -> Tuple[np.ndarray, bool]:
    """
    Least-distance programming: ``min |x| s.t. G x >= h``.

    :param G: (q, m) constraint rows
    :param h: (q,) right-hand sides
    :return: (x (m,), feasible); x = 0 when every constraint already holds at the origin
    """
    q, m = G.shape
    if q == 0 or np.all(h <= 0.0):
        return np.zeros(m), True
    E = np.vstack([G.T, h[None, :]])                          # (m + 1, q)
    f = np.zeros(m + 1)
    f[m] = 1.0
    u = nnls(E, f)
    r = E @ u - f
    if abs(r[m]) < 1e-12:
        return np.zeros(m), False
    x = -r[:m] / r[m]
    feasible = bool(np.all(G @ x >= h - 1e-9 * np.maximum(1.0, np.abs(h))))
    return x, feasible
