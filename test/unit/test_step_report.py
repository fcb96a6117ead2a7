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
The report fields of the allocation step against independent truth, on seeded random cases.

Truth, written plainly here from the wheel torques the step commanded, the speeds and the
configuration: the saturation codes, the speed separation (over every pair of enabled
wheels), the zero band, the time to saturation, the wheels at a bound tighter than
max_torque, the delivered and unallocated torque (with the modelled friction), and the
envelope gauges from a minimax LP (scipy HiGHS). The cases mix the three laws, disabled
wheels, wheels at their momentum limit, the zero band, power and speed limits, the friction
feed-forward and momentum mode, several commands per reading (what one reading gives is kept
between them) and a report built by a fresh step for the same tick (equal bit for bit).
"""

import dataclasses
import math

from lp_truth import lp_minimax
import numpy as np
import pytest
from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.step import AllocationStep, StepInputs, StepSettings, StepState
from rw_allocator.control.wheel_limits import BOUND_TORQUE, WheelLimits
from rw_allocator.geometry.wheel_array import WheelArray

TAU = 0.2          # [N m]
H_MAX = 4.0        # [N m s]
J = 0.02           # [kg m^2]
MARGIN = 1e-3      # momentum_limit_margin of the settings
TOL = 1e-9         # the saturation tolerance (a fraction of the limit)


def case(seed):
    """Return (step, settings, friction, a random generator) of one seeded configuration."""
    rng = np.random.default_rng(seed)
    n = int(rng.choice([5, 6]))
    arr = WheelArray.symmetric(n, 35.26 if n == 6 else 40.0, h_max=H_MAX, tau_max=TAU)
    enabled = np.ones(n, dtype=bool)
    if rng.random() < 0.4:
        enabled[rng.integers(n)] = False
    law = ('linf', 'l2', 'blend')[seed % 3]
    settings = StepSettings(
        law=law, blend_k=0.4 if law == 'blend' else 0.0,
        null_gain=float(rng.choice([0.0, 0.5])),
        min_speed_separation=float(rng.choice([0.0, 5.0])),
        zero_speed_band=float(rng.choice([0.0, 10.0])),
        momentum_limit_margin=MARGIN, friction_feedforward=bool(rng.random() < 0.4))
    limits = {}
    if seed % 2:
        limits = {'power_limit': 6.0, 'max_speed': 195.0}
    friction = None
    if rng.random() < 0.5:
        friction = FrictionModel.of(n, coulomb=0.002, viscous=1e-5)
    lim = WheelLimits.of(n, max_torque=TAU, max_momentum=H_MAX, inertia=J, **limits)
    step = AllocationStep(arr, J, enabled, settings, limits=lim, friction=friction)
    return step, settings, friction, rng


def reading(rng, n):
    """Return wheel speeds [rad/s]: spread out, some in the zero band, one at its limit."""
    speeds = rng.uniform(-190.0, 190.0, n) * rng.choice([1.0, 0.05])
    if rng.random() < 0.4:
        speeds[rng.integers(n)] = (H_MAX / J) * rng.choice([-1.0, 1.0])   # at h_max
    return speeds


def gauge(wmat, limits, c):
    """Return the L-inf envelope gauge of c over wheels with limits (LP minimax)."""
    if not np.any(c):
        return 0.0
    return lp_minimax(wmat, limits, c, tolerance=1e-10)[0]


def check(step, settings, friction, inputs, u, rep):
    """Check a report's fields against truth computed here."""
    n = step.n
    en = step.enabled
    W = step.array.W
    speeds, fresh = inputs.wheel_speeds, inputs.tach_age <= settings.tach_timeout
    momentum = inputs.momentum_B is not None
    if speeds is not None and momentum:
        speeds = J * speeds / J            # momentum mode reports on h / J
    h = None if speeds is None else J * inputs.wheel_speeds
    # saturation: disabled beats momentum beats torque
    sat = np.where(np.abs(u) >= TAU * (1 - TOL), 1, 0)
    if h is not None:
        sat[np.abs(h) >= H_MAX * (1 - MARGIN)] = 2
    sat[~en] = 3
    assert rep.saturation.tolist() == sat.tolist()
    # speed figures over the enabled wheels
    if speeds is None or en.sum() < 2:
        assert rep.min_speed_separation == math.inf
    else:
        w = speeds[en]
        pairs = np.abs(np.subtract.outer(w, w))[~np.eye(w.size, dtype=bool)]
        assert rep.min_speed_separation == pairs.min()
    band = settings.zero_speed_band
    zero = () if speeds is None or band == 0 else tuple(
        k for k in range(n) if en[k] and abs(speeds[k]) < band)
    assert rep.wheels_in_zero_band == zero
    # time for a wheel driven outward to reach h_max
    tts = math.inf
    if h is not None:
        for k in range(n):
            if en[k] and u[k] * h[k] > 0:
                tts = min(tts, max(H_MAX - abs(h[k]), 0.0) / abs(u[k]))
    assert rep.time_to_saturation == tts
    # the wheels at a speed, power or momentum bound tighter than max_torque
    lo, hi = rep.lower_bounds, rep.upper_bounds
    bounded = tuple(k for k in range(n) if en[k] and (
        (u[k] >= hi[k] - TAU * TOL and rep.upper_bound_by[k] > BOUND_TORQUE)
        or (u[k] <= lo[k] + TAU * TOL and rep.lower_bound_by[k] > BOUND_TORQUE)))
    assert rep.bounded_wheels == bounded
    assert np.all(lo[~en] == 0.0) and np.all(hi[~en] == 0.0)
    # the torque delivered, with the modelled friction on fresh speeds
    f = friction.torque(inputs.wheel_speeds) if (
        friction is not None and fresh and inputs.wheel_speeds is not None) else np.zeros(n)
    np.testing.assert_allclose(rep.achieved_torque_B, -(W @ (u + f)), rtol=0, atol=1e-15)
    if not momentum:
        np.testing.assert_allclose(rep.unallocated_torque_B,
                                   rep.torque_B - rep.achieved_torque_B, rtol=0, atol=0)
    # null-space feedback: in null(W) of the enabled wheels, zero on the others
    assert np.max(np.abs(W @ rep.null_space_torque)) <= 1e-15
    assert np.all(rep.null_space_torque[~en] == 0.0)
    # momentum utilization: the envelope gauge of the measured momentum (of the command in
    # momentum mode)
    if momentum:
        H = inputs.momentum_B
    else:
        H = None if h is None else W[:, en] @ h[en]
    if H is None:
        assert math.isnan(rep.momentum_utilization)
    else:
        truth = gauge(W[:, en], np.full(en.sum(), H_MAX), H)
        assert rep.momentum_utilization == pytest.approx(truth, rel=1e-9, abs=1e-12)
    if momentum:
        assert rep.mode == 'momentum'
        return
    # the L-inf torque-envelope gauge of the command; the law's own fraction for L-inf
    env = gauge(W[:, en], np.full(en.sum(), TAU), -rep.torque_B)
    assert rep.envelope_utilization == pytest.approx(env, rel=1e-9, abs=1e-12)
    if settings.law == 'linf':
        assert rep.torque_utilization == rep.envelope_utilization
    if not rep.bounds_measured or np.all(hi[en] >= TAU) and np.all(lo[en] <= -TAU):
        # the static envelope: scaled back, the wheels at +-max_torque stop it
        if rep.torque_utilization > 1.0 and friction is None:
            at = tuple(k for k in range(n) if abs(u[k]) >= TAU * (1 - TOL))
            assert rep.limiting_wheels == at
    if not settings.friction_feedforward or friction is None:
        assert np.all(rep.friction_torque == 0.0)


