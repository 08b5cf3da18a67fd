"""The world of one step as a ``foxglove.SceneUpdate`` (Foxglove's 3D panel) and as a picture.

:class:`Scene` rebuilds from an episode's start record (task, settings, seed, links) what the
recording does not carry (SEARCH's hidden targets, CP's detections when the networked
environment did not publish them: both are pure functions of the seed) and turns each step's
ground truth and what the channel did on each link into one :class:`Frame`: the grid, agents,
their goals and current goal, the directive a link handed this step, targets found, CP
objects, detections and team output, and the links coloured by outcome.  :func:`scene_update`
writes a frame as a SceneUpdate (JSON), :func:`draw` as a matplotlib image of the same scene
(docs/foxglove.md shows them side by side).

Coordinates: cell (row, col) is the unit square centred at x = col + 0.5, y = G - row - 0.5
(row 0 at the top seen from above, +z up); the coordinator stands left of the grid.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from agentcomm.record.foxglove import stamp
from agentcomm.wire import COORDINATOR

#: What a link did in a step, worst news last: the colour of its line.
OUTCOMES = ("idle", "in-flight", "delivered", "truncated", "dropped", "stale", "corrupted")
COLOURS: dict[str, tuple[float, float, float, float]] = {
    "idle": (0.6, 0.6, 0.6, 0.25),
    "in-flight": (0.95, 0.8, 0.1, 0.9),      # sent, arrives at a later step
    "delivered": (0.15, 0.75, 0.25, 1.0),
    "truncated": (1.0, 0.55, 0.0, 1.0),      # handed, but cut by bandwidth or budget
    "dropped": (0.9, 0.1, 0.1, 1.0),         # lost, or dropped for bandwidth or budget
    "stale": (0.55, 0.35, 0.85, 1.0),        # stale memory repeated an old copy
    "corrupted": (1.0, 0.1, 0.8, 1.0),       # conflicting evidence changed elements
}
#: Agents in colours the link outcomes do not use (no reds, greens, yellows or purples).
AGENT_COLOURS = [(0.25, 0.55, 1.0), (0.0, 0.85, 0.9), (0.95, 0.95, 0.85), (0.72, 0.5, 0.3),
                 (0.6, 0.75, 1.0), (0.25, 0.65, 0.6), (0.85, 0.75, 0.6), (0.5, 0.55, 0.7)]
FRAME_ID = "world"


def agent_colour(k: int) -> tuple[float, float, float]:
    return AGENT_COLOURS[k % len(AGENT_COLOURS)]


def link_outcome(dropped: bool, truncated: bool, in_flight: bool, handed: bool, stale: bool,
                 corrupted: bool, discarded: bool = False) -> str:
    """One link's step in one word: what the receiver got, else what became of the copy
    (``discarded``: arrivals stale memory threw away with nothing handed, shown as stale)."""
    if handed:
        if corrupted:
            return "corrupted"
        if stale:
            return "stale"
        return "truncated" if truncated else "delivered"
    if discarded:
        return "stale"
    if dropped:
        return "dropped"
    return "in-flight" if in_flight else "idle"


@dataclass
class Frame:
    """Everything drawn for one step (plain data: the SceneUpdate and the picture use it)."""

    step: int
    g: int
    task: str
    nodes: dict[int, tuple[float, float]]          # node id -> (x, y)
    agents: list[dict[str, Any]] = field(default_factory=list)
    links: list[tuple[int, int, str]] = field(default_factory=list)  # sender, receiver, outcome
    handed: dict[int, int] = field(default_factory=dict)  # receiver -> directive cell handed
    targets: list[tuple[int, bool]] = field(default_factory=list)     # SEARCH: cell, found
    objects: list[int] = field(default_factory=list)                 # CP
    team: list[int] = field(default_factory=list)
    detections: dict[int, list[int]] = field(default_factory=dict)
    zones: int = 0
    title: str = ""


class Scene:
    """Frames of one episode, from its start record (``task``, ``seed``, ``links``)."""

    def __init__(self, start: dict[str, Any]) -> None:
        from agentcomm.tasks import make_task

        t = start["task"]
        self.task = make_task(t["name"], **t.get("settings", {}))
        self.name = t["name"]
        self.seed = int(start["seed"])
        self.g = int(getattr(self.task, "g", 20))
        self.links = [(s, r) for s, r, _ in self.task.topology.links]
        self.title = (f"episode {start.get('episode', '?')} · {self.name} / "
                      f"{(start.get('method') or {}).get('name', '?')}")
        world = self.task.reset(np.array([self.seed]))
        self._world = world
        self.targets = (np.flatnonzero(world["targets"][0]).tolist()
                        if "targets" in world.arrays else [])
        self.visited: set[int] = set()
        if "pos" in world.arrays:
            self._visit(world["pos"][0].tolist())
        self.zone = getattr(self.task, "zone_size", 0)
        n = self.task.n_agents
        if self.name == "cp":  # static sensors: the centre of each one's quadrant
            h = self.g / 2
            self.home = {k: ((k % 2) * h + h / 2, self.g - ((k % 4) // 2) * h - h / 2)
                         for k in range(n)}
        else:
            self.home = {}
        self.coordinator = (-2.0, self.g / 2)
        self.cache: dict[Any, str] = {}  # scene_json's encoded entities that repeat

    def _visit(self, pos: list[list[int]]) -> None:
        for r, c in pos:
            self.visited.add(int(r) * self.g + int(c))

    def xy(self, cell: int) -> tuple[float, float]:
        r, c = divmod(int(cell), self.g)
        return c + 0.5, self.g - r - 0.5

    def frame(self, step: int, truth: dict[str, Any], outcomes: dict[tuple[int, int], str],
              handed: dict[int, int] | None = None) -> Frame:
        """``truth`` in the environment's form (pos, progress, goals / objects, team,
        detections); ``outcomes[(sender, receiver)]`` one of :data:`OUTCOMES`."""
        f = Frame(step, self.g, self.name, {COORDINATOR: self.coordinator},
                  handed=dict(handed or {}), title=f"{self.title} · step {step}")
        pos = truth.get("pos")
        if pos is not None:
            self._visit(pos)
            prog = truth.get("progress") or [0] * len(pos)
            goals = truth.get("goals") or [[] for _ in pos]
            for k, (r, c) in enumerate(pos):
                x, y = c + 0.5, self.g - r - 0.5
                f.nodes[k] = (x, y)
                p = int(prog[k])
                gl = [int(v) for v in goals[k]]
                f.agents.append({"agent": k, "x": x, "y": y, "progress": p, "goals": gl,
                                 "goal": gl[p] if p < len(gl) else -1})
        else:
            for k, (x, y) in self.home.items():
                f.nodes[k] = (x, y)
                f.agents.append({"agent": k, "x": x, "y": y, "progress": 0, "goals": [],
                                 "goal": -1})
        f.links = [(s, r, outcomes.get((s, r), "idle")) for s, r in self.links]
        f.targets = [(c, c in self.visited) for c in self.targets]
        f.zones = self.zone
        if "objects" in truth:
            f.objects = [int(c) for c in truth["objects"]]
            f.team = [int(c) for c in truth.get("team", [])]
            det = truth.get("detections")
            if det is None and 0 <= step < self.task.n_steps:
                obs = self.task.observe(self._world, step)[0]
                det = [np.flatnonzero(o >= 0.5).tolist() for o in obs]
            f.detections = {k: [int(c) for c in d] for k, d in enumerate(det or [])}
        return f


# --- SceneUpdate ------------------------------------------------------------------------------

_Q = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def _pose(x: float, y: float, z: float = 0.0) -> dict[str, Any]:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": _Q}


def _rgba(c: tuple[float, ...], a: float | None = None) -> dict[str, float]:
    return {"r": c[0], "g": c[1], "b": c[2], "a": c[3] if a is None and len(c) > 3 else
            (1.0 if a is None else a)}


def _p(x: float, y: float, z: float = 0.0) -> dict[str, float]:
    return {"x": x, "y": y, "z": z}


def _entity(eid: str, ns: int, **prims: list) -> dict[str, Any]:
    e: dict[str, Any] = {"timestamp": stamp(ns), "frame_id": FRAME_ID, "id": eid,
                         "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
                         "metadata": []}
    for k in ("arrows", "cubes", "spheres", "cylinders", "lines", "triangles", "texts",
              "models"):
        e[k] = prims.get(k, [])
    return e


def _line(points: list[dict], colour: tuple[float, ...], thickness: float,
          kind: int = 2) -> dict[str, Any]:
    return {"type": kind, "pose": _pose(0, 0), "thickness": thickness,
            "scale_invariant": False, "points": points, "color": _rgba(colour), "colors": [],
            "indices": []}


def _text(x: float, y: float, z: float, text: str, size: float = 0.6,
          colour: tuple[float, ...] = (1, 1, 1, 1)) -> dict[str, Any]:
    return {"pose": _pose(x, y, z), "billboard": True, "font_size": size,
            "scale_invariant": False, "color": _rgba(colour), "text": text}


def _cube(x: float, y: float, z: float, sx: float, sz: float,
          colour: tuple[float, ...]) -> dict[str, Any]:
    return {"pose": _pose(x, y, z), "size": _p(sx, sx, sz), "color": _rgba(colour)}


def link_ends(f: Frame, s: int, r: int) -> tuple[tuple[float, float], tuple[float, float]]:
    """A link's line, moved a little sideways so the two directions of a pair both show."""
    (x0, y0), (x1, y1) = f.nodes.get(s, (0, 0)), f.nodes.get(r, (0, 0))
    dx, dy = x1 - x0, y1 - y0
    n = max((dx * dx + dy * dy) ** 0.5, 1e-9)
    off = 0.15
    ox, oy = -dy / n * off, dx / n * off
    shrink = min(0.45, n / 3) / n
    return ((x0 + dx * shrink + ox, y0 + dy * shrink + oy),
            (x1 - dx * shrink + ox, y1 - dy * shrink + oy))


