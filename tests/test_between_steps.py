"""What happens between and at the edges of control steps counts (issue: metrics that cannot flatter).

Each test builds the situation by hand and checks the one rule:
- welding the last arc on the last step terminates (discount 0), in all three APIs and in evaluation;
- a robot starting inside a capture disc is captured in step 1, not during ``reset()``;
- a welding robot is as solid as an obstacle: a robot pushed into it stops at contact;
- a graze between two control steps is a contact (r_c, flags, rates);
- a robot passing over an arc start at speed captures it (swept capture);
- the substep-recording physics path gives the same states as the fast path;
- an adopted random layout equals a fresh compile, field by field.
"""

from __future__ import annotations

import gymnasium
import mujoco
import numpy as np
import pytest
from conftest import cell_xml

import weldcell
from weldcell.evaluation import run_episode
from weldcell.generator import random_scene
from weldcell.physics import _model_arrays, adopt_arrays
from weldcell.welding import FREE, ArcGeometry

# Robot a starts on the start of a 0.1 m arc: captured in step 1, welded 10 steps later (0.01 m per step).
ON_ARC = cell_xml(
    [("robot_a", -0.5, -0.5), ("robot_b", 0.5, -0.5)],
    [("1", (-0.5, -0.5), (-0.5, -0.4)), ("2", (0.5, -0.5), (0.5, -0.4))],
)


class Zero:
    def reset(self, env) -> None:
        pass

    def act(self, observations):
        return {a: np.zeros(2, np.float32) for a in observations}


def test_welding_the_last_arc_on_the_last_step_terminates(write_scene):
    path = str(write_scene(ON_ARC))
    dm = weldcell.load(path, time_limit_steps=11)
    dm.reset()
    steps = [dm.step(np.zeros(4)) for _ in range(11)]
    assert [ts.last() for ts in steps] == [False] * 10 + [True]
    assert steps[-1].discount == 0.0  # dm_control's time limit would say 1.0

    penv = weldcell.parallel_env(path, time_limit_steps=11)
    penv.reset(seed=0)
    for _ in range(11):
        _, _, terminations, truncations, _ = penv.step({a: np.zeros(2) for a in penv.agents})
    assert all(terminations.values()) and not any(truncations.values())

    genv = gymnasium.make("weldcell/WeldCell-v0", scene=path, time_limit_steps=11)
    genv.reset(seed=0)
    for _ in range(11):
        _, _, terminated, truncated, _ = genv.step(np.zeros(4, np.float32))
    assert terminated and not truncated

    result = run_episode(weldcell.parallel_env(path, time_limit_steps=11), Zero(), seed=0)
    assert result.completed and result.makespan_steps == 11

    # One step short of the time it takes: truncated, discount 1.
    dm = weldcell.load(path, time_limit_steps=10)
    dm.reset()
    last = [dm.step(np.zeros(4)) for _ in range(10)][-1]
    assert last.last() and last.discount == 1.0


def test_a_robot_inside_a_capture_disc_is_captured_in_step_one_not_in_reset(write_scene):
    env = weldcell.load(str(write_scene(ON_ARC)))
    first = env.reset()
    assert first.observation["robot_arc"].tolist() == [FREE, FREE]
    assert first.observation["path_length_m"].tolist() == [0.0, 0.0]
    welding_flag = first.observation["local"][:, 4]  # own x, y, vx, vy, then the welding flag
    assert welding_flag.tolist() == [0.0, 0.0]
    ts = env.step(np.zeros(4))
    assert ts.observation["robot_arc"].tolist() == [0, 1]
    assert ts.reward.tolist() == [1.0, 1.0]  # r_w of step 1 is earned, not lost


def _closest_approach(env, pushes: int, other) -> float:
    env.reset()
    closest = np.inf
    for _ in range(pushes):
        env.step(np.array([1.0, 0.0, 0.0, 0.0]))
        # Every substep MuJoCo took (the end state too, as the last one).
        for q in env.task.cells.physics.substep_positions()[0]:
            closest = min(closest, float(np.hypot(*(q[0] - (q[1] if other is None else other)))))
    return closest


def test_a_welding_robot_is_as_solid_as_an_obstacle(write_scene):
    # Robot a drives at full force into robot b, which welds a long seam away from it along +x at 0.01 m/s.
    welder = weldcell.load(
        str(write_scene(cell_xml(
            [("robot_a", -0.3, 0.0), ("robot_b", 0.0, 0.0)],
            [("1", (0.0, 0.0), (0.5, 0.0)), ("2", (0.5, 0.5), (0.6, 0.5))],
        ), "welder.xml")),
        weld_speed_mps=0.01,
    )
    # The same approach against an obstacle of the robot's size (contact at 0.02 m as well).
    post = weldcell.load(
        str(write_scene(cell_xml(
            [("robot_a", -0.3, 0.0), ("robot_b", 0.0, -0.7)],
            [("1", (0.5, -0.5), (0.6, -0.5)), ("2", (0.5, 0.5), (0.6, 0.5))],
            [("obstacle_0", 0.0, 0.0, 0.01)],
        ), "post.xml")),
    )
    into_welder = _closest_approach(welder, 30, None)
    into_post = _closest_approach(post, 30, np.zeros(2))
    assert into_post == pytest.approx(0.015, abs=0.002)
    # Without the welder's mass the pusher went through (0.0017 m between centres).
    assert into_welder >= into_post - 0.002
    assert welder.task.state.robot_arc[1] == 0  # still welding, on its seam
    assert abs(welder.physics.robot_positions()[1, 1]) < 1e-9


