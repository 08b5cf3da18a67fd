"""``--zenoh-config FILE``: a user's Zenoh configuration (JSON5) under agentcomm's settings.

Every role (``env``, ``coordinator``, ``agent``, ``proxy``, ``router`` and ``up``, which hands
it to the roles it starts) takes ``--zenoh-config FILE`` or the environment variable
``AGENTCOMM_ZENOH_CONFIG``.  The file is the base of the role's Zenoh config; agentcomm's own
settings go on top:

* agentcomm owns ``mode``, ``listen/endpoints``, ``connect/endpoints``,
  ``scouting/multicast/enabled``, ``transport/link/tx/lease`` and ``keep_alive`` and the connect
  retry settings; they come from the command line (``--listen``, ``--connect``,
  ``--multicast``).  A file that sets one of them to something else than Zenoh's default is
  refused with a message naming the key, so that nothing is silently ignored;
* everything else comes from the file: TLS (``transport/link/tls``), user/password
  authentication (``transport/auth/usrpwd``), access control (``access_control``), buffer
  sizes, ...;
* relative file names of certificates, keys and the password dictionary are taken relative to
  the directory of the config file (not to the working directory), so a directory with the
  config and its certificates can be mounted anywhere (docs/security.md).

A session that cannot be opened gets a message that says whether the endpoint was unreachable
or reachable but refused the Zenoh session (wrong password, TLS mismatch), see
:func:`explain_open_failure`.
"""

from __future__ import annotations

import json
import os
import socket
from pathlib import Path
from typing import Any

import zenoh

ENV_VAR = "AGENTCOMM_ZENOH_CONFIG"

#: Keys agentcomm sets itself (from the command line); a file may not change them.
OWNED = ("mode", "listen/endpoints", "connect/endpoints", "scouting/multicast/enabled",
         "transport/link/tx/lease", "transport/link/tx/keep_alive", "connect/timeout_ms",
         "connect/exit_on_failure")

#: Keys holding file names, resolved relative to the config file's directory.
PATH_KEYS = ("transport/link/tls/root_ca_certificate", "transport/link/tls/listen_certificate",
             "transport/link/tls/listen_private_key", "transport/link/tls/connect_certificate",
             "transport/link/tls/connect_private_key", "transport/auth/usrpwd/dictionary_file",
             "transport/auth/pubkey/public_key_file", "transport/auth/pubkey/private_key_file",
             "transport/auth/pubkey/known_keys_file")


class ZenohConfigError(ValueError):
    """The --zenoh-config file cannot be used; the message says why and what to do."""


def config_path(path: str | os.PathLike | None = None) -> Path | None:
    """The config file in force: ``path``, else ``$AGENTCOMM_ZENOH_CONFIG``, else None."""
    chosen = path if path not in (None, "") else os.environ.get(ENV_VAR) or None
    return Path(chosen).expanduser().resolve() if chosen else None


def use(path: str | os.PathLike | None) -> Path | None:
    """Check ``path`` (the ``--zenoh-config`` option) and make it the config of this process
    and of every process it starts (through ``$AGENTCOMM_ZENOH_CONFIG``)."""
    p = config_path(path)
    if p is None:
        return None
    load(p)  # fail now, with the file's problem, rather than at the first session
    os.environ[ENV_VAR] = str(p)
    return p


def _get(config: zenoh.Config, key: str) -> Any:
    return json.loads(config.get_json(key))


