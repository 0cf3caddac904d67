"""Scenes: an MJCF file -> a validated :class:`Scene` (robots, arcs, obstacles).

All scene errors are raised here, before any simulation, as one-line
:class:`~weldcell.errors.SceneError` messages that name the file, the element
and the fix. The naming convention (SPEC §2, patterns in :mod:`weldcell.naming`)
is the editing interface:

- robot:    ``<body name="robot_ID">`` with two slide joints (axis x and axis y),
            a sphere geom, and two ``<motor>`` actuators on those joints;
- obstacle: ``<geom name="obstacle_ID" type="cylinder">``, radius = first size;
- arc:      two sites ``arc_ID_start`` and ``arc_ID_end``.

Beyond the names, the loader checks what eq. (1) and the task assume: finite
numbers and a positive ``<option timestep>``; each robot a 1 kg point mass
(no armature) driven by force motors with gain 1, gear 1 and ``ctrlrange="-1 1"``;
walls that enclose every robot (the :class:`Workspace`, found by casting rays
from each robot's start); arc endpoints inside the workspace and clear of the
obstacles. What is legitimate but unusual (joint damping, friction, springs or
limits, in-plane gravity, a seam that crosses an obstacle) gives a
:class:`~weldcell.errors.SceneWarning` instead.

Robots and arcs are ordered as they appear in the file. After validation the
loader adds what only rendering needs: a non-colliding capsule
``arc_ID_seam`` per arc (recoloured as the seam is welded) and a top-down
camera ``top`` when the file has none.
"""

from __future__ import annotations

import contextlib
import difflib
import math
import re
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator, Sequence

import mujoco
import numpy as np

from weldcell import naming
from weldcell.errors import SceneError, SceneWarning
from weldcell.geometry import point_segment_distance

ASSETS_DIR = Path(__file__).resolve().parent.parent / "assets"
"""Bundled scenes live here; ``assets/common/`` holds the shared includes."""

BUNDLED_SCENES: dict[str, Path] = {
    "paper": ASSETS_DIR / "paper.xml",
    "paper_b": ASSETS_DIR / "paper_b.xml",
}

WORKSPACE_HALF_M = 1.0
"""The bundled cell's walls (``assets/common/cell.xml``) enclose the square [-1, 1] m x [-1, 1] m (SPEC §2)."""

WALL_RAYS = 360
"""Rays cast in the plane from each robot's start to find the walls (1 degree apart).

A gap in the walls narrower than the spacing of the rays where they reach it
(about 3.5 cm at 2 m) can go unseen."""

MASS_TOLERANCE_KG = 1e-6
"""A robot's moving mass must be 1 kg (eq. 1) to within this."""

