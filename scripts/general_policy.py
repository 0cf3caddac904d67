#!/usr/bin/env python
"""Issue 11's measurements of a size-free policy (default: the shipped ``general``).

    python scripts/general_policy.py [--checkpoint C] [--part zero-shot|finetune|all] [--out DIR] [--docs FILE]

``zero-shot``: the policy, never trained on these cells, against the planner's tracker on the same episodes
(deterministic, ±0.05 m start jitter, as the learner's solved rule judges):

- ``paper`` and ``paper_b``, 100 episodes each (start seeds 0..99);
- generated layouts of the held-out split (``weldcell.generator.TEST_LAYOUT_SEEDS``), one episode per
  layout, ``--layouts`` of them (layout seeds 10000..) in each bucket 2x4x1, 3x4x2, 4x6x3 (robots x arcs x
  obstacles), and 6x12x4, beyond the training range (its planner is not run: ``--planner-max-arcs``).

``finetune``: a new cell (``random:3,5,2`` from held-out layout seed 777 written to XML), trained from the
policy (``--init``: the ``finetune`` preset, a 2-minute budget) and from scratch (the default preset, 10
minutes), every evaluation's policy kept and judged afterwards by the solved rule: time to solve of each.

The policy acts through the clearance shield (weldcell/shield.py) as ``weldcell evaluate`` would run it (on for
the shipped ``general``); ``--no-shield`` judges the actors alone.

Writes ``OUT/general.json`` and a markdown table (``OUT/general.md``, or ``--docs``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

BUCKETS = ((2, 4, 1), (3, 4, 2), (4, 6, 3), (6, 12, 4))
"""Zero-shot layout buckets: the issue's three inside the training range, and one beyond it."""
FIRST_LAYOUT_SEED = 10_000
WEIGHTS = "equal"
"""The weights of eq. (2) everything here is judged with: the paper's equal set, as the general policy trained."""
FINETUNE_CELL = (3, 5, 2, 777)
"""The fine-tuning cell: robots, arcs, obstacles and its held-out layout seed."""


def _row(name: str, metrics: dict, planner: dict | None) -> dict:
    makespan = metrics["makespan_steps_mean"]
    reference = None if planner is None else planner["makespan_steps_mean"]
    return {
        "cell": name, "episodes": metrics["episodes"], "completion": metrics["completion_rate"],
        "obstacle_free": metrics["obstacle_free_rate"], "robot_contact": metrics["robot_collision_rate"],
        "makespan": makespan, "planner_makespan": reference,
        "planner_completion": None if planner is None else planner["completion_rate"],
        "makespan_ratio": None if makespan is None or not reference else makespan / reference,
    }


def zero_shot(policy, layouts: int, planner_max_arcs: int, log=print) -> list[dict]:
    from agents.study import JUDGE_START_JITTER_M, judge_env
    from weldcell.evaluation import evaluate
    from weldcell.policies import make_policy

    rows = []
    for scene in ("paper", "paper_b"):
        env = judge_env(scene, WEIGHTS)
        t0 = time.perf_counter()
        mine = evaluate(env, policy, 100, seed=0).metrics
        planner = evaluate(env, make_policy("planner"), 100, seed=0).metrics
        rows.append(_row(scene, mine, planner))
        log(f"{scene}: {rows[-1]} ({time.perf_counter() - t0:.0f} s)")
    seeds = list(range(FIRST_LAYOUT_SEED, FIRST_LAYOUT_SEED + layouts))
    for n, m, k in BUCKETS:
        import weldcell

        env = weldcell.vector_env(f"random:{n},{m},{k}", num_envs=25, autoreset_mode="disabled", start_jitter_m=JUDGE_START_JITTER_M)
        t0 = time.perf_counter()
        mine = evaluate(env, policy, layouts, seed=0, layout_seeds=seeds).metrics
        planner = evaluate(env, make_policy("planner"), layouts, seed=0, layout_seeds=seeds).metrics if m <= planner_max_arcs else None
        rows.append(_row(f"{n}x{m}x{k}", mine, planner))
        log(f"{n}x{m}x{k}: {rows[-1]} ({time.perf_counter() - t0:.0f} s)")
    return rows


