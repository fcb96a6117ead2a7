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
Property tests of the allocation core (hypothesis): any array, any command, never a crash.

Arrays: random, near-parallel, (near-)coplanar, duplicated, rank-deficient, 1 to 12 wheels,
limits from 1e-120 to 1e120 with per-wheel ratios up to 1e8 (outside the documented range
they must be refused with a clear ValueError). Commands: ordinary, huge (up to the float
maximum), tiny, denormal, zero, int dtypes, wrong shapes, non-finite, a batch with one bad row.

Properties: a clear ValueError or finite output; W h = H within 1e-9 relative whenever
within_envelope; L-inf optimum <= LP optimum (HiGHS, lp_truth) x (1 + 1e-9); saturate=True
never above a limit by more than 1e-12 relative; scale invariance (limits x s, commands x s);
single == batch; for L2 and blend the reported utilization is the law's own peak fraction
(computed here from numpy's pinv and the L-inf values); with saturate=True, within_envelope
<=> achieved == command. Null space: the momentum targets are scale-invariant (the same ok set
and targets x s for limits and inertias x s, s in 1e-12..1e12) and never above h_max. The
step's torques: the feed-forward against HiGHS (minimax, two-stage bounded LP) and numpy's
pinv, the feedback in numpy's null space of the usable wheels, scaled back only as far as the
bounds require.

``make test`` (profile ci) runs a fixed sample; ``make fuzz`` (FUZZ) runs 15,000 arrays (about
77 % accepted: 11,602 in the last run) with 120 commands each, every command through the three
laws (the LP on a subsample of 2 commands per array), asserts at least 10^4 accepted arrays
and 10^6 commands, and prints the counts tried at the end of the module.
"""

from collections import Counter

from conftest import FUZZ
from hypothesis import given, settings, strategies as st
from lp_truth import lp_bounded, lp_minimax, reachable_command
import numpy as np
import pytest
from rw_allocator.allocation.laws import allocator, HUGE
from rw_allocator.control.step import (
    AllocationStep, StepInputError, StepInputs, StepSettings)
from rw_allocator.geometry.linalg import LIMIT_MAX, LIMIT_MIN, LIMIT_RATIO_MAX, RANK_TOL
from rw_allocator.geometry.wheel_array import WheelArray

pytestmark = pytest.mark.fuzzable

ARRAYS = 15_000 if FUZZ else 60          # examples per array-level test (~77 % accepted)
COMMANDS = 120 if FUZZ else 24           # commands per array
#: what make fuzz must reach (at least 10,000 arrays and 10^6 commands)
MIN_ARRAYS, MIN_COMMANDS = (10_000, 10 ** 6) if FUZZ else (1, 1)
LP_PER_ARRAY = 2 if FUZZ else 3          # LP subsample per array (HiGHS, ~2 ms each)
REL = 1e-9                               # W h = H and LP optimum
SAT_REL = 1e-12                          # saturate: never above a limit by more than this
SCALE_REL = 1e-9                         # scale invariance and single == batch
#: Below this magnitude values are subnormal: finite, but without 1e-9 relative precision
TINY = 1e-290

COUNTS = Counter()
FAMILIES = ('random', 'near_parallel', 'coplanar', 'duplicated', 'rank_deficient', 'symmetric')


@pytest.fixture(scope='module', autouse=True)
def report_counts():
    """Print what the module tried (make fuzz runs with -s so the lead can quote it)."""
    yield
    print('\n[allocation properties] ' + ', '.join(f'{k}={v}' for k, v in sorted(COUNTS.items())))


# ---------------------------------------------------------------- strategies
@st.composite
def array_specs(draw):
    """Draw a wheel-array specification: (family, n, seed, defect exponent, scale, ratio)."""
    family = draw(st.sampled_from(FAMILIES))
    n = draw(st.integers(1 if family == 'rank_deficient' else 3, 12))
    seed = draw(st.integers(0, 2 ** 32 - 1))
    defect = draw(st.sampled_from([None, -16.0]) | st.floats(-12.0, -2.0))
    # log10 of the limits: anywhere, ordinary, 1, or near the largest accepted (commands at
    # the boundary above HUGE)
    scale = draw(st.floats(-120.0, 120.0) | st.floats(-12.0, 12.0) | st.just(0.0)
                 | st.floats(99.0, 100.0))
    ratio = draw(st.floats(0.0, 8.0) | st.floats(0.0, 3.0))
    return family, n, seed, defect, scale, ratio


def build_axes(family, n, rng, defect):
    """Return axes of a family; ``defect`` = log10 of the defect angle (None: exact)."""
    eps = 0.0 if defect is None else 10.0 ** defect
    a = rng.normal(size=(n, 3))
    if family == 'near_parallel' and n >= 4:
        a[1] = a[0] / np.linalg.norm(a[0]) + eps * rng.normal(size=3)
    elif family == 'coplanar' and n >= 4:
        m = rng.normal(size=3)
        m /= np.linalg.norm(m)
        k = int(rng.integers(3, n)) if n > 3 else 3
        a[:k] -= np.outer(a[:k] @ m, m)
        a[k - 1] += eps * m
    elif family == 'duplicated' and n >= 4:
        src = rng.integers(0, n, size=n // 3 + 1)
        dst = rng.integers(0, n, size=src.size)
        a[dst] = a[src] * rng.choice([-1.0, 1.0], size=(src.size, 1))
    elif family == 'rank_deficient':
        r = int(rng.integers(1, 3))
        basis = np.linalg.qr(rng.normal(size=(3, 3)))[0][:, :r]
        a = (a @ basis) @ basis.T + eps * rng.normal(size=(n, 3)) * (defect is not None)
    elif family == 'symmetric':
        a = WheelArray.symmetric(max(n, 3), float(rng.uniform(5.0, 85.0))).axes[:n].copy()
    return a


def make_array(spec):
    """Build the array of a spec, or return the ValueError it must raise."""
    family, n, seed, defect, scale, ratio = spec
    rng = np.random.default_rng(seed)
    axes = build_axes(family, n, rng, defect)
    base = 10.0 ** scale
    h = base * 10.0 ** rng.uniform(0.0, ratio, n)
    t = base * 10.0 ** rng.uniform(0.0, ratio, n)
    try:
        with np.errstate(over='ignore'):
            return WheelArray(axes, h_max=h, tau_max=t,
                              allow_rank_deficient=family == 'rank_deficient'), (h, t)
    except ValueError as exc:
        msg = str(exc)
        assert msg.startswith('invalid wheel array: '), msg
        return None, msg


def commands(rng, array, kind, count):
    """Seeded commands of every sort for one array: (N, 3), finite."""
    lim = float(np.mean(array.limits(kind)))
    d = rng.normal(size=(count, 3))
    mags = lim * 10.0 ** rng.uniform(-3.0, 1.3, count)
    c = d * mags[:, None]
    specials = [np.zeros(3), d[0] * 5e-324, d[0] * 1e-310, d[0] * 1e300,
                d[0] / np.abs(d[0]).max() * 1.7e308, array.W[:, 0] * array.limits(kind)[0]]
    c[:len(specials)] = np.array(specials)[:count]
    return c


def reachable(law, c):
    """Return the part of commands the array can act along."""
    return c if law.projector is None else c @ law.projector


def rel_norm(x):
    """Return the row norms."""
    return np.linalg.norm(x, axis=-1)


# ---------------------------------------------------------------- properties
def check_allocation(law, c, rng):
    """Check every per-command property of one law over a batch of commands."""
    lim = law.limits
    res = law.allocate(c)
    assert np.isfinite(res.values).all()
    assert np.isfinite(res.utilization).all() and np.isfinite(res.peak_fraction).all()
    inside = res.within_envelope & (np.abs(c).max(axis=1) >= TINY)
    target = reachable(law, c)
    err = rel_norm(res.achieved - target)
    bad = inside & (err > REL * rel_norm(c))
    assert not bad.any(), (law.law, c[bad][:3], err[bad][:3])
    COUNTS['allocations'] += c.shape[0]
    COUNTS['within_envelope'] += int(inside.sum())
    if law.law != 'linf':
        # the law's own fraction, from its raw values computed here: numpy's pseudo-inverse
        # (the package's cutoff RANK_TOL) and, for the blend, the L-inf values (Eq. 46)
        own = c @ np.linalg.pinv(law.array.W, rcond=RANK_TOL).T
        if law.law == 'blend':
            own = (1.0 - law.k) * allocator(law.array, 'linf', law.kind).values(c) + law.k * own
        peak = np.max(np.abs(own) / lim, axis=1)
        np.testing.assert_allclose(res.utilization, peak, rtol=1e-9)
        COUNTS['own_utilization_checked'] += c.shape[0]
    sat = law.allocate(c, saturate=True)
    over = np.abs(sat.values) > lim * (1.0 + SAT_REL)
    assert not over.any(), (law.law, np.max(np.abs(sat.values) / lim))
    check_saturated_flags(sat, c)
    # single == batch (saturated and not)
    for r in rng.choice(c.shape[0], size=min(6, c.shape[0]), replace=False):
        for saturate, batch in ((False, res), (True, sat)):
            vals, util, _ = law.single(c[r], saturate)
            gap = np.linalg.norm(vals - batch.values[r])
            assert gap <= SCALE_REL * np.linalg.norm(batch.values[r]), (
                law.law, saturate, c[r], vals, batch.values[r])
            assert util == pytest.approx(float(batch.utilization[r]), rel=SCALE_REL)
        COUNTS['single_vs_batch'] += 2


def check_saturated_flags(sat, c):
    """With saturate=True: within_envelope <=> the wheels deliver the command (1e-9 rel)."""
    big = np.abs(c).max(axis=1)
    normal = big >= TINY
    unit = np.where(normal, big, 1.0)[:, None]          # no norm overflows up to float max
    size = rel_norm(c / unit)
    err = rel_norm((sat.achieved - c) / unit)
    inside = sat.within_envelope & normal
    assert np.all(err[inside] <= 2.0 * REL * size[inside]), (sat.law, c[inside][:3])
    # clearly outside (the law's utilization beyond 1 + 1e-6): scaled back, not delivered
    outside = normal & (sat.utilization > 1.0 + 1e-6)
    assert not np.any(sat.within_envelope[outside])
    assert np.all(err[outside] > REL * size[outside]), (sat.law, c[outside][:3])
    # a part along a lost axis: not within, even where wheels just off the reachable subspace
    # (by less than SPAN_TOL) happen to deliver it
    lost = rel_norm(sat.lost / unit)
    assert not np.any(sat.within_envelope[normal & (lost > 1e-6 * size)])
    COUNTS['saturated_flags_checked'] += int(normal.sum())


def check_lp(law, c, rng):
    """Check the L-inf largest fraction against the LP optimum (HiGHS, normalized)."""
    lim = law.limits
    g = law.array.W * (lim / lim.max())
    for r in rng.choice(c.shape[0], size=min(LP_PER_ARRAY, c.shape[0]), replace=False):
        y = reachable(law, c[r])
        big = float(np.abs(y).max())
        if not TINY <= big <= HUGE:
            continue
        try:
            t_lp, _ = lp_minimax(g, np.ones(lim.size), y / big, small_matrix_value=1e-12,
                                 tolerance=1e-10)
        except AssertionError:          # HiGHS gave up at the tight tolerance: its default
            COUNTS['lp_retried'] += 1
            t_lp, _ = lp_minimax(g, np.ones(lim.size), y / big, small_matrix_value=1e-12)
        t_lp *= big / lim.max()
        peak = float(np.max(np.abs(law.values(c[r])) / lim))
        assert peak <= t_lp * (1.0 + REL), (c[r], peak, t_lp)
        COUNTS['lp_checked'] += 1


def check_huge(law, c):
    """Check commands up to the float maximum: a clear ValueError or finite values."""
    sat = law.allocate(c, saturate=True)
    assert np.isfinite(sat.values).all() and np.isfinite(sat.utilization).all()
    assert np.isfinite(sat.lost).all()
    assert np.all(np.abs(sat.values) <= law.limits * (1.0 + SAT_REL))
    check_saturated_flags(sat, c)
    for r in range(c.shape[0]):             # the one-command paths agree with the batch
        one = law.allocate(c[r], saturate=True)
        vals, util, _ = law.single(c[r], saturate=True)
        for v in (one.values, vals):
            assert np.abs(v - sat.values[r]).max() <= SCALE_REL * np.abs(v).max(), (law.law, c[r])
        assert one.within_envelope == sat.within_envelope[r]
    try:
        res = law.allocate(c)
    except ValueError as exc:
        assert 'too large for an unsaturated allocation' in str(exc)
        COUNTS['huge_refused_unsaturated'] += c.shape[0]
        return
    assert np.isfinite(res.values).all()
    COUNTS['allocations'] += c.shape[0]


@settings(max_examples=ARRAYS)
@given(array_specs(), st.sampled_from(['torque', 'momentum']), st.floats(0.0, 1.0))
def allocation_examples(spec, kind, k):
    """Check every allocation property on one drawn array (hypothesis example)."""
    array, info = make_array(spec)
    COUNTS['arrays_tried'] += 1
    if array is None:
        COUNTS['arrays_refused'] += 1
        return
    COUNTS['arrays_accepted'] += 1
    rng = np.random.default_rng(spec[2])
    c = commands(rng, array, kind, COMMANDS)
    COUNTS['command_vectors'] += c.shape[0]
    huge = np.abs(c).max(axis=1) > HUGE
    for law_name in ('linf', 'l2', 'blend'):
        law = allocator(array, law_name, kind, k)
        check_allocation(law, c[~huge], rng)
        check_huge(law, c[huge])
        check_huge(law, just_inside(law, rng))
        if law_name == 'linf':
            check_lp(law, c[~huge], rng)


def just_inside(law, rng, count=4):
    """Commands just inside (and just outside) the law's boundary, each above HUGE if it can."""
    d = rng.normal(size=(count, 3))
    d = reachable(law, d)
    d = d[np.linalg.norm(d, axis=1) > 0.0]
    util = law.allocate(d).utilization
    d, util = d[util > 0.0], util[util > 0.0]
    factor = np.resize([0.9999995, 1.0 - 1e-9, 1.0 + 2e-6, 0.5], d.shape[0])
    return d * (factor / util)[:, None]


@settings(max_examples=ARRAYS // 10 if FUZZ else 20)
@given(array_specs(), st.floats(-0.3, -1e-6), st.sampled_from(['linf', 'l2', 'blend']))
def test_huge_commands_at_the_boundary_of_the_largest_limits(spec, log_f, law_name):
    array, _ = make_array(spec)
    if array is None:
        return
    # the same array with its largest limit in [5e99, 1e100): boundary commands above HUGE
    f = 10.0 ** log_f * LIMIT_MAX / max(array.h_max.max(), array.tau_max.max())
    big = WheelArray(array.axes, array.h_max * f, array.tau_max * f,
                     allow_rank_deficient=array.rank < 3)
    law = allocator(big, law_name, 'torque', 0.5)
    edge = just_inside(law, np.random.default_rng(spec[2]), count=8)
    check_huge(law, edge)
    COUNTS['huge_at_boundary'] += int(np.sum(np.abs(edge).max(axis=1, initial=0.0) > HUGE))


def test_allocation_properties():
    allocation_examples()
    assert COUNTS['arrays_accepted'] >= MIN_ARRAYS, COUNTS
    assert COUNTS['command_vectors'] >= MIN_COMMANDS, COUNTS


@settings(max_examples=ARRAYS // 2)
@given(array_specs(), st.floats(-12.0, 12.0))
def test_scale_invariance(spec, log_s):
    array, _ = make_array(spec)
    if array is None:
        return
    s = 10.0 ** log_s
    if not (LIMIT_MIN <= array.tau_max.min() * s and array.tau_max.max() * s <= LIMIT_MAX):
        return
    scaled = WheelArray(array.axes, array.h_max, array.tau_max * s,
                        allow_rank_deficient=array.rank < 3)
    rng = np.random.default_rng(spec[2] + 1)
    c = commands(rng, array, 'torque', COMMANDS)[6:]    # ordinary commands only
    for law_name in ('linf', 'l2', 'blend'):
        a = allocator(array, law_name, 'torque', 0.5).allocate(c)
        b = allocator(scaled, law_name, 'torque', 0.5).allocate(c * s)
        tol = SCALE_REL * rel_norm(a.values)[:, None] * s
        assert np.all(np.abs(b.values - s * a.values) <= tol), law_name
        np.testing.assert_allclose(b.utilization, a.utilization, rtol=SCALE_REL)
        clear = np.abs(a.utilization - 1.0) > 1e-6
        assert np.array_equal(a.within_envelope[clear], b.within_envelope[clear])
        COUNTS['scale_checked'] += c.shape[0]


def _targets(array, inertia, settings, speeds, s):
    """Momentum targets / s of an array with limits and inertias x s; None if not representable."""
    lims = np.concatenate([array.h_max, array.tau_max, inertia]) * s
    if not (LIMIT_MIN <= lims.min() and lims.max() <= LIMIT_MAX):
        return None
    scaled = WheelArray(array.axes, array.h_max * s, array.tau_max * s)
    step = AllocationStep(scaled, inertia * s, settings=settings)
    out = [step.momentum_target(inertia * s * w, w) for w in speeds]
    return (np.array([ok for _, (ok, _) in out]), np.array([t for t, _ in out]) / s,
            scaled.W)


@settings(max_examples=ARRAYS // 20 if FUZZ else 20)
@given(array_specs(), st.floats(-12.0, 12.0), st.floats(0.0, 40.0), st.floats(0.0, 15.0))
def test_null_space_targets_are_scale_invariant_and_within_limits(spec, log_s, sep, band):
    array, _ = make_array(spec)
    if array is None or array.rank < 3 or array.n < 4:
        return
    rng = np.random.default_rng(spec[2] + 2)
    # inertias such that every wheel can reach 100 to 300 rad/s, the speeds drawn below (at
    # most LIMIT_RATIO_MAX apart, as the step requires: else all wheels reach 178 rad/s)
    inertia = array.h_max / 10.0 ** rng.uniform(2.0, 2.5, array.n)
    if inertia.max() > LIMIT_RATIO_MAX * inertia.min():
        inertia = array.h_max / 10.0 ** 2.25
    speeds = rng.uniform(-100.0, 100.0, (20, array.n))
    settings_ = StepSettings(min_speed_separation=sep, zero_speed_band=band)
    one = _targets(array, inertia, settings_, speeds, 1.0)
    other = _targets(array, inertia, settings_, speeds, 10.0 ** log_s)
    if one is None or other is None:
        return
    for ok, target, W in (one, other):
        assert np.all(np.abs(target) <= array.h_max * (1.0 + SAT_REL))
        held = np.abs(target @ W.T - (inertia * speeds) @ W.T)
        assert np.all(held <= REL * np.abs(inertia * speeds).sum(axis=1, keepdims=True))
        w = np.sort(target[ok] / inertia, axis=1)
        tol = REL * np.abs(w).max(axis=1, keepdims=True)    # relative to the speeds
        assert np.all(np.diff(w, axis=1) >= sep - tol)
        assert np.all(np.abs(w) >= band - tol)
    np.testing.assert_array_equal(other[0], one[0])
    gap = np.abs(other[1] - one[1]).max(axis=1)
    assert np.all(gap <= SCALE_REL * np.abs(one[1]).max(axis=1)), (log_s, gap)
    COUNTS['null_space_targets'] += 2 * speeds.shape[0]
    COUNTS['null_space_separated'] += int(one[0].sum())


def test_limits_outside_the_range_are_refused():
    axes = WheelArray.symmetric(4, 35.0).axes
    for bad in (LIMIT_MIN / 10.0, LIMIT_MAX * 10.0, 1e200, 1e-200):
        with pytest.raises(ValueError, match=r'tau_max must be in \[1e-100, 1e\+100\]'):
            WheelArray(axes, tau_max=bad)
    with pytest.raises(ValueError, match=r'must not differ by more than a factor 1e\+06'):
        WheelArray(axes, h_max=[1.0, 1.0, 1.0, 2e6 * (1.0 / LIMIT_RATIO_MAX) * 1e6])


@settings(max_examples=ARRAYS // 10 if FUZZ else 20)
@given(array_specs(), st.sampled_from(['linf', 'l2', 'blend']))
def test_bad_commands_raise_clear_errors(spec, law_name):
    array, _ = make_array(spec)
    if array is None:
        return
    law = allocator(array, law_name, 'torque', 0.3)
    c = commands(np.random.default_rng(spec[2]), array, 'torque', 8)
    bad = c.copy()
    bad[5, 1] = np.nan
    with pytest.raises(ValueError, match=r'finite .*row\(s\) \[5\] of 8'):
        law.allocate(bad)
    for shape_bad in (np.zeros(2), np.zeros((2, 4)), np.zeros((1, 2, 3))):
        with pytest.raises(ValueError, match='shape'):
            law.allocate(shape_bad)
    with pytest.raises(ValueError, match='finite'):
        law.allocate([np.inf, 0.0, 0.0])
    ints = law.allocate(np.array([[1, -2, 3], [0, 0, 0]], dtype=np.int64), saturate=True)
    assert np.isfinite(ints.values).all()
    COUNTS['bad_command_checks'] += 1


@settings(max_examples=ARRAYS // 10 if FUZZ else 30)
@given(array_specs(), st.sampled_from(['linf', 'l2', 'blend']),
       st.floats(-320.0, 308.0), st.floats(-3.0, 3.0))
def test_step_never_crashes_and_respects_limits(spec, law_name, log_t, log_speed):
    array, _ = make_array(spec)
    if array is None or array.rank < 3:
        return
    rng = np.random.default_rng(spec[2])
    inertia = 10.0 ** rng.uniform(-3, 0, array.n)
    step = AllocationStep(array, inertia, settings=StepSettings(
        law=law_name, blend_k=0.4, min_speed_separation=1.0, zero_speed_band=0.5))
    d = rng.normal(size=3)
    torque = d / np.abs(d).max() * min(10.0 ** log_t, 1.7e308)
    speeds = rng.normal(size=array.n) * 10.0 ** log_speed
    for inputs in (StepInputs(torque_B=torque), StepInputs(torque_B=torque, wheel_speeds=speeds,
                                                           tach_age=0.0),
                   StepInputs(momentum_B=torque, wheel_speeds=speeds, tach_age=0.0, dt=1e-9)):
        try:
            u, _, report = step.step(inputs)
        except StepInputError as exc:
            assert 'wheel_speeds imply' in str(exc)
            continue
        assert np.isfinite(u).all()
        assert np.all(np.abs(u) <= array.tau_max * (1.0 + SAT_REL))
        assert np.isfinite(report.torque_utilization)
        COUNTS['step_ticks'] += 1


# ---------------------------------------------------------------- the step against the LP
def _step_case(rng, spec):
    """One array of the suite with random settings, enabled wheels and inertias (or None)."""
    array, _ = make_array(spec)
    if array is None or array.rank < 3 or array.n < 3:
        return None
    enabled = rng.random(array.n) > 0.15                  # some wheels disabled
    law = str(rng.choice(['linf', 'l2', 'blend']))
    zero_band = float(rng.choice([0.0, 0.0, 0.5, 2.0]))
    settings = StepSettings(
        law=law, blend_k=float(rng.uniform(0.0, 1.0)),
        null_gain=float(rng.choice([0.0, 0.5, 3.0])),
        min_speed_separation=float(rng.choice([0.0, 0.0, 1.0, 5.0])), zero_speed_band=zero_band,
        zero_band_mode=str(rng.choice(['avoid', 'cross'])))
    inertia = 10.0 ** rng.uniform(-3.0, 0.0, array.n)
    return AllocationStep(array, inertia, enabled, settings), inertia


def _null_projector(wmat):
    """Orthogonal projector onto null(W) (numpy SVD), (n, n)."""
    _, sing, vt = np.linalg.svd(wmat)
    rank = int(np.sum(sing > 1e-12 * sing.max())) if sing.size else 0
    null = vt[rank:]
    return null.T @ null


def _check_feedforward(step, u_ff, c, lo, hi, tight, fresh):
    """
    Assert the feed-forward of the usable wheels against the LP (HiGHS) and numpy's pinv.

    :return: 'inside', 'scaled' or 'bounded' (what the case was)
    """
    law, k = step.settings.law, step.settings.blend_k
    W, tau = step.base.sub.W, step.base.sub.tau_max
    c = reachable_command(W, c)                    # what the usable wheels can act along
    size = float(np.linalg.norm(c))
    cap = np.linalg.norm(W, 2) * tau.sum()        # |W u| of any u within the limits
    tol = 1e-9 * max(size, 1e-300)
    assert np.all(u_ff >= lo - 1e-12 * tau) and np.all(u_ff <= hi + 1e-12 * tau)
    x_l2 = np.linalg.pinv(W) @ c
    if tight:
        # the law's own values when they fit the bounds, else the exact bounded L-inf: the
        # largest scale along c within the bounds, then the minimax among those (two LPs)
        if law == 'l2' and np.all(x_l2 >= lo) and np.all(x_l2 <= hi):
            np.testing.assert_allclose(u_ff, x_l2, rtol=0, atol=1e-9 * np.abs(x_l2).max())
            return 'inside'
        if law != 'linf' and not np.any(c):
            return 'inside'
        s_lp, t_lp, _ = lp_bounded(W, c, lo, hi, tau)
        delivered = W @ u_ff
        if law != 'linf':                         # the blend's values may fit: then its own
            ok = np.linalg.norm(delivered - c) <= tol
            assert ok or np.linalg.norm(delivered - s_lp * c) <= tol + 1e-9 * cap
            return 'bounded'
        assert np.linalg.norm(delivered - s_lp * c) <= tol + 1e-9 * cap, (s_lp, delivered, c)
        assert np.max(np.abs(u_ff) / tau) <= t_lp * (1.0 + 1e-9) + 1e-12
        return 'bounded'
    if not np.any(c):
        assert not np.any(u_ff)
        return 'inside'
    if law == 'linf':
        t_lp, _ = lp_minimax(W, tau, c)
        peak = np.max(np.abs(u_ff) / tau)
        if t_lp <= 1.0:                           # delivered whole, at the minimax optimum
            assert np.linalg.norm(W @ u_ff - c) <= tol
            assert abs(peak - t_lp) <= 1e-9 * t_lp, (peak, t_lp)
            return 'inside'
        # scaled back along c to the envelope's boundary
        assert np.linalg.norm(W @ u_ff - c / t_lp) <= tol / t_lp + 1e-12 * cap
        assert abs(peak - 1.0) <= 1e-9
        return 'scaled'
    x = x_l2 if law == 'l2' else None
    if x is not None:
        p = np.max(np.abs(x) / tau)
        expect = x if p <= 1.0 else x / p         # the law scaled back along itself
        np.testing.assert_allclose(u_ff, expect, rtol=0, atol=1e-9 * np.abs(expect).max())
        return 'inside' if p <= 1.0 else 'scaled'
    # the blend: (1 - k) L-inf + k L2; its L-inf part is one of the minimax solutions, so
    # only what every blend shares is checked: delivered along c, no wheel beyond its limit,
    # and whole whenever its own largest fraction is within the limits
    delivered = W @ u_ff
    s = float(delivered @ c) / size ** 2
    assert np.linalg.norm(delivered - s * c) <= tol + 1e-12 * cap
    assert 0.0 < s <= 1.0 + 1e-9 and np.max(np.abs(u_ff) / tau) <= 1.0 + 1e-12
    t_lp, _ = lp_minimax(W, tau, c)
    assert s <= min(1.0, 1.0 / t_lp) * (1.0 + 1e-9)       # at most the envelope's reach
    if k == 1.0:                                           # pure L2: what the pinv reaches
        p = np.max(np.abs(x_l2) / tau)
        assert abs(s - min(1.0, 1.0 / p)) <= 1e-9
    return 'inside' if s >= 1.0 - 1e-9 else 'scaled'


def test_step_torques_agree_with_the_lp_and_the_null_space():
    # independent truth of a torque-mode tick: the feed-forward against HiGHS (minimax, the
    # two-stage bounded LP) and numpy's pinv; the feedback against numpy's null space of the
    # usable wheels, scaled back only as far as the bounds require; disabled wheels at 0
    rng = np.random.default_rng(20261)
    counts = Counter()
    while counts['commands'] < 1200:
        spec = ('random', int(rng.integers(3, 9)), int(rng.integers(2 ** 32)), None,
                float(rng.uniform(-3.0, 3.0)), float(rng.uniform(0.0, 1.0)))
        if rng.random() < 0.4:
            spec = ('symmetric',) + spec[1:]
        case = _step_case(rng, spec)
        if case is None or case[0].base.sub is None:
            continue
        step, inertia = case
        array, st_, on = step.array, step.settings, step.enabled
        idx = np.nonzero(on)[0]
        W = array.W
        proj = np.zeros((array.n, array.n))
        proj[np.ix_(idx, idx)] = _null_projector(W[:, idx])
        counts['arrays'] += 1
        counts['disabled'] += int(not on.all())
        counts[st_.law] += 1
        for k in range(8):
            speeds = rng.normal(size=array.n) * array.h_max / inertia * rng.uniform(0.01, 1.0)
            if k % 4 == 1:                                 # wheels at their momentum limit
                at = rng.random(array.n) < 0.5
                speeds[at] = np.sign(speeds[at]) * array.h_max[at] / inertia[at]
            d = rng.normal(size=3)
            torque_B = d * float(np.mean(array.tau_max)) * 10.0 ** rng.uniform(-2.0, 1.0)
            reading = None if k % 8 == 7 else speeds
            age = 1.0 if k % 8 == 3 else 0.0                # a stale reading
            inputs = StepInputs(torque_B=None if k % 8 == 5 else torque_B,
                                wheel_speeds=reading, tach_age=age)
            u, _, report = step.step(inputs)
            fresh = reading is not None and age <= st_.tach_timeout
            assert np.isfinite(u).all() and not np.any(u[~on])
            lo, hi = report.lower_bounds, report.upper_bounds
            tau = array.tau_max
            assert np.all(u >= lo) and np.all(u <= hi)
            tight = bool(np.any(lo[idx] > -tau[idx]) or np.any(hi[idx] < tau[idx]))
            # the feedback: in null(W) of the usable wheels, so it never torques the body
            u_ns, scale = report.null_space_torque, report.null_space_scale
            assert 0.0 <= scale <= 1.0 and not np.any(u_ns[~on])
            size = np.abs(u_ns).sum() * np.linalg.norm(W, 2)
            assert np.linalg.norm(W @ u_ns) <= 1e-9 * size + 1e-300
            if not fresh or st_.null_gain == 0.0 or not proj.any():
                assert not np.any(u_ns) and scale == 0.0
            elif not (st_.zero_band_mode == 'cross' and st_.zero_speed_band > 0):
                h = inertia * speeds
                target = step.momentum_target(h, speeds)[0]
                full = st_.null_gain * (proj @ (target - h))
                np.testing.assert_allclose(u_ns, scale * full, rtol=0,
                                           atol=1e-9 * np.abs(full).max() + 1e-300)
                if 0.0 < scale < 1.0 or (scale == 0.0 and np.any(full)):
                    # as far as the bounds allow: a moving wheel ends on the bound it pushes
                    room = 1e-9 * tau
                    out = ((full > 0) & (u >= hi - room)) | ((full < 0) & (u <= lo + room))
                    assert out.any(), (u, lo, hi, full, scale)
                counts['scaled_feedback'] += 0.0 < scale < 1.0
            c = -(np.zeros(3) if inputs.torque_B is None else torque_B)
            counts[_check_feedforward(step, (u - u_ns)[idx], c, lo[idx], hi[idx], tight,
                                      fresh)] += 1
            counts['commands'] += 1
            counts['bounded'] += tight
    print(f'\n[step against the LP] {dict(sorted(counts.items()))}')
    assert counts['bounded'] >= 50 and counts['disabled'] >= 20
    assert min(counts['linf'], counts['l2'], counts['blend']) >= 10
    assert counts['scaled_feedback'] >= 20 and counts['scaled'] >= 50
