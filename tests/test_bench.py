"""The benchmark harness: interleaved medians, ratios and verdicts, the real cases, the CLI."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from weldcell import bench
from weldcell.bench import BenchConfig, Case, Result
from weldcell.errors import OptionError

ROOT = Path(__file__).resolve().parent.parent


def _spinner(step_s: float) -> Case:
    """A fake env whose step busy-waits ``step_s`` seconds."""

    def run(n: int) -> None:
        for _ in range(n):
            end = time.perf_counter() + step_s
            while time.perf_counter() < end:
                pass

    return Case(f"spin {step_s}", run, "weldcell")


def test_measure_gives_one_median_per_case_from_every_round():
    fast, slow = _spinner(50e-6), _spinner(100e-6)
    seen = []
    results = bench.measure([fast, slow], seconds=0.05, rounds=3, progress=seen.append)
    assert [r.name for r in results] == [fast.name, slow.name]
    assert all(len(r.samples) == 3 for r in results) and len(seen) == 6
    # Cases alternate within each round (rotated order), not all rounds of one case, then the next.
    assert [line.split(": ")[1] for line in seen[:2]] == [fast.name, slow.name]
    assert [line.split(": ")[1] for line in seen[2:4]] == [slow.name, fast.name]
    # A step twice as long is measured at about half the rate, even on a shared machine.
    ratio = results[1].steps_per_s / results[0].steps_per_s
    assert 0.3 < ratio < 0.75
    assert results[0].steps_per_s < 1 / 50e-6


def _results(dm: float, pz: float, limit: float, pm: float | None, mpe: float | None) -> list[Result]:
    rows = [
        Result("weldcell dm_env (weldcell.load)", "weldcell", dm),
        Result("weldcell PettingZoo (parallel_env)", "weldcell", pz),
        Result("mujoco.mj_step(nstep=10) (limit)", "limit", limit),
    ]
    if pm is not None:
        rows.append(Result("dm_control point_mass/easy", "peer", pm))
    if mpe is not None:
        rows.append(Result("MPE2 simple_spread (N=3, continuous)", "peer", mpe))
    return rows


def test_ratios_to_the_limit_and_the_peers():
    rel = bench.ratios(_results(dm=10_000, pz=9_000, limit=40_000, pm=20_000, mpe=3_000))
    assert rel["weldcell dm_env (weldcell.load)"] == {"limit": 0.25, "peer": 0.5}
    assert rel["weldcell PettingZoo (parallel_env)"] == {"limit": 0.225, "peer": 3.0}


def test_table_states_each_target_verdict():
    table = bench.format_table(_results(dm=10_000, pz=9_000, limit=40_000, pm=20_000, mpe=3_000))
    dm_line = next(line for line in table.splitlines() if line.startswith("weldcell dm_env"))
    pz_line = next(line for line in table.splitlines() if line.startswith("weldcell PettingZoo"))
    assert "0.50x (>= 1x: MISSED)" in dm_line and "0.25x" in dm_line and "10,000" in dm_line
    assert "3.00x (>= 3x: ok)" in pz_line
    no_mpe = bench.format_table(_results(dm=10_000, pz=9_000, limit=40_000, pm=20_000, mpe=None))
    assert "peer not measured" in no_mpe
    markdown = bench.format_table(_results(1, 1, 1, 1, 1), markdown=True).splitlines()
    assert markdown[0].startswith("| case |") and markdown[1].startswith("|---|")
    assert len(markdown) == 2 + 5


def test_missing_mpe2_is_skipped_with_a_message(monkeypatch):
    monkeypatch.setitem(sys.modules, "mpe2", None)  # makes `import mpe2` raise ImportError
    message = bench.mpe_case(seed=0)
    assert isinstance(message, str) and "mpe2 is not installed" in message and "weldcell[bench]" in message


@pytest.mark.parametrize(("seconds", "rounds"), [(0, 3), (1, 0)])
def test_bad_options_are_rejected(seconds, rounds):
    with pytest.raises(OptionError):
        BenchConfig(seconds=seconds, rounds=rounds).check()


def test_env_bench_runs_the_real_cases():
    results, skipped = bench.run_env_bench(BenchConfig(seconds=0.05, rounds=1, peers=False))
    assert skipped == []
    by_kind = {r.kind for r in results}
    assert by_kind == {"weldcell", "limit"} and len(results) == 3
    limit = next(r for r in results if r.kind == "limit")
    assert "nstep=10" in limit.name  # 0.1 s control step / 0.01 s physics step in paper.xml
    for r in results:
        assert r.steps_per_s > 100
    # No env step can beat the physics it runs.
    assert all(r.steps_per_s < 1.5 * limit.steps_per_s for r in results if r.kind == "weldcell")


def test_profile_attributes_time_to_weldcell_functions():
    plain_us, rows = bench.profile_env("dm_env", steps=300)
    assert plain_us > 0
    names = [r.function for r in rows]
    assert any(n.startswith("weldcell/task.py") and "(after_step)" in n for n in names)
    after_step = next(r for r in rows if "(after_step)" in r.function)
    assert after_step.calls_per_step == pytest.approx(1.0, abs=0.01)
    assert 0 < after_step.self_us <= after_step.total_us
    text = bench.format_profile(plain_us, rows, top=5, only_weldcell=True, sort="total")
    assert all(line.split()[-1].startswith("weldcell/") for line in text.splitlines()[2:])
    with pytest.raises(OptionError, match="target"):
        bench.profile_env("gym")


def test_cli_bench_env_prints_the_whole_table(capsys):
    from weldcell.cli import main

    assert main(["bench", "env", "--seconds", "0.05", "--rounds", "1", "--quiet"]) == 0
    out = capsys.readouterr().out
    for name in ("weldcell dm_env", "weldcell PettingZoo", "mujoco.mj_step(nstep=10)", "dm_control point_mass/easy"):
        assert name in out
    assert "MPE2 simple_spread" in out  # a row when mpe2 is installed, the skip message otherwise
    assert "load average" in out


def test_script_wrapper_passes_its_arguments():
    result = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "bench_env.py"), "--seconds", "0"],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 2 and "--seconds 0" in result.stderr


def test_stage_breakdown_builds_the_call_tree_and_restores_everything():
    import mujoco

    from weldcell import rewards, welding

    originals = (mujoco.mj_step, welding.capture, rewards.distance_reward)
    plain_us, timed_us, overhead_us, rows = bench.stage_breakdown("pettingzoo", steps=200)
    by_label = {r.label: r for r in rows}
    assert rows[0].label == "ParallelEnv.step" and rows[0].depth == 0
    assert by_label["Environment.step"].depth == 1
    physics, mj_step = by_label["physics.step"], by_label["mujoco.mj_step"]
    assert mj_step.depth == physics.depth + 1
    assert rows.index(physics) < rows.index(mj_step)
    # Inclusive time covers the children; self time is what is left.
    assert physics.total_us >= mj_step.total_us + physics.self_us - 1e-6
    assert mj_step.calls_per_step >= 1.0
    assert plain_us > 0 and timed_us > 0 and 0 <= overhead_us < 20
    assert (mujoco.mj_step, welding.capture, rewards.distance_reward) == originals
    assert "physics.step" in bench.format_stages(plain_us, timed_us, overhead_us, rows)
