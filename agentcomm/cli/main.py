"""The ``agentcomm`` typer app: one command group per module of this package.

Each group module exposes ``register(app)``; they are registered here explicitly, in one
place, so there is no import cycle and no command appears by the side effect of an import.
"""

from __future__ import annotations

import typer

from agentcomm.cli import bench, net, record, report

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="AgentComm-Bench: cooperative agents under communication impairments.")


@app.callback()
def root() -> None:
    """AgentComm-Bench: cooperative agents under communication impairments, in process
    (``bench``) or as Zenoh processes (``up``)."""


for group in (bench, net, record, report):
    group.register(app)


def main() -> None:
    app()
