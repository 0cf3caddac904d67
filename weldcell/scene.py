"""Scenes: an MJCF file -> a validated :class:`Scene` (robots, arcs, obstacles).

All scene errors are raised here, before any simulation, as one-line
:class:`~weldcell.errors.SceneError` messages that name the file, the element
and the fix. The naming convention (SPEC §2) is the editing interface:

- robot:    ``<body name="robot_ID">`` with two slide joints (axis x and axis y),
            a sphere geom, and two ``<motor>`` actuators on those joints;
- obstacle: ``<geom name="obstacle_ID" type="cylinder">``, radius = first size;
- arc:      two sites ``arc_ID_start`` and ``arc_ID_end``.

Robots and arcs are ordered as they appear in the file. After validation the
loader adds what only rendering needs: a non-colliding capsule
``arc_ID_seam`` per arc (recoloured as the seam is welded) and a top-down
camera ``top`` when the file has none.
"""

from __future__ import annotations

import difflib
import re
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from weldcell.errors import SceneError, SceneWarning

ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets"
"""Bundled scenes live here; ``assets/common/`` holds the shared includes."""

BUNDLED_SCENES: dict[str, Path] = {
    "paper": ASSETS_DIR / "paper.xml",
    "paper_b": ASSETS_DIR / "paper_b.xml",
}

WORKSPACE_HALF_M = 1.0
"""The workspace is the square [-1, 1] m x [-1, 1] m (SPEC §2)."""

SEAM_RADIUS_M = 0.006
"""Thickness of the visual seam capsule (rendering only; it never collides)."""

_ROBOT_RE = re.compile(r"^robot_(.+)$")
_OBSTACLE_RE = re.compile(r"^obstacle_(.+)$")
_ARC_RE = re.compile(r"^arc_(.+)_(start|end)$")


@dataclass(frozen=True)
class Robot:
    """A point-mass welding robot (eq. 1)."""

    name: str
    """Body name, ``robot_ID``; also the agent's name in the PettingZoo env."""
    radius_m: float
    """Safe radius D_i (the sphere geom's radius)."""
    start: np.ndarray = field(repr=False)
    """Start position (2,) in metres, from the body's position in the file."""


@dataclass(frozen=True)
class Arc:
    """A straight weld seam from ``start`` to ``end``."""

    name: str
    """The ID in ``arc_ID_start`` / ``arc_ID_end``."""
    start: np.ndarray = field(repr=False)
    """Start point (2,) in metres; a robot captures the arc here."""
    end: np.ndarray = field(repr=False)
    """End point (2,) in metres; the robot is free again here."""

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(self.end - self.start))


@dataclass(frozen=True)
class Obstacle:
    """A static cylinder obstacle O_k."""

    name: str
    """Geom name, ``obstacle_ID``."""
    center: np.ndarray = field(repr=False)
    """Centre p_Ok (2,) in metres."""
    radius_m: float
    """Safe radius D_m (the cylinder's radius)."""


@dataclass(frozen=True)
class Scene:
    """A validated welding cell: the MJCF spec plus what the task reads from it."""

    source: Path | None
    """The XML file it came from (None for a generated or in-memory scene)."""
    robots: tuple[Robot, ...]
    arcs: tuple[Arc, ...]
    obstacles: tuple[Obstacle, ...]
    spec: mujoco.MjSpec = field(repr=False)
    """The spec, with seam capsules and the ``top`` camera added; compile() it."""
    warnings: tuple[str, ...] = ()
    """Near-misses of the naming convention (also issued as SceneWarning)."""

    @property
    def label(self) -> str:
        return str(self.source) if self.source is not None else "<generated scene>"

    def compile(self) -> mujoco.MjModel:
        return self.spec.compile()

    def summary(self) -> str:
        lines = [f"{self.label}: {len(self.robots)} robots, {len(self.arcs)} arcs, {len(self.obstacles)} obstacles"]
        for r in self.robots:
            lines.append(f"  robot    {r.name:<14} start ({r.start[0]:+.3f}, {r.start[1]:+.3f})  radius {r.radius_m:.3f} m")
        for a in self.arcs:
            lines.append(
                f"  arc      {a.name:<14} ({a.start[0]:+.3f}, {a.start[1]:+.3f}) -> ({a.end[0]:+.3f}, {a.end[1]:+.3f})  "
                f"length {a.length_m:.3f} m"
            )
        for o in self.obstacles:
            lines.append(f"  obstacle {o.name:<14} centre ({o.center[0]:+.3f}, {o.center[1]:+.3f})  radius {o.radius_m:.3f} m")
        return "\n".join(lines)


