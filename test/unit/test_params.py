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

"""The parameter table, whole-configuration validation and the ROS 2 parameter files."""

import array
import dataclasses
import math
from pathlib import Path
import re
from types import SimpleNamespace

import numpy as np
import pytest
from rw_allocator.allocation.envelope import Envelope
from rw_allocator.config.config import (AllocatorConfig, config_from_parameters,
                                        geometry_given, GEOMETRY_PARAMETERS, NO_GEOMETRY)
from rw_allocator.config.params_file import (default_node_name, load_config, load_params_file,
                                             section_applies)
from rw_allocator.config.table import (
    defaults, parameter_table_markdown, PARAMETERS, PARAMETERS_BY_NAME, ParamSpec, TYPES)
from rw_allocator.control.step import StepSettings
from rw_allocator.runtime.allocator_runtime import AllocatorRuntime, build_step
import yaml

ROOT = Path(__file__).resolve().parents[2]
CONFIG = ROOT / 'config'
INVALID = ROOT / 'test' / 'data' / 'invalid_example.yaml'

ETA = math.asin(1.0 / math.sqrt(3.0))       # the paper's 35.26 deg
S, C = math.sin(ETA), math.cos(ETA)
S30, C30 = math.sin(math.radians(30.0)), math.cos(math.radians(30.0))


def reasons_of(exc: pytest.ExceptionInfo) -> list:
    """Split a gathered configuration error into its reasons."""
    text = str(exc.value)
    assert text.count('invalid configuration: ') == 1, text
    return text.split('invalid configuration: ', 1)[1].split('; ')


def write_params(tmp_path: Path, body: str, name: str = 'params.yaml') -> Path:
    """Write a parameter file and return its path."""
    p = tmp_path / name
    p.write_text(body, encoding='utf-8')
    return p


# ---------------------------------------------------------------------- the table
def test_table_has_the_specified_names_types_and_defaults():
    expected = {
        'wheel_names': ('string[]', ()),
        'wheel_axes': ('double[]', ()),
        'symmetric.count': ('integer', 6),
        'symmetric.elevation_deg': ('double', 35.26438968),
        'symmetric.axis': ('string', 'x'),
        'max_torque': ('double[]', (0.2,)),
        'max_momentum': ('double[]', (4.0,)),
        'wheel_inertia': ('double[]', (0.02,)),
        'enabled': ('bool[]', ()),
        'allocation_law': ('string', 'linf'),
        'blend_k': ('double', 0.0),
        'null_space.gain': ('double', 0.5),
        'null_space.min_speed_separation': ('double', 0.0),
        'null_space.zero_speed_band': ('double', 0.0),
        'null_space.zero_band_mode': ('string', 'avoid'),
        'momentum_torque': ('string', 'derivative'),
        'tach_timeout': ('double', 0.5),
        'margin_warn': ('double', 0.1),
        'control_rate_hz': ('double', 50.0),
        'feedforward_timeout': ('double', 0.5),
        'stamp_tolerance': ('double', 0.1),
        'diagnostics_rate_hz': ('double', 5.0),
        'qos.tach_deadline': ('bool', False),
        'qos.reliability': ('string', 'reliable'),
        'qos.depth': ('integer', 10),
        'qos.tach_reliability': ('string', 'best_effort'),     # sensor-data tach
        'wheel_assembly': ('string', 'reaction_wheel_assembly'),
        'frame_id': ('string', 'body'),
        'state_file': ('string', ''),
    }
    for name, (typ, default) in expected.items():
        spec = PARAMETERS_BY_NAME[name]
        assert (spec.type, spec.default) == (typ, default), name
    assert len({p.name for p in PARAMETERS}) == len(PARAMETERS)
    assert all(p.type in TYPES for p in PARAMETERS)
    # only the QoS settings, the names of things, the state file, the lock and the input
    # options are fixed once it runs
    assert {p.name for p in PARAMETERS if p.read_only} == {
        'qos.reliability', 'qos.depth', 'qos.tach_deadline', 'qos.tach_reliability',
        'wheel_assembly', 'frame_id', 'state_file', 'lock', 'wheel_enabled_topic',
        'reset_counters_service'}
    assert math.isclose(PARAMETERS_BY_NAME['symmetric.elevation_deg'].default,
                        math.degrees(ETA), abs_tol=1e-8)


@pytest.mark.parametrize('name, unit, text', [
    ('max_torque', 'N m', '[1e-100, 1e+100]'),              # representable range, per element
    ('max_momentum', 'N m s', '[1e-100, 1e+100]'),
    ('wheel_inertia', 'kg m^2', '[1e-100, 1e+100]'),
    ('symmetric.elevation_deg', 'deg', '(-90, 90)'),        # open interval
    ('blend_k', '', '[0, 1]'),                              # closed interval
    ('null_space.gain', '1/s', '[0, 1000]'),
    ('null_space.min_speed_separation', 'rad/s', '[0, 10000]'),
    ('null_space.zero_speed_band', 'rad/s', '[0, 10000]'),
    ('tach_timeout', 's', '(0, 60]'),                      # every timeout bounded
    ('feedforward_timeout', 's', '(0, 60]'),
    ('stamp_tolerance', 's', '[0, 60]'),
    ('margin_warn', '', '[0, 1]'),
    ('control_rate_hz', 'Hz', '[0.01, 1000]'),              # every rate bounded
    ('diagnostics_rate_hz', 'Hz', '[0.01, 100]'),
    ('qos.depth', '', '[1, 1000]'),
    ('symmetric.count', '', '[3, 32]'),
    ('allocation_law', '', "'linf' | 'l2' | 'blend'"),      # choices
    ('symmetric.axis', '', "'x' | 'y' | 'z'"),
    ('qos.reliability', '', "'reliable' | 'best_effort'"),
    ('qos.tach_reliability', '', "'reliable' | 'best_effort'"),
    ('null_space.zero_band_mode', '', "'avoid' | 'cross'"),
    ('momentum_torque', '', "'derivative' | 'none'"),
])
def test_units_and_ranges(name, unit, text):
    spec = PARAMETERS_BY_NAME[name]
    assert spec.unit == unit
    assert spec.range_text() == text
    if unit:
        assert f' Unit: {unit}.' in spec.ros_description()


@pytest.mark.parametrize('spec', PARAMETERS, ids=lambda p: p.name)
def test_ros_descriptions_append_unit_and_range_once_as_sentences(spec):
    # never 'Number of wheels ... (used when wheel_axes is empty)., range >= 3'
    text = spec.ros_description()
    assert '.,' not in text and not text.endswith('..') and text.endswith('.')
    assert text.startswith(spec.description)
    rng = spec.range_text()
    assert text.count(' Range: ') == (1 if rng else 0)
    if rng:
        assert text.endswith(f' Range: {rng}' + (' per element.' if spec.is_array else '.'))
    assert text.count(' Unit: ') == (1 if spec.unit else 0)


