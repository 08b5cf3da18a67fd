"""``up --shards K`` without processes: how the supervisor of K pipelines ends them (the
pipelines themselves run in tests/net/test_net_shards.py)."""

from __future__ import annotations

import asyncio
import os
import signal
from dataclasses import dataclass, field

import pytest

from agentcomm.roles import supervisor as sv


@dataclass
class FakeRuntime:
    stop: asyncio.Event = field(default_factory=asyncio.Event)
    interrupted: str | None = None

    def on_signal(self, sig: int) -> None:  # as Runtime._on_signal
        self.interrupted = signal.Signals(sig).name
        self.stop.set()


@dataclass
class FakeSupervisor:
    quick: bool
    rt: FakeRuntime | None = None
    records: dict = field(default_factory=dict)


@pytest.mark.skipif(os.name != "posix",
                    reason="needs POSIX signals: asyncio's loop.add_signal_handler")
def test_a_signal_after_one_pipeline_ended_stops_the_others(monkeypatch) -> None:
    """Each pipeline's runtime installs its signal handler, the last one wins; when that
    pipeline has ended, a Ctrl-C must still stop the others (not wait for their end)."""
    quick_done = asyncio.Event()

    async def fake_up(sup: FakeSupervisor) -> sv.UpOutcome:
        loop = asyncio.get_running_loop()
        if sup.quick:  # ends once its handler is the one installed last
            await quick_done.wait()
            return sv.UpOutcome(0, "")
        sup.rt, quick.rt = FakeRuntime(), FakeRuntime()
        loop.add_signal_handler(signal.SIGINT, sup.rt.on_signal, signal.SIGINT)
        loop.add_signal_handler(signal.SIGINT, quick.rt.on_signal, signal.SIGINT)
        quick_done.set()
        for _ in range(50):  # event-loop turns (no time passes): up takes in the end
            await asyncio.sleep(0)
        os.kill(os.getpid(), signal.SIGINT)
        await asyncio.wait_for(sup.rt.stop.wait(), 30)  # a bound against a hang
        return sv.UpOutcome(130 if sup.rt.interrupted == "SIGINT" else 1,
                            f"interrupted ({sup.rt.interrupted})")

    monkeypatch.setattr(sv, "_up", fake_up)
    slow, quick = FakeSupervisor(False), FakeSupervisor(True)

    async def main() -> sv.UpOutcome:
        try:
            return await sv._up_shards([slow, quick])
        finally:
            asyncio.get_running_loop().remove_signal_handler(signal.SIGINT)

    outcome = asyncio.run(main())
    assert outcome.code == 130
    assert outcome.message == "shard 0 of 2: interrupted (SIGINT)"
    assert quick.rt.interrupted is None  # the ended pipeline's handler did not take it
