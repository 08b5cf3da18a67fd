"""What NAV and SEARCH share: a coordinator that sends each agent a one-hot directive to its
current goal cell, agents that head for it (or random-walk without one), and arrival within
Manhattan distance 1 (SPEC.md §4)."""

from __future__ import annotations

import numpy as np

from agentcomm.core import Task, Topology, World
from agentcomm.tasks import grid


class DirectedTask(Task):
    """Base of the coordinator-directed tasks; subclasses define the goals and the score."""

    n_goals: int

    def __init__(self, n_agents: int = 4, n_steps: int = 50, grid_size: int = 20) -> None:
        if n_agents < 1 or n_agents > 250:
            raise ValueError(f"n_agents {n_agents} is out of range: valid range is 1 to 250")
        if n_steps < 1:
            raise ValueError(f"n_steps {n_steps} must be at least 1")
        if grid_size < 2:
            raise ValueError(f"grid_size {grid_size} must be at least 2")
        self.n_agents, self.n_steps, self.g = n_agents, n_steps, grid_size
        self.dim = grid_size * grid_size
        self.topology = Topology.coordinator_to_agents(n_agents)
        self.agent_ids = np.arange(n_agents)
        # Random-walk moves of the last (seeds, agents) that acted, for every step: a cache of
        # pure draws (grid.random_walks), so it changes no result.
        self._walks: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def goals(self, seeds: np.ndarray) -> np.ndarray:
        """(E, N, n_goals) goal cells, in the order the coordinator hands them out."""
        raise NotImplementedError

    def start(self, seeds: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def reset(self, seeds: np.ndarray) -> World:
        seeds = np.asarray(seeds, dtype=np.int64)
        return World(seeds, {"pos": self.start(seeds), "goals": self.goals(seeds),
                             "progress": np.zeros((len(seeds), self.n_agents), np.int64)})

    def current_goal(self, world: World) -> np.ndarray:
        """(E, N) the goal cell each agent is on its way to; -1 once it has finished."""
        prog = world["progress"]
        done = prog >= self.n_goals
        goals = world["goals"]
        flat = goals.reshape(-1)  # one flat take: take_along_axis builds index grids first
        k = goals.shape[-1]
        idx = np.arange(0, flat.size, k).reshape(prog.shape) + np.minimum(prog, self.n_goals - 1)
        return np.where(done, -1, flat.take(idx))

    def observe(self, world: World, step: int) -> np.ndarray:
        return world["pos"].copy()

    def sources(self, world: World, obs: np.ndarray, step: int) -> np.ndarray:
        return self.current_goal(world)[..., None]

    def compose(self, sources: np.ndarray) -> np.ndarray:
        return grid.one_hot(sources[..., 0], self.dim)

    def act(self, obs, received, seeds, agents, step):
        target = grid.decode_directive(received, seeds, agents, step)
        walk = self._walk(seeds, agents, step)
        move = np.where(target >= 0, grid.toward(obs, target, self.g), walk)
        return move[..., None]

    def _walk(self, seeds: np.ndarray, agents: np.ndarray, step: int) -> np.ndarray:
        """``grid.random_walk(seeds, agents, step)``, from the per-batch cache when it holds
        these seeds and agents."""
        if not 0 <= step < self.n_steps:
            return grid.random_walk(seeds, agents, step)
        c = self._walks
        if c is None or not (np.array_equal(c[0], seeds) and np.array_equal(c[1], agents)):
            seeds, agents = np.array(seeds), np.array(agents)
            c = self._walks = (seeds, agents, grid.random_walks(seeds, agents, self.n_steps))
        return c[2][step]

    def advance(self, world: World, actions: np.ndarray, step: int) -> None:
        world["pos"] = grid.apply_moves(world["pos"], actions[..., 0], self.g)
        goal = self.current_goal(world)
        arrived = (goal >= 0) & (grid.manhattan(world["pos"], goal, self.g) <= 1)
        world["progress"] = world["progress"] + arrived

    def settings(self):
        return {"n_agents": self.n_agents, "n_steps": self.n_steps, "grid_size": self.g}