def test_declared_ros_ranges_only_where_both_bounds_are_finite():
    # "> 0" parameters get no [0, 1.8e308] sliders in rqt_reconfigure
    declared = {p.name: p.ros_range() for p in PARAMETERS if p.ros_range() is not None}
    assert declared == {
        'symmetric.count': (3, 32), 'symmetric.elevation_deg': (-90.0, 90.0),
        'blend_k': (0.0, 1.0), 'null_space.gain': (0.0, 1000.0),
        'null_space.min_speed_separation': (0.0, 1e4), 'null_space.zero_speed_band': (0.0, 1e4),
        'momentum_limit_margin': (0.0, 0.5), 'tach_timeout': (0.0, 60.0),
        'speed_plausibility': (1.0, 1e6), 'margin_warn': (0.0, 1.0),
        'control_rate_hz': (0.01, 1000.0),
        'feedforward_timeout': (0.0, 60.0), 'stamp_tolerance': (0.0, 60.0),
        'diagnostics_rate_hz': (0.01, 100.0), 'status_rate_hz': (0.0, 1000.0),
        'qos.depth': (1, 1000), 'health.loss_threshold': (0.0, 1.0),
        'health.persistence': (0.0, 60.0), 'health.filter_time': (0.0, 60.0),
        'health.min_excitation': (0.0, 1.0)}
    open_ended = ParamSpec('x', 'double', 1.0, 's', 'An open-ended one.', min=0.0,
                           exclusive_min=True)
    assert open_ended.ros_range() is None and open_ended.range_text() == '> 0'
    assert ParamSpec('y', 'double[]', (1.0,), '', 'Per element.', min=0.0,
                     max=1.0).ros_range() is None


def test_the_parameter_table_documents_every_parameter_once():
    # every declared parameter has one row in the documented table (docs/parameters.md)
    table = parameter_table_markdown()
    for p in PARAMETERS:
        assert table.count(f'| `{p.name}` |') == 1, p.name
    assert '`momentum_limit_margin`' in table and '`qos.tach_reliability`' in table


def test_geometry_parameters_and_the_no_geometry_refusal():
    assert set(GEOMETRY_PARAMETERS) <= set(PARAMETERS_BY_NAME)
    assert geometry_given(['max_torque', 'symmetric.count'])
    assert geometry_given(['wheel_axes'])
    assert not geometry_given(['max_torque', 'wheel_names', 'enabled', 'use_sim_time'])
    # the shape of a symmetric array does not say there is one (a mis-keyed file and
    # -p symmetric.axis:=z would fly the default six wheels)
    assert not geometry_given(['symmetric.axis', 'symmetric.elevation_deg', 'max_torque'])
    assert NO_GEOMETRY.startswith('no wheel geometry given (wheel_axes or symmetric.count):')
    assert '/**:' in NO_GEOMETRY and '\n' not in NO_GEOMETRY


def test_ros_type_names():
    assert PARAMETERS_BY_NAME['wheel_axes'].ros_type == 'PARAMETER_DOUBLE_ARRAY'
    assert PARAMETERS_BY_NAME['enabled'].ros_type == 'PARAMETER_BOOL_ARRAY'
    assert PARAMETERS_BY_NAME['qos.depth'].ros_type == 'PARAMETER_INTEGER'


def test_a_wrong_declaration_is_refused():
    with pytest.raises(ValueError, match='type must be one of'):
        ParamSpec('x', 'float', 1.0, '', 'wrong type name')
    with pytest.raises(ValueError, match='invalid default'):
        ParamSpec('x', 'double', -1.0, '', 'default out of range', min=0.0)


def test_markdown_table_lists_every_parameter():
    md = parameter_table_markdown()
    lines = md.strip().splitlines()
    assert lines[0] == '| name | type | unit | default | range | read-only | description |'
    assert len(lines) == 2 + len(PARAMETERS)
    for spec in PARAMETERS:
        row = next(line for line in lines if line.startswith(f'| `{spec.name}` |'))
        assert row.count(' | ') == 6, row          # '|' inside a cell is escaped
        assert ('| yes |' in row) == spec.read_only
    assert "'linf' \\| 'l2' \\| 'blend'" in md


# ---------------------------------------------------------------------- valid values
def test_defaults_are_valid_six_wheel_array():
    cfg = config_from_parameters({})
    assert cfg.n == 6 and cfg.wheel_names == tuple(f'rw{k}' for k in range(1, 7))
    assert cfg.array().rank == 3 and cfg.active_rank == 3 and cfg.lost_axes.shape == (0, 3)
    assert cfg.warnings == ()
    np.testing.assert_allclose(cfg.h_max, 4.0)
    np.testing.assert_allclose(cfg.tau_max, 0.2)
    np.testing.assert_allclose(cfg.inertia, 0.02)
    assert cfg.enabled.all() and cfg.law == 'linf'
    assert cfg.qos_reliability == 'reliable' and cfg.qos_depth == 10
    # paper Eq. 34 columns, independent of the code under test
    az = np.radians(60.0 * np.arange(6))
    axes = np.column_stack([np.full(6, S), C * np.sin(az), C * np.cos(az)])
    np.testing.assert_allclose(cfg.axes, axes, atol=1e-9)
    # paper Sec. IV.C: d13 = 8/3 wheel limits at 35.26 deg
    env = Envelope(cfg.active_array(), 'momentum')
    assert env.min_capacity == pytest.approx(8.0 / 3.0 * 4.0, rel=1e-9)
    assert dict(cfg.parameters()) == {**defaults(), **cfg.parameters()}


def test_config_is_a_frozen_snapshot():
    cfg = config_from_parameters({})
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.law = 'l2'
    for arr in (cfg.axes, cfg.h_max, cfg.tau_max, cfg.inertia, cfg.enabled):
        with pytest.raises(ValueError):
            arr[0] = 0
    with pytest.raises(TypeError):
        cfg.parameters()['blend_k'] = 1.0
    # the wheel arrays are built once: their envelopes and allocators are cached with them
    assert cfg.array() is cfg.array() and cfg.active_array() is cfg.array()
    assert config_from_parameters({}) == cfg
    assert hash(config_from_parameters({})) == hash(cfg)
    assert config_from_parameters({'blend_k': 0.5}) != cfg


def test_config_id_covers_the_wheel_configuration_only():
    base = config_from_parameters({})
    assert re.fullmatch(r'[0-9a-f]{12}', base.config_id)
    assert config_from_parameters({}).config_id == base.config_id
    # same geometry, limits and enabled flags: same id, whatever the law or the loop settings
    assert config_from_parameters({'allocation_law': 'l2', 'control_rate_hz': 10.0,
                                   'max_torque': [0.2] * 6}).config_id == base.config_id
    for change in ({'enabled': [True] * 5 + [False]},         # a failed wheel
                   {'max_momentum': [5.0]},                   # a limit
                   {'symmetric.elevation_deg': 30.0},         # the geometry
                   {'wheel_inertia': [0.03]}):
        assert config_from_parameters(change).config_id != base.config_id, change


