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
Offline replay of a bag through the node's runtime core: no DDS, no rclpy.

:func:`replay` feeds every allocator input of a bag, in log-time order, to the node's own
runtime core (:class:`rw_allocator.runtime.allocator_runtime.AllocatorRuntime`) with the log
time as the receive time (the node's clock): header stamps checked against
``stamp_tolerance`` (zero stamp = receive time), tach age = command time - tach time (the
``wheel_speeds`` header stamp when non-zero, else its log time), feed-forward timeout,
``wheel_enabled`` as a parameter change, the momentum-mode control timer and the diagnostics
timer on log time (:meth:`AllocatorRuntime.advance`). Each command then goes through the same
:meth:`AllocationStep.step` the node calls, and the records the runtime returns are written as
the messages the node publishes, at the log time of what produced them. Reading and writing
bags is :mod:`rw_allocator.bag.storage` (atomic: a failed or interrupted replay leaves no bag
that looks complete; the output is read back and verified before it is renamed into place);
comparing with the recording is :mod:`rw_allocator.bag.compare`.

A damaged input is never replayed silently in part: every message read is counted per topic
and, at the end, compared with the bag's own account (:func:`rw_allocator.bag.integrity.audit`:
``metadata.yaml`` counts, the mcap CRCs and Statistics, the message checksums this package
stores). A storage error part way through ends the reading and is a finding too. Any finding
raises :class:`~rw_allocator.bag.base.DamagedBagError` (and no output is written) unless
``allow_partial``: then the replay of what could be read is kept, and
:attr:`ReplayResult.damage` lists the findings.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import heapq
import os
from pathlib import Path
import struct
from typing import Any, Callable, Dict, Iterable, Iterator, List, Optional, Tuple

import numpy as np
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import Reader
from rw_allocator.bag.base import (BagError, DamagedBagError, normalize_namespace,
                                   normalize_topic, STORAGES)
from rw_allocator.bag.compare import compare_outputs, CompareRow, stack_series
from rw_allocator.bag.integrity import audit, read_facts, Tally
from rw_allocator.bag.messages import (default_qos, deserialize, diagnostic_array,
                                       float64_array, known_type, MessageError)
from rw_allocator.bag.storage import BagWriter, iter_messages, open_bag, why
from rw_allocator.config.config import AllocatorConfig, config_from_parameters
from rw_allocator.runtime import topics
from rw_allocator.runtime.allocator_runtime import (AllocatorRuntime, ArrayOutput,
                                                    DiagnosticOutput, NODE_NAME, Output,
                                                    ParameterRequest, Rejection)
from rw_allocator.runtime.status import DIAGNOSTIC_NAME, status_fields
from rw_allocator.runtime.topics import (COMPARED_TOPICS, FLOAT64_ARRAY, INPUT_TOPICS,
                                         OUTPUT_TOPICS, PARAMETER_EVENT)


#: Role of the allocator's own ``/parameter_events`` among its inputs.
PARAMETER_EVENTS_ROLE = 'parameter_events'

#: The node creates its subscriptions in this order, and its executor serves ready ones in
#: creation order: inputs stamped at the same time are handled in this order.
NODE_ORDER = {topics.WHEEL_SPEEDS: 0, topics.WHEEL_SPEEDS_ARRAY: 1,
              topics.TORQUE_FEEDFORWARD: 2, topics.TORQUE_COMMAND: 3,
              topics.MOMENTUM_COMMAND: 4, topics.WHEEL_ENABLED: 5, PARAMETER_EVENTS_ROLE: 9}

#: Inputs whose header stamp orders them (a recorder's log time says when the recorder got
#: a message, which across topics need not be the order the sender meant).
STAMPED_ROLES = (topics.WHEEL_SPEEDS, topics.TORQUE_FEEDFORWARD, topics.TORQUE_COMMAND,
                 topics.MOMENTUM_COMMAND, PARAMETER_EVENTS_ROLE)

#: How far a message's log time may lag its stamp and still be reordered [ns] (a recorder
#: that falls behind a simulation running faster than real time logs late).
REORDER_WINDOW_NS = 10_000_000_000

