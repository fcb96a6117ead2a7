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
Cost of the answer of one torque command: ``AllocationStep.command`` and the runtime's answer.

Run from the repository root::

    PYTHONPATH=. python3 bench/bench_step.py [--quick] [--markdown] [--old DIR]

The default six-wheel configuration (config/six_wheel.yaml: L-inf, null-space gain 0.5, wheel
speeds given), torque mode. Two cases: one wheel-speed reading for every command (the
tachometer slower than the commands: the step reuses what it built from the reading) and a
new reading before every command (nothing to reuse). The rows: ``command()`` (the step alone),
``answer`` (the runtime's answer to a torque command, its report not built yet) and
``answer + report`` (the node's path for one command, its report built).

Two more rows time this tree's step with real wheels' limits active: the same
commands with a 6 W power limit and a 195 rad/s speed limit on wheels spinning at 150 to 190
rad/s, so that every tick's bounds are tighter than ``max_torque`` (P / |Omega| <= 0.04 N m)
and the exact bounded allocation runs; their ratio is to the old tree's step on the
paper's static limits (the cost the issue bounds at 2x).

With ``--old DIR`` (a copy of an earlier tree holding ``rw_allocator/``) the same calls run
on that code too, in the same process: that tree is imported first and renamed
``rw_old.*`` in ``sys.modules`` (its modules keep their own references), then this tree is
imported. Every row is timed interleaved with the others inside each repeat; a cell is the
median over repeats of the mean per call. The two implementations' torques are compared on
every command timed (bit for bit), and the script fails if one differs.
"""

from __future__ import annotations

import os
import sys
import time
from types import ModuleType, SimpleNamespace
from typing import Callable, Dict, List, Optional, Tuple

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFIG = os.path.join(ROOT, 'config', 'six_wheel.yaml')
MODULES = ('rw_allocator.control.step', 'rw_allocator.config.params_file',
           'rw_allocator.runtime.allocator_runtime')

FULL = {'commands': 400, 'repeats': 41}
QUICK = {'commands': 100, 'repeats': 5}


def load_old(tree: str) -> Dict[str, ModuleType]:
    """
    Import the package of another tree under the name ``rw_old``.

    :param tree: directory holding that tree's ``rw_allocator/``
    :return: module name (as in this tree) -> that tree's module
    """
    if any(name.split('.')[0] == 'rw_allocator' for name in sys.modules):
        raise RuntimeError('load the old tree before rw_allocator is imported')
    sys.path.insert(0, os.path.abspath(tree))
    try:
        mods = {name: __import__(name, fromlist=['_']) for name in MODULES}
    finally:
        sys.path.pop(0)
    origin = os.path.dirname(mods[MODULES[0]].__file__)
    if not origin.startswith(os.path.abspath(tree)):
        raise RuntimeError(f'--old {tree}: imported {origin} instead')
    for name in [n for n in sys.modules if n.split('.')[0] == 'rw_allocator']:
        sys.modules['rw_old' + name[len('rw_allocator'):]] = sys.modules.pop(name)
    return mods


def load_new() -> Dict[str, ModuleType]:
    """Import this tree's modules (module name -> module)."""
    sys.path.insert(0, ROOT)
    return {name: __import__(name, fromlist=['_']) for name in MODULES}


def vector_msg(v) -> SimpleNamespace:
    """Return a duck-typed Vector3Stamped with a zero stamp."""
    return SimpleNamespace(header=SimpleNamespace(stamp=SimpleNamespace(sec=0, nanosec=0)),
                           vector=SimpleNamespace(x=v[0], y=v[1], z=v[2]))


class Case:
    """One implementation on one case: a step and a runtime of the configuration."""

    def __init__(self, mods: Dict[str, ModuleType], torques, speeds, new_speeds: bool):
        """
        Build the step and the runtime of config/six_wheel.yaml.

        :param mods: the implementation's modules (see :data:`MODULES`)
        :param torques: (N, 3) torque commands [N m]
        :param speeds: (N, n) wheel-speed readings [rad/s] (row 0 only unless new_speeds)
        :param new_speeds: a new reading before every command
        """
        step_mod = mods['rw_allocator.control.step']
        cfg = mods['rw_allocator.config.params_file'].load_config(CONFIG)
        self.runtime = mods['rw_allocator.runtime.allocator_runtime'].AllocatorRuntime(cfg, 0)
        self.step = self.runtime.snapshot.step
        self.split = hasattr(self.runtime, 'answer_torque')
        self.inputs_of = step_mod.StepInputs
        self.torques = [t.copy() for t in torques]
        self.msgs = [vector_msg(t.tolist()) for t in torques]
        rows = speeds if new_speeds else speeds[:1].repeat(len(torques), axis=0)
        self.speeds = [s.copy() for s in rows]
        self.speed_msgs = [SimpleNamespace(data=s.tolist()) for s in rows]
        self.new_speeds = new_speeds
        self.now = 1000
        self.runtime.handle_speed_array(self.now, self.speed_msgs[0])
        self.u_step: List = []
        self.u_answer: List = []

    def time_command(self) -> float:
        """Mean ns of ``command()`` over the commands (its own speeds array per reading)."""
        make = self.inputs_of
        inputs = [make(torque_B=t, wheel_speeds=s, tach_age=0.0)
                  for t, s in zip(self.torques, self.speeds)]
        command = self.step.command
        self.u_step = out = []
        t0 = time.perf_counter_ns()
        for i in inputs:
            out.append(command(i)[0])
        return (time.perf_counter_ns() - t0) / len(inputs)

    def time_answer(self, report: bool = False) -> float:
        """
        Mean ns of a torque command's answer, with its report inside the clock when ``report``.

        This tree: ``handle_torque`` up to its first output (the answer), then the rest (the
        report, built when reached). A tree with two calls: ``answer_torque``, then
        ``settle``. The wheel speeds are handled outside the clock, and so is the report
        without ``report`` (the answer alone); with it, the answer plus the report (the
        node's path).
        """
        rt = self.runtime
        total = 0
        self.u_answer = []
        for k, msg in enumerate(self.msgs):
            self.now += 1000
            if self.new_speeds:
                rt.handle_speed_array(self.now, self.speed_msgs[k])
            if self.split:              # a tree whose answer and report are two calls
                t0 = time.perf_counter_ns()
                answer = rt.answer_torque(self.now, msg)[0]
                if report:
                    rt.settle(self.now)
                total += time.perf_counter_ns() - t0
                rt.settle(self.now)
            else:                       # one call; its report is built when reached
                t0 = time.perf_counter_ns()
                reading = iter(rt.handle_torque(self.now, msg))
                answer = next(reading)
                if report:
                    for _ in reading:
                        pass
                total += time.perf_counter_ns() - t0
                for _ in reading:
                    pass
            self.u_answer.append(answer.torques)
        return total / len(self.msgs)

    def time_answer_report(self) -> float:
        """Mean ns of the answer plus the report (the node's path)."""
        return self.time_answer(report=True)


class BoundCase:
    """This tree's step with power and speed limits active on every tick."""

    def __init__(self, mods: Dict[str, ModuleType], torques, speeds, new_speeds: bool):
        """
        Build the step of config/six_wheel.yaml with a power and a speed limit.

        :param mods: this tree's modules
        :param torques: (N, 3) torque commands [N m]
        :param speeds: (N, n) wheel-speed readings [rad/s], near the limits
        :param new_speeds: a new reading before every command
        """
        from rw_allocator.control.wheel_limits import WheelLimits
        step_mod = mods['rw_allocator.control.step']
        cfg = mods['rw_allocator.config.params_file'].load_config(CONFIG)
        arr = cfg.array()
        limits = WheelLimits.of(arr.n, max_torque=arr.tau_max, max_momentum=arr.h_max,
                                inertia=cfg.inertia, power_limit=6.0, max_speed=195.0)
        self.step = step_mod.AllocationStep(arr, cfg.inertia, cfg.enabled, cfg.step_settings(),
                                            limits=limits)
        self.inputs_of = step_mod.StepInputs
        self.torques = [t.copy() for t in torques]
        rows = speeds if new_speeds else speeds[:1].repeat(len(torques), axis=0)
        self.speeds = [s.copy() for s in rows]
        self.u_step: List = []

    time_command = Case.time_command


def run(impls: Dict[str, Dict[str, ModuleType]], counts: Dict[str, int], seed: int
        ) -> Tuple[Dict[Tuple[str, str, str], float], int]:
    """
    Time every (case, what, implementation) interleaved.

    :return: (median ns per cell, (commands compared between the implementations, of them
        equal only after clipping the old tree's one-ulp excess over tau_max))
    """
    import numpy as np
    rng = np.random.default_rng(seed)
    n, count = 6, counts['commands']
    torques = rng.normal(scale=0.1, size=(count, 3))        # inside and outside the envelope
    speeds = rng.uniform(-60.0, 60.0, size=(count, n))
    cases = {(case, name): Case(mods, torques, speeds, case == 'new reading per command')
             for case in ('one reading', 'new reading per command')
             for name, mods in impls.items()}
    rows: List[Tuple[Tuple[str, str, str], Callable[[], float]]] = []
    for (case, name), c in cases.items():
        rows.append(((case, 'command()', name), c.time_command))
        rows.append(((case, 'answer', name), c.time_answer))
        rows.append(((case, 'answer + report', name), c.time_answer_report))
    near = rng.uniform(150.0, 190.0, size=(count, n)) * rng.choice([-1.0, 1.0], (count, n))
    for case in ('one reading', 'new reading per command'):
        bc = BoundCase(impls['new'], torques, near, case == 'new reading per command')
        rows.append(((case, 'command(), bounds active', 'new'), bc.time_command))
    samples: Dict[Tuple[str, str, str], List[float]] = {key: [] for key, _ in rows}
    compared = clipped = 0
    for _ in range(counts['repeats']):
        for key, fn in rows:
            samples[key].append(fn())
        if 'old' in impls:
            for case in ('one reading', 'new reading per command'):
                new, old = cases[(case, 'new')], cases[(case, 'old')]
                tau = new.step.array.tau_max
                for a, b in zip(new.u_step + new.u_answer, old.u_step + old.u_answer):
                    # equal bit for bit, but where the old tree's feedback scaling rounded a
                    # wheel one ulp beyond tau_max: this tree clips that rounding
                    if a.tobytes() != np.clip(b, -tau, tau).tobytes():
                        raise SystemExit(f'{case}: torques differ: {a.tolist()} vs {b.tolist()}')
                    compared += 1
                    clipped += a.tobytes() != b.tobytes()
    return {key: float(np.median(v)) for key, v in samples.items()}, (compared, clipped)


def main(argv: Optional[List[str]] = None) -> int:
    """Time the step and the runtime answer, old and new, and print them side by side."""
    import argparse
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    parser.add_argument('--quick', action='store_true', help='fewer commands and repeats')
    parser.add_argument('--markdown', action='store_true', help='print a Markdown table')
    parser.add_argument('--seed', type=int, default=20260, help='seed of the random draws')
    parser.add_argument('--old', default=None,
                        help='a copy of an earlier tree (holding rw_allocator/) to compare')
    args = parser.parse_args(argv)
    impls = {}
    if args.old:
        impls['old'] = load_old(args.old)
    impls['new'] = load_new()
    counts = QUICK if args.quick else FULL
    result, (compared, clipped) = run(impls, counts, args.seed)
    sep = ' | ' if args.markdown else '  '
    head = ['case', 'what'] + [f'{name} [us]' for name in impls] + (
        ['new / old'] if 'old' in impls else [])
    lines = [head]
    for case in ('one reading', 'new reading per command'):
        for what in ('command()', 'answer', 'answer + report'):
            cells = [result[(case, what, name)] / 1e3 for name in impls]
            row = [case, what] + [f'{x:.1f}' for x in cells]
            if 'old' in impls:
                row.append(f'{cells[1] / cells[0]:.2f}')
            lines.append(row)
        bounded = result[(case, 'command(), bounds active', 'new')] / 1e3
        row = [case, 'command(), bounds active'] + (['-'] if 'old' in impls else []) + [
            f'{bounded:.1f}']
        if 'old' in impls:
            row.append(f'{bounded / (result[(case, "command()", "old")] / 1e3):.2f}')
        lines.append(row)
    widths = [max(len(r[k]) for r in lines) for k in range(len(head))]
    print(f'six-wheel config, torque mode, gain 0.5; {counts["commands"]} commands x '
          f'{counts["repeats"]} interleaved repeats, median of the per-repeat means')
    for k, r in enumerate(lines):
        cells = [c.ljust(w) for c, w in zip(r, widths)]
        print(('| ' + sep.join(cells) + ' |') if args.markdown else sep.join(cells))
        if args.markdown and k == 0:
            print('|' + '|'.join('-' * (w + 2) for w in widths) + '|')
    if compared:
        print(f'torques compared old vs new, bit for bit: {compared} (all equal; {clipped} of '
              f'them after clipping the old one-ulp excess over tau_max)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
