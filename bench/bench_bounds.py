#!/usr/bin/env python3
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
Count the commands that break a wheel limit, against a sub-stepped plant outside the package.

Usage::

    PYTHONPATH=. python3 bench/bench_bounds.py [--steps 100000] [--old DIR] [--markdown]

Truth: ``test/wheel_plant.py`` (Basilisk's ``ConfigureRWRequests`` limiting at each effector
update, the speed integrated exactly between updates, the power checked at every instant),
never the package's own wheel model. Two experiments, on the default six-wheel pyramid with
the shipped limits (0.2 N m, 15 W, 190 rad/s, J 0.02 kg m^2):

* ``one tick``: random steps of :class:`AllocationStep` (random torque commands up to twice
  the envelope, wheel speeds half within 3 rad/s of zero and half anywhere up to
  ``max_speed``, a fresh reading, periods of 50, 10, 1, 0.1 and 0.05 Hz, 1, 10 or 100
  effector updates per period); a step breaks a limit when an update changes one of its
  wheel commands or a wheel passes ``max_speed``, ``max_momentum`` or ``P`` at some instant.
* ``reused reading``: the runtime at 50 Hz commands driving the wheels out toward
  ``max_speed``, the tachometer read from the plant at 2.5, 5, 10 and 50 Hz (10 effector
  updates per command): the commands changed by the plant's limiting and the peak speed.

With ``--old DIR`` (a tree holding another ``rw_allocator/``) the same experiments run in a
subprocess on that tree, and the table shows both side by side. Seeded: the counts repeat.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from types import SimpleNamespace
from typing import Dict, List

from benchlib import Table

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RATES_HZ = (50.0, 10.0, 1.0, 0.1, 0.05)
UPDATES = (1, 10, 100)
TACH_HZ = (2.5, 5.0, 10.0, 50.0)
SHIPPED = {'max_torque': 0.2, 'power_limit': 15.0, 'max_speed': 190.0, 'inertia': 0.02}
NS = 1_000_000_000


