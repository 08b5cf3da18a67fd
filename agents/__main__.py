"""`python -m agents`: the agent role process (same options as `agentcomm agent`).

The logic lives in :mod:`agentcomm.roles.node`; this is the process entry point.
"""

from __future__ import annotations

from agentcomm.roles.node import run  # noqa: F401  (async def run(config): the role's loop)


def main() -> None:
    from agentcomm.cli.net import agent, single

    single(agent)(prog_name="python -m agents")


if __name__ == "__main__":
    main()
