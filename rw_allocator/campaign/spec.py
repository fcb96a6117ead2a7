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
A campaign file: a base configuration, a scenario, what varies from run to run, what passes.

::

    campaign: single_failure            # the campaign's name
    base:
      params_file: ../six_wheel.yaml    # relative to this file (optional)
      parameters: {null_space.gain: 0.5}    # node parameters on top (optional)
    scenario: slew90_x                  # a built-in scenario (rw-allocator simulate --list)
    runs: 50                            # dispersed runs per grid cell
    seed: 2026
    parameters:                         # what each run sets: a value, a dispersion or a grid
      failure.wheel: {grid: [0, 1, 2, 3, 4, 5]}
      failure.time: {grid: [10.0, 40.0, 80.0]}
      scenario.slew_axis_B: {sphere: true}
      scenario.slew_angle_deg: {uniform: [30.0, 120.0]}
      scenario.initial_wheel_speeds: {normal: [0.0, 20.0], per_wheel: true}
      max_torque: {uniform: [0.18, 0.22], per_wheel: true}
    stop: {error_deg: 0.01, hold_s: 10.0}   # end a run once settled (optional)
    time_limit_s: 120                   # CPU time per run; beyond it the row says timeout
    requirements:                       # a run passes when it has no error and all hold
      slew_time_s: {max: 150.0}
      final_error_deg: {max: 0.01}
    plots: {map: [scenario.slew_angle_deg, failure.time], group: failure.wheel}

A parameter name is one of three kinds:

* a node parameter of the parameter table (``allocation_law``, ``symmetric.elevation_deg``,
  ``max_torque``, ``null_space.gain``, ...): validated by the table as the node validates it;
* ``scenario.<field>``: a field of the simulator's ``Scenario`` or of its slew gains
  (``slew_axis_B``, ``slew_angle_deg``, ``initial_wheel_speeds``, ``duration``,
  ``tach_noise``, ``k_p``, ...);
* ``failure.<field>``: a wheel failure (``wheel``, 0-based, or ``time`` [s],
  ``detection_delay`` [s], ``kind``, ``factor``); with ``failure.wheel`` set, each run fails
  that wheel.

