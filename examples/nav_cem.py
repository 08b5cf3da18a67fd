"""Train a linear NAV policy under 40 % loss in the PettingZoo environment (docs/learning.md).

The learner is the cross-entropy method (CEM) over the weights of a linear policy: numpy
only, a few minutes on one CPU core.  Every agent shares the policy (parameter sharing); a
candidate's fitness is the team's mean return over a few training episodes played through
``agentcomm.envs.parallel_env``.  Training seeds (10 000 and up) are disjoint from bench's
evaluation seeds (42 + e).

    python examples/nav_cem.py --iterations 12 --population 24 --episodes 4
    PYTHONPATH=examples agentcomm bench --task nav --method full --sweep loss \\
        --policy nav_cem:Trained --out runs/nav-trained

``Trained`` loads the weights this script wrote next to it (nav_cem_weights.json).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import numpy as np

from agentcomm.envs.observation import ObservationPolicy

WEIGHTS = Path(__file__).with_name("nav_cem_weights.json")
N_WEIGHTS = 6
TRAIN_SEED = 10_000
log = logging.getLogger("nav_cem")


def action_features(obs: dict[str, np.ndarray]) -> np.ndarray:
    """(B, 5 moves, 6) features of each move in each observation (a linear policy with action
    features: the same weights score every move, so 6 numbers are the whole policy).

    For the four directions: how far the move goes toward the directive's cell (the received
    view's peak, when it reaches 0.5), and toward the grid's centre when there is none
    (waypoints are uniform, so the centre is the best guess), each as a fraction of the grid;
    for "stay": a constant with and one without a directive; for every move, whether it would
    run into the border.
    """
    own, rec = obs["own"].astype(np.float64), obs["received"]
    g = int(round(np.sqrt(rec.shape[-1])))
    has = (rec.max(axis=-1) >= 0.5)[:, None].astype(np.float64)
    target = np.stack(np.divmod(rec.argmax(axis=-1), g), axis=-1).astype(np.float64)
    centre = (g - 1) / 2.0
    dr_t, dc_t = (target - own).T / g
    dr_c, dc_c = (centre - own).T / g
    toward = np.stack([-dr_t, dr_t, -dc_t, dc_t], axis=-1)   # up, down, left, right
    home = np.stack([-dr_c, dr_c, -dc_c, dc_c], axis=-1)
    wall = np.stack([own[:, 0] == 0, own[:, 0] == g - 1, own[:, 1] == 0,
                     own[:, 1] == g - 1], axis=-1).astype(np.float64)
    b = len(own)
    f = np.zeros((b, 5, N_WEIGHTS))
    f[:, :4, 0] = has * toward
    f[:, :4, 1] = (1 - has) * home
    f[:, :4, 2] = wall
    f[:, 4, 3] = has[:, 0]
    f[:, 4, 4] = 1 - has[:, 0]
    f[:, 4, 5] = has[:, 0] * (np.abs(dr_t) + np.abs(dc_t) <= 1.0 / g)  # already there
    return f


class Linear(ObservationPolicy):
    """Greedy linear policy: move = argmax over moves of weights . features(move)."""

    name = "nav-linear"

    def __init__(self, weights: np.ndarray) -> None:
        self.w = np.asarray(weights, dtype=np.float64).reshape(N_WEIGHTS)

    def predict(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return (action_features(obs) @ self.w).argmax(axis=-1)

    def params(self):
        return {"weights": self.w.round(6).tolist()}


class Trained(Linear):
    """The policy trained by this script (for ``--policy nav_cem:Trained``)."""

    name = "nav-cem"

    def __init__(self) -> None:
        if not WEIGHTS.exists():
            raise ValueError(f"no trained weights at {WEIGHTS}: run python {__file__} first")
        super().__init__(json.loads(WEIGHTS.read_text())["weights"])


def episode_return(env, policy: Linear, seed: int) -> float:
    obs, _ = env.reset(seed=seed)
    total = 0.0
    while env.agents:
        names = env.agents
        batch = {k: np.stack([obs[a][k] for a in names]) for k in obs[names[0]]}
        moves = policy.predict(batch)
        obs, rewards, _, _, _ = env.step({a: int(m) for a, m in zip(names, moves, strict=True)})
        total += rewards[names[0]]
    return total


def train(iterations: int = 12, population: int = 24, episodes: int = 4, elite: float = 0.25,
          loss: float = 0.4, seed: int = 0) -> tuple[np.ndarray, list[float]]:
    """CEM: sample weights from N(mu, sigma), keep the best quarter, refit; returns the final
    mean weights and the best fitness of each iteration."""
    from agentcomm.envs import parallel_env

    env = parallel_env("nav", agents=4, method="full", loss=loss)
    rng = np.random.default_rng(seed)
    mu = np.zeros(N_WEIGHTS)
    sigma = np.ones_like(mu)
    n_elite = max(1, int(round(population * elite)))
    history = []
    for it in range(iterations):
        pop = mu + sigma * rng.standard_normal((population, mu.size))
        seeds = TRAIN_SEED + it * episodes + np.arange(episodes)  # fresh episodes each round
        fit = np.array([np.mean([episode_return(env, Linear(w), int(s)) for s in seeds])
                        for w in pop])
        best = pop[np.argsort(fit)[::-1][:n_elite]]
        mu, sigma = best.mean(axis=0), best.std(axis=0) + 0.05
        history.append(float(fit.max()))
        log.info("iteration %d: best %.1f, mean %.1f", it, fit.max(), fit.mean())
    return mu, history


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--population", type=int, default=24)
    ap.add_argument("--episodes", type=int, default=4, help="training episodes per candidate")
    ap.add_argument("--loss", type=float, default=0.4)
    ap.add_argument("--out", type=Path, default=WEIGHTS, help="where the weights go")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    w, history = train(a.iterations, a.population, a.episodes, loss=a.loss)
    a.out.write_text(json.dumps({"weights": w.round(6).tolist(), "best_fitness": history,
                                 "iterations": a.iterations, "population": a.population,
                                 "episodes": a.episodes, "loss": a.loss}, indent=1) + "\n")
    log.info("wrote %s", a.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
