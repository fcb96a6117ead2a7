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
from typing import Any, Callable, Dict, Iterable, Iterator, List, Optional, Sequence, Tuple

import numpy as np
from rosbags.interfaces import MessageDefinitionFormat
from rosbags.rosbag2 import Reader
from rw_allocator.bag.base import (BagError, DamagedBagError, normalize_namespace,
                                   normalize_topic, STORAGES)
from rw_allocator.bag.compare import compare_outputs, COMPARED, CompareRow, stack_series
from rw_allocator.bag.integrity import audit, read_facts, Tally
from rw_allocator.bag.messages import (default_qos, deserialize, diagnostic_array,
                                       float64_array, joint_state_of, known_type, MessageError,
                                       string, values_of, vector3_stamped)
from rw_allocator.bag.storage import BagWriter, iter_messages, open_bag, why
from rw_allocator.config.config import AllocatorConfig, config_from_parameters
from rw_allocator.runtime import topics
from rw_allocator.runtime.allocator_runtime import (AllocatorRuntime, CommandOutput,
                                                    ConfigOutput, DiagnosticOutput, NODE_NAME,
                                                    Output, ParameterRequest, Rejection,
                                                    StatusOutput)
from rw_allocator.runtime.config_topic import config_from_yaml
from rw_allocator.runtime.inputs import jump_threshold_ns, NS
from rw_allocator.runtime.status import STATUS_LABEL, STATUS_NAMES
from rw_allocator.runtime.topics import INPUT_TOPICS, OUTPUT_TOPICS, PARAMETER_EVENT, STRING


#: Role of the allocator's own ``/parameter_events`` among its inputs.
PARAMETER_EVENTS_ROLE = 'parameter_events'

#: Inputs stamped at the same time are handled in the order the node creates its
#: subscriptions (:data:`~rw_allocator.runtime.topics.SUBSCRIPTION_ORDER`), its own
#: ``/parameter_events`` after them.
NODE_ORDER = {**{topic: k for k, topic in enumerate(topics.SUBSCRIPTION_ORDER)},
              PARAMETER_EVENTS_ROLE: len(topics.SUBSCRIPTION_ORDER) + 2}

#: Inputs whose header stamp orders them (a recorder's log time says when the recorder got
#: a message, which across topics need not be the order the sender meant).
STAMPED_ROLES = (topics.WHEEL_SPEEDS, topics.WHEEL_SPEED_TARGETS, topics.TORQUE_FEEDFORWARD,
                 topics.TORQUE_COMMAND, topics.MOMENTUM_COMMAND, PARAMETER_EVENTS_ROLE)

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
    topics.WHEEL_SPEED_TARGETS: AllocatorRuntime.handle_speed_targets,
    topics.WHEEL_ENABLED: AllocatorRuntime.handle_wheel_enabled,
    PARAMETER_EVENTS_ROLE: AllocatorRuntime.handle_parameter_event,
}


def _cdr_stamp(raw: bytes) -> int:
    """Header stamp [ns] of a message whose first field is std_msgs/Header (0 if unreadable)."""
    try:
        sec, nsec = struct.unpack_from('<iI' if raw[1] else '>iI', raw, 4)
    except (struct.error, IndexError):
        return 0
    return sec * NS + nsec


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
    #: the names of the values of each replayed output (``labels[topic][m]``)
    labels: Dict[str, List[str]] = field(default_factory=dict)
    node_name: str = ''                            #: the replayed node (fully qualified)
    #: where the configuration came from: ``'<topic> of the bag'`` or ``'given'``
    config_source: str = 'given'

    @property
    def wheel_torques(self) -> np.ndarray:
        """Return the replayed wheel torque commands [N m], (k, n)."""
        return self.outputs[topics.WHEEL_TORQUE_COMMANDS][1]


