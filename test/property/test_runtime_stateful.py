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

- every published array has one value per configured wheel (the status: one per field);
- answer first: every status pairs with the answer just before it (the same step: its torques,
  time and stamp, and the configuration the answer was made under), whether the caller
  reads its report at once, later, or never (the next call builds it, into that step's own
  outputs); no answer comes before the previous one's report is built;
- disabled wheels get exactly 0, no wheel torque exceeds its limit (1e-12 relative), no
  speed command asks for more momentum than the wheel's limit;
- every published number is finite, every diagnostic formats;
- the configuration in force equals the one the last accepted change produced, validated as
  a whole from the previous one (never a mix of a refused change);
- the rejected-input counters equal the rejections the model predicted and saw, the step
  counters the answers it got, the clock-jump counter the backward jumps it made;
- ``scaled_commands`` counts the torque commands beyond the law's capacity, decided apart from
  the runtime (:func:`beyond_capacity`: the zonotope's facet gauge for L-inf, checked against
  the HiGHS LP of ``lp_truth``; numpy's pseudo-inverse for L2; both bounding the blend), and
  each decided command's status says the same;
- ``/diagnostics`` stay at their rate under any input pattern: between clock jumps and changes
  of the period, any window of the runtime's own time [a, b] holds at most
  ``(b - a) / period + 2`` of them (a burst alternating bad, outside- and inside-envelope
  commands is one of the rules).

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
from lp_truth import lp_minimax
import numpy as np
import pytest
from rcl_interfaces.msg import ParameterEvent
from rclpy.parameter import Parameter
from rw_allocator.config.config import config_from_parameters
from rw_allocator.config.table import PARAMETERS_BY_NAME
from rw_allocator.geometry.wheel_array import WheelArray
from rw_allocator.runtime.allocator_runtime import (
    AllocatorRuntime, build_step, CommandOutput, ConfigOutput, DiagnosticOutput, NODE_NAME, NS,
    ParameterRequest, Rejection, StatusOutput)
from rw_allocator.runtime.status import STATUS_FIELDS, STATUS_INDEX, status_values
from rw_allocator.runtime.topics import TORQUE_COMMAND, WHEEL_SPEEDS
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, UInt8MultiArray

T0 = 1_700_000_000 * NS                     #: start time [ns]
MS = 1_000_000                              #: one millisecond [ns]
REL = 1e-12                                 #: relative tolerance of a limit
UTILIZATION = STATUS_INDEX['torque_utilization']
TACH_FRESH = STATUS_INDEX['tach_fresh']
TACH_AGE = STATUS_INDEX['tach_age']

#: Relative distance to the envelope edge inside which :func:`beyond_capacity` does not decide.
EDGE = 1e-6
#: Sequences and steps run by this process, torque commands answered, how many of those the
#: independent truth decided, and how many facet gauges the LP checked (printed at the end).
COUNTS = {'sequences': 0, 'steps': 0, 'commands': 0, 'decided': 0, 'lp_checks': 0,
          'health_disabled': 0}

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
    # a near-parallel pair: refused with a clear reason or allocated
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
    st.fixed_dictionaries({'status_rate_hz': st.sampled_from([0.0, 20.0, 500.0, 1e4, -1.0])}),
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
    # wheel limits, friction, control axes, speed targets, health (valid and not)
    st.fixed_dictionaries({'power_limit': st.sampled_from([[0.0], [0.5], [20.0], [-1.0]])}),
    st.fixed_dictionaries({'max_speed': st.sampled_from([[0.0], [150.0], [400.0], [2e4]])}),
    st.fixed_dictionaries({'min_torque': st.sampled_from([[0.0], [0.001], [10.0]])}),
    st.fixed_dictionaries({'friction.coulomb': st.sampled_from([[0.0], [0.002], [-0.1]]),
                           'friction.feedforward': st.booleans()}),
    st.fixed_dictionaries({'control_axes': st.sampled_from(
        [[], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 0.0, 2.0, 0.0, 0.0],
         [1.0, 0.0]])}),
    st.fixed_dictionaries({'wheel_speed_targets': st.sampled_from([[], [1.0, 2.0]])}),
    st.fixed_dictionaries({'health.mode': st.sampled_from(['off', 'report', 'disable', 'on'])}),
)


def _finite(values: Any) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))


