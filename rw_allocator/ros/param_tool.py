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
A node's parameters over the standard rcl_interfaces services (``rw-allocator param``).

A stand-in for ``ros2 param`` (ros2cli is not on PyPI). :class:`ServiceTool` is the shared
part of the CLI's service clients (also :mod:`rw_allocator.ros.lifecycle_tool`): a bare node in
a context of its own, a bounded wait for the remote node's services and bounded calls.
Errors are :class:`ToolError` with the exit status the CLI returns: :class:`NodeNotFound`
(2: the node or its services never appeared, or a call timed out), :class:`Refused` (1: the
node answered no, with its reason verbatim), :class:`UnknownParameter` (2).

Values typed on the command line are YAML (``0.5``, ``[1, 2, 3]``, ``true``, ``linf``) and
are converted to the parameter's declared type (an integer ``1`` for a double parameter is
``1.0``), so that ``param set NODE blend_k 1`` does what a user means.
"""

from __future__ import annotations

import time
from typing import Any, Dict, List, Optional, Sequence, Tuple

from rcl_interfaces.msg import Parameter as ParameterMsg
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import (GetParameters, GetParameterTypes, ListParameters,
                                SetParameters, SetParametersAtomically)
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import parameter_value_to_python
from rw_allocator.ros.bag_bridge import start_node
from rw_allocator.ros.spin import finish
import yaml

#: Default longest wait for the node's services to appear [s].
DISCOVERY_TIMEOUT_S = 5.0

#: Default longest wait for one service call [s].
CALL_TIMEOUT_S = 10.0

#: How often the graph is looked at while waiting for services [s].
POLL_S = 0.02

#: Parameter type names, as printed by ``param list --types``.
TYPE_NAMES = {
    ParameterType.PARAMETER_NOT_SET: 'not set', ParameterType.PARAMETER_BOOL: 'bool',
    ParameterType.PARAMETER_INTEGER: 'integer', ParameterType.PARAMETER_DOUBLE: 'double',
    ParameterType.PARAMETER_STRING: 'string', ParameterType.PARAMETER_BYTE_ARRAY: 'byte array',
    ParameterType.PARAMETER_BOOL_ARRAY: 'bool array',
    ParameterType.PARAMETER_INTEGER_ARRAY: 'integer array',
    ParameterType.PARAMETER_DOUBLE_ARRAY: 'double array',
    ParameterType.PARAMETER_STRING_ARRAY: 'string array',
}

#: The services of a node's parameter server that :class:`ParamTool` calls.
PARAMETER_SERVICES = {
    'list_parameters': ListParameters, 'get_parameters': GetParameters,
    'get_parameter_types': GetParameterTypes, 'set_parameters': SetParameters,
    'set_parameters_atomically': SetParametersAtomically,
}

_SCALAR_FIELD = {
    ParameterType.PARAMETER_BOOL: 'bool_value', ParameterType.PARAMETER_INTEGER: 'integer_value',
    ParameterType.PARAMETER_DOUBLE: 'double_value', ParameterType.PARAMETER_STRING: 'string_value',
}
_ARRAY_FIELD = {
    ParameterType.PARAMETER_BOOL_ARRAY: ('bool_array_value', ParameterType.PARAMETER_BOOL),
    ParameterType.PARAMETER_INTEGER_ARRAY: ('integer_array_value',
                                            ParameterType.PARAMETER_INTEGER),
    ParameterType.PARAMETER_DOUBLE_ARRAY: ('double_array_value',
                                           ParameterType.PARAMETER_DOUBLE),
    ParameterType.PARAMETER_STRING_ARRAY: ('string_array_value',
                                           ParameterType.PARAMETER_STRING),
}


class ToolError(Exception):
    """A CLI service call that did not succeed; ``exit_code`` is what the CLI returns."""

    exit_code = 2


class NodeNotFound(ToolError):
    """The node (or one of its services) is not there, or it did not answer in time."""


class UnknownParameter(ToolError):
    """The node has no such parameter."""


class Refused(ToolError):
    """The node answered and said no; the message is its reason, verbatim."""

    exit_code = 1


def absolute_node_name(node: str) -> str:
    """
    Make a node name absolute: ``'allocator_node'`` -> ``'/allocator_node'``.

    :param node: the node's name, with or without its namespace
    :return: the fully qualified name
    :raises ToolError: an empty name or one ending in ``/``
    """
    name = node.strip()
    if not name.strip('/') or name.endswith('/'):
        raise ToolError(f'not a node name: {node!r} (e.g. /sc1/allocator_node)')
    return name if name.startswith('/') else '/' + name


class ServiceTool:
    """A bare client node that calls another node's services, every wait bounded."""

    def __init__(self, node: str, tool_name: str,
                 discovery_timeout_s: float = DISCOVERY_TIMEOUT_S,
                 call_timeout_s: float = CALL_TIMEOUT_S):
        """
        Start the client node (a context of its own, no parameter services, no rosout).

        :param node: the remote node, e.g. ``/sc1/allocator_node``
        :param tool_name: name of the client node
        :param discovery_timeout_s: longest wait for the remote services [s]
        :param call_timeout_s: longest wait for one answer [s]
        """
        self.target = absolute_node_name(node)
        self.discovery_timeout_s = discovery_timeout_s
        self.call_timeout_s = call_timeout_s
        self.context, self.node = start_node(tool_name)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def close(self) -> None:
        """Stop the client node and its context."""
        self.executor.remove_node(self.node)
        self.executor.shutdown(timeout_sec=1.0)
        finish(self.context, [self.node])

    def __enter__(self) -> 'ServiceTool':
        """Return this tool."""
        return self

    def __exit__(self, *exc) -> bool:
        """Close; never swallow an exception."""
        self.close()
        return False

    def _nodes_seen(self) -> str:
        names = sorted(f'{ns.rstrip("/")}/{n}'
                       for n, ns in self.node.get_node_names_and_namespaces())
        return ', '.join(n for n in names if not n.endswith(self.node.get_name())) or 'none'

    def clients(self, services: Dict[str, Any]) -> Dict[str, Any]:
        """
        Create clients of the remote node's services and wait until each has a server.

        :param services: {service name under the node: service type}
        :return: {service name: rclpy client}
        :raises NodeNotFound: not within the discovery timeout (the message names the nodes
            that were seen)
        """
        made = {name: self.node.create_client(srv, f'{self.target}/{name}')
                for name, srv in services.items()}
        end = time.monotonic() + self.discovery_timeout_s
        while not all(c.service_is_ready() for c in made.values()):
            if time.monotonic() >= end:
                missing = [c.srv_name for c in made.values() if not c.service_is_ready()]
                raise NodeNotFound(
                    f'node {self.target} not found: no {", ".join(missing)} within '
                    f'{self.discovery_timeout_s:g} s (nodes seen: {self._nodes_seen()})')
            self.executor.spin_once(timeout_sec=POLL_S)
        return made

    def call(self, client: Any, request: Any) -> Any:
        """
        Call a service and wait for its answer.

        :param client: from :meth:`clients`
        :param request: the request
        :return: the response
        :raises NodeNotFound: no answer within the call timeout
        """
        future = client.call_async(request)
        self.executor.spin_until_future_complete(future, timeout_sec=self.call_timeout_s)
        if not future.done():
            client.remove_pending_request(future)
            raise NodeNotFound(f'{self.target} did not answer {client.srv_name} within '
                               f'{self.call_timeout_s:g} s')
        return future.result()


