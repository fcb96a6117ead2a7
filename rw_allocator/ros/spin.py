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
One way to start, spin and stop rclpy, shared by every executable of the package.

rclpy's own signal handlers are not installed (``SignalHandlerOptions.NO``): Python's
SIGINT handler would raise ``KeyboardInterrupt`` wherever the main thread is, even inside
rclpy taking a message. Instead SIGINT and SIGTERM set a flag (:class:`Shutdown`) and
:func:`finish` destroys the nodes and shuts the context down, so nothing is torn down under a
running callback.

A stop is seen at once, not after the executor's wait: Python runs a signal handler only when
the main thread is back in the interpreter, and an executor waiting in C (rclpy's
``EventsExecutor`` does not even return for its own ``wake()``) would hold it there for the
whole wait. So :class:`Shutdown` also has Python's C-level handler write to a socket
(:func:`signal.set_wakeup_fd`); a helper thread reading it hands the executor a no-op task,
the one thing that ends a wait of either executor from another thread. The wait period
(:data:`SPIN_PERIOD_S`) is only a backstop.

:func:`make_executor` gives rclpy's ``EventsExecutor`` (a C++ event queue: no wait set rebuilt
on every wake-up), and the ``SingleThreadedExecutor`` when asked (``events=False``: a node whose
entities a cleanup destroys and a configure makes again) or where it cannot be imported.
"""

from __future__ import annotations

import signal
import socket
import threading
from typing import Any, Callable, Iterable, Optional, Sequence

import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions

#: Longest single wait of an executor [s]: a backstop (a signal ends a wait at once).
SPIN_PERIOD_S = 0.25

#: The error rclpy raises for a bad command line (e.g. a missing params file) or a context
#: that was shut down while an executor was building its wait set. rclpy exports no public
#: name for it, so this is the one place that reaches into rclpy.impl for it.
RCLError = _rclpy.RCLError


def _nothing() -> None:
    """Do nothing: the task that ends an executor's wait."""


def make_executor(context: Optional[Context] = None, events: bool = True) -> Executor:
    """
    Return rclpy's ``EventsExecutor``, or a ``SingleThreadedExecutor`` when it is missing.

    :param context: the executor's context (default rclpy's global one)
    :param events: False: the ``SingleThreadedExecutor`` whatever rclpy has
    :return: the executor
    """
    if not events:
        return SingleThreadedExecutor(context=context)
    try:
        from rclpy.experimental import EventsExecutor
    except ImportError:                            # an rclpy without it
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


class Shutdown:
    """SIGINT and SIGTERM set a flag and end the executor's wait (install in the main thread)."""

    def __init__(self, signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)):
        """
        Install the handlers and the wake-up socket; :meth:`close` restores the previous ones.

        :param signals: the signals that request a stop
        """
        self.event = threading.Event()
        #: the signal that requested the stop, None while running
        self.signal: Optional[int] = None
        #: called from the helper thread when a signal arrives (see :func:`spin`)
        self.wake: Optional[Callable[[], None]] = None
        self._previous = {sig: signal.signal(sig, self._handler) for sig in signals}
        self._reader, writer = socket.socketpair()
        writer.setblocking(False)
        self._writer = writer
        self._previous_fd = signal.set_wakeup_fd(writer.fileno(), warn_on_full_buffer=False)
        self._thread = threading.Thread(target=self._watch, name='rw_allocator-signals',
                                        daemon=True)
        self._thread.start()

    def _handler(self, signum, frame) -> None:
        self.signal = signum
        self.event.set()

    def _watch(self) -> None:
        """Wake the executor whenever Python's C handler wrote a signal number."""
        while True:
            try:
                data = self._reader.recv(64)
            except OSError:                        # closed
                return
            if not data:
                return
            wake = self.wake
            if wake is not None:
                try:
                    wake()
                except Exception:                  # noqa: B902 (an executor shut down)
                    pass

    @property
    def requested(self) -> bool:
        """Tell whether a stop was requested."""
        return self.event.is_set()

    def close(self) -> None:
        """Restore the signal handlers and wake-up descriptor that were installed before."""
        for sig, old in self._previous.items():
            signal.signal(sig, old)
        self._previous = {}
        if self._writer is not None:
            signal.set_wakeup_fd(self._previous_fd)
            self._writer.close()
            self._reader.shutdown(socket.SHUT_RDWR)
            self._reader.close()
            self._writer = None
            self._thread.join(timeout=1.0)

    def __enter__(self) -> 'Shutdown':
        """Return this flag."""
        return self

    def __exit__(self, *exc) -> bool:
        """Restore the handlers; never swallow an exception."""
        self.close()
        return False


def init(args: Optional[Sequence[str]] = None, context: Optional[Context] = None) -> Context:
    """
    Initialize rclpy without its signal handlers.

    :param args: command-line arguments (``--ros-args ...``), None for none
    :param context: a context of its own, default rclpy's global one
    :return: the initialized context
    :raises RCLError: for arguments rcl refuses (e.g. a missing params file)
    """
    ctx = context if context is not None else rclpy.get_default_context()
    rclpy.init(args=args, context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    return ctx


def spin(executor: Any, shutdown: Shutdown, context: Optional[Context] = None,
         period: float = SPIN_PERIOD_S) -> None:
    """
    Spin an executor until a stop is requested or the context is shut down.

    :param executor: an rclpy executor with its nodes added
    :param shutdown: the stop flag (a signal ends the executor's wait at once)
    :param context: the executor's context (default the global one)
    :param period: longest single wait [s]
    """
    shutdown.wake = lambda: executor.create_task(_nothing)
    try:
        while not shutdown.requested and rclpy.ok(context=context):
            try:
                executor.spin_once(timeout_sec=period)
            except RCLError:
                if rclpy.ok(context=context):
                    raise
                return
    finally:
        shutdown.wake = None


def finish(context: Optional[Context], nodes: Iterable[Any] = ()) -> None:
    """
    Destroy nodes and shut their context down (both idempotent).

    :param context: the context (None: rclpy's global one)
    :param nodes: nodes to destroy, None entries skipped
    """
    try:
        for node in nodes:
            if node is not None:
                node.destroy_node()
    finally:
        if context is None:
            rclpy.try_shutdown()
        else:
            context.try_shutdown()
