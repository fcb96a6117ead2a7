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
What the bag modules share and what needs no rosbags: storage names, the error, topic names.

The ``rw-allocator`` parser takes its ``--storage`` choices from here, so that ``--help`` and
the subcommands that read no bag never import rosbags.
"""

from __future__ import annotations

from typing import Dict, Sequence

#: Storage plugins a bag can be written with.
STORAGES = ('mcap', 'sqlite3')


class BagError(Exception):
    """A bag cannot be read, written, replayed or played; the message says why, on one line."""


class DamagedBagError(BagError):
    """
    A bag is not whole: what was read differs from what the bag says it holds.

    Fewer (or other) messages per topic than its metadata says, a CRC mismatch, a storage
    error part way through, or message checksums that differ. ``problems`` has one line per
    finding, ``read`` the messages read per topic; the message joins the problems on one line.
    """

    def __init__(self, path: object, problems: Sequence[str], read: Dict[str, int],
                 hint: str = ''):
        """
        Describe the damage.

        :param path: the bag
        :param problems: what does not match, one line each
        :param read: messages read per topic
        :param hint: what the user can do (appended in parentheses)
        """
        self.path = path
        self.problems = list(problems)
        self.read = dict(read)
        super().__init__(f'{path} is damaged: {"; ".join(self.problems)}'
                         + (f' ({hint})' if hint else ''))


def normalize_topic(topic: str) -> str:
    """
    Make a topic name absolute, as a bag stores it: ``'torque_command'`` -> ``'/torque_command'``.

    :param topic: the name
    :return: the name with one leading ``/``
    """
    return topic if topic.startswith('/') else '/' + topic


def normalize_namespace(namespace: str) -> str:
    """
    Normalize a node namespace: ``''``, ``'/'`` -> ``''``; ``'sat1'``, ``'/sat1/'`` -> ``'/sat1'``.

    :param namespace: the namespace the node ran in
    :return: the prefix of its relative topics
    """
    ns = (namespace or '').strip().strip('/')
    return '/' + ns if ns else ''
