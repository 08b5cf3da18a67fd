"""`python -m channel_proxy`: the proxy role process (same options as `agentcomm proxy`).

The logic lives in :mod:`agentcomm.roles.proxy`; this is the process entry point.
"""

from __future__ import annotations

from agentcomm.roles.proxy import run  # noqa: F401  (async def run(config): the role's loop)


def main() -> None:
    from agentcomm.cli.net import proxy, single

    single(proxy)(prog_name="python -m channel_proxy")


if __name__ == "__main__":
    main()
