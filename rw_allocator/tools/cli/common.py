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

"""What every subcommand of ``rw-allocator`` shares: the name, exit codes, argument types."""

from __future__ import annotations

import argparse
import math
import sys

PROG = 'rw-allocator'

#: Exit status for an error in the arguments, the configuration or a bag.
EXIT_USAGE = 2

#: Exit status after Ctrl-C.
EXIT_INTERRUPTED = 130


class UsageError(Exception):
    """A configuration or argument error: reported on one line, exit status 2."""


def error(text: str) -> int:
    """
    Print a one-line error.

    :param text: what is wrong
    :return: :data:`EXIT_USAGE`
    """
    print(f'{PROG}: error: {text}', file=sys.stderr)
    return EXIT_USAGE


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
