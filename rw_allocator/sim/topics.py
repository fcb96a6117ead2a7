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
The topics the ROS simulator adds to the allocator's (:mod:`rw_allocator.runtime.topics`).

``sim_node`` publishes them every tick besides the allocator's inputs; the demo records them.
Types are rosbag2 type names, so this module needs no ROS.
"""

from __future__ import annotations

from rw_allocator.runtime.topics import CLOCK, VECTOR3_STAMPED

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
