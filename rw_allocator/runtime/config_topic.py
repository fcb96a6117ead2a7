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
The text of ``~/config``: the effective configuration as YAML, and back (pure, no ROS).

The node publishes it (transient local) at activation and on every accepted parameter change;
``record`` keeps it in the bag and ``replay`` rebuilds the configuration from it::

    node: /sc1/allocator_node
    config_id: 3f2a9c0e71b4
    parameters:
      wheel_names: [rw1, rw2, rw3, rw4]
      symmetric.count: 6
      ...

``parameters`` holds every parameter of the table by its full dotted name, as
:meth:`~rw_allocator.config.config.AllocatorConfig.parameters` gives it (floats written so
that they read back bit for bit); ``config_id`` lets a reader check the text was not edited
into another wheel configuration.
"""

from __future__ import annotations

from typing import Any, Tuple

# Google import order without application-import-names (as ament_flake8 runs it): one
# third-party group in alphabetical order, so rw_allocator sorts before yaml.
from rw_allocator.config.bounded_yaml import load_bounded, YamlBounds, YamlSyntaxError
from rw_allocator.config.config import AllocatorConfig, config_from_parameters
import yaml

#: The top-level keys of the document, in order.
KEYS = ('node', 'config_id', 'parameters')

#: How much YAML a ``~/config`` text may hold: a node's configuration is a few kB and three
#: levels deep (a 64-wheel one under 64 kB and 3,000 nodes); anchors and aliases are refused.
CONFIG_BOUNDS = YamlBounds(max_bytes=256 * 1024, max_depth=8, max_nodes=8192)


def _plain(value: Any) -> Any:
    """Return a parameter value as YAML can write it (tuples as lists)."""
    return list(value) if isinstance(value, tuple) else value


def config_yaml(config: AllocatorConfig, node_name: str) -> str:
    """
    Write a configuration as the ``~/config`` YAML text.

    :param config: the configuration in force
    :param node_name: the node's fully qualified name, e.g. ``/sc1/allocator_node``
    :return: the YAML document (``node``, ``config_id``, ``parameters``)
    """
    doc = {'node': node_name, 'config_id': config.config_id,
           'parameters': {name: _plain(v) for name, v in config.parameters().items()}}
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=1 << 16)


def config_from_yaml(text: str) -> Tuple[AllocatorConfig, str]:
    """
    Read a ``~/config`` YAML text back into the configuration and the node's name.

    Top-level keys other than :data:`KEYS` are ignored (a later version may add some: an
    older replay still reads its bags); the three keys are required.

    :param text: the document :func:`config_yaml` wrote
    :return: (the validated configuration, the node's fully qualified name)
    :raises ValueError: ``'~/config: ...'`` on one line when the text is beyond
        :data:`CONFIG_BOUNDS` (size, depth, node count, an anchor or alias) or not YAML, not
        such a document, its parameters are not a valid configuration, or its ``config_id``
        is not theirs
    """
    try:
        doc = load_bounded(text, '~/config', CONFIG_BOUNDS)
    except YamlSyntaxError as exc:
        raise ValueError(f'~/config: not YAML: {exc.detail}') from None
    if not isinstance(doc, dict) or not set(KEYS) <= set(doc):
        got = sorted(map(str, doc)) if isinstance(doc, dict) else type(doc).__name__
        raise ValueError(f'~/config: expected a mapping with keys {list(KEYS)}, got {got}')
    params = doc['parameters']
    if not isinstance(params, dict):
        raise ValueError(f'~/config: parameters must be a mapping of names to values, got '
                         f'{type(params).__name__}')
    try:
        config = config_from_parameters(params)
    except ValueError as exc:
        raise ValueError(f'~/config: {exc}') from None
    if str(doc['config_id']) != config.config_id:
        raise ValueError(f'~/config: config_id {doc["config_id"]} does not match its '
                         f'parameters (config_id {config.config_id})')
    return config, str(doc['node'])
