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


#: HiGHS primal and dual feasibility tolerance of the bounded-allocation LPs (its smallest).
BOUNDED_LP_TOL = 1e-10


def _highs(cost: np.ndarray, a_eq: np.ndarray, b_eq: np.ndarray,
           bounds: Sequence[Tuple[Optional[float], Optional[float]]],
           a_ub: Optional[np.ndarray] = None, b_ub: Optional[np.ndarray] = None):
    """
    Solve one LP with HiGHS at :data:`BOUNDED_LP_TOL`; return scipy's result.

    Where HiGHS gives up at that tolerance (status 4, numerical difficulties) the LP is solved
    again at HiGHS's defaults (1e-7), as ``check_lp`` of the allocation properties does.
    """
    options = {'primal_feasibility_tolerance': BOUNDED_LP_TOL,
               'dual_feasibility_tolerance': BOUNDED_LP_TOL}
    res = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=list(bounds),
                  method='highs', options=options)
    if res.status == 4:
        res = linprog(cost, A_ub=a_ub, b_ub=b_ub, A_eq=a_eq, b_eq=b_eq, bounds=list(bounds),
                      method='highs')
    return res


def reachable_command(amat: np.ndarray, c: np.ndarray,
                      scale: Optional[float] = None) -> np.ndarray:
    """
    Return the orthogonal projection of c onto the range of A (numpy SVD, not rw_allocator).

    :param amat: A, (m, n): the (control-projected) distribution matrix
    :param c: the command, (m,)
    :param scale: directions with a singular value below 1e-12 of this are not reached
        (default: A's largest singular value; pass W's when A = Q W projects it)
    :return: y, (m,): the part of c that some u reaches
    """
    basis, sing, _ = np.linalg.svd(amat, full_matrices=False)
    ref = float(sing.max(initial=0.0)) if scale is None else float(scale)
    keep = basis[:, sing > 1e-12 * max(ref, 1e-300)]
    return keep @ (keep.T @ np.asarray(c, dtype=float))


def lp_bounded_scale(amat: np.ndarray, y: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                     s_max: Optional[float] = 1.0) -> Tuple[float, np.ndarray]:
    """
    Solve stage 1: max s s.t. A u = s y, lo <= u <= hi, 0 <= s <= s_max.

    :param amat: A, (m, n)
    :param y: the reachable command, (m,), non-zero
    :param lo: lower wheel bounds, (n,), lo <= 0
    :param hi: upper wheel bounds, (n,), hi >= 0
    :param s_max: upper bound of s (None: unbounded, the capacity ratio along y)
    :return: (s*, u)
    """
    n = amat.shape[1]
    cost = np.zeros(n + 1)
    cost[-1] = -1.0
    # along the unit direction (HiGHS drops matrix entries below 1e-9): s' = s |y|
    size = float(np.linalg.norm(y))
    bounds = list(zip(np.asarray(lo, float), np.asarray(hi, float))) + [
        (0.0, None if s_max is None else s_max * size)]
    res = _highs(cost, np.hstack([amat, -np.asarray(y, float)[:, None] / size]),
                 np.zeros(amat.shape[0]), bounds)
    assert res.status == 0, res.message
    return float(res.x[-1]) / size, res.x[:n]


def lp_bounded_minimax(amat: np.ndarray, y: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                       tau: np.ndarray, s: float) -> Tuple[float, np.ndarray]:
    """
    Solve stage 2: min t s.t. A u = s y, lo <= u <= hi, -t tau <= u <= t tau.

    If HiGHS finds ``s`` (stage 1's optimum, rounded) infeasible by a hair, ``s`` is shrunk by
    1e-12 relative steps (at most three): the optimum moves by as little.

    :param amat: A, (m, n)
    :param y: the reachable command, (m,)
    :param lo: lower wheel bounds, (n,)
    :param hi: upper wheel bounds, (n,)
    :param tau: the wheels' torque limits of the minimax fraction, (n,) > 0
    :param s: the scale of the command (stage 1's s*)
    :return: (t*, u)
    """
    n = amat.shape[1]
    cost = np.zeros(n + 1)
    cost[-1] = 1.0
    eye = np.eye(n)
    col = -np.asarray(tau, float)[:, None]
    a_ub = np.block([[eye, col], [-eye, col]])
    bounds = list(zip(np.asarray(lo, float), np.asarray(hi, float))) + [(0.0, None)]
    a_eq = np.hstack([amat, np.zeros((amat.shape[0], 1))])
    for shrink in range(4):
        target = s * (1.0 - 1e-12) ** shrink * np.asarray(y, float)
        res = _highs(cost, a_eq, target, bounds, a_ub, np.zeros(2 * n))
        if res.status != 2:
            break
    assert res.status == 0, res.message
    return float(res.x[-1]), res.x[:n]


