"""The learner study of issue 10: is a checkpoint solved, and how long did training take to solve?

A checkpoint is *solved* when, over :data:`JUDGE_EPISODES` deterministic
episodes with ±:data:`JUDGE_START_JITTER_M` m start jitter on start seeds
0..99 (the training's own evaluations use seeds from
``agents.trainer.EVAL_SEED`` = 1,000,000 up, so the selection of ``best.pt``
never saw them), it

- welds every arc in at least 98 % of the episodes (``completion_rate``),
- touches no obstacle in at least 98 % (``obstacle_free_rate``),
- touches another robot in at most 2 % (``robot_collision_rate``), and
- has a mean makespan (``makespan_steps_mean``) no worse than the greedy
  policy's on the same episodes.

:func:`failed_criteria` is that rule alone, on a metrics dict
(``weldcell.evaluation.summarize``); :func:`judge` rolls a checkpoint out
and applies it. The *time to solve* (:func:`solve_time`) is the training
wall-clock (``wall_s`` of ``eval.csv``) of the first policy kept by
``TrainConfig.keep_policies`` that is solved when judged afterwards; the trace
also gives the lowest success rate of the policies judged after it (target:
every one at least :data:`STABLE_SUCCESS_RATE`).

:class:`StudyRun` and :func:`run_study_run` train one run of the study and
judge it (best, final and every kept policy) into ``RUN/judge.json``; a run
with a finished ``judge.json`` is not trained again. ``scripts/reproduce_paper.py``
builds the study's runs and tables from these.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import os
import sys
import time
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import weldcell
# The solved rule's thresholds live beside the learner's config, whose contact multiplier steers towards them.
from agents.config import MAX_ROBOT_COLLISION_RATE, MIN_COMPLETION_RATE, MIN_OBSTACLE_FREE_RATE, failed_rates
from agents.config import RATE_TOLERANCE as _RATE_TOLERANCE
from weldcell.errors import CheckpointError, OptionError
from weldcell.files import atomic_write

JUDGE_EPISODES = 100
"""Episodes of a judgement (start seeds JUDGE_SEED, JUDGE_SEED + 1, ...)."""
JUDGE_SEED = 0
"""First start seed of a judgement; the training's selection uses agents.trainer.EVAL_SEED (1,000,000) up."""
JUDGE_START_JITTER_M = 0.05
"""Start jitter (m) of the judged episodes: the issue's ±0.05 m."""
JUDGE_NUM_ENVS = 25
"""Cells stepped side by side in a judgement (one batched actor call per step for all of them)."""

STABLE_SUCCESS_RATE = 0.90
"""Target for every policy judged after the first solved one: at least this success rate."""

CRITERIA = ("completion_rate", "obstacle_free_rate", "robot_collision_rate", "makespan_steps_mean")
"""The metrics the solved rule looks at, in the order :func:`failed_criteria` reports them."""


def failed_criteria(metrics: Mapping[str, Any], greedy_makespan: float | None) -> tuple[str, ...]:
    """The criteria of the solved rule that ``metrics`` misses (names from :data:`CRITERIA`); empty: solved.

    A policy that completed no episode has makespan None and fails the
    makespan criterion. A greedy makespan of None (greedy completed nothing)
    leaves nothing to be slower than: the makespan criterion then holds.
    """
    failed = list(failed_rates(metrics))
    makespan = metrics["makespan_steps_mean"]
    if makespan is None or (greedy_makespan is not None and makespan > greedy_makespan + _RATE_TOLERANCE):
        failed.append("makespan_steps_mean")
    return tuple(failed)


def _pct(rate: float) -> str:
    return f"{100 * rate:.0f} %"


