"""The training loop (Algorithm 1) and its run folder.

A run folder holds everything about one training run::

    RUN_DIR/config.json             train config, task options, scene: enough to rerun
    RUN_DIR/metrics.csv             one row per episode (returns, arcs, collisions, lengths)
    RUN_DIR/eval.csv                one row per evaluation of the deterministic policy
    RUN_DIR/tb/                     TensorBoard events
    RUN_DIR/checkpoints/latest.pt   written every few episodes, at the end and on Ctrl-C
    RUN_DIR/checkpoints/best.pt     the best evaluation so far (weldcell.evaluation.score)
    RUN_DIR/checkpoints/buffer.npz  the replay buffer beside latest.pt (save_buffer)
    RUN_DIR/train.lock              held (fcntl.flock) by the trainer using the folder

Experience comes from B = ``num_envs`` cells of :func:`weldcell.vector_env`,
in rounds: a round starts episodes k .. k+B-1 together (episode k's start
jitter is seeded by (seed, k), whatever B), steps every cell with one batched
actor call per control step, stores only the live cells' transitions (a cell
that ended waits for the round's last one, and the steps it is still stepped
meanwhile are never stored) and schedules updates by transitions
collected, so the replay ratio does not depend on B; updates start with the
first round that starts after the warm-up episodes. Rounds are the unit of
commit: rows, evaluations and checkpoints come at a round's end, an evaluation
or checkpoint when its multiple of episodes fell in the round. With B = 1 a
round is one episode, exactly as before the batched env.

A run folder survives crashes (SIGKILL, power loss), SIGINT and SIGTERM:

- Every file is written atomically (:func:`agents.checkpoint.atomic_write`:
  temp file, fsync, os.replace), so an interrupted run keeps its last
  checkpoint intact; stale temp files are removed when a trainer takes the folder.
- ``latest.pt`` and ``buffer.npz`` are one state: the buffer is written first,
  with a fresh generation id that ``latest.pt`` records (with the buffer's size
  and write position); the previous buffer stays as ``buffer.prev.npz`` (a hard
  link) until the new checkpoint is in place. ``--resume`` loads the buffer
  whose generation the checkpoint names, and *refuses* (CheckpointError, with
  the fix) a buffer that is damaged or belongs to another checkpoint; a
  deleted buffer is a loud fallback to an empty one.
- Ctrl-C (SIGINT) and SIGTERM stop the same way: an unfinished round of episodes is
  rolled back to its start (buffer rows, step counters, networks, optimisers,
  RNGs), an unfinished evaluation is redone on resume, then ``latest.pt`` is
  saved; ``weldcell train`` exits 130 for both. So ``--resume`` after an
  interrupt continues exactly as the uninterrupted run would have.
- After a crash, ``--resume`` drops the metrics rows written after the
  checkpoint (and a half-written last line), so ``metrics.csv`` has no gap or repeat.
- A folder with metrics but no ``latest.pt`` (a run that died before its first
  checkpoint), or one another trainer holds, is refused with the fix.
"""

from __future__ import annotations

import contextlib
import copy
import csv
import dataclasses
import errno
import io
import json
import os
import platform
import signal
import sys
import threading
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

import weldcell
from agents.buffer import ReplayBuffer
from agents.checkpoint import atomic_write, load_checkpoint, remove_stale_temp_files, save_checkpoint
from agents.config import TrainConfig
from agents.maddpg import MADDPG, resolve_device
from agents.noise import GaussianNoise
from agents.policy import MADDPGPolicy
from weldcell.errors import CheckpointError, OptionError
from weldcell.evaluation import evaluate, score
from weldcell.task import TaskConfig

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


def task_options_dict(task: TaskConfig) -> dict[str, Any]:
    """TaskConfig -> JSON-ready keyword options of ``weldcell.load``."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(task).items()}


def _mean_of(losses: list[dict[str, float]], key: str) -> float | str:
    values = [l[key] for l in losses if key in l]
    return float(np.mean(values)) if values else ""  # empty cell: no update this episode


MEMORY_FRACTION = 0.5
"""A run may plan to use at most this fraction of the machine's available memory."""

BUFFER_NAME, PREVIOUS_BUFFER_NAME, LOCK_NAME = "buffer.npz", "buffer.prev.npz", "train.lock"


