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
The validated configuration snapshot: :class:`AllocatorConfig` and its cross-field checks.

:func:`config_from_parameters` checks a candidate set of values against the table
(:mod:`rw_allocator.config.table`, the only place with ranges and choices) and across fields
(array lengths against the wheel count, axes that span 3-D), gathering every reason into one
``ValueError``. The result is a frozen :class:`AllocatorConfig` with typed fields only; a
consumer swaps the whole snapshot when a configuration is applied, never single fields.
:meth:`AllocatorConfig.step_settings` is the one mapping of a configuration to the
allocation step's constants.

Rank of the enabled wheels: the configured wheels (all of them, enabled or not) must span 3-D,
otherwise the configuration is rejected. The *enabled* subset may be rank-deficient (wheels
disabled after failures): that is a state to report, not a configuration error, so it is
accepted and described by :attr:`AllocatorConfig.lost_axes` and
:attr:`AllocatorConfig.warnings`; the allocator then reaches only the spanned subspace and
reports the rest as unallocated. With no wheel enabled at all (rank 0) the configuration is
accepted too, every command is unallocated, and :meth:`AllocatorConfig.active_array` is None.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import functools
import hashlib
import json
from types import MappingProxyType
from typing import Any, Dict, Iterable, List, Mapping, Optional, Tuple

import numpy as np

from rw_allocator.config.table import MAX_WHEELS, PARAMETERS, PARAMETERS_BY_NAME, ParamSpec
from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.health import HealthSettings
from rw_allocator.control.step import StepSettings
from rw_allocator.control.wheel_limits import WheelLimits
from rw_allocator.geometry.linalg import (limit_range, lost_axes as _lost_axes, per_wheel,
                                          rank as _rank, SPAN_TOL)
from rw_allocator.geometry.wheel_array import WheelArray

#: The parameters that give the wheel geometry: when none of them came from a params file,
#: the command line or the state file, the node refuses to start (:data:`NO_GEOMETRY`)
#: rather than fly the table's default six-wheel array without a word. ``symmetric.axis`` and
#: ``symmetric.elevation_deg`` alone do not count: they shape a symmetric array but do not say
#: there is one (``-p symmetric.axis:=z`` with a mis-keyed file would fly the default six).
GEOMETRY_PARAMETERS = ('wheel_axes', 'symmetric.count')

#: The one-line refusal of a start without any of :data:`GEOMETRY_PARAMETERS`.
NO_GEOMETRY = ('no wheel geometry given (wheel_axes or symmetric.count): pass a params file '
               'keyed /**: or <node name>: (config/six_wheel.yaml)')


