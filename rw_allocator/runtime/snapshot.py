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
The configuration in force and everything that must stay consistent with it, swapped whole.

:class:`Candidate` is a validated configuration with what it needs built (its allocation
step's facet tables, the health monitor, the ``~/config`` text); :class:`Snapshot` is the
state that really is the state: the configuration, its step, the timer periods and the
step's horizon ``dt``, the last report, the wheel speeds of these wheels, the step state, the
health monitor's state and the counters. :func:`swapped` is the configuration swap: the
snapshot of a candidate, keeping of the old one what is still valid under it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any, Mapping, Optional, Tuple

import numpy as np

from rw_allocator.config.config import AllocatorConfig, speed_target_reasons
from rw_allocator.control.health import HealthMonitor, HealthState, HealthVerdict
from rw_allocator.control.step import AllocationStep, StepReport, StepState
from rw_allocator.runtime.config_topic import config_yaml
from rw_allocator.runtime.health_wiring import health_model
from rw_allocator.runtime.inputs import jump_threshold_ns, NS
from rw_allocator.runtime.status import INPUT_FAULTS, scaled, status_key


def build_step(config: AllocatorConfig) -> AllocationStep:
    """
    Build the allocation step of a configuration (every facet table, once).

    :param config: the configuration
    :return: the step over every configured wheel, with the configuration's enabled flags,
        inertias, :meth:`~AllocatorConfig.step_settings`, wheel limits, friction, control
        axes and fixed speed targets
    :raises ValueError: ``'invalid configuration: ...'``, when the step refuses what the
        configuration's own checks let through (a configuration error like any other)
    """
    try:
        return AllocationStep(config.array(), config.inertia, config.enabled,
                              config.step_settings(), limits=config.wheel_limits,
                              friction=config.friction, control_axes=config.control_axes,
                              speed_targets=config.wheel_speed_targets)
    except ValueError as exc:
        raise ValueError(f'invalid configuration: {exc}') from None


@dataclass(frozen=True)
class Candidate:
    """A validated configuration with its allocation step and health monitor built."""

    config: AllocatorConfig
    step: AllocationStep
    health: Optional[HealthMonitor] = None  #: None when ``health.mode`` is off
    #: the ``~/config`` text of the configuration, when built with a node name
    yaml: Optional[str] = None

    @classmethod
    def of(cls, config: AllocatorConfig, node_name: Optional[str] = None) -> 'Candidate':
        """
        Build what a configuration needs before it can be applied (nothing is applied).

        :param config: the validated configuration
        :param node_name: the node's fully qualified name: the ``~/config`` text is written
            too (so that the swap does not write it), None for none
        :return: the candidate
        :raises ValueError: ``'invalid configuration: ...'`` when the step or the health
            monitor refuse what the configuration's own checks let through
        """
        step = build_step(config)
        text = None if node_name is None else config_yaml(config, node_name)
        if config.health_mode == 'off':
            return cls(config, step, None, text)
        try:
            monitor = HealthMonitor(config.health_settings(), config.wheel_limits,
                                    config.friction)
        except ValueError as exc:
            raise ValueError(f'invalid configuration: {exc}') from None
        return cls(config, step, monitor, text)


def _period_ns(rate_hz: float) -> int:
    return int(float(1.0 / rate_hz) * NS)


def settled(snap: 'Snapshot', report: StepReport, state: StepState) -> 'Snapshot':
    """Return the snapshot after a step: its report, state, step and scaled counts."""
    torque_steps, momentum_steps = snap.steps
    if report.mode == 'momentum':
        momentum_steps += 1
    else:
        torque_steps += 1
    # torque commands scaled along their direction (a momentum tick's rate limiting is not
    # a command of its own: it says so in its status and diagnostics)
    scaled_ = snap.scaled + (report.mode == 'torque' and scaled(report))
    # the diagnostic level can only change with these flags: recompute it only then
    # the step's torques are what the wheels apply until the next (the health monitor's
    # model; every handler settles the pending step before it reads them)
    return snap.but(report=report, status_key=status_key(report, snap.config),
                    step_state=state, steps=(torque_steps, momentum_steps), scaled=scaled_,
                    last_torques=report.wheel_torques)


def counted(faults: Mapping[str, int], kind: str) -> Mapping[str, int]:
    """Return the fault counts with one more of ``kind`` (a new read-only mapping)."""
    counts = dict(faults)
    counts[kind] += 1
    return MappingProxyType(counts)


@dataclass(frozen=True, eq=False)
class Snapshot:
    """
    Everything that must stay consistent with one configuration, replaced whole.

    The report and the step state are those of this wheel configuration (``config_id``), the
    wheel speeds and speed targets those of these wheels (names), the health monitor's
    state that of this configuration's monitor model (restarted when it changes); the
    counters (``faults``,
    ``steps``, ``clock_jumps``, ``scaled``) carry over from one configuration to the next.
    """

    config: AllocatorConfig                 #: the configuration in force
    step: AllocationStep                    #: its allocation step (facet tables)
    #: the step's horizon ``1 / control_rate_hz`` [s]: the loop period over which the
    #: torque bounds' speed and momentum headroom apply (torque mode too)
    dt: float
    control_period_ns: int                  #: momentum-mode control period [ns]
    diagnostics_period_ns: int              #: diagnostics period [ns]
    status_period_ns: int                   #: least time between two statuses [ns], 0: none
    #: how far the time may step back without a clock jump (``stamp_tolerance``) [ns]
    jump_ns: int
    #: rejected inputs by kind (:data:`INPUT_FAULTS`)
    faults: Mapping[str, int] = field(
        default_factory=lambda: MappingProxyType(dict.fromkeys(INPUT_FAULTS, 0)))
    steps: Tuple[int, int] = (0, 0)         #: steps run: (torque commands, momentum ticks)
    clock_jumps: int = 0                    #: clock jumps handled (:meth:`handle_clock_jump`)
    scaled: int = 0                         #: commands scaled along their direction
    inputs_lost: int = 0                    #: inputs the middleware lost (message_lost)
    commands_dropped: int = 0               #: commands received and not answered
    report: Optional[StepReport] = None     #: last report of this configuration
    status_key: Optional[tuple] = None      #: :func:`status_key` of that report
    step_state: StepState = StepState()     #: what the step carries to its next tick
    speeds: Optional[np.ndarray] = None     #: last accepted wheel speeds [rad/s], (n,)
    speeds_t_ns: int = 0                    #: their time (stamp, or receive time) [ns]
    #: last accepted ``wheel_speed_targets`` [rad/s], (n,); None: the configured ones
    speed_targets: Optional[np.ndarray] = None
    #: the wheel torques [N m] (n,) of the last step (what the wheels were told to apply
    #: until the next), None before the first
    last_torques: Optional[np.ndarray] = None
    #: the wheel health monitor of this configuration, None when ``health.mode`` is off
    health_monitor: Optional[HealthMonitor] = None
    health_state: Optional[HealthState] = None     #: its state
    health: Optional[HealthVerdict] = None         #: its latest verdict, None before one
    #: wheels the health monitor disabled since the start (``health.mode`` disable)
    health_disabled: Tuple[str, ...] = ()
    #: the modelled applied impulse [N m s] (n,) of the torques held since the last speed
    #: reading, their total time [s] and the time the last of them started [ns]: the health
    #: monitor takes their time-weighted mean, not the last command alone
    health_impulse: Optional[np.ndarray] = None
    health_held_s: float = 0.0
    health_since_ns: Optional[int] = None

    @classmethod
    def of(cls, candidate: Candidate, **state: Any) -> 'Snapshot':
        """
        Build the snapshot of a configuration.

        :param candidate: the configuration and its step
        :param state: the state fields to carry over (``faults``, ``steps``, ...)
        :return: the snapshot
        """
        cfg = candidate.config
        monitor = candidate.health
        if monitor is not None and 'health_monitor' not in state:
            state.update(health_monitor=monitor, health_state=monitor.initial(), health=None)
        return cls(cfg, candidate.step, 1.0 / cfg.control_rate_hz,
                   _period_ns(cfg.control_rate_hz),
                   _period_ns(cfg.diagnostics_rate_hz),
                   _period_ns(cfg.status_rate_hz) if cfg.status_rate_hz > 0.0 else 0,
                   jump_threshold_ns(cfg), **state)

    def but(self, **changes: Any) -> 'Snapshot':
        """
        Return a copy with some state fields changed (``dataclasses.replace``, but cheaper).

        The copy takes this snapshot's field values and then ``changes`` as they are (no
        ``__init__`` runs: on every step, ``replace`` cost a few microseconds before the
        answer could go out).

        :param changes: {field name: new value}
        :return: the new snapshot
        :raises TypeError: a name that is not a field
        """
        return copied(self, _SNAPSHOT_FIELDS, changes)


def copied(record: Any, names: frozenset, changes: Mapping[str, Any]) -> Any:
    """
    Return a copy of a frozen dataclass with some fields changed, without running ``__init__``.

    :param record: the record
    :param names: its field names (the ones ``changes`` may name)
    :param changes: {field name: new value}
    :return: the copy
    :raises TypeError: a name that is not a field
    """
    if not names.issuperset(changes):
        unknown = sorted(changes.keys() - names)
        raise TypeError(f'{type(record).__name__} has no field(s) {unknown}')
    new = object.__new__(type(record))
    state = record.__dict__.copy()
    state.update(changes)
    object.__setattr__(new, '__dict__', state)
    return new


#: The field names of :class:`Snapshot` (what :meth:`Snapshot.but` may change).
_SNAPSHOT_FIELDS = frozenset(f.name for f in fields(Snapshot))


def swapped(old: Snapshot, candidate: Candidate) -> Snapshot:
    """
    Return the snapshot of a candidate, keeping of the old one what stays valid under it.

    The counters carry over. The last report and the step state carry over only while the
    wheel configuration (``config_id``: names, axes, limits, inertias, enabled flags) stays,
    so ``/diagnostics`` never show a report made under other limits or other enabled wheels;
    the wheel speeds (and the last torques) carry over while the wheels (their names, hence
    their number and order) stay; the topic's speed targets while they are within the new
    limits. The health monitor's state carries over a change that leaves its model alone
    (:func:`~rw_allocator.runtime.health_wiring.health_model`), a wheel enabled again being
    judged afresh; a wheel enabled again leaves the monitor's list of disabled ones.

    :param old: the snapshot in force
    :param candidate: the prepared configuration
    :return: the new snapshot
    """
    cfg = candidate.config
    same_wheels = cfg.wheel_names == old.config.wheel_names
    same_id = cfg.config_id == old.config.config_id
    health = {}
    if cfg == old.config:
        health = {'health_monitor': old.health_monitor, 'health_state': old.health_state,
                  'health': old.health}
    elif (candidate.health is not None and old.health_monitor is not None
          and health_model(cfg) == health_model(old.config)):
        # a change elsewhere (enabled, the law, gains: the monitor's own disable among them)
        # keeps its state, so a latched failure stays failed
        back = np.asarray(cfg.enabled) & ~np.asarray(old.config.enabled)
        state = (candidate.health.restart(old.health_state, clear=back) if back.any()
                 else old.health_state)
        health = {'health_monitor': candidate.health, 'health_state': state,
                  'health': candidate.health.verdict(state),
                  'health_impulse': old.health_impulse, 'health_held_s': old.health_held_s,
                  'health_since_ns': old.health_since_ns}
    disabled = tuple(name for name in old.health_disabled if not (
        name in cfg.wheel_names and cfg.enabled[cfg.wheel_names.index(name)]))
    targets = old.speed_targets if same_wheels else None
    if targets is not None and speed_target_reasons(targets, cfg.max_speed, cfg.inertia,
                                                    cfg.h_max):
        targets = None
    return Snapshot.of(
        candidate, faults=old.faults, steps=old.steps, clock_jumps=old.clock_jumps,
        scaled=old.scaled, inputs_lost=old.inputs_lost,
        commands_dropped=old.commands_dropped, report=old.report if same_id else None,
        status_key=old.status_key if same_id else None,
        step_state=old.step_state if same_id else StepState(),
        speeds=old.speeds if same_wheels else None,
        speeds_t_ns=old.speeds_t_ns if same_wheels else 0,
        speed_targets=targets,
        last_torques=old.last_torques if same_wheels else None,
        health_disabled=disabled, **health)
