"""Frames (several wire messages in one Zenoh payload) and batched agent actions."""

from __future__ import annotations

import numpy as np
import pytest

from agentcomm.protocol.framing import is_frame, pack_frame, unpack_frame
from agentcomm.wire import Encoding, WireError, encode_data


def _msgs(n: int) -> list[bytes]:
    return [encode_data(sender=1, receiver=2, stamp=i, seq=i, copy=0, episode=7,
                        values=np.full(i % 5, 0.5, np.float32), encoding=Encoding.F32)
            for i in range(n)]


def test_frames_round_trip() -> None:
    for n in (0, 1, 2, 50):
        msgs = _msgs(n)
        frame = pack_frame(msgs)
        assert is_frame(frame)
        assert unpack_frame(frame) == msgs
    assert not any(is_frame(m) for m in _msgs(3))  # a wire message is never a frame


@pytest.mark.parametrize("cut", [1, 5, 8, 9, 20, -1])
def test_truncated_or_padded_frames_are_rejected(cut: int) -> None:
    frame = pack_frame(_msgs(3))
    with pytest.raises(WireError):
        unpack_frame(frame[:cut])
    with pytest.raises(WireError):
        unpack_frame(frame + b"\0")


def test_bad_frame_headers_are_rejected() -> None:
    frame = bytearray(pack_frame(_msgs(2)))
    for pos, value in ((2, 9), (3, 1)):  # version, reserved byte
        bad = bytearray(frame)
        bad[pos] = value
        with pytest.raises(WireError):
            unpack_frame(bytes(bad))
    huge = bytearray(frame)
    huge[4:8] = (1 << 20).to_bytes(4, "big")  # count beyond the limit
    with pytest.raises(WireError):
        unpack_frame(bytes(huge))


@pytest.mark.parametrize("task", ["nav", "cp", "search"])
@pytest.mark.parametrize("method", ["full", "resilient"])
def test_batched_actions_equal_one_episode_actions(task: str, method: str) -> None:
    """ActBatch: agents of several episodes acting in one task.act call give exactly the
    actions each gives alone (fed the same observations and deliveries)."""
    from agentcomm.protocol.lockstep import ActBatch, EpisodeSpec, ReceiverEpisode
    from agentcomm.settings import ChannelSettings
    from agentcomm.wire import Header, Kind

    specs = [EpisodeSpec(episode=e, seed=42 + e, task=task, n_agents=4, method=method,
                         settings=ChannelSettings()) for e in range(5)]
    got: dict[int, np.ndarray] = {}
    queued = []
    batch = ActBatch(lambda ep, t, a: got.__setitem__(ep, a), queued.append)
    agent = 1
    alone = [ReceiverEpisode(s, agent) for s in specs]
    batched = [ReceiverEpisode(s, agent, batch=batch) for s in specs]
    rng = np.random.default_rng(0)
    task_obj = specs[0].task_obj()
    for t in range(3):
        want = {}
        for e, (a, b) in enumerate(zip(alone, batched, strict=True)):
            obs = (rng.integers(0, 20, 2) if task != "cp"
                   else (rng.random(task_obj.dim) < 0.1).astype(np.float32))
            senders = [int(task_obj.topology.links[li][0]) for li in a.slots if li >= 0]
            body = {"t": t, "n": len(senders), "stale": []}
            for r in (a, b):
                for s in senders:
                    cell = (e * 37 + s * 11 + t) % task_obj.dim
                    v = np.zeros(task_obj.dim, np.float32)
                    v[cell] = 1.0
                    h = Header(Kind.DATA, s, agent, t, 0, 0, Encoding.F32, e, 0)
                    r.on_data(h, v)
                r.on_obs(t, obs)
            want[e] = a.on_end(t, body)
            assert b.on_end(t, body) is None
        assert len(queued) == 1
        queued.pop()()
        for e in want:
            assert np.array_equal(got[e], want[e]), (t, e)
