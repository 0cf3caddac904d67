"""Files written atomically: the one writer of the project.

:func:`atomic_write` writes to a temp file beside the target, fsyncs it and
moves it into place with ``os.replace``: a crash at any moment leaves either the
previous file or the new one, never a mix (at worst a stale temp file, which
:func:`remove_stale_temp_files` clears). Run folders (``agents``), evaluation
JSON and generated scenes all go through it.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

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
