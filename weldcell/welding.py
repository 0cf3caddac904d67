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

Every array may carry leading batch axes: one cell is ``(m,)``/``(n,)``, a
batch of B cells ``(B, m)``/``(B, n)`` (:class:`weldcell.cells.WeldCells`).
The rules are written once, over those axes; the single-cell envs are the
case B = 1. :func:`advance` and :func:`capture` update a :class:`WeldState`
in place and return, per robot, the arc it finished or captured (-1 for
none), so the task can move the robots and tests can check each transition
by hand (:func:`pairs` lists them as (robot, arc)).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


UNWELDED, IN_PROGRESS, WELDED = 0, 1, 2
"""Arc status codes (``WeldState.arc_status``)."""

FREE = -1
"""``WeldState.robot_arc`` value of a robot that is not welding."""


@dataclass(frozen=True)
class ArcGeometry:
    """The arcs' endpoints as arrays, for vectorised distance tests (optionally with leading batch axes)."""

    starts: np.ndarray
    """(..., m, 2) start points, metres."""
    ends: np.ndarray
    """(..., m, 2) end points, metres."""
    lengths: np.ndarray = field(init=False)
    """(..., m) seam lengths, metres."""
    directions: np.ndarray = field(init=False)
    """(..., m, 2) unit vectors from start to end."""

    def __post_init__(self) -> None:
        delta = self.ends - self.starts
        lengths = np.hypot(delta[..., 0], delta[..., 1])
        object.__setattr__(self, "lengths", lengths)
        object.__setattr__(self, "directions", delta / lengths[..., None])

    @classmethod
    def from_arcs(cls, arcs) -> ArcGeometry:
        return cls(np.array([a.start for a in arcs], float).reshape(-1, 2), np.array([a.end for a in arcs], float).reshape(-1, 2))

    def cell(self, b: int) -> ArcGeometry:
        """Cell ``b`` of a batched geometry."""
        return ArcGeometry(self.starts[b], self.ends[b])

    def start_distances(self, positions: np.ndarray) -> np.ndarray:
        """(..., n, m) distance from each position (..., n, 2) to each arc's start."""
        delta = self.starts[..., None, :, :] - positions[..., :, None, :]
        return np.hypot(delta[..., 0], delta[..., 1])

    def swept_start_distances(self, path: np.ndarray) -> np.ndarray:
        """(..., n, m) closest approach of each robot's path to each arc's start.

        ``path`` (..., K + 1, n, 2) holds the robots' positions at the start of a
        control step and after each of its K physics substeps (:func:`path_distances`).
        """
        paths = np.moveaxis(path, -2, -3)[..., :, None, :, :]  # (..., n, 1, K + 1, 2)
        return path_distances(paths, self.starts[..., None, :, :])


    def point(self, arc: np.ndarray, progress: np.ndarray) -> np.ndarray:
        """Points at ``progress`` (0..1) along arcs ``arc`` of one cell -> (len(arc), 2)."""
        return self.starts[arc] + progress[:, None] * (self.ends[arc] - self.starts[arc])


def path_distances(path: np.ndarray, point: np.ndarray) -> np.ndarray:
    """Closest approach of polylines ``path`` (..., K + 1, 2) to points ``point`` (..., 2); broadcasts.

    A path holds a robot's positions at the start of a control step and after
    each physics substep; between two of them the robot moves in a straight
    line (one semi-implicit Euler substep), so this is the exact distance from
    the point to the path it swept.
    """
    a, b = path[..., :-1, :], path[..., 1:, :]
    ab = b - a
    ap = point[..., None, :] - a
    length2 = (ab * ab).sum(axis=-1)
    t = np.clip((ap * ab).sum(axis=-1) / np.where(length2 > 0.0, length2, 1.0), 0.0, 1.0)
    gap = ap - t[..., None] * ab
    return np.hypot(gap[..., 0], gap[..., 1]).min(axis=-1)


@dataclass
class WeldState:
    """Status of every arc and every robot (optionally with leading batch axes)."""

    arc_status: np.ndarray
    """(..., m) int: UNWELDED, IN_PROGRESS or WELDED."""
    arc_robot: np.ndarray
    """(..., m) int: the robot welding (or that welded) the arc, -1 if none."""
    arc_progress: np.ndarray
    """(..., m) float in [0, 1]: fraction of the seam done."""
    robot_arc: np.ndarray
    """(..., n) int: the arc robot i is welding, FREE (-1) if none."""

    @classmethod
    def initial(cls, n_robots: int, n_arcs: int, batch: tuple[int, ...] = ()) -> WeldState:
        return cls(
            arc_status=np.full((*batch, n_arcs), UNWELDED, np.int64),
            arc_robot=np.full((*batch, n_arcs), -1, np.int64),
            arc_progress=np.zeros((*batch, n_arcs)),
            robot_arc=np.full((*batch, n_robots), FREE, np.int64),
        )

    def copy(self) -> WeldState:
        return WeldState(self.arc_status.copy(), self.arc_robot.copy(), self.arc_progress.copy(), self.robot_arc.copy())

    def cell(self, b: int) -> WeldState:
        """Cell ``b`` of a batched state, as views: writes go through to the batch."""
        return WeldState(self.arc_status[b], self.arc_robot[b], self.arc_progress[b], self.robot_arc[b])

    def restart(self, cells: np.ndarray) -> None:
        """Cells ``cells`` (index or mask over the batch axis) back to the initial state."""
        self.arc_status[cells] = UNWELDED
        self.arc_robot[cells] = -1
        self.arc_progress[cells] = 0.0
        self.robot_arc[cells] = FREE

    @property
    def welding(self) -> np.ndarray:
        """(..., n) bool: robot i is welding (sa(i, t) of eq. 4)."""
        return self.robot_arc != FREE

    @property
    def welded_count(self) -> np.ndarray | int:
        """Arcs welded: an int for one cell, (B,) for a batch."""
        welded = self.arc_status == WELDED
        # np.count_nonzero with an axis goes through Python; a sum of bools is one C call.
        return int(np.count_nonzero(welded)) if welded.ndim == 1 else np.add.reduce(welded, axis=-1, dtype=np.int64)

    @property
    def arcs_welded(self) -> int:
        """Arcs welded in one cell."""
        return int(np.count_nonzero(self.arc_status == WELDED))

    @property
    def all_welded(self) -> bool:
        return bool((self.arc_status == WELDED).all())


