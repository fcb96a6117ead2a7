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
The plant of the closed-loop simulator: a rigid spacecraft with reaction wheels.

Everything is numpy; the same inputs give the same outputs bit for bit (no randomness, no
wall clock).

Conventions (all vectors in the body frame B unless the name says ``_I``, inertial):

* Attitude quaternion ``q = [x, y, z, w]``: scalar last, Hamilton product, body-to-inertial,
  ``v_I = R(q) v_B``; kinematics ``dq/dt = 1/2 q (x) [omega_B, 0]``.
* ``omega_B`` [rad/s]: body rate. ``h`` [N m s]: absolute angular momentum of each wheel about
  its spin axis, ``h_k = J_k (Omega_k + w_k . omega_B)``. ``Omega`` [rad/s]: wheel speed
  relative to the body, what a tachometer measures. ``W = [w_1 ... w_n]`` (3 x n).
* ``I_B`` [kg m^2]: spacecraft inertia *without* the wheels' spin-axis inertia (the wheels'
  transverse inertia and mass belong to ``I_B``). Total angular momentum
  ``L_B = I_B omega_B + W h``.
* Dynamics::

      I_B domega_B/dt = tau_ext_B - omega_B x (I_B omega_B + W h) - W dh/dt
      dh/dt           = u_applied + tau_friction(Omega)

  ``u_applied`` is Basilisk's motor-torque limiting of the command
  (:func:`rw_allocator.control.wheel_limits.applied_torque`: clip to ``max_torque``,
  deadband ``min_torque``, power limit ``power_limit``, speed limit ``max_speed``) evaluated
  with the speeds at the start of each integration step and held over it, then times the
  wheel's effectiveness (1 nominal, 0 a wheel that gives no torque, ``factor`` a degraded
  one). ``tau_friction`` is Basilisk's Coulomb, Stribeck and viscous friction
  (:class:`rw_allocator.control.friction.FrictionModel`), its Stribeck-branch flags updated
  once per integration step (Basilisk: at every stage); it acts between wheel and body, so
  it never changes ``L``. A *stuck* (seized) wheel keeps its relative speed: its spin
  inertia moves with the body (``I_B + J w w^T`` in the body equation) and ``dh/dt = J w .
  domega_B/dt`` is the bearing's constraint torque, so ``L`` is still conserved.
* Sign convention of the allocator: ``torque_B`` is the torque the wheels exert on the body,
  ``W u = -torque_B``; the wheel momenta the allocator sees are ``J Omega`` (tachometer).

Integration: classical RK4 with a fixed step ``dt / substeps``; the applied wheel torques are
held over each integration step and the commands over each control period. Exact momentum
bookkeeping: the inertial momentum ``R(q) L_B`` is integrated alongside as
``dL_I/dt = R(q) tau_ext_B``; with no external torque it must stay constant, and
:meth:`rw_allocator.sim.result.SimResult.summary` reports the largest relative difference.
The body equation uses the same ``dh/dt`` as the wheels, so ``dL_B/dt = tau_ext_B - omega_B x
L_B`` holds at every RK4 stage whatever the wheel torques and friction are; ``R(q) L_B`` is
not linear in the state, so it drifts by the RK4 truncation error only (about 1e-15 relative
at these body rates).

