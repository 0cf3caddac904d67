"""Local observations, one row per robot (the paper's assumption 3).

Each robot sees itself, the state of every arc (assumption 3: arcs are
accessible to all robots), and only the neighbours and obstacles within the
sensing radius. Neighbours and obstacles sit in fixed-size slots (every other
robot in index order, every obstacle in file order); a slot out of range has
``visible = 0`` and zeros elsewhere. Positions are relative to the robot.

Row layout for n robots, m arcs, k obstacles (``observation_layout`` gives the
slices by name)::

    self        6  = x, y, vx, vy, welding (0/1), progress of own seam (0..1)
    arcs        7m = per arc: start - p (2), end - p (2), welded, welded-by-other-now, welded-by-me-now
    neighbours  6(n-1) = per other robot: visible, p_j - p (2), v_j - v (2), radius
    obstacles   4k = per obstacle: visible, p_Ok - p (2), radius

A neighbour is visible when its centre is within the sensing radius; an
obstacle when its surface is (centre distance - radius <= sensing radius).

Everything here works on a batch of B cells at once (leading axis B; one
cell is B = 1), with each cell's own layout.
"""

from __future__ import annotations

import numpy as np

from weldcell.rewards import other_robots
from weldcell.welding import FREE, IN_PROGRESS, WELDED, WeldState

SELF_SIZE, ARC_SIZE, NEIGHBOUR_SIZE, OBSTACLE_SIZE = 6, 7, 6, 4
ARC_WELDED, ARC_WELDED_BY_OTHER, ARC_WELDED_BY_ME = 4, 5, 6
"""Columns of an arc's status flags within its ARC_SIZE block (after start - p and end - p)."""


def observation_size(n_robots: int, n_arcs: int, n_obstacles: int) -> int:
    return SELF_SIZE + ARC_SIZE * n_arcs + NEIGHBOUR_SIZE * (n_robots - 1) + OBSTACLE_SIZE * n_obstacles


def observation_layout(n_robots: int, n_arcs: int, n_obstacles: int) -> dict[str, slice]:
    """Name -> slice of one robot's observation row."""
    sizes = {
        "self": SELF_SIZE,
        "arcs": ARC_SIZE * n_arcs,
        "neighbours": NEIGHBOUR_SIZE * (n_robots - 1),
        "obstacles": OBSTACLE_SIZE * n_obstacles,
    }
    layout, start = {}, 0
    for name, size in sizes.items():
        layout[name] = slice(start, start + size)
        start += size
    return layout


class Proximity:
    """Relative positions (and neighbours' relative velocities) and distances at one instant, for B cells.

    Computed once per step: the observation (slots and masks) and the rewards
    (eqs. 4 and 5) both read it. Arc starts and ends (interleaved) and obstacle
    centres are one stacked target array, the other robots another, so this
    is a handful of numpy calls whatever the scene size or the batch.
    """

    __slots__ = ("rel_fixed", "rel_neighbour", "d_start", "d_obstacle", "d_neighbour", "state")

    def __init__(self, positions: np.ndarray, velocities: np.ndarray, fixed_targets: np.ndarray, others: np.ndarray, m: int) -> None:
        self.state = state = np.concatenate((positions, velocities), axis=-1)
        """(B, n, 4) x, y, vx, vy of every robot."""
        self.rel_fixed = rel = fixed_targets[:, None, :, :] - positions[:, :, None, :]
        """(B, n, 2m + k, 2): arc 0 start, arc 0 end, arc 1 start, ..., then obstacle centres, relative to each robot."""
        self.rel_neighbour = state[:, others] - state[:, :, None, :]
        """(B, n, n-1, 4) relative position and velocity of every other robot, in neighbour-slot order."""
        dist = np.hypot(rel[..., 0], rel[..., 1])
        self.d_start = dist[..., 0 : 2 * m : 2]
        """(B, n, m) distance d(i, j, t) of eq. (4)."""
        self.d_obstacle = dist[..., 2 * m :]
        """(B, n, k) ||p_i - p_Ok|| of eq. (5)."""
        self.d_neighbour = np.hypot(self.rel_neighbour[..., 0], self.rel_neighbour[..., 1])
        """(B, n, n-1) distance to every other robot."""


