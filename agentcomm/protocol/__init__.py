"""The networked protocol as pure logic: episode specs, the lockstep state machines
(:mod:`.lockstep`), the realtime schedule (:mod:`.realtime`), plans, framing, codecs, rejection
of hostile input (:mod:`.hostile`), the proxy's observer interface (:mod:`.hooks`), the
supervisor's judgement of a run (:mod:`.watch`) and the clocks they read (:mod:`.clock`).

No asyncio, no Zenoh, no I/O: every class takes decoded messages in and returns wire messages
out, so the whole protocol is tested in one process and in virtual time.
"""
