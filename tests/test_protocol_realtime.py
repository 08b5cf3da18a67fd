"""The realtime schedule (agentcomm.protocol.realtime) in virtual time: one rule implementation.

The same copies go through a lockstep :class:`ProxyEpisode` and through a
:class:`RealtimeChannel` on a :class:`VirtualClock`.  With a latency that is a whole number of
steps (so that every timer lands on its decided arrival step), what each receiver has at its
deadline under realtime is, step for step and link for link, what lockstep hands it: same send
step, same copy, same (truncated, corrupted, stale) content.  No sleeping: the clock jumps.
"""

from __future__ import annotations

import numpy as np
import pytest

from agentcomm.protocol.clock import VirtualClock
from agentcomm.protocol.lockstep import EpisodeSpec, ProxyEpisode
from agentcomm.protocol.realtime import DEADLINE, RealtimeChannel, RealtimeReceiver
from agentcomm.settings import ChannelSettings
from agentcomm.wire import Encoding, decode_data, encode_data

STEP_MS = 40.0
SETTINGS = {
    "latency+async+loss": ChannelSettings(latency_ms=80.0, async_steps=2, loss=0.3),
    "stale+conflict": ChannelSettings(stale_steps=3, conflict=0.2, loss=0.2),
    "gilbert+budget": ChannelSettings(loss=0.4, burst=0.8, budget=1.0),
    "bandwidth+stale+async": ChannelSettings(bandwidth=0.5, stale_steps=2, async_steps=2),
    # Reordered copies under stale memory: an older copy refreshes a newer memory.
    "stale+reordering": ChannelSettings(stale_steps=2, async_steps=3, loss=0.3),
    # Channel models of docs/channel-models.md that act per copy: bit errors on the wire
    # message (payload flips decoded, header flips dropped), per-message conflict, jitter.
    "ber+message-conflict+stale": ChannelSettings(ber=2e-4, conflict=0.3,
                                                  conflict_mode="message", stale_steps=2),
    "jitter+loss": ChannelSettings(latency_ms=80.0, jitter_ms=40.0, loss=0.2),
    "duplicates+reorder": ChannelSettings(duplicate=0.3, reorder=0.2, latency_ms=80.0,
                                          async_steps=2),
    "rate-limited queue": ChannelSettings(rate_bps=20000.0, queue_bytes=3000, stale_steps=1),
    "everything": ChannelSettings(latency_ms=40.0, loss=0.2, bandwidth=0.5, async_steps=1,
                                  stale_steps=2, conflict=0.1),
}


def _spec(task: str, method: str, settings: ChannelSettings, seed: int) -> EpisodeSpec:
    return EpisodeSpec(episode=3, seed=seed, task=task, n_agents=4, method=method,
                       settings=settings, clock="realtime", step_ms=STEP_MS)


def _copies(ep: ProxyEpisode, t: int, rng: np.random.Generator) -> list[bytes]:
    """What the senders send at step ``t``: most copies of every message (each to every
    receiver of that message, as a sender does): prefixes of random length of one seeded
    random vector per message (so truncation and budgets bite)."""
    out = []
    lm = ep.topo.link_message
    for m in range(ep.topo.n_messages):
        vector = rng.random(ep.dim).astype(np.float32)  # the message; its copies are prefixes
        for c in range(ep.copies):
            if rng.random() < 0.15:
                continue
            values = vector[: int(rng.integers(1, ep.dim + 1))]
            for li in np.flatnonzero(lm == m):
                s, r, _ = ep.topo.links[li]
                out.append(encode_data(sender=int(s), receiver=int(r), stamp=t, seq=0, copy=c,
                                       episode=ep.spec.episode, encoding=Encoding.F32,
                                       values=values))
    return out


def _lockstep(spec: EpisodeSpec, sent: list[list[bytes]]) -> dict:
    """(step, link) -> (send step, copy, content) of what lockstep hands."""
    ep = ProxyEpisode(spec)
    got = {}
    for t, msgs in enumerate(sent):
        for m in msgs:
            dm = decode_data(m)
            ep.on_data(dm.header, dm.values)
        res = None
        for s in ep.senders:
            res = ep.on_end(s, t)
        d = res.delivery
        for li in np.flatnonzero(d.present[0]):
            got[(t, int(li))] = (int(d.send_step[0, li]), int(d.copy[0, li]),
                                 d.content[0, li, : int(d.kept[0, li])].tolist())
    return got


def _realtime(spec: EpisodeSpec, sent: list[list[bytes]]) -> tuple[dict, RealtimeChannel]:
    """The same copies through the realtime schedule in virtual time; per receiver, what it
    holds at each step's deadline (the newest stamp per sender, as RealtimeReceiver keeps)."""
    clock = VirtualClock()
    step_s = STEP_MS / 1000.0
    finished = []
    inbox: dict[int, dict[int, tuple]] = {}

    def send(receiver: int, msg: bytes) -> None:
        dm = decode_data(msg)
        h = dm.header
        old = inbox.setdefault(receiver, {}).get(h.sender)
        # As RealtimeReceiver: the newest stamp, then the lowest copy index (stamps stay far
        # below the 16-bit wrap here).
        if old is None or (h.stamp, -h.copy) > (old[0], -old[1]):
            inbox[receiver][h.sender] = (h.stamp, h.copy, dm.values.tolist())

    ch = RealtimeChannel(spec, clock, send, lambda t, tx, topo: None,
                         lambda: finished.append(clock.now()))
    link_of = {(int(s), int(r)): li for li, (s, r, _) in enumerate(ch.topo.links)}
    got = {}

    def tick(t: int) -> None:
        for m in sent[t]:
            dm = decode_data(m)
            ch.on_data(dm.header, dm.values)
        for s in ch.base.senders:
            ch.on_end(s, t)

    def deadline(t: int) -> None:
        for r, per_sender in inbox.items():
            for s, (stamp, c, values) in per_sender.items():
                got[(t, link_of[(s, r)])] = (stamp, c, values)
        inbox.clear()

    for t in range(len(sent)):
        clock.call_at(t * step_s, tick, t)
        clock.call_at((t + DEADLINE) * step_s, deadline, t)
    clock.run()
    assert finished and ch.done
    return got, ch


