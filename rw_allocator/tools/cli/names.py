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
ROS names on the command line: topic, namespace and node names checked by rcl's rules.

Each is an argparse type, so a bad name exits 2 with one line before anything starts DDS.
The rules are rcl's and rmw's for a name as the tools use it (no ``~`` and no ``{}``
substitutions): tokens of letters, digits and ``_`` that do not start with a digit, joined
by single ``/``, no trailing ``/``, and the lengths rmw allows.
"""

from __future__ import annotations

import argparse
import re

#: Longest fully qualified topic name rmw takes (255 less its 8-character prefix).
MAX_TOPIC_LENGTH = 247

#: Longest namespace rmw takes.
MAX_NAMESPACE_LENGTH = MAX_TOPIC_LENGTH - 2

#: Longest node name rmw takes.
MAX_NODE_NAME_LENGTH = 255

_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')


def _why_not_tokens(name: str, kind: str) -> str:
    """Say why ``/``-joined tokens are not a valid name ('' when they are)."""
    if not name:
        return f'{kind} must not be empty'
    if '//' in name:
        return f'{kind} must not contain repeated forward slashes'
    if name != '/' and name.endswith('/'):
        return f'{kind} must not end with a forward slash'
    for token in name.strip('/').split('/'):
        if token and not _TOKEN.fullmatch(token):
            if token[0].isdigit() and re.fullmatch(r'\w+', token, re.ASCII):
                return f'{kind} token {token!r} must not start with a number'
            return (f"{kind} must contain only letters, digits, '_' and '/' (token "
                    f'{token!r})')
    return ''


def _refuse(kind: str, text: str, why: str) -> argparse.ArgumentTypeError:
    return argparse.ArgumentTypeError(f'invalid {kind} {text!r}: {why}')


def topic_name(text: str) -> str:
    """
    Check a topic name, relative or absolute (an argparse type).

    :param text: the argument, e.g. ``torque_command`` or ``/sc1/torque_command``
    :return: the name, stripped
    :raises argparse.ArgumentTypeError: not a valid topic name (rcl's reason)
    """
    name = text.strip()
    why = _why_not_tokens(name, 'topic name') or (
        'topic name must not be /' if name == '/' else '')
    if not why and len(name) + (0 if name.startswith('/') else 1) > MAX_TOPIC_LENGTH:
        why = f'topic name longer than {MAX_TOPIC_LENGTH} characters'
    if why:
        raise _refuse('topic name', text, why)
    return name


def namespace(text: str) -> str:
    """
    Check a node namespace, e.g. ``''``, ``/``, ``sc1`` or ``/sc1/a`` (an argparse type).

    :param text: the argument
    :return: the namespace as given, stripped
    :raises argparse.ArgumentTypeError: not a valid namespace (rcl's reason)
    """
    name = text.strip()
    if name in ('', '/'):
        return name
    absolute = name if name.startswith('/') else '/' + name
    why = _why_not_tokens(absolute.rstrip('/') if absolute.count('/') > 1 else absolute,
                          'namespace')
    if not why and len(absolute) > MAX_NAMESPACE_LENGTH:
        why = f'namespace longer than {MAX_NAMESPACE_LENGTH} characters'
    if why:
        raise _refuse('namespace', text, why)
    return name


def node_name(text: str) -> str:
    """
    Check a node's name, with or without its namespace (an argparse type).

    :param text: the argument, e.g. ``allocator_node`` or ``/sc1/allocator_node``
    :return: the name, stripped
    :raises argparse.ArgumentTypeError: not a valid node name (rcl's reason)
    """
    name = text.strip()
    ns, _, node = name.rpartition('/')
    why = ''
    if '//' in name:
        why = 'namespace must not contain repeated forward slashes'
    elif not node:
        why = 'node name must not be empty (e.g. /sc1/allocator_node)'
    elif not _TOKEN.fullmatch(node):
        why = ('node name must not start with a number' if node[0].isdigit()
               else "node name must contain only letters, digits and '_'")
    elif len(node) > MAX_NODE_NAME_LENGTH:
        why = f'node name longer than {MAX_NODE_NAME_LENGTH} characters'
    elif ns:
        why = _why_not_tokens(ns, 'namespace')
        if not why and len(ns) > MAX_NAMESPACE_LENGTH:
            why = f'namespace longer than {MAX_NAMESPACE_LENGTH} characters'
    if why:
        raise _refuse('node name', text, why)
    return name
