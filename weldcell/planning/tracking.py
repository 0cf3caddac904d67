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

The policy reads the cell only through the task's read-only snapshot
(:class:`~weldcell.snapshot.CellSnapshot`, one per step). The plan is made at
the first step of an episode from the true start state.
The simulator captures an arc whenever a free robot passes within the
capture radius of an unclaimed start, so events can differ from the plan (a
path brushing another arc's start). When an arc is captured by a robot the
plan did not give it to, or out of the planned order, the policy replans
from the current state, for the arcs still unwelded: welding robots from the
end of their seam at the time they finish it; moving robots from where they
can stop, braking along their old path before they take the new one.

Robots do not plan around each other; three rules keep them apart:

- **Yielding.** A free robot predicts its own motion along its path and that
  of every higher-priority robot: welders ride their seam at weld speed;
  robots with a lower index follow their path, speeding up and slowing down
  as their profile says, and capture any unclaimed start they pass (as
  :func:`weldcell.welding.capture` decides, asked of a copy of the state). If the
  gap would fall below ``yield_distance_m`` (plus both radii) while closing
  in, the robot stops on its path; if the other one would hit it even then (a
  welder cannot stop), it steps aside, square to the other's motion, where
  obstacles and walls leave room. Priority is strict, so no two robots wait
  for each other.
- **Parked robots** (free, nothing left to weld) are obstacles: a path that
  runs within ``parked_clearance_m`` of one gets a detour, the shortest path
  around the obstacles and the parked robots.
- **Seams being welded** are obstacles too (disks every ``seam_spacing_m``
  along the rest of the seam), when going round is quicker than waiting for
  the welder to pass.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from weldcell import welding
from weldcell.errors import WeldcellError
from weldcell.planning.geometry import Path, TangentGraph
from weldcell.planning.plan import Leg, Plan, PlanConfig, plan_scene, planning_disks
from weldcell.planning.timing import MotionLimits, SpeedProfile, travel_time_s
from weldcell.snapshot import CellSnapshot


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
    yield_distance_m: float = 0.04
    """A free robot brakes when its predicted gap to a higher-priority robot falls below this, metres."""
    yield_horizon_s: float = 0.5
    """Prediction horizon for yielding beyond the robot's own stopping time, seconds."""
    yield_lookahead_mps: float = 0.3
    """A stopped robot predicts its path at least at this speed, so it waits until the way is clear, m/s."""
    parked_clearance_m: float = 0.04
    """A path passing closer than this (plus both radii) to a parked robot gets a detour, metres."""
    seam_spacing_m: float = 0.04
    """Spacing of the disks that stand for a seam being welded when a robot plans around it, metres."""
    stopped_mps: float = 0.03
    """Below this speed a braking robot counts as stopped and takes its new path, m/s."""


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
        self.s = 0.0
        self.closest = self.points[0]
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
        self.s = float(self.cum[lo + k] + t[k])
        self.closest = closest[k]
        return self.s, closest[k]

    def at(self, s: float) -> tuple[np.ndarray, np.ndarray]:
        """(point, unit tangent) at arc length ``s``."""
        if len(self.seg_len) == 0:
            return self.goal, np.zeros(2)
        s = min(max(s, 0.0), self.length_m)
        k = int(min(np.searchsorted(self.cum, s, side="right") - 1, len(self.seg_len) - 1))
        return self.points[k] + (s - self.cum[k]) * self.dirs[k], self.dirs[k]

    def ahead(self, s0: float, distances: np.ndarray) -> np.ndarray:
        """(k, 2) points at arc lengths ``s0 + distances`` (clamped to the path's end)."""
        if len(self.seg_len) == 0:
            return np.repeat(self.goal[None, :], len(distances), axis=0)
        s = np.clip(s0 + distances, 0.0, self.length_m)
        k = np.clip(np.searchsorted(self.cum, s, side="right") - 1, 0, len(self.seg_len) - 1)
        return self.points[k] + (s - self.cum[k])[:, None] * self.dirs[k]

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
        self.task = env.task
        """Where the snapshots come from (any object with ``snapshot() -> CellSnapshot``)."""
        self.cell: CellSnapshot = self.task.snapshot()
        """The cell as of this control step (taken afresh at every :meth:`act`); the policy reads nothing else."""
        self.agents = list(env.possible_agents)
        cell = self.cell
        if self.base_config is None:
            self.config = PlanConfig.for_task(cell)
        else:
            # The env's weld speed and timestep win: the plan must describe this simulator.
            self.config = replace(self.base_config, weld_speed_mps=cell.weld_speed_mps, control_timestep_s=cell.control_timestep_s)
        self.dt = cell.control_timestep_s
        self.limits = self.config.limits.scaled(self.tracking.speed_scale)
        self.plan = None
        self.plans: list[Plan] = []
        self.replans = 0
        n = self.cell.n_robots
        self.queue: list[list[Leg]] = [[] for _ in range(n)]
        self.current: list[int] = [-1] * n  # arc being welded (as planned), -1 if none
        self.trackers: list[_LegTracker | None] = [None] * n
        self.owner: dict[int, int] = {}  # arc index -> robot the plan gives it to
        self.hold = self.cell.positions.copy()
        self._last_blockers: tuple = ()
        self._fresh = True
        self.braking: list[_LegTracker | None] = [None] * n  # old path to brake along after a replan
        self._stopping: set[int] = set()
        self._dodges: dict[int, tuple[int, np.ndarray]] = {}  # robot -> (robot it steps away from, direction)

    # --- planning -----------------------------------------------------------

    def _replan(self) -> None:
        cell, state = self.cell, self.cell.state
        n = cell.n_robots
        starts = cell.positions.copy()
        ready = np.zeros(n)
        old = list(self.trackers)
        heads = [q[0].arc_index if q else -1 for q in self.queue]
        for i in range(n):
            arc = int(state.robot_arc[i])
            if arc != welding.FREE:
                starts[i] = cell.arc_ends[arc]
                remaining = (1.0 - state.arc_progress[arc]) * cell.arc_lengths[arc]
                ready[i] = remaining / cell.weld_speed_mps
            elif old[i] is not None:
                # A moving robot cannot turn on the spot: plan from where it stops, braking along its path.
                speed = float(np.linalg.norm(cell.velocities[i]))
                stop = old[i].s + speed**2 / (2.0 * self.limits.u_max_mps2)
                starts[i] = old[i].at(min(stop, old[i].length_m))[0]
        todo = np.flatnonzero(state.arc_status == welding.UNWELDED).tolist()
        plan = plan_scene(cell.scene, starts, self.config, arcs=todo, ready_s=ready)
        if self.plan is not None:
            self.replans += 1
        self.plan = plan
        self.plans.append(plan)
        self.owner = {k: int(state.arc_robot[k]) for k in range(cell.n_arcs) if state.arc_status[k] != welding.UNWELDED}
        for route in plan.routes:
            i = route.robot_index
            self.queue[i] = list(route.legs)
            for leg in route.legs:
                self.owner[leg.arc_index] = i
            self.current[i] = int(state.robot_arc[i])
            self.trackers[i] = None if self.current[i] != welding.FREE else self._tracker(self.queue[i])
            self.hold[i] = starts[i]
            if self.current[i] == welding.FREE and old[i] is not None:
                if self.queue[i] and self.queue[i][0].arc_index == heads[i]:
                    self.trackers[i] = old[i]  # same target: carry on along the same path
                elif float(np.linalg.norm(cell.velocities[i])) > self.tracking.stopped_mps:
                    self.braking[i] = old[i]
        self._fresh = True

    def _tracker(self, legs: list[Leg]) -> _LegTracker | None:
        return _LegTracker(legs[0].path, self.limits, self.tracking.sample_step_m) if legs else None

    def _deviated(self) -> bool:
        state = self.cell.state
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
        state = self.cell.state
        for i in range(self.cell.n_robots):
            arc = int(state.robot_arc[i])
            if arc != welding.FREE:
                if self.current[i] != arc:
                    # Captured its next planned arc (the only capture _deviated lets through).
                    self.queue[i] = [leg for leg in self.queue[i] if leg.arc_index != arc]
                    self.current[i] = arc
                self.trackers[i] = None
                self.braking[i] = None
            elif self.current[i] != welding.FREE or self.trackers[i] is None:
                # Just finished a seam (or nothing to track yet): head for the next planned arc.
                if self.current[i] != welding.FREE:
                    self.hold[i] = self.cell.arc_ends[self.current[i]]
                self.current[i] = welding.FREE
                self.queue[i] = [leg for leg in self.queue[i] if state.arc_status[leg.arc_index] == welding.UNWELDED]
                self.trackers[i] = self._tracker(self.queue[i])

    def _parked(self) -> list[int]:
        """Robots standing still for good: free, with nothing left to weld."""
        state = self.cell.state
        return [j for j in range(self.cell.n_robots) if state.robot_arc[j] == welding.FREE and self.trackers[j] is None]

    def _seam_ahead(self, j: int) -> np.ndarray:
        """(k, 2) points on the rest of the seam welder j is on, from where it is to the end."""
        cell = self.cell
        arc = int(cell.state.robot_arc[j])
        rest = (1.0 - cell.state.arc_progress[arc]) * cell.arc_lengths[arc]
        s = np.linspace(0.0, rest, max(2, int(np.ceil(rest / self.tracking.seam_spacing_m)) + 1))
        return cell.positions[j] + s[:, None] * cell.arc_directions[arc]

    def _path_to(self, i: int, goal: np.ndarray, parked: list[int], welders: list[int] = ()) -> Path | None:
        """Shortest path for robot i from where it is to ``goal``, around the obstacles, the parked
        robots and the rest of the seams of ``welders``."""
        cell = self.cell
        p = cell.positions[i].copy()
        try:
            centers, radii, box = planning_disks(cell.scene, cell.robot_radii[i], self.config.margin_m, np.array([p, goal]))
        except WeldcellError:
            return None
        where, contact, keep = [], [], []
        for j in parked:
            if j != i:
                where.append(cell.positions[j][None, :])
                contact.append(np.array([cell.robot_radii[i] + cell.robot_radii[j]]))
                keep.append(np.array([self.config.margin_m]))
        for j in welders:
            seam = self._seam_ahead(j)
            where.append(seam)
            contact.append(np.full(len(seam), cell.robot_radii[i] + cell.robot_radii[j]))
            # A moving welder: pass it wider than the yielding distance, or we would stop for it anyway.
            keep.append(np.full(len(seam), max(self.config.margin_m, self.tracking.yield_distance_m + 0.01)))
        if where:
            where_a, contact_a = np.concatenate(where), np.concatenate(contact)
            grown = contact_a + np.concatenate(keep)
            # Like obstacles: never grow a blocker over the points this robot must pass.
            room = np.minimum(np.linalg.norm(where_a - p, axis=1), np.linalg.norm(where_a - goal, axis=1))
            grown = np.where(room < grown, contact_a + 0.5 * np.maximum(room - contact_a, 0.0), grown)
            centers, radii = np.concatenate([centers, where_a]), np.concatenate([radii, grown])
        return TangentGraph(np.array([p, goal]), centers, radii, box).path(0, 1)

    def _avoid_blockers(self, parked: list[int]) -> None:
        """Detour robots whose remaining path runs into a parked robot, or along a seam being welded
        when going round is quicker than waiting for the welder to pass."""
        cell, tr = self.cell, self.tracking
        welders = [j for j in range(cell.n_robots) if cell.state.robot_arc[j] != welding.FREE]
        for i in range(cell.n_robots):
            tracker = self.trackers[i]
            if tracker is None or self.braking[i] is not None or cell.state.robot_arc[i] != welding.FREE:
                continue
            rest = tracker.points[tracker.index :]
            reach = cell.robot_radii[i] + tr.parked_clearance_m
            blocked = [j for j in parked if j != i and np.linalg.norm(rest - cell.positions[j], axis=1).min() < reach + cell.robot_radii[j]]
            wait, crossing = 0.0, []
            for j in welders:
                seam = self._seam_ahead(j)
                close = np.linalg.norm(rest[:, None, :] - seam[None, :, :], axis=2).min(axis=0) < reach + cell.robot_radii[j]
                if close.any():
                    crossing.append(j)
                    # The welder clears our path once it passes the last seam point near it.
                    last = int(np.flatnonzero(close)[-1])
                    wait = max(wait, (last + 1) * tr.seam_spacing_m / cell.weld_speed_mps)
            if not blocked and not crossing:
                continue
            path = self._path_to(i, tracker.goal, parked, crossing)
            if path is None:
                continue
            if not blocked:
                remaining = tracker.profile.duration_s * (1.0 - tracker.s / max(tracker.length_m, 1e-9))
                if travel_time_s(path, self.limits) >= remaining + wait:
                    continue  # waiting for the welder is quicker
            self.trackers[i] = _LegTracker(path, self.limits, tr.sample_step_m)

    def _predict(self, j: int, times: np.ndarray, min_speed: float = 0.0) -> np.ndarray:
        """(k, 2) where robot j will be at ``times`` (s) from now, by its own rule of motion."""
        cell = self.cell
        state = cell.state
        arc = int(state.robot_arc[j])
        if arc != welding.FREE:
            remaining = (1.0 - state.arc_progress[arc]) * cell.arc_lengths[arc]
            s = np.minimum(cell.weld_speed_mps * times, remaining)
            return cell.positions[j] + s[:, None] * cell.arc_directions[arc]
        tracker = self.trackers[j]
        if tracker is None:
            return np.repeat(cell.positions[j][None, :], len(times), axis=0)
        speed = max(float(np.linalg.norm(cell.velocities[j])), min_speed)
        if j in self._stopping or self.braking[j] is not None:
            # It brakes this step (it yields, or turns after a replan): it covers v^2 / 2a at most.
            a = self.limits.u_max_mps2
            return tracker.ahead(tracker.s, np.minimum(speed * times - 0.5 * a * times**2, speed**2 / (2 * a)))
        # Otherwise it speeds up and slows down as its speed profile says (from the speed it has now).
        a = self.limits.u_max_mps2
        dist = np.zeros(len(times))
        for k in range(1, len(times)):
            planned = tracker.profile.speed_at((tracker.s + dist[k - 1]) * tracker.scale)
            v = max(min(speed + a * times[k - 1], planned), min_speed)
            dist[k] = dist[k - 1] + v * (times[k] - times[k - 1])
        where = tracker.ahead(tracker.s, dist)
        # Passing over an unclaimed start (its goal's, or another's on the way), the simulator makes it
        # weld that arc: it jumps to the start and rides the seam. The simulator's own rule says when.
        k0, arc = self._first_capture(j, where)
        if arc is not None:
            ride = np.minimum(cell.weld_speed_mps * (times[k0:] - times[k0]), cell.arc_lengths[arc])
            where[k0:] = cell.arc_starts[arc] + ride[:, None] * cell.arc_directions[arc]
        return where

    def _first_capture(self, j: int, where: np.ndarray) -> tuple[int, int | None]:
        """(k, arc): the first of the (k, 2) predicted points ``where`` of free robot j at which
        :func:`weldcell.welding.capture` would hand it an arc, and that arc; (-1, None) for none.

        Asked of a copy of the welding state, the other robots held out of reach.
        """
        cell = self.cell
        if not welding.claimable(cell.state).any():
            return -1, None
        probe = cell.state.copy()
        d_start = np.full((cell.n_robots, cell.n_arcs), np.inf)
        d_path = np.linalg.norm(where[:, None, :] - cell.arc_starts[None, :, :], axis=2)
        for k, d in enumerate(d_path):
            d_start[j] = d
            captured = welding.pairs(welding.capture(probe, d_start, cell.capture_radius_m))
            if captured:
                return k, captured[0][1]
        return -1, None

    def _room_to_step(self, i: int, direction: np.ndarray) -> bool:
        """True when robot i can step ``direction`` (unit) a few centimetres without nearing an obstacle or wall."""
        cell = self.cell
        r = cell.robot_radii[i]
        for d in (0.03, 0.06):
            q = cell.positions[i] + d * direction
            if not cell.workspace.contains(q, r + 0.01):
                return False
            if len(cell.obstacle_centers) and np.any(
                np.linalg.norm(cell.obstacle_centers - q, axis=1) < cell.obstacle_radii + r + 0.01
            ):
                return False
        return True

    def _yield(self, i: int, welders_only: bool = False) -> np.ndarray | None:
        """None to go on; else the velocity (m/s) robot i should take instead: stop, or step aside.

        A parked robot (``welders_only``) only watches the welders, which cannot stop for it.
        """
        cell, tr = self.cell, self.tracking
        state = cell.state
        p, v = cell.positions[i], cell.velocities[i]
        speed = float(np.linalg.norm(v))
        horizon = speed / self.limits.u_max_mps2 + tr.yield_horizon_s
        times = np.arange(0.0, horizon + 1e-9, 0.05)
        # Where we go: along the path (shifted to where we are), or straight on while the
        # velocity has not turned yet (after a replan); either may conflict.
        along = self._predict(i, times, tr.yield_lookahead_mps)
        along = along + (p - along[0])
        straight = p + times[:, None] * v
        stay = np.repeat(p[None, :], len(times), axis=0)
        for j in range(cell.n_robots):
            if j == i:
                continue
            moving = state.robot_arc[j] != welding.FREE or (self.trackers[j] is not None and j < i and not welders_only)
            if not moving:
                continue
            theirs = self._predict(j, times)
            near = tr.yield_distance_m + cell.robot_radii[i] + cell.robot_radii[j]
            for mine in (along, straight):
                gap = np.linalg.norm(mine - theirs, axis=1)
                # Only while closing in, so a robot already beside another can move off.
                if gap.min() < near and gap.min() < gap[0] - 1e-6:
                    break
            else:
                continue
            gap_still = np.linalg.norm(stay - theirs, axis=1)
            if gap_still.min() < near and gap_still.min() < gap_still[0] - 1e-6:
                # It comes at us even if we stop (a welder cannot stop): step aside, square to its
                # motion at the closest approach, on the side we are already on.
                k = int(np.argmin(gap_still))
                heading = theirs[min(k + 1, len(times) - 1)] - theirs[max(k - 1, 0)]
                offset = p - theirs[k]
                if float(np.linalg.norm(heading)) > 1e-9:
                    side = np.array([-heading[1], heading[0]])
                    sides = [side, -side] if float(side @ offset) >= 0 else [-side, side]
                else:
                    sides = [offset]
                kept = self._dodges.get(i)
                if kept is not None and kept[0] == j:
                    sides.insert(0, kept[1])  # keep stepping the way we started: flip-flopping meets it
                for away in sides:
                    norm = float(np.linalg.norm(away))
                    if norm > 1e-9 and self._room_to_step(i, away / norm):
                        self._dodges[i] = (j, away / norm)
                        return away / norm * tr.yield_lookahead_mps
            return np.zeros(2)
        return None

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.cell = cell = self.task.snapshot()
        if self.plan is None or (self.tracking.replan and self._deviated()):
            self._replan()
        before = [tr for tr in self.trackers]
        self._advance_queues()
        parked = self._parked()
        blockers = (tuple(parked), tuple(cell.state.robot_arc.tolist()))
        if blockers != self._last_blockers or any(a is not b for a, b in zip(before, self.trackers)) or self._fresh:
            self._avoid_blockers(parked)
            self._last_blockers, self._fresh = blockers, False
        actions = {}
        self._stopping: set[int] = set()  # robots that brake this step (decided in priority order)
        for i, agent in enumerate(self.agents):
            if agent not in observations:
                continue
            p, v = cell.positions[i], cell.velocities[i]
            if cell.state.robot_arc[i] != welding.FREE:
                actions[agent] = np.zeros(2, np.float32)
                continue
            if self.braking[i] is not None and float(np.linalg.norm(v)) <= self.tracking.stopped_mps:
                # Stopped after a replan: take the new leg from exactly here.
                self.braking[i] = None
                if self.trackers[i] is not None:
                    path = self._path_to(i, self.trackers[i].goal, self._parked())
                    if path is not None:
                        self.trackers[i] = _LegTracker(path, self.limits, self.tracking.sample_step_m)
            tracker = self.trackers[i]
            if self.braking[i] is not None:
                _, closest = self.braking[i].project(p)
                v_ref = self.tracking.lateral_gain * (closest - p)  # brake hard, staying on the old path
            elif tracker is None:
                v_ref = self.tracking.lateral_gain * (self.hold[i] - p)  # parked: stay put
            else:
                v_ref = tracker.reference_velocity(p, v, self.dt, self.tracking.lateral_gain)
            parked_here = tracker is None and self.braking[i] is None
            dodging = self._dodges.get(i)
            instead = self._yield(i, welders_only=parked_here)
            if dodging is not None and self._dodges.get(i) is dodging:
                self._dodges.pop(i)  # no step aside this time: the next one may pick a fresh side
            # Braking or parked robots stop anyway; they only act on a step aside.
            if instead is not None and (tracker is not None and self.braking[i] is None or np.any(instead)):
                if not np.any(instead) and tracker is not None:
                    # Stop where we are on the path: brake along it, still pulled onto it (it may curve).
                    instead = self.tracking.lateral_gain * (tracker.closest - p)
                v_ref = instead
                self._stopping.add(i)
                if parked_here:
                    self.hold[i] = p + instead * self.dt
            u = np.clip((v_ref - v) / self.dt, -1.0, 1.0)
            actions[agent] = u.astype(np.float32)
        return actions


class FullSpeedPlannerPolicy(PlannerPolicy):
    """The planner's tracker on eq. (1)'s whole speed and force bounds (``--policy planner-full-speed``).

    :class:`PlannerPolicy` tracks its plan at ``TrackingConfig.speed_scale`` 0.85, keeping 15 % of the force for
    corrections; at full speed it welds faster on every cell we measured (on ``paper`` 91.2 steps against
    93.0 over 5 episodes), which is why training's ``demo_policy`` fastest has it among its candidates.
    """

    def __init__(self, config: PlanConfig | None = None, tracking: TrackingConfig | None = None, seed: int | None = None) -> None:
        super().__init__(config, tracking or TrackingConfig(speed_scale=1.0), seed)