def geometry_given(given: Iterable[str]) -> bool:
    """
    Tell whether a set of given parameter names includes the wheel geometry.

    :param given: names of the parameters that were set (params file, command line, state
        file), dotted as in the table
    :return: True when one of :data:`GEOMETRY_PARAMETERS` is among them
    """
    return not set(GEOMETRY_PARAMETERS).isdisjoint(given)


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a)
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class AllocatorConfig:
    """
    A validated wheel configuration and allocator settings: one immutable snapshot.

    Build it with :func:`config_from_parameters` (or ``params_file.load_config``),
    which checks every field; the arrays are read-only. ``array()`` and ``active_array()``
    return the :class:`WheelArray` values built once with the snapshot. What is built from
    them (the allocation step and its facet tables) belongs to whoever uses the
    configuration (the runtime's snapshot), not to the configuration.

    Every value is a typed field. The values as the parameter table names them (what a
    parameter change is merged into) are :meth:`parameters`, the one access path to them.
    """

    wheel_names: Tuple[str, ...]        #: (n,) names, configured order
    axes: np.ndarray                    #: (n, 3) unit spin axes, body frame
    h_max: np.ndarray                   #: (n,) momentum limits [N m s]
    tau_max: np.ndarray                 #: (n,) torque limits [N m]
    inertia: np.ndarray                 #: (n,) wheel spin inertias [kg m^2]
    enabled: np.ndarray                 #: (n,) bool, wheel may be commanded
    law: str                            #: 'linf', 'l2' or 'blend'
    blend_k: float                      #: blend factor in [0, 1]
    null_space_gain: float              #: [1/s]
    null_space_min_speed_separation: float  #: [rad/s]
    null_space_zero_speed_band: float   #: [rad/s]
    null_space_zero_band_mode: str      #: 'avoid' or 'cross'
    momentum_torque: str                #: 'derivative' or 'none'
    tach_timeout: float                 #: [s]
    #: a reading beyond this multiple of a wheel's top speed is dropped (see plausible_speed)
    speed_plausibility: float
    margin_warn: float                  #: envelope margin below which diagnostics warn
    control_rate_hz: float              #: [Hz]
    momentum_limit_margin: float        #: fraction of h_max counted as at the limit
    feedforward_timeout: float          #: feed-forward older than this is dropped [s]
    stamp_tolerance: float              #: allowed stamp lead / step back [s]
    diagnostics_rate_hz: float          #: [Hz]
    status_rate_hz: float               #: highest status-topic rate [Hz], 0: every step
    qos_tach_deadline: bool             #: QoS deadline of tach_timeout on the tach topics
    qos_reliability: str                #: 'reliable' or 'best_effort'
    qos_depth: int                      #: history depth, >= 1
    qos_tach_reliability: str           #: 'best_effort' or 'reliable' (wheel-speed topics)
    min_torque: np.ndarray              #: (n,) deadband [N m], 0: none
    power_limit: np.ndarray             #: (n,) motor power limit [W], 0: none
    max_speed: np.ndarray               #: (n,) speed limit [rad/s], 0: none
    friction_coulomb: np.ndarray        #: (n,) Coulomb friction [N m]
    friction_static: np.ndarray         #: (n,) static friction [N m], 0: no Stribeck peak
    friction_stribeck_speed: np.ndarray  #: (n,) Stribeck speed [rad/s], 0: no Stribeck term
    friction_viscous: np.ndarray        #: (n,) viscous coefficient [N m s/rad]
    friction_feedforward: bool          #: add the modelled friction's opposite
    #: (n,) fixed null-space speed targets [rad/s]; None: the paper's law distribution
    wheel_speed_targets: Optional[np.ndarray]
    #: (m, 3) unit rows in B, m in 1..3, linearly independent; None: the three body axes
    control_axes: Optional[np.ndarray]
    health_mode: str                    #: 'off', 'report' or 'disable'
    health_loss_threshold: float        #: flag below an effectiveness of 1 - this
    health_persistence: float           #: [s] beyond the threshold this long: failed
    health_filter_time: float           #: [s] residual filter time constant
    health_min_excitation: float        #: fraction of max_torque below which a tick is mute
    wheel_assembly: str                 #: hardware_id of the /diagnostics status
    frame_id: str                       #: frame of the body-torque outputs and markers
    state_file: str                     #: file of the runtime changes, '' when off
    lock: str                           #: 'none', 'tighten_only' or 'frozen' (LOCKS)
    wheel_enabled_topic: bool           #: the wheel_enabled subscription exists
    reset_counters_service: bool        #: the ~/reset_counters service exists
    #: symmetry axis of the symmetric array ('x', 'y', 'z'), None when wheel_axes was given
    symmetric_axis: Optional[str]
    #: (3 - rank, 3) unit vectors the enabled wheels cannot act along (empty when rank 3)
    lost_axes: np.ndarray
    #: human-readable notes about an accepted but degraded configuration
    warnings: Tuple[str, ...] = ()
    #: every parameter value of the table after defaults and normalization (see parameters())
    _parameters: Mapping[str, Any] = field(default_factory=dict, repr=False)
    _array: Optional[WheelArray] = field(default=None, repr=False)
    _active: Optional[WheelArray] = field(default=None, repr=False)

    def __post_init__(self):
        """Build the wheel arrays once (and re-check the geometry through WheelArray)."""
        if self._array is None:
            object.__setattr__(self, '_array', WheelArray(
                self.axes, self.h_max, self.tau_max, names=self.wheel_names))
        if self._active is None:
            idx = self.active_indices
            if len(idx) == self.n:
                active = self._array
            elif idx:
                active = self._array.subset(idx, allow_rank_deficient=True)
            else:
                active = None
            object.__setattr__(self, '_active', active)
        object.__setattr__(self, '_parameters', MappingProxyType(dict(self._parameters)))

    # ------------------------------------------------------------------ wheel arrays
    def array(self) -> WheelArray:
        """
        Return the wheel array of all configured wheels, enabled or not (rank 3).

        :return: the cached :class:`WheelArray`
        """
        return self._array

    def active_array(self) -> Optional[WheelArray]:
        """
        Return the wheel array of the enabled wheels only, in configured order.

        It may be rank-deficient (``allow_rank_deficient=True``); see :attr:`lost_axes`.

        :return: the cached :class:`WheelArray` (the same object as :meth:`array` when every
            wheel is enabled), or None when no wheel is enabled
        """
        return self._active

    def step_settings(self) -> StepSettings:
        """
        Return the constants of the allocation step: the one mapping config -> StepSettings.

        :return: :class:`rw_allocator.control.step.StepSettings`, every field taken from this
            configuration
        """
        return StepSettings(
            law=self.law, blend_k=self.blend_k, null_gain=self.null_space_gain,
            min_speed_separation=self.null_space_min_speed_separation,
            zero_speed_band=self.null_space_zero_speed_band,
            zero_band_mode=self.null_space_zero_band_mode,
            momentum_limit_margin=self.momentum_limit_margin,
            tach_timeout=self.tach_timeout, momentum_torque=self.momentum_torque,
            friction_feedforward=self.friction_feedforward)

    @functools.cached_property
    def wheel_limits(self) -> WheelLimits:
        """Return the per-wheel limits of the torque bounds (built once with the snapshot)."""
        return WheelLimits.of(self.n, max_torque=self.tau_max, max_momentum=self.h_max,
                              inertia=self.inertia, min_torque=self.min_torque,
                              power_limit=self.power_limit, max_speed=self.max_speed)

    @functools.cached_property
    def plausible_speed(self) -> Tuple[float, ...]:
        """
        Return the largest plausible |speed| of each wheel [rad/s], n floats.

        ``speed_plausibility`` times the wheel's top speed: ``max_speed``, or
        ``max_momentum / wheel_inertia`` where that is lower or ``max_speed`` is 0. A reading
        beyond it is not a wheel's: the runtime drops it.
        """
        top = self.h_max / self.inertia
        top = np.where((self.max_speed > 0.0) & (self.max_speed < top), self.max_speed, top)
        return tuple((self.speed_plausibility * top).tolist())

    @functools.cached_property
    def friction(self) -> FrictionModel:
        """Return the modelled wheel friction in Basilisk's conventions, built once."""
        return FrictionModel.of(self.n, coulomb=self.friction_coulomb,
                                static=self.friction_static,
                                stribeck_speed=self.friction_stribeck_speed,
                                viscous=self.friction_viscous)

    def health_settings(self) -> HealthSettings:
        """
        Return the health monitor's settings: the one mapping config -> HealthSettings.

        :return: :class:`rw_allocator.control.health.HealthSettings` of the ``health.*``
            parameters
        """
        return HealthSettings(mode=self.health_mode, loss_threshold=self.health_loss_threshold,
                              persistence=self.health_persistence,
                              filter_time=self.health_filter_time,
                              min_excitation=self.health_min_excitation)

    def parameters(self) -> Mapping[str, Any]:
        """
        Return every parameter value as the table names it (read-only).

        These are the values the configuration was built from, after defaults and
        normalization (arrays as tuples, integers given for doubles as floats), including
        the ones a typed field does not keep as given (an empty ``wheel_names``, a single
        ``max_torque``). A parameter change is validated as these values updated with the
        change (see :func:`config_from_parameters`); equality and hashing compare them.

        :return: {parameter name: value}, a read-only mapping
        """
        return self._parameters

    @property
    def n(self) -> int:
        """Return the number of configured wheels."""
        return len(self.wheel_names)

    @property
    def active_indices(self) -> Tuple[int, ...]:
        """0-based indices of the enabled wheels into the configured order."""
        return tuple(int(k) for k in np.nonzero(self.enabled)[0])

    @property
    def active_rank(self) -> int:
        """Rank of the enabled wheels' axes (3 unless wheels were disabled)."""
        return 3 - self.lost_axes.shape[0]

    @functools.cached_property
    def config_id(self) -> str:
        """
        Short stable hash of the wheel configuration, for diagnostics.

        It covers the names, axes, limits, inertias and enabled flags, and what else shapes
        a report (deadband, power and speed limits, friction, control axes; each only when
        set, so a configuration without them keeps the id it had before they existed), not
        the law or the loop settings, with numbers rounded to 12 significant digits, so
        equal configurations give equal ids on every platform.
        """
        def nums(a):
            return [f'{float(x):.12g}' for x in np.ravel(a)]
        doc = {'names': list(self.wheel_names), 'axes': nums(self.axes),
               'h_max': nums(self.h_max), 'tau_max': nums(self.tau_max),
               'inertia': nums(self.inertia), 'enabled': [bool(x) for x in self.enabled]}
        for key in ('min_torque', 'power_limit', 'max_speed', 'friction_coulomb',
                    'friction_static', 'friction_stribeck_speed', 'friction_viscous'):
            if np.any(getattr(self, key)):
                doc[key] = nums(getattr(self, key))
        if self.control_axes is not None:
            doc['control_axes'] = nums(self.control_axes)
        text = json.dumps(doc, sort_keys=True, separators=(',', ':'))
        return hashlib.sha256(text.encode('utf-8')).hexdigest()[:12]

    def _key(self) -> tuple:
        return tuple(sorted((k, _hashable(v)) for k, v in self._parameters.items()))

    def __eq__(self, other) -> bool:
        """Compare every parameter value."""
        if not isinstance(other, AllocatorConfig):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        """Hash every parameter value."""
        return hash(self._key())


