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

"""Wheel-axis constructions shared by the test modules (defective arrays)."""

import numpy as np


def in_plane(normal, phis):
    """Return unit axes at angles phis in the plane normal to ``normal``."""
    m = np.asarray(normal, dtype=float)
    m = m / np.linalg.norm(m)
    b1 = np.cross(m, [1.0, 0.0, 0.0] if abs(m[0]) < 0.9 else [0.0, 1.0, 0.0])
    b1 /= np.linalg.norm(b1)
    b2 = np.cross(m, b1)
    phis = np.asarray(phis, dtype=float)
    return np.cos(phis)[:, None] * b1 + np.sin(phis)[:, None] * b2
