"""The benchmark's tasks as PettingZoo ``ParallelEnv``s behind the same impaired channel.

One episode at a time, the steps of :func:`agentcomm.bench.runner.run_batch` exactly (observe,
compose, encode, transmit, deliver, decode, act, advance), with the same task, method and
channel objects and the same seeds, so that the scripted policy played through the environment
reproduces ``bench`` episode for episode (tests/test_envs.py).

Communication as an action (``comm="vector"`` or ``"discrete"``): every sender of the task's
topology chooses what it sends; in NAV and SEARCH the sender is the coordinator, which then is
an agent of the environment too.  The choice made with the actions of step t is sent at step
t + 1 (it is made after seeing step t); step 0 sends what the task composes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from agentcomm.channel import Channel
from agentcomm.core import EncodeContext, Outgoing, Policy, PolicyInput, Task
from agentcomm.envs.observation import observations, task_actions
from agentcomm.methods import make_method
from agentcomm.methods.base import F32_BITS
from agentcomm.settings import FULL_PAYLOAD_BITS, ChannelSettings
from agentcomm.tasks import make_task
from agentcomm.tasks.directed import DirectedTask
from agentcomm.tasks.perception import Perception
from agentcomm.tasks.policy import MessageAges
from agentcomm.wire import COORDINATOR

COMM_MODES = (None, "vector", "discrete")
#: discrete communication choices, per message and step
SKIP, SEND, REDUNDANT = 0, 1, 2
#: the first episode's seed when reset() is given none (SPEC.md §2: episode e uses 42 + e)
DEFAULT_SEED = 42


def _agent_name(i: int) -> str:
    return f"agent_{i}"


class AgentCommParallelEnv(ParallelEnv):
    """A task of the benchmark for learning agents; see :func:`agentcomm.envs.parallel_env`."""

    metadata = {"name": "agentcomm_v0", "render_modes": [], "is_parallelizable": True}

    def __init__(self, task: str | Task = "nav", agents: int = 4, method: str = "full", *,
                 age: bool = False, comm: str | None = None, comm_cost: float = 0.0,
                 task_params: dict[str, Any] | None = None,
                 method_params: dict[str, Any] | None = None, render_mode: str | None = None,
                 **channel: Any) -> None:
        if comm not in COMM_MODES:
            raise ValueError(f"comm {comm!r} is not one of None, 'vector', 'discrete'")
        if not comm_cost >= 0:
            raise ValueError(f"comm_cost {comm_cost} must be >= 0")
        if render_mode is not None:
            raise ValueError("agentcomm environments do not render; use render_mode=None")
        self.task = task if isinstance(task, Task) else make_task(
            task, n_agents=agents, **(task_params or {}))
        self.method = make_method(method, **(method_params or {}))
        self.channel_settings = ChannelSettings(**channel)
        self.age_obs, self.comm, self.comm_cost = age, comm, float(comm_cost)
        self.render_mode = None
        topo = self.task.topology
        self._senders = list(dict.fromkeys(topo.message_sender))
        self._msgs = {s: [m for m, x in enumerate(topo.message_sender) if x == s]
                      for s in self._senders}
        n = self.task.n_agents
        names = [_agent_name(i) for i in range(n)]
        if comm and COORDINATOR in self._senders:
            names.append("coordinator_0")
        self.possible_agents = names
        self.agent_node = {a: (COORDINATOR if a == "coordinator_0" else i)
                           for i, a in enumerate(names)}
        self._obs_spaces = {a: self._observation_space(a) for a in names}
        self._act_spaces = {a: self._action_space(a) for a in names}
        self.agents: list[str] = []
        self._seed: int | None = None

    # -- spaces ---------------------------------------------------------------------------------
    def _own_space(self) -> spaces.Space:
        t = self.task
        if isinstance(t, DirectedTask):
            return spaces.Box(0, t.g - 1, (2,), np.int64)
        if isinstance(t, Perception):
            return spaces.Box(0.0, 1.0, (t.dim,), np.float32)
        raise TypeError(f"task {t.name!r} has no environment observation layout "
                        "(cp, nav and search do)")

    def _comm_space(self, node: int) -> spaces.Space:
        k = len(self._msgs[node])
        if self.comm == "vector":
            return spaces.Box(0.0, 1.0, (k, self.task.dim), np.float32)
        return spaces.MultiDiscrete([3] * k)

    def _observation_space(self, agent: str) -> spaces.Space:
        t = self.task
        step = spaces.Box(0, t.n_steps - 1, (1,), np.int64)
        if agent == "coordinator_0":
            k = len(self._msgs[COORDINATOR])
            return spaces.Dict({"sources": spaces.Box(-1.0, float(t.dim), (k, 1), np.float32),
                                "step": step})
        d = {"own": self._own_space(), "received": spaces.Box(0.0, 1.0, (t.dim,), np.float32),
             "step": step}
        if self.age_obs:
            k = t.topology.inbox_links.shape[1]
            d["age"] = spaces.Box(-1, 65535, (k,), np.int64)
        return spaces.Dict(d)

    def _action_space(self, agent: str) -> spaces.Space:
        node = self.agent_node[agent]
        if agent == "coordinator_0":
            return self._comm_space(node)
        t = self.task
        base = spaces.Discrete(5) if isinstance(t, DirectedTask) else \
            spaces.Box(0.0, 1.0, (t.dim,), np.float32)
        if self.comm and node in self._msgs:
            return spaces.Dict({"act": base, "comm": self._comm_space(node)})
        return base

    def observation_space(self, agent: str) -> spaces.Space:
        return self._obs_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._act_spaces[agent]

    # -- episode --------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        """Start an episode with ``seed`` (bench's episode e has seed 42 + e); without one, the
        seed after the previous episode's (42 first)."""
        if seed is None:
            seed = DEFAULT_SEED if self._seed is None else self._seed + 1
        self._seed = int(seed)
        t = self.task
        seeds = np.array([self._seed], dtype=np.int64)
        copies = max(self.method.copies, 2) if self.comm == "discrete" else self.method.copies
        self._seeds = seeds
        self.world = t.reset(seeds)
        self.channel = Channel([self.channel_settings], seeds, t.topology, t.n_steps, copies,
                               t.dim)
        slots = t.topology.inbox_links.shape[1]
        self._state = self.method.init_state(1, t.n_agents, slots, t.dim)
        self._ages = MessageAges(1, t.n_agents, slots)
        self._ids = np.arange(t.n_agents)
        self._choice: np.ndarray | None = None  # comm choices for the next step
        self.t = 0
        self._value = 0.0  # what the start already scores (SEARCH: a target under an agent)
        self.agents = list(self.possible_agents)
        self._deliver()
        return self._observe(), self._infos()

    def _team_value(self) -> float:
        """The team's score so far; rewards are its increments from 0, so they add up to
        bench's performance (CP's mean F1 counts each step as 1/n_steps of it)."""
        if isinstance(self.task, Perception):
            return float(100.0 * self.world["f1"][0] / self.task.n_steps)
        return float(self.task.score(self.world)["performance"][0])

    def _deliver(self) -> None:
        """Step t up to the agents' decision: what they observe and what reached them."""
        t, task = self.t, self.task
        obs = task.observe(self.world, t)
        self._sources = task.sources(self.world, obs, t)
        vectors = task.compose(self._sources)
        if self.comm == "vector" and self._choice is not None:
            vectors = self._choice[None]
        ctx = EncodeContext(step=t, budget_bits=self.channel.params.budget_bits)
        out = self.method.encode(vectors, ctx)
        if self.comm == "discrete":
            choice = self._choice if self._choice is not None else \
                np.full(task.topology.n_messages, SEND, np.int64)
            out = _gate(out, vectors, choice[None])
        bits_before = int(self.channel.load.payload_bits[0])
        self.channel.transmit(t, out)
        self._step_bits = int(self.channel.load.payload_bits[0]) - bits_before
        inbox = self.channel.inbox(self.channel.deliver(t))
        received = self.method.decode(self._state, inbox, t)
        age = self._ages.update(inbox, t)
        self.x = PolicyInput(obs, received, self._seeds, self._ids, t, age)
        rows = observations(task, self.x, self.age_obs)
        self._rows = {k: v[0] for k, v in rows.items()}

    def _observe(self) -> dict[str, Any]:
        out = {}
        for a in self.agents:
            node = self.agent_node[a]
            if node == COORDINATOR:
                src = self._sources[0, self._msgs[COORDINATOR]].astype(np.float32)
                out[a] = {"sources": src.reshape(len(self._msgs[COORDINATOR]), -1),
                          "step": np.array([self.t], np.int64)}
            else:
                out[a] = {k: v[node].copy() for k, v in self._rows.items()}
        return out

    def _infos(self) -> dict[str, dict[str, Any]]:
        load = self.channel.load
        common = {"seed": self._seed, "step": self.t, "messages": int(load.messages[0]),
                  "payload_bits": int(load.payload_bits[0]),
                  "wire_bytes": int(load.wire_bytes[0])}
        return {a: {**common, "agent_id": self.agent_node[a]} for a in self.agents}

    def policy_actions(self, policy: Policy) -> dict[str, Any]:
        """Every agent's action this step from an :class:`agentcomm.core.Policy` (e.g. the
        scripted one), in the environment's action layout."""
        a = policy.act(self.task, self.x)[0]
        moves = isinstance(self.task, DirectedTask)
        return {_agent_name(i): (int(a[i, 0]) if moves else a[i].astype(np.float32))
                for i in range(self.task.n_agents)}

    def step(self, actions: dict[str, Any]):
        if not self.agents:
            raise RuntimeError("the episode is over: call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for {missing}: every live agent acts every step")
        task = self.task
        moves = isinstance(task, DirectedTask)
        own, choice = [], None
        if self.comm:
            m = task.topology.n_messages
            choice = np.zeros((m, task.dim), np.float32) if self.comm == "vector" else \
                np.zeros(m, np.int64)
        for a in self.agents:
            node, act = self.agent_node[a], actions[a]
            if self.comm and node in self._msgs:
                comm_part = act if node == COORDINATOR else act["comm"]
                choice[self._msgs[node]] = _comm_value(self.comm, comm_part,
                                                       len(self._msgs[node]))
                if node == COORDINATOR:
                    continue
                act = act["act"]
            own.append(int(np.asarray(act).reshape(())) if moves else
                       np.asarray(act, np.float32).reshape(task.dim))
        task.advance(self.world, task_actions(task, np.stack(own)[None]), self.t)
        value = self._team_value()
        reward = value - self._value - self.comm_cost * self._step_bits / FULL_PAYLOAD_BITS
        self._value = value
        self._choice = choice
        self.t += 1
        last = self.t >= task.n_steps
        rewards = dict.fromkeys(self.agents, reward)
        terms = dict.fromkeys(self.agents, False)
        truncs = dict.fromkeys(self.agents, last)
        if last:
            obs = self._observe()
            infos = self._infos()
            score = {k: float(v[0]) for k, v in task.score(self.world).items()}
            for i in infos.values():
                i.update(score)
            self.agents = []
        else:
            self._deliver()
            obs, infos = self._observe(), self._infos()
        return obs, rewards, terms, truncs, infos

    def close(self) -> None:
        pass


def _comm_value(mode: str, value: Any, k: int) -> np.ndarray:
    a = np.asarray(value)
    if mode == "vector":
        return np.clip(a.astype(np.float32).reshape(k, -1), 0.0, 1.0)
    a = a.astype(np.int64).reshape(k)
    if a.size and (a.min() < SKIP or a.max() > REDUNDANT):
        raise ValueError(f"discrete communication choices are 0 skip, 1 send, 2 redundant; "
                         f"got {a.tolist()}")
    return a


def _gate(out: Outgoing, vectors: np.ndarray, choice: np.ndarray) -> Outgoing:
    """The method's first copy of each message sent 0, 1 or 2 times as the senders chose.  A
    method that sends nothing (no-comm) lends no copy: the full float32 vector is sent."""
    e, m, d = vectors.shape
    if out.sent.shape[-1]:
        content, n0, b0 = out.content, out.n[..., 0], out.bits[..., 0]
    else:
        content = vectors.astype(np.float32)
        n0 = np.full((e, m), d, np.int64)
        b0 = np.full((e, m), F32_BITS, np.int64)
    sent = np.stack([choice >= SEND, choice == REDUNDANT], axis=-1)
    return Outgoing(content=content, sent=sent, n=np.stack([n0, n0], axis=-1),
                    bits=np.stack([b0, b0], axis=-1))
