"""The environment role process (world, step clock, scoring), ``python -m environment``.

Its logic is :class:`agentcomm.roles.environment.Environment`, over the pure protocol in
:mod:`agentcomm.protocol.lockstep` and the episode plan in :mod:`agentcomm.protocol.plan`.
"""
