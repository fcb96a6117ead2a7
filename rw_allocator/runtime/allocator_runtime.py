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
The allocator's input rules, ROS-free: shared by ``allocator_node`` and the offline replay.

Message objects are read by field name only (``header.stamp``, ``vector``, ``name``,
``velocity``, ``data``), which rclpy's and rosbags' messages share.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from rw_allocator.config.table import AllocatorConfig, config_from_parameters
from rw_allocator.control.step import StepInputError, StepInputs, StepReport, StepState
from rw_allocator.runtime.status import (diagnostic_values, INPUT_FAULTS, status_fields,
                                         status_key, status_level, status_values)

#: Nanoseconds per second.
NS = 1_000_000_000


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
    field_of = {1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
                5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
                8: 'double_array_value', 9: 'string_array_value'}
    name = field_of.get(int(v.type))
    if name is None:
        return None
    value = getattr(v, name)
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value if isinstance(value, (bool, int, float, str)) else list(value)


@dataclass
class Output:
    """One message the allocator publishes."""

    topic: str                             #: relative name, or ``/diagnostics``
    t_ns: int                              #: time [ns]
    values: Optional[np.ndarray] = None    #: the data of a Float64MultiArray topic
    diagnostic: Optional[Tuple[str, str, Dict[str, str]]] = None   #: (level, message, kv)


