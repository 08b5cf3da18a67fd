"""The lockstep protocol, run through real wire messages in one process, equals run_batch."""

from __future__ import annotations

import numpy as np
import pytest

from agentcomm.bench.runner import run_batch
from agentcomm.methods import make_method
from agentcomm.protocol.lockstep import EpisodeSpec, run_episode_in_memory
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import make_task

#: A non-zero severity of every dimension (and the bursty / budget variants).
CONDITIONS = {
    "latency": ChannelSettings(latency_ms=120.0),
    "loss": ChannelSettings(loss=0.4),
    "burst": ChannelSettings(loss=0.4, burst=0.9),
    "bandwidth": ChannelSettings(bandwidth=0.6),
    "budget": ChannelSettings(budget=1.0, loss=0.2),
    "async": ChannelSettings(async_steps=4),
    "stale": ChannelSettings(stale_steps=4),
    "conflict": ChannelSettings(conflict=0.2),
}
TASKS = ("cp", "nav", "search")
METHODS = ("no-comm", "full", "compressed", "event", "resilient")


def _reference(task: str, method: str, settings: ChannelSettings, seeds: list[int]):
    res = run_batch(make_task(task, n_agents=4), make_method(method), [settings] * len(seeds),
                    seeds)
    return res


@pytest.mark.parametrize("task", TASKS)
@pytest.mark.parametrize("method", METHODS)
def test_in_memory_protocol_equals_in_process(task: str, method: str) -> None:
    seeds = [42, 43]
    for name, settings in CONDITIONS.items():
        ref = _reference(task, method, settings, seeds)
        for j, seed in enumerate(seeds):
            spec = EpisodeSpec(episode=j, seed=seed, task=task, n_agents=4, method=method,
                               settings=settings)
            scores, load = run_episode_in_memory(spec)
            assert scores["performance"] == ref.scores["performance"][j], (name, seed)
            steps = load["n_steps"]
            assert load["messages"] / steps == ref.messages_per_step[j], name
            assert load["payload_bits"] / steps == ref.payload_bits_per_step[j], name
            assert load["wire_bytes"] / steps == ref.wire_bytes_per_step[j], name
            frac = load["sent_slots"] / (steps * load["n_messages"])
            assert np.isclose(frac, ref.sent_fraction[j]), name


def test_fast_control_messages_equal_encode_control() -> None:
    from agentcomm.protocol.codec import pack_array
    from agentcomm.protocol.lockstep import _control
    from agentcomm.wire import COORDINATOR, ENVIRONMENT, Kind, encode_control

    bodies = [{"t": 3, "obs": pack_array(np.arange(400, dtype=np.float32))},
              {"t": 70000, "n": 2, "stale": [0, COORDINATOR]}, {}, {"record": {"x": None}}]
    for body in bodies:
        for kind in (Kind.CONTROL, Kind.END_OF_STEP):
            want = encode_control(kind, sender=ENVIRONMENT, receiver=2, stamp=70000 % 65536,
                                  episode=9, body=body)
            assert _control(kind, ENVIRONMENT, 2, 70000, 9, body) == want