_NOTHING: dict[tuple[int, ...], np.ndarray] = {}


def _nothing(shape: tuple[int, ...]) -> np.ndarray:
    """A read-only all-FREE result of ``shape`` (nobody finished or captured), made once per shape."""
    result = _NOTHING.get(shape)
    if result is None:
        result = _NOTHING[shape] = np.full(shape, FREE, np.int64)
        result.setflags(write=False)
    return result


def _flat(state: WeldState) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(C, m), (C, m), (C, m), (C, n) views of a state with any leading axes (C cells)."""
    m, n = state.arc_status.shape[-1], state.robot_arc.shape[-1]
    return (
        state.arc_status.reshape(-1, m), state.arc_robot.reshape(-1, m),
        state.arc_progress.reshape(-1, m), state.robot_arc.reshape(-1, n),
    )


def advance(state: WeldState, geometry: ArcGeometry, dt_s: float, weld_speed_mps: float) -> np.ndarray:
    """Move every welding robot ``weld_speed_mps * dt_s`` along its seam.

    Returns (..., n) int: the arc each robot finished this step, -1 for none.
    Those arcs are WELDED and those robots FREE.
    """
    if np.maximum.reduce(state.robot_arc, axis=None, initial=FREE) == FREE:
        return _nothing(state.robot_arc.shape)  # the common case: nobody welds
    status, _, progress, robot_arc = _flat(state)
    lengths = geometry.lengths.reshape(-1, progress.shape[1])
    cell, robot = np.nonzero(robot_arc != FREE)
    arc = robot_arc[cell, robot]
    now = progress[cell, arc] + weld_speed_mps * dt_s / lengths[cell if len(lengths) > 1 else 0, arc]
    progress[cell, arc] = np.minimum(now, 1.0)
    finished = np.full(robot_arc.shape, FREE, np.int64)
    done = now >= 1.0 - 1e-9
    if done.any():
        cell, robot, arc = cell[done], robot[done], arc[done]
        status[cell, arc] = WELDED
        robot_arc[cell, robot] = FREE
        finished[cell, robot] = arc
    return finished.reshape(state.robot_arc.shape)


def capture(state: WeldState, d_start: np.ndarray, capture_radius_m: float) -> np.ndarray:
    """Free robots within ``capture_radius_m`` of an UNWELDED arc's start begin welding it.

    ``d_start`` (..., n, m) is each robot's distance to each arc's start
    (:meth:`ArcGeometry.start_distances`). Closest (robot, arc) pairs are
    matched first (ties: lower robot, then lower arc index), each robot and
    each arc at most once per cell. Returns (..., n) int: the arc each robot
    captured, -1 for none.
    """
    if d_start.size == 0 or np.minimum.reduce(d_start, axis=None) > capture_radius_m:
        return _nothing(state.robot_arc.shape)  # the common case: nobody is near any start
    captured = np.full(state.robot_arc.shape, FREE, np.int64)
    status, arc_robot, progress, robot_arc = _flat(state)
    n, m = robot_arc.shape[1], status.shape[1]
    near = d_start.reshape(-1, n, m) <= capture_radius_m
    near &= (robot_arc == FREE)[:, :, None]
    near &= (status == UNWELDED)[:, None, :]
    if not near.any():
        return _nothing(state.robot_arc.shape)
    # Greedy matching, all cells at once: each round takes every cell's closest remaining pair (argmin
    # over the flattened (robot, arc) grid picks the lower robot, then the lower arc, among equals).
    left = np.where(near, d_start.reshape(-1, n, m), np.inf)
    out = captured.reshape(-1, n)
    for _ in range(min(n, m)):
        flat = left.reshape(len(left), -1)
        best = flat.argmin(axis=1)
        cell = np.flatnonzero(np.isfinite(flat[np.arange(len(flat)), best]))
        if cell.size == 0:
            break
        robot, arc = np.divmod(best[cell], m)
        out[cell, robot] = arc
        robot_arc[cell, robot] = arc
        status[cell, arc] = IN_PROGRESS
        arc_robot[cell, arc] = robot
        progress[cell, arc] = 0.0
        left[cell, robot, :] = np.inf
        left[cell, :, arc] = np.inf
    return captured


def pairs(per_robot: np.ndarray) -> list[tuple[int, int]]:
    """The (robot, arc) pairs of one cell's :func:`advance` or :func:`capture` result."""
    robots = np.flatnonzero(per_robot != FREE)
    return list(zip(robots.tolist(), per_robot[robots].tolist()))


def claimable(state: WeldState) -> np.ndarray:
    """(..., m) bool: arcs that are neither welded nor being welded."""
    return state.arc_status == UNWELDED