#: The runtime's handler of each allocator input, by role.
_HANDLERS: Dict[str, Callable[[AllocatorRuntime, int, Any], List[Output]]] = {
    topics.TORQUE_COMMAND: AllocatorRuntime.handle_torque,
    topics.MOMENTUM_COMMAND: AllocatorRuntime.handle_momentum,
    topics.TORQUE_FEEDFORWARD: AllocatorRuntime.handle_feedforward,
    topics.WHEEL_SPEEDS: AllocatorRuntime.handle_joint_state,
    topics.WHEEL_SPEEDS_ARRAY: AllocatorRuntime.handle_speed_array,
    topics.WHEEL_ENABLED: AllocatorRuntime.handle_wheel_enabled,
    PARAMETER_EVENTS_ROLE: AllocatorRuntime.handle_parameter_event,
}


def _cdr_stamp(raw: bytes) -> int:
    """Header stamp [ns] of a message whose first field is std_msgs/Header (0 if unreadable)."""
    try:
        sec, nsec = struct.unpack_from('<iI' if raw[1] else '>iI', raw, 4)
    except (struct.error, IndexError):
        return 0
    return sec * 1_000_000_000 + nsec


def _node_order(messages: Iterator[Tuple[Any, int, bytes]], roles: Dict[int, str],
                tolerance_ns: int = 0) -> Iterator[Tuple[Any, int, bytes, int]]:
    """
    Hand the allocator its inputs in the order their senders meant.

    A stamped input (see :data:`STAMPED_ROLES`) counts at its header stamp, anything else at
    its log time; ties go in the node's subscription order (tach before command). So each
    command meets the wheel speeds stamped at or before it even where the recorder logged the
    speeds later (two topics, no order between them), and is handled at its stamp, as a
    node that keeps up would. A stamp later than the log time plus ``tolerance_ns`` does not
    count (the message is handled at its log time, where the node's future-stamp check sees
    it). Yields (connection, log time, raw, handling time) through a reorder window of
    :data:`REORDER_WINDOW_NS`.
    """
    heap: List[Tuple[int, int, int, Tuple[Any, int, bytes]]] = []
    seq = 0
    for item in messages:
        conn, t, raw = item
        role = roles.get(conn.id)
        eff = t
        if role in STAMPED_ROLES:
            stamp = _cdr_stamp(raw)
            if 0 < stamp <= t + tolerance_ns and stamp > t - REORDER_WINDOW_NS:
                eff = stamp
        heapq.heappush(heap, (eff, NODE_ORDER.get(role, -2), seq, item))
        seq += 1
        while heap and heap[0][0] + REORDER_WINDOW_NS <= t:
            eff, _, _, (conn, t_log, raw) = heapq.heappop(heap)
            yield conn, t_log, raw, eff
    while heap:
        eff, _, _, (conn, t_log, raw) = heapq.heappop(heap)
        yield conn, t_log, raw, eff