SEAM_RADIUS_M = 0.006
"""Thickness of the visual seam capsule (rendering only; it never collides)."""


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
class Workspace:
    """The floor area the walls enclose, as an axis-aligned box in metres.

    It is the bounding box of where rays cast in the plane from every robot's
    start first hit a wall (a static geom, not an obstacle, that collides with
    the robot): exact for box walls, as in the bundled cell ([-1, 1]^2). Robot
    centres stay at least their radius inside it.
    """

    x_min: float
    x_max: float
    y_min: float
    y_max: float

    @classmethod
    def square(cls, half_m: float) -> Workspace:
        return cls(-half_m, half_m, -half_m, half_m)

    @property
    def width_m(self) -> float:
        return self.x_max - self.x_min

    @property
    def height_m(self) -> float:
        return self.y_max - self.y_min

    @property
    def diagonal_m(self) -> float:
        """Longest distance between two points of the workspace (bounds any position difference)."""
        return float(np.hypot(self.width_m, self.height_m))

    @property
    def max_abs_m(self) -> float:
        """Largest |x| or |y| in the workspace (bounds any position coordinate)."""
        return float(max(abs(self.x_min), abs(self.x_max), abs(self.y_min), abs(self.y_max)))

    def contains(self, point: np.ndarray, margin_m: float = 0.0) -> bool:
        """True when ``point`` (2,) lies inside the box shrunk by ``margin_m`` on every side."""
        x, y = float(point[0]), float(point[1])
        return (
            self.x_min + margin_m <= x <= self.x_max - margin_m and self.y_min + margin_m <= y <= self.y_max - margin_m
        )

    def describe(self) -> str:
        return f"[{self.x_min:g}, {self.x_max:g}] x [{self.y_min:g}, {self.y_max:g}] m"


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
    """Near-misses of the naming convention and unusual cells (also issued as SceneWarning)."""
    workspace: Workspace = Workspace.square(WORKSPACE_HALF_M)
    """The area the walls enclose (loaded scenes); the bundled cell's square for a Scene built by hand."""

    @property
    def label(self) -> str:
        return str(self.source) if self.source is not None else "<generated scene>"

    def compile(self) -> mujoco.MjModel:
        return self.spec.compile()

    # A MjSpec cannot be pickled: copy.deepcopy copies it (exact), pickle (SuperSuit's and Ray's
    # worker processes) sends it as MJCF text, whose numbers MuJoCo writes with 6 significant
    # digits; robots, arcs and obstacles travel exactly either way.
    def __deepcopy__(self, memo: dict) -> Scene:
        import copy
        import dataclasses

        return Scene(**{
            f.name: self.spec.copy() if f.name == "spec" else copy.deepcopy(getattr(self, f.name), memo)
            for f in dataclasses.fields(self)
        })

    def __getstate__(self) -> dict:
        import dataclasses

        state = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "spec"}
        state["mjcf"] = self.spec.to_xml()
        # to_xml leaves out a sphere site's unused sizes and parsing fills in defaults: keep the exact ones.
        state["site_sizes"] = {site.name: site.size.copy() for site in self.spec.sites if site.name}
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        spec = mujoco.MjSpec.from_string(state.pop("mjcf"))
        for name, size in state.pop("site_sizes", {}).items():
            spec.site(name).size = size
        if state["source"] is not None:
            spec.modelfiledir = str(Path(state["source"]).parent)  # meshes or textures named by relative path
        # to_xml writes the seam capsules as pos + quat with 6 digits; their fromto restores the exact model.
        for arc in state["arcs"]:
            seam = spec.geom(naming.arc_seam(arc.name))
            if seam is not None:
                seam.pos, seam.quat, seam.size = [0, 0, 0], [1, 0, 0, 0], [seam.size[0], 0, 0]
                seam.fromto = [arc.start[0], arc.start[1], 0.005, arc.end[0], arc.end[1], 0.005]
        for name, value in {**state, "spec": spec}.items():
            object.__setattr__(self, name, value)  # the dataclass is frozen

    def summary(self) -> str:
        lines = [
            f"{self.label}: {len(self.robots)} robots, {len(self.arcs)} arcs, {len(self.obstacles)} obstacles, "
            f"workspace {self.workspace.describe()}"
        ]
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
    parser_notes: list[str] = []
    try:
        with _mujoco_warnings_to(parser_notes):
            spec = mujoco.MjSpec.from_file(str(path))
    except ValueError as exc:  # MuJoCo's XML/schema errors
        raise SceneError(f"{path}: MuJoCo cannot parse the scene: {_one_line(exc)}; fix the element it names") from None
    return scene_from_spec(spec, source=path, extra_notes=parser_notes)


@contextlib.contextmanager
def _mujoco_warnings_to(notes: list[str]) -> Iterator[None]:
    """Collect MuJoCo's own warnings (e.g. "XML contains a 'NaN'") instead of letting it print them.

    They become SceneWarnings once the scene is valid; a refused scene prints
    only its one-line error."""
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda text: notes.append(f"MuJoCo: {_one_line(text)}"))
    try:
        yield
    finally:
        mujoco.set_mju_user_warning(previous)


