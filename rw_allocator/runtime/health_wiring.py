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
wheels would cost the others a body axis (:func:`keeps_axes`); :func:`judged` runs the
monitor on a reading; :func:`outliers` and :func:`outliers_reset` are its outlier counter.
"""

from __future__ import annotations

from dataclasses import replace
from types import MappingProxyType
from typing import Any, Dict, Optional, Sequence, Tuple

import numpy as np

from rw_allocator.config.config import AllocatorConfig
from rw_allocator.control.health import HEALTH_FAILED
from rw_allocator.control.wheel_limits import applied_torque
from rw_allocator.geometry.linalg import lost_axes
from rw_allocator.runtime.outputs import ParameterRequest


def held_until(snap: Any, t_ns: int) -> Dict[str, Any]:
    """
    Add the torque held since ``health_since_ns`` up to ``t_ns`` to the health impulse.

    The model limits the torque at the monitor's last accepted reading of each wheel (an
    outlier says nothing about the speed), or at ``snap.speeds`` before it has one.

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
        speeds = snap.speeds
        state = snap.health_state
        if state is not None and state.stamp.shape == speeds.shape:
            speeds = np.where(np.isfinite(state.stamp), state.speeds, speeds)
        applied = applied_torque(u, speeds, snap.config.wheel_limits) * dt
        impulse = applied if impulse is None else impulse + applied
        held += dt
    return {'health_impulse': impulse, 'health_held_s': held,
            'health_since_ns': t_ns if since is None else max(since, t_ns)}


def outliers(snap: Any) -> int:
    """
    Count the readings the health monitor found outliers, over every wheel.

    :param snap: the snapshot
    :return: the count since the monitor started or the counters were reset (0 when off)
    """
    state = snap.health_state
    return 0 if state is None else int(state.outliers.sum())


def outliers_reset(snap: Any) -> Dict[str, Any]:
    """
    Zero the health monitor's outlier counter (``reset_counters``).

    :param snap: the snapshot
    :return: the snapshot fields to change (none when the monitor is off)
    """
    monitor, state = snap.health_monitor, snap.health_state
    if monitor is None or state is None:
        return {}
    state = monitor.without_outliers(state)
    health = snap.health
    if health is not None:
        health = replace(health, outliers=state.outliers)
    return {'health_state': state, 'health': health}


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


def judged(snap: Any, now: int, t: int, prev: Optional[np.ndarray], prev_t: int,
           speeds: np.ndarray, evidence: bool) -> Tuple[Any, Optional[ParameterRequest], bool]:
    """
    Run the health monitor on an accepted speed reading taken at ``t`` [ns].

    The applied torque is the time-weighted mean, over the interval since the previous
    reading, of the model's torques (:func:`applied_torque`: Basilisk's limiting at the
    previous reading's speeds) of the commands held in it. An interval without that evidence
    (the first reading, one after a gap longer than ``tach_timeout``, ``evidence`` False:
    after an inactive spell or in speed-only momentum mode) only starts a new window; latched
    failures stay. In ``disable`` mode a wheel newly failed is disabled through the same change
    as ``wheel_enabled`` (a :class:`ParameterRequest` with its ``reason``), unless the others
    would lose a body axis without it (then it stays failed, ERROR, and enabled).

    :param snap: the snapshot, with the new reading in it
    :param now: receive time [ns]
    :param t: the reading's time [ns]
    :param prev: the previous reading [rad/s], (n,), or None
    :param prev_t: its time [ns]
    :param speeds: the reading [rad/s], (n,)
    :param evidence: the torque commanded over the interval is the wheels' (the node active,
        not in speed-only momentum mode)
    :return: (the new snapshot, the disable request or None, whether the verdict changed)
    """
    cfg = snap.config
    monitor = snap.health_monitor
    held = held_until(snap.but(speeds=prev), t) if prev is not None else {}
    impulse, held_s = held.get('health_impulse'), held.get('health_held_s', 0.0)
    state = snap.health_state
    gap = prev is not None and t - prev_t > cfg.tach_timeout * 1e9
    if gap or not evidence or impulse is None or held_s <= 0.0:
        state = monitor.restart(state)              # no evidence over this interval
        u_applied = np.zeros(cfg.n)
    else:
        u_applied = impulse / held_s
    state, verdict = monitor.update(state, t * 1e-9, speeds, u_applied, cfg.enabled)
    old = snap.health
    new = snap.but(health_state=state, health=verdict, health_impulse=None, health_held_s=0.0,
                   health_since_ns=t)
    # every failed wheel still enabled that the monitor has not disabled yet: a new failure,
    # or one latched in report mode before a switch to disable
    failed = [k for k in range(cfg.n) if verdict.status[k] == HEALTH_FAILED
              and cfg.enabled[k] and cfg.wheel_names[k] not in snap.health_disabled]
    request = None
    if cfg.health_mode == 'disable' and failed and keeps_axes(cfg, failed):
        names = tuple(cfg.wheel_names[k] for k in failed)
        enabled = [bool(x) and k not in failed for k, x in enumerate(cfg.enabled)]
        new = new.but(health_disabled=snap.health_disabled + names)
        request = ParameterRequest(
            now, MappingProxyType({'enabled': enabled}), 'invalid_enable',
            f'health monitor: wheel(s) {" ".join(names)} failed (torque not delivered): '
            f'disabled')
    return new, request, old is None or not np.array_equal(old.status, verdict.status)
