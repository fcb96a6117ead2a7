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
Draw an envelope as a shaded 3-D polyhedron, like Figs. 2-5 of Markley et al.

:func:`plot_state_envelope` draws the envelope at the current wheel state (a
:class:`~rw_allocator.allocation.envelope.BoxEnvelope`) inside the static one.

matplotlib is imported only inside :func:`plot_envelope` (Agg canvas, no pyplot and no global
backend state), so importing this module costs nothing; :meth:`Envelope.facet_polygons`
is numpy only.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Tuple, Union

import numpy as np
from rw_allocator.allocation.envelope import BoxEnvelope, Envelope
from rw_allocator.tools.plots import require_matplotlib

#: View of every figure: elevation and azimuth of the eye [deg] (matplotlib's view_init).
ELEV_DEG = 20.0
AZIM_DEG = -60.0
#: RGB of a fully lit facet: the static envelope (blue), the current-state one (orange).
STATIC_RGB = (0.60, 0.72, 0.90)
STATE_RGB = (0.95, 0.62, 0.30)


def _screen_axes(elev_deg: float, azim_deg: float, vertical_axis: str) -> np.ndarray:
    """
    Screen axes of a matplotlib 3-D view in data coordinates (equal aspect).

    Follows ``Axes3D.get_proj``: the eye direction rotates with the vertical axis.

    :return: rows (right, up, out of the screen), shape (3, 3)
    """
    e, a = np.radians(elev_deg), np.radians(azim_deg)
    k = 'xyz'.index(vertical_axis)
    out = np.roll([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], k - 2)
    vertical = np.eye(3)[k]
    right = np.cross(vertical, out)
    right /= np.linalg.norm(right)
    return np.array([right, np.cross(out, right), out])


def _vertical_axis(envelope: Envelope) -> str:
    """Choose the body axis drawn vertically: the one the wheel axes clearly lean to, or z."""
    lean = np.abs(np.sum(envelope.array.axes, axis=0))
    order = np.argsort(lean)
    return 'xyz'[int(order[-1])] if lean[order[-1]] > 1.2 * lean[order[-2]] + 1e-9 else 'z'


def _shades(normals: np.ndarray, vertical_axis: str, base: Sequence[float]) -> np.ndarray:
    """
    Facet colours lit by one light fixed relative to the viewer (upper left, in front).

    Every figure is lit alike, as the paper's are: each facet is shaded by its normal in
    screen axes (right, up, out of the screen), where LightSource's east, north and up are.

    :param normals: outward facet normals (k, 3)
    :param vertical_axis: body axis drawn vertically
    :param base: RGB of a fully lit facet
    :return: RGBA colours (k, 4)
    """
    from matplotlib.colors import LightSource

    screen = _screen_axes(ELEV_DEG, AZIM_DEG, vertical_axis)
    light = LightSource(azdeg=315.0, altdeg=40.0)
    shade = light.shade_normals(normals @ screen.T, fraction=1.0)
    colors = np.clip(0.3 + 0.7 * shade[:, None], 0.0, 1.0) * np.asarray(base, dtype=float)
    return np.column_stack([colors, np.ones(len(normals))])


