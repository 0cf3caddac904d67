"""Policies that ship inside the package, used by name: ``weldcell evaluate --policy general``,
``weldcell render --policy general``, ``weldcell train --init general``.

Each is a policy checkpoint (the actors and the critics a fine-tuning run starts from, no optimiser or
replay buffer) beside a JSON file that says how it was trained and what it measured (``NAME.json``).
``general`` is the size-free entity policy trained over generated layouts of 2-4 robots, 2-8 arcs and
0-4 obstacles (docs/results.md, "One policy for every cell").
"""

from __future__ import annotations

import os
from pathlib import Path

from weldcell.errors import CheckpointError

HERE = Path(__file__).resolve().parent
SHIPPED = ("general",)
"""The names of the shipped policies."""
SHIELDED = ("general",)
"""The shipped policies that act through the clearance shield by default (weldcell/shield.py; ``--no-shield`` for the
actors alone): ``general`` grazes obstacles in most episodes without it (docs/results.md, "A clearance shield")."""


def checkpoint_path(name_or_path: str | os.PathLike) -> Path:
    """A shipped policy's checkpoint when ``name_or_path`` names one (``general``), else the path as given."""
    return shipped_path(name_or_path) if name_or_path in SHIPPED else Path(name_or_path)


def shipped_path(name: str) -> Path:
    """The checkpoint of shipped policy ``name``; a CheckpointError says what is missing."""
    if name not in SHIPPED:
        raise CheckpointError(f"no shipped policy {name!r}; the package ships {', '.join(SHIPPED)}")
    path = HERE / f"{name}.pt"
    if not path.is_file():
        raise CheckpointError(f"{path}: the shipped policy {name!r} is missing from this install; reinstall weldcell (pip install -e .)")
    return path


def acts_shielded(name_or_path: str | os.PathLike) -> bool:
    """Whether ``name_or_path`` is a shipped policy that acts through the clearance shield, by name or by its file."""
    if str(name_or_path) in SHIELDED:
        return True
    path = Path(name_or_path).resolve()
    return any(path == (HERE / f"{name}.pt").resolve() for name in SHIELDED)
