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
Is a bag whole? CRCs of mcap files, per-topic counts and checksums of what was read.

What protects a bag, by storage:

* **mcap**: the format has CRC-32s of each chunk's records, of the whole data section and of
  the summary. rosbags 0.11.9 writes all three as 0 ("not computed"), so :func:`seal_mcap`
  computes them in place after rosbags closes the file (rosbags writes uncompressed
  chunks; nothing moves). :func:`check_mcap` validates them and reads the summary's
  Statistics record (messages per channel). A chunk CRC of 0 (another writer) is reported as
  unchecked, not as an error.
* **sqlite3**: the format has no CRC. The protection is the per-topic message count of
  ``metadata.yaml`` (a deleted row, a storage error mid-file) and, for bags this package
  wrote, :data:`DIGEST_KEY` in its ``custom_data``: per topic, the sum of the CRC-32s of the
  messages' bytes (order-independent), which also catches a changed blob.

:class:`Tally` counts (and sums the CRC-32s of) the messages as they are read;
:func:`audit` compares a tally with everything the bag says about itself and returns the
problems, each on one line. The reader of a bag (``replay``) and the writer of one
(:class:`~rw_allocator.bag.storage.BagWriter`, which re-reads what it wrote) both use it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import mmap
import os
from pathlib import Path
import struct
from typing import Any, Dict, List, Optional, Tuple
import zlib

from rw_allocator.config.bounded_yaml import load_bounded, read_bounded, YamlBounds

#: The magic bytes that open and close an mcap file.
MCAP_MAGIC = b'\x89MCAP0\r\n'

#: ``custom_data`` key of the per-topic checksums: JSON {topic: sum of CRC-32s mod 2**32}.
DIGEST_KEY = 'rw_allocator.message_crc32_sum'

_OP_FOOTER, _OP_CHANNEL, _OP_CHUNK, _OP_STATISTICS, _OP_DATA_END = 0x02, 0x04, 0x06, 0x0B, 0x0F
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4             # opcode, length, summary_start, offset_start, crc
_MAX_PROBLEMS = 3                           # problems of one kind named in full


class McapFormatError(ValueError):
    """The bytes of an mcap file do not parse as mcap records (it is damaged or truncated)."""


# ---------------------------------------------------------------------- mcap records
def _records(buf, start: int, end: int):
    """Yield (opcode, body start, body end) of the records in ``buf[start:end]``."""
    pos = start
    while pos < end:
        if pos + 9 > end:
            raise McapFormatError(f'record header cut off at byte {pos}')
        op = buf[pos]
        (length,) = struct.unpack_from('<Q', buf, pos + 1)
        body = pos + 9
        if length > end - body:
            raise McapFormatError(f'record 0x{op:02x} at byte {pos} claims {length} bytes, '
                                  f'only {end - body} are left')
        yield op, body, body + length
        pos = body + length


def _string(buf, pos: int, end: int) -> Tuple[str, int]:
    """Read an mcap string (u32 length, UTF-8) at ``pos``; return it and the next offset."""
    (n,) = struct.unpack_from('<I', buf, pos)
    if pos + 4 + n > end:
        raise McapFormatError(f'string at byte {pos} runs past its record')
    return bytes(buf[pos + 4:pos + 4 + n]).decode('utf-8', 'replace'), pos + 4 + n


def _chunk_data(buf, body: int, end: int) -> Tuple[int, str, int, int]:
    """Return (CRC offset, compression, records start, records length) of a chunk record."""
    if end - body < 40:
        raise McapFormatError(f'chunk record at byte {body - 9} is too short')
    compression, pos = _string(buf, body + 28, end)
    (size,) = struct.unpack_from('<Q', buf, pos)
    if pos + 8 + size > end:
        raise McapFormatError(f'chunk at byte {body - 9} claims more data than it holds')
    return body + 24, compression, pos + 8, size


