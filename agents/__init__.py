"""The agent role process: one per agent, ``python -m agents --id K``.

Its logic is :class:`agentcomm.roles.node.Node` (encode, decode and act for one agent, many
episodes at once), over the pure protocol in :mod:`agentcomm.protocol.lockstep`.
"""
