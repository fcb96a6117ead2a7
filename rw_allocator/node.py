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
``allocator_node``: the ROS 2 shell around the allocation step of :mod:`rw_allocator.core`.

Messages become arrays, :meth:`AllocationStep.step` runs, results become messages; nothing
else. Run it as ``allocator_node --ros-args --params-file config/six_wheel.yaml``.

Topics (all relative, so they remap):

- in ``torque_command`` (geometry_msgs/Vector3Stamped): body torque the wheels must exert
  [N m]; every accepted message is answered by one ``wheel_torque_commands`` message.
- in ``momentum_command`` (geometry_msgs/Vector3Stamped): total wheel momentum [N m s];
  switches to momentum mode, commands go out at ``control_rate_hz``.
- in ``wheel_speeds`` (sensor_msgs/JointState, velocity [rad/s], names matched in any order)
  or ``wheel_speeds_array`` (std_msgs/Float64MultiArray in configured order).
- in ``torque_feedforward`` (geometry_msgs/Vector3Stamped) [N m], added to the torque command.
- in ``wheel_enabled`` (std_msgs/UInt8MultiArray, one per wheel, 0 = failed): sets ``enabled``.
- out ``wheel_torque_commands``, ``wheel_speed_commands`` (std_msgs/Float64MultiArray),
  ``allocation_status`` (std_msgs/Float64MultiArray, labelled layout), ``/diagnostics``.
