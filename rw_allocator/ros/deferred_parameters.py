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
Parameter changes prepared off the command path and answered once they are in force.

rclpy answers ``set_parameters`` and ``set_parameters_atomically`` in the executor's thread,
the thread that answers commands: a change whose validation and tables take tens of
milliseconds would hold every command for that long. :class:`DeferredParameters` replaces the
two services' callbacks by coroutines. Each request, in the order the requests came:

1. is prepared on a worker thread (``prepare(params)``: the candidate configuration in force
   plus the request, validated, its tables built), while the executor goes on answering
   commands with the configuration in force;
2. then, back in the executor's thread and between two inputs, goes through rclpy's own
   ``set_parameters_atomically`` (descriptors, read-only, the node's hooks: the on-set hook
   takes what was prepared instead of building it, the post-set hook swaps it in);
3. then its follow-up work (``finish()``: the state file) runs on the worker, and only then is
   the request answered.

So a command is never held by a change, and a command sent after a successful reply is
answered with the new configuration.

A flood of changes is bounded: a request from a peer (the services, ``wheel_enabled``) is
prepared no sooner than :data:`PACE_FACTOR` times the previous one's own time after that one
was answered (so peers' changes take at most a quarter of the node's time: a 50 ms change is
followed by at least 150 ms without one, a refused one costs little and waits little), and one
that a later waiting request of the same kind and parameters supersedes is not applied at
all: it is answered ``successful: false`` with :data:`SUPERSEDED` (the latest change wins, one
is in flight). A change the node makes on its own account (the health monitor) is never
delayed or superseded. ``prepare`` may hand the heavy part to another process
(the node's preparer): the worker then waits on it without the interpreter lock. Whatever
Python code the worker runs holds the lock: the switch interval :data:`SWITCH_INTERVAL_S`
bounds how long a command waits for it. A ``prepare`` that raises leaves the change to the
on-set hook (built in the executor's thread).
"""

from __future__ import annotations

import concurrent.futures
from concurrent.futures import ThreadPoolExecutor
import sys
import time
from typing import Any, Callable, FrozenSet, List, NamedTuple, Optional, Tuple

from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParameters, SetParametersAtomically
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.exceptions import ParameterNotDeclaredException
from rclpy.parameter import Parameter
from rclpy.task import Future

#: The interpreter's switch interval while a node runs [s]: the longest a callback waits for
#: the worker thread to hand over the GIL (Python's default is 5 ms).
SWITCH_INTERVAL_S = 0.0005

#: How often the executor looks for a finished job of the worker [s].
POLL_PERIOD_S = 0.005

#: A peer's change waits this many times the previous one's own time after that one's answer:
#: changes take at most 1 / (1 + PACE_FACTOR) of the node's time.
PACE_FACTOR = 3.0

#: Longest wait of a paced change [s].
MAX_PACE_S = 1.0

#: The reason of a request superseded by a later one before it was applied.
SUPERSEDED = 'superseded by a later request for the same parameters before it was applied'

#: A request's coalescing key: (source, parameter names); None: never superseded or delayed.
Key = Optional[Tuple[str, FrozenSet[str]]]


class DeferredParameters:
    """The node's set-parameter services, each request prepared on a worker thread."""

    def __init__(self, node: Any, prepare: Callable[[List[Parameter]], Any],
                 finish: Callable[[], Callable[[], None]]):
        """
        Take over the node's ``set_parameters`` and ``set_parameters_atomically`` services.

        Call before the node is added to an executor.

        :param node: the rclpy node (its parameter services started)
        :param prepare: runs on the worker thread: what the on-set hook needs for a change
            (the node keeps it in :attr:`prepared` while rclpy sets the parameters)
        :param finish: runs in the executor's thread after a change went through rclpy; it
            returns the follow-up work that runs on the worker before the reply (and that
            may return a callable to run back in the executor's thread), or None
        """
        self._node = node
        self._prepare = prepare
        self._finish = finish
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix='rw_params')
        #: the requests waiting for their turn, in order; whether one is in flight or paced
        self._waiting: List[_Waiting] = []
        self._busy = self._pacing = False
        self._pace_timer = None
        #: time.monotonic() of the answer of the last peer's change [s], and its own time [s]
        self._last_change = -float('inf')
        self._last_cost = 0.0
        #: (worker job, future of the awaiting coroutine), in submission order
        self._jobs: List[Tuple[concurrent.futures.Future, Future]] = []
        # the executor looks at the worker's jobs while there are some: nothing crosses from
        # the worker into the executor (rclpy's executors are not thread-safe).
        # Steady time: with use_sim_time a simulator waiting for the reply stops the clock.
        # the services' coroutines wait for this timer: on a SingleThreadedExecutor they and
        # it must not share a mutually exclusive group (the EventsExecutor ignores groups)
        self._group = ReentrantCallbackGroup()
        self._poll = node.create_timer(POLL_PERIOD_S, self._on_poll,
                                       clock=Clock(clock_type=ClockType.STEADY_TIME),
                                       autostart=False,       # runs only while a job does
                                       callback_group=self._group)
        #: what ``prepare`` returned for the change rclpy is setting now (None otherwise)
        self.prepared: Any = None
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        callbacks = {SetParameters: self._set_parameters,
                     SetParametersAtomically: self._set_parameters_atomically}
        taken = [srv for srv in node.services if srv.srv_type in callbacks]
        if len(taken) != 2:
            raise RuntimeError('the node has no parameter services to take over')
        for srv in taken:
            srv.callback = callbacks[srv.srv_type]
            srv.callback_group = self._group
            self._group.add_entity(srv)

    def close(self) -> None:
        """Stop the worker (a change being prepared is finished first) and the poll timer."""
        self._worker.shutdown(wait=True, cancel_futures=True)
        self._poll.cancel()
        self._node.destroy_timer(self._poll)
        if self._pace_timer is not None:
            self._node.destroy_timer(self._pace_timer)
            self._pace_timer = None

    def submit(self, params: List[Parameter],
               done: Callable[[SetParametersResult], None], source: Optional[str] = None
               ) -> None:
        """
        Set a change the node asks for itself (``wheel_enabled``, the health monitor).

        It goes the way of a request (prepared off the command path, in order with the
        requests); ``done(result)`` runs in the executor's thread once it is in force or
        refused. Call from the executor's thread.

        :param params: the parameters to set
        :param done: what to do with the result
        :param source: a peer's change (``'wheel_enabled'``): paced and superseded like a
            service request of its kind; None: the node's own, never delayed or superseded
        """
        key = None if source is None else _key(source, params)

        async def change() -> None:
            done(await self._set(params, key))
        self._node.executor.create_task(change())

    # ------------------------------------------------------------------ the services
    async def _set_parameters(self, request: Any, response: Any) -> Any:
        for k, p in enumerate(request.parameters):   # one by one, as rclpy's own service does
            params = [Parameter.from_parameter_msg(p)]    # (a request is paced, not each one)
            response.results.append(await self._set(params, _key('service', params), k == 0))
        return response

    async def _set_parameters_atomically(self, request: Any, response: Any) -> Any:
        params = [Parameter.from_parameter_msg(p) for p in request.parameters]
        response.result = await self._set(params, _key('service', params))
        return response

    async def _set(self, params: List[Parameter], key: Key = None,
                   paced: bool = True) -> SetParametersResult:
        """
        Prepare, set and finish one change, after every change asked before it.

        :param params: the change
        :param key: its coalescing key, None: the node's own change (never superseded or
            delayed)
        :param paced: a peer's change waits as :data:`PACE_FACTOR` says (not the second and
            later parameters of one ``set_parameters`` request)
        :return: the result
        """
        entry = _Waiting(key, paced and key is not None, Future())
        for earlier in [e for e in self._waiting if _supersedes(key, e.key)]:
            self._waiting.remove(earlier)          # answered now: no burst of replies later
            earlier.turn.set_result(False)
        self._waiting.append(entry)
        self._dispatch()
        if not await entry.turn:
            return SetParametersResult(successful=False, reason=SUPERSEDED)
        start = time.monotonic()
        try:
            try:
                self.prepared = await self._off_thread(lambda: self._prepare(params))
            except Exception:                      # noqa: B902 - the on-set hook builds it
                self.prepared = None
            try:
                result = self._node.set_parameters_atomically(params)
            except ParameterNotDeclaredException as exc:
                result = SetParametersResult(successful=False, reason=str(exc))
            finally:
                self.prepared = None
            follow_up = self._finish() if result.successful else None
            if follow_up is not None:
                then = await self._off_thread(follow_up)
                if then is not None:
                    then()
            return result
        finally:
            if key is not None:
                self._last_change = time.monotonic()
                self._last_cost = self._last_change - start
            self._busy = False
            self._dispatch()

    def _dispatch(self) -> None:
        """Give the first waiting change its turn once none is in flight and its pace allows."""
        if self._busy or self._pacing or not self._waiting:
            return
        head = self._waiting[0]
        wait = (self._last_change + min(PACE_FACTOR * self._last_cost, MAX_PACE_S)
                - time.monotonic()) if head.paced else 0.0
        if wait > 0.0:                             # a later request may supersede it meanwhile
            self._pacing = True
            self._pace_timer = self._node.create_timer(
                wait, self._paced, clock=Clock(clock_type=ClockType.STEADY_TIME),
                callback_group=self._group)
            return
        self._waiting.pop(0)
        self._busy = True
        head.turn.set_result(True)

    def _paced(self) -> None:
        """End the pace (a one-shot timer): the first waiting change may go."""
        timer, self._pace_timer = self._pace_timer, None
        if timer is not None:
            self._node.destroy_timer(timer)
        self._pacing = False
        self._dispatch()

    def _off_thread(self, fn: Callable[[], Any]) -> Future:
        """Run ``fn`` on the worker; the future completes in the executor's thread."""
        future = Future()
        self._jobs.append((self._worker.submit(fn), future))
        if self._poll.is_canceled():
            self._poll.reset()
        return future

    def _on_poll(self) -> None:
        """Hand what the worker finished to the coroutines awaiting it (executor thread)."""
        if not self._jobs:
            return
        waiting = []
        for job, future in self._jobs:
            if not job.done():
                waiting.append((job, future))
            elif job.exception() is not None:
                future.set_exception(job.exception())
            else:
                future.set_result(job.result())
        self._jobs = waiting
        if not waiting:
            self._poll.cancel()


class _Waiting(NamedTuple):
    """A request waiting for its turn."""

    key: Key                #: its coalescing key
    paced: bool             #: it waits for the pace of the change before it
    turn: Future            #: True: its turn; False: superseded by a later request


def _supersedes(later: Key, earlier: Key) -> bool:
    """Tell whether a later request makes an earlier one of the same source needless."""
    return (later is not None and earlier is not None and later[0] == earlier[0]
            and earlier[1] <= later[1])


def _key(source: str, params: List[Parameter]) -> Key:
    """Return the coalescing key of a peer's request: its source and parameter names."""
    return source, frozenset(p.name for p in params)
