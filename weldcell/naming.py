"""The naming convention of a scene (SPEC §2), in one place: the loader finds elements by these names.

- robot:    ``<body name="robot_ID">``;
- obstacle: ``<geom name="obstacle_ID" type="cylinder">``;
- arc:      two sites ``arc_ID_start`` and ``arc_ID_end``; the loader adds a
  visual capsule ``arc_ID_seam`` between them.

ID is any name. The patterns read names (:mod:`weldcell.scene`, rendering);
the functions write them (:mod:`weldcell.generator`, messages), so both
sides follow the same convention.
"""

from __future__ import annotations

import re

ROBOT_BODY = re.compile(r"^robot_(.+)$")
"""A robot's body name; group 1 is the ID."""
OBSTACLE_GEOM = re.compile(r"^obstacle_(.+)$")
"""An obstacle's geom name; group 1 is the ID."""
ARC_SITE = re.compile(r"^arc_(.+)_(start|end)$")
"""An arc endpoint's site name; group 1 is the arc's ID, group 2 ``start`` or ``end``."""


def robot_body(robot_id: object) -> str:
    """``robot_ID``."""
    return f"robot_{robot_id}"


def obstacle_geom(obstacle_id: object) -> str:
    """``obstacle_ID``."""
    return f"obstacle_{obstacle_id}"


def arc_site(arc_id: object, which: str) -> str:
    """``arc_ID_start`` or ``arc_ID_end`` (``which`` is ``"start"`` or ``"end"``)."""
    return f"arc_{arc_id}_{which}"


def arc_seam(arc_id: object) -> str:
    """``arc_ID_seam``, the visual capsule the loader adds between an arc's two sites."""
    return f"arc_{arc_id}_seam"
