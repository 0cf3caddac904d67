"""Random welding cells built with ``mujoco.MjSpec`` (SPEC §2: "scenes can also be generated").

:func:`generate_scene` lays out n robots, m arcs and k obstacles at random in
the workspace and returns the spec; :func:`write_scene` saves it as one
self-contained MJCF file (the shared pieces of ``assets/common/`` are written
inline) that follows the naming convention, so ``weldcell scene check`` and
:func:`weldcell.scene.load_scene` accept it and a user can edit it by hand.

A layout is drawn by rejection sampling, obstacles first, then arcs, then
robots, and kept only when it is valid (:class:`GeneratorConfig` gives the
numbers):

- obstacles lie inside the workspace with room to pass between them;
- an arc (a straight seam) keeps ``clearance_m`` from every obstacle grown by
  the robot's radius, so it never crosses one, and keeps ``arc_gap_m`` from
  every other arc (more than twice the task's capture radius of 0.05 m, so
  finishing one seam never captures another by accident);
- robots start outside every obstacle (with the same clearance), apart from
  each other and away from the seams;
- every start and every seam end can reach every seam start along an
  obstacle-free path (the reference planner's roadmap, inflated by the
  robot's radius plus the planner's margin).

The same (n, m, k, seed) always gives the same scene.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from weldcell import naming
from weldcell.errors import OptionError, SceneError
from weldcell.files import atomic_write
from weldcell.geometry import point_segment_distance, segment_clearance, segment_distance
from weldcell.planning.geometry import TangentGraph
from weldcell.scene import ASSETS_DIR, WORKSPACE_HALF_M

_RANGE_RE = re.compile(r"^random:(\d+)(?:-(\d+))?,(\d+)(?:-(\d+))?,(\d+)(?:-(\d+))?$")

TEST_LAYOUT_SEEDS = range(0, 1_000_000)
"""The held-out split: generator seeds kept for evaluation (``weldcell evaluate --layout-seeds``). Nothing
trains on them: a ``random:`` scene's episodes draw their layouts from :data:`TRAIN_LAYOUT_SEEDS`."""
TRAIN_LAYOUT_SEEDS = range(1_000_000, 2**31 - 1)
"""The generator seeds a ``random:`` scene draws its layouts from, disjoint from :data:`TEST_LAYOUT_SEEDS`."""


@dataclass(frozen=True)
class GeneratorConfig:
    """Sizes and spacings of generated layouts, metres."""

    robot_radius_m: float = 0.01
    """Robot radius D_i (the paper's 0.01 m)."""
    obstacle_radius_m: tuple[float, float] = (0.06, 0.12)
    """Obstacle radii are drawn uniformly from this range (the paper uses 0.08 m)."""
    arc_length_m: tuple[float, float] = (0.15, 0.4)
    """Seam lengths are drawn uniformly from this range."""
    inset_m: float = 0.1
    """Robots and seam endpoints stay this far inside the walls."""
    clearance_m: float = 0.05
    """Gap kept between a seam or a robot start and an obstacle grown by the robot's radius."""
    obstacle_gap_m: float = 0.12
    """Gap kept between two obstacles, so robots can pass between them."""
    arc_gap_m: float = 0.12
    """Distance kept between two seams."""
    robot_gap_m: float = 0.1
    """Distance kept between two robot starts, and between a robot start and a seam."""
    planner_margin_m: float = 0.03
    """Obstacle margin under which reachability is checked (the reference planner's default)."""
    tries: int = 2000
    """Attempts to place each object before the layout is drawn again."""
    obstacle_in_way: float = 0.0
    """Share of layouts (with obstacles) in which one obstacle is moved across a robot's straight way to its nearest
    seam start, as on ``paper``, where an obstacle sits on robot_1's way to arc 2; 0 keeps the uniform placement
    (and the layouts of every seed as they were). For training distributions (``TaskConfig.obstacles_in_the_way``):
    the uniform draw seldom blocks a way, so a policy trained on it drives straight into such an obstacle."""
    layouts: int = 50
    """Layouts drawn before giving up with an error."""