# ---------------------------------------------------------------------- independent truth
def facet_gauge(axes: np.ndarray, limits: np.ndarray, c: np.ndarray) -> float:
    """
    L-inf gauge of c by brute force: the largest ``|n . c| / h(n)`` over the zonotope's normals.

    The facets of the zonotope {sum_k x_k a_k : |x_k| <= L_k} (3-D) are normal to the cross
    products of pairs of axes; its support along n is ``h(n) = sum_k L_k |n . a_k|``.

    :param axes: spin axes, (m, 3), rank 3
    :param limits: L, (m,)
    :param c: the command, (3,)
    :return: the smallest t with c in t times the zonotope
    """
    i, j = np.triu_indices(len(axes), 1)
    normals = np.cross(axes[i], axes[j])
    norm = np.linalg.norm(normals, axis=1)
    normals = normals[norm > 1e-12] / norm[norm > 1e-12, None]
    support = np.abs(normals @ axes.T) @ limits
    return float(np.max(np.abs(normals @ c) / support))


def beyond_capacity(cfg, c: np.ndarray) -> Optional[bool]:
    """
    Tell whether the enabled wheels' law cannot deliver the W-space torque c (no rw_allocator).

    L-inf: the facet gauge; L2: the largest wheel fraction of numpy's pseudo-inverse; the
    blend lies between the L-inf gauge and ``(1 - k) gauge + k (L2 fraction)``. Commands and
    limits are scaled first (the fractions are homogeneous), so huge and tiny ones are exact.

    :param cfg: the configuration in force
    :param c: W-space torque [N m], (3,), finite
    :return: True (beyond), False (within), None when it cannot tell: rank or conditioning
        below 1e-6, or within :data:`EDGE` of the edge
    """
    axes, limits = cfg.axes[cfg.enabled], cfg.tau_max[cfg.enabled]
    if len(axes) < 3:
        return None
    sv = np.linalg.svd(axes, compute_uv=False)
    if sv[-1] < 1e-6 * sv[0]:
        return None
    size, top = float(np.abs(c).max()), float(limits.max())
    if size == 0.0:
        return False
    c1, l1, ratio = c / size, limits / top, size / top
    t_inf = facet_gauge(axes, l1, c1) * ratio
    t_l2 = float(np.max(np.abs(np.linalg.pinv(axes.T) @ c1) / l1)) * ratio
    lo, hi = {'linf': (t_inf, t_inf), 'l2': (t_l2, t_l2),
              'blend': (t_inf, (1.0 - cfg.blend_k) * t_inf + cfg.blend_k * t_l2)}[cfg.law]
    if lo > 1.0 + EDGE:
        return True
    if hi < 1.0 - EDGE:
        return False
    return None


