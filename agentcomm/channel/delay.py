"""netem-style delay models in step units: jitter (normal, Pareto, Pareto-normal, uniform) with
correlation, reordering and duplication, as pure, vectorised, seeded rules.

netem's ``delay TIME JITTER CORR distribution D`` delays each packet by TIME plus JITTER times a
draw from D.  The benchmark is discrete, so a copy's delay in steps is
``max(0, ceil((latency_ms + jitter_ms * X) / step_ms))`` with X standardised (mean 0, standard
deviation 1) for every distribution, so ``--jitter-ms`` is the standard deviation of the delay
whatever its shape:

* normal: X ~ N(0, 1);
* pareto: Pareto with shape 3 (netem's table uses shape 3 too), ``(x - 1.5) / sqrt(3/4)``;
* paretonormal: ``(P + 3 N) / sqrt(10)``, netem's 25 % Pareto / 75 % normal mix, standardised;
* uniform: ``sqrt(3) (2U - 1)``.

Correlation ``rho`` is that of a Gaussian AR(1) along the steps of each (link, copy), mapped to
the distribution through its quantile function (a Gaussian copula): every distribution keeps
its exact marginal.  netem instead blends each uniform with the previous one, which is known
to narrow the distribution; we keep the marginal the user asked for (docs/channel-models.md).

Reordering (netem ``reorder P``): with probability P a copy skips the latency and jitter (it is
sent at once), overtaking earlier copies.  Duplication (``duplicate P``): with probability P the
network delivers a second instance of the copy, with its own loss draw and its own delay.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from agentcomm.draws import integers, purpose, uniform
from agentcomm.settings import ChannelSettings

P_JITTER = purpose("jitter")
P_JITTER_MIX = purpose("jitter-mix")
P_REORDER = purpose("reorder")
P_DUPLICATE = purpose("duplicate")
P_DUPLICATE_LOSS = purpose("duplicate-loss")
P_DUPLICATE_JITTER = purpose("duplicate-jitter")
P_DUPLICATE_ASYNC = purpose("duplicate-async")

_erfc = np.frompyfunc(math.erfc, 1, 1)


def normal_cdf(z: np.ndarray) -> np.ndarray:
    """Phi(z) with libm's erfc (numpy has none); exact to double precision in both tails."""
    return np.asarray(_erfc(-np.asarray(z, dtype=np.float64) / math.sqrt(2.0)),
                      dtype=np.float64) / 2.0


def standard_normals(seed, purpose_id: int, link, step, copy) -> np.ndarray:
    """N(0, 1) per key from two uniforms (Box-Muller); arguments broadcast."""
    u1 = uniform(seed, purpose_id, link, step, copy, 0)
    u2 = uniform(seed, purpose_id, link, step, copy, 1)
    return np.sqrt(-2.0 * np.log1p(-u1)) * np.cos(2.0 * math.pi * u2)


def ar1(eps: np.ndarray, rho) -> np.ndarray:
    """Gaussian AR(1) along axis -2 (steps): ``z_t = rho z_{t-1} + sqrt(1 - rho^2) eps_t``,
    ``z_0 = eps_0``, so every z_t is N(0, 1) and corr(z_t, z_{t+1}) = rho."""
    rho = np.asarray(rho, dtype=np.float64)
    if not rho.any():
        return eps
    z = np.empty_like(eps)
    z[..., 0, :] = eps[..., 0, :]
    scale = np.sqrt(1.0 - rho * rho)
    for t in range(1, eps.shape[-2]):
        z[..., t, :] = rho * z[..., t - 1, :] + scale * eps[..., t, :]
    return z


def standardised(dist: str, z: np.ndarray, z_mix: np.ndarray | None = None) -> np.ndarray:
    """Map N(0, 1) variates to the named distribution, standardised to mean 0 and sd 1."""
    if dist == "normal":
        return z
    if dist == "uniform":
        return math.sqrt(3.0) * (2.0 * normal_cdf(z) - 1.0)
    pareto = (np.power(1.0 - normal_cdf(z), -1.0 / 3.0) - 1.5) / math.sqrt(0.75)
    if dist == "pareto":
        return pareto
    if dist == "paretonormal":
        return (pareto + 3.0 * z_mix) / math.sqrt(10.0)
    raise ValueError(f"unknown jitter distribution {dist!r}")


