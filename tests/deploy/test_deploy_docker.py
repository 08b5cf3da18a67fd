"""docker/: the image and the compose file, checked without Docker (it cannot run here).

* compose.yaml parses, has one service per role on one network, and every service's command,
  after Compose's variable interpolation (defaults and overrides), is accepted by the
  ``agentcomm`` CLI: parsed by the real typer/click command, never run;
* the roles agree with each other (one run id, the router's endpoint, agent ids 0..3, the
  recording on a volume);
* the Dockerfile's entry point is the project's console script and imports; every COPY source
  exists and is not excluded by .dockerignore;
* the services' commands, run as local processes on loopback (the router's host name replaced
  by 127.0.0.1, the volume by a temporary directory), give the in-process results.
"""

from __future__ import annotations

import importlib
import json
import re
import shlex
import socket
import sys
import time
from pathlib import Path

import pytest
import typer

try:  # typer >= 0.16 vendors click
    from typer import _click as click
except ImportError:  # pragma: no cover - older typer depends on click
    import click

tomllib = pytest.importorskip("tomllib", reason="Python 3.11+ (tomllib) reads pyproject.toml")

yaml = pytest.importorskip("yaml", reason="pyyaml is in the test extra: pip install -e '.[test]'")

ROOT = Path(__file__).resolve().parents[2]
DOCKER = ROOT / "docker"
COMPOSE = DOCKER / "compose.yaml"
DOCKERFILE = DOCKER / "Dockerfile"
ROLE_SERVICES = {"router", "proxy", "environment", "coordinator",
                 "agent-0", "agent-1", "agent-2", "agent-3"}
OVERRIDES = {"RUN": "lab7", "TASK": "cp", "METHOD": "resilient", "EPISODES": "5", "SEED": "7",
             "CONCURRENCY": "2", "TIMEOUT": "20", "LATENCY_MS": "120", "LOSS": "0.4",
             "BANDWIDTH": "0.2", "ASYNC_STEPS": "2", "STALE_STEPS": "3", "CONFLICT": "0.1",
             "STEP_MS": "40", "ZENOH_CONFIG": "/config/tls.json5", "ZENOH_PROTO": "tls"}


# --- Compose's interpolation ----------------------------------------------------------------

_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_]*")


def interpolate(text: str, env: dict[str, str]) -> str:
    """Compose-file variable interpolation: ``$$``, ``$VAR``, ``${VAR}``, ``${VAR:-default}``,
    ``${VAR-default}``, ``${VAR:+alt}``, ``${VAR+alt}``, ``${VAR:?err}``, ``${VAR?err}``, with
    nested values (compose spec, "Interpolation")."""
    out, i = [], 0
    while i < len(text):
        c = text[i]
        if c != "$":
            out.append(c)
            i += 1
            continue
        if text.startswith("$$", i):
            out.append("$")
            i += 2
            continue
        if text.startswith("${", i):
            depth, j = 1, i + 2
            while depth:
                if j >= len(text):
                    raise ValueError(f"unclosed ${{ in {text!r}")
                if text.startswith("${", j):
                    depth, j = depth + 1, j + 2
                    continue
                depth += {"}": -1}.get(text[j], 0)
                j += 1
            inner = text[i + 2 : j - 1]
            m = _NAME.match(inner)
            if not m:
                raise ValueError(f"bad variable {inner!r} in {text!r}")
            name, rest = m.group(), inner[m.end():]
            value = env.get(name)
            for op in (":-", "-", ":+", "+", ":?", "?", ""):
                if rest.startswith(op) and (op or not rest):
                    arg = interpolate(rest[len(op):], env)
                    empty = value is None or (op.startswith(":") and value == "")
                    if op in (":-", "-"):
                        value = arg if empty else value
                    elif op in (":+", "+"):
                        value = "" if empty else arg
                    elif op in (":?", "?") and empty:
                        raise ValueError(f"required variable {name}: {arg}")
                    break
            else:
                raise ValueError(f"bad modifier {rest!r} in {text!r}")
            out.append(value or "")
            i = j
            continue
        m = _NAME.match(text, i + 1)
        if not m:
            raise ValueError(f"lone $ in {text!r} (write $$)")
        out.append(env.get(m.group(), ""))
        i = m.end()
    return "".join(out)


