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
The generated tables of the docs pages, written from the code.

``docs/parameters.md`` holds the parameter table of :mod:`rw_allocator.config.table` and
``docs/status.md`` the status-field table of :mod:`rw_allocator.runtime.status`, each between
the markers :data:`BEGIN` and :data:`END`. ``python -m rw_allocator.tools.doc_tables`` rewrites
them in place; ``--check`` only says whether they are current (exit 1 when not). The unit tests
keep the pages equal to the code.
"""

from __future__ import annotations

import argparse
from pathlib import Path
import sys
from typing import Callable, Dict, List, Optional, Sequence

from rw_allocator.config.table import parameter_table_markdown
from rw_allocator.runtime.status import status_table_markdown

#: The source tree's docs directory.
DOCS = Path(__file__).resolve().parents[2] / 'docs'

#: The line before a generated table.
BEGIN = '<!-- generated from the code: python -m rw_allocator.tools.doc_tables -->'

#: The line after it.
END = '<!-- end of the generated table -->'

#: Each page (relative to the docs directory) and the function that renders its table.
TABLES: Dict[str, Callable[[], str]] = {
    'parameters.md': parameter_table_markdown,
    'status.md': status_table_markdown,
}


def generated_table(text: str) -> str:
    """
    Return the generated table of a page's text (what lies between the markers).

    :param text: the page
    :return: the table, ending in a newline
    :raises ValueError: when the page does not have the two markers once each, in order
    """
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ValueError(f'the page must hold {BEGIN!r} and {END!r} once each, in order')
    return text[text.index(BEGIN) + len(BEGIN):text.index(END)].strip('\n') + '\n'


def with_table(text: str, table: str) -> str:
    """
    Return a page's text with its generated table replaced.

    :param text: the page
    :param table: the new table (ends in a newline)
    :return: the page
    :raises ValueError: as :func:`generated_table`
    """
    generated_table(text)
    head, rest = text.split(BEGIN)
    return head + BEGIN + '\n' + table + END + rest.split(END, 1)[1]


def update(docs: Path = DOCS, check: bool = False) -> List[Path]:
    """
    Write (or check) every generated table.

    :param docs: the docs directory
    :param check: only compare, do not write
    :return: the pages whose table was not current (written unless ``check``)
    """
    stale = []
    for name, render in TABLES.items():
        path = docs / name
        text = path.read_text(encoding='utf-8')
        new = with_table(text, render())
        if new != text:
            stale.append(path)
            if not check:
                path.write_text(new, encoding='utf-8')
    return stale


def main(argv: Optional[Sequence[str]] = None) -> int:
    """
    Rewrite the generated tables of the docs pages (``--check``: only compare).

    :param argv: command-line arguments (default ``sys.argv[1:]``)
    :return: 0, or 1 with ``--check`` when a table is not current
    """
    parser = argparse.ArgumentParser(prog='python -m rw_allocator.tools.doc_tables',
                                     description=__doc__.strip().splitlines()[0])
    parser.add_argument('--check', action='store_true',
                        help='only say whether the tables are current (exit 1 when not)')
    parser.add_argument('--docs', type=Path, default=DOCS, help=f'docs directory ({DOCS})')
    args = parser.parse_args(argv)
    stale = update(args.docs, args.check)
    for path in stale:
        print(f'{path}: {"not current" if args.check else "written"}')
    return 1 if (stale and args.check) else 0


if __name__ == '__main__':
    sys.exit(main())
