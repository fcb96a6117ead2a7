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
The diagnostic level and when ``/diagnostics`` go out: one status per period, a change at once.

The period's status goes out at once when the level changes (OK -> ERROR on the first bad
input, say); it then stands for the period, and the period's tick publishes only a level
change that came after it. Otherwise the tick publishes. So in any time window ``W`` at most
``W * diagnostics_rate_hz + 2`` statuses go out, a level change is published at the latest one
period after it happened, and every status carries the level at its time (a bad input since
the previous status makes it ERROR). A rejection's text and a clock jump's note are reported
once, with the next status.
"""

from __future__ import annotations

from dataclasses import replace
from typing import List, Optional, Tuple

from rw_allocator.control.step import tach_fresh
from rw_allocator.runtime.outputs import DiagnosticOutput
from rw_allocator.runtime.snapshot import settled, Snapshot
from rw_allocator.runtime.state import RuntimeState
from rw_allocator.runtime.status import diagnostic_name, health_texts, status_level

#: The note diagnostics add while the wheel speeds' QoS deadline is missed.
DEADLINE_NOTE = ('wheel speeds missed their QoS deadline: null-space feedback and momentum '
                 'limiting off')


def level(s: RuntimeState, now: int, snap: Optional[Snapshot] = None) -> Tuple[str, str, float]:
    """
    Return the diagnostic level at ``now``, its message and the tach age [s].

    :param s: the runtime state
    :param now: time [ns]
    :param snap: the snapshot to judge (default: the state's)
    """
    snap = s.snap if snap is None else snap
    cfg, latch = snap.config, s.latch
    age = s.tach_age(now)
    notes = []
    stale = not tach_fresh(age, cfg.tach_timeout)
    if snap.speeds is not None and not s.deadline_missed and stale:
        notes.append(f'tachometer stale ({age:.3g} s > tach_timeout {cfg.tach_timeout:g} s)')
    if s.deadline_missed:                          # the watchdog speaks before the next step
        notes.append(DEADLINE_NOTE)
    if latch.clock_note is not None:
        notes.append(latch.clock_note)
    errors = [] if latch.state_error is None else [
        f'state not persisted ({latch.state_error}): a restart would lose the runtime changes']
    health_errors, health_notes = health_texts(cfg, snap.health, snap.health_disabled)
    level_, message = status_level(snap.report, cfg, latch.last_fault is not None,
                                   notes + health_notes, errors + health_errors)
    if latch.last_fault is not None:
        message = f'rejected input ({latch.last_fault}); ' + message
    return level_, message, age


def diagnostics_at(s: RuntimeState, now: int, node_name: str) -> DiagnosticOutput:
    """
    Return the status the next diagnostics would carry at ``now`` (nothing published).

    A step answered and not yet reported counts as settled: the status carries its report
    (built now, and kept for the status that still goes out), never the report before it.

    :param s: the runtime state
    :param now: time [ns]
    :param node_name: the node's fully qualified name
    """
    snap = s.snap
    if s.pending is not None:
        snap = settled(snap, s.pending.report(), s.pending.state)
    level_, message, tach_age = level(s, now, snap)
    return DiagnosticOutput(now, level_, message, snap.config, snap.report, tach_age,
                            s.deadline_missed, snap.faults, snap.clock_jumps,
                            s.latch.state_error is None, snap.scaled, snap.health,
                            snap.health_disabled, diagnostic_name(node_name),
                            inputs_lost=snap.inputs_lost,
                            commands_dropped=snap.commands_dropped)


def _publish(s: RuntimeState, now: int, node_name: str,
             period_spent: bool) -> Tuple[RuntimeState, List[DiagnosticOutput]]:
    """Publish the status; the notes it carries are reported, once."""
    out = diagnostics_at(s, now, node_name)
    latch = replace(s.latch, published=out.level, period_spent=period_spent, last_fault=None,
                    clock_note=None)
    return s.but(latch=latch), [out]


def on_change(s: RuntimeState, now: int,
              node_name: str) -> Tuple[RuntimeState, List[DiagnosticOutput]]:
    """
    Return the diagnostics to publish at once: on a level change, once per period.

    :param s: the runtime state
    :param now: time [ns]
    :param node_name: the node's fully qualified name
    :return: (the new state, [] or the status)
    """
    if s.latch.period_spent or level(s, now)[0] == s.latch.published:
        return s, []                               # unchanged, or the period's tick says it
    return _publish(s, now, node_name, True)


def on_tick(s: RuntimeState, now: int,
            node_name: str) -> Tuple[RuntimeState, List[DiagnosticOutput]]:
    """
    Return the period's status (none when it went out at once and nothing changed since).

    :param s: the runtime state
    :param now: time [ns] of the diagnostics tick
    :param node_name: the node's fully qualified name
    :return: (the new state, [] or the status)
    """
    if s.latch.period_spent:
        # the status that went out at once stood for the period that ends now; a level
        # change since then goes out now and stands for the period that begins
        if level(s, now)[0] == s.latch.published:
            return s.but(latch=replace(s.latch, period_spent=False)), []
        return _publish(s, now, node_name, True)
    return _publish(s, now, node_name, False)
