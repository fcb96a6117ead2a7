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
The ``state_file``: the allocator's accepted runtime changes, kept across a crash.

A wheel disabled at run time (``wheel_enabled``, or ``enabled`` through the parameter
service) is a wheel that failed; a restart must not bring it back. Every accepted runtime
change is merged into one mapping {parameter name: value} and written here atomically (a temp
file in the same directory, flush and fsync, ``os.replace``, fsync of the directory), so the
file is always either the previous state or the new one. At startup the saved changes are laid
over the parameter file and the result is validated whole (:meth:`StateStore.restore`).

The file is JSON::

    {"format": "rw_allocator/state_file", "version": 1, "node": "/allocator_node",
     "parameters": {"enabled": [true, false, true, true, true, true]},
     "sha256": "<hex digest of the canonical JSON of format, version, node and parameters>"}

Anything else (not JSON, another format or version, a checksum that does not match, another
node's file, a name that is not a run-time parameter of the table, a value that is not a
scalar or a flat list, a value that does not validate, a file larger than
:data:`MAX_STATE_BYTES` or nested deeper than JSON's parser goes) is refused with one
:class:`StateFileError` line: a file that cannot be trusted must not silently configure the
wheels.

Against other processes on the machine: the file and its temp file are created with mode 0600
and opened with ``O_NOFOLLOW`` (the temp file with ``O_EXCL`` too), so a symbolic link planted
at either path is refused, never followed; :class:`StateLock` holds an exclusive
``fcntl.flock`` on ``<path>.lock`` (holder pid and node name inside) for as long as a node
keeps the file, so a second node on the same file is refused, naming the holder. No ROS here:
the node calls it, the unit tests drive it directly.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import os
from pathlib import Path
import stat
from types import MappingProxyType
from typing import Any, Dict, Mapping, Optional, Tuple, Union

from rw_allocator.config.config import AllocatorConfig, config_from_parameters, lock_reasons
from rw_allocator.config.table import PARAMETERS_BY_NAME
from rw_allocator.runtime.allocator_runtime import build_step, NODE_NAME

#: The ``format`` field of every state file.
STATE_FORMAT = 'rw_allocator/state_file'

#: The ``version`` field this package writes and reads.
STATE_VERSION = 1

#: Largest state file read [bytes]: the changes of a 32-wheel array take a few kB.
MAX_STATE_BYTES = 1 << 18

#: The node a state file is for when none is named: the default node's fully qualified name.
DEFAULT_NODE = '/' + NODE_NAME

_FIELDS = ('format', 'node', 'parameters', 'sha256', 'version')


class StateFileError(ValueError):
    """A state file that cannot be trusted: torn, edited, of another version, or invalid."""


def _plain(value: Any) -> Any:
    """Return a parameter value as JSON writes it (tuples and arrays as lists)."""
    if isinstance(value, (list, tuple)):
        return [_plain(x) for x in value]
    return value


def _digest(body: Mapping[str, Any]) -> str:
    text = json.dumps(body, sort_keys=True, separators=(',', ':'), allow_nan=False)
    return hashlib.sha256(text.encode('utf-8')).hexdigest()


def encode_state(changes: Mapping[str, Any], node: str = DEFAULT_NODE) -> bytes:
    """
    Return the bytes of a state file holding these runtime changes.

    :param changes: {parameter name: value}, values as the table normalizes them
    :param node: the fully qualified name of the node that keeps the file
    :return: UTF-8 JSON with its checksum, newline-terminated
    """
    body = {'format': STATE_FORMAT, 'version': STATE_VERSION, 'node': str(node),
            'parameters': {str(k): _plain(v) for k, v in sorted(changes.items())}}
    doc = dict(body, sha256=_digest(body))
    return (json.dumps(doc, sort_keys=True, indent=1, allow_nan=False) + '\n').encode('utf-8')


def _refuse_constant(name: str) -> Any:
    raise ValueError(f'{name} is not a number JSON allows')


def _scalar(x: Any) -> bool:
    return isinstance(x, (bool, int, float, str))


def _parse(data: bytes, origin: str) -> Dict[str, Any]:
    """Parse a state file's bytes into a mapping, or say in one line why not."""
    if not data:
        raise StateFileError(f'{origin}: empty file (a torn write?)')
    if len(data) > MAX_STATE_BYTES:
        raise StateFileError(f'{origin}: larger than {MAX_STATE_BYTES} bytes, not a state file')
    try:
        doc = json.loads(data.decode('utf-8'), parse_constant=_refuse_constant)
    except RecursionError:
        raise StateFileError(f'{origin}: not a state file: nested too deeply') from None
    except (UnicodeDecodeError, ValueError) as exc:
        raise StateFileError(f'{origin}: not valid JSON (a torn write?): '
                             f'{str(exc).splitlines()[0]}') from None
    if not isinstance(doc, dict):
        raise StateFileError(f'{origin}: not a state file: expected the fields {list(_FIELDS)}, '
                             f'got {type(doc).__name__}')
    return doc


def _decode(data: bytes, origin: str) -> Tuple[str, Dict[str, Any]]:
    """(node, changes) of a state file's bytes, checked (see :func:`decode_state`)."""
    doc = _parse(data, origin)
    if 'format' in doc and 'version' in doc and (
            doc['format'] != STATE_FORMAT or type(doc['version']) is not int
            or doc['version'] != STATE_VERSION):
        raise StateFileError(f'{origin}: format {_short(doc["format"])} version '
                             f'{_short(doc["version"])}, this allocator reads '
                             f'{STATE_FORMAT!r} version {STATE_VERSION}')
    if sorted(doc) != sorted(_FIELDS):
        raise StateFileError(f'{origin}: not a state file: expected the fields {list(_FIELDS)}, '
                             f'got {_short(sorted(doc))}')
    params, node = doc['parameters'], doc['node']
    if not isinstance(params, dict):
        raise StateFileError(f'{origin}: "parameters" must be a mapping, got '
                             f'{type(params).__name__}')
    if not isinstance(node, str):
        raise StateFileError(f'{origin}: "node" must be a node name, got {type(node).__name__}')
    body = {k: doc[k] for k in _FIELDS if k != 'sha256'}
    if doc['sha256'] != _digest(body):
        raise StateFileError(f'{origin}: checksum mismatch (a torn or edited file)')
    bad = sorted(k for k in params if k not in PARAMETERS_BY_NAME
                 or PARAMETERS_BY_NAME[k].read_only)
    if bad:
        raise StateFileError(f'{origin}: {_short(bad)} are not parameters that change at run '
                             f'time')
    nested = sorted(k for k, v in params.items() if not (
        _scalar(v) or (isinstance(v, list) and all(_scalar(x) for x in v))))
    if nested:
        raise StateFileError(f'{origin}: {nested} must each be a value or a flat list of values')
    return node, dict(params)


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:76] + ' ...'


