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
The input rules' small pieces, shared by the runtime, the node and the replay (no ROS).

Times are integer nanoseconds everywhere (:data:`NS` per second); :func:`stamp_ns` and
:func:`sec_nanosec` are the one conversion to and from a ``builtin_interfaces/Time``.
Messages are read by field name only (``header.stamp``, ``vector``, ``name``, ``velocity``,
``data``), which rclpy's and rosbags' messages share; :func:`parameter_value` knows the
``rcl_interfaces/msg/ParameterValue`` type codes (duck-typed, so no ROS import is needed).
"""

from __future__ import annotations

from typing import Any, Tuple

import numpy as np

from rw_allocator.config.config import AllocatorConfig

#: Nanoseconds per second.
NS = 1_000_000_000

#: ``rcl_interfaces/msg/ParameterValue.type`` codes and the field that holds each value.
_PARAMETER_VALUE_FIELDS = {
    1: 'bool_value', 2: 'integer_value', 3: 'double_value', 4: 'string_value',
    5: 'byte_array_value', 6: 'bool_array_value', 7: 'integer_array_value',
    8: 'double_array_value', 9: 'string_array_value'}

#: Most names a ``wheel_speeds`` JointState may carry (the configured wheels and others);
#: a longer one is refused before its names are read (``joint_names``).
MAX_JOINT_STATE_NAMES = 1024


def stamp_ns(stamp: Any) -> int:
    """
    Return a ``builtin_interfaces/Time`` as integer nanoseconds.

    :param stamp: the Time
    :return: ``sec * 1e9 + nanosec``
    """
    return int(stamp.sec) * NS + int(stamp.nanosec)


def sec_nanosec(t_ns: int) -> Tuple[int, int]:
    """
    Return a time [ns] as the ``sec`` and ``nanosec`` of a ``builtin_interfaces/Time``.

    :param t_ns: the time [ns]
    :return: (sec, nanosec), 0 <= nanosec < 1e9
    """
    return divmod(int(t_ns), NS)


def vector_of(msg: Any) -> np.ndarray:
    """
    Return the vector of a Vector3Stamped (or Vector3) as an array.

    :param msg: the message
    :return: (3,)
    """
    v = getattr(msg, 'vector', msg)
    return np.array([v.x, v.y, v.z], dtype=float)


def parameter_value(v: Any) -> Any:
    """
    Return the Python value of an ``rcl_interfaces/msg/ParameterValue``.

    :param v: the message
    :return: the value (lists for the array types), None for NOT_SET
    """
    name = _PARAMETER_VALUE_FIELDS.get(int(v.type))
    if name is None:
        return None
    value = getattr(v, name)
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value if isinstance(value, (bool, int, float, str)) else list(value)


def jump_threshold_ns(config: AllocatorConfig) -> int:
    """
    Return how far the clock may step back without counting as a jump: ``stamp_tolerance``.

    Input stamps may lag by that much anyway, so a smaller step back (``/clock`` jitter) does
    not reset the wheel speeds; the node's jump callback uses the same threshold.

    :param config: the configuration
    :return: the threshold [ns]; a backward step of more than this is a jump
    """
    return int(config.stamp_tolerance * NS)
