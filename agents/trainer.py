"""The training loop (Algorithm 1) and its run folder.

A run folder holds everything about one training run::

    RUN_DIR/config.json             train config, task options, scene: enough to rerun
    RUN_DIR/metrics.csv             one row per episode (returns, arcs, collisions, lengths)
    RUN_DIR/eval.csv                one row per evaluation of the deterministic policy
    RUN_DIR/tb/                     TensorBoard events
    RUN_DIR/checkpoints/latest.pt   written every few episodes, at the end and on Ctrl-C
    RUN_DIR/checkpoints/best.pt     the best evaluation so far (weldcell.evaluation.score)
    RUN_DIR/checkpoints/buffer.npz  the replay buffer beside latest.pt (save_buffer)

Every file is written atomically (temp file + os.replace), so an interrupted
run keeps its last checkpoint intact and ``--resume`` continues it.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import platform
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

import weldcell
from agents.buffer import ReplayBuffer
from agents.checkpoint import atomic_write, load_checkpoint, save_checkpoint
from agents.config import TrainConfig
from agents.maddpg import MADDPG, resolve_device
from agents.noise import GaussianNoise
from agents.policy import MADDPGPolicy
from weldcell.errors import CheckpointError, OptionError
from weldcell.evaluation import evaluate, score
from weldcell.task import TaskConfig

EVAL_SEED = 1_000_000
"""Reset seeds of the evaluations during training (fixed, so scores compare across checkpoints)."""


@dataclass
class TrainResult:
    """What :meth:`Trainer.train` did."""

    run_dir: Path
    episodes: int
    """Episodes completed in total (including those before a resume)."""
    env_steps: int
    updates: int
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


def task_options_dict(task: TaskConfig) -> dict[str, Any]:
    """TaskConfig -> JSON-ready keyword options of ``weldcell.load``."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(task).items()}


def _mean_of(losses: list[dict[str, float]], key: str) -> float | str:
    values = [l[key] for l in losses if key in l]
    return float(np.mean(values)) if values else ""  # empty cell: no update this episode


def _episode_seed(seed: int, episode: int) -> int:
    # Independent of the number of episodes before a resume: episode k always gets the same jitter.
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