@dataclass(frozen=True)
class BagConfig:
    """The configuration a node published on ``~/config``, as recorded in a bag."""

    config: AllocatorConfig     #: the configuration
    node_name: str              #: the node's fully qualified name
    topic: str                  #: the bag topic it came from
    t_ns: int                   #: its log time [ns]


def config_topics(conns: Iterable[Any], ns: str) -> List[Any]:
    """
    Find the ``<ns>/<node>/config`` connections (std_msgs/String) of a bag.

    :param conns: the bag's connections
    :param ns: the node namespace (normalized, ``''`` for the root)
    :return: the connections, in bag order
    """
    out = []
    for c in conns:
        rel = _relative(normalize_topic(c.topic), ns).split('/')
        if c.msgtype == STRING and len(rel) == 2 and rel[0] and rel[1] == topics.CONFIG:
            out.append(c)
    return out


def read_bag_config(input_path: os.PathLike, namespace: str = '') -> Optional[BagConfig]:
    """
    Read the first configuration a node of the namespace published on ``~/config`` in a bag.

    :param input_path: the bag
    :param namespace: the node namespace in the bag
    :return: the configuration, or None when the bag has no ``<ns>/<node>/config``
    :raises BagError: the bag cannot be read, its first config does not parse (or is not a
        valid configuration), or several nodes of the namespace published one
    """
    ns = normalize_namespace(namespace)
    reader = open_bag(input_path)
    try:
        conns = config_topics(reader.connections, ns)
        names = sorted({normalize_topic(c.topic) for c in conns})
        if not names:
            return None
        if len(names) > 1:
            raise BagError(f'{input_path} has the configurations of several nodes '
                           f'({", ".join(names)}): replay one with --params-file')
        for c, t, raw in iter_messages(reader, conns):
            try:
                cfg, node = config_from_yaml(deserialize(raw, STRING).data)
            except (MessageError, ValueError) as exc:
                raise BagError(f'{input_path}: the first message on {names[0]} is not a '
                               f'configuration: {exc}') from None
            return BagConfig(cfg, node, names[0], t)
    finally:
        reader.close()
    return None


def _choose_config(src: Path, ns: str, given: Optional[AllocatorConfig],
                   ignore_bag_config: bool) -> Tuple[AllocatorConfig, str, str]:
    """Pick the replay's configuration: (config, node name, where it came from)."""
    bag = read_bag_config(src, ns)
    default_node = f'{ns}/{NODE_NAME}'
    if given is None:
        if bag is None:
            raise BagError(f'{src} has no {ns}/<node>/{topics.CONFIG} (recorded without the '
                           f"node's configuration): pass --params-file")
        return bag.config, bag.node_name, f'{bag.topic} of the bag'
    if bag is None or ignore_bag_config:
        return given, bag.node_name if bag is not None else default_node, 'given'
    if bag.config.config_id != given.config_id:
        raise BagError(f'{src} was recorded with config_id {bag.config.config_id} '
                       f'({bag.topic}), the given configuration has config_id '
                       f'{given.config_id}: not replaying (leave out --params-file to use the '
                       f"bag's, or pass --ignore-bag-config)")
    return given, bag.node_name, 'given'


@dataclass
class _Plan:
    """What each connection of the input bag is to the replay."""

    roles: Dict[int, str] = field(default_factory=dict)          #: allocator inputs by role
    recorded: Dict[int, str] = field(default_factory=dict)       #: recorded allocator outputs
    copied: List[Tuple[Any, str]] = field(default_factory=list)  #: (connection, output topic)
    topics_seen: List[str] = field(default_factory=list)


def _overrides(law: Optional[str], blend_k: Optional[float]) -> Dict[str, Any]:
    """Return the parameters ``--law`` and ``--k`` set."""
    values: Dict[str, Any] = {}
    if law is not None:
        values['allocation_law'] = law
    if blend_k is not None:
        values['blend_k'] = float(blend_k)
    return values


