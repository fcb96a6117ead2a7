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
The closed loop: a scenario (what to run) and :func:`simulate` (running it).

One control tick reads the tachometers, runs the attitude controller
(:class:`~rw_allocator.sim.controller.SlewController`), runs the allocation step (by default
a local :class:`~rw_allocator.control.step.AllocationStep`: the Fig. 6 loop, L-inf torque
feed-forward plus null-space tachometer feedback) and integrates the dynamics
(:class:`~rw_allocator.sim.dynamics.Plant`) over the control period with the wheel commands
held (zero-order hold). The same scenario gives the same run bit for bit.

Two hooks let another process take part without changing the loop: ``step_factory`` decides
where a tick's allocation comes from (the ROS simulator asks the running ``allocator_node``),
``on_tick`` sees the state of every tick before the allocation (the ROS simulator publishes
its clock and the spacecraft state there).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field, replace
import math
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.step import AllocationStep, StepInputs, StepSettings, StepState
from rw_allocator.control.wheel_limits import WheelLimits
from rw_allocator.geometry.wheel_array import WheelArray
from rw_allocator.sim.controller import SlewController, SlewGains
from rw_allocator.sim.dynamics import (
    attitude_error, default_array, IDENTITY_Q, INERTIA_B, Plant, quat_from_rotation_vector,
    quat_to_matrix, WHEEL_INERTIA)
from rw_allocator.sim.result import SimResult

#: Control modes of a scenario.
CONTROL_MODES = ('attitude', 'off')

#: ``step_factory(enabled)``: the allocation step for a wheel mask, anything with
#: :meth:`AllocationStep.step`'s signature ``step(inputs, state) -> (u, state, report)``.
StepFactory = Callable[[np.ndarray], Any]

