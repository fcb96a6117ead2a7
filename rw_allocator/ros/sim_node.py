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
``sim_node``: the closed-loop simulator of :mod:`rw_allocator.sim` as a ROS 2 node.

The allocation goes over DDS to ``allocator_node``.

It runs a scenario of :mod:`rw_allocator.sim.scenarios` through the same loop as
``rw-allocator simulate`` (:func:`rw_allocator.sim.loop.simulate`), but every allocation step
is asked of the running ``allocator_node``: at each control tick the simulator publishes
``/clock``, ``wheel_speeds`` (sensor_msgs/JointState: names, velocity = relative speed
[rad/s], effort = the motor torque the wheel applied over the period that just ended [N m],
as a wheel drive reports its measured torque), the spacecraft state (``attitude``
geometry_msgs/QuaternionStamped body to inertial, ``body_rate`` and ``attitude_error``
geometry_msgs/Vector3Stamped [rad/s], [rad]) and the slew law's ``torque_command`` stamped
with the tick's time. The node's answer to that command is the ``wheel_commands`` (and
``allocation_fields``, ``wheel_status``, ``achieved_torque``) whose header stamp is the
command's: the simulator pairs them by stamp, never by arrival order, and applies the torques
through the wheel model (limits, friction). A wheel failure of the scenario stops the wheel
and disables it in the allocator through its parameter service, as an operator would.

