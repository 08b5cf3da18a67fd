"""Walking an MCAP file record by record, past damage, checking every CRC MCAP has.

An MCAP file is a sequence of records ``opcode (1) | length (8) | body``.  :func:`walk` reads
them front to back without any index, so it reads finished files, files still being written,
files whose writer was killed, and damaged ones:

- a chunk that fails to decompress or whose ``uncompressed_crc`` does not match is *lost*: its
  byte range is reported and reading goes on after it (its length field framed it);
- a record whose framing is broken (unknown opcode, a length running past the end) is lost up
  to the next record that proves itself: a chunk whose CRC checks out, or the data end;
- the file ending inside a record is a *cut* (a writer killed or still writing), not damage;
- after the data end, the summary is checked: the footer's ``summary_crc``, the data end's
  ``data_section_crc`` when the writer set one, and every chunk index, which must point at an
  intact chunk of that length.  A damaged summary or index is reported apart from the data.

:class:`Integrity` says which of these happened (``agentcomm info`` prints it).
"""

from __future__ import annotations

import io
import mmap
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Message,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import breakup_chunk

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_STATISTICS, OP_METADATA = 7, 8, 9, 11, 12
OP_DATA_END = 15
_READERS = {OP_SCHEMA: Schema, OP_CHANNEL: Channel, OP_METADATA: Metadata, OP_CHUNK: Chunk,
            OP_CHUNK_INDEX: ChunkIndex, OP_DATA_END: DataEnd, OP_FOOTER: Footer,
            OP_STATISTICS: Statistics, OP_ATTACHMENT: Attachment}
_HEAD = struct.Struct("<BQ")
_U32 = struct.Struct("<I")
#: Longest record we believe (a corrupt length larger than this is framing damage).
MAX_RECORD = 1 << 32


@dataclass(frozen=True)
class Lost:
    """A byte range that could not be read, and why."""

    start: int
    end: int
    why: str

    def __str__(self) -> str:
        return f"bytes {self.start:,}-{self.end:,} ({self.end - self.start:,} bytes): {self.why}"


@dataclass
class Integrity:
    """What a walk found."""

    size: int = 0
    chunks: int = 0               # intact chunks (CRC checked where the writer set one)
    chunk_crcs: int = 0           # of which with a CRC that was verified
    lost: list[Lost] = field(default_factory=list)
    cut: Lost | None = None       # the file ends inside this record (writer killed/still writing)
    data_end: int | None = None   # offset of the DataEnd record
    footer: bool = False          # the file ends in a footer and magic
    summary_problem: str | None = None  # damaged summary, index or CRC (None: fine or absent)
    data_crc_checked: bool = False

    @property
    def finished(self) -> bool:
        """Ends in a valid, consistent footer and summary."""
        return self.footer and self.summary_problem is None

    @property
    def intact(self) -> bool:
        return self.finished and not self.lost

    def state(self) -> str:
        """One line: finished / killed recorder / corrupt chunk / corrupt index."""
        parts = []
        if self.lost:
            n = len(self.lost)
            parts.append(f"DAMAGED: {n} unreadable range{'s' * (n > 1)} ("
                         + "; ".join(str(x) for x in self.lost[:3])
                         + ("; ..." if n > 3 else "") + "); every intact chunk after it is read")
        if self.footer and self.summary_problem:
            parts.append(f"CORRUPT INDEX: {self.summary_problem} (the data section reads "
                         "without it)")
        elif not self.footer:
            if self.cut is not None:
                parts.append(f"UNFINISHED: the recorder was killed or is still writing (the "
                             f"file ends inside a record at byte {self.cut.start:,})")
            elif self.data_end is not None:
                parts.append("UNFINISHED: the data is complete but the summary and footer are "
                             "missing")
            else:
                parts.append("UNFINISHED: the recorder was killed or is still writing (no "
                             "footer)")
        if not parts:
            crcs = f"{self.chunk_crcs} chunk CRCs verified" + (
                ", data CRC verified" if self.data_crc_checked else "")
            return f"finished (indexed; {crcs})"
        return "; ".join(parts)


def _read(cls, body: bytes | memoryview, length: int):
    stream = ReadDataStream(io.BytesIO(bytes(body)))
    return cls.read(stream, length) if cls is Message else cls.read(stream)


def _chunk_ok(chunk: Chunk) -> list:
    """The chunk's records; raises if it fails to decompress or its CRC does not match."""
    return breakup_chunk(chunk, validate_crc=True)


def _plausible(buf, p: int, size: int) -> bool:
    if p + 9 > size:
        return False
    op, length = _HEAD.unpack_from(buf, p)
    return 1 <= op <= 15 and p + 9 + length <= size and length <= MAX_RECORD


def _resync(buf, start: int, size: int) -> int | None:
    """The next offset after ``start`` where a chunk with a valid CRC, or the data end, begins
    (records between a damaged one and that point cannot be trusted)."""
    p = start
    while True:
        q = buf.find(b"\x06", p, size)
        e = buf.find(b"\x0f", p, size)
        if q < 0 and e < 0:
            return None
        nxt = min(x for x in (q, e) if x >= 0)
        p = nxt + 1
        if not _plausible(buf, nxt, size):
            continue
        op, length = _HEAD.unpack_from(buf, nxt)
        body = memoryview(buf)[nxt + 9: nxt + 9 + length]
        try:
            if op == OP_CHUNK:
                _chunk_ok(_read(Chunk, body, length))
                return nxt
            if op == OP_DATA_END and length == 4 and _plausible(buf, nxt + 13, size):
                return nxt
        except Exception:  # noqa: BLE001 - not a record start: keep looking
            continue


