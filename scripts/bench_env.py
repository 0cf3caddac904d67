#!/usr/bin/env python
"""Thin wrapper: ``python scripts/bench_env.py [--seconds S --rounds R ...]`` = ``weldcell bench env ...``.

Prints control steps/s of weldcell's dm_env and PettingZoo envs next to bare
``mujoco.mj_step`` (the physical limit) and the peers (dm_control point_mass,
MPE2 simple_spread); see weldcell/bench.py and docs/benchmarks.md.
"""

import sys

from weldcell.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "env", *sys.argv[1:]]))