def _footer(buf) -> Tuple[int, int, int]:
    """Return (footer offset, summary start, stored summary CRC); check both magics."""
    n = len(buf)
    if n < 2 * len(MCAP_MAGIC) + _FOOTER_LEN or bytes(buf[:8]) != MCAP_MAGIC:
        raise McapFormatError('not an mcap file (no magic at its start)')
    if bytes(buf[n - 8:]) != MCAP_MAGIC:
        raise McapFormatError('the file is truncated: no mcap magic at its end')
    at = n - 8 - _FOOTER_LEN
    if buf[at] != _OP_FOOTER:
        raise McapFormatError('the file is truncated or damaged: no footer record before '
                              'its end magic')
    start, _, crc = struct.unpack_from('<QQI', buf, at + 9)
    if not 0 <= start <= at:
        raise McapFormatError(f'the footer points at byte {start}, outside the file')
    return at, start, crc


def _summary_crc(buf, footer_at: int, summary_start: int) -> int:
    """CRC-32 of the summary section and the footer up to its CRC field."""
    return zlib.crc32(memoryview(buf)[summary_start or footer_at:footer_at + 25])


def seal_mcap(path: os.PathLike) -> int:
    """
    Write the chunk, data-section and summary CRC-32s into an mcap file rosbags wrote (in place).

    :param path: the ``.mcap`` file (closed by its writer)
    :return: number of chunks sealed
    :raises McapFormatError: not a complete mcap file, or a compressed chunk
    """
    with open(path, 'r+b') as f, mmap.mmap(f.fileno(), 0) as buf:
        footer_at, summary_start, _ = _footer(buf)
        chunks = 0
        data_end = None
        for op, body, end in _records(buf, 8, summary_start or footer_at):
            if op == _OP_CHUNK:
                crc_at, compression, data, size = _chunk_data(buf, body, end)
                if compression:
                    raise McapFormatError(f'chunk at byte {body - 9} is {compression}-'
                                          f'compressed (this writer writes none)')
                struct.pack_into('<I', buf, crc_at, zlib.crc32(memoryview(buf)[data:data + size]))
                chunks += 1
            elif op == _OP_DATA_END:
                data_end = body - 9
                break
        if data_end is None:
            raise McapFormatError('no DataEnd record in the data section')
        struct.pack_into('<I', buf, data_end + 9, zlib.crc32(memoryview(buf)[:data_end]))
        struct.pack_into('<I', buf, footer_at + 25, _summary_crc(buf, footer_at, summary_start))
        buf.flush()
    return chunks


@dataclass
class McapCheck:
    """What :func:`check_mcap` found in one mcap file."""

    chunks: int = 0                     #: chunk records in the data section
    chunks_checked: int = 0             #: ... whose CRC was there (non-zero) and valid
    data_crc: bool = False              #: the data-section CRC was there and valid
    summary_crc: bool = False           #: the summary CRC was there and valid
    #: messages per topic by the summary's Statistics record (None: no Statistics)
    counts: Optional[Dict[str, int]] = None
    problems: List[str] = field(default_factory=list)

    def describe(self) -> str:
        """
        Say which CRCs were checked, e.g. ``'CRCs valid: 2/2 chunks, data, summary'``.

        :return: the text
        """
        parts = [f'{self.chunks_checked}/{self.chunks} chunks']
        parts += [name for name, ok in (('data', self.data_crc), ('summary', self.summary_crc))
                  if ok]
        return 'CRCs valid: ' + ', '.join(parts)


def check_mcap(path: os.PathLike) -> McapCheck:
    """
    Validate the CRCs of an mcap file and read its Statistics (messages per topic).

    :param path: the ``.mcap`` file
    :return: what was checked and the problems found (a CRC of 0 is "not computed", no
        problem)
    """
    out = McapCheck()
    try:
        with open(path, 'rb') as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            _check_into(buf, out)
    except (McapFormatError, struct.error, ValueError, OSError) as exc:
        out.problems.append(f'{Path(path).name}: {exc}')
    return out


