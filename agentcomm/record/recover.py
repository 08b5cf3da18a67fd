"""``agentcomm recover``: an unfinished or truncated recording -> a valid, indexed MCAP file.

The input is read front to back (:func:`agentcomm.record.reader.scan`): a chunk that fails its
CRC or does not decompress is skipped, and every intact chunk before and after it is kept;
every schema, channel, metadata record and message read is written again through mcap's
Writer, which adds chunk indexes, statistics and the footer.  The byte ranges lost are in
``status.lost``.  A channel whose definition was in a lost chunk is taken from the file's
summary when it has one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from mcap.records import Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from agentcomm.record import schemas as S
from agentcomm.record.reader import ScanStatus, scan
from agentcomm.record.writer import CHUNK_SIZE


@dataclass
class RecoverResult:
    source: Path
    output: Path
    status: ScanStatus
    messages: int
    metadata: int
    orphans: int = 0  # messages whose channel definition was lost (not kept)

    @property
    def lost(self):
        return self.status.lost


def default_output(path: Path) -> Path:
    return path.with_name(path.stem + ".recovered" + path.suffix)


def recover(path: str | Path, output: str | Path | None = None) -> RecoverResult:
    src = Path(path)
    out = Path(output) if output is not None else default_output(src)
    tmp = out.with_name(out.name + ".tmp")
    status = ScanStatus()
    try:
        counts = _copy(src, tmp, status)
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)  # no leftover on any error, even a missing input
        raise
    return RecoverResult(src, out, status, *counts)


def _copy(src: Path, tmp: Path, status: ScanStatus) -> tuple[int, int, int]:
    """Every readable record of ``src`` into ``tmp``: (messages, metadata, orphans)."""
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    n_msg = n_meta = orphans = 0
    known_schemas, known_channels = _summary_definitions(src)
    with open(tmp, "wb") as f:
        w = Writer(f, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        w.start(profile=S.PROFILE, library="agentcomm recover")
        for rec in scan(src, status):
            if isinstance(rec, Schema):
                if rec.id not in schema_ids:
                    schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel):
                if rec.id not in channel_ids:
                    channel_ids[rec.id] = w.register_channel(
                        rec.topic, rec.message_encoding, schema_ids.get(rec.schema_id, 0),
                        dict(rec.metadata))
            elif isinstance(rec, Message):
                cid = channel_ids.get(rec.channel_id)
                if cid is None and rec.channel_id in known_channels:
                    # Its channel record was in a lost chunk: the summary still has it.
                    ch = known_channels[rec.channel_id]
                    sch = known_schemas.get(ch.schema_id)
                    if sch is not None and sch.id not in schema_ids:
                        schema_ids[sch.id] = w.register_schema(sch.name, sch.encoding, sch.data)
                    cid = channel_ids[ch.id] = w.register_channel(
                        ch.topic, ch.message_encoding, schema_ids.get(ch.schema_id, 0),
                        dict(ch.metadata))
                if cid is None:
                    orphans += 1
                else:
                    w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    n_msg += 1
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, dict(rec.metadata))
                n_meta += 1
        w.finish()
        f.flush()
        os.fsync(f.fileno())
    return n_msg, n_meta, orphans


def _summary_definitions(path: Path) -> tuple[dict[int, Schema], dict[int, Channel]]:
    """Schemas and channels from the file's summary, if it has a readable one (a finished
    file with a damaged chunk still defines every channel there)."""
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - no summary, or a damaged one: nothing to add
        return {}, {}
    if summary is None:
        return {}, {}
    return dict(summary.schemas), dict(summary.channels)
