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
``allocator_node``: the ROS 2 shell around the allocation step of :mod:`rw_allocator.runtime`.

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

import sys
from typing import Any, Dict, List, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
import numpy as np
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile,
                       QoSReliabilityPolicy)
from rw_allocator.config.table import (AllocatorConfig, config_from_parameters, PARAMETERS,
                                       ParamSpec)
from rw_allocator.ros import spin
from rw_allocator.runtime.allocator_runtime import InputRules
from rw_allocator.runtime.status import status_fields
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
        self._pending: Optional[AllocatorConfig] = None
        self.add_pre_set_parameters_callback(self._pre_set)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        # the input rules: the same class the offline bag replay runs
        self.rules = _NodeRules(self, self._config, self._now())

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
        self._diag_timer = self.create_timer(
            1.0 / cfg.values['diagnostics_rate_hz'],
            lambda: self.rules.publish_diagnostics(self._now()))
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
        self._config = cfg
        self.rules.set_config(cfg)
        self._status_msg.layout = self._layout()
        if abs(self._control_timer.timer_period_ns * 1e-9 - 1.0 / cfg.control_rate_hz) > 1e-12:
            self._control_timer.timer_period_ns = int(1e9 / cfg.control_rate_hz)
            if self.rules.momentum_mode:
                self._control_timer.reset()
        diag_period = int(1e9 / cfg.values['diagnostics_rate_hz'])
        if self._diag_timer.timer_period_ns != diag_period:
            self._diag_timer.timer_period_ns = diag_period
        if changed:
            self.get_logger().info(
                f'configuration {cfg.config_id}: {len(cfg.active_indices)} of {cfg.n} wheels '
                f'enabled, rank {cfg.active_rank}')
            for w in cfg.warnings:
                self.get_logger().warn(w)

    # ------------------------------------------------------------------ inputs
    def _now(self) -> int:
        return self.get_clock().now().nanoseconds

    def _momentum_timer(self) -> None:
        """Run the control timer exactly while a momentum command is in force."""
        if self.rules.momentum_mode and self._control_timer.is_canceled():
            self._control_timer.reset()
        elif not self.rules.momentum_mode and not self._control_timer.is_canceled():
            self._control_timer.cancel()

    def _on_torque(self, msg: Vector3Stamped) -> None:
        self.rules.on_torque(self._now(), msg)
        self._momentum_timer()

    def _on_momentum(self, msg: Vector3Stamped) -> None:
        self.rules.on_momentum(self._now(), msg)
        self._momentum_timer()

    def _on_control(self) -> None:
        self.rules.on_control(self._now())

    def _on_feedforward(self, msg: Vector3Stamped) -> None:
        self.rules.on_feedforward(self._now(), msg)

    def _on_joint_state(self, msg: JointState) -> None:
        self.rules.on_joint_state(self._now(), msg)

    def _on_speed_array(self, msg: Float64MultiArray) -> None:
        self.rules.on_speed_array(self._now(), msg)

    def _on_wheel_enabled(self, msg: UInt8MultiArray) -> None:
        self.rules.on_wheel_enabled(self._now(), msg)

    def _on_tach_incompatible(self, info) -> None:
        self.get_logger().error(
            'a wheel-speed publisher has incompatible QoS (with qos.tach_deadline, it must '
            'offer a deadline no longer than tach_timeout): its messages are not received',
            throttle_duration_sec=5.0)

    def _on_tach_deadline(self, info) -> None:
        self.rules.deadline_missed = True
        self.get_logger().warn('wheel speeds missed their QoS deadline: null-space feedback '
                               'off', throttle_duration_sec=1.0)
        self.rules.publish_diagnostics(self._now())

    @property
    def faults(self) -> Dict[str, int]:
        """Return the rejected-input counters by kind."""
        return self.rules.faults

    def _layout(self) -> MultiArrayLayout:
        fields = status_fields(self._config.wheel_names)
        return MultiArrayLayout(dim=[MultiArrayDimension(
            label=','.join(fields), size=len(fields), stride=len(fields))], data_offset=0)


class _NodeRules(InputRules):
    """The shared input rules, publishing through the node's publishers."""

    def __init__(self, node: AllocatorNode, config: AllocatorConfig, start_ns: int):
        super().__init__(config, start_ns)
        self.node = node
        self.keep_rejections = False               # counted, not stored (runs for days)

    def request_parameters(self, now: int, changes: Dict[str, Any], fault: str) -> None:
        """Go through the parameter server: its hooks validate, then call set_config."""
        result = self.node.set_parameters(
            [Parameter(name, value=value) for name, value in changes.items()])
        for r in result:
            if not r.successful:
                self._reject(now, fault, r.reason)
                return

    def log_rejection(self, kind: str, text: str) -> None:
        """Log a rejected input (throttled)."""
        self.node.get_logger().error(f'rejected {kind}: {text}', throttle_duration_sec=1.0)

    def emit_commands(self, now: int, u: np.ndarray) -> None:
        """Publish ``wheel_torque_commands``."""
        msg = self.node._torque_msg
        msg.data = u.tolist()
        self.node.pub_torque.publish(msg)

    def emit_speed_commands(self, now: int, w: np.ndarray) -> None:
        """Publish ``wheel_speed_commands``."""
        self.node.pub_speed.publish(Float64MultiArray(data=np.asarray(w).tolist()))

    def emit_status(self, now: int, values: List[float]) -> None:
        """Publish ``allocation_status``."""
        msg = self.node._status_msg
        msg.data = values
        self.node.pub_status.publish(msg)

    def emit_diagnostics(self, now: int, level: str, message: str,
                         kv: Dict[str, str]) -> None:
        """Publish the ``/diagnostics`` array."""
        st = DiagnosticStatus(level=_LEVEL[level], name='rw_allocator: allocation',
                              message=message, hardware_id=self.config.config_id)
        st.values = [KeyValue(key=k, value=v) for k, v in kv.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self.node.get_clock().now().to_msg()
        self.node.pub_diag.publish(arr)


def main(args=None) -> int:
    """
    Run the allocator node until SIGINT, SIGTERM or shutdown.

    :param args: command-line arguments for rclpy (``--ros-args ...``)
    :return: exit status (2 for an invalid configuration or command line)
    """
    with spin.Shutdown() as stop:
        try:
            context = spin.init(args)
        except spin.RCLError as exc:               # e.g. a missing or unparsable params file
            print(f'{NODE_NAME}: error: {exc}', file=sys.stderr)
            return 2
        node = None
        try:
            node = AllocatorNode()
            executor = SingleThreadedExecutor()
            executor.add_node(node)
            spin.spin(executor, stop, context)
        except ConfigurationError as exc:
            print(f'{NODE_NAME}: error: {exc}', file=sys.stderr)
            return 2
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            spin.finish(context, [node])
    return 0


if __name__ == '__main__':
    sys.exit(main())
