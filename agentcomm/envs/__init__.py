"""PettingZoo environments of the benchmark's tasks (issue 17): train and evaluate learned
policies behind the same impaired channel as ``bench`` and ``up``.

``parallel_env`` and ``env`` need the ``envs`` extra (``pip install 'agentcomm[envs]'``);
:class:`ObservationPolicy`, the base of a policy trained on these observations, runs in
``bench --policy`` without it.
"""

from __future__ import annotations

from typing import Any

from agentcomm.envs.observation import ObservationPolicy, observations, task_actions

EXTRA_HINT = "the environments need pettingzoo and gymnasium: pip install 'agentcomm[envs]'"


def parallel_env(task: str = "nav", agents: int = 4, **kwargs: Any):
    """A PettingZoo ``ParallelEnv`` of ``task`` (cp, nav, search) with ``agents`` agents.

    Keyword arguments: ``method`` (a registry name or package.module:Class), the channel's
    impairments as in :class:`agentcomm.settings.ChannelSettings` (``latency_ms``, ``loss``,
    ``burst``, ``bandwidth``, ``budget``, ``async_steps``, ``stale_steps``, ``conflict``,
    ``step_ms``), ``age`` (observe message ages), ``comm`` (None, "vector" or "discrete":
    communication as an action), ``comm_cost`` (reward per 12 800 payload bits sent),
    ``task_params`` and ``method_params``.
    """
    try:
        from agentcomm.envs.parallel import AgentCommParallelEnv
    except ImportError as exc:
        raise ImportError(f"{EXTRA_HINT} ({exc})") from exc
    return AgentCommParallelEnv(task, agents, **kwargs)


def env(task: str = "nav", agents: int = 4, **kwargs: Any):
    """The same environment as an AEC env (PettingZoo's ``parallel_to_aec``)."""
    par = parallel_env(task, agents, **kwargs)  # names the extra when pettingzoo is missing
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(par)


__all__ = ["EXTRA_HINT", "ObservationPolicy", "env", "observations", "parallel_env",
           "task_actions"]
