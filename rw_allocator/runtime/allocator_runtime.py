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
The allocator's rules as a functional core: messages and times in, output records out.

:class:`AllocatorRuntime` is the whole ``allocator_node`` minus ROS: one ``handle_*(now, msg)``
per input returns what to publish, as records (:mod:`~rw_allocator.runtime.outputs`), over one
state value (:class:`~rw_allocator.runtime.state.RuntimeState`). ``allocator_node`` and the
offline replay both call it. A command's :class:`Outputs` give its wheel torques first and
build the step's report when an iteration reaches it, after the answer went out. Its parts:

- :mod:`~rw_allocator.runtime.state`: the state value;
- :mod:`~rw_allocator.runtime.snapshot`: the configuration in force and its swap;
- :mod:`~rw_allocator.runtime.checks`: the input rules (names, lengths, stamps, finiteness);
- :mod:`~rw_allocator.runtime.levels`: the diagnostic level and when ``/diagnostics`` go out;
- :mod:`~rw_allocator.runtime.health_wiring`: what the health monitor judges and disables;
- :mod:`~rw_allocator.runtime.outputs`: the records, and which goes to which topic.

Rules kept here: wheel speeds older than ``tach_timeout`` are not given to the step at all;
the feed-forward is added while younger than ``feedforward_timeout``; a ``now`` more than
``stamp_tolerance`` before the latest one is a clock jump (:meth:`handle_clock_jump`); inputs
the middleware lost and commands received while inactive are counted.
"""

from __future__ import annotations

from dataclasses import replace
from functools import partial
import math
from types import MappingProxyType
from typing import Any, Dict, List, Mapping, Optional, Tuple, Union

import numpy as np

from rw_allocator.config.config import (AllocatorConfig, config_from_parameters,
                                        speed_target_reasons)
from rw_allocator.control.health import HEALTH_FAILED
from rw_allocator.control.step import StepInputError, StepInputs, tach_fresh
from rw_allocator.runtime import levels, topics
from rw_allocator.runtime.checks import (array_of, checked_stamp, finite_vector, Refusal,
                                         velocities)
from rw_allocator.runtime.health_wiring import judged, outliers, outliers_reset
from rw_allocator.runtime.inputs import (jump_threshold_ns, MAX_JOINT_STATE_NAMES, NS,
                                         parameter_value, sec_nanosec, stamp_ns, vector_of)
from rw_allocator.runtime.levels import DEADLINE_NOTE
from rw_allocator.runtime.outputs import (CommandOutput, ConfigOutput, DiagnosticOutput,
                                          JointStateFields, NODE_NAME, Output, Outputs,
                                          ParameterRequest, Rejection, StatusOutput,
                                          TimerOutput)
from rw_allocator.runtime.snapshot import (build_step, Candidate, counted, Snapshot,
                                           swapped)
from rw_allocator.runtime.state import Answered, jumped, reported, RuntimeState
from rw_allocator.runtime.status import (CLOCK_JUMPS, COMMANDS_DROPPED, counter_key,
                                         COUNTERS, HEALTH_OUTLIERS, INPUT_FAULTS,
                                         INPUTS_LOST, SCALED_COMMANDS)

__all__ = [
    'AllocatorRuntime', 'build_step', 'Candidate', 'CommandOutput', 'ConfigOutput',
    'DEADLINE_NOTE', 'DiagnosticOutput', 'JointStateFields', 'jump_threshold_ns',
    'MAX_JOINT_STATE_NAMES', 'NODE_NAME', 'NS', 'Output', 'Outputs', 'ParameterRequest',
    'parameter_value', 'Rejection', 'sec_nanosec', 'Snapshot', 'stamp_ns', 'StatusOutput',
    'TimerOutput', 'vector_of']


#: Most periods a timer catches up in one :meth:`AllocatorRuntime.advance` (beyond, it skips
#: to its last due time, as an rcl timer that missed periods fires once).
MAX_CATCH_UP = 10_000


class AllocatorRuntime:
    """
    The node's rules with the time injected: one copy, run by the node and the replay.

    Timers: a caller with timers of its own (the node) calls :meth:`handle_control_tick` and
    :meth:`handle_diagnostics_tick` from them and runs its control timer as the
    :class:`TimerOutput` records say; a caller without (the replay, the tests) calls
    :meth:`advance` before each input, which runs both on the same schedule (diagnostics every
    period from the start, the control tick one period after the first momentum command).

    A step's report: the :class:`Outputs` of a command build it when an iteration reaches
    what follows the answer, or at the latest when the next call comes or a view below is
    read; what it publishes is always in the step's own outputs, so a report is never
    paired with another configuration or another step.
    """

    def __init__(self, config: AllocatorConfig, start_ns: int = 0,
                 node_name: str = '/' + NODE_NAME):
        """
        Start the allocator at ``start_ns`` (its diagnostics timer runs from there).

        :param config: the configuration (as the node's parameters give it)
        :param start_ns: the time the node starts [ns]
        :param node_name: fully qualified node name whose ``/parameter_events`` apply
        """
        snap = Snapshot.of(Candidate.of(config))
        self.node_name = node_name
        s = RuntimeState(snap, int(start_ns), int(start_ns) + snap.diagnostics_period_ns)
        # the level at the start: a change from it goes out at once, the start with a tick
        self._s = s.but(latch=replace(s.latch, published=levels.level(s, start_ns)[0]))

    # ------------------------------------------------------------------ read-only views
    @property
    def state(self) -> RuntimeState:
        """Return the runtime state: one value, replaced whole by the next input."""
        self._take_pending()
        return self._s

    @property
    def snapshot(self) -> Snapshot:
        """Return the snapshot in force (with the report of the latest step)."""
        return self.state.snap

    @property
    def config(self) -> AllocatorConfig:
        """Return the configuration in force."""
        return self._s.snap.config

    @property
    def faults(self) -> Dict[str, int]:
        """Return the rejected-input counters by kind (a copy)."""
        return dict(self.state.snap.faults)

    @property
    def steps(self) -> Tuple[int, int]:
        """Return the number of steps run: (torque commands, momentum-mode ticks)."""
        return self.state.snap.steps

    @property
    def scaled_commands(self) -> int:
        """Return the number of commands beyond the law, scaled along their direction."""
        return self.state.snap.scaled

    @property
    def clock_jumps(self) -> int:
        """Return the number of clock jumps handled (each counted once)."""
        return self.state.snap.clock_jumps

    @property
    def pending(self) -> bool:
        """Tell whether a step was answered and its report not yet taken."""
        return self._s.pending is not None

    @property
    def momentum_mode(self) -> bool:
        """Tell whether a momentum command is in force (the control timer runs)."""
        return self._s.momentum_mode

    @property
    def failed_wheels(self) -> Tuple[str, ...]:
        """
        Return the names of the wheels the health monitor failed (for ``lock`` tighten_only).

        Those it disabled and those its verdict holds failed (latched in report mode).
        """
        snap = self._s.snap
        names = list(snap.health_disabled)
        if snap.health is not None:
            names += [name for name, status in zip(snap.config.wheel_names, snap.health.status)
                      if status == HEALTH_FAILED and name not in names]
        return tuple(names)

    @property
    def deadline_missed(self) -> bool:
        """Tell whether the wheel speeds missed their QoS deadline since the last reading."""
        return self._s.deadline_missed

    # ------------------------------------------------------------------ configuration
    def validate(self, changes: Mapping[str, Any],
                 base: Optional[AllocatorConfig] = None) -> AllocatorConfig:
        """
        Validate a parameter change as a whole (no tables built, nothing applied).

        :param changes: {parameter name: value}
        :param base: the configuration they are merged into (default: the one in force)
        :return: the validated configuration, for :meth:`Candidate.of`
        :raises ValueError: ``'invalid configuration: ...'`` with every reason
        """
        values = dict((self.config if base is None else base).parameters())
        values.update(changes)
        return config_from_parameters(values)

    def prepare(self, changes: Mapping[str, Any]) -> Candidate:
        """
        Validate a parameter change as a whole and build its tables (nothing is applied).

        :param changes: {parameter name: value}, merged into the configuration in force
        :return: the candidate, for :meth:`apply`
        :raises ValueError: ``'invalid configuration: ...'`` with every reason
        """
        return Candidate.of(self.validate(changes))

    def apply(self, candidate: Candidate, now_ns: Optional[int] = None) -> List[Output]:
        """
        Swap a prepared configuration in, between two inputs: one new snapshot.

        What stays valid carries over (:func:`~rw_allocator.runtime.snapshot.swapped`).

        :param candidate: from :meth:`prepare`
        :param now_ns: time [ns] of the change (default: the latest time seen)
        :return: a :class:`TimerOutput` when the control period changed, and a
            :class:`ConfigOutput` when the effective parameters changed
        """
        self._take_pending()
        out: List[Output] = []
        s = self._s
        snap = swapped(s.snap, candidate)
        self._s = s.but(snap=snap)
        t = s.last_now if now_ns is None else int(now_ns)
        if snap.control_period_ns != s.snap.control_period_ns:
            out.append(TimerOutput(t, s.momentum_mode, snap.control_period_ns))
        if candidate.config != s.snap.config:
            out.append(ConfigOutput(t, candidate.config, self.node_name, candidate.yaml))
        return out

    def change_parameters(self, now_ns: int, changes: Mapping[str, Any],
                          fault: str) -> List[Output]:
        """
        Prepare and apply a parameter change, or count it as ``fault`` (offline routing).

        :param now_ns: time [ns]
        :param changes: {parameter name: value}
        :param fault: rejection kind when the change is invalid
        :return: the rejection (and diagnostics), or what :meth:`apply` returns
        """
        try:
            candidate = self.prepare(changes)
        except ValueError as exc:
            return self.reject(now_ns, fault, str(exc))
        return self.apply(candidate, now_ns)

    def announce(self, now_ns: int) -> List[Output]:
        """
        Return the configuration in force, for ``~/config`` and the markers (at activation).

        :param now_ns: time [ns]
        :return: the :class:`ConfigOutput`
        """
        self._take_pending()
        self._s = self._s.but(commanding=True)
        return [ConfigOutput(now_ns, self.config, self.node_name)]

    def deactivate(self, now_ns: int) -> List[Output]:
        """
        Stop commanding the wheels (lifecycle deactivate, shutdown, Ctrl-C): one zero command.

        Momentum mode ends and the feed-forward is dropped; the configuration, the wheel speeds
        and the counters stay. What the wheels do while inactive is not ours to judge: the
        health monitor starts anew at the next reading after the activation.

        :param now_ns: time [ns] of the deactivation (the zero command's time and stamp)
        :return: the control timer's stop (in momentum mode), then the
            :class:`CommandOutput` of zero torques [N m] for every configured wheel
        """
        self._take_pending()
        out: List[Output] = []
        s, now = self._s, int(now_ns)
        snap = s.snap
        if s.momentum_mode:
            out.append(TimerOutput(now, False, snap.control_period_ns))
        health = {}
        if snap.health_monitor is not None:
            health = {'health_state': snap.health_monitor.restart(snap.health_state),
                      'health_impulse': None, 'health_held_s': 0.0, 'health_since_ns': None}
        names = snap.config.wheel_names
        self._s = s.but(snap=snap.but(last_torques=np.zeros(len(names)), **health),
                        momentum_cmd=None, control_next=None, feedforward_t=None,
                        feedforward=np.zeros(3), commanding=False)
        return out + [CommandOutput(now, now, names, np.zeros(len(names)))]

    def reset_counters(self, now_ns: int) -> Tuple[Dict[str, int], List[Output]]:
        """
        Zero the diagnostics counters (the ``~/reset_counters`` service).

        The step counters (:attr:`steps`) and a rejection not yet reported stay.

        :param now_ns: time [ns]
        :return: ({counter as the diagnostics name it (:data:`COUNTERS`): count before the
            reset}, what to publish)
        """
        out = self._enter(now_ns)
        snap = self._s.snap
        before = {counter_key(kind): count for kind, count in snap.faults.items()}
        before.update({SCALED_COMMANDS: snap.scaled, CLOCK_JUMPS: snap.clock_jumps,
                       INPUTS_LOST: snap.inputs_lost, COMMANDS_DROPPED: snap.commands_dropped,
                       HEALTH_OUTLIERS: outliers(snap)})
        self._s = self._s.but(snap=snap.but(
            faults=MappingProxyType(dict.fromkeys(INPUT_FAULTS, 0)), scaled=0, clock_jumps=0,
            inputs_lost=0, commands_dropped=0, **outliers_reset(snap)))
        return {name: before[name] for name in COUNTERS}, out + self._level_change(now_ns)

    def reject(self, now_ns: int, kind: str, text: str) -> List[Output]:
        """
        Count a rejected input and report it (also for a refused :class:`ParameterRequest`).

        The rejection is in the next diagnostics (ERROR); they go out at once only when the
        level changes, so a flood of bad inputs does not flood ``/diagnostics``.

        :param now_ns: time [ns]
        :param kind: one of :data:`INPUT_FAULTS`
        :param text: what was wrong
        :return: the :class:`Rejection`, and the diagnostics when the level changed
        """
        self._take_pending()
        s = self._s
        self._s = s.but(snap=s.snap.but(faults=counted(s.snap.faults, kind)),
                        latch=replace(s.latch, last_fault=f'{kind}: {text}'))
        return [Rejection(now_ns, kind, text)] + self._level_change(now_ns)

    def diagnostics_at(self, now_ns: int) -> DiagnosticOutput:
        """
        Return the status the next diagnostics would carry at ``now_ns`` (nothing published).

        :param now_ns: time [ns]
        :return: the status of the latest step (an answered one included), notes pending
        """
        return levels.diagnostics_at(self._s, now_ns, self.node_name)

    # ------------------------------------------------------------------ time and timers
    def handle_clock_jump(self, now_ns: int) -> List[Output]:
        """
        Handle a jump of the clock (the node's jump callback; or seen as ``now`` going back).

        The stamp history, the wheel speeds (their age is unknown on the new time line), the
        speed targets of the topic, the feed-forward and the step state are dropped, the
        health monitor restarts, both timers and the status rate restart from ``now_ns``,
        the jump is counted and the next diagnostics say so (WARN). A jump already handled
        at this same time is not counted again.

        :param now_ns: the time after the jump [ns]
        :return: the diagnostics when the level changed
        """
        self._take_pending()
        return self._jump(now_ns)

    def advance(self, now_ns: int) -> List[Output]:
        """
        Run the timers due at or before ``now_ns``, in time order (for callers without timers).

        :param now_ns: the time [ns]
        :return: what they published
        """
        out = self._enter(now_ns)
        self._skip_missed(now_ns)
        while True:
            s = self._s
            ctl = s.control_next if s.momentum_mode else None
            due = [t for t in (ctl, s.diag_next) if t is not None and t <= now_ns]
            if not due:
                return out
            t = min(due)
            if ctl == t:                        # the control timer was created first
                self._s = s.but(control_next=ctl + s.snap.control_period_ns)
                out += self._control(t)
            else:
                self._s = s.but(diag_next=s.diag_next + s.snap.diagnostics_period_ns)
                out += self._tick(t)

    def _skip_missed(self, now_ns: int) -> None:
        """
        Let a timer more than :data:`MAX_CATCH_UP` periods behind skip to its last due time.

        An rcl timer that missed periods fires once; a replay catches up every tick of an
        ordinary gap, but a time far ahead (a stamp decades off) must not cost a tick per
        period.
        """
        s = self._s
        changes = {}
        for name, period in (('diag_next', s.snap.diagnostics_period_ns),
                             ('control_next', s.snap.control_period_ns)):
            t = getattr(s, name)
            if t is not None and period > 0 and now_ns - t > MAX_CATCH_UP * period:
                changes[name] = t + (now_ns - t) // period * period
        if changes:
            self._s = s.but(**changes)

    def handle_control_tick(self, now_ns: int) -> Outputs:
        """
        Run one momentum-mode control tick (the control timer; nothing outside momentum mode).

        :param now_ns: time [ns] (also the stamp of its outputs)
        :return: the :class:`CommandOutput` (or the step's rejection), then the step's report
        """
        return self._control(now_ns, self._enter(now_ns))

    def handle_diagnostics_tick(self, now_ns: int) -> List[Output]:
        """
        Report the status of the latest step (the diagnostics timer).

        :param now_ns: time [ns]
        :return: the :class:`DiagnosticOutput`; none when this period's status went out at
            once and the level has not changed since
        """
        out = self._enter(now_ns)
        if not any(isinstance(o, DiagnosticOutput) for o in out):
            out += self._tick(now_ns)
        return out

    # ------------------------------------------------------------------ commands
    def handle_torque(self, now_ns: int, msg: Any) -> Outputs:
        """
        Handle a ``torque_command`` (Vector3Stamped [N m]): ends momentum mode, one step.

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: the :class:`CommandOutput` first (or the rejection), then the step's
            :class:`StatusOutput` and diagnostics of a level change, built when reached
        """
        after = self._enter(now_ns)           # a clock jump's diagnostics follow the answer
        torque_B = self._vector(now_ns, topics.TORQUE_COMMAND, msg)
        if isinstance(torque_B, tuple):
            return Outputs(self.reject(now_ns, *torque_B) + after)
        s = self._s
        if s.momentum_mode:                      # the control timer stops after the answer
            after.insert(0, TimerOutput(now_ns, False, s.snap.control_period_ns))
            self._s = s = s.but(momentum_cmd=None)
        if s.feedforward_t is not None and (
                (now_ns - s.feedforward_t) * 1e-9 <= s.snap.config.feedforward_timeout):
            torque_B = torque_B + s.feedforward
        speeds, age = self._tach_inputs(now_ns)
        # dt: the horizon of the speed and momentum headroom, the loop period
        inputs = StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=age, dt=s.snap.dt,
                            wheel_speed_targets=s.snap.speed_targets,
                            impulse=self._impulse(speeds, now_ns))
        return self._answer(now_ns, stamp_ns(msg.header.stamp) or now_ns, inputs, age, after)

    def handle_momentum(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle a ``momentum_command`` (Vector3Stamped [N m s]): momentum mode.

        The first one starts the control timer (first tick one period later).

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: the rejection, or the control timer's start
        """
        out = self._enter(now_ns)
        momentum_B = self._vector(now_ns, topics.MOMENTUM_COMMAND, msg)
        if isinstance(momentum_B, tuple):
            return out + self.reject(now_ns, *momentum_B)
        s = self._s
        if s.momentum_mode:
            self._s = s.but(momentum_cmd=momentum_B)
            return out
        period = s.snap.control_period_ns
        self._s = s.but(momentum_cmd=momentum_B, control_next=now_ns + period)
        return out + [TimerOutput(now_ns, True, period)]

    def handle_feedforward(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle a ``torque_feedforward`` (Vector3Stamped [N m]), added to later torque commands.

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection only)
        """
        out = self._enter(now_ns)
        torque_B = self._vector(now_ns, topics.TORQUE_FEEDFORWARD, msg)
        if isinstance(torque_B, tuple):
            return out + self.reject(now_ns, *torque_B)
        self._s = self._s.but(feedforward=torque_B, feedforward_t=now_ns)
        return out

    # ------------------------------------------------------------------ wheel inputs
    def handle_joint_state(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_speeds`` (JointState, velocity [rad/s], names in any order).

        The names follow :func:`~rw_allocator.runtime.checks.velocities`.

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection, or the health monitor's disable request)
        """
        out = self._enter(now_ns)
        speeds = velocities(self.config.wheel_names, topics.WHEEL_SPEEDS, msg)
        if isinstance(speeds, tuple):
            return out + self.reject(now_ns, *speeds)
        return out + self._accept_speeds(now_ns, topics.WHEEL_SPEEDS, speeds,
                                         stamp_ns(msg.header.stamp))

    def handle_speed_array(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_speeds_array`` (Float64MultiArray [rad/s], configured order, n values).

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection, or the health monitor's disable request)
        """
        out = self._enter(now_ns)
        speeds = array_of(topics.WHEEL_SPEEDS_ARRAY, msg.data, self.config.n)
        if isinstance(speeds, tuple):
            return out + self.reject(now_ns, *speeds)
        return out + self._accept_speeds(now_ns, topics.WHEEL_SPEEDS_ARRAY, speeds, None)

    def handle_speed_targets(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_speed_targets`` (JointState, velocity [rad/s], names as wheel_speeds).

        The values must be finite and within each wheel's ``max_speed`` and
        ``max_momentum``. Accepted targets replace the ``wheel_speed_targets`` parameter's for
        every later step, until the wheels change or the clock jumps.

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection only)
        """
        out = self._enter(now_ns)
        topic, cfg = topics.WHEEL_SPEED_TARGETS, self.config
        targets = velocities(cfg.wheel_names, topic, msg)
        why: Optional[Refusal] = targets if isinstance(targets, tuple) else None
        if why is None and not np.isfinite(targets).all():
            why = ('nonfinite', f'{topic} has NaN or Inf')
        if why is None:
            reasons = speed_target_reasons(targets, cfg.max_speed, cfg.inertia, cfg.h_max,
                                           topic)
            why = ('invalid_input', '; '.join(reasons)) if reasons else self._stamp(
                now_ns, topic, stamp_ns(msg.header.stamp))
        if why is not None:
            return out + self.reject(now_ns, *why)
        targets.setflags(write=False)
        self._s = self._s.but(snap=self._s.snap.but(speed_targets=targets))
        return out

    def handle_wheel_enabled(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_enabled`` (UInt8MultiArray, one per wheel, 0 = failed).

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: a :class:`ParameterRequest` for ``enabled`` (fault ``invalid_enable``), or
            the rejection of a wrong length
        """
        out = self._enter(now_ns)
        flags = [int(f) for f in msg.data]
        n = self.config.n
        if len(flags) != n:
            return out + self.reject(now_ns, 'wrong_length',
                                     f'wheel_enabled has {len(flags)} values, expected {n}')
        return out + [ParameterRequest(
            now_ns, MappingProxyType({'enabled': [bool(f) for f in flags]}), 'invalid_enable')]

    def handle_parameter_event(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Apply a parameter change the node itself announced on ``/parameter_events``.

        Only the events of this allocator (:attr:`node_name`) and of parameters of the table
        count. An event is what the node accepted, so a change this configuration refuses is
        counted as ``invalid_input``.

        :param now_ns: receive time [ns]
        :param msg: rcl_interfaces/msg/ParameterEvent
        :return: what to publish
        """
        out = self._enter(now_ns)
        if msg.node != self.node_name:
            return out
        known = self.config.parameters()
        changes = {p.name: parameter_value(p.value)
                   for p in list(msg.new_parameters) + list(msg.changed_parameters)
                   if p.name in known}
        return out + (self.change_parameters(now_ns, changes, 'invalid_input')
                      if changes else [])

    # ------------------------------------------------------------------ the node's notes
    def handle_state_write(self, now_ns: int, error: Optional[str]) -> List[Output]:
        """
        Note how the last write of the state file went (the node, after each runtime change).

        A failed write is latched: diagnostics are ERROR until a write succeeds.

        :param now_ns: time [ns]
        :param error: why the write failed (one line), None when it succeeded
        :return: the diagnostics, when the level changed
        """
        out = self._enter(now_ns)
        self._s = self._s.but(latch=replace(self._s.latch, state_error=error))
        return out + self._level_change(now_ns)

    def handle_lost(self, now_ns: int, count: int) -> List[Output]:
        """
        Count inputs the middleware lost before the node took them (``message_lost``).

        :param now_ns: time [ns]
        :param count: how many were lost since the previous report of the loss
        :return: what to publish (nothing of its own: the count is in the next status)
        """
        out = self._enter(now_ns)
        snap = self._s.snap
        self._s = self._s.but(snap=snap.but(inputs_lost=snap.inputs_lost + int(count)))
        return out

    def handle_dropped(self, now_ns: int, count: int = 1) -> List[Output]:
        """
        Count commands received and not answered (the node inactive).

        :param now_ns: time [ns]
        :param count: how many
        :return: what to publish (nothing of its own: the count is in the next status)
        """
        out = self._enter(now_ns)
        snap = self._s.snap
        self._s = self._s.but(snap=snap.but(commands_dropped=snap.commands_dropped + int(count)))
        return out

    def handle_tach_deadline(self, now_ns: int) -> List[Output]:
        """
        Note that the wheel speeds missed their QoS deadline (the node's watchdog).

        Until the next wheel speeds, the tach data count as stale (age inf).

        :param now_ns: time [ns]
        :return: the diagnostics, when the level changed
        """
        out = self._enter(now_ns)
        self._s = self._s.but(deadline_missed=True)
        return out + self._level_change(now_ns)

    # ------------------------------------------------------------------ internals
    def _enter(self, now: int) -> List[Output]:
        """Take the rest of an answered step, then note the time (a jump when too far back)."""
        self._take_pending()
        s = self._s
        if now < s.last_now - s.snap.jump_ns:
            return self._jump(now)
        if now > s.last_now:
            self._s = s.but(last_now=now)
        return []

    def _jump(self, now: int) -> List[Output]:
        if self._s.jumped_at == now == self._s.last_now:
            return []                           # this jump is handled already
        self._s = jumped(self._s, now)
        return self._level_change(now)

    def _stamp(self, now: int, topic: str, ns: int) -> Optional[Refusal]:
        """Check and keep a header stamp; the refusal, or None."""
        if ns == 0:                             # unstamped: nothing to check or keep
            return None
        s = self._s
        got = checked_stamp(s.stamps, now, topic, ns, s.snap.jump_ns)
        if isinstance(got, tuple):
            return got
        if got is not s.stamps:
            self._s = s.but(stamps=got)
        return None

    def _vector(self, now: int, topic: str, msg: Any) -> Union[np.ndarray, Refusal]:
        """Return a Vector3Stamped's vector, or why it is refused."""
        v = getattr(msg, 'vector', msg)
        x, y, z = float(v.x), float(v.y), float(v.z)
        why = finite_vector(topic, x, y, z)
        if why is None:
            why = self._stamp(now, topic, stamp_ns(msg.header.stamp))
        return np.array([x, y, z]) if why is None else why

    def _accept_speeds(self, now: int, topic: str, speeds: np.ndarray,
                       stamp: Optional[int]) -> List[Output]:
        bound = self._s.snap.config.plausible_speed
        for v, top in zip(speeds.tolist(), bound):    # (floats: a third of numpy's cost)
            if not abs(v) <= top:                     # NaN compares False
                if not np.isfinite(speeds).all():
                    return self.reject(now, 'nonfinite', f'{topic} has NaN or Inf')
                return self._implausible(now, topic, speeds, np.array(bound))
        t = now
        if stamp is not None:
            why = self._stamp(now, topic, stamp)
            if why is not None:
                return self.reject(now, *why)
            t = stamp or now
        s = self._s
        old = s.snap
        snap = old.but(speeds=speeds, speeds_t_ns=t)
        if snap.health_monitor is None:
            self._s = s.but(snap=snap, deadline_missed=False)
            return []
        # speed commands in momentum mode (momentum_torque none): the torque is the drive's
        evidence = s.commanding and not (s.momentum_mode
                                         and snap.config.momentum_torque == 'none')
        snap, request, changed = judged(snap, now, t, old.speeds, old.speeds_t_ns, speeds,
                                        evidence)
        self._s = s.but(snap=snap, deadline_missed=False)
        out: List[Output] = [] if request is None else [request]
        return out + (self._level_change(now) if changed else [])

    def _implausible(self, now: int, topic: str, speeds: np.ndarray,
                     bound: np.ndarray) -> List[Output]:
        """Drop a reading beyond the plausible speeds, and the reading before it."""
        s = self._s
        self._s = s.but(snap=s.snap.but(speeds=None, speeds_t_ns=0))
        bad = np.nonzero(~(np.abs(speeds) <= bound))[0].tolist()
        return self.reject(now, 'implausible', (
            f'{topic}: wheel(s) {bad} at {speeds[bad].tolist()} rad/s, beyond '
            f'speed_plausibility x their top speed ({bound[bad].tolist()} rad/s): reading '
            f'dropped, static torque bounds until a plausible one'))

    def _tach_inputs(self, now: int) -> Tuple[Optional[np.ndarray], float]:
        """
        Return the wheel speeds the step gets (None: none) and their age [s].

        Speeds older than ``tach_timeout`` are not given to the step at all: stale data
        drive neither the null-space feedback nor the momentum limiting.
        """
        s = self._s
        age = s.tach_age(now)
        return (s.snap.speeds if tach_fresh(age, s.snap.config.tach_timeout) else None), age

    def _control(self, now: int, after: Optional[List[Output]] = None) -> Outputs:
        """Answer one momentum-mode tick (nothing outside momentum mode)."""
        after = [] if after is None else after
        s = self._s
        if not s.momentum_mode:
            return Outputs(after)
        speeds, age = self._tach_inputs(now)
        inputs = StepInputs(momentum_B=s.momentum_cmd, wheel_speeds=speeds, tach_age=age,
                            wheel_speed_targets=s.snap.speed_targets, dt=s.snap.dt,
                            impulse=self._impulse(speeds, now))
        return self._answer(now, now, inputs, age, after)

    def _impulse(self, speeds: Optional[np.ndarray], now: int):
        """Return the step's ``impulse`` input: the torques held since the reading, or None."""
        s = self._s
        return None if speeds is None or s.impulse_known_idle() else partial(s.impulse, now)

    def _answer(self, now: int, stamp: int, inputs: StepInputs, tach_age: float,
                after: List[Output]) -> Outputs:
        """Compute one step's wheel commands, then ``after``; the report follows them."""
        s = self._s
        snap = s.snap
        try:
            u, state, finish = snap.step.command(inputs, snap.step_state)
            # never publish a non-finite number (the sum of finite torques cannot overflow:
            # each is at most max_torque <= 1e100, and NaN or Inf in any makes it non-finite)
            refusal = None if math.isfinite(sum(u.tolist())) else (
                'nonfinite_output', f'allocation gave {u.tolist()}')
        except StepInputError as exc:
            refusal = ('invalid_input', str(exc))
        if refusal is not None:
            self._s = s.but(commanding=True)
            return Outputs(self.reject(now, *refusal) + after)
        speeds = None
        if inputs.momentum_B is not None:          # the speed commands h / J [rad/s]
            speeds = state.momentum_command / snap.step.inertia
        answered = Answered(now, stamp, finish, state, tach_age, inputs.wheel_speeds)
        # the new torques are held from now (kept while the reading's bounds may need them;
        # once the step needs none on this reading, that is noted and nothing more is kept)
        if inputs.impulse is None:
            held = s.held if inputs.wheel_speeds is not None else None
        elif snap.step.impulse_needed():
            held = s.holding(now, u)
        else:
            held = (snap.speeds, None, snap.step)
        if held is s.held:
            self._s = s.but(pending=answered, commanding=True)
        else:
            self._s = s.but(pending=answered, commanding=True, held=held)
        answer = CommandOutput(now, stamp, snap.config.wheel_names, u, speeds)
        answered.outputs = Outputs([answer] + after, lambda: self._settle(answered))
        return answered.outputs

    def _take_pending(self) -> None:
        """Build the rest of a step answered and not yet reported, into its own outputs."""
        pending = self._s.pending
        if pending is not None:
            pending.outputs.settle()

    def _settle(self, answered: Answered) -> List[Output]:
        """Take an answered step's report: the new state, what it publishes (its own outputs)."""
        if self._s.pending is not answered:      # taken already, by a later call
            return []
        old = self._s.snap
        self._s, out = reported(self._s, answered)
        if self._s.snap.status_key != old.status_key:
            out += self._level_change(answered.t_ns)
        return out

    def _level_change(self, now: int) -> List[Output]:
        self._s, out = levels.on_change(self._s, now, self.node_name)
        return out

    def _tick(self, now: int) -> List[Output]:
        self._s, out = levels.on_tick(self._s, now, self.node_name)
        return out
