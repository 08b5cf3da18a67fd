"""The realtime schedule (agentcomm.protocol.realtime) in virtual time: one rule implementation.

The same copies go through a lockstep :class:`ProxyEpisode` and through a
:class:`RealtimeChannel` on a :class:`VirtualClock`.  With a latency that is a whole number of
steps (so that every timer lands on its decided arrival step), what each receiver has at its
deadline under realtime is, step for step and link for link, what lockstep hands it: same send
step, same copy, same (truncated, corrupted, stale) content.  No sleeping: the clock jumps.
"""

from __future__ import annotations

from collections.abc import Callable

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


def _held_at_deadline(t: int, inbox: dict[int, dict[int, tuple]], link_of: dict, got: dict
                      ) -> None:
    """What each receiver holds at step ``t``'s deadline, into ``got`` per (step, link); the
    receivers then start the next step empty (as RealtimeReceiver.inbox forgets)."""
    for r, per_sender in inbox.items():
        for s, (stamp, c, values) in per_sender.items():
            got[(t, link_of[(s, r)])] = (stamp, c, values)
    inbox.clear()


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
        _held_at_deadline(t, inbox, link_of, got)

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


def _jittered(spec: EpisodeSpec, sent: list[list[bytes]],
              late_ms: Callable[[int, int], float]
              ) -> tuple[dict, list[tuple[int, int, float, float]], dict[tuple[int, int], float]]:
    """As :func:`_realtime`, but each sender puts its copies at its own time in the step
    (``late_ms(sender, step)`` after the step's tick) and they reach the proxy 0.3 ms
    later; the proxy's step begins with the last END_OF_STEP.  The receivers act at the
    ticks' deadlines (their clock is the environment's, earlier than the proxy's).  Returns
    what each receiver holds at each deadline, per release (sender, stamp, put time, release
    time), and each (sender, step)'s put time."""
    clock = VirtualClock()
    step_s = STEP_MS / 1000.0
    inbox: dict[int, dict[int, tuple]] = {}
    released: list[tuple[int, int, float, float]] = []
    current: list[float | None] = [None]

    def send(receiver: int, msg: bytes) -> None:
        h = decode_data(msg).header
        released.append((h.sender, h.stamp, put_at[(h.sender, h.stamp)], clock.now()))
        old = inbox.setdefault(receiver, {}).get(h.sender)
        if old is None or (h.stamp, -h.copy) > (old[0], -old[1]):
            inbox[receiver][h.sender] = (h.stamp, h.copy, decode_data(msg).values.tolist())

    ch = RealtimeChannel(spec, clock, send, lambda t, tx, topo: None, lambda: None,
                         sent_at=lambda: current[0])
    link_of = {(int(s), int(r)): li for li, (s, r, _) in enumerate(ch.topo.links)}
    put_at: dict[tuple[int, int], float] = {}
    got = {}

    def arrive(t: int, sender: int, put: float) -> None:
        current[0] = put
        for m in sent[t]:
            dm = decode_data(m)
            if dm.header.sender == sender:
                ch.on_data(dm.header, dm.values)
        current[0] = None
        ch.on_end(sender, t)

    def deadline(t: int) -> None:
        _held_at_deadline(t, inbox, link_of, got)

    for t in range(len(sent)):
        for s in ch.base.senders:
            put = t * step_s + late_ms(s, t) / 1000.0
            put_at[(s, t)] = put
            clock.call_at(put + 0.0003, arrive, t, s, put)
        clock.call_at((t + DEADLINE) * step_s, deadline, t)
    clock.run()
    assert ch.done and ch.late_copies == 0
    return got, released, put_at


