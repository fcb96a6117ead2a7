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
The ``rw-allocator`` command: envelope reports and one-off allocations from a parameter file.

::

    rw-allocator envelope config/six_wheel.yaml [--kind torque] [--json] [--plot env.png]
    rw-allocator allocate config/six_wheel.yaml 1 2 3 [--kind torque] [--law l2] [--json]

Both read the same ROS 2 parameter file as the node and work on its enabled wheels. Errors in
the file or the arguments print one line, ``rw-allocator: error: ...``, and exit with 2.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from rw_allocator.allocation.envelope import Envelope
from rw_allocator.allocation.laws import allocator, LAWS
from rw_allocator.config.params_file import load_config
from rw_allocator.config.table import AllocatorConfig
from rw_allocator.geometry.linalg import pseudo_inverse
from rw_allocator.geometry.wheel_array import KINDS

PROG = 'rw-allocator'

#: Exit status for an error in the configuration or the arguments.
EXIT_USAGE = 2

#: Directions sampled to confirm the exact worst L2/L-inf ratio (Fibonacci sphere).
N_SAMPLE_DIRECTIONS = 20000

_UNITS = {'momentum': 'N m s', 'torque': 'N m'}
_LIMIT_PARAM = {'momentum': 'max_momentum', 'torque': 'max_torque'}


class UsageError(Exception):
    """A configuration or argument error: reported on one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors raise :class:`UsageError` instead of exiting."""

    def error(self, message):
        """Raise UsageError with the message; argparse would print usage and exit."""
        raise UsageError(message)


def _finite(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f'must be finite, got {text!r}')
    return x


def _unit_interval(text: str) -> float:
    x = _finite(text)
    if not 0.0 <= x <= 1.0:
        raise argparse.ArgumentTypeError(f'must be in [0, 1], got {text!r}')
    return x


def build_parser() -> argparse.ArgumentParser:
    """
    Build the argument parser of ``rw-allocator``.

    :return: the parser, with the subcommands ``envelope``, ``allocate`` and ``simulate``
    """
    parser = _Parser(
        prog=PROG,
        description='Torque and momentum envelopes and exact L-inf (minimax) reaction-wheel '
                    'allocation (Markley et al.), from a ROS 2 parameter file.')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND', parser_class=_Parser)
    sub.required = True

    env = sub.add_parser(
        'envelope', help='print the envelope of the enabled wheels',
        description='Print the array, the envelope structure, its facet table, the minimum '
                    'capacity and the L2 (pseudo-inverse) capacity beside it, for the '
                    'enabled wheels.')
    env.add_argument('config', metavar='CONFIG', help='ROS 2 parameter file (YAML)')
    env.add_argument('--kind', choices=KINDS, default='momentum',
                     help='momentum envelope (limits max_momentum [N m s], default) or torque '
                          'envelope (limits max_torque [N m])')
    env.add_argument('--json', action='store_true', help='print one JSON document instead')
    env.add_argument('--plot', metavar='FILE.png',
                     help='also draw the envelope as a shaded polyhedron (needs matplotlib)')

    alo = sub.add_parser(
        'allocate', help='distribute one vector over the enabled wheels',
        description="Distribute one vector over the enabled wheels and print each wheel's "
                    'value, the envelope utilization and margin, the active facet, and what '
                    'was achieved and left unallocated. X Y Z is the vector in W-space, the '
                    'sum of the wheel values along their spin axes: the total wheel momentum '
                    'H = W h [N m s] (--kind momentum) or the wheel torque sum W u [N m] '
                    '(--kind torque, which is minus the torque on the body). Negative values '
                    'work as they are (-1.5); put -- before the vector for exponent forms '
                    '(-- -1e-3 0 0).')
    alo.add_argument('config', metavar='CONFIG', help='ROS 2 parameter file (YAML)')
    alo.add_argument('x', metavar='X', type=_finite,
                     help='W-space vector, body frame: total wheel momentum W h [N m s] or '
                          'wheel torque sum W u [N m], x component')
    alo.add_argument('y', metavar='Y', type=_finite, help='y component')
    alo.add_argument('z', metavar='Z', type=_finite, help='z component')
    alo.add_argument('--kind', choices=KINDS, default='momentum',
                     help='momentum (values [N m s], limits max_momentum, default) or torque '
                          '(values [N m], limits max_torque)')
    alo.add_argument('--law', choices=LAWS, default=None,
                     help='distribution law (default: allocation_law of CONFIG)')
    alo.add_argument('--k', type=_unit_interval, default=None, metavar='K',
                     help='blend factor in [0, 1] for --law blend (default: blend_k of CONFIG)')
    alo.add_argument('--saturate', action='store_true',
                     help='scale a vector outside the envelope back to it along its own '
                          'direction and report the rest as unallocated')
    alo.add_argument('--json', action='store_true', help='print one JSON document instead')
    from rw_allocator.tools.demo import add_demo_parser
    from rw_allocator.tools.cli.simulate import add_simulate_parser
    add_simulate_parser(sub)
    add_demo_parser(sub)
    from rw_allocator.tools.cli.bag import add_bag_parsers
    add_bag_parsers(sub)                        # replay, play, record
    return parser