The project's default spacecraft (the scenarios' starting point): the paper's six-wheel array
(``WheelArray.symmetric(6, 35.26438968)``, symmetry axis body x, Eq. 34 wheel order),
``tau_max = 0.2 N m`` and ``h_max = 4 N m s`` per wheel, ``J = 0.02 kg m^2`` (speed limit
200 rad/s) and ``I_B = diag(1200, 1000, 800) kg m^2``.
"""

from __future__ import annotations

import math
from operator import mul
from typing import Dict, List, Optional, Tuple

import numpy as np

from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.wheel_limits import applied_torque, WheelLimits
from rw_allocator.geometry.linalg import per_wheel
from rw_allocator.geometry.wheel_array import WheelArray

#: Elevation of the paper's symmetric arrays, asin(1 / sqrt(3)) [deg] (Eq. 27).
ELEVATION_DEG = 35.26438968

#: The project's default wheel limits.
TAU_MAX = 0.2        #: [N m]
H_MAX = 4.0          #: [N m s]
WHEEL_INERTIA = 0.02  #: [kg m^2]

#: Default spacecraft inertia without the wheels' spin inertia [kg m^2].
INERTIA_B = ((1200.0, 0.0, 0.0), (0.0, 1000.0, 0.0), (0.0, 0.0, 800.0))

IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])
IDENTITY_Q.setflags(write=False)


def default_array(n: int = 6) -> WheelArray:
    """
    Return the paper's symmetric array with the project's default limits.

    :param n: number of wheels
    :return: ``WheelArray.symmetric(n, 35.26438968, h_max=4, tau_max=0.2)``
    """
    return WheelArray.symmetric(n, ELEVATION_DEG, h_max=H_MAX, tau_max=TAU_MAX)


# ---------------------------------------------------------------------- quaternions
def quat_multiply(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """
    Multiply two scalar-last quaternions (Hamilton product ``p (x) q``).

    :param p: [x, y, z, w]
    :param q: [x, y, z, w]
    :return: [x, y, z, w]
    """
    px, py, pz, pw = p
    qx, qy, qz, qw = q
    return np.array([pw * qx + px * qw + py * qz - pz * qy,
                     pw * qy - px * qz + py * qw + pz * qx,
                     pw * qz + px * qy - py * qx + pz * qw,
                     pw * qw - px * qx - py * qy - pz * qz])


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """
    Return the conjugate (the inverse of a unit quaternion).

    :param q: [x, y, z, w]
    :return: [-x, -y, -z, w]
    """
    return np.array([-q[0], -q[1], -q[2], q[3]])


def quat_from_rotation_vector(rotvec: np.ndarray) -> np.ndarray:
    """
    Build the unit quaternion of a rotation vector (axis times angle).

    :param rotvec: rotation vector [rad], (3,)
    :return: [x, y, z, w]
    """
    v = np.asarray(rotvec, dtype=float)
    angle = float(np.linalg.norm(v))
    if angle < 1e-300:
        return IDENTITY_Q.copy()
    return np.concatenate([math.sin(angle / 2.0) * v / angle, [math.cos(angle / 2.0)]])


def quat_to_rotation_vector(q: np.ndarray) -> np.ndarray:
    """
    Return the rotation vector of a unit quaternion, shortest way round (angle <= pi).

    :param q: [x, y, z, w]
    :return: axis times angle [rad], (3,)
    """
    if q[3] < 0.0:
        q = -q
    v = q[:3]
    s = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if s < 1e-300:
        return 2.0 * v
    return v * (2.0 * math.atan2(s, q[3]) / s)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """
    Return the rotation matrix R(q), body to inertial (``v_I = R v_B``).

    :param q: unit quaternion [x, y, z, w]
    :return: (3, 3)
    """
    x, y, z, w = q
    return np.array([
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)]])


def attitude_error(q: np.ndarray, target_q: np.ndarray) -> np.ndarray:
    """
    Return the rotation vector of the attitude error, body frame.

    ``q_err = target_q* (x) q`` takes body to target axes; its axis has the same components in
    both, and rotating the body by ``-e`` reaches the target.

    :param q: body-to-inertial attitude [x, y, z, w]
    :param target_q: target body-to-inertial attitude [x, y, z, w]
    :return: e [rad], (3,)
    """
    return quat_to_rotation_vector(quat_multiply(quat_conjugate(target_q), q))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """
    Return the cross product of two 3-vectors (cheaper than ``np.cross`` for one pair).

    :param a: (3,)
    :param b: (3,)
    :return: a x b, (3,)
    """
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


# ---------------------------------------------------------------------- plant
def _mismatch(limits: WheelLimits, ours: Dict[str, np.ndarray], n: int) -> List[str]:
    """Reasons why ``limits`` do not belong to the plant's array and inertias (empty if so)."""
    if limits.n != n:
        return [f'limits must have {n} wheels, got {limits.n}']
    return [f"limits.{name} must be the plant's {name} {value.tolist()}, got "
            f'{getattr(limits, name).tolist()}'
            for name, value in ours.items()
            if not np.allclose(getattr(limits, name), value, rtol=1e-12, atol=0.0)]


