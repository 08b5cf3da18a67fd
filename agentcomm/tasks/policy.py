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


__all__ = ["POLICIES", "MessageAges", "Scripted", "make_policy"]