Its value is a constant, or one of the dispersions: ``{uniform: [low, high]}``,
``{normal: [mean, std]}`` (optionally ``clip: [low, high]``), ``{integers: [low, high]}``
(both included), ``{choice: [a, b, ...]}``, ``{sphere: true}`` (a unit 3-vector uniform on the
sphere), ``{any_wheel: true}`` (a wheel index uniform over the run's wheels); ``per_wheel:
true`` makes a uniform or normal one a vector of one draw per wheel. ``{grid: [a, b, ...]}``
is an axis of the full-factorial grid: the campaign runs ``runs`` dispersed runs in every
combination of the grid values.

Run ``i`` draws its values from ``numpy.random.SeedSequence(seed, spawn_key=(i,))`` alone, in
the order the file lists them: the same file and seed give the same runs whatever the number
of workers or the order they finish in.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
import math
from pathlib import Path
import re
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from rw_allocator.config.bounded_yaml import load_bounded, read_bounded, YamlBoundsError
from rw_allocator.config.config import config_from_parameters
from rw_allocator.config.params_file import load_params_file
from rw_allocator.config.table import PARAMETERS_BY_NAME
from rw_allocator.sim.controller import SlewGains
from rw_allocator.sim.loop import Scenario, SettledStop, WheelFailure
from rw_allocator.sim.scenarios import apply_config, get_scenario, list_scenarios

#: The figures of a run a requirement may bound (the columns of the campaign table; their
#: units and meanings: docs/campaigns.md, "What a campaign writes").
METRICS = ('slew_time_s', 'slew_time_coarse_s', 'final_error_deg', 'max_body_rate_deg_s',
           'peak_speed_fraction', 'peak_momentum_fraction', 'time_outside_envelope_s',
           'min_torque_margin', 'max_direction_error_deg', 'unallocated_impulse_Nms',
           'duration_s')

#: Spec keys at the top level.
TOP_KEYS = ('campaign', 'description', 'base', 'scenario', 'runs', 'seed', 'parameters',
            'stop', 'time_limit_s', 'requirements', 'plots', 'batch_size')

#: The fields of a ``failure.<field>`` parameter (those of :class:`WheelFailure`; time 0 s
#: unless set).
FAILURE_FIELDS = tuple(f.name for f in fields(WheelFailure))

#: The dispersion kinds (``{kind: arguments}``).
DISPERSIONS = ('uniform', 'normal', 'integers', 'choice', 'sphere', 'any_wheel', 'grid')

#: Most runs one campaign may have (a bound on a file's grid x runs).
MAX_RUNS = 10_000_000

#: Scenario fields :func:`apply_config` takes from the node configuration, and the node
#: parameter that sets each (a campaign sets them there, under one name).
_FROM_CONFIG = {'dt': 'control_rate_hz', 'wheel_inertia': 'inertia',
                'min_torque': 'min_torque', 'power_limit': 'power_limit',
                'max_speed': 'max_speed', 'coulomb_friction': 'friction.coulomb',
                'static_friction': 'friction.static', 'stribeck_speed': 'friction.stribeck_speed',
                'viscous_friction': 'friction.viscous'}

_SCENARIO_FIELDS = {f.name for f in fields(Scenario)} - {'name', 'description', 'array',
                                                         'failures', 'settings', 'gains',
                                                         'seed', 'enabled'} - set(_FROM_CONFIG)
_GAIN_FIELDS = {f.name for f in fields(SlewGains)}


class SpecError(ValueError):
    """A campaign file that cannot run; ``reasons`` holds one line per reason."""

    def __init__(self, origin: str, reasons: Sequence[str]):
        self.origin = origin
        self.reasons = list(reasons)
        super().__init__(f'{origin}: ' + '; '.join(self.reasons))


@dataclass(frozen=True)
class Dispersion:
    """How one parameter is set in each run: a constant, a draw, or a grid axis."""

    name: str
    kind: str                     #: 'constant' or one of :data:`DISPERSIONS`
    args: Tuple[Any, ...] = ()    #: the kind's arguments (the constant: its value)
    per_wheel: bool = False
    clip: Optional[Tuple[float, float]] = None

    @property
    def numeric(self) -> bool:
        """Tell whether every value is one number (an axis of the pass map)."""
        if self.kind in ('uniform', 'normal'):
            return not self.per_wheel
        if self.kind in ('integers', 'any_wheel'):
            return True
        return self.kind != 'sphere' and all(map(_number, self.args))

    def draw(self, rng: np.random.Generator, n: int) -> Any:
        """
        Return this run's value (a grid axis is set by the run's cell, not drawn).

        :param rng: the run's generator
        :param n: the run's wheel count (for per-wheel draws and ``any_wheel``)
        :return: a float, int, str, bool or a tuple of floats
        """
        size = n if self.per_wheel else None
        if self.kind == 'constant':
            return self.args[0]
        if self.kind == 'uniform':
            v = rng.uniform(self.args[0], self.args[1], size)
        elif self.kind == 'normal':
            v = rng.normal(self.args[0], self.args[1], size)
        elif self.kind == 'integers':
            return int(rng.integers(self.args[0], self.args[1], endpoint=True))
        elif self.kind == 'choice':
            return self.args[int(rng.integers(len(self.args)))]
        elif self.kind == 'any_wheel':
            return int(rng.integers(n))
        elif self.kind == 'sphere':
            x = rng.standard_normal(3)
            while np.linalg.norm(x) < 1e-9:
                x = rng.standard_normal(3)
            return tuple(float(c) for c in x / np.linalg.norm(x))
        else:
            raise ValueError(f'{self.name}: a grid axis is not drawn')
        if self.clip is not None:
            v = np.clip(v, self.clip[0], self.clip[1])
        return float(v) if size is None else tuple(float(c) for c in v)


@dataclass(frozen=True)
class Run:
    """One run of a campaign: its id, its seed and every value the file sets."""

    run_id: int
    seed: int                     #: the run's own seed (its tachometer noise)
    cell: int                     #: index of its grid cell
    values: Dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class CampaignSpec:
    """A validated campaign file (:func:`load_spec`, :func:`spec_from_dict`)."""

    name: str
    description: str
    base: Dict[str, Any]                  #: node parameters of every run
    scenario: str
    runs_per_cell: int
    seed: int
    parameters: Tuple[Dispersion, ...]
    stop: Optional[SettledStop]
    time_limit_s: Optional[float]
    requirements: Dict[str, Tuple[Optional[float], Optional[float]]]
    plots: Dict[str, Any]
    batch_size: Optional[int]
    source: Dict[str, Any]                #: the file as read (kept with the results)

    @property
    def grid(self) -> Tuple[Dispersion, ...]:
        """Return the grid axes, in file order."""
        return tuple(d for d in self.parameters if d.kind == 'grid')

    @property
    def cells(self) -> int:
        """Return how many grid cells the campaign has (1 without a grid)."""
        return math.prod(len(d.args) for d in self.grid)

    @property
    def total_runs(self) -> int:
        """Return the number of runs of the campaign."""
        return self.cells * self.runs_per_cell

    def with_runs(self, runs_per_cell: Optional[int] = None,
                  seed: Optional[int] = None) -> 'CampaignSpec':
        """Return the spec with another number of runs per cell or another seed."""
        src = dict(self.source)
        if runs_per_cell is not None:
            src['runs'] = runs_per_cell
        if seed is not None:
            src['seed'] = seed
        return spec_from_dict(src, origin=self.name, base_dir=None, base=self.base)

    def cell_values(self, cell: int) -> Dict[str, Any]:
        """Return the grid values of one cell (the last axis varies fastest)."""
        out = {}
        for d in reversed(self.grid):
            cell, k = divmod(cell, len(d.args))
            out[d.name] = d.args[k]
        return {d.name: out[d.name] for d in self.grid}

    def run(self, run_id: int) -> Run:
        """
        Return run ``run_id``: its cell, its seed and its values, from ``(seed, run_id)`` alone.

        :param run_id: 0 .. total_runs - 1 (cell ``run_id // runs_per_cell``)
        :return: the run
        """
        if not 0 <= run_id < self.total_runs:
            raise ValueError(f'run id must be in 0..{self.total_runs - 1}, got {run_id}')
        seq = np.random.SeedSequence(self.seed, spawn_key=(run_id,))
        rng = np.random.default_rng(seq)
        run_seed = int(seq.generate_state(1, np.uint32)[0])
        cell = run_id // self.runs_per_cell
        values = self.cell_values(cell)
        for d in self.parameters:
            if d.kind != 'grid':
                n = wheel_count({**self.base, **values}) if d.per_wheel or (
                    d.kind == 'any_wheel') else 0
                values[d.name] = d.draw(rng, n)
        return Run(run_id, run_seed, cell, {d.name: values[d.name] for d in self.parameters})

    def build(self, run: Run) -> Scenario:
        """
        Build the scenario of a run, on the wheels of its node configuration.

        :param run: a run of this campaign
        :return: the scenario
        :raises ValueError: every reason the run's values are refused
        """
        node = dict(self.base)
        scen: Dict[str, Any] = {}
        fail: Dict[str, Any] = {}
        for name, value in run.values.items():
            kind, _, rest = name.partition('.')
            if kind == 'scenario':
                scen[rest] = value
            elif kind == 'failure':
                fail[rest] = value
            else:
                node[name] = _node_value(name, value)
        config = config_from_parameters(node)
        gains = {k: v for k, v in scen.items() if k in _GAIN_FIELDS}
        sc = apply_config(get_scenario(self.scenario, **gains), config)
        own = {k: (tuple(v) if isinstance(v, list) else v) for k, v in scen.items()
               if k in _SCENARIO_FIELDS}
        failures = sc.failures
        if fail:
            wheel = fail['wheel']
            if isinstance(wheel, bool) or not isinstance(wheel, (int, np.integer)):
                raise ValueError(f'failure.wheel is a wheel index, got {wheel!r} (disperse it '
                                 f'with any_wheel or integers)')
            failures = (WheelFailure(**{'time': 0.0, **fail}),)
        return replace(sc, name=f'{self.name}#{run.run_id}', seed=run.seed, failures=failures,
                       **own)


def _node_value(name: str, value: Any) -> Any:
    """Return a run's value as the parameter table takes it (one number: a list of one)."""
    if PARAMETERS_BY_NAME[name].is_array and not isinstance(value, (list, tuple, str)):
        return [value]
    return value


def wheel_count(params: Mapping[str, Any]) -> int:
    """Return the number of wheels node parameters give (the table's default otherwise)."""
    axes = params.get('wheel_axes')
    if axes:
        return max(1, len(axes) // 3)
    names = params.get('wheel_names')
    if names:
        return len(names)
    return int(params.get('symmetric.count', PARAMETERS_BY_NAME['symmetric.count'].default))


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(
        float(value))


def _dispersion(name: str, value: Any, reasons: List[str]) -> Optional[Dispersion]:
    """Read one entry of ``parameters``; append what is wrong with it."""
    if not isinstance(value, dict):
        return Dispersion(name, 'constant', (tuple(value) if isinstance(value, list) else value,))
    per_wheel = value.get('per_wheel', False)
    clip = value.get('clip')
    kinds = [k for k in value if k in DISPERSIONS]
    extra = sorted(set(value) - set(DISPERSIONS) - {'per_wheel', 'clip'})
    if extra or len(kinds) != 1:
        reasons.append(f'{name}: a dispersion is one of {", ".join(DISPERSIONS)} (with '
                       f'per_wheel, clip), got {sorted(value)}')
        return None
    kind = kinds[0]
    args = value[kind]
    if not isinstance(per_wheel, bool):
        reasons.append(f'{name}: per_wheel must be true or false, got {per_wheel!r}')
        return None
    if per_wheel and kind not in ('uniform', 'normal'):
        reasons.append(f'{name}: per_wheel applies to uniform and normal, not {kind}')
        return None
    if clip is not None:
        if not (isinstance(clip, list) and len(clip) == 2 and all(map(_number, clip))
                and clip[0] <= clip[1]) or kind != 'normal':
            reasons.append(f'{name}: clip is [low, high] with low <= high, on a normal '
                           f'dispersion only, got {clip!r}')
            return None
        clip = (float(clip[0]), float(clip[1]))
    if kind in ('uniform', 'normal', 'integers'):
        if not (isinstance(args, list) and len(args) == 2 and all(map(_number, args))):
            pair = 'mean, std' if kind == 'normal' else 'low, high'
            reasons.append(f'{name}: {kind} takes [{pair}] as two finite numbers, got {args!r}')
            return None
        a, b = args
        if kind == 'normal' and b < 0:
            reasons.append(f'{name}: normal std must be >= 0, got {b!r}')
            return None
        if kind != 'normal' and a > b:
            reasons.append(f'{name}: {kind} needs low <= high, got [{a!r}, {b!r}]')
            return None
        if kind == 'integers' and not (float(a).is_integer() and float(b).is_integer()):
            reasons.append(f'{name}: integers takes two integers, got [{a!r}, {b!r}]')
            return None
        conv = int if kind == 'integers' else float
        return Dispersion(name, kind, (conv(a), conv(b)), per_wheel, clip)
    if kind in ('choice', 'grid'):
        if not (isinstance(args, list) and args):
            reasons.append(f'{name}: {kind} takes a non-empty list, got {args!r}')
            return None
        return Dispersion(name, kind, tuple(tuple(v) if isinstance(v, list) else v
                                            for v in args))
    if args is not True:
        reasons.append(f'{name}: write {{{kind}: true}}, got {args!r}')
        return None
    return Dispersion(name, kind)


def _mapping(doc: Dict[str, Any], key: str, entries: str, reasons: List[str]) -> Dict[Any, Any]:
    """Return ``doc[key]`` when it is a mapping (empty when absent), else say why and give {}."""
    value = doc.get(key) or {}
    if isinstance(value, dict):
        return value
    reasons.append(f'{key} must be a mapping of {entries}, got {value!r}')
    return {}


def _name_reason(name: str) -> Optional[str]:
    """Say why a parameter name is unknown (None: it is known)."""
    kind, _, rest = name.partition('.')
    if kind == 'scenario':
        if rest in _SCENARIO_FIELDS or rest in _GAIN_FIELDS:
            return None
        if rest in _FROM_CONFIG:
            return (f'scenario.{rest} is set by the node configuration: disperse the node '
                    f'parameter {_FROM_CONFIG[rest]!r}')
        return (f'unknown scenario field {rest!r} (fields: '
                f'{", ".join(sorted(_SCENARIO_FIELDS | _GAIN_FIELDS))})')
    if kind == 'failure':
        return None if rest in FAILURE_FIELDS else (
            f'unknown failure field {rest!r} (fields: {", ".join(FAILURE_FIELDS)})')
    if name in PARAMETERS_BY_NAME:
        return None
    return (f'unknown parameter {name!r}: a node parameter (rw-allocator param list), '
            f'scenario.<field> or failure.<field>')


def _bounds(name: str, value: Any, reasons: List[str]) -> Optional[Tuple[Optional[float],
                                                                         Optional[float]]]:
    if name not in METRICS:
        reasons.append(f'requirements: unknown figure {name!r} (figures: {", ".join(METRICS)})')
        return None
    if not isinstance(value, dict) or not value or set(value) - {'min', 'max'} or not all(
            _number(v) for v in value.values()):
        reasons.append(f'requirements: {name} takes {{min: x}} and/or {{max: y}} as finite '
                       f'numbers, got {value!r}')
        return None
    low, high = value.get('min'), value.get('max')
    if low is not None and high is not None and low > high:
        reasons.append(f'requirements: {name} needs min <= max, got {low!r} > {high!r}')
        return None
    return (None if low is None else float(low), None if high is None else float(high))


def spec_from_dict(doc: Any, origin: str = 'campaign', base_dir: Optional[Path] = None,
                   base: Optional[Dict[str, Any]] = None, check_runs: int = 64) -> CampaignSpec:
    """
    Validate a campaign document as a whole; gather every reason it cannot run.

    :param doc: the parsed YAML
    :param origin: the file's name, for the messages
    :param base_dir: where ``base.params_file`` is looked for (None: as given)
    :param base: node parameters already read (``base.params_file`` is not read again)
    :param check_runs: how many runs are built up front, spread over every grid cell (each
        cell's first run, then evenly): a dispersion that yields an invalid wheel array or
        an invalid scenario is refused before anything runs
    :return: the spec
    :raises SpecError: every reason, one per line
    """
    reasons: List[str] = []
    if not isinstance(doc, dict):
        raise SpecError(origin, [f'a campaign file is a mapping, got {type(doc).__name__}'])
    unknown = sorted(str(k) for k in doc if k not in TOP_KEYS)
    if unknown:
        reasons.append(f'unknown key(s) {unknown} (keys: {", ".join(TOP_KEYS)})')
    name = doc.get('campaign', origin)
    if not isinstance(name, str) or not name:
        reasons.append(f'campaign must be a non-empty name, got {name!r}')
        name = origin
    scenario = doc.get('scenario')
    if scenario not in list_scenarios():
        reasons.append(f'scenario must be one of {", ".join(list_scenarios())}, got '
                       f'{scenario!r}')
    runs = doc.get('runs', 1)
    if not (isinstance(runs, int) and not isinstance(runs, bool) and runs >= 1):
        reasons.append(f'runs must be an integer >= 1 (runs per grid cell), got {runs!r}')
        runs = 1
    seed = doc.get('seed', 0)
    if not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
        reasons.append(f'seed must be an integer >= 0, got {seed!r}')
        seed = 0
    if base is None:
        base = {}
        spec_base = doc.get('base') or {}
        if not isinstance(spec_base, dict) or set(spec_base) - {'params_file', 'parameters'}:
            reasons.append(f'base takes params_file and parameters, got {spec_base!r}')
            spec_base = {}
        if spec_base.get('params_file'):
            path = Path(str(spec_base['params_file']))
            if base_dir is not None and not path.is_absolute():
                path = base_dir / path
            try:
                base.update(load_params_file(path))
            except ValueError as exc:
                reasons.append(f'base.params_file: {exc}')
        inline = spec_base.get('parameters') or {}
        if not isinstance(inline, dict):
            reasons.append(f'base.parameters must be a mapping, got {inline!r}')
            inline = {}
        base.update(inline)         # unknown names: config_from_parameters says which
        if not reasons:
            try:
                config_from_parameters(base)
            except ValueError as exc:
                reasons.append(f'base: {exc}')
    params: List[Dispersion] = []
    given = _mapping(doc, 'parameters', 'name: value or dispersion', reasons)
    for key, value in given.items():
        why = _name_reason(str(key))
        if why:
            reasons.append(f'parameters: {why}')
            continue
        d = _dispersion(str(key), value, reasons)
        if d is not None:
            params.append(d)
    fail_names = {d.name for d in params if d.name.startswith('failure.')}
    if fail_names and 'failure.wheel' not in fail_names:
        reasons.append(f'parameters: {sorted(fail_names)} without failure.wheel (the wheel '
                       f'that fails)')
    stop = None
    if doc.get('stop') is not None:
        raw = doc['stop']
        if not isinstance(raw, dict) or set(raw) - {'error_deg', 'hold_s'}:
            reasons.append(f'stop takes error_deg and hold_s, got {raw!r}')
        else:
            try:
                stop = SettledStop(**{k: float(v) for k, v in raw.items()})
            except (TypeError, ValueError) as exc:
                reasons.append(f'stop: {exc}')
    limit = doc.get('time_limit_s')
    if limit is not None and not (_number(limit) and limit > 0):
        reasons.append(f'time_limit_s must be a finite number > 0 [s], got {limit!r}')
    reqs: Dict[str, Tuple[Optional[float], Optional[float]]] = {}
    raw_reqs = _mapping(doc, 'requirements', 'figure: {min, max}', reasons)
    for key, value in raw_reqs.items():
        b = _bounds(str(key), value, reasons)
        if b is not None:
            reqs[str(key)] = b
    plots = doc.get('plots') or {}
    names = [d.name for d in params]
    if not isinstance(plots, dict) or set(plots) - {'map', 'group'}:
        reasons.append(f'plots takes map: [x, y] and group: name, got {plots!r}')
        plots = {}
    else:
        pair = plots.get('map')
        numeric = [d.name for d in params if d.numeric]
        if pair is not None and not (isinstance(pair, list) and len(pair) == 2
                                     and all(p in numeric for p in pair)):
            reasons.append(f'plots.map names two of the parameters of one number each '
                           f'({", ".join(numeric)}), got {pair!r}')
        if plots.get('group') is not None and plots['group'] not in names:
            reasons.append(f'plots.group names one of the parameters ({", ".join(names)}), '
                           f'got {plots["group"]!r}')
    batch = doc.get('batch_size')
    if batch is not None and not (isinstance(batch, int) and not isinstance(batch, bool)
                                  and batch >= 1):
        reasons.append(f'batch_size must be an integer >= 1, got {batch!r}')
    spec = CampaignSpec(
        name=name, description=str(doc.get('description', '')), base=dict(base),
        scenario=str(scenario), runs_per_cell=runs, seed=seed, parameters=tuple(params),
        stop=stop, time_limit_s=None if limit is None else float(limit), requirements=reqs,
        plots=dict(plots), batch_size=batch, source=dict(doc))
    if not reasons and spec.total_runs > MAX_RUNS:
        reasons.append(f'{spec.cells} grid cells x {runs} runs = {spec.total_runs} runs, '
                       f'more than {MAX_RUNS}')
    if not reasons:
        reasons.extend(_check_runs(spec, check_runs))
    if reasons:
        raise SpecError(origin, reasons)
    return spec


def _check_runs(spec: CampaignSpec, count: int) -> List[str]:
    """Build some runs up front; return the distinct reasons they are refused."""
    total = spec.total_runs
    ids = sorted({c * spec.runs_per_cell for c in range(min(spec.cells, count))}
                 | {int(i) for i in np.linspace(0, total - 1, min(total, count))})
    seen: Dict[str, List[Any]] = {}         # the reason without its numbers -> [run, text, n]
    for i in ids:
        what = f'run {i}'
        try:
            run = spec.run(i)
            what = f'run {i} ({_describe(run.values)})'
            spec.build(run)
        except (TypeError, ValueError) as exc:
            key = re.sub(r'[-+]?\d[\d.eE+-]*', '#', str(exc))
            seen.setdefault(key, [what, str(exc), 0])[2] += 1
    out = []
    for what, why, times in seen.values():
        more = f' (and {times - 1} more of the {len(ids)} runs checked)' if times > 1 else ''
        out.append(f'{what}: {why}{more}')
    return out


def _describe(values: Mapping[str, Any]) -> str:
    return ', '.join(f'{k}={format_value(v)}' for k, v in values.items())


def format_value(v: Any) -> str:
    """Format a parameter or figure for a line of text: 4 digits, '-' for none or NaN."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return '-'
    if isinstance(v, float):
        return f'{v:.4g}'
    if isinstance(v, np.generic):
        return format_value(v.item())
    if isinstance(v, (list, tuple, np.ndarray)):
        return '[' + ', '.join(format_value(x) for x in v) + ']'
    return str(v)


def load_spec(path: Union[str, Path], check_runs: int = 64, runs: Optional[int] = None,
              seed: Optional[int] = None) -> CampaignSpec:
    """
    Read and validate a campaign file.

    :param path: the YAML file
    :param check_runs: runs built up front (:func:`spec_from_dict`)
    :param runs: runs per grid cell in place of the file's (``--runs``)
    :param seed: the seed in place of the file's (``--seed``)
    :return: the spec
    :raises SpecError: the file cannot be read, or every reason it cannot run
    """
    p = Path(path)
    try:
        doc = load_bounded(read_bounded(p, what='campaign file'), str(p))
    except YamlBoundsError as exc:
        why = str(exc)
        raise SpecError(str(p), [why[len(str(p)) + 2:] if why.startswith(f'{p}: ') else why]
                        ) from None
    if isinstance(doc, dict):
        doc.update({k: v for k, v in (('runs', runs), ('seed', seed)) if v is not None})
    return spec_from_dict(doc, origin=str(p), base_dir=p.parent, check_runs=check_runs)


__all__ = ['CampaignSpec', 'Dispersion', 'format_value', 'METRICS', 'Run', 'SpecError',
           'load_spec', 'spec_from_dict', 'wheel_count']