def load_replay_config(params_file: Optional[os.PathLike] = None, law: Optional[str] = None,
                       blend_k: Optional[float] = None, node_name: Optional[str] = None,
                       input_path: Optional[os.PathLike] = None,
                       namespace: str = '') -> AllocatorConfig:
    """
    Build the configuration of a replay: a parameter file with optional overrides.

    The file's sections are those of ``node_name``; without one, of the node that recorded
    ``input_path`` (the name on its ``~/config``, so a file keyed ``/sc1/allocator_node``
    applies to a bag of that node); without either, the file's own node
    (:func:`~rw_allocator.config.params_file.default_node_name`).

    :param params_file: ROS 2 parameter file of the node (default: the parameter defaults)
    :param law: ``allocation_law`` override
    :param blend_k: ``blend_k`` override
    :param node_name: fully qualified node name whose sections apply (``--node``)
    :param input_path: the bag to replay (its ``~/config`` names the node)
    :param namespace: the node namespace in that bag
    :return: the configuration
    :raises ValueError: as ``load_params_file`` / ``config_from_parameters``
    :raises BagError: the bag's configuration cannot be read
    """
    from rw_allocator.config.params_file import load_params_file
    if params_file is not None and node_name is None and input_path is not None:
        bag = read_bag_config(input_path, namespace)
        node_name = None if bag is None else bag.node_name
    values: Dict[str, Any] = ({} if params_file is None
                              else load_params_file(params_file, node_name))
    values.update(_overrides(law, blend_k))
    try:
        return config_from_parameters(values)
    except ValueError as exc:
        where = f'{params_file}: ' if params_file is not None else ''
        raise ValueError(f'{where}{exc}') from None


def with_overrides(config: AllocatorConfig, law: Optional[str] = None,
                   blend_k: Optional[float] = None) -> AllocatorConfig:
    """
    Change the law or the blend factor of a configuration (e.g. the bag's).

    :param config: the configuration
    :param law: ``allocation_law`` override
    :param blend_k: ``blend_k`` override
    :return: the changed configuration (the same ``config_id``: the wheels stay)
    :raises ValueError: the change is not a valid configuration
    """
    return config_from_parameters({**config.parameters(), **_overrides(law, blend_k)})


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
    rules, the same :meth:`AllocationStep.step`), in the order of :func:`_node_order`: at
    their header stamps, tach before command. The configuration is the bag's (the first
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
        config, node_name, source = _choose_config(src, ns, config, ignore_bag_config)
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


#: The Float64MultiArray outputs whose elements are the wheels, in configured order.
WHEEL_ARRAYS = (topics.WHEEL_TORQUE_COMMANDS, topics.WHEEL_SPEED_COMMANDS)


def element_names(topic: str, msgtype: str, msg: Any,
                  wheel_names: Sequence[str]) -> Tuple[np.ndarray, List[str]]:
    """
    Give the numbers of one allocator output message and a name for each (for comparisons).

    Wheel arrays are named by wheel, ``allocation_status`` by its status fields (a recording
    of an older node, whose layout label lists its fields, by those), the JointState and
    Vector3Stamped outputs as :func:`~rw_allocator.bag.messages.values_of` names them.

    :param topic: relative output topic
    :param msgtype: its type
    :param msg: the decoded message
    :param wheel_names: the configured wheels
    :return: (values, names)
    """
    values, names = values_of(msgtype, msg)
    if topic in WHEEL_ARRAYS and values.size == len(wheel_names):
        names = list(wheel_names)
    elif topic == topics.ALLOCATION_STATUS and msg.layout.dim:
        label = msg.layout.dim[0].label
        names = list(STATUS_NAMES) if label == STATUS_LABEL else label.split(',')
    return values, names


