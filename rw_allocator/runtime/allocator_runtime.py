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
The allocator's rules as a functional core: messages and times in, output records out.

:class:`AllocatorRuntime` is the whole ``allocator_node`` minus ROS. Each ``handle_*`` method
takes the receive time [ns] (the node's clock, or a bag's log time) and a message, applies the
input rules (finite values, wheel names, lengths, stamps, feed-forward timeout, momentum mode)
and returns what the node publishes as plain records (:class:`CommandOutput`,
:class:`StatusOutput`, :class:`DiagnosticOutput`, :class:`ConfigOutput`), the rejections it
logs (:class:`Rejection`) and the parameter changes it must route through its parameter server
(:class:`ParameterRequest`). There are no hooks and no subclasses: ``allocator_node`` and the
offline replay both call these methods and turn the records into messages; what goes in which
message field is decided here, once (``joint_state_fields``, ``wheel_status_fields``, ...).

Answer first (issue 10): a command's wheel torques go out before its report is built.
:meth:`AllocatorRuntime.answer_torque` (and :meth:`~AllocatorRuntime.answer_control_tick`)
returns the :class:`CommandOutput`; :meth:`~AllocatorRuntime.settle` then builds the report
and returns the :class:`StatusOutput` and any diagnostics. Every other method settles a
pending step first (its outputs come first in that method's list), so a report is never
paired with another configuration; ``handle_torque`` is both in one call.

Input rules added by issue 9: a JointState that repeats a name is rejected; wheel speeds older
than ``tach_timeout`` are not given to the step at all (stale data neither feed the null space
back nor hold a wheel at its momentum limit), and diagnostics say the tachometer is stale;
``/diagnostics`` go out at their rate, a change of level at once when this period's status
has not gone out yet (never one per rejected input, whatever the inputs: at most one status
per diagnostics period); a ``now`` more than ``stamp_tolerance`` before the latest one is a
clock jump (:meth:`handle_clock_jump`): stamp history, wheel speeds, feed-forward and timers
restart on the new time line, and the jump is counted (``clock_jumps``) and reported. A
state-file write that failed (:meth:`AllocatorRuntime.handle_state_write`) is an ERROR until
one succeeds.

State that belongs together lives in one immutable :class:`Snapshot` (configuration, its
allocation step, the timer periods, the last report, the wheel speeds of
these wheels, the step state and the counters), replaced whole on every change. Applying a
configuration (:meth:`AllocatorRuntime.apply`) builds a new snapshot that keeps the last
report only while the wheel configuration (``config_id``) stays the same, so a report made
under other wheels, limits or enabled flags can never be read against the new configuration.

Issue 11: the step gets the configuration's wheel limits, friction, control axes and fixed
speed targets (:func:`build_step`) and, in torque mode too, ``dt = 1 / control_rate_hz`` as
the horizon of the speed and momentum headroom of its torque bounds. ``wheel_speed_targets``
(JointState velocity, names and stamps as ``wheel_speeds``, values within ``max_speed`` and
``max_momentum``) override the fixed targets until the wheels change or the clock jumps. With
``health.mode`` report or disable, every accepted speed reading goes through the
:class:`~rw_allocator.control.health.HealthMonitor` with the modelled applied torque
(:func:`~rw_allocator.control.wheel_limits.applied_torque`) of the commands held since the
previous reading, time-weighted; its state is in the snapshot, carried over a change that
leaves its model alone and restarted by one that does or by a clock jump. A suspect wheel is a
WARN, a failed one an ERROR, by name; in disable mode a failed wheel is disabled through the
same :class:`ParameterRequest` as ``wheel_enabled`` (so it is kept in the state file), unless
the others would lose a body axis without it.
The status records carry the per-wheel bounds (``~/wheel_bounds``) and health
(``~/wheel_health``).

Message objects are read by field name only (``header.stamp``, ``vector``, ``name``,
``velocity``, ``data``, ``node``, ``new_parameters``), which rclpy's and rosbags' messages
share; :func:`parameter_value` knows the ``rcl_interfaces/msg/ParameterValue`` type codes
(duck-typed, so no ROS import is needed here).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, fields, replace
import functools
import math
from types import MappingProxyType
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from rw_allocator.config.config import (AllocatorConfig, config_from_parameters,
                                        speed_target_reasons)
from rw_allocator.control.health import HEALTH_FAILED, HealthMonitor, HealthState, HealthVerdict
from rw_allocator.control.step import (AllocationStep, StepInputError, StepInputs, StepReport,
                                       StepState)
from rw_allocator.control.wheel_limits import applied_torque
from rw_allocator.geometry.linalg import lost_axes
from rw_allocator.runtime import topics
from rw_allocator.runtime.config_topic import config_yaml
from rw_allocator.runtime.status import (CLOCK_JUMPS, COMMANDS_DROPPED, COUNTERS,
                                         diagnostic_name, DIAGNOSTIC_SUFFIX,
                                         diagnostic_values, health_texts, INPUT_FAULTS,
                                         INPUTS_LOST, scaled, SCALED_COMMANDS, status_key,
                                         status_level, STATUS_NAMES, status_values)

#: Nanoseconds per second.
NS = 1_000_000_000

#: The node's name as ``/parameter_events`` gives it, without a namespace.
NODE_NAME = 'allocator_node'

#: ``rcl_interfaces/msg/ParameterValue.type`` codes and the field that holds each value.
_PARAMETER_VALUE_FIELDS = {
    1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
    5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
    8: 'double_array_value', 9: 'string_array_value'}

#: The note diagnostics add while the wheel speeds' QoS deadline is missed.
DEADLINE_NOTE = ('wheel speeds missed their QoS deadline: null-space feedback and momentum '
                 'limiting off')

#: Most names a ``wheel_speeds`` JointState may carry (the configured wheels and others);
#: a longer one is refused before its names are read (``joint_names``).
MAX_JOINT_STATE_NAMES = 1024


def stamp_ns(stamp: Any) -> int:
    """
    Return a ``builtin_interfaces/Time`` as integer nanoseconds.

    :param stamp: the Time
    :return: ``sec * 1e9 + nanosec``
    """
    return int(stamp.sec) * NS + int(stamp.nanosec)


def vector_of(msg: Any) -> np.ndarray:
    """
    Return the vector of a Vector3Stamped (or Vector3) as an array.

    :param msg: the message
    :return: (3,)
    """
    v = getattr(msg, 'vector', msg)
    return np.array([v.x, v.y, v.z], dtype=float)


def parameter_value(v: Any) -> Any:
    """
    Return the Python value of an ``rcl_interfaces/msg/ParameterValue``.

    :param v: the message
    :return: the value (lists for the array types), None for NOT_SET
    """
    name = _PARAMETER_VALUE_FIELDS.get(int(v.type))
    if name is None:
        return None
    value = getattr(v, name)
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value if isinstance(value, (bool, int, float, str)) else list(value)


def jump_threshold_ns(config: AllocatorConfig) -> int:
    """
    Return how far the clock may step back without counting as a jump: ``stamp_tolerance``.

    Input stamps may lag by that much anyway, so a smaller step back (``/clock`` jitter) does
    not reset the wheel speeds; the node's jump callback uses the same threshold.

    :param config: the configuration
    :return: the threshold [ns]; a backward step of more than this is a jump
    """
    return int(config.stamp_tolerance * NS)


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


# ---------------------------------------------------------------------- output records
#: The fields of a ``sensor_msgs/JointState`` as plain lists: (name, position, velocity, effort).
JointStateFields = Tuple[List[str], List[float], List[float], List[float]]


@dataclass(frozen=True, eq=False)
class CommandOutput:
    """
    The answer of one step: ``wheel_torque_commands``, ``wheel_commands`` (+ speed commands).

    Built before the step's report, so that it can be published first.
    """

    t_ns: int                           #: receive time of the command, or the tick time [ns]
    #: header stamp of ``wheel_commands`` and of the step's :class:`StatusOutput` [ns]: the
    #: torque command's header stamp (its receive time when that is 0), the tick time in
    #: momentum mode
    stamp_ns: int
    wheel_names: Tuple[str, ...]        #: configured wheel names, in order
    torques: np.ndarray                 #: wheel torque commands [N m], (n,)
    speeds: Optional[np.ndarray] = None  #: speed commands [rad/s] (momentum mode), else None

    def joint_state_fields(self) -> JointStateFields:
        """
        Return the ``wheel_commands`` JointState fields.

        :return: (wheel names, position [], velocity = speed commands [rad/s] or [],
            effort = torques [N m])
        """
        return (list(self.wheel_names), [],
                [] if self.speeds is None else self.speeds.tolist(), self.torques.tolist())


@dataclass(frozen=True, eq=False)
class StatusOutput:
    """
    What one step did, for the status topics; every value is computed when first read.

    ``allocation_status``, ``allocation_fields``, ``wheel_status`` and the three body-torque
    vectors come from it, after the answer went out.
    """

    t_ns: int                           #: the step's time, as its :class:`CommandOutput` [ns]
    stamp_ns: int                       #: header stamp, as its :class:`CommandOutput` [ns]
    config: AllocatorConfig             #: the configuration the step ran with
    report: StepReport                  #: the step's report
    tach_age: float                     #: age of the wheel speeds [s], inf when none
    #: the wheel speeds the step used [rad/s], (n,); None when no fresh speeds were used
    wheel_speeds: Optional[np.ndarray] = None
    #: the health monitor's latest verdict, None when ``health.mode`` is off or no reading
    #: has been judged yet
    health: Optional[HealthVerdict] = None
    inputs_lost: int = 0                #: inputs the middleware lost so far
    commands_dropped: int = 0           #: commands received and not answered so far

    @functools.cached_property
    def values(self) -> Tuple[float, ...]:
        """Return the status scalars in :data:`STATUS_FIELDS` order, all finite."""
        return status_values(self.report, self.tach_age, self.config.momentum_torque,
                             self.health, self.inputs_lost, self.commands_dropped)

    @functools.cached_property
    def torque_fraction(self) -> np.ndarray:
        """Torque fraction of each wheel, u_k / max_torque_k [1], (n,)."""
        return self.report.wheel_torques / self.config.tau_max

    @functools.cached_property
    def momentum_fraction(self) -> Optional[np.ndarray]:
        """Momentum fraction h_k / max_momentum_k [1] of the speeds used, (n,); None if none."""
        if self.wheel_speeds is None:
            return None
        return self.config.inertia * self.wheel_speeds / self.config.h_max

    @property
    def null_space_torque(self) -> np.ndarray:
        """Null-space feedback torque of each wheel [N m], (n,)."""
        return self.report.null_space_torque

    @property
    def commanded_torque_B(self) -> np.ndarray:
        """Commanded body torque [N m], (3,) (momentum mode: the torque of the momentum rate)."""
        return self.report.torque_B

    @property
    def achieved_torque_B(self) -> np.ndarray:
        """Body torque the wheels deliver, -W u [N m], (3,)."""
        return self.report.achieved_torque_B

    @property
    def unallocated_torque_B(self) -> np.ndarray:
        """Commanded minus achieved body torque [N m], (3,)."""
        return self.report.unallocated_torque_B

    def fields_joint_state(self) -> JointStateFields:
        """
        Return the ``allocation_fields`` JointState fields: the status scalars by name.

        :return: (:data:`STATUS_NAMES`, position = :attr:`values`, velocity [], effort [])
        """
        return list(STATUS_NAMES), list(self.values), [], []

    def wheel_status_fields(self) -> JointStateFields:
        """
        Return the ``wheel_status`` JointState fields, per wheel by name.

        :return: (wheel names, position = torque fraction [1], velocity = momentum fraction
            [1] or [] when no fresh speeds were used, effort = null-space torque [N m])
        """
        mf = self.momentum_fraction
        return (list(self.config.wheel_names), self.torque_fraction.tolist(),
                [] if mf is None else mf.tolist(), self.null_space_torque.tolist())

    def wheel_bounds_fields(self) -> JointStateFields:
        """
        Return the ``~/wheel_bounds`` JointState fields: this tick's torque box by wheel name.

        Which limit binds each side is in the diagnostics (``bounds.<wheel>``).

        :return: (wheel names, position = lower bound [N m] (<= 0), velocity = upper bound
            [N m] (>= 0), effort = friction feed-forward added [N m]); a step without bounds
            of its own (momentum mode, idle) has the static ``+-max_torque`` and no
            feed-forward
        """
        r = self.report
        tau = self.config.tau_max
        lo = -tau if r.lower_bounds is None else r.lower_bounds
        hi = tau if r.upper_bounds is None else r.upper_bounds
        friction = [0.0] * self.config.n if r.friction_torque is None else (
            r.friction_torque.tolist())
        return list(self.config.wheel_names), lo.tolist(), hi.tolist(), friction

    def wheel_health_fields(self) -> Optional[JointStateFields]:
        """
        Return the ``~/wheel_health`` JointState fields, None without a health verdict.

        :return: (wheel names, position = health code (0 ok, 1 suspect, 2 failed), velocity
            = estimated torque effectiveness delivered / commanded [1] (0 where the command
            did not excite the wheel enough to tell), effort = filtered torque residual
            J dOmega/dt - (u + friction) [N m])
        """
        h = self.health
        if h is None:
            return None
        eff = np.where(np.isfinite(h.effectiveness), h.effectiveness, 0.0)
        return (list(self.config.wheel_names), h.status.astype(float).tolist(), eff.tolist(),
                h.residual.tolist())


@dataclass(frozen=True, eq=False)
class ConfigOutput:
    """The configuration in force, for ``~/config`` and ``~/envelope_markers``."""

    t_ns: int                           #: time [ns]
    config: AllocatorConfig             #: the configuration
    node_name: str = '/' + NODE_NAME    #: the node's fully qualified name
    #: the ``~/config`` text when it was written beforehand (off the command path), else None
    text: Optional[str] = None

    @functools.cached_property
    def yaml(self) -> str:
        """Return the ``~/config`` text (see :func:`config_topic.config_yaml`)."""
        return self.text if self.text is not None else config_yaml(self.config, self.node_name)


@dataclass(frozen=True, eq=False)
class DiagnosticOutput:
    """The ``/diagnostics`` status to publish; its key-values are formatted when first read."""

    t_ns: int                               #: time [ns] (the header stamp)
    level: str                              #: 'OK', 'WARN' or 'ERROR'
    message: str                            #: one line
    config: AllocatorConfig                 #: the configuration in force
    report: Optional[StepReport]            #: the last report of that configuration
    tach_age: float                         #: age of the wheel speeds [s], inf when none
    deadline_missed: bool                   #: the tach QoS deadline was missed
    faults: Mapping[str, int]               #: rejected inputs by kind, at this time
    clock_jumps: int = 0                    #: clock jumps handled so far
    state_file_ok: bool = True              #: the last state-file write succeeded (or none)
    scaled_commands: int = 0                #: commands scaled along their direction so far
    health: Optional[HealthVerdict] = None  #: the health monitor's latest verdict, or None
    #: wheels the health monitor disabled (``health.mode`` disable) since the start
    health_disabled: Tuple[str, ...] = ()
    #: the status name: ``'<fully qualified node name>: allocation'``
    name: str = '/' + NODE_NAME + DIAGNOSTIC_SUFFIX
    topic: str = topics.DIAGNOSTICS         #: where it goes
    inputs_lost: int = 0                    #: inputs the middleware lost so far
    commands_dropped: int = 0               #: commands received and not answered so far

    @property
    def hardware_id(self) -> str:
        """Return the status's hardware id: the ``wheel_assembly`` parameter."""
        return self.config.wheel_assembly

    @functools.cached_property
    def key_values(self) -> Dict[str, str]:
        """Return the status's key-value pairs (formatted on first use, after the answer)."""
        return diagnostic_values(self.config, self.report, self.tach_age,
                                 self.deadline_missed, self.faults, self.clock_jumps,
                                 self.state_file_ok, self.scaled_commands, self.health,
                                 self.health_disabled, self.inputs_lost,
                                 self.commands_dropped)


@dataclass(frozen=True)
class Rejection:
    """An input the rules rejected (counted in the diagnostics; the node logs it)."""

    t_ns: int                   #: receive time [ns]
    kind: str                   #: one of :data:`INPUT_FAULTS`
    text: str                   #: what was wrong


@dataclass(frozen=True)
class ParameterRequest:
    """
    A parameter change the shell must route (``wheel_enabled`` sets ``enabled``).

    The node sets it through its parameter server (whose hooks call
    :meth:`AllocatorRuntime.prepare` and :meth:`AllocatorRuntime.apply`) and hands a refusal
    to :meth:`AllocatorRuntime.reject` as ``fault``; an offline caller passes it to
    :meth:`AllocatorRuntime.change_parameters`.
    """

    t_ns: int                   #: receive time [ns]
    changes: Mapping[str, Any]  #: {parameter name: value}
    fault: str                  #: the rejection kind to count when the change is refused
    #: why the runtime asks on its own (the health monitor disabling a wheel: the node logs
    #: it once), '' for a change an input asked for
    reason: str = ''


#: Any record a runtime method returns.
Output = Union[CommandOutput, StatusOutput, DiagnosticOutput, ConfigOutput, Rejection,
               ParameterRequest]


# ---------------------------------------------------------------------- the snapshot
#: A step answered and not yet settled: (time [ns], stamp [ns], its report's ``finish``, the
#: step state it leaves, tach age [s], the wheel speeds it used or None).
_Pending = Tuple[int, int, Callable[[], StepReport], StepState, float, Optional[np.ndarray]]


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


def _settled(snap: 'Snapshot', report: StepReport, state: StepState) -> 'Snapshot':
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


def _held_until(snap: 'Snapshot', t_ns: int) -> Dict[str, Any]:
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


def _keeps_axes(config: AllocatorConfig, wheels: Sequence[int]) -> bool:
    """
    Tell whether disabling some wheels leaves the others every body axis they have now.

    :param config: the configuration in force
    :param wheels: wheels to disable (indices)
    :return: True when the enabled wheels less these span as many axes as now
    """
    left = np.array(config.enabled, dtype=bool)
    left[list(wheels)] = False
    return lost_axes(config.axes[left]).shape[0] == config.lost_axes.shape[0]


def _health_model(config: AllocatorConfig) -> tuple:
    """Return what the health monitor's model depends on (equal: its state carries over)."""
    arrays = (config.tau_max, config.h_max, config.inertia, config.min_torque,
              config.power_limit, config.max_speed, config.friction_coulomb,
              config.friction_static, config.friction_stribeck_speed, config.friction_viscous)
    # the mode is not the model: switching report to disable keeps what was found
    return (config.wheel_names, tuple(np.asarray(a, dtype=float).tobytes() for a in arrays),
            replace(config.health_settings(), mode='report'))


def _counted(faults: Mapping[str, int], kind: str) -> Mapping[str, int]:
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
    control_period_ns: int                  #: momentum-mode control period [ns]
    diagnostics_period_ns: int              #: diagnostics period [ns]
    status_period_ns: int                   #: least time between two statuses [ns], 0: none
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
        return cls(cfg, candidate.step, _period_ns(cfg.control_rate_hz),
                   _period_ns(cfg.diagnostics_rate_hz),
                   _period_ns(cfg.status_rate_hz) if cfg.status_rate_hz > 0.0 else 0, **state)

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
        unknown = changes.keys() - _SNAPSHOT_FIELDS
        if unknown:
            raise TypeError(f'Snapshot has no field(s) {sorted(unknown)}')
        new = object.__new__(Snapshot)
        state = new.__dict__
        state.update(self.__dict__)
        state.update(changes)
        return new


#: The field names of :class:`Snapshot` (what :meth:`Snapshot.but` may change).
_SNAPSHOT_FIELDS = frozenset(f.name for f in fields(Snapshot))


# ---------------------------------------------------------------------- the runtime
class AllocatorRuntime:
    """
    The node's rules with the time injected: one copy, run by the node and the replay.

    Timers: a caller with timers of its own (the node) calls :meth:`handle_control_tick` and
    :meth:`handle_diagnostics_tick` from them, runs its control timer exactly while
    :attr:`momentum_mode` is set, and takes the periods from :attr:`config`; a caller without
    (the replay, the unit tests) calls :meth:`advance` before each input, which runs both
    timers on the same schedule (diagnostics every period from the start, the control tick
    one period after the first momentum command, then every period).

    Diagnostics: one status per diagnostics period, whatever the inputs. The period's status
    goes out at once when the level changes (OK -> ERROR on the first bad input, say); it then
    stands for the period, and the period's timer tick publishes only a level change that
    came after it. Otherwise the tick publishes. So in any time window ``W`` at most
    ``W * diagnostics_rate_hz + 2`` statuses go out, a level change is published at the latest
    one period after it happened, and every status carries the level at its time (a bad input
    since the previous status makes it ERROR).

    Time: every handler takes ``now`` [ns]. A ``now`` more than ``stamp_tolerance`` before the
    latest one seen is a backward clock jump (a simulator restart, a bag loop): handled as by
    :meth:`handle_clock_jump`, which the node also calls from its clock's jump callback (with
    the same threshold); a smaller step back is jitter and ignored.
    """

    def __init__(self, config: AllocatorConfig, start_ns: int = 0,
                 node_name: str = '/' + NODE_NAME):
        """
        Start the allocator at ``start_ns`` (its diagnostics timer runs from there).

        :param config: the configuration (as the node's parameters give it)
        :param start_ns: the time the node starts [ns]
        :param node_name: fully qualified node name whose ``/parameter_events`` apply
        """
        self._snap = Snapshot.of(Candidate.of(config))
        self.node_name = node_name
        self._last_stamp: Dict[str, int] = {}
        self._feedforward = np.zeros(3)
        self._feedforward_t: Optional[int] = None
        self._momentum_cmd: Optional[np.ndarray] = None
        self._last_fault: Optional[str] = None
        self._clock_note: Optional[str] = None
        self._level_published: Optional[str] = None
        self._period_spent = False      # this diagnostics period's status went out at once
        self._state_error: Optional[str] = None
        self._deadline_missed = False
        #: False between a deactivation and the next activation or command: the wheels are
        #: then not ours, and the health monitor does not judge them
        self._commanding = True
        self._control_next: Optional[int] = None
        self._diag_next = int(start_ns) + self._snap.diagnostics_period_ns
        self._last_now = int(start_ns)
        self._jumped_at: Optional[int] = None
        self._pending: Optional[_Pending] = None    # the step answered, not yet settled
        self._status_t: Optional[int] = None        # time of the last StatusOutput [ns]
        # the level at the start: a change from it goes out at once, the start itself with
        # the first tick
        self._level_published = self._status(start_ns)[0]

    # ------------------------------------------------------------------ read-only views
    @property
    def snapshot(self) -> Snapshot:
        """Return the snapshot in force."""
        return self._snap

    @property
    def config(self) -> AllocatorConfig:
        """Return the configuration in force."""
        return self._snap.config

    @property
    def faults(self) -> Dict[str, int]:
        """Return the rejected-input counters by kind (a copy)."""
        return dict(self._snap.faults)

    @property
    def steps(self) -> Tuple[int, int]:
        """Return the number of steps run: (torque commands, momentum-mode ticks)."""
        return self._snap.steps

    @property
    def scaled_commands(self) -> int:
        """Return the number of commands beyond the law, scaled along their direction."""
        return self._snap.scaled

    @property
    def clock_jumps(self) -> int:
        """Return the number of clock jumps handled (each counted once)."""
        return self._snap.clock_jumps

    @property
    def pending(self) -> bool:
        """Tell whether a step was answered and not yet settled (:meth:`settle`)."""
        return self._pending is not None

    @property
    def momentum_mode(self) -> bool:
        """Tell whether a momentum command is in force (the control timer runs)."""
        return self._momentum_cmd is not None

    @property
    def deadline_missed(self) -> bool:
        """Tell whether the wheel speeds missed their QoS deadline since the last reading."""
        return self._deadline_missed

    # ------------------------------------------------------------------ configuration
    def validate(self, changes: Mapping[str, Any],
                 base: Optional[AllocatorConfig] = None) -> AllocatorConfig:
        """
        Validate a parameter change as a whole (no tables built, nothing applied).

        :param changes: {parameter name: value}
        :param base: the configuration they are merged into (default: the one in force; the
            node passes the latest it accepted while that is still being prepared)
        :return: the validated configuration, for :meth:`Candidate.of`
        :raises ValueError: ``'invalid configuration: ...'`` with every reason
        """
        values = dict((self._snap.config if base is None else base).parameters())
        values.update(changes)
        return config_from_parameters(values)

    def prepare(self, changes: Mapping[str, Any]) -> Candidate:
        """
        Validate a parameter change as a whole and build its tables (nothing is applied).

        :param changes: {parameter name: value}, merged into the configuration in force
        :return: the candidate, for :meth:`apply`
        :raises ValueError: ``'invalid configuration: ...'`` with every reason
        """
        return Candidate.of(self.validate(changes))

    def apply(self, candidate: Candidate, now_ns: Optional[int] = None) -> List[Output]:
        """
        Swap a prepared configuration in, between two inputs: one new snapshot.

        A step answered but not settled is settled first, with the configuration it ran
        with. The counters carry over. The last report and the step state carry over only
        while the wheel configuration (``config_id``: names, axes, limits, inertias, enabled
        flags) stays, so ``/diagnostics`` never show a report made under other limits or
        other enabled wheels (the next status says "waiting for commands" until a step runs);
        the wheel speeds carry over while the wheels (their names, hence their number and
        order) stay, so a reading of other wheels is never used.

        :param candidate: from :meth:`prepare`
        :param now_ns: time [ns] of the change (default: the latest time seen)
        :return: the pending step's outputs, then a :class:`ConfigOutput` when the effective
            parameters changed (nothing more when they are the same)
        """
        out = self._settle_pending()
        old = self._snap
        same_wheels = candidate.config.wheel_names == old.config.wheel_names
        same_id = candidate.config.config_id == old.config.config_id
        same = candidate.config == old.config
        # the health monitor restarts when its model changes (wheels, limits, friction, its
        # settings); a change elsewhere (enabled, the law, gains: the monitor's own disable
        # among them) keeps its state, so a latched failure stays failed
        health = {}
        if same:
            health = {'health_monitor': old.health_monitor, 'health_state': old.health_state,
                      'health': old.health}
        elif (candidate.health is not None and old.health_monitor is not None
              and _health_model(candidate.config) == _health_model(old.config)):
            # a wheel enabled again is judged afresh (its latched failure forgotten)
            back = np.asarray(candidate.config.enabled) & ~np.asarray(old.config.enabled)
            state = (candidate.health.restart(old.health_state, clear=back) if back.any()
                     else old.health_state)
            health = {'health_monitor': candidate.health, 'health_state': state,
                      'health': candidate.health.verdict(state),
                      'health_impulse': old.health_impulse, 'health_held_s': old.health_held_s,
                      'health_since_ns': old.health_since_ns}
        # a wheel enabled again (by the operator) leaves the monitor's list of disabled ones
        disabled = tuple(name for name in old.health_disabled if not (
            name in candidate.config.wheel_names and candidate.config.enabled[
                candidate.config.wheel_names.index(name)]))
        # topic speed targets stay while they are within the new limits
        targets = old.speed_targets if same_wheels else None
        if targets is not None and speed_target_reasons(
                targets, candidate.config.max_speed, candidate.config.inertia,
                candidate.config.h_max):
            targets = None
        self._snap = Snapshot.of(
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
        if not same:
            t = self._last_now if now_ns is None else int(now_ns)
            out.append(ConfigOutput(t, candidate.config, self.node_name, candidate.yaml))
        return out

    def announce(self, now_ns: int) -> List[Output]:
        """
        Return the configuration in force, for ``~/config`` and the markers (at activation).

        :param now_ns: time [ns]
        :return: a pending step's outputs, then the :class:`ConfigOutput`
        """
        self._commanding = True
        return self._settle_pending() + [ConfigOutput(now_ns, self._snap.config,
                                                      self.node_name)]

    def deactivate(self, now_ns: int) -> List[Output]:
        """
        Stop commanding the wheels (lifecycle deactivate, shutdown, Ctrl-C): one zero command.

        A pending step is settled first. Momentum mode ends (its command and the control
        schedule are dropped, so a later activation waits for a new command) and the
        feed-forward is dropped. The configuration, the wheel speeds and the counters stay.

        :param now_ns: time [ns] of the deactivation (the zero command's time and stamp)
        :return: a pending step's outputs, then the :class:`CommandOutput` of zero torques
            [N m] for every configured wheel (no speed commands), stamped ``now_ns``
        """
        out = self._settle_pending()
        self._momentum_cmd = self._control_next = None
        self._feedforward_t = None
        self._feedforward = np.zeros(3)
        names = self._snap.config.wheel_names
        now = int(now_ns)
        snap = self._snap
        self._commanding = False
        health = {}
        if snap.health_monitor is not None:
            # what the wheels do while inactive is not ours to judge: the next reading after
            # the activation starts anew (a latched failure stays)
            health = {'health_state': snap.health_monitor.restart(snap.health_state),
                      'health_impulse': None, 'health_held_s': 0.0, 'health_since_ns': None}
        self._snap = snap.but(last_torques=np.zeros(len(names)), **health)
        return out + [CommandOutput(now, now, names, np.zeros(len(names)))]

    def reset_counters(self, now_ns: int) -> Tuple[Dict[str, int], List[Output]]:
        """
        Zero the diagnostics counters: ``rejected.*``, ``scaled_commands``, ``clock_jumps``.

        The ``~/reset_counters`` service. The step counters (:attr:`steps`) and a rejection
        not yet reported stay (the next status is ERROR all the same: the level tells what
        happened since the last status, the counters how often since the reset).

        :param now_ns: time [ns]
        :return: ({counter as the diagnostics name it (:data:`COUNTERS`): count before the
            reset}, what to publish: a pending step's outputs and the diagnostics on a level
            change)
        """
        out = self._observe(now_ns)
        snap = self._snap
        before = {f'rejected.{kind}': count for kind, count in snap.faults.items()}
        before[SCALED_COMMANDS] = snap.scaled
        before[CLOCK_JUMPS] = snap.clock_jumps
        before[INPUTS_LOST] = snap.inputs_lost
        before[COMMANDS_DROPPED] = snap.commands_dropped
        self._snap = snap.but(faults=MappingProxyType(dict.fromkeys(INPUT_FAULTS, 0)),
                              scaled=0, clock_jumps=0, inputs_lost=0, commands_dropped=0)
        return {name: before[name] for name in COUNTERS}, out + self._on_level_change(now_ns)

    def change_parameters(self, now_ns: int, changes: Mapping[str, Any],
                          fault: str) -> List[Output]:
        """
        Prepare and apply a parameter change, or count it as ``fault`` (offline routing).

        :param now_ns: time [ns]
        :param changes: {parameter name: value}
        :param fault: rejection kind when the change is invalid
        :return: what to publish: the rejection and, on a level change, diagnostics; or what
            :meth:`apply` returns (a :class:`ConfigOutput` when the parameters changed)
        """
        try:
            candidate = self.prepare(changes)
        except ValueError as exc:
            return self.reject(now_ns, fault, str(exc))
        return self.apply(candidate, now_ns)

    def reject(self, now_ns: int, kind: str, text: str) -> List[Output]:
        """
        Count a rejected input and report it (also for a refused :class:`ParameterRequest`).

        The rejection is in the next diagnostics (ERROR); they go out at once only when the
        level changes, so a flood of bad inputs does not flood ``/diagnostics``.

        :param now_ns: time [ns]
        :param kind: one of :data:`INPUT_FAULTS`
        :param text: what was wrong
        :return: the :class:`Rejection`, and the diagnostics when the level changed (after
            a pending step's outputs)
        """
        out = self._settle_pending()
        self._snap = self._snap.but(faults=_counted(self._snap.faults, kind))
        self._last_fault = f'{kind}: {text}'
        return out + [Rejection(now_ns, kind, text)] + self._on_level_change(now_ns)

    # ------------------------------------------------------------------ time
    def handle_clock_jump(self, now_ns: int) -> List[Output]:
        """
        Handle a jump of the clock (the node's jump callback; or seen as ``now`` going back).

        The stamp history, the wheel speeds (their age is unknown on the new time line), the
        speed targets of the topic, the feed-forward and the step state are dropped, the
        health monitor restarts (its filters run on the old time line), both timers and the
        status rate
        (``status_rate_hz``: the next step's status goes out) restart from ``now_ns``, the
        jump is counted (:attr:`clock_jumps`) and the next diagnostics say so (WARN). A jump
        the runtime already saw at this same time is not counted again.

        :param now_ns: the time after the jump [ns]
        :return: a pending step's outputs, and the diagnostics when the level changed
        """
        out = self._settle_pending()
        if self._jumped_at == now_ns == self._last_now:
            return out
        delta_s = (now_ns - self._last_now) * 1e-9
        snap = self._snap
        monitor = snap.health_monitor
        self._snap = snap.but(clock_jumps=snap.clock_jumps + 1, speeds=None,
                              speeds_t_ns=0, step_state=StepState(), speed_targets=None,
                              health_state=None if monitor is None else monitor.initial(),
                              health=None)
        self._last_stamp.clear()
        self._feedforward_t = None
        self._deadline_missed = False
        self._diag_next = now_ns + snap.diagnostics_period_ns
        if self._momentum_cmd is not None:
            self._control_next = now_ns + snap.control_period_ns
        self._last_now = self._jumped_at = now_ns
        self._status_t = None                      # the status rate restarts on the new line
        self._clock_note = (f'clock jumped {"back" if delta_s < 0 else "forward"} '
                            f'{abs(delta_s):.3f} s: stamps, wheel speeds, speed targets, '
                            f'feed-forward and wheel health reset')
        return out + self._on_level_change(now_ns)

    def _observe(self, now: int) -> List[Output]:
        """
        Settle a pending step, then note the time of a call (a jump when too far back).

        A ``now`` over ``stamp_tolerance`` before the latest is a clock jump.
        """
        out = self._settle_pending()
        if now < self._last_now - jump_threshold_ns(self._snap.config):
            return out + self.handle_clock_jump(now)
        self._last_now = max(now, self._last_now)
        return out

    # ------------------------------------------------------------------ timers
    def advance(self, now_ns: int) -> List[Output]:
        """
        Run the timers due at or before ``now_ns``, in time order (for callers without timers).

        :param now_ns: the time [ns]
        :return: what they published
        """
        out = self._observe(now_ns)
        while True:
            ctl = self._control_next if self._momentum_cmd is not None else None
            due = [t for t in (ctl, self._diag_next) if t is not None and t <= now_ns]
            if not due:
                return out
            t = min(due)
            if ctl is not None and ctl == t:    # the control timer was created first
                self._control_next = ctl + self._snap.control_period_ns
                out += self._control_tick(t)
            else:
                self._diag_next += self._snap.diagnostics_period_ns
                out += self._diagnostics_tick(t)

    def handle_control_tick(self, now_ns: int) -> List[Output]:
        """
        Run one momentum-mode control tick (the control timer; nothing outside momentum mode).

        :param now_ns: time [ns]
        :return: what to publish: :meth:`answer_control_tick`, then :meth:`settle`
        """
        out = self.answer_control_tick(now_ns)
        return out + self.settle(now_ns)

    def answer_control_tick(self, now_ns: int) -> List[Output]:
        """
        Answer one momentum-mode control tick; its report waits for :meth:`settle`.

        :param now_ns: time [ns] (also the stamp of its outputs)
        :return: ``[CommandOutput]`` (after a pending step's outputs), the rejection of an
            input the step refused, and the diagnostics of a clock jump; nothing outside
            momentum mode
        """
        pre = self._settle_pending()
        jump = self._observe(now_ns)
        return pre + self._control_answer(now_ns) + jump

    def _control_answer(self, now: int) -> List[Output]:
        if self._momentum_cmd is None:
            return []
        tach, age = self._tach_inputs(now)
        inputs = StepInputs(momentum_B=self._momentum_cmd, **tach,
                            wheel_speed_targets=self._snap.speed_targets,
                            dt=1.0 / self._snap.config.control_rate_hz)
        return self._answer(now, now, inputs, age)

    def _control_tick(self, now: int) -> List[Output]:
        """Run the control timer of :meth:`advance`: answer and settle at once."""
        out = self._control_answer(now)
        return out + self.settle(now)

    def handle_diagnostics_tick(self, now_ns: int) -> List[Output]:
        """
        Report the status of the latest step (the diagnostics timer).

        :param now_ns: time [ns]
        :return: the :class:`DiagnosticOutput`; none when this period's status went out at
            once and the level has not changed since
        """
        out = self._observe(now_ns)
        if not any(isinstance(o, DiagnosticOutput) for o in out):
            out += self._diagnostics_tick(now_ns)
        return out

    def handle_state_write(self, now_ns: int, error: Optional[str]) -> List[Output]:
        """
        Note how the last write of the state file went (the node, after each runtime change).

        A failed write is latched: diagnostics are ERROR (``state_file_ok`` False, the message
        says the state is not persisted) until a write succeeds.

        :param now_ns: time [ns]
        :param error: why the write failed (one line), None when it succeeded
        :return: the diagnostics, when the level changed
        """
        out = self._observe(now_ns)
        self._state_error = error
        return out + self._on_level_change(now_ns)

    def handle_lost(self, now_ns: int, count: int) -> List[Output]:
        """
        Count inputs the middleware lost before the node took them (``message_lost``).

        :param now_ns: time [ns]
        :param count: how many were lost since the previous report of the loss
        :return: what to publish (nothing of its own: the count is in the next status)
        """
        out = self._observe(now_ns)
        self._snap = self._snap.but(inputs_lost=self._snap.inputs_lost + int(count))
        return out

    def handle_dropped(self, now_ns: int, count: int = 1) -> List[Output]:
        """
        Count commands received and not answered (the node inactive).

        :param now_ns: time [ns]
        :param count: how many
        :return: what to publish (nothing of its own: the count is in the next status)
        """
        out = self._observe(now_ns)
        self._snap = self._snap.but(commands_dropped=self._snap.commands_dropped + int(count))
        return out

    def handle_tach_deadline(self, now_ns: int) -> List[Output]:
        """
        Note that the wheel speeds missed their QoS deadline (the node's watchdog).

        Until the next wheel speeds, the tach data count as stale (age inf).

        :param now_ns: time [ns]
        :return: the diagnostics, when the level changed
        """
        out = self._observe(now_ns)
        self._deadline_missed = True
        return out + self._on_level_change(now_ns)

    # ------------------------------------------------------------------ commands
    def handle_torque(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle a ``torque_command`` (Vector3Stamped [N m]): ends momentum mode, one step.

        :meth:`answer_torque`, then :meth:`settle`: one call for a caller that publishes
        everything at once (the replay, the tests).

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish: the :class:`CommandOutput` first, then the
            :class:`StatusOutput` and (on a level change) the diagnostics
        """
        out = self.answer_torque(now_ns, msg)
        return out + self.settle(now_ns)

    def answer_torque(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Answer a ``torque_command`` (Vector3Stamped [N m]); its report waits for :meth:`settle`.

        Ends momentum mode; the feed-forward is added while younger than
        ``feedforward_timeout``. The wheel torques are computed and returned before anything
        that needs the step's report, so that the caller publishes them first. Until
        :meth:`settle`, the step is pending: any other call settles it first (its outputs
        come first in that call's list), so a report is never paired with another
        configuration or another step.

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: ``[CommandOutput]`` (after a pending step's outputs), or the rejection; and
            the diagnostics of a clock jump
        """
        out = self._settle_pending()
        jump = self._observe(now_ns)
        torque_B = self._vector(now_ns, topics.TORQUE_COMMAND, msg, out)
        if torque_B is None:
            return out + jump
        self._momentum_cmd = None
        if self._feedforward_t is not None and (
                (now_ns - self._feedforward_t) * 1e-9 <= self._snap.config.feedforward_timeout):
            torque_B = torque_B + self._feedforward
        tach, age = self._tach_inputs(now_ns)
        stamp = stamp_ns(msg.header.stamp) or now_ns
        # dt: the horizon of the speed and momentum headroom, the loop period
        inputs = StepInputs(torque_B=torque_B, dt=1.0 / self._snap.config.control_rate_hz,
                            wheel_speed_targets=self._snap.speed_targets, **tach)
        return out + self._answer(now_ns, stamp, inputs, age) + jump

    def settle(self, now_ns: int) -> List[Output]:
        """
        Build the report of the step answered last and return what it did.

        The :class:`StatusOutput` goes out at most at ``status_rate_hz``: when that is 0, or
        at least one period has passed on the step times (``t_ns``) since the last step whose
        status went out (the first step, and the first after a clock jump, always). The
        report itself is kept whatever the rate, so the diagnostic level and the counters
        follow every step.

        :param now_ns: time [ns] of the diagnostics a level change publishes (the status
            records carry the step's own time and stamp)
        :return: ``[StatusOutput]`` (unless the status rate holds it back) and, on a level
            change, the :class:`DiagnosticOutput`; ``[]`` when no step is pending
        """
        if self._pending is None:
            return []
        report = self._pending_report()
        t, stamp, _, state, tach_age, used = self._pending
        self._pending = None
        snap = self._snap
        self._snap = _settled(snap, report, state)
        if snap.health_monitor is not None:
            self._snap = self._snap.but(**_held_until(snap, t))
        out: List[Output] = []
        period = snap.status_period_ns
        if period == 0 or self._status_t is None or t - self._status_t >= period:
            self._status_t = t
            out.append(StatusOutput(t, stamp, snap.config, report, tach_age, used,
                                    self._snap.health, snap.inputs_lost,
                                    snap.commands_dropped))
        if self._snap.status_key != snap.status_key:
            out += self._on_level_change(now_ns)
        return out

    def _pending_report(self) -> Optional[StepReport]:
        """Build the pending step's report once (a later settle uses the same one)."""
        if self._pending is None:
            return None
        t, stamp, finish, state, tach_age, used = self._pending
        report = finish()
        self._pending = (t, stamp, lambda: report, state, tach_age, used)
        return report

    def _settle_pending(self) -> List[Output]:
        """Settle a pending step at its own time (a caller that did not settle)."""
        return [] if self._pending is None else self.settle(self._pending[0])

    def handle_momentum(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle a ``momentum_command`` (Vector3Stamped [N m s]): momentum mode.

        The first one starts the control timer (first tick one period later).

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection only)
        """
        out = self._observe(now_ns)
        momentum_B = self._vector(now_ns, topics.MOMENTUM_COMMAND, msg, out)
        if momentum_B is not None:
            if self._momentum_cmd is None:
                self._control_next = now_ns + self._snap.control_period_ns
            self._momentum_cmd = momentum_B
        return out

    def handle_feedforward(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle a ``torque_feedforward`` (Vector3Stamped [N m]), added to later torque commands.

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection only)
        """
        out = self._observe(now_ns)
        torque_B = self._vector(now_ns, topics.TORQUE_FEEDFORWARD, msg, out)
        if torque_B is not None:
            self._feedforward = torque_B
            self._feedforward_t = now_ns
        return out

    # ------------------------------------------------------------------ wheel inputs
    def handle_joint_state(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_speeds`` (JointState, velocity [rad/s], names in any order).

        Every configured name must be there exactly once (others are ignored; no name may
        repeat, since which of two readings is the wheel's cannot be told) with one velocity
        per name; at most :data:`MAX_JOINT_STATE_NAMES` names.

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection only)
        """
        out = self._observe(now_ns)
        speeds = self._velocities(now_ns, topics.WHEEL_SPEEDS, msg, out)
        if speeds is None:
            return out
        return out + self._accept_speeds(now_ns, topics.WHEEL_SPEEDS, speeds,
                                         stamp_ns(msg.header.stamp))

    def handle_speed_targets(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_speed_targets`` (JointState, velocity [rad/s], names as wheel_speeds).

        The names follow the rules of :meth:`handle_joint_state`, the header stamp those of
        every stamped input; the values must be finite and within each wheel's
        ``max_speed`` and ``max_momentum``. Accepted targets replace the
        ``wheel_speed_targets`` parameter's for every later step, until the wheels change or
        the clock jumps.

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection only)
        """
        out = self._observe(now_ns)
        topic = topics.WHEEL_SPEED_TARGETS
        targets = self._velocities(now_ns, topic, msg, out)
        if targets is None:
            return out
        if not np.isfinite(targets).all():
            return out + self.reject(now_ns, 'nonfinite', f'{topic} has NaN or Inf')
        cfg = self._snap.config
        why = speed_target_reasons(targets, cfg.max_speed, cfg.inertia, cfg.h_max, topic)
        if why:
            return out + self.reject(now_ns, 'invalid_input', '; '.join(why))
        if self._stamp_ok(now_ns, topic, stamp_ns(msg.header.stamp), out):
            targets.setflags(write=False)
            self._snap = self._snap.but(speed_targets=targets)
        return out

    def _velocities(self, now: int, topic: str, msg: Any,
                    out: List[Output]) -> Optional[np.ndarray]:
        """
        Return a JointState's velocities in configured wheel order, or None (rejected).

        Every configured name must be there exactly once (others are ignored; no name may
        repeat), with one velocity per name, at most :data:`MAX_JOINT_STATE_NAMES` names.
        """
        names = self._snap.config.wheel_names
        if len(msg.name) > MAX_JOINT_STATE_NAMES:
            out += self.reject(now, 'joint_names', f'{topic} has {len(msg.name)} names, more '
                               f'than {MAX_JOINT_STATE_NAMES}')
            return None
        given = list(msg.name)
        index = {name: k for k, name in enumerate(given)}
        if len(index) != len(given):
            repeated = sorted(name for name, c in Counter(given).items() if c > 1)
            out += self.reject(now, 'joint_names', f'{topic} repeats the name(s) {repeated}')
            return None
        missing = [name for name in names if name not in index]
        if missing:
            out += self.reject(now, 'joint_names', f'{topic} lacks {missing} (got {given})')
            return None
        if len(msg.velocity) != len(given):
            out += self.reject(now, 'wrong_length', f'{topic} has {len(msg.velocity)} '
                               f'velocities for {len(given)} names')
            return None
        return np.asarray(msg.velocity, dtype=float)[[index[name] for name in names]]

    def handle_speed_array(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_speeds_array`` (Float64MultiArray [rad/s], configured order, n values).

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection only)
        """
        out = self._observe(now_ns)
        speeds = np.asarray(msg.data, dtype=float)
        n = self._snap.config.n
        if speeds.shape != (n,):
            return out + self.reject(now_ns, 'wrong_length', f'wheel_speeds_array has '
                                     f'{speeds.size} values, expected {n}')
        return out + self._accept_speeds(now_ns, topics.WHEEL_SPEEDS_ARRAY, speeds, None)

    def handle_wheel_enabled(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_enabled`` (UInt8MultiArray, one per wheel, 0 = failed).

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: a :class:`ParameterRequest` for ``enabled`` (fault ``invalid_enable``), or
            the rejection of a wrong length
        """
        out = self._observe(now_ns)
        flags = [int(f) for f in msg.data]
        n = self._snap.config.n
        if len(flags) != n:
            return out + self.reject(now_ns, 'wrong_length',
                                     f'wheel_enabled has {len(flags)} values, expected {n}')
        return out + [ParameterRequest(
            now_ns, MappingProxyType({'enabled': [bool(f) for f in flags]}), 'invalid_enable')]

    def handle_parameter_event(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Apply a parameter change the node itself announced on ``/parameter_events``.

        Only the events of this allocator (:attr:`node_name`) and of parameters of the table
        count (an operator's ``enabled`` change through the parameter service, say). An event
        is what the node accepted, so a change this configuration refuses is counted as
        ``invalid_input``.

        :param now_ns: receive time [ns]
        :param msg: rcl_interfaces/msg/ParameterEvent
        :return: what to publish
        """
        out = self._observe(now_ns)
        if msg.node != self.node_name:
            return out
        known = self._snap.config.parameters()
        changes = {p.name: parameter_value(p.value)
                   for p in list(msg.new_parameters) + list(msg.changed_parameters)
                   if p.name in known}
        return out + (self.change_parameters(now_ns, changes, 'invalid_input')
                      if changes else [])

    # ------------------------------------------------------------------ rules
    def _stamp_ok(self, now: int, topic: str, ns: int, out: List[Output]) -> bool:
        """Check a header stamp: not ahead of now, not behind the previous one (tolerance)."""
        if ns == 0:
            return True
        tol = int(self._snap.config.stamp_tolerance * 1e9)
        if ns > now + tol:
            out += self.reject(now, 'future_stamp',
                               f'{topic} stamped {(ns - now) * 1e-9:.3f} s ahead')
            return False
        last = self._last_stamp.get(topic)
        if last is not None and ns < last - tol:
            out += self.reject(now, 'stamp_backwards', f'{topic} stamped '
                               f'{(last - ns) * 1e-9:.3f} s before the previous one')
            return False
        self._last_stamp[topic] = max(ns, last or 0)
        return True

    def _vector(self, now: int, topic: str, msg: Any,
                out: List[Output]) -> Optional[np.ndarray]:
        """Return a Vector3Stamped's vector, or None (rejection in ``out``)."""
        v = vector_of(msg)
        x, y, z = v.tolist()
        # x - x is 0 for a finite x and NaN for NaN or Inf: one float test, no numpy call
        if (x - x) + (y - y) + (z - z) != 0.0:
            out += self.reject(now, 'nonfinite', f'{topic} has NaN or Inf: {[x, y, z]}')
            return None
        if not self._stamp_ok(now, topic, stamp_ns(msg.header.stamp), out):
            return None
        return v

    def _accept_speeds(self, now: int, topic: str, speeds: np.ndarray,
                       stamp: Optional[int]) -> List[Output]:
        out: List[Output] = []
        if not np.isfinite(speeds).all():
            return self.reject(now, 'nonfinite', f'{topic} has NaN or Inf')
        t = now
        if stamp is not None:
            if not self._stamp_ok(now, topic, stamp, out):
                return out
            t = stamp or now
        prev, prev_t = self._snap.speeds, self._snap.speeds_t_ns
        self._snap = self._snap.but(speeds=speeds, speeds_t_ns=t)
        self._deadline_missed = False
        if self._snap.health_monitor is not None:
            out += self._judge_health(now, t, prev, prev_t, speeds)
        return out

    def _judge_health(self, now: int, t: int, prev: Optional[np.ndarray], prev_t: int,
                      speeds: np.ndarray) -> List[Output]:
        """
        Run the health monitor on an accepted speed reading taken at ``t`` [ns].

        The applied torque is the time-weighted mean, over the interval since the previous
        reading, of the model's torques (:func:`applied_torque`: Basilisk's limiting at the
        previous reading's speeds) of the commands held in it. An interval without that
        evidence (the first reading, one after a gap longer than ``tach_timeout`` or after an
        inactive spell, speed-only momentum mode) only starts a new window; latched failures
        stay. In ``disable`` mode a wheel newly failed is disabled through the same change as
        ``wheel_enabled`` (a :class:`ParameterRequest` with its ``reason``), unless the others
        would lose a body axis without it (then it stays failed, ERROR, and enabled).

        :return: the disable request, and the diagnostics when the level changed
        """
        snap = self._snap
        cfg = snap.config
        monitor = snap.health_monitor
        # the torque held since the previous reading, time-weighted (commands faster than
        # the tachometer), as Basilisk's limiting applies it at the previous reading's speeds
        held = _held_until(snap.but(speeds=prev), t) if prev is not None else {}
        impulse, held_s = held.get('health_impulse'), held.get('health_held_s', 0.0)
        state = snap.health_state
        gap = prev is not None and t - prev_t > cfg.tach_timeout * 1e9
        unknown = (self.momentum_mode and cfg.momentum_torque == 'none') or not self._commanding
        if gap or unknown or impulse is None or held_s <= 0.0:
            # no evidence of the torque over this interval (a gap in the readings, speed
            # commands whose torque is the wheel drive's own, the first reading): start anew
            state = monitor.restart(state)
            u_applied = np.zeros(cfg.n)
        else:
            u_applied = impulse / held_s
        state, verdict = monitor.update(state, t * 1e-9, speeds, u_applied, cfg.enabled)
        old = snap.health
        self._snap = snap.but(health_state=state, health=verdict, health_impulse=None,
                              health_held_s=0.0, health_since_ns=t)
        out: List[Output] = []
        # every failed wheel still enabled that the monitor has not disabled yet: a new
        # failure, or one latched in report mode before a switch to disable
        failed = [k for k in range(cfg.n) if verdict.status[k] == HEALTH_FAILED
                  and cfg.enabled[k] and cfg.wheel_names[k] not in snap.health_disabled]
        if failed and cfg.health_mode == 'disable' and not _keeps_axes(cfg, failed):
            failed = []           # reported failed (ERROR), but the others need it
        if cfg.health_mode == 'disable' and failed:
            names = tuple(cfg.wheel_names[k] for k in failed)
            enabled = [bool(x) for x in cfg.enabled]
            for k in failed:
                enabled[k] = False
            self._snap = self._snap.but(health_disabled=snap.health_disabled + names)
            out.append(ParameterRequest(
                now, MappingProxyType({'enabled': enabled}), 'invalid_enable',
                f'health monitor: wheel(s) {" ".join(names)} failed (torque not delivered): '
                f'disabled'))
        if old is None or not np.array_equal(old.status, verdict.status):
            out += self._on_level_change(now)
        return out

    def _tach_age(self, now: int) -> float:
        """Age of the wheel speeds [s]: inf when there are none or their deadline was missed."""
        snap = self._snap
        if snap.speeds is None or self._deadline_missed:
            return math.inf
        return max((now - snap.speeds_t_ns) * 1e-9, 0.0)

    def _tach_inputs(self, now: int) -> Tuple[Dict[str, Any], float]:
        """
        Return the step's wheel-speed inputs and the speeds' age [s].

        Speeds older than ``tach_timeout`` are not given to the step at all: stale data
        drive neither the null-space feedback nor the momentum limiting.
        """
        age = self._tach_age(now)
        if age > self._snap.config.tach_timeout:
            return {}, age
        return {'wheel_speeds': self._snap.speeds, 'tach_age': age}, age

    def _answer(self, now: int, stamp: int, inputs: StepInputs,
                tach_age: float) -> List[Output]:
        """Compute the wheel commands of one step; the report is left pending."""
        self._commanding = True
        snap = self._snap
        try:
            u, state, finish = snap.step.command(inputs, snap.step_state)
        except StepInputError as exc:
            return self.reject(now, 'invalid_input', str(exc))
        # never publish a non-finite number (the sum of finite torques cannot overflow: each
        # is at most max_torque <= 1e100, and NaN or Inf in any makes the sum non-finite)
        if not math.isfinite(u.sum()):
            return self.reject(now, 'nonfinite_output', f'allocation gave {u.tolist()}')
        speeds = None
        if inputs.momentum_B is not None:          # the speed commands h / J [rad/s]
            speeds = state.momentum_command / snap.step.inertia
        self._pending = (now, stamp, finish, state, tach_age, inputs.wheel_speeds)
        return [CommandOutput(now, stamp, snap.config.wheel_names, u, speeds)]

    def _status(self, now: int, snap: Optional[Snapshot] = None) -> Tuple[str, str, float]:
        """Return the diagnostic level, its message and the tach age [s] at ``now``."""
        snap = self._snap if snap is None else snap
        age = self._tach_age(now)
        notes = []
        if snap.speeds is not None and not self._deadline_missed and (
                age > snap.config.tach_timeout):
            notes.append(f'tachometer stale ({age:.3g} s > tach_timeout '
                         f'{snap.config.tach_timeout:g} s)')
        if self._deadline_missed:                  # the watchdog speaks before the next step
            notes.append(DEADLINE_NOTE)
        if self._clock_note is not None:
            notes.append(self._clock_note)
        errors = [] if self._state_error is None else [
            f'state not persisted ({self._state_error}): a restart would lose the runtime '
            f'changes']
        health_errors, health_notes = health_texts(snap.config, snap.health,
                                                   snap.health_disabled)
        errors += health_errors
        notes += health_notes
        level, message = status_level(snap.report, snap.config, self._last_fault is not None,
                                      notes, errors)
        if self._last_fault is not None:
            message = f'rejected input ({self._last_fault}); ' + message
        return level, message, age

    def _on_level_change(self, now: int) -> List[Output]:
        """Return the diagnostics to publish at once: on a level change, once per period."""
        if self._period_spent or self._status(now)[0] == self._level_published:
            return []                              # unchanged, or the period's tick says it
        self._period_spent = True
        return [self._diagnostics(now)]

    def _diagnostics_tick(self, now: int) -> List[Output]:
        """Return the diagnostics timer's status (none when the period's went out at once)."""
        if self._period_spent:
            # the status that went out at once stood for the period that ends now; a level
            # change since then goes out now and stands for the period that begins
            self._period_spent = self._status(now)[0] != self._level_published
            return [self._diagnostics(now)] if self._period_spent else []
        return [self._diagnostics(now)]

    def diagnostics_at(self, now_ns: int) -> DiagnosticOutput:
        """
        Return the status the next diagnostics would carry at ``now_ns`` (nothing published).

        A step answered and not yet settled counts as settled: the status carries its report
        (built now, and kept for the :meth:`settle` that still returns its outputs), never
        the report of the step before it.

        :param now_ns: time [ns]
        :return: the status of the latest step, with the notes still pending
        """
        snap = self._snap
        if self._pending is not None:
            snap = _settled(snap, self._pending_report(), self._pending[3])
        level, message, tach_age = self._status(now_ns, snap)
        return DiagnosticOutput(now_ns, level, message, snap.config, snap.report, tach_age,
                                self._deadline_missed, snap.faults, snap.clock_jumps,
                                self._state_error is None, snap.scaled, snap.health,
                                snap.health_disabled, diagnostic_name(self.node_name),
                                inputs_lost=snap.inputs_lost,
                                commands_dropped=snap.commands_dropped)

    def _diagnostics(self, now: int) -> DiagnosticOutput:
        """Publish the status of the latest step; pending notes are reported with it, once."""
        out = self.diagnostics_at(now)
        self._level_published = out.level
        self._last_fault = self._clock_note = None
        return out