def scene_from_spec(spec: mujoco.MjSpec, source: Path | None = None, extra_notes: Sequence[str] = ()) -> Scene:
    """Validate a spec against the naming convention and eq. (1), find its workspace, decorate it for rendering.

    ``extra_notes`` (e.g. MuJoCo's parser warnings) are issued as SceneWarnings
    with the cell's own notes once the scene is valid.
    """
    label = str(source) if source is not None else "<generated scene>"
    notes: list[str] = []
    try:
        with _mujoco_warnings_to(notes):
            model = spec.compile()
    except ValueError as exc:
        raise SceneError(f"{label}: MuJoCo cannot compile the scene: {_one_line(exc)}; fix the element it names") from None
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)

    # Naming near-misses come first, even when an error follows: they often explain it.
    near = _near_misses(model)
    for note in near:
        warnings.warn(f"{label}: {note}", SceneWarning, stacklevel=2)

    _check_options(model, label)
    _check_finite(model, data, label)
    robots = _robots(model, data, label)
    arcs = _arcs(model, data, label)
    obstacles = _obstacles(model, data, label)
    workspace = _workspace(model, data, robots, label)
    _check_layout(robots, arcs, obstacles, workspace, label)

    unusual = [*extra_notes, *notes, *_unusual_dynamics(model, robots), *_seams_through_obstacles(robots, arcs, obstacles)]
    for note in unusual:
        warnings.warn(f"{label}: {note}", SceneWarning, stacklevel=2)

    decorated = spec.copy()
    _decorate(decorated, arcs)
    return Scene(source, tuple(robots), tuple(arcs), tuple(obstacles), decorated, (*near, *unusual), workspace)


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


def _numbers(values) -> str:
    """(x, y, ...) with plain numbers, never numpy reprs like ``np.float64(1.0)``."""
    return "(" + ", ".join(f"{float(v):.4g}" for v in values) + ")"


def _geom_element(model: mujoco.MjModel, g: int) -> str:
    name = _name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
    if name:
        return f'<geom name="{name}">'
    kind = mujoco.mjtGeom(model.geom_type[g]).name.removeprefix("mjGEOM_").lower()
    return f'<geom type="{kind}"> (unnamed, geom #{g})'


def _check_options(model: mujoco.MjModel, label: str) -> None:
    timestep = float(model.opt.timestep)
    # MuJoCo compiles timestep 0, < 0 or nan; the task then divides by it.
    if not (math.isfinite(timestep) and timestep > 0):
        raise SceneError(
            f'{label}: <option timestep="{timestep:g}"> must be a positive number of seconds; '
            'write <option timestep="0.01"/> (the bundled scenes\' value)'
        )


def _check_finite(model: mujoco.MjModel, data: mujoco.MjData, label: str) -> None:
    """Refuse nan/inf positions and sizes: MuJoCo compiles them, the task then computes nan rewards."""

    def shown(local: np.ndarray, world: np.ndarray) -> str:
        # The pos as written when it is the culprit, else the world position (a quat or a parent's pos is).
        return f"pos {_numbers(local)}" if not np.all(np.isfinite(local)) else f"world position {_numbers(world)}"

    fix = "write finite numbers in its pos (and quat or euler, and those of the bodies around it)"
    for b in range(1, model.nbody):
        if not np.all(np.isfinite(data.xpos[b])):
            name = _name(model, mujoco.mjtObj.mjOBJ_BODY, b)
            raise SceneError(f'{label}: <body name="{name}"> has a non-finite {shown(model.body_pos[b], data.xpos[b])}; {fix}')
    for g in range(model.ngeom):
        if not np.all(np.isfinite(data.geom_xpos[g])):
            raise SceneError(
                f"{label}: {_geom_element(model, g)} has a non-finite {shown(model.geom_pos[g], data.geom_xpos[g])}; {fix}"
            )
        if not np.all(np.isfinite(model.geom_size[g])):
            raise SceneError(
                f"{label}: {_geom_element(model, g)} has a non-finite size {_numbers(model.geom_size[g])}; "
                "write finite numbers in its size"
            )
    for i in range(model.nsite):
        if not np.all(np.isfinite(data.site_xpos[i])):
            name = _name(model, mujoco.mjtObj.mjOBJ_SITE, i)
            raise SceneError(f'{label}: <site name="{name}"> has a non-finite {shown(model.site_pos[i], data.site_xpos[i])}; {fix}')


