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
One run of a campaign, from its id to its row: build, simulate, measure, judge.

A run that fails while it runs (its values refused, the simulator raising, its CPU time
limit passed) is a row with its error, never a lost row. The row holds figures only (about a
kilobyte), never the time series: :func:`rerun` simulates one run again for its plots.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np
from rw_allocator.campaign.spec import CampaignSpec, METRICS, Run, spec_from_dict
from rw_allocator.sim.loop import SimTimeout, simulate
from rw_allocator.sim.result import SimResult

#: The coarse slew-time threshold [deg] (``slew_time_coarse_s``).
COARSE_DEG = 0.1


def figures(result: SimResult) -> Dict[str, Optional[float]]:
    """
    Measure a run: the figures of :data:`~rw_allocator.campaign.spec.METRICS`.

    :param result: the simulated run
    :return: {figure: value}; None where a figure has no value (a slew that never settled)
    """
    p = result.plant
    s = result.summary()
    momentum = np.abs(result.h) / p.h_max          # absolute wheel momentum: J (Omega + a.w)
    return {
        'slew_time_s': s['slew_time_s'],
        'slew_time_coarse_s': result.slew_time(COARSE_DEG),
        'final_error_deg': s['final_error_deg'],
        'max_body_rate_deg_s': math.degrees(float(np.max(np.linalg.norm(result.omega_B,
                                                                        axis=1)))),
        'peak_speed_fraction': s['peak_speed_fraction'],
        'peak_momentum_fraction': float(np.max(momentum)),
        'time_outside_envelope_s': s['time_torque_saturated_s'],
        'min_torque_margin': s['min_torque_margin'],
        'max_direction_error_deg': s['max_direction_error_deg'],
        'unallocated_impulse_Nms': float(np.sum(result.unallocated_norm) * result.dt),
        'duration_s': s['duration_s'],
    }


def passed(spec: CampaignSpec, row: Dict[str, Any]) -> bool:
    """Return whether a row meets every requirement of the spec (and has no error)."""
    if row.get('error'):
        return False
    for name, (low, high) in spec.requirements.items():
        v = row.get(name)
        if v is None or not math.isfinite(v):
            return False
        if (low is not None and v < low) or (high is not None and v > high):
            return False
    return True


def run_one(spec: CampaignSpec, run: Run) -> Dict[str, Any]:
    """
    Run one run and return its row (its error in ``error`` when it failed).

    :param spec: the campaign
    :param run: one of its runs (:meth:`CampaignSpec.run`)
    :return: {column: value}: ``run_id``, ``seed``, ``cell``, every parameter, every figure,
        ``passed``, ``wall_s``, ``cpu_s``, ``worker``, ``error``
    """
    wall, cpu = time.perf_counter(), time.thread_time()
    row = error_row(run, '')
    error = ''
    try:
        scenario = spec.build(run)
        result = simulate(scenario, stop=spec.stop, cpu_limit_s=spec.time_limit_s)
        row.update(figures(result))
    except SimTimeout:
        error = 'timeout'
    except Exception as exc:        # noqa: B902 - a failed run is a row with its error
        error = f'{type(exc).__name__}: {" ".join(str(exc).split())}'[:500]
    row['error'] = error
    row['passed'] = passed(spec, row)
    row['wall_s'] = time.perf_counter() - wall
    row['cpu_s'] = time.thread_time() - cpu
    row['worker'] = f'{socket.gethostname()}:{os.getpid()}'
    return row


def error_row(run: Run, error: str) -> Dict[str, Any]:
    """
    Return the row of a run with no figures (yet): the run's columns and ``error``.

    :param run: the run
    :param error: why it has no figures ('' while it runs)
    :return: {column: value}; the figures, ``wall_s`` and ``cpu_s`` None, ``passed`` False
    """
    return {'run_id': run.run_id, 'seed': run.seed, 'cell': run.cell, **run.values,
            **dict.fromkeys(METRICS), 'passed': False, 'error': error, 'wall_s': None,
            'cpu_s': None, 'worker': ''}


def run_batch(source: Dict[str, Any], base: Dict[str, Any],
              run_ids: Sequence[int]) -> List[Dict[str, Any]]:
    """
    Run a batch of runs of a campaign (the task a worker runs).

    :param source: the campaign document (:attr:`CampaignSpec.source`)
    :param base: its node parameters, as read where the campaign started
    :param run_ids: the runs
    :return: their rows, in order
    """
    spec = _spec_cache(source, base)
    return [run_one(spec, spec.run(int(i))) for i in run_ids]


_SPECS: Dict[str, CampaignSpec] = {}


def _spec_cache(source: Dict[str, Any], base: Dict[str, Any]) -> CampaignSpec:
    """One validated spec per campaign per worker process (read once, not per batch)."""
    key = json.dumps([source, base], default=repr)     # in order: the order of the draws
    spec = _SPECS.get(key)
    if spec is None:
        if len(_SPECS) > 8:
            _SPECS.clear()
        spec = _SPECS[key] = spec_from_dict(source, origin=str(source.get('campaign',
                                                                          'campaign')),
                                            base=base, check_runs=0)
    return spec


def rerun(spec: CampaignSpec, run_id: int) -> Tuple[Run, SimResult]:
    """
    Simulate one run of a campaign again, whole (its time series, for plots).

    :param spec: the campaign
    :param run_id: the run
    :return: (the run, its result)
    """
    run = spec.run(run_id)
    return run, simulate(spec.build(run), stop=spec.stop)


__all__ = ['COARSE_DEG', 'error_row', 'figures', 'passed', 'rerun', 'run_batch', 'run_one']
