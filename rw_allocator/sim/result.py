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
The record of one closed-loop run: time series, the step's reports, the summary and its table.

:class:`SimResult` keeps the plant state of every tick as arrays and the
:class:`~rw_allocator.control.step.StepReport` of every tick as it came from the step; the
report columns (``u_cmd``, ``torque_utilization``, ...) are stacked from the reports when first
read. :meth:`SimResult.save` and :func:`load_result` write and read a run as one ``.npz`` file
(arrays plus a JSON header, no pickle), so a process that cannot plot (``sim_node``) hands its
run to one that can (``rw-allocator demo``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
import json
import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.step import StepReport, StepSettings
from rw_allocator.control.wheel_limits import WheelLimits
from rw_allocator.geometry.wheel_array import WheelArray
from rw_allocator.sim.dynamics import Plant

#: Attitude error below which a slew counts as complete [deg].
SLEW_DONE_DEG = 0.01

#: A wheel counts as momentum-saturated above this fraction of the allocator's momentum limit
#: ``(1 - momentum_limit_margin) h_max`` (time to saturation): the torque bounds hold a wheel
#: below that limit, and friction a hair further below.
SATURATION_FRACTION = 0.999

#: Plant-state columns of a run, one row per tick (what :meth:`SimResult.save` writes).
STATE_COLUMNS = ('t', 'q', 'error_deg', 'omega_B', 'omega_ref_B', 'wheel_speeds',
                 'wheel_speeds_measured', 'h', 'u_applied', 'torque_B_achieved',
                 'torque_B_delivered', 'enabled', 'failed', 'momentum_I', 'momentum_I_ref',
                 'energy')

#: StepReport fields of one shape on every tick (stacked columns) and their dtypes.
_REPORT_ARRAYS = {
    'wheel_torques': float, 'torque_B': float, 'achieved_torque_B': float,
    'unallocated_torque_B': float, 'torque_utilization': float, 'momentum_utilization': float,
    'active_facet': int, 'saturation': int, 'null_space_torque': float,
    'null_space_scale': float, 'min_speed_separation': float, 'separation_ok': bool,
    'blend_k_used': float, 'time_to_saturation': float, 'tach_fresh': bool,
    'bounds_measured': bool, 'state_envelope_utilization': float,
    'target_projection_error': float,
}

#: The scalar fields among them.
_REPORT_SCALARS = ('torque_utilization', 'momentum_utilization', 'null_space_scale',
                   'min_speed_separation', 'separation_ok', 'blend_k_used',
                   'time_to_saturation', 'tach_fresh', 'bounds_measured',
                   'state_envelope_utilization', 'target_projection_error')

#: Per-wheel StepReport fields that may be None (a step without them): stacked as floats,
#: NaN rows where None, and their dtypes when given.
_REPORT_OPTIONAL = {'lower_bounds': float, 'upper_bounds': float, 'lower_bound_by': int,
                    'upper_bound_by': int, 'friction_torque': float}

#: Tuple-valued StepReport fields, saved as lists.
_REPORT_TUPLES = ('wheels_in_zero_band', 'limiting_wheels', 'bounded_wheels')

#: A commanded body torque below this [N m] has no direction (no direction error).
NO_COMMAND_TORQUE = 1e-12

#: Delivered below this fraction of the command is nothing (a command the current envelope
#: cannot act along, scaled to zero): its rounding residue has no direction either.
NOTHING_DELIVERED = 1e-9

#: The summary's torque direction errors count the ticks whose command is at least this
#: fraction of the static torque envelope along it (torque_utilization): below, the bearing
#: friction of an uncompensated wheel turns the small torque of a hold at will.
DIRECTION_MIN_UTILIZATION = 0.05

#: (summary key, label, unit, format) of :func:`summary_table`, in order.
SUMMARY_ROWS = (
    ('slew_time_s', 'slew time to 0.01 deg', 's', '.1f'),
    ('final_error_deg', 'final attitude error', 'deg', '.2e'),
    ('peak_speed_fraction', 'peak wheel speed / limit', '', '.3f'),
    ('peak_torque_fraction', 'peak wheel torque / tau_max', '', '.3f'),
    ('min_torque_margin', 'min torque margin (command)', '', '.3f'),
    ('time_torque_saturated_s', 'time command outside torque envelope', 's', '.1f'),
    ('min_momentum_margin', 'min momentum margin', '', '.3f'),
    ('min_speed_separation', 'min speed separation', 'rad/s', '.3f'),
    ('final_speed_separation', 'final speed separation', 'rad/s', '.3f'),
    ('time_in_zero_band_s', 'time a wheel is in the zero band', 's', '.1f'),
    ('max_unallocated_torque', 'max unallocated torque', 'N m', '.3f'),
    ('max_null_space_torque', 'max null-space torque', 'N m', '.3f'),
    ('time_to_saturation_s', 'time to momentum saturation', 's', '.1f'),
    ('final_momentum_headroom', 'final momentum headroom', '', '.3f'),
    ('max_momentum_error', 'max momentum conservation error', 'rel', '.1e'),
    ('max_direction_error_inside_deg', 'max torque direction error, inside envelope', 'deg',
     '.1e'),
    ('max_direction_error_deg', 'max torque direction error, command >= 5 %', 'deg', '.1e'),
    ('time_speed_bounded_s', 'time a speed/power/momentum bound is active', 's', '.1f'),
)

PathLike = Union[str, Path]

#: WheelLimits.of / FrictionModel.of keywords a saved run keeps.
_LIMITS = ('max_torque', 'min_torque', 'power_limit', 'max_speed', 'max_momentum', 'inertia')
_FRICTION = ('coulomb', 'static', 'stribeck_speed', 'viscous', 'limit_cycle_speed')


def _nanmax_or_none(x: np.ndarray) -> Optional[float]:
    return float(np.nanmax(x)) if np.any(np.isfinite(x)) else None


def _finite_or_none(x) -> Optional[float]:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(eq=False)
class SimResult:
    """
    Time series of one closed-loop run, one row per control tick (``t = k dt``, k = 0..N).

    State columns are sampled at the tick; ``reports[k]`` is the step's report of tick k, whose
    commands are held until the next tick; ``u_applied`` is the mean applied motor torque over
    the period that follows (at the last tick: what the plant would apply). The report columns
    below are read-only arrays stacked from ``reports``.
    """

    name: str
    plant: Plant
    settings: StepSettings
    dt: float                          #: control period [s]
    t: np.ndarray                      #: (N+1,) [s]
    q: np.ndarray                      #: (N+1, 4) attitude, scalar last, body to inertial
    error_deg: np.ndarray              #: (N+1,) attitude error angle [deg]
    omega_B: np.ndarray                #: (N+1, 3) body rate [rad/s]
    omega_ref_B: np.ndarray            #: (N+1, 3) rate reference of the slew law [rad/s]
    wheel_speeds: np.ndarray           #: (N+1, n) relative speeds Omega [rad/s]
    #: (N+1, n) the tachometer reading of the tick (noise, quantization) [rad/s]
    wheel_speeds_measured: np.ndarray
    h: np.ndarray                      #: (N+1, n) absolute wheel momenta [N m s]
    u_applied: np.ndarray              #: (N+1, n) applied motor torques [N m]
    torque_B_achieved: np.ndarray      #: (N+1, 3) -W u_applied [N m]
    #: (N+1, 3) mean torque the wheels exerted on the body over the period, -W dh/dt
    #: (motor torque and friction) [N m]
    torque_B_delivered: np.ndarray
    enabled: np.ndarray                #: (N+1, n) allocator's enabled wheels
    failed: np.ndarray                 #: (N+1, n) physically failed wheels
    momentum_I: np.ndarray             #: (N+1, 3) R(q) (I_B omega + W h) [N m s]
    momentum_I_ref: np.ndarray         #: (N+1, 3) bookkeeping reference [N m s]
    energy: np.ndarray                 #: (N+1,) kinetic energy [J]
    reports: Tuple[StepReport, ...]    #: (N+1,) the allocation step's report of each tick
    events: List[Tuple[float, str]] = field(default_factory=list)   #: (time [s], what)
    _columns: Dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def _column(self, name: str) -> np.ndarray:
        """Stack one report field over the ticks (once), read-only (NaN rows for None)."""
        col = self._columns.get(name)
        if col is None:
            if name in _REPORT_OPTIONAL:
                nan = np.full(self.plant.n, np.nan)
                col = np.array([nan if getattr(r, name, None) is None else getattr(r, name)
                                for r in self.reports], dtype=float)
            else:
                col = np.array([getattr(r, name) for r in self.reports],
                               dtype=_REPORT_ARRAYS[name])
            col.setflags(write=False)
            self._columns[name] = col
        return col

    # ------------------------------------------------------------------ report columns
    @property
    def law(self) -> str:
        """Return the allocation law of the run."""
        return self.settings.law

    @property
    def blend_k(self) -> float:
        """Return the blend factor of the run's settings."""
        return self.settings.blend_k

    @property
    def u_cmd(self) -> np.ndarray:
        """Return the motor torque commands [N m], (N+1, n)."""
        return self._column('wheel_torques')

    @property
    def torque_B_cmd(self) -> np.ndarray:
        """Return the controller's torque command [N m], (N+1, 3)."""
        return self._column('torque_B')

    @property
    def torque_B_alloc(self) -> np.ndarray:
        """Return -W u_cmd, what the allocator delivered [N m], (N+1, 3)."""
        return self._column('achieved_torque_B')

    @property
    def unallocated_torque_B(self) -> np.ndarray:
        """Return the torque the allocator could not deliver [N m], (N+1, 3)."""
        return self._column('unallocated_torque_B')

    @property
    def torque_utilization(self) -> np.ndarray:
        """Return the torque-envelope fraction of the command, (N+1,)."""
        return self._column('torque_utilization')

    @property
    def momentum_utilization(self) -> np.ndarray:
        """Return the momentum-envelope fraction of the wheels' momentum, (N+1,)."""
        return self._column('momentum_utilization')

    @property
    def null_space_torque(self) -> np.ndarray:
        """Return the null-space feedback torque [N m], (N+1, n)."""
        return self._column('null_space_torque')

    @property
    def null_space_scale(self) -> np.ndarray:
        """Return the factor applied to the feedback for the torque limits, (N+1,)."""
        return self._column('null_space_scale')

    @property
    def min_speed_separation(self) -> np.ndarray:
        """Return the smallest speed difference of two enabled wheels [rad/s], (N+1,)."""
        return self._column('min_speed_separation')

    @property
    def wheels_in_zero_band(self) -> np.ndarray:
        """Return how many enabled wheels are inside the zero-speed band, (N+1,) int."""
        col = self._columns.get('wheels_in_zero_band')
        if col is None:
            col = np.array([len(r.wheels_in_zero_band) for r in self.reports], dtype=int)
            col.setflags(write=False)
            self._columns['wheels_in_zero_band'] = col
        return col

    @property
    def separation_ok(self) -> np.ndarray:
        """Return whether the momentum target met separation and band, (N+1,) bool."""
        return self._column('separation_ok')

    @property
    def blend_k_used(self) -> np.ndarray:
        """Return the blend factor the momentum target needed, (N+1,)."""
        return self._column('blend_k_used')

    @property
    def time_to_saturation(self) -> np.ndarray:
        """Return the step's prediction of the time to momentum saturation [s], (N+1,)."""
        return self._column('time_to_saturation')

    @property
    def tach_fresh(self) -> np.ndarray:
        """Return whether the step used the wheel speeds, (N+1,) bool."""
        return self._column('tach_fresh')

    @property
    def active_facet(self) -> np.ndarray:
        """Return the active torque facet pair (-1, -1 if none), (N+1, 2) int."""
        return self._column('active_facet')

    @property
    def saturation(self) -> np.ndarray:
        """Return the per-wheel SAT_* codes, (N+1, n) int."""
        return self._column('saturation')

    @property
    def lower_bounds(self) -> np.ndarray:
        """Return the per-tick lower torque bound of each wheel [N m], (N+1, n), NaN: none."""
        return self._column('lower_bounds')

    @property
    def upper_bounds(self) -> np.ndarray:
        """Return the per-tick upper torque bound of each wheel [N m], (N+1, n), NaN: none."""
        return self._column('upper_bounds')

    @property
    def lower_bound_by(self) -> np.ndarray:
        """Return the BOUND_* code setting each lower bound, (N+1, n) float (NaN: none)."""
        return self._column('lower_bound_by')

    @property
    def upper_bound_by(self) -> np.ndarray:
        """Return the BOUND_* code setting each upper bound, (N+1, n) float (NaN: none)."""
        return self._column('upper_bound_by')

    @property
    def state_envelope_utilization(self) -> np.ndarray:
        """Return the gauge of the command in the current (bounded) envelope, (N+1,)."""
        return self._column('state_envelope_utilization')

    @property
    def friction_feedforward(self) -> np.ndarray:
        """Return the friction feed-forward in the commands [N m], (N+1, n), NaN: off."""
        return self._column('friction_torque')

    @property
    def torque_direction_error_deg(self) -> np.ndarray:
        """
        Return the angle between commanded and delivered body torque per tick [deg].

        Commanded: the controller's ``torque_B``; delivered: ``torque_B_delivered`` (-W dh/dt
        over the period that follows, from the plant). NaN where nothing is commanded or
        nothing delivered (:data:`NO_COMMAND_TORQUE`, :data:`NOTHING_DELIVERED`).

        :return: (N+1,)
        """
        cmd, got = self.torque_B_cmd, self.torque_B_delivered
        cross = np.linalg.norm(np.cross(cmd, got), axis=1)
        ang = np.degrees(np.arctan2(cross, np.einsum('ki,ki->k', cmd, got)))
        size = np.linalg.norm(cmd, axis=1)
        some = (size > NO_COMMAND_TORQUE) & (
            np.linalg.norm(got, axis=1) > NOTHING_DELIVERED * size)
        return np.where(some, ang, np.nan)

    @property
    def notes(self) -> Dict[str, float]:
        """Return each note of the step with the first time it appeared [s]."""
        notes: Dict[str, float] = {}
        for t, rep in zip(self.t, self.reports):
            for note in rep.notes:
                notes.setdefault(note, float(t))
        return notes

    # ------------------------------------------------------------------ derived
    @property
    def torque_margin(self) -> np.ndarray:
        """Return 1 - torque utilization of the command, per tick."""
        return 1.0 - self.torque_utilization

    @property
    def momentum_margin(self) -> np.ndarray:
        """Return 1 - momentum utilization of the wheels, per tick."""
        return 1.0 - self.momentum_utilization

    @property
    def momentum_B(self) -> np.ndarray:
        """Return the total wheel momentum W h per tick [N m s], (N+1, 3)."""
        return self.h @ self.plant.W.T

    @property
    def unallocated_norm(self) -> np.ndarray:
        """Return the norm of the unallocated torque per tick [N m]."""
        return np.linalg.norm(self.unallocated_torque_B, axis=1)

    @property
    def null_space_norm(self) -> np.ndarray:
        """Return the norm of the null-space torque per tick [N m]."""
        return np.linalg.norm(self.null_space_torque, axis=1)

    def momentum_error(self) -> np.ndarray:
        """
        Relative error of the inertial momentum bookkeeping, per tick.

        ``|R(q) L_B - L_I,ref| / scale`` with scale the largest momentum in play over the
        run: ``max(|L_I,ref|, |I_B omega_B|, sum_k |h_k|)`` (never below 1e-300).

        :return: (N+1,)
        """
        diff = np.linalg.norm(self.momentum_I - self.momentum_I_ref, axis=1)
        body = np.linalg.norm(self.omega_B @ self.plant.inertia_B.T, axis=1)
        scale = max(float(np.max(np.linalg.norm(self.momentum_I_ref, axis=1))),
                    float(np.max(body)), float(np.max(np.sum(np.abs(self.h), axis=1))),
                    1e-300)
        return diff / scale

    def slew_time(self, threshold_deg: float = SLEW_DONE_DEG) -> Optional[float]:
        """
        First time after which the attitude error stays below a threshold.

        :param threshold_deg: [deg]
        :return: [s], or None if the error is not below it at the end
        """
        above = np.nonzero(self.error_deg >= threshold_deg)[0]
        if above.size == 0:
            return float(self.t[0])
        k = int(above[-1])
        return None if k == len(self.t) - 1 else float(self.t[k + 1])

    def saturation_time(self) -> Optional[float]:
        """
        First time an enabled wheel's momentum ``J |Omega|`` reaches the allocator's limit.

        :return: [s] (:data:`SATURATION_FRACTION` of ``(1 - momentum_limit_margin) h_max``),
            None if never
        """
        limit = self.plant.h_max * (1.0 - self.settings.momentum_limit_margin)
        frac = self.plant.wheel_inertia * np.abs(self.wheel_speeds) / limit
        hit = np.any((frac >= SATURATION_FRACTION) & self.enabled, axis=1)
        idx = np.nonzero(hit)[0]
        return float(self.t[idx[0]]) if idx.size else None

    def summary(self) -> Dict[str, Any]:
        """
        Summarize the run (JSON-serializable; non-finite numbers become None).

        :return: {name: value}; times [s], speeds [rad/s], torques [N m], fractions of the
            limits, margins ``1 - utilization``, errors [deg]
        """
        p = self.plant
        dt = self.dt
        en = self.enabled
        speed_frac = np.abs(self.wheel_speeds) / p.speed_limit
        torque_frac = np.abs(self.u_applied) / p.tau_max
        band = self.settings.zero_speed_band
        in_band = self.wheels_in_zero_band > 0
        sep = self.min_speed_separation
        failed = sorted({int(k) for k in np.nonzero(np.any(self.failed, axis=0))[0]})
        ang = np.where(self.torque_utilization >= DIRECTION_MIN_UTILIZATION,
                       self.torque_direction_error_deg, np.nan)
        inside = self.state_envelope_utilization <= 1.0
        by = np.concatenate([self.lower_bound_by, self.upper_bound_by], axis=1)
        speed_bounded = np.any(by > 1, axis=1)     # a side set by power, speed or momentum
        return {
            'scenario': self.name,
            'law': self.law,
            'blend_k': self.blend_k if self.law == 'blend' else None,
            'duration_s': float(self.t[-1]),
            'slew_time_s': self.slew_time(),
            'final_error_deg': float(self.error_deg[-1]),
            'peak_speed_fraction': float(np.max(speed_frac)),
            'peak_torque_fraction': float(np.max(torque_frac)),
            'min_torque_margin': float(np.min(self.torque_margin)),
            'time_torque_saturated_s': float(np.sum(self.torque_utilization > 1.0) * dt),
            'min_momentum_margin': _finite_or_none(np.min(self.momentum_margin)),
            'min_speed_separation': _finite_or_none(np.min(sep)),
            'final_speed_separation': _finite_or_none(sep[-1]),
            'time_in_zero_band_s': float(np.sum(in_band) * dt) if band > 0 else 0.0,
            'max_unallocated_torque': float(np.max(self.unallocated_norm)),
            'max_null_space_torque': float(np.max(self.null_space_norm)),
            'time_to_saturation_s': self.saturation_time(),
            'final_time_to_saturation_s': _finite_or_none(self.time_to_saturation[-1]),
            'final_momentum_headroom': _finite_or_none(self.momentum_margin[-1]),
            'max_momentum_error': float(np.max(self.momentum_error())),
            'max_direction_error_deg': _nanmax_or_none(ang),
            'max_direction_error_inside_deg': _nanmax_or_none(ang[inside]),
            'time_speed_bounded_s': float(np.sum(speed_bounded) * dt),
            'failed_wheels': failed,
            'enabled_wheels_final': [int(k) for k in np.nonzero(en[-1])[0]],
        }

    def save(self, path: PathLike) -> Path:
        """
        Write the run as one ``.npz`` file (arrays and a JSON header; :func:`load_result`).

        :param path: the file (``.npz`` is appended by numpy when missing)
        :return: the path written
        """
        p = self.plant
        meta = {
            'name': self.name, 'dt': self.dt, 'events': self.events,
            'settings': asdict(self.settings),
            'plant': {'axes': p.array.axes.tolist(), 'h_max': p.h_max.tolist(),
                      'tau_max': p.tau_max.tolist(), 'names': list(p.array.names),
                      'wheel_inertia': p.wheel_inertia.tolist(),
                      'inertia_B': p.inertia_B.tolist(),
                      'limits': {name: getattr(p.limits, name).tolist() for name in _LIMITS},
                      'friction': {name: getattr(p.friction, name).tolist()
                                   for name in _FRICTION}},
            'reports': {
                'momentum_commands': [_list_or_none(r.momentum_commands) for r in self.reports],
                'speed_commands': [_list_or_none(r.speed_commands) for r in self.reports],
                'lost_axes': [np.asarray(r.lost_axes).tolist() for r in self.reports],
                'mode': [r.mode for r in self.reports],
                'notes': [list(r.notes) for r in self.reports],
                **{name: [list(getattr(r, name)) for r in self.reports]
                   for name in _REPORT_TUPLES}},
        }
        arrays = {name: getattr(self, name) for name in STATE_COLUMNS}
        arrays.update({f'report.{name}': self._column(name)
                       for name in (*_REPORT_ARRAYS, *_REPORT_OPTIONAL)})
        path = Path(path)
        np.savez_compressed(path, meta=np.array(json.dumps(meta)), **arrays)
        return path if path.suffix == '.npz' else path.with_name(path.name + '.npz')


def _list_or_none(x) -> Optional[list]:
    return None if x is None else np.asarray(x).tolist()


def load_result(path: PathLike) -> SimResult:
    """
    Read a run written by :meth:`SimResult.save`.

    :param path: the ``.npz`` file
    :return: the run, with its plant, settings and step reports rebuilt
    :raises ValueError: when the file is not a saved run
    """
    with np.load(Path(path), allow_pickle=False) as data:
        if 'meta' not in data.files:
            raise ValueError(f'{path}: not a saved simulation run (no meta entry)')
        meta = json.loads(str(data['meta']))
        arrays = {name: data[name] for name in data.files if name != 'meta'}
    pm = meta['plant']
    array = WheelArray(np.array(pm['axes']), pm['h_max'], pm['tau_max'], names=pm['names'])
    n = array.n
    plant = Plant(array, pm['wheel_inertia'], pm['inertia_B'],
                  limits=WheelLimits.of(n, **pm['limits']),
                  friction=FrictionModel.of(n, **pm['friction']))
    lists = meta['reports']
    reports = []
    for k in range(arrays['t'].shape[0]):
        row = {name: arrays[f'report.{name}'][k] for name in _REPORT_ARRAYS}
        for name in _REPORT_SCALARS:
            row[name] = row[name].item()
        for name, dtype in _REPORT_OPTIONAL.items():
            v = arrays[f'report.{name}'][k]
            row[name] = None if np.all(np.isnan(v)) else v.astype(dtype)
        row['active_facet'] = tuple(int(i) for i in row['active_facet'])
        momentum, speed = lists['momentum_commands'][k], lists['speed_commands'][k]
        reports.append(StepReport(
            **row, momentum_commands=None if momentum is None else np.array(momentum),
            speed_commands=None if speed is None else np.array(speed),
            lost_axes=np.array(lists['lost_axes'][k], dtype=float).reshape(-1, 3),
            mode=lists['mode'][k], notes=tuple(lists['notes'][k]),
            **{name: tuple(lists[name][k]) for name in _REPORT_TUPLES}))
    return SimResult(name=meta['name'], plant=plant, settings=StepSettings(**meta['settings']),
                     dt=float(meta['dt']), events=[(float(t), str(e)) for t, e in meta['events']],
                     reports=tuple(reports), **{c: arrays[c] for c in STATE_COLUMNS})


# ---------------------------------------------------------------------- text and files
#: Files :func:`write_run` writes.
SUMMARY_FILE = 'summary.json'
RESULT_FILE = 'result.npz'


def write_run(result: SimResult, directory: PathLike) -> List[Path]:
    """
    Write ``summary.json`` (:meth:`SimResult.summary`) and ``result.npz`` (the whole run).

    :param result: the run
    :param directory: output directory (created)
    :return: the written paths
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    summary = out / SUMMARY_FILE
    summary.write_text(json.dumps(result.summary(), indent=2, default=str) + '\n',
                       encoding='utf-8')
    return [summary, result.save(out / RESULT_FILE)]


def run_label(summary: Dict[str, Any]) -> str:
    """
    Name a run by its law (``linf``, ``l2``, ``blend k=0.3``).

    :param summary: a :meth:`SimResult.summary` dict
    :return: the label
    """
    if summary['law'] == 'blend':
        return f'blend k={summary["blend_k"]:g}'
    return summary['law']


def _fmt(value: Any, fmt: str) -> str:
    if value is None:
        return '-'
    if isinstance(value, float):
        return format(value, fmt)
    return str(value)


def summary_table(summaries: Sequence[Dict[str, Any]]) -> str:
    """
    Format one or more run summaries as a text table, one column per run.

    :param summaries: :meth:`SimResult.summary` dicts
    :return: the table
    """
    labels = [f'{label} [{unit}]' if unit else label for _, label, unit, _ in SUMMARY_ROWS]
    width = max(len(s) for s in labels)
    heads = [run_label(s) for s in summaries]
    cells = [[_fmt(s.get(row[0]), row[3]) for s in summaries] for row in SUMMARY_ROWS]
    colw = [max(len(heads[j]), *(len(c[j]) for c in cells)) for j in range(len(summaries))]
    lines = [f'{"":<{width}}  ' + '  '.join(f'{h:>{w}}' for h, w in zip(heads, colw))]
    for label, row in zip(labels, cells):
        lines.append(f'{label:<{width}}  ' + '  '.join(f'{c:>{w}}' for c, w in zip(row, colw)))
    failed = summaries[0].get('failed_wheels') if summaries else None
    if failed:
        lines.append(f'{"failed wheels (0-based)":<{width}}  {failed}')
    return '\n'.join(lines)


def summary_notes(summary: Dict[str, Any]) -> List[str]:
    """
    Explain the figures of a run summary that look like faults but are the design.

    The slew law (:mod:`rw_allocator.sim.controller`) commands more torque than the envelope
    holds while the body accelerates, on purpose: the allocator scales such a command back
    along its own direction onto the envelope, so "time command outside torque envelope",
    a negative torque margin and the unallocated torque are the expected result, not a loss.

    :param summary: a :meth:`SimResult.summary` dict
    :return: one sentence per note (none when nothing needs explaining)
    """
    notes = []
    outside = summary.get('time_torque_saturated_s') or 0.0
    if outside > 0.0:
        peak = 1.0 - summary['min_torque_margin']
        notes.append(
            f'The slew law over-commands the torque envelope on purpose (up to {peak:.2f} '
            f'times what the envelope holds along the command, {outside:.1f} s of the run): '
            f'its rate gain is high so that the body accelerates at the edge of the envelope. '
            f'The allocator scales each such command back along its own direction onto the '
            f'envelope (counted as scaled_commands in /diagnostics), so the body torque keeps '
            f'the eigen-axis direction; the unallocated torque '
            f'(max {summary["max_unallocated_torque"]:.3f} N m) is the part scaled away.')
    return notes


__all__ = [
    'DIRECTION_MIN_UTILIZATION', 'NO_COMMAND_TORQUE', 'NOTHING_DELIVERED', 'RESULT_FILE',
    'SATURATION_FRACTION', 'SLEW_DONE_DEG', 'STATE_COLUMNS', 'SUMMARY_FILE', 'SUMMARY_ROWS',
    'SimResult', 'load_result', 'run_label', 'summary_notes', 'summary_table', 'write_run',
]
