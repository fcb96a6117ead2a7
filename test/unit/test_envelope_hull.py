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
The envelope against a brute-force hull of all 2^n projected hypercube vertices (paper Sec. II).

``scipy.spatial.ConvexHull`` (qhull) triangulates the facets; its simplices are merged into
planes, and a true vertex is a corner that lies on three or more planes whose normals span
3-D (points inside a facet or on an edge are not vertices even if qhull lists them). Arrays:
seeded random ones with unequal limits (n <= 10, so at most 1024 points), the paper's arrays,
defective arrays (coplanar axes, parallel and antiparallel pairs) and a near-coplanar one.
"""

import itertools
import math

from array_cases import in_plane, limited, random_array
import numpy as np
import pytest
from rw_allocator import WheelArray
from rw_allocator.allocation.envelope import Envelope
from scipy.spatial import ConvexHull

ETA_OPT = math.degrees(math.asin(1.0 / math.sqrt(3.0)))

#: Points, planes and offsets agree to this fraction of the envelope's size.
TOL = 1e-9

#: Momentum limits of the random arrays [N m s].
H_RANGE = (0.4, 2.5)


class Hull:
    """Brute-force envelope: the convex hull of the 2^n saturated corners."""

    def __init__(self, generators):
        """Build the hull of sum_k s_k g_k over every sign vector s."""
        n = generators.shape[0]
        self.signs = np.array(list(itertools.product((-1, 1), repeat=n)), dtype=np.int8)
        self.corners = self.signs.astype(float) @ generators
        self.scale = float(np.sum(np.linalg.norm(generators, axis=1)))
        hull = ConvexHull(self.corners)
        planes = []
        for eq in hull.equations:
            if not any(np.allclose(eq, p, rtol=0, atol=TOL * max(1.0, self.scale))
                       for p in planes):
                planes.append(eq)
        planes = np.array(planes)
        self.normals = planes[:, :3]                 # outward unit normals
        self.offsets = -planes[:, 3]                 # distance from the origin, > 0
        on = np.abs(self.corners @ self.normals.T - self.offsets) < TOL * self.scale
        is_vertex = np.array([row.sum() >= 3 and np.linalg.matrix_rank(
            self.normals[row], tol=1e-10) == 3 for row in on])
        pts = self.corners[is_vertex]
        # a vertex is one point: a single sign vector reaches it
        keep = np.unique(np.round(pts / (TOL * self.scale * 10)), axis=0, return_index=True)[1]
        assert len(keep) == len(pts), 'two sign vectors reach the same vertex'
        self.vertices = pts
        self.vertex_signs = self.signs[is_vertex]
        self.vertex_planes = on[is_vertex].sum(axis=1)
        self.qhull_vertices = hull.vertices

    def capacity(self, u):
        """Ray from the origin along unit u to the hull: min over planes facing u."""
        dots = self.normals @ u
        face = dots > 1e-12
        return float(np.min(self.offsets[face] / dots[face]))


def build(case):
    """Build a case of CASES."""
    kind, arg = case
    x, y, z = np.eye(3)
    if kind == 'random':
        return random_array(arg, 1000 + arg, H_RANGE)
    if kind == 'paper':
        if arg == 5:
            return WheelArray.symmetric(6, ETA_OPT).without(5)
        if arg == 'jwst':
            return WheelArray.symmetric(6, 30.0, axis='z')
        return WheelArray.symmetric(arg, ETA_OPT)
    if arg == 'coplanar':
        return limited(np.vstack([in_plane(z, np.array([0.1, 0.9, 1.7, 2.6])),
                                  [[0.2, 0.3, 0.9], [-0.4, 0.1, 0.8]]]), 1)
    if arg == 'parallel':
        pyr = WheelArray.symmetric(4, 35.0).axes
        return limited(np.vstack([pyr, pyr[:1], -pyr[2:3]]), 2)
    if arg == 'mixed':
        return limited(np.array([x, y, (x + y) / np.sqrt(2), z, z, (x - z) / np.sqrt(2),
                                 [0.4, 0.5, 0.6]]), 3)
    if arg == 'box':
        return limited(np.array([x, x, y, -y, z, z]), 4)
    if arg == 'near_coplanar':
        return WheelArray([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 1.0, 1e-5], [0.3, -0.5, 0.8]])
    if arg == 'near_parallel':
        return WheelArray([x, [1.0, 1e-5, 2e-5], y, z, [0.5, 0.5, 0.7]])
    raise KeyError(case)


CASES = [
    ('random', 3),                # three wheels: a parallelepiped
    ('random', 4),                # four
    ('random', 5),                # five
    ('random', 6),                # six
    ('random', 7),                # seven
    ('random', 8),                # eight
    ('random', 9),                # nine
    ('random', 10),               # ten: 1024 corners
    ('paper', 3),                 # Sec. IV.A, 35.26 deg
    ('paper', 4),                 # Sec. IV.B
    ('paper', 6),                 # Sec. IV.C
    ('paper', 5),                 # Sec. IV.D, wheel 6 failed
    ('paper', 'jwst'),            # six wheels, 30 deg, symmetry axis z
    ('defective', 'coplanar'),    # four axes in the xy plane: a zonogon facet (octagon)
    ('defective', 'parallel'),    # pyramid plus a parallel and an antiparallel wheel
    ('defective', 'mixed'),       # two coplanar sets sharing x, a redundant z pair
    ('defective', 'box'),         # three redundant pairs: a box
    ('defective', 'near_coplanar'),  # a wheel 7e-6 rad off the plane of two others (resolved)
    ('defective', 'near_parallel'),  # a redundant pair 2e-5 rad apart (resolved)
]

IDS = [f'{k}-{a}' for k, a in CASES]


@pytest.fixture(scope='module', params=list(zip(CASES, itertools.cycle(['momentum', 'torque']))),
                ids=IDS)
def pair(request):
    """(envelope, brute-force hull) of one case, kind alternating between the two."""
    case, kind = request.param
    array = build(case)
    env = Envelope(array, kind)
    return env, Hull(array.axes * array.limits(kind)[:, None])


def match(points, reference, scale):
    """Index into ``reference`` of each point, asserting a one-to-one match within TOL."""
    dist = np.linalg.norm(points[:, None, :] - reference[None, :, :], axis=2)
    idx = np.argmin(dist, axis=1)
    assert np.all(dist[np.arange(len(points)), idx] <= TOL * scale)
    assert len(set(idx.tolist())) == len(points)
    return idx


def test_vertices_and_signs(pair):
    env, hull = pair
    assert len(env.vertices) == len(hull.vertices)
    idx = match(env.vertices, hull.vertices, hull.scale)
    assert np.array_equal(env.vertex_signs, hull.vertex_signs[idx])
    # a vertex is the image of its sign vector (Eq. 2)
    np.testing.assert_allclose(env.vertex_signs @ env.generators, env.vertices,
                               atol=1e-12 * hull.scale)
    # qhull's own vertex list agrees with the plane-based one
    assert set(map(tuple, hull.corners[hull.qhull_vertices].round(9))) >= set(
        map(tuple, hull.vertices.round(9)))


def test_facet_planes(pair):
    env, hull = pair
    # one envelope normal stands for a pair of opposite planes at the same distance
    assert 2 * len(env.normals) == len(hull.normals)
    np.testing.assert_allclose(np.linalg.norm(env.normals, axis=1), 1.0, atol=1e-14)
    for sign in (1.0, -1.0):
        idx = match(sign * env.normals, hull.normals, 1.0)
        np.testing.assert_allclose(env.distances, hull.offsets[idx], rtol=TOL)
    np.testing.assert_allclose(env.w, env.normals / env.distances[:, None], rtol=1e-14)


def test_min_capacity(pair):
    env, hull = pair
    assert env.min_capacity == pytest.approx(np.min(hull.offsets), rel=TOL)
    # the worst direction is the normal of a nearest hull plane
    k = np.argmax(np.abs(hull.normals @ env.worst_direction))
    assert abs(hull.normals[k] @ env.worst_direction) == pytest.approx(1.0, abs=1e-12)
    assert hull.offsets[k] == pytest.approx(np.min(hull.offsets), rel=TOL)
    assert env.capacity(env.worst_direction) == pytest.approx(env.min_capacity, rel=TOL)


def test_structure(pair):
    env, hull = pair
    uniq, num = np.unique(hull.vertex_planes, return_counts=True)
    assert env.structure() == {int(k): int(m) for k, m in zip(uniq, num)}
    idx = match(env.vertices, hull.vertices, hull.scale)
    assert np.array_equal(env.vertex_facets, hull.vertex_planes[idx])


def test_capacity_and_utilization(pair):
    env, hull = pair
    dirs = np.random.default_rng(5).normal(size=(64, 3))
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    expect = np.array([hull.capacity(u) for u in dirs])
    np.testing.assert_allclose(env.capacity(dirs), expect, rtol=TOL)
    # the utilization of a vector is its hull gauge: max over planes of n.H / offset
    vecs = dirs * np.random.default_rng(6).uniform(0.1, 3.0, (64, 1)) * hull.scale / 3
    gauge = np.max(vecs @ hull.normals.T / hull.offsets, axis=1)
    np.testing.assert_allclose(env.utilization(vecs), gauge, rtol=TOL)
    # every corner, and so the whole hull, is inside: the vertices exactly on the boundary
    assert np.all(env.utilization(hull.corners) <= 1 + TOL)
    np.testing.assert_allclose(env.utilization(hull.vertices), 1.0, rtol=TOL)
    # L2 never reaches farther than the envelope
    assert np.all(env.l2_capacity(dirs) <= expect * (1 + TOL))
    assert env.l2_min_capacity <= env.min_capacity * (1 + TOL)


@pytest.mark.parametrize('n', [
    4,   # the paper's smallest redundant case
    6,   # six
    9,   # nine
])
def test_vertex_count_of_non_defective_arrays(n):
    # Sec. II: each of the n(n-1)/2 pairs gives two parallelogram facets (8 vertex sightings)
    array = random_array(n, 77 + n, H_RANGE)
    env = Envelope(array)
    assert not array.is_defective()
    assert len(env.normals) == n * (n - 1) // 2
    assert int(np.sum(env.vertex_facets)) == 4 * n * (n - 1)
    # inversion symmetry
    match(-env.vertices, env.vertices, 1.0)


@pytest.mark.parametrize('scale', [1e-9, 1e-30, 1e30])
def test_facet_polygons_scale_with_the_limits(scale):
    # no absolute floor: a tolerance of 1e-7 x max(1, size) would put every vertex of a small
    # envelope on every facet (22-gons at limits 1e-9 instead of parallelograms)
    base = Envelope(WheelArray.symmetric(5, 30.0))
    small = Envelope(WheelArray.symmetric(5, 30.0, h_max=scale, tau_max=scale))
    polys_1 = base.facet_polygons()
    polys_s = small.facet_polygons()
    assert [p.shape for _, p in polys_s] == [p.shape for _, p in polys_1]
    assert all(p.shape == (4, 3) for _, p in polys_s)
    size = float(np.max(np.abs(base.vertices)))
    for (n_1, p_1), (n_s, p_s) in zip(polys_1, polys_s):
        np.testing.assert_allclose(n_s, n_1, rtol=1e-12, atol=1e-12)
        # the same polygon, same orientation, from any starting vertex
        gaps = [np.abs(np.roll(p_s / scale, k, axis=0) - p_1).max() for k in range(4)]
        assert min(gaps) <= 1e-12 * size


# ---------------------------------------------------------------------- triangles
def hull_facet_area(hull, normal):
    """Area of the brute-force hull's facet with this outward normal (its qhull simplices)."""
    qh = ConvexHull(hull.corners)
    on = np.all(np.isclose(qh.equations[:, :3], normal, rtol=0, atol=1e-9), axis=1)
    tri = hull.corners[qh.simplices[on]]
    return float(np.sum(np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]),
                                       axis=1)) / 2)


