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
Torque commands at a steady rate while the node's configuration changes, over real DDS.

The node starts on ``config/six_wheel.yaml``. The test publishes ``torque_command`` at
:data:`RATE_HZ`, every command stamped uniquely, and meanwhile makes :data:`CHANGES` over the
parameter services one after the other: the law (linf, l2, blend), ``blend_k``, one wheel off
and on and ``enabled: []``, ``max_torque``, and the wheel count (6 -> 5 -> 6, with
``enabled: []`` in one atomic request). It asserts, with bounded waits and no timing:

- every command is answered on ``wheel_commands`` exactly once (matched by header stamp);
- each answer is the configuration in force when its command was sent: a command sent from
  the reply of change j-1 up to the reply of change j is answered with configuration j-1 or
  j (which one depends on whether the node took the command before the request), never an
  older one; the wheel count of the answer and its torques, computed here from
  ``rw_allocator.allocation`` for the command, say which;
- the node's loss counters (diagnostics keys and status fields whose name contains ``lost``,
  ``superseded`` or ``dropped`` and whose value is a count) read 0. A node that exposes no
  such counter has only the first two assertions.

The same assertions hold over a shorter series once the node's preparer process is killed:
the node then builds each change itself (and says so in its log).
"""

from dataclasses import dataclass, replace
import math
import os
from pathlib import Path
import signal
import time
from typing import Dict, List, Optional, Sequence, Tuple

from geometry_msgs.msg import Vector3Stamped
import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.time import Time
from ros_harness import (DISCOVERY_TIMEOUT, FIELD, file_params, NODE_NAME, param,
                         REPLY_TIMEOUT)
from rw_allocator.allocation.laws import allocator
from rw_allocator.geometry.wheel_array import WheelArray
from sensor_msgs.msg import JointState

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
PARAMS = file_params(ROOT / 'config' / 'six_wheel.yaml')

#: Command rate [Hz]: at the default history depth of 10, a pause of 50 ms overflows it.
RATE_HZ = 200.0

#: Commands sent at the steady rate before the first change, and after each reply.
SETTLE_COMMANDS = 20

#: Longest wait for a parameter reply [s] (bounded, not a timing assertion).
CHANGE_TIMEOUT = 30.0

#: Words that name a loss counter of the node.
LOSS_WORDS = ('lost', 'superseded', 'dropped')


@dataclass(frozen=True)
class Config:
    """What decides an answer here: wheel count, law, blend factor, enabled wheels, limit."""

    n: int = PARAMS['symmetric']['count']
    law: str = PARAMS['allocation_law']
    k: float = float(PARAMS['blend_k'])
    enabled: Tuple[bool, ...] = ()
    tau: Tuple[float, ...] = tuple(float(x) for x in PARAMS['max_torque'])

    def torques(self, torque_B: Sequence[float]) -> np.ndarray:
        """
        Return the wheel torques the law gives for a command (no wheel speeds) [N m].

        :param torque_B: commanded body torque [N m]
        :return: one torque per configured wheel, 0 for a disabled one; ``W u = -torque_B``
        """
        sym = PARAMS['symmetric']
        array = WheelArray.symmetric(self.n, sym['elevation_deg'], h_max=PARAMS[
            'max_momentum'][0], tau_max=self.tau if len(self.tau) > 1 else self.tau[0],
            axis=sym['axis'])
        keep = [i for i in range(self.n) if not self.enabled or self.enabled[i]]
        law = allocator(array.subset(keep), self.law, 'torque', self.k)
        u = np.zeros(self.n)
        u[keep] = law.single(-np.asarray(torque_B, dtype=float), saturate=True)[0]
        return u


@dataclass(frozen=True)
class Change:
    """One request to the node and the configuration it makes."""

    values: Tuple[Tuple[str, object], ...]   #: (parameter, value) in request order
    makes: Dict[str, object]                 #: the fields of :class:`Config` it sets
    atomic: bool = False                     #: set_parameters_atomically

    def __repr__(self) -> str:
        """Name the change by what it sets."""
        return ', '.join(f'{k}={v!r}' for k, v in self.values)


def _one(name: str, value, **makes) -> Change:
    return Change(((name, value),), makes)


#: The series of changes, in order (a limit change is per wheel: a uniform one leaves the
#: torques of a command inside the envelope as they are).
CHANGES = (
    _one('allocation_law', 'l2', law='l2'),
    _one('allocation_law', 'blend', law='blend'),
    _one('blend_k', 0.3, k=0.3),
    _one('blend_k', 0.7, k=0.7),
    _one('allocation_law', 'linf', law='linf'),
    _one('enabled', [True, True, True, True, True, False],
         enabled=(True, True, True, True, True, False)),
    _one('enabled', [True] * 6, enabled=(True,) * 6),
    _one('enabled', [], enabled=()),
    _one('max_torque', [0.1, 0.2, 0.1, 0.2, 0.1, 0.2], tau=(0.1, 0.2, 0.1, 0.2, 0.1, 0.2)),
    _one('max_torque', [0.2], tau=(0.2,)),
    Change((('symmetric.count', 5), ('enabled', [])), {'n': 5, 'enabled': ()}, atomic=True),
    _one('allocation_law', 'l2', law='l2'),
    _one('enabled', [True, False, True, True, True], enabled=(True, False, True, True, True)),
    Change((('symmetric.count', 6), ('enabled', [])), {'n': 6, 'enabled': ()}, atomic=True),
)


class SteadyCommands:
    """
    A rate loop of stamped torque commands, their answers, and parameter requests.

    A node of its own (own rclpy context on the rig's domain, one publisher, one
    subscription, the parameter client) does the run, so that the harness's subscriptions to
    every output are not served while it runs and the test process keeps the rate. Each
    command is stamped with its send time (strictly increasing) and carries the range of
    configurations it may be answered with; ``wheel_commands`` has a deep history, so that
    the test never drops an answer itself.
    """

    def __init__(self, domain_id: int, rate_hz: float, seed: int = 17):
        """
        Start the node, wait until it sees allocator_node, then one round trip (bounded).

        Matching is seen from each end on its own: this end may see the node's output before
        the node's writer sees this reader, and an answer sent meanwhile reaches no one. The
        round trip (zero probe commands, not among :attr:`sent`) shows that both directions
        are matched before the first counted command.

        :param domain_id: the rig's ROS domain
        :param rate_hz: command rate [Hz]
        :param seed: seed of the command torques
        """
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('reconfig_commands', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.period_ns = int(1e9 / rate_hz)
        self.rng = np.random.default_rng(seed)
        #: stamp -> (torque [N m], oldest and newest configuration allowed, sent in a change)
        self.sent: Dict[int, Tuple[np.ndarray, int, int, bool]] = {}
        self.answers: Dict[int, List[Tuple[List[str], np.ndarray]]] = {}
        #: stamp of a probe command -> answered
        self.probes: Dict[int, bool] = {}
        self._last = 0
        self._next = time.monotonic_ns()
        self.pub = self.node.create_publisher(Vector3Stamped, 'torque_command',
                                              QoSProfile(depth=50))
        self.sub = self.node.create_subscription(JointState, 'wheel_commands', self._on,
                                                 QoSProfile(depth=1000))
        self.params = AsyncParameterClient(self.node, NODE_NAME)
        self.run(lambda: (self.pub.get_subscription_count() and self.sub.get_publisher_count()
                          and self.params.services_are_ready()), 0, 0, DISCOVERY_TIMEOUT,
                 'discovery of allocator_node', send=False)
        self._round_trip()

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def _round_trip(self) -> None:
        """Probe every 0.5 s until one is answered; then a last probe, answered after all."""
        due = [0.0]

        def answered() -> bool:
            if any(self.probes.values()):
                return True
            if time.monotonic() >= due[0]:
                self._probe()
                due[0] = time.monotonic() + 0.5
            return False

        self.run(answered, 0, 0, DISCOVERY_TIMEOUT, 'an answer to a probe', send=False)
        last = self._probe()
        self.run(lambda: self.probes[last], 0, 0, REPLY_TIMEOUT, 'the answer to the last probe',
                 send=False)

    def _stamp(self) -> int:
        self._last = max(time.time_ns(), self._last + 1)
        return self._last

    def _probe(self) -> int:
        msg = Vector3Stamped()
        stamp = self._stamp()
        msg.header.stamp = Time(nanoseconds=stamp).to_msg()
        self.probes[stamp] = False
        self.pub.publish(msg)
        return stamp

    def _on(self, msg: JointState) -> None:
        stamp = Time.from_msg(msg.header.stamp).nanoseconds
        if stamp in self.probes:
            self.probes[stamp] = True
        elif stamp in self.sent:
            self.answers.setdefault(stamp, []).append(
                (list(msg.name), np.array(msg.effort, dtype=float)))

    def _publish(self, lo: int, hi: int, in_change: bool) -> None:
        msg = Vector3Stamped()
        torque = self.rng.uniform(-0.08, 0.08, 3)
        msg.vector.x, msg.vector.y, msg.vector.z = (float(x) for x in torque)
        stamp = self._stamp()
        msg.header.stamp = Time(nanoseconds=stamp).to_msg()
        self.sent[stamp] = (torque, lo, hi, in_change)
        self.pub.publish(msg)

    def run(self, done, lo: int, hi: int, timeout: float, what: str, send: bool = True,
            in_change: bool = False) -> None:
        """
        Send commands at the rate until ``done()``; each may be answered with lo .. hi.

        :param done: checked between sends
        :param lo: oldest configuration index allowed for the commands sent now
        :param hi: newest configuration index allowed
        :param timeout: longest run [s] (the loop fails after it)
        :param what: what is awaited (for the failure message)
        :param send: send commands (else only spin)
        :param in_change: the commands are sent while a change is made
        """
        deadline = time.monotonic() + timeout
        while not done():
            if time.monotonic() >= deadline:
                raise AssertionError(f'{what}: not within {timeout} s')
            now = time.monotonic_ns()
            if send and now >= self._next:
                self._publish(lo, hi, in_change)
                # steady rate; after a late turn, the next send is one period on, no burst
                self._next = max(self._next + self.period_ns, now)
            wait = max(self._next - time.monotonic_ns(), 0) * 1e-9 if send else 0.01
            self.executor.spin_once(timeout_sec=wait)

    def count(self, n: int, lo: int, hi: int) -> None:
        """Send ``n`` more commands at the rate, each allowed lo .. hi."""
        target = len(self.sent) + n
        self.run(lambda: len(self.sent) >= target, lo, hi,
                 10.0 + 2.0 * n * self.period_ns * 1e-9, f'{n} commands')

    def drain(self) -> None:
        """Take in the answers in flight, until all are in or none came for a while (bounded)."""
        deadline = time.monotonic() + REPLY_TIMEOUT
        while time.monotonic() < deadline:
            before = sum(map(len, self.answers.values()))
            self.executor.spin_once(timeout_sec=0.1)
            if sum(map(len, self.answers.values())) == before and len(self.answers) == len(
                    self.sent):
                break

    def change(self, change: 'Change', j: int) -> None:
        """
        Make change ``j`` (1-based) while the commands go on, and check that it was taken.

        :param change: the request
        :param j: its number: the commands sent until its reply may see j - 1 or j
        """
        params = [param(name, value) for name, value in change.values]
        future = (self.params.set_parameters_atomically(params) if change.atomic
                  else self.params.set_parameters(params))
        self.run(future.done, j - 1, j, CHANGE_TIMEOUT, f'the reply to {change!r}',
                 in_change=True)
        refused = _results(future.result(), change.atomic)
        assert not refused, f'{change!r} refused: {refused}'


def _results(response, atomic: bool) -> List[str]:
    results = [response.result] if atomic else list(response.results)
    return [r.reason for r in results if not r.successful]


def _loss_counters(values: Dict[str, object]) -> Dict[str, float]:
    """Return the values under a key with a loss word that are counts (not ``lost_axes``)."""
    out = {}
    for key, value in values.items():
        if any(word in key for word in LOSS_WORDS):
            try:
                count = float(value)
            except (TypeError, ValueError):
                continue
            if math.isfinite(count) and count.is_integer():
                out[key] = count
    return out


def _used(configs: Sequence[Config], lo: int, hi: int, names: List[str],
          effort: np.ndarray, torque: np.ndarray) -> Optional[int]:
    """Return which of configurations lo .. hi gave this answer (None: none of them)."""
    for j in range(lo, hi + 1):
        cfg = configs[j]
        if len(names) == cfg.n and effort.size == cfg.n and np.allclose(
                effort, cfg.torques(torque), rtol=0.0, atol=1e-9):
            return j
    return None


@pytest.fixture
def commands(rig_domain):
    """Return the run's :class:`SteadyCommands` on the rig's domain, closed after the test."""
    cmds = SteadyCommands(rig_domain, RATE_HZ)
    yield cmds
    cmds.close()


@pytest.fixture
def rig_domain(launch):
    """Start the node on ``config/six_wheel.yaml``; return its domain."""
    return launch(PARAMS).client.domain_id


def _series(cmds: SteadyCommands, client, changes: Sequence[Change]) -> None:
    """Make ``changes`` while the commands go on; assert every answer and the counters."""
    configs = [Config()]
    for change in changes:
        configs.append(replace(configs[-1], **change.makes))

    # a command sent just before a request may be taken after it: its successor is allowed
    cmds.count(SETTLE_COMMANDS, 0, 1)
    for j, change in enumerate(changes, start=1):
        cmds.change(change, j)
        # after the reply the new one (or, just before the next request, its successor)
        cmds.count(SETTLE_COMMANDS, j, min(j + 1, len(changes)))
    cmds.drain()

    order = {s: k for k, s in enumerate(cmds.sent)}
    unanswered = [s for s in cmds.sent if s not in cmds.answers]
    assert not unanswered, (
        f'{len(unanswered)} of {len(cmds.sent)} commands unanswered at {RATE_HZ:g} Hz over '
        f'{len(changes)} changes ({sum(cmds.sent[s][3] for s in unanswered)} of them sent '
        f'while a change was made); (send order, configurations allowed): '
        f'{[(order[s], cmds.sent[s][1:3]) for s in unanswered[:12]]}')
    repeated = {s: len(a) for s, a in cmds.answers.items() if len(a) != 1}
    assert not repeated, f'commands answered more than once: {list(repeated.values())[:10]}'

    wrong = []
    for stamp, (torque, lo, hi, _) in cmds.sent.items():
        names, effort = cmds.answers[stamp][0]
        if _used(configs, lo, hi, names, effort, torque) is None:
            wrong.append((lo, hi, len(names), effort.round(6).tolist()))
    assert not wrong, (f'{len(wrong)} of {len(cmds.sent)} answers match no configuration in '
                       f'force: (allowed, wheels, torques) {wrong[:5]}')

    # the node's loss counters, where it reports them, read 0 (the harness's client takes
    # in what arrived meanwhile, then a fresh status and /diagnostics)
    client.flush()
    client.command([0.0, 0.0, 0.0])
    counters = _loss_counters(client.latest_diag().values)
    counters.update(_loss_counters({name: client.statuses[-1][k]
                                    for name, k in FIELD.items()}))
    assert all(v == 0 for v in counters.values()), f'losses counted by the node: {counters}'


def test_every_command_is_answered_once_with_a_configuration_in_force(ros_client, commands):
    _series(commands, ros_client, CHANGES)


def _preparer_of(pid: int) -> List[int]:
    """Return the node's preparer processes (its children running the prepare worker)."""
    children = []
    for task in Path(f'/proc/{pid}/task').iterdir():
        children += [int(c) for c in (task / 'children').read_text().split()]
    return [c for c in children if b'prepare_worker' in Path(f'/proc/{c}/cmdline').read_bytes()]


@pytest.mark.skipif(not Path('/proc/self/task').is_dir(), reason='needs /proc (Linux)')
def test_changes_go_on_when_the_preparer_process_is_gone(launch_fresh):
    rig = launch_fresh(PARAMS)
    preparer = _preparer_of(rig.proc.proc.pid)
    assert len(preparer) == 1, f'preparer processes of the node: {preparer}'
    os.kill(preparer[0], signal.SIGKILL)
    cmds = SteadyCommands(rig.client.domain_id, RATE_HZ)
    try:
        # the law, one wheel off, the wheel count: the first built by the node itself
        _series(cmds, rig.client, (CHANGES[0], CHANGES[5], CHANGES[10]))
    finally:
        cmds.close()
    assert 'this change is prepared in the node' in rig.proc.output()
    # the next change goes to a new preparer
    assert len(_preparer_of(rig.proc.proc.pid)) == 1
