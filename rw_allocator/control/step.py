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
One allocation step: what a control loop calls every tick (paper Secs. V and VI, Fig. 6).

``AllocationStep(array, inertia, enabled, settings)`` builds every product once per wheel
configuration; :meth:`AllocationStep.step` is a pure function of (state, inputs) that returns
the wheel commands, the new state and a :class:`StepReport`. :meth:`AllocationStep.command`
is the same tick split in two for a caller that answers first: the wheel commands and the
new state at once, the report from a ``finish()`` it calls after publishing them.

Sign convention (Basilisk, 42): ``torque_B`` is the torque the wheels must exert on the
spacecraft body, as an attitude controller outputs it; the wheel motor torques ``u`` [N m]
satisfy ``W u = -torque_B``. ``momentum_B`` is the wheels' own total momentum,
``H_B = W h`` [N m s].

Torque law (Fig. 6): the L-inf distribution of ``-torque_B`` over the torque envelope is the
feed-forward (Eq. 47); a tachometer feedback term drives the measured wheel momenta toward the
L-inf distribution of their own total momentum (Eq. 15), shifted in the null space to keep the
wheel speeds apart and out of the zero-speed band (Sec. V), or toward given wheel-speed targets
(projected onto what the null space reaches). The feedback lies in null(W) of the available
wheels only, so it never changes the body torque, and it is scaled back so that no wheel
exceeds its bounds on top of the feed-forward.

Real wheels: every fresh speed reading gives per-wheel bounds ``lo <= u <= hi``
(:func:`rw_allocator.control.wheel_limits.torque_bounds`: max_torque, power limit, speed limit
and momentum headroom over ``dt``; stale speeds give the static ``+-max_torque``). While the
bounds are ``+-max_torque`` on every usable wheel (and no control axes, deadband or friction
compensation are configured) the tick is the paper's, bit for bit. Otherwise the modelled
friction is compensated first (within the bounds), the command is distributed by the exact
bounded allocation (:class:`rw_allocator.allocation.bounded.BoundedAllocator`: the largest
scale along c within the bounds (along its projection ``P c`` onto the span of the usable
wheels when they span fewer than three axes), then the minimax among those; the L2 and blend
laws keep their own distribution when it fits), the feedback is scaled into the bounds, and a
wheel that would end in the deadband ``0 < |u| < min_torque`` is held at zero and the tick
distributed again.
A wheel at its momentum limit is closed on its outward side only: it can still slow down.
With control axes only the torque components along them are allocated (Basilisk's
``controlAxes_B``); the others are free.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable, Dict, List, NamedTuple, Optional, Sequence, Tuple, Union

import numpy as np

from rw_allocator.allocation.bounded import BoundedAllocation, BoundedAllocator, Box
from rw_allocator.allocation.laws import (
    allocator, HUGE, SATURATION_TOL, UTILIZATION_MAX)
from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.nullspace import box_fit_scale, box_headroom_scale, NullSpace
from rw_allocator.control.report import (
    ReadingFigures, ReportBuilder, SAT_DISABLED, SAT_MOMENTUM, SAT_NONE, SAT_TORQUE,
    SATURATION_NAMES, StepReport)
from rw_allocator.control.wheel_limits import (
    BOUND_NONE, BOUND_TORQUE, static_speeds, torque_bounds, TorqueBounds, WheelLimits)
from rw_allocator.geometry.linalg import LIMIT_MAX, limit_range, per_wheel
from rw_allocator.geometry.wheel_array import WheelArray

__all__ = [
    'AllocationStep', 'HUGE', 'SAT_DISABLED', 'SAT_MOMENTUM', 'SAT_NONE', 'SAT_TORQUE',
    'SATURATION_NAMES', 'StepInputError', 'StepInputs', 'StepReport', 'StepSettings',
    'StepState',
]


#: What ``StepSettings.zero_band_mode`` may be: shift the targets out of the band, or drive a
#: wheel through it (the parameter table takes its choices from here).
ZERO_BAND_MODES = ('avoid', 'cross')

#: What ``StepSettings.momentum_torque`` may be: the rate of the momentum commands, or none.
MOMENTUM_TORQUES = ('derivative', 'none')


class StepInputError(ValueError):
    """An input of the step has the wrong shape or a non-finite value."""


@dataclass(frozen=True)
class StepSettings:
    """
    Constants of the allocation step, one per parameter of the node.

    The parameter table (``rw_allocator.config.table``) is the one place with their ranges
    and units; the choices are the step's own vocabulary (``LAWS``, :data:`ZERO_BAND_MODES`,
    :data:`MOMENTUM_TORQUES`, which the table uses), and :class:`AllocationStep` refuses a
    value outside them, as the laws refuse a blend factor outside [0, 1].
    """

    law: str = 'linf'                      #: 'linf', 'l2' or 'blend' (feed-forward law)
    blend_k: float = 0.0                   #: blend factor for law='blend', 0..1
    null_gain: float = 0.5                 #: null-space feedback gain [1/s]
    min_speed_separation: float = 0.0      #: keep any two wheel speeds this far apart [rad/s]
    zero_speed_band: float = 0.0           #: keep |speed| above this [rad/s]
    zero_band_mode: str = 'avoid'          #: 'avoid' (shift targets) or 'cross' (drive through)
    #: a wheel within this fraction of h_max counts as at its momentum limit
    momentum_limit_margin: float = 1e-3
    tach_timeout: float = 0.5              #: tachometer data older than this is stale [s]
    momentum_torque: str = 'derivative'    #: momentum mode torque: 'derivative' or 'none'
    #: add ``-friction(Omega)`` of the modelled friction from the measured speeds (within the
    #: bounds) to the motor torques
    friction_feedforward: bool = False


@dataclass(frozen=True, init=False)
class StepInputs:
    """Inputs of one tick; every field is optional."""

    torque_B: Optional[np.ndarray] = None       #: torque on the body [N m], (3,)
    momentum_B: Optional[np.ndarray] = None     #: commanded total wheel momentum [N m s], (3,)
    wheel_speeds: Optional[np.ndarray] = None   #: measured wheel speeds [rad/s], (n,)
    tach_age: float = math.inf                  #: age of wheel_speeds [s]
    #: step [s]: in torque mode the horizon of the speed and momentum headroom of the bounds
    dt: float = 0.02
    #: null-space speed targets [rad/s], (n,); None: the step's fixed targets or the law's
    wheel_speed_targets: Optional[np.ndarray] = None
    #: the motor torques commanded since ``wheel_speeds`` were taken, integrated over their
    #: age [N m s], (n,), or a function that returns it (or None), called only when the
    #: reading's own bounds may not hold: a caller whose torques stayed within
    #: ``+-max_torque`` over ``tach_age`` (the step's own) passes one, so that a reading far
    #: from every limit costs one comparison; None: none. The torque bounds are those of the
    #: speeds predicted from it, ``wheel_speeds + impulse / J`` (friction and body motion
    #: aside)
    impulse: Optional[Union[np.ndarray, Callable[[], Optional[np.ndarray]]]] = None

    def __init__(self, torque_B: Optional[np.ndarray] = None,
                 momentum_B: Optional[np.ndarray] = None,
                 wheel_speeds: Optional[np.ndarray] = None, tach_age: float = math.inf,
                 dt: float = 0.02, wheel_speed_targets: Optional[np.ndarray] = None,
                 impulse: Optional[Union[np.ndarray, Callable[[], Optional[np.ndarray]]]]
                 = None):
        """Keep the inputs (one dict update: a third of a frozen dataclass's own __init__)."""
        self.__dict__.update(torque_B=torque_B, momentum_B=momentum_B,
                             wheel_speeds=wheel_speeds, tach_age=tach_age, dt=dt,
                             wheel_speed_targets=wheel_speed_targets, impulse=impulse)