def _hashable(v: Any) -> Any:
    return tuple(v) if isinstance(v, (list, tuple)) else v


# ---------------------------------------------------------------------- validation
def config_from_parameters(values: Mapping[str, Any]) -> AllocatorConfig:
    """
    Validate a candidate set of parameter values as a whole and build the configuration.

    Starts from the table's defaults and overlays ``values``. Every reason the candidate is
    wrong is gathered into one ``ValueError`` that names the parameter, the expected shape or
    range and what came, e.g. ``'invalid configuration: wheel_axes must have 3*n values
    (n >= 3), got 8; max_torque must have 1 or 6 values (one per wheel), got 2'``.

    Cross-field rules: ``wheel_axes`` (when non-empty) has 3 values per wheel, 3 to
    :data:`~rw_allocator.config.table.MAX_WHEELS` wheels, no zero-length row, and the wheels
    span 3-D; otherwise ``symmetric.*`` builds the axes. ``wheel_names`` is empty or has n
    unique non-empty names; ``max_torque``, ``max_momentum`` and ``wheel_inertia`` have 1 or
    n values; ``enabled`` is empty or has n values. A rank-deficient *enabled* subset (even
    an empty one) is accepted and reported in ``lost_axes`` and ``warnings`` (see the module
    docstring).

    :param values: {parameter name: value}; a name not in the table
        (:data:`rw_allocator.config.table.PARAMETERS`) is an error
    :return: the validated, immutable configuration
    :raises ValueError: ``'invalid configuration: '`` followed by every reason, '; '-separated
    """
    reasons: List[str] = []
    unknown = sorted(str(k) for k in values if k not in PARAMETERS_BY_NAME)
    if unknown:
        reasons.append(f'unknown parameter(s) {unknown} (known parameters: '
                       f'{", ".join(p.name for p in PARAMETERS)})')
    v: Dict[str, Any] = {}
    for spec in PARAMETERS:
        norm, why = spec.check(values.get(spec.name, spec.default))
        reasons.extend(why)
        v[spec.name] = norm                     # None marks a value that failed its check

    axes, n = _axes(v, reasons)
    names = _names(v, n, reasons)
    limits = {name: _per_wheel(v, name, n, reasons)
              for name in ('max_torque', 'max_momentum', 'wheel_inertia')}
    enabled = _enabled(v, n, reasons)
    wheel = {name: _per_wheel_zero(v, name, n, reasons) for name in _ZERO_ALLOWED}
    _wheel_rules(wheel, limits['max_torque'], reasons)
    targets = _targets(v, n, wheel['max_speed'], limits, reasons)
    control_axes = _control_axes(v['control_axes'], reasons)
    if axes is not None:
        rank = _rank(axes, SPAN_TOL)
        if rank < 3:
            src = 'wheel_axes' if v['wheel_axes'] else 'the symmetric.* axes'
            reasons.append(f'{src} must span 3-D (rank 3), got rank {rank}: the wheels cannot '
                           f'act about every body axis (a direction along which the axes '
                           f'have less than {SPAN_TOL:g} of their best conditioning counts '
                           f'as lost)')
    if reasons:
        raise ValueError('invalid configuration: ' + '; '.join(reasons))

    lost = _lost_axes(axes[enabled])
    warnings = ()
    if not enabled.any():
        warnings = ('no wheel is enabled: every command is unallocated',)
    elif lost.shape[0]:
        disabled = [names[k] for k in range(n) if not enabled[k]]
        warnings = (f'the enabled wheels span rank {3 - lost.shape[0]} only (disabled: '
                    f'{disabled}); no torque or momentum along '
                    f'{[[round(float(x), 6) + 0.0 for x in row] for row in lost]}',)
    try:
        return AllocatorConfig(
            wheel_names=names, axes=_readonly(axes),
            h_max=_readonly(limits['max_momentum']), tau_max=_readonly(limits['max_torque']),
            inertia=_readonly(limits['wheel_inertia']), enabled=_readonly(enabled),
            law=v['allocation_law'], blend_k=v['blend_k'],
            null_space_gain=v['null_space.gain'],
            null_space_min_speed_separation=v['null_space.min_speed_separation'],
            null_space_zero_speed_band=v['null_space.zero_speed_band'],
            null_space_zero_band_mode=v['null_space.zero_band_mode'],
            momentum_torque=v['momentum_torque'],
            tach_timeout=v['tach_timeout'], speed_plausibility=v['speed_plausibility'],
            margin_warn=v['margin_warn'],
            control_rate_hz=v['control_rate_hz'],
            momentum_limit_margin=v['momentum_limit_margin'],
            feedforward_timeout=v['feedforward_timeout'], stamp_tolerance=v['stamp_tolerance'],
            diagnostics_rate_hz=v['diagnostics_rate_hz'], status_rate_hz=v['status_rate_hz'],
            qos_tach_deadline=v['qos.tach_deadline'], qos_reliability=v['qos.reliability'],
            qos_depth=v['qos.depth'], qos_tach_reliability=v['qos.tach_reliability'],
            min_torque=_readonly(wheel['min_torque']),
            power_limit=_readonly(wheel['power_limit']), max_speed=_readonly(wheel['max_speed']),
            friction_coulomb=_readonly(wheel['friction.coulomb']),
            friction_static=_readonly(wheel['friction.static']),
            friction_stribeck_speed=_readonly(wheel['friction.stribeck_speed']),
            friction_viscous=_readonly(wheel['friction.viscous']),
            friction_feedforward=v['friction.feedforward'],
            wheel_speed_targets=None if targets is None else _readonly(targets),
            control_axes=None if control_axes is None else _readonly(control_axes),
            health_mode=v['health.mode'], health_loss_threshold=v['health.loss_threshold'],
            health_persistence=v['health.persistence'],
            health_filter_time=v['health.filter_time'],
            health_min_excitation=v['health.min_excitation'],
            wheel_assembly=v['wheel_assembly'], frame_id=v['frame_id'],
            state_file=v['state_file'], lock=v['lock'],
            wheel_enabled_topic=v['wheel_enabled_topic'],
            reset_counters_service=v['reset_counters_service'],
            symmetric_axis=None if v['wheel_axes'] else v['symmetric.axis'],
            lost_axes=_readonly(lost), warnings=warnings, _parameters=v)
    except ValueError as exc:                   # the checks above should make this unreachable
        raise ValueError(f'invalid configuration: {exc}') from None


