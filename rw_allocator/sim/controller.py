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
The slew law of the closed-loop simulator and the capacities it is tuned from.

The slew law (:class:`SlewController`) is an eigen-axis, rate-limited PD. With the rotation
vector ``e`` of the attitude error and ``e_hat = e / |e|``::

    omega_ref = -e_hat min(k_p |e|, omega_max, sqrt(2 alpha_max |e|))
    torque_B  = I_B k_d (omega_ref - omega_B) + omega_B x (I_B omega_B + W h)

``k_d`` is large enough that the command leaves the torque envelope while the body
accelerates; the allocator then scales it back along its own direction, so the torque stays on
the eigen-axis at the edge of the envelope. ``omega_max`` and ``alpha_max`` come from the
capability of the allocation law along the slew axis: the wheels must absorb
``-I_B omega_B``, i.e. momentum along ``d = I_B e_hat``, so ``omega_max = momentum_margin *
C_H(d) / |d|`` and ``alpha_max = torque_margin * C_tau(d) / |d|``, where ``C`` is the law's
capacity (``Envelope.capacity`` for L-inf, ``Envelope.l2_capacity`` for L2, the blend's own
peak for the blend). Each law thus runs the same controller at its own capability; the
``sqrt`` braking curve decelerates at ``alpha_max`` (less than the law can give, so the PD has
room to track), and ``k_p |e|`` takes over near the target. The limits follow the current
error axis and the usable wheels (the controller is rebuilt with the allocator after a
failure); momentum the wheels already hold (a coasting failed wheel) is not subtracted. The
``W h`` of the gyroscopic term comes from the tachometers, ``h = J (Omega + w . omega_B)``.
PD without integral: a constant disturbance or wheel drag leaves a steady attitude offset
``tau / (I k_p k_d)``.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Dict, Optional, Tuple

import numpy as np

from rw_allocator.allocation.envelope import Envelope
from rw_allocator.allocation.laws import allocator
from rw_allocator.geometry.wheel_array import WheelArray
from rw_allocator.sim.dynamics import attitude_error, cross


def law_capacity(array: WheelArray, law: str, kind: str, direction: np.ndarray,
                 blend_k: float = 0.0, envelope: Optional[Envelope] = None) -> float:
    """
    Largest magnitude an allocation law reaches along a direction.

    L-inf: :meth:`Envelope.capacity`; L2: :meth:`Envelope.l2_capacity`; blend: the point where
    the blend's largest wheel fraction reaches 1. Rank-deficient arrays (wheels failed) use
    the allocator itself; a direction they cannot act along has capacity 0.

    :param array: the usable wheels
    :param law: ``'linf'``, ``'l2'`` or ``'blend'``
    :param kind: ``'momentum'`` [N m s] or ``'torque'`` [N m]
    :param direction: any non-zero (3,)
    :param blend_k: blend factor for ``law='blend'``
    :param envelope: ``Envelope(array, kind)`` if the caller keeps one (built here if not)
    :return: capacity [N m s] or [N m]
    """
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    if array.rank == 3 and law in ('linf', 'l2'):
        env = envelope if envelope is not None else Envelope(array, kind)
        return float(env.capacity(d) if law == 'linf' else env.l2_capacity(d))
    res = allocator(array, law, kind, blend_k).allocate(d)
    if np.linalg.norm(res.unallocated) > 1e-9 or res.peak_fraction <= 0:
        return 0.0
    return float(1.0 / res.peak_fraction)


@dataclass(frozen=True)
class SlewGains:
    """Gains and margins of the eigen-axis slew law (see the module docstring)."""

    k_p: float = 0.2               #: attitude gain near the target [1/s]
    k_d: float = 1.0               #: rate gain [1/s]
    momentum_margin: float = 0.9   #: fraction of the law's momentum capacity for omega_max
    torque_margin: float = 0.6     #: fraction of the law's torque capacity for braking
    braking: bool = True           #: use the sqrt braking curve (False: sat(k_p e) only)

    def __post_init__(self):
        """Validate the gains."""
        reasons = []
        for name in ('k_p', 'k_d'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                reasons.append(f'{name} must be finite and > 0 [1/s], got {v!r}')
        for name in ('momentum_margin', 'torque_margin'):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 < v <= 1):
                reasons.append(f'{name} must be in (0, 1], got {v!r}')
        if reasons:
            raise ValueError('invalid slew gains: ' + '; '.join(reasons))


