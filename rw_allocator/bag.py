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
rosbag2 bags without ROS: reading, writing and offline replay through the allocation step.

Bags are real rosbag2 directories (``metadata.yaml`` plus one ``.mcap`` or ``.db3`` file,
format version 9) read and written with `rosbags`_, so ``ros2 bag info``, Foxglove and
PlotJuggler open them. This module imports neither rclpy nor any ``*_msgs`` package:
:func:`replay` needs no DDS. Messages are the Kilted type store's (``Stores.ROS2_KILTED``).

Offline replay (:func:`replay`) feeds every allocator input of a bag, in log-time order, to
:class:`OfflineAllocator`, which applies the node's input rules with the log time as the
receive time (the node's clock): header stamps checked against ``stamp_tolerance`` (zero
stamp = receive time), tach age = command time - tach time (the ``wheel_speeds`` header stamp
when non-zero, else its log time), feed-forward timeout, ``wheel_enabled`` as a parameter
change, the momentum-mode control timer and the diagnostics timer on log time. Each command
then goes through the same :meth:`AllocationStep.step` the node calls, and the outputs are
written with the log time of what produced them.

The output bag is written into a hidden temporary directory beside the destination and
renamed into place only when complete: a failed or interrupted replay (or ``record``) leaves
no bag that looks complete.

.. _rosbags: https://gitlab.com/ternaris/rosbags
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
import os
from pathlib import Path
import shutil
import struct
import tempfile
from typing import Any, Callable, Dict, Iterable, Iterator, List, Optional, Sequence, Tuple

import numpy as np
from rosbags.interfaces import MessageDefinitionFormat, Qos
from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores
from rw_allocator.core.inputs import InputRules
from rw_allocator.core.inputs import stamp_ns, vector_of  # noqa: F401 (part of this API)
from rw_allocator.core.params import AllocatorConfig, config_from_parameters
from rw_allocator.core.status import status_fields

#: The message types of ROS 2 Kilted (what the rclpy wheels of the venv are).
TYPESTORE = get_typestore(Stores.ROS2_KILTED)

VECTOR3_STAMPED = 'geometry_msgs/msg/Vector3Stamped'
JOINT_STATE = 'sensor_msgs/msg/JointState'
FLOAT64_ARRAY = 'std_msgs/msg/Float64MultiArray'
UINT8_ARRAY = 'std_msgs/msg/UInt8MultiArray'
PARAMETER_EVENT = 'rcl_interfaces/msg/ParameterEvent'
DIAGNOSTIC_ARRAY = 'diagnostic_msgs/msg/DiagnosticArray'
CLOCK = 'rosgraph_msgs/msg/Clock'

#: Topics the node subscribes to (relative to its namespace) and their types.
INPUT_TOPICS = {
    'torque_command': VECTOR3_STAMPED,
    'momentum_command': VECTOR3_STAMPED,
    'torque_feedforward': VECTOR3_STAMPED,
    'wheel_speeds': JOINT_STATE,
    'wheel_speeds_array': FLOAT64_ARRAY,
    'wheel_enabled': UINT8_ARRAY,
}

#: Topics the node publishes (relative to its namespace, except ``/diagnostics``).
OUTPUT_TOPICS = {
    'wheel_torque_commands': FLOAT64_ARRAY,
    'wheel_speed_commands': FLOAT64_ARRAY,
    'allocation_status': FLOAT64_ARRAY,
    '/diagnostics': DIAGNOSTIC_ARRAY,
}

#: Output topics that ``--compare`` compares, in print order.
COMPARED_TOPICS = ('wheel_torque_commands', 'wheel_speed_commands', 'allocation_status')

#: Storage plugins a bag can be written with.
STORAGES = ('mcap', 'sqlite3')
_PLUGINS = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}

#: rosbag2 metadata version written (Kilted's).
BAG_VERSION = 9

#: Trailing bytes tolerated after a CDR message: rclpy's (Fast CDR's) serializer pads the end
#: of a message whose last field is an empty sequence (JointState with no ``effort``, an empty
#: Float64MultiArray) by up to 8 bytes; rosbags' own check allows only 3.
CDR_TRAILING_PADDING = 8

#: Status diagnostic levels by name (diagnostic_msgs/DiagnosticStatus).
_LEVEL = {'OK': 0, 'WARN': 1, 'ERROR': 2}

_NS = 1_000_000_000


class BagError(Exception):
    """A bag cannot be read, written or replayed; the message says why, on one line."""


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
            OverflowError, MemoryError) as exc:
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


def float64_array(data: Sequence[float], labels: Optional[Sequence[str]] = None) -> Any:
    """
    Build a ``std_msgs/Float64MultiArray``.

    :param data: the values
    :param labels: field names; given, the layout gets one dimension labelled with them,
        comma-separated (as the node's ``allocation_status``)
    :return: the message
    """
    T = TYPESTORE.types
    values = np.asarray(data, dtype=np.float64).copy()
    dims = []
    if labels is not None:
        dims = [T['std_msgs/msg/MultiArrayDimension'](
            label=','.join(labels), size=len(labels), stride=len(labels))]
    return T[FLOAT64_ARRAY](layout=T['std_msgs/msg/MultiArrayLayout'](dim=dims, data_offset=0),
                            data=values)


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