@pytest.mark.parametrize('values, check', [
    # YAML integers where doubles are meant: [1, 0, 0] axes, integer limits and rates
    ({'wheel_axes': [1, 0, 0, 0, 1, 0, 0, 0, 1], 'max_torque': [1], 'control_rate_hz': 50},
     lambda c: c.n == 3 and c.tau_max.tolist() == [1.0, 1.0, 1.0]
     and isinstance(c.control_rate_hz, float)),
    # axes are normalized on input
    ({'wheel_axes': [2, 0, 0, 0, 3, 0, 0, 0, 0.5]},
     lambda c: np.allclose(c.axes, np.eye(3))),
    # rclpy hands array parameters over as array.array
    ({'wheel_axes': array.array('d', [1, 0, 0, 0, 1, 0, 0, 0, 1]),
      'enabled': [True, True, True], 'wheel_names': ['a', 'b', 'c']},
     lambda c: c.wheel_names == ('a', 'b', 'c')),
    # numpy arrays and numpy scalars too
    ({'wheel_axes': np.eye(3).ravel(), 'blend_k': np.float64(0.25), 'qos.depth': np.int64(3)},
     lambda c: c.blend_k == 0.25 and c.qos_depth == 3),
    # one limit per wheel
    ({'max_momentum': [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]},
     lambda c: c.h_max.tolist() == [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]),
    # explicit names, symmetric geometry
    ({'symmetric.count': 4, 'wheel_names': ['a', 'b', 'c', 'd']},
     lambda c: c.n == 4 and c.wheel_names == ('a', 'b', 'c', 'd')),
    # JWST: symmetry axis z, every spin axis 30 deg above the xy plane
    ({'symmetric.elevation_deg': 30, 'symmetric.axis': 'z'},
     lambda c: np.allclose(c.axes[:, 2], 0.5)),
    # the exact bounds of closed ranges are allowed
    ({'blend_k': 1.0, 'margin_warn': 0.0, 'null_space.gain': 0.0, 'qos.depth': 1},
     lambda c: c.blend_k == 1.0),
])
def test_valid_values(values, check):
    assert check(config_from_parameters(values))


def test_rank_deficient_enabled_subset_is_a_warning_not_an_error():
    # rw1 and rw4 of the six-wheel array are coplanar with the x axis: rank 2
    cfg = config_from_parameters({'enabled': [True, False, False, True, False, False]})
    assert cfg.active_indices == (0, 3) and cfg.active_rank == 2
    assert cfg.active_array().rank == 2 and cfg.active_array().names == ('rw1', 'rw4')
    assert cfg.array().rank == 3
    np.testing.assert_allclose(np.abs(cfg.lost_axes), [[0.0, 1.0, 0.0]], atol=1e-12)
    assert len(cfg.warnings) == 1 and 'rank 2' in cfg.warnings[0]
    one = config_from_parameters({'enabled': [False, False, True, False, False, False]})
    assert one.active_rank == 1 and one.lost_axes.shape == (2, 3)
    np.testing.assert_allclose(one.lost_axes @ one.axes[2], 0.0, atol=1e-12)
    # every wheel off: still a configuration (rank 0), with nothing to allocate over
    none = config_from_parameters({'enabled': [False] * 6})
    assert none.active_array() is None and none.active_rank == 0
    np.testing.assert_allclose(none.lost_axes, np.eye(3))
    assert none.warnings == ('no wheel is enabled: every command is unallocated',)
    assert build_step(none).lost_axes.shape == (3, 3)


def test_step_settings_and_allocation_step_follow_the_parameters():
    cfg = config_from_parameters({
        'allocation_law': 'blend', 'blend_k': 0.3, 'null_space.gain': 2.0,
        'null_space.min_speed_separation': 5.0, 'null_space.zero_speed_band': 10.0,
        'null_space.zero_band_mode': 'cross', 'tach_timeout': 0.2,
        'momentum_torque': 'none', 'wheel_inertia': [0.01, 0.02, 0.03, 0.04, 0.05, 0.06],
        'enabled': [True, True, True, True, True, False]})
    st = cfg.step_settings()
    assert (st.law, st.blend_k, st.null_gain, st.min_speed_separation, st.zero_speed_band,
            st.zero_band_mode, st.tach_timeout, st.momentum_torque) == (
        'blend', 0.3, 2.0, 5.0, 10.0, 'cross', 0.2, 'none')
    runtime = AllocatorRuntime(cfg)
    step = runtime.snapshot.step
    runtime.handle_torque(0, _torque((0.01, 0.0, 0.0)))
    runtime.handle_torque(1, _torque((0.0, 0.01, 0.0)))
    assert runtime.snapshot.step is step                  # built once per snapshot
    assert step.array is cfg.array() and step.settings == st
    np.testing.assert_allclose(step.inertia, cfg.inertia)
    assert step.enabled.tolist() == [True] * 5 + [False]
    # the null space of the enabled wheels: W N = 0, nothing on the disabled wheel
    N = step.null_space_basis()
    assert N.shape == (6, 2)
    np.testing.assert_allclose(cfg.array().W @ N, 0.0, atol=1e-12)
    np.testing.assert_allclose(N[5], 0.0)


def _torque(torque_B):
    """Return a Vector3Stamped stand-in with a zero stamp (plain data, field names of ROS)."""
    x, y, z = torque_B
    return SimpleNamespace(vector=SimpleNamespace(x=x, y=y, z=z),
                           header=SimpleNamespace(stamp=SimpleNamespace(sec=0, nanosec=0)))


#: A value for every step parameter that differs from its default (the table's default is
#: StepSettings' field default).
NON_DEFAULT_STEP = {
    'allocation_law': ('law', 'blend'), 'blend_k': ('blend_k', 0.3),
    'null_space.gain': ('null_gain', 2.0),
    'null_space.min_speed_separation': ('min_speed_separation', 5.0),
    'null_space.zero_speed_band': ('zero_speed_band', 10.0),
    'null_space.zero_band_mode': ('zero_band_mode', 'cross'),
    'momentum_limit_margin': ('momentum_limit_margin', 0.05),
    'tach_timeout': ('tach_timeout', 0.2), 'momentum_torque': ('momentum_torque', 'none'),
    'friction.feedforward': ('friction_feedforward', True),
}


def test_step_settings_maps_every_field_from_the_configuration():
    fields = {f.name: f.default for f in dataclasses.fields(StepSettings)}
    # every StepSettings field has a parameter here, and the table's default is the field's
    assert sorted(field for field, _ in NON_DEFAULT_STEP.values()) == sorted(fields)
    for name, (field, value) in NON_DEFAULT_STEP.items():
        assert PARAMETERS_BY_NAME[name].default == fields[field], name
        assert value != fields[field], name
    st = config_from_parameters({name: v for name, (_, v) in NON_DEFAULT_STEP.items()}
                                ).step_settings()
    for name, (field, value) in NON_DEFAULT_STEP.items():
        assert getattr(st, field) == value, (name, field)    # none left at its default
    assert config_from_parameters({}).step_settings() == StepSettings()


def test_typed_fields_carry_every_value_the_code_reads():
    cfg = config_from_parameters({
        'stamp_tolerance': 0.25, 'feedforward_timeout': 0.75, 'diagnostics_rate_hz': 2.0,
        'momentum_limit_margin': 0.01, 'qos.tach_deadline': True, 'symmetric.axis': 'z'})
    assert (cfg.stamp_tolerance, cfg.feedforward_timeout, cfg.diagnostics_rate_hz,
            cfg.momentum_limit_margin, cfg.qos_tach_deadline) == (0.25, 0.75, 2.0, 0.01, True)
    assert cfg.symmetric_axis == 'z'
    # explicit axes: there is no symmetry axis, whatever symmetric.axis says
    explicit = config_from_parameters({'wheel_axes': [1, 0, 0, 0, 1, 0, 0, 0, 1],
                                       'symmetric.axis': 'z'})
    assert explicit.symmetric_axis is None
    assert not hasattr(cfg, 'values') and not hasattr(cfg, 'allocation_step')
    # the table-named values, as given: an empty wheel_names stays empty (not rw1 .. rw6)
    assert cfg.parameters()['wheel_names'] == () and cfg.parameters()['max_torque'] == (0.2,)
    assert set(cfg.parameters()) == set(PARAMETERS_BY_NAME)


