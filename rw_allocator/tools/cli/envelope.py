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
``rw-allocator envelope``: the envelope of a parameter file's enabled wheels.

::

    rw-allocator envelope config/six_wheel.yaml [--kind torque] [--json] [--plot env.png]
    rw-allocator envelope config/six_wheel.yaml --speeds 360,-240,0,120,0,-240 [--dt 0.1]

Prints the array, the envelope structure, its facet table, the minimum capacity and the L2
(pseudo-inverse) capacity beside it. With ``--speeds`` (one wheel speed per configured wheel
[rad/s]) it also prints the torque envelope at that state: the box ``torque_bounds(limits,
speeds, dt)`` of each enabled wheel and the limit that sets each side, the body-torque
capacity along +-x, +-y, +-z and in the worst direction beside the static capacity, and the
wheels that bound it there (the capacities are ``1 / BoundedAllocator.gauge``). ``--plot``
then draws the current envelope inside the static one. matplotlib is imported only for
``--plot``.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import Any, Dict, List, Sequence, Tuple

import numpy as np
from rw_allocator.allocation.bounded import BoundedAllocator
from rw_allocator.allocation.envelope import BoxEnvelope, Envelope
from rw_allocator.config.config import AllocatorConfig
from rw_allocator.control.wheel_limits import BOUND_NAMES, torque_bounds, TorqueBounds
from rw_allocator.geometry.wheel_array import KINDS
from rw_allocator.tools.cli.common import (add_node_argument, as_list, fmt_vec, load,
                                           positive, UNITS, UsageError)

#: Directions sampled to confirm the exact worst L2/L-inf ratio (Fibonacci sphere).
N_SAMPLE_DIRECTIONS = 20000

#: The parameter that limits each envelope kind.
LIMIT_PARAMETER = {'momentum': 'max_momentum', 'torque': 'max_torque'}

#: Body directions along which ``--speeds`` prints the current and static capacities.
BODY_DIRECTIONS = (('+x', (1.0, 0.0, 0.0)), ('-x', (-1.0, 0.0, 0.0)),
                   ('+y', (0.0, 1.0, 0.0)), ('-y', (0.0, -1.0, 0.0)),
                   ('+z', (0.0, 0.0, 1.0)), ('-z', (0.0, 0.0, -1.0)))


def add_envelope_parser(subparsers: Any) -> argparse.ArgumentParser:
    """
    Register the ``envelope`` subcommand.

    :param subparsers: the object ``ArgumentParser.add_subparsers()`` returned
    :return: the subcommand's parser (its default ``func`` is :func:`run_envelope`)
    """
    p = subparsers.add_parser(
        'envelope', help='print the envelope of the enabled wheels',
        description='Print the array, the envelope structure, its facet table, the minimum '
                    'capacity and the L2 (pseudo-inverse) capacity beside it, for the '
                    'enabled wheels.')
    p.add_argument('config', metavar='CONFIG', help='ROS 2 parameter file (YAML)')
    p.add_argument('--kind', choices=KINDS, default=None,
                   help='momentum envelope (limits max_momentum [N m s], default) or torque '
                        'envelope (limits max_torque [N m], the default and the only kind '
                        'with --speeds)')
    p.add_argument('--speeds', metavar='W1,...,Wn', type=_speed_list, default=None,
                   help='wheel speeds relative to the body [rad/s], one per configured wheel '
                        'in configured order: also print (and --plot) the torque envelope at '
                        'this state beside the static one')
    p.add_argument('--dt', metavar='SECONDS', type=positive, default=None,
                   help='horizon of the speed and momentum headroom of the bounds [s] '
                        '(default: one control period, 1 / control_rate_hz); needs --speeds')
    p.add_argument('--json', action='store_true', help='print one JSON document instead')
    p.add_argument('--plot', metavar='FILE.png',
                   help='also draw the envelope as a shaded polyhedron (needs matplotlib)')
    p.set_defaults(func=run_envelope)
    add_node_argument(p)
    return p


def _speed_list(text: str) -> List[float]:
    """
    Parse ``W1,...,Wn``: comma-separated finite wheel speeds [rad/s] (an argparse type).

    :param text: the argument
    :return: the speeds
    :raises argparse.ArgumentTypeError: for an empty item, a non-number or a non-finite value
    """
    out = []
    for item in text.split(','):
        try:
            x = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f'not a comma-separated list of numbers [rad/s]: {text!r}') from None
        if not math.isfinite(x):
            raise argparse.ArgumentTypeError(f'speeds must be finite [rad/s], got {text!r}')
        out.append(x)
    return out


