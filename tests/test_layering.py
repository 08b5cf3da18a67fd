"""The layering of DESIGN.md, checked by walking every module's imports (AST, not runtime).

Imports run downward only: foundations and rules <- bench/protocol <- transport <- roles <-
record/report <- cli.  Pure packages never reach I/O layers; exactly one package imports
zenoh; nothing imports the CLI except the process entry points.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LIBRARY = ROOT / "agentcomm"
ROLE_PACKAGES = ("agents", "coordinator", "environment", "channel_proxy")

#: Packages that must stay pure (no asyncio, no zenoh, no transport/roles/record/report/cli).
PURE = ("channel", "tasks", "methods", "protocol", "bench", "metrics", "draws", "wire",
        "settings", "core", "failures", "checker", "envs", "rows")
#: What each pure package may not import, by top-level agentcomm subpackage (or module).
FORBIDDEN_FOR_PURE = ("transport", "roles", "record", "report", "cli")
#: Layer rank: a module may import only from layers of equal or lower rank.
RANK = {"transport": 2, "roles": 3, "record": 4, "report": 4, "api": 5, "cli": 5}


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``path``, relative ones resolved."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = _module_name(path).split(".")
    if path.name != "__init__.py":
        package = package[:-1]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1] + ([base] if base else []))
            found.append((node.lineno, base))
            found += [(node.lineno, f"{base}.{a.name}") for a in node.names]
    return found


def _layer(module: str) -> str | None:
    """The agentcomm layer a module belongs to: ``channel``, ``cli``, ... (None outside)."""
    parts = module.split(".")
    if parts[0] != "agentcomm" or len(parts) < 2:
        return None
    return parts[1]


def _sources(*tops: str) -> list[Path]:
    return sorted(p for t in tops for p in (ROOT / t).rglob("*.py"))


def test_pure_packages_do_no_io_and_reach_no_higher_layer() -> None:
    bad = []
    for path in _sources("agentcomm"):
        layer = _layer(_module_name(path))
        if layer not in PURE:
            continue
        for line, name in _imports(path):
            top = name.split(".")[0]
            if top in ("zenoh", "asyncio") or _layer(name) in FORBIDDEN_FOR_PURE:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not bad, "pure packages must not import I/O layers:\n" + "\n".join(sorted(set(bad)))


def test_only_transport_imports_zenoh() -> None:
    bad = [f"{p.relative_to(ROOT)}:{line}"
           for p in _sources("agentcomm", *ROLE_PACKAGES)
           for line, name in _imports(p)
           if name.split(".")[0] == "zenoh" and _layer(_module_name(p)) != "transport"]
    assert not bad, "only agentcomm/transport may import zenoh:\n" + "\n".join(bad)


def test_imports_run_downward_only() -> None:
    bad = []
    for path in _sources("agentcomm"):
        here = _layer(_module_name(path))
        mine = RANK.get(here or "", 1)
        for line, name in _imports(path):
            there = _layer(name)
            if there is None or there == here:
                continue
            if RANK.get(there, 1) > mine:
                bad.append(f"{path.relative_to(ROOT)}:{line} ({here}) imports {name} ({there})")
    assert not bad, "upward imports:\n" + "\n".join(sorted(set(bad)))


def test_nothing_imports_the_cli_but_entry_points() -> None:
    bad = []
    for path in _sources("agentcomm", *ROLE_PACKAGES):
        if _layer(_module_name(path)) == "cli" or path.name == "__main__.py":
            continue
        bad += [f"{path.relative_to(ROOT)}:{line} imports {name}"
                for line, name in _imports(path) if _layer(name) == "cli"]
    assert not bad, "only the CLI and process entry points may import agentcomm.cli:\n" + \
        "\n".join(bad)


@pytest.mark.parametrize("source, expected", [
    ("import zenoh\n", "zenoh"),
    ("from agentcomm.transport import session\n", "agentcomm.transport.session"),
    ("from ..roles import proxy\n", "agentcomm.roles.proxy"),
])
def test_the_import_walker_sees_each_form(tmp_path: Path, source: str, expected: str) -> None:
    """The checks above are only as good as the walker: it must see every import form."""
    pkg = LIBRARY / "protocol"
    probe = pkg / "_layering_probe.py"
    probe.write_text(source)
    try:
        names = [n for _, n in _imports(probe)]
    finally:
        probe.unlink()
    assert expected in names
