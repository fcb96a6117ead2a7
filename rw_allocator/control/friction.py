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
Wheel bearing friction: Basilisk's Coulomb, static (Stribeck) and viscous model.

``ReactionWheelStateEffector::updateContributions``
(``src/simulation/dynamics/reactionWheels/reactionWheelStateEffector.cpp``, AVSLab/basilisk)
computes, per wheel and at every integrator stage, with ``fC = fCoulomb``, ``fS = fStatic``,
``beta = betaStatic``, ``c = cViscous``, ``w_lc = omegaLimitCycle``::

    Stribeck branch:  f(W) = sqrt(2 e) (fS - fC) exp(-(W / beta)^2 / 2) W / (beta sqrt 2)
                             + fC tanh(10 W / beta) + c W
    plain branch:     f(W) = sign(W) fC + c W,     f(w_lc) = fC + c w_lc
    |W| < w_lc:       f(W) = f(w_lc) / w_lc * W     (a linear ramp through 0, no limit cycle)
    frictionTorque = -f(W)

The Stribeck term peaks at ``W = beta`` with ``fS - fC`` (so the total there is about
``fS``). Basilisk picks the branch with a flag kept between calls: it is set when
``|W| < 0.1 w_lc`` and ``beta > 0``, and stays set while ``beta > 0`` and the wheel is not
decelerating (``|sign(W) - sign(W - omegaBefore)| < 2``, ``omegaBefore`` the speed at the
last command update); otherwise it is cleared (until the wheel comes back near 0).
:meth:`FrictionModel.next_stribeck` is that flag update; :meth:`FrictionModel.torque` takes
the flags, or without them uses the Stribeck branch wherever ``beta > 0``. Far from zero speed
(``|W| >> beta``) both branches agree to ``fC (1 - tanh(10 |W| / beta))`` plus the vanishing
Stribeck term. ``beta = 0`` means no Stribeck term (Basilisk: ``betaStatic <= 0``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import List, Optional, Sequence, Union

import numpy as np

from rw_allocator.geometry.linalg import per_wheel

#: Basilisk's default ``omegaLimitCycle`` [rad/s] (simIncludeRW).
LIMIT_CYCLE_SPEED = 1e-4

_SQRT_E = math.sqrt(math.e)     # sqrt(2 e) / sqrt(2)

Index = Union[Sequence[int], np.ndarray]


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class FrictionModel:
    """Per-wheel friction coefficients in Basilisk's ReactionWheelStateEffector conventions."""

    coulomb: np.ndarray          #: (n,) fCoulomb [N m]
    static: np.ndarray           #: (n,) fStatic [N m] (peak at the Stribeck speed)
    stribeck_speed: np.ndarray   #: (n,) betaStatic [rad/s] (0 = no Stribeck term)
    viscous: np.ndarray          #: (n,) cViscous [N m s/rad]
    #: (n,) omegaLimitCycle [rad/s]: below it the friction is a linear ramp through 0
    limit_cycle_speed: Optional[np.ndarray] = field(default=None)

    def __post_init__(self):
        """Fill the limit-cycle speed with Basilisk's default when not given."""
        if self.limit_cycle_speed is None:
            object.__setattr__(self, 'limit_cycle_speed',
                               _frozen(np.full(self.coulomb.shape, LIMIT_CYCLE_SPEED)))

    @classmethod
    def of(cls, n: int, *, coulomb=0.0, static=0.0, stribeck_speed=0.0, viscous=0.0,
           limit_cycle_speed=LIMIT_CYCLE_SPEED) -> 'FrictionModel':
        """
        Build the friction of n wheels; each value is a scalar or n values, all >= 0.

        :param n: number of wheels
        :param coulomb: Coulomb friction fCoulomb [N m]
        :param static: static (breakaway) friction fStatic [N m], used with a Stribeck speed
        :param stribeck_speed: Stribeck speed betaStatic [rad/s] (0: no Stribeck term)
        :param viscous: viscous coefficient cViscous [N m s/rad]
        :param limit_cycle_speed: omegaLimitCycle [rad/s], > 0
        :return: the model (read-only arrays)
        :raises ValueError: naming every field that is wrong, with the values
        """
        reasons: List[str] = []
        vals = {name: per_wheel(value, n, name, unit, reasons, allow_zero=zero)
                for name, value, unit, zero in (
                    ('coulomb', coulomb, 'N m', True), ('static', static, 'N m', True),
                    ('stribeck_speed', stribeck_speed, 'rad/s', True),
                    ('viscous', viscous, 'N m s/rad', True),
                    ('limit_cycle_speed', limit_cycle_speed, 'rad/s', False))}
        if reasons:
            raise ValueError('invalid friction model: ' + '; '.join(reasons))
        return cls(**{k: _frozen(v) for k, v in vals.items()})

    @property
    def n(self) -> int:
        """Return the number of wheels."""
        return int(self.coulomb.shape[0])

    @property
    def active(self) -> bool:
        """Return whether any coefficient is non-zero."""
        return bool(np.any(self.coulomb) or np.any(self.viscous)
                    or np.any((self.static != 0.0) & (self.stribeck_speed > 0.0)))

    def subset(self, idx: Index) -> 'FrictionModel':
        """
        Return the model of some wheels, in the order given.

        :param idx: wheel indices (0-based)
        :return: the model of those wheels
        """
        i = np.asarray(idx, dtype=int)
        return FrictionModel(**{name: _frozen(getattr(self, name)[i].copy()) for name in (
            'coulomb', 'static', 'stribeck_speed', 'viscous', 'limit_cycle_speed')})

    def _force(self, w: np.ndarray, stribeck: np.ndarray) -> np.ndarray:
        """Basilisk's frictionForce (opposes nothing yet: the sign is +sign(w))."""
        if not stribeck.any():
            return np.sign(w) * self.coulomb + self.viscous * w
        beta = np.where(stribeck, self.stribeck_speed, 1.0)
        x = w / beta
        strib = (_SQRT_E * (self.static - self.coulomb) * np.exp(-0.5 * x * x) * x
                 + self.coulomb * np.tanh(10.0 * x))
        plain = np.sign(w) * self.coulomb
        return np.where(stribeck, strib, plain) + self.viscous * w

    def torque(self, speeds: np.ndarray, stribeck: Optional[np.ndarray] = None) -> np.ndarray:
        """
        Return the friction torque on each wheel (Basilisk's ``frictionTorque``).

        :param speeds: wheel speeds relative to the body Omega [rad/s], (n,)
        :param stribeck: per-wheel Stribeck-branch flags (:meth:`next_stribeck`); None: the
            Stribeck branch wherever ``stribeck_speed > 0`` (the stateless model)
        :return: friction torque on the wheel [N m], (n,), opposing Omega
        """
        w = np.asarray(speeds, dtype=float)
        has = self.stribeck_speed > 0.0
        use = has if stribeck is None else (np.asarray(stribeck, dtype=bool) & has)
        f = self._force(w, use)
        lc = self.limit_cycle_speed
        slow = np.abs(w) < lc
        if slow.any():
            f_lc = self._force(lc, use)
            f = np.where(slow, f_lc / lc * w, f)
        return -f

    def next_stribeck(self, stribeck: np.ndarray, speeds: np.ndarray,
                      speeds_before: np.ndarray) -> np.ndarray:
        """
        Update Basilisk's per-wheel Stribeck-branch flags (``frictionStribeck``).

        :param stribeck: the flags so far, (n,) bool (all False at the start)
        :param speeds: the current wheel speeds Omega [rad/s], (n,)
        :param speeds_before: the speeds at the last command update (omegaBefore) [rad/s]
        :return: the new flags, (n,) bool
        """
        has = self.stribeck_speed > 0.0
        on = np.asarray(stribeck, dtype=bool) | (
            (np.abs(speeds) < 0.1 * self.limit_cycle_speed) & has)
        accel = np.abs(np.sign(speeds) - np.sign(speeds - speeds_before)) < 2.0
        return on & accel & has


__all__ = ['FrictionModel', 'LIMIT_CYCLE_SPEED']
