"""Which starts a role takes: only episodes of the plan its environment published.

The environment publishes its plan on ``ctl/plan`` (the merged settings, clock, truth, a
fresh random ``nonce`` per environment run, and its pid and liveliness token) before the
first start.  A role recomputes the plan's episodes from it (:func:`plan_episodes`, the
same pure function the environment uses) and takes a start only when its spec *is* the
planned spec of that episode (retries of a failed attempt carry ``episode + k x total``).
A new nonce is a new run of an environment (``--keep-roles``): the role forgets every episode
of the previous one, so ids start again at 0.

Pure: no I/O; the roles hold one :class:`PlanGate` each.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from agentcomm.bench.conditions import BenchSettings
from agentcomm.protocol.lockstep import EpisodeSpec
from agentcomm.protocol.plan import plan_episodes


class PlanGate:
    """The published plan a role checks starts against (None until one arrives)."""

    def __init__(self, max_held: int = 10_000) -> None:
        self.nonce: str | None = None
        self.specs: list[EpisodeSpec] | None = None
        self.body: dict[str, Any] = {}
        # Starts that came before any plan: Zenoh keeps no order across keys, so a role can
        # hear a start before the plan it belongs to; they are handled again once it arrives.
        self.max_held = max_held
        self._held: list[tuple[str, bytes]] = []

    def hold(self, key: str, payload: bytes) -> bool:
        """Keep a start that came before any plan; False when there is no room for it."""
        if len(self._held) >= self.max_held:
            return False
        self._held.append((key, payload))
        return True

    def take_held(self) -> list[tuple[str, bytes]]:
        """The held starts (and forget them), to handle again now that a plan is here."""
        held, self._held = self._held, []
        return held

    @property
    def ready(self) -> bool:
        return self.specs is not None

    def publish(self, body: dict[str, Any]) -> bool:
        """Take a ``ctl/plan`` body; True when it starts a new run (a nonce not seen last).
        Raises ValueError/TypeError/KeyError for a body that is not a plan."""
        nonce = body.get("nonce")
        if self.specs is not None and nonce == self.nonce:
            return False
        settings = BenchSettings.from_dict(body["settings"])
        planned = plan_episodes(settings, clock=str(body.get("clock", "lockstep")),
                                truth=bool(body.get("truth", False)))
        self.specs = [p.spec for p in planned]
        self.nonce, self.body = nonce, body
        return True

    def problem(self, spec: EpisodeSpec) -> str | None:
        """Why ``spec`` is not a start of the published plan (None: it is)."""
        if not self.specs:
            return f"start of episode {spec.episode}, but the published plan has no episodes"
        planned = self.specs[spec.episode % len(self.specs)]
        if replace(planned, episode=spec.episode) != spec:
            return (f"start of episode {spec.episode} is not in the published plan (forged, "
                    "or from another environment on this run)")
        return None
