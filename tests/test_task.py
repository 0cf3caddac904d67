"""The dm_control task: episodes, welding through the physics, termination vs truncation, observations."""

from __future__ import annotations

import numpy as np
import pytest

import weldcell
from weldcell.errors import ActionError, OptionError
from weldcell.observations import observation_layout, observation_size
from weldcell.policies import GreedyPolicy
from weldcell.welding import FREE, WELDED


def test_specs():
    env = weldcell.load("paper")
    assert env.action_spec().shape == (6,)
    assert env.reward_spec().shape == (3,)
    spec = env.observation_spec()
    ts = env.reset()
    for name, s in spec.items():
        assert ts.observation[name].shape == s.shape and ts.observation[name].dtype == s.dtype, name
    assert spec["local"].shape == (3, observation_size(3, 4, 2)) == (3, 54)


def test_welding_robot_ignores_its_actions_and_rides_the_seam():
    env = weldcell.load("paper")
    env.reset()
    arc = env.task.geometry
    env.physics.set_robot_positions(np.array([[-0.6, -0.36]]), [0])  # 0.01 m from arc 1's start
    ts = env.step(np.zeros(6))
    assert ts.observation["robot_arc"].tolist() == [0, FREE, FREE]
    rng = np.random.default_rng(0)
    for k in range(1, 20):
        ts = env.step(rng.uniform(-1, 1, 6))
        expected = arc.starts[0] + min(1.0, k * 0.01 / 0.35) * (arc.ends[0] - arc.starts[0])
        np.testing.assert_allclose(env.physics.robot_positions()[0], expected, atol=1e-9)
    for _ in range(16):
        ts = env.step(np.zeros(6))
    assert ts.observation["arc_status"][0] == WELDED
    assert ts.observation["robot_arc"][0] == FREE
    np.testing.assert_allclose(env.physics.robot_positions()[0], arc.ends[0], atol=1e-9)
    np.testing.assert_allclose(env.physics.robot_velocities()[0], [0, 0], atol=1e-12)


def test_termination_has_discount_zero():
    env = weldcell.parallel_env("paper")
    policy = GreedyPolicy()
    obs, _ = env.reset(seed=0)
    policy.reset(env)
    steps = 0
    while env.agents:
        obs, rew, term, trunc, info = env.step(policy.act(obs))
        steps += 1
    assert all(term.values()) and not any(trunc.values())
    assert info["robot_0"]["arcs_welded"] == 4
    assert steps < 200
    dm = weldcell.load("paper")
    ts = dm.reset()
    policy.task, policy.agents = dm.task, ["robot_0", "robot_1", "robot_2"]
    for _ in range(steps):
        ts = dm.step(np.stack(list(policy.act({a: None for a in policy.agents}).values())))
    assert ts.last() and ts.discount == 0.0


def test_truncation_at_200_steps_keeps_discount_one():
    env = weldcell.load("paper")
    env.reset()
    for step in range(1, 201):
        ts = env.step(np.zeros(6))
        assert ts.last() == (step == 200)
    assert ts.discount == 1.0
    env = weldcell.load("paper", time_limit_steps=7)
    env.reset()
    assert [env.step(np.zeros(6)).last() for _ in range(7)] == [False] * 6 + [True]


def test_bad_actions_raise_one_clear_error():
    env = weldcell.load("paper")
    env.reset()
    with pytest.raises(ActionError, match=r"shape \(4,\); expected real numbers of shape \(6,\) or \(3, 2\)"):
        env.step(np.zeros(4))
    for bad in (np.zeros((2, 3)), np.zeros(6, complex), ["0.5"] * 6, "0.5", {"robot_0": [0, 0]}):
        with pytest.raises(ActionError, match=r"\(6,\) or \(3, 2\)"):
            env.step(bad)
    with pytest.raises(ActionError, match="NaN"):
        env.step(np.array([0, 0, np.nan, 0, 0, 0]))
    env.step(np.zeros((3, 2)))  # the (n, 2) form is accepted too


