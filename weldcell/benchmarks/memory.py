"""``weldcell bench memory``: resident memory of a long batched run, to show it stays flat.

Steps ``weldcell.vector_env`` with random actions for a number of control
steps in total (B per batch step; 1M at B=256 by default) and reads the
process's resident set size (RSS) at the start, at evenly spaced points and
at the end. The start is read after the env is built, reset and stepped
through one episode, so that allocations made once (caches, buffers, the
first episode's arrays) are not counted as growth.
"""

from __future__ import annotations

import os
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from weldcell.benchmarks.common import vector_runner
from weldcell.errors import OptionError

WARMUP_BATCH_STEPS = 201
"""Batch steps before the start reading: one whole 200-step episode of every sub-env and its autoreset."""


def rss_bytes() -> int:
    """The process's resident set size now, from /proc/self/statm (Linux); elsewhere its peak so far."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError, IndexError):
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
        return peak if os.uname().sysname == "Darwin" else peak * 1024  # bytes on macOS, KiB on Linux


@dataclass
class MemoryReport:
    """RSS readings over a long batched run."""

    num_envs: int
    control_steps: int
    """Control steps stepped after the start reading, in total over the batch."""
    seconds: float
    """Wall time of those steps."""
    readings: list[tuple[int, int]] = field(default_factory=list)
    """(control steps done, RSS in bytes), the first at 0 (the start), the last at the end."""

    @property
    def growth_bytes(self) -> int:
        return self.readings[-1][1] - self.readings[0][1]


def memory_check(
    scene: str = "paper",
    num_envs: int = 256,
    control_steps: int = 1_000_000,
    seed: int = 0,
    readings: int = 10,
    progress: Callable[[str], None] | None = None,
) -> MemoryReport:
    """Step B sub-envs for ``control_steps`` control steps in total; RSS at the start, ``readings`` times, and the end."""
    import weldcell

    if num_envs < 1:
        raise OptionError(f"--num-envs {num_envs}: use at least one sub-env")
    if control_steps < num_envs:
        raise OptionError(f"--steps {control_steps}: step at least one batch step ({num_envs} control steps)")
    if readings < 1:
        raise OptionError(f"--readings {readings}: take at least one reading")
    env = weldcell.vector_env(scene=scene, num_envs=num_envs, seed=seed)
    try:
        run = vector_runner(env, seed)
        run(WARMUP_BATCH_STEPS)
        batch_steps = -(-control_steps // num_envs)  # at least control_steps in total
        report = MemoryReport(num_envs, batch_steps * num_envs, 0.0, [(0, rss_bytes())])
        marks = sorted({max(1, round(batch_steps * k / readings)) for k in range(1, readings + 1)})
        done, start = 0, time.perf_counter()
        for mark in marks:
            run(mark - done)
            done = mark
            report.readings.append((done * num_envs, rss_bytes()))
            if progress is not None:
                progress(f"{done * num_envs:,} control steps: RSS {report.readings[-1][1] / 2**20:,.1f} MiB")
        report.seconds = time.perf_counter() - start
    finally:
        env.close()
    return report


def format_memory(report: MemoryReport) -> str:
    """Start and end RSS, the growth, and every reading."""
    mib = 2**20
    start, end = report.readings[0][1], report.readings[-1][1]
    lines = [
        f"B={report.num_envs}: {report.control_steps:,} control steps in {report.seconds:.1f} s "
        f"({report.control_steps / max(report.seconds, 1e-9):,.0f} steps/s)",
        f"RSS at the start {start / mib:,.1f} MiB, at the end {end / mib:,.1f} MiB, "
        f"growth {report.growth_bytes / mib:+,.1f} MiB ({100 * report.growth_bytes / max(start, 1):+.1f}%)",
        f"{'control steps':>14} {'RSS MiB':>9}",
    ]
    lines += [f"{steps:>14,} {rss / mib:9.1f}" for steps, rss in report.readings]
    return "\n".join(lines)
