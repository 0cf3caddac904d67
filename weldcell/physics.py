"""The Physics subclass: named robot quantities and eq. (1)'s velocity saturation.

Eq. (1) is a double integrator, p' = v, v' = u with u, v in [-1, 1] per axis.
MuJoCo gives p' = v, m v' = u (mass 1 kg, force motors with ctrlrange -1..1)
but has no velocity limit, so :meth:`WeldPhysics.step` enforces it:

every physics substep is v' = clip(v + u dt), p' = p + v' dt (semi-implicit
Euler with the limit), done by choosing the force MuJoCo applies:

- an axis at its limit whose force pushes further out gets no force;
- the substep in which an axis reaches its limit gets the force that lands
  it exactly on the limit;
- runs of substeps in between go to ``mj_step(nstep=...)`` in one call.

``tests/test_physics.py`` checks this against a substep-by-substep loop. It
costs one to a few C calls per control step instead of ``nstep`` Python
iterations. Contacts are MuJoCo's default (inelastic); a speed that a push
from another robot adds past the limit is clipped at the end of the step.

What happens *between* control steps counts (eq. 5, capture): when the task
sets :attr:`WeldPhysics.record_substeps` (a contact or a capture is possible
this step), the same substeps run one call each, and the physics records every
robot's position after each substep (:attr:`substep_positions`) and which
robots MuJoCo found touching an obstacle or another robot at any substep
(:attr:`substep_obstacle_contact`, :attr:`substep_robot_contact`). Both paths
give bit-identical states.

A welding robot is as solid as anything else in the cell: :meth:`set_welding`
gives it :data:`WELDER_MASS_KG`, so a robot pushing into it stops at contact
instead of shoving it off its seam (the task puts the welder back on the seam
exactly after each step; a 1 N push moves 1000 kg by < 1e-5 m per step).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.mujoco import wrapper

from weldcell.scene import Scene

WELDER_MASS_KG = 1e3
"""Mass of a robot while it welds (a free robot is 1 kg, eq. 1): heavy enough that pushes barely move it."""


class WeldPhysics(dm_mujoco.Physics):
    """dm_control Physics with robot positions and velocities by name, and saturation."""

    velocity_limit_mps: float = 1.0
    """Per-axis speed limit of eq. (1)."""

    @classmethod
    def from_scene(cls, scene: Scene, velocity_limit_mps: float = 1.0) -> WeldPhysics:
        physics = cls.from_model(wrapper.MjModel(scene.compile()))
        physics.bind_scene(scene, velocity_limit_mps)
        return physics

    def bind_scene(self, scene: Scene, velocity_limit_mps: float = 1.0) -> None:
        """Cache the index arrays the hot path needs (robot order = scene order)."""
        m = self.model.ptr
        self.scene = scene
        self.velocity_limit_mps = float(velocity_limit_mps)
        qadr, dadr, act = [], [], []
        for robot in scene.robots:
            body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, robot.name)
            joints = [j for j in range(m.njnt) if m.jnt_bodyid[j] == body]
            joints.sort(key=lambda j: int(np.argmax(np.abs(m.jnt_axis[j]))))  # x first, then y
            for j in joints:
                qadr.append(m.jnt_qposadr[j])
                dadr.append(m.jnt_dofadr[j])
                act.append(int(np.flatnonzero((m.actuator_trnid[:, 0] == j) & (m.actuator_trntype == mujoco.mjtTrn.mjTRN_JOINT))[0]))
        self._qadr = np.array(qadr, np.int64)
        self._dadr = np.array(dadr, np.int64)
        self._act = np.array(act, np.int64)
        # Slide joints are zero at the body's position in the file.
        self._origin = np.array([r.start for r in scene.robots], float).reshape(-1)
        # Per-robot (x, y) rows of the same, for setting a subset of robots.
        self._qadr2, self._dadr2, self._origin2 = self._qadr.reshape(-1, 2), self._dadr.reshape(-1, 2), self._origin.reshape(-1, 2)
        self._u = np.zeros(len(act))
        self._bodies = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, r.name) for r in scene.robots], np.int64)
        self._free_mass = m.body_mass[self._bodies].copy()
        self._free_invweight = m.body_invweight0[self._bodies, 0].copy()
        self._free_dof_invweight = m.dof_invweight0[self._dadr2].copy()
        self._free_dof_m0 = m.dof_M0[self._dadr2].copy()
        self._welding = np.zeros(len(self._bodies), bool)
        # The robots' qpos entries as a slice when they are contiguous (they are in scenes that hold only
        # robots' joints): a slice copy per substep is several times cheaper than fancy indexing.
        contiguous = len(qadr) and np.array_equal(self._qadr, np.arange(qadr[0], qadr[0] + len(qadr)))
        self._qsel = slice(int(qadr[0]), int(qadr[0]) + len(qadr)) if contiguous else self._qadr
        # Contact attribution: which robot a geom belongs to (-1: none), and which geoms are obstacles.
        self._geom_robot = np.full(m.ngeom, -1, np.int64)
        for i, body in enumerate(self._bodies):
            self._geom_robot[m.geom_bodyid == body] = i
        self._geom_obstacle = np.zeros(m.ngeom, bool)
        for o in scene.obstacles:
            self._geom_obstacle[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, o.name)] = True
        n = len(scene.robots)
        self.record_substeps = False
        """Set by the task before :meth:`step` when a contact or capture may happen within the step."""
        self.substep_positions: np.ndarray | None = None
        """(nstep + 1, n, 2) robot centres at the start and after each substep of the last recorded step, else None."""
        self.substep_obstacle_contact = np.zeros(n, bool)
        """(n,) robot touched an obstacle at some substep of the last step (MuJoCo contacts, recorded steps)."""
        self.substep_robot_contact = np.zeros(n, bool)
        """(n,) robot touched another robot at some substep of the last step (MuJoCo contacts, recorded steps)."""
        self._raw_model = m
        self._raw_data = self.data.ptr
        self._qpos = self._raw_data.qpos
        self._qvel = self._raw_data.qvel

    def adopt_layout(self, scene: Scene) -> None:
        """Move everything to another layout with the same structure (same n, m, k, same element order).

        Used for per-episode random layouts: positions and sizes are copied into
        this model in place, so the compiled model, the data and any renderer
        stay valid.
        """
        other = scene.compile()
        m = self.model.ptr
        fields = _model_arrays(m)
        mismatched = [name for name in fields if getattr(other, name).shape != getattr(m, name).shape]
        if mismatched:
            raise ValueError(
                f"{scene.label}: layout has a different structure than the model ({', '.join(mismatched[:5])}); "
                "cannot adopt it in place"
            )
        # Every array of the compiled model (positions, sizes, bounding boxes and BVH, masses, ...), so the
        # adopted model equals a fresh compile field by field (tests/test_physics.py checks that).
        for name in fields:
            getattr(m, name)[...] = getattr(other, name)
        self.bind_scene(scene, self.velocity_limit_mps)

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

    def set_robot_velocities(self, velocities: np.ndarray, robots=None) -> None:
        if robots is None:
            self._qvel[self._dadr] = np.asarray(velocities, float).reshape(-1)
        else:
            self._qvel[self._dadr2[robots]] = velocities

    def set_robot_forces(self, forces: np.ndarray) -> None:
        """Desired forces (n, 2) or (2n,), already within [-1, 1]; applied by :meth:`step`."""
        self._u[:] = np.asarray(forces, float).reshape(-1)

    def set_welding(self, welding: np.ndarray) -> None:
        """Give welding robots (``welding`` (n,) bool) :data:`WELDER_MASS_KG`, the others their own mass."""
        if np.array_equal(welding, self._welding):
            return  # the common case: nobody started or finished welding
        self._welding = welding.copy()
        m = self._raw_model
        scale = np.where(welding, self._free_mass / WELDER_MASS_KG, 1.0)
        m.body_mass[self._bodies] = np.where(welding, WELDER_MASS_KG, self._free_mass)
        # What mj_setConst would derive from the mass, set directly (it costs a forward pass): the
        # joint-space mass the dynamics use (dof_M0), and the inverse weights.
        m.dof_M0[self._dadr2] = self._free_dof_m0 / scale[:, None]
        # The inverse weights compiled for the free mass set how soft a contact is; a heavy body with a
        # light body's softness lets a pusher sink in twice as deep as into an obstacle.
        m.body_invweight0[self._bodies, 0] = self._free_invweight * scale
        m.dof_invweight0[self._dadr2] = self._free_dof_invweight * scale[:, None]

    def set_control(self, control) -> None:  # dm_control's name for the same thing
        self.set_robot_forces(control)

    # --- stepping ----------------------------------------------------------

    def step(self, nstep: int = 1) -> None:
        """Advance ``nstep`` physics substeps of saturated semi-implicit Euler.

        Each substep is v' = clip(v + u dt, -vmax, vmax), p' = p + v' dt. Runs of
        substeps in which no axis can reach its limit go to MuJoCo in one call;
        the substep in which an axis reaches it gets the force that lands it
        exactly on the limit.
        """
        m, d = self._raw_model, self._raw_data
        qvel, dadr, vmax = self._qvel, self._dadr, self.velocity_limit_mps
        qpos, qadr = self._qpos, self._qsel
        u = self._u.tolist()
        dt = m.opt.timestep
        remaining = nstep
        record = self.record_substeps
        if record:
            # One substep per call: MuJoCo's contacts and the positions of every substep are seen.
            trajectory = np.empty((nstep + 1, len(dadr)))
            trajectory[0] = qpos[qadr]
            self.substep_obstacle_contact[:] = False
            self.substep_robot_contact[:] = False
            done = 0
        # Plain Python floats: for a handful of axes this is several times faster than numpy calls.
        while remaining > 0:
            v = qvel[dadr].tolist()
            force = [0.0 if (abs(vi) >= vmax and ui * vi > 0) else ui for ui, vi in zip(u, v)]
            # Whole substeps before the first axis would pass its limit under its own force.
            to_limit = min(
                ((vmax if f > 0 else -vmax) - vi) / (f * dt) for f, vi in zip(force, v) if f != 0.0
            ) if any(force) else math.inf
            if to_limit < 1 - 1e-9:
                # The limit is reached within this substep: apply the force that lands exactly on it.
                force = [(min(vmax, max(-vmax, vi + f * dt)) - vi) / dt for f, vi in zip(force, v)]
                chunk = 1
            else:
                chunk = remaining if to_limit >= remaining else int(to_limit + 1e-9)
            d.ctrl[self._act] = force
            if record:
                # The same force schedule, one substep per call, so both paths give identical states.
                for _ in range(chunk):
                    mujoco.mj_step(m, d)
                    done += 1
                    trajectory[done] = qpos[qadr]
                    # d.contact holds the contacts found at the start of this substep; those of the first
                    # substep are the previous control step's end state, which the task judged already.
                    if done > 1 and d.ncon:
                        self._record_contacts()
            else:
                mujoco.mj_step(m, d, chunk)
            remaining -= chunk
        # Contacts can add speed too (a push from another robot): clip what they added.
        qvel[dadr] = np.clip(qvel[dadr], -vmax, vmax)
        self.substep_positions = (trajectory + self._origin).reshape(nstep + 1, -1, 2) if record else None
        # Derived quantities (xpos, contacts) for rendering, at the new state.
        mujoco.mj_kinematics(m, d)

    def _record_contacts(self) -> None:
        """Flag robots in MuJoCo contact (distance <= 0) with an obstacle or another robot."""
        contact = self._raw_data.contact
        touching = contact.dist <= 0.0  # a geom margin > 0 reports contacts before they touch
        geoms = contact.geom[touching]
        robot = self._geom_robot[geoms]  # (c, 2) robot index of each side, -1 if none
        obstacle = self._geom_obstacle[geoms]
        for a, b in ((0, 1), (1, 0)):
            self.substep_obstacle_contact[robot[(robot[:, a] >= 0) & obstacle[:, b], a]] = True
        pair = (robot[:, 0] >= 0) & (robot[:, 1] >= 0) & (robot[:, 0] != robot[:, 1])
        self.substep_robot_contact[robot[pair].reshape(-1)] = True


def _model_arrays(model: mujoco.MjModel) -> list[str]:
    """Names of every numpy-array field of a compiled model, but the name tables.

    The names (a bytes buffer, not an array) stay the model's own, and so must
    their addresses and hash map: same-structure layouts name their elements alike.
    """
    return [
        name for name in dir(model)
        if not name.startswith(("_", "name")) and isinstance(getattr(model, name, None), np.ndarray)
    ]
