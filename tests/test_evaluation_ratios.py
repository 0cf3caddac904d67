"""Evaluation reports each policy's path length and makespan relative to the reference planner."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

import weldcell
from weldcell.evaluation import comparison_table, evaluate
from weldcell.planning.metrics import planner_reference
from weldcell.policies import make_policy


def test_ratios_are_the_policys_numbers_over_the_planners():
    env = weldcell.parallel_env("paper")
    greedy = evaluate(env, make_policy("greedy"), 1, planner_ratios=True, label="greedy")
    episode = greedy.episodes[0]
    scene = weldcell.load_scene("paper")
    ref = planner_reference(scene, np.array([r.start for r in scene.robots]), _plan_config(env))
    assert episode.path_length_ratio == pytest.approx(sum(episode.path_length_m) / ref.path_length_m)
    assert episode.makespan_ratio == pytest.approx(episode.makespan_steps * 0.1 / ref.makespan_s)
    # Greedy drives straight at its nearest arc: close to the shortest total path, slower than the fastest plan.
    assert 1.0 <= episode.path_length_ratio < 1.2
    assert episode.makespan_ratio > 1.0
    assert greedy.metrics["path_length_ratio_mean"] == pytest.approx(episode.path_length_ratio)


def _plan_config(env):
    from weldcell.planning.plan import PlanConfig

    return PlanConfig.for_task(env.task.config)


def test_no_ratios_unless_asked_and_none_for_unfinished_episodes():
    env = weldcell.parallel_env("paper", time_limit_steps=20)
    plain = evaluate(env, make_policy("greedy"), 1)
    assert plain.episodes[0].path_length_ratio is None and plain.metrics["makespan_ratio_mean"] is None
    unfinished = evaluate(env, make_policy("greedy"), 1, planner_ratios=True)
    assert not unfinished.episodes[0].completed
    assert unfinished.episodes[0].path_length_ratio is None and unfinished.episodes[0].makespan_ratio is None


def test_cli_compares_policies_side_by_side(tmp_path):
    out = tmp_path / "compare.json"
    proc = subprocess.run(
        [sys.executable, "-m", "weldcell", "evaluate", "--policy", "greedy", "planner", "--scene", "paper_b",
         "--episodes", "2", "--no-progress", "--out", str(out)],
        capture_output=True, text=True, timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    table = proc.stdout.split("path / planner")[1]
    assert "greedy" in table and "planner" in table
    assert out.is_file()


def test_comparison_table_formats_missing_values():
    env = weldcell.parallel_env("paper", time_limit_steps=10)
    ev = evaluate(env, make_policy("random", seed=0), 1, label="random")
    table = comparison_table([ev], markdown=True)
    assert table.splitlines()[2].startswith("| random | 0% |") and "| - |" in table