@pytest.mark.parametrize("name", ["latency+async+loss", "jitter+loss", "everything"])
def test_copies_are_held_from_their_steps_last_put_never_early_landing_as_in_lockstep(
        name: str) -> None:
    """Senders put at different moments of the step (0.5-4 ms after the tick): every copy is
    released exactly its hold after the step's last put (so never before its own put plus
    the hold: netem holds from when a packet entered the link), not from when that put
    reached the proxy, and each receiver still holds at each deadline what lockstep hands
    it."""
    settings = SETTINGS[name]
    spec = _spec("cp", "resilient", settings, 7)
    ref = ProxyEpisode(spec)
    rng = np.random.default_rng(7)
    sent = [_copies(ref, t, rng) for t in range(ref.n_steps)]
    order = {s: k / max(1, len(ref.senders) - 1) for k, s in enumerate(ref.senders)}
    got, released, put_at = _jittered(spec, sent,
                                      lambda s, t: 0.5 + 3.5 * order[s] * (t % 3) / 2)
    want = _lockstep(spec, sent)
    assert want and got.keys() == want.keys()
    for key in want:
        assert got[key][:2] == want[key][:2], key
        assert np.array_equal(np.float32(got[key][2]), np.float32(want[key][2])), key
    if settings.stale_steps:  # stale repeats go out as the step is transmitted: not held
        return
    last = {}  # the step's last put of a copy (a sender with none in a step is not waited for)
    for (s, t), put in put_at.items():
        if any(decode_data(m).header.sender == s for m in sent[t]):
            last[t] = max(put, last.get(t, put))
    held = np.array([at - last[stamp] for _, stamp, _, at in released]) * 1000.0
    own = np.array([at - put for _, _, put, at in released]) * 1000.0
    lat, step = settings.latency_ms, STEP_MS
    hold = lat + np.round((held - lat) / step) * step  # whole steps of D4 (and jitter's) delay
    on_time = np.isclose(held, hold, atol=1e-6) & (hold > 0)
    # A copy whose jitter took its whole latency away (held 0) goes out as the proxy
    # transmits its step (the last END_OF_STEP, 0.3 ms after the step's last put, copy or
    # not).
    ends = {}
    for (_, t), put in put_at.items():
        ends[t] = max(put + 0.0003, ends.get(t, 0.0))
    at_end = np.array([at <= ends[stamp] + 1e-9 for _, stamp, _, at in released])
    assert np.all(on_time | ((held > 0) & at_end)), "released at last put + hold"
    assert on_time.mean() > 0.5
    assert np.all(own[on_time] >= hold[on_time] - 1e-6), "no copy released early"
    assert np.any(own[on_time] > hold[on_time] + 1.0)  # an earlier sender's copy waited


def test_a_sender_later_than_the_guard_keeps_its_copies_landing_step() -> None:
    """A sender that puts its copies of some steps 14 ms late (the others and the other
    steps 0.5 ms after the tick), with a 100 ms latency at 40 ms steps: released at put +
    100 ms those copies would come after the receivers' deadline (110 ms after the tick);
    they are released at the window's end (half the slack, 5 ms, before the proxy's
    deadline), earlier than put + 100 ms, and every receiver holds what lockstep with a
    two-step latency hands it (100 ms lands two steps on: released 20 ms into the step,
    before its deadline at 30 ms)."""
    extra = dict(loss=0.2, conflict=0.2)
    spec = _spec("nav", "full", ChannelSettings(latency_ms=100.0, **extra), 3)
    ls_spec = _spec("nav", "full", ChannelSettings(latency_ms=80.0, **extra), 3)
    ref = ProxyEpisode(ls_spec)
    rng = np.random.default_rng(3)
    sent = [_copies(ref, t, rng) for t in range(ref.n_steps)]
    slow = ref.senders[0]
    got, released, _ = _jittered(spec, sent,
                                 lambda s, t: 14.0 if s == slow and t % 4 == 2 else 0.5)
    want = _lockstep(ls_spec, sent)
    assert want and got.keys() == want.keys()
    for key in want:
        assert got[key][:2] == want[key][:2], key
    step_s = STEP_MS / 1000.0
    # Every copy of a step the slow sender was late in (held from the step's last put).
    late = [(stamp, at) for sender, stamp, put, at in released if stamp % 4 == 2]
    assert late
    for stamp, at in late:  # the proxy's step clock: 0.8 ms after the tick (the others)
        assert at == pytest.approx(stamp * step_s + 0.0008 + 0.105, abs=1e-9)
    on_time = [at - put for sender, stamp, put, at in released
               if stamp % 4 != 2 and at - put < 0.2]
    assert on_time and np.allclose(on_time, 0.100, atol=1e-9)


@pytest.mark.parametrize("sent_ms,start_ms,hold_ms,ahead,want_ms", [
    (1.0, 0.0, 100.0, 2, 101.0),    # on time: its own put plus the hold
    (-2.0, 0.0, 100.0, 2, 98.0),    # put before the step's nominal start
    (9.0, 0.0, 100.0, 2, 105.0),    # too late: the window's end, 5 ms before the deadline
    (-40.0, 0.0, 100.0, 2, 75.0),   # absurdly early: 5 ms after the previous deadline
    (3.0, 0.0, 108.0, 2, 108.0),    # nominal release nearer the deadline than the guard
    (3.0, 0.0, 72.0, 2, 75.0),      # ... and nearer the previous deadline: the guard
    (-3.0, 0.0, 10.0, 0, 7.0),      # lands in its own step: no earlier bound
])
def test_release_time_is_the_put_plus_the_hold_within_the_landing_window(
        sent_ms: float, start_ms: float, hold_ms: float, ahead: int, want_ms: float) -> None:
    from agentcomm.protocol.realtime import release_time
    got = release_time(sent_ms / 1000, start_ms / 1000, hold_ms / 1000, ahead, STEP_MS / 1000)
    assert got * 1000 == pytest.approx(want_ms)
