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

:class:`AllocatorRuntime` is the whole ``allocator_node`` minus ROS. Each ``handle_*`` method
takes the receive time [ns] (the node's clock, or a bag's log time) and a message, applies the
input rules (finite values, wheel names, lengths, stamps, feed-forward timeout, momentum mode)
and returns what the node publishes as plain records (:mod:`rw_allocator.runtime.outputs`).
``allocator_node`` and the offline replay both call these methods and turn the records into
messages. The parts it is made of:

- :mod:`~rw_allocator.runtime.outputs`: the output records;
- :mod:`~rw_allocator.runtime.snapshot`: the configuration in force and its swap
  (:class:`Candidate`, :class:`Snapshot`, :func:`~rw_allocator.runtime.snapshot.swapped`);
- :mod:`~rw_allocator.runtime.inputs`: the input checks' pieces (stamps, vectors,
  parameter values);
- :mod:`~rw_allocator.runtime.health_wiring`: what the health monitor is given and may
  disable;
- :mod:`~rw_allocator.runtime.status`: the status values, diagnostics and their levels.

Answer first: a command's wheel torques go out before its report is built.
:meth:`AllocatorRuntime.answer_torque` (and :meth:`~AllocatorRuntime.answer_control_tick`)
returns the :class:`CommandOutput`; :meth:`~AllocatorRuntime.settle` then builds the report
and returns the :class:`StatusOutput` and any diagnostics. Every other method settles a
pending step first (its outputs come first in that method's list), so a report is never
paired with another configuration; ``handle_torque`` is both in one call.

Input rules: a JointState that repeats a name is rejected; wheel speeds older than
``tach_timeout`` are not given to the step at all (stale data neither feed the null space
back nor hold a wheel at its momentum limit), and diagnostics say the tachometer is stale;
``/diagnostics`` go out at their rate, a change of level at once when this period's status
has not gone out yet (at most one status per diagnostics period, whatever the inputs); a
``now`` more than ``stamp_tolerance`` before the latest one is a clock jump
(:meth:`~AllocatorRuntime.handle_clock_jump`): stamp history, wheel speeds, feed-forward and
timers restart on the new time line, and the jump is counted (``clock_jumps``) and reported.
A state-file write that failed (:meth:`~AllocatorRuntime.handle_state_write`) is an ERROR
until one succeeds; inputs the middleware lost (``inputs_lost``) and commands received while
inactive (``commands_dropped``) are counted.

The step gets the configuration's wheel limits, friction, control axes and fixed speed
targets (:func:`build_step`) and, in torque mode too, ``dt = 1 / control_rate_hz`` (computed
once per configuration: :attr:`Snapshot.dt`) as the horizon of the speed and momentum
headroom of its torque bounds. ``wheel_speed_targets`` (JointState velocity, names and
stamps as ``wheel_speeds``, values within ``max_speed`` and ``max_momentum``) override the
fixed targets until the wheels change or the clock jumps. With ``health.mode`` report or
disable, every accepted speed reading goes through the
:class:`~rw_allocator.control.health.HealthMonitor` with the modelled applied torque of the
commands held since the previous reading, time-weighted; a suspect wheel is a WARN, a failed
one an ERROR, by name; in disable mode a failed wheel is disabled through the same
:class:`ParameterRequest` as ``wheel_enabled`` (so it is kept in the state file), unless the
others would lose a body axis without it.
"""

from __future__ import annotations

from collections import Counter
import math
from types import MappingProxyType
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple

import numpy as np

from rw_allocator.config.config import (AllocatorConfig, config_from_parameters,
                                        speed_target_reasons)
from rw_allocator.control.health import HEALTH_FAILED
from rw_allocator.control.step import StepInputError, StepInputs, StepReport, StepState
from rw_allocator.runtime import topics
from rw_allocator.runtime.health_wiring import held_until, keeps_axes
from rw_allocator.runtime.inputs import (jump_threshold_ns, MAX_JOINT_STATE_NAMES, NS,
                                         parameter_value, sec_nanosec, stamp_ns, vector_of)
from rw_allocator.runtime.outputs import (CommandOutput, ConfigOutput, DiagnosticOutput,
                                          JointStateFields, NODE_NAME, Output,
                                          ParameterRequest, Rejection, StatusOutput)
from rw_allocator.runtime.snapshot import (build_step, Candidate, counted, settled, Snapshot,
                                           swapped)
from rw_allocator.runtime.status import (CLOCK_JUMPS, COMMANDS_DROPPED, COUNTERS,
                                         diagnostic_name, health_texts, INPUT_FAULTS,
                                         INPUTS_LOST, SCALED_COMMANDS, status_level)

__all__ = [
    'AllocatorRuntime', 'build_step', 'Candidate', 'CommandOutput', 'ConfigOutput',
    'DEADLINE_NOTE', 'DiagnosticOutput', 'JointStateFields', 'jump_threshold_ns',
    'MAX_JOINT_STATE_NAMES', 'NODE_NAME', 'NS', 'Output', 'ParameterRequest',
    'parameter_value', 'Rejection', 'sec_nanosec', 'Snapshot', 'stamp_ns', 'StatusOutput',
    'vector_of']

#: The note diagnostics add while the wheel speeds' QoS deadline is missed.
DEADLINE_NOTE = ('wheel speeds missed their QoS deadline: null-space feedback and momentum '
                 'limiting off')


class _Answered:
    """A step answered and not yet settled; its report is built once, when first asked."""

    __slots__ = ('t_ns', 'stamp_ns', 'state', 'tach_age', 'wheel_speeds', '_finish', '_report')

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
        self._finish: Optional[Callable[[], StepReport]] = finish
        self._report: Optional[StepReport] = None

    def report(self) -> StepReport:
        """Return the step's report, built on the first call."""
        if self._finish is not None:
            self._report, self._finish = self._finish(), None
        return self._report


class AllocatorRuntime:
    """
    The node's rules with the time injected: one copy, run by the node and the replay.

    Timers: a caller with timers of its own (the node) calls :meth:`handle_control_tick` and
    :meth:`handle_diagnostics_tick` from them, runs its control timer exactly while
    :attr:`momentum_mode` is set, and takes the periods from :attr:`config`; a caller without
    (the replay, the unit tests) calls :meth:`advance` before each input, which runs both
    timers on the same schedule (diagnostics every period from the start, the control tick
    one period after the first momentum command, then every period).

    Diagnostics: one status per diagnostics period, whatever the inputs. The period's status
    goes out at once when the level changes (OK -> ERROR on the first bad input, say); it then
    stands for the period, and the period's timer tick publishes only a level change that
    came after it. Otherwise the tick publishes. So in any time window ``W`` at most
    ``W * diagnostics_rate_hz + 2`` statuses go out, a level change is published at the latest
    one period after it happened, and every status carries the level at its time (a bad input
    since the previous status makes it ERROR).

    Time: every handler takes ``now`` [ns]. A ``now`` more than ``stamp_tolerance`` before the
    latest one seen is a backward clock jump (a simulator restart, a bag loop): handled as by
    :meth:`handle_clock_jump`, which the node also calls from its clock's jump callback (with
    the same threshold); a smaller step back is jitter and ignored.
    """

    def __init__(self, config: AllocatorConfig, start_ns: int = 0,
                 node_name: str = '/' + NODE_NAME):
        """
        Start the allocator at ``start_ns`` (its diagnostics timer runs from there).

        :param config: the configuration (as the node's parameters give it)
        :param start_ns: the time the node starts [ns]
        :param node_name: fully qualified node name whose ``/parameter_events`` apply
        """
        self._snap = Snapshot.of(Candidate.of(config))
        self.node_name = node_name
        self._last_stamp: Dict[str, int] = {}
        self._feedforward = np.zeros(3)
        self._feedforward_t: Optional[int] = None
        self._momentum_cmd: Optional[np.ndarray] = None
        self._last_fault: Optional[str] = None
        self._clock_note: Optional[str] = None
        self._level_published: Optional[str] = None
        self._period_spent = False      # this diagnostics period's status went out at once
        self._state_error: Optional[str] = None
        self._deadline_missed = False
        #: False between a deactivation and the next activation or command: the wheels are
        #: then not ours, and the health monitor does not judge them
        self._commanding = True
        self._control_next: Optional[int] = None
        self._diag_next = int(start_ns) + self._snap.diagnostics_period_ns
        self._last_now = int(start_ns)
        self._jumped_at: Optional[int] = None
        self._pending: Optional[_Answered] = None   # the step answered, not yet settled
        self._status_t: Optional[int] = None        # time of the last StatusOutput [ns]
        # the level at the start: a change from it goes out at once, the start itself with
        # the first tick
        self._level_published = self._status(start_ns)[0]

    # ------------------------------------------------------------------ read-only views
    @property
    def snapshot(self) -> Snapshot:
        """Return the snapshot in force."""
        return self._snap

    @property
    def config(self) -> AllocatorConfig:
        """Return the configuration in force."""
        return self._snap.config

    @property
    def faults(self) -> Dict[str, int]:
        """Return the rejected-input counters by kind (a copy)."""
        return dict(self._snap.faults)

    @property
    def steps(self) -> Tuple[int, int]:
        """Return the number of steps run: (torque commands, momentum-mode ticks)."""
        return self._snap.steps

    @property
    def scaled_commands(self) -> int:
        """Return the number of commands beyond the law, scaled along their direction."""
        return self._snap.scaled

    @property
    def clock_jumps(self) -> int:
        """Return the number of clock jumps handled (each counted once)."""
        return self._snap.clock_jumps

    @property
    def pending(self) -> bool:
        """Tell whether a step was answered and not yet settled (:meth:`settle`)."""
        return self._pending is not None

    @property
    def momentum_mode(self) -> bool:
        """Tell whether a momentum command is in force (the control timer runs)."""
        return self._momentum_cmd is not None

    @property
    def deadline_missed(self) -> bool:
        """Tell whether the wheel speeds missed their QoS deadline since the last reading."""
        return self._deadline_missed

    # ------------------------------------------------------------------ configuration
    def validate(self, changes: Mapping[str, Any],
                 base: Optional[AllocatorConfig] = None) -> AllocatorConfig:
        """
        Validate a parameter change as a whole (no tables built, nothing applied).

        :param changes: {parameter name: value}
        :param base: the configuration they are merged into (default: the one in force; the
            node passes the latest it accepted while that is still being prepared)
        :return: the validated configuration, for :meth:`Candidate.of`
        :raises ValueError: ``'invalid configuration: ...'`` with every reason
        """
        values = dict((self._snap.config if base is None else base).parameters())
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

        A step answered but not settled is settled first, with the configuration it ran
        with. The counters carry over. The last report and the step state carry over only
        while the wheel configuration (``config_id``: names, axes, limits, inertias, enabled
        flags) stays, so ``/diagnostics`` never show a report made under other limits or
        other enabled wheels (the next status says "waiting for commands" until a step runs);
        the wheel speeds carry over while the wheels (their names, hence their number and
        order) stay, so a reading of other wheels is never used.

        :param candidate: from :meth:`prepare`
        :param now_ns: time [ns] of the change (default: the latest time seen)
        :return: the pending step's outputs, then a :class:`ConfigOutput` when the effective
            parameters changed (nothing more when they are the same)
        """
        out = self._settle_pending()
        same = candidate.config == self._snap.config
        self._snap = swapped(self._snap, candidate)
        if not same:
            t = self._last_now if now_ns is None else int(now_ns)
            out.append(ConfigOutput(t, candidate.config, self.node_name, candidate.yaml))
        return out

    def announce(self, now_ns: int) -> List[Output]:
        """
        Return the configuration in force, for ``~/config`` and the markers (at activation).

        :param now_ns: time [ns]
        :return: a pending step's outputs, then the :class:`ConfigOutput`
        """
        self._commanding = True
        return self._settle_pending() + [ConfigOutput(now_ns, self._snap.config,
                                                      self.node_name)]

    def deactivate(self, now_ns: int) -> List[Output]:
        """
        Stop commanding the wheels (lifecycle deactivate, shutdown, Ctrl-C): one zero command.

        A pending step is settled first. Momentum mode ends (its command and the control
        schedule are dropped, so a later activation waits for a new command) and the
        feed-forward is dropped. The configuration, the wheel speeds and the counters stay.

        :param now_ns: time [ns] of the deactivation (the zero command's time and stamp)
        :return: a pending step's outputs, then the :class:`CommandOutput` of zero torques
            [N m] for every configured wheel (no speed commands), stamped ``now_ns``
        """
        out = self._settle_pending()
        self._momentum_cmd = self._control_next = None
        self._feedforward_t = None
        self._feedforward = np.zeros(3)
        names = self._snap.config.wheel_names
        now = int(now_ns)
        snap = self._snap
        self._commanding = False
        health = {}
        if snap.health_monitor is not None:
            # what the wheels do while inactive is not ours to judge: the next reading after
            # the activation starts anew (a latched failure stays)
            health = {'health_state': snap.health_monitor.restart(snap.health_state),
                      'health_impulse': None, 'health_held_s': 0.0, 'health_since_ns': None}
        self._snap = snap.but(last_torques=np.zeros(len(names)), **health)
        return out + [CommandOutput(now, now, names, np.zeros(len(names)))]

    def reset_counters(self, now_ns: int) -> Tuple[Dict[str, int], List[Output]]:
        """
        Zero the diagnostics counters: ``rejected.*``, ``scaled_commands``, ``clock_jumps``.

        The ``~/reset_counters`` service. The step counters (:attr:`steps`) and a rejection
        not yet reported stay (the next status is ERROR all the same: the level tells what
        happened since the last status, the counters how often since the reset).

        :param now_ns: time [ns]
        :return: ({counter as the diagnostics name it (:data:`COUNTERS`): count before the
            reset}, what to publish: a pending step's outputs and the diagnostics on a level
            change)
        """
        out = self._observe(now_ns)
        snap = self._snap
        before = {f'rejected.{kind}': count for kind, count in snap.faults.items()}
        before[SCALED_COMMANDS] = snap.scaled
        before[CLOCK_JUMPS] = snap.clock_jumps
        before[INPUTS_LOST] = snap.inputs_lost
        before[COMMANDS_DROPPED] = snap.commands_dropped
        self._snap = snap.but(faults=MappingProxyType(dict.fromkeys(INPUT_FAULTS, 0)),
                              scaled=0, clock_jumps=0, inputs_lost=0, commands_dropped=0)
        return {name: before[name] for name in COUNTERS}, out + self._on_level_change(now_ns)

    def change_parameters(self, now_ns: int, changes: Mapping[str, Any],
                          fault: str) -> List[Output]:
        """
        Prepare and apply a parameter change, or count it as ``fault`` (offline routing).

        :param now_ns: time [ns]
        :param changes: {parameter name: value}
        :param fault: rejection kind when the change is invalid
        :return: what to publish: the rejection and, on a level change, diagnostics; or what
            :meth:`apply` returns (a :class:`ConfigOutput` when the parameters changed)
        """
        try:
            candidate = self.prepare(changes)
        except ValueError as exc:
            return self.reject(now_ns, fault, str(exc))
        return self.apply(candidate, now_ns)

    def reject(self, now_ns: int, kind: str, text: str) -> List[Output]:
        """
        Count a rejected input and report it (also for a refused :class:`ParameterRequest`).

        The rejection is in the next diagnostics (ERROR); they go out at once only when the
        level changes, so a flood of bad inputs does not flood ``/diagnostics``.

        :param now_ns: time [ns]
        :param kind: one of :data:`INPUT_FAULTS`
        :param text: what was wrong
        :return: the :class:`Rejection`, and the diagnostics when the level changed (after
            a pending step's outputs)
        """
        out = self._settle_pending()
        self._snap = self._snap.but(faults=counted(self._snap.faults, kind))
        self._last_fault = f'{kind}: {text}'
        return out + [Rejection(now_ns, kind, text)] + self._on_level_change(now_ns)

    # ------------------------------------------------------------------ time
    def handle_clock_jump(self, now_ns: int) -> List[Output]:
        """
        Handle a jump of the clock (the node's jump callback; or seen as ``now`` going back).

        The stamp history, the wheel speeds (their age is unknown on the new time line), the
        speed targets of the topic, the feed-forward and the step state are dropped, the
        health monitor restarts (its filters run on the old time line), both timers and the
        status rate
        (``status_rate_hz``: the next step's status goes out) restart from ``now_ns``, the
        jump is counted (:attr:`clock_jumps`) and the next diagnostics say so (WARN). A jump
        the runtime already saw at this same time is not counted again.

        :param now_ns: the time after the jump [ns]
        :return: a pending step's outputs, and the diagnostics when the level changed
        """
        out = self._settle_pending()
        if self._jumped_at == now_ns == self._last_now:
            return out
        delta_s = (now_ns - self._last_now) * 1e-9
        snap = self._snap
        monitor = snap.health_monitor
        self._snap = snap.but(clock_jumps=snap.clock_jumps + 1, speeds=None,
                              speeds_t_ns=0, step_state=StepState(), speed_targets=None,
                              health_state=None if monitor is None else monitor.initial(),
                              health=None)
        self._last_stamp.clear()
        self._feedforward_t = None
        self._deadline_missed = False
        self._diag_next = now_ns + snap.diagnostics_period_ns
        if self._momentum_cmd is not None:
            self._control_next = now_ns + snap.control_period_ns
        self._last_now = self._jumped_at = now_ns
        self._status_t = None                      # the status rate restarts on the new line
        self._clock_note = (f'clock jumped {"back" if delta_s < 0 else "forward"} '
                            f'{abs(delta_s):.3f} s: stamps, wheel speeds, speed targets, '
                            f'feed-forward and wheel health reset')
        return out + self._on_level_change(now_ns)

    def _observe(self, now: int) -> List[Output]:
        """
        Settle a pending step, then note the time of a call (a jump when too far back).

        A ``now`` over ``stamp_tolerance`` before the latest is a clock jump.
        """
        out = self._settle_pending()
        if now < self._last_now - jump_threshold_ns(self._snap.config):
            return out + self.handle_clock_jump(now)
        self._last_now = max(now, self._last_now)
        return out

    # ------------------------------------------------------------------ timers
    def advance(self, now_ns: int) -> List[Output]:
        """
        Run the timers due at or before ``now_ns``, in time order (for callers without timers).

        :param now_ns: the time [ns]
        :return: what they published
        """
        out = self._observe(now_ns)
        while True:
            ctl = self._control_next if self._momentum_cmd is not None else None
            due = [t for t in (ctl, self._diag_next) if t is not None and t <= now_ns]
            if not due:
                return out
            t = min(due)
            if ctl is not None and ctl == t:    # the control timer was created first
                self._control_next = ctl + self._snap.control_period_ns
                out += self._control_tick(t)
            else:
                self._diag_next += self._snap.diagnostics_period_ns
                out += self._diagnostics_tick(t)

    def handle_control_tick(self, now_ns: int) -> List[Output]:
        """
        Run one momentum-mode control tick (the control timer; nothing outside momentum mode).

        :param now_ns: time [ns]
        :return: what to publish: :meth:`answer_control_tick`, then :meth:`settle`
        """
        out = self.answer_control_tick(now_ns)
        return out + self.settle(now_ns)

    def answer_control_tick(self, now_ns: int) -> List[Output]:
        """
        Answer one momentum-mode control tick; its report waits for :meth:`settle`.

        :param now_ns: time [ns] (also the stamp of its outputs)
        :return: ``[CommandOutput]`` (after a pending step's outputs), the rejection of an
            input the step refused, and the diagnostics of a clock jump; nothing outside
            momentum mode
        """
        pre = self._settle_pending()
        jump = self._observe(now_ns)
        return pre + self._control_answer(now_ns) + jump

    def _control_answer(self, now: int) -> List[Output]:
        if self._momentum_cmd is None:
            return []
        tach, age = self._tach_inputs(now)
        inputs = StepInputs(momentum_B=self._momentum_cmd, **tach,
                            wheel_speed_targets=self._snap.speed_targets,
                            dt=self._snap.dt)
        return self._answer(now, now, inputs, age)

    def _control_tick(self, now: int) -> List[Output]:
        """Run the control timer of :meth:`advance`: answer and settle at once."""
        out = self._control_answer(now)
        return out + self.settle(now)

    def handle_diagnostics_tick(self, now_ns: int) -> List[Output]:
        """
        Report the status of the latest step (the diagnostics timer).

        :param now_ns: time [ns]
        :return: the :class:`DiagnosticOutput`; none when this period's status went out at
            once and the level has not changed since
        """
        out = self._observe(now_ns)
        if not any(isinstance(o, DiagnosticOutput) for o in out):
            out += self._diagnostics_tick(now_ns)
        return out

    def handle_state_write(self, now_ns: int, error: Optional[str]) -> List[Output]:
        """
        Note how the last write of the state file went (the node, after each runtime change).

        A failed write is latched: diagnostics are ERROR (``state_file_ok`` False, the message
        says the state is not persisted) until a write succeeds.

        :param now_ns: time [ns]
        :param error: why the write failed (one line), None when it succeeded
        :return: the diagnostics, when the level changed
        """
        out = self._observe(now_ns)
        self._state_error = error
        return out + self._on_level_change(now_ns)

    def handle_lost(self, now_ns: int, count: int) -> List[Output]:
        """
        Count inputs the middleware lost before the node took them (``message_lost``).

        :param now_ns: time [ns]
        :param count: how many were lost since the previous report of the loss
        :return: what to publish (nothing of its own: the count is in the next status)
        """
        out = self._observe(now_ns)
        self._snap = self._snap.but(inputs_lost=self._snap.inputs_lost + int(count))
        return out

    def handle_dropped(self, now_ns: int, count: int = 1) -> List[Output]:
        """
        Count commands received and not answered (the node inactive).

        :param now_ns: time [ns]
        :param count: how many
        :return: what to publish (nothing of its own: the count is in the next status)
        """
        out = self._observe(now_ns)
        self._snap = self._snap.but(commands_dropped=self._snap.commands_dropped + int(count))
        return out

    def handle_tach_deadline(self, now_ns: int) -> List[Output]:
        """
        Note that the wheel speeds missed their QoS deadline (the node's watchdog).

        Until the next wheel speeds, the tach data count as stale (age inf).

        :param now_ns: time [ns]
        :return: the diagnostics, when the level changed
        """
        out = self._observe(now_ns)
        self._deadline_missed = True
        return out + self._on_level_change(now_ns)

    # ------------------------------------------------------------------ commands
    def handle_torque(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle a ``torque_command`` (Vector3Stamped [N m]): ends momentum mode, one step.

        :meth:`answer_torque`, then :meth:`settle`: one call for a caller that publishes
        everything at once (the replay, the tests).

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish: the :class:`CommandOutput` first, then the
            :class:`StatusOutput` and (on a level change) the diagnostics
        """
        out = self.answer_torque(now_ns, msg)
        return out + self.settle(now_ns)

    def answer_torque(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Answer a ``torque_command`` (Vector3Stamped [N m]); its report waits for :meth:`settle`.

        Ends momentum mode; the feed-forward is added while younger than
        ``feedforward_timeout``. The wheel torques are computed and returned before anything
        that needs the step's report, so that the caller publishes them first. Until
        :meth:`settle`, the step is pending: any other call settles it first (its outputs
        come first in that call's list), so a report is never paired with another
        configuration or another step.

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: ``[CommandOutput]`` (after a pending step's outputs), or the rejection; and
            the diagnostics of a clock jump
        """
        out = self._settle_pending()
        jump = self._observe(now_ns)
        torque_B = self._vector(now_ns, topics.TORQUE_COMMAND, msg, out)
        if torque_B is None:
            return out + jump
        self._momentum_cmd = None
        if self._feedforward_t is not None and (
                (now_ns - self._feedforward_t) * 1e-9 <= self._snap.config.feedforward_timeout):
            torque_B = torque_B + self._feedforward
        tach, age = self._tach_inputs(now_ns)
        stamp = stamp_ns(msg.header.stamp) or now_ns
        # dt: the horizon of the speed and momentum headroom, the loop period
        inputs = StepInputs(torque_B=torque_B, dt=self._snap.dt,
                            wheel_speed_targets=self._snap.speed_targets, **tach)
        return out + self._answer(now_ns, stamp, inputs, age) + jump

    def settle(self, now_ns: int) -> List[Output]:
        """
        Build the report of the step answered last and return what it did.

        The :class:`StatusOutput` goes out at most at ``status_rate_hz``: when that is 0, or
        at least one period has passed on the step times (``t_ns``) since the last step whose
        status went out (the first step, and the first after a clock jump, always). The
        report itself is kept whatever the rate, so the diagnostic level and the counters
        follow every step.

        :param now_ns: time [ns] of the diagnostics a level change publishes (the status
            records carry the step's own time and stamp)
        :return: ``[StatusOutput]`` (unless the status rate holds it back) and, on a level
            change, the :class:`DiagnosticOutput`; ``[]`` when no step is pending
        """
        if self._pending is None:
            return []
        answered, self._pending = self._pending, None
        report = answered.report()
        t, stamp, state = answered.t_ns, answered.stamp_ns, answered.state
        tach_age, used = answered.tach_age, answered.wheel_speeds
        snap = self._snap
        self._snap = settled(snap, report, state)
        if snap.health_monitor is not None:
            self._snap = self._snap.but(**held_until(snap, t))
        out: List[Output] = []
        period = snap.status_period_ns
        if period == 0 or self._status_t is None or t - self._status_t >= period:
            self._status_t = t
            out.append(StatusOutput(t, stamp, snap.config, report, tach_age, used,
                                    self._snap.health, snap.inputs_lost,
                                    snap.commands_dropped))
        if self._snap.status_key != snap.status_key:
            out += self._on_level_change(now_ns)
        return out

    def _settle_pending(self) -> List[Output]:
        """Settle a pending step at its own time (a caller that did not settle)."""
        return [] if self._pending is None else self.settle(self._pending.t_ns)

    def handle_momentum(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle a ``momentum_command`` (Vector3Stamped [N m s]): momentum mode.

        The first one starts the control timer (first tick one period later).

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection only)
        """
        out = self._observe(now_ns)
        momentum_B = self._vector(now_ns, topics.MOMENTUM_COMMAND, msg, out)
        if momentum_B is not None:
            if self._momentum_cmd is None:
                self._control_next = now_ns + self._snap.control_period_ns
            self._momentum_cmd = momentum_B
        return out

    def handle_feedforward(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle a ``torque_feedforward`` (Vector3Stamped [N m]), added to later torque commands.

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection only)
        """
        out = self._observe(now_ns)
        torque_B = self._vector(now_ns, topics.TORQUE_FEEDFORWARD, msg, out)
        if torque_B is not None:
            self._feedforward = torque_B
            self._feedforward_t = now_ns
        return out

    # ------------------------------------------------------------------ wheel inputs
    def handle_joint_state(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_speeds`` (JointState, velocity [rad/s], names in any order).

        Every configured name must be there exactly once (others are ignored; no name may
        repeat, since which of two readings is the wheel's cannot be told) with one velocity
        per name; at most :data:`MAX_JOINT_STATE_NAMES` names.

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection only)
        """
        out = self._observe(now_ns)
        speeds = self._velocities(now_ns, topics.WHEEL_SPEEDS, msg, out)
        if speeds is None:
            return out
        return out + self._accept_speeds(now_ns, topics.WHEEL_SPEEDS, speeds,
                                         stamp_ns(msg.header.stamp))

    def handle_speed_targets(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_speed_targets`` (JointState, velocity [rad/s], names as wheel_speeds).

        The names follow the rules of :meth:`handle_joint_state`, the header stamp those of
        every stamped input; the values must be finite and within each wheel's
        ``max_speed`` and ``max_momentum``. Accepted targets replace the
        ``wheel_speed_targets`` parameter's for every later step, until the wheels change or
        the clock jumps.

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection only)
        """
        out = self._observe(now_ns)
        topic = topics.WHEEL_SPEED_TARGETS
        targets = self._velocities(now_ns, topic, msg, out)
        if targets is None:
            return out
        if not np.isfinite(targets).all():
            return out + self.reject(now_ns, 'nonfinite', f'{topic} has NaN or Inf')
        cfg = self._snap.config
        why = speed_target_reasons(targets, cfg.max_speed, cfg.inertia, cfg.h_max, topic)
        if why:
            return out + self.reject(now_ns, 'invalid_input', '; '.join(why))
        if self._stamp_ok(now_ns, topic, stamp_ns(msg.header.stamp), out):
            targets.setflags(write=False)
            self._snap = self._snap.but(speed_targets=targets)
        return out

    def _velocities(self, now: int, topic: str, msg: Any,
                    out: List[Output]) -> Optional[np.ndarray]:
        """
        Return a JointState's velocities in configured wheel order, or None (rejected).

        Every configured name must be there exactly once (others are ignored; no name may
        repeat), with one velocity per name, at most :data:`MAX_JOINT_STATE_NAMES` names.
        """
        names = self._snap.config.wheel_names
        if len(msg.name) > MAX_JOINT_STATE_NAMES:
            out += self.reject(now, 'joint_names', f'{topic} has {len(msg.name)} names, more '
                               f'than {MAX_JOINT_STATE_NAMES}')
            return None
        given = list(msg.name)
        index = {name: k for k, name in enumerate(given)}
        if len(index) != len(given):
            repeated = sorted(name for name, c in Counter(given).items() if c > 1)
            out += self.reject(now, 'joint_names', f'{topic} repeats the name(s) {repeated}')
            return None
        missing = [name for name in names if name not in index]
        if missing:
            out += self.reject(now, 'joint_names', f'{topic} lacks {missing} (got {given})')
            return None
        if len(msg.velocity) != len(given):
            out += self.reject(now, 'wrong_length', f'{topic} has {len(msg.velocity)} '
                               f'velocities for {len(given)} names')
            return None
        return np.asarray(msg.velocity, dtype=float)[[index[name] for name in names]]

    def handle_speed_array(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_speeds_array`` (Float64MultiArray [rad/s], configured order, n values).

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: what to publish (a rejection only)
        """
        out = self._observe(now_ns)
        speeds = np.asarray(msg.data, dtype=float)
        n = self._snap.config.n
        if speeds.shape != (n,):
            return out + self.reject(now_ns, 'wrong_length', f'wheel_speeds_array has '
                                     f'{speeds.size} values, expected {n}')
        return out + self._accept_speeds(now_ns, topics.WHEEL_SPEEDS_ARRAY, speeds, None)

    def handle_wheel_enabled(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Handle ``wheel_enabled`` (UInt8MultiArray, one per wheel, 0 = failed).

        :param now_ns: receive time [ns]
        :param msg: the message
        :return: a :class:`ParameterRequest` for ``enabled`` (fault ``invalid_enable``), or
            the rejection of a wrong length
        """
        out = self._observe(now_ns)
        flags = [int(f) for f in msg.data]
        n = self._snap.config.n
        if len(flags) != n:
            return out + self.reject(now_ns, 'wrong_length',
                                     f'wheel_enabled has {len(flags)} values, expected {n}')
        return out + [ParameterRequest(
            now_ns, MappingProxyType({'enabled': [bool(f) for f in flags]}), 'invalid_enable')]

    def handle_parameter_event(self, now_ns: int, msg: Any) -> List[Output]:
        """
        Apply a parameter change the node itself announced on ``/parameter_events``.

        Only the events of this allocator (:attr:`node_name`) and of parameters of the table
        count (an operator's ``enabled`` change through the parameter service, say). An event
        is what the node accepted, so a change this configuration refuses is counted as
        ``invalid_input``.

        :param now_ns: receive time [ns]
        :param msg: rcl_interfaces/msg/ParameterEvent
        :return: what to publish
        """
        out = self._observe(now_ns)
        if msg.node != self.node_name:
            return out
        known = self._snap.config.parameters()
        changes = {p.name: parameter_value(p.value)
                   for p in list(msg.new_parameters) + list(msg.changed_parameters)
                   if p.name in known}
        return out + (self.change_parameters(now_ns, changes, 'invalid_input')
                      if changes else [])

    # ------------------------------------------------------------------ rules
    def _stamp_ok(self, now: int, topic: str, ns: int, out: List[Output]) -> bool:
        """Check a header stamp: not ahead of now, not behind the previous one (tolerance)."""
        if ns == 0:
            return True
        tol = jump_threshold_ns(self._snap.config)
        if ns > now + tol:
            out += self.reject(now, 'future_stamp',
                               f'{topic} stamped {(ns - now) * 1e-9:.3f} s ahead')
            return False
        last = self._last_stamp.get(topic)
        if last is not None and ns < last - tol:
            out += self.reject(now, 'stamp_backwards', f'{topic} stamped '
                               f'{(last - ns) * 1e-9:.3f} s before the previous one')
            return False
        self._last_stamp[topic] = max(ns, last or 0)
        return True

    def _vector(self, now: int, topic: str, msg: Any,
                out: List[Output]) -> Optional[np.ndarray]:
        """Return a Vector3Stamped's vector, or None (rejection in ``out``)."""
        v = vector_of(msg)
        x, y, z = v.tolist()
        # x - x is 0 for a finite x and NaN for NaN or Inf: one float test, no numpy call
        if (x - x) + (y - y) + (z - z) != 0.0:
            out += self.reject(now, 'nonfinite', f'{topic} has NaN or Inf: {[x, y, z]}')
            return None
        if not self._stamp_ok(now, topic, stamp_ns(msg.header.stamp), out):
            return None
        return v

    def _accept_speeds(self, now: int, topic: str, speeds: np.ndarray,
                       stamp: Optional[int]) -> List[Output]:
        out: List[Output] = []
        if not np.isfinite(speeds).all():
            return self.reject(now, 'nonfinite', f'{topic} has NaN or Inf')
        t = now
        if stamp is not None:
            if not self._stamp_ok(now, topic, stamp, out):
                return out
            t = stamp or now
        prev, prev_t = self._snap.speeds, self._snap.speeds_t_ns
        self._snap = self._snap.but(speeds=speeds, speeds_t_ns=t)
        self._deadline_missed = False
        if self._snap.health_monitor is not None:
            out += self._judge_health(now, t, prev, prev_t, speeds)
        return out

    def _judge_health(self, now: int, t: int, prev: Optional[np.ndarray], prev_t: int,
                      speeds: np.ndarray) -> List[Output]:
        """
        Run the health monitor on an accepted speed reading taken at ``t`` [ns].

        The applied torque is the time-weighted mean, over the interval since the previous
        reading, of the model's torques (:func:`applied_torque`: Basilisk's limiting at the
        previous reading's speeds) of the commands held in it. An interval without that
        evidence (the first reading, one after a gap longer than ``tach_timeout`` or after an
        inactive spell, speed-only momentum mode) only starts a new window; latched failures
        stay. In ``disable`` mode a wheel newly failed is disabled through the same change as
        ``wheel_enabled`` (a :class:`ParameterRequest` with its ``reason``), unless the others
        would lose a body axis without it (then it stays failed, ERROR, and enabled).

        :return: the disable request, and the diagnostics when the level changed
        """
        snap = self._snap
        cfg = snap.config
        monitor = snap.health_monitor
        # the torque held since the previous reading, time-weighted (commands faster than
        # the tachometer), as Basilisk's limiting applies it at the previous reading's speeds
        held = held_until(snap.but(speeds=prev), t) if prev is not None else {}
        impulse, held_s = held.get('health_impulse'), held.get('health_held_s', 0.0)
        state = snap.health_state
        gap = prev is not None and t - prev_t > cfg.tach_timeout * 1e9
        unknown = (self.momentum_mode and cfg.momentum_torque == 'none') or not self._commanding
        if gap or unknown or impulse is None or held_s <= 0.0:
            # no evidence of the torque over this interval (a gap in the readings, speed
            # commands whose torque is the wheel drive's own, the first reading): start anew
            state = monitor.restart(state)
            u_applied = np.zeros(cfg.n)
        else:
            u_applied = impulse / held_s
        state, verdict = monitor.update(state, t * 1e-9, speeds, u_applied, cfg.enabled)
        old = snap.health
        self._snap = snap.but(health_state=state, health=verdict, health_impulse=None,
                              health_held_s=0.0, health_since_ns=t)
        out: List[Output] = []
        # every failed wheel still enabled that the monitor has not disabled yet: a new
        # failure, or one latched in report mode before a switch to disable
        failed = [k for k in range(cfg.n) if verdict.status[k] == HEALTH_FAILED
                  and cfg.enabled[k] and cfg.wheel_names[k] not in snap.health_disabled]
        if failed and cfg.health_mode == 'disable' and not keeps_axes(cfg, failed):
            failed = []           # reported failed (ERROR), but the others need it
        if cfg.health_mode == 'disable' and failed:
            names = tuple(cfg.wheel_names[k] for k in failed)
            enabled = [bool(x) for x in cfg.enabled]
            for k in failed:
                enabled[k] = False
            self._snap = self._snap.but(health_disabled=snap.health_disabled + names)
            out.append(ParameterRequest(
                now, MappingProxyType({'enabled': enabled}), 'invalid_enable',
                f'health monitor: wheel(s) {" ".join(names)} failed (torque not delivered): '
                f'disabled'))
        if old is None or not np.array_equal(old.status, verdict.status):
            out += self._on_level_change(now)
        return out

    def _tach_age(self, now: int) -> float:
        """Age of the wheel speeds [s]: inf when there are none or their deadline was missed."""
        snap = self._snap
        if snap.speeds is None or self._deadline_missed:
            return math.inf
        return max((now - snap.speeds_t_ns) * 1e-9, 0.0)

    def _tach_inputs(self, now: int) -> Tuple[Dict[str, Any], float]:
        """
        Return the step's wheel-speed inputs and the speeds' age [s].

        Speeds older than ``tach_timeout`` are not given to the step at all: stale data
        drive neither the null-space feedback nor the momentum limiting.
        """
        age = self._tach_age(now)
        if age > self._snap.config.tach_timeout:
            return {}, age
        return {'wheel_speeds': self._snap.speeds, 'tach_age': age}, age

    def _answer(self, now: int, stamp: int, inputs: StepInputs,
                tach_age: float) -> List[Output]:
        """Compute the wheel commands of one step; the report is left pending."""
        self._commanding = True
        snap = self._snap
        try:
            u, state, finish = snap.step.command(inputs, snap.step_state)
        except StepInputError as exc:
            return self.reject(now, 'invalid_input', str(exc))
        # never publish a non-finite number (the sum of finite torques cannot overflow: each
        # is at most max_torque <= 1e100, and NaN or Inf in any makes the sum non-finite)
        if not math.isfinite(u.sum()):
            return self.reject(now, 'nonfinite_output', f'allocation gave {u.tolist()}')
        speeds = None
        if inputs.momentum_B is not None:          # the speed commands h / J [rad/s]
            speeds = state.momentum_command / snap.step.inertia
        self._pending = _Answered(now, stamp, finish, state, tach_age, inputs.wheel_speeds)
        return [CommandOutput(now, stamp, snap.config.wheel_names, u, speeds)]

    def _status(self, now: int, snap: Optional[Snapshot] = None) -> Tuple[str, str, float]:
        """Return the diagnostic level, its message and the tach age [s] at ``now``."""
        snap = self._snap if snap is None else snap
        age = self._tach_age(now)
        notes = []
        if snap.speeds is not None and not self._deadline_missed and (
                age > snap.config.tach_timeout):
            notes.append(f'tachometer stale ({age:.3g} s > tach_timeout '
                         f'{snap.config.tach_timeout:g} s)')
        if self._deadline_missed:                  # the watchdog speaks before the next step
            notes.append(DEADLINE_NOTE)
        if self._clock_note is not None:
            notes.append(self._clock_note)
        errors = [] if self._state_error is None else [
            f'state not persisted ({self._state_error}): a restart would lose the runtime '
            f'changes']
        health_errors, health_notes = health_texts(snap.config, snap.health,
                                                   snap.health_disabled)
        errors += health_errors
        notes += health_notes
        level, message = status_level(snap.report, snap.config, self._last_fault is not None,
                                      notes, errors)
        if self._last_fault is not None:
            message = f'rejected input ({self._last_fault}); ' + message
        return level, message, age

    def _on_level_change(self, now: int) -> List[Output]:
        """Return the diagnostics to publish at once: on a level change, once per period."""
        if self._period_spent or self._status(now)[0] == self._level_published:
            return []                              # unchanged, or the period's tick says it
        self._period_spent = True
        return [self._diagnostics(now)]

    def _diagnostics_tick(self, now: int) -> List[Output]:
        """Return the diagnostics timer's status (none when the period's went out at once)."""
        if self._period_spent:
            # the status that went out at once stood for the period that ends now; a level
            # change since then goes out now and stands for the period that begins
            self._period_spent = self._status(now)[0] != self._level_published
            return [self._diagnostics(now)] if self._period_spent else []
        return [self._diagnostics(now)]

    def diagnostics_at(self, now_ns: int) -> DiagnosticOutput:
        """
        Return the status the next diagnostics would carry at ``now_ns`` (nothing published).

        A step answered and not yet settled counts as settled: the status carries its report
        (built now, and kept for the :meth:`settle` that still returns its outputs), never
        the report of the step before it.

        :param now_ns: time [ns]
        :return: the status of the latest step, with the notes still pending
        """
        snap = self._snap
        if self._pending is not None:
            snap = settled(snap, self._pending.report(), self._pending.state)
        level, message, tach_age = self._status(now_ns, snap)
        return DiagnosticOutput(now_ns, level, message, snap.config, snap.report, tach_age,
                                self._deadline_missed, snap.faults, snap.clock_jumps,
                                self._state_error is None, snap.scaled, snap.health,
                                snap.health_disabled, diagnostic_name(self.node_name),
                                inputs_lost=snap.inputs_lost,
                                commands_dropped=snap.commands_dropped)

    def _diagnostics(self, now: int) -> DiagnosticOutput:
        """Publish the status of the latest step; pending notes are reported with it, once."""
        out = self.diagnostics_at(now)
        self._level_published = out.level
        self._last_fault = self._clock_note = None
        return out