# ---------------------------------------------------------------------- reading
def open_bag(path: os.PathLike) -> Reader:
    """
    Open a rosbag2 bag for reading, with a clear error when it cannot be.

    :param path: the bag directory (or a single ``.mcap`` / ``.db3`` file)
    :return: the open reader (close it when done)
    :raises BagError: missing, not a bag, unreadable metadata or storage
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'bag not found: {p}')
    if p.is_dir() and not (p / 'metadata.yaml').exists():
        raise BagError(f'{p} is not a rosbag2 bag: it has no metadata.yaml (an unfinished '
                       f'recording, or not a bag)')
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:                    # ReaderError, OSError, storage errors
        raise BagError(f'cannot read bag {p}: {_why(exc)}') from None
    return reader


def _why(exc: BaseException) -> str:
    text = str(exc).strip().rstrip('.')
    return f'{type(exc).__name__}: {text}' if not text or type(exc).__name__ not in (
        'ReaderError', 'WriterError', 'BagError') else text


def _norm_topic(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


def normalize_namespace(namespace: str) -> str:
    """
    Normalize a node namespace: ``''``, ``'/'`` -> ``''``; ``'sat1'``, ``'/sat1/'`` -> ``'/sat1'``.

    :param namespace: the namespace the node ran in
    :return: the prefix of its relative topics
    """
    ns = (namespace or '').strip().strip('/')
    return '/' + ns if ns else ''


def iter_messages(reader: Reader, connections=()) -> Iterator[Tuple[Any, int, bytes]]:
    """
    Iterate a bag's messages in log-time order.

    :param reader: an open reader
    :param connections: only these connections (default: all)
    :return: iterator of (connection, log time [ns], raw bytes)
    :raises BagError: the storage is corrupted, or its messages are out of log-time order
    """
    last = -1
    it = reader.messages(connections=list(connections))
    while True:
        try:
            conn, t, raw = next(it)
        except StopIteration:
            return
        except Exception as exc:                # a corrupted storage file
            raise BagError(f'cannot read the messages of {reader.path}: {_why(exc)}') from None
        if t < last:
            raise BagError(f'{reader.path}: messages are not in log-time order ({conn.topic} '
                           f'at {t} ns after {last} ns); convert the bag into one file first')
        last = t
        yield conn, t, bytes(raw)


#: The node creates its subscriptions in this order, and its executor serves ready ones in
#: creation order: inputs stamped at the same time are handled in this order.
NODE_ORDER = {'parameter_events': 9, 'wheel_speeds': 0, 'wheel_speeds_array': 1,
              'torque_feedforward': 2, 'torque_command': 3, 'momentum_command': 4,
              'wheel_enabled': 5}

#: Inputs whose header stamp orders them (a recorder's log time says when the recorder got
#: a message, which across topics need not be the order the sender meant).
STAMPED_ROLES = ('wheel_speeds', 'torque_feedforward', 'torque_command', 'momentum_command',
                 'parameter_events')

#: How far a message's log time may lag its stamp and still be reordered [ns] (a recorder
#: that falls behind a simulation running faster than real time logs late).
REORDER_WINDOW_NS = 10_000_000_000


def _cdr_stamp(raw: bytes) -> int:
    """Header stamp [ns] of a message whose first field is std_msgs/Header (0 if unreadable)."""
    try:
        sec, nsec = struct.unpack_from('<iI' if raw[1] else '>iI', raw, 4)
    except (struct.error, IndexError):
        return 0
    return sec * 1_000_000_000 + nsec


def _node_order(messages: Iterator[Tuple[Any, int, bytes]], roles: Dict[int, str],
                tolerance_ns: int = 0) -> Iterator[Tuple[Any, int, bytes, int]]:
    """
    Hand the allocator its inputs in the order their senders meant.

    A stamped input (see :data:`STAMPED_ROLES`) counts at its header stamp, anything else at
    its log time; ties go in the node's subscription order (tach before command). So each
    command meets the wheel speeds stamped at or before it even where the recorder logged the
    speeds later (two topics, no order between them), and is handled at its stamp, as a
    node that keeps up would. A stamp later than the log time plus ``tolerance_ns`` does not
    count (the message is handled at its log time, where the node's future-stamp check sees
    it). Yields (connection, log time, raw, handling time) through a reorder window of
    :data:`REORDER_WINDOW_NS`.
    """
    import heapq
    heap: List[Tuple[int, int, int, Tuple[Any, int, bytes]]] = []
    seq = 0
    for item in messages:
        conn, t, raw = item
        role = roles.get(conn.id)
        eff = t
        if role in STAMPED_ROLES:
            stamp = _cdr_stamp(raw)
            if 0 < stamp <= t + tolerance_ns and stamp > t - REORDER_WINDOW_NS:
                eff = stamp
        heapq.heappush(heap, (eff, NODE_ORDER.get(role, -2), seq, item))
        seq += 1
        while heap and heap[0][0] + REORDER_WINDOW_NS <= t:
            eff, _, _, (conn, t_log, raw) = heapq.heappop(heap)
            yield conn, t_log, raw, eff
    while heap:
        eff, _, _, (conn, t_log, raw) = heapq.heappop(heap)
        yield conn, t_log, raw, eff


# ---------------------------------------------------------------------- writing
class BagWriter:
    """
    Write a rosbag2 bag atomically: into a hidden directory, renamed into place on commit.

    Use as a context manager: leaving the block normally commits (closes the storage, writes
    ``metadata.yaml`` and renames the bag into place); leaving it by an exception aborts and
    removes everything written. Not thread-safe: the sqlite3 storage must be written from
    the thread that created the writer.
    """

    def __init__(self, path: os.PathLike, storage: str = 'mcap'):
        """
        Create the hidden temporary bag beside ``path``.

        :param path: the bag directory to create; must not exist
        :param storage: ``'mcap'`` or ``'sqlite3'``
        :raises BagError: ``path`` exists, its parent directory is missing, unknown storage
        """
        self.path = Path(path)
        if storage not in STORAGES:
            raise BagError(f"storage must be 'mcap' or 'sqlite3', got {storage!r}")
        if self.path.exists() or self.path.is_symlink():
            raise BagError(f'{self.path} exists already, not overwriting it')
        parent = self.path.parent
        if not parent.is_dir():
            raise BagError(f'directory {parent} does not exist (for {self.path})')
        self.storage = storage
        self.counts: Dict[str, int] = {}
        self._connections: Dict[Tuple[str, str], Any] = {}
        self._custom: Dict[str, str] = {}
        try:
            self._tmp = Path(tempfile.mkdtemp(prefix=f'.{self.path.name}.', suffix='.partial',
                                              dir=parent))
        except OSError as exc:
            raise BagError(f'cannot write in {parent}: {exc}') from None
        self._writer: Optional[Writer] = Writer(self._tmp / self.path.name,
                                                version=BAG_VERSION,
                                                storage_plugin=_PLUGINS[storage])
        try:
            self._writer.open()
        except Exception as exc:
            self._writer = None
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise BagError(f'cannot create bag {self.path}: {_why(exc)}') from None

    def add_topic(self, topic: str, msgtype: str, *, msgdef: Optional[str] = None,
                  digest: Optional[str] = None, qos: Sequence[Qos] = ()) -> Any:
        """
        Register a topic (once per topic and type; later calls return the same connection).

        :param topic: topic name
        :param msgtype: message type name
        :param msgdef: message definition text (default: from the type store)
        :param digest: RIHS01 type hash (default: from the type store)
        :param qos: offered QoS profiles to record with it
        :return: the connection
        :raises BagError: a type the type store lacks, without a definition
        """
        key = (topic, msgtype)
        if key in self._connections:
            return self._connections[key]
        assert self._writer is not None, 'the bag was committed or aborted'
        if not msgdef or not digest:
            if not known_type(msgtype):
                raise BagError(f'cannot write {topic}: type {msgtype} is not in the Kilted '
                               f'type store and no message definition was given')
            msgdef, digest = None, None
        conn = self._writer.add_connection(topic, msgtype, typestore=TYPESTORE, msgdef=msgdef,
                                           rihs01=digest, offered_qos_profiles=list(qos))
        self._connections[key] = conn
        self.counts.setdefault(topic, 0)
        return conn

    def write(self, topic: str, msgtype: str, t_ns: int, data: bytes) -> None:
        """
        Write one serialized message (its topic must have been added, or be in the store).

        :param topic: topic name
        :param msgtype: message type name
        :param t_ns: log time [ns]
        :param data: CDR bytes
        """
        conn = self._connections.get((topic, msgtype)) or self.add_topic(topic, msgtype)
        self._writer.write(conn, int(t_ns), data)
        self.counts[topic] += 1

    def write_msg(self, topic: str, msgtype: str, t_ns: int, msg: Any) -> None:
        """
        Serialize and write one rosbags message object.

        :param topic: topic name
        :param msgtype: message type name
        :param t_ns: log time [ns]
        :param msg: the message
        """
        self.write(topic, msgtype, t_ns, serialize(msg, msgtype))

    def set_custom_data(self, key: str, value: str) -> None:
        """
        Store a key-value pair in the bag's metadata (``custom_data``).

        :param key: key
        :param value: text
        """
        self._custom[key] = str(value)

    def commit(self) -> Path:
        """
        Finish the bag: close the storage, write ``metadata.yaml``, rename it into place.

        :return: the bag's path
        :raises BagError: the bag cannot be finished (it is removed)
        """
        writer, self._writer = self._writer, None
        if writer is None:
            return self.path
        try:
            for k, v in self._custom.items():
                writer.set_custom_data(k, v)
            writer.close()
            if self.path.exists():
                raise BagError(f'{self.path} appeared while writing, not overwriting it')
            os.rename(self._tmp / self.path.name, self.path)
        except BagError:
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise
        except Exception as exc:
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise BagError(f'cannot finish bag {self.path}: {_why(exc)}') from None
        shutil.rmtree(self._tmp, ignore_errors=True)
        return self.path

    def abort(self) -> None:
        """Discard everything written; nothing is left at ``path``."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.abort()
            except Exception:                   # the directory goes anyway
                pass
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self) -> 'BagWriter':
        """Return the writer."""
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        """Commit on normal exit, abort on an exception (which propagates)."""
        if exc_type is None:
            self.commit()
        else:
            self.abort()
        return False