def _static_entities(f: Frame, ns: int) -> list[dict[str, Any]]:
    """What does not change within an episode: the grid, zones, title and legend."""
    g = f.g
    grid = []
    for i in range(g + 1):
        grid += [_p(i, 0), _p(i, g), _p(0, i), _p(g, i)]
    lines = [_line(grid, (0.5, 0.5, 0.5, 0.35), 0.02)]
    if f.zones:
        zl = []
        for i in range(0, g + 1, f.zones):
            zl += [_p(i, 0, 0.01), _p(i, g, 0.01), _p(0, i, 0.01), _p(g, i, 0.01)]
        lines.append(_line(zl, (0.8, 0.8, 0.8, 0.7), 0.06))
    title = f.title.rsplit(" · step ", 1)[0]
    legend = [_text(g + 1.5, g - 1 - i * 0.9, 0, o, 0.5, COLOURS[o][:3] + (1.0,))
              for i, o in enumerate(OUTCOMES)]
    ents = [_entity("grid", ns, lines=lines, texts=[_text(g / 2, g + 1.2, 0, title, 0.8)]),
            _entity("legend", ns, texts=legend)]
    if COORDINATOR in f.nodes and any(s == COORDINATOR for s, _, _ in f.links):
        cx, cy = f.nodes[COORDINATOR]
        ents.append(_entity("coordinator", ns, cubes=[_cube(cx, cy, 0.4, 1.0, 0.8,
                                                            (0.3, 0.3, 0.35, 1.0))],
                            texts=[_text(cx, cy + 1.0, 0.9, "coordinator", 0.5)]))
    return ents


