"""What every throughput benchmark shares: cases, interleaved rounds, medians, the machine line.

Cases run in interleaved rounds (each round runs every case for ``seconds``,
in a rotated order) and a result is the median over rounds, so a burst of
load from another process hits every case alike instead of one. The clock is
read once per batch of calls of about 20 ms.
"""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

clock = time.perf_counter
"""The wall clock every measurement reads (a test may stand a fake clock in)."""

ACTION_POOL = 256
"""Number of pre-drawn random actions each case cycles through (more than one 200-step episode)."""


@dataclass
class Case:
    """One thing to time: ``run(n)`` makes ``n`` calls, each advancing one control step of every env it holds."""

    name: str
    """Row label in the table."""
    run: Callable[[int], None]
    """Makes n calls (n control steps of one env, or n steps of a batch), resetting when episodes end."""
    kind: str
    """"weldcell" (one env), "batched" (weldcell.vector_env), "limit" (bare physics), "peer" or "render"."""
    note: str = ""
    """How the case is set up, in words (kept in its Result)."""
    batch: int | None = None
    """B of a batched case, whose one call advances B control steps; None for one env."""
    close: Callable[[], None] | None = None
    """Releases what the case holds (a thread pool, an env); called once measuring is done."""


@dataclass
class Result:
    """Median throughput of one case."""

    name: str
    kind: str
    steps_per_s: float
    """Median over rounds of control steps per second, summed over the batch (B x batch steps/s)."""
    samples: list[float] = field(default_factory=list)
    """Steps/s of each round."""
    note: str = ""
    batch: int | None = None
    """The case's batch size B; None for one env."""

    @property
    def spread(self) -> float:
        """(max - min) / median over rounds: how noisy the measurement was."""
        if len(self.samples) < 2 or self.steps_per_s <= 0:
            return 0.0
        return (max(self.samples) - min(self.samples)) / self.steps_per_s


def uniform(rng: np.random.Generator, low: Any, high: Any, shape: tuple[int, ...], n: int) -> list[np.ndarray]:
    """``n`` uniform draws of ``shape`` within the (possibly scalar) bounds."""
    low, high = np.broadcast_to(low, shape), np.broadcast_to(high, shape)
    return [rng.uniform(low, high) for _ in range(n)]


# --- step loops over the standard APIs, random actions drawn up front -----------


def stepping(step: Callable[[int], None]) -> Callable[[int], None]:
    """A case's ``run``: ``run(n)`` calls ``step(i)`` for the next ``n`` values of a running count ``i``.

    ``step(i)`` takes pre-drawn action ``i % ACTION_POOL`` and resets when an episode ends.
    """
    state = {"i": 0}

    def run(n: int) -> None:
        start = state["i"]
        for i in range(start, start + n):
            step(i)
        state["i"] = start + n

    return run


def dm_env_runner(env: Any, seed: int) -> Callable[[int], None]:
    """A step loop over any dm_env environment with pre-drawn random actions (resets included)."""
    spec = env.action_spec()
    actions = uniform(np.random.default_rng(seed), spec.minimum, spec.maximum, spec.shape, ACTION_POOL)
    env.reset()

    def step(i: int) -> None:
        if env.step(actions[i % ACTION_POOL]).last():
            env.reset()

    return stepping(step)


def parallel_actions(env: Any, seed: int) -> list[dict[str, np.ndarray]]:
    """Pre-drawn random joint actions of a PettingZoo ParallelEnv."""
    rng = np.random.default_rng(seed)
    spaces = {a: env.action_space(a) for a in env.possible_agents}
    return [{a: uniform(rng, s.low, s.high, s.shape, 1)[0].astype(s.dtype) for a, s in spaces.items()} for _ in range(ACTION_POOL)]


def parallel_runner(env: Any, seed: int) -> Callable[[int], None]:
    """A step loop over a PettingZoo ParallelEnv with pre-drawn random actions (resets included)."""
    actions = parallel_actions(env, seed)
    env.reset(seed=seed)

    def step(i: int) -> None:
        env.step(actions[i % ACTION_POOL])
        if not env.agents:
            env.reset()

    return stepping(step)


