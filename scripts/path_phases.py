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
"""

from __future__ import annotations

import argparse
import sys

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


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("checkpoints", nargs="+", help="checkpoint files (best.pt, latest.pt, kept policies)")
    parser.add_argument("--scene", default="paper", help="scene the policy was trained on (default: %(default)s)")
    parser.add_argument("--episodes", type=int, default=50, help="episodes, side by side (default: %(default)s)")
    args = parser.parse_args(argv)
    print("checkpoint  |  path m/episode: approach welding idle total  |  contact robot-steps/episode (robot; obstacle) by phase")
    import torch

    import weldcell
    from agents.policy import load_policy

    torch.set_num_threads(1)
    for path in args.checkpoints:
        env = weldcell.vector_env(args.scene, num_envs=args.episodes, autoreset_mode="disabled", threads=1, start_jitter_m=0.05)
        split = phase_split(env, load_policy(path, device="cpu"), list(range(args.episodes)))
        env.close()
        p, r, o = split["path_m"], split["robot_contacts"], split["obstacle_contacts"]
        print(f"{path}  |  {p[0]:.2f} {p[1]:.2f} {p[2]:.2f} {p.sum():.2f}  |  "
              f"robot {' '.join(f'{x:.2f}' for x in r)}; obstacle {' '.join(f'{x:.2f}' for x in o)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