def write_inputs_bag(path: os.PathLike, wheel_names: Sequence[str], *,
                     speeds_t_ns: Sequence[int], wheel_speeds_rad_s: np.ndarray,
                     torque_t_ns: Sequence[int], torque_B: np.ndarray,
                     storage: str = 'mcap', namespace: str = '',
                     stamped: bool = True) -> Path:
    """
    Write allocator inputs into a bag: ``wheel_speeds`` and ``torque_command`` series.

    For example the tachometer readings and controller commands of a simulation, or a
    synthetic test sequence. Each message's header stamp is its log time (``stamped``) or 0.

    :param path: the bag to create
    :param wheel_names: the wheels, in configured order
    :param speeds_t_ns: log times of the wheel speed readings [ns], (m,)
    :param wheel_speeds_rad_s: wheel speeds [rad/s], (m, n)
    :param torque_t_ns: log times of the torque commands [ns], (k,)
    :param torque_B: torque on the body [N m], (k, 3)
    :param storage: ``'mcap'`` or ``'sqlite3'``
    :param namespace: the node's namespace
    :param stamped: stamp the headers with the log times (else zero stamps)
    :return: the bag's path
    """
    ns = normalize_namespace(namespace)
    speeds = np.asarray(wheel_speeds_rad_s, dtype=float)
    torques = np.asarray(torque_B, dtype=float)
    events = [(int(t), 0, k) for k, t in enumerate(speeds_t_ns)]
    events += [(int(t), 1, k) for k, t in enumerate(torque_t_ns)]
    events.sort()
    qos = [default_qos()]
    with BagWriter(path, storage) as w:
        w.add_topic(ns + '/wheel_speeds', JOINT_STATE, qos=qos)
        w.add_topic(ns + '/torque_command', VECTOR3_STAMPED, qos=qos)
        for t, kind, k in events:
            stamp = t if stamped else 0
            if kind == 0:
                w.write_msg(ns + '/wheel_speeds', JOINT_STATE, t,
                            joint_state(wheel_names, speeds[k], stamp))
            else:
                w.write_msg(ns + '/torque_command', VECTOR3_STAMPED, t,
                            vector3_stamped(torques[k], stamp))
    return Path(path)


