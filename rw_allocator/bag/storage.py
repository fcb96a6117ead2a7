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
Reading and writing rosbag2 bags (mcap or sqlite3, metadata version 9) without ROS.

:func:`open_bag` and :func:`iter_messages` read a bag in log-time order with one-line errors
(:class:`~rw_allocator.bag.base.BagError`); :class:`BagWriter` writes one; and
:func:`write_inputs_bag` writes a series of allocator inputs (wheel speeds and torque
commands), e.g. from a simulation.

The output bag is written into a hidden temporary directory beside the destination and
renamed into place only when complete and verified: a failed or interrupted replay (or
``record``) leaves no bag that looks complete. Before the rename, :meth:`BagWriter.commit`
seals mcap files with their CRC-32s (:func:`~rw_allocator.bag.integrity.seal_mcap`), stores
per-topic message checksums in ``custom_data``, fsyncs, and reads the whole bag back
(:func:`verify_bag`): every topic must hold what was written, with valid CRCs. sqlite3 has no
CRCs; there the counts and the checksums are the protection.
"""

from __future__ import annotations

import os
from pathlib import Path
import shutil
import tempfile
from typing import Any, Dict, Iterator, Optional, Sequence, Tuple

import numpy as np
from rosbags.interfaces import Qos
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rw_allocator.bag.base import BagError, DamagedBagError, normalize_namespace, STORAGES
from rw_allocator.bag.integrity import (
    audit, DIGEST_KEY, read_facts, read_metadata, seal_mcap, Tally)
from rw_allocator.bag.messages import (
    default_qos, joint_state, known_type, serialize, TYPESTORE, vector3_stamped)
from rw_allocator.runtime.topics import (
    JOINT_STATE, TORQUE_COMMAND, VECTOR3_STAMPED, WHEEL_SPEEDS)

#: rosbag2 metadata version written (Kilted's).
BAG_VERSION = 9

_PLUGINS = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}


# ---------------------------------------------------------------------- reading
def open_bag(path: os.PathLike) -> Reader:
    """
    Open a rosbag2 bag for reading, with a clear error when it cannot be.

    :param path: the bag directory (or a single ``.mcap`` / ``.db3`` file)
    :return: the open reader (close it when done)
    :raises DamagedBagError: it cannot be opened and its mcap file is damaged (truncated,
        CRC mismatch)
    :raises BagError: missing, not a bag, unreadable metadata or storage
    """
    p = Path(path)
    if not p.exists():
        raise BagError(f'bag not found: {p}')
    if p.is_dir() and not (p / 'metadata.yaml').exists():
        raise BagError(f'{p} is not a rosbag2 bag: it has no metadata.yaml (an unfinished '
                       f'recording, or not a bag)')
    if p.is_dir():                              # before rosbags parses it
        try:
            read_metadata(p)
        except ValueError as exc:
            raise BagError(str(exc)) from None
    try:
        reader = Reader(p)
        reader.open()
    except Exception as exc:                    # ReaderError, OSError, storage errors
        damage = [q for c in read_facts(p).mcap for q in c.problems]
        if damage:                              # e.g. truncated: say so, and what rosbags saw
            raise DamagedBagError(p, damage + [f'cannot open it: {why(exc)}'], {}) from None
        raise BagError(f'cannot read bag {p}: {why(exc)}') from None
    return reader


def why(exc: BaseException) -> str:
    """
    Say on one line why rosbags (or the file system) failed, for a :class:`BagError`.

    :param exc: the exception
    :return: its text, prefixed with its type unless it is a rosbags reader/writer error
    """
    text = ' '.join(str(exc).split()).rstrip('.')       # one line, whatever the library said
    return f'{type(exc).__name__}: {text}' if not text or type(exc).__name__ not in (
        'ReaderError', 'WriterError', 'BagError') else text


def iter_messages(reader: Reader, connections=(),
                  tally: Optional[Tally] = None) -> Iterator[Tuple[Any, int, bytes]]:
    """
    Iterate a bag's messages in log-time order.

    :param reader: an open reader
    :param connections: only these connections (default: all)
    :param tally: count every message read into it; a storage error then ends the iteration
        with the reason in ``tally.error`` (for :func:`~rw_allocator.bag.integrity.audit`)
        instead of raising
    :return: iterator of (connection, log time [ns], raw bytes)
    :raises BagError: the storage is corrupted (without ``tally``), or its messages are out
        of log-time order
    """
    last = -1
    it = reader.messages(connections=list(connections))
    while True:
        try:
            conn, t, raw = next(it)
        except StopIteration:
            return
        except Exception as exc:                # a corrupted storage file
            problem = why(exc)
        else:                                   # sqlite3 types a damaged cell as it likes
            whole = isinstance(t, int) and isinstance(raw, (bytes, bytearray, memoryview))
            problem = None if whole else (
                f'a {conn.topic} message has a log time of type {type(t).__name__} and data '
                f'of type {type(raw).__name__} (damaged storage)')
        if problem is not None:
            if tally is not None:
                tally.error = problem
                return
            raise BagError(f'cannot read the messages of {reader.path}: {problem}')
        if t < last:
            raise BagError(f'{reader.path}: messages are not in log-time order ({conn.topic} '
                           f'at {t} ns after {last} ns); convert the bag into one file first')
        last = t
        raw = bytes(raw)
        if tally is not None:
            tally.add(conn.topic, raw)
        yield conn, t, raw


def verify_bag(path: os.PathLike, written: Optional[Tally] = None) -> str:
    """
    Read a whole bag back and check it against what it says about itself.

    Checks the mcap CRCs, the message count of every topic (``metadata.yaml``, the mcap
    Statistics and, from a writer, what it wrote) and the per-topic message checksums
    (:data:`~rw_allocator.bag.integrity.DIGEST_KEY`, when the bag has them).

    :param path: the bag
    :param written: what a writer wrote into it (None: check it against itself only)
    :return: one line saying what was verified
    :raises DamagedBagError: anything differs (every finding, on one line)
    :raises BagError: the bag cannot be opened
    """
    reader = open_bag(path)
    tally = Tally()
    try:
        for _ in iter_messages(reader, tally=tally):
            pass
    finally:
        reader.close()
    facts = read_facts(path)
    problems = audit(facts, tally, written)
    if problems:
        raise DamagedBagError(path, problems, tally.counts)
    n = sum(tally.counts.values())
    topics = set(tally.counts) | set(facts.counts or ())
    return (f'{n} message(s) on {len(topics)} topic(s) read back, counts match; '
            f'{facts.describe()}')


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
        self._tally = Tally()
        #: after :meth:`commit`: what the read-back verification checked, on one line
        self.verified = ''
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
            raise BagError(f'cannot create bag {self.path}: {why(exc)}') from None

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
        self._tally.counts.setdefault(topic, 0)
        return conn

    @property
    def counts(self) -> Dict[str, int]:
        """Return the messages written per topic (every added topic, 0 if none)."""
        return self._tally.counts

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
        self._tally.add(topic, data)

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
        Finish the bag: close, seal, fsync and verify it, then rename it into place.

        Closing writes ``metadata.yaml`` (with the per-topic message checksums in
        ``custom_data``); an mcap file then gets its chunk, data and summary CRCs. The bag is
        read back whole (:func:`verify_bag`) before the rename; the line saying what was
        checked is left in :attr:`verified`.

        :return: the bag's path
        :raises BagError: the bag cannot be finished (it is removed), or it does not read
            back as written (:class:`DamagedBagError`; kept as ``<path>.unverified``)
        """
        writer, self._writer = self._writer, None
        if writer is None:
            return self.path
        staged = self._tmp / self.path.name
        try:
            for k, v in self._custom.items():
                writer.set_custom_data(k, v)
            writer.set_custom_data(DIGEST_KEY, self._tally.digest_text())
            writer.close()
            for f in staged.iterdir():
                if f.suffix == '.mcap':
                    seal_mcap(f)
                _fsync(f)
        except Exception as exc:                # WriterError, OSError, McapFormatError
            shutil.rmtree(self._tmp, ignore_errors=True)
            raise BagError(f'cannot finish bag {self.path}: {why(exc)}') from None
        try:
            self.verified = verify_bag(staged, self._tally)
        except BagError as exc:
            kept = self._keep_unverified(staged)
            raise DamagedBagError(self.path, getattr(exc, 'problems', [str(exc)]),
                                  self._tally.counts,
                                  f'failed verification after writing; {kept}') from None
        try:
            if self.path.exists():
                raise BagError(f'{self.path} appeared while writing, not overwriting it')
            os.rename(staged, self.path)
            _fsync(self.path.parent)
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)
        return self.path

    def _keep_unverified(self, staged: Path) -> str:
        """Move a bag that failed verification to ``<path>.unverified``; say where it is."""
        bad = self.path.with_name(self.path.name + '.unverified')
        try:
            if bad.exists():
                return f'not kept ({bad} exists)'
            os.rename(staged, bad)
            return f'kept as {bad} for inspection'
        except OSError as exc:
            return f'not kept ({exc})'
        finally:
            shutil.rmtree(self._tmp, ignore_errors=True)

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


def _fsync(path: Path) -> None:
    """Flush a file (or a directory entry) to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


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
    speeds_topic = f'{ns}/{WHEEL_SPEEDS}'
    torque_topic = f'{ns}/{TORQUE_COMMAND}'
    with BagWriter(path, storage) as w:
        w.add_topic(speeds_topic, JOINT_STATE, qos=qos)
        w.add_topic(torque_topic, VECTOR3_STAMPED, qos=qos)
        for t, kind, k in events:
            stamp = t if stamped else 0
            if kind == 0:
                w.write_msg(speeds_topic, JOINT_STATE, t,
                            joint_state(wheel_names, speeds[k], stamp))
            else:
                w.write_msg(torque_topic, VECTOR3_STAMPED, t,
                            vector3_stamped(torques[k], stamp))
    return Path(path)
