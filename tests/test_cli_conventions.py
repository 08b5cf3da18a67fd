"""CLI conventions of the ecosystem (issue 15): --version, -h, no <bool> metavars, every
default and every ``all`` shown, help that cites only what the repository holds, completion."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agentcomm import __version__
from agentcomm.cli import app
from agentcomm.cli.main import app as main_app

ROOT = Path(__file__).resolve().parents[1]
COMMANDS = sorted(c.name or c.callback.__name__ for c in main_app.registered_commands)


def help_of(*args: str) -> str:
    r = CliRunner().invoke(app, [*args, "--help"], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    return r.stdout


def test_every_command_is_covered():
    assert {"bench", "up", "env", "agent", "coordinator", "proxy", "router", "info",
            "inspect", "replay", "analyze", "recover", "report", "paper"} <= set(COMMANDS)


def test_version():
    for flag in ("--version", "-V"):
        r = CliRunner().invoke(app, [flag])
        assert r.exit_code == 0 and r.stdout.strip() == f"agentcomm {__version__}"


@pytest.mark.parametrize("command", ["", *COMMANDS])
def test_minus_h_is_help(command):
    args = [command] if command else []
    r = CliRunner().invoke(app, [*args, "-h"], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    assert "Usage:" in r.stdout and r.stdout == help_of(*args)


@pytest.mark.parametrize("command", ["", *COMMANDS])
def test_no_bool_metavar_and_no_file_outside_the_repository(command):
    text = help_of(*([command] if command else []))
    assert "<bool>" not in text and "BOOLEAN" not in text
    assert "SPEC.md" not in text and "DESIGN.md" not in text
    for doc in re.findall(r"docs/[\w.-]+\.md", text):  # what the help cites, the repo ships
        assert (ROOT / doc).exists(), doc


@pytest.mark.parametrize("command", ["bench", "up", "env"])
def test_all_and_every_default_are_shown(command):
    text = " ".join(help_of(command).split())
    for flag, choices in (("--task", "cp | nav | search | all"),
                          ("--method", "resilient | all | adaptive | package.module:Class"),
                          ("--sweep", "conflict | all")):
        assert flag in text and choices in text, (flag, choices)
    from agentcomm.cli.options import ChannelFlags, RunFlags
    for cls in (ChannelFlags, RunFlags):
        for f in fields(cls):
            info = f.metadata.get("option")
            if info is None:
                continue
            flag = info.default  # the first declaration of an Annotated option
            row = re.search(rf"{re.escape(flag)}\s.*?(?=│ --|╰)", text.replace("│ │", "│"))
            assert row and "[default:" in row.group(0), flag


def test_up_and_bench_show_their_different_defaults():
    up, bench = (" ".join(help_of(c).split()) for c in ("up", "bench"))
    assert "[default: full, resilient, no-comm]" in up and "[default: nav]" in up
    assert "[default: all]" in bench
    assert "[default: 30]" in up and "[default: 30]" in bench  # episodes: the same


def test_help_groups_the_flags_in_panels():
    text = help_of("bench")
    for panel in ("AgentComm-Bench dimensions", "run", "output"):
        assert re.search(rf"─ {re.escape(panel)} ─", text), panel


def test_shell_completion_completes_commands_and_names():
    script = Path(sys.executable).parent / "agentcomm"
    if not script.exists():
        pytest.skip(f"no installed agentcomm console script beside {sys.executable}")
    env = {**os.environ, "_AGENTCOMM_COMPLETE": "complete_bash"}

    def complete(words: str) -> list[str]:
        parts = words.split(" ")
        r = subprocess.run([str(script)], capture_output=True, text=True, timeout=60,
                           env={**env, "COMP_WORDS": words, "COMP_CWORD": str(len(parts) - 1)})
        return r.stdout.split()

    assert complete("agentcomm be") == ["bench"]
    assert complete("agentcomm bench --task s") == ["search"]
    assert complete("agentcomm up --sweep l") == ["latency", "loss"]
    r = CliRunner().invoke(app, ["--show-completion", "bash"], prog_name="agentcomm")
    assert r.exit_code == 0 and "_AGENTCOMM_COMPLETE" in r.stdout.upper()
