"""MuJoCo physics of B welding cells, stepped together, with eq. (1)'s velocity saturation.

Eq. (1) is a double integrator, p' = v, v' = u with u, v in [-1, 1] per axis.
MuJoCo gives p' = v, m v' = u (mass 1 kg, force motors with ctrlrange -1..1)
but has no velocity limit. The limit is built into the compiled model
(:func:`saturate`), so every MuJoCo substep is exactly

    v' = clip(v + u dt, -vmax, vmax),  p' = p + v' dt   (semi-implicit Euler)

with nothing computed in Python between substeps: each robot motor gets an
affine bias +v/dt and a force range of +-vmax/dt, and each robot joint a
damping of 1/dt (explicit: Euler's implicit damping is switched off), so the
force MuJoCo applies to a 1 kg robot is clip(u + v/dt, +-vmax/dt) - v/dt.
``tests/test_physics.py`` checks this against a substep-by-substep loop that
clips by hand. Contacts are MuJoCo's default (inelastic); a speed a push adds
past the limit is taken back by the next substep's saturation.

:class:`CellPhysics` holds one ``MjModel`` per cell (cells differ in layout,
and in which robots weld) and steps them all with one call of
``mujoco.rollout`` over a persistent thread pool, which releases the GIL and
uses every core. The batch state is an array, ``state`` (B, nstate)
(``mjSTATE_FULLPHYSICS``), and every substep's state comes back
(``trajectory``), so what happens *between* control steps (swept capture,
contacts at any substep; :mod:`weldcell.cells`) is read from it. The
constraint solver starts each control step from a zero warm start, so a
cell's result never depends on which thread or batch stepped it.

A welding robot is as solid as anything else in the cell: :meth:`CellPhysics.set_welding`
gives it :data:`WELDER_MASS_KG`, so a robot pushing into it stops at contact
instead of shoving it off its seam (the task puts the welder back on the seam
exactly after each step; a 1 N push moves 1000 kg by < 1e-5 m per step). Its
motor gets no force (u = 0) and its saturation force is then 0 at weld speed.

:class:`WeldPhysics` is dm_control's ``Physics`` for one cell (the dm_env, the
renderer): a view whose ``step`` runs the same :class:`CellPhysics` with B = 1.
"""

from __future__ import annotations

import copy
import os

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.mujoco import wrapper
from mujoco import rollout

from weldcell.scene import Scene

WELDER_MASS_KG = 1e3
"""Mass of a robot while it welds (a free robot is 1 kg, eq. 1): heavy enough that pushes barely move it."""

STATE = mujoco.mjtState.mjSTATE_FULLPHYSICS
"""What ``mujoco.rollout`` reads and writes per cell: time, qpos, qvel, act (and plugin state)."""


class RobotIndex:
    """Where each robot's (x, y) lives in a compiled model: joints, dofs, motors, body (robot order = scene order)."""

    def __init__(self, model: mujoco.MjModel, scene: Scene) -> None:
        qadr, dadr, act = [], [], []
        for robot in scene.robots:
            body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, robot.name)
            joints = [j for j in range(model.njnt) if model.jnt_bodyid[j] == body]
            joints.sort(key=lambda j: int(np.argmax(np.abs(model.jnt_axis[j]))))  # x first, then y
            for j in joints:
                qadr.append(model.jnt_qposadr[j])
                dadr.append(model.jnt_dofadr[j])
                act.append(int(np.flatnonzero((model.actuator_trnid[:, 0] == j) & (model.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT))[0]))
        self.qadr = np.array(qadr, np.int64)
        """(2n,) qpos address of x0, y0, x1, ..."""
        self.dadr = np.array(dadr, np.int64)
        """(2n,) dof address of the same."""
        self.act = np.array(act, np.int64)
        """(2n,) actuator of the same."""
        self.bodies = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, r.name) for r in scene.robots], np.int64)
        """(n,) body id of each robot."""


def origins(scene: Scene) -> np.ndarray:
    """(2n,) slide joints are zero at the body's position in the file: x0, y0, x1, ..."""
    return np.array([r.start for r in scene.robots], float).reshape(-1)


