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

"""Wheel arrays and commands shared by the test modules (random and defective arrays)."""

import numpy as np
from rw_allocator.geometry.wheel_array import WheelArray


def in_plane(normal, phis):
    """Return unit axes at angles phis in the plane normal to ``normal``."""
    m = np.asarray(normal, dtype=float)
    m = m / np.linalg.norm(m)
    b1 = np.cross(m, [1.0, 0.0, 0.0] if abs(m[0]) < 0.9 else [0.0, 1.0, 0.0])
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(m, b1)
    phis = np.asarray(phis, dtype=float)
    return np.cos(phis)[:, None] * b1 + np.sin(phis)[:, None] * b2


def random_array(n, seed, h_range=(0.5, 2.0)):
    """Seeded random array: Gaussian axes, unequal momentum and torque limits."""
    rng = np.random.default_rng(seed)
    return WheelArray(rng.normal(size=(n, 3)), h_max=rng.uniform(*h_range, n),
                      tau_max=rng.uniform(0.05, 0.3, n))


def defective_axes(name):
    """Axes of a defective array (three or more coplanar, or parallel), by name."""
    x, y, z = np.eye(3)
    pyramid = WheelArray.symmetric(4, 35.0).axes
    if name == 'xy_plane_four':
        return np.vstack([in_plane(z, [0.1, 0.9, 1.7, 2.6]), [[0.2, 0.3, 0.9], [-0.4, 0.1, 0.8]]])
    if name == 'tilted_plane_five':
        return np.vstack([in_plane([1.0, 2.0, 3.0], [0.0, 0.5, 1.2, 2.0, 2.9]),
                          [[0.3, -0.8, 0.5], [0.9, 0.2, -0.1]]])
    if name == 'parallel_pair':
        return np.vstack([pyramid, pyramid[:1]])
    if name == 'antiparallel_pair':
        return np.vstack([pyramid, -pyramid[2:3]])
    if name == 'parallel_pair_in_plane':
        plane = in_plane([0.2, -0.5, 1.0], [0.3, 1.1, 2.2])
        return np.vstack([plane, plane[1:2], [[0.7, 0.6, 0.2], [-0.3, 0.9, 0.4]]])
    if name == 'two_planes':
        return np.vstack([in_plane(z, [0.2, 1.3, 2.5]), in_plane(x, [0.4, 1.5, 2.7])])
    if name == 'planes_sharing_an_axis':
        return np.array([x, y, (x + y) / np.sqrt(2), z, (x - z) / np.sqrt(2),
                         [0.4, 0.5, 0.6]])
    if name == 'three_redundant_pairs':
        return np.array([x, x, y, -y, z, z])
    if name == 'triple_parallel':
        return np.array([x, x, -x, y, z, [0.5, 0.5, 0.7]])
    if name == 'pyramid_with_in_plane_wheels':
        extra = pyramid[0] + pyramid[2]
        return np.vstack([pyramid, extra, pyramid[1] - 0.5 * pyramid[3], -pyramid[1]])
    if name == 'all_but_one_coplanar':
        return np.vstack([in_plane(z, [0.0, 0.7, 1.4, 2.1, 2.8]), [[0.1, 0.2, 1.0]]])
    raise KeyError(name)


def limited(axes, seed):
    """Return an array of the given axes with seeded unequal limits."""
    rng = np.random.default_rng(seed)
    n = len(axes)
    return WheelArray(axes, h_max=rng.uniform(0.5, 2.0, n), tau_max=rng.uniform(0.05, 0.3, n))


def defective_array(name, seed=0):
    """Return a defective array with seeded unequal limits."""
    return limited(defective_axes(name), seed)


def commands(array, kind, count, seed):
    """Seeded commands from well inside to well outside the envelope."""
    rng = np.random.default_rng(seed)
    scale = float(np.sum(array.limits(kind)))
    return rng.normal(size=(count, 3)) * rng.uniform(0.05, 0.9, (count, 1)) * scale / 2
