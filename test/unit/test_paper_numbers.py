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
Every number of Markley et al., Sec. IV, and the relations of Secs. II-III they rest on.

The truth here is the paper itself (closed forms, quoted values, vertex counts), the paper's
own equations re-evaluated in plain numpy (Eqs. 4-18), a brute-force convex hull of the 2^n
projected hypercube vertices and an LP (scipy HiGHS) -- never the code under test. Indices in
the code are 0-based; :func:`pairs` converts the paper's 1-based labels ('12' is wheels 1, 2).
All arrays have unit limits, so every length is in units of one wheel, as in the paper.

Where the printed text (a text copy of the paper) differs from what the mathematics gives,
the tests below check the mathematics, and each place is recorded here:

* Eqs. 17-18: the factor is ``|w_i x w_j|**-2``; the copy prints ``|w_i x w_j|**2`` (the
  minus sign of the exponent was lost). Eq. 16 is right as printed, with ``**2`` on the left.
* Eq. 18, second form: with the *unit* normal n_ij it reads
  ``g_ij = |w_i x w_j|**-1 n_ij . (v_ij x w_j)``, i.e. ``|w_i x w_j|**-2 (w_i x w_j) .
  (v_ij x w_j)``; ``|w_i x w_j|**-2 n_ij . (v_ij x w_j)`` (what the first form's factor gives)
  is wrong by a factor ``|w_i x w_j|``.
* Eq. 33b repeats the six-wheel indices of Eq. 41c (wheels 5 and 6 do not exist in the
  four-wheel array). For four wheels the zero-g facets are exactly 13, 24, 31 and 42.
* Eq. 41b prints ``-g13``; the mathematics gives ``-g31`` (``g13 = -g13`` would force 0).
* Sec. IV.C, "about 7% less capacity": the JWST angle gives 2.4962 against 8/3, i.e. 6.4%
  less; 8/3 is 6.8% (about 7%) *more* than 2.4962. Wording, not an equation.
* Eq. 17 signs are as printed: ``H_i = ... - g_ij H0`` and ``H_j = ... + g_ji H0``, with
  ``v_ji = -v_ij``; at the normal point ``H_i = -g_ij H0``, ``H_j = g_ji H0``.
* Eqs. 25-32, 35-40, 41a, 41c, 42a-f and 43a-f hold as printed.
"""

import itertools
import math

from lp_truth import lp_minimax
import numpy as np
import pytest
from rw_allocator import L2Allocator, LinfAllocator, WheelArray
from rw_allocator.allocation.envelope import Envelope
from scipy.spatial import ConvexHull

#: The paper's elevation angle, asin(1/sqrt(3)) = 35.26 deg [deg].
ETA_OPT = math.degrees(math.asin(1.0 / math.sqrt(3.0)))

#: Elevation sweep [deg]: avoids 0 and 90 (defective) and the normal-point boundaries.
ETAS = (5.0, 12.5, 20.0, 26.0, 30.0, ETA_OPT, 40.0, 45.0, 50.0, 55.0, 62.5, 70.0, 80.0, 87.0)


def pairs(labels):
    """Convert the paper's 1-based facet labels ('12 23 ...') into 0-based ordered pairs."""
    return [(int(t[0]) - 1, int(t[1]) - 1) for t in labels.split()]


def paper_array(n, eta_deg, axis='x'):
    """Return the paper's n = 3, 4, 6 symmetric array, or n = 5: six wheels, wheel 6 failed."""
    if n == 5:
        return WheelArray.symmetric(6, eta_deg, axis=axis).without(5)
    return WheelArray.symmetric(n, eta_deg, axis=axis)


def sc(eta_deg):
    """Return s = sin(eta), c = cos(eta)."""
    eta = math.radians(eta_deg)
    return math.sin(eta), math.cos(eta)


def paper_pair(w, i, j):
    """
    Evaluate the paper's Eqs. 4, 8, 10, 12-14 and 18 for facet ij in plain numpy.

    :param w: unit axes, shape (n, 3)
    :return: dict with n, v, d, w, g and the matrix W*_ij (n, 3) of Eq. 15
    """
    cross = np.cross(w[i], w[j])
    nrm = cross / np.linalg.norm(cross)                                  # Eq. 4
    others = [k for k in range(w.shape[0]) if k not in (i, j)]
    sig = np.sign(w[others] @ nrm)                                       # Eq. 6a
    v = sig @ w[others]                                                  # Eq. 8
    d = float(np.sum(np.abs(w[others] @ nrm)))                           # Eq. 10
    wij = nrm / d                                                        # Eq. 13
    cij = float(w[i] @ w[j])
    g = (w[i] @ v - cij * (w[j] @ v)) / float(cross @ cross)             # Eq. 18
    ws = np.zeros((w.shape[0], 3))
    ws[i] = np.cross(w[j], v) / (v @ cross)                              # Eq. 12a
    ws[j] = np.cross(v, w[i]) / (v @ cross)                              # Eq. 12b
    ws[others] = sig[:, None] * wij[None, :]                             # Eqs. 12c, 14
    return {'n': nrm, 'v': v, 'd': d, 'w': wij, 'g': float(g), 'wstar': ws, 'cross': cross}


def hull_structure(axes):
    """
    Count vertices and facet planes per vertex of the brute-force hull of 2^n corners.

    :return: (number of vertices, {planes at a vertex: number of such vertices})
    """
    n = axes.shape[0]
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=n))) @ axes
    hull = ConvexHull(corners)
    planes = []
    for eq in hull.equations:
        if not any(np.allclose(eq, p, atol=1e-9) for p in planes):
            planes.append(eq)
    planes = np.array(planes)
    on = np.abs(corners[hull.vertices] @ planes[:, :3].T + planes[:, 3]) < 1e-9
    counts = on.sum(axis=1)
    uniq, num = np.unique(counts, return_counts=True)
    return len(hull.vertices), {int(k): int(m) for k, m in zip(uniq, num)}


