"""The shipped general policy (agents/shipped): in the package, small, documented, and it welds cells it
never trained on, of the training sizes and others, through the same commands a user types."""

from __future__ import annotations

import json

import pytest

from agents.shipped import HERE, SHIPPED, shipped_path
from weldcell.errors import CheckpointError


def test_the_general_policy_ships_small_with_how_it_was_trained():
    path = shipped_path("general")
    assert path.stat().st_size <= 5_000_000  # the issue's <= 5 MB
    info = json.loads((HERE / "general.json").read_text())
    run = info["run"]
    assert run["preset"] == "general" and run["scene"].startswith("random:") and run["train"]["arch"] == "entity"
    assert "train" in run["command"] and info["progress"]["wall_s"] <= 60 * 60  # trained within the hour
    with pytest.raises(CheckpointError, match="no shipped policy 'special'; the package ships general"):
        shipped_path("special")
    assert SHIPPED == ("general",)


def _evaluate(tmp_path, capsys, scene: str, episodes: int, *flags: str) -> dict:
    from weldcell.cli import main

    out = tmp_path / "general.json"
    code = main(["evaluate", "--policy", "general", "--scene", scene, "--episodes", str(episodes), "--num-envs", str(episodes),
                 "--no-progress", "--no-ratios", "--out", str(out), *flags])
    assert code == 0, capsys.readouterr().err
    return json.loads(out.read_text())["metrics"]


def test_the_general_policy_welds_paper_which_it_never_trained_on_untouched_through_its_shield(tmp_path, capsys):
    metrics = _evaluate(tmp_path, capsys, "paper", 10)
    # Measured with the shipped file: every arc in 10 of 10 here, none touched; over 100 episodes with ±0.05 m start
    # jitter 100 % completion, 100 % obstacle-free, 0 % robot contact (docs/results.md, "A clearance shield").
    assert metrics["completion_rate"] >= 0.9 and metrics["arcs_welded_mean"] >= 3.9
    assert metrics["obstacle_collision_rate"] == 0.0 and metrics["robot_collision_rate"] == 0.0
    alone = _evaluate(tmp_path, capsys, "paper", 10, "--no-shield")
    # The actors alone weld as much and graze an obstacle in every episode (measured: 10 of 10).
    assert alone["completion_rate"] >= 0.9 and alone["obstacle_collision_rate"] >= 0.5


def test_the_general_policy_acts_on_a_users_cell_of_another_size(tmp_path, capsys, write_scene):
    from conftest import TWO_ARCS, TWO_ROBOTS, cell_xml

    scene = write_scene(cell_xml(TWO_ROBOTS, TWO_ARCS))  # a user's XML, written by hand: 2 robots, 2 arcs, no obstacle
    metrics = _evaluate(tmp_path, capsys, str(scene), 4)
    # Measured with the shipped file: both arcs in 4 of 4, untouched.
    assert metrics["episodes"] == 4 and metrics["completion_rate"] >= 0.75 and metrics["obstacle_free_rate"] == 1.0


def test_fine_tuning_from_the_general_policy_trains_through_its_shield(tmp_path, capsys, write_scene):
    from conftest import TWO_ARCS, TWO_ROBOTS, cell_xml
    from weldcell.cli import main

    scene = write_scene(cell_xml(TWO_ROBOTS, TWO_ARCS))
    short = ["--scene", str(scene), "--init", "general", "--episodes", "2", "--warmup-episodes", "1", "--eval-every-episodes", "2",
             "--eval-episodes", "2", "--task-time-limit-steps", "20", "--no-progress"]
    assert main(["train", *short, "--out", str(tmp_path / "tuned")]) == 0, capsys.readouterr().err
    saved = json.loads((tmp_path / "tuned" / "config.json").read_text())
    assert saved["preset"] == "finetune" and saved["train"]["shield"] is True and saved["train"]["arch"] == "entity"
    by_file = [str(shipped_path("general")) if a == "general" else a for a in short]  # the shipped file named by its path
    assert main(["train", *by_file, "--out", str(tmp_path / "by_file")]) == 0, capsys.readouterr().err
    assert json.loads((tmp_path / "by_file" / "config.json").read_text())["train"]["shield"] is True
    assert main(["train", *short, "--no-shield", "--out", str(tmp_path / "bare")]) == 0, capsys.readouterr().err
    assert json.loads((tmp_path / "bare" / "config.json").read_text())["train"]["shield"] is False
