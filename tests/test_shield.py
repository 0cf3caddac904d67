"""The clearance shield (weldcell/shield.py): hand-computed filtering of one robot's force, forces it must leave
alone, and random forces through it on whole cells never touching what they touch without it."""

from __future__ import annotations

import numpy as np
import pytest

import weldcell
from weldcell.errors import OptionError
from weldcell.evaluation import evaluate
from weldcell.policies import make_policy
from weldcell.shield import ShieldConfig, ShieldedPolicy, shield_actions

DT, RADII = 0.1, np.array([0.01, 0.01])


def one_robot(velocity=(1.0, 0.0), obstacle=(0.3, 0.0), visible=1.0, welding=0.0, neighbour=None) -> np.ndarray:
    """Observations (1, 2, d) of a cell of 2 robots, 1 arc and 1 obstacle of radius 0.08 m; robot 1 out of sight
    unless ``neighbour`` = (relative position, relative velocity)."""
    row = np.zeros(6 + 7 + 6 + 4)
    row[2:4], row[4] = velocity, welding
    if neighbour is not None:
        row[13:19] = [1.0, *neighbour[0], *neighbour[1], 0.01]
    row[19:23] = [visible, *obstacle, 0.08]
    return np.stack([row, np.zeros_like(row)])[None]


def test_a_robot_heading_at_an_obstacle_brakes_and_turns_left_by_hand():
    # gap 0.3 - 0.08 - 0.01 - 0.02 = 0.19 m; after this step's 0.1 m it may close at sqrt(2 * 0.6 * 0.09) = 0.329 m/s,
    # so the force towards the obstacle may be at most (0.329 - 1) / 0.1 = -6.71: the excess 7.71 is taken off the line and
    # given back to its left (the robot moves straight at the centre), then clipped to the force box: full brake, full left.
    u = shield_actions(one_robot(), np.array([[[1.0, 0.0], [0.0, 0.0]]]), 1, RADII, DT)
    np.testing.assert_allclose(u[0, 0], [-1.0, 1.0])
    braked = shield_actions(one_robot(), np.array([[[1.0, 0.0], [0.0, 0.0]]]), 1, RADII, DT, ShieldConfig(slide=0.0))
    np.testing.assert_allclose(braked[0, 0], [-1.0, 0.0])  # without the slide: only the brake


def test_a_robot_passing_beside_an_obstacle_turns_to_the_side_it_already_moves_to():
    u = shield_actions(one_robot(velocity=(1.0, -0.2)), np.array([[[1.0, 0.0], [0.0, 0.0]]]), 1, RADII, DT)
    assert u[0, 0, 0] == -1.0 and u[0, 0, 1] < 0.0  # right of the line, as its velocity leans


@pytest.mark.parametrize(
    "case",
    [
        dict(velocity=(-1.0, 0.0)),  # moving away
        dict(velocity=(0.0, 1.0), obstacle=(0.0, -0.3)),  # moving away sideways
        dict(velocity=(0.3, 0.0), obstacle=(0.45, 0.0)),  # closing slowly, with room to stop
        dict(visible=0.0),  # out of sight: the robot does not know of it
        dict(welding=1.0),  # a welder follows its seam whatever it is told
    ],
)
def test_forces_that_leave_room_pass_unchanged(case):
    u = np.array([[[0.7, -0.2], [0.5, 0.5]]])
    np.testing.assert_array_equal(shield_actions(one_robot(**case), u, 1, RADII, DT), u)


def test_a_neighbour_closing_in_counts_with_its_relative_velocity():
    # Robot 1 sits 0.2 m ahead and comes at robot 0 at 1 m/s (relative velocity -1): robot 0, still, must back off.
    obs = one_robot(velocity=(0.0, 0.0), visible=0.0, neighbour=((0.2, 0.0), (-1.0, 0.0)))
    u = shield_actions(obs, np.array([[[0.0, 0.0], [0.0, 0.0]]]), 1, RADII, DT)
    assert u[0, 0, 0] == -1.0
    alone = shield_actions(obs, np.array([[[0.0, 0.0], [0.0, 0.0]]]), 1, RADII, DT, ShieldConfig(neighbours=False))
    np.testing.assert_array_equal(alone, 0.0)


