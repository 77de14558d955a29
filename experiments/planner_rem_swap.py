"""Does REPlan's planner get a usable reachability from its REM, and do its subgoals help the policy?

A REPlan run on the true state plans its subgoals over seen states of *other* episodes, but REM
(``replan/rem.py``) learns only from pairs of states of one trajectory. This script reloads a
trained run and, with its policy unchanged, plays the run's evaluation (its 30 fixed goals, the
same seeded acting as ``harness.train.evaluate``) with:

* ``run-rem``: the run's own REM, as in training;
* ``fresh-cross-S``: a fresh REM trained on the run's newest stored episodes, with a share S of its
  negatives two states of two different episodes (``rem.cross_episode_negatives``; S = 0 is the
  run's own time-based labels, retrained);
* ``no-subgoals``: no subgoals at evaluation (N = 0): the policy pursues the task's goal from the
  first step.

Per variant it reports the success and mean final distance, and, over random pairs of the planner's
pool (states of different episodes): the share REM calls reachable, the median |logit| and the
Spearman correlation between the logit and the puck's distance between the two states (how much
REM's ranking follows the object); and per first plan the distance its first subgoal moves the
object and whether that subgoal's object lies nearer the goal than the start's.

Measured answer (PyBullet ``push``, seed 0, 200k env steps: the one-subgoal run, a three-subgoal
run with REM on pairs of one trajectory and one with half its negatives across episodes;
``results/planner_rem_swap_push.csv``): a REM trained on pairs of one trajectory calls 95 % of the
pool's pairs reachable in the one-subgoal run, with logits in the hundreds, so every plan scores
about the same; the same policies planned by a REM with half its negatives across episodes reach
43 % and 40 % of the goals instead of 10 % and 10 %. Without subgoals each policy does better
still (30 %, 57 %, 50 %): on ``push`` the plans stop costing the policy, they do not help it.

    OMP_NUM_THREADS=1 .venv/bin/python experiments/planner_rem_swap.py RUN [RUN ...] --cross 0 0.5 --csv OUT.csv

RUN: a REPlan-on-state run folder with its checkpoint (read only: nothing in it is written).
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch
from plan_routes import PlanRecorder, load_replan_on_state, metres, report  # the script beside this one
from scipy.stats import spearmanr

from harness.run_folder import RunFolder
from harness.train import evaluate, make_envs, stored_latents
from replan.rem import REM
from rlcore.true_state import ROBOT_DIMS

FIELDS = ["run", "env_steps", "n_subgoals", "variant", "success", "final_distance_m", "pool_pairs_reachable",
          "pool_pairs_median_abs_logit", "spearman_logit_object_distance", "first_subgoal_object_move_m",
          "first_subgoal_nearer_goal"]
EPISODES = 200  # the newest stored episodes a fresh REM trains on
PAIRS = 2_000  # random pool pairs REM is described on


def train_rem(method, scene, config, trajectories: np.ndarray, cross: float, steps: int, seed: int) -> REM:
    """A fresh REM of the run's shape, ``steps`` of its training steps on pairs of ``trajectories``."""
    torch.manual_seed(seed)
    rem = REM(method.latent_dim, scene.horizon, dataclasses.replace(config.rem, cross_episode_negatives=cross),
              segment=method.segment)
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        rem.train_step(trajectories, rng)
    return rem


@torch.no_grad()
def describe_rem(method, rem: REM, seed: int) -> dict:
    """REM on random pairs of the planner's pool: share reachable, median |logit|, and the Spearman
    correlation of the logit with the goal object's distance between the two states."""
    rng = np.random.default_rng(seed)
    i, j = rng.integers(0, len(method.pool), size=(2, PAIRS))
    logits = rem.net(torch.as_tensor(method.pool[i]), torch.as_tensor(method.pool[j])).numpy()
    xy = metres(method, method.pool)[:, ROBOT_DIMS: ROBOT_DIMS + 2]
    distance = np.linalg.norm(xy[i] - xy[j], axis=1)
    return {"pool_pairs_reachable": float(np.mean(logits > 0)),
            "pool_pairs_median_abs_logit": float(np.median(np.abs(logits))),
            "spearman_logit_object_distance": float(spearmanr(logits, distance)[0])}


