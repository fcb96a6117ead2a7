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

"""The rw-allocator command on arrays the package refuses or handles at its numerical limits."""

import json

import numpy as np
import pytest
from rw_allocator.tools.cli.main import main


def _yaml_list(values):
    """Format numbers as a YAML flow list of floats (YAML 1.1 needs '1.0e+200', not '1e200')."""
    return '[' + ', '.join(f'{float(x):.17e}' for x in values) + ']'


def write_params(tmp_path, **params):
    """Write a ROS 2 parameter file for allocator_node and return its path."""
    lines = ['allocator_node:', '  ros__parameters:']
    lines += [f'    {k}: {_yaml_list(v)}' for k, v in params.items()]
    path = tmp_path / 'params.yaml'
    path.write_text('\n'.join(lines) + '\n')
    return str(path)


@pytest.mark.parametrize('params, match', [
    # a pair 7.7e-9 rad apart: a clear error, not an IndexError ("internal error")
    ({'wheel_axes': [1, 2, 3, 1.00000003, 2, 3, 1, 0, 0, 0, 1, 0, 0, 0, 1]},
     'at least 1e-06 rad apart'),
    # limits beyond the representable range
    ({'max_torque': [1e200]}, 'must be in [1e-100, 1e+100] [N m]'),
    ({'max_momentum': [1e-120]}, 'must be in [1e-100, 1e+100] [N m s]'),
])
def test_envelope_of_a_refused_array_is_a_one_line_error(tmp_path, capsys, params, match):
    rc = main(['envelope', write_params(tmp_path, **params)])
    out, err = capsys.readouterr()
    assert rc == 2, err
    assert out == ''
    assert len(err.strip().splitlines()) == 1 and 'internal error' not in err
    assert match in err


def _envelope_json(tmp_path, capsys, kind, **params):
    """Run ``rw-allocator envelope --json`` on a parameter file; return the parsed document."""
    folder = tmp_path / ('run%d' % len(list(tmp_path.iterdir())))
    folder.mkdir()
    rc = main(['envelope', write_params(folder, **params), '--kind', kind, '--json'])
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out)


@pytest.mark.parametrize('name, kind, value, default', [
    ('max_torque', 'torque', 1e-10, 0.2),       # no absolute floor (an AttributeError)
    ('max_momentum', 'momentum', 1e90, 4.0),    # large but representable
])
def test_envelope_of_tiny_and_huge_limits(tmp_path, capsys, name, kind, value, default):
    ref = _envelope_json(tmp_path, capsys, kind, **{name: [default]})
    doc = _envelope_json(tmp_path, capsys, kind, **{name: [value]})
    s = value / default
    # the same envelope, its capacities and vertices x the limit; in units of the limit equal
    assert doc['unit_limit'] == value
    assert (doc['rank'], doc['facet_count'], doc['vertex_count'], doc['structure']) == (
        ref['rank'], ref['facet_count'], ref['vertex_count'], ref['structure'])
    assert doc['min_capacity'] == pytest.approx(s * ref['min_capacity'], rel=1e-12)
    assert doc['min_capacity_limits'] == pytest.approx(ref['min_capacity_limits'], rel=1e-12)
    assert doc['l2']['min_capacity'] == pytest.approx(s * ref['l2']['min_capacity'], rel=1e-12)
    np.testing.assert_allclose(np.abs(doc['vertices']).max(), s * np.abs(ref['vertices']).max(),
                               rtol=1e-12)
    for f, g in zip(doc['facets'], ref['facets']):
        assert f['wheels'] == g['wheels']
        assert f['distance'] == pytest.approx(s * g['distance'], rel=1e-12)
