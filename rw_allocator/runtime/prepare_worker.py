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
A parameter change validated and its tables built in a process of its own.

The node's thread that answers commands shares the interpreter lock with every other thread
of the node: a change whose validation, tables, ``~/config`` text and envelopes take tens of
milliseconds of Python would make each command wait for the lock while it is built.
:class:`PrepareWorker` builds it in a child interpreter instead (``python -m
rw_allocator.runtime.prepare_worker``, started at configure time, at a lower CPU priority,
:data:`NICE`), which imports only the pure core (configuration, runtime, allocation; never
rclpy). A request and its answer cross a pipe as pickles: the node's side only waits on the
pipe (the lock released) and unpickles the answer. A child that does not answer within
:data:`ANSWER_TIMEOUT_S` is ended; the node then builds that change itself and starts a new
child for the next. Until the child has imported the core (it says so: :data:`READY`), the
node builds changes itself (:class:`NotReady`).

The child reads requests from its stdin until end of file (so it ends with the node, however
the node ends) and ignores SIGINT (a Ctrl-C of the terminal is the node's to handle).
"""

from __future__ import annotations

import copyreg
import dataclasses
import io
import os
import pickle
import select
import signal
import struct
import subprocess
import sys
import threading
import time
from types import MappingProxyType
from typing import Any, BinaryIO, Dict, Mapping, NamedTuple, Optional, Tuple

#: The child's niceness increment: the node's threads, DDS and the rest of the stack come
#: first on a busy CPU, while the child still gets a share of it (at the lowest priority, 19,
#: a fully loaded machine starved it for tens of seconds).
NICE = 10

#: The longest wait for the child's answer [s]: a child that falls behind (a starved CPU) is
#: ended, and the caller builds the change itself.
ANSWER_TIMEOUT_S = 5.0

#: What the child sends once it has imported the core, before it lowers its priority.
READY = b'ready'

#: The pause between two pieces of an answer being unpickled [s]: a waiting command takes
#: the interpreter lock meanwhile.
YIELD_S = 0.0002

_LENGTH = struct.Struct('<Q')


class Prepared(NamedTuple):
    """What the child built for one change."""

    candidate: Any                  #: the :class:`~rw_allocator.runtime.snapshot.Candidate`
    reason: str = ''                #: why the change is refused ('' when it is not)
    envelopes: Optional[Tuple[Any, Any]] = None   #: (torque, momentum) envelopes, if asked


def _proxy(items: dict) -> MappingProxyType:
    return MappingProxyType(items)


def _reduce_proxy(mapping: MappingProxyType):
    return _proxy, (dict(mapping),)


def _dumps(obj: Any) -> bytes:
    """Pickle ``obj`` (read-only mappings included: the configuration holds some)."""
    buf = io.BytesIO()
    pickler = pickle.Pickler(buf, protocol=pickle.HIGHEST_PROTOCOL)
    pickler.dispatch_table = copyreg.dispatch_table.copy()
    pickler.dispatch_table[MappingProxyType] = _reduce_proxy
    pickler.dump(obj)
    return buf.getvalue()


def _send(stream: BinaryIO, obj: Any) -> None:
    data = _dumps(obj)
    stream.write(_LENGTH.pack(len(data)) + data)
    stream.flush()


def _receive(stream: BinaryIO) -> Optional[bytes]:
    """Read one framed pickle (its bytes), None at end of file."""
    head = stream.read(_LENGTH.size)
    if len(head) < _LENGTH.size:
        return None
    (size,) = _LENGTH.unpack(head)
    data = stream.read(size)
    return data if len(data) == size else None


def build(base: Mapping[str, Any], changes: Mapping[str, Any], node_name: str,
          drawn: Optional[Tuple[str, str]]) -> Prepared:
    """
    Validate ``base`` plus ``changes`` as a whole and build the candidate (the child's work).

    :param base: the parameters of the configuration in force {name: value}
    :param changes: the request {name: value}
    :param node_name: the node's fully qualified name (for the ``~/config`` text)
    :param drawn: (config_id, frame_id) of the envelope markers in force: the torque and
        momentum envelopes of the enabled wheels are built when the candidate's differ
    :return: the candidate, or a refusal with its reason
    """
    from rw_allocator.allocation.envelope import Envelope
    from rw_allocator.config.config import config_from_parameters
    from rw_allocator.runtime.snapshot import Candidate

    try:
        config = config_from_parameters({**base, **changes})
        candidate = Candidate.of(config, node_name)
    except ValueError as exc:
        return Prepared(None, str(exc))
    hulls = None
    if (config.config_id, config.frame_id) != drawn:
        active = config.active_array()
        if active is not None and active.rank == 3:
            hulls = (Envelope(active, 'torque'), Envelope(active, 'momentum'))
        else:
            hulls = (None, None)
    return Prepared(candidate, '', hulls)


def serve(requests: BinaryIO, answers: BinaryIO) -> None:
    """Answer requests (``build``'s arguments) until end of file: the child's loop."""
    while True:
        data = _receive(requests)
        if data is None:
            return
        try:
            answer = ('ok', _parts(build(*pickle.loads(data))))
        except Exception as exc:                   # noqa: B902 - reported to the node
            answer = ('error', f'{type(exc).__name__}: {exc}')
        _send(answers, answer)


def _parts(prepared: Prepared) -> Tuple[str, Optional[Dict[str, bytes]], Optional[list]]:
    """Pickle the candidate field by field and each envelope (unpickled one at a time)."""
    candidate = prepared.candidate
    fields = None if candidate is None else {
        f.name: _dumps(getattr(candidate, f.name)) for f in dataclasses.fields(candidate)}
    hulls = prepared.envelopes
    return prepared.reason, fields, None if hulls is None else [_dumps(e) for e in hulls]


def _whole(reason: str, fields: Optional[Dict[str, bytes]],
           envelopes: Optional[list]) -> Prepared:
    """
    Unpickle what :func:`_parts` made, yielding the interpreter lock between two pieces.

    A ``pickle.loads`` holds the lock from start to end (a millisecond for the step's
    tables): one piece at a time, a command waits for one piece at most.
    """
    from rw_allocator.runtime.snapshot import Candidate

    def load(data: bytes) -> Any:
        value = pickle.loads(data)
        time.sleep(YIELD_S)
        return value

    values = {name: load(data) for name, data in (fields or {}).items()}
    candidate = None if fields is None else Candidate(**values)
    hulls = None if envelopes is None else tuple(load(data) for data in envelopes)
    return Prepared(candidate, reason, hulls)


class NotReady(RuntimeError):
    """The child is still starting (importing the core): the caller builds the change."""


class PrepareWorker:
    """The child process that prepares changes, and the pipe to it (one request at a time)."""

    def __init__(self, node_name: str):
        """
        Start the child (it imports the core while the node goes on).

        :param node_name: the node's fully qualified name (for the ``~/config`` text)
        """
        self._node_name = node_name
        self._lock = threading.Lock()
        self._ready = False
        self._proc = subprocess.Popen(
            [sys.executable, '-m', __name__], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            close_fds=True)

    def prepare(self, base: Mapping[str, Any], changes: Mapping[str, Any],
                drawn: Optional[Tuple[str, str]],
                timeout_s: float = ANSWER_TIMEOUT_S) -> Prepared:
        """
        Have the child build a change; the calling thread waits on the pipe.

        :param base: the parameters of the configuration in force
        :param changes: the request {name: value}
        :param drawn: (config_id, frame_id) of the markers in force (see :func:`build`)
        :param timeout_s: the longest wait for the answer [s]; past it the child is ended
            (its late answer would be taken for the next request's)
        :return: what the child built
        :raises NotReady: the child is still starting (nothing was sent)
        :raises RuntimeError: the child is gone, failed or did not answer in time
        """
        with self._lock:
            if not self._wait_ready(0.0):
                raise NotReady('the prepare worker is still starting')
            try:
                _send(self._proc.stdin, (dict(base), dict(changes), self._node_name,
                                         drawn))
                ready, _, _ = select.select([self._proc.stdout], [], [], timeout_s)
                if not ready:
                    self._proc.kill()
                    raise RuntimeError(f'the prepare worker did not answer within '
                                       f'{timeout_s:g} s')
                data = _receive(self._proc.stdout)
            except (OSError, ValueError) as exc:
                raise RuntimeError(f'the prepare worker is gone: {exc}') from None
        if data is None:
            raise RuntimeError('the prepare worker is gone')
        try:
            status, answer = pickle.loads(data)
            if status == 'ok':
                return _whole(*answer)
        except Exception as exc:                   # noqa: B902 - any unpickling failure
            raise RuntimeError(f'the prepare worker answered garbage: {exc}') from None
        raise RuntimeError(f'the prepare worker failed: {answer}')

    def wait_ready(self, timeout_s: float) -> bool:
        """
        Wait until the child has imported the core.

        :param timeout_s: the longest wait [s]
        :return: whether it is ready
        :raises RuntimeError: the child is gone, or sent something else
        """
        with self._lock:
            return self._wait_ready(timeout_s)

    def _wait_ready(self, timeout_s: float) -> bool:
        if self._ready:
            return True
        try:
            ready, _, _ = select.select([self._proc.stdout], [], [], timeout_s)
            data = _receive(self._proc.stdout) if ready else b''
        except (OSError, ValueError) as exc:
            raise RuntimeError(f'the prepare worker is gone: {exc}') from None
        if data is None:
            raise RuntimeError('the prepare worker is gone')
        if data not in (b'', READY):
            raise RuntimeError('the prepare worker answered garbage while starting')
        self._ready = data == READY
        return self._ready

    def close(self) -> None:
        """End the child (end of file on its stdin) and wait for it."""
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        try:
            self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._proc.stdout.close()


def main() -> None:
    """Run the child: import the core, say so, lower its priority, serve stdin to its end."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    answers = os.fdopen(os.dup(1), 'wb')
    os.dup2(2, 1)                  # a stray print goes to stderr, not into the answers
    # the imports at the node's priority: a loaded CPU would otherwise hold the start back
    from rw_allocator.allocation.envelope import Envelope  # noqa: F401
    from rw_allocator.runtime.snapshot import Candidate  # noqa: F401
    answers.write(_LENGTH.pack(len(READY)) + READY)
    answers.flush()
    try:
        os.nice(NICE)
    except OSError:
        pass
    serve(sys.stdin.buffer, answers)


if __name__ == '__main__':
    # the module's own name, not __main__: what the child pickles must unpickle in the node
    from rw_allocator.runtime import prepare_worker
    prepare_worker.main()