# ---------------------------------------------------------------- vertex counts and structure
@pytest.mark.parametrize('n, vertices, structure', [
    # Sec. IV.A: a (tilted) cube, 8 vertices of 3 facets each: 4 * 3 * 2 / 3 = 8
    (3, 8, {3: 8}),
    # Sec. IV.B: 14 vertices, 6 of four facets and 8 of three
    (4, 14, {4: 6, 3: 8}),
    # Sec. IV.C: 32 vertices, 2 of six facets, 18 of four and 12 of three
    (6, 32, {6: 2, 4: 18, 3: 12}),
    # Sec. IV.D (Fig. 5, no count printed): 22 vertices, 2 of five, 10 of four, 10 of three,
    # from the brute-force hull (checked against it below as well)
    (5, 22, {5: 2, 4: 10, 3: 10}),
])
def test_structure_at_paper_angle(n, vertices, structure):
    array = paper_array(n, ETA_OPT)
    env = Envelope(array)
    assert len(env.vertices) == vertices
    assert env.structure() == structure
    assert hull_structure(array.axes) == (vertices, structure)
    # Sec. II: every vertex is found once per facet through it, 8 per wheel pair
    assert sum(k * m for k, m in structure.items()) == 4 * n * (n - 1)


@pytest.mark.parametrize('n', [
    3,  # Sec. IV.A
    4,  # Sec. IV.B
    5,  # Sec. IV.D
    6,  # Sec. IV.C
])
def test_structure_independent_of_limits_and_angle(n):
    # Sec. II: the structure depends only on the triple products, not on the wheel capacities
    rng = np.random.default_rng(100 + n)
    ref = Envelope(paper_array(n, ETA_OPT))
    ref_signs = {tuple(s) for s in ref.vertex_signs}
    for eta in (15.0, 50.0, 75.0):
        base = paper_array(n, eta)
        unequal = WheelArray(base.axes, h_max=rng.uniform(0.3, 3.0, n))
        env = Envelope(unequal)
        assert env.structure() == ref.structure()
        assert {tuple(s) for s in env.vertex_signs} == ref_signs
        assert hull_structure(unequal.axes * unequal.h_max[:, None]) == (
            len(ref.vertices), ref.structure())
        # inversion symmetry: -H is a vertex with all signs reversed
        assert {tuple(-s) for s in env.vertex_signs} == {tuple(s) for s in env.vertex_signs}


def test_torque_envelope_is_the_scaled_momentum_envelope():
    # Sec. IV: in units of one wheel's torque, the torque envelope is the momentum envelope
    array = WheelArray.symmetric(6, ETA_OPT, h_max=1.0, tau_max=0.2)
    mom = Envelope(array, 'momentum')
    tor = Envelope(array, 'torque')
    np.testing.assert_allclose(tor.vertices, 0.2 * mom.vertices, atol=1e-15)
    np.testing.assert_allclose(tor.distances, 0.2 * mom.distances, rtol=1e-14)
    assert tor.min_capacity == pytest.approx(0.2 * 8.0 / 3.0, rel=1e-14)