def _axes(v: Dict[str, Any], reasons: List[str]) -> Tuple[Optional[np.ndarray], Optional[int]]:
    """Axes (n, 3) and n, from wheel_axes or symmetric.*; (None, None) when they are wrong."""
    flat = v['wheel_axes']
    if flat is None:
        return None, None
    if flat:
        if len(flat) % 3 or len(flat) < 9:
            reasons.append(f'wheel_axes must have 3*n values (n >= 3), got {len(flat)}')
            return None, None
        if len(flat) > 3 * MAX_WHEELS:
            reasons.append(f'wheel_axes must have at most {MAX_WHEELS} wheels '
                           f'({3 * MAX_WHEELS} values), got {len(flat) // 3}')
            return None, None
        axes = np.array(flat, dtype=float).reshape(-1, 3)
        zero = [k + 1 for k in range(axes.shape[0]) if not np.any(axes[k] != 0.0)]
        if zero:
            reasons.append(f'wheel_axes rows must have non-zero length, row(s) {zero} '
                           f'(1-based) are zero')
            return None, axes.shape[0]
        # WheelArray normalizes rows of any finite length and refuses unresolvable geometry
        # (near-parallel pairs, near-coplanar triples); the rank is checked below
        try:
            unit = WheelArray(axes, allow_rank_deficient=True).axes
        except ValueError as exc:
            reasons.append(f'wheel_axes: {exc}')
            return None, axes.shape[0]
        return np.array(unit), axes.shape[0]
    count, elev, axis = (v['symmetric.count'], v['symmetric.elevation_deg'],
                         v['symmetric.axis'])
    if count is None or elev is None or axis is None:
        return None, count
    if elev == 0.0:
        reasons.append('symmetric.elevation_deg must not be 0 [deg]: every axis would lie in '
                       'the plane normal to symmetric.axis (rank 2, not 3-D)')
        return None, count
    try:
        return np.array(WheelArray.symmetric(count, elev, axis=axis).axes), count
    except ValueError as exc:                   # not expected after the table's checks
        reasons.append(f'symmetric.* give no valid wheel array: {exc}')
        return None, count


