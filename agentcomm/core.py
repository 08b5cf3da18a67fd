"""The whole contract between tasks, methods and the channel, in one place.

Everything is vectorised over a leading *episode* axis ``E`` so that one implementation serves a
batch of thousands of episodes in process and a single episode (``E == 1``) in a networked role.

Vocabulary (SPEC.md §3):

* a **node** is an agent (ids ``0..N-1``) or the coordinator (:data:`agentcomm.wire.COORDINATOR`);
* a **message** is what one sender wants to share in a step (a ``D``-element vector in [0, 1]),
  addressed to one or more receivers;
* a **link** is an ordered (sender, receiver) pair; each link carries its own copies of a message
  and impairs them independently;
* a method may put up to ``copies`` copies of a message on each of its links per step.

Shapes used throughout: ``M`` messages, ``L`` links, ``C`` copies, ``R`` receivers (agents),
``K`` incoming links per receiver (padded), ``D`` elements per message.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import numpy as np

from agentcomm.wire import COORDINATOR


@dataclass(frozen=True)
class Topology:
    """Who sends which message to whom; fixed for a task and a number of agents."""

    n_agents: int
    message_sender: tuple[int, ...]          # node id of each message's sender (length M)
    links: tuple[tuple[int, int, int], ...]  # (sender node, receiver agent, message index)

    def __post_init__(self) -> None:
        for s, r, m in self.links:
            if not 0 <= r < self.n_agents:
                raise ValueError(f"link receiver {r} is not an agent id 0..{self.n_agents - 1}")
            if not 0 <= m < len(self.message_sender) or self.message_sender[m] != s:
                raise ValueError(f"link ({s}->{r}) names message {m} of another sender")

    @property
    def n_messages(self) -> int:
        return len(self.message_sender)

    @property
    def n_links(self) -> int:
        return len(self.links)

    @cached_property
    def link_sender(self) -> np.ndarray:
        return np.array([s for s, _, _ in self.links], dtype=np.int64)

    @cached_property
    def link_receiver(self) -> np.ndarray:
        return np.array([r for _, r, _ in self.links], dtype=np.int64)

    @cached_property
    def link_message(self) -> np.ndarray:
        return np.array([m for _, _, m in self.links], dtype=np.int64)

    @cached_property
    def inbox_links(self) -> np.ndarray:
        """``(R, K)`` table of the links into each receiver (``-1`` pads), in link order."""
        per = [[i for i, (_, r, _) in enumerate(self.links) if r == a]
               for a in range(self.n_agents)]
        k = max((len(p) for p in per), default=0)
        table = np.full((self.n_agents, max(k, 1)), -1, dtype=np.int64)
        for a, p in enumerate(per):
            table[a, : len(p)] = p
        return table

    @cached_property
    def inbox_is_reshape(self) -> bool:
        """True when links are receiver-major with equal in-degree: inbox = reshape."""
        t = self.inbox_links
        return bool((t.reshape(-1) == np.arange(t.size)).all()) and t.size == self.n_links

    def link_index(self, sender: int, receiver: int) -> int:
        for i, (s, r, _) in enumerate(self.links):
            if s == sender and r == receiver:
                return i
        raise KeyError(f"no link {sender}->{receiver} in this topology")

    @staticmethod
    def all_to_all(n_agents: int) -> Topology:
        """Every agent broadcasts one message to every other agent (CP).

        Links are listed receiver by receiver, so the inbox is a reshape, not a gather."""
        links = tuple((s, r, s) for r in range(n_agents) for s in range(n_agents) if r != s)
        return Topology(n_agents, tuple(range(n_agents)), links)

    @staticmethod
    def coordinator_to_agents(n_agents: int) -> Topology:
        """The coordinator sends each agent its own directive (NAV, SEARCH)."""
        links = tuple((COORDINATOR, a, a) for a in range(n_agents))
        return Topology(n_agents, (COORDINATOR,) * n_agents, links)


@dataclass(frozen=True)
class Outgoing:
    """What a method puts on the wire in one step, per message and copy.

    ``content`` (E, M, D) float32 is the encoded vector (e.g. already quantized); copy ``c`` of
    message ``m`` carries its first ``n[e, m, c]`` elements at ``bits[e, m, c]`` bits each.
    """

    content: np.ndarray
    sent: np.ndarray   # (E, M, C) bool
    n: np.ndarray      # (E, M, C) int
    bits: np.ndarray   # (E, M, C) int: 32 (float32) or 4 (4-bit)


@dataclass(frozen=True)
class Inbox:
    """What the channel hands the receivers in one step: per receiver and incoming link, the
    newest delivered copy (or a stale repeat).  Shapes (E, R, K[, D])."""

    present: np.ndarray  # bool: a copy is handed on this link this step
    stamp: np.ndarray    # int: header timestamp (sender step mod 2**16) of the handed copy
    stale: np.ndarray    # bool: the copy is a stale repeat (D5)
    n: np.ndarray        # int: elements that survived truncation
    content: np.ndarray  # float32 (E, R, K, D): always zero where nothing is handed or truncated


@dataclass(frozen=True)
class EncodeContext:
    """What a sender knows when it encodes: the step and, in bit-budget mode, the budget."""

    step: int
    budget_bits: np.ndarray  # (E,) float: per-link per-step budget; inf when there is none


class Method(ABC):
    """A communication strategy: what to send (``encode``) and how to read (``decode``).

    Implement these three methods to evaluate your own strategy with
    ``agentcomm bench --method mypkg.mymod:MyMethod``.  Methods must be deterministic: any
    randomness must come from :mod:`agentcomm.draws` keyed by the episode seed.
    """

    name: ClassVar[str] = "method"
    #: most copies of one message this method puts on a link per step
    copies: int = 1

    @abstractmethod
    def encode(self, vectors: np.ndarray, ctx: EncodeContext) -> Outgoing:
        """``vectors`` (E, M, D) in [0, 1] -> the copies to send this step."""

    @abstractmethod
    def init_state(self, n_episodes: int, n_receivers: int, n_slots: int, dim: int) -> Any:
        """Receive-side memory for ``n_receivers`` agents with ``n_slots`` incoming links."""

    @abstractmethod
    def decode(self, state: Any, inbox: Inbox, step: int) -> np.ndarray:
        """Fold this step's inbox into the state; return the received view (E, R, D)."""

    def params(self) -> dict[str, Any]:
        """Parameters recorded with the results."""
        return {}


