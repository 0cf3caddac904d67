"""The greedy scripted policy solves both paper layouts; it is the stand-in before learning."""

from __future__ import annotations

import numpy as np
import pytest

import weldcell
from weldcell.errors import OptionError
from weldcell.policies import make_policy


def run(scene, policy, seed=0, **options):
    env = weldcell.parallel_env(scene, **options)
    obs, _ = env.reset(seed=seed)
    policy.reset(env)
    steps, obstacle_steps, makespan = 0, 0, None
    while env.agents:
        obs, rew, term, trunc, info = env.step(policy.act(obs))
        steps += 1
        obstacle_steps += any(i["obstacle_collision"] for i in info.values())
        if makespan is None and info["robot_0"]["arcs_welded"] == 4:
            makespan = steps
    return info["robot_0"]["arcs_welded"], makespan, obstacle_steps


@pytest.mark.parametrize("scene", ["paper", "paper_b"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_greedy_welds_everything_without_touching_obstacles(scene, seed):
    welded, makespan, obstacle_steps = run(scene, make_policy("greedy"), seed, start_jitter_m=0.05)
    assert welded == 4
    assert makespan < 200
    assert obstacle_steps == 0


def test_random_policy_does_not_solve_it():
    welded, makespan, _ = run("paper", make_policy("random", seed=0))
    assert makespan is None and welded < 4


def test_unknown_policy():
    with pytest.raises(OptionError, match="unknown policy"):
        make_policy("smart")


@pytest.mark.parametrize("scene", ["paper", "paper_b"])
def test_planner_at_full_speed_welds_sooner_than_the_planner(scene):
    # The tracker without its 15 % force reserve (the demonstrator demo_policy fastest picks on paper):
    # the same plan, every arc welded cleanly, in fewer steps.
    full = make_policy("planner-full-speed")
    assert full.tracking.speed_scale == 1.0 and make_policy("planner").tracking.speed_scale < 1.0
    welded, makespan, obstacle_steps = run(scene, full, 0, start_jitter_m=0.05)
    _, planner_makespan, _ = run(scene, make_policy("planner"), 0, start_jitter_m=0.05)
    assert welded == 4 and obstacle_steps == 0
    assert makespan < planner_makespan