def test_bad_options_raise():
    with pytest.raises(OptionError, match="unexpected keyword argument 'capture_radius'.*capture_radius_m"):
        weldcell.load("paper", capture_radius=0.1)
    with pytest.raises(TypeError, match="unexpected keyword argument 'frameskip'"):  # Python's convention
        weldcell.load("paper", frameskip=4)
    with pytest.raises(OptionError, match=r"weights=\(1, -1, 1\): the weights of eq. \(2\) must be >= 0"):
        weldcell.load("paper", weights=(1, -1, 1))
    with pytest.raises(OptionError, match=r"^weld_speed_mps=-1.0: must be a positive number$"):  # no np.float64(...)
        weldcell.load("paper", weld_speed_mps=np.float64(-1))
    with pytest.raises(OptionError, match="weld_speed_mps=-1"):
        weldcell.load("paper", weld_speed_mps=-1)
    with pytest.raises(OptionError, match="not a preset"):
        weldcell.load("paper", weights="heavy")
    with pytest.raises(OptionError, match=r"weights='5,x,1': give three numbers k1,k2,k3"):
        weldcell.load("paper", weights="5,x,1")
    with pytest.raises(OptionError, match="give three finite numbers"):
        weldcell.load("paper", weights="5,1")


def test_weights_as_text_like_the_cli():
    assert weldcell.load("paper", weights="5,1,1").task.config.weights == (5.0, 1.0, 1.0)
    with pytest.raises(OptionError, match="whole multiple"):
        weldcell.load("paper", control_timestep_s=0.105)


def test_same_seed_same_episode_and_jitter_within_bounds():
    def rollout(seed):
        env = weldcell.load("paper", seed=seed, start_jitter_m=0.05)
        ts = env.reset()
        obs = [ts.observation["local"]]
        rng = np.random.default_rng(1)
        for _ in range(30):
            obs.append(env.step(rng.uniform(-1, 1, 6)).observation["local"])
        return np.array(obs)

    a, b, c = rollout(3), rollout(3), rollout(4)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    starts = np.array([r.start for r in weldcell.load_scene("paper").robots])
    assert np.all(np.abs(a[0, :, :2] - starts) <= 0.05)


def test_sensing_radius_masks_far_neighbours_and_obstacles():
    env = weldcell.load("paper", sensing_radius_m=0.5)
    env.reset()
    # robot_1 is 0.4 m from robot_0 (seen), robot_2 is 1.2 m away (masked).
    env.physics.set_robot_positions(np.array([[0.3, 0.5], [0.3, 0.9], [-0.9, 0.5]]))
    env.task.after_step(env.physics)
    row = env.task.get_observation(env.physics)["local"][0]
    layout = observation_layout(3, 4, 2)
    neighbours = row[layout["neighbours"]].reshape(2, 6)
    np.testing.assert_allclose(neighbours[0], [1, 0.0, 0.4, 0, 0, 0.01], atol=1e-6)
    np.testing.assert_array_equal(neighbours[1], np.zeros(6))
    # Obstacles: obstacle_0 at (-0.5, 0.22) has its surface 0.8569 - 0.08 = 0.7769 m away (masked);
    # obstacle_1 at (-0.08, -0.6) is 1.1638 m away (masked).
    np.testing.assert_array_equal(row[layout["obstacles"]], np.zeros(8))
    env.physics.set_robot_positions(np.array([[-0.5, 0.65]]), [0])  # 0.43 - 0.08 = 0.35 m from obstacle_0
    env.task.after_step(env.physics)
    row = env.task.get_observation(env.physics)["local"][0]
    np.testing.assert_allclose(row[layout["obstacles"]][:4], [1, 0.0, -0.43, 0.08], atol=1e-6)
    # Arc slots: arc 1 relative to the robot, all unwelded.
    arcs = row[layout["arcs"]].reshape(4, 7)
    np.testing.assert_allclose(arcs[0], [-0.1, -1.0, -0.1, -0.65, 0, 0, 0], atol=1e-6)


def test_random_layout_each_episode_is_seeded_and_physical():
    env = weldcell.parallel_env("random:3,4,2")
    layouts = []
    for seed in (5, 5, 6):
        env.reset(seed=seed)
        starts = np.array([r.start for r in env.scene.robots])
        np.testing.assert_allclose(env.physics.robot_positions(), starts)  # the model moved with the layout
        centers = np.array([o.center for o in env.scene.obstacles])
        geom = env.physics.model.ptr.geom_pos
        ids = [env.physics.model.name2id(o.name, "geom") for o in env.scene.obstacles]
        np.testing.assert_allclose(geom[ids, :2], centers)
        layouts.append(starts)
    np.testing.assert_array_equal(layouts[0], layouts[1])
    assert not np.allclose(layouts[0], layouts[2])
    assert env.observation_space("robot_0").shape == (54,)


