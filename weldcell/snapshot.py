"""A read-only picture of the cell at one control step, for scripted policies.

:meth:`weldcell.task.WeldingTask.snapshot` builds a :class:`CellSnapshot`.
Scripted policies (greedy, the planner's tracker) read the true state from it
and never from the task's own attributes, so a policy cannot change the
simulation by accident and the task can rearrange its internals freely. Every
array is read-only (``writeable=False``); the ones the task updates in place
are copies, so a snapshot keeps describing the step it was taken at.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from weldcell.scene import Scene, Workspace
from weldcell.welding import WeldState


def read_only(array: np.ndarray, copy: bool = False) -> np.ndarray:
    """A read-only view of ``array`` (a read-only copy with ``copy=True``)."""
    out = np.array(array, copy=True) if copy else np.asarray(array).view()
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class CellSnapshot:
    """Robots, arcs, obstacles and the welding state at one control step (metres, seconds)."""

    scene: Scene = field(repr=False)
    """The layout (frozen; for planning: names, radii, endpoints)."""
    workspace: Workspace
    """The area the walls enclose."""
    positions: np.ndarray
    """(n, 2) robot centres, m."""
    velocities: np.ndarray
    """(n, 2) robot velocities, m/s."""
    robot_radii: np.ndarray
    """(n,) robot radii D_i, m."""
    arc_starts: np.ndarray
    """(m, 2) arc start points, m."""
    arc_ends: np.ndarray
    """(m, 2) arc end points, m."""
    arc_lengths: np.ndarray
    """(m,) seam lengths, m."""
    arc_directions: np.ndarray
    """(m, 2) unit vectors from each arc's start to its end."""
    state: WeldState
    """The welding state machine (arc status, welder, progress; each robot's arc), read-only arrays.

    ``state.copy()`` is a writable copy, e.g. to ask :func:`weldcell.welding.capture` what would happen."""
    obstacle_centers: np.ndarray
    """(k, 2) obstacle centres, m."""
    obstacle_radii: np.ndarray
    """(k,) obstacle radii D_m, m."""
    capture_radius_m: float
    """A free robot this close to an unwelded arc's start starts welding it."""
    weld_speed_mps: float
    """Speed along the seam while welding, m/s."""
    control_timestep_s: float
    """Seconds per control step."""
    velocity_limit_mps: float
    """Per-axis speed limit of eq. (1), m/s."""

    @property
    def n_robots(self) -> int:
        return len(self.positions)

    @property
    def n_arcs(self) -> int:
        return len(self.arc_starts)