def _dynamic_entities(f: Frame, ns: int) -> list[tuple[Any, Any]]:
    """What a step changes, as (cache key, build) pairs: an entity whose key was seen
    before in the episode is the same but for its stamp (goals until the next one is
    reached, targets until one is found, CP objects while they stand still)."""
    g = f.g
    xy = _cell_xy(g)
    out: list[tuple[Any, Any]] = [(None, Holes(("step", g), lambda v, ns: _entity(
        "step", ns, texts=[_text(g / 2, -0.9, 0, v("label"), 0.7)]),
        {"label": f"step {f.step}"}))]
    if f.targets:
        key = ("targets", tuple(found for _, found in f.targets))
        out.append((key, lambda ns: _entity("targets", ns, cubes=[
            _cube(*xy(c), 0.1, 0.5, 0.2, (1.0, 0.84, 0.0, 1.0) if found else
                  (0.6, 0.6, 0.6, 0.5)) for c, found in f.targets])))
    if f.objects or f.team:
        occ = set(f.objects)

        def obj(key: tuple) -> dict[str, Any]:
            return _cube(*xy(key[1]), 0.05, 0.9, 0.1, (0.45, 0.45, 0.45, 0.6))

        def cube(key: tuple) -> dict[str, Any]:
            return _cube(*xy(key[1]), 0.25, 0.5, 0.3, (0.15, 0.75, 0.25, 0.9) if key[2] else
                         (0.9, 0.1, 0.1, 0.9))

        def dot(key: tuple) -> dict[str, Any]:
            return {"pose": _pose(*xy(key[1]), 0.55), "size": _p(0.25, 0.25, 0.25),
                    "color": _rgba(agent_colour(key[2]), 0.9)}
        # Hundreds of cells under conflicting evidence, objects that move: each primitive is
        # encoded once, an entity is its primitives' fragments joined.
        out.append((None, Prims("objects", {"cubes": ([("obj", c) for c in sorted(occ)], obj)})))
        out.append((None, Prims("cp", {
            "cubes": ([("team", c, c in occ) for c in f.team], cube),
            "spheres": ([("det", c, k) for k, cells in f.detections.items() for c in cells],
                        dot)})))

    for a in f.agents:
        out += _agent(f, a, xy)

    def links(v, ns: int) -> dict[str, Any]:
        by_outcome: dict[str, list[dict]] = {}
        for i, (_, _, outcome) in enumerate(f.links):
            by_outcome.setdefault(outcome, []).extend(
                [_p(v(f"a{i}"), v(f"b{i}"), 0.6), _p(v(f"c{i}"), v(f"d{i}"), 0.6)])
        ent = _entity("links", ns, lines=[_line(pts, COLOURS[o], 0.12 if o != "idle" else 0.04)
                                          for o, pts in sorted(by_outcome.items())])
        ent["metadata"] = [{"key": f"{s}:{r}", "value": o} for s, r, o in f.links]
        return ent
    ends: dict[str, Any] = {}
    for i, (s, r, _) in enumerate(f.links):
        (ends[f"a{i}"], ends[f"b{i}"]), (ends[f"c{i}"], ends[f"d{i}"]) = link_ends(f, s, r)
    out.append((None, Holes(("links", tuple(f.links)), links, ends)))
    return out