def parse_value(text: str, declared: int) -> ParameterValue:
    """
    Convert a YAML value typed on the command line into a value of the declared type.

    :param text: e.g. ``'0.5'``, ``'[1, 0, 0]'``, ``'linf'``
    :param declared: the parameter's ``ParameterType`` (NOT_SET: guessed from the YAML)
    :return: the value
    :raises ToolError: the text does not convert to the declared type
    """
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError:
        data = text
    declared = declared or _guess_type(data, text)
    value = ParameterValue(type=declared)
    name = TYPE_NAMES.get(declared, str(declared))
    try:
        if declared in _SCALAR_FIELD:
            setattr(value, _SCALAR_FIELD[declared], _scalar(data, declared, text))
        elif declared in _ARRAY_FIELD:
            field_name, element = _ARRAY_FIELD[declared]
            if not isinstance(data, list):
                raise ValueError('not a list')
            setattr(value, field_name, [_scalar(x, element, str(x)) for x in data])
        else:
            raise ValueError('unsupported type')
    except (ValueError, TypeError) as exc:
        raise ToolError(f'{text!r} is not a {name} value ({exc})') from None
    return value


def _guess_type(data: Any, text: str) -> int:
    """Type of a value for a parameter whose type is not known (not declared)."""
    if isinstance(data, bool):
        return ParameterType.PARAMETER_BOOL
    if isinstance(data, int):
        return ParameterType.PARAMETER_INTEGER
    if isinstance(data, float):
        return ParameterType.PARAMETER_DOUBLE
    if isinstance(data, list) and data:
        for kind, array in ((bool, ParameterType.PARAMETER_BOOL_ARRAY),
                            (int, ParameterType.PARAMETER_INTEGER_ARRAY),
                            ((int, float), ParameterType.PARAMETER_DOUBLE_ARRAY),
                            (str, ParameterType.PARAMETER_STRING_ARRAY)):
            if all(isinstance(x, kind) for x in data):
                return array
    return ParameterType.PARAMETER_STRING


