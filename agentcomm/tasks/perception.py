"""Cooperative perception (CP, SPEC.md §4): static sensors, one 10 x 10 quadrant each, sharing
noisy detection grids; the team output is the union of the agents' fused maps.

``p_miss`` and ``p_fa`` are the only calibration knobs of the benchmark (docs/reproduction.md):
they are set so that clean F1 is near the published 95.8.
"""

from __future__ import annotations

import functools

import numpy as np

from agentcomm.core import Task, Topology, World
from agentcomm.draws import integers, per_seed, permutation, purpose, uniform
from agentcomm.rows import count_true

P_OBJECTS = purpose("cp-objects")
P_SENSE = purpose("cp-sense")
P_OBJ_MOVE = purpose("cp-object-move")
P_OBJ_DIR = purpose("cp-object-direction")
_NEIGHBOURS = np.array([[-1, 0], [1, 0], [0, -1], [0, 1]])


#: Largest block of sensing draws kept for the next batches (elements: 16 MB of float32).
SENSE_CACHE_ELEMENTS = 4 * 1024 * 1024


def _sensing(seeds: np.ndarray, n_agents: int, n_steps: int, dim: int) -> np.ndarray:
    """(S, N, T, D) sensing draws of the distinct ``seeds``.  A sweep resets CP with the same
    30 seeds in every batch (25 times), so small blocks are kept (read-only: pure draws)."""
    if len(seeds) * n_agents * n_steps * dim <= SENSE_CACHE_ELEMENTS:
        return _sensing_kept(tuple(seeds.tolist()), n_agents, n_steps, dim)
    return _sensing_draws(seeds, n_agents, n_steps, dim)


@functools.lru_cache(maxsize=4)
def _sensing_kept(seeds: tuple[int, ...], n_agents: int, n_steps: int, dim: int) -> np.ndarray:
    sense = _sensing_draws(np.array(seeds, dtype=np.int64), n_agents, n_steps, dim)
    sense.flags.writeable = False
    return sense


def _detections(sense: np.ndarray, objects: np.ndarray, view: np.ndarray, p_miss: float,
                p_fa: float) -> np.ndarray:
    """(S, N, T, D) float32 detections of a static scene from its sensing draws and the
    objects (S, n_objects) of each distinct seed."""
    occ = np.zeros((sense.shape[0], sense.shape[-1]), dtype=bool)
    np.put_along_axis(occ, objects, True, axis=-1)
    det = np.where(occ[:, None, None, :], sense >= p_miss, sense < p_fa)
    return (det & view[None, :, None, :]).astype(np.float32)


def _objects(seeds: np.ndarray, dim: int, n_objects: int) -> np.ndarray:
    """(S, n_objects) cells of the objects of each seed: the first cells of a seeded
    permutation.  The one place the scene is drawn: :meth:`Perception.reset` and the kept
    detections must agree on it."""
    return permutation(dim, seeds.astype(np.uint64), P_OBJECTS)[:, :n_objects]


def quadrant_views(n_agents: int, g: int) -> np.ndarray:
    """(N, g*g) bool field of view: agent k sees quadrant k mod 4 (row-major quadrants)."""
    h = g // 2
    rows, cols = np.divmod(np.arange(g * g), g)
    quadrant = (rows >= h) * 2 + (cols >= h)
    return quadrant[None, :] == (np.arange(n_agents) % 4)[:, None]


@functools.lru_cache(maxsize=4)
def _detections_kept(seeds: tuple[int, ...], n_agents: int, n_steps: int, g: int,
                     n_objects: int, p_miss: float, p_fa: float) -> np.ndarray:
    """:func:`_detections` of these distinct seeds under these settings, read-only: a sweep
    builds the same static scenes in every CP batch."""
    u = np.array(seeds, dtype=np.int64)
    sense = _sensing(u, n_agents, n_steps, g * g)
    det = _detections(sense, _objects(u, g * g, n_objects), quadrant_views(n_agents, g),
                      p_miss, p_fa)
    det.flags.writeable = False
    return det


def _sensing_draws(seeds: np.ndarray, n_agents: int, n_steps: int, dim: int) -> np.ndarray:
    return uniform(seeds.astype(np.uint64)[:, None, None, None], P_SENSE,
                   np.arange(n_agents, dtype=np.uint64)[None, :, None, None],
                   np.arange(n_steps, dtype=np.uint64)[None, None, :, None],
                   np.arange(dim, dtype=np.uint64)[None, None, None, :]).astype(np.float32)


