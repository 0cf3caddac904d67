"""The welding Task (dm_control style) and :func:`load`.

Data path per control step::

    action -> before_step (validate, clip, ignore welding robots, welders heavy,
              record the substeps when a contact or capture is possible)
           -> WeldPhysics.step (substeps, eq. 1 saturation)
           -> after_step: welding.advance / welding.capture along the substep path,
              snap welders to their seams, collisions (end of step or any substep)
              and path length, rewards eqs. (2)-(5)
           -> get_observation (local rows + per-step extras)

``control.Environment`` owns the time limit: truncation at 200 steps keeps
discount 1; welding every arc is a real terminal state with discount 0, also
on the last step (:class:`WeldEnvironment`). Captures happen in control steps
only, never during ``reset()``.
"""

from __future__ import annotations

import collections
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import dm_env
import numpy as np
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from weldcell import rewards, welding
from weldcell.actions import validate_forces
from weldcell.errors import OptionError, UnknownOptionError
from weldcell.observations import LocalObserver
from weldcell.physics import WeldPhysics
from weldcell.scene import Scene, load_scene
from weldcell.snapshot import CellSnapshot, read_only


@dataclass
class TaskConfig:
    """Every task option; each is a keyword of :func:`weldcell.load` and a CLI flag."""

    weights: tuple[float, float, float] | str = (1.0, 1.0, 1.0)
    """Reward weights (k1, k2, k3) of eq. (2), or a preset name: equal, weld, distance, collision."""
    capture_radius_m: float = 0.05
    """A free robot starts welding an arc when its centre is this close to the arc's start."""
    weld_speed_mps: float = 0.1
    """Constant speed along the seam while welding (assumption 1)."""
    sensing_radius_m: float = 0.5
    """Neighbours and obstacles farther than this are masked out of a robot's observation."""
    start_jitter_m: float = 0.0
    """Each episode, robots start uniformly within +-this of their file position (per axis)."""
    time_limit_steps: int = 200
    """Episode length in control steps before truncation (the paper's 200 step iterations)."""
    control_timestep_s: float = 0.1
    """Seconds per control step; the physics timestep (0.01 s in the bundled scenes) divides it."""
    robot_collision_penalty: bool = True
    """Add -1 to r_c (eq. 5) when a robot touches another robot."""
    clearance_margin_m: float = 0.0
    """r_c (eq. 5) already fires this close to contact (||p_i - p_Ok|| <= D_i + D_m + margin); 0 is the paper's test.

    A safety margin for training: the collision flags in ``info`` and every
    reported metric always use the exact contact test."""
    idle_motion_penalty: float = 0.0
    """r_d (eq. 4) of a free robot once no arc is claimable becomes -this * its speed (m/s) instead of 0; 0 is the paper."""
    velocity_limit_mps: float = 1.0
    """Per-axis speed limit of eq. (1)."""
    team_reward: bool = False
    """Return one scalar reward per step, the sum of the robots' eq. (2) rewards (for single-agent dm_env users,
    e.g. Shimmy's DmControlCompatibilityV0); False returns the (n,) per-robot rewards."""

    def __post_init__(self) -> None:
        if isinstance(self.weights, str):
            if self.weights not in rewards.WEIGHT_PRESETS:
                raise OptionError(
                    f"weights={_plain(self.weights)} is not a preset; use one of {', '.join(rewards.WEIGHT_PRESETS)} or k1,k2,k3"
                )
            self.weights = rewards.WEIGHT_PRESETS[self.weights]
        try:
            weights = tuple(float(w) for w in self.weights)
        except (TypeError, ValueError):
            raise OptionError(f"weights={_plain(self.weights)}: give three numbers k1,k2,k3 or a preset name") from None
        if len(weights) != 3 or not all(np.isfinite(weights)):
            raise OptionError(f"weights={_plain(self.weights)}: give three finite numbers k1,k2,k3")
        if min(weights) < 0:
            # k2 and k3 scale penalties (r_d, r_c <= 0): a negative weight would reward distance or contact.
            raise OptionError(f"weights={_plain(self.weights)}: the weights of eq. (2) must be >= 0")
        self.weights = weights
        for name in ("capture_radius_m", "weld_speed_mps", "control_timestep_s", "velocity_limit_mps"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value > 0):
                raise OptionError(f"{name}={_plain(value)}: must be a positive number")
        for name in ("sensing_radius_m", "start_jitter_m", "clearance_margin_m", "idle_motion_penalty"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise OptionError(f"{name}={_plain(value)}: must be a number >= 0")
        for name in ("robot_collision_penalty", "team_reward"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise OptionError(f"{name}={_plain(getattr(self, name))}: must be True or False")
        if not isinstance(self.time_limit_steps, int) or self.time_limit_steps < 1:
            raise OptionError(f"time_limit_steps={_plain(self.time_limit_steps)}: must be a whole number >= 1")

    @classmethod
    def from_options(cls, **options) -> TaskConfig:
        """The config for keyword options; an unknown keyword raises a TypeError, as Python's own calls do."""
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(options) - set(names))
        if unknown:
            # Python's wording ("got an unexpected keyword argument 'x'"): clients such as TorchRL's GymEnv
            # probe optional keywords and look for exactly this TypeError.
            raise UnknownOptionError(
                f"weldcell got an unexpected keyword argument '{unknown[0]}'; the task options are {', '.join(names)}"
            )
        return cls(**options)


def _plain(value) -> str:
    """A value as a user wrote it: 0.5 and (1.0, 2.0), not np.float64(0.5)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, (tuple, list)):
        return "(" + ", ".join(_plain(v) for v in value) + ")"
    return repr(value)


class WeldingTask(base.Task):
    """Multi-robot arc welding: the state machine, rewards and local observations."""

    def __init__(
        self, scene: Scene, config: TaskConfig | None = None, random=None, random_layout: tuple[int, int, int] | None = None
    ) -> None:
        super().__init__(random=random)
        self.config = config or TaskConfig()
        self.random_layout = random_layout
        """(n, m, k) when every episode draws a fresh generated layout (``scene="random:N,M,K"``)."""
        self._adopt_scene(scene)
        # Every observation entry is a position inside the walls, a difference of two (<= the workspace's
        # extent), a speed or a difference of speeds, a 0/1 flag, a progress in [0, 1] or a radius, so this
        # bound holds (the adapters' Box spaces, the dm_env spec).
        ws = scene.workspace
        speed = max(self.config.velocity_limit_mps, self.config.weld_speed_mps)
        self.observation_bound = float(max(ws.max_abs_m, ws.width_m, ws.height_m, 2.0 * speed, 2.0) + 1.0)
        # Farthest a robot can get in one control step (per-axis speed limit, or the weld speed): beyond
        # this from anything it can touch or capture, a step needs no substep-by-substep look.
        self._reach_m = max(np.sqrt(2.0) * self.config.velocity_limit_mps, self.config.weld_speed_mps) * self.config.control_timestep_s
        self._zero = np.zeros(self.n_robots)
        self._reset_episode_stats(self.robot_starts)

    def _adopt_scene(self, scene: Scene) -> None:
        """Read the layout the task needs from a scene (at start, and per episode for random layouts)."""
        self.scene = scene
        self.n_robots, self.n_arcs = len(scene.robots), len(scene.arcs)
        self.geometry = welding.ArcGeometry.from_arcs(scene.arcs)
        self.robot_radii = np.array([r.radius_m for r in scene.robots])
        self.robot_starts = np.array([r.start for r in scene.robots], float)
        self.obstacle_centers = np.array([o.center for o in scene.obstacles], float).reshape(-1, 2)
        self.obstacle_radii = np.array([o.radius_m for o in scene.obstacles], float)
        self.observer = LocalObserver(
            self.geometry, self.robot_radii, self.obstacle_centers, self.obstacle_radii, self.config.sensing_radius_m
        )

    # --- episode ------------------------------------------------------------

    def _reset_episode_stats(self, positions: np.ndarray) -> None:
        self.state = welding.WeldState.initial(self.n_robots, self.n_arcs)
        self.positions = positions.copy()
        self.velocities = np.zeros_like(positions)
        self.proximity = self.observer.proximity(self.positions, self.velocities)
        self.path_length_m = np.zeros(self.n_robots)
        self.obstacle_hit = np.zeros(self.n_robots, bool)
        self.robot_hit = np.zeros(self.n_robots, bool)
        self.reward_terms = {"weld": self._zero, "distance": self._zero, "collision": self._zero}
        self.rewards = self._zero
        self.events: list[tuple[str, int, int]] = []
        """(kind, robot, arc) with kind 'capture' or 'weld', for this step."""

    def initialize_episode(self, physics: WeldPhysics) -> None:
        if self.random_layout is not None:
            from weldcell.generator import random_scene

            scene = random_scene(*self.random_layout, seed=int(self.random.randint(2**31 - 1)))
            physics.adopt_layout(scene)
            self._adopt_scene(scene)
        positions = self._jittered_starts()
        physics.set_robot_positions(positions)
        physics.set_robot_velocities(np.zeros_like(positions))
        physics.set_robot_forces(np.zeros(2 * self.n_robots))
        physics.set_welding(np.zeros(self.n_robots, bool))
        self._reset_episode_stats(positions)
        # No super().initialize_episode(): dm_control's runs after_step, which would capture an arc whose
        # disc a robot starts in during reset(). Captures happen in control steps only.

    def _jittered_starts(self) -> np.ndarray:
        jitter = self.config.start_jitter_m
        if jitter == 0:
            return self.robot_starts.copy()
        lim = 1.0 - self.robot_radii[:, None]
        for _ in range(100):
            p = np.clip(self.robot_starts + self.random.uniform(-jitter, jitter, self.robot_starts.shape), -lim, lim)
            prox = self.observer.proximity(p, np.zeros_like(p))
            if not (
                rewards.obstacle_contacts(prox.d_obstacle, self.robot_radii, self.obstacle_radii).any()
                or rewards.robot_contacts(prox.d_neighbour, self.robot_radii, self.observer.others).any()
            ):
                return p
        raise OptionError(f"start_jitter_m={jitter}: could not place the robots without overlap in 100 tries; use less jitter")

    # --- step ---------------------------------------------------------------

    def before_step(self, action, physics: WeldPhysics) -> None:
        n = self.n_robots
        u = validate_forces(action, [(2 * n,), (n, 2)]).reshape(-1)
        u = np.clip(u, -1.0, 1.0)
        is_welding = self.state.robot_arc != welding.FREE
        # Welding robots move along the seam on their own (assumption 1): their actions are ignored,
        # and they are heavy, so nobody drives through them.
        u.reshape(-1, 2)[is_welding] = 0.0
        physics.set_robot_forces(u)
        physics.set_welding(is_welding)
        physics.record_substeps = self._contact_or_capture_possible()

    def _contact_or_capture_possible(self) -> bool:
        """Whether some robot may touch something or capture an arc start within this control step.

        Judged on the distances at the end of the last step: a robot moves at most ``_reach_m`` per
        step (two robots twice that towards each other). When nothing is that close, the physics
        steps in as few calls as it can; otherwise it records every substep (contacts, swept capture).
        """
        prox, reach = self.proximity, self._reach_m + 1e-9
        if self.n_arcs and (prox.d_start <= self.config.capture_radius_m + reach).any():
            return True
        # The contact tests of eq. (5) with the reach as their margin.
        if rewards.obstacle_contacts(prox.d_obstacle, self.robot_radii, self.obstacle_radii, reach).any():
            return True
        return bool(rewards.robot_contacts(prox.d_neighbour, self.robot_radii, self.observer.others, 2.0 * reach).any())

    def after_step(self, physics: WeldPhysics) -> None:
        cfg, state, g = self.config, self.state, self.geometry
        positions = physics.robot_positions()
        events = [("weld", r, a) for r, a in welding.advance(state, g, cfg.control_timestep_s, cfg.weld_speed_mps)]
        finished = [r for _, r, _ in events]
        if finished:
            # Free again, standing still at the end point.
            positions[finished] = g.ends[[a for _, _, a in events]]
            physics.set_robot_positions(positions[finished], finished)
            physics.set_robot_velocities(np.zeros((len(finished), 2)), finished)
        path = physics.substep_positions
        # Capture along the path of this step (a robot passing over a start at speed captures it).
        d_start = g.start_distances(positions) if path is None else g.swept_start_distances(path)
        captured = welding.capture(state, d_start, cfg.capture_radius_m)
        events += [("capture", r, a) for r, a in captured]
        welders = np.flatnonzero(state.robot_arc != welding.FREE)
        if welders.size:
            # Welders ride their seam exactly: snap to the point given by progress, at weld speed.
            arcs = state.robot_arc[welders]
            positions[welders] = g.point(arcs, state.arc_progress[arcs])
            physics.set_robot_positions(positions[welders], welders)
            physics.set_robot_velocities(g.directions[arcs] * cfg.weld_speed_mps, welders)
        self.events = events
        step = positions - self.positions
        self.path_length_m = self.path_length_m + np.hypot(step[:, 0], step[:, 1])
        self.positions = positions
        self.velocities = physics.robot_velocities()
        self.proximity = prox = self.observer.proximity(positions, self.velocities)

        # Rewards, eqs. (2)-(5). A contact counts when the robots touch at the end of the step or MuJoCo
        # found them touching at any substep (a graze between two control steps is still a collision).
        self.obstacle_hit = rewards.obstacle_contacts(prox.d_obstacle, self.robot_radii, self.obstacle_radii)
        self.robot_hit = rewards.robot_contacts(prox.d_neighbour, self.robot_radii, self.observer.others)
        if path is not None:
            self.obstacle_hit |= physics.substep_obstacle_contact
            self.robot_hit |= physics.substep_robot_contact
        is_welding = state.robot_arc != welding.FREE
        r_w = rewards.welding_reward(is_welding)
        claimable = welding.claimable(state)
        r_d = rewards.distance_reward(prox.d_start, is_welding, claimable)
        if cfg.idle_motion_penalty > 0.0:
            speed = np.hypot(self.velocities[:, 0], self.velocities[:, 1])
            r_d = r_d + rewards.idle_motion_reward(speed, is_welding, claimable, cfg.idle_motion_penalty)
        near_obstacle, near_robot = self.obstacle_hit, self.robot_hit
        if cfg.clearance_margin_m > 0.0:  # r_c with a safety margin; the hit flags above stay exact contacts
            margin = cfg.clearance_margin_m
            near_obstacle = self.obstacle_hit | rewards.obstacle_contacts(prox.d_obstacle, self.robot_radii, self.obstacle_radii, margin)
            near_robot = self.robot_hit | rewards.robot_contacts(prox.d_neighbour, self.robot_radii, self.observer.others, margin)
        r_c = rewards.collision_reward(near_obstacle, near_robot, cfg.robot_collision_penalty)
        self.reward_terms = {"weld": r_w, "distance": r_d, "collision": r_c}
        self.rewards = rewards.total_reward(cfg.weights, r_w, r_d, r_c)

    def snapshot(self) -> CellSnapshot:
        """A read-only copy of the cell as it is now, for scripted policies (they never read the task itself)."""
        s, g, cfg = self.state, self.geometry, self.config
        return CellSnapshot(
            scene=self.scene,
            workspace=self.scene.workspace,
            positions=read_only(self.positions, copy=True),
            velocities=read_only(self.velocities, copy=True),
            robot_radii=read_only(self.robot_radii),
            arc_starts=read_only(g.starts),
            arc_ends=read_only(g.ends),
            arc_lengths=read_only(g.lengths),
            arc_directions=read_only(g.directions),
            state=welding.WeldState(
                arc_status=read_only(s.arc_status, copy=True),
                arc_robot=read_only(s.arc_robot, copy=True),
                arc_progress=read_only(s.arc_progress, copy=True),
                robot_arc=read_only(s.robot_arc, copy=True),
            ),
            obstacle_centers=read_only(self.obstacle_centers),
            obstacle_radii=read_only(self.obstacle_radii),
            capture_radius_m=float(cfg.capture_radius_m),
            weld_speed_mps=float(cfg.weld_speed_mps),
            control_timestep_s=float(cfg.control_timestep_s),
            velocity_limit_mps=float(cfg.velocity_limit_mps),
        )

    def get_reward(self, physics: WeldPhysics) -> np.ndarray | float:
        return float(self.rewards.sum()) if self.config.team_reward else self.rewards

    def get_reward_spec(self) -> specs.Array:
        if self.config.team_reward:
            return specs.Array((), np.float64, name="team reward")
        return specs.Array((self.n_robots,), np.float64, name="reward")

    def get_termination(self, physics: WeldPhysics) -> float | None:
        return 0.0 if self.state.all_welded else None

    def action_spec(self, physics: WeldPhysics) -> specs.BoundedArray:
        return specs.BoundedArray((2 * self.n_robots,), np.float64, -1.0, 1.0, name="forces (ux, uy) per robot")

    def get_observation(self, physics: WeldPhysics) -> collections.OrderedDict:
        s = self.state
        return collections.OrderedDict(
            local=self.observer(s, self.proximity),
            arc_status=s.arc_status.copy(),
            robot_arc=s.robot_arc.copy(),
            obstacle_collision=self.obstacle_hit.copy(),
            robot_collision=self.robot_hit.copy(),
            path_length_m=self.path_length_m.copy(),
        )

    def observation_spec(self, physics: WeldPhysics) -> collections.OrderedDict:
        n, m, bound = self.n_robots, self.n_arcs, self.observation_bound
        return collections.OrderedDict(
            local=specs.BoundedArray((n, self.observer.size), np.float32, -bound, bound, name="local"),
            arc_status=specs.BoundedArray((m,), np.int64, welding.UNWELDED, welding.WELDED, name="arc_status"),
            robot_arc=specs.BoundedArray((n,), np.int64, welding.FREE, m - 1, name="robot_arc"),
            obstacle_collision=specs.Array((n,), bool, name="obstacle_collision"),
            robot_collision=specs.Array((n,), bool, name="robot_collision"),
            path_length_m=specs.BoundedArray((n,), np.float64, 0.0, np.inf, name="path_length_m"),
        )


def make_task(scene: str | Path | Scene = "paper", seed=None, **task_options) -> tuple[WeldPhysics, WeldingTask]:
    from weldcell.generator import parse_random_scene, random_scene

    config = TaskConfig.from_options(**task_options)
    random_layout = parse_random_scene(scene) if isinstance(scene, str) else None
    if random_layout is not None:
        # A fresh layout every episode; this first one fixes the model's structure (n, m, k).
        scene = random_scene(*random_layout, seed=np.random.default_rng(seed).integers(2**31 - 1))
    scene = load_scene(scene)
    physics = WeldPhysics.from_scene(scene, config.velocity_limit_mps)
    substeps = config.control_timestep_s / physics.timestep()
    if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
        raise OptionError(
            f"control_timestep_s={config.control_timestep_s} is not a whole multiple of the scene's physics "
            f"timestep {physics.timestep()} s ({scene.label} <option timestep>); pick a multiple"
        )
    return physics, WeldingTask(scene, config, random=seed, random_layout=random_layout)


class WeldEnvironment(control.Environment):
    """``control.Environment`` whose reward is a vector: one entry per robot (eq. 2)."""

    def reward_spec(self) -> specs.Array:
        return self.task.get_reward_spec()

    def step(self, action) -> dm_env.TimeStep:
        timestep = super().step(action)
        # dm_control's time limit sets discount 1 even when the task ended on that very step; welding the
        # last arc on the last step is still a real terminal state (discount 0).
        if timestep.last() and timestep.discount != 0.0 and self.task.get_termination(self.physics) is not None:
            timestep = timestep._replace(discount=0.0)
        return timestep


def load(scene: str | Path | Scene = "paper", seed=None, **task_options) -> WeldEnvironment:
    """A dm_control ``control.Environment`` for a scene, like ``dm_control.suite.load``.

    ``scene`` is a bundled name (``"paper"``, ``"paper_b"``), a path to an MJCF
    file, a :class:`Scene`, or ``"random:N,M,K"`` for a freshly generated layout
    of N robots, M arcs and K obstacles every episode. ``seed`` seeds the start
    jitter and the random layouts. Keyword options are the fields of
    :class:`TaskConfig`.
    """
    physics, task = make_task(scene, seed, **task_options)
    cfg = task.config
    # Half a step short of the limit so float rounding never adds a step.
    time_limit = (cfg.time_limit_steps - 0.5) * cfg.control_timestep_s
    return WeldEnvironment(physics, task, time_limit=time_limit, control_timestep=cfg.control_timestep_s)
