"""Travel time along a planned path under eq. (1)'s bounds: |v| <= 1 and |u| <= 1 per axis.

The model (a documented, conservative bound on the true minimum time):

- The robot follows the path geometrically; only its speed along the path is
  chosen, time-optimally (the classical forward-backward speed profile).
- On a straight piece with unit direction (c_x, c_y), the per-axis bounds
  allow path speed ``v_max / max(|c_x|, |c_y|)`` and path acceleration
  ``u_max / max(|c_x|, |c_y|)`` (so a diagonal is sqrt(2) times faster).
- On an arc of radius R the direction turns, so we use the Euclidean bounds,
  which imply the per-axis ones: speed <= v_max, centripetal and tangential
  acceleration each <= u_max / sqrt(2), hence speed <= sqrt(R u_max / sqrt(2)).
- A path starts and ends at rest: the simulator leaves a robot at rest at the
  end of a seam, and the planner asks it to stop on the next start (in the
  simulator a robot may capture an arc within the capture radius and at any
  speed, so real legs can be a little shorter). Where two pieces meet at a
  corner (direction change > 1 mrad) the robot stops too.

For a straight leg of length L along an axis this is the bang-bang rest-to-rest
time: ``2 sqrt(L)`` when L <= 1 m, else ``L + 1`` seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from weldcell.planning.geometry import Path, Piece, Segment

CORNER_RAD = 1e-3
"""Direction change above which two pieces meet at a corner, where the robot must stop."""


@dataclass(frozen=True)
class MotionLimits:
    """The bounds of eq. (1) (mass 1 kg, so force = acceleration)."""

    v_max_mps: float = 1.0
    """Speed bound per axis, m/s (eq. 1: v in [-1, 1])."""
    u_max_mps2: float = 1.0
    """Acceleration bound per axis, m/s^2 (eq. 1: u in [-1, 1], mass 1 kg)."""

    def scaled(self, factor: float) -> MotionLimits:
        """The same limits times ``factor`` (a tracking controller keeps some authority in reserve)."""
        return MotionLimits(self.v_max_mps * factor, self.u_max_mps2 * factor)


def piece_limits(piece: Piece, limits: MotionLimits) -> tuple[float, float]:
    """(speed bound m/s, acceleration bound m/s^2) along ``piece``."""
    if isinstance(piece, Segment):
        d = np.subtract(piece.end, piece.start)
        norm = float(np.hypot(*d))
        f = 1.0 if norm == 0.0 else max(abs(d[0]), abs(d[1])) / norm
        return limits.v_max_mps / f, limits.u_max_mps2 / f
    a = limits.u_max_mps2 / math.sqrt(2.0)
    return min(limits.v_max_mps, math.sqrt(piece.radius_m * a)), a


def _direction(piece: Piece, at_end: bool) -> np.ndarray:
    if isinstance(piece, Segment):
        d = np.subtract(piece.end, piece.start)
        return d / max(float(np.hypot(*d)), 1e-300)
    angle = piece.start_angle + (piece.sweep if at_end else 0.0)
    sign = 1.0 if piece.sweep >= 0 else -1.0
    return sign * np.array([-math.sin(angle), math.cos(angle)])


class SpeedProfile:
    """The time-optimal speed along a path under :class:`MotionLimits` (see the module docstring)."""

    def __init__(self, path: Path, limits: MotionLimits = MotionLimits()) -> None:
        self.path = path
        pieces = [p for p in path.pieces if p.length_m > 0.0]
        self.lengths = np.array([p.length_m for p in pieces], float)
        bounds = [piece_limits(p, limits) for p in pieces]
        self.v_lim = np.array([b[0] for b in bounds], float)
        self.a_lim = np.array([b[1] for b in bounds], float)
        self.offsets = np.concatenate([[0.0], np.cumsum(self.lengths)])
        n = len(pieces)
        # Speed bound at each joint between pieces: 0 at both ends and at corners.
        node_lim = np.zeros(n + 1)
        for i in range(1, n):
            turn = float(_direction(pieces[i - 1], True) @ _direction(pieces[i], False))
            smooth = turn >= math.cos(CORNER_RAD)
            node_lim[i] = min(self.v_lim[i - 1], self.v_lim[i]) if smooth else 0.0
        w = node_lim.copy()
        w[0] = 0.0
        for i in range(n):  # forward: how fast we can be, accelerating from the start
            w[i + 1] = min(w[i + 1], math.sqrt(w[i] ** 2 + 2.0 * self.a_lim[i] * self.lengths[i]))
        for i in range(n - 1, -1, -1):  # backward: how fast we may be, still able to stop
            w[i] = min(w[i], math.sqrt(w[i + 1] ** 2 + 2.0 * self.a_lim[i] * self.lengths[i]))
        self.node_speed = w
        times = [self._piece_time(i) for i in range(n)]
        self.piece_times = np.array(times, float)
        self.time_offsets = np.concatenate([[0.0], np.cumsum(self.piece_times)])

    @property
    def length_m(self) -> float:
        return float(self.offsets[-1])

    @property
    def duration_s(self) -> float:
        return float(self.time_offsets[-1])

    def _piece_time(self, i: int) -> float:
        length, v, a = self.lengths[i], self.v_lim[i], self.a_lim[i]
        w_in, w_out = self.node_speed[i], self.node_speed[i + 1]
        peak = min(v, math.sqrt(max(0.0, (2.0 * a * length + w_in**2 + w_out**2) / 2.0)))
        if peak <= 0.0:
            return 0.0
        accel = (peak**2 - w_in**2) / (2.0 * a)
        decel = (peak**2 - w_out**2) / (2.0 * a)
        cruise = max(0.0, length - accel - decel)
        return (peak - w_in) / a + (peak - w_out) / a + cruise / peak

    def speed_at(self, s: float) -> float:
        """Profile speed (m/s) at arc length ``s`` (m) from the path's start."""
        if len(self.lengths) == 0:
            return 0.0
        s = min(max(s, 0.0), self.length_m)
        i = int(min(np.searchsorted(self.offsets, s, side="right") - 1, len(self.lengths) - 1))
        local = s - self.offsets[i]
        a = self.a_lim[i]
        up = math.sqrt(self.node_speed[i] ** 2 + 2.0 * a * local)
        down = math.sqrt(max(0.0, self.node_speed[i + 1] ** 2 + 2.0 * a * (self.lengths[i] - local)))
        return min(self.v_lim[i], up, down)


def travel_time_s(path: Path, limits: MotionLimits = MotionLimits()) -> float:
    """Minimum time (s) to follow ``path`` from rest to rest under the model above."""
    return SpeedProfile(path, limits).duration_s


def straight_rest_to_rest_s(length_m: float, v_max_mps: float = 1.0, u_max_mps2: float = 1.0) -> float:
    """Bang-bang (-coast-bang) time for a straight rest-to-rest move with scalar bounds."""
    if length_m <= v_max_mps**2 / u_max_mps2:
        return 2.0 * math.sqrt(length_m / u_max_mps2)
    return length_m / v_max_mps + v_max_mps / u_max_mps2