def decode_state(data: bytes, origin: str = 'state_file',
                 node: Optional[str] = None) -> Dict[str, Any]:
    """
    Check the bytes of a state file and return the runtime changes it holds.

    :param data: the file's content
    :param origin: what to name in errors (the path)
    :param node: the fully qualified name of the node that reads it: a file another node
        keeps is refused; None: any node's
    :return: {parameter name: value}, every name a run-time parameter of the table
    :raises StateFileError: ``'<origin>: ...'``, one line saying what is wrong
    """
    kept_by, changes = _decode(data, origin)
    if node is not None and kept_by != node:
        raise StateFileError(f'{origin}: kept by node {_short(kept_by)}, not by this node '
                             f'{node!r} (each node needs its own state_file)')
    return changes


def _open_nofollow(path: Path, flags: int, mode: int = 0o600) -> int:
    """
    Open a regular file, never through a symbolic link at ``path`` and never blocking.

    A link gives ELOOP, a FIFO, device or directory there (which could block the reader or
    is no file) is refused the same way, with its reason.
    """
    try:
        fd = os.open(path, flags | os.O_NOFOLLOW | os.O_CLOEXEC | os.O_NONBLOCK, mode)
    except OSError as exc:
        if exc.errno == errno.ELOOP:
            raise OSError(errno.ELOOP, 'is a symbolic link (refused, never followed)') from None
        raise
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise OSError(errno.EINVAL, 'is not a regular file')
    return fd


