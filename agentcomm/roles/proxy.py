"""The channel proxy process: every copy on ``tx/*`` goes through the channel rules here.

Per episode it keeps one :class:`~agentcomm.protocol.lockstep.ProxyEpisode` (one
:class:`~agentcomm.channel.Channel` with E = 1, so every draw is the in-process one).  When
every sender of an episode has ended a step, the proxy runs the channel for it and publishes
the handed copies on ``rx/<receiver>`` followed by an END_OF_STEP to every receiver.  After
the last step it publishes the episode's load on ``ctl/load``.

Issue 10: starts are taken only from the published plan (as in the nodes), and the load
report carries the digest of the proxy's spec and the digests every sender acknowledged in
its END_OF_STEPs, which the environment checks against the spec it sent.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from agentcomm.channel.schedule import live_settings, rescheduled, with_live_changes
from agentcomm.protocol.admission import PlanGate
from agentcomm.protocol.batch import BatchMember, ProxyBatch, RowResult, batch_key
from agentcomm.protocol.decisions import report_fields, report_rows, unpack_report
from agentcomm.protocol.hooks import NullObserver, ProxyObserver
from agentcomm.protocol.hostile import (
    SequenceGuard,
    check_final_report,
    final_ack,
    reject_unstarted,
    rejection_report,
)
from agentcomm.protocol.live import LiveControl, parse_request
from agentcomm.protocol.lockstep import (
    PROXY,
    EpisodeSpec,
    ProtocolError,
    ProxyEpisode,
    StepResult,
    control,
)
from agentcomm.protocol.realtime import RealtimeChannel
from agentcomm.settings import ChannelSettings, SettingsError
from agentcomm.transport.keys import node_id
from agentcomm.transport.runtime import RoleConfig, Runtime, log
from agentcomm.wire import (
    COORDINATOR,
    ENVIRONMENT,
    Encoding,
    Header,
    Kind,
    RejectKind,
    WireError,
    decode_control,
    decode_data,
    encode_control,
    read_f32_data,
)

MAX_EARLY = 100_000
#: Longest wait at the run's end for decision reports still on their way (issue 12).
DRAIN_S = 5.0
#: How long the proxy waits after the stop for the other roles to exit (and hand over
#: their final rejection counts).
FINALS_S = 5.0


class Proxy:
    def __init__(self, rt: Runtime, observer: ProxyObserver) -> None:
        self.rt, self.keys, self.observer = rt, rt.keys, observer
        self.episodes: dict[int, ProxyEpisode | RealtimeChannel] = {}
        self.early: dict[int, list[tuple[str, bytes]]] = {}
        self.guards: dict[int, SequenceGuard] = {}  # per-link seq of copies in (lockstep)
        self.finished: set[int] = set()  # a replayed start or copy of these is refused
        self.n_early = 0
        self.copies_in = 0
        self.copies_out = 0
        self.starting: dict[int, EpisodeSpec] = {}  # lockstep starts of this loop iteration
        self.batching = not os.environ.get("AGENTCOMM_NO_BATCH")  # one channel per episode
        claimed = rt.config.claims.get("channel")
        self.claimed = ChannelSettings.from_dict(claimed) if claimed else None
        self.gate = PlanGate(MAX_EARLY)  # issue 10: starts only of the published plan
        self.digests: dict[int, str] = {}
        self.acks: dict[int, dict[str, str]] = {}  # episode -> sender -> acknowledged digest
        self.last_report: dict[str, bytes] = {}  # key -> the rejection report recorded last
        self.roles_up: set[str] = set()  # liveliness keys of the env, coordinator and agents
        self.roles_changed = asyncio.Event()
        self.live = LiveControl()  # live changes of the channel (agentcomm ctl; issue 13)
        self.template: ChannelSettings | None = self.claimed  # the last episode's channel
        # Issue 12: the nodes' decision reports, when the observer wants them.
        self.wants_decisions = wants_decisions(observer)
        self.reported: dict[int, Reported] = {}
        self.early_reports: dict[int, list[tuple[str, bytes]]] = {}
        self.n_early_reports = 0
        self.reports_in = asyncio.Event()
        self.rx_keys: dict[int, str] = {}
        self._key_nodes: dict[str, int] = {}  # tx key -> the sender it names (on_tx_frame)
        # Optional batch hooks: a batch's step recorded in one call per topic, not per episode.
        tx_batch = getattr(observer, "on_transmit_batch", None)
        dl_batch = getattr(observer, "on_deliver_batch", None)
        self.batch_hooks = (tx_batch, dl_batch) if tx_batch and dl_batch else None
        # Issue 11: an observer that takes several wire messages of a key at once records a
        # sample in, or a receiver's step out, as one record; others get them one by one.
        self.record_frame = getattr(observer, "on_raw_frame", None) or (
            _ignore_frame if type(observer).on_raw is NullObserver.on_raw else self._raw_each)

    def _raw_each(self, key: str, payloads: list[bytes]) -> None:
        for p in payloads:
            self.observer.on_raw(key, p)

    def on_plan(self, key: str, payload: bytes) -> None:
        try:
            _, body = decode_control(payload)
            new_run = self.gate.publish(body)
        except (WireError, ValueError, TypeError, KeyError) as exc:
            self.rt.reject(f"bad plan on {key}: {type(exc).__name__}: {exc}", RejectKind.BAD_BODY)
            return
        if new_run:  # another run of an environment (--keep-roles): ids start again
            for ep in list(self.episodes.values()):
                if isinstance(ep, (RealtimeChannel, BatchMember)):
                    ep.close()  # timers; a batch's other members go with the old run
            self.episodes.clear()
            self.starting.clear()  # lockstep starts of the old run not opened yet
            self.guards.clear()
            self.finished.clear()
            # self.early stays: copies of the new run's first episodes can arrive before
            # its plan does (they come from the senders, the plan from the environment).
            self.digests.clear()
            self.acks.clear()
            self.reported.clear()
            self.rt.environment_changed(body)
        for k, p in self.gate.take_held():
            self.on_start(k, p)

    def on_start(self, key: str, payload: bytes) -> None:
        try:
            spec = EpisodeSpec.from_start(payload)
        except (WireError, ValueError, TypeError, KeyError) as exc:
            self.rt.reject_error(f"bad start on {key}", exc)
            return
        if not self.gate.ready:  # the plan comes first; hold the start until it does
            if not self.gate.hold(key, payload):
                self.rt.reject(f"{key}: start of episode {spec.episode} before any plan",
                               RejectKind.NOT_PLANNED)
            return
        why = self.gate.problem(spec)
        if why is not None:
            self.rt.reject(f"{key}: {why}", RejectKind.NOT_PLANNED)
            return
        if self.claimed is not None and spec.channel_settings not in (
                self.claimed, ChannelSettings(step_ms=self.claimed.step_ms)):
            self.rt.fail(ProtocolError(
                f"episode {spec.episode} asks for channel {spec.channel_settings.label()} but "
                f"this proxy was started with {self.claimed.label()}"))
            return
        if spec.episode in self.episodes or spec.episode in self.finished:
            self.rt.reject(f"{key}: duplicate start of episode {spec.episode} (replayed)",
                           RejectKind.REPLAY)
            return
        if spec.episode in self.starting:
            self.rt.reject(f"{key}: duplicate start of episode {spec.episode} (replayed)",
                           RejectKind.REPLAY)
            return
        self.digests[spec.episode] = spec.digest
        self.acks[spec.episode] = {}
        if self.wants_decisions:
            self.reported[spec.episode] = Reported.of(spec)
            for k, p in self.early_reports.pop(spec.episode, []):
                self.n_early_reports -= 1
                self.on_decisions(k, p)
        self.observer.on_episode_spec(spec.episode, spec.to_body())
        self.observer.on_episode_start(spec.episode, spec.seed, spec.settings.to_dict())
        self.template = spec.settings
        spec = self._with_live(spec)
        if spec.clock == "realtime":
            from agentcomm.roles.realtime import proxy_episode
            self._open(spec.episode, proxy_episode(spec, self))
            return
        # Lockstep: the episodes started within this event-loop iteration share one channel
        # (agentcomm/protocol/batch.py); their copies wait in `early` until it exists.
        self.guards[spec.episode] = SequenceGuard()
        if not self.starting:
            self.rt.loop.call_soon(self._open_batches)
        self.starting[spec.episode] = spec

    def _open_batches(self) -> None:
        starting, self.starting = self.starting, {}
        groups: dict[tuple, list[EpisodeSpec]] = {}
        for spec in starting.values():
            groups.setdefault(batch_key(spec), []).append(spec)
        for specs in groups.values():
            if self.batching:
                members: list[Any] = ProxyBatch(specs).members
            else:
                members = [ProxyEpisode(s) for s in specs]
            for m in members:
                self._open(m.spec.episode, m)

    def _with_live(self, spec: EpisodeSpec) -> EpisodeSpec:
        """``spec`` with every live change taken so far, from step 0 (each recorded)."""
        if not self.live.changes:
            return spec
        for c in self.live.changes:
            self.observer.on_control(c.record(spec.episode, 0))
        return replace(spec, settings=with_live_changes(spec.settings, self.live.from_start()))

    def _open(self, episode: int, ep: Any) -> None:
        ep.settings_now = ep.spec.settings  # what its channel runs, live changes included
        self.episodes[episode] = ep
        for k, p in self.early.pop(episode, []):
            self.n_early -= 1
            self.handle_tx(k, p)

    def on_tx_frame(self, key: str, payloads: list[bytes]) -> None:
        """The checked messages of one sample on ``tx/*``: recorded as one frame (an
        observer with ``on_raw_frame``; else message by message), then handled in order.

        Issue 11: a copy in the canonical F32 form for a lockstep batch, from the node its
        key names, is read in one pass (wire.read_f32_data: the checks of Header.unpack and
        decode_data, no Header, dict or copy of the values built) and taken with the checks
        of :meth:`handle_tx`'s DATA branch; everything else goes through handle_tx."""
        self.record_frame(key, payloads)
        node = self._key_nodes.get(key)
        if node is None:
            node = self._key_node(key)
        episodes, guards = self.episodes, self.guards
        for p in payloads:
            f = read_f32_data(p)
            if f is not None and f[0] == node:
                episode = f[5]
                ep = episodes.get(episode)
                guard = guards.get(episode)
                if guard is not None and type(ep) is BatchMember:
                    self._copy_in(key, ep, guard, f, p)
                    continue
            self.handle_tx(key, p)

    def _key_node(self, key: str) -> int:
        """The wire id of the sender ``key`` (``tx/<node>``) names, as :meth:`handle_tx`
        checks it (-1: none; such copies take handle_tx and its rejection)."""
        last = self.keys.last(key)
        if last == "coordinator":
            node = COORDINATOR
        elif last.isascii() and last.isdigit() and str(int(last)) == last and int(
                last) < 0xFFFF and int(last) != COORDINATOR:
            node = int(last)
        else:
            node = -1
        if len(self._key_nodes) >= 4096:  # keys on tx/* come from anyone: bounded
            self._key_nodes.clear()
        self._key_nodes[key] = node
        return node

    def _copy_in(self, key: str, ep: BatchMember, guard: SequenceGuard, f: tuple,
                 payload: bytes) -> None:
        """A copy read by wire.read_f32_data for lockstep member ``ep``: handle_tx's checks
        (stamp, sequence, the member's own), in its order, with its rejections."""
        sender, receiver, stamp, seq, copy, episode, n, offset = f
        try:
            if stamp != ep.t % 65536:
                raise ProtocolError(f"copy stamped step {stamp} while the proxy "
                                    f"is at step {ep.t} (old step: replayed?)",
                                    RejectKind.REPLAY)
            why = guard.problem(sender, receiver, seq)
            if why:
                raise ProtocolError(why, RejectKind.REPLAY)
            # A read-only view of the sample's bytes: the batch copies it into its step.
            ep.on_copy(sender, receiver, copy, Encoding.F32,
                       np.frombuffer(payload, "<f4", n, offset))
        except (WireError, ProtocolError, KeyError, IndexError, ValueError) as exc:
            self.rt.reject_error(f"{key} (episode {episode})", exc)
            return
        guard.accept(sender, receiver)
        self.copies_in += 1

    def handle_tx(self, key: str, payload: bytes) -> None:
        """A message on ``tx/*`` (recorded already: one kept early is not recorded twice)."""
        try:
            header = Header.unpack(payload)
        except WireError as exc:
            self.rt.reject_error(key, exc)
            return
        ep = self.episodes.get(header.episode)
        if ep is None:
            if header.episode in self.finished:
                self.rt.reject(f"{key}: message of episode {header.episode}, which is over "
                               "(replayed)", RejectKind.REPLAY)
                return
            if self.n_early >= MAX_EARLY:
                self.rt.reject(f"{key}: episode {header.episode} never started",
                               RejectKind.WRONG_EPISODE)
                return
            self.early.setdefault(header.episode, []).append((key, payload))
            self.n_early += 1
            return
        try:
            sender = self.keys.last(key)
            if sender != ("coordinator" if header.sender == 0xFFFE else str(header.sender)):
                raise ProtocolError(f"message from node {header.sender} on {key}",
                                    RejectKind.SPOOFED_SENDER)
            if header.kind is Kind.DATA:
                dm = decode_data(payload, header)
                guard = self.guards.get(header.episode)
                if guard is not None:
                    if header.stamp != ep.t % 65536:
                        raise ProtocolError(f"copy stamped step {header.stamp} while the proxy "
                                            f"is at step {ep.t} (old step: replayed?)",
                                            RejectKind.REPLAY)
                    why = guard.problem(header.sender, header.receiver, header.seq)
                    if why:
                        raise ProtocolError(why, RejectKind.REPLAY)
                ep.on_data(dm.header, dm.values)
                if guard is not None:
                    guard.accept(header.sender, header.receiver)
                self.copies_in += 1
                return
            _, body = decode_control(payload)
            t = body.get("t")
            if header.kind is not Kind.END_OF_STEP or type(t) is not int:
                raise WireError(f"expected END_OF_STEP with an integer step, got "
                                f"{header.kind.name} t={t!r}", RejectKind.BAD_KIND)
            res = ep.on_end(header.sender, t)
            acks = self.acks.get(header.episode)
            if acks is not None:  # the spec digest this sender acknowledges (issue 10),
                acks.setdefault(sender, str(body.get("d")))  # from an END_OF_STEP taken
        except (WireError, ProtocolError, KeyError, IndexError, ValueError) as exc:
            self.rt.reject_error(f"{key} (episode {header.episode})", exc)
            return
        self.publish_steps(res, ep)

    def publish_steps(self, res: Any, ep: Any) -> None:
        """Publish what a step produced: a StepResult of ``ep``, or (episode, result) pairs
        of a batch, or nothing (None)."""
        if res is None:
            return
        if isinstance(res, StepResult):
            res = [(ep, res)]
        out: dict[str, list[bytes]] = {}
        batched = self.batch_hooks is not None and len(res) > 1 and all(
            isinstance(r, RowResult) and r.batch_tx is res[0][1].batch_tx for _, r in res)
        if batched:  # a batch's step: its rows' records in one call per topic
            first, r0 = res[0]
            rows: list[int | None] = [None] * len(first.batch.members)
            for member, r in res:
                rows[r.row] = member.spec.episode
            on_tx, on_dl = self.batch_hooks
            on_tx(rows, r0.t, r0.batch_tx, first.topo)
            on_dl(rows, r0.t, r0.batch_dl, first.topo)
        for member, r in res:
            self.publish_step(member.spec.episode, member, r, out, record=not batched)
        for key, msgs in out.items():  # what each receiver got this step, as one record
            self.record_frame(key, msgs)

    def publish_step(self, episode: int, ep: Any, res: Any, out: dict[str, list[bytes]],
                     record: bool = True) -> None:
        topo = ep.topo
        if record:
            self.observer.on_transmit(episode, res.t, res.tx, topo)
            self.observer.on_deliver(episode, res.t, res.delivery, topo)
        keys, put = self.rx_keys, self.rt.put
        for r, msg in res.messages:
            key = keys.get(r)
            if key is None:
                key = keys[r] = self.keys.rx(r)
            put(key, msg)
            box = out.get(key)
            if box is None:
                out[key] = [msg]
            else:
                box.append(msg)
        self.copies_out += len(res.messages) - len(ep.receivers)
        if ep.done:
            self.finish(episode, ep)

    def finish(self, episode: int, ep: Any) -> None:
        load = ep.load()
        self.observer.on_episode_end(episode, load)
        # The report also says which spec the proxy ran and what the senders acknowledged.
        report = {**load, "d": self.digests.pop(episode, ""),
                  "acks": self.acks.pop(episode, {})}
        self.rt.put(self.keys.ctl("load"), control(episode, ep.n_steps, PROXY, ENVIRONMENT,
                                                   report))
        self.episodes.pop(episode, None)
        self.guards.pop(episode, None)
        self.finished.add(episode)

    # -- live control (agentcomm ctl; agentcomm.protocol.live) ------------------------------------
    def on_control(self, payload: bytes) -> bytes:
        """A ``ctl/channel`` query (its tags checked already): the reply to send."""
        try:
            _, body = decode_control(payload)
            op, nonce, values = parse_request(body)
            if op == "set":
                self._set(values, nonce)
            reply = {"ok": True, **self._state()}
        except SettingsError as exc:  # the operator's values: the fix, not a hostile message
            reply = {"ok": False, "error": str(exc), "kind": "settings"}
        except (WireError, ValueError, TypeError) as exc:  # ControlError included
            self.rt.reject_error("ctl/channel (query)", exc)
            reply = {"ok": False, "error": str(exc), "kind": "refused"}
        return encode_control(Kind.CONTROL, sender=PROXY, receiver=0xFFFF, stamp=0,
                              episode=0, body=reply)

    def _state(self) -> dict[str, Any]:
        merged = self.live.merged()
        channel = None
        if self.template is not None:
            channel = live_settings(self.template, merged).to_dict() if merged else \
                self.template.to_dict()
        return {"run": self.rt.config.run, "channel": channel, "overrides": merged,
                "changes": self.live.summary(), "in_flight": len(self.episodes),
                "steps": {str(e): ep.t for e, ep in sorted(self.episodes.items())},
                "secured": self.rt.auth is not None}

    def _set(self, values: dict[str, Any], nonce: str) -> None:
        """Take a live change: check it against every channel it will change, then apply it
        at the next step of each episode in flight (later episodes start with it)."""
        eps = [(e, ep) for e, ep in sorted(self.episodes.items()) if not ep.done]

        def check(v: dict[str, Any]) -> None:
            bases = {ep.settings_now for _, ep in eps} | {
                s.settings for s in self.starting.values()}
            if self.template is not None:
                bases.add(self.template)
            for base in bases or {ChannelSettings()}:
                live_settings(base, v)
                with_live_changes(base, [(0, v)])

        origin = "operator" if self.rt.auth is not None else "insecure"
        change = self.live.take(values, nonce, time.time_ns(), origin, check)
        log(self.rt.config.label, f"live change {change.number}: {values}")
        applied = 0
        batches: dict[int, Any] = {}
        for e, ep in eps:
            if isinstance(ep, BatchMember):
                batches.setdefault(id(ep.batch), ep.batch)
                continue
            step = ep.t
            if step >= ep.n_steps:
                continue
            ep.settings_now = with_live_changes(ep.settings_now, [(step, values)])
            channel = rescheduled(ep.channel, [ep.settings_now], step)
            if isinstance(ep, RealtimeChannel):
                ep.base.channel = channel
            ep.channel = channel
            self.observer.on_control(change.record(e, step))
            applied += 1
        for batch in batches.values():
            step = batch.t
            for m in batch.members:
                m.settings_now = with_live_changes(getattr(m, "settings_now", m.spec.settings),
                                                   [(step, values)])
            batch.channel = rescheduled(batch.channel, [m.settings_now for m in batch.members],
                                        step)
            for m in batch.members:
                if not m.left and not m.done:
                    self.observer.on_control(change.record(m.spec.episode, step))
                    applied += 1
        # lockstep starts taken in this loop iteration: their channel is not built yet
        for e, spec in list(self.starting.items()):
            self.starting[e] = replace(spec, settings=with_live_changes(spec.settings,
                                                                       [(0, values)]))
            self.observer.on_control(change.record(e, 0))
            applied += 1
        if not applied:
            self.observer.on_control(change.record(-1, -1))

    def on_truth(self, key: str, payload: bytes) -> None:
        try:
            header, body = decode_control(payload)
        except WireError as exc:
            self.rt.reject_error(f"bad truth on {key}", exc)
            return
        self.observer.on_truth(header.episode, int(body.get("step", -1)), body)

    def on_result(self, key: str, payload: bytes) -> None:
        """The environment's result of an episode (for observers that want results)."""
        try:
            header, body = decode_control(payload)
        except WireError as exc:
            self.rt.reject_error(f"bad result on {key}", exc)
            return
        self.observer.on_result(header.episode, body.get("record", body))

    def on_rejected(self, key: str, payload: bytes) -> None:
        """A role's rejection counts (``ctl/rejected/<role>/<id>``): into the recording, as
        raw wire messages, and to ``observer.on_rejections``."""
        try:
            _, body = decode_control(payload)
        except WireError as exc:
            self.rt.reject_error(f"bad rejection report on {key}", exc)
            return
        self._record_report(key, payload, body)

    def on_final(self, key: str, payload: bytes) -> bytes:
        """A role's final counts, asked as a query on its ``ctl/rejected/<role>/<id>`` (tags
        checked): recorded, then acknowledged with the total, so the role knows they are in
        (raises WireError or ProtocolError for a query that is no such report)."""
        role, ident, body = check_final_report(key[len(self.keys.base) + 1:], payload)
        self._record_report(key, payload, body)
        return final_ack(role, ident, body["total"])

    def _record_report(self, key: str, payload: bytes, body: dict[str, Any]) -> None:
        # A final report comes both published and asked: the same bytes are recorded once.
        if self.last_report.get(key) == payload:
            return
        self.last_report[key] = payload
        self.observer.on_raw(key, payload)
        self.observer.on_rejections(str(body.get("role")), str(body.get("id")), body)

    def on_alive(self, key: str, _payload: bytes, deleted: bool) -> None:
        """The liveliness tokens of the run's environment, coordinator and agents: who may
        still hand over final counts (:meth:`await_finals`)."""
        parsed = self.keys.parse_alive(key)
        if parsed is None or parsed[0] not in ("env", "coordinator", "agent"):
            return
        if deleted:
            self.roles_up.discard(key)
        else:
            self.roles_up.add(key)
        self.roles_changed.set()

    async def await_finals(self, timeout: float) -> None:
        """After the stop: keep answering final reports while any other role of the run is
        still up (its liveliness token), at most ``timeout`` s, so that the counts a role
        hands over as it exits reach the recording before it closes."""
        await _wait_while(lambda: self.roles_up, self.roles_changed, timeout)
        if self.roles_up:
            up = sorted({" ".join(self.keys.parse_alive(k)[:2]) for k in self.roles_up})
            log(self.rt.config.label, f"{', '.join(up)} still up {timeout:g} s after the stop: "
                "final rejection counts they send later are not in the recording",
                logging.WARNING)

    def on_decisions(self, key: str, payload: bytes) -> None:
        """A node's decisions of some steps (``ctl/decisions/<node>``, issue 12): into the
        recording as the rows an in-process recording has."""
        try:
            header, body = decode_control(payload)
            node = node_id(self.keys.last(key))
            if header.sender != node:
                raise ProtocolError(f"decisions of node {header.sender} on {key}",
                                    RejectKind.SPOOFED_SENDER)
            ep = header.episode
            r = self.reported.get(ep)
            if r is None:
                if ep in self.finished or self.n_early_reports >= MAX_EARLY:
                    raise ProtocolError(f"decisions of episode {ep}, which is not running here",
                                        RejectKind.WRONG_EPISODE)
                self.early_reports.setdefault(ep, []).append((key, payload))
                self.n_early_reports += 1
                return
            rows = r.take(node, body)
        except (WireError, ProtocolError, ValueError) as exc:
            self.rt.reject_error(f"{key}", exc)
            return
        # One call per report: each row names its own step, which the recorder's row
        # (``{"episode", "step", **row}``) takes, so the bytes are those of a call per step.
        self.observer.on_decisions(ep, rows[0][0], [{"step": t, **row} for t, row in rows])
        if r.complete and r.ended:
            del self.reported[ep]
        self.reports_in.set()

    def missing_reports(self) -> dict[int, int]:
        """Decision rows still to come of the episodes the environment has ended."""
        return {e: r.missing for e, r in self.reported.items() if r.ended and not r.complete}

    async def drain_reports(self, timeout: float) -> None:
        """At the run's end: wait (at most ``timeout`` s) for the decision reports still on
        their way; they travel apart from the environment's stop."""
        await _wait_while(self.missing_reports, self.reports_in, timeout)
        missing = self.missing_reports()
        if missing:
            log(self.rt.config.label, f"decisions of {len(missing)} episodes incomplete in the "
                f"recording after {timeout:g} s (episode: rows missing) "
                + ", ".join(f"{e}: {n}" for e, n in sorted(missing.items())[:8]),
                logging.WARNING)

    def on_end(self, key: str, payload: bytes) -> None:
        try:
            episode = EpisodeSpec.ended_episode(payload)
        except WireError as exc:
            self.rt.reject_error(f"bad episode end on {key}", exc)
            return
        r = self.reported.get(episode)
        if r is not None:
            r.ended = True
            if r.complete:
                del self.reported[episode]
        ep = self.episodes.pop(episode, None)
        self.guards.pop(episode, None)
        self.digests.pop(episode, None)
        self.acks.pop(episode, None)
        if ep is not None:
            self.finished.add(episode)
        if isinstance(ep, RealtimeChannel):
            ep.close()  # its timers
        elif isinstance(ep, BatchMember):
            self.publish_steps(ep.close(), None)  # a batch member: the others step without it
        if self.starting.pop(episode, None) is not None:
            self.finished.add(episode)


def _ignore_frame(key: str, payloads: list[bytes]) -> None:
    """An observer that keeps no raw messages."""


def wants_decisions(observer: Any) -> bool:
    """Whether the observer takes the nodes' decisions (optional hooks: ``wants_decisions``
    and ``on_decisions(episode, step, rows)``)."""
    return bool(getattr(observer, "wants_decisions", False)) and callable(
        getattr(observer, "on_decisions", None))


class Reported:
    """The decision reports of one episode: what each node has reported so far (in step
    order: a report for steps already taken is a replay) and what is still to come."""

    def __init__(self, task: str, n_steps: int, nodes: list[int], receivers: list[int]) -> None:
        self.task, self.n_steps, self.receivers = task, n_steps, receivers
        self.next = dict.fromkeys(nodes, 0)
        self.ended = False

    @staticmethod
    def of(spec: EpisodeSpec) -> Reported:
        task = spec.task_obj()
        topo = task.topology
        nodes = list(range(topo.n_agents))
        if spec.task != "cp" and COORDINATOR in topo.message_sender:
            nodes.append(COORDINATOR)
        receivers = [r for s, r, _ in topo.links if s == COORDINATOR]
        return Reported(spec.task, task.n_steps, nodes, receivers)

    @property
    def missing(self) -> int:
        return sum(self.n_steps - t for t in self.next.values())

    @property
    def complete(self) -> bool:
        return self.missing == 0

    def take(self, node: int, body: Any) -> list[tuple[int, dict[str, Any]]]:
        if node not in self.next:
            raise ProtocolError(f"decisions of node {node}, which does not report in this "
                                "episode", RejectKind.SPOOFED_SENDER)
        rep = unpack_report(body, report_fields(self.task, node, len(self.receivers)))
        end = rep.t0 + len(rep.values)
        if rep.t0 != self.next[node] or end > self.n_steps:
            raise ProtocolError(f"decisions of node {node} for steps {rep.t0}..{end - 1}, "
                                f"expected from step {self.next[node]} of {self.n_steps} "
                                "(replayed?)", RejectKind.REPLAY)
        self.next[node] = end
        return report_rows(self.task, node, rep, self.receivers)


async def _wait_while(pending: Callable[[], Any], changed: asyncio.Event,
                      timeout: float) -> None:
    """Wait while ``pending()`` is true, at most ``timeout`` s, looking again each time
    ``changed`` is set (by whatever changes it), not by polling."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout
    while pending() and loop.time() < deadline:
        changed.clear()
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(changed.wait(), deadline - loop.time())


async def run(config: RoleConfig, observer: ProxyObserver | None = None) -> int:
    observer = observer or NullObserver()
    if observer.wants_truth:
        config.claims["truth"] = True
    if wants_decisions(observer):
        config.claims["decisions"] = True
    try:
        async with Runtime(config) as rt:
            p = Proxy(rt, observer)
            rt.subscribe(rt.keys.ctl("plan"), p.on_plan)
            rt.subscribe(rt.keys.ctl("start"), p.on_start)
            rt.subscribe(rt.keys.ctl("end"), p.on_end)
            rt.subscribe_frames(rt.keys.tx_all, p.on_tx_frame)
            # Not its own reports: sealed for the others, they would fail its own check and
            # count as a rejection each, which the next report would publish (it writes its
            # own counts into the recording at the end).
            rt.subscribe(rt.keys.ctl("rejected/**"), p.on_rejected, remote_only=True)
            rt.answer(rt.keys.ctl("rejected/*/*"), lambda suffix: suffix + "/ack", p.on_final)
            rt.subscribe_liveliness(rt.keys.alive_all, p.on_alive)
            if observer.wants_truth:
                rt.subscribe(rt.keys.ctl("truth"), p.on_truth)
            if observer.wants_results:
                rt.subscribe(rt.keys.ctl("result"), p.on_result)
            rt.answer(rt.keys.ctl("channel"), lambda _: "ctl/channel/reply",
                      lambda _, m: p.on_control(m))
            if p.wants_decisions:
                rt.subscribe(rt.keys.decisions_all, p.on_decisions)
            rt.announce()
            log(config.label, f"up on run {config.run}")
            await rt.stop.wait()
            if p.wants_decisions and rt.error is None and not rt.interrupted:
                await p.drain_reports(min(config.timeout, DRAIN_S))
            if rt.error is None and not rt.interrupted:
                await p.await_finals(min(config.timeout, FINALS_S))
            reject_unstarted(rt, p.early)  # wrong episode ids are rejections too
            if rt.rejections.total:  # the final counts into the recording, before it closes
                p.on_rejected(rt.keys.ctl("rejected/proxy/proxy"), rejection_report(
                    "proxy", "proxy", os.getpid(), rt.rejections, final=True))
            if rt.error is not None:
                log(config.label, f"error: {rt.error}", logging.ERROR)
                return 1
            if rt.interrupted:  # a signal, not the run's end: say so
                log(config.label, f"stopped by {rt.interrupted}")
            log(config.label, f"{p.copies_in} copies in, {p.copies_out} delivered, "
                              f"{rt.bad_messages} rejected")
    finally:
        observer.close()
    return 0