@dataclass(frozen=True)
class LayoutRange:
    """The sizes of ``"random:N1-N2,M1-M2,K1-K2"``: every (n, m, k) in the ranges with at least as many arcs as robots."""

    robots: tuple[int, int]
    """Fewest and most robots."""
    arcs: tuple[int, int]
    """Fewest and most arcs."""
    obstacles: tuple[int, int]
    """Fewest and most obstacles."""

    @property
    def sizes(self) -> list[tuple[int, int, int]]:
        """Every (n, m, k) of the ranges that is a valid cell (m >= n), in order."""
        (n0, n1), (m0, m1), (k0, k1) = self.robots, self.arcs, self.obstacles
        return [(n, m, k) for n in range(n0, n1 + 1) for m in range(max(m0, n), m1 + 1) for k in range(k0, k1 + 1)]

    @property
    def largest(self) -> tuple[int, int, int]:
        """The most robots, arcs and obstacles any size of the range has (what a padded row holds)."""
        return self.robots[1], self.arcs[1], self.obstacles[1]

    @property
    def fixed(self) -> tuple[int, int, int] | None:
        """(n, m, k) when the range holds one size, else None."""
        sizes = self.sizes
        return sizes[0] if len(sizes) == 1 else None

    def spec(self) -> str:
        """The ``random:`` text of this range (a plain ``random:N,M,K`` for one size)."""
        return "random:" + ",".join(f"{lo}" if lo == hi else f"{lo}-{hi}" for lo, hi in (self.robots, self.arcs, self.obstacles))


def parse_layout_range(text: str) -> LayoutRange | None:
    """``"random:N,M,K"`` or ``"random:2-4,2-8,0-4"`` (ranges of robots, arcs, obstacles, both ends included)
    -> its :class:`LayoutRange`; None when ``text`` does not start with ``random:``."""
    if not isinstance(text, str) or not text.startswith("random:"):
        return None
    match = _RANGE_RE.match(text.replace(" ", ""))
    if not match:
        raise OptionError(f"--scene {text!r}: write random:N,M,K (robots, arcs, obstacles), e.g. random:3,4,2, "
                          "or ranges for a training distribution, e.g. random:2-4,2-8,0-4")
    g = match.groups()
    pairs = [(int(g[i]), int(g[i + 1] if g[i + 1] is not None else g[i])) for i in (0, 2, 4)]
    for (lo, hi), what in zip(pairs, ("robots", "arcs", "obstacles")):
        if hi < lo:
            raise OptionError(f"--scene {text}: the {what} range {lo}-{hi} runs backwards; write it low-high")
    layouts = LayoutRange(*pairs)
    if not layouts.sizes:
        raise OptionError(f"--scene {text}: no size in the ranges has at least as many arcs as robots; widen the arcs' range")
    _check_counts(*layouts.sizes[0], f"--scene {text}")
    _check_density(*layouts.largest, GeneratorConfig(), f"--scene {text}")  # the densest cell of the range
    return layouts


def parse_random_scene(text: str) -> tuple[int, int, int] | None:
    """``"random:N,M,K"`` -> (n robots, m arcs, k obstacles); None when ``text`` does not start with ``random:``.

    A range (``random:2-4,2-8,0-4``) holds cells of several sizes, which no env holds at once: it is
    refused here with a message that says where it goes (``weldcell train --arch entity``)."""
    layouts = parse_layout_range(text)
    if layouts is None:
        return None
    if layouts.fixed is None:
        raise OptionError(f"--scene {text}: a range of sizes is a training distribution for a size-free policy "
                          "(weldcell train --arch entity --scene ...); an env or a single evaluation holds one size: "
                          "give random:N,M,K")
    return layouts.fixed


def _check_counts(n: int, m: int, k: int, where: str) -> None:
    if n < 2:
        raise OptionError(f"{where}: {n} robot(s); the cell needs at least 2 robots")
    if m < n:
        raise OptionError(f"{where}: {m} arc(s) for {n} robots; the task needs at least as many arcs as robots")
    if k < 0:
        raise OptionError(f"{where}: {k} obstacles; give a number >= 0")


