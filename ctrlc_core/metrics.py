"""Evaluation metrics. Angles in degrees at this interface (they are reported to users)."""

from __future__ import annotations

from itertools import permutations

import numpy as np


def direction_angles_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 3) and (M, 3) directions -> (N, M) angles in degrees between the lines they span
    (sign ignored: a VP direction is known only up to sign)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    a = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-300)
    b = b / np.maximum(np.linalg.norm(b, axis=1, keepdims=True), 1e-300)
    return np.degrees(np.arccos(np.clip(np.abs(a @ b.T), 0.0, 1.0)))


def matched_direction_errors_deg(predicted: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """One-to-one matching of predicted to true directions minimising the summed angle.

    (N, 3), (M, 3) with small N, M (VPs) -> (min(N, M),) angles in degrees, in predicted order.
    """
    cost = direction_angles_deg(predicted, truth)
    n, m = cost.shape
    if n == 0 or m == 0:
        return np.zeros(0)
    rows = range(n)
    best = None
    for cols in permutations(range(m), min(n, m)):
        pairs = list(zip(rows, cols)) if n <= m else list(zip(cols, rows))
        errs = np.array([cost[i, j] for i, j in pairs])
        if best is None or errs.sum() < best.sum():
            best = errs
    return best
