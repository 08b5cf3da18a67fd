"""Where output can go: checked before any work starts, so a run never dies at its end.

``bench --out``, ``up --record``, ``analyze --out`` and ``recover -o`` call these first; each
problem is an :class:`OutputPathError` whose message names the path and what is wrong with it
(a file where a directory is needed, a parent that is a file, a read-only place).  The check
is real: it creates and removes a probe where the output will go, because permission bits do
not tell (root ignores them; a read-only mount ignores them the other way round).
"""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path


class OutputPathError(OSError):
    """An output path cannot be written; the message names the path and the problem."""


def _existing_ancestor(path: Path) -> tuple[Path, list[Path]]:
    """The nearest existing ancestor of ``path`` (or ``path``) and the parts still missing."""
    missing = []
    p = path
    while not p.exists() and p != p.parent:
        if p.is_symlink():  # a dangling link: mkdir through it fails
            raise OutputPathError(errno.ENOENT, f"{path}: {p} is a broken symbolic link")
        missing.append(p)
        p = p.parent
    return p, missing


def _probe(directory: Path, path: Path, what: str) -> None:
    try:
        fd, name = tempfile.mkstemp(prefix=".agentcomm-probe-", dir=directory)
    except OSError as exc:
        why = ("is read-only" if exc.errno in (errno.EROFS, errno.EACCES, errno.EPERM)
               else f"cannot be written ({exc.strerror})")
        where = "" if directory == path else f" (its existing parent {directory})"
        raise OutputPathError(exc.errno or errno.EACCES,
                              f"{what} {path}{where} {why}; choose another place") from None
    os.close(fd)
    os.unlink(name)


def check_output_dir(path: str | os.PathLike[str], what: str = "output directory") -> Path:
    """Raise :class:`OutputPathError` unless ``path`` is, or can be created as, a writable
    directory.  Creates nothing (the probe is removed)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OutputPathError(errno.ENOTDIR, f"{what} {path} is a file, not a directory; "
                                             "choose another path or remove the file")
    base, _ = _existing_ancestor(path)
    if not base.is_dir():
        raise OutputPathError(errno.ENOTDIR, f"{what} {path}: its parent {base} is a file, "
                                             "not a directory")
    _probe(base, path, what)
    return path


def check_output_file(path: str | os.PathLike[str], what: str = "output file") -> Path:
    """Raise :class:`OutputPathError` unless a file can be written at ``path`` (its directory
    existing or creatable, and writable)."""
    path = Path(path)
    if path.is_dir():
        raise OutputPathError(errno.EISDIR, f"{what} {path} is a directory; give a file name")
    if path.exists() and not os.access(path, os.W_OK) and os.geteuid() != 0:
        raise OutputPathError(errno.EACCES, f"{what} {path} is read-only; choose another path")
    base, _ = _existing_ancestor(path.parent)
    if not base.is_dir():
        raise OutputPathError(errno.ENOTDIR, f"{what} {path}: its parent {base} is a file, "
                                             "not a directory")
    _probe(base, path, what)
    return path
