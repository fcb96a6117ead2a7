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

    /**:                       # any node; or /**/allocator_node, /sc1/allocator_node, ...
      ros__parameters:
        symmetric:
          count: 6             # nested mappings are flattened: symmetric.count
        max_torque: [0.2]

Which sections apply is decided as rcl decides it for a node of a fully qualified name
(checked against rclpy: :func:`section_applies`): a key without a leading ``/`` gets one (so
``allocator_node:`` is the node in the root namespace only, not ``/sc1/allocator_node``),
namespaces written as nested mappings are joined (``sc1: {allocator_node: ...}`` is
``/sc1/allocator_node``), ``/*`` stands for one name token and ``/**`` for any number of them
(``/**`` is every node, ``/**/allocator_node`` that node name in any namespace), and the key
must name the whole fully qualified name. Every section that applies is merged in file order,
later values winning. ROS's own per-node parameters (``use_sim_time``, ``qos_overrides.*``,
``start_type_description_service``) are accepted and left out of the result.
"""

from __future__ import annotations

from pathlib import Path
import re
from typing import Any, Dict, List, Optional, Tuple, Union

# Google import order without application-import-names (as ament_flake8 runs it): one
# third-party group in alphabetical order, so rw_allocator sorts before yaml.
from rw_allocator.config.bounded_yaml import load_bounded, read_bounded, YamlBounds
from rw_allocator.config.config import AllocatorConfig, config_from_parameters
from rw_allocator.config.table import PARAMETERS_BY_NAME

#: Parameters every ROS 2 node has; a parameter file may set them, the allocator ignores them.
ROS_NODE_PARAMETERS = ('use_sim_time', 'start_type_description_service')

#: Prefixes of ROS-owned parameter names (QoS overrides of publishers and subscriptions).
ROS_NODE_PARAMETER_PREFIXES = ('qos_overrides.',)

_KEY = 'ros__parameters'

#: The node name a caller gives by default (the root namespace, as the executable starts).
DEFAULT_NODE = '/allocator_node'


def _absolute(name: str) -> str:
    """Give a node name or section key its leading ``/``, as rcl does."""
    return name if name.startswith('/') else '/' + name


#: A name token rcl accepts (before its first-character rule).
_TOKEN = re.compile(r'[A-Za-z0-9_]+')

#: rcl's reasons for a node name and a namespace of other characters (its words).
_BAD_NODE_NAME = "node name must not contain characters other than alphanumerics or '_'"
_BAD_NAMESPACE = "namespace must not contain characters other than alphanumerics, '_', or '/'"


def check_section_key(key: str) -> None:
    """
    Refuse a parameter-file section key that rcl refuses, with rcl's message.

    rcl splits the key at its last ``/`` into a namespace and a node name; every token is a
    whole wildcard (``*``, ``**``) or a name of letters, digits and ``_`` that does not start
    with a digit; no token is empty (no ``//``, no trailing ``/``).

    :param key: the section's node key, namespaces joined with ``/``
    :raises ValueError: rcl's reason, e.g. ``'node name must not be empty'`` for
        ``/sc1/allocator_node/``, ``"namespace must not contain characters other than
        alphanumerics, '_', or '/'"`` for ``/sc*/allocator_node``
    """
    name = _absolute(key)
    repeated = name.find('//')
    if repeated >= 0:
        raise ValueError(f'{name[:repeated + 2]} contains repeated forward slash')
    namespace, _, node = name.rpartition('/')
    if not node:
        raise ValueError('node name must not be empty')
    if node not in ('*', '**'):
        if not _TOKEN.fullmatch(node):
            raise ValueError(_BAD_NODE_NAME)
        if node[0].isdigit():
            raise ValueError('node name must not start with a number')
    for token in namespace.split('/')[1:]:
        if token in ('*', '**'):
            continue
        if not _TOKEN.fullmatch(token):
            raise ValueError(_BAD_NAMESPACE)
        if token[0].isdigit():
            raise ValueError('namespace must not have a token that starts with a number')


def section_applies(key: str, node_fqn: str) -> bool:
    """
    Tell whether a parameter-file section key applies to a node, by rcl's rules.

    :param key: the section's node key, namespaces joined with ``/`` (``/**``,
        ``/**/allocator_node``, ``allocator_node``, ``/sc1/allocator_node``, ``/sc1/*``)
    :param node_fqn: the node's fully qualified name (a bare name is in the root namespace)
    :return: True when the key, with ``/*`` one name token and ``/**`` any number of them,
        matches the whole fully qualified name
    :raises ValueError: a key rcl refuses (:func:`check_section_key`)
    """
    check_section_key(key)
    parts = re.split(r'(/\*\*|/\*)', _absolute(key))
    pattern = ''.join(r'(/\w+)*' if part == '/**' else r'(/\w+)' if part == '/*'
                      else re.escape(part) for part in parts)
    return re.fullmatch(pattern, _absolute(node_fqn)) is not None


def _all_sections(doc: Dict[Any, Any], prefix: str = '') -> List[Tuple[str, Any]]:
    """Find every ros__parameters mapping with its key (namespaces joined), in file order."""
    found = []
    for key, body in doc.items():
        name = f'{prefix}/{key}'.replace('//', '/') if prefix else str(key)
        if not isinstance(body, dict):
            continue
        if _KEY in body:
            found.append((name, body[_KEY]))
        nested = {k: b for k, b in body.items() if k != _KEY and isinstance(b, dict)}
        if nested:
            found.extend(_all_sections(nested, name))
    return found


def _sections(doc: Dict[Any, Any], node_fqn: str) -> List[Tuple[str, Any]]:
    """Find the ros__parameters mappings that apply to the node, in file order."""
    found = []
    for name, params in _all_sections(doc):
        try:
            applies = section_applies(name, node_fqn)
        except ValueError as exc:
            raise ValueError(f'section {name!r}: {exc}') from None
        if applies:
            found.append((name, params))
    return found


def _flatten(params: Dict[Any, Any], prefix: str, out: Dict[str, Any]) -> None:
    """Flatten nested mappings into dotted names: {symmetric: {count: 6}} -> symmetric.count."""
    for key, value in params.items():
        name = f'{prefix}{key}'
        if isinstance(value, dict):
            _flatten(value, name + '.', out)
        else:
            out[name] = value


#: How much YAML a parameter file may hold (a regular file; no anchors or aliases).
PARAMS_FILE_BOUNDS = YamlBounds(max_bytes=1 << 20, max_depth=32, max_nodes=100_000)


def _read(p: Path) -> Any:
    """Read a parameter file's YAML document (errors name the file and the line, one line)."""
    return load_bounded(read_bounded(p, PARAMS_FILE_BOUNDS, 'parameter file'), str(p),
                        PARAMS_FILE_BOUNDS)


def _default_node(doc: Any) -> str:
    """Return the node a parameter document is for (see :func:`default_node_name`)."""
    sections = _all_sections(doc) if isinstance(doc, dict) else []
    named = list(dict.fromkeys(_absolute(n) for n, _ in sections if '*' not in n))
    if len(named) != 1:
        named = [n for n in named if n.rpartition('/')[2] == DEFAULT_NODE.lstrip('/')]
    return named[0] if len(named) == 1 else DEFAULT_NODE


def default_node_name(path: Union[str, Path]) -> str:
    """
    Return the node a parameter file is for, when the caller names none (the offline tools).

    :param path: the parameter file
    :return: the one section key that names a node without wildcards (``/sc1/allocator_node``
        for a file keyed so), else the one such key whose node name is ``allocator_node``,
        else :data:`DEFAULT_NODE` (a file keyed ``/**:`` applies to it anyway)
    :raises ValueError: the file is missing or not YAML
    """
    return _default_node(_read(Path(path)))


def load_params_file(path: Union[str, Path],
                     node_name: Optional[str] = None) -> Dict[str, Any]:
    """
    Read the allocator's parameters from a ROS 2 parameter YAML file.

    :param path: the parameter file
    :param node_name: fully qualified name of the node whose sections to read (a bare name
        is the node in the root namespace; see :func:`section_applies`); None: the file's
        own node (:func:`default_node_name`)
    :return: {dotted parameter name: value}, ROS's own node parameters left out
    :raises ValueError: file missing, unreadable, not a regular file or beyond
        :data:`PARAMS_FILE_BOUNDS` (size, depth, node count; anchors and aliases are refused),
        YAML syntax error (with its line), a section key rcl refuses, no ``ros__parameters``
        section for the node, or unknown parameter names (the message lists the known ones)
    """
    p = Path(path)
    doc = _read(p)
    if node_name is None:
        node_name = _default_node(doc)
    if not isinstance(doc, dict):
        raise ValueError(f'{p}: a ROS 2 parameter file must be a mapping '
                         f'"{node_name}: {{{_KEY}: {{...}}}}", got {type(doc).__name__}')
    fqn = _absolute(node_name)
    try:
        sections = _sections(doc, fqn)
    except ValueError as exc:
        raise ValueError(f'{p}: {exc} (rcl refuses this file: the node would not start)') from None
    if not sections:
        raise ValueError(f'{p}: no "{_KEY}" section for node {fqn!r} (expected "/**:" or '
                         f'"{fqn}:" with "{_KEY}:" under it; a key without a namespace is '
                         f'the node in the root namespace), top-level keys: '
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


def load_config(path: Union[str, Path],
                node_name: Optional[str] = None) -> AllocatorConfig:
    """
    Read and validate a wheel configuration from a ROS 2 parameter file.

    :param path: the parameter file
    :param node_name: fully qualified name of the node whose sections to read (None: the
        file's own node, :func:`default_node_name`)
    :return: the validated configuration (defaults for every parameter the file leaves out)
    :raises ValueError: as :func:`load_params_file`, or ``'<path>: invalid configuration:
        ...'`` with every reason the values are wrong
    """
    values = load_params_file(path, node_name)
    try:
        return config_from_parameters(values)
    except ValueError as exc:
        raise ValueError(f'{Path(path)}: {exc}') from None
