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
[rad/s], effort = applied motor torque [N m]), the spacecraft state (``attitude``
geometry_msgs/QuaternionStamped body to inertial, ``body_rate`` and ``attitude_error``
geometry_msgs/Vector3Stamped [rad/s], [rad]) and the slew law's ``torque_command``, then waits
for the node's ``wheel_torque_commands`` and ``allocation_status`` and applies the torques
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
import math
import sys
import time
from typing import List, Optional

from geometry_msgs.msg import QuaternionStamped, Vector3Stamped
import numpy as np
from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, QoSReliabilityPolicy
from rosgraph_msgs.msg import Clock
from rw_allocator.allocation.envelope import Envelope
from rw_allocator.control.step import StepState
from rw_allocator.ros import spin
from rw_allocator.runtime import topics
from rw_allocator.runtime.status import report_from_status
from rw_allocator.sim.dynamics import attitude_error
from rw_allocator.sim.loop import simulate
from rw_allocator.sim.result import SimResult, summary_table, write_run
from rw_allocator.sim.scenarios import get_scenario, list_scenarios
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

NODE_NAME = 'sim_node'

#: Times a command is sent again when the node answered it with the previous tick's speeds.
MAX_RESEND = 3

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
        self._answer: Optional[List[float]] = None
        self._status: Optional[List[float]] = None
        self.create_subscription(Float64MultiArray, topics.WHEEL_TORQUE_COMMANDS,
                                 self._on_answer, qos)
        self.create_subscription(Float64MultiArray, topics.ALLOCATION_STATUS, self._on_status,
                                 qos)
        target = self.get_parameter('allocator_node').value
        self._set_params = self.create_client(SetParameters, f'{target}/set_parameters')
        self._t_ns = 0
        self._u_applied = np.zeros(len(self.names))
        self._wall0 = None
        self._enabled = np.ones(len(self.names), dtype=bool)
        self._speeds_sent: Optional[np.ndarray] = None
        #: commands sent again because the node had not yet taken that tick's wheel speeds
        self.resent = 0
        self._fingerprints = {}
        self._inertia = np.asarray(self.scenario.plant().wheel_inertia, dtype=float)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self)

    # ------------------------------------------------------------------ DDS plumbing
    def _on_answer(self, msg: Float64MultiArray) -> None:
        self._answer = list(msg.data)

    def _on_status(self, msg: Float64MultiArray) -> None:
        self._status = list(msg.data)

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
                     and self.count_publishers(topics.WHEEL_TORQUE_COMMANDS) > 0
                     and self.count_publishers(topics.ALLOCATION_STATUS) > 0
                     # this node and a recorder listen to the allocator's answers: the
                     # first one must not go out before the recorder is there
                     and self.count_subscribers(topics.WHEEL_TORQUE_COMMANDS) >= subs
                     and self.count_subscribers(topics.ALLOCATION_STATUS) >= subs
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
        self._enabled = np.asarray(mask, dtype=bool)
        off = [self.names[k] for k in range(len(mask)) if not mask[k]]
        self.get_logger().info(f'allocator enabled set: wheels out {off or "none"}')

    # ------------------------------------------------------------------ the loop hooks
    def on_tick(self, t: float, q, omega_B, wheel_speeds) -> None:
        """Publish the clock and the spacecraft state of tick t (called by simulate())."""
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
        speeds.effort = [float(v) for v in self._u_applied]
        self.pub_speeds.publish(speeds)             # well ahead of this tick's command
        self._speeds_sent = np.asarray(wheel_speeds, dtype=float)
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

        :param inputs: the step inputs of this tick
        :param state: carried through unchanged (the node keeps its own)
        :return: (wheel torques [N m], state, report rebuilt from ``allocation_status``)
        """
        torque_B = np.zeros(3) if inputs.torque_B is None else np.asarray(inputs.torque_B)
        cmd = Vector3Stamped()
        _stamp(cmd.header, self._t_ns)
        cmd.header.frame_id = 'body'
        cmd.vector.x, cmd.vector.y, cmd.vector.z = (float(v) for v in torque_B)
        # The wheel speeds and the command travel on two topics, which DDS does not order: the
        # node may take the command before this tick's speeds. The answer's momentum
        # utilization is a fingerprint of the speeds it used; if it is not this tick's, the
        # command goes again (the node has the speeds by then), at most MAX_RESEND times.
        expected = self._momentum_fingerprint()
        for attempt in range(MAX_RESEND + 1):
            self._answer = None
            self._status = None
            self.pub_torque.publish(cmd)
            self._spin_until(lambda: self._answer is not None and self._status is not None,
                             self.get_parameter('response_timeout').value,
                             'wheel_torque_commands / allocation_status answer')
            report = report_from_status(self._status, self._answer, torque_B)
            if expected is None or abs(report.momentum_utilization - expected) <= 1e-9 * max(
                    1.0, expected):
                break
            if attempt < MAX_RESEND:
                self.resent += 1
        return np.asarray(self._answer, dtype=float), state, report

    def _momentum_fingerprint(self) -> Optional[float]:
        """Momentum utilization the node reports for this tick's speeds (None: unknown)."""
        if self._speeds_sent is None or not self._enabled.any():
            return None
        key = self._enabled.tobytes()
        if key not in self._fingerprints:
            idx = np.nonzero(self._enabled)[0]
            array = self.scenario.array.subset(idx, allow_rank_deficient=True)
            env = Envelope(array, 'momentum') if array.rank == 3 else None
            self._fingerprints[key] = (idx, array.W, env)
        idx, W, env = self._fingerprints[key]
        if env is None:
            return None
        return float(env.utilization(W @ (self._inertia * self._speeds_sent)[idx]))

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
            print(summary_table([result.summary()]))
            print(f'commands sent again for a late wheel-speed message: {node.resent}')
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
