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

"""What the recorder says about keeping up: its lag and the messages it lost (no DDS)."""

import json
import re

import pytest
from rw_allocator.ros.bag_recorder import KEEP_UP_KEYS, KeepUp

MS = 1_000_000
T = 1_800_000_000 * 1_000_000_000       # a wall-clock time [ns]


def info(seq, gid=b'A' * 16, lag_ns=MS):
    """Return rclpy's message info of a message published ``lag_ns`` before T."""
    return {'source_timestamp': T - lag_ns, 'received_timestamp': T,
            'publication_sequence_number': seq, 'reception_sequence_number': None,
            'publisher_gid': {'implementation_identifier': 'rmw_fastrtps_cpp', 'data': gid}}


def test_gaps_in_a_publisher_s_sequence_numbers_are_lost_messages():
    k = KeepUp()
    for seq in (1, 2, 5, 6):                    # 3 and 4 dropped before they were taken
        k.add('/x', T, info(seq))
    for seq in (10, 12):                        # another publisher, its own numbers: 11 lost
        k.add('/x', T, info(seq, gid=b'B' * 16))
    for seq in (1, 2, 3):
        k.add('/y', T, info(seq))
    k.add('/y', T, info(2))                     # a repeat is no loss, and no negative one
    assert k.lost == {'/x': 3} and k.lost_total == 3 and k.received == 10
    data = k.custom_data()
    assert data[KEEP_UP_KEYS['lost']] == '3' and data[KEEP_UP_KEYS['received']] == '10'
    assert json.loads(data[KEEP_UP_KEYS['lost_by_topic']]) == {'/x': 3}
    assert k.describe().endswith('3 message(s) lost that the recorder could not keep up '
                                 'with (/x 3)')


def test_the_first_message_of_a_publisher_is_no_loss():
    k = KeepUp()
    k.add('/x', T, info(500))                   # joined late: what came before is not lost
    k.add('/x', T, info(501))
    k.add('/z', T, None)                        # no message info: counted, nothing else
    assert k.lost_total == 0 and k.received == 3


def test_the_lag_is_publication_to_write():
    k = KeepUp()
    for lag in (1 * MS, 1 * MS, 1 * MS, 10 * MS, 200 * MS):
        k.add('/x', T, info(1, lag_ns=lag))
    assert k.lag_max_ns == 200 * MS
    assert k.lag_p50_ns == pytest.approx(1 * MS, rel=0.12)
    assert float(k.custom_data()[KEEP_UP_KEYS['lag_max_s']]) == pytest.approx(0.2)
    assert re.search(r'lag behind the publishers p50 1\.\d ms, max 200\.0 ms; 0 messages lost$',
                     k.describe()), k.describe()