# ---------------------------------------------------------------------- replay
@dataclass
class ReplayResult:
    """What :func:`replay` did."""

    input_path: Path
    output_path: Optional[Path]
    config_id: str
    law: str
    storage: str
    namespace: str
    start_ns: int                                  #: log time of the input's first message
    torque_steps: int = 0                          #: torque commands allocated
    momentum_steps: int = 0                        #: momentum-mode control ticks
    counts: Dict[str, int] = field(default_factory=dict)   #: messages written per topic
    warnings: List[str] = field(default_factory=list)
    rejected: Dict[str, int] = field(default_factory=dict)  #: rejected inputs by kind
    undecodable: Dict[str, int] = field(default_factory=dict)   #: skipped messages per topic
    compare: List[CompareRow] = field(default_factory=list)
    read: Dict[str, int] = field(default_factory=dict)      #: input messages read per topic
    #: input messages per topic by its metadata.yaml (None: the input has none)
    expected: Optional[Dict[str, int]] = None
    #: what is wrong with the input (``allow_partial`` only; else it raised): one line each
    damage: List[str] = field(default_factory=list)
    verified: str = ''                             #: what the output's read-back checked
    #: the replayed outputs: {relative topic: (log times [ns] (k,), values (k, m))}
    outputs: Dict[str, Tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

    @property
    def wheel_torques(self) -> np.ndarray:
        """Return the replayed wheel torque commands [N m], (k, n)."""
        return self.outputs[topics.WHEEL_TORQUE_COMMANDS][1]


@dataclass
class _Plan:
    """What each connection of the input bag is to the replay."""

    roles: Dict[int, str] = field(default_factory=dict)          #: allocator inputs by role
    recorded: Dict[int, str] = field(default_factory=dict)       #: recorded allocator outputs
    copied: List[Tuple[Any, str]] = field(default_factory=list)  #: (connection, output topic)
    topics_seen: List[str] = field(default_factory=list)


def load_replay_config(params_file: Optional[os.PathLike] = None, law: Optional[str] = None,
                       blend_k: Optional[float] = None) -> AllocatorConfig:
    """
    Build the configuration of a replay: a parameter file with optional overrides.

    :param params_file: ROS 2 parameter file of the node (default: the parameter defaults,
        as a node started without one)
    :param law: ``allocation_law`` override
    :param blend_k: ``blend_k`` override
    :return: the configuration
    :raises ValueError: as ``load_params_file`` / ``config_from_parameters``
    """
    from rw_allocator.config.params_file import load_params_file
    values: Dict[str, Any] = {} if params_file is None else load_params_file(params_file)
    if law is not None:
        values['allocation_law'] = law
    if blend_k is not None:
        values['blend_k'] = float(blend_k)
    try:
        return config_from_parameters(values)
    except ValueError as exc:
        where = f'{params_file}: ' if params_file is not None else ''
        raise ValueError(f'{where}{exc}') from None


def replay(input_path: os.PathLike, output_path: Optional[os.PathLike],
           config: AllocatorConfig, *, namespace: str = '', storage: Optional[str] = None,
           compare: bool = False, strict: bool = False, keep_recorded: bool = False,
           allow_partial: bool = False,
           warn: Optional[Callable[[str], None]] = None) -> ReplayResult:
    """
    Re-allocate every command of a bag offline and write the inputs and new outputs.

    Every message on an allocator input topic (``<namespace>/torque_command``, ...) and the
    allocator's own ``/parameter_events`` go through the node's runtime core (the same
    rules, the same :meth:`AllocationStep.step`), in the order of :func:`_node_order`: at
    their header stamps, tach before command. The output bag gets every input-bag topic except the
    allocator's outputs, copied unchanged, plus the replayed ``wheel_torque_commands``,
    ``wheel_speed_commands`` (momentum mode), ``allocation_status`` and ``/diagnostics``, at
    the log times of the inputs (or timer ticks) that produced them.

    :param input_path: the bag to replay
    :param output_path: the bag to create (None: replay and compare only, write nothing)
    :param config: the allocator configuration
    :param namespace: the node's namespace in the bag (``'/sat1'``: ``/sat1/torque_command``)
    :param storage: ``'mcap'`` or ``'sqlite3'`` (default: the input's)
    :param compare: compare the replayed outputs with those recorded in the input
    :param strict: treat warnings about the bag (undecodable messages, dropped topics) as
        errors
    :param keep_recorded: keep the input's recorded outputs, renamed ``/recorded<topic>``
    :param allow_partial: replay a damaged input as far as it reads (the findings are in
        :attr:`ReplayResult.damage` and warned about) instead of failing
    :param warn: called with each warning as it arises (they are also in the result)
    :return: what was done
    :raises DamagedBagError: the input is damaged (not ``allow_partial``): what was read
        differs from its metadata (per topic: read vs expected), a CRC mismatch, a storage
        error part way through; no output bag is left
    :raises BagError: unreadable bag, no command topic, an allocator topic of the wrong
        type, an existing output, the output does not read back as written, or
        (``strict``) any warning; no output bag is left
    """
    src = Path(input_path)
    dst = None if output_path is None else Path(output_path)
    _check_paths(src, dst)
    ns = normalize_namespace(namespace)
    warnings: List[str] = []

    def warning(text: str, bag_problem: bool = True) -> None:
        if strict and bag_problem:
            raise BagError(text + ' (--strict)')
        warnings.append(text)
        if warn is not None:
            warn(text)

    reader = open_bag(src)
    try:
        plan = _plan(reader.connections, ns, keep_recorded)
        _check_inputs(plan, src, ns, warning)
        storage = storage or _storage_of(reader, src)
        start = reader.start_time if reader.message_count else 0
        result = ReplayResult(src, dst, config.config_id, config.law, storage, ns or '/',
                              start, warnings=warnings)
        writer = BagWriter(dst, storage) if dst is not None else None
        try:
            tally = _replay_into(reader, writer, config, ns, plan, result, warning, compare)
            _check_input(src, result, tally, allow_partial, warning)
            if writer is not None:
                writer.set_custom_data('rw_allocator.replay_of', str(src))
                writer.set_custom_data('rw_allocator.config_id', config.config_id)
                writer.set_custom_data('rw_allocator.allocation_law', config.law)
                result.counts = dict(writer.counts)
                writer.commit()
                result.verified = writer.verified
        except BaseException:
            if writer is not None:
                writer.abort()
            raise
    finally:
        reader.close()
    return result


def _check_input(src: Path, result: ReplayResult, tally: Tally, allow_partial: bool,
                 warning: Callable[..., None]) -> None:
    """Compare what was read with what the input says it holds; fail or note the damage."""
    facts = read_facts(src)
    result.read = dict(tally.counts)
    result.expected = facts.counts
    problems = audit(facts, tally)
    if not problems:
        return
    if not allow_partial:
        raise DamagedBagError(src, problems, result.read,
                              'nothing written; --allow-partial replays what was read')
    result.damage = problems
    warning(f'{src} is damaged: {"; ".join(problems)}; replayed what was read '
            f'(--allow-partial): {partial_counts(result)}', bag_problem=False)


def partial_counts(result: ReplayResult) -> str:
    """
    Say how much of each input topic was read, ``'/torque_command 107 of 201, ...'``.

    :param result: from :func:`replay`
    :return: the text
    """
    expected = result.expected or {}
    return ', '.join(f'{t} {result.read.get(t, 0)}'
                     + (f' of {expected[t]}' if t in expected else '')
                     for t in sorted(set(result.read) | set(expected)))


def _check_paths(src: Path, dst: Optional[Path]) -> None:
    """Refuse to overwrite a bag or to write into the input."""
    if dst is not None and (dst.exists() or dst.is_symlink()):
        raise BagError(f'{dst} exists already, not overwriting it')
    if dst is not None and src.exists() and dst.resolve() == src.resolve():
        raise BagError('the output bag must differ from the input bag')


def _plan(conns: Iterable[Any], ns: str, keep_recorded: bool) -> _Plan:
    """Sort the connections of a bag into allocator inputs, recorded outputs and the rest."""
    conns = list(conns)
    plan = _Plan(topics_seen=sorted({normalize_topic(c.topic) for c in conns}))
    for c in conns:
        topic = normalize_topic(c.topic)
        rel = _relative(topic, ns)
        if topic == topics.PARAMETER_EVENTS and c.msgtype == PARAMETER_EVENT:
            plan.roles[c.id] = PARAMETER_EVENTS_ROLE        # the allocator's own changes
        if rel in INPUT_TOPICS:
            if c.msgtype != INPUT_TOPICS[rel]:
                raise BagError(f'{topic} has type {c.msgtype}, the allocator expects '
                               f'{INPUT_TOPICS[rel]}')
            plan.roles[c.id] = rel
        if rel in OUTPUT_TOPICS:
            plan.recorded[c.id] = rel
            if keep_recorded:
                plan.copied.append((c, '/recorded' + topic))
            continue
        plan.copied.append((c, topic))
    return plan


def _check_inputs(plan: _Plan, src: Path, ns: str, warning: Callable[..., None]) -> None:
    """Refuse a bag without commands; warn about one without wheel speeds."""
    present = set(plan.roles.values())
    if not present & {topics.TORQUE_COMMAND, topics.MOMENTUM_COMMAND}:
        seen = plan.topics_seen
        raise BagError(
            f'nothing to replay: {src} has no {ns}/{topics.TORQUE_COMMAND} or '
            f'{ns}/{topics.MOMENTUM_COMMAND} (topics: {", ".join(seen) or "none"})'
            + ('; give the node namespace with --namespace' if seen else ''))
    if not present & {topics.WHEEL_SPEEDS, topics.WHEEL_SPEEDS_ARRAY}:
        warning(f'no wheel speeds in {src} (neither {ns}/{topics.WHEEL_SPEEDS} nor '
                f'{ns}/{topics.WHEEL_SPEEDS_ARRAY}): every command is allocated without '
                f'null-space feedback, as the node does without tachometer data')


def _storage_of(reader: Reader, path: Path) -> str:
    ident = ''
    meta = path / 'metadata.yaml'
    if meta.exists():
        try:
            import yaml
            doc = yaml.safe_load(meta.read_text(encoding='utf-8'))
            ident = doc['rosbag2_bagfile_information']['storage_identifier']
        except Exception:                       # the reader has accepted the bag already
            ident = ''
    elif path.suffix == '.db3':
        ident = 'sqlite3'
    return ident if ident in STORAGES else 'mcap'


def _relative(topic: str, ns: str) -> str:
    if topic == topics.DIAGNOSTICS:
        return topics.DIAGNOSTICS
    prefix = ns + '/'
    return topic[len(prefix):] if topic.startswith(prefix) else ''


def _absolute(topic: str, ns: str) -> str:
    return topic if topic.startswith('/') else f'{ns}/{topic}'


def _add_topics(writer: BagWriter, plan: _Plan, config: AllocatorConfig, ns: str,
                warning: Callable[..., None]) -> Dict[int, Any]:
    """Declare the copied input topics and the allocator's outputs; return the kept ones."""
    kept: Dict[int, Any] = {}
    for c, name in plan.copied:
        msgdef = c.msgdef.data if c.msgdef.format != MessageDefinitionFormat.NONE else None
        if not msgdef and not known_type(c.msgtype):
            warning(f'{c.topic} ({c.msgtype}) left out of the output: its type is not in '
                    f'the Kilted type store and the bag has no definition of it')
            continue
        if not known_type(c.msgtype):
            warning(f'{c.topic} has type {c.msgtype}, unknown here: copied unchanged')
        try:
            conn = writer.add_topic(name, c.msgtype, msgdef=msgdef, digest=c.digest or None,
                                    qos=c.ext.offered_qos_profiles)
        except BagError as exc:
            warning(f'{c.topic} left out of the output: {exc}')
            continue
        except Exception as exc:            # rosbags WriterError (e.g. a bad definition)
            warning(f'{c.topic} left out of the output: {why(exc)}')
            continue
        kept[c.id] = conn
    qos = [default_qos(config.qos_depth, config.qos_reliability == 'reliable')]
    for topic, msgtype in OUTPUT_TOPICS.items():
        if topic != topics.WHEEL_SPEED_COMMANDS:
            writer.add_topic(_absolute(topic, ns), msgtype,
                             qos=[default_qos(10)] if topic == topics.DIAGNOSTICS else qos)
    return kept


class _Outputs:
    """Write what the runtime returns, as the node publishes it, and keep the series."""

    def __init__(self, runtime: AllocatorRuntime, writer: Optional[BagWriter], ns: str):
        self.runtime = runtime
        self.writer = writer
        self.ns = ns
        self.replayed: Dict[str, List[Tuple[int, np.ndarray]]] = {
            t: [] for t in COMPARED_TOPICS}
        self.rejections: List[Rejection] = []

    def emit(self, outputs: Iterable[Output]) -> None:
        """
        Handle the records of one runtime call.

        :param outputs: what the runtime returned
        """
        for o in outputs:
            if isinstance(o, ParameterRequest):         # the node's parameter server
                self.emit(self.runtime.change_parameters(o.t_ns, o.changes, o.fault))
                continue
            if isinstance(o, Rejection):
                self.rejections.append(o)
                continue
            if isinstance(o, ArrayOutput):
                self.replayed[o.topic].append((o.t_ns, np.array(o.values, dtype=float)))
                msg = float64_array(o.values, o.labels or None)
            elif isinstance(o, DiagnosticOutput):
                msg = diagnostic_array(o.level, DIAGNOSTIC_NAME, o.message, o.hardware_id,
                                       o.key_values, o.t_ns)
            if self.writer is not None:
                self.writer.write_msg(_absolute(o.topic, self.ns), OUTPUT_TOPICS[o.topic],
                                      o.t_ns, msg)


class _Recorded:
    """The allocator outputs recorded in the input bag (for ``--compare``)."""

    def __init__(self):
        self.series: Dict[str, List[Tuple[int, np.ndarray]]] = {t: [] for t in COMPARED_TOPICS}
        self.labels: Dict[str, List[str]] = {}

    def add(self, topic: str, t: int, msg: Any) -> None:
        """
        Keep one recorded Float64MultiArray output.

        :param topic: relative topic
        :param t: handling time [ns]
        :param msg: the decoded message
        """
        self.series[topic].append((t, np.asarray(msg.data, dtype=float)))
        if topic not in self.labels and msg.layout.dim and msg.layout.dim[0].label:
            self.labels[topic] = msg.layout.dim[0].label.split(',')


def _replay_into(reader: Reader, writer: Optional[BagWriter], config: AllocatorConfig,
                 ns: str, plan: _Plan, result: ReplayResult,
                 warning: Callable[..., None], compare: bool) -> Tally:
    """Run every input of the bag through the runtime; write and collect its outputs."""
    out_name = {c.id: name for c, name in plan.copied}
    kept = _add_topics(writer, plan, config, ns, warning) if writer is not None else {}
    runtime = AllocatorRuntime(config, result.start_ns, f'{ns}/{NODE_NAME}')
    out = _Outputs(runtime, writer, ns)
    recorded = _Recorded()
    undecodable: Dict[str, int] = {}
    first_bad: Dict[str, str] = {}
    last_t = result.start_ns
    tolerance = int(config.stamp_tolerance * 1e9)
    tally = Tally()                             # what was read, for _check_input
    for c, t_log, raw, t in _node_order(iter_messages(reader, tally=tally), plan.roles,
                                        tolerance):
        t = max(t, last_t)                      # reordered: the node's clock never goes back
        last_t = t
        out.emit(runtime.advance(t))
        if writer is not None and c.id in out_name and c.id in kept:
            writer.write(out_name[c.id], c.msgtype, t_log, raw)
        role = plan.roles.get(c.id)
        rec = plan.recorded.get(c.id)
        if role is None and not (compare and rec in COMPARED_TOPICS):
            continue
        msgtype = ((PARAMETER_EVENT if role == PARAMETER_EVENTS_ROLE else INPUT_TOPICS[role])
                   if role else OUTPUT_TOPICS[rec])
        try:
            msg = deserialize(raw, msgtype)
        except MessageError as exc:
            topic = normalize_topic(c.topic)
            undecodable[topic] = undecodable.get(topic, 0) + 1
            first_bad.setdefault(topic, f'first at {(t - result.start_ns) * 1e-9:.3f} s: {exc}')
            continue
        if role is not None:
            out.emit(_HANDLERS[role](runtime, t, msg))
        elif c.msgtype == FLOAT64_ARRAY:
            recorded.add(rec, t, msg)
    out.emit(runtime.advance(last_t))
    for topic, count in undecodable.items():
        warning(f'skipped {count} undecodable message(s) on {topic} (the node would never '
                f'have received them; copied unchanged into the output): {first_bad[topic]}')
    result.undecodable = undecodable
    _finish(result, runtime, out, recorded if compare else None, ns, warning)
    return tally


def _finish(result: ReplayResult, runtime: AllocatorRuntime, out: _Outputs,
            recorded: Optional[_Recorded], ns: str, warning: Callable[..., None]) -> None:
    """Fill the result: counters, rejections, the replayed series and the comparison."""
    result.torque_steps, result.momentum_steps = runtime.steps
    result.rejected = {k: v for k, v in runtime.faults.items() if v and k != 'out_of_envelope'}
    if result.rejected:
        text = ', '.join(f'{k} {v}' for k, v in result.rejected.items())
        first = out.rejections[0]
        warning(f'the allocator rejected inputs, as the node would: {text} (first at '
                f'{(first.t_ns - result.start_ns) * 1e-9:.3f} s: {first.text})',
                bag_problem=False)
    names = runtime.config.wheel_names
    result.outputs = {t: stack_series(rows) for t, rows in out.replayed.items()}
    for t in COMPARED_TOPICS:
        times, vals = result.outputs[t]
        if vals.size == 0:
            width = len(status_fields(names)) if t == topics.ALLOCATION_STATUS else len(names)
            result.outputs[t] = (times, np.zeros((0, width)))
    if recorded is not None:
        result.compare = compare_outputs(recorded.series, result.outputs, names, ns,
                                         result.start_ns, recorded.labels)


def format_summary(result: ReplayResult) -> str:
    """
    One-paragraph summary of a replay.

    :param result: from :func:`replay`
    :return: the text
    """
    steps = f'{result.torque_steps} torque command(s)'
    if result.momentum_steps:
        steps += f' and {result.momentum_steps} momentum-mode tick(s)'
    where = (f'into {result.output_path} ({result.storage})' if result.output_path is not None
             else '(no output bag)')
    lines = [f'replayed {result.input_path}: allocated {steps} with law {result.law}, wheel '
             f'config {result.config_id}, namespace {result.namespace}, {where}']
    if result.damage:
        lines.append(f'  PARTIAL input (--allow-partial), read {partial_counts(result)}')
    if result.counts:
        lines.append('  wrote ' + ', '.join(f'{t} {n}' for t, n in sorted(result.counts.items())))
    if result.verified:
        lines.append(f'  verified the output: {result.verified}')
    return '\n'.join(lines)
