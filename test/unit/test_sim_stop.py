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
What a campaign asks of the simulator: a settled stop, a CPU time limit, a seed.

The truth for the settled stop is the same scenario run for its whole duration: the stopped
run must be that run's first ticks, bit for bit, and end at the first tick the criterion
holds in it.
"""

import dataclasses

import numpy as np
import pytest
from rw_allocator.sim.loop import SettledStop, SimTimeout, simulate, WheelFailure
from rw_allocator.sim.scenarios import get_scenario

STOP = SettledStop(error_deg=0.01, hold_s=5.0)


def _first_settled(error_deg: np.ndarray, limit: float, hold: int, first: int) -> int:
    """Return the first tick k >= first whose ``hold`` ticks before it are all below limit."""
    for k in range(max(first, hold), len(error_deg)):
        if np.all(error_deg[k - hold:k] < limit):
            return k
    return len(error_deg) - 1


@pytest.mark.parametrize('failures, first_s', [
    ((), 0.0),
    # a failure detected after the slew has settled: the run goes on through it
    ((WheelFailure(time=100.0, wheel=2, detection_delay=1.0),), 101.0),
])
def test_a_settled_run_ends_where_the_whole_run_first_meets_the_criterion(failures, first_s):
    sc = dataclasses.replace(get_scenario('slew30_z', duration=150.0), failures=failures)
    whole = simulate(sc)
    stopped = simulate(sc, stop=STOP)
    hold = int(round(STOP.hold_s / sc.dt))
    k = _first_settled(whole.error_deg, STOP.error_deg, hold, hold + int(round(first_s / sc.dt)))
    assert len(stopped.t) == k + 1 < len(whole.t)
    assert stopped.t[-1] >= first_s + STOP.hold_s
    assert np.all(stopped.error_deg[-1 - hold:-1] < STOP.error_deg)
    for name in ('q', 'omega_B', 'wheel_speeds', 'u_applied', 'error_deg'):
        np.testing.assert_array_equal(getattr(stopped, name), getattr(whole, name)[:k + 1],
                                      err_msg=name)


def test_a_run_that_never_settles_lasts_its_duration():
    sc = get_scenario('slew30_z', duration=20.0)            # a 30 deg slew takes longer
    assert len(simulate(sc, stop=STOP).t) == len(simulate(sc).t) == 201


@pytest.mark.parametrize('kwargs, reason', [
    ({'error_deg': 0.0}, r'error_deg must be finite and > 0 \[deg\], got 0.0'),
    ({'hold_s': -1.0}, r'hold_s must be finite and >= 0 \[s\], got -1.0'),
    ({'error_deg': float('nan'), 'hold_s': float('inf')},
     r'error_deg must be .*; hold_s must be finite'),
])
def test_a_bad_settled_stop_is_refused_with_every_reason(kwargs, reason):
    with pytest.raises(ValueError, match='invalid settled stop: ' + reason):
        SettledStop(**kwargs)


def test_a_run_beyond_its_cpu_limit_raises_timeout():
    sc = get_scenario('slew30_z', duration=100.0)
    with pytest.raises(SimTimeout, match=r"scenario 'slew30_z': more than 0.01 s of CPU"):
        simulate(sc, cpu_limit_s=0.01)
    assert len(simulate(sc, cpu_limit_s=60.0).t) == 1001


def test_the_seed_alone_decides_the_tachometer_noise():
    base = get_scenario('slew30_z', duration=10.0, tach_noise=0.05)
    a = simulate(dataclasses.replace(base, seed=7))
    b = simulate(dataclasses.replace(base, seed=7))
    c = simulate(dataclasses.replace(base, seed=8))
    np.testing.assert_array_equal(a.wheel_speeds_measured, b.wheel_speeds_measured)
    np.testing.assert_array_equal(a.q, b.q)
    assert not np.array_equal(a.wheel_speeds_measured, c.wheel_speeds_measured)
