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

from dataclasses import dataclass, field, replace
import math
from typing import Dict, FrozenSet, Optional, Sequence, Tuple

import numpy as np

from rw_allocator.allocation.laws import allocator, SATURATION_TOL
from rw_allocator.allocation.qp import least_distance
from rw_allocator.geometry.linalg import null_space
from rw_allocator.geometry.wheel_array import WheelArray

#: Saturation codes of :attr:`StepReport.saturation`.
SAT_NONE, SAT_TORQUE, SAT_MOMENTUM, SAT_DISABLED = 0, 1, 2, 3
SATURATION_NAMES = ('none', 'torque_limit', 'momentum_limit', 'disabled')

#: Above this magnitude [N m] a torque command is distributed by its direction alone.
HUGE = 1e100

#: Margin of the separation targets beyond min_speed_separation and zero_speed_band.
TARGET_MARGIN = 0.05

#: Blend factors tried, smallest first, when the null-space shift cannot separate the speeds.
BLEND_STEPS = tuple(np.round(np.linspace(0.05, 1.0, 20), 2))


class StepInputError(ValueError):
    """An input of the step has the wrong shape or a non-finite value."""


@dataclass(frozen=True)
class StepSettings:
    """Constants of the allocation step, one per parameter of the node."""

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

    def __post_init__(self):
        """Validate every field and report all that are wrong at once."""
        reasons = []
        if self.law not in ('linf', 'l2', 'blend'):
            reasons.append(f"law must be 'linf', 'l2' or 'blend', got {self.law!r}")
        for name, lo, hi in (('blend_k', 0.0, 1.0), ('null_gain', 0.0, math.inf),
                             ('momentum_limit_margin', 0.0, 0.5),
                             ('min_speed_separation', 0.0, math.inf),
                             ('zero_speed_band', 0.0, math.inf),
                             ('tach_timeout', 0.0, math.inf)):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and lo <= val <= hi):
                reasons.append(f'{name} must be a finite number in [{lo}, {hi}], got {val!r}')
        if self.zero_band_mode not in ('avoid', 'cross'):
            reasons.append(f"zero_band_mode must be 'avoid' or 'cross', got "
                           f'{self.zero_band_mode!r}')
        if self.momentum_torque not in ('derivative', 'none'):
            reasons.append(f"momentum_torque must be 'derivative' or 'none', got "
                           f'{self.momentum_torque!r}')
        if reasons:
            raise ValueError('invalid step settings: ' + '; '.join(reasons))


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


@dataclass(slots=True)
class StepReport:
    """
    Everything one tick did and could not do (all per-wheel arrays in configured order).

    Treat as read-only (a plain slotted dataclass: it is built on every tick).
    """

    wheel_torques: np.ndarray             #: motor torque commands u [N m], (n,)
    momentum_commands: Optional[np.ndarray]   #: wheel momentum commands [N m s] (momentum mode)
    speed_commands: Optional[np.ndarray]      #: wheel speed commands h / J [rad/s]
    torque_B: np.ndarray                  #: commanded body torque [N m]
    achieved_torque_B: np.ndarray         #: -W u [N m]
    unallocated_torque_B: np.ndarray      #: torque_B - achieved_torque_B [N m]
    torque_utilization: float             #: torque-envelope fraction of the command
    momentum_utilization: float           #: momentum-envelope fraction of the wheels' momentum
    active_facet: Tuple[int, int]         #: torque facet pair (0-based), (-1, -1) if none
    saturation: np.ndarray                #: per wheel SAT_* code
    null_space_torque: np.ndarray         #: feedback torque, in null(W) [N m], (n,)
    null_space_scale: float               #: factor applied to the feedback for torque limits
    min_speed_separation: float           #: smallest |speed_i - speed_j|, enabled [rad/s]
    wheels_in_zero_band: Tuple[int, ...]  #: enabled wheels with |speed| < zero_speed_band
    separation_ok: bool                   #: the momentum target met separation and band
    blend_k_used: float                   #: blend factor the target needed (0: pure L-inf)
    time_to_saturation: float             #: shortest time for a wheel to reach h_max [s]
    tach_fresh: bool                      #: wheel speeds were used
    lost_axes: np.ndarray                 #: body axes the enabled wheels cannot act on
    mode: str                             #: 'torque', 'momentum' or 'idle'
    notes: Tuple[str, ...] = field(default=())   #: human-readable warnings

    @property
    def torque_margin(self) -> float:
        """Distance to the torque-envelope edge along the command, 1 - utilization."""
        return 1.0 - self.torque_utilization

    @property
    def momentum_margin(self) -> float:
        """Distance to the momentum-envelope edge, 1 - utilization."""
        return 1.0 - self.momentum_utilization


