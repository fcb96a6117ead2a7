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
The bounded allocator (``allocation/bounded.py``) on its own: cases with a known answer.

- static bounds ``[-tau, tau]``: the static L-inf law (itself LP-checked), to 1e-12;
- an orthogonal triad, where u is unique (``u = s c``), and a triad with a parallel pair,
  whose minimax split of the pair is found by bisection: one-sided and zero-width boxes;
- rank-2 arrays and control axes (1 and 2 rows): the static law of the projected array;
- the edges: zero, unreachable and huge commands, bad inputs.

The LP comparisons on random arrays and states are in ``test_bounded_vs_lp.py``.
"""

from array_cases import commands, defective_array, random_array
import numpy as np
import pytest
from rw_allocator.allocation.bounded import BoundedAllocation, BoundedAllocator
from rw_allocator.allocation.laws import allocator, UTILIZATION_MAX
from rw_allocator.geometry.wheel_array import WheelArray

#: Agreement with a reference computed another way, relative.
RTOL = 1e-12

X, Y, Z = np.eye(3)

DEFECTIVE = [
    'xy_plane_four',               # a coplanar set: zonogon facets, two levels
    'tilted_plane_five',           # five coplanar axes in a tilted plane
    'parallel_pair',               # a repeated axis: a line inside a facet plane
    'antiparallel_pair',           # an opposed pair
    'parallel_pair_in_plane',      # three levels (plane, then line)
    'three_redundant_pairs',       # every facet a rectangle of pairs
    'triple_parallel',             # three wheels on one line
    'planes_sharing_an_axis',      # two coplanar sets with a common wheel
]


def arrays():
    """Yield (id, array) of the random and defective cases."""
    for n in (3, 4, 6, 8):
        yield f'random{n}', random_array(n, 20 + n)
    for name in DEFECTIVE:
        yield name, defective_array(name, seed=len(name))


CASES = list(arrays())


def rel(a, b) -> float:
    """Return |a - b| / max(|b|, tiny) (max-norm)."""
    b = np.asarray(b, dtype=float)
    return float(np.abs(np.asarray(a) - b).max() / max(np.abs(b).max(), 1e-300))


def box(rng, tau, zero_share=0.2):
    """Return a seeded random box: each side a random fraction of tau, some sides zero."""
    n = tau.size
    lo = -tau * rng.uniform(0.0, 1.0, n) * (rng.uniform(size=n) > zero_share)
    hi = tau * rng.uniform(0.0, 1.0, n) * (rng.uniform(size=n) > zero_share)
    return lo, hi


def check_physics(res: BoundedAllocation, wmat, lo, hi, tau):
    """Check the invariants of every result: box, W u = s y, fractions."""
    assert np.all(res.u >= lo) and np.all(res.u <= hi)
    scale_y = res.scale * res.command
    err = np.abs(wmat @ res.u - scale_y).max()
    assert err <= RTOL * max(np.abs(res.command).max(), 1e-300)
    assert res.peak_fraction == max(np.abs(res.u) / tau)
    assert 0.0 <= res.scale <= 1.0
    assert res.scale == (1.0 if res.utilization <= 1.0 else pytest.approx(
        1.0 / res.utilization, rel=1e-15))


# ---------------------------------------------------------------- static bounds
@pytest.mark.parametrize('path', [
    'static',      # exactly [-tau, tau]: the static law's own tables
    'general',     # lo an ulp inside -tau: stages 1-3 on the box
])
@pytest.mark.parametrize('name, array', CASES, ids=[c[0] for c in CASES])
def test_static_bounds_are_the_static_linf_law(name, array, path):
    tau = array.tau_max
    lo = -tau if path == 'static' else np.nextafter(-tau, 0.0)
    bounded = BoundedAllocator(array)
    linf = allocator(array, 'linf', 'torque')
    cs = commands(array, 'torque', 60, 3)
    ref = linf.allocate(cs, saturate=True)
    for r, c in enumerate(cs):
        res = bounded.solve(c, lo, tau)
        assert rel(res.u, ref.values[r]) <= RTOL
        assert res.utilization == pytest.approx(ref.utilization[r], rel=RTOL)
        assert res.peak_fraction == pytest.approx(ref.peak_fraction[r], rel=RTOL)
        assert res.scale == pytest.approx(ref.scale[r], rel=RTOL)
        assert res.facet == tuple(int(k) for k in ref.facet_pair[r])
        assert bounded.gauge(c, lo, tau) == res.utilization
        check_physics(res, array.W, lo, tau, tau)


def test_outside_the_static_envelope_the_limiting_wheels_are_the_facets():
    # a pyramid: outside along a facet normal, the four wheels out of the facet's plane
    # saturate (they bound the envelope there); the two in it do not
    array = WheelArray.symmetric(6, 35.26438968, tau_max=0.2)
    bounded = BoundedAllocator(array)
    linf = allocator(array, 'linf', 'torque')
    f = 0
    normal = linf.level.normals[f]
    res = bounded.solve(3.0 * normal, -array.tau_max, array.tau_max)
    in_plane = set(linf.level.free[f])
    assert res.scale < 1.0
    assert set(res.limiting) == set(range(6)) - in_plane
    for k in res.limiting:
        assert abs(res.u[k]) == pytest.approx(array.tau_max[k], rel=1e-15)


# ---------------------------------------------------------------- known answers
def triad_expected(c, lo, hi, tau):
    """Orthogonal triad: u = s c, s the largest fraction inside every box side."""
    s = 1.0
    for k in range(3):
        if c[k] > 0.0:
            s = min(s, hi[k] / c[k])
        elif c[k] < 0.0:
            s = min(s, lo[k] / c[k])
    return s, s * c


@pytest.mark.parametrize('kind', [
    'random',          # both sides random
    'one_sided',       # lo = 0 or hi = 0 (a wheel at its momentum limit)
    'zero_width',      # lo = hi = 0 on one wheel
])
def test_an_orthogonal_triad_gives_the_unique_answer(kind):
    tau = np.array([0.1, 0.2, 0.3])
    array = WheelArray(np.eye(3), tau_max=tau)
    bounded = BoundedAllocator(array)
    rng = np.random.default_rng(11)
    for _ in range(200):
        c = rng.normal(size=3) * 0.2
        lo, hi = box(rng, tau, zero_share=0.0)
        if kind == 'one_sided':
            lo[rng.uniform(size=3) < 0.5] = 0.0
            hi[rng.uniform(size=3) < 0.5] = 0.0
        elif kind == 'zero_width':
            k = int(rng.integers(3))
            lo[k] = hi[k] = 0.0
        s, u = triad_expected(c, lo, hi, tau)
        res = bounded.solve(c, lo, hi)
        assert res.scale == pytest.approx(s, rel=RTOL, abs=1e-300)
        np.testing.assert_allclose(res.u, u, rtol=RTOL, atol=1e-15 * np.abs(c).max())
        check_physics(res, array.W, lo, hi, tau)
        if s < 1.0:
            # the limiting wheel: the one whose side stops c (at its bound)
            stop = [k for k in range(3) if (c[k] > 0 and s == pytest.approx(hi[k] / c[k]))
                    or (c[k] < 0 and s == pytest.approx(lo[k] / c[k]))]
            assert set(stop) <= set(res.limiting)


def pair_minimax(cx, hi, tau):
    """Smallest t with min(hi, t tau) summed over a parallel pair >= cx > 0 (bisection)."""
    a, b = 0.0, float(max(hi / tau))
    for _ in range(200):
        m = 0.5 * (a + b)
        if np.minimum(hi, m * tau).sum() >= cx:
            b = m
        else:
            a = m
    return b


def test_a_parallel_pair_splits_at_its_own_minimax_under_one_sided_bounds():
    # wheels 0 and 1 both along x (a defective array): the x torque goes to the pair, the
    # minimax of the pair is its own (lexicographic), each at the extreme of B(t_x)
    tau = np.array([0.1, 0.3, 0.2, 0.2])
    array = WheelArray([X, X, Y, Z], tau_max=tau)
    bounded = BoundedAllocator(array)
    rng = np.random.default_rng(5)
    for _ in range(100):
        lo, hi = box(rng, tau, zero_share=0.0)
        lo[:2] = 0.0                                 # the pair can only push +x
        c = np.array([rng.uniform(0.05, 0.9), *rng.normal(size=2) * 0.02])
        c[0] *= hi[0] + hi[1]                        # inside along x
        res = bounded.solve(c, lo, hi)
        check_physics(res, array.W, lo, hi, tau)
        if res.scale < 1.0:
            continue
        tx = pair_minimax(c[0], hi[:2], tau[:2])
        np.testing.assert_allclose(res.u[:2], np.minimum(hi[:2], tx * tau[:2]), rtol=1e-12)
        assert res.peak_fraction == pytest.approx(
            max(tx, abs(c[1]) / tau[2], abs(c[2]) / tau[3]), rel=1e-12)


def test_zero_width_boxes_everywhere_deliver_nothing_and_say_who():
    array = random_array(5, 3)
    bounded = BoundedAllocator(array)
    zero = np.zeros(5)
    res = bounded.solve(np.array([0.1, -0.2, 0.05]), zero, zero)
    assert res.scale == 0.0 and res.utilization == UTILIZATION_MAX
    np.testing.assert_array_equal(res.u, zero)
    assert res.limiting and set(res.limiting) <= set(range(5))
    assert bounded.gauge(np.array([0.1, -0.2, 0.05]), zero, zero) == UTILIZATION_MAX


def test_a_direction_the_box_cannot_act_in_scales_to_zero():
    # orthogonal triad, hi_z = 0: +z is out of reach (no rounding-level s > 0)
    tau = np.full(3, 0.2)
    bounded = BoundedAllocator(WheelArray(np.eye(3), tau_max=tau))
    lo, hi = -tau, np.array([0.2, 0.2, 0.0])
    res = bounded.solve(np.array([0.01, 0.02, 0.1]), lo, hi)
    assert res.scale == 0.0 and res.limiting == (2,)
    # in the plane z = 0 the same box delivers everything
    res = bounded.solve(np.array([0.01, 0.02, 0.0]), lo, hi)
    assert res.scale == 1.0
    np.testing.assert_allclose(res.u, [0.01, 0.02, 0.0], rtol=RTOL)


# ---------------------------------------------------------------- rank 2, control axes
def projected_reference(array, rows, c):
    """Return the static L-inf of the array projected on the control rows: u = v / gain."""
    proj = rows.T @ rows
    pa = array.axes @ proj
    gain = np.linalg.norm(pa, axis=1)
    keep = gain > 1e-7
    sub = WheelArray(pa[keep] / gain[keep, None], tau_max=array.tau_max[keep] * gain[keep],
                     allow_rank_deficient=True)
    v = allocator(sub, 'linf', 'torque').allocate(proj @ c, saturate=True)
    u = np.zeros(array.n)
    u[keep] = v.values / gain[keep]
    return u, float(v.utilization)


@pytest.mark.parametrize('rows', [
    [[0.0, 0.0, 1.0]],                          # one body axis
    [[0.3, -0.4, 0.8]],                         # one tilted axis (not unit: normalized)
    [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]],         # two body axes
    [[1.0, 1.0, 0.0], [0.2, -0.3, 1.0]],        # two non-orthogonal rows
])
def test_control_axes_allocate_the_controlled_part_only(rows):
    array = random_array(6, 4)
    tau = array.tau_max
    bounded = BoundedAllocator(array, np.array(rows))
    q, _ = np.linalg.qr(np.array(rows, dtype=float).T)
    c_rows = q.T                                 # orthonormal rows of the same span
    rng = np.random.default_rng(2)
    for c in rng.normal(size=(40, 3)) * 0.3:
        res = bounded.solve(c, -tau, tau)
        u_ref, util = projected_reference(array, c_rows, c)
        assert rel(res.u, u_ref) <= 1e-11
        assert res.utilization == pytest.approx(util, rel=1e-12)
        np.testing.assert_allclose(res.command, c_rows.T @ c_rows @ c, rtol=0,
                                   atol=1e-15 * np.abs(c).max())
        ach = c_rows @ array.W @ res.u
        np.testing.assert_allclose(ach, res.scale * c_rows @ c, rtol=0,
                                   atol=RTOL * np.abs(c_rows @ c).max())
        # with bounds: the constraint and the box hold
        lo, hi = box(rng, tau)
        res = bounded.solve(c, lo, hi)
        assert np.all(res.u >= lo) and np.all(res.u <= hi)
        np.testing.assert_allclose(c_rows @ array.W @ res.u, res.scale * c_rows @ c,
                                   rtol=0, atol=RTOL * np.abs(c_rows @ c).max())


def test_wheels_perpendicular_to_every_control_axis_stay_at_zero():
    # control z only: the x and y wheels do nothing, the two z-ish wheels take c_z
    tau = np.full(4, 0.2)
    array = WheelArray([X, Y, [0.0, 0.6, 0.8], Z], tau_max=tau)
    bounded = BoundedAllocator(array, [[0.0, 0.0, 1.0]])
    res = bounded.solve(np.array([0.3, -0.4, 0.1]), -tau, tau)
    assert res.u[0] == 0.0 and res.u[1] == 0.0
    assert (array.W @ res.u)[2] == pytest.approx(0.1, rel=RTOL)
    np.testing.assert_allclose(res.command, [0.0, 0.0, 0.1], rtol=0, atol=1e-17)


def test_l2_is_the_minimum_norm_solution_of_the_controlled_rows():
    # Basilisk rwMotorTorque: u = (C W)^T (C W (C W)^T)^-1 C c (sign-adapted)
    array = random_array(5, 8)
    rng = np.random.default_rng(4)
    for rows in ([[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], None):
        c_mat = np.eye(3) if rows is None else np.array(rows)
        cw = c_mat @ array.W
        bounded = BoundedAllocator(array, rows)
        for c in rng.normal(size=(10, 3)):
            expected = cw.T @ np.linalg.solve(cw @ cw.T, c_mat @ c)
            np.testing.assert_allclose(bounded.l2(c), expected, rtol=1e-12, atol=1e-15)


def test_a_rank_two_array_allocates_the_reachable_part():
    tau = np.array([0.1, 0.2, 0.15, 0.3])
    axes = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.6, 0.8, 0.0], [-0.8, 0.6, 0.0]]
    array = WheelArray(axes, tau_max=tau, allow_rank_deficient=True)
    bounded = BoundedAllocator(array)
    linf = allocator(array, 'linf', 'torque')
    rng = np.random.default_rng(9)
    for c in rng.normal(size=(50, 3)) * 0.3:
        ref = linf.allocate(c, saturate=True)
        res = bounded.solve(c, -tau, tau)
        assert rel(res.u, ref.values) <= RTOL
        assert res.command[2] == 0.0
        assert res.facet == (-1, -1)                 # no parallelogram facets in a plane
        lo, hi = box(rng, tau)
        check_physics(bounded.solve(c, lo, hi), array.W, lo, hi, tau)


def test_a_nearly_collinear_array_refines_its_facets():
    # facet maps 1e4 times the result cancel, which leaves W u = y off by 1e-9 relative inside
    # the envelope; one refinement step on the facet brings it to the rounding of u
    axes = [[0.6348404524780096, -0.3286414599573069, -0.6992656081165767],
            [0.63460065178566, -0.3285968006798889, -0.6995042210995992],
            [0.6346030360633185, -0.3285541077843846, -0.6995221117857716],
            [0.6344351849592497, -0.32921648355406086, -0.6993629265567495],
            [-0.6347073728269503, 0.3285872745393103, 0.6994118628461621]]
    array = WheelArray(axes, tau_max=np.linspace(0.1, 0.3, 5))
    tau = array.tau_max
    bounded = BoundedAllocator(array)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(300):
        d = rng.normal(size=3)
        lo, hi = -tau * rng.uniform(0.2, 1, 5), tau * rng.uniform(0.2, 1, 5)
        c = d * rng.uniform(0.1, 0.95) / bounded.gauge(d, lo, hi)
        res = bounded.solve(c, lo, hi)
        assert res.scale == 1.0
        worst = max(worst, np.linalg.norm(array.W @ res.u - c) / np.linalg.norm(c))
    assert worst <= 1e-11


# ---------------------------------------------------------------- edges and inputs
def test_zero_and_huge_commands():
    array = random_array(6, 1)
    tau = array.tau_max
    bounded = BoundedAllocator(array)
    res = bounded.solve(np.zeros(3), -tau, tau)
    assert res.scale == 1.0 and res.utilization == 0.0 and res.facet == (-1, -1)
    np.testing.assert_array_equal(res.u, np.zeros(6))
    d = np.array([0.3, -0.5, 0.8])
    unit = bounded.solve(d, -tau, tau)
    huge = bounded.solve(d * 1e200, -tau, tau)
    assert huge.utilization == pytest.approx(unit.utilization * 1e200, rel=1e-12)
    np.testing.assert_allclose(huge.u, bounded.solve(d * 10.0 / unit.utilization, -tau,
                                                     tau).u, rtol=1e-12)
    # a command beyond HUGE under an active box: the gauge is taken on the command itself, not
    # on the scaled-down one (inside, no limiting rows) scaled back above 1
    lo, hi = -0.5 * tau, 0.8 * tau
    unit = bounded.solve(d, lo, hi)
    huge = bounded.solve(d * 1e200, lo, hi)
    assert huge.utilization == pytest.approx(unit.utilization * 1e200, rel=1e-12)
    assert huge.limiting and huge.limiting == bounded.solve(d * 1e3, lo, hi).limiting
    np.testing.assert_allclose(huge.u, bounded.solve(d * 1e3, lo, hi).u, rtol=1e-12)
    check_physics(huge, array.W, lo, hi, tau)


@pytest.mark.parametrize('c, lo, hi, match', [
    ([1.0, 2.0], None, None, r'c must have shape \(3,\)'),               # short command
    (None, np.zeros(5), None, r'lo, hi shape \(4,\)'),                   # wrong wheel count
    (None, None, -np.ones(4), r'hi must be finite and >= 0 \[N m\], wheel\(s\) \[0, 1, 2'),
    (None, np.array([-1.0, 0.1, -1.0, -1.0]), None, r'lo must be .* wheel\(s\) \[1\]'),
    ([np.nan, 0.0, 0.0], None, None, r'c must be finite'),              # NaN command
    (None, np.array([-np.inf, -1.0, -1.0, -1.0]), None, r'lo must be finite'),
    (None, None, np.array([1.0, np.inf, 1.0, 1.0]), r'hi must be finite.*\[1\]'),
    (['a', 0.0, 0.0], None, None, r'must be numbers'),                  # not numbers
])
def test_bad_inputs_are_refused_by_name(c, lo, hi, match):
    bounded = BoundedAllocator(WheelArray.symmetric(4, 30.0))
    c = np.array([0.1, 0.2, 0.3]) if c is None else c
    lo = -np.ones(4) if lo is None else lo
    hi = np.ones(4) if hi is None else hi
    with pytest.raises(ValueError, match=match):
        bounded.solve(c, lo, hi)
    with pytest.raises(ValueError, match=match):
        bounded.gauge(c, lo, hi)


@pytest.mark.parametrize('rows, match', [
    ([1.0, 0.0, 0.0], r'shape \(m, 3\) with m in 1..3, got shape \(3,\)'),    # flat
    (np.zeros((4, 3)), r'got shape \(4, 3\)'),                                 # four rows
    ([[1.0, 0.0, 0.0], [2.0, 0.0, 0.0]], r'linearly independent'),            # dependent
    ([[np.nan, 0.0, 1.0]], r'control_axes must be finite'),
    ([[1.0, 0.0, 1e-9]], r'at least 1e-06 out of it: wheel\(s\) \[2\]'),      # z wheel grazes
])
def test_bad_control_axes_are_refused(rows, match):
    with pytest.raises(ValueError, match=match):
        BoundedAllocator(WheelArray(np.eye(3)), rows)


def test_three_control_axes_are_the_body_axes():
    array = random_array(5, 6)
    tau = array.tau_max
    rows = np.linalg.qr(np.random.default_rng(1).normal(size=(3, 3)))[0]
    a, b = BoundedAllocator(array), BoundedAllocator(array, rows)
    c = np.array([0.1, -0.05, 0.2])
    np.testing.assert_array_equal(a.solve(c, -tau, tau).u, b.solve(c, -tau, tau).u)
