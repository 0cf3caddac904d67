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
    """Relative positions (and neighbours' relative velocities) and distances at one instant.

    Computed once per step: the observation (slots and masks) and the rewards
    (eqs. 4 and 5) both read it. Arc starts and ends (interleaved) and obstacle
    centres are one stacked target array, the other robots another, so this
    is a handful of numpy calls whatever the scene size. Valid until the next
    step (the observer reads it straight away).
    """

    __slots__ = ("rel_fixed", "rel_neighbour", "d_start", "d_obstacle", "d_neighbour", "state")

    def __init__(self, positions: np.ndarray, velocities: np.ndarray, fixed_targets: np.ndarray, others: np.ndarray, m: int) -> None:
        self.state = state = np.concatenate((positions, velocities), axis=1)
        """(n, 4) x, y, vx, vy of every robot."""
        self.rel_fixed = rel = fixed_targets - positions[:, None, :]
        """(n, 2m + k, 2): arc 0 start, arc 0 end, arc 1 start, ..., then obstacle centres, relative to each robot."""
        self.rel_neighbour = state[others] - state[:, None, :]
        """(n, n-1, 4) relative position and velocity of every other robot, in neighbour-slot order."""
        dist = np.hypot(rel[..., 0], rel[..., 1])
        self.d_start = dist[:, 0 : 2 * m : 2]
        """(n, m) distance d(i, j, t) of eq. (4)."""
        self.d_obstacle = dist[:, 2 * m :]
        """(n, k) ||p_i - p_Ok|| of eq. (5)."""
        self.d_neighbour = np.hypot(self.rel_neighbour[..., 0], self.rel_neighbour[..., 1])
        """(n, n-1) distance to every other robot."""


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
        m, k = self.m, self.k
        self.others = other_robots(n)
        """others[i] = indices of every robot but i, in index order (the neighbour slots)."""
        self.size = observation_size(n, m, k)
        self.layout = observation_layout(n, m, k)
        arc_points = np.stack([geometry.starts, geometry.ends], axis=1).reshape(2 * m, 2)
        self._fixed_targets = np.concatenate([arc_points, self.obstacle_centers])
        self._robot_index = np.arange(n)[:, None]
        # One float32 buffer, written in place through views shaped like the slots.
        self._obs = np.zeros((n, self.size), np.float32)
        L = self.layout
        self._self = self._obs[:, L["self"]]
        self._arcs = self._obs[:, L["arcs"]].reshape(n, m, ARC_SIZE)
        self._neighbours = self._obs[:, L["neighbours"]].reshape(n, n - 1, NEIGHBOUR_SIZE)
        self._obstacles = self._obs[:, L["obstacles"]].reshape(n, k, OBSTACLE_SIZE)
        # Slot templates: the constant entries (visible = 1, radius) are written once; the mask multiplies.
        self._neighbour_slots = np.zeros((n, n - 1, NEIGHBOUR_SIZE))
        self._neighbour_slots[..., 0] = 1.0
        self._neighbour_slots[..., 5] = self.robot_radii[self.others]
        self._obstacle_slots = np.zeros((n, k, OBSTACLE_SIZE))
        self._obstacle_slots[..., 0] = 1.0
        self._obstacle_slots[..., 3] = self.obstacle_radii
        self._obstacle_reach = self.sensing_radius_m + self.obstacle_radii

    def proximity(self, positions: np.ndarray, velocities: np.ndarray) -> Proximity:
        return Proximity(positions, velocities, self._fixed_targets, self.others, self.m)

    def __call__(self, state: WeldState, prox: Proximity) -> np.ndarray:
        """The (n, obs_dim) float32 observations for weld ``state`` and robot ``prox``imity."""
        n, m = self.n, self.m
        welding = state.robot_arc != FREE
        me = self._self
        me[:, 0:4] = prox.state
        me[:, 4] = welding
        me[:, 5] = np.where(welding, state.arc_progress[state.robot_arc], 0.0)

        # Arcs: endpoints relative to each robot, and status as three flags.
        arcs = self._arcs
        arcs[..., 0:4] = prox.rel_fixed[:, : 2 * m].reshape(n, m, 4)
        arcs[..., 4] = state.arc_status == WELDED
        in_progress = state.arc_status == IN_PROGRESS
        mine = in_progress & (state.arc_robot == self._robot_index)
        arcs[..., 5] = in_progress ^ mine
        arcs[..., 6] = mine

        # Neighbours in fixed slots, masked beyond the sensing radius (visible flag 0, zeros).
        if n > 1:
            self._neighbour_slots[..., 1:5] = prox.rel_neighbour
            visible = prox.d_neighbour <= self.sensing_radius_m
            np.multiply(self._neighbour_slots, visible[..., None], out=self._neighbours, casting="unsafe")

        # Obstacles in fixed slots, masked when their surface is beyond the sensing radius.
        if self.k:
            self._obstacle_slots[..., 1:3] = prox.rel_fixed[:, 2 * m :]
            visible = prox.d_obstacle <= self._obstacle_reach
            np.multiply(self._obstacle_slots, visible[..., None], out=self._obstacles, casting="unsafe")
        return self._obs.copy()
