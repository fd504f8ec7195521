"""Linear-increasing depth discretisation (LID) of ISO's depth branch.

As ``bin_depths(..., mode="LID")`` in ``iso/models/modules.py`` (hongxiaoy/ISO 12d30d2).

ISO (``modules.py::bin_depths``, after CaDDN / Center3D) uses N = 64 bins over [d_min, d_max] = [0, 10] m,
the same for NYUv2 and Occ-ScanNet::

    bin_size = 2 (d_max - d_min) / (N (N + 1))            # 20 / (64 * 65) ~ 4.8077 mm
    l(d)     = -0.5 + 0.5 sqrt(1 + 8 (d - d_min) / bin_size)
    idx(d)   = floor(l(d)); invalid (l < 0, l > N, or non-finite) -> N  (the dropped bin)
    edge_k   = d_min + bin_size k (k + 1) / 2,  k = 0..N    (edge_N = d_max)
    width_k  = edge_{k+1} - edge_k = bin_size (k + 1)

As the official code, the floor is a cast to int64 *after* the invalid values were replaced, so
``l`` in [N, N+1) (which only ``d == d_max`` reaches inside the range) also maps to N.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

N_BINS: int = 64
DEPTH_MIN: float = 0.0
DEPTH_MAX: float = 10.0


@dataclass(frozen=True)
class LIDBins:
    """The LID bin layout (defaults: ISO's 64 bins over 0-10 m)."""

    n_bins: int = N_BINS
    depth_min: float = DEPTH_MIN
    depth_max: float = DEPTH_MAX

    @property
    def bin_size(self) -> float:
        """``2 (d_max - d_min) / (N (N + 1))`` metres."""
        return 2.0 * (self.depth_max - self.depth_min) / (self.n_bins * (self.n_bins + 1))

    def edges(self) -> np.ndarray:
        """(N + 1,) float64 bin edges ``d_min + bin_size k (k + 1) / 2``."""
        k = np.arange(self.n_bins + 1, dtype=np.float64)
        return self.depth_min + self.bin_size * k * (k + 1) / 2.0

    def centres(self) -> np.ndarray:
        """(N,) float64 bin mid-points ``(edge_k + edge_{k+1}) / 2`` (used to read a depth off a distribution)."""
        e = self.edges()
        return (e[:-1] + e[1:]) / 2.0

    def continuous_index(self, depth: torch.Tensor) -> torch.Tensor:
        """``l(d) = -0.5 + 0.5 sqrt(1 + 8 (d - d_min) / bin_size)`` (float, NaN for d below d_min - bin/8)."""
        return -0.5 + 0.5 * torch.sqrt(1.0 + 8.0 * (depth - self.depth_min) / self.bin_size)

    def index(self, depth: torch.Tensor) -> torch.Tensor:
        """int64 bin index of each depth; invalid (``l < 0``, ``l > N``, non-finite) -> N (as ``bin_depths``)."""
        level = self.continuous_index(depth)
        invalid = (level < 0) | (level > self.n_bins) | ~torch.isfinite(level)
        level = torch.where(invalid, torch.full_like(level, float(self.n_bins)), level)
        return level.to(torch.int64)  # truncation == floor here: every kept value is >= 0

    def index_np(self, depth: np.ndarray) -> np.ndarray:
        """numpy twin of :meth:`index` (float64 arithmetic)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            level = -0.5 + 0.5 * np.sqrt(1.0 + 8.0 * (np.asarray(depth, np.float64) - self.depth_min) / self.bin_size)
        invalid = (level < 0) | (level > self.n_bins) | ~np.isfinite(level)
        return np.where(invalid, self.n_bins, np.floor(np.where(invalid, 0, level))).astype(np.int64)

    def expected_depth(self, probs: torch.Tensor, dim: int = 1) -> torch.Tensor:
        """Depth read off a distribution over bins: ``sum_k P_k centre_k`` along ``dim`` (keeps the dim)."""
        centres = torch.as_tensor(self.centres(), dtype=probs.dtype, device=probs.device)
        shape = [1] * probs.dim()
        shape[dim] = self.n_bins
        return (probs * centres.view(shape)).sum(dim=dim, keepdim=True)


DEFAULT_BINS = LIDBins()
