"""Rewards of eqs. (2)-(5), computed by hand for set positions, for each of the paper's weight sets."""

from __future__ import annotations

import numpy as np
import pytest

import weldcell
from weldcell import rewards
from weldcell.errors import OptionError
from weldcell.welding import FREE


def test_pure_terms():
    positions = np.array([[0.0, 0.0], [0.3, 0.4], [1.0, 1.0]])
    welding = np.array([False, False, True])
    claimable = np.array([True, False, True])
    starts = np.array([[0.0, 0.4], [0.3, 0.4], [0.9, 1.0]])
    d = rewards.pairwise_distances(positions, starts)
    np.testing.assert_allclose(d[0], [0.4, 0.5, np.hypot(0.9, 1.0)])
    np.testing.assert_allclose(rewards.welding_reward(welding), [0, 0, 1])
    # Robot 1 stands on arc 1's start, but arc 1 is not claimable: its nearest claimable start is arc 0 (0.3 m).
    np.testing.assert_allclose(rewards.distance_reward(d, welding, claimable), [-0.4, -0.3, 0.0])
    np.testing.assert_allclose(rewards.distance_reward(d, welding, np.zeros(3, bool)), [0, 0, 0])
    np.testing.assert_allclose(rewards.distance_reward(d, np.ones(3, bool), claimable), [0, 0, 0])


def test_collision_terms():
    radii = np.array([0.01, 0.01, 0.01])
    positions = np.array([[0.0, 0.09], [0.5, 0.5], [0.519, 0.5]])
    d_obstacle = rewards.pairwise_distances(positions, np.array([[0.0, 0.0]]))
    hit = rewards.obstacle_contacts(d_obstacle, radii, np.array([0.08]))
    assert hit.tolist() == [True, False, False]  # 0.09 <= 0.01 + 0.08
    others = rewards.other_robots(3)
    assert others.tolist() == [[1, 2], [0, 2], [0, 1]]
    d_nb = np.take_along_axis(rewards.pairwise_distances(positions, positions), others, axis=1)
    robot_hit = rewards.robot_contacts(d_nb, radii, others)
    assert robot_hit.tolist() == [False, True, True]  # 0.019 <= 0.02
    np.testing.assert_allclose(rewards.collision_reward(hit, robot_hit), [-1, -1, -1])
    np.testing.assert_allclose(rewards.collision_reward(hit, robot_hit, False), [-1, 0, 0])


def _paper_step(**options):
    """Set positions on paper.xml, then run the task's after-step update (no physics motion)."""
    env = weldcell.load("paper", **options)
    env.reset()
    physics, task = env.physics, env.task
    physics.set_robot_positions(np.array([[-0.6, -0.33], [-0.08, -0.515], [0.6, -0.6]]))
    task.after_step(physics)
    return task


# robot_0 is 0.02 m from arc 1's start: it captures arc 1 and welds (r_w = 1, r_d = 0).
# robot_1 is 0.085 m from obstacle_1's centre (<= 0.01 + 0.08): r_c = -1; its nearest claimable start is
#   arc 2 at (-0.15, -0.4): sqrt(0.07^2 + 0.115^2) = 0.1346291 (arc 1 was just claimed).
# robot_2: arc 3's start (0.6, -0.35) is 0.25 away.
R_W = np.array([1.0, 0.0, 0.0])
R_D = np.array([0.0, -np.hypot(0.07, 0.115), -0.25])
R_C = np.array([0.0, -1.0, 0.0])


@pytest.mark.parametrize("preset", list(rewards.WEIGHT_PRESETS))
def test_rewards_by_hand_for_each_paper_preset(preset):
    task = _paper_step(weights=preset)
    assert task.state.robot_arc.tolist() == [0, FREE, FREE]
    np.testing.assert_allclose(task.reward_terms["weld"], R_W)
    np.testing.assert_allclose(task.reward_terms["distance"], R_D, atol=1e-9)
    np.testing.assert_allclose(task.reward_terms["collision"], R_C)
    k1, k2, k3 = rewards.WEIGHT_PRESETS[preset]
    np.testing.assert_allclose(task.rewards, k1 * R_W + k2 * R_D + k3 * R_C, atol=1e-9)


def test_preset_values_are_the_papers():
    assert rewards.WEIGHT_PRESETS == {
        "equal": (1, 1, 1),
        "weld": (5, 1, 1),
        "distance": (1, 5, 1),
        "collision": (1, 1, 5),
    }
    np.testing.assert_allclose(_paper_step(weights=(5, 1, 1)).rewards, [5.0, -1.1346291, -0.25], atol=1e-6)