def describe_failures(metrics: Mapping[str, Any], greedy_makespan: float | None, failed: tuple[str, ...]) -> str:
    """The failed criteria in words, e.g. ``completion 97 % < 98 %; makespan 106.2 > greedy 104.7``."""
    words = {
        "completion_rate": lambda: f"completion {_pct(metrics['completion_rate'])} < {_pct(MIN_COMPLETION_RATE)}",
        "obstacle_free_rate": lambda: f"obstacle-free {_pct(metrics['obstacle_free_rate'])} < {_pct(MIN_OBSTACLE_FREE_RATE)}",
        "robot_collision_rate": lambda: f"robot contact {_pct(metrics['robot_collision_rate'])} > {_pct(MAX_ROBOT_COLLISION_RATE)}",
        "makespan_steps_mean": lambda: (
            "no episode completed" if metrics["makespan_steps_mean"] is None
            else f"makespan {metrics['makespan_steps_mean']:.1f} > greedy {greedy_makespan:.1f}"
        ),
    }
    return "; ".join(words[name]() for name in failed)


@dataclass
class Judgement:
    """One checkpoint judged by the solved rule."""

    checkpoint: str
    """The checkpoint file judged."""
    metrics: dict[str, Any]
    """``weldcell.evaluation.summarize`` of its JUDGE_EPISODES episodes."""
    greedy_makespan: float | None
    """The greedy policy's mean makespan on the same episodes (None: greedy completed none)."""
    failed: tuple[str, ...]
    """The criteria it misses (names from :data:`CRITERIA`); empty when solved."""

    @property
    def solved(self) -> bool:
        """Every criterion holds."""
        return not self.failed

    @property
    def reason(self) -> str:
        """Why it is not solved, in words; empty when solved."""
        return describe_failures(self.metrics, self.greedy_makespan, self.failed)

    def to_dict(self) -> dict[str, Any]:
        return {"checkpoint": self.checkpoint, "solved": self.solved, "failed": list(self.failed),
                "greedy_makespan": self.greedy_makespan, "metrics": self.metrics}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "Judgement":
        return cls(data["checkpoint"], dict(data["metrics"]), data["greedy_makespan"], tuple(data["failed"]))


def judge_env(scene: str | os.PathLike, weights: Any, *, task: Mapping[str, Any] | None = None,
              episodes: int = JUDGE_EPISODES, threads: int | None = None) -> Any:
    """The judging cells: ``scene`` with ``weights``, ±0.05 m start jitter and the other ``task`` options."""
    options = {**(task or {}), "weights": weights, "start_jitter_m": JUDGE_START_JITTER_M}
    return weldcell.vector_env(str(scene), num_envs=min(JUDGE_NUM_ENVS, episodes), autoreset_mode="disabled",
                               threads=threads, **options)


def evaluate_policy(policy: Any, env: Any, episodes: int = JUDGE_EPISODES) -> dict[str, Any]:
    """Metrics of ``policy`` on start seeds JUDGE_SEED.. in the cells of ``env`` (all of them side by side)."""
    from weldcell.evaluation import evaluate

    return evaluate(env, policy, episodes, seed=JUDGE_SEED).metrics  # in the env's own cells


def reference_metrics(policy_name: str, scene: str | os.PathLike, weights: Any, episodes: int = JUDGE_EPISODES, *,
                      task: Mapping[str, Any] | None = None, env: Any = None) -> dict[str, Any]:
    """A scripted policy (``weldcell.policies.make_policy``: greedy, planner) on the judged episodes."""
    from weldcell.policies import make_policy

    env = env if env is not None else judge_env(scene, weights, task=task, episodes=episodes)
    return evaluate_policy(make_policy(policy_name), env, episodes)


def greedy_makespan(scene: str | os.PathLike, weights: Any, episodes: int = JUDGE_EPISODES, *,
                    task: Mapping[str, Any] | None = None, env: Any = None) -> float | None:
    """The greedy policy's mean makespan on the judged episodes (None when it completes none)."""
    return reference_metrics("greedy", scene, weights, episodes, task=task, env=env)["makespan_steps_mean"]


