"""``agentcomm security init DIR --agents N``: everything a secured run needs, in one directory.

Written with the ``cryptography`` library (no ``openssl`` command):

* ``ca.pem``/``ca.key``: a certificate authority (EC P-256).  ``ca.key`` stays with whoever
  runs ``security init``: no host needs it;
* ``router.pem``/``router.tls.key``: the certificate of whoever listens (``agentcomm router``
  on a LAN, ``agentcomm up`` on one machine), naming ``localhost``, ``127.0.0.1`` and every
  ``--host``;
* per role (``env``, ``proxy``, ``coordinator``, ``up``, ``agent-<i>``): ``<role>.pem`` and
  ``<role>.tls.key`` (its client certificate, common name = the role: mutual TLS, so a client
  without a certificate of its own cannot join), a user and password (``users.txt`` on the
  router, the role's own in ``<role>.json5``), ``<role>.run.key`` (its pair keys for message
  authentication, :mod:`agentcomm.protocol.auth`) and ``<role>.json5`` (its Zenoh config);
* ``router.json5`` and ``up.json5``: the listener's Zenoh config, with the access-control list
  (default deny; agent i may publish only ``tx/i`` and ``act/i``, only the proxy ``rx/*``, only
  the environment ``obs/*`` and ``ctl/*``, each role its own liveliness token and rejection
  report);
* ``run.key``: the run's master key (``up`` derives its children's keys from it);
* ``HOSTS.txt``: which files go to which host.

Private files are written mode 0600, the directory 0700.  Pure file generation: no Zenoh.
"""

from __future__ import annotations

import datetime as dt
import ipaddress
import json
import os
import secrets
from pathlib import Path

from agentcomm.protocol.auth import FILE_FORMAT, derive_role_keys, new_master, roster


class PkiError(RuntimeError):
    """The directory cannot be written; the message says why."""


def _crypto():
    try:
        from cryptography import x509
        from cryptography.hazmat.primitives import hashes, serialization
        from cryptography.hazmat.primitives.asymmetric import ec
        from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID
    except ImportError:  # pragma: no cover - a dependency of agentcomm
        raise PkiError("security init needs the cryptography package: pip install "
                       "cryptography") from None
    return x509, hashes, serialization, ec, ExtendedKeyUsageOID, NameOID


def _key():
    _, _, _, ec, _, _ = _crypto()
    return ec.generate_private_key(ec.SECP256R1())


def _pem_key(key) -> bytes:
    _, _, serialization, _, _, _ = _crypto()
    return key.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                             serialization.NoEncryption())


def _pem_cert(cert) -> bytes:
    _, _, serialization, _, _, _ = _crypto()
    return cert.public_bytes(serialization.Encoding.PEM)


def _cert(name: str, key, issuer_name, issuer_key, *, ca: bool = False,
          server: bool = False, sans: tuple[str, ...] = (), days: int = 825):
    x509, hashes, _, _, eku, oid = _crypto()
    now = dt.datetime.now(dt.timezone.utc) - dt.timedelta(minutes=5)
    subject = x509.Name([x509.NameAttribute(oid.COMMON_NAME, name)])
    b = (x509.CertificateBuilder().subject_name(subject)
         .issuer_name(issuer_name or subject).public_key(key.public_key())
         .serial_number(x509.random_serial_number()).not_valid_before(now)
         .not_valid_after(now + dt.timedelta(days=days))
         .add_extension(x509.BasicConstraints(ca=ca, path_length=None), critical=True))
    if ca:
        b = b.add_extension(x509.KeyUsage(True, False, False, False, False, True, True, False,
                                          False), critical=True)
    else:
        b = b.add_extension(x509.KeyUsage(True, True, False, False, False, False, False, False,
                                          False), critical=True)
        usages = [eku.CLIENT_AUTH] + ([eku.SERVER_AUTH] if server else [])
        b = b.add_extension(x509.ExtendedKeyUsage(usages), critical=False)
        alt = []
        for s in sans:
            try:
                alt.append(x509.IPAddress(ipaddress.ip_address(s)))
            except ValueError:
                alt.append(x509.DNSName(s))
        b = b.add_extension(x509.SubjectAlternativeName(alt or [x509.DNSName(name)]),
                            critical=False)
    return b.sign(issuer_key, hashes.SHA256())


