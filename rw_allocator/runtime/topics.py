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
Every topic of the package, one table: name (relative to the node's namespace), type, role.

The node creates its publishers and subscriptions from these names, the offline replay reads
and writes bags with them, the simulator node publishes its own (``SIM_TOPICS``) and talks to
the node with them, and the demo records them. Types are written as rosbag2 type names
(``package/msg/Type``), so this module needs no ROS.
"""

from __future__ import annotations

VECTOR3_STAMPED = 'geometry_msgs/msg/Vector3Stamped'
JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64_ARRAY = 'std_msgs/msg/Float64MultiArray'
UINT8_ARRAY = 'std_msgs/msg/UInt8MultiArray'
PARAMETER_EVENT = 'rcl_interfaces/msg/ParameterEvent'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'
CLOCK = 'rosgraph_msgs/msg/Clock'

# inputs (relative names)
TORQUE_COMMAND = 'torque_command'            #: body torque the wheels must exert [N m]
MOMENTUM_COMMAND = 'momentum_command'        #: total wheel momentum [N m s]
TORQUE_FEEDFORWARD = 'torque_feedforward'    #: added to the torque command [N m]
WHEEL_SPEEDS = 'wheel_speeds'                #: JointState velocity [rad/s], names matched
WHEEL_SPEEDS_ARRAY = 'wheel_speeds_array'    #: speeds in configured order [rad/s]
WHEEL_ENABLED = 'wheel_enabled'              #: one flag per wheel, 0 = failed
PARAMETER_EVENTS = '/parameter_events'       #: the node's own accepted parameter changes

# outputs (relative names, except /diagnostics)
WHEEL_TORQUE_COMMANDS = 'wheel_torque_commands'   #: motor torques [N m]
WHEEL_SPEED_COMMANDS = 'wheel_speed_commands'     #: speed commands [rad/s] (momentum mode)
ALLOCATION_STATUS = 'allocation_status'           #: labelled status array
DIAGNOSTICS = '/diagnostics'                      #: diagnostic_msgs/DiagnosticArray

#: Topics the node subscribes to (relative to its namespace) and their types.
INPUT_TOPICS = {
    TORQUE_COMMAND: VECTOR3_STAMPED,
    MOMENTUM_COMMAND: VECTOR3_STAMPED,
    TORQUE_FEEDFORWARD: VECTOR3_STAMPED,
    WHEEL_SPEEDS: JOINT_STATE,
    WHEEL_SPEEDS_ARRAY: FLOAT64_ARRAY,
    WHEEL_ENABLED: UINT8_ARRAY,
}

#: Topics the node publishes (relative to its namespace, except ``/diagnostics``).
OUTPUT_TOPICS = {
    WHEEL_TORQUE_COMMANDS: FLOAT64_ARRAY,
    WHEEL_SPEED_COMMANDS: FLOAT64_ARRAY,
    ALLOCATION_STATUS: FLOAT64_ARRAY,
    DIAGNOSTICS: DIAGNOSTIC_ARRAY,
}

#: Output topics that a replay compares with a recording, in print order.
COMPARED_TOPICS = (WHEEL_TORQUE_COMMANDS, WHEEL_SPEED_COMMANDS, ALLOCATION_STATUS)

# the simulator (``sim_node``) publishes these besides the allocator's inputs
QUATERNION_STAMPED = 'geometry_msgs/msg/QuaternionStamped'
CLOCK_TOPIC = '/clock'               #: simulation time (the allocator runs on use_sim_time)
ATTITUDE = 'attitude'                #: body-to-inertial attitude, frame_id 'inertial'
BODY_RATE = 'body_rate'              #: omega_B [rad/s], frame_id 'body'
ATTITUDE_ERROR = 'attitude_error'    #: rotation vector of the attitude error [rad], 'body'

#: Topics the simulator publishes besides the allocator's inputs, and their types.
SIM_TOPICS = {
    CLOCK_TOPIC: CLOCK,
    ATTITUDE: QUATERNION_STAMPED,
    BODY_RATE: VECTOR3_STAMPED,
    ATTITUDE_ERROR: VECTOR3_STAMPED,
}
