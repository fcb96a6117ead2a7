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
Run a campaign on Dask: an embedded local cluster by default, an existing one by address.

:func:`run_campaign` sends the runs in batches (tasks) to the workers, writes the rows of
each batch to a parquet part as it comes back, and at the end writes ``DIR/runs.parquet``,
``DIR/summary.md`` and the plots. What it relies on:

* Determinism: a task carries run ids, never drawn values; a worker draws run ``i`` from
  ``(seed, i)`` (:meth:`CampaignSpec.run`), so the table does not depend on the cluster.
* Faults: a worker that dies (``kill -9``) loses nothing: Dask runs its tasks again
  elsewhere; a batch whose task keeps killing workers (``KilledWorker``) is sent again run by
  run, and a run that still kills its worker is a row with that error.
* Resume: ``DIR/campaign.json`` names the campaign (its file, base parameters and seed);
  ``resume=True`` runs only the run ids not yet in ``DIR/parts``.
* A watchdog: with no worker left and no batch finished for ``stall_timeout_s``, the
  campaign ends with :class:`CampaignStalled` (its rows so far kept for ``resume``).
* Ctrl-C: the batches in flight are cancelled, the rows so far written, the cluster
  stopped; ``resume`` completes the table.
"""

from __future__ import annotations

from dataclasses import dataclass
import json
import math
import os
from pathlib import Path
import sys
import time
from typing import Any, Dict, List, Optional, Sequence, TextIO

from rw_allocator.campaign import table as tables
from rw_allocator.campaign.execute import error_row, run_batch
from rw_allocator.campaign.spec import CampaignSpec, spec_from_dict

#: The file that names the campaign a directory holds.
MANIFEST = 'campaign.json'

#: Environment of the workers the local cluster starts: one BLAS thread each.
WORKER_ENV = {'OMP_NUM_THREADS': '1', 'OPENBLAS_NUM_THREADS': '1', 'MKL_NUM_THREADS': '1'}


class CampaignError(RuntimeError):
    """A campaign that cannot start or cannot go on (one line)."""


class CampaignStalled(CampaignError):
    """No worker left and no progress for the watchdog's time."""


@dataclass
class CampaignResult:
    """What a campaign wrote and what it found."""

    out: Path                 #: the output directory
    table: Any                #: the runs (a pyarrow Table; :meth:`frame` for pandas)
    runs: int                 #: rows in the table (every run once)
    ran: int                  #: runs simulated by this call (not those resumed)
    errors: int               #: rows with an error
    passed: int               #: rows that met every requirement
    wall_s: float             #: wall time of this call [s]
    workers: int              #: workers the cluster had at the start
    files: List[Path]         #: runs.parquet, summary.md and the plots

    def frame(self):
        """Return the table as a pandas DataFrame."""
        return self.table.to_pandas()


def manifest(spec: CampaignSpec) -> Dict[str, Any]:
    """Return what names a campaign (its file, its base parameters, its size)."""
    return {'campaign': spec.name, 'source': spec.source, 'base': spec.base,
            'seed': spec.seed, 'runs_per_cell': spec.runs_per_cell,
            'total_runs': spec.total_runs}


def spec_of_dir(out: Path) -> CampaignSpec:
    """
    Return the campaign a directory holds (from its ``campaign.json``).

    :raises CampaignError: no campaign there, or one that cannot be read
    """
    path = Path(out) / MANIFEST
    try:
        doc = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError) as exc:
        raise CampaignError(f'{out}: not a campaign directory ({path.name}: '
                            f'{" ".join(str(exc).split())})') from None
    source = dict(doc['source'], seed=doc['seed'], runs=doc['runs_per_cell'])
    return spec_from_dict(source, origin=str(path), base=doc['base'], check_runs=0)