def read_state(path: Union[str, Path], node: Optional[str] = None) -> Optional[Dict[str, Any]]:
    """
    Read a state file (never through a symbolic link, at most :data:`MAX_STATE_BYTES`).

    :param path: the file
    :param node: the reading node's fully qualified name (see :func:`decode_state`)
    :return: its runtime changes, or None when there is no such file (nothing saved yet)
    :raises StateFileError: the file cannot be read or trusted (see :func:`decode_state`)
    """
    p = Path(path)
    try:
        fd = _open_nofollow(p, os.O_RDONLY)
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise StateFileError(f'{p}: cannot read: {exc.strerror or exc}') from None
    try:
        with os.fdopen(fd, 'rb') as f:
            data = f.read(MAX_STATE_BYTES + 1)
    except OSError as exc:
        raise StateFileError(f'{p}: cannot read: {exc.strerror or exc}') from None
    return decode_state(data, str(p), node)


def write_state(path: Union[str, Path], changes: Mapping[str, Any],
                node: str = DEFAULT_NODE) -> None:
    """
    Replace a state file atomically: readers see the old content or the new, never a mix.

    The bytes go to ``<path>.tmp`` in the same directory, created anew (``O_CREAT | O_EXCL |
    O_NOFOLLOW``, mode 0600, so a file or link planted there is never written through),
    flushed and fsynced; it then replaces the file (``os.replace``, which replaces a link at
    ``path`` rather than following it), and the directory is fsynced so the rename survives a
    power loss. A stray ``.tmp`` left by a kill is unlinked first (a link itself, not its
    target); one left by a failed write (a full disk, an fsync error) is removed before the
    error is raised.

    :param path: the file
    :param changes: {parameter name: value}
    :param node: the fully qualified name of the node that keeps the file
    :raises OSError: the file or its directory cannot be written (the file keeps its old
        content)
    """
    p = Path(path)
    tmp = p.with_name(p.name + '.tmp')
    data = encode_state(changes, node)
    _discard(tmp)
    fd = _open_nofollow(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL)
    try:
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, p)
    except OSError:
        _discard(tmp)
        raise
    dir_fd = os.open(p.parent, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def _discard(tmp: Path) -> None:
    """Remove the temp file of a failed write (it may already be gone)."""
    try:
        os.unlink(tmp)
    except OSError:
        pass


class StateLock:
    """
    An exclusive ``fcntl.flock`` on ``<state file>.lock``: one node keeps one state file.

    The lock file (mode 0600, never through a symbolic link) holds the holder's pid and node
    name, so a second node can say who has it. The lock goes with the process (a kill
    releases it); the file stays.
    """

    def __init__(self, path: Union[str, Path], node: str = DEFAULT_NODE):
        """
        Take the lock of a state file, or say who holds it.

        :param path: the state file (its directory must exist)
        :param node: the fully qualified name of the node that takes it
        :raises StateFileError: the lock is held by another process or node (named), or the
            lock file cannot be opened
        """
        self.path = Path(str(path) + '.lock')
        try:
            fd = _open_nofollow(self.path, os.O_RDWR | os.O_CREAT)
        except OSError as exc:
            raise StateFileError(f'{path}: cannot open the lock {self.path}: '
                                 f'{exc.strerror or exc}') from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            holder = _holder(fd)
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EACCES):
                raise StateFileError(f'{path}: in use by {holder} (lock {self.path}): each '
                                     f'node needs its own state_file') from None
            raise StateFileError(f'{path}: cannot lock {self.path}: '
                                 f'{exc.strerror or exc}') from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f'{os.getpid()} {node}\n'.encode('utf-8'), 0)
        self._fd: Optional[int] = fd

    @property
    def held(self) -> bool:
        """Tell whether the lock is still held, not yet released."""
        return self._fd is not None

    def release(self) -> None:
        """Release the lock (idempotent): another node may take the file."""
        fd, self._fd = self._fd, None
        if fd is not None:
            os.close(fd)


