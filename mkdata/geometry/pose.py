"""Similarity (Umeyama) alignment between point sets, used for the weak-perspective head pose."""

from __future__ import annotations

import numpy as np


def similarity_transform(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """Least-squares ``target ~ scale * R @ source + t`` (Umeyama 1991).

    Args:
        source: (N, 3) points.
        target: (N, 3) corresponding points.
        weights: optional (N,) non-negative weights.

    Returns:
        (R, t, scale): (3, 3) proper rotation, (3,) translation and positive scale.
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if source.shape != target.shape or source.ndim != 2 or source.shape[1] != 3:
        raise ValueError(f"expected two (N, 3) arrays, got {source.shape} and {target.shape}")
    w = np.ones(len(source)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    mu_s = w @ source
    mu_t = w @ target
    s0 = source - mu_s
    t0 = target - mu_t
    cov = (t0 * w[:, None]).T @ s0
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0
    rotation = u @ sign @ vt
    variance = float(w @ (s0**2).sum(axis=1))
    scale = float(np.trace(np.diag(d) @ sign) / variance)
    translation = mu_t - scale * rotation @ mu_s
    return rotation, translation, scale
