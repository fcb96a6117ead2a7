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

"""rw_allocator: exact L-inf reaction-wheel torque and momentum allocation for ROS 2."""

from rw_allocator.allocation.bounded import BoundedAllocation, BoundedAllocator
from rw_allocator.allocation.envelope import BoxEnvelope, Envelope, PairTable
from rw_allocator.allocation.laws import (
    allocate_blend, allocate_l2, allocate_linf, Allocation, allocator, BlendAllocator,
    L2Allocator, LAWS, LinfAllocator)
from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.step import AllocationStep
from rw_allocator.control.wheel_limits import applied_torque, torque_bounds, WheelLimits
from rw_allocator.geometry.wheel_array import KINDS, WheelArray

__version__ = '0.1.0'

__all__ = [
    'AllocationStep', 'Allocation', 'BlendAllocator', 'BoundedAllocation', 'BoundedAllocator',
    'BoxEnvelope', 'Envelope', 'FrictionModel', 'KINDS', 'L2Allocator', 'LAWS',
    'LinfAllocator', 'PairTable', 'WheelArray', 'WheelLimits', 'allocate_blend', 'allocate_l2',
    'allocate_linf', 'allocator', 'applied_torque', 'torque_bounds',
]