# ---------------------------------------------------------------------- invalid values
@pytest.mark.parametrize('values, pattern', [
    # wheel_axes: not 3 values per wheel
    ({'wheel_axes': [1, 0, 0, 0, 1, 0, 0, 0]},
     r'wheel_axes must have 3\*n values \(n >= 3\), got 8'),
    # wheel_axes: only two wheels
    ({'wheel_axes': [1, 0, 0, 0, 1, 0]}, r'wheel_axes must have 3\*n values \(n >= 3\), got 6'),
    # wheel_axes: a zero-length row
    ({'wheel_axes': [1, 0, 0, 0, 0, 0, 0, 0, 1]}, r'wheel_axes rows must have non-zero length'),
    # wheel_axes: all in the xy plane
    ({'wheel_axes': [1, 0, 0, 0, 1, 0, 1, 1, 0]}, r'wheel_axes must span 3-D \(rank 3\), got '
                                                  r'rank 2'),
    # wheel_axes: parallel axes
    ({'wheel_axes': [1, 0, 0, -2, 0, 0, 0, 0, 1, 0, 0, 3]}, r'must span 3-D.*got rank 2'),
    # wheel_axes: NaN
    ({'wheel_axes': [1, 0, 0, 0, 1, 0, 0, 0, math.nan]},
     r'wheel_axes must contain only finite numbers, element\(s\) \[8\]'),
    # wheel_axes: Inf
    ({'wheel_axes': [math.inf, 0, 0, 0, 1, 0, 0, 0, 1]}, r'wheel_axes must contain only finite'),
    # wheel_axes: a string
    ({'wheel_axes': '1 0 0 0 1 0 0 0 1'}, r'wheel_axes must be a list \(double\[\]\)'),
    # wheel_axes: a bool is not a number
    ({'wheel_axes': [True, 0, 0, 0, 1, 0, 0, 0, 1]}, r'wheel_axes must contain only finite'),
    # symmetric.count too small
    ({'symmetric.count': 2}, r'symmetric.count must be in \[3, 32\], got 2'),
    # symmetric.count: more wheels than a configuration may have
    ({'symmetric.count': 33}, r'symmetric.count must be in \[3, 32\], got 33'),
    # wheel_axes: more wheels than a configuration may have
    ({'wheel_axes': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0] * 11},
     r'wheel_axes must have at most 32 wheels \(96 values\), got 33'),
    # symmetric.count must be an integer, not 6.0
    ({'symmetric.count': 6.0}, r'symmetric.count must be an integer, got 6.0'),
    # elevation at the pole
    ({'symmetric.elevation_deg': 90.0}, r'symmetric.elevation_deg must be in \(-90, 90\) '
                                        r'\[deg\], got 90.0'),
    # elevation zero: coplanar axes
    ({'symmetric.elevation_deg': 0.0}, r'symmetric.elevation_deg must not be 0 .*rank 2'),
    # elevation NaN
    ({'symmetric.elevation_deg': math.nan}, r'symmetric.elevation_deg must be a finite number'),
    # unknown symmetry axis
    ({'symmetric.axis': 'w'}, r"symmetric.axis must be one of 'x', 'y', 'z', got 'w'"),
    # wheel_names: wrong count
    ({'wheel_names': ['a', 'b']}, r'wheel_names must have 0 or 6 values \(one per wheel\), '
                                  r'got 2'),
    # wheel_names: repeated
    ({'wheel_names': ['a', 'b', 'c', 'd', 'e', 'a']},
     r"wheel_names must be unique, repeated: \['a'\]"),
    # wheel_names: empty name
    ({'wheel_names': ['a', 'b', 'c', 'd', 'e', ' ']}, r'wheel_names must be non-empty'),
    # wheel_names: not strings
    ({'wheel_names': [1, 2, 3, 4, 5, 6]}, r'wheel_names must contain only strings'),
    # max_torque: neither 1 nor n values
    ({'max_torque': [0.1, 0.2]}, r'max_torque must have 1 or 6 values \(one per wheel\), got 2'),
    # max_torque: empty
    ({'max_torque': []}, r'max_torque must have 1 or 6 values \(one per wheel\), got 0'),
    # max_torque: zero
    ({'max_torque': [0.0]},
     r'max_torque elements must be in \[1e-100, 1e\+100\] \[N m\], element\(s\) \[0\]'),
    # max_momentum: negative for one wheel
    ({'max_momentum': [4, 4, -4, 4, 4, 4]},
     r'max_momentum elements must be in \[1e-100, 1e\+100\] \[N m s\], element\(s\) \[2\] '
     r'have \[-4\]'),
    # max_momentum: NaN
    ({'max_momentum': [math.nan]}, r'max_momentum must contain only finite numbers'),
    # max_momentum: a scalar instead of a list
    ({'max_momentum': 4.0}, r'max_momentum must be a list \(double\[\]\), got 4.0'),
    # wheel_inertia: Inf
    ({'wheel_inertia': [math.inf]}, r'wheel_inertia must contain only finite numbers'),
    # wheel_inertia: bool
    ({'wheel_inertia': [True]}, r'wheel_inertia must contain only finite numbers'),
    # enabled: wrong count
    ({'enabled': [True, False]}, r'enabled must have 0 or 6 values \(one per wheel\), got 2'),
    # enabled: 0/1 are not booleans
    ({'enabled': [1, 1, 1, 1, 1, 0]}, r'enabled must contain only true/false values'),
    # law: unknown
    ({'allocation_law': 'minimax'}, r"allocation_law must be one of 'linf', 'l2', 'blend', "
                                    r"got 'minimax'"),
    # blend_k: above 1
    ({'blend_k': 1.5}, r'blend_k must be in \[0, 1\], got 1.5'),
    # blend_k: a bool is not a number
    ({'blend_k': True}, r'blend_k must be a finite number, got True'),
    # blend_k: Inf
    ({'blend_k': math.inf}, r'blend_k must be a finite number, got inf'),
    # null-space gain negative
    ({'null_space.gain': -0.1}, r'null_space.gain must be in \[0, 1000\] \[1/s\], got -0.1'),
    # separation negative
    ({'null_space.min_speed_separation': -1.0},
     r'null_space.min_speed_separation must be in \[0, 10000\] \[rad/s\], got -1.0'),
    # speed bands have an upper bound (1e4 rad/s, above any wheel's speed)
    ({'null_space.min_speed_separation': 1e300},
     r'null_space.min_speed_separation must be in \[0, 10000\] \[rad/s\], got 1e\+300'),
    ({'null_space.zero_speed_band': 10001.0},
     r'null_space.zero_speed_band must be in \[0, 10000\] \[rad/s\], got 10001.0'),
    # zero-speed band NaN
    ({'null_space.zero_speed_band': math.nan}, r'null_space.zero_speed_band must be a finite'),
    # tach_timeout zero: strict bound
    ({'tach_timeout': 0.0}, r'tach_timeout must be in \(0, 60\] \[s\], got 0.0'),
    # timeouts have an upper bound
    ({'tach_timeout': 1e6}, r'tach_timeout must be in \(0, 60\] \[s\], got 1000000.0'),
    ({'feedforward_timeout': 61.0}, r'feedforward_timeout must be in \(0, 60\] \[s\]'),
    ({'stamp_tolerance': 1e300}, r'stamp_tolerance must be in \[0, 60\] \[s\]'),
    # margin_warn above 1
    ({'margin_warn': 1.1}, r'margin_warn must be in \[0, 1\], got 1.1'),
    # control rate zero
    ({'control_rate_hz': 0}, r'control_rate_hz must be in \[0.01, 1000\] \[Hz\], got 0'),
    # diagnostics_rate_hz=1e6 would take 99 % of a core; every rate has an upper bound
    ({'diagnostics_rate_hz': 1e6},
     r'diagnostics_rate_hz must be in \[0.01, 100\] \[Hz\], got 1000000.0'),
    ({'control_rate_hz': 1e4}, r'control_rate_hz must be in \[0.01, 1000\] \[Hz\]'),
    # a rate so low its period overflows a timer
    ({'diagnostics_rate_hz': 1e-300}, r'diagnostics_rate_hz must be in \[0.01, 100\]'),
    # control rate as a string
    ({'control_rate_hz': '50'}, r"control_rate_hz must be a finite number, got '50'"),
    # qos.reliability unknown
    ({'qos.reliability': 'best-effort'}, r"qos.reliability must be one of 'reliable', "
                                         r"'best_effort'"),
    # qos.depth zero
    ({'qos.depth': 0}, r'qos.depth must be in \[1, 1000\], got 0'),
    # a limit ratio the step cannot represent is a configuration error here, not an error in
    # building the step (a traceback at the node's startup)
    ({'wheel_inertia': [1.0] * 5 + [1e-10]},
     r'wheel_inertia must not differ by more than a factor 1e\+06 between wheels'),
    ({'qos.depth': 2 ** 40}, r'qos.depth must be in \[1, 1000\], got 1099511627776'),
    # qos.depth bool
    ({'qos.depth': True}, r'qos.depth must be an integer, got True'),
    # zero-band mode unknown
    ({'null_space.zero_band_mode': 'skip'},
     r"null_space.zero_band_mode must be one of 'avoid', 'cross', got 'skip'"),
    # momentum torque mode unknown
    ({'momentum_torque': 'rate'}, r"momentum_torque must be one of 'derivative', 'none'"),
    # unknown names list the known ones
    ({'max_wheel_rate': 600.0},
     r"unknown parameter\(s\) \['max_wheel_rate'\] \(known parameters: wheel_names, wheel_axes, "),
])
def test_invalid_value_names_the_parameter(values, pattern):
    with pytest.raises(ValueError, match=r'^invalid configuration: ') as exc:
        config_from_parameters(values)
    assert re.search(pattern, str(exc.value)), str(exc.value)
    assert len(reasons_of(exc)) == 1, str(exc.value)