class Perception(Task):
    name = "cp"

    def __init__(self, n_agents: int = 4, n_steps: int = 20, grid_size: int = 20,
                 n_objects: int = 30, p_miss: float = 0.05, p_fa: float = 0.0027,
                 object_speed: float = 0.0) -> None:
        if not 1 <= n_agents <= 250:
            raise ValueError(f"n_agents {n_agents} is out of range: valid range is 1 to 250")
        if n_steps < 1:
            raise ValueError(f"n_steps {n_steps} must be at least 1")
        if grid_size < 2 or grid_size % 2:
            raise ValueError(f"grid_size {grid_size} must be an even number >= 2 (quadrants)")
        if not 1 <= n_objects <= grid_size * grid_size:
            raise ValueError(f"n_objects {n_objects} is out of range 1..{grid_size ** 2}")
        for name, v in (("p_miss", p_miss), ("p_fa", p_fa), ("object_speed", object_speed)):
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"{name} {v} is out of range: valid range is 0 to 1")
        self.n_agents, self.n_steps, self.g = n_agents, n_steps, grid_size
        self.dim = grid_size * grid_size
        self.n_objects, self.p_miss, self.p_fa = n_objects, p_miss, p_fa
        self.object_speed = object_speed
        self.topology = Topology.all_to_all(n_agents)
        self.view = self._views()

    def _views(self) -> np.ndarray:
        """(N, D) bool field of view (:func:`quadrant_views`; a subclass may see otherwise,
        and then its detections are not taken from the kept ones)."""
        return quadrant_views(self.n_agents, self.g)

    def reset(self, seeds: np.ndarray) -> World:
        seeds = np.asarray(seeds, dtype=np.int64)
        objects = per_seed(lambda u: _objects(u, self.dim, self.n_objects), seeds)
        e = len(seeds)
        # Sensing draws depend only on (seed, agent, step, cell): draw them once per distinct
        # seed (a sweep repeats the same 30 seeds at every severity) and index.
        uniq, inv = np.unique(seeds, return_inverse=True)
        sense = _sensing(uniq, self.n_agents, self.n_steps, self.dim)
        arrays = {"objects": objects, "sense": sense, "sense_index": inv.reshape(-1)}
        if self.object_speed == 0:
            # Static scene: every observation of the episode is known now; keep them per seed.
            first = np.unique(inv.reshape(-1), return_index=True)[1]
            # Kept with the draws they are made of (unless a subclass sees differently).
            if sense.size <= SENSE_CACHE_ELEMENTS and type(self)._views is Perception._views:
                arrays["detections"] = _detections_kept(
                    tuple(uniq.tolist()), self.n_agents, self.n_steps, self.g, self.n_objects,
                    self.p_miss, self.p_fa)
            else:
                arrays["detections"] = _detections(sense, objects[first], self.view,
                                                   self.p_miss, self.p_fa)
            arrays["occupied"] = np.zeros((e, self.dim), dtype=bool)
            np.put_along_axis(arrays["occupied"], objects, True, axis=-1)
        return World(seeds, {
            **arrays,
            "tp": np.zeros(e), "fp": np.zeros(e), "fn": np.zeros(e),
            "f1": np.zeros(e), "precision": np.zeros(e), "recall": np.zeros(e),
            "steps": np.zeros(e, np.int64),
        })

    def object_map(self, world: World) -> np.ndarray:
        occ = np.zeros((len(world.seeds), self.dim), dtype=bool)
        np.put_along_axis(occ, world["objects"], True, axis=-1)
        return occ

    def observe(self, world: World, step: int) -> np.ndarray:
        if "detections" in world.arrays:
            return world["detections"][world["sense_index"], :, step]
        u = world["sense"][world["sense_index"], :, step]           # (E, N, D)
        occ = self.object_map(world)[:, None, :]
        det = np.where(occ, u >= self.p_miss, u < self.p_fa) & self.view[None]
        return det.astype(np.float32)

    def sources(self, world: World, obs: np.ndarray, step: int) -> np.ndarray:
        return obs  # message m is agent m's detection grid

    def compose(self, sources: np.ndarray) -> np.ndarray:
        return sources.astype(np.float32, copy=False)

    def act(self, obs, received, seeds, agents, step):
        """An agent's fused map: its own detections, or what its method yields, element-wise."""
        return np.maximum(obs, received)

    def advance(self, world: World, actions: np.ndarray, step: int) -> None:
        team = actions.max(axis=1) >= 0.5
        occ = world.arrays.get("occupied")
        if occ is None:  # moving objects: recompute every step
            occ = self.object_map(world)
        tp = count_true(team & occ)
        fp = count_true(team) - tp
        fn = count_true(occ) - tp
        world["tp"] += tp
        world["fp"] += fp
        world["fn"] += fn
        world["f1"] += 2 * tp / np.maximum(2 * tp + fp + fn, 1)
        # Precision of an empty output is taken as 0 (nothing useful was said).
        world["precision"] += np.where(tp + fp > 0, tp / np.maximum(tp + fp, 1), 0.0)
        world["recall"] += tp / np.maximum(tp + fn, 1)
        world["steps"] += 1
        if self.object_speed > 0:
            self._move_objects(world, step)

    def _move_objects(self, world: World, step: int) -> None:
        seeds = world.seeds.astype(np.uint64)[:, None]
        idx = np.arange(self.n_objects, dtype=np.uint64)[None, :]
        go = uniform(seeds, P_OBJ_MOVE, idx, step) < self.object_speed
        d = _NEIGHBOURS[integers(4, seeds, P_OBJ_DIR, idx, step)]
        rc = np.stack(np.divmod(world["objects"], self.g), axis=-1)
        moved = np.clip(rc + d, 0, self.g - 1)
        new = moved[..., 0] * self.g + moved[..., 1]
        # Objects may share a cell after moving; the scene then has fewer occupied cells.
        world["objects"] = np.where(go, new, world["objects"])

    def score(self, world: World) -> dict[str, np.ndarray]:
        steps = np.maximum(world["steps"], 1)
        return {"performance": 100.0 * world["f1"] / steps,
                "precision": 100.0 * world["precision"] / steps,
                "recall": 100.0 * world["recall"] / steps}

    def settings(self):
        return {"n_agents": self.n_agents, "n_steps": self.n_steps, "grid_size": self.g,
                "n_objects": self.n_objects, "p_miss": self.p_miss, "p_fa": self.p_fa,
                "object_speed": self.object_speed}
