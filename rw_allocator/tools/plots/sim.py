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
Plots of a closed-loop run (:class:`rw_allocator.sim.result.SimResult`), one PNG each.

matplotlib is imported only inside the plotting functions, on an Agg canvas (no pyplot, no
global backend state), so importing this module costs nothing. A run saved by ``sim_node``
(:func:`rw_allocator.sim.result.load_result`) plots like one simulated in-process.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Union

import numpy as np

from rw_allocator.allocation.envelope import Envelope
from rw_allocator.sim.result import DIRECTION_MIN_UTILIZATION, SimResult, SLEW_DONE_DEG
from rw_allocator.tools.plots import require_matplotlib

#: File names written by :func:`write_plots`, in order.
PLOT_FILES = ('wheel_speeds.png', 'wheel_torques.png', 'margins.png', 'attitude_error.png',
              'momentum_envelope.png', 'torque_bounds.png', 'torque_direction.png')

#: Direction errors below this [deg] are drawn at it (log scale; exact runs reach 1e-14).
DIRECTION_FLOOR_DEG = 1e-12

PathLike = Union[str, Path]


def _figure(figsize=(9.0, 5.5)):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _title(result: SimResult, what: str) -> str:
    law = result.law + (f' (k = {result.blend_k:g})' if result.law == 'blend' else '')
    return f'{result.name or "simulation"}: {what}, law {law}'


def _mark_events(ax, result: SimResult) -> None:
    for t, text in result.events:
        if 'failed' in text:
            ax.axvline(t, color='k', linestyle=':', linewidth=1.0)


def _save(fig, path: PathLike) -> Path:
    path = Path(path)
    fig.savefig(path, dpi=110)
    return path


def plot_wheel_speeds(result: SimResult, path: PathLike) -> Path:
    """
    Plot the relative wheel speeds with their limits and the zero-speed band.

    :param result: the run
    :param path: PNG file
    :return: the path written
    """
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    names = result.plant.array.names
    for k in range(result.plant.n):
        ax.plot(result.t, result.wheel_speeds[:, k], label=names[k], linewidth=1.2)
    lim = float(np.min(result.plant.speed_limit))
    ax.axhline(lim, color='r', linestyle='--', linewidth=0.8, label='speed limit h_max / J')
    ax.axhline(-lim, color='r', linestyle='--', linewidth=0.8)
    band = result.settings.zero_speed_band
    if band > 0:
        ax.axhspan(-band, band, color='orange', alpha=0.2, label='zero-speed band')
    _mark_events(ax, result)
    ax.set_xlabel('time [s]')
    ax.set_ylabel('wheel speed relative to body [rad/s]')
    ax.set_title(_title(result, 'wheel speeds'))
    ax.grid(True, alpha=0.3)
    ax.legend(loc='best', fontsize='small', ncol=2)
    fig.tight_layout()
    return _save(fig, path)


def draw_wheel_torques(result: SimResult):
    """
    Draw commanded and applied wheel motor torques, the commanded on top.

    The applied torque (solid, wide, translucent) follows the command closely, so the
    commanded line (dashed, narrow, same colour) is drawn over it: where the two part (a
    failed wheel, friction, the torque limit) both show.

    :param result: the run
    :return: the matplotlib Figure (Agg canvas)
    """
    from matplotlib.lines import Line2D
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    names = result.plant.array.names
    for k in range(result.plant.n):
        line, = ax.plot(result.t, result.u_applied[:, k], label=names[k], linewidth=2.6,
                        alpha=0.45, zorder=2)
        ax.plot(result.t, result.u_cmd[:, k], linestyle='--', linewidth=1.0,
                color=line.get_color(), zorder=3)
    lim = float(np.max(result.plant.tau_max))
    ax.axhline(lim, color='r', linestyle=':', linewidth=0.8, label='tau_max')
    ax.axhline(-lim, color='r', linestyle=':', linewidth=0.8)
    _mark_events(ax, result)
    handles, labels = ax.get_legend_handles_labels()
    handles += [Line2D([], [], color='0.3', linewidth=2.6, alpha=0.45),
                Line2D([], [], color='0.3', linestyle='--', linewidth=1.0)]
    labels += ['applied (solid)', 'commanded (dashed, on top)']
    ax.set_xlabel('time [s]')
    ax.set_ylabel('wheel motor torque [N m]')
    ax.set_title(_title(result, 'wheel torques'))
    ax.grid(True, alpha=0.3)
    ax.legend(handles, labels, loc='best', fontsize='small', ncol=2)
    fig.tight_layout()
    return fig


