"""The coordinator role process (NAV and SEARCH directives), ``python -m coordinator``.

Its logic is :class:`agentcomm.roles.node.Node`, the same node loop the agents run, over the
pure protocol in :mod:`agentcomm.protocol.lockstep`.
"""