class LocalObserver:
    """Builds the (B, n, obs_dim) observations; index arrays and buffers are made once.

    The layout arrays (``arc_starts`` (B, m, 2), ``arc_ends``, ``robot_radii``
    (B, n), ``obstacle_centers`` (B, k, 2), ``obstacle_radii`` (B, k)) are the
    caller's; call :meth:`set_layout` after changing them (a cell's new layout).
    """

    def __init__(
        self,
        arc_starts: np.ndarray,
        arc_ends: np.ndarray,
        robot_radii: np.ndarray,
        obstacle_centers: np.ndarray,
        obstacle_radii: np.ndarray,
        sensing_radius_m: float,
    ) -> None:
        self.sensing_radius_m = float(sensing_radius_m)
        self.B, self.n = robot_radii.shape
        self.m, self.k = arc_starts.shape[1], obstacle_radii.shape[1]
        B, n, m, k = self.B, self.n, self.m, self.k
        self.others = other_robots(n)
        """others[i] = indices of every robot but i, in index order (the neighbour slots)."""
        self.size = observation_size(n, m, k)
        self.layout = observation_layout(n, m, k)
        self._robot_index = np.arange(n)[:, None]
        self._cell_index = np.arange(B)[:, None]
        # One float32 buffer, written in place through views shaped like the slots.
        self._obs = np.zeros((B, n, self.size), np.float32)
        L = self.layout
        self._self = self._obs[..., L["self"]]
        self._arcs = self._obs[..., L["arcs"]].reshape(B, n, m, ARC_SIZE)
        self._neighbours = self._obs[..., L["neighbours"]].reshape(B, n, n - 1, NEIGHBOUR_SIZE)
        self._obstacles = self._obs[..., L["obstacles"]].reshape(B, n, k, OBSTACLE_SIZE)
        # Slot templates: the constant entries (visible = 1, radius) are written once; the mask multiplies.
        self._neighbour_slots = np.zeros((B, n, n - 1, NEIGHBOUR_SIZE))
        self._neighbour_slots[..., 0] = 1.0
        self._obstacle_slots = np.zeros((B, n, k, OBSTACLE_SIZE))
        self._obstacle_slots[..., 0] = 1.0
        self._fixed_targets = np.zeros((B, 2 * m + k, 2))
        self.set_layout(arc_starts, arc_ends, robot_radii, obstacle_centers, obstacle_radii)

    def set_layout(self, arc_starts, arc_ends, robot_radii, obstacle_centers, obstacle_radii) -> None:
        """Read every cell's layout (at start, and when a cell draws a new random layout)."""
        B, m = self.B, self.m
        self._fixed_targets[:, : 2 * m] = np.stack([arc_starts, arc_ends], axis=2).reshape(B, 2 * m, 2)
        self._fixed_targets[:, 2 * m :] = obstacle_centers
        self._neighbour_slots[..., 5] = robot_radii[:, self.others]
        self._obstacle_slots[..., 3] = obstacle_radii[:, None, :]
        self._obstacle_reach = self.sensing_radius_m + obstacle_radii[:, None, :]

    def proximity(self, positions: np.ndarray, velocities: np.ndarray) -> Proximity:
        """For (B, n, 2) positions and velocities."""
        return Proximity(positions, velocities, self._fixed_targets, self.others, self.m)

    def __call__(self, state: WeldState, prox: Proximity, state_changed: bool = True, anyone_welding: bool = True) -> np.ndarray:
        """The (B, n, obs_dim) float32 observations for weld ``state`` (B cells) and robot ``prox``imity.

        ``state_changed`` False says no robot started or finished welding since the last call, so the
        welding flags and the arcs' status flags written then are still right (they are kept);
        ``anyone_welding`` False says no robot welds, so no seam progress is shown.
        """
        B, n, m = self.B, self.n, self.m
        welding = state.robot_arc != FREE
        me = self._self
        me[..., 0:4] = prox.state
        if anyone_welding:  # else the progress column stays 0 (written when the last welder finished)
            me[..., 5] = np.where(welding, state.arc_progress[self._cell_index, state.robot_arc], 0.0)
        elif state_changed:
            me[..., 5] = 0.0

        # Arcs: endpoints relative to each robot, and status as three flags.
        arcs = self._arcs
        arcs[..., 0:4] = prox.rel_fixed[:, :, : 2 * m].reshape(B, n, m, 4)
        if state_changed:
            me[..., 4] = welding
            arcs[..., ARC_WELDED] = (state.arc_status == WELDED)[:, None, :]
            in_progress = (state.arc_status == IN_PROGRESS)[:, None, :]
            mine = in_progress & (state.arc_robot[:, None, :] == self._robot_index)
            arcs[..., ARC_WELDED_BY_OTHER] = in_progress ^ mine
            arcs[..., ARC_WELDED_BY_ME] = mine

        # Neighbours in fixed slots, masked beyond the sensing radius (visible flag 0, zeros).
        if n > 1:
            self._neighbour_slots[..., 1:5] = prox.rel_neighbour
            visible = prox.d_neighbour <= self.sensing_radius_m
            np.multiply(self._neighbour_slots, visible[..., None], out=self._neighbours, casting="unsafe")

        # Obstacles in fixed slots, masked when their surface is beyond the sensing radius.
        if self.k:
            self._obstacle_slots[..., 1:3] = prox.rel_fixed[:, :, 2 * m :]
            visible = prox.d_obstacle <= self._obstacle_reach
            np.multiply(self._obstacle_slots, visible[..., None], out=self._obstacles, casting="unsafe")
        return self._obs.copy()
