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
The runtime's whole state as one value: :class:`RuntimeState`, replaced whole by each input.

It holds the :class:`~rw_allocator.runtime.snapshot.Snapshot` (the configuration in force, its
tables, the last report and the counters) and what the inputs left beside it: the time line,
the header stamps seen, the feed-forward, the momentum command, the timers' next times, the
step answered and not yet reported, and the diagnostic level's latch (:class:`Latch`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from types import MappingProxyType
from typing import Any, Callable, Mapping, Optional

import numpy as np

from rw_allocator.control.step import StepReport, StepState
from rw_allocator.runtime.snapshot import copied, Snapshot

_NO_STAMPS: Mapping[str, int] = MappingProxyType({})


@dataclass(frozen=True)
class Latch:
    """What the next ``/diagnostics`` must say, and what the last one said."""

    published: Optional[str] = None     #: level of the last diagnostics published
    period_spent: bool = False          #: this period's diagnostics went out at once
    last_fault: Optional[str] = None    #: the latest rejection, until reported
    clock_note: Optional[str] = None    #: the latest clock jump, until reported
    state_error: Optional[str] = None   #: why the last state-file write failed, None: ok


class Answered:
    """A step answered and not yet reported; its report is built once, when first asked."""

    __slots__ = ('t_ns', 'stamp_ns', 'state', 'tach_age', 'wheel_speeds', 'outputs', '_finish',
                 '_report')

    def __init__(self, t_ns: int, stamp_ns: int, finish: Callable[[], StepReport],
                 state: StepState, tach_age: float, wheel_speeds: Optional[np.ndarray]):
        """
        Keep what the step's report needs.

        :param t_ns: the step's time [ns]
        :param stamp_ns: its header stamp [ns]
        :param finish: builds the step's report (the step's ``command`` returned it)
        :param state: the step state it leaves
        :param tach_age: age of the wheel speeds it used [s]
        :param wheel_speeds: the wheel speeds it used [rad/s], None when none
        """
        self.t_ns, self.stamp_ns, self.state = t_ns, stamp_ns, state
        self.tach_age, self.wheel_speeds = tach_age, wheel_speeds
        self.outputs: Any = None        #: the step's Outputs, whose rest it builds
        self._finish: Optional[Callable[[], StepReport]] = finish
        self._report: Optional[StepReport] = None

    def report(self) -> StepReport:
        """Return the step's report, built on the first call."""
        if self._finish is not None:
            self._report, self._finish = self._finish(), None
        return self._report


@dataclass(frozen=True, eq=False)
class RuntimeState:
    """Everything the runtime knows between two inputs, replaced whole (:meth:`but`)."""

    snap: Snapshot                      #: configuration, tables, last report, counters
    last_now: int                       #: latest time seen [ns]
    diag_next: int                      #: next diagnostics tick of :meth:`advance` [ns]
    control_next: Optional[int] = None  #: next momentum-mode tick of :meth:`advance` [ns]
    status_t: Optional[int] = None      #: time of the last status that went out [ns]
    jumped_at: Optional[int] = None     #: time of the latest clock jump handled [ns]
    stamps: Mapping[str, int] = field(default_factory=lambda: _NO_STAMPS)  #: by topic [ns]
    feedforward: np.ndarray = field(default_factory=lambda: np.zeros(3))  #: [N m]
    feedforward_t: Optional[int] = None  #: its receive time [ns], None: none in force
    momentum_cmd: Optional[np.ndarray] = None   #: momentum command in force [N m s]
    deadline_missed: bool = False       #: the wheel speeds missed their QoS deadline
    #: False between a deactivation and the next activation or command: the wheels are then
    #: not ours, and the health monitor does not judge them
    commanding: bool = True
    pending: Optional[Answered] = None  #: the step answered, its report not yet taken
    latch: Latch = field(default_factory=Latch)  #: the diagnostic level's latch

    @property
    def momentum_mode(self) -> bool:
        """Tell whether a momentum command is in force (the control timer runs)."""
        return self.momentum_cmd is not None

    def tach_age(self, now: int) -> float:
        """Age of the wheel speeds at ``now`` [s]: inf without speeds or past their deadline."""
        snap = self.snap
        if snap.speeds is None or self.deadline_missed:
            return float('inf')
        return max((now - snap.speeds_t_ns) * 1e-9, 0.0)

    def but(self, **changes: Any) -> 'RuntimeState':
        """
        Return a copy with some fields changed (``dataclasses.replace`` without ``__init__``).

        :param changes: {field name: new value}
        :return: the new state
        :raises TypeError: a name that is not a field
        """
        return copied(self, _FIELDS, changes)


_FIELDS = frozenset(f.name for f in fields(RuntimeState))