# ---------------------------------------------------------------------- helpers
def _vec(a) -> List[float]:
    return [float(x) + 0.0 for x in np.ravel(a)]


def _fmt_num(x: float, fmt: str) -> str:
    text = format(float(x), fmt)
    return format(0.0, fmt) if float(text) == 0.0 else text    # no '-0.0000'


def _fmt_vec(a, fmt: str = '+.4f') -> str:
    return '[' + ' '.join(_fmt_num(x, fmt) for x in np.ravel(a)) + ']'


def _load(path: str) -> AllocatorConfig:
    try:
        return load_config(path)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def _fibonacci_sphere(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = math.pi * (3.0 - math.sqrt(5.0)) * k
    r = np.sqrt(1.0 - z * z)
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def _wheels(cfg: AllocatorConfig) -> List[Dict[str, Any]]:
    return [{'name': cfg.wheel_names[k], 'number': k + 1, 'axis': _vec(cfg.axes[k]),
             'max_torque': float(cfg.tau_max[k]), 'max_momentum': float(cfg.h_max[k]),
             'wheel_inertia': float(cfg.inertia[k]), 'enabled': bool(cfg.enabled[k])}
            for k in range(cfg.n)]


# ---------------------------------------------------------------------- envelope
def envelope_report(cfg: AllocatorConfig, kind: str = 'momentum',
                    config_path: str = '') -> Dict[str, Any]:
    """
    Collect the envelope report of a configuration's enabled wheels.

    Lengths come twice: physical ([N m s] or [N m]) and in units of one wheel's limit (the
    largest limit of the enabled wheels; with identical wheels, the paper's numbers).

    The worst L2/L-inf capacity ratio over all directions is exact: the L-inf envelope is the
    unit ball of the minimax gauge and the L2 gauge is convex, so the ratio is smallest at an
    envelope vertex. A dense direction sample confirms it.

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
    env: Envelope = Envelope(arr, kind)
    unit = float(np.max(env.limits))
    names = arr.names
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
            'normal': _vec(env.normals[f]),
            'normal_on_facet': bool(np.any(env.pairs.normal_on_facet[rows])),
            'minimum': bool(f == int(np.argmin(env.distances))),
        })
    # L2 beside L-inf
    pinv = pseudo_inverse(arr.W)
    vert_l2 = np.max(np.abs(env.vertices @ pinv.T) / env.limits, axis=1)
    kv = int(np.argmax(vert_l2))
    worst_ratio = 1.0 / float(vert_l2[kv])
    worst_ratio_dir = env.vertices[kv] / np.linalg.norm(env.vertices[kv])
    dirs = _fibonacci_sphere(N_SAMPLE_DIRECTIONS)
    sampled = float(np.min(env.l2_capacity(dirs) / env.capacity(dirs)))
    l2_min = env.l2_min_capacity
    l2_dir = env.l2_worst_direction
    return {
        'config': config_path,
        'config_id': cfg.config_id,
        'kind': kind,
        'unit': _UNITS[kind],
        'limit_parameter': _LIMIT_PARAM[kind],
        'unit_limit': unit,
        'wheels': _wheels(cfg),
        'enabled_wheels': list(names),
        'rank': int(arr.rank),
        'defective': bool(arr.is_defective()),
        'vertex_count': int(len(env.vertices)),
        'structure': {str(c): v for c, v in sorted(env.structure().items())},
        'vertices': [_vec(v) for v in env.vertices],
        'facet_count': len(facets),
        'facets': facets,
        'min_capacity': env.min_capacity,
        'min_capacity_limits': env.min_capacity / unit,
        'worst_direction': _vec(env.worst_direction),
        'l2': {
            'min_capacity': l2_min,
            'min_capacity_limits': l2_min / unit,
            'worst_direction': _vec(l2_dir),
            'min_ratio': l2_min / env.min_capacity,
            'ratio_at_linf_worst': float(env.l2_capacity(env.worst_direction))
            / env.min_capacity,
            'ratio_at_l2_worst': l2_min / float(env.capacity(l2_dir)),
            'worst_ratio': worst_ratio,
            'worst_ratio_direction': _vec(worst_ratio_dir),
            'worst_ratio_sampled': sampled,
            'sampled_directions': N_SAMPLE_DIRECTIONS,
        },
    }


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
        lines.append(f'  {w["name"]:<{width}}  {_fmt_vec(w["axis"]):<26}  '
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
                     f'{_fmt_vec(f["normal"]):<26}  {"yes" if f["normal_on_facet"] else "no"}'
                     + ('   <- minimum' if f['minimum'] else ''))
    lines.append(f'min capacity (L-inf): {rep["min_capacity_limits"]:.4f} limits = '
                 f'{rep["min_capacity"]:.5g} {u} along {_fmt_vec(rep["worst_direction"])}')
    l2 = rep['l2']
    lines.append(f'min capacity (L2, pseudo-inverse): {l2["min_capacity_limits"]:.4f} limits = '
                 f'{l2["min_capacity"]:.5g} {u} along {_fmt_vec(l2["worst_direction"])}')
    lines.append(f'  L2 / L-inf of the minimum capacities: {l2["min_ratio"]:.4f}')
    lines.append(f'  L2 / L-inf along the L-inf worst direction: '
                 f'{l2["ratio_at_linf_worst"]:.4f}')
    lines.append(f'  L2 / L-inf along the L2 worst direction: {l2["ratio_at_l2_worst"]:.4f}')
    lines.append(f'  worst L2 / L-inf over all directions: {l2["worst_ratio"]:.4f} along '
                 f'{_fmt_vec(l2["worst_ratio_direction"])} (an envelope vertex; '
                 f'{l2["sampled_directions"]} sampled directions give '
                 f'{l2["worst_ratio_sampled"]:.4f}): the L2 law gives '
                 f'{100 * l2["worst_ratio"]:.0f} % of what the wheels can give there')
    for w in cfg.warnings:
        lines.append(f'warning: {w}')
    return '\n'.join(lines)


def _cmd_envelope(args) -> int:
    cfg = _load(args.config)
    rep = envelope_report(cfg, args.kind, args.config)
    if args.plot:
        try:
            from rw_allocator.tools.plots.envelope import plot_envelope
            env = Envelope(cfg.active_array(), args.kind)
            vertical = None if cfg.values['wheel_axes'] else cfg.values['symmetric.axis']
            title = (f"{args.config}: {args.kind} envelope\n(unit: one wheel's limit, "
                     f'{rep["unit_limit"]:.6g} {rep["unit"]})')
            plot_envelope(env, args.plot, title=title, unit=rep['unit_limit'],
                          vertical_axis=vertical)
        except ImportError as exc:
            raise UsageError(f'--plot needs matplotlib ({exc})') from None
        except (OSError, ValueError) as exc:
            raise UsageError(f'cannot write --plot {args.plot}: {exc}') from None
        rep['plot'] = str(args.plot)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(_envelope_text(rep, cfg))
        if args.plot:
            print(f'plot written to {args.plot}')
    return 0


# ---------------------------------------------------------------------- allocate
def allocation_report(cfg: AllocatorConfig, vector: Sequence[float], kind: str = 'momentum',
                      law: Optional[str] = None, k: Optional[float] = None,
                      saturate: bool = False) -> Dict[str, Any]:
    """
    Allocate one W-space vector over a configuration's enabled wheels and report it.

    :param cfg: the configuration
    :param vector: total wheel momentum W h [N m s] or wheel torque sum W u [N m], (3,)
    :param kind: ``'momentum'`` or ``'torque'``
    :param law: ``'linf'``, ``'l2'`` or ``'blend'`` (default: the configuration's)
    :param k: blend factor (default: the configuration's ``blend_k``)
    :param saturate: scale a vector outside the envelope back to it
    :return: a JSON-serializable report; ``values`` has one entry per configured wheel
        (disabled wheels get 0)
    :raises UsageError: for ``k`` with a law other than blend
    """
    law = law or cfg.law
    if k is not None and law != 'blend':
        raise UsageError(f'--k applies to --law blend only, the law is {law!r}')
    k = cfg.blend_k if k is None else float(k)
    arr = cfg.active_array()
    if arr is None:
        raise UsageError('no wheel is enabled: nothing to allocate')
    res = allocator(arr, law, kind, k).allocate(np.asarray(vector, dtype=float), saturate)
    idx = cfg.active_indices
    limits = cfg.h_max if kind == 'momentum' else cfg.tau_max
    values = np.zeros(cfg.n)
    values[list(idx)] = res.values
    saturated = np.zeros(cfg.n, dtype=bool)
    saturated[list(idx)] = res.saturated
    pair = [int(p) for p in np.ravel(res.facet_pair)]
    facet = int(res.facet)
    if law == 'l2' or facet < 0:
        facet_info = None
    else:
        facet_info = {'index': facet, 'side': int(res.facet_side)}
        if min(pair) >= 0:
            names = [arr.names[p] for p in pair]
            facet_info.update(wheels=names,
                              wheel_numbers=[cfg.wheel_names.index(s) + 1 for s in names])
        else:
            facet_info.update(wheels=None, wheel_numbers=None)
    return {
        'kind': kind,
        'unit': _UNITS[kind],
        'law': law,
        'k': k if law == 'blend' else None,
        'saturate': bool(saturate),
        'command': _vec(res.command),
        'wheels': [{'name': cfg.wheel_names[j], 'number': j + 1, 'value': float(values[j]),
                    'fraction': float(values[j] / limits[j]), 'saturated': bool(saturated[j]),
                    'enabled': bool(cfg.enabled[j])} for j in range(cfg.n)],
        'values': _vec(values),
        'utilization': float(res.utilization),
        'margin': float(res.margin),
        'margin_warn': cfg.margin_warn,
        'peak_fraction': float(res.peak_fraction),
        'scale': float(res.scale),
        'within_envelope': bool(res.within_envelope),
        'facet': facet_info,
        'achieved': _vec(res.achieved),
        'unallocated': _vec(res.unallocated),
        'rank': int(arr.rank),
        'lost_axes': [_vec(a) for a in cfg.lost_axes],
        'config_id': cfg.config_id,
    }


def _allocation_text(rep: Dict[str, Any], cfg: AllocatorConfig, path: str) -> str:
    u = rep['unit']
    what = 'total wheel momentum W h' if rep['kind'] == 'momentum' else 'wheel torque sum W u'
    law = rep['law'] + (f' (k = {rep["k"]:g})' if rep['k'] is not None else '')
    lines = [f'{what} = {_fmt_vec(rep["command"], ".6g")} {u} (W-space, body frame), law '
             f'{law}, config {path} (config_id {rep["config_id"]})']
    width = max(5, *(len(w['name']) for w in rep['wheels']))
    lines.append(f'  {"wheel":<{width}}  {"value [" + u + "]":>16}  {"fraction":>9}  saturated')
    for w in rep['wheels']:
        if not w['enabled']:
            lines.append(f'  {w["name"]:<{width}}  {0.0:>+16.6f}  {"":>9}  disabled')
            continue
        lines.append(f'  {w["name"]:<{width}}  {_fmt_num(w["value"], "+16.6f")}  '
                     f'{_fmt_num(w["fraction"], "+9.4f")}  '
                     f'{"yes" if w["saturated"] else "no"}')
    note = '' if rep['within_envelope'] else '  (outside the envelope)'
    if rep['within_envelope'] and rep['margin'] < rep['margin_warn']:
        note = f'  (below margin_warn {rep["margin_warn"]:g})'
    lines.append(f'utilization {rep["utilization"]:.4f}, margin {rep["margin"]:+.4f}{note}')
    lines.append(f'peak wheel fraction {rep["peak_fraction"]:.4f}, scale {rep["scale"]:.6g}'
                 + ('' if rep['saturate'] else ' (no --saturate)'))
    f = rep['facet']
    if f is None:
        lines.append('active facet: none (the l2 law selects no facet)' if rep['law'] == 'l2'
                     else 'active facet: none')
    elif f['wheels'] is None:
        lines.append(f'active facet: #{f["index"] + 1} side {f["side"]:+d} (a zonogon facet of '
                     f'three or more coplanar wheels, or a rank-deficient array)')
    else:
        lines.append(f'active facet pair: {", ".join(f["wheels"])} (wheels '
                     f'{", ".join(str(x) for x in f["wheel_numbers"])}), facet '
                     f'#{f["index"] + 1} side {f["side"]:+d}')
    lines.append(f'achieved     {_fmt_vec(rep["achieved"], "+.6f")} {u}')
    lines.append(f'unallocated  {_fmt_vec(rep["unallocated"], "+.6f")} {u}')
    for w in cfg.warnings:
        lines.append(f'warning: {w}')
    return '\n'.join(lines)


def _cmd_allocate(args) -> int:
    cfg = _load(args.config)
    rep = allocation_report(cfg, [args.x, args.y, args.z], args.kind, args.law, args.k,
                            args.saturate)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(_allocation_text(rep, cfg, args.config))
    return 0


# ---------------------------------------------------------------------- entry point
def main(argv: Optional[Sequence[str]] = None) -> int:
    """
    Run ``rw-allocator``.

    :param argv: arguments without the program name (default: ``sys.argv[1:]``)
    :return: exit status: 0 on success, 2 for an error in the configuration or the
        arguments (one line on stderr), 1 for an unexpected internal error (one line too)
    """
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        if args.command == 'envelope':
            return _cmd_envelope(args)
        if args.command == 'allocate':
            return _cmd_allocate(args)
        return args.func(args)
    except UsageError as exc:
        print(f'{PROG}: error: {exc}', file=sys.stderr)
        return EXIT_USAGE
    except SystemExit as exc:                   # --help and --version
        return exc.code if isinstance(exc.code, int) else 0
    except BrokenPipeError:                     # e.g. `rw-allocator ... | head`
        return 0
    except Exception as exc:                    # never a traceback
        print(f'{PROG}: internal error: {type(exc).__name__}: {exc}', file=sys.stderr)
        return 1
