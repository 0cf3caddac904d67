"""Shortest obstacle-free paths in the plane among round obstacles.

Method: the *tangent visibility graph* (also called the reduced visibility
graph for disks). A shortest path among disks is a chain of straight pieces
tangent to the disks and of arcs along the disks' boundaries, so the graph

- nodes: the query points (robot starts, arc endpoints) and every tangent
  point on every disk: point-to-disk tangents and the four bitangents
  (two outer, two inner) of every pair of disks;
- edges: each tangent segment that no disk's interior crosses, and, on each
  disk, the boundary arc between two angularly adjacent tangent points when
  no other disk covers it;

contains the exact shortest path, and Dijkstra (``scipy.sparse.csgraph``)
finds it. This stays exact when disks overlap: where two disks cross, the
corner points are convex for the free space, so a shortest path never bends
there. The workspace walls are a box for the robot's centre; the box is
convex and each disk's boundary meets it only at convex corners too, so
dropping every tangent point and arc outside the box keeps the graph exact.

Everything is in metres; the disks are the obstacles already inflated by the
robot's radius (and a safety margin), so the robot is a point here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from weldcell.geometry import segment_clearance

TOLERANCE_M = 1e-9
"""Slack for touching: a tangent segment touches its disk at distance r (up to rounding)."""

_TWO_PI = 2.0 * math.pi

Box = tuple[float, float] | tuple[np.ndarray, np.ndarray]
"""(lo, hi) bounds of the robot's centre: two numbers for both axes, or two (2,) arrays, one bound per axis (x, y)."""


@dataclass(frozen=True)
class Segment:
    """A straight piece of a path."""

    start: tuple[float, float]
    """Start point, metres."""
    end: tuple[float, float]
    """End point, metres."""

    @property
    def length_m(self) -> float:
        return math.dist(self.start, self.end)

    def sample(self, step_m: float) -> np.ndarray:
        """Points from start to end (both included) at most ``step_m`` apart -> (k, 2)."""
        k = max(1, math.ceil(self.length_m / step_m))
        t = np.linspace(0.0, 1.0, k + 1)[:, None]
        return (1.0 - t) * np.asarray(self.start) + t * np.asarray(self.end)


@dataclass(frozen=True)
class CircleArc:
    """A piece of a path along a disk's boundary."""

    center: tuple[float, float]
    """Disk centre, metres."""
    radius_m: float
    """Disk radius (the inflated obstacle), metres."""
    start_angle: float
    """Angle of the start point seen from the centre, radians."""
    sweep: float
    """Signed angle swept, radians (positive: counter-clockwise)."""

    @property
    def length_m(self) -> float:
        return self.radius_m * abs(self.sweep)

    @property
    def start(self) -> tuple[float, float]:
        return _on_circle(self.center, self.radius_m, self.start_angle)

    @property
    def end(self) -> tuple[float, float]:
        return _on_circle(self.center, self.radius_m, self.start_angle + self.sweep)

    def sample(self, step_m: float) -> np.ndarray:
        """Points on the arc (both ends included) at most ``step_m`` apart along it -> (k, 2)."""
        k = max(1, math.ceil(self.length_m / step_m))
        angles = self.start_angle + np.linspace(0.0, self.sweep, k + 1)
        return np.asarray(self.center) + self.radius_m * np.stack([np.cos(angles), np.sin(angles)], axis=1)


Piece = Segment | CircleArc


@dataclass(frozen=True)
class Path:
    """An obstacle-free path: straight pieces and boundary arcs, joined end to end."""

    pieces: tuple[Piece, ...]
    """The pieces in travel order (empty for a path from a point to itself)."""
    start: tuple[float, float]
    """Start point, metres."""
    end: tuple[float, float]
    """End point, metres."""

    @property
    def length_m(self) -> float:
        return float(sum(p.length_m for p in self.pieces))

    def sample(self, step_m: float = 0.005) -> np.ndarray:
        """The path as points at most ``step_m`` apart (exact points on arcs) -> (k, 2)."""
        if not self.pieces:
            return np.array([self.start, self.end], float)
        chunks = [self.pieces[0].sample(step_m)]
        chunks += [p.sample(step_m)[1:] for p in self.pieces[1:]]
        return np.concatenate(chunks)


def _on_circle(center: tuple[float, float], radius: float, angle: float) -> tuple[float, float]:
    return (center[0] + radius * math.cos(angle), center[1] + radius * math.sin(angle))


def _ccw(angle: float) -> float:
    return angle % _TWO_PI


