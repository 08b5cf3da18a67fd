"""A proxy restarted within a run: what the environment does when the proxy goes away.

When the proxy's liveliness token disappears (killed, crashed, frozen past its lease), the
environment does not stop the run at once:

* every episode in flight is **marked failed**: its waits end with :class:`ProxyLost`, an
  ``ctl/end`` tells the nodes to forget it, an ``ctl/failed`` message and a log line say which
  episode, at which step, and why.  A failed attempt never produces a result row;
* the environment then waits up to its ``--timeout`` for a proxy of the same run to come back
  (``agentcomm proxy --run <run> ...`` again).  A proxy that comes back with other impairment
  flags than the run's is refused (the run stops, naming both);
* the failed episodes are then run again from their seed, under a fresh wire episode id (the
  nodes refuse a replayed start of an id they have finished), so the results of the run are
  complete and equal to what an uninterrupted run gives.  No proxy within the timeout: the run
  stops with a message naming the proxy's pid and the episodes that failed.

``agentcomm up`` does not use this: there the proxy is a child of the supervisor, whose death
ends the run (a restart is for runs whose roles are started by hand, e.g. on a LAN).
"""

from __future__ import annotations

import asyncio
from dataclasses import replace
from typing import Any

from agentcomm.transport.runtime import RoleFailure, log


class ProxyLost(RoleFailure):
    """The proxy went away while an episode needed it."""


PROXY = ("proxy", "proxy")


class ProxyRestart:
    """The environment's handling of a lost and restarted proxy (see the module docstring)."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.down_since: float | None = None
        self.lost_pid: int | None = None
        self.failed: list[dict[str, Any]] = []
        self.attempts = 0  # proxy losses so far (fresh wire ids per loss)
        self._back = asyncio.Event()  # set while a proxy is alive (every waiter wakes)

    @property
    def down(self) -> bool:
        return self.down_since is not None

    def lost(self, pid: int) -> None:
        """The proxy's token went away: end every wait of the episodes in flight."""
        if self.down:
            return
        self.down_since = self.env.rt.loop.time()  # the loop's clock: virtual in tests
        self.lost_pid = pid
        self._back.clear()
        self.attempts += 1
        env = self.env
        log(env.rt.config.label, f"the proxy (pid {pid}) is gone {env.where()}; episodes in "
                                 f"flight are failed, waiting up to {env.timeout:g} s for a "
                                 "proxy to come back")
        why = ProxyLost(f"the proxy (pid {pid}) went away")
        for futs in (env.act_futs, env.load_futs):
            for fut in futs.values():
                if not fut.done():
                    fut.set_exception(why)

    def check(self) -> None:
        """Raise ProxyLost while the proxy is away (before a step starts)."""
        if self.down:
            raise ProxyLost(f"the proxy (pid {self.lost_pid}) went away")

    def back(self) -> None:
        """A proxy token appeared (called from the liveliness handler)."""
        self._back.set()

    async def after_failure(self, planned: Any, exc: ProxyLost) -> Any:
        """Mark the attempt of ``planned`` failed, wait for a proxy, and return the planned
        episode to run again (a fresh wire id)."""
        env, spec = self.env, planned.spec
        e = spec.episode
        ep = env.inflight.pop(e, None)
        step = ep.t if ep is not None else 0
        for futs in (env.act_futs, env.load_futs):
            fut = futs.pop(e, None)
            if fut is not None and fut.done() and not fut.cancelled():
                fut.exception()  # retrieved: no "never retrieved" warning
        from agentcomm.protocol.lockstep import control
        from agentcomm.wire import BROADCAST, ENVIRONMENT
        reason = f"{exc} at step {step}"
        self.failed.append({"episode": planned.index, "condition": planned.label,
                            "task": spec.task, "method": spec.method, "wire_episode": e,
                            "step": step, "reason": str(exc)})
        env.rt.put(env.keys.ctl("end"), control(e, step, ENVIRONMENT, BROADCAST, {}))
        env.rt.put(env.keys.ctl("failed"), control(e, step, ENVIRONMENT, BROADCAST,
                                                   self.failed[-1]))
        log(env.rt.config.label, f"episode {e} ({spec.task} {spec.method} {planned.label} "
                                 f"#{planned.index}) FAILED: {reason}; it will run again")
        await self.wait_back()
        fresh = e + env.total * self.attempts
        if fresh >= 1 << 32:
            raise RoleFailure(f"episode {e}: no wire id left for a retry")
        return replace(planned, spec=replace(spec, episode=fresh))

    async def wait_back(self) -> None:
        """Wait until a proxy of the run is alive again (at most ``--timeout`` from its loss),
        and check it runs the run's channel."""
        env = self.env
        if not self.down:
            return
        deadline = self.down_since + env.timeout
        while PROXY not in env.alive:
            left = deadline - env.rt.loop.time()
            if left <= 0:
                failed = ", ".join(str(f["wire_episode"]) for f in self.failed) or "none"
                raise RoleFailure(
                    f"the proxy (pid {self.lost_pid}) is gone and no proxy came back within "
                    f"{env.timeout:g} s (episodes failed: {failed}). Restart it with "
                    f"agentcomm proxy --run {env.keys.run} and the same impairment flags")
            self._back.clear()
            try:
                await env.rt.wait(self._back, left, "a proxy to come back")
            except RoleFailure:
                if env.rt.error is not None or env.rt.stop.is_set():
                    raise
        if self.down:
            self.check_claims()
            log(env.rt.config.label, f"a proxy (pid {env.alive[PROXY]}) is back after "
                                     f"{env.rt.loop.time() - self.down_since:.1f} s")
            self.down_since = None

    def check_claims(self) -> None:
        from agentcomm.settings import ChannelSettings
        env = self.env
        claims = [c for c in env.rt.query_configs(timeout=min(10.0, env.timeout))
                  if c.get("role") == "proxy"]
        for c in claims:
            if c.get("channel") is None:
                continue
            theirs = ChannelSettings.from_dict(c["channel"])
            if theirs != env.settings.channel:
                raise RoleFailure(
                    f"the restarted proxy (pid {c.get('pid')}) runs channel {theirs.label()} "
                    f"but this run uses {env.settings.channel.label()}: restart it with the "
                    "run's impairment flags")
