"""``agentcomm ctl``: show or change the channel of a running run, like ``tc qdisc change``.

``ctl --run RUN get`` prints the proxy's channel; ``ctl --run RUN set --loss 0.5`` changes it
from the next step of every episode in flight (agentcomm.protocol.live).  A run that ``up``
started on this host is found through its control file (agentcomm.paths.control_file: its
endpoint and the operator's key, mode 0600, in the user's private runtime directory);
elsewhere give ``--connect`` and ``--run-key`` (the run's master key file).
"""

from __future__ import annotations

import json
import secrets
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from agentcomm.cli import options as opt
from agentcomm.cli.output import fail, out
from agentcomm.cli.security import Insecure, RunKey, read_key_file, warn_insecure

#: How long ``ctl`` waits for the proxy's answer by default, seconds.
TIMEOUT_S = 10.0
#: What a running run's channel cannot change: the clock, what methods were told at the start,
#: and the schedule itself (a live change is appended to it).
FIXED = {"step_ms": "--step-ms", "budget": "--budget", "schedule": "--schedule"}


@dataclass(frozen=True)
class Target:
    run: str
    connect: tuple[str, ...]
    keys: Any  # agentcomm.protocol.auth.RoleKeys, or None (an --insecure run)
    timeout: float


def _target(run: str, control_file: str | None, connect: list[str] | None,
            run_key: str | None, insecure: bool, timeout: float) -> Target:
    from agentcomm.protocol.auth import OPERATOR, RoleKeys
    from agentcomm.protocol.live import parse_control_file
    from agentcomm.transport.keys import check_run
    try:
        run = check_run(run)
    except ValueError as exc:
        fail(str(exc))
    if run_key and insecure:
        fail("--run-key and --insecure exclude each other: choose one")
    if timeout <= 0:
        fail(f"--timeout {timeout} must be positive")
    from agentcomm.paths import control_file as default_control_file
    path = Path(control_file or default_control_file(run))
    file_connect: list[str] = []
    file_key: str | None = None
    found = path.is_file()
    if found:
        try:
            file_run, file_connect, file_key = parse_control_file(read_key_file(str(path)))
        except ValueError as exc:
            fail(f"{path}: {exc}")
        if file_run != run:
            fail(f"{path} is the control file of run {file_run}, not {run}")
    elif control_file is not None:
        fail(f"--control-file {control_file} does not exist (up writes one while the run "
             f"goes, as {default_control_file(run)})")
    endpoints = tuple(connect or file_connect)
    if not endpoints:
        fail(f"run {run}: no {path} (written by `agentcomm up` while the run goes): is it "
             "running on this host, as this user, as one pipeline (up --shards 1)? Elsewhere "
             "give --connect ENDPOINT")
    keys = None
    if run_key:
        try:
            keys = RoleKeys.from_json(read_key_file(run_key), want=OPERATOR)
        except ValueError as exc:
            fail(f"--run-key {run_key}: {exc}")
    elif found and file_key is not None and not insecure:
        keys = RoleKeys.from_json(file_key, want=OPERATOR)
    elif insecure or (found and file_key is None):
        warn_insecure(f"ctl of run {run}")  # the run itself is --insecure (its control file)
    else:
        fail(f"no key for run {run}: give --run-key FILE (the run's master key, agentcomm "
             "security init DIR/run.key) or --insecure for an --insecure run")
    return Target(run, endpoints, keys, timeout)


def _ask(target: Target, op: str, values: dict[str, Any] | None = None) -> dict[str, Any]:
    """The proxy's reply body to ``op``; exits 2 on a refusal the user can fix, 1 when no
    run answers in time or the answer is not the proxy's."""
    from agentcomm.protocol.auth import OPERATOR_NODE, AuthError
    from agentcomm.protocol.live import request
    from agentcomm.protocol.lockstep import PROXY
    from agentcomm.transport.control import ask
    from agentcomm.transport.keys import Keys
    from agentcomm.transport.session import NetError, endpoints
    from agentcomm.wire import Kind, WireError, decode_control, encode_control
    key = Keys(target.run).ctl("channel")
    msg = encode_control(Kind.CONTROL, sender=OPERATOR_NODE, receiver=PROXY, stamp=0,
                         episode=0, body=request(op, secrets.token_hex(12), values))
    if target.keys is not None:
        msg = target.keys.seal(key, "ctl/channel", msg)
    try:
        ep = endpoints(None, list(target.connect), mode="client")
        answers = ask(ep, key, msg, target.timeout)
    except NetError as exc:
        fail(str(exc), 1)
    if not answers:
        fail(f"no proxy of run {target.run} answered within {target.timeout:g} s at "
             f"{', '.join(target.connect)}: is the run still going?", 1)
    a = answers[0]
    if a.payload is None:
        fail(f"the proxy of run {target.run} {a.error} (give the run's key: --run-key, or "
             "the control file up writes)", 2)
    try:
        if target.keys is not None:
            target.keys.open(a.key, "ctl/channel/reply", a.payload)
        _, body = decode_control(a.payload)
    except (AuthError, WireError) as exc:
        fail(f"the answer on {a.key} is not from the run's proxy: {exc}", 1)
    if not body.get("ok"):
        fail(f"{body.get('error')}" if body.get("kind") == "settings" else
             f"the proxy refused the request: {body.get('error')}", 2)
    return body