def _gb(n_bytes: float) -> str:
    return f"{n_bytes / 1e9:.2f} GB" if n_bytes < 1e11 else f"{n_bytes / 1e9:.0f} GB"


def _mlp_params(in_dim: int, hidden: tuple[int, ...], out_dim: int) -> int:
    widths = [in_dim, *hidden, out_dim]
    return sum(a * b + b for a, b in zip(widths, widths[1:]))


def estimate_memory(config: TrainConfig, n_agents: int, obs_dim: int, act_dim: int) -> dict[str, int]:
    """Bytes a run will allocate: replay buffer, networks (+ targets, gradients, Adam), one update's tensors."""
    n, f32 = n_agents, 4
    per_transition = (2 * n * obs_dim + n * act_dim + n + 2) * f32
    heads = config.critic_heads
    joint_in = n * (obs_dim + act_dim)
    params = n * _mlp_params(obs_dim, config.actor_hidden, act_dim) + heads * n * _mlp_params(joint_in, config.critic_hidden, 1)
    batches = n if config.sample_per_agent else 1
    # Every critic sees the joint input: (heads*N, batch, N*(obs+act)), built for Q, Q' and the actor loss.
    update = config.batch_size * (batches * per_transition + 3 * heads * n * (joint_in + sum(config.critic_hidden)) * f32)
    return {
        "replay buffer": config.buffer_size * per_transition,
        "networks": params * f32 * 5,  # weights, targets, gradients, Adam's two moments
        "one update": update,
    }