def _draw(polyhedra: Sequence[Tuple[Sequence[np.ndarray], Dict[str, Any]]], r: float,
          vertical_axis: str, title: str, path: Union[str, Path], dpi: int) -> Path:
    """
    Draw polyhedra (lists of facet polygons, in plot units) on one 3-D axes and save.

    :param polyhedra: [(faces, Poly3DCollection keyword arguments), ...], drawn in order
    :param r: half-width of every axis [plot units]
    :param vertical_axis: body axis drawn vertically
    :param title: figure title
    :param path: output file; the format follows its suffix
    :param dpi: resolution [dots per inch]
    :return: the path written
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = Figure(figsize=(6.4, 6.4))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(projection='3d')
    for faces, style in polyhedra:
        ax.add_collection3d(Poly3DCollection(list(faces), **style))
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_zlim(-r, r)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    ax.view_init(elev=ELEV_DEG, azim=AZIM_DEG, vertical_axis=vertical_axis)
    label = ' [wheel limits]'
    ax.set_xlabel('x' + label)
    ax.set_ylabel('y' + label)
    ax.set_zlabel('z' + label)
    ax.set_title(title)
    fig.tight_layout()
    out = Path(path)
    fig.savefig(out, dpi=dpi)
    return out


def plot_envelope(envelope: Envelope, path: Union[str, Path], title: Optional[str] = None,
                  unit: Optional[float] = None, vertical_axis: Optional[str] = None,
                  dpi: int = 120) -> Path:
    """
    Draw the envelope as a shaded polyhedron and save it as an image (PNG by default).

    :param envelope: the envelope
    :param path: output file; the format follows its suffix
    :param title: figure title (default: wheel count and envelope kind)
    :param unit: length unit of the axes, e.g. one wheel's limit [N m s] or [N m] (default:
        the largest wheel limit, so a symmetric array reads as in the paper's figures)
    :param vertical_axis: body axis drawn vertically, ``'x'``, ``'y'`` or ``'z'`` (default:
        the axis the wheels lean to, the symmetry axis of the paper's arrays)
    :param dpi: resolution [dots per inch]
    :return: the path written
    :raises ImportError: when matplotlib is not installed
    """
    require_matplotlib()
    unit = float(np.max(envelope.limits)) if unit is None else float(unit)
    vertical_axis = vertical_axis or _vertical_axis(envelope)
    polys = envelope.facet_polygons()
    colors = _shades(np.array([m for m, _ in polys]), vertical_axis, STATIC_RGB)
    faces = [pts / unit for _, pts in polys]
    r = float(np.max(np.linalg.norm(envelope.vertices, axis=1))) / unit   # the hull fits
    if title is None:
        title = f'{envelope.array.n}-wheel {envelope.kind} envelope'
    style = {'facecolors': colors, 'edgecolors': (0.1, 0.1, 0.2), 'linewidths': 0.6}
    return _draw([(faces, style)], r, vertical_axis, title, path, dpi)


def plot_state_envelope(static: Envelope, state: BoxEnvelope, path: Union[str, Path],
                        title: Optional[str] = None, unit: Optional[float] = None,
                        vertical_axis: Optional[str] = None, dpi: int = 120) -> Path:
    """
    Draw the envelope at the current wheel state inside the static one and save the image.

    The current envelope (e.g. the body torque of ``torque_bounds``: a shifted zonotope) is
    shaded; the static envelope of the same wheels is drawn around it as a translucent shell
    with its edges, so what the speed, power and momentum limits take away shows as the gap.

    :param static: the static envelope of the wheels
    :param state: the current envelope of the same wheels
    :param path: output file; the format follows its suffix
    :param title: figure title (default: wheel count, "current vs static torque envelope")
    :param unit: length unit of the axes (default: the largest wheel limit)
    :param vertical_axis: body axis drawn vertically (default as :func:`plot_envelope`)
    :param dpi: resolution [dots per inch]
    :return: the path written
    :raises ImportError: when matplotlib is not installed
    """
    require_matplotlib()
    unit = float(np.max(static.limits)) if unit is None else float(unit)
    vertical_axis = vertical_axis or _vertical_axis(static)
    outer = [pts / unit for _, pts in static.facet_polygons()]
    polys = [(m, pts) for m, pts in state.facet_polygons() if len(pts) >= 3]
    colors = _shades(np.array([m for m, _ in polys]), vertical_axis, STATE_RGB)
    inner = [pts / unit for _, pts in polys]
    r = float(np.max(np.linalg.norm(static.vertices, axis=1))) / unit
    if title is None:
        title = f'{static.array.n}-wheel current vs static {static.kind} envelope'
    shell = {'facecolors': (*STATIC_RGB, 0.08), 'edgecolors': (0.3, 0.3, 0.45, 0.5),
             'linewidths': 0.4}
    solid = {'facecolors': colors, 'edgecolors': (0.2, 0.1, 0.05), 'linewidths': 0.6}
    return _draw([(inner, solid), (outer, shell)], r, vertical_axis, title, path, dpi)
