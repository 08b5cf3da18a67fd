"""Run keys on the command line: ``--run-key FILE`` / ``--insecure`` of every role and of
``up``, and the ``agentcomm security init`` command (docs/security.md).

A role needs its run key (the file ``security init`` writes for it, or the master key file
of the run, from which it derives its own keys) or an explicit ``--insecure``; ``up`` makes a
fresh key for each run unless given one.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path
from typing import Annotated

import typer

from agentcomm.cli.output import err, fail

RunKey = Annotated[str | None, typer.Option(
    "--run-key", envvar="AGENTCOMM_RUN_KEY",
    help="run key file (agentcomm security init writes one per role; up makes a fresh one): "
         "every message is authenticated with it")]
Insecure = Annotated[bool, typer.Option(
    "--insecure", envvar="AGENTCOMM_INSECURE",
    help="no authentication: anyone who reaches the Zenoh network can change the results")]


def read_key_file(path: str) -> str:
    """The text of a run key file, refused (exit 2) when others can read it."""
    p = Path(path)
    try:
        st = p.stat()
        if stat.S_ISREG(st.st_mode) and st.st_mode & 0o077:
            fail(f"--run-key {path} can be read by other users: chmod 600 {path}")
        return p.read_text()
    except OSError as exc:
        fail(f"--run-key {path}: {exc.strerror or exc} (agentcomm security init DIR writes "
             "the run key files)")


def role_keys(run_key: str | None, insecure: bool, role: str, ident: str):
    """The pair keys of role ``role``/``ident`` from ``--run-key``, or None with
    ``--insecure``; neither is an error naming both (exit 2)."""
    from agentcomm.protocol.auth import RoleKeys, role_label
    if run_key and insecure:
        fail("--run-key and --insecure exclude each other: choose one")
    if insecure:
        return None
    if not run_key:  # a security init directory: the role's key file beside its config
        run_key = beside_config(f"{role_label(role, ident)}.run.key")
    if not run_key:
        fail("no run key: give --run-key FILE (agentcomm security init DIR writes one per "
             "role) or --insecure to run unauthenticated")
    try:
        return RoleKeys.from_json(read_key_file(run_key), want=role_label(role, ident))
    except ValueError as exc:
        fail(f"--run-key {run_key}: {exc}")


def beside_config(name: str) -> str | None:
    """``name`` in the directory of the --zenoh-config file in force, if it exists there
    (``agentcomm security init`` puts each role's files side by side)."""
    from agentcomm.transport.security import config_path
    p = config_path()
    if p is None or not (p.parent / name).is_file():
        return None
    return str(p.parent / name)


def master_key(run_key: str | None) -> tuple[bytes, int] | None:
    """(master, agents) of a master key file given to ``up`` (None: none given); beside an
    ``up.json5`` of ``security init``, its ``run.key``."""
    import json

    from agentcomm.transport.security import config_path
    if not run_key and (config_path() or Path()).name == "up.json5":
        run_key = beside_config("run.key")
    if not run_key:
        return None
    try:
        doc = json.loads(read_key_file(run_key))
        return bytes.fromhex(doc["master"]), int(doc["agents"])
    except (ValueError, KeyError, TypeError):
        fail(f"--run-key {run_key}: up needs the run's master key file (run.key from "
             "agentcomm security init), not one role's key file")


def warn_insecure(what: str) -> None:
    err.print(f"[bold yellow]warning:[/] {what} is unauthenticated (--insecure): anyone who "
              "reaches its Zenoh network can change its results")


def register(app: typer.Typer) -> None:
    group = typer.Typer(no_args_is_help=True, help="Run keys, certificates and access "
                                                   "control for secured runs.")

    @group.command("init")
    def init(
        directory: Annotated[Path, typer.Argument(help="directory to create")],
        agents: Annotated[int, typer.Option("--agents", help="number of agents")] = 4,
        hosts: Annotated[list[str] | None, typer.Option(
            "--host", help="host name or IP the router is reached at (repeatable; "
                           "localhost and 127.0.0.1 are always included)")] = None,
        force: Annotated[bool, typer.Option(
            "--force", help="write into an existing non-empty directory")] = False,
    ) -> None:
        """CA, per-role certificates (mutual TLS), users, ACL, Zenoh configs and run keys."""
        from agentcomm.transport.pki import PkiError, init_directory
        if not 1 <= agents <= 250:
            fail(f"--agents {agents} is out of range: valid range is 1 to 250")
        if directory.exists() and any(directory.iterdir()) and not force:
            fail(f"{directory} exists and is not empty: choose a new directory (or --force)")
        try:
            written = init_directory(directory, agents, tuple(hosts or ()))
        except PkiError as exc:
            fail(str(exc))
        err.print(f"wrote {len(written)} files to {directory} (keys and passwords mode 0600; "
                  "give each host only its own role's files, docs/security.md)")
        os.sync()

    app.add_typer(group, name="security")
