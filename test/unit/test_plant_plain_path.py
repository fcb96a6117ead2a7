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
The plant's RK4 step over Python floats against the numpy equations it stands in for.

``Plant.rk4`` takes the float path when no wheel is seized, no external torque acts and no
wheel is on Basilisk's Stribeck branch; the truth here is RK4 written out over
``Plant.derivatives`` (the numpy equations), on random states and torques, with and without
friction, for 3 to 12 wheels.
"""

import numpy as np
import pytest
from rw_allocator.control.friction import FrictionModel
from rw_allocator.geometry.wheel_array import WheelArray
from rw_allocator.sim import dynamics
from rw_allocator.sim.dynamics import INERTIA_B, Plant


@pytest.fixture
def plain_steps(monkeypatch):
    """Count the steps the float path takes (a list that grows by one per step)."""
    steps = []
    rk4 = dynamics._PlainTerms.rk4

    def counted(self, *args):
        steps.append(1)
        return rk4(self, *args)

    monkeypatch.setattr(dynamics._PlainTerms, 'rk4', counted)
    return steps


def numpy_rk4(plant, x, dt, u, stribeck=None):
    z = np.zeros(3)
    k1 = plant.derivatives(x, u, z, stribeck)
    k2 = plant.derivatives(x + 0.5 * dt * k1, u, z, stribeck)
    k3 = plant.derivatives(x + 0.5 * dt * k2, u, z, stribeck)
    k4 = plant.derivatives(x + dt * k3, u, z, stribeck)
    out = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out[0:4] /= np.linalg.norm(out[0:4])
    return out


@pytest.mark.parametrize('n', [3, 4, 6, 12])
@pytest.mark.parametrize('friction', [None, {'coulomb': 1e-3, 'viscous': 5e-6,
                                             'limit_cycle_speed': 0.05}])
def test_the_float_path_is_the_numpy_equations(n, friction, plain_steps):
    rng = np.random.default_rng(19 + n)
    array = WheelArray.symmetric(n, 35.26438968, h_max=4.0, tau_max=0.2) if n > 3 else \
        WheelArray(np.eye(3), h_max=4.0, tau_max=0.2)
    fr = None if friction is None else FrictionModel.of(n, **friction)
    plant = Plant(array, rng.uniform(0.01, 0.03, n), INERTIA_B, friction=fr)
    flags = np.zeros(n, dtype=bool)
    for _ in range(300):
        q = rng.normal(size=4)
        x = np.concatenate([q / np.linalg.norm(q), rng.normal(size=3) * 0.02,
                            rng.normal(size=n) * rng.choice([1e-4, 1.0]), rng.normal(size=3)])
        u = rng.normal(size=n) * 0.1
        dt = float(rng.choice([0.005, 0.05, 0.5]))
        got = plant.rk4(x, dt, u, np.zeros(3), flags)            # the float path
        np.testing.assert_allclose(got, numpy_rk4(plant, x, dt, u, flags), rtol=1e-13,
                                   atol=1e-15)
    assert len(plain_steps) == 300


def test_an_external_torque_or_a_seized_wheel_takes_the_numpy_path(plain_steps):
    plant = Plant(WheelArray.symmetric(4, 35.26438968, h_max=4.0, tau_max=0.2), 0.02,
                  INERTIA_B)
    x = np.concatenate([[0.0, 0.0, 0.0, 1.0], [0.01, -0.02, 0.0], [0.5, -0.2, 0.1, 0.0],
                        [0.0, 0.0, 0.0]])
    u = np.array([0.1, -0.1, 0.05, 0.0])
    tau = np.array([1e-3, 0.0, 0.0])
    stuck = np.array([False, True, False, False])
    got = plant.rk4(x, 0.1, u, tau, None, stuck)
    assert got[7 + 4:].any()                     # the inertial momentum moved: tau counted
    plant.rk4(x, 0.1, u, tau)
    plant.rk4(x, 0.1, u, np.zeros(3), None, stuck)
    assert not plain_steps                       # each of the two on its own: numpy
    free = plant.rk4(x, 0.1, u, np.zeros(3))
    assert not np.allclose(got, free)
    assert len(plain_steps) == 1


@pytest.mark.parametrize('flags', [None, 'all', 'none'])
def test_a_stribeck_branch_takes_the_numpy_path_unless_no_wheel_is_on_it(flags, plain_steps):
    # stribeck=None is the stateless model: the branch wherever stribeck_speed > 0
    n = 4
    fr = FrictionModel.of(n, coulomb=1e-3, viscous=5e-6, static=3e-3, stribeck_speed=2.0)
    plant = Plant(WheelArray.symmetric(n, 35.26438968, h_max=4.0, tau_max=0.2), 0.02,
                  INERTIA_B, friction=fr)
    x = np.concatenate([[0.0, 0.0, 0.0, 1.0], [0.01, -0.02, 0.0], [0.01, -0.02, 0.005, 0.0],
                        [0.0, 0.0, 0.0]])
    u = np.array([0.1, -0.1, 0.05, 0.0])
    stribeck = {None: None, 'all': np.ones(n, dtype=bool), 'none': np.zeros(n, dtype=bool)}[flags]
    got = plant.rk4(x, 0.1, u, np.zeros(3), stribeck)
    np.testing.assert_allclose(got, numpy_rk4(plant, x, 0.1, u, stribeck), rtol=1e-13,
                               atol=1e-15)
    assert len(plain_steps) == (flags == 'none')
