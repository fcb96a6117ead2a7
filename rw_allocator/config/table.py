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
The one parameter table of the allocator and the validation of a whole configuration.

:data:`PARAMETERS` is the single source of truth (the generate_parameter_library idea): the
ROS node turns each :class:`ParamSpec` into an rclpy ``ParameterDescriptor`` (type, range,
read-only, description with unit), the README's parameter table is
:func:`parameter_table_markdown`, and :func:`config_from_parameters` checks a candidate set of
values against the table and across fields (array lengths against the wheel count, axes that
span 3-D, positive limits), gathering every reason into one ``ValueError``.

The result is a frozen :class:`AllocatorConfig` snapshot; a consumer swaps the whole snapshot
when a configuration is applied, never single fields.

Rank of the enabled wheels: the configured wheels (all of them, enabled or not) must span 3-D,
otherwise the configuration is rejected. The *enabled* subset may be rank-deficient (wheels
disabled after failures): that is a state to report, not a configuration error, so it is
accepted and described by :attr:`AllocatorConfig.lost_axes` and
:attr:`AllocatorConfig.warnings`; the allocator then reaches only the spanned subspace and
reports the rest as unallocated. With no wheel enabled at all (rank 0) the configuration is
accepted too, every command is unallocated, and :meth:`AllocatorConfig.active_array` is None.
"""

from __future__ import annotations

import array as _array
from dataclasses import dataclass, field
import functools
import hashlib
import json
import math
from types import MappingProxyType
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from rw_allocator.allocation.laws import LAWS
from rw_allocator.control.step import AllocationStep, StepSettings
from rw_allocator.geometry.linalg import lost_axes as _lost_axes, rank as _rank
from rw_allocator.geometry.wheel_array import SYMMETRY_AXES, WheelArray

#: Parameter types, named as in ROS 2 (``rcl_interfaces/msg/ParameterType`` without prefix).
TYPES = ('bool', 'integer', 'double', 'string', 'bool[]', 'integer[]', 'double[]', 'string[]')

_ROS_TYPE_NAMES = {
    'bool': 'PARAMETER_BOOL', 'integer': 'PARAMETER_INTEGER', 'double': 'PARAMETER_DOUBLE',
    'string': 'PARAMETER_STRING', 'bool[]': 'PARAMETER_BOOL_ARRAY',
    'integer[]': 'PARAMETER_INTEGER_ARRAY', 'double[]': 'PARAMETER_DOUBLE_ARRAY',
    'string[]': 'PARAMETER_STRING_ARRAY',
}

#: Elevation of the spin axes that maximizes the worst-direction capacity of the paper's
#: symmetric 3-, 4- and 6-wheel arrays: asin(1 / sqrt(3)) [deg] (paper Eq. 27).
MAGIC_ELEVATION_DEG = 35.26438968


def _fmt(x: Any) -> str:
    """Format a number for messages and tables: integral values without a decimal point."""
    if isinstance(x, float) and x.is_integer() and abs(x) < 1e15:
        return str(int(x))
    return repr(x) if isinstance(x, float) else str(x)


def _show(value: Any) -> str:
    """Format a received value for an error message (short, Python literal syntax)."""
    if isinstance(value, (_array.array, np.ndarray)):
        value = list(value.tolist())
    text = repr(value)
    return text if len(text) <= 80 else text[:76] + ' ...'


def _is_sequence(value: Any) -> bool:
    """Tell whether a value is a list-like parameter value (not a string or a mapping)."""
    if isinstance(value, np.ndarray):
        return value.ndim == 1
    return isinstance(value, (list, tuple, _array.array))


def _is_bool(x: Any) -> bool:
    return isinstance(x, (bool, np.bool_))


def _is_int(x: Any) -> bool:
    return isinstance(x, (int, np.integer)) and not _is_bool(x)


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not _is_bool(x)


@dataclass(frozen=True)
class ParamSpec:
    """
    One declared parameter: name, type, default, unit, description, range, read-only.

    ``min``/``max`` bound a number, or every element of a number array; ``exclusive_min`` and
    ``exclusive_max`` make a bound strict (``> 0`` rather than ``>= 0``). An rclpy
    ``FloatingPointRange``/``IntegerRange`` is always closed and applies to scalars only, so
    the node gives rclpy the closed range and :func:`config_from_parameters` enforces the
    strict bounds and the per-element ones.
    """

    name: str                                   #: dotted ROS name, e.g. ``null_space.gain``
    #: one of :data:`TYPES`
    type: str  # noqa: A003
    default: Any                                #: default value (a tuple for array types)
    unit: str                                   #: physical unit, '' when dimensionless
    description: str                            #: one or two sentences, without the unit
    #: lower bound (numbers), None: unbounded
    min: Optional[float] = None  # noqa: A003
    #: upper bound (numbers), None: unbounded
    max: Optional[float] = None  # noqa: A003
    choices: Optional[Tuple[str, ...]] = None   #: allowed values (strings)
    read_only: bool = False                     #: fixed after the node has started
    exclusive_min: bool = False                 #: the lower bound itself is not allowed
    exclusive_max: bool = False                 #: the upper bound itself is not allowed

    def __post_init__(self):
        """Check the declaration itself (a wrong table is a programming error)."""
        if self.type not in TYPES:
            raise ValueError(f'parameter {self.name}: type must be one of {TYPES}, '
                             f'got {self.type!r}')
        _, reasons = self.check(self.default)
        if reasons:
            raise ValueError(f'parameter {self.name}: invalid default: {"; ".join(reasons)}')

    # ------------------------------------------------------------------ descriptions
    @property
    def is_array(self) -> bool:
        """Tell whether this is one of the ``[]`` (array) types."""
        return self.type.endswith('[]')

    @property
    def element_type(self) -> str:
        """Scalar type of the value or of each array element."""
        return self.type[:-2] if self.is_array else self.type

    @property
    def ros_type(self) -> str:
        """Name of the ``rcl_interfaces/msg/ParameterType`` constant, e.g. ``PARAMETER_DOUBLE``."""
        return _ROS_TYPE_NAMES[self.type]

    def range_text(self) -> str:
        """
        Describe the allowed values in interval notation.

        :return: e.g. ``'[0, 1]'``, ``'> 0'``, ``'(-90, 90)'``, ``"'x' | 'y' | 'z'"``, or ``''``
        """
        if self.choices is not None:
            return ' | '.join(repr(c) for c in self.choices)
        lo, hi = self.min, self.max
        if lo is not None and hi is not None:
            return (('(' if self.exclusive_min else '[') + f'{_fmt(lo)}, {_fmt(hi)}'
                    + (')' if self.exclusive_max else ']'))
        if lo is not None:
            return ('> ' if self.exclusive_min else '>= ') + _fmt(lo)
        if hi is not None:
            return ('< ' if self.exclusive_max else '<= ') + _fmt(hi)
        return ''

    def expectation(self) -> str:
        """
        Describe the allowed values for an error message.

        :return: e.g. ``'in [0, 1]'``, ``'> 0'``, ``"one of 'linf', 'l2', 'blend'"``
        """
        if self.choices is not None:
            return 'one of ' + ', '.join(repr(c) for c in self.choices)
        rng = self.range_text()
        return f'in {rng}' if rng[:1] in '[(' else rng

    def ros_description(self) -> str:
        """
        Return the description for a ROS ``ParameterDescriptor`` (unit and range included).

        :return: e.g. ``'Gain ... [1/s], range >= 0'``
        """
        text = self.description
        if self.unit:
            text += f' [{self.unit}]'
        rng = self.range_text()
        if rng:
            text += f', range {rng}' + (' per element' if self.is_array else '')
        return text

    # ------------------------------------------------------------------ validation
    def check(self, value: Any) -> Tuple[Any, List[str]]:
        """
        Check one value against this parameter's type and range, and normalize it.

        Integers are accepted where doubles are meant (YAML ``[1, 0, 0]``, ``50``); booleans
        are never accepted as numbers; NaN and Inf are rejected everywhere. Arrays come back
        as tuples of Python scalars.

        :param value: the candidate value (list, tuple, ``array.array`` or 1-D numpy array
            for the array types)
        :return: (normalized value, reasons it is wrong); the value is None when a reason is
        """
        if self.is_array:
            if not _is_sequence(value):
                return None, [f'{self.name} must be a list ({self.type}), got {_show(value)}']
            items = list(value.tolist()) if isinstance(value, np.ndarray) else list(value)
            out, bad_type, bad_range = [], [], []
            for k, item in enumerate(items):
                norm, ok = self._element(item)
                if not ok:
                    bad_type.append(k)
                elif not self._in_range(norm):
                    bad_range.append(k)
                out.append(norm)
            reasons = []
            what = self._element_kind()
            if bad_type:
                reasons.append(f'{self.name} must contain only {what}, element(s) '
                               f'{bad_type} of {_show(value)} are not')
            if bad_range:
                reasons.append(f'{self.name} elements must be {self.expectation()}'
                               f'{self._unit_suffix()}, element(s) {bad_range} have '
                               f'{[items[k] for k in bad_range]}')
            return (None if reasons else tuple(out)), reasons
        norm, ok = self._element(value)
        if not ok:
            return None, [f'{self.name} must be {self._element_kind(singular=True)}, '
                          f'got {_show(value)}']
        if not self._in_range(norm):
            return None, [f'{self.name} must be {self.expectation()}{self._unit_suffix()}, '
                          f'got {_show(value)}']
        return norm, []

    def _unit_suffix(self) -> str:
        return f' [{self.unit}]' if self.unit else ''

    def _element_kind(self, singular: bool = False) -> str:
        kind = self.element_type
        if kind == 'double':
            return 'a finite number' if singular else 'finite numbers'
        if kind == 'integer':
            return 'an integer' if singular else 'integers'
        if kind == 'bool':
            return 'true or false' if singular else 'true/false values'
        return 'a string' if singular else 'strings'

    def _element(self, x: Any) -> Tuple[Any, bool]:
        """Normalize one scalar of this parameter's element type: (value, type ok)."""
        kind = self.element_type
        if kind == 'double':
            if not _is_number(x) or not math.isfinite(float(x)):
                return None, False
            return float(x), True
        if kind == 'integer':
            return (int(x), True) if _is_int(x) else (None, False)
        if kind == 'bool':
            return (bool(x), True) if _is_bool(x) else (None, False)
        return (str(x), True) if isinstance(x, str) else (None, False)

    def _in_range(self, x: Any) -> bool:
        if self.choices is not None:
            return x in self.choices
        if self.element_type not in ('double', 'integer'):
            return True
        if self.min is not None and (x < self.min or (self.exclusive_min and x == self.min)):
            return False
        if self.max is not None and (x > self.max or (self.exclusive_max and x == self.max)):
            return False
        return True