def test_every_reason_is_gathered_into_one_message():
    bad = {
        'max_torque': [0.1, 0.2],                # length
        'max_momentum': [math.nan],              # NaN
        'allocation_law': 'minimax',             # choice
        'blend_k': 2.0,                          # range
        'tach_timeout': 0.0,                     # strict bound
        'enabled': [True] * 5,                   # length
        'wheel_names': ['a', 'a', 'b', 'c', 'd', 'e'],   # repeated
        'qos.depth': True,                       # bool is not an integer
        'unknown_thing': 1,                      # unknown name
    }
    with pytest.raises(ValueError, match='invalid configuration') as exc:
        config_from_parameters(bad)
    reasons = reasons_of(exc)
    assert len(reasons) == len(bad), reasons
    for name in bad:
        assert any(name in r for r in reasons), (name, reasons)


def test_bad_axes_still_report_the_other_fields():
    with pytest.raises(ValueError) as exc:
        config_from_parameters({'wheel_axes': [1, 0, 0, 0, 1, 0, 0, 0],
                                'max_torque': [-1.0], 'blend_k': -1.0})
    text = str(exc.value)
    assert 'wheel_axes must have 3*n values (n >= 3), got 8' in text
    assert 'max_torque elements must be in [1e-100, 1e+100]' in text
    assert 'blend_k must be in [0, 1]' in text


# ---------------------------------------------------------------------- parameter files
def test_nested_sections_are_flattened(tmp_path):
    p = write_params(tmp_path, """
allocator_node:
  ros__parameters:
    symmetric: {count: 4, elevation_deg: 30.0}
    null_space:
      gain: 1.0
    qos: {depth: 5}
    use_sim_time: false        # ROS's own: ignored
""")
    assert load_params_file(p) == {'symmetric.count': 4, 'symmetric.elevation_deg': 30.0,
                                   'null_space.gain': 1.0, 'qos.depth': 5}


@pytest.mark.parametrize('body, node, expected', [
    # the /** wildcard applies to every node
    ("'/**':\n  ros__parameters:\n    blend_k: 0.25\n", '/allocator_node', {'blend_k': 0.25}),
    ("'/**':\n  ros__parameters:\n    blend_k: 0.25\n", '/a/b/allocator_node',
     {'blend_k': 0.25}),
    # fully qualified name with a namespace
    ('/sc/allocator_node:\n  ros__parameters:\n    blend_k: 0.5\n', '/sc/allocator_node',
     {'blend_k': 0.5}),
    # namespace as a nested mapping
    ('sc:\n  allocator_node:\n    ros__parameters:\n      blend_k: 0.75\n',
     '/sc/allocator_node', {'blend_k': 0.75}),
    # wildcard first, then the node's own section wins, other nodes are ignored
    ("'/**':\n  ros__parameters:\n    blend_k: 0.25\n    margin_warn: 0.2\n"
     'allocator_node:\n  ros__parameters:\n    blend_k: 0.5\n'
     'other_node:\n  ros__parameters:\n    speed: 3\n', 'allocator_node',
     {'blend_k': 0.5, 'margin_warn': 0.2}),
    # ... in file order, as rcl merges them: the wildcard after the node's section wins
    ('allocator_node:\n  ros__parameters:\n    blend_k: 0.5\n'
     "'/**':\n  ros__parameters:\n    blend_k: 0.25\n", '/allocator_node', {'blend_k': 0.25}),
    # an empty section is allowed: all defaults
    ('allocator_node:\n  ros__parameters:\n', '/allocator_node', {}),
])
def test_sections_that_apply_to_the_node(tmp_path, body, node, expected):
    assert load_params_file(write_params(tmp_path, body), node) == expected


# Which keys apply to which node: what rclpy (Kilted) gave for a node 'allocator_node' in the
# namespaces /, /sc1 and /a/sc1 with one params file holding all of these keys.
RCL_KEYS = {
    '/**': ('/allocator_node', '/sc1/allocator_node', '/a/sc1/allocator_node'),
    '/**/allocator_node': ('/allocator_node', '/sc1/allocator_node', '/a/sc1/allocator_node'),
    'allocator_node': ('/allocator_node',),            # no namespace: the root one only
    '/sc1/allocator_node': ('/sc1/allocator_node',),
    'sc1/allocator_node': ('/sc1/allocator_node',),    # a leading / is implied
    '/*/allocator_node': ('/sc1/allocator_node',),     # /* is exactly one token
    '/sc1/*': ('/sc1/allocator_node',),
    '/other/allocator_node': (),
    '/sc1/**': ('/sc1/allocator_node',),
    '/**/sc1/allocator_node': ('/sc1/allocator_node', '/a/sc1/allocator_node'),
}


