"""The ``agentcomm`` typer app: one command group per module of this package.

Each group module exposes ``register(app)``; they are registered here explicitly, in one
place, so there is no import cycle and no command appears by the side effect of an import.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Annotated, Any

import typer

from agentcomm import __version__
from agentcomm.cli import bench, bridge, ctl, net, record, report, security
from agentcomm.cli.output import fail

app = typer.Typer(
    add_completion=True, no_args_is_help=True, pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
    help="AgentComm-Bench: cooperative agents under communication impairments.")


def _version(value: bool) -> None:
    if value:
        typer.echo(f"agentcomm {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    version: Annotated[bool, typer.Option(
        "--version", "-V", callback=_version, is_eager=True,
        help="print the version and exit")] = False,
) -> None:
    """AgentComm-Bench: cooperative agents under communication impairments, in process
    (``bench``) or as Zenoh processes (``up``).  Start with
    ``agentcomm up --task search --loss 0.8``; docs/ has the rest."""


def _interruptible(command: Callable[..., Any]) -> Callable[..., Any]:
    """Ctrl-C anywhere in a command is one line and status 130 (typer would exit silently)."""

    @functools.wraps(command)
    def run(*args: Any, **kwargs: Any) -> Any:
        try:
            return command(*args, **kwargs)
        except KeyboardInterrupt:
            fail("interrupted", 130)

    return run


for group in (bench, net, record, report, bridge, security, ctl):
    group.register(app)
for _command in app.registered_commands:
    _command.callback = _interruptible(_command.callback)


def main() -> None:
    from agentcomm.cli.entry import main as entry
    entry()
