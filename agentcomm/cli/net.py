"""Command-line commands of the networked emulator: ``up``, ``env``, ``coordinator``,
``agent``, ``proxy`` and ``router`` (registered by :mod:`agentcomm.cli.main`)."""

from __future__ import annotations

import json
import os
import sys
from typing import Annotated

import typer
from rich.markup import escape

from agentcomm.cli import options as opt
from agentcomm.cli import record as rec
from agentcomm.cli.bench import explain, print_summary, settings_or_fail, warn_unused_traces
from agentcomm.cli.output import err, fail, progress_bar
from agentcomm.cli.security import Insecure, RunKey, role_keys  # issue 10: run keys
from agentcomm.paths import OutputPathError, check_output_file, control_file
from agentcomm.settings import ChannelSettings, SettingsError

Connect = Annotated[list[str] | None, typer.Option(
    "--connect", help="Zenoh endpoint to connect to, e.g. tcp/hostA:7447 (repeatable)",
    rich_help_panel=opt.NETWORK_PANEL)]
Listen = Annotated[list[str] | None, typer.Option(
    "--listen", help="Zenoh endpoint to listen on, e.g. tcp/0.0.0.0:7447 (repeatable)",
    rich_help_panel=opt.NETWORK_PANEL)]
Run = Annotated[str, typer.Option(
    "--run", help="run id: roles of one run must share it (a Zenoh key chunk)",
    rich_help_panel=opt.NETWORK_PANEL)]
Timeout = Annotated[float, typer.Option(
    "--timeout", help="longest wait for any one thing (a role, a step's actions), seconds",
    rich_help_panel=opt.NETWORK_PANEL)]
ParentPid = Annotated[int | None, typer.Option("--parent-pid", hidden=True)]
Multicast = Annotated[bool, typer.Option(
    "--multicast/--no-multicast", help="Zenoh multicast scouting (off: explicit endpoints)",
    rich_help_panel=opt.NETWORK_PANEL)]
Concurrency = Annotated[int, typer.Option(
    "--concurrency", help="episodes in flight at once (results identical to sequential)",
    rich_help_panel=opt.RUN_PANEL)]
Clock = Annotated[str, typer.Option(
    "--clock", help="lockstep (results equal bench) | realtime (steps of --step-ms)",
    rich_help_panel=opt.RUN_PANEL)]
Shards = Annotated[str, typer.Option(
    "--shards", help="run the plan as K independent pipelines (each its own roles and hub, "
    "every K-th episode, --concurrency each) to fill more cores; results identical. auto: "
    "one per core for a lockstep run of 1000+ episodes with --no-record, else 1",
    rich_help_panel=opt.RUN_PANEL)]
UpConcurrency = Annotated[str, typer.Option(
    "--concurrency", help="episodes in flight at once per pipeline (results identical to "
    "sequential); auto: 64 for a lockstep run of 1000+ episodes, else 16",
    rich_help_panel=opt.RUN_PANEL)]
#: At most this many pipelines: each is 3 + agents processes, and two already fill 2 cores.
MAX_SHARDS = 16
#: The standalone environment's episodes in flight: up's for a short run
#: (agentcomm.protocol.plan.CONCURRENCY_SHORT, measured faster than 32 on 2 cores for the
#: README's first command; not imported here, to keep `agentcomm --help` quick).
CONCURRENCY = 16
ZenohConfig = Annotated[str | None, typer.Option(
    "--zenoh-config", envvar="AGENTCOMM_ZENOH_CONFIG",
    help="Zenoh config file (JSON5: TLS, auth, access control) merged under agentcomm's "
         "settings; docs/security.md", rich_help_panel=opt.NETWORK_PANEL)]


def _auto_or_count(flag: str, value: str, what: str, most: int | None = None) -> int | None:
    """The value of ``flag`` (``--shards``, ``--concurrency``): a count of at least 1 (and at
    most ``most``), or None for ``auto``; anything else is the user's one-line error."""
    if value.strip().lower() == "auto":
        return None
    try:
        n = int(value)
    except ValueError:
        fail(f"{flag} {value!r}: give auto or {what}")
    if n < 1 or (most is not None and n > most):
        fail(f"{flag} {n} must be " + (f"between 1 and {most}" if most else "at least 1"))
    return n


