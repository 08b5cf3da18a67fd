"""Recordings made in process for the recording tests (small: a few episodes each)."""

from __future__ import annotations

from pathlib import Path

from agentcomm.methods import make_method
from agentcomm.record.trace import record_in_process
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import make_task


def record(path: Path, task: str, method: str, channel: ChannelSettings, episodes: int = 4,
           seed: int = 42, **kw) -> Path:
    """Record ``episodes`` episodes of ``task`` x ``method`` under ``channel`` to ``path``."""
    record_in_process(make_task(task), make_method(method), [channel] * episodes,
                      range(seed, seed + episodes), path, **kw)
    return path
