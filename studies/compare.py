"""Methods compared on the same goals (``replan-bench compare``): one run per (method, seed), then
a table (Markdown + CSV) and learning curves with confidence bands, like the paper's Fig. 2.

Every (method, seed) run lives in ``OUT/<method>-s<seed>`` and uses the seed's fixed evaluation
goal set (``harness.train.evaluation_seeds``), so methods differ only in what they learned. A run
whose ``eval.json`` exists is finished and not rerun; a run folder without it is resumed from
its last checkpoint. Beside each final distance the table puts the goals' start distance (what a
policy that never moves the object ends with: recorded at the evaluation's resets, or for older
runs found from the goal seeds without a simulator, ``sims.goal_env.start_distances``) and how
many goals ended at least ``CLOSER_M`` closer than they started. Runs go one after another
here; ``replan-bench sweep`` (``studies/sweep.py``) spreads a grid over processes or a Ray cluster.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from harness.run_folder import EVAL, METRICS, PROVENANCE
from rlcore.atomic import write_text
from sims.scene import file_sha256
from studies.figures import comparison_curves
from studies.tables import csv_table, markdown_table

TABLE_MD, TABLE_CSV, CURVES = "comparison.md", "comparison.csv", "learning_curves.png"
CLOSER_M = 0.01  # a goal counts as "closer" when its final distance is this much below its start distance


def run_folder(out: str | Path, method: str, seed: int) -> Path:
    return Path(out) / f"{method}-s{seed}"


def run_all(out, methods, seeds, task: str, sim: str, budget: str, num_envs: int = 1, overrides=None,
            progress: bool = True, log=print) -> None:
    """Train every (method, seed) not yet finished; resume the interrupted ones."""
    from harness.config import build_config
    from harness.train import train

    for method in methods:
        for seed in seeds:
            folder = run_folder(out, method, seed)
            if (folder / EVAL).is_file():
                log(f"[compare] {method} seed {seed}: finished, not rerun ({folder})")
                continue
            resume = folder.exists() and (folder / "config.yaml").is_file()
            log(f"[compare] {method} seed {seed}: {'resuming' if resume else 'training'} in {folder}")
            config = build_config(method, task, sim, seed, budget, num_envs, overrides)
            train(config, str(folder), resume=resume, progress=progress)


def goal_start_distances(result: dict, folder: Path) -> np.ndarray | None:
    """The start distance of each goal of the ``eval.json`` of run ``folder``.

    Runs record it at each evaluation episode's reset. For older runs it is found from the goal
    seeds without a simulator, which needs the task file the run used: one whose hash differs from
    the run's ``provenance.json`` is refused. None for older runs' end-effector goals (their start
    needs the robot)."""
    from sims.goal_env import start_distances
    from sims.tasks import load_task, resolve_task

    if "start_distances" in result:
        return np.array(result["start_distances"])
    path = resolve_task(result["task"])
    scene = load_task(path)
    if scene.goal.target == "ee":
        return None
    record = Path(folder) / PROVENANCE
    if record.is_file():
        used = json.loads(record.read_text())["task_file_sha256"]
        if file_sha256(path) != used:
            from harness.train import RunError

            raise RunError(f"{path} changed since the run in {folder} used it (its provenance.json has sha256 "
                           f"{used[:12]}...), so its goals' start distances cannot be found again: restore the file "
                           f"the run used, or evaluate the run again")
    return np.array(start_distances(scene, result["seeds"]))


def summary(out, methods, seeds) -> list[dict]:
    """Per method, over seeds: success rate, final and start distance (mean, std), the goals that
    ended ``CLOSER_M`` closer than they started, env steps, wall-clock."""
    rows = []
    for method in methods:
        results = [json.loads((run_folder(out, method, s) / EVAL).read_text()) for s in seeds]
        success = np.array([r["success_rate"] for r in results])
        distance = np.array([r["final_distance"] for r in results])
        starts = [goal_start_distances(r, run_folder(out, method, seed)) for r, seed in zip(results, seeds)]
        if all(s is not None for s in starts):
            start = np.array([s.mean() for s in starts])
            closer = sum(int(np.sum(np.array(r["final_distances"]) <= s - CLOSER_M)) for r, s in zip(results, starts))
        else:  # end-effector goals
            start, closer = np.full(len(results), np.nan), None
        rows.append({
            "method": method, "seeds": len(results),
            "success_mean": float(success.mean()), "success_std": float(success.std()),
            "final_distance_mean": float(distance.mean()), "final_distance_std": float(distance.std()),
            "start_distance_mean": float(start.mean()), "start_distance_std": float(start.std()),
            "goals_closer": closer, "goals": sum(r["goals"] for r in results),
            "env_steps": int(np.mean([r["env_steps"] for r in results])),
            "wall_min": float(np.mean([r["wall_s"] for r in results]) / 60),
        })
    return rows


RESULT_HEADER = ["success (mean +- std)", "final distance (m)", "start distance (m)",
                 f"goals ended >= {100 * CLOSER_M:.0f} cm closer", "env steps", "wall-clock per run (min)"]


def result_cells(row: dict) -> list[str]:
    """A summary row's ``RESULT_HEADER`` cells; the spread (+- one standard deviation
    over seeds) only where there are two seeds or more; "-" where end-effector goals have no start
    distance."""
    def spread(mean: float, std: float, fmt: str) -> str:
        return f"{mean:{fmt}}" if row["seeds"] < 2 else f"{mean:{fmt}} +- {std:{fmt}}"
    success = spread(100 * row["success_mean"], 100 * row["success_std"], ".1f")
    distance = spread(row["final_distance_mean"], row["final_distance_std"], ".3f")
    if row["goals_closer"] is None:
        start, closer = "-", "-"
    else:
        start = spread(row["start_distance_mean"], row["start_distance_std"], ".3f")
        closer = f"{row['goals_closer']} / {row['goals']}"
    return [f"{success} %", distance, start, closer, f"{row['env_steps']:,}", f"{row['wall_min']:.0f}"]


def markdown(rows: list[dict]) -> str:
    return markdown_table(["method", "seeds", *RESULT_HEADER], [[r["method"], r["seeds"], *result_cells(r)] for r in rows])


def csv_text(rows: list[dict]) -> str:
    """The summary rows as CSV, one column per key (the raw numbers, not the formatted cells)."""
    return csv_table(list(rows[0]), [list(r.values()) for r in rows])


def curves(out, methods, seeds) -> dict[str, dict[str, np.ndarray]]:
    """Per method, at the evaluated epochs: ``steps`` (env steps), ``success`` and ``final_distance``
    (each (seeds, evaluations): the success rate and mean final object-goal distance on the goal set)."""
    result = {}
    for method in methods:
        per_seed = []
        for seed in seeds:
            rows = [json.loads(line) for line in (run_folder(out, method, seed) / METRICS).read_text().splitlines()
                    if line.strip()]
            per_seed.append([(r["env_steps"], r["eval/success_rate"], r["eval/final_distance"])
                             for r in rows if "eval/success_rate" in r])
        n = min(len(s) for s in per_seed)
        result[method] = {
            "steps": np.array([row[0] for row in per_seed[0][:n]]),
            "success": np.array([[row[1] for row in s[:n]] for s in per_seed]),
            "final_distance": np.array([[row[2] for row in s[:n]] for s in per_seed]),
        }
    return result


def write_comparison(out, methods, seeds, title: str) -> str:
    """comparison.md / .csv and learning_curves.png in ``out``; returns the Markdown table."""
    rows = summary(out, methods, seeds)
    table = markdown(rows)
    write_text(Path(out) / TABLE_MD, table + "\n")
    write_text(Path(out) / TABLE_CSV, csv_text(rows))
    known = [r["start_distance_mean"] for r in rows if r["goals_closer"] is not None]
    comparison_curves(curves(out, methods, seeds), Path(out) / CURVES, title, start_distance=known[0] if known else None)
    return table