def test_clearance_margin_penalises_near_contact_but_reports_exact_contact():
    # obstacle_0 (radius 0.08) at (-0.5, 0.22); robot radius 0.01: contact at <= 0.09 m.
    near = np.array([[-0.5, 0.22 + 0.11]])  # 0.11 m: 0.02 m short of contact
    for margin, expected_r_c in ((0.0, 0.0), (0.03, -1.0), (0.015, 0.0)):
        env = weldcell.load("paper", clearance_margin_m=margin)
        env.reset()
        env.physics.set_robot_positions(near, [0])
        env.task.after_step(env.physics)
        assert env.task.reward_terms["collision"][0] == expected_r_c, margin
        assert not env.task.obstacle_hit[0]  # the reported flag is the exact contact test
    # Robots 0.025 m apart (contact at 0.02): only a margin > 0.005 m penalises both.
    env = weldcell.load("paper", clearance_margin_m=0.01)
    env.reset()
    env.physics.set_robot_positions(np.array([[0.3, 0.5], [0.325, 0.5]]), [0, 1])
    env.task.after_step(env.physics)
    np.testing.assert_array_equal(env.task.reward_terms["collision"][:2], [-1.0, -1.0])
    assert not env.task.robot_hit[:2].any()
    with pytest.raises(OptionError, match="clearance_margin_m"):
        weldcell.load("paper", clearance_margin_m=-0.1)


def test_clearance_lookahead_widens_the_margin_by_the_closing_speed_on_an_obstacle():
    # obstacle_0 (radius 0.08) at (-0.5, 0.22); robot radius 0.01: contact at <= 0.09 m. Robot 0 stands 0.16 m
    # from its centre (0.07 m clear), moving at 0.5 m/s: straight at it, away from it, or past it (tangentially).
    at = np.array([[-0.5, 0.22 + 0.16]])
    cases = (((0.0, -0.5), 0.05, 0.1, -1.0),  # margin 0.05 + 0.1 s * 0.5 m/s = 0.10 m > 0.07 m
             ((0.0, -0.5), 0.05, 0.02, 0.0),  # 0.05 + 0.02 * 0.5 = 0.06 m < 0.07 m
             ((0.0, -0.5), 0.05, 0.0, 0.0),  # the plain 5 cm margin alone
             ((0.0, 0.5), 0.05, 0.1, 0.0),  # moving away: no lookahead
             ((0.5, 0.0), 0.05, 0.1, 0.0),  # passing by: no closing speed
             ((0.0, -0.5), 0.0, 0.16, -1.0))  # the lookahead without a fixed margin: 0.16 * 0.5 = 0.08 m
    for velocity, margin, lookahead, expected_r_c in cases:
        env = weldcell.load("paper", clearance_margin_m=margin, clearance_lookahead_s=lookahead)
        env.reset()
        env.physics.set_robot_positions(at, [0])
        env.physics.set_robot_velocities(np.array([velocity]), [0])
        env.task.after_step(env.physics)
        assert env.task.reward_terms["collision"][0] == expected_r_c, (velocity, margin, lookahead)
        assert not env.task.obstacle_hit[0]  # the reported flag is the exact contact test
    with pytest.raises(OptionError, match="clearance_lookahead_s"):
        weldcell.load("paper", clearance_lookahead_s=-0.1)


def test_closing_speeds_by_hand():
    from weldcell.rewards import closing_speeds

    positions = np.array([[[0.0, 0.0], [1.0, 1.0]]])  # (1 cell, 2 robots, 2)
    velocities = np.array([[[1.0, 0.0], [0.0, -2.0]]])
    centers = np.array([[[3.0, 0.0], [1.0, -1.0]]])  # (1 cell, 2 obstacles, 2)
    distance = np.linalg.norm(positions[:, :, None] - centers[:, None], axis=-1)
    # Robot 0 heads straight at obstacle 0 (1 m/s) and at 45 degrees towards obstacle 1 (1/sqrt(2));
    # robot 1 moves away from obstacle 0's side at -2 m/s in y: towards obstacle 0 by 2 * 1/sqrt(5), straight at obstacle 1.
    np.testing.assert_allclose(closing_speeds(positions, velocities, centers, distance),
                               [[[1.0, 1 / np.sqrt(2)], [2 / np.sqrt(5), 2.0]]])
    np.testing.assert_allclose(closing_speeds(positions, -velocities, centers, distance), 0.0)


