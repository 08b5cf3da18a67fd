"""``agentcomm info | inspect | replay | analyze | recover``: the recording commands.

Registered on the main typer app by :func:`register` (:mod:`agentcomm.cli.main`).
Every problem with the file or the options is reported on stderr with the fix, exit status 2.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from agentcomm.cli.output import err, fail, out
from agentcomm.paths import OutputPathError, check_output_file
from agentcomm.record import schemas as S

# The reader (mcap) loads in the commands that read: `up` and every role import this module.
if TYPE_CHECKING:
    from agentcomm.record.reader import Recording, ScanStatus

File = Annotated[Path, typer.Argument(help="an agentcomm .mcap recording", show_default=False)]

# --- recording options (the flags of `up` and `proxy`; agentcomm.record.options) ----------------
RecordTopics = Annotated[list[str] | None, typer.Option(
    "--record-topics", help="record only topics matching this glob (repeatable), e.g. "
                            "'/agentcomm/channel/*'; default every topic")]
RecordExclude = Annotated[list[str] | None, typer.Option(
    "--record-exclude", help="leave out topics matching this glob (repeatable), e.g. "
                             "/agentcomm/scene or '/agentcomm/wire/*'")]
Compression = Annotated[str, typer.Option(
    "--compression", help="chunk compression: zstd | lz4 | none")]
ChunkSize = Annotated[str | None, typer.Option(
    "--chunk-size", help="chunk size before compression, e.g. 4MiB (default 1MiB)")]
SplitSize = Annotated[str | None, typer.Option(
    "--split-size", help="start a new file NAME.NNNN.mcap past this size, e.g. 100MiB")]
SplitDuration = Annotated[float | None, typer.Option(
    "--split-duration", help="start a new file NAME.NNNN.mcap every SECONDS of recording")]
Force = Annotated[bool, typer.Option(
    "--force", help="overwrite an existing recording at the --record path")]
Live = Annotated[bool, typer.Option(
    "--live", help="also serve the recording live over Foxglove's WebSocket protocol "
                   "(ws://localhost:8765; needs pip install -e '.[live]'); docs/foxglove.md")]
LivePort = Annotated[int, typer.Option(
    "--live-port", help="--live: the WebSocket port (0: any free one)")]


def record_options(topics, exclude, compression, chunk_size, split_size, split_duration,
                   force, live=False, live_port=8765):
    """RecordOptions from the flags, or a one-line error naming the fix (exit 2)."""
    from agentcomm.record.options import RecordOptionError, options

    if live_port != 8765 and not live:
        fail("--live-port applies to --live; add --live")
    live = live_port if live else None
    if live is not None:
        from agentcomm.record.live import LiveError, check_available
        try:
            check_available()
        except LiveError as exc:
            fail(str(exc))
    try:
        return options(topics, exclude, compression, chunk_size, split_size, split_duration,
                       force, live)
    except RecordOptionError as exc:
        fail(str(exc))


def recording_doc(path: str | None) -> dict[str, Any] | None:
    """Where a run was recorded, for `up --json` (every file of a split set)."""
    from agentcomm.record.options import parts_of

    if path is None:
        return None
    files = [str(p) for p in parts_of(Path(path)) if p.exists()]
    return {"path": path, "files": files,
            "files_text": path if files == [path] else (
                f"{path} as {len(files)} files, {Path(files[0]).name} to {Path(files[-1]).name}"
                if files else f"{path} (no file written)")}


def refuse_overwrite(path: str | None, opts) -> None:
    """Exit 2 if recording to ``path`` would overwrite a file and --force was not given."""
    from agentcomm.record.options import existing

    if path is None or opts.force:
        return
    taken = existing(Path(path))
    if taken:
        fail(f"{taken[0]} exists: give --force to overwrite it, or another --record PATH")
Json = Annotated[bool, typer.Option("--json", help="print one JSON document on stdout, only")]


def _warn_unfinished(path: Path, status: ScanStatus) -> None:
    if status.stopped is None:
        return
    what = ("unfinished" if not status.lost and not status.integrity.footer else "damaged")
    err.print("[bold yellow]warning:[/] " + escape(
        f"{path} is {what}: {status.state}. Read {status.chunks} intact chunks, "
        f"{status.messages} messages. Run `agentcomm recover {path}` to rewrite it as a "
        "valid, indexed file."))


def _load(path: Path, *, wire: bool = False, quiet: bool = False) -> Recording:
    from agentcomm.record.reader import Recording, RecordingError
    try:
        rec = Recording.load(path, wire=wire)
    except RecordingError as exc:
        fail(str(exc))
    if not (rec.run or {}).get("versions") and not any(
            t.startswith("/agentcomm/") for t in rec.topic_counts):
        fail(f"{path} was not recorded by agentcomm (no agentcomm run metadata, no "
             "/agentcomm/ topics); open it with Foxglove or `mcap info` instead")
    if not quiet:
        _warn_unfinished(path, rec.status)
    if not rec.episodes and not rec.status.messages:
        fail(f"{path} holds no messages (nothing was recorded before it ended); "
              "nothing to do")
    return rec


# --- info ---------------------------------------------------------------------------------------

def info(path: File, as_json: Json = False) -> None:
    """Summarise a recording (like `ros2 bag info`).

    Duration, start and end, messages per channel, per link the copies sent, delivered and
    dropped by reason, delay percentiles, settings, and every episode with its results.
    A bridge recording: its rule groups and, per key, samples delivered, delayed and dropped,
    delays intended and measured, and the samples forwarded late.
    """
    # --- bridge recordings (issue 18): their own per-key summary ---
    from agentcomm.record.bridge import is_bridge_recording
    from agentcomm.record.stats import summary
    if is_bridge_recording(path):
        from agentcomm.cli.bridge import info as bridge_info
        return bridge_info(path, as_json)
    # --- end bridge recordings ---
    rec = _load(path, quiet=as_json)
    doc = summary(rec)
    from agentcomm.record.rejections import recorded_rejections
    doc["rejections"] = recorded_rejections(path, doc["channels"])  # per role, by kind
    if as_json:
        if not rec.status.finished:
            _warn_unfinished(path, rec.status)
        sys.stdout.write(json.dumps(doc) + "\n")
        return
    run = doc["run"]
    head = Table.grid(padding=(0, 2))
    head.add_column(style="bold")
    head.add_column()
    head.add_row("File", f"{doc['file']} ({doc['size_bytes']:,} bytes)")
    head.add_row("State", escape(doc["state"]) if doc["stopped"] is None
                 else f"[yellow]{escape(doc['state'])}[/] - run agentcomm recover")
    head.add_row("Recorded by", f"agentcomm {run.get('versions', {}).get('agentcomm', '?')}, "
                 f"{run.get('mode', '?')} run {run.get('run', '')}".rstrip())
    head.add_row("Duration", f"{doc['duration_s']:.3f} s"
                 + (" (emulated time)" if run.get("mode") == "in-process" else ""))
    head.add_row("Start", str(doc["start"]))
    head.add_row("End", str(doc["end"]))
    unpacked = sum(doc.get("channels", {}).values())
    head.add_row("Messages", f"{doc['messages']:,} in {doc['chunks']} chunks" + (
        f" ({unpacked:,} with the wire frames unpacked)"  # formats 3 and 4 (issue 11)
        if unpacked > doc["messages"] else ""))
    head.add_row("Episodes", f"{len(doc['episodes'])} in {len(doc['conditions'])} conditions")
    fid = doc["fidelity"]
    if fid["episodes"]:  # a realtime run: was the emulator on time? (issue 11)
        head.add_row("Timing", "ok" if not fid["flagged"] else
                     f"[yellow]{fid['flagged']} of {fid['episodes']} episodes flagged[/] "
                     f"({fid['late_copies']} late copies)" + f", max lateness "
                     f"{fid['max_lateness_ms']:.1f} ms")
    out.print(head)

    t = Table(title="conditions (settings)")
    for c in ("task", "method", "channel", "episodes", "finished", "mean performance"):
        t.add_column(c, justify="left" if c in ("task", "method", "channel") else "right")
    for c in doc["conditions"]:
        eps = [e for e in doc["episodes"] if (e["task"], e["method"], e["condition"])
               == (c["task"], c["method"], c["condition"])]
        perf = [e["scores"]["performance"] for e in eps
                if isinstance(e["scores"].get("performance"), (int, float))]
        t.add_row(str(c["task"]), str(c["method"]), c["condition"], str(c["episodes"]),
                  str(sum(e["finished"] for e in eps)),
                  f"{sum(perf) / len(perf):.1f}" if perf else "")
    out.print(t)

    t = Table(title="channels")
    t.add_column("topic")
    t.add_column("messages", justify="right")
    for topic, n in doc["channels"].items():
        t.add_row(topic, f"{n:,}")
    out.print(t)

    t = Table(title="links (copies; delay in steps)")
    # Drops of the optional channel models (docs/channel-models.md) get a column only when a
    # link has some, so the usual table keeps its width.
    extra = [(r, title) for r, title in (("queue", "queue"), ("corrupt", "bit errors"))
             if any(s.get(f"dropped_{r}", 0) for s in doc["links"].values())]
    for c in ("link", "sent", "delivered", "stale", "loss", "bandwidth", "budget",
              *(title for _, title in extra), "truncated", "superseded", "corrupted",
              "delay p50", "p90", "p99", "max"):
        t.add_column(c, justify="left" if c == "link" else "right")
    for name, s in doc["links"].items():
        d = s["delay_steps"]
        t.add_row(name, str(s["sent"]), str(s["delivered"]), str(s["stale"]),
                  str(s["dropped_loss"]), str(s["dropped_bandwidth"]), str(s["dropped_budget"]),
                  *(str(s[f"dropped_{r}"]) for r, _ in extra),
                  str(s["truncated"]), str(s["discarded"]), str(s["corrupted"]),
                  *(f"{d[k]:g}" if d else "" for k in ("p50", "p90", "p99", "max")))
    out.print(t)

    t = Table(title="episodes")
    score_keys = sorted({k for e in doc["episodes"] for k, v in e["scores"].items()
                         if isinstance(v, (int, float))},
                        key=lambda k: (k != "performance", k))
    for c in ("episode", "seed", "task", "method", "condition", "steps", *score_keys):
        t.add_column(c, justify="right" if c in ("episode", "seed", "steps", *score_keys)
                     else "left")
    for e in doc["episodes"]:
        scores = [f"{e['scores'][k]:.1f}" if isinstance(e["scores"].get(k), (int, float))
                  else "" for k in score_keys]
        if not e["finished"]:
            scores = [s or "[yellow]unfinished[/]" for s in scores]
        t.add_row(str(e["episode"]), str(e["seed"]), str(e["task"]), str(e["method"]),
                  e["condition"], str(e["steps"]), *scores)
    out.print(t)
    if doc["rejections"]:
        t = Table(title="rejected messages (hostile or malformed input, by role and kind)")
        for c in ("role", "total", "final", "by kind"):
            t.add_column(c, justify="right" if c == "total" else "left")
        for who, r in doc["rejections"].items():
            # Without its final report a role's counts stop at its last periodic one.
            kinds = sorted(r["counts"].items(), key=lambda kv: -kv[1])
            t.add_row(who, str(r["total"]), "yes" if r.get("final") else "[yellow]no[/]",
                      escape(", ".join(f"{k} {n}" for k, n in kinds)))
        out.print(t)


# --- inspect ------------------------------------------------------------------------------------

_TOPICS = {S.TOPIC_TX: "tx", S.TOPIC_RX: "rx", S.TOPIC_TRUTH: "truth",
           S.TOPIC_EPISODE_START: "start", S.TOPIC_EPISODE_END: "end"}
_INSPECT_EVENTS = S.EVENTS + ("loss", "bandwidth", "budget")


def _matches(kind: str, obj: dict[str, Any], event: set[str] | None) -> bool:
    if event is None:
        return kind in ("tx", "rx")
    if kind in ("start", "end", "truth"):
        return kind in event
    names = {obj.get("event"), *obj.get("flags", ())}
    if kind == "tx" and obj.get("event") == "dropped":
        names.add(obj.get("reason"))
    return bool(names & event)


def _detail(kind: str, o: dict[str, Any]) -> str:
    if kind == "tx":
        if o["event"] == "dropped":
            return f"{o['reason']} ({o['n']} x {o['bits']} bits)"
        return (f"kept {o['kept']}/{o['n']} x {o['bits']} bits, arrives step {o['arrival']}"
                f" (+{o['delay']})")
    if kind == "rx":
        if o["event"] == "discarded":
            return f"{o['arrived']} arrived, all discarded"
        s = f"sent step {o['send_step']} (age {o['age']}), kept {o['kept']}"
        if o.get("discarded"):
            s += f", {o['discarded']} superseded"
        if o.get("corrupted"):
            s += f", {o['corrupted']} elements corrupted"
        return s
    if kind == "end":
        return json.dumps(o.get("scores", {}))
    if kind == "start":
        ch = o.get("channel", {})
        return f"seed {o.get('seed')} {json.dumps(ch)}"
    return ", ".join(f"{k}={v}" for k, v in o.items() if k not in ("episode", "step"))[:120]


def inspect(
    path: File,
    episode: Annotated[list[int] | None, typer.Option(
        "--episode", help="only this episode (repeatable)")] = None,
    link: Annotated[list[str] | None, typer.Option(
        "--link", help="only this link SENDER:RECEIVER, e.g. coordinator:agent2 (repeatable)"
    )] = None,
    event: Annotated[list[str] | None, typer.Option(
        "--event", help="sent | dropped | loss | bandwidth | budget | truncated | delayed | "
                        "delivered | stale | discarded | superseded | corrupted | start | end "
                        "| truth (repeatable; default: every channel event)")] = None,
    start: Annotated[int | None, typer.Option("--start", help="first step (inclusive)")] = None,
    end: Annotated[int | None, typer.Option("--end", help="last step (inclusive)")] = None,
    fmt: Annotated[str, typer.Option("--format", help="table | ndjson")] = "table",
    limit: Annotated[int | None, typer.Option("--limit", help="at most N rows")] = None,
    key: Annotated[list[str] | None, typer.Option(
        "--key", help="bridge recordings: only keys in this key expression, e.g. 'robot1/**' "
                      "(repeatable)")] = None,
) -> None:
    """List recorded events: copies sent, drops and their reason, deliveries, stale repeats.

    Filter by episode, link, event and step range; --format ndjson for one JSON per line.
    A bridge recording lists its samples (filter by --key, --event: delivered, delayed,
    dropped, loss, queue, blocked, unsent, late).
    """
    from agentcomm.record.reader import RecordingError, ScanStatus, messages
    if fmt not in ("table", "ndjson"):
        fail(f"--format {fmt!r}: choose table or ndjson")
    if limit is not None and limit < 1:
        fail(f"--limit {limit} must be at least 1 (omit it for every row)")
    # --- bridge recordings (issue 18): samples per key, not episodes and links ---
    from agentcomm.record.bridge import is_bridge_recording
    if is_bridge_recording(path):
        used = [f for f, v in (("--episode", episode), ("--link", link), ("--start", start),
                               ("--end", end)) if v]
        if used:
            fail(f"{', '.join(used)}: a bridge recording has no episodes, links or steps; "
                 "filter it with --key KEYEXPR and --event")
        from agentcomm.cli.bridge import inspect as bridge_inspect
        return bridge_inspect(path, key, event, fmt, limit)
    if key:
        fail("--key applies to bridge recordings; filter this one with --link")
    # --- end bridge recordings ---
    try:
        links = {S.normalise_link(x) for x in link} if link else None
    except ValueError as exc:
        fail(str(exc))
    events = None
    if event:
        bad = [e for e in event if e not in _INSPECT_EVENTS]
        if bad:
            fail(f"unknown --event {', '.join(bad)}; choose from {', '.join(_INSPECT_EVENTS)}")
        events = set(event)
    if start is not None and end is not None and end < start:
        fail(f"--end {end} is before --start {start}")
    episodes = set(episode) if episode else None
    status = ScanStatus()
    rows: list[tuple[str, dict[str, Any]]] = []
    seen_links: set[str] = set()
    cut = False
    shown = 0
    try:
        for m in messages(path, set(_TOPICS), status=status):
            kind = _TOPICS[m.topic]
            o = m.json()
            if "link" in o:
                seen_links.add(o["link"])
            if episodes is not None and o.get("episode") not in episodes:
                continue
            if links is not None and o.get("link") not in links:
                continue
            st = o.get("step")
            if st is not None and kind in ("tx", "rx", "truth") and (
                    (start is not None and st < start) or (end is not None and st > end)):
                continue
            if not _matches(kind, o, events):
                continue
            if fmt == "ndjson":
                sys.stdout.write(json.dumps({"topic": m.topic, "log_time": m.log_time, **o})
                                 + "\n")
            else:
                rows.append((kind, o))
            shown += 1
            if limit is not None and shown >= limit:
                cut = True
                break
    except RecordingError as exc:
        fail(str(exc))
    if not cut:
        _warn_unfinished(path, status)
    if links is not None and not links & seen_links and seen_links:
        err.print(f"[yellow]note:[/] no link {', '.join(sorted(links))} in this recording; "
                  f"links are {', '.join(sorted(seen_links))}")
    if fmt == "ndjson":
        return
    t = Table(title=f"{path.name}: {len(rows)} events")
    for c in ("episode", "step", "topic", "link", "copy", "event", "detail"):
        t.add_column(c, justify="right" if c in ("episode", "step", "copy") else "left")
    for kind, o in rows:
        ev = o.get("event", kind)
        flags = [f for f in o.get("flags", ()) if f]
        cells = (str(o.get("episode", "")), "" if o.get("step") is None else str(o["step"]),
                 kind, o.get("link", ""), "" if o.get("copy", -1) < 0 else str(o["copy"]),
                 ev + (f" ({','.join(flags)})" if flags else ""), _detail(kind, o))
        t.add_row(*(escape(c) for c in cells))
    out.print(t)


# --- replay -------------------------------------------------------------------------------------

def _params(items: list[str] | None) -> dict[str, Any]:
    from agentcomm.cli.options import _value

    out_: dict[str, Any] = {}
    for item in items or []:
        k, eq, v = item.partition("=")
        if not eq or not k:
            fail(f"--param {item!r} must look like KEY=VALUE, e.g. lambda=0.5")
        out_[k] = _value(v)
    return out_


def replay(
    path: File,
    method: Annotated[str | None, typer.Option(
        "--method", help="run this method instead against the recorded channel realization"
    )] = None,
    param: Annotated[list[str] | None, typer.Option(
        "--param", help="parameter of --method, KEY=VALUE (repeatable)")] = None,
    episode: Annotated[list[int] | None, typer.Option(
        "--episode", help="only this episode (repeatable)")] = None,
    play: Annotated[bool, typer.Option(
        "--play", help="re-publish the recorded deliveries on Zenoh with recorded timing")] = False,
    rate: Annotated[float, typer.Option("--rate", help="--play speed factor (0.5 = half)")] = 1.0,
    loop: Annotated[bool, typer.Option("--loop", help="--play again and again")] = False,
    start_offset: Annotated[float, typer.Option(
        "--start-offset", help="--play: skip the first SECONDS of the recording")] = 0.0,
    run: Annotated[str | None, typer.Option(
        "--run", help="--play: run namespace to publish under (default: the recorded one)")] = None,
    connect: Annotated[list[str] | None, typer.Option(
        "--connect", help="--play: Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447")] = None,
    listen: Annotated[list[str] | None, typer.Option(
        "--listen", help="--play: Zenoh endpoint to listen on")] = None,
    as_json: Json = False,
) -> None:
    """Re-run recorded episodes against the recorded channel decisions.

    By default checks that every outcome equals the recorded one (exit 1 if any differs).
    --method runs another method against the same channel realization (copies the log lacks
    are drawn from the seed) and prints both results; --play re-publishes the recorded
    deliveries on Zenoh with recorded timing.
    """
    if play:
        if method or param or episode or as_json:
            fail("--play re-publishes the recorded deliveries as they were: --method, "
                  "--param, --episode and --json do not apply to it")
        _play(path, rate, loop, start_offset, run, connect, listen)
        return
    if rate != 1.0 or loop or start_offset or run or connect or listen:
        fail("--rate, --loop, --start-offset, --run, --connect and --listen apply to --play "
              "only; add --play")
    from agentcomm.record.replay import ReplayError
    from agentcomm.record.replay import replay as do_replay

    params = _params(param)
    if params and method is None:
        fail("--param needs --method (the recorded method runs with its recorded parameters)")
    if method is not None:  # a bad name or parameter is one error, not one per episode
        from agentcomm.methods import make_method
        try:
            make_method(method, **params)
        except (ValueError, TypeError) as exc:
            fail(str(exc))
    rec = _load(path, quiet=as_json)
    if method is None:
        _check_all(path, rec, set(episode) if episode else None, as_json)
        return
    try:
        result = do_replay(rec, method, params, episodes=set(episode) if episode else None)
    except (ReplayError, ValueError, TypeError) as exc:
        fail(str(exc))
    for eid, why in result.skipped.items():
        err.print(f"[yellow]skipped episode {eid}:[/] {why}")
    if not result.outcomes:
        fail("no episode could be replayed" + (f" (episodes {sorted(episode)} not in the file)"
                                                if episode else ""))
    unchecked = [o for o in result.outcomes if o.recorded is None]
    if as_json:
        doc = {"file": str(path), "method": method, "episodes": [
            {"episode": o.episode, "seed": o.seed, "condition": o.condition,
             "recorded_method": o.recorded_method, "method": o.method,
             "recorded": o.recorded, "replayed": o.replayed, "match": o.match}
            for o in result.outcomes],
            "mismatches": len(result.mismatches), "unchecked": len(unchecked)}
        sys.stdout.write(json.dumps(doc) + "\n")
    else:
        other = method is not None
        t = Table(title=f"replay of {path.name}" + (f": {result.outcomes[0].recorded_method} "
                                                     f"(recorded) vs {method}" if other else ""))
        for c in ("episode", "seed", "condition",
                  f"{result.outcomes[0].recorded_method} recorded",
                  f"{method} replayed" if other else "replayed",
                  "difference" if other else "match"):
            t.add_column(c, justify="left" if c == "condition" else "right")
        for o in result.outcomes:
            r = o.recorded.get("performance") if o.recorded else None
            p = o.replayed["performance"]
            last = (f"{p - r:+.1f}" if r is not None else "") if other else (
                "[green]yes[/]" if o.match else "[red]NO[/]" if o.match is False
                else "[yellow]no result recorded[/]")
            t.add_row(str(o.episode), str(o.seed), o.condition,
                      "" if r is None else f"{r:.1f}", f"{p:.1f}", last)
        if other and result.outcomes:
            rs = [o.recorded["performance"] for o in result.outcomes if o.recorded]
            ps = [o.replayed["performance"] for o in result.outcomes]
            t.add_row("mean", "", "", f"{sum(rs) / len(rs):.1f}" if rs else "",
                      f"{sum(ps) / len(ps):.1f}",
                      f"{sum(ps) / len(ps) - sum(rs) / len(rs):+.1f}" if rs else "",
                      style="bold")
        out.print(t)
        n_log = sum(g.from_log for g in result.groups)
        err.print(f"{len(result.outcomes)} episodes replayed; {n_log:,} copy decisions read "
                  "from the log" + (", the rest drawn from the seeds" if other else ""))
    if unchecked and method is None:
        err.print(f"[yellow]warning:[/] {len(unchecked)} episodes have no recorded result, so "
                  "their outcome could not be checked")
    if result.mismatches:
        err.print(f"[bold red]{len(result.mismatches)} episodes differ from the recording[/]: "
                  + ", ".join(str(o.episode) for o in result.mismatches))
        raise typer.Exit(1)


def _check_all(path: Path, rec: Recording, episodes: set[int] | None, as_json: bool) -> None:
    """Default replay: every record of every episode compared (agentcomm.record.verify)."""
    from agentcomm.record.replay import ReplayError
    from agentcomm.record.verify import verify

    try:
        result = verify(rec, episodes)
    except (ReplayError, ValueError, TypeError) as exc:
        fail(str(exc))
    for eid, why in result.skipped.items():
        err.print(f"[yellow]skipped episode {eid}:[/] {escape(why)}")
    if not result.checks:
        fail("no episode could be replayed" + (f" (episodes {sorted(episodes)} not in the file)"
                                                if episodes else ""))
    unchecked = [c for c in result.checks if c.recorded_scores is None]
    first = result.first()
    if as_json:
        doc = {"file": str(path), "method": None, "episodes": [
            {"episode": c.episode, "seed": c.seed, "condition": c.condition,
             "recorded_method": c.method, "method": c.method, "mode": c.mode,
             "recorded": c.recorded_scores, "replayed": c.replayed_scores,
             "compared": c.compared, "differences": len(c.differences),
             "first_difference": c.first(), "timing_flagged": c.timing_flagged,
             "match": c.ok if c.recorded_scores is not None or c.differences else None}
            for c in result.checks],
            "mismatches": len(result.failed), "unchecked": len(unchecked),
            "first_difference": first}
        sys.stdout.write(json.dumps(doc) + "\n")
    else:
        t = Table(title=f"replay of {path.name}: every record compared")
        for c in ("episode", "seed", "condition", "records compared", "recorded", "replayed",
                  "match"):
            t.add_column(c, justify="left" if c == "condition" else "right")
        for c in result.checks:
            r = (c.recorded_scores or {}).get("performance")
            n = sum(c.compared.values())
            mark = ("[green]yes[/]" if c.ok and c.recorded_scores is not None else
                    "[red]NO[/]" if not c.ok else "[yellow]records yes, no result[/]")
            t.add_row(str(c.episode), str(c.seed), c.condition,
                      f"{n:,}" + ("" if c.mode == "seeded" else " (realtime: tx only)"),
                      "" if r is None else f"{r:.1f}",
                      f"{c.replayed_scores.get('performance', float('nan')):.1f}", mark)
        out.print(t)
        total = sum(sum(c.compared.values()) for c in result.checks)
        err.print(f"{len(result.checks)} episodes replayed, {total:,} records compared "
                  "(copy decisions, deliveries, stale repeats, corruption, truth, decisions) "
                  "and their scores")
    if unchecked:
        err.print(f"[yellow]warning:[/] {len(unchecked)} episodes have no recorded result, so "
                  "their scores could not be checked")
    if first is not None:
        err.print(f"[bold red]{len(result.failed)} episodes differ from the recording[/]: "
                  + ", ".join(str(c.episode) for c in result.failed))
        err.print("[bold red]first record that disagrees:[/] " + escape(first))
        host = [c.episode for c in result.failed if c.host_changed]
        if host:
            err.print(f"{len(host)} of them ({', '.join(map(str, host))}) differ only in "
                      "their scores and were flagged by the run for timing (late copies or "
                      "actions: the host, not the channel, changed them), which no replay "
                      "reproduces; for exact replays use --clock lockstep, or a realtime run "
                      "with fewer episodes at once (--concurrency) or a longer --step-ms")
        raise typer.Exit(1)


def _play(path: Path, rate: float, loop: bool, start_offset: float, run: str | None,
          connect: list[str] | None, listen: list[str] | None) -> None:
    from agentcomm.record.play import PlayError, play
    from agentcomm.record.reader import RecordingError

    if rate <= 0:
        fail(f"--rate {rate} must be > 0")
    if start_offset < 0:
        fail(f"--start-offset {start_offset} must be >= 0")
    try:
        n = play(path, rate=rate, loop=loop, start_offset=start_offset, run=run,
                 connect=connect, listen=listen,
                 progress=lambda msg: err.print(msg))
    except (PlayError, RecordingError) as exc:
        fail(str(exc))
    except KeyboardInterrupt:
        raise typer.Exit(130) from None
    err.print(f"published {n:,} deliveries")


# --- analyze ------------------------------------------------------------------------------------

def analyze(
    path: File,
    tags_out: Annotated[Path | None, typer.Option(
        "--out", help="tags file (default FILE.tags.mcap)")] = None,
    no_tags_file: Annotated[bool, typer.Option(
        "--no-tags-file", help="do not write the tags file")] = False,
    show: Annotated[bool, typer.Option("--list", help="also list every tag")] = False,
    plot: Annotated[bool, typer.Option(
        "--plot", help="write a timeline PNG per episode (links, progress, tags) and its scene")
    ] = False,
    plot_dir: Annotated[Path | None, typer.Option(
        "--plot-dir", help="where --plot writes (default FILE.plots/)")] = None,
    plot_episode: Annotated[list[int] | None, typer.Option(
        "--plot-episode", help="--plot only this episode (repeatable)")] = None,
    as_json: Json = False,
) -> None:
    """Tag failure modes (waypoint loss, stale chase, ...) and count them per condition.

    Each tag: episode, agent, first and last step, kind, evidence (docs/recording.md). The
    tags are written to FILE.tags.mcap as foxglove.Event and foxglove.Log messages (and with
    --json). --plot draws each episode's timeline: one row per link (delivered, late, dropped,
    stale, ...), per-agent progress, the tags as spans.  A bridge recording (agentcomm bridge
    --record) has no tags: per key drops, drop runs, delays and forwarding lateness, and
    --plot writes one timeline with a row per key (docs/bridge.md).
    """
    if (plot_dir or plot_episode) and not plot:
        fail("--plot-dir and --plot-episode apply to --plot; add --plot")
    # --- bridge recordings (issue 18): per-key analysis, no failure tags ---
    from agentcomm.record.bridge import is_bridge_recording
    if is_bridge_recording(path):
        used = [f for f, v in (("--out", tags_out), ("--list", show),
                               ("--plot-episode", plot_episode)) if v]
        if used:
            fail(f"{', '.join(used)}: a bridge recording has no episodes and no failure "
                 "tags; drop it (analyze prints per-key drops, delays and timing)")
        from agentcomm.cli.bridge import analyze as bridge_analyze
        return bridge_analyze(path, plot, plot_dir, as_json)
    # --- end bridge recordings ---
    from agentcomm.record.analyze import analyze as do_analyze
    from agentcomm.record.analyze import tags_path, write_tags
    from agentcomm.record.replay import ReplayError

    target = None if no_tags_file else (tags_out or tags_path(path))
    if target is not None:  # before the analysis: a read-only place fails now, not at the end
        try:
            check_output_file(target, "tags file (--out)")
        except OutputPathError as exc:
            fail(f"{exc}; or pass --no-tags-file")
    rec = _load(path, quiet=as_json)
    try:
        result = do_analyze(rec)
    except (ReplayError, ValueError) as exc:
        fail(str(exc))
    for eid, why in result.skipped.items():
        err.print(f"[yellow]skipped episode {eid}:[/] {why}")
    analysed = sorted({e for e in rec.episodes if e not in result.skipped})
    replayed = [e for e in analysed if e not in set(result.recorded)]
    if not as_json:  # issue 12: say where the agents' decisions came from
        err.print(_decision_sources(len(result.recorded), replayed))
    if result.disagreement:
        err.print("[bold yellow]warning:[/] the recording disagrees with a replay of its "
                  "episodes (edited or damaged?): " + escape(result.disagreement)
                  + "; the tags describe the replay, check with `agentcomm replay`")
    elif result.truth_mismatches:
        err.print("[bold yellow]warning:[/] recorded ground truth differs from the replay at "
                  + ", ".join(result.truth_mismatches[:5])
                  + ": the tags use the replay's positions and progress (and its decisions "
                  "where none are recorded), check with `agentcomm replay`")
    written = write_problem = None
    if target is not None:
        try:
            written = write_tags(rec, result, target)
        except OSError as exc:  # the tags are still printed below
            write_problem = f"could not write the tags file {target}: {exc}"
    plots: list[Path] = []
    if plot:
        from agentcomm.record.timeline import plot_all
        from agentcomm.record.timeline import plot_dir as default_plot_dir

        pdir = plot_dir or default_plot_dir(path)
        wanted = set(plot_episode) if plot_episode else None
        if wanted and not wanted & set(rec.episodes):
            fail(f"--plot-episode {sorted(wanted)}: no such episode; the file has "
                 f"{min(rec.episodes)} to {max(rec.episodes)}")
        try:
            plots = plot_all(rec, result.tags, pdir, wanted)
        except OSError as exc:
            fail(f"cannot write plots to {pdir}: {exc}")
    if as_json:
        doc = {"file": str(path), "tags_file": str(written) if written else None,
               "plots": [str(p) for p in plots],
               "decisions": {"recorded": result.recorded, "replay": replayed},
               "tags": [t.as_dict() for t in result.tags],
               "frequencies": [{**f.__dict__, "fraction": f.fraction}
                               for f in result.frequencies]}
        sys.stdout.write(json.dumps(doc) + "\n")
        if write_problem:
            fail(write_problem, 1)
        return
    t = Table(title=f"failure modes in {path.name}")
    for c in ("task", "method", "condition", "kind", "episodes", "tags", "episodes tagged",
              "tags/episode"):
        t.add_column(c, justify="right" if c in ("episodes", "tags", "episodes tagged",
                                                 "tags/episode") else "left")
    for f in result.frequencies:
        t.add_row(f.task, f.method, f.condition, f.kind, str(f.episodes), str(f.tags),
                  f"{f.episodes_tagged} ({100 * f.fraction:.0f} %)",
                  f"{f.tags / f.episodes:.2f}" if f.episodes else "")
    out.print(t)
    if show:
        t = Table(title="tags")
        for c in ("episode", "agent", "first", "last", "kind", "evidence"):
            t.add_column(c, justify="right" if c in ("episode", "agent", "first", "last")
                         else "left")
        for g in result.tags:
            t.add_row(str(g.episode), "team" if g.agent < 0 else str(g.agent),
                      str(g.first_step), str(g.last_step), g.kind,
                      ", ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                                for k, v in g.evidence.items()))
        out.print(t)
    if written:
        err.print(f"wrote {written} ({len(result.tags)} tags as foxglove.Event and "
                  "foxglove.Log)")
    if plots:
        err.print(f"wrote {len(plots)} plots to {plots[0].parent}/ (a timeline and a scene "
                  "per episode)")
    if write_problem:
        fail(f"{write_problem}; the results are printed above", 1)


def _decision_sources(recorded: int, replayed: list[int]) -> str:
    """One line: which episodes' tags read the agents' decisions from the recording (NAV,
    SEARCH: their decoded directives on /agentcomm/decisions; CP: the team output in the
    recorded truth), which from a replay of the recorded channel."""
    if not replayed:
        return f"decisions: read from the recording ({recorded} episodes)"
    few = ", ".join(map(str, replayed[:8])) + (", ..." if len(replayed) > 8 else "")
    return (f"decisions: read from the recording in {recorded} episodes, recomputed by a "
            f"replay of the recorded channel in {len(replayed)} (episode"
            f"{'s' if len(replayed) > 1 else ''} {few}: the file "
            "does not have them)")


# --- recover ------------------------------------------------------------------------------------

def recover(
    path: File,
    output: Annotated[Path | None, typer.Option(
        "-o", "--output", help="where to write (default FILE.recovered.mcap)")] = None,
    as_json: Json = False,
) -> None:
    """Rewrite an unfinished or truncated recording into a valid, indexed file.

    Every complete chunk is kept (a recorder killed with kill -9 loses about a second).
    """
    from agentcomm.record.reader import RecordingError
    from agentcomm.record.recover import default_output
    from agentcomm.record.recover import recover as do_recover

    target = output or default_output(path)
    if target.resolve() == path.resolve():
        fail("-o must differ from the input file (the input is read while the output is "
              "written); rename afterwards")
    if not path.is_file():
        fail(f"{path} does not exist" if not path.exists() else f"{path} is not a file")
    try:
        check_output_file(target, "-o")
    except OutputPathError as exc:
        fail(str(exc))
    try:
        res = do_recover(path, target)
    except RecordingError as exc:
        fail(str(exc))
    except OSError as exc:
        fail(f"cannot write {target}: {exc}")
    st = res.status
    doc = {"file": str(path), "output": str(res.output), "was_finished": st.finished,
           "chunks": st.chunks, "messages": res.messages, "metadata": res.metadata,
           "stopped": st.stopped, "state": st.state, "input_bytes": st.size,
           "lost": [[x.start, x.end, x.why] for x in st.lost], "orphans": res.orphans,
           "output_bytes": res.output.stat().st_size}
    if as_json:
        sys.stdout.write(json.dumps(doc) + "\n")
        return
    if st.stopped is None:
        err.print(f"{path} was already finished and intact; rewrote it anyway")
    else:
        err.print(escape(f"{path}: {st.state}"))
    for x in st.lost:
        err.print(escape(f"lost {x}"))
    if res.orphans:
        err.print(f"[yellow]warning:[/] {res.orphans:,} messages of channels defined in a lost "
                  "range could not be kept")
    err.print(f"recovered {st.chunks} intact chunks, {res.messages:,} messages, "
              f"{res.metadata} metadata records -> {res.output} "
              f"({doc['output_bytes']:,} bytes)")
    if not res.messages:
        err.print("[yellow]warning:[/] no complete chunk: nothing but the header was recovered")


def register(app: typer.Typer) -> None:
    app.command()(info)
    app.command()(inspect)
    app.command()(replay)
    app.command()(analyze)
    app.command()(recover)
