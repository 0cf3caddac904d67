"""Every user error of the CLI is one line on stderr and exit status 2, without a traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from conftest import TWO_ARCS, TWO_ROBOTS, cell_xml


def cli(capsys, *args: str) -> tuple[int, str, str]:
    """``weldcell ARGS`` in this process: (exit status, stdout, stderr); argparse's exit is caught."""
    from weldcell.cli import main

    try:
        code = main(list(args))
    except SystemExit as exc:
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def assert_one_line(code: int, err: str, *needles: str) -> None:
    assert code == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert err.startswith("weldcell"), err
    assert "np.float64" not in err, err
    for needle in needles:
        assert needle in err, (needle, err)


@pytest.fixture
def scene(write_scene) -> str:
    return str(write_scene(cell_xml(TWO_ROBOTS, TWO_ARCS)))


@pytest.mark.parametrize(
    "flags, needles",
    [
        (["--seed", "-1"], ["--seed", "0..4294967295"]),
        (["--seed", "1180591620717411303424"], ["--seed", "out of range"]),
        (["--reward-scale", "nan"], ["--reward-scale", "finite"]),
        (["--actor-lr", "inf"], ["--actor-lr", "finite"]),
        (["--critic-lr", "1e30"], ["--critic-lr", "1e+30", "(0, 1]"]),
        (["--noise-std-start", "inf"], ["--noise-std-start", "finite"]),
        (["--task-capture-radius-m", "nan"], ["--task-capture-radius-m", "finite"]),
        (["--reward-scale", "-1"], ["--reward-scale", "> 0"]),
        (["--weights", "1,1,-5"], ["--weights", "k3=-5", ">= 0"]),
        (["--weights", "1,nan,1"], ["--weights", "finite"]),
        (["--task-idle-motion-penalty", "-0.5"], ["--task-idle-motion-penalty", "-0.5", ">= 0"]),
        (["--algo", "sac"], ["--algo", "maddpg, matd3"]),
    ],
    ids=lambda v: " ".join(v) if isinstance(v, list) and v and v[0].startswith("--") else "",
)
def test_bad_train_values_are_refused_before_training(tmp_path, capsys, scene, flags, needles):
    code, _, err = cli(capsys, "train", "--scene", scene, "--out", str(tmp_path / "run"), "--no-progress", *flags)
    assert_one_line(code, err, *needles)
    assert not (tmp_path / "run").exists()  # refused before anything was written


def test_train_out_that_is_a_file_or_unwritable(tmp_path, capsys, scene):
    existing = tmp_path / "existing"
    existing.write_text("")
    for out in (existing, Path("/proc/x"), existing / "sub"):
        code, _, err = cli(capsys, "train", "--scene", scene, "--out", str(out), "--episodes", "1", "--no-progress")
        assert_one_line(code, err, "--out", str(out))


def test_resume_refusal_names_the_real_flags(tmp_path, capsys, scene):
    run = tmp_path / "run"
    tiny = ["--warmup-episodes", "1", "--batch-size", "16", "--actor-hidden", "16", "--critic-hidden", "16", "--eval-every-episodes", "0"]
    assert cli(capsys, "train", "--scene", scene, "--out", str(run), "--episodes", "1", "--no-progress", *tiny)[0] == 0
    code, _, err = cli(capsys, "train", "--out", str(run), "--resume", "--task-capture-radius-m", "0.1", "--weights", "1,1,1")
    assert_one_line(code, err, "--task-capture-radius-m", "--weights")
    assert " --capture-radius-m" not in err


def test_evaluate_out_that_cannot_be_written(tmp_path, capsys, scene):
    for out, needle in ((Path("/proc/x.json"), "/proc"), (tmp_path, "is a folder")):
        code, _, err = cli(capsys, "evaluate", "--policy", "greedy", "--scene", scene, "--episodes", "1", "--out", str(out), "--no-progress")
        assert_one_line(code, err, "--out", needle)
    code, _, err = cli(capsys, "evaluate", "--policy", "greedy", "--seed", "-3")
    assert_one_line(code, err, "--seed")


def test_scene_show_and_generate_outputs(tmp_path, capsys):
    code, _, err = cli(capsys, "scene", "show", "paper", "--out", "/proc/x.png")
    assert_one_line(code, err, "--out /proc/x.png")
    code, _, err = cli(capsys, "scene", "generate", "--out", str(tmp_path))
    assert_one_line(code, err, "is a folder")


def test_unknown_command_and_bad_choice_are_one_line(capsys):
    code, _, err = cli(capsys, "trian")
    assert_one_line(code, err, "invalid choice")
    code, _, err = cli(capsys, "train", "--preset", "slow")
    assert_one_line(code, err, "--preset")


def test_version(capsys):
    from importlib.metadata import version

    code, out, _ = cli(capsys, "--version")
    assert code == 0 and out.strip() == f"weldcell {version('weldcell')}"


def test_closed_pipe_is_quiet(tmp_path):
    # `weldcell scene check FILE | head -1`: the reader leaves early; no BrokenPipeError traceback.
    names = ["paper"] * 40
    proc = subprocess.Popen([sys.executable, "-m", "weldcell", "scene", "check", *names], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.readline()
    proc.stdout.close()  # as head does after one line
    _, err = proc.communicate(timeout=60)
    assert b"Traceback" not in err and b"BrokenPipe" not in err, err
    assert proc.returncode in (0, 141)


def test_huge_scene_plan_is_bounded_and_evaluate_skips_ratios(tmp_path, capsys, write_scene):
    # 14 arcs in a row: above the exact planner's 12, small enough to stay quick here.
    arcs = [(str(k), (-0.9 + 0.13 * k, 0.2), (-0.9 + 0.13 * k, 0.3)) for k in range(14)]
    path = str(write_scene(cell_xml(TWO_ROBOTS, arcs), "wide.xml"))
    code, _, err = cli(capsys, "plan", "--scene", path, "--max-arcs", "10")
    assert_one_line(code, err, "14 arcs", "--max-arcs 14")
    code, out, _ = cli(capsys, "evaluate", "--policy", "greedy", "--scene", path, "--episodes", "1", "--out", str(tmp_path / "e.json"), "--no-progress")
    assert code == 0 and "skipped in 1 of 1 episodes" in out and "--ratio-max-arcs" in out
