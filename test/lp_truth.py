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
The independent truth of the allocation tests: linear programs solved by scipy's HiGHS.

Nothing here calls rw_allocator: the minimax fraction and the capacity along a direction are
stated as LPs over the wheel values and solved by a general-purpose solver.
"""

from typing import Optional, Sequence, Tuple
import warnings

import numpy as np
from scipy.optimize import linprog, OptimizeWarning


def lp_minimax(wmat: np.ndarray, limits: np.ndarray, h: np.ndarray,
               cap: Optional[np.ndarray] = None,
               wheels: Optional[Sequence[int]] = None,
               small_matrix_value: Optional[float] = None,
               tolerance: Optional[float] = None) -> Tuple[float, np.ndarray]:
    """
    Solve min t s.t. W x = H, |x_k| <= t L_k (k in ``wheels``, default all).

    :param wmat: W, (3, n)
    :param limits: L, (n,)
    :param h: H, (3,), reachable
    :param cap: optional extra bound |x_k| <= cap_k on every wheel
    :param wheels: the wheels the minimax is taken over (default all)
    :param small_matrix_value: HiGHS drops matrix entries below this (its default 1e-9 loses
        the small components of nearly defective axes; HiGHS accepts down to 1e-12)
    :param tolerance: HiGHS primal and dual feasibility tolerance (default: HiGHS's 1e-7)
    :return: (t, x)
    """
    n = wmat.shape[1]
    rows = np.arange(n) if wheels is None else np.asarray(wheels)
    cost = np.zeros(n + 1)
    cost[-1] = 1.0
    eye = np.eye(n)[rows]
    lim = np.asarray(limits, dtype=float)[rows, None]
    a_ub = np.block([[eye, -lim], [-eye, -lim]])
    bounds = [(None, None) if cap is None else (-cap[k], cap[k]) for k in range(n)]
    options = {}
    if small_matrix_value is not None:
        options['small_matrix_value'] = small_matrix_value
    if tolerance is not None:
        options['primal_feasibility_tolerance'] = tolerance
        options['dual_feasibility_tolerance'] = tolerance
    with warnings.catch_warnings():
        # scipy passes the HiGHS option small_matrix_value through verbatim, with a warning
        warnings.filterwarnings('ignore', 'Unrecognized options', OptimizeWarning)
        res = linprog(cost, A_ub=a_ub, b_ub=np.zeros(2 * len(rows)),
                      A_eq=np.hstack([wmat, np.zeros((3, 1))]), b_eq=h,
                      bounds=bounds + [(0.0, None)], method='highs', options=options)
    assert res.status == 0, res.message
    return float(res.x[-1]), res.x[:n]


def lp_capacity(wmat: np.ndarray, limits: np.ndarray, direction: np.ndarray,
                bounds: Optional[Sequence[Tuple[float, float]]] = None) -> float:
    """
    Solve max s s.t. W x = s d, |x_k| <= L_k (or the given per-wheel bounds).

    :param wmat: W, (3, n)
    :param limits: L, (n,)
    :param direction: d, any non-zero length
    :param bounds: optional (lo_k, hi_k) per wheel instead of +-L_k
    :return: s, the largest magnitude reachable along d
    """
    n = wmat.shape[1]
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    cost = np.zeros(n + 1)
    cost[-1] = -1.0
    b = bounds if bounds is not None else [(-lim, lim) for lim in limits]
    res = linprog(cost, A_eq=np.hstack([wmat, -d[:, None]]), b_eq=np.zeros(3),
                  bounds=list(b) + [(0.0, None)], method='highs')
    assert res.status == 0, res.message
    return float(res.x[-1])
