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
Wheel fault detection: false alarms under tachometer glitches, and detection latency.

Run from the repository root::

    PYTHONPATH=. python3 bench/bench_health.py [--quick] [--markdown] [--jobs N]
        [--closed-loop]

The default run drives the :class:`~rw_allocator.control.health.HealthMonitor` (default
settings: loss_threshold 0.3, persistence 1 s, filter_time 0.5 s) directly, one monitor over
hundreds of independent wheels at once (its update is vectorized over the wheels), against a
cheap plant written out here: ``J dOmega/dt = u_delivered + friction(Omega)`` with the node's
default wheel (J 0.02 kg m^2, max_torque 0.2 N m), Coulomb 1 mN m and viscous 5e-6 N m s/rad
friction modelled and the true friction 0.5 to 1.5 times the model (per wheel), integrated by
four Euler steps per reading, the command held between readings. Half the wheels coast (no
command: friction only); the others follow a slow random torque profile (two sines of 0.005
to 0.1 Hz, up to max_torque together) less a speed hold that keeps them within about 200
rad/s. The tachometer reads at 10 or 50 Hz with Gaussian noise (1 sigma, ``--noise``) and
quantization (``--quantization``), and glitches at ``--glitch-rate`` per wheel-minute, each
one of:

* dropout: one reading of 0 rad/s;
* dropout burst: 0 rad/s for 2 readings up to one less than ``persistence`` spans;
* spike: one reading off by +-10^U(0, 3) rad/s (1 to 1000 rad/s, so small spikes inside the
  monitor's outlier bound come too);
* stuck reading: the tachometer repeats its last reading for 1 reading up to one less than
  ``persistence`` spans (a frozen sensor while the wheel moves on).

Glitches are isolated: a wheel's next glitch starts at least ``persistence`` after the last
one ended (back to back they would make one burst as long as a real failure's).

False alarms are wheels that turn failed in the nominal runs (no wheel fails). The failure
runs inject one failure per wheel at a random time in [30, 60] s, glitches and all, and run
60 s past it: *torque lost* (the motor gives nothing), *friction jump* (0.5 max_torque more
friction), *seized* (the wheel stops between two readings and stays stopped), *frozen* (the
speed holds whatever the command). The latency is the detection time less the failure time;
*missed* is a failure not detected in the 60 s. A torque loss shows only while a torque is
asked for: the torque-lost rows are split by the commanded |u| at the failure.

``--closed-loop`` adds the full closed loop of :func:`rw_allocator.sim.loop.simulate` on
nominal slews and injected failures (slow: about 17 minutes on a shared 2-core machine).

Runs are independent and seeded; ``--jobs`` runs them in worker processes (same numbers for
any job count).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import multiprocessing
import time
from typing import Dict, List, Optional, Sequence, Tuple

from benchlib import machine_report, median, parse_args, print_report, Table, unit_vectors
import numpy as np
from rw_allocator.control.friction import FrictionModel
from rw_allocator.control.health import HEALTH_SUSPECT, HealthMonitor, HealthSettings
from rw_allocator.control.wheel_limits import applied_torque, WheelLimits
from rw_allocator.sim.loop import Scenario, simulate, WheelFailure
from rw_allocator.sim.result import SimResult

#: Wheel-hours of the nominal runs per tach rate, and failure runs per kind and rate.
GLITCH_FULL = {'wheel_hours': 1000.0, 'failures': 400}
GLITCH_QUICK = {'wheel_hours': 10.0, 'failures': 60}
RATES = (10.0, 50.0)            #: tachometer rates [Hz]
WHEELS = 500                    #: wheels per monitor (one run)
J = 0.02                        #: wheel inertia [kg m^2] (the node's default)
TAU_MAX = 0.2                   #: max_torque [N m] (the node's default)
COULOMB, VISCOUS = 1e-3, 5e-6   #: modelled friction [N m], [N m s/rad]
HOLD = 0.05                     #: speed hold of the driven wheels [1/s]
SUBSTEPS = 4                    #: Euler steps per reading
GLITCHES = ('dropout', 'dropout burst', 'spike', 'stuck reading')
#: Failure kinds of the latency table.
FAILURES = ('torque lost', 'friction jump', 'seized', 'frozen')
FRICTION_JUMP = 0.5 * TAU_MAX   #: the extra friction of a friction jump [N m]
FAIL_FROM, FAIL_TO, FAIL_AFTER = 30.0, 60.0, 60.0   #: failure time window, run after it [s]


@dataclass(frozen=True)
class Run:
    """One monitor over WHEELS wheels for some simulated time."""

    index: int          #: seeds the run
    rate: float         #: tachometer rate [Hz]
    seconds: float      #: simulated time [s]
    failure: str        #: '' (nominal) or one of FAILURES
    seed: int           #: the benchmark seed
    noise: float        #: tachometer noise, 1 sigma [rad/s]
    quantum: float      #: tachometer quantization [rad/s]
    glitch_rate: float  #: glitches per wheel-minute


@dataclass(frozen=True)
class Result:
    """What the monitor made of one run."""

    run: Run
    failed_at: np.ndarray       #: (WHEELS,) first failed time [s], NaN: never
    t_fail: np.ndarray          #: (WHEELS,) injected failure time [s], NaN: none
    u_fail: np.ndarray          #: (WHEELS,) |commanded torque| at the failure [N m]
    glitches: Dict[str, int]    #: glitches injected, by kind
    outliers: int               #: readings the monitor found outliers
    suspect_s: float            #: wheel-seconds suspect (nominal wheels) [s]
    cpu: float                  #: CPU time of the run [s]


class Tach:
    """A noisy, quantized tachometer of many wheels with glitches, each wheel on its own."""

    def __init__(self, rng: np.random.Generator, n: int, run: Run, persistence: float):
        """Set up the glitch draws: rate per reading, longest burst shorter than persistence."""
        self.rng, self.n, self.run = rng, n, run
        self.p_start = run.glitch_rate / 60.0 / run.rate
        self.longest = max(1, int(math.ceil(persistence * run.rate)) - 1)
        self.kind = np.full(n, -1)      # glitch in progress (index of GLITCHES), -1 none
        self.left = np.zeros(n, dtype=int)
        self.quiet = np.zeros(n, dtype=int)     # readings before the next glitch may start
        self.last = np.zeros(n)
        self.counts = dict.fromkeys(GLITCHES, 0)

    def read(self, omega: np.ndarray) -> np.ndarray:
        """Return one reading of every wheel (the true speeds ``omega``)."""
        rng, run = self.rng, self.run
        clean = omega + run.noise * rng.standard_normal(self.n)
        if run.quantum:
            clean = run.quantum * np.round(clean / run.quantum)
        start = (self.left == 0) & (self.quiet == 0) & (rng.random(self.n) < self.p_start)
        self.quiet[self.quiet > 0] -= 1
        if start.any():
            idx = np.flatnonzero(start)
            kinds = rng.integers(len(GLITCHES), size=idx.size)
            span = rng.integers(1, self.longest + 1, size=idx.size)
            burst = rng.integers(2, self.longest + 1, size=idx.size) if self.longest >= 2 \
                else np.ones(idx.size, dtype=int)
            self.kind[idx] = kinds
            self.left[idx] = np.select([kinds == 1, kinds == 3], [burst, span], 1)
            # isolated: persistence of clean readings after each glitch
            self.quiet[idx] = self.left[idx] + self.longest + 1
            for k in kinds.tolist():
                self.counts[GLITCHES[k]] += 1
        out = clean
        active = self.left > 0
        if active.any():
            out = clean.copy()
            kind = self.kind
            zero = active & ((kind == 0) | (kind == 1))
            out[zero] = 0.0
            spike = active & (kind == 2)
            if spike.any():
                m = spike.sum()
                out[spike] += rng.choice((-1.0, 1.0), m) * 10.0 ** rng.uniform(0.0, 3.0, m)
            stuck = active & (kind == 3)
            out[stuck] = self.last[stuck]
            self.left[active] -= 1
        self.last = out
        return out


def true_friction(omega: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """Friction torque on the wheels [N m]: the model's, scaled per wheel."""
    return -scale * (COULOMB * np.sign(omega) + VISCOUS * omega)


def glitch_run(run: Run) -> Result:
    """
    Fly WHEELS independent wheels with the monitor reading every tachometer sample.

    :param run: the run
    :return: what the monitor made of it
    """
    t0 = time.process_time()
    n = WHEELS
    rng = np.random.default_rng([run.seed, run.index, int(run.rate),
                                 FAILURES.index(run.failure) + 1 if run.failure else 0])
    settings = HealthSettings(mode='report')
    limits = WheelLimits.of(n, max_torque=TAU_MAX, max_momentum=J * 400.0, inertia=J)
    mon = HealthMonitor(settings, limits, FrictionModel.of(n, coulomb=COULOMB,
                                                           viscous=VISCOUS))
    tach = Tach(rng, n, run, settings.persistence)
    scale = rng.uniform(0.5, 1.5, n)
    omega = rng.uniform(-150.0, 150.0, n)
    driven = np.ones(n, dtype=bool) if run.failure else rng.random(n) < 0.5
    amp = rng.uniform(0.0, 1.0, (2, n)) * TAU_MAX / 2.0
    freq = 2.0 * math.pi * rng.uniform(0.005, 0.1, (2, n))
    phase = rng.uniform(0.0, 2.0 * math.pi, (2, n))
    t_fail = (np.round(rng.uniform(FAIL_FROM, FAIL_TO, n) * run.rate) / run.rate
              if run.failure else np.full(n, math.nan))
    u_fail = np.full(n, math.nan)
    failed_at = np.full(n, math.nan)
    frozen = np.full(n, math.nan)
    on = np.ones(n, dtype=bool)
    state, u = mon.initial(), np.zeros(n)
    dt = 1.0 / run.rate
    h = dt / SUBSTEPS
    suspect = 0.0
    for k in range(int(round(run.seconds * run.rate))):
        t = k * dt
        state, verdict = mon.update(state, t, tach.read(omega), u, on)
        if verdict.newly_failed:
            failed_at[list(verdict.newly_failed)] = t
        if not run.failure:
            suspect += dt * np.count_nonzero(verdict.status == HEALTH_SUSPECT)
        # the command of the next interval: the profile less the speed hold
        prof = (amp * np.sin(freq * t + phase)).sum(axis=0)
        u = np.where(driven, np.clip(prof - HOLD * J * omega, -TAU_MAX, TAU_MAX), 0.0)
        broken = t >= t_fail - 1e-9                 # from this interval on
        just = broken & np.isnan(u_fail)
        u_fail[just] = np.abs(u[just])
        frozen[just] = omega[just]
        delivered, extra = u, 0.0
        if run.failure == 'torque lost':
            delivered = np.where(broken, 0.0, u)
        elif run.failure == 'friction jump':
            extra = np.where(broken, -FRICTION_JUMP, 0.0)
        for _ in range(SUBSTEPS):
            f = true_friction(omega, scale) + extra * np.sign(omega)
            omega = omega + (delivered + f) * (h / J)
        if run.failure == 'seized':
            omega = np.where(broken, 0.0, omega)
        elif run.failure == 'frozen':
            omega = np.where(broken, frozen, omega)
    outliers = int(getattr(state, 'outliers', np.zeros(1)).sum())
    return Result(run, failed_at, t_fail, u_fail, dict(tach.counts), outliers, suspect,
                  time.process_time() - t0)


def glitch_runs(cfg: Dict[str, float], seed: int, noise: float, quantum: float,
                glitch_rate: float) -> List[Run]:
    """
    List the runs: nominal wheel-hours per rate, then the failure runs per kind and rate.

    :param cfg: ``wheel_hours`` and ``failures`` (wheels per kind and rate)
    :param seed: the benchmark seed
    :param noise: tachometer noise [rad/s]
    :param quantum: tachometer quantization [rad/s]
    :param glitch_rate: glitches per wheel-minute
    :return: the runs
    """
    out = []
    for rate in RATES:
        chunks = max(1, int(math.ceil(cfg['wheel_hours'] * 3600.0 / WHEELS / 3600.0)))
        seconds = cfg['wheel_hours'] * 3600.0 / WHEELS / chunks
        out += [Run(i, rate, seconds, '', seed, noise, quantum, glitch_rate)
                for i in range(chunks)]
    for failure in FAILURES:
        for rate in RATES:
            out += [Run(i, rate, FAIL_TO + FAIL_AFTER, failure, seed, noise, quantum,
                        glitch_rate) for i in range(int(math.ceil(cfg['failures'] / WHEELS)))]
    return out


def false_alarm_table(results: Sequence[Result], persistence: float) -> Table:
    """Tabulate the false alarms of the nominal runs, one row per tach rate."""
    table = Table('False alarms on healthy wheels with tachometer glitches (half the wheels '
                  'coasting, half driven)',
                  ['tach Hz', 'wheel-hours', 'glitches', 'outliers', 'failed (false)',
                   'per wheel-hour', 'suspect wheel-s per wheel-hour'],
                  notes=['glitches: ' + ', '.join(
                      f'{g} {sum(r.glitches[g] for r in results):,}' for g in GLITCHES)
                      + f' (bursts span less than persistence, {persistence:g} s);',
                      "outliers: readings the monitor found beyond the wheel's physics and "
                      'did not take as evidence.'])
    for rate in RATES:
        mine = [r for r in results if r.run.rate == rate]
        hours = sum(r.run.seconds for r in mine) * WHEELS / 3600.0
        alarms = int(sum(np.count_nonzero(np.isfinite(r.failed_at)) for r in mine))
        table.add(f'{rate:g}', f'{hours:,.0f}', f'{sum(sum(r.glitches.values()) for r in mine):,}',
                  f'{sum(r.outliers for r in mine):,}', f'{alarms}',
                  f'{alarms / hours:.3g}' if hours else '-',
                  f'{sum(r.suspect_s for r in mine) / hours:.3g}' if hours else '-')
    return table


def latency_rows(results: Sequence[Result], failure: str
                 ) -> List[Tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """Split a failure kind's wheels into rows: (label, latency, detected, false) arrays."""
    mine = [r for r in results if r.run.failure == failure]
    if not mine:
        return []
    t_fail = np.concatenate([r.t_fail for r in mine])
    failed = np.concatenate([r.failed_at for r in mine])
    u = np.concatenate([r.u_fail for r in mine])
    lat = failed - t_fail
    bins = [('', np.ones(u.shape, dtype=bool))]
    if failure == 'torque lost':
        bins = [(' (|u| >= 0.5 max_torque)', u >= 0.5 * TAU_MAX),
                (' (0.3 to 0.5 max_torque)', (u >= 0.3 * TAU_MAX) & (u < 0.5 * TAU_MAX)),
                (' (|u| < 0.3 max_torque)', u < 0.3 * TAU_MAX)]
    return [(failure + label, lat[m], m.sum(), np.count_nonzero(lat[m] < 0.0))
            for label, m in bins]


def latency_table(results: Sequence[Result], persistence: float) -> Table:
    """Tabulate the detection latency of the failure runs, one row per kind, rate and bin."""
    table = Table(f'Detection latency of a real failure (failure at a random time in '
                  f'[{FAIL_FROM:g}, {FAIL_TO:g}] s, glitches and all, {FAIL_AFTER:g} s after it)',
                  ['failure', 'tach Hz', 'wheels', 'missed', 'early (false)',
                   'median s', 'max s', 'within P + 2 periods'],
                  notes=[f'latency: detection time less failure time; P: persistence '
                         f'({persistence:g} s); missed: not detected in {FAIL_AFTER:g} s; '
                         'early: failed before the failure (a false alarm);',
                         '|u|: the commanded torque at the failure (a loss of torque that is '
                         'not asked for cannot be seen).'])
    for failure in FAILURES:
        for rate in RATES:
            mine = [r for r in results if r.run.rate == rate]
            for label, lat, count, early in latency_rows(mine, failure):
                seen = lat[np.isfinite(lat) & (lat >= 0.0)]
                missed = int(count - np.count_nonzero(np.isfinite(lat)))
                bound = persistence + 2.0 / rate + 1e-9
                table.add(label, f'{rate:g}', f'{count}', f'{missed}', f'{early}',
                          f'{np.median(seen):.2f}' if seen.size else '-',
                          f'{seen.max():.2f}' if seen.size else '-',
                          f'{100.0 * np.count_nonzero(seen <= bound) / max(count, 1):.0f} %')
    return table


# ---------------------------------------------------------------------- the closed loop
#: The closed loop (``--closed-loop``): nominal simulated seconds, failure runs per kind.
LOOP_FULL = {'nominal_seconds': 1.0e5, 'failures': 20}
LOOP_QUICK = {'nominal_seconds': 2.0e3, 'failures': 4}

#: Failure kinds of the latency table: (label, WheelFailure kind, factor).
LOOP_KINDS = (('stuck', 'stuck', 0.0), ('no torque', 'no_torque', 0.0),
              ('50 % torque loss', 'degraded', 0.5))

FAIL_DURATION = 260.0  #: length of a failure run: the 90 deg slew ends near 182 s [s]
FAIL_WINDOW = 150.0    #: failures happen in [5, this] s of the slew [s]


@dataclass(frozen=True)
class Case:
    """One closed-loop run (``--closed-loop``)."""

    index: int                 #: seeds the run
    kind: str                  #: 'nominal' or a WheelFailure kind
    factor: float              #: degraded factor
    seed: int                  #: the benchmark seed
    noise: float               #: tachometer noise, 1 sigma [rad/s]
    quantum: float             #: tachometer quantization [rad/s]


@dataclass(frozen=True)
class Outcome:
    """What the monitor made of one run."""

    case: Case
    seconds: float                          #: simulated time [s]
    events: Tuple[Tuple[float, int], ...]   #: (time [s], wheel) of each wheel turning failed
    suspect_seconds: float                  #: wheel-seconds spent suspect [s]
    min_effectiveness: float                #: lowest effectiveness of a healthy wheel [-]
    max_residual: float       #: largest |residual| / max_torque of a healthy wheel [-]
    failure: Optional[Tuple[float, int]]    #: (time [s], wheel) of the injected failure
    excited_at: float                       #: first excited tick at or after it [s] (NaN)
    excited: float                          #: fraction of wheel-readings with an estimate
    cpu: float                              #: CPU time of the run, loop and monitor [s]


def scenario(case: Case) -> Tuple[Scenario, Optional[Tuple[float, int]]]:
    """
    Build the scenario of a case.

    :param case: the case
    :return: the scenario and the injected failure (time [s], wheel), or None
    """
    rng = np.random.default_rng([case.seed, case.index, 0 if case.kind == 'nominal' else 1])
    axis = tuple(float(a) for a in unit_vectors(1, rng)[0])
    noise = {'tach_noise': case.noise, 'tach_quantization': case.quantum,
             'seed': int(rng.integers(2**31))}
    if case.kind == 'nominal':
        angle = float(rng.uniform(20.0, 180.0))
        speeds = tuple(float(s) for s in rng.uniform(-60.0, 60.0, 6))
        return Scenario(name=f'nominal{case.index}', slew_axis_B=axis, slew_angle_deg=angle,
                        duration=round(150.0 + 2.0 * angle), initial_wheel_speeds=speeds,
                        **noise), None
    t_fail = round(float(rng.uniform(5.0, FAIL_WINDOW)), 1)
    wheel = int(rng.integers(6))
    fail = WheelFailure(time=t_fail, wheel=wheel, detection_delay=math.inf,
                        kind=case.kind, factor=case.factor)
    return Scenario(name=f'{case.kind}{case.index}', slew_axis_B=axis, slew_angle_deg=90.0,
                    duration=FAIL_DURATION, failures=(fail,), **noise), (t_fail, wheel)


def watch(result: SimResult, tach: np.ndarray, failure: Optional[Tuple[float, int]]
          ) -> Tuple[List[Tuple[float, int]], float, float, float, float]:
    """
    Run the monitor over a finished run, tick by tick, as a node would.

    :param result: the run
    :param tach: (K, n) the tachometer reading of every tick [rad/s]
    :param failure: (time [s], wheel) of the injected failure, or None
    :return: failed events, suspect wheel-seconds, lowest effectiveness and largest
        |residual| / max_torque of the healthy wheels, first excited time of the failed wheel
        after its failure, fraction of wheel-readings with an effectiveness estimate
    """
    plant = result.plant
    settings = HealthSettings(mode='report')
    mon = HealthMonitor(settings, plant.limits, plant.friction)
    healthy = np.ones(plant.n, dtype=bool)
    if failure is not None:
        healthy[failure[1]] = False
    tau = plant.limits.max_torque
    gate = settings.min_excitation * tau
    u_cmd, t = result.u_cmd, result.t
    state = mon.initial()
    u_model = np.zeros(plant.n)
    events, suspect, low, high, excited_at, estimates = [], 0.0, math.inf, 0.0, math.nan, 0
    for k in range(t.shape[0]):
        state, verdict = mon.update(state, t[k], tach[k], u_model, result.enabled[k])
        events += [(float(t[k]), w) for w in verdict.newly_failed]
        suspect += result.dt * np.count_nonzero(verdict.status == HEALTH_SUSPECT)
        eff = verdict.effectiveness[healthy]
        estimates += int(np.count_nonzero(np.isfinite(verdict.effectiveness)))
        if np.any(np.isfinite(eff)):
            low = min(low, float(np.nanmin(eff)))
        high = max(high, float(np.max(np.abs(verdict.residual[healthy]) / tau[healthy])))
        u_model = applied_torque(u_cmd[k], tach[k], plant.limits)
        if failure is not None and math.isnan(excited_at) and t[k] >= failure[0] - 1e-9 \
                and abs(u_model[failure[1]]) >= gate[failure[1]]:
            excited_at = float(t[k])
    return events, suspect, low, high, excited_at, estimates / tach.size


def run_case(case: Case) -> Outcome:
    """
    Simulate one case and run the monitor over it.

    :param case: the case
    :return: the outcome
    """
    t0 = time.process_time()
    sc, failure = scenario(case)
    readings: List[np.ndarray] = []
    result = simulate(sc, on_tick=lambda t, q, w, speeds, u: readings.append(np.copy(speeds)))
    events, suspect, low, high, excited_at, excited = watch(result, np.array(readings), failure)
    return Outcome(case, sc.duration, tuple(events), suspect, low, high, failure, excited_at,
                   excited, time.process_time() - t0)


def cases(cfg: Dict[str, float], seed: int, noise: float, quantum: float) -> List[Case]:
    """
    List the runs: nominal slews up to the simulated-time target, then the failures.

    :param cfg: ``nominal_seconds`` and ``failures`` (per kind)
    :param seed: the benchmark seed
    :param noise: tachometer noise [rad/s]
    :param quantum: tachometer quantization [rad/s]
    :return: the cases
    """
    out, total, i = [], 0.0, 0
    while total < cfg['nominal_seconds']:
        c = Case(i, 'nominal', 1.0, seed, noise, quantum)
        total += scenario(c)[0].duration
        out.append(c)
        i += 1
    for _, kind, factor in LOOP_KINDS:
        out += [Case(i, kind, factor, seed, noise, quantum) for i in range(cfg['failures'])]
    return out


def loop_nominal_table(runs: Sequence[Outcome]) -> Table:
    """Tabulate the false alarms of the nominal runs."""
    seconds = sum(r.seconds for r in runs)
    alarms = sum(len(r.events) for r in runs)
    table = Table(f'False alarms on nominal slews ({len(runs)} runs, {seconds:,.0f} s '
                  'simulated, 6 wheels)',
                  ['simulated s', 'failed (false)', 'per 1e5 s', 'suspect wheel-s',
                   'excited %', 'lowest effectiveness', 'largest |residual| / max_torque'],
                  notes=['failed at an effectiveness below 0.7 or |residual| above '
                         '0.3 max_torque for 1 s (defaults); excited: wheel-readings with an '
                         'effectiveness estimate;', 'effectiveness and residual: the extremes '
                         'over every wheel and tick.'])
    table.add(f'{seconds:,.0f}', f'{alarms}', f'{alarms / seconds * 1e5:.2f}',
              f'{sum(r.suspect_seconds for r in runs):.1f}',
              f'{100 * sum(r.excited * r.seconds for r in runs) / seconds:.0f}',
              f'{min(r.min_effectiveness for r in runs):.3f}',
              f'{max(r.max_residual for r in runs):.4f}')
    return table


def loop_latency_table(runs: Sequence[Outcome]) -> Table:
    """Tabulate the detection latency of the failure runs, one row per kind."""
    table = Table('Detection latency of an injected failure (90 deg slew, random axis, wheel '
                  f'and failure time in [5, {FAIL_WINDOW:g}] s)',
                  ['failure', 'runs', 'detected', 'wrong wheel', 'median s', 'max s',
                   'excited median s', 'excited max s'],
                  notes=['detected: the failed wheel turned failed before the end of the run '
                         f'({FAIL_DURATION:g} s); '
                         'wrong wheel: another wheel turned failed (a false alarm);',
                         'excited: latency from the first tick after the failure with '
                         '|modelled torque| >= min_excitation * max_torque.'])
    for label, kind, _ in LOOP_KINDS:
        mine = [r for r in runs if r.case.kind == kind]
        lat, exc, wrong = [], [], 0
        for r in mine:
            t_fail, wheel = r.failure
            hits = [t for t, w in r.events if w == wheel]
            wrong += sum(1 for _, w in r.events if w != wheel)
            if hits:
                lat.append(hits[0] - t_fail)
                if math.isfinite(r.excited_at):
                    exc.append(hits[0] - r.excited_at)

        def cell(values, fn):
            return f'{fn(values):.1f}' if values else '-'
        table.add(label, f'{len(mine)}', f'{len(lat)}', f'{wrong}', cell(lat, median),
                  cell(lat, max), cell(exc, median), cell(exc, max))
    return table


def run_all(fn, todo: Sequence, jobs: int) -> list:
    """
    Run ``fn`` on every item, in worker processes when ``jobs > 1``, in the order given.

    :param fn: the function of one item (a run or a case)
    :param todo: the items
    :param jobs: worker processes
    :return: the results, in the order of ``todo``
    """
    if jobs <= 1:
        return [fn(c) for c in todo]
    with multiprocessing.get_context('fork').Pool(jobs) as pool:
        return list(pool.imap(fn, todo, chunksize=1))


def main(argv=None) -> int:
    """
    Run the fault-detection benchmark and print its tables.

    :param argv: command-line arguments (default ``sys.argv[1:]``)
    :return: 0
    """
    def extra(parser):
        parser.add_argument('--jobs', type=int, default=2,
                            help='worker processes (default %(default)s)')
        parser.add_argument('--noise', type=float, default=0.01,
                            help='tachometer noise, 1 sigma [rad/s] (default %(default)s)')
        parser.add_argument('--quantization', type=float, default=0.01,
                            help='tachometer quantization [rad/s] (default %(default)s)')
        parser.add_argument('--glitch-rate', type=float, default=1.0,
                            help='tachometer glitches per wheel-minute (default %(default)s)')
        parser.add_argument('--closed-loop', action='store_true',
                            help='also run the closed loop of the simulator (slow)')
    args = parse_args('Benchmark wheel fault detection: glitches, false alarms, latency.',
                      argv, extra)
    cfg = dict(GLITCH_QUICK if args.quick else GLITCH_FULL)
    settings = dict(cfg, tach_rates=RATES, wheels_per_run=WHEELS, tach_noise=args.noise,
                    tach_quantization=args.quantization, glitch_rate=args.glitch_rate,
                    jobs=args.jobs, seed=args.seed, quick=args.quick,
                    closed_loop=args.closed_loop)
    print_report(machine_report('rw_allocator wheel fault detection benchmark', settings),
                 args.markdown)
    persistence = HealthSettings().persistence
    todo = glitch_runs(cfg, args.seed, args.noise, args.quantization, args.glitch_rate)
    t0 = time.perf_counter()
    out = run_all(glitch_run, todo, args.jobs)
    wall = time.perf_counter() - t0
    false_alarm_table([r for r in out if not r.run.failure], persistence).show(args.markdown)
    latency_table([r for r in out if r.run.failure], persistence).show(args.markdown)
    readings = sum(r.run.seconds * r.run.rate for r in out) * WHEELS
    print(f'{len(out)} runs, {readings:,.0f} wheel-readings in {wall:.0f} s wall with '
          f'{args.jobs} jobs ({sum(r.cpu for r in out) / readings * 1e9:.0f} ns CPU per '
          'wheel-reading, plant and monitor)\n')
    if args.closed_loop:
        loop_cfg = dict(LOOP_QUICK if args.quick else LOOP_FULL)
        cases_todo = cases(loop_cfg, args.seed, args.noise, args.quantization)
        t0 = time.perf_counter()
        loop = run_all(run_case, cases_todo, args.jobs)
        wall = time.perf_counter() - t0
        loop_nominal_table([r for r in loop if r.case.kind == 'nominal']).show(args.markdown)
        loop_latency_table([r for r in loop if r.case.kind != 'nominal']).show(args.markdown)
        ticks = sum(r.seconds for r in loop) / Scenario(name='default').dt
        print(f'closed loop: {len(loop)} runs, {ticks:,.0f} ticks in {wall:.0f} s wall with '
              f'{args.jobs} jobs ({sum(r.cpu for r in loop) / ticks * 1e6:.0f} us CPU per '
              'tick, loop and monitor)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