def generate_scene(
    n_robots: int, n_arcs: int, n_obstacles: int, seed: int = 0, config: GeneratorConfig | None = None
) -> mujoco.MjSpec:
    """A random valid cell with ``n_robots`` robots, ``n_arcs`` arcs and ``n_obstacles`` obstacles.

    Deterministic per ``seed``. Raises OptionError when the counts are
    impossible or the layout does not fit in the workspace.
    """
    cfg = config or GeneratorConfig()
    where = f"generate --robots {n_robots} --arcs {n_arcs} --obstacles {n_obstacles}"
    _check_counts(n_robots, n_arcs, n_obstacles, where)
    _check_density(n_robots, n_arcs, n_obstacles, cfg, where)
    rng = np.random.default_rng(seed)
    for _ in range(cfg.layouts):
        layout = _draw_layout(rng, n_robots, n_arcs, n_obstacles, cfg)
        if layout is not None and n_obstacles and cfg.obstacle_in_way > 0.0 and rng.random() < cfg.obstacle_in_way:
            layout = _block_a_way(rng, *layout, cfg)
        if layout is not None and _reachable(*layout, cfg):
            return _build_spec(*layout, cfg, name=f"weldcell_random_{n_robots}_{n_arcs}_{n_obstacles}_seed{seed}")
    raise OptionError(
        f"{where} --seed {seed}: could not fit the layout in the workspace after {cfg.layouts} tries; "
        "use fewer or smaller arcs and obstacles"
    )


MAX_PACKING = 0.5
"""Random sequential placement fills at most about half the plane (the jamming limit of discs is
0.547), so a layout whose keep-out areas need more than this fraction of the workspace never fits."""


def _check_density(n: int, m: int, k: int, cfg: GeneratorConfig, where: str) -> None:
    """Refuse at once the counts whose keep-out areas cannot fit, instead of drawing for minutes.

    Each seam with half its gap around it (a capsule of the shortest seam length), each robot start
    with half its gap, and each obstacle grown by half its gap must not overlap, so their areas add up.
    """
    side = 2.0 * (WORKSPACE_HALF_M - cfg.inset_m)
    g_arc, g_robot = cfg.arc_gap_m / 2, cfg.robot_gap_m / 2
    arcs = m * (cfg.arc_length_m[0] * 2 * g_arc + math.pi * g_arc**2)
    robots = n * math.pi * g_robot**2
    obstacles = k * math.pi * (cfg.obstacle_radius_m[0] + cfg.obstacle_gap_m / 2) ** 2
    needed = (arcs + robots + obstacles) / (side + 2 * g_arc) ** 2
    if needed > MAX_PACKING:
        raise OptionError(
            f"{where}: the seams, robots and obstacles need {needed:.0%} of the workspace at the generator's "
            f"spacings, more than the {MAX_PACKING:.0%} random placement can fill; use fewer arcs, robots or "
            "obstacles (or write the cell by hand)"
        )


def random_scene(n_robots: int, n_arcs: int, n_obstacles: int, seed: int = 0, config: GeneratorConfig | None = None):
    """:func:`generate_scene`, validated into a :class:`weldcell.scene.Scene`."""
    from weldcell.scene import scene_from_spec

    return scene_from_spec(generate_scene(n_robots, n_arcs, n_obstacles, seed, config))


def write_scene(spec: mujoco.MjSpec, path: str | Path) -> Path:
    """Write ``spec`` as one self-contained MJCF file; returns the path."""
    path = Path(path)
    try:
        xml = spec.to_xml()
    except ValueError as exc:
        raise SceneError(f"{path}: MuJoCo cannot write the scene: {' '.join(str(exc).split())}") from None
    xml = _motors_as_motor(spec, xml)
    header = (
        "<!-- weldcell scene generated by weldcell.generator (robots robot_ID, obstacles obstacle_ID,\n"
        "     arcs arc_ID_start / arc_ID_end); edit freely, then check with `weldcell scene check FILE`. -->\n"
    )
    try:
        atomic_write(path, lambda f: f.write((header + xml).encode()))
    except OSError as exc:
        raise SceneError(f"{path}: cannot write the scene ({exc.strerror}); pick a writable --out path") from None
    return path


