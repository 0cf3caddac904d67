#!/usr/bin/env python
"""Where a trained policy's path goes: metres per episode while approaching, welding and idle.

    python scripts/path_phases.py runs/paper/checkpoints/latest.pt [more.pt ...] [--scene paper] [--episodes 50]

Each robot-step is put in one phase by the state before the step:

- *approach*: the robot is free and some arc is still claimable (eq. 4's r_d pulls it to a start);
- *welding*: the robot rides its seam (the weld path is fixed by the arcs: their total length);
- *idle*: the robot is free and no arc is claimable any more (our reading of eq. 4 gives it 0 whatever it does).

It also counts the robot-steps in contact (exact test of eq. 5) in each phase. This is how we found
that idle robots coast (a third of the learned paths on ``paper``) and that some contacts happen while
idle (docs/results.md, "Paths"). Deterministic policy, ±0.05 m start jitter, start seeds 0..episodes-1.

With ``--orders`` it prints, per policy, who welded what (the commonest capture sequences, ``r0a2``:
robot 0 captured arc 2) and the mean step of each robot's first capture: a makespan above greedy's is
either another assignment or a slower approach to the same one (docs/results.md, "What we would try
next"). A scripted policy's name (``greedy``, ``planner``) may stand in for a checkpoint.
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

import numpy as np

PHASES = ("approach", "welding", "idle")


def phase_split(env, policy, seeds: list[int]) -> dict[str, np.ndarray]:
    """Per-episode means over ``PHASES``: {"path_m", "robot_contacts", "obstacle_contacts"}, each (3,).

    ``env``: a ``weldcell.vector_env`` with ``autoreset_mode="disabled"`` and one sub-env per seed
    (all episodes run side by side, so the phase of each step is read from the state before it).
    """
    from weldcell import welding
    from weldcell.rollout import run_episodes

    if env.num_envs != len(seeds):
        raise ValueError(f"give one sub-environment per seed: {env.num_envs} for {len(seeds)} seeds")
    sums = {k: np.zeros(len(PHASES)) for k in ("path_m", "robot_contacts", "obstacle_contacts")}
    before: dict[str, object] = {}

    def on_step(env, steps: np.ndarray) -> None:
        cells = env.cells
        if before:  # the step just taken, in the phases of the state before it
            ran = (steps >= 1)[:, None]
            moved = cells.path_length_m - before["path"]
            for p, mask in enumerate(before["masks"]):
                mask = mask & ran
                sums["path_m"][p] += moved[mask].sum()
                sums["robot_contacts"][p] += cells.robot_hit[mask].sum()
                sums["obstacle_contacts"][p] += cells.obstacle_hit[mask].sum()
        free = ~cells.is_welding
        claimable = welding.claimable(cells.state).any(axis=-1, keepdims=True)
        before["masks"] = (free & claimable, ~free, free & ~claimable)
        before["path"] = cells.path_length_m.copy()

    run_episodes(env, policy, seeds, on_step=on_step)
    return {k: v / len(seeds) for k, v in sums.items()}


def weld_orders(env, policy, seeds: list[int]) -> tuple[collections.Counter, np.ndarray]:
    """(sequences, first_capture): how often each capture sequence occurred (``"r0a0 r2a2 ..."``, in
    the order of the captures, ties by robot), and (n,) the mean step of each robot's first capture
    (NaN for a robot that never captured). ``env`` as for :func:`phase_split`."""
    from weldcell.rollout import run_episodes

    if env.num_envs != len(seeds):
        raise ValueError(f"give one sub-environment per seed: {env.num_envs} for {len(seeds)} seeds")
    captures: list[list[tuple[int, int, int]]] = [[] for _ in seeds]  # per episode (step, robot, arc)

    def on_step(env, steps: np.ndarray) -> None:
        cells = env.cells
        for b, robot in zip(*np.nonzero((cells.captured_arc >= 0) & (steps >= 1)[:, None])):
            captures[b].append((int(steps[b]), int(robot), int(cells.captured_arc[b, robot])))

    run_episodes(env, policy, seeds, on_step=on_step)
    sequences = collections.Counter(" ".join(f"r{r}a{a}" for _, r, a in sorted(c)) for c in captures)
    first = np.full((len(seeds), env.n_robots), np.nan)  # (episode, robot) step of the first capture
    for e, episode in enumerate(captures):
        for step, robot, _ in episode:
            first[e, robot] = np.fmin(first[e, robot], step)  # fmin skips the NaN of "none yet"
    captured = np.isfinite(first).sum(axis=0)
    return sequences, np.where(captured > 0, np.nansum(first, axis=0) / np.maximum(captured, 1), np.nan)


def _policy(name: str):
    """A checkpoint file (``.pt`` or an existing path), else a scripted policy by name (its error lists them)."""
    if name.endswith(".pt") or Path(name).exists():
        from agents.policy import load_policy

        return load_policy(name, device="cpu")
    from weldcell.policies import make_policy

    return make_policy(name)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", help="checkpoint files (best.pt, latest.pt, kept policies), or a scripted policy: greedy, planner")
    parser.add_argument("--scene", default="paper", help="scene the policy was trained on (default: %(default)s)")
    parser.add_argument("--episodes", type=int, default=50, help="episodes, side by side (default: %(default)s)")
    parser.add_argument("--orders", action="store_true", help="print who welded what and each robot's first capture step instead")
    args = parser.parse_args(argv)
    import torch

    import weldcell

    torch.set_num_threads(1)
    if not args.orders:
        print("checkpoint  |  path m/episode: approach welding idle total  |  contact robot-steps/episode (robot; obstacle) by phase")
    for path in args.checkpoints:
        env = weldcell.vector_env(args.scene, num_envs=args.episodes, autoreset_mode="disabled", threads=1, start_jitter_m=0.05)
        seeds = list(range(args.episodes))
        if args.orders:
            sequences, first = weld_orders(env, _policy(path), seeds)
            env.close()
            print(f"{path}  |  first capture step per robot: {' '.join(f'{x:.1f}' for x in first)}")
            for sequence, count in sequences.most_common(3):
                print(f"    {count:3d}/{len(seeds)}  {sequence}")
            continue
        split = phase_split(env, _policy(path), seeds)
        env.close()
        p, r, o = split["path_m"], split["robot_contacts"], split["obstacle_contacts"]
        print(f"{path}  |  {p[0]:.2f} {p[1]:.2f} {p[2]:.2f} {p.sum():.2f}  |  "
              f"robot {' '.join(f'{x:.2f}' for x in r)}; obstacle {' '.join(f'{x:.2f}' for x in o)}")
    return 0


if __name__ == "__main__":
    from weldcell.errors import WeldcellError

    try:
        sys.exit(main())
    except WeldcellError as exc:  # a bad checkpoint or policy name: its message, no traceback
        sys.exit(f"path_phases.py: {exc}")
