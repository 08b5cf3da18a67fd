"""``agentcomm bridge``: impair any Zenoh application, per key expression (docs/bridge.md).

The global flags (sides, keys, direction, recording) are ordinary options; the impairments come
in groups, each ``--impair KEYEXPR`` followed by its channel flags, in the order given::

    agentcomm bridge --side-a tcp/127.0.0.1:7447 --side-b tcp/127.0.0.1:7448 \\
        --impair 'robot1/**' --loss 0.3 --burst 0.9 --latency-ms 80 \\
        --impair 'robot1/camera/**' --rate-kbps 2000

typer cannot hold repeated groups of options, so the groups are read from the extra arguments
here, with argparse; each becomes a validated ChannelSettings (agentcomm.api.channel_settings).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import Annotated

import typer

from agentcomm.api import channel_settings
from agentcomm.cli.output import fail
from agentcomm.settings import SettingsError

GROUP_FLAGS = ("--loss", "--burst", "--burst-reading", "--gemodel", "--loss-state",
               "--latency-ms", "--jitter-ms", "--jitter-dist", "--jitter-corr", "--reorder",
               "--rate-kbps", "--rate-bps", "--queue-bytes", "--trace-up", "--trace-down",
               "--trace-start", "--schedule", "--step-ms")


class _GroupError(ValueError):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # type: ignore[override]
        raise _GroupError(message)


def _group_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="--impair", add_help=False, allow_abbrev=False)
    p.add_argument("--loss", type=float, default=0.0)
    p.add_argument("--burst", type=float)
    p.add_argument("--burst-reading", default="autocorrelation")
    p.add_argument("--gemodel")
    p.add_argument("--loss-state")
    p.add_argument("--latency-ms", type=float, default=0.0)
    p.add_argument("--jitter-ms", type=float, default=0.0)
    p.add_argument("--jitter-dist", default="normal")
    p.add_argument("--jitter-corr", type=float, default=0.0)
    p.add_argument("--reorder", type=float, default=0.0)
    p.add_argument("--rate-kbps", type=float)
    p.add_argument("--rate-bps", type=float)
    p.add_argument("--queue-bytes", type=int)
    p.add_argument("--trace-up", type=Path)
    p.add_argument("--trace-down", type=Path)
    p.add_argument("--trace-start", default="zero")
    p.add_argument("--schedule", type=Path)
    p.add_argument("--step-ms", type=float, default=40.0)
    return p


def parse_groups(args: list[str]) -> list:
    """``--impair KEYEXPR flags...`` groups of the extra arguments, as RuleGroups."""
    from agentcomm.protocol.relay import RelayError, RuleGroup
    from agentcomm.transport.link import check_keyexpr
    if args and args[0] != "--impair":
        raise _GroupError(f"{args[0]!r}: channel flags go after --impair KEYEXPR (the key "
                          "expression they apply to); see agentcomm bridge --help")
    chunks: list[list[str]] = []
    for a in args:
        if a == "--impair":
            chunks.append([])
        else:
            chunks[-1].append(a)
    parser = _group_parser()
    groups = []
    for chunk in chunks:
        if not chunk or chunk[0].startswith("--"):
            raise _GroupError("--impair needs a key expression, e.g. --impair 'robot1/**'")
        ke = check_keyexpr(chunk[0], "--impair")
        ns = parser.parse_args(chunk[1:])
        if ns.rate_kbps is not None and ns.rate_bps is not None:
            raise _GroupError(f"--impair {ke}: give --rate-kbps or --rate-bps, not both")
        rate = ns.rate_bps if ns.rate_kbps is None else ns.rate_kbps * 1000.0
        models = dict(burst_reading=ns.burst_reading, gemodel=ns.gemodel,
                      loss_state=ns.loss_state, jitter_ms=ns.jitter_ms,
                      jitter_dist=ns.jitter_dist, jitter_corr=ns.jitter_corr,
                      reorder=ns.reorder, rate_bps=rate, queue_bytes=ns.queue_bytes,
                      trace_up=ns.trace_up, trace_down=ns.trace_down,
                      trace_start=ns.trace_start, schedule=ns.schedule)
        try:
            ch = channel_settings(latency_ms=ns.latency_ms, loss=ns.loss, burst=ns.burst,
                                  step_ms=ns.step_ms, **models)
            groups.append(RuleGroup(ke, ch))
        except (SettingsError, RelayError) as exc:
            raise _GroupError(f"--impair {ke}: {exc}") from None
    return groups


def bridge(
    ctx: typer.Context,
    side_a: Annotated[str, typer.Option("--side-a", metavar="EP",
                                        help="router endpoint of side A, e.g. tcp/127.0.0.1:7447")],
    side_b: Annotated[str, typer.Option("--side-b", metavar="EP",
                                        help="router endpoint of side B (may equal --side-a "
                                        "with two different namespaces)")],
    namespace_a: Annotated[str | None, typer.Option(
        "--namespace-a", help="Zenoh namespace of side A's session")] = None,
    namespace_b: Annotated[str | None, typer.Option(
        "--namespace-b", help="Zenoh namespace of side B's session")] = None,
    key: Annotated[list[str] | None, typer.Option(
        "--key", help="key expression to forward (repeatable; default '**': everything)")] = None,
    direction: Annotated[str, typer.Option(
        "--direction", help="both, a-to-b or b-to-a")] = "both",
    unmatched: Annotated[str, typer.Option(
        "--unmatched", help="keys no --impair group matches: pass (unimpaired) or block")
    ] = "pass",
    seed: Annotated[int, typer.Option("--seed", help="seed of every impairment draw")] = 0,
    record: Annotated[Path | None, typer.Option(
        "--record", help="MCAP file: every sample's key, size, decision and timing")] = None,
    record_payload: Annotated[bool, typer.Option(
        "--record-payload", help="also record payload bytes (off: large traffic)")] = False,
    duration: Annotated[float, typer.Option(
        "--duration", help="stop after S seconds (0: until Ctrl-C or SIGTERM)")] = 0.0,
    no_queries: Annotated[bool, typer.Option("--no-queries", help="do not forward gets")
                          ] = False,
    no_liveliness: Annotated[bool, typer.Option(
        "--no-liveliness", help="do not mirror liveliness tokens")] = False,
    as_json: Annotated[bool, typer.Option("--json", help="print the counters as JSON at exit")
                       ] = False,
) -> None:
    """Forward Zenoh samples, queries and liveliness between two sides, impaired per key
    expression: --impair KEYEXPR then channel flags (--loss --burst --gemodel --loss-state
    --latency-ms --jitter-ms --jitter-dist --jitter-corr --reorder --rate-kbps --queue-bytes
    --trace-up --trace-down --schedule --step-ms), repeatable; groups that match a key apply in
    series.  See docs/bridge.md."""
    from agentcomm.roles.relay import BridgeConfig, directions_of, run
    from agentcomm.transport.link import Side, check_keyexpr
    from agentcomm.transport.session import Endpoints, NetError

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s",
                        stream=sys.stderr)
    try:
        groups = parse_groups(list(ctx.args))
    except _GroupError as exc:
        fail(str(exc))
    except NetError as exc:
        fail(str(exc))
    if direction not in ("both", "a-to-b", "b-to-a"):
        fail(f"--direction {direction!r}: use both, a-to-b or b-to-a")
    if unmatched not in ("pass", "block"):
        fail(f"--unmatched {unmatched!r}: use pass or block")
    for ep, flag in ((side_a, "--side-a"), (side_b, "--side-b")):
        if "/" not in ep:
            fail(f"{flag} {ep!r} must look like PROTO/ADDRESS:PORT, e.g. tcp/127.0.0.1:7447")
    if side_a == side_b:
        na, nb = (namespace_a or "").strip("/"), (namespace_b or "").strip("/")
        if not na or not nb or na == nb or na.startswith(nb + "/") or nb.startswith(na + "/"):
            fail("--side-a and --side-b are one router: give each side a namespace "
                 "(--namespace-a/-b)")
    try:
        keys = tuple(check_keyexpr(k, "--key") for k in (key or ["**"]))
    except NetError as exc:
        fail(str(exc))
    dirs = tuple(directions_of(direction))
    cfg = BridgeConfig(
        side_a=Side("a", Endpoints(mode="client", connect=(side_a,)), namespace_a),
        side_b=Side("b", Endpoints(mode="client", connect=(side_b,)), namespace_b),
        keyexprs=keys, directions=dirs, groups=tuple(groups), seed=seed, unmatched=unmatched,
        record_payload=record_payload, duration_s=duration, queries=not no_queries,
        liveliness=not no_liveliness)
    meta = {"side_a": side_a, "side_b": side_b, "namespace_a": namespace_a,
            "namespace_b": namespace_b, "keys": list(keys), "directions": list(dirs),
            "seed": seed, "unmatched": unmatched,
            "groups": [{"keyexpr": g.keyexpr, "channel": g.channel.to_dict()} for g in groups]}
    recorder = None
    if record is not None:
        from agentcomm.record.bridge import BridgeRecorder
        try:
            recorder = BridgeRecorder(record, meta, payload=record_payload)
        except OSError as exc:
            fail(f"--record {record}: cannot write it ({exc.strerror}); choose another path")
    try:
        counts = run(cfg, recorder=recorder)
    except NetError as exc:
        if recorder is not None:
            recorder.close({"error": str(exc)})
        fail(str(exc))
    if as_json:
        sys.stdout.write(json.dumps(counts) + "\n")
    else:
        logging.getLogger(__name__).info("bridge stopped: %s", counts)


def _load(path: Path, quiet: bool = False) -> dict:
    from agentcomm.cli.output import err
    from agentcomm.record.bridge import report
    from agentcomm.record.reader import RecordingError
    try:
        doc = report(path)
    except RecordingError as exc:
        fail(str(exc))
    if not doc["samples"]:
        _no_samples(path)
    if not doc["finished"] and not quiet:
        err.print(f"[bold yellow]warning:[/] {path} is unfinished or damaged ({doc['state']}); "
                  f"read {doc['samples']} samples. `agentcomm recover {path}` rewrites it.")
    return doc


def _no_samples(path: Path) -> None:
    fail(f"{path} holds no samples: the bridge saw no traffic before it stopped; check "
         "that the applications publish on the bridged key expressions (--key)")


def _ms(v: float | None) -> str:
    return "" if v is None else f"{v:.1f}"


def _key_table(doc: dict, title: str):
    """One row per (direction, key): what the bridge did with its samples."""
    from rich.table import Table
    t = Table(title=title)
    for c in ("direction", "key", "sent", "delivered", "delayed", "dropped", "loss %",
              "unsent", "mean B", "delay p50 ms", "p99", "measured p50 ms", "p99 ", "late"):
        t.add_column(c, justify="left" if c in ("direction", "key", "dropped") else "right")
    for r in doc["keys"]:
        drops = sum(r["dropped"].values())
        p, m = r["planned_ms"] or {}, r["measured_ms"] or {}
        t.add_row(r["direction"], r["key"], str(r["sent"]), str(r["delivered"]),
                  str(r["delayed"]),
                  ", ".join(f"{k} {v}" for k, v in sorted(r["dropped"].items())) or "0",
                  f"{100.0 * drops / r['sent']:.1f}", str(r["unsent"]),
                  f"{r['size']['mean']:.0f}", _ms(p.get("p50")), _ms(p.get("p99")),
                  _ms(m.get("p50")), _ms(m.get("p99")), str(r["late"]))
    return t


def _head(doc: dict):
    from rich.table import Table
    h = Table.grid(padding=(0, 2))
    h.add_column(style="bold")
    h.add_column()
    tot = doc["totals"]
    h.add_row("File", f"{doc['file']} (bridge recording)")
    h.add_row("State", doc["state"])
    h.add_row("Duration", f"{doc['duration_s']:.3f} s (first to last sample's arrival)")
    h.add_row("Samples", f"{doc['samples']:,} on {len(doc['keys'])} keys: {tot['delivered']:,}"
              f" delivered ({tot['delayed']:,} after a delay), {tot['dropped']:,} dropped, "
              f"{tot['unsent']:,} unsent at stop; {tot['bytes']:,} payload bytes")
    for i, g in enumerate(doc["groups"]):
        from agentcomm.settings import ChannelSettings
        try:
            label = ChannelSettings.from_dict(g["channel"]).label()
        except (KeyError, TypeError, ValueError):
            label = json.dumps(g.get("channel"))
        h.add_row(f"Group {i}", f"--impair {g.get('keyexpr')}: {label}")
    h.add_row("Seed", str(doc["seed"]))
    from agentcomm.record.bridge import timing_line
    h.add_row("Fidelity", timing_line(doc["fidelity"]))
    return h


def info(path: Path, as_json: bool) -> None:
    """``agentcomm info`` of a bridge recording: the rule groups, then per direction and key
    samples seen, delivered, delayed, dropped by reason, sizes, intended and measured delays,
    and the fidelity monitor's count of samples forwarded late."""
    from agentcomm.cli.output import out
    doc = _load(path, quiet=as_json)
    if as_json:
        sys.stdout.write(json.dumps(doc) + "\n")
        return
    out.print(_head(doc))
    out.print(_key_table(doc, f"bridge recording {path.name}: per key"))