def _check_into(buf, out: McapCheck) -> None:
    """Fill ``out`` from the bytes of an mcap file."""
    footer_at, summary_start, summary_crc = _footer(buf)
    bad: List[str] = []
    data_end = None
    for op, body, end in _records(buf, 8, summary_start or footer_at):
        if op == _OP_CHUNK:
            out.chunks += 1
            crc_at, compression, data, size = _chunk_data(buf, body, end)
            (stored,) = struct.unpack_from('<I', buf, crc_at)
            if stored and not compression:
                if zlib.crc32(memoryview(buf)[data:data + size]) == stored:
                    out.chunks_checked += 1
                else:
                    bad.append(f'chunk {out.chunks} (byte {body - 9})')
        elif op == _OP_DATA_END:
            data_end = body - 9
            break
    if bad:
        more = f' and {len(bad) - _MAX_PROBLEMS} more' if len(bad) > _MAX_PROBLEMS else ''
        out.problems.append(f'CRC mismatch in {", ".join(bad[:_MAX_PROBLEMS])}{more}')
    if data_end is None:
        raise McapFormatError('no DataEnd record: the data section is damaged')
    (stored,) = struct.unpack_from('<I', buf, data_end + 9)
    if stored:
        out.data_crc = zlib.crc32(memoryview(buf)[:data_end]) == stored
        if not out.data_crc:
            out.problems.append('data-section CRC mismatch')
    if summary_crc:
        out.summary_crc = _summary_crc(buf, footer_at, summary_start) == summary_crc
        if not out.summary_crc:
            out.problems.append('summary CRC mismatch (the index and statistics are damaged)')
    if summary_start and (out.summary_crc or not summary_crc):     # not a damaged summary
        out.counts = _statistics(buf, summary_start, footer_at)


def _statistics(buf, start: int, end: int) -> Optional[Dict[str, int]]:
    """Messages per topic from the summary's Channel and Statistics records (None: none)."""
    topics: Dict[int, str] = {}
    per_channel: Optional[Dict[int, int]] = None
    for op, body, rec_end in _records(buf, start, end):
        if op == _OP_CHANNEL:
            (cid,) = struct.unpack_from('<H', buf, body)
            topics[cid], _ = _string(buf, body + 4, rec_end)
        elif op == _OP_STATISTICS:
            pos = body + 8 + 2 + 4 * 4 + 8 + 8
            (size,) = struct.unpack_from('<I', buf, pos)
            per_channel = {}
            for k in range(pos + 4, min(pos + 4 + size, rec_end), 10):
                cid, n = struct.unpack_from('<HQ', buf, k)
                per_channel[cid] = n
    if per_channel is None:
        return None
    counts: Dict[str, int] = {}
    for cid, n in per_channel.items():
        topic = topics.get(cid, f'<channel {cid}>')
        counts[topic] = counts.get(topic, 0) + n
    return counts


# ---------------------------------------------------------------------- counts and checksums
def _nonzero(counts: Dict[str, int]) -> Dict[str, int]:
    """Drop the topics without messages (mcap statistics may leave them out)."""
    return {t: n for t, n in counts.items() if n}


class Tally:
    """Messages counted per topic, with the sum of their CRC-32s, as they are read or written."""

    def __init__(self):
        """Start with nothing counted."""
        self.counts: Dict[str, int] = {}
        self.crc_sums: Dict[str, int] = {}
        self.error: Optional[str] = None     #: why the reader stopped early (None: it did not)

    def add(self, topic: str, data: bytes) -> None:
        """
        Count one message.

        :param topic: its topic, as the bag stores it
        :param data: its bytes
        """
        self.counts[topic] = self.counts.get(topic, 0) + 1
        self.crc_sums[topic] = (self.crc_sums.get(topic, 0) + zlib.crc32(data)) & 0xFFFFFFFF

    def digest_text(self) -> str:
        """
        Give the per-topic checksums as the text of :data:`DIGEST_KEY`.

        :return: JSON {topic: 8 hex digits}
        """
        return json.dumps({t: f'{s:08x}' for t, s in sorted(self.crc_sums.items())},
                          separators=(',', ':'))


@dataclass
class BagFacts:
    """What a bag says about itself: ``metadata.yaml`` and, for mcap, the file's CRCs/stats."""

    storage: str = ''
    #: messages per topic by metadata.yaml (None: no metadata.yaml, a single storage file)
    counts: Optional[Dict[str, int]] = None
    digests: Optional[Dict[str, str]] = None      #: :data:`DIGEST_KEY`, when present
    mcap: List[McapCheck] = field(default_factory=list)     #: one per .mcap file

    def describe(self) -> str:
        """
        Say what protects the bag, e.g. ``'CRCs valid: 1/1 chunks, data, summary'``.

        :return: the text
        """
        if self.mcap:
            return '; '.join(c.describe() for c in self.mcap)
        return 'no CRCs in the sqlite3 format: counts' + (' and message checksums'
                                                          if self.digests else '')


