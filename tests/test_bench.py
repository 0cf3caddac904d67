"""The benchmarks: interleaved medians, the batched rows and their ratios, peers, stages, memory, the CLI.

Tests that step ``weldcell.vector_env`` or read the cells' stage timers need
the batched core (``weldcell.vector_env``, ``cells.time_stages``/``stage_seconds``).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from weldcell.benchmarks import common, env, peers, profile
from weldcell.benchmarks.common import Case, Result
from weldcell.benchmarks.env import BenchConfig
from weldcell.errors import OptionError

ROOT = Path(__file__).resolve().parent.parent
QUICK = {"seconds": 0.02, "rounds": 1}


class FakeClock:
    """A clock that only the fake envs move: each of their steps takes exactly its ``step_s``."""

    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def _spinner(clock: FakeClock, step_s: float, batch: int | None = None) -> Case:
    """A fake env whose step takes ``step_s`` seconds on ``clock``."""

    def run(n: int) -> None:
        clock.now_s += n * step_s

    return Case(f"spin {step_s} B={batch}", run, "weldcell", batch=batch)


# --- the machinery -----------------------------------------------------------------


def test_measure_gives_one_median_per_case_from_every_round(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(common, "clock", clock)
    fast, slow = _spinner(clock, 50e-6), _spinner(clock, 100e-6)
    seen = []
    results = common.measure([fast, slow], seconds=0.05, rounds=3, progress=seen.append)
    assert [r.name for r in results] == [fast.name, slow.name]
    assert all(len(r.samples) == 3 for r in results) and len(seen) == 6
    # Cases alternate within each round (rotated order), not all rounds of one case, then the next.
    assert [line.split(": ")[1] for line in seen[:2]] == [fast.name, slow.name]
    assert [line.split(": ")[1] for line in seen[2:4]] == [slow.name, fast.name]
    # A step twice as long is measured at half the rate.
    assert results[0].steps_per_s == pytest.approx(1 / 50e-6) and results[1].steps_per_s == pytest.approx(1 / 100e-6)
    assert results[0].spread == pytest.approx(0.0)


def test_a_batched_case_counts_every_cell_it_steps(monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr(common, "clock", clock)
    one, four = common.measure([_spinner(clock, 100e-6), _spinner(clock, 100e-6, batch=4)], seconds=0.05, rounds=1)
    assert four.batch == 4 and one.batch is None
    assert four.steps_per_s == pytest.approx(4 * one.steps_per_s)


@pytest.mark.parametrize(
    "config",
    [
        BenchConfig(seconds=0), BenchConfig(rounds=0), BenchConfig(batch_sizes=(16, 0)),
        BenchConfig(rollout_threads=0), BenchConfig(torch_threads=0),
    ],
)
def test_bad_options_are_rejected(config):
    with pytest.raises(OptionError):
        config.check()


def test_batch_sizes_parse_from_the_command_line():
    assert env.parse_batch_sizes("1,16,64,256") == (1, 16, 64, 256)
    assert env.parse_batch_sizes("") == ()
    with pytest.raises(OptionError, match="--batch-sizes 1,x"):
        env.parse_batch_sizes("1,x")


# --- ratios and the table ------------------------------------------------------------


def _results(vmas: bool = True) -> list[Result]:
    rows = [
        Result(env.DM_ENV, "weldcell", 10_000),
        Result(env.PETTINGZOO, "weldcell", 9_000),
        Result(env.mj_step_name(10), "limit", 40_000),
        Result(peers.POINT_MASS, "peer", 20_000),
        Result(peers.MPE2_SPREAD, "peer", 3_000),
    ]
    for b, vector, limit in ((16, 20_000, 40_000), (64, 32_000, 50_000), (256, 40_000, 60_000)):
        rows += [Result(env.vector_name(b), "batched", vector, batch=b), Result(env.rollout_name(b, 2), "limit", limit, batch=b)]
        if vmas:
            rows += [Result(peers.vmas_name(b), "peer", 4 * vector, batch=b), Result(peers.vmas_name(b, 10), "peer", vector, batch=b)]
    return rows


def test_ratios_compare_each_row_with_its_own_references():
    rel = env.ratios(_results())
    assert rel[env.DM_ENV] == {"limit": 0.25, "peer": 0.5}
    assert rel[env.PETTINGZOO] == {"limit": 0.225, "peer": 3.0}
    # The batched row at B: its own B's rollout limit, the single dm_env, VMAS at the same B.
    assert rel[env.vector_name(64)] == {"limit": 0.64, "dm_env": 3.2, "peer": 0.25, "peer substepped": 1.0}
    assert rel[env.vector_name(16)]["limit"] == 0.5


def test_table_has_the_batched_rows_the_ratio_columns_and_the_verdicts():
    table = env.format_table(_results())
    lines = table.splitlines()
    for column in ("vs physics limit", "vs dm_env", "vs peer (target)"):
        assert column in lines[0]
    row = {line.split("  ")[0]: line for line in lines[2:]}
    assert "0.50x (>= 1x: MISSED)" in row[env.DM_ENV] and "0.25x" in row[env.DM_ENV] and "10,000" in row[env.DM_ENV]
    assert "3.00x (>= 3x: ok)" in row[env.PETTINGZOO]
    for b in (16, 64, 256):
        assert env.vector_name(b) in row and env.rollout_name(b, 2) in row and peers.vmas_name(b, 10) in row
    b64 = row[env.vector_name(64)]
    assert "0.64x (>= 0.6x: ok)" in b64 and "3.20x (>= 3x: ok)" in b64
    assert "0.25x VMAS, 1.00x VMAS 10 substeps" in b64
    assert "(>=" not in row[env.vector_name(16)]  # the targets are at B=64
    assert env.scaling_line(_results()) == "per cell, B=256 runs at 1.25x the steps/s of B=64 (target >= 1x: ok)"
    assert "VMAS not measured" in env.format_table(_results(vmas=False))
    markdown = env.format_table(_results(), markdown=True).splitlines()
    assert markdown[0].startswith("| case |") and markdown[1].startswith("|---|")
    assert len(markdown) == 2 + len(_results())


# --- peers -------------------------------------------------------------------------


def test_a_missing_peer_says_so_in_one_line(monkeypatch):
    monkeypatch.setitem(sys.modules, "mpe2", None)  # makes `import mpe2` raise ModuleNotFoundError
    monkeypatch.setitem(sys.modules, "vmas", None)
    for message in (peers.mpe_case(seed=0), peers.vmas_case(4, seed=0), peers.vmas_case(4, seed=0, substeps=10)):
        assert isinstance(message, str) and "\n" not in message
        assert "is not installed; pip install -e '.[bench]'" in message
    assert peers.vmas_case(4, 0) == peers.vmas_case(64, 0)  # one line for every batch size


class _BrokenVmas:
    """An import hook under which ``import vmas`` fails as a broken install would."""

    @staticmethod
    def find_spec(name, path=None, target=None):
        if name == "vmas":
            raise ImportError("libGL.so.1: cannot open shared object file")
        return None


def test_a_broken_peer_says_which_version_failed_and_why(monkeypatch):
    for name in [m for m in sys.modules if m == "vmas" or m.startswith("vmas.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(sys, "meta_path", [_BrokenVmas, *sys.meta_path])
    message = peers.vmas_case(4, seed=0)
    assert isinstance(message, str)
    assert "failed to import: ImportError: libGL.so.1: cannot open shared object file" in message
    assert "not installed" not in message


def test_vmas_peer_steps_its_batch_with_one_and_ten_substeps():
    plain, substepped = peers.vmas_case(4, seed=0), peers.vmas_case(4, seed=0, substeps=10)
    for case in (plain, substepped):
        assert not isinstance(case, str), case  # the bench extra installs vmas
        assert case.batch == 4 and case.kind == "peer"
        case.run(3)
    assert "1 substep(s)" in plain.note and "10 substep(s)" in substepped.note
    assert substepped.name == "VMAS simple_spread (B=4, 10 substeps)"


# --- the physics limit -----------------------------------------------------------


def test_rollout_limit_steps_every_cell_past_an_episode_end():
    case = env.rollout_case("paper", num_envs=3, seed=0, substeps=10, threads=2)
    try:
        assert case.kind == "limit" and case.batch == 3 and case.name == "mujoco.rollout (B=3, 2 threads) (limit)"
        case.run(env.EPISODE_STEPS + 5)  # through the reset to the start state
        (result,) = common.measure([case], seconds=0.02, rounds=1)
        assert result.steps_per_s > 100
    finally:
        case.close()


def test_env_bench_runs_the_single_and_batched_cases():
    results, skipped = env.run_env_bench(BenchConfig(peers=False, batch_sizes=(2,), **QUICK))
    assert skipped == []
    names = [r.name for r in results]
    assert names == [env.DM_ENV, env.PETTINGZOO, env.mj_step_name(10), env.vector_name(2), env.rollout_name(2, 2)]
    for r in results:
        assert r.steps_per_s > 100
    single_limit = next(r for r in results if r.kind == "limit" and r.batch is None)
    batched_limit = next(r for r in results if r.kind == "limit" and r.batch == 2)
    # No env step can beat the physics it runs.
    assert results[0].steps_per_s < 1.5 * single_limit.steps_per_s
    assert results[3].steps_per_s < 1.5 * batched_limit.steps_per_s


# --- profiles ----------------------------------------------------------------------


def test_profile_attributes_time_to_weldcell_functions():
    plain_us, rows = profile.profile_env("dm_env", steps=300)
    assert plain_us > 0
    ours = [r for r in rows if r.function.startswith("weldcell/")]
    assert ours and all(0 <= r.self_us <= r.total_us + 1e-6 for r in rows)
    text = profile.format_profile(plain_us, rows, top=5, only_weldcell=True, sort="total")
    assert all(line.split()[-1].startswith("weldcell/") for line in text.splitlines()[2:])
    with pytest.raises(OptionError, match="target"):
        profile.profile_env("gym")


@pytest.mark.parametrize(("target", "num_envs"), [("dm_env", 1), ("vector", 4)])
def test_stage_breakdown_reads_the_cells_timers_and_the_stages_add_up_to_the_step(target, num_envs):
    b = profile.stage_breakdown(target, steps=400, num_envs=num_envs)
    assert b.num_envs == num_envs and b.steps == 400 // num_envs
    assert b.plain_us > 0 and b.timed_us > 0
    assert "physics" in b.stage_us and all(us >= 0 for us in b.stage_us.values())
    staged = sum(b.stage_us.values())
    # The stages cover most of the step and never more than all of it.
    assert 0.5 * b.timed_us <= staged <= 1.02 * b.timed_us
    assert staged + b.outside_us == pytest.approx(b.timed_us, rel=0.02)
    text = profile.format_stages(b)
    assert "physics" in text and "outside the stages" in text and "%" in text


def test_stage_breakdown_needs_an_env_with_cells():
    with pytest.raises(OptionError, match="--target pettingzoo"):
        profile.stage_breakdown("pettingzoo", steps=10)


# --- memory, planner, learner ---------------------------------------------------------


def test_memory_check_reads_rss_at_the_start_and_the_end():
    from weldcell.benchmarks import memory

    assert memory.rss_bytes() > 1 << 20
    report = memory.memory_check(num_envs=2, control_steps=40, readings=2)
    assert [steps for steps, _ in report.readings] == [0, 20, 40]
    assert all(rss > 0 for _, rss in report.readings)
    text = memory.format_memory(report)
    assert "RSS at the start" in text and "at the end" in text and "growth" in text
    with pytest.raises(OptionError, match="--steps"):
        memory.memory_check(num_envs=4, control_steps=3)


def test_planner_bench_measures_a_small_size():
    from weldcell.benchmarks.planner import markdown_table, planning_benchmark

    (result,) = planning_benchmark(sizes=((2, 2, 1),), seeds=1)
    assert result.exact_ms > 0 and result.heuristic_gap >= -1e-9 and result.completion in (0.0, 1.0)
    assert markdown_table([result]).splitlines()[2].startswith("| 2 x 2 (1) |")


def test_learner_bench_times_updates():
    from agents.config import get_preset
    from agents.bench import update_throughput

    assert update_throughput(get_preset("fast"), n_agents=3, obs_dim=20, seconds=0.05) > 0


def test_update_flops_by_hand():
    import dataclasses

    from agents.config import FAST, MATD3
    from agents.flops import update_flops

    cfg = dataclasses.replace(FAST, actor_hidden=(4,), critic_hidden=(5,), batch_size=1)
    # 2 robots, obs 3, act 2. Actor 3-4-2: 20 multiply-adds per sample (12 in its first layer);
    # critic 10-5-1: 55 (50 in its first layer).
    # Critic step: target actions 2*20, target critics 2*55, critics forward 2*55, backward 2*(55 + 5).
    # Actor step: 2 * (actors 20 + critic 55 + critic input gradient 5 + first-layer action columns 2*2*5
    #             + actor weight gradients 20 + input gradients 8) = 256.
    assert update_flops(cfg, n_agents=2, obs_dim=3, act_dim=2) == 2.0 * (40 + 110 + 230 + 256)
    # MATD3: two critic heads, the actor step every second update.
    twin = dataclasses.replace(MATD3, actor_hidden=(4,), critic_hidden=(5,), batch_size=1)
    assert update_flops(twin, n_agents=2, obs_dim=3, act_dim=2) == 2.0 * (40 + 220 + 460 + 256 / 2)


def test_update_floor_rows_measure_a_ratio_above_one():
    from agents.bench import update_floor_rows
    from agents.config import get_preset

    (row,) = update_floor_rows(get_preset("fast"), n_agents=3, obs_dim=20, seconds=0.05, batch_sizes=(64,), rounds=3)
    # Elementwise work, Adam and sampling come on top of the products: never below the floor, in any round.
    low, high = row["floor_ratio_range"]
    assert row["batch"] == 64 and 1.0 < low <= row["floor_ratio"] <= high and row["gflop"] > 0


def test_benchmarks_never_import_agents():
    modules = ", ".join(f"weldcell.benchmarks.{m}" for m in ("common", "env", "peers", "profile", "memory", "render", "planner"))
    code = f"import sys, {modules}, weldcell.cli.bench; print([m for m in sys.modules if m.split('.')[0] == 'agents'])"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


# --- the command --------------------------------------------------------------------


def test_cli_bench_env_prints_the_whole_table(capsys):
    from weldcell.cli import main

    assert main(["bench", "env", "--seconds", "0.02", "--rounds", "1", "--quiet", "--batch-sizes", "2"]) == 0
    out = capsys.readouterr().out
    for name in ("weldcell dm_env", "weldcell PettingZoo", "mujoco.mj_step(nstep=10)", "dm_control point_mass/easy",
                 env.vector_name(2), env.rollout_name(2, 2)):
        assert name in out
    assert "MPE2 simple_spread" in out  # a row when mpe2 is installed, the skip line otherwise
    assert "VMAS simple_spread" in out  # likewise for vmas
    assert "load average" in out and "versions: mujoco" in out


def test_cli_bench_memory_and_profile_of_the_batched_env(capsys):
    from weldcell.cli import main

    assert main(["bench", "memory", "--num-envs", "2", "--steps", "20", "--readings", "1", "--quiet"]) == 0
    assert main(["bench", "profile", "--target", "vector", "--num-envs", "2", "--steps", "40", "--top", "3"]) == 0
    out = capsys.readouterr().out
    assert "RSS at the start" in out and "per batch step of B=2" in out and "Functions (cProfile)" in out


def test_cli_rejects_bad_batch_sizes(capsys):
    from weldcell.cli import main

    with pytest.raises(SystemExit) as exited:
        main(["bench", "env", "--batch-sizes", "0,4"])
    assert exited.value.code == 2
    assert "argument --batch-sizes: '0,4': give whole numbers of at least 1" in capsys.readouterr().err


def test_script_wrapper_passes_its_arguments():
    result = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "bench_env.py"), "--seconds", "0"],
        capture_output=True, text=True, timeout=120,
    )
    assert result.returncode == 2 and "--seconds 0" in result.stderr


def test_pre_drawn_batched_actions_fill_the_single_action_space():
    class Batch:
        num_envs = 3

        class single_action_space:  # noqa: N801  (stands in for a gymnasium Box)
            low, high, shape, dtype = -np.ones((2, 2)), np.ones((2, 2)), (2, 2), np.float32

    actions = common.vector_actions(Batch, seed=0)
    assert actions.shape == (common.ACTION_POOL, 3, 2, 2) and actions.dtype == np.float32
    assert actions.min() >= -1 and actions.max() <= 1 and actions.std() > 0.5


def test_cli_bench_learner_prints_each_batch_against_its_floor(capsys):
    from weldcell.cli import main

    assert main(["bench", "learner", "--seconds", "0.05", "--rounds", "2", "--torch-threads", "1", "--episodes", "0"]) == 0
    out = capsys.readouterr().out
    assert "medians of 2 rounds" in out
    rows = [line.split() for line in out.splitlines() if line.split()[:1] == ["1"]]
    assert [row[1] for row in rows] == ["128", "256", "1024"]
    assert all(row[5].endswith("x") and float(row[5][:-1]) > 1.0 for row in rows)  # never below the floor


def test_cli_bench_learner_rejects_zero_rounds(capsys):
    from weldcell.cli import main

    assert main(["bench", "learner", "--rounds", "0"]) == 2
    assert "--rounds at least 1" in capsys.readouterr().err
