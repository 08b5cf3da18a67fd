"""What an agent of :mod:`agentcomm.envs` observes and how its env action becomes a task action.

One definition, used by the PettingZoo environment and by :class:`ObservationPolicy` inside
``bench`` and ``up``, so a policy trained in the environment sees exactly the same inputs when
it is evaluated there.  numpy only: a trained policy runs without pettingzoo installed.

Per agent, a dict of arrays:

* ``own``: the task's own view (NAV/SEARCH: row and column, int64; CP: its detection grid);
* ``received``: what its method decoded from this step's deliveries (D floats in [0, 1]);
* ``step``: the step index (1 int64): the scripted policies draw their random walks from it;
* ``age`` (optional): per incoming link, steps since the newest handed message was sent, -1
  before the first.
"""

from __future__ import annotations

from abc import abstractmethod

import numpy as np

from agentcomm.core import Policy, PolicyInput, Task
from agentcomm.tasks.directed import DirectedTask


def observations(task: Task, x: PolicyInput, with_age: bool) -> dict[str, np.ndarray]:
    """The observations of every (episode, agent) row of ``x``: arrays (E, n, ...)."""
    e, n = x.obs.shape[:2]
    own = x.obs.astype(np.int64) if isinstance(task, DirectedTask) else \
        x.obs.astype(np.float32)
    out = {"own": own, "received": x.received.astype(np.float32),
           "step": np.full((e, n, 1), x.step, dtype=np.int64)}
    if with_age:
        if x.age is None:
            raise ValueError("observations with age need PolicyInput.age (set uses_age)")
        out["age"] = x.age.astype(np.int64)
    return out


def task_actions(task: Task, actions: np.ndarray) -> np.ndarray:
    """Env actions (..., ) moves or (..., D) maps -> the task's action layout (..., A)."""
    a = np.asarray(actions)
    if isinstance(task, DirectedTask):
        moves = a.astype(np.int64)
        if moves.size and (moves.min() < 0 or moves.max() > 4):
            raise ValueError(f"moves must be 0..4 (up, down, left, right, stay), got "
                             f"{moves.min()}..{moves.max()}")
        return moves[..., None]
    return np.clip(a.astype(np.float32), 0.0, 1.0)


class ObservationPolicy(Policy):
    """A policy over the environment's observations, usable in ``bench --policy`` and ``up``.

    Implement :meth:`predict`: a batch of observations (a dict of arrays with one leading row
    per (episode, agent)) -> one env action per row (NAV/SEARCH: a move 0..4; CP: a map of D
    values).  Set ``uses_age = True`` to get the ``age`` entry.
    """

    name = "observation-policy"

    @abstractmethod
    def predict(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        """(B, ...) observations -> (B,) moves or (B, D) maps."""

    def act(self, task: Task, x: PolicyInput) -> np.ndarray:
        e, n = x.obs.shape[:2]
        rows = {k: v.reshape((e * n,) + v.shape[2:])
                for k, v in observations(task, x, self.uses_age).items()}
        a = np.asarray(self.predict(rows))
        if a.shape[0] != e * n:
            raise ValueError(f"{type(self).__name__}.predict returned {a.shape[0]} actions for "
                             f"{e * n} observations")
        return task_actions(task, a.reshape((e, n) + a.shape[1:]))
