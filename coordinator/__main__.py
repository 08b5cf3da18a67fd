"""`python -m coordinator`: the coordinator role process (same options as `agentcomm coordinator`).

The logic lives in :mod:`agentcomm.roles.node`; this is the process entry point.
"""

from __future__ import annotations

from agentcomm.roles.node import run  # noqa: F401  (async def run(config): the role's loop)


def main() -> None:
    from agentcomm.cli.net import coordinator, single

    single(coordinator)(prog_name="python -m coordinator")


if __name__ == "__main__":
    main()
