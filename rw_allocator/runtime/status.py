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
What the node and the bag replay report about a step: status fields and diagnostic level.

Part of the runtime core (no ROS), so that the live node and the offline replay say the same
thing.
"""

from __future__ import annotations

import math
import sys
from types import MappingProxyType
from typing import Dict, List, Mapping, NamedTuple, Optional, Sequence, Tuple

import numpy as np

from rw_allocator.control.health import (HEALTH_FAILED, HEALTH_NAMES, HEALTH_SUSPECT,
                                         HealthVerdict)
from rw_allocator.control.step import (SAT_DISABLED, SAT_MOMENTUM, SAT_TORQUE, StepReport,
                                       tach_fresh)
from rw_allocator.control.wheel_limits import BOUND_NAMES

#: Kinds of rejected input, counted by the node and shown in diagnostics as ``rejected.<kind>``.
#: (A command beyond what the law delivers is not rejected: it is scaled along its direction,
#: answered, and counted apart as ``scaled_commands``.)
INPUT_FAULTS = ('nonfinite', 'joint_names', 'wrong_length', 'future_stamp', 'stamp_backwards',
                'invalid_enable', 'invalid_input', 'nonfinite_output', 'implausible')


def counter_key(kind: str) -> str:
    """Return the diagnostics key of the count of one kind of rejected input."""
    return f'rejected.{kind}'


#: Diagnostics key of the count of scaled commands (see :data:`INPUT_FAULTS`).
SCALED_COMMANDS = 'scaled_commands'

#: Diagnostics key of the count of clock jumps.
CLOCK_JUMPS = 'clock_jumps'

#: Diagnostics key of the count of inputs the middleware lost before the node took them
#: (the subscriptions' ``message_lost`` events, where the RMW reports them).
INPUTS_LOST = 'inputs_lost'

#: Diagnostics key of the count of commands received and not answered (the node inactive).
COMMANDS_DROPPED = 'commands_dropped'

#: Diagnostics key of the count of wheel-speed readings the health monitor found outliers
#: (inconsistent with the wheel's physics: not taken as evidence).
HEALTH_OUTLIERS = 'health_outliers'

#: The counters ``~/reset_counters`` zeroes, as the diagnostics name them.
COUNTERS = tuple(counter_key(kind) for kind in INPUT_FAULTS) + (
    SCALED_COMMANDS, CLOCK_JUMPS, INPUTS_LOST, COMMANDS_DROPPED, HEALTH_OUTLIERS)


class StatusField(NamedTuple):
    """One scalar of ``allocation_status`` / ``allocation_fields``: name, unit, meaning."""

    name: str           #: stable name (the ``allocation_fields`` joint name)
    unit: str           #: physical unit, '1' when dimensionless, 'flag' for 0/1, 'count'
    meaning: str        #: one sentence, including the value when it does not apply


#: The scalar status fields, in ``allocation_status`` order (the same whatever the wheel
#: count). No sentinels: a value that does not apply is 0.0 and its ``*_valid`` flag is 0.
STATUS_FIELDS: Tuple[StatusField, ...] = (
    StatusField('torque_utilization', '1',
                "The torque law's fraction of the command: its largest unscaled wheel "
                'fraction max_k |u_k| / max_torque_k (for linf the torque-envelope gauge); '
                'above 1 the command was scaled back along its direction. 0 when torque_valid '
                'is 0.'),
    StatusField('torque_margin', '1',
                '1 - torque_utilization (negative when scaled); 0 when torque_valid is 0.'),
    StatusField('torque_valid', 'flag',
                '1 when the step computed wheel torques from a torque: torque mode, and '
                'momentum mode with momentum_torque derivative (the rate of the momentum '
                'commands); 0 when idle or momentum_torque is none.'),
    StatusField('envelope_utilization', '1',
                'L-inf torque-envelope gauge of the command whatever the law: how far the '
                'wheels could go (equal to torque_utilization for linf); 0 when '
                'envelope_valid is 0.'),
    StatusField('envelope_valid', 'flag',
                '1 when envelope_utilization applies (torque_valid, and the gauge is defined).'),
    StatusField('momentum_utilization', '1',
                "Momentum-envelope fraction of the wheels' measured momentum (momentum mode: "
                'of the command); 0 when momentum_valid is 0.'),
    StatusField('momentum_margin', '1', '1 - momentum_utilization; 0 when momentum_valid is 0.'),
    StatusField('momentum_valid', 'flag',
                '1 when momentum_utilization and momentum_margin apply (fresh wheel speeds, '
                'or a momentum command, and an enabled wheel).'),
    StatusField('facet_i', 'index',
                'First wheel (0-based, configured order) of the active torque-envelope facet; '
                '0 when facet_valid is 0.'),
    StatusField('facet_j', 'index', 'Second wheel of the active facet; 0 when facet_valid is 0.'),
    StatusField('facet_valid', 'flag',
                '1 when the command selected a facet (torque mode, non-zero command).'),
    StatusField('unallocated_norm', 'N m',
                '|torque_B - achieved_torque_B|: body torque the wheels did not deliver (the '
                'vector is on unallocated_torque); at most the largest double, 1.8e308.'),
    StatusField('null_space_torque_norm', 'N m',
                'Norm of the null-space feedback torques (per wheel on wheel_status effort).'),
    StatusField('null_space_scale', '1',
                'Factor applied to the null-space feedback to keep the torque limits (0: off or '
                'no room, 1: in full).'),
    StatusField('min_speed_separation', 'rad/s',
                'Smallest |speed_i - speed_j| over the enabled wheels; 0 when '
                'separation_valid is 0.'),
    StatusField('separation_valid', 'flag',
                '1 when min_speed_separation applies (fresh speeds of two or more enabled '
                'wheels).'),
    StatusField('wheels_in_zero_band', 'count',
                'Enabled wheels with |speed| below null_space.zero_speed_band.'),
    StatusField('separation_ok', 'flag',
                '1 when the null-space momentum target met the speed separation and zero band.'),
    StatusField('blend_k_used', '1',
                'Blend factor the momentum target needed to meet them (0: pure L-inf).'),
    StatusField('time_to_saturation', 's',
                'Shortest time for an enabled wheel driven outward to reach its momentum limit '
                'at this torque; 0 when time_to_saturation_valid is 0.'),
    StatusField('time_to_saturation_valid', 'flag',
                '1 when a wheel with a fresh speed is driven outward (else it never saturates).'),
    StatusField('tach_age', 's',
                'Age of the latest wheel speeds at this step; 0 when tach_age_valid is 0.'),
    StatusField('tach_age_valid', 'flag',
                '1 when wheel speeds have been received (and their QoS deadline is met).'),
    StatusField('tach_fresh', 'flag',
                '1 when the step used the wheel speeds (younger than tach_timeout).'),
    StatusField('saturated_wheels', 'count',
                'Wheels at their torque or momentum limit.'),
    StatusField('torque_saturated_wheels', 'count', 'Wheels at their torque limit.'),
    StatusField('momentum_held_wheels', 'count',
                'Wheels at their momentum limit (held: not driven further out).'),
    StatusField('disabled_wheels', 'count', 'Wheels disabled (enabled false or wheel_enabled 0).'),
    StatusField('scaled', 'flag',
                '1 when the command was beyond what the law delivers and was scaled along its '
                'direction (torque commands are counted in scaled_commands); in momentum mode, '
                'when the momentum rate was beyond the torque limits.'),
    StatusField('mode', 'code', '0 idle, 1 torque, 2 momentum.'),
    StatusField('state_envelope_utilization', '1',
                'Gauge of the command in the torque envelope at the current wheel state (the '
                "box of this tick's bounds, a shifted zonotope): inside iff <= 1, above 1 the "
                'command was scaled along its direction; 0 when state_envelope_valid is 0.'),
    StatusField('state_envelope_margin', '1',
                '1 - state_envelope_utilization: the margin margin_warn applies to; 0 when '
                'state_envelope_valid is 0.'),
    StatusField('state_envelope_valid', 'flag',
                '1 when the step computed the state envelope gauge (torque mode).'),
    StatusField('bounds_measured', 'flag',
                '1 when the torque bounds came from fresh wheel speeds; 0: the static limits '
                '+-max_torque (no fresh speeds).'),
    StatusField('bounded_wheels', 'count',
                'Wheels whose torque sits at a power, speed or momentum bound tighter than '
                'max_torque (by name on ~/wheel_bounds and in the diagnostics).'),
    StatusField('limiting_wheels', 'count',
                'Wheels whose bounds stop the command on the state envelope (when it is '
                'scaled back).'),
    StatusField('friction_torque_norm', 'N m',
                'Norm of the friction feed-forward added to the wheel torques (0 when off).'),
    StatusField('target_projection_error', 'rad/s',
                'Norm of the part of the wheel-speed targets the null space cannot reach (it '
                'is projected away); 0 when target_projection_valid is 0.'),
    StatusField('target_projection_valid', 'flag',
                '1 when wheel-speed targets (parameter or topic) were in force.'),
    StatusField('suspect_wheels', 'count',
                'Enabled wheels the health monitor finds suspect (torque effectiveness below '
                '1 - health.loss_threshold, not yet for health.persistence).'),
    StatusField('failed_wheels', 'count',
                'Enabled wheels the health monitor finds failed (health.mode report; disable '
                'disables them).'),
    StatusField('inputs_lost', 'count',
                'Inputs the middleware reports lost (message_lost events), since the start '
                'or the last reset_counters; Fast DDS reports no overwrite of a full '
                'keep-last history (size qos.depth for the rate).'),
    StatusField('commands_dropped', 'count',
                'Commands received and not answered (the node inactive), since the start or '
                'the last reset_counters.'),
    StatusField('health_outliers', 'count',
                'Wheel-speed readings the health monitor found inconsistent with the '
                "wheel's physics (a speed change beyond 2 max_torque over the interval) and "
                'did not take as evidence, over every wheel, since the monitor started or the '
                'last reset_counters; 0 when health.mode is off.'),
)

#: The field names, in order (the ``allocation_fields`` joint names).
STATUS_NAMES: Tuple[str, ...] = tuple(f.name for f in STATUS_FIELDS)

#: Position of every field in ``allocation_status`` by name.
STATUS_INDEX: Mapping[str, int] = MappingProxyType({n: k for k, n in enumerate(STATUS_NAMES)})

#: ``allocation_status`` layout dimension label.
STATUS_LABEL = 'status'

#: Name of the allocator's ``/diagnostics`` status after the node's fully qualified name.
DIAGNOSTIC_SUFFIX = ': allocation'

#: Codes of the ``mode`` status field.
MODES = {'idle': 0.0, 'torque': 1.0, 'momentum': 2.0}

#: Tolerance above 1 of a utilization that counts as scaled.
SCALED_TOL = 1e-9


def diagnostic_name(node_name: str) -> str:
    """
    Name the allocator's ``/diagnostics`` status after its node.

    :param node_name: fully qualified node name, e.g. ``/sc1/allocator_node``
    :return: e.g. ``'/sc1/allocator_node: allocation'``
    """
    return node_name + DIAGNOSTIC_SUFFIX


def status_table_markdown() -> str:
    """
    Render the status fields as a Markdown table for the README.

    :return: position, name, unit and meaning of every :data:`STATUS_FIELDS` entry
    """
    lines = ['| position | name | unit | meaning |', '| --- | --- | --- | --- |']
    lines += [f'| {k} | `{f.name}` | {f.unit} | ' + f.meaning.replace('|', '\\|') + ' |'
              for k, f in enumerate(STATUS_FIELDS)]
    return '\n'.join(lines) + '\n'


def _valid(x: float, applies: bool = True) -> Tuple[float, float]:
    """Return (x, 1.0) for a finite x that applies, else (0.0, 0.0)."""
    return (float(x), 1.0) if applies and math.isfinite(x) else (0.0, 0.0)


def scaled(report: StepReport) -> bool:
    """
    Tell whether a step scaled its command along its direction.

    :param report: the step's report
    :return: True when the command was beyond what the law delivers in its static envelope
        or beyond the envelope at the current wheel state (NaN when not computed: no)
    """
    return (report.torque_utilization > 1.0 + SCALED_TOL
            or report.state_envelope_utilization > 1.0 + SCALED_TOL
            or report.deadband_scale < 1.0 - SCALED_TOL)


def warn_margin(report: StepReport) -> float:
    """
    Return the torque margin diagnostics warn on: the state envelope's where computed.

    :param report: the step's report
    :return: ``state_envelope_margin``, or ``torque_margin`` when the state envelope gauge
        is NaN
    """
    m = report.state_envelope_margin
    return m if m == m else report.torque_margin


def health_counts(health: Optional[HealthVerdict], enabled: np.ndarray) -> Tuple[int, int]:
    """
    Count the enabled wheels the health monitor finds suspect and failed.

    :param health: the latest verdict, or None
    :param enabled: (n,) the enabled flags of the configuration
    :return: (suspect, failed)
    """
    if health is None:
        return 0, 0
    st = health.status[np.asarray(enabled, dtype=bool)]
    return int(np.count_nonzero(st == HEALTH_SUSPECT)), int(np.count_nonzero(st == HEALTH_FAILED))


def health_outliers(health: Optional[HealthVerdict]) -> int:
    """
    Count the readings the health monitor found outliers, over every wheel.

    :param health: the latest verdict, or None (0)
    :return: the count
    """
    return 0 if health is None else int(health.outliers.sum())


def health_texts(cfg, health: Optional[HealthVerdict],
                 disabled_by_health: Sequence[str] = ()) -> Tuple[List[str], List[str]]:
    """
    Say what the health monitor found, for the diagnostic message.

    :param cfg: the configuration in force
    :param health: the latest verdict, or None
    :param disabled_by_health: wheels the monitor disabled (``health.mode`` disable)
    :return: (errors: the failed enabled wheels, notes: the suspect ones and those disabled)
    """
    errors, notes = [], []
    if health is not None:
        def named(code: int) -> List[str]:
            return [cfg.wheel_names[k] for k in range(cfg.n)
                    if cfg.enabled[k] and health.status[k] == code]
        failed, suspect = named(HEALTH_FAILED), named(HEALTH_SUSPECT)
        if failed:
            errors.append(f'wheel(s) failed (torque not delivered): {" ".join(failed)}')
        if suspect:
            notes.append(f'wheel(s) suspect (torque effectiveness low): {" ".join(suspect)}')
    gone = [name for name in disabled_by_health
            if name in cfg.wheel_names and not cfg.enabled[cfg.wheel_names.index(name)]]
    if gone:
        notes.append(f'disabled by the health monitor: {" ".join(gone)}')
    return errors, notes


def torque_valid(report: StepReport, momentum_torque: str = 'derivative') -> bool:
    """
    Tell whether a step computed wheel torques from a torque (its torque figures apply).

    :param report: the step's report
    :param momentum_torque: the ``momentum_torque`` parameter the step ran with
    :return: True in torque mode, and in momentum mode with ``momentum_torque`` derivative;
        False when idle or in momentum mode without torques
    """
    return report.mode == 'torque' or (report.mode == 'momentum'
                                       and momentum_torque == 'derivative')


def vector_norm(v: Sequence[float]) -> float:
    """
    Return the Euclidean norm of a finite vector, scaled so that it cannot overflow.

    :param v: the components (finite)
    :return: ``|v|``, at most ``sys.float_info.max`` (three components near 1.7e308 have a
        norm no double holds)
    """
    top = max((abs(float(x)) for x in v), default=0.0)
    if top == 0.0 or not math.isfinite(top):
        return 0.0 if top == 0.0 else sys.float_info.max
    return min(top * math.hypot(*(float(x) / top for x in v)), sys.float_info.max)


def status_values(report: StepReport, tach_age: float,
                  momentum_torque: str = 'derivative',
                  health: Optional[HealthVerdict] = None, inputs_lost: int = 0,
                  commands_dropped: int = 0) -> Tuple[float, ...]:
    """
    Flatten a step report into the ``allocation_status`` values (all finite).

    :param report: the step's report
    :param tach_age: age of the wheel speeds [s] (inf when none)
    :param momentum_torque: the ``momentum_torque`` parameter the step ran with (whether a
        momentum-mode step computed torques: :func:`torque_valid`)
    :param health: the health monitor's latest verdict (None: no wheel suspect or failed)
    :param inputs_lost: inputs lost so far (:data:`INPUTS_LOST`)
    :param commands_dropped: commands dropped so far (:data:`COMMANDS_DROPPED`)
    :return: one float per :data:`STATUS_FIELDS` entry, in order
    """
    sat_codes = report.saturation.tolist()
    n_torque = sat_codes.count(SAT_TORQUE)
    n_momentum = sat_codes.count(SAT_MOMENTUM)
    mu, mu_ok = _valid(report.momentum_utilization)
    sep, sep_ok = _valid(report.min_speed_separation)
    tts, tts_ok = _valid(report.time_to_saturation)
    age, age_ok = _valid(tach_age)
    t_ok = torque_valid(report, momentum_torque)
    util, util_ok = _valid(report.torque_utilization, t_ok)
    env, env_ok = _valid(report.envelope_utilization, t_ok)
    i, j = report.active_facet
    facet_ok = i >= 0 and util > 0.0          # a zero command selects no facet
    ns = report.null_space_torque
    return (
        util, 1.0 - util if util_ok else 0.0, util_ok, env, env_ok,
        mu, 1.0 - mu if mu_ok else 0.0, mu_ok,
        float(i) if facet_ok else 0.0, float(j) if facet_ok else 0.0, 1.0 if facet_ok else 0.0,
        vector_norm(report.unallocated_torque_B.tolist()),
        vector_norm(ns.tolist()), float(report.null_space_scale),
        sep, sep_ok, float(len(report.wheels_in_zero_band)),
        1.0 if report.separation_ok else 0.0, float(report.blend_k_used),
        tts, tts_ok, age, age_ok, 1.0 if report.tach_fresh else 0.0,
        float(n_torque + n_momentum), float(n_torque), float(n_momentum),
        float(sat_codes.count(SAT_DISABLED)),
        1.0 if scaled(report) else 0.0, MODES[report.mode],
    ) + _state_values(report, health) + (float(inputs_lost), float(commands_dropped),
                                         float(health_outliers(health)))


def _state_values(report: StepReport, health: Optional[HealthVerdict]) -> Tuple[float, ...]:
    """Return the status values of the bounds, targets and health, in order."""
    state, state_ok = _valid(report.state_envelope_utilization, report.mode == 'torque')
    target, target_ok = _valid(report.target_projection_error)
    friction = report.friction_torque
    enabled = report.saturation != SAT_DISABLED
    suspect, failed = health_counts(health, enabled)
    return (state, 1.0 - state if state_ok else 0.0, state_ok,
            1.0 if report.bounds_measured else 0.0, float(len(report.bounded_wheels)),
            float(len(report.limiting_wheels)),
            0.0 if friction is None else vector_norm(friction.tolist()),
            target, target_ok, float(suspect), float(failed))


def report_from_status(values: Sequence[float], wheel_torques: Sequence[float],
                       torque_B: Sequence[float], achieved_torque_B: Sequence[float],
                       null_space_torque: Optional[Sequence[float]] = None) -> StepReport:
    """
    Rebuild the numeric part of a step report from the node's status outputs.

    What a remote caller of the node (the ROS simulator, a bag reader) needs to treat the
    node's answer like a local :meth:`AllocationStep.step`: the scalars of
    ``allocation_status`` (or ``allocation_fields``), the ``wheel_commands`` efforts, the
    command sent and ``achieved_torque``. The notes and the per-wheel saturation codes are not
    carried (saturation comes back all SAT_NONE), nor the per-wheel bounds (on
    ``~/wheel_bounds``: None here) nor which wheels bound (``bounded_wheels`` and
    ``limiting_wheels`` come back as that many leading indices); a field whose ``*_valid``
    flag is 0 comes back as the report's own "none" (inf, or NaN for the momentum, state
    envelope and target figures).

    :param values: the status values, :data:`STATUS_FIELDS` order
    :param wheel_torques: the matching wheel torques [N m], (n,)
    :param torque_B: the torque command that was sent [N m], (3,)
    :param achieved_torque_B: the ``achieved_torque`` vector [N m], (3,)
    :param null_space_torque: the ``wheel_status`` efforts [N m], (n,); zeros when None
    :return: the report
    :raises ValueError: when ``values`` has not one value per status field
    """
    v = [float(x) for x in values]
    if len(v) != len(STATUS_FIELDS):
        raise ValueError(f'allocation_status has {len(v)} values, expected '
                         f'{len(STATUS_FIELDS)} ({", ".join(STATUS_NAMES)})')
    f = dict(zip(STATUS_NAMES, v))

    def when(flag: str, x: float, none: float = math.inf) -> float:
        return x if f[flag] else none

    u = np.asarray(wheel_torques, dtype=float)
    n = u.shape[0]
    torque = np.asarray(torque_B, dtype=float)
    achieved = np.asarray(achieved_torque_B, dtype=float)
    facet = (int(f['facet_i']), int(f['facet_j'])) if f['facet_valid'] else (-1, -1)
    mode = {code: name for name, code in MODES.items()}[f['mode']]
    return StepReport(
        wheel_torques=u, momentum_commands=None, speed_commands=None, torque_B=torque,
        achieved_torque_B=achieved, unallocated_torque_B=torque - achieved,
        torque_utilization=f['torque_utilization'],
        momentum_utilization=when('momentum_valid', f['momentum_utilization'], math.nan),
        active_facet=facet, saturation=np.zeros(n, dtype=int),
        null_space_torque=(np.zeros(n) if null_space_torque is None
                           else np.asarray(null_space_torque, dtype=float)),
        null_space_scale=f['null_space_scale'],
        min_speed_separation=when('separation_valid', f['min_speed_separation']),
        wheels_in_zero_band=tuple(range(int(f['wheels_in_zero_band']))),
        separation_ok=bool(f['separation_ok']), blend_k_used=f['blend_k_used'],
        time_to_saturation=when('time_to_saturation_valid', f['time_to_saturation']),
        tach_fresh=bool(f['tach_fresh']), lost_axes=np.zeros((0, 3)), mode=mode,
        envelope_utilization=when('envelope_valid', f['envelope_utilization'], math.nan),
        bounds_measured=bool(f['bounds_measured']),
        state_envelope_utilization=when('state_envelope_valid',
                                        f['state_envelope_utilization'], math.nan),
        bounded_wheels=tuple(range(int(f['bounded_wheels']))),
        limiting_wheels=tuple(range(int(f['limiting_wheels']))),
        target_projection_error=when('target_projection_valid', f['target_projection_error'],
                                     math.nan))


def _beyond(report: StepReport, law: str) -> str:
    """Say that a torque command was more than the law delivers, in the law's own terms."""
    if report.mode == 'momentum':   # the torque is the rate of the momentum commands
        return (f'momentum command rate beyond the torque limits '
                f'({report.torque_utilization:.3f}), torque scaled back along its direction')
    if law == 'linf':           # the law's limit is the envelope itself
        return (f'torque command outside the envelope ({report.torque_utilization:.3f}), '
                f'scaled along its direction')
    return (f'torque command beyond what law {law} can deliver '
            f'({report.torque_utilization:.3f} of its limits; envelope '
            f'{report.envelope_utilization:.3f}), scaled along its direction')


