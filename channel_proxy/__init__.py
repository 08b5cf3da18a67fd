"""The channel proxy role process, ``python -m channel_proxy``: it impairs every copy on
the wire with the channel rules and hands each decision to the recorder.

Its logic is :class:`agentcomm.roles.proxy.Proxy`, over :class:`agentcomm.channel.Channel`
and the pure protocol in :mod:`agentcomm.protocol.lockstep`.
"""