# ---------------------------------------------------------------- cross products, Eqs. 25-39
@pytest.mark.parametrize('n, pair, form', [
    # Eq. 25: three wheels, w1 x w2 = c/2 [-sqrt3 c, 3 s, sqrt3 s]
    (3, '12', lambda s, c: c / 2 * np.array([-math.sqrt(3) * c, 3 * s, math.sqrt(3) * s])),
    # Eq. 29: four wheels, w1 x w2 = c [-c, s, s]
    (4, '12', lambda s, c: c * np.array([-c, s, s])),
    # Eq. 31: four wheels, w1 x w3 = 2 c s [0, 1, 0]
    (4, '13', lambda s, c: 2 * c * s * np.array([0.0, 1.0, 0.0])),
    # Eq. 35: six wheels, w1 x w2 = c/2 [-sqrt3 c, s, sqrt3 s]
    (6, '12', lambda s, c: c / 2 * np.array([-math.sqrt(3) * c, s, math.sqrt(3) * s])),
    # Eq. 37: six wheels, w1 x w3 = c/2 [-sqrt3 c, 3 s, sqrt3 s]
    (6, '13', lambda s, c: c / 2 * np.array([-math.sqrt(3) * c, 3 * s, math.sqrt(3) * s])),
    # Eq. 39: six wheels, w1 x w4 = 2 c s [0, 1, 0]
    (6, '14', lambda s, c: 2 * c * s * np.array([0.0, 1.0, 0.0])),
])
def test_cross_products(n, pair, form):
    for eta in ETAS:
        s, c = sc(eta)
        (i, j), = pairs(pair)
        ax = paper_array(n, eta).axes
        np.testing.assert_allclose(np.cross(ax[i], ax[j]), form(s, c), atol=1e-15)
        # and the envelope's facet normal is its direction (Eq. 4)
        table = Envelope(paper_array(n, eta)).pairs
        f = form(s, c)
        np.testing.assert_allclose(table.n[table.row(i, j)], f / np.linalg.norm(f), atol=1e-14)


# ---------------------------------------------------------------- facet distances d_ij
D_FORMS = [
    # Eq. 26: three wheels, every facet
    (3, '12 23 31 21 32 13', lambda s, c: 3 * c * s / math.sqrt(1 + 3 * s * s)),
    # Eq. 30: four wheels, facets 12 and the seven like it
    (4, '12 23 34 41 21 32 43 14', lambda s, c: 4 * c * s / math.sqrt(1 + s * s)),
    # Eq. 32: four wheels, facets 13, 24, 31, 42
    (4, '13 24 31 42', lambda s, c: 2 * c),
    # Eq. 36: six wheels, adjacent wheels
    (6, '12 23 34 45 56 61 21 32 43 54 65 16',
     lambda s, c: 6 * math.sqrt(3) * c * s / math.sqrt(3 + s * s)),
    # Eq. 38: six wheels, wheels two apart
    (6, '13 24 35 46 51 62 31 42 53 64 15 26',
     lambda s, c: 8 * c * s / math.sqrt(1 + 3 * s * s)),
    # Eq. 40: six wheels, opposite wheels
    (6, '14 25 36 41 52 63', lambda s, c: 2 * math.sqrt(3) * c),
    # Eq. 42a: five wheels (wheel 6 failed)
    (5, '12 21 45 54', lambda s, c: 5 * math.sqrt(3) * c * s / math.sqrt(3 + s * s)),
    # Eq. 42b
    (5, '13 31 35 53', lambda s, c: 6 * c * s / math.sqrt(1 + 3 * s * s)),
    # Eq. 42c
    (5, '14 41 25 52', lambda s, c: 3 * math.sqrt(3) * c / 2),
    # Eq. 42d
    (5, '23 32 34 43', lambda s, c: 4 * math.sqrt(3) * c * s / math.sqrt(3 + s * s)),
    # Eq. 42e
    (5, '15 51', lambda s, c: 7 * c * s / math.sqrt(1 + 3 * s * s)),
    # Eq. 42f
    (5, '24 42', lambda s, c: 5 * c * s / math.sqrt(1 + 3 * s * s)),
]


@pytest.mark.parametrize('n, labels, form', D_FORMS)
def test_facet_distance_closed_forms(n, labels, form):
    for eta in ETAS:
        s, c = sc(eta)
        array = paper_array(n, eta)
        table = Envelope(array).pairs
        for i, j in pairs(labels):
            expect = form(s, c)
            assert table.d[table.row(i, j)] == pytest.approx(expect, rel=1e-12), (eta, i, j)
            assert paper_pair(array.axes, i, j)['d'] == pytest.approx(expect, rel=1e-12)


@pytest.mark.parametrize('n', [
    3,  # Eq. 26 covers all 6 ordered pairs
    4,  # Eqs. 30 and 32 cover all 12
    5,  # Eqs. 42a-f cover all 20 ("six different types of facets")
    6,  # Eqs. 36, 38 and 40 cover all 30
])
def test_closed_forms_cover_every_facet(n):
    covered = [p for m, labels, _ in D_FORMS if m == n for p in pairs(labels)]
    assert sorted(covered) == sorted(itertools.permutations(range(n), 2))


@pytest.mark.parametrize('n', [
    3,  # Sec. IV.A
    4,  # Sec. IV.B
    6,  # Sec. IV.C
])
def test_d_is_the_largest_of_the_parallel_planes(n):
    # Eqs. 5-6: of the 2^(n-2) parallel planes of pair ij, sigma_k = sign(w_k . n_ij) is the
    # farthest, at distance d_ij
    ax = paper_array(n, 40.0).axes
    table = Envelope(WheelArray(ax)).pairs
    for i, j in itertools.permutations(range(n), 2):
        nrm = table.n[table.row(i, j)]
        others = [k for k in range(n) if k not in (i, j)]
        sig = np.array(list(itertools.product((-1.0, 1.0), repeat=n - 2)))
        heights = sig @ (ax[others] @ nrm)
        assert heights.max() == pytest.approx(table.d[table.row(i, j)], rel=1e-13)


