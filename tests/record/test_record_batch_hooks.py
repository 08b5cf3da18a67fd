"""The recorder's batch hooks (issue 11): one call for every row of a proxy batch's step
writes exactly the tx and rx records, and keeps the same scene, as one call per episode."""

from __future__ import annotations

import numpy as np
import pytest

from agentcomm.channel import Channel
from agentcomm.core import Outgoing
from agentcomm.protocol.batch import _row
from agentcomm.protocol.lockstep import EpisodeSpec
from agentcomm.record import schemas as S
from agentcomm.record.reader import messages
from agentcomm.record.writer import Recorder
from agentcomm.settings import ChannelSettings as C

CHANNELS = [C(loss=0.5), C(latency_ms=80.0, stale_steps=2), C(conflict=0.3, async_steps=1),
            C(bandwidth=0.5), C()]


@pytest.mark.parametrize("task", ["nav", "cp"])
def test_batch_hooks_write_what_one_call_per_episode_writes(tmp_path, task):
    specs = [EpisodeSpec(episode=20 + i, seed=300 + i, task=task, n_agents=4, method="full",
                         settings=c) for i, c in enumerate(CHANNELS)]
    t_obj, m_obj = specs[0].task_obj(), specs[0].method_obj()
    topo = t_obj.topology
    ch = Channel([s.channel_settings for s in specs], np.array([s.seed for s in specs]), topo,
                 t_obj.n_steps, m_obj.copies, t_obj.dim)
    rng = np.random.default_rng(5)
    e, m, c, d = len(specs), topo.n_messages, ch.copies, t_obj.dim
    recs = {name: Recorder(tmp_path / f"{name}.mcap", clock=lambda ep, t: 10**9 * (t + 1))
            for name in ("batch", "each")}
    for r in recs.values():
        for s in specs:
            r.on_episode_spec(s.episode, s.to_body())
            r.on_episode_start(s.episode, s.seed, s.settings.to_dict())
    rows: list[int | None] = [s.episode for s in specs]
    rows[1] = None  # a member that left the batch: its row is not recorded
    for t in range(8):
        content = np.zeros((e, m, d), np.float32)
        hot = rng.integers(0, d, size=(e, m))
        np.put_along_axis(content, hot[..., None], 1.0, axis=-1)  # one-hot directives
        sent = rng.random((e, m, c)) < 0.8
        n = np.where(sent, d, 0).astype(np.int64)
        tx = ch.transmit(t, Outgoing(content, sent, n, np.where(sent, 32, 0)))
        dl = ch.deliver(t)
        recs["batch"].on_transmit_batch(rows, t, tx, topo)
        recs["batch"].on_deliver_batch(rows, t, dl, topo)
        for i, ep in enumerate(rows):
            if ep is not None:
                recs["each"].on_transmit(ep, t, _row(tx, i), topo)
                recs["each"].on_deliver(ep, t, _row(dl, i), topo)
        for r in recs.values():  # the scene's link colours come from the hooks' flags
            r.on_truth(specs[0].episode, t, {"step": t})
    got = {}
    for name, r in recs.items():
        r.close()
        got[name] = {topic: [m.data for m in messages(r.path, {topic})]
                     for topic in (S.TOPIC_TX, S.TOPIC_RX, S.TOPIC_SCENE)}
    assert got["batch"][S.TOPIC_TX] and got["batch"][S.TOPIC_RX]
    assert any(b'"corrupted"' in x for x in got["batch"][S.TOPIC_RX])
    assert not any(b'"episode":21,' in x for x in got["batch"][S.TOPIC_TX])
    assert got["batch"] == got["each"]