class InputRules:
    """
    The allocator's input handling with the time injected: the one copy of the node's rules.

    ``allocator_node`` (with its clock) and the offline bag replay (with log times) both run
    this class, so they cannot drift apart. Each ``on_*`` method takes a message (rclpy's and
    rosbags' message objects have the same fields) and the time it was received [ns], applies
    the checks (finite values, wheel names, lengths, stamps), counts rejected inputs by kind,
    runs :meth:`AllocationStep.step` for a command and emits what the node publishes through
    the ``emit_*`` methods (by default collected as :class:`Output` records, returned by each
    call). :meth:`advance` runs the node's timers (momentum-mode control loop, diagnostics)
    up to a time, for callers without timers of their own.
    """

    def __init__(self, config: AllocatorConfig, start_ns: int = 0):
        """
        Start the allocator at ``start_ns`` (its diagnostics timer runs from there).

        :param config: the configuration (as the node's parameters would give it)
        :param start_ns: the time the node starts [ns]
        """
        self.config = config
        self._step = config.allocation_step()
        self._state = StepState()
        #: fully qualified node name whose /parameter_events apply
        self.node_name = '/allocator_node'
        self.faults: Dict[str, int] = dict.fromkeys(INPUT_FAULTS, 0)
        #: every rejected input: (time [ns], kind, text), while keep_rejections is set
        self.rejections: List[Tuple[int, str, str]] = []
        self.keep_rejections = True
        self._speeds: Optional[np.ndarray] = None
        self._speeds_stamp: Optional[int] = None
        self._last_stamp: Dict[str, int] = {}
        self._feedforward = np.zeros(3)
        self._feedforward_time: Optional[int] = None
        self._momentum_cmd: Optional[np.ndarray] = None
        self._last_report: Optional[StepReport] = None
        self._last_fault: Optional[str] = None
        self._level_published: Optional[str] = None
        self._control_period = int(float(1.0 / config.control_rate_hz) * NS)
        self._control_next: Optional[int] = None
        self._diag_period = int(float(1.0 / config.values['diagnostics_rate_hz']) * NS)
        self._diag_next = int(start_ns) + self._diag_period
        self._out: List[Output] = []
        self._status_key = None
        #: the wheel-speed QoS deadline was missed (the node's watchdog sets it)
        self.deadline_missed = False
        #: number of steps run: (torque commands, momentum ticks)
        self.steps = [0, 0]

    # ------------------------------------------------------------------ timers
    def advance(self, now_ns: int) -> List[Output]:
        """
        Run the timers due at or before ``now_ns``, in time order.

        :param now_ns: the time [ns]
        :return: what they published
        """
        while True:
            ctl = self._control_next if self._momentum_cmd is not None else None
            due = [t for t in (ctl, self._diag_next) if t is not None and t <= now_ns]
            if not due:
                break
            t = min(due)
            if ctl is not None and ctl == t:    # control timer was created first
                self._control_next = ctl + self._control_period
                self.on_control(t)
            else:
                self._diag_next += self._diag_period
                self.publish_diagnostics(t)
        return self._flush()

    def _flush(self) -> List[Output]:
        out, self._out = self._out, []
        return out

    # ------------------------------------------------------------------ inputs
    def _reject(self, now: int, kind: str, text: str) -> None:
        self.faults[kind] += 1
        self._last_fault = f'{kind}: {text}'
        if self.keep_rejections:
            self.rejections.append((now, kind, text))
        self.log_rejection(kind, text)
        self.publish_diagnostics(now)

    def log_rejection(self, kind: str, text: str) -> None:
        """Report a rejected input (override to log; the node logs throttled)."""

    def _stamp_ok(self, now: int, topic: str, ns: int) -> bool:
        if ns == 0:
            return True
        tol = int(self.config.values['stamp_tolerance'] * 1e9)
        if ns > now + tol:
            self._reject(now, 'future_stamp', f'{topic} stamped {(ns - now) * 1e-9:.3f} s ahead')
            return False
        last = self._last_stamp.get(topic)
        if last is not None and ns < last - tol:
            self._reject(now, 'stamp_backwards',
                         f'{topic} stamped {(last - ns) * 1e-9:.3f} s before the previous one')
            return False
        self._last_stamp[topic] = max(ns, last or 0)
        return True

    def _vector(self, now: int, topic: str, msg: Any) -> Optional[np.ndarray]:
        v = vector_of(msg)
        if not np.isfinite(v).all():
            self._reject(now, 'nonfinite', f'{topic} has NaN or Inf: {v.tolist()}')
            return None
        if not self._stamp_ok(now, topic, stamp_ns(msg.header.stamp)):
            return None
        return v

    def _tach_inputs(self, now: int) -> Dict[str, Any]:
        if self._speeds is None:
            return {}
        age = math.inf if self.deadline_missed else (now - self._speeds_stamp) * 1e-9
        return {'wheel_speeds': self._speeds, 'tach_age': max(age, 0.0)}

    @property
    def momentum_mode(self) -> bool:
        """Tell whether a momentum command is in force (the control loop runs)."""
        return self._momentum_cmd is not None

    def on_torque(self, now: int, msg: Any) -> List[Output]:
        """
        Handle a ``torque_command`` (Vector3Stamped [N m]) received at ``now`` [ns].

        :param now: receive time [ns]
        :param msg: the message
        :return: what the node publishes
        """
        torque_B = self._vector(now, 'torque_command', msg)
        if torque_B is not None:
            self._momentum_cmd = None
            if self._feedforward_time is not None:
                torque_B = torque_B + self._feedforward_at(now)
            self._run(now, StepInputs(torque_B=torque_B, **self._tach_inputs(now)))
        return self._flush()

    def on_momentum(self, now: int, msg: Any) -> List[Output]:
        """
        Handle a ``momentum_command`` (Vector3Stamped [N m s]): start the control timer.

        :param now: receive time [ns]
        :param msg: the message
        :return: what the node publishes
        """
        H = self._vector(now, 'momentum_command', msg)
        if H is not None:
            if self._momentum_cmd is None:
                self._control_next = now + self._control_period
            self._momentum_cmd = H
        return self._flush()

    def on_control(self, now: int) -> None:
        """Run one momentum-mode control tick (the node's control timer)."""
        if self._momentum_cmd is not None:
            self._run(now, StepInputs(momentum_B=self._momentum_cmd, **self._tach_inputs(now),
                                      dt=1.0 / self.config.control_rate_hz))

    def on_feedforward(self, now: int, msg: Any) -> List[Output]:
        """
        Handle a ``torque_feedforward`` (Vector3Stamped [N m]).

        :param now: receive time [ns]
        :param msg: the message
        :return: what the node publishes
        """
        v = self._vector(now, 'torque_feedforward', msg)
        if v is not None:
            self._feedforward = v
            self._feedforward_time = now
        return self._flush()

    def _feedforward_at(self, now: int) -> np.ndarray:
        age = (now - self._feedforward_time) * 1e-9
        return self._feedforward if age <= self.config.values['feedforward_timeout'] else (
            np.zeros(3))

    def on_joint_state(self, now: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_speeds`` (JointState, velocity [rad/s], names in any order).

        :param now: receive time [ns]
        :param msg: the message
        :return: what the node publishes
        """
        names = self.config.wheel_names
        index = {name: k for k, name in enumerate(msg.name)}
        missing = [name for name in names if name not in index]
        if missing:
            self._reject(now, 'joint_names',
                         f'wheel_speeds lacks {missing} (got {list(msg.name)})')
        elif len(msg.velocity) != len(msg.name):
            self._reject(now, 'wrong_length', f'wheel_speeds has {len(msg.velocity)} '
                                              f'velocities for {len(msg.name)} names')
        else:
            v = np.asarray(msg.velocity, dtype=float)[[index[name] for name in names]]
            self._accept_speeds(now, 'wheel_speeds', v, stamp_ns(msg.header.stamp))
        return self._flush()

    def on_speed_array(self, now: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_speeds_array`` (Float64MultiArray [rad/s], configured order).

        :param now: receive time [ns]
        :param msg: the message
        :return: what the node publishes
        """
        v = np.asarray(msg.data, dtype=float)
        if v.shape != (self.config.n,):
            self._reject(now, 'wrong_length', f'wheel_speeds_array has {v.size} values, '
                                              f'expected {self.config.n}')
        else:
            self._accept_speeds(now, 'wheel_speeds_array', v, None)
        return self._flush()

    def _accept_speeds(self, now: int, topic: str, v: np.ndarray,
                       stamp: Optional[int]) -> None:
        if not np.isfinite(v).all():
            self._reject(now, 'nonfinite', f'{topic} has NaN or Inf')
            return
        t = now
        if stamp is not None:
            if not self._stamp_ok(now, topic, stamp):
                return
            if stamp:
                t = stamp
        self._speeds = v
        self._speeds_stamp = t
        self.deadline_missed = False

    def on_wheel_enabled(self, now: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_enabled`` (UInt8MultiArray, 0 = failed): the ``enabled`` parameter.

        :param now: receive time [ns]
        :param msg: the message
        :return: what the node publishes
        """
        flags = [int(f) for f in msg.data]
        if len(flags) != self.config.n:
            self._reject(now, 'wrong_length', f'wheel_enabled has {len(flags)} values, '
                                              f'expected {self.config.n}')
            return self._flush()
        self.request_parameters(now, {'enabled': [bool(f) for f in flags]}, 'invalid_enable')
        return self._flush()

    def on_parameter_event(self, now: int, msg: Any) -> List[Output]:
        """
        Apply a parameter change the node itself announced on ``/parameter_events``.

        Only the events of this allocator (``self.node_name``) and of parameters of the table
        count: an operator's ``enabled`` change through the parameter service, say. An event
        is what the node accepted, so a change the replay's configuration rejects is counted
        as ``invalid_input``.

        :param now: receive time [ns]
        :param msg: rcl_interfaces/msg/ParameterEvent
        :return: what the node publishes
        """
        if msg.node != self.node_name:
            return self._flush()
        changes = {}
        for p in list(msg.new_parameters) + list(msg.changed_parameters):
            if p.name in self.config.values:
                changes[p.name] = parameter_value(p.value)
        if changes:
            self.request_parameters(now, changes, 'invalid_input')
        return self._flush()

    def request_parameters(self, now: int, changes: Dict[str, Any], fault: str) -> None:
        """
        Ask for a parameter change (``wheel_enabled``, a replayed parameter event).

        Here: validate the candidate configuration as a whole and swap it in, or count the
        rejection as ``fault``. The node overrides this to go through its parameter server
        (whose hooks end in :meth:`set_config`).

        :param now: time [ns]
        :param changes: {parameter name: value}
        :param fault: rejection kind to count when the change is invalid
        """
        values = dict(self.config.values)
        values.update(changes)
        try:
            cfg = config_from_parameters(values)
            cfg.allocation_step()
        except ValueError as exc:
            self._reject(now, fault, str(exc))
            return
        self.set_config(cfg)

    def set_config(self, cfg: AllocatorConfig) -> None:
        """
        Swap a validated configuration in, between two commands.

        :param cfg: the new configuration (its facet tables already built)
        """
        changed = cfg.config_id != self.config.config_id
        if cfg.wheel_names != self.config.wheel_names:
            self._speeds = None                    # measured for wheels no longer configured
        self.config = cfg
        self._step = cfg.allocation_step()
        self._control_period = int(float(1.0 / cfg.control_rate_hz) * NS)
        self._diag_period = int(float(1.0 / cfg.values['diagnostics_rate_hz']) * NS)
        self._status_key = None
        if changed:
            self._state = StepState()

    # ------------------------------------------------------------------ the step
    def _run(self, now: int, inputs: StepInputs) -> None:
        try:
            u, self._state, report = self._step.step(inputs, self._state)
        except StepInputError as exc:
            self._reject(now, 'invalid_input', str(exc))
            return
        if not np.isfinite(u).all():               # never publish a non-finite number
            self._reject(now, 'nonfinite_output', f'allocation gave {u.tolist()}')
            return
        self.steps[0 if report.mode != 'momentum' else 1] += 1
        self.emit_commands(now, u)                  # the answer first; bookkeeping after
        if report.speed_commands is not None:
            self.emit_speed_commands(now, report.speed_commands)
        if report.torque_utilization > 1.0 + 1e-9:
            self.faults['out_of_envelope'] += 1
        self.emit_status(now, status_values(report, inputs.tach_age))
        first = self._last_report is None
        self._last_report = report
        # the diagnostic level can only change with these flags: recompute it only then
        key = status_key(report, self.config)
        if key != self._status_key:
            self._status_key = key
            level, _ = status_level(report, self.config, self._last_fault is not None)
            if level != self._level_published or first:
                self.publish_diagnostics(now)

    def publish_diagnostics(self, now: int) -> None:
        """
        Emit the diagnostic status (level, message, key-values) of the latest step.

        :param now: time [ns]
        """
        cfg = self.config
        report = self._last_report
        level, message = status_level(report, cfg, self._last_fault is not None)
        if self.deadline_missed:                   # the watchdog speaks before the next step
            note = 'wheel speeds missed their QoS deadline: null-space feedback off'
            level, message = ('WARN', note) if level == 'OK' else (level, f'{message}; {note}')
        if self._last_fault is not None:
            message = f'rejected input ({self._last_fault}); ' + message
        tach = self._tach_inputs(now)
        kv = diagnostic_values(cfg, report, tach.get('tach_age', math.inf),
                               self.deadline_missed, self.faults)
        self.emit_diagnostics(now, level, message, kv)
        self._level_published = level
        self._last_fault = None

    # ------------------------------------------------------------------ outputs
    def status_labels(self) -> Tuple[str, ...]:
        """Return the names of the ``allocation_status`` values of the configuration."""
        return status_fields(self.config.wheel_names)

    def emit_commands(self, now: int, u: np.ndarray) -> None:
        """Emit ``wheel_torque_commands`` [N m] (override to publish)."""
        self._out.append(Output('wheel_torque_commands', now, np.array(u, dtype=float)))

    def emit_speed_commands(self, now: int, w: np.ndarray) -> None:
        """Emit ``wheel_speed_commands`` [rad/s] (override to publish)."""
        self._out.append(Output('wheel_speed_commands', now, np.array(w, dtype=float)))

    def emit_status(self, now: int, values: List[float]) -> None:
        """Emit ``allocation_status`` (:meth:`status_labels` order; override to publish)."""
        self._out.append(Output('allocation_status', now, np.array(values, dtype=float)))

    def emit_diagnostics(self, now: int, level: str, message: str,
                         kv: Dict[str, str]) -> None:
        """Emit the ``/diagnostics`` status (override to publish)."""
        self._out.append(Output('/diagnostics', now, None, (level, message, kv)))
