"""Command-line commands of the networked emulator: ``up``, ``env``, ``coordinator``,
``agent``, ``proxy`` and ``router`` (registered by :mod:`agentcomm.cli.main`)."""

from __future__ import annotations

import asyncio
import json
import os
import sys
from typing import Annotated

import typer
from rich.markup import escape

from agentcomm.cli import options as opt
from agentcomm.cli.bench import print_summary
from agentcomm.cli.output import err, fail, progress_bar
from agentcomm.settings import ChannelSettings, SettingsError

Connect = Annotated[list[str] | None, typer.Option(
    "--connect", help="Zenoh endpoint to connect to, e.g. tcp/hostA:7447 (repeatable)")]
Listen = Annotated[list[str] | None, typer.Option(
    "--listen", help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)")]
Run = Annotated[str, typer.Option(
    "--run", help="run id: roles of one run must share it (a Zenoh key chunk)")]
Timeout = Annotated[float, typer.Option(
    "--timeout", help="longest wait for any one thing (a role, a step's actions), seconds")]
ParentPid = Annotated[int | None, typer.Option("--parent-pid", hidden=True)]
Multicast = Annotated[bool, typer.Option(
    "--multicast/--no-multicast", help="Zenoh multicast scouting (off: explicit endpoints)")]
Concurrency = Annotated[int, typer.Option(
    "--concurrency", help="episodes in flight at once (results identical to sequential)")]
Clock = Annotated[str, typer.Option("--clock", help="lockstep | realtime")]
TaskOpt = Annotated[list[str] | None, typer.Option("--task", help="cp | nav | search | all")]
MethodOpt = Annotated[list[str] | None, typer.Option(
    "--method", help="no-comm | full | compressed | event | resilient | package.module:Class")]
EpisodesUp = Annotated[int, typer.Option("--episodes", help="episodes per condition")]
SweepOpt = Annotated[list[str] | None, typer.Option(
    "--sweep", help="latency | loss | bandwidth | async | stale | conflict | all (repeatable):"
                    " 11 severities each, as in bench")]
ZenohConfig = Annotated[str | None, typer.Option(
    "--zenoh-config", envvar="AGENTCOMM_ZENOH_CONFIG",
    help="Zenoh config file (JSON5: TLS, auth, access control) merged under agentcomm's "
         "settings; docs/security.md")]


def _zenoh_config(path) -> None:
    from agentcomm.transport.security import ZenohConfigError, use
    from agentcomm.transport.session import NetError, check_environment
    try:
        use(path)  # also for the processes this one starts ($AGENTCOMM_ZENOH_CONFIG)
        check_environment()  # $AGENTCOMM_LEASE_MS / $AGENTCOMM_SHM, before any process starts
    except (ZenohConfigError, NetError) as exc:
        fail(str(exc))


def _endpoints(listen, connect, mode=None, multicast=False):
    from agentcomm.transport.session import NetError, endpoints
    try:
        return endpoints(listen, connect, mode=mode, multicast=multicast)
    except NetError as exc:
        fail(str(exc))


def _check_run(run: str) -> str:
    from agentcomm.transport.keys import check_run
    try:
        return check_run(run)
    except ValueError as exc:
        fail(str(exc))


def _check_clock(clock: str, channel: ChannelSettings | None = None) -> None:
    if clock not in ("lockstep", "realtime"):
        fail(f"--clock {clock!r}: choose lockstep or realtime")
    if clock == "realtime" and channel is not None and (channel.duplicate or channel.ber):
        # The realtime proxy hands copies one by one (Channel.release), which does not yet
        # deliver second instances or flip payload bits: refuse rather than ignore them.
        fail("--duplicate and --ber are not supported with --clock realtime yet; use "
             "--clock lockstep (docs/channel-models.md)")


def _bench_settings(task, method, channel, episodes, seed, agents, param, sweep=None):
    from agentcomm.bench.conditions import (
        ALL_DIMENSIONS,
        ALL_METHODS,
        ALL_TASKS,
        BenchSettings,
        expand,
    )
    from agentcomm.methods import make_method
    settings = BenchSettings(
        tasks=expand(task or ["nav"], ALL_TASKS, "task"),
        methods=expand(method or ["full"], ALL_METHODS, "method", allow_custom=True),
        sweep=expand(sweep or [], ALL_DIMENSIONS, "sweep dimension"),
        channel=channel, episodes=episodes, seed=seed, n_agents=agents,
        method_params=opt.method_params(param))
    for m in settings.methods:
        make_method(m, **settings.method_params.get(m, {}))
    return settings


def _role_config(role, ident, run, listen, connect, parent_pid, timeout, multicast,
                 claims=None, options=None):
    from agentcomm.transport.runtime import RoleConfig
    return RoleConfig(role=role, ident=ident, run=_check_run(run),
                      endpoints=_endpoints(listen, connect, multicast=multicast),
                      claims=claims or {}, parent_pid=parent_pid, timeout=timeout,
                      options=options or {})


def _exit(code: int) -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    raise typer.Exit(code)


# ---------------------------------------------------------------------------------------------


@opt.with_channel
def up(
    task: TaskOpt = None, method: MethodOpt = None, sweep: SweepOpt = None,
    channel: ChannelSettings = ChannelSettings(),
    episodes: EpisodesUp = 1, seed: opt.Seed = 42, agents: opt.Agents = 4,
    param: opt.Params = None, as_json: opt.Json = False,
    concurrency: Concurrency = 1, clock: Clock = "lockstep",
    run: Annotated[str | None, typer.Option(
        "--run", help="run id (default: a fresh random one)")] = None,
    listen: Listen = None, connect: Connect = None,
    roles: Annotated[str, typer.Option(
        "--roles", help="roles started here, comma-separated: env,coordinator,agent,proxy")]
    = "env,coordinator,agent,proxy",
    timeout: Timeout = 30.0,
    record: Annotated[str | None, typer.Option(
        "--record", help="proxy records the run to this MCAP file (default runs/<run>.mcap)")]
    = None,
    no_record: Annotated[bool, typer.Option(
        "--no-record", help="do not record the run")] = False,
    zenoh_config: ZenohConfig = None,
) -> None:
    """Run episodes with every role as its own process over Zenoh (loopback by default)."""
    _zenoh_config(zenoh_config)
    from agentcomm.roles.supervisor import UpOptions, run_up
    from agentcomm.transport.keys import ROLES, new_run_id

    _check_clock(clock, channel)
    wanted = tuple(r.strip() for r in roles.split(",") if r.strip())
    bad = [r for r in wanted if r not in ROLES]
    if bad or not wanted:
        fail(f"--roles {roles!r}: choose among {', '.join(ROLES)} (comma-separated)")
    if concurrency < 1:
        fail(f"--concurrency {concurrency} must be at least 1")
    if timeout <= 0:
        fail(f"--timeout {timeout} must be positive")
    try:
        settings = _bench_settings(task, method, channel, episodes, seed, agents, param, sweep)
    except (SettingsError, ValueError, TypeError) as exc:
        fail(str(exc))
    for warning in opt.unused_traces(settings.channel, settings.tasks, settings.n_agents):
        err.print(f"[yellow]warning:[/] {escape(warning)}")
    given = ["method"] if method else []
    if not channel.is_clean():
        given.append("channel")
    run = _check_run(run or new_run_id())
    if no_record:
        record = None
    elif record is None and "proxy" in wanted:
        record = f"runs/{run}.mcap"  # agentcomm.record.default_path
    opts = UpOptions(settings=settings, run=run, roles=wanted,
                     listen=tuple(listen or ()), connect=tuple(connect or ()),
                     concurrency=concurrency, clock=clock, timeout=timeout,
                     given=tuple(given), record=record)
    from agentcomm.protocol.plan import plan_episodes
    total = len(plan_episodes(settings))
    with progress_bar(total, "episodes", quiet=as_json) as bar:
        job = bar.add_task(f"up {opts.run}", total=total)
        outcome = run_up(opts, progress=lambda n, tot: bar.update(job, completed=n, total=tot))
    if outcome.code != 0:
        err.print(f"[bold red]error:[/] {outcome.message}")
        _exit(outcome.code)
    results = outcome.results
    if as_json:
        from agentcomm.bench.results import json_document
        sys.stdout.write(json.dumps(json_document(results, processes=outcome.processes)) + "\n")
        _exit(0)
    print_summary(results, title="agentcomm up")
    err.print(f"{len(results.episodes)} episodes through {len(outcome.processes)} processes "
              f"in {results.seconds:.2f} s (run {opts.run})")


@opt.with_channel
def env(
    task: TaskOpt = None, method: MethodOpt = None, sweep: SweepOpt = None,
    channel: ChannelSettings = ChannelSettings(),
    episodes: EpisodesUp = 1, seed: opt.Seed = 42, agents: opt.Agents = 4,
    param: opt.Params = None, as_json: opt.Json = False,
    concurrency: Concurrency = 1, clock: Clock = "lockstep",
    run: Run = "default", listen: Listen = None, connect: Connect = None,
    timeout: Timeout = 30.0, multicast: Multicast = False, parent_pid: ParentPid = None,
    zenoh_config: ZenohConfig = None,
    plan: Annotated[str | None, typer.Option("--plan", hidden=True)] = None,
    quiet: Annotated[bool, typer.Option("--quiet", help="print no result table")] = False,
    keep_roles: Annotated[bool, typer.Option(
        "--keep-roles", help="do not tell the other roles to exit at the end")] = False,
) -> None:
    """The environment role: drives the episodes (world, step clock, scoring)."""
    _zenoh_config(zenoh_config)
    from agentcomm.roles import environment

    _check_clock(clock, channel)
    if plan is not None:
        options = json.loads(plan)
    else:
        try:
            settings = _bench_settings(task, method, channel, episodes, seed, agents, param, sweep)
        except (SettingsError, ValueError, TypeError) as exc:
            fail(str(exc))
        given = (["method"] if method else []) + ([] if channel.is_clean() else ["channel"])
        options = {"plan": settings.to_dict(), "concurrency": concurrency, "clock": clock,
                   "given": given}
    options["stop_roles"] = not keep_roles
    config = _role_config("env", "env", run, listen, connect, parent_pid, timeout, multicast,
                          options=options)
    code, results = _run_role(environment.run(config))
    if code == 0 and results is not None and not quiet:
        if as_json:
            from agentcomm.bench.results import json_document
            sys.stdout.write(json.dumps(json_document(results, processes=[
                {"role": "env", "id": "env", "pid": os.getpid()}])) + "\n")
        else:
            print_summary(results, title="agentcomm up")
    _exit(code)


def _run_role(coro):
    from agentcomm.transport.runtime import RoleFailure
    from agentcomm.transport.session import NetError
    profile_dir = os.environ.get("AGENTCOMM_PROFILE")
    try:
        if profile_dir:  # benchmarks/net_speed.py --profile: one cProfile dump per role
            import cProfile
            prof = cProfile.Profile()
            try:
                return prof.runcall(asyncio.run, coro)
            finally:
                role = os.path.basename(os.path.dirname(os.path.abspath(sys.argv[0])))
                prof.dump_stats(os.path.join(profile_dir, f"{role}-{os.getpid()}.prof"))
        return asyncio.run(coro)
    except (NetError, RoleFailure) as exc:
        fail(str(exc), 1)
    except KeyboardInterrupt:
        fail("interrupted", 130)


def _node_claims(method, param):
    claims = {}
    if method:
        claims["method"] = method
        params = opt.method_params(param).get(method, {})
        if params:
            claims["method_params"] = params
    return claims


def coordinator(
    method: Annotated[str | None, typer.Option(
        "--method", help="insist on this method (default: whatever the env runs)")] = None,
    param: opt.Params = None,
    run: Run = "default", listen: Listen = None, connect: Connect = None,
    timeout: Timeout = 30.0, multicast: Multicast = False, parent_pid: ParentPid = None,
    zenoh_config: ZenohConfig = None,
) -> None:
    """The coordinator role (NAV and SEARCH directives)."""
    _zenoh_config(zenoh_config)
    from agentcomm.roles import node
    from agentcomm.wire import COORDINATOR
    config = _role_config("coordinator", "coordinator", run, listen, connect, parent_pid,
                          timeout, multicast, claims=_node_claims(method, param))
    _exit(_run_role(node.run(config, COORDINATOR)))


def agent(
    ident: Annotated[int, typer.Option("--id", help="agent id 0..N-1")],
    method: Annotated[str | None, typer.Option(
        "--method", help="insist on this method (default: whatever the env runs)")] = None,
    param: opt.Params = None,
    run: Run = "default", listen: Listen = None, connect: Connect = None,
    timeout: Timeout = 30.0, multicast: Multicast = False, parent_pid: ParentPid = None,
    zenoh_config: ZenohConfig = None,
) -> None:
    """One agent role."""
    _zenoh_config(zenoh_config)
    from agentcomm.roles import node
    if not 0 <= ident < 250:
        fail(f"--id {ident} is out of range: valid range is 0 to 249")
    config = _role_config("agent", str(ident), run, listen, connect, parent_pid, timeout,
                          multicast, claims=_node_claims(method, param))
    _exit(_run_role(node.run(config, ident)))


@opt.with_channel
def proxy(
    channel: ChannelSettings = ChannelSettings(),
    run: Run = "default", listen: Listen = None, connect: Connect = None,
    timeout: Timeout = 30.0, multicast: Multicast = False, parent_pid: ParentPid = None,
    zenoh_config: ZenohConfig = None,
    record: Annotated[str | None, typer.Option(
        "--record", help="record to this MCAP file (agentcomm.record)")] = None,
    observer: Annotated[str | None, typer.Option(
        "--observer", help="package.module:factory returning a ProxyObserver")] = None,
) -> None:
    """The channel proxy role: impairs every copy on the wire (and records)."""
    _zenoh_config(zenoh_config)
    from agentcomm.protocol.hooks import load_observer
    from agentcomm.roles import proxy as proxy_mod
    try:
        obs = load_observer(observer, record, run)
    except (SettingsError, ValueError, TypeError) as exc:
        fail(str(exc))
    claims = {} if channel.is_clean() else {"channel": channel.to_dict()}
    config = _role_config("proxy", "proxy", run, listen, connect, parent_pid, timeout,
                          multicast, claims=claims)
    _exit(_run_role(proxy_mod.run(config, obs)))


def router(
    listen: Listen = None, connect: Connect = None, multicast: Multicast = False,
    zenoh_config: ZenohConfig = None,
) -> None:
    """A Zenoh router (a Python session in router mode) for LAN runs; Ctrl-C stops it."""
    _zenoh_config(zenoh_config)
    import signal
    import threading

    from agentcomm.transport.session import NetError, open_session
    ep = _endpoints(listen or ["tcp/0.0.0.0:7447"], connect, mode="router", multicast=multicast)
    try:
        session = open_session(ep)
    except NetError as exc:
        fail(str(exc), 1)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    sys.stderr.write(f"agentcomm router listening on {', '.join(ep.listen)} "
                     f"(pid {os.getpid()}); Ctrl-C to stop\n")
    try:
        while not stop.wait(0.5):
            pass
    finally:
        session.close()


def register(app: typer.Typer) -> None:
    app.command()(up)
    app.command()(env)
    app.command()(coordinator)
    app.command()(agent)
    app.command()(proxy)
    app.command()(router)


def single(command) -> typer.Typer:
    """A one-command app, for ``python -m <role package>``."""
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.command()(command)
    return app