def plot_wheel_torques(result: SimResult, path: PathLike) -> Path:
    """
    Plot commanded (dashed, on top) and applied (solid) wheel motor torques.

    :param result: the run
    :param path: PNG file
    :return: the path written
    """
    return _save(draw_wheel_torques(result), path)


def plot_margins(result: SimResult, path: PathLike) -> Path:
    """
    Plot the torque and momentum envelope margins (1 - utilization).

    :param result: the run
    :param path: PNG file
    :return: the path written
    """
    fig = _figure((9.0, 6.5))
    ax1 = fig.add_subplot(2, 1, 1)
    ax1.plot(result.t, result.torque_margin, label='torque margin of the command')
    achieved = result.torque_B_achieved
    if result.plant.array.rank == 3:
        env = Envelope(result.plant.array, 'torque')
        ax1.plot(result.t, 1.0 - env.utilization(achieved), linestyle='--',
                 label='torque margin of the achieved torque (all wheels)')
    ax1.axhline(0.0, color='k', linewidth=0.8)
    low = max(-1.0, float(np.min(result.torque_margin)) - 0.05)
    ax1.set_ylim(low, 1.05)
    ax1.set_ylabel('1 - torque utilization')
    ax1.set_title(_title(result, 'envelope margins') + ' (command clipped at -1)')
    ax1.grid(True, alpha=0.3)
    ax1.legend(loc='best', fontsize='small')
    _mark_events(ax1, result)
    ax2 = fig.add_subplot(2, 1, 2, sharex=ax1)
    ax2.plot(result.t, result.momentum_margin, color='tab:green',
             label='momentum margin (enabled wheels)')
    ax2.axhline(0.0, color='k', linewidth=0.8)
    ax2.set_ylim(-0.05, 1.05)
    ax2.set_xlabel('time [s]')
    ax2.set_ylabel('1 - momentum utilization')
    ax2.grid(True, alpha=0.3)
    ax2.legend(loc='best', fontsize='small')
    _mark_events(ax2, result)
    fig.tight_layout()
    return _save(fig, path)


def plot_attitude_error(result: SimResult, path: PathLike) -> Path:
    """
    Plot the attitude error angle on a log scale, with the completion threshold.

    :param result: the run
    :param path: PNG file
    :return: the path written
    """
    fig = _figure()
    ax = fig.add_subplot(1, 1, 1)
    err = np.maximum(result.error_deg, 1e-9)
    ax.semilogy(result.t, err, label='attitude error')
    ax.axhline(SLEW_DONE_DEG, color='r', linestyle='--', linewidth=0.8,
               label=f'{SLEW_DONE_DEG:g} deg')
    done = result.slew_time()
    if done is not None and done > 0:
        ax.axvline(done, color='g', linestyle='--', linewidth=0.8,
                   label=f'slew done at {done:.1f} s')
    _mark_events(ax, result)
    ax.set_xlabel('time [s]')
    ax.set_ylabel('attitude error [deg]')
    ax.set_title(_title(result, 'attitude error'))
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(loc='best', fontsize='small')
    fig.tight_layout()
    return _save(fig, path)


def _hull_label(result: SimResult, idx: np.ndarray, after_failure: bool) -> str:
    names = result.plant.array.names
    wheels = ', '.join(names[k] for k in idx)
    if after_failure:
        return f'envelope after the failure ({wheels}), shifted by the failed wheel momentum'
    return f'envelope at the start ({wheels})'


