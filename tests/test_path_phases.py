"""scripts/path_phases.py: the three phases add up to the evaluated path, welding is the seams' length, and the
weld orders list every arc once per episode."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

import weldcell
from weldcell.evaluation import evaluate
from weldcell.policies import GreedyPolicy

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "path_phases.py"


def _module():
    spec = importlib.util.spec_from_file_location("path_phases", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_greedy_paths_split_into_approach_welding_and_idle():
    seeds = [0, 1, 2, 3]
    env = weldcell.vector_env("paper", num_envs=len(seeds), autoreset_mode="disabled", threads=1, start_jitter_m=0.05)
    split = _module().phase_split(env, GreedyPolicy(), seeds)
    again = weldcell.vector_env("paper", num_envs=len(seeds), autoreset_mode="disabled", threads=1, start_jitter_m=0.05)
    evaluation = evaluate(again, GreedyPolicy(), len(seeds), seed=0)  # the same start seeds 0..3
    metrics = evaluation.metrics
    assert metrics["completion_rate"] == 1.0
    np.testing.assert_allclose(split["path_m"].sum(), metrics["path_length_m_total"], rtol=1e-9)
    # A welder rides its seam exactly, so the welding phase is the arcs' total length.
    g = env.cells.geometry
    seams = float(np.linalg.norm(g.ends[0] - g.starts[0], axis=-1).sum())
    np.testing.assert_allclose(split["path_m"][1], seams, rtol=1e-6)
    assert split["path_m"][0] > 0.0 and split["path_m"][2] >= 0.0
    for key, field in (("robot_contacts", "robot_contact_steps"), ("obstacle_contacts", "obstacle_contact_steps")):
        assert split[key].sum() * len(seeds) == sum(getattr(e, field) for e in evaluation.episodes)


def test_weld_orders_capture_every_arc_once_and_first_captures_precede_the_makespan():
    seeds = [0, 1, 2, 3]
    env = weldcell.vector_env("paper", num_envs=len(seeds), autoreset_mode="disabled", threads=1, start_jitter_m=0.05)
    sequences, first = _module().weld_orders(env, GreedyPolicy(), seeds)
    assert sum(sequences.values()) == len(seeds)
    m, n = env.cells.n_arcs, env.n_robots
    for sequence in sequences:
        captures = [tuple(map(int, c[1:].split("a"))) for c in sequence.split()]
        assert sorted(a for _, a in captures) == list(range(m))  # greedy welds every arc of paper, each once
        assert {r for r, _ in captures} <= set(range(n))
    again = weldcell.vector_env("paper", num_envs=len(seeds), autoreset_mode="disabled", threads=1, start_jitter_m=0.05)
    makespan = evaluate(again, GreedyPolicy(), len(seeds), seed=0).metrics["makespan_steps_mean"]
    assert first.shape == (n,) and np.all((first >= 1) & (first < makespan))
