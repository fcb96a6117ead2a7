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
The small exact solvers (allocation/qp.py) against scipy: nnls, and HiGHS for feasibility.

``nnls`` must reach scipy.optimize.nnls's residual (the optimum is unique in the residual);
``least_distance`` must say feasible exactly when an LP (HiGHS) finds a point of
``G x >= h``, and its solution must meet the optimality conditions of ``min |x|`` on its own:
``x = G_A^T lambda`` with ``lambda >= 0`` over the constraints it makes active (the multipliers
found by scipy's nnls), so that no feasible point is nearer the origin.
"""

import numpy as np
import pytest
from rw_allocator.allocation.qp import least_distance, nnls
from scipy.optimize import linprog, nnls as scipy_nnls

SEEDS = range(40)


def random_problem(rng, m, n, rank=None):
    """Return a (m, n) matrix (of a given rank if asked) and a right-hand side (m,)."""
    a = rng.normal(size=(m, n)) * 10.0 ** rng.uniform(-2.0, 2.0, size=n)
    if rank is not None:
        a = rng.normal(size=(m, rank)) @ rng.normal(size=(rank, n))
    return a, rng.normal(size=m) * 10.0 ** rng.uniform(-3.0, 3.0)


@pytest.mark.parametrize('seed', SEEDS)
@pytest.mark.parametrize('shape', [(6, 3), (4, 4), (3, 7), (12, 5)])   # tall, square, wide
def test_nnls_reaches_the_scipy_residual(seed, shape):
    rng = np.random.default_rng(seed)
    a, b = random_problem(rng, *shape, rank=2 if seed % 5 == 4 else None)
    x = nnls(a, b)
    x_ref, r_ref = scipy_nnls(a, b)
    assert np.all(x >= 0.0)
    r = np.linalg.norm(a @ x - b)
    scale = np.linalg.norm(b) + np.linalg.norm(a, 2) * np.linalg.norm(x_ref)
    assert r <= r_ref + 1e-10 * scale, (r, r_ref)
    # and it is optimal on its own: the gradient vanishes on x > 0, points outward elsewhere
    g = a.T @ (a @ x - b)
    tol = 1e-9 * np.linalg.norm(a, 2) * scale
    assert np.all(np.abs(g[x > 0.0]) <= tol) and np.all(g[x == 0.0] >= -tol)


@pytest.mark.parametrize('seed', SEEDS)
def test_nnls_is_scale_free(seed):
    rng = np.random.default_rng(seed)
    a, b = random_problem(rng, 6, 4)
    x = nnls(a, b)
    np.testing.assert_allclose(nnls(1e-30 * a, 1e20 * b), x * 1e50, rtol=1e-9,
                               atol=1e-9 * np.abs(x).max() * 1e50)


def lp_feasible(g, h):
    """Tell whether some x has ``G x >= h`` (HiGHS, free variables)."""
    res = linprog(np.zeros(g.shape[1]), A_ub=-g, b_ub=-h, bounds=[(None, None)] * g.shape[1],
                  method='highs')
    assert res.status in (0, 2), res.message
    return res.status == 0


def ldp_problem(rng, q, m, feasible):
    """Return constraint rows G (q, m) and h (q,): consistent (a known point) or not."""
    g = rng.normal(size=(q, m)) * 10.0 ** rng.uniform(-3.0, 3.0, size=(q, 1))
    if feasible:
        x0 = rng.normal(size=m) * 10.0 ** rng.uniform(-2.0, 2.0)
        return g, g @ x0 - np.abs(rng.normal(size=q)) * (rng.random(q) < 0.5)
    # a row and its negation, both asking more than zero: G x >= h has no solution
    g[1] = -g[0] * rng.uniform(0.5, 2.0)
    h = rng.normal(size=q)
    h[:2] = np.abs(h[:2]) + 0.1
    return g, h


@pytest.mark.parametrize('seed', SEEDS)
@pytest.mark.parametrize('q, m', [(3, 2), (8, 3), (20, 5), (40, 4)])
def test_least_distance_against_the_lp_and_its_optimality(seed, q, m):
    rng = np.random.default_rng(1000 + seed)
    want = seed % 4 != 3                                 # a quarter infeasible by build
    g, h = ldp_problem(rng, q, m, want)
    x, ok = least_distance(g, h)
    assert ok == lp_feasible(g, h) == want
    if not ok:
        return
    norm = np.linalg.norm(g, axis=1)
    size = np.abs(h / norm).max() + np.linalg.norm(x)
    slack = (g @ x - h) / norm                            # distances, rows of unit norm
    assert np.all(slack >= -1e-9 * size)
    # KKT of min |x|^2 / 2 s.t. G x >= h: x = sum over active rows of lambda_i g_i, lambda >= 0
    active = slack <= 1e-7 * size
    if not active.any():
        assert np.linalg.norm(x) <= 1e-12 * size          # the origin is feasible
        return
    gn = g[active] / norm[active, None]
    lam, resid = scipy_nnls(gn.T, x)
    assert resid <= 1e-7 * max(np.linalg.norm(x), 1e-300), (resid, np.linalg.norm(x))


@pytest.mark.parametrize('seed', SEEDS[:10])
def test_least_distance_is_scale_free(seed):
    rng = np.random.default_rng(2000 + seed)
    g, h = ldp_problem(rng, 10, 3, True)
    x, ok = least_distance(g, h)
    for s in (1e-30, 1e30):
        xs, oks = least_distance(g, s * h)
        assert oks == ok
        np.testing.assert_allclose(xs, s * x, rtol=1e-9, atol=1e-9 * s * np.abs(x).max())


def test_least_distance_edge_cases():
    # no constraint, or every one met at the origin: the origin
    assert least_distance(np.zeros((0, 2)), np.zeros(0))[1]
    x, ok = least_distance(np.eye(2), np.array([-1.0, -2.0]))
    assert ok and not x.any()
    # a zero row asking more than zero: infeasible
    assert not least_distance(np.array([[0.0, 0.0], [1.0, 0.0]]), np.array([1.0, 0.0]))[1]
    # one constraint: the foot of the perpendicular, x = h g / |g|^2
    g = np.array([[3.0, 4.0]])
    x, ok = least_distance(g, np.array([10.0]))
    assert ok
    np.testing.assert_allclose(x, [1.2, 1.6], rtol=1e-12)
