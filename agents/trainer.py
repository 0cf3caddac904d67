"""The training loop: MADDPG (paper Algorithm 1) on B welding cells.

One round of the loop (:meth:`Trainer.train`) is Algorithm 1's inner loop for
B = ``num_envs`` episodes at once, in this order:

1. collect: episodes k .. k+B-1 start together, one per cell of
   :func:`weldcell.vector_env` (episode k's start jitter is seeded by (seed, k),
   whatever B); every control step is one batched actor call plus each
   episode's exploration noise (lines 3-7);
2. store: the live cells' transitions go into the replay buffer (line 8): the
   actions the env applied (zero for a welding robot) with the acting masks;
   a cell that ended waits for the round's last one, and the steps it is still
   stepped meanwhile are never stored; with ``n_step`` > 1 each step is stored
   as an n-step row (:mod:`agents.nstep`) once its n-th successor or its
   episode's end is seen, so a round still ends with every step stored;
3. update: one update round per ``update_every_steps`` transitions collected,
   so the replay ratio does not depend on B (lines 10-17); updates start with
   the first round that starts after the warm-up episodes;
4. commit: the round's metrics rows, then an evaluation and a checkpoint when
   their multiple of episodes fell in the round.

With B = 1 a round is one episode. Rounds are the unit of commit: SIGINT and
SIGTERM stop the same way, rolling an unfinished round back to its start
(buffer rows, step counters, networks, optimisers, RNGs); an unfinished
evaluation is redone on resume; then ``latest.pt`` is saved and ``weldcell
train`` exits 130. So ``--resume`` after an interrupt continues exactly as the
uninterrupted run would have. Everything on disk (the folder, its lock, the
CSVs, checkpoints and the replay buffer's generations) is
:class:`agents.run_folder.RunFolder`'s.

The trainer takes two tasks, built once by its caller: the training env's
(``train_task``, with the preset's training-only options) and the evaluation
env's (``eval_task``, the task as the user gave it), which picks the best
checkpoint.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import os
import platform
import signal
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

import weldcell
from agents.buffer import ReplayBuffer
from agents.nstep import NStepWindow
from agents.config import DEMONSTRATORS, MIN_COMPLETION_RATE, NETWORK_FIELDS, RATE_TOLERANCE, TrainConfig, failed_rates
from agents.maddpg import MADDPG, flushed_denormals, resolve_device, resolve_threads
from agents.memory import available_memory_bytes, check_memory, estimate_memory  # noqa: F401  (re-exported)
from agents.demonstrations import Demonstrator, fastest_policy
from agents.entity import Layout
from agents.sizes import CellSizes, pad_robots, pad_rows
from agents.noise import GaussianNoise
from agents.policy import MADDPGPolicy
from agents.run_folder import EVAL_FIELDS, SELECTION_FIELDS, RunFolder, RunLock, metrics_fields, task_options_dict  # noqa: F401  (RunLock re-exported)
from weldcell.config import TaskConfig
from weldcell.errors import CheckpointError, OptionError
from weldcell.evaluation import evaluate, score, summarize
from weldcell.generator import parse_layout_range
from weldcell.shield import ShieldedPolicy, shield_actions

EVAL_SEED = 1_000_000
"""Reset seeds of the evaluations during training (fixed, so scores compare across checkpoints)."""
EVAL_MAX_CELLS = 32
"""At most this many evaluation episodes run side by side (more run in turns)."""


@dataclass
class TrainResult:
    """What :meth:`Trainer.train` did."""

    run_dir: Path
    episodes: int
    """Episodes completed in total (including those before a resume)."""
    env_steps: int
    """Transitions collected in total: control steps of all cells together."""
    updates: int
    num_envs: int
    """Cells B stepped side by side."""
    interrupted: bool
    best_checkpoint: Path | None
    latest_checkpoint: Path
    best_metrics: dict[str, Any] | None
    wall_s: float
    """Seconds spent in this call."""
    env_steps_per_s: float
    """Environment steps per second of this call's wall-clock (acting, stepping, storing, updating)."""
    updates_per_s: float
    """MADDPG updates per second of time spent updating."""
    buffer_restored: bool | None
    """On resume: whether the replay buffer was restored (None when not resuming)."""
    budget_reached: bool = False
    """The run stopped at its ``max_minutes`` budget before ``episodes``."""


def _mean_of(losses: list[dict[str, float]], key: str) -> float | str:
    values = [l[key] for l in losses if key in l]
    return float(np.mean(values)) if values else ""  # empty cell: no update this episode


def _task(task: TaskConfig | Mapping[str, Any]) -> TaskConfig:
    return task if isinstance(task, TaskConfig) else TaskConfig.from_options(**task)


@dataclass
class _RoundMark:
    """The trainer's state at a round's start, to roll back a round cut short."""

    buffer: Any
    env_steps: int
    learner: dict[str, Any] | None
    """A deep copy of the learner's state; None when the round cannot update (warm-up)."""
    updates: int
    noise_rng: dict[str, Any]
    torch_rng: torch.Tensor


class _Explorer:
    """The acting policy of a round as the rollout loop's batched policy (``act_batch``)."""

    def __init__(self, act: Any) -> None:
        self.act_batch = act

    def reset(self, env: Any) -> None:
        """Nothing to check: the learner was built for this cell."""


