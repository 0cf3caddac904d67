"""``weldcell bench planner``: planning time per scene size, the heuristic's gap, and the planner policy.

:func:`planning_benchmark` plans generated cells of growing size (seeds
0..k-1 per size) with the exact assignment and with the heuristic, and rolls
the planner policy out in the simulator once per cell. :func:`markdown_table`
prints the rows as the table in docs/planner.md.
"""

from __future__ import annotations

import statistics
import time
from dataclasses import dataclass, replace

import numpy as np

from weldcell.planning.plan import PlanConfig, plan_scene
from weldcell.rollout import EpisodeResult, run_episodes

DEFAULT_SIZES: tuple[tuple[int, int, int], ...] = ((2, 2, 1), (3, 4, 2), (4, 6, 3), (4, 8, 4), (5, 10, 4), (6, 12, 5))
"""(robots, arcs, obstacles) of the cells measured, from 2 robots and 2 arcs up to 6 robots and 12 arcs."""


@dataclass(frozen=True)
class SizeResult:
    """Medians over the seeds of one scene size."""

    robots: int
    arcs: int
    obstacles: int
    seeds: int
    """Cells measured (generator seeds 0..seeds-1)."""
    exact_ms: float
    """Median wall-clock time of plan_scene with the exact assignment (makespan), milliseconds."""
    heuristic_ms: float
    """Median time of plan_scene with the heuristic assignment (makespan), milliseconds."""
    heuristic_gap: float
    """Mean relative makespan excess of the heuristic over the exact plan (0.0 = always optimal)."""
    completion: float
    """Fraction of cells where the planner policy welded every arc within the time limit."""
    collisions: float
    """Fraction of cells with any obstacle or robot-robot contact in the planner policy's rollout."""
    steps_over_plan: float
    """Mean of (simulated makespan steps / planned makespan steps) over completed rollouts."""


def _rollout(scene) -> EpisodeResult:
    """The planner policy's episode in ``scene`` (reset seed 0), through the one rollout loop."""
    import weldcell
    from weldcell.planning.tracking import PlannerPolicy

    env = weldcell.vector_env(scene, num_envs=1, autoreset_mode="disabled")
    try:
        (episode,) = run_episodes(env, PlannerPolicy(), [0])
    finally:
        env.close()
    return episode


def planning_benchmark(
    sizes: tuple[tuple[int, int, int], ...] = DEFAULT_SIZES, seeds: int = 5, rollouts: bool = True
) -> list[SizeResult]:
    """Measure every size in ``sizes`` on ``seeds`` generated cells each."""
    from weldcell.generator import random_scene

    results = []
    for n, m, k in sizes:
        exact_t, heur_t, gaps, done, contacts, over = [], [], [], [], [], []
        for seed in range(seeds):
            scene = random_scene(n, m, k, seed=seed)
            cfg = PlanConfig()
            t0 = time.perf_counter()
            exact = plan_scene(scene, config=cfg)
            exact_t.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            heuristic = plan_scene(scene, config=replace(cfg, exact_max_arcs=0))
            heur_t.append(time.perf_counter() - t0)
            gaps.append(heuristic.makespan_s / exact.makespan_s - 1.0)
            if rollouts:
                episode = _rollout(scene)
                done.append(episode.completed)
                contacts.append(episode.obstacle_collision or episode.robot_collision)
                if episode.completed:
                    over.append(episode.steps / exact.makespan_steps)
        results.append(
            SizeResult(
                n, m, k, seeds,
                exact_ms=1e3 * statistics.median(exact_t),
                heuristic_ms=1e3 * statistics.median(heur_t),
                heuristic_gap=float(np.mean(gaps)),
                completion=float(np.mean(done)) if done else float("nan"),
                collisions=float(np.mean(contacts)) if contacts else float("nan"),
                steps_over_plan=float(np.mean(over)) if over else float("nan"),
            )
        )
    return results


def _or_none(value: float, fmt: str, unit: str = "") -> str:
    """``value`` formatted, or "-" where it was not measured (NaN: no rollouts, or none completed)."""
    return "-" if np.isnan(value) else format(value, fmt) + unit


def markdown_table(results: list[SizeResult]) -> str:
    """The results as a Markdown table ("-" where the rollouts were not run)."""
    lines = [
        "| robots x arcs (obstacles) | exact plan (ms) | heuristic plan (ms) | heuristic makespan gap | "
        "planner policy: all welded | any contact | sim steps / planned steps |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in results:
        lines.append(
            f"| {r.robots} x {r.arcs} ({r.obstacles}) | {r.exact_ms:.1f} | {r.heuristic_ms:.1f} | "
            f"{100 * r.heuristic_gap:.1f}% | {_or_none(100 * r.completion, '.0f', '%')} | "
            f"{_or_none(100 * r.collisions, '.0f', '%')} | {_or_none(r.steps_over_plan, '.3f')} |"
        )
    return "\n".join(lines)