def _robots(model: mujoco.MjModel, data: mujoco.MjData, label: str) -> list[Robot]:
    robots = []
    for b in range(1, model.nbody):
        name = _name(model, mujoco.mjtObj.mjOBJ_BODY, b)
        if not naming.ROBOT_BODY.match(name):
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
                    f"{label}: {element} joint '{jname}' has axis {_numbers(axis)}; "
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
            motor = f"the motor on joint '{jname}' of {element}"
            if not model.actuator_ctrllimited[a] or not np.allclose(model.actuator_ctrlrange[a], (-1, 1)):
                limits = _numbers(model.actuator_ctrlrange[a]) if model.actuator_ctrllimited[a] else "unlimited"
                raise SceneError(f"{label}: {motor} has ctrlrange {limits}; eq. (1) needs ctrlrange=\"-1 1\"")
            # Force = gain * gear * control; eq. (1) with u in [-1, 1] needs both to be 1.
            gear, gain = float(model.actuator_gear[a, 0]), float(model.actuator_gainprm[a, 0])
            if gear != 1.0:
                raise SceneError(
                    f'{label}: {motor} has gear="{gear:g}"; eq. (1) needs gear="1" '
                    "(the force in newtons is gear x control, and control is in [-1, 1])"
                )
            if gain != 1.0:
                raise SceneError(f'{label}: {motor} has gain {gain:g}; eq. (1) needs gainprm="1" (write a plain <motor>)')
            if model.actuator_forcelimited[a]:
                low, high = model.actuator_forcerange[a]
                if low > -1.0 or high < 1.0:
                    raise SceneError(
                        f"{label}: {motor} has forcerange {_numbers((low, high))}, which clips eq. (1)'s "
                        "force u in [-1, 1] N; remove forcerange or widen it to \"-1 1\""
                    )
        spheres = [
            g for g in range(model.ngeom) if model.geom_bodyid[g] == b and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
        ]
        if not spheres:
            raise SceneError(f"{label}: {element} has no sphere geom; add <geom type=\"sphere\" size=\"0.01\" mass=\"1\"/>")
        if model.body_parentid[b] != 0:
            raise SceneError(f"{label}: {element} is nested in another body; robots are children of <worldbody>")
        mass = float(model.body_subtreemass[b])
        if abs(mass - 1.0) > MASS_TOLERANCE_KG:
            raise SceneError(
                f"{label}: {element} has mass {mass:.6g} kg; eq. (1) is a 1 kg point mass: give its geoms "
                'mass="1" in total (without mass, MuJoCo computes it from density x volume)'
            )
        for j in axes.values():
            armature = float(model.dof_armature[model.jnt_dofadr[j]])
            if armature != 0.0:
                raise SceneError(
                    f"{label}: {element} joint '{_name(model, mujoco.mjtObj.mjOBJ_JOINT, j)}' has armature "
                    f'{armature:g}, which adds to the 1 kg moving mass of eq. (1); write armature="0"'
                )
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
        match = naming.ARC_SITE.match(_name(model, mujoco.mjtObj.mjOBJ_SITE, s))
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
        if not naming.OBSTACLE_GEOM.match(name):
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


_WALLS_FIX = (
    "enclose the robots with walls, e.g. the bundled cell's four boxes "
    '<geom type="box" pos="1.05 0 .05" size=".05 1.1 .05"/> (and at x=-1.05), '
    '<geom type="box" pos="0 1.05 .05" size="1 .05 .05"/> (and at y=-1.05), '
    "or include assets/common/materials.xml and assets/common/cell.xml as the bundled scenes do"
)


def _robot_sphere(model: mujoco.MjModel, body: int) -> int:
    """The robot's sphere geom (its first one): its radius is D_i, its collision bits the robot's."""
    return next(
        g for g in range(model.ngeom) if model.geom_bodyid[g] == body and model.geom_type[g] == mujoco.mjtGeom.mjGEOM_SPHERE
    )