class _Outputs:
    """Write what the runtime returns, as the node publishes it, and keep the series."""

    def __init__(self, runtime: AllocatorRuntime, writer: Optional[BagWriter], ns: str):
        self.runtime = runtime
        self.writer = writer
        self.ns = ns
        self.replayed: Dict[str, List[Tuple[int, np.ndarray]]] = {t: [] for t in COMPARED}
        self.labels: Dict[str, List[str]] = {}
        self.rejections: List[Rejection] = []
        cfg = runtime.config
        data = default_qos(cfg.qos_depth, cfg.qos_reliability == 'reliable')
        self.qos = {topics.DIAGNOSTICS: default_qos(10),
                    topics.CONFIG: default_qos(1, transient_local=True)}
        self.qos.update({t: data for t in OUTPUT_TOPICS if t not in self.qos})
        self.qos.update({t: data for t in topics.PRIVATE_OUTPUT_TOPICS
                         if t not in topics.LATCHED_TOPICS})

    def _put(self, topic: str, t_ns: int, msg: Any) -> None:
        """Write one output message (relative topic) and keep its numbers if compared."""
        msgtype = OUTPUT_TOPICS.get(topic) or topics.PRIVATE_OUTPUT_TOPICS[topic]
        if topic in self.replayed:
            values, names = element_names(topic, msgtype, msg, self.runtime.config.wheel_names)
            self.replayed[topic].append((t_ns, values))
            self.labels.setdefault(topic, names)
        if self.writer is not None:
            name = (topics.private(self.runtime.node_name, topic)
                    if topic in topics.PRIVATE_OUTPUT_TOPICS else _absolute(topic, self.ns))
            self.writer.add_topic(name, msgtype, qos=[self.qos[topic]])
            self.writer.write_msg(name, msgtype, t_ns, msg)

    def emit(self, outputs: Iterable[Output]) -> None:
        """
        Handle the records of one runtime call.

        :param outputs: what the runtime returned
        """
        for o in outputs:
            if isinstance(o, ParameterRequest):         # the node's parameter server
                self.emit(self.runtime.change_parameters(o.t_ns, o.changes, o.fault))
            elif isinstance(o, Rejection):
                self.rejections.append(o)
            elif isinstance(o, CommandOutput):
                self._put(topics.WHEEL_TORQUE_COMMANDS, o.t_ns, float64_array(o.torques))
                self._put(topics.WHEEL_COMMANDS, o.t_ns,
                          joint_state_of(o.joint_state_fields(), o.stamp_ns))
                if o.speeds is not None:
                    self._put(topics.WHEEL_SPEED_COMMANDS, o.t_ns, float64_array(o.speeds))
            elif isinstance(o, StatusOutput):
                self._status(o)
            elif isinstance(o, DiagnosticOutput):
                self._put(topics.DIAGNOSTICS, o.t_ns, diagnostic_array(
                    o.level, o.name, o.message, o.hardware_id, o.key_values, o.t_ns))
            elif isinstance(o, ConfigOutput):
                self._put(topics.CONFIG, o.t_ns, string(o.yaml))

    def _status(self, o: StatusOutput) -> None:
        """Write the status topics of one step, in the node's order."""
        t, stamp, frame = o.t_ns, o.stamp_ns, o.config.frame_id
        self._put(topics.ALLOCATION_STATUS, t, float64_array(o.values, STATUS_LABEL))
        self._put(topics.ALLOCATION_FIELDS, t, joint_state_of(o.fields_joint_state(), stamp))
        self._put(topics.WHEEL_STATUS, t, joint_state_of(o.wheel_status_fields(), stamp))
        for topic, v in ((topics.COMMANDED_TORQUE, o.commanded_torque_B),
                         (topics.ACHIEVED_TORQUE, o.achieved_torque_B),
                         (topics.UNALLOCATED_TORQUE, o.unallocated_torque_B)):
            self._put(topic, t, vector3_stamped(v, stamp, frame))
        self._put(topics.WHEEL_BOUNDS, t, joint_state_of(o.wheel_bounds_fields(), stamp))
        health = o.wheel_health_fields()
        if health is not None:
            self._put(topics.WHEEL_HEALTH, t, joint_state_of(health, stamp))


