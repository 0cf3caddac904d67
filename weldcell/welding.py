"""The welding state machine (SPEC §3), pure numpy, no MuJoCo.

Per arc:   UNWELDED -> IN_PROGRESS (robot i, progress 0..1) -> WELDED (final).
Per robot: free (``robot_arc == -1``) -> welding arc j -> free at arc j's end.

- A free robot captures arc j when its centre comes within ``capture_radius_m``
  of arc j's start and the arc is UNWELDED (not welded, not being welded).
  "Comes within" is tested along the path the robot took during the control
  step (:meth:`ArcGeometry.swept_start_distances` over the physics substeps),
  not only where it stands at the end: a robot passing over a start at speed
  captures it. When several robots or arcs compete, the closest pair wins first.
- While welding, the robot moves along the seam at ``weld_speed_mps``
  (the paper's assumption 1) and its actions are ignored.
- At the end point the arc is WELDED and can never be welded again
  (assumption 2); the robot is free, standing at the end point.

:func:`advance` and :func:`capture` update a :class:`WeldState` in place and
return what happened, so the task can move the robots and tests can check
each transition by hand.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from weldcell.geometry import pairwise_distances

UNWELDED, IN_PROGRESS, WELDED = 0, 1, 2
"""Arc status codes (``WeldState.arc_status``)."""

FREE = -1
"""``WeldState.robot_arc`` value of a robot that is not welding."""


@dataclass(frozen=True)
class ArcGeometry:
    """The arcs' endpoints as arrays, for vectorised distance tests."""

    starts: np.ndarray
    """(m, 2) start points, metres."""
    ends: np.ndarray
    """(m, 2) end points, metres."""
    lengths: np.ndarray = field(init=False)
    """(m,) seam lengths, metres."""
    directions: np.ndarray = field(init=False)
    """(m, 2) unit vectors from start to end."""

    def __post_init__(self) -> None:
        delta = self.ends - self.starts
        lengths = np.linalg.norm(delta, axis=1)
        object.__setattr__(self, "lengths", lengths)
        object.__setattr__(self, "directions", delta / lengths[:, None])

    @classmethod
    def from_arcs(cls, arcs) -> ArcGeometry:
        return cls(np.array([a.start for a in arcs], float), np.array([a.end for a in arcs], float))

    def start_distances(self, positions: np.ndarray) -> np.ndarray:
        """(n, m) distance from each position to each arc's start."""
        return pairwise_distances(positions, self.starts)

    def swept_start_distances(self, path: np.ndarray) -> np.ndarray:
        """(n, m) closest approach of each robot's path to each arc's start.

        ``path`` (K + 1, n, 2) holds the robots' positions at the start of a
        control step and after each of its K physics substeps; between two of
        them a robot moves in a straight line (one semi-implicit Euler substep),
        so this is the distance from each start to a polyline.
        """
        a, b = path[:-1, :, None, :], path[1:, :, None, :]  # (K, n, 1, 2) segment ends
        ab = b - a
        ap = self.starts[None, None, :, :] - a  # (K, n, m, 2)
        length2 = (ab * ab).sum(axis=-1)
        t = np.clip((ap * ab).sum(axis=-1) / np.where(length2 > 0.0, length2, 1.0), 0.0, 1.0)
        gap = ap - t[..., None] * ab
        return np.hypot(gap[..., 0], gap[..., 1]).min(axis=0)

    def point(self, arc: np.ndarray, progress: np.ndarray) -> np.ndarray:
        """Points at ``progress`` (0..1) along arcs ``arc`` -> (len(arc), 2)."""
        return self.starts[arc] + progress[:, None] * (self.ends[arc] - self.starts[arc])


@dataclass
class WeldState:
    """Status of every arc and every robot."""

    arc_status: np.ndarray
    """(m,) int: UNWELDED, IN_PROGRESS or WELDED."""
    arc_robot: np.ndarray
    """(m,) int: the robot welding (or that welded) the arc, -1 if none."""
    arc_progress: np.ndarray
    """(m,) float in [0, 1]: fraction of the seam done."""
    robot_arc: np.ndarray
    """(n,) int: the arc robot i is welding, FREE (-1) if none."""

    @classmethod
    def initial(cls, n_robots: int, n_arcs: int) -> WeldState:
        return cls(
            arc_status=np.full(n_arcs, UNWELDED, np.int64),
            arc_robot=np.full(n_arcs, -1, np.int64),
            arc_progress=np.zeros(n_arcs),
            robot_arc=np.full(n_robots, FREE, np.int64),
        )

    def copy(self) -> WeldState:
        return WeldState(self.arc_status.copy(), self.arc_robot.copy(), self.arc_progress.copy(), self.robot_arc.copy())

    @property
    def welding(self) -> np.ndarray:
        """(n,) bool: robot i is welding (sa(i, t) of eq. 4)."""
        return self.robot_arc != FREE

    @property
    def arcs_welded(self) -> int:
        return int(np.count_nonzero(self.arc_status == WELDED))

    @property
    def all_welded(self) -> bool:
        return bool((self.arc_status == WELDED).all())


def advance(state: WeldState, geometry: ArcGeometry, dt_s: float, weld_speed_mps: float) -> list[tuple[int, int]]:
    """Move every welding robot ``weld_speed_mps * dt_s`` along its seam.

    Returns the (robot, arc) pairs that finished this step: those arcs are
    WELDED and those robots FREE.
    """
    if state.robot_arc.max() == FREE:
        return []
    robots = np.flatnonzero(state.robot_arc != FREE)
    arcs = state.robot_arc[robots]
    progress = state.arc_progress[arcs] + weld_speed_mps * dt_s / geometry.lengths[arcs]
    state.arc_progress[arcs] = np.minimum(progress, 1.0)
    done = progress >= 1.0 - 1e-9
    finished = list(zip(robots[done].tolist(), arcs[done].tolist()))
    state.arc_status[arcs[done]] = WELDED
    state.robot_arc[robots[done]] = FREE
    return finished


def capture(state: WeldState, d_start: np.ndarray, capture_radius_m: float) -> list[tuple[int, int]]:
    """Free robots within ``capture_radius_m`` of an UNWELDED arc's start begin welding it.

    ``d_start`` (n, m) is each robot's distance to each arc's start
    (:meth:`ArcGeometry.start_distances`). Closest (robot, arc) pairs are
    matched first (ties: lower robot, then lower arc index), each robot and
    each arc at most once. Returns the new (robot, arc) pairs.
    """
    if np.minimum.reduce(d_start, axis=None) > capture_radius_m:
        return []  # the common case: nobody is near any start
    near = d_start <= capture_radius_m
    near &= (state.robot_arc == FREE)[:, None]
    near &= (state.arc_status == UNWELDED)[None, :]
    near_r, near_a = np.nonzero(near)
    if near_r.size == 0:
        return []
    order = np.lexsort((near_a, near_r, d_start[near_r, near_a]))
    captured: list[tuple[int, int]] = []
    for k in order:
        r, a = int(near_r[k]), int(near_a[k])
        if state.robot_arc[r] != FREE or state.arc_status[a] != UNWELDED:
            continue  # taken by a closer pair this step
        captured.append((r, a))
        state.robot_arc[r] = a
        state.arc_status[a] = IN_PROGRESS
        state.arc_robot[a] = r
        state.arc_progress[a] = 0.0
    return captured


def claimable(state: WeldState) -> np.ndarray:
    """(m,) bool: arcs that are neither welded nor being welded."""
    return state.arc_status == UNWELDED
