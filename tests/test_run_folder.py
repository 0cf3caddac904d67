"""Run folders that survive crashes: kill -9, SIGTERM, Ctrl-C mid-episode, damaged or foreign buffers, two trainers."""

from __future__ import annotations

import csv
import dataclasses
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import agents.memory as memory_module
import agents.run_folder as run_folder_module
from agents.checkpoint import load_checkpoint
from agents.config import FAST
from agents.trainer import Trainer, check_memory, estimate_memory
from conftest import TWO_ARCS, TWO_ROBOTS, cell_xml
from test_agents_trainer import TASK, TIMING
from test_agents_trainer import TINY as TRAINER_TINY
from weldcell.errors import CheckpointError, OptionError

# The trainer tests' tiny run, with a buffer smaller than 4 episodes of 25 steps: the ring wraps,
# so a rollback must restore overwritten rows.
TINY = dataclasses.replace(TRAINER_TINY, buffer_size=60)

# The same tiny run through the CLI, checkpointing every episode.
CLI_TINY = [
    "--warmup-episodes", "1",
    "--batch-size", "32",
    "--update-every-steps", "4",
    "--actor-hidden", "32,32",
    "--critic-hidden", "32,32",
    "--eval-every-episodes", "0",
    "--checkpoint-every-episodes", "1",
    "--task-time-limit-steps", "40",
    "--no-progress",
]  # fmt: skip


@pytest.fixture
def scene(write_scene) -> str:
    return str(write_scene(cell_xml(TWO_ROBOTS, TWO_ARCS)))


def quiet(_: str) -> None:
    pass


def _rows(run_dir: Path) -> list[dict]:
    with (run_dir / "metrics.csv").open(newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


def _episodes(run_dir: Path) -> list[int]:
    return [int(r["episode"]) for r in _rows(run_dir)]


def _weldcell(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "weldcell", *args], capture_output=True, text=True, timeout=timeout)


