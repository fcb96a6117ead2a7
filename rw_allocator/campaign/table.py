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
The campaign table: one fixed schema, parts written as runs finish, one file at the end.

The schema is the spec's, decided before any run (a column that is empty in one part still
has its type, so every part reads as one table): ``run_id``, ``seed``, ``cell``, one column
per parameter (string, bool, int64, float64 or a list of float64 for vectors), the figures
(float64, null when a figure has no value), ``passed``, ``error`` (empty: none), ``wall_s``,
``cpu_s``, ``worker``.

``DIR/parts/part-NNNNNN.parquet`` holds the rows as they arrive (each written to a temporary
name and renamed, so a part is whole or absent); ``DIR/runs.parquet`` is every run exactly
once, sorted by ``run_id``.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Sequence, Set

import pyarrow as pa
import pyarrow.parquet as pq
from rw_allocator.campaign.spec import CampaignSpec, Dispersion, METRICS

#: Columns after the parameters and figures.
TRAILER = (('passed', pa.bool_()), ('error', pa.string()), ('wall_s', pa.float64()),
           ('cpu_s', pa.float64()), ('worker', pa.string()))

PARTS = 'parts'
TABLE = 'runs.parquet'


def _kind(values: Sequence[Any]) -> pa.DataType:
    if all(isinstance(v, bool) for v in values):
        return pa.bool_()
    if all(isinstance(v, int) and not isinstance(v, bool) for v in values):
        return pa.int64()
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
        return pa.float64()
    if all(isinstance(v, (tuple, list)) for v in values):
        inner = _kind([x for v in values for x in v])
        if pa.types.is_integer(inner):              # per-wheel numbers: one type, float
            inner = pa.float64()
        if not pa.types.is_list(inner):
            return pa.list_(inner)
    return pa.string()


def column_type(d: Dispersion) -> pa.DataType:
    """Return the column type of one parameter."""
    if d.kind in ('uniform', 'normal'):
        return pa.list_(pa.float64()) if d.per_wheel else pa.float64()
    if d.kind in ('integers', 'any_wheel'):
        return pa.int64()
    if d.kind == 'sphere':
        return pa.list_(pa.float64())
    return _kind(list(d.args))


def schema(spec: CampaignSpec) -> pa.Schema:
    """Return the table's schema for a campaign."""
    cols = [('run_id', pa.int64()), ('seed', pa.int64()), ('cell', pa.int64())]
    cols += [(d.name, column_type(d)) for d in spec.parameters]
    cols += [(m, pa.float64()) for m in METRICS]
    cols += list(TRAILER)
    return pa.schema(cols)


def _cell(value: Any, kind: pa.DataType) -> Any:
    if value is None:
        return None
    if pa.types.is_string(kind):
        return value if isinstance(value, str) else repr(value)
    if pa.types.is_list(kind):
        return [_cell(x, kind.value_type) for x in value]
    if pa.types.is_floating(kind):
        return float(value)
    return value


def to_table(rows: Iterable[Dict[str, Any]], sch: pa.Schema) -> pa.Table:
    """Return rows as a table of the schema (missing cells null)."""
    rows = list(rows)
    return pa.table({f.name: pa.array([_cell(r.get(f.name), f.type) for r in rows],
                                      type=f.type) for f in sch}, schema=sch)


class PartWriter:
    """Write rows to ``DIR/parts`` as they come, one part per flush."""

    def __init__(self, out: Path, sch: pa.Schema):
        self.dir = Path(out) / PARTS
        self.dir.mkdir(parents=True, exist_ok=True)
        self.schema = sch
        self.rows: List[Dict[str, Any]] = []
        taken = [int(p.stem.split('-')[1]) for p in self.dir.glob('part-*.parquet')]
        self.next = max(taken, default=-1) + 1

    def add(self, rows: Iterable[Dict[str, Any]]) -> None:
        """Keep rows for the next flush."""
        self.rows.extend(rows)

    def flush(self) -> None:
        """Write the rows kept as one part (nothing when there are none)."""
        if not self.rows:
            return
        path = self.dir / f'part-{self.next:06d}.parquet'
        tmp = path.with_suffix('.tmp')
        pq.write_table(to_table(self.rows, self.schema), tmp)
        os.replace(tmp, path)
        self.next += 1
        self.rows = []


def read_parts(out: Path, sch: pa.Schema, columns: Optional[List[str]] = None) -> pa.Table:
    """Return every row written to ``DIR/parts`` (an empty table when there is none)."""
    paths = sorted((Path(out) / PARTS).glob('part-*.parquet'))
    if not paths:
        empty = sch.empty_table()
        return empty if columns is None else empty.select(columns)
    return pa.concat_tables([pq.read_table(p, schema=sch, columns=columns) for p in paths])


def done_ids(out: Path, sch: pa.Schema) -> Set[int]:
    """Return the run ids already in ``DIR``."""
    return set(read_parts(out, sch, ['run_id']).column('run_id').to_pylist())


def consolidate(out: Path, sch: pa.Schema) -> pa.Table:
    """
    Write ``DIR/runs.parquet``: every run once (the first row of a run id), by run id.

    :return: the table written
    """
    table = read_parts(out, sch)
    ids = table.column('run_id').to_pylist()
    first: Dict[int, int] = {}
    for k, i in enumerate(ids):
        first.setdefault(i, k)
    keep = sorted(first.values(), key=lambda k: ids[k])
    table = table.take(pa.array(keep, type=pa.int64()))
    tmp = Path(out) / (TABLE + '.tmp')
    pq.write_table(table, tmp)
    os.replace(tmp, Path(out) / TABLE)
    return table


__all__ = ['PARTS', 'PartWriter', 'TABLE', 'column_type', 'consolidate', 'done_ids',
           'read_parts', 'schema', 'to_table']
