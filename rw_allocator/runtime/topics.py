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
STRING = 'std_msgs/msg/String'
MARKER_ARRAY = 'visualization_msgs/msg/MarkerArray'
TRIGGER = 'std_srvs/srv/Trigger'

# inputs (relative names)
TORQUE_COMMAND = 'torque_command'            #: body torque the wheels must exert [N m]
MOMENTUM_COMMAND = 'momentum_command'        #: total wheel momentum [N m s]
TORQUE_FEEDFORWARD = 'torque_feedforward'    #: added to the torque command [N m]
WHEEL_SPEEDS = 'wheel_speeds'                #: JointState velocity [rad/s], names matched
WHEEL_SPEEDS_ARRAY = 'wheel_speeds_array'    #: speeds in configured order [rad/s]
WHEEL_ENABLED = 'wheel_enabled'              #: one flag per wheel, 0 = failed
WHEEL_SPEED_TARGETS = 'wheel_speed_targets'  #: JointState velocity [rad/s], names matched
PARAMETER_EVENTS = '/parameter_events'       #: the node's own accepted parameter changes

# outputs (relative names, except /diagnostics)
WHEEL_TORQUE_COMMANDS = 'wheel_torque_commands'   #: motor torques [N m], published first
WHEEL_COMMANDS = 'wheel_commands'                 #: stamped JointState: effort [N m], velocity
WHEEL_SPEED_COMMANDS = 'wheel_speed_commands'     #: speed commands [rad/s] (momentum mode)
ALLOCATION_STATUS = 'allocation_status'           #: the status scalars at fixed positions
ALLOCATION_FIELDS = 'allocation_fields'           #: the same scalars by name (JointState)
WHEEL_STATUS = 'wheel_status'                     #: per wheel by name (JointState)
COMMANDED_TORQUE = 'commanded_torque'             #: body torque commanded [N m]
ACHIEVED_TORQUE = 'achieved_torque'               #: body torque the wheels deliver [N m]
UNALLOCATED_TORQUE = 'unallocated_torque'         #: commanded - achieved [N m]
DIAGNOSTICS = '/diagnostics'                      #: diagnostic_msgs/DiagnosticArray

# private to the node (under ``~/``): relative names, see :func:`private`
CONFIG = 'config'                        #: YAML of the effective configuration, latched
ENVELOPE_MARKERS = 'envelope_markers'    #: torque and momentum envelopes, latched
WHEEL_BOUNDS = 'wheel_bounds'            #: JointState by wheel: torque box [N m] of the step
WHEEL_HEALTH = 'wheel_health'            #: JointState by wheel: health code, effectiveness
RESET_COUNTERS = 'reset_counters'        #: std_srvs/Trigger: zero the diagnostics counters

#: Topics the node subscribes to (relative to its namespace) and their types.
INPUT_TOPICS = {
    TORQUE_COMMAND: VECTOR3_STAMPED,
    MOMENTUM_COMMAND: VECTOR3_STAMPED,
    TORQUE_FEEDFORWARD: VECTOR3_STAMPED,
    WHEEL_SPEEDS: JOINT_STATE,
    WHEEL_SPEEDS_ARRAY: FLOAT64_ARRAY,
    WHEEL_SPEED_TARGETS: JOINT_STATE,
    WHEEL_ENABLED: UINT8_ARRAY,
}

#: Topics the node publishes (relative to its namespace, except ``/diagnostics``).
#: The order the node creates its input subscriptions in; its executor serves ready ones in
#: creation order, so inputs that arrive together are handled in this order (wheel speeds
#: first: a tach reading and a command that arrive together are taken tach first). The
#: replay orders inputs stamped at the same time the same way.
SUBSCRIPTION_ORDER = (WHEEL_SPEEDS, WHEEL_SPEEDS_ARRAY, WHEEL_SPEED_TARGETS, TORQUE_FEEDFORWARD,
                      TORQUE_COMMAND, MOMENTUM_COMMAND, WHEEL_ENABLED)

OUTPUT_TOPICS = {
    WHEEL_TORQUE_COMMANDS: FLOAT64_ARRAY,
    WHEEL_COMMANDS: JOINT_STATE,
    WHEEL_SPEED_COMMANDS: FLOAT64_ARRAY,
    ALLOCATION_STATUS: FLOAT64_ARRAY,
    ALLOCATION_FIELDS: JOINT_STATE,
    WHEEL_STATUS: JOINT_STATE,
    COMMANDED_TORQUE: VECTOR3_STAMPED,
    ACHIEVED_TORQUE: VECTOR3_STAMPED,
    UNALLOCATED_TORQUE: VECTOR3_STAMPED,
    DIAGNOSTICS: DIAGNOSTIC_ARRAY,
}

#: Topics the node publishes under its private namespace (``~/``): the latched ones
#: (:data:`LATCHED_TOPICS`) and the per-wheel status streams (reliable, volatile, like the
#: status topics: with every step whose status goes out).
PRIVATE_OUTPUT_TOPICS = {
    CONFIG: STRING,
    ENVELOPE_MARKERS: MARKER_ARRAY,
    WHEEL_BOUNDS: JOINT_STATE,
    WHEEL_HEALTH: JOINT_STATE,
}

#: The private topics that are reliable, transient local, depth 1 (a late subscriber gets
#: the last one).
LATCHED_TOPICS = (CONFIG, ENVELOPE_MARKERS)


def private(node_name: str, name: str) -> str:
    """
    Return the absolute name of a node's private topic or service (``~/name``).

    :param node_name: fully qualified node name, e.g. ``/sc1/allocator_node``
    :param name: one of :data:`PRIVATE_OUTPUT_TOPICS` or :data:`RESET_COUNTERS`
    :return: e.g. ``'/sc1/allocator_node/config'``
    """
    return node_name.rstrip('/') + '/' + name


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
