"""The networked protocol as pure logic: episode specs, the lockstep state machines, plans,
framing, codecs, rejection of hostile input, the proxy's observer interface.

No asyncio, no Zenoh, no I/O: every class takes decoded messages in and returns wire messages
out, so the whole protocol is tested in one process and in virtual time.
"""