@pytest.mark.parametrize('n, eta, expect', [
    # Eq. 27: three orthogonal wheels hold one wheel's capacity
    (3, ETA_OPT, {'12': 1.0}),
    # Sec. IV.B: d12 = d13 = sqrt(8/3) = 1.633
    (4, ETA_OPT, {'12': math.sqrt(8 / 3), '13': math.sqrt(8 / 3)}),
    # Sec. IV.C: 6/sqrt5 = 2.683, 8/3 = 2.667, 2 sqrt2 = 2.828
    (6, ETA_OPT, {'12': 6 / math.sqrt(5), '13': 8 / 3, '14': 2 * math.sqrt(2)}),
    # Sec. IV.C, JWST eta = 30 deg: 9/sqrt13 = 2.4962, 4 sqrt3/sqrt7 = 2.6186, 3
    (6, 30.0, {'12': 9 / math.sqrt(13), '13': 4 * math.sqrt(3 / 7), '14': 3.0}),
    # Sec. IV.D at 35.26 deg: d24 = 5/3, the smallest
    (5, ETA_OPT, {'24': 5 / 3, '42': 5 / 3}),
])
def test_quoted_values(n, eta, expect):
    table = Envelope(paper_array(n, eta)).pairs
    for label, value in expect.items():
        (i, j), = pairs(label)
        assert table.d[table.row(i, j)] == pytest.approx(value, rel=1e-12)


@pytest.mark.parametrize('n, label, printed', [
    # Sec. IV.B: sqrt(8/3) = 1.633, both facet types
    (4, '12', 1.633), (4, '13', 1.633),
    # Sec. IV.C: 6/sqrt5 = 2.683, 8/3 = 2.667, 2 sqrt2 = 2.828
    (6, '12', 2.683), (6, '13', 2.667), (6, '14', 2.828),
])
def test_printed_decimals(n, label, printed):
    table = Envelope(paper_array(n, ETA_OPT)).pairs
    (i, j), = pairs(label)
    assert round(table.d[table.row(i, j)], 3) == printed


@pytest.mark.parametrize('axis, label, printed', [
    # JWST (Sec. IV.C), eta = 30 deg; JWST's symmetry axis is z, the paper's x
    ('x', '12', 2.4962), ('x', '13', 2.6186), ('x', '14', 3.0),
    ('z', '12', 2.4962), ('z', '13', 2.6186), ('z', '14', 3.0),
])
def test_jwst_values(axis, label, printed):
    table = Envelope(paper_array(6, 30.0, axis=axis)).pairs
    (i, j), = pairs(label)
    assert round(table.d[table.row(i, j)], 4) == printed


def test_jwst_capacity_loss():
    # "about 7% less capacity in the worst direction": 2.4962 is 6.4% below 8/3, and 8/3 is
    # 6.8% (about 7%) above 2.4962 -- the quoted 7% is the latter ratio
    jwst = Envelope(paper_array(6, 30.0, axis='z')).min_capacity
    best = Envelope(paper_array(6, ETA_OPT)).min_capacity
    assert jwst == pytest.approx(9 / math.sqrt(13), rel=1e-12)
    assert best == pytest.approx(8 / 3, rel=1e-12)
    assert round(100 * (1 - jwst / best), 1) == 6.4
    assert round(100 * (best / jwst - 1)) == 7


@pytest.mark.parametrize('n, capacity', [
    # Sec. IV.A: one wheel
    (3, 1.0),
    # Sec. IV.B: sqrt(8/3)
    (4, math.sqrt(8 / 3)),
    # Sec. IV.C: d13 = 8/3 is the smallest of 2.683, 2.667, 2.828
    (6, 8 / 3),
    # Sec. IV.D: d24 = 5/3 = 5/8 of the six-wheel 8/3
    (5, 5 / 3),
])
def test_minimum_capacity(n, capacity):
    env = Envelope(paper_array(n, ETA_OPT))
    assert env.min_capacity == pytest.approx(capacity, rel=1e-12)
    # Sec. II: the smallest H_ij is the smallest capacity in any direction (sampled here)
    dirs = np.random.default_rng(n).normal(size=(4000, 3))
    assert np.min(env.capacity(dirs)) >= capacity * (1 - 1e-12)
    assert env.capacity(env.worst_direction) == pytest.approx(capacity, rel=1e-12)


def test_five_wheel_is_five_eighths():
    # Sec. IV.D: the smallest five-wheel facet is d24 = d42, 5/8 of the six-wheel minimum
    five = Envelope(paper_array(5, ETA_OPT))
    six = Envelope(paper_array(6, ETA_OPT))
    assert five.min_capacity / six.min_capacity == pytest.approx(5 / 8, rel=1e-12)
    table = five.pairs
    smallest = {(int(i), int(j)) for i, j, d in zip(table.i, table.j, table.d)
                if d < five.min_capacity * (1 + 1e-12)}
    assert smallest == set(pairs('24 42'))
    np.testing.assert_allclose(abs(five.worst_direction @ table.n[table.row(1, 3)]), 1.0,
                               atol=1e-14)