def saturate(model: mujoco.MjModel, index: RobotIndex, velocity_limit_mps: float) -> None:
    """Build eq. (1)'s per-axis velocity limit into ``model`` (see the module docstring)."""
    inv_dt = 1.0 / model.opt.timestep
    act = index.act
    model.actuator_biastype[act] = mujoco.mjtBias.mjBIAS_AFFINE
    model.actuator_biasprm[act, :3] = [0.0, 0.0, inv_dt]
    model.actuator_forcelimited[act] = 1
    model.actuator_forcerange[act] = [-velocity_limit_mps * inv_dt, velocity_limit_mps * inv_dt]
    model.dof_damping[index.dadr] = inv_dt
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_EULERDAMP
    model.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    # Not eq. (1), just speed: the midphase (a BVH test between two bodies' geoms) only culls pairs the narrow
    # phase would reject anyway, and a cell's bodies hold one geom or a few, so it costs more than it saves.
    # Off, the same contacts come out, bit for bit (measured on paper over 4,800 cell steps), sooner.
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_MIDPHASE


def default_threads(num_cells: int) -> int:
    """Rollout threads: every core this process may use, none (the calling thread) for one cell."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return 0 if num_cells == 1 else min(cores, num_cells)


class CellPhysics:
    """B cells' MuJoCo physics as arrays, stepped by one ``mujoco.rollout`` call per control step."""

    def __init__(
        self, models: list[mujoco.MjModel], scenes: list[Scene], substeps: int,
        velocity_limit_mps: float = 1.0, threads: int | None = None,
    ) -> None:
        self.models = models
        """One model per cell (its own layout and welder masses), all of the same structure."""
        self.num_cells = B = len(models)
        self.substeps = K = int(substeps)
        self.velocity_limit_mps = float(velocity_limit_mps)
        m0 = models[0]
        self.index = index = RobotIndex(m0, scenes[0])
        for model in models:
            saturate(model, index, self.velocity_limit_mps)
        self.n_robots = n = len(index.bodies)
        self.nstate = mujoco.mj_stateSize(m0, STATE)
        qpos0 = mujoco.mj_stateSize(m0, mujoco.mjtState.mjSTATE_TIME)
        qvel0 = qpos0 + m0.nq
        self._qpos = qpos0 + index.qadr  # (2n,) columns of the state holding the robots' qpos
        self._qvel = qvel0 + index.dadr
        self._qpos2, self._qvel2 = self._qpos.reshape(n, 2), self._qvel.reshape(n, 2)
        self.origin = np.stack([origins(s) for s in scenes])
        """(B, 2n) each cell's slide-joint origins."""
        scratch = mujoco.MjData(m0)
        self._initial = np.empty(self.nstate)
        mujoco.mj_getState(m0, scratch, self._initial, STATE)  # time 0, qpos0, at rest
        self.state = np.tile(self._initial, (B, 1))
        """(B, nstate) each cell's state at the end of the last step (the truth)."""
        self.trajectory = np.empty((B, K, self.nstate))
        """(B, K, nstate) each cell's state after each substep of the last step."""
        self._control = np.zeros((B, K, m0.nu))
        act = index.act
        # A slice when the robots' motors are in order (as in every scene that holds only them): cheaper.
        self._act = slice(int(act[0]), int(act[0]) + len(act)) if np.array_equal(act, np.arange(act[0], act[0] + len(act))) else act
        self._sensordata = np.empty((B, K, m0.nsensordata))
        self._warmstart = np.zeros((B, m0.nv))
        self._free_mass = m0.body_mass[index.bodies].copy()
        self._free_invweight = m0.body_invweight0[index.bodies, 0].copy()
        self._free_dof_invweight = m0.dof_invweight0[index.dadr.reshape(n, 2)].copy()
        self._free_dof_m0 = m0.dof_M0[index.dadr.reshape(n, 2)].copy()
        self._welding = np.zeros((B, n), bool)
        self.threads = default_threads(B) if threads is None else int(threads)
        self._pool = rollout.Rollout(nthread=self.threads)
        self._datas = [mujoco.MjData(m0) for _ in range(max(1, self.threads))]
        self._chunk = max(1, B // max(1, self.threads))

    def close(self) -> None:
        if self._pool is not None:
            self._pool.close()
            self._pool = None

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass

    # --- layouts -------------------------------------------------------------

    def adopt_layout(self, cell: int, scene: Scene) -> None:
        """Move cell ``cell`` to another layout with the same structure (same n, m, k, same element order)."""
        adopt_arrays(self.models[cell], scene)
        saturate(self.models[cell], self.index, self.velocity_limit_mps)
        self.origin[cell] = origins(scene)
        self._welding[cell] = False

    # --- named quantities ------------------------------------------------------

    def robot_positions(self) -> np.ndarray:
        """(B, n, 2) robot centres in metres (a new array)."""
        return (self.state[:, self._qpos] + self.origin).reshape(self.num_cells, -1, 2)

    def robot_velocities(self) -> np.ndarray:
        """(B, n, 2) robot velocities in m/s (a new array)."""
        return self.state[:, self._qvel].reshape(self.num_cells, -1, 2)

    def substep_positions(self) -> np.ndarray:
        """(B, K, n, 2) robot centres after each substep of the last step."""
        return (self.trajectory[:, :, self._qpos] + self.origin[:, None, :]).reshape(self.num_cells, self.substeps, -1, 2)

    def set_robot_state(self, cells: np.ndarray, robots: np.ndarray, positions: np.ndarray, velocities: np.ndarray) -> None:
        """Place robots ``robots`` of cells ``cells`` (paired index arrays) at positions (k, 2), velocities (k, 2)."""
        self.state[cells[:, None], self._qpos2[robots]] = positions - self.origin.reshape(self.num_cells, -1, 2)[cells, robots]
        self.state[cells[:, None], self._qvel2[robots]] = velocities

    def restart(self, cells: np.ndarray, positions: np.ndarray) -> None:
        """Cells ``cells`` (index array) at rest at time 0 with robots at ``positions`` (len(cells), n, 2)."""
        self.state[cells] = self._initial
        self.state[cells[:, None], self._qpos] = positions.reshape(len(cells), -1) - self.origin[cells]
        self.set_welding(np.zeros_like(self._welding), cells)

    def set_forces(self, forces: np.ndarray) -> None:
        """(B, n, 2) motor forces, already within [-1, 1], held through the next step."""
        self._control[:, :, self._act] = forces.reshape(self.num_cells, 1, -1)

    def set_welding(self, welding: np.ndarray, cells: np.ndarray | None = None) -> None:
        """Give welding robots (``welding`` (B, n) bool) :data:`WELDER_MASS_KG`, the others their own mass."""
        if np.array_equal(welding, self._welding):
            return  # the common case: nobody started or finished welding
        changed = np.flatnonzero((welding != self._welding).any(axis=1))
        if cells is not None:
            changed = np.intersect1d(changed, cells)
        index = self.index
        dofs = index.dadr.reshape(-1, 2)
        for b in changed.tolist():  # only cells where someone started or finished welding
            model, w = self.models[b], welding[b]
            scale = np.where(w, self._free_mass / WELDER_MASS_KG, 1.0)
            model.body_mass[index.bodies] = np.where(w, WELDER_MASS_KG, self._free_mass)
            # What mj_setConst would derive from the mass, set directly (it costs a forward pass): the
            # joint-space mass the dynamics use (dof_M0), and the inverse weights, which set how soft a
            # contact is (a heavy body with a light body's softness lets a pusher sink in twice as deep).
            model.dof_M0[dofs] = self._free_dof_m0 / scale[:, None]
            model.body_invweight0[index.bodies, 0] = self._free_invweight * scale
            model.dof_invweight0[dofs] = self._free_dof_invweight * scale[:, None]
            self._welding[b] = w

    # --- stepping ----------------------------------------------------------------

    def step(self) -> None:
        """One control step (K substeps) of every cell: one rollout call, all cores."""
        self._pool.rollout(
            self.models, self._datas, self.state, self._control, skip_checks=True, nstep=self.substeps,
            initial_warmstart=self._warmstart, state=self.trajectory, sensordata=self._sensordata, chunk_size=self._chunk,
        )
        self.state[:] = self.trajectory[:, -1]


def adopt_arrays(model: mujoco.MjModel, scene: Scene) -> None:
    """Copy every array of ``scene``'s compiled model into ``model`` in place (same structure required).

    Used for per-episode random layouts: the compiled model, its data and any
    renderer stay valid.
    """
    other = scene.compile()
    fields = _model_arrays(model)
    mismatched = [name for name in fields if getattr(other, name).shape != getattr(model, name).shape]
    if mismatched:
        raise ValueError(
            f"{scene.label}: layout has a different structure than the model ({', '.join(mismatched[:5])}); "
            "cannot adopt it in place"
        )
    # Every array of the compiled model (positions, sizes, bounding boxes and BVH, masses, ...), so the
    # adopted model equals a fresh compile field by field (tests/test_physics.py checks that).
    for name in fields:
        getattr(model, name)[...] = getattr(other, name)


def cell_models(model: mujoco.MjModel, count: int) -> list[mujoco.MjModel]:
    """``model`` and ``count - 1`` independent copies of it."""
    return [model] + [copy.copy(model) for _ in range(count - 1)]


class WeldPhysics(dm_mujoco.Physics):
    """dm_control Physics of one cell: robot positions and velocities by name; ``step`` runs :class:`CellPhysics`.

    The MjData is what dm_control, the renderer and pickling see; the task
    keeps it and the :class:`CellPhysics` state in step (:meth:`push`, :meth:`pull`).
    """

    cell_physics: CellPhysics | None = None
    placed = False
    """Set when robots were placed through this view since the last step (the task then reads them from the MjData)."""

    @classmethod
    def from_scene(cls, scene: Scene) -> WeldPhysics:
        physics = cls.from_model(wrapper.MjModel(scene.compile()))
        physics.bind_scene(scene)
        return physics

    def bind_scene(self, scene: Scene) -> None:
        """Cache the index arrays of the robots (robot order = scene order)."""
        m = self.model.ptr
        self.scene = scene
        index = RobotIndex(m, scene)
        self._qadr, self._dadr = index.qadr, index.dadr
        self._origin = origins(scene)
        self._qadr2, self._dadr2, self._origin2 = self._qadr.reshape(-1, 2), self._dadr.reshape(-1, 2), self._origin.reshape(-1, 2)
        self._qpos = self.data.ptr.qpos
        self._qvel = self.data.ptr.qvel

    def attach(self, cells: CellPhysics) -> None:
        """Step through ``cells`` (B = 1, whose model is this physics' model)."""
        self.cell_physics = cells

    def push(self) -> None:
        """MjData -> the cell state (what a user wrote into the data between steps counts)."""
        mujoco.mj_getState(self.model.ptr, self.data.ptr, self.cell_physics.state[0], STATE)
        self.placed = False

    def pull(self) -> None:
        """The cell state -> MjData, with positions of bodies and contacts for rendering."""
        m, d = self.model.ptr, self.data.ptr
        mujoco.mj_setState(m, d, self.cell_physics.state[0], STATE)
        mujoco.mj_kinematics(m, d)

    # --- named quantities --------------------------------------------------

    @property
    def n_robots(self) -> int:
        return len(self.scene.robots)

    def robot_positions(self) -> np.ndarray:
        """(n, 2) robot centres in metres."""
        return (self._origin + self._qpos[self._qadr]).reshape(-1, 2)

    def robot_velocities(self) -> np.ndarray:
        """(n, 2) robot velocities in m/s."""
        return self._qvel[self._dadr].reshape(-1, 2)

    def set_robot_positions(self, positions: np.ndarray, robots=None) -> None:
        """Place robots (all, or those indexed by ``robots``) at (len, 2) positions."""
        if robots is None:
            self._qpos[self._qadr] = np.asarray(positions, float).reshape(-1) - self._origin
        else:
            self._qpos[self._qadr2[robots]] = np.asarray(positions, float) - self._origin2[robots]
        self.placed = True

    def set_robot_velocities(self, velocities: np.ndarray, robots=None) -> None:
        if robots is None:
            self._qvel[self._dadr] = np.asarray(velocities, float).reshape(-1)
        else:
            self._qvel[self._dadr2[robots]] = velocities
        self.placed = True

    # --- stepping ----------------------------------------------------------

    def step(self, nstep: int = 1) -> None:
        """One control step of this cell (dm_control passes the substeps; the cell physics knows them)."""
        if self.cell_physics is None or nstep != self.cell_physics.substeps:
            raise RuntimeError(f"WeldPhysics.step({nstep}): a welding cell steps whole control steps of {getattr(self.cell_physics, 'substeps', '?')} substeps")
        self.cell_physics.step()  # the task's after_step puts the result (welders snapped) into the MjData


def _model_arrays(model: mujoco.MjModel) -> list[str]:
    """Names of every numpy-array field of a compiled model, but the name tables.

    The names (a bytes buffer, not an array) stay the model's own, and so must
    their addresses and hash map: same-structure layouts name their elements alike.
    """
    return [
        name for name in dir(model)
        if not name.startswith(("_", "name")) and isinstance(getattr(model, name, None), np.ndarray)
    ]