#: How much YAML a bag's metadata.yaml may hold (a regular file; no anchors or aliases).
METADATA_BOUNDS = YamlBounds(max_bytes=4 << 20, max_depth=16, max_nodes=200_000)


def read_metadata(bag: os.PathLike) -> Any:
    """
    Read a bag directory's ``metadata.yaml`` within :data:`METADATA_BOUNDS`.

    :param bag: the bag directory
    :return: the document
    :raises ValueError: not a regular file, too large, too deep, too many nodes, an anchor or
        an alias, or not YAML (one line, naming the file)
    """
    meta = Path(bag) / 'metadata.yaml'
    return load_bounded(read_bounded(meta, METADATA_BOUNDS, 'bag metadata'), str(meta),
                        METADATA_BOUNDS)


def read_facts(path: os.PathLike) -> BagFacts:
    """
    Read what a bag says about itself, without rosbags: metadata.yaml, mcap CRCs and stats.

    :param path: the bag directory (or a single ``.mcap`` / ``.db3`` file)
    :return: the facts (a metadata.yaml that does not parse gives no counts; rosbags has
        refused such a bag already)
    """
    p = Path(path)
    facts = BagFacts()
    files = [p] if p.is_file() else []
    meta = p / 'metadata.yaml'
    if p.is_dir() and meta.is_file():
        try:
            info = read_metadata(p)['rosbag2_bagfile_information']
            facts.storage = str(info.get('storage_identifier', ''))
            facts.counts = {}
            for t in info.get('topics_with_message_count') or ():
                name = t['topic_metadata']['name']
                facts.counts[name] = facts.counts.get(name, 0) + int(t['message_count'])
            text = (info.get('custom_data') or {}).get(DIGEST_KEY)
            facts.digests = json.loads(text) if text else None
            files = [p / Path(f).name for f in info.get('relative_file_paths') or ()]
        except (KeyError, TypeError, ValueError, AttributeError):
            facts.counts = facts.digests = None
    for f in files:
        if f.suffix == '.mcap' and f.is_file():
            facts.mcap.append(check_mcap(f))
    return facts


def audit(facts: BagFacts, tally: Tally, written: Optional[Tally] = None) -> List[str]:
    """
    Compare what was read with what the bag (and its writer) say: one line per problem.

    :param facts: from :func:`read_facts`
    :param tally: what was read
    :param written: what was written (a writer checking its own bag)
    :return: the problems (empty: the bag is whole)
    """
    problems = [p for c in facts.mcap for p in c.problems]
    if tally.error:
        problems.append(f'the reader stopped: {tally.error}')
    sources: List[Tuple[List[str], Dict[str, int]]] = []
    named = [('written', written.counts if written else None), ('metadata.yaml', facts.counts)]
    named += [('mcap statistics', c.counts) for c in facts.mcap if len(facts.mcap) == 1]
    for name, expected in named:
        if expected is None:
            continue
        same = next((names for names, e in sources if _nonzero(e) == _nonzero(expected)), None)
        if same is not None:
            same.append(name)                   # one line for sources that agree
        else:
            sources.append(([name], expected))
    for names, expected in sources:
        short = [f'{t} read {tally.counts.get(t, 0)} of {n}'
                 for t, n in sorted(expected.items()) if tally.counts.get(t, 0) != n]
        short += [f'{t} read {n} of 0' for t, n in sorted(tally.counts.items())
                  if n and t not in expected]
        if short:
            problems.append(f'message counts differ from {" and ".join(names)}: '
                            f'{", ".join(short)}')
    expected_sums = json.loads(written.digest_text()) if written else facts.digests
    if expected_sums:
        got = json.loads(tally.digest_text())
        counted = written.counts if written else (facts.counts or {})
        bad = sorted(t for t, s in expected_sums.items() if got.get(t, '00000000') != s
                     and tally.counts.get(t, 0) == counted.get(t))      # counts said it
        if bad:
            problems.append(f'message checksums differ ({DIGEST_KEY}): {", ".join(bad)}')
    return problems