@pytest.mark.parametrize('n', [
    3,  # Eq. 27
    4,  # Sec. IV.B: d12 = d13 at the optimum
    6,  # Sec. IV.C: d13 is maximized at 35.26 deg
])
def test_paper_angle_maximizes_minimum_capacity(n):
    # Sec. IV: 35.26 deg gives the largest minimum dimension of each envelope
    best = Envelope(paper_array(n, ETA_OPT)).min_capacity
    etas = np.concatenate([np.linspace(20.0, 50.0, 31), ETA_OPT + np.array([-1e-2, 1e-2])])
    caps = np.array([Envelope(paper_array(n, eta)).min_capacity for eta in etas])
    assert np.all(caps < best)


def test_three_wheels_orthogonal_at_paper_angle():
    # Sec. IV.A: at 35.26 deg the three axes are perpendicular
    w = paper_array(3, ETA_OPT).W
    np.testing.assert_allclose(w.T @ w, np.eye(3), atol=1e-15)


# ---------------------------------------------------------------- g_ij, Eqs. 33, 41, 43
#: Each row is one printed chain of equalities: every term (a, b, pair) states
#: a + b g_pair = form(s, c). Eqs. 33b and 41b carry the corrections recorded above.
G_FORMS = [
    # Eq. 33a: g12 = g23 = g34 = g41 = -g21 = -g32 = -g43 = -g14 = (1 - 3s^2)/(1 + s^2)
    (4, [(0, 1, p) for p in pairs('12 23 34 41')] + [(0, -1, p) for p in pairs('21 32 43 14')],
     lambda s, c: (1 - 3 * s * s) / (1 + s * s)),
    # Eq. 33b as corrected: the four-wheel zero-g facets are 13, 24, 31, 42
    (4, [(0, 1, p) for p in pairs('13 24 31 42')], lambda s, c: 0.0),
    # Eq. 41a: adjacent wheels, (3 - 11 s^2)/(3 + s^2)
    (6, [(0, 1, p) for p in pairs('12 23 34 45 56 61')]
     + [(0, -1, p) for p in pairs('21 32 43 54 65 16')],
     lambda s, c: (3 - 11 * s * s) / (3 + s * s)),
    # Eq. 41b as corrected (-g31 where -g13 is printed): (3 - 7 s^2)/(1 + 3 s^2)
    (6, [(0, 1, p) for p in pairs('13 24 35 46 51 62')]
     + [(0, -1, p) for p in pairs('31 42 53 64 15 26')],
     lambda s, c: (3 - 7 * s * s) / (1 + 3 * s * s)),
    # Eq. 41c: opposite wheels, 0
    (6, [(0, 1, p) for p in pairs('14 25 36 41 52 63')], lambda s, c: 0.0),
    # Eq. 43a: g21 = -g45 = 2 - g12 = 2 + g54 = 10 s^2/(3 + s^2)
    (5, [(0, 1, (1, 0)), (0, -1, (3, 4)), (2, -1, (0, 1)), (2, 1, (4, 3))],
     lambda s, c: 10 * s * s / (3 + s * s)),
    # Eq. 43b: g32 = -g34 = 1 - g23 = 1 + g43 = 8 s^2/(3 + s^2)
    (5, [(0, 1, (2, 1)), (0, -1, (2, 3)), (1, -1, (1, 2)), (1, 1, (3, 2))],
     lambda s, c: 8 * s * s / (3 + s * s)),
    # Eq. 43c: g13 = -g53 = 1 - g31 = 1 + g35 = 3 c^2/(1 + 3 s^2)
    (5, [(0, 1, (0, 2)), (0, -1, (4, 2)), (1, -1, (2, 0)), (1, 1, (2, 4))],
     lambda s, c: 3 * c * c / (1 + 3 * s * s)),
    # Eq. 43d: g24 = -g42 = 2 (1 - 2 s^2)/(1 + 3 s^2)
    (5, [(0, 1, (1, 3)), (0, -1, (3, 1))], lambda s, c: 2 * (1 - 2 * s * s) / (1 + 3 * s * s)),
    # Eq. 43e: g51 = -g15 = 2 (1 - 4 s^2)/(1 + 3 s^2)
    (5, [(0, 1, (4, 0)), (0, -1, (0, 4))], lambda s, c: 2 * (1 - 4 * s * s) / (1 + 3 * s * s)),
    # Eq. 43f: g25 = -g41 = 1 + g52 = 1 - g14 = 1/4
    (5, [(0, 1, (1, 4)), (0, -1, (3, 0)), (1, 1, (4, 1)), (1, -1, (0, 3))],
     lambda s, c: 0.25),
]


