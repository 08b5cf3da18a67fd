"""The command line: a thin typer layer over the library (nothing below imports it).

* :mod:`~agentcomm.cli.main` assembles the app; :mod:`~agentcomm.cli.output` holds the
  consoles and the one-line error; :mod:`~agentcomm.cli.options` declares the shared options
  and turns them into validated settings.
* One module per command group: ``bench``, ``net`` (``up`` and the roles), ``record``
  (``info``, ``inspect``, ``replay``, ``analyze``, ``recover``) and ``report``.

``app`` is imported lazily: the console script (:mod:`~agentcomm.cli.entry`) must be able to
catch Ctrl-C while the (heavy) command modules are still importing.
"""

from __future__ import annotations

from typing import Any

__all__ = ["app"]


def __getattr__(name: str) -> Any:
    if name == "app":
        import importlib
        return importlib.import_module("agentcomm.cli.main").app
    raise AttributeError(f"module 'agentcomm.cli' has no attribute {name!r}")