def _names(v: Dict[str, Any], n: Optional[int], reasons: List[str]) -> Tuple[str, ...]:
    names = v['wheel_names']
    if names is None:
        return ()
    if not names:
        return tuple(f'rw{k + 1}' for k in range(n or 0))
    bad = []
    if n is not None and len(names) != n:
        bad.append(f'wheel_names must have 0 or {n} values (one per wheel), got {len(names)}')
    empty = [k for k, s in enumerate(names) if not s.strip()]
    if empty:
        bad.append(f'wheel_names must be non-empty strings, element(s) {empty} are empty')
    reasons.extend(bad)
    return tuple(names)


def _per_wheel(v: Dict[str, Any], name: str, n: Optional[int],
               reasons: List[str]) -> Optional[np.ndarray]:
    """Broadcast a 1-or-n limit list to (n,) and check its representable range and ratio."""
    vals = v[name]
    if vals is None:
        return None
    if n is None:
        if len(vals) == 0:
            reasons.append(f'{name} must have 1 or n values (one per wheel), got 0')
        return None
    found = []
    unit = PARAMETERS_BY_NAME[name].unit
    arr = per_wheel(np.array(vals, dtype=float), n, name, unit, found)
    if not found:                               # positive and finite: checked by the table
        limit_range(arr, name, unit, found)
    reasons.extend(found)
    return None if found else arr


