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
The health monitor's wiring into the runtime: the torque it judges, and what it may disable.

The monitor (:mod:`rw_allocator.control.health`) judges each wheel from its speed readings
and the torque it was told to apply; these helpers give it the time-weighted modelled applied
torque of the commands held between two readings (:func:`held_until`), say whether its state
carries over a configuration change (:func:`health_model`) and whether disabling failed
wheels would cost the others a body axis (:func:`keeps_axes`).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any, Dict, Sequence

import numpy as np

from rw_allocator.config.config import AllocatorConfig
from rw_allocator.control.wheel_limits import applied_torque
from rw_allocator.geometry.linalg import lost_axes


def held_until(snap: Any, t_ns: int) -> Dict[str, Any]:
    """
    Add the torque held since ``health_since_ns`` up to ``t_ns`` to the health impulse.

    :param snap: the snapshot before the torque changes (its ``last_torques`` held)
    :param t_ns: time the hold ends [ns] (a new command, or a speed reading)
    :return: the snapshot fields to change (``health_impulse``, ``health_held_s``,
        ``health_since_ns``)
    """
    since = snap.health_since_ns
    impulse, held = snap.health_impulse, snap.health_held_s
    if since is not None and t_ns > since and snap.speeds is not None:
        dt = (t_ns - since) * 1e-9
        u = snap.last_torques if snap.last_torques is not None else np.zeros(snap.config.n)
        applied = applied_torque(u, snap.speeds, snap.config.wheel_limits) * dt
        impulse = applied if impulse is None else impulse + applied
        held += dt
    return {'health_impulse': impulse, 'health_held_s': held,
            'health_since_ns': t_ns if since is None else max(since, t_ns)}


def keeps_axes(config: AllocatorConfig, wheels: Sequence[int]) -> bool:
    """
    Tell whether disabling some wheels leaves the others every body axis they have now.

    :param config: the configuration in force
    :param wheels: wheels to disable (indices)
    :return: True when the enabled wheels less these span as many axes as now
    """
    left = np.array(config.enabled, dtype=bool)
    left[list(wheels)] = False
    return lost_axes(config.axes[left]).shape[0] == config.lost_axes.shape[0]


def health_model(config: AllocatorConfig) -> tuple:
    """Return what the health monitor's model depends on (equal: its state carries over)."""
    arrays = (config.tau_max, config.h_max, config.inertia, config.min_torque,
              config.power_limit, config.max_speed, config.friction_coulomb,
              config.friction_static, config.friction_stribeck_speed, config.friction_viscous)
    # the mode is not the model: switching report to disable keeps what was found
    return (config.wheel_names, tuple(np.asarray(a, dtype=float).tobytes() for a in arrays),
            replace(config.health_settings(), mode='report'))
