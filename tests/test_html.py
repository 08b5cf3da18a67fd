"""``agentcomm report --html``: one self-contained page, checked statically and rendered in
headless Chromium (every figure decoded, every table sorts both ways on a header click)."""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest
from typer.testing import CliRunner

from agentcomm.bench.conditions import BenchSettings
from agentcomm.bench.results import write_results
from agentcomm.bench.sweep import run_bench
from agentcomm.cli import app

runner = CliRunner()
PACKAGE_MANAGERS = ("apt-get", "dnf", "yum", "zypper", "pacman", "apk", "brew")
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync")

#: Injected before </body> of a copy of the page: after load, count decoded images, click a
#: numeric column of every sortable table twice, and write what it saw into the DOM.
CHECKER = """<script>
window.addEventListener("load", () => {
  const imgs = Array.from(document.images);
  const res = {images: imgs.length,
               loaded: imgs.filter(i => i.complete && i.naturalWidth > 0).length, sorts: []};
  document.querySelectorAll("table.sortable").forEach(t => {
    const ths = t.tHead.rows[0].cells;
    for (let c = 0; c < ths.length; c++) {
      const vals = () => Array.from(t.tBodies[0].rows).map(r => r.cells[c].dataset.v)
        .filter(v => v !== undefined && v !== "").map(Number);
      if (vals().length < 2) continue;
      const before = vals(); ths[c].click(); const asc = vals(); ths[c].click();
      const desc = vals();
      res.sorts.push({table: t.id, col: c, before, asc, desc,
                      state: ths[c].getAttribute("aria-sort")});
      break;
    }
  });
  const pre = document.createElement("pre");
  pre.id = "selftest"; pre.textContent = JSON.stringify(res); document.body.appendChild(pre);
});
</script>"""


@pytest.fixture(scope="module")
def html_report(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("html")
    write_results(run_bench(BenchSettings(tasks=("cp", "nav"),
                                          methods=("no-comm", "full", "resilient"),
                                          sweep=("latency", "loss", "conflict"), episodes=3)), d)
    r = runner.invoke(app, ["report", str(d), "--html", "--no-failures"])
    assert r.exit_code == 0, r.output
    return d / "report"


def test_html_is_one_self_contained_page(html_report):
    page = (html_report / "report.html").read_text(encoding="utf-8")
    assert not re.search(r"<(script|img|link|iframe)[^>]+(src|href)=\"(?!data:)", page)
    assert "http://" not in page and "https://" not in page
    pngs = sorted((html_report / "figures").glob("*.png"))
    srcs = re.findall(r'<img alt="([^"]+)" src="data:image/png;base64,([^"]+)"', page)
    assert sorted(name for name, _ in srcs) == sorted(p.stem for p in pngs)
    for name, data in srcs:
        assert base64.b64decode(data) == (html_report / "figures" / f"{name}.png").read_bytes()
    md = (html_report / "report.md").read_text()
    for caption in re.findall(r"\*\*Figure: (\w+)\.\*\*", md):
        assert f"<b>Figure: {caption}.</b>" in page
    assert page.count('<table class="sortable"') >= len(re.findall(r"^\*\*.+\*\* \(\[md\]",
                                                                    md, re.M))


def test_standard_and_html_refused(html_report):
    r = runner.invoke(app, ["report", str(html_report.parent), "--standard", "--html"])
    assert r.exit_code == 2 and "--html" in r.output


class _Cells(HTMLParser):
    """Per table id: the data-v values of each body row."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: dict[str, list[list[str | None]]] = {}
        self._id: str | None = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "table" and (a.get("id") or "").startswith("tab-"):
            self._id = a["id"]
            self.tables[self._id] = []
        elif self._id and tag == "tr":
            self.tables[self._id].append([])
        elif self._id and tag == "td":
            self.tables[self._id][-1].append(a.get("data-v"))

    def handle_endtag(self, tag):
        if tag == "table":
            self._id = None


def numeric_tables(page: str) -> list[str]:
    """Ids of the tables with a column of >= 2 numeric cells (the ones the checker sorts)."""
    p = _Cells()
    p.feed(page)
    out = []
    for tid, rows in p.tables.items():
        body = [r for r in rows if r]
        width = max((len(r) for r in body), default=0)
        if any(sum(1 for r in body if j < len(r) and r[j]) >= 2 for j in range(width)):
            out.append(tid)
    return out


def chromium() -> str:
    exe = shutil.which("chromium")
    if exe:
        return exe
    managers = [m for m in PACKAGE_MANAGERS if shutil.which(m)]
    if managers:
        pytest.fail(f"chromium is missing but {managers[0]} is available: install it "
                    "(`apt-get install -y chromium`, as .ci/run does)")
    pytest.skip("chromium is missing and no package manager is available to install it")


def test_html_renders_in_chromium(html_report, tmp_path):
    exe = chromium()
    page = (html_report / "report.html").read_text(encoding="utf-8")
    probe = html_report / "selftest.html"
    probe.write_text(page.replace("</body>", CHECKER + "</body>"), encoding="utf-8")
    profile = tmp_path / "profile"
    try:
        run = subprocess.run([exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}",
                              "--dump-dom", probe.as_uri()], capture_output=True, text=True,
                             timeout=120)
    finally:
        probe.unlink()
    found = re.search(r'<pre id="selftest">(.*?)</pre>', run.stdout, re.S)
    assert found, f"chromium exited {run.returncode}: {run.stderr[-2000:]}"
    res = json.loads(found.group(1).replace("&amp;", "&").replace("&lt;", "<")
                     .replace("&gt;", ">"))
    n_figs = len(list((html_report / "figures").glob("*.png")))
    assert res["images"] == n_figs and res["loaded"] == n_figs
    sortable = numeric_tables(page)
    assert [s["table"] for s in res["sorts"]] == sortable and len(sortable) >= 5
    changed = 0
    for s in res["sorts"]:
        assert s["asc"] == sorted(s["before"]), s["table"]
        assert s["desc"] == sorted(s["before"], reverse=True), s["table"]
        assert s["state"] == "descending"
        changed += s["before"] != s["asc"]
    assert changed >= 1    # at least one table was not already in order
