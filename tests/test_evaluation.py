"""weldcell.evaluation: rollouts of any Policy and the metrics, against hand-computed numbers."""

from __future__ import annotations

import json

import numpy as np
import pytest

import weldcell
from conftest import cell_xml
from weldcell.evaluation import EpisodeResult, evaluate, format_metrics, run_episode, score, summarize

# Each robot starts on the start point of its own arc: it is captured at once and
# welds at 0.1 m/s, i.e. 0.01 m per 0.1 s step, with its own actions ignored.
ROBOTS = [("robot_a", -0.5, -0.5), ("robot_b", 0.5, -0.5)]
ARCS = [("1", (-0.5, -0.5), (-0.5, -0.4)), ("2", (0.5, -0.5), (0.5, -0.3))]  # 0.1 m and 0.2 m


class ZeroPolicy:
    def reset(self, env) -> None:
        self.agents = list(env.possible_agents)

    def act(self, observations):
        return {a: np.zeros(2, np.float32) for a in observations}


@pytest.fixture
def env(write_scene):
    return weldcell.parallel_env(str(write_scene(cell_xml(ROBOTS, ARCS))))


def test_an_episode_measured_by_hand(env):
    result = run_episode(env, ZeroPolicy(), seed=0, record_trajectory=True)
    # Both robots start on their arc starts, but capture happens in control steps only (not in reset()):
    # step 1 captures, then arc 1 (0.1 m) is welded after 10 more steps, arc 2 (0.2 m) after 20: makespan 21.
    assert result.completed and result.arcs_welded == 2
    assert result.steps == result.makespan_steps == 21
    # r_w = 1 for each step a robot ends welding (steps 1-10 and 1-20); then r_d = 0 as
    # no arc is left to claim, and nothing touches: returns 10 and 20 with k = (1, 1, 1).
    assert result.returns == pytest.approx([10.0, 20.0])
    assert result.path_length_m == pytest.approx([0.1, 0.2])
    assert result.obstacle_contact_steps == result.robot_contact_steps == 0
    assert result.trajectory.shape == (22, 2, 2)
    np.testing.assert_allclose(result.trajectory[-1], [[-0.5, -0.4], [0.5, -0.3]], atol=1e-9)


def test_time_limit_counts_as_incomplete(write_scene):
    env = weldcell.parallel_env(str(write_scene(cell_xml(ROBOTS, ARCS))), time_limit_steps=15)
    result = run_episode(env, ZeroPolicy(), seed=0)
    assert not result.completed and result.makespan_steps is None
    assert result.steps == 15 and result.arcs_welded == 1


def _episode(completed=True, arcs=2, makespan=20, obstacle=0, robot=0, returns=(1.0, 2.0), paths=(0.5, 1.0), steps=None):
    return EpisodeResult(
        seed=0,
        steps=steps if steps is not None else (makespan if completed else 50),
        completed=completed,
        arcs_welded=arcs,
        makespan_steps=makespan if completed else None,
        obstacle_contact_steps=obstacle,
        robot_contact_steps=robot,
        returns=list(returns),
        path_length_m=list(paths),
    )


def test_summary_of_four_episodes_by_hand():
    episodes = [
        _episode(makespan=20),
        _episode(makespan=30, obstacle=3),
        _episode(completed=False, arcs=1, robot=2, returns=(-1.0, -3.0), paths=(2.0, 0.0)),
        _episode(makespan=40, robot=1),
    ]
    m = summarize(episodes, time_limit_steps=50)
    assert m["episodes"] == 4
    assert m["completion_rate"] == 0.75
    assert m["arcs_welded_mean"] == pytest.approx(7 / 4)
    assert m["obstacle_collision_rate"] == 0.25 and m["obstacle_free_rate"] == 0.75
    assert m["robot_collision_rate"] == 0.5 and m["robot_contact_steps_mean"] == 0.75
    assert m["clean_success_rate"] == 0.25  # only the first welds everything without contact
    assert m["success_rate"] == 0.5  # the first and the last: all welded, no obstacle touched
    assert m["robot_contact_free_rate"] == 0.5
    assert m["makespan_steps_mean"] == 30.0  # (20 + 30 + 40) / 3, completed episodes only
    assert m["makespan_steps_censored_mean"] == 35.0  # (20 + 30 + 50 + 40) / 4
    assert m["path_length_m_per_robot"] == pytest.approx([(0.5 * 3 + 2.0) / 4, 3.0 / 4])
    assert m["path_length_m_total"] == pytest.approx((1.5 * 3 + 2.0) / 4)
    assert m["return_per_robot"] == pytest.approx([(3 - 1) / 4, (6 - 3) / 4])
    assert m["return_mean"] == pytest.approx((3 * 3 - 4) / 4)
    json.dumps(m)  # JSON-ready
    assert "75.0%" in format_metrics(m)


