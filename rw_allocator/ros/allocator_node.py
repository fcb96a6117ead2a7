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

A managed (lifecycle) node. Each callback hands its message and the node's time to the runtime
and publishes the records it returns, in order: the answer (``wheel_torque_commands``, then
``wheel_commands``) first; the step's report is built only after it went out (the runtime's
:class:`~rw_allocator.runtime.outputs.Outputs`). The control timer runs as the runtime's
:class:`~rw_allocator.runtime.outputs.TimerOutput` records say.

Two executables, one class (:class:`AllocatorNode`):

- ``allocator_node`` configures and activates itself at start-up; an invalid configuration
  (no wheel geometry given at all included) prints one line and exits 2.
- ``allocator_lifecycle_node`` starts unconfigured and waits for ``configure`` (a GNC stack's
  lifecycle manager brings components up in order).

Lifecycle: the parameters are declared at construction (``param set`` works while
unconfigured, each value checked on its own); ``configure`` validates them as a whole with the
state file, builds the runtime and creates the topics (a failure leaves the node unconfigured,
the reason in the log); ``activate`` publishes ``~/config`` and ``~/envelope_markers`` and
answers inputs; ``deactivate`` publishes one zero-torque command and then nothing (inputs are
dropped) until ``activate``; ``cleanup`` drops the runtime and the topics; ``shutdown`` from
an active node deactivates it first.

The node is made of :mod:`~rw_allocator.ros.parameters` (the parameter bridge: descriptors,
normalization, typed values, QoS advice), :mod:`~rw_allocator.ros.publishers` (every output
and the records turned into messages) and this module (lifecycle, subscriptions, timers, the
parameter hooks and the state file). A parameter request is validated and its tables built in
a preparer process (:mod:`~rw_allocator.runtime.prepare_worker`, awaited by a worker thread
of :mod:`~rw_allocator.ros.deferred_parameters`) while the executor goes on answering
commands with the configuration in force; it is then swapped in between two inputs, written
to the state file off the command path, and only then answered: a command sent after a
successful reply is answered with the new configuration.

