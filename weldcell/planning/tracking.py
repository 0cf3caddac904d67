"""The planner policy: follow a reference plan in the simulator, within eq. (1)'s force limits.

Per control step and free robot (the simulator moves welding robots itself):

- **Where am I on the path?** Project the robot's centre onto the leg's
  sampled path, searching forward from the last projection (progress s is
  monotone, so a path that passes near itself is not confused).
- **Reference velocity.** The planned speed profile (:mod:`.timing`, with the
  limits scaled by ``speed_scale`` so some force is left for corrections) at
  the arc length the robot reaches in one step, along the path's tangent
  there, plus ``lateral_gain`` times the offset back onto the path.
- **Force.** Dead-beat on velocity: u = (v_ref - v) / dt, clipped to [-1, 1]
  per axis. With the scaled profile this stays inside the bounds.

The plan is made at the first step of an episode from the true start state.
The simulator captures an arc whenever a free robot passes within the
capture radius of an unclaimed start, so events can differ from the plan (a
path brushing another arc's start). When an arc is captured by a robot the
plan did not give it to, the policy replans from the current state: free
robots from where they are, welding robots from the end of their seam at the
time they finish it, only the arcs still unwelded.

Robots do not plan around each other. A free robot yields (brakes) when it
would come closer than ``yield_distance_m`` to a robot of higher priority
(lower index, or any welding or parked robot) within ``yield_horizon_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from weldcell import welding
from weldcell.planning.geometry import Path
from weldcell.planning.plan import Leg, Plan, PlanConfig, plan_scene
from weldcell.planning.timing import MotionLimits, SpeedProfile


@dataclass(frozen=True)
class TrackingConfig:
    """Gains of the path-tracking controller."""

    speed_scale: float = 0.85
    """Fraction of eq. (1)'s speed and force bounds the reference profile may use."""
    lateral_gain: float = 3.0
    """Velocity (m/s) commanded back onto the path per metre of offset, 1/s."""
    sample_step_m: float = 0.01
    """Spacing of the points the path is sampled at, metres."""
    replan: bool = True
    """Replan when an arc is captured by another robot than planned."""
    yield_distance_m: float = 0.06
    """A free robot brakes when its predicted distance to a higher-priority robot falls below this, metres."""
    yield_horizon_s: float = 0.6
    """How far ahead (seconds) robot-robot distances are predicted for yielding."""


