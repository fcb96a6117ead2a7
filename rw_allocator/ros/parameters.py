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
The parameter bridge: the table's parameters as ROS parameters, and the input QoS advice.

:func:`descriptor` turns an entry of the parameter table into its ``ParameterDescriptor``
(rclpy then enforces types, ranges and read-only itself); :func:`as_double` is the pre-set
normalization (YAML integers given for doubles); :func:`typed_parameter` builds a parameter of
the table's type from a plain value (the state file's, say); :func:`qos_advice` says what to
do about an input publisher whose QoS does not match.
"""

from __future__ import annotations

from typing import Optional

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, \
    ParameterType
from rclpy.parameter import Parameter
from rclpy.qos import QoSPolicyKind, QoSReliabilityPolicy
from rw_allocator.config.table import ParamSpec
from rw_allocator.runtime import topics

#: The parameter that sets each input topic's reliability (``wheel_enabled``: always reliable).
_RELIABILITY_PARAMETER = {
    topics.WHEEL_SPEEDS: 'qos.tach_reliability',
    topics.WHEEL_SPEEDS_ARRAY: 'qos.tach_reliability', topics.TORQUE_COMMAND: 'qos.reliability',
    topics.MOMENTUM_COMMAND: 'qos.reliability',
    topics.TORQUE_FEEDFORWARD: 'qos.reliability', topics.WHEEL_SPEED_TARGETS: 'qos.reliability',
}

#: What an incompatible-QoS event says, by the policy that did not match (RELIABILITY: see
#: :func:`qos_advice`).
_QOS_ADVICE = {
    QoSPolicyKind.DEADLINE: 'with qos.tach_deadline the publisher must offer a deadline no '
                            'longer than tach_timeout',
    QoSPolicyKind.DURABILITY: 'the publisher is volatile and this subscription transient local',
    QoSPolicyKind.LIVELINESS: 'the publisher offers a weaker liveliness than requested',
}


class ConfigurationError(Exception):
    """The parameters the node started with do not make a valid configuration."""


def descriptor(spec: ParamSpec) -> ParameterDescriptor:
    """
    Build the ROS parameter descriptor of one entry of the parameter table.

    Double and double-array parameters are declared with dynamic typing, so that a parameter
    file may write ``[1, 0, 0]`` or ``50`` (YAML integers); the node's pre-set hook turns
    integers into doubles and the core's validation checks the values. A range is declared
    only where both bounds are finite (:meth:`ParamSpec.ros_range`): an open-ended "> 0"
    would be a [0, 1.8e308] slider in rqt_reconfigure; the core checks every bound anyway.

    :param spec: the table entry
    :return: the descriptor (type, description with unit and range, ranges, read-only)
    """
    d = ParameterDescriptor(name=spec.name, type=getattr(ParameterType, spec.ros_type),
                            description=spec.ros_description(), read_only=spec.read_only)
    if spec.choices is not None:
        d.additional_constraints = 'one of: ' + ', '.join(spec.choices)
    if spec.element_type == 'double':
        d.dynamic_typing = True
    bounds = spec.ros_range()
    if bounds is not None and spec.element_type == 'double':
        d.floating_point_range = [FloatingPointRange(from_value=float(bounds[0]),
                                                     to_value=float(bounds[1]))]
    elif bounds is not None and spec.type == 'integer':
        d.integer_range = [IntegerRange(from_value=int(bounds[0]), to_value=int(bounds[1]),
                                        step=0)]
    return d


def as_double(param: Parameter, spec: Optional[ParamSpec]) -> Parameter:
    """Turn an integer (array) given for a double (array) parameter into doubles."""
    if spec is None or spec.element_type != 'double':
        return param
    if param.type_ == Parameter.Type.INTEGER:
        return Parameter(param.name, Parameter.Type.DOUBLE, float(param.value))
    if param.type_ == Parameter.Type.INTEGER_ARRAY:
        return Parameter(param.name, Parameter.Type.DOUBLE_ARRAY,
                         [float(x) for x in param.value])
    return param


def typed_parameter(spec: ParamSpec, value) -> Parameter:
    """
    Build a parameter of the table's type from a plain value (an empty list keeps its type).

    :param spec: the table entry
    :param value: the value (a list or tuple for an array)
    :return: the parameter
    """
    ptype = Parameter.Type(getattr(ParameterType, spec.ros_type))
    return Parameter(spec.name, ptype, list(value) if spec.is_array else value)


def qos_advice(topic: str, policy: QoSPolicyKind) -> str:
    """
    Say what to do about an input publisher whose QoS does not match, for its topic.

    :param topic: the subscription's topic (relative name, :mod:`rw_allocator.runtime.topics`)
    :param policy: the policy the event names
    :return: the advice of the log line
    """
    if policy != QoSPolicyKind.RELIABILITY:
        return _QOS_ADVICE.get(policy, 'see the QoS table in the README')
    parameter = _RELIABILITY_PARAMETER.get(topic)
    if parameter is None:
        return f'the publisher is best effort and {topic} is always reliable: publish reliable'
    return (f'the publisher is best effort and this subscription reliable (set {parameter}: '
            f'best_effort)')


def reliability(name: str) -> QoSReliabilityPolicy:
    return (QoSReliabilityPolicy.RELIABLE if name == 'reliable'
            else QoSReliabilityPolicy.BEST_EFFORT)
