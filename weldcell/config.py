"""Every task option (:class:`TaskConfig`): each is a keyword of :func:`weldcell.load` and a CLI flag."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from weldcell import rewards
from weldcell.errors import OptionError, UnknownOptionError


@dataclass
class TaskConfig:
    """Every task option; each is a keyword of :func:`weldcell.load` and a CLI flag."""

    weights: tuple[float, float, float] | str = (1.0, 1.0, 1.0)
    """Reward weights (k1, k2, k3) of eq. (2), as numbers or a "k1,k2,k3" string, or a preset name: equal, weld, distance, collision."""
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
    clearance_lookahead_s: float = 0.0
    """r_c's obstacle term (eq. 5) also fires where a robot, keeping its velocity, would come within clearance_margin_m of
    an obstacle in this many seconds (the margin grows by this * its closing speed on that obstacle); 0 adds nothing.
    A training option: at full speed a robot covers 10 cm a control step, more than a 5 cm margin, so a fixed margin
    warns only inside the last step before contact. The collision flags in ``info`` and every reported metric use the
    exact contact test."""
    welder_clearance_margin_m: float = 0.0
    """r_c's robot term (eq. 5) of a free robot already fires this close to a welding one (||p_i - p_j|| <= D_i + D_j +
    margin); 0 adds nothing to clearance_margin_m. A training option: a welder cannot steer, so only the free robot can
    make room. The collision flags in ``info`` and every reported metric use the exact contact test."""
    keep_off_seams: bool = False
    """r_c's robot term (eq. 5) of a free robot also fires while it is within contact distance (+ clearance_margin_m)
    of the rest of a seam being welded, from the welder to the arc's end; False is the paper. A training option: a
    welder cannot steer, so a robot standing on its seam is a contact to come, and the welder's path is known. The
    collision flags in ``info`` and every reported metric use the exact contact test."""
    collision_penalty_scale: float = 1.0
    """r_c (eq. 5) is multiplied by this; 1 is the paper. A training option: contact is what a solved policy must
    avoid, and eq. (5)'s -1 per step is small beside an episode's return (about +120 on paper)."""
    idle_motion_penalty: float = 0.0
    """r_d (eq. 4) of a free robot once no arc is claimable becomes -this * its speed (m/s) instead of 0; 0 is the paper."""
    welding_reward_sharing: float = 0.0
    """r_w (eq. 3) of every robot becomes (1 - this) * its own + this * the team's mean; 0 is the paper, 1 shares it
    fully. A training option: with each robot paid for its own welding, robots compete for the arcs (r_w sums to the
    same whatever the order, so a robot gains by welding more of them, sooner); shared, a robot gains as much from a
    teammate's weld as from its own, and discounting then favours welding in parallel, which shortens the makespan."""
    distance_potential_gamma: float = 0.0
    """0 is the paper: r_d (eq. 4) is Φ(s') = minus the distance to the nearest claimable start, every step. A value
    γ in (0, 1] pays it as potential-based shaping instead, γΦ(s') - Φ(s) (Ng et al. 1999), which leaves the best
    policy of the welding and collision rewards unchanged: a robot no longer gains by waiting outside its capture
    disc until the others have claimed the remaining arcs. Set γ to the learner's discount; a training option."""
    distance_matching: str = "off"
    """off is the paper's r_d (eq. 4): every free robot is charged its distance to the nearest claimable start.
    always pairs free robots and claimable arcs closest pair first, each once (greedy's rule): a robot is charged its
    distance to its own arc, and one left without an arc is idle (0, or idle_motion_penalty). contested pairs them only
    in a cell with more free robots than claimable arcs (True/False read as always/off). A training option: with the
    paper's reading, free robots race for the last arc and the loser runs into the winner as it captures."""
    velocity_limit_mps: float = 1.0
    """Per-axis speed limit of eq. (1)."""
    obstacles_in_the_way: float = 0.0
    """For ``random:`` scenes: the share of drawn layouts in which one obstacle is moved across a robot's straight way
    to its nearest seam start (``weldcell.generator.GeneratorConfig.obstacle_in_way``); 0 draws the generator's own
    layouts, which every evaluation and the held-out seeds use. A training option: the uniform draw seldom blocks a
    way, as ``paper``'s obstacles do, and a policy trained on it drives straight into them."""
    team_reward: bool = False
    """Return one scalar reward per step, the sum of the robots' eq. (2) rewards (for single-agent dm_env users,
    e.g. Shimmy's DmControlCompatibilityV0); False returns the (n,) per-robot rewards."""

    def __post_init__(self) -> None:
        if isinstance(self.weights, str) and "," in self.weights:  # "5,1,1", as the CLI's --weights takes it
            try:
                self.weights = tuple(float(w) for w in self.weights.split(","))
            except ValueError:
                raise OptionError(f"weights={_plain(self.weights)}: give three numbers k1,k2,k3 or a preset name") from None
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
        for name, zero in (("distance_potential_gamma", "0 is the paper's r_d"), ("welding_reward_sharing", "0 is the paper's r_w"),
                           ("obstacles_in_the_way", "0 draws uniform layouts")):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value <= 1.0):
                raise OptionError(f"{name}={_plain(value)}: must be a number in [0, 1] ({zero})")
        for name in ("sensing_radius_m", "start_jitter_m", "clearance_margin_m", "clearance_lookahead_s", "welder_clearance_margin_m",
                     "collision_penalty_scale", "idle_motion_penalty"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and np.isfinite(value) and value >= 0):
                raise OptionError(f"{name}={_plain(value)}: must be a number >= 0")
        if isinstance(self.distance_matching, (bool, np.bool_)):  # the option's first form, in run folders of 2026-12-15
            self.distance_matching = "always" if self.distance_matching else "off"
        if self.distance_matching not in rewards.DISTANCE_MATCHING:
            raise OptionError(f"distance_matching={_plain(self.distance_matching)}: choose one of {', '.join(rewards.DISTANCE_MATCHING)}")
        for name in ("robot_collision_penalty", "keep_off_seams", "team_reward"):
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
