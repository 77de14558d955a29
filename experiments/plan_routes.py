"""Where do REPlan's plans send the object on the evaluation goals, and does its policy take it there?

A REPlan run on the true state (``--method replan --representation state``) that reaches no goal
can fail in three places: the plans (subgoals that do not lead around the obstacle), REM (hops it
calls reachable that the policy does not reach) or the policy (subgoals it does not reach). This
script reloads a trained run and plays its evaluation: the same 30 fixed goals with the same
seeded acting as the run's own evaluations (``harness.train.evaluate``), recording every plan the
planner makes and where the goal object and the end effector are at the end of every segment.
Per plan it reports, in metres:

* the object's route: the start, each subgoal's object position and the goal; ``route_clear``
  says whether every leg of that route keeps the object (its footprint radius) off every
  obstacle, i.e. whether the plan goes around the walls;
* REM's reachability of each hop of the chain (Eq. 8's R), and its product;
* for the subgoal the policy pursues next: whether the object ended its segment within the task's
  success radius of the subgoal's object position (``object_reached``), the end effector within
  the same radius of the subgoal's (``ee_reached``), and REM's R of that hop from where the segment
  started.

With ``--oracle-hop M`` the same first plans are also made by the same CEM over the same pool of seen
states, with REM replaced by an oracle that knows the walls: a hop is reachable (R = 1, else 0)
when the object moves at most M metres along a straight leg clear of every obstacle. If the oracle
finds clear routes where REM does not, REM's estimate is what keeps the plans in the U; if neither
does, the seen states hold no route (the exploration). ``--oracle-pool replay`` projects the
oracle's plans onto every state of the replay buffer instead of the planner's pool.

One CSV row per plan (``--csv``), and a summary per run on stdout: the share of first plans whose
route is clear, REM's mean R of their last hop (the last subgoal to the goal), the share of subgoal segments the object (the arm) reached, REM's mean R of the hops
that were reached and of those that were not, the evaluation's success, and how many states of
the planner's pool and of the replay buffer have the object outside the obstacles' bounding box
(grown by the object's radius; on ``pusher_1``: pushed out of the U).

Measured answer (PyBullet ``pusher_1``, the REPlan-on-state ``long`` run of seed 0 at 308,400 env
steps; ``results/plan_routes_pusher1.csv`` and ``_summary.jsonl``): REM, not the planner or the
policy. No first plan of the 30 routes the puck around the U: each ends with a hop from a puck
inside the U (the last subgoal's puck at y 0.02 m on average) straight through the closed wall to
the goal, and REM scores that hop R = 1.00 on average: it has never seen the puck behind the wall
and calls it reachable from anywhere. The policy brings the puck within 3 cm of its subgoal's
position in 48 % of the segments, mostly first subgoals that leave it where it is (1.4 cm away on
average); of the second and third, 7 and 14 cm pushes on average, it reaches 26 % and 11 %
(counting those more than 3 cm away). The oracle that knows the walls finds no complete route
either, on the planner's pool or on the whole replay buffer: of 309,942 stored states 2,603 (0.8 %)
have the puck outside the U, too few for CEM to chain; so the exploration is the other half.

    OMP_NUM_THREADS=1 .venv/bin/python experiments/plan_routes.py RUN [RUN ...] --csv OUT.csv [--oracle-hop 0.3 [--oracle-pool replay]]

RUN: a REPlan-on-state run folder with its checkpoint; a run being trained can be read (nothing in
the folder is written).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import sys

import numpy as np

from harness.run_folder import RunFolder
from harness.train import EVAL_SEED_BASE, evaluation_seeds, load_trained, make_envs, stored_latents
from replan.agent import PROJECTION_SAMPLE
from replan.planner import CEMPlanner, nearest
from rlcore.rollouts import run_episodes
from rlcore.true_state import ROBOT_DIMS, TrueStateLatent

FIELDS = ["run", "env_steps", "goal", "t", "subgoals_left", "route_clear", "route_m", "chain_R", "hop_R",
          "next_object_target_m", "object_at_segment_end_m", "object_reached", "ee_reached", "next_hop_R",
          "episode_success", "final_distance_m"]
SAMPLES_PER_METRE = 500  # points tested per metre of a route leg for contact with an obstacle


def load_replan_on_state(run: str):
    """``load_trained(run)`` for a REPlan-on-state run folder; any other run exits with a message."""
    config, scene, method = load_trained(run)
    if config.representation != "state" or not isinstance(getattr(method, "true_state", None), TrueStateLatent) \
            or not hasattr(method, "rem"):
        raise SystemExit(f"{run}: give a REPlan run on the true state (--method replan --representation state)")
    return config, scene, method


def metres(method, latents: np.ndarray) -> np.ndarray:
    """The state coordinates (end effector xyz, finger, each object's xyz) of REPlan-on-state latents."""
    return method.true_state.decode(latents, method.latent_scale)


def leg_clear(a: np.ndarray, b: np.ndarray, obstacles, radius: float) -> bool:
    """Does the object's footprint (``radius``) stay off every obstacle on the straight leg a -> b?"""
    n = max(2, int(np.linalg.norm(b - a) * SAMPLES_PER_METRE) + 1)
    points = a + (b - a) * np.linspace(0.0, 1.0, n)[:, None]
    return not any(o.contains_xy(float(x), float(y), radius) for x, y in points for o in obstacles)


def legs_blocked(a: np.ndarray, b: np.ndarray, obstacles, radius: float) -> np.ndarray:
    """For (B, 2) leg starts and ends: does each leg pass within ``radius`` of an obstacle? Every
    obstacle is taken as the axis-aligned box of its footprint grown by ``radius`` (the slab test)."""
    blocked = np.zeros(len(a), dtype=bool)
    d = b - a
    for o in obstacles:
        if o.shape != "box" or tuple(o.pose.q) != (1.0, 0.0, 0.0, 0.0):
            raise SystemExit(f"--oracle-hop handles axis-aligned box obstacles only; {o.name!r} is not one")
        centre, half = np.asarray(o.pose.p[:2]), np.asarray(o.half_size[:2]) + radius
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (centre - half - a) / d, (centre + half - a) / d
        inside = (a >= centre - half) & (a <= centre + half)  # where a leg does not move along an axis
        low = np.where(d == 0, np.where(inside, -np.inf, np.inf), np.minimum(t1, t2))
        high = np.where(d == 0, np.where(inside, np.inf, -np.inf), np.maximum(t1, t2))
        enter, leave = low.max(axis=1), high.min(axis=1)
        blocked |= (enter <= leave) & (leave >= 0) & (enter <= 1)
    return blocked


def oracle_reachability(method, scene, radius: float, max_hop: float):
    """R = 1 where the object's straight leg moves at most ``max_hop`` metres and clears the
    obstacles, else 0: a metric that knows the walls, for REPlan-on-state latents."""
    column = ROBOT_DIMS

    def reachability(z_from: np.ndarray, z_to: np.ndarray) -> np.ndarray:
        a, b = metres(method, z_from)[:, column: column + 2], metres(method, z_to)[:, column: column + 2]
        ok = (np.linalg.norm(b - a, axis=1) <= max_hop) & ~legs_blocked(a, b, scene.obstacles, radius)
        return ok.astype(np.float32)

    return reachability


class PlanRecorder:
    """Wraps a method's ``subgoal_plan`` (an instance attribute, the package unchanged) to keep each plan."""

    def __init__(self, method):
        self.plan = method.subgoal_plan
        self.plans: list[tuple[np.ndarray, np.ndarray]] = []
        method.subgoal_plan = self

    def __call__(self, i: int, z: np.ndarray, remaining: int) -> np.ndarray:
        plan = self.plan(i, z, remaining)
        self.plans.append((np.array(z), np.array(plan)))
        return plan


def routes(run: str, oracle_hop: float | None, oracle_pool: str = "planner") -> tuple[list[dict], dict]:
    config, scene, method = load_replan_on_state(run)
    env_steps = RunFolder(run).load_checkpoint()["state"]["env_steps"]
    obj = scene.movable_objects[0]
    radius, success_radius = obj.footprint_radius, scene.goal.success_radius
    column = ROBOT_DIMS  # the first goal object's x; its y follows
    envs = make_envs(dataclasses.replace(config, num_envs=1), scene)
    recorder = PlanRecorder(method)
    rows, reached, arm_reached, reached_r, missed_r, successes = [], [], [], [], [], []
    clear_first, final_hop_first = [], []
    rng = np.random.default_rng(EVAL_SEED_BASE + config.seed)
    oracle_clear, oracle_complete = [], []
    if oracle_hop is not None:
        pool = method.pool if oracle_pool == "planner" else stored_latents(run, config, scene, method).reshape(-1, method.latent_dim)
        oracle = CEMPlanner(oracle_reachability(method, scene, radius, oracle_hop), method.latent_dim,
                            config.planner, seed=config.seed,
                            project=lambda z: nearest(z, pool[rng.integers(0, len(pool), PROJECTION_SAMPLE)]))
    try:
        with method.seeded_acting(EVAL_SEED_BASE + config.seed):
            for goal_index, seed in enumerate(evaluation_seeds(config.seed, config.budget.eval_goals)):
                recorder.plans.clear()
                ep = run_episodes(envs, method, [seed], scene.horizon, explore=False, random_actions=False,
                                  random_action_p=0.0, rng=rng)
                trajectory = metres(method, ep.latents[0])
                z_goal = ep.goals[0, -1, : method.latent_dim]  # the last segment pursues the task's goal
                goal_xy = metres(method, z_goal)[column: column + 2]
                for k, (z, plan) in enumerate(recorder.plans):
                    t = k * method.segment
                    start = metres(method, z)
                    subgoals = metres(method, plan)
                    route = [start[column: column + 2], *subgoals[:, column: column + 2], goal_xy]
                    clear = all(leg_clear(a, b, scene.obstacles, radius) for a, b in zip(route, route[1:]))
                    chain = np.concatenate([z[None], plan, z_goal[None]])
                    hop_r = method.rem.reachability(chain[:-1], chain[1:])
                    end = trajectory[min(t + method.segment, scene.horizon)]
                    target = subgoals[0]
                    object_ok = np.linalg.norm(end[column: column + 2] - target[column: column + 2]) <= success_radius
                    ee_ok = np.linalg.norm(end[:2] - target[:2]) <= success_radius
                    reached.append(object_ok)
                    arm_reached.append(ee_ok)
                    (reached_r if object_ok else missed_r).append(float(hop_r[0]))
                    if k == 0:
                        clear_first.append(clear)
                        final_hop_first.append(float(hop_r[-1]))
                    if k == 0 and oracle_hop is not None:
                        oracle.reset()
                        oracle_plan = oracle.plan(z, z_goal, len(plan))
                        oracle_route = [start[column: column + 2], *metres(method, oracle_plan)[:, column: column + 2],
                                        goal_xy]
                        oracle_clear.append(all(leg_clear(a, b, scene.obstacles, radius)
                                                for a, b in zip(oracle_route, oracle_route[1:])))
                        oracle_complete.append(bool(oracle.hops(z, oracle_plan[None], z_goal).min() > 0.5))
                    rows.append({
                        "run": run, "env_steps": env_steps, "goal": goal_index, "t": t, "subgoals_left": len(plan),
                        "route_clear": int(clear), "route_m": " ".join(f"{x:.3f},{y:.3f}" for x, y in route),
                        "chain_R": f"{np.prod(hop_r):.3f}", "hop_R": " ".join(f"{r:.3f}" for r in hop_r),
                        "next_object_target_m": f"{target[column]:.3f},{target[column + 1]:.3f}",
                        "object_at_segment_end_m": f"{end[column]:.3f},{end[column + 1]:.3f}",
                        "object_reached": int(object_ok), "ee_reached": int(ee_ok), "next_hop_R": f"{hop_r[0]:.3f}",
                        "episode_success": int(ep.success[0]), "final_distance_m": f"{ep.final_distance[0]:.3f}"})
                successes.append(bool(ep.success[0]))
    finally:
        envs.close()
    summary = {
        "run": run, "env_steps": env_steps, "goals": len(successes), "success": float(np.mean(successes)),
        "first_plans_route_clear": float(np.mean(clear_first)),
        "first_plans_final_hop_R": float(np.mean(final_hop_first)), "plans": len(rows),
        "segments_object_reached": float(np.mean(reached)), "segments_ee_reached": float(np.mean(arm_reached)),
        "R_reached": float(np.mean(reached_r)) if reached_r else None,
        "R_missed": float(np.mean(missed_r)) if missed_r else None,
    }
    bounds = scene.obstacle_bounds(radius)  # None for a task without obstacles
    for name, latents in (("planner_pool", method.pool), ("replay", stored_latents(run, config, scene, method).reshape(-1, method.latent_dim))):
        if bounds is not None:
            box_low, box_high = (np.asarray(corner) for corner in bounds)
            xy = metres(method, latents)[:, column: column + 2]
            summary[f"{name}_states_object_outside_obstacle_box"] = int(np.sum(((xy < box_low) | (xy > box_high)).any(1)))
        summary[f"{name}_states"] = len(latents)
    if oracle_hop is not None:
        summary.update({"oracle_hop_m": oracle_hop, "oracle_pool": oracle_pool,
                        "oracle_first_plans_route_clear": float(np.mean(oracle_clear)),
                        "oracle_first_plans_complete": float(np.mean(oracle_complete))})
    return rows, summary


def report(runs: list[str], measure, path: str | None, fields: list[str]) -> None:
    """``measure(run) -> (rows, summary)`` for each run: each summary as a JSON line on stdout, all
    rows as CSV to ``path``; with no path, exit with a message if there were none."""
    rows = []
    for run in runs:
        run_rows, summary = measure(run)
        rows += run_rows
        print(json.dumps(summary), flush=True)
    if path:
        with open(path, "w", newline="") as out:
            writer = csv.DictWriter(out, fieldnames=fields)
            writer.writeheader()
            writer.writerows(rows)
    elif not rows:
        sys.exit("no plans were made")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="REPlan-on-state run folders with their checkpoints")
    parser.add_argument("--csv", help="write one row per plan here")
    parser.add_argument("--oracle-hop", type=float, metavar="M",
                        help="also plan with a metric that knows the walls, hops of at most M metres")
    parser.add_argument("--oracle-pool", choices=("planner", "replay"), default="planner",
                        help="the states the oracle's plans are projected onto: the planner's pool of seen states "
                             "(its exploration states and newest collected ones) or the whole replay buffer")
    args = parser.parse_args()
    report(args.runs, lambda run: routes(run, args.oracle_hop, args.oracle_pool), args.csv, FIELDS)


if __name__ == "__main__":
    main()
