"""Eq. (1) dynamics: force motors on a 1 kg point mass with per-axis velocity saturation."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from conftest import cell_xml

import weldcell
from weldcell.scene import load_scene

# Two robots far from walls and each other, no obstacles: contact-free motion.
FREE_XML = cell_xml([("robot_a", -0.5, -0.8), ("robot_b", 0.8, 0.8)], [("1", (0, 0.5), (0.2, 0.5)), ("2", (0.5, 0), (0.5, 0.2))])


def reference_rollout(model, forces, steps, substeps=10, vmax=1.0):
    """Substep by substep: v' = clip(v + u dt), p' = p + v' dt, the definition of eq. (1)'s limit."""
    data = mujoco.MjData(model)
    dt = model.opt.timestep
    out = []
    for _ in range(steps):
        for _ in range(substeps):
            v = data.qvel.copy()
            data.ctrl[:] = (np.clip(v + forces * dt, -vmax, vmax) - v) / dt
            mujoco.mj_step(model, data)
        out.append((data.qpos.copy(), data.qvel.copy()))
    return out


@pytest.mark.parametrize("forces", [[1, 0, 0, 0], [1, -1, -0.3, 0.7], [-0.35, 1, 0.05, -1]])
def test_saturated_step_equals_per_substep_clipping(write_scene, forces):
    path = write_scene(FREE_XML)
    env = weldcell.load(path, capture_radius_m=1e-6)
    env.reset()
    reference = reference_rollout(load_scene(path).compile(), np.array(forces, float), 12)
    for qpos, qvel in reference:
        env.step(np.array(forces, float))
        np.testing.assert_allclose(env.physics.data.qpos, qpos, atol=1e-12)
        np.testing.assert_allclose(env.physics.data.qvel, qvel, atol=1e-12)


def test_velocity_saturates_at_one_and_position_integrates(write_scene):
    env = weldcell.load(write_scene(FREE_XML), capture_radius_m=1e-6)
    env.reset()
    for _ in range(12):  # 1.2 s of full force along +x
        env.step(np.array([1.0, 0.0, 0.0, 0.0]))
    v = env.physics.robot_velocities()
    assert v[0].tolist() == [1.0, 0.0]
    # Semi-implicit Euler with dt = 0.01: 100 substeps to reach 1 m/s (x = 0.01^2 * 100*101/2 = 0.505),
    # then 20 substeps at the limit (0.2 m).
    assert env.physics.robot_positions()[0, 0] == pytest.approx(-0.5 + 0.505 + 0.2, abs=1e-9)


def test_forces_are_clipped_to_the_motor_range(write_scene):
    env = weldcell.load(write_scene(FREE_XML), capture_radius_m=1e-6)
    env.reset()
    env.step(np.array([5.0, -7.0, 0.0, 0.0]))
    np.testing.assert_allclose(env.physics.robot_velocities()[0], [0.1, -0.1], atol=1e-12)


def test_walls_and_obstacles_stop_robots():
    env = weldcell.load("paper", capture_radius_m=1e-6)
    env.reset()
    for _ in range(60):
        env.step(np.array([-1.0, -1.0, 0.0, -1.0, 1.0, -1.0]))
    p = env.physics.robot_positions()
    assert np.all(np.abs(p) <= 1.0)
    assert p[0] == pytest.approx([-0.99, -0.99], abs=0.01)  # pressed into the south-west corner
