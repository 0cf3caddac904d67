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
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco
from dm_control.mujoco import wrapper

from weldcell.scene import Scene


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
        if (other.nbody, other.ngeom, other.nsite, other.njnt, other.nu) != (m.nbody, m.ngeom, m.nsite, m.njnt, m.nu):
            raise ValueError(f"{scene.label}: layout has a different structure than the model; cannot adopt it in place")
        for name in ("body_pos", "body_quat", "geom_pos", "geom_quat", "geom_size", "geom_rbound", "geom_aabb",
                     "site_pos", "site_quat", "site_size"):
            getattr(m, name)[:] = getattr(other, name)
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
        u = self._u.tolist()
        dt = m.opt.timestep
        remaining = nstep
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
            mujoco.mj_step(m, d, chunk)
            remaining -= chunk
        # Contacts can add speed too (a push from another robot): clip what they added.
        qvel[dadr] = np.clip(qvel[dadr], -vmax, vmax)
        # Derived quantities (xpos, contacts) for rendering, at the new state.
        mujoco.mj_kinematics(m, d)
