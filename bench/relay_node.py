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
SingleThreadedExecutor. Not a test and not shipped: run by the benchmark as a subprocess.
"""

import sys

from geometry_msgs.msg import Vector3Stamped
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, QoSReliabilityPolicy
from std_msgs.msg import Float64MultiArray


class Relay(Node):
    """Vector3Stamped in, Float64MultiArray of six values out."""

    def __init__(self):
        """Create the subscription and the publisher."""
        super().__init__('relay_node')
        qos = QoSProfile(depth=10, reliability=QoSReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(Float64MultiArray, 'wheel_torque_commands', qos)
        self.create_subscription(Vector3Stamped, 'torque_command', self.on_torque, qos)

    def on_torque(self, msg: Vector3Stamped) -> None:
        """Relay the three components into six values."""
        v = msg.vector
        self.pub.publish(Float64MultiArray(data=[v.x, v.y, v.z, -v.x, -v.y, -v.z]))


def main() -> int:
    """Spin the relay until SIGINT."""
    rclpy.init()
    node = Relay()
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main())
