"""``agentcomm recover``: an unfinished or truncated recording -> a valid, indexed MCAP file.

The input is read front to back (:func:`agentcomm.record.reader.scan`) up to the first chunk
that is incomplete or fails its CRC; every schema, channel, metadata record and message before
it is written again through mcap's Writer, which adds chunk indexes, statistics and the footer.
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


def default_output(path: Path) -> Path:
    return path.with_name(path.stem + ".recovered" + path.suffix)


def recover(path: str | Path, output: str | Path | None = None) -> RecoverResult:
    src = Path(path)
    out = Path(output) if output is not None else default_output(src)
    tmp = out.with_name(out.name + ".tmp")
    status = ScanStatus()
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    n_msg = n_meta = 0
    try:
        _copy(src, tmp, status, schema_ids, channel_ids, counts := [0, 0])
        os.replace(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)  # no leftover on any error, even a missing input
        raise
    n_msg, n_meta = counts
    return RecoverResult(src, out, status, n_msg, n_meta)


def _copy(src: Path, tmp: Path, status: ScanStatus, schema_ids: dict[int, int],
          channel_ids: dict[int, int], counts: list[int]) -> None:
    n_msg = n_meta = 0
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
                if cid is not None:
                    w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    n_msg += 1
            elif isinstance(rec, Metadata):
                w.add_metadata(rec.name, dict(rec.metadata))
                n_meta += 1
        w.finish()
        f.flush()
        os.fsync(f.fileno())
    counts[:] = [n_msg, n_meta]
