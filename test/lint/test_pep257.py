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

from pathlib import Path

from ament_pep257.main import main
import pytest

# Like the ROS template (argv=['.', 'test']), this checks the current directory, so the test
# first moves to the repo root ('test' is inside '.', so it is not named twice). Trees that
# are not ours are excluded: the venv and colcon's build/install/log. ament_pep257 already
# skips directories starting with '.' or '_'; .venv is listed anyway, to be explicit.
ROOT = Path(__file__).resolve().parents[2]
EXCLUDES = ['.venv', 'build', 'install', 'log']


@pytest.mark.linter
@pytest.mark.pep257
def test_pep257(monkeypatch):
    monkeypatch.chdir(ROOT)
    rc = main(argv=['.', '--exclude', *EXCLUDES])
    assert rc == 0, 'Found code style errors / warnings'