def resolve_scene(scene: str | Path) -> Path:
    """A bundled scene name (``"paper"``) or a path -> an existing XML path."""
    if isinstance(scene, str) and scene in BUNDLED_SCENES:
        return BUNDLED_SCENES[scene]
    path = Path(scene).expanduser()
    if not path.is_file():
        names = ", ".join(sorted(BUNDLED_SCENES))
        raise SceneError(f"{scene}: no such scene file; give a path to an MJCF .xml file or a bundled name ({names})")
    return path


def load_scene(scene: str | Path) -> Scene:
    """Load and validate a scene: a bundled name (``"paper"``, ``"paper_b"``) or an XML path."""
    if isinstance(scene, Scene):
        return scene
    path = resolve_scene(scene)
    _check_xml(path)
    try:
        spec = mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:  # MuJoCo's XML/schema errors
        raise SceneError(f"{path}: MuJoCo cannot parse the scene: {_one_line(exc)}; fix the element it names") from None
    return scene_from_spec(spec, source=path)


def load_scene_string(xml: str, source: str | None = None) -> Scene:
    """Validate a scene given as an XML string (includes resolve against the assets folder)."""
    label = Path(source) if source else None
    try:
        ET.fromstring(xml)
    except ET.ParseError as exc:
        raise SceneError(f"{label or '<xml string>'}: malformed XML ({exc}); fix the syntax at that line and column") from None
    try:
        spec = mujoco.MjSpec.from_string(xml)
    except ValueError as exc:
        raise SceneError(f"{label or '<xml string>'}: MuJoCo cannot parse the scene: {_one_line(exc)}") from None
    return scene_from_spec(spec, source=label)


def scene_from_spec(spec: mujoco.MjSpec, source: Path | None = None) -> Scene:
    """Validate a spec against the naming convention and decorate it for rendering."""
    label = str(source) if source is not None else "<generated scene>"
    try:
        model = spec.compile()
    except ValueError as exc:
        raise SceneError(f"{label}: MuJoCo cannot compile the scene: {_one_line(exc)}") from None
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)

    notes = _near_misses(model)
    for note in notes:
        warnings.warn(f"{label}: {note}", SceneWarning, stacklevel=2)

    robots = _robots(model, data, label)
    arcs = _arcs(model, data, label)
    obstacles = _obstacles(model, data, label)
    _check_layout(robots, arcs, obstacles, label)

    decorated = spec.copy()
    _decorate(decorated, arcs)
    return Scene(source, tuple(robots), tuple(arcs), tuple(obstacles), decorated, tuple(notes))


# --- validation ------------------------------------------------------------


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def _check_xml(path: Path) -> None:
    """Catch malformed XML and missing includes with a line number, before MuJoCo does."""
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise SceneError(f"{path}: malformed XML ({exc}); fix the syntax at that line and column") from None
    if root.tag != "mujoco":
        raise SceneError(f"{path}: the root element is <{root.tag}>, not <mujoco>; an MJCF scene starts with <mujoco>")
    for include in root.iter("include"):
        name = include.get("file")
        if not name:
            raise SceneError(f"{path}: an <include> has no file attribute; write <include file=\"common/cell.xml\"/>")
        if not (path.parent / name).is_file():
            available = ", ".join(sorted(p.name for p in (ASSETS_DIR / "common").glob("*.xml")))
            raise SceneError(
                f"{path}: <include file=\"{name}\"> names a file that does not exist (looked in {path.parent}); "
                f"fix the path (the shared includes are assets/common/: {available})"
            )


def _name(model: mujoco.MjModel, obj: mujoco.mjtObj, i: int) -> str:
    return mujoco.mj_id2name(model, obj, i) or ""


