"""The run folder: everything one training run keeps on disk, and how it survives crashes.

::

    RUN_DIR/config.json             train config, evaluation task ("task"), training task ("train_task"), scene
    RUN_DIR/metrics.csv             one row per episode (returns, arcs, collisions, lengths)
    RUN_DIR/eval.csv                one row per evaluation of the deterministic policy
    RUN_DIR/tb/                     TensorBoard events
    RUN_DIR/checkpoints/latest.pt   written every few episodes, at the end and on Ctrl-C
    RUN_DIR/checkpoints/best.pt     the best evaluation so far (weldcell.evaluation.score)
    RUN_DIR/checkpoints/buffer.npz  the replay buffer beside latest.pt (save_buffer)
    RUN_DIR/train.lock              held (fcntl.flock) by the trainer using the folder

:class:`RunFolder` owns all of it; the trainer (:mod:`agents.trainer`) hands it
rows, the config and checkpoint payloads, and never touches a path itself.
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
- After a crash, ``--resume`` drops the metrics rows written after the
  checkpoint (and a half-written last line), so ``metrics.csv`` has no gap or repeat.
- A folder with metrics but no ``latest.pt`` (a run that died before its first
  checkpoint), or one another trainer holds, is refused with the fix.

A run folder written before the training task was stored has no ``train_task``
in config.json: :func:`saved_tasks` then resumes it with the training task its
trainer used, ``task`` raised by the old ``TrainConfig.train_clearance_margin_m``
/ ``train_idle_motion_penalty`` where those were set (else ``task`` itself).
"""

from __future__ import annotations

import csv
import dataclasses
import errno
import io
import json
import os
import uuid
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from agents.buffer import ReplayBuffer
from agents.checkpoint import atomic_write, load_checkpoint, remove_stale_temp_files, save_checkpoint
from agents.config import LEGACY_TRAIN_TASK_OPTIONS
from weldcell.config import TaskConfig
from weldcell.errors import CheckpointError, OptionError

BUFFER_NAME, PREVIOUS_BUFFER_NAME, LOCK_NAME = "buffer.npz", "buffer.prev.npz", "train.lock"
METRICS_NAME, EVAL_NAME = "metrics.csv", "eval.csv"

SELECTION_FIELDS = ("episodes", "completion_rate", "obstacle_free_rate", "robot_collision_rate", "success_rate", "makespan_steps_censored_mean")
"""The pooled metrics of a confirmed evaluation that eval.csv keeps (as ``selection_<name>``): enough to redo the selection."""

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
    "env_steps",
    "updates",
    "wall_s",
    "contact_multiplier",
    *(f"selection_{name}" for name in SELECTION_FIELDS),
)
"""Columns of eval.csv (wall_s: the run's training wall-clock when the evaluation ended; contact_multiplier: λ after it;
selection_*: blank, or the episodes and rates the best checkpoint's selection scored when ``eval_confirm_episodes``
ran: the evaluation's own and the confirmation's together)."""


def metrics_fields(agents: Sequence[str], sizes: bool = False) -> list[str]:
    """Columns of metrics.csv for robots ``agents``; ``sizes``: a run over a range of cell sizes, whose rows say
    each episode's cell ("NxMxK": robots, arcs, obstacles) and leave blank the robots it lacks."""
    return (
        ["episode"] + (["cell"] if sizes else []) + ["steps", "return_total"]
        + [f"return_{a}" for a in agents]
        + ["arcs_welded", "all_welded", "obstacle_collision", "obstacle_contact_steps", "robot_collision", "robot_contact_steps"]
        + ["path_length_m_total"]
        + [f"path_length_m_{a}" for a in agents]
        + ["noise_std", "env_steps", "updates", "critic_loss", "actor_loss", "wall_s", "steps_per_s"]
    )


def task_options_dict(task: TaskConfig) -> dict[str, Any]:
    """TaskConfig -> JSON-ready keyword options of ``weldcell.load``."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(task).items()}


def saved_tasks(saved: Mapping[str, Any]) -> tuple[TaskConfig, TaskConfig]:
    """(training task, evaluation task) of a run's config.json.

    Without ``train_task`` (a run folder from before it was stored) the training
    task is ``task`` with the old TrainConfig fields ``train_*`` raised in by
    max(), as that trainer built it; a run that set none trains on ``task`` itself.
    """
    eval_options = dict(saved["task"])
    if "train_task" in saved:
        train_options = dict(saved["train_task"])
    else:
        train_options = dict(eval_options)
        for old, option in LEGACY_TRAIN_TASK_OPTIONS.items():
            value = saved.get("train", {}).get(old)
            if value:
                train_options[option] = max(float(train_options.get(option, 0.0)), float(value))
    return TaskConfig.from_options(**train_options), TaskConfig.from_options(**eval_options)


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


def _write_csv(path: Path, fields: Sequence[str], rows: Sequence[Mapping[str, Any]], extrasaction: str = "raise") -> None:
    """Replace ``path`` atomically with a header of ``fields`` and ``rows`` (``extrasaction`` as in csv.DictWriter)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(fields), extrasaction=extrasaction)
    writer.writeheader()
    writer.writerows(rows)
    atomic_write(path, lambda fh: fh.write(buf.getvalue().encode()))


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