_EVENTS = ("delivered", "delayed", "dropped", "loss", "queue", "blocked", "unsent", "late")


def _event_of(s: dict, events: set[str]) -> bool:
    names = {s["decision"]}
    if s["decision"] in ("loss", "queue", "blocked"):
        names.add("dropped")
    if s["decision"] == "delivered" and s["delay_ms"] > 0:
        names.add("delayed")
    from agentcomm.record.bridge import LATE_MS
    if s.get("lateness_ms", 0.0) > LATE_MS:
        names.add("late")
    return bool(names & events)


def inspect(path: Path, keys: list[str] | None, event: list[str] | None, fmt: str,
            limit: int | None) -> None:
    """``agentcomm inspect`` of a bridge recording: one row per sample, in arrival order."""
    from rich.table import Table

    from agentcomm.cli.output import err, out
    from agentcomm.record.bridge import timed_samples
    from agentcomm.record.reader import RecordingError, ScanStatus
    from agentcomm.transport.link import check_keyexpr, keyexpr_matches
    from agentcomm.transport.session import NetError
    if event:
        bad = [e for e in event if e not in _EVENTS]
        if bad:
            fail(f"unknown --event {', '.join(bad)} for a bridge recording; choose from "
                 f"{', '.join(_EVENTS)}")
    try:
        kes = [check_keyexpr(k, "--key") for k in keys or ()]
    except NetError as exc:
        fail(str(exc))
    status = ScanStatus()
    try:
        docs = sorted(timed_samples(path, status=status),
                      key=lambda x: (x[0], x[1]["direction"], x[1]["key"], x[1]["index"]))
    except RecordingError as exc:
        fail(str(exc))
    if not docs:
        _no_samples(path)
    t0 = docs[0][0]
    seen = {s["key"] for _, s in docs}
    if kes and not any(keyexpr_matches(k, key) for k in kes for key in seen):
        fail(f"--key {' '.join(kes)} matches no recorded key; the file has "
             + ", ".join(sorted(seen)[:8]) + (" ..." if len(seen) > 8 else ""))
    rows = []
    for t, s in docs:
        if kes and not any(keyexpr_matches(k, s["key"]) for k in kes):
            continue
        if event and not _event_of(s, set(event)):
            continue
        rows.append({"t_s": round((t - t0) / 1e9, 6), **s})
    cut = limit is not None and len(rows) > limit
    rows = rows[:limit] if limit is not None else rows
    if fmt == "ndjson":
        for r in rows:
            sys.stdout.write(json.dumps(r) + "\n")
    else:
        tab = Table(title=f"samples in {path.name}")
        for c in ("t s", "direction", "key", "index", "size", "decision", "delay ms",
                  "measured ms", "lateness ms"):
            tab.add_column(c, justify="left" if c in ("direction", "key", "decision")
                           else "right")
        for r in rows:
            tab.add_row(f"{r['t_s']:.3f}", r["direction"], r["key"], str(r["index"]),
                        str(r["size"]), r["decision"],
                        _ms(r["delay_ms"]) if r["decision"] in ("delivered", "unsent") else "",
                        _ms(r.get("measured_ms")),
                        "" if "lateness_ms" not in r else f"{r['lateness_ms']:.2f}")
        out.print(tab)
    if cut:
        err.print(f"showing the first {limit} rows; raise --limit for more")
    if not rows:
        err.print("no sample matches the filters")
    if status.stopped is not None:
        err.print(f"[bold yellow]warning:[/] {path} is unfinished or damaged "
                  f"({status.state}); `agentcomm recover {path}` rewrites it")


