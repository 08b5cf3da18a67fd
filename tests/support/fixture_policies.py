"""Policies for the tests: deterministic, and different from the scripted ones, so a test can
tell that the plug-in (not the task's own rule) acted."""

from __future__ import annotations

import numpy as np

from agentcomm.core import Policy, PolicyInput, Task
from agentcomm.envs.observation import ObservationPolicy
from agentcomm.tasks import grid


class TowardOrStay(ObservationPolicy):
    """NAV/SEARCH: head for the received directive's peak, stay without one (never walks).
    CP: report only the agent's own detections (ignores what was received)."""

    name = "toward-or-stay"

    def predict(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        own, rec = obs["own"], obs["received"]
        if own.shape[-1] != 2:  # CP: own detection grid
            return own
        g = int(round(np.sqrt(rec.shape[-1])))
        target = np.where(rec.max(axis=-1) >= 0.5, rec.argmax(axis=-1), -1)
        return np.where(target >= 0, grid.toward(own, target, g), grid.STAY)


class StaleAware(ObservationPolicy):
    """Uses the message age: stays whenever the newest directive is older than 2 steps."""

    name = "stale-aware"
    uses_age = True

    def predict(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        moves = TowardOrStay().predict(obs)
        return np.where(obs["age"].max(axis=-1) > 2, grid.STAY, moves) if \
            obs["own"].shape[-1] == 2 else moves


class Impure(Policy):
    """Breaks the contract: its actions depend on how many times it was called."""

    name = "impure"

    def __init__(self) -> None:
        self.calls = 0

    def act(self, task: Task, x: PolicyInput) -> np.ndarray:
        self.calls += 1
        return np.full(x.obs.shape[:2] + (1,), self.calls % 5, dtype=np.int64)


class WrongShape(Policy):
    name = "wrong-shape"

    def act(self, task: Task, x: PolicyInput) -> np.ndarray:
        return np.zeros(x.obs.shape[:2], dtype=np.int64)