#: The parameter table. Geometry and limits may change at run time (the node validates and
#: swaps the whole configuration); only the QoS settings are read-only.
PARAMETERS: Tuple[ParamSpec, ...] = (
    ParamSpec('wheel_names', 'string[]', (), '',
              'Wheel names, one per wheel, unique and non-empty; empty list: rw1 .. rwn.'),
    ParamSpec('wheel_axes', 'double[]', (), '',
              'Spin axes in the body frame B, 3 values per wheel, row after row '
              '(x1, y1, z1, x2, ...), normalized on input; empty list: build the symmetric '
              'array of symmetric.*.'),
    ParamSpec('symmetric.count', 'integer', 6, '',
              'Number of wheels of the symmetric array (used when wheel_axes is empty).',
              min=3),
    ParamSpec('symmetric.elevation_deg', 'double', MAGIC_ELEVATION_DEG, 'deg',
              'Elevation of every spin axis above the plane normal to the symmetry axis '
              '(used when wheel_axes is empty); 35.26438968 = asin(1/sqrt 3) maximizes the '
              'worst-direction capacity.',
              min=-90.0, max=90.0, exclusive_min=True, exclusive_max=True),
    ParamSpec('symmetric.axis', 'string', 'x', '',
              'Symmetry axis of the symmetric array, body frame (used when wheel_axes is '
              'empty).', choices=SYMMETRY_AXES),
    ParamSpec('max_torque', 'double[]', (0.2,), 'N m',
              'Torque limit of each wheel: one value for all wheels or one per wheel.',
              min=0.0, exclusive_min=True),
    ParamSpec('max_momentum', 'double[]', (4.0,), 'N m s',
              'Angular momentum limit of each wheel: one value for all wheels or one per '
              'wheel.', min=0.0, exclusive_min=True),
    ParamSpec('wheel_inertia', 'double[]', (0.02,), 'kg m^2',
              'Spin-axis inertia of each wheel (converts wheel speed to momentum): one value '
              'for all wheels or one per wheel.', min=0.0, exclusive_min=True),
    ParamSpec('enabled', 'bool[]', (), '',
              'Which wheels may be commanded, one per wheel; a disabled (failed) wheel gets no '
              'command and the allocation uses the others; empty list: all enabled.'),
    ParamSpec('allocation_law', 'string', 'linf', '',
              'Distribution law: exact minimax (linf), pseudo-inverse (l2) or their blend '
              '(1 - k) linf + k l2 (blend).', choices=LAWS),
    ParamSpec('blend_k', 'double', 0.0, '',
              'Blend factor k of allocation_law blend: 0 is pure linf, 1 is pure l2.',
              min=0.0, max=1.0),
    ParamSpec('null_space.gain', 'double', 0.5, '1/s',
              'Rate at which null-space wheel torques drive the measured wheel momenta to '
              'the desired distribution without torquing the body; 0 disables.', min=0.0),
    ParamSpec('null_space.min_speed_separation', 'double', 0.0, 'rad/s',
              'Smallest speed difference the null-space motion keeps between any two wheels; '
              '0 disables.', min=0.0),
    ParamSpec('null_space.zero_speed_band', 'double', 0.0, 'rad/s',
              'Band of wheel speeds around zero that null-space motion keeps the wheels out '
              'of or drives them through (null_space.zero_band_mode); 0 disables.', min=0.0),
    ParamSpec('null_space.zero_band_mode', 'string', 'avoid', '',
              'How null-space motion treats null_space.zero_speed_band: avoid (shift the '
              'momentum targets out of the band) or cross (drive a wheel through it quickly).',
              choices=('avoid', 'cross')),
    ParamSpec('momentum_limit_margin', 'double', 0.001, '',
              'A wheel within this fraction of its momentum limit counts as at the limit: it is '
              'not driven further out, and the torque that would need it is reported '
              'unallocated.', min=0.0, max=0.5),
    ParamSpec('momentum_torque', 'string', 'derivative', '',
              'Wheel torques in momentum mode (a commanded total wheel momentum): derivative '
              '(the rate of the L-inf momentum commands, paper Sec. VI) or none (momentum and '
              'speed commands only).', choices=('derivative', 'none')),
    ParamSpec('tach_timeout', 'double', 0.5, 's',
              'A wheel whose tachometer has not reported for this long is treated as '
              'unmeasured (null-space feedback off for it).', min=0.0, exclusive_min=True),
    ParamSpec('margin_warn', 'double', 0.1, '',
              'Diagnostics warn when the envelope margin 1 - utilization of the command falls '
              'below this fraction.', min=0.0, max=1.0),
    ParamSpec('control_rate_hz', 'double', 50.0, 'Hz',
              'Rate of the allocation and null-space loop.', min=0.0, exclusive_min=True),
    ParamSpec('feedforward_timeout', 'double', 0.5, 's',
              'A torque_feedforward message older than this is no longer added to the torque '
              'command.', min=0.0, exclusive_min=True),
    ParamSpec('stamp_tolerance', 'double', 0.1, 's',
              'An input whose header stamp lies further than this in the future, or before the '
              'previous stamp on its topic, is rejected (a zero stamp means "now").',
              min=0.0),
    ParamSpec('diagnostics_rate_hz', 'double', 5.0, 'Hz',
              'Rate of the /diagnostics status (a change of level is published at once).',
              min=0.0, exclusive_min=True),
    ParamSpec('qos.tach_deadline', 'bool', False, '',
              'Request a QoS deadline of tach_timeout on wheel_speeds and wheel_speeds_array, '
              'so that the middleware reports a silent tachometer (publishers must then offer '
              'a deadline no longer than tach_timeout, or they do not match).',
              read_only=True),
    ParamSpec('qos.reliability', 'string', 'reliable', '',
              'Reliability QoS of the command and wheel topics.',
              choices=('reliable', 'best_effort'), read_only=True),
    ParamSpec('qos.depth', 'integer', 10, '',
              'History depth (keep last) of the command and wheel topics.', min=1,
              read_only=True),
)

