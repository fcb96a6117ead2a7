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
``rw-allocator allocate``: distribute one W-space vector over a parameter file's wheels.

::

    rw-allocator allocate config/six_wheel.yaml 1 2 3 [--kind torque] [--law l2] [--json]
    rw-allocator allocate config/six_wheel.yaml --body-torque [--json] -- 0.01 0 -1e-3

Prints each wheel's value, the envelope utilization and margin, the active facet, and what
was achieved and left unallocated. With ``--body-torque`` the vector is what the node takes on
``torque_command``: the torque the wheels exert on the body [N m], so ``W u = -torque_B``, and
the wheel torques printed are the ones the node answers (no sign flip).
"""

from __future__ import annotations

import argparse
import json
from typing import Any, Dict, Optional, Sequence

import numpy as np
from rw_allocator.allocation.laws import allocator, LAWS
from rw_allocator.config.config import AllocatorConfig
from rw_allocator.geometry.wheel_array import KINDS
from rw_allocator.tools.cli.common import (
    add_node_argument, as_list, finite, fmt_num, fmt_vec, load, unit_interval, UNITS,
    UsageError)


def add_allocate_parser(subparsers: Any) -> argparse.ArgumentParser:
    """
    Register the ``allocate`` subcommand.

    :param subparsers: the object ``ArgumentParser.add_subparsers()`` returned
    :return: the subcommand's parser (its default ``func`` is :func:`run_allocate`)
    """
    p = subparsers.add_parser(
        'allocate', help='distribute one vector over the enabled wheels',
        description="Distribute one vector over the enabled wheels and print each wheel's "
                    'value, the envelope utilization and margin, the active facet, and what '
                    'was achieved and left unallocated. X Y Z is the vector in W-space, the '
                    'sum of the wheel values along their spin axes: the total wheel momentum '
                    'H = W h [N m s] (--kind momentum) or the wheel torque sum W u [N m] '
                    '(--kind torque, which is minus the torque on the body). With '
                    '--body-torque, X Y Z is the torque the wheels exert on the body [N m], '
                    "the node's torque_command convention (W u = -torque): the wheel torques "
                    'printed are those the node answers. Negative values work as they are '
                    '(-1.5); put -- before the vector for exponent forms (-- -1e-3 0 0).')
    p.add_argument('config', metavar='CONFIG', help='ROS 2 parameter file (YAML)')
    p.add_argument('x', metavar='X', type=finite,
                   help='W-space vector, body frame: total wheel momentum W h [N m s] or '
                        'wheel torque sum W u [N m], x component')
    p.add_argument('y', metavar='Y', type=finite, help='y component')
    p.add_argument('z', metavar='Z', type=finite, help='z component')
    p.add_argument('--kind', choices=KINDS, default=None,
                   help='momentum (values [N m s], limits max_momentum, default) or torque '
                        '(values [N m], limits max_torque)')
    p.add_argument('--body-torque', action='store_true',
                   help='X Y Z is the torque on the body [N m] as on torque_command (the '
                        "node's convention, W u = -torque); implies --kind torque; achieved "
                        'and unallocated are then body torques too')
    p.add_argument('--law', choices=LAWS, default=None,
                   help='distribution law (default: allocation_law of CONFIG)')
    p.add_argument('--k', type=unit_interval, default=None, metavar='K',
                   help='blend factor in [0, 1] for --law blend (default: blend_k of CONFIG)')
    p.add_argument('--saturate', action='store_true',
                   help='scale a vector outside the envelope back to it along its own '
                        'direction and report the rest as unallocated')
    p.add_argument('--json', action='store_true', help='print one JSON document instead')
    p.set_defaults(func=run_allocate)
    add_node_argument(p)
    return p


def _facet_info(cfg: AllocatorConfig, names: Sequence[str], law: str,
                res: Any) -> Optional[Dict[str, Any]]:
    """Describe the active facet of an allocation (None for the l2 law or no facet)."""
    facet = int(res.facet)
    if law == 'l2' or facet < 0:
        return None
    info = {'index': facet, 'side': int(res.facet_side)}
    pair = [int(p) for p in np.ravel(res.facet_pair)]
    if min(pair) >= 0:
        wheels = [names[p] for p in pair]
        info.update(wheels=wheels,
                    wheel_numbers=[cfg.wheel_names.index(s) + 1 for s in wheels])
    else:
        info.update(wheels=None, wheel_numbers=None)
    return info


def allocation_report(cfg: AllocatorConfig, vector: Sequence[float], kind: str = 'momentum',
                      law: Optional[str] = None, k: Optional[float] = None,
                      saturate: bool = False, body_torque: bool = False) -> Dict[str, Any]:
    """
    Allocate one W-space vector over a configuration's enabled wheels and report it.

    :param cfg: the configuration
    :param vector: total wheel momentum W h [N m s] or wheel torque sum W u [N m], (3,);
        with ``body_torque`` the torque on the body [N m] (W u = -vector)
    :param kind: ``'momentum'`` or ``'torque'``
    :param law: ``'linf'``, ``'l2'`` or ``'blend'`` (default: the configuration's)
    :param k: blend factor (default: the configuration's ``blend_k``)
    :param saturate: scale a vector outside the envelope back to it
    :param body_torque: ``vector`` is the body torque of ``torque_command`` (kind torque);
        the report then has ``body_torque``, ``achieved_body_torque`` and
        ``unallocated_body_torque`` [N m] besides the W-space vectors
    :return: a JSON-serializable report; ``values`` has one entry per configured wheel
        (disabled wheels get 0)
    :raises UsageError: for ``k`` with a law other than blend, ``body_torque`` with kind
        momentum
    """
    if body_torque and kind != 'torque':
        raise UsageError(f'--body-torque is a torque command, not --kind {kind}')
    if body_torque:
        vector = -np.asarray(vector, dtype=float)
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
    rep = {
        'kind': kind,
        'body_torque_input': bool(body_torque),
        'unit': UNITS[kind],
        'law': law,
        'k': k if law == 'blend' else None,
        'saturate': bool(saturate),
        'command': as_list(res.command),
        'wheels': [{'name': cfg.wheel_names[j], 'number': j + 1, 'value': float(values[j]),
                    'fraction': float(values[j] / limits[j]), 'saturated': bool(saturated[j]),
                    'enabled': bool(cfg.enabled[j])} for j in range(cfg.n)],
        'values': as_list(values),
        'utilization': float(res.utilization),
        'margin': float(res.margin),
        'margin_warn': cfg.margin_warn,
        'peak_fraction': float(res.peak_fraction),
        'scale': float(res.scale),
        'within_envelope': bool(res.within_envelope),
        'facet': _facet_info(cfg, arr.names, law, res),
        'achieved': as_list(res.achieved),
        'unallocated': as_list(res.unallocated),
        'rank': int(arr.rank),
        'lost_axes': [as_list(a) for a in cfg.lost_axes],
        'config_id': cfg.config_id,
    }
    if body_torque:
        rep.update(body_torque=as_list(-res.command), achieved_body_torque=as_list(-res.achieved),
                   unallocated_body_torque=as_list(-res.unallocated))
    return rep


def _allocation_text(rep: Dict[str, Any], cfg: AllocatorConfig, path: str) -> str:
    u = rep['unit']
    what = 'total wheel momentum W h' if rep['kind'] == 'momentum' else 'wheel torque sum W u'
    law = rep['law'] + (f' (k = {rep["k"]:g})' if rep['k'] is not None else '')
    lines = [f'{what} = {fmt_vec(rep["command"], ".6g")} {u} (W-space, body frame), law '
             f'{law}, config {path} (config_id {rep["config_id"]})']
    if rep['body_torque_input']:
        lines.insert(0, f'torque on the body = {fmt_vec(rep["body_torque"], ".6g")} N m '
                        f'(torque_command convention, W u = -torque)')
    width = max(5, *(len(w['name']) for w in rep['wheels']))
    lines.append(f'  {"wheel":<{width}}  {"value [" + u + "]":>16}  {"fraction":>9}  saturated')
    for w in rep['wheels']:
        if not w['enabled']:
            lines.append(f'  {w["name"]:<{width}}  {0.0:>+16.6f}  {"":>9}  disabled')
            continue
        lines.append(f'  {w["name"]:<{width}}  {fmt_num(w["value"], "+16.6f")}  '
                     f'{fmt_num(w["fraction"], "+9.4f")}  '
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
    lines.append(f'achieved     {fmt_vec(rep["achieved"], "+.6f")} {u}')
    lines.append(f'unallocated  {fmt_vec(rep["unallocated"], "+.6f")} {u}')
    if rep['body_torque_input']:
        lines.append(f'achieved torque on the body     '
                     f'{fmt_vec(rep["achieved_body_torque"], "+.6f")} N m')
        lines.append(f'unallocated torque on the body  '
                     f'{fmt_vec(rep["unallocated_body_torque"], "+.6f")} N m')
    for w in cfg.warnings:
        lines.append(f'warning: {w}')
    return '\n'.join(lines)


def run_allocate(args: argparse.Namespace) -> int:
    """
    Run ``rw-allocator allocate``.

    :param args: the parsed arguments
    :return: exit status 0
    :raises UsageError: for a bad file, no enabled wheel, or ``--k`` without the blend law
    """
    cfg = load(args.config, args.node)
    kind = args.kind or ('torque' if args.body_torque else 'momentum')
    rep = allocation_report(cfg, [args.x, args.y, args.z], kind, args.law, args.k,
                            args.saturate, args.body_torque)
    if args.json:
        print(json.dumps(rep, indent=2))
    else:
        print(_allocation_text(rep, cfg, args.config))
    return 0
