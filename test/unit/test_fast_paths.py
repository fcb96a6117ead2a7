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
The one public single-command path per law, the batch paths, and what the step takes from them.

Truth: the full :meth:`allocate` result (itself checked against an LP in test_linf_vs_lp),
``numpy.linalg.pinv`` for L2, scipy's HiGHS LP for the minimax fraction of a batch, and the
defining equation ``W @ values == command``.
"""

from array_cases import commands, defective_array, random_array
from lp_truth import lp_minimax
import numpy as np
import pytest
from rw_allocator import (
    AllocationStep, BlendAllocator, Envelope, L2Allocator, LinfAllocator, WheelArray)
from rw_allocator.allocation.laws import allocator, BLOCK, clear_allocators, HUGE
import rw_allocator.control.step as step_module
from rw_allocator.control.step import StepInputs, StepSettings

KINDS = ('momentum', 'torque')

ARRAYS = [
    ('paper', 6),                             # the paper's six wheels: every facet a pair
    ('random', 7),                            # a random seven-wheel array, unequal limits
    ('random', 12),                           # F = 66 facet pairs
    ('defective', 'xy_plane_four'),           # zonogon facets: the recursive path
    ('defective', 'three_redundant_pairs'),   # every facet a rectangle of pairs
    ('rank2', 4),                             # four axes in one plane: projector path
]


def make(case):
    """Build a case of ARRAYS."""
    family, arg = case
    if family == 'paper':
        return WheelArray.symmetric(arg, 35.26438968)
    if family == 'random':
        return random_array(arg, 300 + arg)
    if family == 'rank2':
        phis = np.linspace(0.2, 2.9, arg)
        axes = np.column_stack([np.cos(phis), np.sin(phis), np.zeros(arg)])
        return WheelArray(axes, h_max=np.linspace(0.5, 1.5, arg), allow_rank_deficient=True)
    return defective_array(arg, 3)


def laws(array, kind):
    """One allocator of each law."""
    return [LinfAllocator(array, kind), L2Allocator(array, kind),
            BlendAllocator(array, 0.3, kind)]


# ---------------------------------------------------------------------- single == allocate
@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('case', ARRAYS, ids=lambda c: f'{c[0]}-{c[1]}')
def test_single_equals_full_allocate(case, kind):
    array = make(case)
    hs = commands(array, kind, 30, 8) * 1.5           # some outside the envelope
    for law in laws(array, kind):
        for saturate in (False, True):
            for h in hs:
                vals, util, pair = law.single(h, saturate)
                full = law.allocate(h, saturate)
                np.testing.assert_allclose(vals, full.values, rtol=0, atol=1e-13)
                assert util == pytest.approx(full.utilization, rel=1e-13)
                assert pair == tuple(int(k) for k in full.facet_pair)
                assert isinstance(util, float) and all(isinstance(k, int) for k in pair)
                np.testing.assert_array_equal(law.values(h, saturate), vals)


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('case', ARRAYS, ids=lambda c: f'{c[0]}-{c[1]}')
def test_single_equals_batch_row(case, kind):
    array = make(case)
    hs = commands(array, kind, 50, 9) * 1.5
    for law in laws(array, kind):
        for saturate in (False, True):
            batch = law.values(hs, saturate)
            full = law.allocate(hs, saturate)
            np.testing.assert_allclose(batch, full.values, rtol=0, atol=1e-13)
            for r, h in enumerate(hs):
                np.testing.assert_allclose(law.single(h, saturate)[0], batch[r], rtol=0,
                                           atol=1e-13)


# ---------------------------------------------------------------------- batch paths


@pytest.mark.parametrize('n, rows', [
    (6, 2 * BLOCK + 123),    # several blocks and a partial one (grouped by facet per block)
    (12, BLOCK - 1),         # one partial block, 66 facet pairs
    (24, 700),               # 276 facet pairs: 16-bit sort keys
])
def test_linf_batch_is_exact(n, rows):
    array = random_array(n, 500 + n)
    alloc = LinfAllocator(array)
    hs = commands(array, 'momentum', rows, n) * 1.3
    x = alloc.values(hs)
    np.testing.assert_allclose(x @ array.W.T, hs, rtol=0, atol=1e-12 * np.abs(hs).max())
    frac = np.max(np.abs(x) / array.h_max, axis=1)
    np.testing.assert_allclose(frac, alloc.allocate(hs).utilization, rtol=1e-12)
    for r in np.random.default_rng(n).choice(rows, 25, replace=False):
        assert frac[r] == pytest.approx(lp_minimax(array.W, array.h_max, hs[r])[0], rel=1e-9)
    sat = alloc.values(hs, saturate=True)
    util = frac
    inside = util <= 1.0
    np.testing.assert_allclose(sat[inside], x[inside], rtol=0, atol=1e-15)
    np.testing.assert_allclose(sat[~inside], x[~inside] / util[~inside, None], rtol=1e-13)


@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('case', ARRAYS, ids=lambda c: f'{c[0]}-{c[1]}')
def test_l2_batch_is_the_pseudo_inverse(case, kind):
    array = make(case)
    law = L2Allocator(array, kind)
    hs = commands(array, kind, 200, 10) * 1.5
    pinv = np.linalg.pinv(array.W)
    expect = hs @ pinv.T
    np.testing.assert_allclose(law.values(hs), expect, rtol=0, atol=1e-13)
    # saturate: each row scaled back along itself until the largest wheel fraction is 1
    peak = np.max(np.abs(expect) / array.limits(kind), axis=1)
    scaled = law.values(hs, saturate=True)
    np.testing.assert_allclose(scaled, expect / np.maximum(peak, 1.0)[:, None], rtol=0,
                               atol=1e-13)
    assert np.max(np.abs(scaled) / array.limits(kind)) <= 1.0 + 1e-15


# ---------------------------------------------------------------------- what the step takes
@pytest.mark.parametrize('law', ['linf', 'l2', 'blend'])
def test_step_feedforward_is_the_law_single_path(law):
    arr = WheelArray.symmetric(6, 35.26438968, h_max=4.0, tau_max=0.2)
    step = AllocationStep(arr, 0.02, None, StepSettings(law=law, blend_k=0.4))
    torque_law = allocator(arr, law, 'torque', 0.4)
    rng = np.random.default_rng(21)
    for _ in range(40):
        torque_B = rng.normal(size=3) * rng.uniform(0.05, 0.8)     # inside and outside
        u, _, rep = step.step(StepInputs(torque_B=torque_B))
        vals, util, pair = torque_law.single(-torque_B, saturate=True)
        np.testing.assert_array_equal(u, vals)
        assert rep.torque_utilization == util and rep.active_facet == pair


def test_step_names_importable_from_step_module():
    for name in ('AllocationStep', 'StepInputs', 'StepSettings', 'StepState', 'StepReport',
                 'StepInputError', 'SAT_NONE', 'SAT_TORQUE', 'SAT_MOMENTUM', 'SAT_DISABLED',
                 'SATURATION_NAMES', 'HUGE'):
        assert hasattr(step_module, name), name
    assert step_module.SATURATION_NAMES[step_module.SAT_MOMENTUM] == 'momentum_limit'


def test_step_settings_hold_no_ranges_the_laws_refuse_a_bad_law():
    # ranges and choices live in the parameter table only; the laws still refuse what they
    # cannot run when the step is built
    arr = WheelArray.symmetric(6, 35.26438968)
    assert StepSettings(null_gain=-1.0).null_gain == -1.0
    with pytest.raises(ValueError, match="law must be one of 'linf', 'l2', 'blend'"):
        AllocationStep(arr, 0.02, None, StepSettings(law='l1'))
    with pytest.raises(ValueError, match=r'blend k must be a number in \[0, 1\]'):
        AllocationStep(arr, 0.02, None, StepSettings(law='blend', blend_k=1.5))
    # the step's own vocabulary: a typo is refused, never a silently different mode
    with pytest.raises(ValueError, match=r'^invalid allocation step: zero_band_mode must be '
                                         r"one of 'avoid', 'cross', got 'crosss'; "
                                         r"momentum_torque must be one of 'derivative', 'none', "
                                         r"got 'derivativ'$"):
        AllocationStep(arr, 0.02, None, StepSettings(zero_band_mode='crosss',
                                                     momentum_torque='derivativ'))
    with pytest.raises(ValueError, match=r'inertia must have 1 or 6 values \(one per wheel\)'):
        AllocationStep(arr, [0.02, 0.02], None, StepSettings())


def test_momentum_command_of_wrong_shape_is_an_input_error():
    arr = WheelArray.symmetric(6, 35.26438968)
    step = AllocationStep(arr, 0.02)
    with pytest.raises(step_module.StepInputError, match='momentum_B must be 3 finite'):
        step.step(StepInputs(momentum_B=np.array([0.1, np.nan, 0.0])))


# ---------------------------------------------------------------------- shared products
def test_envelope_shares_the_allocator_facet_table_and_products_are_read_only():
    arr = WheelArray.symmetric(5, 30.0)
    linf = allocator(arr, 'linf', 'torque')
    env = Envelope(WheelArray.symmetric(5, 30.0), 'torque')      # an equal array: one table
    assert env.level is linf.level and env.pinv is linf.pinv
    rank2 = make(('rank2', 4))
    law = allocator(rank2, 'l2', 'momentum')
    for arr_ in (linf.lost_axes, linf.pinv, law.projector, law.lost_axes,
                 linf.level.w2, env.w):
        assert not arr_.flags.writeable


def test_allocators_are_kept_per_value_until_cleared():
    first = allocator(WheelArray.symmetric(4, 30.0), 'blend', 'torque', 0.25)
    assert allocator(WheelArray.symmetric(4, 30.0), 'blend', 'torque', 0.25) is first
    assert allocator(WheelArray.symmetric(4, 30.0), 'blend', 'torque', 0.5) is not first
    clear_allocators()
    again = allocator(WheelArray.symmetric(4, 30.0), 'blend', 'torque', 0.25)
    assert again is not first and again.k == 0.25


@pytest.mark.parametrize('law_name, k', [('l2', 0.0), ('blend', 0.5)])
def test_l2_and_blend_utilization_is_the_laws_own(law_name, k):
    # utilization, within_envelope and margin follow the law actually used; the
    # L-inf gauge stays readable as envelope_utilization
    array = WheelArray.symmetric(4, 35.0, tau_max=1.0)
    rng = np.random.default_rng(9)
    c = rng.normal(size=(200, 3)) * 1.5
    law = allocator(array, law_name, 'torque', k)
    res = law.allocate(c)
    pinv = np.linalg.pinv(array.W)
    own = c @ pinv.T
    if law_name == 'blend':
        own = (1 - k) * allocator(array, 'linf', 'torque').values(c) + k * own
    peak = np.max(np.abs(own) / array.tau_max, axis=1)
    np.testing.assert_allclose(res.utilization, peak, rtol=1e-12)
    np.testing.assert_array_equal(res.within_envelope, peak <= 1.0 + 1e-9)
    np.testing.assert_allclose(res.envelope_utilization,
                               allocator(array, 'linf', 'torque').allocate(c).utilization,
                               rtol=1e-12)
    assert np.any(res.envelope_utilization < 1.0) and np.any(
        (res.envelope_utilization < 1.0) & ~res.within_envelope)
    sat = law.allocate(c, saturate=True)
    assert np.all(np.abs(sat.values) <= array.tau_max * (1 + 1e-12))


@pytest.mark.parametrize('law_name', ['linf', 'l2', 'blend'])
def test_huge_command_just_inside_is_never_scaled_up(law_name):
    # allocate(c, saturate=True) of a huge command (> HUGE) within 1e-6 of the boundary, from
    # inside, is not divided by its utilization: |W h| / |c| stays 1 (not 1 + 5e-7) with
    # within_envelope=True
    array = WheelArray.symmetric(6, 35.26438968, tau_max=1e100)
    law = allocator(array, law_name, 'torque', 0.5)
    d = np.random.default_rng(3).normal(size=(20, 3))
    util = law.allocate(d).utilization
    c = d * (0.9999995 / util)[:, None]                  # just inside, every |c| > 1e100
    assert np.all(np.abs(c).max(axis=1) > HUGE)
    for row in c:
        res = law.allocate(row, saturate=True)
        assert res.within_envelope and res.scale == 1.0
        assert np.linalg.norm(res.achieved - row) <= 1e-12 * np.linalg.norm(row)
        np.testing.assert_allclose(law.single(row, saturate=True)[0], res.values, rtol=1e-12)
    batch = law.allocate(c, saturate=True)
    assert np.all(batch.within_envelope)
    np.testing.assert_allclose(batch.achieved, c, rtol=1e-12)


def test_within_envelope_of_a_huge_command_never_overflows():
    # the rank-deficient flags of commands up to the float maximum take no norm that
    # overflows (inf, a RuntimeWarning; inf <= inf would read "nothing lost")
    array = WheelArray(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]),
                       allow_rank_deficient=True)
    law = allocator(array, 'linf', 'torque')
    c = np.array([[1.7e308, 1e308, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1e-3], [0.0, 0.0, 0.0]])
    with np.errstate(over='raise', invalid='raise'):      # underflow to denormals is fine
        res = law.allocate(c, saturate=True)
        np.testing.assert_array_equal(res.within_envelope, [False, True, False, True])


def test_lost_part_of_a_float_max_command_is_finite_on_a_tilted_plane():
    # found by the fuzz suite: on a plane not along the body axes, command @ projector of a
    # command at the float maximum must not overflow (lost and within_envelope from inf)
    q = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    array = WheelArray(np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0]]) @ q.T,
                       allow_rank_deficient=True)
    c = np.array([[1.7e308, 1.7e308, -1.7e308], [1.7e308, -1.7e308, 1e308],
                  [1.0, 2.0, 3.0]])
    for law_name in ('linf', 'l2', 'blend'):
        law = allocator(array, law_name, 'torque', 0.5)
        with np.errstate(over='raise', invalid='raise'):
            res = law.allocate(c, saturate=True)
            lost, within = res.lost, res.within_envelope
        assert np.isfinite(lost).all() and np.isfinite(res.values).all()
        assert not within.any()
        # the lost part is the component along the plane normal, capped at the float max
        normal = q[:, 2]
        with np.errstate(over='ignore'):
            expect = np.outer((c / 1.7e308) @ normal, normal) * 1.7e308
        top = np.finfo(float).max
        np.testing.assert_array_equal(np.abs(lost[:2, 1]), top)    # beyond the float range
        expect = np.clip(expect, -top, top)
        np.testing.assert_allclose(lost, expect, rtol=1e-12)