def areas_and_normals(tri):
    """Area and right-hand unit normal of each triangle (m, 3, 3)."""
    c = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(c, axis=1)
    return area / 2, c / area[:, None]


def test_triangles_tile_the_brute_force_hull(pair):
    env, hull = pair
    tri = env.triangles()
    assert tri.ndim == 3 and tri.shape[1:] == (3, 3)
    # every corner is one of the envelope's vertices, exactly (the same floats), and of the
    # brute-force hull's to TOL; every vertex is used
    flat = tri.reshape(-1, 3)
    exact = {tuple(v) for v in env.vertices}
    assert {tuple(v) for v in flat} == exact
    match(np.unique(flat, axis=0), hull.vertices, hull.scale)
    # counter-clockwise seen from outside: the right-hand normal is a hull plane's outward
    # normal and the triangle lies on that plane
    area, normal = areas_and_normals(tri)
    assert np.all(area > 0)
    k = np.argmax(normal @ hull.normals.T, axis=1)
    np.testing.assert_allclose(normal, hull.normals[k], atol=1e-9)
    np.testing.assert_allclose(np.einsum('mck,mk->mc', tri, hull.normals[k]),
                               np.repeat(hull.offsets[k][:, None], 3, axis=1),
                               rtol=0, atol=TOL * hull.scale)
    # they cover the surface once: qhull's area, and the volume by the divergence theorem
    qh = ConvexHull(hull.corners)
    assert float(np.sum(area)) == pytest.approx(qh.area, rel=1e-9)
    volume = np.sum(np.einsum('mk,mk->m', tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))) / 6
    assert volume == pytest.approx(qh.volume, rel=1e-9)


