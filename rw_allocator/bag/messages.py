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
Messages without ROS: the Kilted type store, CDR (de)serialization and message builders.

Bags are real rosbag2 directories read and written with `rosbags`_ (:mod:`.storage`); this
module gives their messages as rosbags objects: QoS records for a connection's metadata,
CDR bytes that tolerate rclpy's end padding, and builders of every message type the allocator
reads or writes (type names from :mod:`rw_allocator.runtime.topics`). Neither this module nor
the rest of :mod:`rw_allocator.bag` imports rclpy or any ``*_msgs`` package.

.. _rosbags: https://gitlab.com/ternaris/rosbags
"""

from __future__ import annotations

import struct
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
from rosbags.interfaces import Qos
from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime
from rosbags.serde import SerdeError
from rosbags.typesys import get_typestore, Stores
from rw_allocator.runtime.topics import (
    CLOCK, DIAGNOSTIC_ARRAY, FLOAT64_ARRAY, JOINT_STATE, STRING, UINT8_ARRAY, VECTOR3_STAMPED)


#: The message types of ROS 2 Kilted (what the rclpy wheels of the venv are).
TYPESTORE = get_typestore(Stores.ROS2_KILTED)

#: Trailing bytes tolerated after a CDR message: rclpy's (Fast CDR's) serializer pads the end
#: of a message whose last field is an empty sequence (JointState with no ``effort``, an empty
#: Float64MultiArray) by up to 8 bytes; rosbags' own check allows only 3.
CDR_TRAILING_PADDING = 8

#: Status diagnostic levels by name (diagnostic_msgs/DiagnosticStatus).
_LEVEL = {'OK': 0, 'WARN': 1, 'ERROR': 2}

_NS = 1_000_000_000


class MessageError(ValueError):
    """One message's bytes do not decode as its type."""


# ---------------------------------------------------------------------- QoS
def default_qos(depth: int = 10, reliable: bool = True,
                transient_local: bool = False) -> Qos:
    """
    Build a rosbags QoS record (for a connection's ``offered_qos_profiles``).

    :param depth: history depth (keep last)
    :param reliable: reliable or best effort
    :param transient_local: transient local or volatile durability
    :return: the profile
    """
    zero = QosTime(0, 0)
    return Qos(QosHistory.KEEP_LAST, int(depth),
               QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)


# ---------------------------------------------------------------------- CDR
def deserialize(raw: bytes, msgtype: str) -> Any:
    """
    Decode the CDR bytes of one message.

    Like ``Typestore.deserialize_cdr``, but accepts the up to
    :data:`CDR_TRAILING_PADDING` bytes of end padding that rclpy writes after an empty
    trailing sequence (rosbags rejects rclpy's bytes of a JointState without ``effort``).

    :param raw: the serialized message, with its 4-byte encapsulation header
    :param msgtype: e.g. ``'sensor_msgs/msg/JointState'``
    :return: the rosbags message object
    :raises MessageError: the bytes are not a message of that type
    """
    data = memoryview(raw)
    if len(data) < 4 or bytes(data[:2]) not in (b'\x00\x00', b'\x00\x01'):
        raise MessageError('invalid or unsupported CDR encapsulation header '
                           f'{bytes(data[:4]).hex() or "(empty)"}')
    try:
        msgdef = TYPESTORE.get_msgdef(msgtype)
    except Exception as exc:                    # TypesysError, KeyError
        raise MessageError(f'unknown message type {msgtype!r}: {exc}') from None
    func = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
    try:
        msg, pos = func(data[4:], 0, msgdef.cls, TYPESTORE)
    except (struct.error, UnicodeDecodeError, ValueError, IndexError, TypeError,
            OverflowError, MemoryError, SerdeError) as exc:
        raise MessageError(f'not a valid {msgtype} ({len(data)} bytes): '
                           f'{type(exc).__name__}: {exc}') from None
    extra = len(data) - 4 - pos
    if extra > CDR_TRAILING_PADDING:
        raise MessageError(f'not a valid {msgtype}: {extra} bytes after the end of the '
                           f'message ({len(data)} bytes)')
    return msg