def _check_alone(values: dict[str, Any]) -> None:
    """Exit 2 on a value no channel can take (``--loss 7``) before looking for the run: the
    mistake is the value, whether or not the run is found.  Only a value out of its own range
    is refused here; one valid only beside the run's settings (``--burst`` needs a loss the
    run may have) is left to the proxy, which checks it against every channel it changes."""
    from agentcomm.channel.schedule import live_settings
    from agentcomm.settings import ChannelSettings, RangeError, SettingsError
    for name, value in sorted(values.items()):
        try:
            live_settings(ChannelSettings(), {name: value})
        except RangeError as exc:
            fail(str(exc))
        except SettingsError:
            pass


def _print(body: dict[str, Any], as_json: bool, title: str) -> None:
    if as_json:
        sys.stdout.write(json.dumps(body) + "\n")
        return
    from agentcomm.settings import ChannelSettings
    ch = body.get("channel")
    table = Table(title=title, show_header=True)
    table.add_column("setting")
    table.add_column("value")
    table.add_column("")
    over = body.get("overrides") or {}
    if ch is None:
        out.print("the proxy has started no episode yet: its channel is the plan's")
    else:
        active = ChannelSettings.from_dict(ch).active()
        for name in sorted(set(active) | set(over)):
            value = ch.get(name)
            table.add_row(name, escape(str(value)), "live" if name in over else "")
        if not active and not over:
            table.add_row("(clean channel)", "", "")
        out.print(table)
    for c in body.get("changes") or []:
        out.print(f"change {c['change']}: {escape(json.dumps(c['values']))} ({c['origin']})")
    out.print(f"run {body.get('run')}: {body.get('in_flight', 0)} episodes in flight"
              + ("" if body.get("secured") else " (unauthenticated run)"))


def register(app: typer.Typer) -> None:
    group = typer.Typer(no_args_is_help=True, help=(
        "Show or change the channel of a running run (like tc qdisc change): "
        "agentcomm ctl --run RUN get | set --loss 0.5.  A change applies from the next step "
        "of every episode in flight, and from the start of later ones; it is recorded, and "
        "replay reproduces it (docs/channel-models.md, Live control)."))

    @group.callback()
    def ctl(
        ctx: typer.Context,
        run: Annotated[str, typer.Option("--run", help="the run id (agentcomm up --run RUN)")],
        control_file: Annotated[str | None, typer.Option(
            "--control-file", help="the run's control file (endpoint and operator key)",
            show_default="written by up in the user's runtime directory")] = None,
        connect: Annotated[list[str] | None, typer.Option(
            "--connect", help="Zenoh endpoint of the run (instead of the control file)")] = None,
        run_key: RunKey = None, insecure: Insecure = False,
        timeout: Annotated[float, typer.Option(
            "--timeout", help="longest wait for the proxy's answer, seconds (exit 1 after)")
        ] = TIMEOUT_S,
        zenoh_config: Annotated[str | None, typer.Option(
            "--zenoh-config", envvar="AGENTCOMM_ZENOH_CONFIG",
            help="Zenoh config file (TLS) of a secured run; docs/security.md")] = None,
    ) -> None:
        """Show or change the channel of a running run."""
        if zenoh_config:
            from agentcomm.transport.security import ZenohConfigError, use
            try:
                use(zenoh_config)
            except ZenohConfigError as exc:
                fail(str(exc))
        ctx.obj = (run, control_file, connect, run_key, insecure, timeout)

    @group.command("get")
    def get(ctx: typer.Context, as_json: opt.Json = False) -> None:
        """Print the proxy's channel: the run's settings with the live changes applied."""
        _print(_ask(_target(*ctx.parent.obj), "get"), as_json, "channel of the proxy")

    @opt.flags(channel=True)
    def set_(channel: opt.ChannelFlags, ctx: typer.Context, as_json: opt.Json = False) -> None:
        """Change the proxy's channel from the next step of each episode in flight.

        Takes the channel flags of bench and up; only the flags given change."""
        from agentcomm.api import channel_values
        from agentcomm.settings import SettingsError
        given = sorted(channel.given)
        fixed = [FIXED[g] for g in given if g in FIXED]
        if fixed:
            fail(f"ctl set cannot change {', '.join(fixed)} of a running run: give "
                 f"{'it' if len(fixed) == 1 else 'them'} to a new run (agentcomm up)")
        if not given:
            fail("ctl set changes nothing: give a channel flag, e.g. --loss 0.5")
        flags = channel.values()
        try:
            values = channel_values(**{g: flags[g] for g in given})
        except SettingsError as exc:
            fail(str(exc))
        _check_alone(values)
        body = _ask(_target(*ctx.parent.obj), "set", values)
        _print(body, as_json, "channel of the proxy, changed")

    group.command("set")(set_)
    app.add_typer(group, name="ctl")
