"""The command line: a thin typer layer over the library (nothing below imports it).

* :mod:`~agentcomm.cli.main` assembles the app; :mod:`~agentcomm.cli.output` holds the
  consoles and the one-line error; :mod:`~agentcomm.cli.options` declares the shared options
  and turns them into validated settings.
* One module per command group: ``bench``, ``net`` (``up`` and the roles), ``record``
  (``info``, ``inspect``, ``replay``, ``analyze``, ``recover``) and ``report``.
"""

from __future__ import annotations

from agentcomm.cli.main import app, main

__all__ = ["app", "main"]