def finetune(checkpoint: str, out: Path, log=print) -> list[dict]:
    """Time to solve a new cell from the policy and from scratch (each training in its own process)."""
    from agents.study import greedy_makespan, solve_time
    from weldcell.generator import generate_scene, write_scene

    n, m, k, seed = FINETUNE_CELL
    scene = write_scene(generate_scene(n, m, k, seed), out / f"finetune_{n}x{m}x{k}_seed{seed}.xml")
    greedy = greedy_makespan(scene, WEIGHTS)
    rows = []
    for name, flags in (("from the general policy", ["--init", checkpoint, "--max-minutes", "2"]),
                        ("from scratch (matd3)", ["--max-minutes", "10"])):
        run = out / ("finetune_init" if "--init" in flags else "finetune_scratch")
        if not (run / "config.json").exists():
            cmd = [sys.executable, "-m", "weldcell", "train", "--scene", str(scene), "--keep-policies", "--eval-every-episodes", "5",
                   "--out", str(run), "--no-progress", *flags]
            log(" ".join(cmd))
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        trace = solve_time(run, scene, WEIGHTS, greedy)
        first = trace.first_solved
        rows.append({"start": name, "time_to_solve_s": None if first is None else first.wall_s,
                     "episode": None if first is None else first.episode, "greedy_makespan": greedy})
        log(f"{name}: {rows[-1]}")
    return rows


def markdown(zero: list[dict], tuned: list[dict], source: str) -> str:
    def pct(x):
        return "-" if x is None else f"{100 * x:.0f} %"

    def num(x, fmt="{:.1f}"):
        return "-" if x is None else fmt.format(x)

    lines = [f"Zero-shot, `{source}` (deterministic, ±0.05 m start jitter; generated cells: held-out layout seeds "
             f"{FIRST_LAYOUT_SEED}.., one episode each):", "",
             "| cell | episodes | completion | obstacle-free | robot contact | makespan | planner makespan | makespan / planner |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in zero:
        lines.append(f"| {r['cell']} | {r['episodes']} | {pct(r['completion'])} | {pct(r['obstacle_free'])} | {pct(r['robot_contact'])} | "
                     f"{num(r['makespan'])} | {num(r['planner_makespan'])} | {num(r['makespan_ratio'], '{:.2f}')} |")
    if tuned:
        lines += ["", "Fine-tuning a new cell (random 3x5x2, held-out layout seed 777), every kept policy judged over 100 episodes:", "",
                  "| start | time to solve | episode |", "|---|---:|---:|"]
        for r in tuned:
            lines.append(f"| {r['start']} | {num(r['time_to_solve_s'], '{:.0f} s')} | {num(r['episode'], '{:d}')} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default="general", help="a checkpoint or run folder, or general (the shipped policy)")
    parser.add_argument("--part", choices=("zero-shot", "finetune", "all"), default="zero-shot")
    parser.add_argument("--layouts", type=int, default=200, help="held-out layouts per bucket (default: 200)")
    parser.add_argument("--planner-max-arcs", type=int, default=8, help="run the planner's tracker only on cells of at most this many arcs")
    parser.add_argument("--out", type=Path, default=Path("runs/general_eval"))
    parser.add_argument("--docs", type=Path, default=None, help="write the markdown table here too")
    parser.add_argument("--shield", action=argparse.BooleanOptionalAction, default=None,
                        help="act through the clearance shield (weldcell/shield.py); default: as weldcell evaluate does, on for the "
                        "shipped general policy and for checkpoints trained with it")
    args = parser.parse_args(argv)

    from agents.policy import load_policy
    from agents.shipped import acts_shielded, checkpoint_path
    from weldcell.shield import ShieldedPolicy

    checkpoint = str(checkpoint_path(args.checkpoint))
    shield = True if args.shield is None and acts_shielded(args.checkpoint) else args.shield  # None: as the run trained
    policy = load_policy(checkpoint, device="cpu", shield=shield)
    args.out.mkdir(parents=True, exist_ok=True)
    zero = zero_shot(policy, args.layouts, args.planner_max_arcs) if args.part in ("zero-shot", "all") else []
    tuned = finetune(checkpoint, args.out) if args.part in ("finetune", "all") else []
    shielded = isinstance(policy, ShieldedPolicy)
    (args.out / "general.json").write_text(json.dumps({"checkpoint": checkpoint, "shield": shielded, "zero_shot": zero, "finetune": tuned},
                                                      indent=2) + "\n")
    table = markdown(zero, tuned, args.checkpoint + (" through the clearance shield" if shielded else ""))
    for path in filter(None, (args.out / "general.md", args.docs)):
        path.write_text(table)
    print(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
