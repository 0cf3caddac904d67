"""A cell that is not the bundled square: walls around [-1, 2] x [-1, 1] m; the planner and the scripted
policies work inside the scene's own workspace."""

from __future__ import annotations

import numpy as np
import pytest

import weldcell
from conftest import rollout
from weldcell.planning import plan_scene
from weldcell.planning.draw import draw_plan
from weldcell.planning.tracking import PlannerPolicy
from weldcell.policies import make_policy

# Box walls whose inner faces are x = -1, x = 2, y = -1, y = 1.
WALLS = "".join(
    f'<geom type="box" pos="{x} {y} .05" size="{sx} {sy} .05"/>'
    for x, y, sx, sy in ((2.05, 0, 0.05, 1.1), (-1.05, 0, 0.05, 1.1), (0.5, 1.05, 1.5, 0.05), (0.5, -1.05, 1.5, 0.05))
)


def wide_cell_xml(robot_c=(0.5, 0.8), arc_3=((1.85, 0.5), (1.85, 0.85)), extra_obstacles=()) -> str:
    robots = [("robot_a", -0.7, -0.6), ("robot_b", 1.7, -0.7), ("robot_c", *robot_c)]
    arcs = [("1", (-0.5, 0.1), (-0.5, 0.4)), ("2", (1.4, -0.2), (1.8, -0.2)), ("3", *arc_3), ("4", (0.6, -0.6), (0.9, -0.6))]
    obstacles = [("obstacle_0", 0.5, 0.1, 0.12), ("obstacle_1", 1.6, 0.2, 0.1), *extra_obstacles]
    bodies = "".join(
        f'<body name="{n}" pos="{x} {y} 0.02"><joint name="{n}_x" type="slide" axis="1 0 0"/>'
        f'<joint name="{n}_y" type="slide" axis="0 1 0"/><geom type="sphere" size="0.01" mass="1"/></body>'
        for n, x, y in robots
    )
    motors = "".join(f'<motor joint="{n}_{a}" ctrlrange="-1 1"/>' for n, _, _ in robots for a in "xy")
    sites = "".join(
        f'<site name="arc_{i}_start" pos="{s[0]} {s[1]} 0.02"/><site name="arc_{i}_end" pos="{e[0]} {e[1]} 0.02"/>'
        for i, s, e in arcs
    )
    geoms = "".join(f'<geom name="{n}" type="cylinder" size="{r} 0.05" pos="{x} {y} 0.05"/>' for n, x, y, r in obstacles)
    return (
        f'<mujoco><option timestep="0.01" gravity="0 0 0"/><worldbody>{WALLS}{bodies}{geoms}{sites}</worldbody>'
        f"<actuator>{motors}</actuator></mujoco>"
    )


@pytest.mark.parametrize("name", ["planner", "greedy"])
def test_policies_weld_everything_in_a_wide_cell(write_scene, name):
    path = write_scene(wide_cell_xml())
    assert weldcell.load_scene(path).workspace.describe() == "[-1, 2] x [-1, 1] m"
    env, contacts = rollout(path, make_policy(name))
    assert env.task.state.all_welded
    assert contacts == 0


def test_plan_stays_inside_the_walls_on_each_axis(write_scene, tmp_path):
    # obstacle_2 nearly touches the top wall: robot_c's short way to arc 3 would pass above it, through
    # the wall; the planner's box is the workspace less radius and margin on each axis, so it goes below.
    xml = wide_cell_xml(robot_c=(0.3, 0.9), arc_3=((1.7, 0.9), (1.7, 0.6)), extra_obstacles=[("obstacle_2", 1.0, 0.85, 0.1)])
    path = write_scene(xml)
    scene = weldcell.load_scene(path)
    plan = plan_scene(scene)
    inset = scene.robots[0].radius_m + plan.config.margin_m
    points = np.concatenate([leg.path.sample(0.005) for route in plan.routes for leg in route.legs])
    assert points[:, 1].max() <= scene.workspace.y_max - inset + 1e-9
    assert points[:, 0].max() >= 1.7 - 1e-9  # beyond the bundled square's x = 1
    env, contacts = rollout(path, PlannerPolicy())
    assert env.task.state.all_welded and contacts == 0
    assert draw_plan(plan, scene, tmp_path / "plan.png").is_file()


def test_planner_has_room_to_step_aside_past_x_equals_one(write_scene):
    env = weldcell.parallel_env(write_scene(wide_cell_xml()))
    env.reset(seed=0)
    policy = PlannerPolicy()
    policy.reset(env)
    # robot_b stands at x = 1.7, outside the bundled square but well inside these walls.
    assert policy._room_to_step(1, np.array([1.0, 0.0])) and policy._room_to_step(1, np.array([-1.0, 0.0]))
