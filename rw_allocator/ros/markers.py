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
``~/envelope_markers``: the torque and momentum envelopes as RViz / Foxglove markers.

One ``visualization_msgs/MarkerArray`` carries everything, so the one message a transient-local
topic keeps shows a late subscriber the whole picture (body frame, parameter ``frame_id``):

- ns ``torque_envelope``: the torque envelope of the enabled wheels [N m] (TRIANGLE_LIST,
  :meth:`~rw_allocator.allocation.envelope.Envelope.triangles`, counter-clockwise seen
  from outside);
- ns ``momentum_envelope``: their momentum envelope [N m s] (TRIANGLE_LIST);
- ns ``active_facet``: the torque-envelope facet of the pair the latest step selected, on the
  side of its command (TRIANGLE_LIST, DELETE when there is none);
- ns ``commanded_torque``, ``achieved_torque``: ARROWs from the origin to the latest step's
  commanded and achieved body torque [N m] (DELETE before the first step).

Both envelopes are drawn in the body frame in their own unit (one metre per N m, resp. per
N m s). With fewer than three independent enabled axes there is no envelope: both hulls
and the facet are DELETEd.
"""

from __future__ import annotations

from typing import List, Optional, Tuple

from builtin_interfaces.msg import Time as TimeMsg
from geometry_msgs.msg import Point
import numpy as np
from rw_allocator.allocation.envelope import Envelope
from rw_allocator.config.config import AllocatorConfig
from rw_allocator.control.report import StepReport
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

#: Marker namespaces, in the order of the array.
NAMESPACES = ('torque_envelope', 'momentum_envelope', 'active_facet', 'commanded_torque',
              'achieved_torque')

#: Colours (r, g, b, a) by namespace.
COLORS = {
    'torque_envelope': (0.2, 0.5, 1.0, 0.35),
    'momentum_envelope': (0.6, 0.6, 0.6, 0.15),
    'active_facet': (1.0, 0.55, 0.0, 0.9),
    'commanded_torque': (1.0, 0.1, 0.1, 1.0),
    'achieved_torque': (0.1, 0.8, 0.2, 1.0),
}

#: Arrow shaft diameter, head diameter and head length, as fractions of the torque
#: envelope's smallest capacity.
ARROW_SCALE = (0.03, 0.06, 0.1)


def points(xyz: np.ndarray) -> List[Point]:
    """
    Turn coordinates into ``geometry_msgs/Point`` s.

    :param xyz: (..., 3) coordinates (triangles are flattened corner by corner)
    :return: one Point per row
    """
    return [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in np.reshape(xyz, (-1, 3))]


def triangle_points(msg: Marker) -> np.ndarray:
    """
    Return the triangles of a TRIANGLE_LIST marker (the inverse of what this module writes).

    :param msg: the marker
    :return: (m, 3, 3) triangle, corner, xyz
    """
    xyz = np.array([[p.x, p.y, p.z] for p in msg.points], dtype=float)
    return xyz.reshape(-1, 3, 3)


class EnvelopeMarkers:
    """The marker array of one configuration: hulls built once, facet and arrows per update."""

    def __init__(self, config: AllocatorConfig, frame_id: str,
                 envelopes: Optional[Tuple[Optional[Envelope], Optional[Envelope]]] = None):
        """
        Build the envelopes of the enabled wheels and their triangle markers (configure time).

        :param config: the configuration in force
        :param frame_id: the body frame the markers are drawn in
        :param envelopes: the (torque, momentum) envelopes of ``config``'s enabled wheels
            when built elsewhere ((None, None) without three independent axes), None to
            build them here
        """
        self.frame_id = frame_id
        self._local = {k: m for m, k in enumerate(config.active_indices)}
        self.torque: Optional[Envelope] = None
        self.momentum: Optional[Envelope] = None
        if envelopes is not None:
            self.torque, self.momentum = envelopes
        else:
            active = config.active_array()
            if active is not None and active.rank == 3:
                self.torque = Envelope(active, 'torque')
                self.momentum = Envelope(active, 'momentum')
        self._markers = {ns: self._marker(ns) for ns in NAMESPACES}
        size = self.torque.min_capacity if self.torque is not None else 1.0
        for ns in ('commanded_torque', 'achieved_torque'):
            m = self._markers[ns]
            m.scale.x, m.scale.y, m.scale.z = (f * size for f in ARROW_SCALE)
        for ns, env in (('torque_envelope', self.torque), ('momentum_envelope', self.momentum)):
            self._set_triangles(self._markers[ns], None if env is None else env.triangles())
        self._array = MarkerArray(markers=[self._markers[ns] for ns in NAMESPACES])

    def _marker(self, ns: str) -> Marker:
        """Return the marker of one namespace, empty (DELETE)."""
        m = Marker(ns=ns, id=0, action=Marker.DELETE, frame_locked=True)
        m.header.frame_id = self.frame_id
        m.type = Marker.ARROW if ns.endswith('_torque') else Marker.TRIANGLE_LIST
        m.pose.orientation.w = 1.0
        m.scale.x = m.scale.y = m.scale.z = 1.0
        m.color = ColorRGBA(r=COLORS[ns][0], g=COLORS[ns][1], b=COLORS[ns][2],
                            a=COLORS[ns][3])
        return m

    @staticmethod
    def _set_triangles(m: Marker, tri: Optional[np.ndarray]) -> None:
        """Fill a TRIANGLE_LIST marker, or make it a DELETE."""
        m.action = Marker.DELETE if tri is None else Marker.ADD
        m.points = [] if tri is None else points(tri)

    def active_facet(self, report: StepReport) -> Optional[np.ndarray]:
        """
        Return the triangles of the torque facet a step selected, or None.

        :param report: the step's report (``active_facet`` in configured wheel order)
        :return: (k, 3, 3) [N m], None when the step selected no facet (zero command, no
            envelope, or a pair whose axes are parallel)
        """
        i, j = report.active_facet
        direction = np.asarray(report.torque_B, dtype=float)
        if self.torque is None or i < 0 or not np.any(direction):
            return None
        try:
            return self.torque.facet_triangles(self._local[i], self._local[j], direction)
        except (KeyError, ValueError):       # a wheel disabled since, or a parallel pair
            return None

    def update(self, stamp: TimeMsg, report: Optional[StepReport]) -> MarkerArray:
        """
        Return the whole array with the latest step's facet and arrows (the message is reused).

        :param stamp: header stamp of every marker
        :param report: the latest step's report, None before the first
        :return: the marker array (the same object every call: publish it before the next)
        """
        for m in self._array.markers:
            m.header.stamp = stamp
        self._set_triangles(self._markers['active_facet'],
                            None if report is None else self.active_facet(report))
        for ns, tip in (('commanded_torque', None if report is None else report.torque_B),
                        ('achieved_torque',
                         None if report is None else report.achieved_torque_B)):
            m = self._markers[ns]
            m.action = Marker.DELETE if tip is None else Marker.ADD
            m.points = [] if tip is None else points(np.vstack([np.zeros(3), tip]))
        return self._array
