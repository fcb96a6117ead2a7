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
The status fields: one table (name, unit, meaning), fixed positions, no sentinels.

The reference for each value is the step report it flattens, read field by field.
"""

import dataclasses
import math
from pathlib import Path
import sys

import numpy as np
import pytest
from rw_allocator.config.config import config_from_parameters
from rw_allocator.control.step import StepInputs, StepState
from rw_allocator.runtime.allocator_runtime import build_step
from rw_allocator.runtime.status import (diagnostic_values, report_from_status, STATUS_FIELDS,
                                         STATUS_INDEX, status_level, STATUS_NAMES,
                                         status_table_markdown, status_values, vector_norm)
from rw_allocator.tools import doc_tables
from rw_allocator.tools.doc_tables import generated_table

SPEEDS = np.array([12.0, -30.0, 45.0, -5.0, 60.0, -70.0])   #: [rad/s]
TORQUE_B = np.array([0.03, -0.08, 0.05])                    #: inside the envelope [N m]


def _report(inputs, **params):
    cfg = config_from_parameters(params)
    return cfg, build_step(cfg).step(StepInputs(**inputs), StepState())[2]


def _fields(report, tach_age):
    return dict(zip(STATUS_NAMES, status_values(report, tach_age)))


def test_the_table_has_unique_names_units_and_meanings():
    assert len(set(STATUS_NAMES)) == len(STATUS_FIELDS) == len(STATUS_INDEX)
    assert all(f.unit and f.meaning.endswith('.') for f in STATUS_FIELDS)
    assert [STATUS_INDEX[f.name] for f in STATUS_FIELDS] == list(range(len(STATUS_FIELDS)))
    # every quantity that may not apply has a validity flag (no sentinel values)
    flags = {'momentum_utilization': 'momentum_valid', 'min_speed_separation':
             'separation_valid', 'time_to_saturation': 'time_to_saturation_valid',
             'tach_age': 'tach_age_valid', 'facet_i': 'facet_valid'}
    for name, flag in flags.items():
        assert STATUS_FIELDS[STATUS_INDEX[flag]].unit == 'flag', name


def test_the_readme_table_lists_every_field_at_its_position():
    lines = status_table_markdown().splitlines()
    assert lines[0] == '| position | name | unit | meaning |'
    rows = lines[2:]
    assert len(rows) == len(STATUS_FIELDS)
    for k, (row, f) in enumerate(zip(rows, STATUS_FIELDS)):
        assert row.startswith(f'| {k} | `{f.name}` | {f.unit} | ')
        assert row.replace('\\|', '').count('|') == 5         # a '|' in a meaning is escaped


@pytest.mark.parametrize('inputs', [
    {'torque_B': TORQUE_B},                                 # no speeds at all
    {'momentum_B': np.array([0.2, 0.1, -0.1])},             # momentum mode, no speeds
    {},                                                     # idle
])
def test_what_does_not_apply_is_zero_with_its_flag_zero(inputs):
    # a sentinel such as -1 for "not applicable" would collide with a margin of -1 at
    # utilization 2, and a huge time for "never saturates" would read as a figure
    _, report = _report(inputs)
    v = _fields(report, math.inf)
    assert all(math.isfinite(x) for x in v.values())
    assert v['separation_valid'] == v['min_speed_separation'] == 0.0
    assert v['time_to_saturation_valid'] == v['time_to_saturation'] == 0.0
    assert v['tach_age_valid'] == v['tach_age'] == v['tach_fresh'] == 0.0
    if 'momentum_B' not in inputs:
        assert v['momentum_valid'] == v['momentum_utilization'] == v['momentum_margin'] == 0.0
    if 'torque_B' not in inputs:
        assert v['facet_valid'] == v['facet_i'] == v['facet_j'] == 0.0


def test_a_margin_of_minus_one_is_a_value_not_a_sentinel():
    # utilization 2: torque_margin -1, with everything else valid
    _, inside = _report({'torque_B': np.array([0.0, 0.0, 0.01])})
    scale = 2.0 / inside.torque_utilization
    _, report = _report({'torque_B': np.array([0.0, 0.0, 0.01 * scale]),
                         'wheel_speeds': SPEEDS, 'tach_age': 0.02})
    v = _fields(report, 0.02)
    assert v['torque_utilization'] == pytest.approx(2.0, rel=1e-9)
    assert v['torque_margin'] == pytest.approx(-1.0, rel=1e-9)
    assert v['scaled'] == 1.0 and v['facet_valid'] == 1.0 and v['mode'] == 1.0
    assert v['tach_age'] == 0.02 and v['tach_age_valid'] == v['tach_fresh'] == 1.0
    assert v['momentum_valid'] == 1.0
    assert v['momentum_utilization'] == pytest.approx(report.momentum_utilization, rel=1e-15)
    assert v['separation_valid'] == 1.0
    assert v['min_speed_separation'] == report.min_speed_separation
    assert (v['facet_i'], v['facet_j']) == report.active_facet
    assert v['unallocated_norm'] == pytest.approx(
        np.linalg.norm(report.unallocated_torque_B), rel=1e-12)


def test_saturation_counts_and_disabled_wheels():
    _, report = _report({'torque_B': np.array([1.0, 0.5, -0.3]),
                         'wheel_speeds': np.full(6, 190.0), 'tach_age': 0.0},
                        enabled=[True] * 5 + [False])
    v = _fields(report, 0.0)
    codes = report.saturation.tolist()
    assert v['torque_saturated_wheels'] == codes.count(1)
    assert v['momentum_held_wheels'] == codes.count(2)
    assert v['saturated_wheels'] == codes.count(1) + codes.count(2) > 0
    assert v['disabled_wheels'] == 1.0


def test_a_huge_command_gives_a_finite_unallocated_norm():
    # found by the runtime state machine: |(0, 0, 1.34e154)| squared overflowed to inf
    _, report = _report({'torque_B': np.array([0.0, 0.0, 1.3407807929942597e+154])})
    v = _fields(report, math.inf)
    assert all(math.isfinite(x) for x in v.values())
    assert v['unallocated_norm'] == pytest.approx(1.3407807929942597e+154, rel=1e-9)


def test_report_from_status_round_trips_the_numbers():
    _, report = _report({'torque_B': TORQUE_B, 'wheel_speeds': SPEEDS, 'tach_age': 0.01},
                        **{'null_space.min_speed_separation': 5.0})
    values = status_values(report, 0.01)
    back = report_from_status(values, report.wheel_torques, report.torque_B,
                              report.achieved_torque_B, report.null_space_torque)
    for name in ('torque_utilization', 'momentum_utilization', 'active_facet',
                 'null_space_scale', 'min_speed_separation', 'separation_ok',
                 'time_to_saturation', 'tach_fresh', 'mode', 'blend_k_used'):
        assert getattr(back, name) == getattr(report, name), name
    np.testing.assert_array_equal(back.unallocated_torque_B, report.unallocated_torque_B)
    # not applicable comes back as the report's own "none"
    _, idle = _report({'torque_B': TORQUE_B})
    none = report_from_status(status_values(idle, math.inf), idle.wheel_torques,
                              idle.torque_B, idle.achieved_torque_B)
    assert math.isinf(none.min_speed_separation) and math.isinf(none.time_to_saturation)
    assert math.isnan(none.momentum_utilization)
    with pytest.raises(ValueError, match=r'allocation_status has 3 values, expected \d+'):
        report_from_status([0.0] * 3, idle.wheel_torques, idle.torque_B, idle.achieved_torque_B)


@pytest.mark.parametrize('inputs, params, valid', [
    # torque_margin applies exactly where wheel torques were computed from a torque
    ({'torque_B': TORQUE_B}, {}, True),                                       # torque mode
    ({'momentum_B': np.array([0.2, 0.1, -0.1]), 'dt': 0.02}, {}, True),       # derivative
    ({'momentum_B': np.array([0.2, 0.1, -0.1]), 'dt': 0.02},
     {'momentum_torque': 'none'}, False),                                     # no torques
    ({}, {}, False),                                                          # idle
])
def test_the_torque_figures_carry_their_validity(inputs, params, valid):
    cfg, report = _report(inputs, **params)
    v = dict(zip(STATUS_NAMES, status_values(report, math.inf, cfg.momentum_torque)))
    assert v['torque_valid'] == float(valid)
    assert v['envelope_valid'] == float(valid and math.isfinite(report.envelope_utilization))
    if valid:
        assert v['torque_utilization'] == report.torque_utilization
        assert v['torque_margin'] == 1.0 - report.torque_utilization
        assert v['envelope_utilization'] == report.envelope_utilization
    else:
        assert v['torque_utilization'] == v['torque_margin'] == 0.0
        assert v['envelope_utilization'] == 0.0
    kv = diagnostic_values(cfg, report, math.inf, False, {})
    assert (kv['torque_margin'] == 'none') == (not valid)
    assert (kv['envelope_utilization'] == 'none') == (not valid)


def test_an_undefined_envelope_gauge_is_flagged_not_passed_on():
    # an infinite or NaN envelope gauge is flagged invalid, never passed on
    _, report = _report({'torque_B': TORQUE_B})
    for env in (math.inf, math.nan):
        v = _fields(dataclasses.replace(report, envelope_utilization=env), math.inf)
        assert v['envelope_utilization'] == v['envelope_valid'] == 0.0
        assert v['torque_valid'] == 1.0


def test_the_largest_commands_give_a_finite_unallocated_norm():
    # three components near 1.7e308 must not overflow the norm to inf
    for big in (1.7e308, 1e300):
        _, report = _report({'torque_B': np.array([big, -big, big])})
        v = _fields(report, math.inf)
        assert all(math.isfinite(x) for x in v.values())
        assert v['unallocated_norm'] == pytest.approx(
            min(math.sqrt(3.0) * big, sys.float_info.max), rel=1e-12)


def test_vector_norm_scales_before_it_squares():
    assert vector_norm([3e-300, 4e-300, 0.0]) == pytest.approx(5e-300, rel=1e-15)
    assert vector_norm([0.0, 0.0, 0.0]) == 0.0
    assert vector_norm([1.5e308, 1.5e308, 1.5e308]) == sys.float_info.max     # 2.6e308


def test_diagnostics_print_none_where_a_value_does_not_apply():
    # /diagnostics prints none, never inf or nan, for values that do not apply
    cfg, report = _report({})                                    # idle, no speeds
    kv = diagnostic_values(cfg, report, math.inf, False, {})
    for key in ('time_to_saturation_s', 'min_speed_separation_rad_s', 'momentum_utilization',
                'momentum_margin', 'tach_age_s', 'torque_margin', 'torque_utilization'):
        assert kv[key] == 'none', key
    assert not any(text in ('inf', 'nan', '-inf') for text in kv.values()), kv
    cfg, report = _report({'torque_B': TORQUE_B, 'wheel_speeds': SPEEDS, 'tach_age': 0.02})
    kv = diagnostic_values(cfg, report, 0.02, False, {})
    assert kv['tach_age_s'] == '0.02' and kv['momentum_utilization'] != 'none'
    assert float(kv['min_speed_separation_rad_s']) == pytest.approx(
        report.min_speed_separation, rel=1e-5)


def test_the_docs_status_table_is_the_generated_one():
    # docs/status.md documents every field by position, name, unit and meaning from the one
    # table (rewrite it with `python -m rw_allocator.tools.doc_tables`)
    page = (Path(__file__).resolve().parents[2] / 'docs' / 'status.md').read_text(
        encoding='utf-8')
    assert generated_table(page) == status_table_markdown()
    assert page.count('| position | name | unit | meaning |') == 1
    assert '| 0 | `torque_utilization` | 1 |' in page


def test_the_docs_tables_are_rewritten_from_the_code(tmp_path, capsys):
    # a stale table is replaced between the markers, the text around it kept
    for name in doc_tables.TABLES:
        text = (doc_tables.DOCS / name).read_text(encoding='utf-8')
        stale = doc_tables.with_table(text, '| old |\n')
        assert generated_table(stale) == '| old |\n'
        (tmp_path / name).write_text(stale, encoding='utf-8')
    assert doc_tables.main(['--check', '--docs', str(tmp_path)]) == 1
    assert doc_tables.main(['--docs', str(tmp_path)]) == 0
    assert doc_tables.main(['--check', '--docs', str(tmp_path)]) == 0
    for name in doc_tables.TABLES:
        assert ((tmp_path / name).read_text(encoding='utf-8')
                == (doc_tables.DOCS / name).read_text(encoding='utf-8'))
    assert 'not current' in capsys.readouterr().out
    with pytest.raises(ValueError, match='once each'):
        generated_table('no markers here')


# ---------------------------------------------------------------------- the wheels' current limits
NEAR_LIMIT = np.array([95.0, -30.0, 45.0, -5.0, 60.0, -70.0])   #: rw1 near 100 rad/s


def test_the_state_envelope_figures_flatten_the_report():
    _, report = _report({'torque_B': TORQUE_B, 'wheel_speeds': NEAR_LIMIT, 'tach_age': 0.0,
                         'wheel_speed_targets': SPEEDS, 'dt': 0.02},
                        max_speed=[100.0], power_limit=[3.0])
    f = _fields(report, 0.0)
    assert f['state_envelope_utilization'] == report.state_envelope_utilization > 0.0
    assert f['state_envelope_margin'] == 1.0 - report.state_envelope_utilization
    assert (f['state_envelope_valid'], f['bounds_measured']) == (1.0, 1.0)
    assert f['bounded_wheels'] == len(report.bounded_wheels)
    assert f['limiting_wheels'] == len(report.limiting_wheels)
    assert f['target_projection_error'] == report.target_projection_error
    assert f['target_projection_valid'] == 1.0
    assert f['friction_torque_norm'] == 0.0
    assert (f['suspect_wheels'], f['failed_wheels']) == (0.0, 0.0)
    back = report_from_status(status_values(report, 0.0), report.wheel_torques,
                              report.torque_B, report.achieved_torque_B)
    for name in ('state_envelope_utilization', 'bounds_measured', 'target_projection_error'):
        assert getattr(back, name) == getattr(report, name), name
    assert len(back.bounded_wheels) == len(report.bounded_wheels)
    # without speeds: static bounds, said so; without targets: no projection error
    _, static = _report({'torque_B': TORQUE_B})
    f = _fields(static, math.inf)
    assert (f['bounds_measured'], f['target_projection_valid'],
            f['target_projection_error']) == (0.0, 0.0, 0.0)
    back = report_from_status(status_values(static, math.inf), static.wheel_torques,
                              static.torque_B, static.achieved_torque_B)
    assert math.isnan(back.target_projection_error) and not back.bounds_measured


def test_a_command_beyond_the_state_envelope_is_scaled_warned_and_named():
    # rw1 at 99.9 of 100 rad/s can take almost no outward torque: a command that needs it
    cfg, report = _report({'torque_B': np.array([-0.15, 0.0, 0.0]),
                           'wheel_speeds': np.array([99.9, -30.0, 45.0, -5.0, 60.0, -70.0]),
                           'tach_age': 0.0, 'dt': 0.02},
                          max_speed=[100.0], power_limit=[1.0])
    assert report.torque_utilization <= 1.0 < report.state_envelope_utilization
    assert _fields(report, 0.0)['scaled'] == 1.0
    level, message = status_level(report, cfg, False)
    assert level == 'WARN'
    assert 'torque command outside the envelope at the current wheel state' in message
    names = ' '.join(cfg.wheel_names[k] for k in report.limiting_wheels) or 'none'
    assert f'bounded by {names}), scaled along its direction' in message
    kv = diagnostic_values(cfg, report, 0.0, False, {})
    assert kv['limiting_wheels'] == names and kv['bounds_measured'] == 'True'
    assert float(kv['state_envelope_utilization']) == pytest.approx(
        report.state_envelope_utilization, rel=1e-5)
