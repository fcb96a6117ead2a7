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
The one parameter table of the allocator: names, types, defaults, units, ranges, choices.

:data:`PARAMETERS` is the single source of truth (the generate_parameter_library idea): the
ROS node turns each :class:`ParamSpec` into an rclpy ``ParameterDescriptor`` (type, range,
read-only, description with unit), the parameter table of docs/parameters.md is
:func:`parameter_table_markdown`, and :func:`rw_allocator.config.config.config_from_parameters`
checks each value with :meth:`ParamSpec.check` before its cross-field rules. No other module
spells a range or a list of choices.

The defaults of the allocation step's parameters are the field defaults of
:class:`~rw_allocator.control.step.StepSettings` (each default exists once); the choices of
``allocation_law`` are :data:`~rw_allocator.allocation.laws.LAWS`.
"""

from __future__ import annotations

import array as _array
from collections import Counter
from dataclasses import dataclass
import math
import re
from types import MappingProxyType
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np

from rw_allocator.allocation.laws import LAWS
from rw_allocator.control.health import HEALTH_MODES, HealthSettings
from rw_allocator.control.step import MOMENTUM_TORQUES, StepSettings, ZERO_BAND_MODES
from rw_allocator.geometry.linalg import LIMIT_MAX, LIMIT_MIN, LIMIT_RATIO_MAX
from rw_allocator.geometry.wheel_array import SYMMETRY_AXES

#: The allocation step's defaults: the table takes its step parameters' defaults from here.
_STEP = StepSettings()

#: The health monitor's defaults (``health.*``), likewise.
_HEALTH = HealthSettings()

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

#: Most wheels a configuration may have: every facet table is built when a configuration is
#: applied (a parameter change blocks the node for about 0.15 s at 32 wheels, 2 s at 64).
#: Every per-wheel list of the table (``wheel_names``, ``enabled``, the limits) is bounded by
#: it, and checked for its length before any of its elements.
MAX_WHEELS = 32

#: Longest wheel name (characters).
MAX_NAME_LENGTH = 64

#: A wheel name is a ROS name token: a letter or ``_``, then letters, digits and ``_``.
NAME_PATTERN = r'[A-Za-z_][A-Za-z0-9_]*'

#: The values of the ``lock`` parameter: who may change the configuration at run time.
LOCKS = ('none', 'tighten_only', 'frozen')

#: How a change of a parameter counts under ``lock`` tighten_only (:attr:`ParamSpec.tighten`):
#: ``fixed`` never changes; ``free`` may change (the law switches); ``lower`` / ``higher``
#: may go lower / higher than its start-up value, never the other way (per wheel; for a limit
#: whose 0 means "none", 0 is the loosest value); ``fewer``: wheels may be disabled, and a
#: wheel enabled again only when it was enabled at start-up and the health monitor did not
#: fail it.
TIGHTEN = ('fixed', 'free', 'lower', 'higher', 'fewer')

#: Highest loop rate [Hz]: the allocation step costs tens of microseconds, the executor's
#: per-message overhead a few hundred, so 1 kHz is what one core can serve with margin.
MAX_CONTROL_RATE_HZ = 1000.0

#: Highest diagnostics rate [Hz]: a status is a few kB of formatted text (100 Hz: ~8 % of a core).
MAX_DIAGNOSTICS_RATE_HZ = 100.0

#: Highest status-topic rate [Hz] (``status_rate_hz``): the loop rate itself.
MAX_STATUS_RATE_HZ = MAX_CONTROL_RATE_HZ

#: Highest null-space feedback gain [1/s]: a time constant below 1 ms, faster than any loop.
MAX_NULL_SPACE_GAIN = 1000.0

#: Lowest rate [Hz] of either timer: a period of at most 100 s.
MIN_RATE_HZ = 0.01

#: Longest timeout or tolerance [s]: beyond a minute, data are not "recent" for attitude control.
MAX_TIMEOUT_S = 60.0

#: Largest wheel-speed band or separation [rad/s] (about 95,000 rpm): above the top speed of
#: any reaction wheel, so a larger value is a unit mistake, not a setting.
MAX_SPEED_BAND_RAD_S = 1.0e4

#: Deepest history of a subscription (messages kept per topic).
MAX_QOS_DEPTH = 1000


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


_NAME = re.compile(NAME_PATTERN)


def _name_reasons(names: Sequence[str]) -> List[str]:
    """Tell why wheel names cannot be used: too long, not ROS name tokens, repeated (linear)."""
    long = [k for k, s in enumerate(names) if len(s) > MAX_NAME_LENGTH]
    bad = [k for k, s in enumerate(names) if s.strip() and k not in long
           and _NAME.fullmatch(s) is None]
    reasons = []
    if long:
        reasons.append(f'wheel_names must be at most {MAX_NAME_LENGTH} characters long, '
                       f'element(s) {long} are longer')
    if bad:
        reasons.append(f'wheel_names must be ROS name tokens (a letter or _, then letters, '
                       f'digits and _), element(s) {bad} are not: '
                       f'{_show([names[k] for k in bad])}')
    dup = sorted(s for s, count in Counter(names).items() if count > 1)
    if dup:
        reasons.append(f'wheel_names must be unique, repeated: {_show(dup)}')
    return reasons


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
    #: 0 is allowed besides ``[min, max]`` (0: no such limit; a positive value below ``min``,
    #: a denormal say, is refused)
    or_zero: bool = False
    #: values per wheel of a per-wheel list (1, or 3 for ``wheel_axes``): the list has at
    #: most :data:`MAX_WHEELS` times this many; None: not a per-wheel list
    per_wheel: Optional[int] = None
    #: which way a change tightens the configuration under ``lock`` (one of :data:`TIGHTEN`)
    tighten: str = 'fixed'

    def __post_init__(self):
        """Check the declaration itself (a wrong table is a programming error)."""
        if self.type not in TYPES:
            raise ValueError(f'parameter {self.name}: type must be one of {TYPES}, '
                             f'got {self.type!r}')
        if self.tighten not in TIGHTEN:
            raise ValueError(f'parameter {self.name}: tighten must be one of {TIGHTEN}, '
                             f'got {self.tighten!r}')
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
            return (('0 or ' if self.or_zero else '') + ('(' if self.exclusive_min else '[')
                    + f'{_fmt(lo)}, {_fmt(hi)}' + (')' if self.exclusive_max else ']'))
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
        if self.or_zero:
            return '0 or in ' + rng[len('0 or '):]
        return f'in {rng}' if rng[:1] in '[(' else rng

    def ros_description(self) -> str:
        """
        Return the description for a ROS ``ParameterDescriptor`` (unit and range included).

        The description is a sentence of its own; the unit and the range follow as two more
        (each once), so nothing reads ``'...)., range >= 3'``.

        :return: e.g. ``'Rate of ... 0 disables. Unit: 1/s. Range: [0, 1000].'``
        """
        text = self.description.rstrip()
        if not text.endswith('.'):
            text += '.'
        if self.unit:
            text += f' Unit: {self.unit}.'
        rng = self.range_text()
        if rng:
            text += f' Range: {rng}' + (' per element.' if self.is_array else '.')
        return text

    def lock_text(self) -> str:
        """
        Say what ``lock`` tighten_only lets a runtime change of this parameter do.

        :return: e.g. ``'Under lock tighten_only: lower only, never above its start-up value
            (per wheel; 0, none, is the loosest).'``; '' for a read-only or fixed parameter
        """
        if self.read_only or self.tighten == 'fixed':
            return ''
        what = {
            'free': 'may change',
            'lower': 'lower only, never above its start-up value'
                     + (' (per wheel; 0, none, is the loosest)' if self.or_zero
                        else ' (per wheel)' if self.per_wheel else ''),
            'higher': 'higher only, never below its start-up value',
            'fewer': 'wheels may be disabled; one enabled again only when it was enabled at '
                     'start-up and the health monitor did not fail it (frozen: disabled only)',
        }[self.tighten]
        return f'Under lock tighten_only: {what}.'

    def ros_range(self) -> Optional[Tuple[float, float]]:
        """
        Return the closed range to declare to rclpy, or None when none should be declared.

        Only a scalar number with both bounds finite gets one (an open-ended "> 0" would make
        rqt_reconfigure draw a [0, 1.8e308] slider); the strict and per-element bounds are
        enforced by :func:`~rw_allocator.config.config.config_from_parameters` whatever is
        declared.

        :return: (from_value, to_value) for ``FloatingPointRange``/``IntegerRange``, or None
        """
        if self.is_array or self.element_type not in ('double', 'integer'):
            return None
        if self.min is None or self.max is None:
            return None
        if not (math.isfinite(self.min) and math.isfinite(self.max)):
            return None
        return self.min, self.max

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
            if self.per_wheel is not None and len(value) > MAX_WHEELS * self.per_wheel:
                return None, [self._too_long(len(value))]    # before any element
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
            if self.name == 'wheel_names' and not bad_type:
                reasons.extend(_name_reasons(out))
            return (None if reasons else tuple(out)), reasons
        norm, ok = self._element(value)
        if not ok:
            return None, [f'{self.name} must be {self._element_kind(singular=True)}, '
                          f'got {_show(value)}']
        if not self._in_range(norm):
            return None, [f'{self.name} must be {self.expectation()}{self._unit_suffix()}, '
                          f'got {_show(value)}']
        return norm, []

    def _too_long(self, count: int) -> str:
        most = MAX_WHEELS * self.per_wheel
        if self.per_wheel == 1:
            return (f'{self.name} must have at most {most} values (one per wheel, at most '
                    f'{MAX_WHEELS} wheels), got {count}')
        return (f'{self.name} must have at most {MAX_WHEELS} wheels ({most} values), got '
                f'{count // self.per_wheel}')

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
            if not _is_number(x):
                return None, False
            try:
                value = float(x)
            except OverflowError:                   # an integer beyond every double
                return None, False
            return (value, True) if math.isfinite(value) else (None, False)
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
        if self.or_zero and x == 0:
            return True
        if self.min is not None and (x < self.min or (self.exclusive_min and x == self.min)):
            return False
        if self.max is not None and (x > self.max or (self.exclusive_max and x == self.max)):
            return False
        return True


#: The parameter table. Geometry and limits may change at run time (the node validates and
#: swaps the whole configuration) unless ``lock`` says otherwise; the QoS settings, the names
#: of things, the state file, the lock and the options of the node's inputs are read-only.
PARAMETERS: Tuple[ParamSpec, ...] = (
    ParamSpec('wheel_names', 'string[]', (), '',
              'Wheel names, one per wheel, unique, each a ROS name token (a letter or _, then '
              f'letters, digits and _) of at most {MAX_NAME_LENGTH} characters; empty list: '
              'rw1 .. rwn.', per_wheel=1),
    ParamSpec('wheel_axes', 'double[]', (), '',
              'Spin axes in the body frame B, 3 values per wheel, row after row '
              '(x1, y1, z1, x2, ...), normalized on input, 3 to 32 wheels; empty list: build '
              'the symmetric array of symmetric.*.', per_wheel=3),
    ParamSpec('symmetric.count', 'integer', 6, '',
              'Number of wheels of the symmetric array (used when wheel_axes is empty).',
              min=3, max=MAX_WHEELS),
    ParamSpec('symmetric.elevation_deg', 'double', MAGIC_ELEVATION_DEG, 'deg',
              'Elevation of every spin axis above the plane normal to the symmetry axis '
              '(used when wheel_axes is empty); 35.26438968 = asin(1/sqrt 3) maximizes the '
              'worst-direction capacity.',
              min=-90.0, max=90.0, exclusive_min=True, exclusive_max=True),
    ParamSpec('symmetric.axis', 'string', 'x', '',
              'Symmetry axis of the symmetric array, body frame (used when wheel_axes is '
              'empty).', choices=SYMMETRY_AXES),
    ParamSpec('max_torque', 'double[]', (0.2,), 'N m',
              'Torque limit of each wheel: one value for all wheels or one per wheel; the '
              f'limits may differ by at most a factor {LIMIT_RATIO_MAX:g} between wheels.',
              min=LIMIT_MIN, max=LIMIT_MAX, per_wheel=1, tighten='lower'),
    ParamSpec('max_momentum', 'double[]', (4.0,), 'N m s',
              'Angular momentum limit of each wheel: one value for all wheels or one per '
              f'wheel; the limits may differ by at most a factor {LIMIT_RATIO_MAX:g} between '
              'wheels.', min=LIMIT_MIN, max=LIMIT_MAX, per_wheel=1, tighten='lower'),
    ParamSpec('wheel_inertia', 'double[]', (0.02,), 'kg m^2',
              'Spin-axis inertia of each wheel (converts wheel speed to momentum): one value '
              'for all wheels or one per wheel; the inertias may differ by at most a factor '
              f'{LIMIT_RATIO_MAX:g} between wheels.', min=LIMIT_MIN, max=LIMIT_MAX, per_wheel=1),
    ParamSpec('min_torque', 'double[]', (0.0,), 'N m',
              'Deadband of each wheel (Basilisk u_min): a motor torque of smaller magnitude '
              'is not delivered, so in torque mode no wheel is commanded inside it (momentum '
              'mode keeps the box bounds only); one value for all wheels or one per wheel, '
              'below max_torque; 0: none.', min=LIMIT_MIN, max=LIMIT_MAX, or_zero=True,
              per_wheel=1),
    ParamSpec('power_limit', 'double[]', (0.0,), 'W',
              'Motor power limit of each wheel (Basilisk P_max): at speed Omega the torque is '
              'bounded by power_limit / |Omega|; one value for all wheels or one per wheel; '
              '0: none.', min=LIMIT_MIN, max=LIMIT_MAX, or_zero=True, per_wheel=1,
              tighten='lower'),
    ParamSpec('max_speed', 'double[]', (0.0,), 'rad/s',
              'Speed limit of each wheel (Basilisk Omega_max): no torque drives a wheel '
              'beyond it within one control period (1 / control_rate_hz); one value for all '
              'wheels or one per wheel; 0: none.', min=LIMIT_MIN, max=MAX_SPEED_BAND_RAD_S,
              or_zero=True, per_wheel=1, tighten='lower'),
    ParamSpec('friction.coulomb', 'double[]', (0.0,), 'N m',
              'Modelled Coulomb friction of each wheel (Basilisk fCoulomb); one value for all '
              'wheels or one per wheel.', min=0.0, max=LIMIT_MAX, per_wheel=1),
    ParamSpec('friction.static', 'double[]', (0.0,), 'N m',
              'Modelled static (breakaway) friction of each wheel (Basilisk fStatic), at '
              'least friction.coulomb where non-zero; 0: no Stribeck peak.', min=0.0,
              max=LIMIT_MAX, per_wheel=1),
    ParamSpec('friction.stribeck_speed', 'double[]', (0.0,), 'rad/s',
              'Stribeck speed of each wheel (Basilisk betaStatic): the static friction decays '
              'over this speed; 0: no Stribeck term.', min=LIMIT_MIN,
              max=MAX_SPEED_BAND_RAD_S, or_zero=True, per_wheel=1),
    ParamSpec('friction.viscous', 'double[]', (0.0,), 'N m s/rad',
              'Modelled viscous friction coefficient of each wheel (Basilisk cViscous).',
              min=0.0, max=LIMIT_MAX, per_wheel=1),
    ParamSpec('friction.feedforward', 'bool', _STEP.friction_feedforward, '',
              'Add the torque that cancels the modelled friction at the measured wheel speeds '
              '(inside the torque bounds); off without fresh wheel speeds.'),
    ParamSpec('wheel_speed_targets', 'double[]', (), 'rad/s',
              'Fixed wheel-speed targets of the null-space feedback (Basilisk '
              'rwDesiredSpeedsInMsg), one per wheel, within max_speed and max_momentum; the '
              'wheel_speed_targets topic overrides them; the part the null space cannot reach '
              "is projected away and reported; empty list: the paper's law distribution.",
              min=-MAX_SPEED_BAND_RAD_S, max=MAX_SPEED_BAND_RAD_S, per_wheel=1),
    ParamSpec('control_axes', 'double[]', (), '',
              'Body axes whose torque components are allocated (Basilisk controlAxes_B): 1 to '
              '3 rows of 3 values in the body frame B, normalized on input, linearly '
              'independent; the other components are free (not allocated, not reported as '
              'unallocated); empty list: the three body axes.'),
    ParamSpec('health.mode', 'string', _HEALTH.mode, '',
              'Wheel fault detection from the tachometer: off; report (diagnostics WARN for a '
              'suspect wheel, ERROR for a failed one, by name); disable (a failed wheel is '
              'disabled, as a change of enabled, and kept in the state file).',
              choices=HEALTH_MODES),
    ParamSpec('health.loss_threshold', 'double', _HEALTH.loss_threshold, '',
              'A wheel whose estimated torque effectiveness falls below 1 - this is suspect '
              '(failed once it stays there for health.persistence).', min=0.0, max=1.0,
              exclusive_min=True, exclusive_max=True),
    ParamSpec('health.persistence', 'double', _HEALTH.persistence, 's',
              'How long a wheel must stay beyond health.loss_threshold to count as failed.',
              min=0.0, max=MAX_TIMEOUT_S, exclusive_min=True),
    ParamSpec('health.filter_time', 'double', _HEALTH.filter_time, 's',
              'Time constant of the filter of the torque residual J dOmega/dt - (u + '
              'friction).', min=0.0, max=MAX_TIMEOUT_S, exclusive_min=True),
    ParamSpec('health.min_excitation', 'double', _HEALTH.min_excitation, '',
              'Fraction of max_torque below which a command says nothing about the wheel '
              '(its effectiveness is not estimated); times max_torque and health.filter_time '
              "it is the tachometer's allowance in the outlier bound (a reading whose speed "
              'change needs more than 2 max_torque is not evidence).', min=0.0, max=1.0,
              exclusive_min=True),
    ParamSpec('enabled', 'bool[]', (), '',
              'Which wheels may be commanded, one per wheel; a disabled (failed) wheel gets no '
              'command and the allocation uses the others; empty list: all enabled.',
              per_wheel=1, tighten='fewer'),
    ParamSpec('allocation_law', 'string', _STEP.law, '',
              'Distribution law: exact minimax (linf), pseudo-inverse (l2) or their blend '
              '(1 - k) linf + k l2 (blend).', choices=LAWS, tighten='free'),
    ParamSpec('blend_k', 'double', _STEP.blend_k, '',
              'Blend factor k of allocation_law blend: 0 is pure linf, 1 is pure l2.',
              min=0.0, max=1.0, tighten='free'),
    ParamSpec('null_space.gain', 'double', _STEP.null_gain, '1/s',
              'Rate at which null-space wheel torques drive the measured wheel momenta to '
              'the desired distribution without torquing the body; 0 disables.', min=0.0,
              max=MAX_NULL_SPACE_GAIN, tighten='lower'),
    ParamSpec('null_space.min_speed_separation', 'double', _STEP.min_speed_separation,
              'rad/s',
              'Smallest speed difference the null-space motion keeps between any two wheels; '
              '0 disables.', min=0.0, max=MAX_SPEED_BAND_RAD_S),
    ParamSpec('null_space.zero_speed_band', 'double', _STEP.zero_speed_band, 'rad/s',
              'Band of wheel speeds around zero that null-space motion keeps the wheels out '
              'of or drives them through (null_space.zero_band_mode); 0 disables.', min=0.0,
              max=MAX_SPEED_BAND_RAD_S),
    ParamSpec('null_space.zero_band_mode', 'string', _STEP.zero_band_mode, '',
              'How null-space motion treats null_space.zero_speed_band: avoid (shift the '
              'momentum targets out of the band) or cross (drive a wheel through it quickly).',
              choices=ZERO_BAND_MODES),
    ParamSpec('momentum_limit_margin', 'double', _STEP.momentum_limit_margin, '',
              'A wheel within this fraction of its momentum limit counts as at the limit: it is '
              'not driven further out, and the torque that would need it is reported '
              'unallocated.', min=0.0, max=0.5, tighten='higher'),
    ParamSpec('momentum_torque', 'string', _STEP.momentum_torque, '',
              'Wheel torques in momentum mode (a commanded total wheel momentum): derivative '
              '(the rate of the L-inf momentum commands, paper Sec. VI) or none (momentum and '
              'speed commands only).', choices=MOMENTUM_TORQUES),
    ParamSpec('tach_timeout', 'double', _STEP.tach_timeout, 's',
              'A wheel whose tachometer has not reported for this long is treated as '
              'unmeasured: its speeds drive neither null-space feedback nor momentum limiting.',
              min=0.0, max=MAX_TIMEOUT_S, exclusive_min=True),
    ParamSpec('speed_plausibility', 'double', 10.0, '',
              'A wheel-speed reading with a wheel faster than this multiple of its top speed '
              '(max_speed, or max_momentum / wheel_inertia where that is lower or max_speed '
              'is 0) is implausible: it is dropped and counted (rejected.implausible) and the '
              'previous reading with it, so commands use the static torque bounds until a '
              'plausible reading comes.', min=1.0, max=1e6),
    ParamSpec('margin_warn', 'double', 0.1, '',
              'Diagnostics warn when the margin 1 - utilization of the command in the torque '
              'envelope at the current wheel state (the bounds of this tick) falls below this '
              "fraction (the law's static envelope where the state envelope is not computed).",
              min=0.0, max=1.0),
    ParamSpec('control_rate_hz', 'double', 50.0, 'Hz',
              'Rate of the allocation and null-space loop in momentum mode; in torque mode, '
              '1 / control_rate_hz is the horizon of the speed and momentum headroom (the '
              'time until the next command).',
              min=MIN_RATE_HZ, max=MAX_CONTROL_RATE_HZ),
    ParamSpec('feedforward_timeout', 'double', 0.5, 's',
              'A torque_feedforward message older than this is not added to the torque '
              'command.', min=0.0, max=MAX_TIMEOUT_S, exclusive_min=True),
    ParamSpec('stamp_tolerance', 'double', 0.1, 's',
              'An input whose header stamp lies further than this in the future, or before the '
              'previous stamp on its topic, is rejected (a zero stamp means "now"); the clock '
              'stepping back by more than this is a clock jump (stamps and wheel speeds reset, '
              'counted as clock_jumps), a smaller step back is jitter and ignored.',
              min=0.0, max=MAX_TIMEOUT_S),
    ParamSpec('diagnostics_rate_hz', 'double', 5.0, 'Hz',
              'Rate of the /diagnostics status: one status per period; a change of level is '
              "published at once when the period's status has not gone out yet, else at the "
              'next tick.', min=MIN_RATE_HZ, max=MAX_DIAGNOSTICS_RATE_HZ),
    ParamSpec('status_rate_hz', 'double', 0.0, 'Hz',
              'Highest rate of the status topics (allocation_status, allocation_fields, '
              'wheel_status, commanded/achieved/unallocated_torque): a step publishes them when '
              'at least one period has passed, on the step times, since the last step that did; '
              '0 publishes them on every step. The answers (wheel_torque_commands, '
              'wheel_commands, wheel_speed_commands) and the diagnostics level follow every '
              'step whatever the rate.', min=0.0, max=MAX_STATUS_RATE_HZ),
    ParamSpec('qos.tach_deadline', 'bool', False, '',
              'Request a QoS deadline of tach_timeout on wheel_speeds and wheel_speeds_array, '
              'so that the middleware reports a silent tachometer (publishers must then offer '
              'a deadline of at most tach_timeout, or they do not match).',
              read_only=True),
    ParamSpec('qos.reliability', 'string', 'reliable', '',
              'Reliability QoS of the command subscriptions (torque_command, '
              'momentum_command, torque_feedforward, wheel_speed_targets); the wheel speeds '
              'follow qos.tach_reliability, wheel_enabled and the outputs are reliable.',
              choices=('reliable', 'best_effort'), read_only=True),
    ParamSpec('qos.depth', 'integer', 10, '',
              'History depth (keep last) of the command, wheel and output topics.', min=1,
              max=MAX_QOS_DEPTH, read_only=True),
    ParamSpec('qos.tach_reliability', 'string', 'best_effort', '',
              'Reliability QoS of the wheel-speed subscriptions (wheel_speeds, '
              'wheel_speeds_array): best_effort matches reliable and best-effort (sensor-data '
              'QoS) tachometers alike; reliable matches reliable publishers only.',
              choices=('reliable', 'best_effort'), read_only=True),
    ParamSpec('wheel_assembly', 'string', 'reaction_wheel_assembly', '',
              'Name of the wheel assembly this allocator drives: the hardware_id of its '
              '/diagnostics status (group statuses by it in diagnostic_aggregator).',
              read_only=True),
    ParamSpec('frame_id', 'string', 'body', '',
              'Frame of the body-torque outputs (commanded_torque, achieved_torque, '
              'unallocated_torque) and of the envelope markers: the body frame B of '
              'wheel_axes.', read_only=True),
    ParamSpec('state_file', 'string', '', '',
              'File that keeps every accepted runtime change (parameters, wheel_enabled) '
              'across a restart or crash: written atomically after each change, re-applied at '
              'startup; a torn or invalid file refuses startup. The file names the node that '
              'keeps it (another node refuses it), is written with mode 0600 and never through '
              'a symbolic link, and is locked (state_file.lock, holder pid and node name '
              'inside) while the node is configured: a second node on it refuses to configure. '
              'Empty: off.', read_only=True),
    ParamSpec('lock', 'string', 'none', '',
              'Who may change the configuration at run time (parameter services, '
              'wheel_enabled, the health monitor): none (any change that validates); '
              'tighten_only (a change may lower a limit, disable a wheel, lower the gain or '
              'switch the law, but never raise a limit above its start-up value or enable a '
              'wheel the health monitor failed; the other parameters are fixed); frozen (no '
              'change but disabling wheels). The state file may only tighten the start-up '
              'parameters under a lock.', choices=LOCKS, read_only=True),
    ParamSpec('wheel_enabled_topic', 'bool', True, '',
              'Subscribe to wheel_enabled (another node may then disable or enable wheels); '
              'false: the topic is not created.', read_only=True),
    ParamSpec('reset_counters_service', 'bool', True, '',
              'Offer ~/reset_counters (another node may then zero the diagnostics counters); '
              'false: the service is not created.', read_only=True),
)

#: The table by name.
PARAMETERS_BY_NAME: Mapping[str, ParamSpec] = MappingProxyType({p.name: p for p in PARAMETERS})


def defaults() -> Dict[str, Any]:
    """
    Return the default value of every parameter.

    :return: {name: default}, array defaults as tuples
    """
    return {p.name: p.default for p in PARAMETERS}


# ---------------------------------------------------------------------- documentation
def _default_text(spec: ParamSpec) -> str:
    d = spec.default
    if spec.is_array:
        inner = ', '.join(_literal(x) for x in d)
        text = f'[{inner}]'
        if not d:
            text += {'wheel_names': ' (rw1 .. rwn)', 'wheel_axes': ' (use symmetric.*)',
                     'enabled': ' (all)', 'wheel_speed_targets': " (the paper's law)",
                     'control_axes': ' (x, y, z of B)'}.get(spec.name, '')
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
    Render the parameter table as Markdown, for docs/parameters.md.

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
            'yes' if p.read_only else 'no',
            ' '.join(x for x in (p.description, p.lock_text()) if x))) + ' |')
    return '\n'.join(lines) + '\n'
