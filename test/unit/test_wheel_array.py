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
WheelArray: construction, validation at the edge, the paper's matrices, failures, rank loss.

Bad input raises ValueError naming the field; several problems are gathered into one message.
The symmetric arrays are compared with the printed matrices of Eqs. 23, 28 and 34. Rank-deficient
arrays (allowed explicitly) are checked against an LP (scipy HiGHS) on the projected command.
"""

import math

from array_cases import defective_axes
from lp_truth import lp_minimax
import numpy as np
import pytest
from rw_allocator import BlendAllocator, L2Allocator, LinfAllocator, WheelArray
from rw_allocator.allocation.envelope import Envelope

TETRA = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 1.0]]


# ---------------------------------------------------------------- bad input
@pytest.mark.parametrize('kwargs, match', [
    # a NaN component
    ({'axes': [[1, 0, 0], [0, np.nan, 1], [0, 0, 1], [1, 1, 1]]}, r'axes must be finite.*\[1\]'),
    # an infinite component
    ({'axes': [[1, 0, 0], [0, 1, 0], [np.inf, 0, 1], [1, 1, 1]]}, r'axes must be finite.*\[2\]'),
    # a zero-length axis
    ({'axes': [[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]]}, r'axes must have non-zero length'),
    # two wheels
    ({'axes': [[1, 0, 0], [0, 1, 0]]}, r'axes must have at least 3 wheels'),
    # no wheels at all
    ({'axes': np.zeros((0, 3))}, r'axes must have at least 3 wheels.*got 0'),
    # four axes in the xy plane: no torque about z
    ({'axes': [[1, 0, 0], [0, 1, 0], [1, 1, 0], [1, -1, 0]]}, r'axes must span 3-D.*rank 2'),
    # three parallel axes: rank 1
    ({'axes': [[1, 0, 0], [2, 0, 0], [-1, 0, 0]]}, r'axes must span 3-D.*rank 1'),
    # a negative momentum limit
    ({'axes': TETRA, 'h_max': [1, 1, -1, 1]}, r'h_max must be finite and > 0.*\[2\]'),
    # a zero momentum limit
    ({'axes': TETRA, 'h_max': 0.0}, r'h_max must be finite and > 0'),
    # a NaN torque limit
    ({'axes': TETRA, 'tau_max': [0.1, np.nan, 0.1, 0.1]}, r'tau_max must be finite and > 0'),
    # an infinite torque limit
    ({'axes': TETRA, 'tau_max': np.inf}, r'tau_max must be finite and > 0'),
    # three momentum limits for four wheels
    ({'axes': TETRA, 'h_max': [1, 1, 1]}, r'h_max must have 1 or 4 values.*got 3'),
    # five torque limits for four wheels
    ({'axes': TETRA, 'tau_max': [1, 1, 1, 1, 1]}, r'tau_max must have 1 or 4 values.*got 5'),
    # a repeated name
    ({'axes': TETRA, 'names': ['a', 'b', 'a', 'c']}, r"names must be unique.*'a'"),
    # too few names
    ({'axes': TETRA, 'names': ['a', 'b']}, r'names must have 4 entries.*got 2'),
    # rows of two components
    ({'axes': [[1, 0], [0, 1], [1, 1]]}, r'axes must have shape \(n, 3\).*\(3, 2\)'),
    # a flat list that is not a multiple of 3
    ({'axes': [1, 0, 0, 0, 1, 0, 0, 0]}, r'axes must have shape \(n, 3\).*\(8,\)'),
    # a 3-D block
    ({'axes': np.ones((2, 3, 3))}, r'axes must have shape \(n, 3\)'),
    # not numbers
    ({'axes': [['a', 'b', 'c']] * 3}, r'axes must be numbers'),
])
def test_bad_input_names_the_field(kwargs, match):
    with pytest.raises(ValueError, match=match):
        WheelArray(**kwargs)


def test_every_problem_in_one_message():
    axes = [[1, 0, 0], [0, 1, np.nan], [0, 0, 0], [1, 1, 1]]
    with pytest.raises(ValueError, match='invalid wheel array') as err:
        WheelArray(axes, h_max=[1, -2, 1, 1], tau_max=[0.1, 0.1], names=['a', 'a', 'b', 'c'])
    text = str(err.value)
    for field in ('axes must be finite', 'axes must have non-zero length',
                  'h_max must be finite and > 0', 'tau_max must have 1 or 4 values',
                  'names must be unique'):
        assert field in text, field
    assert text.count(';') == 4


@pytest.mark.parametrize('call, match', [
    # fewer than three wheels
    (lambda: WheelArray.symmetric(2, 30.0), r'n \(symmetric count\) must be an integer >= 3'),
    # a float count
    (lambda: WheelArray.symmetric(4.0, 30.0), r'n \(symmetric count\)'),
    # a boolean count
    (lambda: WheelArray.symmetric(True, 30.0), r'n \(symmetric count\)'),
    # elevation 90 deg: every axis on the symmetry axis
    (lambda: WheelArray.symmetric(4, 90.0), r'elevation_deg must be finite and in \(-90, 90\)'),
    # a NaN elevation
    (lambda: WheelArray.symmetric(4, float('nan')), r'elevation_deg must be finite'),
    # not a number
    (lambda: WheelArray.symmetric(4, 'steep'), r'elevation_deg must be a number'),
    # elevation 0: all axes in one plane
    (lambda: WheelArray.symmetric(6, 0.0), r'elevation_deg must be non-zero.*rank 2'),
    # no such symmetry axis
    (lambda: WheelArray.symmetric(4, 30.0, axis='w'), r'axis \(symmetry axis\) must be one of'),
    # bad limits pass through to the constructor
    (lambda: WheelArray.symmetric(4, 30.0, h_max=-1.0), r'h_max must be finite and > 0'),
])
def test_symmetric_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call()


@pytest.mark.parametrize('call, match', [
    # unknown wheel name
    (lambda a: a.without('rw9'), r"unknown wheel name 'rw9'"),
    # index out of range
    (lambda a: a.without(6), r'wheel index must be in 0\.\.5, got 6'),
    # negative index
    (lambda a: a.without(-1), r'wheel index must be in 0\.\.5'),
    # four failed wheels leave two: not allowed by default
    (lambda a: a.without([0, 1, 2, 3]), r'axes must have at least 3 wheels'),
    # an unknown envelope kind
    (lambda a: Envelope(a, 'power'), r"kind must be 'momentum' or 'torque'"),
    # a command of the wrong shape
    (lambda a: LinfAllocator(a).allocate([1.0, 2.0]), r'command must have shape'),
    # a NaN command
    (lambda a: LinfAllocator(a).allocate([1.0, np.nan, 0.0]), r'command must be finite'),
    # a blend factor outside [0, 1]
    (lambda a: BlendAllocator(a, 1.5), r'blend k must be a number in \[0, 1\]'),
])
def test_operations_bad_input(call, match):
    with pytest.raises(ValueError, match=match):
        call(WheelArray.symmetric(6, 30.0))


# ---------------------------------------------------------------- construction
def test_axes_are_normalized():
    rng = np.random.default_rng(2)
    unit = rng.normal(size=(5, 3))
    unit /= np.linalg.norm(unit, axis=1)[:, None]
    scaled = unit * np.array([2.5, 1e-3, 1e3, 0.7, 42.0])[:, None]
    array = WheelArray(scaled, h_max=[1, 2, 3, 4, 5])
    np.testing.assert_allclose(array.axes, unit, atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(array.axes, axis=1), 1.0, atol=1e-15)
    np.testing.assert_array_equal(array.W, array.axes.T)
    ref = WheelArray(unit, h_max=[1, 2, 3, 4, 5])
    hs = rng.normal(size=(20, 3))
    np.testing.assert_allclose(LinfAllocator(array).values(hs), LinfAllocator(ref).values(hs),
                               atol=1e-13)
    # a flat list of 3 n numbers is read as n rows
    np.testing.assert_array_equal(WheelArray(scaled.ravel()).axes, WheelArray(scaled).axes)


def test_limits_names_and_immutability():
    array = WheelArray(TETRA, h_max=0.2, tau_max=[0.01, 0.02, 0.03, 0.04])
    np.testing.assert_array_equal(array.h_max, np.full(4, 0.2))
    np.testing.assert_array_equal(array.tau_max, [0.01, 0.02, 0.03, 0.04])
    np.testing.assert_array_equal(array.limits('momentum'), array.h_max)
    np.testing.assert_array_equal(array.limits('torque'), array.tau_max)
    assert array.names == ('rw1', 'rw2', 'rw3', 'rw4')
    assert array.n == 4 and array.rank == 3
    for field in (array.axes, array.h_max, array.tau_max):
        with pytest.raises(ValueError):
            field[0] = 5.0
    named = WheelArray(TETRA, names=['x', 'y', 'z', 'skew'])
    assert named.names == ('x', 'y', 'z', 'skew')
    assert named.index('skew') == 3


def paper_matrix(n, s, c):
    """Return the printed W of Eq. 23 (n = 3), 28 (n = 4) or 34 (n = 6)."""
    r3 = math.sqrt(3.0)
    if n == 3:
        return np.array([[s, s, s], [0, r3 / 2 * c, -r3 / 2 * c], [c, -c / 2, -c / 2]])
    if n == 4:
        return np.array([[s, s, s, s], [0, c, 0, -c], [c, 0, -c, 0]])
    return np.array([[s] * 6,
                     [0, r3 / 2 * c, r3 / 2 * c, 0, -r3 / 2 * c, -r3 / 2 * c],
                     [c, c / 2, -c / 2, -c, -c / 2, c / 2]])


@pytest.mark.parametrize('n', [
    3,  # Eq. 23
    4,  # Eq. 28
    6,  # Eq. 34
])
@pytest.mark.parametrize('eta', [
    10.0,                                           # shallow
    30.0,                                           # JWST
    math.degrees(math.asin(1 / math.sqrt(3))),      # the paper's 35.26 deg
    72.5,                                           # steep
    -20.0,                                          # below the plane
])
def test_symmetric_reproduces_printed_matrices(n, eta):
    s, c = math.sin(math.radians(eta)), math.cos(math.radians(eta))
    expect = paper_matrix(n, s, c)
    x = WheelArray.symmetric(n, eta)
    np.testing.assert_allclose(x.W, expect, rtol=0, atol=1e-15)
    # the other symmetry axes are the cyclic permutations (a proper rotation)
    z = WheelArray.symmetric(n, eta, axis='z')
    y = WheelArray.symmetric(n, eta, axis='y')
    np.testing.assert_allclose(z.W, expect[[1, 2, 0]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(y.W, expect[[2, 0, 1]], rtol=0, atol=1e-15)
    np.testing.assert_allclose(z.W[2], s, atol=1e-16)
    # a rotation changes neither the envelope's size nor its structure
    ex, ez = Envelope(x), Envelope(z)
    assert ez.min_capacity == pytest.approx(ex.min_capacity, rel=1e-13)
    assert ez.structure() == ex.structure()
    np.testing.assert_allclose(np.sort(ez.distances), np.sort(ex.distances), rtol=1e-13)


def test_symmetric_limits_and_names():
    array = WheelArray.symmetric(4, 30.0, h_max=[1, 2, 3, 4], tau_max=0.1,
                                 names=['a', 'b', 'c', 'd'])
    np.testing.assert_array_equal(array.h_max, [1, 2, 3, 4])
    np.testing.assert_array_equal(array.tau_max, np.full(4, 0.1))
    assert array.names == ('a', 'b', 'c', 'd')


# ---------------------------------------------------------------- failed wheels
def test_without_by_index_and_by_name():
    full = WheelArray.symmetric(6, 30.0, h_max=[1, 2, 3, 4, 5, 6], tau_max=0.5)
    by_index = full.without(5)
    by_name = full.without('rw6')
    assert by_index == by_name
    assert by_index.names == ('rw1', 'rw2', 'rw3', 'rw4', 'rw5')
    np.testing.assert_array_equal(by_index.axes, full.axes[:5])
    np.testing.assert_array_equal(by_index.h_max, [1, 2, 3, 4, 5])
    # the paper's five-wheel matrix: Eq. 34 without its sixth column
    s, c = math.sin(math.radians(30.0)), math.cos(math.radians(30.0))
    np.testing.assert_allclose(by_index.W, paper_matrix(6, s, c)[:, :5], atol=1e-15)
    # several at once, mixing names and indices; the order of the rest is kept
    two = full.without(['rw2', 4])
    assert two.names == ('rw1', 'rw3', 'rw4', 'rw6')
    np.testing.assert_array_equal(two.h_max, [1, 3, 4, 6])
    np.testing.assert_array_equal(two.axes, full.axes[[0, 2, 3, 5]])
    # the original is untouched
    assert full.n == 6


# ---------------------------------------------------------------- rank-deficient arrays
def xy_plane(n):
    """Return n unit axes spread in the xy plane."""
    phi = np.linspace(0.0, np.pi, n, endpoint=False) + 0.2
    return np.column_stack([np.cos(phi), np.sin(phi), np.zeros(n)])


RANK_DEFICIENT = [
    # four wheels in the xy plane: rank 2, z lost
    (xy_plane(4), [0.5, 1.0, 1.5, 2.0], 2),
    # the paper's six azimuths at eta = 0 (all in the yz plane): rank 2, x lost
    (WheelArray.symmetric(6, 1.0).axes * [0, 1, 1], [1.0] * 6, 2),
    # three wheels on the x axis, one reversed: rank 1
    ([[1, 0, 0], [1, 0, 0], [-1, 0, 0]], [1.0, 2.0, 0.5], 1),
    # two wheels left of a pyramid: rank 2
    (WheelArray.symmetric(4, 35.0).axes[:2], [1.0, 1.5], 2),
    # one wheel left: rank 1
    ([[0.0, 0.6, 0.8]], [2.0], 1),
]


@pytest.mark.parametrize('axes, limits, rank', RANK_DEFICIENT)
def test_rank_deficient_allowed_and_exact_on_span(axes, limits, rank):
    limits = np.asarray(limits, dtype=float)
    with pytest.raises(ValueError, match=r'axes must (span 3-D|have at least 3 wheels)'):
        WheelArray(axes, h_max=limits)
    array = WheelArray(axes, h_max=limits, allow_rank_deficient=True)
    assert array.rank == rank
    with pytest.raises(ValueError, match=r'an envelope needs axes that span 3-D'):
        Envelope(array)
    alloc = LinfAllocator(array)
    lost = alloc.lost_axes
    # the lost axes: orthonormal, perpendicular to every wheel, 3 - rank of them
    assert lost.shape == (3 - rank, 3)
    np.testing.assert_allclose(lost @ lost.T, np.eye(3 - rank), atol=1e-14)
    np.testing.assert_allclose(array.axes @ lost.T, 0.0, atol=1e-14)
    proj = np.eye(3) - lost.T @ lost
    rng = np.random.default_rng(9)
    for h in rng.normal(size=(10, 3)) * np.sum(limits) / 3:
        reach = proj @ h
        got = alloc.allocate(h)
        t, _ = lp_minimax(array.W, limits, reach)
        assert got.utilization == pytest.approx(t, rel=1e-9)
        assert got.peak_fraction == pytest.approx(t, rel=1e-9)
        np.testing.assert_allclose(array.W @ got.values, reach, atol=1e-12 * np.linalg.norm(h))
        np.testing.assert_allclose(got.achieved, reach, atol=1e-12 * np.linalg.norm(h))
        # what cannot be produced is reported: exactly the out-of-span part
        np.testing.assert_allclose(got.unallocated, h - reach, atol=1e-12 * np.linalg.norm(h))
        np.testing.assert_allclose(got.unallocated, lost.T @ (lost @ h), atol=1e-12 * abs(h).max())
        # the fast path agrees
        np.testing.assert_allclose(alloc.values(h), got.values, atol=1e-13)
        # L-inf is never worse than L2
        assert got.peak_fraction <= L2Allocator(array).allocate(h).peak_fraction * (1 + 1e-12)
        # saturating keeps the reachable direction and stops on the boundary
        sat = alloc.allocate(h, saturate=True)
        if t > 1.0:
            np.testing.assert_allclose(sat.achieved, reach / t, atol=1e-9 * np.linalg.norm(h))
            assert sat.peak_fraction == pytest.approx(1.0, rel=1e-12)
        np.testing.assert_allclose(sat.unallocated, h - sat.achieved, atol=1e-13 * abs(h).max())


def test_without_may_leave_a_rank_deficient_array():
    full = WheelArray.symmetric(4, 35.0)
    with pytest.raises(ValueError, match=r'axes must have at least 3 wheels'):
        full.without([1, 3])
    pair = full.without([1, 3], allow_rank_deficient=True)
    assert pair.n == 2 and pair.rank == 2
    assert pair.names == ('rw1', 'rw3')


@pytest.mark.parametrize('axes, defective', [
    # the paper's non-defective pyramid
    (WheelArray.symmetric(4, 35.0).axes, False),
    # a coplanar triple
    ([[1, 0, 0], [0, 1, 0], [1, 1, 0], [0, 0, 1]], True),
    # a parallel pair
    ([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 2]], True),
    # an antiparallel pair
    ([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1]], True),
    # a triple 1 mrad off coplanar
    ([[1, 0, 0], [0, 1, 0], [1, 1, 1e-3], [0, 0, 1]], False),
])
def test_is_defective(axes, defective):
    assert WheelArray(axes).is_defective() == defective


# ---------------------------------------------------------------- numerical limits
@pytest.mark.parametrize('tau', [
    1e-10,   # below an absolute 1e-9 floor: every facet plane must stay
    1e-90,   # far below it, still inside [LIMIT_MIN, LIMIT_MAX]
    1e90,    # huge, still inside
])
@pytest.mark.parametrize('axes', [
    WheelArray.symmetric(6, 35.26438968).axes,      # the default array
    defective_axes('xy_plane_four'),                # a zonogon facet: recursion into a plane
    defective_axes('parallel_pair_in_plane'),       # three levels (plane, then line)
])
def test_tiny_and_huge_limits_allocate_exactly(tau, axes):
    array = WheelArray(axes, h_max=tau, tau_max=tau)
    for law in (LinfAllocator(array, 'torque'), L2Allocator(array, 'momentum')):
        assert law.level is not None and law.level.dim == 3
        c = np.array([0.09, -0.06, 0.03]) * tau
        res = law.allocate(c)
        np.testing.assert_allclose(res.achieved, c, rtol=1e-12, atol=0)
        assert 0.0 < res.utilization < 1.0


def test_symmetric_tiny_limits_keep_every_axis():
    # h_max=3e-9 keeps every axis (the rank is not taken from limit-scaled generators)
    array = WheelArray.symmetric(6, 80.0, h_max=3e-9)
    law = LinfAllocator(array, 'momentum')
    assert array.rank == 3 and law.lost_axes.shape == (0, 3)
    assert law.level.dim == 3 and law.level.normals.shape[0] == \
        LinfAllocator(WheelArray.symmetric(6, 80.0), 'momentum').level.normals.shape[0]


@pytest.mark.parametrize('kwargs, match', [
    ({'tau_max': 1e200}, r'tau_max must be in \[1e-100, 1e\+100\]'),
    ({'h_max': 1e200}, r'h_max must be in \[1e-100, 1e\+100\]'),
    ({'h_max': 1e-101}, r'h_max must be in'),
    ({'tau_max': [1.0, 1.0, 1.0, 1e-7]}, r'tau_max must not differ by more than a factor 1e\+06'),
])
def test_limits_outside_the_representable_range_are_refused(kwargs, match):
    with pytest.raises(ValueError, match=match):
        WheelArray(WheelArray.symmetric(4, 35.0).axes, **kwargs)


@pytest.mark.parametrize('axes, match', [
    # a pair 7.7e-9 rad apart is refused (a zero command would fail in minimax.py)
    ([1, 2, 3, 1.00000003, 2, 3, 1, 0, 0, 0, 1, 0, 0, 0, 1],
     r'wheel pair\(s\) \(0-based\) with their sine \[\(0, 1, '),
    # nearly coplanar (smallest relative singular value 1e-9) is not rank 3
    ([1, 0, 0, 0, 1, 0, 1, 1, 0, 1, -1, 1e-9], r'at least 1e-06 rad out of it'),
])
def test_unresolvable_geometry_is_refused_with_the_bound(axes, match):
    with pytest.raises(ValueError, match=match):
        WheelArray(np.reshape(axes, (-1, 3)))


def test_exact_defects_up_to_rounding_are_accepted():
    # parallel up to rounding (a scaled copy) and a plane of three: handled as defects
    axes = [[1, 2, 3], [2, 4, 6], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]]
    array = WheelArray(axes)
    assert array.is_defective()
    res = LinfAllocator(array, 'momentum').allocate(np.zeros(3))
    assert np.all(res.values == 0.0)


def test_axes_of_any_finite_length_are_normalized():
    # no absolute floor: rows of length 1e-200 or 1e300 are directions like any other
    array = WheelArray([[1e-200, 0, 0], [0, 1e300, 0], [0, 0, 3.0]])
    np.testing.assert_array_equal(array.axes, np.eye(3))
