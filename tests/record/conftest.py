"""Recordings made in process, shared by the recording tests (small: a few episodes each)."""

from __future__ import annotations

import pytest
from recordings import record

from agentcomm.settings import ChannelSettings


@pytest.fixture(scope="session")
def nav_loss(tmp_path_factory):
    """NAV / Full-Comm under 60 % loss and 80 ms latency, 4 episodes."""
    return record(tmp_path_factory.mktemp("rec") / "nav-loss.mcap", "nav", "full",
                  ChannelSettings(loss=0.6, latency_ms=80.0))