def _motors_as_motor(spec: mujoco.MjSpec, xml: str) -> str:
    """Write plain force actuators as ``<motor>`` (MjSpec writes ``<general>``), as the convention reads."""
    for act in spec.actuators:
        plain = (
            act.gaintype == mujoco.mjtGain.mjGAIN_FIXED
            and act.biastype == mujoco.mjtBias.mjBIAS_NONE
            and act.dyntype == mujoco.mjtDyn.mjDYN_NONE
            and act.gainprm[0] == 1.0
            and not np.any(act.gainprm[1:])
            and not np.any(act.biasprm)
        )
        if plain and act.name:
            xml = xml.replace(f'<general name="{act.name}"', f'<motor name="{act.name}"')
    try:
        mujoco.MjSpec.from_string(xml)
    except ValueError:
        return spec.to_xml()  # keep MuJoCo's own rendering if the shorthand does not parse
    return xml


# --- sampling ---------------------------------------------------------------


def _draw_layout(rng: np.random.Generator, n: int, m: int, k: int, cfg: GeneratorConfig):
    """(robots (n,2), arc starts (m,2), arc ends (m,2), obstacle centres (k,2), radii (k,)) or None."""
    half = WORKSPACE_HALF_M - cfg.inset_m
    rr = cfg.robot_radius_m
    centers, radii = [], []
    for _ in range(k):
        for _ in range(cfg.tries):
            r = round(float(rng.uniform(*cfg.obstacle_radius_m)), 3)
            lim = _obstacle_limit(r, cfg)
            c = _round(rng.uniform(-lim, lim, 2))
            if _apart_from_obstacles(c, r, centers, radii, cfg):
                centers.append(c)
                radii.append(r)
                break
        else:
            return None
    centers_a = np.array(centers, float).reshape(-1, 2)
    keep_out = np.array(radii, float) + rr + cfg.clearance_m
    starts, ends = [], []
    for _ in range(m):
        for _ in range(cfg.tries):
            a = _round(rng.uniform(-half, half, 2))
            angle = rng.uniform(-math.pi, math.pi)
            b = _round(a + rng.uniform(*cfg.arc_length_m) * np.array([math.cos(angle), math.sin(angle)]))
            if np.any(np.abs(b) > half):
                continue
            if np.any(segment_clearance(a, b, centers_a, keep_out) < 0):
                continue
            if all(segment_distance(a, b, s, e) >= cfg.arc_gap_m for s, e in zip(starts, ends)):
                starts.append(a)
                ends.append(b)
                break
        else:
            return None
    robots: list[np.ndarray] = []
    for _ in range(n):
        for _ in range(cfg.tries):
            p = _round(rng.uniform(-half, half, 2))
            if len(centers) and np.any(np.linalg.norm(centers_a - p, axis=1) < keep_out):
                continue
            if any(np.linalg.norm(p - q) < cfg.robot_gap_m for q in robots):
                continue
            if any(point_segment_distance(p, s, e) < cfg.robot_gap_m for s, e in zip(starts, ends)):
                continue
            robots.append(p)
            break
        else:
            return None
    return np.array(robots), np.array(starts), np.array(ends), centers_a, np.array(radii, float)


