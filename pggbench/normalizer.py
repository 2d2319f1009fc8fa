"""Running mean/std normaliser for observations and goals (float64 sums, as in baselines' HER)."""

from __future__ import annotations

import numpy as np
import torch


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
        """Tensors and ints only, so a checkpoint loads with torch.load(weights_only=True)."""
        return {
            "sum": torch.from_numpy(self.sum.copy()),
            "sumsq": torch.from_numpy(self.sumsq.copy()),
            "count": int(self.count),
        }

    def load_state_dict(self, state: dict) -> None:
        # tensors; numpy arrays in checkpoints written before 2026-12-16
        self.sum = torch.as_tensor(state["sum"], dtype=torch.float64).numpy().copy()
        self.sumsq = torch.as_tensor(state["sumsq"], dtype=torch.float64).numpy().copy()
        self.count = int(state["count"])
        if self.count:
            self.update(np.empty((0, self.size)))
