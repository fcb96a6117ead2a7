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
Where a replay's configuration comes from: the bag's ``~/config``, or a given one.

:func:`read_bag_config` finds what the node published on ``~/config``;
:func:`load_replay_config` reads a parameters file (or the defaults) with ``--law`` and
``--blend-k`` on top; :func:`choose_config` decides between the two for a bag.
"""

from __future__ import annotations

from dataclasses import dataclass
import os
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Tuple

from rw_allocator.bag.base import BagError, normalize_namespace, normalize_topic
from rw_allocator.bag.messages import deserialize, MessageError
from rw_allocator.bag.replay_outputs import relative_topic
from rw_allocator.bag.storage import iter_messages, open_bag
from rw_allocator.config.config import AllocatorConfig, config_from_parameters
from rw_allocator.runtime import topics
from rw_allocator.runtime.allocator_runtime import NODE_NAME
from rw_allocator.runtime.config_topic import config_from_yaml
from rw_allocator.runtime.topics import STRING


@dataclass(frozen=True)
class BagConfig:
    """The configuration a node published on ``~/config``, as recorded in a bag."""

    config: AllocatorConfig     #: the configuration
    node_name: str              #: the node's fully qualified name
    topic: str                  #: the bag topic it came from
    t_ns: int                   #: its log time [ns]


def config_topics(conns: Iterable[Any], ns: str) -> List[Any]:
    """
    Find the ``<ns>/<node>/config`` connections (std_msgs/String) of a bag.

    :param conns: the bag's connections
    :param ns: the node namespace (normalized, ``''`` for the root)
    :return: the connections, in bag order
    """
    out = []
    for c in conns:
        rel = relative_topic(normalize_topic(c.topic), ns).split('/')
        if c.msgtype == STRING and len(rel) == 2 and rel[0] and rel[1] == topics.CONFIG:
            out.append(c)
    return out


def read_bag_config(input_path: os.PathLike, namespace: str = '') -> Optional[BagConfig]:
    """
    Read the first configuration a node of the namespace published on ``~/config`` in a bag.

    :param input_path: the bag
    :param namespace: the node namespace in the bag
    :return: the configuration, or None when the bag has no ``<ns>/<node>/config``
    :raises BagError: the bag cannot be read, its first config does not parse (or is not a
        valid configuration), or several nodes of the namespace published one
    """
    ns = normalize_namespace(namespace)
    reader = open_bag(input_path)
    try:
        conns = config_topics(reader.connections, ns)
        names = sorted({normalize_topic(c.topic) for c in conns})
        if not names:
            return None
        if len(names) > 1:
            raise BagError(f'{input_path} has the configurations of several nodes '
                           f'({", ".join(names)}): replay one with --params-file')
        for c, t, raw in iter_messages(reader, conns):
            try:
                cfg, node = config_from_yaml(deserialize(raw, STRING).data)
            except (MessageError, ValueError) as exc:
                raise BagError(f'{input_path}: the first message on {names[0]} is not a '
                               f'configuration: {exc}') from None
            return BagConfig(cfg, node, names[0], t)
    finally:
        reader.close()
    return None


def choose_config(src: Path, ns: str, given: Optional[AllocatorConfig],
                  ignore_bag_config: bool) -> Tuple[AllocatorConfig, str, str]:
    """Pick the replay's configuration: (config, node name, where it came from)."""
    bag = read_bag_config(src, ns)
    default_node = f'{ns}/{NODE_NAME}'
    if given is None:
        if bag is None:
            raise BagError(f'{src} has no {ns}/<node>/{topics.CONFIG} (recorded without the '
                           f"node's configuration): pass --params-file")
        return bag.config, bag.node_name, f'{bag.topic} of the bag'
    if bag is None or ignore_bag_config:
        return given, bag.node_name if bag is not None else default_node, 'given'
    if bag.config.config_id != given.config_id:
        raise BagError(f'{src} was recorded with config_id {bag.config.config_id} '
                       f'({bag.topic}), the given configuration has config_id '
                       f'{given.config_id}: not replaying (leave out --params-file to use the '
                       f"bag's, or pass --ignore-bag-config)")
    return given, bag.node_name, 'given'


def _overrides(law: Optional[str], blend_k: Optional[float]) -> Dict[str, Any]:
    """Return the parameters ``--law`` and ``--k`` set."""
    values: Dict[str, Any] = {}
    if law is not None:
        values['allocation_law'] = law
    if blend_k is not None:
        values['blend_k'] = float(blend_k)
    return values


def load_replay_config(params_file: Optional[os.PathLike] = None, law: Optional[str] = None,
                       blend_k: Optional[float] = None, node_name: Optional[str] = None,
                       input_path: Optional[os.PathLike] = None,
                       namespace: str = '') -> AllocatorConfig:
    """
    Build the configuration of a replay: a parameter file with optional overrides.

    The file's sections are those of ``node_name``; without one, of the node that recorded
    ``input_path`` (the name on its ``~/config``, so a file keyed ``/sc1/allocator_node``
    applies to a bag of that node); without either, the file's own node
    (:func:`~rw_allocator.config.params_file.default_node_name`).

    :param params_file: ROS 2 parameter file of the node (default: the parameter defaults)
    :param law: ``allocation_law`` override
    :param blend_k: ``blend_k`` override
    :param node_name: fully qualified node name whose sections apply (``--node``)
    :param input_path: the bag to replay (its ``~/config`` names the node)
    :param namespace: the node namespace in that bag
    :return: the configuration
    :raises ValueError: as ``load_params_file`` / ``config_from_parameters``
    :raises BagError: the bag's configuration cannot be read
    """
    from rw_allocator.config.params_file import load_params_file
    if params_file is not None and node_name is None and input_path is not None:
        bag = read_bag_config(input_path, namespace)
        node_name = None if bag is None else bag.node_name
    values: Dict[str, Any] = ({} if params_file is None
                              else load_params_file(params_file, node_name))
    values.update(_overrides(law, blend_k))
    try:
        return config_from_parameters(values)
    except ValueError as exc:
        where = f'{params_file}: ' if params_file is not None else ''
        raise ValueError(f'{where}{exc}') from None


def with_overrides(config: AllocatorConfig, law: Optional[str] = None,
                   blend_k: Optional[float] = None) -> AllocatorConfig:
    """
    Change the law or the blend factor of a configuration (e.g. the bag's).

    :param config: the configuration
    :param law: ``allocation_law`` override
    :param blend_k: ``blend_k`` override
    :return: the changed configuration (the same ``config_id``: the wheels stay)
    :raises ValueError: the change is not a valid configuration
    """
    return config_from_parameters({**config.parameters(), **_overrides(law, blend_k)})
