"""Where a training run's time goes: wall-clock seconds per stage (env step, render, encode, plan,
curiosity, policy updates, ...), exclusive of the stages nested inside, so that the stages of an
epoch add up to its wall-clock.

The harness gives a run one :class:`StageTimer` (``Method.timer``); the episode loop and the
methods wrap their work in ``with timer.stage(name):``. The harness turns each epoch's seconds
into milliseconds per env step (``time/<stage>_ms`` in ``metrics.jsonl`` and TensorBoard);
whatever no stage claims is ``other``. Time measured elsewhere (the env's render, counted by the
env itself) is moved out of the stage that contained it with :meth:`StageTimer.move`.
"""

from __future__ import annotations

import contextlib
import time
from collections import defaultdict


class StageTimer:
    def __init__(self, clock=time.perf_counter):
        self._clock = clock
        self._seconds: dict[str, float] = defaultdict(float)
        self._open: list[list] = []  # [name, started, seconds claimed by stages nested inside]
        self._absorbing = 0  # open stages that keep what runs inside them as their own

    @contextlib.contextmanager
    def stage(self, name: str, absorb: bool = False):
        """Time the block as ``name``. With ``absorb`` the stages nested inside count as this one
        (an evaluation's env steps are evaluation, not training's env steps)."""
        if self._absorbing:
            yield
            return
        entry = [name, self._clock(), 0.0]
        self._open.append(entry)
        self._absorbing += absorb
        try:
            yield
        finally:
            self._absorbing -= absorb
            self._open.pop()
            elapsed = self._clock() - entry[1]
            self._seconds[name] += elapsed - entry[2]
            if self._open:
                self._open[-1][2] += elapsed

    def move(self, source: str, target: str, seconds: float) -> None:
        """Count ``seconds`` already timed as ``source`` as ``target`` instead (e.g. the env's render,
        measured by the env, out of ``env_step``); nothing inside an absorbing stage."""
        if self._absorbing or seconds <= 0:
            return
        self._seconds[source] -= seconds
        self._seconds[target] += seconds

    def take(self) -> dict[str, float]:
        """The seconds per stage since the last ``take``, and start again from zero."""
        seconds, self._seconds = dict(self._seconds), defaultdict(float)
        return seconds


def ms_per_step(seconds: dict[str, float], wall_s: float, env_steps: int) -> dict[str, float]:
    """``time/<stage>_ms``: each stage's milliseconds per env step, ``time/other_ms`` for the rest of
    ``wall_s`` and ``time/total_ms`` for all of it."""
    scale = 1000.0 / max(env_steps, 1)
    row = {f"time/{name}_ms": s * scale for name, s in sorted(seconds.items())}
    row["time/other_ms"] = max(wall_s - sum(seconds.values()), 0.0) * scale
    row["time/total_ms"] = wall_s * scale
    return row


def run_breakdown(rows: list[dict]) -> dict[str, float]:
    """A run's milliseconds per env step by stage, over its epochs' rows (``metrics.jsonl``),
    weighted by each epoch's env steps; a resumed run's rows all count."""
    steps_before, total_steps, weighted = 0, 0, defaultdict(float)
    for row in rows:
        steps = row.get("env_steps", 0) - steps_before
        steps_before = row.get("env_steps", steps_before)
        if steps <= 0 or "time/total_ms" not in row:
            continue
        total_steps += steps
        for key, value in row.items():
            if key.startswith("time/"):
                weighted[key[len("time/"):-len("_ms")]] += value * steps
    return {name: value / total_steps for name, value in weighted.items()} if total_steps else {}


def format_breakdown(breakdown: dict[str, float]) -> str:
    """``TOTAL ms per env step: policy_update MS, env_step MS, ...`` (largest first)."""
    stages = sorted(((k, v) for k, v in breakdown.items() if k != "total"), key=lambda kv: -kv[1])
    parts = ", ".join(f"{name} {ms:.1f}" for name, ms in stages)
    return f"{breakdown.get('total', 0.0):.1f} ms per env step: {parts}"
