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

"""The rw-allocator command, in-process and as ``python -m rw_allocator``."""

import itertools
import json
import math
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
from rw_allocator.allocation.envelope import Envelope
from rw_allocator.config.params_file import load_config
from rw_allocator.tools.cli.main import main
from scipy.optimize import linprog
from scipy.spatial import ConvexHull

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config'
SIX = str(CONFIG / 'six_wheel.yaml')
INVALID = str(ROOT / 'test' / 'data' / 'invalid_example.yaml')

ETA = math.asin(1.0 / math.sqrt(3.0))
S, C = math.sin(ETA), math.cos(ETA)


def six_wheel_w() -> np.ndarray:
    """Paper Eq. 34: the six-wheel distribution matrix W (3 x 6) at 35.26 deg."""
    r = math.sqrt(3.0) / 2.0 * C
    return np.array([[S] * 6,
                     [0.0, r, r, 0.0, -r, -r],
                     [C, C / 2, -C / 2, -C, -C / 2, C / 2]])


def run(capsys, *argv):
    """Run main in-process: (exit status, stdout, stderr)."""
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def run_json(capsys, *argv) -> dict:
    """Run main with --json and parse the document."""
    rc, out, err = run(capsys, *argv, '--json')
    assert rc == 0, err
    assert err == ''
    return json.loads(out)


