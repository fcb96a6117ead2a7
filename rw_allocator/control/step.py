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
the wheel commands, the new state and a :class:`StepReport`.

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
from typing import Dict, FrozenSet, List, Optional, Sequence, Tuple

import numpy as np

from rw_allocator.allocation.laws import allocator, HUGE, SATURATION_TOL
from rw_allocator.control.nullspace import headroom_scale, NullSpace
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
        self.sub = array.subset(self.idx, allow_rank_deficient=True) if self.idx.size else None
        self.lost_axes = np.eye(3)
        self.lost_axes.setflags(write=False)
        self.ns = NullSpace(array, self.idx, self.sub, inertia, settings)
        if self.sub is None:
            return
        self.torque = allocator(self.sub, settings.law, 'torque', settings.blend_k)
        self.momentum = allocator(self.sub, 'linf', 'momentum')
        self.lost_axes = self.torque.lost_axes

    def feedforward(self, c: np.ndarray) -> Tuple[np.ndarray, float, Tuple[int, int], float]:
        """
        Distribute ``c = W u`` over the usable wheels, scaled back along c outside the envelope.

        :param c: W-space torque [N m], (3,), finite, any magnitude
        :return: (usable wheels' torques, the law's utilization of c (its largest unscaled
            wheel fraction), active facet pair as global wheel indices or (-1, -1), the L-inf
            envelope gauge of c)
        """
        vals, t, (i, j) = self.torque.single(c, saturate=True)
        pair = (int(self.idx[i]), int(self.idx[j])) if i >= 0 else (-1, -1)
        env = t if self.torque.law == 'linf' else self.torque.utilization(c)
        return vals, t, pair, env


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
        self._subsets: Dict[FrozenSet[int], _Subset] = {}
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
        Run one tick.

        :param inputs: commands and measurements of this tick
        :param state: what the previous tick left
        :return: (wheel torques u [N m] (n,), new state, report)
        """
        notes: List[str] = []
        speeds, fresh = self._speeds(inputs, notes)
        h_meas = self.inertia * speeds if speeds is not None else None
        if inputs.momentum_B is not None:
            return self._momentum_step(inputs, state, h_meas, fresh, notes)
        torque_B = np.zeros(3) if inputs.torque_B is None else np.asarray(
            inputs.torque_B, dtype=float)
        mode = 'idle' if inputs.torque_B is None else 'torque'
        # the momentum-limit loop: a wheel at h_max that the torque would drive further out
        # is held, and the torque is distributed again over the others
        blocked: FrozenSet[int] = frozenset()
        for _ in range(self.n + 1):
            sub = self._subset(blocked)
            u, ff, u_ns, ns_scale, target_info = self._torque_once(
                sub, torque_B, h_meas, fresh, speeds)
            newly = self._outward_at_limit(u, h_meas, sub)
            if not newly:
                break
            blocked = blocked | newly
        if blocked:
            notes.append(f'wheel(s) {sorted(blocked)} at momentum limit: held, torque that '
                         f'needs them is unallocated')
        sep_ok, k_used = target_info
        if not sep_ok:
            notes.append('speed separation / zero band not achievable in the null space')
        return u, _NO_STATE, self._reports.build(
            u=u, torque_B=torque_B, achieved=-(self.array.W @ u), ff=ff,
            sat=self._reports.saturation(u, h_meas, blocked), u_ns=u_ns, ns_scale=ns_scale,
            speeds=speeds, h_meas=h_meas, fresh=fresh, sep_ok=sep_ok, k_used=k_used,
            mode=mode, notes=notes, lost_axes=sub.lost_axes, h_cmd=None)

    def _speeds(self, inputs: StepInputs, notes: List[str]
                ) -> Tuple[Optional[np.ndarray], bool]:
        """Check the measured speeds; return (speeds or None, whether they are fresh)."""
        s = self.settings
        if inputs.wheel_speeds is None:
            return None, False
        speeds = np.asarray(inputs.wheel_speeds, dtype=float).reshape(-1)
        if speeds.shape != (self.n,) or not np.isfinite(speeds).all():
            raise StepInputError(f'wheel_speeds must be {self.n} finite values [rad/s], '
                                 f'got {speeds.tolist()}')
        with np.errstate(over='ignore'):
            h = np.abs(self.inertia * speeds)
        if not (h <= LIMIT_MAX).all():
            raise StepInputError(f'wheel_speeds imply wheel momenta above {LIMIT_MAX:g} N m s '
                                 f'(not a wheel), got {speeds.tolist()} [rad/s]')
        fresh = inputs.tach_age <= s.tach_timeout
        if not fresh:
            notes.append(f'tach data stale ({inputs.tach_age:.3g} s > {s.tach_timeout} s): '
                         f'null-space feedback off')
        return speeds, fresh

    def _torque_once(self, sub: _Subset, torque_B, h_meas, fresh, speeds):
        """Feed-forward over the usable wheels plus the null-space feedback that fits."""
        n = self.n
        u = np.zeros(n)
        if sub.sub is None:
            return u, None, np.zeros(n), 0.0, (True, 0.0)
        vals, util, pair, env = sub.feedforward(-torque_B)
        u[sub.idx] = vals
        u_ns = np.zeros(n)
        scale = 0.0
        target_info = (True, 0.0)
        st = self.settings
        if fresh and h_meas is not None and sub.ns.dim and st.null_gain > 0:
            target, target_info = sub.ns.target(h_meas, speeds)
            u_ns = st.null_gain * (sub.ns.projector @ (target - h_meas))
            if st.zero_band_mode == 'cross' and st.zero_speed_band > 0:
                u_ns = sub.ns.cross_boost(u_ns, speeds, target)
            total = u + u_ns
            if (np.abs(total) <= self.array.tau_max).all():
                scale, u = 1.0, total
            else:
                scale = headroom_scale(u, u_ns, self.array.tau_max)
                u = u + scale * u_ns
                u_ns = scale * u_ns
        return u, (util, pair, env), u_ns, scale, target_info

    def _outward_at_limit(self, u, h_meas, sub: _Subset) -> FrozenSet[int]:
        """Usable wheels at h_max that the torque would drive further out."""
        if h_meas is None:
            return frozenset()
        out = (np.abs(h_meas) >= self._h_sat) & sub.usable & (u * h_meas > 0.0)
        if not out.any():
            return frozenset()
        return frozenset(int(k) for k in np.nonzero(out)[0])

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
            if peak > inputs.dt:
                u = self.array.tau_max * np.clip(frac / peak, -1.0, 1.0)
                notes.append('momentum rate above the torque limits: torque scaled back')
            else:
                u = diff / inputs.dt
        achieved = -(self.array.W @ u)
        report = self._reports.build(
            u=u, torque_B=achieved, achieved=achieved, ff=None,
            sat=self._reports.saturation(u, h_meas, frozenset()), u_ns=np.zeros(n),
            ns_scale=0.0, speeds=None if h_meas is None else h_meas / self.inertia,
            h_meas=h_meas, fresh=fresh, sep_ok=True, k_used=0.0, mode='momentum',
            notes=notes, lost_axes=sub.lost_axes, h_cmd=h_cmd, momentum_utilization=util_m)
        return u, StepState(momentum_command=h_cmd), report