def _robots(model: mujoco.MjModel, data: mujoco.MjData, label: str) -> list[Robot]:
    robots = []
    for b in range(1, model.nbody):
        name = _name(model, mujoco.mjtObj.mjOBJ_BODY, b)
        if not _ROBOT_RE.match(name):
            continue
        element = f'<body name="{name}">'
        joints = [j for j in range(model.njnt) if model.jnt_bodyid[j] == b]
        axes = {}
        for j in joints:
            jname = _name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
            if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_SLIDE:
                raise SceneError(
                    f"{label}: {element} has joint '{jname}' that is not a slide joint; "
                    "a robot has exactly two slide joints, axis=\"1 0 0\" and axis=\"0 1 0\""
                )
            axis = model.jnt_axis[j]
            key = "x" if np.allclose(axis, (1, 0, 0)) else "y" if np.allclose(axis, (0, 1, 0)) else None
            if key is None or key in axes:
                raise SceneError(
                    f"{label}: {element} joint '{jname}' has axis {tuple(np.round(axis, 3))}; "
                    "a robot needs one slide joint with axis=\"1 0 0\" and one with axis=\"0 1 0\""
                )
            axes[key] = j
        for key, axis_text in (("x", "1 0 0"), ("y", "0 1 0")):
            if key not in axes:
                raise SceneError(
                    f"{label}: {element} has no slide joint along {key}; "
                    f"add <joint name=\"{name}_{key}\" type=\"slide\" axis=\"{axis_text}\"/> inside the body"
                )
        for key in ("x", "y"):
            j = axes[key]
            jname = _name(model, mujoco.mjtObj.mjOBJ_JOINT, j)
            motors = [
                a
                for a in range(model.nu)
                if model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT and model.actuator_trnid[a, 0] == j
            ]
            if len(motors) != 1:
                what = "no <motor>" if not motors else f"{len(motors)} actuators"
                raise SceneError(
                    f"{label}: {element} joint '{jname}' has {what}; "
                    f"add exactly one <motor joint=\"{jname}\" ctrlrange=\"-1 1\"/> under <actuator>"
                )
            a = motors[0]
            is_motor = (
                model.actuator_gaintype[a] == mujoco.mjtGain.mjGAIN_FIXED
                and model.actuator_biastype[a] == mujoco.mjtBias.mjBIAS_NONE
                and model.actuator_dyntype[a] == mujoco.mjtDyn.mjDYN_NONE
            )
            if not is_motor:
                raise SceneError(
                    f"{label}: the actuator on joint '{jname}' of {element} is not a force <motor>; "
                    "eq. (1) needs <motor> (a direct force), not a position or velocity servo"
                )
            if not model.actuator_ctrllimited[a] or not np.allclose(model.actuator_ctrlrange[a], (-1, 1)):
                raise SceneError(
                    f"{label}: the motor on joint '{jname}' of {element} has ctrlrange "
                    f"{tuple(model.actuator_ctrlrange[a])}; eq. (1) needs ctrlrange=\"-1 1\""
                )
        spheres = [
            g for g in range(model.ngeom) if model.geom_bodyid[g] == b and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
        ]
        if not spheres:
            raise SceneError(f"{label}: {element} has no sphere geom; add <geom type=\"sphere\" size=\"0.01\" mass=\"1\"/>")
        if model.body_parentid[b] != 0:
            raise SceneError(f"{label}: {element} is nested in another body; robots are children of <worldbody>")
        radius = float(model.geom_size[spheres[0], 0])
        start = data.xpos[b, :2].copy()
        start.setflags(write=False)
        robots.append(Robot(name, radius, start))
    if len(robots) < 2:
        raise SceneError(
            f"{label}: found {len(robots)} robot(s); the cell needs at least 2 <body name=\"robot_ID\"> "
            "(copy a robot body and rename it, its joints and its motors)"
        )
    return robots


def _arcs(model: mujoco.MjModel, data: mujoco.MjData, label: str) -> list[Arc]:
    ends: dict[str, dict[str, np.ndarray]] = {}
    for s in range(model.nsite):
        match = _ARC_RE.match(_name(model, mujoco.mjtObj.mjOBJ_SITE, s))
        if match:
            arc_id, which = match.groups()
            ends.setdefault(arc_id, {})[which] = data.site_xpos[s, :2].copy()
    arcs = []
    for arc_id, points in ends.items():
        for which, other in (("start", "end"), ("end", "start")):
            if which not in points:
                raise SceneError(
                    f"{label}: arc '{arc_id}' has site arc_{arc_id}_{other} but no arc_{arc_id}_{which}; "
                    f"add <site name=\"arc_{arc_id}_{which}\" pos=\"x y 0.02\"/>"
                )
        start, end = points["start"], points["end"]
        if np.linalg.norm(end - start) < 1e-6:
            raise SceneError(
                f"{label}: arc '{arc_id}' has zero length (arc_{arc_id}_start and arc_{arc_id}_end coincide); "
                "move one of the two sites"
            )
        start.setflags(write=False)
        end.setflags(write=False)
        arcs.append(Arc(arc_id, start, end))
    return arcs


