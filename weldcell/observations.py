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
    these, so each pairwise distance is computed once. Arc starts, arc ends,
    obstacle centres and the other robots are stacked into one target array,
    so this is four numpy calls whatever the scene size.
    """

    __slots__ = ("rel", "dist", "rel_start", "rel_end", "rel_obstacle", "rel_neighbour", "d_start", "d_obstacle", "d_neighbour")

    def __init__(self, positions: np.ndarray, fixed_targets: np.ndarray, others: np.ndarray, m: int, k: int) -> None:
        n, f = len(positions), len(fixed_targets)
        p = positions[:, None, :]
        # (n, 2m + k + n - 1, 2): starts, ends, obstacle centres, then the other robots.
        self.rel = rel = np.empty((n, f + others.shape[1], 2))
        np.subtract(fixed_targets, p, out=rel[:, :f])
        np.subtract(positions[others], p, out=rel[:, f:])
        self.dist = dist = np.hypot(rel[..., 0], rel[..., 1])
        self.rel_start = rel[:, :m]
        """(n, m, 2) arc starts relative to each robot."""
        self.rel_end = rel[:, m : 2 * m]
        self.rel_obstacle = rel[:, 2 * m : f]
        self.rel_neighbour = rel[:, f:]
        self.d_start = dist[:, :m]
        """(n, m) distance d(i, j, t) of eq. (4)."""
        self.d_obstacle = dist[:, 2 * m : f]
        """(n, k) ||p_i - p_Ok|| of eq. (5)."""
        self.d_neighbour = dist[:, f:]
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
        self.others = other_robots(n)
        """others[i] = indices of every robot but i, in index order (the neighbour slots)."""
        self.size = observation_size(self.n, self.m, self.k)
        self.layout = observation_layout(self.n, self.m, self.k)
        self._fixed_targets = np.concatenate([geometry.starts, geometry.ends, self.obstacle_centers])
        self._robot_index = np.arange(n)[:, None]
        # One float32 buffer, written in place through views shaped like the slots.
        self._obs = np.zeros((n, self.size), np.float32)
        L = self.layout
        self._self = self._obs[:, L["self"]]
        self._arcs = self._obs[:, L["arcs"]].reshape(n, self.m, ARC_SIZE)
        self._neighbours = self._obs[:, L["neighbours"]].reshape(n, n - 1, NEIGHBOUR_SIZE)
        self._obstacles = self._obs[:, L["obstacles"]].reshape(n, self.k, OBSTACLE_SIZE)
        self._neighbour_radii = self.robot_radii[self.others]
        self._obstacle_reach = self.sensing_radius_m + self.obstacle_radii

    def proximity(self, positions: np.ndarray) -> Proximity:
        return Proximity(positions, self._fixed_targets, self.others, self.m, self.k)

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
        arcs[..., 5] = in_progress ^ mine
        arcs[..., 6] = mine

        # Neighbours in fixed slots, masked beyond the sensing radius (visible flag 0, zeros).
        if self.n > 1:
            nb = self._neighbours
            nb[..., 0] = 1.0
            nb[..., 1:3] = prox.rel_neighbour
            nb[..., 3:5] = velocities[self.others] - velocities[:, None, :]
            nb[..., 5] = self._neighbour_radii
            nb[prox.d_neighbour > self.sensing_radius_m] = 0.0

        # Obstacles in fixed slots, masked when their surface is beyond the sensing radius.
        if self.k:
            ob = self._obstacles
            ob[..., 0] = 1.0
            ob[..., 1:3] = prox.rel_obstacle
            ob[..., 3] = self.obstacle_radii
            ob[prox.d_obstacle > self._obstacle_reach] = 0.0
        return self._obs.copy()
