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
Harness of the node tests: the installed ``allocator_node`` as a subprocess, real DDS.

DDS never leaves loopback: every process this module starts, and the test process itself,
runs with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of its own
(:func:`allocate_domain_id`, never 0), taken from 60-200 or from the range the environment
variable ``RW_ALLOCATOR_TEST_DOMAINS`` gives (``FIRST-LAST``, e.g.
``RW_ALLOCATOR_TEST_DOMAINS=201-210``), so that a CI host that gives each job a range of
domains can confine the tests to it. Waiting is always a bounded poll that spins the test
node in between (:meth:`AllocatorClient.spin_until`), never a bare sleep.

Ordering: DDS keeps the order of one writer's samples, not across topics, and the node's
executor takes a ready ``torque_command`` before a ready ``wheel_speeds``. So after an input
on another topic the tests *synchronize* before the command that must see it: wheel speeds
by their fingerprint in ``allocation_status`` (:meth:`AllocatorClient.send_speeds`), a
``wheel_enabled`` message by reading the parameter back, a rejected input by its counter in
``/diagnostics``.
"""

from __future__ import annotations

from dataclasses import dataclass
import fcntl
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple
import zlib

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Vector3Stamped
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
import numpy as np
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSDurabilityPolicy, QoSProfile
from rclpy.signals import SignalHandlerOptions
from rclpy.time import Time
from rosgraph_msgs.msg import Clock
from rw_allocator.config.table import PARAMETERS_BY_NAME
from rw_allocator.control.step import StepInputs, StepState
from rw_allocator.ros.allocator_node import typed_parameter
from rw_allocator.runtime.allocator_runtime import build_step
from rw_allocator.runtime.status import counter_key, DIAGNOSTIC_SUFFIX, STATUS_NAMES
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String, UInt8MultiArray
import yaml

#: The environment variable that confines the tests' domain ids: ``FIRST-LAST`` (inclusive,
#: e.g. ``RW_ALLOCATOR_TEST_DOMAINS=60-200``), for a CI host that gives each job a range.
DOMAINS_ENV = 'RW_ALLOCATOR_TEST_DOMAINS'

#: Domain ids the tests use without it: away from 0 (the default) and from the Makefile's 42.
DEFAULT_DOMAINS = (60, 200)


def domain_range(text: Optional[str] = None) -> Tuple[int, int]:
    """
    Return the domain ids the tests may use, from :data:`DOMAINS_ENV` or the default.

    :param text: ``'FIRST-LAST'`` (default: the environment variable, else
        :data:`DEFAULT_DOMAINS`)
    :return: (first, last), inclusive, 1 <= first <= last <= 232 (the ids Fast DDS maps to
        ports of their own)
    :raises ValueError: a value that is not such a range
    """
    text = os.environ.get(DOMAINS_ENV) if text is None else text
    if not text:
        return DEFAULT_DOMAINS
    try:
        first, last = (int(x) for x in text.split('-'))
    except ValueError:
        raise ValueError(f'{DOMAINS_ENV} must be FIRST-LAST, e.g. 60-200, got {text!r}') from None
    if not 1 <= first <= last <= 232:
        raise ValueError(f'{DOMAINS_ENV} must be within 1-232 with FIRST <= LAST, got {text!r}')
    return first, last


DOMAIN_MIN, DOMAIN_MAX = domain_range()
_USED_DOMAINS: Dict[int, int] = {}         # domain id -> fd of its lock file

#: Name of the node under test (parameter services live under it).
NODE_NAME = 'allocator_node'

#: Index of each field of ``allocation_status``.
FIELD = {name: k for k, name in enumerate(STATUS_NAMES)}

#: Longest wait for discovery of a freshly started node [s].
DISCOVERY_TIMEOUT = 20.0

#: Longest wait for the answer to one message [s].
REPLY_TIMEOUT = 5.0


def allocate_domain_id(key: str) -> int:
    """
    Give a test module (or an extra node) a ROS domain id of its own.

    The search starts at a hash of ``key`` plus this process's pid, folded into
    [:data:`DOMAIN_MIN`, :data:`DOMAIN_MAX`] (:data:`DOMAINS_ENV` sets them). An id is
    taken only if this process can hold its lock file
    (``<tmp>/rw_allocator_ros_domains/<id>.lock``, released when the process exits), so
    concurrent test runs on one machine never share a domain either.

    :param key: e.g. the test module's name
    :return: a domain id, never 0
    """
    span = DOMAIN_MAX - DOMAIN_MIN + 1
    start = (zlib.crc32(key.encode('utf-8')) + os.getpid()) % span
    lock_dir = Path(tempfile.gettempdir()) / 'rw_allocator_ros_domains'
    lock_dir.mkdir(exist_ok=True)
    for k in range(span):
        domain = DOMAIN_MIN + (start + k) % span
        if domain in _USED_DOMAINS:
            continue
        fd = os.open(lock_dir / f'{domain}.lock', os.O_RDWR | os.O_CREAT, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:                     # another process holds it
            os.close(fd)
            continue
        _USED_DOMAINS[domain] = fd          # held until this process exits
        return domain
    raise RuntimeError('every test domain id is in use')


def ros_env(domain_id: int) -> Dict[str, str]:
    """
    Environment of a process that touches DDS: loopback only, the given domain.

    :param domain_id: from :func:`allocate_domain_id`
    :return: a copy of ``os.environ`` with the ROS variables set
    """
    assert domain_id != 0, 'the default domain is never used by the tests'
    env = dict(os.environ)
    for var in ('ROS_STATIC_PEERS', 'ROS_LOCALHOST_ONLY', 'ROS_DISCOVERY_SERVER',
                'FASTDDS_DEFAULT_PROFILES_FILE', 'FASTRTPS_DEFAULT_PROFILES_FILE'):
        env.pop(var, None)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain_id),
               PYTHONUNBUFFERED='1', RCUTILS_COLORIZED_OUTPUT='0')
    return env


def node_executable(name: str = NODE_NAME) -> str:
    """
    Find an installed executable of the package, next to this interpreter first.

    :param name: ``allocator_node`` or ``allocator_lifecycle_node``
    :return: its path
    """
    exe = shutil.which(name, path=str(Path(sys.executable).parent))
    exe = exe or shutil.which(name)
    assert exe, f'{name} is not installed (pip install -e . in the venv)'
    return exe


def file_params(path: Path) -> Dict[str, Any]:
    """
    Return the ``ros__parameters`` of a parameter file keyed ``/**:`` or ``allocator_node:``.

    :param path: the file
    :return: its parameters (nested mappings as written)
    """
    data = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    key = '/**' if '/**' in data else NODE_NAME
    return data[key]['ros__parameters']


def param(name: str, value: Any) -> Parameter:
    """
    Build a parameter for a request, typed by its value (an empty list by the table's type).

    A value of the wrong type stays wrong (the node must refuse it), so only an empty list,
    which has no type of its own, takes the table's.

    :param name: the parameter name
    :param value: the value (lists or tuples for arrays)
    :return: the parameter
    """
    if isinstance(value, (list, tuple)) and not value and name in PARAMETERS_BY_NAME:
        return typed_parameter(PARAMETERS_BY_NAME[name], [])
    return Parameter(name, value=list(value) if isinstance(value, tuple) else value)


def write_params(path: Path, params: Dict[str, Any]) -> Path:
    """
    Write a ROS 2 parameter file for the node, keyed ``/**:`` (any namespace and name).

    :param path: the file to write
    :param params: {parameter name (nested mappings allowed): value}
    :return: ``path``
    """
    path.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}},
                                   default_flow_style=None), encoding='utf-8')
    return path


def core(cfg: Any, torque_B: Sequence[float], speeds: Optional[Sequence[float]] = None,
         fresh: bool = True) -> Tuple[np.ndarray, Any]:
    """
    Step the truth model once, in process: what the node must answer.

    :param cfg: the node's configuration (``AllocatorConfig``)
    :param torque_B: the torque command [N m]
    :param speeds: the wheel speeds it was sent [rad/s], None for none
    :param fresh: the speeds are fresh (tach age 0), else stale: older than tach_timeout,
        which the node does not give to the step at all
    :return: (wheel torques [N m], the step report)
    """
    used = speeds is not None and fresh
    inputs = StepInputs(torque_B=np.asarray(torque_B, dtype=float),
                        wheel_speeds=np.asarray(speeds, float) if used else None,
                        tach_age=0.0 if used else float('inf'))
    u, _, report = build_step(cfg).step(inputs, StepState())
    return u, report


class NodeProcess:
    """``allocator_node --ros-args --params-file FILE`` as a subprocess on one domain."""

    def __init__(self, params_file: Optional[Path], domain_id: int, log_path: Path,
                 ros_args: Sequence[str] = (), executable: str = NODE_NAME):
        """
        Start the node; its stdout and stderr go to ``log_path``.

        :param params_file: the parameter file (None: none)
        :param domain_id: its ROS domain
        :param log_path: where its output goes (a file, so a chatty node never blocks)
        :param ros_args: more arguments after ``--ros-args --params-file FILE``
        :param executable: ``allocator_node`` or ``allocator_lifecycle_node``
        """
        self.params_file = None if params_file is None else Path(params_file)
        self.domain_id = domain_id
        self.log_path = Path(log_path)
        self._log = open(self.log_path, 'wb')
        self.proc = subprocess.Popen(
            [node_executable(executable), '--ros-args', *params_args(self.params_file),
             *ros_args],
            env=ros_env(domain_id), stdin=subprocess.DEVNULL, stdout=self._log,
            stderr=subprocess.STDOUT)
        self.returncode: Optional[int] = None

    @property
    def alive(self) -> bool:
        """Tell whether the node is still running."""
        return self.proc.poll() is None

    def output(self) -> str:
        """Return everything the node printed so far."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(encoding='utf-8', errors='replace')

    def interrupt(self, timeout: float = 15.0) -> Tuple[int, str]:
        """
        Stop the node as Ctrl-C does (SIGINT) and wait for it to exit.

        :param timeout: longest wait [s]; after it the node is killed and the test fails
        :return: (exit status, its whole output)
        """
        if self.alive:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.returncode = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(timeout=5.0)
            self._log.close()
            raise AssertionError(f'allocator_node did not exit within {timeout} s of '
                                 f'SIGINT:\n{self.output()}') from None
        self._log.close()
        return self.returncode, self.output()

    def kill(self) -> None:
        """Kill the node if it still runs (cleanup after a failure)."""
        if self.alive:
            self.proc.kill()
            self.proc.wait(timeout=5.0)
        if not self._log.closed:
            self._log.close()


def assert_clean_exit(proc: NodeProcess) -> str:
    """
    SIGINT the node and check it exits with status 0 and no traceback.

    :param proc: a running node
    :return: its output
    """
    rc, out = proc.interrupt()
    assert rc == 0, f'allocator_node exited with {rc} on SIGINT:\n{out}'
    assert 'Traceback' not in out, out
    return out


def params_args(params_file: Optional[Path]) -> List[str]:
    """
    Return the ``--params-file FILE`` arguments, none for no file.

    :param params_file: the file, or None
    :return: the arguments
    """
    return [] if params_file is None else ['--params-file', str(params_file)]


def run_node_to_exit(params_file: Optional[Path], domain_id: int, timeout: float = 30.0,
                     ros_args: Sequence[str] = ()) -> subprocess.CompletedProcess:
    """
    Run the node with a parameter file it is expected to refuse, until it exits.

    :param params_file: the parameter file (None: none)
    :param domain_id: its ROS domain
    :param timeout: longest run [s]
    :param ros_args: more arguments after the file
    :return: the finished process (exit status, stdout, stderr as text)
    """
    return subprocess.run(
        [node_executable(), '--ros-args', *params_args(params_file), *ros_args],
        env=ros_env(domain_id), stdin=subprocess.DEVNULL, capture_output=True, text=True,
        timeout=timeout)


@dataclass
class Reply:
    """One answer of the node: a wheel torque command and the status of the same step."""

    u: np.ndarray                 #: wheel_torque_commands [N m]
    status: np.ndarray            #: allocation_status values

    def __getitem__(self, field: str) -> float:
        """Return one status field by name."""
        return float(self.status[FIELD[field]])


@dataclass
class Diag:
    """The allocator's status in one /diagnostics message."""

    level: int                    #: DiagnosticStatus level byte (0 OK, 1 WARN, 2 ERROR)
    message: str
    values: Dict[str, str]        #: key-values
    hardware_id: str
    t_ns: int = 0                 #: the message's header stamp [ns] (the node's clock)
    name: str = ''                #: the status name (``<node>: allocation``)

    def rejected(self, kind: str) -> int:
        """Return the ``rejected.<kind>`` counter."""
        return int(self.values[counter_key(kind)])

    def count(self, key: str) -> int:
        """Return a counter by its key (``scaled_commands``, ``clock_jumps``)."""
        return int(self.values[key])


def _finite(values) -> bool:
    return bool(np.all(np.isfinite(np.asarray(values, dtype=float))))


class AllocatorClient:
    """The test process's side: an rclpy context on the module's domain and the node's topics."""

    def __init__(self, domain_id: int, name: str = 'rw_allocator_test',
                 tach_deadline: Optional[float] = None, namespace: str = '/',
                 tach_qos: Optional[QoSProfile] = None):
        """
        Initialize rclpy in a context of its own, bound to ``domain_id``, and make the topics.

        :param domain_id: the node's domain
        :param name: name of the test node
        :param tach_deadline: QoS deadline the wheel-speed publishers offer [s] (needed by a
            node with ``qos.tach_deadline``), default none
        :param namespace: namespace of the test node (the node under test's topics)
        :param tach_qos: QoS of the wheel-speed publishers (default reliable, depth 50)
        """
        assert domain_id != 0
        # rcl reads the discovery range from the environment when the context starts
        os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
        os.environ['ROS_DOMAIN_ID'] = str(domain_id)
        os.environ.pop('ROS_STATIC_PEERS', None)
        self.domain_id = domain_id
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context, namespace=namespace)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        qos = QoSProfile(depth=50)
        node = self.node
        self.pub_torque = node.create_publisher(Vector3Stamped, 'torque_command', qos)
        self.pub_momentum = node.create_publisher(Vector3Stamped, 'momentum_command', qos)
        self.pub_feedforward = node.create_publisher(Vector3Stamped, 'torque_feedforward', qos)
        tach_qos = tach_qos or QoSProfile(depth=50)
        if tach_deadline is not None:
            tach_qos.deadline = Duration(seconds=tach_deadline)
        self.pub_joint = node.create_publisher(JointState, 'wheel_speeds', tach_qos)
        self.pub_speed_array = node.create_publisher(Float64MultiArray, 'wheel_speeds_array',
                                                     tach_qos)
        self.pub_enabled = node.create_publisher(UInt8MultiArray, 'wheel_enabled', qos)
        #: simulation time for a node with use_sim_time (made on first use)
        self.pub_clock = None
        self.torques: List[np.ndarray] = []
        self.speed_cmds: List[np.ndarray] = []
        self.statuses: List[np.ndarray] = []
        self.status_labels: List[str] = []
        self.diags: List[Diag] = []
        #: every non-finite number the node published (must stay empty)
        self.nonfinite: List[Tuple[str, list]] = []
        self.sub_torque = node.create_subscription(
            Float64MultiArray, 'wheel_torque_commands',
            lambda m: self._on_array('wheel_torque_commands', m, self.torques), qos)
        self.sub_speed = node.create_subscription(
            Float64MultiArray, 'wheel_speed_commands',
            lambda m: self._on_array('wheel_speed_commands', m, self.speed_cmds), qos)
        self.sub_status = node.create_subscription(
            Float64MultiArray, 'allocation_status', self._on_status, qos)
        self.sub_diag = node.create_subscription(
            DiagnosticArray, '/diagnostics', self._on_diag, qos)
        #: wheel_commands: (header stamp [ns], names, effort [N m], velocity [rad/s])
        self.wheel_commands: List[Tuple[int, List[str], np.ndarray, np.ndarray]] = []
        self.sub_commands = node.create_subscription(
            JointState, 'wheel_commands', self._on_wheel_commands, qos)
        #: the latest ``~/config`` text (transient local: the one in force), None before one
        self.config_text: Optional[str] = None
        #: True after an activation, False after a transition that leaves the node not
        #: active (no ``~/config`` then), None before any transition of this client
        self.node_active: Optional[bool] = None
        self.sub_config = node.create_subscription(
            String, f'{NODE_NAME}/config', self._on_config,
            QoSProfile(depth=1, durability=QoSDurabilityPolicy.TRANSIENT_LOCAL))
        self.params = AsyncParameterClient(node, NODE_NAME)
        self.change_state = node.create_client(ChangeState, f'{NODE_NAME}/change_state')
        self.get_state = node.create_client(GetState, f'{NODE_NAME}/get_state')

    # ------------------------------------------------------------------ plumbing
    def close(self) -> None:
        """Destroy the test node and shut its context down."""
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)

    def _on_array(self, topic: str, msg: Float64MultiArray, store: list) -> None:
        if not _finite(msg.data):
            self.nonfinite.append((topic, list(msg.data)))
        store.append(np.array(msg.data, dtype=float))

    def _on_wheel_commands(self, msg: JointState) -> None:
        self.wheel_commands.append((Time.from_msg(msg.header.stamp).nanoseconds, list(msg.name),
                                    np.array(msg.effort, dtype=float),
                                    np.array(msg.velocity, dtype=float)))

    def _on_config(self, msg: String) -> None:
        self.config_text = msg.data

    def _on_status(self, msg: Float64MultiArray) -> None:
        self._on_array('allocation_status', msg, self.statuses)
        self.status_labels.append(msg.layout.dim[0].label if msg.layout.dim else '')

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name.endswith(DIAGNOSTIC_SUFFIX):
                self.diags.append(Diag(level=int.from_bytes(st.level, 'little')
                                       if isinstance(st.level, bytes) else int(st.level),
                                       message=st.message,
                                       values={kv.key: kv.value for kv in st.values},
                                       hardware_id=st.hardware_id, name=st.name,
                                       t_ns=Time.from_msg(msg.header.stamp).nanoseconds))

    def spin_until(self, predicate: Callable[[], Any], timeout: float = REPLY_TIMEOUT,
                   poll: Optional[Callable[[], None]] = None, every: float = 0.2) -> Any:
        """
        Spin the test node until ``predicate()`` is truthy or ``timeout`` has passed.

        :param predicate: checked after every spin
        :param timeout: longest wait [s]
        :param poll: called first and then every ``every`` seconds (e.g. to resend a probe)
        :param every: period of ``poll`` [s]
        :return: the predicate's last value (falsy on timeout)
        """
        deadline = time.monotonic() + timeout
        next_poll = time.monotonic()
        value = predicate()
        while not value and time.monotonic() < deadline:
            if poll is not None and time.monotonic() >= next_poll:
                poll()
                next_poll = time.monotonic() + every
            self.executor.spin_once(timeout_sec=0.01)
            value = predicate()
        return value

    def wait_for_node(self, proc: NodeProcess, timeout: float = DISCOVERY_TIMEOUT) -> None:
        """
        Wait until the node and the test process see each other, then one round trip.

        Every input has a matched subscriber, every output a matched publisher, the
        parameter services answer, and a zero torque command gets its reply.

        :param proc: the node's process (a node that exits fails the wait at once)
        :param timeout: longest wait [s]
        """
        pubs = (self.pub_torque, self.pub_momentum, self.pub_feedforward, self.pub_joint,
                self.pub_speed_array, self.pub_enabled)
        subs = (self.sub_torque, self.sub_speed, self.sub_status, self.sub_diag)

        def discovered():
            if not proc.alive:
                raise AssertionError(f'allocator_node exited with {proc.proc.returncode} '
                                     f'during start-up:\n{proc.output()}')
            return (all(p.get_subscription_count() >= 1 for p in pubs)
                    and all(s.get_publisher_count() >= 1 for s in subs)
                    and self.params.services_are_ready())

        start = time.monotonic()
        assert self.spin_until(discovered, timeout), (
            f'allocator_node not discovered on domain {self.domain_id} within {timeout} s:\n'
            f'{proc.output()}')
        n0 = len(self.statuses)
        left = max(timeout - (time.monotonic() - start), 1.0)
        assert self.spin_until(lambda: len(self.statuses) > n0, left,
                               poll=lambda: self.publish_torque([0.0, 0.0, 0.0]), every=0.5), (
            f'allocator_node does not answer torque commands:\n{proc.output()}')
        # more probes may still be on their way (one every 0.5 s went out; a node restarted
        # after kill -9 can be answered late): a last, non-zero command on the same writer
        # is answered after all of them
        n1 = len(self.statuses)
        self.publish_torque([1e-6, 0.0, 0.0])
        assert self.spin_until(lambda: any(
            s[FIELD['torque_utilization']] > 0.0 for s in self.statuses[n1:]), left), (
            f'allocator_node does not answer torque commands:\n{proc.output()}')
        self.flush()

    def _counts(self) -> Tuple[int, ...]:
        return (len(self.torques), len(self.statuses), len(self.speed_cmds), len(self.diags))

    def flush(self, quiet: float = 0.05) -> None:
        """Take in whatever is in flight, until nothing has arrived for ``quiet`` seconds."""
        deadline = time.monotonic() + REPLY_TIMEOUT
        while time.monotonic() < deadline:
            counts = self._counts()
            self.executor.spin_once(timeout_sec=quiet)
            if counts == self._counts():
                break

    # ------------------------------------------------------------------ inputs
    @staticmethod
    def _vector(v: Sequence[float], stamp=None) -> Vector3Stamped:
        msg = Vector3Stamped()
        msg.vector.x, msg.vector.y, msg.vector.z = (float(x) for x in v)
        if stamp is not None:
            msg.header.stamp = stamp
        return msg

    def stamp(self, offset: float = 0.0):
        """
        Return a header stamp ``offset`` seconds from now (system time, as the node's clock).

        :param offset: [s]
        :return: builtin_interfaces/Time
        """
        now = self.node.get_clock().now().nanoseconds + int(offset * 1e9)
        return Time(nanoseconds=now).to_msg()

    def publish_torque(self, torque_B: Sequence[float], stamp=None) -> None:
        """Publish a torque_command [N m] (zero stamp: "now")."""
        self.pub_torque.publish(self._vector(torque_B, stamp))

    def publish_momentum(self, momentum_B: Sequence[float], stamp=None) -> None:
        """Publish a momentum_command [N m s]."""
        self.pub_momentum.publish(self._vector(momentum_B, stamp))

    def publish_feedforward(self, torque_B: Sequence[float], stamp=None) -> None:
        """Publish a torque_feedforward [N m]."""
        self.pub_feedforward.publish(self._vector(torque_B, stamp))

    def publish_joint_state(self, names: Sequence[str], velocity: Sequence[float], stamp=None,
                            position: Sequence[float] = (), effort: Sequence[float] = ()
                            ) -> None:
        """Publish a wheel_speeds JointState [rad/s]."""
        msg = JointState(name=list(names), velocity=[float(x) for x in velocity],
                         position=[float(x) for x in position],
                         effort=[float(x) for x in effort])
        if stamp is not None:
            msg.header.stamp = stamp
        self.pub_joint.publish(msg)

    def publish_speed_array(self, speeds: Sequence[float]) -> None:
        """Publish wheel_speeds_array [rad/s] in configured order."""
        self.pub_speed_array.publish(Float64MultiArray(data=[float(x) for x in speeds]))

    def publish_enabled(self, flags: Sequence[int]) -> None:
        """Publish wheel_enabled, one byte per wheel."""
        self.pub_enabled.publish(UInt8MultiArray(data=[int(f) for f in flags]))

    def publish_clock(self, t_ns: int) -> None:
        """Publish ``/clock`` (simulation time of a node started with ``use_sim_time``) [ns]."""
        if self.pub_clock is None:
            self.pub_clock = self.node.create_publisher(Clock, '/clock', QoSProfile(depth=10))
        self.pub_clock.publish(Clock(clock=Time(nanoseconds=int(t_ns)).to_msg()))

    # ------------------------------------------------------------------ round trips
    def command(self, torque_B: Sequence[float], stamp=None,
                timeout: float = REPLY_TIMEOUT) -> Reply:
        """
        Publish a torque command and wait for its wheel command and status.

        :param torque_B: body torque [N m]
        :param stamp: header stamp (default zero: "now")
        :param timeout: longest wait [s]
        :return: the reply
        """
        n_u, n_s = len(self.torques), len(self.statuses)
        self.publish_torque(torque_B, stamp)
        ok = self.spin_until(lambda: len(self.torques) > n_u and len(self.statuses) > n_s,
                             timeout)
        assert ok, f'no reply to torque_command {list(torque_B)} within {timeout} s'
        return Reply(u=self.torques[n_u], status=self.statuses[n_s])

    def command_dropped(self, send: Callable[[], None], good_torque_B=(0.0, 0.0, 0.0)
                        ) -> Reply:
        """
        Check that an input gets no wheel command.

        Sends it, then a good command on the same topic; only the good command may be
        answered (one writer keeps its order).

        :param send: publishes the bad input on ``torque_command``
        :param good_torque_B: the torque of the good command [N m]
        :return: the good command's reply
        """
        n_u = len(self.torques)
        send()
        reply = self.command(good_torque_B)
        self.flush()
        assert len(self.torques) == n_u + 1, (
            f'the bad command was answered: {[t.tolist() for t in self.torques[n_u:]]}')
        return reply

    def send_speeds(self, speeds: Sequence[float], names: Optional[Sequence[str]] = None,
                    order: Optional[Sequence[int]] = None, enabled=None, stamp=None,
                    array: bool = False, extra: Sequence[Tuple[str, float]] = (),
                    position: Sequence[float] = (), effort: Sequence[float] = (),
                    timeout: float = REPLY_TIMEOUT) -> None:
        """
        Publish wheel speeds and wait until the node uses them.

        Zero torque probes go out until a status carries the speeds' fingerprint, the
        smallest difference between two enabled wheels' speeds (pick speeds that make it
        unique). Probes are answered by ordinary steps.

        :param speeds: [rad/s] in configured order
        :param names: configured wheel names (JointState); None with ``array``
        :param order: permutation of the wheels in the JointState message (default as is)
        :param enabled: enabled flags the node has (default all)
        :param stamp: JointState header stamp (default zero: "now")
        :param array: publish on wheel_speeds_array instead of wheel_speeds
        :param extra: other joints (name, velocity) to put first in the JointState
        :param position: JointState positions (the node does not use them)
        :param effort: JointState efforts (the node does not use them)
        :param timeout: longest wait [s]
        """
        w = np.asarray(speeds, dtype=float)
        en = np.ones(w.size, dtype=bool) if enabled is None else np.asarray(enabled, bool)
        expect = float(np.diff(np.sort(w[en])).min()) if en.sum() > 1 else -1.0
        if array:
            self.publish_speed_array(w)
        else:
            idx = list(range(w.size)) if order is None else list(order)
            self.publish_joint_state([n for n, _ in extra] + [names[k] for k in idx],
                                     [v for _, v in extra] + list(w[idx]), stamp,
                                     position, effort)
        n_s = len(self.statuses)

        def used():
            return any(abs(s[FIELD['min_speed_separation']] - expect) <= 1e-12
                       for s in self.statuses[n_s:])

        assert self.spin_until(used, timeout, poll=lambda: self.publish_torque([0, 0, 0]),
                               every=0.05), f'the node did not take the wheel speeds {w}'
        self.flush()

    # ------------------------------------------------------------------ diagnostics
    def wait_diag(self, predicate: Callable[[Diag], bool], timeout: float = REPLY_TIMEOUT,
                  since: Optional[int] = None) -> Diag:
        """
        Wait for a /diagnostics status that satisfies ``predicate``.

        :param predicate: test of one status
        :param timeout: longest wait [s]
        :param since: first index of :attr:`diags` to look at (default: arriving from now)
        :return: the first matching status
        """
        start = len(self.diags) if since is None else since

        def match():
            return next((d for d in self.diags[start:] if predicate(d)), None)

        found = self.spin_until(match, timeout)
        assert found is not None, (
            f'no matching /diagnostics within {timeout} s; last: '
            f'{self.diags[-1] if self.diags else None}')
        return found

    def latest_diag(self, timeout: float = REPLY_TIMEOUT) -> Diag:
        """Return the next /diagnostics status to arrive (the node sends them at 5 Hz)."""
        return self.wait_diag(lambda d: True, timeout)

    # ------------------------------------------------------------------ parameters
    def _result(self, future, timeout: float):
        assert self.spin_until(future.done, timeout), 'parameter service did not answer'
        return future.result()

    def set_parameters(self, params: Sequence[Parameter], timeout: float = 10.0
                       ) -> List[SetParametersResult]:
        """
        Call ``allocator_node/set_parameters`` (each parameter on its own).

        :param params: the parameters
        :param timeout: longest wait [s]
        :return: one result per parameter
        """
        return list(self._result(self.params.set_parameters(list(params)), timeout).results)

    def set_parameters_atomically(self, params: Sequence[Parameter], timeout: float = 10.0
                                  ) -> SetParametersResult:
        """
        Call ``allocator_node/set_parameters_atomically`` (all or nothing).

        :param params: the parameters
        :param timeout: longest wait [s]
        :return: the one result
        """
        return self._result(self.params.set_parameters_atomically(list(params)), timeout).result

    def get_parameters(self, names: Sequence[str], timeout: float = 10.0) -> Dict[str, Any]:
        """
        Read parameters of the node.

        :param names: parameter names
        :param timeout: longest wait [s]
        :return: {name: Python value} (arrays as lists)
        """
        resp = self._result(self.params.get_parameters(list(names)), timeout)
        out = {}
        for name, value in zip(names, resp.values):
            v = parameter_value_to_python(value)
            out[name] = list(v) if not isinstance(v, (str, bytes)) and hasattr(
                v, '__len__') else v
        return out

    def get_parameter_types(self, names: Sequence[str], timeout: float = 10.0) -> List[int]:
        """Return the ParameterType of each named parameter."""
        return list(self._result(self.params.get_parameter_types(list(names)), timeout).types)

    def wait_parameter(self, name: str, value: Any, timeout: float = REPLY_TIMEOUT) -> None:
        """Poll a parameter until it has ``value`` (after a topic that sets it)."""
        def has():
            return self.get_parameters([name])[name] == value
        assert self.spin_until(has, timeout), f'{name} did not become {value}'

    # ------------------------------------------------------------------ lifecycle
    def call(self, client, request, timeout: float = 10.0):
        """
        Call a service of the node and wait for the response.

        :param client: an rclpy client of :attr:`node`
        :param request: the request
        :param timeout: longest wait [s] (service discovery included)
        :return: the response
        """
        assert self.spin_until(client.service_is_ready, timeout), (
            f'{client.srv_name} is not available')
        return self._result(client.call_async(request), timeout)

    def transition(self, label: str, timeout: float = 10.0) -> bool:
        """
        Ask the node for a lifecycle transition over ``<node>/change_state``.

        :param label: ``configure``, ``activate``, ``deactivate``, ``cleanup``, ``shutdown``
        :param timeout: longest wait [s]
        :return: the response's ``success``
        """
        ids = {'configure': Transition.TRANSITION_CONFIGURE,
               'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE,
               'cleanup': Transition.TRANSITION_CLEANUP}
        req = ChangeState.Request()
        if label in ids:
            req.transition.id = ids[label]
        else:
            req.transition.label = label
        ok = bool(self.call(self.change_state, req, timeout).success)
        if ok:
            self.node_active = label == 'activate'
        return ok

    def state(self, timeout: float = 10.0) -> str:
        """
        Return the node's lifecycle state label over ``<node>/get_state``.

        :param timeout: longest wait [s]
        :return: e.g. ``'unconfigured'``, ``'inactive'``, ``'active'``
        """
        return self.call(self.get_state, GetState.Request(), timeout).current_state.label
