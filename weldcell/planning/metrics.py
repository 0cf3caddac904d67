"""How close a policy comes to the reference planner: "almost shortest" as a number.

For a scene and a start state the planner gives two references:

- the **shortest plan** (objective ``length``): its total path length, travel
  plus seams, is what the simulator's ``path_length_m`` sums over robots;
- the **fastest plan** (objective ``makespan``): the time its last seam is done.

A policy's ratios are its own total path length over the first and its
makespan over the second. 1.0 means "as good as the planner"; the learned
policy of the paper should come close to it. Two caveats, both documented in
docs/planner.md: the planner keeps a safety margin from obstacles (so a
policy that shaves past them can score a little under 1), and the simulator
captures an arc within 0.05 m of its start at any speed while the planner
stops on the start (so the makespan ratio of the planner's own tracking
policy is a little under 1). Ratios are only meaningful for completed
episodes; for the others they are None.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from weldcell.planning.plan import Plan, PlanConfig, plan_scene
from weldcell.scene import Scene


@dataclass(frozen=True)
class PlannerReference:
    """The planner's numbers for one scene and start state."""

    path_length_m: float
    """Total path length of the shortest plan (travel + seams), metres."""
    makespan_s: float
    """Makespan of the fastest plan, seconds."""
    makespan_steps: int
    """The same in control steps (rounded up)."""
    shortest: Plan
    """The plan that minimises total path length."""
    fastest: Plan
    """The plan that minimises makespan."""


@dataclass(frozen=True)
class QualityRatios:
    """A policy's numbers relative to the planner's (None where undefined)."""

    path_length_ratio: float | None
    """Policy total path length / planner's shortest total path length."""
    makespan_ratio: float | None
    """Policy makespan / planner's fastest makespan (completed episodes only)."""


_CACHE: dict[tuple, PlannerReference] = {}
_CACHE_SIZE = 64


def planner_reference(scene: Scene, starts: np.ndarray | None = None, config: PlanConfig | None = None) -> PlannerReference:
    """Plan ``scene`` from ``starts`` (default: the scene's) for both objectives. Cached per start state."""
    cfg = config or PlanConfig()
    starts = np.array([r.start for r in scene.robots], float) if starts is None else np.asarray(starts, float)
    key = (_scene_key(scene), np.round(starts, 9).tobytes(), replace(cfg, objective="length"))
    if key not in _CACHE:
        shortest = plan_scene(scene, starts, replace(cfg, objective="length"))
        fastest = plan_scene(scene, starts, replace(cfg, objective="makespan"))
        if len(_CACHE) >= _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
        _CACHE[key] = PlannerReference(shortest.path_length_m, fastest.makespan_s, fastest.makespan_steps, shortest, fastest)
    return _CACHE[key]


def _scene_key(scene: Scene) -> bytes:
    # By content, not identity: a new Scene object of the same layout may reuse the plans.
    parts = [np.array([r.radius_m for r in scene.robots], float)]
    parts += [np.array([[*a.start, *a.end] for a in scene.arcs], float).reshape(-1)]
    parts += [np.array([[*o.center, o.radius_m] for o in scene.obstacles], float).reshape(-1)]
    return b"|".join(p.tobytes() for p in parts)


def reference_for_env(env, config: PlanConfig | None = None) -> PlannerReference:
    """The reference for a PettingZoo env right after ``reset`` (its true start positions and task options)."""
    cell = env.task.snapshot()
    cfg = config or PlanConfig.for_task(cell)
    return planner_reference(cell.scene, cell.positions, cfg)


def quality_ratios(
    reference: PlannerReference,
    path_length_m: float | list[float] | np.ndarray,
    makespan_steps: int | None,
    control_timestep_s: float = 0.1,
    completed: bool | None = None,
) -> QualityRatios:
    """A policy's path-length and makespan ratios to the planner's.

    ``path_length_m``: the policy's total (or per-robot, summed here) path
    length, metres; ``makespan_steps``: control steps until every arc was
    welded, None if the episode did not complete. ``completed`` defaults to
    ``makespan_steps is not None``; both ratios are None for an incomplete
    episode (an unfinished job's path is not comparable).
    """
    done = makespan_steps is not None if completed is None else completed
    if not done:
        return QualityRatios(None, None)
    total = float(np.sum(path_length_m))
    length_ratio = total / reference.path_length_m if reference.path_length_m > 0 else None
    makespan_ratio = None
    if makespan_steps is not None and reference.makespan_s > 0:
        makespan_ratio = makespan_steps * control_timestep_s / reference.makespan_s
    return QualityRatios(length_ratio, makespan_ratio)


def mean_ratios(ratios: list[QualityRatios]) -> dict[str, float | None]:
    """Means over the episodes where each ratio is defined: ``path_length_ratio_mean``, ``makespan_ratio_mean``."""
    out: dict[str, float | None] = {}
    for name in ("path_length_ratio", "makespan_ratio"):
        values = [getattr(r, name) for r in ratios if getattr(r, name) is not None]
        out[f"{name}_mean"] = float(np.mean(values)) if values else None
    return out
