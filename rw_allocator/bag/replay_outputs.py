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
What a replay writes: the runtime's records as the messages the node publishes.

:class:`OutputWriter` writes them into the output bag (at the log time of what produced them) and
keeps the compared series; :class:`Recorded` keeps the outputs the input bag recorded, for
``--compare``.
"""

from __future__ import annotations

from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np
from rw_allocator.bag.compare import COMPARED, NO_STAMP, Series
from rw_allocator.bag.messages import (default_qos, diagnostic_array, float64_array,
                                       joint_state_of, string, values_of, vector3_stamped)
from rw_allocator.bag.storage import BagWriter
from rw_allocator.runtime import topics
from rw_allocator.runtime.allocator_runtime import (AllocatorRuntime, CommandOutput, ConfigOutput,
                                                    DiagnosticOutput, Output, ParameterRequest,
                                                    Rejection, StatusOutput)
from rw_allocator.runtime.outputs import STATUS_TOPICS
from rw_allocator.runtime.status import STATUS_LABEL, STATUS_NAMES
from rw_allocator.runtime.topics import OUTPUT_TOPICS


def relative_topic(topic: str, ns: str) -> str:
    if topic == topics.DIAGNOSTICS:
        return topics.DIAGNOSTICS
    prefix = ns + '/'
    return topic[len(prefix):] if topic.startswith(prefix) else ''


def absolute_topic(topic: str, ns: str) -> str:
    return topic if topic.startswith('/') else f'{ns}/{topic}'


#: The Float64MultiArray outputs whose elements are the wheels, in configured order.
WHEEL_ARRAYS = (topics.WHEEL_TORQUE_COMMANDS, topics.WHEEL_SPEED_COMMANDS)


def element_names(topic: str, msgtype: str, msg: Any,
                  wheel_names: Sequence[str]) -> Tuple[np.ndarray, List[str]]:
    """
    Give the numbers of one allocator output message and a name for each (for comparisons).

    Wheel arrays are named by wheel, ``allocation_status`` by its status fields (a recording
    of an older node, whose layout label lists its fields, by those), the JointState and
    Vector3Stamped outputs as :func:`~rw_allocator.bag.messages.values_of` names them.

    :param topic: relative output topic
    :param msgtype: its type
    :param msg: the decoded message
    :param wheel_names: the configured wheels
    :return: (values, names)
    """
    values, names = values_of(msgtype, msg)
    if topic in WHEEL_ARRAYS and values.size == len(wheel_names):
        names = list(wheel_names)
    elif topic == topics.ALLOCATION_STATUS and msg.layout.dim:
        label = msg.layout.dim[0].label
        names = list(STATUS_NAMES) if label == STATUS_LABEL else label.split(',')
    return values, names


class OutputWriter:
    """Write what the runtime returns, as the node publishes it, and keep the series."""

    def __init__(self, runtime: AllocatorRuntime, writer: Optional[BagWriter], ns: str):
        self.runtime = runtime
        self.writer = writer
        self.ns = ns
        #: the compared outputs, stamped as the node stamps the answer they belong to
        self.replayed: Dict[str, Series] = {t: Series() for t in COMPARED}
        self.rejections: List[Rejection] = []
        cfg = runtime.config
        data = default_qos(cfg.qos_depth, cfg.qos_reliability == 'reliable')
        self.qos = {topics.DIAGNOSTICS: default_qos(10),
                    topics.CONFIG: default_qos(1, transient_local=True)}
        self.qos.update({t: data for t in OUTPUT_TOPICS if t not in self.qos})
        self.qos.update({t: data for t in topics.PRIVATE_OUTPUT_TOPICS
                         if t not in topics.LATCHED_TOPICS})

    def _put(self, topic: str, t_ns: int, msg: Any, stamp_ns: int = NO_STAMP) -> None:
        """Write one output message (relative topic) and keep its numbers if compared."""
        msgtype = OUTPUT_TOPICS.get(topic) or topics.PRIVATE_OUTPUT_TOPICS[topic]
        if topic in self.replayed:
            values, names = element_names(topic, msgtype, msg, self.runtime.config.wheel_names)
            self.replayed[topic].add(t_ns, stamp_ns, values, names)
        if self.writer is not None:
            name = (topics.private(self.runtime.node_name, topic)
                    if topic in topics.PRIVATE_OUTPUT_TOPICS else absolute_topic(topic, self.ns))
            self.writer.add_topic(name, msgtype, qos=[self.qos[topic]])
            self.writer.write_msg(name, msgtype, t_ns, msg)

    def emit(self, outputs: Iterable[Output]) -> None:
        """
        Handle the records of one runtime call.

        :param outputs: what the runtime returned
        """
        for o in outputs:
            if isinstance(o, ParameterRequest):         # the node's parameter server
                self.emit(self.runtime.change_parameters(o.t_ns, o.changes, o.fault))
            elif isinstance(o, Rejection):
                self.rejections.append(o)
            elif isinstance(o, CommandOutput):
                stamp = o.stamp_ns
                self._put(topics.WHEEL_TORQUE_COMMANDS, o.t_ns, float64_array(o.torques), stamp)
                self._put(topics.WHEEL_COMMANDS, o.t_ns,
                          joint_state_of(o.joint_state_fields(), stamp), stamp)
                if o.speeds is not None:
                    self._put(topics.WHEEL_SPEED_COMMANDS, o.t_ns, float64_array(o.speeds),
                              stamp)
            elif isinstance(o, StatusOutput):
                self._status(o)
            elif isinstance(o, DiagnosticOutput):
                self._put(topics.DIAGNOSTICS, o.t_ns, diagnostic_array(
                    o.level, o.name, o.message, o.hardware_id, o.key_values, o.t_ns))
            elif isinstance(o, ConfigOutput):
                self._put(topics.CONFIG, o.t_ns, string(o.yaml))
            # a TimerOutput: the replay runs the timers itself (AllocatorRuntime.advance)

    def _status(self, o: StatusOutput) -> None:
        """Write the status topics of one step (:data:`STATUS_TOPICS`, the node's order)."""
        t, stamp, frame = o.t_ns, o.stamp_ns, o.config.frame_id
        for topic, kind, fields_of, label in STATUS_TOPICS:
            values = fields_of(o)
            if values is None:
                continue
            if kind == 'array':
                msg = float64_array(values, label)
            elif kind == 'joint_state':
                msg = joint_state_of(values, stamp)
            else:
                msg = vector3_stamped(values, stamp, frame)
            self._put(topic, t, msg, stamp)


class Recorded:
    """The allocator outputs recorded in the input bag (for ``--compare``)."""

    def __init__(self, wheel_names: Sequence[str]):
        self.wheel_names = wheel_names
        self.series: Dict[str, Series] = {t: Series() for t in COMPARED}

    def add(self, topic: str, msgtype: str, t: int, msg: Any) -> None:
        """
        Keep one recorded output.

        :param topic: relative topic
        :param msgtype: its type
        :param t: handling time [ns]
        :param msg: the decoded message
        """
        values, names = element_names(topic, msgtype, msg, self.wheel_names)
        header = getattr(msg, 'header', None)
        stamp = NO_STAMP if header is None else header.stamp.sec * 1_000_000_000 + \
            header.stamp.nanosec
        self.series[topic].add(t, stamp, values, names)


#: The types of the compared outputs (a recorded topic of another type is not compared).
COMPARED_TYPES = {t: OUTPUT_TOPICS.get(t) or topics.PRIVATE_OUTPUT_TOPICS[t]
                  for t in COMPARED}