def _arc_free(i: int, a0: float, sweep: float, centers: np.ndarray, radii: np.ndarray, box: Box) -> bool:
    """True when the counter-clockwise arc on disk i from a0 over ``sweep`` leaves every other disk and the box."""
    c, r = centers[i], radii[i]
    # Box: the arc's extreme points are its ends and any axis direction it passes.
    lo, hi = box
    for k in range(4):
        axis_angle = k * math.pi / 2
        if _ccw(axis_angle - a0) <= sweep:
            p = c + r * np.array([math.cos(axis_angle), math.sin(axis_angle)])
            if np.any(p < lo - TOLERANCE_M) or np.any(p > hi + TOLERANCE_M):
                return False
    for j in range(len(centers)):
        if j == i:
            continue
        d = float(np.linalg.norm(centers[j] - c))
        rj = radii[j]
        if d >= r + rj - TOLERANCE_M or d + rj <= r + TOLERANCE_M:
            continue  # disjoint, or disk j inside disk i: it cannot cover i's boundary
        if d + r <= rj:
            return False  # disk i lies inside disk j
        # Disk j covers the angular window theta +- phi of circle i.
        theta = math.atan2(centers[j][1] - c[1], centers[j][0] - c[0])
        phi = math.acos(max(-1.0, min(1.0, (r * r + d * d - rj * rj) / (2 * r * d))))
        lo_w = _ccw(theta - phi - a0)
        width = 2 * phi
        # Window [lo_w, lo_w + width] (mod 2 pi) against arc [0, sweep].
        if lo_w < sweep - TOLERANCE_M or lo_w + width > _TWO_PI + TOLERANCE_M:
            return False
    return True