def analyze(path: Path, plot: bool, plot_dir: Path | None, as_json: bool) -> None:
    """``agentcomm analyze`` of a bridge recording.  A bridge recording has no episodes, tasks
    or agents, so there are no failure-mode tags: the analysis is per key the drop pattern
    (runs of consecutive drops), the delay distribution intended and measured, and the
    fidelity monitor's lateness of every forwarded sample; ``--plot`` draws a timeline."""
    from rich.table import Table

    from agentcomm.cli.output import err, out
    doc = _load(path, quiet=as_json)
    plots: list[Path] = []
    if plot:
        from agentcomm.record.bridge_timeline import plot_bridge
        from agentcomm.record.timeline import plot_dir as default_plot_dir
        pdir = plot_dir or default_plot_dir(path)
        try:
            plots = plot_bridge(path, pdir, doc)
        except OSError as exc:
            fail(f"cannot write plots to {pdir}: {exc}")
    doc["plots"] = [str(p) for p in plots]
    if as_json:
        sys.stdout.write(json.dumps(doc) + "\n")
        return
    out.print(_head(doc))
    out.print(_key_table(doc, f"bridge recording {path.name}: per key"))
    t = Table(title="drop runs and forwarding lateness (actual - intended time) per key")
    for c in ("direction", "key", "drop runs", "mean run", "longest", "lateness p50 ms",
              "p99", "max", f"late (> {doc['fidelity']['tolerance_ms']:g} ms)"):
        t.add_column(c, justify="left" if c in ("direction", "key") else "right")
    for r in doc["keys"]:
        b, lt = r["loss_bursts"], r["timing"]
        lp = lt["lateness_ms"] or {}
        t.add_row(r["direction"], r["key"], str(b["count"]), f"{b['mean']:.2f}", str(b["max"]),
                  "" if not lp else f"{lp['p50']:.2f}", "" if not lp else f"{lp['p99']:.2f}",
                  "" if not lp else f"{lp['max']:.2f}", f"{lt['late']} of {lt['events']}")
    out.print(t)
    err.print("a bridge recording has no episodes, tasks or agents: no failure-mode tags "
              "and no tags file (those are the benchmark's)")
    if plots:
        err.print(f"wrote {len(plots)} plot(s) to {plots[0].parent}/: " +
                  ", ".join(p.name for p in plots))


def register(app: typer.Typer) -> None:
    app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(
        bridge)