def _scalar(x: Any, kind: int, text: str) -> Any:
    """One scalar of the given type; an integer widens to a double, nothing else converts."""
    if kind == ParameterType.PARAMETER_STRING:
        return text if not isinstance(x, str) else x
    if kind == ParameterType.PARAMETER_BOOL:
        if not isinstance(x, bool):
            raise ValueError('expected true or false')
        return x
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        raise ValueError('expected a number')
    if kind == ParameterType.PARAMETER_INTEGER:
        if not isinstance(x, int):
            raise ValueError('expected an integer')
        return x
    return float(x)


def to_python(value: ParameterValue) -> Any:
    """
    Convert a parameter value into plain Python (lists for arrays, for YAML and JSON).

    :param value: the value
    :return: bool, int, float, str, a list of them, or None (not set)
    """
    x = parameter_value_to_python(value)
    return list(x) if isinstance(x, (list, tuple)) or hasattr(x, 'tolist') else x


class ParamTool(ServiceTool):
    """``list``, ``get``, ``set``, ``set-atomic`` and ``dump`` over a node's services."""

    def __init__(self, node: str, **timeouts: float):
        """
        Start the client and wait for the node's parameter services.

        :param node: the remote node
        :param timeouts: ``discovery_timeout_s``, ``call_timeout_s``
        :raises NodeNotFound: the services did not appear in time
        """
        super().__init__(node, 'rw_allocator_param', **timeouts)
        try:
            self.srv = self.clients(PARAMETER_SERVICES)
        except ToolError:
            self.close()
            raise

    def names(self, prefixes: Sequence[str] = ()) -> List[str]:
        """
        List the node's parameters.

        :param prefixes: only those under these prefixes (default: all)
        :return: the names, sorted
        """
        res = self.call(self.srv['list_parameters'],
                        ListParameters.Request(prefixes=list(prefixes)))
        return sorted(res.result.names)

    def types(self, names: Sequence[str]) -> Dict[str, int]:
        """
        Get the declared types of parameters.

        :param names: the names
        :return: {name: ParameterType}, NOT_SET for an unknown one
        """
        res = self.call(self.srv['get_parameter_types'],
                        GetParameterTypes.Request(names=list(names)))
        return dict(zip(names, res.types))

    def get(self, names: Sequence[str]) -> Dict[str, Any]:
        """
        Get parameter values.

        :param names: the names
        :return: {name: value} in the order asked
        :raises UnknownParameter: the node has no parameter of one of the names
        """
        res = self.call(self.srv['get_parameters'], GetParameters.Request(names=list(names)))
        values = dict(zip(names, res.values))
        self._check_known(names, [v.type for v in res.values])
        return {n: to_python(v) for n, v in values.items()}

    def _check_known(self, names: Sequence[str], types: Sequence[int]) -> None:
        """Raise UnknownParameter for names the node did not declare (NOT_SET, or no answer)."""
        unknown = [n for n, t in zip(names, types) if t == ParameterType.PARAMETER_NOT_SET]
        if len(types) != len(names):            # rclpy answers nothing if one is unknown
            declared = set(self.names())
            unknown = [n for n in names if n not in declared]
        if unknown:
            raise UnknownParameter(f'{self.target} has no parameter {", ".join(unknown)}')

    def _messages(self, pairs: Sequence[Tuple[str, str]]) -> List[ParameterMsg]:
        names = [n for n, _ in pairs]
        types = self.types(names)
        self._check_known(names, list(types.values()))
        return [ParameterMsg(name=n, value=parse_value(text, types[n])) for n, text in pairs]

    def set_each(self, pairs: Sequence[Tuple[str, str]]) -> List[Tuple[str, bool, str]]:
        """
        Set parameters one by one (``set_parameters``: each is accepted or refused alone).

        :param pairs: (name, YAML value text)
        :return: (name, accepted, reason) per parameter
        """
        msgs = self._messages(pairs)
        res = self.call(self.srv['set_parameters'], SetParameters.Request(parameters=msgs))
        return [(m.name, r.successful, r.reason) for m, r in zip(msgs, res.results)]

    def set_atomically(self, pairs: Sequence[Tuple[str, str]]) -> Tuple[bool, str]:
        """
        Set parameters all together or none (``set_parameters_atomically``).

        :param pairs: (name, YAML value text)
        :return: (accepted, reason)
        """
        res = self.call(self.srv['set_parameters_atomically'],
                        SetParametersAtomically.Request(parameters=self._messages(pairs)))
        return res.result.successful, res.result.reason

    def dump(self) -> str:
        """
        Give every parameter as a parameter file keyed ``/**:`` (loadable with --params-file).

        :return: the YAML text (names nested at their dots, as ``ros2 param dump`` does)
        """
        return dump_yaml(self.get(self.names()), self.target)