class SlewController:
    """Eigen-axis, rate-limited PD attitude controller producing ``torque_B`` commands."""

    def __init__(self, inertia_B: np.ndarray, target_q: np.ndarray, array: WheelArray,
                 law: str = 'linf', blend_k: float = 0.0, gains: SlewGains = SlewGains()):
        """
        Build the controller for one set of usable wheels and one allocation law.

        :param inertia_B: spacecraft inertia [kg m^2], (3, 3)
        :param target_q: target attitude, body to inertial [x, y, z, w]
        :param array: the usable (enabled) wheels: their capability sets the limits
        :param law: allocation law whose capacity sets omega_max and alpha_max
        :param blend_k: blend factor for ``law='blend'``
        :param gains: gains and margins
        """
        self.inertia_B = np.asarray(inertia_B, dtype=float)
        self.target_q = np.asarray(target_q, dtype=float) / np.linalg.norm(target_q)
        self.array = array
        self.law = law
        self.blend_k = blend_k
        self.gains = gains
        self._cache: Dict[Tuple[float, ...], Tuple[float, float]] = {}
        #: the envelopes of the capacities (direction-free), built once: with tachometer
        #: noise the error axis, hence the cache key, changes every tick
        self._envelopes: Dict[str, Optional[Envelope]] = {
            kind: Envelope(array, kind) if array.rank == 3 and law in ('linf', 'l2') else None
            for kind in ('momentum', 'torque')}

    def limits(self, axis_B: np.ndarray) -> Tuple[float, float]:
        """
        Rate and acceleration limits along a slew axis.

        :param axis_B: slew axis (any length), body frame
        :return: (omega_max [rad/s], alpha_max [rad/s^2])
        """
        e_hat = np.asarray(axis_B, dtype=float)
        e_hat = e_hat / np.linalg.norm(e_hat)
        key = tuple(np.round(e_hat, 9))
        if key not in self._cache:
            if len(self._cache) > 4096:         # a tumbling error axis: keep memory bounded
                self._cache.clear()
            d = self.inertia_B @ e_hat
            dn = float(np.linalg.norm(d))
            g = self.gains
            h_cap = law_capacity(self.array, self.law, 'momentum', d, self.blend_k,
                                 self._envelopes['momentum'])
            t_cap = law_capacity(self.array, self.law, 'torque', d, self.blend_k,
                                 self._envelopes['torque'])
            self._cache[key] = (g.momentum_margin * h_cap / dn, g.torque_margin * t_cap / dn)
        return self._cache[key]

    def command(self, q: np.ndarray, omega_B: np.ndarray,
                momentum_B: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Compute the body torque command of one tick.

        :param q: attitude [x, y, z, w]
        :param omega_B: body rate [rad/s]
        :param momentum_B: total wheel momentum W h [N m s] (gyroscopic compensation)
        :return: (torque_B [N m], attitude error e [rad], omega_ref [rad/s])
        """
        g = self.gains
        e = attitude_error(q, self.target_q)
        mag = float(np.linalg.norm(e))
        omega_ref = np.zeros(3)
        if mag > 0.0:
            omega_max, alpha_max = self.limits(e)
            rate = min(g.k_p * mag, omega_max)
            if g.braking:
                rate = min(rate, math.sqrt(2.0 * alpha_max * mag))
            omega_ref = -rate * e / mag
        I_B = self.inertia_B
        torque_B = (I_B @ (g.k_d * (omega_ref - omega_B))
                    + cross(omega_B, I_B @ omega_B + momentum_B))
        return torque_B, e, omega_ref


__all__ = ['SlewController', 'SlewGains', 'law_capacity']
