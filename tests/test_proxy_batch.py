"""The proxy's batched channel (agentcomm/protocol/batch.py) decides and emits exactly what one
ProxyEpisode per episode does, byte for byte, also when a member leaves early (issue 11)."""

from __future__ import annotations

import numpy as np
import pytest

from agentcomm.protocol.batch import ProxyBatch
from agentcomm.protocol.codec import unpack_array
from agentcomm.protocol.lockstep import (
    EnvEpisode,
    EpisodeSpec,
    ProxyEpisode,
    ReceiverEpisode,
    SenderEpisode,
    action_message,
    obs_body,
    senders_of,
)
from agentcomm.settings import ChannelSettings
from agentcomm.wire import COORDINATOR, Header, Kind, decode_control, decode_data

CHANNELS = [ChannelSettings(), ChannelSettings(loss=0.5), ChannelSettings(latency_ms=80),
            ChannelSettings(async_steps=2), ChannelSettings(stale_steps=2),
            ChannelSettings(conflict=0.3), ChannelSettings(bandwidth=0.5),
            ChannelSettings(budget=0.5),
            ChannelSettings(loss=0.3, burst=0.8)]


def one_episode(spec: EpisodeSpec) -> tuple[list[list[bytes]], list[list[tuple[int, bytes]]],
                                              dict]:
    """(senders' messages per step, the proxy's messages per step, load) of one episode run
    through the in-memory protocol with a ProxyEpisode."""
    env = EnvEpisode(spec)
    topo = env.task.topology
    senders = {s: SenderEpisode(spec, s) for s in senders_of(topo)}
    agents = {a: ReceiverEpisode(spec, a) for a in range(topo.n_agents)}
    proxy = ProxyEpisode(spec)
    sent, out = [], []
    while not env.done:
        actions, step_in, res = {}, [], None
        for node, raw in env.observe():
            _, body = decode_control(raw)
            t, obs, src = obs_body(body)
            if node in senders:
                msgs = senders[node].step(t, src)
                step_in += msgs
                for m in msgs:
                    h = Header.unpack(m)
                    if h.kind is Kind.DATA:
                        proxy.on_data(h, decode_data(m).values)
                    else:
                        res = proxy.on_end(h.sender, t) or res
            if node != COORDINATOR:
                a = agents[node].on_obs(t, obs)
                if a is not None:
                    actions[node] = a
        sent.append(step_in)
        out.append(res.messages)
        for r, raw in res.messages:
            h = Header.unpack(raw)
            if h.kind is Kind.DATA:
                agents[r].on_data(h, decode_data(raw).values)
            else:
                _, body = decode_control(raw)
                a = agents[r].on_end(body["t"], body)
                if a is not None:
                    actions[r] = a
        for a, act in actions.items():
            _, body = decode_control(action_message(spec.episode, a, env.t, act))
            env.on_action(a, body["t"], unpack_array(body["a"]))
        env.advance()
    return sent, out, proxy.load()


@pytest.mark.parametrize("task", ["cp", "nav"])
def test_a_batch_equals_one_proxy_episode_per_episode(task) -> None:
    specs = [EpisodeSpec(episode=10 + i, seed=100 + i, task=task, n_agents=4, method="full",
                         settings=c) for i, c in enumerate(CHANNELS)]
    refs = [one_episode(s) for s in specs]
    batch = ProxyBatch(specs)
    leaver = batch.members[3]
    got = {s.episode: [] for s in specs}
    n_steps = len(refs[0][0])
    for t in range(n_steps):
        if t == 5:  # a member ended early (a failed attempt): the others do not wait for it
            assert leaver.close() is None
        results = None
        for m, (sent, _, _) in zip(batch.members, refs, strict=True):
            if m.left:
                continue
            for raw in sent[t]:
                h = Header.unpack(raw)
                if h.kind is Kind.DATA:
                    m.on_data(h, decode_data(raw).values)
                else:
                    r = m.on_end(h.sender, t)
                    assert r is None or results is None
                    results = r or results
        assert results is not None, f"step {t} did not run"
        for m, res in results:
            assert res.t == t and res.tx.reason.shape[0] == 1
            got[m.spec.episode].append(res.messages)
    for m, (_, out, load) in zip(batch.members, refs, strict=True):
        if m is leaver:
            assert got[m.spec.episode] == out[:5]
            continue
        assert got[m.spec.episode] == out, m.spec.settings
        assert m.done and m.load() == load


def test_the_last_member_missing_a_step_leaving_runs_the_step() -> None:
    specs = [EpisodeSpec(episode=i, seed=7 + i, task="cp", n_agents=4, method="full",
                         settings=ChannelSettings(loss=0.5)) for i in range(2)]
    (sent0, out0, _), _ = one_episode(specs[0]), None
    batch = ProxyBatch(specs)
    a, b = batch.members
    for raw in sent0[0]:
        h = Header.unpack(raw)
        if h.kind is Kind.DATA:
            a.on_data(h, decode_data(raw).values)
        else:
            assert a.on_end(h.sender, 0) is None  # b has not ended step 0
    results = b.close()
    assert [m for m, _ in results] == [a] and results[0][1].messages == out0[0]
    assert np.all(batch.channel.load.messages[1:] == 0)