def dump_yaml(values: Dict[str, Any], node: str, key: str = '/**') -> str:
    """
    Write parameter values as a ROS 2 parameter file.

    An empty list is left out (named in the heading comment): rcl's parameter file parser
    cannot tell its type, and a node started with it would get no value at all.

    :param values: {dotted name: value}
    :param node: the node they came from (for the heading comment)
    :param key: the node key (``/**``: any node, any namespace)
    :return: the YAML text
    """
    empty = sorted(n for n, v in values.items() if v == [])
    head = f'# rw-allocator param dump {node}'
    if empty:
        head += f'; empty lists left out (a params file cannot type them): {", ".join(empty)}'
    tree: Dict[str, Any] = {}
    for name in sorted(set(values) - set(empty)):
        *parents, leaf = name.split('.')
        level = tree
        for p in parents:
            level = level.setdefault(p, {})
        level[leaf] = values[name]
    body = yaml.safe_dump({key: {'ros__parameters': tree}}, default_flow_style=None,
                          sort_keys=False)
    return head + '\n' + body


def format_value(value: Any) -> str:
    """
    Format a parameter value as YAML on one line (``0.5``, ``[1.0, 0.0]``, ``linf``).

    :param value: from :meth:`ParamTool.get`
    :return: the text
    """
    return yaml.safe_dump(value, default_flow_style=True, width=10 ** 6).strip().removesuffix(
        '\n...').removesuffix('...').strip()


def name_value_pairs(pairs: Optional[Sequence[str]]) -> List[Tuple[str, str]]:
    """
    Pair up ``NAME VALUE [NAME VALUE ...]`` arguments.

    :param pairs: the arguments
    :return: (name, value text) pairs
    :raises ToolError: no pair or an odd count
    """
    args = list(pairs or ())
    if not args or len(args) % 2:
        raise ToolError(f'expected NAME VALUE pairs, got {len(args)} argument(s): '
                        f'{" ".join(args) or "none"}')
    return [(args[k], args[k + 1]) for k in range(0, len(args), 2)]
