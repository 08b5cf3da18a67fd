"""`python -m environment`: the env role process (same options as `agentcomm env`).

The logic lives in :mod:`agentcomm.roles.environment`; this is the process entry point.
"""

from __future__ import annotations

from agentcomm.roles.environment import run  # noqa: F401  (async def run(config): the role's loop)


def main() -> None:
    from agentcomm.cli.net import env, single

    single(env)(prog_name="python -m environment")


if __name__ == "__main__":
    main()