@pytest.mark.parametrize("name", list(SETTINGS))
@pytest.mark.parametrize("task,method", [("nav", "full"), ("cp", "resilient"),
                                         ("search", "compressed")])
def test_realtime_hands_what_lockstep_hands(name: str, task: str, method: str) -> None:
    settings = SETTINGS[name]
    for seed in (1, 2):
        spec = _spec(task, method, settings, seed)
        rng = np.random.default_rng(seed)
        ref = ProxyEpisode(spec)
        sent = [_copies(ref, t, rng) for t in range(ref.n_steps)]
        want = _lockstep(spec, sent)
        got, ch = _realtime(spec, sent)
        assert want, "nothing was delivered: the test would show nothing"
        assert got.keys() == want.keys()
        for key in want:
            ws, wc, wv = want[key]
            gs, gc, gv = got[key]
            assert (gs, gc) == (ws, wc), (key, want[key][:2], got[key][:2])
            assert np.array_equal(np.float32(gv), np.float32(wv)), key
        load = ch.load()
        fidelity = load.pop("fidelity")  # the proxy's timing (issue 11): on time here
        assert load == ProxyEpisodeLoad.of(spec, sent)
        assert fidelity["late_copies"] == 0 and fidelity["max_lateness_ms"] <= 1e-6


class ProxyEpisodeLoad:
    @staticmethod
    def of(spec: EpisodeSpec, sent: list[list[bytes]]) -> dict:
        ep = ProxyEpisode(spec)
        for t, msgs in enumerate(sent):
            for m in msgs:
                dm = decode_data(m)
                ep.on_data(dm.header, dm.values)
            for s in ep.senders:
                ep.on_end(s, t)
        return ep.load()


def test_copies_are_held_for_the_latency_in_milliseconds_plus_whole_steps_of_delay() -> None:
    """--latency-ms 50 at 40 ms steps: D1 is held in milliseconds (50 ms, not 2 steps), D4's
    extra delay in steps of 40 ms."""
    spec = _spec("nav", "full", ChannelSettings(latency_ms=50.0, async_steps=2), 5)
    ref = ProxyEpisode(spec)
    rng = np.random.default_rng(0)
    sent = [_copies(ref, t, rng) for t in range(ref.n_steps)]
    _, ch = _realtime(spec, sent)
    holds = np.round(np.array(ch.holds) * 1000.0, 6)
    assert set(holds) <= {50.0, 90.0, 130.0} and {50.0, 90.0, 130.0} <= set(holds)


def test_a_receiver_acts_at_its_deadline_with_the_newest_copy_per_sender() -> None:
    spec = _spec("nav", "full", ChannelSettings(), 9)
    clock = VirtualClock()
    acted: list[tuple[float, int]] = []
    r = RealtimeReceiver(spec, 0, clock, lambda ep, t, a, timing: acted.append((clock.now(), t)))
    topo = r.task.topology
    sender = next(int(topo.links[li][0]) for li in r.slots if li >= 0)
    r.on_obs(0, np.zeros(1, np.float32))  # sets the deadline timer (not run here)
    for stamp in (0, 2, 1):  # out of order: the newest stamp wins
        h = decode_data(encode_data(sender=sender, receiver=0, stamp=stamp, seq=stamp, copy=0,
                                    episode=3, encoding=Encoding.F32,
                                    values=np.full(3, stamp, np.float32))).header
        r.on_data(h, np.full(3, stamp, np.float32))
    inbox = r.inbox()
    j = r.slot_of[sender]
    assert inbox.present[0, 0, j] and inbox.stamp[0, 0, j] == 2
    assert not r.inbox().present.any()  # forgotten once taken
    assert clock.next_deadline() == pytest.approx(DEADLINE * STEP_MS / 1000.0)


def test_a_latency_between_steps_lands_in_the_first_step_whose_deadline_follows() -> None:
    """50 ms at 40 ms steps: released 10 ms into the next step, before its deadline (30 ms),
    so realtime hands what lockstep hands with a one-step latency (same draws otherwise),
    stale memory and conflicting evidence included."""
    extra = dict(async_steps=2, stale_steps=2, conflict=0.2, loss=0.2)
    for seed in (4, 5):
        rt_spec = _spec("cp", "resilient", ChannelSettings(latency_ms=50.0, **extra), seed)
        ls_spec = _spec("cp", "resilient", ChannelSettings(latency_ms=40.0, **extra), seed)
        rng = np.random.default_rng(seed)
        ref = ProxyEpisode(ls_spec)
        sent = [_copies(ref, t, rng) for t in range(ref.n_steps)]
        want = _lockstep(ls_spec, sent)
        got, _ = _realtime(rt_spec, sent)
        assert want and got.keys() == want.keys()
        for key in want:
            assert got[key][:2] == want[key][:2], key
            assert np.array_equal(np.float32(got[key][2]), np.float32(want[key][2])), key
