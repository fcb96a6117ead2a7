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
The runtime core under random interleavings of every input (hypothesis stateful, no DDS).

A :class:`RuntimeMachine` drives one :class:`AllocatorRuntime` the way the node and the replay
do: torque, momentum and feed-forward commands (good, huge, tiny, NaN, stamped in the future
or behind the previous stamp), wheel speeds (good, NaN, wrong or duplicate names, wrong
length, stale stamps), ``wheel_enabled``, parameter changes (valid and invalid; one at a time,
atomic through prepare/apply as the node's hooks do, and as ``/parameter_events``), time
advancing with the timers, and clock jumps both ways (the node's jump callback, and a replay's
earlier ``now``). The messages are the real ROS message classes (no DDS is started).

The model keeps what was sent and what was accepted, independently of the runtime's
internals; after every step the invariants compare it with the runtime:

- every published array has one value per configured wheel (the status: its layout);
- disabled wheels get exactly 0, no wheel torque exceeds its limit (1e-12 relative), no
  speed command asks for more momentum than the wheel's limit;
- every published number is finite, every diagnostic formats;
- the configuration in force equals the one the last accepted change produced, validated as
  a whole from the previous one (never a mix of a refused change);
- the rejected-input counters equal the rejections the model predicted and saw, the step
  counters the answers it got, the clock-jump counter the backward jumps it made.

``make test`` runs a fixed sample (profile ``ci``); ``make fuzz`` (profile ``fuzz``) at least
1000 sequences. Both print how many sequences and steps ran.
"""

import math
from typing import Any, Dict, List, Mapping, Optional

from conftest import FUZZ
from geometry_msgs.msg import Vector3Stamped
from hypothesis import settings, strategies as st
from hypothesis.stateful import (initialize, invariant, precondition, rule,
                                 RuleBasedStateMachine, run_state_machine_as_test)
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter
from rw_allocator.config.config import config_from_parameters
from rw_allocator.config.table import PARAMETERS_BY_NAME
from rw_allocator.geometry.wheel_array import WheelArray
from rw_allocator.runtime.allocator_runtime import (
    AllocatorRuntime, ArrayOutput, build_step, DiagnosticOutput, NODE_NAME, NS,
    ParameterRequest, Rejection)
from rw_allocator.runtime.status import MODES, STATUS_FIELDS
from rw_allocator.runtime.topics import (ALLOCATION_STATUS, TORQUE_COMMAND, WHEEL_SPEED_COMMANDS,
                                         WHEEL_SPEEDS, WHEEL_TORQUE_COMMANDS)
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, UInt8MultiArray

T0 = 1_700_000_000 * NS                     #: start time [ns]
MS = 1_000_000                              #: one millisecond [ns]
REL = 1e-12                                 #: relative tolerance of a limit
MODE = STATUS_FIELDS.index('mode')
UTILIZATION = STATUS_FIELDS.index('torque_utilization')
TACH_FRESH = STATUS_FIELDS.index('tach_fresh')

#: Sequences and steps run by this process (printed at the end of the test).
COUNTS = {'sequences': 0, 'steps': 0}

# ---------------------------------------------------------------------- configurations
FOUR = {'wheel_names': ['p1', 'p2', 'p3', 'p4'], 'symmetric.count': 4, 'symmetric.axis': 'z'}
FIVE = {'wheel_axes': [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0,
                       -1.0, 1.0, 1.0],
        'max_torque': [0.2, 0.1, 0.15, 0.3, 0.05]}
#: Wheel configurations a change may switch to (each makes a valid configuration alone).
GEOMETRIES = [
    {'symmetric.count': 6},                                     # the default
    {'symmetric.count': 8},
    {'symmetric.count': 3, 'symmetric.elevation_deg': 20.0},
    {'symmetric.count': 4, 'symmetric.axis': 'z'},
    {'symmetric.count': 5, 'symmetric.axis': 'y'},
    {'wheel_axes': FIVE['wheel_axes']},
    {'wheel_axes': [float(x) for x in np.ravel(WheelArray.symmetric(6, 80.0).axes)]},
    # a near-parallel pair (issue 9, failure 4): refused with a clear reason or allocated
    {'wheel_axes': [1.0, 2.0, 3.0, 1.00000003, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                    0.0, 0.0, 1.0]},
]
#: A geometry change resets what depends on the wheel count.
RESET = {'wheel_axes': [], 'wheel_names': [], 'enabled': [], 'max_torque': [0.2],
         'max_momentum': [4.0], 'wheel_inertia': [0.02]}

LIMITS = st.one_of(st.floats(1e-3, 1e3), st.sampled_from([1e-10, 1e-6, 1e6, 1e200]))
#: One change of a scalar or a law (valid and invalid values alike).
SETTINGS = st.one_of(
    st.fixed_dictionaries({'allocation_law': st.sampled_from(['linf', 'l2', 'blend', 'l3'])}),
    st.fixed_dictionaries({'allocation_law': st.just('blend'),
                           'blend_k': st.sampled_from([0.0, 0.3, 1.0, 1.5, -0.1])}),
    st.fixed_dictionaries({'diagnostics_rate_hz': st.sampled_from([1.0, 5.0, 50.0, 1e6, 0.0])}),
    st.fixed_dictionaries({'control_rate_hz': st.sampled_from([10.0, 50.0, 200.0, 1e9])}),
    st.fixed_dictionaries({'tach_timeout': st.sampled_from([0.05, 0.5, 5.0, 1e12])}),
    st.fixed_dictionaries({'stamp_tolerance': st.sampled_from([0.0, 0.1, 1.0])}),
    st.fixed_dictionaries({'feedforward_timeout': st.sampled_from([0.1, 0.5, -1.0])}),
    st.fixed_dictionaries({'null_space.gain': st.sampled_from([0.0, 0.5, 5.0])}),
    st.fixed_dictionaries({'max_torque': st.lists(LIMITS, min_size=1, max_size=1)}),
    st.fixed_dictionaries({'max_momentum': st.lists(LIMITS, min_size=1, max_size=1)}),
    st.fixed_dictionaries({'max_torque': st.sampled_from([[-1.0], [math.nan], [0.1, 0.2],
                                                          [math.inf]])}),
    st.fixed_dictionaries({'unknown_parameter': st.just(1.0)}),
)


def _finite(values: Any) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))


# ---------------------------------------------------------------------- messages
def _stamp_msg(msg: Any, t_ns: int) -> Any:
    msg.header.stamp.sec, msg.header.stamp.nanosec = t_ns // NS, t_ns % NS
    return msg


def vector3(v: Any, t_ns: int = 0) -> Vector3Stamped:
    """
    Build a geometry_msgs/Vector3Stamped.

    :param v: the vector [N m] or [N m s]
    :param t_ns: header stamp [ns], 0: "now"
    :return: the message
    """
    msg = Vector3Stamped()
    msg.vector.x, msg.vector.y, msg.vector.z = (float(c) for c in v)
    return _stamp_msg(msg, t_ns)


def joint_state(names: List[str], velocity: List[float], t_ns: int = 0) -> JointState:
    """
    Build a sensor_msgs/JointState.

    :param names: joint names
    :param velocity: velocities [rad/s]
    :param t_ns: header stamp [ns], 0: "now"
    :return: the message
    """
    msg = JointState(name=list(names), velocity=[float(x) for x in velocity])
    return _stamp_msg(msg, t_ns)


def parameter_event(changes: Mapping[str, Any]) -> ParameterEvent:
    """
    Build the rcl_interfaces/ParameterEvent the node publishes for accepted changes.

    :param changes: {parameter of the table: value}
    :return: the event, typed as the table declares each parameter
    """
    params = []
    for name, value in changes.items():
        kind = Parameter.Type[PARAMETERS_BY_NAME[name].ros_type.replace('PARAMETER_', '')]
        params.append(Parameter(name, kind, value).to_parameter_msg())
    return ParameterEvent(node='/' + NODE_NAME, changed_parameters=params)


# ---------------------------------------------------------------------- the machine
class RuntimeMachine(RuleBasedStateMachine):
    """One runtime and the model of what it was sent (see the module docstring)."""

    def __init__(self):
        """Start a sequence (the runtime itself is made by :meth:`start`)."""
        super().__init__()
        COUNTS['sequences'] += 1
        self.rt: Optional[AllocatorRuntime] = None
        self.now = T0
        self.last_now = T0                  # the last time the runtime was given
        self.stamps: Dict[str, int] = {}    # per topic: the newest stamp accepted
        self.faults: Dict[str, int] = {}    # what the counters must say
        self.torque_steps = 0
        self.momentum_steps = 0
        self.clock_jumps = 0
        self.config = None                  # the configuration the last change produced
        #: (configuration in force, output) of every runtime call since the last step
        self.out: List[Any] = []
        self.speeds_t: Optional[int] = None   # time of the last accepted speeds [ns]
        self.diag_periods = set()           # diagnostics periods since the last status [ns]

    # ------------------------------------------------------------------ plumbing
    def _observe(self) -> None:
        """Note that the runtime gets the time now: an earlier one is one backward jump."""
        if self.now < self.last_now:        # a replay's earlier time
            self._jumped()
        self.last_now = self.now

    def call(self, handler=None, *args) -> List[Any]:
        """
        Run the timers to now, then one handler.

        :return: what the handler returned (the timers' outputs without a handler)
        """
        self._observe()
        out = self._seen(self.rt.advance(self.now))
        return out if handler is None else self._seen(handler(self.now, *args))

    def _jumped(self) -> None:
        self.clock_jumps += 1
        self.stamps.clear()
        self.speeds_t = None                # tach ages restart: no claim on freshness

    def _seen(self, out: List[Any]) -> List[Any]:
        """Keep outputs with the configuration they were made under; count what happened."""
        COUNTS['steps'] += 1
        self.out += [(self.rt.config, o) for o in out]
        for o in out:
            if isinstance(o, Rejection):
                self.faults[o.kind] = self.faults.get(o.kind, 0) + 1
            elif isinstance(o, DiagnosticOutput):
                self.diag_periods = {self.rt.snapshot.diagnostics_period_ns}
            elif isinstance(o, ArrayOutput) and o.topic == ALLOCATION_STATUS:
                if o.values[MODE] == MODES['momentum']:
                    self.momentum_steps += 1
                else:
                    self.torque_steps += 1
                if o.values[UTILIZATION] > 1.0 + 1e-9:
                    self.faults['out_of_envelope'] = self.faults.get('out_of_envelope', 0) + 1
        return out

    def _stamp_ok(self, topic: str, t_ns: int) -> Optional[str]:
        """Predict the stamp rule: None (accepted) or the rejection kind."""
        self._observe()
        if t_ns == 0:
            return None
        tol = int(self.config.stamp_tolerance * 1e9)
        if t_ns > self.now + tol:
            return 'future_stamp'
        last = self.stamps.get(topic)
        if last is not None and t_ns < last - tol:
            return 'stamp_backwards'
        self.stamps[topic] = max(t_ns, last or 0)
        return None

    def _rejections(self, out: List[Any]) -> List[str]:
        return [o.kind for o in out if isinstance(o, Rejection)]

    def _answers(self, out: List[Any], topic: str = WHEEL_TORQUE_COMMANDS) -> List[Any]:
        return [o for o in out if isinstance(o, ArrayOutput) and o.topic == topic]

    def _expect(self, changes: Mapping[str, Any]):
        """Return the configuration a change must give (validated whole), None if refused."""
        try:
            cfg = config_from_parameters({**self.config.parameters(), **changes})
            build_step(cfg)
        except ValueError:
            return None
        return cfg

    # ------------------------------------------------------------------ start
    @initialize(params=st.sampled_from([{}, FOUR, FIVE, {'allocation_law': 'blend',
                                                         'blend_k': 0.5}]))
    def start(self, params):
        """Start the runtime on one of a few configurations."""
        self.config = config_from_parameters(params)
        self.rt = AllocatorRuntime(self.config, T0)
        self.diag_periods = {self.rt.snapshot.diagnostics_period_ns}
        self.faults = dict.fromkeys(self.rt.faults, 0)

    # ------------------------------------------------------------------ commands
    @rule(torque=st.one_of(
        st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),               # good
        st.lists(st.floats(-1e300, 1e300), min_size=3, max_size=3),           # huge
        st.lists(st.sampled_from([0.0, 5e-324, -1e-300, 1e-200]), min_size=3, max_size=3)),
        stamp=st.sampled_from(['zero', 'now', 'late', 'future', 'old']))
    def torque(self, torque, stamp):
        """Send a finite torque command [N m]: answered unless its stamp is refused."""
        t = {'zero': 0, 'now': self.now, 'late': self.now - 30 * MS,
             'future': self.now + 5 * NS, 'old': self.now - 100 * NS}[stamp]
        kind = self._stamp_ok(TORQUE_COMMAND, t)
        out = self.call(self.rt.handle_torque, vector3(torque, t))
        if kind is None:
            assert len(self._answers(out)) == 1, (torque, stamp, out)
            assert self._rejections(out) == [], out
            status = self._answers(out, ALLOCATION_STATUS)[-1].values
            if (self.speeds_t is not None
                    and (self.now - self.speeds_t) * 1e-9 > self.config.tach_timeout):
                assert status[TACH_FRESH] == 0.0, 'speeds older than tach_timeout read fresh'
        else:
            assert self._rejections(out) == [kind] and not self._answers(out), out

    @rule(bad=st.sampled_from([math.nan, math.inf, -math.inf]), k=st.integers(0, 2),
          topic=st.sampled_from(['torque', 'momentum', 'feedforward']))
    def nonfinite_command(self, bad, k, topic):
        """Send a command with NaN or Inf: rejected as ``nonfinite``, nothing published."""
        v = [0.01, 0.02, 0.03]
        v[k] = bad
        handler = {'torque': self.rt.handle_torque, 'momentum': self.rt.handle_momentum,
                   'feedforward': self.rt.handle_feedforward}[topic]
        was_momentum = self.rt.momentum_mode
        out = self.call(handler, vector3(v))
        assert self._rejections(out) == ['nonfinite'] and not self._answers(out), out
        assert self.rt.momentum_mode == was_momentum

    @rule(n=st.integers(2, 30))
    def nan_flood(self, n):
        """Flood NaN commands: diagnostics at their rate, at most one at once (level change)."""
        self.call()                         # a clock jump first (its own level change)
        immediate = 0
        for _ in range(n):
            out = self._seen(self.rt.handle_torque(self.now, vector3([math.nan, 0.0, 0.0])))
            immediate += sum(isinstance(o, DiagnosticOutput) for o in out)
        assert immediate <= 1, f'{immediate} immediate diagnostics for {n} identical NaNs'

    @rule(momentum=st.lists(st.floats(-20.0, 20.0), min_size=3, max_size=3))
    def momentum(self, momentum):
        """Send a momentum command [N m s]: momentum mode, answered by the control ticks."""
        out = self.call(self.rt.handle_momentum, vector3(momentum))
        assert self._rejections(out) == [] and self.rt.momentum_mode

    @rule(ff=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3))
    def feedforward(self, ff):
        """Send a torque feed-forward [N m], added to later commands while young."""
        assert self._rejections(self.call(self.rt.handle_feedforward, vector3(ff))) == []

    # ------------------------------------------------------------------ wheel inputs
    @rule(data=st.data(), kind=st.sampled_from(
        ['good', 'shuffled', 'stamped', 'nan', 'missing', 'duplicate', 'short', 'old',
         'array', 'array_short']))
    def speeds(self, data, kind):
        """Send wheel speeds [rad/s], good and bad, as JointState or on the array topic."""
        names = list(self.config.wheel_names)
        n = len(names)
        w = data.draw(st.lists(st.floats(-300.0, 300.0), min_size=n, max_size=n))
        expect, t = None, 0
        if kind == 'array':
            out = self.call(self.rt.handle_speed_array, Float64MultiArray(data=w))
        elif kind == 'array_short':
            out = self.call(self.rt.handle_speed_array, Float64MultiArray(data=w[1:]))
            expect = 'wrong_length'
        else:
            vel = list(w)
            if kind == 'shuffled':
                names, vel = names[::-1] + ['other_joint'], vel[::-1] + [1e9]
            elif kind == 'nan':
                vel[data.draw(st.integers(0, n - 1))] = math.nan
                expect = 'nonfinite'
            elif kind == 'missing':
                names, vel = names[1:], vel[1:]
                expect = 'joint_names'
            elif kind == 'duplicate':      # issue 9, failure 9: never "last value wins"
                names, vel = names + [names[0]], vel + [vel[0] + 1.0]
                expect = 'any'
            elif kind == 'short':
                vel = vel[:-1]
                expect = 'wrong_length'
            if kind in ('stamped', 'old'):
                t = self.now if kind == 'stamped' else self.now - 100 * NS
            if expect is None:
                expect = self._stamp_ok(WHEEL_SPEEDS, t)
            out = self.call(self.rt.handle_joint_state, joint_state(names, vel, t))
        rejections = self._rejections(out)
        if expect is None:
            assert rejections == [], out
            np.testing.assert_array_equal(self.rt.snapshot.speeds, w)
            self.speeds_t = t or self.now
        elif expect == 'any':
            assert len(rejections) == 1, f'a duplicate wheel name was accepted: {out}'
        else:
            assert rejections == [expect], (kind, out)

    @rule(data=st.data(), wrong=st.booleans())
    def wheel_enabled(self, data, wrong):
        """Send ``wheel_enabled`` flags, routed as a parameter change (as the node does)."""
        n = self.config.n
        flags = data.draw(st.lists(st.integers(0, 1), min_size=n + wrong, max_size=n + wrong))
        out = self.call(self.rt.handle_wheel_enabled, UInt8MultiArray(data=flags))
        if wrong:
            assert self._rejections(out) == ['wrong_length'], out
            return
        (request,) = [o for o in out if isinstance(o, ParameterRequest)]
        expected = self._expect(request.changes)
        self._seen(self.rt.change_parameters(self.now, request.changes, request.fault))
        self._check_change(expected)

    # ------------------------------------------------------------------ parameters
    def _check_change(self, expected) -> None:
        if expected is not None:
            assert self.rt.config == expected, 'the accepted change was not applied whole'
            self.config = self.rt.config
            self.diag_periods.add(self.rt.snapshot.diagnostics_period_ns)
        assert self.rt.config is self.config, 'a refused change altered the configuration'

    def _draw_change(self, data) -> Dict[str, Any]:
        n = self.config.n
        kind = data.draw(st.sampled_from(['geometry', 'setting', 'per_wheel', 'ratio', 'names']))
        if kind == 'geometry':
            change = dict(RESET, **data.draw(st.sampled_from(GEOMETRIES)))
            if data.draw(st.booleans()):   # keep a per-wheel list of the old count
                change['max_torque'] = [0.1] * n
            return change
        if kind == 'per_wheel':
            name = data.draw(st.sampled_from(['max_torque', 'max_momentum', 'wheel_inertia']))
            return {name: data.draw(st.lists(LIMITS, min_size=n, max_size=n))}
        if kind == 'ratio':                 # one wheel far from the others
            name = data.draw(st.sampled_from(['max_torque', 'max_momentum', 'wheel_inertia']))
            odd = data.draw(st.sampled_from([1e-10, 1e-7, 1e-5, 1e5, 1e7, 1e200]))
            return {name: [1.0] * (n - 1) + [odd]}
        if kind == 'names':
            names = data.draw(st.sampled_from([[f'w{k}' for k in range(n)], ['a'] * n]))
            return {'wheel_names': names}
        return data.draw(SETTINGS)

    @rule(data=st.data())
    def set_parameters(self, data):
        """Set parameters one at a time (SetParameters), each validated with the others."""
        for name, value in self._draw_change(data).items():
            expected = self._expect({name: value})
            out = self.call(self.rt.change_parameters, {name: value}, 'invalid_input')
            assert (self._rejections(out) == []) == (expected is not None), (name, value, out)
            self._check_change(expected)

    @rule(data=st.data())
    def set_parameters_atomically(self, data):
        """Set parameters atomically as the node's hooks do: prepare (on-set), then apply."""
        change = self._draw_change(data)
        expected = self._expect(change)
        self.call()
        try:
            candidate = self.rt.prepare(change)
        except ValueError as exc:
            assert expected is None, f'{change} refused: {exc}'
            assert str(exc).startswith('invalid configuration: ')
        else:
            assert expected is not None, f'{change} accepted'
            self.rt.apply(candidate)
        self._check_change(expected)

    @rule(data=st.data())
    def parameter_event(self, data):
        """Send a ``/parameter_events`` message of this node (the replay's path)."""
        change = {k: v for k, v in self._draw_change(data).items() if k in PARAMETERS_BY_NAME}
        if not change:
            return
        expected = self._expect(change)
        out = self.call(self.rt.handle_parameter_event, parameter_event(change))
        assert (self._rejections(out) == []) == (expected is not None), (change, out)
        self._check_change(expected)

    # ------------------------------------------------------------------ time
    @rule(dt_ms=st.integers(0, 3000))
    def advance(self, dt_ms):
        """Let time pass; the timers run (diagnostics at their rate)."""
        self.now += dt_ms * MS
        period = max(self.diag_periods)     # a new period starts after the pending tick
        passed = self.now - self.last_now   # as the runtime sees it (after a jump: none)
        out = self.call()
        if passed >= 2 * period:            # also after a clock jump
            assert any(isinstance(o, DiagnosticOutput) for o in out), (
                f'no diagnostics in {passed * 1e-6} ms at a period of {period * 1e-6} ms')

    @rule(back_s=st.floats(0.5, 1000.0), callback=st.booleans())
    def clock_jumps_back(self, back_s, callback):
        """Jump /clock back (simulator restart, bag loop): the node's callback or a replay."""
        self.now -= int(back_s * NS)
        if callback:
            self._jumped()
            self.last_now = self.now
            self._seen(self.rt.handle_clock_jump(self.now))

    @rule(ahead_s=st.floats(2.0, 30.0))
    def clock_jumps_ahead(self, ahead_s):
        """Jump /clock ahead: older speeds must then read as stale (see :meth:`torque`)."""
        self.now += int(ahead_s * NS)

    # ------------------------------------------------------------------ invariants
    @precondition(lambda self: self.rt is not None)
    @invariant()
    def outputs_fit_the_configuration(self):
        """Check lengths, disabled wheels, limits, finiteness of everything published."""
        for cfg, o in self.out:
            if isinstance(o, ArrayOutput):
                assert _finite(o.values), f'{o.topic}: {o.values.tolist()}'
            if isinstance(o, ArrayOutput) and o.topic == WHEEL_TORQUE_COMMANDS:
                u = o.values
                assert u.shape == (cfg.n,), (u.shape, cfg.n)
                assert np.all(u[~cfg.enabled] == 0.0), (u.tolist(), cfg.enabled.tolist())
                over = np.abs(u) / cfg.tau_max
                assert np.all(over <= 1.0 + REL), f'|u| / limit = {over.tolist()}'
            elif isinstance(o, ArrayOutput) and o.topic == WHEEL_SPEED_COMMANDS:
                assert o.values.shape == (cfg.n,)
                assert np.all(o.values[~cfg.enabled] == 0.0)
                assert np.all(np.abs(o.values) * cfg.inertia <= cfg.h_max * (1.0 + REL))
            elif isinstance(o, ArrayOutput):
                assert len(o.values) == len(o.labels) == len(STATUS_FIELDS) + 2 * cfg.n
            elif isinstance(o, DiagnosticOutput):
                assert o.key_values['config_id'] == cfg.config_id
        self.out = []

    @precondition(lambda self: self.rt is not None)
    @invariant()
    def configuration_and_counters_match_the_model(self):
        """Check the configuration is the last accepted one and the counters what was sent."""
        assert self.rt.config is self.config
        faults = self.rt.faults
        jumps = faults.pop('clock_jumps', None)
        if jumps is None:
            jumps = self.rt.clock_jumps
        assert jumps == self.clock_jumps
        assert faults == {k: self.faults.get(k, 0) for k in faults}, (faults, self.faults)
        assert self.rt.steps == (self.torque_steps, self.momentum_steps)


@pytest.mark.fuzzable
def test_runtime_state_machine():
    sequences = 1000 if FUZZ else 100
    run_state_machine_as_test(RuntimeMachine, settings=settings(
        max_examples=sequences, stateful_step_count=100 if FUZZ else 50))
    print(f'\nruntime state machine: {COUNTS["sequences"]} sequences, '
          f'{COUNTS["steps"]} runtime calls')
    assert COUNTS['sequences'] >= sequences