def draw_momentum_envelope(result: SimResult):
    """
    Draw the wheel momentum trajectory ``W h`` inside the momentum envelope (3-D).

    The envelope is that of the wheels enabled at the start (translucent blue polyhedron);
    after a wheel failure the envelope of the remaining wheels is drawn too (red, fainter),
    centred on the failed wheels' momentum at the end of the run. The legend names both
    hulls and their wheels.

    :param result: the run
    :return: the matplotlib Figure (Agg canvas)
    """
    from matplotlib.patches import Patch
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection
    fig = _figure((7.5, 7.0))
    ax = fig.add_subplot(1, 1, 1, projection='3d')
    arr = result.plant.array
    first = np.nonzero(result.enabled[0])[0]
    last = np.nonzero(result.enabled[-1])[0]
    reach = 0.0
    hulls = []
    for idx, color, alpha, offset in (
            (first, 'tab:blue', 0.10, np.zeros(3)),
            (last, 'tab:red', 0.06,
             arr.W[:, ~result.enabled[-1]] @ result.h[-1, ~result.enabled[-1]])):
        after = color == 'tab:red'
        if after and np.array_equal(first, last):
            continue
        sub = arr.subset(idx, allow_rank_deficient=True)
        if sub.rank < 3:
            continue
        env = Envelope(sub, 'momentum')
        polys = [p + offset for _, p in env.facet_polygons()]
        ax.add_collection3d(Poly3DCollection(polys, facecolor=color, edgecolor=color,
                                             alpha=alpha, linewidths=0.4))
        # a 3-D collection has no legend entry of its own: a patch of its colour stands in
        hulls.append(Patch(facecolor=color, edgecolor=color, alpha=max(alpha * 3, 0.25),
                           label=_hull_label(result, idx, after)))
        reach = max(reach, float(np.max(np.abs(env.vertices))) + float(np.max(np.abs(offset))))
    H = result.momentum_B
    ax.plot(H[:, 0], H[:, 1], H[:, 2], color='k', linewidth=1.5, label='W h')
    ax.scatter(*H[0], color='g', s=20, label='start')
    ax.scatter(*H[-1], color='m', s=20, label='end')
    for t, text in result.events:
        if 'failed' in text:
            k = min(int(np.searchsorted(result.t, t)), len(result.t) - 1)
            ax.scatter(*H[k], color='r', marker='x', s=40, label=f'failure, t = {t:g} s')
    reach = reach or float(np.max(np.abs(H))) or 1.0
    for setter in (ax.set_xlim, ax.set_ylim, ax.set_zlim):
        setter(-reach, reach)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.set_xlabel('H_x [N m s]')
    ax.set_ylabel('H_y [N m s]')
    ax.set_zlabel('H_z [N m s]')
    ax.set_title(_title(result, 'wheel momentum in the envelope'), fontsize='medium')
    handles, labels = ax.get_legend_handles_labels()
    ax.legend(hulls + handles, [h.get_label() for h in hulls] + labels, loc='upper left',
              fontsize='x-small')
    fig.tight_layout()
    return fig


def plot_momentum_envelope(result: SimResult, path: PathLike) -> Path:
    """
    Plot the wheel momentum trajectory in the momentum envelope(s), legend included.

    :param result: the run
    :param path: PNG file
    :return: the path written
    """
    return _save(draw_momentum_envelope(result), path)


def draw_bounds(result: SimResult):
    """
    Draw each wheel's torque bounds over time with its command, one panel per wheel.

    Per panel, in order: the lower bound, the upper bound (thin, the band between them
    shaded) and the commanded motor torque (solid). Where a step reported no bounds the lines
    are empty (NaN).

    :param result: the run
    :return: the matplotlib Figure (Agg canvas)
    """
    n = result.plant.n
    rows = (n + 1) // 2
    fig = _figure((10.0, 2.0 + 1.6 * rows))
    names = result.plant.array.names
    lo, hi, t = result.lower_bounds, result.upper_bounds, result.t
    lim = float(np.max(result.plant.tau_max))
    first = None
    for k in range(n):
        ax = fig.add_subplot(rows, 2, k + 1, sharex=first)
        first = first or ax
        ax.plot(t, lo[:, k], color='tab:red', linewidth=0.9, label='lower bound')
        ax.plot(t, hi[:, k], color='tab:blue', linewidth=0.9, label='upper bound')
        ax.plot(t, result.u_cmd[:, k], color='k', linewidth=1.2, label='commanded')
        ax.fill_between(t, lo[:, k], hi[:, k], color='0.85', zorder=0)
        ax.set_ylim(-1.1 * lim, 1.1 * lim)
        ax.set_ylabel(f'{names[k]} [N m]')
        ax.grid(True, alpha=0.3)
        _mark_events(ax, result)
        if k == 0:
            ax.legend(loc='best', fontsize='x-small', ncol=3)
        if k >= n - 2:
            ax.set_xlabel('time [s]')
    fig.suptitle(_title(result, 'wheel torque bounds (power, speed, momentum) and commands'))
    fig.tight_layout()
    return fig


