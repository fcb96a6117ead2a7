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
wheel speeds apart and out of the zero-speed band (Sec. V). The feedback lies in null(W) of the
available wheels only, so it never changes the body torque, and it is scaled back so that no
wheel exceeds its torque limit on top of the feed-forward.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable, Dict, FrozenSet, List, Optional, Sequence, Tuple

import numpy as np

from rw_allocator.allocation.laws import (
    allocator, HUGE, SATURATION_TOL, UTILIZATION_MAX)
from rw_allocator.control.nullspace import fit_scale, NullSpace
from rw_allocator.control.report import (
    ReportBuilder, SAT_DISABLED, SAT_MOMENTUM, SAT_NONE, SAT_TORQUE, SATURATION_NAMES,
    StepReport)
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


@dataclass(frozen=True)
class StepInputs:
    """Inputs of one tick; every field is optional."""

    torque_B: Optional[np.ndarray] = None       #: torque on the body [N m], (3,)
    momentum_B: Optional[np.ndarray] = None     #: commanded total wheel momentum [N m s], (3,)
    wheel_speeds: Optional[np.ndarray] = None   #: measured wheel speeds [rad/s], (n,)
    tach_age: float = math.inf                  #: age of wheel_speeds [s]
    dt: float = 0.02                            #: step [s]


@dataclass(frozen=True)
class StepState:
    """What the step carries from one tick to the next."""

    momentum_command: Optional[np.ndarray] = None   #: last wheel momentum command [N m s]


#: The state a torque-mode tick leaves (nothing to carry).
_NO_STATE = StepState()


class _Subset:
    """Configure-time products for one set of usable wheels: feed-forward and null space."""

    def __init__(self, array: WheelArray, usable: np.ndarray, inertia: np.ndarray,
                 settings: StepSettings):
        self.usable = usable
        self.idx = np.nonzero(usable)[0]
        #: every configured wheel is usable: the law's values are the wheel torques as they are
        self.full = self.idx.size == array.n
        self.sub = array.subset(self.idx, allow_rank_deficient=True) if self.idx.size else None
        self.lost_axes = np.eye(3)
        self.lost_axes.setflags(write=False)
        self.ns = NullSpace(array, self.idx, self.sub, inertia, settings)
        if self.sub is None:
            return
        self.torque = allocator(self.sub, settings.law, 'torque', settings.blend_k)
        self.momentum = allocator(self.sub, 'linf', 'momentum')
        self.lost_axes = self.torque.lost_axes

    def feedforward(self, c: np.ndarray) -> Tuple[np.ndarray, float, Tuple[int, int]]:
        """
        Distribute ``c = W u`` over the usable wheels, scaled back along c outside the envelope.

        :param c: W-space torque [N m], (3,), finite, any magnitude
        :return: (torques of every configured wheel [N m] (n,), zero where not usable, the
            law's utilization of c (its largest unscaled wheel fraction), active facet pair of
            the usable wheels' array or (-1, -1))
        """
        vals, t, pair = self.torque.single(c, saturate=True)
        if not self.full:
            u = np.zeros(self.usable.shape[0])
            u[self.idx] = vals
            vals = u
        return vals, t, pair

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

    __slots__ = ('key', 'h_meas', 'at_limit', 'feedback')

    def __init__(self, key: bytes, h_meas: np.ndarray, at_limit: Tuple[int, ...]):
        self.key = key                    #: the speeds [rad/s] as bytes
        self.h_meas = h_meas              #: measured wheel momenta J speeds [N m s], (n,)
        #: wheels with |h| at h_max (within the margin): candidates of the momentum-limit hold
        self.at_limit = at_limit
        #: per set of held wheels: (feedback [N m] (n,), the same as floats, target info)
        self.feedback: Dict[FrozenSet[int], Tuple[np.ndarray, List[float],
                                                  Tuple[bool, float]]] = {}