def tach_fresh(age: float, tach_timeout: float) -> bool:
    """
    Tell whether wheel speeds of this age are used (the one rule of ``tach_timeout``).

    :param age: age of the reading [s] (inf: none)
    :param tach_timeout: the setting [s]
    :return: True when ``age <= tach_timeout``
    """
    return age <= tach_timeout


@dataclass(frozen=True)
class StepState:
    """What the step carries from one tick to the next."""

    momentum_command: Optional[np.ndarray] = None   #: last wheel momentum command [N m s]
    #: Basilisk's per-wheel Stribeck-branch flags of the friction feed-forward, (n,) bool
    stribeck: Optional[np.ndarray] = None
    #: the wheel speeds of the previous friction feed-forward [rad/s] (Basilisk's omegaBefore)
    speeds_before: Optional[np.ndarray] = None


#: The state a torque-mode tick leaves (nothing to carry).
_NO_STATE = StepState()


class _Subset:
    """Configure-time products for one set of usable wheels: feed-forward and null space."""

    def __init__(self, array: WheelArray, usable: np.ndarray, inertia: np.ndarray,
                 settings: StepSettings, control_axes: Optional[np.ndarray] = None):
        self.usable = usable
        self.idx = np.nonzero(usable)[0]
        #: every configured wheel is usable: the law's values are the wheel torques as they are
        self.full = self.idx.size == array.n
        self.sub = array.subset(self.idx, allow_rank_deficient=True) if self.idx.size else None
        self.lost_axes = np.eye(3)
        self.lost_axes.setflags(write=False)
        self.tau_list = array.tau_max[self.idx].tolist()
        self.ns = NullSpace(array, self.idx, self.sub, inertia, settings)
        #: the usable wheels have a null space (some feedback can act)
        self.redundant = self.ns.dim > 0
        if self.sub is None:
            return
        self.torque = allocator(self.sub, settings.law, 'torque', settings.blend_k)
        self.momentum = allocator(self.sub, 'linf', 'momentum')
        self.lost_axes = self.torque.lost_axes
        #: the exact L-inf allocation under per-tick bounds, on the control axes
        self.bounded = BoundedAllocator(self.sub, control_axes)
        self.tau = self.sub.tau_max
        #: the static box +-tau_max of the bounded solve, for the blend's L-inf part on
        #: control axes (built here, not per command)
        self.static_box = self.bounded.box(-self.tau, self.tau)

    def feedforward(self, c: np.ndarray) -> Tuple[np.ndarray, float, Tuple[int, int]]:
        """
        Distribute ``c = W u`` over the usable wheels, scaled back along c outside the envelope.

        :param c: W-space torque [N m], (3,), finite, any magnitude
        :return: (torques of every configured wheel [N m] (n,), zero where not usable, the
            law's utilization of c (its largest unscaled wheel fraction), active facet pair of
            the usable wheels' array or (-1, -1))
        """
        single = self.torque.single(c, saturate=True)
        if self.full:
            return single
        vals, t, pair = single
        u = np.zeros(self.usable.shape[0])
        u[self.idx] = vals
        return u, t, pair

    def feedforward_report(self, c: np.ndarray, t: float, pair: Tuple[int, int]
                           ) -> Tuple[float, Tuple[int, int], float]:
        """
        Return what the report says of a feed-forward (after the answer).

        :param c: the W-space torque distributed [N m], (3,)
        :param t: the law's utilization of c
        :param pair: the active facet pair of :meth:`feedforward`
        :return: (t, active facet pair as global wheel indices or (-1, -1), the L-inf
            envelope gauge of c)
        """
        i, j = pair
        pair = (int(self.idx[i]), int(self.idx[j])) if i >= 0 else (-1, -1)
        env = t if self.torque.law == 'linf' else self.torque.utilization(c)
        return t, pair, env


class _Tach:
    """
    What one wheel-speed reading gives every tick that uses it (computed once per reading).

    The null-space feedback ``gain P (target(h) - h)`` depends on the speeds and the usable
    wheels only, not on the torque command: it is kept per set of usable wheels.
    """

    __slots__ = ('key', 'h_meas', 'feedback', 'bounds', 'friction', 'values', 'figures',
                 'slack')

    def __init__(self, key: bytes, h_meas: np.ndarray, values: List[float]):
        self.key = key                    #: the speeds [rad/s] as bytes
        self.values = values              #: the speeds [rad/s] as floats
        self.h_meas = h_meas              #: measured wheel momenta J speeds [N m s], (n,)
        #: the feedback per speed-target key (b'' for the law's targets)
        self.feedback: Dict[bytes, '_Feedback'] = {}
        #: (dt [s], torque bounds of this reading over dt), built on first use
        self.bounds: Optional[Tuple[float, '_Box']] = None
        #: modelled friction torque on each wheel [N m], (n,), built on first use
        self.friction: Optional[np.ndarray] = None
        #: what the torque-mode reports say of this reading, built on first use
        self.figures: Optional[ReadingFigures] = None
        #: (dt [s], the impulse [N m s] per wheel that keeps the predicted speeds within
        #: static_speeds over dt (None until needed), the age [s] within which max_torque on
        #: every wheel does), with the bounds of a reading far from every limit
        self.slack: Optional[Tuple[float, Optional[List[float]], float]] = None


def _limits_mismatch(limits: WheelLimits, array: WheelArray, inertia: np.ndarray) -> List[str]:
    """Reasons why ``limits`` do not belong to ``array`` (empty if they do)."""
    n = array.n
    if np.asarray(limits.max_torque).shape != (n,):
        return [f'limits must have {n} wheels']
    out = []
    for name, ours in (('max_torque', array.tau_max), ('max_momentum', array.h_max),
                       ('inertia', inertia)):
        if not np.allclose(getattr(limits, name), ours, rtol=1e-12, atol=0.0):
            out.append(f"limits.{name} must be the array's {name}")
    return out


def _embed(vals: np.ndarray, idx: np.ndarray, n: int) -> np.ndarray:
    """Values of the usable wheels ``idx`` as all n wheels (zero elsewhere)."""
    out = np.zeros(n)
    out[idx] = vals
    return out