class Plant:
    """A rigid spacecraft with n reaction wheels: parameters and equations of motion."""

    def __init__(self, array: WheelArray, wheel_inertia, inertia_B, *,
                 limits: Optional[WheelLimits] = None,
                 friction: Optional[FrictionModel] = None):
        """
        Build the plant.

        :param array: wheel spin axes and limits (tau_max [N m], h_max [N m s])
        :param wheel_inertia: spin inertia J [kg m^2], scalar or (n,)
        :param inertia_B: spacecraft inertia without the wheels' spin inertia [kg m^2], (3, 3)
            symmetric positive definite
        :param limits: the motor and wheel limits (default: the array's tau_max and h_max,
            no deadband, power or speed limit); their max_torque, max_momentum and inertia
            must be the array's and ``wheel_inertia``
        :param friction: the wheels' friction (default none)
        :raises ValueError: naming every parameter that is wrong
        """
        n = array.n
        self.array = array
        self.n = n
        reasons: List[str] = []
        j = per_wheel(wheel_inertia, n, 'wheel_inertia', 'kg m^2', reasons)
        inertia = np.array(inertia_B, dtype=float)
        if inertia.shape != (3, 3) or not np.all(np.isfinite(inertia)) \
                or not np.allclose(inertia, inertia.T) \
                or np.min(np.linalg.eigvalsh(inertia)) <= 0:
            reasons.append(f'inertia_B must be a symmetric positive definite 3 x 3 matrix '
                           f'[kg m^2], got {inertia.tolist()}')
        if not reasons:
            if limits is None:
                limits = WheelLimits.of(n, max_torque=array.tau_max, max_momentum=array.h_max,
                                        inertia=j)
            reasons += _mismatch(limits, {'max_torque': array.tau_max,
                                          'max_momentum': array.h_max, 'inertia': j}, n)
        if friction is not None and friction.n != n:
            reasons.append(f'friction must have {n} wheels, got {friction.n}')
        if reasons:
            raise ValueError('invalid plant: ' + '; '.join(reasons))
        j.setflags(write=False)
        self.wheel_inertia = j
        inertia.setflags(write=False)
        self.inertia_B = inertia
        self.inertia_B_inv = np.linalg.inv(inertia)
        self.limits = limits
        self.friction = friction if friction is not None else FrictionModel.of(n)
        self._friction_on = self.friction.active
        self.W = np.ascontiguousarray(array.W)
        #: [omega_B, h] -> relative speeds, and -> L_B; I_B^-1 W
        self._speed_map = np.hstack([-array.axes, np.diag(1.0 / j)])
        self._momentum_map = np.hstack([inertia, self.W])
        self._iw = self.inertia_B_inv @ self.W
        #: per mask of stuck wheels: (I_B + sum J w w^T)^-1 and that times W
        self._stuck_inv: Dict[bytes, Tuple[np.ndarray, np.ndarray]] = {}
        self.axes = array.axes
        self.tau_max = array.tau_max
        self.h_max = array.h_max
        #: relative wheel speed at the momentum limit, h_max / J [rad/s]
        self.speed_limit = array.h_max / j
        self._plain = _PlainTerms(self)
        #: wheels whose friction has a Stribeck branch (the float path has none)
        self._stribeck_wheels = self._friction_on & (self.friction.stribeck_speed > 0.0)

    # ------------------------------------------------------------------ state helpers
    def pack(self, q: np.ndarray, omega_B: np.ndarray, h: np.ndarray) -> np.ndarray:
        """
        Pack a state vector ``[q (4), omega_B (3), h (n), L_I (3)]``.

        The last three entries carry the reference inertial momentum of the bookkeeping,
        started at ``R(q) L_B``.

        :param q: attitude [x, y, z, w]
        :param omega_B: body rate [rad/s]
        :param h: absolute wheel momenta [N m s]
        :return: (10 + n,)
        """
        q = np.asarray(q, dtype=float)
        q = q / np.linalg.norm(q)
        omega_B = np.asarray(omega_B, dtype=float)
        h = np.asarray(h, dtype=float)
        L_I = quat_to_matrix(q) @ (self.inertia_B @ omega_B + self.W @ h)
        return np.concatenate([q, omega_B, h, L_I])

    def relative_speeds(self, omega_B: np.ndarray, h: np.ndarray) -> np.ndarray:
        """
        Wheel speeds relative to the body, what the tachometers measure.

        :param omega_B: body rate [rad/s]
        :param h: absolute wheel momenta [N m s]
        :return: Omega [rad/s], (n,)
        """
        return h / self.wheel_inertia - self.axes @ omega_B

    def absolute_momenta(self, omega_B: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """
        Absolute wheel momenta from relative speeds.

        :param omega_B: body rate [rad/s]
        :param speeds: relative wheel speeds Omega [rad/s]
        :return: h [N m s], (n,)
        """
        return self.wheel_inertia * (speeds + self.axes @ omega_B)

    def friction_torque(self, speeds: np.ndarray,
                        stribeck: Optional[np.ndarray] = None) -> np.ndarray:
        """
        Return the friction torque on each wheel (the body gets minus its W-sum).

        :param speeds: relative wheel speeds [rad/s]
        :param stribeck: Basilisk's Stribeck-branch flags (None: the stateless model)
        :return: [N m], (n,)
        """
        return self.friction.torque(speeds, stribeck)

    def applied_torque(self, u_cmd: np.ndarray, speeds: np.ndarray,
                       effectiveness: Optional[np.ndarray] = None) -> np.ndarray:
        """
        Motor torques the wheels actually get for a command (Basilisk's limiting).

        :param u_cmd: motor torque commands [N m], (n,)
        :param speeds: relative wheel speeds at the command update [rad/s], (n,)
        :param effectiveness: per-wheel factor on the limited torque (1 nominal, 0 no
            torque, in between degraded); default all 1
        :return: u_applied [N m], (n,)
        """
        u = applied_torque(u_cmd, speeds, self.limits)
        return u if effectiveness is None else u * effectiveness

    def _stuck_products(self, stuck: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """(I_B + sum_stuck J w w^T)^-1 and that times W (cached per mask)."""
        key = stuck.tobytes()
        if key not in self._stuck_inv:
            ax = self.axes[stuck]
            inv = np.linalg.inv(self.inertia_B + (ax.T * self.wheel_inertia[stuck]) @ ax)
            self._stuck_inv[key] = (inv, inv @ self.W)
        return self._stuck_inv[key]

    def derivatives(self, x: np.ndarray, u_applied: np.ndarray, tau_ext_B: np.ndarray,
                    stribeck: Optional[np.ndarray] = None,
                    stuck: Optional[np.ndarray] = None) -> np.ndarray:
        """
        Time derivative of the state for held wheel torques.

        :param x: state ``[q, omega_B, h, L_I]``
        :param u_applied: motor torques [N m], (n,)
        :param tau_ext_B: external torque on the body [N m], (3,)
        :param stribeck: Basilisk's Stribeck-branch flags of the friction (None: stateless)
        :param stuck: per-wheel seized flags (None: none)
        :return: dx/dt
        """
        n = self.n
        wh = x[4:7 + n]
        if self._friction_on:
            h_dot = u_applied + self.friction.torque(self._speed_map @ wh, stribeck)
        else:
            h_dot = u_applied
        wx, wy, wz = x[4:7].tolist()
        lx, ly, lz = (self._momentum_map @ wh).tolist()
        torque = tau_ext_B - np.array(_cross(wx, wy, wz, lx, ly, lz))
        out = np.empty_like(x)
        if stuck is not None and stuck.any():
            inv, inv_w = self._stuck_products(stuck)
            w_dot = inv @ torque - inv_w @ np.where(stuck, 0.0, h_dot)
            h_dot = np.where(stuck, self.wheel_inertia * (self.axes @ w_dot), h_dot)
            out[4:7] = w_dot
        else:
            out[4:7] = self.inertia_B_inv @ torque - self._iw @ h_dot
        out[7:7 + n] = h_dot
        out[0:4] = _quat_rate(*x[0:4].tolist(), wx, wy, wz)
        if tau_ext_B.any():
            out[7 + n:] = quat_to_matrix(x[0:4]) @ tau_ext_B
        else:
            out[7 + n:] = 0.0
        return out

    def rk4(self, x: np.ndarray, dt: float, u_applied: np.ndarray, tau_ext_B: np.ndarray,
            stribeck: Optional[np.ndarray] = None,
            stuck: Optional[np.ndarray] = None) -> np.ndarray:
        """
        Advance the state by one RK4 step with held torques; the quaternion is renormalized.

        :param x: state
        :param dt: step [s]
        :param u_applied: motor torques [N m], (n,)
        :param tau_ext_B: external torque [N m], (3,)
        :param stribeck: Stribeck-branch flags of the friction, held over the step
        :param stuck: per-wheel seized flags, held over the step
        :return: the new state
        """
        on_branch = self._stribeck_wheels if stribeck is None else (
            self._stribeck_wheels & stribeck)
        if (stuck is None or not stuck.any()) and not tau_ext_B.any() and not on_branch.any():
            return self._plain.rk4(x, dt, u_applied)
        k1 = self.derivatives(x, u_applied, tau_ext_B, stribeck, stuck)
        k2 = self.derivatives(x + 0.5 * dt * k1, u_applied, tau_ext_B, stribeck, stuck)
        k3 = self.derivatives(x + 0.5 * dt * k2, u_applied, tau_ext_B, stribeck, stuck)
        k4 = self.derivatives(x + dt * k3, u_applied, tau_ext_B, stribeck, stuck)
        out = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        out[0:4] /= np.linalg.norm(out[0:4])
        return out

    def kinetic_energy(self, omega_B: np.ndarray, h: np.ndarray) -> float:
        """
        Kinetic energy of body and wheels.

        :param omega_B: body rate [rad/s]
        :param h: absolute wheel momenta [N m s]
        :return: ``1/2 omega . I_B omega + sum h_k^2 / (2 J_k)`` [J]
        """
        return float(0.5 * omega_B @ self.inertia_B @ omega_B
                     + 0.5 * np.sum(h * h / self.wheel_inertia))


def _cross(ax: float, ay: float, az: float, bx: float, by: float,
           bz: float) -> Tuple[float, float, float]:
    """Return the cross product a x b of two vectors given as floats."""
    return ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx


def _quat_rate(qx: float, qy: float, qz: float, qw: float, wx: float, wy: float,
               wz: float) -> Tuple[float, float, float, float]:
    """Return dq/dt of the scalar-last quaternion q under the body rate w [rad/s]."""
    return (0.5 * (qw * wx + qy * wz - qz * wy), 0.5 * (qw * wy - qx * wz + qz * wx),
            0.5 * (qw * wz + qx * wy - qy * wx), -0.5 * (qx * wx + qy * wy + qz * wz))


class _PlainTerms:
    """
    The plant's RK4 over Python floats.

    :meth:`Plant.rk4` over Python floats for the common case (no seized wheel, no external
    torque, no wheel on Basilisk's Stribeck branch): the same equations as
    :meth:`Plant.derivatives`, without the per-call cost of numpy on vectors of a few
    elements (about a third of the time per step at n = 6).
    """

    def __init__(self, plant: 'Plant'):
        fr = plant.friction
        self.n = plant.n
        self.inv_j = [1.0 / float(v) for v in plant.wheel_inertia]
        self.axes = [tuple(float(c) for c in row) for row in plant.axes]
        self.inertia = [tuple(float(c) for c in row) for row in plant.inertia_B]
        self.inertia_inv = [tuple(float(c) for c in row) for row in plant.inertia_B_inv]
        self.W = [tuple(float(c) for c in row) for row in plant.W]
        self.iw = [tuple(float(c) for c in row) for row in plant._iw]
        self.friction_on = plant._friction_on
        self.coulomb = [float(v) for v in fr.coulomb]
        self.viscous = [float(v) for v in fr.viscous]
        self.lc = [float(v) for v in fr.limit_cycle_speed]

    def derivatives(self, s: List[float], u: List[float]) -> List[float]:
        """dx/dt of the state ``s`` (a list) under the motor torques ``u`` (a list)."""
        n = self.n
        qx, qy, qz, qw, wx, wy, wz = s[0:7]
        h = s[7:7 + n]
        if self.friction_on:
            hd = []
            for ui, hi, inv_j, (a0, a1, a2), c, v, lc in zip(
                    u, h, self.inv_j, self.axes, self.coulomb, self.viscous, self.lc):
                w = hi * inv_j - (a0 * wx + a1 * wy + a2 * wz)
                if abs(w) < lc:
                    f = (c + v * lc) / lc * w
                else:
                    f = (c if w > 0.0 else -c if w < 0.0 else 0.0) + v * w
                hd.append(ui - f)
        else:
            hd = list(u)
        i0, i1, i2 = self.inertia
        w0, w1, w2 = self.W
        lx = i0[0] * wx + i0[1] * wy + i0[2] * wz + sum(map(mul, w0, h))
        ly = i1[0] * wx + i1[1] * wy + i1[2] * wz + sum(map(mul, w1, h))
        lz = i2[0] * wx + i2[1] * wy + i2[2] * wz + sum(map(mul, w2, h))
        cx, cy, cz = _cross(wx, wy, wz, lx, ly, lz)
        tx, ty, tz = -cx, -cy, -cz
        out = list(_quat_rate(qx, qy, qz, qw, wx, wy, wz))
        for row_inv, row_iw in zip(self.inertia_inv, self.iw):
            out.append(row_inv[0] * tx + row_inv[1] * ty + row_inv[2] * tz
                       - sum(map(mul, row_iw, hd)))
        out.extend(hd)
        out.extend((0.0, 0.0, 0.0))
        return out

    def rk4(self, x: np.ndarray, dt: float, u_applied: np.ndarray) -> np.ndarray:
        """One RK4 step with held torques; the quaternion is renormalized."""
        s = x.tolist()
        u = u_applied.tolist()
        half = 0.5 * dt
        k1 = self.derivatives(s, u)
        k2 = self.derivatives([a + half * b for a, b in zip(s, k1)], u)
        k3 = self.derivatives([a + half * b for a, b in zip(s, k2)], u)
        k4 = self.derivatives([a + dt * b for a, b in zip(s, k3)], u)
        sixth = dt / 6.0
        out = [a + sixth * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
               for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)]
        norm = math.sqrt(out[0] * out[0] + out[1] * out[1] + out[2] * out[2] + out[3] * out[3])
        out[0:4] = [c / norm for c in out[0:4]]
        return np.array(out)


__all__ = [
    'ELEVATION_DEG', 'H_MAX', 'IDENTITY_Q', 'INERTIA_B', 'Plant', 'TAU_MAX', 'WHEEL_INERTIA',
    'attitude_error', 'cross', 'default_array', 'quat_conjugate', 'quat_from_rotation_vector',
    'quat_multiply', 'quat_to_matrix', 'quat_to_rotation_vector',
]