def test_interpolation_follows_compose() -> None:
    env = {"A": "x", "E": ""}
    assert interpolate("${A:-d} ${B:-d} ${E:-d} ${E-d} ${B-d}", env) == "x d d  d"
    assert interpolate("${A:+y}|${E:+y}|${E+y}|$A|$$A", env) == "y||y|x|$A"
    assert interpolate("/d/${B:-${A:-q}.m}", env) == "/d/x.m"
    with pytest.raises(ValueError):
        interpolate("${B:?needed}", env)


# --- the compose file -------------------------------------------------------------------------

def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def commands(env: dict[str, str]) -> dict[str, list[str]]:
    """Every service's command after interpolation with ``env``."""
    out = {}
    for name, svc in compose()["services"].items():
        cmd = svc["command"]
        assert isinstance(cmd, list), f"{name}: use the exec (list) form of command"
        out[name] = [interpolate(str(a), env) for a in cmd]
    return out


def option(cmd: list[str], name: str) -> list[str]:
    return [cmd[i + 1] for i, a in enumerate(cmd[:-1]) if a == name]


def cli_group() -> click.Group:
    from agentcomm.cli import app
    return typer.main.get_command(app)


def parse(argv: list[str]) -> click.Context:
    """Parse ``agentcomm ARGV`` with the real CLI, without running anything: the group's own
    options, then the subcommand's (types converted, required options checked)."""
    group = cli_group()
    with group.make_context("agentcomm", list(argv), resilient_parsing=False) as ctx:
        args = list(getattr(ctx, "_protected_args", None) or getattr(ctx, "protected_args", []))
        name, sub, rest = group.resolve_command(ctx, args + list(ctx.args))
        assert sub is not None, f"agentcomm has no command {argv[0]!r}"
        return sub.make_context(name, rest, parent=ctx)


def test_compose_has_one_service_per_role_on_one_network() -> None:
    doc = compose()
    services = doc["services"]
    assert set(services) == ROLE_SERVICES
    assert set(doc["networks"]) == {"agentcomm"}
    for name, svc in services.items():
        assert svc["networks"] == ["agentcomm"], name
        assert svc["image"] == "agentcomm:latest", name
        assert svc["build"]["dockerfile"] == "docker/Dockerfile", name
        assert (COMPOSE.parent / svc["build"]["context"]).resolve() == ROOT, name
        if name != "router":
            assert svc["depends_on"]["router"]["condition"] == "service_healthy", name
    assert services["router"]["healthcheck"]["test"][0] == "CMD"


@pytest.mark.parametrize("env", [{}, OVERRIDES], ids=["defaults", "overrides"])
def test_every_service_command_is_accepted_by_the_cli(env: dict[str, str]) -> None:
    cmds = commands(env)
    seen = {}
    for name, cmd in cmds.items():
        try:
            ctx = parse(cmd)
        except click.ClickException as exc:
            pytest.fail(f"service {name}: `agentcomm {shlex.join(cmd)}` is refused: "
                        f"{exc.format_message()}")
        seen[name] = ctx
    env_ctx = seen["environment"].params
    # click hands repeatable options over as a tuple, typer as a list: compare the values.
    assert list(env_ctx["task"]) == [env.get("TASK", "nav")]
    assert list(env_ctx["method"]) == [env.get("METHOD", "full")]
    assert env_ctx["episodes"] == int(env.get("EPISODES", 30))
    proxy = seen["proxy"].params
    assert proxy["loss"] == float(env.get("LOSS", 0))
    assert proxy["latency_ms"] == float(env.get("LATENCY_MS", 0))
    assert proxy["record"].startswith("/data/")
    assert [seen[f"agent-{a}"].params["ident"] for a in range(4)] == [0, 1, 2, 3]