With ``state_file`` set, every accepted runtime change is kept in that file
(:mod:`rw_allocator.runtime.state_file`) and re-applied at the next configure. A jump of the
node's clock is handed to the runtime from the clock's jump callback. A wheel the health
monitor disables (``health.mode`` disable) is a :class:`ParameterRequest` like
``wheel_enabled``: set through the parameter server the way of a request (so prepared off
the command path, validated, applied and kept in the state file as any change), its reason
logged once.
"""

from __future__ import annotations

import math
import os
import sys
import time
from typing import Any, Callable, Dict, List, NamedTuple, Optional, Tuple
import warnings

from geometry_msgs.msg import Vector3Stamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import JumpHandle, JumpThreshold, TimeJump
from rclpy.duration import Duration
from rclpy.event_handler import SubscriptionEventCallbacks, UnsupportedEventTypeError
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSPolicyKind, QoSProfile, \
    QoSReliabilityPolicy
from rclpy.time import Time
from rw_allocator.config.config import (AllocatorConfig, config_from_parameters,
                                        geometry_given, GEOMETRY_PARAMETERS, lock_reasons,
                                        NO_GEOMETRY)
from rw_allocator.config.table import PARAMETERS, PARAMETERS_BY_NAME, ParamSpec
from rw_allocator.ros import spin
from rw_allocator.ros.deferred_parameters import DeferredParameters, SUPERSEDED
from rw_allocator.ros.markers import EnvelopeMarkers
from rw_allocator.ros.parameters import (as_double, ConfigurationError, descriptor,
                                         qos_advice, reliability, typed_parameter)
from rw_allocator.ros.publishers import Publishers
from rw_allocator.runtime import topics
from rw_allocator.runtime.allocator_runtime import (
    AllocatorRuntime, Candidate, CommandOutput, ConfigOutput, DEADLINE_NOTE,
    DiagnosticOutput, jump_threshold_ns, NODE_NAME, Output, ParameterRequest, Rejection,
    StatusOutput, TimerOutput)
from rw_allocator.runtime.prepare_worker import NotReady, PrepareWorker
from rw_allocator.runtime.state_file import StateFileError, StateLock, StateStore
from rw_allocator.runtime.status import diagnostic_name
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String, UInt8MultiArray
from std_srvs.srv import Trigger

__all__ = ['AllocatorNode', 'ConfigurationError', 'descriptor', 'LIFECYCLE_EXECUTABLE',
           'lifecycle_main', 'main', 'qos_advice', 'typed_parameter']

#: Name of the executable that waits for ``configure``.
LIFECYCLE_EXECUTABLE = 'allocator_lifecycle_node'

#: Shortest time between two log lines of one rejection kind [s] (each kind on its own).
REJECTION_LOG_PERIOD_S = 1.0

#: Shortest time between two incompatible-QoS lines of one topic and policy [s].
QOS_LOG_PERIOD_S = 5.0

#: Longest wait at a stop for the zero-torque command to be acknowledged [s] (both topics).
ZERO_COMMAND_ACK_TIMEOUT_S = 0.5

#: Shortest time between two ``~/envelope_markers`` of the diagnostics timer [s] (10 Hz).
MARKERS_MIN_PERIOD_S = 0.1


class _Change(NamedTuple):
    """A parameter change validated and built off the command path, ready to swap in."""

    base: AllocatorConfig              #: the configuration in force it was merged into
    changes: Dict[str, Any]            #: {table parameter: value} of the request
    candidate: Optional[Candidate]     #: its tables, None when the change is refused
    reason: str = ''                   #: why it is refused ('' when it is not)
    markers: Optional[EnvelopeMarkers] = None   #: new markers (other wheels or frame)


class AllocatorNode(LifecycleNode):
    """Reaction-wheel allocator: commanded torque or momentum in, wheel commands out."""

    def __init__(self, autostart: bool = False, **kwargs):
        """
        Declare the parameters (the node starts unconfigured).

        :param autostart: the plain ``allocator_node``: configure and activate come from
            :func:`main`, and a configure failure is printed there (not logged)
        :param kwargs: passed to :class:`rclpy.lifecycle.LifecycleNode`
        """
        super().__init__(NODE_NAME, **kwargs)
        self._autostart = autostart
        #: file values rclpy's descriptors refused, by name (until set again)
        self._refused: Dict[str, str] = {}
        for spec in PARAMETERS:
            try:
                self._declare(spec)
            except (InvalidParameterTypeException, InvalidParameterValueException) as exc:
                self._refused[spec.name] = f'{spec.name}: {exc}'
                self._declare(spec, ignore_override=True)
        #: the parameters given from outside (params file, command line, set while
        #: unconfigured, state file): the geometry must be among them
        self._given = set(self._parameter_overrides)
        #: names of the table parameters set while unconfigured (since the last configure):
        #: they win over the state file's saved values, and are saved with them
        self._set_unconfigured: set = set()
        #: why the last configure failed (one line), None when it did not
        self.configure_error: Optional[str] = None
        #: the node's rules (the same core the offline replay runs); configure to cleanup
        self.runtime: Optional[AllocatorRuntime] = None
        self._state: Optional[StateStore] = None
        #: the state file's lock, held from configure to cleanup
        self._state_lock: Optional[StateLock] = None
        #: the configuration the node was configured with: what ``lock`` compares against
        self._reference: Optional[AllocatorConfig] = None
        #: what the on-set hook validated and built, for the post-set hook to swap in
        self._pending: Optional[_Change] = None
        #: the change the post-set hook swapped in, for the state file (written off the
        #: command path before the request is answered)
        self._unkept: Optional[Tuple[AllocatorConfig, List[Parameter]]] = None
        #: whether the RMW reports the subscriptions' message_lost events
        self.message_lost_reported = True
        self._active = False
        self._out: Optional[Publishers] = None
        #: subscriptions, timers and the service, each with the node method that destroys it
        self._entities: List[Tuple[Callable[[Any], Any], Any]] = []
        self._markers_sent = -math.inf            # time.monotonic() of the last markers [s]
        self._markers: Optional[EnvelopeMarkers] = None
        self._markers_key: Optional[Tuple[str, str]] = None
        self._jump_handle: Optional[JumpHandle] = None
        self._jump_threshold = 0
        self._logged: Dict[Any, float] = {}     # time.monotonic() of a log line, by key
        self._emit: Dict[type, Callable[[Any], None]] = {
            CommandOutput: self._emit_command, StatusOutput: self._emit_status,
            DiagnosticOutput: self._emit_diagnostics, ConfigOutput: self._emit_config,
            Rejection: self._log_rejection, ParameterRequest: self._route,
            TimerOutput: self._emit_timer}
        self.add_pre_set_parameters_callback(self._pre_set)
        self.add_on_set_parameters_callback(self._on_set)
        self.add_post_set_parameters_callback(self._post_set)
        #: the child process that builds a requested change (configure to cleanup)
        self._preparer: Optional[PrepareWorker] = None
        #: what a request's swap leaves for before its reply: log lines (level, text), the
        #: time of the markers of a new configuration
        self._notes: List[Tuple[str, str]] = []
        self._markers_due: Optional[int] = None
        #: the set-parameter services: each change prepared off the command path (the
        #: preparer process), swapped in between two inputs, answered once in force
        self._params = DeferredParameters(
            self, lambda params: self._prepare_change(params, remote=True), self._keep_later)

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        """
        Validate the parameters and the state file as a whole, build the runtime and topics.

        :param state: the state the transition starts from
        :return: SUCCESS, or FAILURE (the node stays unconfigured; :attr:`configure_error`)
        """
        try:
            cfg, self._state = self._startup_config()
            self._set_startup_values()
            if not geometry_given(self._given):
                raise ConfigurationError(NO_GEOMETRY)
            self.runtime = AllocatorRuntime(cfg, self._now(), self.get_fully_qualified_name())
        except Exception as exc:                       # noqa: B902 - every refusal says why
            self._release_state()
            why = str(exc) if isinstance(exc, (ConfigurationError, ValueError)) else (
                f'{type(exc).__name__}: {exc}')         # ValueError: the step refused
            self.configure_error = why.splitlines()[0] if why else type(exc).__name__
            if not self._autostart:
                self.get_logger().error(f'configure failed: {self.configure_error}')
            return TransitionCallbackReturn.FAILURE
        self.configure_error = None
        self._reference = cfg
        self._preparer = PrepareWorker(self.get_fully_qualified_name())
        self._out = Publishers(self, cfg)
        self._create_inputs(cfg)
        self._watch_clock_jumps(cfg)
        self._markers_for(cfg)
        self._diag_timer.reset()                   # inactive: the "inactive" status
        self.get_logger().info(
            f'{cfg.n} wheels ({len(cfg.active_indices)} enabled, rank {cfg.active_rank}), '
            f'law {cfg.law}, config {cfg.config_id}')
        for w in cfg.warnings:
            self.get_logger().warn(w)
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """
        Answer inputs from now on; publish ``~/config`` and the markers.

        A momentum command from before a deactivation is not resumed: the control timer
        starts with the next ``momentum_command``.

        :param state: the state the transition starts from
        :return: SUCCESS
        """
        self._active = True
        self._diag_timer.reset()
        self._publish(self.runtime.announce(self._now()))
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        """
        Publish one zero-torque command, then no command until the next activation.

        The diagnostics timer keeps running: an OK "inactive" status at the diagnostics rate,
        so that a monitor does not take a node that is inactive on purpose for a dead one.

        :param state: the state the transition starts from
        :return: SUCCESS
        """
        # the runtime settles a pending step, ends momentum mode and gives the zero command
        self._publish(self.runtime.deactivate(self._now()))
        self._active = False
        self._control_timer.cancel()
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        """
        Drop the runtime and every topic, timer and service: back to unconfigured.

        :param state: the state the transition starts from
        :return: SUCCESS
        """
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        """
        Shut down from any state (an active node sends its zero-torque command first).

        :param state: the state the transition starts from
        :return: SUCCESS
        """
        if self._active:
            self.on_deactivate(state)
        self._teardown()
        return TransitionCallbackReturn.SUCCESS

    def _teardown(self) -> None:
        """
        Destroy what configure made, through the node's destroy_* (idempotent).

        The last command first gets a bounded chance (:data:`ZERO_COMMAND_ACK_TIMEOUT_S`) to
        be acknowledged: a writer destroyed at once may drop it.
        """
        self._active = False
        self._pending = self._unkept = self._markers_due = None
        self._notes = []
        if self._preparer is not None:
            self._preparer.close()
            self._preparer = None
        for destroy, entity in self._entities:
            destroy(entity)
        self._entities = []
        if self._out is not None:
            self._out.wait_for_command_acks(ZERO_COMMAND_ACK_TIMEOUT_S)
            self._out.destroy(self)
            self._out = None
        if self._jump_handle is not None:
            self._jump_handle.unregister()
            self._jump_handle = None
        self._release_state()
        self.runtime = self._markers = self._reference = None
        self._markers_key = None

    def _release_state(self) -> None:
        """Let go of the state file and its lock (another node may then take it)."""
        lock, self._state_lock, self._state = self._state_lock, None, None
        if lock is not None:
            lock.release()

    def _startup_config(self) -> Tuple[AllocatorConfig, Optional[StateStore]]:
        """
        Validate the declared parameters and the state file's changes over them, as a whole.

        :return: the configuration to start with, and the state store (None when off)
        :raises ConfigurationError: the parameters, or the state file, are not valid
        """
        refused = list(self._refused.values())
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
        node = self.get_fully_qualified_name()
        try:
            self._state_lock = StateLock(cfg.state_file, node)
        except StateFileError as exc:              # another node keeps it: not to remove
            raise ConfigurationError(f'cannot take state_file: {exc}') from None
        try:
            state = StateStore(cfg.state_file, node)
            saved = state.summary()
            state.restore(values)                  # the saved changes alone must validate
        except StateFileError as exc:
            raise ConfigurationError(f'invalid state_file: {exc} (remove the file to start '
                                     f'from the parameters alone)') from None
        # a value set while unconfigured is newer than the saved one: it wins, and is saved
        cfg = config_from_parameters(
            {**values, **state.changes, **{n: values[n] for n in self._set_unconfigured}})
        validated = cfg.parameters()
        fresh = {n: validated[n] for n in sorted(self._set_unconfigured) if n in validated}
        log = self.get_logger()
        if state.existed:
            log.warn(f'state_file {state.path}: re-applied the saved runtime changes: '
                     f'{saved or "none"}')
        else:
            log.info(f'state_file {state.path}: nothing saved yet; runtime changes will be '
                     f'kept there')
        if fresh:
            error = state.record(fresh)
            log.info(f'state_file {state.path}: the values set while unconfigured replace the '
                     f'saved ones: {", ".join(fresh)}'
                     + ('' if error is None else f' (not saved: {error})'))
        return cfg, state

    def _set_startup_values(self) -> None:
        """Store file integers as doubles and the state file's values (runtime not built)."""
        saved = self._state.changes if self._state is not None else {}
        updates = []
        for spec in PARAMETERS:
            current = self.get_parameter(spec.name)
            if spec.name in saved:
                updates.append(typed_parameter(spec, saved[spec.name]))
            elif as_double(current, spec).type_ != current.type_:
                updates.append(as_double(current, spec))
        failed = [r.reason for r in self.set_parameters(updates) if not r.successful]
        if failed:                                 # validated above: not expected
            raise ConfigurationError('invalid configuration: ' + '; '.join(failed))
        self._set_unconfigured.clear()            # in the configuration (and state file) now

    # ------------------------------------------------------------------ inputs
    def _create_inputs(self, cfg: AllocatorConfig) -> None:
        """Create the subscriptions, timers and ``~/reset_counters`` (QoS read-only)."""
        qos = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=cfg.qos_depth,
                         reliability=reliability(cfg.qos_reliability),
                         durability=QoSDurabilityPolicy.VOLATILE)
        tach_qos = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=cfg.qos_depth,
                              reliability=reliability(cfg.qos_tach_reliability),
                              durability=QoSDurabilityPolicy.VOLATILE)
        enabled_qos = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=cfg.qos_depth,
                                 reliability=QoSReliabilityPolicy.RELIABLE,
                                 durability=QoSDurabilityPolicy.VOLATILE)
        tach_deadline = None
        if cfg.qos_tach_deadline:
            tach_qos.deadline = Duration(seconds=cfg.tach_timeout)
            tach_deadline = self._on_tach_deadline
        rt = self.runtime

        def sub(msg_type, topic, callback, profile=qos, deadline=None):
            # only the events the node acts on: each handler is one more waitable
            lost = self._on_message_lost(topic) if self.message_lost_reported else None
            events = SubscriptionEventCallbacks(
                deadline=deadline, incompatible_qos=self._incompatible_qos(topic),
                message_lost=lost, use_default_callbacks=False)
            try:
                created = self.create_subscription(msg_type, topic, callback, profile,
                                                   event_callbacks=events)
            except UnsupportedEventTypeError:     # an RMW without message_lost events
                self.message_lost_reported = False
                events.message_lost = None
                created = self.create_subscription(msg_type, topic, callback, profile,
                                                   event_callbacks=events)
            self._entities.append((self.destroy_subscription, created))

        # created in topics.SUBSCRIPTION_ORDER (the replay's order of simultaneous inputs)
        inputs = {
            topics.WHEEL_SPEEDS: (JointState, self._callback(rt.handle_joint_state), tach_qos,
                                  tach_deadline),
            topics.WHEEL_SPEEDS_ARRAY: (Float64MultiArray, self._callback(rt.handle_speed_array),
                                        tach_qos, tach_deadline),
            topics.WHEEL_SPEED_TARGETS: (JointState, self._callback(rt.handle_speed_targets),
                                         qos, None),
            topics.TORQUE_FEEDFORWARD: (Vector3Stamped, self._callback(rt.handle_feedforward),
                                        qos, None),
            topics.TORQUE_COMMAND: (Vector3Stamped, self._on_command(rt.handle_torque), qos,
                                    None),
            topics.MOMENTUM_COMMAND: (Vector3Stamped, self._on_command(rt.handle_momentum),
                                      qos, None),
            topics.WHEEL_ENABLED: (UInt8MultiArray, self._on_wheel_enabled, enabled_qos, None)}
        for topic in topics.SUBSCRIPTION_ORDER:
            if topic == topics.WHEEL_ENABLED and not cfg.wheel_enabled_topic:
                continue                           # wheel_enabled_topic false: no such input
            msg_type, callback, profile, deadline = inputs[topic]
            sub(msg_type, topic, callback, profile, deadline)
        self._control_timer = self.create_timer(  # runs only in momentum mode
            1.0 / cfg.control_rate_hz, self._on_control_tick, autostart=False)
        self._diag_timer = self.create_timer(
            1.0 / cfg.diagnostics_rate_hz, self._on_diagnostics_tick, autostart=False)
        self._entities += [
            (self.destroy_timer, self._control_timer), (self.destroy_timer, self._diag_timer)]
        if cfg.reset_counters_service:
            self._entities.append((self.destroy_service, self.create_service(
                Trigger, '~/' + topics.RESET_COUNTERS, self._on_reset_counters)))

    def _callback(self, handler: Callable[[int, Any], List[Output]]) -> Callable:
        """Return a subscription callback: the runtime's handler at the node's time, published."""
        def callback(msg) -> None:
            if self._active:
                self._publish(handler(self._now(), msg))
        return callback

    def _on_command(self, handler: Callable[[int, Any], List[Output]]) -> Callable:
        """Return a command callback: answered while active, counted as dropped otherwise."""
        def callback(msg) -> None:
            if self._active:
                self._publish(handler(self._now(), msg))
            elif self.runtime is not None:
                self.runtime.handle_dropped(self._now())
        return callback

    def _on_wheel_enabled(self, msg: UInt8MultiArray) -> None:
        """
        Take the wheels' health whenever configured: it is state, not a command.

        A wheel that fails while the node is inactive stays disabled at the next activation.
        """
        if self.runtime is not None:               # an event queued before a cleanup
            self._publish(self.runtime.handle_wheel_enabled(self._now(), msg))

    def _on_control_tick(self) -> None:
        rt = self.runtime
        if rt is None:                             # a tick queued before a cleanup
            return
        self._publish(rt.handle_control_tick(self._now()))

    def _on_diagnostics_tick(self) -> None:
        """
        Publish the period's status (inactive: an OK "inactive" one) and maybe the markers.

        The markers go out here only while something subscribes and at most every
        :data:`MARKERS_MIN_PERIOD_S` (a large array costs milliseconds to serialize); each
        configuration change publishes them anyway (transient local: a late subscriber gets
        the kept one).
        """
        out = self._out
        if out is None:                            # a tick queued before a cleanup
            return
        now = self._now()
        out.refresh()
        if not self._active:
            self._emit_inactive(now)
            return
        self._publish(self.runtime.handle_diagnostics_tick(now))
        if out.markers_on and time.monotonic() - self._markers_sent >= MARKERS_MIN_PERIOD_S:
            self._publish_markers(now)

    def _emit_inactive(self, now_ns: int) -> None:
        """Publish the status of an inactive node: OK, named as when active."""
        cfg = self.runtime.config
        self._out.publish_diagnostic(
            now_ns, 'OK', diagnostic_name(self.get_fully_qualified_name()),
            'inactive: commands are not answered until activate', cfg.wheel_assembly,
            {'config_id': cfg.config_id, 'lifecycle_state': 'inactive'})

    def _on_reset_counters(self, request: Trigger.Request,
                           response: Trigger.Response) -> Trigger.Response:
        """Zero the diagnostics counters; the response message gives the counts before."""
        before, out = self.runtime.reset_counters(self._now())
        self._publish(out)
        response.success = True
        response.message = ', '.join(f'{name}: {count}' for name, count in before.items())
        return response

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
        return [as_double(p, PARAMETERS_BY_NAME.get(p.name)) for p in params]

    def _on_set(self, params: List[Parameter]) -> SetParametersResult:
        """
        Validate a change: each value on its own while unconfigured, else as a whole.

        Unconfigured, there is no configuration in force to merge into: ``configure``
        validates the whole. Configured, the candidate (configuration in force plus the
        request) was validated and its tables built on the parameter worker
        (:meth:`_prepare_change`) while commands went on; a change the node sets itself is
        built here. ``_post_set`` swaps it in.
        """
        if self.runtime is None:
            reasons = [r for p in params if p.name in PARAMETERS_BY_NAME
                       for r in PARAMETERS_BY_NAME[p.name].check(p.value)[1]]
            return SetParametersResult(successful=not reasons, reason='; '.join(reasons))
        # the runtime owns the table's parameters; rclpy's own (use_sim_time) pass through
        changes = {p.name: p.value for p in params if p.name in PARAMETERS_BY_NAME}
        self._pending = None
        if not changes:
            return SetParametersResult(successful=True)
        change = self._params.prepared
        if not (isinstance(change, _Change) and change.base is self.runtime.config
                and change.changes == changes):
            change = self._prepare_change(params)
        if change.candidate is None:
            return SetParametersResult(successful=False, reason=change.reason)
        refused = lock_reasons(self._reference, self.runtime.config, change.candidate.config,
                               self.runtime.failed_wheels)
        if refused:
            return SetParametersResult(successful=False, reason='; '.join(refused))
        self._pending = change
        return SetParametersResult(successful=True)

    def _post_set(self, params: List[Parameter]) -> None:
        """Swap the validated configuration in, between two inputs; follow with the timers."""
        if self.runtime is None:                   # unconfigured: remember what was given
            for p in params:
                self._refused.pop(p.name, None)
            self._given.update(p.name for p in params if p.name in GEOMETRY_PARAMETERS)
            self._set_unconfigured.update(p.name for p in params if p.name in PARAMETERS_BY_NAME)
            return
        change, self._pending = self._pending, None
        if change is None:
            return
        self._swap(change)
        if self._params.prepared is None:          # set by the node itself: kept at once
            self._keep(change.candidate.config, params)
        else:                                      # a request: kept before it is answered
            self._unkept = (change.candidate.config, params)

    # ------------------------------------------------------------------ the swap
    def _prepare_change(self, params: List[Parameter], remote: bool = False
                        ) -> Optional[_Change]:
        """
        Validate a change against the configuration in force and build what it needs.

        Runs on the parameter worker for a request (commands are answered meanwhile), in the
        on-set hook for a change the node sets itself.

        :param params: the parameters of the request
        :param remote: build it in the preparer process (the calling thread waits on its
            pipe, then builds the markers from its envelopes), in this thread when False or
            when the process is gone
        :return: the change (refused or built), None while unconfigured or when no table
            parameter is set
        """
        rt = self.runtime
        if rt is None:
            return None
        params = self._pre_set(params)
        changes = {p.name: p.value for p in params if p.name in PARAMETERS_BY_NAME}
        if not changes:
            return None
        base = rt.config
        preparer = self._preparer if remote else None
        if preparer is not None:
            try:
                built = preparer.prepare(base.parameters(), changes, self._markers_key)
            except NotReady:
                built = None                       # still starting: this one is built here
            except RuntimeError as exc:
                # this change is built here; the next one goes to a new preparer
                self.get_logger().error(f'{exc}: this change is prepared in the node')
                preparer.close()
                self._preparer = PrepareWorker(self.get_fully_qualified_name())
                built = None
            if built is not None:
                if built.candidate is None:
                    return _Change(base, changes, None, built.reason)
                config = built.candidate.config
                markers = (None if built.envelopes is None else
                           EnvelopeMarkers(config, config.frame_id, built.envelopes))
                return _Change(base, changes, built.candidate, '', markers)
        try:
            config = rt.validate(changes, base)
        except ValueError as exc:
            return _Change(base, changes, None, str(exc))
        candidate = Candidate.of(config, self.get_fully_qualified_name())
        key = (config.config_id, config.frame_id)
        markers = EnvelopeMarkers(config, config.frame_id) if key != self._markers_key else None
        return _Change(base, changes, candidate, '', markers)

    def _swap(self, change: _Change) -> None:
        """Apply one built change: a new snapshot between two inputs, then timers and logs."""
        rt = self.runtime
        candidate = change.candidate
        changed = candidate.config.config_id != rt.config.config_id
        if change.markers is not None:
            cfg = candidate.config
            self._markers, self._markers_key = change.markers, (cfg.config_id, cfg.frame_id)
        outputs = rt.apply(candidate, now_ns=self._now())
        cfg = candidate.config
        diag_ns = int(1e9 / cfg.diagnostics_rate_hz)
        if self._diag_timer.timer_period_ns != diag_ns:
            self._diag_timer.timer_period_ns = diag_ns
        self._watch_clock_jumps(cfg)
        self._publish(outputs)
        if changed:
            # a request's lines are logged off the command path (rclpy's logger looks up
            # its caller: about a millisecond a line)
            notes = [('info', f'configuration {cfg.config_id}: {len(cfg.active_indices)} of '
                              f'{cfg.n} wheels enabled, rank {cfg.active_rank}')]
            notes += [('warn', w) for w in cfg.warnings]
            if self._params.prepared is None:
                self._log(notes)
            else:
                self._notes += notes

    def _log(self, notes: List[Tuple[str, str]]) -> None:
        logger = self.get_logger()
        for level, text in notes:
            getattr(logger, level)(text)

    def _keep_later(self) -> Optional[Callable[[], Optional[Callable[[], None]]]]:
        """
        Return what follows the swap of a request, before its reply, for the worker.

        The worker writes the state file and logs the swap's lines; then, back in the
        executor's thread, the markers of a new configuration go out (a large message: its
        conversion holds the interpreter lock) and the write is reported.
        """
        unkept, self._unkept = self._unkept, None
        notes, self._notes = self._notes, []
        markers_due, self._markers_due = self._markers_due, None
        state = self._state if unkept is not None else None
        if state is None and not notes and markers_due is None:
            return None
        saved = {}
        if state is not None:
            cfg, params = unkept
            values = cfg.parameters()
            saved = {p.name: values[p.name] for p in params if p.name in values}

        def then(error: Optional[str]) -> None:         # the executor
            if markers_due is not None and self._active and self._markers is not None:
                self._publish_markers(markers_due)
            if state is not None:
                self._kept(error)

        def later() -> Callable[[], None]:              # the worker: file I/O, log lines
            error = state.record(saved) if state is not None else None
            self._log(notes)
            return lambda: then(error)
        return later

    def _keep(self, cfg: AllocatorConfig, params: List[Parameter]) -> None:
        """Write an applied change to the state file (a change the node set itself)."""
        if self._state is None:
            return
        values = cfg.parameters()
        self._kept(self._state.record({p.name: values[p.name] for p in params
                                       if p.name in values}))

    def _kept(self, error: Optional[str]) -> None:
        """Log and report the state-file write of a change (``error``: why it failed)."""
        if self.runtime is None:
            return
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
        if self.runtime is None:
            return
        self.get_logger().warn(f'clock jumped by {jump.delta.nanoseconds * 1e-9:.3f} s '
                               f'({jump.clock_change.name}): stamps and wheel speeds reset')
        self._publish(self.runtime.handle_clock_jump(self._now()))

    def destroy_node(self) -> None:
        """
        Stop and destroy the node: an active one goes through ``shutdown`` first.

        So SIGINT or SIGTERM of an active node sends its one zero-torque command (and gives
        it a bounded chance to be acknowledged) as the ``shutdown`` transition does.
        """
        if self._active and self.context.ok():
            self.trigger_shutdown()
        self._teardown()
        self._params.close()
        super().destroy_node()

    def _now(self) -> int:
        return self.get_clock().now().nanoseconds

    # ------------------------------------------------------------------ outputs
    def _publish(self, outputs: List[Output]) -> None:
        """Turn the runtime's records into messages, in order (the answer comes first)."""
        emit = self._emit
        for out in outputs:
            emit[type(out)](out)

    def _emit_timer(self, out: TimerOutput) -> None:
        """Run the control timer exactly in momentum mode, at the configured period."""
        timer = self._control_timer
        if timer.timer_period_ns != out.period_ns:
            timer.timer_period_ns = out.period_ns
        if out.running and self._active:
            timer.reset()
        elif not timer.is_canceled():
            timer.cancel()

    def _emit_command(self, out: CommandOutput) -> None:
        self._out.publish_command(out)

    def _emit_status(self, out: StatusOutput) -> None:
        self._out.publish_status(out)

    def _emit_diagnostics(self, out: DiagnosticOutput) -> None:
        self._out.publish_diagnostic(out.t_ns, out.level, out.name, out.message,
                                     out.hardware_id, out.key_values)

    def _emit_config(self, out: ConfigOutput) -> None:
        """``~/config`` and the markers of a new configuration (kept for a late subscriber)."""
        cfg = out.config
        self._out.frame_id(cfg.frame_id)
        self._markers_for(cfg)
        if self._active:
            self._out.config.publish(String(data=out.yaml))
            if self._params.prepared is None:
                self._publish_markers(out.t_ns)
            else:                                  # a request: before its reply
                self._markers_due = out.t_ns

    def _markers_for(self, cfg: AllocatorConfig) -> None:
        """Build the envelope markers again when the wheels or the frame changed."""
        key = (cfg.config_id, cfg.frame_id)
        if key != self._markers_key:
            self._markers = EnvelopeMarkers(cfg, cfg.frame_id)
            self._markers_key = key

    def _publish_markers(self, now_ns: int) -> None:
        self._markers_sent = time.monotonic()
        # the runtime's last report: of this configuration only, and of every step whatever
        # status_rate_hz lets out
        stamp = Time(nanoseconds=now_ns).to_msg()
        self._out.markers.publish(self._markers.update(stamp, self.runtime.snapshot.report))

    def _due(self, key: Any, period_s: float) -> bool:
        """Tell whether a log line of ``key`` may go out now (one per ``period_s`` [s] each)."""
        t = time.monotonic()
        if t - self._logged.get(key, -math.inf) < period_s:
            return False
        self._logged[key] = t
        return True

    def _log_rejection(self, out: Rejection) -> None:
        """Log a rejected input: at most one line per kind and REJECTION_LOG_PERIOD_S."""
        if self._due(out.kind, REJECTION_LOG_PERIOD_S):
            self.get_logger().error(f'rejected {out.kind}: {out.text}')

    def _route(self, request: ParameterRequest) -> None:
        """
        Set a requested parameter change through the parameter server (its hooks apply).

        It goes the way of a set-parameter request: prepared off the command path, in order
        with the requests, and refused into the runtime's counters. A change the runtime
        asks for on its own (the health monitor disabling a wheel) is logged once, with its
        reason, before it is set.
        """
        if request.reason:
            self.get_logger().warn(request.reason)

        def done(result: SetParametersResult) -> None:
            if result.reason == SUPERSEDED:        # a later wheel_enabled came in its place
                return
            if not result.successful and self.runtime is not None:
                self._publish(self.runtime.reject(request.t_ns, request.fault, result.reason))
        self._params.submit(
            [Parameter(name, value=value) for name, value in request.changes.items()], done,
            None if request.reason else topics.WHEEL_ENABLED)

    # ------------------------------------------------------------------ QoS events
    def _incompatible_qos(self, topic: str) -> Callable[[Any], None]:
        """
        Return the incompatible-QoS callback of one subscription: it names the policy.

        Each topic and policy is logged on its own (at most once per QOS_LOG_PERIOD_S), so a
        mismatch on one topic never hides one on another.
        """
        def callback(info) -> None:
            policy = QoSPolicyKind(info.last_policy_kind)
            if self._due((topic, policy), QOS_LOG_PERIOD_S):
                self.get_logger().error(
                    f'a {topic} publisher has incompatible QoS ({policy.name} policy: '
                    f'{qos_advice(topic, policy)}): its messages are not received')
        return callback

    def _on_message_lost(self, topic: str) -> Callable[[Any], None]:
        """Return the message_lost callback of one subscription: counted, logged (throttled)."""
        def callback(info) -> None:
            count = int(info.total_count_change)
            if self.runtime is None or count <= 0:
                return
            if self._due(('lost', topic), REJECTION_LOG_PERIOD_S):
                self.get_logger().error(f'{topic}: {count} message(s) lost before the node took '
                                        f'them ({info.total_count} in all): raise qos.depth')
            self._publish(self.runtime.handle_lost(self._now(), count))
        return callback

    def _on_tach_deadline(self, info) -> None:
        self.get_logger().warn(DEADLINE_NOTE, throttle_duration_sec=1.0)
        if self._active:
            self._publish(self.runtime.handle_tach_deadline(self._now()))


