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
The null-space feedback of the allocation step (paper Sec. V): targets, separation, zero band.

:class:`NullSpace` holds the products of one set of usable wheels (built once per set):
the null-space basis of their distribution matrix, its projector, a spread vector for ties,
and the momentum laws whose distribution is the feedback target. Per tick it gives the target
wheel momenta (shifted in null(W) by a least-distance program to keep the speeds apart and
out of the zero-speed band) and the zero-band crossing boost. :func:`box_headroom_scale`
scales the feedback into the torque bounds left by the feed-forward.
"""

from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np

from rw_allocator.allocation.laws import allocator
from rw_allocator.allocation.qp import least_distance
from rw_allocator.geometry.linalg import null_space
from rw_allocator.geometry.wheel_array import WheelArray

#: Margin of the separation targets beyond min_speed_separation and zero_speed_band.
TARGET_MARGIN = 0.05

#: Relative tolerance (of the largest speed) of the separation and zero-band checks.
SEPARATION_TOL = 1e-9

#: Blend factors tried, smallest first, when the null-space shift cannot separate the speeds.
BLEND_STEPS = tuple(np.round(np.linspace(0.05, 1.0, 20), 2))


class NullSpace:
    """Null-space products and momentum targets of one set of usable wheels."""

    def __init__(self, array: WheelArray, idx: np.ndarray, sub: Optional[WheelArray],
                 inertia: np.ndarray, settings):
        """
        Build the products (configure time).

        :param array: every configured wheel
        :param idx: indices of the usable wheels (enabled, not held at a momentum limit)
        :param sub: the usable wheels as an array (``array.subset(idx)``), None if there are none
        :param inertia: wheel spin inertia J of every wheel [kg m^2], (n,)
        :param settings: the step's :class:`~rw_allocator.control.step.StepSettings`
        """
        n = array.n
        self.n = n
        self.idx = idx
        self.usable = np.zeros(n, dtype=bool)
        self.usable[idx] = True
        self.all_usable = bool(self.usable.all())
        self.h_max = array.h_max
        self.tau_max = array.tau_max
        self.inertia = inertia
        self.settings = settings
        self.sub = sub
        #: orthonormal basis of null(W) of the usable wheels, embedded in all n, (n, m)
        self.basis = np.zeros((n, 0))
        self.spread = np.zeros(idx.size)
        if sub is None:
            return
        #: the law's own momentum distribution, the target of the feedback (Eq. 15, 21, 46)
        self.momentum_law = allocator(sub, settings.law, 'momentum', settings.blend_k)
        self.momentum_l2 = allocator(sub, 'l2', 'momentum')
        ns = null_space(sub.W)
        self.basis = np.zeros((n, ns.shape[1]))
        self.basis[idx] = ns
        self.basis.setflags(write=False)
        #: projector onto null(W) of the usable wheels, (n, n)
        self.projector = self.basis @ self.basis.T
        self.spread = spread_vector(ns)

    @property
    def dim(self) -> int:
        """Return the dimension of the null space (0: no redundancy)."""
        return self.basis.shape[1]

    # ------------------------------------------------------------------ targets
    def target(self, h_meas: np.ndarray, speeds: Optional[np.ndarray] = None
               ) -> Tuple[np.ndarray, Tuple[bool, float]]:
        """
        Wheel momentum the feedback drives toward: the law's distribution of their own total.

        The distribution of ``H = W h_meas`` over the usable wheels by the configured law (L-inf
        Eq. 15, L2 Eq. 21 or the blend Eq. 46, so that a torque law and its momentum target
        agree) is shifted in null(W) to keep the speeds ``min_speed_separation`` apart and out
        of ``zero_speed_band`` (never past h_max); where no shift works, the smallest blend
        factor k of Eq. 46 that is separated by itself is used.

        :param h_meas: measured wheel momenta [N m s], (n,)
        :param speeds: measured speeds [rad/s] (they order the wheels for separation)
        :return: (target (n,) [N m s], (separation achieved, blend k used))
        """
        if self.sub is None:
            return h_meas.copy(), (True, 0.0)
        st = self.settings
        idx = self.idx
        need = st.min_speed_separation > 0 or (
            st.zero_speed_band > 0 and st.zero_band_mode == 'avoid')
        if self.all_usable:
            H = self.sub.W @ h_meas
            base = self.momentum_law.single(H)[0]
            if not need:
                return base, (True, 0.0)
        else:
            H = self.sub.W @ h_meas[idx]
            base = np.zeros(self.n)
            base[idx] = self.momentum_law.single(H)[0]
            if not need:
                return np.where(self.usable, base, h_meas), (True, 0.0)
        ref = speeds if speeds is not None else h_meas / self.inertia
        cand, ok = self._separate(base, ref)
        k_used = 0.0
        if not ok:
            # the paper's fallback (Sec. V): the smallest blend factor k of Eq. 46 whose
            # distribution is separated by itself (it may reorder the wheels)
            h_l2 = np.zeros(self.n)
            h_l2[idx] = self.momentum_l2.single(H)[0]
            cand = base
            for k in BLEND_STEPS:
                blend = (1.0 - k) * base + k * h_l2
                if self._separated(blend):
                    cand, ok, k_used = blend, True, float(k)
                    break
        return np.where(self.usable, cand, h_meas), (ok, k_used)

    def _separate(self, h0: np.ndarray, ref: np.ndarray) -> Tuple[np.ndarray, bool]:
        """
        Smallest null-space shift of h0 that separates the speeds (Sec. V).

        With the order and signs of the wheel speeds fixed, "any two speeds at least
        ``min_speed_separation`` apart", "every ``|speed| >= zero_speed_band``" and
        "``|h| <= h_max``" are half-spaces in the null-space coordinates ``a``, and the
        minimum-norm ``a`` is a least-distance problem, solved exactly by one small NNLS
        (Lawson-Hanson). The order and signs tried, first feasible wins: those of the measured
        speeds (continuity: no wheel has to overtake another), those of the unshifted target,
        and those of the spread vector (always realizable in the null space, the resting
        pattern when the wheels are near rest and nearly equal).

        :return: (shifted momenta (n,), whether every constraint is met)
        """
        if self.dim == 0:
            return h0, False
        idx = self.idx
        J = self.inertia[idx]
        st = self.settings
        if not self._reachable():
            return h0, False
        # the spread vector as a speed pattern of unit size: ties broken at 1e-6 of the
        # separation asked for, in rad/s at every scale of the wheels
        pattern = self.spread / J
        pattern = pattern / np.abs(pattern).max()
        speed = max(st.min_speed_separation, st.zero_speed_band)
        tie = pattern * (1e-6 * speed)
        keys = (ref[idx] + tie, h0[idx] / J + tie, pattern * speed + 1e-9 * ref[idx])
        for key in keys:
            h, ok = self._separate_ordered(h0, key)
            if ok and self._separated(h):
                return h, True
        return h0, False

    def _reachable(self) -> bool:
        """
        Tell whether the wheels' speed range can hold the separation and band at all.

        Every |speed| is at most h_max / J, so p wheels spaced ``min_speed_separation`` apart
        need ``(p - 1) sep <= 2 max(h_max / J)`` and the band ``zero_speed_band <= max(h_max /
        J)``. Settings beyond that (up to the float maximum) are refused here, before any
        product of them is formed.
        """
        st = self.settings
        idx = self.idx
        reach = float(np.max(self.h_max[idx] / self.inertia[idx]))
        band = st.zero_speed_band if st.zero_band_mode == 'avoid' else 0.0
        return band <= reach and st.min_speed_separation * 0.5 * (idx.size - 1) <= reach

    def _separate_ordered(self, h0: np.ndarray, key: np.ndarray) -> Tuple[np.ndarray, bool]:
        """Solve the separation problem for the order and signs of ``key`` (usable wheels)."""
        st = self.settings
        idx = self.idx
        J = self.inertia[idx]
        Nh = self.basis[idx]
        N = Nh / J[:, None]                                   # d(speed)/da, (p, m)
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
        hmax = self.h_max[idx]
        rows += [-Nh, Nh]
        rhs += [h0[idx] - hmax, -hmax - h0[idx]]
        a, ok = least_distance(np.vstack(rows), np.concatenate(rhs))
        h = h0.copy()
        if ok:
            # the LDP meets |h| <= h_max to LDP_TOL (relative), the check after it to 1e-12:
            # clip the rounding, so that the decision does not depend on the scale
            h[idx] = np.clip(h0[idx] + Nh @ a, -hmax, hmax)
        return h, ok

    def _separated(self, h: np.ndarray) -> bool:
        """
        Check separation, zero band and momentum limits of a distribution (any order).

        The momentum limits hold to 1e-12 relative; separation and band to
        :data:`SEPARATION_TOL` of the largest speed (a band or separation below the rounding
        of the speeds is met by any distribution, at every scale alike).
        """
        st = self.settings
        idx = self.idx
        w = h[idx] / self.inertia[idx]
        if np.any(np.abs(h[idx]) > self.h_max[idx] * (1.0 + 1e-12)):
            return False
        tol = SEPARATION_TOL * float(np.abs(w).max())
        if idx.size > 1 and np.min(np.diff(np.sort(w))) < st.min_speed_separation - tol:
            return False
        if st.zero_band_mode == 'avoid' and np.any(np.abs(w) < st.zero_speed_band - tol):
            return False
        return True

    # ------------------------------------------------------------------ zero band
    def cross_boost(self, u_ns: np.ndarray, speeds: np.ndarray,
                    target: np.ndarray) -> np.ndarray:
        """
        Drive wheels through the zero band with full null-space authority ('cross' mode).

        Only a wheel that is inside the band and whose target lies outside it is pushed, toward
        its target's side of zero; a target inside the band gets the plain feedback (no limit
        cycle around a target that is itself in the band).

        :param u_ns: the proportional null-space feedback [N m], (n,)
        :param speeds: measured speeds [rad/s], (n,)
        :param target: target momenta [N m s], (n,)
        :return: the feedback with the boost [N m], (n,), in null(W)
        """
        band = self.settings.zero_speed_band
        idx = self.idx
        w_t = target[idx] / self.inertia[idx]
        push = idx[(np.abs(speeds[idx]) < band) & (np.abs(w_t) >= band)]
        if push.size == 0:
            return u_ns
        boost = np.zeros(self.n)
        boost[push] = np.sign(target[push]) * self.tau_max[push]
        dn = self.projector @ boost
        peak = float((np.abs(dn) / self.tau_max).max())
        return u_ns + dn / peak if peak > 0 else u_ns


def box_fit_scale(base: Sequence[float], delta: Sequence[float], lower: Sequence[float],
                  upper: Sequence[float]) -> float:
    """
    Factor of ``delta`` that fits on top of ``base`` in a box: 1 if all of it does.

    :param base: (n,) values already within ``[lower, upper]``
    :param delta: (n,) the step to add
    :param lower: (n,) lower bounds (<= 0)
    :param upper: (n,) upper bounds (>= 0)
    :return: 1.0 when ``lower <= base + delta <= upper`` everywhere, else
        :func:`box_headroom_scale`
    """
    for b, d, lo, hi in zip(base, delta, lower, upper):
        if not lo <= b + d <= hi:
            return box_headroom_scale(base, delta, lower, upper)
    return 1.0


def box_headroom_scale(base: Sequence[float], delta: Sequence[float],
                       lower: Sequence[float], upper: Sequence[float]) -> float:
    """
    Largest s in [0, 1] with ``lower <= base + s delta <= upper`` where base is inside.

    Closed form: the smallest room-to-bound over step ratio of the wheels that move.

    :param base: (n,) values already within their bounds
    :param delta: (n,) the step to add
    :param lower: (n,) lower bounds
    :param upper: (n,) upper bounds
    :return: s
    """
    s = 1.0
    for b, d, lo, hi in zip(base, delta, lower, upper):
        if d > 0.0:
            r = max(hi - b, 0.0) / d
        elif d < 0.0:
            r = min(lo - b, 0.0) / d
        else:
            continue
        if r < s:
            s = r
    return max(0.0, s)                    # a ratio of -0.0 reads as 0.0


def spread_vector(null: np.ndarray, samples: int = 4096) -> np.ndarray:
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