def _holder(fd: int) -> str:
    """Who holds a lock, from its file: ``'pid 1234 (node /allocator_node)'``."""
    try:
        text = os.pread(fd, 512, 0).decode('utf-8', 'replace').split()
    except OSError:
        text = []
    if len(text) >= 2 and text[0].isdigit():
        return f'pid {text[0]} (node {_short(" ".join(text[1:]))})'
    return 'another process'


class StateStore:
    """The runtime changes of one allocator and the state file that keeps them."""

    def __init__(self, path: Union[str, Path], node: str = DEFAULT_NODE):
        """
        Open a state file (reading what it holds; a missing file holds nothing yet).

        :param path: the file; its directory must exist
        :param node: the fully qualified name of the node that keeps it (the file says it;
            another node's file is refused)
        :raises StateFileError: the directory is missing, or the file cannot be trusted
        """
        self.path = Path(path)
        self.node = node
        if not self.path.parent.is_dir():
            raise StateFileError(f'{self.path}: directory {self.path.parent} does not exist')
        saved = read_state(self.path, node)
        #: whether the file existed at startup (there was something to re-apply)
        self.existed = saved is not None
        self._changes: Dict[str, Any] = saved or {}

    @property
    def changes(self) -> Mapping[str, Any]:
        """Return the runtime changes kept so far (read-only)."""
        return MappingProxyType(self._changes)

    def restore(self, values: Mapping[str, Any]) -> AllocatorConfig:
        """
        Lay the saved changes over the startup parameters and validate the result whole.

        Under a ``lock`` (of the parameters) the saved changes may only tighten them, as a
        runtime change may (:func:`~rw_allocator.config.config.lock_reasons`): a file that
        loosens a limit or enables a wheel the parameters disable is refused.

        :param values: {parameter name: value} as the node started (its parameter file)
        :return: the configuration to start with (its allocation step builds)
        :raises StateFileError: the saved changes do not make a valid configuration with them,
            or the lock refuses them
        """
        try:
            config = config_from_parameters({**values, **self._changes})
            build_step(config)                     # what the runtime builds must build
        except ValueError as exc:
            raise StateFileError(f'{self.path}: the saved changes do not validate with the '
                                 f'parameters: {exc}') from None
        start = config_from_parameters(values) if self._changes else config
        refused = lock_reasons(start, start, config)
        if refused:
            raise StateFileError(f'{self.path}: the saved changes loosen the parameters: '
                                 + '; '.join(refused))
        return config

    def record(self, changes: Mapping[str, Any]) -> Optional[str]:
        """
        Merge accepted runtime changes into the state and write it atomically.

        :param changes: {parameter name: value}, as validated
        :return: None when written; else why not, one line (the changes stay merged in
            memory, so the next successful write carries them): for
            :meth:`AllocatorRuntime.handle_state_write`
        """
        self._changes.update({k: _plain(v) for k, v in changes.items()})
        try:
            write_state(self.path, self._changes, self.node)
        except OSError as exc:
            return f'cannot write {self.path}: {exc.strerror or exc}'
        return None

    def summary(self) -> str:
        """
        Describe the kept changes in one line, for the startup log.

        :return: e.g. ``'enabled=[True, False, True, True, True, True]'``, '' when none
        """
        return ', '.join(f'{k}={v!r}' for k, v in sorted(self._changes.items()))