def _names(cfg, wheels: Sequence[int]) -> str:
    return ' '.join(cfg.wheel_names[k] for k in wheels) or 'none'


def _beyond_state(report: StepReport, cfg) -> str:
    """Say that a command was outside the envelope of this tick's bounds, and who bounds it."""
    if report.deadband_scale < 1.0 - SCALED_TOL:
        return (f'torque command inside the envelope at the current wheel state '
                f'({report.state_envelope_utilization:.4g}), {report.deadband_scale:.3g} of it '
                f'delivered: the deadband holds wheels at 0')
    return (f'torque command outside the envelope at the current wheel state '
            f'({report.state_envelope_utilization:.4g}, bounded by '
            f'{_names(cfg, report.limiting_wheels)}), scaled along its direction')


def status_key(report: StepReport, config) -> tuple:
    """
    Return the flags :func:`status_level` decides on for a report (cheap to compare).

    :param report: the step report
    :param config: the configuration in force (the key is only compared with keys of the
        same configuration: the runtime's snapshot holds both)
    :return: a tuple that changes whenever the level of :func:`status_level` may change
    """
    mm = report.momentum_margin
    return (scaled(report),
            report.mode == 'torque' and warn_margin(report) < config.margin_warn,
            mm == mm and mm < config.margin_warn, SAT_MOMENTUM in report.saturation.tolist(),
            report.tach_fresh, report.separation_ok)