def test_robot_robot_penalty_is_optional():
    env = weldcell.load("paper")
    env.reset()
    env.physics.set_robot_positions(np.array([[0.3, 0.3], [0.315, 0.3], [0.9, -0.9]]))
    env.task.after_step(env.physics)
    np.testing.assert_allclose(env.task.reward_terms["collision"], [-1, -1, 0])
    env = weldcell.load("paper", robot_collision_penalty=False)
    env.reset()
    env.physics.set_robot_positions(np.array([[0.3, 0.3], [0.315, 0.3], [0.9, -0.9]]))
    env.task.after_step(env.physics)
    np.testing.assert_allclose(env.task.reward_terms["collision"], [0, 0, 0])
    assert env.task.robot_hit.tolist() == [True, True, False]  # still reported, just not penalised



def test_idle_motion_penalty_only_once_no_arc_is_claimable():
    speed = np.array([0.5, 1.2, 0.0])
    welding = np.array([False, True, False])
    # An arc is still claimable: nobody is idle, the term is 0.
    np.testing.assert_array_equal(rewards.idle_motion_reward(speed, welding, np.array([True, False]), 2.0), [0, 0, 0])
    # Nothing claimable: free robots pay 2.0 per m/s; the welder pays nothing.
    np.testing.assert_allclose(rewards.idle_motion_reward(speed, welding, np.array([False, False]), 2.0), [-1.0, 0.0, 0.0])
    # Off by default (the paper).
    np.testing.assert_array_equal(rewards.idle_motion_reward(speed, welding, np.array([False, False]), 0.0), [0, 0, 0])


def test_shared_welding_reward_mixes_own_and_team_mean():
    r_w = np.array([[1.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, 0.0]])  # two cells of 4 robots
    np.testing.assert_allclose(rewards.shared_welding_reward(r_w, 1.0), [[0.5] * 4, [0.0] * 4])
    np.testing.assert_allclose(rewards.shared_welding_reward(r_w, 0.25), [[0.875, 0.125, 0.125, 0.875], [0.0] * 4])
    np.testing.assert_array_equal(rewards.shared_welding_reward(r_w, 0.0), r_w)


# Robot-to-arc-start distances (3 robots x 3 arcs) for the pairing tests: robots 0 and 1 both have arc 0
# nearest (0.1 and 0.2 m); robot 2 welds.
RACE_D = np.array([[0.1, 0.5, 0.05],
                   [0.2, 0.3, 0.9],
                   [0.4, 0.6, 0.7]])
RACE_WELDING = np.array([False, False, True])


def test_matched_distance_shares_the_arcs_out_closest_pair_first():
    # Arcs 0 and 1 are claimable, arc 2 is not.
    d, welding = RACE_D, RACE_WELDING
    claimable = np.array([True, True, False])
    np.testing.assert_allclose(rewards.distance_reward(d, welding, claimable), [-0.1, -0.2, 0.0])  # both drawn to arc 0
    r_d, matched = rewards.matched_distance_reward(d, welding, claimable)
    # (robot 0, arc 0) is the closest pair; robot 1 then gets arc 1; the welder nothing.
    np.testing.assert_allclose(r_d, [-0.1, -0.3, 0.0])
    np.testing.assert_array_equal(matched, [True, True, False])
    # One claimable arc for two free robots: the nearer one is charged, the other is idle (0).
    r_d, matched = rewards.matched_distance_reward(d, welding, np.array([True, False, False]))
    np.testing.assert_allclose(r_d, [-0.1, 0.0, 0.0])
    np.testing.assert_array_equal(matched, [True, False, False])
    # ... and pays the idle-motion penalty, which the plain reading would give it only with nothing claimable.
    speed = np.array([1.0, 0.5, 0.2])
    np.testing.assert_allclose(rewards.idle_motion_reward(speed, welding, np.array([True, False, False]), 2.0, matched), [0.0, -1.0, 0.0])
    # Cells side by side: each is paired on its own.
    both, _ = rewards.matched_distance_reward(np.stack([d, d]), np.stack([welding, welding]), np.stack([claimable, claimable]))
    np.testing.assert_allclose(both, [[-0.1, -0.3, 0.0]] * 2)


def test_distance_matching_option_reaches_the_task_reward():
    env = weldcell.load("paper", distance_matching="always")
    env.reset()
    # Robots 0 and 1 beside arc_1's start (-0.6, -0.35), robot 0 nearer; robot 2 far off.
    env.physics.set_robot_positions(np.array([[-0.6, -0.25], [-0.6, -0.2], [0.6, 0.6]]))
    env.task.after_step(env.physics)
    starts = np.array([a.start for a in env.task.scene.arcs])
    d = rewards.pairwise_distances(env.physics.robot_positions(), starts)
    expected, _ = rewards.matched_distance_reward(d, np.zeros(3, bool), np.ones(4, bool))
    np.testing.assert_allclose(env.task.reward_terms["distance"], expected)
    assert expected[1] != -d[1].min()  # robot 1 is sent to another arc than its nearest


