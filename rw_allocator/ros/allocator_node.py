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
``allocator_node``: the ROS 2 shell around the runtime core (:mod:`rw_allocator.runtime`).

Each callback hands its message and the node's time to the runtime and publishes the records
it returns (the answer first); the parameter hooks call the runtime's ``prepare`` (on-set) and
``apply`` (post-set); nothing else. Run it as
``allocator_node --ros-args --params-file config/six_wheel.yaml``.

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

With ``state_file`` set, every accepted runtime change is kept in that file
(:mod:`rw_allocator.runtime.state_file`) and re-applied at the next start. A jump of the
node's clock (``use_sim_time`` and a restarted simulator, or a stepped system clock) is handed
to the runtime from the clock's jump callback.
"""

from __future__ import annotations

import sys
from typing import Callable, Dict, Iterable, List, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType, SetParametersResult)
from rclpy.clock import JumpHandle, JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import (QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile,
                       QoSReliabilityPolicy)
from rclpy.time import Time
from rw_allocator.config.config import AllocatorConfig, config_from_parameters
from rw_allocator.config.table import PARAMETERS, PARAMETERS_BY_NAME, ParamSpec
from rw_allocator.ros import spin
from rw_allocator.runtime import topics
from rw_allocator.runtime.allocator_runtime import (
    AllocatorRuntime, ArrayOutput, Candidate, DEADLINE_NOTE, DiagnosticOutput,
    jump_threshold_ns, NODE_NAME, Output, ParameterRequest, Rejection)
from rw_allocator.runtime.state_file import StateFileError, StateStore
from rw_allocator.runtime.status import DIAGNOSTIC_NAME
from sensor_msgs.msg import JointState
from std_msgs.msg import (Float64MultiArray, MultiArrayDimension, MultiArrayLayout,
                          UInt8MultiArray)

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
    d = ParameterDescriptor(name=spec.name, type=getattr(ParameterType, spec.ros_type),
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


def typed_parameter(spec: ParamSpec, value) -> Parameter:
    """
    Build a parameter of the table's type from a plain value (an empty list keeps its type).

    :param spec: the table entry
    :param value: the value (a list or tuple for an array)
    :return: the parameter
    """
    ptype = Parameter.Type(getattr(ParameterType, spec.ros_type))
    return Parameter(spec.name, ptype, list(value) if spec.is_array else value)


def _layout(labels: Iterable[str]) -> MultiArrayLayout:
    """Return the labelled one-dimension layout of ``allocation_status``."""
    labels = tuple(labels)
    return MultiArrayLayout(dim=[MultiArrayDimension(
        label=','.join(labels), size=len(labels), stride=len(labels))], data_offset=0)


class AllocatorNode(Node):
    """Reaction-wheel allocator: commanded torque or momentum in, wheel commands out."""

    #: the clock's jump callback (None until registered: a node that failed to start has none)
    _jump_handle: Optional[JumpHandle] = None
    _jump_threshold = 0                            #: its backward threshold [ns]

    def __init__(self, **kwargs):
        """
        Declare the parameters, build the runtime and create the topics.

        :param kwargs: passed to :class:`rclpy.node.Node`
        :raises ConfigurationError: when the parameters do not make a valid configuration
        """
        super().__init__(NODE_NAME, **kwargs)
        refused = []                               # file values rclpy's descriptors refuse
        for spec in PARAMETERS:
            try:
                self._declare(spec)
            except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
                refused.append(f'{spec.name}: {exc}')
                self._declare(spec, ignore_override=True)
        cfg, self._state = self._startup_config(refused)
        self._set_startup_values()
        try:
            #: the node's rules (the same core the offline replay runs); holds the configuration
            self.runtime = AllocatorRuntime(cfg, self._now(), self.get_fully_qualified_name())
        except ValueError as exc:                  # the step refused what the checks passed
            raise ConfigurationError(str(exc)) from None
        self._pending: Optional[Candidate] = None
        self.add_pre_set_parameters_callback(self._pre_set)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        self._create_topics()
        self._control_timer = self.create_timer(  # runs only in momentum mode
            1.0 / cfg.control_rate_hz,
            lambda: self._publish(self.runtime.handle_control_tick(self._now())),
            autostart=False)
        self._diag_timer = self.create_timer(
            1.0 / cfg.diagnostics_rate_hz,
            lambda: self._publish(self.runtime.handle_diagnostics_tick(self._now())))
        self._watch_clock_jumps(cfg)
        self.get_logger().info(
            f'{cfg.n} wheels ({len(cfg.active_indices)} enabled, rank {cfg.active_rank}), '
            f'law {cfg.law}, config {cfg.config_id}')
        for w in cfg.warnings:
            self.get_logger().warn(w)

    def _startup_config(self, refused: List[str]
                        ) -> Tuple[AllocatorConfig, Optional[StateStore]]:
        """
        Validate the declared parameters and the state file's changes over them, as a whole.

        :param refused: reasons rclpy's descriptors refused file values
        :return: the configuration to start with, and the state store (None when off)
        :raises ConfigurationError: the parameters, or the state file, are not valid
        """
        values = {p.name: self.get_parameter(p.name).value for p in PARAMETERS}
        try:
            cfg = config_from_parameters(values)
        except ValueError as exc:
            reasons = str(exc).replace('invalid configuration: ', '', 1)
            raise ConfigurationError('invalid configuration: '
                                     + '; '.join(refused + [reasons])) from None
        if refused:
            raise ConfigurationError('invalid configuration: ' + '; '.join(refused))
        if not cfg.state_file:
            return cfg, None
        try:
            state = StateStore(cfg.state_file)
            cfg = state.restore(values)
        except StateFileError as exc:
            raise ConfigurationError(f'invalid state_file: {exc} (remove the file to start '
                                     f'from the parameters alone)') from None
        if state.existed:
            self.get_logger().warn(f'state_file {state.path}: re-applied the runtime changes '
                                   f'saved before the restart: {state.summary() or "none"}')
        else:
            self.get_logger().info(f'state_file {state.path}: nothing saved yet; runtime '
                                   f'changes will be kept there')
        return cfg, state

    def _set_startup_values(self) -> None:
        """Store file integers as doubles and the state file's values (before the hooks)."""
        saved = self._state.changes if self._state is not None else {}
        updates = []
        for spec in PARAMETERS:
            current = self.get_parameter(spec.name)
            if spec.name in saved:
                updates.append(typed_parameter(spec, saved[spec.name]))
            elif _as_double(current, spec).type_ != current.type_:
                updates.append(_as_double(current, spec))
        failed = [r.reason for r in self.set_parameters(updates) if not r.successful]
        if failed:                                 # validated above: not expected
            raise ConfigurationError('invalid configuration: ' + '; '.join(failed))

    def _create_topics(self) -> None:
        """Create the publishers and subscriptions (QoS of the configuration, read-only)."""
        cfg = self.runtime.config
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
        if cfg.qos_tach_deadline:
            tach_qos.deadline = Duration(seconds=cfg.tach_timeout)
            tach_events = SubscriptionEventCallbacks(
                deadline=self._on_tach_deadline, incompatible_qos=self._on_tach_incompatible,
                use_default_callbacks=False)
        self._pub = {
            topic: self.create_publisher(
                DiagnosticArray if topic == topics.DIAGNOSTICS else Float64MultiArray, topic,
                10 if topic == topics.DIAGNOSTICS else qos, event_callbacks=quiet_pub)
            for topic in (topics.WHEEL_TORQUE_COMMANDS, topics.WHEEL_SPEED_COMMANDS,
                          topics.ALLOCATION_STATUS, topics.DIAGNOSTICS)}
        #: one reused message per array topic (allocation_status keeps its layout)
        self._array_msg = {topic: Float64MultiArray() for topic in (
            topics.WHEEL_TORQUE_COMMANDS, topics.WHEEL_SPEED_COMMANDS, topics.ALLOCATION_STATUS)}
        self._status_labels = ()
        rt = self.runtime

        def sub(msg_type, topic, handler, profile=qos, events=quiet_sub):
            self.create_subscription(msg_type, topic, self._callback(handler), profile,
                                     event_callbacks=events)

        # wheel speeds first: the executor serves ready subscriptions in creation order, so a
        # tach reading and a command that arrive together are taken tach first
        sub(JointState, topics.WHEEL_SPEEDS, rt.handle_joint_state, tach_qos, tach_events)
        sub(Float64MultiArray, topics.WHEEL_SPEEDS_ARRAY, rt.handle_speed_array, tach_qos,
            tach_events)
        sub(Vector3Stamped, topics.TORQUE_FEEDFORWARD, rt.handle_feedforward)
        sub(Vector3Stamped, topics.TORQUE_COMMAND, self._mode_switch(rt.handle_torque))
        sub(Vector3Stamped, topics.MOMENTUM_COMMAND, self._mode_switch(rt.handle_momentum))
        sub(UInt8MultiArray, topics.WHEEL_ENABLED, rt.handle_wheel_enabled)

    def _callback(self, handler: Callable[[int, object], List[Output]]) -> Callable:
        """Return a subscription callback: the runtime's handler at the node's time, published."""
        def callback(msg) -> None:
            self._publish(handler(self._now(), msg))
        return callback

    def _mode_switch(self, handler: Callable[[int, object], List[Output]]) -> Callable:
        """Wrap a command handler: then run the control timer exactly in momentum mode."""
        def switching(now: int, msg) -> List[Output]:
            out = handler(now, msg)
            momentum = self.runtime.momentum_mode
            if momentum and self._control_timer.is_canceled():
                self._control_timer.reset()
            elif not momentum and not self._control_timer.is_canceled():
                self._control_timer.cancel()
            return out
        return switching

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

    def _pre_set(self, params: List[Parameter]) -> List[Parameter]:
        """Normalize: integers given for double parameters become doubles."""
        return [_as_double(p, PARAMETERS_BY_NAME.get(p.name)) for p in params]

    def _on_set(self, params: List[Parameter]) -> SetParametersResult:
        """Validate the candidate as a whole (configuration in force plus the request)."""
        try:
            self._pending = self.runtime.prepare({p.name: p.value for p in params})
        except ValueError as exc:
            self._pending = None
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def _post_set(self, params: List[Parameter]) -> None:
        """Swap the validated configuration in, between two inputs; follow with the timers."""
        candidate, self._pending = self._pending, None
        if candidate is None:
            return
        changed = candidate.config.config_id != self.runtime.config.config_id
        self.runtime.apply(candidate)
        cfg = candidate.config
        self._keep(cfg, params)
        if abs(self._control_timer.timer_period_ns * 1e-9 - 1.0 / cfg.control_rate_hz) > 1e-12:
            self._control_timer.timer_period_ns = int(1e9 / cfg.control_rate_hz)
            if self.runtime.momentum_mode:
                self._control_timer.reset()
        diag_ns = int(1e9 / cfg.diagnostics_rate_hz)
        if self._diag_timer.timer_period_ns != diag_ns:
            self._diag_timer.timer_period_ns = diag_ns
        self._watch_clock_jumps(cfg)
        if changed:
            self.get_logger().info(
                f'configuration {cfg.config_id}: {len(cfg.active_indices)} of {cfg.n} wheels '
                f'enabled, rank {cfg.active_rank}')
            for w in cfg.warnings:
                self.get_logger().warn(w)

    def _keep(self, cfg: AllocatorConfig, params: List[Parameter]) -> None:
        """Write an applied change to the state file (before the service answers)."""
        if self._state is None:
            return
        values = cfg.parameters()
        error = self._state.record({p.name: values[p.name] for p in params
                                    if p.name in values})
        if error is not None:
            self.get_logger().error(f'state_file: {error}: the change is in force but a '
                                    f'restart would lose it')
        self._publish(self.runtime.handle_state_write(self._now(), error))

    # ------------------------------------------------------------------ time
    def _watch_clock_jumps(self, cfg: AllocatorConfig) -> None:
        """(Re-)register the clock's jump callback with the runtime's threshold."""
        threshold = jump_threshold_ns(cfg)
        if self._jump_handle is not None:
            if threshold == self._jump_threshold:
                return
            self._jump_handle.unregister()
        # a step back by more than stamp_tolerance (smaller ones are jitter), and ROS time
        # switched on or off
        self._jump_threshold = threshold
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-threshold - 1),
                          on_clock_change=True),
            post_callback=self._on_clock_jump)

    def _on_clock_jump(self, jump: TimeJump) -> None:
        """Hand a jump of the node's clock to the runtime (counted there once)."""
        self.get_logger().warn(f'clock jumped by {jump.delta.nanoseconds * 1e-9:.3f} s '
                               f'({jump.clock_change.name}): stamps and wheel speeds reset')
        self._publish(self.runtime.handle_clock_jump(self._now()))

    def destroy_node(self) -> None:
        """Unregister the clock's jump callback, then destroy the node."""
        if self._jump_handle is not None:
            self._jump_handle.unregister()
        super().destroy_node()

    # ------------------------------------------------------------------ outputs
    def _now(self) -> int:
        return self.get_clock().now().nanoseconds

    def _publish(self, outputs: List[Output]) -> None:
        """Turn the runtime's records into messages, in order (the answer comes first)."""
        for out in outputs:
            if isinstance(out, ArrayOutput):
                msg = self._array_msg[out.topic]
                if out.labels and out.labels is not self._status_labels:
                    self._status_labels = out.labels
                    msg.layout = _layout(out.labels)
                msg.data = out.values.tolist()
                self._pub[out.topic].publish(msg)
            elif isinstance(out, DiagnosticOutput):
                self._pub[out.topic].publish(self._diagnostic_array(out))
            elif isinstance(out, Rejection):
                self.get_logger().error(f'rejected {out.kind}: {out.text}',
                                        throttle_duration_sec=1.0)
            elif isinstance(out, ParameterRequest):
                self._route(out)

    def _route(self, request: ParameterRequest) -> None:
        """Set a requested parameter change through the parameter server (its hooks apply)."""
        results = self.set_parameters(
            [Parameter(name, value=value) for name, value in request.changes.items()])
        for r in results:
            if not r.successful:
                self._publish(self.runtime.reject(request.t_ns, request.fault, r.reason))
                return

    @staticmethod
    def _diagnostic_array(out: DiagnosticOutput) -> DiagnosticArray:
        st = DiagnosticStatus(level=_LEVEL[out.level], name=DIAGNOSTIC_NAME,
                              message=out.message, hardware_id=out.hardware_id)
        st.values = [KeyValue(key=k, value=v) for k, v in out.key_values.items()]
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = Time(nanoseconds=out.t_ns).to_msg()
        return arr

    # ------------------------------------------------------------------ QoS events
    def _on_tach_incompatible(self, info) -> None:
        self.get_logger().error(
            'a wheel-speed publisher has incompatible QoS (with qos.tach_deadline, it must '
            'offer a deadline no longer than tach_timeout): its messages are not received',
            throttle_duration_sec=5.0)

    def _on_tach_deadline(self, info) -> None:
        self.get_logger().warn(DEADLINE_NOTE, throttle_duration_sec=1.0)
        self._publish(self.runtime.handle_tach_deadline(self._now()))

    @property
    def faults(self) -> Dict[str, int]:
        """Return the rejected-input counters by kind."""
        return self.runtime.faults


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
