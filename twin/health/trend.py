"""A trend you can explain: the Theil-Sen line through a metric's recent samples (the median
of the slopes between every pair, then the median offset), and where it meets a limit.

Robust where a least-squares fit is not: up to ~29 % of the samples may be wild (a grip on a
dusty piece, a reading taken as the pump stalled) before the slope moves, and no sample
weighs more than another. A metric that does not trend meets no limit."""

from __future__ import annotations

import numpy as np

from ..errors import InvalidInput


def theil_sen(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(slope, intercept) of the Theil-Sen line through (x, y): the median of the slopes over
    every pair with distinct x, and the median of y - slope x. InvalidInput for fewer than
    two distinct x, or lengths that differ, or values that are not finite."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise InvalidInput(f"x and y must be 1-D and of one length, got {x.shape} and {y.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise InvalidInput("x and y must be finite")
    i, j = np.triu_indices(len(x), 1)
    dx = x[j] - x[i]
    keep = dx != 0.0
    if not keep.any():
        raise InvalidInput("a trend needs at least two distinct x")
    slope = float(np.median((y[j] - y[i])[keep] / dx[keep]))
    return slope, float(np.median(y - slope * x))


def crossing(slope: float, intercept: float, limit: float, worse: float) -> float | None:
    """Where the line `slope` x + `intercept` reaches `limit`, moving in the direction
    `worse` (+1: the metric grows worse as it rises, -1: as it falls); None when it does not
    move that way."""
    if slope * worse <= 0.0:
        return None
    return (limit - intercept) / slope