def _obstacles(model: mujoco.MjModel, data: mujoco.MjData, label: str) -> list[Obstacle]:
    obstacles = []
    for g in range(model.ngeom):
        name = _name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
        if not _OBSTACLE_RE.match(name):
            continue
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_CYLINDER:
            kind = mujoco.mjtGeom(model.geom_type[g]).name.removeprefix("mjGEOM_").lower()
            raise SceneError(
                f"{label}: <geom name=\"{name}\"> is a {kind}; obstacles are round (assumption 4): "
                "use type=\"cylinder\" size=\"RADIUS HALF_HEIGHT\""
            )
        if model.geom_bodyid[g] != 0:
            raise SceneError(f"{label}: <geom name=\"{name}\"> is inside a body; obstacles are static, put them in <worldbody>")
        center = data.geom_xpos[g, :2].copy()
        center.setflags(write=False)
        obstacles.append(Obstacle(name, center, float(model.geom_size[g, 0])))
    return obstacles


def _check_layout(robots: list[Robot], arcs: list[Arc], obstacles: list[Obstacle], label: str) -> None:
    if len(arcs) < len(robots):
        raise SceneError(
            f"{label}: {len(arcs)} arc(s) for {len(robots)} robots; the task needs m >= n arcs: "
            "add arcs (two sites arc_ID_start / arc_ID_end) or remove robots"
        )
    for r in robots:
        if np.any(np.abs(r.start) > WORKSPACE_HALF_M - r.radius_m):
            raise SceneError(
                f"{label}: <body name=\"{r.name}\"> starts at {tuple(np.round(r.start, 3))}, outside the workspace "
                f"[-{WORKSPACE_HALF_M}, {WORKSPACE_HALF_M}]^2; move it inside"
            )
        for o in obstacles:
            gap = np.linalg.norm(r.start - o.center) - (r.radius_m + o.radius_m)
            if gap <= 0:
                raise SceneError(
                    f"{label}: <body name=\"{r.name}\"> starts inside <geom name=\"{o.name}\"> "
                    f"(overlap {-gap:.3f} m); move the robot or the obstacle apart"
                )
    for i, a in enumerate(robots):
        for b in robots[i + 1 :]:
            gap = np.linalg.norm(a.start - b.start) - (a.radius_m + b.radius_m)
            if gap <= 0:
                raise SceneError(
                    f"{label}: <body name=\"{a.name}\"> and <body name=\"{b.name}\"> overlap at the start "
                    f"({-gap:.3f} m); give them different positions"
                )


def _near_misses(model: mujoco.MjModel) -> list[str]:
    """Names that look meant for the convention but do not follow it."""
    notes = []

    def close(name: str, word: str) -> bool:
        head = re.split(r"[_\W\d]", name.lower(), maxsplit=1)[0]
        return bool(head) and (head == word or difflib.SequenceMatcher(None, head, word).ratio() >= 0.8)

    for b in range(1, model.nbody):
        name = _name(model, mujoco.mjtObj.mjOBJ_BODY, b)
        if name and not _ROBOT_RE.match(name) and close(name, "robot"):
            notes.append(f"<body name=\"{name}\"> looks like a robot but is ignored; robot bodies are named robot_ID")
    for g in range(model.ngeom):
        name = _name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
        if name and not _OBSTACLE_RE.match(name) and close(name, "obstacle"):
            notes.append(f"<geom name=\"{name}\"> looks like an obstacle but is ignored; obstacles are named obstacle_ID")
    for s in range(model.nsite):
        name = _name(model, mujoco.mjtObj.mjOBJ_SITE, s)
        if name and not _ARC_RE.match(name) and close(name, "arc"):
            notes.append(f"<site name=\"{name}\"> looks like an arc endpoint but is ignored; arcs are arc_ID_start / arc_ID_end")
    return notes


# --- decoration ------------------------------------------------------------


def _decorate(spec: mujoco.MjSpec, arcs: list[Arc]) -> None:
    """Add the rendering-only pieces: a seam capsule per arc and the top camera."""
    for arc in arcs:
        spec.worldbody.add_geom(
            name=f"arc_{arc.name}_seam",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[arc.start[0], arc.start[1], 0.005, arc.end[0], arc.end[1], 0.005],
            size=[SEAM_RADIUS_M, 0, 0],
            contype=0,
            conaffinity=0,
            mass=0,
            density=0,
            rgba=[0.95, 0.85, 0.2, 1.0],
        )
    if not any(c.name == "top" for c in spec.cameras):
        spec.worldbody.add_camera(
            name="top",
            pos=[0, 0, 2],
            proj=mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC,
            fovy=2.2,
        )
