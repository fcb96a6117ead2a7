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
The baseline of bench_node_latency.py: a bare rclpy relay with the allocator's interface.

It subscribes to ``torque_command`` (geometry_msgs/Vector3Stamped) and answers each message
with one ``wheel_torque_commands`` (std_msgs/Float64MultiArray, 6 values), with the same QoS
as ``allocator_node``'s defaults, computing in the subscription callback on rclpy's
SingleThreadedExecutor (``--executor events``: ``rclpy.experimental.EventsExecutor``).

``--listen``: no relay; instead a recorder's load, one subscription (the allocator's QoS) on
every per-step output of ``allocator_node`` and on ``/diagnostics``, each message dropped.

Not a test and not shipped: run by the benchmark as a subprocess.
"""

import argparse
import sys

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, QoSReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

#: QoS of every topic here: the allocator's defaults (reliable, depth 10)
QOS = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE)

#: the allocator's per-step outputs and their types, what a recorder subscribes to
OUTPUTS = (('wheel_torque_commands', Float64MultiArray), ('wheel_speed_commands',
           Float64MultiArray), ('allocation_status', Float64MultiArray),
           ('wheel_commands', JointState), ('allocation_fields', JointState),
           ('wheel_status', JointState), ('commanded_torque', Vector3Stamped),
           ('achieved_torque', Vector3Stamped), ('unallocated_torque', Vector3Stamped),
           ('/diagnostics', DiagnosticArray))


class Relay(Node):
    """Vector3Stamped in, Float64MultiArray of six values out."""

    def __init__(self):
        """Create the subscription and the publisher."""
        super().__init__('relay_node')
        self.pub = self.create_publisher(Float64MultiArray, 'wheel_torque_commands', QOS)
        self.create_subscription(Vector3Stamped, 'torque_command', self.on_torque, QOS)

    def on_torque(self, msg: Vector3Stamped) -> None:
        """Relay the three components into six values."""
        v = msg.vector
        self.pub.publish(Float64MultiArray(data=[v.x, v.y, v.z, -v.x, -v.y, -v.z]))


class Listener(Node):
    """A recorder's load: every per-step output of the allocator subscribed, then dropped."""

    def __init__(self):
        """Create one subscription per output topic."""
        super().__init__('output_listener')
        self.received = 0                          #: messages taken, all topics
        for topic, msg_type in OUTPUTS:
            self.create_subscription(msg_type, topic, self.on_message, QOS)

    def on_message(self, msg) -> None:
        """Count the message (rclpy has already taken and converted it)."""
        self.received += 1


def _executor(kind: str):
    if kind == 'events':
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


def main(argv=None) -> int:
    """Spin the relay (or the listener) until SIGINT."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument('--executor', choices=('single', 'events'), default='single',
                    help='rclpy executor (default single: SingleThreadedExecutor)')
    ap.add_argument('--listen', action='store_true',
                    help="subscribe to the allocator's outputs instead of relaying")
    args = ap.parse_args(argv)
    rclpy.init()
    node = Listener() if args.listen else Relay()
    ex = _executor(args.executor)
    ex.add_node(node)
    try:
        while rclpy.ok():                          # EventsExecutor.spin() never returns
            ex.spin_once(timeout_sec=0.25)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