@pytest.mark.parametrize('n, terms, form', G_FORMS)
def test_g_closed_forms(n, terms, form):
    for eta in ETAS:
        s, c = sc(eta)
        array = paper_array(n, eta)
        table = Envelope(array).pairs
        for a, b, (i, j) in terms:
            expect = form(s, c)
            assert a + b * table.g[table.row(i, j)] == pytest.approx(expect, abs=1e-12), \
                (eta, i + 1, j + 1)
            assert a + b * paper_pair(array.axes, i, j)['g'] == pytest.approx(expect, abs=1e-12)


def test_g_closed_forms_cover_every_facet():
    for n in (4, 5, 6):
        covered = {p for m, terms, _ in G_FORMS if m == n for _, _, p in terms}
        assert covered == set(itertools.permutations(range(n), 2)), n


def test_eq_33b_as_printed_is_a_misprint():
    # Eq. 33b lists g25, g36, g52, g63 (no such wheels in a four-wheel array) and g14, g41,
    # which are not zero: the zero-g facets of four wheels are exactly 13, 24, 31, 42
    for eta in (20.0, 45.0, 60.0):
        table = Envelope(paper_array(4, eta)).pairs
        zero = {(int(i), int(j)) for i, j, g in zip(table.i, table.j, table.g) if abs(g) < 1e-12}
        assert zero == set(pairs('13 24 31 42'))
        assert abs(table.g[table.row(0, 3)]) > 0.1


def test_eq_41b_as_printed_is_a_misprint():
    # Eq. 41b prints "g13 = ... = -g13": the partner of g13 is -g31, and g13 != -g13
    for eta in (20.0, 45.0, 60.0):
        s, c = sc(eta)
        table = Envelope(paper_array(6, eta)).pairs
        g13 = table.g[table.row(0, 2)]
        assert g13 == pytest.approx((3 - 7 * s * s) / (1 + 3 * s * s), abs=1e-12)
        assert abs(g13) > 0.05
        assert -table.g[table.row(2, 0)] == pytest.approx(g13, abs=1e-12)


@pytest.mark.parametrize('n, eta', [
    # four wheels away from 35.26 deg, where every four-wheel g is 0 (Eq. 33a: 1 - 3 s^2 = 0)
    (4, 20.0),
    # five and six wheels at the paper's angle
    (5, ETA_OPT), (6, ETA_OPT),
    # and away from it, where no symmetry helps
    (5, 20.0), (6, 62.5),
])
def test_eq_18_second_form(n, eta):
    # g_ij = |w_i x w_j|^-2 [w_i.v - (w_i.w_j)(w_j.v)] = |w_i x w_j|^-1 n_ij . (v_ij x w_j)
    ax = paper_array(n, eta).axes
    table = Envelope(paper_array(n, eta)).pairs
    wrong_differs = False
    for i, j in itertools.permutations(range(n), 2):
        p = paper_pair(ax, i, j)
        size = np.linalg.norm(p['cross'])
        second = p['n'] @ np.cross(p['v'], ax[j]) / size
        assert second == pytest.approx(p['g'], abs=1e-12)
        unnormalized = p['cross'] @ np.cross(p['v'], ax[j]) / size ** 2
        assert unnormalized == pytest.approx(p['g'], abs=1e-12)
        assert table.g[table.row(i, j)] == pytest.approx(p['g'], abs=1e-12)
        # the first form's |w_i x w_j|^-2 with the unit normal is off by |w_i x w_j|
        if abs(p['g']) > 1e-3 and abs(size - 1) > 1e-3:
            wrong_differs |= abs(second / size - p['g']) > 1e-6
    assert wrong_differs


# ---------------------------------------------------------------- Eqs. 15-17 and the normal point
def random_arrays():
    """Yield the paper's arrays and seeded random non-defective arrays (unit limits)."""
    for n in (3, 4, 5, 6):
        yield paper_array(n, ETA_OPT)
    rng = np.random.default_rng(7)
    for n in (4, 5, 7, 9):
        yield WheelArray(rng.normal(size=(n, 3)))


@pytest.mark.parametrize('array', list(random_arrays()), ids=lambda a: f'n{a.n}')
def test_w_star_symmetric_right_inverse(array):
    # Eq. 15 text: W*_ij = W*_ji and W W*_ij = I
    ax = array.axes
    alloc = LinfAllocator(array)
    table = Envelope(array).pairs
    for i, j in itertools.permutations(range(array.n), 2):
        ws_ij = paper_pair(ax, i, j)['wstar']
        ws_ji = paper_pair(ax, j, i)['wstar']
        np.testing.assert_allclose(ws_ij, ws_ji, atol=1e-13)
        np.testing.assert_allclose(array.W @ ws_ij, np.eye(3), atol=1e-13)
        # the allocator stores one matrix per pair of parallel facets: this one
        np.testing.assert_allclose(alloc.w_star[table.facet[table.row(i, j)]], ws_ij,
                                   atol=1e-12)