def _fibonacci_sphere(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _wheels(cfg: AllocatorConfig) -> List[Dict[str, Any]]:
    return [{'name': cfg.wheel_names[k], 'number': k + 1, 'axis': as_list(cfg.axes[k]),
             'max_torque': float(cfg.tau_max[k]), 'max_momentum': float(cfg.h_max[k]),
             'wheel_inertia': float(cfg.inertia[k]), 'enabled': bool(cfg.enabled[k])}
            for k in range(cfg.n)]


def _facets(env: Envelope, cfg: AllocatorConfig, unit: float) -> List[Dict[str, Any]]:
    """Describe each facet pair: its free wheels, distance, normal."""
    names = env.array.names
    number = {name: k + 1 for k, name in enumerate(cfg.wheel_names)}
    facets = []
    for f in range(len(env.normals)):
        rows = env.pairs.facet == f
        free = list(env.free_wheels[f])
        facets.append({
            'wheels': [names[k] for k in free],
            'wheel_numbers': [number[names[k]] for k in free],
            'distance': float(env.distances[f]),
            'distance_limits': float(env.distances[f]) / unit,
            'normal': as_list(env.normals[f]),
            'normal_on_facet': bool(np.any(env.pairs.normal_on_facet[rows])),
            'minimum': bool(f == int(np.argmin(env.distances))),
        })
    return facets


def _l2_report(env: Envelope, unit: float) -> Dict[str, Any]:
    """
    Compare the L2 (pseudo-inverse) capacity with the L-inf one.

    The worst L2/L-inf capacity ratio over all directions is exact: the L-inf envelope is the
    unit ball of the minimax gauge and the L2 gauge is convex, so the ratio is smallest at an
    envelope vertex. A dense direction sample confirms it.
    """
    pinv = env.pinv
    vert_l2 = np.max(np.abs(env.vertices @ pinv.T) / env.limits, axis=1)
    kv = int(np.argmax(vert_l2))
    worst_ratio_dir = env.vertices[kv] / np.linalg.norm(env.vertices[kv])
    dirs = _fibonacci_sphere(N_SAMPLE_DIRECTIONS)
    l2_min = env.l2_min_capacity
    l2_dir = env.l2_worst_direction
    return {
        'min_capacity': l2_min,
        'min_capacity_limits': l2_min / unit,
        'worst_direction': as_list(l2_dir),
        'min_ratio': l2_min / env.min_capacity,
        'ratio_at_linf_worst': float(env.l2_capacity(env.worst_direction)) / env.min_capacity,
        'ratio_at_l2_worst': l2_min / float(env.capacity(l2_dir)),
        'worst_ratio': 1.0 / float(vert_l2[kv]),
        'worst_ratio_direction': as_list(worst_ratio_dir),
        'worst_ratio_sampled': float(np.min(env.l2_capacity(dirs) / env.capacity(dirs))),
        'sampled_directions': N_SAMPLE_DIRECTIONS,
    }


def envelope_report(cfg: AllocatorConfig, kind: str = 'momentum',
                    config_path: str = '') -> Dict[str, Any]:
    """
    Collect the envelope report of a configuration's enabled wheels.

    Lengths come twice: physical ([N m s] or [N m]) and in units of one wheel's limit (the
    largest limit of the enabled wheels; with identical wheels, the paper's numbers). The
    worst L2/L-inf capacity ratio over all directions is exact (at an envelope vertex).

    :param cfg: the configuration
    :param kind: ``'momentum'`` or ``'torque'``
    :param config_path: file name, for the report
    :return: a JSON-serializable report
    :raises UsageError: when the enabled wheels do not span 3-D (no 3-D envelope)
    """
    arr = cfg.active_array()
    where = config_path or 'configuration'
    if arr is None:
        raise UsageError(f'{where}: no wheel is enabled: no envelope')
    if arr.rank < 3:
        raise UsageError(f'{where}: the enabled wheels {list(arr.names)} span rank {arr.rank} '
                         f'only: no 3-D envelope')
    env = Envelope(arr, kind)
    unit = float(np.max(env.limits))
    facets = _facets(env, cfg, unit)
    return {
        'config': config_path,
        'config_id': cfg.config_id,
        'kind': kind,
        'unit': UNITS[kind],
        'limit_parameter': LIMIT_PARAMETER[kind],
        'unit_limit': unit,
        'wheels': _wheels(cfg),
        'enabled_wheels': list(arr.names),
        'rank': int(arr.rank),
        'defective': bool(arr.is_defective()),
        'vertex_count': int(len(env.vertices)),
        'structure': {str(c): v for c, v in sorted(env.structure().items())},
        'vertices': [as_list(v) for v in env.vertices],
        'facet_count': len(facets),
        'facets': facets,
        'min_capacity': env.min_capacity,
        'min_capacity_limits': env.min_capacity / unit,
        'worst_direction': as_list(env.worst_direction),
        'l2': _l2_report(env, unit),
    }


def _side_bound(b: TorqueBounds, k: int, u: float) -> str:
    """Name the limit of the side of wheel k's box that u sits at (the nearer side)."""
    at_hi = abs(u - float(b.hi[k])) <= abs(u - float(b.lo[k]))
    return BOUND_NAMES[int(b.hi_by[k] if at_hi else b.lo_by[k])]


def _reach(alloc: BoundedAllocator, env: Envelope, b: TorqueBounds, names: Sequence[str],
           direction: np.ndarray) -> Dict[str, Any]:
    """
    Body-torque capacity along a direction at the state and static, and what bounds it.

    The body torque ``torque_B = d`` is allocated as ``c = -d``; the capacity is
    ``1 / gauge``. The wheels that bound it are those the bounded solution of a command twice
    the static capacity (outside the current envelope) leaves at a bound on its facet.
    """
    d = np.asarray(direction, dtype=float)
    d = d / np.linalg.norm(d)
    g = float(alloc.gauge(-d, b.lo, b.hi))
    cap = 1.0 / g if 0.0 < g < math.inf else 0.0
    static = float(env.capacity(d))
    res = alloc.solve(-2.0 * static * d, b.lo, b.hi)
    return {'direction': as_list(d), 'capacity': cap, 'static_capacity': static,
            'ratio': cap / static,
            'limiting': [{'wheel': names[k], 'bound': _side_bound(b, k, float(res.u[k]))}
                         for k in res.limiting]}


def state_envelope_report(cfg: AllocatorConfig, speeds: Sequence[float],
                          dt: float) -> Tuple[Dict[str, Any], Envelope, BoxEnvelope]:
    """
    Collect the torque envelope of the enabled wheels at a wheel state, beside the static one.

    The current envelope is the body torque ``-W u`` over the box ``torque_bounds(limits,
    speeds, dt)`` (``max_torque``, ``power_limit`` / ``|Omega|``, the ``max_speed`` and
    ``max_momentum`` headroom over ``dt``): a shifted zonotope with the static facet normals,
    so its smallest capacity is the smallest one along those normals.

    :param cfg: the configuration (its limits and enabled wheels)
    :param speeds: wheel speeds relative to the body [rad/s], one per configured wheel
    :param dt: horizon of the speed and momentum headroom [s]
    :return: (JSON-serializable report, static torque envelope, current body-torque envelope)
    :raises UsageError: for a wrong number of speeds
    """
    if len(speeds) != cfg.n:
        raise UsageError(f'--speeds must have {cfg.n} values, one per configured wheel '
                         f'({", ".join(cfg.wheel_names)}) [rad/s], got {len(speeds)}')
    arr = cfg.active_array()
    idx = list(cfg.active_indices)
    omega = np.asarray(speeds, dtype=float)
    b = torque_bounds(cfg.wheel_limits.subset(idx), omega[idx], dt)
    env = Envelope(arr, 'torque')
    alloc = BoundedAllocator(arr)
    names = arr.names
    pos = {k: i for i, k in enumerate(idx)}
    wheels = []
    for k in range(cfg.n):
        w: Dict[str, Any] = {'name': cfg.wheel_names[k], 'speed': float(omega[k]),
                             'enabled': k in pos}
        if k in pos:
            i = pos[k]
            w.update(lo=float(b.lo[i]) + 0.0, hi=float(b.hi[i]) + 0.0,
                     lo_by=BOUND_NAMES[int(b.lo_by[i])], hi_by=BOUND_NAMES[int(b.hi_by[i])])
        wheels.append(w)
    axes = [dict(axis=label, **_reach(alloc, env, b, names, np.array(d)))
            for label, d in BODY_DIRECTIONS]
    normals = np.concatenate([env.normals, -env.normals])
    caps = [1.0 / g if 0.0 < g < math.inf else 0.0
            for g in (float(alloc.gauge(-m, b.lo, b.hi)) for m in normals)]
    worst = _reach(alloc, env, b, names, normals[int(np.argmin(caps))])
    rep = {'speeds': as_list(omega), 'dt': dt, 'static_bounds': bool(b.static),
           'wheels': wheels, 'axes': axes,
           'min_capacity': worst['capacity'], 'worst_direction': worst['direction'],
           'worst_limiting': worst['limiting'],
           'static_min_capacity': env.min_capacity,
           'static_worst_direction': as_list(env.worst_direction)}
    return rep, env, BoxEnvelope(env, -b.hi, -b.lo)


def _limiting_text(limiting: Sequence[Dict[str, str]]) -> str:
    return ', '.join(f'{w["wheel"]} ({w["bound"]})' for w in limiting) or '-'


def _state_text(st: Dict[str, Any]) -> str:
    lines = [f'current state (--speeds), speed and momentum headroom over dt = {st["dt"]:g} s: '
             f'torque bounds [N m]'
             + (' (all static: +-max_torque)' if st['static_bounds'] else '')]
    width = max(5, *(len(w['name']) for w in st['wheels']))
    lines.append(f'  {"wheel":<{width}}  {"speed [rad/s]":>13}  {"lo [N m]":>10}  '
                 f'{"set by":<12}  {"hi [N m]":>10}  set by')
    for w in st['wheels']:
        if not w['enabled']:
            lines.append(f'  {w["name"]:<{width}}  {w["speed"]:>13.6g}  disabled')
            continue
        lines.append(f'  {w["name"]:<{width}}  {w["speed"]:>13.6g}  {w["lo"]:>10.5g}  '
                     f'{w["lo_by"]:<12}  {w["hi"]:>10.5g}  {w["hi_by"]}')
    lines.append('torque capacity on the body [N m] at this state beside the static envelope:')
    lines.append(f'  {"axis":<4}  {"current":>9}  {"static":>9}  {"ratio":>6}  bounded by')
    for a in st['axes']:
        lines.append(f'  {a["axis"]:<4}  {a["capacity"]:>9.5g}  {a["static_capacity"]:>9.5g}  '
                     f'{a["ratio"]:>6.3f}  {_limiting_text(a["limiting"])}')
    lines.append(f'min capacity at this state: {st["min_capacity"]:.5g} N m along '
                 f'{fmt_vec(st["worst_direction"])} (static: {st["static_min_capacity"]:.5g} '
                 f'N m along {fmt_vec(st["static_worst_direction"])}), '
                 f'{st["min_capacity"] / st["static_min_capacity"]:.3f} of it; bounded by '
                 f'{_limiting_text(st["worst_limiting"])}')
    return '\n'.join(lines)


def _envelope_text(rep: Dict[str, Any], cfg: AllocatorConfig) -> str:
    u = rep['unit']
    lim = rep['limit_parameter']
    lines = [f'config {rep["config"]} (config_id {rep["config_id"]}): {cfg.n} wheels, '
             f'{len(rep["enabled_wheels"])} enabled, rank {rep["rank"]}'
             + (', defective (parallel or coplanar axes)' if rep['defective'] else '')]
    width = max(5, *(len(w['name']) for w in rep['wheels']))
    lines.append(f'  {"wheel":<{width}}  {"spin axis, body frame":<26}  max_torque [N m]  '
                 f'max_momentum [N m s]  enabled')
    for w in rep['wheels']:
        lines.append(f'  {w["name"]:<{width}}  {fmt_vec(w["axis"]):<26}  '
                     f'{w["max_torque"]:<16.6g}  {w["max_momentum"]:<20.6g}  '
                     f'{"yes" if w["enabled"] else "no"}')
    lines.append(f'{rep["kind"]} envelope [{u}] of the enabled wheels, unit: one wheel\'s limit '
                 f'({lim} {rep["unit_limit"]:.6g} {u})')
    struct = ', '.join(f'{k}: {v}' for k, v in rep['structure'].items())
    lines.append(f'vertices: {rep["vertex_count"]}, structure {{{struct}}} '
                 f'(facets meeting at a vertex: number of such vertices)')
    lines.append(f'facets: {rep["facet_count"]} pairs of parallel facets')
    wcol = max(6, *(len('+'.join(f['wheels'])) for f in rep['facets']))
    lines.append(f'  {"#":>3}  {"wheels":<{wcol}}  {"d [limit]":>9}  {"d [" + u + "]":>11}  '
                 f'{"unit normal":<26}  normal point on facet')
    for k, f in enumerate(rep['facets']):
        lines.append(f'  {k + 1:>3}  {"+".join(f["wheels"]):<{wcol}}  '
                     f'{f["distance_limits"]:>9.4f}  {f["distance"]:>11.5g}  '
                     f'{fmt_vec(f["normal"]):<26}  {"yes" if f["normal_on_facet"] else "no"}'
                     + ('   <- minimum' if f['minimum'] else ''))
    lines.append(f'min capacity (L-inf): {rep["min_capacity_limits"]:.4f} limits = '
                 f'{rep["min_capacity"]:.5g} {u} along {fmt_vec(rep["worst_direction"])}')
    l2 = rep['l2']
    lines.append(f'min capacity (L2, pseudo-inverse): {l2["min_capacity_limits"]:.4f} limits = '
                 f'{l2["min_capacity"]:.5g} {u} along {fmt_vec(l2["worst_direction"])}')
    lines.append(f'  L2 / L-inf of the minimum capacities: {l2["min_ratio"]:.4f}')
    lines.append(f'  L2 / L-inf along the L-inf worst direction: '
                 f'{l2["ratio_at_linf_worst"]:.4f}')
    lines.append(f'  L2 / L-inf along the L2 worst direction: {l2["ratio_at_l2_worst"]:.4f}')
    lines.append(f'  worst L2 / L-inf over all directions: {l2["worst_ratio"]:.4f} along '
                 f'{fmt_vec(l2["worst_ratio_direction"])} (an envelope vertex; '
                 f'{l2["sampled_directions"]} sampled directions give '
                 f'{l2["worst_ratio_sampled"]:.4f}): the L2 law gives '
                 f'{100 * l2["worst_ratio"]:.0f} % of what the wheels can give there')
    for w in cfg.warnings:
        lines.append(f'warning: {w}')
    return '\n'.join(lines)


def run_envelope(args: argparse.Namespace) -> int:
    """
    Run ``rw-allocator envelope``.

    :param args: the parsed arguments
    :return: exit status 0
    :raises UsageError: for a bad file, no 3-D envelope, bad ``--speeds`` / ``--dt``, or a
        plot that cannot be drawn
    """
    speeds = args.speeds
    dt = args.dt
    kind = args.kind or ('momentum' if speeds is None else 'torque')
    if speeds is not None and kind != 'torque':
        raise UsageError('--speeds gives the torque envelope at a wheel state: it does not '
                         'apply to --kind momentum')
    if dt is not None and speeds is None:
        raise UsageError('--dt is the headroom horizon of the --speeds bounds: give --speeds')
    cfg = load(args.config, args.node)
    rep = envelope_report(cfg, kind, args.config)
    if speeds is not None:
        dt = 1.0 / cfg.control_rate_hz if dt is None else dt
        rep['state'], static, current = state_envelope_report(cfg, speeds, dt)
    if args.plot:
        try:
            from rw_allocator.tools.plots.envelope import plot_envelope, plot_state_envelope
            unit = f'(unit: one wheel\'s limit, {rep["unit_limit"]:.6g} {rep["unit"]})'
            if speeds is None:
                plot_envelope(Envelope(cfg.active_array(), kind), args.plot,
                              title=f'{args.config}: {kind} envelope\n{unit}',
                              unit=rep['unit_limit'], vertical_axis=cfg.symmetric_axis)
            else:
                plot_state_envelope(
                    static, current, args.plot, unit=rep['unit_limit'],
                    title=f'{args.config}: torque envelope at --speeds (shaded)\n'
                          f'in the static one {unit}',
                    vertical_axis=cfg.symmetric_axis)
        except ImportError as exc:
            raise UsageError(f'--plot needs matplotlib ({exc})') from None
        except (OSError, ValueError) as exc:
            raise UsageError(f'cannot write --plot {args.plot}: {exc}') from None
        rep['plot'] = str(args.plot)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(_envelope_text(rep, cfg))
        if speeds is not None:
            print(_state_text(rep['state']))
        if args.plot:
            print(f'plot written to {args.plot}')
    return 0
