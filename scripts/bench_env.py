#!/usr/bin/env python
"""Thin wrapper: ``python scripts/bench_env.py [--seconds S --rounds R ...]`` = ``weldcell bench env ...``.

Prints control steps/s of weldcell's dm_env, PettingZoo and batched envs next to
the physics limit (bare ``mujoco.mj_step``, ``mujoco.rollout``) and the peers
(dm_control point_mass, MPE2 and VMAS simple_spread); see
weldcell/benchmarks/env.py and docs/benchmarks.md.
"""

import sys

from weldcell.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "env", *sys.argv[1:]]))
