"""Full-Comm, Compressed-Comm and Event-Triggered (SPEC.md §5)."""

from __future__ import annotations

import numpy as np

from agentcomm.core import EncodeContext, Outgoing
from agentcomm.methods.base import F32_BITS, Q4_BITS, Stateless, single_copy
from agentcomm.wire import quantize4


class FullComm(Stateless):
    """Every step, one float32 copy of the full vector."""

    name = "full"

    def encode(self, vectors: np.ndarray, ctx: EncodeContext) -> Outgoing:
        return single_copy(vectors, np.ones(vectors.shape[:2], dtype=bool), F32_BITS)


class CompressedComm(Stateless):
    """4-bit quantization to 15 levels, two elements per byte: 8x fewer bits per copy, so a
    copy survives far more bandwidth collapse (D3 keeps floor(C / 4) elements)."""

    name = "compressed"

    def encode(self, vectors: np.ndarray, ctx: EncodeContext) -> Outgoing:
        return single_copy(quantize4(vectors), np.ones(vectors.shape[:2], dtype=bool), Q4_BITS)


class EventTriggered(Stateless):
    """Sends a full copy only when the vector's L1 norm exceeds ``threshold`` (0.5 published).

    With one-hot directives and non-empty detection grids the norm is at least 1, so it sends
    whenever there is something to say; the measured send fraction is reported as load.
    """

    name = "event"

    def __init__(self, threshold: float = 0.5) -> None:
        if threshold < 0:
            raise ValueError(f"threshold {threshold} must be >= 0")
        self.threshold = threshold

    def encode(self, vectors: np.ndarray, ctx: EncodeContext) -> Outgoing:
        # Non-negative vectors (every built-in task's) are their own absolute values: one fast
        # pass (min) instead of a temporary; the sums and so the decisions are the same.
        # (NaN fails ``>= 0`` and takes the general form.)
        norm = (vectors.sum(axis=-1) if vectors.size and vectors.min() >= 0
                else np.abs(vectors).sum(axis=-1))
        return single_copy(vectors, norm > self.threshold, F32_BITS)

    def params(self):
        return {"threshold": self.threshold}