@pytest.mark.parametrize('key', RCL_KEYS)
def test_section_keys_apply_as_rcl_applies_them(key):
    # the rules decide whether a shipped config applies under -r __ns:=
    for fqn in ('/allocator_node', '/sc1/allocator_node', '/a/sc1/allocator_node'):
        assert section_applies(key, fqn) == (fqn in RCL_KEYS[key]), (key, fqn)


def test_a_file_keyed_by_the_bare_name_does_not_apply_in_a_namespace(tmp_path):
    # a file with no section for the node is refused, not run on the built-in array
    p = write_params(tmp_path, 'allocator_node:\n  ros__parameters:\n    blend_k: 0.5\n')
    assert load_params_file(p) == {'blend_k': 0.5}
    with pytest.raises(ValueError, match=r'no "ros__parameters" section for node '
                                         r"'/sc1/allocator_node' \(expected \"/\*\*:\""):
        load_params_file(p, '/sc1/allocator_node')


def test_another_node_name(tmp_path):
    p = write_params(tmp_path, 'alloc2:\n  ros__parameters:\n    blend_k: 0.5\n')
    assert load_params_file(p, node_name='alloc2') == {'blend_k': 0.5}
    with pytest.raises(ValueError, match='no "ros__parameters" section for node '
                                         r"'/allocator_node'.*top-level keys: \['alloc2'\]"):
        load_params_file(p, '/allocator_node')


@pytest.mark.parametrize('body, node', [
    # the offline tools read the section of the node the file names (/sc1/...)
    ('/sc1/allocator_node:\n  ros__parameters:\n    blend_k: 0.5\n', '/sc1/allocator_node'),
    # namespaces as nested mappings name the node as well
    ('sc2:\n  allocator_node:\n    ros__parameters:\n      blend_k: 0.5\n',
     '/sc2/allocator_node'),
    # a wildcard section beside one named node: the named one
    ('/**:\n  ros__parameters:\n    blend_k: 0.5\n/sc1/allocator_node:\n  ros__parameters:\n'
     '    margin_warn: 0.2\n', '/sc1/allocator_node'),
    # two named nodes, one of them an allocator_node: that one
    ('/sc1/sim_node:\n  ros__parameters:\n    blend_k: 0.5\n/sc1/allocator_node:\n'
     '  ros__parameters:\n    blend_k: 0.5\n', '/sc1/allocator_node'),
    # wildcards only: the default node
    ('/**:\n  ros__parameters:\n    blend_k: 0.5\n', '/allocator_node'),
])
def test_without_a_node_name_the_file_s_own_node_applies(tmp_path, body, node):
    p = write_params(tmp_path, body)
    assert default_node_name(p) == node
    assert load_params_file(p) == load_params_file(p, node)


def test_a_file_of_two_allocator_nodes_needs_the_node_named(tmp_path):
    p = write_params(tmp_path, '/sc1/allocator_node:\n  ros__parameters:\n    blend_k: 0.5\n'
                               '/sc2/allocator_node:\n  ros__parameters:\n    blend_k: 0.2\n')
    assert default_node_name(p) == '/allocator_node'
    with pytest.raises(ValueError, match='no "ros__parameters" section for node '
                                         "'/allocator_node'"):
        load_params_file(p)
    assert load_params_file(p, '/sc2/allocator_node') == {'blend_k': 0.2}


#: rcl's words for characters it refuses in a section key (rcl/src/parse.c)
NODE_NAME_CHARACTERS = "node name must not contain characters other than alphanumerics or '_'"
NAMESPACE_CHARACTERS = ("namespace must not contain characters other than alphanumerics, '_', "
                        "or '/'")


@pytest.mark.parametrize('key, reason', [
    # keys rcl refuses (its messages, checked against rclpy Kilted) are refused here too, never
    # silently ignored
    ('/sc1/allocator_node/', 'node name must not be empty'),
    ('/**/', 'node name must not be empty'),
    ('/', 'node name must not be empty'),
    ('//allocator_node', '// contains repeated forward slash'),
    ('/sc1//allocator_node', '/sc1// contains repeated forward slash'),
    ('/sc*/allocator_node', NAMESPACE_CHARACTERS),
    ('/sc1/allocator_*', NODE_NAME_CHARACTERS),
    ('/**allocator_node', NODE_NAME_CHARACTERS),
    ('/1sc/allocator_node', 'namespace must not have a token that starts with a number'),
])
def test_a_key_rcl_refuses_is_refused_with_its_reason(tmp_path, key, reason):
    p = write_params(tmp_path, f"'{key}':\n  ros__parameters:\n    blend_k: 0.5\n")
    with pytest.raises(ValueError, match=re.escape(f"section '{key}': {reason} (rcl refuses")):
        load_params_file(p, '/sc1/allocator_node')
    with pytest.raises(ValueError, match=re.escape(reason)):
        section_applies(key, '/allocator_node')


@pytest.mark.parametrize('key, in_root', [
    # whole-token wildcards and relative keys stay accepted; what rclpy Kilted applies to
    # /sc1/allocator_node (all of them) and to /allocator_node (in_root)
    ('/*/*', False), ('/*/**', True), ('*/allocator_node', False), ('**/allocator_node', True),
    ('/**/**', True), ('sc1/allocator_node', False)])
def test_whole_token_wildcards_and_relative_keys_match_as_rcl(key, in_root):
    assert section_applies(key, '/sc1/allocator_node')
    assert section_applies(key, '/allocator_node') == in_root


@pytest.mark.parametrize('body, pattern', [
    # YAML syntax error: the message gives the line
    ('allocator_node:\n  ros__parameters:\n    blend_k: [0.1,\n    margin_warn: 0.2\n  x: ]\n',
     r'YAML syntax error at line \d+, column \d+'),
    # tab indentation is a YAML error too
    ('allocator_node:\n\tros__parameters: {}\n', r'YAML syntax error at line 2'),
    # not a mapping
    ('- 1\n- 2\n', r'must be a mapping'),
    # an empty file
    ('', r'must be a mapping'),
    # no ros__parameters
    ('allocator_node:\n  parameters:\n    blend_k: 0.1\n', r'no "ros__parameters" section'),
    # ros__parameters is a list
    ('allocator_node:\n  ros__parameters: [1, 2]\n', r'must be a mapping of parameter names'),
    # unknown names: the error lists the known ones
    ('allocator_node:\n  ros__parameters:\n    max_wheel_rate: 600.0\n    symmetric: {n: 6}\n',
     r"unknown parameter\(s\) \['max_wheel_rate', 'symmetric.n'\] \(known parameters: "
     r'wheel_names, wheel_axes, symmetric.count'),
])
def test_bad_parameter_files(tmp_path, body, pattern):
    p = write_params(tmp_path, body)
    with pytest.raises(ValueError, match=pattern) as exc:
        load_params_file(p)
    assert str(p) in str(exc.value)


def test_missing_file():
    with pytest.raises(ValueError, match=r'parameter file not found: .*no_such\.yaml'):
        load_params_file(ROOT / 'config' / 'no_such.yaml')


