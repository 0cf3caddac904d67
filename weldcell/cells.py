"""B welding cells as arrays: the one implementation of the task.

Everything the task does (SPEC §3) is written here once, as struct-of-arrays
code over a leading batch axis B: the welding state machine
(:mod:`weldcell.welding`), the rewards of eqs. (2)-(5) (:mod:`weldcell.rewards`)
with the clearance margin, the local observations
(:mod:`weldcell.observations`) and the collision flags. The envs are views
on it: the dm_control task (:mod:`weldcell.task`, hence the dm_env,
PettingZoo and Gymnasium envs) is B = 1, :func:`weldcell.vector_env` any B.

Data path per control step, every cell at once::

    actions (B, n, 2) -> apply_actions (clip, welders get no force and are heavy,
                         is a contact or capture possible this step?)
           -> CellPhysics.step (one mujoco.rollout call, K substeps, eq. 1)
           -> update: welding.advance / welding.capture along the substep path,
              snap welders to their seams, collisions (end of step or any substep)
              and path length, rewards eqs. (2)-(5)
           -> observe (local rows, (B, n, obs_dim))

Each cell has its own random stream (``numpy.random.RandomState``, as a
dm_control task has): it draws the cell's start jitter and, with
``scene="random:N,M,K"``, a fresh generated layout at each of the cell's own
resets. A cell seeded with s behaves exactly like ``weldcell.load(seed=s)``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from weldcell import rewards, welding
from weldcell.config import TaskConfig
from weldcell.errors import OptionError
from weldcell.geometry import pairwise_distances
from weldcell.observations import LocalObserver
from weldcell.physics import CellPhysics, cell_models
from weldcell.scene import Scene, load_scene
from weldcell.snapshot import CellSnapshot, read_only


def first_scene(scene: str | Path | Scene, seed=None) -> tuple[Scene, tuple[int, int, int] | None]:
    """The scene to build the model from, and (n, m, k) when every episode draws a generated layout."""
    from weldcell.generator import TRAIN_LAYOUT_SEEDS, parse_random_scene, random_scene

    layout = parse_random_scene(scene) if isinstance(scene, str) else None
    if layout is not None:
        # This first layout only fixes the model's structure (n, m, k); every reset draws its own.
        seed = None if isinstance(seed, np.random.RandomState) else seed
        seeds = TRAIN_LAYOUT_SEEDS
        return random_scene(*layout, seed=int(np.random.default_rng(seed).integers(seeds.start, seeds.stop))), layout
    return load_scene(scene), None


def substeps_per_step(config: TaskConfig, timestep_s: float, label: str) -> int:
    """Physics substeps per control step; refuses a control step that is not a whole multiple."""
    substeps = config.control_timestep_s / timestep_s
    if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
        raise OptionError(
            f"control_timestep_s={config.control_timestep_s} is not a whole multiple of the scene's physics "
            f"timestep {timestep_s} s ({label} <option timestep>); pick a multiple"
        )
    return int(round(substeps))


class WeldCells:
    """B independent copies of one welding cell, stepped together (arrays with a leading axis B).

    Args:
        scene: the first scene (from :func:`first_scene`).
        config: the task options.
        rngs: one random stream per cell (its length is B).
        random_layout: (n, m, k) to draw a generated layout at every reset of a cell.
        model: the compiled model of cell 0 (the dm_control physics' own model for B = 1);
            the other cells get copies.
        threads: rollout threads (default: every core, none for B = 1).
    """

    def __init__(
        self,
        scene: Scene,
        config: TaskConfig,
        rngs: list[np.random.RandomState],
        random_layout: tuple[int, int, int] | None = None,
        model=None,
        threads: int | None = None,
    ) -> None:
        self.config = cfg = config
        self.rngs = rngs
        self.random_layout = random_layout
        self.num_cells = B = len(rngs)
        model = scene.compile() if model is None else model
        substeps = substeps_per_step(cfg, model.opt.timestep, scene.label)
        self.scenes = [scene] * B
        """Each cell's current layout."""
        self.physics = CellPhysics(cell_models(model, B), self.scenes, substeps, cfg.velocity_limit_mps, threads)
        self.n_robots, self.n_arcs, self.n_obstacles = n, m, k = len(scene.robots), len(scene.arcs), len(scene.obstacles)
        self.robot_radii = np.zeros((B, n))
        self.robot_starts = np.zeros((B, n, 2))
        self.arc_starts, self.arc_ends = np.zeros((B, m, 2)), np.zeros((B, m, 2))
        self.obstacle_centers, self.obstacle_radii = np.zeros((B, k, 2)), np.zeros((B, k))
        for b in range(B):
            self._read_layout(b, scene)
        self.observer = LocalObserver(
            self.arc_starts, self.arc_ends, self.robot_radii, self.obstacle_centers, self.obstacle_radii, cfg.sensing_radius_m
        )
        self.others = self.observer.others
        # Farthest a robot can get in one control step (per-axis speed limit, or the weld speed): beyond
        # this from anything it can touch or capture, a step needs no substep-by-substep look.
        self._reach_m = max(np.sqrt(2.0) * cfg.velocity_limit_mps, cfg.weld_speed_mps) * cfg.control_timestep_s
        self._derive_from_layout()  # the observer read the layout when it was built
        # Every observation entry is a position inside the walls, a difference of two (<= the workspace's
        # extent), a speed or a difference of speeds, a 0/1 flag, a progress in [0, 1] or a radius, so this
        # bounds them all with room to spare.
        ws = scene.workspace
        speed = max(cfg.velocity_limit_mps * np.sqrt(2.0), cfg.weld_speed_mps)
        self.observation_bound = float(max(ws.max_abs_m, ws.width_m, ws.height_m, 2.0 * speed, 2.0) + 1.0)
        self.time_stages = False
        """Accumulate wall seconds per stage of :meth:`step` into :attr:`stage_seconds` (benchmarks)."""
        self.stage_seconds: dict[str, float] = {}
        """Cumulative seconds per stage ("actions", "physics", "state machine", "rewards", "observations")."""
        self._clock = 0.0
        self._start_episode_stats()

    # --- layouts ---------------------------------------------------------------

    def _read_layout(self, b: int, scene: Scene) -> None:
        self.scenes[b] = scene
        self.robot_radii[b] = [r.radius_m for r in scene.robots]
        self.robot_starts[b] = [r.start for r in scene.robots]
        self.arc_starts[b] = np.array([a.start for a in scene.arcs], float).reshape(-1, 2)
        self.arc_ends[b] = np.array([a.end for a in scene.arcs], float).reshape(-1, 2)
        self.obstacle_centers[b] = np.array([o.center for o in scene.obstacles], float).reshape(-1, 2)
        self.obstacle_radii[b] = [o.radius_m for o in scene.obstacles]

    def set_layout(self, b: int, scene: Scene) -> None:
        """Cell ``b`` takes layout ``scene`` (same structure): model, layout arrays, observer."""
        self.physics.adopt_layout(b, scene)
        self._read_layout(b, scene)
        self._layout_changed()

    def _layout_changed(self) -> None:
        self.observer.set_layout(self.arc_starts, self.arc_ends, self.robot_radii, self.obstacle_centers, self.obstacle_radii)
        self._derive_from_layout()

    def _derive_from_layout(self) -> None:
        """The arrays the step derives from the layout arrays: arc geometry, contact distances, near thresholds."""
        self.geometry = welding.ArcGeometry(self.arc_starts, self.arc_ends)
        # D_i + D_m and D_i + D_j of eq. (5), per cell: constant until the layout changes.
        self._obstacle_contact = rewards.obstacle_contact_distance(self.robot_radii, self.obstacle_radii)
        self._robot_contact = rewards.robot_contact_distance(self.robot_radii, self.others)
        # The same tests with the reach of one step as margin (two robots: twice the reach).
        reach = self._reach_m + 1e-9
        self._obstacle_near = self._obstacle_contact + reach
        self._robot_near = self._robot_contact + 2.0 * reach
        self._start_near = self.config.capture_radius_m + reach

    # --- episodes ----------------------------------------------------------------

    def _start_episode_stats(self) -> None:
        B, n, m = self.num_cells, self.n_robots, self.n_arcs
        self.state = welding.WeldState.initial(n, m, (B,))
        """The welding state machine of every cell."""
        self.positions = self.robot_starts.copy()
        """(B, n, 2) robot centres at the end of the last step."""
        self.velocities = np.zeros((B, n, 2))
        self.path_length_m = np.zeros((B, n))
        """(B, n) distance each robot travelled this episode (metres, end-of-step positions)."""
        self.obstacle_hit = np.zeros((B, n), bool)
        """(B, n) robot touched an obstacle in the last step (at its end or at any substep)."""
        self.robot_hit = np.zeros((B, n), bool)
        """(B, n) robot touched another robot in the last step (at its end or at any substep)."""
        self.rewards = np.zeros((B, n))
        """(B, n) eq. (2) per robot for the last step."""
        self.reward_terms = {name: np.zeros((B, n)) for name in ("weld", "distance", "collision")}
        """r_w, r_d, r_c (eqs. 3-5) per robot for the last step."""
        self.finished_arc = np.full((B, n), welding.FREE, np.int64)
        """(B, n) the arc each robot finished welding in the last step, -1 for none."""
        self.captured_arc = np.full((B, n), welding.FREE, np.int64)
        """(B, n) the arc each robot started welding in the last step, -1 for none."""
        self.steps = np.zeros(B, np.int64)
        """(B,) control steps since each cell's reset."""
        self.is_welding = np.zeros((B, n), bool)
        """(B, n) robot i is welding (sa(i, t) of eq. 4), after the last step."""
        self.applied_forces = np.zeros((B, n, 2))
        """(B, n, 2) the forces of the last step: the actions clipped to [-1, 1], zero for the robots that welded."""
        self.potential = np.zeros((B, n))
        """(B, n) Φ of eq. (4) at the current state (with distance_potential_gamma > 0): minus the distance to the nearest claimable start."""
        self._nobody = np.zeros((B, n), bool)
        self.ignored_actions = self._nobody
        """(B, n) the robots whose action the last step ignored: they were welding when it began."""
        self.terminated = np.zeros(B, bool)
        """(B,) every arc of the cell is welded (a real terminal state)."""
        self._weld_changed = True  # someone started or finished welding (or a cell reset) since it was last read
        self.proximity = self.observer.proximity(self.positions, self.velocities)
        self._start: np.ndarray | None = None
        self._capture_possible = True
        self._claimable: np.ndarray | None = None
        self._no_pairs = (np.zeros(0, np.int64),) * 3
        self._no_arc = np.full((B, n), welding.FREE, np.int64)
        self._no_arc.setflags(write=False)
        self._any_welding = False

    def reset(self, cells: np.ndarray | None = None, layout_seeds: list[int] | None = None) -> None:
        """Start a new episode in cells ``cells`` (an index array; all by default).

        Per cell, from its own random stream: a fresh layout (``random:`` scenes; a generator seed drawn
        from ``TRAIN_LAYOUT_SEEDS``, or the cell's entry of ``layout_seeds``, e.g. the held-out split's)
        and the start jitter. Captures happen in control steps only, never here.
        """
        cells = np.arange(self.num_cells) if cells is None else np.asarray(cells, np.int64).reshape(-1)
        if cells.size == 0:
            return
        if layout_seeds is not None and (self.random_layout is None or len(layout_seeds) != cells.size):
            raise OptionError(f"layout seeds are for random: scenes, one per cell reset ({cells.size}); got "
                              f"{len(layout_seeds)} for {'a random' if self.random_layout else 'a fixed'} scene")
        if self.random_layout is not None:
            from weldcell.generator import TRAIN_LAYOUT_SEEDS, GeneratorConfig, random_scene

            generator = GeneratorConfig(obstacle_in_way=float(self.config.obstacles_in_the_way))

            for i, b in enumerate(cells.tolist()):
                seed = (int(self.rngs[b].randint(TRAIN_LAYOUT_SEEDS.start, TRAIN_LAYOUT_SEEDS.stop)) if layout_seeds is None
                        else int(layout_seeds[i]))
                scene = random_scene(*self.random_layout, seed=seed, config=generator)
                self.physics.adopt_layout(b, scene)
                self._read_layout(b, scene)
            self._layout_changed()
        starts = np.stack([self._jittered_starts(b) for b in cells.tolist()])
        self.physics.restart(cells, starts)
        self.state.restart(cells)
        # New arrays, not writes into the old ones: what a caller kept from the last step stays as it was.
        def fresh(array: np.ndarray, value) -> np.ndarray:
            array = array.copy()
            array[cells] = value
            return array

        self.positions = fresh(self.positions, starts)
        self.velocities = fresh(self.velocities, 0.0)
        self.path_length_m = fresh(self.path_length_m, 0.0)
        self.rewards = fresh(self.rewards, 0.0)
        self.reward_terms = {k: fresh(v, 0.0) for k, v in self.reward_terms.items()}
        self.obstacle_hit = fresh(self.obstacle_hit, False)
        self.robot_hit = fresh(self.robot_hit, False)
        self.finished_arc = fresh(self.finished_arc, welding.FREE)
        self.captured_arc = fresh(self.captured_arc, welding.FREE)
        self.steps = fresh(self.steps, 0)
        self.is_welding = fresh(self.is_welding, False)
        self.terminated = fresh(self.terminated, False)
        self._weld_changed = True
        self._claimable = None  # r_w and the claimable arcs are computed again
        self._any_welding = bool(self.is_welding.any())
        self.proximity = self.observer.proximity(self.positions, self.velocities)
        if self.config.distance_potential_gamma > 0.0:  # Φ(s_0) of eq. (4), for the first step's shaping
            args = (self.proximity.d_start, self.is_welding, welding.claimable(self.state))
            start = rewards.shaped_distance_reward(*args, self.config.distance_matching)[0]
            self.potential = fresh(self.potential, 0.0)
            self.potential[cells] = start[cells]
        self._clock = time.perf_counter()

    def _jittered_starts(self, b: int) -> np.ndarray:
        """Cell ``b``'s robot starts, each moved uniformly within +-start_jitter_m without overlap."""
        starts, radii = self.robot_starts[b], self.robot_radii[b]
        jitter = self.config.start_jitter_m
        if jitter == 0:
            return starts.copy()
        ws = self.scenes[b].workspace
        low = np.array([ws.x_min, ws.y_min]) + radii[:, None]
        high = np.array([ws.x_max, ws.y_max]) - radii[:, None]
        rng = self.rngs[b]
        for _ in range(100):
            p = np.clip(starts + rng.uniform(-jitter, jitter, starts.shape), low, high)
            d_neighbour = np.take_along_axis(pairwise_distances(p, p), self.others, axis=1)
            d_obstacle = pairwise_distances(p, self.obstacle_centers[b])
            if not (
                rewards.obstacle_contacts(d_obstacle, radii, self.obstacle_radii[b]).any()
                or rewards.robot_contacts(d_neighbour, radii, self.others).any()
            ):
                return p
        raise OptionError(f"start_jitter_m={jitter}: could not place the robots without overlap in 100 tries; use less jitter")

    # --- step ----------------------------------------------------------------------

    def step(self, forces: np.ndarray) -> None:
        """One control step of every cell for finite forces (B, n, 2) (validated by the env)."""
        self.apply_actions(forces)
        self.physics.step()
        self.update()

    def _mark(self, stage: str) -> None:
        if self.time_stages:
            now = time.perf_counter()
            self.stage_seconds[stage] = self.stage_seconds.get(stage, 0.0) + now - self._clock
            self._clock = now

    def apply_actions(self, forces: np.ndarray) -> None:
        """Forces (B, n, 2) for the next physics step: clipped to [-1, 1]; welding robots get none."""
        if self.time_stages:
            self._clock = time.perf_counter()
        u = np.minimum(np.maximum(forces, -1.0), 1.0)  # np.clip, without its Python-level overhead
        # Welding robots move along the seam on their own (assumption 1): their actions are ignored,
        # and they are heavy, so nobody drives through them.
        if self._any_welding:
            u[self.is_welding] = 0.0
        self.applied_forces = u
        self.ignored_actions = self.is_welding.copy() if self._any_welding else self._nobody
        self.physics.set_forces(u)
        if self._weld_changed:
            self.physics.set_welding(self.is_welding)
        self._find_close_pairs()
        self._mark("actions")

    def look_again(self) -> None:
        """Robots were moved outside a step (placed by hand): judge the next step's close pairs from the physics state."""
        self.proximity = self.observer.proximity(self.physics.robot_positions(), self.physics.robot_velocities())

    def _find_close_pairs(self) -> None:
        """The (cell, robot, arc start / obstacle / other robot) pairs that may capture or touch within this step.

        Judged on the distances at the end of the last step: a robot moves at most ``_reach_m`` per
        step (two robots twice that towards each other). Only these pairs are followed substep by
        substep (swept capture, contacts between control steps); for any other pair that look could
        change nothing. When there are none, the step keeps no substep path at all.
        """
        prox = self.proximity
        close = False
        # Capture disc and the contact tests of eq. (5), each with the reach as margin.
        for name, distance, near in (
            ("_near_start", prox.d_start, self._start_near),
            ("_near_obstacle", prox.d_obstacle, self._obstacle_near),
            ("_near_robot", prox.d_neighbour, self._robot_near),
        ):
            mask = distance <= near
            pairs = np.nonzero(mask) if mask.any() else self._no_pairs
            setattr(self, name, pairs)
            close = close or bool(pairs[0].size)
        # No robot within the capture radius plus one step's reach of a start: nobody can capture this step.
        self._capture_possible = bool(self._near_start[0].size)
        # Where the robots start the step, kept when some pair needs the substep path (None: none does).
        self._start = self.physics.robot_positions() if close else None

    def update(self) -> None:
        """Everything after the physics step: state machine, snapping, collisions, path length, rewards."""
        self._mark("physics")
        cfg, state, g, physics = self.config, self.state, self.geometry, self.physics
        positions = physics.robot_positions()
        finished_any = False
        if self._any_welding:
            self.finished_arc = finished = welding.advance(state, g, cfg.control_timestep_s, cfg.weld_speed_mps)
            cell, robot = np.nonzero(finished != welding.FREE)
            finished_any = bool(cell.size)
        else:
            self.finished_arc = self._no_arc  # nobody welds: nothing to advance
        if finished_any:
            self.terminated = (state.arc_status == welding.WELDED).all(axis=1)
            # Free again, standing still at the end point.
            positions[cell, robot] = g.ends[cell, finished[cell, robot]]
            physics.set_robot_state(cell, robot, positions[cell, robot], np.zeros((cell.size, 2)))
        path = None
        if self._start is not None:  # some pair may capture or touch within this step: follow its substeps
            path = np.concatenate((self._start[:, None], physics.substep_positions()), axis=1)  # (B, K + 1, n, 2)
        capture_possible = self._capture_possible or finished_any
        self._capture_possible = True  # an update without apply_actions (a robot placed by hand) always looks
        if capture_possible:
            d_start = g.start_distances(positions)
            cell, robot, arc = self._near_start if path is not None else self._no_pairs
            if cell.size:
                # Only a free robot can capture, and only an unwelded arc (a welder that finished this step
                # is free again): the other pairs' distances cannot change what capture() decides.
                keep = (state.robot_arc[cell, robot] == welding.FREE) & (state.arc_status[cell, arc] == welding.UNWELDED)
                cell, robot, arc = cell[keep], robot[keep], arc[keep]
            if cell.size:
                # Capture along the path of this step (a robot passing over a start at speed captures it).
                # Any other pair stays farther than the capture radius all step, as its end distance says.
                d_start[cell, robot, arc] = welding.path_distances(path[cell, :, robot], g.starts[cell, arc])
            self.captured_arc = welding.capture(state, d_start, cfg.capture_radius_m)
        else:
            self.captured_arc = self._no_arc  # nobody was within reach of a start: no capture this step
        # The welding flags and arc status the observations and masses depend on change only with an event.
        self._weld_changed = finished_any
        if capture_possible:
            is_welding = state.robot_arc != welding.FREE
            self._weld_changed = finished_any or bool((is_welding != self.is_welding).any())
            self.is_welding = is_welding
        is_welding = self.is_welding
        if self._weld_changed:
            self._any_welding = bool(is_welding.any())
        if self._any_welding:
            cell, robot = np.nonzero(is_welding)
            # Welders ride their seam exactly: snap to the point given by progress, at weld speed.
            arc = state.robot_arc[cell, robot]
            start = g.starts[cell, arc]
            positions[cell, robot] = start + state.arc_progress[cell, arc, None] * (g.ends[cell, arc] - start)
            physics.set_robot_state(cell, robot, positions[cell, robot], g.directions[cell, arc] * cfg.weld_speed_mps)
        step = positions - self.positions
        self.path_length_m = self.path_length_m + np.hypot(step[..., 0], step[..., 1])
        self.positions = positions
        self.velocities = physics.robot_velocities()
        self.proximity = prox = self.observer.proximity(positions, self.velocities)
        self.steps = self.steps + 1
        self._start = None
        self._mark("state machine")

        # Rewards, eqs. (2)-(5). A contact counts when the robots touch at the end of the step or at any
        # substep (a graze between two control steps is still a collision): the same test of eq. (5) on
        # the positions MuJoCo reached after each substep, for the pairs that were close enough.
        self.obstacle_hit = rewards.any_contact(prox.d_obstacle, self._obstacle_contact)
        self.robot_hit = rewards.any_contact(prox.d_neighbour, self._robot_contact)
        if path is not None:
            sub = path[:, 1:]  # (B, K, n, 2) after each substep
            cell, robot, obstacle = self._near_obstacle
            if cell.size:
                delta = sub[cell, :, robot] - self.obstacle_centers[cell, obstacle][:, None, :]  # (P, K, 2)
                hit = rewards.touching(np.hypot(delta[..., 0], delta[..., 1]), self._obstacle_contact[cell, robot, obstacle, None]).any(axis=1)
                self.obstacle_hit[cell[hit], robot[hit]] = True
            cell, robot, slot = self._near_robot
            if cell.size:
                delta = sub[cell, :, robot] - sub[cell, :, self.others[robot, slot]]
                hit = rewards.touching(np.hypot(delta[..., 0], delta[..., 1]), self._robot_contact[cell, robot, slot, None]).any(axis=1)
                self.robot_hit[cell[hit], robot[hit]] = True
        if self._weld_changed or self._claimable is None:  # r_w and the claimable arcs change only with an event
            self._r_w, self._claimable = rewards.welding_reward(is_welding), welding.claimable(state)
            if cfg.welding_reward_sharing > 0.0:  # r_w (eq. 3) paid to the team: no gain in racing a teammate for an arc
                self._r_w = rewards.shared_welding_reward(self._r_w, cfg.welding_reward_sharing)
        r_w, claimable = self._r_w, self._claimable
        # Eq. (4); with distance_matching, r_d to a robot's own arc of a greedy pairing (no race for one arc).
        r_d, matched = rewards.shaped_distance_reward(prox.d_start, is_welding, claimable, cfg.distance_matching)
        if cfg.distance_potential_gamma > 0.0:  # r_d as potential-based shaping: γΦ(s') - Φ(s), Φ = eq. (4)
            r_d, self.potential = rewards.potential_shaping(r_d, self.potential, cfg.distance_potential_gamma), r_d
        if cfg.idle_motion_penalty > 0.0:
            speed = np.hypot(self.velocities[..., 0], self.velocities[..., 1])
            r_d = r_d + rewards.idle_motion_reward(speed, is_welding, claimable, cfg.idle_motion_penalty, matched)
        near_obstacle, near_robot = self.obstacle_hit, self.robot_hit
        if cfg.clearance_margin_m > 0.0 or cfg.clearance_lookahead_s > 0.0:  # r_c with a safety margin; the hit flags stay exact
            margin = cfg.clearance_margin_m
            obstacle_margin: float | np.ndarray = margin
            if cfg.clearance_lookahead_s > 0.0:  # where the robot will be, not only where it is (10 cm a step at full speed)
                closing = rewards.closing_speeds(positions, self.velocities, self.obstacle_centers, prox.d_obstacle)
                obstacle_margin = margin + cfg.clearance_lookahead_s * closing
            near_obstacle = self.obstacle_hit | rewards.any_contact(prox.d_obstacle, self._obstacle_contact, obstacle_margin)
            near_robot = self.robot_hit | rewards.any_contact(prox.d_neighbour, self._robot_contact, margin)
        if cfg.welder_clearance_margin_m > 0.0:  # a free robot keeps clear of welders, which cannot steer
            near_robot = near_robot | rewards.near_welder(prox.d_neighbour, self._robot_contact, is_welding, self.others,
                                                          cfg.welder_clearance_margin_m)
        if cfg.keep_off_seams and self._any_welding:  # nor stands on the rest of a seam being welded
            arc = np.maximum(state.robot_arc, 0)
            seam_ends = np.take_along_axis(g.ends, arc[..., None], axis=1)  # (B, n, 2); a free robot's is ignored
            near_robot = near_robot | rewards.on_active_seam(positions, self.robot_radii, is_welding, seam_ends,
                                                             cfg.clearance_margin_m)
        r_c = rewards.collision_reward(near_obstacle, near_robot, cfg.robot_collision_penalty)
        if cfg.collision_penalty_scale != 1.0:
            r_c = cfg.collision_penalty_scale * r_c
        self.reward_terms = {"weld": r_w, "distance": r_d, "collision": r_c}
        self.rewards = rewards.total_reward(cfg.weights, r_w, r_d, r_c)
        self._mark("rewards")

    def observe(self) -> np.ndarray:
        """(B, n, obs_dim) float32 local observations (a new array)."""
        obs = self.observer(self.state, self.proximity, self._weld_changed, self._any_welding)
        self._mark("observations")
        return obs

    def infos(self) -> dict[str, np.ndarray]:
        """What every cell reports after a step, as new (B, ...) arrays (the envs' infos all come from here).

        ``arcs_welded`` (B,), ``robot_arc`` (B, n) (-1 free), ``obstacle_collision`` and
        ``robot_collision`` (B, n) (this step, at its end or any substep), ``path_length_m`` (B, n).
        """
        return {
            "arcs_welded": self.state.welded_count,
            "robot_arc": self.state.robot_arc.copy(),
            "obstacle_collision": self.obstacle_hit.copy(),
            "robot_collision": self.robot_hit.copy(),
            "path_length_m": self.path_length_m.copy(),
        }

    def snapshot(self, b: int) -> CellSnapshot:
        """A read-only copy of cell ``b`` as it is now, for scripted policies (they never read the task itself)."""
        s, cfg = self.state, self.config
        copy = lambda array: read_only(array[b], copy=True)  # noqa: E731
        g = self.geometry
        return CellSnapshot(
            scene=self.scenes[b],
            workspace=self.scenes[b].workspace,
            positions=copy(self.positions),
            velocities=copy(self.velocities),
            robot_radii=copy(self.robot_radii),
            arc_starts=copy(g.starts),
            arc_ends=copy(g.ends),
            arc_lengths=copy(g.lengths),
            arc_directions=copy(g.directions),
            state=welding.WeldState(
                arc_status=copy(s.arc_status), arc_robot=copy(s.arc_robot),
                arc_progress=copy(s.arc_progress), robot_arc=copy(s.robot_arc),
            ),
            obstacle_centers=copy(self.obstacle_centers),
            obstacle_radii=copy(self.obstacle_radii),
            capture_radius_m=float(cfg.capture_radius_m),
            weld_speed_mps=float(cfg.weld_speed_mps),
            control_timestep_s=float(cfg.control_timestep_s),
            velocity_limit_mps=float(cfg.velocity_limit_mps),
        )

    # --- one cell's state, for copies of the single envs ------------------------------------

    _CELL_FIELDS = (
        "positions", "velocities", "path_length_m", "obstacle_hit", "robot_hit", "rewards", "finished_arc", "captured_arc", "steps", "potential",
    )

    def cell_state(self, b: int) -> dict:
        """Everything of cell ``b`` but its physics state, as plain arrays (pickling the single envs)."""
        s = self.state
        return {
            "scene": self.scenes[b] if self.random_layout is not None else None,
            "weld": [a[b].copy() for a in (s.arc_status, s.arc_robot, s.arc_progress, s.robot_arc)],
            "terms": {k: v[b].copy() for k, v in self.reward_terms.items()},
            "rng": self.rngs[b].get_state(),
            **{name: np.array(getattr(self, name)[b]) for name in self._CELL_FIELDS},
        }

    def set_cell_state(self, b: int, saved: dict) -> None:
        """Restore :meth:`cell_state` into cell ``b`` (the physics state is the caller's)."""
        if saved["scene"] is not None:
            self.set_layout(b, saved["scene"])
        s = self.state
        for array, value in zip((s.arc_status, s.arc_robot, s.arc_progress, s.robot_arc), saved["weld"]):
            array[b] = value
        for k, v in saved["terms"].items():
            self.reward_terms[k][b] = v
        self.rngs[b].set_state(saved["rng"])
        for name in self._CELL_FIELDS:
            array = getattr(self, name).copy()  # some results are shared read-only constants (nobody captured)
            array[b] = saved[name]
            setattr(self, name, array)
        self.is_welding = self.state.robot_arc != welding.FREE
        self.terminated = (self.state.arc_status == welding.WELDED).all(axis=1)
        self.physics.set_welding(self.is_welding)
        self._weld_changed = True
        self._claimable = None  # r_w and the claimable arcs are computed again
        self._any_welding = bool(self.is_welding.any())
        self.proximity = self.observer.proximity(self.positions, self.velocities)
