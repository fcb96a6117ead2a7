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
The README's quick start, run as written: every ``bash`` / ``sh`` block of its section.

The blocks are taken from ``README.md`` (the section "Quick start in a GNC stack"), joined in
order into one bash script (one shell, as a user pasting them into one terminal) and run in a
fresh directory that holds only ``.venv`` (this test's venv: under ``make test`` the
repository's, built from the pinned requirements) and ``config``. The environment is loopback
only on a private ``ROS_DOMAIN_ID``; the script has a bounded time, and a trap ends whatever
it left in the background. The output must show what the text promises: the lifecycle
states, the parameter, the sign convention ``W u = -torque_B``, a verified bag with the
command and its answer, and a replay identical to the recording.
"""

import os
from pathlib import Path
import re
import signal
import subprocess
import sys

import numpy as np
import pytest
from ros_harness import allocate_domain_id, ros_env
from rw_allocator.bag.messages import deserialize
from rw_allocator.bag.storage import iter_messages, open_bag
from rw_allocator.config.params_file import load_config

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / 'README.md'
SECTION = '## Quick start in a GNC stack'

#: Longest time for the whole quick start [s] (about 20 s on a loaded 2-core machine).
TIMEOUT = 240.0

#: The torque_B the README's stand-in commands [N m].
TORQUE_B = (0.05, -0.02, 0.03)

#: Run before the blocks: stop at the first failing command and end what is left in the
#: background on any exit (the blocks stop their own processes when they succeed).
PRELUDE = """set -eu
trap 'kill -KILL $(jobs -p) 2>/dev/null || true' EXIT
"""


def read_topic(bag: Path, topic: str) -> list:
    """Return every message of one topic of a bag, in order."""
    reader = open_bag(bag)
    try:
        return [deserialize(raw, conn.msgtype) for conn, _, raw in iter_messages(reader)
                if conn.topic == topic]
    finally:
        reader.close()


def quick_start() -> str:
    """Return the text of the README's quick-start section."""
    text = README.read_text(encoding='utf-8')
    start = text.index(SECTION)
    end = text.find('\n## ', start + len(SECTION))
    return text[start:end if end >= 0 else len(text)]


def shell_blocks(section: str) -> list:
    """Return the fenced ``bash`` / ``sh`` blocks of a Markdown text, in order."""
    return re.findall(r'^```(?:bash|sh)\n(.*?)^```$', section, flags=re.M | re.S)


def test_the_quick_start_promises_what_a_gnc_stack_needs():
    section = quick_start()
    assert 'W u = -torque_B' in section
    assert 'Stop the recorder before replaying' in section
    blocks = shell_blocks(section)
    assert len(blocks) >= 3
    first = next(ln for b in blocks for ln in b.splitlines() if 'rw-allocator lifecycle' in ln)
    assert '--timeout' in first and first.split('#')[0].rstrip().endswith('configure --timeout 30')
    # one way to call the tools throughout: the project's venv
    for b in blocks:
        for ln in b.splitlines():
            assert not re.match(r'\s*(rw-allocator|allocator_node|allocator_lifecycle_node|'
                                r'python)\b', ln), ln


@pytest.mark.ros
@pytest.mark.slow
def test_the_quick_start_runs_when_pasted(tmp_path):
    blocks = shell_blocks(quick_start())
    work = tmp_path / 'work'
    work.mkdir()
    (work / '.venv').symlink_to(Path(sys.prefix), target_is_directory=True)
    (work / 'config').symlink_to(ROOT / 'config', target_is_directory=True)
    assert (work / '.venv' / 'bin' / 'allocator_lifecycle_node').exists(), sys.prefix
    script = work / 'quick_start.sh'
    script.write_text(PRELUDE + '\n'.join(blocks), encoding='utf-8')
    env = ros_env(allocate_domain_id('test_quickstart'))
    proc = subprocess.Popen(['bash', str(script)], cwd=work, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        out, _ = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        pytest.fail(f'the quick start did not finish within {TIMEOUT:.0f} s:\n{out}')
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)     # nothing of it may outlive the test
        except ProcessLookupError:
            pass
    node_log = (work / 'out' / 'sc1_node.log')
    logs = out + (node_log.read_text(encoding='utf-8') if node_log.exists() else '')
    assert proc.returncode == 0, logs
    assert 'Traceback' not in logs, logs
    lines = out.splitlines()
    # the lifecycle calls print the state reached, param get the value
    assert 'inactive' in lines and 'active' in lines, out
    assert 'allocation_law: linf' in lines, out
    # the stand-in: the answer's wheel torques satisfy W u = -torque_B
    u_line = next(ln for ln in lines if ln.startswith('u = ['))
    wu_line = next(ln for ln in lines if ln.startswith('W u = ['))
    assert wu_line.endswith('N m = -torque_B'), wu_line
    wu = np.array(wu_line[len('W u = ['):wu_line.index(']')].split(), dtype=float)
    np.testing.assert_allclose(wu, -np.array(TORQUE_B), atol=5e-5)
    u = np.array(u_line[len('u = ['):u_line.index(']')].split(), dtype=float)
    axes = load_config(ROOT / 'config' / 'six_wheel.yaml').array().axes
    np.testing.assert_allclose(axes.T @ u, -np.array(TORQUE_B), atol=5e-4)   # u to 4 decimals
    # the recorder stopped cleanly and verified its bag: the command, its answer, the config
    assert re.search(r'rw-allocator record: wrote out/sc1_bag \(mcap\)', out), out
    assert re.search(r'rw-allocator record: verified out/sc1_bag', out), out
    bag = work / 'out' / 'sc1_bag'
    assert len(read_topic(bag, '/sc1/torque_command')) == 1
    answers = read_topic(bag, '/sc1/wheel_torque_commands')
    assert len(answers) == 1
    np.testing.assert_allclose(np.array(answers[0].data), u, atol=5e-5)
    assert len(read_topic(bag, '/sc1/allocator_node/config')) >= 1
    # the replay ran on the bag's configuration and reproduced the recording
    assert 'allocated 1 torque command(s)' in out and 'of the bag' in out, out
    for topic in ('/sc1/wheel_torque_commands', '/sc1/wheel_commands'):
        row = next(ln for ln in lines if ln.strip().startswith(topic + ' '))
        assert row.rstrip().endswith('identical'), row