class TangentGraph:
    """The tangent visibility graph of a set of disks and query points, with all-pairs shortest paths.

    ``points`` (p, 2) are the places paths start and end; ``centers`` (k, 2)
    and ``radii`` (k,) the inflated obstacles; ``box`` the (lo, hi) bounds of
    the robot's centre (:data:`Box`: the same on both axes, or per axis). :meth:`path` and :meth:`distances` answer
    queries between the points.
    """

    def __init__(
        self,
        points: np.ndarray,
        centers: np.ndarray,
        radii: np.ndarray,
        box: Box = (-math.inf, math.inf),
    ) -> None:
        self.points = np.asarray(points, float).reshape(-1, 2)
        self.centers = np.asarray(centers, float).reshape(-1, 2)
        self.radii = np.asarray(radii, float).reshape(-1)
        self.box = box
        self._positions: list[np.ndarray] = [p for p in self.points]
        self._circle_of: list[int] = [-1] * len(self.points)
        self._angle_of: list[float] = [0.0] * len(self.points)
        self._edges: dict[tuple[int, int], tuple[float, Piece]] = {}
        self._build()
        self._solve()

    # --- construction -----------------------------------------------------

    def _inside_box(self, p: np.ndarray) -> bool:
        lo, hi = self.box
        return bool(np.all(p >= lo - TOLERANCE_M) and np.all(p <= hi + TOLERANCE_M))

    def _tangent_node(self, circle: int, angle: float) -> int | None:
        p = self.centers[circle] + self.radii[circle] * np.array([math.cos(angle), math.sin(angle)])
        if not self._inside_box(p):
            return None
        self._positions.append(p)
        self._circle_of.append(circle)
        self._angle_of.append(_ccw(angle))
        return len(self._positions) - 1

    def _add_segment(self, u: int, v: int) -> None:
        a, b = self._positions[u], self._positions[v]
        if np.any(segment_clearance(a, b, self.centers, self.radii) < -TOLERANCE_M):
            return
        length = float(np.linalg.norm(b - a))
        self._offer(u, v, length, Segment(tuple(a), tuple(b)))

    def _offer(self, u: int, v: int, length: float, piece: Piece) -> None:
        key = (u, v) if u < v else (v, u)
        if key not in self._edges or length < self._edges[key][0]:
            # Stored oriented from key[0] to key[1].
            if key != (u, v):
                piece = _reverse(piece)
            self._edges[key] = (length, piece)

    def _build(self) -> None:
        c, r = self.centers, self.radii
        k = len(c)
        # Point-to-point straight lines.
        for u in range(len(self.points)):
            for v in range(u + 1, len(self.points)):
                self._add_segment(u, v)
        # Point-to-disk tangents.
        for u, p in enumerate(self.points):
            for i in range(k):
                d = float(np.linalg.norm(p - c[i]))
                if d <= r[i] + TOLERANCE_M:
                    continue  # on or inside the disk: no tangent (and no way out)
                alpha = math.atan2(p[1] - c[i][1], p[0] - c[i][0])
                beta = math.acos(r[i] / d)
                for sign in (1.0, -1.0):
                    node = self._tangent_node(i, alpha + sign * beta)
                    if node is not None:
                        self._add_segment(u, node)
        # Disk-to-disk bitangents: outer (same side) and inner (crossing between).
        for i in range(k):
            for j in range(i + 1, k):
                d = float(np.linalg.norm(c[j] - c[i]))
                theta = math.atan2(c[j][1] - c[i][1], c[j][0] - c[i][0])
                pairs = []
                if d > abs(r[i] - r[j]) + TOLERANCE_M:
                    phi = math.acos((r[i] - r[j]) / d)
                    pairs += [(theta + phi, theta + phi), (theta - phi, theta - phi)]
                if d > r[i] + r[j] + TOLERANCE_M:
                    phi = math.acos((r[i] + r[j]) / d)
                    pairs += [(theta + phi, theta + phi + math.pi), (theta - phi, theta - phi + math.pi)]
                for ai, aj in pairs:
                    u = self._tangent_node(i, ai)
                    v = self._tangent_node(j, aj)
                    if u is not None and v is not None:
                        self._add_segment(u, v)
        # Boundary arcs between angularly adjacent tangent points on each disk.
        for i in range(k):
            nodes = sorted((self._angle_of[n], n) for n in range(len(self._positions)) if self._circle_of[n] == i)
            if len(nodes) < 2:
                continue
            for idx, (a0, u) in enumerate(nodes):
                a1, v = nodes[(idx + 1) % len(nodes)]
                sweep = _ccw(a1 - a0)
                if _arc_free(i, a0, sweep, c, r, self.box):
                    arc = CircleArc((float(c[i][0]), float(c[i][1])), float(r[i]), a0, sweep)
                    self._offer(u, v, r[i] * sweep, arc)

    def _solve(self) -> None:
        n = len(self._positions)
        if self._edges:
            keys = np.array(list(self._edges.keys()))
            # A tiny floor keeps zero-length edges (coincident tangent points) in the sparse graph.
            weights = np.array([max(w, 1e-12) for w, _ in self._edges.values()])
            graph = coo_matrix((weights, (keys[:, 0], keys[:, 1])), shape=(n, n)).tocsr()
        else:
            graph = coo_matrix((n, n)).tocsr()
        p = len(self.points)
        dist, pred = dijkstra(graph, directed=False, indices=np.arange(p), return_predecessors=True)
        self._dist = dist[:, :p]
        self._pred = pred

    # --- queries ----------------------------------------------------------

    def distances(self) -> np.ndarray:
        """(p, p) shortest obstacle-free path lengths between the points (inf: unreachable)."""
        return self._dist.copy()

    def distance(self, u: int, v: int) -> float:
        return float(self._dist[u, v])

    def path(self, u: int, v: int) -> Path | None:
        """The shortest path from point ``u`` to point ``v`` (None when none exists)."""
        start, end = tuple(map(float, self.points[u])), tuple(map(float, self.points[v]))
        if u == v:
            return Path((), start, end)
        if not math.isfinite(self._dist[u, v]):
            return None
        nodes = [v]
        while nodes[-1] != u:
            nodes.append(int(self._pred[u, nodes[-1]]))
        nodes.reverse()
        pieces = []
        for a, b in zip(nodes[:-1], nodes[1:]):
            if a < b:
                piece = self._edges[(a, b)][1]
            else:
                piece = _reverse(self._edges[(b, a)][1])
            if piece.length_m > 0.0:
                pieces.append(piece)
        return Path(tuple(pieces), start, end)


def _reverse(piece: Piece) -> Piece:
    if isinstance(piece, Segment):
        return Segment(piece.end, piece.start)
    return CircleArc(piece.center, piece.radius_m, piece.start_angle + piece.sweep, -piece.sweep)


def shortest_path(
    start: np.ndarray,
    goal: np.ndarray,
    centers: np.ndarray,
    radii: np.ndarray,
    box: Box = (-math.inf, math.inf),
) -> Path | None:
    """The shortest path from ``start`` to ``goal`` around the disks (None if there is none)."""
    graph = TangentGraph(np.array([start, goal], float), centers, radii, box)
    return graph.path(0, 1)