def load(path: str | os.PathLike) -> zenoh.Config:
    """The Zenoh config of ``path`` (JSON5), with relative file names resolved and the keys
    agentcomm owns checked."""
    p = Path(path)
    if not p.is_file():
        raise ZenohConfigError(f"--zenoh-config {p}: no such file (give a JSON5 Zenoh config; "
                               "docs/security.md has examples)")
    try:
        config = zenoh.Config.from_file(str(p))
    except zenoh.ZError as exc:
        text = str(exc).split(" at /", 1)[0]
        raise ZenohConfigError(f"--zenoh-config {p} is not a valid Zenoh config: {text}") \
            from None
    default = zenoh.Config()
    for key in OWNED:
        if _get(config, key) != _get(default, key):
            raise ZenohConfigError(
                f"--zenoh-config {p} sets {key!r}, which agentcomm sets from the command line "
                "(--listen, --connect, --multicast; lease 2 s): remove it from the file")
    for key in PATH_KEYS:
        value = _get(config, key)
        if isinstance(value, str) and value and not os.path.isabs(value):
            full = (p.parent / value).resolve()
            config.insert_json5(key, json.dumps(str(full)))
            value = str(full)
        if isinstance(value, str) and value and not os.path.exists(value):
            raise ZenohConfigError(f"--zenoh-config {p}: {key} names {value}, which does not "
                                   "exist")
    return config


def base_config() -> zenoh.Config:
    """The config a session starts from: the file in force, or Zenoh's defaults."""
    p = config_path()
    return load(p) if p is not None else zenoh.Config()


def listens_tls() -> bool:
    """Whether the config in force has a TLS listen certificate (then ``up`` listens on
    ``tls/`` only: a secured directory's ACL admits no plain-TCP session)."""
    p = config_path()
    return p is not None and bool(_get(load(p), "transport/link/tls/listen_certificate"))


def role_config(label: str) -> Path | None:
    """The config of role ``label`` beside an ``up.json5`` of ``agentcomm security init``
    (``DIR/<label>.json5``): ``up`` starts each child with its own (issue 10)."""
    p = config_path()
    if p is None or p.name != "up.json5":
        return None
    own = p.parent / f"{label}.json5"
    return own if own.is_file() else None


def uses_password(config: zenoh.Config) -> bool:
    return _get(config, "transport/auth/usrpwd/user") is not None


def _reachable(endpoint: str, timeout: float = 1.0) -> bool | None:
    """Whether a TCP connection to a tcp/tls endpoint can be made (None: cannot tell)."""
    proto, _, addr = endpoint.partition("/")
    if proto not in ("tcp", "tls") or ":" not in addr:
        return None
    host, _, port = addr.split("#", 1)[0].rpartition(":")
    host = host.strip("[]")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout):
            return True
    except (OSError, ValueError):
        return False


def explain_open_failure(mode: str, connect: tuple[str, ...], listen: tuple[str, ...],
                         error: str) -> str:
    """A message for a session that could not be opened, with the likely cause."""
    error = error.split(" at /", 1)[0]
    where = ", ".join(connect or listen) or "(no endpoint)"
    p = config_path()
    if connect and any(_reachable(e) for e in connect):
        causes = []
        config = None
        if p is not None:
            try:
                config = load(p)
            except ZenohConfigError:
                config = None
        if config is not None and uses_password(config):
            causes.append("wrong user/password (transport/auth/usrpwd in "
                          f"--zenoh-config {p}; the router checks them against its "
                          "dictionary_file)")
        elif config is None or not uses_password(config):
            causes.append("the router requires a user/password this session does not give "
                          "(transport/auth/usrpwd/user and password in a --zenoh-config file)")
        if any(e.startswith("tls/") for e in connect):
            causes.append("a TLS certificate problem (root_ca_certificate must be the CA that "
                          "signed the router's certificate, whose name must match the host "
                          "in the endpoint)")
        else:
            causes.append("a protocol mismatch (the router may listen on tls/, not tcp/)")
        return (f"the zenoh {mode} session was refused by {where}: the endpoint accepts "
                f"connections but did not admit this session ({error}). Likely: "
                + "; or ".join(causes) + ".")
    return (f"cannot open a zenoh {mode} session on {where}: {error}. Is the router/listener "
            "up and the endpoint right (PROTO/HOST:PORT)?")
