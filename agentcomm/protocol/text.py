"""Text that came from the network, made safe to print.

Whatever a message carries (an error text, a role name in a claim, a reason built from a
value) is data: before it reaches a log line or the terminal every control and format
character (C0, C1, DEL, bidirectional overrides, ...) is shown as a ``\\xNN``/``\\uNNNN``
escape, so no message can move the cursor, recolour the terminal or hide text, and it is
cut to a bounded length.
"""

from __future__ import annotations

MAX_TEXT = 2000


def _escape(ch: str) -> str:
    code = ord(ch)
    return f"\\x{code:02x}" if code < 0x100 else f"\\u{code:04x}"


def printable(text: object, limit: int = MAX_TEXT) -> str:
    """``text`` (any object, as ``str``) with control and format characters escaped and at
    most ``limit`` characters (then ``...``)."""
    s = str(text)
    if len(s) > limit:
        s = s[:limit] + "..."
    if s.isprintable():
        return s
    # str.isprintable is False exactly for the categories Cc, Cf, Cs, Co, Cn, Zl, Zp and Zs
    # other than the space: controls, bidi overrides, line separators, odd spaces.
    return "".join(ch if ch.isprintable() else _escape(ch) for ch in s)