def test_invalid_example_file_is_rejected_with_every_reason():
    with pytest.raises(ValueError, match=r'invalid_example\.yaml: invalid configuration: ') \
            as exc:
        load_config(INVALID)
    text = str(exc.value)
    for reason in ('wheel_axes must have 3*n values (n >= 3), got 8',
                   'max_torque elements must be in [1e-100, 1e+100] [N m], element(s) [1] have '
                   '[-0.1]',
                   'max_momentum must contain only finite numbers',
                   "allocation_law must be one of 'linf', 'l2', 'blend', got 'minimax'",
                   'blend_k must be in [0, 1], got 1.5',
                   'tach_timeout must be in (0, 60] [s], got 0.0',
                   'qos.depth must be in [1, 1000], got 0'):
        assert reason in text, (reason, text)


# The shipped configurations, with the paper's numbers (Sec. IV) as the truth:
# (file, wheels, names, vertices, structure, min capacity in wheel limits)
SHIPPED = [
    # three orthogonal wheels: a cube, capacity 1 along each axis
    ('three_orthogonal.yaml', 3, ('rw_x', 'rw_y', 'rw_z'), 8, {3: 8}, 1.0),
    # four-wheel pyramid: 14 vertices, d12 = d13 = sqrt(8/3) (Sec. IV.B)
    ('four_pyramid.yaml', 4, None, 14, {3: 8, 4: 6}, 4 * C * S / math.sqrt(1 + S * S)),
    # six wheels at 35.26 deg: 32 vertices, d13 = 8 c s / sqrt(1 + 3 s^2) = 8/3 (Eq. 38)
    ('six_wheel.yaml', 6, None, 32, {3: 12, 4: 18, 6: 2}, 8 * C * S / math.sqrt(1 + 3 * S * S)),
    # the same array with real wheels' limits: the static envelope is the six-wheel one
    ('six_wheel_real_wheels.yaml', 6, None, 32, {3: 12, 4: 18, 6: 2},
     8 * C * S / math.sqrt(1 + 3 * S * S)),
    # JWST: six wheels at 30 deg, d12 = 6 sqrt(3) c s / sqrt(3 + s^2) = 2.4962 (Eq. 36)
    ('jwst_six_wheel.yaml', 6, None, 32, {3: 12, 4: 18, 6: 2},
     6 * math.sqrt(3) * C30 * S30 / math.sqrt(3 + S30 * S30)),
    # six minus wheel 6: d24 = 5 c s / sqrt(1 + 3 s^2) = 5/3, 5/8 of the six-wheel (Eq. 42f)
    ('five_wheel.yaml', 5, ('rw1', 'rw2', 'rw3', 'rw4', 'rw5'), 22, {3: 10, 4: 10, 5: 2},
     5 * C * S / math.sqrt(1 + 3 * S * S)),
]


#: Shipped YAML files that are not allocator parameter files.
NOT_ALLOCATOR_CONFIGS = ('diagnostic_aggregator.yaml',)


def test_every_shipped_config_has_a_row():
    shipped = sorted(p.name for p in CONFIG.glob('*.yaml') if p.name not in NOT_ALLOCATOR_CONFIGS)
    assert shipped == sorted(row[0] for row in SHIPPED)


@pytest.mark.parametrize('name, n, names, n_vertices, structure, d_min', SHIPPED)
def test_shipped_configs(name, n, names, n_vertices, structure, d_min):
    cfg = load_config(CONFIG / name)
    assert cfg.n == n and cfg.array().rank == 3 and cfg.active_rank == 3
    assert cfg.warnings == ()
    if names:
        assert cfg.wheel_names == names
    for kind, limit in (('momentum', 4.0), ('torque', 0.2)):
        env = Envelope(cfg.active_array(), kind)
        assert len(env.vertices) == n_vertices and env.structure() == structure
        assert env.min_capacity == pytest.approx(d_min * limit, rel=1e-8), kind
    np.testing.assert_allclose(cfg.h_max, 4.0)
    np.testing.assert_allclose(cfg.tau_max, 0.2)
    np.testing.assert_allclose(cfg.inertia, 0.02)


@pytest.mark.parametrize('name', [row[0] for row in SHIPPED])
def test_shipped_configs_type_numbers_as_ros_does(name):
    # ROS 2 types a YAML list of integers as an integer array, which a double[] parameter
    # refuses: every number of a double or double[] parameter must be written as a double.
    raw = load_params_file(CONFIG / name)
    for key, value in raw.items():
        spec = PARAMETERS_BY_NAME[key]
        items = value if isinstance(value, list) else [value]
        if spec.element_type == 'double':
            assert all(isinstance(x, float) for x in items), (key, value)
        if spec.element_type == 'integer':
            assert all(isinstance(x, int) and not isinstance(x, bool) for x in items)
        assert spec.check(value)[1] == [], key
    with open(CONFIG / name, encoding='utf-8') as f:      # any node, any namespace
        assert list(yaml.safe_load(f)) == ['/**']
    assert load_params_file(CONFIG / name, '/sc1/allocator_node') == raw


def test_five_wheel_is_six_wheel_without_wheel_6():
    five = load_config(CONFIG / 'five_wheel.yaml')
    six = load_config(CONFIG / 'six_wheel.yaml')
    failed = config_from_parameters({**load_params_file(CONFIG / 'six_wheel.yaml'),
                                     'enabled': [True] * 5 + [False]})
    np.testing.assert_allclose(five.axes, six.axes[:5], atol=1e-9)
    assert failed.active_array().names == five.wheel_names
    np.testing.assert_allclose(failed.active_array().axes, five.axes, atol=1e-9)
    assert (Envelope(failed.active_array()).min_capacity
            == pytest.approx(Envelope(five.array()).min_capacity, rel=1e-8))


def test_load_config_returns_allocator_config():
    assert isinstance(load_config(CONFIG / 'six_wheel.yaml'), AllocatorConfig)
    assert load_config(CONFIG / 'six_wheel.yaml') == config_from_parameters({})


def test_the_docs_parameter_table_is_the_generated_one():
    # docs/parameters.md documents every parameter with its bounds, as the code declares them
    # (rewrite it with `python -m rw_allocator.tools.doc_tables`)
    from rw_allocator.tools.doc_tables import generated_table
    page = (ROOT / 'docs' / 'parameters.md').read_text(encoding='utf-8')
    assert generated_table(page) == parameter_table_markdown()
    assert page.count('| name | type | unit | default | range | read-only | description |') == 1
    assert '| `max_torque` | `double[]` | N m |' in page


# ---------------------------------------------------------------------- real-wheel parameters
@pytest.mark.parametrize('name, ptype, unit, default', [
    # the per-wheel limits of Basilisk's wheel model: one or n values, 0 = none
    ('min_torque', 'double[]', 'N m', (0.0,)),
    ('power_limit', 'double[]', 'W', (0.0,)),
    ('max_speed', 'double[]', 'rad/s', (0.0,)),
    # Basilisk's friction model and the feed-forward
    ('friction.coulomb', 'double[]', 'N m', (0.0,)),
    ('friction.static', 'double[]', 'N m', (0.0,)),
    ('friction.stribeck_speed', 'double[]', 'rad/s', (0.0,)),
    ('friction.viscous', 'double[]', 'N m s/rad', (0.0,)),
    ('friction.feedforward', 'bool', '', False),
    # null-space speed targets and the control axes: empty = today's behaviour
    ('wheel_speed_targets', 'double[]', 'rad/s', ()),
    ('control_axes', 'double[]', '', ()),
    # the health monitor, defaults of HealthSettings
    ('health.mode', 'string', '', 'off'),
    ('health.loss_threshold', 'double', '', 0.3),
    ('health.persistence', 'double', 's', 1.0),
    ('health.filter_time', 'double', 's', 0.5),
    ('health.min_excitation', 'double', '', 0.05),
])
def test_the_real_wheel_parameters_are_in_the_table(name, ptype, unit, default):
    spec = PARAMETERS_BY_NAME[name]
    assert (spec.type, spec.unit, spec.default, spec.read_only) == (ptype, unit, default, False)
    assert spec.description.rstrip().endswith('.')


