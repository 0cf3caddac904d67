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
"""

from __future__ import annotations

import numpy as np

from weldcell.rewards import other_robots
from weldcell.welding import FREE, IN_PROGRESS, WELDED, ArcGeometry, WeldState

SELF_SIZE, ARC_SIZE, NEIGHBOUR_SIZE, OBSTACLE_SIZE = 6, 7, 6, 4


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
    """Relative positions and distances at one instant, computed once per step.

    The observation (slots and masks) and the rewards (eqs. 4 and 5) both read
    these, so each pairwise distance is computed once.
    """

    __slots__ = ("rel_start", "rel_end", "d_start", "rel_obstacle", "d_obstacle", "rel_neighbour", "d_neighbour")

    def __init__(self, positions: np.ndarray, geometry: ArcGeometry, obstacle_centers: np.ndarray, others: np.ndarray) -> None:
        p = positions[:, None, :]
        self.rel_start = geometry.starts[None, :, :] - p
        """(n, m, 2) arc starts relative to each robot."""
        self.rel_end = geometry.ends[None, :, :] - p
        self.d_start = np.hypot(self.rel_start[..., 0], self.rel_start[..., 1])
        """(n, m) distance d(i, j, t) of eq. (4)."""
        self.rel_obstacle = obstacle_centers[None, :, :] - p
        self.d_obstacle = np.hypot(self.rel_obstacle[..., 0], self.rel_obstacle[..., 1])
        """(n, k) ||p_i - p_Ok|| of eq. (5)."""
        self.rel_neighbour = positions[others] - p
        self.d_neighbour = np.hypot(self.rel_neighbour[..., 0], self.rel_neighbour[..., 1])
        """(n, n-1) distance to every other robot, in neighbour-slot order."""


class LocalObserver:
    """Builds the (n, obs_dim) observation matrix; index arrays and buffers are made once."""

    def __init__(
        self,
        geometry: ArcGeometry,
        robot_radii: np.ndarray,
        obstacle_centers: np.ndarray,
        obstacle_radii: np.ndarray,
        sensing_radius_m: float,
    ) -> None:
        self.geometry = geometry
        self.robot_radii = np.asarray(robot_radii, float)
        self.obstacle_centers = np.asarray(obstacle_centers, float).reshape(-1, 2)
        self.obstacle_radii = np.asarray(obstacle_radii, float)
        self.sensing_radius_m = float(sensing_radius_m)
        n = len(self.robot_radii)
        self.n, self.m, self.k = n, len(geometry.starts), len(self.obstacle_radii)
        # others[i] = indices of every robot but i, in index order (the neighbour slots).
        self.others = other_robots(n)
        self.size = observation_size(self.n, self.m, self.k)
        self.layout = observation_layout(self.n, self.m, self.k)
        self._robot_index = np.arange(n)[:, None]
        # Blocks written in place each step, then concatenated into one float32 row per robot.
        self._self = np.zeros((n, SELF_SIZE))
        self._arcs = np.zeros((n, self.m, ARC_SIZE))
        self._neighbours = np.zeros((n, n - 1, NEIGHBOUR_SIZE))
        self._neighbours[..., 5] = self.robot_radii[self.others]
        self._obstacles = np.zeros((n, self.k, OBSTACLE_SIZE))
        self._obstacles[..., 3] = self.obstacle_radii[None, :]

    def proximity(self, positions: np.ndarray) -> Proximity:
        return Proximity(positions, self.geometry, self.obstacle_centers, self.others)

    def __call__(self, positions: np.ndarray, velocities: np.ndarray, state: WeldState, prox: Proximity | None = None) -> np.ndarray:
        prox = prox if prox is not None else self.proximity(positions)
        welding = state.robot_arc != FREE
        me = self._self
        me[:, 0:2] = positions
        me[:, 2:4] = velocities
        me[:, 4] = welding
        me[:, 5] = np.where(welding, state.arc_progress[state.robot_arc], 0.0)

        # Arcs: endpoints relative to each robot, and status as three flags.
        arcs = self._arcs
        arcs[..., 0:2] = prox.rel_start
        arcs[..., 2:4] = prox.rel_end
        arcs[..., 4] = state.arc_status == WELDED
        in_progress = state.arc_status == IN_PROGRESS
        mine = in_progress & (state.arc_robot == self._robot_index)
        arcs[..., 5] = in_progress & ~mine
        arcs[..., 6] = mine
        blocks = [me, arcs.reshape(self.n, -1)]

        # Neighbours in fixed slots, masked beyond the sensing radius (visible flag 0, zeros).
        if self.n > 1:
            nb = self._neighbours
            visible = prox.d_neighbour <= self.sensing_radius_m
            nb[..., 0] = visible
            nb[..., 1:3] = prox.rel_neighbour
            nb[..., 3:5] = velocities[self.others] - velocities[:, None, :]
            blocks.append((nb * visible[..., None]).reshape(self.n, -1))

        # Obstacles in fixed slots, masked when their surface is beyond the sensing radius.
        if self.k:
            ob = self._obstacles
            visible = prox.d_obstacle - self.obstacle_radii <= self.sensing_radius_m
            ob[..., 0] = visible
            ob[..., 1:3] = prox.rel_obstacle
            blocks.append((ob * visible[..., None]).reshape(self.n, -1))
        return np.concatenate(blocks, axis=1, dtype=np.float32)