def available_memory_bytes() -> int | None:
    """MemAvailable of /proc/meminfo, else free physical pages (os.sysconf); None when unknown."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(config: TrainConfig, n_agents: int, obs_dim: int, act_dim: int, available: int | None = None, where: str = "") -> int:
    """Refuse, before allocating, a run that would need more than half the available memory; returns the estimate."""
    parts = estimate_memory(config, n_agents, obs_dim, act_dim)
    total = sum(parts.values())
    available = available_memory_bytes() if available is None else available
    if available is None or total <= MEMORY_FRACTION * available:
        return total
    detail = ", ".join(f"{name} {_gb(b)}" for name, b in parts.items())
    per_row = parts["replay buffer"] / config.buffer_size
    fit = int(max(0.0, MEMORY_FRACTION * available - total + parts["replay buffer"]) / per_row)
    hint = f"--buffer-size {max(config.batch_size, fit // 1000 * 1000)}" if fit >= config.batch_size else "--buffer-size"
    raise OptionError(
        f"{where}training {n_agents} robots with observations of size {obs_dim} needs about {_gb(total)} ({detail}), "
        f"more than half of the {_gb(available)} of memory available; lower {hint}, --batch-size, "
        "--critic-hidden or --actor-hidden, or train on a scene with fewer robots and arcs"
    )


class RunLock:
    """An exclusive ``fcntl.flock`` on ``RUN_DIR/train.lock``: one trainer per run folder.

    The kernel drops the lock when the process ends, however it ends (even
    SIGKILL), so a stale lock file never blocks a later run.
    """

    def __init__(self, run_dir: Path) -> None:
        self.path = Path(run_dir) / LOCK_NAME
        self._fd: int | None = None

    @property
    def held(self) -> bool:
        return self._fd is not None

    def acquire(self) -> None:
        if self._fd is not None:
            return
        import fcntl

        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise
            try:
                holder = self.path.read_text().strip() or "another process"
            except OSError:
                holder = "another process"
            raise OptionError(
                f"{self.path.parent} is in use by another trainer (pid {holder} holds {self.path}); "
                "wait for it to finish or stop it, or choose another --out"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor drops the flock
            self._fd = None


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


def _episode_seed(seed: int, episode: int) -> int:
    # Independent of the number of episodes before a resume: episode k always gets the same jitter.
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def _link_or_copy(source: Path, target: Path) -> None:
    """Make ``target`` another name of ``source`` (a hard link; a copy where links are not supported)."""
    tmp = target.with_name(f".{target.name}.link.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(source, tmp)
    except OSError:
        import shutil

        shutil.copyfile(source, tmp)
    os.replace(tmp, target)


class Trainer:
    """MADDPG on B welding cells (``weldcell.vector_env``), writing a run folder."""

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
        if self.run_dir.exists() and not self.run_dir.is_dir():
            raise OptionError(f"run folder {self.run_dir} is a file; choose a folder path for --out (it is created)")
        if resume and not self.run_dir.is_dir():
            raise CheckpointError(self._no_checkpoint_message())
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
        self.num_envs = config.num_envs
        # No autoreset: every episode of a round is reset with its own seed, as in weldcell.rollout.
        self.env = weldcell.vector_env(self.scene, num_envs=self.num_envs, autoreset_mode="disabled", **train_options)
        """The B training cells (``autoreset_mode="disabled"``)."""
        # Evaluation runs every episode of an evaluation side by side (one batched actor call per step).
        self.eval_env = weldcell.vector_env(
            self.scene, num_envs=min(config.eval_episodes, EVAL_MAX_CELLS), autoreset_mode="disabled", **options
        )
        """The evaluation cells: the task as given (no training-only shaping)."""
        self.agents = [robot.name for robot in self.eval_env.scenes[0].robots]
        n = len(self.agents)
        self.obs_dim = int(self.eval_env.single_observation_space.shape[-1])
        self.act_dim = int(self.eval_env.single_action_space.shape[-1])
        if self.env.single_observation_space.shape != (n, self.obs_dim):
            raise OptionError(f"{self.scene}: the training cells observe {self.env.single_observation_space.shape}, the evaluation env {(n, self.obs_dim)}")
        # Before anything large is allocated: a huge scene must fail here, in one line.
        self.memory_estimate_bytes = check_memory(config, n, self.obs_dim, self.act_dim, where=f"{self.scene}: ")
        self.lock = RunLock(self.run_dir)
        self._take_folder()
        try:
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
            self.pending_eval = False
            """An evaluation due at ``episode`` was cut short by an interrupt; train() runs it first."""
            self._update_time = 0.0
            self._interruptible_now = False
            self._stop_signal: int | None = None
            if resume:
                self._restore()
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Release the run folder (its lock); the trainer can still be read, and train() takes it again."""
        self.lock.release()

    def _no_checkpoint_message(self) -> str:
        latest = self.ckpt_dir / "latest.pt"
        if (self.run_dir / "metrics.csv").exists():
            return (
                f"{latest}: --resume found metrics but no checkpoint in {self.run_dir} (the run stopped before its first "
                f"checkpoint); delete {self.run_dir} and train again, or start a new run in another --out"
            )
        return f"{latest}: --resume found no checkpoint in {self.run_dir}; train without --resume first"

    def _take_folder(self) -> None:
        """Create and lock the run folder, refuse one holding another run, clear stale temp files."""
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            self.lock.acquire()  # first: a folder in use is refused as such, whatever it holds
        except OSError as exc:
            reason = exc.strerror or type(exc).__name__
            raise OptionError(f"run folder {self.run_dir}: cannot be created or written ({reason}); choose a writable --out") from None
        try:
            latest = self.ckpt_dir / "latest.pt"
            if self.resume and not latest.is_file():
                raise CheckpointError(self._no_checkpoint_message())
            self.ckpt_dir.mkdir(exist_ok=True)
            if not self.resume and latest.exists():
                raise OptionError(
                    f"{self.run_dir} already holds a run (checkpoints/latest.pt); pass --resume to continue it or choose another --out"
                )
            leftovers = [name for name in ("metrics.csv", "eval.csv", "tb") if (self.run_dir / name).exists()]
            if not self.resume and leftovers:
                # A run that died before its first checkpoint: reusing it would interleave two runs' rows.
                raise OptionError(
                    f"{self.run_dir} holds {', '.join(leftovers)} but no checkpoints/latest.pt (a run that stopped before "
                    f"its first checkpoint); delete the folder (rm -r {self.run_dir}) or choose another --out"
                )
            for folder in (self.run_dir, self.ckpt_dir):
                for tmp in remove_stale_temp_files(folder):
                    self.log(f"removed {tmp}, left by an interrupted write")
        except BaseException:
            self.lock.release()
            raise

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
        # checkpoints) are dropped, so metrics.csv continues without a gap or
        # repeat; so is a last line cut short by a kill in the middle of a write.
        path = self.run_dir / name
        if not path.exists():
            return
        text = path.read_text()
        complete = text if text.endswith("\n") else text[: text.rfind("\n") + 1]
        rows = list(csv.DictReader(io.StringIO(complete, newline="")))
        fields = rows[0].keys() if rows else None
        if fields is None:
            return
        kept = [r for r in rows if None not in r.values() and int(r["episode"]) <= last_episode]
        if len(kept) == len(rows) and complete == text:
            return

        def write(fh):
            buf = io.StringIO()
            writer = csv.DictWriter(buf, fieldnames=list(fields))
            writer.writeheader()
            writer.writerows(kept)
            fh.write(buf.getvalue().encode())

        atomic_write(path, write)

    # --- checkpoints --------------------------------------------------------

    def _payload(self, buffer: dict[str, Any] | None = None) -> dict[str, Any]:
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
                "pending_eval": self.pending_eval,
                # The replay buffer saved with this checkpoint: generation id, size, write position.
                "buffer": json.dumps(buffer) if buffer is not None else None,
            },
        }

    def save_latest(self) -> Path:
        """Write the replay buffer, then latest.pt naming it; either way a crash leaves a matching pair."""
        identity = None
        if self.config.save_buffer:
            current, previous = self.ckpt_dir / BUFFER_NAME, self.ckpt_dir / PREVIOUS_BUFFER_NAME

            def keep_previous() -> None:
                # latest.pt still names the current buffer: keep it reachable until the new latest.pt is in place.
                if current.exists():
                    _link_or_copy(current, previous)

            identity = self.buffer.save(current, uuid.uuid4().hex, before_replace=keep_previous)
        path = save_checkpoint(self.ckpt_dir / "latest.pt", self._payload(identity))
        if identity is not None:
            (self.ckpt_dir / PREVIOUS_BUFFER_NAME).unlink(missing_ok=True)
        return path

    def _restore(self) -> None:
        latest = self.ckpt_dir / "latest.pt"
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
        self.pending_eval = bool(progress.get("pending_eval", False))
        recorded = json.loads(progress["buffer"]) if progress.get("buffer") else None
        self._restore_buffer(latest, recorded, legacy="buffer" not in progress)
        self._truncate_csv("metrics.csv", self.episode)
        self._truncate_csv("eval.csv", self.episode)

    def _restore_buffer(self, latest: Path, recorded: dict[str, Any] | None, legacy: bool) -> None:
        """Load the buffer that ``latest.pt`` names; refuse a damaged or foreign one (with the fix)."""
        current, previous = self.ckpt_dir / BUFFER_NAME, self.ckpt_dir / PREVIOUS_BUFFER_NAME
        if recorded is None and not legacy:
            self.buffer_restored = False
            previous.unlink(missing_ok=True)
            self.log(
                f"resume: episode {self.episode}; the replay buffer was NOT saved with this run "
                "(save_buffer off), so learning restarts from an empty buffer after warm-up"
            )
            return
        if legacy:  # a checkpoint from before buffers carried a generation id: nothing to verify against
            if current.exists():
                self.buffer.load(current)
                self.buffer_restored = True
                self.log(f"resume: episode {self.episode}, replay buffer restored ({len(self.buffer)} transitions; not verified: older run folder)")
            else:
                self.buffer_restored = False
                self.log(f"resume: episode {self.episode}; no replay buffer in {self.ckpt_dir}, learning restarts from an empty buffer after warm-up")
            return
        candidates = [p for p in (current, previous) if p.exists()]
        if not candidates:
            # Our writes never remove buffer.npz: it was deleted on purpose (the fix the refusals below give).
            self.buffer_restored = False
            self.log(
                f"resume: episode {self.episode}; WARNING: {current} is missing, so the run continues with an EMPTY "
                "replay buffer (learning restarts after warm-up) and will differ from an uninterrupted run"
            )
            return
        problems = []
        for path in candidates:
            try:
                found = ReplayBuffer.identity(path)
            except CheckpointError as exc:
                problems.append(str(exc))
                continue
            if found["generation"] != recorded["generation"]:
                problems.append(f"{path} is generation {found['generation']}, not {recorded['generation']}")
                continue
            loaded = self.buffer.load(path)
            if (loaded["size"], loaded["position"]) != (recorded["size"], recorded["position"]):
                raise CheckpointError(
                    f"{path}: holds {loaded['size']} transitions (write position {loaded['position']}) where {latest} "
                    f"recorded {recorded['size']} ({recorded['position']}); delete {current} to resume with an empty replay buffer"
                )
            if path == previous:  # the newer buffer.npz belongs to a save that was cut short
                os.replace(previous, current)
                self.log(f"resume: {current} was newer than {latest} (a save was cut short); used the matching previous buffer")
            else:
                previous.unlink(missing_ok=True)
            self.buffer_restored = True
            self.log(f"resume: episode {self.episode}, replay buffer restored ({len(self.buffer)} transitions, verified against latest.pt)")
            return
        raise CheckpointError(
            f"{latest}: no replay buffer matches this checkpoint ({'; '.join(problems)}); refusing to resume with "
            f"the wrong transitions - delete {current} to resume with an empty replay buffer, or restore the run folder from a backup"
        )

    # --- evaluation -----------------------------------------------------------

    def evaluate_now(self) -> tuple[dict[str, Any], bool]:
        """Evaluate the deterministic actors on every evaluation episode; write best.pt if this is the best score so far.

        Every evaluation runs in full (no early stop), so eval.csv and TensorBoard
        hold the policy's real score at every checkpoint, good or bad.
        """
        policy = MADDPGPolicy(self.learner.actors, self.agents, self.obs_dim, self.device, "training")
        # An interrupt may cut the rollouts short: the evaluation is then redone on resume (pending_eval).
        self.pending_eval = True
        with self._interruptible():
            metrics = evaluate(self.eval_env, policy, self.config.eval_episodes, seed=EVAL_SEED).metrics
        self.pending_eval = False
        current = score(metrics)
        improved = self.best_score is None or current > self.best_score
        if improved:
            self.best_score, self.best_metrics = current, {**metrics, "episode": self.episode}
            save_checkpoint(self.ckpt_dir / "best.pt", self._payload())
        row = {k: metrics.get(k) for k in self.EVAL_FIELDS}
        row.update(episode=self.episode, episodes=metrics["episodes"], best=int(improved))
        self._append_csv("eval.csv", self.EVAL_FIELDS, row)
        return metrics, improved

    # --- the loop (Algorithm 1) -------------------------------------------------

    def run_round(self, count: int) -> list[dict[str, Any]]:
        """Episodes ``episode`` .. ``episode + count - 1`` side by side, one per cell (lines 3-18).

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
        random_rows = (episodes < cfg.warmup_episodes) & cfg.warmup_random_actions
        sigmas = np.array([self.noise.std(int(k)) for k in episodes])
        self.noise.reset()  # line 2, for every episode of the round
        losses: list[dict[str, float]] = []
        ends: dict[int, tuple[int, int, int]] = {}  # id(result) -> env steps, updates, losses when it ended

        def store_and_update(obs, actions, rewards, next_obs, terminated, truncated, live) -> None:
            reward = rewards.astype(np.float32)
            # What the env applied, not the policy's noisy output: a welding robot's action is ignored (zero),
            # and its row is marked, so its critic sees the true joint action and its actor gets no gradient there.
            applied = self.env.applied_actions.astype(np.float32)
            acting, next_acting = (~self.env.ignored_actions).astype(np.float32), (~self.env.welding).astype(np.float32)
            self.buffer.add_batch(
                obs[live], applied[live], reward[live], next_obs[live], terminated[live], truncated[live], acting[live], next_acting[live]
            )  # line 8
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
        explorer = _Explorer(lambda obs: self._act(obs, sigmas, random_rows))
        seeds = [_episode_seed(cfg.seed, int(k)) for k in episodes[:count]]
        results = run_episodes(self.env, explorer, seeds, on_transition=store_and_update, on_episode=ended)
        rows = []
        for b, result in enumerate(results):
            end_env_steps, end_updates, end_losses = ends[id(result)]
            rows.append({
                "episode": int(episodes[b]) + 1,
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

    def _act(self, obs: np.ndarray, sigmas: np.ndarray, random_rows: np.ndarray) -> np.ndarray:
        """Line 5 for every cell: observations (B, N, obs_dim) -> actions (B, N, act_dim) in [-1, 1].

        One actor call for the whole batch, then the noise of each cell's
        episode (σ per cell); cells in ``random_rows`` act uniformly at random
        (warm-up with ``warmup_random_actions``).
        """
        shape = (obs.shape[0], len(self.agents), self.act_dim)
        actions = np.zeros(shape, np.float32)
        if not random_rows.all():
            with torch.no_grad():
                # Robot i's actor takes the B cells' o_i as one batch: (N, B, obs_dim).
                mu = self.learner.actors(torch.as_tensor(obs, device=self.device).transpose(0, 1))
            mu = mu.transpose(0, 1).cpu().numpy()
            if np.any(sigmas > 0.0):
                # GaussianNoise.__call__ with one σ per cell: the same draws, the same clip.
                actions = np.clip(mu + sigmas[:, None, None] * self.noise.sample(shape), -1.0, 1.0).astype(np.float32)
            else:
                actions = np.clip(mu, -1.0, 1.0)
        if random_rows.any():
            uniform = self.noise.rng.uniform(-1.0, 1.0, shape).astype(np.float32)
            actions = np.where(random_rows[:, None, None], uniform, actions)
        return actions

    def _sample(self):
        cfg = self.config
        if cfg.sample_per_agent:  # line 11 inside the agent loop: a minibatch per agent
            return [self.buffer.sample(cfg.batch_size, self.device) for _ in self.agents]
        return self.buffer.sample(cfg.batch_size, self.device)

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
            buffer=self.buffer.mark(count * self.task_config.time_limit_steps),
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

    def _evaluate_and_report(self, writer: Any, bar: Any) -> None:
        cfg = self.config
        metrics, improved = self.evaluate_now()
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

    def train(self, episodes: int | None = None, progress: bool = True) -> TrainResult:
        """Train until ``episodes`` (default: the config's) have been completed in total.

        SIGINT and SIGTERM stop it cleanly (see the module docstring): the result
        then has ``interrupted=True`` and ``latest.pt`` holds the last whole round of episodes.
        """
        from torch.utils.tensorboard import SummaryWriter
        from tqdm import tqdm

        cfg = self.config
        total = cfg.episodes if episodes is None else int(episodes)
        if not self.lock.held:  # a second train() call: the folder and its state are this trainer's own
            self.lock.acquire()
        self._stop_signal = None
        previous_handlers = self._install_signal_handlers()
        try:
            return self._train(total, progress, SummaryWriter, tqdm)
        finally:
            for sig, handler in previous_handlers.items():
                signal.signal(sig, handler)
            self.close()

    def _reached(self, every: int, round_start: int, total: int) -> bool:
        """A multiple of ``every`` episodes fell in the round just committed (with B = 1: every ``every``), or the run is done."""
        return self.episode // every > round_start // every or self.episode == total

    def _train(self, total: int, progress: bool, SummaryWriter: Any, tqdm: Any) -> TrainResult:
        cfg = self.config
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
            if self.pending_eval:  # cut short by the interrupt that ended the previous session
                self._evaluate_and_report(writer, bar)
            while self.episode < total:
                t_round = time.perf_counter()
                count = min(self.num_envs, total - self.episode)
                mark = self._mark_round(count)
                try:
                    with self._interruptible():
                        rows = self.run_round(count)
                except KeyboardInterrupt:
                    self._rollback_round(mark)
                    raise
                # From here to the next region a signal only sets _stop_signal: the round is committed whole.
                rate = sum(r["steps"] for r in rows) / max(time.perf_counter() - t_round, 1e-9)
                start_episode = self.episode
                for row in rows:
                    row["wall_s"] = round(time.perf_counter() - start_time, 3)
                    row["steps_per_s"] = round(rate, 1)  # of the round: every cell's transitions together
                    self._append_csv("metrics.csv", self._metrics_fields(), row)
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
                if cfg.eval_every_episodes > 0 and self._reached(cfg.eval_every_episodes, start_episode, total) and self.episode > cfg.warmup_episodes:
                    self._evaluate_and_report(writer, bar)
                if self._reached(cfg.checkpoint_every_episodes, start_episode, total):
                    self.save_latest()
                if self._stop_signal is not None:
                    raise KeyboardInterrupt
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
        best = self.ckpt_dir / "best.pt"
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
        )