``mode:=fast`` runs as fast as the node answers (lock-step, the node runs with
``use_sim_time`` and follows ``/clock``); ``mode:=wall`` paces the ticks to the wall clock
(times ``real_time_factor``). At the end it prints the summary and, with ``output_dir``, writes
``summary.json`` and the whole run as ``result.npz`` (:func:`rw_allocator.sim.result.write_run`;
``rw-allocator demo`` draws the plots of ``rw-allocator simulate --plot`` from it). SIGINT or
SIGTERM stops it within one short wait (exit status 130).
"""

from __future__ import annotations

from dataclasses import replace
import functools
import math
import sys
import time
from typing import Dict

from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
import numpy as np
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, QoSReliabilityPolicy
from rosgraph_msgs.msg import Clock
from rw_allocator.control.step import StepState
from rw_allocator.ros import spin
from rw_allocator.runtime import topics
from rw_allocator.runtime.allocator_runtime import stamp_ns
from rw_allocator.runtime.status import report_from_status, STATUS_INDEX, STATUS_NAMES
from rw_allocator.sim.dynamics import attitude_error
from rw_allocator.sim.loop import simulate
from rw_allocator.sim.result import SimResult, summary_notes, summary_table, write_run
from rw_allocator.sim.scenarios import get_scenario, list_scenarios
from sensor_msgs.msg import JointState

NODE_NAME = 'sim_node'

#: The allocator's outputs that make up its answer to one command, all stamped with the
#: command's stamp: the wheel torques, the status scalars by name, the per-wheel status
#: (null-space torque) and the achieved body torque.
ANSWER_TOPICS = (topics.WHEEL_COMMANDS, topics.ALLOCATION_FIELDS, topics.WHEEL_STATUS,
                 topics.ACHIEVED_TORQUE)

#: Longest single wait for a message [s]: how soon a stop request is seen.
WAIT_SLICE_S = 0.01

#: Exit status after SIGINT / SIGTERM.
EXIT_INTERRUPTED = 130


class SimError(RuntimeError):
    """The simulator could not run (no allocator, no answer, bad parameter)."""


class SimStopped(Exception):
    """SIGINT or SIGTERM asked the simulator to stop."""


def _stamp(msg_header, t_ns: int) -> None:
    msg_header.stamp.sec = int(t_ns // 1_000_000_000)
    msg_header.stamp.nanosec = int(t_ns % 1_000_000_000)


class SimNode(Node):
    """Spacecraft and wheels in closed loop with a live ``allocator_node``."""

    def __init__(self, stop: spin.Shutdown, **kwargs):
        """
        Declare the parameters and create the topics.

        :param stop: the stop flag every wait of the node checks
        :param kwargs: passed to :class:`rclpy.node.Node`
        """
        super().__init__(NODE_NAME, **kwargs)
        self._stop = stop
        self.declare_parameter('scenario', 'slew90_wheel6_fails')
        self.declare_parameter('mode', 'fast')
        self.declare_parameter('real_time_factor', 1.0)
        self.declare_parameter('allocator_node', 'allocator_node')
        self.declare_parameter('response_timeout', 5.0)
        self.declare_parameter('discovery_timeout', 30.0)
        self.declare_parameter('output_dir', '')
        self.declare_parameter('duration', 0.0)
        self.declare_parameter('wait_subscribers', 1)
        # ROS reads a zero stamp as "unset" (the node takes it as "now"): simulation time t
        # goes out as t + time_offset
        self.declare_parameter('time_offset', 1.0)
        name = self.get_parameter('scenario').value
        if name not in list_scenarios():
            raise SimError(f'unknown scenario {name!r}; known: {", ".join(list_scenarios())}')
        self.mode = self.get_parameter('mode').value
        if self.mode not in ('fast', 'wall'):
            raise SimError(f"mode must be 'fast' or 'wall', got {self.mode!r}")
        overrides = {}
        if self.get_parameter('duration').value > 0:
            overrides['duration'] = float(self.get_parameter('duration').value)
        self.scenario = get_scenario(name, **overrides)
        self.names = list(self.scenario.array.names)
        qos = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE)
        self.pub_clock = self.create_publisher(Clock, topics.CLOCK_TOPIC, 10)
        self.pub_speeds = self.create_publisher(JointState, topics.WHEEL_SPEEDS, qos)
        self.pub_torque = self.create_publisher(Vector3Stamped, topics.TORQUE_COMMAND, qos)
        self.pub_att = self.create_publisher(QuaternionStamped, topics.ATTITUDE, qos)
        self.pub_rate = self.create_publisher(Vector3Stamped, topics.BODY_RATE, qos)
        self.pub_err = self.create_publisher(Vector3Stamped, topics.ATTITUDE_ERROR, qos)
        #: answers by topic, then by header stamp [ns]: what the node said about each command
        self._answers: Dict[str, Dict[int, object]] = {name: {} for name in ANSWER_TOPICS}
        for name, msg_type in ((topics.WHEEL_COMMANDS, JointState),
                               (topics.ALLOCATION_FIELDS, JointState),
                               (topics.WHEEL_STATUS, JointState),
                               (topics.ACHIEVED_TORQUE, Vector3Stamped)):
            self.create_subscription(msg_type, name, functools.partial(self._on_answer, name),
                                     qos)
        target = self.get_parameter('allocator_node').value
        self._set_params = self.create_client(SetParameters, f'{target}/set_parameters')
        self._t_ns = 0
        self._wall0 = None
        self._dt = self.scenario.dt
        #: answers the node computed from an earlier tick's wheel speeds (its tach_age)
        self.stale_tach_answers = 0
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)

    # ------------------------------------------------------------------ DDS plumbing
    def _on_answer(self, name: str, msg) -> None:
        self._answers[name][stamp_ns(msg.header.stamp)] = msg

    def _spin_until(self, done, timeout: float, what: str) -> None:
        """Take messages until ``done()``; raise on timeout or a stop request."""
        deadline = time.monotonic() + timeout
        while not done():
            if self._stop.requested:
                raise SimStopped()
            if time.monotonic() > deadline:
                raise SimError(f'no {what} within {timeout:.1f} s')
            self._executor.spin_once(timeout_sec=WAIT_SLICE_S)

    def wait_for_allocator(self) -> None:
        """Wait (bounded) until the allocator's topics and parameter service are matched."""
        timeout = self.get_parameter('discovery_timeout').value
        subs = self.get_parameter('wait_subscribers').value      # a recorder counts too
        self._spin_until(
            lambda: (self.pub_torque.get_subscription_count() >= subs
                     and self.pub_speeds.get_subscription_count() >= subs
                     and all(self.count_publishers(name) > 0 for name in ANSWER_TOPICS)
                     # this node and a recorder listen to the allocator's answers: the
                     # first one must not go out before the recorder is there
                     and all(self.count_subscribers(name) >= subs for name in ANSWER_TOPICS)
                     and self._set_params.service_is_ready()),
            timeout, 'allocator_node (topics and parameter service)')

    def set_enabled(self, mask: np.ndarray) -> None:
        """
        Set the allocator's ``enabled`` parameter, as an operator would after a failure.

        :param mask: per-wheel availability
        """
        value = ParameterValue(type=ParameterType.PARAMETER_BOOL_ARRAY,
                               bool_array_value=[bool(x) for x in mask])
        req = SetParameters.Request(parameters=[ParameterMsg(name='enabled', value=value)])
        future = self._set_params.call_async(req)
        self._spin_until(future.done, self.get_parameter('response_timeout').value,
                         'answer of the allocator parameter service')
        result = future.result().results[0]
        if not result.successful:
            raise SimError(f'allocator refused enabled={list(mask)}: {result.reason}')
        off = [self.names[k] for k in range(len(mask)) if not mask[k]]
        self.get_logger().info(f'allocator enabled set: wheels out {off or "none"}')

    # ------------------------------------------------------------------ the loop hooks
    def on_tick(self, t: float, q, omega_B, wheel_speeds, u_applied) -> None:
        """Publish the clock, the wheel speeds and the spacecraft state of tick t (simulate())."""
        if self.mode == 'wall':
            rtf = self.get_parameter('real_time_factor').value
            if self._wall0 is None:
                self._wall0 = time.monotonic()
            self._spin_until(lambda: time.monotonic() >= self._wall0 + t / rtf, math.inf,
                             'wall clock')
            self._t_ns = self.get_clock().now().nanoseconds
        else:
            self._t_ns = int(round((t + self.get_parameter('time_offset').value) * 1e9))
            clock = Clock()
            clock.clock.sec = int(self._t_ns // 1_000_000_000)
            clock.clock.nanosec = int(self._t_ns % 1_000_000_000)
            self.pub_clock.publish(clock)
        speeds = JointState()
        _stamp(speeds.header, self._t_ns)
        speeds.name = self.names
        speeds.velocity = [float(v) for v in wheel_speeds]
        speeds.effort = [float(v) for v in u_applied]
        self.pub_speeds.publish(speeds)             # well ahead of this tick's command
        att = QuaternionStamped()
        _stamp(att.header, self._t_ns)
        att.header.frame_id = 'inertial'
        att.quaternion.x, att.quaternion.y, att.quaternion.z, att.quaternion.w = (
            float(v) for v in q)
        self.pub_att.publish(att)
        rate = Vector3Stamped()
        _stamp(rate.header, self._t_ns)
        rate.header.frame_id = 'body'
        rate.vector.x, rate.vector.y, rate.vector.z = (float(v) for v in omega_B)
        self.pub_rate.publish(rate)
        err = Vector3Stamped()
        _stamp(err.header, self._t_ns)
        err.header.frame_id = 'body'
        err.vector.x, err.vector.y, err.vector.z = (
            float(v) for v in attitude_error(q, self.scenario.target_q))
        self.pub_err.publish(err)

    def step(self, inputs, state: StepState):
        """
        One allocation step asked of ``allocator_node`` (the AllocationStep.step signature).

        The command goes out stamped with the tick's time; the answer is what the node
        published with that stamp (``wheel_commands``, ``allocation_fields``, ``wheel_status``,
        ``achieved_torque``), whatever else arrives meanwhile.

        :param inputs: the step inputs of this tick
        :param state: carried through unchanged (the node keeps its own)
        :return: (wheel torques [N m], state, report rebuilt from the node's answer)
        """
        torque_B = np.zeros(3) if inputs.torque_B is None else np.asarray(inputs.torque_B)
        cmd = Vector3Stamped()
        _stamp(cmd.header, self._t_ns)
        cmd.header.frame_id = 'body'
        cmd.vector.x, cmd.vector.y, cmd.vector.z = (float(v) for v in torque_B)
        self.pub_torque.publish(cmd)
        stamp = self._t_ns
        self._spin_until(lambda: all(stamp in self._answers[name] for name in ANSWER_TOPICS),
                         self.get_parameter('response_timeout').value,
                         f'answer stamped {stamp * 1e-9:.3f} s ({", ".join(ANSWER_TOPICS)})')
        answer = {name: self._answers[name].pop(stamp) for name in ANSWER_TOPICS}
        for store in self._answers.values():           # answers to commands before this one
            for old in [t for t in store if t < stamp]:
                del store[old]
        u = self._by_wheel(answer[topics.WHEEL_COMMANDS], 'effort')
        fields = answer[topics.ALLOCATION_FIELDS]
        if tuple(fields.name) != STATUS_NAMES:
            raise SimError(f'{topics.ALLOCATION_FIELDS} names {list(fields.name)}, expected '
                           f'{list(STATUS_NAMES)}')
        values = list(fields.position)
        if values[STATUS_INDEX['tach_age_valid']] and (
                values[STATUS_INDEX['tach_age']] >= 0.5 * self._dt):
            self.stale_tach_answers += 1
        v = answer[topics.ACHIEVED_TORQUE].vector
        report = report_from_status(values, u, torque_B, (v.x, v.y, v.z),
                                    self._by_wheel(answer[topics.WHEEL_STATUS], 'effort'))
        return u, state, report

    def _by_wheel(self, msg: JointState, field: str) -> np.ndarray:
        """Return a JointState field in this scenario's wheel order (matched by name)."""
        index = {name: k for k, name in enumerate(msg.name)}
        values = list(getattr(msg, field))
        if sorted(index) != sorted(self.names) or len(values) != len(index):
            raise SimError(f'the allocator answers for wheels {list(msg.name)} with '
                           f'{len(values)} values of {field}, the scenario has {self.names}')
        return np.array([values[index[name]] for name in self.names], dtype=float)

    def step_factory(self, mask: np.ndarray) -> 'SimNode':
        """Make the allocator use the wheels of ``mask`` (simulate()'s step factory)."""
        self.set_enabled(mask)
        return self

    def run(self) -> SimResult:
        """
        Run the scenario to its end.

        :return: the run
        :raises SimError: no allocator, no answer, a refused parameter change
        :raises SimStopped: on SIGINT / SIGTERM
        """
        sc = self.scenario
        self.wait_for_allocator()
        self.get_logger().info(f'scenario {sc.name}: {sc.description}')
        return simulate(replace(sc, name=f'{sc.name} (ROS 2, allocator_node)'),
                        step_factory=self.step_factory, on_tick=self.on_tick)

    def destroy_node(self) -> None:
        """Remove the node from its executor, then destroy it."""
        self._executor.remove_node(self)
        self._executor.shutdown(timeout_sec=0.0)
        super().destroy_node()


def main(args=None) -> int:
    """
    Run ``sim_node`` once through its scenario.

    :param args: command-line arguments for rclpy (``--ros-args ...``)
    :return: 0 on success, 1 when the simulation could not run, 130 on SIGINT / SIGTERM
    """
    with spin.Shutdown() as stop:
        try:
            context = spin.init(args)
        except spin.RCLError as exc:               # e.g. an unparsable --ros-args
            print(f'{NODE_NAME}: error: {exc}', file=sys.stderr)
            return 1
        node = None
        try:
            node = SimNode(stop)
            result = node.run()
            summary = result.summary()
            print(summary_table([summary]))
            for note in summary_notes(summary):
                print(f'note: {note}')
            print(f"answers computed from an earlier tick's wheel speeds: "
                  f'{node.stale_tach_answers}')
            out = node.get_parameter('output_dir').value
            if out:
                for p in write_run(result, out):
                    print(f'wrote {p}')
            return 0
        except SimError as exc:
            print(f'{NODE_NAME}: error: {exc}', file=sys.stderr)
            return 1
        except (SimStopped, KeyboardInterrupt, ExternalShutdownException):
            return EXIT_INTERRUPTED
        finally:
            spin.finish(context, [node])


if __name__ == '__main__':
    sys.exit(main())
