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

from dataclasses import dataclass
import functools
from typing import Any, Dict, List, Mapping, Optional, Tuple, Union

import numpy as np

from rw_allocator.config.config import AllocatorConfig
from rw_allocator.control.health import HealthVerdict
from rw_allocator.control.step import StepReport
from rw_allocator.runtime import topics
from rw_allocator.runtime.config_topic import config_yaml
from rw_allocator.runtime.status import (DIAGNOSTIC_SUFFIX, diagnostic_values, STATUS_NAMES,
                                         status_values)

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


#: Any record a runtime method returns.
Output = Union[CommandOutput, StatusOutput, DiagnosticOutput, ConfigOutput, Rejection,
               ParameterRequest]
