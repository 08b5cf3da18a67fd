"""Recording options a rosbag2 user expects: topic filter, compression, chunk size, splitting
by size or duration, no silent overwrite; and the naming of split files.

A split recording is a set of files ``NAME.0000.mcap``, ``NAME.0001.mcap``, ... (each a
complete MCAP file with its own schemas, channels and run metadata); every command given
``NAME.mcap`` or any one part reads the whole set as one recording (:func:`parts_of`).
"""

from __future__ import annotations

import fnmatch
import re
from dataclasses import dataclass
from pathlib import Path

COMPRESSIONS = ("zstd", "lz4", "none")
_SIZE = re.compile(r"^\s*(\d+(?:\.\d+)?)\s*([kmgt]?i?b?)?\s*$", re.IGNORECASE)
_UNITS = {"": 1, "b": 1, "k": 1000, "kb": 1000, "kib": 1024, "ki": 1024, "m": 10**6,
          "mb": 10**6, "mib": 1 << 20, "mi": 1 << 20, "g": 10**9, "gb": 10**9,
          "gib": 1 << 30, "gi": 1 << 30, "t": 10**12, "tb": 10**12, "tib": 1 << 40}
_PART = re.compile(r"^(?P<stem>.+)\.(?P<n>\d{4})\.mcap$")
MIN_CHUNK = 1024
MIN_SPLIT = 64 * 1024


class RecordOptionError(ValueError):
    """A recording option a user got wrong; the message names the fix."""


def parse_size(text: str, flag: str) -> int:
    """``1MiB``, ``512k``, ``2000000`` -> bytes."""
    m = _SIZE.match(str(text))
    unit = (m.group(2) or "").lower() if m else ""
    if not m or unit not in _UNITS:
        raise RecordOptionError(f"{flag} {text!r} is not a size: give bytes or a unit, e.g. "
                                "64MiB, 500k, 1GB")
    return int(float(m.group(1)) * _UNITS[unit])


@dataclass(frozen=True)
class RecordOptions:
    """How the recorder writes: which topics, compression, chunk size, splitting, overwrite."""

    topics: tuple[str, ...] = ()    # glob patterns of topics to record (empty: every topic)
    exclude: tuple[str, ...] = ()   # glob patterns of topics to leave out
    compression: str = "zstd"
    chunk_size: int = 1 << 20
    split_size: int | None = None   # bytes per file, then a new part
    split_duration: float | None = None  # seconds of log time per file
    force: bool = False              # overwrite an existing recording
    live: int | None = None          # also serve every message live on this WebSocket port

    def __post_init__(self) -> None:
        if self.compression not in COMPRESSIONS:
            raise RecordOptionError(f"--compression {self.compression!r}: choose one of "
                                    + ", ".join(COMPRESSIONS))
        if self.chunk_size < MIN_CHUNK:
            raise RecordOptionError(f"--chunk-size {self.chunk_size} is below {MIN_CHUNK} "
                                    "bytes; give e.g. 1MiB (the default)")
        if self.split_size is not None and self.split_size < MIN_SPLIT:
            raise RecordOptionError(f"--split-size {self.split_size} is below "
                                    f"{MIN_SPLIT // 1024} KiB; give e.g. 100MiB")
        if self.split_duration is not None and not self.split_duration > 0:
            raise RecordOptionError(f"--split-duration {self.split_duration} must be a "
                                    "positive number of seconds")
        if self.live is not None and not 0 <= self.live < 65536:
            raise RecordOptionError(f"--live {self.live}: a TCP port is 0 to 65535 "
                                    "(default 8765)")
        for p in (*self.topics, *self.exclude):
            if not p.startswith("/"):
                raise RecordOptionError(f"topic pattern {p!r} must start with '/', e.g. "
                                        "/agentcomm/scene or '/agentcomm/wire/*'")

    @property
    def split(self) -> bool:
        return self.split_size is not None or self.split_duration is not None

    def wants(self, topic: str) -> bool:
        if self.topics and not any(_match(topic, p) for p in self.topics):
            return False
        return not any(_match(topic, p) for p in self.exclude)

    def to_args(self) -> list[str]:
        """The same options as command-line flags (for the proxy process ``up`` starts)."""
        out: list[str] = []
        for t in self.topics:
            out += ["--record-topics", t]
        for t in self.exclude:
            out += ["--record-exclude", t]
        if self.compression != "zstd":
            out += ["--compression", self.compression]
        if self.chunk_size != 1 << 20:
            out += ["--chunk-size", str(self.chunk_size)]
        if self.split_size is not None:
            out += ["--split-size", str(self.split_size)]
        if self.split_duration is not None:
            out += ["--split-duration", str(self.split_duration)]
        if self.force:
            out.append("--force")
        if self.live is not None:
            out += ["--live", "--live-port", str(self.live)]
        return out


def _match(topic: str, pattern: str) -> bool:
    """A glob; a pattern naming a topic family (``/agentcomm/wire``) matches beneath it."""
    return fnmatch.fnmatchcase(topic, pattern) or topic.startswith(pattern.rstrip("/") + "/")


def options(topics: list[str] | None = None, exclude: list[str] | None = None,
            compression: str = "zstd", chunk_size: str | None = None,
            split_size: str | None = None, split_duration: float | None = None,
            force: bool = False, live: int | None = None) -> RecordOptions:
    """RecordOptions from command-line values (sizes as text with units)."""
    return RecordOptions(
        topics=tuple(topics or ()), exclude=tuple(exclude or ()), compression=compression,
        chunk_size=parse_size(chunk_size, "--chunk-size") if chunk_size else 1 << 20,
        split_size=parse_size(split_size, "--split-size") if split_size else None,
        split_duration=split_duration, force=force, live=live)


# --- split files --------------------------------------------------------------------------------

def part_path(path: Path, n: int) -> Path:
    """``runs/r1.mcap``, 3 -> ``runs/r1.0003.mcap``."""
    stem = path.name[: -len(".mcap")] if path.name.endswith(".mcap") else path.name
    return path.with_name(f"{stem}.{n:04d}.mcap")


def base_of(path: Path) -> Path:
    """The set's name of a part (``r1.0003.mcap`` -> ``r1.mcap``), else the path itself."""
    m = _PART.match(path.name)
    return path.with_name(m["stem"] + ".mcap") if m else path


def parts_of(path: str | Path) -> list[Path]:
    """Every file of the recording named by ``path``: the file itself, or, for a split
    recording (given by its name or any part), every part in order."""
    p = Path(path)
    base = base_of(p)
    if p.exists() and base == p and not part_path(p, 0).exists():
        return [p]
    parts = sorted(base.parent.glob(base.name[: -len(".mcap")] + ".[0-9][0-9][0-9][0-9].mcap")
                   ) if base.name.endswith(".mcap") else []
    if parts:
        return parts
    return [p]


def existing(path: Path) -> list[Path]:
    """What a new recording at ``path`` would overwrite (the file, or parts of a set)."""
    return [x for x in parts_of(path) if x.exists()]
