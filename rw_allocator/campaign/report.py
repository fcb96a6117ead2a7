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
What a campaign's table says: ``summary.md`` and the plots (PNG).

* ``summary.md``: the pass rate and the percentiles of the slew time and the torque margin,
  over every run and per group (the spec's ``plots.group``, else its grid cells), the errors
  by kind, and the worst runs with the command that re-runs one of them alone.
* ``slew_time_box.png``: the slew time per group (box plots; a run that never settled is
  drawn at the top, beyond the largest slew time, and counted in the label).
* ``pass_map.png``: pass and fail over two parameters (``plots.map``, else the first two
  scalar parameters).
* ``cdf.png``: the CDFs of the slew time, the minimum torque margin and the momentum
  margin.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import List, Sequence

import numpy as np
from rw_allocator.campaign.spec import CampaignSpec, format_value

#: Worst runs listed in summary.md.
WORST = 10

#: The figure the worst runs are ranked by (a run that never settled ranks first).
RANK_BY = 'slew_time_s'


def _groups(spec: CampaignSpec, frame) -> List[str]:
    """Return the columns runs are grouped by."""
    group = spec.plots.get('group')
    if group:
        return [group]
    names = [d.name for d in spec.grid]
    if 'failure.wheel' in frame.columns and 'failure.wheel' not in names:
        names.insert(0, 'failure.wheel')
    if 'allocation_law' in frame.columns and 'allocation_law' not in names:
        names.append('allocation_law')
    return names


def _grouped(frame, keys: Sequence[str]):
    """Return the groups of ``frame`` by ``keys``, a vector key by its text (sorted)."""
    keyed = frame.assign(**{k: frame[k].map(format_value) for k in keys
                            if frame[k].map(lambda v: isinstance(v, (list, tuple, np.ndarray)))
                            .any()})
    return keyed.groupby(list(keys), sort=True)


def _percentiles(x: np.ndarray) -> str:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return '- | - | -'
    p = np.percentile(x, [5, 50, 95])
    return ' | '.join(f'{v:.4g}' for v in p)


def _label(keys: Sequence[str], values) -> str:
    if not isinstance(values, tuple):
        values = (values,)
    return ', '.join(f'{k.split(".")[-1]}={v}' for k, v in zip(keys, values))


def summary_markdown(spec: CampaignSpec, frame, out: Path) -> str:
    """
    Return the text of ``summary.md``.

    :param spec: the campaign
    :param frame: its table (pandas)
    :param out: its directory (for the re-run command)
    """
    n = len(frame)
    ok = int(frame['passed'].sum())
    err = frame['error'].fillna('')
    lines = [f'# Campaign {spec.name}', '']
    if spec.description:
        lines += [spec.description, '']
    req = ', '.join(f'{k} in [{"-inf" if lo is None else lo}, {"inf" if hi is None else hi}]'
                    for k, (lo, hi) in spec.requirements.items()) or 'none (no error)'
    lines += [f'{n} runs (seed {spec.seed}, {spec.cells} grid cell(s) x {spec.runs_per_cell}), '
              f'scenario `{spec.scenario}`; requirements: {req}.', '',
              f'**Pass rate: {ok} of {n} ({100.0 * ok / max(n, 1):.1f} %)**; '
              f'{int((err != "").sum())} run(s) with an error.', '']
    keys = _groups(spec, frame)
    lines += ['| group | runs | passed | pass rate | slew time p5 [s] | p50 [s] | p95 [s] | '
              'not settled | min torque margin p5 | p50 | p95 |',
              '|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|']
    parts = [('all', frame)] + ([(
        _label(keys, k), g) for k, g in _grouped(frame, keys)] if keys else [])
    for name, g in parts:
        slew = g['slew_time_s'].to_numpy(dtype=float, na_value=np.nan)
        lines.append(f'| {name} | {len(g)} | {int(g["passed"].sum())} | '
                     f'{100.0 * g["passed"].mean():.1f} % | {_percentiles(slew)} | '
                     f'{int(np.isnan(slew).sum())} | '
                     f'{_percentiles(g["min_torque_margin"].to_numpy(float, na_value=np.nan))} |')
    beyond = frame['min_torque_margin'].to_numpy(dtype=float, na_value=np.nan) < 0.0
    if beyond.any():
        outside = frame['time_outside_envelope_s'].to_numpy(dtype=float, na_value=np.nan)
        lines += ['', f'A negative torque margin: the slew law commanded beyond the torque '
                      f'envelope ({int(beyond.sum())} of {n} runs, a median '
                      f'{np.nanmedian(outside):.3g} s per run); the allocator scaled each such '
                      f'command back along its direction onto the envelope '
                      f'(`unallocated_impulse_Nms`).']
    kinds = err[err != ''].str.split(':').str[0].value_counts()
    if len(kinds):
        lines += ['', 'Errors: ' + ', '.join(f'{k} {v}' for k, v in kinds.items()) + '.']
    rank = frame[RANK_BY].to_numpy(dtype=float, na_value=np.inf)
    rank = np.where(err != '', math.inf, rank)
    worst = np.argsort(-rank, kind='stable')[:WORST]
    lines += ['', f'Worst runs by {RANK_BY} (not settled or failed first):', '',
              '| run | slew time [s] | final error [deg] | min torque margin | error | values |',
              '|---:|---:|---:|---:|---|---|']
    params = [d.name for d in spec.parameters]
    for k in worst:
        row = frame.iloc[int(k)]
        vals = ', '.join(f'{p}={format_value(row[p])}' for p in params)
        shown = (RANK_BY, 'final_error_deg', 'min_torque_margin')
        figs = ' | '.join(format_value(row[m]) for m in shown)
        lines.append(f'| {int(row["run_id"])} | {figs} | {row["error"] or ""} | {vals} |')
    if len(worst):
        first = int(frame.iloc[int(worst[0])]['run_id'])
        lines += ['', f'Re-run one alone and plot it: `rw-allocator campaign {out} --rerun '
                      f'{first} --plot`']
    return '\n'.join(lines) + '\n'


def _scalar_params(spec: CampaignSpec, frame) -> List[str]:
    out = []
    for d in spec.parameters:
        col = frame[d.name]
        if d.kind != 'constant' and col.map(lambda v: isinstance(v, (int, float, np.number))
                                            and not isinstance(v, bool)).all():
            out.append(d.name)
    return out


def write_plots(spec: CampaignSpec, frame, out: Path) -> List[Path]:
    """
    Draw the campaign's plots as PNG files.

    :return: the files written (none without matplotlib)
    """
    try:
        import matplotlib
        matplotlib.use('Agg')
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    files = []
    slew = frame['slew_time_s'].to_numpy(dtype=float, na_value=np.nan)
    keys = _groups(spec, frame)
    groups = list(_grouped(frame, keys)) if keys else [('all', frame)]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.5 * len(groups) + 2) if keys else 6.0, 4.5))
    top = np.nanmax(slew) * 1.1 if np.isfinite(slew).any() else 1.0
    data, labels = [], []
    for k, g in groups:
        s = g['slew_time_s'].to_numpy(dtype=float, na_value=np.nan)
        miss = int(np.isnan(s).sum())
        data.append(np.where(np.isnan(s), top, s))
        labels.append(_label(keys, k) + (f'\n({miss} not settled)' if miss else ''))
    ax.boxplot(data, showfliers=True)
    ax.set_xticks(range(1, len(labels) + 1), labels, rotation=60, ha='right', fontsize=7)
    ax.set_ylabel('slew time to 0.01 deg [s]')
    ax.set_title(f'{spec.name}: slew time per {", ".join(k.split(".")[-1] for k in keys)}'
                 if keys else f'{spec.name}: slew time')
    fig.tight_layout()
    files.append(_save(fig, out / 'slew_time_box.png'))
    plt.close(fig)

    pair = spec.plots.get('map') or _scalar_params(spec, frame)[:2]
    if len(pair) == 2:
        fig, ax = plt.subplots(figsize=(6.0, 4.5))
        ok = frame['passed'].to_numpy(bool)
        x, y = (frame[p].to_numpy(dtype=float) for p in pair)
        ax.scatter(x[ok], y[ok], s=12, c='tab:green', label=f'pass ({int(ok.sum())})')
        ax.scatter(x[~ok], y[~ok], s=16, c='tab:red', marker='x',
                   label=f'fail ({int((~ok).sum())})')
        ax.set_xlabel(pair[0])
        ax.set_ylabel(pair[1])
        ax.legend(fontsize=8)
        ax.set_title(f'{spec.name}: pass / fail')
        fig.tight_layout()
        files.append(_save(fig, out / 'pass_map.png'))
        plt.close(fig)

    fig, axes = plt.subplots(1, 3, figsize=(14.0, 4.0))
    columns = {name: frame[name].to_numpy(dtype=float, na_value=np.nan)
               for name in ('slew_time_s', 'min_torque_margin', 'peak_momentum_fraction')}
    for ax, values, label in (
            (axes[0], columns['slew_time_s'], 'slew time to 0.01 deg [s]'),
            (axes[1], columns['min_torque_margin'],
             'min torque margin of the command (< 0: beyond the envelope)'),
            (axes[2], 1.0 - columns['peak_momentum_fraction'],
             'momentum margin: 1 - peak |h_k| / h_max_k')):
        v = np.sort(values)
        v = v[np.isfinite(v)]
        if v.size:
            ax.step(v, np.arange(1, v.size + 1) / len(frame), where='post')
        ax.set_xlabel(label)
        ax.set_ylabel('fraction of runs')
        ax.set_ylim(0.0, 1.0)
        ax.grid(True, alpha=0.3)
    axes[0].set_title('CDF (runs that never settled stay below 1)', fontsize=9)
    fig.tight_layout()
    files.append(_save(fig, out / 'cdf.png'))
    plt.close(fig)
    return files


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    return path


def write_report(spec: CampaignSpec, table, out: Path) -> List[Path]:
    """
    Write ``summary.md`` and the plots of a campaign's table.

    :param spec: the campaign
    :param table: its table (pyarrow)
    :param out: its directory
    :return: the files written
    """
    frame = table.to_pandas()
    path = Path(out) / 'summary.md'
    path.write_text(summary_markdown(spec, frame, Path(out)), encoding='utf-8')
    return [path] + write_plots(spec, frame, Path(out))


__all__ = ['summary_markdown', 'write_plots', 'write_report']
