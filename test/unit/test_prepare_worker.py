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
The preparer process: it builds what the node would build itself, and ends with its pipe.

Each change goes through a real child process and is compared with the same change built in
this process (:meth:`Candidate.of`, :class:`Envelope`): the configuration, the ``~/config``
text, the step's answers to a few commands and the envelopes' triangles are equal; a refusal
carries the reason :func:`config_from_parameters` gives; a child that does not answer in time
is ended.
"""

import os
from pathlib import Path
import signal

import numpy as np
import pytest
from rw_allocator.allocation.envelope import Envelope
from rw_allocator.config.config import config_from_parameters
from rw_allocator.config.params_file import load_params_file
from rw_allocator.config.table import PARAMETERS
from rw_allocator.control.step import StepInputs, StepState
from rw_allocator.runtime.prepare_worker import NotReady, PrepareWorker
from rw_allocator.runtime.snapshot import Candidate

SIX = Path(__file__).resolve().parents[2] / 'config' / 'six_wheel.yaml'
NODE = '/sc1/allocator_node'
#: a bound for a loaded machine: the tests check what is built, the timeout has its own test
SLOW_S = 120.0


def started() -> PrepareWorker:
    """Start a child and wait until it has imported the core."""
    w = PrepareWorker(NODE)
    assert w.wait_ready(SLOW_S)
    return w


#: changes of every kind, merged into the six-wheel file's configuration one at a time
CHANGES = [
    {'allocation_law': 'l2'},
    {'blend_k': 0.3, 'allocation_law': 'blend'},
    {'enabled': [True, True, False, True, True, True]},
    {'max_torque': [0.15]},
    {'symmetric.count': 5, 'enabled': []},
]


@pytest.fixture(scope='module')
def base():
    values = {p.name: (list(p.default) if p.is_array else p.default) for p in PARAMETERS}
    return config_from_parameters({**values, **load_params_file(SIX)}).parameters()


@pytest.fixture(scope='module')
def worker():
    w = started()
    yield w
    w.close()


def _answers(step, torques):
    return np.array([step.step(StepInputs(torque_B=t), StepState())[0]
                     for t in torques])


@pytest.mark.parametrize('changes', CHANGES, ids=lambda c: ','.join(c))
def test_the_child_builds_what_the_node_would(worker, base, changes):
    built = worker.prepare(base, changes, drawn=None, timeout_s=SLOW_S)
    here = Candidate.of(config_from_parameters({**base, **changes}), NODE)
    assert built.reason == ''
    assert built.candidate.config == here.config
    assert built.candidate.yaml == here.yaml
    torques = np.random.default_rng(3).normal(scale=0.05, size=(20, 3))
    assert np.array_equal(_answers(built.candidate.step, torques), _answers(here.step, torques))
    active = here.config.active_array()
    for env, kind in zip(built.envelopes, ('torque', 'momentum')):
        assert np.array_equal(env.triangles(), Envelope(active, kind).triangles())


def test_envelopes_only_when_the_drawn_ones_differ(worker, base):
    first = worker.prepare(base, {'allocation_law': 'l2'}, drawn=None, timeout_s=SLOW_S)
    cfg = first.candidate.config
    again = worker.prepare(base, {'allocation_law': 'l2'}, drawn=(cfg.config_id, cfg.frame_id),
                           timeout_s=SLOW_S)
    assert first.envelopes is not None and again.envelopes is None
    assert again.candidate.config == cfg


def test_a_refusal_carries_the_reason(worker, base):
    built = worker.prepare(base, {'max_torque': [-1.0]}, drawn=None, timeout_s=SLOW_S)
    with pytest.raises(ValueError) as exc:
        config_from_parameters({**base, 'max_torque': [-1.0]})
    assert built.candidate is None and built.envelopes is None
    assert built.reason == str(exc.value)


def test_the_child_ends_with_its_pipe_and_a_gone_child_is_reported(base):
    w = started()
    built = w.prepare(base, {'blend_k': 0.4}, drawn=None, timeout_s=SLOW_S)
    assert built.candidate.config.blend_k == 0.4
    w.close()
    assert w._proc.returncode == 0
    with pytest.raises(RuntimeError, match='gone'):
        w.prepare(base, {'blend_k': 0.5}, drawn=None)


def test_a_child_that_falls_behind_is_ended_within_the_timeout(base):
    w = started()
    try:
        assert w.prepare(base, {'blend_k': 0.4}, drawn=None, timeout_s=SLOW_S).candidate
        os.kill(w._proc.pid, signal.SIGSTOP)       # a starved child: it reads, never answers
        with pytest.raises(RuntimeError, match='did not answer within 0.2 s'):
            w.prepare(base, {'blend_k': 0.5}, drawn=None, timeout_s=0.2)
        assert w._proc.wait(timeout=5.0) == -signal.SIGKILL     # its late answer never comes
    finally:
        w.close()


def test_a_child_still_starting_is_not_asked(base):
    w = PrepareWorker(NODE)
    try:
        os.kill(w._proc.pid, signal.SIGSTOP)       # held before it could say it is ready
        with pytest.raises(NotReady, match='still starting'):
            w.prepare(base, {'blend_k': 0.5}, drawn=None)
        os.kill(w._proc.pid, signal.SIGCONT)
        assert w.wait_ready(SLOW_S)                 # nothing was sent meanwhile: in step
        built = w.prepare(base, {'blend_k': 0.5}, drawn=None, timeout_s=SLOW_S)
        assert built.candidate.config.blend_k == 0.5
    finally:
        w.close()