# ---------------------------------------------------------------------- the node's rules
@dataclass
class Output:
    """One message the allocator publishes."""

    topic: str        #: key of :data:`OUTPUT_TOPICS` (relative name or ``/diagnostics``)
    t_ns: int         #: log time [ns]
    msg: Any          #: the rosbags message
    values: Optional[np.ndarray] = None   #: the data of a Float64MultiArray


class OfflineAllocator(InputRules):
    """
    The node's input rules (:class:`rw_allocator.core.inputs.InputRules`) on log time.

    The same class the node runs; here each output becomes the rosbags message the node would
    publish, collected as :class:`Output` records.
    """

    def emit_commands(self, now: int, u: np.ndarray) -> None:
        """Collect ``wheel_torque_commands``."""
        u = np.array(u, dtype=float)
        self._out.append(Output('wheel_torque_commands', now, float64_array(u), u))

    def emit_speed_commands(self, now: int, w: np.ndarray) -> None:
        """Collect ``wheel_speed_commands``."""
        w = np.array(w, dtype=float)
        self._out.append(Output('wheel_speed_commands', now, float64_array(w), w))

    def emit_status(self, now: int, values: List[float]) -> None:
        """Collect ``allocation_status`` with its labelled layout."""
        s = np.array(values, dtype=float)
        self._out.append(Output('allocation_status', now,
                                float64_array(s, self.status_labels()), s))

    def emit_diagnostics(self, now: int, level: str, message: str,
                         kv: Dict[str, str]) -> None:
        """Collect the ``/diagnostics`` array."""
        self._out.append(Output('/diagnostics', now, diagnostic_array(
            level, 'rw_allocator: allocation', message, self.config.config_id, kv, now)))


# ---------------------------------------------------------------------- replay
@dataclass
class CompareRow:
    """How the replayed messages of one topic differ from those recorded in the input."""

    topic: str                    #: the topic
    recorded: int                 #: messages recorded in the input bag
    replayed: int                 #: messages the replay produced
    matched: int                  #: pairs compared
    max_abs_diff: float           #: largest |replayed - recorded| over matched pairs (nan: none)
    at_s: float                   #: its log time, from the bag start [s] (nan: none)
    where: str                    #: its element (wheel name or status field)
    method: str                   #: 'order' (equal counts) or 'time' (nearest earlier)
    unit: str = ''                #: unit of the values
    skipped: Tuple[str, ...] = ()     #: elements left out (e.g. the clock-dependent tach_age)