def _middleware_error(exc: Exception) -> str:
    """
    Say in one line why rcl or the middleware refused to start (security named first).

    With ``ROS_SECURITY_ENABLE=true`` the node runs secured or not at all: a keystore,
    enclave or middleware without security is a refusal, never an unsecured start.
    """
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    text = ' '.join(lines) or type(exc).__name__
    if os.environ.get('ROS_SECURITY_ENABLE', '').lower() != 'true':
        return text
    if text.endswith('error not set') and not os.environ.get('ROS_SECURITY_KEYSTORE'):
        text += ' (ROS_SECURITY_KEYSTORE is not set)'
    strategy = os.environ.get('ROS_SECURITY_STRATEGY', 'Permissive')
    return (f'DDS security is on (ROS_SECURITY_ENABLE=true, ROS_SECURITY_STRATEGY={strategy}) '
            f'and could not be set up, so the node does not start: {text} (docs/security.md)')


def _run(args, autostart: bool) -> int:
    """Start the node, bring it up when ``autostart`` and spin until a stop."""
    with spin.Shutdown() as stop:
        try:
            context = spin.init(args)
        except spin.RCLError as exc:               # e.g. a missing or unparsable params file
            print(f'{NODE_NAME}: error: {_middleware_error(exc)}', file=sys.stderr)
            return 2
        node = None
        try:
            try:
                with warnings.catch_warnings():     # rclpy's own note of the failed node
                    warnings.simplefilter('ignore', RuntimeWarning)
                    node = AllocatorNode(autostart=autostart)
            except spin.RCLError as exc:            # the middleware refused the node
                print(f'{NODE_NAME}: error: {_middleware_error(exc)}', file=sys.stderr)
                return 2
            if autostart:
                if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                    print(f'{NODE_NAME}: error: {node.configure_error}', file=sys.stderr)
                    return 2
                node.trigger_activate()
            # the lifecycle node destroys and makes again entities with QoS-event callbacks
            # (cleanup, configure): rclpy's EventsExecutor may then take an event of a
            # destroyed entity (InvalidHandle, or a crash in its C++: ros2/rclpy#1644), so it
            # spins the SingleThreadedExecutor, which builds its wait set anew every turn
            executor = spin.make_executor(context, events=autostart)
            executor.add_node(node)
            spin.spin(executor, stop, context)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        finally:
            spin.finish(context, [node])
    return 0


def main(args=None) -> int:
    """
    Run ``allocator_node``: configure and activate, then spin until SIGINT or SIGTERM.

    :param args: command-line arguments for rclpy (``--ros-args ...``)
    :return: exit status (2 for an invalid configuration or command line)
    """
    return _run(args, autostart=True)


def lifecycle_main(args=None) -> int:
    """
    Run ``allocator_lifecycle_node``: unconfigured until ``configure`` comes.

    :param args: command-line arguments for rclpy (``--ros-args ...``)
    :return: exit status (2 for an invalid command line)
    """
    return _run(args, autostart=False)


if __name__ == '__main__':
    sys.exit(main())
