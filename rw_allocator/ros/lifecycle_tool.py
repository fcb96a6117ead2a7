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
A managed node's lifecycle over the lifecycle_msgs services (``rw-allocator lifecycle``).

A stand-in for ``ros2 lifecycle``: ``get_state``, ``get_available_transitions`` and
``change_state`` of the node, called by a :class:`~rw_allocator.ros.param_tool.ServiceTool`
(bounded waits). A transition is asked for by its label (``configure``, ``activate``,
``deactivate``, ``cleanup``, ``shutdown``), as ``ros2 lifecycle set`` does; one the current
state does not offer is refused before anything is sent. ``change_state`` answers only
success or failure; the reason of a failure is in the node's log, so the tool reads the
node's ``/rosout`` (transient local: also what was logged before the subscription matched)
and gives the node's warnings and errors logged during the transition as the reason.
"""

from __future__ import annotations

import time
from typing import List, Tuple

from lifecycle_msgs.srv import ChangeState, GetAvailableTransitions, GetState
from rcl_interfaces.msg import Log
from rclpy.qos import QoSDurabilityPolicy, QoSProfile, QoSReliabilityPolicy
from rw_allocator.ros.param_tool import POLL_S, Refused, ServiceTool, ToolError

#: The transitions a user asks for by name.
TRANSITIONS = ('configure', 'activate', 'deactivate', 'cleanup', 'shutdown')

#: The services of a managed node that :class:`LifecycleTool` calls.
LIFECYCLE_SERVICES = {'get_state': GetState, 'change_state': ChangeState,
                      'get_available_transitions': GetAvailableTransitions}

#: Longest wait for the node's log line of a failed transition [s].
REASON_TIMEOUT_S = 1.0

#: Log levels given as the reason of a failure (rcl_interfaces/Log WARN and above).
REASON_LEVEL = Log.WARN

_ROSOUT_QOS = QoSProfile(depth=1000, reliability=QoSReliabilityPolicy.RELIABLE,
                         durability=QoSDurabilityPolicy.TRANSIENT_LOCAL)


class LifecycleTool(ServiceTool):
    """Read and change the lifecycle state of one managed node."""

    def __init__(self, node: str, **timeouts: float):
        """
        Start the client and wait for the node's lifecycle services.

        :param node: the remote node, e.g. ``/sc1/allocator_node``
        :param timeouts: ``discovery_timeout_s``, ``call_timeout_s``
        :raises NodeNotFound: the services did not appear in time (not a managed node, or
            not running)
        """
        super().__init__(node, 'rw_allocator_lifecycle', **timeouts)
        self.logger_name = self.target.strip('/').replace('/', '.')
        self.log: List[Tuple[int, int, str]] = []       # (stamp [ns], level, text)
        try:
            self.srv = self.clients(LIFECYCLE_SERVICES)
        except ToolError:
            self.close()
            raise
        self.node.create_subscription(Log, '/rosout', self._on_log, _ROSOUT_QOS)

    def _on_log(self, msg: Log) -> None:
        if msg.name == self.logger_name and msg.level >= REASON_LEVEL:
            stamp = msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec
            self.log.append((stamp, msg.level, msg.msg))

    def state(self) -> str:
        """
        Get the node's current state.

        :return: its label, e.g. ``'unconfigured'``, ``'inactive'``, ``'active'``
        """
        return self.call(self.srv['get_state'], GetState.Request()).current_state.label

    def transitions(self) -> List[Tuple[str, str]]:
        """
        List the transitions the current state offers.

        :return: (transition label, goal state label) pairs
        """
        res = self.call(self.srv['get_available_transitions'],
                        GetAvailableTransitions.Request())
        return [(t.transition.label, t.goal_state.label) for t in res.available_transitions]

    def change(self, label: str) -> str:
        """
        Run one transition.

        :param label: ``'configure'``, ``'activate'``, ``'deactivate'``, ``'cleanup'``,
            ``'shutdown'``
        :return: the state the node is in afterwards
        :raises Refused: the current state offers no such transition, or the node's
            transition callback failed (the reason: its warnings and errors logged meanwhile,
            verbatim, or its state when it logged none)
        """
        before = self.state()
        ids = {}
        res = self.call(self.srv['get_available_transitions'],
                        GetAvailableTransitions.Request())
        for t in res.available_transitions:
            ids.setdefault(t.transition.label, t.transition.id)
        if label not in ids:
            raise Refused(f'no {label!r} transition from state {before!r} (available: '
                          f'{", ".join(ids) or "none"})')
        t0 = time.time_ns()
        request = ChangeState.Request()
        request.transition.id = ids[label]
        request.transition.label = label
        ok = self.call(self.srv['change_state'], request).success
        after = self.state()
        if ok:
            return after
        reason = self._reason(t0)
        reason = reason.removeprefix(f'{label} failed: ')       # the node's own words
        raise Refused(f'{label} failed, the node is {after!r}: {reason}')

    def _reason(self, t0_ns: int) -> str:
        """Return the node's warnings and errors logged since ``t0_ns`` (waiting for them)."""
        end = time.monotonic() + REASON_TIMEOUT_S
        while True:
            lines = [text for stamp, _, text in self.log if stamp >= t0_ns]
            if lines or time.monotonic() >= end:
                break
            self.executor.spin_once(timeout_sec=POLL_S)
        return '; '.join(lines) if lines else 'the node logged no reason'
