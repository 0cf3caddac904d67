"""agents.study: the solved rule by hand, and one real tiny run judged policy by policy."""

from __future__ import annotations

import csv

import pytest

from agents import study
from agents.study import (
    Judgement, SolveStep, SolveTrace, StudyRun, describe_failures, failed_criteria, read_judged, run_study_run, solve_time,
)
from conftest import TWO_ARCS, TWO_ROBOTS, cell_xml

SOLVED = {"completion_rate": 1.0, "obstacle_free_rate": 1.0, "robot_collision_rate": 0.0, "makespan_steps_mean": 100.0}
GREEDY = 104.7


def metrics(**changes):
    return {**SOLVED, **changes}


# --- the solved rule ------------------------------------------------------------------


def test_all_targets_met_is_solved():
    assert failed_criteria(SOLVED, GREEDY) == ()


@pytest.mark.parametrize(
    "changes, failed",
    [
        ({"completion_rate": 0.98}, ()),  # 98 of 100 episodes: exactly the target
        ({"completion_rate": 0.97}, ("completion_rate",)),
        ({"obstacle_free_rate": 0.98}, ()),
        ({"obstacle_free_rate": 0.97}, ("obstacle_free_rate",)),
        ({"robot_collision_rate": 0.02}, ()),
        ({"robot_collision_rate": 0.03}, ("robot_collision_rate",)),
        ({"makespan_steps_mean": GREEDY}, ()),  # no worse than greedy: equal passes
        ({"makespan_steps_mean": GREEDY + 0.01}, ("makespan_steps_mean",)),
        ({"makespan_steps_mean": None}, ("makespan_steps_mean",)),  # completed nothing
    ],
)
def test_each_threshold(changes, failed):
    assert failed_criteria(metrics(**changes), GREEDY) == failed


def test_rates_computed_as_a_mean_of_100_episodes_sit_on_the_boundary():
    # 98/100 and 2/100 as summarize() computes them (a mean of booleans).
    import numpy as np

    done = np.array([True] * 98 + [False] * 2)
    m = metrics(completion_rate=float(done.mean()), obstacle_free_rate=float(done.mean()), robot_collision_rate=float((~done).mean()))
    assert failed_criteria(m, GREEDY) == ()


def test_greedy_without_a_makespan_leaves_nothing_to_be_slower_than():
    assert failed_criteria(metrics(makespan_steps_mean=190.0), None) == ()
    assert failed_criteria(metrics(makespan_steps_mean=None), None) == ("makespan_steps_mean",)


def test_every_failed_criterion_is_named_in_order_and_in_words():
    m = metrics(completion_rate=0.5, obstacle_free_rate=0.9, robot_collision_rate=0.1, makespan_steps_mean=120.0)
    failed = failed_criteria(m, GREEDY)
    assert failed == study.CRITERIA
    words = describe_failures(m, GREEDY, failed)
    assert words == "completion 50 % < 98 %; obstacle-free 90 % < 98 %; robot contact 10 % > 2 %; makespan 120.0 > greedy 104.7"
    assert describe_failures(metrics(makespan_steps_mean=None), GREEDY, ("makespan_steps_mean",)) == "no episode completed"


def test_judgement_round_trips_through_json():
    j = Judgement("x/best.pt", metrics(completion_rate=0.9), GREEDY, failed_criteria(metrics(completion_rate=0.9), GREEDY))
    assert not j.solved and j.reason == "completion 90 % < 98 %"
    again = Judgement.from_dict(j.to_dict())
    assert again == j and again.to_dict()["solved"] is False


def test_trace_first_solved_and_the_lowest_success_after_it():
    def step(episode, success, solved):
        return SolveStep(episode, 10.0 * episode, 100 * episode, success, success, solved)

    trace = SolveTrace([step(5, 0.2, False), step(10, 1.0, True), step(15, 0.85, False), step(20, 0.99, True)], GREEDY)
    assert trace.first_solved.episode == 10 and trace.time_to_solve_s == 100.0
    assert trace.min_success_after == 0.85 and trace.stable is False
    assert SolveTrace.from_dict(trace.to_dict()) == trace
    never = SolveTrace([step(5, 0.2, False)], GREEDY)
    assert never.first_solved is None and never.time_to_solve_s is None and never.min_success_after is None and never.stable is None
    last = SolveTrace([step(5, 1.0, True)], GREEDY)
    assert last.min_success_after is None and last.stable is True


# --- one real tiny run ---------------------------------------------------------------------

