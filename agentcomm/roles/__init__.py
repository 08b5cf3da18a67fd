"""The role processes, as asyncio shells over :mod:`agentcomm.protocol` and
:mod:`agentcomm.transport`:

=================  ===========================  ===============================
role               logic                        process entry point
=================  ===========================  ===============================
environment        :mod:`.environment`          ``python -m environment``
coordinator        :mod:`.node`                 ``python -m coordinator``
agent *k*          :mod:`.node`                 ``python -m agents``
channel proxy      :mod:`.proxy`                ``python -m channel_proxy``
supervisor (up)    :mod:`.supervisor`           ``agentcomm up``
=================  ===========================  ===============================

:mod:`.faults` handles a lost proxy; :mod:`.realtime` puts the realtime schedule
(:mod:`agentcomm.protocol.realtime`) on asyncio's timers.  What ``up`` concludes from exits,
lost tokens and the environment's messages is :mod:`agentcomm.protocol.watch`.
"""