def vector_actions(env: Any, seed: int) -> np.ndarray:
    """Pre-drawn random actions of a batched env: (ACTION_POOL, B, n, 2) within its single action space."""
    space = env.single_action_space
    rng = np.random.default_rng(seed)
    return rng.uniform(space.low, space.high, (ACTION_POOL, env.num_envs, *space.shape)).astype(space.dtype)


def vector_runner(env: Any, seed: int) -> Callable[[int], None]:
    """A step loop over a batched env (``weldcell.vector_env``) with pre-drawn random actions.

    The env resets each sub-env itself, on the step after its episode ended, so
    the loop only steps.
    """
    actions = vector_actions(env, seed)
    env.reset(seed=seed)
    return stepping(lambda i: env.step(actions[i % ACTION_POOL]))


def substeps_of(env: Any) -> int:
    """Physics substeps per control step of a dm_control Environment."""
    return max(1, round(env.control_timestep() / env.physics.timestep()))



# --- measuring ----------------------------------------------------------------


def calibrate(run: Callable[[int], None], target_s: float = 0.02) -> int:
    """A number of calls that takes about ``target_s``, so the clock is read rarely."""
    n = 1
    while True:
        start = clock()
        run(n)
        elapsed = clock() - start
        if elapsed >= target_s or n >= 1 << 20:
            return max(1, int(n * target_s / max(elapsed, 1e-9)))
        n *= 4


def measure_once(run: Callable[[int], None], seconds: float, batch: int) -> float:
    """Calls per second of ``run`` over about ``seconds`` of wall-clock time, ``batch`` calls between clock reads."""
    calls = 0
    start = clock()
    deadline = start + seconds
    while True:
        run(batch)
        calls += batch
        now = clock()
        if now >= deadline:
            return calls / (now - start)


def measure(
    cases: list[Case],
    seconds: float,
    rounds: int,
    progress: Callable[[str], None] | None = None,
) -> list[Result]:
    """Interleaved rounds over every case; the median of each case's rounds, in control steps/s."""
    batches = [calibrate(c.run) for c in cases]  # also warms caches and thread pools
    samples: list[list[float]] = [[] for _ in cases]
    for r in range(rounds):
        order = list(range(len(cases)))
        order = order[r % len(order) :] + order[: r % len(order)]  # rotate: no case always runs first
        for k in order:
            samples[k].append((cases[k].batch or 1) * measure_once(cases[k].run, seconds, batches[k]))
            if progress is not None:
                progress(f"round {r + 1}/{rounds}: {cases[k].name}: {samples[k][-1]:,.0f} steps/s")
    return [Result(c.name, c.kind, statistics.median(s), s, c.note, c.batch) for c, s in zip(cases, samples)]


def close_all(cases: list[Case]) -> None:
    """Close every case that holds something, in reverse order of creation."""
    for case in reversed(cases):
        if case.close is not None:
            case.close()


def machine_line() -> str:
    """CPU, core count and load average, so a table says how busy the machine was."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "n/a"
    return f"{cpu}, {os.cpu_count()} cores, load average {load} (1, 5, 15 min)"


def versions_line(packages: tuple[str, ...] = ("mujoco", "dm-control", "numpy", "torch", "mpe2", "vmas")) -> str:
    """The installed versions of the packages a table depends on (read from their metadata, nothing imported)."""
    import importlib.metadata

    def version(name: str) -> str:
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            return "not installed"

    return ", ".join(f"{name} {version(name)}" for name in packages)


def text_table(headers: tuple[str, ...], rows: list[tuple[str, ...]], markdown: bool = False) -> str:
    """Rows under headers: aligned plain text (first column left, the rest right), or Markdown."""
    if markdown:
        lines = ["| " + " | ".join(headers) + " |", "|" + "|".join(["---"] + ["---:"] * (len(headers) - 1)) + "|"]
        lines += ["| " + " | ".join(row) + " |" for row in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(row[i]) for row in rows)) if rows else len(h) for i, h in enumerate(headers)]
    fmt = "  ".join(f"{{:<{w}}}" if i == 0 else f"{{:>{w}}}" for i, w in enumerate(widths))
    lines = [fmt.format(*headers), "  ".join("-" * w for w in widths)]
    lines += [fmt.format(*row) for row in rows]
    return "\n".join(lines)
