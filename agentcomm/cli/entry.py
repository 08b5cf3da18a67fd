"""The ``agentcomm`` console script: signals first, then the (heavy) app.

Ctrl-C at any moment, even while the command modules import, is one line and status 130;
SIGTERM is status 143 (128 + signal, as a shell reports it), never a traceback.
"""

from __future__ import annotations

import signal
import sys


class Terminated(BaseException):
    """SIGTERM arrived outside a role's own signal handling (which stops a run cleanly)."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C, raised by our own SIGINT handler instead of Python's.

    Why a subclass: CPython marks a ``KeyboardInterrupt`` that leaves ``exec`` of a string
    (``dataclasses`` builds every ``__init__`` and ``__repr__`` that way while a module
    imports) as unhandled, by exact type, even when a caller catches it; at exit the process
    then kills itself with SIGINT (status -2) after the one-line message and the 130 were
    already chosen.  Seen in about 1 run in 12 of tests/test_cli_up.py under load.  A
    subclass is caught by every ``except KeyboardInterrupt`` and is not that exact type."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated


def _on_sigint(signum: int, frame: object) -> None:
    raise Interrupted


def main() -> None:
    signal.signal(signal.SIGTERM, _on_sigterm)
    signal.signal(signal.SIGINT, _on_sigint)
    try:
        from agentcomm.cli.main import app
        app()
    except KeyboardInterrupt:
        sys.stderr.write("error: interrupted\n")
        sys.exit(130)
    except Terminated:
        sys.stderr.write("error: terminated (SIGTERM)\n")
        sys.exit(128 + signal.SIGTERM)
