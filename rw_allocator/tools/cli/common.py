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
What every subcommand of ``rw-allocator`` shares: the name, exit codes, errors, argument types.

A subcommand handler returns an exit status or raises :class:`UsageError`, which
:func:`rw_allocator.tools.cli.main.main` prints as one line, ``rw-allocator: error: ...``,
exiting with :data:`EXIT_USAGE`.
"""

from __future__ import annotations

import argparse
import math
import sys
from typing import List, Optional, Sequence

import numpy as np
from rw_allocator.config.config import AllocatorConfig
from rw_allocator.config.params_file import DEFAULT_NODE, load_config
from rw_allocator.tools.cli.names import node_name

PROG = 'rw-allocator'

#: Exit status for an error in the arguments, the configuration or a bag.
EXIT_USAGE = 2

#: Exit status when the node answered but refused (a parameter change, a transition).
EXIT_REFUSED = 1

#: Exit status of ``replay --compare`` when the replay does not reproduce the recording.
EXIT_DIFFERS = 1

#: Exit status after Ctrl-C.
EXIT_INTERRUPTED = 130

#: The longest wait any option takes [s] (a day).
MAX_WAIT_S = 86_400.0

#: Unit of the W-space vectors of each envelope kind.
UNITS = {'momentum': 'N m s', 'torque': 'N m'}


class UsageError(Exception):
    """A configuration or argument error: reported on one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors raise :class:`UsageError` instead of exiting."""

    def error(self, message: str):
        """
        Raise :class:`UsageError`; argparse would print the usage and exit.

        :param message: what argparse found wrong
        :raises UsageError: always
        """
        raise UsageError(message)


def error(text: str) -> int:
    """
    Print a one-line error.

    :param text: what is wrong
    :return: :data:`EXIT_USAGE`
    """
    print(f'{PROG}: error: {text}', file=sys.stderr)
    return EXIT_USAGE


def refused(node: str, reason: str) -> int:
    """
    Print the one line of a node's refusal, ``rw-allocator: refused by NODE: REASON``.

    :param node: the node's fully qualified name
    :param reason: its reason, verbatim
    :return: :data:`EXIT_REFUSED`
    """
    print(f'{PROG}: refused by {node}: {reason}', file=sys.stderr)
    return EXIT_REFUSED


def warn(text: str) -> None:
    """
    Print a one-line warning on stderr, ``rw-allocator: warning: ...``.

    :param text: what is wrong
    """
    print(f'{PROG}: warning: {text}', file=sys.stderr, flush=True)


def info(command: str, text: str) -> None:
    """
    Print a progress line of a subcommand on stdout, ``rw-allocator COMMAND: ...``.

    :param command: the subcommand, e.g. ``'play'``
    :param text: the message
    """
    print(f'{PROG} {command}: {text}', flush=True)


def add_node_argument(parser: argparse.ArgumentParser) -> None:
    """
    Add ``--node NAME``: whose sections of a parameter file to read (as rcl would).

    :param parser: the subcommand's parser (it sets ``args.node``, None by default)
    """
    parser.add_argument('--node', metavar='NAME', default=None, type=node_name,
                        help='fully qualified name of the node whose sections of the '
                             'parameter file apply, by the rules rcl applies (default: the '
                             "file's one section that names a node, e.g. /sc1/allocator_node, "
                             f'else {DEFAULT_NODE})')


def load(path: str, node: Optional[str] = None) -> AllocatorConfig:
    """
    Read a ROS 2 parameter file of the node.

    :param path: the file
    :param node: fully qualified node name whose sections apply (``--node``); None: the
        file's own node (:func:`~rw_allocator.config.params_file.default_node_name`)
    :return: the configuration
    :raises UsageError: the file is missing or its configuration is invalid (every reason)
    """
    try:
        return load_config(path, node)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def as_list(values: np.ndarray) -> List[float]:
    """
    Convert an array into a flat list of floats for JSON (no ``-0.0``).

    :param values: any array
    :return: its elements, flattened
    """
    return [float(x) + 0.0 for x in np.ravel(values)]


def fmt_num(x: float, fmt: str) -> str:
    """
    Format a number, never as a negative zero (``'-0.0000'``).

    :param x: the number
    :param fmt: a format spec, e.g. ``'+.4f'``
    :return: the text
    """
    text = format(float(x), fmt)
    return format(0.0, fmt) if float(text) == 0.0 else text


def fmt_vec(values: Sequence[float], fmt: str = '+.4f') -> str:
    """
    Format a vector as ``[a b c]``.

    :param values: the elements
    :param fmt: a format spec for each
    :return: the text
    """
    return '[' + ' '.join(fmt_num(x, fmt) for x in np.ravel(values)) + ']'


def finite(text: str) -> float:
    """
    Parse a finite number (an argparse type).

    :param text: the argument
    :return: the number
    :raises argparse.ArgumentTypeError: for anything else
    """
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not a number: {text!r}') from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f'must be finite, got {text!r}')
    return x


def positive(text: str) -> float:
    """
    Parse a finite number > 0 (an argparse type).

    :param text: the argument
    :return: the number
    """
    x = finite(text)
    if not x > 0:
        raise argparse.ArgumentTypeError(f'must be a finite number > 0, got {text!r}')
    return x


def non_negative(text: str) -> float:
    """
    Parse a finite number >= 0 (an argparse type).

    :param text: the argument
    :return: the number
    """
    x = finite(text)
    if not x >= 0:
        raise argparse.ArgumentTypeError(f'must be a finite number >= 0, got {text!r}')
    return x


def within(option: str, value: float, low: float, high: float) -> float:
    """
    Refuse a parsed value outside [low, high] (a bound beyond the argparse type's).

    :param option: the option, e.g. ``'--rate'``
    :param value: its value
    :param low: the smallest value accepted
    :param high: the largest value accepted
    :return: the value
    :raises UsageError: outside the range, naming it
    """
    if not low <= value <= high:
        raise UsageError(f'{option} must be in [{low:g}, {high:g}], got {value:g}')
    return value


def unit_interval(text: str) -> float:
    """
    Parse a number in [0, 1] (an argparse type, e.g. a blend factor).

    :param text: the argument
    :return: the number
    """
    x = finite(text)
    if not 0.0 <= x <= 1.0:
        raise argparse.ArgumentTypeError(f'must be in [0, 1], got {text!r}')
    return x
