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
rclpy taking a message. Instead SIGINT and SIGTERM set a flag (:class:`Shutdown`), every loop
waits at most :data:`SPIN_PERIOD_S` at a time and checks it, and :func:`finish` destroys the
nodes and shuts the context down. A stop therefore takes at most one spin period, and nothing
is torn down under a running callback.
"""

from __future__ import annotations

import signal
import threading
from typing import Any, Iterable, Optional, Sequence

import rclpy
from rclpy.context import Context
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.signals import SignalHandlerOptions

#: Longest single wait of an executor [s]: how soon a stop request is seen when idle.
SPIN_PERIOD_S = 0.25

#: The error rclpy raises for a bad command line (e.g. a missing params file) or a context
#: that was shut down while an executor was building its wait set. rclpy exports no public
#: name for it, so this is the one place that reaches into rclpy.impl for it.
RCLError = _rclpy.RCLError


class Shutdown:
    """SIGINT and SIGTERM set a flag (the handlers are installed in the main thread)."""

    def __init__(self, signals: Sequence[int] = (signal.SIGINT, signal.SIGTERM)):
        """
        Install the handlers; :meth:`close` restores the previous ones.

        :param signals: the signals that request a stop
        """
        self.event = threading.Event()
        #: the signal that requested the stop, None while running
        self.signal: Optional[int] = None
        self._previous = {sig: signal.signal(sig, self._handler) for sig in signals}

    def _handler(self, signum, frame) -> None:
        self.signal = signum
        self.event.set()

    @property
    def requested(self) -> bool:
        """Tell whether a stop was requested."""
        return self.event.is_set()

    def close(self) -> None:
        """Restore the signal handlers that were installed before."""
        for sig, old in self._previous.items():
            signal.signal(sig, old)
        self._previous = {}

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
    :param shutdown: the stop flag
    :param context: the executor's context (default the global one)
    :param period: longest single wait [s]
    """
    while not shutdown.requested and rclpy.ok(context=context):
        try:
            executor.spin_once(timeout_sec=period)
        except RCLError:
            if rclpy.ok(context=context):
                raise
            return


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