def _enabled(v: Dict[str, Any], n: Optional[int], reasons: List[str]) -> np.ndarray:
    flags = v['enabled']
    if flags is None or n is None:
        return np.ones(n or 0, dtype=bool)
    if not flags:
        return np.ones(n, dtype=bool)
    if len(flags) != n:
        reasons.append(f'enabled must have 0 or {n} values (one per wheel), got {len(flags)}')
        return np.ones(n, dtype=bool)
    return np.array(flags, dtype=bool)


#: The per-wheel lists where 0 means "none" (1 or n values, each >= 0).
_ZERO_ALLOWED = ('min_torque', 'power_limit', 'max_speed', 'friction.coulomb',
                 'friction.static', 'friction.stribeck_speed', 'friction.viscous')


def _per_wheel_zero(v: Dict[str, Any], name: str, n: Optional[int],
                    reasons: List[str]) -> Optional[np.ndarray]:
    """Broadcast a 1-or-n list whose 0 means none to (n,) (range checked by the table)."""
    vals = v[name]
    if vals is None:
        return None
    if n is None or len(vals) == 0:
        if len(vals) == 0:
            reasons.append(f'{name} must have 1 or n values (one per wheel), got 0')
        return None
    found: List[str] = []
    arr = per_wheel(np.array(vals, dtype=float), n, name, PARAMETERS_BY_NAME[name].unit, found,
                    allow_zero=True)
    reasons.extend(found)
    return None if found else arr


