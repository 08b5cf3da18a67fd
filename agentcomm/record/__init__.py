"""MCAP recording of runs: the recorder the channel proxy calls, the reader, replay, failure
tags and recovery (docs/recording.md)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from agentcomm.record.options import RecordOptions

if TYPE_CHECKING:
    from agentcomm.record.writer import Recorder


def __getattr__(name: str) -> Any:
    # The writer (mcap, the scene's templates) loads when asked for: every role process and
    # `up` itself import this package (schemas, options) but only the proxy writes (issue 15).
    if name == "Recorder":
        from agentcomm.record.writer import Recorder
        return Recorder
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def default_path(run: str) -> Path:
    return Path("runs") / f"{run}.mcap"


def make_proxy_observer(run: str, path: str | Path | None = None,
                        options: RecordOptions | None = None, **meta: Any) -> Recorder:
    """The factory ``agentcomm proxy --record PATH`` loads (agentcomm/protocol/hooks.py): a Recorder
    writing ``path`` (default ``runs/<run>.mcap``), stamped with wall-clock time."""
    from agentcomm.record.writer import Recorder
    target = Path(path) if path else default_path(run)
    live = None
    if options is not None and options.live is not None:
        from agentcomm.record.live import LiveError, LiveServer
        try:
            live = LiveServer(options.live)
        except LiveError as exc:
            raise ValueError(str(exc)) from None
    try:
        return Recorder(target, run={"run": run, "mode": "networked", **meta}, options=options,
                        live=live)
    except FileExistsError as exc:
        raise ValueError(str(exc)) from None
    except OSError as exc:  # the proxy reports ValueErrors as clean errors
        raise ValueError(f"cannot record to {target}: {exc.strerror or exc}; give a writable "
                         "--record PATH or --no-record") from None


__all__ = ["Recorder", "default_path", "make_proxy_observer"]