class _Box:
    """A tick's bounds as the allocation uses them: zero for unusable wheels, as lists too."""

    __slots__ = ('bounds', 'lo', 'hi', 'lo_by', 'hi_by', 'lo_list', 'hi_list', 'lo_u', 'hi_u',
                 'static', '_solver', 'near')

    def __init__(self, bounds: TorqueBounds, sub: _Subset):
        self.bounds = bounds
        if sub.full:
            self.lo, self.hi = self.lo_u, self.hi_u = bounds.lo, bounds.hi
            self.lo_by, self.hi_by = bounds.lo_by, bounds.hi_by
        else:                                  # a disabled wheel gets 0: [0, 0], no limit
            self.lo = np.where(sub.usable, bounds.lo, 0.0)
            self.hi = np.where(sub.usable, bounds.hi, 0.0)
            self.lo_by = np.where(sub.usable, bounds.lo_by, BOUND_NONE)
            self.hi_by = np.where(sub.usable, bounds.hi_by, BOUND_NONE)
            self.lo_u, self.hi_u = self.lo[sub.idx], self.hi[sub.idx]
        self.lo_list, self.hi_list = self.lo.tolist(), self.hi.tolist()
        #: +-max_torque on every usable wheel: the paper's case
        tau = sub.tau_list
        self.static = all(lo <= -t and hi >= t for lo, hi, t in zip(
            self.lo_u.tolist(), self.hi_u.tolist(), tau))
        self._solver: Optional[Box] = None
        #: (wheel, u at or above which it sits at its upper bound or None, at or below which
        #: at its lower one or None) of the enabled wheels with a bound tighter than
        #: max_torque, built on first use (:meth:`AllocationStep._bounded_wheels`)
        self.near: Optional[List[Tuple[int, Optional[float], Optional[float]]]] = None

    def solver(self, bounded: BoundedAllocator) -> Box:
        """Return the bounded allocator's products of this box (built once, for every tick)."""
        if self._solver is None:
            self._solver = bounded.box(self.lo_u, self.hi_u)
        return self._solver


class _Feedback(NamedTuple):
    """The null-space feedback of one speed reading toward its targets (kept per reading)."""

    torque: np.ndarray                   #: feedback [N m] (n,), read-only
    values: List[float]                  #: the same as floats
    target_info: Tuple[bool, float]      #: (separation achieved, blend k used)
    #: the part of the speed targets the null space cannot reach [rad/s] (NaN: law targets)
    projection_error: float


class _BoundedTick(NamedTuple):
    """What a tick under the bounds did, for its report."""

    res: Optional[BoundedAllocation]     #: the exact bounded allocation, None if the law's
    law: str                             #: the law whose values were used
    u_ff: np.ndarray                     #: friction feed-forward added [N m], (n,)
    fixed: Tuple[int, ...]               #: wheels held at 0 by the deadband
    #: the bounds the command was distributed in [N m]: (lo, hi) of the usable wheels
    within: Optional[Tuple[np.ndarray, np.ndarray]] = None
    #: the same before the deadband held wheels at 0 (None: it held none)
    open: Optional[Tuple[np.ndarray, np.ndarray]] = None  # noqa: A003


class _Torque(NamedTuple):
    """What a torque-mode tick commands, and what its report needs of it."""

    u: np.ndarray                                  #: wheel torques [N m], (n,)
    #: (utilization, facet pair of the usable wheels) of the feed-forward, None if none
    ff: Optional[Tuple[float, Tuple[int, int]]]
    feedback: Optional[np.ndarray]                 #: unscaled feedback [N m] (n,), or None
    scale: float                                   #: the factor of the feedback applied
    target_info: Tuple[bool, float]                #: (separation achieved, blend k used)
    projection_error: float                        #: see :attr:`_Feedback.projection_error`
    tick: Optional[_BoundedTick] = None            #: the tick under the bounds, None if static


#: No feedback: nothing to separate, no targets to project.
_NO_TARGET_INFO = (True, 0.0)


def _with_feedback(u: np.ndarray, fb: _Feedback, lo: np.ndarray, hi: np.ndarray,
                   lo_list: List[float], hi_list: List[float]) -> Tuple[np.ndarray, float]:
    """
    Add the largest part of a feedback that fits in a box on top of torques within it.

    :param u: torques within ``[lo, hi]`` [N m], (n,)
    :param fb: the feedback
    :param lo: lower bounds [N m], (n,) (``lo_list`` the same as floats)
    :param hi: upper bounds [N m], (n,) (``hi_list`` the same as floats)
    :return: (``u + s d`` within the box, the factor s in [0, 1]: 1 when all of it fits)
    """
    base = u.tolist()
    scale = box_fit_scale(base, fb.values, lo_list, hi_list)
    if scale == 1.0:                   # u + d within the box, as box_fit_scale saw it
        return u + fb.torque, scale
    # the rounding of u + s d (s the room ratio) stays inside: np.minimum(np.maximum(u + s d,
    # lo), hi) over floats (a bound on a tie, as numpy gives it)
    out = []
    for x, d, low, high in zip(base, fb.values, lo_list, hi_list):
        v = x + scale * d
        v = v if v > low else low
        out.append(v if v < high else high)
    return np.array(out), scale


def _within(values: List[float], limits: List[float]) -> bool:
    """Tell whether ``|values| <= limits`` everywhere (False for NaN)."""
    for v, m in zip(values, limits):
        if not abs(v) <= m:
            return False
    return True