def test_facet_triangles_are_the_facet_a_direction_meets(pair):
    env, hull = pair
    axes = env.array.axes
    rng = np.random.default_rng(23)
    for u in rng.normal(size=(32, 3)):
        u /= np.linalg.norm(u)
        # the hull plane the ray along u meets, by brute force
        dots = hull.normals @ u
        face = np.flatnonzero(dots > 1e-12)
        p = face[np.argmin(hull.offsets[face] / dots[face])]
        n_p = hull.normals[p]
        point = u * hull.capacity(u)
        # the pair of wheels whose axes span that plane best
        pairs = [(i, j) for i, j in itertools.permutations(range(len(axes)), 2)
                 if np.linalg.norm(np.cross(axes[i], axes[j])) > 1e-12]
        i, j = max(pairs, key=lambda ij: abs(n_p @ np.cross(axes[ij[0]], axes[ij[1]]))
                   / np.linalg.norm(np.cross(axes[ij[0]], axes[ij[1]])))
        tri = env.facet_triangles(i, j, u)
        area, normal = areas_and_normals(tri)
        np.testing.assert_allclose(normal, np.repeat(n_p[None], len(tri), axis=0), atol=1e-9)
        assert float(np.sum(area)) == pytest.approx(hull_facet_area(hull, n_p), rel=1e-9)
        assert any(inside(point, t, TOL * hull.scale) for t in tri)
        assert {tuple(v) for v in tri.reshape(-1, 3)} <= {tuple(v) for v in env.vertices}


