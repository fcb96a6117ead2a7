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
Configure-time work off the command path: candidates built on a thread of their own.

A parameter change is validated where it is asked (the parameter hook must answer at once,
and a configuration error must be refused there), but what a validated configuration needs
before it can be swapped in (its allocation step's facet tables, the health monitor, the
``~/config`` text, the envelope markers) takes tens of milliseconds: built in the thread that
answers commands, it would hold every command for that long. :class:`Preparer` builds them on
a worker thread, in the order the changes were accepted; the owner's thread takes what is
:attr:`~Preparer.ready` at its next input (or its next diagnostics tick, when no input comes)
and swaps it in there, between two inputs. Nothing crosses back into the owner's
executor from the worker. Until then the configuration in force answers every command.

The worker holds the GIL while it computes: an input waits at most the interpreter's switch
interval (5 ms) for it. A shorter interval was measured to cost the command path far more at
1 kHz (GIL hand-offs with the middleware's threads) than it saves during a change.
"""

from __future__ import annotations

import collections
import threading
from typing import Any, Callable, Deque, List, NamedTuple, Optional


class Prepared(NamedTuple):
    """What the worker built for one accepted change."""

    key: Any                        #: what the owner submitted it with (its configuration)
    result: Any = None              #: what ``build`` returned, None when it raised
    error: Optional[Exception] = None   #: the ``ValueError`` ``build`` raised, else None


class Preparer:
    """A worker thread that builds what accepted changes need, one after the other."""

    def __init__(self, build: Callable[[Any], Any], name: str = 'rw_allocator-prepare'):
        """
        Start the worker.

        :param build: builds what one key needs (runs on the worker thread); a ``ValueError``
            it raises is handed back in :attr:`Prepared.error`
        :param name: the thread's name
        """
        self._build = build
        self._todo: Deque[Any] = collections.deque()
        self._done: Deque[Prepared] = collections.deque()
        self._cond = threading.Condition()
        self._busy = 0                  # submitted and not yet taken
        self._closed = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, key: Any) -> None:
        """
        Queue a key to build (after every key submitted before it).

        :param key: what ``build`` takes
        """
        with self._cond:
            self._todo.append(key)
            self._busy += 1
            self._cond.notify_all()

    @property
    def ready(self) -> bool:
        """Tell whether something built waits to be taken (cheap: every input asks)."""
        return bool(self._done)

    @property
    def busy(self) -> bool:
        """Tell whether a submitted key has not been taken yet (built or not)."""
        return self._busy > 0

    def take(self) -> List[Prepared]:
        """
        Return what was built since the last call, in submission order.

        :return: the prepared keys (none when nothing is ready)
        """
        out: List[Prepared] = []
        with self._cond:
            while self._done:
                out.append(self._done.popleft())
            self._busy -= len(out)
            self._cond.notify_all()
        return out

    def wait(self, timeout: Optional[float] = None) -> bool:
        """
        Wait until every submitted key is built (off the command path: activation, tests).

        :param timeout: longest wait [s], None for no limit
        :return: True when nothing is left to build
        """
        with self._cond:
            return self._cond.wait_for(lambda: not self._todo or self._closed, timeout)

    def close(self) -> None:
        """
        Stop the worker after the key it is building (what is queued is dropped).

        Returns at once (the worker may be inside a build of tens of milliseconds:
        :meth:`join` waits for it); nothing it builds after the close is kept.
        """
        with self._cond:
            self._closed = True
            self._todo.clear()
            self._done.clear()
            self._busy = 0
            self._cond.notify_all()

    def join(self, timeout: Optional[float] = None) -> bool:
        """
        Wait for the worker to end after :meth:`close` (it never waits on its owner).

        :param timeout: longest wait [s], None for no limit
        :return: True when it has ended
        """
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._todo or self._closed)
                if self._closed:
                    return
                key = self._todo[0]
            try:
                done = Prepared(key, self._build(key))
            except ValueError as exc:
                done = Prepared(key, None, exc)
            with self._cond:
                if self._closed:
                    return
                self._todo.popleft()
                self._done.append(done)
                self._cond.notify_all()