def serialize(msg: Any, msgtype: str) -> bytes:
    """
    Encode a rosbags message object as CDR (little endian).

    :param msg: the message object
    :param msgtype: its type name
    :return: the bytes, with the encapsulation header
    """
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype, little_endian=True))


def normalize_cdr(raw: bytes, msgtype: str) -> bytes:
    """
    Re-encode CDR bytes (e.g. rclpy's) the way rosbags writes them, for strict readers.

    :param raw: the serialized message
    :param msgtype: its type name
    :return: canonical bytes of the same message
    :raises MessageError: the bytes do not decode
    """
    return serialize(deserialize(raw, msgtype), msgtype)


def known_type(msgtype: str) -> bool:
    """
    Tell whether the type store knows a message type.

    :param msgtype: e.g. ``'std_msgs/msg/Float64MultiArray'``
    :return: True if it can be (de)serialized and described here
    """
    return msgtype in TYPESTORE.fielddefs


# ---------------------------------------------------------------------- messages <-> numpy
def time_msg(t_ns: int) -> Any:
    """
    Build a ``builtin_interfaces/Time``.

    :param t_ns: nanoseconds
    :return: the Time
    """
    t_ns = int(t_ns)
    return TYPESTORE.types['builtin_interfaces/msg/Time'](sec=t_ns // _NS, nanosec=t_ns % _NS)


def _header(t_ns: int, frame_id: str = '') -> Any:
    return TYPESTORE.types['std_msgs/msg/Header'](stamp=time_msg(t_ns), frame_id=frame_id)


def vector3_stamped(v: Sequence[float], t_ns: int, frame_id: str = '') -> Any:
    """
    Build a ``geometry_msgs/Vector3Stamped``.

    :param v: the vector (3,)
    :param t_ns: header stamp [ns] (0: "now" to the node)
    :param frame_id: header frame
    :return: the message
    """
    T = TYPESTORE.types
    x, y, z = (float(a) for a in v)
    return T[VECTOR3_STAMPED](header=_header(t_ns, frame_id),
                              vector=T['geometry_msgs/msg/Vector3'](x=x, y=y, z=z))


def joint_state(names: Sequence[str], velocity_rad_s: Sequence[float], t_ns: int) -> Any:
    """
    Build a ``sensor_msgs/JointState`` carrying wheel speeds.

    :param names: wheel names
    :param velocity_rad_s: wheel speeds [rad/s], one per name
    :param t_ns: header stamp [ns] (0: the node takes the receive time)
    :return: the message (no position, no effort)
    """
    return TYPESTORE.types[JOINT_STATE](
        header=_header(t_ns), name=[str(s) for s in names], position=np.zeros(0),
        velocity=np.asarray(velocity_rad_s, dtype=np.float64).copy(), effort=np.zeros(0))


def float64_array(data: Sequence[float], label: Optional[str] = None) -> Any:
    """
    Build a ``std_msgs/Float64MultiArray``.

    :param data: the values
    :param label: given, the layout gets one dimension of that label, size and stride the
        number of values (as the node's ``allocation_status``, label ``'status'``)
    :return: the message
    """
    T = TYPESTORE.types
    values = np.asarray(data, dtype=np.float64).copy()
    dims = []
    if label is not None:
        dims = [T['std_msgs/msg/MultiArrayDimension'](
            label=label, size=values.size, stride=values.size)]
    return T[FLOAT64_ARRAY](layout=T['std_msgs/msg/MultiArrayLayout'](dim=dims, data_offset=0),
                            data=values)


def joint_state_of(fields: Tuple[Sequence[str], Sequence[float], Sequence[float],
                                 Sequence[float]], t_ns: int, frame_id: str = '') -> Any:
    """
    Build a ``sensor_msgs/JointState`` from the fields a runtime record gives.

    E.g. :meth:`CommandOutput.joint_state_fields` (``wheel_commands``),
    :meth:`StatusOutput.fields_joint_state` (``allocation_fields``) and
    :meth:`StatusOutput.wheel_status_fields` (``wheel_status``): the record decides what goes
    in which field, this only copies them.

    :param fields: (name, position, velocity, effort)
    :param t_ns: header stamp [ns]
    :param frame_id: header frame
    :return: the message
    """
    names, position, velocity, effort = fields

    def arr(x: Sequence[float]) -> np.ndarray:
        return np.asarray(x, dtype=np.float64).reshape(-1).copy()

    return TYPESTORE.types[JOINT_STATE](
        header=_header(t_ns, frame_id), name=[str(n) for n in names], position=arr(position),
        velocity=arr(velocity), effort=arr(effort))


def string(text: str) -> Any:
    """
    Build a ``std_msgs/String`` (e.g. the node's ``~/config``).

    :param text: the text
    :return: the message
    """
    return TYPESTORE.types[STRING](data=str(text))


def values_of(msgtype: str, msg: Any) -> Tuple[np.ndarray, List[str]]:
    """
    Flatten an output message into numbers with a name for each, for comparisons.

    ``Float64MultiArray``: ``data`` (names ``[0]``, ``[1]``, ...); ``JointState``: the
    non-empty ones of position, velocity and effort, named ``<field>.<joint name>``;
    ``Vector3Stamped``: x, y, z.

    :param msgtype: the message type name
    :param msg: the decoded message
    :return: (values, their names)
    :raises MessageError: not one of those types
    """
    if msgtype == FLOAT64_ARRAY:
        data = np.asarray(msg.data, dtype=float)
        return data, [f'[{k}]' for k in range(data.size)]
    if msgtype == JOINT_STATE:
        parts, names = [], []
        for field in ('position', 'velocity', 'effort'):
            v = np.asarray(getattr(msg, field), dtype=float)
            if v.size:
                parts.append(v)
                names += [f'{field}.{n}' for n in list(msg.name)[:v.size]]
                names += [f'{field}[{k}]' for k in range(len(msg.name), v.size)]
        return (np.concatenate(parts) if parts else np.zeros(0)), names
    if msgtype == VECTOR3_STAMPED:
        v = msg.vector
        return np.array([v.x, v.y, v.z], dtype=float), ['x', 'y', 'z']
    raise MessageError(f'no numbers to compare in a {msgtype}')


def uint8_array(data: Sequence[int]) -> Any:
    """
    Build a ``std_msgs/UInt8MultiArray`` (e.g. for ``wheel_enabled``).

    :param data: the values, 0..255
    :return: the message
    """
    T = TYPESTORE.types
    return T[UINT8_ARRAY](layout=T['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0),
                          data=np.asarray(data, dtype=np.uint8).copy())


def clock(t_ns: int) -> Any:
    """
    Build a ``rosgraph_msgs/Clock``.

    :param t_ns: the time [ns]
    :return: the message
    """
    return TYPESTORE.types[CLOCK](clock=time_msg(t_ns))


def diagnostic_array(level: str, name: str, message: str, hardware_id: str,
                     values: Dict[str, str], t_ns: int) -> Any:
    """
    Build a ``diagnostic_msgs/DiagnosticArray`` with one status.

    :param level: ``'OK'``, ``'WARN'`` or ``'ERROR'``
    :param name: status name
    :param message: status message
    :param hardware_id: status hardware id
    :param values: key-value pairs, in order
    :param t_ns: header stamp [ns]
    :return: the message
    """
    T = TYPESTORE.types
    kv = [T['diagnostic_msgs/msg/KeyValue'](key=k, value=v) for k, v in values.items()]
    st = T['diagnostic_msgs/msg/DiagnosticStatus'](
        level=_LEVEL[level], name=name, message=message, hardware_id=hardware_id, values=kv)
    return T[DIAGNOSTIC_ARRAY](header=_header(t_ns), status=[st])
