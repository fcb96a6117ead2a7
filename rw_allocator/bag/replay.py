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

Its parts: :mod:`~rw_allocator.bag.replay_config` (where the configuration comes from: the
bag's ``~/config`` or a given one), :mod:`~rw_allocator.bag.replay_order` (the order the
inputs are handed over), this module (the replay loop), :mod:`~rw_allocator.bag.replay_outputs`
(the records written as the node's messages) and :mod:`~rw_allocator.bag.replay_summary`
(:class:`ReplayResult` and its summary).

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
import os
from pathlib import Path
from typing import Any, Callable, Dict, Iterable, List, Optional, Tuple

import numpy as np
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import Reader
from rw_allocator.bag.base import (BagError, DamagedBagError, normalize_namespace, normalize_topic,
                                   STORAGES)
from rw_allocator.bag.compare import compare_outputs, stack_series
from rw_allocator.bag.integrity import audit, read_facts, read_metadata, Tally
from rw_allocator.bag.messages import deserialize, known_type, MessageError
from rw_allocator.bag.replay_config import (BagConfig, choose_config, load_replay_config,
                                            read_bag_config, with_overrides)
from rw_allocator.bag.replay_order import (ANSWERS_ROLE, DIAGNOSTICS_ROLE, node_order,
                                           PARAMETER_EVENTS_ROLE, stamp_lag, STAMPED_ROLES,
                                           StampLag)
from rw_allocator.bag.replay_outputs import (COMPARED_TYPES, OutputWriter, Recorded,
                                             relative_topic)
from rw_allocator.bag.replay_summary import format_summary, partial_counts, ReplayResult
from rw_allocator.bag.storage import BagWriter, iter_messages, open_bag, why
from rw_allocator.config.config import AllocatorConfig
from rw_allocator.runtime import topics
from rw_allocator.runtime.allocator_runtime import AllocatorRuntime, Output
from rw_allocator.runtime.inputs import jump_threshold_ns
from rw_allocator.runtime.status import diagnostic_name, STATUS_NAMES
from rw_allocator.runtime.topics import INPUT_TOPICS, OUTPUT_TOPICS, PARAMETER_EVENT

#: The replay's public names (its parts: replay_config, replay_order, replay_outputs,
#: replay_summary).
__all__ = ['BagConfig', 'format_summary', 'load_replay_config', 'partial_counts',
           'read_bag_config', 'replay', 'ReplayResult', 'StampLag', 'with_overrides']


#: A stamp lag above which the replay warns that the recorder fell behind [ns].
LAG_WARNING_NS = 1_000_000_000

#: The runtime's handler of each allocator input, by role.
_HANDLERS: Dict[str, Callable[[AllocatorRuntime, int, Any], List[Output]]] = {
    topics.TORQUE_COMMAND: AllocatorRuntime.handle_torque,
    topics.MOMENTUM_COMMAND: AllocatorRuntime.handle_momentum,
    topics.TORQUE_FEEDFORWARD: AllocatorRuntime.handle_feedforward,
    topics.WHEEL_SPEEDS: AllocatorRuntime.handle_joint_state,
    topics.WHEEL_SPEEDS_ARRAY: AllocatorRuntime.handle_speed_array,
    topics.WHEEL_SPEED_TARGETS: AllocatorRuntime.handle_speed_targets,
    topics.WHEEL_ENABLED: AllocatorRuntime.handle_wheel_enabled,
    PARAMETER_EVENTS_ROLE: AllocatorRuntime.handle_parameter_event,
}


# ---------------------------------------------------------------------- replay
@dataclass
class _Plan:
    """What each connection of the input bag is to the replay."""

    roles: Dict[int, str] = field(default_factory=dict)          #: allocator inputs by role
    recorded: Dict[int, str] = field(default_factory=dict)       #: recorded allocator outputs
    copied: List[Tuple[Any, str]] = field(default_factory=list)  #: (connection, output topic)
    topics_seen: List[str] = field(default_factory=list)


def replay(input_path: os.PathLike, output_path: Optional[os.PathLike],
           config: Optional[AllocatorConfig] = None, *, namespace: str = '',
           storage: Optional[str] = None, compare: bool = False, strict: bool = False,
           keep_recorded: bool = False, allow_partial: bool = False,
           ignore_bag_config: bool = False,
           warn: Optional[Callable[[str], None]] = None) -> ReplayResult:
    """
    Re-allocate every command of a bag offline and write the inputs and new outputs.

    Every message on an allocator input topic (``<namespace>/torque_command``, ...) and the
    allocator's own ``/parameter_events`` go through the node's runtime core (the same
    rules, the same :meth:`AllocationStep.step`), in the order of
    :func:`~rw_allocator.bag.replay_order.node_order`: at their header stamps, tach before
    command, however far the recorder's log times trail the stamps (the lag is measured on
    the bag first, :attr:`ReplayResult.lag`, and warned about above :data:`LAG_WARNING_NS`).
    The configuration is the bag's (the first
    ``<namespace>/<node>/config`` the node published, :func:`read_bag_config`) unless one is
    given; a given one must have the bag's ``config_id`` unless ``ignore_bag_config``. The
    output bag gets every input-bag topic except the allocator's outputs, copied unchanged,
    plus every output the node publishes (``wheel_torque_commands``, ``wheel_commands``,
    ``wheel_speed_commands`` in momentum mode, ``allocation_status``, ``allocation_fields``,
    ``wheel_status``, the three body-torque vectors, ``/diagnostics``, ``<node>/config``,
    ``<node>/wheel_bounds`` and, with ``health.mode`` on, ``<node>/wheel_health``; not the
    envelope markers), at the log times of the inputs (or timer ticks) that produced
    them, stamped as the node stamps them.

    :param input_path: the bag to replay
    :param output_path: the bag to create (None: replay and compare only, write nothing)
    :param config: the allocator configuration (None: the bag's)
    :param namespace: the node's namespace in the bag (``'/sat1'``: ``/sat1/torque_command``)
    :param storage: ``'mcap'`` or ``'sqlite3'`` (default: the input's)
    :param compare: compare the replayed outputs with those recorded in the input
    :param strict: treat warnings about the bag (undecodable messages, dropped topics) as
        errors
    :param keep_recorded: keep the input's recorded outputs, renamed ``/recorded<topic>``
    :param allow_partial: replay a damaged input as far as it reads (the findings are in
        :attr:`ReplayResult.damage` and warned about) instead of failing
    :param ignore_bag_config: replay with ``config`` even when the bag's has another
        ``config_id``
    :param warn: called with each warning as it arises (they are also in the result)
    :return: what was done
    :raises DamagedBagError: the input is damaged (not ``allow_partial``): what was read
        differs from its metadata (per topic: read vs expected), a CRC mismatch, a storage
        error part way through; no output bag is left
    :raises BagError: unreadable bag, no command topic, an allocator topic of the wrong
        type, no configuration (none given, none in the bag), a given configuration whose
        ``config_id`` differs from the bag's (without ``ignore_bag_config``), an existing
        output, the output does not read back as written, or (``strict``) any warning; no
        output bag is left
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
        config, node_name, source = choose_config(src, ns, config, ignore_bag_config)
        storage = storage or _storage_of(reader, src)
        start = reader.start_time if reader.message_count else 0
        result = ReplayResult(src, dst, config.config_id, config.law, storage, ns or '/',
                              start, warnings=warnings, node_name=node_name,
                              config_source=source)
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


def _check_paths(src: Path, dst: Optional[Path]) -> None:
    """Refuse to overwrite a bag, or to write the output into the input (or the input in it)."""
    if dst is None:
        return
    if dst.exists() or dst.is_symlink():
        raise BagError(f'{dst} exists already, not overwriting it')
    if not src.exists():
        return
    inside, out = src.resolve(), dst.resolve()
    if out == inside:
        raise BagError('the output bag must differ from the input bag')
    if inside in out.parents:
        raise BagError(f'the output bag {dst} is inside the input bag {src}: write it '
                       f'elsewhere')


def _plan(conns: Iterable[Any], ns: str, keep_recorded: bool) -> _Plan:
    """Sort the connections of a bag into allocator inputs, recorded outputs and the rest."""
    conns = list(conns)
    plan = _Plan(topics_seen=sorted({normalize_topic(c.topic) for c in conns}))
    for c in conns:
        topic = normalize_topic(c.topic)
        rel = relative_topic(topic, ns)
        if topic == topics.PARAMETER_EVENTS and c.msgtype == PARAMETER_EVENT:
            plan.roles[c.id] = PARAMETER_EVENTS_ROLE        # the allocator's own changes
        if rel in INPUT_TOPICS:
            if c.msgtype != INPUT_TOPICS[rel]:
                raise BagError(f'{topic} has type {c.msgtype}, the allocator expects '
                               f'{INPUT_TOPICS[rel]}')
            plan.roles[c.id] = rel
        private = rel.split('/')
        if len(private) == 2 and private[0] and private[1] in topics.PRIVATE_OUTPUT_TOPICS:
            rel = private[1]                                # <node>/config, the markers
        if rel in OUTPUT_TOPICS or rel in topics.PRIVATE_OUTPUT_TOPICS:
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
            doc = read_metadata(path)
            ident = doc['rosbag2_bagfile_information']['storage_identifier']
        except Exception:                       # the reader has accepted the bag already
            ident = ''
    elif path.suffix == '.db3':
        ident = 'sqlite3'
    return ident if ident in STORAGES else 'mcap'


def _add_topics(writer: BagWriter, plan: _Plan, warning: Callable[..., None]) -> Dict[int, Any]:
    """Declare the copied input topics; return the kept ones (outputs come as written)."""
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
    return kept


def _replay_into(reader: Reader, writer: Optional[BagWriter], config: AllocatorConfig,
                 ns: str, plan: _Plan, result: ReplayResult,
                 warning: Callable[..., None], compare: bool) -> Tally:
    """Run every input of the bag through the runtime; write and collect its outputs."""
    out_name = {c.id: name for c, name in plan.copied}
    kept = _add_topics(writer, plan, warning) if writer is not None else {}
    tolerance = jump_threshold_ns(config)
    result.lag = _measure_lag(reader, plan, tolerance, diagnostic_name(result.node_name))
    tolerance += result.lag.lead_ns
    if result.lag.max_ns > LAG_WARNING_NS:
        warning(f'the log times of {result.input_path} trail the header stamps by up to '
                f'{result.lag.max_ns * 1e-9:.3f} s (median {result.lag.median_ns * 1e-9:.3f} s, '
                f'the recorder fell behind): inputs replayed in header-stamp order',
                bag_problem=False)
    # the node's clock starts at the first input it takes: the earliest stamp, if before
    last_t = min(result.start_ns, result.lag.first_stamp_ns or result.start_ns)
    runtime = AllocatorRuntime(config, last_t, result.node_name)
    out = OutputWriter(runtime, writer, ns)
    out.emit(runtime.announce(last_t))                  # ~/config at activation
    recorded = Recorded(config.wheel_names)
    undecodable: Dict[str, int] = {}
    first_bad: Dict[str, str] = {}
    tally = Tally()                             # what was read, for _check_input
    for c, t_log, raw, t in node_order(iter_messages(reader, tally=tally), plan.roles,
                                       tolerance, result.lag.max_ns):
        t = max(t, last_t)                      # reordered: the node's clock never goes back
        last_t = t
        out.emit(runtime.advance(t))
        if writer is not None and c.id in out_name and c.id in kept:
            writer.write(out_name[c.id], c.msgtype, t_log, raw)
        role = plan.roles.get(c.id)
        rec = plan.recorded.get(c.id)
        compared = compare and COMPARED_TYPES.get(rec) == c.msgtype
        if role is None and not compared:
            continue
        msgtype = ((PARAMETER_EVENT if role == PARAMETER_EVENTS_ROLE else INPUT_TOPICS[role])
                   if role else c.msgtype)
        try:
            msg = deserialize(raw, msgtype)
        except MessageError as exc:
            topic = normalize_topic(c.topic)
            undecodable[topic] = undecodable.get(topic, 0) + 1
            first_bad.setdefault(topic, f'first at {(t - result.start_ns) * 1e-9:.3f} s: {exc}')
            continue
        if role is not None:
            out.emit(_HANDLERS[role](runtime, t, msg))
        else:
            recorded.add(rec, msgtype, t, msg)
    out.emit(runtime.advance(last_t))
    for topic, count in undecodable.items():
        warning(f'skipped {count} undecodable message(s) on {topic} (the node would never '
                f'have received them; copied unchanged into the output): {first_bad[topic]}')
    result.undecodable = undecodable
    _finish(result, runtime, out, recorded if compare else None, ns, warning)
    return tally


def _measure_lag(reader: Reader, plan: _Plan, tolerance_ns: int, status_name: str) -> StampLag:
    """Measure the bag's stamp lag on its stamped inputs (what a damaged storage lets read)."""
    roles = {c.id: role for c, role in ((c, plan.roles.get(c.id)) for c in reader.connections)
             if role in STAMPED_ROLES}
    recorded = {topics.WHEEL_COMMANDS: ANSWERS_ROLE, topics.DIAGNOSTICS: DIAGNOSTICS_ROLE}
    roles.update({i: recorded[rel] for i, rel in plan.recorded.items() if rel in recorded})
    conns = [c for c in reader.connections if c.id in roles]
    if not conns:
        return StampLag()

    def readable() -> Iterable[Tuple[Any, int, bytes]]:
        try:
            for c, t, raw in reader.messages(connections=conns):
                if isinstance(t, int) and isinstance(raw, (bytes, bytearray, memoryview)):
                    yield c, t, bytes(raw)
        except Exception:                       # damage: the replay's own reading reports it
            return

    return stamp_lag(readable(), roles, tolerance_ns, status_name)


def _finish(result: ReplayResult, runtime: AllocatorRuntime, out: OutputWriter,
            recorded: Optional[Recorded], ns: str, warning: Callable[..., None]) -> None:
    """Fill the result: counters, rejections, the replayed series and the comparison."""
    result.torque_steps, result.momentum_steps = runtime.steps
    result.rejected = {k: v for k, v in runtime.faults.items() if v}
    if result.rejected:
        text = ', '.join(f'{k} {v}' for k, v in result.rejected.items())
        first = out.rejections[0]
        warning(f'the allocator rejected inputs, as the node would: {text} (first at '
                f'{(first.t_ns - result.start_ns) * 1e-9:.3f} s: {first.text})',
                bag_problem=False)
    result.outputs = {t: stack_series(series.rows()) for t, series in out.replayed.items()}
    result.labels = {t: series.labels for t, series in out.replayed.items() if series.labels}
    for t in (topics.WHEEL_TORQUE_COMMANDS, topics.ALLOCATION_STATUS):
        times, vals = result.outputs[t]
        if vals.size == 0:
            width = len(STATUS_NAMES) if t == topics.ALLOCATION_STATUS else runtime.config.n
            result.outputs[t] = (times, np.zeros((0, width)))
    if recorded is not None:
        result.compare = compare_outputs(recorded.series, out.replayed, ns, result.start_ns)
