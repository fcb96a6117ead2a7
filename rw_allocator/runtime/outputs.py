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
What the runtime returns: one plain record per thing the node publishes, logs or routes.

:class:`CommandOutput` (the answer: ``wheel_torque_commands``, ``wheel_commands``, speed
commands), :class:`StatusOutput` (what the step did: the status topics; every value computed
on first read, after the answer went out), :class:`ConfigOutput` (``~/config`` and the
markers), :class:`DiagnosticOutput` (``/diagnostics``), :class:`Rejection` (a refused input:
counted, logged) and :class:`ParameterRequest` (a change the node routes through its
parameter server). What goes in which message field is decided here, once
(``joint_state_fields``, ``wheel_status_fields``, ...); the node and the replay only copy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
import functools
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional, Tuple, Union

import numpy as np

from rw_allocator.config.config import AllocatorConfig
from rw_allocator.control.health import HealthVerdict
from rw_allocator.control.step import StepReport
from rw_allocator.runtime import topics
from rw_allocator.runtime.config_topic import config_yaml
from rw_allocator.runtime.status import (DIAGNOSTIC_SUFFIX, diagnostic_values, STATUS_LABEL,
                                         STATUS_NAMES, status_values)

#: The node's name as ``/parameter_events`` gives it, without a namespace.
NODE_NAME = 'allocator_node'

#: The fields of a ``sensor_msgs/JointState`` as plain lists: (name, position, velocity, effort).
JointStateFields = Tuple[List[str], List[float], List[float], List[float]]


@dataclass(frozen=True, eq=False, init=False)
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

    def __init__(self, t_ns: int, stamp_ns: int, wheel_names: Tuple[str, ...],
                 torques: np.ndarray, speeds: Optional[np.ndarray] = None):
        """Keep the answer (one dict update: built on every command)."""
        self.__dict__.update(t_ns=t_ns, stamp_ns=stamp_ns, wheel_names=wheel_names,
                             torques=torques, speeds=speeds)

    def joint_state_fields(self) -> JointStateFields:
        """
        Return the ``wheel_commands`` JointState fields.

        :return: (wheel names, position [], velocity = speed commands [rad/s] or [],
            effort = torques [N m])
        """
        return (list(self.wheel_names), [],
                [] if self.speeds is None else self.speeds.tolist(), self.torques.tolist())


@dataclass(frozen=True, eq=False, init=False)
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

    def __init__(self, t_ns: int, stamp_ns: int, config: AllocatorConfig, report: StepReport,
                 tach_age: float, wheel_speeds: Optional[np.ndarray] = None,
                 health: Optional[HealthVerdict] = None, inputs_lost: int = 0,
                 commands_dropped: int = 0):
        """Keep what the status topics need (one dict update: built on every step)."""
        self.__dict__.update(t_ns=t_ns, stamp_ns=stamp_ns, config=config, report=report,
                             tach_age=tach_age, wheel_speeds=wheel_speeds, health=health,
                             inputs_lost=inputs_lost, commands_dropped=commands_dropped)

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


@dataclass(frozen=True)
class TimerOutput:
    """
    The momentum-mode control timer: it runs exactly while a momentum command is in force.

    A shell with timers of its own (the node) sets its control timer's period and starts or
    stops it; a caller of :meth:`AllocatorRuntime.advance` has nothing to do.
    """

    t_ns: int                   #: time [ns]
    running: bool               #: whether the control timer runs from now on
    period_ns: int              #: its period, ``1 / control_rate_hz`` [ns]


#: Any record a runtime method returns.
Output = Union[CommandOutput, StatusOutput, DiagnosticOutput, ConfigOutput, Rejection,
               ParameterRequest, TimerOutput]


class Outputs(Sequence):
    """
    What one runtime call returns, in publish order; what follows an answer is built last.

    A step's :class:`CommandOutput` comes first. What follows it (the step's report: its
    :class:`StatusOutput` and the diagnostics of a level change) is built when an iteration
    reaches it, so that a caller publishing while it iterates sends the answer before the
    report is built. Any other use (``len``, indexing, ``==``, ``+``) builds everything first,
    and so does the runtime's next call: the rest is always here, never in another call's
    outputs.
    """

    __slots__ = ('_items', '_rest')

    def __init__(self, items: Sequence[Output] = (),
                 rest: Optional[Callable[[], List[Output]]] = None):
        """
        Hold the outputs known now, and the call that builds what follows them.

        :param items: the outputs to publish first
        :param rest: builds the outputs that follow (called once, when first needed)
        """
        self._items = list(items)
        self._rest = rest

    @property
    def built(self) -> bool:
        """Tell whether the rest is built already, or there is none."""
        return self._rest is None

    def settle(self) -> 'Outputs':
        """Build the rest now (nothing when built already); return these outputs."""
        self._built()
        return self

    def _built(self) -> List[Output]:
        rest, self._rest = self._rest, None
        if rest is not None:
            self._items += rest()
        return self._items

    def __iter__(self) -> Iterator[Output]:
        """Yield the outputs in order, the rest built after the first ones were taken."""
        yield from list(self._items)
        if self._rest is not None:
            known = len(self._items)
            yield from self._built()[known:]

    def __len__(self) -> int:
        return len(self._built())

    def __getitem__(self, k):
        return self._built()[k]

    def __eq__(self, other: Any) -> bool:
        return isinstance(other, (list, tuple, Outputs)) and self._built() == list(other)

    def __add__(self, other: Sequence[Output]) -> List[Output]:
        return self._built() + list(other)

    def __radd__(self, other: Sequence[Output]) -> List[Output]:
        return list(other) + self._built()

    def __repr__(self) -> str:
        return f'Outputs({self._items!r}{", ..." if self._rest is not None else ""})'


def _vector(name: str) -> Callable[[StatusOutput], List[float]]:
    return lambda o: getattr(o, name).tolist()


#: Which part of a :class:`StatusOutput` goes to which topic, in publish order: (topic,
#: message kind, the record's values for it (None: nothing goes out), layout label).
#: Kinds: ``'array'`` (Float64MultiArray ``data``), ``'joint_state'`` (JointState name,
#: position, velocity, effort, stamped with the step's stamp), ``'vector'`` (Vector3Stamped
#: x, y, z in the body frame, stamped). The node and the replay both publish from this table.
STATUS_TOPICS: Tuple[Tuple[str, str, Callable[[StatusOutput], Any], Optional[str]], ...] = (
    (topics.ALLOCATION_STATUS, 'array', lambda o: list(o.values), STATUS_LABEL),
    (topics.ALLOCATION_FIELDS, 'joint_state', StatusOutput.fields_joint_state, None),
    (topics.WHEEL_STATUS, 'joint_state', StatusOutput.wheel_status_fields, None),
    (topics.WHEEL_BOUNDS, 'joint_state', StatusOutput.wheel_bounds_fields, None),
    (topics.WHEEL_HEALTH, 'joint_state', StatusOutput.wheel_health_fields, None),
    (topics.COMMANDED_TORQUE, 'vector', _vector('commanded_torque_B'), None),
    (topics.ACHIEVED_TORQUE, 'vector', _vector('achieved_torque_B'), None),
    (topics.UNALLOCATED_TORQUE, 'vector', _vector('unallocated_torque_B'), None),
)
