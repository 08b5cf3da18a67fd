"""The one options object (issue 9): the flag groups are declared once, every command that
runs episodes gets the same flags from them, and one function turns them into settings."""

from __future__ import annotations

import re
from dataclasses import fields

import pytest
import typer
from typer.testing import CliRunner

from agentcomm import api
from agentcomm.cli import app
from agentcomm.cli import options as opt
from agentcomm.settings import ChannelSettings


def _flags_of(command: str) -> set[str]:
    r = CliRunner().invoke(app, [command, "--help"], env={"COLUMNS": "250"})
    assert r.exit_code == 0, r.output
    return set(re.findall(r"(--[a-z][a-z0-9-]+)", r.stdout))


def _group_flags(cls) -> set[str]:
    """The long flags declared in a group (typer keeps the first declaration of an Annotated
    option in ``default``)."""
    out = set()
    for f in fields(cls):
        info = f.metadata.get("option")
        if info is not None:
            decls = [info.default, *info.param_decls]
            out |= {d for d in decls if isinstance(d, str) and d.startswith("--")}
    assert out
    return out


def test_every_channel_setting_has_its_flag():
    flags = {f.name for f in fields(opt.ChannelFlags) if f.metadata.get("option") is not None}
    assert flags == {f.name for f in fields(ChannelSettings)}


@pytest.mark.parametrize("command", ["bench", "up", "env", "proxy"])
def test_the_commands_share_the_channel_flags(command):
    assert _group_flags(opt.ChannelFlags) <= _flags_of(command)


@pytest.mark.parametrize("command", ["bench", "up", "env"])
def test_the_commands_share_the_run_flags(command):
    assert _group_flags(opt.RunFlags) <= _flags_of(command)


def test_a_command_gets_the_groups_and_what_was_given():
    seen = {}
    toy = typer.Typer()

    @toy.command()
    @opt.flags(run=opt.UP_DEFAULTS, channel=True)
    def run(what: opt.RunFlags, channel: opt.ChannelFlags, extra: int = 1) -> None:
        seen.update(what=what, channel=channel, extra=extra)

    r = CliRunner().invoke(toy, ["--loss", "0.3", "--episodes", "5", "--method", "full",
                                 "--extra", "7"])
    assert r.exit_code == 0, r.output
    what, channel = seen["what"], seen["channel"]
    assert channel == opt.ChannelFlags(loss=0.3) and seen["extra"] == 7
    assert what.task == ("nav",) and what.method == ("full",) and what.episodes == 5
    assert what.given == {"method", "episodes"}
    settings = opt.bench_settings(what, channel)
    assert settings == api.settings(task="nav", method="full", episodes=5, loss=0.3)


def test_a_clash_with_a_flag_is_refused_when_the_command_is_declared():
    with pytest.raises(TypeError, match="clash"):
        @opt.flags(channel=True)
        def bad(channel: opt.ChannelFlags, loss: float = 0.0) -> None:
            pass


def test_flags_feed_the_api_under_the_same_names():
    what, channel = opt.RunFlags(), opt.ChannelFlags()
    import inspect
    names = set(inspect.signature(api.settings).parameters) | {f.name for f in
                                                               fields(ChannelSettings)}
    assert set(what.values()) | set(channel.values()) <= names


def test_the_channel_flags_given_are_known(monkeypatch):
    """``ChannelFlags.given``: the flags set on the command line (ctl set changes only those),
    a flag set to its default included."""
    import typer
    from typer.testing import CliRunner

    seen = {}

    @opt.flags(channel=True)
    def cmd(channel: opt.ChannelFlags) -> None:
        seen["given"] = channel.given

    app = typer.Typer()
    app.command()(cmd)
    assert CliRunner().invoke(app, ["--loss", "0", "--latency-ms", "40"]).exit_code == 0
    assert seen["given"] == {"loss", "latency_ms"}