@pytest.mark.parametrize('array', list(random_arrays()), ids=lambda a: f'n{a.n}')
def test_eq_16_identity(array):
    # |w_i x w_j|^2 v = [w_i.v - c w_j.v] w_i + [w_j.v - c w_i.v] w_j + [(w_i x w_j).v] w_i x w_j
    ax = array.axes
    extra = np.random.default_rng(3).normal(size=3)
    for i, j in itertools.permutations(range(array.n), 2):
        for v in (paper_pair(ax, i, j)['v'], extra):
            cross = np.cross(ax[i], ax[j])
            cij = ax[i] @ ax[j]
            rhs = ((ax[i] @ v - cij * (ax[j] @ v)) * ax[i]
                   + (ax[j] @ v - cij * (ax[i] @ v)) * ax[j] + (cross @ v) * cross)
            np.testing.assert_allclose((cross @ cross) * v, rhs, atol=1e-13)


@pytest.mark.parametrize('array', list(random_arrays()), ids=lambda a: f'n{a.n}')
def test_eq_17_sign_conventions(array):
    # H_i = |x|^-2 [w_i.H - c w_j.H] - g_ij H0 and H_j = |x|^-2 [w_j.H - c w_i.H] + g_ji H0
    ax = array.axes
    table = Envelope(array).pairs
    alloc = LinfAllocator(array)
    commands = np.random.default_rng(11).normal(size=(5, 3))
    for i, j in itertools.permutations(range(array.n), 2):
        r = table.row(i, j)
        ws = alloc.w_star[table.facet[r]]
        cross = np.cross(ax[i], ax[j])
        s2 = cross @ cross
        cij = ax[i] @ ax[j]
        g_ij, g_ji = table.g[r], table.g[table.reverse[r]]
        for h in commands:
            h0 = table.w[r] @ h
            hi = (ax[i] @ h - cij * (ax[j] @ h)) / s2 - g_ij * h0
            hj = (ax[j] @ h - cij * (ax[i] @ h)) / s2 + g_ji * h0
            x = ws @ h
            assert x[i] == pytest.approx(hi, abs=1e-12)
            assert x[j] == pytest.approx(hj, abs=1e-12)
            # Eq. 14: the other wheels sit at H0 sign(w_k . w_ij)
            others = [k for k in range(array.n) if k not in (i, j)]
            np.testing.assert_allclose(x[others], h0 * np.sign(ax[others] @ table.w[r]),
                                       atol=1e-12)


@pytest.mark.parametrize('array', list(random_arrays()), ids=lambda a: f'n{a.n}')
def test_normal_point(array):
    # Sec. III.B: at H = d_ij n_ij (so H0 = 1), H_i = -g_ij and H_j = g_ji; the normal point
    # lies on the facet iff |g_ij| <= 1 and |g_ji| <= 1
    table = Envelope(array).pairs
    alloc = LinfAllocator(array)
    for r in range(len(table.i)):
        i, j = int(table.i[r]), int(table.j[r])
        point = table.d[r] * table.n[r]
        g_ij, g_ji = table.g[r], table.g[table.reverse[r]]
        x = alloc.w_star[table.facet[r]] @ point
        assert x[i] == pytest.approx(-g_ij, abs=1e-12)
        assert x[j] == pytest.approx(g_ji, abs=1e-12)
        assert table.w[r] @ point == pytest.approx(1.0, rel=1e-13)
        inside = max(abs(g_ij), abs(g_ji)) <= 1.0
        if abs(max(abs(g_ij), abs(g_ji)) - 1.0) > 1e-9:
            assert bool(table.normal_on_facet[r]) == inside
        if table.normal_on_facet[r]:
            got = alloc.allocate(point)
            assert got.utilization == pytest.approx(1.0, rel=1e-12)
            assert got.values[i] == pytest.approx(-g_ij, abs=1e-12)
            assert got.values[j] == pytest.approx(g_ji, abs=1e-12)
        else:
            assert alloc.allocate(point).utilization > 1.0


@pytest.mark.parametrize('eta', ETAS)
def test_six_wheel_normal_points(eta):
    # Sec. IV.C: 41a facets contain their normal points iff s^2 <= 3/5, 41b facets iff
    # s^2 >= 1/5, 41c facets always; all do for 26.565 <= eta <= 50.768 deg
    s, _ = sc(eta)
    table = Envelope(paper_array(6, eta)).pairs
    flag = {(int(i), int(j)): bool(f) for i, j, f in zip(table.i, table.j, table.normal_on_facet)}
    for p in pairs('12 23 34 45 56 61 21 32 43 54 65 16'):
        assert flag[p] == (s * s <= 3 / 5)
    for p in pairs('13 24 35 46 51 62 31 42 53 64 15 26'):
        assert flag[p] == (s * s >= 1 / 5)
    for p in pairs('14 25 36 41 52 63'):
        assert flag[p]
    assert all(flag.values()) == (26.565 <= eta <= 50.768)