def _agent(f: Frame, a: dict[str, Any], xy) -> list[tuple[Any, Any]]:
    k = a["agent"]
    col = agent_colour(k)

    def goals(ns: int) -> dict[str, Any]:
        cubes, texts = [], []
        for i, c in enumerate(a["goals"]):
            reached = i < a["progress"]
            cubes.append(_cube(*xy(c), 0.02, 0.7, 0.04, (*col, 0.25 if reached else 0.8)))
            texts.append(_text(*xy(c), 0.3, f"{k}.{i + 1}", 0.4, (*col, 1.0)))
        return _entity(f"goals{k}", ns, cubes=cubes, texts=texts)

    values: dict[str, Any] = {
        "x": a["x"], "y": a["y"], "ty": a["y"] + 0.8,
        "label": (f"agent {k}: {a['progress']}/{len(a['goals'])}" if a["goals"]
                  else f"agent {k}")}
    if a["goal"] >= 0:  # what the coordinator is directing it to
        values["gx"], values["gy"] = xy(a["goal"])
    handed = f.handed.get(k, -1)
    if handed >= 0:  # the directive a link handed it this step
        values["hx"], values["hy"] = xy(handed)

    def agent(v, ns: int) -> dict[str, Any]:
        lines, cyl = [], []
        if "gx" in values:
            lines.append(_line([_p(v("x"), v("y"), 0.05), _p(v("gx"), v("gy"), 0.05)],
                               (*col, 0.35), 0.05, kind=0))
        if "hx" in values:
            cyl.append({"pose": _pose(v("hx"), v("hy"), 0.15), "size": _p(0.9, 0.9, 0.3),
                        "bottom_scale": 1.0, "top_scale": 1.0, "color": _rgba(col, 0.5)})
        return _entity(f"agent{k}", ns, lines=lines, cylinders=cyl,
                       texts=[_text(v("x"), v("ty"), 0.8, v("label"), 0.5)],
                       spheres=[{"pose": _pose(v("x"), v("y"), 0.35),
                                 "size": _p(0.7, 0.7, 0.7), "color": _rgba(col)}])
    out: list[tuple[Any, Any]] = []
    if a["goals"]:
        out.append((("goals", k, a["progress"]), goals))
    out.append((None, Holes(("agent", k, "gx" in values, "hx" in values), agent, values)))
    return out