def _cloning_targets(expert: np.ndarray, labelled: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Rows' demonstrator actions (R, N, act_dim), NaN where it gave none -> (targets with 0 there, (R,) 1.0 where given);
    rows of a round without labels (``labelled`` False) are given none."""
    given = np.isfinite(expert).all(axis=(1, 2)) & labelled
    return np.where(given[:, None, None], expert, 0.0).astype(np.float32), given.astype(np.float32)


class _Padding:
    """A round's rows into the learner's: identity for one size; over a range, padded to its largest (agents.sizes)."""

    def __init__(self, source: Layout | None = None, target: Layout | None = None) -> None:
        self.source, self.target = source, target

    def rows(self, obs: np.ndarray) -> np.ndarray:
        return obs if self.source is None else pad_rows(obs, self.source, self.target)

    def robots(self, values: np.ndarray) -> np.ndarray:
        return values if self.source is None else pad_robots(values, self.target.n_robots)


_NO_PADDING = _Padding()


def lr_factor(decay_start: int, episode: int, total: int) -> float:
    """The learning rates' fraction in episode ``episode`` (0-based) of ``total``: 1 before ``decay_start``
    (0: always 1), then falling linearly to 1/(total - decay_start) in the last episode."""
    if decay_start <= 0 or episode < decay_start or total <= decay_start:
        return 1.0
    return (total - episode) / (total - decay_start)


def contact_rate(metrics: Mapping[str, Any]) -> float:
    """The fraction of an evaluation's episodes that touched something: the worse of its obstacle and robot rates."""
    return max(1.0 - float(metrics["obstacle_free_rate"]), float(metrics["robot_collision_rate"]))


def next_contact_multiplier(multiplier: float, metrics: Mapping[str, Any], config: TrainConfig) -> float:
    """λ after a training evaluation with ``metrics``: / e^η while it does not weld every arc, x e^η while it
    does but touches too often, else as it was (solved: both hold); kept in [1/max, max].

    Contacts are the solved rule's constraint, not a price: a multiplier on them (a Lagrange multiplier, as in
    constrained RL, e.g. Tessler et al. 2019's reward-constrained policy optimisation) moves the weight of r_c
    against r_w and r_d (eq. 2) to where the policy keeps clear and still welds, whatever the weights or the
    cell. The task comes first: an untrained policy touches things because it cannot yet weld, and a
    multiplier that rose on those contacts held the robots back (docs/learner.md, "Contacts as a constraint").
    """
    step = config.contact_multiplier_step
    if float(metrics["completion_rate"]) < MIN_COMPLETION_RATE - RATE_TOLERANCE:  # the solved rule's 98 %
        multiplier /= math.exp(step)
    elif contact_rate(metrics) > config.contact_rate_limit + RATE_TOLERANCE:
        multiplier *= math.exp(step)
    top = config.contact_multiplier_max
    return float(min(max(multiplier, 1.0 / top), top))


def selection_key(metrics: Mapping[str, Any]) -> tuple[float, ...]:
    """The order that picks ``best.pt``, compared key by key: meeting the solved rule's rates first
    (:func:`agents.config.failed_rates`), then :func:`weldcell.evaluation.score` (success, robot-contact-free, -makespan).

    Success alone first let a policy that welded 30 of 30 but touched another robot in 3 of them stay
    best against a later one confirmed at 99 % success and 1 % contact over 100 episodes.
    """
    return (float(not failed_rates(metrics)), *score(metrics))


def _confirmation_words(pooled: Mapping[str, Any]) -> str:
    """The training log's note on a confirmed evaluation."""
    return f"; confirmed over {pooled['episodes']}: success {pooled['success_rate']:.0%}, robot-contact-free {pooled['robot_contact_free_rate']:.0%}"


def _episode_seed(seed: int, episode: int) -> int:
    # Independent of the number of episodes before a resume: episode k always gets the same jitter.
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


class Trainer:
    """MADDPG on B welding cells (``weldcell.vector_env``), writing a run folder (:class:`agents.run_folder.RunFolder`).

    ``train_task`` configures the training cells and ``eval_task`` the evaluation
    cells (None: the training task, e.g. a plain dict of task options for both);
    each is a :class:`weldcell.config.TaskConfig` or its keyword options.
    """

    def __init__(
        self,
        config: TrainConfig,
        scene: str,
        train_task: TaskConfig | Mapping[str, Any],
        run_dir: str | os.PathLike,
        *,
        eval_task: TaskConfig | Mapping[str, Any] | None = None,
        resume: bool = False,
        preset: str | None = None,
        init: Mapping[str, Any] | None = None,
        log: Callable[[str], None] = print,
    ) -> None:
        """``init``: a loaded checkpoint whose networks a new run starts from (``weldcell train --init``; its
        ``"source"`` names it in messages and config.json); its network fields must be the config's."""
        self.config, self.scene, self.preset, self.log, self.resume = config, str(scene), preset, log, resume
        self.init_source = None if init is None else str(init.get("source", "checkpoint"))
        self.train_task = _task(train_task)
        self.eval_task = self.train_task if eval_task is None else _task(eval_task)
        self.folder = RunFolder(run_dir, resume=resume, log=log)  # checks the path only; taken below
        self.run_dir = self.folder.path
        torch.set_num_threads(resolve_threads(config.torch_threads))
        torch.manual_seed(config.seed)
        self.device = resolve_device(config.device)
        self.num_envs = config.num_envs
        layouts = parse_layout_range(self.scene)
        self.sizes = CellSizes(layouts, self.num_envs, task_options_dict(self.train_task), config.seed) if layouts and not layouts.fixed else None
        """A range of cell sizes (``random:2-4,2-8,0-4``): one env per size, rows padded to the largest (agents.sizes); None for one size."""
        if self.sizes is not None:
            if config.arch != "entity":
                raise OptionError(f"--scene {self.scene}: a range of cell sizes needs a size-free policy; train it with --arch entity")
            per_size = math.ceil(config.eval_episodes / len(self.sizes.eval_sizes))
            self.eval_envs = [self.sizes.env(size, min(per_size, EVAL_MAX_CELLS), task_options_dict(self.eval_task), "eval")
                              for size in self.sizes.eval_sizes]
            self.env = self.sizes.env(self.sizes.size_of_round(0))  # each round takes its own size's (run_round)
            self.agents = self.sizes.agents()
            self.obs_dim, self.act_dim = self.sizes.layout.row_size, int(self.env.single_action_space.shape[-1])
        else:
            # No autoreset: every episode of a round is reset with its own seed, as in weldcell.rollout.
            self.env = weldcell.vector_env(self.scene, num_envs=self.num_envs, autoreset_mode="disabled", **task_options_dict(self.train_task))
            # Evaluation runs every episode of an evaluation side by side (one batched actor call per step).
            self.eval_envs = [weldcell.vector_env(
                self.scene, num_envs=min(config.eval_episodes, EVAL_MAX_CELLS), autoreset_mode="disabled", **task_options_dict(self.eval_task)
            )]
            self.agents = [robot.name for robot in self.eval_envs[0].scenes[0].robots]
            self.obs_dim = int(self.eval_envs[0].single_observation_space.shape[-1])
            self.act_dim = int(self.eval_envs[0].single_action_space.shape[-1])
            if self.env.single_observation_space.shape != (len(self.agents), self.obs_dim):
                raise OptionError(f"{self.scene}: the training cells observe {self.env.single_observation_space.shape}, "
                                  f"the evaluation env {(len(self.agents), self.obs_dim)}")
        """``env``: the B training cells of this round (``autoreset_mode="disabled"``), on the training task;
        ``eval_envs``: the evaluation cells, on the evaluation task (no training-only shaping), one env per size evaluated."""
        self.eval_env = self.eval_envs[0]
        self.metrics_fields = metrics_fields(self.agents, sizes=self.sizes is not None)
        n = len(self.agents)
        n_arcs = self.sizes.layout.n_arcs if self.sizes is not None else len(self.eval_env.scenes[0].arcs)
        # Before anything large is allocated: a huge scene must fail here, in one line.
        self.memory_estimate_bytes = check_memory(config, n, self.obs_dim, self.act_dim, where=f"{self.scene}: ")
        self.folder.take()
        try:
            seeds = np.random.SeedSequence(config.seed).spawn(2)
            self.learner = MADDPG(n, self.obs_dim, self.act_dim, config, self.device, n_arcs=n_arcs, padded=self.sizes is not None)
            if init is not None and not resume:
                self._init_networks(init)
            self.buffer = ReplayBuffer(config.buffer_size, n, self.obs_dim, self.act_dim, seed=seeds[0])
            self.noise = GaussianNoise(
                config.noise_std_start, config.noise_std_end, config.noise_decay_episodes, seed=seeds[1], correlation=config.noise_correlation
            )
            # The scripted policy of the first demo_episodes (agents.demonstrations); None without.
            self._demonstrators: dict[int, Demonstrator] = {}
            self._demo_name = self._demo_policy() if config.demo_episodes > 0 else None
            self._expert = np.zeros((self.num_envs, n, self.act_dim), np.float32)  # its last actions, before the noise
            self.episode = 0
            """Episodes completed."""
            self.env_steps = 0
            self.best_score: tuple[float, ...] | None = None
            self.best_metrics: dict[str, Any] | None = None
            self.buffer_restored: bool | None = None
            self.pending_eval = False
            """An evaluation due at ``episode`` was cut short by an interrupt; train() runs it first."""
            self.wall_s_before = 0.0
            """Training wall-clock of the sessions before this one (from the checkpoint resumed)."""
            self._session_start = time.perf_counter()
            self._update_time = 0.0
            self._interruptible_now = False
            self._stop_signal: int | None = None
            if resume:
                self.buffer_restored = self.folder.restore(self.buffer, self.device, self._load_state)
        except BaseException:
            self.close()
            raise

    def _init_networks(self, payload: Mapping[str, Any]) -> None:
        """The learner's networks from ``payload``'s (entity networks fit any cell; the fixed-slot ones only the same size)."""
        source = self.init_source
        theirs = TrainConfig.from_dict(payload["config"])
        differ = [f"{k} {getattr(theirs, k)} (this run: {getattr(self.config, k)})" for k in NETWORK_FIELDS if getattr(theirs, k) != getattr(self.config, k)]
        if differ:
            raise CheckpointError(f"--init {source}: its networks have {', '.join(differ)}; leave those flags out to take the checkpoint's")
        if theirs.arch != "entity" and (payload["agents"] != self.agents or int(payload["obs_dim"]) != self.obs_dim):
            raise CheckpointError(f"--init {source}: fixed-slot networks of {len(payload['agents'])} robots and observations of size "
                                  f"{payload['obs_dim']} do not fit {self.scene}; start from an --arch entity checkpoint for another size")
        try:
            self.learner.load_networks(payload["learner"])
        except (RuntimeError, KeyError) as exc:
            raise CheckpointError(f"--init {source}: its weights do not fit its own config ({type(exc).__name__}); the file is inconsistent") from None
        self.log(f"init: the networks start from {source}" + (f", with the {self.preset} preset" if self.preset else ""))

    def close(self) -> None:
        """Release the run folder (its lock); the trainer can still be read, and train() takes it again."""
        self.folder.release()

    # --- the loop (Algorithm 1) -------------------------------------------------

    def train(self, episodes: int | None = None, progress: bool = True) -> TrainResult:
        """Train until ``episodes`` (default: the config's) have been completed in total.

        SIGINT and SIGTERM stop it cleanly (see the module docstring): the result
        then has ``interrupted=True`` and ``latest.pt`` holds the last whole round of episodes.
        """
        from tqdm import tqdm

        total = self.config.episodes if episodes is None else int(episodes)
        self.folder.take_again()  # a second train() call: the folder and its state are this trainer's own
        self._stop_signal = None
        previous_handlers = self._install_signal_handlers()
        try:
            with flushed_denormals():  # Adam's subnormal moments: a 60-episode paper run on 2 threads 58.2 s (updates only) -> 51.9 s
                return self._train(total, progress, tqdm)
        finally:
            for sig, handler in previous_handlers.items():
                signal.signal(sig, handler)
            self.close()

    def _train(self, total: int, progress: bool, tqdm: Any) -> TrainResult:
        cfg = self.config
        self.folder.write_config(self.config_dict())
        writer = self.folder.tensorboard(purge_step=self.episode + 1 if self.resume else None)
        self._update_time = 0.0
        start_time, start_steps, start_updates = time.perf_counter(), self.env_steps, self.learner.updates
        self._session_start = start_time
        interrupted = budget_reached = False
        if cfg.shield:
            self.log("shield: the actors' forces pass the clearance shield (weldcell/shield.py) in every round and evaluation "
                     "(--no-shield: without)")
        if cfg.demo_every_rounds > 0:
            self.log(f"demonstrations: after episode {cfg.demo_episodes}, one round of {self.num_envs} episodes in every {cfg.demo_every_rounds} too")
        if self.episode < cfg.demo_episodes:
            self.log(f"demonstrations: episodes {self.episode + 1}-{cfg.demo_episodes} act with the {self._demo_name} policy plus noise "
                     "(--demo-episodes 0: none)")
        bar = tqdm(
            total=total,
            initial=min(self.episode, total),
            desc="train",
            unit="ep",
            disable=not progress,
            dynamic_ncols=True,
            file=sys.stderr,
        )
        try:
            if self.pending_eval:  # cut short by the interrupt that ended the previous session
                self._evaluate_and_report(writer, bar)
            budget_reached = self._budget_spent(total)
            if budget_reached:  # a resumed run whose budget was already spent: nothing to do but say so
                bar.write(f"time budget already spent: {self.run_wall_s() / 60:.1f} min of training (--max-minutes {cfg.max_minutes:g}); "
                          "resume with a larger --max-minutes to continue")
            while self.episode < total and not budget_reached:
                t_round, round_start = time.perf_counter(), self.episode
                schedule = self._schedule_episode(total)  # read once: the noise and the learning rates agree
                self.learner.set_lr_factor(lr_factor(cfg.lr_decay_start, schedule, total))
                self.learner.bc_q_filter = cfg.demo_bc_q_filter and schedule >= cfg.demo_bc_q_filter_start
                # 1-3: a round of episodes with exploration noise, stored, updating as transitions come in.
                rows = self._collect_round(min(self.num_envs, total - self.episode), schedule)
                # 4: commit. From here to the next round a signal only sets _stop_signal: the round is committed whole.
                self._log_round(rows, time.perf_counter() - t_round, start_time, writer, bar)
                # A run at its wall-clock budget ends here as if this were its last episode: evaluated and saved.
                budget_reached = self._budget_spent(total)
                last = self.episode == total or budget_reached
                if cfg.eval_every_episodes > 0 and self._reached(cfg.eval_every_episodes, round_start, last) and self.episode > cfg.warmup_episodes:
                    self._evaluate_and_report(writer, bar)
                if not last and self._reached(cfg.checkpoint_every_episodes, round_start, last=False):
                    self.save_latest()  # the last round's is the one written after the loop, once
                if self._stop_signal is not None:
                    raise KeyboardInterrupt
                if budget_reached:
                    bar.write(f"time budget reached: {self.run_wall_s() / 60:.1f} min of training (--max-minutes {cfg.max_minutes:g}), "
                              f"stopping at episode {self.episode} of {total}")
        except KeyboardInterrupt:
            interrupted = True
            name = signal.Signals(self._stop_signal).name if self._stop_signal is not None else "SIGINT"
            bar.write(f"interrupted ({name}): saving the latest checkpoint (episode {self.episode}) ...")
        finally:
            bar.close()
            writer.flush()
            writer.close()
        latest = self.save_latest()
        if cfg.eval_every_episodes > 0 and self.best_score is None and not interrupted:
            self.evaluate_now()  # a run shorter than the warm-up still gets a best.pt
        wall = time.perf_counter() - start_time
        steps = self.env_steps - start_steps
        updates = self.learner.updates - start_updates
        best = self.folder.best
        return TrainResult(
            run_dir=self.run_dir,
            episodes=self.episode,
            env_steps=self.env_steps,
            updates=self.learner.updates,
            num_envs=self.num_envs,
            interrupted=interrupted,
            best_checkpoint=best if best.exists() else None,
            latest_checkpoint=latest,
            best_metrics=self.best_metrics,
            wall_s=wall,
            env_steps_per_s=steps / max(wall, 1e-9),
            updates_per_s=updates / max(self._update_time, 1e-9),
            buffer_restored=self.buffer_restored,
            budget_reached=budget_reached,
        )

    @property
    def demonstrator(self) -> Demonstrator | None:
        """The scripted policy of the demonstration episodes on this round's cells (one per env); None without."""
        if self._demo_name is None:
            return None
        if id(self.env) not in self._demonstrators:
            self._demonstrators[id(self.env)] = Demonstrator(self.env, self._demo_name)
        return self._demonstrators[id(self.env)]

    def _demo_policy(self) -> str:
        """``demo_policy``, with ``fastest`` resolved on the evaluation cell (agents.demonstrations.fastest_policy);
        over a range of sizes, whose every episode is another layout, ``fastest`` is the first demonstrator (the planner)."""
        if self.config.demo_policy != "fastest":
            return self.config.demo_policy
        if self.sizes is not None:
            self.log(f"demonstrations: --demo-policy fastest over a range of sizes is {DEMONSTRATORS[0]} (each episode has its own layout)")
            return DEMONSTRATORS[0]
        name, scores = fastest_policy(self.eval_env)
        shown = ", ".join(f"{k} {rate * 100:.0f} % clean in {steps:.1f} steps" for k, (rate, steps) in scores.items())
        self.log(f"demonstrations: --demo-policy fastest chose {name} on this cell ({shown})")
        return name

    def _budget_spent(self, total: int) -> bool:
        """The run has episodes left but its training wall-clock has reached ``max_minutes`` (0: never)."""
        return self.episode < total and 0.0 < self.config.max_minutes <= self.run_wall_s() / 60.0

    def _schedule_episode(self, total: int) -> float:
        """The episode the noise and learning-rate schedules are at: this one, or with ``schedule_over_budget`` the
        budget's share of ``total`` if further (short of the last episode, where the learning rates stay > 0)."""
        cfg = self.config
        if not (cfg.schedule_over_budget and cfg.max_minutes > 0.0):
            return float(self.episode)
        spent = min(self.run_wall_s() / 60.0 / cfg.max_minutes, 1.0)
        return max(float(self.episode), min(total * spent, total - 1.0))

    def _reached(self, every: int, round_start: int, last: bool) -> bool:
        """A multiple of ``every`` episodes fell in the round just committed (with B = 1: every ``every``), or it was the run's ``last``."""
        return self.episode // every > round_start // every or last

    def _collect_round(self, count: int, schedule_episode: float | None = None) -> list[dict[str, Any]]:
        """:meth:`run_round`, undone whole if a signal cuts it short (then KeyboardInterrupt)."""
        mark = self._mark_round(count)
        try:
            with self._interruptible():
                return self.run_round(count, schedule_episode)
        except KeyboardInterrupt:
            self._rollback_round(mark)
            raise

    def run_round(self, count: int, schedule_episode: float | None = None) -> list[dict[str, Any]]:
        """Episodes ``episode`` .. ``episode + count - 1`` side by side, one per cell (lines 3-18).

        ``schedule_episode``: where the noise schedule stands for the round's first episode
        (:meth:`_schedule_episode`; None: at ``episode``).

        Every cell starts its episode at once (``count`` <= B; the other cells idle)
        and the round lasts until the last of them ends; a cell that ended waits
        (it is still stepped, with the batch) and its transitions from then on are
        not stored. Each batch step is one actor call for every cell and robot and
        one push of the live cells' transitions, then the update rounds those
        transitions made due (one per ``update_every_steps`` transitions, whatever B).
        Updates run only in rounds that start after the warm-up.

        Returns the episodes' metrics rows in episode order; the caller counts them once written.
        """
        from weldcell.rollout import run_episodes

        cfg = self.config
        B = self.num_envs
        episodes = self.episode + np.arange(B)
        updating = self.episode >= cfg.warmup_episodes
        pad = self._round_padding()  # identity for one size; else this round's env, its rows padded to the largest size
        # A round is demonstrations whole (its cells start their episodes together): one before demo_episodes,
        # then every demo_every_rounds-th.
        demo_round = self.episode < cfg.demo_episodes or (cfg.demo_every_rounds > 0 and (self.episode // B) % cfg.demo_every_rounds == 0)
        labelled = demo_round or cfg.demo_relabel  # rows with a cloning target
        random_rows = (episodes < cfg.warmup_episodes) & cfg.warmup_random_actions & (not demo_round)
        ahead = 0.0 if schedule_episode is None else schedule_episode - self.episode  # > 0 only when the budget runs the schedules
        sigmas = np.array([self.noise.std(float(k) + ahead) for k in episodes])
        self.noise.reset()  # line 2, for every episode of the round
        losses: list[dict[str, float]] = []
        ends: dict[int, tuple[int, int, int]] = {}  # id(result) -> env steps, updates, losses when it ended
        # Every episode of the round starts and ends inside it, so the window is empty between rounds.
        window = NStepWindow(cfg.n_step, cfg.gamma, B) if cfg.n_step > 1 else None

        def store_and_update(obs, actions, rewards, next_obs, terminated, truncated, live) -> None:
            reward = pad.robots(rewards.astype(np.float32))
            obs, next_obs = pad.rows(obs), pad.rows(next_obs)
            # What the env applied, not the policy's noisy output: a welding robot's action is ignored (zero),
            # and its row is marked, so its critic sees the true joint action and its actor gets no gradient there.
            # A robot a padded row's cell lacks is marked not acting either.
            applied = pad.robots(self.env.applied_actions.astype(np.float32))
            acting = pad.robots((~self.env.ignored_actions).astype(np.float32))
            next_acting = pad.robots((~self.env.welding).astype(np.float32))
            cost = pad.robots(self.env.collision_rewards.astype(np.float32))  # k3 r_c, stored beside r for the contact constraint
            # A demonstration row keeps the demonstrator's own action beside the applied one (the cloning target).
            # With demo_relabel every row does: the demonstrator's action on the state the actors reached (DAgger),
            # NaN in a cell it could not act in (Demonstrator.label), whose row then has no target.
            expert = self._expert if labelled else np.zeros_like(applied)
            if window is None:
                target, has_target = _cloning_targets(expert[live], labelled)
                self.buffer.add_batch(
                    obs[live], applied[live], reward[live], next_obs[live], terminated[live], truncated[live], acting[live], next_acting[live],
                    None, cost[live], has_target, target,  # a one-step row's horizon: 1
                )  # line 8
            else:  # n-step rows: a step is stored once its n-th successor (or its episode's end) is seen
                # r and k3 r_c as two channels of one reward: each is summed over the horizon the same way; the
                # applied and the demonstrator's actions as the two halves of one action, both taken at x_t.
                o, a, both, o2, term, trunc, act, next_act, h = window.push(
                    obs, np.concatenate([applied, expert], axis=-1), np.stack([reward, cost], axis=-1), next_obs, terminated, truncated,
                    acting, next_acting, live,
                )
                target, has_target = _cloning_targets(a[..., self.act_dim :], labelled)
                self.buffer.add_batch(o, a[..., : self.act_dim], both[..., 0], o2, term, trunc, act, next_act, h, both[..., 1],
                                      has_target, target)
            before = self.env_steps
            self.env_steps += int(live.sum())
            due = self.env_steps // cfg.update_every_steps - before // cfg.update_every_steps
            if updating and due and len(self.buffer) >= cfg.batch_size:
                t0 = time.perf_counter()
                for _ in range(due * cfg.updates_per_round):
                    losses.append(self.learner.update(self._sample()))  # lines 10-17
                self._update_time += time.perf_counter() - t0

        def ended(result) -> None:
            ends[id(result)] = (self.env_steps, self.learner.updates, len(losses))

        # Lines 3-9 in the one rollout loop: reset with each episode's seed, act (μ_i(o_i) + P_t), step.
        explorer = _Explorer(lambda obs: self._act(obs, sigmas, random_rows, demo_round, pad))
        seeds = [_episode_seed(cfg.seed, int(k)) for k in episodes[:count]]
        results = run_episodes(self.env, explorer, seeds, on_transition=store_and_update, on_episode=ended)
        rows = []
        for b, result in enumerate(results):
            end_env_steps, end_updates, end_losses = ends[id(result)]
            rows.append({
                "episode": int(episodes[b]) + 1,
                **({} if pad.source is None else {"cell": f"{pad.source.n_robots}x{pad.source.n_arcs}x{pad.source.n_obstacles}"}),
                "steps": result.steps,
                "return_total": float(np.sum(result.returns)),
                **{f"return_{a}": float(r) for a, r in zip(self.agents, result.returns)},
                "arcs_welded": result.arcs_welded,
                "all_welded": int(result.completed),
                "obstacle_collision": int(result.obstacle_collision),
                "obstacle_contact_steps": result.obstacle_contact_steps,
                "robot_collision": int(result.robot_collision),
                "robot_contact_steps": result.robot_contact_steps,
                "path_length_m_total": float(np.sum(result.path_length_m)),
                **{f"path_length_m_{a}": float(p) for a, p in zip(self.agents, result.path_length_m)},
                "noise_std": float(sigmas[b]),
                "env_steps": end_env_steps,
                "updates": end_updates,
                # The updates made while this episode ran.
                "critic_loss": _mean_of(losses[:end_losses], "critic_loss"),
                "actor_loss": _mean_of(losses[:end_losses], "actor_loss"),  # absent in updates skipped by policy_delay
            })
        return rows

    def _act(self, obs: np.ndarray, sigmas: np.ndarray, random_rows: np.ndarray, demo_round: bool, pad: _Padding = _NO_PADDING) -> np.ndarray:
        """Line 5 for every cell: observations (B, n, obs_dim) -> actions (B, n, act_dim) in [-1, 1].

        One actor call for the whole batch (in a ``demo_round`` the
        demonstrator's actions instead; with ``demo_relabel`` the demonstrator
        acts beside the actors, its actions kept as the rows' cloning targets
        and not applied), then the noise of each cell's episode
        (σ per cell); cells in ``random_rows`` act uniformly at random (warm-up
        with ``warmup_random_actions``). Over a range of sizes the actors read the
        rows padded (``pad``, the round's) and the noise is drawn for the largest
        cell's N robots, whatever the round's size.
        """
        shape = (obs.shape[0], len(self.agents), self.act_dim)
        actions = np.zeros(shape, np.float32)
        if self.config.demo_relabel and not demo_round:  # the demonstrator's label for the same state, not applied (DAgger)
            self._expert = pad.robots(self.demonstrator.label(obs))
        if not random_rows.all():
            if demo_round:
                mu = self._expert = pad.robots(self.demonstrator.act(obs))
            else:
                with torch.no_grad():
                    # Robot i's actor takes the B cells' o_i as one batch: (N, B, obs_dim).
                    mu = self.learner.actors(torch.as_tensor(pad.rows(obs), device=self.device).transpose(0, 1))
                mu = mu.transpose(0, 1).cpu().numpy()
            if np.any(sigmas > 0.0):
                # GaussianNoise.__call__ with one σ per cell: the same draws, the same clip.
                actions = np.clip(mu + sigmas[:, None, None] * self.noise.sample(shape), -1.0, 1.0).astype(np.float32)
            else:
                actions = np.clip(mu, -1.0, 1.0)
        if random_rows.any():
            uniform = self.noise.rng.uniform(-1.0, 1.0, shape).astype(np.float32)
            actions = np.where(random_rows[:, None, None], uniform, actions)
        actions = actions[:, : obs.shape[1]]
        if self.config.shield and not demo_round:  # the env applies (and the rows store) the shielded forces
            actions = shield_actions(obs, actions, len(self.env.scenes[0].arcs), self.env.cells.robot_radii,
                                     self.env.config.control_timestep_s).astype(np.float32)
        return actions

    def _round_padding(self) -> _Padding:
        """Over a range of sizes: take this round's env (its size drawn from the round's first episode) and its padding."""
        if self.sizes is None:
            return _NO_PADDING
        size = self.sizes.size_of_round(self.episode)
        self.env = self.sizes.env(size)
        return _Padding(Layout(*size), self.sizes.layout)

    def _sample(self):
        # Line 11 sits inside the agent loop: with sample_per_agent a minibatch per robot, stacked (one index draw).
        minibatches = len(self.agents) if self.config.sample_per_agent else None
        return self.buffer.sample(self.config.batch_size, self.device, minibatches=minibatches)

    def _log_round(self, rows: list[dict[str, Any]], round_s: float, start_time: float, writer: Any, bar: Any) -> None:
        """Write the round's metrics rows and TensorBoard scalars, counting each episode as its row is written."""
        rate = sum(r["steps"] for r in rows) / max(round_s, 1e-9)
        for row in rows:
            row["wall_s"] = round(time.perf_counter() - start_time, 3)
            row["steps_per_s"] = round(rate, 1)  # of the round: every cell's transitions together
            self.folder.append_metrics(row, self.metrics_fields)
            self.episode += 1
            for key in ("return_total", "arcs_welded", "obstacle_contact_steps", "robot_contact_steps", "steps", "path_length_m_total", "noise_std"):
                writer.add_scalar(f"episode/{key}", row[key], self.episode)
            for key in ("critic_loss", "actor_loss"):
                if row[key] != "":
                    writer.add_scalar(f"loss/{key.removesuffix('_loss')}", row[key], self.episode)
        bar.update(len(rows))
        bar.set_postfix_str(
            f"ret {np.mean([r['return_total'] for r in rows]):7.1f} arcs {np.mean([r['arcs_welded'] for r in rows]):.3g} "
            f"coll {sum(r['obstacle_contact_steps'] for r in rows)}/{sum(r['robot_contact_steps'] for r in rows)} {rate:.0f} st/s"
        )

    # --- evaluation -----------------------------------------------------------

    def evaluate_now(self) -> tuple[dict[str, Any], bool, dict[str, Any] | None]:
        """Evaluate the deterministic actors on every evaluation episode; write best.pt if this is the best so far
        -> (the evaluation's metrics, whether best.pt was written, the confirmation's pooled metrics or None).

        Every evaluation runs in full (no early stop), so eval.csv and TensorBoard
        hold the policy's real score at every checkpoint, good or bad.
        """
        cfg = self.config
        policy = MADDPGPolicy(self.learner.policy_actors, self.agents, self.obs_dim, self.device, "training")
        if cfg.shield:  # judged as it acts
            policy = ShieldedPolicy(policy)
        # An interrupt may cut the rollouts short: the evaluation is then redone on resume (pending_eval).
        self.pending_eval = True
        with self._interruptible():
            episodes = self._evaluate(policy, cfg.eval_episodes, EVAL_SEED)
            metrics, confirmation = summarize(episodes, self.eval_env.config.time_limit_steps), None
            current = selection_key(metrics)
            rates_met = current[0] > 0.0
            if cfg.eval_confirm_episodes > 0 and rates_met and (self.best_score is None or current > self.best_score):
                # Looks solved and best: scored on more start seeds before it becomes best.pt.
                more = self._evaluate(policy, cfg.eval_confirm_episodes, EVAL_SEED + cfg.eval_episodes)
                confirmation = summarize(episodes + more, self.eval_env.config.time_limit_steps)
                current = selection_key(confirmation)
        self.pending_eval = False
        if cfg.contact_multiplier_step > 0.0:
            self.learner.contact_multiplier = next_contact_multiplier(self.learner.contact_multiplier, metrics, cfg)
        selected = metrics if confirmation is None else confirmation
        improved = self.best_score is None or current > self.best_score
        if improved:
            self.best_score, self.best_metrics = current, {**selected, "episode": self.episode}
            self.folder.save_best(self._payload())
        row = {k: metrics.get(k) for k in EVAL_FIELDS}
        row.update(episode=self.episode, episodes=metrics["episodes"], best=int(improved), env_steps=self.env_steps,
                   updates=self.learner.updates, wall_s=round(self.run_wall_s(), 3), contact_multiplier=self.learner.contact_multiplier)
        if confirmation is not None:  # what the selection compared: the evaluation's episodes and the confirmation's together
            row.update({f"selection_{k}": confirmation[k] for k in SELECTION_FIELDS})
        self.folder.append_eval(row)
        if self.config.keep_policies:  # for curves and time-to-solve measured afterwards on other seeds
            self.folder.save_policy(self.episode, self._policy_payload())
        return metrics, improved, confirmation

    def _evaluate(self, policy: MADDPGPolicy, episodes: int, seed: int) -> list[Any]:
        """The episodes of one evaluation, reset seeds ``seed, seed + 1, ...``: on the evaluation cell, or over a range
        of sizes split evenly between its evaluation sizes (the same layouts each time: the seeds fix them)."""
        envs = self.eval_envs
        share = [episodes // len(envs) + (i < episodes % len(envs)) for i in range(len(envs))]
        results, start = [], seed
        for env, count in zip(envs, share):
            if count:
                results += evaluate(env, policy, count, seed=start).episodes
                start += count
        return results

    def run_wall_s(self) -> float:
        """Wall-clock seconds this run has trained, over all its sessions (evaluations included)."""
        return self.wall_s_before + time.perf_counter() - self._session_start

    def _evaluate_and_report(self, writer: Any, bar: Any) -> None:
        metrics, improved, confirmation = self.evaluate_now()
        for key in ("completion_rate", "obstacle_free_rate", "success_rate", "robot_contact_free_rate", "makespan_steps_censored_mean"):
            writer.add_scalar(f"eval/{key}", metrics[key], self.episode)
        if self.config.contact_multiplier_step > 0.0:
            writer.add_scalar("train/contact_multiplier", self.learner.contact_multiplier, self.episode)
        makespan = metrics["makespan_steps_mean"]
        bar.write(
            f"eval @ {self.episode}: success {metrics['success_rate']:.0%} (completion "
            f"{metrics['completion_rate']:.0%}, obstacle-free {metrics['obstacle_free_rate']:.0%}), "
            f"robot-contact-free {metrics['robot_contact_free_rate']:.0%}, makespan "
            f"{'-' if makespan is None else f'{makespan:.1f}'} over {metrics['episodes']} episodes"
            + (_confirmation_words(confirmation) if confirmation is not None else "")
            + ("  (best)" if improved else "")
        )

    # --- the run's state: config.json and checkpoints --------------------------------

    def config_dict(self) -> dict[str, Any]:
        """The run's config.json: everything needed to rerun it ("task" is the evaluation task, "train_task" the training env's)."""
        return {
            "scene": self.scene,
            "preset": self.preset,
            "train": self.config.to_dict(),
            "task": task_options_dict(self.eval_task),
            "train_task": task_options_dict(self.train_task),
            "agents": self.agents,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "init": self.init_source,
            "command": sys.argv,
            "versions": {
                "python": platform.python_version(),
                "torch": torch.__version__,
                "numpy": np.__version__,
                "mujoco": __import__("mujoco").__version__,
            },
        }

    def _payload(self) -> dict[str, Any]:
        """A checkpoint of the trainer's state (the run folder adds the replay buffer it saved beside it)."""
        return {
            "config": self.config.to_dict(),
            "task": task_options_dict(self.eval_task),
            "train_task": task_options_dict(self.train_task),
            "scene": self.scene,
            "preset": self.preset,
            "agents": self.agents,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "n_arcs": self.learner.n_arcs,
            "padded": self.sizes is not None,  # rows of a range of sizes (agents.entity.Layout); the policy acts on any cell
            "learner": self.learner.state_dict(),
            "progress": {
                "episode": self.episode,
                "env_steps": self.env_steps,
                "best_score": list(self.best_score) if self.best_score is not None else None,
                "best_metrics": json.dumps(self.best_metrics) if self.best_metrics is not None else None,
                "noise_rng": json.dumps(self.noise.rng.bit_generator.state),
                "torch_rng": torch.get_rng_state(),
                "pending_eval": self.pending_eval,
                "wall_s": self.run_wall_s(),
            },
        }

    def _policy_payload(self) -> dict[str, Any]:
        """A checkpoint with the actors only (what ``load_policy`` reads), for ``keep_policies``."""
        payload = self._payload()
        payload["learner"] = {"actors": self.learner.policy_actors.state_dict()}
        payload["progress"] = {"episode": self.episode, "env_steps": self.env_steps, "wall_s": self.run_wall_s()}
        return payload

    def save_latest(self) -> Path:
        """Write latest.pt, with the replay buffer beside it (save_buffer); a crash leaves a matching pair."""
        return self.folder.save_latest(self._payload(), self.buffer if self.config.save_buffer else None)

    def _load_state(self, payload: dict[str, Any]) -> int:
        """The trainer's state from a checkpoint (the run folder restores the buffer after it); returns its episode."""
        latest = self.folder.latest
        if payload["agents"] != self.agents or payload["obs_dim"] != self.obs_dim:
            raise CheckpointError(
                f"{latest}: trained on robots {payload['agents']} with observations of size {payload['obs_dim']}, "
                f"but scene {self.scene} has {self.agents} / {self.obs_dim}; resume on the run's own scene"
            )
        try:
            self.learner.load_state_dict(payload["learner"])
        except (RuntimeError, KeyError, ValueError) as exc:
            raise CheckpointError(f"{latest}: learner state does not fit the config ({type(exc).__name__}); the run folder is inconsistent") from None
        progress = payload["progress"]
        self.episode = int(progress["episode"])
        self.env_steps = int(progress["env_steps"])
        self.wall_s_before = float(progress.get("wall_s", 0.0))  # absent in run folders from before it was kept
        self.best_metrics = json.loads(progress["best_metrics"]) if progress["best_metrics"] else None
        # Derived from the best's metrics (saved with it), so a run from before selection_key gets today's key.
        self.best_score = selection_key(self.best_metrics) if self.best_metrics is not None else None
        self.noise.rng.bit_generator.state = json.loads(progress["noise_rng"])
        torch.set_rng_state(progress["torch_rng"])
        self.pending_eval = bool(progress.get("pending_eval", False))
        return self.episode

    # --- interrupts (SIGINT, SIGTERM) ---------------------------------------------

    @contextlib.contextmanager
    def _interruptible(self):
        """A region that a signal may cut short (its effects are undone or redone); elsewhere a signal waits."""
        if self._stop_signal is not None:
            raise KeyboardInterrupt
        self._interruptible_now = True
        try:
            yield
        finally:
            self._interruptible_now = False

    def _on_signal(self, signum: int, frame: Any) -> None:
        repeated = self._stop_signal is not None
        self._stop_signal = signum
        if self._interruptible_now:
            self._interruptible_now = False  # one KeyboardInterrupt per region, so the rollback itself is never cut
            raise KeyboardInterrupt
        if repeated:
            print("weldcell: still saving the checkpoint; kill -9 abandons it (the previous one stays intact)", file=sys.stderr)

    def _install_signal_handlers(self) -> dict[int, Any]:
        # SIGTERM (kill, timeout, schedulers, docker stop) stops the run exactly like Ctrl-C.
        if threading.current_thread() is not threading.main_thread():
            return {}
        return {sig: signal.signal(sig, self._on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}

    def _mark_round(self, count: int) -> _RoundMark:
        warm = self.episode < self.config.warmup_episodes
        return _RoundMark(
            buffer=self.buffer.mark(count * self.train_task.time_limit_steps),
            env_steps=self.env_steps,
            learner=None if warm else copy.deepcopy(self.learner.state_dict()),  # no update in warm-up
            updates=self.learner.updates,
            noise_rng=copy.deepcopy(self.noise.rng.bit_generator.state),
            torch_rng=torch.get_rng_state(),
        )

    def _rollback_round(self, mark: _RoundMark) -> None:
        """Undo a round cut short: its transitions, step counts, updates and random draws."""
        self.buffer.rollback(mark.buffer)
        self.env_steps = mark.env_steps
        if mark.learner is not None:
            self.learner.load_state_dict(mark.learner)
        self.learner.updates = mark.updates
        self.noise.rng.bit_generator.state = mark.noise_rng
        torch.set_rng_state(mark.torch_rng)


__all__ = ["Trainer", "TrainResult", "EVAL_SEED", "check_memory", "estimate_memory", "available_memory_bytes", "RunLock", "task_options_dict"]