@dataclass
class ReplayResult:
    """What :func:`replay` did."""

    input_path: Path
    output_path: Optional[Path]
    config_id: str
    law: str
    storage: str
    namespace: str
    start_ns: int                                  #: log time of the input's first message
    torque_steps: int = 0                          #: torque commands allocated
    momentum_steps: int = 0                        #: momentum-mode control ticks
    counts: Dict[str, int] = field(default_factory=dict)   #: messages written per topic
    warnings: List[str] = field(default_factory=list)
    rejected: Dict[str, int] = field(default_factory=dict)  #: rejected inputs by kind
    undecodable: Dict[str, int] = field(default_factory=dict)   #: skipped messages per topic
    compare: List[CompareRow] = field(default_factory=list)
    #: the replayed outputs: {relative topic: (log times [ns] (k,), values (k, m))}
    outputs: Dict[str, Tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    @property
    def wheel_torques(self) -> np.ndarray:
        """Return the replayed wheel torque commands [N m], (k, n)."""
        return self.outputs['wheel_torque_commands'][1]


def _stack(rows: List[Tuple[int, np.ndarray]]) -> Tuple[np.ndarray, np.ndarray]:
    if not rows:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 0))
    t = np.array([r[0] for r in rows], dtype=np.int64)
    width = max(r[1].size for r in rows)
    vals = np.full((len(rows), width), np.nan)
    for k, (_, v) in enumerate(rows):
        vals[k, :v.size] = v
    return t, vals


def _match(rec_t: np.ndarray, new_t: np.ndarray) -> Tuple[List[Tuple[int, int]], str]:
    """Pair recorded with replayed messages: by order if counts agree, else by time."""
    if rec_t.size == new_t.size:
        return [(k, k) for k in range(rec_t.size)], 'order'
    pairs = []
    j = -1
    last = -1
    for i, t in enumerate(rec_t):
        while j + 1 < new_t.size and new_t[j + 1] <= t:
            j += 1
        if j > last:
            pairs.append((i, j))
            last = j
    return pairs, 'time'


def compare_outputs(recorded: Dict[str, List[Tuple[int, np.ndarray]]],
                    replayed: Dict[str, Tuple[np.ndarray, np.ndarray]],
                    names: Sequence[str], topic_prefix: str, start_ns: int,
                    recorded_labels: Optional[Dict[str, Sequence[str]]] = None
                    ) -> List[CompareRow]:
    """
    Compare replayed outputs with the ones recorded in the input bag, per topic.

    Messages pair up by order when both have as many, else each recorded message pairs with
    the latest replayed one at or before its log time (a recorder logs a command after the
    node received its input). ``allocation_status`` values pair up by their layout label, so
    a recording of a node version with other status fields compares on the common ones;
    ``tach_age`` is left out (it depends on the live clock).

    :param recorded: {relative topic: [(log time [ns], values)]} from the input bag
    :param replayed: {relative topic: (log times, values)} from the replay
    :param names: wheel names (elements of the wheel topics)
    :param topic_prefix: namespace prefix of the topics (for the row names)
    :param start_ns: bag start [ns] (times are reported from it)
    :param recorded_labels: {relative topic: field names} of the recorded messages' layout
    :return: one row per compared topic
    """
    rows = []
    for topic in COMPARED_TOPICS:
        rec_t, rec_v = _stack(recorded.get(topic, []))
        new_t, new_v = replayed.get(topic, (np.zeros(0, dtype=np.int64), np.zeros((0, 0))))
        pairs, method = _match(rec_t, new_t)
        labels = list(status_fields(names) if topic == 'allocation_status' else names)
        unit = {'wheel_torque_commands': 'N m', 'wheel_speed_commands': 'rad/s'}.get(topic, '')
        skipped: List[str] = []
        best, at, where = math.nan, math.nan, ''
        if pairs:
            i_idx = np.array([p[0] for p in pairs])
            j_idx = np.array([p[1] for p in pairs])
            a, b = rec_v[i_idx], new_v[j_idx]
            rec_labels = list((recorded_labels or {}).get(topic) or ())
            if topic == 'allocation_status' and len(rec_labels) == a.shape[1]:
                common = [f for f in labels if f in rec_labels and f != 'tach_age']
                skipped = ['tach_age']
                only = len(set(labels) ^ set(rec_labels))
                if only:
                    skipped.append(f'{only} field(s) not in both')
                a = a[:, [rec_labels.index(f) for f in common]]
                b = b[:, [labels.index(f) for f in common]]
                labels = common
            width = max(a.shape[1], b.shape[1])
            a = np.pad(a, ((0, 0), (0, width - a.shape[1])), constant_values=np.nan)
            b = np.pad(b, ((0, 0), (0, width - b.shape[1])), constant_values=np.nan)
            d = np.abs(a - b)
            d[np.isnan(a) & np.isnan(b)] = 0.0
            d[np.isnan(d)] = np.inf             # a missing element is a difference
            if topic == 'allocation_status' and 'tach_age' in labels:
                d[:, labels.index('tach_age')] = 0.0
                skipped = ['tach_age']
            k, e = np.unravel_index(int(np.argmax(d)), d.shape)
            best = float(d[k, e])
            at = (int(rec_t[i_idx[k]]) - start_ns) * 1e-9
            where = labels[e] if e < len(labels) else f'[{e}]'
        rows.append(CompareRow(topic_prefix + '/' + topic, int(rec_t.size), int(new_t.size),
                               len(pairs), best, at, where, method, unit, tuple(skipped)))
    return rows


