"""Trainer: a fixed seed gives the same run; a resumed run is the uninterrupted run; B cells store only real steps."""

from __future__ import annotations

import csv
import dataclasses
import json
import math

import numpy as np

import pytest

from agents.checkpoint import load_checkpoint
from agents.config import FAST, TrainConfig
from agents.run_folder import saved_tasks
from agents.trainer import Trainer, contact_rate, next_contact_multiplier
from conftest import TWO_ARCS, TWO_ROBOTS, cell_xml
from weldcell.config import TaskConfig
from weldcell.errors import CheckpointError, OptionError

TINY = dataclasses.replace(
    FAST,
    actor_hidden=(32,),
    critic_hidden=(32,),
    batch_size=16,
    buffer_size=1000,
    warmup_episodes=1,
    eval_every_episodes=2,
    eval_episodes=2,
    checkpoint_every_episodes=2,
    episodes=4,
    seed=3,
)
TASK = {"time_limit_steps": 25, "start_jitter_m": 0.05}
TIMING = ("wall_s", "steps_per_s")  # the only columns allowed to differ between identical runs


def _rows(run_dir):
    with (run_dir / "metrics.csv").open(newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


@pytest.fixture
def scene(write_scene):
    return str(write_scene(cell_xml(TWO_ROBOTS, TWO_ARCS)))


def quiet(_: str) -> None:
    pass


def test_fixed_seed_gives_the_same_run_and_resume_continues_it(tmp_path, scene):
    straight = Trainer(TINY, scene, TASK, tmp_path / "a", log=quiet).train(progress=False)
    again = Trainer(TINY, scene, TASK, tmp_path / "b", log=quiet).train(progress=False)
    assert straight.updates > 0
    assert _rows(tmp_path / "a") == _rows(tmp_path / "b")

    Trainer(TINY, scene, TASK, tmp_path / "c", log=quiet).train(episodes=2, progress=False)
    messages = []
    resumed = Trainer(TINY, scene, TASK, tmp_path / "c", resume=True, log=messages.append)
    assert resumed.episode == 2 and resumed.buffer_restored
    result = resumed.train(progress=False)
    assert result.episodes == 4 and "replay buffer restored" in messages[0]
    # Episodes 3 and 4 after the resume are exactly those of the uninterrupted run.
    assert _rows(tmp_path / "c") == _rows(tmp_path / "a")
    assert again.updates == result.updates


def test_resume_without_a_saved_buffer_says_so(tmp_path, scene):
    config = dataclasses.replace(TINY, save_buffer=False)
    Trainer(config, scene, TASK, tmp_path / "run", log=quiet).train(episodes=2, progress=False)
    messages = []
    trainer = Trainer(config, scene, TASK, tmp_path / "run", resume=True, log=messages.append)
    assert trainer.buffer_restored is False and len(trainer.buffer) == 0
    assert "NOT saved" in messages[0]


def test_a_crash_after_the_last_checkpoint_drops_the_unsaved_rows(tmp_path, scene):
    run = tmp_path / "run"
    Trainer(TINY, scene, TASK, run, log=quiet).train(episodes=2, progress=False)
    with (run / "metrics.csv").open() as f:
        lines = f.readlines()
    with (run / "metrics.csv").open("a") as f:  # as if episode 3 was logged, then the process died
        f.write(lines[-1].replace("2,", "3,", 1))
    trainer = Trainer(TINY, scene, TASK, run, resume=True, log=quiet)
    assert trainer.episode == 2
    assert [r["episode"] for r in _rows(run)] == ["1", "2"]


def test_a_new_run_refuses_an_existing_folder_and_resume_needs_one(tmp_path, scene):
    Trainer(TINY, scene, TASK, tmp_path / "run", log=quiet).train(episodes=1, progress=False)
    with pytest.raises(OptionError, match="--resume"):
        Trainer(TINY, scene, TASK, tmp_path / "run", log=quiet)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        Trainer(TINY, scene, TASK, tmp_path / "empty", resume=True, log=quiet)


def test_the_training_task_reaches_only_the_training_env_and_both_are_saved(tmp_path, scene):
    train_task = TaskConfig(**TASK, clearance_margin_m=0.03, idle_motion_penalty=0.5, distance_potential_gamma=0.95)
    trainer = Trainer(TINY, scene, train_task, tmp_path / "run", eval_task=TaskConfig(**TASK), log=quiet)
    assert trainer.env.config.clearance_margin_m == 0.03 and trainer.env.config.idle_motion_penalty == 0.5
    assert trainer.env.config.distance_potential_gamma == 0.95
    assert trainer.eval_env.config == TaskConfig(**TASK)
    trainer.train(episodes=2, progress=False)
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["train_task"]["clearance_margin_m"] == 0.03 and saved["task"]["clearance_margin_m"] == 0.0
    assert saved_tasks(saved) == (train_task, TaskConfig(**TASK))
    checkpoint = load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt")
    assert checkpoint["train_task"] == saved["train_task"] and checkpoint["task"] == saved["task"]


def test_a_plain_dict_of_task_options_is_both_tasks(tmp_path, scene):
    trainer = Trainer(TINY, scene, TASK, tmp_path / "run", log=quiet)
    assert trainer.train_task is trainer.eval_task and trainer.env.config == trainer.eval_env.config == TaskConfig(**TASK)
    trainer.close()


def test_an_old_run_folder_resumes_with_its_training_task(tmp_path):
    # Before train_task was stored: the trainer raised the task by TrainConfig's train_* options with max().
    legacy = {"train": {**TINY.to_dict(), "train_clearance_margin_m": 0.03, "train_idle_motion_penalty": 0.0}, "task": TASK}
    assert TrainConfig.from_dict(legacy["train"]) == TINY
    train_task, eval_task = saved_tasks(legacy)
    assert train_task == TaskConfig(**TASK, clearance_margin_m=0.03) and eval_task == TaskConfig(**TASK)
    assert saved_tasks({"train": TINY.to_dict(), "task": TASK}) == (TaskConfig(**TASK), TaskConfig(**TASK))


# --- B cells side by side (num_envs) ---------------------------------------------------------

# Each robot starts about 0.08 m from the start of a short arc (capture radius 0.1 m, jitter 0.05 m):
# some episodes weld both arcs within a few steps, others run to the 25-step limit, so the cells of
# a round end at different steps and the ones that ended wait, still stepped, for the last one.
NEAR_ARCS = [("1", (-0.5, -0.42), (-0.5, -0.36)), ("2", (0.5, -0.42), (0.5, -0.36))]
NEAR_TASK = {**TASK, "capture_radius_m": 0.1}
BATCHED = dataclasses.replace(TINY, num_envs=3, episodes=7)  # rounds of 3, 3 and 1 episodes


@pytest.fixture
def near_scene(write_scene):
    return str(write_scene(cell_xml(TWO_ROBOTS, NEAR_ARCS)))


def _interrupt_after_push(trainer: Trainer, round_start: int, push: int) -> None:
    """Raise KeyboardInterrupt (as Ctrl-C does) right after push number ``push`` of the round starting at ``round_start``."""
    real_add, pushes = trainer.buffer.add_batch, iter(range(1, 1 << 30))

    def add_then_interrupt(*transitions):
        real_add(*transitions)
        if trainer.episode == round_start and next(pushes) == push:
            raise KeyboardInterrupt

    trainer.buffer.add_batch = add_then_interrupt


def test_batched_cells_store_only_real_steps_and_count_every_episode(tmp_path, near_scene):
    trainer = Trainer(BATCHED, near_scene, NEAR_TASK, tmp_path / "run", log=quiet)
    result = trainer.train(progress=False)
    rows = _rows(tmp_path / "run")
    assert [int(r["episode"]) for r in rows] == list(range(1, 8)) and result.episodes == 7
    steps = [int(r["steps"]) for r in rows]
    assert len(set(steps[0:3])) > 1 and len(set(steps[3:6])) > 1, steps  # the cells of a round ended apart
    assert any(r["all_welded"] == "1" for r in rows) and any(r["all_welded"] == "0" for r in rows)
    # One stored transition per real step: none from a cell stepped on while it waits for its
    # round to end, none from the two cells idle in the last round.
    n = len(trainer.buffer)
    assert n == result.env_steps == sum(steps)
    assert trainer.buffer.terminated[:n].sum() + trainer.buffer.truncated[:n].sum() == 7  # one last step per episode
    assert trainer.buffer.terminated[:n].sum() == sum(int(r["all_welded"]) for r in rows)
    # Updates are scheduled by transitions (one per update_every_steps), from the first round after
    # the warm-up episode: the replay ratio of one cell.
    first_round = sum(steps[0:3])
    assert result.updates == sum(steps) // TINY.update_every_steps - first_round // TINY.update_every_steps
    assert [r["updates"] for r in rows[0:3]] == ["0", "0", "0"]
    # The noise schedule is per episode, whatever cell ran it.
    assert [float(r["noise_std"]) for r in rows] == [trainer.noise.std(k) for k in range(7)]


def test_batched_cells_resume_and_roll_back_a_round_like_one_cell(tmp_path, near_scene):
    straight = Trainer(BATCHED, near_scene, NEAR_TASK, tmp_path / "straight", log=quiet).train(progress=False)
    assert straight.updates > 0

    Trainer(BATCHED, near_scene, NEAR_TASK, tmp_path / "resumed", log=quiet).train(episodes=3, progress=False)
    resumed = Trainer(BATCHED, near_scene, NEAR_TASK, tmp_path / "resumed", resume=True, log=quiet)
    assert resumed.episode == 3 and resumed.buffer_restored
    resumed.train(progress=False)
    assert _rows(tmp_path / "resumed") == _rows(tmp_path / "straight")

    cut = Trainer(BATCHED, near_scene, NEAR_TASK, tmp_path / "cut", log=quiet)
    _interrupt_after_push(cut, round_start=3, push=8)  # in the second round, after updates and some ends
    result = cut.train(progress=False)
    assert result.interrupted and result.episodes == 3 and len(_rows(tmp_path / "cut")) == 3
    assert len(cut.buffer) == cut.env_steps == sum(int(r["steps"]) for r in _rows(tmp_path / "cut"))
    Trainer(BATCHED, near_scene, NEAR_TASK, tmp_path / "cut", resume=True, log=quiet).train(progress=False)
    assert _rows(tmp_path / "cut") == _rows(tmp_path / "straight")


def test_every_evaluation_is_logged_in_full_and_kept_with_the_run_clock(tmp_path, scene):
    from agents import load_policy

    config = dataclasses.replace(TINY, episodes=6, eval_every_episodes=2, eval_episodes=3, keep_policies=True)
    Trainer(config, scene, TASK, tmp_path / "run", log=quiet).train(episodes=4, progress=False)
    Trainer(config, scene, TASK, tmp_path / "run", resume=True, log=quiet).train(progress=False)
    rows = list(csv.DictReader(open(tmp_path / "run" / "eval.csv")))
    evaluated = [int(r["episode"]) for r in rows]
    assert evaluated == [e for e in (2, 4, 6) if e > config.warmup_episodes]
    assert all(int(r["episodes"]) == 3 for r in rows)  # no evaluation is cut short
    walls = [float(r["wall_s"]) for r in rows]
    assert walls == sorted(walls) and walls[0] > 0  # the run's clock goes on across the resume
    assert [int(r["updates"]) for r in rows] == sorted(int(r["updates"]) for r in rows)
    for episode in evaluated:
        path = tmp_path / "run" / "checkpoints" / "policies" / f"episode_{episode:06d}.pt"
        assert load_policy(path, device="cpu").agent_names == ["robot_a", "robot_b"]


def test_an_evaluation_that_looks_solved_is_confirmed_on_more_episodes_before_it_is_best(tmp_path, scene, monkeypatch, capsys):
    import agents.trainer as trainer_module
    from weldcell.evaluation import Evaluation, summarize
    from weldcell.rollout import EpisodeResult

    def episode(seed: int, welded: bool) -> EpisodeResult:
        return EpisodeResult(seed=seed, steps=10 if welded else 25, completed=welded, arcs_welded=2 if welded else 0,
                             makespan_steps=10 if welded else None, obstacle_contact_steps=0, robot_contact_steps=0,
                             returns=[0.0, 0.0], path_length_m=[0.0, 0.0])

    # Per call: does each episode weld? Episode 2's own 2 look solved, its 3 more do not (2 of 5);
    # episode 4's own weld 1 of 2 (not solved-looking: no confirmation, 0.5 beats 0.4); episode 6's all weld.
    script = iter([[True, True], [False, False, False], [True, False], [True, True], [True, True, True]])
    calls = []

    def fake_evaluate(env, policy, episodes, seed=0, **kwargs):
        welded = next(script)
        assert len(welded) == episodes
        calls.append((episodes, seed))
        results = [episode(seed + k, w) for k, w in enumerate(welded)]
        return Evaluation(policy="fake", scene="fake", metrics=summarize(results, 25), episodes=results)

    monkeypatch.setattr(trainer_module, "evaluate", fake_evaluate)
    config = dataclasses.replace(TINY, episodes=6, eval_every_episodes=2, eval_episodes=2, eval_confirm_episodes=3)
    trainer = Trainer(config, scene, TASK, tmp_path / "run", log=quiet)
    trainer.train(progress=False)
    shown = capsys.readouterr().out.splitlines()
    assert [line for line in shown if "confirmed over 5: success 40%" in line] and [line for line in shown if "confirmed over 5: success 100%" in line]
    seed = trainer_module.EVAL_SEED
    assert calls == [(2, seed), (3, seed + 2), (2, seed), (2, seed), (3, seed + 2)]
    rows = list(csv.DictReader(open(tmp_path / "run" / "eval.csv")))
    assert [(r["episode"], r["success_rate"], r["best"]) for r in rows] == [("2", "1.0", "1"), ("4", "0.5", "1"), ("6", "1.0", "1")]
    # eval.csv keeps each evaluation's own episodes; the selection's pooled score sits beside them.
    assert [(r["selection_episodes"], r["selection_success_rate"]) for r in rows] == [("5", "0.4"), ("", ""), ("5", "1.0")]
    assert trainer.best_metrics["episodes"] == 5 and trainer.best_metrics["episode"] == 6
    with pytest.raises(OptionError, match="--eval-confirm-episodes"):
        dataclasses.replace(config, eval_confirm_episodes=-1)


def test_meeting_the_solved_rates_comes_first_in_the_selection(tmp_path, scene, monkeypatch):
    """A policy confirmed at 99 % success and no contact over 100 episodes beats one that welded 2 of 2 but touched."""
    import agents.trainer as trainer_module
    from weldcell.evaluation import Evaluation, summarize
    from weldcell.rollout import EpisodeResult

    def episode(seed: int, welded: bool, touched: bool) -> EpisodeResult:
        return EpisodeResult(seed=seed, steps=10 if welded else 25, completed=welded, arcs_welded=2 if welded else 0,
                             makespan_steps=10 if welded else None, obstacle_contact_steps=0, robot_contact_steps=int(touched),
                             returns=[0.0, 0.0], path_length_m=[0.0, 0.0])

    # Episode 2: both weld, both touch (fails the rates: no confirmation); episode 4: 2 clean, then 98 more of
    # which one does not weld (99 %, meets the rates); episode 6: 1 of 2 welds.
    script = iter([[(True, True)] * 2, [(True, False)] * 2, [(False, False)] + [(True, False)] * 97, [(True, False), (False, False)]])

    def fake_evaluate(env, policy, episodes, seed=0, **kwargs):
        results = [episode(seed + k, w, t) for k, (w, t) in enumerate(next(script))]
        assert len(results) == episodes
        return Evaluation(policy="fake", scene="fake", metrics=summarize(results, 25), episodes=results)

    monkeypatch.setattr(trainer_module, "evaluate", fake_evaluate)
    config = dataclasses.replace(TINY, episodes=6, eval_every_episodes=2, eval_episodes=2, eval_confirm_episodes=98)
    trainer = Trainer(config, scene, TASK, tmp_path / "run", log=quiet)
    trainer.train(progress=False)
    rows = list(csv.DictReader(open(tmp_path / "run" / "eval.csv")))
    assert [(r["episode"], r["best"], r["selection_success_rate"]) for r in rows] == [("2", "1", ""), ("4", "1", "0.99"), ("6", "0", "")]
    assert trainer.best_metrics["episode"] == 4 and trainer.best_metrics["episodes"] == 100
    resumed = Trainer(dataclasses.replace(config, episodes=8), scene, TASK, tmp_path / "run", resume=True, log=quiet)
    assert resumed.best_score == trainer_module.selection_key(trainer.best_metrics)  # the key survives a resume
    resumed.close()


def test_the_confirmation_changes_no_training_step(tmp_path, scene, monkeypatch):
    import agents.trainer as trainer_module

    config = dataclasses.replace(TINY, episodes=6, eval_every_episodes=2, eval_episodes=2)
    Trainer(config, scene, TASK, tmp_path / "plain", log=quiet).train(progress=False)
    monkeypatch.setattr(trainer_module, "failed_rates", lambda metrics: ())  # every evaluation looks solved
    confirmed = dataclasses.replace(config, eval_confirm_episodes=3)
    Trainer(confirmed, scene, TASK, tmp_path / "confirmed", log=quiet).train(progress=False)
    assert _rows(tmp_path / "plain") == _rows(tmp_path / "confirmed")  # the same episodes, rewards and paths
    rows = list(csv.DictReader(open(tmp_path / "confirmed" / "eval.csv")))
    assert rows and all(r["selection_episodes"] == "5" or r["best"] == "0" for r in rows)


def test_a_wall_clock_budget_stops_the_run_evaluated_and_saved_and_resume_extends_it(tmp_path, scene, monkeypatch):
    # A clock of one minute per episode, so the stop does not depend on this machine's speed.
    monkeypatch.setattr(Trainer, "run_wall_s", lambda self: 60.0 * self.episode)
    config = dataclasses.replace(TINY, episodes=10, eval_every_episodes=2, checkpoint_every_episodes=4, max_minutes=3)
    result = Trainer(config, scene, TASK, tmp_path / "run", log=quiet).train(progress=False)
    assert result.budget_reached and result.episodes == 3  # the first episode to end at 3 min
    rows = list(csv.DictReader(open(tmp_path / "run" / "eval.csv")))
    assert [int(r["episode"]) for r in rows] == [2, 3]  # the stop is evaluated like a last episode
    assert load_checkpoint(tmp_path / "run" / "checkpoints" / "latest.pt")["progress"]["episode"] == 3

    again = Trainer(config, scene, TASK, tmp_path / "run", resume=True, log=quiet).train(progress=False)
    assert again.budget_reached and again.episodes == 3 and again.updates == result.updates  # spent: nothing trains

    longer = dataclasses.replace(config, max_minutes=5)
    resumed = Trainer(longer, scene, TASK, tmp_path / "run", resume=True, log=quiet).train(progress=False)
    assert resumed.budget_reached and resumed.episodes == 5
    done = Trainer(dataclasses.replace(config, max_minutes=0), scene, TASK, tmp_path / "run", resume=True, log=quiet).train(progress=False)
    assert not done.budget_reached and done.episodes == 10
    with pytest.raises(OptionError, match="--max-minutes"):
        dataclasses.replace(config, max_minutes=-1)


def test_schedule_over_budget_runs_the_noise_and_learning_rate_schedules_over_the_budget(tmp_path, scene, monkeypatch):
    monkeypatch.setattr(Trainer, "run_wall_s", lambda self: 60.0 * self.episode)  # one minute per episode
    config = dataclasses.replace(TINY, episodes=10, max_minutes=3, noise_std_start=0.5, noise_std_end=0.05, noise_decay_episodes=10,
                                 lr_decay_start=5, eval_every_episodes=0)
    sigmas = {}
    for over in (False, True):
        trainer = Trainer(dataclasses.replace(config, schedule_over_budget=over), scene, TASK, tmp_path / f"run{over}", log=quiet)
        assert trainer.train(progress=False).episodes == 3
        sigmas[over] = [float(r["noise_std"]) for r in csv.DictReader(open(tmp_path / f"run{over}" / "metrics.csv"))]
        factor = trainer.learner.lr_factor
    # Episode e (0-based) starts at e minutes of 3: the schedules stand at episode max(e, 10 e / 3) of 10.
    np.testing.assert_allclose(sigmas[False], [0.5 - 0.045 * e for e in (0, 1, 2)])
    np.testing.assert_allclose(sigmas[True], [0.5 - 0.045 * e for e in (0, 10 / 3, 20 / 3)])
    assert factor == pytest.approx((10 - 20 / 3) / (10 - 5))  # lr_factor at schedule episode 6.67 of a decay over 5..10


def test_the_averaged_actors_are_the_policy_and_the_learning_rate_decays(tmp_path, scene):
    from agents import load_policy

    config = dataclasses.replace(TINY, episodes=4, policy_average_tau=0.1, lr_decay_start=2, keep_policies=True)
    trainer = Trainer(config, scene, TASK, tmp_path / "run", log=quiet)
    trainer.train(progress=False)
    assert trainer.learner.lr_factor == 0.5  # the last episode (index 3) of a decay over episodes 2..3: (4 - 3) / (4 - 2)
    average = trainer.learner.average_actors.state_dict()
    for path in (tmp_path / "run" / "checkpoints" / "latest.pt", tmp_path / "run" / "checkpoints" / "policies" / "episode_000004.pt"):
        shipped = load_policy(path, device="cpu").actors.state_dict()
        assert all((shipped[k] == average[k]).all() for k in average)
    online = trainer.learner.actors.state_dict()
    assert any((online[k] != average[k]).any() for k in online)


# --- contacts as a constraint: k3 r_c stored beside r, λ moved by each evaluation ---------------------------


def test_the_collision_part_of_every_reward_is_stored_beside_it(tmp_path, write_scene):
    # An obstacle 0.2 m from robot_a and a 0.3 m clearance margin: r_c fires from the first step. With weights
    # (0, 0, 2) the reward is k3 r_c alone, so the two stored columns agree row by row, one-step and 3-step.
    scene = str(write_scene(cell_xml(TWO_ROBOTS, TWO_ARCS, obstacles=[("obstacle_post", -0.5, -0.3, 0.05)])))
    task = {**TASK, "weights": (0.0, 0.0, 2.0), "clearance_margin_m": 0.3}
    for n_step in (1, 3):
        trainer = Trainer(dataclasses.replace(TINY, n_step=n_step), scene, task, tmp_path / f"n{n_step}", log=quiet)
        trainer.train(progress=False)
        n = len(trainer.buffer)
        assert (trainer.buffer.costs[:n] < 0).any() and (trainer.buffer.costs[:n] == 0).any()
        np.testing.assert_array_equal(trainer.buffer.costs[:n], trainer.buffer.rewards[:n])
    # With the default weights the cost is the reward's collision part only: never above it where the rest is >= 0.
    trainer = Trainer(TINY, scene, {**TASK, "clearance_margin_m": 0.3}, tmp_path / "equal", log=quiet)
    trainer.train(progress=False)
    costs = trainer.buffer.costs[: len(trainer.buffer)]
    assert set(np.unique(costs)) <= {0.0, -1.0, -2.0}  # eq. (5): -1 per obstacle touched, -1 per robot


def test_the_contact_multiplier_falls_until_it_welds_then_rises_with_contacts():
    config = dataclasses.replace(TINY, contact_multiplier_step=0.5, contact_rate_limit=0.02, contact_multiplier_max=4.0)
    up = math.exp(0.5)

    def after(multiplier, obstacle_free, robot, completion):
        metrics = {"obstacle_free_rate": obstacle_free, "robot_collision_rate": robot, "completion_rate": completion}
        return next_contact_multiplier(multiplier, metrics, config)

    assert after(2.0, 1.0, 0.0, 0.5) == pytest.approx(2.0 / up)  # half the episodes unfinished: down
    assert after(2.0, 0.5, 0.5, 0.97) == pytest.approx(2.0 / up)  # unfinished, however much it touches
    assert after(1.0, 0.9, 0.0, 1.0) == pytest.approx(up)  # welds, but 10 % touched an obstacle: up
    assert after(1.0, 1.0, 0.03, 0.98) == pytest.approx(up)  # 3 % touched a robot
    assert after(2.0, 0.98, 0.02, 0.98) == 2.0 and after(2.0, 1.0, 0.0, 1.0) == 2.0  # solved: it stays
    assert after(3.9, 0.0, 1.0, 1.0) == 4.0 and after(0.26, 1.0, 0.0, 0.0) == 0.25  # within [1/4, 4]
    # The worse of the two rates the solved rule bounds.
    assert contact_rate({"obstacle_free_rate": 0.9, "robot_collision_rate": 0.05}) == pytest.approx(0.1)
    assert contact_rate({"obstacle_free_rate": 1.0, "robot_collision_rate": 0.2}) == pytest.approx(0.2)
    with pytest.raises(OptionError, match="--contact-multiplier-step"):
        dataclasses.replace(TINY, contact_multiplier_step=-1.0)
    with pytest.raises(OptionError, match="--contact-multiplier-max"):
        dataclasses.replace(TINY, contact_multiplier_max=0.5)


def test_the_multiplier_moves_with_each_evaluation_is_logged_and_resumes(tmp_path, write_scene):
    scene = str(write_scene(cell_xml(TWO_ROBOTS, TWO_ARCS, obstacles=[("obstacle_post", -0.5, -0.42, 0.05)])))
    config = dataclasses.replace(TINY, episodes=6, contact_multiplier_step=0.5)
    straight = Trainer(config, scene, TASK, tmp_path / "straight", log=quiet)
    straight.train(progress=False)
    rows = list(csv.DictReader(open(tmp_path / "straight" / "eval.csv")))
    # Each row's λ is the one before it moved by that evaluation (the short runs weld nothing: it falls).
    lam = 1.0
    for row in rows:
        lam = next_contact_multiplier(lam, {k: float(row[k]) for k in ("obstacle_free_rate", "robot_collision_rate", "completion_rate")}, config)
        assert float(row["contact_multiplier"]) == pytest.approx(lam)
    assert lam < 1.0 and straight.learner.contact_multiplier == pytest.approx(lam)
    assert load_checkpoint(tmp_path / "straight" / "checkpoints" / "latest.pt")["learner"]["contact_multiplier"] == pytest.approx(lam)
    # Resumed halfway, the run continues with its λ: the same episodes and evaluations as the straight run.
    Trainer(config, scene, TASK, tmp_path / "resumed", log=quiet).train(episodes=4, progress=False)
    Trainer(config, scene, TASK, tmp_path / "resumed", resume=True, log=quiet).train(progress=False)
    assert _rows(tmp_path / "resumed") == _rows(tmp_path / "straight")
    again = [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(open(tmp_path / "resumed" / "eval.csv"))]
    assert again == [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]
    # Off (the default), λ stays 1.
    off = Trainer(TINY, scene, TASK, tmp_path / "off", log=quiet)
    off.train(progress=False)
    assert off.learner.contact_multiplier == 1.0
    assert {r["contact_multiplier"] for r in csv.DictReader(open(tmp_path / "off" / "eval.csv"))} == {"1.0"}


def test_demonstration_episodes_are_the_scripted_policy_then_the_actors_take_over(tmp_path, scene):
    # Without noise each demonstration is the scripted policy's own rollout from the same start, step for
    # step (the same seeds as the run's episodes); the rows reach the buffer as the env applied them.
    import weldcell
    from agents.trainer import _episode_seed
    from weldcell.policies import make_policy
    from weldcell.rollout import run_episodes

    config = dataclasses.replace(TINY, episodes=3, demo_episodes=2, warmup_episodes=2, noise_std_start=0.0, noise_std_end=0.0,
                                 eval_every_episodes=0)
    task = {**TASK, "time_limit_steps": 60}  # the scripted policies weld both arcs in 41-43 steps
    env = weldcell.vector_env(scene, 1, autoreset_mode="disabled", **task)
    for policy, n_step in (("planner", 1), ("greedy", 3)):  # one-step rows, and n-step rows through the window
        trainer = Trainer(dataclasses.replace(config, demo_policy=policy, n_step=n_step), scene, task, tmp_path / policy, log=quiet)
        trainer.train(progress=False)
        rows = _rows(tmp_path / policy)
        expected = run_episodes(env, make_policy(policy), [_episode_seed(config.seed, k) for k in range(3)])
        for row, episode in zip(rows[:2], expected):
            assert episode.completed and int(row["all_welded"]) == 1
            assert int(row["steps"]) == episode.steps
            assert float(row["path_length_m_total"]) == pytest.approx(sum(episode.path_length_m), rel=1e-9)
        demo_rows = expected[0].steps + expected[1].steps
        assert len(trainer.buffer) == demo_rows + int(rows[2]["steps"])
        # The demonstration rows are marked and keep the scripted policy's action as the cloning target
        # (without noise, the action the env applied wherever the robot was not welding); the actors' are not.
        b = trainer.buffer
        np.testing.assert_array_equal(b.demo[: len(b)], [1.0] * demo_rows + [0.0] * int(rows[2]["steps"]))
        acting = b.acting[:demo_rows, :, None] == 1.0
        np.testing.assert_allclose(np.where(acting, b.expert[:demo_rows], 0.0), b.actions[:demo_rows], atol=1e-7)
        assert np.abs(b.expert[:demo_rows]).max() > 0.5 and not b.expert[demo_rows : len(b)].any()
        # Episode 3 is the actors': not the scripted policy's rollout of its start.
        assert float(rows[2]["path_length_m_total"]) != pytest.approx(sum(expected[2].path_length_m), rel=1e-3)


def test_relabelled_rows_carry_the_demonstrators_action_on_the_actors_states(tmp_path, scene, monkeypatch):
    # demo_relabel (DAgger): in the actors' episodes the demonstrator acts on every state too, unapplied, and
    # its action is the row's cloning target; every row is then marked for the cloning term.
    from agents import demonstrations

    labels = []

    def spy(method):
        def recorded(self, obs):
            labels.append(method(self, obs))
            return labels[-1]
        return recorded

    for name in ("act", "label"):  # demonstration rounds act, the actors' rounds label
        monkeypatch.setattr(demonstrations.Demonstrator, name, spy(getattr(demonstrations.Demonstrator, name)))
    config = dataclasses.replace(TINY, episodes=3, demo_episodes=1, warmup_episodes=1, demo_policy="greedy", demo_relabel=True,
                                 noise_std_start=0.0, noise_std_end=0.0, eval_every_episodes=0)
    trainer = Trainer(config, scene, TASK, tmp_path / "run", log=quiet)
    trainer.train(progress=False)
    b, rows = trainer.buffer, _rows(tmp_path / "run")
    demo_steps = int(rows[0]["steps"])
    assert len(b) == sum(int(row["steps"]) for row in rows) and len(labels) >= len(b)
    np.testing.assert_array_equal(b.demo[: len(b)], 1.0)
    np.testing.assert_allclose(b.expert[: len(b)], np.concatenate(labels)[: len(b)], atol=1e-7)  # one call per step, in order
    acting = b.acting[demo_steps : len(b), :, None] == 1.0
    actors = np.where(acting, b.actions[demo_steps : len(b)], 0.0)
    labelled = np.where(acting, b.expert[demo_steps : len(b)], 0.0)
    assert np.abs(labelled).max() > 0.5 and not np.allclose(actors, labelled, atol=1e-3)  # the actors drove, the labels are greedy's
    with pytest.raises(OptionError, match="--demo-relabel True is out of range"):
        dataclasses.replace(TINY, demo_relabel=True, demo_episodes=0)


def test_a_state_the_demonstrator_cannot_act_in_leaves_its_row_without_a_target(scene):
    # The planner refuses to plan from a state where a robot touches an obstacle, which the actors reach: that
    # cell gets NaN labels and a fresh start of its policy, the other cells their labels; NaN rows store no target.
    import weldcell
    from agents.demonstrations import Demonstrator
    from agents.trainer import _cloning_targets
    from weldcell.errors import SceneError

    env = weldcell.vector_env(scene, 2, autoreset_mode="disabled", **TASK)
    obs, _ = env.reset(seed=[0, 1])
    demonstrator = Demonstrator(env, "greedy")
    failing, restarts = demonstrator.cells.policies[0], []

    def refuse(observations):
        raise SceneError("start of robot_0 is within 0.05 m of <geom name='obstacle_0'>")

    failing.act = refuse
    real_reset = failing.reset
    failing.reset = lambda view: (restarts.append(view), real_reset(view))
    labels = demonstrator.label(obs)
    assert np.isnan(labels[0]).all() and np.isfinite(labels[1]).all() and np.abs(labels[1]).max() > 0.0
    assert len(restarts) == 2  # the episode's start, then the fresh start after the refusal
    target, given = _cloning_targets(labels)
    np.testing.assert_array_equal(given, [0.0, 1.0])
    np.testing.assert_array_equal(target[0], 0.0)
    np.testing.assert_array_equal(target[1], labels[1])


def test_demonstrations_need_a_scripted_policy_that_welds(tmp_path, scene, monkeypatch):
    with pytest.raises(OptionError, match="--demo-policy"):
        dataclasses.replace(TINY, demo_policy="random")
    with pytest.raises(OptionError, match="--demo-bc-weight.*--demo-episodes"):
        dataclasses.replace(TINY, demo_bc_weight=1.0)  # cloning with nothing to clone
    with pytest.raises(OptionError, match="--demo-episodes"):
        dataclasses.replace(TINY, demo_episodes=-1)
    # A scripted policy that breaks on a cell: one message naming the option, the cell and the way round it.
    from weldcell.planning.tracking import PlannerPolicy

    def broken(self, env):
        raise ValueError("no plan")

    monkeypatch.setattr(PlannerPolicy, "reset", broken)
    trainer = Trainer(dataclasses.replace(TINY, demo_episodes=1), scene, TASK, tmp_path / "run", log=quiet)
    with pytest.raises(OptionError, match=r"--demo-policy planner: it failed on .*\(ValueError: no plan\).*--demo-episodes 0"):
        trainer.train(progress=False)


def test_the_cloning_filter_starts_at_its_episode(tmp_path, scene):
    # Before demo_bc_q_filter_start every demonstration row is cloned; from it on, the Q-filter decides.
    config = dataclasses.replace(TINY, episodes=4, demo_episodes=1, demo_bc_weight=0.5, demo_bc_q_filter=True, demo_bc_q_filter_start=2,
                                 eval_every_episodes=0)
    trainer = Trainer(config, scene, TASK, tmp_path / "run", log=quiet)
    assert not trainer.learner.bc_q_filter
    seen: list[tuple[int, bool]] = []
    collect = trainer._collect_round

    def recording(count, schedule_episode=None):
        seen.append((trainer.episode, trainer.learner.bc_q_filter))
        return collect(count, schedule_episode)

    trainer._collect_round = recording
    trainer.train(progress=False)
    assert seen == [(0, False), (1, False), (2, True), (3, True)]
    # Without the filter it never turns on; with start 0 it is on from the first update.
    assert not Trainer(dataclasses.replace(config, demo_bc_q_filter=False), scene, TASK, tmp_path / "a", log=quiet).learner.bc_q_filter
    assert Trainer(dataclasses.replace(config, demo_bc_q_filter_start=0), scene, TASK, tmp_path / "b", log=quiet).learner.bc_q_filter
    with pytest.raises(OptionError, match="--demo-bc-q-filter-start"):
        dataclasses.replace(TINY, demo_bc_q_filter_start=-1)


def test_the_cloning_weight_falls_with_the_learning_rates(tmp_path, scene):
    # demo_bc_weight_decay: λ_BC x the learning rates' factor (lr_decay_start 2 of 4: 1, 1, 2/2, 1/2).
    config = dataclasses.replace(TINY, episodes=4, demo_episodes=1, demo_bc_weight=0.5, demo_bc_weight_decay=True, lr_decay_start=2,
                                 eval_every_episodes=0)
    trainer = Trainer(config, scene, TASK, tmp_path / "run", log=quiet)
    seen: list[tuple[float, float]] = []
    collect = trainer._collect_round

    def recording(count, schedule_episode=None):
        seen.append((trainer.learner.bc_weight_factor, trainer.learner.lr_factor))
        return collect(count, schedule_episode)

    trainer._collect_round = recording
    trainer.train(progress=False)
    assert seen == [(1.0, 1.0), (1.0, 1.0), (1.0, 1.0), (0.5, 0.5)]
    constant = Trainer(dataclasses.replace(config, demo_bc_weight_decay=False), scene, TASK, tmp_path / "c", log=quiet)
    constant.train(progress=False)
    assert constant.learner.bc_weight_factor == 1.0 and constant.learner.lr_factor == 0.5


def test_the_fastest_demonstrator_is_the_cleaner_then_the_quicker(tmp_path, scene, monkeypatch):
    import agents.demonstrations as demonstrations
    from weldcell.rollout import EpisodeResult

    fields = {f.name for f in dataclasses.fields(EpisodeResult)}

    def fake(steps: int, contact: int):
        values = {name: None for name in fields}
        return EpisodeResult(**{**values, "steps": steps, "completed": True, "obstacle_contact_steps": contact, "robot_contact_steps": 0})

    runs = {"planner": [fake(98, 0)] * 5, "planner-full-speed": [fake(96, 0)] * 5, "greedy": [fake(90, 0)] * 5}
    monkeypatch.setattr(demonstrations, "SCRIPTED", {name: (lambda name=name: name) for name in runs})
    monkeypatch.setattr(demonstrations, "run_episodes", lambda env, policy, seeds: runs[policy][: len(seeds)])
    assert demonstrations.fastest_policy(None) == ("greedy", {"planner": (1.0, 98.0), "planner-full-speed": (1.0, 96.0), "greedy": (1.0, 90.0)})
    runs["greedy"] = [fake(90, 0)] * 4 + [fake(90, 3)]  # quicker, but one episode touched an obstacle
    assert demonstrations.fastest_policy(None)[0] == "planner-full-speed"  # the quickest of the clean ones
    runs["planner-full-speed"] = [fake(96, 0)] * 3 + [fake(96, 2)] * 2
    assert demonstrations.fastest_policy(None)[0] == "planner"
    runs["planner-full-speed"] = runs["planner"]  # a tie goes to the first of DEMONSTRATORS
    assert demonstrations.fastest_policy(None)[0] == "planner"
    monkeypatch.undo()
    # Every demonstrator is a scripted policy of weldcell, by its registered name.
    from agents.config import DEMONSTRATORS
    from weldcell.policies import SCRIPTED_POLICIES
    assert set(DEMONSTRATORS) <= set(SCRIPTED_POLICIES) and tuple(demonstrations.SCRIPTED) == DEMONSTRATORS
    # In a run: the choice is made on the evaluation cell, said once, and drives the demonstrations.
    said: list[str] = []
    trainer = Trainer(dataclasses.replace(TINY, episodes=1, demo_episodes=1, demo_policy="fastest"), scene, TASK, tmp_path / "run", log=said.append)
    assert trainer.demonstrator.name == demonstrations.fastest_policy(trainer.eval_env)[0]
    assert any(f"--demo-policy fastest chose {trainer.demonstrator.name}" in line for line in said)


def test_demonstration_rounds_come_first_then_every_kth_round(tmp_path, scene):
    config = dataclasses.replace(TINY, num_envs=2, episodes=8, demo_episodes=2, demo_every_rounds=2, demo_policy="greedy")
    trainer = Trainer(config, scene, TASK, tmp_path / "run", log=quiet)
    demo_per_round = []
    real = trainer.run_round

    def spy(count, schedule_episode=None):
        before = len(trainer.buffer)
        rows = real(count, schedule_episode)
        demo_per_round.append(set(trainer.buffer.demo[before : len(trainer.buffer)].tolist()))
        return rows

    trainer.run_round = spy
    trainer.train(progress=False)
    # Rounds 0-3 start at episodes 0, 2, 4, 6: round 0 is the demo_episodes', round 2 (episode 4) every second round's.
    assert demo_per_round == [{1.0}, {0.0}, {1.0}, {0.0}]
    with pytest.raises(OptionError, match="--demo-every-rounds 2 is out of range"):
        dataclasses.replace(TINY, demo_every_rounds=2)
