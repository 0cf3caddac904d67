"""agents: the MADDPG / MATD3 learner for weldcell (paper section 3, Algorithm 1).

- :mod:`agents.networks`   actors (256-128, tanh) and centralised critics (256-128-64, linear), all robots stacked
- :mod:`agents.buffer`     preallocated replay buffer (applied actions, acting masks), uniform sampling
- :mod:`agents.noise`      Gaussian exploration noise with linear decay
- :mod:`agents.maddpg`     the batched update (lines 10-17) for MADDPG and MATD3, soft target updates, TD targets
- :mod:`agents.reference`  the same update as a plain per-robot loop, which the tests hold the batched one to
- :mod:`agents.flops`      an update's FLOPs and the machine's matmul rate: its arithmetic floor
- :mod:`agents.config`     :class:`TrainConfig`, the ``paper`` / ``fast`` / ``matd3`` presets and their training-only task options
- :mod:`agents.trainer`    the training loop (rounds of episodes, updates, evaluation, interrupts)
- :mod:`agents.run_folder` everything on disk of one run: lock, config.json, CSVs, TensorBoard, checkpoints, resume
- :mod:`agents.memory`     a run too large for the machine is refused before it allocates
- :mod:`agents.checkpoint` atomic checkpoint files, clear errors
- :mod:`agents.policy`     a checkpoint as a weldcell Policy (deterministic)
- :mod:`agents.study`      judging checkpoints (solved or not, time to solve) for ``scripts/reproduce_paper.py``
- :mod:`agents.bench`      ``weldcell bench learner``

This package depends on ``weldcell``; ``weldcell`` never imports it.
"""

import os

# Before torch loads its OpenMP runtime (libgomp reads this once, when it is loaded): threads that
# finish a parallel region sleep instead of spinning for the next. Spinning may win up to a third at
# batch 128 on an idle machine and loses several-fold when other processes share the cores: a 2-thread
# training beside three others on 2 cores trained 3.3x faster passive (docs/learner.md, "Throughput",
# threads under load). A value the user set is kept.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from agents.config import PRESETS, TrainConfig, get_preset  # noqa: E402  (after the environment variable above)
from agents.policy import MADDPGPolicy, load_policy  # noqa: E402

__all__ = ["PRESETS", "TrainConfig", "get_preset", "MADDPGPolicy", "load_policy"]
