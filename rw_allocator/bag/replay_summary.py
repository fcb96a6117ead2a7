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


"""What a replay did: :class:`ReplayResult`, and its one-paragraph summary."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
from rw_allocator.bag.compare import CompareRow
from rw_allocator.bag.replay_order import StampLag
from rw_allocator.runtime import topics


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
    #: how far the input's log times trail the header stamps (the reorder window)
    lag: StampLag = field(default_factory=StampLag)

    @property
    def wheel_torques(self) -> np.ndarray:
        """Return the replayed wheel torque commands [N m], (k, n)."""
        return self.outputs[topics.WHEEL_TORQUE_COMMANDS][1]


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
    if result.lag.max_ns:
        lag = result.lag
        lines.append(f'  inputs in header-stamp order: log times trail the stamps by up to '
                     f'{lag.max_ns * 1e-9:.3f} s (median {lag.median_ns * 1e-9:.3f} s)')
    if result.damage:
        lines.append(f'  PARTIAL input (--allow-partial), read {partial_counts(result)}')
    if result.counts:
        lines.append('  wrote ' + ', '.join(f'{t} {n}' for t, n in sorted(result.counts.items())))
    if result.verified:
        lines.append(f'  verified the output: {result.verified}')
    return '\n'.join(lines)
