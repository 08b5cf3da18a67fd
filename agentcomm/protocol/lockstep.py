"""The lockstep protocol as pure logic: what each role does with the messages of one episode.

No Zenoh and no I/O here: every class takes decoded messages in and returns wire messages
(bytes) out, so the whole protocol can be run and checked in one process
(:func:`run_episode_in_memory`) and the role processes are thin shells around it.

One episode, step ``t`` (docs/networked.md has the full message sequence):

1. :class:`EnvEpisode` observes: an observation for every agent on ``obs/<agent>``, and for
   every sender the task's sources of its messages (agents get them with their observation,
   the coordinator on ``obs/coordinator``).
2. :class:`SenderEpisode` composes and encodes its messages with its method and emits one wire
   DATA message per link and copy, then one END_OF_STEP, on ``tx/<sender>``.
3. :class:`ProxyEpisode`, once every sender of the episode has ended step ``t``, rebuilds the
   step's :class:`~agentcomm.core.Outgoing` (E = 1) from the payloads, runs the same
   :class:`~agentcomm.channel.Channel` as in process (``transmit`` then ``deliver``), and emits
   each handed copy on ``rx/<receiver>`` followed by an END_OF_STEP to every receiver.
4. :class:`ReceiverEpisode` (an agent), with its observation and its END_OF_STEP, builds its
   inbox row, decodes with its method, acts with the task's policy and answers on
   ``act/<agent>``.
5. The environment advances when every action is in; after the last step it scores.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, replace
from functools import lru_cache
from typing import Any

import msgpack
import numpy as np

from agentcomm.channel import Channel
from agentcomm.channel.core import ChannelParams, Delivery, Transmission
from agentcomm.core import (
    EncodeContext,
    Inbox,
    Method,
    Outgoing,
    Policy,
    PolicyInput,
    Task,
    Topology,
)
from agentcomm.methods import make_method
from agentcomm.protocol.codec import pack_array, unpack_array
from agentcomm.settings import ChannelSettings
from agentcomm.tasks import make_task
from agentcomm.tasks.policy import MessageAges, make_policy
from agentcomm.wire import (
    BITS,
    BROADCAST,
    COORDINATOR,
    ENVIRONMENT,
    Encoding,
    Header,
    Kind,
    RejectKind,
    WireError,
    control_header,
    data_f32,
    data_with_body,
    decode_control,
    encode_data,
    encode_data_body,
)

_U16 = 1 << 16
#: Sender id of what the channel proxy itself emits (its END_OF_STEP markers).
PROXY = BROADCAST
ENCODING_OF_BITS = {32: Encoding.F32, 4: Encoding.Q4}


class ProtocolError(RuntimeError):
    """A message that does not fit the protocol state (wrong step, unknown link, ...);
    ``kind`` says what kind of rejection it is (the roles count them by kind)."""

    def __init__(self, message: str, kind: RejectKind = RejectKind.OTHER) -> None:
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class EpisodeSpec:
    """Everything a role needs to take part in one episode; sent on ``ctl/start``."""

    episode: int
    seed: int
    task: str
    n_agents: int
    method: str
    settings: ChannelSettings
    task_params: dict[str, Any] = field(default_factory=dict)
    method_params: dict[str, Any] = field(default_factory=dict)
    truth: bool = False          # publish per-step ground truth (for a recorder)
    clock: str = "lockstep"
    step_ms: float = 40.0
    policy: str = "scripted"     # how the agents act (issue 17): scripted or pkg.mod:Class

    def to_body(self) -> dict[str, Any]:
        return asdict(self)

    @staticmethod
    def from_body(body: dict[str, Any]) -> EpisodeSpec:
        """The spec of a start message body (``to_body``'s inverse).  Raises WireError, or
        SettingsError (a ValueError) for channel settings that cannot be built."""
        settings = body.get("settings")
        if not isinstance(settings, dict):
            raise WireError(f"bad episode start body: settings is {type(settings).__name__}, "
                            "expected a map", RejectKind.BAD_BODY)
        try:
            return EpisodeSpec(**{**body, "settings": ChannelSettings.from_dict(settings)})
        except TypeError as exc:
            raise WireError(f"bad episode start body: {exc}", RejectKind.BAD_BODY) from None

    @staticmethod
    def ended_episode(payload: bytes) -> int:
        """The episode a ``ctl/end`` message ends, checked to come from the environment.
        Raises WireError."""
        header, _ = decode_control(payload)
        if header.sender != ENVIRONMENT:
            raise WireError(f"episode end from node {header.sender}, not from the environment",
                            RejectKind.SPOOFED_SENDER)
        return header.episode

    @staticmethod
    def from_start(payload: bytes) -> EpisodeSpec:
        """A ``ctl/start`` message, checked: from the environment, with a task, method and
        channel that can be built.  Raises WireError, ValueError, TypeError or KeyError."""
        header, body = decode_control(payload)
        if header.sender != ENVIRONMENT:
            raise WireError(f"start from node {header.sender}, not from the environment",
                            RejectKind.SPOOFED_SENDER)
        spec = EpisodeSpec.from_body(body)
        spec.task_obj(), spec.method_obj()  # validate
        if not isinstance(spec.policy, str):  # built by the agents only (their hosts have it)
            raise WireError(f"episode start names policy {spec.policy!r}, not a string",
                            RejectKind.BAD_BODY)
        return spec

    @property
    def digest(self) -> str:
        """The spec's digest (agentcomm.protocol.auth.spec_digest of its start body)."""
        from agentcomm.protocol.auth import spec_digest
        return spec_digest(self.to_body())

    @property
    def channel_settings(self) -> ChannelSettings:
        return self.settings

    def task_obj(self) -> Task:
        return _task(self.task, self.n_agents, json.dumps(self.task_params, sort_keys=True))

    def method_obj(self) -> Method:
        return _method(self.method, json.dumps(self.method_params, sort_keys=True))

    def policy_obj(self) -> Policy:
        return _policy(self.policy)


@lru_cache(maxsize=64)
def _task(name: str, n_agents: int, params: str) -> Task:
    return make_task(name, n_agents=n_agents, **json.loads(params))


@lru_cache(maxsize=64)
def _method(name: str, params: str) -> Method:
    return make_method(name, **json.loads(params))


@lru_cache(maxsize=64)
def _policy(name: str) -> Policy:
    return make_policy(name)


def senders_of(topo: Topology) -> list[int]:
    """Distinct sender nodes of a topology, in first-message order."""
    return list(dict.fromkeys(topo.message_sender))


def sources_for(topo: Topology, node: int) -> list[int]:
    """Indices of the messages node ``node`` sends."""
    return [m for m, s in enumerate(topo.message_sender) if s == node]


# ---------------------------------------------------------------------------------------------
# Environment


class EnvEpisode:
    """The world of one episode; emits observations, takes actions, advances, scores."""

    def __init__(self, spec: EpisodeSpec) -> None:
        self.spec = spec
        self.task = task = spec.task_obj()
        self.seeds = np.array([spec.seed], dtype=np.int64)
        self.world = task.reset(self.seeds)
        self.t = 0
        topo = task.topology
        self.agent_msgs = {a: sources_for(topo, a) for a in range(task.n_agents)}
        self.coord_msgs = sources_for(topo, COORDINATOR)
        self.actions: dict[int, np.ndarray] = {}
        self.obs: np.ndarray | None = None
        self.last_actions: np.ndarray | None = None

    @property
    def done(self) -> bool:
        return self.t >= self.task.n_steps

    def observe(self) -> list[tuple[int, bytes]]:
        """(node, message) pairs for step ``t``: every agent's observation (and sources), then
        the coordinator's sources when it sends anything."""
        t, ep = self.t, self.spec.episode
        obs = self.task.observe(self.world, t)
        src = self.task.sources(self.world, obs, t)
        self.obs = obs
        self.actions = {}
        out = []
        for a in range(self.task.n_agents):
            body: dict[str, Any] = {"t": t, "obs": pack_array(obs[0, a])}
            msgs = self.agent_msgs[a]
            if msgs:
                rows = src[0, msgs]
                if src is obs or (rows.shape == obs[0, a:a + 1].shape
                                  and rows.dtype == obs.dtype
                                  and np.array_equal(rows, obs[0, a:a + 1])):
                    body["src_is_obs"] = True
                else:
                    body["src"] = pack_array(rows)
            out.append((a, control(ep, t, ENVIRONMENT, a, body)))
        if self.coord_msgs:
            body = {"t": t, "src": pack_array(src[0, self.coord_msgs])}
            out.append((COORDINATOR, control(ep, t, ENVIRONMENT, COORDINATOR, body)))
        return out

    def on_action(self, agent: int, t: int, action: np.ndarray) -> bool:
        """Take one agent's action; True once every agent has acted at step ``t``."""
        if t != self.t:
            raise ProtocolError(f"action of agent {agent} for step {t} while the environment "
                                f"is at step {self.t} (episode {self.spec.episode})",
                                RejectKind.WRONG_STEP)
        if not 0 <= agent < self.task.n_agents:
            raise ProtocolError(f"action from unknown agent {agent}", RejectKind.SPOOFED_SENDER)
        self.actions[agent] = action
        return len(self.actions) == self.task.n_agents

    def missing(self) -> list[int]:
        return [a for a in range(self.task.n_agents) if a not in self.actions]

    def advance(self) -> None:
        acts = np.stack([self.actions[a] for a in range(self.task.n_agents)])[None]
        self.last_actions = acts
        self.task.advance(self.world, acts, self.t)
        self.t += 1

    def truth(self) -> dict[str, Any]:
        """Small ground-truth facts of the step just advanced (for a recorder)."""
        w = self.world.arrays
        out: dict[str, Any] = {"step": self.t - 1}
        if "pos" in w:
            out["pos"] = w["pos"][0].tolist()
            out["progress"] = w["progress"][0].tolist()
            out["goals"] = w["goals"][0].tolist()
        if "objects" in w:
            out["objects"] = w["objects"][0].tolist()
            if self.last_actions is not None:
                team = self.last_actions.max(axis=1)[0] >= 0.5
                out["team"] = np.flatnonzero(team).tolist()
        return out

    def score(self) -> dict[str, float]:
        return {k: float(v[0]) for k, v in self.task.score(self.world).items()}


def control(episode: int, t: int, sender: int, receiver: int, body: dict,
            kind: Kind = Kind.CONTROL) -> bytes:
    return _control(kind, sender, receiver, t, episode, body)


def _control(kind, sender, receiver, t, episode, body) -> bytes:
    """``encode_control`` without its decode round trip (the bodies made here are small maps
    of ints, lists and array bytes; ``test_net_lockstep`` checks the bytes are identical)."""
    packed = msgpack.packb(body, use_bin_type=True)
    return control_header(kind, sender, receiver, t, episode, len(packed)) + packed


# ---------------------------------------------------------------------------------------------
# Senders (an agent of CP, the coordinator of NAV and SEARCH)


class SenderEpisode:
    """One sender node's side of an episode: compose, encode, and put copies on ``tx``."""

    def __init__(self, spec: EpisodeSpec, node: int) -> None:
        self.spec, self.node = spec, node
        self.task = spec.task_obj()
        self.method = spec.method_obj()
        topo = self.task.topology
        self.msgs = sources_for(topo, node)
        self.links = {m: [(li, r) for li, (s, r, mm) in enumerate(topo.links) if mm == m]
                      for m in self.msgs}
        self.seq = np.zeros(topo.n_links, dtype=np.int64)
        self.budget = ChannelParams.from_settings([spec.channel_settings]).budget_bits
        # issue 10: every END_OF_STEP acknowledges the spec this sender runs (the proxy
        # hands the digests to the environment, which checks them against what it sent).
        self.digest = spec.digest
        #: The coordinator's directives per step, when a recorder wants them (issue 12):
        #: set by the node; the report bodies due wait in ``reports``.
        self.decisions: Any = None
        self.reports: list[dict[str, Any]] = []
        self.link_order = [(li, m) for li, (s, _, m) in enumerate(topo.links) if s == node]

    def step(self, t: int, src: np.ndarray) -> list[bytes]:
        """The DATA copies of step ``t`` then END_OF_STEP (always sent, even with nothing)."""
        ep = self.spec.episode
        out: list[bytes] = []
        enc = None
        if self.msgs and (self.method.copies > 0 or self.decisions is not None):
            vectors = self.task.compose(src[None])
            enc = self.method.encode(vectors, EncodeContext(step=t, budget_bits=self.budget))
        if self.decisions is not None:
            from agentcomm.protocol.decisions import coordinator_cells
            cells = coordinator_cells(enc.content[0])  # per message of this sender
            j_of = {m: j for j, m in enumerate(self.msgs)}
            self.reports += self.decisions.add(t, [cells[j_of[m]] for _, m in self.link_order])
        if enc is not None and self.method.copies > 0:
            for j, m in enumerate(self.msgs):
                for c in range(enc.sent.shape[-1]):
                    if not enc.sent[0, j, c]:
                        continue
                    n = int(enc.n[0, j, c])
                    encoding = encoding_of(int(enc.bits[0, j, c]))
                    body = encode_data_body(enc.content[0, j, :n], encoding)  # once per copy
                    for li, r in self.links[m]:
                        out.append(data_with_body(sender=self.node, receiver=r, stamp=t % _U16,
                                                  seq=int(self.seq[li]) % _U16, copy=c,
                                                  episode=ep, encoding=encoding, body=body))
                        self.seq[li] += 1
        out.append(_control(Kind.END_OF_STEP, self.node, BROADCAST, t, ep,
                            {"t": t, "copies": len(out), "d": self.digest}))
        return out


def encoding_of(bits: int) -> Encoding:
    try:
        return ENCODING_OF_BITS[bits]
    except KeyError:
        raise ProtocolError(f"a method sent {bits} bits per element; the wire carries 32 (F32) "
                            "or 4 (Q4)", RejectKind.BAD_KIND) from None


# ---------------------------------------------------------------------------------------------
# Channel proxy


@dataclass
class StepResult:
    """What the proxy did at one step: its decisions and the messages to publish."""

    t: int
    tx: Transmission
    delivery: Delivery
    messages: list[tuple[int, bytes]]  # (receiver, wire message), DATA first then END_OF_STEP


def step_messages(topo: Topology, episode: int, t: int, d: Delivery, row: int,
                  bits: np.ndarray, rx_seq: np.ndarray,
                  receivers: list[int]) -> list[tuple[int, bytes]]:
    """The wire messages of one episode's step: every handed copy (row ``row`` of the
    delivery ``d``) on its receiver's key, then an END_OF_STEP to every receiver.  ``bits``
    (L, T, C) are the bits per element the copies were sent with; ``rx_seq`` (L,) the links'
    sequence counters, advanced here.  One row of :func:`batch_step_messages`."""
    one = replace(d, **{f: getattr(d, f)[row:row + 1] for f in d.__dataclass_fields__})
    return batch_step_messages(topo, [episode], t, one, [0], bits[None], rx_seq[None],
                               receivers)[0]


def batch_step_messages(topo: Topology, episodes: list[int], t: int, d: Delivery,
                        rows: list[int], bits: np.ndarray, rx_seq: np.ndarray,
                        receivers: list[int]) -> list[list[tuple[int, bytes]]]:
    """:func:`step_messages` of several rows of one delivery at once (row ``rows[k]`` is
    episode ``episodes[k]``; ``bits`` (E, L, T, C) and ``rx_seq`` (E, L) are the rows'
    arrays): the same messages, in the same order, with the delivery's arrays read once for
    every row and each END_OF_STEP body packed once per step for all rows alike (issue 11:
    the per-row array work was most of a proxy batch's step for tasks with few copies)."""
    out: list[list[tuple[int, bytes]]] = []
    if not rows:
        return out
    row_of = np.asarray(rows, dtype=np.int64)
    k_, li_ = np.nonzero(d.present[row_of])  # by row, then by link: step_messages' order
    e_ = row_of[k_]
    ss_ = d.send_step[e_, li_]
    cp_ = d.copy[e_, li_]
    bits_of = bits[e_, li_, ss_, cp_].tolist()
    seqs = rx_seq[e_, li_].tolist()
    rx_seq[e_, li_] += 1  # (row, link) pairs are distinct
    kk, ll, ee = k_.tolist(), li_.tolist(), e_.tolist()
    send_steps, copies = ss_.tolist(), cp_.tolist()
    kepts, stales = d.kept[e_, li_].tolist(), d.stale[e_, li_].tolist()
    content = d.content
    f32 = content.dtype == np.float32
    links = topo.links
    bodies: dict[tuple, bytes] = {}  # (n, stale senders) -> the END_OF_STEP body
    end = Kind.END_OF_STEP
    j, total = 0, len(kk)
    for k, episode in enumerate(episodes):
        messages: list[tuple[int, bytes]] = []
        stale: dict[int, list[int]] = {r: [] for r in receivers}
        count = dict.fromkeys(receivers, 0)
        while j < total and kk[j] == k:
            li = ll[j]
            s, r, _ = links[li]
            sc, kept = send_steps[j], kepts[j]
            values = content[ee[j], li, :kept]
            if f32 and bits_of[j] == 32:
                messages.append((r, data_f32(s, r, sc, seqs[j], copies[j], episode, values)))
            else:
                messages.append((r, encode_data(sender=s, receiver=r, stamp=sc % _U16,
                                                seq=seqs[j] % _U16, copy=copies[j],
                                                episode=episode, values=values,
                                                encoding=encoding_of(bits_of[j]))))
            count[r] += 1
            if stales[j]:
                stale[r].append(s)
            j += 1
        for r in receivers:
            key = (count[r], tuple(stale[r]))
            body = bodies.get(key)
            if body is None:
                body = bodies[key] = msgpack.packb({"t": t, "n": count[r], "stale": stale[r]},
                                                   use_bin_type=True)
            messages.append((r, control_header(end, PROXY, r, t, episode, len(body)) + body))
        out.append(messages)
    return out


class ProxyEpisode:
    """The channel of one episode: copies in from ``tx``, deliveries out on ``rx``."""

    def __init__(self, spec: EpisodeSpec) -> None:
        self.spec = spec
        task = spec.task_obj()
        method = spec.method_obj()
        self.topo = topo = task.topology
        self.n_steps, self.dim = task.n_steps, task.dim
        self.channel = Channel([spec.channel_settings], np.array([spec.seed], np.int64), topo,
                               task.n_steps, method.copies, task.dim)
        self.copies = self.channel.copies
        self.senders = senders_of(topo)
        self.link_of = {(s, r): li for li, (s, r, _) in enumerate(topo.links)}
        self.receivers = list(range(topo.n_agents))
        self.pending: dict[int, list[tuple[Header, np.ndarray]]] = {s: [] for s in self.senders}
        self.ended: set[int] = set()
        self.t = 0
        self.bits = np.zeros((topo.n_links, max(task.n_steps, 1), self.copies), np.int64)
        self.rx_seq = np.zeros(topo.n_links, dtype=np.int64)
        self.sent_slots = 0

    @property
    def done(self) -> bool:
        return self.t >= self.n_steps

    def on_data(self, header: Header, values: np.ndarray) -> None:
        if header.sender not in self.pending:
            raise ProtocolError(f"DATA from node {header.sender}, which sends nothing in "
                                f"episode {self.spec.episode}", RejectKind.SPOOFED_SENDER)
        if (header.sender, header.receiver) not in self.link_of:
            raise ProtocolError(f"DATA on unknown link {header.sender}->{header.receiver}",
                                RejectKind.SPOOFED_SENDER)
        if header.copy >= self.copies:
            raise ProtocolError(f"DATA copy {header.copy} but the method sends {self.copies}",
                                RejectKind.BAD_BODY)
        if header.sender in self.ended:
            raise ProtocolError(f"DATA from node {header.sender} after its END_OF_STEP "
                                f"of step {self.t}", RejectKind.REPLAY)
        self.pending[header.sender].append((header, values))

    def on_end(self, sender: int, t: int) -> StepResult | None:
        """A sender ended step ``t``; once all have, run the channel for the step."""
        return self._step() if self.end_of_step(sender, t) else None

    def end_of_step(self, sender: int, t: int) -> bool:
        """Count ``sender``'s END_OF_STEP of step ``t``: True once every sender has ended it
        (then :meth:`transmit_step` takes the step)."""
        if t != self.t:
            raise ProtocolError(f"END_OF_STEP of node {sender} for step {t} while the proxy "
                                f"is at step {self.t} (episode {self.spec.episode})",
                                RejectKind.WRONG_STEP)
        if sender not in self.pending:
            raise ProtocolError(f"END_OF_STEP from node {sender}, not a sender here",
                                RejectKind.SPOOFED_SENDER)
        self.ended.add(sender)
        return len(self.ended) >= len(self.senders)

    def transmit_step(self) -> tuple[int, Transmission, dict[tuple[int, int], np.ndarray]]:
        """The channel's decisions for the step every sender has ended (``transmit``), and
        the vector of every copy sent, by (link, copy); collection moves to the next step."""
        t = self.t
        out = self.outgoing()
        tx = self.channel.transmit(t, out)
        self.bits[:, t, :] = tx.bits[0]
        self.sent_slots += int(out.sent.any(axis=-1).sum()) if out.sent.size else 0
        values = {(self.link_of[(h.sender, h.receiver)], h.copy): v
                  for datas in self.pending.values() for h, v in datas}
        for s in self.senders:
            self.pending[s] = []
        self.ended = set()
        self.t += 1
        return t, tx, values

    def data_message(self, li: int, send_step: int, copy: int, content: np.ndarray) -> bytes:
        """The DATA message handing ``content`` of a copy on link ``li`` to its receiver (the
        link's next sequence number)."""
        s, r, _ = self.topo.links[li]
        bits = int(self.bits[li, send_step, copy])
        seq = int(self.rx_seq[li])
        self.rx_seq[li] += 1
        if bits == 32 and content.dtype == np.float32 and content.ndim == 1:
            # The realtime proxy's releases: one struct pack, the same bytes (issue 11).
            return data_f32(s, r, send_step, seq, copy, self.spec.episode, content)
        return encode_data(sender=s, receiver=r, stamp=send_step % _U16, seq=seq % _U16,
                           copy=copy, episode=self.spec.episode, values=content,
                           encoding=encoding_of(bits))

    def outgoing(self) -> Outgoing:
        m, c, d = self.topo.n_messages, self.copies, self.dim
        content = np.zeros((1, m, d), dtype=np.float32)
        sent = np.zeros((1, m, c), dtype=bool)
        n = np.zeros((1, m, c), dtype=np.int64)
        bits = np.zeros((1, m, c), dtype=np.int64)
        lm = self.topo.link_message
        for datas in self.pending.values():
            for h, v in datas:
                mi = lm[self.link_of[(h.sender, h.receiver)]]
                k = len(v)
                sent[0, mi, h.copy] = True
                n[0, mi, h.copy] = k
                bits[0, mi, h.copy] = BITS[h.encoding]
                if k:
                    content[0, mi, :k] = v
        return Outgoing(content, sent, n, bits)

    def _step(self) -> StepResult:
        t, tx, _ = self.transmit_step()
        d = self.channel.deliver(t)
        messages = step_messages(self.topo, self.spec.episode, t, d, 0, self.bits, self.rx_seq,
                                 self.receivers)
        return StepResult(t, tx, d, messages)

    def load(self) -> dict[str, Any]:
        ld = self.channel.load
        return {"messages": int(ld.messages[0]), "payload_bits": int(ld.payload_bits[0]),
                "wire_bytes": int(ld.wire_bytes[0]), "sent_slots": self.sent_slots,
                "n_steps": self.n_steps, "n_messages": self.topo.n_messages}


# ---------------------------------------------------------------------------------------------
# Receivers (agents)


class ReceiverEpisode:
    """One agent's side of an episode: inbox, decode, act."""

    def __init__(self, spec: EpisodeSpec, agent: int, batch: ActBatch | None = None) -> None:
        self.spec, self.agent = spec, agent
        self.batch = batch
        self.task = task = spec.task_obj()
        self.method = spec.method_obj()
        self.policy = spec.policy_obj()
        topo = task.topology
        self.slots = topo.inbox_links[agent]
        self.slot_of = {int(topo.links[li][0]): k for k, li in enumerate(self.slots) if li >= 0}
        self.k = len(self.slots)
        self.state = self.method.init_state(1, 1, self.k, task.dim)
        self.ages = MessageAges(1, 1, self.k) if self.policy.uses_age else None
        self.seeds = np.array([spec.seed], dtype=np.int64)
        self.agents = np.array([agent], dtype=np.int64)
        self.t = 0
        self.obs: dict[int, np.ndarray] = {}
        self.rx: list[tuple[Header, np.ndarray]] = []
        self.ended: dict[int, dict] = {}
        #: What it decodes, per step, when a recorder wants it (issue 12; set by the node):
        #: an agentcomm.protocol.decisions.AgentDecisions.
        self.decisions: Any = None

    @property
    def done(self) -> bool:
        return self.t >= self.task.n_steps

    def on_obs(self, t: int, obs: np.ndarray) -> np.ndarray | None:
        if t != self.t:
            raise ProtocolError(f"agent {self.agent}: observation for step {t} at step {self.t}",
                                RejectKind.WRONG_STEP)
        self.obs[t] = obs
        return self._try_act()

    def on_data(self, header: Header, values: np.ndarray) -> None:
        if header.sender not in self.slot_of:
            raise ProtocolError(f"agent {self.agent}: DATA from {header.sender}, not one of its "
                                "senders", RejectKind.SPOOFED_SENDER)
        self.rx.append((header, values))

    def on_end(self, t: int, body: dict) -> np.ndarray | None:
        if t != self.t:
            raise ProtocolError(f"agent {self.agent}: END_OF_STEP for step {t} at step {self.t}",
                                RejectKind.WRONG_STEP)
        if body.get("n") != len(self.rx):
            raise ProtocolError(f"agent {self.agent}: END_OF_STEP of step {t} announces "
                                f"{body.get('n')} deliveries, {len(self.rx)} arrived",
                                RejectKind.LENGTH)
        self.ended[t] = body
        return self._try_act()

    def inbox(self, stale_senders: list[int]) -> Inbox:
        k, d = self.k, self.task.dim
        present = np.zeros((1, 1, k), bool)
        stamp = np.zeros((1, 1, k), np.int64)
        stale = np.zeros((1, 1, k), bool)
        n = np.zeros((1, 1, k), np.int64)
        content = np.zeros((1, 1, k, d), np.float32)
        for h, v in self.rx:
            j = self.slot_of[h.sender]
            present[0, 0, j] = True
            stamp[0, 0, j] = h.stamp
            n[0, 0, j] = len(v)
            content[0, 0, j, : len(v)] = v
        for s in stale_senders:
            stale[0, 0, self.slot_of[s]] = True
        return Inbox(present, stamp, stale, n, content)

    def _try_act(self) -> np.ndarray | None:
        t = self.t
        if t not in self.obs or t not in self.ended:
            return None
        inbox = self.inbox(self.ended.pop(t).get("stale", []))
        received = self.method.decode(self.state, inbox, t)
        age = self.ages.update(inbox, t) if self.ages is not None else None
        obs = self.obs.pop(t)
        if self.decisions is not None and self.batch is None:  # a batch does it for many
            self.decisions.decoded(t, obs, received)
        self.rx = []
        self.t += 1
        if self.batch is not None:
            self.batch.add(self, t, obs, received, age)
            return None
        x = PolicyInput(obs[None, None], received, self.seeds, self.agents, t, age)
        return self.policy.act(self.task, x)[0, 0]


class ActBatch:
    """The actions of one agent in many episodes, computed together.

    ``task.act`` is vectorised over episodes and pure per row, so the agents of the episodes
    that become ready within one event-loop iteration (with ``--concurrency`` they move in
    step) act in one call per (task, step): the rows are exactly the one-episode actions, at a
    tenth of the cost.  ``schedule(fn)`` runs ``fn`` after the current batch of messages;
    ``publish(episode, step, action)`` sends each action.
    """

    def __init__(self, publish, schedule, on_error=None) -> None:
        self.publish, self.schedule, self.on_error = publish, schedule, on_error
        self.items: list[tuple[ReceiverEpisode, int, np.ndarray, np.ndarray, Any]] = []

    def add(self, r: ReceiverEpisode, t: int, obs: np.ndarray, received: np.ndarray,
            age: np.ndarray | None = None) -> None:
        if not self.items:
            self.schedule(self.run)
        self.items.append((r, t, obs, received, age))

    def run(self) -> None:
        items, self.items = self.items, []
        groups: dict[tuple[int, int], list] = {}
        for item in items:
            groups.setdefault((id(item[0].task), id(item[0].policy), item[1]), []).append(item)
        for (_, _, t), group in groups.items():
            try:
                first = group[0][0]
                obs = np.stack([item[2] for item in group])[:, None]
                received = np.concatenate([item[3] for item in group], axis=0)
                seeds = np.array([item[0].spec.seed for item in group], dtype=np.int64)
                age = None if group[0][4] is None else \
                    np.concatenate([item[4] for item in group], axis=0)
                x = PolicyInput(obs, received, seeds, first.agents, t, age)
                actions = first.policy.act(first.task, x)
                if first.decisions is not None:  # issue 12: what each decided, in one call
                    from agentcomm.protocol.decisions import agent_values
                    values = agent_values(first.task.name, obs, received, actions, seeds,
                                          first.agents, t)
                    for item, v in zip(group, values, strict=True):
                        if item[0].decisions is not None:
                            item[0].decisions.given(t, v[0])
            except Exception as exc:  # noqa: BLE001 - a role must report, not die silently
                if self.on_error is None:
                    raise
                self.on_error(exc)
                continue
            for item, a in zip(group, actions, strict=True):
                self.publish(item[0].spec.episode, t, a[0])


def action_message(episode: int, agent: int, t: int, action: np.ndarray,
                   digest: str | None = None,
                   timing: dict[str, int] | None = None) -> bytes:
    """An agent's action; ``digest`` (issue 10) acknowledges the spec the agent runs; under
    the realtime clock ``timing`` may say that it acted after its deadline (``late``) or that
    copies reached it for another step than theirs (``mistimed``), protocol/fidelity.py."""
    body: dict[str, Any] = {"t": t, "a": pack_array(action), **(timing or {})}
    if digest is not None:
        body["d"] = digest
    return control(episode, t, agent, ENVIRONMENT, body)


def obs_body(body: dict) -> tuple[int, np.ndarray, np.ndarray | None]:
    """(t, observation, sources or None) of an ``obs/<agent>`` body."""
    t = body.get("t")
    if type(t) is not int:
        raise WireError(f"observation body has no integer step t ({t!r})", RejectKind.BAD_BODY)
    obs = unpack_array(body["obs"]) if "obs" in body else None
    if body.get("src_is_obs"):
        src = obs[None]
    else:
        src = unpack_array(body["src"]) if "src" in body else None
    return t, obs, src


# ---------------------------------------------------------------------------------------------
# The whole protocol in one process (tests and profiling)


def run_episode_in_memory(spec: EpisodeSpec) -> tuple[dict[str, float], dict[str, Any]]:
    """Run one episode through the wire messages of every role, without Zenoh.

    Returns the environment's scores and the proxy's load: equal to ``run_batch`` for the
    same seed and settings, which the conformance tests check.
    """
    from agentcomm.wire import decode_control, decode_data

    env = EnvEpisode(spec)
    topo = env.task.topology
    proxy = ProxyEpisode(spec)
    senders = {s: SenderEpisode(spec, s) for s in senders_of(topo)}
    agents = {a: ReceiverEpisode(spec, a) for a in range(topo.n_agents)}

    def to_proxy(msgs: list[bytes]) -> list[tuple[int, bytes]]:
        outs = []
        for raw in msgs:
            h = Header.unpack(raw)
            if h.kind is Kind.DATA:
                dm = decode_data(raw)
                proxy.on_data(dm.header, dm.values)
            else:
                _, body = decode_control(raw)
                res = proxy.on_end(h.sender, body["t"])
                if res is not None:
                    outs.extend(res.messages)
        return outs

    while not env.done:
        deliveries: list[tuple[int, bytes]] = []
        actions: dict[int, np.ndarray] = {}
        for node, raw in env.observe():
            _, body = decode_control(raw)
            t, obs, src = obs_body(body)
            if node in senders:
                deliveries += to_proxy(senders[node].step(t, src))
            if node != COORDINATOR:
                a = agents[node].on_obs(t, obs)
                if a is not None:
                    actions[node] = a
        for r, raw in deliveries:
            h = Header.unpack(raw)
            if h.kind is Kind.DATA:
                dm = decode_data(raw)
                agents[r].on_data(dm.header, dm.values)
            else:
                _, body = decode_control(raw)
                a = agents[r].on_end(body["t"], body)
                if a is not None:
                    actions[r] = a
        t = env.t
        for a, act in actions.items():
            raw = action_message(spec.episode, a, t, act)
            _, body = decode_control(raw)
            env.on_action(a, body["t"], unpack_array(body["a"]))
        if env.missing():
            raise ProtocolError(f"agents {env.missing()} did not act at step {t}")
        env.advance()
    return env.score(), proxy.load()
