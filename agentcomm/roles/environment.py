"""The environment process: it drives the run.

It waits until every role it needs is alive (liveliness tokens, never sleeps), asks every
role what it was started with (``ctl/config`` queryables), runs the plan's episodes with up to
``concurrency`` in flight, and publishes each result on ``ctl/result``.  A role whose
liveliness token disappears stops the run with a message naming the role, its pid, and the
episode and step in flight.

Issue 10: a role counts as up only once its signed hello (the ``ctl/config`` answer: its
claims, pid and liveliness token id) has been checked, and only the withdrawal of *that*
token counts as its death, once confirmed by the role's silence; other tokens under
``alive/`` are ignored and counted.  Every action, and the proxy's load report, acknowledge
the digest of the spec they ran (the proxy's report also carries the senders'
acknowledgements): a digest other than the one of the spec sent fails the run, naming it.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import secrets
import time
from collections.abc import Callable
from dataclasses import asdict
from typing import Any

import numpy as np

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.sweep import BenchResults, EpisodeRecord, summarize_records
from agentcomm.protocol.codec import unpack_array
from agentcomm.protocol.fidelity import EpisodeFidelity, slack_ms, step_overran
from agentcomm.protocol.lockstep import PROXY, EnvEpisode, ProtocolError, control
from agentcomm.protocol.plan import (
    Shard,
    merge_claims,
    needs_coordinator,
    plan_episodes,
    record_of,
    report,
)
from agentcomm.protocol.text import printable
from agentcomm.roles.faults import ProxyLost, ProxyRestart
from agentcomm.transport.runtime import RoleConfig, RoleFailure, Runtime, log
from agentcomm.wire import (
    BROADCAST,
    ENVIRONMENT,
    Header,
    Kind,
    RejectKind,
    WireError,
    decode_control,
)

HEARTBEAT_S = 0.25
#: What a load report must carry (agentcomm.protocol.lockstep.ProxyEpisode.load).
LOAD_KEYS = ("messages", "payload_bits", "wire_bytes", "sent_slots", "n_steps", "n_messages")


class Forgery(RoleFailure):
    """A result that did not come from the spec the environment sent (issue 10)."""




class Environment:
    def __init__(self, rt: Runtime, settings: BenchSettings, options: dict[str, Any]) -> None:
        self.rt, self.keys = rt, rt.keys
        self.settings = settings
        self.concurrency = max(1, int(options.get("concurrency", 1)))
        self.clock = options.get("clock", "lockstep")
        self.given = set(options.get("given", ()))
        # up --shards K: this pipeline runs every K-th planned episode (ids stay the plan's)
        self.shard = Shard(*options.get("shard", (0, 1)))
        self.timeout = rt.config.timeout
        self.alive: dict[tuple[str, str], int] = {}  # roles bound and present: pid
        self.bound: dict[tuple[str, str], tuple[int, str]] = {}  # hello: (pid, token)
        self.hello: dict[tuple[str, str], dict] = {}  # the last checked hello of each role
        self.present: set[tuple[str, str, int, str]] = set()  # tokens seen, not withdrawn
        self.rebind = asyncio.Event()
        self.plan_body: dict | None = None  # published on ctl/plan (again for late roles)
        self.digests: dict[int, str] = {}  # episode in flight -> digest of the spec sent
        self.required: set[tuple[str, str]] = set()
        self.roles_changed = asyncio.Event()
        self.inflight: dict[int, EnvEpisode] = {}
        self.act_futs: dict[int, asyncio.Future] = {}
        self.load_futs: dict[int, asyncio.Future] = {}
        self.loads: dict[int, dict] = {}
        self.done = 0
        self.total = 0
        self.started = time.perf_counter()
        self.proxy_restart = ProxyRestart(self)  # a lost proxy fails episodes, not the run
        self.timing: dict[int, dict[str, Any]] = {}  # realtime lateness per episode in flight
        # AGENTCOMM_OBS_PER_NODE=1: realtime observations on obs/<node>, one put each (for
        # comparisons, benchmarks/load_agents.py); else one sample a step on obs/all.
        self.obs_all = not os.environ.get("AGENTCOMM_OBS_PER_NODE")

    # -- liveliness -----------------------------------------------------------------------------
    def on_alive(self, key: str, _payload: bytes, deleted: bool) -> None:
        parsed = self.keys.parse_alive(key)
        if parsed is None:
            if not deleted:
                self.rt.reject(f"{key}: liveliness token of no role (ignored)",
                               RejectKind.FAKE_TOKEN)
            return
        role, ident, pid, token = parsed
        who = (role, ident)
        if not deleted:
            self.present.add(parsed)
            if self.bound.get(who) == (pid, token):
                self._now_alive(who, pid)
            else:  # whose is it? only a checked hello can say
                self.rebind.set()
            return
        self.present.discard(parsed)
        if self.bound.get(who) != (pid, token):
            self.rt.reject(f"{key}: liveliness token that no role announced in its hello went "
                           "away (ignored)", RejectKind.FAKE_TOKEN)
            return
        self.rt._tasks.append(self.rt.loop.create_task(self._confirm_gone(who, pid, token)))

    def _now_alive(self, who: tuple[str, str], pid: int) -> None:
        self.alive[who] = pid
        self.roles_changed.set()
        if self.plan_body is not None:  # a role that joined late (a restarted proxy)
            self.rt.put(self.keys.ctl("plan"), control(0, 0, ENVIRONMENT, BROADCAST,
                                                       self.plan_body))
        if who[0] == "proxy":
            self.proxy_restart.back()

    async def bind(self, timeout: float = 2.0) -> None:
        """Ask every role for its hello and bind each to the token it announces."""
        for h in await self.rt.hellos(timeout):
            who = (str(h.get("role")), str(h.get("id")))
            if who[0] == "env" or type(h.get("pid")) is not int:
                continue
            tok = (h["pid"], str(h.get("token")))
            self.hello[who] = h
            if self.bound.get(who) != tok and (*who, *tok) in self.present:
                self.bound[who] = tok
                self._now_alive(who, tok[0])

    async def binder(self) -> None:
        """Bind the roles whose tokens appear during the run (a restarted proxy)."""
        while True:
            await self.rebind.wait()
            self.rebind.clear()
            await self.bind()

    async def _confirm_gone(self, who: tuple[str, str], pid: int, token: str) -> None:
        if await self.rt.confirm_alive(*who, token):
            self.rt.reject(f"liveliness token of {who[0]} {who[1]} (pid {pid}) withdrawn while "
                           "the role still answers its hello: forged withdrawal, ignored",
                           RejectKind.FAKE_TOKEN)
            return
        if self.bound.get(who) != (pid, token):
            return  # rebound meanwhile (a new process of the role)
        role, ident = who
        self.bound.pop(who, None)
        self.alive.pop((role, ident), None)
        if role == "proxy" and self.total > 0 and self.done < self.total:  # wait for a new one
            self.proxy_restart.lost(pid)
            return
        if (role, ident) in self.required:
            self.rt.fail(RoleFailure(f"{role}{'' if ident == role else ' ' + ident} (pid {pid}) "
                                     f"is gone (liveliness lost) {self.where()}"))

    def where(self) -> str:
        if not self.inflight:
            return f"after {self.done} of {self.total} episodes, none in flight"
        ep = min(self.inflight)
        more = len(self.inflight) - 1
        return (f"during episode {ep} at step {self.inflight[ep].t}"
                + (f" ({more} more in flight)" if more else ""))

    async def wait_roles(self) -> None:
        n = self.settings.n_agents
        need = {("proxy", "proxy")} | {("agent", str(a)) for a in range(n)}
        if needs_coordinator(self.settings):
            need.add(("coordinator", "coordinator"))
        self.required = need
        loop = asyncio.get_running_loop()  # its clock: virtual in tests
        deadline = loop.time() + self.rt.config.options.get("start_timeout", self.timeout)
        while not need <= set(self.alive):
            left = deadline - loop.time()
            if left <= 0:
                missing = sorted(need - set(self.alive))
                unheard = {(r, i) for r, i, _, _ in self.present} - set(self.bound)
                names = [(f"{r} {i}" if r != i else r)
                         + (" (its token is there, but no hello with a valid tag: is it "
                            "started with this run's --run-key?)" if (r, i) in unheard else "")
                         for r, i in missing]
                raise RoleFailure(
                    f"timed out waiting for roles to come up on run {self.keys.run}: missing "
                    f"{', '.join(names)}. Start them with the same --run and endpoints "
                    "(agentcomm agent --id N / coordinator / proxy --connect ...)")
            self.rebind.clear()
            await self.bind(min(2.0, max(0.1, left)))
            if need <= set(self.alive):
                break
            # Ask again when a token appears, and at least every second.
            try:
                await self.rt.wait(self.rebind, min(1.0, max(0.05, left)), "roles")
            except RoleFailure:
                if self.rt.error is not None or self.rt.stop.is_set():
                    raise

    async def plan_taken(self) -> None:
        """Wait until every required role's hello says it has taken this run's plan: only
        then do starts go out.  Zenoh does not keep the order of messages on different keys,
        and a kept role must have forgotten the previous run before this run's first start
        or observation reaches it."""
        nonce = self.plan_body["nonce"]
        deadline = time.monotonic() + self.timeout
        while True:
            took = {(str(h.get("role")), str(h.get("id"))) for h in await self.rt.hellos(1.0)
                    if h.get("plan") == nonce}
            missing = self.required - took
            if not missing:
                return
            if time.monotonic() > deadline:
                names = sorted(r if r == i else f"{r} {i}" for r, i in missing)
                raise RoleFailure(f"roles {', '.join(names)} did not take the run's plan "
                                  f"within {self.timeout:g} s")
            self.rt.put(self.keys.ctl("plan"), control(0, 0, ENVIRONMENT, BROADCAST,
                                                       self.plan_body))
            await asyncio.sleep(0.1)

    # -- messages -------------------------------------------------------------------------------
    def on_act(self, key: str, payload: bytes) -> None:
        try:
            header, body = decode_control(payload)
            ep = self.inflight.get(header.episode)
            if ep is None:
                raise ProtocolError(f"action for episode {header.episode}, not in flight",
                                    RejectKind.WRONG_EPISODE)
            agent = int(self.keys.last(key))
            if agent != header.sender:
                raise ProtocolError(f"action of agent {header.sender} on {key}",
                                    RejectKind.SPOOFED_SENDER)
            t = body.get("t")
            if type(t) is not int:
                raise WireError(f"action without an integer step ({t!r})", RejectKind.BAD_BODY)
            sent = self.digests.get(header.episode)
            if body.get("d") != sent:
                why = (f"agent {agent} acted in episode {header.episode} on a spec of digest "
                       f"{printable(body.get('d'), 40)}, but the environment sent {sent}")
                if self.rt.auth is None:  # unauthenticated: anyone may have sent it
                    raise ProtocolError(f"{why} (forged action?)", RejectKind.SPOOFED_SENDER)
                # Signed by the agent: it really ran a spec this environment did not send.
                self.rt.fail(Forgery(f"forgery: {why} (a start the environment did not "
                                     "send reached that agent)"))
                return
            timing = self.timing.get(header.episode)
            if timing is not None:  # realtime: the agent's own lateness (fidelity.py)
                timing["late_actions"] += body.get("late") == 1
                mistimed = body.get("mistimed")
                if type(mistimed) is int and mistimed > 0:
                    timing["late_copies"] += mistimed
            if ep.on_action(agent, t, unpack_array(body["a"])):
                fut = self.act_futs.get(header.episode)
                if fut is not None and not fut.done():
                    fut.set_result(None)
        except (WireError, ProtocolError, KeyError, ValueError) as exc:
            self.rt.reject_error(key, exc)

    def on_load(self, key: str, payload: bytes) -> None:
        try:
            header, body = decode_control(payload)
        except WireError as exc:
            self.rt.reject_error(key, exc)
            return
        if header.sender != PROXY or header.kind is not Kind.CONTROL:
            self.rt.reject(f"{key}: load report from node {header.sender} "
                           f"({header.kind.name}), not from the proxy", RejectKind.SPOOFED_SENDER)
            return
        bad = [k for k in LOAD_KEYS if type(body.get(k)) is not int]
        if bad:
            self.rt.reject(f"{key}: load report of episode {header.episode} without integer "
                           f"{', '.join(bad)}", RejectKind.BAD_BODY)
            return
        fut = self.load_futs.get(header.episode)
        if fut is not None and not fut.done():
            sent = self.digests.get(header.episode)
            acks = body.get("acks") if isinstance(body.get("acks"), dict) else {}
            wrong = {"proxy": body.get("d")} if body.get("d") != sent else {}
            wrong.update({f"sender {k}": v for k, v in acks.items() if v != sent})
            if wrong and self.rt.auth is None:  # unauthenticated: anyone may have sent it
                self.rt.reject(f"{key}: load report of episode {header.episode} acknowledges "
                               "another spec (forged report?)", RejectKind.SPOOFED_SENDER)
                return
            if wrong:
                self.rt.fail(Forgery(
                    f"forgery: in episode {header.episode} "
                    + ", ".join(f"the {printable(k, 40)} ran a spec of digest "
                                f"{printable(v, 40)}" for k, v in wrong.items())
                    + f", but the environment sent {sent} (a start it did not send)"))
                return
            fut.set_result(body)
        else:  # the future exists from before the start: anything else is not in flight
            self.rt.reject(f"{key}: load report of episode {header.episode}, not in flight",
                           RejectKind.WRONG_EPISODE)

    # -- episodes -------------------------------------------------------------------------------
    async def run_episode(self, planned) -> EpisodeRecord:
        """Run one planned episode; an attempt failed by a lost proxy runs again once a
        proxy is back (agentcomm.roles.faults)."""
        while True:
            await self.proxy_restart.wait_back()
            try:
                return await self._run_episode(planned)
            except ProxyLost as exc:
                planned = await self.proxy_restart.after_failure(planned, exc)

    async def _run_episode(self, planned) -> EpisodeRecord:
        spec = planned.spec
        e = spec.episode
        loop = asyncio.get_running_loop()
        ep = EnvEpisode(spec)
        self.inflight[e] = ep
        self.digests[e] = spec.digest
        self.load_futs[e] = loop.create_future()
        if e in self.loads:
            self.load_futs[e].set_result(self.loads.pop(e))
        self.rt.put(self.keys.ctl("start"),
                    control(e, 0, ENVIRONMENT, BROADCAST, spec.to_body()))
        realtime = spec.clock == "realtime"
        step_s = spec.step_ms / 1000.0
        if realtime:  # a step period for every role to build the episode before it runs
            await asyncio.sleep(step_s)
        t0 = loop.time()
        timing = {"overrun_steps": 0, "late_actions": 0, "late_copies": 0,
                  "max_lateness_ms": 0.0}
        if realtime:
            self.timing[e] = timing
        while not ep.done:
            self.proxy_restart.check()
            fut = self.act_futs[e] = loop.create_future()
            # Realtime: every node's observation of the step in one sample on obs/all (each
            # still sealed for its own obs/<node>): one put, not one per node (issue 11).
            via = self.keys.obs_all if realtime and self.obs_all else None
            for node, msg in ep.observe():
                self.rt.put(self.keys.obs(node), msg, via)
            t = ep.t
            if realtime:
                # Agents act at their deadline (the end of the step period) with what arrived.
                await self._actions(fut, step_s * 1.5 + self.timeout, lambda e=e, ep=ep, t=t: (
                    f"actions of agents {ep.missing()} in episode {e} at step {t}"))
                actions_in = loop.time()
                next_tick = t0 + (t + 1) * step_s  # against the episode's clock, not chained
                await asyncio.sleep(max(0.0, next_tick - loop.time()))
                over, late_ms = step_overran(next_tick, actions_in, loop.time(),
                                             slack_ms(spec.step_ms))
                timing["overrun_steps"] += over
                timing["max_lateness_ms"] = max(timing["max_lateness_ms"], late_ms)
            else:
                await self._actions(fut, self.timeout, lambda e=e, ep=ep, t=t: (
                    f"actions of agents {ep.missing()} in episode {e} at step {t}: is the "
                    "proxy alive and are all agents on this run?"))
            ep.advance()
            if spec.truth:
                self.rt.put(self.keys.ctl("truth"),
                            control(e, ep.t - 1, ENVIRONMENT, BROADCAST, ep.truth()))
        load = await self.rt.wait(self.load_futs[e], self.timeout,
                                  f"the proxy's load report of episode {e}")
        self.rt.put(self.keys.ctl("end"), control(e, ep.t, ENVIRONMENT, BROADCAST, {}))
        fidelity = None
        if realtime:  # the proxy's own lateness comes with its load report
            fidelity = EpisodeFidelity.from_body(load.get("fidelity")).merge(
                EpisodeFidelity.from_body(self.timing.pop(e)))
        self.timing.pop(e, None)
        record = record_of(planned, ep.score(), load, fidelity)
        del self.inflight[e], self.act_futs[e], self.load_futs[e], self.digests[e]
        self.rt.put(self.keys.ctl("result"), control(e, ep.t, ENVIRONMENT, BROADCAST,
                                                      {"record": _jsonable(asdict(record))}))
        self.done += 1
        return record

    async def _actions(self, fut: asyncio.Future, timeout: float,
                       what: Callable[[], str]) -> None:
        """Await a step's actions for at most ``timeout`` s.  Not :meth:`Runtime.wait`,
        whose two tasks and wait set per call were a good part of the environment's CPU per
        episode-step: a stop or an error cancels the episode workers (:meth:`run_all`), and a
        lost proxy fails ``fut`` itself (agentcomm.roles.faults), so only the timeout is
        left to arm (issue 11)."""
        def expire() -> None:
            if not fut.done():
                fut.set_exception(RoleFailure(f"timed out after {timeout:g} s waiting for "
                                              f"{what()}"))
        handle = asyncio.get_running_loop().call_later(timeout, expire)
        try:
            await fut
        finally:
            handle.cancel()

    async def heartbeat(self) -> None:
        """``ctl/progress`` every :data:`HEARTBEAT_S`, from start-up on: up's sign that this
        environment is alive.  ``beat`` counts up in each process (``pid``), so a replayed
        heartbeat (valid tags, old bytes) is told from a new one and keeps no dead run
        looking alive."""
        beat = 0
        while True:
            beat += 1
            body = {"beat": beat, "pid": os.getpid(), "done": self.done, "total": self.total,
                    "inflight": [[e, ep.t] for e, ep in sorted(self.inflight.items())]}
            self.rt.put(self.keys.ctl("progress"), control(0, 0, ENVIRONMENT, BROADCAST, body))
            await asyncio.sleep(HEARTBEAT_S)

    async def run_all(self, truth: bool) -> list[EpisodeRecord]:
        """Run the planned episodes; the result rows, a silent method's under each condition
        (agentcomm.protocol.plan.report)."""
        planned = plan_episodes(self.settings, clock=self.clock, truth=truth)
        records: list[EpisodeRecord | None] = [None] * len(planned)
        mine = self.shard.of(planned)
        self.total = len(mine)
        queue = iter(mine)

        async def worker() -> None:
            for p in queue:
                records[p.spec.episode] = await self.run_episode(p)

        workers = [asyncio.ensure_future(worker()) for _ in range(self.concurrency)]
        binder = asyncio.ensure_future(self.binder())
        stop = asyncio.ensure_future(self.rt.stop.wait())
        try:
            pending = set(workers)
            while pending:
                done, pending = await asyncio.wait(pending | {stop},
                                                   return_when=asyncio.FIRST_COMPLETED)
                pending.discard(stop)
                for w in done:
                    if w is not stop and w.exception() is not None:
                        raise w.exception()
                if stop in done:
                    if self.rt.error is not None:
                        raise self.rt.error
                    raise RoleFailure(f"stopped ({self.rt.interrupted or 'stop'}) "
                                      f"{self.where()}")
        finally:
            for w in workers:
                w.cancel()
            binder.cancel()
            stop.cancel()
        return report(self.settings, {i: r for i, r in enumerate(records) if r is not None})


def _jsonable(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and np.isnan(v) else v) for k, v in d.items()}


async def run(config: RoleConfig) -> tuple[int, BenchResults | None]:
    """Run the plan in ``config.options['plan']``; returns (exit code, results)."""
    opts = config.options
    settings = BenchSettings.from_dict(opts["plan"])
    async with Runtime(config) as rt:
        env = Environment(rt, settings, opts)
        rt.subscribe(rt.keys.act_all, env.on_act)
        rt.subscribe(rt.keys.ctl("load"), env.on_load)
        rt.subscribe_liveliness(rt.keys.alive_all, env.on_alive)
        rt.announce()
        beat = asyncio.ensure_future(env.heartbeat())
        try:
            await env.wait_roles()
            # The claims of the roles bound by their checked hellos (issue 10).
            claims = [env.hello[w] for w in sorted(env.bound) if w in env.hello]
            settings, truth = merge_claims(settings, env.given, claims)
            env.settings = settings
            env.plan_body = {
                "settings": settings.to_dict(), "clock": env.clock, "truth": truth,
                # issue 12: a recorder (the proxy's claim) wants every node's decisions
                "decisions": any(bool(c.get("decisions")) for c in claims),
                "nonce": secrets.token_hex(8), "pid": os.getpid(), "token": rt.token,
                "keep_roles": not opts.get("stop_roles", True)}
            rt.put(rt.keys.ctl("plan"), control(0, 0, ENVIRONMENT, BROADCAST, env.plan_body))
            await env.plan_taken()
            shard = "" if env.shard.count == 1 else \
                f", shard {env.shard.index} of {env.shard.count}"
            log(config.label, f"running {len(env.shard.of(plan_episodes(settings)))} episodes, "
                              f"concurrency {env.concurrency}, clock {env.clock}{shard}")
            started = time.perf_counter()
            records = await env.run_all(truth)
            seconds = time.perf_counter() - started
        except (RoleFailure, ProtocolError, ValueError) as exc:
            msg = str(exc)
            log(config.label, f"error: {msg}", logging.ERROR)
            rt.put(rt.keys.ctl("error"), control(0, 0, ENVIRONMENT, BROADCAST,
                                                 {"role": "env", "message": msg}))
            return 1, None
        finally:
            beat.cancel()
        results = BenchResults(settings, records, summarize_records(records), seconds)
        # The episodes run, each of which sent up one ctl/result (fewer than the result rows
        # when a silent method's stand for every condition).
        rt.put(rt.keys.ctl("finished"), control(0, 0, ENVIRONMENT, BROADCAST, {
            "episodes": env.total, "seconds": seconds}))
        if opts.get("stop_roles", True):
            rt.put(rt.keys.ctl("stop"), control(0, 0, ENVIRONMENT, BROADCAST, {}))
        log(config.label, f"{len(records)} episodes in {seconds:.2f} s")
    return 0, results


def results_json(results: BenchResults, **extra: Any) -> str:
    from agentcomm.bench.results import json_document
    return json.dumps(json_document(results, **extra))


__all__ = ["Environment", "run", "results_json", "Header"]