def usable_cores() -> int:
    """The cores this process may run on (its affinity, as taskset or a container sets it)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        return os.cpu_count() or 1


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
    # --duplicate and --ber run under both clocks: the realtime proxy's per-copy path
    # (Channel.release) hands second instances and flips payload bits as deliver does
    # (tests/net/test_net_realtime_conformance.py).


def _role_config(role, ident, run, listen, connect, parent_pid, timeout, multicast,
                 claims=None, options=None, run_key=None, insecure=False):
    from agentcomm.transport.runtime import RoleConfig
    auth = role_keys(run_key, insecure, role, ident)  # issue 10: exit 2 without either
    return RoleConfig(role=role, ident=ident, run=_check_run(run),
                      endpoints=_endpoints(listen, connect, multicast=multicast),
                      claims=claims or {}, parent_pid=parent_pid, timeout=timeout,
                      options=options or {}, auth=auth)


def _exit(code: int) -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    raise typer.Exit(code)


# ---------------------------------------------------------------------------------------------


@opt.flags(run=opt.UP_DEFAULTS, channel=True)
def up(
    what: opt.RunFlags, channel: opt.ChannelFlags,
    concurrency_arg: UpConcurrency = "auto", clock: Clock = "lockstep",
    shards_arg: Shards = "auto",
    run: Annotated[str | None, typer.Option(
        "--run", help="run id (default: a fresh random one)",
        rich_help_panel=opt.NETWORK_PANEL)] = None,
    listen: Listen = None, connect: Connect = None,
    roles: Annotated[str, typer.Option(
        "--roles", help="roles started here, comma-separated: env,coordinator,agent,proxy",
        rich_help_panel=opt.NETWORK_PANEL)] = "env,coordinator,agent,proxy",
    timeout: Timeout = 30.0,
    zenoh_config: ZenohConfig = None,
    as_json: opt.Json = False,
    record: Annotated[str | None, typer.Option(
        "--record", help="the proxy records the run to this MCAP file",
        show_default="runs/RUN.mcap", rich_help_panel=opt.OUTPUT_PANEL)] = None,
    no_record: Annotated[bool, typer.Option(
        "--no-record", help="do not record the run", rich_help_panel=opt.OUTPUT_PANEL)] = False,
    # recording options (issue 12): agentcomm.cli.record / agentcomm.record.options
    record_topics: rec.RecordTopics = None, record_exclude: rec.RecordExclude = None,
    compression: rec.Compression = "zstd", chunk_size: rec.ChunkSize = None,
    split_size: rec.SplitSize = None, split_duration: rec.SplitDuration = None,
    force: rec.Force = False, live: rec.Live = False, live_port: rec.LivePort = 8765,
    debug: opt.Debug = False,
    run_key: RunKey = None, insecure: Insecure = False,
    strict_timing: Annotated[bool, typer.Option(
        "--strict-timing", help="exit 3 when any realtime episode is flagged: the host, not "
        "the channel, made copies or actions late (docs/networked.md, Timing fidelity)",
        rich_help_panel=opt.OUTPUT_PANEL)] = False,
) -> None:
    """Run episodes with every role as its own process over Zenoh (loopback by default).

    By default 30 episodes per condition, clean and under the impairment
    given, for FullComm against ResilientComm and the no-communication
    floor; recorded to runs/RUN.mcap.
    """
    _zenoh_config(zenoh_config)
    from agentcomm.cli.security import master_key, warn_insecure
    from agentcomm.roles.supervisor import UpOptions, run_up
    from agentcomm.transport.keys import ROLES, new_run_id
    if run_key and insecure:
        fail("--run-key and --insecure exclude each other: choose one")
    master = master_key(run_key)

    _check_clock(clock)
    wanted = tuple(r.strip() for r in roles.split(",") if r.strip())
    bad = [r for r in wanted if r not in ROLES]
    if bad or not wanted:
        fail(f"--roles {roles!r}: choose among {', '.join(ROLES)} (comma-separated)")
    concurrency = _auto_or_count("--concurrency", concurrency_arg,
                                 "a number of episodes in flight (1 or more)")
    if timeout <= 0:
        fail(f"--timeout {timeout} must be positive")
    shards = _auto_or_count("--shards", shards_arg,
                            f"a number of pipelines from 1 to {MAX_SHARDS}", MAX_SHARDS)
    split = (shards or 1) > 1  # asked for several pipelines (auto is decided below)
    if split and (listen or connect or set(wanted) != set(ROLES)):
        fail(f"--shards {shards} starts every role of each pipeline here, on its own loopback "
             "hub: drop --listen/--connect/--roles, or drop --shards")
    _endpoints(listen, connect)  # a bad endpoint is a one-line error here, not in the run
    settings = settings_or_fail(what, channel, debug)
    _check_clock(clock, settings.channel)
    warn_unused_traces(settings)
    if debug:  # the roles log the traceback of an error (agentcomm.roles.node), in the kept logs
        os.environ["AGENTCOMM_DEBUG"] = "1"
    given = ["method"] if "method" in what.given else []
    if not settings.channel.is_clean():
        given.append("channel")
    run = _check_run(run or new_run_id())
    if split and len(f"{run}-{shards - 1}") > 64:
        fail(f"--run {run!r} is too long for --shards {shards}: the pipelines are runs "
             f"{run}-0 .. {run}-{shards - 1}, at most 64 characters each; give a shorter --run")
    if no_record:
        record = None
    elif record is None and "proxy" in wanted:
        record = f"runs/{run}.mcap"  # agentcomm.record.default_path
    if split and live:
        fail(f"--live serves one proxy's recording, and --shards {shards} runs {shards} "
             "proxies: drop --live, or drop --shards")
    if split and record is not None:
        fail(f"--shards {shards} gives each pipeline its own proxy, and a run split over "
             "several recordings is not supported: add --no-record, or drop --shards")
    if record is not None:
        try:
            check_output_file(record, "--record")
        except OutputPathError as exc:
            fail(str(exc))
    if master is None and not insecure and set(wanted) != set(ROLES):
        fail("up --roles with part of the roles shares the run with roles started elsewhere: "
             "give every part the same --run-key DIR/run.key (agentcomm security init DIR)")
    if master is not None and master[1] < settings.n_agents:
        fail(f"--run-key {run_key} has keys for {master[1]} agents, the run has "
             f"{settings.n_agents}: agentcomm security init DIR --agents {settings.n_agents}")
    if insecure:
        warn_insecure(f"run {run}")
    # --- recording (issue 12) ---
    record_opts = rec.record_options(record_topics, record_exclude, compression, chunk_size,
                                     split_size, split_duration, force, live, live_port)
    if live and (record is None or "proxy" not in wanted):
        fail("--live serves what the proxy records: drop --no-record, and start the proxy "
             "here (--roles ...,proxy)")
    if record is not None and "proxy" in wanted:
        rec.refuse_overwrite(record, record_opts)
        if not as_json:
            err.print(f"recording {record} (open it in Foxglove; docs/foxglove.md)")
            if live:
                err.print(f"live view on ws://localhost:{live_port} (Foxglove: Open "
                          "connection)")
    # ---
    from agentcomm.protocol.plan import plan_episodes, why_fewer
    total = len(plan_episodes(settings))
    if shards is None:
        from agentcomm.protocol.plan import auto_shards
        shards = auto_shards(total, usable_cores(), lockstep=clock == "lockstep",
                             recording=record is not None or live,
                             local=not (listen or connect) and set(wanted) == set(ROLES))
        if len(f"{run}-{shards - 1}") > 64:  # a long --run: the user's id, not a split
            shards = 1
    shards = max(1, min(shards, total))  # a pipeline with no episode would only start up
    if concurrency is None:
        from agentcomm.protocol.plan import auto_concurrency
        concurrency = auto_concurrency(total, lockstep=clock == "lockstep")
    opts = UpOptions(settings=settings, run=run, roles=wanted,
                     listen=tuple(listen or ()), connect=tuple(connect or ()),
                     concurrency=concurrency, clock=clock, timeout=timeout,
                     given=tuple(given), record=record, insecure=insecure,
                     master=None if master is None else master[0],
                     record_args=tuple(record_opts.to_args()),
                     control_file=str(control_file(run)),  # agentcomm ctl (issue 13)
                     shards=shards)
    with progress_bar(total, "episodes", quiet=as_json) as bar:
        job = bar.add_task(f"up {opts.run}", total=total)
        try:
            outcome = run_up(opts, progress=lambda n, tot: bar.update(job, completed=n,
                                                                        total=tot))
        except KeyboardInterrupt:  # before the run's own signal handling is in place
            fail("interrupted", 130)
    if outcome.code != 0:
        err.print(f"[bold red]error:[/] {escape(outcome.message)}")
        if outcome.logdir is not None:
            err.print(f"the roles' logs are kept in {outcome.logdir}")
        _exit(outcome.code)
    results = outcome.results
    from agentcomm.protocol.fidelity import summarize, timing_line
    fidelity = summarize(results.episodes)
    ok = not fidelity["flagged_episodes"]
    code = 3 if strict_timing and not ok else 0
    if as_json:
        from agentcomm.bench.results import json_document
        doc = json_document(results, processes=outcome.processes, fidelity=fidelity,
                            fidelity_ok=ok, seconds=results.seconds,
                            pipelines=shards, concurrency=concurrency)
        doc["recording"] = rec.recording_doc(record if "proxy" in wanted else None)
        sys.stdout.write(json.dumps(doc) + "\n")
        _exit(code)
    print_summary(results, title="agentcomm up")
    if record is not None:
        nxt = f"agentcomm analyze {record}   (failure modes, tagged per episode)"
    elif shards > 1:  # a sharded run cannot record (refused above)
        nxt = ("agentcomm up ... without --no-record (one pipeline: a recording is one "
               "file), then agentcomm analyze runs/RUN.mcap")
    else:
        nxt = "agentcomm up ... without --no-record, then agentcomm analyze runs/RUN.mcap"
    explain(results, next_step=nxt, recording=record)
    ran = len(plan_episodes(results.settings))
    rows = "" if ran == len(results.episodes) else (
        f" for {len(results.episodes)} result rows ({why_fewer(results.settings)})")
    pipes = "" if shards == 1 else f" ({shards} pipelines)"
    err.print(f"{ran} episodes through {len(outcome.processes)} processes{pipes}{rows} "
              f"in {results.seconds:.2f} s (run {opts.run}); {timing_line(fidelity, clock)}")
    if record is not None and "proxy" in wanted:
        err.print(f"recorded {rec.recording_doc(record)['files_text']}")
    if code:
        err.print("[bold red]error:[/] --strict-timing: flagged episodes (rows "
                  f"{', '.join(str(f['row']) for f in fidelity['flagged'][:20])}); run on an "
                  "idle host, with a longer --step-ms, or fewer agents/--concurrency")
    _exit(code)


@opt.flags(run=opt.UP_DEFAULTS, channel=True)
def env(
    what: opt.RunFlags, channel: opt.ChannelFlags,
    concurrency: Concurrency = CONCURRENCY, clock: Clock = "lockstep",
    run: Run = "default", listen: Listen = None, connect: Connect = None,
    timeout: Timeout = 30.0, multicast: Multicast = False, parent_pid: ParentPid = None,
    zenoh_config: ZenohConfig = None,
    plan: Annotated[str | None, typer.Option("--plan", hidden=True)] = None,
    as_json: opt.Json = False,
    quiet: Annotated[bool, typer.Option(
        "--quiet", help="print no result table", rich_help_panel=opt.OUTPUT_PANEL)] = False,
    keep_roles: Annotated[bool, typer.Option(
        "--keep-roles", help="do not tell the other roles to exit at the end",
        rich_help_panel=opt.NETWORK_PANEL)] = False,
    debug: opt.Debug = False,
    run_key: RunKey = None, insecure: Insecure = False,
) -> None:
    """The environment role: drives the episodes (world, step clock, scoring)."""
    _zenoh_config(zenoh_config)
    from agentcomm.roles import environment

    _check_clock(clock)
    if plan is not None:
        options = json.loads(plan)
    else:
        settings = settings_or_fail(what, channel, debug)
        _check_clock(clock, settings.channel)
        warn_unused_traces(settings)
        given = (["method"] if "method" in what.given else []) + (
            [] if settings.channel.is_clean() else ["channel"])
        options = {"plan": settings.to_dict(), "concurrency": concurrency, "clock": clock,
                   "given": given}
    options["stop_roles"] = not keep_roles
    config = _role_config("env", "env", run, listen, connect, parent_pid, timeout, multicast,
                          options=options, run_key=run_key, insecure=insecure)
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
    from agentcomm.roles.loop import run
    from agentcomm.transport.runtime import RoleFailure, enable_stack_dumps
    from agentcomm.transport.session import NetError
    enable_stack_dumps()
    profile_dir = os.environ.get("AGENTCOMM_PROFILE")
    try:
        if profile_dir:  # benchmarks/net_speed.py --profile: one cProfile dump per role
            import cProfile
            prof = cProfile.Profile()
            try:
                return prof.runcall(run, coro)
            finally:
                role = os.path.basename(os.path.dirname(os.path.abspath(sys.argv[0])))
                prof.dump_stats(os.path.join(profile_dir, f"{role}-{os.getpid()}.prof"))
        return run(coro)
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


NodeTimeout = Annotated[float | None, typer.Option(
    "--timeout", show_default="30; no limit on the wait for the environment",
    help="longest wait for any one thing (a step's messages), seconds; given, it also bounds "
         "the wait for the environment to appear", rich_help_panel=opt.NETWORK_PANEL)]


def _node_options(timeout: float | None, parent_pid: int | None) -> dict:
    """A standalone node (no ``up`` watching it) given --timeout waits that long for the
    environment; without it, as long as it takes (LAN runs start the environment last)."""
    if timeout is not None and timeout <= 0:
        fail(f"--timeout {timeout} must be positive")
    return {"wait_env": timeout} if timeout is not None and parent_pid is None else {}


def coordinator(
    method: Annotated[str | None, typer.Option(
        "--method", help="insist on this method (default: whatever the env runs)")] = None,
    param: opt.Params = None,
    run: Run = "default", listen: Listen = None, connect: Connect = None,
    timeout: NodeTimeout = None, multicast: Multicast = False, parent_pid: ParentPid = None,
    zenoh_config: ZenohConfig = None,
    run_key: RunKey = None, insecure: Insecure = False,
) -> None:
    """The coordinator role (NAV and SEARCH directives)."""
    _zenoh_config(zenoh_config)
    from agentcomm.roles import node
    from agentcomm.wire import COORDINATOR
    config = _role_config("coordinator", "coordinator", run, listen, connect, parent_pid,
                          timeout or 30.0, multicast, claims=_node_claims(method, param),
                          options=_node_options(timeout, parent_pid), run_key=run_key,
                          insecure=insecure)
    _exit(_run_role(node.run(config, COORDINATOR)))


def agent(
    ident: Annotated[int, typer.Option("--id", help="agent id 0..N-1")],
    method: Annotated[str | None, typer.Option(
        "--method", help="insist on this method (default: whatever the env runs)")] = None,
    param: opt.Params = None,
    run: Run = "default", listen: Listen = None, connect: Connect = None,
    timeout: NodeTimeout = None, multicast: Multicast = False, parent_pid: ParentPid = None,
    zenoh_config: ZenohConfig = None,
    run_key: RunKey = None, insecure: Insecure = False,
) -> None:
    """One agent role."""
    _zenoh_config(zenoh_config)
    from agentcomm.roles import node
    if not 0 <= ident < 250:
        fail(f"--id {ident} is out of range: valid range is 0 to 249")
    config = _role_config("agent", str(ident), run, listen, connect, parent_pid,
                          timeout or 30.0, multicast, claims=_node_claims(method, param),
                          options=_node_options(timeout, parent_pid), run_key=run_key,
                          insecure=insecure)
    _exit(_run_role(node.run(config, ident)))


@opt.flags(channel=True)
def proxy(
    channel: opt.ChannelFlags,
    run: Run = "default", listen: Listen = None, connect: Connect = None,
    timeout: Timeout = 30.0, multicast: Multicast = False, parent_pid: ParentPid = None,
    zenoh_config: ZenohConfig = None,
    record: Annotated[str | None, typer.Option(
        "--record", help="record to this MCAP file (agentcomm.record)",
        rich_help_panel=opt.OUTPUT_PANEL)] = None,
    observer: Annotated[str | None, typer.Option(
        "--observer", help="package.module:factory returning a ProxyObserver")] = None,
    run_key: RunKey = None, insecure: Insecure = False,
    # recording options (issue 12): agentcomm.cli.record / agentcomm.record.options
    record_topics: rec.RecordTopics = None, record_exclude: rec.RecordExclude = None,
    compression: rec.Compression = "zstd", chunk_size: rec.ChunkSize = None,
    split_size: rec.SplitSize = None, split_duration: rec.SplitDuration = None,
    force: rec.Force = False, live: rec.Live = False, live_port: rec.LivePort = 8765,
) -> None:
    """The channel proxy role: impairs every copy on the wire (and records)."""
    _zenoh_config(zenoh_config)
    from agentcomm.protocol.hooks import load_observer
    from agentcomm.roles import proxy as proxy_mod
    record_opts = rec.record_options(record_topics, record_exclude, compression, chunk_size,
                                     split_size, split_duration, force, live, live_port)
    if live and record is None:
        fail("--live serves what the proxy records: give --record PATH too")
    try:
        settings = channel.settings()
        if record is not None:
            check_output_file(record, "--record")
        if record is not None and observer is None:  # the recorder, with its options
            from agentcomm.record import make_proxy_observer
            obs = make_proxy_observer(run=run, path=record, options=record_opts)
        else:
            obs = load_observer(observer, record, run)
    except (SettingsError, ValueError, TypeError, OutputPathError) as exc:
        fail(str(exc))
    claims = {} if settings.is_clean() else {"channel": settings.to_dict()}
    config = _role_config("proxy", "proxy", run, listen, connect, parent_pid, timeout,
                          multicast, claims=claims, run_key=run_key, insecure=insecure)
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
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False,
                      context_settings={"help_option_names": ["-h", "--help"]})
    app.command()(command)
    return app