#: The table by name.
PARAMETERS_BY_NAME: Mapping[str, ParamSpec] = MappingProxyType({p.name: p for p in PARAMETERS})


def defaults() -> Dict[str, Any]:
    """
    Return the default value of every parameter.

    :return: {name: default}, array defaults as tuples
    """
    return {p.name: p.default for p in PARAMETERS}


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
    return the same cached :class:`WheelArray` objects on every call, so their envelopes and
    allocators are built once per snapshot.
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
    margin_warn: float                  #: envelope margin below which diagnostics warn
    control_rate_hz: float              #: [Hz]
    qos_reliability: str                #: 'reliable' or 'best_effort'
    qos_depth: int                      #: history depth, >= 1
    #: (3 - rank, 3) unit vectors the enabled wheels cannot act along (empty when rank 3)
    lost_axes: np.ndarray
    #: human-readable notes about an accepted but degraded configuration
    warnings: Tuple[str, ...] = ()
    #: every parameter value of the table after defaults and normalization
    values: Mapping[str, Any] = field(default_factory=dict)
    _array: Optional[WheelArray] = field(default=None, repr=False)
    _active: Optional[WheelArray] = field(default=None, repr=False)
    _step: Optional[AllocationStep] = field(default=None, repr=False)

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
        object.__setattr__(self, 'values', MappingProxyType(dict(self.values)))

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
        Return the constants of the allocation step, taken from this configuration.

        :return: :class:`rw_allocator.control.step.StepSettings`
        """
        return StepSettings(
            law=self.law, blend_k=self.blend_k, null_gain=self.null_space_gain,
            min_speed_separation=self.null_space_min_speed_separation,
            zero_speed_band=self.null_space_zero_speed_band,
            zero_band_mode=self.null_space_zero_band_mode, tach_timeout=self.tach_timeout,
            momentum_limit_margin=self.values['momentum_limit_margin'],
            momentum_torque=self.momentum_torque)

    def allocation_step(self) -> AllocationStep:
        """
        Return the allocation step of this configuration (built on first use, then cached).

        :return: :class:`rw_allocator.control.step.AllocationStep` over every configured wheel,
            with the enabled flags and inertias of this configuration
        """
        if self._step is None:
            object.__setattr__(self, '_step', AllocationStep(
                self._array, self.inertia, self.enabled, self.step_settings()))
        return self._step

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

        It covers the names, axes, limits, inertias and enabled flags (not the law or the
        loop settings), with numbers rounded to 12 significant digits, so equal
        configurations give equal ids on every platform.
        """
        def nums(a):
            return [f'{float(x):.12g}' for x in np.ravel(a)]
        doc = {'names': list(self.wheel_names), 'axes': nums(self.axes),
               'h_max': nums(self.h_max), 'tau_max': nums(self.tau_max),
               'inertia': nums(self.inertia), 'enabled': [bool(x) for x in self.enabled]}
        text = json.dumps(doc, sort_keys=True, separators=(',', ':'))
        return hashlib.sha256(text.encode('utf-8')).hexdigest()[:12]

    def _key(self) -> tuple:
        return tuple(sorted((k, _hashable(v)) for k, v in self.values.items()))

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

    Cross-field rules: ``wheel_axes`` (when non-empty) has 3 values per wheel, at least 3
    wheels, no zero-length row, and the wheels span 3-D; otherwise ``symmetric.*`` builds the
    axes. ``wheel_names`` is empty or has n unique non-empty names; ``max_torque``,
    ``max_momentum`` and ``wheel_inertia`` have 1 or n values; ``enabled`` is empty or has n
    values. A rank-deficient *enabled* subset (even an empty one) is accepted and reported in
    ``lost_axes`` and ``warnings`` (see the module docstring).

    :param values: {parameter name: value}; names not in :data:`PARAMETERS` are an error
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
    if axes is not None:
        rank = _rank(axes)
        if rank < 3:
            src = 'wheel_axes' if v['wheel_axes'] else 'the symmetric.* axes'
            reasons.append(f'{src} must span 3-D (rank 3), got rank {rank}: the wheels cannot '
                           f'act about every body axis')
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
            tach_timeout=v['tach_timeout'], margin_warn=v['margin_warn'],
            control_rate_hz=v['control_rate_hz'], qos_reliability=v['qos.reliability'],
            qos_depth=v['qos.depth'], lost_axes=_readonly(lost), warnings=warnings,
            values=v)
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
        axes = np.array(flat, dtype=float).reshape(-1, 3)
        zero = [k + 1 for k in range(axes.shape[0]) if not np.linalg.norm(axes[k]) > 1e-12]
        if zero:
            reasons.append(f'wheel_axes rows must have non-zero length, row(s) {zero} '
                           f'(1-based) are zero')
            return None, axes.shape[0]
        return axes / np.linalg.norm(axes, axis=1)[:, None], axes.shape[0]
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
    dup = sorted({s for s in names if names.count(s) > 1})
    if dup:
        bad.append(f'wheel_names must be unique, repeated: {dup}')
    reasons.extend(bad)
    return tuple(names)