def _with_buffer(payload: dict[str, Any], identity: dict[str, Any] | None) -> dict[str, Any]:
    """The payload with the replay buffer saved beside it (generation id, size, write position; None: no buffer)."""
    progress = {**payload["progress"], "buffer": json.dumps(identity) if identity is not None else None}
    return {**payload, "progress": progress}


class RunFolder:
    """One run's folder: taken and locked, its config, CSVs, TensorBoard events and checkpoints.

    Creating one only checks the path; :meth:`take` creates and locks the folder.
    """

    def __init__(self, path: str | os.PathLike, *, resume: bool, log: Callable[[str], None] = print) -> None:
        self.path = Path(path)
        self.checkpoints = self.path / "checkpoints"
        self.latest = self.checkpoints / "latest.pt"
        self.best = self.checkpoints / "best.pt"
        self.policies = self.checkpoints / "policies"
        """Every evaluation's policy (``keep_policies``): ``episode_NNNNNN.pt``, actors only."""
        self.resume = resume
        self.log = log
        self.lock = RunLock(self.path)
        self._headers_checked: set[str] = set()  # CSVs whose header this session has matched to today's columns
        if self.path.exists() and not self.path.is_dir():
            raise OptionError(f"run folder {self.path} is a file; choose a folder path for --out (it is created)")
        if resume and not self.path.is_dir():
            raise CheckpointError(self._no_checkpoint_message())

    # --- the folder -----------------------------------------------------------

    def _no_checkpoint_message(self) -> str:
        if (self.path / METRICS_NAME).exists():
            return (
                f"{self.latest}: --resume found metrics but no checkpoint in {self.path} (the run stopped before its first "
                f"checkpoint); delete {self.path} and train again, or start a new run in another --out"
            )
        return f"{self.latest}: --resume found no checkpoint in {self.path}; train without --resume first"

    def take(self) -> None:
        """Create and lock the folder, refuse one holding another run, clear stale temp files."""
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            self.lock.acquire()  # first: a folder in use is refused as such, whatever it holds
        except OSError as exc:
            reason = exc.strerror or type(exc).__name__
            raise OptionError(f"run folder {self.path}: cannot be created or written ({reason}); choose a writable --out") from None
        try:
            if self.resume and not self.latest.is_file():
                raise CheckpointError(self._no_checkpoint_message())
            self.checkpoints.mkdir(exist_ok=True)
            if not self.resume and self.latest.exists():
                raise OptionError(
                    f"{self.path} already holds a run (checkpoints/latest.pt); pass --resume to continue it or choose another --out"
                )
            leftovers = [name for name in (METRICS_NAME, EVAL_NAME, "tb") if (self.path / name).exists()]
            if not self.resume and leftovers:
                # A run that died before its first checkpoint: reusing it would interleave two runs' rows.
                raise OptionError(
                    f"{self.path} holds {', '.join(leftovers)} but no checkpoints/latest.pt (a run that stopped before "
                    f"its first checkpoint); delete the folder (rm -r {self.path}) or choose another --out"
                )
            for folder in (self.path, self.checkpoints):
                for tmp in remove_stale_temp_files(folder):
                    self.log(f"removed {tmp}, left by an interrupted write")
        except BaseException:
            self.lock.release()
            raise

    def take_again(self) -> None:
        """Lock the folder again after :meth:`release` (its state is the same trainer's)."""
        self.lock.acquire()

    def release(self) -> None:
        """Unlock the folder; another trainer may take it."""
        self.lock.release()

    # --- config, rows, events -------------------------------------------------------

    def write_config(self, config: dict[str, Any]) -> None:
        """config.json: everything needed to rerun the run."""
        text = json.dumps(config, indent=2) + "\n"
        atomic_write(self.path / "config.json", lambda f: f.write(text.encode()))

    def append_metrics(self, row: dict[str, Any], fields: Sequence[str]) -> None:
        """One episode's row of metrics.csv (columns: :func:`metrics_fields`)."""
        self._append_csv(METRICS_NAME, fields, row)

    def append_eval(self, row: dict[str, Any]) -> None:
        """One evaluation's row of eval.csv (columns: :data:`EVAL_FIELDS`)."""
        self._append_csv(EVAL_NAME, EVAL_FIELDS, row)

    def tensorboard(self, purge_step: int | None = None) -> Any:
        """A SummaryWriter on ``tb/``; ``purge_step`` hides the events a resumed run rewrites from there on."""
        from torch.utils.tensorboard import SummaryWriter

        return SummaryWriter(str(self.path / "tb"), purge_step=purge_step)

    def _append_csv(self, name: str, fields: Sequence[str], row: dict[str, Any]) -> None:
        path = self.path / name
        new = not path.exists()
        if not new and name not in self._headers_checked:
            with path.open(newline="") as f:
                header = next(csv.reader(f), None)
            if header is not None and header != list(fields):
                # A run folder from a version with other columns: rewrite it once with today's, blanks where unknown.
                with path.open(newline="") as f:
                    _write_csv(path, fields, list(csv.DictReader(f)), extrasaction="ignore")
        self._headers_checked.add(name)
        with path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(fields))
            if new:
                writer.writeheader()
            writer.writerow(row)

    def _truncate_csv(self, name: str, last_episode: int) -> None:
        # Rows written after the checkpoint being resumed (a crash between
        # checkpoints) are dropped, so metrics.csv continues without a gap or
        # repeat; so is a last line cut short by a kill in the middle of a write.
        path = self.path / name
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
        _write_csv(path, fields, kept)

    # --- checkpoints ------------------------------------------------------------

    def save_latest(self, payload: dict[str, Any], buffer: ReplayBuffer | None) -> Path:
        """Write ``buffer`` (None: not saved), then latest.pt naming it; either way a crash leaves a matching pair."""
        identity = None
        if buffer is not None:
            current, previous = self.checkpoints / BUFFER_NAME, self.checkpoints / PREVIOUS_BUFFER_NAME

            def keep_previous() -> None:
                # latest.pt still names the current buffer: keep it reachable until the new latest.pt is in place.
                if current.exists():
                    _link_or_copy(current, previous)

            identity = buffer.save(current, uuid.uuid4().hex, before_replace=keep_previous)
        path = save_checkpoint(self.latest, _with_buffer(payload, identity))
        if identity is not None:
            (self.checkpoints / PREVIOUS_BUFFER_NAME).unlink(missing_ok=True)
        return path

    def save_policy(self, episode: int, payload: dict[str, Any]) -> Path:
        """Write the policy evaluated at ``episode`` to ``checkpoints/policies/episode_NNNNNN.pt``."""
        self.policies.mkdir(exist_ok=True)
        return save_checkpoint(self.policies / f"episode_{episode:06d}.pt", payload)

    def save_best(self, payload: dict[str, Any]) -> Path:
        """Write best.pt (no replay buffer beside it)."""
        return save_checkpoint(self.best, _with_buffer(payload, None))

    def restore(self, buffer: ReplayBuffer, device: torch.device, load_state: Callable[[dict[str, Any]], int]) -> bool | None:
        """Resume from latest.pt: ``load_state(payload)`` (the trainer's state; returns its episode), then the buffer, then the CSVs.

        Returns whether the replay buffer was restored.
        """
        payload = load_checkpoint(self.latest, map_location=device)
        episode = load_state(payload)
        progress = payload["progress"]
        recorded = json.loads(progress["buffer"]) if progress.get("buffer") else None
        restored = self._restore_buffer(buffer, episode, recorded, legacy="buffer" not in progress)
        self._truncate_csv(METRICS_NAME, episode)
        self._truncate_csv(EVAL_NAME, episode)
        return restored

    def _restore_buffer(self, buffer: ReplayBuffer, episode: int, recorded: dict[str, Any] | None, legacy: bool) -> bool:
        """Load the buffer that ``latest.pt`` names; refuse a damaged or foreign one (with the fix)."""
        latest = self.latest
        current, previous = self.checkpoints / BUFFER_NAME, self.checkpoints / PREVIOUS_BUFFER_NAME
        if recorded is None and not legacy:
            previous.unlink(missing_ok=True)
            self.log(
                f"resume: episode {episode}; the replay buffer was NOT saved with this run "
                "(save_buffer off), so learning restarts from an empty buffer after warm-up"
            )
            return False
        if legacy:  # a checkpoint from before buffers carried a generation id: nothing to verify against
            if current.exists():
                buffer.load(current)
                self.log(f"resume: episode {episode}, replay buffer restored ({len(buffer)} transitions; not verified: older run folder)")
                return True
            self.log(f"resume: episode {episode}; no replay buffer in {self.checkpoints}, learning restarts from an empty buffer after warm-up")
            return False
        candidates = [p for p in (current, previous) if p.exists()]
        if not candidates:
            # Our writes never remove buffer.npz: it was deleted on purpose (the fix the refusals below give).
            self.log(
                f"resume: episode {episode}; WARNING: {current} is missing, so the run continues with an EMPTY "
                "replay buffer (learning restarts after warm-up) and will differ from an uninterrupted run"
            )
            return False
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
            loaded = buffer.load(path)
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
            self.log(f"resume: episode {episode}, replay buffer restored ({len(buffer)} transitions, verified against latest.pt)")
            return True
        raise CheckpointError(
            f"{latest}: no replay buffer matches this checkpoint ({'; '.join(problems)}); refusing to resume with "
            f"the wrong transitions - delete {current} to resume with an empty replay buffer, or restore the run folder from a backup"
        )


__all__ = ["RunFolder", "RunLock", "EVAL_FIELDS", "SELECTION_FIELDS", "metrics_fields", "task_options_dict", "saved_tasks"]
