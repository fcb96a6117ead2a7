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
Deterministic closed-loop simulation: a rigid spacecraft, its reaction wheels, a slew law.

Everything is numpy; the same inputs give the same outputs bit for bit (no randomness, no
wall clock). One control tick reads the tachometers, runs the attitude controller, runs
:meth:`rw_allocator.control.step.AllocationStep.step` (the Fig. 6 loop: L-inf torque
feed-forward plus null-space tachometer feedback) and integrates the dynamics over the
control period with the wheel commands held (zero-order hold).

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

  ``u_applied`` is the motor command clipped to ``+-tau_max``, zero for a failed wheel, and
  limited so that a wheel never passes its speed limit ``h_max / J`` (relative speed, what the
  motor drive limits): the outward torque is at most ``J (h_max / J - |Omega|) / dt_int``, so
  a wheel at its limit gets 0. Friction ``-c Omega - f tanh(Omega / eps)`` (viscous c
  [N m s/rad], Coulomb f [N m] smoothed over ``eps`` [rad/s]) acts between wheel and body, so
  it never changes ``L``.
* Sign convention of the allocator: ``torque_B`` is the torque the wheels exert on the body,
  ``W u = -torque_B``; the wheel momenta the allocator sees are ``J Omega`` (tachometer).

Integration: classical RK4 with a fixed step ``dt / substeps``; the applied wheel torques are
held over each integration step and the commands over each control period. Exact momentum
bookkeeping: the inertial momentum ``R(q) L_B`` is integrated alongside as
``dL_I/dt = R(q) tau_ext_B``; with no external torque it must stay constant, and
:meth:`SimResult.summary` reports the largest relative difference. The body equation uses the
same ``dh/dt`` as the wheels, so ``dL_B/dt = tau_ext_B - omega_B x L_B`` holds at every RK4
stage whatever the wheel torques and friction are; ``R(q) L_B`` is not linear in the state,
so it drifts by the RK4 truncation error only (about 1e-15 relative at these body rates).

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

from dataclasses import dataclass, field
import math
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from rw_allocator.allocation.envelope import Envelope
from rw_allocator.allocation.laws import allocator
from rw_allocator.control.step import AllocationStep, StepInputs, StepSettings, StepState
from rw_allocator.geometry.wheel_array import WheelArray

#: Attitude error below which a slew counts as complete [deg].
SLEW_DONE_DEG = 0.01

#: A wheel counts as momentum-saturated above this fraction of h_max (time to saturation).
SATURATION_FRACTION = 0.999

#: Control modes of :func:`simulate`.
CONTROL_MODES = ('attitude', 'off')

_IDENTITY_Q = np.array([0.0, 0.0, 0.0, 1.0])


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
        return _IDENTITY_Q.copy()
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


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


# ---------------------------------------------------------------------- plant
def _per_wheel(value, n: int, name: str, unit: str, allow_zero: bool) -> np.ndarray:
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    ok = np.all(np.isfinite(arr)) and (np.all(arr >= 0) if allow_zero else np.all(arr > 0))
    if arr.size != n or not ok:
        bound = '>= 0' if allow_zero else '> 0'
        raise ValueError(f'{name} must be 1 or {n} finite values {bound} [{unit}], got '
                         f'{np.asarray(value).tolist()}')
    arr.setflags(write=False)
    return arr