class _Subset:
    """Configure-time products for one set of usable wheels."""

    def __init__(self, array: WheelArray, usable: np.ndarray, law: str, blend_k: float):
        n = array.n
        self.usable = usable
        idx = np.nonzero(usable)[0]
        self.idx = idx
        self.sub = array.subset(idx, allow_rank_deficient=True) if idx.size else None
        self.null = np.zeros((n, 0))
        self.spread = np.zeros(idx.size)
        self.lost_axes = np.eye(3)
        if self.sub is None:
            return
        self.torque = allocator(self.sub, law, 'torque', blend_k)
        self.torque_linf = allocator(self.sub, 'linf', 'torque')
        self.momentum = allocator(self.sub, 'linf', 'momentum')
        self.momentum_l2 = allocator(self.sub, 'l2', 'momentum')
        #: the law's own momentum distribution, the target of the feedback (Eq. 15, 21, 46)
        self.momentum_law = allocator(self.sub, law, 'momentum', blend_k)
        self.lost_axes = self.torque.lost_axes
        ns = null_space(self.sub.W)
        self.null = np.zeros((n, ns.shape[1]))
        self.null[idx] = ns
        self.null_projector = self.null @ self.null.T       # (n, n)
        self.spread = _spread_vector(ns)
        self.all_usable = bool(usable.all())
        # the L-inf feed-forward of a rank-3 array of parallelogram facets, unpacked: one
        # argmax over [w; -w] and one W*_ij (limits folded in) per tick
        self.fast = None
        direct = getattr(self.torque, '_direct', None)
        if law == 'linf' and direct is not None:
            self.fast = (self.torque.level._w2, direct, self.torque.level.w.shape[0],
                         self.torque._pairs)

    def feedforward(self, c: np.ndarray) -> Tuple[np.ndarray, float, Tuple[int, int]]:
        """
        Distribute ``c = W u`` over the usable wheels, scaled back along c outside the envelope.

        :param c: W-space torque [N m], (3,)
        :return: (usable wheels' torques, utilization of c, active facet pair as global
            wheel indices or (-1, -1))
        """
        big = float(np.abs(c).max())
        if big > HUGE:
            # far outside any envelope: distribute the direction (no overflow), report the size
            vals, t, pair = self.feedforward(c / big)     # scaled back to the envelope
            if t <= 1.0:
                vals = vals / t if t > 0.0 else vals       # the boundary along c
            return vals, t * big, pair
        if self.fast is not None:
            w2, direct, n_f, pairs = self.fast
            f2 = int(w2.dot(c).argmax())
            t = float(w2[f2].dot(c))
            vals = direct[f2].dot(c)
            if t > 1.0:
                vals = vals / t
            i, j = pairs[f2] if f2 < n_f else pairs[f2 - n_f][::-1]
        else:
            res = self.torque.allocate(c, saturate=True)
            vals, t = res.values, res.utilization
            i, j = res.facet_pair
        pair = (int(self.idx[i]), int(self.idx[j])) if i >= 0 else (-1, -1)
        return vals, t, pair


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
        j = np.asarray(inertia, dtype=float).reshape(-1)
        if j.size == 1:
            j = np.full(n, float(j[0]))
        if j.size != n or not np.all(np.isfinite(j)) or np.any(j <= 0):
            raise ValueError(f'inertia must be 1 or {n} finite values > 0 [kg m^2], got {j}')
        en = np.ones(n, dtype=bool) if enabled is None else np.asarray(enabled, dtype=bool)
        if en.shape != (n,):
            raise ValueError(f'enabled must have {n} values, got {en.size}')
        self.array = array
        self.inertia = j
        self.enabled = en
        self.settings = settings
        self._enabled_idx = np.nonzero(en)[0]
        self._tau_sat = array.tau_max * (1.0 - SATURATION_TOL)
        self._h_sat = array.h_max * (1.0 - max(settings.momentum_limit_margin, SATURATION_TOL))
        self._subsets: Dict[FrozenSet[int], _Subset] = {}
        self.base = self._subset(frozenset())
        self.lost_axes = self.base.lost_axes

    @property
    def n(self) -> int:
        """Return the number of configured wheels."""
        return self.array.n

    def null_space_basis(self) -> np.ndarray:
        """
        Orthonormal basis of the null space of the enabled wheels, embedded in all n wheels.

        :return: (n, m) with ``W @ N = 0``, zero rows for disabled wheels
        """
        return self.base.null

    def _subset(self, blocked: FrozenSet[int]) -> _Subset:
        if blocked not in self._subsets:
            usable = self.enabled.copy()
            usable[list(blocked)] = False
            self._subsets[blocked] = _Subset(self.array, usable, self.settings.law,
                                             self.settings.blend_k)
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
        s = self.settings
        n = self.n
        notes = []
        speeds = None
        fresh = (inputs.wheel_speeds is not None and inputs.tach_age <= s.tach_timeout)
        if inputs.wheel_speeds is not None:
            speeds = np.asarray(inputs.wheel_speeds, dtype=float).reshape(-1)
            if speeds.shape != (n,) or not np.isfinite(speeds).all():
                raise StepInputError(f'wheel_speeds must be {n} finite values [rad/s], '
                                     f'got {speeds.tolist()}')
        if inputs.wheel_speeds is not None and not fresh:
            notes.append(f'tach data stale ({inputs.tach_age:.3g} s > {s.tach_timeout} s): '
                         f'null-space feedback off')
        h_meas = self.inertia * speeds if speeds is not None else None
        if inputs.momentum_B is not None:
            return self._momentum_step(inputs, state, h_meas, fresh, notes)
        torque_B = np.zeros(3) if inputs.torque_B is None else np.asarray(
            inputs.torque_B, dtype=float)
        mode = 'idle' if inputs.torque_B is None else 'torque'
        blocked: FrozenSet[int] = frozenset()
        for _ in range(n + 1):
            sub = self._subset(blocked)
            u, ff, u_ns, ns_scale, target_info = self._torque_once(
                sub, torque_B, h_meas, fresh, speeds)
            newly = self._outward_at_limit(u, h_meas, sub)
            if not newly:
                break
            blocked = blocked | newly
        achieved = -(self.array.W @ u)
        sat = self._saturation(u, h_meas, blocked)
        if blocked:
            notes.append(f'wheel(s) {sorted(blocked)} at momentum limit: held, torque that '
                         f'needs them is unallocated')
        sep_ok, k_used = target_info
        if not sep_ok:
            notes.append('speed separation / zero band not achievable in the null space')
        return u, _NO_STATE, self._report(
            u=u, torque_B=torque_B, achieved=achieved, ff=ff, sat=sat, u_ns=u_ns,
            ns_scale=ns_scale, speeds=speeds, h_meas=h_meas, fresh=fresh, sep_ok=sep_ok,
            k_used=k_used, mode=mode, notes=notes, sub=sub, h_cmd=None)

    def _torque_once(self, sub: _Subset, torque_B, h_meas, fresh, speeds):
        n = self.n
        u = np.zeros(n)
        if sub.sub is None:
            return u, None, np.zeros(n), 0.0, (True, 0.0)
        vals, util, pair = sub.feedforward(-torque_B)
        ff = (util, pair)
        u[sub.idx] = vals
        u_ns = np.zeros(n)
        scale = 0.0
        target_info = (True, 0.0)
        if fresh and h_meas is not None and sub.null.shape[1] and self.settings.null_gain > 0:
            target, target_info = self.momentum_target(h_meas, sub, speeds)
            u_ns = self.settings.null_gain * (sub.null_projector @ (target - h_meas))
            if self.settings.zero_band_mode == 'cross' and self.settings.zero_speed_band > 0:
                u_ns = self._cross_boost(u_ns, speeds, target, sub, u)
            total = u + u_ns
            if (np.abs(total) <= self.array.tau_max).all():
                scale, u = 1.0, total
            else:
                scale = _headroom_scale(u, u_ns, self.array.tau_max)
                u = u + scale * u_ns
                u_ns = scale * u_ns
        return u, ff, u_ns, scale, target_info

    def momentum_target(self, h_meas: np.ndarray, sub: Optional[_Subset] = None,
                        speeds: Optional[np.ndarray] = None) -> Tuple[np.ndarray, Tuple]:
        """
        Wheel momentum the feedback drives toward: the law's distribution of their own total.

        The distribution of ``H = W h_meas`` over the usable wheels by the configured law (L-inf
        Eq. 15, L2 Eq. 21 or the blend Eq. 46, so that a torque law and its momentum target
        agree) is shifted in null(W) to keep the speeds ``min_speed_separation`` apart and out
        of ``zero_speed_band`` (never past h_max); where no shift works, the smallest blend
        factor k of Eq. 46 that is separated by itself is used.

        :param h_meas: measured wheel momenta [N m s], (n,)
        :param sub: usable-wheel products (default: the enabled wheels)
        :param speeds: measured speeds [rad/s] (they order the wheels for separation)
        :return: (target (n,) [N m s], (separation achieved, blend k used))
        """
        sub = sub or self.base
        n = self.n
        target = h_meas.copy()
        if sub.sub is None:
            return target, (True, 0.0)
        H = sub.sub.W @ h_meas[sub.idx]
        h_linf = sub.momentum_law.values(H)
        need = self.settings.min_speed_separation > 0 or (
            self.settings.zero_speed_band > 0 and self.settings.zero_band_mode == 'avoid')
        base = np.zeros(n)
        base[sub.idx] = h_linf
        if not need:
            return (base if sub.all_usable else np.where(sub.usable, base, h_meas)), (True, 0.0)
        ref = speeds if speeds is not None else h_meas / self.inertia
        cand, ok = self._separate(base, sub, ref)
        k_used = 0.0
        if not ok:
            # the paper's fallback (Sec. V): the smallest blend factor k of Eq. 46 whose
            # distribution is separated by itself (it may reorder the wheels)
            h_l2 = np.zeros(n)
            h_l2[sub.idx] = sub.momentum_l2.values(H)
            cand = base
            for k in BLEND_STEPS:
                blend = (1.0 - k) * base + k * h_l2
                if self._separated(blend, sub):
                    cand, ok, k_used = blend, True, float(k)
                    break
        return np.where(sub.usable, cand, h_meas), (ok, k_used)

    def _separate(self, h0: np.ndarray, sub: _Subset, ref: np.ndarray):
        """
        Smallest null-space shift of h0 that separates the speeds (Sec. V).

        With the order and signs of the wheel speeds fixed, "any two speeds at least
        ``min_speed_separation`` apart", "every ``|speed| >= zero_speed_band``" and
        "``|h| <= h_max``" are half-spaces in the null-space coordinates ``a``, and the
        minimum-norm ``a`` is a least-distance problem, solved exactly by one small NNLS
        (Lawson-Hanson). The order and signs tried, first feasible wins: those of the measured
        speeds (continuity: no wheel has to overtake another), those of the unshifted target,
        and those of the subset's spread vector (always realizable in the null space, the
        resting pattern when the wheels are near rest and nearly equal).

        :return: (shifted momenta (n,), whether every constraint is met)
        """
        if sub.null.shape[1] == 0:
            return h0, False
        idx = sub.idx
        J = self.inertia[idx]
        st = self.settings
        scale = max(1.0, st.min_speed_separation, st.zero_speed_band)
        tie = sub.spread / J * 1e-6 * scale
        keys = (ref[idx] + tie, h0[idx] / J + tie, sub.spread / J * scale + 1e-9 * ref[idx])
        for key in keys:
            h, ok = self._separate_ordered(h0, sub, key)
            if ok:
                return h, True
        return h0, False

    def _separate_ordered(self, h0: np.ndarray, sub: _Subset, key: np.ndarray):
        """Solve the separation problem for the order and signs of ``key`` (usable wheels)."""
        st = self.settings
        idx = sub.idx
        J = self.inertia[idx]
        N = sub.null[idx] / J[:, None]                        # d(speed)/da, (p, m)
        w0 = h0[idx] / J
        order = np.argsort(key, kind='stable')
        rows = []
        rhs = []
        # aim a little beyond the limits, so that a proportional loop that settles short of
        # its target (friction) still keeps them
        sep = st.min_speed_separation * (1.0 + TARGET_MARGIN)
        band = st.zero_speed_band * (1.0 + TARGET_MARGIN)
        if st.min_speed_separation > 0 and idx.size > 1:
            lo, hi = order[:-1], order[1:]
            rows.append(N[hi] - N[lo])
            rhs.append(sep - (w0[hi] - w0[lo]))
        if st.zero_speed_band > 0 and st.zero_band_mode == 'avoid':
            sgn = np.where(key >= 0, 1.0, -1.0)
            rows.append(sgn[:, None] * N)
            rhs.append(band - sgn * w0)
        hmax = self.array.h_max[idx]
        Nh = sub.null[idx]
        rows += [-Nh, Nh]
        rhs += [h0[idx] - hmax, -hmax - h0[idx]]
        a, ok = least_distance(np.vstack(rows), np.concatenate(rhs))
        h = h0.copy()
        if ok:
            h[idx] = h0[idx] + sub.null[idx] @ a
        return h, ok

    def _separated(self, h: np.ndarray, sub: _Subset) -> bool:
        """Check separation, zero band and momentum limits of a distribution (any order)."""
        st = self.settings
        idx = sub.idx
        w = h[idx] / self.inertia[idx]
        if np.any(np.abs(h[idx]) > self.array.h_max[idx] * (1.0 + 1e-12)):
            return False
        if idx.size > 1 and np.min(np.diff(np.sort(w))) < st.min_speed_separation:
            return False
        if st.zero_band_mode == 'avoid' and np.any(np.abs(w) < st.zero_speed_band):
            return False
        return True

    def _cross_boost(self, u_ns, speeds, target, sub, u_ff):
        """
        Drive wheels through the zero band with full null-space authority.

        Only a wheel that is inside the band and whose target lies outside it is pushed, toward
        its target's side of zero; a target inside the band gets the plain feedback (no limit
        cycle around a target that is itself in the band).
        """
        band = self.settings.zero_speed_band
        idx = sub.idx
        w_t = target[idx] / self.inertia[idx]
        push = idx[(np.abs(speeds[idx]) < band) & (np.abs(w_t) >= band)]
        if push.size == 0:
            return u_ns
        boost = np.zeros(self.n)
        boost[push] = np.sign(target[push]) * self.array.tau_max[push]
        dn = sub.null_projector @ boost
        peak = float((np.abs(dn) / self.array.tau_max).max())
        return u_ns + dn / peak if peak > 0 else u_ns

    def _outward_at_limit(self, u, h_meas, sub: _Subset) -> FrozenSet[int]:
        """Usable wheels at h_max that the torque would drive further out."""
        if h_meas is None:
            return frozenset()
        out = (np.abs(h_meas) >= self._h_sat) & sub.usable & (u * h_meas > 0.0)
        if not out.any():
            return frozenset()
        return frozenset(int(k) for k in np.nonzero(out)[0])

    def _saturation(self, u, h_meas, blocked) -> np.ndarray:
        sat = np.where(np.abs(u) >= self._tau_sat, SAT_TORQUE, SAT_NONE)
        if h_meas is not None:
            sat[np.abs(h_meas) >= self._h_sat] = SAT_MOMENTUM
        if blocked:
            sat[list(blocked)] = SAT_MOMENTUM
        sat[~self.enabled] = SAT_DISABLED
        return sat

    # ------------------------------------------------------------------ momentum mode
    def _momentum_step(self, inputs: StepInputs, state: StepState, h_meas, fresh, notes):
        """Momentum law: L-inf of the commanded momentum (Eq. 15), torque as its rate."""
        n = self.n
        sub = self.base
        H_cmd = np.asarray(inputs.momentum_B, dtype=float)
        h_cmd = np.zeros(n)
        util_m = math.inf
        if sub.sub is not None:
            res = sub.momentum.allocate(H_cmd, saturate=True)
            h_cmd[sub.idx] = res.values
            util_m = res.utilization
            if res.utilization > 1.0:
                notes.append(f'momentum command outside the envelope ({res.utilization:.3f}): '
                             f'scaled back along its direction')
        u = np.zeros(n)
        if self.settings.momentum_torque == 'derivative' and inputs.dt > 0:
            prev = state.momentum_command
            if prev is None:
                prev = h_meas if (fresh and h_meas is not None) else h_cmd
            u = (h_cmd - prev) / inputs.dt
            u[~sub.usable] = 0.0
            peak = np.max(np.abs(u) / self.array.tau_max)
            if peak > 1.0:
                u = u / peak        # rate-limited along the same wheel-space direction
                notes.append('momentum rate above the torque limits: torque scaled back')
        achieved = -(self.array.W @ u)
        report = self._report(
            u=u, torque_B=achieved, achieved=achieved, ff=None,
            sat=self._saturation(u, h_meas, frozenset()), u_ns=np.zeros(n), ns_scale=0.0,
            speeds=None if h_meas is None else h_meas / self.inertia, h_meas=h_meas,
            fresh=fresh, sep_ok=True, k_used=0.0, mode='momentum', notes=notes, sub=sub,
            h_cmd=h_cmd)
        report = replace(report, momentum_utilization=float(util_m))
        return u, StepState(momentum_command=h_cmd), report

    # ------------------------------------------------------------------ report
    def _report(self, *, u, torque_B, achieved, ff, sat, u_ns, ns_scale, speeds, h_meas,
                fresh, sep_ok, k_used, mode, notes, sub: _Subset, h_cmd) -> StepReport:
        en = self._enabled_idx
        sep = math.inf
        zero: Tuple[int, ...] = ()
        if speeds is not None and en.size:
            w = np.sort(speeds if en.size == self.n else speeds[en])
            if w.size > 1:
                sep = float((w[1:] - w[:-1]).min())
            band = self.settings.zero_speed_band
            if band > 0.0:
                zero = tuple(int(k) for k in en[np.abs(speeds[en]) < band])
        mom_util = math.nan
        if h_meas is not None and self.base.sub is not None:
            H = self.base.sub.W.dot(h_meas[self.base.idx])
            mom_util = float(np.abs(self.base.momentum.level.w.dot(H)).max())
        ttl = math.inf
        if h_meas is not None:
            outward = (u * h_meas > 0.0) & self.enabled
            if outward.any():
                room = np.maximum(self.array.h_max - np.abs(h_meas), 0.0)
                ttl = float((room[outward] / np.abs(u[outward])).min())
        facet = (-1, -1)
        util_t = 0.0
        if ff is not None:
            util_t, facet = ff
        return StepReport(
            wheel_torques=u, momentum_commands=h_cmd,
            speed_commands=None if h_cmd is None else h_cmd / self.inertia,
            torque_B=torque_B, achieved_torque_B=achieved,
            unallocated_torque_B=torque_B - achieved, torque_utilization=util_t,
            momentum_utilization=mom_util, active_facet=facet, saturation=sat,
            null_space_torque=u_ns, null_space_scale=float(ns_scale),
            min_speed_separation=sep, wheels_in_zero_band=zero, separation_ok=bool(sep_ok),
            blend_k_used=float(k_used), time_to_saturation=ttl, tach_fresh=bool(fresh),
            lost_axes=sub.lost_axes, mode=mode, notes=tuple(notes))