class Trainer:
    """MADDPG on the PettingZoo welding env, writing a run folder."""

    def __init__(
        self,
        config: TrainConfig,
        scene: str,
        task_options: dict[str, Any],
        run_dir: str | os.PathLike,
        resume: bool = False,
        preset: str | None = None,
        log: Callable[[str], None] = print,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.log = log
        self.config, self.scene, self.preset = config, str(scene), preset
        self.task_config = TaskConfig.from_options(**task_options)
        if self.task_config.time_limit_steps < 1:
            raise OptionError("time_limit_steps must be >= 1")
        self.resume = resume
        if not resume and (self.ckpt_dir / "latest.pt").exists():
            raise OptionError(
                f"{self.run_dir} already holds a run (checkpoints/latest.pt); pass --resume to continue it or choose another --out"
            )
        torch.set_num_threads(config.torch_threads)
        torch.manual_seed(config.seed)
        self.device = resolve_device(config.device)
        options = task_options_dict(self.task_config)
        # The training env may penalise near-contacts (a safety margin for r_c);
        # the evaluation env, which picks the best checkpoint, is the task as given.
        train_options = {
            **options,
            "clearance_margin_m": max(options["clearance_margin_m"], config.train_clearance_margin_m),
            "idle_motion_penalty": max(options["idle_motion_penalty"], config.train_idle_motion_penalty),
        }
        self.env = weldcell.parallel_env(self.scene, **train_options)
        self.eval_env = weldcell.parallel_env(self.scene, **options)
        self.agents = list(self.env.possible_agents)
        n = len(self.agents)
        self.obs_dim = int(np.prod(self.env.observation_space(self.agents[0]).shape))
        self.act_dim = int(np.prod(self.env.action_space(self.agents[0]).shape))
        seeds = np.random.SeedSequence(config.seed).spawn(2)
        self.learner = MADDPG(n, self.obs_dim, self.act_dim, config, self.device)
        self.buffer = ReplayBuffer(config.buffer_size, n, self.obs_dim, self.act_dim, seed=seeds[0])
        self.noise = GaussianNoise(
            config.noise_std_start, config.noise_std_end, config.noise_decay_episodes, seed=seeds[1], correlation=config.noise_correlation
        )
        self.episode = 0
        """Episodes completed."""
        self.env_steps = 0
        self.best_score: tuple[float, ...] | None = None
        self.best_metrics: dict[str, Any] | None = None
        self.buffer_restored: bool | None = None
        self._update_time = 0.0
        if resume:
            self._restore()

    # --- run folder ---------------------------------------------------------

    def config_dict(self) -> dict[str, Any]:
        """The run's config.json: everything needed to rerun it."""
        return {
            "scene": self.scene,
            "preset": self.preset,
            "train": self.config.to_dict(),
            "task": task_options_dict(self.task_config),
            "agents": self.agents,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "command": sys.argv,
            "versions": {
                "python": platform.python_version(),
                "torch": torch.__version__,
                "numpy": np.__version__,
                "mujoco": __import__("mujoco").__version__,
            },
        }

    def _write_config(self) -> None:
        text = json.dumps(self.config_dict(), indent=2) + "\n"
        atomic_write(self.run_dir / "config.json", lambda f: f.write(text.encode()))

    def _metrics_fields(self) -> list[str]:
        return (
            ["episode", "steps", "return_total"]
            + [f"return_{a}" for a in self.agents]
            + ["arcs_welded", "all_welded", "obstacle_collision", "obstacle_contact_steps", "robot_collision", "robot_contact_steps"]
            + ["path_length_m_total"]
            + [f"path_length_m_{a}" for a in self.agents]
            + ["noise_std", "env_steps", "updates", "critic_loss", "actor_loss", "wall_s", "steps_per_s"]
        )

    EVAL_FIELDS = (
        "episode",
        "episodes",
        "completion_rate",
        "obstacle_free_rate",
        "robot_collision_rate",
        "success_rate",
        "robot_contact_free_rate",
        "clean_success_rate",
        "makespan_steps_mean",
        "path_length_m_total",
        "return_mean",
        "best",
    )

    def _append_csv(self, name: str, fields: list[str] | tuple[str, ...], row: dict[str, Any]) -> None:
        path = self.run_dir / name
        new = not path.exists()
        with path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(fields))
            if new:
                writer.writeheader()
            writer.writerow(row)

    def _truncate_csv(self, name: str, last_episode: int) -> None:
        # Rows written after the checkpoint being resumed (a crash between
        # checkpoints) are dropped, so metrics.csv continues without a gap or repeat.
        path = self.run_dir / name
        if not path.exists():
            return
        with path.open(newline="") as f:
            rows = list(csv.DictReader(f))
            fields = rows[0].keys() if rows else None
        if fields is None:
            return
        kept = [r for r in rows if int(r["episode"]) <= last_episode]

        def write(fh):
            buf = io.StringIO()
            writer = csv.DictWriter(buf, fieldnames=list(fields))
            writer.writeheader()
            writer.writerows(kept)
            fh.write(buf.getvalue().encode())

        atomic_write(path, write)

    # --- checkpoints --------------------------------------------------------

    def _payload(self) -> dict[str, Any]:
        return {
            "config": self.config.to_dict(),
            "task": task_options_dict(self.task_config),
            "scene": self.scene,
            "preset": self.preset,
            "agents": self.agents,
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "learner": self.learner.state_dict(),
            "progress": {
                "episode": self.episode,
                "env_steps": self.env_steps,
                "best_score": list(self.best_score) if self.best_score is not None else None,
                "best_metrics": json.dumps(self.best_metrics) if self.best_metrics is not None else None,
                "noise_rng": json.dumps(self.noise.rng.bit_generator.state),
                "torch_rng": torch.get_rng_state(),
            },
        }

    def save_latest(self) -> Path:
        path = save_checkpoint(self.ckpt_dir / "latest.pt", self._payload())
        if self.config.save_buffer:
            self.buffer.save(self.ckpt_dir / "buffer.npz")
        return path

    def _restore(self) -> None:
        latest = self.ckpt_dir / "latest.pt"
        if not latest.exists():
            raise CheckpointError(f"{latest}: --resume found no checkpoint in {self.run_dir}; train without --resume first")
        payload = load_checkpoint(latest, map_location=self.device)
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
        self.best_score = tuple(progress["best_score"]) if progress["best_score"] is not None else None
        self.best_metrics = json.loads(progress["best_metrics"]) if progress["best_metrics"] else None
        self.noise.rng.bit_generator.state = json.loads(progress["noise_rng"])
        torch.set_rng_state(progress["torch_rng"])
        buffer_path = self.ckpt_dir / "buffer.npz"
        if buffer_path.exists():
            self.buffer.load(buffer_path)
            self.buffer_restored = True
            self.log(f"resume: episode {self.episode}, replay buffer restored ({len(self.buffer)} transitions)")
        else:
            self.buffer_restored = False
            self.log(
                f"resume: episode {self.episode}; the replay buffer was NOT saved with this run "
                "(save_buffer off), so learning restarts from an empty buffer after warm-up"
            )
        self._truncate_csv("metrics.csv", self.episode)
        self._truncate_csv("eval.csv", self.episode)

    # --- evaluation -----------------------------------------------------------

    def evaluate_now(self) -> tuple[dict[str, Any], bool]:
        """Evaluate the deterministic actors; write best.pt if this is the best score so far."""
        policy = MADDPGPolicy(self.learner.actors, self.agents, self.obs_dim, self.device, "training")
        metrics = evaluate(self.eval_env, policy, self.config.eval_episodes, seed=EVAL_SEED, stop_when=self._cannot_beat_best).metrics
        current = score(metrics)
        complete = metrics["episodes"] == self.config.eval_episodes
        improved = complete and (self.best_score is None or current > self.best_score)
        if improved:
            self.best_score, self.best_metrics = current, {**metrics, "episode": self.episode}
            save_checkpoint(self.ckpt_dir / "best.pt", self._payload())
        row = {k: metrics.get(k) for k in self.EVAL_FIELDS}
        row.update(episode=self.episode, episodes=metrics["episodes"], best=int(improved))
        self._append_csv("eval.csv", self.EVAL_FIELDS, row)
        return metrics, improved

    def _cannot_beat_best(self, results: list) -> bool:
        # The score's first key is the success rate: once a checkpoint has more
        # failures than the best one had, it cannot win, so stop evaluating it.
        if self.best_score is None:
            return False
        failures = sum(not r.success for r in results)
        return failures > (1.0 - self.best_score[0]) * self.config.eval_episodes + 1e-9

    # --- the loop (Algorithm 1) -------------------------------------------------

    def run_episode(self) -> dict[str, Any]:
        """One training episode: act with noise, store, update every few steps (lines 3-18).

        Returns the episode's metrics row; the caller counts the episode once the row is written.
        """
        cfg = self.config
        episode = self.episode
        self.noise.reset()  # line 2
        observations, _ = self.env.reset(seed=_episode_seed(cfg.seed, episode))  # line 3
        obs = np.stack([observations[a] for a in self.agents])
        n = len(self.agents)
        returns = np.zeros(n)
        obstacle_steps = robot_steps = steps = 0
        losses: list[dict[str, float]] = []
        warm = episode < cfg.warmup_episodes
        infos: dict[str, Any] = {}
        terminated = False
        while self.env.agents:
            if warm and cfg.warmup_random_actions:
                actions = self.noise.rng.uniform(-1.0, 1.0, (n, self.act_dim)).astype(np.float32)
            else:
                actions = self.noise(self.learner.act(obs), episode)  # line 5: μ_i(o_i) + P_t
            observations, rewards, terminations, truncations, infos = self.env.step(
                {a: actions[i] for i, a in enumerate(self.agents)}
            )  # lines 6-7
            next_obs = np.stack([observations[a] for a in self.agents])
            reward = np.array([rewards[a] for a in self.agents], np.float32)
            terminated = any(terminations.values())
            truncated = any(truncations.values()) and not terminated
            self.buffer.add(obs, actions, reward, next_obs, terminated, truncated)  # line 8
            obs = next_obs  # line 9
            self.env_steps += 1
            steps += 1
            returns += reward
            obstacle_steps += sum(infos[a]["obstacle_collision"] for a in self.agents)
            robot_steps += sum(infos[a]["robot_collision"] for a in self.agents)
            if not warm and len(self.buffer) >= cfg.batch_size and self.env_steps % cfg.update_every_steps == 0:
                t0 = time.perf_counter()
                for _ in range(cfg.updates_per_round):
                    losses.append(self.learner.update(self._sample()))  # lines 10-17
                self._update_time += time.perf_counter() - t0
        paths = [float(infos[a]["path_length_m"]) for a in self.agents]
        return {
            "episode": episode + 1,
            "steps": steps,
            "return_total": float(returns.sum()),
            **{f"return_{a}": float(r) for a, r in zip(self.agents, returns)},
            "arcs_welded": int(infos[self.agents[0]]["arcs_welded"]),
            "all_welded": int(terminated),
            "obstacle_collision": int(obstacle_steps > 0),
            "obstacle_contact_steps": int(obstacle_steps),
            "robot_collision": int(robot_steps > 0),
            "robot_contact_steps": int(robot_steps),
            "path_length_m_total": float(sum(paths)),
            **{f"path_length_m_{a}": p for a, p in zip(self.agents, paths)},
            "noise_std": self.noise.std(episode),
            "env_steps": self.env_steps,
            "updates": self.learner.updates,
            "critic_loss": _mean_of(losses, "critic_loss"),
            "actor_loss": _mean_of(losses, "actor_loss"),  # absent in updates skipped by policy_delay
        }

    def _sample(self):
        cfg = self.config
        if cfg.sample_per_agent:  # line 11 inside the agent loop: a minibatch per agent
            return [self.buffer.sample(cfg.batch_size, self.device) for _ in self.agents]
        return self.buffer.sample(cfg.batch_size, self.device)

    def train(self, episodes: int | None = None, progress: bool = True) -> TrainResult:
        """Train until ``episodes`` (default: the config's) have been completed in total."""
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        cfg = self.config
        total = cfg.episodes if episodes is None else int(episodes)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        self._write_config()
        writer = SummaryWriter(str(self.run_dir / "tb"), purge_step=self.episode + 1 if self.resume else None)
        self._update_time = 0.0
        start_time, start_steps, start_updates = time.perf_counter(), self.env_steps, self.learner.updates
        interrupted = False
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
            while self.episode < total:
                t_ep = time.perf_counter()
                row = self.run_episode()
                elapsed = time.perf_counter() - t_ep
                row["wall_s"] = round(time.perf_counter() - start_time, 3)
                row["steps_per_s"] = round(row["steps"] / max(elapsed, 1e-9), 1)
                self._append_csv("metrics.csv", self._metrics_fields(), row)
                self.episode += 1
                for key in ("return_total", "arcs_welded", "obstacle_contact_steps", "robot_contact_steps", "steps", "path_length_m_total", "noise_std"):
                    writer.add_scalar(f"episode/{key}", row[key], self.episode)
                for key in ("critic_loss", "actor_loss"):
                    if row[key] != "":
                        writer.add_scalar(f"loss/{key.removesuffix('_loss')}", row[key], self.episode)
                bar.update(1)
                bar.set_postfix_str(
                    f"ret {row['return_total']:7.1f} arcs {row['arcs_welded']} "
                    f"coll {row['obstacle_contact_steps']}/{row['robot_contact_steps']} {row['steps_per_s']:.0f} st/s"
                )
                due_eval = cfg.eval_every_episodes > 0 and (
                    self.episode % cfg.eval_every_episodes == 0 or self.episode == total
                ) and self.episode > cfg.warmup_episodes
                if due_eval:
                    metrics, improved = self.evaluate_now()
                    if metrics["episodes"] == cfg.eval_episodes:  # a cut-short evaluation is not comparable
                        for key in ("completion_rate", "obstacle_free_rate", "success_rate", "robot_contact_free_rate", "makespan_steps_censored_mean"):
                            writer.add_scalar(f"eval/{key}", metrics[key], self.episode)
                    makespan = metrics["makespan_steps_mean"]
                    bar.write(
                        f"eval @ {self.episode}: success {metrics['success_rate']:.0%} (completion "
                        f"{metrics['completion_rate']:.0%}, obstacle-free {metrics['obstacle_free_rate']:.0%}), "
                        f"robot-contact-free {metrics['robot_contact_free_rate']:.0%}, makespan "
                        f"{'-' if makespan is None else f'{makespan:.1f}'} over {metrics['episodes']} episodes"
                        + ("  (best)" if improved else "")
                    )
                if self.episode % cfg.checkpoint_every_episodes == 0 or self.episode == total:
                    self.save_latest()
        except KeyboardInterrupt:
            interrupted = True
            bar.write(f"interrupted: saving the latest checkpoint (episode {self.episode}) ...")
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
        best = self.ckpt_dir / "best.pt"
        return TrainResult(
            run_dir=self.run_dir,
            episodes=self.episode,
            env_steps=self.env_steps,
            updates=self.learner.updates,
            interrupted=interrupted,
            best_checkpoint=best if best.exists() else None,
            latest_checkpoint=latest,
            best_metrics=self.best_metrics,
            wall_s=wall,
            env_steps_per_s=steps / max(wall, 1e-9),
            updates_per_s=updates / max(self._update_time, 1e-9),
            buffer_restored=self.buffer_restored,
        )
