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
Control-axes subsets (Basilisk's ``controlAxes_B``) against Basilisk's own rwMotorTorque cases.

Basilisk's ``test_rwMotorTorqueParametrized.py`` (src/fswAlgorithms/effectorInterfaces/
rwMotorTorque/_UnitTest/) runs ``numControlAxes`` in {0, 1, 2, 3} x ``numWheels`` in {2, 4,
MAX_EFF_CNT = 36} x ``RWAvailMsg`` in {NO, ON, OFF, MIXED} (48 cases) with the request
``Lr = [1, -0.5, 0.7]`` [N m] and the axes below; its truth is
``Support/results_rwMotorTorque.computeTorqueU``: ``u = -(C Gs)^T ((C Gs)(C Gs)^T)^-1 C Lr``
over the available wheels, all zero when fewer wheels are available than control axes.
``test_rwMotorTorque.py`` pins one case (3 axes, 4 wheels) to literal values. Here that truth
is restated in numpy (:func:`basilisk_truth`) and ``BoundedAllocator.l2`` must reproduce it to
1e-12 with our sign convention (``W u = -torque_B``, ``torque_B = Lr``, so ``c = -Lr``).

Cases (1 and 2 control axes: 24 of Basilisk's; 3 axes: 12; 0 axes, "no control axes", is
not one of ours: ``control_axes`` takes 1 to 3 rows):
- available wheels at least the control axes: reproduced to 1e-12 (17 with 1-2 axes, 5 with
  3 axes);
