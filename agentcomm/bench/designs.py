"""Joint designs: conditions where several impairment dimensions act at once.

The published protocol sweeps one dimension at a time.  A :class:`Design` replaces that sweep
by factorial blocks (``--grid loss,bandwidth``: the 11 x 11 levels of two dimensions; ``--grid
all``: every one of the 15 pairs; ``--grid all6``: the full 11^6 factorial) or by a sampled
space-filling design over a set of dimensions (``--sample lhs:N`` Latin hypercube,
``--sample sobol:N``), seeded.

Conditions are deduplicated by channel: the axes of the pairs (one dimension active) are the
1-D sweeps, shared by every pair that contains that dimension, and they are labelled like sweep
levels (``impairment`` = the dimension, ``level`` 0..10) so the report can read both the joint
cells and the additive prediction from the same run.  Every result row also carries every
dimension's severity and level (:func:`design_columns`).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace

import numpy as np

from agentcomm.draws import permutation, purpose, uniform
from agentcomm.settings import DIMENSIONS, LEVELS, ChannelSettings, SettingsError

P_LHS_STRATA = purpose("design-lhs-strata")
P_LHS_JITTER = purpose("design-lhs-jitter")
P_SOBOL_SHIFT = purpose("design-sobol-shift")
ALL_DIMS = tuple(DIMENSIONS)
SAMPLERS = ("lhs", "sobol")
#: Largest design accepted (conditions).  run_bench plans every (condition, seed) key in memory,
#: so the full 6-D factorial (1 771 561 conditions, 53 million keys per task and method) is
#: refused until a streaming planner exists (docs/beyond.md).
MAX_CONDITIONS = 100_000


@dataclass(frozen=True)
class Design:
    """Factorial ``blocks`` (each a tuple of dimensions, 11 levels each) or, when ``sampler``
    is set, ``samples`` points of that sampler over ``dims`` (seeded by ``seed``)."""

    blocks: tuple[tuple[str, ...], ...] = ()
    sampler: str | None = None
    samples: int = 0
    dims: tuple[str, ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        for block in self.blocks:
            for name in block:
                if name not in DIMENSIONS:
                    raise SettingsError(f"--grid names unknown dimension {name!r}; choose from "
                                        f"{', '.join(DIMENSIONS)}, all or all6")
            if len(set(block)) != len(block):
                raise SettingsError(f"--grid {','.join(block)} names a dimension twice")
        if self.sampler is not None:
            if self.sampler not in SAMPLERS:
                raise SettingsError(f"--sample {self.sampler!r}: choose lhs:N or sobol:N")
            if not 1 <= self.samples <= MAX_CONDITIONS:
                raise SettingsError(f"--sample {self.sampler}:{self.samples}: N must be 1 to "
                                    f"{MAX_CONDITIONS}")
            if not self.dims:
                raise SettingsError("--sample needs at least one dimension")
        elif not self.blocks:
            raise SettingsError("a design needs --grid or --sample")
        if self.n_conditions() > MAX_CONDITIONS:
            raise SettingsError(f"the design has {self.n_conditions():,} conditions, more than "
                                f"the {MAX_CONDITIONS:,} the in-memory planner holds; sample "
                                "it instead: --sample lhs:N (or sobol:N) with N <= "
                                f"{MAX_CONDITIONS:,}")

    @property
    def dimensions(self) -> tuple[str, ...]:
        """Every dimension the design varies, in SPEC order."""
        used = set(self.dims) | {d for b in self.blocks for d in b}
        return tuple(d for d in ALL_DIMS if d in used)

    def n_conditions(self) -> int:
        if self.sampler is not None:
            return self.samples
        return sum(LEVELS ** len(b) for b in self.blocks)

    def to_dict(self) -> dict:
        return {"blocks": [list(b) for b in self.blocks], "sampler": self.sampler,
                "samples": self.samples, "dims": list(self.dims), "seed": self.seed}

    @classmethod
    def from_dict(cls, d: dict) -> Design:
        return cls(blocks=tuple(tuple(b) for b in d.get("blocks", ())),
                   sampler=d.get("sampler"), samples=int(d.get("samples", 0)),
                   dims=tuple(d.get("dims", ())), seed=int(d.get("seed", 0)))


def parse_design(grids: list[str] | tuple[str, ...], sample: str | None = None,
                 seed: int = 42) -> Design | None:
    """``--grid`` values (repeatable) and ``--sample KIND:N`` into a :class:`Design`.

    ``--grid A,B[,C..]`` one factorial block; ``all`` every pair; ``all6`` every dimension
    (with ``--sample``: the dimensions sampled; without: the full 11^6 factorial, refused).
    ``--sample`` without ``--grid`` samples all six dimensions.
    """
    blocks: list[tuple[str, ...]] = []
    for g in grids:
        g = g.strip()
        if g == "all":
            blocks.extend(itertools.combinations(ALL_DIMS, 2))
        elif g == "all6":
            blocks.append(ALL_DIMS)
        else:
            parts = tuple(p.strip() for p in g.split(",") if p.strip())
            if len(parts) < 2:
                raise SettingsError(f"--grid {g!r} needs two or more dimensions, e.g. "
                                    "--grid loss,bandwidth (or all, all6); one dimension is "
                                    "--sweep")
            blocks.append(parts)
    blocks = list(dict.fromkeys(blocks))
    if sample is None:
        return Design(blocks=tuple(blocks)) if blocks else None
    kind, sep, count = sample.partition(":")
    if not sep or not count.strip().isdigit():
        raise SettingsError(f"--sample {sample!r}: write KIND:N, e.g. lhs:20000 or sobol:4096")
    dims = tuple(d for d in ALL_DIMS if any(d in b for b in blocks)) if blocks else ALL_DIMS
    return Design(sampler=kind.strip(), samples=int(count), dims=dims, seed=seed)


@dataclass(frozen=True)
class DesignPoint:
    """One condition of a design: each dimension's severity and level (fractional for
    sampled points)."""

    severity: dict[str, float]
    level: dict[str, float]


def _factorial(block: tuple[str, ...]) -> list[dict[str, int]]:
    return [dict(zip(block, ks, strict=True))
            for ks in itertools.product(range(LEVELS), repeat=len(block))]


def unit_points(design: Design) -> np.ndarray:
    """The sampled design in [0, 1)^d, shape (N, d) over ``design.dims``.

    LHS: per dimension a seeded permutation of the N strata plus a seeded jitter inside each
    stratum, from :mod:`agentcomm.draws` (a pure function of the seed, no library RNG).
    Sobol: the unscrambled Sobol' sequence of scipy (Joe-Kuo direction numbers, fixed by its
    definition) with a seeded random digital shift (XOR of the 32-bit coordinates), which keeps
    its net property and makes the design depend on the seed only.
    """
    n, d = design.samples, len(design.dims)
    seed = np.uint64(design.seed)
    dims = np.arange(d, dtype=np.uint64)
    if design.sampler == "lhs":
        strata = permutation(n, seed, P_LHS_STRATA, dims)            # (d, n)
        jitter = uniform(seed, P_LHS_JITTER, dims[:, None], np.arange(n, dtype=np.uint64))
        return ((strata + jitter) / n).T
    try:
        from scipy.stats import qmc
    except ImportError:
        raise SettingsError("--sample sobol needs scipy: pip install 'agentcomm[design]' "
                            "(or use --sample lhs:N, which needs nothing)") from None
    raw = qmc.Sobol(d, scramble=False, bits=32).random(n)
    ints = np.floor(raw * 2.0**32).astype(np.uint64)
    shift = (uniform(seed, P_SOBOL_SHIFT, dims) * 2.0**32).astype(np.uint64)
    return (ints ^ shift[None, :]).astype(np.float64) / 2.0**32


def _sampled_severity(name: str, u: float) -> float:
    """A unit coordinate to a severity: integer dimensions take each of 0..max with equal
    probability; continuous ones are rounded (6 digits) so labels stay short and exact."""
    d = DIMENSIONS[name]
    if d.integer:
        return int(min(math.floor(u * (d.maximum + 1)), d.maximum))
    return round(u * d.maximum, 6)


def design_points(design: Design) -> list[DesignPoint]:
    """Every point of the design in order (duplicates kept; the conditions deduplicate)."""
    out: list[DesignPoint] = []
    if design.sampler is None:
        for block in design.blocks:
            for ks in _factorial(block):
                sev = {n: DIMENSIONS[n].severity(k) for n, k in ks.items()}
                out.append(DesignPoint(sev, {n: float(k) for n, k in ks.items()}))
        return out
    for row in unit_points(design):
        sev = {n: _sampled_severity(n, float(u)) for n, u in zip(design.dims, row, strict=True)}
        lvl = {n: round((LEVELS - 1) * float(v) / DIMENSIONS[n].maximum, 6)
               for n, v in sev.items()}
        out.append(DesignPoint(sev, lvl))
    return out


def point_settings(point: DesignPoint, base: ChannelSettings) -> ChannelSettings:
    return replace(base, **{DIMENSIONS[n].field: v for n, v in point.severity.items()})


def levels_of(channel: ChannelSettings) -> dict[str, tuple[float, float]]:
    """(severity, level) of every dimension in a channel; level 10 * severity / maximum."""
    out = {}
    for name, d in DIMENSIONS.items():
        v = getattr(channel, d.field)
        lvl = (LEVELS - 1) * v / d.maximum
        out[name] = (float(v), float(round(lvl)) if abs(lvl - round(lvl)) < 1e-9 else
                     round(lvl, 6))
    return out


#: Extra columns of a design run's results.csv: every dimension's severity and level.
DESIGN_FIELDS = [f"{n}{suffix}" for n in ALL_DIMS for suffix in ("_severity", "_level")]


def design_columns(channel: ChannelSettings) -> list[float]:
    """The :data:`DESIGN_FIELDS` values of one channel."""
    lv = levels_of(channel)
    return [x for n in ALL_DIMS for x in lv[n]]