def status_level(report: Optional[StepReport], config, rejected: bool,
                 notes: Sequence[str] = (), errors: Sequence[str] = ()) -> Tuple[str, str]:
    """
    Diagnostic level and message for the latest step.

    ERROR: an input was rejected since the last status, the enabled wheels have lost a body
    axis, or the caller has an error (a state file that could not be written, a failed
    wheel). WARN: a wheel is disabled, the command was beyond what the law can deliver or
    beyond the envelope at the current wheel state (scaled back), a margin (the state
    envelope's where computed) is below ``margin_warn``, a wheel is at its momentum limit, the
    tach data are
    stale, the speed separation could not be had, or the caller has a note (a stale
    tachometer, a missed deadline, a clock jump). OK otherwise.

    :param report: the latest step report, or None before the first command
    :param config: the :class:`AllocatorConfig` in force
    :param rejected: an input was rejected since the last status
    :param notes: warnings of the caller, appended in order
    :param errors: errors of the caller, after the rejection and rank errors
    :return: ('OK' | 'WARN' | 'ERROR', message)
    """
    caller_errors, errors, warns = errors, [], []
    if rejected:
        errors.append('input rejected')
    if config.active_rank < 3:
        errors.append(f'enabled wheels span rank {config.active_rank}: '
                      f'{3 - config.active_rank} body axis(es) lost')
    errors.extend(caller_errors)
    disabled = [config.wheel_names[k] for k in range(config.n) if not config.enabled[k]]
    if disabled:
        warns.append(f'disabled: {" ".join(disabled)}')
    if report is not None:
        if report.torque_utilization > 1.0 + SCALED_TOL:
            warns.append(_beyond(report, config.law))
        elif scaled(report):
            warns.append(_beyond_state(report, config))
        elif report.mode == 'torque' and warn_margin(report) < config.margin_warn:
            warns.append(f'torque margin {warn_margin(report):.3f}'
                         + (' at the current wheel state' if report.bounds_measured else ''))
        if math.isfinite(report.momentum_margin) and (
                report.momentum_margin < config.margin_warn):
            warns.append(f'momentum margin {report.momentum_margin:.3f}')
        if np.any(report.saturation == SAT_MOMENTUM):
            warns.append('wheel at momentum limit')
        if not report.tach_fresh:
            warns.append('no fresh wheel speeds: null-space feedback and momentum limiting '
                         'off')
        if not report.separation_ok:
            warns.append('speed separation not achievable')
    warns.extend(notes)
    if errors:
        return 'ERROR', '; '.join(errors + warns)
    if warns:
        return 'WARN', '; '.join(warns)
    return 'OK', 'allocating' if report is not None else 'waiting for commands'