def hull_capacity(W: np.ndarray, limits: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Brute-force L-inf capacity: hull of all 2^n saturated corners (independent truth)."""
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=W.shape[1])))
    hull = ConvexHull((signs * limits) @ W.T)
    normal, offset = hull.equations[:, :3], -hull.equations[:, 3]
    return 1.0 / np.max((dirs @ normal.T) / offset, axis=1)


def minimax_lp(W: np.ndarray, limits: np.ndarray, target: np.ndarray) -> float:
    """Smallest max_k |h_k| / L_k with W h = target (scipy HiGHS LP, independent truth)."""
    n = W.shape[1]
    cost = np.r_[np.zeros(n), 1.0]
    eye = np.eye(n)
    a_ub = np.block([[eye, -limits[:, None]], [-eye, -limits[:, None]]])
    res = linprog(cost, A_ub=a_ub, b_ub=np.zeros(2 * n), A_eq=np.c_[W, np.zeros(3)],
                  b_eq=target, bounds=[(None, None)] * n + [(0, None)], method='highs')
    assert res.status == 0, res.message
    return float(res.x[-1])


# ---------------------------------------------------------------------- envelope
def test_envelope_text_six_wheel(capsys):
    rc, out, err = run(capsys, 'envelope', SIX)
    assert rc == 0 and err == ''
    assert 'vertices: 32, structure {3: 12, 4: 18, 6: 2}' in out
    assert 'facets: 15 pairs of parallel facets' in out
    for name in ('rw1', 'rw2', 'rw3', 'rw4', 'rw5', 'rw6'):
        assert name in out
    # paper Sec. IV.C at 35.26 deg: d12 = 6/sqrt(5), d13 = 8/3 (minimum), d14 = 2 sqrt(2)
    assert f'{6 / math.sqrt(5):.4f}' in out and f'{2 * math.sqrt(2):.4f}' in out
    assert 'min capacity (L-inf): 2.6667 limits = 10.667 N m s' in out
    # the pseudo-inverse reaches 2 wheel limits: 75 % of 8/3
    assert 'min capacity (L2, pseudo-inverse): 2.0000 limits = 8 N m s' in out
    assert 'worst L2 / L-inf over all directions: 0.7500' in out
    assert out.count('<- minimum') == 1


# (file, vertices, structure, worst L2/L-inf ratio over all directions)
ENVELOPES = [
    # cube: L2 and L-inf coincide for three wheels
    ('three_orthogonal.yaml', 8, {'3': 8}, 1.0),
    # four-wheel pyramid: the L2 law gives 2/3 of the capacity in its worst direction
    ('four_pyramid.yaml', 14, {'3': 8, '4': 6}, 2.0 / 3.0),
    # the six-wheel array: 3/4
    ('six_wheel.yaml', 32, {'3': 12, '4': 18, '6': 2}, 0.75),
    # JWST geometry
    ('jwst_six_wheel.yaml', 32, {'3': 12, '4': 18, '6': 2}, None),
    # six minus one
    ('five_wheel.yaml', 22, {'3': 10, '4': 10, '5': 2}, None),
]


@pytest.mark.parametrize('name, n_vertices, structure, worst_ratio', ENVELOPES)
def test_envelope_json(capsys, name, n_vertices, structure, worst_ratio):
    rep = run_json(capsys, 'envelope', CONFIG / name)
    assert rep['vertex_count'] == n_vertices == len(rep['vertices'])
    assert rep['structure'] == structure
    assert rep['kind'] == 'momentum' and rep['unit'] == 'N m s' and rep['unit_limit'] == 4.0
    n = len(rep['wheels'])
    assert rep['facet_count'] == len(rep['facets']) == n * (n - 1) // 2
    W = np.array([w['axis'] for w in rep['wheels']]).T
    limits = np.array([w['max_momentum'] for w in rep['wheels']])
    # minimum capacity and its direction against the brute-force hull
    dirs = np.random.default_rng(1).normal(size=(4000, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    truth = hull_capacity(W, limits, np.vstack([dirs, rep['worst_direction']]))
    assert rep['min_capacity'] == pytest.approx(truth[-1], rel=1e-9)
    assert rep['min_capacity'] <= truth.min() * (1 + 1e-9)
    assert rep['min_capacity_limits'] == pytest.approx(rep['min_capacity'] / 4.0)
    facet_d = [f['distance'] for f in rep['facets']]
    assert min(facet_d) == pytest.approx(rep['min_capacity'])
    # the L2 figures against the pseudo-inverse and the hull
    pinv = np.linalg.pinv(W)
    l2_cap = 1.0 / np.max(np.abs(dirs @ pinv.T) / limits, axis=1)
    l2 = rep['l2']
    assert l2['min_capacity'] == pytest.approx(np.min(limits / np.linalg.norm(pinv, axis=1)))
    assert l2['min_capacity'] <= l2_cap.min() * (1 + 1e-9)
    sampled = np.min(l2_cap / truth[:-1])
    assert l2['worst_ratio'] <= sampled * (1 + 1e-9)            # exact: no sample is worse
    assert l2['worst_ratio'] == pytest.approx(sampled, abs=0.02)
    assert l2['worst_ratio'] <= l2['worst_ratio_sampled'] * (1 + 1e-9)
    assert l2['worst_ratio'] <= min(l2['min_ratio'], l2['ratio_at_linf_worst'],
                                    l2['ratio_at_l2_worst']) * (1 + 1e-9)
    if worst_ratio is not None:
        assert l2['worst_ratio'] == pytest.approx(worst_ratio, rel=1e-9)


def test_envelope_facet_table_six_wheel(capsys):
    rep = run_json(capsys, 'envelope', SIX)
    by_pair = {tuple(f['wheel_numbers']): f for f in rep['facets']}
    # paper Eqs. 36, 38, 40 and 41: every normal point lies on its facet at 35.26 deg
    assert by_pair[(1, 2)]['distance_limits'] == pytest.approx(6 / math.sqrt(5))
    assert by_pair[(1, 3)]['distance_limits'] == pytest.approx(8 / 3)
    assert by_pair[(1, 4)]['distance_limits'] == pytest.approx(2 * math.sqrt(2))
    assert all(f['normal_on_facet'] for f in rep['facets'])
    assert sum(f['minimum'] for f in rep['facets']) == 1
    for f in rep['facets']:
        assert np.linalg.norm(f['normal']) == pytest.approx(1.0)
        assert f['distance'] == pytest.approx(4.0 * f['distance_limits'])


def test_envelope_torque_kind(capsys):
    rep = run_json(capsys, 'envelope', SIX, '--kind', 'torque')
    assert rep['unit'] == 'N m' and rep['limit_parameter'] == 'max_torque'
    assert rep['min_capacity'] == pytest.approx(8.0 / 3.0 * 0.2)
    assert rep['min_capacity_limits'] == pytest.approx(8.0 / 3.0)


def test_envelope_plot_writes_png(capsys, tmp_path):
    png = tmp_path / 'six.png'
    rc, out, err = run(capsys, 'envelope', SIX, '--plot', png)
    assert rc == 0, err
    assert f'plot written to {png}' in out
    data = png.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 10000


@pytest.mark.parametrize('argv', [
    ['envelope', SIX, '--plot', 'six.png'],                 # the envelope figure
    ['simulate', 'slew30_z', '--plot', 'plots'],            # the run's figures
])
def test_a_plot_without_matplotlib_is_refused_on_one_line(capsys, monkeypatch, tmp_path, argv):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, 'matplotlib', None)   # as if not installed
    rc, out, err = run(capsys, *argv)
    assert rc == 2
    assert err.count('\n') == 1 and "pip install 'rw_allocator[plot]'" in err, err
    assert not (tmp_path / argv[-1]).exists()


def test_facet_polygons_close_the_envelope():
    from rw_allocator.config.params_file import load_config
    env = Envelope(load_config(SIX).active_array())
    polys = env.facet_polygons()
    assert len(polys) == 2 * len(env.normals)
    area = 0.0
    for normal, pts in polys:
        # a counter-clockwise parallelogram about its outward normal
        assert pts.shape == (4, 3)
        rolled = np.roll(pts, -1, axis=0)
        vec_area = 0.5 * np.sum(np.cross(pts, rolled), axis=0)
        assert vec_area @ normal > 0
        area += np.linalg.norm(vec_area) * (pts[0] @ normal) / 3.0
    assert area == pytest.approx(ConvexHull(env.vertices).volume, rel=1e-9)   # a closed hull


# ---------------------------------------------------------------------- envelope --speeds
#: A six-wheel file with Basilisk-style limits: P_max 15 W, Omega_max 380 rad/s, Js 0.01
#: kg m^2 (h_max / Js = 400 rad/s), 10 Hz (default --dt 0.1 s).
LIMITED = ('/**:\n  ros__parameters:\n    max_torque: [0.2]\n    max_momentum: [4.0]\n'
           '    wheel_inertia: [0.01]\n    power_limit: [15.0]\n    max_speed: [380.0]\n'
           '    control_rate_hz: 10.0\n')
#: wheel 1 near Omega_max, wheels 2, 4, 6 power-limited, 3 and 5 at rest (a null-space pattern)
NEAR = '360,-240,0,120,0,-240'


@pytest.fixture
def limited(tmp_path) -> str:
    """Write the power- and speed-limited six-wheel parameter file."""
    path = tmp_path / 'limited.yaml'
    path.write_text(LIMITED, encoding='utf-8')
    return str(path)


def box_capacity_lp(W: np.ndarray, lo: np.ndarray, hi: np.ndarray, d: np.ndarray) -> float:
    """Largest s with body torque s d = -W u, lo <= u <= hi (scipy HiGHS LP, independent)."""
    n = W.shape[1]
    res = linprog(np.r_[np.zeros(n), -1.0], A_eq=np.c_[W, d], b_eq=np.zeros(3),
                  bounds=list(zip(lo, hi)) + [(0.0, None)], method='highs')
    assert res.status == 0, res.message
    return float(res.x[-1])


def box_hull(W: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> ConvexHull:
    """Hull of the body torques -W u at all 2^n corners of the box (independent truth)."""
    corners = np.array(list(itertools.product(*zip(lo, hi))))
    return ConvexHull(-corners @ W.T)


def power_outward(a: float, dt: float, p: float = 15.0, j: float = 0.01) -> float:
    """Largest u speeding a wheel at |Omega| = a up with u (a + u dt / j) <= p: the root."""
    return (math.sqrt(a * a + 4.0 * p * dt / j) - a) * j / (2.0 * dt)


def state_bounds(rep: dict) -> tuple:
    wheels = rep['state']['wheels']
    return (np.array([w['lo'] for w in wheels]), np.array([w['hi'] for w in wheels]),
            [w['lo_by'] for w in wheels], [w['hi_by'] for w in wheels])


def test_envelope_speeds_bounds_are_basilisks_limits(capsys, limited):
    rep = run_json(capsys, 'envelope', limited, '--speeds', NEAR)
    assert rep['kind'] == 'torque'                  # --speeds implies the torque envelope
    st = rep['state']
    assert st['dt'] == pytest.approx(0.1) and st['speeds'] == [360, -240, 0, 120, 0, -240]
    lo, hi, lo_by, hi_by = state_bounds(rep)
    # slowing a wheel down: P_max / |Omega| where it is below u_max; speeding it up: the power
    # at the speed reached by the end of dt; the wheels at rest keep u_max on both sides
    # (sqrt(P J / dt) = 1.2 N m and the speed headroom J (380 - 0) / dt = 38 N m are above it)
    inward = np.array([15 / 360, 15 / 240, 0.2, 15 / 120, 0.2, 15 / 240])
    outward = np.array([power_outward(360, 0.1), power_outward(240, 0.1), 0.2,
                        power_outward(120, 0.1), 0.2, power_outward(240, 0.1)])
    speeds = np.array([360, -240, 0, 120, 0, -240])
    np.testing.assert_allclose(hi, np.where(speeds >= 0, outward, inward), rtol=1e-12)
    np.testing.assert_allclose(lo, -np.where(speeds <= 0, outward, inward), rtol=1e-12)
    assert hi_by == lo_by == ['power_limit', 'power_limit', 'max_torque', 'power_limit',
                              'max_torque', 'power_limit']
    assert st['static_bounds'] is False


@pytest.mark.parametrize('dt, hi_1, by', [
    # J (Omega_max - |Omega|) / dt = 0.01 * 0.1 / 0.1: the speed headroom binds
    ('0.1', 0.01, 'max_speed'),
    # ten times the rate: the headroom is 0.1 N m, the power limit binds (at the speed the
    # torque reaches by the end of dt)
    ('0.01', power_outward(379.9, 0.01), 'power_limit'),
])
def test_envelope_speeds_dt_is_the_headroom_horizon(capsys, limited, dt, hi_1, by):
    rep = run_json(capsys, 'envelope', limited, '--speeds', '379.9,-240,0,120,0,-240',
                   '--dt', dt)
    lo, hi, lo_by, hi_by = state_bounds(rep)
    assert hi[0] == pytest.approx(hi_1, rel=1e-9) and hi_by[0] == by
    # the inward side (slowing the wheel down) has no speed headroom to respect
    assert lo[0] == pytest.approx(-15 / 379.9, rel=1e-12) and lo_by[0] == 'power_limit'


def test_envelope_speeds_capacities_match_lp_and_hull(capsys, limited):
    rep = run_json(capsys, 'envelope', limited, '--speeds', NEAR)
    st = rep['state']
    lo, hi, _, _ = state_bounds(rep)
    W = six_wheel_w()
    for a in st['axes']:
        d = np.array(a['direction'])
        assert a['capacity'] == pytest.approx(box_capacity_lp(W, lo, hi, d), rel=1e-9)
        assert a['static_capacity'] == pytest.approx(hull_capacity(
            W, np.full(6, 0.2), d[None])[0], rel=1e-9)
        assert a['ratio'] == pytest.approx(a['capacity'] / a['static_capacity'], rel=1e-12)
        assert 0.0 < a['ratio'] < 1.0
    # the worst direction: the distance from 0 to the hull of the 64 box corners
    hull = box_hull(W, lo, hi)
    assert st['min_capacity'] == pytest.approx(float(np.min(-hull.equations[:, 3])), rel=1e-9)
    assert st['min_capacity'] == pytest.approx(box_capacity_lp(
        W, lo, hi, np.array(st['worst_direction'])), rel=1e-9)
    assert st['static_min_capacity'] == pytest.approx(8.0 / 3.0 * 0.2, rel=1e-12)
    # every wheel that bounds the worst direction sits at the bound it is named for
    assert {w['bound'] for w in st['worst_limiting']} <= {'power_limit', 'max_torque'}
    assert st['worst_limiting']


def test_envelope_speeds_one_sided_wheel_at_max_speed(capsys, limited):
    # wheel 1 at Omega_max: no torque may speed it up (hi = 0), it can still slow down
    rep = run_json(capsys, 'envelope', limited, '--speeds', '380,-240,0,120,0,-240')
    lo, hi, lo_by, hi_by = state_bounds(rep)
    assert hi[0] == 0.0 and hi_by[0] == 'max_speed'          # J (380 - 380) / dt
    assert lo[0] == pytest.approx(-15 / 380, rel=1e-12) and lo_by[0] == 'power_limit'
    axes = {a['axis']: a for a in rep['state']['axes']}
    W = six_wheel_w()
    for key in ('+x', '-x'):
        d = np.array(axes[key]['direction'])
        assert axes[key]['capacity'] == pytest.approx(box_capacity_lp(W, lo, hi, d), rel=1e-9)
    # every wheel has +x in its spin axis: -x body torque needs u > 0, which wheel 1 refuses
    assert axes['-x']['capacity'] < axes['+x']['capacity']
    assert {'wheel': 'rw1', 'bound': 'max_speed'} in axes['-x']['limiting']
    hull = box_hull(W, lo, hi)
    assert rep['state']['min_capacity'] == pytest.approx(
        float(np.min(-hull.equations[:, 3])), rel=1e-9)


def test_envelope_speeds_at_rest_is_the_static_envelope(capsys, limited):
    rep = run_json(capsys, 'envelope', limited, '--speeds', '0,0,0,0,0,0')
    st = rep['state']
    assert st['static_bounds'] is True
    for a in st['axes']:
        assert a['ratio'] == pytest.approx(1.0, rel=1e-12)
        assert {w['bound'] for w in a['limiting']} == {'max_torque'}
    assert st['min_capacity'] == pytest.approx(st['static_min_capacity'], rel=1e-12)


def test_envelope_speeds_disabled_wheel(capsys, tmp_path):
    path = tmp_path / 'five.yaml'
    path.write_text(LIMITED + '    enabled: [true, true, true, true, true, false]\n',
                    encoding='utf-8')
    rep = run_json(capsys, 'envelope', path, '--speeds', NEAR)
    wheels = rep['state']['wheels']
    assert wheels[5] == {'name': 'rw6', 'speed': -240.0, 'enabled': False}
    lo = np.array([w['lo'] for w in wheels[:5]])
    hi = np.array([w['hi'] for w in wheels[:5]])
    W5 = six_wheel_w()[:, :5]
    for a in rep['state']['axes']:
        assert a['capacity'] == pytest.approx(box_capacity_lp(
            W5, lo, hi, np.array(a['direction'])), rel=1e-9)
        assert all(w['wheel'] != 'rw6' for w in a['limiting'])


R2 = math.sqrt(0.5)


@pytest.mark.parametrize('axes', [
    # three orthogonal wheels: the envelope is the box itself
    [1, 0, 0, 0, 1, 0, 0, 0, 1],
    # a four-wheel pyramid (general position)
    [S, C, 0, S, 0, C, S, -C, 0, S, 0, -C],
    # defective: wheel 4 lies in the plane of wheels 1 and 2 (a zonogon facet)
    [1, 0, 0, 0, 1, 0, 0, 0, 1, R2, R2, 0],
    # defective: wheels 1 and 5 parallel
    [1, 0, 0, 0, 1, 0, 0, 0, 1, S, S, S, 1, 0, 0],
])
def test_envelope_speeds_other_arrays_match_lp_and_hull(capsys, tmp_path, axes):
    n = len(axes) // 3
    path = tmp_path / 'array.yaml'
    path.write_text(f'/**:\n  ros__parameters:\n    wheel_axes: {[float(a) for a in axes]}\n'
                    '    max_torque: [0.2]\n    max_momentum: [4.0]\n    wheel_inertia: [0.01]\n'
                    '    power_limit: [15.0]\n    max_speed: [380.0]\n    control_rate_hz: 10.0\n',
                    encoding='utf-8')
    rng = np.random.default_rng(20261 + n)
    speeds = rng.uniform(-380.0, 380.0, n)
    speeds[0] = 380.0                                  # one wheel one-sided at Omega_max
    rep = run_json(capsys, 'envelope', path, '--speeds', ','.join(f'{x:.6f}' for x in speeds))
    lo, hi, _, _ = state_bounds(rep)
    assert hi[0] == 0.0
    W = np.array(axes, dtype=float).reshape(n, 3)
    W = (W / np.linalg.norm(W, axis=1, keepdims=True)).T
    for a in rep['state']['axes']:
        assert a['capacity'] == pytest.approx(box_capacity_lp(
            W, lo, hi, np.array(a['direction'])), rel=1e-9, abs=1e-15)
    hull = box_hull(W, lo, hi)
    assert rep['state']['min_capacity'] == pytest.approx(
        float(np.min(-hull.equations[:, 3])), rel=1e-9)


def test_envelope_speeds_text_and_plot(capsys, limited, tmp_path):
    png = tmp_path / 'state.png'
    rc, out, err = run(capsys, 'envelope', limited, '--speeds', NEAR, '--plot', png)
    assert rc == 0 and err == '', err
    assert 'current state (--speeds), speed and momentum headroom over dt = 0.1 s' in out
    rows = [line.split() for line in out.splitlines() if line.startswith('  rw1 ')]
    assert rows[-1][:3] == ['rw1', '360', '-0.041667'] and rows[-1][3] == 'power_limit'
    assert 'min capacity at this state: ' in out and f'plot written to {png}' in out
    data = png.read_bytes()
    assert data[:8] == b'\x89PNG\r\n\x1a\n' and len(data) > 10000


def test_envelope_without_speeds_is_unchanged(capsys):
    rep = run_json(capsys, 'envelope', SIX)
    assert rep['kind'] == 'momentum' and 'state' not in rep


@pytest.mark.parametrize('args, message', [
    # one speed per configured wheel
    (['--speeds', '1,2,3'], '--speeds must have 6 values, one per configured wheel (rw1, rw2'),
    # a list item that is not a number
    (['--speeds', '1,2,x,4,5,6'], 'argument --speeds: not a comma-separated list of numbers'),
    # NaN is refused
    (['--speeds', '1,2,nan,4,5,6'], 'argument --speeds: speeds must be finite'),
    # the state envelope is a torque envelope
    (['--speeds', NEAR, '--kind', 'momentum'], 'it does not apply to --kind momentum'),
    # --dt alone means nothing
    (['--dt', '0.1'], '--dt is the headroom horizon of the --speeds bounds: give --speeds'),
    # a horizon must be > 0
    (['--speeds', NEAR, '--dt', '0'], "argument --dt: must be a finite number > 0, got '0'"),
])
def test_envelope_speeds_errors_are_one_line_exit_2(capsys, limited, args, message):
    rc, out, err = run(capsys, 'envelope', limited, *args)
    assert rc == 2 and out == ''
    assert err.count('\n') == 1 and err.startswith('rw-allocator: error: '), err
    assert message in err, err


@pytest.mark.parametrize('axes', [
    # the paper's six-wheel array
    six_wheel_w().T,
    # defective: wheel 4 in the plane of wheels 1 and 2, wheel 6 parallel to wheel 1
    np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [R2, R2, 0], [S, S, S], [1, 0, 0]]),
])
def test_box_envelope_is_the_hull_of_the_box_corners(axes):
    from rw_allocator.allocation.envelope import BoxEnvelope
    from rw_allocator.geometry.wheel_array import WheelArray
    env = Envelope(WheelArray(axes, h_max=4.0, tau_max=0.2), 'torque')
    lo = -np.array([0.04, 0.0, 0.2, 0.125, 0.2, 0.0625])    # wheel 2: one-sided
    hi = np.array([0.04, 0.07, 0.2, 0.125, 0.0, 0.0625])    # wheel 5: one-sided
    box = BoxEnvelope(env, lo, hi)
    W = env.array.W
    hull = box_hull(W, -hi, -lo)                 # body torque of [-hi, -lo] is W u of [lo, hi]
    np.testing.assert_allclose(np.sort(np.unique(np.round(box.vertices, 12), axis=0), axis=0),
                               np.sort(hull.points[hull.vertices], axis=0), atol=1e-12)
    assert box.min_capacity == pytest.approx(float(np.min(-hull.equations[:, 3])), rel=1e-9)
    # the facet polygons close the hull: their area-weighted volume is the hull's
    volume = 0.0
    for normal, pts in box.facet_polygons():
        if len(pts) < 3:
            continue
        vec_area = 0.5 * np.sum(np.cross(pts, np.roll(pts, -1, axis=0)), axis=0)
        assert vec_area @ normal >= -1e-15
        volume += np.linalg.norm(vec_area) * (pts[0] @ normal) / 3.0
    assert volume == pytest.approx(hull.volume, rel=1e-9)
    with pytest.raises(ValueError, match=r'invalid box: lo must be finite and <= 0'):
        BoxEnvelope(env, -lo, hi)
    with pytest.raises(ValueError, match=r'hi must have 6 values, got 5'):
        BoxEnvelope(env, lo, hi[:5])


# ---------------------------------------------------------------------- allocate
@pytest.mark.parametrize('vector', [
    (1.0, 2.0, 3.0),          # a general direction, well inside
    (0.0, 0.0, -10.0),        # along an axis, near the envelope
    (5.0, -3.0, 0.5),         # another octant
])
def test_allocate_linf_is_exact_and_minimax(capsys, vector):
    rep = run_json(capsys, 'allocate', SIX, *vector)
    W = six_wheel_w()
    h = np.array(rep['values'])
    np.testing.assert_allclose(W @ h, vector, atol=1e-9)               # W h = H
    np.testing.assert_allclose(rep['achieved'], vector, atol=1e-9)
    np.testing.assert_allclose(rep['unallocated'], 0.0, atol=1e-9)
    peak = minimax_lp(W, np.full(6, 4.0), np.array(vector))
    assert np.max(np.abs(h)) / 4.0 == pytest.approx(peak, rel=1e-7)
    assert rep['utilization'] == pytest.approx(peak, rel=1e-7)
    assert rep['margin'] == pytest.approx(1.0 - rep['utilization'])
    assert rep['law'] == 'linf' and rep['within_envelope']
    assert [w['name'] for w in rep['wheels']] == [f'rw{k}' for k in range(1, 7)]
    for w in rep['wheels']:
        assert w['fraction'] == pytest.approx(w['value'] / 4.0)
    pair = rep['facet']['wheel_numbers']
    assert len(pair) == 2 and set(pair) <= set(range(1, 7))
    # the wheels off the active facet are saturated at the minimax level (paper Eq. 14)
    others = [k for k in range(6) if k + 1 not in pair]
    np.testing.assert_allclose(np.abs(h[others]) / 4.0, peak, rtol=1e-7)


def test_allocate_text(capsys):
    rc, out, err = run(capsys, 'allocate', SIX, '1', '2', '3')
    assert rc == 0 and err == ''
    assert 'total wheel momentum W h = [1 2 3] N m s (W-space, body frame)' in out
    for name in ('rw1', 'rw2', 'rw3', 'rw4', 'rw5', 'rw6'):
        assert f'  {name} ' in out
    assert 'utilization 0.3180, margin +0.6820' in out
    assert 'active facet pair: ' in out
    assert 'unallocated  [+0.000000 +0.000000 +0.000000] N m s' in out


def test_allocate_torque_l2_and_blend(capsys):
    W = six_wheel_w()
    u_cmd = np.array([0.1, -0.05, 0.2])
    l2 = run_json(capsys, 'allocate', SIX, *u_cmd, '--kind', 'torque', '--law', 'l2')
    np.testing.assert_allclose(l2['values'], np.linalg.pinv(W) @ u_cmd, atol=1e-12)
    assert l2['unit'] == 'N m' and l2['facet'] is None
    linf = run_json(capsys, 'allocate', SIX, *u_cmd, '--kind', 'torque')
    blend = run_json(capsys, 'allocate', SIX, *u_cmd, '--kind', 'torque', '--law', 'blend',
                     '--k', '0.25')
    np.testing.assert_allclose(
        blend['values'], 0.75 * np.array(linf['values']) + 0.25 * np.array(l2['values']),
        atol=1e-12)                                                     # paper Eq. 46
    for rep in (l2, linf, blend):
        np.testing.assert_allclose(W @ np.array(rep['values']), u_cmd, atol=1e-12)
        for w in rep['wheels']:
            assert w['fraction'] == pytest.approx(w['value'] / 0.2)
    assert blend['k'] == 0.25 and linf['k'] is None


def test_allocate_saturate_scales_along_the_command(capsys):
    H = np.array([10.0, -20.0, 5.0])                                    # outside the envelope
    rep = run_json(capsys, 'allocate', SIX, *H, '--saturate')
    W = six_wheel_w()
    peak = minimax_lp(W, np.full(6, 4.0), H)
    assert peak > 1.0 and not rep['within_envelope']
    assert rep['scale'] == pytest.approx(1.0 / peak, rel=1e-7)
    np.testing.assert_allclose(rep['achieved'], rep['scale'] * H, atol=1e-9)
    np.testing.assert_allclose(np.array(rep['achieved']) + rep['unallocated'], H, atol=1e-9)
    np.testing.assert_allclose(W @ np.array(rep['values']), rep['achieved'], atol=1e-9)
    assert max(abs(w['fraction']) for w in rep['wheels']) == pytest.approx(1.0)
    assert any(w['saturated'] for w in rep['wheels'])
    # without --saturate the over-limit distribution is passed through, still exact
    raw = run_json(capsys, 'allocate', SIX, *H)
    np.testing.assert_allclose(W @ np.array(raw['values']), H, atol=1e-9)
    assert raw['peak_fraction'] == pytest.approx(peak, rel=1e-7)


def test_allocate_with_a_disabled_wheel(capsys, tmp_path):
    cfg = tmp_path / 'failed.yaml'
    cfg.write_text(Path(SIX).read_text(encoding='utf-8').replace(
        '    allocation_law:', '    enabled: [true, true, true, true, true, false]\n'
        '    allocation_law:'), encoding='utf-8')
    H = np.array([1.0, 2.0, 3.0])
    rep = run_json(capsys, 'allocate', cfg, *H)
    assert rep['wheels'][5]['enabled'] is False and rep['values'][5] == 0.0
    W = six_wheel_w()
    np.testing.assert_allclose(W @ np.array(rep['values']), H, atol=1e-9)
    assert np.max(np.abs(rep['values'])) / 4.0 == pytest.approx(
        minimax_lp(W[:, :5], np.full(5, 4.0), H), rel=1e-7)
    rc, out, err = run(capsys, 'allocate', cfg, *H)
    assert rc == 0 and 'disabled' in out
    env = run_json(capsys, 'envelope', cfg)
    assert env['vertex_count'] == 22 and env['enabled_wheels'] == ['rw1', 'rw2', 'rw3', 'rw4',
                                                                   'rw5']


def test_rank_deficient_enabled_wheels(capsys, tmp_path):
    cfg = tmp_path / 'two_left.yaml'
    cfg.write_text('allocator_node:\n  ros__parameters:\n'
                   '    enabled: [true, false, false, true, false, false]\n', encoding='utf-8')
    rep = run_json(capsys, 'allocate', cfg, 1.0, 2.0, 3.0)
    assert rep['rank'] == 2 and len(rep['lost_axes']) == 1
    # rw1 and rw4 span the xz plane: the y component is left unallocated
    np.testing.assert_allclose(rep['achieved'], [1.0, 0.0, 3.0], atol=1e-9)
    np.testing.assert_allclose(rep['unallocated'], [0.0, 2.0, 0.0], atol=1e-9)
    rc, out, err = run(capsys, 'allocate', cfg, 1.0, 2.0, 3.0)
    assert rc == 0 and 'warning: the enabled wheels span rank 2' in out
    rc, out, err = run(capsys, 'envelope', cfg)
    assert rc == 2 and out == ''
    assert err.startswith('rw-allocator: error: ') and 'rank 2' in err
    assert err.count('\n') == 1


def test_no_enabled_wheel(capsys, tmp_path):
    cfg = tmp_path / 'none_left.yaml'
    cfg.write_text('allocator_node:\n  ros__parameters:\n    enabled: [false, false, false, '
                   'false, false, false]\n', encoding='utf-8')
    for argv in (['envelope', cfg], ['allocate', cfg, 1, 0, 0]):
        rc, out, err = run(capsys, *argv)
        assert rc == 2 and out == '' and err.count('\n') == 1
        assert err.startswith('rw-allocator: error: ') and 'no wheel is enabled' in err


# ---------------------------------------------------------------------- errors
@pytest.mark.parametrize('argv, message', [
    # no subcommand
    ([], 'the following arguments are required: COMMAND'),
    # unknown subcommand
    (['plan', SIX], "invalid choice: 'plan'"),
    # missing file
    (['envelope', 'no_such_file.yaml'], 'parameter file not found: no_such_file.yaml'),
    # the deliberately invalid configuration: every reason on the one line
    (['envelope', INVALID],
     'invalid configuration: max_torque elements must be in [1e-100, 1e+100]'),
    (['allocate', INVALID, '1', '2', '3'], 'wheel_axes must have 3*n values (n >= 3), got 8'),
    # a vector component that is not a number
    (['allocate', SIX, '1', 'two', '3'], "argument Y: not a number: 'two'"),
    # NaN and Inf are refused
    (['allocate', SIX, '1', '2', 'nan'], "argument Z: must be finite, got 'nan'"),
    (['allocate', SIX, 'inf', '2', '3'], "argument X: must be finite, got 'inf'"),
    # too few components
    (['allocate', SIX, '1', '2'], 'the following arguments are required: Z'),
    # bad --kind
    (['envelope', SIX, '--kind', 'power'], "argument --kind: invalid choice: 'power'"),
    # --k outside [0, 1]
    (['allocate', SIX, '1', '2', '3', '--law', 'blend', '--k', '2'],
     "argument --k: must be in [0, 1], got '2'"),
    # --k without the blend law
    (['allocate', SIX, '1', '2', '3', '--k', '0.5'], '--k applies to --law blend only'),
    # an unknown option
    (['envelope', SIX, '--colour'], 'unrecognized arguments: --colour'),
    # a plot file that cannot be written
    (['envelope', SIX, '--plot', '/nonexistent_dir/x.png'], 'cannot write --plot'),
    # play: a lockstep without its reply topic, checked before the bag is opened
    (['play', 'no_such_bag', '--lockstep', 'torque_command'],
     "--lockstep takes IN_TOPIC:REPLY_TOPIC, got 'torque_command'"),
    # play: a history depth of 0
    (['play', 'no_such_bag', '--qos-depth', '0'], '--qos-depth must be >= 1, got 0'),
    # play: a bag that does not exist
    (['play', 'no_such_bag'], 'bag not found: no_such_bag'),
    # record: an unknown storage plugin
    (['record', 'out', '--topics', '/x', '--storage', 'zip'],
     "argument --storage: invalid choice: 'zip'"),
    # record: nothing to record
    (['record', 'out'], 'nothing to record: give --topics, --node, --all or --regex'),
    # record: a regular expression that does not compile
    (['record', 'out', '--regex', '(sc1'], "--regex '(sc1' is not a regular expression"),
    # play: --remap without :=
    (['play', 'no_such_bag', '--remap', '/a:/b'], "--remap takes FROM:=TO, got '/a:/b'"),
    # play: one topic remapped to two names
    (['play', 'no_such_bag', '--remap', 'a:=b', '--remap', '/a:=c'],
     '--remap: /a remapped twice (b, c)'),
    # allocate: a body torque is a torque, not a momentum
    (['allocate', SIX, '--body-torque', '--kind', 'momentum', '1', '2', '3'],
     '--body-torque is a torque command, not --kind momentum'),
    # replay: --ignore-bag-config without the configuration to use instead
    (['replay', 'in', 'out', '--ignore-bag-config'], '--ignore-bag-config needs --params-file'),
    # param: a value without its name, checked before DDS
    (['param', 'set', '/sc1/allocator_node', 'blend_k'], 'expected NAME VALUE pairs'),
    # lifecycle: an unknown transition
    (['lifecycle', '/sc1/allocator_node', 'launch'], "argument ACTION: invalid choice: 'launch'"),
    # replay: --k outside [0, 1], the same check as allocate's
    (['replay', 'in', 'out', '--k', '-0.5'], "argument --k: must be in [0, 1], got '-0.5'"),
])
def test_errors_are_one_line_exit_2(capsys, argv, message):
    rc, out, err = run(capsys, *argv)
    assert rc == 2
    assert out == ''
    assert err.count('\n') == 1 and err.startswith('rw-allocator: error: '), err
    assert message in err, err
    assert 'Traceback' not in err


@pytest.mark.parametrize('body, message', [
    # YAML syntax error, with the line
    ('allocator_node:\n  ros__parameters:\n    blend_k: 0.1\n   margin_warn: 0.2\n',
     'YAML syntax error at line 4'),
    # an unknown parameter lists the known ones
    ('allocator_node:\n  ros__parameters:\n    max_rpm: 1.0\n',
     "unknown parameter(s) ['max_rpm'] (known"),
    # sections for two other nodes only: which one the tool cannot tell (--node)
    ('/sc1/other_node:\n  ros__parameters:\n    blend_k: 0.1\n/sc2/other_node:\n'
     '  ros__parameters:\n    blend_k: 0.1\n',
     "no \"ros__parameters\" section for node '/allocator_node'"),
    # a key rcl refuses, with rcl's reason
    ('/sc1/allocator_node/:\n  ros__parameters:\n    blend_k: 0.1\n',
     "section '/sc1/allocator_node/': node name must not be empty (rcl refuses"),
])
def test_bad_files_are_one_line_exit_2(capsys, tmp_path, body, message):
    p = tmp_path / 'bad.yaml'
    p.write_text(body, encoding='utf-8')
    rc, out, err = run(capsys, 'allocate', p, '1', '0', '0')
    assert rc == 2 and out == '' and err.count('\n') == 1
    assert message in err and 'Traceback' not in err


def test_help_exits_0(capsys):
    rc, out, err = run(capsys, 'allocate', '--help')
    assert rc == 0 and 'W-space' in out and 'total wheel momentum' in out


def test_replay_and_record_help_say_how_bags_are_checked(capsys):
    """--allow-partial is documented; so is record's read-back of what it wrote."""
    rc, out, err = run(capsys, 'replay', '--help')
    text = ' '.join(out.split())
    assert rc == 0 and '--allow-partial' in text
    assert 'metadata.yaml counts per topic, mcap CRCs and statistics' in text
    assert 'read N of M per topic' in text
    rc, out, err = run(capsys, 'record', '--help')
    text = ' '.join(out.split())
    assert rc == 0 and 'read back whole (per-topic counts as written, mcap CRCs valid' in text


# ---------------------------------------------------------------------- python -m
def _python_m(*argv):
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(filter(None, [str(ROOT), env.get('PYTHONPATH')]))
    return subprocess.run([sys.executable, '-m', 'rw_allocator', *map(str, argv)], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=120)


def test_python_m_envelope_json():
    proc = _python_m('envelope', 'config/six_wheel.yaml', '--json')
    assert proc.returncode == 0, proc.stderr
    rep = json.loads(proc.stdout)
    assert rep['vertex_count'] == 32 and rep['structure'] == {'3': 12, '4': 18, '6': 2}
    assert rep['min_capacity_limits'] == pytest.approx(8.0 / 3.0)
    # matplotlib is loaded only for --plot
    proc = subprocess.run(
        [sys.executable, '-c', 'import sys; from rw_allocator.tools.cli.main import main; '
         'main(["envelope", "config/six_wheel.yaml"]); '
         'sys.exit(int("matplotlib" in sys.modules))'],
        cwd=ROOT, env={**os.environ, 'PYTHONPATH': str(ROOT)}, capture_output=True,
        text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


# (argv, what the run must not load)
LAZY = [
    # the envelope report: numpy only (no DDS, no bag library, no plotting)
    (['envelope', 'config/six_wheel.yaml'], ('rclpy', 'rosbags', 'matplotlib')),
    # one allocation: the same
    (['allocate', 'config/six_wheel.yaml', '1', '2', '3'], ('rclpy', 'rosbags', 'matplotlib')),
    # the help of the DDS subcommands: the parser only
    (['play', '--help'], ('rclpy', 'rosbags')),
    (['record', '--help'], ('rclpy', 'rosbags')),
    (['replay', '--help'], ('rclpy', 'rosbags')),
    (['param', 'get', '--help'], ('rclpy', 'rosbags')),
    (['lifecycle', '--help'], ('rclpy', 'rosbags')),
    # allocate --body-torque: numpy only, like allocate
    (['allocate', 'config/six_wheel.yaml', '--body-torque', '1', '2', '3'],
     ('rclpy', 'rosbags', 'matplotlib')),
]


@pytest.mark.parametrize('argv, unloaded', LAZY)
def test_subcommands_load_only_what_they_need(argv, unloaded):
    """Only play and record import rclpy (from rw_allocator.ros), and only when they run."""
    code = ('import sys\n'
            'from rw_allocator.tools.cli.main import main\n'
            f'rc = main({argv!r})\n'
            'print(rc, sorted({m.split(".")[0] for m in sys.modules} & '
            f'{set(unloaded)!r}))\n')
    proc = subprocess.run([sys.executable, '-c', code], cwd=ROOT,
                          env={**os.environ, 'PYTHONPATH': str(ROOT)}, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().splitlines()[-1] == '0 []'


def test_allocate_body_torque_is_the_torque_command_convention(capsys):
    """--body-torque X Y Z allocates W u = -(X Y Z): the node's torque_command, no sign flip."""
    torque_B = [0.05, -0.02, 0.03]
    body = run_json(capsys, 'allocate', SIX, '--body-torque', *torque_B)
    w_space = run_json(capsys, 'allocate', SIX, '--kind', 'torque', *(-x for x in torque_B))
    assert body['kind'] == 'torque' and body['body_torque_input']
    assert body['values'] == w_space['values']
    assert body['body_torque'] == torque_B
    W = load_config(SIX).array().W
    assert np.allclose(W @ np.array(body['values']), -np.array(torque_B),
                       rtol=1e-12, atol=1e-15)
    assert np.allclose(body['achieved_body_torque'], torque_B, rtol=1e-12, atol=1e-15)
    assert np.allclose(body['unallocated_body_torque'], 0.0, rtol=0, atol=1e-15)
    rc, out, err = run(capsys, 'allocate', SIX, '--body-torque', '--', *torque_B)
    assert rc == 0 and out.startswith('torque on the body = [0.05 -0.02 0.03] N m '
                                      '(torque_command convention, W u = -torque)\n')


def test_param_and_lifecycle_are_subcommands(capsys):
    """The two service tools are listed, with their exit statuses in the help."""
    rc, out, err = run(capsys, '--help')
    assert rc == 0 and 'param' in out and 'lifecycle' in out
    rc, out, err = run(capsys, 'lifecycle', '--help')
    text = ' '.join(out.split())
    assert rc == 0 and 'Exit status: 0 done, 1 refused by the node' in text
    for action in ('get', 'list', 'configure', 'activate', 'deactivate', 'cleanup', 'shutdown'):
        assert action in text


def test_shared_argument_types_are_one_copy():
    """Every subcommand's [0, 1], > 0 and >= 0 arguments use the types of cli.common."""
    from rw_allocator.tools.cli import common
    from rw_allocator.tools.cli.main import build_parser
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == 'command')
    used = {(name, a.dest): a.type for name, p in sub.choices.items() for a in p._actions
            if a.type is not None}
    assert used[('allocate', 'k')] is common.unit_interval
    assert used[('replay', 'k')] is common.unit_interval
    assert used[('play', 'rate')] is common.positive
    assert used[('play', 'delay')] is common.non_negative
    assert used[('record', 'duration')] is common.positive
    assert used[('lifecycle', 'timeout')] is common.positive
    assert used[('allocate', 'x')] is common.finite


def test_python_m_error_has_no_traceback():
    proc = _python_m('allocate', 'test/data/invalid_example.yaml', '1', '2', '3')
    assert proc.returncode == 2 and proc.stdout == ''
    assert proc.stderr.startswith('rw-allocator: error: test/data/invalid_example.yaml: '
                                  'invalid configuration: ')
    assert proc.stderr.count('\n') == 1 and 'Traceback' not in proc.stderr


def _keyed(tmp_path, key: str, name: str = 'sc1.yaml') -> Path:
    """Write config/four_pyramid.yaml's parameters under another section key."""
    body = (CONFIG / 'four_pyramid.yaml').read_text(encoding='utf-8').splitlines()
    lines = [line for line in body if line.strip() and not line.startswith('#')]
    assert lines[0] == '/**:', lines[0]
    path = tmp_path / name
    path.write_text('\n'.join([f'{key}:'] + lines[1:]) + '\n', encoding='utf-8')
    return path


def test_a_file_keyed_by_a_namespaced_node_is_read_by_the_offline_tools(capsys, tmp_path):
    # allocate, envelope and simulate read the section of the node the file names: reading
    # '/allocator_node' only would refuse a file keyed /sc1/allocator_node
    four = load_config(CONFIG / 'four_pyramid.yaml')
    sc1 = _keyed(tmp_path, '/sc1/allocator_node')
    rep = run_json(capsys, 'allocate', sc1, '0.1', '0.2', '0.3')
    assert [w['name'] for w in rep['wheels']] == list(four.wheel_names)
    assert run_json(capsys, 'envelope', sc1)['wheels'] == run_json(
        capsys, 'envelope', CONFIG / 'four_pyramid.yaml')['wheels']
    rc, out, err = run(capsys, 'simulate', 'slew30_z', '--config', sc1, '--json')
    assert rc == 0, err
    # simulate --node picks one node of a file of two; another name is refused in one line
    two = tmp_path / 'two.yaml'
    two.write_text(sc1.read_text(encoding='utf-8') + _keyed(
        tmp_path, '/sc2/allocator_node', 'sc2.yaml').read_text(encoding='utf-8'),
        encoding='utf-8')
    rc, out, err = run(capsys, 'simulate', 'slew30_z', '--config', two, '--json')
    assert rc == 2 and "no \"ros__parameters\" section for node '/allocator_node'" in err
    rc, out, err = run(capsys, 'simulate', 'slew30_z', '--config', two, '--node',
                       '/sc2/allocator_node', '--json')
    assert rc == 0, err
    rc, out, err = run(capsys, 'simulate', 'slew30_z', '--config', sc1, '--node', '/sc3/x')
    assert rc == 2 and err.count('\n') == 1 and "section for node '/sc3/x'" in err


def test_allocate_and_envelope_take_node_for_a_file_of_two_nodes(capsys, tmp_path):
    # a file with sections for /sc1 and /sc2: --node says whose; without it, refused
    sc1 = _keyed(tmp_path, '/sc1/allocator_node')
    six = (CONFIG / 'six_wheel.yaml').read_text(encoding='utf-8').splitlines()
    body = [line for line in six if line.strip() and not line.startswith('#')]
    two = tmp_path / 'two.yaml'
    two.write_text(sc1.read_text(encoding='utf-8') + '\n'.join(
        ['/sc2/allocator_node:'] + body[1:]) + '\n', encoding='utf-8')
    rc, out, err = run(capsys, 'allocate', two, '0.1', '0.2', '0.3')
    assert rc == 2 and err.count('\n') == 1
    n1 = len(run_json(capsys, 'allocate', two, '0.1', '0.2', '0.3', '--node',
                      '/sc1/allocator_node')['wheels'])
    n2 = len(run_json(capsys, 'envelope', two, '--node', '/sc2/allocator_node')['wheels'])
    assert (n1, n2) == (4, 6)
