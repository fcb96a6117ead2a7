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
The node's outputs: every publisher, the messages they reuse, and the records turned into them.

:class:`Publishers` is made at configure and destroyed at cleanup. The answer topics
(``wheel_torque_commands``, then ``wheel_commands`` and the speed commands) always go out; the
status topics and the markers only while something subscribes, and a record's values are not
even computed for a topic nobody reads (:class:`~rw_allocator.runtime.outputs.StatusOutput`
computes them on first read).
"""

from __future__ import annotations

import time
from typing import Any, Dict

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Vector3Stamped
from rclpy.duration import Duration
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from rw_allocator.config.config import AllocatorConfig
from rw_allocator.runtime import topics
from rw_allocator.runtime.inputs import sec_nanosec
from rw_allocator.runtime.outputs import CommandOutput, STATUS_TOPICS, StatusOutput
from rw_allocator.runtime.status import STATUS_FIELDS
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout, String
from visualization_msgs.msg import MarkerArray

#: ROS status levels by name
_LEVEL = {'OK': DiagnosticStatus.OK, 'WARN': DiagnosticStatus.WARN,
          'ERROR': DiagnosticStatus.ERROR}

#: The message of each kind of :data:`STATUS_TOPICS`.
_MESSAGES = {'array': Float64MultiArray, 'joint_state': JointState, 'vector': Vector3Stamped}


def set_stamp(header: Any, t_ns: int) -> None:
    """Write a time [ns] into a message header (no Time object per message)."""
    header.stamp.sec, header.stamp.nanosec = sec_nanosec(t_ns)


class Publishers:
    """
    The node's publishers and the message objects they reuse (configure to cleanup).

    The status topics and the markers go out only while something subscribes. Whether
    something does is cached (``*_on``), not asked on every step: :meth:`refresh` runs on
    each publisher's matched event and at every diagnostics tick, so a new subscriber is
    served at the latest one diagnostics period after it appeared.
    """

    def __init__(self, node: Node, cfg: AllocatorConfig):
        """
        Create every output of the node (QoS of the configuration, read-only).

        :param node: the node
        :param cfg: the configuration
        """
        qos = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=cfg.qos_depth,
                         reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.VOLATILE)
        latched = QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=1,
                             reliability=QoSReliabilityPolicy.RELIABLE,
                             durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)
        # rclpy gives every publisher default QoS-event handlers, each one more waitable for
        # the executor: the node keeps none on its publishers
        quiet = PublisherEventCallbacks(use_default_callbacks=False)
        # the lazily published topics: only the matched event (a subscriber came or went)
        watched = PublisherEventCallbacks(matched=self.refresh, use_default_callbacks=False)

        def pub(msg_type, topic, profile=qos, events=quiet):
            return node.create_publisher(msg_type, topic, profile, event_callbacks=events)

        self.torques = pub(Float64MultiArray, topics.WHEEL_TORQUE_COMMANDS)
        self.commands = pub(JointState, topics.WHEEL_COMMANDS)
        self.speeds = pub(Float64MultiArray, topics.WHEEL_SPEED_COMMANDS)
        #: the status topics in :data:`STATUS_TOPICS` order: (publisher, reused message, kind,
        #: the record's values for it)
        self.status_topics = []
        for topic, kind, values, label in STATUS_TOPICS:
            msg = _MESSAGES[kind]()
            if label is not None:
                size = len(STATUS_FIELDS)
                msg.layout = MultiArrayLayout(dim=[MultiArrayDimension(
                    label=label, size=size, stride=size)])
            name = '~/' + topic if topic in topics.PRIVATE_OUTPUT_TOPICS else topic
            self.status_topics.append((pub(type(msg), name, events=watched), msg, kind, values))
        self.diagnostics = pub(DiagnosticArray, topics.DIAGNOSTICS, 10)
        self.config = pub(String, '~/' + topics.CONFIG, latched)
        self.markers = pub(MarkerArray, '~/' + topics.ENVELOPE_MARKERS, latched, watched)
        self.all = (self.torques, self.commands, self.speeds,
                    *(p for p, *_ in self.status_topics),
                    self.diagnostics, self.config, self.markers)
        # one reused message per topic
        self.torques_msg = Float64MultiArray()
        self.speeds_msg = Float64MultiArray()
        self.commands_msg = JointState()
        self.frame_id(cfg.frame_id)
        self.refresh()

    def refresh(self, info: Any = None) -> None:
        """
        Note which lazily published topics have a subscriber now.

        :param info: the matched event's status (unused: every topic is asked again)
        """
        self.status_on = [entry for entry in self.status_topics
                          if entry[0].get_subscription_count()]
        self.markers_on = bool(self.markers.get_subscription_count())

    def wait_for_command_acks(self, timeout_s: float) -> None:
        """
        Give the last command a bounded chance to reach its subscribers (before a destroy).

        :param timeout_s: longest wait for both command topics together [s]
        """
        deadline = time.monotonic() + timeout_s
        for p in (self.torques, self.commands):
            p.wait_for_all_acked(Duration(seconds=max(0.0, deadline - time.monotonic())))

    def frame_id(self, frame: str) -> None:
        """
        Set the frame of the body-torque vectors.

        :param frame: the ``frame_id`` parameter
        """
        for _, msg, kind, _ in self.status_topics:
            if kind == 'vector':
                msg.header.frame_id = frame

    def destroy(self, node: Node) -> None:
        """
        Destroy every publisher.

        :param node: the node that created them
        """
        for p in self.all:
            node.destroy_publisher(p)

    def publish_command(self, out: CommandOutput) -> None:
        """``wheel_torque_commands`` first, then ``wheel_commands`` (+ speed commands)."""
        o = self
        names, position, velocity, effort = out.joint_state_fields()
        msg = o.torques_msg
        msg.data = effort
        o.torques.publish(msg)
        js = o.commands_msg
        set_stamp(js.header, out.stamp_ns)
        js.name, js.position, js.velocity, js.effort = names, position, velocity, effort
        o.commands.publish(js)
        if out.speeds is not None:
            o.speeds_msg.data = velocity
            o.speeds.publish(o.speeds_msg)

    def publish_status(self, out: StatusOutput) -> None:
        """
        Publish the step's report on the status topics (:data:`STATUS_TOPICS`).

        A topic nobody subscribes to is skipped (its values are not even computed: the
        records compute them on first read); the answer topics always go out.
        """
        stamp_ns = out.stamp_ns
        for pub, msg, kind, values_of in self.status_on:
            values = values_of(out)
            if values is None:
                continue
            if kind == 'array':
                msg.data = values
            elif kind == 'joint_state':
                set_stamp(msg.header, stamp_ns)
                msg.name, msg.position, msg.velocity, msg.effort = values
            else:
                set_stamp(msg.header, stamp_ns)
                msg.vector.x, msg.vector.y, msg.vector.z = values
            pub.publish(msg)

    def publish_diagnostic(self, t_ns: int, level: str, name: str, message: str,
                           hardware_id: str, key_values: Dict[str, str]) -> None:
        """Publish one ``/diagnostics`` status stamped ``t_ns`` [ns]."""
        st = DiagnosticStatus(level=_LEVEL[level], name=name, message=message,
                              hardware_id=hardware_id,
                              values=[KeyValue(key=k, value=v) for k, v in key_values.items()])
        arr = DiagnosticArray(status=[st])
        set_stamp(arr.header, t_ns)
        self.diagnostics.publish(arr)
