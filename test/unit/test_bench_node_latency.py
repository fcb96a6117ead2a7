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

"""The latency bench pairs every answer with its command by stamp, whatever arrives or not."""

import importlib
from pathlib import Path
import sys

import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / 'bench'))
bench = importlib.import_module('bench_node_latency')

STAMP0 = 1_700_000_000_123_456_789          #: stamp of command 0 [ns]


def _answers(n: int):
    """Register n commands (stamps 1 ns apart, as the sender makes them) and their torques."""
    answers = bench.Answers()
    rng = np.random.default_rng(3)
    torques = [rng.normal(size=6).tolist() for _ in range(n)]
    for k in range(n):
        answers.stamp_k[STAMP0 + k] = k
    return answers, torques


def _joint(k: int, torques) -> JointState:
    msg = JointState(name=[f'rw{i}' for i in range(1, 7)], effort=torques)
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(STAMP0 + k, 1_000_000_000)
    return msg


def test_pairs_either_order_and_never_across_a_loss():
    answers, u = _answers(4)
    answers.on_torques(Float64MultiArray(data=u[0]))    # the usual order: torques first
    answers.on_joint(_joint(0, u[0]))
    answers.on_joint(_joint(1, u[1]))                   # reordered: joint state first
    answers.on_torques(Float64MultiArray(data=u[1]))
    answers.on_torques(Float64MultiArray(data=u[2]))    # its wheel_commands is lost
    answers.on_joint(_joint(3, u[3]))                   # its wheel_torque_commands is lost
    assert sorted(answers.torques) == [0, 1]
    assert sorted(answers.joint) == [0, 1, 3]
    # each keeps its own arrival time, whichever came first
    assert answers.torques[0] <= answers.joint[0] and answers.joint[1] <= answers.torques[1]


def test_foreign_stamp_ignored():
    answers, u = _answers(1)
    answers.on_joint(_joint(5, u[0]))                   # not a stamp the sender used
    answers.on_torques(Float64MultiArray(data=u[0]))
    assert answers.joint == {} and answers.torques == {}


def test_relay_answer_carries_the_command_number():
    answers = bench.Answers()
    answers.on_relay(Float64MultiArray(data=[bench.X0 + bench.DX * 1234, 0.0, 0.0]))
    assert list(answers.torques) == [1234]


def test_stats_skip_the_warm_up_and_count_losses():
    sent = [0, 1000, 2000, 3000, 4000]                   # [ns]
    arrived = {0: 500, 1: 1500, 2: 4000, 4: 4500}        # command 3 lost
    s = bench._stats(sent, arrived, n_warm=1)
    assert s['lost'] == 1
    assert s['median_us'] == pytest.approx(0.5, rel=1e-12)   # of 0.5, 2.0, 0.5 us


def test_combine_takes_medians_and_sums_losses():
    runs = [{'kind': 'allocator', 'rate_hz': 200.0, 'sent': 400, 'cpu': c,
             'torques': {'median_us': m, 'p99_us': 10 * m, 'lost': lost},
             'joint': {'median_us': m + 1, 'p99_us': 10 * m + 1, 'lost': lost}}
            for c, m, lost in ((0.2, 700.0, 0), (0.3, 900.0, 2), (0.1, 800.0, 1))]
    row = bench.combine(runs)
    assert row['sent'] == 1200 and row['runs'] == 3
    assert row['torques'] == {'median_us': 800.0, 'p99_us': 8000.0, 'lost': 3}
    assert row['cpu'] == pytest.approx(0.2, rel=1e-12)
    relay = dict(row, kind='relay', torques=dict(row['torques'], median_us=400.0))
    relay.pop('joint')
    cells = bench.table_rows([relay, row])
    assert cells[1][bench.HEAD.index('median / relay')] == '2.00'
    assert cells[0][bench.HEAD.index('wheel_commands lost')] == '-'