class AllocationStep:
    """The allocation step for one wheel configuration (configure once, step per tick)."""

    def __init__(self, array: WheelArray, inertia, enabled: Optional[Sequence[bool]] = None,
                 settings: StepSettings = StepSettings(), *,
                 limits: Optional[WheelLimits] = None,
                 friction: Optional[FrictionModel] = None,
                 control_axes: Optional[np.ndarray] = None,
                 speed_targets: Optional[Sequence[float]] = None):
        """
        Build the products of a wheel configuration.

        :param array: every configured wheel (disabled ones included)
        :param inertia: wheel spin inertia J [kg m^2], scalar or (n,)
        :param enabled: per-wheel availability, default all
        :param settings: step constants
        :param limits: the wheels' torque, deadband, power, speed and momentum limits (default:
            the array's ``tau_max`` and ``h_max`` only); its max_torque and max_momentum must
            be the array's
        :param friction: the wheels' modelled friction (default none); it is compensated when
            ``settings.friction_feedforward`` is set
        :param control_axes: (m, 3) body axes whose torque components are allocated, m in
            1 .. 3 (default: all three); the other components are left free
        :param speed_targets: fixed null-space wheel-speed targets [rad/s], (n,) (default: the
            law's distribution of the wheels' own momentum)
        """
        n = array.n
        reasons: List[str] = []
        j = per_wheel(inertia, n, 'inertia', 'kg m^2', reasons)
        if np.all(np.isfinite(j)) and np.all(j > 0.0):
            limit_range(j, 'inertia', 'kg m^2', reasons)
        en = np.ones(n, dtype=bool) if enabled is None else np.asarray(enabled, dtype=bool)
        if en.shape != (n,):
            reasons.append(f'enabled must have {n} values, got {en.size}')
        for name, allowed in (('zero_band_mode', ZERO_BAND_MODES),
                              ('momentum_torque', MOMENTUM_TORQUES)):
            if getattr(settings, name) not in allowed:
                reasons.append(f'{name} must be one of {", ".join(map(repr, allowed))}, '
                               f'got {getattr(settings, name)!r}')
        if limits is None and not reasons:
            limits = WheelLimits.of(n, max_torque=array.tau_max, max_momentum=array.h_max,
                                    inertia=j)
        elif limits is not None:
            reasons += _limits_mismatch(limits, array, j)
        if friction is not None and np.asarray(friction.coulomb).shape != (n,):
            reasons.append(f'friction must have {n} wheels')
        targets = None
        if speed_targets is not None:
            targets = np.asarray(speed_targets, dtype=float).reshape(-1)
            if targets.shape != (n,) or not np.isfinite(targets).all():
                reasons.append(f'speed_targets must be {n} finite values [rad/s], got '
                               f'{targets.tolist()}')
            targets.setflags(write=False)
        if reasons:
            raise ValueError('invalid allocation step: ' + '; '.join(reasons))
        self.limits = limits
        self.friction = friction if friction is not None and friction.active else None
        self.speed_targets = targets
        self.control_axes = None if control_axes is None else np.array(control_axes, float)
        self.array = array
        self.inertia = j
        self.enabled = en
        self.settings = settings
        self._h_sat = array.h_max * (1.0 - max(settings.momentum_limit_margin, SATURATION_TOL))
        #: the bounds count the momentum headroom to h_max less the margin (the wheels at
        #: the limit are not driven further out)
        self._limits_sat = WheelLimits.of(
            n, max_torque=limits.max_torque, max_momentum=self._h_sat, inertia=j,
            min_torque=limits.min_torque, power_limit=limits.power_limit,
            max_speed=limits.max_speed)
        self._min_torque = limits.min_torque
        self._deadband = bool(np.any(limits.min_torque > 0.0))
        self._dynamic = bool(np.any(limits.power_limit > 0.0) or np.any(limits.max_speed > 0.0))
        self._ff_on = settings.friction_feedforward and self.friction is not None
        self._stribeck = self.friction is not None and bool(
            np.any(self.friction.stribeck_speed > 0.0))
        #: the paper's case: no control axes, deadband or friction compensation (then static
        #: bounds take today's path, bit for bit)
        self._plain = self.control_axes is None and not self._deadband and not self._ff_on
        if self.control_axes is not None:
            q, _ = np.linalg.qr(self.control_axes.T)
            self._controlled = q @ q.T                    # projector onto the control axes
        else:
            self._controlled = None
        # |speed| above this implies a momentum above LIMIT_MAX (not a wheel): one comparison
        # per tick checks that and finiteness (NaN and Inf compare False), with no overflow
        self._speed_max = LIMIT_MAX / j
        self._n = n
        self._tau_list = array.tau_max.tolist()
        self._neg_tau = -array.tau_max
        self._neg_tau_list = self._neg_tau.tolist()
        self._speed_max_list = self._speed_max.tolist()
        self._inertia_list = j.tolist()
        self._inertia_per_torque = (j / array.tau_max).tolist()
        #: the bounds without a fresh speed reading: +-max_torque
        self._static_box = None                  # built with the base subset below
        #: the friction feed-forward of a tick without it [N m], read-only
        self._zeros = np.zeros(n)
        self._zeros.setflags(write=False)
        self._feedback_on = settings.null_gain > 0
        #: the last wheel-speed reading and its products (see :meth:`_speeds`)
        self._tach: Optional[_Tach] = None
        self.base = _Subset(array, en.copy(), j, settings, self.control_axes)
        self._static_box = _Box(torque_bounds(self._limits_sat, None, 1.0), self.base)
        b = self._static_box.bounds
        #: the bounds of a fresh reading far from every speed, power and momentum limit
        self._measured_box = _Box(TorqueBounds(b.lo, b.hi, b.lo_by, b.hi_by, True, True),
                                  self.base)
        self._static_speed_of: Optional[Tuple[float, List[float]]] = None
        self.lost_axes = self.base.lost_axes
        self._reports = ReportBuilder(
            array.h_max, j, en, array.tau_max * (1.0 - SATURATION_TOL), self._h_sat,
            settings.zero_speed_band, getattr(self.base, 'momentum', None), self.base.idx)

    @property
    def n(self) -> int:
        """Return the number of configured wheels."""
        return self.array.n

    def null_space_basis(self) -> np.ndarray:
        """
        Orthonormal basis of the null space of the enabled wheels, embedded in all n wheels.

        :return: (n, m) with ``W @ N = 0``, zero rows for disabled wheels
        """
        return self.base.ns.basis

    def momentum_target(self, h_meas: np.ndarray, speeds: Optional[np.ndarray] = None
                        ) -> Tuple[np.ndarray, Tuple[bool, float]]:
        """
        Wheel momentum the feedback drives toward, over the enabled wheels.

        See :meth:`rw_allocator.control.nullspace.NullSpace.target`.

        :param h_meas: measured wheel momenta [N m s], (n,)
        :param speeds: measured speeds [rad/s] (they order the wheels for separation)
        :return: (target (n,) [N m s], (separation achieved, blend k used))
        """
        return self.base.ns.target(h_meas, speeds)

    # ------------------------------------------------------------------ the step
    def step(self, inputs: StepInputs, state: StepState = StepState()
             ) -> Tuple[np.ndarray, StepState, StepReport]:
        """
        Run one tick: :meth:`command`, then its report.

        :param inputs: commands and measurements of this tick
        :param state: what the previous tick left
        :return: (wheel torques u [N m] (n,), new state, report)
        """
        u, new_state, finish = self.command(inputs, state)
        return u, new_state, finish()

    def command(self, inputs: StepInputs, state: StepState = StepState()
                ) -> Tuple[np.ndarray, StepState, Callable[[], StepReport]]:
        """
        Compute one tick's wheel torques; the report is built only when ``finish()`` is called.

        The answer first (a caller publishes ``u`` at once), what it did after: ``finish``
        holds everything the report needs, so calling it later (or never) changes nothing
        else, and every call builds the same report as :meth:`step` would.

        :param inputs: commands and measurements of this tick
        :param state: what the previous tick left
        :return: (wheel torques u [N m] (n,), new state, ``finish() -> StepReport``)
        :raises StepInputError: an input has the wrong shape or a non-finite value
        """
        notes: List[str] = []
        speeds, tach, fresh = self._speeds(inputs, notes)
        h_meas = None if tach is None else tach.h_meas
        if fresh and not (math.isfinite(inputs.dt) and inputs.dt > 0.0):
            raise StepInputError(f'dt must be finite and > 0 [s] (the horizon of the speed '
                                 f'and momentum headroom), got {inputs.dt!r}')
        # Basilisk's Stribeck-branch flags follow the wheels whatever the mode; a tick
        # without fresh speeds keeps them
        flags = state.stribeck
        if fresh and self._stribeck:
            flags = self._stribeck_flags(state, speeds)
        carried = (_NO_STATE if flags is None else StepState(
            stribeck=flags, speeds_before=speeds if fresh else state.speeds_before))
        if inputs.momentum_B is not None:
            return self._momentum_step(
                inputs, state, h_meas, fresh, notes,
                self._tick_box(tach, speeds, inputs) if fresh else None, carried,
                flags if fresh else None, speeds)
        torque_B = np.zeros(3) if inputs.torque_B is None else self._torque_input(
            inputs.torque_B)
        c = -torque_B
        feedback = (tach, speeds) if fresh and self._feedback_on else None
        targets = (self.speed_targets if inputs.wheel_speed_targets is None
                   else self._targets(inputs))
        if not fresh:
            box = self._static_box
        else:                                  # the reading's bounds, built once per dt
            kept = tach.bounds
            box = kept[1] if kept is not None and kept[0] == inputs.dt else self._bounds(
                tach, speeds, inputs.dt)
            if inputs.impulse is not None:     # (the one comparison first: see _tick_box)
                slack = tach.slack
                if not (box is self._measured_box and slack is not None
                        and slack[0] == inputs.dt and inputs.tach_age <= slack[2]
                        and type(inputs.impulse) is not np.ndarray):
                    box = self._tick_box(tach, speeds, inputs)
        sub = self.base
        if not fresh:
            flags = None                      # the friction model is not evaluated
        if self._plain and box.static:
            t = self._torque_once(sub, c, feedback, targets)
        else:
            t = self._torque_bounded(sub, c, feedback, targets, box,
                                     (tach, speeds) if fresh else None, flags)
        if not fresh and self._dynamic and inputs.wheel_speeds is not None:
            notes.append('no fresh wheel speeds: static torque limits (+-max_torque)')

        def finish() -> StepReport:
            return self._torque_report(inputs, t, torque_B, c, sub, box, speeds, tach, fresh,
                                       notes, flags)
        return t.u, carried, finish

    def _torque_report(self, inputs: StepInputs, t: _Torque, torque_B: np.ndarray,
                       c: np.ndarray, sub: _Subset, box: '_Box',
                       speeds: Optional[np.ndarray], tach: Optional[_Tach], fresh: bool,
                       notes: List[str], flags: Optional[np.ndarray]) -> StepReport:
        """Build the report of a torque-mode tick (after the answer)."""
        u, ff, lim = t.u, t.ff, t.tick
        ul = u.tolist()
        fig = self._figures(tach, speeds)
        sep_ok, k_used = t.target_info
        if not sep_ok:
            notes = notes + ['speed separation / zero band not achievable in the null space']
        W = self.array.W
        if fresh and self.friction is not None:
            achieved = np.negative(W.dot(u + self._friction_torque(tach, speeds, flags)))
        else:
            achieved = np.negative(W.dot(u))
        unallocated = None
        if self._controlled is not None:
            unallocated = self._controlled @ (torque_B - achieved)
        at_torque = fig.torque_limited(ul)
        limiting: Tuple[int, ...] = ()
        held = 1.0
        if lim is None:
            friction = self._zeros
            state = math.nan
            if ff is not None:
                if ff[0] > 1.0:                 # scaled back: the wheels at +-tau_max
                    limiting = tuple(at_torque)
                ff = sub.feedforward_report(c, *ff)
                state = ff[2]
        else:
            friction = lim.u_ff
            ff, state, limiting, extra, held = self._bounded_report(c, sub, lim)
            if extra:
                notes = notes + extra
        if t.feedback is None:
            u_ns = self._zeros
        else:                                   # the kept feedback itself when all of it
            u_ns = t.feedback if t.scale == 1.0 else t.scale * t.feedback
        return self._reports.build(
            u=u, ul=ul, fig=fig, torque_B=torque_B, achieved=achieved, ff=ff, u_ns=u_ns,
            ns_scale=t.scale, fresh=fresh, sep_ok=sep_ok, k_used=k_used,
            mode='idle' if inputs.torque_B is None else 'torque', notes=notes,
            lost_axes=sub.lost_axes, h_cmd=None, box=box,
            bounded_wheels=self._bounded_wheels(ul, box), friction_torque=friction,
            unallocated=unallocated, state_envelope_utilization=state,
            limiting_wheels=limiting, target_projection_error=t.projection_error,
            at_torque=at_torque, deadband_scale=held)

    def _figures(self, tach: Optional[_Tach], speeds: Optional[np.ndarray]) -> ReadingFigures:
        """Return what the reports say of a reading (built once per reading)."""
        if tach is None:
            return self._reports.no_reading
        fig = tach.figures
        if fig is None:
            fig = tach.figures = self._reports.figures(speeds, tach.h_meas)
        return fig

    def _speeds(self, inputs: StepInputs, notes: List[str]
                ) -> Tuple[Optional[np.ndarray], Optional[_Tach], bool]:
        """
        Check the measured speeds; return (speeds or None, their products, whether fresh).

        A reading is checked and its products built once: the next tick with the same values
        (compared bytewise, so an array changed in place is a new reading) reuses them.
        """
        if inputs.wheel_speeds is None:
            return None, None, False
        speeds = inputs.wheel_speeds
        if type(speeds) is not np.ndarray or speeds.ndim != 1 or speeds.dtype != np.float64:
            speeds = np.asarray(speeds, dtype=float).reshape(-1)
        key = speeds.tobytes()
        tach = self._tach
        if tach is None or key != tach.key:
            tach = self._tach = self._reading(key, speeds)
        tach_timeout = self.settings.tach_timeout
        fresh = tach_fresh(inputs.tach_age, tach_timeout)
        if not fresh:
            notes.append(f'tach data stale ({inputs.tach_age:.3g} s > {tach_timeout} s): '
                         f'null-space feedback off')
        return speeds, tach, fresh

    def _reading(self, key: bytes, speeds: np.ndarray) -> _Tach:
        """Check a new speed reading (raise :class:`StepInputError`) and build its products."""
        values = speeds.tolist()
        # |speed| above _speed_max (or NaN, which compares False) is refused
        if len(values) != self._n or not _within(values, self._speed_max_list):
            if len(values) != self._n or not all(map(math.isfinite, values)):
                raise StepInputError(f'wheel_speeds must be {self._n} finite values '
                                     f'[rad/s], got {values}')
            raise StepInputError(f'wheel_speeds imply wheel momenta above {LIMIT_MAX:g} '
                                 f'N m s (not a wheel), got {values} [rad/s]')
        h_meas = self.inertia * speeds
        h_meas.setflags(write=False)              # shared by every report of this reading
        return _Tach(key, h_meas, values)

    @staticmethod
    def _torque_input(torque_B) -> np.ndarray:
        """Return a torque command as 3 floats [N m] (raise :class:`StepInputError`)."""
        t = np.asarray(torque_B, dtype=float)
        if t.shape == (3,):
            x, y, z = t.tolist()
            if (x - x) + (y - y) + (z - z) == 0.0:    # NaN for a NaN or an infinity
                return t
        raise StepInputError(f'torque_B must be 3 finite values [N m], got '
                             f'{t.reshape(-1).tolist()}')

    def _targets(self, inputs: StepInputs) -> Optional[np.ndarray]:
        """Return the speed targets of this tick [rad/s]: the input's, the fixed ones or None."""
        t = inputs.wheel_speed_targets
        if t is None:
            return self.speed_targets
        t = np.asarray(t, dtype=float).reshape(-1)
        if t.shape != (self._n,) or not np.isfinite(t).all():
            raise StepInputError(f'wheel_speed_targets must be {self._n} finite values '
                                 f'[rad/s], got {t.tolist()}')
        return t

    def _bounds(self, tach: _Tach, speeds: np.ndarray, dt: float) -> '_Box':
        """Return the torque bounds of a speed reading over ``dt`` (built once per dt)."""
        kept = tach.bounds
        if kept is not None and kept[0] == dt:
            return kept[1]
        # every bound is max_torque (one test per wheel), and for how long max_torque on
        # every wheel keeps it so [s] (for a reading reused with an impulse)
        slack = math.inf
        for w, top, r in zip(tach.values, self._static_speeds(dt), self._inertia_per_torque):
            room = top - abs(w)
            if not room >= 0.0:                    # (NaN too)
                box = _Box(torque_bounds(self._limits_sat, speeds, dt), self.base)
                break
            if room * r < slack:
                slack = room * r
        else:
            box = self._measured_box
            tach.slack = (dt, None, slack)
        tach.bounds = (dt, box)
        return box

    def impulse_needed(self) -> bool:
        """
        Tell whether the bounds of the last command's reading may depend on the impulse.

        False when ``max_torque`` on every wheel over ``tach_timeout`` keeps the predicted
        speeds below :func:`static_speeds` (the last command's ``dt``): then no command on
        that reading reads the impulse it was given as a function, and a caller need not
        keep the torques it holds until the next reading.

        :return: True unless that is known
        """
        tach = self._tach
        slack = None if tach is None else tach.slack
        return slack is None or not slack[2] >= self.settings.tach_timeout

    def _tick_box(self, tach: _Tach, speeds: np.ndarray, inputs: StepInputs) -> '_Box':
        """
        Return the torque bounds of this tick: the reading's, at the speeds predicted now.

        The reading's own bounds (kept per dt) when the impulse since it is None, or small
        enough that the predicted speeds stay below :func:`static_speeds` (for an impulse
        given as a function, one comparison of the age; for an array, one per wheel); else
        those of ``speeds + impulse / J``.

        :raises StepInputError: an impulse of the wrong shape or not finite
        """
        dt = inputs.dt
        box = self._bounds(tach, speeds, dt)
        impulse = inputs.impulse
        if impulse is None:
            return box
        given = type(impulse) is np.ndarray
        if box is self._measured_box:
            slack = tach.slack                  # (set with the box by _bounds)
            if not given and not callable(impulse):
                given, impulse = True, np.asarray(impulse, dtype=float)
            if given:
                if slack[1] is None:            # the impulse per wheel that keeps it so
                    slack = tach.slack = (dt, [(s - abs(w)) * j for s, w, j in zip(
                        self._static_speeds(dt), tach.values, self._inertia_list)], slack[2])
                if impulse.shape == (self._n,) and _within(impulse.tolist(), slack[1]):
                    return box              # (NaN compares False: checked below)
            elif inputs.tach_age <= slack[2]:
                return box
        if not given and callable(impulse):
            impulse = impulse()
            if impulse is None:
                return box
        imp = np.asarray(impulse, dtype=float)
        if imp.shape != (self._n,) or not np.isfinite(imp).all():
            raise StepInputError(f'impulse must be {self._n} finite values [N m s], got '
                                 f'{imp.reshape(-1).tolist()}')
        predicted = speeds + imp / self.inertia
        return _Box(torque_bounds(self._limits_sat, predicted, dt), self.base)

    def _stribeck_flags(self, state: StepState, speeds: np.ndarray) -> np.ndarray:
        """
        Basilisk's Stribeck-branch flags of this tick (``frictionStribeck``), (n,) bool.

        The branch of the friction model depends on the wheel's history: Basilisk uses the
        Stribeck term only while a wheel speeds up away from rest. The flags are carried in the
        state and updated from the previous tick's speeds (Basilisk's ``omegaBefore``).
        """
        before = speeds if state.speeds_before is None else state.speeds_before
        flags = np.zeros(self._n, dtype=bool) if state.stribeck is None else state.stribeck
        flags = self.friction.next_stribeck(flags, speeds, before)
        flags.setflags(write=False)
        return flags

    def _static_speeds(self, dt: float) -> List[float]:
        """Return :func:`static_speeds` of the limits over ``dt`` as floats (kept per dt)."""
        kept = self._static_speed_of
        if kept is None or kept[0] != dt:
            kept = self._static_speed_of = (dt, static_speeds(self._limits_sat, dt).tolist())
        return kept[1]

    def _friction_torque(self, tach: _Tach, speeds: np.ndarray,
                         flags: Optional[np.ndarray]) -> np.ndarray:
        """
        Return the modelled friction torque on each wheel [N m], (n,).

        :param tach: the reading's products (the flag-free value is kept there)
        :param speeds: the reading [rad/s]
        :param flags: Basilisk's Stribeck-branch flags of this tick, None without a Stribeck
            term
        """
        return self._friction_of(tach, speeds) if flags is None else self.friction.torque(
            speeds, flags)

    def _friction_of(self, tach: _Tach, speeds: np.ndarray) -> np.ndarray:
        """Return the modelled friction torque on each wheel of a reading [N m] (once)."""
        if tach.friction is None:
            tach.friction = self.friction.torque(speeds)
            tach.friction.setflags(write=False)
        return tach.friction

    def _torque_once(self, sub: _Subset, c: np.ndarray,
                     feedback: Optional[Tuple[_Tach, np.ndarray]],
                     targets: Optional[np.ndarray]) -> _Torque:
        """
        Feed-forward over the usable wheels plus the null-space feedback that fits (static bounds).

        :param sub: the usable wheels
        :param c: W-space torque ``-torque_B`` [N m], (3,)
        :param feedback: the fresh speed reading and its speeds [rad/s], None for none
        :param targets: speed targets [rad/s] (n,), None for the law's
        :return: the tick's torques and what its report needs (``tick`` None)
        """
        if sub.sub is None:
            return _Torque(np.zeros(self._n), None, None, 0.0, _NO_TARGET_INFO, math.nan)
        u, util, pair = sub.feedforward(c)
        if feedback is None or not sub.redundant:
            return _Torque(u, (util, pair), None, 0.0, _NO_TARGET_INFO, math.nan)
        fb = self._feedback(sub, feedback[0], feedback[1], targets)
        u, scale = _with_feedback(u, fb, self._neg_tau, self.array.tau_max,
                                  self._neg_tau_list, self._tau_list)
        return _Torque(u, (util, pair), fb.torque, scale, fb.target_info, fb.projection_error)

    def _torque_bounded(self, sub: _Subset, c: np.ndarray,
                        feedback: Optional[Tuple[_Tach, np.ndarray]],
                        targets: Optional[np.ndarray], box: '_Box',
                        reading: Optional[Tuple[_Tach, np.ndarray]],
                        flags: Optional[np.ndarray]) -> _Torque:
        """
        Run the tick under the current bounds: friction, exact allocation, feedback.

        The modelled friction is compensated first (clipped into the bounds); the command is
        distributed within what is left (:meth:`_distribute`); the null-space feedback is
        scaled into the bounds on top. A wheel that would end inside the deadband
        ``0 < |u| < min_torque`` is fixed at zero and the tick is distributed again without
        feedback (at most n times).

        :return: as :meth:`_torque_once`, with the tick's record for the report
        """
        n = self._n
        if sub.sub is None:
            return _Torque(np.zeros(n), None, None, 0.0, _NO_TARGET_INFO, math.nan,
                           _BoundedTick(None, 'none', np.zeros(n), ()))
        idx = sub.idx
        fb = None
        if feedback is not None and sub.redundant:
            fb = self._feedback(sub, feedback[0], feedback[1], targets)
        lo, hi = box.lo, box.hi
        if not self._ff_on and not self._deadband:
            vals, res, law = self._distribute(sub, c, box.lo_u, box.hi_u, box)
            u = vals if sub.full else _embed(vals, idx, n)
            tick = _BoundedTick(res, law, self._zeros, (), (box.lo_u, box.hi_u))
            if fb is None:
                return _Torque(u, None, None, 0.0, _NO_TARGET_INFO, math.nan, tick)
            u, scale = _with_feedback(u, fb, lo, hi, box.lo_list, box.hi_list)
            return _Torque(u, None, fb.torque, scale, fb.target_info, fb.projection_error,
                           tick)
        u_ff = np.zeros(n)
        f = None
        if self._ff_on and reading is not None:
            tach, speeds = reading
            f = self._friction_torque(tach, speeds, flags)
            u_ff = np.clip(-f, lo, hi)
            u_ff[~sub.usable] = 0.0
        lo_a, hi_a = lo - u_ff, hi - u_ff
        fixed: Tuple[int, ...] = ()
        scale = 0.0
        open_box = None
        for _ in range(n + 1):
            # friction the feed-forward cannot cancel (a wheel whose bounds leave no room for
            # it, one held in the deadband, a disabled wheel still spinning) torques the body:
            # the other wheels take it, so that W (u + friction) = c inside the envelope
            c_eff = c
            if f is not None:
                rest = u_ff + f
                if rest.any():
                    c_eff = c - self.array.W @ rest
            vals, res, law = self._distribute(sub, c_eff, lo_a[idx], hi_a[idx])
            u = u_ff + _embed(vals, idx, n)
            scale = 0.0
            if fb is not None and not fixed:
                u, scale = _with_feedback(u, fb, lo, hi, box.lo_list, box.hi_list)
            # the rounding of u_ff + (bound - u_ff) stays inside the bounds
            u = np.minimum(np.maximum(u, lo), hi)
            if not self._deadband:
                break
            a = np.abs(u)
            dead = np.nonzero((a > 0.0) & (a < self._min_torque))[0]
            if dead.size == 0:
                break
            if not fixed:
                open_box = (lo_a[idx], hi_a[idx])       # (copies)
            fixed = tuple(sorted(set(fixed) | set(dead.tolist())))
            u_ff[dead] = 0.0
            lo_a[dead] = hi_a[dead] = 0.0
        tick = _BoundedTick(res, law, u_ff, fixed, (lo_a[idx], hi_a[idx]), open_box)
        if fb is None:
            return _Torque(u, None, None, scale, _NO_TARGET_INFO, math.nan, tick)
        return _Torque(u, None, None if fixed else fb.torque, scale, fb.target_info,
                       fb.projection_error, tick)

    def _distribute(self, sub: _Subset, c: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                    box: Optional['_Box'] = None
                    ) -> Tuple[np.ndarray, Optional[BoundedAllocation], str]:
        """
        Distribute c within ``lo <= u <= hi`` over the usable wheels.

        The law's own distribution when it fits the bounds unscaled (for L-inf that is then the
        bounded optimum too, since the box only removes solutions: the bounded solve tries it
        after its first stage), else the exact bounded L-inf allocation (largest scale along
        c, then the minimax; for L2 and blend it reaches further along c than their own law
        would).

        :param sub: the usable wheels
        :param c: W-space torque [N m], (3,)
        :param lo: lower bounds of the usable wheels [N m], (p,)
        :param hi: upper bounds of the usable wheels [N m], (p,)
        :param box: the tick's bounds when lo and hi are theirs (its products are kept)
        :return: (torques of the usable wheels [N m] (p,), the bounded allocation or None,
            the law used)
        """
        law = self.settings.law
        if law != 'linf':                    # (for L-inf the bounded solve tries it itself)
            vals = self._law_values(sub, c)
            if vals is not None and np.all(vals >= lo) and np.all(vals <= hi):
                return vals, None, law
        res = (sub.bounded.solve_valid(c, lo, hi) if box is None
               else sub.bounded.solve_in(c, box.solver(sub.bounded)))
        return res.u, res, 'linf'

    def _law_values(self, sub: _Subset, c: np.ndarray) -> Optional[np.ndarray]:
        """Return the law's unscaled values (on the control axes), None beyond tau_max."""
        if self._controlled is None:
            vals, t, _ = sub.torque.single(c, saturate=True)
            return vals if t <= 1.0 else None
        l2 = sub.bounded.l2(c)
        if self.settings.law == 'blend':
            k = self.settings.blend_k
            l2 = (1.0 - k) * sub.bounded.solve_in(c, sub.static_box).u + k * l2
        return l2 if np.all(np.abs(l2) <= sub.tau) else None

    def _feedback(self, sub: _Subset, tach: _Tach, speeds: np.ndarray,
                  targets: Optional[np.ndarray]) -> _Feedback:
        """
        Return the null-space feedback of a reading toward its targets (built once, kept).

        Law targets: the law's distribution of the wheels' own momentum, separated
        (:meth:`NullSpace.target`). Speed targets: ``J targets`` on the usable wheels; the
        feedback drives toward its projection ``h + P (J targets - h)`` onto what the null
        space reaches, and the part it cannot reach is reported (as speeds).

        :param sub: the usable wheels
        :param tach: the reading's products
        :param speeds: the reading [rad/s], (n,) (its bytes are ``tach.key``)
        :param targets: speed targets [rad/s] (n,), None for the law's
        :return: the feedback, the same object for every tick of the reading and targets
        """
        key = b'' if targets is None else targets.tobytes()
        kept = tach.feedback.get(key)
        if kept is not None:
            return kept
        st = self.settings
        h = tach.h_meas
        proj_err = math.nan
        if targets is None:
            target, target_info = sub.ns.target(h, speeds)
        else:
            target = np.where(sub.usable, self.inertia * targets, h)
            target_info = _NO_TARGET_INFO
            diff = target - h
            rest = (diff - sub.ns.projector @ diff)[sub.idx] / self.inertia[sub.idx]
            proj_err = float(np.linalg.norm(rest))
        u_ns = st.null_gain * (sub.ns.projector @ (target - h))
        if targets is None and st.zero_band_mode == 'cross' and st.zero_speed_band > 0:
            u_ns = sub.ns.cross_boost(u_ns, speeds, target)
        u_ns.setflags(write=False)
        out = tach.feedback[key] = _Feedback(u_ns, u_ns.tolist(), target_info, proj_err)
        return out

    def _bounded_report(self, c: np.ndarray, sub: _Subset, lim: _BoundedTick
                        ) -> Tuple[Tuple[float, Tuple[int, int], float], float,
                                   Tuple[int, ...], List[str]]:
        """
        Return what the report says of a tick under the bounds.

        :return: (the feed-forward's (utilization, active facet pair, L-inf envelope gauge),
            the gauge of the current envelope, the limiting wheels, notes, the fraction of
            the command delivered when the deadband held it back, else 1)
        """
        if sub.sub is None:
            return (0.0, (-1, -1), 0.0), math.nan, (), [], 1.0
        idx = sub.idx
        res = lim.res
        tau = sub.tau
        if self._controlled is None:
            env = float(sub.torque.utilization(c))
            # saturate: only the utilization is read, and a huge command must not raise
            util = env if sub.torque.law == 'linf' else float(
                sub.torque.single(c, saturate=True)[1])
        else:
            env = sub.bounded.gauge(c, -tau, tau)
            util = env if self.settings.law == 'linf' else float(
                np.max(np.abs(sub.bounded.l2(c)) / tau))
        state = res.utilization if res is not None else sub.bounded.gauge(c, *lim.within)
        pair = (-1, -1)
        facet = res.facet if res is not None else (-1, -1)
        if facet[0] >= 0:
            pair = (int(idx[facet[0]]), int(idx[facet[1]]))
        notes: List[str] = []
        limiting: Tuple[int, ...] = ()
        held = 1.0
        if res is not None and res.scale < 1.0 and lim.open is not None:
            # the deadband took wheels out: inside the bounds the command is not unreachable
            gauge = sub.bounded.gauge(c, *lim.open)
            if gauge <= 1.0:
                state, held = gauge, float(res.scale)
        if res is not None:
            limiting = tuple(int(idx[k]) for k in res.limiting)
            if held < 1.0:
                notes.append(f'command inside the current torque envelope ({state:.4g}), '
                             f'{held:.3g} of it delivered: the deadband holds wheel(s) '
                             f'{list(lim.fixed)} at 0 (a distribution with every wheel at 0 '
                             f'or beyond min_torque is not searched)')
            elif res.scale < 1.0:
                notes.append(f'command outside the current torque envelope ({state:.4g}): '
                             f'scaled back along its direction')
        if lim.law != self.settings.law and lim.law == 'linf':
            notes.append(f'{self.settings.law} distribution beyond the bounds: exact L-inf '
                         f'used')
        if lim.fixed:
            notes.append(f'wheel(s) {list(lim.fixed)} in the deadband: held at 0, '
                         f'null-space feedback off')
        return (util, pair, env), float(state), limiting, notes, held

    def _bounded_wheels(self, u: List[float], box: '_Box') -> Tuple[int, ...]:
        """
        Return the wheels whose torque sits at a speed, power or momentum bound.

        :param u: wheel torques [N m] as floats
        :param box: the tick's bounds (the thresholds are kept on it)
        """
        near = box.near
        if near is None:
            bounds = box.bounds
            tol = self.array.tau_max * SATURATION_TOL
            hi = (bounds.hi - tol).tolist()
            lo = (bounds.lo + tol).tolist()
            hi_on = ((bounds.hi_by > BOUND_TORQUE) & self.enabled).tolist()
            lo_on = ((bounds.lo_by > BOUND_TORQUE) & self.enabled).tolist()
            near = box.near = [(k, hi[k] if hi_on[k] else None, lo[k] if lo_on[k] else None)
                               for k in range(self._n) if hi_on[k] or lo_on[k]]
        if not near:
            return ()
        return tuple(k for k, hi_k, lo_k in near
                     if (hi_k is not None and u[k] >= hi_k) or (lo_k is not None and u[k] <= lo_k))

    # ------------------------------------------------------------------ momentum mode
    def _momentum_step(self, inputs: StepInputs, state: StepState, h_meas, fresh, notes,
                       box: Optional['_Box'], carried: StepState,
                       flags: Optional[np.ndarray], speeds: Optional[np.ndarray]):
        """
        Momentum law: L-inf of the commanded momentum (Eq. 15), torque as its rate.

        The rate torque is scaled back along itself (in wheel space) into the torque limits,
        and into the current bounds when a speed, power or momentum bound is tighter (the box
        only: the deadband, the friction feed-forward and control axes are torque-mode
        features).
        """
        n = self.n
        sub = self.base
        H_cmd = np.asarray(inputs.momentum_B, dtype=float)
        if H_cmd.shape != (3,) or not np.isfinite(H_cmd).all():
            raise StepInputError(f'momentum_B must be 3 finite values [N m s], '
                                 f'got {H_cmd.tolist()}')
        h_cmd = np.zeros(n)
        util_m = math.inf
        if sub.sub is not None:
            vals, util_m, _ = sub.momentum.single(H_cmd, saturate=True)
            h_cmd[sub.idx] = vals
            if util_m > 1.0:
                notes.append(f'momentum command outside the envelope ({util_m:.3f}): '
                             f'scaled back along its direction')
        u = np.zeros(n)
        rate_B = None
        util_t = 0.0
        if self.settings.momentum_torque == 'derivative' and inputs.dt > 0:
            prev = state.momentum_command
            if prev is None:
                prev = h_meas if (fresh and h_meas is not None) else h_cmd
            diff = h_cmd - prev
            diff[~sub.usable] = 0.0
            # rate-limited along the same wheel-space direction; the peak fraction is taken on
            # diff / tau_max before dividing by dt, so that nothing overflows for a tiny dt
            frac = diff / self.array.tau_max
            peak = float(np.max(np.abs(frac)))
            # the law's own fraction of its rate torque diff / dt, as in torque mode
            util_t = min(peak / inputs.dt, UTILIZATION_MAX)
            if peak > inputs.dt:
                u = self.array.tau_max * np.clip(frac / peak, -1.0, 1.0)
                notes.append('momentum rate above the torque limits: torque scaled back')
                rate_B = diff
            else:
                u = diff / inputs.dt
            if box is not None and not box.static:
                k = box_headroom_scale([0.0] * n, u.tolist(), box.lo_list, box.hi_list)
                if k < 1.0:
                    u = k * u
                    rate_B = diff
                    notes.append('momentum rate beyond the current bounds: torque scaled back')
        if box is None:
            box = self._static_box

        def finish() -> StepReport:
            f_model = None
            if fresh and self.friction is not None:
                f_model = self._friction_torque(self._tach, speeds, flags)
            achieved = -(self.array.W @ (u if f_model is None else u + f_model))
            asked = -(self.array.W @ u) if rate_B is None else self._rate_torque(
                rate_B, inputs.dt)
            ul = u.tolist()
            fig = self._reports.figures(None if h_meas is None else h_meas / self.inertia,
                                        h_meas)
            return self._reports.build(
                u=u, ul=ul, fig=fig, torque_B=asked, achieved=achieved,
                ff=(util_t, (-1, -1), 0.0), u_ns=np.zeros(n), ns_scale=0.0, fresh=fresh,
                sep_ok=True, k_used=0.0, mode='momentum', notes=notes, lost_axes=sub.lost_axes,
                h_cmd=h_cmd, box=box, bounded_wheels=self._bounded_wheels(ul, box),
                momentum_utilization=util_m)
        return u, StepState(momentum_command=h_cmd, stribeck=carried.stribeck,
                            speeds_before=carried.speeds_before), finish

    def _rate_torque(self, diff: np.ndarray, dt: float) -> np.ndarray:
        """
        Body torque the momentum law asked for, ``-W diff / dt``, before the torque limits.

        :param diff: wheel momentum change of the tick [N m s], (n,)
        :param dt: step [s], > 0
        :return: torque on the body [N m], (3,), capped at the float maximum (a tiny dt)
        """
        with np.errstate(over='ignore'):
            rate = -(self.array.W @ diff) / dt
        return np.clip(rate, -UTILIZATION_MAX, UTILIZATION_MAX)