def play(method, config, scene) -> tuple[dict, list]:
    """The run's evaluation with the method as it stands, and each episode's first plan with its
    goal latent: (start latent, plan, goal) per episode (one environment: N plans an episode)."""
    recorder, goals, start_episodes = PlanRecorder(method), [], method.start_episodes

    def recording_start(z, z_goal, explore):
        goals.append(np.array(z_goal[0]))
        return start_episodes(z, z_goal, explore)

    method.start_episodes = recording_start
    envs = make_envs(dataclasses.replace(config, num_envs=1), scene)
    try:
        result = evaluate(envs, method, dataclasses.replace(config, num_envs=1), scene.horizon)
    finally:
        envs.close()
        del method.start_episodes, method.subgoal_plan  # the instance's wrappers: back to the class's methods
    if not method.n_subgoals:
        return result, []
    first = recorder.plans[:: method.n_subgoals]
    return result, [(z, plan, goal) for (z, plan), goal in zip(first, goals, strict=True)]


def plan_progress(method, plans) -> dict:
    """How far each first plan's first subgoal moves the goal object, and the share of first
    subgoals whose object lies nearer the goal's than the start's does."""
    if not plans:
        return {"first_subgoal_object_move_m": "", "first_subgoal_nearer_goal": ""}
    xy = lambda z: metres(method, z[None])[0, ROBOT_DIMS: ROBOT_DIMS + 2]  # noqa: E731
    moves, nearer = [], []
    for z, plan, goal in plans:
        start, subgoal, target = xy(z), xy(plan[0]), xy(goal)
        moves.append(np.linalg.norm(subgoal - start))
        nearer.append(np.linalg.norm(target - subgoal) < np.linalg.norm(target - start))
    return {"first_subgoal_object_move_m": float(np.mean(moves)), "first_subgoal_nearer_goal": float(np.mean(nearer))}


def swap(run: str, cross_shares: list[float], steps: int) -> tuple[list[dict], dict]:
    """One row per variant of ``run``'s evaluation (the module docstring), and a summary line."""
    config, scene, method = load_replan_on_state(run)
    env_steps = RunFolder(run).load_checkpoint()["state"]["env_steps"]
    trajectories = stored_latents(run, config, scene, method)[-EPISODES:]
    head = {"run": run, "env_steps": env_steps}
    rems = [("run-rem", method.rem)] + [(f"fresh-cross-{share:g}",
                                     train_rem(method, scene, config, trajectories, share, steps, config.seed))
                                    for share in cross_shares]
    rows = []
    for name, rem in rems:
        method.rem = rem
        result, plans = play(method, config, scene)
        rows.append({**head, "n_subgoals": method.n_subgoals, "variant": name, "success": result["success_rate"],
                     "final_distance_m": result["final_distance"], **describe_rem(method, rem, config.seed),
                     **plan_progress(method, plans)})
    method.n_subgoals = 0
    result, _ = play(method, config, scene)
    rows.append({**head, "n_subgoals": 0, "variant": "no-subgoals", "success": result["success_rate"],
                 "final_distance_m": result["final_distance"]})
    return rows, {**head, **{row["variant"]: row["success"] for row in rows}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--cross", type=float, nargs="+", default=[0.0, 0.5],
                        help="the shares of cross-episode negatives of the fresh REMs")
    parser.add_argument("--steps", type=int, default=3000, help="each fresh REM's training steps")
    parser.add_argument("--csv")
    args = parser.parse_args()
    torch.set_num_threads(1)
    report(args.runs, lambda run: swap(run, args.cross, args.steps), args.csv, FIELDS)


if __name__ == "__main__":
    main()
