"""Policy-agnostic evaluation over the batched env.

Any :class:`weldcell.policies.Policy` (scripted, planner, or a trained
checkpoint loaded by the CLI) is rolled out by the one rollout loop,
:func:`weldcell.rollout.run_episodes` (:func:`run_episode` for one); all the
numbers a report needs are computed from those episodes in one place,
:func:`summarize`, so a new metric is one line there.

Definitions (per episode):

- *completed*: every arc welded (the env terminated), within the time limit;
- *makespan*: control steps until the last arc is welded (completed episodes only);
- *obstacle collision*: some robot touched an obstacle at some step (eq. 5's test);
- *robot collision*: some pair of robots touched at some step;
- *path length*: metres travelled by each robot, welding included.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from weldcell.files import atomic_write
from weldcell.policies import Policy
from weldcell.rollout import RATIO_MAX_ARCS, EpisodeResult, run_episodes, vector_env_like

__all__ = ["EpisodeResult", "RATIO_MAX_ARCS", "Evaluation", "evaluate", "run_episode", "summarize", "score", "format_metrics", "comparison_table"]


def run_episode(
    env: Any,
    policy: Policy,
    seed: int | None = None,
    record_trajectory: bool = False,
    planner_ratios: bool = False,
    ratio_max_arcs: int = RATIO_MAX_ARCS,
) -> EpisodeResult:
    """Roll ``policy`` out for one episode of ``env`` (a single env, or a vector env) with reset ``seed``.

    With ``planner_ratios`` the reference planner plans the same start state
    and the result carries the path-length and makespan ratios to it, for a
    cell of at most ``ratio_max_arcs`` arcs (else ``planner_ratios_skipped``).
    """
    return run_episodes(
        vector_env_like(env), policy, [seed], record_trajectories=record_trajectory,
        planner_ratios=planner_ratios, ratio_max_arcs=ratio_max_arcs,
    )[0]


def summarize(episodes: Sequence[EpisodeResult], time_limit_steps: int | None = None) -> dict[str, Any]:
    """Every reported metric, from a list of episodes (the one place to add one).

    Rates are fractions of episodes in [0, 1]. ``makespan_steps_mean`` is over
    completed episodes only (None if none completed);
    ``makespan_steps_censored_mean`` counts an incomplete episode as
    ``time_limit_steps``, so policies that fail are not flattered.
    """
    n = len(episodes)
    if n == 0:
        raise ValueError("summarize() needs at least one episode")
    completed = np.array([e.completed for e in episodes])
    makespans = [e.makespan_steps for e in episodes if e.makespan_steps is not None]
    limit = time_limit_steps if time_limit_steps is not None else max(e.steps for e in episodes)
    # Per robot only where every episode has the same robots (episodes over a range of sizes have not: None there).
    same_robots = len({len(e.path_length_m) for e in episodes}) == 1
    path_totals = [float(np.sum(e.path_length_m)) for e in episodes]
    return_totals = [float(np.sum(e.returns)) for e in episodes]
    obstacle = np.array([e.obstacle_collision for e in episodes])
    robot = np.array([e.robot_collision for e in episodes])
    clean = np.array([e.clean_success for e in episodes])
    success = np.array([e.success for e in episodes])
    return {
        "episodes": n,
        "completion_rate": float(completed.mean()),
        "arcs_welded_mean": float(np.mean([e.arcs_welded for e in episodes])),
        "obstacle_collision_rate": float(obstacle.mean()),
        "obstacle_free_rate": float((~obstacle).mean()),
        "robot_collision_rate": float(robot.mean()),
        "robot_contact_steps_mean": float(np.mean([e.robot_contact_steps for e in episodes])),
        "success_rate": float(success.mean()),
        "robot_contact_free_rate": float((~robot).mean()),
        "clean_success_rate": float(clean.mean()),
        "makespan_steps_mean": float(np.mean(makespans)) if makespans else None,
        "makespan_steps_std": float(np.std(makespans)) if makespans else None,
        "makespan_steps_censored_mean": float(np.mean([e.makespan_steps or limit for e in episodes])),
        "path_length_m_per_robot": np.mean([e.path_length_m for e in episodes], axis=0).tolist() if same_robots else None,
        "path_length_m_total": float(np.mean(path_totals)),
        "return_per_robot": np.mean([e.returns for e in episodes], axis=0).tolist() if same_robots else None,
        "return_mean": float(np.mean(return_totals)),
        "steps_mean": float(np.mean([e.steps for e in episodes])),
        # Ratios to the reference planner (None unless evaluated with planner_ratios, or nothing completed).
        **{
            f"{name}_mean": (float(np.mean(values)) if values else None)
            for name in ("path_length_ratio", "makespan_ratio")
            for values in [[getattr(e, name) for e in episodes if getattr(e, name) is not None]]
        },
        # Episodes whose ratios were skipped: a cell too large to plan quickly (RATIO_MAX_ARCS).
        "planner_ratios_skipped": int(sum(e.planner_ratios_skipped for e in episodes)),
    }


def score(metrics: dict[str, Any]) -> tuple[float, float, float]:
    """Order of merit of a policy's evaluation, compared key by key (a learner's checkpoint selection may put
    its own keys first, such as a solved rule's rates).

    1. the success rate (every arc welded, no obstacle touched): the welding targets;
    2. the fraction of episodes without robot-robot contact: a policy that never
       collides is preferred to a slightly faster one that sometimes does;
    3. minus the mean makespan (an incomplete episode counts as the time limit).
    """
    return (metrics["success_rate"], metrics["robot_contact_free_rate"], -metrics["makespan_steps_censored_mean"])


@dataclass
class Evaluation:
    """Episodes of one policy and their summary."""

    policy: str
    """What was evaluated (a checkpoint path or a scripted policy's name)."""
    scene: str
    """The scene it ran on."""
    metrics: dict[str, Any]
    """Output of :func:`summarize`."""
    episodes: list[EpisodeResult]
    """Per-episode results (with trajectories if recorded)."""

    def to_dict(self, with_episodes: bool = True) -> dict[str, Any]:
        d: dict[str, Any] = {"policy": self.policy, "scene": self.scene, "metrics": self.metrics}
        if with_episodes:
            d["episodes"] = [e.to_dict() for e in self.episodes]
        return d

    def write_json(self, path: str | os.PathLike) -> Path:
        path = Path(path)
        text = json.dumps(self.to_dict(), indent=2) + "\n"
        atomic_write(path, lambda f: f.write(text.encode()))
        return path


def evaluate(
    env: Any,
    policy: Policy,
    episodes: int,
    seed: int = 0,
    record_trajectories: bool = False,
    label: str = "",
    on_episode: Callable[[EpisodeResult], None] | None = None,
    stop_when: Callable[[list[EpisodeResult]], bool] | None = None,
    planner_ratios: bool = False,
    ratio_max_arcs: int = RATIO_MAX_ARCS,
    num_envs: int | None = None,
    layout_seeds: Sequence[int] | None = None,
) -> Evaluation:
    """Run ``episodes`` rollouts with reset seeds ``seed, seed+1, ...`` and summarise them.

    ``env`` is a single env or a vector env of the cell; ``num_envs`` cells
    (default: a vector env's own B, else 1) run the episodes side by side (:func:`weldcell.rollout.run_episodes`; the
    per-episode results do not depend on it). ``stop_when(results_so_far)``
    returning True ends the evaluation early (the summary then covers the
    episodes run; ``metrics["episodes"]`` says how many). ``layout_seeds``: one
    generator seed per episode for a ``random:`` scene (its layout; see
    :func:`weldcell.rollout.run_episodes`).
    """
    venv = vector_env_like(env, num_envs)
    results = run_episodes(
        venv, policy, [seed + k for k in range(episodes)], record_trajectories=record_trajectories,
        planner_ratios=planner_ratios, ratio_max_arcs=ratio_max_arcs, on_episode=on_episode, stop_when=stop_when,
        layout_seeds=layout_seeds,
    )
    metrics = summarize(results, venv.config.time_limit_steps)
    scene = venv.scenes[0]
    scene = str(scene.source) if scene.source is not None else scene.label
    return Evaluation(policy=label or type(policy).__name__, scene=scene, metrics=metrics, episodes=results)


def format_metrics(metrics: dict[str, Any]) -> str:
    """A few aligned lines for the terminal."""

    def pct(x: float) -> str:
        return f"{100 * x:5.1f}%"

    makespan = metrics["makespan_steps_mean"]
    lines = [
        f"episodes              {metrics['episodes']}",
        f"completion (all arcs) {pct(metrics['completion_rate'])}   arcs welded/episode {metrics['arcs_welded_mean']:.2f}",
        f"obstacle collision    {pct(metrics['obstacle_collision_rate'])} of episodes",
        f"robot-robot collision {pct(metrics['robot_collision_rate'])} of episodes",
        f"makespan              {'-' if makespan is None else f'{makespan:.1f}'} steps (completed episodes)",
        "path length           "
        + "  ".join(f"{p:.2f}" for p in metrics["path_length_m_per_robot"] or [])
        + f"  total {metrics['path_length_m_total']:.2f} m",
        f"mean return           {metrics['return_mean']:.2f}",
    ]
    length, time = metrics.get("path_length_ratio_mean"), metrics.get("makespan_ratio_mean")
    if length is not None or time is not None:
        def fmt(x):
            return "-" if x is None else f"{x:.3f}"

        lines.append(f"vs planner            path length x{fmt(length)}   makespan x{fmt(time)}")
    skipped = metrics.get("planner_ratios_skipped", 0)
    if skipped:
        lines.append(
            f"vs planner            skipped in {skipped} of {metrics['episodes']} episodes: the cell has more arcs than "
            "the planner handles quickly (--ratio-max-arcs, default 12)"
        )
    return "\n".join(lines)


COMPARISON_COLUMNS = (
    ("completion", "completion_rate", "{:.0%}"),
    ("obstacle-free", "obstacle_free_rate", "{:.0%}"),
    ("robot contact", "robot_collision_rate", "{:.0%}"),
    ("makespan (steps)", "makespan_steps_mean", "{:.1f}"),
    ("path (m)", "path_length_m_total", "{:.2f}"),
    ("path / planner", "path_length_ratio_mean", "{:.3f}"),
    ("makespan / planner", "makespan_ratio_mean", "{:.3f}"),
    ("return", "return_mean", "{:.1f}"),
)


def comparison_table(evaluations: Sequence[Evaluation], markdown: bool = False) -> str:
    """Policies side by side (rows) over the same scene and seeds."""
    header = ["policy"] + [name for name, _, _ in COMPARISON_COLUMNS]
    rows = []
    for ev in evaluations:
        row = [ev.policy]
        for _, key, fmt in COMPARISON_COLUMNS:
            value = ev.metrics.get(key)
            row.append("-" if value is None else fmt.format(value))
        rows.append(row)
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(str(x)) for x in col) for col in zip(header, *rows)]
    fmt_row = lambda r: "  ".join(str(x).rjust(w) if i else str(x).ljust(w) for i, (x, w) in enumerate(zip(r, widths)))  # noqa: E731
    return "\n".join([fmt_row(header), fmt_row(["-" * w for w in widths])] + [fmt_row(r) for r in rows])
