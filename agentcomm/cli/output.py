"""What every command prints through: the two consoles, the one-line error, the progress bar.

Errors go to stderr as one line and exit with status 2 (a usage problem the user can fix);
the message is escaped, so a bracketed range such as ``[0, 0.99]`` is printed as written
rather than read as rich markup.
"""

from __future__ import annotations

import sys
from typing import NoReturn

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

# soft_wrap: a message is one physical line, so a log file or a pipe holds an error as one line
# that grep finds whole (a terminal still wraps it for the eye).
err = Console(stderr=True, soft_wrap=True, width=None if sys.stderr.isatty() else 120)
# Piped output gets a wide console, so tables are not cut to 80 columns in logs and CI.
out = Console(width=None if sys.stdout.isatty() else 160)


def fail(message: str, code: int = 2) -> NoReturn:
    """Print ``error: MESSAGE`` on stderr and leave with ``code``."""
    err.print(f"[bold red]error:[/] {escape(message)}")
    raise typer.Exit(code)


def progress_bar(total: int, what: str, quiet: bool = False) -> Progress:
    """A transient bar on stderr, shown only on a terminal (logs and pipes stay clean)."""
    return Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TextColumn(what), TimeElapsedColumn(), console=err, transient=True,
                    disable=quiet or not err.is_terminal)