class Plant:
    """A rigid spacecraft with n reaction wheels: parameters and equations of motion."""

    def __init__(self, array: WheelArray, wheel_inertia, inertia_B, viscous_friction=0.0,
                 coulomb_friction=0.0, coulomb_smoothing: float = 0.05):
        """
        Build the plant.

        :param array: wheel spin axes and limits (tau_max [N m], h_max [N m s])
        :param wheel_inertia: spin inertia J [kg m^2], scalar or (n,)
        :param inertia_B: spacecraft inertia without the wheels' spin inertia [kg m^2], (3, 3)
            symmetric positive definite
        :param viscous_friction: c [N m s/rad], scalar or (n,), default 0
        :param coulomb_friction: f [N m], scalar or (n,), default 0
        :param coulomb_smoothing: speed scale eps of the smoothed Coulomb term [rad/s]
        """
        n = array.n
        self.array = array
        self.n = n
        self.wheel_inertia = _per_wheel(wheel_inertia, n, 'wheel_inertia', 'kg m^2', False)
        inertia = np.array(inertia_B, dtype=float)
        if inertia.shape != (3, 3) or not np.all(np.isfinite(inertia)) \
                or not np.allclose(inertia, inertia.T) \
                or np.min(np.linalg.eigvalsh(inertia)) <= 0:
            raise ValueError(f'inertia_B must be a symmetric positive definite 3 x 3 matrix '
                             f'[kg m^2], got {inertia.tolist()}')
        inertia.setflags(write=False)
        self.inertia_B = inertia
        self.inertia_B_inv = np.linalg.inv(inertia)
        self.viscous_friction = _per_wheel(viscous_friction, n, 'viscous_friction',
                                           'N m s/rad', True)
        self.coulomb_friction = _per_wheel(coulomb_friction, n, 'coulomb_friction', 'N m',
                                           True)
        if not (math.isfinite(coulomb_smoothing) and coulomb_smoothing > 0):
            raise ValueError(f'coulomb_smoothing must be > 0 [rad/s], got {coulomb_smoothing}')
        self.coulomb_smoothing = float(coulomb_smoothing)
        self._inv_J = 1.0 / self.wheel_inertia
        self._inv_eps = 1.0 / self.coulomb_smoothing
        self.W = np.ascontiguousarray(array.W)
        #: [omega_B, h] -> relative speeds, and -> L_B; I_B^-1 W
        self._speed_map = np.hstack([-array.axes, np.diag(self._inv_J)])
        self._momentum_map = np.hstack([inertia, self.W])
        self._iw = self.inertia_B_inv @ self.W
        self.axes = array.axes
        self.tau_max = array.tau_max
        self.h_max = array.h_max
        #: relative wheel speed limit h_max / J [rad/s]
        self.speed_limit = array.h_max / self.wheel_inertia
        self._friction_on = bool(np.any(self.viscous_friction > 0)
                                 or np.any(self.coulomb_friction > 0))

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

    def friction(self, speeds: np.ndarray) -> np.ndarray:
        """
        Return the friction torque on each wheel (the body gets minus its W-sum).

        :param speeds: relative wheel speeds [rad/s]
        :return: [N m], (n,)
        """
        return (-self.viscous_friction * speeds
                - self.coulomb_friction * np.tanh(speeds * self._inv_eps))

    def applied_torque(self, u_cmd: np.ndarray, speeds: np.ndarray, failed: np.ndarray,
                       dt: float) -> np.ndarray:
        """
        Motor torques the wheels actually get for a command.

        :param u_cmd: motor torque commands [N m], (n,)
        :param speeds: relative wheel speeds [rad/s], (n,)
        :param failed: per-wheel failure flags (a failed wheel gets 0)
        :param dt: integration step over which the torque is held [s]
        :return: u_applied [N m], (n,)
        """
        u = np.clip(u_cmd, -self.tau_max, self.tau_max)
        u[failed] = 0.0
        outward = u * speeds > 0.0
        if np.any(outward):
            room = np.maximum(self.speed_limit - np.abs(speeds), 0.0) * self.wheel_inertia
            cap = room / dt
            u = np.where(outward, np.sign(u) * np.minimum(np.abs(u), cap), u)
        return u

    def derivatives(self, x: np.ndarray, u_applied: np.ndarray,
                    tau_ext_B: np.ndarray) -> np.ndarray:
        """
        Time derivative of the state for held wheel torques.

        :param x: state ``[q, omega_B, h, L_I]``
        :param u_applied: motor torques [N m], (n,)
        :param tau_ext_B: external torque on the body [N m], (3,)
        :return: dx/dt
        """
        n = self.n
        wh = x[4:7 + n]
        if self._friction_on:
            speeds = self._speed_map @ wh
            h_dot = u_applied - self.viscous_friction * speeds - self.coulomb_friction * np.tanh(
                speeds * self._inv_eps)
        else:
            h_dot = u_applied
        wx, wy, wz = x[4:7].tolist()
        lx, ly, lz = (self._momentum_map @ wh).tolist()
        torque = tau_ext_B - np.array([wy * lz - wz * ly, wz * lx - wx * lz, wx * ly - wy * lx])
        out = np.empty_like(x)
        out[4:7] = self.inertia_B_inv @ torque - self._iw @ h_dot
        out[7:7 + n] = h_dot
        qx, qy, qz, qw = x[0:4].tolist()
        out[0:4] = (0.5 * (qw * wx + qy * wz - qz * wy), 0.5 * (qw * wy - qx * wz + qz * wx),
                    0.5 * (qw * wz + qx * wy - qy * wx), -0.5 * (qx * wx + qy * wy + qz * wz))
        if tau_ext_B.any():
            out[7 + n:] = quat_to_matrix(x[0:4]) @ tau_ext_B
        else:
            out[7 + n:] = 0.0
        return out

    def rk4(self, x: np.ndarray, dt: float, u_applied: np.ndarray,
            tau_ext_B: np.ndarray) -> np.ndarray:
        """
        Advance the state by one RK4 step with held torques; the quaternion is renormalized.

        :param x: state
        :param dt: step [s]
        :param u_applied: motor torques [N m], (n,)
        :param tau_ext_B: external torque [N m], (3,)
        :return: the new state
        """
        f = self.derivatives
        k1 = f(x, u_applied, tau_ext_B)
        k2 = f(x + 0.5 * dt * k1, u_applied, tau_ext_B)
        k3 = f(x + 0.5 * dt * k2, u_applied, tau_ext_B)
        k4 = f(x + dt * k3, u_applied, tau_ext_B)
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