def judge(checkpoint: str | os.PathLike, scene: str | os.PathLike, weights: Any, greedy_makespan: float | None,
          episodes: int = JUDGE_EPISODES, *, task: Mapping[str, Any] | None = None, env: Any = None) -> Judgement:
    """Roll ``checkpoint``'s deterministic actors out on the judged episodes and apply the solved rule.

    ``env`` (from :func:`judge_env` for the same scene and weights) saves
    building the cells again when many checkpoints are judged.
    """
    from agents.policy import load_policy

    env = env if env is not None else judge_env(scene, weights, task=task, episodes=episodes)
    metrics = evaluate_policy(load_policy(checkpoint, device="cpu"), env, episodes)
    return Judgement(str(checkpoint), metrics, greedy_makespan, failed_criteria(metrics, greedy_makespan))


# --- time to solve ---------------------------------------------------------------------


def read_eval_rows(run_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of ``RUN/eval.csv`` as numbers (an empty cell is None)."""
    path = Path(run_dir) / "eval.csv"
    if not path.is_file():
        raise OptionError(f"{path}: no such file; pass a run folder trained with evaluations on (eval_every_episodes > 0)")

    def number(text: str) -> Any:
        if text == "":
            return None
        value = float(text)
        return int(value) if value.is_integer() and "." not in text else value

    with path.open(newline="") as f:
        return [{k: number(v) for k, v in row.items()} for row in csv.DictReader(f)]


def policy_path(run_dir: str | os.PathLike, episode: int) -> Path:
    """Where ``keep_policies`` saved the policy evaluated at ``episode``."""
    return Path(run_dir) / "checkpoints" / "policies" / f"episode_{int(episode):06d}.pt"


@dataclass
class SolveStep:
    """One evaluation of the training (a row of eval.csv), its kept policy judged."""

    episode: int
    """Training episodes completed when the policy was evaluated."""
    wall_s: float
    """The run's training wall-clock (s) at that evaluation."""
    env_steps: int
    """Transitions collected by then."""
    train_success_rate: float
    """Success rate of the training's own evaluation (seeds from EVAL_SEED up)."""
    success_rate: float
    """Success rate of the judgement (every arc welded, no obstacle touched; seeds 0..99)."""
    solved: bool
    """The kept policy meets the solved rule."""
    failed: tuple[str, ...] = ()
    """The criteria it misses (names from :data:`CRITERIA`)."""


@dataclass
class SolveTrace:
    """Every kept policy of a run, judged in training order."""

    steps: list[SolveStep]
    """One per row of eval.csv."""
    greedy_makespan: float | None
    """The greedy makespan the policies were judged against."""

    @property
    def first_solved(self) -> SolveStep | None:
        """The first judged policy that is solved (None: none is)."""
        return next((s for s in self.steps if s.solved), None)

    @property
    def time_to_solve_s(self) -> float | None:
        """Training wall-clock (s) until the first solved policy; None when none is solved."""
        first = self.first_solved
        return None if first is None else first.wall_s

    @property
    def min_success_after(self) -> float | None:
        """Lowest judged success rate of the policies after the first solved one (None: none solved, or none after)."""
        first = self.first_solved
        if first is None:
            return None
        later = [s.success_rate for s in self.steps if s.episode > first.episode]
        return min(later) if later else None

    @property
    def stable(self) -> bool | None:
        """Every policy after the first solved one reaches STABLE_SUCCESS_RATE (None: never solved)."""
        if self.first_solved is None:
            return None
        low = self.min_success_after
        return low is None or low >= STABLE_SUCCESS_RATE - _RATE_TOLERANCE

    def to_dict(self) -> dict[str, Any]:
        return {
            "greedy_makespan": self.greedy_makespan,
            "time_to_solve_s": self.time_to_solve_s,
            "first_solved_episode": None if self.first_solved is None else self.first_solved.episode,
            "min_success_after": self.min_success_after,
            "stable": self.stable,
            "steps": [{**dataclasses.asdict(s), "failed": list(s.failed)} for s in self.steps],
        }

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "SolveTrace":
        steps = [SolveStep(**{**s, "failed": tuple(s["failed"])}) for s in data["steps"]]
        return cls(steps, data["greedy_makespan"])


def solve_time(run_dir: str | os.PathLike, scene: str | os.PathLike, weights: Any, greedy_makespan: float | None,
               episodes: int = JUDGE_EPISODES, *, task: Mapping[str, Any] | None = None, env: Any = None,
               log: Any = None) -> SolveTrace:
    """Judge every policy kept by ``keep_policies``, one per row of ``RUN/eval.csv``, in training order."""
    rows = read_eval_rows(run_dir)
    env = env if env is not None else judge_env(scene, weights, task=task, episodes=episodes)
    steps = []
    for row in rows:
        path = policy_path(run_dir, row["episode"])
        if not path.is_file():
            raise CheckpointError(
                f"{path}: missing, but eval.csv has an evaluation at episode {row['episode']}; "
                "train the run with keep_policies=True (weldcell train --keep-policies) to judge its time to solve"
            )
        j = judge(path, scene, weights, greedy_makespan, episodes, env=env)
        steps.append(SolveStep(int(row["episode"]), float(row["wall_s"]), int(row["env_steps"]),
                               float(row["success_rate"]), j.metrics["success_rate"], j.solved, j.failed))
        if log is not None:
            log(f"  episode {row['episode']:>6}: success {_pct(j.metrics['success_rate'])} "
                + ("solved" if j.solved else f"({j.reason})"))
    return SolveTrace(steps, greedy_makespan)


# --- one run of the study ------------------------------------------------------------------

JUDGE_NAME, TRAINED_NAME, LOG_NAME = "judge.json", "trained.json", "study.log"
"""Files the study adds to a run folder: the finished judgement, the mark of a finished training, the log."""


class RunInterrupted(Exception):
    """A run's training was stopped by SIGINT or SIGTERM (its latest.pt is saved; rerunning continues it)."""


@dataclass
class StudyRun:
    """One training run of the study and how to judge it."""

    part: str
    """The study's part (seeds, weights, layouts)."""
    name: str
    """What the run is, without its seed (e.g. ``equal_paper``); the folder is ``<name>_seed<k>``."""
    run_dir: Path
    """The run folder."""
    scene: str
    """Scene it trains and is judged on (a bundled name or an MJCF path)."""
    weights: str
    """Reward weights of eq. (2): a ``weldcell.rewards.WEIGHT_PRESETS`` name."""
    seed: int
    """TrainConfig.seed."""
    preset: str
    """The agents.config preset."""
    greedy_makespan: float | None
    """The greedy policy's mean makespan on the judged episodes of this scene and weights."""
    episodes: int | None = None
    """Training episodes (None: the preset's)."""
    train: bool = True
    """Train when the run is not finished; False only judges a finished training (or reports it missing)."""
    judge_episodes: int = JUDGE_EPISODES
    """Episodes of each judgement."""
    task: Mapping[str, Any] = field(default_factory=dict)
    """Task options beside the weights and the 0.05 m jitter, for training and judging (tests: short episodes)."""
    train_overrides: Mapping[str, Any] = field(default_factory=dict)
    """TrainConfig fields replaced after the preset's (tests: small networks)."""
    train_task: Mapping[str, Any] = field(default_factory=dict)
    """Training-only task options over the preset's (agents.config.TRAIN_TASK_OVERRIDES); judging never sees them."""
    log_file: bool = False
    """Write the run's output to RUN/study.log instead of the terminal (runs side by side)."""
    threads: int | None = None
    """Physics threads of the judging cells (None: every core); 1 when runs share the machine."""

    @property
    def label(self) -> str:
        return f"{self.part}/{self.run_dir.name}"

    def train_config(self) -> Any:
        """The preset with this run's seed, its kept policies and one torch thread when runs share the machine."""
        from agents.config import get_preset

        preset = get_preset(self.preset)
        threads = 1 if self.threads == 1 else preset.torch_threads
        config = dataclasses.replace(preset, seed=self.seed, keep_policies=True, torch_threads=threads)
        if self.episodes is not None:
            config = dataclasses.replace(config, episodes=self.episodes)
        return dataclasses.replace(config, **self.train_overrides)


def training_task(spec: StudyRun) -> Any:
    """The TaskConfig ``spec`` trains on: the judged task, the preset's training-only options, then ``spec.train_task``."""
    from agents.config import train_task_options
    from weldcell.config import TaskConfig

    return TaskConfig(**{**train_task_options(spec.preset, _task_options(spec)), **spec.train_task})


def config_conflicts(spec: StudyRun) -> list[str]:
    """How the run folder's config.json differs from what ``spec`` asks: ``"name saved -> asked"`` items.

    Compares every TrainConfig field but where it runs (the preset with ``--set``, the seed, the episodes; not
    ``agents.config.EXECUTION_FIELDS``) and every option of
    the training task (``--train-task`` and the preset's); [] for a folder that matches or has no config.json.
    """
    from agents.config import EXECUTION_FIELDS, TrainConfig
    from agents.run_folder import saved_tasks

    path = spec.run_dir / "config.json"
    if not path.is_file():
        return []
    saved = json.loads(path.read_text())
    conflicts = []
    pairs = [("", TrainConfig.from_dict(saved["train"]), spec.train_config()), ("train task ", saved_tasks(saved)[0], training_task(spec))]
    for prefix, had, wanted in pairs:
        for f in dataclasses.fields(had):
            a, b = getattr(had, f.name), getattr(wanted, f.name)
            if a != b and not (prefix == "" and f.name in EXECUTION_FIELDS):
                conflicts.append(f"{prefix}{f.name} {a} -> {b}")
    return conflicts


def read_judged(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """``RUN/judge.json`` of a finished run, else None; its ``run`` is the folder it lies in now (runs are moved)."""
    path = Path(run_dir) / JUDGE_NAME
    if not path.is_file():
        return None
    judged = json.loads(path.read_text())
    judged["run"] = str(Path(run_dir))  # judge.json records where the run was trained
    return judged


def _write_json(path: Path, data: Any) -> None:
    text = json.dumps(data, indent=2) + "\n"
    atomic_write(path, lambda f: f.write(text.encode()))


@contextlib.contextmanager
def _output_to(path: Path | None) -> Iterator[None]:
    """Send stdout and stderr (the trainer's log, tqdm's lines) to ``path``; None leaves them alone."""
    if path is None:
        yield
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("a") as f, contextlib.redirect_stdout(f), contextlib.redirect_stderr(f):
        yield


def run_study_run(spec: StudyRun) -> dict[str, Any] | None:
    """Train ``spec``'s run (resuming an unfinished one) and judge it into RUN/judge.json; returns that.

    A run with a judge.json is returned as it is. With ``spec.train`` False a
    run whose training has not finished is not trained: None.
    Runs in a subprocess as well (``--jobs``): everything it needs is in ``spec``.
    """
    done = read_judged(spec.run_dir)
    if done is not None:
        return done
    trained = spec.run_dir / TRAINED_NAME
    if not trained.is_file() and not spec.train:
        return None
    import torch

    torch.set_num_threads(1)  # small networks: one thread is fastest, and other runs share the cores
    with _output_to(spec.run_dir / LOG_NAME if spec.log_file else None):
        if not trained.is_file():
            _train(spec)
        return _judge_run(spec)


def _task_options(spec: StudyRun) -> dict[str, Any]:
    return {**spec.task, "weights": spec.weights, "start_jitter_m": JUDGE_START_JITTER_M}


def _train(spec: StudyRun) -> None:
    from agents.trainer import Trainer
    from weldcell.config import TaskConfig

    config = spec.train_config()
    # Evaluation on the task as given; training adds the preset's training-only task options.
    train_task, eval_task = training_task(spec), TaskConfig(**_task_options(spec))
    resume = (spec.run_dir / "checkpoints" / "latest.pt").exists()
    conflicts = config_conflicts(spec) if resume else []
    if conflicts:  # continuing a run started with other options would mix two experiments in one folder
        raise OptionError(f"{spec.run_dir} was started with other options ({'; '.join(conflicts)}): "
                          f"delete it or pick another --out to train this variant")
    print(f"== {'resuming' if resume else 'training'} {spec.label} on {spec.scene}: preset {spec.preset}, "
          f"weights {spec.weights}, seed {spec.seed}, {config.episodes} episodes", flush=True)
    trainer = Trainer(config, spec.scene, train_task, spec.run_dir, eval_task=eval_task, resume=resume, preset=spec.preset)
    result = trainer.train(progress=sys.stderr.isatty() and not spec.log_file)
    if result.interrupted:
        raise RunInterrupted(f"{spec.run_dir}: training interrupted at episode {result.episodes}; rerun the same command to continue it")
    _write_json(spec.run_dir / TRAINED_NAME, {
        "episodes": result.episodes, "env_steps": result.env_steps, "updates": result.updates,
        "env_steps_per_s": result.env_steps_per_s, "updates_per_s": result.updates_per_s,
    })


def _judge_run(spec: StudyRun) -> dict[str, Any]:
    from agents.checkpoint import load_checkpoint

    started = time.perf_counter()
    print(f"== judging {spec.label}: best, final and every kept policy on {spec.judge_episodes} episodes", flush=True)
    ckpts = spec.run_dir / "checkpoints"
    env = judge_env(spec.scene, spec.weights, task=spec.task, episodes=spec.judge_episodes, threads=spec.threads)
    best = judge(ckpts / "best.pt", spec.scene, spec.weights, spec.greedy_makespan, spec.judge_episodes, env=env)
    final = judge(ckpts / "latest.pt", spec.scene, spec.weights, spec.greedy_makespan, spec.judge_episodes, env=env)
    trace = solve_time(spec.run_dir, spec.scene, spec.weights, spec.greedy_makespan, spec.judge_episodes, env=env, log=print)
    progress = load_checkpoint(ckpts / "latest.pt")["progress"]
    trained = json.loads((spec.run_dir / TRAINED_NAME).read_text())
    judged = {
        "part": spec.part, "name": spec.name, "run": str(spec.run_dir), "scene": spec.scene, "weights": spec.weights,
        "seed": spec.seed, "preset": spec.preset, "task": dict(spec.task), "config_episodes": spec.train_config().episodes,
        "train_overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in spec.train_overrides.items()},
        "train_task": dict(spec.train_task),
        "episodes": int(progress["episode"]), "env_steps": int(progress["env_steps"]),
        "train_wall_s": float(progress["wall_s"]), "updates_per_s": trained["updates_per_s"],
        "best_episode": int(load_checkpoint(ckpts / "best.pt")["progress"]["episode"]),
        "judge_episodes": spec.judge_episodes, "judge_wall_s": time.perf_counter() - started,
        "best": best.to_dict(), "final": final.to_dict(), "trace": trace.to_dict(),
    }
    _write_json(spec.run_dir / JUDGE_NAME, judged)
    tts = trace.time_to_solve_s
    print(f"== {spec.label}: best {'solved' if best.solved else 'not solved (' + best.reason + ')'}, "
          f"final {'solved' if final.solved else 'not solved (' + final.reason + ')'}, "
          f"time to solve {'-' if tts is None else f'{tts / 60:.1f} min'}", flush=True)
    return judged


__all__ = [
    "JUDGE_EPISODES", "JUDGE_SEED", "JUDGE_START_JITTER_M", "JUDGE_NUM_ENVS", "MIN_COMPLETION_RATE",
    "MIN_OBSTACLE_FREE_RATE", "MAX_ROBOT_COLLISION_RATE", "STABLE_SUCCESS_RATE", "CRITERIA",
    "failed_criteria", "describe_failures", "Judgement", "judge_env", "evaluate_policy", "reference_metrics",
    "greedy_makespan", "judge", "read_eval_rows", "policy_path", "SolveStep", "SolveTrace", "solve_time",
    "StudyRun", "RunInterrupted", "run_study_run", "read_judged", "training_task", "config_conflicts",
]
