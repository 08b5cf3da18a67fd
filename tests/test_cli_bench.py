"""``agentcomm bench`` from the command line: result files, --json, refusals, user methods."""

from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agentcomm.bench.results import EPISODE_FIELDS, SUMMARY_FIELDS
from agentcomm.cli import app

ROOT = Path(__file__).resolve().parents[1]
SMALL = ["bench", "--task", "nav", "--method", "full", "--episodes", "3"]


def invoke(args):
    return CliRunner().invoke(app, args)


def flat(text: str) -> str:
    """Console output wraps long lines; compare messages with whitespace collapsed."""
    return " ".join(text.split())


def run_cli(args, **kw):
    """The installed entry point in a fresh process (what a user runs)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"}
    return subprocess.run([sys.executable, "-m", "agentcomm.cli", *args], capture_output=True,
                          text=True, env=env, cwd=ROOT, timeout=120, **kw)


def test_two_identical_invocations_give_byte_identical_files(tmp_path):
    args = ["bench", "--task", "nav", "--task", "cp", "--method", "full", "--method",
            "resilient", "--sweep", "loss", "--episodes", "3"]
    a, b = tmp_path / "a", tmp_path / "b"
    for d in (a, b):
        r = invoke([*args, "--out", str(d)])
        assert r.exit_code == 0, r.output
    for name in ("results.csv", "summary.csv", "settings.json"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name
    assert (a / "runtime.json").exists()


def test_out_writes_the_result_files(tmp_path):
    r = invoke([*SMALL, "--loss", "0.3", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    rows = list(csv.DictReader(io.StringIO((tmp_path / "results.csv").read_text())))
    assert list(rows[0]) == EPISODE_FIELDS
    assert len(rows) == 6                                   # clean reference + loss, 3 each
    assert [int(r["seed"]) for r in rows] == [42, 43, 44] * 2
    assert {r["impairment"] for r in rows} == {"clean", "loss"}
    summary = list(csv.DictReader(io.StringIO((tmp_path / "summary.csv").read_text())))
    assert list(summary[0]) == SUMMARY_FIELDS
    assert {"mean", "std", "ci95", "npd"} <= set(summary[0])
    clean = next(s for s in summary if s["impairment"] == "clean")
    lossy = next(s for s in summary if s["impairment"] == "loss")
    p0, p = float(clean["mean"]), float(lossy["mean"])
    assert float(lossy["npd"]) == pytest.approx((p0 - p) / p0 * 100)
    mean = sum(float(x["performance"]) for x in rows if x["impairment"] == "loss") / 3
    assert p == pytest.approx(mean)
    settings = json.loads((tmp_path / "settings.json").read_text())
    assert settings["settings"]["channel"]["loss"] == 0.3
    assert settings["settings"]["episodes"] == 3 and "numpy" in settings["versions"]


def test_json_prints_exactly_one_document_on_stdout():
    r = run_cli([*SMALL, "--sweep", "latency", "--json"])
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)                  # the whole of stdout is one JSON document
    assert r.stdout.count("\n") == 1 and r.stdout.endswith("}\n")
    assert set(doc) == {"settings", "episodes", "summary"}
    assert len(doc["episodes"]) == 11 * 3
    for ep in doc["episodes"]:
        assert {"task", "method", "impairment", "severity", "episode", "seed",
                "performance"} <= set(ep)
    ep = doc["episodes"][-1]
    assert (ep["task"], ep["method"], ep["impairment"], ep["severity"], ep["episode"],
            ep["seed"]) == ("nav", "full", "latency", 500.0, 2, 44)
    assert 0 <= ep["performance"] <= 100
    assert doc["settings"]["sweep"] == ["latency"]
    assert len(doc["summary"]) == 11


def test_json_with_out_still_keeps_stdout_clean(tmp_path):
    r = invoke([*SMALL, "--json", "--out", str(tmp_path)])
    assert r.exit_code == 0
    doc = json.loads(r.stdout)
    assert len(doc["episodes"]) == 3
    assert "wrote" in r.stderr and "wrote" not in r.stdout
    # the --json episodes are the --out episodes
    rows = list(csv.DictReader(io.StringIO((tmp_path / "results.csv").read_text())))
    assert [float(x["performance"]) for x in rows] == [e["performance"] for e in doc["episodes"]]


def test_table_output_without_json():
    r = invoke([*SMALL, "--method", "no-comm"])
    assert r.exit_code == 0
    assert "nav" in r.stdout and "no-comm" in r.stdout and "full" in r.stdout
    assert "episodes in" in r.stderr


@pytest.mark.parametrize("args,message", [
    (["--loss", "1.5"], "--loss (a fraction: 0.8 = 80 %) 1.5 is out of range: valid range is "
                        "0.0 to 1.0"),
    (["--latency-ms", "-1"], "--latency-ms -1.0 is out of range: valid range is 0.0 to 60000.0"),
    (["--episodes", "0"], "--episodes 0 is out of range: valid range is 1 to 1000000"),
    (["--bandwidth", "2"], "valid range is 0.0 to 1.0"),
    (["--burst", "1"], "--burst 1.0 is out of range: valid range is 0.0 to 0.99"),
    (["--async-steps", "-3"], "--async-steps -3 is out of range"),
    (["--agents", "0"], "--agents 0 is out of range: valid range is 1 to 250"),
    (["--task", "foo"], "unknown task 'foo'; choose from cp, nav, search, all"),
    (["--method", "bar"], "unknown method 'bar'; choose from no-comm, full, compressed, event, "
                          "resilient, all, adaptive or package.module:ClassName"),
    (["--sweep", "baz"], "unknown sweep dimension 'baz'; choose from latency, loss, bandwidth, "
                         "async, stale, conflict, all"),
    (["--budget", "1", "--bandwidth", "0.5"], "--budget replaces --bandwidth: give one of them"),
    (["--sweep", "loss", "--loss", "0.2"], "--sweep loss sweeps loss; do not also fix it"),
    (["--sweep", "bandwidth", "--budget", "1"], "--sweep bandwidth cannot be combined with the "
                                                "fixed settings: --budget replaces --bandwidth"),
    (["--param", "resilient.lambda=-1", "--method", "resilient"], "lambda -1 must be >= 0"),
    (["--param", "oops"], "must look like METHOD.KEY=VALUE"),
    (["--seed", "-1"], "--seed -1 must be a non-negative integer"),
    (["--seed", str(2**63 - 1), "--episodes", "2"], "valid range is 0 to 9223372036854775806"),
    (["--method", "tests.fixtures.mymethod:NotAMethod"], "is not an agentcomm.core.Method"),
    (["--method", "nosuch.module:X"], "cannot import module 'nosuch.module'"),
])
def test_bad_values_are_refused_with_exit_code_2(args, message, monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT))        # tests.fixtures importable, as a user's package
    base = ["bench", "--task", "nav", "--method", "full", "--episodes", "1"]
    if "--task" in args:
        base = ["bench", "--method", "full"]
    if "--method" in args:
        base = ["bench", "--task", "nav", "--episodes", "1"]
    r = invoke([*base, *args])
    assert r.exit_code == 2, r.output
    assert message in flat(r.stderr)
    assert r.stdout == ""                         # nothing ran, nothing printed on stdout


def test_typer_type_errors_are_exit_2_too():
    r = invoke(["bench", "--episodes", "many"])
    assert r.exit_code == 2


def test_user_method_runs_and_is_recorded(tmp_path):
    r = run_cli(["bench", "--task", "nav", "--method", "tests.fixtures.mymethod:HoldLast",
                 "--method", "full", "--param", "tests.fixtures.mymethod:HoldLast.every=2",
                 "--episodes", "2", "--loss", "0.2", "--out", str(tmp_path), "--json"])
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    methods = {e["method"] for e in doc["episodes"]}
    assert methods == {"tests.fixtures.mymethod:HoldLast", "full"}
    mine = [e for e in doc["episodes"] if e["method"].endswith("HoldLast")]
    assert len(mine) == 4
    # every other step, one 4-bit copy on each of 4 links: 2 messages, 3200 bits per step
    clean = [e for e in mine if e["impairment"] == "clean"]
    assert all(e["messages_per_step"] == 2.0 and e["payload_bits_per_step"] == 3200.0
               for e in clean)
    settings = json.loads((tmp_path / "settings.json").read_text())["settings"]
    assert "tests.fixtures.mymethod:HoldLast" in settings["methods"]
    assert settings["method_params"] == {"tests.fixtures.mymethod:HoldLast": {"every": 2}}
    rows = (tmp_path / "results.csv").read_text()
    assert rows.count("tests.fixtures.mymethod:HoldLast") == 4


def test_user_method_not_importable_without_path():
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    r = subprocess.run([sys.executable, "-m", "agentcomm.cli", "bench", "--task", "nav",
                        "--method", "tests.fixtures.mymethod:HoldLast", "--episodes", "1"],
                       capture_output=True, text=True, env=env, cwd="/", timeout=60)
    assert r.returncode == 2
    assert "Is it installed or on PYTHONPATH?" in flat(r.stderr)


def test_out_dir_of_another_run_is_not_overwritten(tmp_path):
    base = ["bench", "--task", "nav", "--method", "full", "--episodes", "2", "--out", str(tmp_path)]
    assert invoke(base + ["--loss", "0.3"]).exit_code == 0
    first = (tmp_path / "results.csv").read_bytes()
    # the same settings again: allowed, and the files are the same
    assert invoke(base + ["--loss", "0.3"]).exit_code == 0
    assert (tmp_path / "results.csv").read_bytes() == first
    # other settings: refused before running, nothing changed, the fix is named
    r = invoke(base + ["--loss", "0.5"])
    assert r.exit_code == 2 and "--force" in r.output
    assert (tmp_path / "results.csv").read_bytes() == first
    assert invoke(base + ["--loss", "0.5", "--force"]).exit_code == 0
    assert (tmp_path / "results.csv").read_bytes() != first