def test_welder_clearance_margin_charges_only_the_free_robot_near_a_welder():
    # Robot 1 captures arc_1 at its start (-0.6, -0.35); robot 0 then stands 0.06 m beside it (contact at 0.02 m).
    for margin, expected in ((0.0, [0.0, 0.0]), (0.05, [-1.0, 0.0]), (0.03, [0.0, 0.0])):
        env = weldcell.load("paper", welder_clearance_margin_m=margin)
        env.reset()
        env.physics.set_robot_positions(np.array([[-0.6, -0.35]]), [1])
        env.task.after_step(env.physics)
        assert env.task.state.robot_arc[1] == 0  # welding arc_1
        welder = env.physics.robot_positions()[1]
        env.physics.set_robot_positions(np.array([welder + [0.06, 0.0]]), [0])
        env.task.after_step(env.physics)
        assert env.task.state.robot_arc[1] == 0 and env.task.state.robot_arc[0] == -1
        np.testing.assert_array_equal(env.task.reward_terms["collision"][:2], expected, err_msg=str(margin))
        assert not env.task.robot_hit[:2].any()  # the reported flags are exact contacts
    with pytest.raises(OptionError, match="welder_clearance_margin_m"):
        weldcell.load("paper", welder_clearance_margin_m=-0.1)


def test_collision_penalty_scale_multiplies_r_c_and_leaves_the_contact_flags():
    # Robot 0 inside obstacle_0 ((-0.5, 0.22), contact at <= 0.09 m) and robots 1, 2 0.015 m apart (contact at 0.02).
    positions = np.array([[-0.5, 0.26], [0.3, 0.5], [0.315, 0.5]])
    for scale, expected in ((1.0, [-1.0, -1.0, -1.0]), (4.0, [-4.0, -4.0, -4.0]), (0.0, [0.0, 0.0, 0.0])):
        env = weldcell.load("paper", collision_penalty_scale=scale)
        env.reset()
        env.physics.set_robot_positions(positions)
        env.task.after_step(env.physics)
        np.testing.assert_array_equal(env.task.reward_terms["collision"], expected)
        # eq. (2): k3 = 1 times the scaled r_c, beside the unscaled r_w and r_d.
        terms = env.task.reward_terms
        np.testing.assert_allclose(env.task.rewards, terms["weld"] + terms["distance"] + terms["collision"])
        assert env.task.obstacle_hit[0] and env.task.robot_hit[1:].all()  # the reported flags do not change
    with pytest.raises(OptionError, match="collision_penalty_scale"):
        weldcell.load("paper", collision_penalty_scale=-1.0)


def test_welding_reward_sharing_pays_the_team_mean_of_r_w():
    # Robot 1 captures arc_1 at its start (-0.6, -0.35); robots 0 and 2 are free. Eq. (3) pays [0, 1, 0].
    for sharing, expected in ((0.0, [0.0, 1.0, 0.0]), (1.0, [1 / 3, 1 / 3, 1 / 3]), (0.5, [1 / 6, 2 / 3, 1 / 6])):
        env = weldcell.load("paper", welding_reward_sharing=sharing)
        env.reset()
        env.physics.set_robot_positions(np.array([[-0.6, -0.35]]), [1])
        env.task.after_step(env.physics)
        assert env.task.state.robot_arc[1] == 0  # welding arc_1
        terms = env.task.reward_terms
        np.testing.assert_allclose(terms["weld"], expected, err_msg=str(sharing))
        assert terms["weld"].sum() == pytest.approx(1.0)  # the team is paid the same welding, shared out
        np.testing.assert_allclose(env.task.rewards, terms["weld"] + terms["distance"] + terms["collision"])
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(OptionError, match="welding_reward_sharing"):
            weldcell.load("paper", welding_reward_sharing=bad)


def test_idle_motion_penalty_replaces_r_d_of_an_idle_robot():
    env = weldcell.load("paper", idle_motion_penalty=2.0)
    env.reset()
    env.task.state.arc_status[:] = WELDED  # nothing is claimable: every free robot is idle
    env.physics.set_robot_positions(np.array([[0.3, 0.5], [0.3, 0.9], [-0.9, 0.5]]))
    env.physics.set_robot_velocities(np.array([[0.3, 0.4], [0.0, 0.0], [0.0, -1.0]]))
    env.task.after_step(env.physics)
    np.testing.assert_allclose(env.task.reward_terms["distance"], [-1.0, 0.0, -2.0])  # -2.0 * speed
    paper = weldcell.load("paper")
    paper.reset()
    paper.task.state.arc_status[:] = WELDED
    paper.physics.set_robot_velocities(np.array([[0.3, 0.4], [0.0, 0.0], [0.0, -1.0]]))
    paper.task.after_step(paper.physics)
    np.testing.assert_array_equal(paper.task.reward_terms["distance"], [0.0, 0.0, 0.0])
