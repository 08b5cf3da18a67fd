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


def control_file(run: str) -> Path:
    """Where ``up`` leaves the control file of run ``run`` for ``agentcomm ctl`` (issue 13):
    the user's runtime directory (``$XDG_RUNTIME_DIR/agentcomm``, else
    ``TMPDIR/agentcomm-UID``), private to the user, so ``ctl --run RUN`` finds a run from any
    directory and nothing is written beside the user's files."""
    base = os.environ.get("XDG_RUNTIME_DIR")
    d = Path(base) / "agentcomm" if base else Path(tempfile.gettempdir()) / (
        f"agentcomm-{os.getuid()}")
    return d / f"{run}.ctl.json"


def private_dir(directory: Path) -> Path:
    """``directory``, created mode 0700 if missing; an existing one must be the user's own and
    closed to others (a shared temporary directory could be someone else's).  Raises
    OutputPathError naming the problem."""
    try:
        directory.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = directory.lstat()
    except OSError as exc:
        raise OutputPathError(exc.errno or errno.EIO,
                              f"{directory}: {exc.strerror or exc}") from None
    if not directory.is_dir() or directory.is_symlink() or st.st_uid != os.getuid() \
            or st.st_mode & 0o077:
        raise OutputPathError(errno.EPERM, f"{directory} is not a private directory of this "
                                           f"user (chmod 700 {directory}, or remove it)")
    return directory