def _block_a_way(rng: np.random.Generator, robots, starts, ends, centers, radii, cfg: GeneratorConfig):
    """The layout with one obstacle moved across a robot's straight way to its nearest seam start, or None.

    The new centre lies on that way, at least the obstacle's keep-out from both ends, offset sideways by up
    to half its radius, so the straight line crosses the obstacle; every other rule of :func:`_draw_layout`
    still holds (workspace, gaps between obstacles, seams' and starts' clearance).
    """
    rr = cfg.robot_radius_m
    keep_out = radii + rr + cfg.clearance_m
    for _ in range(cfg.tries // 10):
        robot, obstacle = robots[rng.integers(len(robots))], int(rng.integers(len(radii)))
        target = starts[np.argmin(np.linalg.norm(starts - robot, axis=1))]
        way = target - robot
        length, keep = float(np.linalg.norm(way)), float(keep_out[obstacle])
        if length < 2.0 * keep:
            continue
        along, side = way / length, np.array([-way[1], way[0]]) / length
        c = _round(robot + rng.uniform(keep, length - keep) * along + rng.uniform(-0.5, 0.5) * radii[obstacle] * side)
        others = np.arange(len(radii)) != obstacle
        if np.any(np.abs(c) > _obstacle_limit(radii[obstacle], cfg)):
            continue
        if not _apart_from_obstacles(c, radii[obstacle], centers[others], radii[others], cfg):
            continue
        if np.any(np.linalg.norm(robots - c, axis=1) < keep):
            continue
        if any(segment_clearance(a, b, c[None], keep_out[obstacle : obstacle + 1])[0] < 0 for a, b in zip(starts, ends)):
            continue
        moved = centers.copy()
        moved[obstacle] = c
        return robots, starts, ends, moved, radii
    return None


def _obstacle_limit(radius: float, cfg: GeneratorConfig) -> float:
    """How far from the workspace's centre (per axis) an obstacle's centre may lie: a robot-sized passage to
    the walls stays, so obstacles never seal off a corner."""
    return WORKSPACE_HALF_M - radius - 2 * (cfg.robot_radius_m + cfg.clearance_m)


def _apart_from_obstacles(c: np.ndarray, radius: float, centers, radii, cfg: GeneratorConfig) -> bool:
    """An obstacle at ``c`` keeps the generator's gap from every obstacle of ``centers``/``radii``, so robots pass between."""
    return all(np.linalg.norm(c - c2) >= radius + r2 + cfg.obstacle_gap_m for c2, r2 in zip(centers, radii))


def _round(x: np.ndarray) -> np.ndarray:
    # Positions are written with 4 decimals; check the values the file will hold.
    return np.round(x, 4)


def _reachable(robots, starts, ends, centers, radii, cfg: GeneratorConfig) -> bool:
    """Every robot start and seam end reaches every seam start around the obstacles (planner inflation)."""
    points = np.concatenate([robots, starts, ends])
    inflated = radii + cfg.robot_radius_m + cfg.planner_margin_m
    half = WORKSPACE_HALF_M - cfg.robot_radius_m - cfg.planner_margin_m
    dist = TangentGraph(points, centers, inflated, (-half, half)).distances()
    n, m = len(robots), len(starts)
    sources = np.r_[0:n, n + m : n + 2 * m]
    return bool(np.isfinite(dist[np.ix_(sources, np.arange(n, n + m))]).all())


# --- building the spec --------------------------------------------------------


def _base_spec(name: str) -> mujoco.MjSpec:
    """The bundled cell (options, floor, walls, camera ``top``, materials) with nothing in it."""
    common = ASSETS_DIR / "common"
    includes = "".join(f'<include file="{common / f}"/>' for f in ("visual.xml", "materials.xml", "cell.xml"))
    spec = mujoco.MjSpec.from_string(f'<mujoco model="{name}">{includes}</mujoco>')
    spec.modelname = name
    return spec


def _build_spec(robots, starts, ends, centers, radii, cfg: GeneratorConfig, name: str) -> mujoco.MjSpec:
    spec = _base_spec(name)
    robot_class = spec.find_default("robot")
    world = spec.worldbody
    for i, p in enumerate(robots):
        robot = naming.robot_body(i)
        body = world.add_body(name=robot, pos=[float(p[0]), float(p[1]), 0.02])
        for axis_name, axis in (("x", [1, 0, 0]), ("y", [0, 1, 0])):
            body.add_joint(default=robot_class, name=f"{robot}_{axis_name}", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis)
        body.add_geom(default=robot_class, name=robot, type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[cfg.robot_radius_m, 0, 0], mass=1.0)
    for k, (c, r) in enumerate(zip(centers, radii)):
        world.add_geom(
            name=naming.obstacle_geom(k),
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[float(r), 0.05, 0],
            pos=[float(c[0]), float(c[1]), 0.05],
            material="obstacle",
        )
    for j, (a, b) in enumerate(zip(starts, ends), start=1):
        for which, q in (("start", a), ("end", b)):
            world.add_site(name=naming.arc_site(j, which), pos=[float(q[0]), float(q[1]), 0.02], size=[0.015, 0, 0], material="arc_site")
    for i in range(len(robots)):
        for axis_name in ("x", "y"):
            joint = f"{naming.robot_body(i)}_{axis_name}"
            spec.add_actuator(
                default=robot_class,
                name=joint,
                target=joint,
                trntype=mujoco.mjtTrn.mjTRN_JOINT,
                ctrlrange=[-1.0, 1.0],
                ctrllimited=mujoco.mjtLimited.mjLIMITED_TRUE,
            )
    return spec