def one_tick(steps: int, seed: int) -> Dict[str, int]:
    """Run random steps and count those that break a limit, per period and in all."""
    import numpy as np
    from rw_allocator.config.config import config_from_parameters
    from rw_allocator.control.step import StepInputs
    from rw_allocator.runtime.snapshot import build_step
    from wheel_plant import violations

    config = config_from_parameters({'power_limit': [SHIPPED['power_limit']],
                                     'max_speed': [SHIPPED['max_speed']]})
    step = build_step(config)
    lim = step.limits
    rng = np.random.default_rng(seed)
    bad = {f'{hz:g} Hz': 0 for hz in RATES_HZ}
    for k in range(steps):
        hz = RATES_HZ[k % len(RATES_HZ)]
        n = len(lim.max_torque)
        if k % 2:
            speeds = rng.uniform(-3.0, 3.0, n)
        else:
            speeds = rng.uniform(-SHIPPED['max_speed'], SHIPPED['max_speed'], n)
        torque_B = rng.normal(size=3) * rng.uniform(0.0, 0.8)
        u = step.step(StepInputs(torque_B=torque_B, wheel_speeds=speeds, tach_age=0.0,
                                 dt=1.0 / hz))[0]
        updates = UPDATES[(k // len(RATES_HZ)) % len(UPDATES)]
        bad[f'{hz:g} Hz'] += int(violations(u, speeds, 1.0 / hz, updates, lim).any())
    bad['all'] = sum(bad.values())
    return bad


def reused_reading(seconds: float = 4.0) -> Dict[str, List[float]]:
    """Drive the wheels out with a slow tachometer: commands changed and the peak speed."""
    import numpy as np
    from rw_allocator.config.config import config_from_parameters
    from rw_allocator.runtime.allocator_runtime import AllocatorRuntime
    from rw_allocator.runtime.outputs import CommandOutput
    from wheel_plant import limited

    def stamped(t_ns):
        return SimpleNamespace(stamp=SimpleNamespace(sec=t_ns // NS, nanosec=t_ns % NS))

    out = {}
    t0, period, updates = 1_700_000_000 * NS, NS // 50, 10
    for tach_hz in TACH_HZ:
        rt = AllocatorRuntime(config_from_parameters(
            {'power_limit': [SHIPPED['power_limit']], 'max_speed': [SHIPPED['max_speed']]}), t0)
        names, j = list(rt.config.wheel_names), SHIPPED['inertia']
        W = rt.snapshot.step.array.W
        torque_B = -(W @ np.full(len(names), 0.15))
        omega = np.array([170.0, 175.0, 180.0, 185.0, 188.0, 189.5])
        every, changed, peak = int(round(50.0 / tach_hz)), 0, 0.0
        for k in range(int(seconds * 50)):
            now = t0 + k * period
            if k % every == 0:
                rt.handle_joint_state(now, SimpleNamespace(
                    header=stamped(now), name=names, velocity=[float(w) for w in omega]))
            x, y, z = (float(c) for c in torque_B)
            outs = rt.handle_torque(now, SimpleNamespace(
                header=stamped(0), vector=SimpleNamespace(x=x, y=y, z=z)))
            u = [o for o in outs if isinstance(o, CommandOutput)][0].torques
            hit = False
            for _ in range(updates):
                applied = np.array([limited(u[i], omega[i], SHIPPED['max_torque'], 0.0,
                                            SHIPPED['power_limit'], SHIPPED['max_speed'])
                                    for i in range(len(names))])
                hit = hit or bool(np.any(np.abs(applied - u) > 1e-12))
                omega = omega + applied * (period / NS / updates) / j
                peak = max(peak, float(np.max(np.abs(omega))))
            changed += int(hit)
        out[f'{tach_hz:g} Hz'] = [changed, int(seconds * 50), peak]
    return out


def measure(steps: int, seed: int) -> dict:
    """Both experiments on the tree imported."""
    sys.path.insert(0, os.path.join(ROOT, 'test'))
    return {'one_tick': one_tick(steps, seed), 'reused': reused_reading()}


def measure_tree(tree: str, steps: int, seed: int) -> dict:
    """Run :func:`measure` in a subprocess that imports ``rw_allocator`` from ``tree``."""
    env = dict(os.environ, PYTHONPATH=os.path.abspath(tree))
    got = subprocess.run([sys.executable, os.path.abspath(__file__), '--json', '--steps',
                          str(steps), '--seed', str(seed)], env=env, check=True,
                         capture_output=True, text=True)
    return json.loads(got.stdout)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--steps', type=int, default=100_000)
    parser.add_argument('--seed', type=int, default=18)
    parser.add_argument('--old', default=None, help='a tree holding another rw_allocator/')
    parser.add_argument('--markdown', action='store_true')
    parser.add_argument('--json', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.json:
        print(json.dumps(measure(args.steps, args.seed)))
        return 0
    trees = {'this tree': measure_tree(ROOT, args.steps, args.seed)}
    if args.old:
        trees['old'] = measure_tree(args.old, args.steps, args.seed)
    names = list(trees)
    per = args.steps / len(RATES_HZ)
    rows = [[key, f'{per:,.0f}'] + [str(trees[t]['one_tick'][key]) for t in names]
            for key in trees[names[0]]['one_tick'] if key != 'all']
    rows.append(['all', f'{args.steps:,}'] + [str(trees[t]['one_tick']['all']) for t in names])
    t = Table(f'one tick: steps that break a limit (1, 10, 100 effector updates, seed '
              f'{args.seed})', ['period', 'steps'] + names)
    for r in rows:
        t.add(*r)
    t.show(args.markdown)
    rows = []
    for key in trees[names[0]]['reused']:
        row = [key]
        for t in names:
            changed, total, peak = trees[t]['reused'][key]
            row += [f'{changed} of {total}', f'{peak:.4f}']
        rows.append(row)
    head = ['tach'] + [f'{c} ({t})' for t in names for c in ('changed', 'peak rad/s')]
    t = Table('reused reading: 50 Hz commands toward max_speed 190 rad/s, 10 updates per '
              'command', head)
    for r in rows:
        t.add(*r)
    print(t.render(args.markdown), end='')
    return 0


if __name__ == '__main__':
    sys.exit(main())