def lp_bounded(amat: np.ndarray, y: np.ndarray, lo: np.ndarray, hi: np.ndarray,
               tau: np.ndarray) -> Tuple[float, float, np.ndarray]:
    """
    Solve the two-stage bounded allocation: the largest s in [0, 1], then the minimax.

    :param amat: A, (m, n)
    :param y: the reachable command, (m,)
    :param lo: lower wheel bounds, (n,), lo <= 0
    :param hi: upper wheel bounds, (n,), hi >= 0
    :param tau: the wheels' torque limits, (n,) > 0
    :return: (s*, t*, u); for y = 0: (1, 0, 0)
    """
    if not np.any(y):
        return 1.0, 0.0, np.zeros(amat.shape[1])
    s, _ = lp_bounded_scale(amat, y, lo, hi)
    t, u = lp_bounded_minimax(amat, y, lo, hi, tau, s)
    return s, t, u


def control_basis(control_axes: Optional[np.ndarray]) -> np.ndarray:
    """
    Return orthonormal rows spanning the control axes (numpy QR); None: the body axes.

    :param control_axes: (m, 3) linearly independent rows in the body frame, or None
    :return: Q, (m, 3) with Q Q^T = I
    """
    if control_axes is None:
        return np.eye(3)
    return np.linalg.qr(np.asarray(control_axes, dtype=float).T)[0].T