def _headroom_scale(base: np.ndarray, delta: np.ndarray, limit: np.ndarray) -> float:
    """
    Largest s in [0, 1] with ``|base + s delta| <= limit`` wherever ``|base| <= limit``.

    :param base: (n,) values already within their limits
    :param delta: (n,) the step to add
    :param limit: (n,) positive limits
    :return: s
    """
    room = np.where(delta > 0.0, np.maximum(limit - base, 0.0),
                    np.minimum(-limit - base, 0.0))
    ratio = np.full(delta.shape, np.inf)
    np.divide(room, delta, out=ratio, where=delta != 0.0)
    return float(min(1.0, max(0.0, ratio.min())))


def _spread_vector(null: np.ndarray, samples: int = 4096) -> np.ndarray:
    """
    Find a unit null-space vector whose entries are far from zero and from each other.

    Used only to break ties in wheel order and sign (e.g. every wheel at rest), so that the
    separation problem is feasible and the same at every tick. Configure time, seeded.

    :param null: orthonormal null-space basis of the usable wheels, (p, m)
    :param samples: random unit directions tried
    :return: (p,)
    """
    p, m = null.shape
    if m == 0:
        return np.zeros(p)
    rng = np.random.default_rng(20260)
    coef = rng.normal(size=(samples, m))
    coef /= np.linalg.norm(coef, axis=1, keepdims=True)
    z = coef @ null.T                                       # (samples, p)
    zs = np.sort(z, axis=1)
    gap = np.min(np.diff(zs, axis=1), axis=1) if p > 1 else np.full(samples, np.inf)
    score = np.minimum(gap, np.min(np.abs(z), axis=1))
    return z[int(np.argmax(score))]
