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
What ``rw-allocator`` refuses at once: exit 2 and one line naming the reason, never a hang.

Each row runs the installed command as a subprocess (a hang fails the test at its timeout,
and nothing here reaches DDS: every refusal comes before it).
"""

import os
from pathlib import Path
import shutil
import subprocess

from bag_data import cli_executable, closed_loop, SIX
import pytest
from rw_allocator.bag.messages import joint_state, string, vector3_stamped
from rw_allocator.bag.storage import BagWriter
from rw_allocator.config.params_file import load_config
from rw_allocator.runtime.config_topic import config_yaml
from rw_allocator.runtime.topics import JOINT_STATE, STRING, VECTOR3_STAMPED
import yaml

#: Longest a refusal may take before the test calls it a hang [s].
TIMEOUT_S = 60.0


def bag_with_config(path: Path, run, config_text: str) -> Path:
    """Write the run's inputs after an /allocator_node/config message of the given text."""
    with BagWriter(path) as w:
        w.write_msg('/allocator_node/config', STRING, int(run.speeds_t_ns[0]) - 1,
                    string(config_text))
        for k in range(run.torque_B.shape[0]):
            ts, tc = int(run.speeds_t_ns[k]), int(run.torque_t_ns[k])
            w.write_msg('/wheel_speeds', JOINT_STATE, ts,
                        joint_state(run.names, run.wheel_speeds[k], ts))
            w.write_msg('/torque_command', VECTOR3_STAMPED, tc,
                        vector3_stamped(run.torque_B[k], tc))
    return path


def billion_laughs(top: str = 'parameters') -> str:
    """Return 1.3 kB of YAML whose last alias expands to 16**10 strings."""
    lines = ['node: /allocator_node', 'config_id: 0', 'lol0: &lol0 "lol"']
    lines += [f'lol{k}: &lol{k} [' + ', '.join([f'*lol{k - 1}'] * 16) + ']' for k in range(1, 11)]
    return '\n'.join(lines + [f'{top}: {{wheel_names: *lol10}}']) + '\n'


@pytest.fixture(scope='module')
def files(tmp_path_factory):
    """Make the files the rows refer to: bags, parameter files, a FIFO, a large file."""
    d = tmp_path_factory.mktemp('refusals')
    run = closed_loop(duration_s=0.2)
    cfg = load_config(SIX)
    good = bag_with_config(d / 'bag', run, config_yaml(cfg, '/allocator_node'))
    bag_with_config(d / 'laughs_bag', run, billion_laughs())
    doc = yaml.safe_load(config_yaml(cfg, '/allocator_node'))
    doc['parameters']['wheel_names'] = [f'rw{k}' for k in range(20_000)]
    bag_with_config(d / 'names_bag', run, yaml.safe_dump(doc, default_flow_style=None))
    shutil.copytree(good, d / 'meta_bag')
    with open(d / 'meta_bag' / 'metadata.yaml', 'a', encoding='utf-8') as f:
        f.write(billion_laughs('x'))
    (d / 'laughs.yaml').write_text(billion_laughs(), encoding='utf-8')
    (d / 'bad.yaml').write_text('a: [1,\n  b: ]\n  c\n', encoding='utf-8')
    with BagWriter(d / 'bad_topic_bag') as w:                 # a topic rcl refuses
        w.write_msg('/a-b', VECTOR3_STAMPED, 1, vector3_stamped([0.0, 0.0, 0.0], 1))
    os.mkfifo(d / 'fifo')
    with open(d / 'big.yaml', 'wb') as f:
        f.truncate(64 << 20)
    return d


