"""The first five minutes (issue 15): from a fresh virtual environment, the README's first
command runs, tells where the recording went and what to run next, and leaves nothing in the
temporary directory.

The project is installed into a new venv the way a user installs it (a real wheel build by
pip); its dependencies come from this test environment's site-packages through a ``.pth``
file, so the test needs no network beyond the build backend and stays fast.
"""

from __future__ import annotations

import os
import re
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.net, pytest.mark.slow]


def readme_first_command() -> list[str]:
    """The ``agentcomm ...`` of the README's first command block."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"```bash\n(.*?)```", text, re.S).group(1)
    m = re.search(r"\.venv/bin/(agentcomm [^\n&|;]*)", block)
    assert m, "the README's first block runs no .venv/bin/agentcomm command"
    return m.group(1).split()


@pytest.fixture(scope="module")
def fresh_venv(tmp_path_factory) -> Path:
    venv = tmp_path_factory.mktemp("venv") / "v"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True,
                   timeout=120)
    purelib = Path(sysconfig.get_path("purelib", vars={"base": str(venv),
                                                       "platbase": str(venv)}))
    # This environment's packages (the dependencies) as plain path entries: their own .pth
    # files (this checkout's editable install) are not run, so agentcomm comes from the wheel.
    mine = [p for p in site.getsitepackages() if Path(p).is_dir()]
    (purelib / "deps.pth").write_text("\n".join(mine) + "\n")
    py = venv / "bin" / "python"
    r = subprocess.run([py, "-m", "pip", "install", "--no-deps", "-q", str(ROOT)],
                       capture_output=True, text=True, timeout=600, cwd=venv.parent)
    if r.returncode != 0 and ("No matching distribution" in r.stderr
                              or "Could not find a version" in r.stderr):
        pytest.skip(f"pip cannot fetch the build backend (setuptools>=77): {r.stderr[-300:]}")
    assert r.returncode == 0, r.stderr[-3000:]
    return venv


def test_the_readme_first_command_from_a_fresh_venv(fresh_venv, tmp_path):
    py = fresh_venv / "bin" / "python"
    where = subprocess.run([py, "-c", "import agentcomm; print(agentcomm.__file__)"],
                           capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert str(fresh_venv) in where.stdout, (where.stdout, where.stderr)  # not this checkout
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    work = tmp_path / "work"
    work.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    env.update(TMPDIR=str(tmp), COLUMNS="120", PATH=f"{fresh_venv / 'bin'}:{env['PATH']}")
    cmd = readme_first_command()
    r = subprocess.run([str(fresh_venv / "bin" / cmd[0]), *cmd[1:]], capture_output=True,
                       text=True, timeout=300, cwd=work, env=env)
    assert r.returncode == 0, r.stderr[-3000:]
    out = " ".join(r.stdout.split())
    m = re.search(r"recording: (runs/\S+\.mcap)", out)
    assert m, out
    recording = m.group(1)
    assert (work / recording).is_file()
    assert f"next: agentcomm analyze {recording}" in out
    assert "NPD = how much of the clean score was lost" in out
    assert "n/a" not in out  # enough episodes for a confidence interval by default
    assert list(tmp.iterdir()) == []  # nothing left in the temporary directory
