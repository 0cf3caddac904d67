"""Checkpoints: one ``.pt`` file per snapshot, written atomically.

A checkpoint holds the learner (networks, targets, optimisers), the trainer's
progress and RNG states, the train config, the task options and the scene, so
``weldcell train --resume`` and ``weldcell evaluate`` need nothing else. It is
written to a temp file in the same folder and moved into place with
``os.replace``, so a crash or Ctrl-C mid-write leaves the previous file intact.
:func:`weldcell.files.atomic_write` is the one place that does this, for every
file of a run folder (checkpoints, replay buffer, config, rewritten metrics)
and for the simulation's own outputs (evaluation JSON, generated scenes).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from weldcell.errors import CheckpointError
from weldcell.files import TMP_SUFFIX, atomic_write, remove_stale_temp_files  # noqa: F401  (the one writer)

FORMAT = "weldcell-maddpg"
"""Value of the ``format`` key that marks a weldcell MADDPG checkpoint."""
VERSION = 1
"""Layout version of the payload; bumped when the keys change."""

REQUIRED_KEYS = ("format", "version", "config", "task", "scene", "agents", "obs_dim", "act_dim", "learner", "progress")


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (see :data:`REQUIRED_KEYS`) to ``path`` atomically; returns the path."""
    path = Path(path)
    payload = {"format": FORMAT, "version": VERSION, **payload}
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise ValueError(f"checkpoint payload lacks {missing}")
    atomic_write(path, lambda f: torch.save(payload, f))
    return path


def run_dir_of(path: str | os.PathLike) -> Path:
    """The run folder a checkpoint belongs to: RUN_DIR for RUN_DIR/checkpoints/NAME.pt, a run folder itself, else the file's folder."""
    path = Path(path)
    if path.is_dir():
        return path
    return path.parent.parent if path.parent.name == "checkpoints" else path.parent


def load_checkpoint(path: str | os.PathLike, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint; any problem is one CheckpointError line naming the file and the fix."""
    path = Path(path)
    if path.is_dir():  # a run folder: take its best checkpoint, else its latest
        for name in ("best.pt", "latest.pt"):
            if (path / "checkpoints" / name).is_file():
                return load_checkpoint(path / "checkpoints" / name, map_location)
        raise CheckpointError(f"{path}: this folder has no checkpoints/best.pt or checkpoints/latest.pt; pass a .pt file")
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file; pass a .pt written by `weldcell train` (RUN_DIR/checkpoints/best.pt)")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # truncated, not a zip, not torch, unpicklable: all the same to the user
        reason = " ".join(str(exc).split())[:160]
        raise CheckpointError(
            f"{path}: cannot be read as a weldcell checkpoint ({type(exc).__name__}: {reason}); "
            "it is damaged or not written by `weldcell train` - use another checkpoint"
        ) from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a weldcell MADDPG checkpoint (no format={FORMAT!r}); pass a .pt written by `weldcell train`")
    if payload.get("version") != VERSION:
        raise CheckpointError(
            f"{path}: checkpoint layout version {payload.get('version')} is not {VERSION}; "
            "retrain with this version of weldcell"
        )
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {', '.join(missing)}; it is incomplete - use another checkpoint")
    return payload