TASK = {"time_limit_steps": 25}
JUDGE_EPISODES = 10
TINY = {
    "actor_hidden": (32, 32), "critic_hidden": (32, 32), "batch_size": 32, "buffer_size": 2_000, "warmup_episodes": 1,
    "eval_every_episodes": 2, "eval_episodes": 4, "checkpoint_every_episodes": 2, "save_buffer": False,
    "noise_decay_episodes": 6,
}


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("study")
    scene = folder / "cell.xml"
    scene.write_text(cell_xml(TWO_ROBOTS, TWO_ARCS))
    greedy = study.greedy_makespan(scene, "equal", JUDGE_EPISODES, task=TASK)
    spec = StudyRun(
        part="seeds", name="cell", run_dir=folder / "cell_seed0", scene=str(scene), weights="equal", seed=0,
        preset="fast", greedy_makespan=greedy, episodes=6, judge_episodes=JUDGE_EPISODES, task=TASK, train_overrides=TINY,
        log_file=True, threads=1,
    )
    return spec, run_study_run(spec)


def test_a_tiny_run_is_judged_policy_by_policy(tiny_run):
    spec, judged = tiny_run
    with (spec.run_dir / "eval.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    steps = judged["trace"]["steps"]
    assert len(rows) == len(steps) >= 2
    assert [s["episode"] for s in steps] == [int(r["episode"]) for r in rows]
    assert [s["wall_s"] for s in steps] == [float(r["wall_s"]) for r in rows]
    assert [s["train_success_rate"] for s in steps] == [float(r["success_rate"]) for r in rows]
    assert judged["episodes"] == 6 and judged["train_wall_s"] >= steps[-1]["wall_s"]
    for which in ("best", "final"):
        j = Judgement.from_dict(judged[which])
        assert j.metrics["episodes"] == JUDGE_EPISODES and j.solved == (j.failed == ())
    assert judged["final"]["checkpoint"].endswith("latest.pt")
    # The trace is what solve_time gives for the folder (judging is deterministic).
    again = solve_time(spec.run_dir, spec.scene, "equal", spec.greedy_makespan, JUDGE_EPISODES, task=TASK)
    assert again.to_dict() == judged["trace"]
    assert (spec.run_dir / "study.log").read_text().count("judging") == 1


def test_a_judged_run_is_not_trained_again(tiny_run, monkeypatch):
    spec, judged = tiny_run
    import agents.trainer

    def refuse(*args, **kwargs):
        raise AssertionError("a judged run must not train again")

    monkeypatch.setattr(agents.trainer, "Trainer", refuse)
    monkeypatch.setattr(study, "judge", refuse)
    assert run_study_run(spec) == judged == read_judged(spec.run_dir)


def test_a_moved_run_is_read_where_it_lies(tiny_run, tmp_path):
    import shutil

    spec, judged = tiny_run
    moved = tmp_path / "elsewhere" / spec.run_dir.name
    shutil.copytree(spec.run_dir, moved)
    again = read_judged(moved)
    assert again["run"] == str(moved) and judged["run"] == str(spec.run_dir)
    assert {k: v for k, v in again.items() if k != "run"} == {k: v for k, v in judged.items() if k != "run"}


def test_without_training_an_untrained_run_is_missing(tmp_path):
    spec = StudyRun(part="seeds", name="paper", run_dir=tmp_path / "paper_seed0", scene="paper", weights="equal", seed=0,
                    preset="fast", greedy_makespan=None, train=False)
    assert run_study_run(spec) is None and not spec.run_dir.exists()


def test_a_run_folder_names_each_option_it_was_trained_with_that_differs(tiny_run):
    import dataclasses

    spec, _ = tiny_run
    assert study.config_conflicts(spec) == []  # the folder was trained with exactly these options
    other = dataclasses.replace(spec, train_overrides={**TINY, "actor_lr": 5e-4}, train_task={"collision_penalty_scale": 2.0})
    assert study.config_conflicts(other) == ["actor_lr 0.001 -> 0.0005", "train task collision_penalty_scale 1.0 -> 2.0"]
    assert study.config_conflicts(dataclasses.replace(spec, episodes=8)) == ["episodes 6 -> 8"]
    # Where a run executes is not what it learned: a study alone (threads None) gives torch every core.
    alone = dataclasses.replace(spec, threads=None)
    assert spec.train_config().torch_threads == 1 and alone.train_config().torch_threads == 0
    assert study.config_conflicts(alone) == []


def test_a_started_run_does_not_resume_under_other_options(tiny_run, tmp_path):
    import dataclasses
    import shutil

    from weldcell.errors import OptionError

    spec, _ = tiny_run
    started = tmp_path / "cell_seed0"
    shutil.copytree(spec.run_dir, started)
    (started / study.JUDGE_NAME).unlink()
    (started / study.TRAINED_NAME).unlink()  # a training that stopped before its end
    variant = dataclasses.replace(spec, run_dir=started, train_task={"collision_penalty_scale": 2.0}, log_file=False)
    with pytest.raises(OptionError, match=r"started with other options \(train task collision_penalty_scale 1.0 -> 2.0\)"):
        run_study_run(variant)
