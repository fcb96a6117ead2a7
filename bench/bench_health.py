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
Wheel fault detection in the closed loop: false alarms on nominal slews, detection latency.

Run from the repository root::

    PYTHONPATH=. python3 bench/bench_health.py [--quick] [--markdown] [--jobs N]

Every run is the full closed loop of :func:`rw_allocator.sim.loop.simulate` (default
spacecraft and six-wheel array, L-inf, 10 Hz, the scenario's default friction) with a noisy,
quantized tachometer. The :class:`~rw_allocator.control.health.HealthMonitor` (default
settings) reads what a node reads: the tachometer reading of each tick (``on_tick``) and the
modelled applied torque ``applied_torque(u_cmd, speeds, limits)`` of the command that held
since the previous tick (the step's commands in the result). It only reports: the loop keeps
commanding a failed wheel, as a node in ``health.mode: report`` does.

* Nominal: rest-to-rest slews, seeded random axis and angle (20 to 180 deg), random initial
  wheel speeds (+-60 rad/s, so the null-space feedback and the friction's zero crossings take
  part), until the simulated time reaches the target (1e5 s). A false alarm is a wheel that
  turns failed; the table also gives the time spent suspect and the margins (lowest
  effectiveness, largest residual).
* Failures: a 260 s run of a 90 deg slew about a random axis (the slew ends near 182 s), one
  random wheel failing at a random time in [5, 150] s (stuck, no torque, 50 % torque loss).
  Latency is detection time minus failure time; "excited" latency counts from the first tick
  after the failure at which the wheel's modelled torque reached ``min_excitation *
  max_torque`` (a monitor cannot see a loss of torque that is not asked for).

Runs are independent and seeded by their index; ``--jobs`` runs them in worker processes
(same numbers for any job count).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
import multiprocessing
import time
from typing import Dict, List, Optional, Sequence, Tuple

from benchlib import machine_report, median, parse_args, print_report, Table, unit_vectors
import numpy as np
from rw_allocator.control.health import HEALTH_SUSPECT, HealthMonitor, HealthSettings
from rw_allocator.control.wheel_limits import applied_torque
from rw_allocator.sim.loop import Scenario, simulate, WheelFailure
from rw_allocator.sim.result import SimResult

FULL = {'nominal_seconds': 1.0e5, 'failures': 20}
QUICK = {'nominal_seconds': 2.0e3, 'failures': 4}

#: Failure kinds of the latency table: (label, WheelFailure kind, factor).
KINDS = (('stuck', 'stuck', 0.0), ('no torque', 'no_torque', 0.0),
         ('50 % torque loss', 'degraded', 0.5))

FAIL_DURATION = 260.0  #: length of a failure run: the 90 deg slew ends near 182 s [s]
FAIL_WINDOW = 150.0    #: failures happen in [5, this] s of the slew [s]


@dataclass(frozen=True)
class Case:
    """One closed-loop run of the benchmark."""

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
    for _, kind, factor in KINDS:
        out += [Case(i, kind, factor, seed, noise, quantum) for i in range(cfg['failures'])]
    return out


def run_all(todo: Sequence[Case], jobs: int) -> List[Outcome]:
    """
    Run the cases, in worker processes when ``jobs > 1``, in the order given.

    :param todo: the cases
    :param jobs: worker processes
    :return: the outcomes, in the order of ``todo``
    """
    if jobs <= 1:
        return [run_case(c) for c in todo]
    with multiprocessing.get_context('fork').Pool(jobs) as pool:
        return list(pool.imap(run_case, todo, chunksize=1))


def nominal_table(runs: Sequence[Outcome]) -> Table:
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


def latency_table(runs: Sequence[Outcome]) -> Table:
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
    for label, kind, _ in KINDS:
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
    args = parse_args('Benchmark wheel fault detection in the closed loop.', argv, extra)
    cfg = dict(QUICK if args.quick else FULL)
    settings = dict(cfg, tach_noise=args.noise, tach_quantization=args.quantization,
                    jobs=args.jobs, seed=args.seed, quick=args.quick)
    print_report(machine_report('rw_allocator wheel fault detection benchmark', settings),
                 args.markdown)
    todo = cases(cfg, args.seed, args.noise, args.quantization)
    t0 = time.perf_counter()
    out = run_all(todo, args.jobs)
    wall = time.perf_counter() - t0
    nominal_table([r for r in out if r.case.kind == 'nominal']).show(args.markdown)
    latency_table([r for r in out if r.case.kind != 'nominal']).show(args.markdown)
    ticks = sum(r.seconds for r in out) / Scenario(name='default').dt
    print(f'{len(out)} runs, {ticks:,.0f} ticks in {wall:.0f} s wall with {args.jobs} jobs '
          f'({sum(r.cpu for r in out) / ticks * 1e6:.0f} us CPU per tick, loop and monitor)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