def check_gauge_with_lp(cfg, c: np.ndarray) -> None:
    """Check :func:`facet_gauge` against the HiGHS minimax LP (well-scaled limits only)."""
    axes, limits = cfg.axes[cfg.enabled], cfg.tau_max[cfg.enabled]
    if len(axes) < 3 or limits.max() > 1e3 * limits.min() or not np.any(c):
        return
    c1, l1 = c / np.abs(c).max(), limits / limits.max()
    t_lp = lp_minimax(axes.T, l1, c1)[0]
    assert math.isclose(facet_gauge(axes, l1, c1), t_lp, rel_tol=1e-5), (c.tolist(), t_lp)
    COUNTS['lp_checks'] += 1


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
        self.torque_steps = 0               # torque commands answered
        self.answers = 0                    # wheel torque commands published (every step)
        self.beyond = [0, 0]                # scaled_commands: [decided beyond, not decided within]
        #: (configuration, answer) of the step answered and not yet settled
        self.unsettled: Optional[tuple] = None
        #: the outputs of that step when only its answer was read (the rest unread)
        self.unread = None
        self.status_t: Optional[int] = None   # time of the last status (status_rate_hz) [ns]
        self.status_restart = False         # a jump came while a step was pending
        self.clock_jumps = 0
        self.config = None                  # the configuration the last change produced
        #: (configuration in force, output) of every runtime call since the last step
        self.out: List[Any] = []
        self.speeds_t: Optional[int] = None   # time of the last accepted speeds [ns]
        self.speeds_w: Optional[np.ndarray] = None    # the last accepted speeds [rad/s]
        self.ff: Optional[tuple] = None     # (feed-forward [N m], time accepted [ns])
        self.diag_periods = set()           # diagnostics periods since the last status [ns]
        #: diagnostics since the last clock jump or period change: the period [ns], their
        #: count, the smallest ``k period - t_k`` (k, t_k [ns]) and the latest stamp [ns]
        self.window: Optional[Dict[str, Any]] = None

    # ------------------------------------------------------------------ plumbing
    def _observe(self) -> None:
        """Note that the runtime gets the time now: over stamp_tolerance earlier is a jump."""
        if self.now < self.last_now - int(self.config.stamp_tolerance * NS):   # a replay's
            self._jumped()
            self.last_now = self.now
        else:                               # jitter within the tolerance: time stands still
            self.last_now = max(self.now, self.last_now)

    def call(self, handler=None, *args) -> List[Any]:
        """
        Run the timers to now, then one handler.

        :return: what the handler returned (the timers' outputs without a handler)
        """
        self._observe()
        out = self._seen(self.rt.advance(self.now))
        if handler is None:
            return out
        out = self._seen(handler(self.now, *args))
        for req in [o for o in out if isinstance(o, ParameterRequest) and o.reason]:
            # the health monitor disables a wheel: routed as the node's parameter server does
            assert self.config.health_mode == 'disable' and req.fault == 'invalid_enable'
            assert self._rejections(self._seen(self.rt.change_parameters(
                req.t_ns, req.changes, req.fault))) == []
            self.config = self.rt.config
            COUNTS['health_disabled'] += 1
        return out

    def _jumped(self) -> None:
        self.clock_jumps += 1
        if self.unsettled is None:          # the status rate restarts on the new time line
            self.status_t = None
        else:                               # ... after the pending step, settled first
            self.status_restart = True
        self.stamps.clear()
        self.speeds_t = self.speeds_w = self.ff = None  # dropped by the jump
        self.window = None

    def _diagnostic_at(self, t_ns: int) -> None:
        """
        Check the rate of ``/diagnostics`` with one more at ``t_ns`` (the runtime's own time).

        Over any window [t_i, t_j] of diagnostics i..j: ``j - i + 1 <= (t_j - t_i) / p + 2``,
        i.e. ``(j p - t_j) - (i p - t_i) <= p``: the smallest earlier ``i p - t_i`` suffices.
        A stamp behind the previous one (time stepped back within stamp_tolerance, not a jump)
        counts at the previous one: the runtime's time line does not go back.
        """
        w = self.window
        if w is None:
            w = self.window = {'period': self.rt.snapshot.diagnostics_period_ns, 'count': 0,
                               'low': None, 'low_k': 0, 'low_t': t_ns, 'last_t': t_ns}
        t = w['last_t'] = max(t_ns, w['last_t'])
        period, k = w['period'], w['count']
        key = k * period - t
        if w['low'] is None or key < w['low']:
            w.update(low=key, low_k=k, low_t=t)
        assert key - w['low'] <= period, (
            f'{k - w["low_k"] + 1} diagnostics in {(t - w["low_t"]) * 1e-9:.4f} s at a period '
            f'of {period * 1e-9:g} s')
        w['count'] = k + 1

    def _read_unread(self, force: bool = False) -> None:
        """Read the rest of a step whose answer alone was read, once the runtime built it."""
        unread = self.unread
        if unread is None or not (force or unread.built):
            return
        self.unread = None
        self._note(list(unread)[1:], self.unsettled[0])
        if self.unsettled is not None and unread[0] is self.unsettled[1]:
            self._settled(None)             # its status held back by the rate

    def _answer_only(self, outputs) -> List[Any]:
        """Read a command's outputs up to its answer only (a caller reading the rest later)."""
        reading = iter(outputs)
        first = next(reading, None)
        if not isinstance(first, CommandOutput):
            return self._seen(outputs)     # refused: nothing is left to read
        out = self._seen([first])
        self.unread = outputs
        return out

    def _seen(self, out: List[Any]) -> List[Any]:
        """Keep outputs with the configuration they were made under; count what happened."""
        COUNTS['steps'] += 1
        self._read_unread()
        out = list(out)
        self._note(out, self.config)        # until a change: what the call began with
        if self.unsettled is not None and self.unread is None and not self.rt.pending:
            self._settled(None)
        return out

    def _note(self, out: List[Any], cfg) -> None:
        """Keep outputs made under ``cfg`` (and the changes among them); check each kind."""
        for o in out:
            cfg = o.config if isinstance(o, ConfigOutput) else cfg
            self.out.append((cfg, o))
            if isinstance(o, Rejection):
                self.faults[o.kind] = self.faults.get(o.kind, 0) + 1
            elif isinstance(o, DiagnosticOutput):
                self.diag_periods = {self.rt.snapshot.diagnostics_period_ns}
                self._diagnostic_at(o.t_ns)
            elif isinstance(o, CommandOutput):
                if self.unsettled is not None:   # settled, its status held back by the rate
                    self._settled(None)
                self.unsettled = (cfg, o)
                self.answers += 1
            elif isinstance(o, StatusOutput):
                self._settled(o)
            elif isinstance(o, ConfigOutput):
                assert o.config is self.rt.config and o.node_name == '/' + NODE_NAME

    def _settled(self, st: Optional[StatusOutput]) -> None:
        """
        Check how the pending answer was settled: its status (answer first), or none.

        Its status must go out exactly when ``status_rate_hz`` is 0 or at least one period
        has passed since the last status, on the step times (and after a clock jump).
        """
        assert self.unsettled is not None, 'a status without an answer'
        cfg, cmd = self.unsettled
        period = int(1.0 / cfg.status_rate_hz * NS) if cfg.status_rate_hz > 0.0 else 0
        due = period == 0 or self.status_t is None or cmd.t_ns - self.status_t >= period
        assert (st is not None) == due, (
            f'status {"held back" if due else "sent"} at {cmd.t_ns - (self.status_t or 0)} '
            f'ns after the last, status_rate_hz {cfg.status_rate_hz}')
        if st is not None:
            assert st.config is cfg, 'a report paired with another configuration'
            assert st.report.wheel_torques is cmd.torques, 'a report of another step'
            assert (st.t_ns, st.stamp_ns) == (cmd.t_ns, cmd.stamp_ns)
            if cmd.speeds is not None:
                np.testing.assert_array_equal(cmd.speeds, st.report.speed_commands)
            self.status_t = cmd.t_ns
        if self.status_restart:
            self.status_t, self.status_restart = None, False
        self.unsettled = None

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

    def _answers(self, out: List[Any], kind: type = CommandOutput) -> List[Any]:
        return [o for o in out if isinstance(o, kind)]

    def _expect(self, changes: Mapping[str, Any]):
        """Return the configuration a change must give (validated whole), None if refused."""
        try:
            cfg = config_from_parameters({**self.config.parameters(), **changes})
            build_step(cfg)
        except ValueError:
            return None
        return cfg

    # ------------------------------------------------------------------ start
    @initialize(params=st.sampled_from([{}, FOUR, FIVE, {'allocation_law': 'l2'},
                                        {'allocation_law': 'blend', 'blend_k': 0.5}]))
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
        self._command(torque, t)

    @rule(torque=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
          stamp=st.sampled_from(['zero', 'now']), settle=st.booleans())
    def torque_answer_first(self, torque, stamp, settle):
        """
        Read a command's answer, then its report as the node does, or leave the report unread.

        An unread report is built by whatever the runtime is called with next (any rule: a
        change of configuration, a jump, another answer), into the step's own outputs:
        :meth:`_settled` checks the pair.
        """
        t = 0 if stamp == 'zero' else self.now
        kind = self._stamp_ok(TORQUE_COMMAND, t)
        self.call()
        out = self._answer_only(self.rt.handle_torque(self.now, vector3(torque, t)))
        if kind is not None:
            assert self._rejections(out) == [kind] and not self._answers(out), out
            return
        (cmd,) = self._answers(out)
        assert cmd.stamp_ns == (t or self.now)
        assert out[-1] is cmd or isinstance(out[-1], DiagnosticOutput), out
        assert not self._answers(out, StatusOutput)[-1:] or (
            self._answers(out, StatusOutput)[-1].t_ns <= cmd.t_ns)
        self.torque_steps += 1
        self.beyond[1] += 1                 # not decided here: may or may not be scaled
        if settle:                          # its status, unless status_rate_hz holds it back
            unread = self.unread
            self._read_unread(force=True)
            statuses = self._answers(list(unread), StatusOutput)
            assert [s.report.wheel_torques for s in statuses] in ([], [cmd.torques])
            assert not self.rt.pending

    @rule(data=st.data(), then=st.sampled_from(
        ['apply', 'change_parameters', 'parameter_event', 'reset_counters', 'announce',
         'control_tick', 'speeds', 'feedforward', 'momentum', 'wheel_enabled', 'tach_deadline',
         'state_write', 'reject', 'deactivate', 'diagnostics_at']))
    def pending_then(self, data, then):
        """
        Leave a step pending, then call the runtime directly, as the node's callbacks do.

        No :meth:`AllocatorRuntime.advance` comes first (it would build the report): every
        other method must build it before it changes anything, so that its status pairs with
        the configuration and the answer it was made with (:meth:`_settled`).
        """
        self.call()
        out = self._answer_only(self.rt.handle_torque(self.now, vector3([0.01, -0.02, 0.015])))
        if not self._answers(out):          # refused by the step (an invalid input)
            return
        self.torque_steps += 1
        self.beyond[1] += 1                 # not decided here: may or may not be scaled
        getattr(self, f'_then_{then}')(data)

    def _then_apply(self, data):
        change = self._draw_change(data)
        expected = self._expect(change)
        try:
            candidate = self.rt.prepare(change)     # validation only: nothing settled
        except ValueError:
            assert expected is None and self.rt.pending
        else:
            self._seen(self.rt.apply(candidate, now_ns=self.now))
        self._check_change(expected)

    def _then_change_parameters(self, data):
        change = self._draw_change(data)
        expected = self._expect(change)
        out = self._seen(self.rt.change_parameters(self.now, change, 'invalid_input'))
        assert (self._rejections(out) == []) == (expected is not None), (change, out)
        self._check_change(expected)

    def _then_parameter_event(self, data):
        change = {k: v for k, v in self._draw_change(data).items() if k in PARAMETERS_BY_NAME}
        expected = self._expect(change) if change else self.config
        self._seen(self.rt.handle_parameter_event(self.now, parameter_event(change)))
        self._check_change(expected)

    def _then_reset_counters(self, data):
        before, out = self.rt.reset_counters(self.now)
        self._seen(out)
        assert not self.rt.pending
        assert before['clock_jumps'] == self.clock_jumps
        assert {k: before[f'rejected.{k}'] for k in self.faults} == self.faults
        assert self.beyond[0] <= before['scaled_commands'] <= self.beyond[1]
        self.faults = dict.fromkeys(self.faults, 0)
        self.clock_jumps, self.beyond = 0, [0, 0]

    def _then_announce(self, data):
        out = self._seen(self.rt.announce(self.now))
        assert isinstance(out[-1], ConfigOutput) and out[-1].config is self.rt.config

    def _then_control_tick(self, data):
        out = self._answer_only(self.rt.handle_control_tick(self.now))
        assert bool(self._answers(out)) <= self.rt.momentum_mode

    def _then_speeds(self, data):
        w = data.draw(st.lists(st.floats(-300.0, 300.0), min_size=self.config.n,
                               max_size=self.config.n))
        got = self._rejections(self._seen(self.rt.handle_speed_array(
            self.now, Float64MultiArray(data=w))))
        if self._implausible(w):
            assert got == ['implausible'] and self.rt.snapshot.speeds is None
            self.speeds_t = self.speeds_w = None
            return
        assert got == []
        self.speeds_t, self.speeds_w = self.now, np.asarray(w, dtype=float)

    def _implausible(self, w) -> bool:
        """Tell whether a wheel is beyond speed_plausibility x its top speed."""
        cfg = self.config
        top = cfg.h_max / cfg.inertia
        top = np.where((cfg.max_speed > 0) & (cfg.max_speed < top), cfg.max_speed, top)
        return bool(np.any(np.abs(w) > cfg.speed_plausibility * top))

    def _then_feedforward(self, data):
        ff = [0.01, 0.0, -0.02]
        assert self._rejections(self._seen(self.rt.handle_feedforward(
            self.now, vector3(ff)))) == []
        self.ff = (np.asarray(ff), self.now)

    def _then_momentum(self, data):
        self._seen(self.rt.handle_momentum(self.now, vector3([0.1, 0.2, -0.1])))
        assert self.rt.momentum_mode

    def _then_wheel_enabled(self, data):
        flags = data.draw(st.lists(st.integers(0, 1), min_size=self.config.n,
                                   max_size=self.config.n))
        (request,) = [o for o in self._seen(self.rt.handle_wheel_enabled(
            self.now, UInt8MultiArray(data=flags))) if isinstance(o, ParameterRequest)]
        expected = self._expect(request.changes)
        self._seen(self.rt.change_parameters(self.now, request.changes, request.fault))
        self._check_change(expected)

    def _then_tach_deadline(self, data):
        self._seen(self.rt.handle_tach_deadline(self.now))
        assert self.rt.deadline_missed

    def _then_state_write(self, data):
        error = data.draw(st.sampled_from([None, 'disk full']))
        self._seen(self.rt.handle_state_write(self.now, error))

    def _then_reject(self, data):
        out = self._seen(self.rt.reject(self.now, 'invalid_enable', 'refused by the server'))
        assert self._rejections(out) == ['invalid_enable']

    def _then_deactivate(self, data):
        out = self.rt.deactivate(self.now)
        *settled, zero = out
        self._seen(settled)
        assert isinstance(zero, CommandOutput) and not np.any(zero.torques)
        assert (zero.t_ns, zero.stamp_ns) == (self.now, self.now) and zero.speeds is None
        self.out.append((self.rt.config, zero))
        assert not self.rt.momentum_mode and not self.rt.pending
        self.ff = None

    def _then_diagnostics_at(self, data):
        cfg, cmd = self.unsettled
        diag = self.rt.diagnostics_at(self.now)
        assert diag.report.wheel_torques is cmd.torques and diag.config is cfg
        assert self.rt.pending and diag.key_values['config_id'] == cfg.config_id

    @rule(d=st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).filter(
        lambda v: max(map(abs, v)) > 0.1), f=st.floats(0.5, 2.0))
    def torque_near_the_edge(self, d, f):
        """Send f times the L-inf capacity along d [N m]: around the edge of every law."""
        axes, limits = self.config.axes[self.config.enabled], self.config.tau_max
        top = float(limits.max())
        if len(axes) >= 3 and np.linalg.matrix_rank(axes) == 3:
            top /= facet_gauge(axes, limits[self.config.enabled] / top, np.asarray(d))
        self._command([f * top * x for x in d], 0)

    def _command(self, torque: List[float], t_ns: int) -> List[Any]:
        """
        Send one finite torque command [N m] stamped ``t_ns``; check the answer against the model.

        :return: the runtime's outputs
        """
        kind = self._stamp_ok(TORQUE_COMMAND, t_ns)
        beyond = None if kind is not None else self._beyond(torque)
        out = self.call(self.rt.handle_torque, vector3(torque, t_ns))
        if kind is not None:
            assert self._rejections(out) == [kind] and not self._answers(out), out
            return out
        (cmd,) = self._answers(out)
        assert self._rejections(out) == [], out
        self.torque_steps += 1
        COUNTS['commands'] += 1
        # its status (the last one; none when status_rate_hz held it back); the decision
        # below reads the report itself, which the runtime keeps whatever the rate
        statuses = [s for s in self._answers(out, StatusOutput)
                    if s.report.wheel_torques is cmd.torques]
        report = self.rt.snapshot.report
        assert report.wheel_torques is cmd.torques
        status = status_values(report, math.inf, self.config.momentum_torque)
        if statuses:
            assert statuses[0].values[:TACH_AGE] == status[:TACH_AGE]
            status = statuses[0].values
        if (self.speeds_t is not None
                and (self.now - self.speeds_t) * 1e-9 > self.config.tach_timeout):
            assert status[TACH_FRESH] == 0.0, 'speeds older than tach_timeout read fresh'
        if beyond is not None:
            COUNTS['decided'] += 1
            said = status[UTILIZATION] > 1.0 + 1e-9
            assert said == beyond, (
                f'{torque} [N m] ({self.config.law}) is {"beyond" if beyond else "within"} the '
                f'capacity, the status says utilization {status[UTILIZATION]}')
        self.beyond[0] += beyond is True
        self.beyond[1] += beyond is not False
        return out

    def _beyond(self, torque: List[float]) -> Optional[bool]:
        """Whether the command (with a young feed-forward) is beyond the law: None if unsure."""
        cfg = self.config
        c = np.asarray(torque, dtype=float)
        if self.ff is not None and (self.now - self.ff[1]) * 1e-9 <= cfg.feedforward_timeout:
            c = c + self.ff[0]
        if self.speeds_w is not None and max(self.now - self.speeds_t, 0) * 1e-9 <= (
                cfg.tach_timeout):          # speeds in use: a wheel at its limit may be held
            near = np.abs(cfg.inertia * self.speeds_w) >= cfg.h_max * (
                1.0 - cfg.momentum_limit_margin - 1e-3)
            if np.any(near & cfg.enabled):
                return None
        if cfg.control_axes is not None or np.any(cfg.min_torque) or (
                cfg.friction_feedforward and np.any(cfg.friction_coulomb)):
            return None                 # not the static capacity of all three body axes
        beyond = beyond_capacity(cfg, -c)
        if beyond is not None and cfg.law == 'linf' and COUNTS['decided'] % 4 == 0:
            check_gauge_with_lp(cfg, -c)
        return beyond

    @rule(n=st.integers(4, 80), hz=st.sampled_from([200, 1000]))
    def alternating_flood(self, n, hz):
        """
        Alternate bad, beyond-envelope and inside commands at ``hz``.

        Every input changes the level; ``/diagnostics`` must still keep to their rate.
        """
        top = float(self.config.tau_max.max())
        good = {1: [100.0 * top * len(self.config.tau_max), -0.2 * top, 0.3 * top],
                3: [1e-6 * top, -2e-6 * top, 3e-6 * top]}     # beyond any sum of limits, tiny
        self.call()
        start, diagnostics = self.now, 0
        for k in range(n):
            self.now += NS // hz
            if k % 2 == 0:
                out = self.call(self.rt.handle_torque, vector3([math.nan, 0.0, 0.0]))
                assert self._rejections(out) == ['nonfinite'], out
            else:
                out = self._command(good[k % 4], 0)
            diagnostics += sum(isinstance(o, DiagnosticOutput) for o in out)
        period = self.rt.snapshot.diagnostics_period_ns
        assert diagnostics <= (self.now - start) / period + 2, (
            f'{diagnostics} diagnostics in {(self.now - start) * 1e-9:g} s of alternating '
            f'inputs at a period of {period * 1e-9:g} s')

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
        self.ff = (np.asarray(ff, dtype=float), self.now)

    # ------------------------------------------------------------------ wheel inputs
    @rule(data=st.data(), kind=st.sampled_from(
        ['good', 'shuffled', 'stamped', 'nan', 'missing', 'duplicate', 'short', 'old',
         'array', 'array_short', 'absurd']))
    def speeds(self, data, kind):
        """Send wheel speeds [rad/s], good and bad, as JointState or on the array topic."""
        cfg = self.config
        names = list(cfg.wheel_names)
        n = len(names)
        w = data.draw(st.lists(st.floats(-300.0, 300.0), min_size=n, max_size=n))
        if kind == 'absurd':
            w[data.draw(st.integers(0, n - 1))] = data.draw(st.sampled_from([1e102, -1e20]))
        # a wheel beyond speed_plausibility x its top speed is not a wheel's reading
        implausible = self._implausible(w)
        expect, t = None, 0
        if kind == 'array':
            out = self.call(self.rt.handle_speed_array, Float64MultiArray(data=w))
            expect = 'implausible' if implausible else None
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
            elif kind == 'duplicate':      # never "last value wins"
                names, vel = names + [names[0]], vel + [vel[0] + 1.0]
                expect = 'any'
            elif kind == 'short':
                vel = vel[:-1]
                expect = 'wrong_length'
            if kind in ('stamped', 'old'):
                t = self.now if kind == 'stamped' else self.now - 100 * NS
            if expect is None and implausible:      # checked before the stamp
                self._observe()
                expect = 'implausible'
            elif expect is None:
                expect = self._stamp_ok(WHEEL_SPEEDS, t)
            out = self.call(self.rt.handle_joint_state, joint_state(names, vel, t))
        rejections = self._rejections(out)
        if expect == 'implausible':
            assert rejections == [expect], (kind, out)
            assert self.rt.snapshot.speeds is None     # the reading before it goes too
            self.speeds_t = self.speeds_w = None
        elif expect is None:
            assert rejections == [], out
            np.testing.assert_array_equal(self.rt.snapshot.speeds, w)
            self.speeds_t = t or self.now
            self.speeds_w = np.asarray(w, dtype=float)
        elif expect == 'any':
            assert len(rejections) == 1, f'a duplicate wheel name was accepted: {out}'
        else:
            assert rejections == [expect], (kind, out)

    @rule(data=st.data(), kind=st.sampled_from(['good', 'nan', 'missing', 'too_fast']))
    def speed_targets(self, data, kind):
        """Send ``wheel_speed_targets`` [rad/s], good and bad; good ones reach the snapshot."""
        cfg = self.config
        names = list(cfg.wheel_names)
        n = len(names)
        top = 0.9 * cfg.h_max / cfg.inertia
        if np.any(cfg.max_speed):
            top = np.minimum(top, np.where(cfg.max_speed > 0, cfg.max_speed, top))
        frac = np.asarray(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n)))
        vel = (frac * top).tolist()
        expect = None
        if kind == 'nan':
            vel[0] = math.nan
            expect = 'nonfinite'
        elif kind == 'missing':
            names, vel = names[1:], vel[1:]
            expect = 'joint_names'
        elif kind == 'too_fast':
            vel[-1] = 2.0 * float(cfg.h_max[-1] / cfg.inertia[-1])
            expect = 'invalid_input'
        out = self.call(self.rt.handle_speed_targets, joint_state(names, vel, 0))
        if expect is None:
            assert self._rejections(out) == [], out
            np.testing.assert_array_equal(self.rt.snapshot.speed_targets, vel)
        else:
            assert self._rejections(out) == [expect], (kind, out)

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
            if expected.wheel_names != self.config.wheel_names:
                self.speeds_t = self.speeds_w = None    # other wheels: their speeds are gone
            self.config = self.rt.config
            period = self.rt.snapshot.diagnostics_period_ns
            self.diag_periods.add(period)
            if self.window is not None and self.window['period'] != period:
                self.window = None          # a new rate: windows start again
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
            self._seen(self.rt.apply(candidate, now_ns=self.now))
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
            if isinstance(o, CommandOutput):
                u = o.torques
                assert _finite(u), u.tolist()
                assert u.shape == (cfg.n,) == (len(o.wheel_names),), (u.shape, cfg.n)
                assert np.all(u[~cfg.enabled] == 0.0), (u.tolist(), cfg.enabled.tolist())
                over = np.abs(u) / cfg.tau_max
                assert np.all(over <= 1.0 + REL), f'|u| / limit = {over.tolist()}'
                if o.speeds is not None:
                    assert _finite(o.speeds) and o.speeds.shape == (cfg.n,)
                    assert np.all(o.speeds[~cfg.enabled] == 0.0)
                    assert np.all(np.abs(o.speeds) * cfg.inertia <= cfg.h_max * (1.0 + REL))
            elif isinstance(o, StatusOutput):
                assert len(o.values) == len(STATUS_FIELDS) and _finite(np.array(o.values))
                for fields in (o.wheel_status_fields(), o.fields_joint_state()):
                    assert all(_finite(np.array(v)) for v in fields[1:])
                assert len(o.wheel_status_fields()[1]) == o.config.n
            elif isinstance(o, DiagnosticOutput):
                assert o.key_values['config_id'] == cfg.config_id
        self.out = []

    @precondition(lambda self: self.rt is not None)
    @invariant()
    def configuration_and_counters_match_the_model(self):
        """Check the configuration is the last accepted one and the counters what was sent."""
        assert self.rt.config is self.config
        assert self.rt.pending == (self.unsettled is not None)
        self._read_unread(force=True)       # the counters below read the latest step too
        faults = self.rt.faults
        jumps = faults.pop('clock_jumps', None)
        if jumps is None:
            jumps = self.rt.clock_jumps
        assert jumps == self.clock_jumps
        assert self.rt.pending == (self.unsettled is not None)
        pending = self.unsettled is not None
        torque_pending = pending and self.unsettled[1].speeds is None   # not a momentum tick
        beyond = self.rt.scaled_commands
        assert self.beyond[0] - torque_pending <= beyond <= self.beyond[1], (
            f'scaled_commands {beyond}: {self.beyond[0]} commands were beyond the law, '
            f'{self.beyond[1] - self.beyond[0]} undecided')
        assert faults == {k: self.faults.get(k, 0) for k in faults}, (faults, self.faults)
        torque_steps, momentum_steps = self.rt.steps
        assert torque_steps == self.torque_steps - torque_pending     # counted when settled
        assert torque_steps + momentum_steps == self.answers - pending


@pytest.mark.fuzzable
def test_runtime_state_machine():
    sequences = 1000 if FUZZ else 100
    run_state_machine_as_test(RuntimeMachine, settings=settings(
        max_examples=sequences, stateful_step_count=100 if FUZZ else 50))
    print(f'\nruntime state machine: {COUNTS["sequences"]} sequences, '
          f'{COUNTS["steps"]} runtime calls; {COUNTS["commands"]} torque commands answered, '
          f'{COUNTS["decided"]} decided by the independent truth '
          f'({COUNTS["lp_checks"]} facet gauges checked by the LP); '
          f'{COUNTS["health_disabled"]} wheel(s) disabled by the health monitor')
    assert COUNTS['sequences'] >= sequences
