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

    {"format": "rw_allocator/state_file", "version": 1,
     "parameters": {"enabled": [true, false, true, true, true, true]},
     "sha256": "<hex digest of the canonical JSON of format, version and parameters>"}

Anything else (not JSON, another format or version, a checksum that does not match, a name
that is not a run-time parameter of the table, a value that does not validate) is refused with
one :class:`StateFileError` line: a file that cannot be trusted must not silently configure
the wheels. No ROS here: the node calls it, the unit tests drive it directly.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from types import MappingProxyType
from typing import Any, Dict, Mapping, Optional, Union

from rw_allocator.config.config import AllocatorConfig, config_from_parameters
from rw_allocator.config.table import PARAMETERS_BY_NAME
from rw_allocator.runtime.allocator_runtime import build_step

#: The ``format`` field of every state file.
STATE_FORMAT = 'rw_allocator/state_file'

#: The ``version`` field this package writes and reads.
STATE_VERSION = 1

_FIELDS = ('format', 'parameters', 'sha256', 'version')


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


def encode_state(changes: Mapping[str, Any]) -> bytes:
    """
    Return the bytes of a state file holding these runtime changes.

    :param changes: {parameter name: value}, values as the table normalizes them
    :return: UTF-8 JSON with its checksum, newline-terminated
    """
    body = {'format': STATE_FORMAT, 'version': STATE_VERSION,
            'parameters': {str(k): _plain(v) for k, v in sorted(changes.items())}}
    doc = dict(body, sha256=_digest(body))
    return (json.dumps(doc, sort_keys=True, indent=1, allow_nan=False) + '\n').encode('utf-8')


def _refuse_constant(name: str) -> Any:
    raise ValueError(f'{name} is not a number JSON allows')


def decode_state(data: bytes, origin: str = 'state_file') -> Dict[str, Any]:
    """
    Check the bytes of a state file and return the runtime changes it holds.

    :param data: the file's content
    :param origin: what to name in errors (the path)
    :return: {parameter name: value}, every name a run-time parameter of the table
    :raises StateFileError: ``'<origin>: ...'``, one line saying what is wrong
    """
    if not data:
        raise StateFileError(f'{origin}: empty file (a torn write?)')
    try:
        doc = json.loads(data.decode('utf-8'), parse_constant=_refuse_constant)
    except (UnicodeDecodeError, ValueError) as exc:
        raise StateFileError(f'{origin}: not valid JSON (a torn write?): '
                             f'{str(exc).splitlines()[0]}') from None
    if not isinstance(doc, dict) or sorted(doc) != sorted(_FIELDS):
        keys = sorted(doc) if isinstance(doc, dict) else type(doc).__name__
        raise StateFileError(f'{origin}: not a state file: expected the fields {list(_FIELDS)}, '
                             f'got {keys}')
    if doc['format'] != STATE_FORMAT or type(doc['version']) is not int or (
            doc['version'] != STATE_VERSION):
        raise StateFileError(f'{origin}: format {doc["format"]!r} version {doc["version"]!r}, '
                             f'this allocator reads {STATE_FORMAT!r} version {STATE_VERSION}')
    params = doc['parameters']
    if not isinstance(params, dict):
        raise StateFileError(f'{origin}: "parameters" must be a mapping, got '
                             f'{type(params).__name__}')
    body = {k: doc[k] for k in _FIELDS if k != 'sha256'}
    if doc['sha256'] != _digest(body):
        raise StateFileError(f'{origin}: checksum mismatch (a torn or edited file)')
    bad = sorted(k for k in params if k not in PARAMETERS_BY_NAME
                 or PARAMETERS_BY_NAME[k].read_only)
    if bad:
        raise StateFileError(f'{origin}: {bad} are not parameters that change at run time')
    return dict(params)


def read_state(path: Union[str, Path]) -> Optional[Dict[str, Any]]:
    """
    Read a state file.

    :param path: the file
    :return: its runtime changes, or None when there is no such file (nothing saved yet)
    :raises StateFileError: the file cannot be read or trusted (see :func:`decode_state`)
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise StateFileError(f'{p}: cannot read: {exc.strerror or exc}') from None
    return decode_state(data, str(p))


def write_state(path: Union[str, Path], changes: Mapping[str, Any]) -> None:
    """
    Replace a state file atomically: readers see the old content or the new, never a mix.

    The bytes go to ``<path>.tmp`` in the same directory (flushed and fsynced), which then
    replaces the file (``os.replace``), and the directory is fsynced so the rename survives a
    power loss. A stray ``.tmp`` left by a kill is overwritten by the next write; one left by a
    failed write (a full disk, an fsync error) is removed before the error is raised.

    :param path: the file
    :param changes: {parameter name: value}
    :raises OSError: the file or its directory cannot be written (the file keeps its old
        content)
    """
    p = Path(path)
    tmp = p.with_name(p.name + '.tmp')
    data = encode_state(changes)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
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


class StateStore:
    """The runtime changes of one allocator and the state file that keeps them."""

    def __init__(self, path: Union[str, Path]):
        """
        Open a state file (reading what it holds; a missing file holds nothing yet).

        :param path: the file; its directory must exist
        :raises StateFileError: the directory is missing, or the file cannot be trusted
        """
        self.path = Path(path)
        if not self.path.parent.is_dir():
            raise StateFileError(f'{self.path}: directory {self.path.parent} does not exist')
        saved = read_state(self.path)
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

        :param values: {parameter name: value} as the node started (its parameter file)
        :return: the configuration to start with (its allocation step builds)
        :raises StateFileError: the saved changes do not make a valid configuration with them
        """
        try:
            config = config_from_parameters({**values, **self._changes})
            build_step(config)                     # what the runtime builds must build
            return config
        except ValueError as exc:
            raise StateFileError(f'{self.path}: the saved changes do not validate with the '
                                 f'parameters: {exc}') from None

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
            write_state(self.path, self._changes)
        except OSError as exc:
            return f'cannot write {self.path}: {exc.strerror or exc}'
        return None

    def summary(self) -> str:
        """
        Describe the kept changes in one line, for the startup log.

        :return: e.g. ``'enabled=[True, False, True, True, True, True]'``, '' when none
        """
        return ', '.join(f'{k}={v!r}' for k, v in sorted(self._changes.items()))
