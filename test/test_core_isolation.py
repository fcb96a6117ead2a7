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

"""The numpy core must stay importable without ROS: no rclpy, rcl*, rosidl* or *_msgs."""

from pathlib import Path
import subprocess
import sys
import textwrap

ROOT = Path(__file__).resolve().parents[1]

# Runs in a fresh interpreter, so modules imported by other tests cannot hide or fake a leak.
# Exit code 0: clean; 3: a ROS module was loaded (listed on stdout); anything else (1): an
# import failed (traceback on stderr).
CHECK = textwrap.dedent("""
    import importlib
    import pkgutil
    import sys

    import rw_allocator
    import rw_allocator.core

    imported = ['rw_allocator', 'rw_allocator.core']
    for info in pkgutil.walk_packages(rw_allocator.core.__path__, 'rw_allocator.core.'):
        importlib.import_module(info.name)
        imported.append(info.name)
    print('imported:', ' '.join(imported))


    def is_ros(name):
        top = name.partition('.')[0]
        return top.startswith(('rclpy', 'rcl', 'rosidl')) or top.endswith('_msgs')


    leaked = sorted(name for name in sys.modules if is_ros(name))
    if leaked:
        packages = sorted({name.partition('.')[0] for name in leaked})
        print('ROS packages loaded by the core:', ' '.join(packages))
        print('all %d ROS modules:' % len(leaked), ' '.join(leaked))
        sys.exit(3)
""")


def test_core_imports_no_ros_modules():
    proc = subprocess.run(
        [sys.executable, '-c', CHECK], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, (
        'importing rw_allocator.core in a fresh interpreter failed or loaded ROS modules '
        f'(rc={proc.returncode}):\n{proc.stdout}{proc.stderr}')
    assert 'rw_allocator.core' in proc.stdout, proc.stdout