def test_the_roles_of_the_compose_run_agree() -> None:
    doc = compose()
    cmds = commands({})
    router_listen = option(cmds["router"], "--listen")
    assert router_listen == ["tcp/0.0.0.0:7447"]
    port = router_listen[0].rsplit(":", 1)[1]
    runs = {name: option(cmd, "--run") for name, cmd in cmds.items() if name != "router"}
    assert all(r == ["compose"] for r in runs.values()), runs
    for name, cmd in cmds.items():
        if name == "router":
            continue
        assert option(cmd, "--connect") == [f"tcp/router:{port}"], name
        assert not option(cmd, "--listen"), name
    # The environment runs as many agents as there are agent services.
    assert option(cmds["environment"], "--agents") == ["4"]
    # Impairments go to the proxy only (two roles given them must agree: docs/docker.md).
    for flag in ("--loss", "--latency-ms", "--bandwidth", "--conflict"):
        assert not option(cmds["environment"], flag)
    # The recording is written into a named volume.
    record = option(cmds["proxy"], "--record")[0]
    mounts = {m.split(":")[1]: m.split(":")[0] for m in doc["services"]["proxy"]["volumes"]}
    assert any(record.startswith(path.rstrip("/") + "/") and vol in doc["volumes"]
               for path, vol in mounts.items()), (record, mounts)
    # Every variable the file uses has a default: `docker compose up` works with none set.
    text = COMPOSE.read_text()
    for m in re.finditer(r"\$\{([A-Za-z_][A-Za-z0-9_]*)([^}]*)\}", text):
        assert m.group(2).startswith((":-", "-")), f"${{{m.group(1)}}} has no default"


def test_zenoh_config_variable_reaches_every_role() -> None:
    """ZENOH_CONFIG becomes AGENTCOMM_ZENOH_CONFIG, which every role command reads as its
    --zenoh-config (empty: none)."""
    for name, svc in compose()["services"].items():
        assert svc["environment"]["AGENTCOMM_ZENOH_CONFIG"] == "${ZENOH_CONFIG:-}", name
    group = cli_group()
    for role in ("env", "coordinator", "agent", "proxy", "router", "up"):
        opts = {p.name: p for p in group.commands[role].params}
        assert "zenoh_config" in opts, f"agentcomm {role} has no --zenoh-config"
        assert opts["zenoh_config"].envvar == "AGENTCOMM_ZENOH_CONFIG", role


def test_tls_override_mounts_the_secure_directory_everywhere() -> None:
    base = compose()
    over = yaml.safe_load((DOCKER / "compose.tls.yaml").read_text())
    assert set(over["services"]) == set(base["services"])
    for name, svc in over["services"].items():
        mounts = [interpolate(v, {}) for v in svc["volumes"]]
        assert "./secure:/config:ro" in mounts, (name, mounts)
        # An override replaces a service's volumes list: the proxy keeps its recordings.
        for v in base["services"][name].get("volumes", []):
            assert v in svc["volumes"], (name, v)
        # Each role its own config of `agentcomm security init` (issue 10).
        label = {"environment": "env"}.get(name, name)
        assert svc["environment"]["AGENTCOMM_ZENOH_CONFIG"] == f"/config/{label}.json5"
    cmds = commands({"ZENOH_PROTO": "tls"})
    assert option(cmds["router"], "--listen") == ["tls/0.0.0.0:7447"]
    assert all(option(c, "--connect") == ["tls/router:7447"]
               for n, c in cmds.items() if n != "router")


# --- the image ----------------------------------------------------------------------------------

def dockerfile_instructions() -> list[tuple[str, str]]:
    lines, cur = [], ""
    for raw in DOCKERFILE.read_text().splitlines():
        line = raw.strip()
        if not cur and (not line or line.startswith("#")):
            continue
        cur += line[:-1] + " " if line.endswith("\\") else line
        if not line.endswith("\\"):
            word, _, rest = cur.partition(" ")
            lines.append((word.upper(), rest.strip()))
            cur = ""
    return lines


def test_image_entry_point_exists_and_imports() -> None:
    ins = dockerfile_instructions()
    entry = [json.loads(rest) for word, rest in ins if word == "ENTRYPOINT"]
    assert entry == [["agentcomm"]], "ENTRYPOINT must be the exec form of the console script"
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    target = scripts[entry[0][0]]
    module, _, attr = target.partition(":")
    assert callable(getattr(importlib.import_module(module), attr))
    # CMD is a valid default command of that entry point.
    cmd = [json.loads(rest) for word, rest in ins if word == "CMD"][-1]
    assert cmd == ["--help"]
    # The install step installs the project (pip install .).
    assert any(word == "RUN" and "pip install ." in rest for word, rest in ins)


