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
Between a reading and the last *accepted* one, ``dt`` apart, the monitor forms, per wheel,

* the modelled impulse ``x = u_applied dt`` [N m s] (``u_applied``: the caller's model of the
  applied motor torque, :func:`~rw_allocator.control.wheel_limits.applied_torque` of the
  command that held since the previous reading; summed over the readings in between when
  those were outliers), and
* the measured impulse ``y = J dOmega - friction(Omega_mid) dt`` [N m s] (``dOmega``: the
  speed change since the accepted reading, ``Omega_mid``: the mean of the two).

**Outliers.** A reading is an outlier, not evidence, when the speed change it claims is one
no wheel can make: ``|J dOmega - friction(Omega_a) dt| > 2 max_torque dt + delta``
(``Omega_a``: the accepted reading). ``2 max_torque`` is the motor at its limit plus an
unmodelled friction as large again (a friction beyond that stops a wheel at full torque: a
failure, seen as outliers that persist); ``delta = min_excitation max_torque filter_time``
[N m s] is the smallest impulse the monitor resolves (the excitation gate below), its
allowance for tachometer noise and quantization (0.25 rad/s on the default wheel, J 0.02
kg m^2). An outlier changes nothing but the outlier count and the run of outliers: the next
reading is judged against the last accepted one, over the whole interval. Readings that stay
outliers for ``persistence`` since the last accepted one (a wheel that seized between two
readings, a tachometer that lost the wheel) fail the wheel. The accepted reading an outlier is
judged against must be *established*: the end of a run of consistent readings spanning
``persistence``. Against a reading that is not (after the first reading, a restart, a
re-enabled wheel) the newer reading takes its place, since which of the two is wrong is not
known: a wheel watched for less than ``persistence`` is not failed on outliers.