def test_a_graze_between_control_steps_is_a_collision(write_scene):
    # Robot a accelerates along +x at y = 0.089, 1 mm inside contact with the obstacle at the origin
    # (0.08 + 0.01 m): at 1 m/s it touches for about 2 substeps around x = 0 and is deflected.
    path = write_scene(cell_xml(
        [("robot_a", -0.75, 0.089), ("robot_b", 0.8, -0.8)],
        [("1", (0.6, 0.6), (0.7, 0.6)), ("2", (-0.6, -0.6), (-0.7, -0.6))],
        [("obstacle_0", 0.0, 0.0, 0.08)],
    ))
    env = weldcell.load(str(path))
    env.reset()
    flagged, end_distances, rewards = [], [], []
    for _ in range(16):
        ts = env.step(np.array([1.0, 0.0, 0.0, 0.0]))
        flagged.append(bool(ts.observation["obstacle_collision"][0]))
        end_distances.append(float(np.hypot(*env.physics.robot_positions()[0])))
        rewards.append(env.task.reward_terms["collision"][0])
    assert min(end_distances) > 0.09  # no control-step end is in contact ...
    assert sum(flagged) >= 1  # ... yet the graze is a collision
    assert all(r == -1.0 for r, f in zip(rewards, flagged) if f)  # r_c (eq. 5) of that step


def test_passing_over_an_arc_start_at_speed_captures_it(write_scene):
    # Robot a reaches 1 m/s before it passes 0.03 m beside arc 1's start at x = 0; the closest
    # control-step ends lie 0.054 m and 0.063 m from it, outside the 0.05 m capture disc.
    path = write_scene(cell_xml(
        [("robot_a", -0.8, 0.53), ("robot_b", 0.8, -0.8)],
        [("1", (0.0, 0.5), (0.0, 0.3)), ("2", (-0.6, -0.6), (-0.7, -0.6))],
    ))
    env = weldcell.load(str(path))
    env.reset()
    start = np.array([0.0, 0.5])
    ends = []
    for _ in range(14):
        ts = env.step(np.array([1.0, 0.0, 0.0, 0.0]))
        ends.append(float(np.hypot(*(env.physics.robot_positions()[0] - start))))
        if ts.observation["robot_arc"][0] == 0:
            break
    assert ts.observation["robot_arc"][0] == 0
    assert min(ends[:-1]) > 0.05  # never inside the disc at a step's end before the capture


def test_swept_start_distances_by_hand():
    g = ArcGeometry(np.array([[0.0, 0.0], [1.0, 1.0]]), np.array([[0.0, 0.1], [1.0, 1.2]]))
    # One robot going from (-0.1, 0.03) to (0.1, 0.03) in two substeps; another standing still.
    path = np.array([[[-0.1, 0.03], [0.5, 0.5]], [[0.0, 0.03], [0.5, 0.5]], [[0.1, 0.03], [0.5, 0.5]]])
    d = g.swept_start_distances(path)
    np.testing.assert_allclose(d[0], [0.03, np.hypot(0.9, 0.97)])
    np.testing.assert_allclose(d[1], [np.hypot(0.5, 0.5), np.hypot(0.5, 0.5)])


def test_the_substep_path_ends_where_the_step_ends():
    env = weldcell.load("paper")
    env.reset()
    rng = np.random.default_rng(0)
    cells = env.task.cells
    for _ in range(40):
        before = env.physics.robot_positions()
        env.step(rng.uniform(-1, 1, 6))
        path = cells.physics.substep_positions()[0]
        assert path.shape == (10, 3, 2)
        free = env.task.state.robot_arc == FREE
        # Free robots end where MuJoCo's last substep left them (welders are snapped onto their seam).
        np.testing.assert_array_equal(path[-1][free], env.physics.robot_positions()[free])
        # One substep moves a robot at most vmax * dt per axis.
        steps = np.diff(np.concatenate([before[None], path]), axis=0)
        assert np.abs(steps[:, free]).max() <= 0.01 + 1e-12


def test_an_adopted_layout_equals_a_fresh_compile_field_by_field():
    model = random_scene(3, 4, 2, seed=1).compile()
    other = random_scene(3, 4, 2, seed=2)
    adopt_arrays(model, other)
    fresh = other.compile()
    differing = [name for name in _model_arrays(fresh) if not np.array_equal(getattr(model, name), getattr(fresh, name))]
    assert differing == []
    assert "bvh_aabb" in _model_arrays(fresh) and "geom_aabb" in _model_arrays(fresh)
    # The names (and their lookup) still find every robot.
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot_0") == mujoco.mj_name2id(
        fresh, mujoco.mjtObj.mjOBJ_BODY, "robot_0"
    )
