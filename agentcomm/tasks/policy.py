"""Policies as plug-ins (issue 17): the scripted default, loading a user's own, message ages.

A policy decides the agents' actions from what they observe and what their method decoded;
the task's own ``act`` is the scripted policy of SPEC.md §4 and stays the default, so every
result without ``--policy`` is unchanged.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np

from agentcomm.core import Inbox, Policy, PolicyInput, Task
from agentcomm.wire import age as serial_age
from agentcomm.wire import serial_newer


class Scripted(Policy):
    """The task's own rule (SPEC.md §4): head for the decoded directive / fuse the maps."""

    name = "scripted"

    def act(self, task: Task, x: PolicyInput) -> np.ndarray:
        return task.act(x.obs, x.received, x.seeds, x.agents, x.step)


POLICIES: dict[str, type[Policy]] = {"scripted": Scripted}


def make_policy(spec: str) -> Policy:
    """A policy by registry name, or ``package.module:Name`` (a class built without arguments,
    or an instance) for a user's own."""
    if spec in POLICIES:
        return POLICIES[spec]()
    if ":" not in spec:
        raise ValueError(f"unknown policy {spec!r}; choose one of {', '.join(POLICIES)}, "
                         "or give your own as package.module:ClassName")
    mod_name, _, attr = spec.partition(":")
    try:
        module = importlib.import_module(mod_name)
    except ImportError as exc:
        raise ValueError(f"cannot import module {mod_name!r} for policy {spec!r}: {exc}. "
                         "Is it installed or on PYTHONPATH?") from None
    obj: Any = getattr(module, attr, None)
    if obj is None:
        raise ValueError(f"module {mod_name!r} has no attribute {attr!r} (policy {spec!r})")
    if isinstance(obj, type):
        try:
            obj = obj()
        except TypeError as exc:
            raise ValueError(f"policy {spec!r} must be buildable without arguments: {exc}") \
                from None
    if not isinstance(obj, Policy):
        raise ValueError(f"{spec!r} is not an agentcomm.core.Policy (implement act(task, x))")
    return obj


def probe_policy(policy: Policy, task: Task) -> None:
    """Let ``policy`` act once at step 0 of ``task`` (nothing received yet) and check the action
    layout, so that a policy made for another task fails before a run, not in its middle.
    Raises ValueError naming the policy and the task (``check_policy`` checks much more)."""
    seeds = np.array([42], dtype=np.int64)
    world = task.reset(seeds)
    obs = task.observe(world, 0)
    received = np.zeros((1, task.n_agents, task.dim), np.float32)
    agents = np.arange(task.n_agents)
    slots = task.topology.inbox_links.shape[1]
    age = np.full((1, task.n_agents, slots), -1, np.int64) if policy.uses_age else None
    want = task.act(obs, received, seeds, agents, 0)
    try:
        got = np.asarray(policy.act(task, PolicyInput(obs, received, seeds, agents, 0, age)))
    except Exception as exc:  # noqa: BLE001 - any failure of user code is reported as such
        raise ValueError(f"policy {policy.name!r} cannot act in task {task.name!r}: "
                         f"{type(exc).__name__}: {exc}") from exc
    if got.shape != want.shape:
        raise ValueError(f"policy {policy.name!r} gives actions of shape {got.shape} in task "
                         f"{task.name!r}, which needs {want.shape}: is it made for this task?")


class MessageAges:
    """Per receiver and incoming link, the age of the newest message handed so far.

    "Newest" by header timestamp (RFC 1982 on 16 bits, as the resilient buffer orders them), so
    a late or stale copy never makes a link look fresher than it is.
    """

    def __init__(self, n_episodes: int, n_receivers: int, n_slots: int) -> None:
        shape = (n_episodes, n_receivers, n_slots)
        self.has = np.zeros(shape, bool)
        self.stamp = np.zeros(shape, np.int64)

    def update(self, inbox: Inbox, step: int) -> np.ndarray:
        """Fold this step's inbox in; return the ages (E, R, K), -1 where nothing came yet."""
        newer = inbox.present & (~self.has | serial_newer(inbox.stamp, self.stamp))
        self.stamp = np.where(newer, inbox.stamp, self.stamp)
        self.has = self.has | newer
        return np.where(self.has, serial_age(step % 65536, self.stamp), -1).astype(np.int64)


__all__ = ["POLICIES", "MessageAges", "Scripted", "make_policy", "probe_policy"]
