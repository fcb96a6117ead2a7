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

"""The ``~/config`` YAML: every parameter and the config id, read back exactly."""

import numpy as np
import pytest
from rw_allocator.config.config import config_from_parameters
from rw_allocator.config.table import PARAMETERS
from rw_allocator.runtime.config_topic import config_from_yaml, config_yaml
import yaml


@pytest.mark.parametrize('params', [
    {},                                                         # the defaults
    {'symmetric.count': 4, 'max_torque': [0.1 / 3.0], 'wheel_names': ['a', 'b', 'c', 'd'],
     'enabled': [True, False, True, True], 'blend_k': 1.0 / 7.0, 'allocation_law': 'blend'},
    {'wheel_axes': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.1, 0.2, 0.3],
     'max_momentum': [1.0, 2.0, 3.0, 4.000000000000001], 'wheel_assembly': 'rwa: "b"',
     'frame_id': 'sc1/body', 'state_file': '/tmp/x y.yaml'},   # quoting, float last bits
    # limits, friction, control axes, speed targets and health travel too
    {'power_limit': [1.0 / 3.0], 'max_speed': [600.0], 'min_torque': [0.001],
     'friction.coulomb': [0.002], 'friction.static': [0.003], 'friction.stribeck_speed': [0.5],
     'friction.viscous': [1e-5], 'friction.feedforward': True, 'control_axes': [0.0, 0.6, 0.8],
     'wheel_speed_targets': [10.0, -20.0, 30.0, -40.0, 50.0, -60.0],
     'health.mode': 'disable', 'health.persistence': 2.5},
])
def test_the_yaml_reads_back_to_the_same_configuration(params):
    cfg = config_from_parameters(params)
    text = config_yaml(cfg, '/sc1/allocator_node')
    doc = yaml.safe_load(text)
    assert list(doc) == ['node', 'config_id', 'parameters']
    assert doc['node'] == '/sc1/allocator_node' and doc['config_id'] == cfg.config_id
    assert list(doc['parameters']) == [p.name for p in PARAMETERS]   # every one, by full name
    back, node = config_from_yaml(text)
    assert node == '/sc1/allocator_node'
    assert back == cfg and back.config_id == cfg.config_id
    np.testing.assert_array_equal(back.h_max, cfg.h_max)              # bit for bit


def test_an_edited_text_is_refused():
    text = config_yaml(config_from_parameters({}), '/allocator_node')
    doc = yaml.safe_load(text)
    doc['parameters']['symmetric.count'] = 4                  # other wheels, same id
    with pytest.raises(ValueError, match=r'~/config: config_id \w+ does not match its '
                                         r'parameters \(config_id \w+\)'):
        config_from_yaml(yaml.safe_dump(doc))
    doc['parameters']['symmetric.count'] = 2
    with pytest.raises(ValueError, match='~/config: invalid configuration: symmetric.count'):
        config_from_yaml(yaml.safe_dump(doc))
    with pytest.raises(ValueError, match=r"~/config: expected a mapping with keys \['node', "):
        config_from_yaml('node: /x\n')
    with pytest.raises(ValueError, match='~/config: not YAML'):
        config_from_yaml('node: [')


def test_a_text_without_the_newer_parameters_takes_their_defaults():
    # a bag recorded before a parameter existed still replays
    cfg = config_from_parameters({})
    doc = yaml.safe_load(config_yaml(cfg, '/allocator_node'))
    del doc['parameters']['wheel_assembly']
    back, _ = config_from_yaml(yaml.safe_dump(doc))
    assert back.wheel_assembly == 'reaction_wheel_assembly' and back == cfg


def test_unknown_top_level_keys_are_ignored_but_the_config_id_is_still_checked():
    # an extra key is not refused: a field a later version adds must not break the replay of
    # its bags by an older one
    cfg = config_from_parameters({'symmetric.count': 4})
    doc = yaml.safe_load(config_yaml(cfg, '/sc1/allocator_node'))
    doc['schema'] = 2
    doc['stamp'] = {'sec': 1, 'nanosec': 0}
    back, node = config_from_yaml(yaml.safe_dump(doc))
    assert back == cfg and node == '/sc1/allocator_node'
    doc['config_id'] = '000000000000'
    with pytest.raises(ValueError, match='~/config: config_id 000000000000 does not match'):
        config_from_yaml(yaml.safe_dump(doc))
    del doc['config_id']
    with pytest.raises(ValueError, match=r"expected a mapping with keys \['node', 'config_id', "
                                         r"'parameters'\], got \['node', 'parameters', "):
        config_from_yaml(yaml.safe_dump(doc))