class _Recorded:
    """The allocator outputs recorded in the input bag (for ``--compare``)."""

    def __init__(self, wheel_names: Sequence[str]):
        self.wheel_names = wheel_names
        self.series: Dict[str, List[Tuple[int, np.ndarray]]] = {t: [] for t in COMPARED}
        self.labels: Dict[str, List[str]] = {}

    def add(self, topic: str, msgtype: str, t: int, msg: Any) -> None:
        """
        Keep one recorded output.

        :param topic: relative topic
        :param msgtype: its type
        :param t: handling time [ns]
        :param msg: the decoded message
        """
        values, names = element_names(topic, msgtype, msg, self.wheel_names)
        self.series[topic].append((t, values))
        self.labels.setdefault(topic, names)


#: The types of the compared outputs (a recorded topic of another type is not compared).
_COMPARED_TYPES = {t: OUTPUT_TOPICS.get(t) or topics.PRIVATE_OUTPUT_TOPICS[t]
                   for t in COMPARED}


def _replay_into(reader: Reader, writer: Optional[BagWriter], config: AllocatorConfig,
                 ns: str, plan: _Plan, result: ReplayResult,
                 warning: Callable[..., None], compare: bool) -> Tally:
    """Run every input of the bag through the runtime; write and collect its outputs."""
    out_name = {c.id: name for c, name in plan.copied}
    kept = _add_topics(writer, plan, warning) if writer is not None else {}
    runtime = AllocatorRuntime(config, result.start_ns, result.node_name)
    out = _Outputs(runtime, writer, ns)
    out.emit(runtime.announce(result.start_ns))         # ~/config at activation
    recorded = _Recorded(config.wheel_names)
    undecodable: Dict[str, int] = {}
    first_bad: Dict[str, str] = {}
    last_t = result.start_ns
    tolerance = jump_threshold_ns(config)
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
        compared = compare and _COMPARED_TYPES.get(rec) == c.msgtype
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


def _finish(result: ReplayResult, runtime: AllocatorRuntime, out: _Outputs,
            recorded: Optional[_Recorded], ns: str, warning: Callable[..., None]) -> None:
    """Fill the result: counters, rejections, the replayed series and the comparison."""
    result.torque_steps, result.momentum_steps = runtime.steps
    result.rejected = {k: v for k, v in runtime.faults.items() if v}
    if result.rejected:
        text = ', '.join(f'{k} {v}' for k, v in result.rejected.items())
        first = out.rejections[0]
        warning(f'the allocator rejected inputs, as the node would: {text} (first at '
                f'{(first.t_ns - result.start_ns) * 1e-9:.3f} s: {first.text})',
                bag_problem=False)
    result.outputs = {t: stack_series(rows) for t, rows in out.replayed.items()}
    result.labels = dict(out.labels)
    for t in (topics.WHEEL_TORQUE_COMMANDS, topics.ALLOCATION_STATUS):
        times, vals = result.outputs[t]
        if vals.size == 0:
            width = len(STATUS_NAMES) if t == topics.ALLOCATION_STATUS else runtime.config.n
            result.outputs[t] = (times, np.zeros((0, width)))
    if recorded is not None:
        result.compare = compare_outputs(recorded.series, result.outputs, result.labels, ns,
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
             f'config {result.config_id} ({result.config_source}), node {result.node_name}, '
             f'{where}']
    if result.damage:
        lines.append(f'  PARTIAL input (--allow-partial), read {partial_counts(result)}')
    if result.counts:
        lines.append('  wrote ' + ', '.join(f'{t} {n}' for t, n in sorted(result.counts.items())))
    if result.verified:
        lines.append(f'  verified the output: {result.verified}')
    return '\n'.join(lines)