def _wall_candidates(model: mujoco.MjModel) -> np.ndarray:
    """(ngeom,) bool: static geoms that are not obstacles (walls, if they collide with the robots)."""
    static = model.body_weldid[model.geom_bodyid] == 0
    names = (_name(model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in range(model.ngeom))
    return static & np.array([not naming.OBSTACLE_GEOM.match(n) for n in names], bool)


def _collides_with(model: mujoco.MjModel, geom: int) -> np.ndarray:
    """(ngeom,) bool: geoms whose contype/conaffinity bits let them touch ``geom`` (MuJoCo's filter)."""
    contype, conaffinity = model.geom_contype, model.geom_conaffinity
    return ((contype & conaffinity[geom]) | (contype[geom] & conaffinity)) != 0


def _workspace(model: mujoco.MjModel, data: mujoco.MjData, robots: list[Robot], label: str) -> Workspace:
    """Cast WALL_RAYS rays in the plane from every robot's start; each must hit a wall.

    The workspace is the bounding box of the hits. A robot overlapping a wall
    at its start is refused too (rays cast from inside a box leave it unseen).
    """
    angles = np.arange(WALL_RAYS) * (2 * math.pi / WALL_RAYS)
    vec = np.stack([np.cos(angles), np.sin(angles), np.zeros(WALL_RAYS)], axis=1)
    vec[np.abs(vec) < 1e-12] = 0.0  # exact axis rays, so box walls give the exact bounds
    geomid = np.zeros(WALL_RAYS, np.int32)
    dist = np.zeros(WALL_RAYS)
    only_group_0 = np.array([1, 0, 0, 0, 0, 0], np.uint8)
    mujoco.mj_collision(model, data)
    contacts = data.contact[: data.ncon]
    # mj_ray filters by geom group and skips invisible geoms; mark the walls on this private model instead.
    saved = model.geom_group.copy(), model.geom_rgba.copy(), model.geom_matid.copy()
    candidates = _wall_candidates(model)
    hits = []
    try:
        model.geom_rgba[:, 3] = 1.0
        model.geom_matid[:] = -1
        for r in robots:
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, r.name)
            sphere = _robot_sphere(model, body)
            walls = candidates & _collides_with(model, sphere)
            for c in contacts:
                other = c.geom[1] if c.geom[0] == sphere else c.geom[0] if c.geom[1] == sphere else -1
                if other >= 0 and walls[other] and c.dist < 0:
                    raise SceneError(
                        f'{label}: <body name="{r.name}"> starts inside wall {_geom_element(model, other)} '
                        f"(overlap {-c.dist:.3f} m); move the robot inside the walls"
                    )
            model.geom_group[:] = np.where(walls, 0, 5)
            origin = data.xpos[body].copy()
            mujoco.mj_multiRay(
                model, data, origin, vec.ravel(), only_group_0, True, -1, geomid, dist, None, WALL_RAYS, mujoco.mjMAXVAL
            )
            open_rays = np.flatnonzero(geomid < 0)
            if len(open_rays):
                d = vec[open_rays[0], :2]
                raise SceneError(
                    f'{label}: no wall encloses <body name="{r.name}">: the cell is open from {_numbers(r.start)} '
                    f"towards {_numbers(d)} ({math.degrees(angles[open_rays[0]]):.0f} deg), so robots could drive "
                    f"away and there is no workspace; {_WALLS_FIX}"
                )
            hits.append(origin[:2] + dist[:, None] * vec[:, :2])
    finally:
        model.geom_group[:], model.geom_rgba[:], model.geom_matid[:] = saved
    points = np.concatenate(hits)
    low, high = points.min(axis=0), points.max(axis=0)
    # Rounded to a nanometre so box walls at +-1 give exactly +-1.
    return Workspace(*(round(float(v), 9) for v in (low[0], high[0], low[1], high[1])))