class AllocationStep:
    """The allocation step for one wheel configuration (configure once, step per tick)."""

    def __init__(self, array: WheelArray, inertia, enabled: Optional[Sequence[bool]] = None,
                 settings: StepSettings = StepSettings()):
        """
        Build the products of a wheel configuration.

        :param array: every configured wheel (disabled ones included)
        :param inertia: wheel spin inertia J [kg m^2], scalar or (n,)
        :param enabled: per-wheel availability, default all
        :param settings: step constants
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
        if reasons:
            raise ValueError('invalid allocation step: ' + '; '.join(reasons))
        self.array = array
        self.inertia = j
        self.enabled = en
        self.settings = settings
        self._h_sat = array.h_max * (1.0 - max(settings.momentum_limit_margin, SATURATION_TOL))
        # |speed| above this implies a momentum above LIMIT_MAX (not a wheel): one comparison
        # per tick checks that and finiteness (NaN and Inf compare False), with no overflow
        self._speed_max = LIMIT_MAX / j
        self._subsets: Dict[FrozenSet[int], _Subset] = {}
        self._n = n
        self._tau_list = array.tau_max.tolist()
        self._speed_max_list = self._speed_max.tolist()
        self._h_sat_list = self._h_sat.tolist()
        self._feedback_on = settings.null_gain > 0
        #: the last wheel-speed reading and its products (see :meth:`_speeds`)
        self._tach: Optional[_Tach] = None
        self.base = self._subset(frozenset())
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

    def _subset(self, blocked: FrozenSet[int]) -> _Subset:
        if blocked not in self._subsets:
            usable = self.enabled.copy()
            usable[list(blocked)] = False
            self._subsets[blocked] = _Subset(self.array, usable, self.inertia, self.settings)
        return self._subsets[blocked]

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
        if inputs.momentum_B is not None:
            return self._momentum_step(inputs, state, h_meas, fresh, notes)
        torque_B = np.zeros(3) if inputs.torque_B is None else np.asarray(
            inputs.torque_B, dtype=float)
        c = -torque_B
        feedback = (tach, speeds) if fresh and self._feedback_on else None
        # the momentum-limit loop: a wheel at h_max that the torque would drive further out
        # is held, and the torque is distributed again over the others
        blocked: FrozenSet[int] = frozenset()
        for _ in range(self._n + 1):
            sub = self._subset(blocked) if blocked else self.base
            u, ff, u_ns, scale, target_info = self._torque_once(sub, c, feedback, blocked)
            newly = self._outward_at_limit(u, tach, sub)
            if not newly:
                break
            blocked = blocked | newly

        def finish() -> StepReport:
            sep_ok, k_used = target_info
            held = [f'wheel(s) {sorted(blocked)} at momentum limit: held, torque that needs '
                    f'them is unallocated'] if blocked else []
            apart = [] if sep_ok else [
                'speed separation / zero band not achievable in the null space']
            return self._reports.build(
                u=u, torque_B=torque_B, achieved=-(self.array.W @ u),
                ff=None if ff is None else sub.feedforward_report(c, *ff),
                sat=self._reports.saturation(u, h_meas, blocked),
                u_ns=np.zeros(self._n) if u_ns is None else scale * u_ns,
                ns_scale=scale, speeds=speeds, h_meas=h_meas, fresh=fresh, sep_ok=sep_ok,
                k_used=k_used, mode='idle' if inputs.torque_B is None else 'torque',
                notes=notes + held + apart, lost_axes=sub.lost_axes, h_cmd=None)
        return u, _NO_STATE, finish

    def _speeds(self, inputs: StepInputs, notes: List[str]
                ) -> Tuple[Optional[np.ndarray], Optional[_Tach], bool]:
        """
        Check the measured speeds; return (speeds or None, their products, whether fresh).

        A reading is checked and its products built once: the next tick with the same values
        (compared bytewise, so an array changed in place is a new reading) reuses them.
        """
        if inputs.wheel_speeds is None:
            return None, None, False
        speeds = np.asarray(inputs.wheel_speeds, dtype=float).reshape(-1)
        key = speeds.tobytes()
        tach = self._tach
        if tach is None or key != tach.key:
            tach = self._tach = self._reading(key, speeds)
        tach_timeout = self.settings.tach_timeout
        fresh = inputs.tach_age <= tach_timeout
        if not fresh:
            notes.append(f'tach data stale ({inputs.tach_age:.3g} s > {tach_timeout} s): '
                         f'null-space feedback off')
        return speeds, tach, fresh

    def _reading(self, key: bytes, speeds: np.ndarray) -> _Tach:
        """Check a new speed reading (raise :class:`StepInputError`) and build its products."""
        values = speeds.tolist()
        # |speed| above _speed_max (or NaN, which compares False) is refused
        if len(values) != self._n or not all(map(float.__le__, map(abs, values),
                                                 self._speed_max_list)):
            if len(values) != self._n or not all(map(math.isfinite, values)):
                raise StepInputError(f'wheel_speeds must be {self._n} finite values '
                                     f'[rad/s], got {values}')
            raise StepInputError(f'wheel_speeds imply wheel momenta above {LIMIT_MAX:g} '
                                 f'N m s (not a wheel), got {values} [rad/s]')
        h_meas = self.inertia * speeds
        h_meas.setflags(write=False)              # shared by every report of this reading
        h_sat = self._h_sat_list
        at_limit = tuple(k for k, h in enumerate(h_meas.tolist()) if abs(h) >= h_sat[k])
        return _Tach(key, h_meas, at_limit)

    def _torque_once(self, sub: _Subset, c: np.ndarray,
                     feedback: Optional[Tuple[_Tach, np.ndarray]], blocked: FrozenSet[int]):
        """
        Feed-forward over the usable wheels plus the null-space feedback that fits.

        :param sub: the usable wheels
        :param c: W-space torque ``-torque_B`` [N m], (3,)
        :param feedback: the fresh speed reading and its speeds [rad/s], None for none
        :param blocked: the wheels held (the key of ``sub``)
        :return: (u [N m] (n,), (utilization, facet pair) of the feed-forward or None,
            unscaled feedback [N m] (n,) or None, its scale, (separation achieved, blend k))
        """
        if sub.sub is None:
            return np.zeros(self._n), None, None, 0.0, (True, 0.0)
        u, util, pair = sub.feedforward(c)
        if feedback is None or not sub.ns.dim:
            return u, (util, pair), None, 0.0, (True, 0.0)
        tach, speeds = feedback
        u_ns, u_ns_list, target_info = tach.feedback.get(blocked) or self._feedback(
            sub, tach, speeds, blocked)
        scale = fit_scale(u.tolist(), u_ns_list, self._tau_list)
        u = u + u_ns if scale == 1.0 else u + scale * u_ns
        return u, (util, pair), u_ns, scale, target_info

    def _feedback(self, sub: _Subset, tach: _Tach, speeds: np.ndarray,
                  blocked: FrozenSet[int]):
        """
        Build the null-space feedback of a speed reading over a set of usable wheels (kept).

        :param sub: the usable wheels
        :param tach: the reading's products
        :param speeds: the reading [rad/s], (n,) (its bytes are ``tach.key``)
        :param blocked: the wheels held (the key of ``sub``)
        :return: (feedback [N m] (n,) read-only, the same as floats, target info)
        """
        st = self.settings
        target, target_info = sub.ns.target(tach.h_meas, speeds)
        u_ns = st.null_gain * (sub.ns.projector @ (target - tach.h_meas))
        if st.zero_band_mode == 'cross' and st.zero_speed_band > 0:
            u_ns = sub.ns.cross_boost(u_ns, speeds, target)
        u_ns.setflags(write=False)
        out = tach.feedback[blocked] = (u_ns, u_ns.tolist(), target_info)
        return out

    def _outward_at_limit(self, u: np.ndarray, tach: Optional[_Tach],
                          sub: _Subset) -> FrozenSet[int]:
        """Usable wheels at h_max that the torque would drive further out."""
        if tach is None or not tach.at_limit:
            return frozenset()
        usable, h = sub.usable, tach.h_meas
        return frozenset(k for k in tach.at_limit if usable[k] and u[k] * h[k] > 0.0)

    # ------------------------------------------------------------------ momentum mode
    def _momentum_step(self, inputs: StepInputs, state: StepState, h_meas, fresh, notes):
        """Momentum law: L-inf of the commanded momentum (Eq. 15), torque as its rate."""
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

        def finish() -> StepReport:
            achieved = -(self.array.W @ u)
            asked = achieved if rate_B is None else self._rate_torque(rate_B, inputs.dt)
            return self._reports.build(
                u=u, torque_B=asked, achieved=achieved, ff=(util_t, (-1, -1), 0.0),
                sat=self._reports.saturation(u, h_meas, frozenset()), u_ns=np.zeros(n),
                ns_scale=0.0, speeds=None if h_meas is None else h_meas / self.inertia,
                h_meas=h_meas, fresh=fresh, sep_ok=True, k_used=0.0, mode='momentum',
                notes=notes, lost_axes=sub.lost_axes, h_cmd=h_cmd, momentum_utilization=util_m)
        return u, StepState(momentum_command=h_cmd), finish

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