def test_six_wheel_normal_point_range_limits():
    # the printed range: asin(sqrt(1/5)) = 26.565 deg, asin(sqrt(3/5)) = 50.768 deg
    assert round(math.degrees(math.asin(math.sqrt(1 / 5))), 3) == 26.565
    assert round(math.degrees(math.asin(math.sqrt(3 / 5))), 3) == 50.768
    for eta, ok in ((26.5, False), (26.6, True), (50.7, True), (50.8, False)):
        assert bool(np.all(Envelope(paper_array(6, eta)).pairs.normal_on_facet)) == ok, eta


@pytest.mark.parametrize('eta', ETAS)
def test_four_wheel_normal_points(eta):
    # Sec. IV.B: no four-wheel |g_ij| exceeds 1, so every facet contains its normal point
    table = Envelope(paper_array(4, eta)).pairs
    assert np.all(np.abs(table.g) <= 1.0)
    assert np.all(table.normal_on_facet)
    if eta == ETA_OPT:
        # Eq. 33a: 1 - 3 s^2 = 0, every normal point is the centre of its facet
        np.testing.assert_allclose(table.g, 0.0, atol=1e-14)


@pytest.mark.parametrize('eta, every', [
    # Sec. IV.D: all normal points end on the polyhedron only at 35.26 deg ...
    (ETA_OPT, True),
    # ... and not a little below or above it (Eq. 43a)
    (ETA_OPT - 0.5, False),
    (ETA_OPT + 0.5, False),
    (20.0, False),
    (60.0, False),
])
def test_five_wheel_normal_points(eta, every):
    table = Envelope(paper_array(5, eta)).pairs
    assert bool(np.all(table.normal_on_facet)) == every
    assert bool(np.all(np.abs(table.g) <= 1.0 + 1e-12)) == every


# ---------------------------------------------------------------- Eq. 20, the facet test
@pytest.mark.parametrize('array', list(random_arrays()), ids=lambda a: f'n{a.n}')
def test_max_w_dot_h_is_the_minimax_facet(array):
    rng = np.random.default_rng(20 + array.n)
    ax = array.axes
    table = {(i, j): paper_pair(ax, i, j) for i, j in itertools.permutations(range(array.n), 2)}
    for _ in range(8):
        h = rng.normal(size=3) * rng.uniform(0.2, 3.0)
        best, _ = lp_minimax(array.W, np.ones(array.n), h)
        dots = {p: q['w'] @ h for p, q in table.items()}
        top = max(dots, key=dots.get)
        x = table[top]['wstar'] @ h
        # Eq. 20: the largest w_ij . H is the minimax value, and facet ij's Eqs. 12-14 reach it
        assert dots[top] == pytest.approx(best, rel=1e-9)
        assert np.max(np.abs(x)) == pytest.approx(best, rel=1e-9)
        np.testing.assert_allclose(array.W @ x, h, atol=1e-12 * np.linalg.norm(h))
        # Sec. III.C: on any facet with a smaller w_kl . H > 0, Eq. 12 overshoots H0
        for (k, m), dot in dots.items():
            if 0.0 < dot < best * (1 - 1e-6):
                y = table[(k, m)]['wstar'] @ h
                assert max(abs(y[k]), abs(y[m])) > dot
        # Sec. I: in the minimax distribution n - 2 wheels share the largest magnitude
        assert np.sum(np.abs(x) >= best * (1 - 1e-9)) >= array.n - 2
        # and the allocator agrees
        got = LinfAllocator(array).allocate(h)
        assert got.utilization == pytest.approx(best, rel=1e-9)
        np.testing.assert_allclose(got.values, x, atol=1e-12 * np.linalg.norm(h))


# ---------------------------------------------------------------- Eqs. 21-22, the L2 law
@pytest.mark.parametrize('n, strictly', [
    # Sec. IV.A: three wheels, L2 and L-inf coincide (Eq. 24)
    (3, 0.0),
    # Secs. III.D and IV: with more wheels L2 almost always has a larger peak wheel
    (4, 0.99),
    (5, 0.99),
    (6, 0.99),
])
def test_l2_peak_is_almost_always_larger(n, strictly):
    array = paper_array(n, ETA_OPT)
    w = array.W
    pinv = w.T @ np.linalg.inv(w @ w.T)                                  # Eq. 22
    np.testing.assert_allclose(pinv, np.linalg.pinv(w), atol=1e-13)
    commands = np.random.default_rng(30 + n).normal(size=(3000, 3))
    l2 = commands @ pinv.T                                               # Eq. 21
    np.testing.assert_allclose(L2Allocator(array).values(commands), l2, atol=1e-13)
    l2_peak = np.max(np.abs(l2), axis=1)
    linf_peak = LinfAllocator(array).allocate(commands).peak_fraction
    assert np.all(linf_peak <= l2_peak * (1 + 1e-12))
    larger = np.mean(l2_peak > linf_peak * (1 + 1e-9))
    if strictly:
        assert larger >= strictly
    else:
        np.testing.assert_allclose(l2_peak, linf_peak, rtol=1e-12)
        # Eq. 24: the distribution is W^-1 H
        np.testing.assert_allclose(LinfAllocator(array).values(commands),
                                   commands @ np.linalg.inv(w).T, atol=1e-12)
