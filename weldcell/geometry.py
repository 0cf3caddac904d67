"""Plane geometry shared by the scene checks, the generator, the rewards and the planner (metres).

Points are (2,) arrays, sets of points (k, 2). Pure numpy; nothing here
knows about robots or arcs.
"""

from __future__ import annotations

import numpy as np


def pairwise_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) Euclidean distances between two sets of 2-D points."""
    delta = b[None, :, :] - a[:, None, :]
    return np.hypot(delta[..., 0], delta[..., 1])


def point_segment_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance from point ``p`` to the segment a-b (a != b)."""
    d = b - a
    t = float(np.clip(np.dot(p - a, d) / np.dot(d, d), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * d)))


def segment_distance(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> float:
    """Shortest distance between segments a-b and c-d (0 when they cross)."""

    def orient(p, q, r) -> float:
        return float((q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0]))

    if orient(a, b, c) * orient(a, b, d) < 0 and orient(c, d, a) * orient(c, d, b) < 0:
        return 0.0
    return min(
        point_segment_distance(a, c, d),
        point_segment_distance(b, c, d),
        point_segment_distance(c, a, b),
        point_segment_distance(d, a, b),
    )


def segment_clearance(a: np.ndarray, b: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(k,) distance from each disk centre to segment a-b, minus the disk's radius (<0: it crosses)."""
    if len(centers) == 0:
        return np.zeros(0)
    d = b - a
    dd = float(d @ d)
    t = np.zeros(len(centers)) if dd == 0.0 else np.clip((centers - a) @ d / dd, 0.0, 1.0)
    closest = a + t[:, None] * d
    return np.linalg.norm(centers - closest, axis=1) - radii
