"""``python -m agentcomm.cli``: the same as the ``agentcomm`` console script."""

from agentcomm.cli.main import main

main()