#: ``on_tick(t [s], q, omega_B [rad/s], wheel_speeds [rad/s], u_applied [N m])``, before the
#: allocation step; ``u_applied`` is the mean motor torque the wheels applied over the period
#: that ended at t (zeros at t = 0).
TickHook = Callable[[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


#: What a :class:`WheelFailure` does to the wheel.
FAILURE_KINDS = ('no_torque', 'stuck', 'degraded')


@dataclass(frozen=True)
class WheelFailure:
    """
    A wheel fault from ``time`` on.

    ``kind``: ``'no_torque'`` (the motor gives nothing, the wheel coasts with friction),
    ``'stuck'`` (the bearing seizes: the relative speed stays at its value at ``time``) or
    ``'degraded'`` (the wheel delivers ``factor`` times the torque the limits let through).
    The allocator is told at ``time + detection_delay`` (``math.inf``: never, e.g. to measure
    a fault detector).
    """

    time: float                   #: failure time [s]
    wheel: int                    #: 0-based wheel index
    detection_delay: float = 0.0  #: time until the allocator is rebuilt without it [s]
    kind: str = 'no_torque'       #: one of :data:`FAILURE_KINDS`
    factor: float = 0.5           #: delivered / applied torque of a 'degraded' wheel, [0, 1)

    def __post_init__(self):
        """Validate the event; report every reason at once."""
        reasons = []
        if not (math.isfinite(self.time) and self.time >= 0):
            reasons.append(f'failure time must be finite and >= 0 [s], got {self.time!r}')
        if not (self.detection_delay >= 0):
            reasons.append(f'detection_delay must be >= 0 [s] (inf: never), got '
                           f'{self.detection_delay!r}')
        if self.kind not in FAILURE_KINDS:
            reasons.append(f'failure kind must be one of {", ".join(map(repr, FAILURE_KINDS))}, '
                           f'got {self.kind!r}')
        if not (math.isfinite(self.factor) and 0.0 <= self.factor < 1.0):
            reasons.append(f'failure factor must be in [0, 1), got {self.factor!r}')
        if reasons:
            raise ValueError('invalid wheel failure: ' + '; '.join(reasons))

    @property
    def effectiveness(self) -> float:
        """Return the factor on the wheel's limited motor torque once failed."""
        return self.factor if self.kind == 'degraded' else 0.0


@dataclass(frozen=True, eq=False)
class Scenario:
    """
    One closed-loop run: spacecraft, wheels, manoeuvre, events, allocator settings, timing.

    The manoeuvre is a rest-to-rest rotation by ``slew_angle_deg`` about ``slew_axis_B`` from
    the identity attitude (0 deg: attitude hold), or no attitude control at all
    (``control='off'``: no torque command, the allocation step runs idle, null-space feedback
    only). A failure (:class:`WheelFailure`) changes the wheel at ``time``; the allocator and the
    slew law are rebuilt without it at ``time + detection_delay`` (the first tick at or after
    it), as the ROS node does when ``enabled`` changes. A wheel disabled in ``enabled`` gets no
    command but still works physically.

    The wheels follow Basilisk's ReactionWheelStateEffector (:mod:`rw_allocator.sim.dynamics`):
    the limits ``min_torque``, ``power_limit``, ``max_speed`` (None: ``h_max / J``, the drive's
    limit at the momentum limit; 0: none) and the friction ``coulomb_friction``,
    ``static_friction``, ``stribeck_speed``, ``viscous_friction``, ``limit_cycle_speed`` (its
    linear ramp through zero speed; Basilisk's default 1e-4 rad/s is too stiff for RK4 at
    these steps). The default allocation step gets the same :meth:`limits` and
    :meth:`friction`. The tachometers the step and the slew law read add seeded Gaussian
    noise ``tach_noise`` [rad/s] (1 sigma) and round to ``tach_quantization`` [rad/s].
    """

    name: str
    description: str = ''
    array: WheelArray = field(default_factory=default_array)   #: axes, tau_max, h_max
    wheel_inertia: Any = WHEEL_INERTIA                         #: J [kg m^2], scalar or (n,)
    inertia_B: Any = INERTIA_B                                 #: [kg m^2], (3, 3)
    slew_axis_B: Tuple[float, float, float] = (1.0, 0.0, 0.0)  #: unit slew axis, body frame
    slew_angle_deg: float = 0.0                                #: [deg]; 0 holds attitude
    duration: float = 300.0                                    #: simulated time [s]
    dt: float = 0.1                                            #: control period [s]
    substeps: int = 2                                          #: RK4 steps per period
    failures: Tuple[WheelFailure, ...] = ()                    #: scheduled wheel failures
    disturbance_B: Tuple[float, float, float] = (0.0, 0.0, 0.0)   #: external torque [N m]
    settings: StepSettings = StepSettings()                    #: allocation step settings
    gains: SlewGains = SlewGains()                             #: slew-law gains, margins
    viscous_friction: Any = 5e-6                               #: cViscous [N m s/rad]
    coulomb_friction: Any = 1e-3                               #: fCoulomb [N m]
    static_friction: Any = 0.0                                 #: fStatic [N m]
    stribeck_speed: Any = 0.0                                  #: betaStatic [rad/s], 0: off
    limit_cycle_speed: Any = 0.05                              #: omegaLimitCycle [rad/s]
    min_torque: Any = 0.0                                      #: deadband u_min [N m]
    power_limit: Any = 0.0                                     #: P_max [W], 0: none
    max_speed: Any = None                                      #: Omega_max [rad/s]
    tach_noise: float = 0.0                                    #: 1 sigma [rad/s]
    tach_quantization: float = 0.0                             #: resolution [rad/s], 0: none
    seed: int = 0                                              #: seed of the tach noise
    initial_wheel_speeds: Optional[Tuple[float, ...]] = None   #: Omega(0) [rad/s], default 0
    initial_omega_B: Tuple[float, float, float] = (0.0, 0.0, 0.0)   #: [rad/s]
    enabled: Optional[Tuple[bool, ...]] = None                 #: enabled at start, default all
    tach_delay: float = 0.0    #: age of the tachometer data the step gets [s], whole ticks
    control: str = 'attitude'                                  #: 'attitude' or 'off'

    def __post_init__(self):
        """Check everything the loop relies on; report every reason at once."""
        reasons = []
        if self.control not in CONTROL_MODES:
            reasons.append(f"control must be 'attitude' or 'off', got {self.control!r}")
        if not math.isfinite(self.slew_angle_deg):
            reasons.append(f'slew_angle_deg must be finite, got {self.slew_angle_deg!r}')
        for name, low, unit in (('dt', 'positive', 's'), ('duration', 'non_negative', 's'),
                                ('tach_delay', 'non_negative', 's'),
                                ('tach_noise', 'non_negative', 'rad/s'),
                                ('tach_quantization', 'non_negative', 'rad/s')):
            v = getattr(self, name)
            if not (math.isfinite(v) and (v > 0 if low == 'positive' else v >= 0)):
                bound = '> 0' if low == 'positive' else '>= 0'
                reasons.append(f'{name} must be finite and {bound} [{unit}], got {v!r}')
        if int(self.substeps) != self.substeps or self.substeps < 1:
            reasons.append(f'substeps must be an integer >= 1, got {self.substeps!r}')
        n = self.array.n
        for f in self.failures:
            if not 0 <= f.wheel < n:
                reasons.append(f'failure wheel index must be in 0..{n - 1}, got {f.wheel}')
        for name in ('initial_wheel_speeds', 'enabled'):
            v = getattr(self, name)
            if v is not None and len(v) != n:
                reasons.append(f'{name} must have {n} values (one per wheel), got {len(v)}')
        if not reasons:
            for build in (self.limits, self.friction):
                try:
                    build()
                except ValueError as exc:
                    reasons.append(str(exc))
        if reasons:
            raise ValueError(f'invalid scenario {self.name!r}: ' + '; '.join(reasons))

    def limits(self) -> WheelLimits:
        """
        Build the wheel limits of the scenario (plant and default allocation step).

        :return: the array's tau_max and h_max, the wheel inertia and the scenario's
            min_torque, power_limit and max_speed
        :raises ValueError: naming the wrong fields
        """
        j = np.broadcast_to(np.asarray(self.wheel_inertia, dtype=float), (self.array.n,))
        speed = self.array.h_max / j if self.max_speed is None else self.max_speed
        return WheelLimits.of(self.array.n, max_torque=self.array.tau_max,
                              max_momentum=self.array.h_max, inertia=self.wheel_inertia,
                              min_torque=self.min_torque, power_limit=self.power_limit,
                              max_speed=speed)

    def friction(self) -> FrictionModel:
        """
        Build the wheel friction of the scenario (plant and default allocation step).

        :return: Basilisk's friction model with the scenario's coefficients
        :raises ValueError: naming the wrong fields
        """
        return FrictionModel.of(self.array.n, coulomb=self.coulomb_friction,
                                static=self.static_friction,
                                stribeck_speed=self.stribeck_speed,
                                viscous=self.viscous_friction,
                                limit_cycle_speed=self.limit_cycle_speed)

    @property
    def tau_max(self) -> np.ndarray:
        """Return the per-wheel torque limits [N m]."""
        return self.array.tau_max

    @property
    def h_max(self) -> np.ndarray:
        """Return the per-wheel momentum limits [N m s]."""
        return self.array.h_max

    @property
    def law(self) -> str:
        """Return the allocation law of the scenario's step settings."""
        return self.settings.law

    @property
    def target_q(self) -> np.ndarray:
        """Return the target attitude [x, y, z, w], body to inertial."""
        return quat_from_rotation_vector(
            math.radians(self.slew_angle_deg) * np.asarray(self.slew_axis_B, dtype=float))

    def plant(self) -> Plant:
        """
        Build the spacecraft model of the scenario.

        :return: the plant
        """
        return Plant(self.array, self.wheel_inertia, self.inertia_B, limits=self.limits(),
                     friction=self.friction())

    def with_law(self, law: str, blend_k: Optional[float] = None) -> 'Scenario':
        """
        Return the scenario with another allocation law.

        :param law: ``'linf'``, ``'l2'`` or ``'blend'``
        :param blend_k: blend factor (default: keep the settings' value)
        :return: the new scenario
        """
        k = self.settings.blend_k if blend_k is None else float(blend_k)
        return replace(self, settings=replace(self.settings, law=law, blend_k=k))

    def run(self) -> SimResult:
        """
        Simulate the scenario with a local allocation step.

        :return: the time series (:meth:`SimResult.summary` for the numbers)
        """
        return simulate(self)


@dataclass(frozen=True)
class SettledStop:
    """
    End a run early once the attitude has settled.

    The run ends at the first tick after which the attitude error has stayed below
    ``error_deg`` for ``hold_s``, and not before every scheduled failure has happened and been
    detected (``time + detection_delay``) and held that long after it. A run that never
    settles lasts the scenario's ``duration``.
    """

    error_deg: float = 0.01       #: settled when the error stays below this [deg]
    hold_s: float = 10.0          #: for this long [s]

    def __post_init__(self):
        """Validate the criterion; report every reason at once."""
        reasons = []
        if not (math.isfinite(self.error_deg) and self.error_deg > 0):
            reasons.append(f'error_deg must be finite and > 0 [deg], got {self.error_deg!r}')
        if not (math.isfinite(self.hold_s) and self.hold_s >= 0):
            reasons.append(f'hold_s must be finite and >= 0 [s], got {self.hold_s!r}')
        if reasons:
            raise ValueError('invalid settled stop: ' + '; '.join(reasons))


class SimTimeout(RuntimeError):
    """A run used more CPU time than its limit (:func:`simulate`'s ``cpu_limit_s``)."""


def simulate(scenario: Scenario, *, step_factory: Optional[StepFactory] = None,
             on_tick: Optional[TickHook] = None, stop: Optional[SettledStop] = None,
             cpu_limit_s: Optional[float] = None) -> SimResult:
    """
    Run the closed loop of a scenario: tachometers, slew law, allocation step, dynamics.

    :param scenario: what to run (its ``seed`` seeds the tachometer noise)
    :param step_factory: ``step_factory(enabled_mask)`` returns the allocation step to use,
        called at the start and at each failure detection; default: a local
        :class:`AllocationStep` on the scenario's wheels and settings
    :param on_tick: called as ``on_tick(t, q, omega_B, wheel_speeds, u_applied)`` at every
        tick before the allocation step, with the (possibly delayed) tachometer reading and
        the torque the wheels applied over the period that just ended
    :param stop: end the run once the attitude has settled (None: run the whole
        ``duration``); the run's last tick is then the one at which it settled
    :param cpu_limit_s: CPU time of the calling thread the run may use [s] (None: no limit)
    :return: the time series
    :raises SimTimeout: the run used more than ``cpu_limit_s`` of CPU time
    """
    start = time.thread_time()
    loop = _Loop(scenario, step_factory)
    settle = None if stop is None else _Settle(scenario, stop)
    k = 0
    while True:
        if settle is not None and k < loop.steps and settle.met(loop.cols['error_deg'], k):
            loop.steps = k                     # this tick is the last
        loop.tick(k, on_tick)
        if k == loop.steps:
            break
        if cpu_limit_s is not None and time.thread_time() - start > cpu_limit_s:
            raise SimTimeout(f'scenario {scenario.name!r}: more than {cpu_limit_s:g} s of CPU '
                             f'time at t = {k * scenario.dt:g} s of {scenario.duration:g} s')
        k += 1
    return loop.result()


class _Settle:
    """:class:`SettledStop` on the ticks of one run."""

    def __init__(self, sc: Scenario, stop: SettledStop):
        self.limit = float(stop.error_deg)
        self.hold = max(1, int(math.ceil(stop.hold_s / sc.dt - 1e-9)))
        events = [f.time + (f.detection_delay if math.isfinite(f.detection_delay) else 0.0)
                  for f in sc.failures]
        #: the first tick that may end the run
        self.first = self.hold + (int(math.ceil(max(events) / sc.dt - 1e-9)) if events else 0)

    def met(self, error_deg: np.ndarray, k: int) -> bool:
        """Return whether the errors recorded before tick k stayed below the limit long enough."""
        return k >= self.first and bool(np.all(error_deg[k - self.hold:k] < self.limit))


def _columns(n: int, rows: int) -> Dict[str, np.ndarray]:
    """Allocate the zeroed plant-state columns of a run (``result.STATE_COLUMNS``)."""
    shapes = {'t': (), 'q': (4,), 'error_deg': (), 'omega_B': (3,), 'omega_ref_B': (3,),
              'wheel_speeds': (n,), 'wheel_speeds_measured': (n,), 'h': (n,),
              'u_applied': (n,), 'torque_B_achieved': (3,), 'torque_B_delivered': (3,),
              'momentum_I': (3,), 'momentum_I_ref': (3,), 'energy': ()}
    cols = {k: np.zeros((rows,) + s) for k, s in shapes.items()}
    cols['enabled'] = np.zeros((rows, n), dtype=bool)
    cols['failed'] = np.zeros((rows, n), dtype=bool)
    return cols


class _Tachometers:
    """Seeded noise, quantization and delay of the wheel-speed readings."""

    def __init__(self, sc: Scenario, delay_ticks: int):
        self.noise = float(sc.tach_noise)
        self.step = float(sc.tach_quantization)
        self.rng = np.random.default_rng(sc.seed)
        self.queue: deque = deque(maxlen=delay_ticks + 1)

    def read(self, speeds: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """
        Measure the true speeds now; return (this reading, the one the step gets).

        :param speeds: true relative wheel speeds [rad/s], (n,)
        :return: (the measurement of now, the measurement delay_ticks old or the first)
        """
        meas = speeds
        if self.noise > 0.0:
            meas = meas + self.noise * self.rng.standard_normal(speeds.shape[0])
        if self.step > 0.0:
            meas = self.step * np.round(meas / self.step)
        self.queue.append(meas)
        return meas, self.queue[0]


class _Loop:
    """The state of one run between ticks: plant state, wheel masks, step, controller."""

    def __init__(self, sc: Scenario, step_factory: Optional[StepFactory]):
        self.sc = sc
        self.plant = plant = sc.plant()
        n = plant.n
        if step_factory is None:
            def step_factory(mask):
                return AllocationStep(sc.array, plant.wheel_inertia, mask, sc.settings,
                                      limits=plant.limits, friction=plant.friction)
        self.step_factory = step_factory
        self.enabled = (np.ones(n, dtype=bool) if sc.enabled is None
                        else np.array(sc.enabled, dtype=bool))
        self.failed = np.zeros(n, dtype=bool)
        self.stuck = np.zeros(n, dtype=bool)
        self.effect = np.ones(n)               #: per-wheel factor on the limited torque
        self.target_q = sc.target_q
        self.steps = int(round(sc.duration / sc.dt))
        self.sub_dt = sc.dt / int(sc.substeps)
        self.delay_ticks = int(round(sc.tach_delay / sc.dt))
        self.tau_ext = np.asarray(sc.disturbance_B, dtype=float)
        self.eps_t = 1e-9 * sc.dt
        omega0 = np.asarray(sc.initial_omega_B, dtype=float)
        speeds0 = (np.zeros(n) if sc.initial_wheel_speeds is None
                   else np.asarray(sc.initial_wheel_speeds, dtype=float))
        self.x = plant.pack(IDENTITY_Q, omega0, plant.absolute_momenta(omega0, speeds0))
        self.tach = _Tachometers(sc, self.delay_ticks)
        #: Basilisk's Stribeck-branch flags and the speeds of the last command update
        self.stribeck = (np.zeros(n, dtype=bool) if np.any(plant.friction.stribeck_speed > 0)
                         else None)
        self.speeds_before = speeds0
        self.detected = [False] * len(sc.failures)
        self.state = StepState()
        self.events: List[Tuple[float, str]] = []
        self.reports: List[Any] = []
        self.cols = _columns(n, self.steps + 1)
        self.step, self.ctrl = self._build()

    def _build(self):
        """Build the allocation step and the slew law for the enabled wheels."""
        step = self.step_factory(self.enabled.copy())
        ctrl = None
        if self.sc.control == 'attitude':
            usable = self.sc.array.subset(np.nonzero(self.enabled)[0], allow_rank_deficient=True)
            s = self.sc.settings
            ctrl = SlewController(self.plant.inertia_B, self.target_q, usable, s.law,
                                  s.blend_k, self.sc.gains)
        return step, ctrl

    def _detect_failures(self, t: float) -> None:
        """Rebuild the step and the slew law without a failed wheel once it is detected."""
        names = self.sc.array.names
        for i, f in enumerate(self.sc.failures):
            if not self.detected[i] and t >= f.time + f.detection_delay - self.eps_t:
                self.detected[i] = True
                self.enabled[f.wheel] = False
                self.step, self.ctrl = self._build()
                self.state = StepState()
                self.events.append((t, f'allocator rebuilt without wheel {f.wheel} '
                                       f'({names[f.wheel]})'))

    def _fail_wheels(self, t: float, log: bool) -> None:
        """Apply every failure whose time has come."""
        for f in self.sc.failures:
            if not self.failed[f.wheel] and t >= f.time - self.eps_t:
                self.failed[f.wheel] = True
                self.effect[f.wheel] = f.effectiveness
                self.stuck[f.wheel] = f.kind == 'stuck'
                if log:
                    what = {'no_torque': 'failed (no torque)', 'stuck': 'failed (stuck)',
                            'degraded': f'failed (degraded to {f.factor:g} of its torque)'}
                    self.events.append((t, f'wheel {f.wheel} ({self.sc.array.names[f.wheel]}) '
                                           f'{what[f.kind]}'))

    def _stuck(self) -> Optional[np.ndarray]:
        """Return the seized-wheel mask, None when no wheel is stuck (the cheap path)."""
        return self.stuck if self.stuck.any() else None

    def _command_update(self, u: np.ndarray, speeds: np.ndarray) -> np.ndarray:
        """Basilisk's command update: the Stribeck flags, then the limited torque."""
        if self.stribeck is not None:
            self.stribeck = self.plant.friction.next_stribeck(self.stribeck, speeds,
                                                              self.speeds_before)
        self.speeds_before = speeds
        return self.plant.applied_torque(u, speeds, self.effect)

    def _advance(self, k: int, t: float, u: np.ndarray,
                 speeds: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """
        Integrate one control period with ``u`` held.

        :return: (the mean applied motor torque [N m], the mean torque the wheels exerted on
            the body -W dh/dt [N m]); at the last tick what the plant would apply now
        """
        plant, n, sub_dt = self.plant, self.plant.n, self.sub_dt
        if k == self.steps:                    # the last tick: what the plant would apply
            self._fail_wheels(t, log=False)
            ua = plant.applied_torque(u, speeds, self.effect)
            h_dot = plant.derivatives(self.x, ua, self.tau_ext, self.stribeck,
                                      self._stuck())[7:7 + n]
            return ua, -(plant.W @ h_dot)
        u_sum = np.zeros(n)
        h0 = self.x[7:7 + n]
        for s in range(int(self.sc.substeps)):
            self._fail_wheels(t + s * sub_dt, log=True)
            x = self.x
            ua = self._command_update(u, plant.relative_speeds(x[4:7], x[7:7 + n]))
            u_sum += ua
            self.x = plant.rk4(x, sub_dt, ua, self.tau_ext, self.stribeck, self._stuck())
        return u_sum / int(self.sc.substeps), -(plant.W @ (self.x[7:7 + n] - h0)) / self.sc.dt

    def tick(self, k: int, on_tick: Optional[TickHook]) -> None:
        """Run tick k: measure, command, allocate, integrate, record."""
        t = k * self.sc.dt
        self._detect_failures(t)
        plant, n, x = self.plant, self.plant.n, self.x
        q, w, h = x[0:4], x[4:7], x[7:7 + n]
        speeds = plant.relative_speeds(w, h)
        measured, tach = self.tach.read(speeds)
        if self.ctrl is not None:
            h_est = plant.absolute_momenta(w, tach)
            torque_B, e, omega_ref = self.ctrl.command(q, w, plant.W @ h_est)
        else:
            torque_B, omega_ref = None, np.zeros(3)
            e = attitude_error(q, self.target_q)
        if on_tick is not None:
            on_tick(t, q, w, tach, self.cols['u_applied'][k - 1] if k else np.zeros(n))
        u, self.state, rep = self.step.step(
            StepInputs(torque_B=torque_B, wheel_speeds=tach,
                       tach_age=self.delay_ticks * self.sc.dt, dt=self.sc.dt), self.state)
        u_app, delivered = self._advance(k, t, u, speeds)
        self.reports.append(rep)
        row = {'t': t, 'q': q, 'error_deg': math.degrees(float(np.linalg.norm(e))),
               'omega_B': w, 'omega_ref_B': omega_ref, 'wheel_speeds': speeds,
               'wheel_speeds_measured': measured, 'h': h, 'u_applied': u_app,
               'torque_B_achieved': -(plant.W @ u_app), 'torque_B_delivered': delivered,
               'enabled': self.enabled, 'failed': self.failed,
               'momentum_I': quat_to_matrix(q) @ (plant.inertia_B @ w + plant.W @ h),
               'momentum_I_ref': x[7 + n:10 + n], 'energy': plant.kinetic_energy(w, h)}
        for name, value in row.items():
            self.cols[name][k] = value

    def result(self) -> SimResult:
        """Return the record of the run (its ticks up to the last one run)."""
        rows = self.steps + 1
        cols = {name: col[:rows] for name, col in self.cols.items()}
        return SimResult(name=self.sc.name, plant=self.plant, settings=self.sc.settings,
                         dt=self.sc.dt, events=self.events, reports=tuple(self.reports),
                         **cols)


__all__ = ['CONTROL_MODES', 'FAILURE_KINDS', 'Scenario', 'SettledStop', 'SimTimeout',
           'StepFactory', 'TickHook', 'WheelFailure', 'simulate']