def acl(labels: list[str]) -> dict:
    """The access-control list of a run with these roles (Zenoh 1.x ``access_control``)."""
    everyone_msgs = ["declare_subscriber", "declare_queryable", "query", "reply",
                     "declare_liveliness_subscriber", "liveliness_query"]
    rules = [
        {"id": "listen", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": everyone_msgs, "key_exprs": ["agentcomm/**"]},
        # What the router forwards: publications and tokens were checked on the way in.
        {"id": "deliver", "permission": "allow", "flows": ["egress"],
         "messages": ["put", "liveliness_token"], "key_exprs": ["agentcomm/**"]},
    ]
    policies = [{"rules": ["listen", "deliver"], "subjects": ["roles", "observer"]}]
    subjects = [{"id": "roles", "cert_common_names": labels, "usernames": labels},
                {"id": "observer", "cert_common_names": ["observer"],
                 "usernames": ["observer"]}]

    def publishes(label: str) -> list[str]:
        if label == "env":
            return ["agentcomm/*/obs/*", "agentcomm/*/ctl/*"]
        if label == "proxy":
            return ["agentcomm/*/rx/*", "agentcomm/*/ctl/load"]
        if label == "coordinator":
            return ["agentcomm/*/tx/coordinator"]
        if label.startswith("agent-"):
            i = label[6:]
            return [f"agentcomm/*/tx/{i}", f"agentcomm/*/act/{i}"]
        return []  # up publishes only its own token and rejection report

    for label in labels:
        role, _, ident = label.partition("-")
        ident = ident or role
        rules.append({"id": f"{label}-put", "permission": "allow", "flows": ["ingress"],
                      "messages": ["put"],
                      "key_exprs": publishes(label)
                      + [f"agentcomm/*/ctl/rejected/{role}/{ident}"]})
        rules.append({"id": f"{label}-alive", "permission": "allow", "flows": ["ingress"],
                      "messages": ["liveliness_token"],
                      "key_exprs": [f"agentcomm/*/alive/{role}/{ident}/**"]})
        subjects.append({"id": label, "cert_common_names": [label], "usernames": [label]})
        policies.append({"rules": [f"{label}-put", f"{label}-alive"], "subjects": [label]})
    # Load reports are the proxy's alone (the environment's ctl/* would match them; an
    # explicit deny ranks above any allow).
    rules.append({"id": "load-only-proxy", "permission": "deny", "flows": ["ingress"],
                  "messages": ["put"], "key_exprs": ["agentcomm/*/ctl/load"]})
    subjects.append({"id": "not-proxy", "cert_common_names": [x for x in labels
                                                             if x != "proxy"],
                     "usernames": [x for x in labels if x != "proxy"]})
    policies.append({"rules": ["load-only-proxy"], "subjects": ["not-proxy"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def _write(path: Path, data: bytes | str, private: bool) -> Path:
    raw = data.encode() if isinstance(data, str) else data
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600 if private else 0o644)
    with os.fdopen(fd, "wb") as fh:
        fh.write(raw)
    os.chmod(path, 0o600 if private else 0o644)
    return path


def init_directory(directory: Path, n_agents: int, hosts: tuple[str, ...] = ()) -> list[Path]:
    """Write every file of a secured run with ``n_agents`` agents into ``directory``."""
    x509, _, _, _, _, oid = _crypto()
    try:
        directory.mkdir(parents=True, exist_ok=True)
        os.chmod(directory, 0o700)
    except OSError as exc:
        raise PkiError(f"cannot create {directory}: {exc.strerror}") from None
    labels = roster(n_agents)
    out: list[Path] = []
    ca_key = _key()
    ca = _cert("agentcomm CA", ca_key, None, ca_key, ca=True, days=3650)
    out.append(_write(directory / "ca.pem", _pem_cert(ca), False))
    out.append(_write(directory / "ca.key", _pem_key(ca_key), True))
    names = tuple(dict.fromkeys(("localhost", "127.0.0.1", "::1", *hosts)))
    rkey = _key()
    out.append(_write(directory / "router.pem", _pem_cert(
        _cert("router", rkey, ca.subject, ca_key, server=True, sans=names)), False))
    out.append(_write(directory / "router.tls.key", _pem_key(rkey), True))
    master = new_master()
    out.append(_write(directory / "run.key", json.dumps(
        {"format": FILE_FORMAT, "master": master.hex(), "agents": n_agents}), True))
    passwords = {label: secrets.token_urlsafe(18) for label in labels}
    passwords["observer"] = secrets.token_urlsafe(18)
    out.append(_write(directory / "users.txt", "".join(
        f"{u}:{p}\n" for u, p in passwords.items()), True))
    tls_client = {"root_ca_certificate": "ca.pem", "enable_mtls": True,
                  "verify_name_on_connect": True}
    # "observer" (a dashboard, a test's listener): may subscribe to everything, publish nothing.
    for label in [*labels, "observer"]:
        key = _key()
        cert = _cert(label, key, ca.subject, ca_key, sans=(label,))
        out.append(_write(directory / f"{label}.pem", _pem_cert(cert), False))
        out.append(_write(directory / f"{label}.tls.key", _pem_key(key), True))
        if label != "observer":
            out.append(_write(directory / f"{label}.run.key",
                              derive_role_keys(master, label, labels).to_json(), True))
        config = {"transport": {
            "link": {"tls": {**tls_client, "connect_certificate": f"{label}.pem",
                             "connect_private_key": f"{label}.tls.key"}},
            "auth": {"usrpwd": {"user": label, "password": passwords[label]}}}}
        out.append(_write(directory / f"{label}.json5", json.dumps(config, indent=2), True))
    listener = {
        "transport": {
            "link": {"tls": {"root_ca_certificate": "ca.pem", "enable_mtls": True,
                             "listen_certificate": "router.pem",
                             "listen_private_key": "router.tls.key",
                             # the listener also connects (a router joining another)
                             "connect_certificate": "router.pem",
                             "connect_private_key": "router.tls.key"}},
            "auth": {"usrpwd": {"dictionary_file": "users.txt"}}},
        "access_control": acl(labels)}
    text = json.dumps(listener, indent=2)
    out.append(_write(directory / "router.json5", text, True))
    out.append(_write(directory / "up.json5", text, True))
    out.append(_write(directory / "HOSTS.txt", hosts_text(labels), False))
    del x509, oid
    return out


def hosts_text(labels: list[str]) -> str:
    lines = ["Which files go to which host (copy no others; keep ca.key and run.key offline",
             "unless the host runs agentcomm up, which needs run.key):", "",
             "  the router host (agentcomm router):  router.json5 router.pem router.tls.key "
             "ca.pem users.txt",
             "  agentcomm up (all roles on one host): the whole directory "
             "(--zenoh-config DIR/up.json5)"]
    for label in labels:
        if label == "up":
            continue
        lines.append(f"  {label:>12}: {label}.json5 {label}.pem {label}.tls.key "
                     f"{label}.run.key ca.pem")
    return "\n".join(lines) + "\n"
