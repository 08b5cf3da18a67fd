"""``python -m agentcomm.cli``: the same as the ``agentcomm`` console script."""

from agentcomm.cli.entry import main

main()
