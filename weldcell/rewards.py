"""The paper's rewards, eqs. (2)-(5), as plain functions of positions and states.

Per robot i and control step (eq. 2)::

    r_i = k1 * r_w + k2 * r_d + k3 * r_c

- r_w (eq. 3): 1 while robot i is welding, else 0.
- r_d (eq. 4): printed, the formula is garbled (taken literally it rewards
  distance). Our reading, which is what the text says it is for ("yield each
  free robot to find the nearest unsoldered welds"): 0 for a robot that is
  welding (hence 0 for everyone when all robots weld); for a free robot,
  minus the distance to the start of the nearest arc that is neither welded
  nor being welded, or 0 when no such arc is left. The paper's sigma only
  guards a division by zero, which this reading does not have.
- r_c (eq. 5): -1 when ||p_i - p_Ok|| <= D_i + D_m for some obstacle k. The
  paper also asks for no robot-robot collision: with
  ``robot_collision_penalty`` (on by default) a further -1 when
  ||p_i - p_j|| <= D_i + D_j for some other robot j. So r_c is in {0, -1, -2}.
"""

from __future__ import annotations

import numpy as np

from weldcell.geometry import pairwise_distances  # noqa: F401  (rewards.pairwise_distances: d(i, j, t) of eq. 4)
from weldcell.welding import path_distances

WEIGHT_PRESETS: dict[str, tuple[float, float, float]] = {
    "equal": (1.0, 1.0, 1.0),
    "weld": (5.0, 1.0, 1.0),
    "distance": (1.0, 5.0, 1.0),
    "collision": (1.0, 1.0, 5.0),
}
"""The paper's four weight sets (k1, k2, k3), section 4 and Fig. 1B."""


def welding_reward(welding: np.ndarray) -> np.ndarray:
    """Eq. (3): (n,) 1.0 where robot i is welding."""
    return welding.astype(np.float64)


def shared_welding_reward(r_w: np.ndarray, sharing: float) -> np.ndarray:
    """A training variant of eq. (3) (task option ``welding_reward_sharing``): (1 - sharing) * r_w + sharing * the
    mean of r_w over the robots of the cell (last axis). Summed over the robots it is r_w's sum: the team is paid
    the same welding, shared out."""
    return (1.0 - sharing) * r_w + sharing * r_w.mean(axis=-1, keepdims=True)


def distance_reward(d_start: np.ndarray, welding: np.ndarray, claimable: np.ndarray) -> np.ndarray:
    """Eq. (4), our reading: minus the distance of each free robot to its nearest claimable arc start.

    d_start (..., n, m): d(i, j, t), robot i to the start of arc j, metres;
    welding (..., n) bool (sa(i, t)); claimable (..., m) bool (neither welded
    nor being welded). Returns (..., n) <= 0; 0 in a cell with nothing claimable.
    """
    if d_start.shape[-1] == 0:
        return np.zeros(welding.shape)
    nearest = np.minimum.reduce(d_start, axis=-1, where=claimable[..., None, :], initial=np.inf)
    return np.where(welding | (nearest == np.inf), 0.0, -nearest)


DISTANCE_MATCHING = ("off", "always", "contested")
"""Values of the task option ``distance_matching``: where r_d pairs free robots with arcs (:func:`shaped_distance_reward`)."""


def shaped_distance_reward(d_start: np.ndarray, welding: np.ndarray, claimable: np.ndarray, matching: str = "off"
                           ) -> tuple[np.ndarray, np.ndarray | None]:
    """(r_d, robots that have an arc to go to) under the ``distance_matching`` option; (eq. 4, None) when off.

    ``contested`` pairs (:func:`matched_distance_reward`) only in cells with more free robots than claimable
    arcs, where the plain reading sends several robots to one arc; elsewhere r_d is eq. (4) as read.
    """
    if matching == "off":
        return distance_reward(d_start, welding, claimable), None
    paired, matched = matched_distance_reward(d_start, welding, claimable)
    if matching == "always":
        return paired, matched
    contested = ((~welding).sum(axis=-1) > claimable.sum(axis=-1))[..., None]
    has_arc = np.where(contested, matched, ~welding & claimable.any(axis=-1, keepdims=True))
    return np.where(contested, paired, distance_reward(d_start, welding, claimable)), has_arc