def test_image_copies_exist_and_are_in_the_build_context() -> None:
    ins = dockerfile_instructions()
    copies = [rest.split()[:-1] for word, rest in ins if word == "COPY"]
    sources = [s for srcs in copies for s in srcs if not s.startswith("--")]
    ignore = [line.strip() for line in (ROOT / ".dockerignore").read_text().splitlines()
              if line.strip() and not line.startswith("#")]
    assert ignore[0] == "*", ".dockerignore should exclude everything, then allow the sources"
    allowed = {line[1:].rstrip("/") for line in ignore if line.startswith("!")}
    for src in sources:
        assert (ROOT / src).exists(), f"COPY {src}: no such file in the repository"
        assert src.rstrip("/") in allowed, f"COPY {src}: excluded by .dockerignore"
    # Every package the distribution installs is copied.
    packages = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"]["find"]["include"]
    for pattern in packages:
        assert pattern.rstrip("*") in sources, f"the image misses package {pattern}"


# --- the compose run, as local processes ------------------------------------------------------

def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, seconds: float) -> None:
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), 0.5).close()
            return
        except OSError:
            time.sleep(0.1)
    raise AssertionError(f"router did not listen on 127.0.0.1:{port} in {seconds} s")


@pytest.mark.net
@pytest.mark.parametrize("proto", ["tcp", "tls"])
def test_compose_commands_run_on_loopback(proto, procs, tmp_path) -> None:
    """The services' commands as they are (plus --json for the environment, to compare),
    with ``router`` -> 127.0.0.1, the volume -> a temporary directory, and for TLS a
    directory of ``agentcomm security init`` with each service's config as the override
    gives it (its run key found beside it)."""
    import subprocess

    from deploy_helpers import AGENTCOMM, reference

    from agentcomm.settings import ChannelSettings

    port = _free_port()
    run = procs.run_id("compose")
    env = {"RUN": run, "TASK": "nav", "METHOD": "resilient", "EPISODES": "2", "LOSS": "0.3",
           "TIMEOUT": "30", "ZENOH_PROTO": proto}
    data = tmp_path / "data"
    data.mkdir()
    extra: dict[str, dict[str, str]] = {}
    if proto == "tls":
        secure = tmp_path / "secure"
        r = subprocess.run(AGENTCOMM + ["security", "init", str(secure), "--agents", "4"],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        over = yaml.safe_load((DOCKER / "compose.tls.yaml").read_text())["services"]
        extra = {name: {k: v.replace("/config/", f"{secure}/")
                        for k, v in svc["environment"].items()} | {"AGENTCOMM_RUN_KEY": ""}
                 for name, svc in over.items()}

    def local(cmd: list[str]) -> list[str]:
        return [a.replace(f"{proto}/router:7447", f"{proto}/127.0.0.1:{port}")
                 .replace(f"{proto}/0.0.0.0:7447", f"{proto}/127.0.0.1:{port}")
                 .replace("/data/", f"{data}/") for a in cmd]

    cmds = {name: local(cmd) for name, cmd in commands(env).items()}
    procs.start("router", cmds.pop("router"), env=extra.get("router"))
    _wait_port(port, 15)
    env_cmd = cmds.pop("environment") + ["--json"]
    for name, cmd in cmds.items():
        procs.start(name, cmd, env=extra.get(name))
    envp = procs.start("environment", env_cmd, stdout=subprocess.PIPE,
                       env=extra.get("environment"))
    out = procs.communicate("environment", 90)
    assert envp.returncode == 0, procs.logs()
    doc = json.loads(out)
    assert doc["episodes"] == reference("nav", "resilient", ChannelSettings(loss=0.3), 2)
    # The other roles end when the environment tells them to; the router stays (like
    # `docker compose up --abort-on-container-exit`, the test stops it).
    for name in [n for n in procs.procs if n not in ("router", "environment")]:
        try:
            code = procs.procs[name].wait(timeout=15)
        except Exception:  # noqa: BLE001
            pytest.fail(f"{name} did not exit after the run\n{procs.logs()}")
        assert code == 0, f"{name} exited {code}\n{procs.log(name)}"
    rec = data / f"{run}.mcap"
    assert rec.exists() and rec.stat().st_size > 0
    info = subprocess.run([sys.executable, "-m", "agentcomm.cli", "info", str(rec),
                           "--json"], capture_output=True, text=True, timeout=60)
    assert info.returncode == 0, info.stderr
