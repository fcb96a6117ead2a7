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
Read standard ROS 2 parameter files without ROS.

The file is the one given to the node with ``--ros-args --params-file FILE``::

    allocator_node:            # or /**, /ns/allocator_node, /**/allocator_node
      ros__parameters:
        symmetric:
          count: 6             # nested mappings are flattened: symmetric.count
        max_torque: [0.2]

Every section that applies to the node is merged in file order, later values winning, like
rcl does: the wildcards ``/**`` and ``/*``, the bare or fully qualified node name, and
namespaces written as nested mappings (``ns: {allocator_node: {ros__parameters: ...}}``).
ROS's own per-node parameters (``use_sim_time``, ``qos_overrides.*``,
``start_type_description_service``) are accepted and left out of the result.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Tuple, Union

# Google import order without application-import-names (as ament_flake8 runs it): one
# third-party group in alphabetical order, so rw_allocator sorts before yaml.
from rw_allocator.config.config import AllocatorConfig, config_from_parameters
from rw_allocator.config.table import PARAMETERS_BY_NAME
import yaml

#: Parameters every ROS 2 node has; a parameter file may set them, the allocator ignores them.
ROS_NODE_PARAMETERS = ('use_sim_time', 'start_type_description_service')

#: Prefixes of ROS-owned parameter names (QoS overrides of publishers and subscriptions).
ROS_NODE_PARAMETER_PREFIXES = ('qos_overrides.',)

_KEY = 'ros__parameters'
_WILDCARDS = ('/**', '/*', '**', '*')


def _matches(key: str, node_name: str) -> bool:
    """Tell whether a top-level (or namespace-joined) key names this node."""
    if key in _WILDCARDS:
        return True
    k = key.rstrip('/')
    # '/ns/**' and '/ns/*': the node's namespace is not known here, so they apply too
    return (k == node_name or k == '/' + node_name or k.endswith('/' + node_name)
            or k.endswith(('/**', '/*')))


def _sections(doc: Dict[Any, Any], node_name: str, prefix: str = '') -> List[Tuple[str, Any]]:
    """Find the ros__parameters mappings that apply to the node, in file order."""
    found = []
    for key, body in doc.items():
        name = f'{prefix}/{key}'.replace('//', '/') if prefix else str(key)
        if not isinstance(body, dict):
            continue
        if _KEY in body and (_matches(str(key), node_name) or _matches(name, node_name)):
            found.append((name, body[_KEY]))
        nested = {k: b for k, b in body.items() if k != _KEY and isinstance(b, dict)}
        if nested:
            found.extend(_sections(nested, node_name, name))
    return found


def _flatten(params: Dict[Any, Any], prefix: str, out: Dict[str, Any]) -> None:
    """Flatten nested mappings into dotted names: {symmetric: {count: 6}} -> symmetric.count."""
    for key, value in params.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            _flatten(value, name + '.', out)
        else:
            out[name] = value


def load_params_file(path: Union[str, Path], node_name: str = 'allocator_node') -> Dict[str, Any]:
    """
    Read the allocator's parameters from a ROS 2 parameter YAML file.

    :param path: the parameter file
    :param node_name: node whose section to read (the wildcard ``/**`` applies to every node)
    :return: {dotted parameter name: value}, ROS's own node parameters left out
    :raises ValueError: file missing or unreadable, YAML syntax error (with its line), no
        ``ros__parameters`` section for the node, or unknown parameter names (the message
        lists the known ones)
    """
    p = Path(path)
    try:
        text = p.read_text(encoding='utf-8')
    except FileNotFoundError:
        raise ValueError(f'parameter file not found: {p}') from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f'cannot read parameter file {p}: {exc}') from None
    try:
        doc = yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        what = exc.problem or exc.context or 'syntax error'
        raise ValueError(f'{p}: YAML syntax error{where}: {what}') from None
    except yaml.YAMLError as exc:
        raise ValueError(f'{p}: YAML error: {exc}') from None
    if not isinstance(doc, dict):
        raise ValueError(f'{p}: a ROS 2 parameter file must be a mapping '
                         f'"{node_name}: {{{_KEY}: {{...}}}}", got {type(doc).__name__}')
    sections = _sections(doc, node_name)
    if not sections:
        raise ValueError(f'{p}: no "{_KEY}" section for node {node_name!r} (expected '
                         f'"{node_name}:" or "/**:" with "{_KEY}:" under it), top-level keys: '
                         f'{[str(k) for k in doc]}')
    flat: Dict[str, Any] = {}
    for name, params in sections:
        if params is None:
            continue
        if not isinstance(params, dict):
            raise ValueError(f'{p}: "{name}: {_KEY}" must be a mapping of parameter names '
                             f'to values, got {type(params).__name__}')
        _flatten(params, '', flat)
    for name in list(flat):
        if name in ROS_NODE_PARAMETERS or name.startswith(ROS_NODE_PARAMETER_PREFIXES):
            del flat[name]
    unknown = sorted(k for k in flat if k not in PARAMETERS_BY_NAME)
    if unknown:
        raise ValueError(f'{p}: unknown parameter(s) {unknown} (known parameters: '
                         f'{", ".join(PARAMETERS_BY_NAME)})')
    return flat


def load_config(path: Union[str, Path], node_name: str = 'allocator_node') -> AllocatorConfig:
    """
    Read and validate a wheel configuration from a ROS 2 parameter file.

    :param path: the parameter file
    :param node_name: node whose section to read
    :return: the validated configuration (defaults for every parameter the file leaves out)
    :raises ValueError: as :func:`load_params_file`, or ``'<path>: invalid configuration:
        ...'`` with every reason the values are wrong
    """
    values = load_params_file(path, node_name)
    try:
        return config_from_parameters(values)
    except ValueError as exc:
        raise ValueError(f'{Path(path)}: {exc}') from None