class _LegTracker:
    """Follows one planned path with the speed profile (see the module docstring)."""

    def __init__(self, path: Path, limits: MotionLimits, step_m: float) -> None:
        self.points = path.sample(step_m)
        seg = np.diff(self.points, axis=0)
        seg_len = np.linalg.norm(seg, axis=1)
        keep = np.concatenate([[True], seg_len > 1e-12])
        self.points = self.points[keep]
        seg = np.diff(self.points, axis=0)
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.dirs = seg / np.maximum(self.seg_len, 1e-12)[:, None] if len(seg) else np.zeros((0, 2))
        self.profile = SpeedProfile(path, limits)
        self.accel = limits.u_max_mps2
        self.goal = np.asarray(path.end, float)
        self.index = 0
        # Profile arc length and sampled arc length differ a little on arcs (chords): rescale.
        self.scale = self.profile.length_m / self.cum[-1] if self.cum[-1] > 0 else 1.0

    @property
    def length_m(self) -> float:
        return float(self.cum[-1])

    def project(self, p: np.ndarray) -> tuple[float, np.ndarray]:
        """(arc length, closest point) of ``p`` on the path, searching forward from the last projection."""
        if len(self.seg_len) == 0:
            return 0.0, self.goal
        lo = max(0, self.index - 2)
        hi = min(len(self.seg_len), self.index + 40)
        a = self.points[lo:hi]
        d = self.dirs[lo:hi]
        t = np.clip(np.einsum("ij,ij->i", p - a, d), 0.0, self.seg_len[lo:hi])
        closest = a + t[:, None] * d
        k = int(np.argmin(np.linalg.norm(closest - p, axis=1)))
        self.index = lo + k
        return float(self.cum[lo + k] + t[k]), closest[k]

    def at(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """(point, unit tangent) at arc length ``s``."""
        if len(self.seg_len) == 0:
            return self.goal, np.zeros(2)
        s = min(max(s, 0.0), self.length_m)
        k = int(min(np.searchsorted(self.cum, s, side="right") - 1, len(self.seg_len) - 1))
        return self.points[k] + (s - self.cum[k]) * self.dirs[k], self.dirs[k]

    def reference_velocity(self, p: np.ndarray, v: np.ndarray, dt: float, lateral_gain: float) -> np.ndarray:
        s, closest = self.project(p)
        # Where the robot can be after one step: the profile speed there is what it can reach (from rest too).
        ahead = s + float(np.linalg.norm(v)) * dt + 0.5 * self.accel * dt * dt
        speed = self.profile.speed_at(ahead * self.scale)
        _, tangent = self.at(ahead)
        if ahead >= self.length_m:
            # Past the end of the samples: home in on the goal itself.
            return lateral_gain * (self.goal - p)
        return speed * tangent + lateral_gain * (closest - p)


class PlannerPolicy:
    """Tracks the reference plan (:func:`weldcell.planning.plan_scene`) in the simulator.

    ``config`` defaults to the makespan objective with the env's weld speed,
    control timestep and speed limit. ``seed`` is accepted for the common
    policy interface; the policy is deterministic.
    """

    def __init__(self, config: PlanConfig | None = None, tracking: TrackingConfig | None = None, seed: int | None = None) -> None:
        self.base_config = config
        self.tracking = tracking or TrackingConfig()
        self.plan: Plan | None = None
        self.replans = 0

    def reset(self, env) -> None:
        self.env = env
        self.task = env.task
        self.scene = env.task.scene
        self.agents = list(env.possible_agents)
        task_cfg = self.task.config
        if self.base_config is None:
            self.config = PlanConfig.for_task(task_cfg)
        else:
            self.config = PlanConfig(
                **{**self.base_config.__dict__, "weld_speed_mps": task_cfg.weld_speed_mps, "control_timestep_s": task_cfg.control_timestep_s}
            )
        self.dt = task_cfg.control_timestep_s
        self.limits = self.config.limits.scaled(self.tracking.speed_scale)
        self.plan = None
        self.plans: list[Plan] = []
        self.replans = 0
        n = self.task.n_robots
        self.queue: list[list[Leg]] = [[] for _ in range(n)]
        self.current: list[int] = [-1] * n  # arc being welded (as planned), -1 if none
        self.trackers: list[_LegTracker | None] = [None] * n
        self.owner: dict[int, int] = {}  # arc index -> robot the plan gives it to
        self.hold = self.task.positions.copy()

    # --- planning -----------------------------------------------------------

    def _replan(self) -> None:
        t, state = self.task, self.task.state
        n = t.n_robots
        starts = t.positions.copy()
        ready = np.zeros(n)
        for i in range(n):
            arc = int(state.robot_arc[i])
            if arc != welding.FREE:
                starts[i] = t.geometry.ends[arc]
                remaining = (1.0 - state.arc_progress[arc]) * t.geometry.lengths[arc]
                ready[i] = remaining / t.config.weld_speed_mps
        todo = np.flatnonzero(state.arc_status == welding.UNWELDED).tolist()
        plan = plan_scene(self.scene, starts, self.config, arcs=todo, ready_s=ready)
        if self.plan is not None:
            self.replans += 1
        self.plan = plan
        self.plans.append(plan)
        self.owner = {k: int(state.arc_robot[k]) for k in range(t.n_arcs) if state.arc_status[k] != welding.UNWELDED}
        for route in plan.routes:
            i = route.robot_index
            self.queue[i] = list(route.legs)
            for leg in route.legs:
                self.owner[leg.arc_index] = i
            self.current[i] = int(state.robot_arc[i])
            self.trackers[i] = None if self.current[i] != welding.FREE else self._tracker(self.queue[i])
            self.hold[i] = starts[i]

    def _tracker(self, legs: list[Leg]) -> _LegTracker | None:
        return _LegTracker(legs[0].path, self.limits, self.tracking.sample_step_m) if legs else None

    def _deviated(self) -> bool:
        state = self.task.state
        for i in np.flatnonzero(state.robot_arc != welding.FREE):
            arc = int(state.robot_arc[i])
            if self.current[i] != arc and (not self.queue[i] or self.queue[i][0].arc_index != arc):
                return True  # captured out of the planned order: its next path would start elsewhere
        for k in np.flatnonzero(state.arc_status != welding.UNWELDED):
            if self.owner.get(int(k), -2) != int(state.arc_robot[k]):
                return True
        return False

    # --- control ------------------------------------------------------------

    def _advance_queues(self) -> None:
        """Move each robot's plan on when the simulator has it start or finish an arc."""
        state = self.task.state
        for i in range(self.task.n_robots):
            arc = int(state.robot_arc[i])
            if arc != welding.FREE:
                if self.current[i] != arc:
                    # Captured its next planned arc (the only capture _deviated lets through).
                    self.queue[i] = [leg for leg in self.queue[i] if leg.arc_index != arc]
                    self.current[i] = arc
                self.trackers[i] = None
            elif self.current[i] != welding.FREE or self.trackers[i] is None:
                # Just finished a seam (or nothing to track yet): head for the next planned arc.
                if self.current[i] != welding.FREE:
                    self.hold[i] = self.task.geometry.ends[self.current[i]]
                self.current[i] = welding.FREE
                self.queue[i] = [leg for leg in self.queue[i] if state.arc_status[leg.arc_index] == welding.UNWELDED]
                self.trackers[i] = self._tracker(self.queue[i])

    def _yield(self, i: int, p: np.ndarray, v_ref: np.ndarray) -> bool:
        """True when robot i should brake to let a higher-priority robot pass."""
        t, tr = self.task, self.tracking
        state = t.state
        times = np.linspace(0.0, tr.yield_horizon_s, 7)
        mine = p[None, :] + times[:, None] * v_ref[None, :]
        for j in range(t.n_robots):
            if j == i:
                continue
            busy = state.robot_arc[j] != welding.FREE or self.trackers[j] is None
            if not (busy or j < i):
                continue
            theirs = t.positions[j][None, :] + times[:, None] * t.velocities[j][None, :]
            gap = np.linalg.norm(mine - theirs, axis=1)
            now = gap[0]
            # Only brake if we are closing in, so two robots never wait for each other forever.
            if gap.min() < tr.yield_distance_m + t.robot_radii[i] + t.robot_radii[j] and gap.min() < now - 1e-6:
                return True
        return False

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        t = self.task
        if self.plan is None or (self.tracking.replan and self._deviated()):
            self._replan()
        self._advance_queues()
        actions = {}
        for i, agent in enumerate(self.agents):
            if agent not in observations:
                continue
            p, v = t.positions[i], t.velocities[i]
            if t.state.robot_arc[i] != welding.FREE:
                actions[agent] = np.zeros(2, np.float32)
                continue
            tracker = self.trackers[i]
            if tracker is None:
                v_ref = self.tracking.lateral_gain * (self.hold[i] - p)  # parked: stay put
            else:
                v_ref = tracker.reference_velocity(p, v, self.dt, self.tracking.lateral_gain)
                if self._yield(i, p, v_ref):
                    v_ref = np.zeros(2)
            u = np.clip((v_ref - v) / self.dt, -1.0, 1.0)
            actions[agent] = u.astype(np.float32)
        return actions
