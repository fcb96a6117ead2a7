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
Wheel fault detection from the tachometers: is each wheel delivering the torque it is given.

The wheel obeys ``J dOmega/dt = u_delivered + friction(Omega)`` (the body-rate term
``J w . domega_B/dt`` is below 1e-4 of the motor torque for a spacecraft and is ignored).
Between two speed readings ``dt`` apart the monitor forms, per wheel,

* the modelled impulse ``x = u_applied dt`` [N m s] (``u_applied``: the caller's model of the
  applied motor torque, :func:`~rw_allocator.control.wheel_limits.applied_torque` of the
  command that held since the previous reading), and
* the measured impulse ``y = J dOmega - friction(Omega_mid) dt`` [N m s] (``dOmega``: the
  speed change between the readings, ``Omega_mid``: their mean).

Their running sums ``X`` (the modelled impulse so far) and ``Y = J Omega - (friction impulse
so far)`` are levels: ``Y = e X + const`` for a wheel that delivers the fraction ``e`` of its
modelled torque. The **effectiveness** ``e`` is the weighted least-squares slope of ``Y`` on
``X`` with an intercept over the window ``filter_time`` (exponential weights, ``1 -
exp(-dt / filter_time)`` for the newest reading): 1 healthy, ~0 stuck or no torque, 0.5 for a
50 % torque loss. Regressing the speed itself (the speed change over the window), not its
derivative, keeps tachometer noise and quantization white in ``Y``: a differentiated speed
would amplify them by ``1 / dt``, the newest reading most. The window's weighted mean and
(co)variances are updated incrementally (West's algorithm), stored relative to the newest
point, so nothing grows with time. It is estimated only while the spread of ``X`` over the
window, ``std(X) / filter_time`` (``|u|`` for a constant torque once the window is full), is
at least ``min_excitation * max_torque``, and NaN otherwise.

The **residual** is ``(y - x) / dt`` [N m] (``J dOmega/dt - (u_applied + friction)``), filtered
first-order with the same time constant.

A wheel is *beyond the threshold* on a reading when it is excited and its effectiveness is
below ``1 - loss_threshold``, or when ``|residual|`` exceeds ``loss_threshold * max_torque``
(torque that was not commanded, a runaway drive, with or without excitation). The time beyond
accumulates over such readings (each counts for at most ``filter_time``); an excited reading
within the threshold clears it; a reading without excitation leaves it as it is (no
evidence either way). ``suspect``: beyond for less than ``persistence``; ``failed``: beyond for
``persistence`` or longer, and latched (the monitor never clears it; a new
:meth:`HealthMonitor.initial` state does). Disabled wheels gather no evidence: their window,
residual and time beyond are cleared, a latched failure stays.

Everything is per wheel, vectorized, and pure: :meth:`HealthMonitor.update` takes a
:class:`HealthState` and returns a new one with a :class:`HealthVerdict`. The settings'
``mode`` (off, report, disable) is for the caller; the monitor computes the same in every
mode.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
from typing import Optional, Tuple

import numpy as np

from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.wheel_limits import WheelLimits

#: Per-wheel health codes of :attr:`HealthVerdict.status`.
HEALTH_OK, HEALTH_SUSPECT, HEALTH_FAILED = 0, 1, 2
#: Names of the HEALTH_* codes, by code.
HEALTH_NAMES = ('ok', 'suspect', 'failed')
#: What :attr:`HealthSettings.mode` may be: no monitor, report only, report and disable.
HEALTH_MODES = ('off', 'report', 'disable')


@dataclass(frozen=True)
class HealthSettings:
    """Constants of the wheel health monitor, one per ``health.*`` parameter of the node."""

    mode: str = 'off'             #: 'off', 'report' or 'disable' (read by the caller)
    loss_threshold: float = 0.3   #: flag an effectiveness below 1 - this, in (0, 1)
    persistence: float = 1.0      #: [s] beyond the threshold this long -> failed, >= 0
    filter_time: float = 0.5      #: [s] time constant of the residual and regression, > 0
    #: fraction of max_torque (RMS modelled torque over the window) below which a reading
    #: says nothing about the effectiveness, in (0, 1]
    min_excitation: float = 0.05

    def __post_init__(self):
        """Validate every field; report every reason at once."""
        reasons = []
        if self.mode not in HEALTH_MODES:
            reasons.append(f'mode must be one of {", ".join(HEALTH_MODES)}, got {self.mode!r}')
        checks = (
            ('loss_threshold', 0.0 < _num(self.loss_threshold) < 1.0, 'in (0, 1) [-]'),
            ('persistence', 0.0 <= _num(self.persistence) < math.inf, 'finite and >= 0 [s]'),
            ('filter_time', 0.0 < _num(self.filter_time) < math.inf, 'finite and > 0 [s]'),
            ('min_excitation', 0.0 < _num(self.min_excitation) <= 1.0, 'in (0, 1] [-]'))
        for name, ok, what in checks:
            if not ok:
                reasons.append(f'{name} must be {what}, got {getattr(self, name)!r}')
        if reasons:
            raise ValueError('invalid health settings: ' + '; '.join(reasons))


def _num(value) -> float:
    """Return ``value`` as a float, NaN when it is not a real number (fails every check)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


@dataclass(frozen=True)
class HealthState:
    """What the monitor carries from one speed reading to the next (read-only arrays)."""

    stamp: np.ndarray        #: (n,) time of each wheel's last reading [s], NaN: none yet
    speeds: np.ndarray       #: (n,) last reading Omega [rad/s]
    weight: np.ndarray       #: (n,) total weight of the window, 0 (empty) to 1
    mean_x: np.ndarray       #: (n,) window mean of X less the newest X [N m s]
    mean_y: np.ndarray       #: (n,) window mean of Y less the newest Y [N m s]
    var_x: np.ndarray        #: (n,) weighted variance of X [N^2 m^2 s^2]
    cov_xy: np.ndarray       #: (n,) weighted covariance of X and Y [N^2 m^2 s^2]
    residual: np.ndarray     #: (n,) filtered residual [N m]
    time_beyond: np.ndarray  #: (n,) time beyond the threshold [s]
    status: np.ndarray       #: (n,) HEALTH_* codes


@dataclass(frozen=True)
class HealthVerdict:
    """What one speed reading says about each wheel."""

    status: np.ndarray         #: (n,) HEALTH_* codes
    residual: np.ndarray       #: (n,) filtered residual J dOmega/dt - (u + friction) [N m]
    #: (n,) estimated delivered / modelled torque over the window, NaN if not excited
    effectiveness: np.ndarray
    newly_failed: Tuple[int, ...]   #: wheels that turned failed on this reading (0-based)


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


class HealthMonitor:
    """Per-wheel fault detection from tachometer readings and the modelled applied torque."""

    def __init__(self, settings: HealthSettings, limits: WheelLimits, friction: FrictionModel):
        """
        Build the monitor of n wheels.

        :param settings: thresholds and time constants
        :param limits: the wheels' limits (``inertia`` J [kg m^2], ``max_torque`` [N m])
        :param friction: the modelled friction of the same n wheels
        :raises ValueError: when limits and friction disagree on the wheel count
        """
        n = limits.n
        if friction.n != n:
            raise ValueError(f'friction must describe the {n} wheels of the limits, got '
                             f'{friction.n} wheels')
        self.settings = settings
        self.limits = limits
        self.friction = friction
        self.n = n
        self._inertia = limits.inertia
        self._friction_on = friction.active
        #: smallest var(X) that is excited: (min_excitation max_torque filter_time)^2
        self._min_var = (settings.min_excitation * limits.max_torque
                         * settings.filter_time) ** 2
        self._tau = settings.filter_time
        self._minus_inv_tau = -1.0 / settings.filter_time
        self._max_residual = settings.loss_threshold * limits.max_torque  # [N m]
        self._min_effectiveness = 1.0 - settings.loss_threshold
        #: persistence less a rounding margin, so that 10 readings 0.1 s apart make 1 s
        self._persistence = settings.persistence - 1e-9 * settings.filter_time

    def initial(self) -> HealthState:
        """
        Return the state before the first reading: every wheel ok, no evidence.

        :return: the initial state
        """
        n = self.n
        zeros = [_frozen(np.zeros(n)) for _ in range(8)]
        return HealthState(_frozen(np.full(n, math.nan)), *zeros,
                           _frozen(np.full(n, HEALTH_OK, dtype=int)))

    def restart(self, state: HealthState, clear: Optional[np.ndarray] = None) -> HealthState:
        """
        Forget the evidence of a state (readings, window, residual, time beyond the threshold).

        For a gap in the readings or torques the monitor did not see (an inactive node,
        speed-only momentum mode): the next reading only starts a new window. A latched
        failure stays, except on the wheels in ``clear`` (a wheel enabled again is judged
        afresh).

        :param state: the state so far
        :param clear: (n,) bool, wheels whose failure is forgotten too (default none)
        :return: the state with every wheel's evidence reset
        """
        status = np.where(state.status == HEALTH_FAILED, HEALTH_FAILED, HEALTH_OK)
        if clear is not None:
            status[np.asarray(clear, dtype=bool)] = HEALTH_OK
        return replace(self.initial(), status=_frozen(status))

    def verdict(self, state: HealthState) -> HealthVerdict:
        """
        Return what a state says, without a new reading (``newly_failed`` empty).

        :param state: a state of this monitor
        :return: status, residual and effectiveness of the state
        """
        return HealthVerdict(state.status, state.residual,
                             self._slope(state.var_x, state.cov_xy), ())

    def _slope(self, var_x: np.ndarray, cov_xy: np.ndarray) -> np.ndarray:
        """Slope cov(X, Y) / var(X) where the spread of X passes the gate, else NaN."""
        excited = (var_x >= self._min_var) & (var_x > 0.0)
        out = np.full(self.n, math.nan)
        np.divide(cov_xy, var_x, out=out, where=excited)
        return _frozen(out)

    def update(self, state: HealthState, t: float, speeds: np.ndarray, u_applied: np.ndarray,
               enabled: np.ndarray) -> Tuple[HealthState, HealthVerdict]:
        """
        Take one tachometer reading.

        A wheel whose speed or torque is not finite, or whose previous reading is not older
        than ``t``, gathers no evidence on this reading (a non-finite speed also keeps its
        previous reading). A reading of a wheel without an earlier one only starts it.

        :param state: the state after the previous reading
        :param t: time of the speed reading [s]
        :param speeds: wheel speeds relative to the body Omega [rad/s], (n,)
        :param u_applied: modelled applied motor torque over the interval that ended at ``t``
            [N m], (n,): ``applied_torque`` of the command that held since the previous reading
        :param enabled: (n,) bool, wheels the allocator commands; the others are not judged
        :return: the new state and the verdict of this reading
        :raises ValueError: when an array does not have n values
        """
        n = self.n
        speeds = np.asarray(speeds, dtype=float)
        u = np.asarray(u_applied, dtype=float)
        on = np.asarray(enabled, dtype=bool)
        for name, arr in (('speeds', speeds), ('u_applied', u), ('enabled', on)):
            if arr.shape != (n,):
                raise ValueError(f'{name} must have shape ({n},), got {arr.shape}')
        t = float(t)
        finite = np.isfinite(speeds)
        elapsed = t - state.stamp                  # NaN before the first reading
        valid = finite & np.isfinite(u) & (elapsed > 0.0) & on
        dt = np.where(valid, elapsed, 0.0)         # 0 where no evidence: alpha 0, sums kept
        alpha = -np.expm1(dt * self._minus_inv_tau)
        x = np.where(valid, u, 0.0) * dt
        d_speed = np.where(valid, speeds - state.speeds, 0.0)
        y = self._inertia * d_speed
        if self._friction_on:
            y -= self.friction.torque(state.speeds + 0.5 * d_speed) * dt
        # an empty window (first interval, or re-enabled) starts with the older reading as its
        # first point, weighted like the newest
        weight = np.where(state.weight > 0.0, state.weight, alpha)
        weight = weight + alpha * (1.0 - weight)
        a = np.divide(alpha, weight, out=np.zeros(n), where=weight > 0.0)  # newest, normalized
        dx = x - state.mean_x                      # newest point less the old window mean
        dy = y - state.mean_y
        keep = 1.0 - a
        mean_x = -keep * dx                        # the new mean less the newest point
        mean_y = -keep * dy
        var_x = keep * (state.var_x + a * dx * dx)
        cov_xy = keep * (state.cov_xy + a * dx * dy)
        residual = state.residual + alpha * ((y - x) / np.where(valid, dt, 1.0) - state.residual)
        if not on.all():                           # disabled: window and residual cleared
            for arr in (weight, mean_x, mean_y, var_x, cov_xy, residual):
                arr[~on] = 0.0
        eff = self._slope(var_x, cov_xy)
        time_beyond, status = self._judge(state, eff, residual, valid, on, dt)
        turned = (status == HEALTH_FAILED) & (state.status != HEALTH_FAILED)
        newly = tuple(np.flatnonzero(turned).tolist()) if turned.any() else ()
        fresh = finite & ~(elapsed <= 0.0)         # NaN stamp: the first reading is fresh
        new = HealthState(_frozen(np.where(fresh, t, state.stamp)),
                          _frozen(np.where(fresh, speeds, state.speeds)),
                          _frozen(weight), _frozen(mean_x), _frozen(mean_y), _frozen(var_x),
                          _frozen(cov_xy), _frozen(residual), _frozen(time_beyond),
                          _frozen(status))
        return new, HealthVerdict(new.status, new.residual, eff, newly)

    def _judge(self, old: HealthState, eff: np.ndarray, residual: np.ndarray,
               valid: np.ndarray, on: np.ndarray, dt: np.ndarray
               ) -> Tuple[np.ndarray, np.ndarray]:
        """Advance the time beyond the threshold and the status codes of one reading."""
        excited = ~np.isnan(eff)
        beyond = valid & ((eff < self._min_effectiveness)
                          | (np.abs(residual) > self._max_residual))
        clean = (valid & excited & ~beyond) | ~on
        time_beyond = np.where(beyond, old.time_beyond + np.minimum(dt, self._tau),
                               np.where(clean, 0.0, old.time_beyond))
        status = np.where(time_beyond > 0.0, HEALTH_SUSPECT, HEALTH_OK)
        status[(old.status == HEALTH_FAILED)
               | (beyond & (time_beyond >= self._persistence))] = HEALTH_FAILED
        return time_beyond, status


__all__ = [
    'HEALTH_FAILED', 'HEALTH_MODES', 'HEALTH_NAMES', 'HEALTH_OK', 'HEALTH_SUSPECT',
    'HealthMonitor', 'HealthSettings', 'HealthState', 'HealthVerdict',
]