_SLOT = re.compile(r'"\\u0000(\w+)\\u0000"')  # a slot's name, as _enc writes it


def _slot(name: str) -> str:
    return f"\x00{name}\x00"


def _slot_json(name: str) -> str:
    return _enc(_slot(name))


def _frag(value: Any) -> str:
    """One value as ``_enc`` writes it (float and int repr, as json does; strings quoted)."""
    t = type(value)
    if t is float:
        return float.__repr__(value)
    if t is str:
        return _str(value)
    if isinstance(value, str):
        return _enc(value)
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return float.__repr__(value)
    return int.__repr__(value)


@dataclass(frozen=True)
class Holes:
    """An entity whose shape stays while a few values change every step (an agent's place,
    a link's ends, the step's label): encoded once per ``key`` with slots, then filled.
    ``build(v, ns)`` makes the entity, ``v(name)`` giving the value of slot ``name``."""

    key: Any
    build: Callable[[Callable[[str], Any], int], dict[str, Any]]
    values: dict[str, Any]

    def entity(self, ns: int) -> dict[str, Any]:
        return self.build(self.values.__getitem__, ns)

    def json(self, ts: str, cache: dict[Any, Any]) -> str:
        compiled = cache.get(self.key)
        if compiled is None:
            text = _enc(self.build(_slot, _TS_NS)).replace("%", "%%").replace(
                _TS_JSON, _slot_json("ts"))
            compiled = cache[self.key] = (_SLOT.sub("%s", text), _SLOT.findall(text))
        template, names = compiled
        values = self.values
        return template % tuple(ts if n == "ts" else _frag(values[n]) for n in names)


@dataclass(frozen=True)
class Prims:
    """An entity given as primitives with cache keys (many, each the same step after step):
    ``lists[field] = (keys, make)``, ``make(key)`` building the primitive of a key."""

    eid: str
    lists: dict[str, tuple[list[Any], Callable[[Any], dict[str, Any]]]]

    def build(self, ns: int) -> dict[str, Any]:
        return _entity(self.eid, ns, **{k: [make(key) for key in keys]
                                        for k, (keys, make) in self.lists.items()})

    def json(self, ns: int, cache: dict[Any, str]) -> str:
        shell = _entity(self.eid, ns, **{k: [] for k in self.lists})
        text = _enc(shell)
        get = cache.get
        for k, (keys, make) in self.lists.items():
            parts = []
            for key in keys:
                frag = get(key)
                if frag is None:
                    frag = cache[key] = _enc(make(key))
                parts.append(frag)
            text = text.replace(f'"{k}":[]', f'"{k}":[' + ",".join(parts) + "]", 1)
        return text


def scene_update(f: Frame, ns: int) -> dict[str, Any]:
    """One frame as a foxglove.SceneUpdate message (JSON-ready dict)."""
    ents = _static_entities(f, ns)
    for _, build in _dynamic_entities(f, ns):
        if isinstance(build, Holes):
            ents.append(build.entity(ns))
        else:
            ents.append(build.build(ns) if isinstance(build, Prims) else build(ns))
    return {"deletions": [], "entities": ents}


_TS_NS = 1234567891_987654321  # placeholder stamp of the cached static entities
_TS_JSON = json.dumps(stamp(_TS_NS), separators=(",", ":"))
_enc = json.JSONEncoder(separators=(",", ":"), check_circular=False).encode
_str = json.encoder.encode_basestring_ascii  # what _enc does with a str (ensure_ascii)


