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
Property tests of the bounded allocation (hypothesis): bounds never exceeded, direction kept.

Arrays: random (3 to 8 wheels), defective (array_cases), rank 2 and rank 1, with control-axes
subsets of 1 to 3 random rows or none. Boxes: ``lo <= 0 <= hi`` anywhere in ``[-tau, tau]``,
with one-sided and zero-width wheels, or from ``torque_bounds`` at random wheel speeds and
limits. Commands: random directions, magnitudes from 1e-6 to 1e3 times the torque limits.

Properties of ``BoundedAllocator.solve`` (and, on one direction per example, the two-stage LP
of lp_truth: s, t* and the gauge to 1e-9): ``lo <= u <= hi`` exactly; the delivered torque
``Q W u`` is along the commanded (reachable, controlled) ``y``: the angle is at most 1e-9 rad
or s == 0, and ``|Q W u| = s |y|`` to 1e-9; ``s`` in [0, 1]; ``s == 1`` whenever the gauge is
at most 1, and ``s = min(1, 1 / gauge)``; ``peak_fraction`` is the largest ``|u_k| / tau_k``.

The step under ``WheelLimits`` (wheels at 0.9 to 1.02 of their speed or momentum limit,
deadband and power limits, every law, null-space feedback on and off): u within the report's
bounds exactly, those within ``torque_bounds`` of the speeds, ``applied_torque(u) == u``
(Basilisk's wheel model delivers it unchanged, to 4 ulp) and the body torque along the command.

``make test`` (profile ci) runs a fixed sample; ``make fuzz`` (FUZZ) runs 50 times more.
"""

from collections import Counter, defaultdict
from typing import Optional

from array_cases import defective_array, in_plane, random_array
from conftest import FUZZ
from hypothesis import assume, given, settings, strategies as st
from lp_truth import capacity_commands, check_bounded, control_basis, reachable_command
import numpy as np
import pytest
from rw_allocator.allocation.bounded import BoundedAllocator
from rw_allocator.control.step import AllocationStep, StepInputs, StepSettings
from rw_allocator.control.wheel_limits import applied_torque, torque_bounds, WheelLimits
from rw_allocator.geometry.linalg import SPAN_TOL
from rw_allocator.geometry.wheel_array import WheelArray
from wheel_plant import violations

pytestmark = pytest.mark.fuzzable

EXAMPLES = 5000 if FUZZ else 100         # arrays (with a box and a few commands each)
COMMANDS = 8                             # commands per example
ANGLE = 1e-9                             # [rad] delivered vs commanded direction
REL = 1e-9                               # |Q W u| = s |y|
ULPS = 4                                 # applied_torque(u) == u to this many ulps

DEFECTIVE = ('xy_plane_four', 'tilted_plane_five', 'parallel_pair', 'antiparallel_pair',
             'parallel_pair_in_plane', 'two_planes', 'three_redundant_pairs',
             'triple_parallel', 'all_but_one_coplanar')
COUNTS = Counter()
#: the largest relative differences from the LP (lp_truth.check_bounded)
WORST = defaultdict(float)


@pytest.fixture(scope='module', autouse=True)
def report_counts():
    """Print what the module tried (make fuzz runs with -s so the lead can quote it)."""
    yield
    print('\n[bounds properties] ' + ', '.join(f'{k}={v}' for k, v in sorted(COUNTS.items()))
          + ', ' + ', '.join(f'{k}={v:.3g}' for k, v in sorted(WORST.items())))


# ---------------------------------------------------------------- strategies
def build_array(family: str, n: int, seed: int) -> Optional[WheelArray]:
    """
    Return a seeded array of a family: random, defective (by index) or rank 1 or 2.

    None for the rare draw the package refuses (nearly coplanar, or two random axes of a
    plane within 1e-6 rad): the caller skips it.
    """
    rng = np.random.default_rng(seed)
    try:
        if family == 'random':
            return random_array(n, seed)
        if family == 'defective':
            return defective_array(DEFECTIVE[n % len(DEFECTIVE)], seed)
        if family == 'rank2':
            axes = in_plane(rng.normal(size=3), rng.uniform(0.0, np.pi, n))
        else:
            axes = np.outer(rng.choice([-1.0, 1.0], size=n), rng.normal(size=3))
        return WheelArray(axes, h_max=rng.uniform(0.5, 2.0, n),
                          tau_max=rng.uniform(0.05, 0.3, n), allow_rank_deficient=True)
    except ValueError as exc:
        assert str(exc).startswith('invalid wheel array: '), exc
        COUNTS['refused_arrays'] += 1
        return None


@st.composite
def examples(draw):
    """Draw (array, control axes or None, lo, hi, commands)."""
    family = draw(st.sampled_from(['random', 'random', 'defective', 'rank2', 'rank1']))
    n = draw(st.integers(3, 8))
    seed = draw(st.integers(0, 2 ** 32 - 1))
    array = build_array(family, n, seed)
    assume(array is not None)
    rng = np.random.default_rng(seed + 1)
    m = draw(st.sampled_from([0, 0, 1, 2, 3]))
    control = None
    if m:
        control = rng.normal(size=(m, 3))
        control /= np.linalg.norm(control, axis=1)[:, None]
        # rows that are dependent to SPAN_TOL are refused (test_bounded.py): not drawn here
        sv = np.linalg.svd(control, compute_uv=False)
        assume(sv[-1] > 10.0 * SPAN_TOL * sv[0])
    tau = array.tau_max
    if draw(st.booleans()):
        lo, hi = synthetic_box(rng, tau)
    else:
        lo, hi = physical_box(rng, array)
    d = rng.normal(size=(COMMANDS, 3))
    c = d * (np.mean(tau) * 10.0 ** rng.uniform(-6.0, 3.0, (COMMANDS, 1)))
    c[0] = 0.0
    return family, array, control, lo, hi, c


def synthetic_box(rng, tau):
    """Return a random box in [-tau, tau] with some one-sided and zero-width wheels."""
    n = tau.size
    lo = -tau * rng.uniform(0.0, 1.0, n)
    hi = tau * rng.uniform(0.0, 1.0, n)
    # 0: as drawn, 1: lo = 0, 2: hi = 0, 3: lo = hi = 0
    kind = rng.choice(4, size=n, p=[0.55, 0.2, 0.15, 0.1])
    lo[(kind == 1) | (kind == 3)] = 0.0
    hi[(kind == 2) | (kind == 3)] = 0.0
    return lo, hi


def physical_box(rng, array):
    """Return torque_bounds at random speeds with every limit (some wheels past them)."""
    n = array.n
    inertia = rng.uniform(0.01, 0.05, n)
    wmax = array.h_max / inertia * rng.uniform(0.5, 1.0, n)
    lim = WheelLimits.of(n, max_torque=array.tau_max, max_momentum=array.h_max,
                         inertia=inertia, power_limit=array.tau_max * wmax * rng.uniform(
                             0.2, 1.5, n), max_speed=wmax * (rng.uniform(size=n) < 0.7))
    speeds = rng.uniform(-1.1, 1.1, n) * wmax
    bounds = torque_bounds(lim, speeds, float(rng.uniform(0.01, 0.5)))
    return np.array(bounds.lo), np.array(bounds.hi)


# ---------------------------------------------------------------- properties
def check(alloc, array, control, lo, hi, c):
    """Check the properties of one bounded allocation."""
    got = alloc.solve(c, lo, hi)
    u = got.u
    assert np.all(u >= lo) and np.all(u <= hi), (u - lo, hi - u)
    s, lam = got.scale, got.utilization
    assert 0.0 <= s <= 1.0
    assert alloc.gauge(c, lo, hi) == lam
    if lam <= 1.0:
        assert s == 1.0, (s, lam)
    assert s == pytest.approx(min(1.0, 1.0 / lam) if lam > 0.0 else 1.0, rel=1e-12, abs=1e-300)
    assert got.peak_fraction == pytest.approx(np.max(np.abs(u) / array.tau_max), rel=1e-12,
                                              abs=1e-300)
    q = control_basis(control)
    y = reachable_command(q @ array.W, q @ c, np.linalg.norm(array.W, 2))
    size = np.linalg.norm(y)
    delivered = q @ array.W @ u
    if size <= 1e-12 * np.linalg.norm(c) or s == 0.0:
        COUNTS['zero_or_blocked'] += 1
        return
    along = delivered @ y / size
    sine = np.linalg.norm(delivered - along * y / size) / np.linalg.norm(delivered)
    assert sine <= ANGLE and along > 0.0, (c, sine)
    assert np.linalg.norm(delivered) == pytest.approx(s * size, rel=REL)
    COUNTS['scaled' if s < 1.0 else 'delivered'] += 1


@settings(max_examples=EXAMPLES)
@given(examples())
def test_bounded_allocation_properties(example):
    family, array, control, lo, hi, commands = example
    alloc = BoundedAllocator(array, control_axes=control)
    for c in commands:
        check(alloc, array, control, lo, hi, c)
    # the LP on a subsample: one direction, inside and outside the current envelope
    for c, gauge in capacity_commands(array.W, lo, hi, commands[1:2], (0.5, 2.0), control):
        found = check_bounded(alloc.solve(c, lo, hi), array.W, c, lo, hi, array.tau_max,
                              control, gauge)
        for name, value in found.items():
            WORST[name] = max(WORST[name], value)
        COUNTS['lp_checked'] += 1
    COUNTS[family] += 1
    COUNTS['commands'] += commands.shape[0]


# ---------------------------------------------------------------- the step under the bounds
def step_case(family: str, n: int, seed: int, deadband: bool, power: bool) -> Optional[tuple]:
    """
    Return (array, inertia, limits, speeds, torque_B) of a seeded tick near the limits.

    None where the array is refused (see :func:`build_array`).

    Every wheel has max_torque and max_momentum, 80 % a max_speed, optionally a deadband and a
    power limit; 70 % of the wheels spin at 0.9 to 1.02 of their speed or momentum limit.
    """
    array = build_array(family, n, seed)
    if array is None:
        return None
    n = array.n
    rng = np.random.default_rng(seed + 2)
    inertia = rng.uniform(0.01, 0.05, n)
    wmax = array.h_max / inertia * rng.uniform(0.5, 1.0, n)
    tau = array.tau_max
    limits = WheelLimits.of(
        n, max_torque=tau, max_momentum=array.h_max, inertia=inertia,
        min_torque=tau * rng.uniform(0.0, 0.05, n) * deadband,
        power_limit=tau * wmax * rng.uniform(0.2, 1.5, n) * power,
        max_speed=wmax * (rng.uniform(size=n) < 0.8))
    near = rng.choice([0.9, 0.98, 0.999, 1.0, 1.02], size=n) * np.minimum(
        wmax, array.h_max / inertia)
    speeds = np.where(rng.uniform(size=n) < 0.7, near, rng.uniform(0.0, 1.0, n) * wmax)
    speeds *= rng.choice([-1.0, 1.0], size=n)
    torque_b = rng.normal(size=3) * np.mean(tau) * 10.0 ** rng.uniform(-2.0, 1.0)
    return array, inertia, limits, speeds, torque_b


def check_step(case, dt: float, law: str, gain: float) -> None:
    """Run one tick of the step under the bounds and check what the wheels get."""
    array, inertia, limits, speeds, torque_b = case
    settings = StepSettings(law=law, blend_k=0.5, null_gain=gain)
    step = AllocationStep(array, inertia, settings=settings, limits=limits)
    u, _, report = step.step(StepInputs(torque_B=torque_b, wheel_speeds=speeds, tach_age=0.0,
                                        dt=dt))
    assert report.bounds_measured
    lo, hi = report.lower_bounds, report.upper_bounds
    # the report's bounds hold exactly, and they are within the physical box of these speeds
    assert np.all(u >= lo) and np.all(u <= hi), (u - lo, hi - u)
    box = torque_bounds(limits, speeds, dt)
    assert np.all(lo >= box.lo) and np.all(hi <= box.hi), (lo - box.lo, box.hi - hi)
    # Basilisk's wheel model delivers the command unchanged (deadband included); at a power
    # bound its |u Omega| >= P_max may swap u for P_max / |Omega|, an ulp away
    np.testing.assert_allclose(applied_torque(u, speeds, limits), u, rtol=0,
                               atol=ULPS * np.finfo(float).eps * float(np.max(limits.max_torque)))
    # the body torque delivered is along the command, scaled by at most 1
    delivered = -array.W @ u
    size = np.linalg.norm(torque_b)
    along = delivered @ torque_b / size
    assert along <= size * (1.0 + REL)
    if np.linalg.norm(delivered) > 1e-12 * size:
        sine = np.linalg.norm(delivered - along * torque_b / size) / np.linalg.norm(delivered)
        assert sine <= ANGLE and along > 0.0, (sine, report.notes)
    COUNTS['step_ticks'] += 1
    COUNTS['step_scaled'] += int(along < size * (1.0 - 1e-9))
    COUNTS['step_bounded_wheels'] += len(report.bounded_wheels)


@settings(max_examples=EXAMPLES)
@given(st.sampled_from(['random', 'random', 'defective']), st.integers(3, 8),
       st.integers(0, 2 ** 32 - 1), st.booleans(), st.booleans(),
       st.sampled_from([0.01, 0.05, 0.2]), st.sampled_from(['linf', 'linf', 'l2', 'blend']),
       st.sampled_from([0.0, 0.5]))
def test_step_keeps_the_wheels_inside_their_bounds(family, n, seed, deadband, power, dt, law,
                                                   gain):
    case = step_case(family, n, seed, deadband, power)
    assume(case is not None)
    check_step(case, dt, law, gain)


@pytest.mark.parametrize('family, n, seed, deadband, power, dt, law, gain', [
    # l2 feed-forward plus null-space torque: u[1] within its upper bound to the last ulp
    ('random', 6, 2347, False, False, 0.01, 'l2', 0.5),
])
def test_step_bounds_hold_to_the_last_ulp(family, n, seed, deadband, power, dt, law, gain):
    check_step(step_case(family, n, seed, deadband, power), dt, law, gain)


# ---------------------------------------------------------------- over the whole period
def wheel_limits_of(draw, n):
    """Draw the limits of n wheels: power and speed limits on some, 0 (none) on others."""
    def each(values):
        return np.array([draw(values) for _ in range(n)])
    tau = each(st.floats(0.01, 1.0))
    inertia = each(st.floats(1e-3, 0.1))
    power = each(st.one_of(st.just(0.0), st.floats(0.1, 100.0)))
    speed = each(st.one_of(st.just(0.0), st.floats(10.0, 1000.0)))
    h_max = inertia * each(st.floats(10.0, 1200.0))
    return WheelLimits.of(n, max_torque=tau, max_momentum=h_max, inertia=inertia,
                          power_limit=power, max_speed=speed)


@st.composite
def period_cases(draw):
    """Draw (limits, speeds, dt, effector updates per period, torques in the box)."""
    n = draw(st.integers(1, 6))
    lim = wheel_limits_of(draw, n)
    top = np.where(lim.max_speed > 0, lim.max_speed, lim.max_momentum / lim.inertia)
    # near zero (a wheel driven through it), anywhere, or near its top speed
    where = [draw(st.sampled_from(['zero', 'any', 'top'])) for _ in range(n)]
    frac = np.array([draw(st.floats(-1.0, 1.0)) for _ in range(n)])
    speeds = np.where(np.array(where) == 'zero', frac * 0.05 * top,
                      np.where(np.array(where) == 'top', np.sign(frac) * (0.9 + 0.12 * abs(frac))
                               * top, frac * top))
    dt = draw(st.sampled_from([0.005, 0.02, 0.1, 1.0, 10.0, 20.0, 100.0]))
    updates = draw(st.sampled_from([1, 10, 100]))
    b = torque_bounds(lim, speeds, dt)
    pick = [draw(st.sampled_from(['lo', 'hi', 'inside'])) for _ in range(n)]
    t = np.array([draw(st.floats(0.0, 1.0)) for _ in range(n)])
    inside = b.lo + t * (b.hi - b.lo)
    u = np.where(np.array(pick) == 'lo', b.lo, np.where(np.array(pick) == 'hi', b.hi, inside))
    return lim, speeds, dt, updates, u


@settings(max_examples=EXAMPLES * 10)
@given(period_cases())
def test_every_torque_of_the_box_holds_over_the_whole_period(case):
    # wheel_plant: Basilisk's limiting at every effector update, the speed exact between
    # them, and |u Omega| at every instant: the torque is delivered and every limit kept
    lim, speeds, dt, updates, u = case
    bad = violations(u, speeds, dt, updates, lim)
    COUNTS['period_wheels'] += len(u)
    COUNTS['period_reversals'] += int(np.sum(np.sign(speeds + u * dt / lim.inertia)
                                             * np.sign(speeds) < 0))
    assert not bad.any(), (speeds[bad], u[bad], dt, updates)


@settings(max_examples=EXAMPLES)
@given(st.integers(0, 2 ** 32 - 1), st.sampled_from([1.0, 10.0, 20.0]),
       st.sampled_from([1, 10]), st.sampled_from([0.0, 0.5]))
def test_the_step_holds_over_a_long_period_near_zero_speed(seed, dt, updates, gain):
    # the step itself (feed-forward, exact bounded allocation, null-space feedback) at a slow
    # control rate, wheels near zero: every wheel through the period on the plant
    rng = np.random.default_rng(seed)
    arr = WheelArray.symmetric(6, 35.26438968, h_max=4.0, tau_max=0.2)
    lim = WheelLimits.of(6, max_torque=0.2, max_momentum=4.0, inertia=0.02,
                         power_limit=rng.uniform(3.0, 30.0), max_speed=rng.uniform(150, 250))
    step = AllocationStep(arr, 0.02, None, StepSettings(null_gain=gain), limits=lim)
    speeds = rng.uniform(-5.0, 5.0, 6)
    torque_B = rng.normal(size=3) * rng.uniform(0.01, 0.5)
    u, _, _ = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0,
                                   dt=dt))
    assert not violations(u, speeds, dt, updates, lim).any()


@settings(max_examples=EXAMPLES)
@given(st.integers(0, 2 ** 32 - 1), st.sampled_from([2, 5, 10, 25]),
       st.sampled_from([0.02, 0.1]))
def test_a_reading_reused_with_its_impulse_keeps_the_wheels_within_their_limits(
        seed, reuse, dt):
    # one reading for `reuse` commands, the impulse since it given: the plant (exact, one
    # effector update per command) never passes max_speed and applies every command
    # (tach_timeout 10 s: the reading stays in use for all of them)
    rng = np.random.default_rng(seed)
    arr = WheelArray.symmetric(6, 35.26438968, h_max=4.0, tau_max=0.2)
    lim = WheelLimits.of(6, max_torque=0.2, max_momentum=4.0, inertia=0.02,
                         power_limit=rng.choice([0.0, 15.0]), max_speed=190.0)
    step = AllocationStep(arr, 0.02, None, StepSettings(tach_timeout=10.0), limits=lim)
    omega = rng.uniform(150.0, 190.0, 6) * rng.choice([-1.0, 1.0], 6)
    torque_B = -(arr.W @ (np.sign(omega) * rng.uniform(0.05, 0.2, 6)))   # outward
    for _ in range(3):
        reading, impulse = omega.copy(), np.zeros(6)
        for k in range(reuse):
            u, _, _ = step.step(StepInputs(torque_B=torque_B, wheel_speeds=reading,
                                           tach_age=k * dt, dt=dt,
                                           impulse=impulse if k else None))
            assert not violations(u, omega, dt, 1, lim).any()
            omega = omega + u * dt / 0.02
            impulse = impulse + u * dt