@dataclass
class World:
    """A task's mutable state for a batch of episodes; fields are numpy arrays with axis 0 = E."""

    seeds: np.ndarray
    arrays: dict[str, np.ndarray]

    def __getitem__(self, key: str) -> np.ndarray:
        return self.arrays[key]

    def __setitem__(self, key: str, value: np.ndarray) -> None:
        self.arrays[key] = value


class Task(ABC):
    """A cooperative task split along the process boundaries of the networked emulator.

    Per step ``t``: the environment computes ``observe`` (sent to each agent, not impaired) and
    ``sources`` (what each message is made from: an agent's observation or the coordinator's
    view); the senders ``compose`` message vectors; the channel delivers; each agent ``act``s on
    its observation and its method's received view; the environment ``advance``s the world.
    """

    name: ClassVar[str] = "task"
    n_steps: int
    n_agents: int
    dim: int
    topology: Topology

    @abstractmethod
    def reset(self, seeds: np.ndarray) -> World:
        """Fresh worlds for episodes with these seeds (E,)."""

    @abstractmethod
    def observe(self, world: World, step: int) -> np.ndarray:
        """Per-agent observations (E, N, X)."""

    @abstractmethod
    def sources(self, world: World, obs: np.ndarray, step: int) -> np.ndarray:
        """Per-message inputs (E, M, Y): what each sender knows when it composes."""

    @abstractmethod
    def compose(self, sources: np.ndarray) -> np.ndarray:
        """Message vectors (E, M, D) in [0, 1] from their sources."""

    @abstractmethod
    def act(self, obs: np.ndarray, received: np.ndarray, seeds: np.ndarray,
            agents: np.ndarray, step: int) -> np.ndarray:
        """Actions (E, n, A) of the agents with ids ``agents`` (n,), from their observations
        (E, n, X) and received views (E, n, D).  Pure: the same inputs give the same actions."""

    @abstractmethod
    def advance(self, world: World, actions: np.ndarray, step: int) -> None:
        """Apply all agents' actions (E, N, A) and score the step."""

    @abstractmethod
    def score(self, world: World) -> dict[str, np.ndarray]:
        """Per-episode results (E,): always ``performance`` (percent), more where they apply."""

    def settings(self) -> dict[str, Any]:
        """Task parameters recorded with the results."""
        return {"n_agents": self.n_agents, "n_steps": self.n_steps}


@dataclass(frozen=True)
class PolicyInput:
    """What a batch of agents knows when it acts at one step: rows are (episode, agent).

    ``obs`` (E, n, X) is each agent's own view (``Task.observe``), ``received`` (E, n, D) what
    its method decoded from this step's deliveries; ``age`` (E, n, K), when the policy asks for
    it, the steps since the newest message handed on each incoming link was sent (-1: none yet).
    """

    obs: np.ndarray
    received: np.ndarray
    seeds: np.ndarray  # (E,)
    agents: np.ndarray  # (n,) agent ids
    step: int
    age: np.ndarray | None = None


class Policy(ABC):
    """How agents act: ``PolicyInput`` -> actions (E, n, A) in the layout of ``Task.act``.

    Each task's own ``act`` is its scripted policy (:class:`agentcomm.tasks.policy.Scripted`,
    the default plug-in); give your own with ``agentcomm bench --policy pkg.mod:Class``.  Like
    methods, policies are pure and row-wise: row (e, a) of the actions depends only on row
    (e, a) of the input, so one call serves a whole batch of episodes, or one agent process.
    """

    name: ClassVar[str] = "policy"
    #: True when ``act`` reads ``PolicyInput.age`` (runners track message ages only then)
    uses_age: ClassVar[bool] = False

    @abstractmethod
    def act(self, task: Task, x: PolicyInput) -> np.ndarray:
        """Actions (E, n, A) of the agents ``x.agents`` for the task's ``advance``."""

    def params(self) -> dict[str, Any]:
        """Parameters recorded with the results."""
        return {}
