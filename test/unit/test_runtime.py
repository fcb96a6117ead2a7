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
Every input rule of the runtime core, in process (no DDS; the whole file runs in about a second).

Messages are plain data with the field names of the ROS messages (``types.SimpleNamespace``);
the reference for a wheel command is the allocation step called directly with the inputs the
rule should have given it.
"""

import math
import shutil
from types import SimpleNamespace
from typing import Optional

import numpy as np
import pytest
from rw_allocator.config.config import config_from_parameters
from rw_allocator.control.step import StepInputs, StepState
from rw_allocator.control.wheel_limits import applied_torque, torque_bounds
from rw_allocator.runtime.allocator_runtime import (
    AllocatorRuntime, build_step, Candidate, CommandOutput, ConfigOutput, DEADLINE_NOTE,
    DiagnosticOutput, NS, ParameterRequest, Rejection, StatusOutput, TimerOutput)
from rw_allocator.runtime.config_topic import config_yaml
from rw_allocator.runtime.status import INPUT_FAULTS, STATUS_FIELDS, STATUS_INDEX, STATUS_NAMES

#: The allocation steps built so far, by the parameters of their configuration: a step is
#: a pure function of its configuration, and the tests apply the same few hundreds of times.
_STEPS: dict = {}


@pytest.fixture(autouse=True)
def _shared_steps(monkeypatch):
    """Build each configuration's allocation step once for the module (steps keep no state)."""
    from rw_allocator.runtime import snapshot

    def shared(config):
        key = repr(sorted(config.parameters().items()))
        step = _STEPS.get(key)
        if step is None:
            step = _STEPS[key] = build_step(config)
        return step
    monkeypatch.setattr(snapshot, 'build_step', shared)


T0 = 1_700_000_000 * NS                     #: start time [ns], a plausible epoch time
MS = 1_000_000                              #: one millisecond [ns]
FIELD = STATUS_INDEX
NAMES = ('rw1', 'rw2', 'rw3', 'rw4', 'rw5', 'rw6')
TORQUE_B = (0.03, -0.08, 0.05)              #: inside the default torque envelope [N m]
SPEEDS = np.array([12.0, -30.0, 45.0, -5.0, 60.0, -70.0])   #: [rad/s]