"""

from __future__ import annotations

import math
import signal
import sys
from typing import Any, Dict, List, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
import rclpy
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile,
                       QoSReliabilityPolicy)
import rclpy.time
from rw_allocator.core.params import (AllocatorConfig, config_from_parameters, PARAMETERS,
                                      ParamSpec)
from rw_allocator.core.status import (diagnostic_values, INPUT_FAULTS, status_fields,
                                      status_key, status_level, status_values)
from rw_allocator.core.step import StepInputError, StepInputs, StepState
from sensor_msgs.msg import JointState
from std_msgs.msg import (Float64MultiArray, MultiArrayDimension, MultiArrayLayout,
                          UInt8MultiArray)

NODE_NAME = 'allocator_node'

_PTYPE = {
    'bool': ParameterType.PARAMETER_BOOL, 'integer': ParameterType.PARAMETER_INTEGER,
    'double': ParameterType.PARAMETER_DOUBLE, 'string': ParameterType.PARAMETER_STRING,
    'bool[]': ParameterType.PARAMETER_BOOL_ARRAY,
    'integer[]': ParameterType.PARAMETER_INTEGER_ARRAY,
    'double[]': ParameterType.PARAMETER_DOUBLE_ARRAY,
    'string[]': ParameterType.PARAMETER_STRING_ARRAY,
}

#: ROS status levels by name
_LEVEL = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
          'ERROR': DiagnosticStatus.ERROR}


class ConfigurationError(Exception):
    """The parameters the node started with do not make a valid configuration."""


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """
    Build the ROS parameter descriptor of one entry of the parameter table.

    Double and double-array parameters are declared with dynamic typing, so that a parameter
    file may write ``[1, 0, 0]`` or ``50`` (YAML integers); the node's pre-set hook turns
    integers into doubles and the core's validation checks the values.

    :param spec: the table entry
    :return: the descriptor (type, description with unit and range, ranges, read-only)
    """
    d = ParameterDescriptor(name=spec.name, type=_PTYPE[spec.type],
                            description=spec.ros_description(), read_only=spec.read_only)
    if spec.choices is not None:
        d.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    if spec.element_type == 'double':
        d.dynamic_typing = True
        if not spec.is_array and (spec.min is not None or spec.max is not None):
            d.floating_point_range = [FloatingPointRange(
                from_value=-sys.float_info.max if spec.min is None else float(spec.min),
                to_value=sys.float_info.max if spec.max is None else float(spec.max))]
    elif spec.type == 'integer' and (spec.min is not None or spec.max is not None):
        d.integer_range = [IntegerRange(
            from_value=-2 ** 63 if spec.min is None else int(spec.min),
            to_value=2 ** 63 - 1 if spec.max is None else int(spec.max), step=0)]
    return d


def _as_double(param: Parameter, spec: Optional[ParamSpec]) -> Parameter:
    """Turn an integer (array) given for a double (array) parameter into doubles."""
    if spec is None or spec.element_type != 'double':
        return param
    if param.type_ == Parameter.Type.INTEGER:
        return Parameter(param.name, Parameter.Type.DOUBLE, float(param.value))
    if param.type_ == Parameter.Type.INTEGER_ARRAY:
        return Parameter(param.name, Parameter.Type.DOUBLE_ARRAY,
                         [float(x) for x in param.value])
    return param


class AllocatorNode(Node):
    """Reaction-wheel allocator: commanded torque or momentum in, wheel commands out."""

    def __init__(self, **kwargs):
        """
        Declare the parameters, build the configuration and create the topics.

        :param kwargs: passed to :class:`rclpy.node.Node`
        :raises ConfigurationError: when the parameters do not make a valid configuration
        """
        super().__init__(NODE_NAME, **kwargs)
        self._specs: Dict[str, ParamSpec] = {p.name: p for p in PARAMETERS}
        refused = []                               # file values rclpy's descriptors refuse
        for spec in PARAMETERS:
            try:
                self._declare(spec)
            except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
                refused.append(f'{spec.name}: {exc}')
                self._declare(spec, ignore_override=True)
        values = self._values()
        try:
            self._config: AllocatorConfig = config_from_parameters(values)
        except ValueError as exc:
            reasons = str(exc).replace('invalid configuration: ', '', 1)
            raise ConfigurationError('invalid configuration: '
                                     + '; '.join(refused + [reasons])) from None
        if refused:
            raise ConfigurationError('invalid configuration: ' + '; '.join(refused))
        self._step = self._config.allocation_step()
        self._pending: Optional[AllocatorConfig] = None
        self._state = StepState()
        self.add_pre_set_parameters_callback(self._pre_set)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)

        self.faults = dict.fromkeys(INPUT_FAULTS, 0)
        self._speeds: Optional[np.ndarray] = None
        self._speeds_stamp = None                  # rclpy Time of the last accepted tach
        self._deadline_missed = False
        self._last_stamp: Dict[str, int] = {}
        self._feedforward = np.zeros(3)
        self._feedforward_time = None
        self._momentum_cmd: Optional[np.ndarray] = None
        self._last_report = None
        self._last_fault: Optional[str] = None
        self._level_published: Optional[str] = None
        self._status_key = None

        cfg = self._config
        qos = QoSProfile(
            history=QoSHistoryPolicy.KEEP_LAST, depth=cfg.qos_depth,
            reliability=(QoSReliabilityPolicy.RELIABLE if cfg.qos_reliability == 'reliable'
                         else QoSReliabilityPolicy.BEST_EFFORT),
            durability=QoSDurabilityPolicy.VOLATILE)
        tach_qos = QoSProfile(history=qos.history, depth=qos.depth,
                              reliability=qos.reliability, durability=qos.durability)
        # rclpy gives every publisher and subscription default QoS-event handlers, each one
        # more waitable that the executor re-arms on every wake-up (a measurable share of the
        # per-message cost): the node keeps only the events it acts on.
        quiet_sub = SubscriptionEventCallbacks(use_default_callbacks=False)
        quiet_pub = PublisherEventCallbacks(use_default_callbacks=False)
        tach_events = SubscriptionEventCallbacks(
            incompatible_qos=self._on_tach_incompatible, use_default_callbacks=False)
        if cfg.values['qos.tach_deadline']:
            tach_qos.deadline = Duration(seconds=cfg.tach_timeout)
            tach_events = SubscriptionEventCallbacks(
                deadline=self._on_tach_deadline, incompatible_qos=self._on_tach_incompatible,
                use_default_callbacks=False)

        def pub(msg_type, topic, profile):
            return self.create_publisher(msg_type, topic, profile, event_callbacks=quiet_pub)

        def sub(msg_type, topic, callback, profile=qos, events=quiet_sub):
            return self.create_subscription(msg_type, topic, callback, profile,
                                            event_callbacks=events)

        self.pub_torque = pub(Float64MultiArray, 'wheel_torque_commands', qos)
        self.pub_speed = pub(Float64MultiArray, 'wheel_speed_commands', qos)
        self.pub_status = pub(Float64MultiArray, 'allocation_status', qos)
        self.pub_diag = pub(DiagnosticArray, '/diagnostics', 10)
        # wheel speeds first: the executor serves ready subscriptions in creation order, so a
        # tach reading and a command that arrive together are taken tach first
        sub(JointState, 'wheel_speeds', self._on_joint_state, tach_qos, tach_events)
        sub(Float64MultiArray, 'wheel_speeds_array', self._on_speed_array, tach_qos,
            tach_events)
        sub(Vector3Stamped, 'torque_feedforward', self._on_feedforward)
        sub(Vector3Stamped, 'torque_command', self._on_torque)
        sub(Vector3Stamped, 'momentum_command', self._on_momentum)
        sub(UInt8MultiArray, 'wheel_enabled', self._on_wheel_enabled)
        # runs only in momentum mode (started by the first momentum command)
        self._control_timer = self.create_timer(1.0 / cfg.control_rate_hz, self._on_control,
                                                autostart=False)
        self._diag_timer = self.create_timer(1.0 / cfg.values['diagnostics_rate_hz'],
                                             self._publish_diagnostics)
        self._torque_msg = Float64MultiArray()
        self._status_msg = Float64MultiArray(layout=self._layout())
        # store file integers as doubles; the hooks need everything above (post-set: timers)
        normalized = [_as_double(self.get_parameter(p.name), p) for p in PARAMETERS]
        ints = [p for p, spec in zip(normalized, PARAMETERS)
                if spec.element_type == 'double' and p.type_ != self.get_parameter(p.name).type_]
        if ints:
            self.set_parameters(ints)              # store file integers as doubles
        self.get_logger().info(
            f'{cfg.n} wheels ({len(cfg.active_indices)} enabled, rank {cfg.active_rank}), '
            f'law {cfg.law}, config {cfg.config_id}')
        for w in cfg.warnings:
            self.get_logger().warn(w)

    # ------------------------------------------------------------------ parameters
    def _declare(self, spec: ParamSpec, ignore_override: bool = False) -> None:
        """Declare one parameter of the table; an empty array default keeps its type."""
        d = descriptor(spec)
        if spec.is_array and not spec.default and not d.dynamic_typing:
            # rclpy types an empty list as a byte array: declare the type, then the value
            ptype = Parameter.Type(d.type)
            p = self.declare_parameter(spec.name, ptype, d, ignore_override)
            if p.type_ == Parameter.Type.NOT_SET:
                self.set_parameters([Parameter(spec.name, ptype, [])])
            return
        default = list(spec.default) if spec.is_array else spec.default
        self.declare_parameter(spec.name, default, d, ignore_override)

    def _values(self) -> Dict[str, Any]:
        return {p.name: self.get_parameter(p.name).value for p in PARAMETERS}

    def _pre_set(self, params: List[Parameter]) -> List[Parameter]:
        """Normalize: integers given for double parameters become doubles."""
        return [_as_double(p, self._specs.get(p.name)) for p in params]

    def _on_set(self, params: List[Parameter]) -> SetParametersResult:
        """Validate the candidate configuration as a whole: current values plus the request."""
        values = self._values()
        for p in params:
            values[p.name] = p.value
        try:
            cfg = config_from_parameters(values)
            cfg.allocation_step()                  # build the facet tables now, not per tick
        except ValueError as exc:
            self._pending = None
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending = cfg
        return SetParametersResult(successful=True)

    def _post_set(self, params: List[Parameter]) -> None:
        """Swap the validated configuration in, between two commands."""
        cfg, self._pending = self._pending, None
        if cfg is None:
            return
        changed = cfg.config_id != self._config.config_id
        if cfg.wheel_names != self._config.wheel_names:
            self._speeds = None                    # measured for wheels no longer configured
        self._config = cfg
        self._step = cfg.allocation_step()
        self._status_msg.layout = self._layout()
        if abs(self._control_timer.timer_period_ns * 1e-9 - 1.0 / cfg.control_rate_hz) > 1e-12:
            self._control_timer.timer_period_ns = int(1e9 / cfg.control_rate_hz)
            if self._momentum_cmd is not None:
                self._control_timer.reset()
        if changed:
            self._state = StepState()
            self.get_logger().info(
                f'configuration {cfg.config_id}: {len(cfg.active_indices)} of {cfg.n} wheels '
                f'enabled, rank {cfg.active_rank}')
            for w in cfg.warnings:
                self.get_logger().warn(w)

    # ------------------------------------------------------------------ inputs
    def _reject(self, kind: str, text: str) -> None:
        """Count a rejected input, log it (throttled) and raise the diagnostics to ERROR."""
        self.faults[kind] += 1
        self._last_fault = f'{kind}: {text}'
        self.get_logger().error(f'rejected {kind}: {text}', throttle_duration_sec=1.0)
        self._publish_diagnostics(force=True)

    def _stamp_ok(self, topic: str, msg_stamp) -> bool:
        """Check a header stamp: not in the future, not going backwards; zero means now."""
        ns = msg_stamp.sec * 1_000_000_000 + msg_stamp.nanosec
        if ns == 0:
            return True
        tol = int(self._config.values['stamp_tolerance'] * 1e9)
        now = self.get_clock().now().nanoseconds
        if ns > now + tol:
            self._reject('future_stamp', f'{topic} stamped {(ns - now) * 1e-9:.3f} s ahead')
            return False
        last = self._last_stamp.get(topic)
        if last is not None and ns < last - tol:
            self._reject('stamp_backwards',
                         f'{topic} stamped {(last - ns) * 1e-9:.3f} s before the previous one')
            return False
        self._last_stamp[topic] = max(ns, last or 0)
        return True

    def _vector(self, topic: str, msg: Vector3Stamped) -> Optional[np.ndarray]:
        v = np.array([msg.vector.x, msg.vector.y, msg.vector.z])
        if not np.isfinite(v).all():
            self._reject('nonfinite', f'{topic} has NaN or Inf: {v.tolist()}')
            return None
        if not self._stamp_ok(topic, msg.header.stamp):
            return None
        return v

    def _on_torque(self, msg: Vector3Stamped) -> None:
        torque_B = self._vector('torque_command', msg)
        if torque_B is None:
            return
        if self._momentum_cmd is not None:
            self._momentum_cmd = None
            self._control_timer.cancel()
        now = self.get_clock().now()
        if self._feedforward_time is not None:
            torque_B = torque_B + self._feedforward_at(now)
        self._run(StepInputs(torque_B=torque_B, **self._tach_inputs(now)))

    def _on_momentum(self, msg: Vector3Stamped) -> None:
        H = self._vector('momentum_command', msg)
        if H is not None:
            if self._momentum_cmd is None:
                self._control_timer.reset()
            self._momentum_cmd = H

    def _on_control(self) -> None:
        if self._momentum_cmd is not None:
            self._run(StepInputs(momentum_B=self._momentum_cmd,
                                 **self._tach_inputs(self.get_clock().now()),
                                 dt=1.0 / self._config.control_rate_hz))

    def _on_feedforward(self, msg: Vector3Stamped) -> None:
        v = self._vector('torque_feedforward', msg)
        if v is not None:
            self._feedforward = v
            self._feedforward_time = self.get_clock().now()

    def _feedforward_at(self, now) -> np.ndarray:
        age = (now.nanoseconds - self._feedforward_time.nanoseconds) * 1e-9
        return self._feedforward if age <= self._config.values['feedforward_timeout'] else (
            np.zeros(3))

    def _on_joint_state(self, msg: JointState) -> None:
        names = self._config.wheel_names
        index = {name: k for k, name in enumerate(msg.name)}
        missing = [name for name in names if name not in index]
        if missing:
            self._reject('joint_names', f'wheel_speeds lacks {missing} (got {list(msg.name)})')
            return
        if len(msg.velocity) != len(msg.name):
            self._reject('wrong_length', f'wheel_speeds has {len(msg.velocity)} velocities '
                                         f'for {len(msg.name)} names')
            return
        v = np.asarray(msg.velocity, dtype=float)[[index[name] for name in names]]
        self._accept_speeds('wheel_speeds', v, msg.header.stamp)

    def _on_speed_array(self, msg: Float64MultiArray) -> None:
        v = np.asarray(msg.data, dtype=float)
        if v.shape != (self._config.n,):
            self._reject('wrong_length', f'wheel_speeds_array has {v.size} values, '
                                         f'expected {self._config.n}')
            return
        self._accept_speeds('wheel_speeds_array', v, None)

    def _accept_speeds(self, topic: str, v: np.ndarray, stamp) -> None:
        if not np.isfinite(v).all():
            self._reject('nonfinite', f'{topic} has NaN or Inf')
            return
        now = self.get_clock().now()
        if stamp is not None:
            if not self._stamp_ok(topic, stamp):
                return
            if stamp.sec or stamp.nanosec:
                now = rclpy.time.Time.from_msg(stamp, clock_type=now.clock_type)
        self._speeds = v
        self._speeds_stamp = now
        self._deadline_missed = False

    def _on_tach_incompatible(self, info) -> None:
        self.get_logger().error(
            'a wheel-speed publisher has incompatible QoS (with qos.tach_deadline, it must '
            'offer a deadline no longer than tach_timeout): its messages are not received',
            throttle_duration_sec=5.0)

    def _on_tach_deadline(self, info) -> None:
        self._deadline_missed = True
        self.get_logger().warn('wheel speeds missed their QoS deadline: null-space feedback '
                               'off', throttle_duration_sec=1.0)
        self._publish_diagnostics(force=True)

    def _tach_inputs(self, now) -> Dict[str, Any]:
        """Wheel speeds and their age at ``now`` (rclpy Time), as StepInputs fields."""
        if self._speeds is None:
            return {}
        age = (now.nanoseconds - self._speeds_stamp.nanoseconds) * 1e-9
        if self._deadline_missed:
            age = math.inf
        return {'wheel_speeds': self._speeds, 'tach_age': max(age, 0.0)}

    def _on_wheel_enabled(self, msg: UInt8MultiArray) -> None:
        flags = list(msg.data)
        if len(flags) != self._config.n:
            self._reject('wrong_length', f'wheel_enabled has {len(flags)} values, '
                                         f'expected {self._config.n}')
            return
        result = self.set_parameters([Parameter('enabled', value=[bool(f) for f in flags])])[0]
        if not result.successful:
            self._reject('invalid_enable', result.reason)

    # ------------------------------------------------------------------ the step
    def _run(self, inputs: StepInputs) -> None:
        try:
            u, self._state, report = self._step.step(inputs, self._state)
        except StepInputError as exc:
            self._reject('invalid_input', str(exc))
            return
        if not np.isfinite(u).all():               # never publish a non-finite number
            self._reject('nonfinite_output', f'allocation gave {u.tolist()}')
            return
        self._torque_msg.data = u.tolist()         # the answer first; bookkeeping after
        self.pub_torque.publish(self._torque_msg)
        if report.speed_commands is not None:
            self.pub_speed.publish(Float64MultiArray(data=report.speed_commands.tolist()))
        if report.torque_utilization > 1.0 + 1e-9:
            self.faults['out_of_envelope'] += 1
        self._status_msg.data = status_values(report, inputs.tach_age)
        self.pub_status.publish(self._status_msg)
        self._last_report = report
        # the diagnostic level can only change with these flags: recompute it only then
        key = status_key(report, self._config)
        if key != self._status_key:
            self._status_key = key
            level, _ = status_level(report, self._config, self.faults_since_diag())
            if level != self._level_published:
                self._publish_diagnostics(force=True)

    def faults_since_diag(self) -> bool:
        """Tell whether an input was rejected since the last diagnostics status."""
        return self._last_fault is not None

    def _layout(self) -> MultiArrayLayout:
        fields = status_fields(self._config.wheel_names)
        return MultiArrayLayout(dim=[MultiArrayDimension(
            label=','.join(fields), size=len(fields), stride=len(fields))], data_offset=0)

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self, force: bool = False) -> None:
        cfg = self._config
        report = self._last_report
        level, message = status_level(report, cfg, self._last_fault is not None)
        if self._deadline_missed:                  # the watchdog speaks before the next step
            note = 'wheel speeds missed their QoS deadline: null-space feedback off'
            level, message = ('WARN', note) if level == 'OK' else (level, f'{message}; {note}')
        if self._last_fault is not None:
            message = f'rejected input ({self._last_fault}); ' + message
        st = DiagnosticStatus(level=_LEVEL[level], name='rw_allocator: allocation',
                              message=message, hardware_id=cfg.config_id)
        tach = self._tach_inputs(self.get_clock().now())
        kv = diagnostic_values(cfg, report, tach.get('tach_age', math.inf),
                               self._deadline_missed, self.faults)
        st.values = [KeyValue(key=k, value=v) for k, v in kv.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.get_clock().now().to_msg()
        self.pub_diag.publish(arr)
        self._level_published = level
        self._last_fault = None


def main(args=None) -> int:
    """
    Run the allocator node until Ctrl-C or shutdown.

    :param args: command-line arguments for rclpy (``--ros-args ...``)
    :return: exit status (2 for an invalid configuration)
    """
    # Ctrl-C: rclpy's handler (installed by init, chained to this one) shuts the context down
    # and spin ends. Python's own handler would also raise KeyboardInterrupt wherever the
    # main thread is, even inside rclpy's C++ taking a message (a RuntimeError then), so it
    # does nothing while the node runs.
    previous = signal.signal(signal.SIGINT, lambda signum, frame: None)
    try:
        try:
            rclpy.init(args=args)
        except _rclpy.RCLError as exc:             # e.g. a missing or unparsable params file
            print(f'{NODE_NAME}: error: {exc}', file=sys.stderr)
            return 2
        node = None
        try:
            node = AllocatorNode()
            rclpy.spin(node)
        except ConfigurationError as exc:
            print(f'{NODE_NAME}: error: {exc}', file=sys.stderr)
            return 2
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except _rclpy.RCLError:
            # the context was shut down by the signal handler's thread while the executor
            # was building its wait set ("context is not valid")
            if rclpy.ok():
                raise
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
    finally:
        signal.signal(signal.SIGINT, previous)
    return 0


if __name__ == '__main__':
    sys.exit(main())