def _wheel_rules(wheel: Dict[str, Optional[np.ndarray]], tau_max: Optional[np.ndarray],
                 reasons: List[str]) -> None:
    """Deadband and friction below the torque limit, static friction at least Coulomb."""
    def bad(mask: np.ndarray) -> List[int]:
        return [int(k) for k in np.nonzero(mask)[0]]

    coulomb, static = wheel['friction.coulomb'], wheel['friction.static']
    if coulomb is not None and static is not None:
        low = bad((static > 0.0) & (static < coulomb))
        if low:
            reasons.append(f'friction.static must be 0 or at least friction.coulomb [N m], '
                           f'wheel(s) {low} have {static[low].tolist()} < '
                           f'{coulomb[low].tolist()}')
    if tau_max is None:
        return
    for name, why in (('min_torque', 'the wheel could never be commanded'),
                      ('friction.coulomb', 'the motor could not overcome it'),
                      ('friction.static', 'the motor could not overcome it')):
        arr = wheel[name]
        if arr is None:
            continue
        over = bad(arr >= tau_max)
        if over:
            reasons.append(f'{name} must be below max_torque [N m] ({why}), wheel(s) {over} '
                           f'have {arr[over].tolist()} >= {tau_max[over].tolist()}')


def speed_target_reasons(targets: np.ndarray, max_speed: np.ndarray, inertia: np.ndarray,
                         h_max: np.ndarray, source: str = 'wheel_speed_targets') -> List[str]:
    """
    Tell why wheel-speed targets cannot be flown: beyond a wheel's speed or momentum limit.

    The parameter and the ``wheel_speed_targets`` topic use the same rule.

    :param targets: (n,) speed targets [rad/s], finite
    :param max_speed: (n,) speed limits [rad/s], 0: none
    :param inertia: (n,) wheel inertias [kg m^2]
    :param h_max: (n,) momentum limits [N m s]
    :param source: the name for messages
    :return: the reasons, empty when the targets are within every limit
    """
    reasons = []
    fast = [int(k) for k in np.nonzero((max_speed > 0.0) & (np.abs(targets) > max_speed))[0]]
    if fast:
        reasons.append(f'{source} must be within max_speed [rad/s], wheel(s) {fast} have '
                       f'{targets[fast].tolist()} beyond {max_speed[fast].tolist()}')
    big = [int(k) for k in np.nonzero(inertia * np.abs(targets) >= h_max)[0]]
    if big:
        reasons.append(f'{source} must keep inertia * |target| below max_momentum [N m s], '
                       f'wheel(s) {big} have {targets[big].tolist()} rad/s, i.e. '
                       f'{(inertia * targets)[big].tolist()} N m s against '
                       f'{h_max[big].tolist()}')
    return reasons


def _targets(v: Dict[str, Any], n: Optional[int], max_speed: Optional[np.ndarray],
             limits: Dict[str, Optional[np.ndarray]],
             reasons: List[str]) -> Optional[np.ndarray]:
    """Return the fixed speed targets (n,), or None for the law's distribution."""
    vals = v['wheel_speed_targets']
    if not vals or n is None:
        return None
    if len(vals) != n:
        reasons.append(f'wheel_speed_targets must have 0 or {n} values (one per wheel), got '
                       f'{len(vals)}')
        return None
    targets = np.array(vals, dtype=float)
    if max_speed is not None and limits['wheel_inertia'] is not None and (
            limits['max_momentum'] is not None):
        reasons.extend(speed_target_reasons(targets, max_speed, limits['wheel_inertia'],
                                            limits['max_momentum']))
    return targets


def _control_axes(flat: Optional[Tuple[float, ...]], reasons: List[str]) -> Optional[np.ndarray]:
    """Return the unit rows (m, 3) of control_axes (m in 1..3), or None: all of B."""
    if not flat:
        return None
    if len(flat) % 3 or len(flat) > 9:
        reasons.append(f'control_axes must have 3, 6 or 9 values (1 to 3 rows of x, y, z), '
                       f'got {len(flat)}')
        return None
    rows = np.array(flat, dtype=float).reshape(-1, 3)
    norms = np.linalg.norm(rows, axis=1)
    zero = [k + 1 for k in range(rows.shape[0]) if not norms[k] > 0.0]
    if zero:
        reasons.append(f'control_axes rows must have non-zero length, row(s) {zero} (1-based) '
                       f'are zero')
        return None
    unit = rows / norms[:, None]
    rank = _rank(unit, SPAN_TOL)
    if rank < unit.shape[0]:
        reasons.append(f'control_axes rows must be linearly independent, got {unit.shape[0]} '
                       f'rows of rank {rank}')
        return None
    return unit


