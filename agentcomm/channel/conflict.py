"""D6 read per message (``--conflict-mode message``): whole messages carry conflicting evidence.

The paper names two kinds of structured noise, "false positives" and "incorrect positions".
SPEC.md applies both per element (:func:`agentcomm.channel.rules.apply_conflict`), so at 4 % a
400-element message gets about 16 false positives.  This reading corrupts a handed copy with
probability sigma, as one event:

* *incorrect positions*: every positive of the copy moves to another kept cell (never its own);
* *false positives*: as many false positives as the copy has positives (at least one), each of
  the copy's own magnitude (its maximum; 1.0, the top of the message range, for an all-zero
  copy), on kept cells that were zero.

Which kind is one fair draw; a copy without positives can only get false positives.  Every draw
is keyed by the copy's identity (seed, link, send step, copy), so a stale repeat carries the
same corruption as the first time it was handed, as for the element reading.
"""

from __future__ import annotations

import numpy as np

from agentcomm.draws import integers, purpose, uniform

P_MESSAGE = purpose("conflict-message")
P_KIND = purpose("conflict-message-kind")
P_MOVE = purpose("conflict-message-move")
P_ADD = purpose("conflict-message-add")


def message_hit(seed, link, step, copy, p) -> np.ndarray:
    """True where a copy is corrupted (probability ``p``); arguments broadcast."""
    return uniform(seed, P_MESSAGE, link, step, copy) < np.asarray(p)


def corrupt_rows(content: np.ndarray, n_kept: np.ndarray, seed: np.ndarray, link: np.ndarray,
                 step: np.ndarray, copy: np.ndarray) -> np.ndarray:
    """Corrupt every row of ``content`` (N, D) as one message each; returns a new array.

    ``n_kept``, ``seed``, ``link``, ``step``, ``copy`` are (N,) and name each row's copy.
    """
    out = content.copy()
    n = out.shape[0]
    if n == 0:
        return out
    d = out.shape[1]
    kept = np.minimum(np.asarray(n_kept, dtype=np.int64), d)
    u64 = lambda a: np.asarray(a).astype(np.uint64)  # noqa: E731
    seed, link, step, copy = u64(seed), u64(link), u64(step), u64(copy)
    inside = np.arange(d)[None, :] < kept[:, None]
    positive = (content > 0) & inside
    n_pos = positive.sum(axis=1)
    move = (uniform(seed, P_KIND, link, step, copy) < 0.5) & (n_pos > 0) & (kept > 1)
    # Incorrect positions: each positive at column c goes to a uniform other kept cell.
    rows, cols = np.nonzero(positive & move[:, None])
    if rows.size:
        k = kept[rows]
        cell = integers(k - 1, seed[rows], P_MOVE, link[rows], step[rows], copy[rows],
                        cols.astype(np.uint64))
        cell = cell + (cell >= cols)          # skip the positive's own cell
        values = content[rows, cols]
        out[rows, cols] = 0.0
        np.maximum.at(out, (rows, cell), values)
    # False positives: as many as the copy has positives, of its own magnitude, on zero cells.
    for r in np.flatnonzero(~move):
        free = np.flatnonzero(~positive[r] & inside[r])
        if free.size == 0:
            continue
        count = max(int(n_pos[r]), 1)
        top = float(content[r].max())
        magnitude = top if top > 0 else 1.0
        pick = integers(free.size, seed[r], P_ADD, link[r], step[r], copy[r],
                        np.arange(count, dtype=np.uint64))
        cells = free[pick]
        out[r, cells] = np.maximum(out[r, cells], magnitude)
    return out
