"""Scripted policies: random and greedy (and, by name, the planner's tracker).

A policy sees the PettingZoo env at ``reset`` and maps observations to
actions with ``act``. Scripted policies read the true state of the cell from a
read-only :class:`~weldcell.snapshot.CellSnapshot` (``env.task.snapshot()``,
one per step), never from the task's own attributes; a learned policy only
uses its observations. Evaluation, rendering and the CLI run every policy
through this one interface.
"""

from __future__ import annotations

import importlib
from typing import Protocol

import numpy as np

from weldcell import welding
from weldcell.errors import OptionError
from weldcell.snapshot import CellSnapshot


class Policy(Protocol):
    def reset(self, env) -> None:
        """Start an episode of ``env`` (a :class:`~weldcell.envs.pettingzoo_env.WeldCellParallelEnv`)."""

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """One (2,) force in [-1, 1] per live agent."""


class RandomPolicy:
    """Uniform random forces in [-1, 1]^2, seeded."""

    def __init__(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)

    def reset(self, env) -> None:
        self.agents = list(env.possible_agents)

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {a: self.rng.uniform(-1.0, 1.0, 2).astype(np.float32) for a in observations}


class GreedyPolicy:
    """Each free robot drives to the nearest unclaimed arc start, around obstacles, braking in time.

    - Assignment: (free robot, claimable arc) pairs closest first, each robot
      and arc at most once; a robot left without an arc stops.
    - Path: straight at the target, or, when that segment cuts an obstacle
      inflated by ``clearance_m``, at a waypoint beside the first such obstacle.
    - Control: desired velocity along the path with speed
      min(v_max, sqrt(2 a d)) so it can brake (a = ``brake_accel``, below the
      force limit of 1 per axis), then u = clip(gain (v_des - v), -1, 1).
    """

    def __init__(self, clearance_m: float = 0.05, gain: float = 5.0, brake_accel: float = 0.7) -> None:
        self.clearance_m = clearance_m
        self.gain = gain
        self.brake_accel = brake_accel

    def reset(self, env) -> None:
        self.task = env.task
        """Where the snapshots come from (any object with ``snapshot() -> CellSnapshot``)."""
        self.agents = list(env.possible_agents)

    def targets(self, cell: CellSnapshot) -> np.ndarray:
        """(n,) arc index each robot heads for, -1 for none (welding robots: -1)."""
        state = cell.state
        target = np.full(cell.n_robots, -1)
        free = np.flatnonzero(state.robot_arc == welding.FREE)
        arcs = np.flatnonzero(welding.claimable(state))
        if free.size == 0 or arcs.size == 0:
            return target
        d = np.linalg.norm(cell.positions[free, None, :] - cell.arc_starts[None, arcs, :], axis=2)
        taken_a = set()
        for k in np.argsort(d, axis=None, kind="stable"):
            r, a = free[k // arcs.size], arcs[k % arcs.size]
            if target[r] == -1 and a not in taken_a:
                target[r] = a
                taken_a.add(a)
        return target

    def _waypoint(self, cell: CellSnapshot, p: np.ndarray, goal: np.ndarray, radius: float) -> np.ndarray:
        seg = goal - p
        length = np.linalg.norm(seg)
        if length < 1e-9 or len(cell.obstacle_radii) == 0:
            return goal
        u = seg / length
        best, best_s = goal, np.inf
        for c, r in zip(cell.obstacle_centers, cell.obstacle_radii):
            inflated = r + radius + self.clearance_m
            s = float(np.clip(np.dot(c - p, u), 0.0, length))  # closest point along the segment
            closest = p + s * u
            off = closest - c
            dist = np.linalg.norm(off)
            if dist >= inflated or s >= best_s:
                continue
            # Go round on the side the path already leans to (left of travel if dead centre).
            side = off / dist if dist > 1e-9 else np.array([-u[1], u[0]])
            best, best_s = c + side * (inflated * 1.15), s
        return best

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        cell = self.task.snapshot()
        target = self.targets(cell)
        vmax = cell.velocity_limit_mps
        actions = {}
        for i, agent in enumerate(self.agents):
            if agent not in observations:
                continue
            p, v = cell.positions[i], cell.velocities[i]
            if target[i] >= 0:
                goal = self._waypoint(cell, p, cell.arc_starts[target[i]], cell.robot_radii[i])
                delta = goal - p
                dist = np.linalg.norm(delta)
                speed = min(vmax, np.sqrt(2.0 * self.brake_accel * dist))
                v_des = delta / max(dist, 1e-9) * speed
            else:
                v_des = np.zeros(2)
            actions[agent] = np.clip(self.gain * (v_des - v), -1.0, 1.0).astype(np.float32)
        return actions


_REGISTRY: dict[str, str] = {
    "random": "weldcell.policies:RandomPolicy",
    "greedy": "weldcell.policies:GreedyPolicy",
    "planner": "weldcell.planning.tracking:PlannerPolicy",
    "planner-full-speed": "weldcell.planning.tracking:FullSpeedPlannerPolicy",
}
SCRIPTED_POLICIES: tuple[str, ...] = tuple(_REGISTRY)
"""The names :func:`make_policy` takes, for the CLI's choices and messages."""


def make_policy(name: str, seed: int | None = None) -> Policy:
    """A scripted policy by name, one of :data:`SCRIPTED_POLICIES` (planner-full-speed: the planner's tracker without its 15 % reserve)."""
    if name not in _REGISTRY:
        raise OptionError(f"--policy {name!r}: unknown policy; use one of {', '.join(_REGISTRY)} (or --checkpoint FILE)")
    module, cls_name = _REGISTRY[name].split(":")
    # Imported on demand (the planner pulls in scipy); a broken module raises its own error here.
    cls = getattr(importlib.import_module(module), cls_name)
    return cls(seed=seed) if name == "random" else cls()
