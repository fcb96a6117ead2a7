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

"""Plots (matplotlib, the ``plot`` extra, imported only when a plot is asked for)."""

import importlib.util

#: What a plot says when matplotlib is not installed.
MISSING_MATPLOTLIB = ('plots need matplotlib, which is not installed: '
                      "pip install 'rw_allocator[plot]' (or apt install python3-matplotlib)")


def require_matplotlib() -> None:
    """
    Refuse a plot on one line when matplotlib is not installed.

    :raises UsageError: (``rw_allocator.tools.cli.common``) naming the missing package
    """
    if importlib.util.find_spec('matplotlib') is None:
        from rw_allocator.tools.cli.common import UsageError
        raise UsageError(MISSING_MATPLOTLIB)