def format_compare(rows: Sequence[CompareRow], input_path: Path) -> str:
    """
    Format the ``--compare`` table.

    :param rows: from :func:`compare_outputs`
    :param input_path: the input bag (named in the title)
    :return: the text
    """
    width = max(len('topic'), *(len(r.topic) for r in rows))
    lines = [f'compare with the commands recorded in {input_path}:',
             f'  {"topic":<{width}}  {"recorded":>8}  {"replayed":>8}  {"matched":>7}  '
             f'{"max |diff|":>10}  {"at [s]":>9}  where']
    for r in rows:
        if not (r.recorded or r.replayed):
            continue
        if r.matched:
            diff = f'{r.max_abs_diff:10.3e}'
            exact = r.max_abs_diff == 0.0
            at = f'{"-":>9}' if exact else f'{r.at_s:9.3f}'
            where = 'identical' if exact else r.where + (f' [{r.unit}]' if r.unit else '')
            if r.method == 'time':
                where += ', matched by time'
            if r.skipped:
                where += f' ({", ".join(r.skipped)} not compared)'
        else:
            diff, at = f'{"-":>10}', f'{"-":>9}'
            where = 'nothing recorded' if not r.recorded else 'nothing replayed'
        lines.append(f'  {r.topic:<{width}}  {r.recorded:>8}  {r.replayed:>8}  {r.matched:>7}  '
                     f'{diff}  {at}  {where}')
    return '\n'.join(lines)


_HANDLERS: Dict[str, Callable[[OfflineAllocator, int, Any], List[Output]]] = {
    'torque_command': OfflineAllocator.on_torque,
    'momentum_command': OfflineAllocator.on_momentum,
    'torque_feedforward': OfflineAllocator.on_feedforward,
    'wheel_speeds': OfflineAllocator.on_joint_state,
    'wheel_speeds_array': OfflineAllocator.on_speed_array,
    'wheel_enabled': OfflineAllocator.on_wheel_enabled,
    'parameter_events': OfflineAllocator.on_parameter_event,
}


def load_replay_config(params_file: Optional[os.PathLike] = None, law: Optional[str] = None,
                       blend_k: Optional[float] = None) -> AllocatorConfig:
    """
    Build the configuration of a replay: a parameter file with optional overrides.

    :param params_file: ROS 2 parameter file of the node (default: the parameter defaults,
        as a node started without one)
    :param law: ``allocation_law`` override
    :param blend_k: ``blend_k`` override
    :return: the configuration
    :raises ValueError: as ``load_params_file`` / ``config_from_parameters``
    """
    from rw_allocator.core.config import load_params_file
    values: Dict[str, Any] = {} if params_file is None else load_params_file(params_file)
    if law is not None:
        values['allocation_law'] = law
    if blend_k is not None:
        values['blend_k'] = float(blend_k)
    try:
        return config_from_parameters(values)
    except ValueError as exc:
        where = f'{params_file}: ' if params_file is not None else ''
        raise ValueError(f'{where}{exc}') from None


