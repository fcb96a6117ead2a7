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
Speed-, power- and momentum-dependent wheel torque limits (Basilisk's wheel model).

:func:`applied_torque` is the motor-torque limiting of Basilisk's
``ReactionWheelStateEffector::ConfigureRWRequests``
(``src/simulation/dynamics/reactionWheels/reactionWheelStateEffector.cpp``, AVSLab/basilisk),
in its order, per wheel, with the wheel speed ``Omega`` [rad/s] of the command update:

1. torque saturation: ``u_max > 0``: clip to ``[-u_max, u_max]``;
2. minimum torque: ``|u| < u_min`` gives 0 (a deadband);
3. power saturation: ``P_max > 0`` and ``|u Omega| >= P_max`` gives
   ``copysign(P_max / Omega, u)``, i.e. ``sign(u) P_max / |Omega|``;
4. speed saturation: ``Omega_max > 0``, ``|Omega| >= Omega_max`` and ``Omega u >= 0`` (the
   torque would speed the wheel up further) gives 0.

Basilisk holds the result (``u_current``) until the next command update; the wheel obeys
``Js dOmega/dt = u_current + frictionTorque - Js gs . domega_BN/dt`` (``computeDerivatives``).

:func:`torque_bounds` gives the per-tick box ``lo <= u <= hi`` (``lo <= 0 <= hi``) of torques
that this limiting delivers unchanged and that do not carry a wheel past ``max_speed`` or
``max_momentum`` within the horizon ``dt``. The deadband is not a box (0 and
``|u| >= min_torque`` are delivered, the gap is not): the allocation step handles it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import List, Optional, Sequence, Union

import numpy as np

from rw_allocator.geometry.linalg import per_wheel

#: Which limit sets a side of a wheel's box (:attr:`TorqueBounds.lo_by`, ``hi_by``).
BOUND_NONE, BOUND_TORQUE, BOUND_POWER, BOUND_SPEED, BOUND_MOMENTUM = 0, 1, 2, 3, 4
#: Names of the BOUND_* codes, by code.
BOUND_NAMES = ('none', 'max_torque', 'power_limit', 'max_speed', 'max_momentum')

Index = Union[Sequence[int], np.ndarray]


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


class _Products:
    """Speed-independent products of :class:`WheelLimits` for :func:`torque_bounds`, per wheel."""

    __slots__ = ('rows',)

    def __init__(self, limits: 'WheelLimits'):
        j = np.asarray(limits.inertia, dtype=float)
        w = np.asarray(limits.max_speed, dtype=float)
        speed_room = np.where(w > 0.0, j * w, np.inf)
        #: the momentum J |Omega| may reach, min(J max_speed, max_momentum) [N m s], and which
        room = np.minimum(speed_room, limits.max_momentum)
        room_by = np.where(speed_room < limits.max_momentum, BOUND_SPEED, BOUND_MOMENTUM)
        #: per wheel (max_torque [N m], power limit [W] (0: none), room [N m s], its code, J)
        self.rows = list(zip(np.asarray(limits.max_torque, dtype=float).tolist(),
                             np.asarray(limits.power_limit, dtype=float).tolist(),
                             room.tolist(), room_by.tolist(), j.tolist()))


@dataclass(frozen=True)
class WheelLimits:
    """
    Per-wheel limits of the motor and the wheel, in Basilisk's names where it has them.

    Build with :meth:`of` (broadcasts scalars, validates everything at once). A zero
    ``min_torque``, ``power_limit`` or ``max_speed`` means no such limit.
    """

    max_torque: np.ndarray    #: (n,) > 0 [N m] (Basilisk u_max)
    min_torque: np.ndarray    #: (n,) >= 0 [N m], 0 = none (Basilisk u_min, deadband)
    power_limit: np.ndarray   #: (n,) >= 0 [W], 0 = none (Basilisk P_max)
    max_speed: np.ndarray     #: (n,) >= 0 [rad/s], 0 = none (Basilisk Omega_max)
    max_momentum: np.ndarray  #: (n,) > 0 [N m s]
    inertia: np.ndarray       #: (n,) > 0 [kg m^2] (Basilisk Js)
    _pre: '_Products' = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        """Precompute what :func:`torque_bounds` needs on every speed reading."""
        object.__setattr__(self, '_pre', _Products(self))

    @classmethod
    def of(cls, n: int, *, max_torque, max_momentum, inertia, min_torque=0.0,
           power_limit=0.0, max_speed=0.0) -> 'WheelLimits':
        """
        Build the limits of n wheels; each value is a scalar or n values.

        :param n: number of wheels
        :param max_torque: motor torque limit u_max [N m], > 0
        :param max_momentum: momentum limit [N m s], > 0
        :param inertia: spin inertia J [kg m^2], > 0
        :param min_torque: deadband u_min [N m], >= 0 and below max_torque (0: none)
        :param power_limit: motor power limit P_max [W], >= 0 (0: none)
        :param max_speed: speed limit Omega_max [rad/s], >= 0 (0: none)
        :return: the limits (read-only arrays)
        :raises ValueError: naming every field that is wrong, with the values
        """
        reasons: List[str] = []
        vals = {}
        for name, value, unit, zero in (
                ('max_torque', max_torque, 'N m', False),
                ('min_torque', min_torque, 'N m', True),
                ('power_limit', power_limit, 'W', True),
                ('max_speed', max_speed, 'rad/s', True),
                ('max_momentum', max_momentum, 'N m s', False),
                ('inertia', inertia, 'kg m^2', False)):
            vals[name] = per_wheel(value, n, name, unit, reasons, allow_zero=zero)
        low, top = vals['min_torque'], vals['max_torque']
        bad = [k for k in range(n) if low[k] >= top[k]]
        if bad:
            reasons.append(f'min_torque must be below max_torque [N m], wheel(s) {bad} have '
                           f'{[float(low[k]) for k in bad]} >= {[float(top[k]) for k in bad]}')
        if reasons:
            raise ValueError('invalid wheel limits: ' + '; '.join(reasons))
        return cls(**{k: _frozen(v) for k, v in vals.items()})

    @property
    def n(self) -> int:
        """Return the number of wheels."""
        return int(self.max_torque.shape[0])

    def subset(self, idx: Index) -> 'WheelLimits':
        """
        Return the limits of some wheels, in the order given.

        :param idx: wheel indices (0-based)
        :return: the limits of those wheels
        """
        i = np.asarray(idx, dtype=int)
        return WheelLimits(**{name: _frozen(getattr(self, name)[i].copy()) for name in _FIELDS})


#: Headroom to ``max_speed`` or ``max_momentum`` below this fraction of the limit is rounding,
#: not room: a speed predicted from a reading and the torques since it (a sum of floats) may
#: sit a few ulps below a limit the wheel has reached, and an outward torque of that size is
#: one the wheel's own limiting takes away.
ROOM_ROUNDING = 64.0 * 2.0 ** -52

#: The limits of a wheel, in field order.
_FIELDS = ('max_torque', 'min_torque', 'power_limit', 'max_speed', 'max_momentum', 'inertia')


@dataclass(frozen=True)
class TorqueBounds:
    """The box of motor torques a tick may command, and what sets each side."""

    lo: np.ndarray       #: (n,) [N m], <= 0, read-only
    hi: np.ndarray       #: (n,) [N m], >= 0, read-only
    lo_by: np.ndarray    #: (n,) BOUND_* code of the tightest limit of the lower side
    hi_by: np.ndarray    #: (n,) BOUND_* code of the tightest limit of the upper side
    measured: bool       #: False: no wheel speeds, the static limits +-max_torque
    static: bool         #: lo == -max_torque and hi == max_torque for every wheel


def static_bounds(limits: WheelLimits) -> TorqueBounds:
    """
    Return the box without wheel speeds: ``+-max_torque``, ``measured=False``.

    :param limits: the wheel limits
    :return: the static bounds
    """
    code = _frozen(np.full(limits.n, BOUND_TORQUE))
    return TorqueBounds(_frozen(-limits.max_torque), limits.max_torque, code, code, False, True)


def torque_bounds(limits: WheelLimits, speeds: Optional[np.ndarray],
                  dt: float) -> TorqueBounds:
    """
    Return the box of motor torques delivered unchanged and safe over the next ``dt``.

    The speed under a held torque u is linear in time, so ``|u Omega(t)|`` and ``|Omega(t)|``
    peak at the start or the end of the tick: each side is the largest torque with both
    within the limits at both ends. Both sides are at most ``max_torque``. The side that
    speeds the wheel up (the sign of Omega; both sides at Omega = 0) has the power limit at
    the speed it reaches by the end of ``dt``, ``u (|Omega| + u dt / J) <= P``, i.e.
    ``u <= 2 P / (|Omega| + sqrt(Omega^2 + 4 P dt / J))``, and the headroom caps
    ``max(0, J (max_speed - |Omega|) / dt)`` and ``max(0, (max_momentum - J |Omega|) / dt)``.
    The side that slows it down has the power limit ``P / |Omega|`` at the start and, for a
    torque that drives the wheel through zero within ``dt``, the limits at the reversed speed
    ``u dt / J - |Omega|`` it ends at: ``u (u dt / J - |Omega|) <= P``, i.e.
    ``u <= J (|Omega| + sqrt(Omega^2 + 4 P dt / J)) / (2 dt)``, and
    ``(J max_speed + J |Omega|) / dt``, ``(max_momentum + J |Omega|) / dt``. So a drive that
    limits power continuously, or Basilisk's effector updated faster than the commands,
    still delivers the held torque over the whole tick. Every u in the box passes
    :func:`applied_torque` unchanged at every speed of the tick (except the deadband, see the
    module docstring) and keeps ``|Omega|`` within ``max_speed`` and ``J |Omega|`` within
    ``max_momentum`` over ``dt`` (friction and body motion aside). Ties name the limit first
    in :data:`BOUND_NAMES`. The headroom caps move with ``J |Omega|`` at the same rate, so
    which of them is tighter is fixed per wheel (``min(J max_speed, max_momentum)``).

    :param limits: the wheel limits
    :param speeds: measured wheel speeds relative to the body Omega [rad/s], (n,), or None
        (no fresh reading: :func:`static_bounds`)
    :param dt: horizon of the speed and momentum headroom [s], > 0 (one control period)
    :return: the bounds
    """
    if speeds is None:
        return static_bounds(limits)
    lo, hi, lo_by, hi_by = [], [], [], []
    static = True
    # a loop over floats: at n = 6 it costs half of the same in numpy operations
    for w, (tmax, p, room, room_by, j) in zip(speeds.tolist(), limits._pre.rows):
        a = abs(w)
        inward, in_by = tmax, BOUND_TORQUE
        outward, out_by = tmax, BOUND_TORQUE
        if p > 0.0:
            if a * tmax > p:                        # a > 0 here
                inward, in_by = p / a, BOUND_POWER
            den = a + math.sqrt(a * a + 4.0 * p * dt / j)
            # den is 0 only where a = 0 and p dt / J underflows: no torque is safe then
            grow = 2.0 * p / den if den > 0.0 else 0.0
            if grow < tmax:
                outward, out_by = grow, BOUND_POWER
            # driven through zero within dt: v (v dt / J - a) <= P at the end of the tick
            turn = j * den / (2.0 * dt)
            if turn < inward:
                inward, in_by = turn, BOUND_POWER
        left = room - j * a
        cap = (left if left > ROOM_ROUNDING * room else 0.0) / dt
        if cap < outward:
            outward, out_by = (cap if cap > 0.0 else 0.0), room_by
        back = (room + j * a) / dt                  # through zero, then out to the room
        if back < inward:
            inward, in_by = back, room_by
        static = static and out_by == BOUND_TORQUE
        hi.append(outward if w >= 0.0 else inward)
        hi_by.append(out_by if w >= 0.0 else in_by)
        lo.append(0.0 - (outward if w <= 0.0 else inward))
        lo_by.append(out_by if w <= 0.0 else in_by)
    return TorqueBounds(_frozen(np.array(lo)), _frozen(np.array(hi)), _frozen(np.array(lo_by)),
                        _frozen(np.array(hi_by)), True, static)


def static_speeds(limits: WheelLimits, dt: float) -> np.ndarray:
    """
    Return the speeds below which every bound of :func:`torque_bounds` is ``max_torque``.

    The same limits as there, solved for the speed: the power bound of the side that speeds
    the wheel up is at least tau while ``tau (|Omega| + tau dt / J) <= P`` (the braking
    side's, ``tau |Omega| <= P``, follows), the speed and momentum headroom while
    ``J (max_speed - |Omega|) >= tau dt`` and ``max_momentum - J |Omega| >= tau dt``; with a
    relative margin of 1e-12, so that a speed below it never has bounds that round below tau.
    A caller tests ``|Omega_k| <= static_speeds(...)[k]`` on every wheel to skip
    :func:`torque_bounds` for a reading far from every limit.

    :param limits: the wheel limits
    :param dt: horizon of the speed and momentum headroom [s], > 0
    :return: (n,) speeds [rad/s] (inf: no limit applies)
    """
    tau, j = limits.max_torque, limits.inertia
    inf = np.full(limits.n, np.inf)
    power = np.where(limits.power_limit > 0.0, limits.power_limit / tau - tau * dt / j, inf)
    speed = np.where(limits.max_speed > 0.0, limits.max_speed - tau * dt / j, inf)
    momentum = (limits.max_momentum - tau * dt) / j
    return np.minimum(np.minimum(power, speed), momentum) * (1.0 - 1e-12)


def applied_torque(u_cmd: np.ndarray, speeds: np.ndarray, limits: WheelLimits) -> np.ndarray:
    """
    Return the motor torque Basilisk's wheel model applies for a command.

    ``ReactionWheelStateEffector::ConfigureRWRequests`` (reactionWheelStateEffector.cpp):
    clip to ``+-u_max``; ``|u| < u_min`` -> 0; ``P_max > 0`` and ``|u Omega| >= P_max`` ->
    ``sign(u) P_max / |Omega|``; ``Omega_max > 0``, ``|Omega| >= Omega_max`` and
    ``Omega u >= 0`` -> 0. The momentum limit is not Basilisk's and is not applied here.

    :param u_cmd: motor torque commands [N m], (n,)
    :param speeds: wheel speeds relative to the body at the command update Omega [rad/s], (n,)
    :param limits: the wheel limits
    :return: the applied motor torques u_current [N m], (n,) (a new array)
    """
    u = np.clip(u_cmd, -limits.max_torque, limits.max_torque)
    u[np.abs(u) < limits.min_torque] = 0.0
    a = np.abs(speeds)
    p = limits.power_limit
    over = (p > 0.0) & (np.abs(u) * a >= p)
    if over.any():
        u[over] = np.copysign(p[over] / a[over], u[over])
    wmax = limits.max_speed
    u[(wmax > 0.0) & (a >= wmax) & (speeds * u >= 0.0)] = 0.0
    return u


__all__ = [
    'BOUND_MOMENTUM', 'BOUND_NAMES', 'BOUND_NONE', 'BOUND_POWER', 'BOUND_SPEED',
    'BOUND_TORQUE', 'TorqueBounds', 'WheelLimits', 'applied_torque', 'static_bounds',
    'static_speeds', 'torque_bounds',
]
