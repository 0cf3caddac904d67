"""agents: the MADDPG learner for weldcell (paper section 3, Algorithm 1).

- :mod:`agents.networks`   actor (256-128, tanh) and centralised critic (256-128-64, linear)
- :mod:`agents.buffer`     preallocated replay buffer with uniform sampling
- :mod:`agents.noise`      Gaussian exploration noise with linear decay
- :mod:`agents.maddpg`     the update (lines 10-17), soft target updates, TD targets
- :mod:`agents.config`     :class:`TrainConfig` and the ``paper`` / ``fast`` presets
- :mod:`agents.checkpoint` atomic checkpoint files, clear errors
- :mod:`agents.trainer`    the training loop, run folder, metrics, resume
- :mod:`agents.policy`     a checkpoint as a weldcell Policy (deterministic)

This package depends on ``weldcell``; ``weldcell`` never imports it.
"""

from agents.config import PRESETS, TrainConfig, get_preset
from agents.policy import MADDPGPolicy, load_policy

__all__ = ["PRESETS", "TrainConfig", "get_preset", "MADDPGPolicy", "load_policy"]
