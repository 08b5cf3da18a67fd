"""Grid mechanics shared by the tasks: moves, directives, random walks (SPEC.md §4).

Cells are indexed ``i = row * G + col``.  Moves: 0 up, 1 down, 2 left, 3 right, 4 stay (only
chosen by an agent standing on its directive's cell).  Positions are clipped at the border.
"""

from __future__ import annotations

import numpy as np

from agentcomm.draws import integers, purpose
from agentcomm.rows import count_true

P_WALK = purpose("random-walk")
P_TIE = purpose("argmax-tie")
MOVES = np.array([[-1, 0], [1, 0], [0, -1], [0, 1], [0, 0]], dtype=np.int64)
STAY = 4
#: A directive is read when the received vector's maximum reaches this (SPEC.md §4, NAV).
DIRECTIVE_THRESHOLD = 0.5


def cells(pos: np.ndarray, g: int) -> np.ndarray:
    """(..., 2) row/col positions -> (...) cell indices."""
    return pos[..., 0] * g + pos[..., 1]


def positions(cell: np.ndarray, g: int) -> np.ndarray:
    """(...) cell indices -> (..., 2) row/col positions."""
    cell = np.asarray(cell, dtype=np.int64)
    out = np.empty(cell.shape + (2,), dtype=np.int64)
    np.divmod(cell, g, out=(out[..., 0], out[..., 1]))  # (one call: np.stack is slow to call)
    return out


def apply_moves(pos: np.ndarray, moves: np.ndarray, g: int) -> np.ndarray:
    out = pos + MOVES[moves]
    np.maximum(out, 0, out=out)  # a clip, in place (np.clip costs more to call than to run)
    np.minimum(out, g - 1, out=out)
    return out


def random_walk(seeds: np.ndarray, agents: np.ndarray, step: int) -> np.ndarray:
    """(E, n) uniformly random moves among the four directions."""
    return integers(4, np.asarray(seeds, np.uint64)[:, None], P_WALK,
                    np.asarray(agents, np.uint64)[None, :], step)


def random_walks(seeds: np.ndarray, agents: np.ndarray, n_steps: int) -> np.ndarray:
    """(T, E, n) :func:`random_walk` of every step ``0..T-1`` in one call: the same draws
    (each is a pure function of its keys), made once per batch instead of once per step."""
    return integers(4, np.asarray(seeds, np.uint64)[None, :, None], P_WALK,
                    np.asarray(agents, np.uint64)[None, None, :],
                    np.arange(n_steps, dtype=np.uint64)[:, None, None])


def toward(pos: np.ndarray, target_cell: np.ndarray, g: int) -> np.ndarray:
    """One move toward the target: the axis with the larger gap first (rows on a tie)."""
    tgt = positions(np.maximum(target_cell, 0), g)
    dr = tgt[..., 0] - pos[..., 0]
    dc = tgt[..., 1] - pos[..., 1]
    vertical = (np.abs(dr) >= np.abs(dc)) & (dr != 0)
    move = np.where(dc > 0, 3, 2)
    move = np.where(dc == 0, STAY, move)
    return np.where(vertical, np.where(dr > 0, 1, 0), move)


def decode_directive(received: np.ndarray, seeds: np.ndarray, agents: np.ndarray,
                     step: int) -> np.ndarray:
    """(E, n, D) received views -> (E, n) target cells; -1 means "no directive".

    ``argmax`` with ties broken by the episode's draws (SPEC.md §4): with ``m`` maximal
    elements, one draw ``k`` in {0..m-1} from (seed, agent, step) picks the k-th of them in
    cell order.  Ties are rare (conflicting evidence makes them), so only rows that may have
    one are examined.
    """
    d = received.shape[-1]
    flat = received.reshape(-1, d)  # (a view: the received views are contiguous)
    target = flat.argmax(axis=-1)
    # The peak by one flat take (take_along_axis builds index grids first).
    peak = flat.reshape(-1).take(np.arange(0, flat.size, d) + target)
    target, peak = target.reshape(received.shape[:-1]), peak.reshape(received.shape[:-1])
    # Vectors are in [0, 1]: a row whose sum is its peak has one non-zero element and no tie.
    # Row sums by a matrix product (BLAS: ~2x np.sum).  Rounding cannot hide a tie: a tie makes
    # the sum at least twice the peak.
    sums = (flat @ np.ones(d, dtype=received.dtype)).reshape(peak.shape)
    maybe = (sums > peak) & (peak >= DIRECTIVE_THRESHOLD)
    if maybe.any():
        ei, ai = np.nonzero(maybe)
        rows = flat.take(np.flatnonzero(maybe), axis=0)
        ties = rows == peak[ei, ai][:, None]
        count = count_true(ties)
        k = integers(count, np.asarray(seeds, np.uint64)[ei], P_TIE,
                     np.asarray(agents, np.uint64)[ai], step)
        # The k-th maximum of each row: flat positions of all ties in row order, one picked
        # per row (only the picked ones are turned back into cells).
        picked = np.flatnonzero(ties)[np.cumsum(count) - count + k]
        target[ei, ai] = picked - np.arange(len(ei)) * d
    return np.where(peak >= DIRECTIVE_THRESHOLD, target, -1)


def one_hot(cell: np.ndarray, d: int) -> np.ndarray:
    """(...) cells (-1: none) -> (..., d) float32 one-hot vectors (all zeros for -1)."""
    out = np.zeros(cell.shape + (d,), dtype=np.float32)
    idx = np.nonzero(cell >= 0)
    out[idx + (cell[idx],)] = 1.0
    return out


def manhattan(pos: np.ndarray, cell: np.ndarray, g: int) -> np.ndarray:
    tgt = positions(np.maximum(cell, 0), g)
    return np.abs(tgt - pos).sum(axis=-1)