def matched_distance_reward(d_start: np.ndarray, welding: np.ndarray, claimable: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (4) with the arcs shared out: (r_d, matched), both (..., n).

    A training variant of :func:`distance_reward` (task option ``distance_matching``). Free robots and
    claimable arcs are paired closest pair first, each robot and arc at most once (the greedy
    policy's rule); a matched robot is charged its distance to its own arc's start, and a free robot
    left without one gets 0 and counts as idle. With the plain reading every free robot is drawn to
    the nearest claimable start, so when fewer arcs than free robots are left they race for the same
    one, and the loser runs into the winner as it captures.
    """
    shape = welding.shape
    n, m = d_start.shape[-2:]
    d = np.where(~welding[..., :, None] & claimable[..., None, :], d_start, np.inf).reshape(-1, n, m)
    reward, matched = np.zeros(d.shape[:2]), np.zeros(d.shape[:2], bool)
    cells = np.arange(len(d))
    for _ in range(min(n, m)):
        k = d.reshape(len(d), -1).argmin(axis=1)
        robot, arc = np.divmod(k, m)
        best = d[cells, robot, arc]
        ok = np.isfinite(best)
        if not ok.any():
            break
        c, robot, arc = cells[ok], robot[ok], arc[ok]
        reward[c, robot], matched[c, robot] = -best[ok], True
        d[c, robot, :] = np.inf
        d[c, :, arc] = np.inf
    return reward.reshape(shape), matched.reshape(shape)


def potential_shaping(potential_next: np.ndarray, potential: np.ndarray, gamma: float) -> np.ndarray:
    """γΦ(s') - Φ(s): potential-based shaping (Ng, Harada & Russell 1999), elementwise.

    With Φ = eq. (4)'s value (:func:`distance_reward`) it replaces r_d in training
    (task option ``distance_potential_gamma``): summed over an episode it telescopes,
    so it guides robots to the nearest claimable start without changing which
    policy is best for the welding and collision rewards.
    """
    return gamma * potential_next - potential


def idle_motion_reward(speed: np.ndarray, welding: np.ndarray, claimable: np.ndarray, penalty: float,
                       matched: np.ndarray | None = None) -> np.ndarray:
    """Optional extension of eq. (4): -penalty * speed for a free robot once no arc is claimable.

    Our reading of r_d gives such an idle robot 0 whatever it does, so a
    learned idle robot coasts about the cell (nothing damps it) and the
    paths are far from the paper's "near-shortest". speed (..., n) is in m/s;
    returns (..., n) <= 0, zeros in a cell while an arc is claimable or when penalty is 0.
    With ``matched`` (:func:`matched_distance_reward`) a free robot without an arc of its own is idle too.
    """
    if penalty == 0.0:
        return np.zeros(welding.shape)
    idle = ~welding & (~claimable.any(axis=-1, keepdims=True) if matched is None else ~matched)
    return np.where(idle, -penalty * speed, 0.0)


def obstacle_contact_distance(robot_radii: np.ndarray, obstacle_radii: np.ndarray) -> np.ndarray:
    """(..., n, k) D_i + D_m: the centre distance at which robot i touches obstacle k (eq. 5)."""
    return robot_radii[..., :, None] + obstacle_radii[..., None, :]


def robot_contact_distance(robot_radii: np.ndarray, others: np.ndarray) -> np.ndarray:
    """(..., n, n-1) D_i + D_j for robot i and its neighbour slots ``others[i]``."""
    return robot_radii[..., :, None] + robot_radii[..., others]


def touching(distance: np.ndarray, contact_distance: np.ndarray, margin: float | np.ndarray = 0.0) -> np.ndarray:
    """The contact test of eq. (5): ||p_a - p_b|| <= D_a + D_b (+ margin, a number or one per pair), elementwise."""
    return distance <= (contact_distance + margin if np.any(margin) else contact_distance)


def closing_speeds(positions: np.ndarray, velocities: np.ndarray, centers: np.ndarray, distance: np.ndarray) -> np.ndarray:
    """(B, n, k) how fast each robot nears each centre, in m/s (0 moving away): -v_i . (p_i - c_k) / ||p_i - c_k||.

    positions and velocities (B, n, 2), centers (B, k, 2), distance (B, n, k) = ||p_i - c_k||.
    """
    delta = positions[:, :, None, :] - centers[:, None, :, :]
    along = np.einsum("bnkd,bnd->bnk", delta, velocities)
    return np.maximum(0.0, -along / np.maximum(distance, 1e-9))


def any_contact(distance: np.ndarray, contact_distance: np.ndarray, margin: float | np.ndarray = 0.0) -> np.ndarray:
    """(..., n) bool: :func:`touching` for some entry of the last axis."""
    if distance.shape[-1] == 0:
        return np.zeros(distance.shape[:-1], bool)
    return np.logical_or.reduce(touching(distance, contact_distance, margin), axis=-1)


def obstacle_contacts(d_obstacle: np.ndarray, robot_radii: np.ndarray, obstacle_radii: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(..., n) bool: ||p_i - p_Ok|| <= D_i + D_m + margin for some obstacle k (the test of eq. 5 when margin is 0).

    d_obstacle (..., n, k) is ||p_i - p_Ok|| in metres; robot_radii (..., n), obstacle_radii (..., k).
    """
    return any_contact(d_obstacle, obstacle_contact_distance(robot_radii, obstacle_radii), margin)


def robot_contacts(d_neighbour: np.ndarray, robot_radii: np.ndarray, others: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """(..., n) bool: ||p_i - p_j|| <= D_i + D_j + margin for some other robot j (contact when margin is 0).

    d_neighbour (..., n, n-1) is the distance to robot ``others[i, s]``; robot_radii (..., n).
    """
    return any_contact(d_neighbour, robot_contact_distance(robot_radii, others), margin)


def near_welder(d_neighbour: np.ndarray, contact_distance: np.ndarray, welding: np.ndarray, others: np.ndarray, margin: float) -> np.ndarray:
    """(..., n) bool: robot i is free and within D_i + D_j + margin of a robot j that is welding.

    A training extension of eq. (5)'s robot term (task option ``welder_clearance_margin_m``): a welder
    rides its seam and its actions are ignored, so only the free robot can make room; charging it
    from farther away teaches it not to stop on a neighbour's seam. ``d_neighbour`` and
    ``contact_distance`` (..., n, n-1) are per neighbour slot ``others[i]``; ``welding`` (..., n).
    """
    to_welders = np.where(welding[..., others], d_neighbour, np.inf)  # a neighbour that is free never counts
    return ~welding & any_contact(to_welders, contact_distance, margin)


def on_active_seam(positions: np.ndarray, robot_radii: np.ndarray, welding: np.ndarray, seam_ends: np.ndarray,
                   margin: float = 0.0) -> np.ndarray:
    """(..., n) bool: robot i is free and within D_i + D_j + margin of the rest of the seam robot j is welding.

    A training extension of eq. (5)'s robot term (task option ``keep_off_seams``). A welder rides its seam
    from where it is now (``positions[..., j, :]``) to the arc's end (``seam_ends[..., j, :]``) and cannot
    steer, so a free robot anywhere on that stretch is a contact to come; only the free robot can prevent
    it. ``positions`` and ``seam_ends`` (..., n, 2) (a free robot's seam end is ignored), ``robot_radii``
    and ``welding`` (..., n).
    """
    seams = np.stack((positions, seam_ends), axis=-2)  # (..., n, 2, 2): welder j's seam as a two-point path
    distance = path_distances(seams[..., None, :, :, :], positions[..., :, None, :])  # (..., n, n): robot i, seam j
    reach = robot_radii[..., :, None] + robot_radii[..., None, :]
    pairs = ~welding[..., :, None] & welding[..., None, :]  # free i, welding j (never i itself)
    return np.any(pairs & touching(distance, reach, margin), axis=-1)


def other_robots(n: int) -> np.ndarray:
    """(n, n-1): for each robot, the indices of all the others in order (neighbour slots)."""
    return np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.int64).reshape(n, n - 1)


def collision_reward(obstacle_hit: np.ndarray, robot_hit: np.ndarray, robot_collision_penalty: bool = True) -> np.ndarray:
    """Eq. (5), plus the optional robot-robot term: (n,) in {0, -1, -2}."""
    reward = -obstacle_hit.astype(np.float64)
    if robot_collision_penalty:
        reward -= robot_hit
    return reward


def total_reward(weights: tuple[float, float, float], r_w: np.ndarray, r_d: np.ndarray, r_c: np.ndarray) -> np.ndarray:
    """Eq. (2): k1 r_w + k2 r_d + k3 r_c, per robot."""
    k1, k2, k3 = weights
    # x * 1.0 is x exactly: skipping the unit weights (the default set) changes no bit, only the time.
    return (r_w if k1 == 1.0 else k1 * r_w) + (r_d if k2 == 1.0 else k2 * r_d) + (r_c if k3 == 1.0 else k3 * r_c)