def _per_wheel(v: Dict[str, Any], name: str, n: Optional[int],
               reasons: List[str]) -> Optional[np.ndarray]:
    """Broadcast a 1-or-n limit list to (n,); ranges were checked by the table."""
    vals = v[name]
    if vals is None:
        return None
    if n is None:
        if len(vals) == 0:
            reasons.append(f'{name} must have 1 or n values (one per wheel), got 0')
        return None
    if len(vals) not in (1, n):
        reasons.append(f'{name} must have 1 or {n} values (one per wheel), got {len(vals)}')
        return None
    return np.array(vals * n if len(vals) == 1 else vals, dtype=float)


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


# ---------------------------------------------------------------------- documentation
def _default_text(spec: ParamSpec) -> str:
    d = spec.default
    if spec.is_array:
        inner = ', '.join(_literal(x) for x in d)
        text = f'[{inner}]'
        if not d:
            text += {'wheel_names': ' (rw1 .. rwn)', 'wheel_axes': ' (use symmetric.*)',
                     'enabled': ' (all)'}.get(spec.name, '')
        return text
    return _literal(d)


def _literal(x: Any) -> str:
    if isinstance(x, bool):
        return 'true' if x else 'false'
    if isinstance(x, str):
        return f"'{x}'"
    return repr(x) if isinstance(x, float) else str(x)


def parameter_table_markdown(params: Sequence[ParamSpec] = PARAMETERS) -> str:
    """
    Render the parameter table as Markdown, for the README.

    :param params: the table (default :data:`PARAMETERS`)
    :return: a Markdown table: name, type, unit, default, range, read-only, description
    """
    def cell(text: str) -> str:
        return text.replace('|', '\\|')

    lines = ['| name | type | unit | default | range | read-only | description |',
             '| --- | --- | --- | --- | --- | --- | --- |']
    for p in params:
        rng = p.range_text()
        if rng and p.is_array:
            rng += ' each'
        lines.append('| ' + ' | '.join(cell(c) for c in (
            f'`{p.name}`', f'`{p.type}`', p.unit, f'`{_default_text(p)}`', rng,
            'yes' if p.read_only else 'no', p.description)) + ' |')
    return '\n'.join(lines) + '\n'