def scene_json(f: Frame, ns: int, cache: dict[Any, str]) -> bytes:
    """:func:`scene_update` serialised, the static entities encoded once per ``cache`` (one
    per episode): a step costs what changes, not the grid."""
    static = cache.get("static")
    if static is None:
        static = cache["static"] = ",".join(_enc(e) for e in _static_entities(f, _TS_NS))
    ts = _enc(stamp(ns))
    parts = [static.replace(_TS_JSON, ts)]
    for key, build in _dynamic_entities(f, ns):
        if isinstance(build, Holes):
            parts.append(build.json(ts, cache))
            continue
        if isinstance(build, Prims):
            parts.append(build.json(ns, cache))
            continue
        if key is None:
            parts.append(_enc(build(ns)))
            continue
        text = cache.get(key)
        if text is None:
            if len(cache) > 4096:  # moving CP objects: keys rarely repeat
                cache.clear()
                cache["static"] = static
            text = cache[key] = _enc(build(_TS_NS))
        parts.append(text.replace(_TS_JSON, ts))
    return ('{"deletions":[],"entities":[' + ",".join(parts) + "]}").encode()


def _cell_xy(g: int):
    def xy(cell: int) -> tuple[float, float]:
        r, c = divmod(int(cell), g)
        return c + 0.5, g - r - 0.5
    return xy


# --- the same scene as a picture ------------------------------------------------------------

def draw(f: Frame, ax) -> None:
    """The frame on a matplotlib Axes, seen from above (what Foxglove's 3D panel shows)."""
    from matplotlib.patches import Circle, Rectangle

    g = f.g
    xy = _cell_xy(g)
    ax.set_facecolor((0.13, 0.13, 0.15))
    for i in range(g + 1):
        ax.plot([i, i], [0, g], color=(0.5, 0.5, 0.5), lw=0.3, zorder=1)
        ax.plot([0, g], [i, i], color=(0.5, 0.5, 0.5), lw=0.3, zorder=1)
    if f.zones:
        for i in range(0, g + 1, f.zones):
            ax.plot([i, i], [0, g], color=(0.8, 0.8, 0.8), lw=1.0, zorder=1)
            ax.plot([0, g], [i, i], color=(0.8, 0.8, 0.8), lw=1.0, zorder=1)
    for c, found in f.targets:
        x, y = xy(c)
        ax.add_patch(Rectangle((x - 0.25, y - 0.25), 0.5, 0.5, zorder=2,
                               color=(1.0, 0.84, 0.0) if found else (0.6, 0.6, 0.6),
                               alpha=1.0 if found else 0.5))
    occ = set(f.objects)
    for c in occ:
        x, y = xy(c)
        ax.add_patch(Rectangle((x - 0.45, y - 0.45), 0.9, 0.9, color=(0.45, 0.45, 0.45),
                               alpha=0.6, zorder=2))
    for c in f.team:
        x, y = xy(c)
        ax.add_patch(Rectangle((x - 0.25, y - 0.25), 0.5, 0.5, zorder=3,
                               color=(0.15, 0.75, 0.25) if c in occ else (0.9, 0.1, 0.1)))
    for k, cells in f.detections.items():
        for c in cells:
            x, y = xy(c)
            ax.add_patch(Circle((x + 0.28, y + 0.28), 0.12, color=agent_colour(k), zorder=4))
    for a in f.agents:
        k = a["agent"]
        col = agent_colour(k)
        for i, c in enumerate(a["goals"]):
            x, y = xy(c)
            ax.add_patch(Rectangle((x - 0.35, y - 0.35), 0.7, 0.7, fill=False, lw=1.5,
                                   ec=col, alpha=0.3 if i < a["progress"] else 0.9, zorder=3))
            ax.text(x, y, f"{k}.{i + 1}", color=col, fontsize=5, ha="center", va="center",
                    zorder=3)
        if a["goal"] >= 0:
            gx, gy = xy(a["goal"])
            ax.plot([a["x"], gx], [a["y"], gy], color=col, lw=0.8, alpha=0.45, ls="--",
                    zorder=3)
        h = f.handed.get(k, -1)
        if h >= 0:
            hx, hy = xy(h)
            ax.add_patch(Circle((hx, hy), 0.45, fill=False, ec=col, lw=2.0, zorder=4))
        ax.add_patch(Circle((a["x"], a["y"]), 0.35, color=col, zorder=6))
        label = (f"{k}: {a['progress']}/{len(a['goals'])}" if a["goals"] else f"agent {k}")
        ax.text(a["x"], a["y"] + 0.75, label, color="white", fontsize=6, ha="center", zorder=7)
    if any(s == COORDINATOR for s, _, _ in f.links):
        cx, cy = f.nodes[COORDINATOR]
        ax.add_patch(Rectangle((cx - 0.5, cy - 0.5), 1.0, 1.0, color=(0.5, 0.5, 0.55),
                               zorder=6))
        ax.text(cx, cy + 0.9, "coordinator", color="white", fontsize=6, ha="center", zorder=7)
    for s, r, o in f.links:
        (x0, y0), (x1, y1) = link_ends(f, s, r)
        ax.annotate("", xy=(x1, y1), xytext=(x0, y0), zorder=5, arrowprops={
            "arrowstyle": "-|>", "color": COLOURS[o][:3], "alpha": COLOURS[o][3],
            "lw": 2.0 if o != "idle" else 0.6})
    for i, o in enumerate(OUTCOMES):
        ax.text(g + 0.6, g - 1 - i * 1.0, "— " + o, color=COLOURS[o][:3], fontsize=7,
                va="center")
    ax.set_xlim(-3.2, g + 4.5)
    ax.set_ylim(-0.5, g + 1.5)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(f.title, fontsize=9, color="white")


