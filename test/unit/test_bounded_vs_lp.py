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
The bounded allocation (``BoundedAllocator.solve``) against an independent two-stage LP.

Truth (``lp_truth.lp_bounded``, scipy HiGHS): stage 1 ``max s s.t. W u = s y, lo <= u <= hi,
0 <= s <= 1``; stage 2 ``min t s.t. W u = s* y, lo <= u <= hi, -t tau <= u <= t tau``, with y
the part of the command the array reaches (numpy SVD). Arrays: seeded random ones (n = 3..8,
unequal limits) and defective ones (coplanar triples, parallel pairs, rank 2 and rank 1).
Boxes: from the real ``torque_bounds`` at wheel speeds near ``max_speed`` (one-sided),
power-limited (shrunken symmetric), at the momentum limit (one side 0) and mixed; and
synthetic random, one-sided and zero-width boxes. Commands: along seeded directions at
0.3, 0.8, 1.25 and 3 times the current envelope's capacity (an LP), and along directions the
box cannot act in at all (capacity 0).

Checked per command: s and t* equal to the LP's to 1e-9 relative, ``W u = s y`` to 1e-12 of
``s |y|``, ``lo <= u <= hi`` exactly, the gauge equal to the construction's factor (1e-9) and
``s = min(1, 1 / gauge)``, the limiting wheels at a bound. The module prints the largest
relative differences and the number of commands compared.
"""

from collections import defaultdict

from array_cases import defective_array, in_plane, random_array
from lp_truth import capacity_commands, check_bounded
import numpy as np
import pytest
from rw_allocator.allocation.bounded import BoundedAllocator
from rw_allocator.allocation.laws import allocator
from rw_allocator.control.wheel_limits import torque_bounds, WheelLimits
from rw_allocator.geometry.wheel_array import WheelArray

#: s and t* against the LP optimum, relative.
LP_RTOL = 1e-9

#: W u == s y to this fraction of s |y| (or of |W| |u| where the wheels cancel).
EXACT_RTOL = 1e-12

#: Multiples of the current envelope's capacity along a direction: inside and outside.
FACTORS = (0.3, 0.8, 1.25, 3.0)

#: Control period of the speed and momentum headroom [s].
DT = 0.1

#: The largest relative difference of each figure, and the count of commands compared.
WORST = defaultdict(float)


@pytest.fixture(scope='module', autouse=True)
def report_agreement():
    """Print the measured agreement at the end of the module (run with -s to see it)."""
    yield
    print('\n[bounded vs LP] ' + ', '.join(
        f'{k}={v:.3g}' if v < 1 else f'{k}={v:.0f}' for k, v in sorted(WORST.items())))


def note(name: str, value: float) -> None:
    """Keep the largest value of a figure."""
    WORST[name] = max(WORST[name], float(value))


# ---------------------------------------------------------------- arrays
def rank_deficient(name: str, seed: int) -> WheelArray:
    """Return a rank-2 (four wheels in a plane) or rank-1 (three on a line) array."""
    rng = np.random.default_rng(seed)
    if name == 'rank2_plane':
        axes = in_plane([0.3, -0.4, 1.0], [0.2, 1.0, 1.9, 2.7])
    else:
        axes = np.array([[1.0, 2.0, -0.5], [1.0, 2.0, -0.5], [-1.0, -2.0, 0.5]])
    n = len(axes)
    return WheelArray(axes, h_max=rng.uniform(0.5, 2.0, n), tau_max=rng.uniform(0.05, 0.3, n),
                      allow_rank_deficient=True)


def make_array(case) -> WheelArray:
    """Build an array of ARRAYS."""
    family, arg = case
    if family == 'random':
        return random_array(arg, 100 + arg)
    if family == 'rank':
        return rank_deficient(arg, 7)
    return defective_array(arg, seed=len(arg))


ARRAYS = [
    ('random', 3),                            # three wheels: a unique u for each s
    ('random', 4),                            # the usual redundant array
    ('random', 5),                            # five
    ('random', 6),                            # six
    ('random', 7),                            # seven
    ('random', 8),                            # eight
    ('defective', 'xy_plane_four'),           # a coplanar set of four (triples in a plane)
    ('defective', 'all_but_one_coplanar'),    # five coplanar, one off the plane
    ('defective', 'two_planes'),              # two disjoint coplanar triples
    ('defective', 'parallel_pair'),           # a parallel pair on a pyramid
    ('defective', 'antiparallel_pair'),       # a wheel opposite another
    ('defective', 'parallel_pair_in_plane'),  # a parallel pair inside a coplanar triple
    ('defective', 'three_redundant_pairs'),   # +-x, +-y, +-z pairs: a box
    ('defective', 'triple_parallel'),         # three wheels on a line, one reversed
    ('rank', 'rank2_plane'),                  # rank 2: four wheels in one plane
    ('rank', 'rank1_line'),                   # rank 1: three wheels on one line
]

CASE_IDS = [f'{f}-{a}' for f, a in ARRAYS]


# ---------------------------------------------------------------- boxes
def physical_limits(array: WheelArray, inertia: np.ndarray, **extra) -> WheelLimits:
    """Return wheel limits of the array: its tau_max and h_max, the given inertias."""
    return WheelLimits.of(array.n, max_torque=array.tau_max, max_momentum=array.h_max,
                          inertia=inertia, **extra)


def signs(rng, n):
    """Return seeded random signs."""
    return rng.choice([-1.0, 1.0], size=n)


def near_max_speed(array, rng, inertia):
    """Speeds just below (some at or past) max_speed: the outward side shrinks or closes."""
    wmax = array.h_max / inertia * rng.uniform(0.5, 0.9, array.n)
    gap = rng.uniform(-0.2, 2.0, array.n) * array.tau_max * DT / inertia
    speeds = signs(rng, array.n) * np.maximum(wmax - gap, 0.0)
    return physical_limits(array, inertia, max_speed=wmax), speeds


def power_limited(array, rng, inertia):
    """Fast wheels with a power limit P / |Omega| below max_torque: a shrunken box."""
    speeds = signs(rng, array.n) * rng.uniform(0.2, 0.9, array.n) * array.h_max / inertia
    power = rng.uniform(0.2, 0.9, array.n) * array.tau_max * np.abs(speeds)
    return physical_limits(array, inertia, power_limit=power), speeds


def at_momentum_limit(array, rng, inertia):
    """Every other wheel exactly at max_momentum (hi = 0 or lo = 0), the rest anywhere."""
    speeds = rng.uniform(-0.9, 0.9, array.n) * array.h_max / inertia
    full = np.arange(array.n) % 2 == 0
    speeds[full] = signs(rng, int(full.sum())) * array.h_max[full] / inertia[full]
    return physical_limits(array, inertia), speeds


def mixed(array, rng, inertia):
    """Every limit at once, speeds anywhere up to past max_speed."""
    wmax = 0.8 * array.h_max / inertia
    speeds = rng.uniform(-1.05, 1.05, array.n) * wmax
    power = rng.uniform(0.3, 1.5, array.n) * array.tau_max * wmax
    return physical_limits(array, inertia, power_limit=power, max_speed=wmax), speeds


PHYSICAL = {'near_max_speed': near_max_speed, 'power_limited': power_limited,
            'at_momentum_limit': at_momentum_limit, 'mixed': mixed}


def box(array: WheelArray, state: str, seed: int):
    """Return (lo, hi) [N m] of a state of STATES."""
    rng = np.random.default_rng(seed)
    tau = array.tau_max
    n = array.n
    if state in PHYSICAL:
        lim, speeds = PHYSICAL[state](array, rng, rng.uniform(0.01, 0.05, n))
        bounds = torque_bounds(lim, speeds, DT)
        return np.array(bounds.lo), np.array(bounds.hi)
    lo = -tau * rng.uniform(0.0, 1.0, n)
    hi = tau * rng.uniform(0.0, 1.0, n)
    if state == 'one_sided':
        up = rng.uniform(size=n) < 0.5
        lo[up] = 0.0
        hi[~up] = 0.0
    elif state == 'zero_width':
        shut = rng.choice(n, size=max(1, n - 3), replace=False)
        lo[shut] = 0.0
        hi[shut] = 0.0
    return lo, hi


STATES = [
    'near_max_speed',     # torque_bounds: speeds near max_speed, outward side J dOmega / dt
    'power_limited',      # torque_bounds: P / |Omega| on both sides, below max_torque
    'at_momentum_limit',  # torque_bounds: J |Omega| = max_momentum, outward side 0
    'mixed',              # torque_bounds: every limit, speeds up to past max_speed
    'random_box',         # synthetic: lo in [-tau, 0], hi in [0, tau]
    'one_sided',          # synthetic: every wheel has one side 0
    'zero_width',         # synthetic: n - 3 wheels (at least one) with lo = hi = 0
]


# ---------------------------------------------------------------- the comparison
def cases(array, lo, hi, seed, count=2):
    """Return (command, gauge) pairs along seeded directions (lp_truth.capacity_commands)."""
    directions = np.random.default_rng(seed).normal(size=(count, 3))
    return capacity_commands(array.W, lo, hi, directions, FACTORS)


def check_command(alloc, array, c, gauge, lo, hi):
    """Compare one bounded allocation with the two-stage LP; keep the differences."""
    got = alloc.solve(c, lo, hi)
    assert alloc.gauge(c, lo, hi) == got.utilization
    for name, value in check_bounded(got, array.W, c, lo, hi, array.tau_max, gauge=gauge,
                                     lp_rtol=LP_RTOL, exact_rtol=EXACT_RTOL).items():
        note(name, value)
    WORST['commands'] += 1
    return got


@pytest.mark.parametrize('state', STATES)
@pytest.mark.parametrize('case', ARRAYS, ids=CASE_IDS)
def test_bounded_matches_the_lp(case, state):
    array = make_array(case)
    alloc = BoundedAllocator(array)
    seed = 1000 * ARRAYS.index(case) + STATES.index(state)
    lo, hi = box(array, state, seed)
    assert np.all(lo <= 0.0) and np.all(hi >= 0.0)
    scaled = 0
    for c, gauge in cases(array, lo, hi, seed + 1):
        scaled += check_command(alloc, array, c, gauge, lo, hi).scale < 1.0
    assert scaled >= 1, 'the table should reach outside the current envelope'


@pytest.mark.parametrize('case', ARRAYS, ids=CASE_IDS)
def test_static_box_equals_the_linf_law(case):
    # with lo = -tau, hi = tau the bounded allocation is today's L-inf (saturated along
    # its direction outside the envelope), to 1e-12 relative
    array = make_array(case)
    tau = array.tau_max
    alloc = BoundedAllocator(array)
    linf = allocator(array, 'linf', 'torque')
    for c, gauge in cases(array, -tau, tau, 77, count=3):
        got = check_command(alloc, array, c, gauge, -tau, tau)
        ref = linf.allocate(c, saturate=True)
        assert got.utilization == pytest.approx(linf.allocate(c).utilization, rel=1e-12)
        assert got.scale == pytest.approx(ref.scale, rel=1e-12)
        gap = np.max(np.abs(got.u - ref.values)) / np.max(tau)
        assert gap <= 1e-12, (c, got.u, ref.values)
        note('static_vs_linf_u_rel', gap)


@pytest.mark.parametrize('case', [ARRAYS[3], ARRAYS[6], ARRAYS[14]],
                         ids=[CASE_IDS[3], CASE_IDS[6], CASE_IDS[14]])
def test_zero_command_and_closed_box(case):
    array = make_array(case)
    alloc = BoundedAllocator(array)
    lo, hi = box(array, 'random_box', 5)
    # no command: nothing to do, whatever the box
    got = alloc.solve(np.zeros(3), lo, hi)
    assert got.scale == 1.0 and got.utilization == 0.0 and got.peak_fraction == 0.0
    assert not np.any(got.u)
    # every wheel shut (lo = hi = 0): no command can be delivered, s = 0, u = 0
    shut = np.zeros(array.n)
    c = np.array([0.3, -0.5, 0.8]) * np.mean(array.tau_max)
    got = alloc.solve(c, shut, shut)
    assert got.scale == 0.0 and not np.any(got.u)
    assert got.utilization > 1e12