# ---------------------------------------------------------------------- the lock
def _wheel_values(spec: ParamSpec, cfg: AllocatorConfig) -> np.ndarray:
    """One value per wheel of a per-wheel parameter ('none' of a 0-means-none limit: inf)."""
    raw = cfg.parameters()[spec.name]
    if spec.element_type == 'bool':
        return np.array(raw, dtype=bool) if raw else np.ones(cfg.n, dtype=bool)
    vals = np.broadcast_to(np.array(raw, dtype=float), (cfg.n,)) if spec.is_array else (
        np.full(cfg.n, float(raw)))
    return np.where(vals == 0.0, np.inf, vals) if spec.or_zero else vals


def lock_reasons(reference: AllocatorConfig, base: AllocatorConfig,
                 candidate: AllocatorConfig, failed: Iterable[str] = ()) -> List[str]:
    """
    Tell why the ``lock`` of a configuration refuses a change, by the table's tighten column.

    Under ``tighten_only`` a parameter whose :attr:`~rw_allocator.config.table.ParamSpec.tighten`
    is ``lower`` (``higher``) may not end above (below) its start-up value on any wheel, a
    ``fixed`` one may not change, a ``free`` one may, and ``enabled`` may enable a wheel only
    when it was enabled at start-up and is not among ``failed``. Under ``frozen`` the only
    change is ``enabled`` disabling wheels that are enabled now.

    :param reference: the configuration the node started with (its lock is the one in force)
    :param base: the configuration in force the change is merged into
    :param candidate: the validated configuration of the change
    :param failed: names of the wheels the health monitor failed
    :return: the reasons, each ``'refused by lock <lock>: ...'``; empty when allowed (always
        with lock ``none``)
    """
    lock = reference.lock
    if lock == 'none':
        return []
    before, after = base.parameters(), candidate.parameters()
    changed = [spec for spec in PARAMETERS if before[spec.name] != after[spec.name]]
    reasons = []
    for spec in changed:
        why = _lock_refusal(lock, spec, reference, base, candidate, set(failed))
        if why:
            reasons.append(f'refused by lock {lock}: {why}')
    return reasons


def _lock_refusal(lock: str, spec: ParamSpec, reference: AllocatorConfig,
                  base: AllocatorConfig, candidate: AllocatorConfig, failed: set) -> str:
    """Why one changed parameter is refused by the lock ('' when it is not)."""
    name, new = spec.name, candidate.parameters()[spec.name]
    kind = spec.tighten
    if lock == 'frozen' and kind != 'fewer':
        return f'{name} cannot change (every parameter is fixed but enabled toward fewer wheels)'
    if kind == 'free':
        return ''
    if kind == 'fixed' or spec.read_only or candidate.n != reference.n:
        return f'{name} cannot change (fixed under this lock: only limits tighten)'
    names = candidate.wheel_names
    if kind == 'fewer':
        back = _wheel_values(spec, candidate) & ~_wheel_values(spec, base)
        if lock == 'tighten_only':         # back to the start-up value, unless it failed
            back &= ~_wheel_values(spec, reference) | np.isin(names, sorted(failed))
        if back.any():
            what = 'disabled now' if lock == 'frozen' else 'disabled at start-up or failed'
            return (f'enabled would enable {[names[k] for k in np.nonzero(back)[0]]} '
                    f'({what}): wheels may only be disabled')
        return ''
    now, start = _wheel_values(spec, candidate), _wheel_values(spec, reference)
    worse = np.nonzero(now > start if kind == 'lower' else now < start)[0]
    if not len(worse):
        return ''
    side = 'above' if kind == 'lower' else 'below'
    shown = [_show_limit(x) for x in (np.ravel(new) if spec.is_array else [new])]
    which = f' (wheel(s) {[names[k] for k in worse]})' if len(worse) < candidate.n else ''
    return (f'{name} {", ".join(shown)} {side} its start-up value '
            f'{", ".join(_show_limit(x) for x in np.unique(start[worse]))}{which}')


def _show_limit(x: float) -> str:
    if x == np.inf:
        return '0 (none)'
    return f'{float(x):g}'