def _start(*args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "weldcell", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for_rows(run_dir: Path, n: int, proc: subprocess.Popen, timeout: float = 60) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if (run_dir / "metrics.csv").exists() and len(_rows(run_dir)) >= n:
            return
        if proc.poll() is not None:
            raise AssertionError(f"training ended early: {proc.communicate()}")
        time.sleep(0.05)
    proc.kill()
    raise AssertionError(f"no {n} metrics rows within {timeout} s")


# --- Ctrl-C / SIGTERM: the unfinished episode is rolled back --------------------------------


def _interrupt_at(trainer: Trainer, episode: int, step: int) -> None:
    """Make the training env raise KeyboardInterrupt (as Ctrl-C does) at ``step`` of ``episode`` (0-based)."""
    real_step = trainer.env.step
    count = {"steps": 0}

    def step_then_interrupt(actions):
        if trainer.episode == episode:
            count["steps"] += 1
            if count["steps"] == step:
                raise KeyboardInterrupt
        return real_step(actions)

    trainer.env.step = step_then_interrupt


def test_ctrl_c_mid_episode_rolls_back_and_resume_equals_the_uninterrupted_run(tmp_path, scene):
    Trainer(TINY, scene, TASK, tmp_path / "straight", log=quiet).train(progress=False)

    trainer = Trainer(TINY, scene, TASK, tmp_path / "cut", log=quiet)
    _interrupt_at(trainer, episode=2, step=10)  # episode 3, after updates and (wrapped) buffer writes
    result = trainer.train(progress=False)
    assert result.interrupted and result.episodes == 2
    saved = load_checkpoint(tmp_path / "cut" / "checkpoints" / "latest.pt")
    steps_done = sum(int(r["steps"]) for r in _rows(tmp_path / "cut"))
    assert saved["progress"]["episode"] == 2 and saved["progress"]["env_steps"] == steps_done
    assert len(trainer.buffer) == min(steps_done, TINY.buffer_size) and _episodes(tmp_path / "cut") == [1, 2]

    resumed = Trainer(TINY, scene, TASK, tmp_path / "cut", resume=True, log=quiet)
    resumed.train(progress=False)
    # Nothing of the cut episode survived: the rest of the run is the uninterrupted one, row for row.
    assert _rows(tmp_path / "cut") == _rows(tmp_path / "straight")


def test_sigterm_saves_like_ctrl_c_and_resume_continues(tmp_path, scene):
    run = tmp_path / "run"
    proc = _start("train", "--scene", scene, "--episodes", "1000", "--out", str(run), *CLI_TINY, "--checkpoint-every-episodes", "1000")
    try:
        _wait_for_rows(run, 2, proc)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "interrupted (SIGTERM)" in stdout + stderr and "--resume" in stdout
    saved = load_checkpoint(run / "checkpoints" / "latest.pt")["progress"]
    rows = _episodes(run)
    # The rolled-back episode left no row; a row written but not yet counted is dropped on resume.
    assert saved["episode"] in (len(rows), len(rows) - 1) and saved["env_steps"] == sum(int(r["steps"]) for r in _rows(run)[: saved["episode"]])
    out = _weldcell("train", "--out", str(run), "--resume", "--episodes", str(saved["episode"] + 2), "--no-progress")
    assert out.returncode == 0, out.stderr
    assert f"resume: episode {saved['episode']}" in out.stdout and "verified" in out.stdout
    assert _episodes(run) == list(range(1, saved["episode"] + 3))


def test_kill_9_then_resume_loses_and_repeats_no_row(tmp_path, scene):
    run = tmp_path / "run"
    proc = _start("train", "--scene", scene, "--episodes", "1000", "--out", str(run), *CLI_TINY)
    try:
        _wait_for_rows(run, 3, proc)
        time.sleep(0.3)  # land anywhere: mid-episode, mid-save, between two files
        proc.kill()  # SIGKILL: no handler runs
        proc.communicate(timeout=30)
    finally:
        proc.kill()
    saved = load_checkpoint(run / "checkpoints" / "latest.pt")["progress"]["episode"]
    out = _weldcell("train", "--out", str(run), "--resume", "--episodes", str(saved + 2), "--no-progress")
    assert out.returncode == 0, out.stdout + out.stderr
    assert f"resume: episode {saved}" in out.stdout and "replay buffer restored" in out.stdout
    assert _episodes(run) == list(range(1, saved + 3))
    assert not list(run.rglob("*.tmp")) and not (run / "checkpoints" / "buffer.prev.npz").exists()


# --- the checkpoint and the buffer are one state --------------------------------------------


def test_a_save_cut_between_buffer_and_checkpoint_resumes_from_the_matching_buffer(tmp_path, scene, monkeypatch):
    Trainer(TINY, scene, TASK, tmp_path / "straight", log=quiet).train(progress=False)
    run = tmp_path / "run"
    Trainer(TINY, scene, TASK, run, log=quiet).train(episodes=2, progress=False)
    trainer = Trainer(TINY, scene, TASK, run, resume=True, log=quiet)

    real_save = run_folder_module.save_checkpoint

    def die_before_latest(path, payload):
        if Path(path).name == "latest.pt":
            raise SystemExit("killed between buffer.npz and latest.pt")
        return real_save(path, payload)

    monkeypatch.setattr(run_folder_module, "save_checkpoint", die_before_latest)
    with pytest.raises(SystemExit):
        trainer.train(progress=False)  # dies at the save after episode 4
    monkeypatch.setattr(run_folder_module, "save_checkpoint", real_save)
    trainer.close()
    assert (run / "checkpoints" / "buffer.prev.npz").exists()  # the buffer latest.pt still names

    messages = []
    resumed = Trainer(TINY, scene, TASK, run, resume=True, log=messages.append)
    assert resumed.episode == 2 and resumed.buffer_restored
    assert any("used the matching previous buffer" in m for m in messages)
    resumed.train(progress=False)
    assert _rows(run) == _rows(tmp_path / "straight")


def test_a_buffer_of_another_checkpoint_is_refused_with_the_fix(tmp_path, scene):
    for name in ("a", "b"):
        Trainer(TINY, scene, TASK, tmp_path / name, log=quiet).train(episodes=2, progress=False)
    shutil.copy(tmp_path / "b" / "checkpoints" / "buffer.npz", tmp_path / "a" / "checkpoints" / "buffer.npz")
    with pytest.raises(CheckpointError) as info:
        Trainer(TINY, scene, TASK, tmp_path / "a", resume=True, log=quiet)
    message = str(info.value)
    assert "no replay buffer matches" in message and "delete" in message and "\n" not in message
    # The fix works, loudly: the buffer deleted, the run continues with an empty one.
    (tmp_path / "a" / "checkpoints" / "buffer.npz").unlink()
    messages = []
    trainer = Trainer(TINY, scene, TASK, tmp_path / "a", resume=True, log=messages.append)
    assert trainer.buffer_restored is False and len(trainer.buffer) == 0 and "EMPTY" in messages[0]


@pytest.mark.parametrize("cut", [0, 100], ids=["zero-bytes", "truncated"])
def test_a_damaged_buffer_on_resume_is_one_line(tmp_path, scene, capsys, cut):
    from weldcell.cli import main

    run = tmp_path / "run"
    Trainer(TINY, scene, TASK, run, log=quiet).train(episodes=2, progress=False)
    path = run / "checkpoints" / "buffer.npz"
    path.write_bytes(path.read_bytes()[:cut])
    code = main(["train", "--out", str(run), "--resume", "--episodes", "3", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "Traceback" not in err
    assert str(path) in err and "damaged" in err and "delete" in err


def test_stale_temp_files_are_removed_when_a_trainer_takes_the_folder(tmp_path, scene):
    run = tmp_path / "run"
    Trainer(TINY, scene, TASK, run, log=quiet).train(episodes=2, progress=False)
    stale = [run / "checkpoints" / ".buffer.npz.abc123.tmp", run / "checkpoints" / ".latest.pt.x.tmp", run / ".metrics.csv.y.tmp"]
    for path in stale:
        path.write_bytes(b"half a file")
    messages = []
    Trainer(TINY, scene, TASK, run, resume=True, log=messages.append).close()
    assert not any(p.exists() for p in stale)
    assert sum("interrupted write" in m for m in messages) == 3


# --- folders that are not free ------------------------------------------------------------------


def test_metrics_without_a_checkpoint_are_refused_with_the_fix(tmp_path, scene):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.csv").write_text("episode,steps\n1,25\n")  # a run killed before its first checkpoint
    with pytest.raises(OptionError, match=r"no checkpoints/latest.pt .*rm -r"):
        Trainer(TINY, scene, TASK, run, log=quiet)
    with pytest.raises(CheckpointError, match="metrics but no checkpoint"):
        Trainer(TINY, scene, TASK, run, resume=True, log=quiet)
    assert (run / "metrics.csv").read_text() == "episode,steps\n1,25\n"


def test_one_trainer_per_folder(tmp_path, scene):
    first = Trainer(TINY, scene, TASK, tmp_path / "run", log=quiet)
    with pytest.raises(OptionError, match=r"in use by another trainer \(pid \d+"):
        Trainer(TINY, scene, TASK, tmp_path / "run", log=quiet)
    first.train(episodes=1, progress=False)  # releases the folder when done
    Trainer(TINY, scene, TASK, tmp_path / "run", resume=True, log=quiet).close()


def test_a_second_trainer_process_is_refused(tmp_path, scene):
    run = tmp_path / "run"
    proc = _start("train", "--scene", scene, "--episodes", "1000", "--out", str(run), *CLI_TINY)
    try:
        _wait_for_rows(run, 2, proc)
        second = _weldcell("train", "--scene", scene, "--episodes", "1", "--out", str(run), "--no-progress")
        resumed = _weldcell("train", "--out", str(run), "--resume", "--episodes", "2000", "--no-progress")
    finally:
        proc.kill()
        proc.communicate(timeout=30)
    for out in (second, resumed):
        assert out.returncode == 2 and "in use by another trainer" in out.stderr and out.stderr.count("\n") == 1


@pytest.mark.parametrize("make", ["file", "proc"])
def test_out_that_cannot_be_a_run_folder_is_one_line(tmp_path, scene, capsys, make):
    from weldcell.cli import main

    out = tmp_path / "a_file" if make == "file" else Path("/proc/weldcell_run")
    if make == "file":
        out.write_text("not a folder")
    code = main(["train", "--scene", scene, "--out", str(out), "--episodes", "1", "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and str(out) in err and "--out" in err


# --- memory, before anything is allocated ----------------------------------------------------------


def test_memory_is_estimated_and_a_run_too_large_is_refused():
    parts = estimate_memory(FAST, n_agents=3, obs_dim=54, act_dim=2)
    # Replay buffer: 50,000 rows of 2 x 3 x 54 (x, x') + 3 x 2 (a) + 4 x 3 (r, acting, next_acting, costs) + 3 floats.
    assert parts["replay buffer"] == 50_000 * (2 * 3 * 54 + 6 + 12 + 3) * 4
    assert check_memory(FAST, 3, 54, 2, available=16 * 10**9) == sum(parts.values())
    with pytest.raises(OptionError) as info:
        check_memory(FAST, 60, 1776, 2, available=16 * 10**9)
    message = str(info.value)
    assert "needs about" in message and "--buffer-size" in message and "--critic-hidden" in message and "\n" not in message


def test_the_trainer_refuses_a_huge_run_before_allocating(tmp_path, scene, monkeypatch):
    monkeypatch.setattr(memory_module, "available_memory_bytes", lambda: 10**4)
    with pytest.raises(OptionError, match="more than half of the 0.00 GB"):
        Trainer(TINY, scene, TASK, tmp_path / "run", log=quiet)
    assert not (tmp_path / "run").exists()  # refused before the folder was made


def test_an_eval_csv_with_older_columns_is_rewritten_once_with_todays(tmp_path):
    from agents.run_folder import EVAL_FIELDS, RunFolder

    run = tmp_path / "run"
    run.mkdir()
    (run / "eval.csv").write_text("episode,episodes,completion_rate,best\n5,30,0.5,1\n")
    folder = RunFolder(run, resume=True, log=lambda _: None)
    row = {k: "" for k in EVAL_FIELDS} | {"episode": 10, "episodes": 30, "completion_rate": 1.0, "best": 1, "wall_s": 12.5}
    folder.append_eval(row)
    folder.append_eval({**row, "episode": 15})
    with (run / "eval.csv").open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0].keys()) == list(EVAL_FIELDS)
    assert [r["episode"] for r in rows] == ["5", "10", "15"]
    assert rows[0]["completion_rate"] == "0.5" and rows[0]["wall_s"] == "" and rows[1]["wall_s"] == "12.5"