def test_no_completion_has_no_makespan():
    m = summarize([_episode(completed=False, arcs=0)], time_limit_steps=200)
    assert m["makespan_steps_mean"] is None and m["makespan_steps_censored_mean"] == 200.0
    assert "makespan              -" in format_metrics(m)


def test_score_orders_success_then_robot_contacts_then_speed():
    fast_obstacle = summarize([_episode(makespan=10, obstacle=1)] * 2, 50)
    incomplete = summarize([_episode(completed=False)] * 2, 50)
    slow_touching = summarize([_episode(makespan=40, robot=1)] * 2, 50)
    slow_clean = summarize([_episode(makespan=40)] * 2, 50)
    fast_touching = summarize([_episode(makespan=20, robot=1)] * 2, 50)
    fast_clean = summarize([_episode(makespan=20)] * 2, 50)
    assert score(fast_clean) > score(slow_clean) > score(fast_touching) > score(slow_touching) > score(fast_obstacle)
    assert score(slow_touching) > score(incomplete)


def test_evaluate_seeds_episodes_and_can_stop_early(env, tmp_path):
    evaluation = evaluate(env, ZeroPolicy(), episodes=3, seed=7, label="zero")
    assert [e.seed for e in evaluation.episodes] == [7, 8, 9]
    assert evaluation.metrics["completion_rate"] == 1.0
    data = json.loads(evaluation.write_json(tmp_path / "e.json").read_text())
    assert data["policy"] == "zero" and len(data["episodes"]) == 3 and "trajectory" not in data["episodes"][0]
    cut = evaluate(env, ZeroPolicy(), episodes=5, stop_when=lambda results: len(results) == 2)
    assert cut.metrics["episodes"] == 2


def test_greedy_and_random_run_through_the_same_code(env):
    from weldcell.policies import make_policy

    greedy = evaluate(env, make_policy("greedy"), episodes=1).metrics
    random = evaluate(env, make_policy("random", seed=0), episodes=1).metrics
    # Both robots start on their arcs, so any policy completes, with the same makespan (capture in step 1).
    assert greedy["makespan_steps_mean"] == random["makespan_steps_mean"] == 21.0


def test_reward_curve_is_a_5_episode_mean_then_savitzky_golay():
    from weldcell.plotting import block_mean, savgol_smooth

    x, means = block_mean(np.arange(12, dtype=float), block=5)  # the partial tail block (10, 11) is dropped
    np.testing.assert_array_equal(x, [5.0, 10.0])
    np.testing.assert_array_equal(means, [2.0, 7.0])
    # A cubic Savitzky-Golay filter reproduces a cubic exactly, and shrinks its window for short series.
    t = np.linspace(-1, 1, 30)
    np.testing.assert_allclose(savgol_smooth(t**3 - t, window=21), t**3 - t, atol=1e-9)
    np.testing.assert_allclose(savgol_smooth(np.array([1.0, 5.0, 2.0]), window=21), [1.0, 5.0, 2.0])


def test_a_summary_over_cells_of_several_sizes_has_totals_but_no_per_robot_means():
    from weldcell.evaluation import format_metrics

    two = _episode(makespan=10, returns=(1.0, 2.0), paths=(0.5, 0.5))
    three = _episode(completed=False, arcs=1, returns=(1.0, 1.0, 1.0), paths=(1.0, 1.0, 2.0))
    metrics = summarize([two, three], time_limit_steps=20)
    assert metrics["path_length_m_total"] == pytest.approx(2.5) and metrics["return_mean"] == pytest.approx(3.0)
    assert metrics["path_length_m_per_robot"] is None and metrics["return_per_robot"] is None
    assert "total 2.50 m" in format_metrics(metrics)
