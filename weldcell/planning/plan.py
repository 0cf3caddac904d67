"""The reference plan of a scene: who welds what, in which order, along which paths, and how long it takes.

:func:`plan_scene` puts the pieces together:

1. obstacles are inflated by the robot's radius plus ``margin_m`` and the
   shortest obstacle-free paths between every robot start, arc start and arc
   end come from the tangent visibility graph (:mod:`.geometry`);
2. each path's travel time comes from the speed model of :mod:`.timing`
   (eq. (1)'s bounds, rest to rest); welding arc j takes length_j / weld speed;
3. the arcs are assigned and ordered (:mod:`.assignment`): exactly (dynamic
   programming over subsets) up to ``exact_max_arcs`` arcs, by a heuristic
   (cheapest insertion + local search) above that.

Objectives: ``"length"`` minimises the total path length (travel plus seams);
``"makespan"`` minimises the time at which the last seam is finished (then
the total time, to break ties). Both objectives use the shortest paths; the
makespan is that of those paths under the speed model, so it is an upper
bound on the best possible makespan, not the exact minimum.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace

import numpy as np

from weldcell import naming
from weldcell.errors import OptionError, SceneError
from weldcell.planning.assignment import AssignmentProblem, solve_exact, solve_heuristic
from weldcell.planning.geometry import Box, Path, TangentGraph
from weldcell.planning.timing import MotionLimits, travel_time_s
from weldcell.scene import Scene

OBJECTIVES = ("length", "makespan")
"""What a plan minimises: total path length (m) or makespan (s)."""


@dataclass(frozen=True)
class PlanConfig:
    """Options of :func:`plan_scene` (each is a flag of ``weldcell plan``)."""

    objective: str = "makespan"
    """``"length"`` (total path length) or ``"makespan"`` (time until the last seam is done)."""
    margin_m: float = 0.03
    """Clearance kept from obstacles and walls on top of the robot's and obstacle's radii, metres."""
    weld_speed_mps: float = 0.1
    """Speed along a seam while welding, m/s (the task's ``weld_speed_mps``)."""
    control_timestep_s: float = 0.1
    """Seconds per simulator control step, to report the makespan in steps."""
    v_max_mps: float = 1.0
    """Per-axis speed bound of eq. (1), m/s."""
    u_max_mps2: float = 1.0
    """Per-axis force bound of eq. (1) (mass 1 kg), m/s^2."""
    exact_max_arcs: int = 12
    """Up to this many arcs the assignment is exact; above it, the heuristic."""
    heuristic_restarts: int = 30
    """Iterated-local-search rounds of the heuristic."""
    seed: int = 0
    """Seed of the heuristic's random kicks (the plan is deterministic per seed)."""

    def __post_init__(self) -> None:
        if self.objective not in OBJECTIVES:
            raise OptionError(f"objective={self.objective!r}: use one of {', '.join(OBJECTIVES)}")
        for name in ("weld_speed_mps", "control_timestep_s", "v_max_mps", "u_max_mps2"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise OptionError(f"{name}={value!r}: must be a positive number")
        if not (isinstance(self.margin_m, (int, float)) and math.isfinite(self.margin_m) and self.margin_m >= 0):
            raise OptionError(f"margin_m={self.margin_m!r}: must be a number >= 0 (metres)")
        if not isinstance(self.exact_max_arcs, int) or not 0 <= self.exact_max_arcs <= 16:
            raise OptionError(f"exact_max_arcs={self.exact_max_arcs!r}: must be a whole number in 0..16 (exact search grows as 3^m)")
        if not isinstance(self.heuristic_restarts, int) or self.heuristic_restarts < 0:
            raise OptionError(f"heuristic_restarts={self.heuristic_restarts!r}: must be a whole number >= 0")

    @property
    def limits(self) -> MotionLimits:
        return MotionLimits(self.v_max_mps, self.u_max_mps2)

    @classmethod
    def for_task(cls, task_config, **overrides) -> PlanConfig:
        """The planner options matching a task's weld speed, control timestep and speed limit.

        ``task_config`` is a :class:`weldcell.task.TaskConfig` or a :class:`weldcell.snapshot.CellSnapshot`
        (both have ``weld_speed_mps``, ``control_timestep_s`` and ``velocity_limit_mps``)."""
        return cls(
            weld_speed_mps=task_config.weld_speed_mps,
            control_timestep_s=task_config.control_timestep_s,
            v_max_mps=task_config.velocity_limit_mps,
            **overrides,
        )


@dataclass(frozen=True)
class Leg:
    """One robot travelling to an arc and welding it."""

    arc: str
    """The arc's name (the ID of ``arc_ID_start``)."""
    arc_index: int
    """Index of the arc in scene order."""
    path: Path = field(repr=False)
    """Obstacle-free travel path from the previous position to the arc's start."""
    travel_time_s: float
    """Time to travel ``path`` from rest to rest (see :mod:`.timing`)."""
    weld_length_m: float
    """Seam length, metres."""
    weld_time_s: float
    """Seam length / weld speed."""
    depart_s: float
    """When the robot leaves for this arc (plan time, seconds)."""

    @property
    def travel_length_m(self) -> float:
        return self.path.length_m

    @property
    def arrive_s(self) -> float:
        return self.depart_s + self.travel_time_s

    @property
    def finish_s(self) -> float:
        return self.arrive_s + self.weld_time_s


@dataclass(frozen=True)
class Route:
    """Everything one robot does in a plan."""

    robot: str
    """The robot's body name."""
    robot_index: int
    """Index of the robot in scene order."""
    start: tuple[float, float]
    """Where the robot starts (or becomes free), metres."""
    ready_s: float
    """When the robot becomes free (0, or the end of a seam it is welding)."""
    legs: tuple[Leg, ...]
    """Arcs in welding order."""

    @property
    def travel_length_m(self) -> float:
        return float(sum(leg.travel_length_m for leg in self.legs))

    @property
    def weld_length_m(self) -> float:
        return float(sum(leg.weld_length_m for leg in self.legs))

    @property
    def finish_s(self) -> float:
        return self.legs[-1].finish_s if self.legs else self.ready_s


@dataclass(frozen=True)
class Plan:
    """A complete plan for a scene and start state."""

    scene: str
    """Label of the scene planned."""
    config: PlanConfig
    """The options used."""
    method: str
    """``"exact"`` or ``"heuristic"`` (how the assignment was found)."""
    routes: tuple[Route, ...]
    """One route per robot, in scene order."""
    planning_time_s: float
    """Wall-clock seconds spent planning."""
    notes: tuple[str, ...] = ()
    """Adjustments made (e.g. an obstacle's margin reduced because an arc lies close to it)."""

    @property
    def travel_length_m(self) -> float:
        """Total length travelled between seams, all robots, metres."""
        return float(sum(r.travel_length_m for r in self.routes))

    @property
    def weld_length_m(self) -> float:
        """Total seam length welded, metres."""
        return float(sum(r.weld_length_m for r in self.routes))

    @property
    def path_length_m(self) -> float:
        """Total path length, travel plus seams (what the simulator's ``path_length_m`` sums), metres."""
        return self.travel_length_m + self.weld_length_m

    @property
    def makespan_s(self) -> float:
        """Time at which the last seam is finished, seconds."""
        return float(max((r.finish_s for r in self.routes), default=0.0))

    @property
    def makespan_steps(self) -> int:
        """The makespan in simulator control steps (rounded up)."""
        return int(math.ceil(self.makespan_s / self.config.control_timestep_s - 1e-9))

    def assignment(self) -> dict[str, list[str]]:
        """Robot name -> arc names in welding order."""
        return {r.robot: [leg.arc for leg in r.legs] for r in self.routes}

    def table(self) -> str:
        """A readable summary: one block per robot, then the totals."""
        cfg = self.config
        lines = [
            f"plan for {self.scene}: objective {cfg.objective}, {self.method} assignment, "
            f"margin {cfg.margin_m:.3f} m, planned in {self.planning_time_s * 1e3:.1f} ms"
        ]
        for r in self.routes:
            head = f"  {r.robot}: start ({r.start[0]:+.3f}, {r.start[1]:+.3f})"
            if r.ready_s > 0:
                head += f", free at {r.ready_s:.2f} s"
            lines.append(head + ("" if r.legs else ", idle"))
            for leg in r.legs:
                lines.append(
                    f"    -> arc {leg.arc:<6} travel {leg.travel_length_m:6.3f} m {leg.travel_time_s:6.2f} s | "
                    f"weld {leg.weld_length_m:5.3f} m {leg.weld_time_s:6.2f} s | done at {leg.finish_s:6.2f} s"
                )
        lines.append(
            f"  path length {self.path_length_m:.3f} m (travel {self.travel_length_m:.3f} m + seams {self.weld_length_m:.3f} m)"
        )
        lines.append(f"  makespan    {self.makespan_s:.2f} s = {self.makespan_steps} control steps of {cfg.control_timestep_s:g} s")
        lines += [f"  note: {n}" for n in self.notes]
        return "\n".join(lines)


@dataclass
class _Roadmap:
    """Shortest paths for one robot radius: points are [robot starts..., arc starts..., arc ends...]."""

    graph: TangentGraph
    n_starts: int
    n_arcs: int
    _times: dict[tuple[int, int], float] = field(default_factory=dict)

    def start_idx(self, r: int) -> int:
        return r

    def arc_start_idx(self, k: int) -> int:
        return self.n_starts + k

    def arc_end_idx(self, k: int) -> int:
        return self.n_starts + self.n_arcs + k

    def length(self, u: int, v: int) -> float:
        return self.graph.distance(u, v)

    def time(self, u: int, v: int, limits: MotionLimits) -> float:
        if (u, v) not in self._times:
            path = self.graph.path(u, v)
            self._times[(u, v)] = math.inf if path is None else travel_time_s(path, limits)
        return self._times[(u, v)]


def inflated_obstacles(scene: Scene, robot_radius_m: float, margin_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(k, 2) centres and (k,) radii of the obstacles grown by robot radius + margin."""
    centers = np.array([o.center for o in scene.obstacles], float).reshape(-1, 2)
    radii = np.array([o.radius_m for o in scene.obstacles], float) + robot_radius_m + margin_m
    return centers, radii


def planning_disks(
    scene: Scene, robot_radius_m: float, margin_m: float, points: np.ndarray, labels: list[str] | None = None,
    notes: list[str] | None = None,
) -> tuple[np.ndarray, np.ndarray, Box]:
    """(centres, radii, box) the roadmap plans around, for a robot that must visit ``points``.

    Obstacles are grown by the robot's radius plus ``margin_m``; where a point
    to visit lies inside that margin, the obstacle keeps half the point's
    clearance instead (and a note says so). A point in contact is a SceneError.
    The box bounds the robot's centre, per axis: the scene's workspace (its walls) less radius and margin.
    """
    points = np.asarray(points, float).reshape(-1, 2)
    labels = labels or [f"point ({p[0]:+.3f}, {p[1]:+.3f})" for p in points]
    centers, radii = inflated_obstacles(scene, robot_radius_m, margin_m)
    for i, o in enumerate(scene.obstacles):
        dist = np.linalg.norm(points - centers[i], axis=1)
        j = int(np.argmin(dist)) if len(dist) else -1
        if j < 0 or dist[j] > radii[i]:
            continue
        contact = o.radius_m + robot_radius_m
        if dist[j] <= contact:
            raise SceneError(
                f"{scene.label}: {labels[j]} at ({points[j][0]:+.3f}, {points[j][1]:+.3f}) is within {contact:.3f} m of "
                f"<geom name=\"{o.name}\"> (a robot there touches it); move the site or the obstacle apart"
            )
        # A point the robot must visit lies inside the margin: keep the margin only up to that point.
        radii[i] = contact + 0.5 * (float(dist[j]) - contact)
        if notes is not None:
            notes.append(
                f"{labels[j]} lies {dist[j] - contact:.3f} m from {o.name}, inside the margin: "
                f"that obstacle is kept {radii[i] - contact:.3f} m clear instead"
            )
    ws = scene.workspace
    lo = np.array([ws.x_min, ws.y_min]) + robot_radius_m + margin_m
    hi = np.array([ws.x_max, ws.y_max]) - robot_radius_m - margin_m
    if len(points):
        # A point the robot must visit closer to a wall than that widens the box to it (it is reachable).
        lo, hi = np.minimum(lo, points.min(axis=0)), np.maximum(hi, points.max(axis=0))
    return centers, radii, (lo, hi)


def _roadmap(
    scene: Scene, robot_radius_m: float, starts: np.ndarray, arcs: list[int], margin_m: float, notes: list[str]
) -> _Roadmap:
    arc_starts = np.array([scene.arcs[k].start for k in arcs], float).reshape(-1, 2)
    arc_ends = np.array([scene.arcs[k].end for k in arcs], float).reshape(-1, 2)
    points = np.concatenate([starts, arc_starts, arc_ends])
    labels = [f"start of {r.name}" for r in scene.robots]
    labels += [naming.arc_site(scene.arcs[k].name, "start") for k in arcs]
    labels += [naming.arc_site(scene.arcs[k].name, "end") for k in arcs]
    centers, radii, box = planning_disks(scene, robot_radius_m, margin_m, points, labels, notes)
    return _Roadmap(TangentGraph(points, centers, radii, box), len(starts), len(arcs))


def plan_scene(
    scene: Scene,
    starts: np.ndarray | None = None,
    config: PlanConfig | None = None,
    *,
    arcs: list[int] | None = None,
    ready_s: np.ndarray | None = None,
) -> Plan:
    """Plan ``scene``: assignment, order and paths of every arc, and the resulting length and makespan.

    ``starts`` (n, 2): where the robots are (default: the scene's start
    positions); ``arcs``: indices of the arcs still to weld (default: all);
    ``ready_s`` (n,): when each robot becomes free (default: 0; a robot
    still welding a seam is free at its end). Raises SceneError when an arc
    cannot be reached.
    """
    t0 = time.perf_counter()
    cfg = config or PlanConfig()
    n = len(scene.robots)
    starts = np.array([r.start for r in scene.robots], float) if starts is None else np.asarray(starts, float).reshape(n, 2)
    arcs = list(range(len(scene.arcs))) if arcs is None else [int(k) for k in arcs]
    ready = np.zeros(n) if ready_s is None else np.asarray(ready_s, float).reshape(n)
    notes: list[str] = []
    m = len(arcs)

    # One roadmap per distinct robot radius (the inflation depends on it).
    roadmaps: dict[float, _Roadmap] = {}
    for r in scene.robots:
        if r.radius_m not in roadmaps:
            roadmaps[r.radius_m] = _roadmap(scene, r.radius_m, starts, arcs, cfg.margin_m, notes)
    limits = cfg.limits
    start_len = np.empty((n, m))
    start_time = np.empty((n, m))
    leg_len = np.empty((n, m, m))
    leg_time = np.empty((n, m, m))
    for i, robot in enumerate(scene.robots):
        rm = roadmaps[robot.radius_m]
        for a in range(m):
            u, v = rm.start_idx(i), rm.arc_start_idx(a)
            start_len[i, a], start_time[i, a] = rm.length(u, v), rm.time(u, v, limits)
            for b in range(m):
                u = rm.arc_end_idx(a)
                v = rm.arc_start_idx(b)
                leg_len[i, a, b] = rm.length(u, v) if a != b else math.inf
                leg_time[i, a, b] = rm.time(u, v, limits) if a != b else math.inf
    weld_len = np.array([scene.arcs[k].length_m for k in arcs], float)
    weld_time = weld_len / cfg.weld_speed_mps

    if cfg.objective == "length":
        problem = AssignmentProblem.build(start_len, leg_len, weld_len)
        combine = "sum"
    else:
        problem = AssignmentProblem.build(start_time, leg_time, weld_time, ready)
        combine = "max"
    _check_reachable(scene, arcs, start_len, leg_len, cfg)
    if m <= cfg.exact_max_arcs:
        method, routes = "exact", solve_exact(problem, combine)
    else:
        method = "heuristic"
        routes = solve_heuristic(problem, combine, restarts=cfg.heuristic_restarts, seed=cfg.seed)
    if not math.isfinite(problem.score(routes, combine)[0]):
        raise SceneError(
            f"{scene.label}: no robot can reach every arc without crossing an obstacle inflated by {cfg.margin_m} m; "
            "move the arcs or obstacles apart or lower the planner margin"
        )

    built = []
    for i, robot in enumerate(scene.robots):
        rm = roadmaps[robot.radius_m]
        clock, prev, legs = float(ready[i]), rm.start_idx(i), []
        for a in routes[i]:
            target = rm.arc_start_idx(a)
            path = rm.graph.path(prev, target)
            leg = Leg(
                arc=scene.arcs[arcs[a]].name,
                arc_index=arcs[a],
                path=path,
                travel_time_s=rm.time(prev, target, limits),
                weld_length_m=float(weld_len[a]),
                weld_time_s=float(weld_time[a]),
                depart_s=clock,
            )
            legs.append(leg)
            clock, prev = leg.finish_s, rm.arc_end_idx(a)
        built.append(Route(robot.name, i, (float(starts[i][0]), float(starts[i][1])), float(ready[i]), tuple(legs)))
    return Plan(scene.label, cfg, method, tuple(built), time.perf_counter() - t0, tuple(dict.fromkeys(notes)))


def _check_reachable(scene: Scene, arcs: list[int], start_len: np.ndarray, leg_len: np.ndarray, cfg: PlanConfig) -> None:
    """Name the first arc whose start no robot start and no other arc's end can reach."""
    for a, k in enumerate(arcs):
        if np.isfinite(start_len[:, a]).any() or np.isfinite(leg_len[:, :, a]).any():
            continue
        name = scene.arcs[k].name
        raise SceneError(
            f"{scene.label}: arc_{name}_start cannot be reached from any robot without crossing an obstacle "
            f"(inflated by robot radius + margin {cfg.margin_m} m); move the site or the obstacles, or lower the margin"
        )


def plan_both(scene: Scene, starts: np.ndarray | None = None, config: PlanConfig | None = None) -> tuple[Plan, Plan]:
    """(shortest plan, fastest plan) for the same scene and start state."""
    cfg = config or PlanConfig()
    return plan_scene(scene, starts, replace(cfg, objective="length")), plan_scene(scene, starts, replace(cfg, objective="makespan"))