def tach_state(tach_age: float, tach_timeout: float) -> str:
    """
    Name the state of the wheel speeds for diagnostics.

    :param tach_age: age of the wheel speeds [s] (inf when none, or their deadline was missed)
    :param tach_timeout: the configured timeout [s]
    :return: 'fresh' (used), 'stale' (older than the timeout: not used) or 'none'
    """
    if math.isinf(tach_age):
        return 'none'
    return 'fresh' if tach_fresh(tach_age, tach_timeout) else 'stale'


def _text(x: float, applies: bool = True, fmt: str = '.6g') -> str:
    """Format a diagnostics number; ``'none'`` where it does not apply (or is inf/NaN)."""
    return format(float(x), fmt) if applies and math.isfinite(x) else 'none'


def diagnostic_values(cfg, report: Optional[StepReport],
                      tach_age: float, deadline_missed: bool,
                      faults: Mapping[str, int], clock_jumps: int = 0,
                      state_file_ok: bool = True, scaled_commands: int = 0,
                      health: Optional[HealthVerdict] = None,
                      health_disabled: Sequence[str] = (), inputs_lost: int = 0,
                      commands_dropped: int = 0) -> Dict[str, str]:
    """
    Key-value pairs of the ``/diagnostics`` status, as the node writes them.

    Per wheel, by name: ``bounds.<wheel>`` (this tick's torque box and the limit that sets
    each side) and, with ``health.mode`` on, ``health.<wheel>`` (ok / suspect / failed, the
    estimated torque effectiveness, the filtered residual and the outlier readings).

    :param cfg: the configuration in force
    :param report: the latest step report, or None
    :param tach_age: age of the wheel speeds [s] (inf when none)
    :param deadline_missed: the tach QoS deadline was missed
    :param faults: rejected input counts by kind
    :param clock_jumps: clock jumps handled so far
    :param state_file_ok: the last write of the state file succeeded (True when none failed)
    :param scaled_commands: commands scaled along their direction (beyond the law) so far
    :param health: the health monitor's latest verdict, None when off or before a reading
    :param health_disabled: wheels the health monitor disabled so far
    :param inputs_lost: inputs the middleware lost so far
    :param commands_dropped: commands received and not answered so far
    :return: {key: value text}
    """
    kv = {
        'config_id': cfg.config_id,
        'law': cfg.law,
        'enabled_wheels': ' '.join(cfg.wheel_names[k] for k in cfg.active_indices),
        'disabled_wheels': ' '.join(cfg.wheel_names[k] for k in range(cfg.n)
                                    if not cfg.enabled[k]),
        'rank': str(cfg.active_rank),
        'lost_axes': str([[round(float(x), 6) for x in r] for r in cfg.lost_axes]),
        'tach_age_s': _text(tach_age, fmt='.4g'),
        'tach_state': 'stale' if deadline_missed else tach_state(tach_age, cfg.tach_timeout),
        'tach_deadline_missed': str(deadline_missed),
        CLOCK_JUMPS: str(clock_jumps),
        SCALED_COMMANDS: str(scaled_commands),
        INPUTS_LOST: str(inputs_lost),
        COMMANDS_DROPPED: str(commands_dropped),
        HEALTH_OUTLIERS: str(health_outliers(health)),
        'state_file_ok': str(state_file_ok),
        'health_mode': cfg.health_mode,
        'health_disabled_wheels': ' '.join(health_disabled) or 'none',
    }
    if report is not None:
        sat = [cfg.wheel_names[k] for k in range(cfg.n) if report.saturation[k] in (1, 2)]
        t_ok = torque_valid(report, cfg.momentum_torque)
        kv.update({
            'mode': report.mode,
            'torque_utilization': _text(report.torque_utilization, t_ok),
            'torque_margin': _text(report.torque_margin, t_ok),
            # the L-inf envelope gauge whatever the law: how far the wheels could go
            'envelope_utilization': _text(report.envelope_utilization, t_ok),
            'momentum_utilization': _text(report.momentum_utilization),
            'momentum_margin': _text(report.momentum_margin),
            'active_facet': ' '.join(cfg.wheel_names[k] for k in report.active_facet
                                     if k >= 0) or 'none',
            'saturated_wheels': ' '.join(sat) or 'none',
            'unallocated_torque_Nm': ' '.join(f'{x:.6g}' for x in report.unallocated_torque_B),
            'null_space_torque_Nm': f'{float(np.linalg.norm(report.null_space_torque)):.6g}',
            'null_space_scale': f'{report.null_space_scale:.6g}',
            'min_speed_separation_rad_s': _text(report.min_speed_separation),
            'wheels_in_zero_band': ' '.join(cfg.wheel_names[k]
                                            for k in report.wheels_in_zero_band) or 'none',
            'separation_ok': str(report.separation_ok),
            'time_to_saturation_s': _text(report.time_to_saturation),
            'notes': ' | '.join(report.notes),
        })
        kv.update(_bounds_values(cfg, report))
    if health is not None:
        kv.update(_health_values(cfg, health))
    for kind, count in faults.items():
        kv[counter_key(kind)] = str(count)
    return kv