def replay(input_path: os.PathLike, output_path: Optional[os.PathLike],
           config: AllocatorConfig, *, namespace: str = '', storage: Optional[str] = None,
           compare: bool = False, strict: bool = False, keep_recorded: bool = False,
           warn: Optional[Callable[[str], None]] = None) -> ReplayResult:
    """
    Re-allocate every command of a bag offline and write the inputs and new outputs.

    Every message on an allocator input topic (``<namespace>/torque_command``, ...) and the
    allocator's own ``/parameter_events`` go through :class:`OfflineAllocator` (the node's
    rules, the same :meth:`AllocationStep.step`), in the order of :func:`_node_order`: at
    their header stamps, tach before command. The output bag gets every input-bag topic except the
    allocator's outputs, copied unchanged, plus the replayed ``wheel_torque_commands``,
    ``wheel_speed_commands`` (momentum mode), ``allocation_status`` and ``/diagnostics``, at
    the log times of the inputs (or timer ticks) that produced them.

    :param input_path: the bag to replay
    :param output_path: the bag to create (None: replay and compare only, write nothing)
    :param config: the allocator configuration
    :param namespace: the node's namespace in the bag (``'/sat1'``: ``/sat1/torque_command``)
    :param storage: ``'mcap'`` or ``'sqlite3'`` (default: the input's)
    :param compare: compare the replayed outputs with those recorded in the input
    :param strict: treat warnings about the bag (undecodable messages, dropped topics) as
        errors
    :param keep_recorded: keep the input's recorded outputs, renamed ``/recorded<topic>``
    :param warn: called with each warning as it arises (they are also in the result)
    :return: what was done
    :raises BagError: unreadable bag, no command topic, an allocator topic of the wrong
        type, an existing output, or (``strict``) any warning; no output bag is left
    """
    src = Path(input_path)
    dst = None if output_path is None else Path(output_path)
    if dst is not None and (dst.exists() or dst.is_symlink()):
        raise BagError(f'{dst} exists already, not overwriting it')
    if dst is not None and src.exists() and dst.resolve() == src.resolve():
        raise BagError('the output bag must differ from the input bag')
    ns = normalize_namespace(namespace)
    warnings: List[str] = []

    def warning(text: str, bag_problem: bool = True) -> None:
        if strict and bag_problem:
            raise BagError(text + ' (--strict)')
        warnings.append(text)
        if warn is not None:
            warn(text)

    reader = open_bag(src)
    try:
        conns = list(reader.connections)
        storage = storage or _storage_of(reader, src)
        roles: Dict[int, str] = {}
        recorded_conns: Dict[int, str] = {}
        copied = []
        topics_seen = sorted({_norm_topic(c.topic) for c in conns})
        for c in conns:
            topic = _norm_topic(c.topic)
            rel = _relative(topic, ns)
            if topic == '/parameter_events' and c.msgtype == PARAMETER_EVENT:
                roles[c.id] = 'parameter_events'      # the allocator's own changes
            if rel in INPUT_TOPICS:
                if c.msgtype != INPUT_TOPICS[rel]:
                    raise BagError(f'{topic} has type {c.msgtype}, the allocator expects '
                                   f'{INPUT_TOPICS[rel]}')
                roles[c.id] = rel
            if rel in OUTPUT_TOPICS or topic == '/diagnostics':
                key = '/diagnostics' if topic == '/diagnostics' else rel
                recorded_conns[c.id] = key
                if keep_recorded:
                    copied.append((c, '/recorded' + topic))
                continue
            copied.append((c, topic))
        present = set(roles.values())
        if not present & {'torque_command', 'momentum_command'}:
            raise BagError(
                f'nothing to replay: {src} has no {ns}/torque_command or {ns}/momentum_command '
                f'(topics: {", ".join(topics_seen) or "none"})'
                + ('; give the node namespace with --namespace' if topics_seen else ''))
        if not present & {'wheel_speeds', 'wheel_speeds_array'}:
            warning(f'no wheel speeds in {src} (neither {ns}/wheel_speeds nor '
                    f'{ns}/wheel_speeds_array): every command is allocated without null-space '
                    f'feedback, as the node does without tachometer data')
        start = reader.start_time if reader.message_count else 0
        result = ReplayResult(src, dst, config.config_id, config.law, storage, ns or '/',
                              start, warnings=warnings)
        writer = BagWriter(dst, storage) if dst is not None else None
        try:
            _replay_into(reader, writer, config, ns, roles, recorded_conns, copied, result,
                         warning, compare)
            if writer is not None:
                writer.set_custom_data('rw_allocator.replay_of', str(src))
                writer.set_custom_data('rw_allocator.config_id', config.config_id)
                writer.set_custom_data('rw_allocator.allocation_law', config.law)
                result.counts = dict(writer.counts)
                writer.commit()
        except BaseException:
            if writer is not None:
                writer.abort()
            raise
    finally:
        reader.close()
    return result


def _storage_of(reader: Reader, path: Path) -> str:
    ident = ''
    meta = path / 'metadata.yaml'
    if meta.exists():
        try:
            import yaml
            doc = yaml.safe_load(meta.read_text(encoding='utf-8'))
            ident = doc['rosbag2_bagfile_information']['storage_identifier']
        except Exception:                       # the reader has accepted the bag already
            ident = ''
    elif path.suffix == '.db3':
        ident = 'sqlite3'
    return ident if ident in STORAGES else 'mcap'


def _relative(topic: str, ns: str) -> str:
    if topic == '/diagnostics':
        return '/diagnostics'
    prefix = ns + '/'
    return topic[len(prefix):] if topic.startswith(prefix) else ''


