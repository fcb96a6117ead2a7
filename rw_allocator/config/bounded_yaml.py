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
YAML from a stranger, read within bounds: no aliases, bounded size, depth and node count.

A YAML text costs what its author wants it to: a 1.5 kB document of nested aliases (a
"billion laughs") expands to gigabytes, and a long flat one is as slow as it is long.
:func:`load_bounded` refuses such a text before it is built: the events of the document are
walked first (libyaml when PyYAML has it), and the first anchor, alias, node past
``max_nodes`` or nesting past ``max_depth`` stops the walk, so a refusal costs no more than
the bound. :func:`read_bounded` reads a file the same way: a regular file, at most
``max_bytes``, so that ``/dev/zero`` or a FIFO is refused at once. Every refusal is a
:class:`YamlBoundsError` (a ``ValueError``) whose message is one line.
"""

from __future__ import annotations

from dataclasses import dataclass
import os
from pathlib import Path
import stat
from typing import Any, Union

import yaml

_SafeLoader = getattr(yaml, 'CSafeLoader', yaml.SafeLoader)

#: Events that open a node that holds others.
_OPEN = (yaml.MappingStartEvent, yaml.SequenceStartEvent)
_CLOSE = (yaml.MappingEndEvent, yaml.SequenceEndEvent)
_NODE = (yaml.ScalarEvent, yaml.MappingStartEvent, yaml.SequenceStartEvent)


class YamlBoundsError(ValueError):
    """A YAML text or file refused: too large, too deep, aliased, or not YAML (one line)."""


@dataclass(frozen=True)
class YamlBounds:
    """How much YAML a reader takes."""

    max_bytes: int = 1 << 20        #: longest text [bytes]
    max_depth: int = 32             #: deepest nesting of mappings and sequences
    max_nodes: int = 100_000        #: most scalars, mappings and sequences in the document


class YamlSyntaxError(YamlBoundsError):
    """A text that is not YAML; ``detail`` says where and why (``'syntax error at line 2'``)."""

    def __init__(self, what: str, detail: str):
        """
        Say what is not YAML.

        :param what: what it is (a file name, ``'~/config'``)
        :param detail: where and why, on one line
        """
        self.detail = detail
        super().__init__(f'{what}: YAML {detail}')


def _one_line(text: object) -> str:
    """Join a message onto one line."""
    return ' '.join(str(text).split())


def _syntax_error(what: str, exc: yaml.YAMLError) -> YamlSyntaxError:
    """Say on one line where and why a text is not YAML."""
    if isinstance(exc, yaml.MarkedYAMLError):
        mark = exc.problem_mark or exc.context_mark
        where = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        why = exc.problem or exc.context or 'syntax error'
        return YamlSyntaxError(what, f'syntax error{where}: {_one_line(why)}')
    return YamlSyntaxError(what, f'error: {_one_line(exc)}')


def check_bounds(text: str, what: str, bounds: YamlBounds = YamlBounds()) -> None:
    """
    Refuse a YAML text beyond the bounds, before anything of it is built.

    :param text: the YAML text
    :param what: what it is, for the message (a file name, ``'~/config'``)
    :param bounds: the bounds
    :raises YamlBoundsError: longer than ``max_bytes``, an anchor or an alias, nested deeper
        than ``max_depth``, more than ``max_nodes`` nodes, or a syntax error (line, column)
    """
    size = len(text.encode('utf-8', 'surrogatepass'))
    if size > bounds.max_bytes:
        raise YamlBoundsError(f'{what}: {size} bytes of YAML, at most {bounds.max_bytes} '
                              f'are read')
    depth = nodes = 0
    try:
        for event in yaml.parse(text, Loader=_SafeLoader):
            if isinstance(event, yaml.AliasEvent) or getattr(event, 'anchor', None):
                name = getattr(event, 'anchor', None)
                mark = event.start_mark
                raise YamlBoundsError(
                    f'{what}: YAML anchors and aliases are refused (&{name} / *{name} at '
                    f'line {mark.line + 1})' if name else f'{what}: YAML aliases are refused')
            if isinstance(event, _NODE):
                nodes += 1
                if nodes > bounds.max_nodes:
                    raise YamlBoundsError(f'{what}: more than {bounds.max_nodes} YAML nodes '
                                          f'(line {event.start_mark.line + 1})')
            if isinstance(event, _OPEN):
                depth += 1
                if depth > bounds.max_depth:
                    raise YamlBoundsError(f'{what}: YAML nested deeper than '
                                          f'{bounds.max_depth} levels (line '
                                          f'{event.start_mark.line + 1})')
            elif isinstance(event, _CLOSE):
                depth -= 1
    except yaml.YAMLError as exc:
        raise _syntax_error(what, exc) from None


def load_bounded(text: str, what: str, bounds: YamlBounds = YamlBounds()) -> Any:
    """
    Parse a YAML text (safe types only) that stays within the bounds.

    :param text: the YAML text
    :param what: what it is, for the message
    :param bounds: the bounds
    :return: the document
    :raises YamlBoundsError: as :func:`check_bounds`
    """
    check_bounds(text, what, bounds)
    try:
        return yaml.load(text, Loader=_SafeLoader)
    except yaml.YAMLError as exc:
        raise _syntax_error(what, exc) from None
    except (ValueError, OverflowError) as exc:      # e.g. an integer of 5,000 digits
        raise YamlBoundsError(f'{what}: a YAML value cannot be read: {_one_line(exc)}') from None


def read_bounded(path: Union[str, os.PathLike], bounds: YamlBounds = YamlBounds(),
                 what: str = 'file') -> str:
    """
    Read a text file that is a regular file of at most ``max_bytes`` (UTF-8).

    :param path: the file
    :param bounds: the bounds (``max_bytes``)
    :param what: what it is, for the message (``'parameter file'``)
    :return: its text
    :raises YamlBoundsError: missing, not a regular file (a device, a FIFO, a directory),
        larger than ``max_bytes``, unreadable or not UTF-8
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | getattr(os, 'O_NONBLOCK', 0))
    except FileNotFoundError:
        raise YamlBoundsError(f'{what} not found: {p}') from None
    except OSError as exc:
        raise YamlBoundsError(f'cannot read {what} {p}: {_one_line(exc.strerror)}') from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise YamlBoundsError(f'{what} {p} is not a regular file')
        if info.st_size > bounds.max_bytes:
            raise YamlBoundsError(f'{what} {p} has {info.st_size} bytes, at most '
                                  f'{bounds.max_bytes} are read')
        with os.fdopen(fd, 'rb', closefd=False) as f:
            data = f.read(bounds.max_bytes + 1)
    except OSError as exc:
        raise YamlBoundsError(f'cannot read {what} {p}: {_one_line(exc)}') from None
    finally:
        os.close(fd)
    if len(data) > bounds.max_bytes:                    # grew while read
        raise YamlBoundsError(f'{what} {p} has more than {bounds.max_bytes} bytes')
    try:
        return data.decode('utf-8')
    except UnicodeDecodeError as exc:
        raise YamlBoundsError(f'cannot read {what} {p}: not UTF-8 (byte {exc.start})') from None