def check_bounded(got, wmat: np.ndarray, c: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  tau: np.ndarray, control_axes: Optional[np.ndarray] = None,
                  gauge: Optional[float] = None, lp_rtol: float = 1e-9,
                  exact_rtol: float = 1e-12) -> dict:
    """
    Assert a bounded allocation against the two-stage LP on the controlled subspace.

    The command is ``Q c`` projected onto the range of ``Q W`` (Q: orthonormal rows of the
    control axes); the result must keep ``lo <= u <= hi`` exactly, have s and t* equal to
    the LP's (``lp_rtol``), deliver ``Q W u = s y`` (``exact_rtol`` of ``s |y|``, or of
    ``|Q W| |u|`` where the wheels cancel, plus ``1e-14 |c|`` of rounding in projecting c onto
    the controlled subspace), report
    ``s = min(1, 1 / lambda)``, ``lambda`` equal to ``gauge`` when given (inf: a direction the
    box cannot act in at all) and, when scaled back, limiting wheels at a bound.

    :param got: the allocation (fields u, scale, utilization, peak_fraction, limiting,
        command), as ``BoundedAllocator.solve`` returns it
    :param wmat: W, (3, n)
    :param c: the command given to the allocator (3,) [N m]
    :param lo: lower wheel bounds (n,) [N m]
    :param hi: upper wheel bounds (n,) [N m]
    :param tau: torque limits of the minimax fraction (n,) [N m]
    :param control_axes: (m, 3) rows, or None for the body axes
    :param gauge: the command's gauge in the current envelope by construction, or None
    :param lp_rtol: relative agreement of s, t* and the gauge with the truth
    :param exact_rtol: ``Q W u = s y`` to this fraction of ``max(s |y|, |Q W| |u|)`` (and
        1e-14 |c|)
    :return: the relative differences found, by name
    """
    q = control_basis(control_axes)
    amat = q @ wmat
    y = reachable_command(amat, q @ np.asarray(c, dtype=float), np.linalg.norm(wmat, 2))
    s_lp, t_lp, _ = lp_bounded(amat, y, lo, hi, tau)
    u = np.asarray(got.u)
    assert np.all(u >= lo) and np.all(u <= hi), (u - lo, hi - u)
    s, t, lam = float(got.scale), float(got.peak_fraction), float(got.utilization)
    assert abs(s - s_lp) <= lp_rtol * s_lp + 1e-14, (c, s, s_lp)
    assert abs(t - t_lp) <= lp_rtol * t_lp + 1e-14, (c, t, t_lp)
    peak = float(np.max(np.abs(u) / tau))
    assert abs(t - peak) <= 1e-12 * peak, (t, peak)
    size = float(np.linalg.norm(c))
    assert np.linalg.norm(np.asarray(got.command) - q.T @ y) <= 1e-13 * size, (got.command, y)
    # relative to s |y|, or to |Q W| |u| where the wheels cancel (an ill-conditioned Q W),
    # plus the rounding of projecting c (its uncontrolled part may be far larger than y)
    ref = s * np.linalg.norm(y) if s > 0.0 else np.linalg.norm(y)
    miss = float(np.linalg.norm(amat @ u - s * y))
    exact = miss / ref if ref > 0.0 else 0.0
    terms = np.linalg.norm(amat, 2) * np.linalg.norm(u)
    assert miss <= exact_rtol * max(ref, terms) + 1e-14 * size, (c, exact)
    assert abs(s - (min(1.0, 1.0 / lam) if lam > 0.0 else 1.0)) <= 1e-12 * s + 1e-300, (s, lam)
    assert (lam <= 1.0) == (s == 1.0), (s, lam)
    found = {'scale_rel': abs(s - s_lp) / s_lp if s_lp else s,
             'peak_fraction_rel': abs(t - t_lp) / t_lp if t_lp else t,
             'exact_rel': exact}
    if gauge is not None and np.isfinite(gauge):
        assert abs(lam - gauge) <= lp_rtol * gauge, (c, lam, gauge)
        found['gauge_rel'] = abs(lam - gauge) / gauge
    elif gauge is not None:
        assert s == 0.0 and lam > 1e12, (c, s, lam)
    if s < 1.0:
        assert len(got.limiting) > 0, c
        for k in got.limiting:
            gap = min(abs(u[k] - lo[k]), abs(u[k] - hi[k]))
            assert gap <= 1e-9 * tau[k], (k, u[k], lo[k], hi[k])
    return found


def capacity_commands(wmat: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                      directions: np.ndarray, factors: Sequence[float],
                      control_axes: Optional[np.ndarray] = None
                      ) -> list[tuple[np.ndarray, float]]:
    """
    Return commands at given multiples of the current envelope's capacity, with their gauge.

    Along each direction d the capacity ``max s s.t. Q W u = s y_d`` (no cap on s) is an LP;
    the command ``f * cap * d`` then has the gauge f. A direction the box cannot act in
    (capacity 0) gives the one command ``d * mean(|lo| + hi) / 2`` with gauge inf; one whose
    reachable part is below 1e-6 of it gives none.

    :param wmat: W, (3, n)
    :param lo: lower wheel bounds (n,) [N m]
    :param hi: upper wheel bounds (n,) [N m]
    :param directions: (k, 3) body directions (any non-zero length)
    :param factors: the multiples f of the capacity
    :param control_axes: (m, 3) rows, or None for the body axes
    :return: (command (3,), gauge) pairs
    """
    q = control_basis(control_axes)
    amat = q @ wmat
    width = float(np.mean(hi - lo)) / 2.0
    out = []
    for d in np.asarray(directions, dtype=float):
        d = d / np.linalg.norm(d)
        y = reachable_command(amat, q @ d, np.linalg.norm(wmat, 2))
        if np.linalg.norm(y) <= 1e-6 * np.linalg.norm(d):
            continue            # (nearly) nothing of d is reachable: not a test of the box
        cap, _ = lp_bounded_scale(amat, y, lo, hi, s_max=None)
        if cap * np.linalg.norm(y) <= 1e-9 * width * amat.shape[1]:
            out.append((d * width, np.inf))
            continue
        out.extend((d * cap * f, float(f)) for f in factors)
    return out
