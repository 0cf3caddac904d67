"""A clearance shield: a local filter on a policy's forces that keeps free robots off the obstacles.

A learned policy that welds a cell it has never seen may still graze its obstacles (docs/results.md,
"One policy for every cell"): at full speed a robot covers 10 cm a control step and brakes at most
1 m/s², so a detour must start early, and the actor sometimes starts it late. The shield is the safety
layer of safe-RL practice (a braking-distance barrier, as in control barrier function filters; Dalal et
al. 2018's safety layer), applied to each free robot's action from that robot's own observation only, so
execution stays decentralised (the paper's assumption 3):

- For each obstacle the robot sees (its observation's slot: visible, p_Ok - p, radius), the gap is the
  distance between surfaces less ``margin_m``, and the closing speed is the robot's velocity towards the
  obstacle's centre.
- A robot may close at most at the speed from which it can still stop in the gap left after this control
  step, sqrt(2 a_b (gap - v dt)), with a_b = ``brake_accel`` (below the force limit of 1 N on 1 kg).
- Where the policy's force would close faster, the shield removes the excess along the line to the
  obstacle and, with ``slide``, gives it back across that line, on the side the robot already moves to
  (left of the line if it moves straight at the centre): the robot slides round the obstacle instead of
  stopping in front of it.

Everything else (welding robots, which the task drives; obstacles out of sight; forces that leave room)
passes unchanged. The shield never sees the cell beyond the robot's observation, the robot's radius and
the control timestep. Every reported metric is the cell's exact contact test, shielded or not: the
shield is part of the policy evaluated, and ``weldcell evaluate --no-shield`` shows the actors alone.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from weldcell.errors import OptionError
from weldcell.observations import NEIGHBOUR_SIZE, OBSTACLE_SIZE, observation_layout

SWEEPS = 3
"""Rounds of projections onto the constraints: with two bodies close by, one projection can undo another."""


@dataclasses.dataclass(frozen=True)
class ShieldConfig:
    """How the clearance shield filters forces."""

    margin_m: float = 0.02
    """Gap the shield keeps between a robot's surface and an obstacle's."""
    brake_accel: float = 0.6
    """Deceleration (m/s²) the shield counts on to stop in the gap: below the force limit of 1 N on a 1 kg robot,
    leaving the rest of the force for steering."""
    slide: float = 1.0
    """Share of the removed force given back across the line to the obstacle (0: none, the robot brakes only)."""
    neighbours: bool = True
    """Keep the same gap from the other robots the robot sees (closing speed: their relative velocity); a welder,
    which cannot steer, is left to the free robot."""

    def __post_init__(self) -> None:
        rules = {"margin_m": (">= 0", lambda x: x >= 0), "brake_accel": ("in (0, 1]", lambda x: 0 < x <= 1),
                 "slide": ("in [0, 1]", lambda x: 0 <= x <= 1)}
        for name, (rule, ok) in rules.items():
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and ok(value)):
                raise OptionError(f"ShieldConfig.{name}={value!r}: must be {rule}")


def shield_actions(
    observations: np.ndarray, actions: np.ndarray, n_arcs: int, robot_radii: np.ndarray, dt: float, config: ShieldConfig = ShieldConfig(),
) -> np.ndarray:
    """(B, n, 2) forces made safe for (B, n, d) observations of cells with n robots, ``n_arcs`` arcs, k obstacles.

    ``robot_radii`` (n,) or (B, n): each robot's radius D_i; ``dt``: the control timestep (s). Returns a new array.
    """
    obs = np.asarray(observations, np.float64)
    u = np.array(actions, np.float64, copy=True)
    if obs.ndim != 3 or u.shape != (*obs.shape[:2], 2):
        raise ValueError(f"shield_actions: observations (B, n, d) and actions (B, n, 2), got {obs.shape} and {u.shape}")
    n = obs.shape[1]
    k, rest = divmod(obs.shape[2] - observation_layout(n, n_arcs, 0)["neighbours"].stop, OBSTACLE_SIZE)
    if rest or k < 0:
        raise ValueError(f"shield_actions: observation size {obs.shape[2]} does not fit {n} robots and {n_arcs} arcs")
    free = obs[..., 4] < 0.5  # the welding flag: a welder follows its seam whatever it is told
    v = obs[..., 2:4]
    radii = np.asarray(robot_radii, np.float64).reshape(-1, n)
    layout = observation_layout(n, n_arcs, k)
    # Every other body the robot sees: (visible, position relative to it, the velocity it closes with, contact distance)
    bodies = []
    if config.neighbours and n > 1:
        others = obs[..., layout["neighbours"]].reshape(*obs.shape[:2], n - 1, NEIGHBOUR_SIZE)
        for j in range(n - 1):  # the slot holds v_j - v: the robot closes on j with -(v_j - v)
            bodies.append((others[..., j, 0], others[..., j, 1:3], -others[..., j, 3:5], others[..., j, 5] + radii, False))
    slots = obs[..., layout["obstacles"]].reshape(*obs.shape[:2], k, OBSTACLE_SIZE)
    for j in range(k):  # after the neighbours: an obstacle cannot move aside, and its contact is what is judged
        bodies.append((slots[..., j, 0], slots[..., j, 1:3], v, slots[..., j, 3] + radii, True))
    limits = []
    for visible, rel, velocity, contact, is_obstacle in bodies:
        dist = np.linalg.norm(rel, axis=-1)
        towards = rel / np.maximum(dist, 1e-9)[..., None]
        gap = dist - contact - config.margin_m
        closing = np.sum(velocity * towards, axis=-1)
        allowed = np.sqrt(2.0 * config.brake_accel * np.maximum(gap - np.maximum(closing, 0.0) * dt, 0.0))
        push_limit = (allowed - closing) / dt  # the largest force towards the body this step
        across = np.stack([-towards[..., 1], towards[..., 0]], axis=-1)  # left of the line to the body
        side = np.where(np.sum(velocity * across, axis=-1) + 1e-3 * np.sum(u * across, axis=-1) < 0, -1.0, 1.0)
        limits.append((free & (visible > 0.5), towards, push_limit, across * side[..., None], is_obstacle))
    # A few sweeps of projections onto each half-plane u . towards <= push_limit and the force box; the first
    # sweep gives an obstacle's excess back across its line (slide), the later ones only project.
    for sweep in range(SWEEPS):
        for active, towards, push_limit, across, is_obstacle in limits:
            excess = np.sum(u * towards, axis=-1) - push_limit
            act = active & (excess > 0)
            if not act.any():
                continue
            slide = config.slide if (sweep == 0 and is_obstacle) else 0.0
            fixed = u + excess[..., None] * (slide * across - towards)
            u = np.where(act[..., None], fixed, u)
        u = np.clip(u, -1.0, 1.0)
    return u


class ShieldedPolicy:
    """Any weldcell policy with the clearance shield on its forces (``act`` and, when it has one, ``act_batch``)."""

    def __init__(self, policy: Any, config: ShieldConfig = ShieldConfig()) -> None:
        self.policy, self.config = policy, config
        self.name = f"{getattr(policy, 'name', 'policy')}+shield"
        self.source = getattr(policy, "source", "")
        if hasattr(policy, "act_batch"):
            self.act_batch = self._act_batch

    def __getattr__(self, name: str) -> Any:  # the wrapped policy's own attributes (size_free, layout, ...)
        if name.startswith("__") or "policy" not in self.__dict__:  # copy and pickle probe before __init__ ran
            raise AttributeError(name)
        return getattr(self.__dict__["policy"], name)

    def reset(self, env: Any) -> None:
        self.policy.reset(env)
        scene = env.scene
        self._agents = list(env.possible_agents)
        self._arcs = len(scene.arcs)
        self._radii = np.array([r.radius_m for r in scene.robots], np.float64)
        self._dt = float(env.task.config.control_timestep_s)

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        actions = self.policy.act(observations)
        live = [i for i, a in enumerate(self._agents) if a in actions]
        if not live:
            return actions
        obs = np.zeros((1, len(self._agents), len(next(iter(observations.values())))))
        u = np.zeros((1, len(self._agents), 2))
        for i in live:
            obs[0, i], u[0, i] = observations[self._agents[i]], actions[self._agents[i]]
        safe = shield_actions(obs, u, self._arcs, self._radii, self._dt, self.config)[0]
        return {self._agents[i]: safe[i].astype(np.float32) for i in live}

    def _act_batch(self, observations: np.ndarray) -> np.ndarray:
        u = self.policy.act_batch(observations)
        return shield_actions(observations, u, self._arcs, self._radii, self._dt, self.config).astype(np.float32)