# (argv with {d} for the files' directory, the reason on the one line of stderr)
ROWS = [
    # parameter files that are no regular file, or too large: refused before reading
    (['replay', '{d}/bag', '{d}/o1', '--params-file', '/dev/zero'],
     'parameter file /dev/zero is not a regular file'),
    (['envelope', '/dev/zero'], 'parameter file /dev/zero is not a regular file'),
    (['simulate', 'slew30_z', '--config', '/dev/zero'],
     'parameter file /dev/zero is not a regular file'),
    (['allocate', '/dev/zero', '1', '2', '3'], 'parameter file /dev/zero is not a regular file'),
    (['replay', '{d}/bag', '{d}/o2', '--params-file', '{d}/fifo'],
     'parameter file {d}/fifo is not a regular file'),
    (['envelope', '{d}/big.yaml'],
     'parameter file {d}/big.yaml has 67108864 bytes, at most 1048576 are read'),
    # YAML: aliases refused, syntax errors on one line with their place
    (['envelope', '{d}/laughs.yaml'],
     '{d}/laughs.yaml: YAML anchors and aliases are refused (&lol0 / *lol0 at line 3)'),
    (['envelope', '{d}/bad.yaml'],
     '{d}/bad.yaml: YAML syntax error at line 3, column 3: did not find expected key'),
    # a bag's ~/config and metadata.yaml are read within bounds
    (['replay', '{d}/laughs_bag', '{d}/o3'],
     '~/config: YAML anchors and aliases are refused (&lol0 / *lol0 at line 3)'),
    (['replay', '{d}/names_bag', '{d}/o4'], '~/config: more than 8192 YAML nodes'),
    (['replay', '{d}/meta_bag', '{d}/o5'],
     '{d}/meta_bag/metadata.yaml: YAML anchors and aliases are refused'),
    # play: the rate and the waits in a range
    (['play', '{d}/bag', '--rate', '1e-300'], '--rate must be in [0.001, 1000], got 1e-300'),
    (['play', '{d}/bag', '--rate', '1e300'], '--rate must be in [0.001, 1000], got 1e+300'),
    (['play', '{d}/bag', '--clock-rate', '1e9'], '--clock-rate must be in [0, 10000]'),
    (['play', '{d}/bag', '--delay', '1e12'], '--delay must be in [0, 86400], got 1e+12'),
    (['play', '{d}/bag', '--qos-depth', '1000000000'], '--qos-depth must be <= 100000'),
    # names checked by rcl's rules
    (['play', '{d}/bag', '--namespace', 'a-b'],
     "argument --namespace: invalid namespace 'a-b': namespace must contain only letters, "
     "digits, '_' and '/' (token 'a-b')"),
    (['play', '{d}/bag', '--remap', '/torque_command:=x y'],
     "--remap: invalid topic name 'x y'"),
    (['play', '{d}/bag', '--lockstep', 'torque_command:9x'],
     "--lockstep: invalid topic name '9x': topic name token '9x' must not start with a number"),
    (['play', '{d}/bag', '--topics', 'a//b'],
     "invalid topic name 'a//b': topic name must not contain repeated forward slashes"),
    (['record', '{d}/r1', '--topics', 'a..b'], "argument --topics: invalid topic name 'a..b'"),
    (['record', '{d}/r2', '--node', '/sc1/bad-node'],
     "argument --node: invalid node name '/sc1/bad-node': node name must contain only "
     "letters, digits and '_'"),
    (['record', '{d}/r3', '--topics', 'x', '--duration', '1e300'], '--duration must be in'),
    (['param', 'list', '/bad-node'], "argument NODE: invalid node name '/bad-node'"),
    (['lifecycle', '/sc1/1node', 'get'],
     "invalid node name '/sc1/1node': node name must not start with a number"),
    (['param', 'list', '/sc1/allocator_node', '--timeout', '1e300'],
     '--timeout must be in [0, 86400], got 1e+300'),
    (['replay', '{d}/bag', '{d}/o6', '--namespace', '1a'],
     "invalid namespace '1a': namespace token '1a' must not start with a number"),
    (['replay', '{d}/bag', '{d}/o7', '--node', 'sc1//allocator_node'],
     'namespace must not contain repeated forward slashes'),
    (['play', '{d}/bag', '--namespace', '/' + 'a' * 300], 'namespace longer than 245'),
    # a bag's own topic that rcl refuses (the one row that starts an rclpy context)
    (['play', '{d}/bad_topic_bag'],
     'cannot publish {d}/bad_topic_bag topic /a-b as /a-b: topic name must not contain '
     'characters other than alphanumerics'),
    # the output never inside the input bag, nor the input itself
    (['replay', '{d}/bag', '{d}/bag/sub'],
     'the output bag {d}/bag/sub is inside the input bag {d}/bag: write it elsewhere'),
    (['replay', '{d}/bag', '{d}/bag'], '{d}/bag exists already, not overwriting it'),
]


@pytest.mark.parametrize('argv, reason', ROWS, ids=[' '.join(r[0][:3]) for r in ROWS])
def test_refused_with_one_line_and_exit_2(files, argv, reason):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=os.environ.get('ROS_DOMAIN_ID', '219'))
    args = [a.format(d=files) for a in argv]
    proc = subprocess.run([cli_executable(), *args], capture_output=True, text=True,
                          timeout=TIMEOUT_S, env=env, stdin=subprocess.DEVNULL)
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert proc.stdout == ''
    assert proc.stderr.count('\n') == 1, proc.stderr
    assert proc.stderr.startswith('rw-allocator: error: '), proc.stderr
    assert reason.format(d=files) in proc.stderr, proc.stderr
    assert not (files / 'bag' / 'sub').exists()
