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


def info(path: Path, as_json: bool) -> None:
    """``agentcomm info`` of a bridge recording: per direction and key, samples seen,
    delivered, dropped by reason, planned and measured delays (ms)."""
    from rich.table import Table

    from agentcomm.cli.output import out
    from agentcomm.record.bridge import key_stats
    rows = key_stats(path)
    if as_json:
        sys.stdout.write(json.dumps({"file": str(path), "mode": "bridge", "keys": rows}) + "\n")
        return
    t = Table(title=f"bridge recording {path}: per key")
    for c in ("direction", "key", "sent", "delivered", "dropped", "loss %", "delay p50 ms",
              "delay p95 ms", "measured p50 ms", "measured p95 ms"):
        t.add_column(c, justify="left" if c in ("direction", "key", "dropped") else "right")
    for r in rows:
        drops = sum(r["dropped"].values())
        p, m = r["planned_ms"] or {}, r["measured_ms"] or {}
        t.add_row(r["direction"], r["key"], str(r["sent"]), str(r["delivered"]),
                  ", ".join(f"{k} {v}" for k, v in sorted(r["dropped"].items())) or "0",
                  f"{100.0 * drops / r['sent']:.1f}", _ms(p.get("p50")), _ms(p.get("p95")),
                  _ms(m.get("p50")), _ms(m.get("p95")))
    out.print(t)


def _ms(v: float | None) -> str:
    return "" if v is None else f"{v:.1f}"


def register(app: typer.Typer) -> None:
    app.command(context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(
        bridge)