def plot_bounds(result: SimResult, path: PathLike) -> Path:
    """
    Plot each wheel's torque bounds over time with its command.

    :param result: the run
    :param path: PNG file
    :return: the path written
    """
    return _save(draw_bounds(result), path)


def draw_torque_direction(result: SimResult):
    """
    Draw the angle between commanded and delivered body torque, and the envelope gauges.

    Top: the angle [deg] on a log scale (floored at :data:`DIRECTION_FLOOR_DEG`), delivered =
    ``-W dh/dt`` of the plant over each period, every tick faint and the ticks the summary
    counts (command at least ``DIRECTION_MIN_UTILIZATION`` of the envelope) solid; bottom:
    the command's gauge in the current (bounded) envelope and in the static one (above 1:
    scaled back along itself).

    :param result: the run
    :return: the matplotlib Figure (Agg canvas)
    """
    fig = _figure((9.0, 6.5))
    ax1 = fig.add_subplot(2, 1, 1)
    err = np.maximum(result.torque_direction_error_deg, DIRECTION_FLOOR_DEG)
    ax1.semilogy(result.t, err, color='tab:blue', alpha=0.3, linewidth=0.8,
                 label='every tick (a tiny command is rounding and friction)')
    counted = result.torque_utilization >= DIRECTION_MIN_UTILIZATION
    ax1.semilogy(result.t, np.where(counted, err, np.nan), color='tab:blue',
                 label=f'command >= {DIRECTION_MIN_UTILIZATION:.0%} of the envelope '
                       f'(the summary)')
    ax1.set_ylabel('torque direction error [deg]')
    ax1.set_title(_title(result, 'torque direction error'))
    ax1.grid(True, which='both', alpha=0.3)
    ax1.legend(loc='best', fontsize='small')
    _mark_events(ax1, result)
    ax2 = fig.add_subplot(2, 1, 2, sharex=ax1)
    # a direction the bounds cannot act along has a gauge of ~1e308: drawn at the top
    top = max(1.2, min(3.0, float(np.nanmax(np.r_[result.torque_utilization, 1.0]))))
    ax2.plot(result.t, np.minimum(result.state_envelope_utilization, 2.0 * top),
             label='current envelope (bounds)')
    ax2.plot(result.t, np.minimum(result.torque_utilization, 2.0 * top), linestyle='--',
             label='static envelope')
    ax2.axhline(1.0, color='k', linewidth=0.8)
    ax2.set_ylim(0.0, top)
    ax2.set_xlabel('time [s]')
    ax2.set_ylabel('command utilization')
    ax2.grid(True, alpha=0.3)
    ax2.legend(loc='best', fontsize='small')
    _mark_events(ax2, result)
    fig.tight_layout()
    return fig


def plot_torque_direction(result: SimResult, path: PathLike) -> Path:
    """
    Plot the torque direction error and the envelope utilizations of the command.

    :param result: the run
    :param path: PNG file
    :return: the path written
    """
    return _save(draw_torque_direction(result), path)


def write_plots(result: SimResult, directory: PathLike) -> List[Path]:
    """
    Write every plot of a run into a directory (created if needed).

    :param result: the run
    :param directory: output directory
    :return: the files written, in :data:`PLOT_FILES` order
    """
    require_matplotlib()
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    funcs = (plot_wheel_speeds, plot_wheel_torques, plot_margins, plot_attitude_error,
             plot_momentum_envelope, plot_bounds, plot_torque_direction)
    return [f(result, out / name) for f, name in zip(funcs, PLOT_FILES)]
