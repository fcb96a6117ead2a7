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
The exact L-inf allocator against an independent linear program (scipy HiGHS).

The truth is ``min t s.t. W h = H, |h_k| <= t L_k`` and, for capacities,
``max alpha s.t. W h = alpha u, |h_k| <= L_k``, solved by ``scipy.optimize.linprog``. Arrays are
seeded random ones (n = 3..12, unequal limits, different momentum and torque limits) and
defective ones: exactly coplanar axes, parallel and antiparallel (redundant) pairs, and
combinations. An LP costs a millisecond or two, so each test solves a few dozen.
"""

from array_cases import commands, defective_array, random_array
from lp_truth import lp_capacity, lp_minimax
import numpy as np
import pytest
from rw_allocator import (
    allocate_linf, BlendAllocator, L2Allocator, LinfAllocator, WheelArray)
from rw_allocator.allocation.envelope import Envelope
from rw_allocator.allocation.laws import allocator
from scipy.optimize import linprog

#: Relative agreement with the LP optimum.
LP_RTOL = 1e-9

#: W @ h == H to this fraction of |H|.
EXACT_RTOL = 1e-12

KINDS = ('momentum', 'torque')


# ---------------------------------------------------------------- independent truth


def lp_extreme(wmat, cap, h, k, sense):
    """Return the smallest (sense=+1) or largest (sense=-1) x_k with W x = H, |x| <= cap."""
    n = wmat.shape[1]
    cost = np.zeros(n)
    cost[k] = sense
    res = linprog(cost, A_eq=wmat, b_eq=h, bounds=[(-c, c) for c in cap], method='highs')
    assert res.status == 0, res.message
    return float(res.x[k])


# ---------------------------------------------------------------- arrays
DEFECTIVE = [
    'xy_plane_four',                 # four axes exactly in the xy plane, two off it
    'tilted_plane_five',             # five axes in a tilted plane, two off it
    'parallel_pair',                 # a redundant (parallel) pair added to a pyramid
    'antiparallel_pair',             # a wheel mounted opposite another
    'parallel_pair_in_plane',        # a parallel pair inside a coplanar triple
    'two_planes',                    # two disjoint coplanar triples (xy and yz planes)
    'planes_sharing_an_axis',        # xy and xz coplanar sets sharing the x axis
    'three_redundant_pairs',         # +-x, +-y, +-z pairs: the envelope is a box
    'triple_parallel',               # three wheels on one line, one reversed
    'pyramid_with_in_plane_wheels',  # in-plane extras and an antiparallel wheel on a pyramid
    'all_but_one_coplanar',          # five wheels in a plane, one off it
]


def check_against_lp(array, kind, hs):
    """Assert the L-inf allocation of every command against the LP."""
    alloc = LinfAllocator(array, kind)
    lim = array.limits(kind)
    got = alloc.allocate(hs)
    for r, h in enumerate(hs):
        t, _ = lp_minimax(array.W, lim, h)
        assert np.linalg.norm(array.W @ got.values[r] - h) <= EXACT_RTOL * np.linalg.norm(h)
        # the largest wheel fraction is the LP optimum, and it is the reported utilization
        peak = np.max(np.abs(got.values[r]) / lim)
        assert peak == pytest.approx(t, rel=LP_RTOL), (r, h, got.utilization[r])
        assert got.peak_fraction[r] == pytest.approx(peak, rel=1e-14)
        assert got.utilization[r] == pytest.approx(t, rel=LP_RTOL), (r, h)
    np.testing.assert_allclose(got.achieved, hs, rtol=0, atol=EXACT_RTOL * np.abs(hs).max())
    # never worse than the L2 law or a blend of both
    l2 = L2Allocator(array, kind).allocate(hs).peak_fraction
    blend = BlendAllocator(array, 0.3, kind).allocate(hs).peak_fraction
    assert np.all(got.peak_fraction <= l2 * (1 + 1e-12))
    assert np.all(got.peak_fraction <= blend * (1 + 1e-12))


# ---------------------------------------------------------------- optimum
@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('n, seed', [
    (3, 1),    # three wheels: the unique solution W^-1 H
    (4, 2),    # the usual redundant array
    (5, 3),    # five
    (6, 4),    # six (Swift/JWST size)
    (7, 5),    # seven
    (8, 6),    # eight
    (9, 7),    # nine
    (10, 8),   # ten
    (11, 9),   # eleven
    (12, 10),  # twelve: 66 facet pairs
])
def test_random_arrays_match_lp(n, seed, kind):
    array = random_array(n, seed)
    check_against_lp(array, kind, commands(array, kind, 12, seed + 50))


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('name', DEFECTIVE)
def test_defective_arrays_match_lp(name, kind):
    array = defective_array(name, seed=len(name))
    assert array.is_defective()
    check_against_lp(array, kind, commands(array, kind, 12, len(name) + 7))


def nearly_defective_axes(flaw, eps):
    """Return axes that miss a defect by a small angle eps [rad] (a mounting error)."""
    if flaw == 'coplanar':
        # a third wheel eps off the plane of the first two
        return [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, eps], [0.3, -0.5, 0.8]]
    # a redundant pair eps apart
    return [[1.0, 0.0, 0.0], [1.0, eps, 2 * eps], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0],
            [0.5, 0.5, 0.7]]


@pytest.mark.parametrize('flaw, eps', [
    ('coplanar', 1e-3),   # 1 mrad off the plane of two others: clearly non-defective
    ('coplanar', 1e-5),   # 7 urad (sine 1e-5 / sqrt 2), above RESOLUTION_SINE
    ('coplanar', 2e-6),   # 1.4 urad, just above RESOLUTION_SINE
    ('parallel', 1e-5),   # a redundant pair 22 urad apart
    ('parallel', 1e-4),   # a redundant pair 0.2 mrad apart
])
def test_nearly_defective_axes_match_lp(flaw, eps):
    # resolved (every sine >= RESOLUTION_SINE), not defective at the core's own tolerance,
    # so the allocation must be the exact minimax
    array = WheelArray(nearly_defective_axes(flaw, eps))
    assert not array.is_defective()
    hs = np.vstack([[-0.4, -1.2, 1.7], [2.4, -3.0, -0.8], commands(array, 'momentum', 15, 99)])
    check_against_lp(array, 'momentum', hs)


@pytest.mark.parametrize('flaw, eps', [
    ('coplanar', 1e-6),   # sine 7e-7: in the refused band [DEFECT_SINE, RESOLUTION_SINE)
    ('coplanar', 1e-8),   # 7 nrad (accepted, W h would miss H by up to 53 %)
    ('parallel', 1e-7),   # a pair 0.2 urad apart
    ('parallel', 1e-9),   # 2 nrad (a zero command would fail in minimax.py)
])
def test_unresolved_axes_are_refused(flaw, eps):
    with pytest.raises(ValueError, match=r'at least 1e-06 rad'):
        WheelArray(nearly_defective_axes(flaw, eps))


# ---------------------------------------------------------------- batch and fast paths
ARRAYS = [
    ('random', 6),                        # a random six-wheel array
    ('random', 10),                       # a random ten-wheel array
    ('defective', 'xy_plane_four'),       # coplanar set: two-level recursion
    ('defective', 'parallel_pair_in_plane'),  # three levels (plane, then line)
    ('defective', 'three_redundant_pairs'),   # every facet a rectangle of pairs
]


def make(case):
    """Build a case of ARRAYS."""
    family, arg = case
    return random_array(arg, 40 + arg) if family == 'random' else defective_array(arg, 3)


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('case', ARRAYS, ids=lambda c: f'{c[0]}-{c[1]}')
def test_batch_equals_single(case, kind):
    array = make(case)
    alloc = LinfAllocator(array, kind)
    hs = commands(array, kind, 40, 5) * 1.5         # some outside the envelope
    for saturate in (False, True):
        batch = alloc.allocate(hs, saturate=saturate)
        fast = alloc.values(hs, saturate=saturate)
        np.testing.assert_allclose(fast, batch.values, rtol=0, atol=1e-13)
        np.testing.assert_allclose(allocate_linf(array, hs, kind, saturate), batch.values,
                                   rtol=0, atol=1e-13)
        for r, h in enumerate(hs):
            one = alloc.allocate(h, saturate=saturate)
            np.testing.assert_allclose(one.values, batch.values[r], rtol=0, atol=1e-13)
            np.testing.assert_allclose(alloc.values(h, saturate=saturate), one.values,
                                       rtol=0, atol=1e-13)
            np.testing.assert_allclose(one.achieved, batch.achieved[r], rtol=0, atol=1e-13)
            np.testing.assert_allclose(one.unallocated, batch.unallocated[r], rtol=0,
                                       atol=1e-13)
            assert one.utilization == pytest.approx(batch.utilization[r], rel=1e-14)
            assert one.peak_fraction == pytest.approx(batch.peak_fraction[r], rel=1e-14)
            assert one.scale == pytest.approx(batch.scale[r], rel=1e-14)
            assert np.array_equal(one.saturated, batch.saturated[r])
            assert one.facet == batch.facet[r]
            assert one.facet_side == batch.facet_side[r]
            assert np.array_equal(one.facet_pair, batch.facet_pair[r])


@pytest.mark.parametrize('case', ARRAYS + [
    ('paper', 6),   # the paper's six wheels at 35.26 deg: six facets meet on the x axis
    ('paper', 4),   # the paper's four wheels: four facets meet on the x axis
], ids=lambda c: f'{c[0]}-{c[1]}')
def test_ties_between_facets(case):
    # on an edge or a vertex several facets are active; single and batch may name different
    # ones, but each named facet must be active and the distribution must be the same
    if case[0] == 'paper':
        array = WheelArray.symmetric(case[1], 35.26438968275466)
    else:
        array = make(case)
    env = Envelope(array)
    alloc = LinfAllocator(array)
    hs = np.vstack([np.eye(3), -np.eye(3), env.vertices, 0.5 * env.vertices])
    batch = alloc.allocate(hs)
    for r, h in enumerate(hs):
        one = alloc.allocate(h)
        size = np.linalg.norm(h)
        np.testing.assert_allclose(one.values, batch.values[r], rtol=0, atol=1e-12 * size)
        assert one.utilization == pytest.approx(batch.utilization[r], rel=1e-12)
        named = [(one.facet, one.facet_side, one.facet_pair),
                 (batch.facet[r], batch.facet_side[r], batch.facet_pair[r])]
        for facet, side, (i, j) in named:
            assert side * env.w[facet] @ h == pytest.approx(one.utilization, rel=1e-12)
            if i >= 0:
                row = env.pairs.row(i, j)
                assert env.pairs.w[row] @ h == pytest.approx(one.utilization, rel=1e-12)
        # vertices: every wheel saturated, at exactly the envelope's boundary
        if 6 <= r < 6 + len(env.vertices):
            assert one.utilization == pytest.approx(1.0, rel=1e-12)
            np.testing.assert_allclose(np.abs(one.values), array.h_max, rtol=1e-12)


# ---------------------------------------------------------------- outside the envelope
OUTSIDE = [
    ('random', 4),                        # four wheels
    ('random', 7),                        # seven wheels
    ('defective', 'tilted_plane_five'),   # coplanar set
    ('defective', 'antiparallel_pair'),   # opposed pair
    ('defective', 'triple_parallel'),     # three on a line
]


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('case', OUTSIDE, ids=lambda c: f'{c[0]}-{c[1]}')
def test_outside_envelope(case, kind):
    array = make(case)
    lim = array.limits(kind)
    alloc = LinfAllocator(array, kind)
    rng = np.random.default_rng(17)
    for _ in range(6):
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        cap = lp_capacity(array.W, lim, u)
        h = u * cap * rng.uniform(1.2, 4.0)
        # unsaturated: still exact, and it says the wheels cannot do it
        raw = alloc.allocate(h)
        t, _ = lp_minimax(array.W, lim, h)
        assert raw.utilization == pytest.approx(t, rel=LP_RTOL)
        assert raw.utilization > 1.0
        assert not raw.within_envelope and raw.margin < 0
        assert raw.peak_fraction == pytest.approx(raw.utilization, rel=1e-12)
        assert np.linalg.norm(array.W @ raw.values - h) <= EXACT_RTOL * np.linalg.norm(h)
        np.testing.assert_allclose(raw.unallocated, 0.0, atol=EXACT_RTOL * np.linalg.norm(h))
        # saturated: scaled back along the command's own direction onto the boundary
        sat = alloc.allocate(h, saturate=True)
        assert sat.scale == pytest.approx(1.0 / t, rel=LP_RTOL)
        assert np.linalg.norm(sat.achieved) == pytest.approx(cap, rel=LP_RTOL)
        assert np.linalg.norm(np.cross(sat.achieved, u)) <= 1e-12 * cap
        assert sat.achieved @ u > 0
        np.testing.assert_allclose(sat.unallocated, h - sat.achieved, rtol=0, atol=1e-13 * cap)
        np.testing.assert_allclose(array.W @ sat.values, sat.achieved, rtol=0,
                                   atol=1e-12 * cap)
        assert sat.peak_fraction == pytest.approx(1.0, rel=1e-12)
        assert np.all(np.abs(sat.values) <= lim * (1 + 1e-12))
        assert np.sum(sat.saturated) >= 1
        # a command inside is left alone
        inside = alloc.allocate(0.5 * u * cap, saturate=True)
        assert inside.scale == 1.0
        np.testing.assert_allclose(inside.achieved, 0.5 * u * cap, atol=1e-12 * cap)


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('case', OUTSIDE + [
    ('random', 12),                            # twelve wheels
    ('defective', 'planes_sharing_an_axis'),   # two coplanar sets with a common wheel
], ids=lambda c: f'{c[0]}-{c[1]}')
def test_capacity_and_boundary(case, kind):
    array = make(case)
    lim = array.limits(kind)
    env = Envelope(array, kind)
    alloc = LinfAllocator(array, kind)
    dirs = np.random.default_rng(23).normal(size=(8, 3))
    caps = env.capacity(dirs)
    for u, cap in zip(dirs / np.linalg.norm(dirs, axis=1)[:, None], caps):
        assert cap == pytest.approx(lp_capacity(array.W, lim, u), rel=LP_RTOL)
        # on the boundary the utilization is exactly 1, and so is the LP optimum
        edge = alloc.allocate(cap * u)
        assert edge.utilization == pytest.approx(1.0, rel=1e-12)
        assert env.utilization(cap * u) == pytest.approx(1.0, rel=1e-12)
        assert edge.within_envelope
        assert lp_minimax(array.W, lim, cap * u)[0] == pytest.approx(1.0, rel=LP_RTOL)


# ---------------------------------------------------------------- lexicographic solution
@pytest.mark.parametrize('name, direction', [
    ('xy_plane_four', [0.05, -0.1, 1.0]),         # onto the zonogon facet of the xy wheels
    ('tilted_plane_five', [1.0, 2.0, 3.2]),       # onto the tilted plane's zonogon facet
    ('all_but_one_coplanar', [0.1, 0.05, -1.0]),  # five free wheels on the facet
    ('three_redundant_pairs', [0.2, 0.1, 1.0]),   # a box face: the x and y pairs are free
])
def test_second_level_is_minimax_too(name, direction):
    # the minimax is not unique on a zonogon facet; among the optimal distributions the
    # allocator's also minimizes the largest wheel that is not forced to the common maximum
    array = defective_array(name, seed=1)
    lim = array.h_max
    alloc = LinfAllocator(array)
    rng = np.random.default_rng(31)
    for _ in range(3):
        h = np.asarray(direction) + rng.normal(scale=0.03, size=3)
        t, _ = lp_minimax(array.W, lim, h)
        cap = t * lim * (1 + 1e-10)
        forced = []
        for k in range(array.n):
            lo = lp_extreme(array.W, cap, h, k, 1.0)
            hi = lp_extreme(array.W, cap, h, k, -1.0)
            if lo > t * lim[k] * (1 - 1e-7) or hi < -t * lim[k] * (1 - 1e-7):
                forced.append(k)
        free = [k for k in range(array.n) if k not in forced]
        assert len(free) >= 3, 'the command should hit a zonogon facet'
        # stage 2: min s s.t. W x = H, |x_k| <= t L_k (all), |x_k| <= s L_k (free)
        s, _ = lp_minimax(array.W, lim, h, cap=cap, wheels=free)
        got = alloc.allocate(h)
        assert got.utilization == pytest.approx(t, rel=LP_RTOL)
        np.testing.assert_allclose(np.abs(got.values[forced]) / lim[forced], t, rtol=1e-9)
        assert np.max(np.abs(got.values[free]) / lim[free]) == pytest.approx(s, rel=1e-7)


@pytest.mark.parametrize('case', ARRAYS + [
    ('defective', 'planes_sharing_an_axis'),    # two zonogon facet families
    ('defective', 'triple_parallel'),           # a line of three wheels
], ids=lambda c: f'{c[0]}-{c[1]}')
def test_continuity_along_a_path(case):
    # the lexicographic minimax is continuous in H: a small step never makes a jump
    array = make(case)
    alloc = LinfAllocator(array)
    theta = np.linspace(0.0, 2.0 * np.pi, 20001)
    rng = np.random.default_rng(41)
    a, b, c = np.linalg.qr(rng.normal(size=(3, 3)))[0].T
    radius = 0.8 * Envelope(array).min_capacity
    path = radius * (np.cos(theta)[:, None] * a + np.sin(theta)[:, None] * b + 0.3 * c)
    vals = alloc.values(path)
    step = np.linalg.norm(np.diff(path, axis=0), axis=1)
    jump = np.max(np.abs(np.diff(vals, axis=0)), axis=1)
    assert np.max(jump / step) < 50.0
    # the path crosses many facets, so the test sees facet changes
    facets = len(Envelope(array).normals)
    assert len(np.unique(alloc.allocate(path).facet)) >= min(4, facets)


# ---------------------------------------------------------------- nearly collinear arrays
#: Five unit axes within about 1e-3 rad of one line (relative singular values 1, 2.7e-4,
#: 1.3e-4; pair sines down to 4e-5): resolved and rank 3, but the worst conditioned arrays
#: the package accepts (found by the fuzz profile of test/property).
COLLINEAR_AXES = [
    [0.6348404524780096, -0.3286414599573069, -0.6992656081165767],
    [0.63460065178566, -0.3285968006798889, -0.6995042210995992],
    [0.6346030360633185, -0.3285541077843846, -0.6995221117857716],
    [0.6344351849592497, -0.32921648355406086, -0.6993629265567495],
    [-0.6347073728269503, 0.3285872745393103, 0.6994118628461621]]
COLLINEAR_H_MAX = [33.31561693434325, 2.0446187242368583, 54.04878744070801,
                   1.615761353069936, 25.526097914399838]
COLLINEAR_AXES_2 = [
    [0.5509867686164016, 0.7000578093649165, -0.4542385324439685],
    [-0.5499703444414901, -0.7000859632129014, 0.4554253663852869],
    [-0.5501320904749072, -0.7001726105742587, 0.4550966912990427],
    [-0.5501277237690845, -0.7001514856240398, 0.45513446883211955],
    [-0.5502951176961504, -0.699819458259006, 0.4554426520231184]]


@pytest.mark.parametrize('law', ['linf', 'blend'])
def test_a_nearly_collinear_array_delivers_the_command(law):
    # W*_f entries 1e8 times the result cancel when applied (the table itself is off by 4e-9,
    # W h = H by 1.2e-9 relative inside the envelope): one refinement step delivers it
    array = WheelArray(COLLINEAR_AXES, h_max=COLLINEAR_H_MAX)
    alloc = allocator(array, law, 'momentum', 0.3)
    rng = np.random.default_rng(7)
    d = rng.normal(size=(400, 3))
    inside = 0.9 * rng.uniform(size=400) / alloc.allocate(d).utilization
    h = np.vstack([[-0.01227177, 0.00587908, 0.02210693], d * inside[:, None]])
    got = alloc.allocate(h)
    assert np.all(got.within_envelope)
    err = np.linalg.norm(got.achieved - h, axis=1) / np.linalg.norm(h, axis=1)
    # floor: rounding the wheel values themselves (|h| up to 1e4 |H| here) costs ~5e-12
    assert err.max() <= 1e-10
    for r in range(0, h.shape[0], 37):
        vals, util, _ = alloc.single(h[r])
        assert np.linalg.norm(array.W @ vals - h[r]) <= 1e-10 * np.linalg.norm(h[r])
        np.testing.assert_allclose(vals, got.values[r], rtol=0.0,
                                   atol=1e-10 * np.abs(vals).max())
    # the refined L-inf optimum is still the LP's
    if law == 'linf':
        for r in range(6):
            t, _ = lp_minimax(array.W, array.h_max, h[r])
            assert got.peak_fraction[r] == pytest.approx(t, rel=LP_RTOL)
            assert got.utilization[r] == pytest.approx(t, rel=LP_RTOL)


def test_a_nearly_collinear_array_is_insensitive_to_an_ulp_of_its_axes():
    # one ulp of one axis may not move the result by 5.5e-9 relative (np.cross of two axes
    # 4e-5 apart tilts the facet normal out of their plane by eps / 4e-5); the exact
    # sensitivity of this array is about 4e4 per unit of axis change
    array = WheelArray(COLLINEAR_AXES_2)
    axes = array.axes.copy()
    axes[2, 0] = np.nextafter(axes[2, 0], 1.0)
    other = WheelArray(axes)
    rng = np.random.default_rng(162952785)
    c = rng.normal(size=(300, 3)) * 10.0 ** rng.uniform(-3.0, 1.3, (300, 1))
    a = allocator(array, 'linf', 'torque').allocate(c)
    b = allocator(other, 'linf', 'torque').allocate(c)
    np.testing.assert_array_equal(a.facet, b.facet)
    gap = np.abs(a.values - b.values).max(axis=1) / np.abs(a.values).max(axis=1)
    assert gap.max() <= 1e-10