def _check_layout(
    robots: list[Robot], arcs: list[Arc], obstacles: list[Obstacle], workspace: Workspace, label: str
) -> None:
    if len(arcs) < len(robots):
        raise SceneError(
            f"{label}: {len(arcs)} arc(s) for {len(robots)} robots; the task needs m >= n arcs: "
            "add arcs (two sites arc_ID_start / arc_ID_end) or remove robots"
        )
    for r in robots:
        if not workspace.contains(r.start, r.radius_m):
            raise SceneError(
                f"{label}: <body name=\"{r.name}\"> starts at {_numbers(r.start)}, outside the workspace "
                f"{workspace.describe()} (less its radius {r.radius_m:g} m); move it inside the walls"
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
    # Any robot may be sent to any arc, so every endpoint must fit the largest robot.
    reach = max(r.radius_m for r in robots)
    for arc in arcs:
        for which, point in (("start", arc.start), ("end", arc.end)):
            site = f'<site name="arc_{arc.name}_{which}">'
            if not workspace.contains(point, reach):
                raise SceneError(
                    f"{label}: {site} at {_numbers(point)} lies outside the workspace {workspace.describe()} "
                    f"(less the robot radius {reach:g} m), where no robot can weld it; move the site inside the walls"
                )
            for o in obstacles:
                if np.linalg.norm(point - o.center) <= o.radius_m + reach:
                    raise SceneError(
                        f"{label}: {site} at {_numbers(point)} lies inside <geom name=\"{o.name}\"> "
                        f"(within its radius {o.radius_m:g} m plus the robot radius {reach:g} m), where no robot "
                        "can reach it; move the site or the obstacle apart"
                    )


def _seams_through_obstacles(robots: list[Robot], arcs: list[Arc], obstacles: list[Obstacle]) -> list[str]:
    """A seam whose middle passes through an obstacle: legitimate, but its welder is held against it."""
    reach = max(r.radius_m for r in robots)
    notes = []
    for arc in arcs:
        for o in obstacles:
            if point_segment_distance(o.center, arc.start, arc.end) < o.radius_m + reach:
                notes.append(
                    f"arc '{arc.name}' passes through <geom name=\"{o.name}\">: its welder is held on the seam and "
                    "touches the obstacle (r_c fires); move the arc or the obstacle unless the cell means it"
                )
    return notes


def _unusual_dynamics(model: mujoco.MjModel, robots: list[Robot]) -> list[str]:
    """Forces eq. (1) does not have but a real cell might: joint damping, friction, springs, limits, in-plane gravity."""
    notes = []
    if np.any(model.opt.gravity[:2] != 0):
        notes.append(
            f"<option gravity={_numbers(model.opt.gravity)}> pulls the robots along the floor, which eq. (1) "
            'does not have; write gravity="0 0 0" (or any z only) unless the cell means it'
        )
    for r in robots:
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, r.name)
        for j in range(model.njnt):
            if model.jnt_bodyid[j] != body:
                continue
            dof = model.jnt_dofadr[j]
            extras = {
                "damping": float(model.dof_damping[dof]),
                "frictionloss": float(model.dof_frictionloss[dof]),
                "stiffness": float(model.jnt_stiffness[j]),
            }
            found = [f'{key}="{value:g}"' for key, value in extras.items() if value != 0.0]
            if model.jnt_limited[j]:
                found.append(f'range="{model.jnt_range[j, 0]:g} {model.jnt_range[j, 1]:g}"')
            if found:
                notes.append(
                    f"<body name=\"{r.name}\"> joint '{_name(model, mujoco.mjtObj.mjOBJ_JOINT, j)}' has "
                    f"{', '.join(found)}, which eq. (1) does not have; remove it unless the cell means it"
                )
    return notes


def _near_misses(model: mujoco.MjModel) -> list[str]:
    """Names that look meant for the convention but do not follow it."""
    notes = []

    def close(name: str, word: str) -> bool:
        head = re.split(r"[_\W\d]", name.lower(), maxsplit=1)[0]
        return bool(head) and (head == word or difflib.SequenceMatcher(None, head, word).ratio() >= 0.8)

    for b in range(1, model.nbody):
        name = _name(model, mujoco.mjtObj.mjOBJ_BODY, b)
        if name and not naming.ROBOT_BODY.match(name) and close(name, "robot"):
            notes.append(f"<body name=\"{name}\"> looks like a robot but is ignored; robot bodies are named robot_ID")
    for g in range(model.ngeom):
        name = _name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
        if name and not naming.OBSTACLE_GEOM.match(name) and close(name, "obstacle"):
            notes.append(f"<geom name=\"{name}\"> looks like an obstacle but is ignored; obstacles are named obstacle_ID")
    for s in range(model.nsite):
        name = _name(model, mujoco.mjtObj.mjOBJ_SITE, s)
        if name and not naming.ARC_SITE.match(name) and close(name, "arc"):
            notes.append(f"<site name=\"{name}\"> looks like an arc endpoint but is ignored; arcs are arc_ID_start / arc_ID_end")
    return notes


# --- decoration ------------------------------------------------------------


def _decorate(spec: mujoco.MjSpec, arcs: list[Arc]) -> None:
    """Add the rendering-only pieces: a seam capsule per arc and the top camera."""
    for arc in arcs:
        spec.worldbody.add_geom(
            name=naming.arc_seam(arc.name),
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
