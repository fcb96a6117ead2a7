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
from typing import Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from rw_allocator.control.step import SAT_MOMENTUM, SAT_TORQUE, StepReport

#: Kinds of rejected or flagged input, counted by the node and shown in diagnostics.
INPUT_FAULTS = ('nonfinite', 'joint_names', 'wrong_length', 'future_stamp', 'stamp_backwards',
                'invalid_enable', 'invalid_input', 'nonfinite_output', 'out_of_envelope')

#: Meaning of the first values of the ``allocation_status`` array, in order; then come one
#: ``null_space_torque.<wheel>`` [N m] and one ``saturation.<wheel>`` (SAT_* code) per wheel
#: (:func:`status_fields`). Quantities that do not apply (no tach data, nothing moving
#: outward) are -1.
STATUS_FIELDS = (
    'torque_utilization', 'torque_margin', 'momentum_utilization', 'momentum_margin',
    'facet_i', 'facet_j', 'unallocated_x', 'unallocated_y', 'unallocated_z',
    'null_space_torque_norm', 'null_space_scale', 'min_speed_separation',
    'wheels_in_zero_band', 'separation_ok', 'time_to_saturation', 'tach_age', 'tach_fresh',
    'saturated_wheels', 'mode',
)

#: Name of the allocator's ``/diagnostics`` status.
DIAGNOSTIC_NAME = 'rw_allocator: allocation'

#: Codes of the ``mode`` status field.
MODES = {'idle': 0.0, 'torque': 1.0, 'momentum': 2.0}


def _finite(x: float) -> float:
    return float(x) if math.isfinite(x) else -1.0


def status_fields(wheel_names: Sequence[str]) -> Tuple[str, ...]:
    """
    Name every value of the ``allocation_status`` array of a configuration.

    :param wheel_names: configured wheel names, in order
    :return: :data:`STATUS_FIELDS` and the per-wheel fields
    """
    return (STATUS_FIELDS + tuple(f'null_space_torque.{w}' for w in wheel_names)
            + tuple(f'saturation.{w}' for w in wheel_names))


def status_values(report: StepReport, tach_age: float) -> List[float]:
    """
    Flatten a step report into the ``allocation_status`` values (all finite).

    :param report: the step's report
    :param tach_age: age of the wheel speeds used [s] (inf when none)
    :return: one float per :func:`status_fields` entry
    """
    sat_codes = report.saturation.tolist()
    sat = sat_codes.count(SAT_TORQUE) + sat_codes.count(SAT_MOMENTUM)
    u = report.unallocated_torque_B.tolist()
    ns = report.null_space_torque.tolist()
    return [
        _finite(report.torque_utilization), _finite(report.torque_margin),
        _finite(report.momentum_utilization), _finite(report.momentum_margin),
        float(report.active_facet[0]), float(report.active_facet[1]),
        u[0], u[1], u[2], math.sqrt(sum(x * x for x in ns)), float(report.null_space_scale),
        _finite(report.min_speed_separation), float(len(report.wheels_in_zero_band)),
        1.0 if report.separation_ok else 0.0, _finite(report.time_to_saturation),
        _finite(tach_age), 1.0 if report.tach_fresh else 0.0, float(sat),
        MODES[report.mode],
    ] + ns + [float(c) for c in sat_codes]


def report_from_status(values: Sequence[float], wheel_torques: Sequence[float],
                       torque_B: Sequence[float]) -> StepReport:
    """
    Rebuild the numeric part of a step report from an ``allocation_status`` array.

    What a remote caller of the node (the ROS simulator, a bag reader) needs to treat the
    node's answer like a local :meth:`AllocationStep.step`; the notes are not carried.

    :param values: the status values (:func:`status_fields` order)
    :param wheel_torques: the matching ``wheel_torque_commands`` [N m]
    :param torque_B: the torque command that was sent [N m]
    :return: the report (-1 fields mapped back to inf where they mean "none")
    """
    v = list(values)
    n = len(wheel_torques)
    base = len(STATUS_FIELDS)
    if len(v) != base + 2 * n:
        raise ValueError(f'allocation_status has {len(v)} values, expected {base + 2 * n} '
                         f'for {n} wheels')
    f = dict(zip(STATUS_FIELDS, v[:base]))

    def inf_if_none(x):
        return math.inf if x == -1.0 else x

    u = np.asarray(wheel_torques, dtype=float)
    torque = np.asarray(torque_B, dtype=float)
    unalloc = np.array([f['unallocated_x'], f['unallocated_y'], f['unallocated_z']])
    mode = {code: name for name, code in MODES.items()}[f['mode']]
    return StepReport(
        wheel_torques=u, momentum_commands=None, speed_commands=None, torque_B=torque,
        achieved_torque_B=torque - unalloc, unallocated_torque_B=unalloc,
        torque_utilization=f['torque_utilization'],
        momentum_utilization=(math.nan if f['momentum_utilization'] == -1.0
                              else f['momentum_utilization']),
        active_facet=(int(f['facet_i']), int(f['facet_j'])),
        saturation=np.asarray(v[base + n:], dtype=float).astype(int),
        null_space_torque=np.asarray(v[base:base + n], dtype=float),
        null_space_scale=f['null_space_scale'],
        min_speed_separation=inf_if_none(f['min_speed_separation']),
        wheels_in_zero_band=tuple(range(int(f['wheels_in_zero_band']))),
        separation_ok=bool(f['separation_ok']), blend_k_used=0.0,
        time_to_saturation=inf_if_none(f['time_to_saturation']),
        tach_fresh=bool(f['tach_fresh']), lost_axes=np.zeros((0, 3)), mode=mode)


