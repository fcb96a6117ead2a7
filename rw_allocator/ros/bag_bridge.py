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
What ``rw-allocator play`` and ``record`` share: a bare node, message classes and bag QoS.

Bags store type names (``pkg/msg/Name``) and rosbags QoS records; rclpy needs message classes
and :class:`rclpy.qos.QoSProfile`. Both tools publish and subscribe with ``raw=True``: the CDR
bytes go between the bag and DDS without being decoded.
"""

from __future__ import annotations

import importlib
from typing import Any, List, Sequence, Tuple

import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSDurabilityPolicy, QoSHistoryPolicy, QoSProfile, QoSReliabilityPolicy
from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.interfaces import QosTime
from rw_allocator.bag.messages import default_qos
from rw_allocator.ros.spin import init


class MessageTypeError(Exception):
    """A message type name that is malformed or whose Python package is not installed."""


def start_node(name: str, use_sim_time: bool = False) -> Tuple[Context, Node]:
    """
    Start a bare node in a context of its own (no parameter services, no rosout).

    rclpy's signal handlers are not installed (:func:`rw_allocator.ros.spin.init`); stop it
    with :func:`rw_allocator.ros.spin.finish`.

    :param name: node name
    :param use_sim_time: take the node's clock from ``/clock``
    :return: the context and the node
    """
    context = init([], rclpy.Context())
    overrides = [Parameter('use_sim_time', value=True)] if use_sim_time else None
    node = rclpy.create_node(name, context=context, parameter_overrides=overrides,
                             start_parameter_services=False, enable_rosout=False)
    return context, node


def message_class(msgtype: str) -> Any:
    """
    Import the rclpy message class of a type name such as ``'std_msgs/msg/Float64MultiArray'``.

    :param msgtype: ``pkg/msg/Name``
    :return: the class
    :raises MessageTypeError: the name is malformed, or the package is not installed or has
        no such message
    """
    parts = msgtype.split('/')
    if len(parts) != 3 or not all(parts):
        raise MessageTypeError(f'not a message type name: {msgtype!r} (expected pkg/msg/Name)')
    try:
        from rosidl_runtime_py.utilities import get_message
    except ImportError:
        get_message = None
    try:
        if get_message is not None:
            return get_message(msgtype)
        return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])
    except (ImportError, AttributeError, ValueError):
        raise MessageTypeError(f'message type {msgtype} is not installed (its Python package '
                               f'{parts[0]} is missing or has no {parts[2]})') from None


def publisher_qos(offered: Sequence[Any], depth: int) -> QoSProfile:
    """
    Make the QoS of a publisher that plays a recorded topic: reliable, durability as recorded.

    :param offered: the connection's offered QoS profiles (rosbags records)
    :param depth: history depth (keep last)
    :return: transient local if every recorded publisher was, else volatile
    """
    transient = bool(offered) and all(
        p.durability == QosDurability.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(history=QoSHistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=QoSReliabilityPolicy.RELIABLE,
                      durability=(QoSDurabilityPolicy.TRANSIENT_LOCAL if transient
                                  else QoSDurabilityPolicy.VOLATILE))


def subscription_qos(node: Node, topic: str, depth: int) -> Tuple[QoSProfile, List[Any]]:
    """
    Make a subscription QoS that matches every publisher of a topic (as ros2 bag record does).

    :param node: a node that sees the graph
    :param topic: the topic
    :param depth: history depth (keep last)
    :return: the profile (best effort if any publisher is, transient local if all are) and
        the publishers' endpoint infos
    """
    infos = node.get_publishers_info_by_topic(topic)
    best_effort = any(
        int(i.qos_profile.reliability) == int(QoSReliabilityPolicy.BEST_EFFORT) for i in infos)
    transient = bool(infos) and all(
        int(i.qos_profile.durability) == int(QoSDurabilityPolicy.TRANSIENT_LOCAL)
        for i in infos)
    qos = QoSProfile(
        history=QoSHistoryPolicy.KEEP_LAST, depth=depth,
        reliability=(QoSReliabilityPolicy.BEST_EFFORT if best_effort
                     else QoSReliabilityPolicy.RELIABLE),
        durability=(QoSDurabilityPolicy.TRANSIENT_LOCAL if transient
                    else QoSDurabilityPolicy.VOLATILE))
    return qos, infos


def qos_record(qos: QoSProfile) -> Any:
    """
    Convert an rclpy QoS profile into a rosbags QoS record (a connection's offered profile).

    :param qos: the profile
    :return: the record (:func:`~rw_allocator.bag.messages.default_qos` if it does not
        convert)
    """
    def duration(d: Any) -> Any:
        ns = int(d.nanoseconds)
        return QosTime(ns // 1_000_000_000, ns % 1_000_000_000)

    try:
        return Qos(QosHistory(int(qos.history)), int(qos.depth),
                   QosReliability(int(qos.reliability)), QosDurability(int(qos.durability)),
                   duration(qos.deadline), duration(qos.lifespan),
                   QosLiveliness(int(qos.liveliness)), duration(qos.liveliness_lease_duration),
                   bool(qos.avoid_ros_namespace_conventions))
    except (ValueError, TypeError, AttributeError):
        return default_qos()
