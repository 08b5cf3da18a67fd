"""The impaired channel of SPEC.md §3: pure rules (:mod:`.rules`) and the per-step state
machine (:class:`Channel`) that both the in-process benchmark and the networked proxy run."""

from agentcomm.channel.core import Channel, ChannelParams, Delivery, Handed, Load, Transmission
from agentcomm.channel.rules import REASONS

__all__ = ["Channel", "ChannelParams", "Delivery", "Handed", "Load", "Transmission", "REASONS"]