# ---------------------------------------------------------------------- slew law
def law_capacity(array: WheelArray, law: str, kind: str, direction: np.ndarray,
                 blend_k: float = 0.0) -> float:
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
    :return: capacity [N m s] or [N m]
    """
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    if array.rank == 3 and law in ('linf', 'l2'):
        env = Envelope(array, kind)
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
            h_cap = law_capacity(self.array, self.law, 'momentum', d, self.blend_k)
            t_cap = law_capacity(self.array, self.law, 'torque', d, self.blend_k)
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
                    + _cross(omega_B, I_B @ omega_B + momentum_B))
        return torque_B, e, omega_ref


# ---------------------------------------------------------------------- events
@dataclass(frozen=True)
class WheelFailure:
    """A wheel that stops producing torque at ``time`` (it coasts with friction)."""

    time: float                   #: failure time [s]
    wheel: int                    #: 0-based wheel index
    detection_delay: float = 0.0  #: time until the allocator is rebuilt without it [s]

    def __post_init__(self):
        """Validate the event."""
        if not (math.isfinite(self.time) and self.time >= 0):
            raise ValueError(f'failure time must be finite and >= 0 [s], got {self.time!r}')
        if not (math.isfinite(self.detection_delay) and self.detection_delay >= 0):
            raise ValueError(f'detection_delay must be finite and >= 0 [s], got '
                             f'{self.detection_delay!r}')


# ---------------------------------------------------------------------- result
def _finite_or_none(x) -> Optional[float]:
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass(eq=False)
class SimResult:
    """
    Time series of one closed-loop run, one row per control tick (``t = k dt``, k = 0..N).

    State columns are sampled at the tick; command columns are those computed at the tick and
    held until the next one; ``u_applied`` is the mean applied motor torque over the period
    that follows (at the last tick: what the plant would apply). Every numeric
    :class:`StepReport` field has a column.
    """

    name: str
    law: str
    blend_k: float
    plant: Plant
    settings: StepSettings
    dt: float
    t: np.ndarray                      #: (N+1,) [s]
    q: np.ndarray                      #: (N+1, 4) attitude, scalar last, body to inertial
    error_deg: np.ndarray              #: (N+1,) attitude error angle [deg]
    omega_B: np.ndarray                #: (N+1, 3) body rate [rad/s]
    omega_ref_B: np.ndarray            #: (N+1, 3) rate reference of the slew law [rad/s]
    wheel_speeds: np.ndarray           #: (N+1, n) relative speeds Omega [rad/s]
    h: np.ndarray                      #: (N+1, n) absolute wheel momenta [N m s]
    u_cmd: np.ndarray                  #: (N+1, n) motor torque commands [N m]
    u_applied: np.ndarray              #: (N+1, n) applied motor torques [N m]
    torque_B_cmd: np.ndarray           #: (N+1, 3) controller command [N m]
    torque_B_alloc: np.ndarray         #: (N+1, 3) -W u_cmd, what the allocator delivered
    torque_B_achieved: np.ndarray      #: (N+1, 3) -W u_applied [N m]
    unallocated_torque_B: np.ndarray   #: (N+1, 3) [N m]
    torque_utilization: np.ndarray     #: (N+1,)
    momentum_utilization: np.ndarray   #: (N+1,)
    null_space_torque: np.ndarray      #: (N+1, n) [N m]
    null_space_scale: np.ndarray       #: (N+1,)
    min_speed_separation: np.ndarray   #: (N+1,) [rad/s]
    wheels_in_zero_band: np.ndarray    #: (N+1,) count
    separation_ok: np.ndarray          #: (N+1,) bool
    blend_k_used: np.ndarray           #: (N+1,)
    time_to_saturation: np.ndarray     #: (N+1,) step's prediction [s]
    tach_fresh: np.ndarray             #: (N+1,) bool
    active_facet: np.ndarray           #: (N+1, 2) int
    saturation: np.ndarray             #: (N+1, n) SAT_* codes
    enabled: np.ndarray                #: (N+1, n) allocator's enabled wheels
    failed: np.ndarray                 #: (N+1, n) physically failed wheels
    momentum_I: np.ndarray             #: (N+1, 3) R(q) (I_B omega + W h) [N m s]
    momentum_I_ref: np.ndarray         #: (N+1, 3) bookkeeping reference [N m s]
    energy: np.ndarray                 #: (N+1,) kinetic energy [J]
    notes: Dict[str, float] = field(default_factory=dict)   #: step note -> first time [s]
    events: List[Tuple[float, str]] = field(default_factory=list)   #: (time, what)

    @property
    def torque_margin(self) -> np.ndarray:
        """Return 1 - torque utilization of the command, per tick."""
        return 1.0 - self.torque_utilization

    @property
    def momentum_margin(self) -> np.ndarray:
        """Return 1 - momentum utilization of the wheels, per tick."""
        return 1.0 - self.momentum_utilization

    @property
    def momentum_B(self) -> np.ndarray:
        """Return the total wheel momentum W h per tick [N m s], (N+1, 3)."""
        return self.h @ self.plant.W.T

    @property
    def unallocated_norm(self) -> np.ndarray:
        """Return the norm of the unallocated torque per tick [N m]."""
        return np.linalg.norm(self.unallocated_torque_B, axis=1)

    @property
    def null_space_norm(self) -> np.ndarray:
        """Return the norm of the null-space torque per tick [N m]."""
        return np.linalg.norm(self.null_space_torque, axis=1)

    def momentum_error(self) -> np.ndarray:
        """
        Relative error of the inertial momentum bookkeeping, per tick.

        ``|R(q) L_B - L_I,ref| / scale`` with scale the largest momentum in play over the
        run: ``max(|L_I,ref|, |I_B omega_B|, sum_k |h_k|)`` (never below 1e-300).

        :return: (N+1,)
        """
        diff = np.linalg.norm(self.momentum_I - self.momentum_I_ref, axis=1)
        body = np.linalg.norm(self.omega_B @ self.plant.inertia_B.T, axis=1)
        scale = max(float(np.max(np.linalg.norm(self.momentum_I_ref, axis=1))),
                    float(np.max(body)), float(np.max(np.sum(np.abs(self.h), axis=1))),
                    1e-300)
        return diff / scale

    def slew_time(self, threshold_deg: float = SLEW_DONE_DEG) -> Optional[float]:
        """
        First time after which the attitude error stays below a threshold.

        :param threshold_deg: [deg]
        :return: [s], or None if the error is not below it at the end
        """
        above = np.nonzero(self.error_deg >= threshold_deg)[0]
        if above.size == 0:
            return float(self.t[0])
        k = int(above[-1])
        return None if k == len(self.t) - 1 else float(self.t[k + 1])

    def saturation_time(self) -> Optional[float]:
        """
        First time an enabled wheel's momentum ``J |Omega|`` reaches its limit.

        :return: [s] (within :data:`SATURATION_FRACTION` of h_max), None if never
        """
        frac = self.plant.wheel_inertia * np.abs(self.wheel_speeds) / self.plant.h_max
        hit = np.any((frac >= SATURATION_FRACTION) & self.enabled, axis=1)
        idx = np.nonzero(hit)[0]
        return float(self.t[idx[0]]) if idx.size else None

    def summary(self) -> Dict[str, Any]:
        """
        Summarize the run (JSON-serializable; non-finite numbers become None).

        :return: {name: value}; times [s], speeds [rad/s], torques [N m], fractions of the
            limits, margins ``1 - utilization``, errors [deg]
        """
        p = self.plant
        dt = self.dt
        en = self.enabled
        speed_frac = np.abs(self.wheel_speeds) / p.speed_limit
        torque_frac = np.abs(self.u_applied) / p.tau_max
        band = self.settings.zero_speed_band
        in_band = self.wheels_in_zero_band > 0
        sep = self.min_speed_separation
        failed = sorted({int(k) for k in np.nonzero(np.any(self.failed, axis=0))[0]})
        return {
            'scenario': self.name,
            'law': self.law,
            'blend_k': self.blend_k if self.law == 'blend' else None,
            'duration_s': float(self.t[-1]),
            'slew_time_s': self.slew_time(),
            'final_error_deg': float(self.error_deg[-1]),
            'peak_speed_fraction': float(np.max(speed_frac)),
            'peak_torque_fraction': float(np.max(torque_frac)),
            'min_torque_margin': float(np.min(self.torque_margin)),
            'time_torque_saturated_s': float(np.sum(self.torque_utilization > 1.0) * dt),
            'min_momentum_margin': _finite_or_none(np.min(self.momentum_margin)),
            'min_speed_separation': _finite_or_none(np.min(sep)),
            'final_speed_separation': _finite_or_none(sep[-1]),
            'time_in_zero_band_s': float(np.sum(in_band) * dt) if band > 0 else 0.0,
            'max_unallocated_torque': float(np.max(self.unallocated_norm)),
            'max_null_space_torque': float(np.max(self.null_space_norm)),
            'time_to_saturation_s': self.saturation_time(),
            'final_time_to_saturation_s': _finite_or_none(self.time_to_saturation[-1]),
            'final_momentum_headroom': _finite_or_none(self.momentum_margin[-1]),
            'max_momentum_error': float(np.max(self.momentum_error())),
            'failed_wheels': failed,
            'enabled_wheels_final': [int(k) for k in np.nonzero(en[-1])[0]],
        }


# ---------------------------------------------------------------------- the loop
def simulate(plant: Plant, settings: StepSettings = StepSettings(), *, duration: float,
             dt: float = 0.1, substeps: int = 2, q0: Optional[Sequence[float]] = None,
             target_q: Optional[Sequence[float]] = None,
             omega0_B: Optional[Sequence[float]] = None,
             wheel_speeds0: Optional[Sequence[float]] = None, control: str = 'attitude',
             gains: SlewGains = SlewGains(), disturbance_B: Optional[Sequence[float]] = None,
             failures: Sequence[WheelFailure] = (), enabled: Optional[Sequence[bool]] = None,
             tach_delay: float = 0.0, name: str = '',
             step_factory: Optional[Callable[[np.ndarray], Any]] = None,
             on_tick: Optional[Callable[[float, np.ndarray, np.ndarray, np.ndarray], None]] = None
             ) -> SimResult:
    """
    Run the closed loop: tachometers, slew law, allocation step, dynamics.

    :param plant: spacecraft and wheels
    :param settings: allocation step settings (law, null-space feedback, ...)
    :param duration: simulated time [s]
    :param dt: control period [s]
    :param substeps: RK4 steps per control period (integration step ``dt / substeps``)
    :param q0: initial attitude [x, y, z, w], default identity
    :param target_q: target attitude, default ``q0`` (attitude hold)
    :param omega0_B: initial body rate [rad/s], default 0
    :param wheel_speeds0: initial relative wheel speeds [rad/s], default 0
    :param control: ``'attitude'`` (slew law to ``target_q``) or ``'off'`` (no torque
        command: the allocation step runs idle, null-space feedback only)
    :param gains: slew-law gains and margins
    :param disturbance_B: constant external torque on the body [N m], default 0
    :param failures: wheel failures; the plant stops the wheel's torque at ``time``, the
        allocator and the slew law are rebuilt without it at ``time + detection_delay``
        (the first tick at or after it), as the ROS node does when ``enabled`` changes
    :param enabled: wheels enabled at the start (default all); a disabled wheel gets no
        command but still works physically
    :param tach_delay: age of the tachometer data handed to the step [s] (the reading is
        the one ``round(tach_delay / dt)`` ticks old)
    :param name: label of the run
    :param step_factory: ``step_factory(enabled_mask)`` returns the allocation step to use
        (anything with :meth:`AllocationStep.step`'s signature), called at the start and at
        each failure detection; default: a local :class:`AllocationStep`. The ROS simulator
        passes one that asks the running ``allocator_node`` over DDS.
    :param on_tick: called as ``on_tick(t, q, omega_B, wheel_speeds)`` at every tick before
        the allocation step (the ROS simulator publishes its clock and state there)
    :return: the time series
    """
    if control not in CONTROL_MODES:
        raise ValueError(f"control must be 'attitude' or 'off', got {control!r}")
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f'dt must be finite and > 0 [s], got {dt!r}')
    if not (math.isfinite(duration) and duration >= 0):
        raise ValueError(f'duration must be finite and >= 0 [s], got {duration!r}')
    if int(substeps) != substeps or substeps < 1:
        raise ValueError(f'substeps must be an integer >= 1, got {substeps!r}')
    if not (math.isfinite(tach_delay) and tach_delay >= 0):
        raise ValueError(f'tach_delay must be finite and >= 0 [s], got {tach_delay!r}')
    n = plant.n
    for f in failures:
        if not 0 <= f.wheel < n:
            raise ValueError(f'failure wheel index must be in 0..{n - 1}, got {f.wheel}')
    array = plant.array
    J = plant.wheel_inertia
    q0 = _IDENTITY_Q if q0 is None else np.asarray(q0, dtype=float)
    q0 = q0 / np.linalg.norm(q0)
    target_q = q0 if target_q is None else np.asarray(target_q, dtype=float)
    omega0 = np.zeros(3) if omega0_B is None else np.asarray(omega0_B, dtype=float)
    speeds0 = np.zeros(n) if wheel_speeds0 is None else np.asarray(wheel_speeds0, dtype=float)
    if speeds0.shape != (n,):
        raise ValueError(f'wheel_speeds0 must have {n} values [rad/s], got {speeds0.size}')
    tau_ext = np.zeros(3) if disturbance_B is None else np.asarray(disturbance_B, dtype=float)
    en = np.ones(n, dtype=bool) if enabled is None else np.array(enabled, dtype=bool)
    if en.shape != (n,):
        raise ValueError(f'enabled must have {n} values, got {en.size}')
    law, blend_k = settings.law, settings.blend_k

    def build(mask):
        if step_factory is not None:
            stp = step_factory(mask.copy())
        else:
            stp = AllocationStep(array, J, mask, settings)
        ctl = None
        if control == 'attitude':
            usable = array.subset(np.nonzero(mask)[0], allow_rank_deficient=True)
            ctl = SlewController(plant.inertia_B, target_q, usable, law, blend_k, gains)
        return stp, ctl

    step, ctrl = build(en)
    steps = int(round(duration / dt))
    sub_dt = dt / int(substeps)
    delay_ticks = int(round(tach_delay / dt))
    x = plant.pack(q0, omega0, plant.absolute_momenta(omega0, speeds0))
    failed = np.zeros(n, dtype=bool)
    rebuilt = [False] * len(failures)
    state = StepState()
    N1 = steps + 1

    def col(*shape, dtype=float):
        return np.zeros((N1,) + shape, dtype=dtype)

    rec = {k: col() for k in ('t', 'error_deg', 'torque_utilization', 'momentum_utilization',
                              'null_space_scale', 'min_speed_separation', 'blend_k_used',
                              'time_to_saturation', 'energy')}
    rec.update({k: col(3) for k in ('omega_B', 'omega_ref_B', 'torque_B_cmd',
                                    'torque_B_alloc', 'torque_B_achieved',
                                    'unallocated_torque_B', 'momentum_I', 'momentum_I_ref')})
    rec.update({k: col(n) for k in ('wheel_speeds', 'h', 'u_cmd', 'u_applied',
                                    'null_space_torque')})
    rec['q'] = col(4)
    rec['wheels_in_zero_band'] = col(dtype=int)
    rec['separation_ok'] = col(dtype=bool)
    rec['tach_fresh'] = col(dtype=bool)
    rec['active_facet'] = col(2, dtype=int)
    rec['saturation'] = col(n, dtype=int)
    rec['enabled'] = col(n, dtype=bool)
    rec['failed'] = col(n, dtype=bool)
    notes: Dict[str, float] = {}
    events: List[Tuple[float, str]] = []
    tach_hist: List[np.ndarray] = []
    eps_t = 1e-9 * dt
    for k in range(N1):
        t = k * dt
        for i, f in enumerate(failures):
            if not rebuilt[i] and t >= f.time + f.detection_delay - eps_t:
                rebuilt[i] = True
                en[f.wheel] = False
                step, ctrl = build(en)
                state = StepState()
                events.append((t, f'allocator rebuilt without wheel {f.wheel} '
                                  f'({array.names[f.wheel]})'))
        q = x[0:4]
        w = x[4:7]
        h = x[7:7 + n]
        L_ref = x[7 + n:10 + n]
        speeds = plant.relative_speeds(w, h)
        tach_hist.append(speeds)
        tach = tach_hist[max(0, k - delay_ticks)]
        if ctrl is not None:
            h_est = plant.absolute_momenta(w, tach)
            torque_B, e, omega_ref = ctrl.command(q, w, plant.W @ h_est)
        else:
            torque_B, omega_ref = None, np.zeros(3)
            e = attitude_error(q, target_q)
        if on_tick is not None:
            on_tick(t, q, w, tach)
        u, state, rep = step.step(StepInputs(torque_B=torque_B, wheel_speeds=tach,
                                             tach_age=delay_ticks * dt, dt=dt), state)
        for note in rep.notes:
            notes.setdefault(note, t)
        # ---- integrate the period
        if k < steps:
            u_sum = np.zeros(n)
            for s in range(int(substeps)):
                ts = t + s * sub_dt
                for f in failures:
                    if not failed[f.wheel] and ts >= f.time - eps_t:
                        failed[f.wheel] = True
                        events.append((ts, f'wheel {f.wheel} ({array.names[f.wheel]}) '
                                           f'failed'))
                spd = plant.relative_speeds(x[4:7], x[7:7 + n])
                ua = plant.applied_torque(u, spd, failed, sub_dt)
                u_sum += ua
                x = plant.rk4(x, sub_dt, ua, tau_ext)
            u_app = u_sum / int(substeps)
        else:
            for f in failures:
                if t >= f.time - eps_t:
                    failed[f.wheel] = True
            u_app = plant.applied_torque(u, speeds, failed, sub_dt)
        # ---- record (state at the tick, commands of the tick)
        rec['t'][k] = t
        rec['q'][k] = q
        rec['error_deg'][k] = math.degrees(float(np.linalg.norm(e)))
        rec['omega_B'][k] = w
        rec['omega_ref_B'][k] = omega_ref
        rec['wheel_speeds'][k] = speeds
        rec['h'][k] = h
        rec['u_cmd'][k] = u
        rec['u_applied'][k] = u_app
        rec['torque_B_cmd'][k] = rep.torque_B
        rec['torque_B_alloc'][k] = rep.achieved_torque_B
        rec['torque_B_achieved'][k] = -(plant.W @ u_app)
        rec['unallocated_torque_B'][k] = rep.unallocated_torque_B
        rec['torque_utilization'][k] = rep.torque_utilization
        rec['momentum_utilization'][k] = rep.momentum_utilization
        rec['null_space_torque'][k] = rep.null_space_torque
        rec['null_space_scale'][k] = rep.null_space_scale
        rec['min_speed_separation'][k] = rep.min_speed_separation
        rec['wheels_in_zero_band'][k] = len(rep.wheels_in_zero_band)
        rec['separation_ok'][k] = rep.separation_ok
        rec['blend_k_used'][k] = rep.blend_k_used
        rec['time_to_saturation'][k] = rep.time_to_saturation
        rec['tach_fresh'][k] = rep.tach_fresh
        rec['active_facet'][k] = rep.active_facet
        rec['saturation'][k] = rep.saturation
        rec['enabled'][k] = en
        rec['failed'][k] = failed
        rec['momentum_I'][k] = quat_to_matrix(q) @ (plant.inertia_B @ w + plant.W @ h)
        rec['momentum_I_ref'][k] = L_ref
        rec['energy'][k] = plant.kinetic_energy(w, h)
    return SimResult(name=name, law=law, blend_k=blend_k, plant=plant, settings=settings,
                     dt=dt, notes=notes, events=events, **rec)


__all__ = [
    'CONTROL_MODES', 'Plant', 'SATURATION_FRACTION', 'SLEW_DONE_DEG', 'SimResult',
    'SlewController', 'SlewGains', 'WheelFailure', 'attitude_error', 'law_capacity',
    'quat_conjugate', 'quat_from_rotation_vector', 'quat_multiply', 'quat_to_matrix',
    'quat_to_rotation_vector', 'simulate',
]