def walk(path: str | Path, integrity: Integrity | None = None
         ) -> Iterator[tuple[int, object]]:
    """(offset, record) of every readable schema, channel, message (out of intact chunks or
    on their own), metadata and attachment record, in file order; ``integrity`` is filled in."""
    st = integrity if integrity is not None else Integrity()
    p = Path(path)
    with open(p, "rb") as f:
        size = st.size = p.stat().st_size
        if size <= len(MAGIC):
            st.cut = Lost(0, size, "no records")
            return
        buf = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        try:
            yield from _walk(buf, size, st)
        finally:
            buf.close()


def _walk(buf, size: int, st: Integrity) -> Iterator[tuple[int, object]]:
    pos = len(MAGIC)
    while pos < size:
        if pos + 9 > size:
            st.cut = Lost(pos, size, "the file ends inside a record header")
            return
        op, length = _HEAD.unpack_from(buf, pos)
        end = pos + 9 + length
        if not 1 <= op <= 15 or length > MAX_RECORD:
            nxt = _resync(buf, pos + 1, size)
            st.lost.append(Lost(pos, nxt if nxt is not None else size,
                                f"unreadable record (opcode {op}, length {length:,})"))
            if nxt is None:
                return
            pos = nxt
            continue
        if end > size:
            # Either a cut tail, or a corrupt length: a good chunk later on says which.
            nxt = _resync(buf, pos + 1, size)
            if nxt is None:
                st.cut = Lost(pos, size, "the file ends inside a record")
                return
            st.lost.append(Lost(pos, nxt, f"record length {length:,} runs past the end"))
            pos = nxt
            continue
        body = memoryview(buf)[pos + 9: end]
        if op == OP_CHUNK:
            try:
                chunk = _read(Chunk, body, length)
                inner = _chunk_ok(chunk)
            except Exception as exc:  # noqa: BLE001 - zstd/lz4/CRC/struct errors alike
                why = f"corrupt chunk ({type(exc).__name__}: {exc})"[:200]
                nxt = end if _plausible(buf, end, size) or end == size else _resync(
                    buf, pos + 1, size)
                st.lost.append(Lost(pos, nxt if nxt is not None else size, why))
                if nxt is None:
                    return
                pos = nxt
                continue
            st.chunks += 1
            st.chunk_crcs += chunk.uncompressed_crc != 0
            for r in inner:
                yield pos, r
        elif op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_METADATA, OP_ATTACHMENT):
            try:
                rec = _read(Message if op == OP_MESSAGE else _READERS[op], body, length)
            except Exception as exc:  # noqa: BLE001 - a damaged record on its own
                st.lost.append(Lost(pos, end, f"unreadable record ({exc})"[:200]))
            else:
                yield pos, rec
        elif op == OP_DATA_END:
            st.data_end = pos
            try:
                de = _read(DataEnd, body, length)
                if de.data_section_crc:
                    if zlib.crc32(buf[:pos]) != de.data_section_crc:
                        st.summary_problem = "the data section CRC does not match"
                    st.data_crc_checked = True
            except Exception as exc:  # noqa: BLE001
                st.summary_problem = f"unreadable data end ({exc})"
            _check_summary(buf, end, size, st)
            return
        elif op == OP_FOOTER:  # a footer without a data end: no summary either
            st.footer = buf[size - len(MAGIC): size] == MAGIC
            return
        # message indexes, other summary records: skipped (recover re-indexes)
        pos = end
    # reached the end without a data end: a writer still going or killed between records


def _check_summary(buf, pos: int, size: int, st: Integrity) -> None:
    """The summary section after the data end: footer, summary CRC, chunk indexes."""
    if size < len(MAGIC) * 2 + 29 or buf[size - len(MAGIC): size] != MAGIC:
        return  # no footer: cut inside the summary (the data is complete)
    fpos = size - len(MAGIC) - 29
    op, length = _HEAD.unpack_from(buf, fpos)
    if op != OP_FOOTER or length != 20:
        st.footer = True
        st.summary_problem = "the footer record is damaged"
        return
    st.footer = True
    summary_start, _offsets, crc = struct.unpack_from("<QQI", buf, fpos + 9)
    if summary_start and crc and zlib.crc32(buf[summary_start: fpos + 9 + 16]) != crc:
        st.summary_problem = (f"the summary CRC does not match (bytes {summary_start:,}-"
                              f"{fpos + 29:,})")
        return
    if not summary_start:
        return
    if not pos <= summary_start <= fpos:
        st.summary_problem = f"the footer points at byte {summary_start:,}, outside the file"
        return
    q = summary_start
    while q < fpos:
        if not _plausible(buf, q, fpos + 1):
            st.summary_problem = f"unreadable summary record at byte {q:,}"
            return
        op, length = _HEAD.unpack_from(buf, q)
        if op == OP_CHUNK_INDEX:
            try:
                ci = _read(ChunkIndex, memoryview(buf)[q + 9: q + 9 + length], length)
            except Exception as exc:  # noqa: BLE001
                st.summary_problem = f"unreadable chunk index at byte {q:,} ({exc})"
                return
            s = ci.chunk_start_offset
            if not (_plausible(buf, s, size) and buf[s] == OP_CHUNK
                    and _HEAD.unpack_from(buf, s)[1] + 9 == ci.chunk_length):
                st.summary_problem = (f"the chunk index at byte {q:,} points at byte {s:,}, "
                                      "where no chunk of that length starts")
                return
        q += 9 + length
