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
A wheel plant for the tests, written from Basilisk's equations, not from the package.

``J dOmega/dt = u_current`` with ``u_current`` the held command limited as Basilisk's
``ReactionWheelStateEffector::ConfigureRWRequests`` does at each effector update (torque
clip, deadband, ``|u Omega| >= P`` gives ``sign(u) P / |Omega|``, ``|Omega| >= Omega_max``
with ``Omega u >= 0`` gives 0); between two updates the torque is constant, so the speed is
integrated exactly. :func:`hold` runs one control period of ``updates`` effector updates and
says what the wheel did; with the continuous check it also tells whether a drive that limits
power continuously (the limit applied at every instant) would have delivered the command.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: relative slack of the checks (the box's own rounding is a few ulp)
REL = 1e-9


def limited(u: float, omega: float, u_max: float, u_min: float, p_max: float,
            omega_max: float) -> float:
    """Return Basilisk's applied torque of a command u at the speed omega (one wheel)."""
    u = min(max(u, -u_max), u_max)
    if abs(u) < u_min:
        u = 0.0
    if p_max > 0.0 and abs(u * omega) >= p_max:
        u = float(np.copysign(p_max / abs(omega), u))
    if omega_max > 0.0 and abs(omega) >= omega_max and omega * u >= 0.0:
        u = 0.0
    return u


class Held(NamedTuple):
    """What one wheel did over one control period under a held command."""

    delivered: bool      #: every effector update applied the command (to REL)
    speed: float         #: speed at the end of the period [rad/s]
    peak_speed: float    #: largest |Omega| over the period [rad/s]
    peak_power: float    #: largest |u Omega| over the period [W] (continuous, exact)
    impulse: float       #: applied torque integrated over the period [N m s]


def hold(u: float, omega: float, dt: float, updates: int, *, inertia: float, u_max: float,
         u_min: float = 0.0, p_max: float = 0.0, omega_max: float = 0.0) -> Held:
    """
    Hold a command u over dt on one wheel updated ``updates`` times (exact between updates).

    :param u: commanded motor torque [N m]
    :param omega: speed at the start [rad/s]
    :param dt: control period [s]
    :param updates: effector updates per control period (1: at the command only)
    :return: what the wheel did
    """
    h = dt / updates
    delivered = True
    peak_speed, peak_power, impulse = abs(omega), 0.0, 0.0
    for _ in range(updates):
        ua = limited(u, omega, u_max, u_min, p_max, omega_max)
        if abs(ua - u) > REL * max(abs(u), 1e-300):
            delivered = False
        end = omega + ua * h / inertia
        # |Omega| and |u Omega| are linear in time within an update: they peak at its ends
        peak_speed = max(peak_speed, abs(end))
        peak_power = max(peak_power, abs(ua) * max(abs(omega), abs(end)))
        impulse += ua * h
        omega = end
    return Held(delivered, omega, peak_speed, peak_power, impulse)


def violations(u, speeds, dt: float, updates: int, limits) -> np.ndarray:
    """
    Return, per wheel, whether a held command breaks a limit over one period.

    A wheel breaks one when an effector update changes its command, its speed passes
    ``max_speed`` or ``J |Omega|`` passes ``max_momentum`` (to :data:`REL`), or (the
    continuous check) ``|u Omega|`` passes the power limit at some instant.

    :param u: commanded motor torques [N m], (n,)
    :param speeds: speeds at the start [rad/s], (n,)
    :param dt: control period [s]
    :param updates: effector updates per period
    :param limits: the wheel limits (a ``WheelLimits``: its arrays only are read)
    :return: (n,) bool
    """
    out = []
    for k in range(len(u)):
        p, w_max = float(limits.power_limit[k]), float(limits.max_speed[k])
        j, h_max = float(limits.inertia[k]), float(limits.max_momentum[k])
        got = hold(float(u[k]), float(speeds[k]), dt, updates, inertia=j,
                   u_max=float(limits.max_torque[k]), u_min=float(limits.min_torque[k]),
                   p_max=p, omega_max=w_max)
        bad = not got.delivered
        # the speed bound counts from where the wheel starts: one already beyond it only
        # has to come back (or stay)
        start = abs(float(speeds[k]))
        if w_max > 0.0 and got.peak_speed > max(w_max, start) * (1.0 + REL):
            bad = True
        if j * got.peak_speed > max(h_max, j * start) * (1.0 + REL):
            bad = True
        if p > 0.0 and abs(float(u[k])) > 0.0 and got.peak_power > p * (1.0 + REL):
            bad = True
        out.append(bad)
    return np.array(out)
