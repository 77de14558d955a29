"""Helpers for the learning-method tests: synthetic images, a fake vector env, and the smoke run.

``smoke_run`` is what every ``--method`` passes end to end: the CLI trains it under the ``smoke``
budget on ``push`` in one simulator and evaluates it. It checks what every method's run promises
(the evaluation's goal seeds, start distances and ranges, two epochs of metrics, the method named
in the printed table) and returns the run folder's files for the method's own checks.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import yaml

from cli.main import main
from harness.config import BUDGETS
from harness.train import evaluation_seeds
from rlcore.method import EnvSpec
from sims.goal_env import start_distances
from sims.tasks import load_task

SPEC = EnvSpec(image_size=64, action_dim=4, horizon=12, n_objects=1)


def squares(n: int, seed: int, size: int = 64) -> np.ndarray:
    """Grey images, each with a red 16 px square somewhere: a scene with one moving thing."""
    rng = np.random.default_rng(seed)
    images = np.full((n, size, size, 3), 200, dtype=np.uint8)
    for i, (x, y) in enumerate(rng.integers(0, size - 16, size=(n, 2))):
        images[i, y: y + 16, x: x + 16] = (255, 0, 0)
    return images


class FakeEnvs:
    """The vector-env surface ``run_episodes`` uses: images that change every step, one goal image
    (the goal observation of an image env), a puck that never moves (the achieved goal), and the
    GoalEnv's info (success and object-goal distance) from ``reset`` and ``step``, and its render
    time counter (nothing rendered)."""

    def __init__(self, n: int, horizon: int):
        self.n, self.horizon, self.t = n, horizon, 0
        self.frames = squares(horizon + 1, seed=2)

    def _obs(self):
        return {"observation": np.repeat(self.frames[self.t][None], self.n, axis=0),
                "achieved_goal": np.zeros((self.n, 2), np.float32)}

    def _info(self):
        return {"is_success": np.zeros(self.n, bool), "object_goal_distance": np.full(self.n, 0.1)}

    def reset(self, seed, options=None):
        self.t = 0
        return self._obs(), self._info()

    def get_attr(self, name):
        assert name in ("goal_image", "goal_observation", "render_seconds")
        return [0.0] * self.n if name == "render_seconds" else [squares(1, seed=3)[0]] * self.n

    def step(self, action):
        self.t += 1
        return self._obs(), np.zeros(self.n), np.zeros(self.n, bool), np.zeros(self.n, bool), self._info()


@dataclass
class SmokeRun:
    out: Path
    result: dict  # eval.json
    rows: list[dict]  # metrics.jsonl
    config: dict  # config.yaml
    scores: dict  # diagnose.json


def smoke_run(tmp_path: Path, method: str, sim: str, capsys) -> SmokeRun:
    """Train and evaluate ``method`` on ``push`` under the smoke budget through the CLI."""
    out = tmp_path / "run"
    assert main(["--task", "push", "--sim", sim, "--budget", "smoke", "--method", method, "--out", str(out),
                 "--no-progress"]) == 0
    result = json.loads((out / "eval.json").read_text())
    goals = BUDGETS["smoke"].eval_goals
    assert result["method"] == method and result["goals"] == goals
    assert result["seeds"] == evaluation_seeds(0, goals)  # the same goals for every method
    assert 0.0 <= result["success_rate"] <= 1.0 and result["final_distance"] > 0
    assert result["start_distances"] == pytest.approx(start_distances(load_task("push"), result["seeds"]), abs=1e-6)
    assert method in capsys.readouterr().out
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2]
    return SmokeRun(out=out, result=result, rows=rows, config=yaml.safe_load((out / "config.yaml").read_text()),
                    scores=json.loads((out / "diagnose.json").read_text()))
