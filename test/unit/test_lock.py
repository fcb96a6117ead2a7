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
Hostile or careless parameter values and the ``lock``: bounded, linear, refused with reasons.

A change of 20,000 wheel names is refused from its length alone (no element is looked at,
no pair compared); the names of a configuration are ROS name tokens of bounded length. Under
``lock`` tighten_only a change may only tighten the start-up configuration, by the table's
tighten column; under frozen only wheels may be disabled.
"""

import numpy as np
import pytest
from rw_allocator.config.config import config_from_parameters, lock_reasons
from rw_allocator.config.table import (LOCKS, MAX_NAME_LENGTH, MAX_WHEELS,
                                       parameter_table_markdown, PARAMETERS,
                                       PARAMETERS_BY_NAME, TIGHTEN)


class _CountedList(list):
    """A list that counts how often its elements are walked."""

    walks = 0

    def __iter__(self):
        type(self).walks += 1
        return super().__iter__()


def test_twenty_thousand_names_are_refused_by_their_count_before_any_element():
    names = _CountedList(f'w{k}' for k in range(20000))
    _CountedList.walks = 0
    with pytest.raises(ValueError, match=r'^invalid configuration: wheel_names must have at '
                                         rf'most {MAX_WHEELS} values \(one per wheel, at most '
                                         rf'{MAX_WHEELS} wheels\), got 20000'):
        config_from_parameters({'wheel_names': names})
    assert _CountedList.walks == 0             # refused on len(): no element, no pair


def test_every_per_wheel_list_is_bounded_by_the_wheel_count():
    bounded = [p.name for p in PARAMETERS if p.per_wheel is not None]
    assert {'wheel_names', 'enabled', 'max_torque', 'wheel_speed_targets',
            'wheel_axes'} <= set(bounded)
    for name in bounded:
        spec = PARAMETERS_BY_NAME[name]
        value = [spec.default[0] if spec.default else {'string': 'a', 'bool': True}.get(
            spec.element_type, 1.0)] * (MAX_WHEELS * spec.per_wheel + 1)
        norm, reasons = spec.check(value)
        assert norm is None and len(reasons) == 1 and name in reasons[0], name


def test_repeated_names_are_found_in_one_pass_and_listed_once():
    # every wheel repeated: the reason lists each repeated name once, sorted
    names = [f'w{k % 4}' for k in range(MAX_WHEELS)]
    with pytest.raises(ValueError, match=r'wheel_names must be unique, repeated: '
                                         r"\['w0', 'w1', 'w2', 'w3'\]"):
        config_from_parameters({'symmetric.count': MAX_WHEELS, 'wheel_names': names})


def test_a_name_must_be_a_short_ros_name_token_and_every_reason_is_gathered():
    names = ['rw1', 'a' * (MAX_NAME_LENGTH + 1), 'rw 3', '4wheel', 'rw5', 'rw5']
    with pytest.raises(ValueError) as err:
        config_from_parameters({'wheel_names': names, 'max_torque': [-1.0]})
    text = str(err.value)
    assert '\n' not in text and text.startswith('invalid configuration: ')
    assert f'wheel_names must be at most {MAX_NAME_LENGTH} characters long, element(s) [1]' \
        in text
    assert "element(s) [2, 3] are not: ['rw 3', '4wheel']" in text
    assert "wheel_names must be unique, repeated: ['rw5']" in text
    assert 'max_torque elements must be in' in text            # the other reasons too
    ok = config_from_parameters({'wheel_names': ['rw_x', '_b', 'C3', 'd', 'e', 'f' * 64]})
    assert ok.wheel_names[0] == 'rw_x'


def test_a_huge_integer_for_a_double_is_a_reason_not_an_overflow():
    with pytest.raises(ValueError, match=r'max_torque must contain only finite numbers'):
        config_from_parameters({'max_torque': [10 ** 400]})


# ---------------------------------------------------------------------- the lock
def test_the_lock_and_the_input_options_are_read_only_and_each_spec_says_how_it_tightens():
    for name in ('lock', 'wheel_enabled_topic', 'reset_counters_service'):
        assert PARAMETERS_BY_NAME[name].read_only
    assert PARAMETERS_BY_NAME['lock'].choices == LOCKS and LOCKS[0] == 'none'
    assert all(p.tighten in TIGHTEN for p in PARAMETERS)
    kinds = {p.name: p.tighten for p in PARAMETERS if p.tighten != 'fixed'}
    assert kinds == {'max_torque': 'lower', 'max_momentum': 'lower', 'power_limit': 'lower',
                     'max_speed': 'lower', 'enabled': 'fewer', 'allocation_law': 'free',
                     'blend_k': 'free', 'null_space.gain': 'lower',
                     'momentum_limit_margin': 'higher'}


def test_the_docs_table_says_what_a_locked_change_may_do():
    assert PARAMETERS_BY_NAME['max_torque'].lock_text() == (
        'Under lock tighten_only: lower only, never above its start-up value (per wheel).')
    assert '0, none, is the loosest' in PARAMETERS_BY_NAME['power_limit'].lock_text()
    assert PARAMETERS_BY_NAME['control_rate_hz'].lock_text() == ''       # fixed
    assert PARAMETERS_BY_NAME['lock'].lock_text() == ''                  # read-only
    table = parameter_table_markdown()
    assert sum('Under lock tighten_only' in line for line in table.splitlines()) == sum(
        1 for p in PARAMETERS if p.tighten != 'fixed' and not p.read_only)


def _locked(lock, **values):
    return config_from_parameters({'lock': lock, **values})


SIX_OFF = [True] * 5 + [False]                 #: rw6 disabled


@pytest.mark.parametrize('change, reason', [
    ({'max_torque': [5.0]}, 'refused by lock tighten_only: max_torque 5 above its start-up '
                            'value 0.2'),
    ({'max_torque': [0.2] * 5 + [0.3]}, "above its start-up value 0.2 (wheel(s) ['rw6'])"),
    ({'max_momentum': [8.0]}, 'max_momentum 8 above its start-up value 4'),
    ({'null_space.gain': 1.0}, 'null_space.gain 1 above its start-up value'),
    ({'momentum_limit_margin': 0.0}, 'momentum_limit_margin 0 below its start-up value'),
    ({'control_rate_hz': 10.0}, 'control_rate_hz cannot change (fixed under this lock'),
    ({'symmetric.count': 5}, 'symmetric.count cannot change'),
    ({'health.mode': 'disable'}, 'health.mode cannot change'),
])
def test_tighten_only_refuses_a_loosening_naming_the_lock(change, reason):
    start = _locked('tighten_only', **{'null_space.gain': 0.1})
    values = dict(start.parameters(), **change)
    reasons = lock_reasons(start, start, config_from_parameters(values))
    assert len(reasons) == 1 and reason in reasons[0], reasons
    assert reasons[0].startswith('refused by lock tighten_only: ')


@pytest.mark.parametrize('change', [
    {'max_torque': [0.1]}, {'max_torque': [0.2] * 5 + [0.05]}, {'max_momentum': [1.0]},
    {'power_limit': [15.0]},                       # 0 (none) to a limit: tighter
    {'max_speed': [190.0]}, {'null_space.gain': 0.0}, {'momentum_limit_margin': 0.2},
    {'allocation_law': 'l2'}, {'allocation_law': 'blend', 'blend_k': 0.7},
    {'enabled': SIX_OFF},
])
def test_tighten_only_lets_a_tightening_through(change):
    start = _locked('tighten_only', **{'null_space.gain': 0.1})
    values = dict(start.parameters(), **change)
    assert lock_reasons(start, start, config_from_parameters(values)) == []


def test_tighten_only_judges_against_the_start_up_value_not_the_one_in_force():
    start = _locked('tighten_only')
    lowered = _locked('tighten_only', max_torque=[0.1])
    back = _locked('tighten_only', max_torque=[0.15])         # above now, below start-up
    assert lock_reasons(start, lowered, back) == []
    assert lock_reasons(lowered, lowered, back)               # started at 0.1: refused


def test_tighten_only_enables_a_wheel_again_only_when_it_started_enabled_and_did_not_fail():
    start = _locked('tighten_only')
    off = _locked('tighten_only', enabled=SIX_OFF)
    on = _locked('tighten_only')
    assert lock_reasons(start, off, on) == []                 # an operator's disable undone
    refused = lock_reasons(start, off, on, failed=['rw6'])    # the health monitor failed it
    assert refused == ['refused by lock tighten_only: enabled would enable '
                       "['rw6'] (disabled at start-up or failed): wheels may only be disabled"]
    assert lock_reasons(off, off, on)                         # disabled at start-up


def test_frozen_allows_only_disabling_wheels():
    start = _locked('frozen')
    off = _locked('frozen', enabled=SIX_OFF)
    assert lock_reasons(start, start, off) == []
    assert lock_reasons(start, off, start) == [
        "refused by lock frozen: enabled would enable ['rw6'] (disabled now): wheels may only be "
        'disabled']
    for change in ({'max_torque': [0.1]}, {'allocation_law': 'l2'}, {'blend_k': 0.5}):
        reasons = lock_reasons(start, start, _locked('frozen', **change))
        assert len(reasons) == 1 and reasons[0].startswith('refused by lock frozen: ')


def test_no_lock_refuses_nothing():
    start = config_from_parameters({})
    loose = config_from_parameters({'max_torque': [100.0], 'control_rate_hz': 5.0})
    assert lock_reasons(start, start, loose) == []
    assert np.all(loose.tau_max == 100.0)