- fewer available wheels than control axes (1 with 1-2 axes, 4 with 3 axes): Basilisk outputs
  zero torque silently; ours allocates the reachable part exactly (the minimum-norm u of the
  projected command, checked against numpy's pseudo-inverse) and leaves the rest unallocated;
- no wheel available (OFF: 6 with 1-2 axes, 3 with 3 axes): Basilisk outputs zero; an array of
  no wheels is refused with a ValueError (the node reports it, it does not allocate).

Then L-inf on the control subspace: ``solve`` against the two-stage LP (lp_truth) on the same
arrays and on random ones with random, non-orthogonal control axes, to 1e-9.
"""

from collections import defaultdict

from array_cases import random_array
from lp_truth import capacity_commands, check_bounded, control_basis
import numpy as np
import pytest
from rw_allocator.allocation.bounded import BoundedAllocator
from rw_allocator.geometry.wheel_array import WheelArray

#: Basilisk's request Lr [N m]: the body torque the wheels must produce (our torque_B).
REQUEST = np.array([1.0, -0.5, 0.7])

#: Basilisk's axes of 2 and 4 wheels (GsMatrix_B, one spin axis per 3 values).
GS_4 = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0],
                 [0.5773502691896258, 0.5773502691896258, 0.5773502691896258]])

#: Basilisk's axes of MAX_EFF_CNT = 36 wheels (GsMatrix_B of the parametrized test).
GS_36 = np.array([
    0.4835867893995201, 0.7025829597277155, 0.5220354411517549,
    0.6274167231454653, 0.4634123147571517, 0.6257773422303058,
    0.4927675437195689, 0.3909468277672152, 0.7773935462269635,
    0.2791305379092009, 0.20278639222840245, 0.9385967301954065,
    0.1742148051521812, 0.9353106472878886, 0.3079662233682429,
    0.7408864742367625, 0.30733781515416325, 0.5971856492492805,
    0.49166240509756476, 0.11024265612126483, 0.863779275153674,
    0.08522980139648922, 0.5635691254043687, 0.8216603445736381,
    0.5169183283391889, 0.6482094982986043, 0.5591242153068406,
    0.5539478507672101, 0.4352935184619988, 0.7096910112262675,
    0.08177103922211226, 0.7185493168899821, 0.6906521384470449,
    0.5424303480563135, 0.8034905566669417, 0.24530031156636306,
    0.6791649825098244, 0.25103926707369056, 0.6897203874901293,
    0.6662787689368599, 0.6695372377111813, 0.32831766535181106,
    0.28428078464167594, 0.5440295499812461, 0.7894404880867942,
    0.8881073966834958, 0.007176386091829566, 0.4595799728433832,
    0.7043700914244455, 0.20398698108861654, 0.6798912308987893,
    0.5913513581668906, 0.7154722881784563, 0.3720255045596441,
    0.5353927164036736, 0.8292977052562882, 0.1600623480977027,
    0.5626385603464779, 0.5530980227747188, 0.6144269099038059,
    0.8047402627946283, 0.5179828986694456, 0.2899772855298006,
    0.6435726414836709, 0.49863310510036174, 0.5806714059015666,
    0.2533767502100278, 0.8066673674024603, 0.533936307831739,
    0.051675625147813466, 0.741898369799065, 0.6685180914942186,
    0.6705007071467579, 0.243658731626882, 0.700756180292173,
    0.6124322825812726, 0.6044312394389204, 0.5094993386086216,
    0.5025822950964116, 0.49662160344788164, 0.7076567103083798,
    0.4875326918964735, 0.8575174427431412, 0.16424283766253403,
    0.3659744927810267, 0.8415919620749859, 0.39722240622155974,
    0.6205921515961875, 0.5508152351685801, 0.5580931446303532,
    0.20125257120061574, 0.7022636474963218, 0.6828785924235018,
    0.4318909377763495, 0.6786025351852008, 0.5941117883924572,
    0.6839787443692367, 0.6598940110591041, 0.31098709204629277,
    0.35743175000357147, 0.8343049491885353, 0.4197353878920623,
    0.8124751056450826, 0.35669421673672336, 0.46114362020262967,
    0.04721328350343224, 0.8901899787392832, 0.45313652204714083,
]).reshape(36, 3)

#: Basilisk's controlAxes_B by numControlAxes.
CONTROL = {1: np.array([[1.0, 0.0, 0.0]]),
           2: np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]),
           3: np.eye(3)}

#: The literal truth of test_rwMotorTorque.py (3 axes, 4 wheels, all available) [N m].
LITERAL_4 = np.array([-0.8, 0.7000000000000001, -0.5, -0.3464101615137755])

#: Reproduction of Basilisk's truth, relative to |u|.
BASILISK_RTOL = 1e-12

#: The largest relative difference of each figure, and counts of the cases.
WORST = defaultdict(float)


@pytest.fixture(scope='module', autouse=True)
def report_agreement():
    """Print the measured agreement at the end of the module (run with -s to see it)."""
    yield
    print('\n[control axes vs Basilisk] '
          + ', '.join(f'{k}={v:.3g}' if v < 1 else f'{k}={v:.0f}'
                      for k, v in sorted(WORST.items())))


def note(name: str, value: float) -> None:
    """Keep the largest value of a figure."""
    WORST[name] = max(WORST[name], float(value))


def basilisk_axes(num_wheels: int) -> np.ndarray:
    """Return Basilisk's spin axes of the parametrized test, (num_wheels, 3)."""
    return GS_36 if num_wheels == 36 else GS_4[:num_wheels]


def available(num_wheels: int, avail_msg: str) -> np.ndarray:
    """Return the available wheels of a Basilisk RWAvailMsg case (MIXED: the first half)."""
    if avail_msg in ('NO', 'ON'):
        return np.ones(num_wheels, dtype=bool)
    if avail_msg == 'OFF':
        return np.zeros(num_wheels, dtype=bool)
    return np.arange(num_wheels) < num_wheels // 2


def basilisk_truth(control: np.ndarray, gs: np.ndarray, lr: np.ndarray,
                   avail: np.ndarray) -> np.ndarray:
    """
    Restate ``results_rwMotorTorque.computeTorqueU`` in numpy: Basilisk's motor torques.

    :param control: controlAxes_B, (m, 3)
    :param gs: spin axes, (n, 3)
    :param lr: the requested body torque Lr [N m], (3,)
    :param avail: the available wheels, (n,) bool
    :return: u [N m], (n,): zero for unavailable wheels, all zero with fewer available wheels
        than control axes
    """
    m = control.shape[0]
    u = np.zeros(gs.shape[0])
    if int(avail.sum()) < m:
        return u
    cgs = control @ gs[avail].T                    # (m, n_avail)
    u[avail] = -cgs.T @ np.linalg.solve(cgs @ cgs.T, control @ lr)
    return u


BASILISK_CASES = [(axes, wheels, msg) for axes in (1, 2, 3) for wheels in (2, 4, 36)
                  for msg in ('NO', 'ON', 'OFF', 'MIXED')]


def case_id(case):
    """Name a Basilisk case like its parametrization."""
    return '{}axes-{}wheels-{}'.format(*case)


@pytest.mark.parametrize('case', BASILISK_CASES, ids=case_id)
def test_basilisk_rw_motor_torque_cases(case):
    num_axes, num_wheels, avail_msg = case
    control = CONTROL[num_axes]
    gs = basilisk_axes(num_wheels)
    avail = available(num_wheels, avail_msg)
    truth = basilisk_truth(control, gs, REQUEST, avail)
    WORST[f'cases_{num_axes}_axes'] += 1
    if not avail.any():
        # OFF: Basilisk outputs zero torque; no array of zero wheels exists here
        assert not np.any(truth)
        with pytest.raises(ValueError, match=r'at least 1 wheels'):
            WheelArray(gs[avail], allow_rank_deficient=True)
        WORST['no_wheel_refused'] += 1
        return
    array = WheelArray(gs[avail], allow_rank_deficient=True)
    alloc = BoundedAllocator(array, control_axes=control)
    c = -REQUEST                                  # c = -torque_B, torque_B = Lr
    u = np.zeros(num_wheels)
    u[avail] = alloc.l2(c)
    if int(avail.sum()) >= num_axes:
        # reproduced: Basilisk's own truth, and its delivered C (-Gs u) = C Lr
        gap = np.linalg.norm(u - truth) / np.linalg.norm(truth)
        assert gap <= BASILISK_RTOL, (u, truth)
        np.testing.assert_allclose(control @ (-gs.T @ u), control @ REQUEST, rtol=0,
                                   atol=1e-12 * np.linalg.norm(REQUEST))
        note('basilisk_u_rel', gap)
        WORST['reproduced'] += 1
        return
    # fewer wheels than axes: Basilisk's silent zero; ours, the reachable part exactly
    assert not np.any(truth)
    a = control @ array.W
    ref = np.linalg.pinv(a) @ (control @ c)
    np.testing.assert_allclose(u[avail], ref, rtol=0, atol=1e-12 * np.linalg.norm(ref))
    assert np.linalg.norm(ref) > 0.1
    WORST['reachable_part_where_basilisk_gives_zero'] += 1


def test_basilisk_literal_case():
    # test_rwMotorTorque.py: 3 control axes, 4 wheels, all available, literal truth
    alloc = BoundedAllocator(WheelArray(GS_4), control_axes=CONTROL[3])
    u = alloc.l2(-REQUEST)
    np.testing.assert_allclose(u, LITERAL_4, rtol=0, atol=1e-12 * np.linalg.norm(LITERAL_4))
    np.testing.assert_allclose(basilisk_truth(CONTROL[3], GS_4, REQUEST, np.ones(4, bool)),
                               LITERAL_4, rtol=0, atol=1e-15)


@pytest.mark.parametrize('n, m, seed', [
    (3, 1, 11),    # three wheels, one control axis
    (4, 1, 12),    # four wheels, one axis
    (4, 2, 13),    # four wheels, two axes
    (6, 2, 14),    # six wheels, two axes
    (8, 1, 15),    # eight wheels, one axis
    (8, 2, 16),    # eight wheels, two axes
    (5, 3, 17),    # five wheels, three skewed axes (the same constraint as the body axes)
])
def test_l2_with_random_control_axes(n, m, seed):
    # non-orthogonal unit control axes: the minimum-norm u of C W u = C c does not depend on
    # the basis of the control rows, so Basilisk's formula with the raw rows is the truth
    array = random_array(n, seed)
    rng = np.random.default_rng(seed)
    control = rng.normal(size=(m, 3))
    control /= np.linalg.norm(control, axis=1)[:, None]
    alloc = BoundedAllocator(array, control_axes=control)
    for torque_b in rng.normal(size=(5, 3)):
        truth = basilisk_truth(control, array.axes, torque_b, np.ones(n, dtype=bool))
        u = alloc.l2(-torque_b)
        gap = np.linalg.norm(u - truth) / np.linalg.norm(truth)
        assert gap <= BASILISK_RTOL, (u, truth)
        note('random_axes_l2_rel', gap)


# ---------------------------------------------------------------- L-inf on the subspace
#: Multiples of the current envelope's capacity along a direction: inside and outside.
FACTORS = (0.3, 0.8, 1.25, 3.0)

LINF_CASES = [
    ('basilisk', 4, 1, 'static'),     # Basilisk's 4 wheels, x controlled, +-tau
    ('basilisk', 4, 2, 'static'),     # Basilisk's 4 wheels, x and y controlled
    ('basilisk', 36, 1, 'static'),    # Basilisk's 36 wheels, x controlled
    ('basilisk', 36, 2, 'static'),    # Basilisk's 36 wheels, x and y controlled
    ('basilisk', 4, 2, 'box'),        # Basilisk's 4 wheels, x and y, a random box
    ('basilisk', 36, 2, 'box'),       # Basilisk's 36 wheels, x and y, a random box
    ('basilisk', 2, 2, 'box'),        # Basilisk's 2 wheels (x, y): the unique solution
    ('random', 4, 1, 'box'),          # random array and axis
    ('random', 5, 2, 'box'),          # random array and two skewed axes
    ('random', 6, 2, 'one_sided'),    # every wheel one-sided
    ('random', 7, 1, 'one_sided'),    # one axis, one-sided wheels
    ('random', 8, 2, 'static'),       # eight wheels, +-tau
    ('random', 6, 3, 'box'),          # three skewed axes: the full constraint
]


def linf_setup(family, n, m, state, seed):
    """Return (array, control axes, lo, hi) of a LINF_CASES row."""
    rng = np.random.default_rng(seed)
    if family == 'basilisk':
        axes = basilisk_axes(n)
        array = WheelArray(axes, tau_max=rng.uniform(0.05, 0.3, n),
                           allow_rank_deficient=n < 3)
        control = CONTROL[m]
    else:
        array = random_array(n, seed)
        control = rng.normal(size=(m, 3))
        control /= np.linalg.norm(control, axis=1)[:, None]
    tau = array.tau_max
    lo, hi = -tau.copy(), tau.copy()
    if state != 'static':
        lo *= rng.uniform(0.0, 1.0, n)
        hi *= rng.uniform(0.0, 1.0, n)
    if state == 'one_sided':
        up = rng.uniform(size=n) < 0.5
        lo[up] = 0.0
        hi[~up] = 0.0
    return array, control, lo, hi


@pytest.mark.parametrize('family, n, m, state', LINF_CASES,
                         ids=['-'.join(map(str, row)) for row in LINF_CASES])
def test_linf_on_the_control_subspace_matches_the_lp(family, n, m, state):
    seed = 300 + LINF_CASES.index((family, n, m, state))
    array, control, lo, hi = linf_setup(family, n, m, state, seed)
    alloc = BoundedAllocator(array, control_axes=control)
    q = control_basis(control)
    directions = np.vstack([-REQUEST, np.random.default_rng(seed).normal(size=(2, 3))])
    for c, gauge in capacity_commands(array.W, lo, hi, directions, FACTORS, control):
        got = alloc.solve(c, lo, hi)
        assert alloc.gauge(c, lo, hi) == got.utilization
        found = check_bounded(got, array.W, c, lo, hi, array.tau_max, control, gauge)
        for name, value in found.items():
            note(f'linf_{name}', value)
        # the uncontrolled components are free: the command is its controlled part
        np.testing.assert_allclose(got.command, q.T @ (q @ got.command), rtol=0,
                                   atol=1e-13 * np.linalg.norm(c))
        WORST['linf_commands'] += 1


def rotation(axis, angle: float) -> np.ndarray:
    """Return the rotation matrix about ``axis`` by ``angle`` [rad] (Rodrigues)."""
    k = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(angle) * cross + (1.0 - np.cos(angle)) * cross @ cross


@pytest.mark.parametrize('m, eps', [
    (1, 1e-2),   # a wheel 10 mrad from perpendicular to the one control axis
    (1, 1e-3),   # 1 mrad (projected axes resolved: a sine of 3e-14 is rounding)
    (1, 1e-5),   # 10 urad, still above RESOLUTION_SINE
    (2, 1e-2),   # a wheel 10 mrad from the normal of the control plane
    (2, 3e-4),   # 0.3 mrad (not 'a wheel must lie in the plane of two others')
    (2, 1e-5),   # 10 urad
])
def test_a_wheel_nearly_perpendicular_to_the_control_axes(m, eps):
    # rotated control axes and a pyramid: every projected axis lies exactly on the control
    # line (m = 1) or in the control plane (m = 2); rounding of the projection of a wheel
    # with a small gain must not make them look unresolved
    frame = rotation([1.0, 2.0, 3.0], 0.7)
    normal = frame[1] if m == 1 else frame[2]
    extra = np.cos(eps) * normal + np.sin(eps) * frame[0]
    array = WheelArray(np.vstack([WheelArray.symmetric(4, 35.0).axes @ frame.T, extra]),
                       tau_max=np.random.default_rng(5).uniform(0.05, 0.3, 5))
    control = frame[:m]
    alloc = BoundedAllocator(array, control_axes=control)
    rng = np.random.default_rng(int(1 / eps))
    for torque_b in rng.normal(size=(3, 3)):
        truth = basilisk_truth(control, array.axes, torque_b, np.ones(array.n, dtype=bool))
        assert np.linalg.norm(alloc.l2(-torque_b) - truth) <= BASILISK_RTOL * np.linalg.norm(
            truth)
    tau = array.tau_max
    lo, hi = -tau * rng.uniform(0.2, 1.0, 5), tau * rng.uniform(0.2, 1.0, 5)
    for c, gauge in capacity_commands(array.W, lo, hi, rng.normal(size=(2, 3)), FACTORS,
                                      control):
        got = alloc.solve(c, lo, hi)
        check_bounded(got, array.W, c, lo, hi, tau, control, gauge)