def recorded_outcomes(tx: list[dict], rx: list[dict]) -> dict[int, dict[tuple[int, int], str]]:
    """step -> {(sender, receiver): outcome}, from an episode's tx and rx records (the same
    rule the recorder applies live)."""
    acc: dict[tuple[int, int, int], list[bool]] = {}
    for x in tx:
        f = acc.setdefault((x["step"], x["sender"], x["receiver"]), [False] * 7)
        fl = x.get("flags", ())
        if x["event"] == "dropped":
            f[0] = True
        elif "truncated" in fl:
            f[1] = True
        if x["event"] == "sent" and x.get("arrival", -1) > x["step"]:
            f[2] = True
    for x in rx:
        f = acc.setdefault((x["step"], x["sender"], x["receiver"]), [False] * 7)
        if x["event"] == "discarded":
            f[6] = True
            continue
        f[3] = True
        f[4] = x["event"] == "stale"
        f[5] = x.get("corrupted", 0) > 0
    out: dict[int, dict[tuple[int, int], str]] = {}
    for (t, s, r), f in acc.items():
        out.setdefault(t, {})[(s, r)] = link_outcome(*f)
    return out


def recorded_frames(rec, episode: int) -> list[Frame]:
    """Every step of a recorded episode as frames (the recording's truth, tx, rx and, when
    loaded with ``wire=True``, the directives handed)."""
    ep = rec.episodes[episode]
    if ep.start is None or "task" not in ep.start:
        raise ValueError(f"episode {episode} has no start record with its task")
    scene = Scene(ep.start)
    outcomes = recorded_outcomes(ep.tx, ep.rx)
    # Truncation is a property of the copy handed: a truncated copy delivered later.
    handed: dict[int, dict[int, int]] = {}
    if scene.name != "cp":
        for m in getattr(rec, "wire", []):
            if not m.topic.startswith("/agentcomm/wire/rx/") or m.encoding != "json":
                continue
            w = m.json()
            v = w.get("values")
            if w.get("episode") != episode or not v or (v.get("max") or 0) < 0.5:
                continue
            t = _step_of(ep, m.log_time)
            if t is not None:
                handed.setdefault(t, {})[w["receiver"]] = v["argmax"]
    return [scene.frame(row["step"], row, outcomes.get(row["step"], {}),
                        handed.get(row["step"], {})) for row in ep.truth]


def _step_of(ep, log_time: int) -> int | None:
    """The step whose records carry this log_time (deliveries share their step's time)."""
    best = None
    for t, ns in ep.step_ns.items():
        if ns <= log_time and (best is None or ns > ep.step_ns[best]):
            best = t
    return best


def save_png(frame: Frame, path, *, dpi: int = 110) -> None:
    """The frame as a PNG (what Foxglove's 3D panel shows from above)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.2, 5.6), dpi=dpi)
    try:
        draw(frame, ax)
        fig.tight_layout()
        fig.savefig(path, facecolor=(0.13, 0.13, 0.15))
    finally:
        plt.close(fig)