def _replay_into(reader: Reader, writer: Optional[BagWriter], config: AllocatorConfig,
                 ns: str, roles: Dict[int, str], recorded_conns: Dict[int, str],
                 copied: List[Tuple[Any, str]], result: ReplayResult,
                 warning: Callable[..., None], compare: bool) -> None:
    out_name = {c.id: name for c, name in copied}
    kept: Dict[int, Any] = {}
    if writer is not None:
        for c, name in copied:
            msgdef = c.msgdef.data if c.msgdef.format != MessageDefinitionFormat.NONE else None
            if not msgdef and not known_type(c.msgtype):
                warning(f'{c.topic} ({c.msgtype}) left out of the output: its type is not in '
                        f'the Kilted type store and the bag has no definition of it')
                continue
            if not known_type(c.msgtype):
                warning(f'{c.topic} has type {c.msgtype}, unknown here: copied unchanged')
            try:
                conn = writer.add_topic(name, c.msgtype, msgdef=msgdef, digest=c.digest or None,
                                        qos=c.ext.offered_qos_profiles)
            except BagError as exc:
                warning(f'{c.topic} left out of the output: {exc}')
                continue
            except Exception as exc:            # rosbags WriterError (e.g. a bad definition)
                warning(f'{c.topic} left out of the output: {_why(exc)}')
                continue
            kept[c.id] = conn
        qos = [default_qos(config.qos_depth, config.qos_reliability == 'reliable')]
        for topic, msgtype in OUTPUT_TOPICS.items():
            if topic != 'wheel_speed_commands':
                writer.add_topic(_absolute(topic, ns), msgtype,
                                 qos=[default_qos(10)] if topic == '/diagnostics' else qos)
    node = OfflineAllocator(config, result.start_ns)
    node.node_name = (ns or '') + '/allocator_node'
    recorded: Dict[str, List[Tuple[int, np.ndarray]]] = {t: [] for t in COMPARED_TOPICS}
    labels: Dict[str, List[str]] = {}
    replayed: Dict[str, List[Tuple[int, np.ndarray]]] = {t: [] for t in COMPARED_TOPICS}
    undecodable: Dict[str, int] = {}
    first_bad: Dict[str, str] = {}

    def emit(outputs: Iterable[Output]) -> None:
        for o in outputs:
            if o.values is not None:
                replayed[o.topic].append((o.t_ns, o.values))
            if writer is not None:
                writer.write_msg(_absolute(o.topic, ns), OUTPUT_TOPICS[o.topic], o.t_ns, o.msg)

    last_t = result.start_ns
    tolerance = int(config.values['stamp_tolerance'] * 1e9)
    for c, t_log, raw, t in _node_order(iter_messages(reader), roles, tolerance):
        t = max(t, last_t)                      # reordered: the node's clock never goes back
        last_t = t
        emit(node.advance(t))
        if writer is not None and c.id in out_name and c.id in kept:
            writer.write(out_name[c.id], c.msgtype, t_log, raw)
        role = roles.get(c.id)
        rec = recorded_conns.get(c.id)
        if role is None and not (compare and rec in COMPARED_TOPICS):
            continue
        msgtype = (PARAMETER_EVENT if role == 'parameter_events' else INPUT_TOPICS[role]) if role \
            else OUTPUT_TOPICS[rec]
        try:
            msg = deserialize(raw, msgtype)
        except MessageError as exc:
            topic = _norm_topic(c.topic)
            undecodable[topic] = undecodable.get(topic, 0) + 1
            first_bad.setdefault(topic, f'first at {(t - result.start_ns) * 1e-9:.3f} s: {exc}')
            continue
        if role is not None:
            emit(_HANDLERS[role](node, t, msg))
        elif c.msgtype == FLOAT64_ARRAY:
            recorded[rec].append((t, np.asarray(msg.data, dtype=float)))
            if rec not in labels and msg.layout.dim and msg.layout.dim[0].label:
                labels[rec] = msg.layout.dim[0].label.split(',')
    emit(node.advance(last_t))
    for topic, count in undecodable.items():
        warning(f'skipped {count} undecodable message(s) on {topic} (the node would never '
                f'have received them; copied unchanged into the output): {first_bad[topic]}')
    result.undecodable = undecodable
    result.torque_steps, result.momentum_steps = node.steps
    result.rejected = {k: v for k, v in node.faults.items() if v and k != 'out_of_envelope'}
    if result.rejected:
        text = ', '.join(f'{k} {v}' for k, v in result.rejected.items())
        first = node.rejections[0]
        warning(f'the allocator rejected inputs, as the node would: {text} (first at '
                f'{(first[0] - result.start_ns) * 1e-9:.3f} s: {first[2]})', bag_problem=False)
    result.outputs = {t: _stack(rows) for t, rows in replayed.items()}
    for t in ('wheel_torque_commands', 'wheel_speed_commands', 'allocation_status'):
        times, vals = result.outputs[t]
        if vals.size == 0:
            names = node.config.wheel_names
            width = len(status_fields(names)) if t == 'allocation_status' else len(names)
            result.outputs[t] = (times, np.zeros((0, width)))
    if compare:
        result.compare = compare_outputs(recorded, result.outputs, node.config.wheel_names, ns,
                                         result.start_ns, labels)


def _absolute(topic: str, ns: str) -> str:
    return topic if topic.startswith('/') else f'{ns}/{topic}'


def format_summary(result: ReplayResult) -> str:
    """
    One-paragraph summary of a replay.

    :param result: from :func:`replay`
    :return: the text
    """
    steps = f'{result.torque_steps} torque command(s)'
    if result.momentum_steps:
        steps += f' and {result.momentum_steps} momentum-mode tick(s)'
    where = (f'into {result.output_path} ({result.storage})' if result.output_path is not None
             else '(no output bag)')
    lines = [f'replayed {result.input_path}: allocated {steps} with law {result.law}, wheel '
             f'config {result.config_id}, namespace {result.namespace}, {where}']
    if result.counts:
        lines.append('  wrote ' + ', '.join(f'{t} {n}' for t, n in sorted(result.counts.items())))
    return '\n'.join(lines)