def test_bad_shapes_and_options_are_refused():
    with pytest.raises(ValueError, match="observations .B, n, d. and actions .B, n, 2."):
        shield_actions(one_robot(), np.zeros((1, 2, 3)), 1, RADII, DT)
    with pytest.raises(ValueError, match="does not fit 2 robots and 2 arcs"):
        shield_actions(one_robot(), np.zeros((1, 2, 2)), 2, RADII, DT)
    with pytest.raises(OptionError, match=r"ShieldConfig.brake_accel=0: must be in \(0, 1\]"):
        ShieldConfig(brake_accel=0)


@pytest.mark.parametrize("scene", ["paper", "paper_b", "random:4,6,4"])
def test_random_forces_through_the_shield_touch_nothing(scene):
    # Measured (40 episodes, ±0.05 m start jitter): random forces touch an obstacle in 72 %, 100 % and 92 % of the
    # episodes of these cells and another robot in 32 %, 20 % and 40 %; through the shield in none.
    env = weldcell.vector_env(scene, num_envs=10, autoreset_mode="disabled", start_jitter_m=0.05)
    raw = evaluate(env, make_policy("random", seed=1), 20, seed=0).metrics
    shielded = evaluate(env, ShieldedPolicy(make_policy("random", seed=1)), 20, seed=0).metrics
    assert raw["obstacle_free_rate"] <= 0.5
    assert shielded["obstacle_free_rate"] == 1.0 and shielded["robot_collision_rate"] == 0.0


def test_the_planner_through_the_shield_still_welds_at_its_pace():
    env = weldcell.vector_env("paper", num_envs=10, autoreset_mode="disabled", start_jitter_m=0.05)
    alone = evaluate(env, make_policy("planner"), 10, seed=0).metrics
    shielded = evaluate(env, ShieldedPolicy(make_policy("planner")), 10, seed=0).metrics
    # Measured: 93.1 steps alone, 94.0 through the shield over 40 episodes; every arc, untouched, in both.
    assert shielded["completion_rate"] == 1.0 and shielded["obstacle_free_rate"] == 1.0
    assert shielded["makespan_steps_mean"] <= 1.05 * alone["makespan_steps_mean"]


def test_the_single_env_path_filters_like_the_batched_one():
    from conftest import rollout

    _, touched = rollout("paper", ShieldedPolicy(make_policy("random", seed=3)), start_jitter_m=0.05)
    assert touched == 0


def test_a_run_with_the_shield_acts_through_it_stores_what_the_env_applied_and_its_checkpoint_keeps_it(tmp_path):
    import dataclasses
    import csv

    from agents.config import FAST
    from agents.policy import MADDPGPolicy, load_policy
    from agents.trainer import Trainer

    tiny = dataclasses.replace(FAST, actor_hidden=(32,), critic_hidden=(32,), batch_size=16, buffer_size=4000, warmup_episodes=8,
                               warmup_random_actions=True, num_envs=4, eval_every_episodes=8, eval_episodes=2, episodes=8, seed=0)
    task = {"time_limit_steps": 100, "start_jitter_m": 0.05}

    def contacts(run):
        with (run / "metrics.csv").open(newline="") as f:
            rows = list(csv.DictReader(f))
        return sum(int(r["obstacle_contact_steps"]) + int(r["robot_contact_steps"]) for r in rows)

    Trainer(tiny, "paper", task, tmp_path / "raw", log=lambda _: None).train(progress=False)
    trainer = Trainer(dataclasses.replace(tiny, shield=True), "paper", task, tmp_path / "shielded", log=lambda _: None)
    trainer.train(progress=False)
    # Measured: 8 random-force episodes on paper touch something in 13 robot-steps without the shield, none through it.
    assert contacts(tmp_path / "raw") > 0 and contacts(tmp_path / "shielded") == 0
    assert isinstance(load_policy(tmp_path / "shielded" / "checkpoints" / "latest.pt", "cpu"), ShieldedPolicy)
    assert isinstance(load_policy(tmp_path / "shielded" / "checkpoints" / "latest.pt", "cpu", shield=False), MADDPGPolicy)
    assert isinstance(load_policy(tmp_path / "raw" / "checkpoints" / "latest.pt", "cpu"), MADDPGPolicy)