def _prepare(spec: CampaignSpec, out: Path, resume: bool) -> None:
    """Create DIR with its manifest, or check that it holds this campaign."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / MANIFEST
    mine = json.loads(json.dumps(manifest(spec)))
    if path.exists():
        theirs = json.loads(path.read_text(encoding='utf-8'))
        # in order: the file's order of its parameters is the order of each run's draws
        if json.dumps(theirs) != json.dumps(mine):
            raise CampaignError(f'{out} holds another campaign ({theirs.get("campaign")!r}, '
                                f'seed {theirs.get("seed")}, {theirs.get("total_runs")} runs): '
                                f'choose another --out')
        if not resume and any((out / tables.PARTS).glob('part-*.parquet')):
            raise CampaignError(f'{out} holds runs of this campaign already: --resume '
                                f'completes it, or choose another --out')
        return
    tmp = path.with_suffix('.tmp')
    tmp.write_text(json.dumps(mine, indent=1) + '\n', encoding='utf-8')
    os.replace(tmp, path)


def batches(ids: Sequence[int], size: int) -> List[List[int]]:
    """Split run ids into batches of ``size`` (the last one shorter)."""
    return [list(ids[k:k + size]) for k in range(0, len(ids), size)]


def batch_size(spec: CampaignSpec, todo: int, workers: int) -> int:
    """
    Choose the runs per task: the spec's, else about 8 tasks per worker, 1 to 20 runs.

    A batch amortizes Dask's ~5 ms per task over its runs; short enough that the rows stream
    into the table and a lost worker costs little to run again.
    """
    if spec.batch_size:
        return int(spec.batch_size)
    return max(1, min(20, todo // max(1, 8 * workers)))


class _Progress:
    """Runs done, failed, runs/s and the time left, on one line of stderr."""

    def __init__(self, total: int, already: int, stream: Optional[TextIO]):
        self.total, self.already, self.stream = total, already, stream
        self.done = self.failed = 0
        self.start = self.last = time.monotonic()
        self.tty = bool(stream is not None and getattr(stream, 'isatty', lambda: False)())

    def add(self, rows: Sequence[Dict[str, Any]]) -> None:
        self.done += len(rows)
        self.failed += sum(1 for r in rows if r.get('error'))
        now = time.monotonic()
        if self.stream is not None and (now - self.last >= (0.5 if self.tty else 10.0)
                                        or self.already + self.done == self.total):
            self.last = now
            self.show(now)

    def show(self, now: float) -> None:
        rate = self.done / max(now - self.start, 1e-9)
        left = self.total - self.already - self.done
        eta = left / rate if rate > 0 else math.inf
        text = (f'runs {self.already + self.done}/{self.total}, {self.failed} failed, '
                f'{rate:.2f} runs/s, ETA {_duration(eta)}')
        end = '\r' if self.tty and left else '\n'
        self.stream.write(text + end)
        self.stream.flush()


def _duration(s: float) -> str:
    if not math.isfinite(s):
        return '?'
    m, sec = divmod(int(round(s)), 60)
    h, m = divmod(m, 60)
    return f'{h}h{m:02d}m' if h else f'{m}m{sec:02d}s'


def local_cluster(workers: Optional[int] = None, dashboard: bool = True):
    """
    Start an embedded Dask cluster on loopback: processes with one thread and one BLAS thread.

    :param workers: worker processes (default: the machine's cores)
    :param dashboard: serve the dashboard on a free loopback port (it needs bokeh)
    :return: the ``distributed.LocalCluster``
    """
    import multiprocessing
    if multiprocessing.current_process().name != 'MainProcess':
        raise CampaignError('a local cluster started while a worker process imports the '
                            'script: start the campaign under if __name__ == "__main__":')
    from distributed import LocalCluster
    import dask
    n = workers or os.cpu_count() or 1
    with dask.config.set({'distributed.nanny.pre-spawn-environ': {
            'MALLOC_TRIM_THRESHOLD_': 65536, **WORKER_ENV}}):
        return LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                            host='127.0.0.1',
                            dashboard_address='127.0.0.1:0' if dashboard else None,
                            silence_logs=40)


def run_campaign(spec: CampaignSpec, client=None, *, out, workers: Optional[int] = None,
                 scheduler: Optional[str] = None, resume: bool = False,
                 progress: Optional[TextIO] = sys.stderr, stall_timeout_s: float = 120.0,
                 flush_s: float = 5.0, report: bool = True) -> CampaignResult:
    """
    Run every run of a campaign (those not yet in ``out`` with ``resume``) and write its table.

    :param spec: the campaign (:func:`~rw_allocator.campaign.spec.load_spec`)
    :param client: a ``distributed.Client`` to use (None: ``scheduler`` or a local cluster)
    :param out: the output directory
    :param workers: worker processes of the local cluster (default: the cores)
    :param scheduler: address of an existing scheduler (``tcp://host:8786``): nothing started
    :param resume: run only the runs not yet in ``out``
    :param progress: where the progress line goes (None: nowhere)
    :param stall_timeout_s: the watchdog: no worker and no progress this long ends it [s]
    :param flush_s: rows are written to a part at least this often [s]
    :param report: write ``summary.md`` and the plots
    :return: the result
    :raises CampaignError: the directory holds another campaign, the cluster cannot be
        reached, or the watchdog ended it
    """
    from distributed import as_completed, Client
    from distributed.scheduler import KilledWorker

    start = time.monotonic()
    out = Path(out)
    _prepare(spec, out, resume)
    sch = tables.schema(spec)
    done = tables.done_ids(out, sch) if resume else set()
    todo = [i for i in range(spec.total_runs) if i not in done]
    writer = tables.PartWriter(out, sch)
    cluster = None
    own_client = client is None
    try:
        if client is None:
            if scheduler:
                try:
                    client = Client(scheduler, timeout=30)
                except (OSError, TimeoutError) as exc:
                    raise CampaignError(f'cannot reach the scheduler {scheduler}: '
                                        f'{" ".join(str(exc).split())}') from None
            else:
                cluster = local_cluster(workers)
                client = Client(cluster)
        n_workers = len(client.scheduler_info()['workers'])
        if progress is not None:
            where = scheduler or (cluster and 'local cluster') or 'the given client'
            progress.write(f'campaign {spec.name}: {len(todo)} of {spec.total_runs} runs to '
                           f'go on {n_workers} worker(s) ({where}); '
                           f'{_dashboard(client)}\n')
        bar = _Progress(spec.total_runs, spec.total_runs - len(todo), progress)
        size = batch_size(spec, len(todo), max(1, n_workers))
        source, base = spec.source, spec.base
        pending: Dict[Any, List[int]] = {}     # future key -> its run ids
        ac = as_completed()
        for ids in batches(todo, size):
            f = client.submit(run_batch, source, base, ids, pure=False)
            pending[f.key] = ids
            ac.add(f)
        last_progress = last_flush = time.monotonic()
        while not ac.is_empty():
            ready = ac.next_batch(block=False) if ac.has_ready() else []
            now = time.monotonic()
            if now - last_flush >= flush_s:
                writer.flush()
                last_flush = now
            if not ready:
                if now - last_progress > stall_timeout_s and not client.scheduler_info()[
                        'workers']:
                    raise CampaignStalled(
                        f'no worker left and no run finished for {stall_timeout_s:g} s '
                        f'({bar.done} runs done; --resume goes on from them)')
                time.sleep(0.05)
                continue
            for f in ready:
                ids = pending.pop(f.key)
                try:
                    rows = f.result()
                except KilledWorker as exc:
                    if len(ids) > 1:          # find the run that kills: one task per run
                        for i in ids:
                            g = client.submit(run_batch, source, base, [i], pure=False)
                            pending[g.key] = [i]
                            ac.add(g)
                        continue
                    why = (f'KilledWorker: the run killed every worker it ran on '
                           f'({exc.allowed_failures + 1} tries)')
                    rows = [error_row(spec.run(int(i)), why) for i in ids]
                except Exception as exc:    # noqa: B902 - a batch that no row can hold
                    raise CampaignError(
                        f'runs {ids[0]}..{ids[-1]}: {type(exc).__name__}: {exc} (the runs '
                        f'so far are kept; --resume goes on from them)') from exc
                f.release()
                writer.add(rows)
                bar.add(rows)
                last_progress = time.monotonic()
    finally:
        writer.flush()
        if own_client and client is not None:
            try:
                client.close()
            except Exception:       # noqa: B902 - closing a client that is gone
                pass
        if cluster is not None:
            try:
                cluster.close()
            except Exception:       # noqa: B902 - closing a cluster that is gone
                pass
    table = tables.consolidate(out, sch)
    files = [out / tables.TABLE]
    if report:
        from rw_allocator.campaign.report import write_report
        files += write_report(spec, table, out)
    errors = sum(1 for e in table.column('error').to_pylist() if e)
    passed = sum(1 for p in table.column('passed').to_pylist() if p)
    return CampaignResult(out=out, table=table, runs=table.num_rows, ran=bar.done,
                          errors=errors, passed=passed, wall_s=time.monotonic() - start,
                          workers=n_workers, files=files)


def _dashboard(client) -> str:
    """Say where the dashboard is (it needs bokeh)."""
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return 'dashboard: none (bokeh is not installed)'
    return f'dashboard: {client.dashboard_link}'


__all__ = ['CampaignError', 'CampaignResult', 'CampaignStalled', 'MANIFEST', 'WORKER_ENV',
           'batch_size', 'batches', 'local_cluster', 'manifest', 'run_campaign',
           'spec_of_dir']
