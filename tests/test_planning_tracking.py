"""The planner policy follows its plan in the simulator: every arc welded, no contact, near the planned makespan."""

from __future__ import annotations

import numpy as np
import pytest

import weldcell
from weldcell.generator import random_scene
from weldcell.planning.metrics import quality_ratios, reference_for_env
from weldcell.planning.tracking import PlannerPolicy
from weldcell.policies import make_policy

from conftest import cell_xml


def rollout(scene, policy, seed=0, **options):
    env = weldcell.parallel_env(scene, **options)
    obs, _ = env.reset(seed=seed)
    policy.reset(env)
    reference = reference_for_env(env)
    steps = obstacle = robot = 0
    clearance = np.inf
    task = env.task
    while env.agents:
        obs, _, _, _, info = env.step(policy.act(obs))
        steps += 1
        obstacle += any(i["obstacle_collision"] for i in info.values())
        robot += any(i["robot_collision"] for i in info.values())
        if len(task.obstacle_centers):
            gap = np.linalg.norm(task.positions[:, None] - task.obstacle_centers[None], axis=2)
            clearance = min(clearance, float((gap - task.obstacle_radii[None] - task.robot_radii[:, None]).min()))
    return {
        "env": env,
        "welded": task.state.arcs_welded,
        "arcs": task.n_arcs,
        "steps": steps,
        "obstacle_steps": obstacle,
        "robot_steps": robot,
        "clearance": clearance,
        "path_length_m": float(task.path_length_m.sum()),
        "reference": reference,
    }


@pytest.mark.parametrize("scene", ["paper", "paper_b"])
def test_planner_policy_welds_both_paper_layouts_without_contact(scene):
    policy = make_policy("planner")
    assert isinstance(policy, PlannerPolicy)
    r = rollout(scene, policy)
    assert r["welded"] == r["arcs"] == 4
    assert r["obstacle_steps"] == 0 and r["robot_steps"] == 0
    assert r["clearance"] > 0.01  # the 0.03 m planning margin, less tracking error
    # It follows the fastest plan: same path length, and done no later than planned (capture radius helps).
    plan = policy.plans[0]
    assert r["path_length_m"] == pytest.approx(plan.path_length_m, rel=0.02)
    assert 0.85 * plan.makespan_steps <= r["steps"] <= plan.makespan_steps
    ratios = quality_ratios(r["reference"], r["path_length_m"], r["steps"])
    assert 0.85 <= ratios.makespan_ratio <= 1.0


@pytest.mark.parametrize("seed", [1, 2])
def test_planner_policy_plans_from_the_jittered_start(seed):
    policy = PlannerPolicy()
    r = rollout("paper", policy, seed=seed, start_jitter_m=0.05)
    assert r["welded"] == 4 and r["obstacle_steps"] == 0 and r["robot_steps"] == 0
    assert np.allclose([route.start for route in policy.plans[0].routes], r["env"].task.robot_starts, atol=0.05 + 1e-9)
    assert not np.allclose([route.start for route in policy.plans[0].routes], r["env"].task.robot_starts)


def test_planner_policy_replans_when_another_robot_captures_its_arc(tmp_path):
    # robot_a's straight way to arc 2 runs over arc 1's start, which the plan gives to robot_b:
    # the simulator hands arc 1 to robot_a on the way, and the policy replans (robot_b takes arc 2).
    xml = cell_xml([("robot_a", -0.8, 0.0), ("robot_b", -0.2, 0.3)], [("1", (-0.4, 0.0), (-0.4, -0.5)), ("2", (0.4, 0.0), (0.4, 0.1))])
    path = tmp_path / "race.xml"
    path.write_text(xml)
    policy = PlannerPolicy()
    r = rollout(path, policy)
    assert policy.plans[0].assignment() == {"robot_a": ["2"], "robot_b": ["1"]}
    assert r["welded"] == 2
    assert r["env"].task.state.arc_robot.tolist() == [0, 1]  # arc 1 by robot_a, arc 2 by robot_b
    assert policy.replans == 1
    assert policy.plans[1].assignment() == {"robot_a": [], "robot_b": ["2"]}


def test_planner_policy_welds_a_generated_six_by_twelve_cell():
    r = rollout(random_scene(6, 12, 5, seed=0), PlannerPolicy())
    assert r["welded"] == 12 and r["obstacle_steps"] == 0 and r["robot_steps"] == 0