def inside(point, tri, tol):
    """Tell whether a point on a triangle's plane lies within it (barycentric, to tol)."""
    a, b, c = tri
    m = np.column_stack([b - a, c - a])
    lam, *_ = np.linalg.lstsq(m, point - a, rcond=None)
    w = np.array([1 - lam.sum(), *lam])
    return bool(np.all(w >= -1e-9) and np.linalg.norm(m @ lam - (point - a)) <= tol)


def test_the_active_facet_of_a_step_holds_the_scaled_command():
    # the facet the step reports (pair i, j) on the command's side holds torque_B / utilization
    from rw_allocator.control.step import AllocationStep, StepInputs
    array = WheelArray.symmetric(6, ETA_OPT, tau_max=0.2)
    env = Envelope(array, 'torque')
    step = AllocationStep(array, [0.02] * 6)
    rng = np.random.default_rng(29)
    for torque_B in rng.normal(size=(20, 3)) * 0.5:
        _, _, report = step.step(StepInputs(torque_B=torque_B))
        i, j = report.active_facet
        assert i >= 0
        point = torque_B / report.torque_utilization
        tri = env.facet_triangles(i, j, torque_B)
        assert any(inside(point, t, 1e-9) for t in tri), (torque_B, (i, j))


def test_a_parallel_pair_spans_no_facet():
    env = Envelope(build(('defective', 'box')), 'torque')
    with pytest.raises(ValueError, match='parallel'):
        env.facet_of_pair(0, 1)
