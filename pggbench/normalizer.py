"""Running mean/std normaliser for observations and goals (float64 sums, as in baselines' HER)."""

from __future__ import annotations

import numpy as np


class Normalizer:
    """Normalises x to clip((x - mean) / std, -clip, clip), with std floored at eps."""

    def __init__(self, size: int, eps: float = 0.01, clip: float = 5.0):
        self.size, self.eps, self.clip = size, eps, clip
        self.sum = np.zeros(size, np.float64)
        self.sumsq = np.zeros(size, np.float64)
        self.count = 0
        self.mean = np.zeros(size, np.float32)
        self.std = np.ones(size, np.float32)

    def update(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64).reshape(-1, self.size)
        self.sum += x.sum(axis=0)
        self.sumsq += np.square(x).sum(axis=0)
        self.count += x.shape[0]
        mean = self.sum / self.count
        var = np.maximum(self.eps**2, self.sumsq / self.count - np.square(mean))
        self.mean = mean.astype(np.float32)
        self.std = np.sqrt(var).astype(np.float32)

    def normalize(self, x: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """float32 result; with `out` (float32, x's shape, may be x itself) written in place."""
        out = np.subtract(x, self.mean, out=out)
        np.divide(out, self.std, out=out)
        return np.clip(out, -self.clip, self.clip, out=out).astype(np.float32, copy=False)

    def state_dict(self) -> dict:
        return {"sum": self.sum.copy(), "sumsq": self.sumsq.copy(), "count": self.count}

    def load_state_dict(self, state: dict) -> None:
        self.sum, self.sumsq, self.count = state["sum"].copy(), state["sumsq"].copy(), state["count"]
        if self.count:
            self.update(np.empty((0, self.size)))