def test_contested_matching_pairs_only_where_robots_outnumber_the_arcs():
    d, welding = RACE_D, RACE_WELDING
    # Two free robots, two claimable arcs: not contested, the paper's nearest-arc r_d (both toward arc 0).
    two = np.array([True, True, False])
    r_d, has_arc = rewards.shaped_distance_reward(d, welding, two, "contested")
    np.testing.assert_allclose(r_d, [-0.1, -0.2, 0.0])
    np.testing.assert_array_equal(has_arc, [True, True, False])
    # Two free robots, one claimable arc: contested, the nearer robot keeps it and the other is idle.
    one = np.array([True, False, False])
    r_d, has_arc = rewards.shaped_distance_reward(d, welding, one, "contested")
    np.testing.assert_allclose(r_d, [-0.1, 0.0, 0.0])
    np.testing.assert_array_equal(has_arc, [True, False, False])
    # Side by side, each cell decides for itself; off is eq. (4) and no pairing.
    r_d, _ = rewards.shaped_distance_reward(np.stack([d, d]), np.stack([welding, welding]), np.stack([two, one]), "contested")
    np.testing.assert_allclose(r_d, [[-0.1, -0.2, 0.0], [-0.1, 0.0, 0.0]])
    r_d, has_arc = rewards.shaped_distance_reward(d, welding, one, "off")
    np.testing.assert_allclose(r_d, [-0.1, -0.2, 0.0])
    assert has_arc is None
    assert weldcell.load("paper", distance_matching=True).task.config.distance_matching == "always"
    with pytest.raises(OptionError, match="distance_matching='sometimes': choose one of off, always, contested"):
        weldcell.load("paper", distance_matching="sometimes")


def test_on_active_seam_charges_a_free_robot_on_the_rest_of_a_welders_seam():
    radii = np.array([0.01, 0.01, 0.02])
    # Robot 0 welds from (0, 0) toward (1, 0); contact with robot 1 at 0.02 m, with robot 2 at 0.03 m.
    welding = np.array([True, False, False])
    ends = np.array([[1.0, 0.0], [9.0, 9.0], [9.0, 9.0]])  # a free robot's seam end is never read
    cases = [  # (robot 1, robot 2) positions -> flags of robots 1 and 2
        (([0.5, 0.015], [0.5, 0.5]), [True, False]),    # robot 1 0.015 m beside the seam ahead: in the welder's way
        (([0.5, 0.025], [1.0, 0.029]), [False, True]),  # robot 1 just clear; robot 2 0.029 m from the arc's end
        (([-0.025, 0.0], [1.031, 0.0]), [False, False]),  # behind the welder (welded part), beyond the end
    ]
    for (p1, p2), expected in cases:
        positions = np.array([[0.0, 0.0], p1, p2])
        flags = rewards.on_active_seam(positions, radii, welding, ends)
        np.testing.assert_array_equal(flags, [False, *expected], err_msg=str((p1, p2)))
    # The margin widens the reach: robot 1 at 0.025 m is charged with a margin of 0.01 m.
    positions = np.array([[0.0, 0.0], [0.5, 0.025], [0.5, 0.5]])
    np.testing.assert_array_equal(rewards.on_active_seam(positions, radii, welding, ends, 0.01), [False, True, False])
    # No welder, nothing to keep off; B cells side by side decide each for itself.
    np.testing.assert_array_equal(rewards.on_active_seam(positions, radii, np.zeros(3, bool), ends), [False] * 3)
    both = rewards.on_active_seam(np.stack([positions] * 2), np.stack([radii] * 2), np.stack([welding, ~welding]), np.stack([ends] * 2))
    assert both.shape == (2, 3) and not both[0, 0]


def test_keep_off_seams_reaches_r_c_and_leaves_the_contact_flags():
    # Robot 1 captures arc_1 at its start (-0.6, -0.35) and welds toward its end (-0.6, 0.0).
    for keep_off, expected in ((False, 0.0), (True, -1.0)):
        env = weldcell.load("paper", keep_off_seams=keep_off)
        env.reset()
        env.physics.set_robot_positions(np.array([[-0.6, -0.35]]), [1])
        env.task.after_step(env.physics)
        assert env.task.state.robot_arc[1] == 0
        env.physics.set_robot_positions(np.array([[-0.6, -0.1]]), [0])  # on the seam, 0.2 m ahead of the welder
        env.task.after_step(env.physics)
        assert env.task.reward_terms["collision"][0] == expected, keep_off
        assert env.task.reward_terms["collision"][1] == 0.0  # the welder is never charged for it
        assert not env.task.robot_hit[:2].any()  # the reported flags are exact contacts
    with pytest.raises(OptionError, match="keep_off_seams"):
        weldcell.load("paper", keep_off_seams="yes")