@pytest.mark.parametrize('seed', range(12))
def test_report_fields_match_truth(seed):
    step, settings, friction, rng = case(seed)
    fresh_step, _, _, _ = case(seed)
    n = step.n
    state = StepState()
    counts = {'momentum': 0, 'at_limit': 0, 'scaled': 0, 'bounded': 0}
    for _ in range(4):
        speeds = reading(rng, n)
        for _ in range(3):                    # several commands on the same reading
            kw = {'wheel_speeds': speeds, 'tach_age': float(rng.choice([0.0, 0.0, 1.0]))}
            if rng.random() < 0.25:
                kw['momentum_B'] = rng.normal(scale=3.0, size=3)
            else:
                kw['torque_B'] = rng.normal(scale=float(rng.choice([0.05, 0.4])), size=3)
            inputs = StepInputs(**kw)
            u, new_state, finish = step.command(inputs, state)
            rep = finish()
            check(step, settings, friction, inputs, u, rep)
            # the same tick on a step that has kept nothing of this reading
            fresh_step._tach = None
            u2, _, rep2 = fresh_step.step(inputs, state)
            assert u.tobytes() == u2.tobytes()
            for f in dataclasses.fields(rep):
                a, b = getattr(rep, f.name), getattr(rep2, f.name)
                if isinstance(a, np.ndarray):
                    assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), f.name
                else:
                    assert a == b or (a != a and b != b), f.name
            state = new_state
            counts['momentum'] += rep.mode == 'momentum'
            counts['at_limit'] += 2 in rep.saturation.tolist()
            counts['scaled'] += rep.torque_utilization > 1.0
            counts['bounded'] += bool(rep.bounded_wheels)
    assert sum(counts.values()) > 0


def test_the_cases_cover_every_kind_of_report():
    """The seeded cases reach momentum mode, momentum limits, scaling and active bounds."""
    seen = {'momentum': 0, 'at_limit': 0, 'scaled': 0, 'bounded': 0, 'zero_band': 0,
            'disabled': 0, 'friction': 0}
    for seed in range(12):
        step, settings, friction, rng = case(seed)
        state = StepState()
        for _ in range(4):
            speeds = reading(rng, step.n)
            for _ in range(3):
                kw = {'wheel_speeds': speeds, 'tach_age': float(rng.choice([0.0, 0.0, 1.0]))}
                if rng.random() < 0.25:
                    kw['momentum_B'] = rng.normal(scale=3.0, size=3)
                else:
                    kw['torque_B'] = rng.normal(scale=float(rng.choice([0.05, 0.4])), size=3)
                _, state, rep = step.step(StepInputs(**kw), state)
                seen['momentum'] += rep.mode == 'momentum'
                seen['at_limit'] += 2 in rep.saturation.tolist()
                seen['scaled'] += rep.torque_utilization > 1.0
                seen['bounded'] += bool(rep.bounded_wheels)
                seen['zero_band'] += bool(rep.wheels_in_zero_band)
                seen['disabled'] += 3 in rep.saturation.tolist()
                seen['friction'] += bool(np.any(rep.friction_torque))
    assert all(v > 0 for v in seen.values()), seen
