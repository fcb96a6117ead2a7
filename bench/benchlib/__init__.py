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
Shared helpers of the bench/ scripts: command line, machine report, timing and tables.

The scripts in bench/ are benchmarks, not tests: they print tables of timings measured side by
side in one run and never fail on a timing. This package sits in a folder of its own so that
``make bench`` (which runs every ``bench/*.py``) does not run it as a script; the scripts find
it because Python puts the script's folder first on ``sys.path``.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from typing import Callable, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

#: Environment variables that change which BLAS kernel runs, or how many threads it uses.
BLAS_ENV = ('OPENBLAS_CORETYPE', 'OPENBLAS_L2_SIZE', 'OPENBLAS_NUM_THREADS', 'OMP_NUM_THREADS',
            'MKL_NUM_THREADS')


def parse_args(description: str, argv: Optional[Sequence[str]] = None,
               extra: Optional[Callable[[argparse.ArgumentParser], None]] = None
               ) -> argparse.Namespace:
    """
    Parse the options every bench script takes.

    :param description: the script's one-line description (``--help``)
    :param argv: arguments (default ``sys.argv[1:]``)
    :param extra: callback adding script-specific options to the parser
    :return: namespace with ``quick``, ``markdown``, ``seed`` and the extras
    """
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument('--quick', action='store_true',
                        help='fewer commands and repeats (CI smoke run; numbers are rough)')
    parser.add_argument('--markdown', action='store_true',
                        help='print the tables as Markdown (for the README)')
    parser.add_argument('--seed', type=int, default=20260,
                        help='seed of every random draw (default %(default)s)')
    if extra is not None:
        extra(parser)
    return parser.parse_args(argv)


# ---------------------------------------------------------------------- machine report
def _threadpoolctl_lines() -> Optional[List[str]]:
    try:
        import threadpoolctl
    except ImportError:
        return None
    lines = []
    for info in threadpoolctl.threadpool_info():
        lines.append('{}: {} {} ({}), threads {}, core {}'.format(
            info.get('user_api'), info.get('internal_api'), info.get('version'),
            os.path.basename(str(info.get('filepath', ''))), info.get('num_threads'),
            info.get('architecture')))
    return lines


def _loaded_libraries(word: str) -> List[str]:
    """Paths of the shared libraries mapped into this process whose file name has ``word``."""
    try:
        with open('/proc/self/maps', encoding='utf-8') as maps:
            paths = {line.split()[-1] for line in maps if line.rstrip().endswith('.so')
                     or '.so.' in line}
    except OSError:
        return []
    return sorted(p for p in paths if word in os.path.basename(p).lower())


def _openblas_lines() -> List[str]:
    """Ask a loaded OpenBLAS itself (what threadpoolctl does) for its config, core, threads."""
    lines = []
    for path in _loaded_libraries('openblas'):
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        found = {}
        for prefix in ('scipy_openblas_', 'openblas_', ''):
            for suffix in ('64_', '_64_', ''):
                for what in ('get_config', 'get_corename', 'get_num_threads'):
                    name = prefix + what + suffix
                    if what not in found and hasattr(lib, name):
                        found[what] = getattr(lib, name)
        if 'get_config' not in found:
            continue
        for what in ('get_config', 'get_corename'):
            if what in found:
                found[what].restype = ctypes.c_char_p
        config = found['get_config']().decode(errors='replace').strip()
        core = found['get_corename']().decode() if 'get_corename' in found else '?'
        threads = found['get_num_threads']() if 'get_num_threads' in found else '?'
        lines.append(f'{config} ({os.path.basename(path)}), threads {threads}, core {core}')
    return lines


def blas_lines() -> List[str]:
    """
    Describe the BLAS that numpy runs: library, version, kernel (core) and thread count.

    Uses threadpoolctl when it is installed, else asks a loaded OpenBLAS through ctypes, else
    falls back to numpy's build configuration (which cannot tell the kernel chosen at run time).

    :return: one line per BLAS library
    """
    lines = _threadpoolctl_lines()
    if lines:
        return ['threadpoolctl ' + line for line in lines]
    lines = _openblas_lines()
    if lines:
        return ['threadpoolctl not installed; OpenBLAS says: ' + line for line in lines]
    try:
        blas = np.show_config(mode='dicts')['Build Dependencies']['blas']
        return [f"numpy build: {blas.get('name')} {blas.get('version')} (run-time kernel "
                f'unknown: install threadpoolctl)']
    except (TypeError, KeyError, AttributeError):
        return ['BLAS: unknown']


def code_version() -> str:
    """
    Tell which code ran: the git commit of the checkout, and whether rw_allocator/ differs.

    :return: e.g. ``commit 53dc75d, rw_allocator/ clean`` (``unknown`` outside a git checkout)
    """
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        head = subprocess.run(['git', 'rev-parse', '--short', 'HEAD'], cwd=root, text=True,
                              capture_output=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(['git', 'status', '--porcelain', '-uno', '--', 'rw_allocator'],
                               cwd=root, text=True, capture_output=True, timeout=10,
                               check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return 'unknown (not a git checkout)'
    return f"commit {head}, rw_allocator/ {'has local changes' if dirty else 'clean'}"


def machine_report(title: str, settings: Dict[str, object]) -> List[str]:
    """
    Lines that say what ran where: versions, BLAS, BLAS environment, cores, load, settings.

    :param title: the benchmark's name
    :param settings: the benchmark's run settings (counts, repeats, seed), shown as given
    :return: lines, without trailing newlines
    """
    import scipy
    env = ', '.join(f'{k}={os.environ[k]}' for k in BLAS_ENV if k in os.environ) or 'none set'
    try:
        load = '{:.2f} {:.2f} {:.2f}'.format(*os.getloadavg())
    except OSError:
        load = '?'
    lines = [
        title,
        f'python {platform.python_version()} ({sys.executable}), numpy {np.__version__}, '
        f'scipy {scipy.__version__}, {platform.machine()}, {os.cpu_count()} cpus, '
        f'load average {load}',
    ]
    lines += ['BLAS: ' + line for line in blas_lines()]
    lines.append(f'BLAS environment: {env}')
    lines.append(f'code: {code_version()}')
    lines.append('settings: ' + ', '.join(f'{k}={v}' for k, v in settings.items()))
    return lines


def print_report(lines: Iterable[str], markdown: bool) -> None:
    """
    Print a machine report as plain lines, or as a Markdown list.

    :param lines: from :func:`machine_report`; the first is the title
    :param markdown: Markdown output
    """
    lines = list(lines)
    if markdown:
        print(f'### {lines[0]}\n')
        for line in lines[1:]:
            print(f'- {line}')
    else:
        print(lines[0])
        print('=' * len(lines[0]))
        for line in lines[1:]:
            print(line)
    print()


# ---------------------------------------------------------------------- timing
def time_calls(fn: Callable, args: Sequence, number: int = 1) -> float:
    """
    Call ``fn(a)`` for every ``a`` in ``args`` (timeit-style: gc off) and time the loop.

    :param fn: one-argument callable
    :param args: the arguments, one call each
    :param number: passes over ``args``
    :return: nanoseconds per call, loop overhead included
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter_ns()
        for _ in range(number):
            for a in args:
                fn(a)
        t1 = time.perf_counter_ns()
    finally:
        if enabled:
            gc.enable()
    return (t1 - t0) / (number * len(args))


def time_once(fn: Callable[[], object]) -> float:
    """
    Time one call of ``fn()`` with gc off.

    :param fn: zero-argument callable
    :return: seconds
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        t0 = time.perf_counter()
        fn()
        t1 = time.perf_counter()
    finally:
        if enabled:
            gc.enable()
    return t1 - t0


def median(values: Iterable[float]) -> float:
    """
    Return the median.

    :param values: numbers
    :return: their median
    """
    return float(statistics.median(list(values)))


# ---------------------------------------------------------------------- compiled prototypes
def compile_c(source: str, flags: Sequence[str] = ('-O3', '-march=native', '-ffp-contract=off')
              ) -> Tuple[Optional[ctypes.CDLL], str]:
    """
    Compile a C file of bench/benchlib into a temporary shared library and load it.

    Bench-only: the package itself needs no compiler. The library stays in a temporary
    directory for the life of the process.

    :param source: file name inside bench/benchlib
    :param flags: compiler flags (default: optimized for this CPU, no FMA contraction, so
        that the results round like numpy's)
    :return: (the loaded library or None, the compiler command or why it is missing)
    """
    cc = shutil.which('cc') or shutil.which('gcc')
    if cc is None:
        return None, 'no C compiler on PATH'
    src = os.path.join(os.path.dirname(os.path.abspath(__file__)), source)
    out = os.path.join(tempfile.mkdtemp(prefix='rw_bench_'), source.replace('.c', '.so'))
    cmd = [cc, *flags, '-shared', '-fPIC', src, '-o', out, '-lm']
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        return None, f'compile failed: {res.stderr.strip()[:200]}'
    return ctypes.CDLL(out), ' '.join(os.path.basename(c) if c == cc else c for c in cmd[:-4])


# ---------------------------------------------------------------------- tables
def fmt_int(x: float) -> str:
    """Format a number as an integer with thousands separators: ``1,234``."""
    return f'{x:,.0f}'


def fmt_ratio(x: float) -> str:
    """Format a ratio with about three significant digits: ``2.35x``, ``1,130x``."""
    if x >= 100:
        return f'{x:,.0f}x'
    if x >= 10:
        return f'{x:.1f}x'
    return f'{x:.2f}x'


def fmt_sci(x: float) -> str:
    """Format a small error: ``3.3e-16``."""
    return f'{x:.1e}'


def verdict(ok: bool) -> str:
    """Return ``PASS`` or ``MISS`` (informational; nothing fails on it)."""
    return 'PASS' if ok else 'MISS'


class Table:
    """A table printed as aligned text columns or as Markdown."""

    def __init__(self, title: str, headers: Sequence[str], notes: Sequence[str] = ()):
        """
        Start a table.

        :param title: printed above the table
        :param headers: column headers; numeric columns are right-aligned
        :param notes: lines printed under the table
        """
        self.title = title
        self.headers = list(headers)
        self.rows: List[List[str]] = []
        self.notes = list(notes)

    def add(self, *cells: object) -> None:
        """
        Append a row.

        :param cells: one value per column, already formatted (or anything ``str`` accepts)
        """
        if len(cells) != len(self.headers):
            raise ValueError(f'row must have {len(self.headers)} cells, got {len(cells)}')
        self.rows.append([str(c) for c in cells])

    def render(self, markdown: bool = False) -> str:
        """
        Return the table as text.

        :param markdown: Markdown pipe table instead of aligned columns
        :return: the table, title and notes included
        """
        right = [all(_numeric(r[k]) for r in self.rows) and bool(self.rows)
                 for k in range(len(self.headers))]
        out = []
        if markdown:
            def md_row(cells):
                return '| ' + ' | '.join(c.replace('|', '\\|') for c in cells) + ' |'
            out.append(f'**{self.title}**\n')
            out.append(md_row(self.headers))
            out.append('|' + '|'.join('---:' if r else '---' for r in right) + '|')
            out.extend(md_row(row) for row in self.rows)
            if self.notes:
                # the notes are split into lines for the terminal only: one paragraph here
                out.append('')
                out.append(' '.join(self.notes))
        else:
            width = [max([len(h)] + [len(r[k]) for r in self.rows])
                     for k, h in enumerate(self.headers)]

            def line(cells):
                return '  '.join(c.rjust(w) if r else c.ljust(w)
                                 for c, w, r in zip(cells, width, right)).rstrip()
            out.append(self.title)
            out.append(line(self.headers))
            out.append('  '.join('-' * w for w in width))
            out.extend(line(row) for row in self.rows)
            out.extend(self.notes)
        return '\n'.join(out) + '\n'

    def show(self, markdown: bool = False) -> None:
        """
        Print the table and a blank line.

        :param markdown: Markdown pipe table
        """
        print(self.render(markdown), flush=True)


def _numeric(cell: str) -> bool:
    s = cell.replace(',', '').rstrip('x%').strip()
    if s in ('', '-', 'n/a'):
        return True
    try:
        float(s)
    except ValueError:
        return False
    return True


def unit_vectors(count: int, rng: np.random.Generator) -> np.ndarray:
    """
    Draw directions uniformly on the unit sphere.

    :param count: number of vectors
    :param rng: random generator
    :return: (count, 3)
    """
    v = rng.standard_normal((count, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def ros_env(domain: int) -> Dict[str, str]:
    """
    Return this process's environment for a child that starts DDS: loopback only, own domain.

    :param domain: ROS_DOMAIN_ID of the child
    :return: a copy of ``os.environ`` with ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_DOMAIN_ID set
    """
    env = dict(os.environ)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['ROS_DOMAIN_ID'] = str(domain)
    return env