def _bounds_values(cfg, report: StepReport) -> Dict[str, str]:
    """Diagnostics of the state envelope and of each wheel's torque bounds, by wheel name."""
    in_torque = report.mode == 'torque'
    kv = {
        'state_envelope_utilization': _text(report.state_envelope_utilization, in_torque),
        'state_envelope_margin': _text(report.state_envelope_margin, in_torque),
        'bounds_measured': str(report.bounds_measured),
        'bounded_wheels': _names(cfg, report.bounded_wheels),
        'limiting_wheels': _names(cfg, report.limiting_wheels),
        'target_projection_error_rad_s': _text(report.target_projection_error),
        'friction_torque_Nm': ('0' if report.friction_torque is None
                               else f'{vector_norm(report.friction_torque.tolist()):.6g}'),
    }
    lo, hi = report.lower_bounds, report.upper_bounds
    if lo is None or hi is None:
        return kv
    lo_by, hi_by = report.lower_bound_by, report.upper_bound_by
    for k, name in enumerate(cfg.wheel_names):
        kv[f'bounds.{name}'] = (f'{float(lo[k]):.6g} {float(hi[k]):.6g} N m (lower: '
                                f'{BOUND_NAMES[int(lo_by[k])]}, upper: '
                                f'{BOUND_NAMES[int(hi_by[k])]})')
    return kv


def _health_values(cfg, health: HealthVerdict) -> Dict[str, str]:
    """Diagnostics of each wheel's health, by wheel name."""
    kv = {}
    for k, name in enumerate(cfg.wheel_names):
        eff = float(health.effectiveness[k])
        kv[f'health.{name}'] = (f'{HEALTH_NAMES[int(health.status[k])]} (effectiveness '
                                f'{_text(eff, fmt=".3g")}, residual '
                                f'{float(health.residual[k]):.3g} N m, outliers '
                                f'{int(health.outliers[k])})')
    return kv