def test_the_new_parameters_broadcast_and_build_the_step_models():
    cfg = config_from_parameters({'min_torque': [0.001], 'power_limit': [5.0],
                                  'max_speed': [600.0], 'friction.coulomb': [0.002],
                                  'friction.viscous': [1e-5], 'friction.feedforward': True,
                                  'health.mode': 'report', 'health.persistence': 2.0})
    n = cfg.n
    lim = cfg.wheel_limits
    np.testing.assert_array_equal(lim.power_limit, np.full(n, 5.0))
    np.testing.assert_array_equal(lim.max_speed, np.full(n, 600.0))
    np.testing.assert_array_equal(lim.min_torque, np.full(n, 0.001))
    np.testing.assert_array_equal(lim.max_torque, cfg.tau_max)
    np.testing.assert_array_equal(lim.inertia, cfg.inertia)
    np.testing.assert_array_equal(cfg.friction.coulomb, np.full(n, 0.002))
    np.testing.assert_array_equal(cfg.friction.viscous, np.full(n, 1e-5))
    assert cfg.step_settings().friction_feedforward is True
    hs = cfg.health_settings()
    assert (hs.mode, hs.persistence, hs.loss_threshold) == ('report', 2.0, 0.3)
    assert cfg.wheel_speed_targets is None and cfg.control_axes is None


def test_control_axes_rows_are_normalized():
    cfg = config_from_parameters({'control_axes': [2, 0, 0, 0, 3, 4]})
    np.testing.assert_allclose(cfg.control_axes, [[1, 0, 0], [0, 0.6, 0.8]], rtol=1e-15)
    assert not cfg.control_axes.flags.writeable


def test_speed_targets_are_kept_per_wheel():
    targets = [10.0, -20.0, 30.0, -40.0, 50.0, -60.0]
    cfg = config_from_parameters({'wheel_speed_targets': targets})
    np.testing.assert_array_equal(cfg.wheel_speed_targets, targets)


def test_a_wrong_real_wheel_configuration_is_rejected_with_every_reason():
    # one wrong value of each new kind at once: every reason in one message
    bad = {'min_torque': [0.3], 'power_limit': [1.0, 2.0],
           'friction.coulomb': [0.01], 'friction.static': [0.005],
           'control_axes': [1, 0, 0, 2, 0, 0], 'wheel_speed_targets': [1.0, 2.0],
           'health.loss_threshold': 1.0, 'health.mode': 'shutdown'}
    with pytest.raises(ValueError, match=r'^invalid configuration: ') as exc:
        config_from_parameters(bad)
    text = str(exc.value)
    for part in (r'health.loss_threshold must be in \(0, 1\), got 1.0',
                 r"health.mode must be one of 'off', 'report', 'disable', got 'shutdown'",
                 r'power_limit must have 1 or 6 values \(one per wheel\), got 2',
                 r'friction.static must be 0 or at least friction.coulomb',
                 r'min_torque must be below max_torque \[N m\] \(the wheel could never be '
                 r'commanded\), wheel\(s\) \[0, 1, 2, 3, 4, 5\]',
                 r'wheel_speed_targets must have 0 or 6 values \(one per wheel\), got 2',
                 r'control_axes rows must be linearly independent, got 2 rows of rank 1'):
        assert re.search(part, text), (part, text)


@pytest.mark.parametrize('values, pattern', [
    # control axes: rows of 3, at most 3 rows, no zero row
    ({'control_axes': [1, 0]}, r'control_axes must have 3, 6 or 9 values .* got 2'),
    ({'control_axes': [1, 0, 0] * 4}, r'control_axes must have 3, 6 or 9 values .* got 12'),
    ({'control_axes': [1, 0, 0, 0, 0, 0]},
     r'control_axes rows must have non-zero length, row\(s\) \[2\]'),
    # three rows in a plane are not independent
    ({'control_axes': [1, 0, 0, 0, 1, 0, 1, 1, 0]},
     r'control_axes rows must be linearly independent, got 3 rows of rank 2'),
    # speed targets beyond the speed or momentum limit cannot be flown
    ({'wheel_speed_targets': [700.0, 0, 0, 0, 0, 0], 'max_speed': [600.0]},
     r'wheel_speed_targets must be within max_speed \[rad/s\], wheel\(s\) \[0\] have '
     r'\[700.0\] beyond \[600.0\]'),
    ({'wheel_speed_targets': [0, 0, 0, 0, 0, -250.0]},
     r'wheel_speed_targets must keep inertia \* \|target\| below max_momentum \[N m s\], '
     r'wheel\(s\) \[5\]'),
    # per-element ranges of the table
    ({'power_limit': [-1.0]},
     r'power_limit elements must be 0 or in \[1e-100, 1e\+100\] \[W\]'),
    ({'max_speed': [2e4]}, r'max_speed elements must be 0 or in \[1e-100, 10000\] \[rad/s\]'),
    # a denormal limit (0 means none; a positive one so small is not a limit the wheel can
    # be held to, and its products underflow)
    ({'power_limit': [5e-324]},
     r'power_limit elements must be 0 or in \[1e-100, 1e\+100\] \[W\], element\(s\) \[0\] '
     r'have \[5e-324\]'),
    ({'max_speed': [1e-310]}, r'max_speed elements must be 0 or in \[1e-100, 10000\]'),
    ({'min_torque': [2.2e-308]}, r'min_torque elements must be 0 or in \[1e-100, 1e\+100\]'),
    ({'friction.stribeck_speed': [1e-200]},
     r'friction.stribeck_speed elements must be 0 or in \[1e-100, 10000\]'),
    ({'health.persistence': 0.0}, r'health.persistence must be in \(0, 60\] \[s\], got 0.0'),
    # no excitation threshold would judge a wheel on noise (the monitor refuses it too)
    ({'health.min_excitation': 0.0}, r'health.min_excitation must be in \(0, 1\], got 0.0'),
    # friction the motor cannot overcome
    ({'friction.coulomb': [0.2]},
     r'friction.coulomb must be below max_torque \[N m\] \(the motor could not overcome it\)'),
])
def test_each_real_wheel_rule_names_the_parameter(values, pattern):
    with pytest.raises(ValueError, match=r'^invalid configuration: .*' + pattern):
        config_from_parameters(values)


def test_the_config_id_covers_the_new_limits_only_when_set():
    base = config_from_parameters({})
    # the ids of configurations without the new limits stay what they were
    assert config_from_parameters({'power_limit': [0.0], 'health.mode': 'report'}
                                  ).config_id == base.config_id
    ids = {config_from_parameters(v).config_id for v in (
        {'power_limit': [5.0]}, {'max_speed': [600.0]}, {'min_torque': [0.001]},
        {'friction.viscous': [1e-5]}, {'control_axes': [1, 0, 0]})}
    assert len(ids) == 5 and base.config_id not in ids
