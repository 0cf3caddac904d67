"""What a user types: `weldcell train`, then `evaluate`, then `render`, in subprocesses; resume; Ctrl-C."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import TWO_ARCS, TWO_ROBOTS, cell_xml

# A tiny, quick configuration: 2 robots, short episodes, small networks.
TINY = [
    "--warmup-episodes", "1",
    "--batch-size", "32",
    "--update-every-steps", "4",
    "--actor-hidden", "32,32",
    "--critic-hidden", "32,32",
    "--eval-every-episodes", "2",
    "--eval-episodes", "2",
    "--checkpoint-every-episodes", "1",
    "--task-time-limit-steps", "40",
    "--no-progress",
]  # fmt: skip


def weldcell(*args: str, timeout: float = 120, check: bool = True) -> subprocess.CompletedProcess:
    result = subprocess.run(
        [sys.executable, "-m", "weldcell", *args], capture_output=True, text=True, timeout=timeout, env={**os.environ, "MUJOCO_GL": "osmesa"}
    )
    if check and result.returncode != 0:
        raise AssertionError(f"weldcell {' '.join(args)} exited {result.returncode}:\n{result.stdout}\n{result.stderr}")
    return result


@pytest.fixture
def scene(write_scene) -> Path:
    return write_scene(cell_xml(TWO_ROBOTS, TWO_ARCS))


def cli(capsys, *args: str) -> tuple[int, str, str]:
    """``weldcell ARGS`` in this process (cheaper than a subprocess): (exit code, stdout, stderr)."""
    from weldcell.cli import main

    code = main(list(args))
    out = capsys.readouterr()
    return code, out.out, out.err


def _rows(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_train_evaluate_render_smoke(tmp_path, scene):
    run = tmp_path / "run"
    out = weldcell("train", "--scene", str(scene), "--episodes", "3", "--seed", "1", "--out", str(run), *TINY)
    assert "run folder" in out.stdout and "updates/s" in out.stdout
    # The run folder has what the issue lists.
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["episodes"] == 3 and config["train"]["batch_size"] == 32 and config["task"]["time_limit_steps"] == 40
    assert config["agents"] == ["robot_a", "robot_b"]
    rows = _rows(run / "metrics.csv")
    assert [int(r["episode"]) for r in rows] == [1, 2, 3]
    assert {"return_robot_a", "return_robot_b", "arcs_welded", "obstacle_contact_steps", "robot_contact_steps", "path_length_m_total"} <= set(rows[0])
    assert all(int(r["steps"]) <= 40 for r in rows)
    assert (run / "checkpoints" / "latest.pt").is_file() and (run / "checkpoints" / "best.pt").is_file()
    assert (run / "checkpoints" / "buffer.npz").is_file()
    assert any(p.name.startswith("events.out.tfevents") for p in (run / "tb").iterdir())

    result_json = tmp_path / "eval.json"
    out = weldcell("evaluate", "--checkpoint", str(run / "checkpoints" / "best.pt"), "--episodes", "3", "--out", str(result_json), "--no-progress")
    assert "completion (all arcs)" in out.stdout
    data = json.loads(result_json.read_text())
    assert data["metrics"]["episodes"] == 3 and len(data["episodes"]) == 3
    # The checkpoint brought its scene and task options: episodes end by the 40-step limit.
    assert all(e["steps"] <= 40 for e in data["episodes"])
    assert set(data["metrics"]) >= {"completion_rate", "arcs_welded_mean", "obstacle_collision_rate", "robot_collision_rate", "makespan_steps_mean", "path_length_m_per_robot", "path_length_m_total", "return_mean"}

    png = tmp_path / "rewards.png"
    weldcell("plot", "rewards", str(run), str(run), "--labels", "a,b", "--out", str(png))
    assert png.stat().st_size > 1000

    video = tmp_path / "policy.mp4"
    out = weldcell("render", "--checkpoint", str(run), "--scene", str(scene), "--out", str(video), "--max-steps", "5", "--no-progress", check=False)
    if out.returncode == 2 and "install" in out.stderr:  # no OpenGL library on this machine
        pytest.skip(f"rendering unavailable: {out.stderr.strip()}")
    assert out.returncode == 0, out.stderr
    assert video.stat().st_size > 1000


def test_greedy_goes_through_the_same_evaluation(tmp_path, scene, capsys):
    out_json = tmp_path / "greedy.json"
    code, _, _ = cli(capsys, "evaluate", "--policy", "greedy", "--scene", str(scene), "--episodes", "2", "--out", str(out_json), "--no-progress", "--no-ratios")
    assert code == 0
    metrics = json.loads(out_json.read_text())["metrics"]
    # Two free robots each drive 0.5 m to their own arc and weld it: every episode completes, untouched.
    assert metrics["completion_rate"] == 1.0 and metrics["obstacle_collision_rate"] == 0.0
    assert metrics["arcs_welded_mean"] == 2.0


def test_resume_continues_the_episode_count_and_refuses_new_options(tmp_path, scene, capsys):
    run = tmp_path / "run"
    assert cli(capsys, "train", "--scene", str(scene), "--episodes", "2", "--out", str(run), *TINY)[0] == 0
    code, out, _ = cli(capsys, "train", "--out", str(run), "--resume", "--episodes", "4", "--no-progress")
    assert code == 0 and "replay buffer restored" in out
    assert [int(r["episode"]) for r in _rows(run / "metrics.csv")] == [1, 2, 3, 4]
    # The wall-clock budget is the run's length too: a spent one stops at once and says so.
    code, out, err = cli(capsys, "train", "--out", str(run), "--resume", "--episodes", "6", "--max-minutes", "0.0001", "--no-progress")
    assert code == 0 and "time budget already spent" in out and "stopped at --max-minutes" in out
    assert json.loads((run / "config.json").read_text())["train"]["max_minutes"] == 0.0001
    code, _, err = cli(capsys, "train", "--out", str(run), "--resume", "--batch-size", "64")
    assert code == 2 and "--batch-size" in err and err.count("\n") == 1
    code, _, err = cli(capsys, "train", "--scene", str(scene), "--out", str(run), "--episodes", "1")
    assert code == 2 and "--resume" in err


def test_entity_networks_train_resume_and_evaluate_from_the_command_line(tmp_path, scene, capsys):
    run = tmp_path / "run"
    code, out, err = cli(capsys, "train", "--scene", str(scene), "--episodes", "2", "--out", str(run), "--arch", "entity", "--entity-width", "16", *TINY)
    assert code == 0, err
    assert json.loads((run / "config.json").read_text())["train"]["arch"] == "entity"
    code, out, err = cli(capsys, "train", "--out", str(run), "--resume", "--episodes", "3", "--no-progress")
    assert code == 0 and "replay buffer restored" in out, err
    result_json = tmp_path / "eval.json"
    code, out, err = cli(capsys, "evaluate", "--checkpoint", str(run), "--episodes", "2", "--out", str(result_json), "--no-progress", "--no-ratios")
    assert code == 0, err
    assert json.loads(result_json.read_text())["metrics"]["episodes"] == 2


def test_the_preset_shapes_only_the_training_task_and_an_explicit_flag_wins(tmp_path, scene, capsys):
    from agents.config import DEFAULT_PRESET, TRAIN_TASK_OVERRIDES

    run = tmp_path / "default"
    assert cli(capsys, "train", "--scene", str(scene), "--episodes", "1", "--out", str(run), *TINY)[0] == 0
    config = json.loads((run / "config.json").read_text())
    assert config["preset"] == DEFAULT_PRESET and config["task"]["clearance_margin_m"] == 0.0
    assert {k: config["train_task"][k] for k in TRAIN_TASK_OVERRIDES[DEFAULT_PRESET]} == dict(TRAIN_TASK_OVERRIDES[DEFAULT_PRESET])
    assert config["train_task"]["clearance_margin_m"] == 0.05  # matd3's, over FAST's 0.03
    run = tmp_path / "explicit"
    flags = ("--task-clearance-margin-m", "0", "--task-start-jitter-m", "0.02", "--no-task-keep-off-seams")
    assert cli(capsys, "train", "--scene", str(scene), "--episodes", "1", "--out", str(run), *flags, *TINY)[0] == 0
    config = json.loads((run / "config.json").read_text())
    assert config["train_task"]["clearance_margin_m"] == 0.0  # the user's explicit 0 wins over the preset's 0.05
    assert config["train_task"]["keep_off_seams"] is False  # and an explicit --no-... over the preset's True
    assert config["task"]["start_jitter_m"] == config["train_task"]["start_jitter_m"] == 0.02
    # A run folder from before train_task resumes on its task (no training-only options were recorded).
    del config["train_task"]
    (run / "config.json").write_text(json.dumps(config))
    code, out, _ = cli(capsys, "train", "--out", str(run), "--resume", "--episodes", "2", "--no-progress")
    assert code == 0 and "replay buffer restored" in out
    assert json.loads((run / "config.json").read_text())["train_task"] == config["task"]
    code, _, err = cli(capsys, "train", "--out", str(run), "--resume", "--preset", "paper", "--episodes", "3")
    assert code == 2 and "--preset" in err and err.count("\n") == 1


def test_the_presets_shapings_follow_the_weights(tmp_path, scene, capsys):
    """agents.config.WEIGHT_RELATIVE_TRAIN_TASK: r_c x 4 max(1, k1/k3), idle motion x 1 max(1, k1/k2, sqrt(k3/k2))."""
    scales = {}
    for name, flags in {"weld": ("--weights-preset", "weld"), "collision": ("--weights", "1,1,5"), "distance": ("--weights", "1,5,1"),
                        "explicit": ("--weights-preset", "weld", "--task-collision-penalty-scale", "2", "--task-idle-motion-penalty", "0.5"),
                        "default": ()}.items():
        run = tmp_path / name
        assert cli(capsys, "train", "--scene", str(scene), "--episodes", "1", "--out", str(run), *flags, *TINY)[0] == 0
        config = json.loads((run / "config.json").read_text())
        scales[name] = tuple((config["train_task"][k], config["task"][k]) for k in ("collision_penalty_scale", "idle_motion_penalty"))
    assert scales == {"weld": ((20.0, 1.0), (5.0, 0.0)), "collision": ((4.0, 1.0), (5 ** 0.5, 0.0)), "distance": ((4.0, 1.0), (1.0, 0.0)),
                      "explicit": ((2.0, 2.0), (0.5, 0.5)), "default": ((4.0, 1.0), (1.0, 0.0))}
    with pytest.raises(SystemExit):  # argparse's --help
        cli(capsys, "train", "--help")
    shown = "".join(capsys.readouterr().out.split())  # argparse wraps lines at spaces and hyphens
    assert "--task-collision-penalty-scale4xmax(1,k1/k3)" in shown and "--task-idle-motion-penalty1xmax(1,k1/k2,sqrt(k3/k2))" in shown


def test_algo_matd3_without_a_preset_takes_the_matd3_preset(tmp_path, scene, capsys):
    run = tmp_path / "m3"
    assert cli(capsys, "train", "--scene", str(scene), "--algo", "matd3", "--episodes", "1", "--out", str(run), *TINY)[0] == 0
    config = json.loads((run / "config.json").read_text())
    assert config["preset"] == "matd3" and config["train"]["algo"] == "matd3" and config["train"]["policy_delay"] == 2
    run = tmp_path / "paper_m3"  # an explicit preset stays; --algo sets only the algorithm
    assert cli(capsys, "train", "--scene", str(scene), "--preset", "paper", "--algo", "matd3", "--episodes", "1", "--out", str(run), *TINY)[0] == 0
    config = json.loads((run / "config.json").read_text())
    assert config["preset"] == "paper" and config["train"]["algo"] == "matd3" and config["train"]["policy_delay"] == 1
    assert config["train_task"] == config["task"]  # paper has no training-only task options
    run = tmp_path / "maddpg"  # and --algo maddpg alone takes fast, MADDPG's preset
    assert cli(capsys, "train", "--scene", str(scene), "--algo", "maddpg", "--episodes", "1", "--out", str(run), *TINY)[0] == 0
    config = json.loads((run / "config.json").read_text())
    assert config["preset"] == "fast" and config["train"]["algo"] == "maddpg" and config["train"]["policy_delay"] == 1


def test_num_envs_trains_cells_side_by_side_and_refuses_zero_or_negative(tmp_path, scene, capsys):
    for bad in ("0", "-2"):
        code, _, err = cli(capsys, "train", "--scene", str(scene), "--out", str(tmp_path / f"bad{bad}"), "--num-envs", bad, *TINY)
        assert code == 2 and f"--num-envs {bad}" in err and ">= 1" in err and err.count("\n") == 1, err
        assert not (tmp_path / f"bad{bad}").exists()
    run = tmp_path / "run"
    code, out, _ = cli(capsys, "train", "--scene", str(scene), "--episodes", "3", "--num-envs", "2", "--out", str(run), *TINY)
    assert code == 0 and "2 cells side by side" in out
    assert json.loads((run / "config.json").read_text())["train"]["num_envs"] == 2
    rows = _rows(run / "metrics.csv")
    assert [int(r["episode"]) for r in rows] == [1, 2, 3] and int(rows[-1]["env_steps"]) <= sum(int(r["steps"]) for r in rows)
    code, _, err = cli(capsys, "train", "--out", str(run), "--resume", "--num-envs", "3")
    assert code == 2 and "--num-envs" in err


def test_unreadable_checkpoint_is_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"\x00garbage")
    code, _, err = cli(capsys, "evaluate", "--checkpoint", str(bad), "--episodes", "1")
    assert code == 2
    assert err.strip().count("\n") == 0 and str(bad) in err and "Traceback" not in err


def test_ctrl_c_saves_and_exits_cleanly(tmp_path, scene):
    run = tmp_path / "run"
    args = ["train", "--scene", str(scene), "--episodes", "1000", "--out", str(run), *TINY, "--checkpoint-every-episodes", "1000"]
    proc = subprocess.Popen([sys.executable, "-m", "weldcell", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not ((run / "metrics.csv").exists() and len(_rows(run / "metrics.csv")) >= 3):
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "--resume" in stdout
    rows = len(_rows(run / "metrics.csv"))
    assert rows >= 3
    from agents.checkpoint import load_checkpoint

    # The checkpoint written on Ctrl-C holds the episodes done (none was due by the schedule); a
    # row written just before the signal but not yet counted is dropped on resume.
    saved = load_checkpoint(run / "checkpoints" / "latest.pt")["progress"]["episode"]
    assert saved in (rows, rows - 1)
    out = weldcell("train", "--out", str(run), "--resume", "--episodes", str(saved + 1), "--no-progress")
    assert f"resume: episode {saved}" in out.stdout
    assert [int(r["episode"]) for r in _rows(run / "metrics.csv")] == list(range(1, saved + 2))


def test_pipeline_trains_evaluates_renders_and_plots(tmp_path, scene, capsys):
    out = tmp_path / "pipe"
    code, stdout, _ = cli(capsys, "pipeline", "--scene", str(scene), "--episodes", "2", "--out", str(out), "--eval-episodes-final", "2", *TINY)
    assert code == 0
    config = json.loads((out / "config.json").read_text())
    assert config["task"]["start_jitter_m"] == 0.05  # the pipeline's default jitter
    # The final checkpoint is evaluated beside the best one.
    for name in ("metrics.csv", "eval_best_scene.json", "eval_latest_scene.json", "eval_greedy_scene.json", "rewards.png", "trajectories_scene.png"):
        assert (out / name).is_file(), name
    for name in ("eval_greedy_scene.json", "eval_latest_scene.json"):
        assert json.loads((out / name).read_text())["metrics"]["episodes"] == 2
    assert "(" + str(out / "checkpoints" / "latest.pt") + "):" in stdout
    assert "Everything is in" in stdout
    assert (out / "rollout.mp4").is_file() or "video skipped" in stdout


def test_the_preset_help_names_each_training_only_option_as_its_flag():
    from weldcell.cli.train import _task_flag

    assert _task_flag("clearance_margin_m", 0.03) == "--task-clearance-margin-m 0.03"
    assert _task_flag("keep_off_seams", True) == "--task-keep-off-seams"  # a bool is a switch, not "1"
    assert _task_flag("keep_off_seams", False) == "--no-task-keep-off-seams"


def test_evaluate_over_a_range_of_sizes_reports_each_size_on_the_held_out_layouts(tmp_path, capsys):
    out_json = tmp_path / "sizes.json"
    code, out, err = cli(capsys, "evaluate", "--policy", "greedy", "--scene", "random:2-3,3,0", "--layout-seeds", "10-13",
                         "--out", str(out_json), "--no-progress", "--no-ratios", "--task-time-limit-steps", "60")
    assert code == 0, err
    rows = json.loads(out_json.read_text())
    assert [r["policy"] for r in rows] == ["greedy on random:2,3,0", "greedy on random:3,3,0"]
    assert all(r["metrics"]["episodes"] == 4 for r in rows)  # one episode per layout seed, per size
    assert "greedy on random:3,3,0" in out
    # Seeds outside the held-out split are allowed, with a note that training draws from there.
    code, _, err = cli(capsys, "evaluate", "--policy", "greedy", "--scene", "random:2,2,0", "--layout-seeds", "2000000",
                       "--out", str(tmp_path / "one.json"), "--no-progress", "--no-ratios", "--task-time-limit-steps", "10")
    assert code == 0 and "outside the held-out split" in err
