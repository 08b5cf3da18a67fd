"""Row operations of the in-process hot loop that numpy's boolean indexing does slowly.

A sweep step copies (episodes x links x 400) float32 vectors between the channel's ring, its
stale memory and the methods' buffers under a row mask; ``a[mask] = b[mask]`` gathers the
selected rows into a temporary and scatters them back, and is the same work when every row is
selected (the common case).  Pure: no I/O, no state.
"""

from __future__ import annotations

import numpy as np


def copy_rows(dst: np.ndarray, src: np.ndarray, mask: np.ndarray) -> None:
    """``dst[mask] = src[mask]`` over the leading axes of ``mask``, in place, cheaper: a plain
    copy when every row is selected, one gather and scatter of flat row indices otherwise."""
    if mask.all():
        dst[...] = src
        return
    if not dst.flags.c_contiguous:  # a reshape would copy: write through the mask instead
        dst[mask] = src[mask]
        return
    rows = np.flatnonzero(mask)
    if rows.size:
        tail = dst.shape[mask.ndim:]
        dst.reshape((-1,) + tail)[rows] = src.reshape((-1,) + tail)[rows]


def weighted_max(w: np.ndarray, content: np.ndarray) -> np.ndarray:
    """``(w[..., None] * content).max(axis=2)`` for (E, R, K) weights and (E, R, K, D) rows,
    one sender at a time: the same products and the same maxima in the same order, without
    the (E, R, K, D) temporary."""
    if content.shape[2] == 0:
        return (w[..., None] * content).max(axis=2)  # numpy's error for an empty reduction
    out = w[:, :, 0, None] * content[:, :, 0]
    tmp = np.empty_like(out)
    for k in range(1, content.shape[2]):
        np.multiply(w[:, :, k, None], content[:, :, k], out=tmp)
        np.maximum(out, tmp, out=out)
    return out


def count_true(mask: np.ndarray) -> np.ndarray:
    """``np.count_nonzero(mask, axis=-1)`` of a boolean array, as int64, cheaper: a bool is one
    byte holding 0 or 1, so a contiguous row of a multiple of 8 of them is counted by the
    population count of its 64-bit words (numpy's axis count casts every element first)."""
    d = mask.shape[-1] if mask.ndim else 0
    if (mask.dtype == np.bool_ and d and d % 8 == 0 and mask.flags.c_contiguous
            and hasattr(np, "bitwise_count")):
        return np.bitwise_count(mask.view(np.uint64)).sum(axis=-1, dtype=np.int64)
    return np.count_nonzero(mask, axis=-1).astype(np.int64, copy=False)
