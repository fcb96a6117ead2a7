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
Per-topic QoS over DDS.

A sensor-data (best-effort) tachometer is matched by default, and an incompatible publisher is
logged with the policy that actually mismatched.
"""

from pathlib import Path

from geometry_msgs.msg import Vector3Stamped
import pytest
from rclpy.qos import qos_profile_sensor_data
from ros_harness import (allocate_domain_id, AllocatorClient, assert_clean_exit, file_params,
                         NodeProcess, write_params)

pytestmark = pytest.mark.ros

ROOT = Path(__file__).resolve().parents[2]
SIX = file_params(ROOT / 'config' / 'six_wheel.yaml')
NAMES = ['rw_a', 'rw_b', 'rw_c', 'rw_d', 'rw_e', 'rw_f']
PARAMS = {**SIX, 'wheel_names': NAMES, 'tach_timeout': 5.0}
SPEEDS = [10.0, -20.0, 31.0, -42.5, 55.0, 70.25]


def test_a_best_effort_tachometer_is_used_by_default(launch_fresh):
    rig = launch_fresh(PARAMS, tach_qos=qos_profile_sensor_data)
    rig.client.send_speeds(SPEEDS, NAMES)             # waits until a status used them
    assert rig.client.command([0.01, 0.0, 0.0])['tach_fresh'] == 1.0
    assert 'incompatible QoS' not in rig.proc.output()


def _reliable_tach_node(tmp_path, key):
    """
    Start a node with ``qos.tach_reliability: reliable`` beside a best-effort tachometer.

    :return: (client, node process), once the node logged the incompatible QoS
    """
    client = AllocatorClient(allocate_domain_id(key + tmp_path.name),
                             tach_qos=qos_profile_sensor_data)
    params = {**PARAMS, 'qos': {**SIX.get('qos', {}), 'tach_reliability': 'reliable'}}
    proc = NodeProcess(write_params(tmp_path / 'p.yaml', params), client.domain_id,
                       tmp_path / 'node.log')
    try:
        assert client.spin_until(lambda: 'incompatible QoS' in proc.output(), 20.0), (
            proc.output())
    except BaseException:
        proc.kill()
        client.close()
        raise
    return client, proc


def test_a_reliable_subscription_names_the_reliability_policy_not_the_deadline(tmp_path):
    client, proc = _reliable_tach_node(tmp_path, 'qos reliable')
    try:
        line = next(x for x in proc.output().splitlines() if 'incompatible QoS' in x)
        assert 'RELIABILITY' in line and 'wheel_speeds' in line
        assert 'deadline' not in line.lower()         # qos.tach_deadline is off
        # nothing arrives from that publisher: the step gets no speeds
        client.publish_joint_state(NAMES, SPEEDS)
        client.spin_until(lambda: client.pub_torque.get_subscription_count() >= 1)
        client.flush()
        reply = client.command([0.01, 0.0, 0.0])
        assert reply['tach_fresh'] == 0.0 and reply['tach_age_valid'] == 0.0
        assert_clean_exit(proc)
    finally:
        proc.kill()
        client.close()


def test_each_incompatible_topic_is_reported_with_its_own_advice(tmp_path):
    # every topic gets its own line: one throttled call site would report only the first
    client, proc = _reliable_tach_node(tmp_path, 'qos two')
    try:
        client.node.create_publisher(Vector3Stamped, 'torque_command', qos_profile_sensor_data)

        def lines():
            return [x for x in proc.output().splitlines() if 'incompatible QoS' in x]
        assert client.spin_until(lambda: len(lines()) >= 2, 10.0), proc.output()
        client.spin_until(lambda: False, timeout=0.5)
        by_topic = {t: [x for x in lines() if f'a {t} publisher' in x]
                    for t in ('wheel_speeds', 'torque_command')}
        assert [len(v) for v in by_topic.values()] == [1, 1], lines()
        assert 'set qos.tach_reliability: best_effort' in by_topic['wheel_speeds'][0]
        assert 'set qos.reliability: best_effort' in by_topic['torque_command'][0]
        assert all('RELIABILITY policy' in x for x in lines())
        assert_clean_exit(proc)
    finally:
        proc.kill()
        client.close()
