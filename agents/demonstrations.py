"""Demonstrations: the first episodes of a run driven by a scripted policy instead of the actors.

``TrainConfig.demo_episodes`` episodes at the start of training act with one of weldcell's
scripted policies (``demo_policy``: the reference planner's tracker by default) plus the
episode's exploration noise, and their transitions enter the replay buffer like any other:
the critic sees, from the first update on, what welding every arc without contact looks like,
which an untrained actor plus noise almost never shows it (learning from demonstrations, as in
DDPGfD, Vecerik et al. 2017, without its separate demonstration buffer or imitation loss). The
actors are trained on these rows by the same DDPG loss as on every other row.

The scripted policies run through :class:`weldcell.rollout.PerCellPolicies` and read the cell through a
read-only snapshot per step, as in evaluation; the learned policy never sees anything but its observations.
"""

from __future__ import annotations

import numpy as np

from agents.config import DEMONSTRATORS
from weldcell.errors import OptionError, WeldcellError
from weldcell.policies import make_policy
from weldcell.rollout import PerCellPolicies, run_episodes


SCRIPTED = {name: (lambda name=name: make_policy(name)) for name in DEMONSTRATORS}
"""The scripted policies a run can be demonstrated by, by name."""
FASTEST_CANDIDATES = tuple(SCRIPTED)
"""The scripted policies ``demo_policy = "fastest"`` chooses between."""
FASTEST_EPISODES = 5
"""Episodes each candidate runs on the cell before the run starts."""
FASTEST_SEED = 3_000_000
"""Start seeds of those episodes: away from the judged (0..) and the selection's (1,000,000..)."""


def fastest_policy(env, candidates: tuple[str, ...] = FASTEST_CANDIDATES, episodes: int = FASTEST_EPISODES) -> tuple[str, dict[str, tuple[float, float]]]:
    """The candidate that welds ``env``'s cell best: the highest share of clean completed episodes, then the fewest steps.

    -> (its name, {name: (clean completion rate, mean steps)}). On some cells greedy's tracker beats the planner's
    (a generated 2-robot cell: 90.1 steps against 98.0, the same 4.06 m), and actors that clone a slower
    demonstrator stay near it (docs/results.md). Deterministic: the same cell gives the same choice on resume.
    """
    seeds = [FASTEST_SEED + k for k in range(episodes)]
    scores: dict[str, tuple[float, float]] = {}
    for name in candidates:
        results = run_episodes(env, SCRIPTED[name](), seeds)
        scores[name] = (sum(r.clean_success for r in results) / len(results), sum(r.steps for r in results) / len(results))
    best = min(candidates, key=lambda name: (-scores[name][0], scores[name][1]))
    return best, scores


class Demonstrator:
    """A scripted policy per sub-environment of a vector env, restarted whenever its cell starts an episode."""

    def __init__(self, env, policy: str) -> None:
        self.env, self.name = env, policy
        self.cells = PerCellPolicies(SCRIPTED[policy](), env)

    def _restart_new_episodes(self) -> None:
        started = np.flatnonzero(self.env.cells.steps == 0)  # cells whose episode begins now: plan them afresh
        if started.size:
            self.cells.reset(started)

    def label(self, obs: np.ndarray) -> np.ndarray:
        """Its actions (B, N, 2) on states the actors reached (``demo_relabel``); NaN for a cell it cannot act in.

        The planner refuses to plan from a state where a robot touches an obstacle, which the actors reach and
        a demonstration never does: that cell's rows get no cloning target, and its policy starts afresh at the
        next step (a plan from the state then).
        """
        self._restart_new_episodes()
        actions = np.zeros((*obs.shape[:2], 2), np.float32)
        for b in range(len(obs)):
            try:
                actions[b] = self.cells.act(obs, np.arange(len(obs)) == b)[b]
            except WeldcellError:
                actions[b] = np.nan
                self.cells.reset(np.array([b]))
        return actions

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Actions (B, N, 2) in [-1, 1] for every cell, from observations (B, N, obs_dim)."""
        try:
            self._restart_new_episodes()
            return self.cells.act(obs, np.ones(len(obs), bool)).astype(np.float32)
        except Exception as error:  # a scripted policy's own failure: name it, and the way round it
            raise OptionError(
                f"train option --demo-policy {self.name}: it failed on {self.env.scene_arg} ({type(error).__name__}: {error}); "
                "train without demonstrations (--demo-episodes 0) or with --demo-policy greedy"
            ) from error