def _beyond(report: StepReport, law: str) -> str:
    """Say that a torque command was more than the law delivers, in the law's own terms."""
    if law == 'linf':           # the law's limit is the envelope itself
        return (f'torque command outside the envelope ({report.torque_utilization:.3f}), '
                f'scaled along its direction')
    return (f'torque command beyond what law {law} can deliver '
            f'({report.torque_utilization:.3f} of its limits; envelope '
            f'{report.envelope_utilization:.3f}), scaled along its direction')


def status_key(report: StepReport, config) -> tuple:
    """
    Return the flags :func:`status_level` decides on for a report (cheap to compare).

    :param report: the step report
    :param config: the configuration in force (the key is only compared with keys of the
        same configuration: the runtime's snapshot holds both)
    :return: a tuple that changes whenever the level of :func:`status_level` may change
    """
    mm = report.momentum_margin
    return (report.torque_utilization > 1.0 + 1e-9,
            report.mode == 'torque' and report.torque_margin < config.margin_warn,
            mm == mm and mm < config.margin_warn, SAT_MOMENTUM in report.saturation,
            report.tach_fresh, report.separation_ok)


def status_level(report: Optional[StepReport], config, rejected: bool,
                 notes: Sequence[str] = (), errors: Sequence[str] = ()) -> Tuple[str, str]:
    """
    Diagnostic level and message for the latest step.

    ERROR: an input was rejected since the last status, the enabled wheels have lost a body
    axis, or the caller has an error (a state file that could not be written). WARN: a wheel
    is disabled, the command was beyond what the law can deliver (scaled back),
    a margin is below ``margin_warn``, a wheel is at its momentum limit, the tach data are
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
        if report.torque_utilization > 1.0 + 1e-9:
            warns.append(_beyond(report, config.law))
        elif report.mode == 'torque' and report.torque_margin < config.margin_warn:
            warns.append(f'torque margin {report.torque_margin:.3f}')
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
    return 'fresh' if tach_age <= tach_timeout else 'stale'


def diagnostic_values(cfg, report: Optional[StepReport],
                      tach_age: float, deadline_missed: bool,
                      faults: Mapping[str, int], clock_jumps: int = 0,
                      state_file_ok: bool = True) -> Dict[str, str]:
    """
    Key-value pairs of the ``/diagnostics`` status, as the node writes them.

    :param cfg: the configuration in force
    :param report: the latest step report, or None
    :param tach_age: age of the wheel speeds [s] (inf when none)
    :param deadline_missed: the tach QoS deadline was missed
    :param faults: rejected input counts by kind
    :param clock_jumps: clock jumps handled so far
    :param state_file_ok: the last write of the state file succeeded (True when none failed)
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
        'tach_age_s': f'{tach_age:.4g}',
        'tach_state': 'stale' if deadline_missed else tach_state(tach_age, cfg.tach_timeout),
        'tach_deadline_missed': str(deadline_missed),
        'clock_jumps': str(clock_jumps),
        'state_file_ok': str(state_file_ok),
    }
    if report is not None:
        sat = [cfg.wheel_names[k] for k in range(cfg.n) if report.saturation[k] in (1, 2)]
        kv.update({
            'mode': report.mode,
            'torque_utilization': f'{report.torque_utilization:.6g}',
            'torque_margin': f'{report.torque_margin:.6g}',
            # the L-inf envelope gauge whatever the law: how far the wheels could go
            'envelope_utilization': f'{report.envelope_utilization:.6g}',
            'momentum_utilization': f'{report.momentum_utilization:.6g}',
            'momentum_margin': f'{report.momentum_margin:.6g}',
            'active_facet': ' '.join(cfg.wheel_names[k] for k in report.active_facet
                                     if k >= 0) or 'none',
            'saturated_wheels': ' '.join(sat) or 'none',
            'unallocated_torque_Nm': ' '.join(f'{x:.6g}' for x in report.unallocated_torque_B),
            'null_space_torque_Nm': f'{float(np.linalg.norm(report.null_space_torque)):.6g}',
            'null_space_scale': f'{report.null_space_scale:.6g}',
            'min_speed_separation_rad_s': f'{report.min_speed_separation:.6g}',
            'wheels_in_zero_band': ' '.join(cfg.wheel_names[k]
                                            for k in report.wheels_in_zero_band) or 'none',
            'separation_ok': str(report.separation_ok),
            'time_to_saturation_s': f'{report.time_to_saturation:.6g}',
            'notes': ' | '.join(report.notes),
        })
    for kind, count in faults.items():
        kv[f'rejected.{kind}'] = str(count)
    return kv
