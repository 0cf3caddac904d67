"""Trainer: a fixed seed gives the same run; a resumed run is the uninterrupted run."""

from __future__ import annotations

import csv
import dataclasses

import pytest

from agents.config import FAST
from agents.trainer import Trainer
from conftest import TWO_ARCS, TWO_ROBOTS, cell_xml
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


def test_training_reward_shaping_reaches_only_the_training_env(tmp_path, scene):
    config = dataclasses.replace(TINY, train_clearance_margin_m=0.03, train_idle_motion_penalty=0.5)
    trainer = Trainer(config, scene, TASK, tmp_path / "run", log=quiet)
    assert trainer.env.task.config.clearance_margin_m == 0.03
    assert trainer.env.task.config.idle_motion_penalty == 0.5
    assert trainer.eval_env.task.config.clearance_margin_m == TASK.get("clearance_margin_m", 0.0)
    assert trainer.eval_env.task.config.idle_motion_penalty == TASK.get("idle_motion_penalty", 0.0)