**Effectiveness.** The running sums ``X`` (the modelled impulse so far) and ``Y = J Omega -
(friction impulse so far)`` are levels: ``Y = e X + const`` for a wheel that delivers the
fraction ``e`` of its modelled torque. The effectiveness ``e`` is the weighted least-squares
slope of ``Y`` on ``X`` with an intercept over the window ``filter_time`` (exponential weights,
``1 - exp(-dt / filter_time)`` for the newest reading): 1 healthy, ~0 stuck or no torque, 0.5
for a 50 % torque loss. Regressing the speed itself, not its derivative, keeps tachometer
noise and quantization white in ``Y``. The window's weighted mean and (co)variances are
updated incrementally (West's algorithm), stored relative to the newest point, so nothing
grows with time. It is estimated only while the spread of ``X`` over the window, ``std(X) /
filter_time``, is at least ``min_excitation * max_torque``, and NaN otherwise.

**Residual.** ``z = y - x`` is the impulse the wheel did not take as modelled;
``residual = z / dt`` [N m], filtered first-order with the same time constant, is reported.
The test on it is a two-sided CUSUM of ``z`` less ``loss_threshold * max_torque`` per second:
``S+ = max(0, S+ + z - k dt)``, ``S- = max(0, S- - z - k dt)``; a side above ``delta`` means a
torque beyond ``k = loss_threshold * max_torque`` not delivered (or delivered unasked: a
runaway drive) since the last time that side was 0, its *onset*. Unlike a filter it has no
lag: a total loss of a torque ``u > k`` shows after ``delta / (u - k)``.

**Judging.** A reading is *beyond* on the residual while a CUSUM side is above ``delta``, and
on the effectiveness when it is excited and ``e < 1 - loss_threshold``. Each has its time
beyond: the residual's starts at the side's onset (at most ``filter_time`` before the
reading), then grows by the interval (at most ``filter_time``) and is cleared by a reading
within the threshold; the effectiveness's grows by the interval on an excited reading beyond,
is cleared by an excited reading within, and kept by one without excitation (no evidence
either way); it fails a wheel only when the impulses since the last quiet reading (over the
intervals that were no jump) agree, and is cleared when they say the torque was taken. A
**return** forgives a glitch: when the level ``sum(y - x)`` since the last *quiet* reading
(nothing gathering, the level on its path) is back within
``delta`` plus ``k / 2`` per second of the path modelled from it, by one interval that is
itself a jump beyond the threshold, or while a time beyond runs that began with such a jump
(the readings are back on the modelled path, as after a tachometer that froze or read off for
a while), both times beyond, both CUSUM sides and the window are cleared.

``suspect``: some time beyond, or an outlier, below ``persistence``; ``failed``: a time
beyond of ``persistence`` or longer over two readings at least, or a second outlier in a row
``persistence`` or more after the last accepted reading; latched (the monitor never clears
it; a new :meth:`HealthMonitor.initial` state does). So no single reading fails a wheel,
whatever ``persistence``; no burst of readings spanning less than ``persistence`` fails a
healthy wheel whose readings come back to its modelled path; and a lasting loss of a torque
above ``k`` fails it about ``persistence`` after the loss. Disabled wheels gather no
evidence: their window, residual, sums and times beyond are cleared, a latched failure stays.

Everything is per wheel, vectorized, and pure: :meth:`HealthMonitor.update` takes a
:class:`HealthState` and returns a new one with a :class:`HealthVerdict`. The settings'
``mode`` (off, report, disable) is for the caller; the monitor computes the same in every
mode.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
import math
from typing import Dict, Optional, Tuple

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

    stamp: np.ndarray        #: (n,) time of each wheel's last accepted reading [s], NaN: none
    speeds: np.ndarray       #: (n,) last accepted reading Omega [rad/s]
    weight: np.ndarray       #: (n,) total weight of the window, 0 (empty) to 1
    mean_x: np.ndarray       #: (n,) window mean of X less the newest X [N m s]
    mean_y: np.ndarray       #: (n,) window mean of Y less the newest Y [N m s]
    var_x: np.ndarray        #: (n,) weighted variance of X [N^2 m^2 s^2]
    cov_xy: np.ndarray       #: (n,) weighted covariance of X and Y [N^2 m^2 s^2]
    residual: np.ndarray     #: (n,) filtered residual [N m]
    time_beyond: np.ndarray  #: (n,) the longest time beyond the threshold, or of outliers [s]
    status: np.ndarray       #: (n,) HEALTH_* codes
    seen: np.ndarray         #: (n,) time of the last reading, accepted or outlier [s], NaN
    prev_stamp: np.ndarray   #: (n,) the accepted reading before the last, NaN: none [s]
    prev_speeds: np.ndarray  #: (n,) its speeds [rad/s]
    carry: np.ndarray        #: (n,) modelled impulse from ``stamp`` to ``seen`` [N m s]
    outliers: np.ndarray     #: (n,) outliers counted since :meth:`HealthMonitor.initial`
    cusum_hi: np.ndarray     #: (n,) CUSUM of the impulse taken beyond the model [N m s]
    cusum_lo: np.ndarray     #: (n,) CUSUM of the impulse not taken [N m s]
    onset_hi: np.ndarray     #: (n,) time cusum_hi was last 0 [s], NaN: none yet
    onset_lo: np.ndarray     #: (n,) time cusum_lo was last 0 [s], NaN: none yet
    time_residual: np.ndarray      #: (n,) time beyond on the residual [s]
    time_effectiveness: np.ndarray  #: (n,) time beyond on the effectiveness [s]
    #: (n,) start of the run of consistent accepted readings that ends at ``stamp`` [s]
    trusted_since: np.ndarray
    episode_x: np.ndarray    #: (n,) modelled impulse since the last quiet reading [N m s]
    episode_y: np.ndarray    #: (n,) measured impulse since then [N m s]
    episode_since: np.ndarray  #: (n,) the last quiet reading (nothing gathering) [s]
    #: (n,) bool, an interval since it was a jump by itself beyond the threshold
    episode_jumped: np.ndarray
    smooth_x: np.ndarray     #: (n,) episode_x over the intervals that were no jump [N m s]
    smooth_y: np.ndarray     #: (n,) episode_y over the same intervals [N m s]


@dataclass(frozen=True)
class HealthVerdict:
    """What one speed reading says about each wheel."""

    status: np.ndarray         #: (n,) HEALTH_* codes
    residual: np.ndarray       #: (n,) filtered residual J dOmega/dt - (u + friction) [N m]
    #: (n,) estimated delivered / modelled torque over the window, NaN if not excited
    effectiveness: np.ndarray
    newly_failed: Tuple[int, ...]   #: wheels that turned failed on this reading (0-based)
    #: (n,) readings found outliers (inconsistent with the wheel's physics) so far
    outliers: np.ndarray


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
        self._max_residual = settings.loss_threshold * limits.max_torque  # k [N m]
        self._min_effectiveness = 1.0 - settings.loss_threshold
        #: delta [N m s]: the smallest impulse resolved, the tachometer's allowance
        self._delta = settings.min_excitation * limits.max_torque * settings.filter_time
        #: [N m] the drift a level may have from its modelled path: the excitation gate's
        #: torque (min_excitation max_torque), the friction error the monitor tolerates
        self._drift = settings.min_excitation * limits.max_torque
        #: [N m] the largest torque a wheel can take: the motor and as much friction again
        self._max_rate = 2.0 * limits.max_torque
        #: persistence less a rounding margin, so that 10 readings 0.1 s apart make 1 s
        self._persistence = settings.persistence - 1e-9 * settings.filter_time

    @property
    def outlier_bound(self) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return the outlier bound ``|J dOmega - friction dt| <= rate dt + delta`` per wheel.

        :return: (rate [N m], delta [N m s]), each (n,)
        """
        return self._max_rate, self._delta

    def initial(self) -> HealthState:
        """
        Return the state before the first reading: every wheel ok, no evidence.

        :return: the initial state
        """
        n = self.n

        def full(value):
            return _frozen(np.full(n, value))
        nan = math.nan
        return HealthState(
            stamp=full(nan), speeds=full(0.0), weight=full(0.0), mean_x=full(0.0),
            mean_y=full(0.0), var_x=full(0.0), cov_xy=full(0.0), residual=full(0.0),
            time_beyond=full(0.0), status=_frozen(np.full(n, HEALTH_OK, dtype=int)),
            seen=full(nan), prev_stamp=full(nan), prev_speeds=full(0.0), carry=full(0.0),
            outliers=_frozen(np.zeros(n, dtype=int)),
            cusum_hi=full(0.0), cusum_lo=full(0.0), onset_hi=full(nan), onset_lo=full(nan),
            time_residual=full(0.0), time_effectiveness=full(0.0), trusted_since=full(nan),
            episode_x=full(0.0), episode_y=full(0.0), episode_since=full(nan),
            episode_jumped=_frozen(np.zeros(n, dtype=bool)), smooth_x=full(0.0),
            smooth_y=full(0.0))

    def restart(self, state: HealthState, clear: Optional[np.ndarray] = None) -> HealthState:
        """
        Forget the evidence of a state (readings, window, residual, time beyond the threshold).

        For a gap in the readings or torques the monitor did not see (an inactive node,
        speed-only momentum mode): the next reading only starts a new window. A latched
        failure and the outlier counts stay, the failure except on the wheels in ``clear`` (a
        wheel enabled again is judged afresh).

        :param state: the state so far
        :param clear: (n,) bool, wheels whose failure is forgotten too (default none)
        :return: the state with every wheel's evidence reset
        """
        status = np.where(state.status == HEALTH_FAILED, HEALTH_FAILED, HEALTH_OK)
        if clear is not None:
            status[np.asarray(clear, dtype=bool)] = HEALTH_OK
        return replace(self.initial(), status=_frozen(status), outliers=state.outliers)

    def without_outliers(self, state: HealthState) -> HealthState:
        """
        Return the state with its outlier counts zeroed (a reset of the counters).

        :param state: the state so far
        :return: the same state, no outliers counted
        """
        return replace(state, outliers=_frozen(np.zeros(self.n, dtype=int)))

    def verdict(self, state: HealthState) -> HealthVerdict:
        """
        Return what a state says, without a new reading (``newly_failed`` empty).

        :param state: a state of this monitor
        :return: status, residual, effectiveness and outlier counts of the state
        """
        return HealthVerdict(state.status, state.residual,
                             self._slope(state.var_x, state.cov_xy), (), state.outliers)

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
        previous reading). A reading of a wheel without an earlier one only starts it; so
        does one of a disabled wheel. An outlier is counted and otherwise ignored.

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
        since_seen = t - state.seen                # NaN before the first reading
        taken = finite & ~(since_seen <= 0.0)      # a new reading (NaN: the first one)
        valid = taken & np.isfinite(since_seen) & np.isfinite(u) & on
        elapsed = np.where(valid, t - state.stamp, 0.0)   # since the last accepted reading
        # the modelled impulse since the last accepted reading, outliers' intervals included
        x = np.where(valid, state.carry + np.where(valid, u * since_seen, 0.0), 0.0)
        d_speed = np.where(valid, speeds - state.speeds, 0.0)
        jump = self._inertia * d_speed
        if self._friction_on:
            jump = jump - self.friction.torque(state.speeds) * elapsed
        # against an anchor not yet established (its consistent run of readings spans less
        # than persistence: after the start, a restart, or a re-anchoring) the newer reading
        # is the anchor: which of the two is wrong is not known, and neither is evidence
        run = state.stamp - state.trusted_since
        # a reading that agrees with the accepted one before the last (by half the margin it
        # misses the last by, or better: a jump that really happened misses both alike) says
        # the last was a glitch, one a slow tachometer's wide bound let in
        bound = self._max_rate * elapsed + self._delta
        miss = np.abs(jump) / bound
        beyond = valid & ~(miss <= 1.0)
        before = self._inertia * (speeds - state.prev_speeds)
        since_prev = t - state.prev_stamp
        if self._friction_on:
            before = before - self.friction.torque(state.prev_speeds) * since_prev
        miss_before = np.abs(before) / (self._max_rate * since_prev + self._delta)
        agrees = (miss_before <= 1.0) & (miss_before < 0.5 * miss)     # NaN: no
        outlier = beyond & (run >= self._persistence) & (run > 0.0) & ~agrees
        accepted = taken & ~outlier
        ok = valid & ~beyond                       # evidence
        dt = np.where(ok, elapsed, 0.0)            # 0 where no evidence: alpha 0, sums kept
        carry = np.where(outlier, x, np.where(taken, 0.0, state.carry))
        x = np.where(ok, x, 0.0)
        d_speed = np.where(ok, d_speed, 0.0)
        y = self._inertia * d_speed
        if self._friction_on:
            y -= self.friction.torque(state.speeds + 0.5 * d_speed) * dt
        z = y - x
        window = self._window(state, -np.expm1(dt * self._minus_inv_tau), x, y, dt, z, ok)
        cusum = self._cusum(state, t, z, dt, ok, accepted)
        episode = self._episode(state, x, y, dt, ok)
        # a glitch given back leaves no evidence, nor do two readings that contradict; a
        # disabled wheel gathers none
        forget = episode.pop('back') | ~on | (beyond & ~outlier)
        if forget.any():
            for arr in window + (cusum['cusum_hi'], cusum['cusum_lo']):
                arr[forget] = 0.0
        weight, mean_x, mean_y, var_x, cov_xy, residual = window
        eff = self._slope(var_x, cov_xy)
        times, status = self._judge(state, t, eff, cusum, episode, ok, outlier, forget, dt,
                                    accepted)
        turned = (status == HEALTH_FAILED) & (state.status != HEALTH_FAILED)
        newly = tuple(np.flatnonzero(turned).tolist()) if turned.any() else ()
        new = HealthState(
            stamp=_frozen(np.where(accepted, t, state.stamp)),
            speeds=_frozen(np.where(accepted, speeds, state.speeds)),
            weight=_frozen(weight), mean_x=_frozen(mean_x), mean_y=_frozen(mean_y),
            var_x=_frozen(var_x), cov_xy=_frozen(cov_xy), residual=_frozen(residual),
            time_beyond=_frozen(times[0]), status=_frozen(status),
            seen=_frozen(np.where(taken, t, state.seen)), carry=_frozen(carry),
            prev_stamp=_frozen(np.where(accepted, np.where(ok, state.stamp, math.nan),
                                        state.prev_stamp)),
            prev_speeds=_frozen(np.where(accepted, np.where(ok, state.speeds, 0.0),
                                         state.prev_speeds)),
            outliers=_frozen(state.outliers + beyond),
            # a new run of trust: no evidence, or the first reading after outliers
            trusted_since=_frozen(np.where((accepted & ~ok) | (ok & (state.seen > state.stamp)),
                                           t, state.trusted_since)),
            **{k: _frozen(v) for k, v in cusum.items()},
            time_residual=_frozen(times[1]), time_effectiveness=_frozen(times[2]),
            **{k: _frozen(v) for k, v in episode.items()})
        return new, HealthVerdict(new.status, new.residual, eff, newly, new.outliers)

    def _window(self, state: HealthState, alpha: np.ndarray, x: np.ndarray, y: np.ndarray,
                dt: np.ndarray, z: np.ndarray, ok: np.ndarray) -> Tuple[np.ndarray, ...]:
        """Add one interval to the regression window and the residual filter."""
        n = self.n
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
        residual = state.residual + alpha * (z / np.where(ok, dt, 1.0) - state.residual)
        return weight, mean_x, mean_y, var_x, cov_xy, residual

    def _cusum(self, state: HealthState, t: float, z: np.ndarray, dt: np.ndarray,
               ok: np.ndarray, accepted: np.ndarray) -> Dict[str, np.ndarray]:
        """Advance the residual's two CUSUM sides and their onsets."""
        k_dt = self._max_residual * dt
        hi = np.where(ok, np.maximum(0.0, state.cusum_hi + z - k_dt), state.cusum_hi)
        lo = np.where(ok, np.maximum(0.0, state.cusum_lo - z - k_dt), state.cusum_lo)
        # the onset: the last accepted reading at which a side was 0 (the first reading too)
        onset_hi = np.where(accepted & ((hi == 0.0) | ~ok), t, state.onset_hi)
        onset_lo = np.where(accepted & ((lo == 0.0) | ~ok), t, state.onset_lo)
        hi[accepted & ~ok] = 0.0
        lo[accepted & ~ok] = 0.0
        return {'cusum_hi': hi, 'cusum_lo': lo, 'onset_hi': onset_hi, 'onset_lo': onset_lo}

    def _episode(self, state: HealthState, x: np.ndarray, y: np.ndarray, dt: np.ndarray,
                 ok: np.ndarray) -> Dict[str, np.ndarray]:
        """
        Add an interval to the impulses since the last quiet reading.

        Quiet: an accepted reading at which nothing was gathering (both CUSUM sides 0, no
        time beyond, the level ``sum(y - x)`` since the one before within ``delta + a T``,
        ``a = min_excitation max_torque``, ``T`` the time since it): the reading before a
        disturbance. ``back``: the level back within ``delta + k/2 T`` of the path modelled
        from the quiet reading (which may be a little into a glitch), by one interval itself
        beyond the threshold from beyond ``delta``, or while a time beyond on the residual
        runs that began with such a jump: the readings came back to the model, a glitch ended
        (the truth may also have caught up with a reading that froze). (A lasting loss of
        ``u`` is never taken back: the CUSUM is beyond only once ``T (u - k) > delta``, so its
        level is beyond ``delta + k T``; and a wheel that takes nothing while its command
        turns, its modelled impulse summing back to zero, does not jump.)
        """
        ep_x, ep_y = state.episode_x + x, state.episode_y + y
        k = self._max_residual
        # (np.abs(NaN) <= ... is False: nothing to give back before a quiet reading)
        held = state.stamp - state.episode_since
        jump = ok & (np.abs(y - x) > self._delta + k * dt)
        on_path = np.abs(ep_y - ep_x) <= self._delta + 0.5 * k * (held + dt)
        back = ok & on_path & (
            (jump & (np.abs(state.episode_y - state.episode_x) > self._delta))
            | (state.episode_jumped & (state.time_residual > 0.0)))
        # the effectiveness is checked on the smooth intervals only: a loss of torque does
        # not jump, a glitch's departure or return does
        smooth = ~jump
        return {'episode_x': ep_x, 'episode_y': ep_y, 'episode_since': state.episode_since,
                'episode_jumped': state.episode_jumped | jump,
                'smooth_x': state.smooth_x + np.where(smooth, x, 0.0),
                'smooth_y': state.smooth_y + np.where(smooth, y, 0.0), 'back': back}

    def _judge(self, old: HealthState, t: float, eff: np.ndarray, cusum: Dict[str, np.ndarray],
               episode: Dict[str, np.ndarray], ok: np.ndarray, outlier: np.ndarray,
               forget: np.ndarray, dt: np.ndarray, accepted: np.ndarray
               ) -> Tuple[Tuple[np.ndarray, ...], np.ndarray]:
        """Advance the times beyond the threshold, the episode and the status codes."""
        tau, delta = self._tau, self._delta
        hi_beyond = cusum['cusum_hi'] > delta
        lo_beyond = cusum['cusum_lo'] > delta
        res_beyond = ok & (hi_beyond | lo_beyond)
        onset = np.fmin(np.where(hi_beyond, cusum['onset_hi'], math.nan),
                        np.where(lo_beyond, cusum['onset_lo'], math.nan))
        start = np.minimum(np.where(res_beyond, t - onset, 0.0), tau)
        t_res = np.where(res_beyond,
                         np.where(old.time_residual > 0.0,
                                  old.time_residual + np.minimum(dt, tau), start),
                         np.where(ok, 0.0, old.time_residual))
        excited = ~np.isnan(eff)
        eff_beyond = ok & excited & (eff < self._min_effectiveness)
        t_eff = np.where(eff_beyond, old.time_effectiveness + np.minimum(dt, tau),
                         np.where(ok & excited, 0.0, old.time_effectiveness))
        # the impulses since the quiet reading check what the window says (a glitch that came
        # back leaves the window low, not the levels): delivered, or short of it too
        ep_x, ep_y = episode['episode_x'], episode['episode_y']
        sm_x, sm_y = episode['smooth_x'], episode['smooth_y']
        sign = np.where(sm_x < 0.0, -1.0, 1.0)
        floor = self._min_effectiveness * np.abs(sm_x)
        t_eff[ok & (sm_y * sign >= floor + delta)] = 0.0
        short = sm_y * sign < floor - delta
        t_out = np.where(outlier, t - old.stamp, 0.0)
        run = outlier & (old.seen > old.stamp)     # the previous reading an outlier too
        t_res[forget] = 0.0
        t_eff[forget] = 0.0
        # quiet: nothing gathering, and the level on the path from the last quiet reading
        # (a displacement the CUSUM forgot, a glitch that lasts, keeps the older one)
        drift = np.abs(ep_y - ep_x) > delta + self._drift * (t - episode['episode_since'])
        # (what was forgotten starts afresh from this reading)
        quiet = accepted & (forget | ((t_res == 0.0) & (t_eff == 0.0) & ~drift
                                      & (cusum['cusum_hi'] == 0.0) & (cusum['cusum_lo'] == 0.0)))
        for arr in (ep_x, ep_y, sm_x, sm_y):
            arr[quiet] = 0.0
        episode['episode_jumped'] = episode['episode_jumped'] & ~quiet
        episode['episode_since'] = np.where(quiet, t, episode['episode_since'])
        longest = np.maximum(np.maximum(t_res, t_eff), t_out)
        status = np.where(longest > 0.0, HEALTH_SUSPECT, HEALTH_OK)
        p = self._persistence
        # two readings at least: no single one fails a wheel, whatever its interval
        failed = ((res_beyond & (t_res >= p) & (old.time_residual > 0.0))
                  | (eff_beyond & short & (t_eff >= p) & (old.time_effectiveness > 0.0))
                  | (run & (t_out >= p)))
        status[(old.status == HEALTH_FAILED) | failed] = HEALTH_FAILED
        return (longest, t_res, t_eff), status


__all__ = [
    'HEALTH_FAILED', 'HEALTH_MODES', 'HEALTH_NAMES', 'HEALTH_OK', 'HEALTH_SUSPECT',
    'HealthMonitor', 'HealthSettings', 'HealthState', 'HealthVerdict',
]
