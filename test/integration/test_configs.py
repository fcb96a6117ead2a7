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
The shipped configs apply under any namespace and name.

Every file is keyed ``/**:``; the aggregator example groups two spacecraft by the status
names their allocators give.
"""

from pathlib import Path

import pytest
from rw_allocator.config.params_file import load_params_file
from rw_allocator.runtime.status import diagnostic_name
import yaml

CONFIG = Path(__file__).resolve().parents[2] / 'config'
AGGREGATOR = CONFIG / 'diagnostic_aggregator.yaml'
ALLOCATOR_CONFIGS = sorted(p.name for p in CONFIG.glob('*.yaml') if p != AGGREGATOR)


def test_the_allocator_configs_are_all_there():
    assert ALLOCATOR_CONFIGS == ['five_wheel.yaml', 'four_pyramid.yaml', 'jwst_six_wheel.yaml',
                                 'six_wheel.yaml', 'six_wheel_real_wheels.yaml',
                                 'three_orthogonal.yaml']


def test_the_real_wheels_config_sets_the_limits_friction_and_health_it_documents():
    from rw_allocator.config.params_file import load_config
    cfg = load_config(CONFIG / 'six_wheel_real_wheels.yaml')
    assert cfg.wheel_limits.power_limit.tolist() == [15.0] * 6
    assert cfg.wheel_limits.max_speed.tolist() == [190.0] * 6
    assert cfg.friction.coulomb.tolist() == [0.001] * 6 and cfg.friction_feedforward
    assert cfg.health_settings().mode == 'report'
    # its static array is the default one: only the limits at a wheel state differ
    default = load_config(CONFIG / 'six_wheel.yaml')
    assert cfg.array() == default.array()


@pytest.mark.parametrize('name', ALLOCATOR_CONFIGS + [AGGREGATOR.name])
def test_every_shipped_config_is_keyed_for_any_namespace(name):
    # a file keyed `allocator_node:` was silently ignored under -r __ns:=/sc1
    text = (CONFIG / name).read_text(encoding='utf-8')
    assert list(yaml.safe_load(text)) == ['/**']
    assert text.count('\n#') >= 2 and '  # ' in text, 'the comments are kept'


@pytest.mark.parametrize('name', ALLOCATOR_CONFIGS)
@pytest.mark.parametrize('node', ['allocator_node', '/sc1/allocator_node', '/sc2/rwa'])
def test_allocator_configs_apply_to_any_node_name(name, node):
    assert load_params_file(CONFIG / name, node) == load_params_file(CONFIG / name)
    assert load_params_file(CONFIG / name, node)


def _analyzers(tree: dict, path: str = ''):
    """Yield (full path, analyzer) of every GenericAnalyzer of an aggregator tree."""
    for key, value in tree.items():
        if isinstance(value, dict) and 'type' in value:
            sub = f'{path}/{value["path"]}'
            if value['type'] == 'diagnostic_aggregator/AnalyzerGroup':
                yield from _analyzers(value['analyzers'], sub)
            else:
                assert value['type'] == 'diagnostic_aggregator/GenericAnalyzer', key
                yield sub, value


def test_aggregator_example_groups_two_spacecraft_by_status_name():
    params = yaml.safe_load(AGGREGATOR.read_text(encoding='utf-8'))['/**']['ros__parameters']
    groups = dict(_analyzers(params, params['path']))
    assert sorted(groups) == ['Spacecraft/SC1/Attitude control',
                              'Spacecraft/SC2/Attitude control']
    # the names the allocators in /sc1 and /sc2 give their status, one group each
    for sc in ('sc1', 'sc2'):
        analyzer = groups[f'Spacecraft/{sc.upper()}/Attitude control']
        assert analyzer['expected'] == [diagnostic_name(f'/{sc}/allocator_node')]
        assert analyzer['timeout'] > 0
