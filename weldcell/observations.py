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


class LocalObserver:
    """Builds the (n, obs_dim) observation matrix; index arrays are computed once."""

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
        self.others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.int64).reshape(n, n - 1)
        self.size = observation_size(self.n, self.m, self.k)
        self.layout = observation_layout(self.n, self.m, self.k)

    def __call__(self, positions: np.ndarray, velocities: np.ndarray, state: WeldState) -> np.ndarray:
        n, m, k = self.n, self.m, self.k
        g = self.geometry
        welding = state.robot_arc != FREE
        own_progress = np.where(welding, state.arc_progress[np.maximum(state.robot_arc, 0)], 0.0)
        parts = [positions, velocities, welding[:, None], own_progress[:, None]]

        # Arcs: endpoints relative to each robot, and status as three flags.
        rel_start = g.starts[None, :, :] - positions[:, None, :]
        rel_end = g.ends[None, :, :] - positions[:, None, :]
        welded = np.broadcast_to(state.arc_status == WELDED, (n, m))
        in_progress = state.arc_status == IN_PROGRESS
        mine = in_progress[None, :] & (state.arc_robot[None, :] == np.arange(n)[:, None])
        other = in_progress[None, :] & ~mine
        parts.append(np.concatenate([rel_start, rel_end, welded[..., None], other[..., None], mine[..., None]], axis=2).reshape(n, 7 * m))

        # Neighbours in fixed slots, masked beyond the sensing radius.
        if n > 1:
            rel_p = positions[self.others] - positions[:, None, :]
            rel_v = velocities[self.others] - velocities[:, None, :]
            visible = (np.linalg.norm(rel_p, axis=2) <= self.sensing_radius_m)[..., None]
            radius = self.robot_radii[self.others][..., None]
            slots = np.concatenate([np.ones_like(radius), rel_p, rel_v, radius], axis=2) * visible
            parts.append(slots.reshape(n, 6 * (n - 1)))

        # Obstacles in fixed slots, masked when their surface is beyond the sensing radius.
        if k:
            rel_o = self.obstacle_centers[None, :, :] - positions[:, None, :]
            visible = (np.linalg.norm(rel_o, axis=2) - self.obstacle_radii[None, :] <= self.sensing_radius_m)[..., None]
            radius = np.broadcast_to(self.obstacle_radii[None, :, None], (n, k, 1))
            slots = np.concatenate([np.ones_like(radius), rel_o, radius], axis=2) * visible
            parts.append(slots.reshape(n, 4 * k))
        return np.concatenate(parts, axis=1, dtype=np.float32)