# ---------------------------------------------------------------------- message stand-ins
def stamp(t_ns: int) -> SimpleNamespace:
    """Return a builtin_interfaces/Time stand-in."""
    return SimpleNamespace(sec=t_ns // NS, nanosec=t_ns % NS)


def vector3(v, t_ns: int = 0) -> SimpleNamespace:
    """Return a geometry_msgs/Vector3Stamped stand-in (stamp 0: "now")."""
    x, y, z = (float(c) for c in v)
    return SimpleNamespace(header=SimpleNamespace(stamp=stamp(t_ns)),
                           vector=SimpleNamespace(x=x, y=y, z=z))


def joint_state(names, velocity, t_ns: int = 0) -> SimpleNamespace:
    """Return a sensor_msgs/JointState stand-in."""
    return SimpleNamespace(header=SimpleNamespace(stamp=stamp(t_ns)), name=list(names),
                           velocity=list(velocity))


def array(data) -> SimpleNamespace:
    """Return a std_msgs Float64MultiArray / UInt8MultiArray stand-in."""
    return SimpleNamespace(data=list(data))


def parameter_event(node: str, **values) -> SimpleNamespace:
    """Return an rcl_interfaces/ParameterEvent stand-in (doubles, double arrays, strings)."""
    params = []
    for name, value in values.items():
        name = name.replace('__', '.')
        if isinstance(value, str):
            pv = SimpleNamespace(type=4, string_value=value)
        elif isinstance(value, (list, tuple)):
            pv = SimpleNamespace(type=8, double_array_value=[float(x) for x in value])
        else:
            pv = SimpleNamespace(type=3, double_value=float(value))
        params.append(SimpleNamespace(name=name, value=pv))
    return SimpleNamespace(node=node, new_parameters=[], changed_parameters=params,
                           deleted_parameters=[])


# ---------------------------------------------------------------------- helpers
def runtime(**params) -> AllocatorRuntime:
    """Return a runtime on the default six-wheel configuration with some parameters set."""
    return AllocatorRuntime(config_from_parameters(params), T0)


def of(outputs, kind=None) -> list:
    """Return the records of one type, in order."""
    return [o for o in outputs if kind is None or isinstance(o, kind)]


def answer(outputs) -> np.ndarray:
    """Return the wheel torque command of a handler's outputs (exactly one)."""
    cmds = of(outputs, CommandOutput)
    assert len(cmds) == 1, outputs
    return cmds[0].torques


def expected(rt: AllocatorRuntime, torque_B, speeds=None, tach_age=math.inf) -> np.ndarray:
    """Return the step's wheel torques for these inputs (a fresh step of the same config)."""
    kw = {} if speeds is None else {'wheel_speeds': np.asarray(speeds), 'tach_age': tach_age}
    return build_step(rt.config).step(StepInputs(torque_B=np.asarray(torque_B, float), **kw),
                                      StepState())[0]


def rejected(outputs, kind: str) -> Rejection:
    """
    Return the one rejection of a handler's outputs, of this kind.

    Diagnostics come with it only when the level changes to ERROR (the first rejection since
    the last status); then they name it.
    """
    rej = of(outputs, Rejection)
    assert [r.kind for r in rej] == [kind], outputs
    diag = of(outputs, DiagnosticOutput)
    assert len(diag) <= 1, outputs
    for d in diag:
        assert d.level == 'ERROR', outputs
        assert d.message.startswith(f'rejected input ({kind}: ')
        assert d.key_values[f'rejected.{kind}'] != '0'
    return rej[0]


def status(outputs) -> np.ndarray:
    """Return the allocation_status values of a handler's outputs."""
    (st,) = of(outputs, StatusOutput)
    return np.array(st.values)


# ---------------------------------------------------------------------- commands
def test_a_command_is_answered_first_and_equals_the_step():
    rt = runtime()
    out = rt.handle_torque(T0 + MS, vector3(TORQUE_B))
    assert [type(o) for o in out] == [CommandOutput, StatusOutput, DiagnosticOutput]
    assert all(o.t_ns == T0 + MS for o in out)
    np.testing.assert_array_equal(answer(out), expected(rt, TORQUE_B))
    assert out[0].wheel_names == NAMES and out[0].speeds is None
    assert len(out[1].values) == len(STATUS_FIELDS) and np.isfinite(out[1].values).all()
    assert out[2].level == 'WARN'            # no wheel speeds: null-space feedback off
    assert rt.steps == (1, 0) and rt.snapshot.report is not None


@pytest.mark.parametrize('offset_s, kind', [
    (0.0, None),                    # zero stamp means "now"
    (0.05, None),                   # ahead, within stamp_tolerance 0.1 s
    (0.2, 'future_stamp'),          # ahead beyond the tolerance
    (-5.0, None),                   # old, but not before the previous stamp
])
def test_stamps_in_the_future(offset_s, kind):
    rt = runtime()
    now = T0 + 10 * NS
    t = 0 if offset_s == 0.0 else now + int(offset_s * NS)
    out = rt.handle_torque(now, vector3(TORQUE_B, t))
    if kind is None:
        assert of(out, Rejection) == [] and len(of(out, CommandOutput)) == 1
    else:
        assert 'torque_command stamped 0.200 s ahead' in rejected(out, kind).text
        assert of(out, CommandOutput) == of(out, StatusOutput) == [] and rt.faults[kind] == 1


def test_stamps_going_backwards_beyond_the_tolerance_are_rejected_per_topic():
    rt = runtime(stamp_tolerance=0.05)
    now = T0 + 10 * NS
    assert of(rt.handle_torque(now, vector3(TORQUE_B, now)), Rejection) == []
    # 40 ms back: within the tolerance
    assert of(rt.handle_torque(now, vector3(TORQUE_B, now - 40 * MS)), Rejection) == []
    out = rt.handle_torque(now, vector3(TORQUE_B, now - 60 * MS))
    assert '0.060 s before the previous one' in rejected(out, 'stamp_backwards').text
    # another topic has its own history; a zero stamp is never checked
    assert of(rt.handle_feedforward(now, vector3((0, 0, 0), now - NS)), Rejection) == []
    assert of(rt.handle_torque(now, vector3(TORQUE_B, 0)), Rejection) == []
    assert rt.faults['stamp_backwards'] == 1


# ---------------------------------------------------------------------- wheel speeds
def test_tach_age_is_command_time_minus_the_speeds_stamp():
    rt = runtime()
    t_speeds = T0 + NS
    assert rt.handle_joint_state(t_speeds + 3 * MS, joint_state(NAMES, SPEEDS, t_speeds)) == []
    now = t_speeds + 20 * MS
    out = rt.handle_torque(now, vector3(TORQUE_B))
    assert status(out)[FIELD['tach_age']] == pytest.approx(0.020, abs=1e-12)
    assert status(out)[FIELD['tach_fresh']] == 1.0
    np.testing.assert_array_equal(answer(out), expected(rt, TORQUE_B, SPEEDS, 0.020))
    # a zero stamp and the array topic: the receive time
    rt.handle_joint_state(now + 5 * MS, joint_state(NAMES, SPEEDS))
    assert status(rt.handle_torque(now + 15 * MS, vector3(TORQUE_B)))[
        FIELD['tach_age']] == pytest.approx(0.010, abs=1e-12)
    rt.handle_speed_array(now + 20 * MS, array(SPEEDS))
    assert status(rt.handle_torque(now + 21 * MS, vector3(TORQUE_B)))[
        FIELD['tach_age']] == pytest.approx(0.001, abs=1e-12)


def test_stale_tach_turns_the_null_space_feedback_off_and_warns():
    rt = runtime(tach_timeout=0.1)
    rt.handle_speed_array(T0, array(SPEEDS))
    fresh = rt.handle_torque(T0 + 50 * MS, vector3(TORQUE_B))
    assert status(fresh)[FIELD['tach_fresh']] == 1.0
    assert status(fresh)[FIELD['null_space_torque_norm']] > 0.0
    stale = rt.handle_torque(T0 + 150 * MS, vector3(TORQUE_B))
    assert status(stale)[FIELD['tach_fresh']] == 0.0
    assert status(stale)[FIELD['null_space_torque_norm']] == 0.0
    np.testing.assert_array_equal(answer(stale), expected(rt, TORQUE_B))   # feed-forward only
    (diag,) = of(stale, DiagnosticOutput)    # the level changed (OK -> WARN): at once
    assert diag.level == 'WARN' and 'no fresh wheel speeds' in diag.message


def test_joint_state_names_match_in_any_order_extra_names_ignored():
    rt = runtime()
    order = [4, 0, 5, 2, 1, 3]
    names = [NAMES[k] for k in order] + ['other_joint']
    speeds = [SPEEDS[k] for k in order] + [999.0]
    assert rt.handle_joint_state(T0, joint_state(names, speeds)) == []
    np.testing.assert_array_equal(rt.snapshot.speeds, SPEEDS)
    out = rt.handle_torque(T0 + MS, vector3(TORQUE_B))
    np.testing.assert_array_equal(answer(out), expected(rt, TORQUE_B, SPEEDS, 0.001))


def test_joint_state_missing_names_and_length_mismatch_are_rejected():
    rt = runtime()
    out = rt.handle_joint_state(T0, joint_state(NAMES[:5], SPEEDS[:5]))
    assert "wheel_speeds lacks ['rw6']" in rejected(out, 'joint_names').text
    out = rt.handle_joint_state(T0, joint_state(NAMES, SPEEDS[:4]))
    assert 'has 4 velocities for 6 names' in rejected(out, 'wrong_length').text
    assert rt.snapshot.speeds is None


def test_speed_array_must_have_one_value_per_wheel():
    rt = runtime()
    out = rt.handle_speed_array(T0, array(SPEEDS[:5]))
    assert 'has 5 values, expected 6' in rejected(out, 'wrong_length').text
    assert rt.handle_speed_array(T0, array(SPEEDS)) == []


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_values_are_rejected_on_every_input(bad):
    rt = runtime()
    v = (0.01, bad, 0.0)
    for handler in (rt.handle_torque, rt.handle_momentum, rt.handle_feedforward):
        out = handler(T0, vector3(v))
        assert 'has NaN or Inf' in rejected(out, 'nonfinite').text
    speeds = SPEEDS.copy()
    speeds[2] = bad
    rejected(rt.handle_joint_state(T0, joint_state(NAMES, speeds)), 'nonfinite')
    rejected(rt.handle_speed_array(T0, array(speeds)), 'nonfinite')
    assert rt.faults['nonfinite'] == 5 and rt.steps == (0, 0)
    assert not rt.momentum_mode and rt.snapshot.speeds is None


# ---------------------------------------------------------------------- feed-forward
def test_feedforward_is_added_until_its_timeout():
    rt = runtime(feedforward_timeout=0.2)
    ff = np.array([0.01, 0.02, -0.03])
    assert rt.handle_feedforward(T0, vector3(ff)) == []
    out = rt.handle_torque(T0 + 200 * MS, vector3(TORQUE_B))     # exactly at the timeout
    np.testing.assert_array_equal(answer(out), expected(rt, np.add(TORQUE_B, ff)))
    out = rt.handle_torque(T0 + 201 * MS, vector3(TORQUE_B))     # older: dropped
    np.testing.assert_array_equal(answer(out), expected(rt, TORQUE_B))


# ---------------------------------------------------------------------- wheel_enabled
def test_wheel_enabled_asks_for_the_enabled_parameter():
    rt = runtime()
    (req,) = rt.handle_wheel_enabled(T0, array([1, 1, 1, 1, 0, 1]))
    assert isinstance(req, ParameterRequest) and req.fault == 'invalid_enable'
    assert dict(req.changes) == {'enabled': [True, True, True, True, False, True]}
    assert rt.config.enabled.all()                  # nothing applied until routed
    (announced,) = rt.change_parameters(req.t_ns, req.changes, req.fault)
    assert isinstance(announced, ConfigOutput) and announced.config is rt.config
    assert rt.config.enabled.tolist() == [True] * 4 + [False, True]
    u = answer(rt.handle_torque(T0 + MS, vector3(TORQUE_B)))
    assert u[4] == 0.0
    np.testing.assert_array_equal(u, expected(rt, TORQUE_B))


def test_wheel_enabled_of_the_wrong_length_is_rejected():
    rt = runtime()
    out = rt.handle_wheel_enabled(T0, array([1, 1, 1]))
    assert 'has 3 values, expected 6' in rejected(out, 'wrong_length').text
    assert of(out, ParameterRequest) == []


def test_wheel_enabled_may_leave_the_wheels_rank_deficient():
    rt = runtime()
    # rw1 and rw4 of the six-wheel array are coplanar with the x axis: rank 2
    (req,) = rt.handle_wheel_enabled(T0, array([1, 0, 0, 1, 0, 0]))
    assert of(rt.change_parameters(req.t_ns, req.changes, req.fault), ConfigOutput)
    assert rt.config.active_rank == 2
    out = rt.handle_torque(T0 + MS, vector3(TORQUE_B))
    (diag,) = of(out, DiagnosticOutput)
    assert diag.level == 'ERROR' and 'enabled wheels span rank 2' in diag.message
    assert diag.key_values['rank'] == '2' and diag.key_values['disabled_wheels'] == (
        'rw2 rw3 rw5 rw6')
    u = answer(out)
    assert np.count_nonzero(u) <= 2 and np.all(np.isfinite(u))
    (st,) = of(out, StatusOutput)
    assert np.abs(st.unallocated_torque_B[1]) > 0.0                # y is lost
    assert status(out)[FIELD['unallocated_norm']] == pytest.approx(
        np.linalg.norm(st.unallocated_torque_B), rel=1e-12)


def test_a_refused_request_is_counted_as_its_fault():
    # the node's parameter server refused the request: the shell hands the reason back
    rt = runtime()
    out = rt.reject(T0, 'invalid_enable', 'parameter server said no')
    assert rejected(out, 'invalid_enable').text == 'parameter server said no'
    assert rt.faults['invalid_enable'] == 1


# ---------------------------------------------------------------------- parameter events
def test_parameter_events_of_this_node_and_of_table_parameters_only():
    rt = runtime()
    assert rt.handle_parameter_event(T0, parameter_event('/other_node', blend_k=0.5)) == []
    assert rt.handle_parameter_event(
        T0, parameter_event('/allocator_node', use_sim_time=1.0)) == []
    assert rt.config.blend_k == 0.0 and rt.faults['invalid_input'] == 0
    (announced,) = rt.handle_parameter_event(T0, parameter_event(
        '/allocator_node', allocation_law='blend', blend_k=0.5))
    assert isinstance(announced, ConfigOutput) and announced.config is rt.config
    assert (rt.config.law, rt.config.blend_k) == ('blend', 0.5)
    # the same values again (an event repeating them): nothing changed, nothing announced
    assert rt.handle_parameter_event(T0, parameter_event(
        '/allocator_node', allocation_law='blend', blend_k=0.5)) == []
    # a value the configuration refuses: counted, the configuration stays
    out = rt.handle_parameter_event(T0, parameter_event('/allocator_node',
                                                        max_torque=[0.1, 0.2]))
    assert 'max_torque must have 1 or 6 values' in rejected(out, 'invalid_input').text
    assert rt.config.tau_max.tolist() == [0.2] * 6


def test_parameter_events_of_a_namespaced_node():
    rt = AllocatorRuntime(config_from_parameters({}), T0, '/sat1/allocator_node')
    assert rt.handle_parameter_event(T0, parameter_event('/allocator_node', blend_k=0.5)) == []
    rt.handle_parameter_event(T0, parameter_event('/sat1/allocator_node', blend_k=0.25))
    assert rt.config.blend_k == 0.25


# ---------------------------------------------------------------------- timers
def test_momentum_mode_ticks_at_control_rate_until_a_torque_command():
    rt = runtime(control_rate_hz=20.0, diagnostics_rate_hz=0.1)
    rt.handle_speed_array(T0, array(SPEEDS))
    # the first momentum command starts the control timer
    assert rt.handle_momentum(T0 + 10 * MS, vector3((0.2, -0.1, 0.3))) == [
        TimerOutput(T0 + 10 * MS, True, 50 * MS)]
    assert rt.momentum_mode
    assert rt.handle_momentum(T0 + 11 * MS, vector3((0.2, -0.1, 0.3))) == []
    out = rt.advance(T0 + 10 * MS + NS)
    ticks = of(out, CommandOutput)
    assert [o.t_ns for o in ticks] == [T0 + 10 * MS + k * 50 * MS for k in range(1, 21)]
    assert [o.stamp_ns for o in ticks] == [o.t_ns for o in ticks]    # stamped at the tick
    assert all(o.speeds is not None and o.speeds.shape == (6,) for o in ticks)
    assert all(status([o])[FIELD['mode']] == 2.0 for o in of(out, StatusOutput))
    assert rt.steps == (0, 20)
    out = rt.handle_torque(T0 + 2 * NS, vector3(TORQUE_B))
    assert not rt.momentum_mode and status(out)[FIELD['mode']] == 1.0
    # the torque command's answer comes first, then the control timer stops
    assert out[:2] == [out[0], TimerOutput(T0 + 2 * NS, False, 50 * MS)]
    assert isinstance(out[0], CommandOutput)
    assert of(rt.advance(T0 + 4 * NS), CommandOutput) == []      # no more ticks
    assert rt.steps == (1, 20)


def test_the_first_momentum_tick_is_the_step_with_dt_of_the_control_rate():
    rt = runtime(control_rate_hz=100.0)
    step = build_step(rt.config)
    H0 = np.array([0.5, -0.2, 0.3])
    h0 = step.step(StepInputs(momentum_B=H0), StepState())[2].momentum_commands
    speeds = h0 / rt.config.inertia
    rt.handle_speed_array(T0, array(speeds))
    H = H0 + np.array([0.002, 0.001, -0.001])
    rt.handle_momentum(T0, vector3(H))
    (tick,) = of(rt.advance(T0 + 10 * MS), CommandOutput)
    u = step.step(StepInputs(momentum_B=H, wheel_speeds=speeds, tach_age=0.01, dt=0.01),
                  StepState())[0]
    np.testing.assert_allclose(tick.torques, u, rtol=0, atol=1e-15)


def test_diagnostics_run_at_their_rate_and_at_once_on_a_level_change():
    rt = runtime(diagnostics_rate_hz=4.0)
    out = rt.advance(T0 + 2 * NS)
    assert [o.t_ns for o in of(out, DiagnosticOutput)] == [T0 + k * 250 * MS
                                                           for k in range(1, 9)]
    assert of(out, DiagnosticOutput)[0].message == 'waiting for commands'
    rt.handle_speed_array(T0 + 2 * NS, array(np.zeros(6)))
    # the first step is OK like 'waiting for commands': the level did not change
    first = rt.handle_torque(T0 + 2 * NS + MS, vector3((0.001, 0.0, 0.0)))
    assert of(first, DiagnosticOutput) == []
    # the same flags again: no status outside the timer
    assert of(rt.handle_torque(T0 + 2 * NS + 2 * MS, vector3((0.001, 0.0, 0.0))),
              DiagnosticOutput) == []
    # outside the envelope: WARN at once, and counted
    far = rt.handle_torque(T0 + 2 * NS + 3 * MS, vector3((5.0, 0.0, 0.0)))
    (diag,) = of(far, DiagnosticOutput)
    assert diag.level == 'WARN' and 'outside the envelope' in diag.message
    assert rt.scaled_commands == 1 and rt.faults == dict.fromkeys(INPUT_FAULTS, 0)
    assert diag.key_values['scaled_commands'] == '1'
    assert 'rejected.out_of_envelope' not in diag.key_values
    assert status(far)[FIELD['scaled']] == 1.0 and status(first)[FIELD['scaled']] == 0.0


def test_a_missed_tach_deadline_warns_until_the_next_speeds():
    rt = runtime()
    rt.handle_speed_array(T0, array(SPEEDS))
    (diag,) = rt.handle_tach_deadline(T0 + MS)
    assert diag.level == 'WARN' and diag.message == DEADLINE_NOTE
    assert diag.key_values['tach_deadline_missed'] == 'True'
    assert diag.key_values['tach_age_s'] == 'none' and diag.key_values['tach_state'] == 'stale'
    out = rt.handle_torque(T0 + 2 * MS, vector3(TORQUE_B))
    assert status(out)[FIELD['tach_fresh']] == 0.0
    rt.handle_speed_array(T0 + 3 * MS, array(SPEEDS))
    assert not rt.deadline_missed
    assert status(rt.handle_torque(T0 + 4 * MS, vector3(TORQUE_B)))[FIELD['tach_fresh']] == 1.0


# ---------------------------------------------------------------------- counters, guards
def test_counters_count_each_kind_and_survive_a_reconfiguration():
    rt = runtime()
    rt.handle_torque(T0, vector3((math.nan, 0, 0)))
    rt.handle_speed_array(T0, array([1.0]))
    rt.handle_torque(T0 + MS, vector3(TORQUE_B))
    assert rt.faults == {**dict.fromkeys(INPUT_FAULTS, 0), 'nonfinite': 1, 'wrong_length': 1}
    rt.apply(rt.prepare({'symmetric.count': 4}))
    assert rt.faults['nonfinite'] == 1 and rt.steps == (1, 0)
    assert rt.diagnostics_at(T0 + 2 * MS).key_values['rejected.nonfinite'] == '1'


def test_a_command_that_overflows_with_the_feedforward_is_never_published():
    # a finite command plus a finite feed-forward that overflow together: the step refuses
    # the infinite sum as its input (it never allocates it into NaN torques)
    rt = runtime()
    rt.handle_feedforward(T0, vector3((1.7e308, 0.0, 0.0)))
    with np.errstate(over='ignore', invalid='ignore'):
        out = rt.handle_torque(T0 + MS, vector3((1.7e308, 0.0, 0.0)))
    assert of(out, CommandOutput) == of(out, StatusOutput) == []
    assert rejected(out, 'invalid_input').text.startswith('torque_B must be 3 finite values')
    assert rt.faults['invalid_input'] == 1 and rt.faults['nonfinite_output'] == 0
    assert rt.steps == (0, 0)
    assert rt.snapshot.report is None                # nothing of it was kept


# ---------------------------------------------------------------------- reconfiguration
def _cycle_diagnostics(rt: AllocatorRuntime, t: int) -> list:
    """Run the diagnostics timer past three periods and format every status."""
    out = rt.advance(t + 3 * rt.snapshot.diagnostics_period_ns + MS)
    diags = of(out, DiagnosticOutput)
    assert len(diags) >= 2
    return [d.key_values for d in diags]


@pytest.mark.parametrize('change, n', [
    ({'symmetric.count': 8}, 8),                                 # 6 -> 8 wheels
    ({'symmetric.count': 4}, 4),                                 # 6 -> 4 wheels
    ({'wheel_axes': [1, 0, 0, 0, 1, 0, 0, 0, 1, 1, 1, 1, -1, 1, 1]}, 5),   # 6 -> 5, explicit
])
def test_the_wheel_count_changes_after_commands_both_directions(change, n):
    # the diagnostics timer read the old report against the new wheels
    rt = runtime()
    rt.handle_speed_array(T0, array(SPEEDS))
    rt.handle_torque(T0 + MS, vector3(TORQUE_B))
    rt.handle_torque(T0 + 2 * MS, vector3((0.3, 0.3, 0.3)))     # a saturated facet too
    rt.apply(rt.prepare(change))
    assert rt.config.n == n and rt.snapshot.report is None       # no report of other wheels
    assert rt.snapshot.speeds is None                           # speeds of other wheels
    for kv in _cycle_diagnostics(rt, T0 + 2 * MS):
        assert 'mode' not in kv and kv['enabled_wheels'].count('rw') == n
    out = rt.handle_torque(T0 + NS, vector3(TORQUE_B))
    assert answer(out).shape == (n,)
    np.testing.assert_array_equal(answer(out), expected(rt, TORQUE_B))
    assert len(status(out)) == len(STATUS_FIELDS)                # whatever the wheel count
    (st,) = of(out, StatusOutput)
    assert st.config is rt.config and st.wheel_status_fields()[0] == list(rt.config.wheel_names)
    # and back to six, from the new count: the other direction
    rt.apply(rt.prepare({'wheel_axes': [], 'symmetric.count': 6}))
    _cycle_diagnostics(rt, T0 + NS)
    assert answer(rt.handle_torque(T0 + 3 * NS, vector3(TORQUE_B))).shape == (6,)


def test_a_change_that_keeps_the_wheels_keeps_the_report():
    # the last report describes these same wheels: diagnostics keep reporting it (WARN: no
    # tach); only a change of the wheels drops it
    rt = runtime()
    rt.handle_torque(T0 + MS, vector3(TORQUE_B))
    report = rt.snapshot.report
    assert report is not None
    rt.apply(rt.prepare({'margin_warn': 0.2}))
    assert rt.snapshot.report is report and rt.config.margin_warn == 0.2
    diag = rt.diagnostics_at(T0 + 2 * MS)
    assert diag.level == 'WARN' and 'no fresh wheel speeds' in diag.message
    assert diag.key_values['mode'] == 'torque'


def test_prepare_validates_the_whole_candidate_and_applies_nothing():
    rt = runtime()
    before = rt.snapshot
    # what the step refuses is refused as a configuration, nothing raised later
    with pytest.raises(ValueError, match=r'^invalid configuration: wheel_inertia must not '
                                         r'differ by more than a factor'):
        rt.prepare({'wheel_inertia': [1.0] * 5 + [1e-10]})
    with pytest.raises(ValueError, match=r'^invalid configuration: wheel_names must have 0 or '
                                         r'4 values \(one per wheel\), got 6'):
        rt.prepare({'symmetric.count': 4, 'wheel_names': list(NAMES)})
    assert rt.snapshot is before
    candidate = rt.prepare({'symmetric.count': 4})
    assert rt.snapshot is before and candidate.step.n == 4       # tables built, not applied


def test_random_interleavings_keep_outputs_consistent_with_the_configuration():
    # commands, bad inputs, reconfigurations and timers in a seeded random order: every
    # output has the shape of the configuration in force when it was produced
    rng = np.random.default_rng(8)
    rt = runtime()
    counts = (3, 4, 5, 6, 8)
    t = T0
    for _ in range(600):
        t += int(rng.integers(1, 80)) * MS
        n = rt.config.n
        names = rt.config.wheel_names
        action = rng.integers(0, 9)
        if action == 0:
            rt.apply(rt.prepare({'symmetric.count': int(rng.choice(counts)), 'enabled': []}))
            continue
        if action == 1:
            out = rt.handle_momentum(t, vector3(rng.normal(size=3) * 0.2))
        elif action == 2:
            out = rt.handle_speed_array(t, array(rng.normal(size=int(rng.choice(counts))) * 50))
        elif action == 3:
            out = rt.handle_joint_state(t, joint_state(names, rng.normal(size=n) * 50, t))
        elif action == 4:
            flags = rng.integers(0, 2, size=n)
            out = []
            for o in rt.handle_wheel_enabled(t, array(flags)):
                out += rt.change_parameters(o.t_ns, o.changes, o.fault)
        elif action == 5:
            out = rt.handle_torque(t, vector3((math.nan, 0.0, 0.0)))
        else:
            out = rt.handle_torque(t, vector3(rng.normal(size=3) * 0.1))
        out += rt.advance(t)
        for o in out:
            if isinstance(o, CommandOutput):
                assert o.torques.shape == (rt.config.n,) == (len(o.wheel_names),)
            elif isinstance(o, StatusOutput):
                assert o.config is rt.config and len(o.values) == len(STATUS_FIELDS)
                names, position, velocity, effort = o.wheel_status_fields()
                assert len(names) == len(position) == len(effort) == rt.config.n
            elif isinstance(o, DiagnosticOutput):
                assert o.key_values['config_id'] == rt.config.config_id
    assert sum(rt.steps) > 100


# ---------------------------------------------------------------------- input rules
def test_a_joint_state_with_a_repeated_wheel_name_is_rejected_and_counted():
    # neither of the two readings may win: which one is the wheel's cannot be told
    rt = runtime()
    names = list(NAMES) + ['rw3']
    out = rt.handle_joint_state(T0, joint_state(names, list(SPEEDS) + [999.0]))
    assert "wheel_speeds repeats the name(s) ['rw3']" in rejected(out, 'joint_names').text
    assert rt.snapshot.speeds is None and rt.faults['joint_names'] == 1
    # a repeated name that is not a wheel's is as ambiguous: the message is malformed
    out = rt.handle_joint_state(T0 + MS, joint_state(list(NAMES) + ['x', 'x'],
                                                     list(SPEEDS) + [1.0, 2.0]))
    rejected(out, 'joint_names')
    assert rt.snapshot.speeds is None and rt.faults['joint_names'] == 2


def test_stale_speeds_neither_hold_wheels_at_the_momentum_limit_nor_feed_back():
    # speeds older than tach_timeout held the wheels indefinitely
    rt = runtime(tach_timeout=0.1)
    free = expected(rt, TORQUE_B)
    at_limit = np.sign(free) * rt.config.h_max / rt.config.inertia   # every wheel at h_max,
    rt.handle_speed_array(T0, array(at_limit))                       # driven further out
    fresh = rt.handle_torque(T0 + 50 * MS, vector3(TORQUE_B))
    (st,) = of(fresh, StatusOutput)
    assert np.all(st.report.saturation == 2)                  # SAT_MOMENTUM: held while fresh
    assert status(fresh)[FIELD['momentum_held_wheels']] == 6.0
    np.testing.assert_allclose(np.abs(st.momentum_fraction), 1.0, rtol=1e-12)
    assert np.all(answer(fresh) == 0.0)
    stale = rt.handle_torque(T0 + 150 * MS, vector3(TORQUE_B))
    np.testing.assert_array_equal(answer(stale), free)        # as if no speeds had come
    assert status(stale)[FIELD['saturated_wheels']] == 0.0
    assert of(stale, StatusOutput)[0].momentum_fraction is None    # no fresh speeds used
    assert status(stale)[FIELD['tach_fresh']] == 0.0
    assert status(stale)[FIELD['tach_age']] == pytest.approx(0.150, rel=1e-12)
    diag = rt.diagnostics_at(T0 + 160 * MS)
    assert diag.key_values['tach_state'] == 'stale'
    # one sentence says what is off, the note why
    assert diag.message == ('no fresh wheel speeds: null-space feedback and momentum limiting '
                            'off; tachometer stale (0.16 s > tach_timeout 0.1 s)')
    rt.handle_speed_array(T0 + 170 * MS, array(at_limit))     # fresh again: held again
    assert np.all(answer(rt.handle_torque(T0 + 171 * MS, vector3(TORQUE_B))) == 0.0)
    diag = rt.diagnostics_at(T0 + 172 * MS)
    assert diag.key_values['tach_state'] == 'fresh' and 'stale' not in diag.message


@pytest.mark.parametrize('send', [
    lambda rt, t: rt.handle_torque(t, vector3((math.nan, 0.0, 0.0))),       # NaN command
    lambda rt, t: rt.handle_speed_array(t, array([1.0, 2.0])),              # wrong length
    lambda rt, t: rt.handle_joint_state(t, joint_state(['a'], [1.0])),      # wrong names
], ids=['nan torque', 'short speeds', 'wrong names'])
def test_a_flood_of_bad_inputs_gives_diagnostics_at_their_rate_plus_one(send):
    # one ERROR /diagnostics per bad message (a NaN flood: ~470/s)
    rt = runtime(diagnostics_rate_hz=5.0)
    rate = 470
    diags = []
    for k in range(2 * rate):                                # 2 s of bad inputs at 470 Hz
        t = T0 + k * NS // rate
        diags += of(rt.advance(t) + send(rt, t), DiagnosticOutput)
    assert sum(rt.faults.values()) == 2 * rate               # every one counted
    # one at once (OK -> ERROR), standing for the first period; then the timer's 8
    # (0.4 s .. 1.8 s), all ERROR: one per period
    assert len(diags) == 9 and all(d.level == 'ERROR' for d in diags)
    assert diags[0].t_ns == T0 and [d.t_ns for d in diags[1:]] == [
        T0 + k * 200 * MS for k in range(2, 10)]
    # the flood stops: ERROR once more for the last rejections, then the level drops
    tail = of(rt.advance(T0 + 2600 * MS), DiagnosticOutput)
    assert [d.level for d in tail] == ['ERROR', 'OK', 'OK', 'OK']


def test_a_level_change_is_published_at_once_once_per_period():
    rt = runtime(diagnostics_rate_hz=0.1, tach_timeout=60.0)  # a period of 10 s
    far = vector3((5.0, 0.0, 0.0))                           # outside the envelope: WARN
    rt.handle_speed_array(T0, array(np.zeros(6)))
    # OK, as at the start: no change, nothing at once
    assert of(rt.handle_torque(T0 + MS, vector3(TORQUE_B)), DiagnosticOutput) == []
    (warn,) = of(rt.handle_torque(T0 + 2 * MS, far), DiagnosticOutput)
    assert warn.level == 'WARN' and warn.t_ns == T0 + 2 * MS
    for k in range(3, 50):                                   # still outside: no new status
        assert of(rt.handle_torque(T0 + k * MS, far), DiagnosticOutput) == []
    # back inside within the same period: its status went out; the next tick says OK
    assert of(rt.handle_torque(T0 + 50 * MS, vector3(TORQUE_B)), DiagnosticOutput) == []
    (ok,) = of(rt.advance(T0 + 10 * NS), DiagnosticOutput)
    assert ok.level == 'OK' and ok.t_ns == T0 + 10 * NS
    # that status stands for the period it begins; the one after is quiet: no tick at 20 s,
    # and a change after it goes out at once again
    assert of(rt.advance(T0 + 20 * NS), DiagnosticOutput) == []
    (warn,) = of(rt.handle_torque(T0 + 20 * NS + MS, far), DiagnosticOutput)
    assert warn.level == 'WARN'


def _at_most_one_per_period(diags, period_ns: int) -> None:
    """Check every window [t_i, t_j] of statuses i..j: j - i + 1 <= (t_j - t_i) / p + 2."""
    t = [d.t_ns for d in diags]
    for i in range(len(t)):
        for j in range(i, len(t)):
            assert j - i + 1 <= (t[j] - t[i]) / period_ns + 2, (i, j, t[i], t[j])


def test_alternating_good_and_bad_inputs_give_one_status_per_period():
    # NaN, outside-envelope and inside commands in turn changed the level at
    # every message, and each change went out at once: 400 statuses in 2 s at 5 Hz
    rt = runtime(diagnostics_rate_hz=5.0)
    good = (vector3((10.0, -0.02, 0.03)), vector3((0.01, -0.02, 0.03)))  # outside, inside
    diags = []
    for k in range(400):                                     # 2 s at 200 Hz
        t = T0 + k * 5 * MS
        out = rt.advance(t)
        out += rt.handle_torque(t, vector3((math.nan, 0.0, 0.0)) if k % 2 == 0
                                else good[(k // 2) % 2])
        diags += of(out, DiagnosticOutput)
    period = rt.snapshot.diagnostics_period_ns
    assert rt.faults['nonfinite'] == 200 and rt.scaled_commands == 100
    assert len(diags) <= 2 * NS / period + 2                 # 12 (was 400)
    _at_most_one_per_period(diags, period)
    # every status says that inputs were rejected since the one before
    assert all(d.level == 'ERROR' for d in diags)
    # the statuses never stop: no gap of two periods
    gaps = np.diff([T0] + [d.t_ns for d in diags] + [T0 + 400 * 5 * MS])
    assert gaps.max() <= 2 * period


def test_level_changes_of_every_kind_stay_within_one_per_period():
    # a seeded mix of every input kind, wheel-enable and state-file changes at random times
    rng = np.random.default_rng(11)
    rt = runtime(diagnostics_rate_hz=10.0, tach_timeout=0.05)
    t, diags = T0, []
    for _ in range(3000):
        t += int(rng.integers(0, 20)) * MS
        kind = int(rng.integers(0, 7))
        out = rt.advance(t)
        if kind == 0:
            out += rt.handle_torque(t, vector3((math.nan, 0, 0)))
        elif kind == 1:
            out += rt.handle_torque(t, vector3(rng.normal(size=3) * 0.5))
        elif kind == 2:
            out += rt.handle_speed_array(t, array(rng.normal(size=6) * 50))
        elif kind == 3:
            out += rt.handle_tach_deadline(t)
        elif kind == 4:
            out += rt.handle_state_write(t, None if rng.integers(0, 2) else 'disk full')
        elif kind == 5:
            out += rt.change_parameters(t, {'enabled': [bool(b) for b in rng.integers(
                0, 2, 6)]}, 'invalid_enable')
        else:
            out += rt.handle_joint_state(t, joint_state(['x'], [1.0]))
        diags += of(out, DiagnosticOutput)
    period = rt.snapshot.diagnostics_period_ns
    assert len(diags) > 0.9 * (t - T0) / period
    _at_most_one_per_period(diags, period)


def test_a_backward_clock_jump_resets_stamps_tach_and_timers_and_is_counted_once():
    # after /clock went back, every stamped input was refused as
    # stamp_backwards until the old high-water mark, and silent tach read as fresh
    rt = runtime(tach_timeout=0.5, diagnostics_rate_hz=5.0)
    late = T0 + 100 * NS
    rt.advance(late)
    rt.handle_joint_state(late, joint_state(NAMES, SPEEDS, late))
    rt.handle_feedforward(late, vector3((0.01, 0.0, 0.0), late))
    assert of(rt.handle_torque(late + MS, vector3(TORQUE_B, late + MS)), Rejection) == []
    restart = T0 + NS                                        # the simulator restarts
    out = rt.handle_torque(restart, vector3(TORQUE_B, restart))
    assert of(out, Rejection) == [] and rt.clock_jumps == 1
    assert isinstance(out[0], CommandOutput)                  # the answer first
    np.testing.assert_array_equal(answer(out), expected(rt, TORQUE_B))  # no tach, no ff
    assert status(out)[FIELD['tach_fresh']] == 0.0 and rt.snapshot.speeds is None
    # the node's jump callback for the same jump: not counted twice
    assert rt.handle_clock_jump(restart) == [] and rt.clock_jumps == 1
    ticks = of(rt.advance(restart + 450 * MS), DiagnosticOutput)
    # the timer runs from the jump; its status at once stood for the first period
    assert [d.t_ns for d in ticks] == [restart + 400 * MS]
    (said, *later) = of(out, DiagnosticOutput) + ticks       # at once (OK -> WARN) or next
    assert ('clock jumped back 99.001 s: stamps, wheel speeds, speed targets, feed-forward '
            'and wheel health reset') in said.message and said.level == 'WARN'
    assert said.key_values['clock_jumps'] == '1'
    assert all('clock jumped' not in d.message for d in later)   # said once
    assert rt.faults['stamp_backwards'] == 0
    # an explicit jump (the node's callback, before any input on the new time line)
    rt.handle_clock_jump(restart + 500 * MS)
    assert rt.clock_jumps == 2
    answer(rt.handle_torque(restart + 501 * MS, vector3(TORQUE_B)))
    (tick,) = rt.advance(restart + 700 * MS)
    assert 'clock jumped forward 0.050 s' in tick.message and rt.clock_jumps == 2


def test_a_clock_jump_in_momentum_mode_restarts_the_control_timer():
    rt = runtime(control_rate_hz=20.0)
    rt.handle_momentum(T0 + 10 * NS, vector3((0.1, 0.0, 0.0)))
    rt.advance(T0 + 11 * NS)
    ticks = of(rt.advance(T0 + 100 * MS) + rt.advance(T0 + 200 * MS), CommandOutput)
    # one period after the jump, then every period (not 10 s of silence until the old mark)
    assert [o.t_ns for o in ticks] == [T0 + 150 * MS, T0 + 200 * MS]
    assert rt.clock_jumps == 1


@pytest.mark.parametrize('seed', [9, 10])
def test_any_reconfiguration_between_any_two_calls_is_safe(seed):
    # wheel count, law, limits and rates change between any two inputs,
    # with clock jumps; every output fits the configuration in force and its limits
    rng = np.random.default_rng(seed)
    rt = runtime()
    t = T0
    changes = [lambda: {'symmetric.count': int(rng.choice((3, 4, 5, 6, 8))), 'enabled': []},
               lambda: {'allocation_law': str(rng.choice(('linf', 'l2', 'blend'))),
                        'blend_k': float(rng.uniform())},
               lambda: {'max_torque': [float(rng.uniform(0.01, 1.0))],
                        'max_momentum': [float(rng.uniform(0.1, 10.0))]},
               lambda: {'control_rate_hz': float(rng.uniform(1.0, 200.0)),
                        'diagnostics_rate_hz': float(rng.uniform(0.5, 20.0))},
               lambda: {'enabled': [bool(b) for b in rng.integers(0, 2, rt.config.n)]}]
    for _ in range(400):
        dt = int(rng.integers(-30, 80))                      # now and then back in time:
        t += (dt * 10 if dt < -20 else dt) * MS              # jitter, or a jump (> 0.1 s)
        action = rng.integers(0, 10)
        if action < 3:
            out = rt.change_parameters(t, changes[int(rng.integers(0, 5))](), 'invalid_input')
        elif action == 3:
            out = rt.handle_momentum(t, vector3(rng.normal(size=3)))
        elif action == 4:
            out = rt.handle_speed_array(t, array(rng.normal(size=rt.config.n) * 100))
        else:
            out = rt.handle_torque(t, vector3(rng.normal(size=3) * 0.3, t))
        out += rt.advance(t)
        cfg = rt.config
        for o in out:
            if isinstance(o, CommandOutput):
                assert o.torques.shape == (cfg.n,) and np.all(np.isfinite(o.torques))
                assert np.all(np.abs(o.torques) <= cfg.tau_max * (1 + 1e-12))
                assert np.all(o.torques[~cfg.enabled] == 0.0)
            elif isinstance(o, DiagnosticOutput):
                assert o.key_values['config_id'] == cfg.config_id
    assert rt.clock_jumps > 10 and sum(rt.steps) > 100


@pytest.mark.parametrize('law, params', [('l2', {}), ('blend', {'blend_k': 0.5})])
def test_l2_and_blend_report_their_own_utilization_beside_the_envelope_gauge(law, params):
    # at 0.85 of the envelope along the L2-worst direction the L2/blend
    # command does not fit its own distribution; the status must say so, not read 0.85
    from rw_allocator.allocation.laws import allocator
    rt = runtime(allocation_law=law, **params)
    wheels = rt.config.array()
    linf, l2 = allocator(wheels, 'linf', 'torque'), allocator(wheels, 'l2', 'torque')
    d = np.random.default_rng(6).normal(size=(20000, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    peak = np.max(np.abs(l2.values(d)) / wheels.tau_max, axis=1)
    worst = d[int(np.argmax(peak / np.asarray(linf.allocate(d).utilization)))]
    gauge = float(np.asarray(linf.allocate(worst[None]).utilization)[0])
    c = 0.85 * worst / gauge                    # W u = c: 0.85 of the envelope's edge
    law_values = allocator(wheels, law, 'torque', params.get('blend_k', 0.0)).values(c)
    own = float(np.max(np.abs(law_values) / wheels.tau_max))
    out = rt.handle_torque(T0 + MS, vector3(-c))
    diag = of(out, DiagnosticOutput)
    assert len(diag) == 1                       # OK -> WARN: published at once
    kv = diag[0].key_values
    assert float(kv['envelope_utilization']) == pytest.approx(0.85, rel=1e-5)
    assert float(kv['torque_utilization']) == pytest.approx(own, rel=1e-5)
    assert diag[0].level == 'WARN'
    assert rt.scaled_commands == (1 if own > 1.0 else 0)
    assert np.max(np.abs(answer(out)) / wheels.tau_max) <= 1.0 + 1e-12


class _Unread(list):
    """Names that may be counted but not read (a read fails the test)."""

    def __iter__(self):
        raise AssertionError('the names were read')

    def __getitem__(self, k):
        raise AssertionError('the names were read')


def test_a_huge_joint_state_is_refused_unread_and_repeats_are_found():
    rt = runtime()
    names = [f'j{k}' for k in range(1000)] + list(NAMES) + ['j7']
    out = rt.handle_joint_state(T0, joint_state(names, np.zeros(len(names))))
    assert "repeats the name(s) ['j7']" in rejected(out, 'joint_names').text
    huge = _Unread([f'j{k}' for k in range(8000)] + list(NAMES) + ['j7'])
    msg = joint_state(list(NAMES), np.zeros(len(NAMES)))
    msg.name = huge                                          # refused before reading names
    out = rt.handle_joint_state(T0 + MS, msg)
    assert 'wheel_speeds has 8007 names, more than 1024' in rejected(out, 'joint_names').text


@pytest.mark.parametrize('back_ms, jump', [
    (100, False),                   # stamp_tolerance 0.1 s: jitter, ignored
    (101, True),                    # beyond it: a clock jump
])
def test_a_step_back_counts_as_a_clock_jump_only_beyond_stamp_tolerance(back_ms, jump):
    # a 1 ns step back of /clock dropped the wheel speeds
    rt = runtime(stamp_tolerance=0.1)
    t = T0 + NS
    rt.handle_speed_array(t, array(SPEEDS))
    out = rt.handle_torque(t - back_ms * MS, vector3(TORQUE_B))
    assert rt.clock_jumps == int(jump)
    assert (rt.snapshot.speeds is None) == jump
    assert (status(out)[FIELD['tach_fresh']] == 1.0) != jump
    # after jitter the time line goes on from the latest time: no jump either
    rt.handle_torque(t + MS, vector3(TORQUE_B))
    assert rt.clock_jumps == int(jump)


def test_a_failed_state_file_write_is_an_error_until_a_write_succeeds(tmp_path):
    # a failed write was only logged; diagnostics said OK and a restart
    # would silently re-enable the failed wheel
    from rw_allocator.runtime.state_file import StateStore
    folder = tmp_path / 'state'
    folder.mkdir()
    store = StateStore(folder / 'state.json')
    rt = runtime(tach_timeout=60.0)
    rt.handle_speed_array(T0, array(np.zeros(6)))
    rt.handle_torque(T0 + MS, vector3(TORQUE_B))
    assert rt.handle_state_write(T0 + 2 * MS, store.record({'margin_warn': 0.2})) == []
    shutil.rmtree(folder)
    folder.write_text('')                                    # the directory became a file
    error = store.record({'enabled': [True, False, True, True, True, True]})
    assert error is not None and 'cannot write' in error
    (diag,) = rt.handle_state_write(T0 + 3 * MS, error)      # OK -> ERROR: at once
    assert diag.level == 'ERROR' and diag.key_values['state_file_ok'] == 'False'
    assert f'state not persisted ({error}): a restart would lose the runtime changes' in (
        diag.message)
    ticks = of(rt.advance(T0 + 600 * MS), DiagnosticOutput)  # latched: the timer says it
    assert [d.t_ns for d in ticks] == [T0 + 400 * MS, T0 + 600 * MS]
    assert all(d.level == 'ERROR' and 'state not persisted' in d.message for d in ticks)
    folder.unlink()
    folder.mkdir()
    (ok,) = rt.handle_state_write(T0 + 700 * MS, store.record({}))   # ERROR -> OK: at once
    assert ok.level == 'OK' and ok.key_values['state_file_ok'] == 'True'
    assert store.changes['enabled'] == [True, False, True, True, True, True]  # kept, written
    assert StateStore(folder / 'state.json').changes['enabled'][1] is False


@pytest.mark.parametrize('law, expect', [
    ('linf', 'torque command outside the envelope (1.'),
    ('l2', 'torque command beyond what law l2 can deliver (1.'),
])
def test_the_message_names_what_the_law_could_not_deliver(law, expect):
    # an L2 command at 0.85 of the envelope read "outside the envelope"
    rt = runtime(allocation_law=law, tach_timeout=60.0)
    rt.handle_speed_array(T0, array(np.zeros(6)))
    direction = np.array([1.0, 1.0, 1.0]) / math.sqrt(3.0)
    util = [rt.handle_torque(T0 + MS, vector3(direction * 0.01))]
    unit = status(util[0])[FIELD['torque_utilization']] / 0.01   # utilization per N m
    out = rt.handle_torque(T0 + 2 * MS, vector3(direction * 1.2 / unit))
    report = rt.snapshot.report
    assert report.torque_utilization == pytest.approx(1.2, rel=1e-9)
    msg = rt.diagnostics_at(T0 + 3 * MS).message
    assert expect in msg, msg
    if law == 'l2':
        assert f'of its limits; envelope {report.envelope_utilization:.3f})' in msg
    assert of(out, DiagnosticOutput) != []


# ---------------------------------------------------------------------- outputs and names
@pytest.mark.parametrize('stamp_offset_ms, expect', [
    (None, 'receive'),              # stamp 0: the answer carries the receive time
    (-3, 'stamp'),                  # a stamp 3 ms before receipt: carried as it is
    (40, 'stamp'),                  # ahead, within stamp_tolerance: carried as it is
])
def test_the_answer_and_its_status_carry_the_stamp_of_the_command(stamp_offset_ms, expect):
    # outputs carried no stamp, so answers were paired by arrival order
    rt = runtime()
    now = T0 + NS
    stamp_t = 0 if stamp_offset_ms is None else now + stamp_offset_ms * MS
    out = rt.handle_torque(now, vector3(TORQUE_B, stamp_t))
    (cmd,), (st,) = of(out, CommandOutput), of(out, StatusOutput)
    want = now if expect == 'receive' else stamp_t
    assert cmd.stamp_ns == st.stamp_ns == want and cmd.t_ns == st.t_ns == now
    names, position, velocity, effort = cmd.joint_state_fields()
    assert names == list(NAMES) and position == [] and velocity == []
    assert effort == answer(out).tolist()


def test_the_answer_comes_before_its_report_is_built():
    one, two = runtime(), runtime()
    for rt in (one, two):
        rt.handle_speed_array(T0, array(SPEEDS))
    whole = list(one.handle_torque(T0 + MS, vector3(TORQUE_B)))
    reading = iter(two.handle_torque(T0 + MS, vector3(TORQUE_B)))
    first = next(reading)
    assert isinstance(first, CommandOutput)
    assert two.pending                                  # the report is not built yet
    later = list(reading)
    assert not two.pending and list(reading) == []      # built once
    assert [type(o) for o in whole] == [type(o) for o in [first] + later]
    np.testing.assert_array_equal(answer(whole), first.torques)
    assert of(whole, StatusOutput)[0].values == of(later, StatusOutput)[0].values
    assert one.steps == two.steps == (1, 0)


def test_an_unread_report_is_never_paired_with_another_configuration():
    rt = runtime()
    unread = rt.handle_torque(T0 + MS, vector3(TORQUE_B))
    cmd = next(iter(unread))
    old = rt.config
    out = rt.apply(rt.prepare({'symmetric.count': 4}), now_ns=T0 + 2 * MS)
    assert [type(o) for o in out] == [ConfigOutput] and out[0].config.n == 4
    # the step's report was built before the swap, with the configuration it ran with, and
    # stays in the step's own outputs
    assert [type(o) for o in unread][:3] == [CommandOutput, StatusOutput, DiagnosticOutput]
    (st,) = of(unread, StatusOutput)
    assert st.config is old and st.report.wheel_torques is cmd.torques and st.t_ns == T0 + MS
    assert rt.snapshot.report is None                   # no report of other wheels kept
    # a second command before the first one's outputs were read: each keeps its own
    first = rt.handle_torque(T0 + 3 * MS, vector3(TORQUE_B))
    second = rt.handle_torque(T0 + 4 * MS, vector3(TORQUE_B))
    assert isinstance(second[0], CommandOutput) and second[0].t_ns == T0 + 4 * MS
    assert [o.t_ns for o in of(first, StatusOutput)] == [T0 + 3 * MS]
    assert [o.t_ns for o in of(second, StatusOutput)] == [T0 + 4 * MS]
    assert rt.steps == (3, 0)


def test_a_momentum_tick_answers_first_with_its_speed_commands():
    rt = runtime(control_rate_hz=100.0)
    rt.handle_speed_array(T0, array(SPEEDS))
    rt.handle_momentum(T0, vector3((0.2, -0.1, 0.1)))
    reading = iter(rt.handle_control_tick(T0 + 10 * MS))
    cmd = next(reading)
    assert cmd.stamp_ns == T0 + 10 * MS and cmd.speeds is not None and rt.pending
    (st,) = of(list(reading), StatusOutput)
    np.testing.assert_array_equal(cmd.speeds, st.report.speed_commands)
    names, _, velocity, effort = cmd.joint_state_fields()
    assert velocity == st.report.speed_commands.tolist() and effort == cmd.torques.tolist()
    np.testing.assert_allclose(st.momentum_fraction,
                               rt.config.inertia * SPEEDS / rt.config.h_max, rtol=1e-15)


def test_the_status_records_fill_the_message_fields_from_the_report():
    rt = runtime(max_torque=[0.1])
    rt.handle_speed_array(T0, array(SPEEDS))
    (st,) = of(rt.handle_torque(T0 + MS, vector3(TORQUE_B)), StatusOutput)
    rep = st.report
    names, position, velocity, effort = st.wheel_status_fields()
    assert names == list(NAMES)
    np.testing.assert_allclose(position, rep.wheel_torques / 0.1, rtol=1e-15)
    np.testing.assert_allclose(velocity, 0.02 * SPEEDS / 4.0, rtol=1e-15)
    assert effort == rep.null_space_torque.tolist()
    fields = st.fields_joint_state()
    assert fields[0] == [f.name for f in STATUS_FIELDS] and fields[1] == list(st.values)
    assert fields[2] == fields[3] == []
    achieved = -(rt.config.array().W @ rep.wheel_torques)
    for got, want in ((st.commanded_torque_B, TORQUE_B), (st.achieved_torque_B, achieved)):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(st.unallocated_torque_B,
                                  st.commanded_torque_B - st.achieved_torque_B)


def test_diagnostics_are_named_after_the_node_and_carry_the_wheel_assembly():
    # /sc1 and /sc2 collided (a fixed name, a config hash as hardware id)
    cfg = config_from_parameters({'wheel_assembly': 'rwa_sc1'})
    rt = AllocatorRuntime(cfg, T0, node_name='/sc1/allocator_node')
    (diag,) = rt.advance(T0 + rt.snapshot.diagnostics_period_ns)
    assert diag.name == '/sc1/allocator_node: allocation'
    assert diag.hardware_id == 'rwa_sc1' and diag.key_values['config_id'] == cfg.config_id
    assert runtime().diagnostics_at(T0).hardware_id == 'reaction_wheel_assembly'


def test_reset_counters_returns_the_counts_before_and_zeroes_them():
    rt = runtime()
    rt.handle_torque(T0, vector3((math.nan, 0.0, 0.0)))
    rt.handle_torque(T0 + MS, vector3((5.0, 0.0, 0.0)))           # scaled, not rejected
    rt.handle_torque(T0 + 2 * MS, vector3((5.0, 0.0, 0.0)))
    rt.handle_clock_jump(T0 + 3 * MS)
    rt.handle_lost(T0 + 3 * MS, 3)
    rt.handle_dropped(T0 + 3 * MS)
    before, out = rt.reset_counters(T0 + 4 * MS)
    assert before == {**{f'rejected.{k}': 0 for k in INPUT_FAULTS}, 'rejected.nonfinite': 1,
                      'scaled_commands': 2, 'clock_jumps': 1, 'inputs_lost': 3,
                      'commands_dropped': 1, 'health_outliers': 0}
    assert rt.faults == dict.fromkeys(INPUT_FAULTS, 0)
    assert rt.scaled_commands == rt.clock_jumps == 0 and rt.steps == (2, 0)
    kv = rt.diagnostics_at(T0 + 5 * MS).key_values
    assert kv['scaled_commands'] == kv['clock_jumps'] == kv['rejected.nonfinite'] == '0'
    assert kv['inputs_lost'] == kv['commands_dropped'] == '0'
    assert all(isinstance(o, DiagnosticOutput) for o in out)
    assert rt.reset_counters(T0 + 6 * MS)[0] == dict.fromkeys(before, 0)


def test_lost_and_dropped_inputs_are_counted_in_diagnostics_and_status_over_a_change():
    rt = runtime()
    assert rt.handle_lost(T0, 4) == [] and rt.handle_dropped(T0 + MS) == []
    rt.handle_dropped(T0 + MS, 2)
    rt.apply(rt.prepare({'allocation_law': 'l2'}), now_ns=T0 + 2 * MS)    # counters carry over
    kv = rt.diagnostics_at(T0 + 3 * MS).key_values
    assert (kv['inputs_lost'], kv['commands_dropped']) == ('4', '3')
    (st,) = of(rt.handle_torque(T0 + 4 * MS, vector3(TORQUE_B)), StatusOutput)
    assert st.values[STATUS_INDEX['inputs_lost']] == 4.0
    assert st.values[STATUS_INDEX['commands_dropped']] == 3.0
    assert STATUS_NAMES[-3:] == ('inputs_lost', 'commands_dropped', 'health_outliers')


def test_a_candidate_built_with_the_node_name_carries_the_config_text():
    rt = AllocatorRuntime(config_from_parameters({}), T0, node_name='/sc2/allocator_node')
    cfg = rt.validate({'blend_k': 0.3})
    assert rt.config.blend_k != cfg.blend_k == 0.3                   # nothing applied
    assert rt.validate({'allocation_law': 'l2'}, base=cfg).blend_k == 0.3
    candidate = Candidate.of(cfg, '/sc2/allocator_node')
    (c,) = rt.apply(candidate, now_ns=T0 + MS)
    assert c.yaml is candidate.yaml == config_yaml(cfg, '/sc2/allocator_node')


def test_announce_and_a_change_give_the_config_record_of_the_node():
    rt = AllocatorRuntime(config_from_parameters({}), T0, node_name='/sc2/allocator_node')
    (c,) = rt.announce(T0 + MS)
    assert c.config is rt.config and c.node_name == '/sc2/allocator_node' and c.t_ns == T0 + MS
    assert c.yaml.startswith('node: /sc2/allocator_node\n')
    assert rt.apply(rt.prepare({})) == []                          # the same parameters
    (c2,) = rt.apply(rt.prepare({'margin_warn': 0.3}), now_ns=T0 + 2 * MS)
    assert c2.config.margin_warn == 0.3 and c2.t_ns == T0 + 2 * MS


def test_a_new_wheel_configuration_drops_the_last_report():
    # after `enabled` or `max_torque` changed, /diagnostics must not show the report made
    # under the old limits (a disabled wheel in the active facet, a stale utilization)
    rt = runtime()
    (st,) = of(rt.handle_torque(T0 + MS, vector3((0.2, -0.1, 0.15))), StatusOutput)
    i, _ = st.report.active_facet
    enabled = [k != i for k in range(6)]
    rt.apply(rt.prepare({'enabled': enabled, 'max_torque': [0.05]}), now_ns=T0 + 2 * MS)
    diag = rt.diagnostics_at(T0 + 3 * MS)
    assert diag.report is None and diag.config is rt.config
    assert 'active_facet' not in diag.key_values and 'torque_utilization' not in diag.key_values
    assert diag.message == f'disabled: {NAMES[i]}'              # no report: nothing allocated
    # a change that keeps the wheel configuration (config_id) keeps the report
    (st,) = of(rt.handle_torque(T0 + 4 * MS, vector3(TORQUE_B)), StatusOutput)
    rt.apply(rt.prepare({'margin_warn': 0.3}), now_ns=T0 + 5 * MS)
    assert rt.diagnostics_at(T0 + 6 * MS).report is st.report
    rt.apply(rt.prepare({'enabled': [True] * 6}), now_ns=T0 + 7 * MS)
    diag = rt.diagnostics_at(T0 + 8 * MS)
    assert diag.report is None and (diag.level, diag.message) == ('OK', 'waiting for commands')


def test_diagnostics_at_counts_an_unread_step_and_its_outputs_still_hold_its_status():
    # diagnostics_at must not pair the step before with a step already answered
    rt = runtime()
    list(rt.handle_torque(T0 + MS, vector3(TORQUE_B)))
    out = rt.handle_torque(T0 + 2 * MS, vector3((5.0, 0.0, 0.0)))    # beyond: scaled
    cmd = next(iter(out))
    diag = rt.diagnostics_at(T0 + 2 * MS)
    assert diag.report.wheel_torques is cmd.torques and diag.scaled_commands == 1
    assert diag.level == 'WARN' and 'scaled along its direction' in diag.message
    assert rt.pending                                        # nothing built, nothing sent
    (_, st, *_) = out
    assert isinstance(st, StatusOutput) and st.report is diag.report
    assert rt.steps == (2, 0) and rt.scaled_commands == 1


def _stream(rt, hz: float, n: int, t0: int = T0):
    """Send n torque commands at hz; return (answers, statuses, diagnostics) records."""
    answers, statuses, diagnostics = [], [], []
    for k in range(n):
        out = rt.handle_torque(t0 + int(k * NS / hz), vector3(TORQUE_B))
        answers += of(out, CommandOutput)
        statuses += of(out, StatusOutput)
        diagnostics += of(out, DiagnosticOutput)
    return answers, statuses, diagnostics


def test_status_rate_holds_the_status_topics_back_but_not_the_answers():
    # at 1 kHz a recorder of every status topic cost 0.5-0.9 ms per command
    rt = runtime(status_rate_hz=100.0)
    answers, statuses, _ = _stream(rt, 1000.0, 100)
    assert len(answers) == 100 and rt.steps == (100, 0)
    assert [s.t_ns for s in statuses] == [T0 + k * 10 * MS for k in range(10)]
    for s in statuses:                   # each status is its own step's, with its stamp
        (cmd,) = [a for a in answers if a.t_ns == s.t_ns]
        assert s.report.wheel_torques is cmd.torques and s.stamp_ns == cmd.stamp_ns
    # 0 (the default): a status for every step
    answers, statuses, _ = _stream(runtime(), 1000.0, 20)
    assert len(statuses) == len(answers) == 20


def test_status_rate_is_measured_on_the_step_times_and_restarts_after_a_clock_jump():
    rt = runtime(status_rate_hz=50.0)                      # 20 ms
    times = [0, 5, 19, 20, 21, 39, 41, 60, 61]             # [ms]
    emitted = [t for t in times
               if of(rt.handle_torque(T0 + t * MS, vector3(TORQUE_B)), StatusOutput)]
    assert emitted == [0, 20, 41, 61]                      # at least one period since the last
    back = T0 - 10 * NS                                    # a bag loop: the clock jumps back
    assert of(rt.handle_torque(back, vector3(TORQUE_B)), StatusOutput)
    assert not of(rt.handle_torque(back + MS, vector3(TORQUE_B)), StatusOutput)
    # a live change of the rate applies from the next step
    rt.apply(rt.prepare({'status_rate_hz': 0.0}), now_ns=back + 2 * MS)
    assert of(rt.handle_torque(back + 3 * MS, vector3(TORQUE_B)), StatusOutput)


def test_the_diagnostic_level_follows_every_step_whatever_the_status_rate():
    rt = runtime(status_rate_hz=10.0)
    rt.handle_speed_array(T0, array(SPEEDS))
    out = rt.handle_torque(T0, vector3(TORQUE_B))             # the period's status went out
    assert of(out, StatusOutput) and not of(out, DiagnosticOutput)     # OK, as at the start
    out = rt.handle_torque(T0 + MS, vector3((5.0, 0.0, 0.0)))  # beyond: WARN, no status
    assert not of(out, StatusOutput)
    (diag,) = of(out, DiagnosticOutput)
    assert diag.level == 'WARN' and diag.report.torque_utilization > 1.0
    assert rt.scaled_commands == 1 and rt.snapshot.report is diag.report


def test_deactivate_sends_one_zero_command_and_ends_momentum_mode():
    rt = runtime(control_rate_hz=100.0)
    rt.handle_feedforward(T0, vector3((0.05, 0.0, 0.0)))
    rt.handle_momentum(T0, vector3((0.2, -0.1, 0.1)))
    tick = rt.handle_control_tick(T0 + 10 * MS)                 # its report not read
    cmd = next(iter(tick))
    out = rt.deactivate(T0 + 12 * MS)
    assert [type(o) for o in out] == [TimerOutput, CommandOutput] and not out[0].running
    # the tick's report was built first, into the tick's own outputs
    assert of(tick, StatusOutput)[0].report.wheel_torques is cmd.torques
    zero = out[-1]
    assert (zero.t_ns, zero.stamp_ns) == (T0 + 12 * MS, T0 + 12 * MS)
    assert zero.wheel_names == NAMES and zero.speeds is None
    np.testing.assert_array_equal(zero.torques, np.zeros(6))
    assert zero.joint_state_fields() == (list(NAMES), [], [], [0.0] * 6)
    assert not rt.momentum_mode and not rt.pending
    assert rt.handle_control_tick(T0 + 20 * MS) == []              # the timer has no command
    assert not of(rt.advance(T0 + 2 * NS), CommandOutput)
    # after a new activation, a torque command gets no stale feed-forward
    np.testing.assert_allclose(answer(rt.handle_torque(T0 + 2 * NS, vector3(TORQUE_B))),
                               expected(rt, TORQUE_B), rtol=1e-12)


# ---------------------------------------------------------------------- wheel limits and health
def test_torque_mode_gives_the_step_the_control_period_as_headroom_horizon():
    # wheel rw1 near max_speed: its outward bound is J (max_speed - |Omega|) / dt
    speeds = SPEEDS.copy()
    speeds[0] = 99.5
    for rate in (50.0, 10.0):
        rt = runtime(max_speed=[100.0], control_rate_hz=rate)
        rt.handle_joint_state(T0, joint_state(NAMES, speeds, T0))
        (st,) = of(rt.handle_torque(T0 + MS, vector3(TORQUE_B)), StatusOutput)
        want = torque_bounds(rt.config.wheel_limits, speeds, 1.0 / rate)
        np.testing.assert_allclose(st.report.upper_bounds, want.hi, rtol=1e-15)
        np.testing.assert_allclose(st.report.lower_bounds, want.lo, rtol=1e-15)
        # 0.02 kg m^2 * 0.5 rad/s / dt, tighter than max_torque 0.2 N m only at 10 Hz
        assert st.report.upper_bounds[0] == pytest.approx(min(0.2, 0.01 * rate), rel=1e-12)
        names, lo, hi, effort = st.wheel_bounds_fields()
        assert names == list(NAMES) and lo == want.lo.tolist() and hi == want.hi.tolist()
        assert effort == [0.0] * 6                        # friction feed-forward off


def test_a_live_power_limit_change_alters_the_bounds_in_the_status():
    rt = runtime()
    rt.handle_joint_state(T0, joint_state(NAMES, SPEEDS, T0))
    out = rt.handle_torque(T0 + MS, vector3(TORQUE_B))
    before, held = status(out), answer(out)
    assert before[FIELD['bounds_measured']] == 1.0 and before[FIELD['bounded_wheels']] == 0.0
    rt.change_parameters(T0 + 2 * MS, {'power_limit': [2.0]}, 'invalid_input')
    rt.handle_joint_state(T0 + 3 * MS, joint_state(NAMES, SPEEDS, T0 + 3 * MS))
    out = rt.handle_torque(T0 + 4 * MS, vector3(TORQUE_B))
    (st,) = of(out, StatusOutput)
    # 2 W is below max_torque 0.2 N m above 10 rad/s: every wheel but rw4 on both sides, at
    # the speeds the first command's torques, held for the reading's age, lead to
    impulse = held * 0.001
    want = torque_bounds(rt.config.wheel_limits, SPEEDS + impulse / 0.02, 0.02)
    np.testing.assert_array_equal(st.report.upper_bounds, want.hi)
    np.testing.assert_array_equal(st.report.lower_bounds, want.lo)
    assert np.all((want.hi < 0.2) == (np.abs(SPEEDS) > 10.0))
    diag = rt.diagnostics_at(T0 + 5 * MS).key_values
    assert diag['bounds.rw6'] == (f'{want.lo[5]:.6g} {want.hi[5]:.6g} N m (lower: '
                                  f'power_limit, upper: power_limit)')
    assert diag['bounds.rw4'] == '-0.2 0.2 N m (lower: max_torque, upper: max_torque)'
    np.testing.assert_array_equal(answer(out), expected_with(rt, TORQUE_B, SPEEDS, 0.001,
                                                             impulse=impulse))


def expected_with(rt, torque_B, speeds, tach_age, targets=None, impulse=None) -> np.ndarray:
    """Return the step's torques with fresh speeds, the control period and speed targets."""
    inputs = StepInputs(torque_B=np.asarray(torque_B, float), wheel_speeds=np.asarray(speeds),
                        tach_age=tach_age, dt=1.0 / rt.config.control_rate_hz,
                        wheel_speed_targets=None if targets is None else np.asarray(targets),
                        impulse=impulse)
    return build_step(rt.config).step(inputs, StepState())[0]


TARGETS = np.array([20.0, -25.0, 40.0, -10.0, 55.0, -65.0])   #: [rad/s]


def test_wheel_speed_targets_reach_the_step_names_matched():
    rt = runtime(**{'null_space.gain': 2.0})
    rt.handle_joint_state(T0, joint_state(NAMES, SPEEDS, T0))
    order = [3, 0, 5, 1, 4, 2]                        # any order, extra names ignored
    msg = joint_state([NAMES[k] for k in order] + ['spare'],
                      [TARGETS[k] for k in order] + [1e6], T0 + MS)
    assert of(rt.handle_speed_targets(T0 + MS, msg)) == []
    out = rt.handle_torque(T0 + 2 * MS, vector3(TORQUE_B))
    u = answer(out)
    np.testing.assert_array_equal(u, expected_with(rt, TORQUE_B, SPEEDS, 0.002, TARGETS))
    assert not np.allclose(u, expected_with(rt, TORQUE_B, SPEEDS, 0.002))  # they count
    st = status(out)
    assert st[FIELD['target_projection_valid']] == 1.0
    # a clock jump drops them: the law's distribution again
    rt.handle_clock_jump(T0)
    rt.handle_joint_state(T0 + MS, joint_state(NAMES, SPEEDS, T0 + MS))
    u = answer(rt.handle_torque(T0 + 2 * MS, vector3(TORQUE_B)))
    np.testing.assert_array_equal(u, expected_with(rt, TORQUE_B, SPEEDS, 0.001))


@pytest.mark.parametrize('names, velocity, offset_ms, kind', [
    # a wheel missing, a name repeated, one velocity short
    (NAMES[:5], TARGETS[:5], 0, 'joint_names'),
    (NAMES + ('rw1',), list(TARGETS) + [0.0], 0, 'joint_names'),
    (NAMES, TARGETS[:5], 0, 'wrong_length'),
    # not finite; beyond the momentum limit (0.02 kg m^2 * 250 rad/s = max_momentum 4 N m s)
    (NAMES, [math.nan] + list(TARGETS[1:]), 0, 'nonfinite'),
    (NAMES, [250.0] + list(TARGETS[1:]), 0, 'invalid_input'),
    # stamped ahead of now by more than stamp_tolerance
    (NAMES, TARGETS, 500, 'future_stamp'),
])
def test_wheel_speed_targets_follow_the_input_rules(names, velocity, offset_ms, kind):
    rt = runtime()
    t = T0 + 10 * MS
    rej = rejected(rt.handle_speed_targets(t, joint_state(names, velocity, t + offset_ms * MS)),
                   kind)
    assert 'wheel_speed_targets' in rej.text and rt.snapshot.speed_targets is None


def test_speed_targets_beyond_max_speed_are_refused_by_name():
    rt = runtime(max_speed=[50.0])
    rej = rejected(rt.handle_speed_targets(T0, joint_state(NAMES, TARGETS)), 'invalid_input')
    assert rej.text == ('wheel_speed_targets must be within max_speed [rad/s], wheel(s) [4, 5] '
                        'have [55.0, -65.0] beyond [50.0, 50.0]')


def fly(rt: AllocatorRuntime, seconds: float, stuck: int, t0: int = T0, hz: float = 50.0,
        speeds=SPEEDS, plant: Optional[dict] = None):
    """
    Close the loop with a wheel plant that integrates the applied torque; one wheel is stuck.

    Each tick: the tachometer (the plant's speeds), then a torque command whose answer the
    plant applies (Basilisk's limiting) until the next tick. The stuck wheel keeps its speed.
    ``plant`` (a dict) carries the wheel speeds on from an earlier flight (key ``omega``).

    :return: (every output, the time after the last tick [ns])
    """
    plant = {} if plant is None else plant
    omega = np.array(plant.get('omega', speeds), dtype=float)
    step_ns = int(round(NS / hz))
    t = t0
    out = []
    for k in range(int(seconds * hz)):
        t += step_ns
        out += rt.handle_joint_state(t, joint_state(NAMES, omega, t))
        phase = 2.0 * math.pi * k / hz
        torque = 0.12 * np.array([math.sin(phase), math.cos(0.7 * phase), math.sin(1.3 * phase)])
        res = rt.handle_torque(t, vector3(torque, t))
        out += res
        cfg = rt.config
        u = answer(res)
        omega = omega + applied_torque(u, omega, cfg.wheel_limits) / cfg.inertia / hz
        omega[stuck] = speeds[stuck]
    plant['omega'] = omega
    return out, t


def test_health_report_names_a_stuck_wheel_as_error_and_counts_it():
    rt = runtime(**{'health.mode': 'report'})
    out, t = fly(rt, 4.0, stuck=2)
    diags = of(out, DiagnosticOutput)
    assert any('wheel(s) suspect (torque effectiveness low): rw3' in d.message for d in diags)
    last = rt.diagnostics_at(t)
    assert last.level == 'ERROR'
    assert 'wheel(s) failed (torque not delivered): rw3' in last.message
    assert last.key_values['health.rw3'].startswith('failed (effectiveness ')
    assert all(last.key_values[f'health.{n}'].startswith('ok') for n in NAMES if n != 'rw3')
    st = of(out, StatusOutput)[-1]
    v = dict(zip(STATUS_NAMES, st.values))
    assert (v['failed_wheels'], v['suspect_wheels']) == (1.0, 0.0)
    names, code, eff, residual = st.wheel_health_fields()
    assert names == list(NAMES) and code == [0.0, 0.0, 2.0, 0.0, 0.0, 0.0]
    assert eff[2] < 0.7 and min(eff[k] for k in (0, 1, 3, 4, 5)) > 0.9
    assert rt.config.enabled.all()                     # report only: nothing disabled
    assert not of(out, ParameterRequest)


def test_health_disable_is_the_enabled_reconfiguration_asked_once():
    rt = runtime(**{'health.mode': 'disable'})
    plant = {}
    out, t = fly(rt, 4.0, stuck=2, plant=plant)
    (req,) = of(out, ParameterRequest)
    assert dict(req.changes) == {'enabled': [True, True, False, True, True, True]}
    assert req.fault == 'invalid_enable'
    assert req.reason == ('health monitor: wheel(s) rw3 failed (torque not delivered): '
                          'disabled')
    # the node's parameter server applies it: the same change as wheel_enabled
    applied = rt.change_parameters(req.t_ns, req.changes, req.fault)
    assert of(applied, ConfigOutput) and list(rt.config.enabled) == [True, True, False, True,
                                                                     True, True]
    # the monitor's model is unchanged by an enabled change: its state, the latch, carries over
    assert rt.snapshot.health.status.tolist() == [0, 0, 2, 0, 0, 0]
    more, t = fly(rt, 2.0, stuck=2, t0=t, plant=plant)
    assert not of(more, ParameterRequest)
    diag = rt.diagnostics_at(t)
    assert diag.level == 'WARN' and 'disabled by the health monitor: rw3' in diag.message
    assert diag.key_values['health_disabled_wheels'] == 'rw3'
    assert all(u[2] == 0.0 for u in (o.torques for o in of(more, CommandOutput)))


def test_the_wheels_the_health_monitor_failed_are_named_for_the_lock():
    # report mode latches the failure without disabling; disable mode disables it: both count
    for mode in ('report', 'disable'):
        rt = runtime(**{'health.mode': mode})
        assert rt.failed_wheels == ()
        out, t = fly(rt, 4.0, stuck=2)
        for req in of(out, ParameterRequest):
            rt.change_parameters(req.t_ns, req.changes, req.fault)
        assert rt.failed_wheels == ('rw3',), mode
    assert runtime().failed_wheels == ()                   # no monitor: none


def test_healthy_wheels_are_never_flagged_and_off_means_no_monitor():
    rt = runtime(**{'health.mode': 'report'})
    out, t = fly(rt, 4.0, stuck=[])
    assert all(d.level != 'ERROR' for d in of(out, DiagnosticOutput))
    assert rt.snapshot.health is not None and not rt.snapshot.health.status.any()
    off = runtime()
    out, t = fly(off, 1.0, stuck=[])
    assert off.snapshot.health_monitor is None
    assert of(out, StatusOutput)[-1].wheel_health_fields() is None
    assert 'health.rw1' not in off.diagnostics_at(t).key_values


def test_a_configuration_change_restarts_the_health_monitor():
    rt = runtime(**{'health.mode': 'report'})
    fly(rt, 4.0, stuck=2)
    assert rt.snapshot.health.status[2] == 2
    rt.change_parameters(T0 + 5 * NS, {'health.mode': 'report'}, 'invalid_input')
    assert rt.snapshot.health is not None                 # the same configuration: kept
    rt.change_parameters(T0 + 5 * NS, {'health.persistence': 2.0}, 'invalid_input')
    assert rt.snapshot.health is None and rt.snapshot.health_state is not None


def fly_rates(rt: AllocatorRuntime, seconds: float, stuck, t0: int, command_hz: float = 50.0,
              tach_every: int = 5, amplitude: float = 0.15, plant: Optional[dict] = None):
    """
    Close the loop with commands faster than the tachometer (``tach_every`` commands a reading).

    The plant applies each answer (Basilisk's limiting) for one command period; the stuck
    wheels keep their speed.

    :return: (every output, the time after the last command [ns])
    """
    plant = {} if plant is None else plant
    omega = np.array(plant.get('omega', SPEEDS), dtype=float)
    step_ns = int(round(NS / command_hz))
    t, out = t0, []
    for k in range(int(seconds * command_hz)):
        t += step_ns
        if k % tach_every == 0:
            out += rt.handle_joint_state(t, joint_state(NAMES, omega, t))
        phase = 2.0 * math.pi * 0.5 * k / command_hz
        torque = amplitude * np.array([math.sin(phase), math.cos(0.7 * phase),
                                       math.sin(1.3 * phase)])
        step = rt.handle_torque(t, vector3(torque, t))
        u = answer(step)
        out += [o for o in step if not isinstance(o, CommandOutput)]
        cfg = rt.config
        omega = omega + applied_torque(u, omega, cfg.wheel_limits) / cfg.inertia / command_hz
        omega[list(np.atleast_1d(stuck))] = SPEEDS[list(np.atleast_1d(stuck))]
    plant['omega'] = omega
    return out, t


def test_health_judges_the_time_weighted_torque_of_commands_faster_than_the_tach():
    # the monitor took the last command as held over the whole interval;
    # with a 5 Hz tachometer read at the end of a period and 50 Hz commands of a 2 Hz sine,
    # healthy wheels were disabled (the first at 10.6 s)
    rt = runtime(**{'health.mode': 'disable'})
    omega = np.array([50.0, -40.0, 30.0, -20.0, 60.0, -10.0])
    out, low = [], 1.0
    for k in range(1, 1500):
        t = T0 + k * 20 * MS
        torque = 0.15 * math.sin(2 * math.pi * k * 0.02 / 0.5) * np.array([1.0, 0.5, -0.3])
        u = answer(rt.handle_torque(t, vector3(torque, t)))
        omega = omega + u * 0.02 / rt.config.inertia       # held 20 ms, then read
        if k % 10 == 0:
            out += rt.handle_joint_state(t + 19 * MS, joint_state(NAMES, omega, t + 19 * MS))
            eff = rt.snapshot.health.effectiveness
            low = min(low, float(np.nanmin(eff))) if np.isfinite(eff).any() else low
    assert not of(out, ParameterRequest)
    assert not rt.snapshot.health.status.any() and low > 0.99
    rt = runtime(**{'health.mode': 'disable'})
    out, t = fly_rates(rt, 15.0, stuck=[], t0=T0)
    assert not of(out, ParameterRequest)
    rt = runtime(**{'health.mode': 'disable'})
    out, t = fly_rates(rt, 15.0, stuck=2, t0=T0)
    (req,) = of(out, ParameterRequest)
    assert dict(req.changes) == {'enabled': [True, True, False, True, True, True]}


def test_health_says_nothing_of_speed_only_momentum_mode():
    # momentum_torque none: the wheels follow speed commands with their own drive torque,
    # which the allocator does not know; the monitor failed every wheel
    rt = runtime(**{'health.mode': 'disable', 'momentum_torque': 'none'})
    omega = SPEEDS.copy()
    out = rt.handle_momentum(T0, vector3((0.5, -0.3, 0.2), T0))
    t = T0
    for _ in range(200):
        t += 20 * MS
        out += rt.handle_joint_state(t, joint_state(NAMES, omega, t))
        out += rt.handle_control_tick(t)
        target = rt.snapshot.report.speed_commands if rt.snapshot.report else omega
        omega = omega + 0.3 * (target - omega)          # the drives' own speed loops
    assert not of(out, ParameterRequest)
    assert not rt.snapshot.health.status.any()


def test_an_inactive_spell_is_not_judged_and_a_latched_failure_stays():
    rt = runtime(**{'health.mode': 'disable'})
    plant = {}
    out, t = fly(rt, 2.0, stuck=[], plant=plant)
    rt.deactivate(t)
    omega = plant['omega']
    for _ in range(500):                   # another controller dumps momentum on rw1, rw2
        t += 20 * MS
        omega = omega + np.array([0.2, -0.2, 0, 0, 0, 0]) / 0.02 * 0.02
        out += rt.handle_joint_state(t, joint_state(NAMES, omega, t))
    plant['omega'] = omega
    more, t = fly(rt, 4.0, stuck=[], t0=t, plant=plant)
    assert not of(out + more, ParameterRequest)
    assert not rt.snapshot.health.status.any()


def test_a_wheel_enabled_again_is_judged_afresh():
    rt = runtime(**{'health.mode': 'disable'})
    plant = {}
    out, t = fly(rt, 4.0, stuck=2, plant=plant)
    (req,) = of(out, ParameterRequest)
    rt.change_parameters(req.t_ns, req.changes, req.fault)
    assert rt.snapshot.health.status[2] == 2                      # latched while disabled
    rt.change_parameters(t, {'enabled': [True] * 6}, 'invalid_enable')   # the operator
    assert rt.snapshot.health.status[2] == 0                      # judged afresh
    assert rt.snapshot.health_disabled == ()
    more, t = fly(rt, 4.0, stuck=2, t0=t, plant=plant)            # still stuck: again
    (req,) = of(more, ParameterRequest)
    assert dict(req.changes) == {'enabled': [True, True, False, True, True, True]}


def test_switching_report_to_disable_keeps_and_disables_a_latched_failure():
    rt = runtime(**{'health.mode': 'report'})
    plant = {}
    out, t = fly(rt, 4.0, stuck=2, plant=plant)
    assert rt.snapshot.health.status.tolist() == [0, 0, 2, 0, 0, 0]
    rt.change_parameters(t, {'health.mode': 'disable'}, 'invalid_input')
    assert rt.snapshot.health.status.tolist() == [0, 0, 2, 0, 0, 0]   # the mode is no model
    more, t = fly(rt, 0.1, stuck=2, t0=t, plant=plant)
    (req,) = of(more, ParameterRequest)
    assert dict(req.changes) == {'enabled': [True, True, False, True, True, True]}


def test_disable_never_takes_a_body_axis():
    rt = AllocatorRuntime(config_from_parameters({
        'wheel_axes': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        'wheel_names': ['rx', 'ry', 'rz'], 'health.mode': 'disable'}), T0)
    omega = np.array([10.0, -20.0, 30.0])
    out, t = [], T0
    for k in range(250):
        t += 20 * MS
        out += rt.handle_joint_state(t, joint_state(('rx', 'ry', 'rz'), omega, t))
        torque = 0.1 * np.array([math.sin(0.1 * k), math.cos(0.07 * k), math.sin(0.13 * k)])
        u = answer(rt.handle_torque(t, vector3(torque, t)))
        omega = omega + u / 0.02 * 0.02
        omega[1] = -20.0                                           # ry stuck
    assert rt.snapshot.health.status.tolist() == [0, 2, 0]
    assert not of(out, ParameterRequest)                           # reported, kept enabled
    assert rt.diagnostics_at(t).level == 'ERROR'


def test_topic_speed_targets_are_dropped_by_a_change_that_puts_them_beyond_the_limits():
    rt = runtime()
    targets = [150.0, -150.0, 100.0, -100.0, 50.0, -50.0]
    assert of(rt.handle_speed_targets(T0 + MS, joint_state(NAMES, targets, T0 + MS))) == []
    rt.change_parameters(T0 + 2 * MS, {'max_speed': [180.0]}, 'invalid_input')
    assert rt.snapshot.speed_targets.tolist() == targets          # still within
    rt.change_parameters(T0 + 3 * MS, {'max_speed': [100.0]}, 'invalid_input')
    assert rt.snapshot.speed_targets is None                      # 150 > 100: dropped


# ---------------------------------------------------------------------- validate, then build
def test_a_prepared_candidate_applies_as_one_prepared_at_once():
    # the node validates at once and builds on the worker: the swap is the same apply
    one, two = runtime(), runtime()
    for rt in (one, two):
        rt.handle_speed_array(T0, array(SPEEDS))
        rt.handle_torque(T0 + MS, vector3(TORQUE_B))
    whole = one.apply(one.prepare({'allocation_law': 'l2', 'blend_k': 0.3}), T0 + 2 * MS)
    cfg = two.validate({'allocation_law': 'l2'})
    cfg = two.validate({'blend_k': 0.3}, base=cfg)         # merged into the accepted one
    split = two.apply(Candidate.of(cfg, two.node_name), T0 + 2 * MS)
    assert [type(o) for o in whole] == [type(o) for o in split] == [ConfigOutput]
    assert whole[0].yaml == split[0].yaml
    np.testing.assert_array_equal(answer(one.handle_torque(T0 + 3 * MS, vector3(TORQUE_B))),
                                  answer(two.handle_torque(T0 + 3 * MS, vector3(TORQUE_B))))


# ---------------------------------------------------------------------- implausible readings
@pytest.mark.parametrize('params, speeds, wheel', [
    ({}, [1e102, 0, 0, 0, 0, 0], 0),                          # far beyond any wheel
    ({'wheel_inertia': [1e100], 'max_momentum': [4.0]},       # 2 rad/s of a 1e100 kg m^2
     [0, 2.0, 0, 0, 0, 0], 1),                                # wheel: 2e100 N m s
    ({'max_speed': [190.0]}, [0, 0, -1901.0, 0, 0, 0], 2),    # beyond 10 x max_speed
    ({'speed_plausibility': 2.0}, [0, 0, 0, 401.0, 0, 0], 3),  # beyond 2 x h_max / J
])
def test_an_implausible_reading_is_dropped_and_commands_use_static_bounds(params, speeds,
                                                                          wheel):
    rt = runtime(power_limit=[15.0], **params)
    good = np.zeros(6)                          # plausible on every wheel of every row
    assert of(rt.handle_joint_state(T0, joint_state(NAMES, good)), Rejection) == []
    out = rt.handle_joint_state(T0 + MS, joint_state(NAMES, speeds))
    rej = rejected(out, 'implausible')
    assert f'wheel(s) [{wheel}]' in rej.text and 'reading dropped' in rej.text
    assert rt.faults['implausible'] == 1 and rt.faults['nonfinite'] == 0
    assert rt.snapshot.speeds is None            # the reading before it is dropped too
    # the commands are answered, on the static bounds, and the status says so
    out = rt.handle_torque(T0 + 2 * MS, vector3(TORQUE_B))
    np.testing.assert_array_equal(answer(out), expected(rt, TORQUE_B))
    values = status(out)
    assert values[FIELD['bounds_measured']] == 0.0 and values[FIELD['tach_fresh']] == 0.0
    # a plausible reading is taken again
    rt.handle_joint_state(T0 + 3 * MS, joint_state(NAMES, good))
    out = rt.handle_torque(T0 + 4 * MS, vector3(TORQUE_B))
    assert status(out)[FIELD['bounds_measured']] == 1.0 and of(out, Rejection) == []


def test_a_reading_at_the_plausible_speed_is_kept():
    rt = runtime(max_speed=[190.0])
    edge = [1900.0, -1900.0, 0, 0, 0, 0]                      # exactly 10 x max_speed
    assert of(rt.handle_joint_state(T0, joint_state(NAMES, edge)), Rejection) == []
    np.testing.assert_array_equal(rt.snapshot.speeds, edge)


# ---------------------------------------------------------------------- a reading reused
@pytest.mark.parametrize('tach_hz', [2.5, 5.0, 10.0, 50.0])
@pytest.mark.parametrize('push', [0.15, 0.3])     # torque per wheel asked of the wheels [N m]
def test_a_reading_reused_for_many_commands_never_carries_a_wheel_past_max_speed(
        tach_hz, push):
    # 50 Hz commands that drive every wheel out toward max_speed 190 rad/s, the wheel speeds
    # read at tach_hz from an exact plant outside the runtime (Basilisk's limiting at 10
    # effector updates per command): the bounds count the torque held since the reading
    from wheel_plant import limited
    rt = runtime(power_limit=[15.0], max_speed=[190.0])
    W, J = build_step(rt.config).array.W, 0.02
    torque_B = -(W @ np.full(6, push))            # W u = -torque_B: u = push on each wheel
    omega = np.array([170.0, 175.0, 180.0, 185.0, 188.0, 189.5])
    period, updates = 20 * MS, 10
    every = int(round(50.0 / tach_hz))
    peak, changed = 0.0, 0
    for k in range(200):                          # 4 s
        now = T0 + k * period
        if k % every == 0:
            rt.handle_joint_state(now, joint_state(NAMES, omega, now))
        u = answer(rt.handle_torque(now, vector3(torque_B)))
        for _ in range(updates):
            applied = np.array([limited(u[i], omega[i], 0.2, 0.0, 15.0, 190.0)
                                for i in range(6)])
            changed += int(np.any(np.abs(applied - u) > 1e-12))
            omega = omega + applied * (period * 1e-9 / updates) / J
            peak = max(peak, float(np.max(np.abs(omega))))
    assert peak <= 190.0 * (1 + 1e-12)
    assert changed == 0


@pytest.mark.parametrize('commands', [1, 5, 100])     # 100: past the merging of the held
def test_the_impulse_since_a_reading_is_the_sum_of_the_torques_held(commands):
    # max_speed 100 rad/s: within tach_timeout the wheels at 70 rad/s could reach it, so the
    # runtime keeps the torques it holds (it need not when no bound could depend on them)
    rt = runtime(tach_timeout=5.0, max_speed=[100.0])
    rng = np.random.default_rng(184 + commands)
    first = answer(rt.handle_torque(T0, vector3(TORQUE_B)))      # held when the reading comes
    t_read = T0 + 3 * MS
    rt.handle_joint_state(t_read + MS, joint_state(NAMES, SPEEDS, t_read))   # 1 ms late
    truth, last, held = np.zeros(6), t_read, first
    now = t_read + MS
    for _ in range(commands):
        now += int(rng.integers(1, 40)) * MS
        u = answer(rt.handle_torque(now, vector3(rng.uniform(-0.1, 0.1, 3))))
        truth += held * ((now - last) * 1e-9)
        last, held = now, u
    end = now + 7 * MS
    truth += held * ((end - last) * 1e-9)
    np.testing.assert_allclose(rt.state.impulse(end), truth, rtol=1e-12, atol=1e-18)
    # a new reading starts again from the torques in force
    rt.handle_joint_state(end, joint_state(NAMES, SPEEDS, end))
    np.testing.assert_allclose(rt.state.impulse(end + 2 * MS), held * 0.002, rtol=1e-12)


# ---------------------------------------------------------------------- a time far ahead
def test_a_time_decades_ahead_costs_one_tick_not_one_per_period():
    # a replayed stamp with a flipped high bit (decades ahead) made advance() run a
    # diagnostics tick for every 0.2 s period in between, until memory ran out
    from rw_allocator.runtime.allocator_runtime import MAX_CATCH_UP
    from rw_allocator.runtime.outputs import DiagnosticOutput
    rt = runtime()
    period = rt.snapshot.diagnostics_period_ns
    far = T0 + 10 * MAX_CATCH_UP * period + 7       # 20,000 s ahead at 5 Hz
    out = rt.advance(far)
    assert len(of(out, DiagnosticOutput)) <= 2
    assert far < rt.state.diag_next <= far + period
    # an ordinary gap is caught up tick by tick
    rt = runtime()
    gap = T0 + 50 * period
    assert len(of(rt.advance(gap), DiagnosticOutput)) >= 1
    assert rt.state.diag_next == T0 + 51 * period
    assert MAX_CATCH_UP * period > 60 * NS          # a minute's gap is an ordinary one
    rt = runtime()
    assert of(rt.advance(T0 + (1 << 60)), DiagnosticOutput)      # decades: one tick
