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

from dataclasses import dataclass, field, fields, replace
from types import MappingProxyType
from typing import Any, Callable, List, Mapping, Optional, Tuple

import numpy as np

from rw_allocator.control.step import StepReport, StepState
from rw_allocator.runtime.health_wiring import held_until
from rw_allocator.runtime.outputs import StatusOutput
from rw_allocator.runtime.snapshot import copied, settled, Snapshot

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
    #: (reading, ((t [ns], torques [N m] (n,)), ...)): the motor torques commanded since the
    #: reading (``snap.speeds``, the same object) was taken, each held from its time to the
    #: next one's (see :meth:`impulse`); kept only while the step's bounds may need them
    #: (``AllocationStep.impulse_needed``; None otherwise: the last torques then count as
    #: held since the reading, as for a reading that comes after them)
    #: ``(reading, None, step)`` marks a reading on which that step needs none
    held: Optional[Tuple[np.ndarray, Optional[Tuple[Tuple[int, np.ndarray], ...]], Any]] = None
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

    def segments(self) -> Tuple[Tuple[int, np.ndarray], ...]:
        """
        Return the torques held since the wheel speeds were taken: ((t [ns], u [N m]), ...).

        The torques in force when the reading came (``snap.last_torques``) count from the
        reading's time, then each command from its own; a command sent before a reading that
        arrives after it thus counts as held since the reading's stamp.
        """
        snap = self.snap
        held = self.held
        if held is not None and held[0] is snap.speeds and held[1] is not None:
            return held[1]
        if snap.speeds is None or snap.last_torques is None:
            return ()
        return ((snap.speeds_t_ns, snap.last_torques),)

    def impulse(self, now: int) -> Optional[np.ndarray]:
        """
        Return the motor torque commanded since the wheel speeds were taken, integrated [N m s].

        :param now: time [ns]
        :return: (n,), or None (no reading, or nothing held since it)
        """
        return held_impulse(self.segments(), now)

    def holding(self, now: int, u: np.ndarray) -> Optional[Tuple[Any, ...]]:
        """
        Return :attr:`held` once the torques u are commanded at ``now`` (None without speeds).

        Past :data:`MAX_SEGMENTS` the earlier torques are merged into one of the same impulse.
        """
        snap = self.snap
        speeds = snap.speeds
        if speeds is None:
            return None
        held = self.held
        if held is not None and held[0] is speeds and held[1] is not None:
            segs = held[1] + ((now, u),)
        else:
            segs = self.segments() + ((now, u),)
        if len(segs) > MAX_SEGMENTS:
            t0, end = segs[0][0], segs[-1][0]
            early = held_impulse(segs[:-1], end)
            segs = segs[-1:] if early is None or end <= t0 else (
                (t0, early / ((end - t0) * 1e-9)), segs[-1])
        return snap.speeds, segs, None

    def impulse_known_idle(self) -> bool:
        """Tell whether the step in force needs no impulse on the reading in force."""
        held, snap = self.held, self.snap
        return held is not None and held[2] is snap.step and held[0] is snap.speeds

    def but(self, **changes: Any) -> 'RuntimeState':
        """
        Return a copy with some fields changed (``dataclasses.replace`` without ``__init__``).

        :param changes: {field name: new value}
        :return: the new state
        :raises TypeError: a name that is not a field
        """
        return copied(self, _FIELDS, changes)


_FIELDS = frozenset(f.name for f in fields(RuntimeState))

#: Held torques kept per reading before the earlier ones are merged (:meth:`RuntimeState.holding`)
MAX_SEGMENTS = 64


def held_impulse(segments: Tuple[Tuple[int, np.ndarray], ...], now: int
                 ) -> Optional[np.ndarray]:
    """
    Integrate held torques up to ``now``: each from its time to the next one's [N m s].

    :param segments: ((t [ns], u [N m] (n,)), ...) in time order
    :param now: end of the last one [ns]
    :return: (n,), or None when none was held for any time
    """
    if not segments:
        return None
    times = [t for t, _ in segments] + [now]
    held = [max(b - a, 0) * 1e-9 for a, b in zip(times, times[1:])]
    if not any(held):
        return None
    return np.dot(held, np.array([u for _, u in segments]))


def jumped(s: RuntimeState, now: int) -> RuntimeState:
    """
    Return the state after a clock jump to ``now`` [ns] (the jump counted and noted).

    The stamp history, the wheel speeds (their age is unknown on the new time line), the speed
    targets of the topic, the feed-forward and the step state are dropped, the health monitor
    restarts, both timers and the status rate restart from ``now``.
    """
    delta_s = (now - s.last_now) * 1e-9
    snap = s.snap
    monitor = snap.health_monitor
    note = (f'clock jumped {"back" if delta_s < 0 else "forward"} {abs(delta_s):.3f} s: '
            f'stamps, wheel speeds, speed targets, feed-forward and wheel health reset')
    return s.but(
        snap=snap.but(clock_jumps=snap.clock_jumps + 1, speeds=None, speeds_t_ns=0,
                      step_state=StepState(), speed_targets=None, health=None,
                      health_state=None if monitor is None else monitor.initial()),
        stamps=_NO_STAMPS, feedforward_t=None, deadline_missed=False,
        diag_next=now + snap.diagnostics_period_ns, last_now=now, jumped_at=now,
        control_next=(now + snap.control_period_ns) if s.momentum_mode else s.control_next,
        status_t=None, latch=replace(s.latch, clock_note=note))


def reported(s: RuntimeState, answered: Answered) -> Tuple[RuntimeState, List[Any]]:
    """
    Return the state after an answered step's report is taken, and its status to publish.

    The :class:`StatusOutput` goes out at most at ``status_rate_hz``: when that is 0, or at
    least one period has passed on the step times since the last step whose status went out
    (the first step, and the first after a clock jump, always). The report is kept whatever
    the rate, so the diagnostic level and the counters follow every step.

    :param s: the state, ``answered`` pending in it
    :param answered: the step
    :return: (the new state, [] or [the step's StatusOutput])
    """
    report = answered.report()
    t, old = answered.t_ns, s.snap
    snap = settled(old, report, answered.state)
    if old.health_monitor is not None:
        snap = snap.but(**held_until(old, t))
    out: List[Any] = []
    status_t = s.status_t
    period = old.status_period_ns
    if period == 0 or status_t is None or t - status_t >= period:
        status_t = t
        out.append(StatusOutput(t, answered.stamp_ns, old.config, report, answered.tach_age,
                                answered.wheel_speeds, snap.health, old.inputs_lost,
                                old.commands_dropped))
    return s.but(snap=snap, pending=None, status_t=status_t), out
