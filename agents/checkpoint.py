"""Checkpoints: one ``.pt`` file per snapshot, written atomically.

A checkpoint holds the learner (networks, targets, optimisers), the trainer's
progress and RNG states, the train config, the task options and the scene, so
``weldcell train --resume`` and ``weldcell evaluate`` need nothing else. It is
written to a temp file in the same folder and moved into place with
``os.replace``, so a crash or Ctrl-C mid-write leaves the previous file intact.
:func:`atomic_write` is the one place that does this, for every file of a run
folder (checkpoints, replay buffer, config, rewritten metrics).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from weldcell.errors import CheckpointError

FORMAT = "weldcell-maddpg"
"""Value of the ``format`` key that marks a weldcell MADDPG checkpoint."""
VERSION = 1
"""Layout version of the payload; bumped when the keys change."""

REQUIRED_KEYS = ("format", "version", "config", "task", "scene", "agents", "obs_dim", "act_dim", "learner", "progress")


TMP_SUFFIX = ".tmp"
"""Temp files of :func:`atomic_write` are ``.<name>.<random>.tmp`` beside their target."""


def atomic_write(path: Path, write: Callable[[Any], Any], before_replace: Callable[[], None] | None = None) -> None:
    """Call ``write(file)`` on a temp file beside ``path``, fsync it, then os.replace it onto ``path``.

    The one atomic writer of the project's run folders: a crash at any moment
    leaves either the previous ``path`` or the new one, never a mix (at worst a
    stale temp file, which :func:`remove_stale_temp_files` clears).
    ``before_replace`` runs once the temp file is complete, just before the replace.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TMP_SUFFIX)
    try:
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if before_replace is not None:
            before_replace()
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def _fsync_dir(folder: Path) -> None:
    # The rename itself must reach the disk before the next file claims it happened.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass  # some filesystems cannot fsync a folder; the rename is still atomic
    finally:
        os.close(fd)


def remove_stale_temp_files(folder: Path) -> list[Path]:
    """Delete the temp files an interrupted :func:`atomic_write` left in ``folder``; returns them.

    Call it only while holding the run folder's lock, so no live writer owns them.
    """
    removed = []
    for tmp in sorted(Path(folder).glob(f".*{TMP_SUFFIX}")):
        try:
            tmp.unlink()
            removed.append(tmp)
        except FileNotFoundError:
            pass
    return removed


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Write ``payload`` (see :data:`REQUIRED_KEYS`) to ``path`` atomically; returns the path."""
    path = Path(path)
    payload = {"format": FORMAT, "version": VERSION, **payload}
    missing = [k for k in REQUIRED_KEYS if k not in payload]
    if missing:
        raise ValueError(f"checkpoint payload lacks {missing}")
    atomic_write(path, lambda f: torch.save(payload, f))
    return path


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
