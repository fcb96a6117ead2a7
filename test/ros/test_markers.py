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
``~/envelope_markers`` decoded from a real node: the vertices are the envelope's.

The reference is the brute-force hull of the projected hypercube (qhull over all 2^n saturated
corners, as test/unit/test_envelope_hull.py), not the code under test.
"""

import itertools
from pathlib import Path

import numpy as np
import pytest
from rclpy.qos import QoSDurabilityPolicy, QoSProfile
from rclpy.time import Time
from ros_harness import file_params
from rw_allocator.allocation.envelope import Envelope
from rw_allocator.config.params_file import load_config
from rw_allocator.ros.markers import triangle_points
from scipy.spatial import ConvexHull
from visualization_msgs.msg import Marker, MarkerArray

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
SIX = file_params(ROOT / 'config' / 'six_wheel.yaml')


def markers_of(rig, predicate=lambda arr: True):
    """Subscribe late (transient local) and return the first array that satisfies predicate."""
    got = []
    sub = rig.client.node.create_subscription(
        MarkerArray, 'allocator_node/envelope_markers', got.append,
        QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL))
    found = rig.client.spin_until(lambda: next((a for a in got if predicate(a)), None), 10.0)
    rig.client.node.destroy_subscription(sub)
    assert found is not None, 'no matching ~/envelope_markers'
    return {m.ns: m for m in found.markers}


def same_triangles(a, b, scale):
    """Tell whether two triangle sets are the same, in any order, to 1e-12 of the size."""
    key = np.round(np.sort(a.reshape(len(a), -1), axis=0) / (1e-12 * scale))
    ref = np.round(np.sort(b.reshape(len(b), -1), axis=0) / (1e-12 * scale))
    return a.shape == b.shape and np.array_equal(key, ref)


def test_markers_are_the_envelopes_of_the_configured_array(launch_fresh):
    rig = launch_fresh(SIX)
    cfg = load_config(rig.params_file)
    m = markers_of(rig)
    assert set(m) == {'torque_envelope', 'momentum_envelope', 'active_facet',
                      'commanded_torque', 'achieved_torque'}
    for ns, kind in (('torque_envelope', 'torque'), ('momentum_envelope', 'momentum')):
        marker = m[ns]
        assert marker.type == Marker.TRIANGLE_LIST and marker.action == Marker.ADD
        assert marker.header.frame_id == 'body'
        tri = triangle_points(marker)
        env = Envelope(cfg.array(), kind)
        assert same_triangles(tri, env.triangles(), env.min_capacity)
        # independent: every corner is a vertex of the brute-force hull, the surface is
        # the hull's, and each triangle faces outward
        gen = cfg.array().axes * cfg.array().limits(kind)[:, None]
        signs = np.array(list(itertools.product((-1.0, 1.0), repeat=len(gen))))
        qh = ConvexHull(signs @ gen)                  # six wheels, no defect: no extra points
        ref = qh.points[qh.vertices]
        scale = float(np.abs(ref).max())
        corners = np.unique(tri.reshape(-1, 3), axis=0)
        dist = np.linalg.norm(corners[:, None] - ref[None], axis=2).min(axis=1)
        assert np.all(dist <= 1e-9 * scale) and len(corners) == len(ref)
        c = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        assert np.sum(np.linalg.norm(c, axis=1)) / 2 == pytest.approx(qh.area, rel=1e-9)
        assert np.all(np.einsum('mk,mk->m', c, tri.mean(axis=1)) > 0)


def test_active_facet_and_arrows_follow_the_last_command(launch_fresh):
    rig = launch_fresh(SIX)
    cfg = load_config(rig.params_file)
    torque_B = np.array([0.3, -0.2, 0.4])
    rig.client.command(torque_B)
    m = markers_of(rig, lambda arr: any(
        x.ns == 'commanded_torque' and x.action == Marker.ADD
        and abs(x.points[1].x - torque_B[0]) < 1e-12 for x in arr.markers))
    tip = m['commanded_torque'].points[1]
    np.testing.assert_allclose([tip.x, tip.y, tip.z], torque_B, rtol=0, atol=1e-12)
    facet = triangle_points(m['active_facet'])
    assert m['active_facet'].action == Marker.ADD and facet.shape == (2, 3, 3)
    # the facet's plane holds torque_B / utilization: the point the command reaches
    env = Envelope(cfg.array(), 'torque')
    point = torque_B / env.utilization(torque_B)
    normal = np.cross(facet[0, 1] - facet[0, 0], facet[0, 2] - facet[0, 0])
    normal /= np.linalg.norm(normal)
    assert normal @ (point - facet[0, 0]) == pytest.approx(0.0, abs=1e-12)
    assert normal @ torque_B > 0
    vertices = {tuple(v) for v in env.vertices}
    assert {tuple(v) for v in facet.reshape(-1, 3)} <= vertices


def _subscribe_markers(client):
    """Subscribe (transient local); return the list of (receive time, stamp) [ns] it fills."""
    got = []
    client.node.create_subscription(
        MarkerArray, 'allocator_node/envelope_markers',
        lambda arr: got.append((client.node.get_clock().now().nanoseconds,
                                Time.from_msg(arr.markers[0].header.stamp).nanoseconds)),
        QoSProfile(depth=100, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL))
    return got


def test_markers_go_out_at_the_diagnostics_rate_only_while_subscribed(launch_fresh):
    # the whole array costs milliseconds to serialize: not at every tick, and not unsubscribed
    rig = launch_fresh({**SIX, 'diagnostics_rate_hz': 1.0})
    client = rig.client
    client.command([0.1, 0.0, 0.0])
    client.spin_until(lambda: False, timeout=2.5)     # nobody subscribes to the markers
    got = _subscribe_markers(client)
    assert client.spin_until(lambda: got, 10.0)
    received, stamp = got[0]
    # the kept message is the activation's (2.5 s old), not a tick's (at most 1 s old)
    assert (received - stamp) * 1e-9 > 1.5, (received - stamp) * 1e-9
    # subscribed: one per diagnostics period
    assert client.spin_until(lambda: len(got) >= 3, 5.0)


def test_markers_go_out_at_most_at_10_hz(launch_fresh):
    rig = launch_fresh({**SIX, 'diagnostics_rate_hz': 50.0})
    client = rig.client
    got = _subscribe_markers(client)
    assert client.spin_until(lambda: len(got) >= 2, 10.0)
    n, nd = len(got), len(client.diags)
    window = 2.0
    client.spin_until(lambda: False, timeout=window)
    rate = (len(got) - n) / window
    assert 5.0 <= rate <= 10.0 + 1.0 / window, rate
    assert (len(client.diags) - nd) / window > 20.0      # the diagnostics keep their 50 Hz
