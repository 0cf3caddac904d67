"""Shared test helpers: a self-contained scene writer (no includes), as a user would write one, and a rollout that counts contacts."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "osmesa")

import pytest


def robot_xml(name: str, x: float, y: float, radius: float = 0.01, joints: str = "xy", motors: str = "xy") -> str:
    js = "".join(
        f'<joint name="{name}_{a}" type="slide" axis="{"1 0 0" if a == "x" else "0 1 0"}"/>' for a in joints
    )
    return f'<body name="{name}" pos="{x} {y} 0.02">{js}<geom type="sphere" size="{radius}" mass="1"/></body>', "".join(
        f'<motor joint="{name}_{a}" ctrlrange="-1 1"/>' for a in motors
    )


def cell_xml(robots, arcs, obstacles=(), extra_world: str = "", extra_root: str = "", raw_robots=()) -> str:
    """robots: [(name, x, y)]; raw_robots: [(body_xml, motors_xml)] written by hand;
    arcs: [(id, (x0, y0), (x1, y1))]; obstacles: [(name, x, y, radius)] (cylinders)."""
    built = [robot_xml(*r) for r in robots] + list(raw_robots)
    bodies = [b for b, _ in built]
    motors = [m for _, m in built]
    sites = "".join(
        f'<site name="arc_{i}_start" pos="{s[0]} {s[1]} 0.02"/><site name="arc_{i}_end" pos="{e[0]} {e[1]} 0.02"/>'
        for i, s, e in arcs
    )
    obs = "".join(
        f'<geom name="{n}" type="cylinder" size="{r} 0.05" pos="{x} {y} 0.05"/>' for n, x, y, r in obstacles
    )
    walls = "".join(
        f'<geom type="box" pos="{x} {y} .05" size="{sx} {sy} .05"/>'
        for x, y, sx, sy in ((1.05, 0, 0.05, 1.1), (-1.05, 0, 0.05, 1.1), (0, 1.05, 1, 0.05), (0, -1.05, 1, 0.05))
    )
    return (
        f'<mujoco>{extra_root}<option timestep="0.01" gravity="0 0 0"/><worldbody>{walls}'
        f'{"".join(bodies)}{obs}{sites}{extra_world}</worldbody>'
        f'<actuator>{"".join(motors)}</actuator></mujoco>'
    )


@pytest.fixture
def write_scene(tmp_path):
    """write_scene(xml, name="scene.xml") -> path of a scene file in a temp folder."""

    def write(xml: str, name: str = "scene.xml"):
        path = tmp_path / name
        path.write_text(xml)
        return path

    return write


TWO_ROBOTS = [("robot_a", -0.5, -0.5), ("robot_b", 0.5, -0.5)]
TWO_ARCS = [("1", (-0.5, 0.0), (-0.5, 0.3)), ("2", (0.5, 0.0), (0.5, 0.3))]


@pytest.fixture(autouse=True)
def _ieee_floats_after_each_test():
    """`weldcell train` flushes subnormal floats for its whole process (agents.maddpg.flush_denormals_in_process);
    a test that runs it in-process must not leave the mode to the next (hypothesis refuses to run under it)."""
    yield
    import sys

    if "torch" in sys.modules:
        sys.modules["torch"].set_flush_denormal(False)


def rollout(scene, policy, seed: int = 0, **task_options):
    """One episode of ``policy`` in the PettingZoo env of ``scene`` -> (the env at its end, control steps in which any
    robot touched an obstacle or another robot)."""
    import weldcell

    env = weldcell.parallel_env(str(scene), **task_options)
    obs, _ = env.reset(seed=seed)
    policy.reset(env)
    contacts = 0
    while env.agents:
        obs, _, _, _, info = env.step(policy.act(obs))
        contacts += any(i["obstacle_collision"] or i["robot_collision"] for i in info.values())
    return env, contacts