def jitter_steps(s: ChannelSettings, seed: int, links: np.ndarray, n_steps: int, copies: int,
                 purpose_id: int = P_JITTER) -> np.ndarray:
    """Latency plus jitter of every copy slot of one episode, in steps: (L, T, C), int64."""
    link = links[:, None, None]
    step = np.arange(n_steps, dtype=np.uint64)[None, :, None]
    copy = np.arange(copies, dtype=np.uint64)[None, None, :]
    sd = np.uint64(seed)
    if s.jitter_ms > 0:
        z = ar1(standard_normals(sd, purpose_id, link, step, copy), s.jitter_corr)
        mix = None
        if s.jitter_dist == "paretonormal":
            mix = ar1(standard_normals(sd, purpose_id ^ P_JITTER_MIX, link, step, copy),
                      s.jitter_corr)
        ms = s.latency_ms + s.jitter_ms * standardised(s.jitter_dist, z, mix)
    else:
        ms = np.full((len(links), n_steps, copies), s.latency_ms)
    # The same ceil as D1 (1e-9 keeps 120 ms / 40 ms at 3); past the episode means never.
    steps = np.ceil(np.minimum(ms / s.step_ms, n_steps + 1.0) - 1e-9)
    steps = np.maximum(steps, 0.0).astype(np.int64)
    if s.reorder > 0:
        sent_at_once = uniform(sd, P_REORDER, link, step, copy) < s.reorder
        steps = np.where(sent_at_once, 0, steps)
    return steps


def uses_delay_model(s: ChannelSettings) -> bool:
    return s.jitter_ms > 0 or s.reorder > 0


def copy_delays(settings: Sequence[ChannelSettings], seeds: np.ndarray, links: np.ndarray,
                n_steps: int, copies: int, delay: np.ndarray) -> np.ndarray:
    """``delay`` (E, L, T, C: latency + async) with the latency replaced by latency + jitter
    (and reordering) in the episodes that ask for them; other episodes are left as they are."""
    out = np.array(np.broadcast_to(delay, (len(seeds), len(links), n_steps, copies)),
                   dtype=np.int64, copy=True)
    for e, s in enumerate(settings):
        if uses_delay_model(s):
            out[e] += jitter_steps(s, int(seeds[e]), links, n_steps, copies) - s.latency_steps
    return out


def duplicates(settings: Sequence[ChannelSettings], seeds: np.ndarray, links: np.ndarray,
               n_steps: int, copies: int, p_loss: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(made, delay), each (E, L, T, C): whether the network delivers a second instance of a
    copy slot (duplicated and that instance not lost), and that instance's delay in steps."""
    e, n_links = len(seeds), len(links)
    shape = (e, n_links, n_steps, copies)
    seed = np.asarray(seeds).astype(np.uint64)[:, None, None, None]
    link = links[None, :, None, None]
    step = np.arange(n_steps, dtype=np.uint64)[None, None, :, None]
    copy = np.arange(copies, dtype=np.uint64)[None, None, None, :]
    prob = np.array([s.duplicate for s in settings], np.float64)[:, None, None, None]
    made = uniform(seed, P_DUPLICATE, link, step, copy) < prob
    made &= ~(uniform(seed, P_DUPLICATE_LOSS, link, step, copy) < p_loss)
    delay = np.zeros(shape, dtype=np.int64)
    for i, s in enumerate(settings):
        if s.duplicate <= 0:
            continue
        base = jitter_steps(s, int(seeds[i]), links, n_steps, copies, P_DUPLICATE_JITTER)
        if s.async_steps:
            base = base + integers(s.async_steps + 1, seed[i], P_DUPLICATE_ASYNC, link[0],
                                   step[0], copy[0])
        delay[i] = base
    return np.broadcast_to(made, shape), delay

