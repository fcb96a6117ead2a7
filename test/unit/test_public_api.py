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

"""The package's public API survives the layout: every documented name imports from the top."""

import importlib

import pytest

# (name, the module that defines it)
PUBLIC = [
    ('WheelArray', 'rw_allocator.geometry.wheel_array'),
    ('KINDS', 'rw_allocator.geometry.wheel_array'),
    ('Envelope', 'rw_allocator.allocation.envelope'),
    ('PairTable', 'rw_allocator.allocation.envelope'),
    ('LinfAllocator', 'rw_allocator.allocation.laws'),
    ('L2Allocator', 'rw_allocator.allocation.laws'),
    ('BlendAllocator', 'rw_allocator.allocation.laws'),
    ('Allocation', 'rw_allocator.allocation.laws'),
    ('allocate_linf', 'rw_allocator.allocation.laws'),
    ('allocate_l2', 'rw_allocator.allocation.laws'),
    ('allocate_blend', 'rw_allocator.allocation.laws'),
    ('allocator', 'rw_allocator.allocation.laws'),
    ('LAWS', 'rw_allocator.allocation.laws'),
    ('AllocationStep', 'rw_allocator.control.step'),
    ('BoundedAllocator', 'rw_allocator.allocation.bounded'),
    ('BoundedAllocation', 'rw_allocator.allocation.bounded'),
    ('BoxEnvelope', 'rw_allocator.allocation.envelope'),
    ('WheelLimits', 'rw_allocator.control.wheel_limits'),
    ('torque_bounds', 'rw_allocator.control.wheel_limits'),
    ('applied_torque', 'rw_allocator.control.wheel_limits'),
    ('FrictionModel', 'rw_allocator.control.friction'),
]


@pytest.mark.parametrize('name, module', PUBLIC)
def test_public_name_is_the_layer_object(name, module):
    import rw_allocator
    assert getattr(rw_allocator, name) is getattr(importlib.import_module(module), name)
    assert name in rw_allocator.__all__


def test_the_readme_call_works():
    import numpy as np
    from rw_allocator import allocate_linf, WheelArray
    array = WheelArray.symmetric(6, 35.26438968, h_max=4.0, tau_max=0.2)
    batch = np.random.default_rng(0).normal(size=(1000, 3))
    h = allocate_linf(array, batch)
    assert h.shape == (1000, 6)
    np.testing.assert_allclose(h @ array.W.T, batch, rtol=0, atol=1e-12)


def test_equal_arrays_hash_equal_and_share_their_allocator():
    # -0.0 == 0.0: equal arrays (array_equal) must hash equal, or the allocator cache splits
    from rw_allocator import allocator, WheelArray
    a = WheelArray([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    b = WheelArray([[1.0, -0.0, 0.0], [0.0, 1.0, -0.0], [-0.0, 0.0, 1.0]])
    assert a == b and hash(a) == hash(b)
    assert allocator(a, 'linf', 'torque') is allocator(b, 'linf', 'torque')
