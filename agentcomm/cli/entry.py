"""The ``agentcomm`` console script: signals first, then the (heavy) app.

Ctrl-C at any moment, even while the command modules import, is one line and status 130;
SIGTERM is status 143 (128 + signal, as a shell reports it), never a traceback.
"""

from __future__ import annotations

import signal
import sys


class Terminated(BaseException):
    """SIGTERM arrived outside a role's own signal handling (which stops a run cleanly)."""


def _on_sigterm(signum: int, frame: object) -> None:
    raise Terminated


def main() -> None:
    signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        from agentcomm.cli.main import app
        app()
    except KeyboardInterrupt:
        sys.stderr.write("error: interrupted\n")
        sys.exit(130)
    except Terminated:
        sys.stderr.write("error: terminated (SIGTERM)\n")
        sys.exit(128 + signal.SIGTERM)
