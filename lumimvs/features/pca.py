"""Principal component analysis of per-pixel features over all pixels of all views."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lumimvs.io.files import write_json_atomic


@dataclass
class PCA:
    """``y = (x - mean) @ components.T``.

    Attributes:
        mean: ``(D,)``.
        components: ``(k, D)`` orthonormal rows, by decreasing variance.
        explained_variance: ``(k,)`` variance along each component.
        total_variance: trace of the covariance (all ``D`` directions).
    """

    mean: np.ndarray
    components: np.ndarray
    explained_variance: np.ndarray
    total_variance: float

    def transform(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mean) @ self.components.T).astype(np.float32)

    def to_dict(self) -> dict:
        return {"mean": self.mean.tolist(), "components": self.components.tolist(),
                "explained_variance": self.explained_variance.tolist(), "total_variance": self.total_variance,
                "explained_fraction": float(self.explained_variance.sum() / max(self.total_variance, 1e-30))}

    def save(self, path: str | Path) -> Path:
        return write_json_atomic(path, self.to_dict())


def fit_pca(x: np.ndarray, n_components: int, max_samples: int = 500_000, seed: int = 0) -> PCA:
    """PCA of the rows of ``x (N, D)`` (a seeded subsample of ``max_samples`` rows if larger)."""
    if x.ndim != 2 or len(x) < 2:
        raise ValueError(f"need at least two feature vectors (N, D), got shape {x.shape}")
    if not 1 <= n_components <= x.shape[1]:
        raise ValueError(f"n_components must be in 1..{x.shape[1]}, got {n_components}")
    if len(x) > max_samples:
        x = x[np.random.default_rng(seed).choice(len(x), max_samples, replace=False)]
    x = x.astype(np.float64)
    mean = x.mean(axis=0)
    cov = np.cov(x - mean, rowvar=False).reshape(x.shape[1], x.shape[1])
    val, vec = np.linalg.eigh(cov)
    order = np.argsort(val)[::-1][:n_components]
    comps = vec[:, order].T
    # a deterministic sign: the largest entry of each component is positive
    comps *= np.sign(comps[np.arange(len(comps)), np.argmax(np.abs(comps), axis=1)])[:, None]
    return PCA(mean, comps, np.maximum(val[order], 0.0), float(np.trace(cov)))
