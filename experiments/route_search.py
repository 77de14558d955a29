"""Is it the data, the search, REM or the policy? Exact searches over a REPlan-on-state run's seen states.

``plan_routes.py`` finds that no CEM plan of a ``pusher_1`` run routes the puck around the U, and
that CEM with an oracle metric (R = 1 for a wall-clear leg of at most M metres, else 0) finds no
complete route either. With a 0/1 metric CEM has little to climb, so that leaves open whether the
seen states hold no route or the search missed one. This script replaces CEM by exact searches
over the same seen states, for the first plan of each evaluation goal (the same fixed goals and
seeded acting as the run's own evaluations):

* **Data.** The seen object positions, on a 1 cm grid, are the nodes of a graph whose edges are
  the oracle's hops (a straight leg of at most ``--max-hop`` metres that keeps the object's
  footprint off every obstacle). A shortest-path search gives the shortest route of at most N + 1
  hops (the planner's) from the episode's start to its goal, and its hops (``hops_pool``: over the
  planner's pool of seen states; ``hops_replay``: over the whole replay buffer), or none.
* **REM.** The best chain of N subgoals under REM, by dynamic programming over ``--nodes`` states
  drawn from the planner's pool: the chain that maximises the sum of log R over its N + 1 hops
  (the planner's default objective, each R floored as the planner floors it), against CEM's
  first plan. For each: that score, whether its route is wall-clear and whether a subgoal takes
  the object out of the obstacles' bounding box. If the exact best chain under REM crosses a
  wall, a better search would not route the plans around: REM's scores would have to change.
* **The policy** (``--execute``). Where the pool holds a route of at most N + 1 hops, the
  evaluation episode is played again with the planner's plans replaced by that route: each
  subgoal is the seen state in the route's cell whose end effector is nearest the object, or with
  ``--arm behind`` that state with its end effector moved just behind the object on the hop's push
  side. Reported: the subgoals whose object part (and, alone, whose arm part) the policy reached
  within the task's success radius by the end of their segment, and the episode's outcome.

One CSV row per evaluation goal (``--csv``) and a summary per run on stdout.

    OMP_NUM_THREADS=1 .venv/bin/python experiments/route_search.py RUN [RUN ...] --csv OUT.csv [--max-hop 0.3] [--nodes 512] \
        [--goals 10] [--execute [--arm behind]]

Measured answer (PyBullet ``pusher_1``, the two ``rem.goal_attempts`` runs at 200,000 env steps and
the REPlan-on-state ``long`` run at 1,000,000; ``results/route_search_pusher1.csv``, ``_summary.jsonl``):
from the task's starts the data hold no route at all; with training starts anywhere the planner's
pool holds a 4-hop route to every goal, which CEM with the oracle did not find, REM's exact best
chain crosses a wall on every goal, and the policy given the route reaches none of its 90
subgoals (the first push out of the U moves the puck 1 cm on average), nor does its arm follow the
subgoals' arm part (2 of 90; none with the arm placed behind the puck,
``results/route_search_pusher1_arm_behind.csv``).
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
from plan_routes import (  # the script beside this one
    PlanRecorder,
    leg_clear,
    legs_blocked,
    load_replan_on_state,
    metres,
    report,
)

from harness.run_folder import RunFolder
from harness.train import EVAL_SEED_BASE, evaluation_seeds, make_envs, stored_latents
from replan.planner import LOG_FLOOR
from rlcore.rollouts import run_episodes
from rlcore.true_state import ROBOT_DIMS

FIELDS = ["run", "env_steps", "goal", "start_xy", "goal_xy", "hops_pool", "hops_replay", "cem_log_R", "cem_clear",
          "cem_leaves_box", "cem_route", "rem_best_log_R", "rem_best_clear", "rem_best_leaves_box", "rem_best_route",
          "executed_route", "executed_object_at_segment_ends", "executed_subgoals_reached", "executed_arm_reached",
          "executed_success", "executed_final_distance_m"]
GRID_M = 0.01  # seen object positions are merged onto this grid before the graph search
ARM_GAP_M = 0.015  # --arm behind: the end effector's target this far beyond the object's footprint


def grid_cells(coordinates: np.ndarray, column: int) -> tuple[np.ndarray, np.ndarray]:
    """The distinct GRID_M cells of the object positions (x, y at ``column``) of decoded states on
    the table (a fallen object is dropped), and for each cell the state in it whose end effector is
    nearest the object (the state a push into that cell ends in, as near as the data have one)."""
    xy, ee = coordinates[:, column: column + 2], coordinates[:, :2]
    on_table = np.flatnonzero((np.abs(xy) < 0.5).all(axis=1))
    keys = np.round(xy[on_table] / GRID_M).astype(int)
    order = np.lexsort((np.linalg.norm(ee[on_table] - xy[on_table], axis=1), keys[:, 1], keys[:, 0]))
    _, first = np.unique(keys[order], axis=0, return_index=True)  # per cell, its nearest-arm state
    chosen = on_table[order[first]]
    return np.round(xy[chosen] / GRID_M) * GRID_M, chosen


class HopGraph:
    """Object positions joined where the oracle's hop is possible: a leg of at most ``max_hop``
    metres that keeps a footprint of ``radius`` off every obstacle."""

    def __init__(self, cells: np.ndarray, obstacles, radius: float, max_hop: float):
        self.cells, self.obstacles, self.radius, self.max_hop = cells, obstacles, radius, max_hop
        self.edges = np.stack([self.hops_from(c) for c in cells]) if len(cells) else np.zeros((0, 0), bool)

    def hops_from(self, point: np.ndarray) -> np.ndarray:
        """Which cells one hop from ``point`` reaches."""
        start = np.broadcast_to(point, self.cells.shape)
        return (np.linalg.norm(self.cells - start, axis=1) <= self.max_hop) \
            & ~legs_blocked(start, self.cells, self.obstacles, self.radius)

    def route(self, start: np.ndarray, goal: np.ndarray, max_hops: int = 64) -> list[int] | None:
        """The cells (indices) of the shortest route (total leg length) from ``start`` to ``goal`` in
        at most ``max_hops`` hops (empty: the direct leg), or None if there is none."""
        direct = np.linalg.norm(goal - start)
        if direct <= self.max_hop and not legs_blocked(start[None], goal[None], self.obstacles, self.radius)[0]:
            return []
        if len(self.cells) == 0:
            return None
        legs = np.linalg.norm(self.cells[:, None] - self.cells[None], axis=2)
        legs[~self.edges] = np.inf
        into_goal = np.where(self.hops_from(goal), np.linalg.norm(self.cells - goal, axis=1), np.inf)
        length = np.where(self.hops_from(start), np.linalg.norm(self.cells - start, axis=1), np.inf)
        parents = []  # parents[h][j]: the cell before j on the shortest route reaching j in h + 2 hops
        best_total, best_hops = np.inf, None
        for h in range(1, max_hops):  # routes of h + 1 hops end with a leg from a cell into the goal
            total = length + into_goal
            if total.min() < best_total:
                best_total, best_hops, best_end = float(total.min()), h, int(total.argmin())
            through = length[:, None] + legs
            parent = through.argmin(axis=0)
            shorter = through[parent, np.arange(len(parent))] < length
            if not shorter.any():
                break
            parents.append(np.where(shorter, parent, -1))
            length = np.minimum(length, through.min(axis=0))
        if best_hops is None:
            return None
        path = [best_end]
        for parent in reversed(parents[: best_hops - 1]):
            if parent[path[-1]] >= 0:
                path.append(int(parent[path[-1]]))
        return path[::-1]


def best_chain(reachability, z_start: np.ndarray, z_goal: np.ndarray, nodes: np.ndarray, n_subgoals: int):
    """The chain of ``n_subgoals`` nodes (repeats allowed) maximising sum log R over its hops, exactly
    (dynamic programming over the nodes), and that sum."""
    K = len(nodes)

    def log_r(a, b):
        return np.log(np.clip(reachability(a, b), LOG_FLOOR, None))

    between = log_r(np.repeat(nodes, K, axis=0), np.tile(nodes, (K, 1))).reshape(K, K)
    best = log_r(np.broadcast_to(z_start, nodes.shape), nodes)
    back = []
    for _ in range(n_subgoals - 1):
        candidates = best[:, None] + between
        back.append(candidates.argmax(axis=0))
        best = candidates.max(axis=0)
    total = best + log_r(nodes, np.broadcast_to(z_goal, nodes.shape))
    chain = [int(total.argmax())]
    for pointer in reversed(back):
        chain.append(int(pointer[chain[-1]]))
    return nodes[chain[::-1]], float(total.max())


def search(run: str, max_hop: float, n_nodes: int, n_goals: int, execute: bool,
           arm: str = "nearest") -> tuple[list[dict], dict]:
    config, scene, method = load_replan_on_state(run)
    if config.planner.objective != "log_product":
        raise SystemExit(f"{run}: its planner scores plans by {config.planner.objective!r}; this search maximises "
                         "log_product, the default")
    env_steps = RunFolder(run).load_checkpoint()["state"]["env_steps"]
    radius = scene.movable_objects[0].footprint_radius
    column = ROBOT_DIMS  # the first goal object's x; its y follows
    box_low, box_high = (np.asarray(corner) for corner in scene.obstacle_bounds(radius))
    graphs, representatives = {}, {}
    for name, latents in (("pool", method.pool),
                          ("replay", stored_latents(run, config, scene, method).reshape(-1, method.latent_dim))):
        cells, chosen = grid_cells(metres(method, latents), column)
        graphs[name], representatives[name] = HopGraph(cells, scene.obstacles, radius, max_hop), latents[chosen]
    envs = make_envs(dataclasses.replace(config, num_envs=1), scene)
    recorder = PlanRecorder(method)
    rng = np.random.default_rng(EVAL_SEED_BASE + config.seed)
    node_rng = np.random.default_rng(config.seed)
    rows, starts, pool_routes = [], {}, {}  # per goal: the object's start (x, y), the pool's route

    def hops(route):
        return None if route is None else len(route) + 1

    def describe(z, plan, z_goal):
        chain = np.concatenate([z[None], plan, z_goal[None]])
        log_r = float(np.log(np.clip(method.rem.reachability(chain[:-1], chain[1:]), LOG_FLOOR, None)).sum())
        route = metres(method, chain)[:, column: column + 2]
        clear = all(leg_clear(a, b, scene.obstacles, radius) for a, b in zip(route, route[1:]))
        leaves = bool(((route[1:-1] < box_low) | (route[1:-1] > box_high)).any())
        return log_r, clear, leaves, " ".join(f"{x:.3f},{y:.3f}" for x, y in route)

    try:
        with method.seeded_acting(EVAL_SEED_BASE + config.seed):
            for goal_index, seed in enumerate(evaluation_seeds(config.seed, config.budget.eval_goals)[:n_goals]):
                recorder.plans.clear()
                ep = run_episodes(envs, method, [seed], scene.horizon, explore=False, random_actions=False,
                                  random_action_p=0.0, rng=rng)
                z, cem_plan = recorder.plans[0]
                z_goal = ep.goals[0, -1, : method.latent_dim]  # the last segment pursues the task's goal
                start_xy = metres(method, z)[column: column + 2]
                goal_xy = metres(method, z_goal)[column: column + 2]
                starts[goal_index] = start_xy
                pool_routes[goal_index] = graphs["pool"].route(start_xy, goal_xy, len(cem_plan) + 1)
                nodes = method.pool[node_rng.choice(len(method.pool), min(n_nodes, len(method.pool)), replace=False)]
                rem_plan, _ = best_chain(method.rem.reachability, z, z_goal, nodes, len(cem_plan))
                cem, rem_best = describe(z, cem_plan, z_goal), describe(z, rem_plan, z_goal)
                rows.append({
                    "run": run, "env_steps": env_steps, "goal": goal_index,
                    "start_xy": f"{start_xy[0]:.3f},{start_xy[1]:.3f}", "goal_xy": f"{goal_xy[0]:.3f},{goal_xy[1]:.3f}",
                    "hops_pool": hops(pool_routes[goal_index]),
                    "hops_replay": hops(graphs["replay"].route(start_xy, goal_xy, len(cem_plan) + 1)),
                    "cem_log_R": f"{cem[0]:.3f}", "cem_clear": int(cem[1]), "cem_leaves_box": int(cem[2]), "cem_route": cem[3],
                    "rem_best_log_R": f"{rem_best[0]:.3f}", "rem_best_clear": int(rem_best[1]),
                    "rem_best_leaves_box": int(rem_best[2]), "rem_best_route": rem_best[3]})
        if execute:
            n_subgoals = len(cem_plan)
            with method.seeded_acting(EVAL_SEED_BASE + config.seed):
                for row, seed in zip(rows, evaluation_seeds(config.seed, config.budget.eval_goals)):
                    route = pool_routes[row["goal"]]
                    if not route:  # none within N + 1 hops (or, never on pusher_1, the direct leg)
                        continue
                    subgoals = representatives["pool"][route].copy()
                    if arm == "behind":  # each subgoal's end effector just behind the puck, on its hop's push side
                        points = np.concatenate([starts[row["goal"]][None], graphs["pool"].cells[route]])
                        push = points[1:] - points[:-1]
                        behind = points[1:] - push / np.linalg.norm(push, axis=1, keepdims=True) * (radius + ARM_GAP_M)
                        subgoals[:, :2] = (behind - method.true_state.mean[:2]) / method.true_state.std[:2] \
                            * method.latent_scale[:2]
                    # a shorter route: its last subgoal is pursued again
                    subgoals = np.concatenate([subgoals, np.repeat(subgoals[-1:], n_subgoals - len(subgoals), axis=0)])
                    method.subgoal_plan = lambda i, z, remaining, plan=subgoals: plan[-remaining:]
                    ep = run_episodes(envs, method, [seed], scene.horizon, explore=False, random_actions=False,
                                      random_action_p=0.0, rng=rng)
                    trajectory = metres(method, ep.latents[0])[:, column: column + 2]
                    targets = metres(method, subgoals)[:, column: column + 2]
                    at_ends = [min((k + 1) * method.segment, scene.horizon) for k in range(n_subgoals)]
                    ends = trajectory[at_ends]
                    arm_ends, arm_targets = metres(method, ep.latents[0])[at_ends, :2], metres(method, subgoals)[:, :2]
                    row.update({"executed_route": " ".join(f"{x:.3f},{y:.3f}" for x, y in targets),
                                "executed_object_at_segment_ends": " ".join(f"{x:.3f},{y:.3f}" for x, y in ends),
                                "executed_subgoals_reached": int(np.sum(np.linalg.norm(ends - targets, axis=1)
                                                                        <= scene.goal.success_radius)),
                                "executed_arm_reached": int(np.sum(np.linalg.norm(arm_ends - arm_targets, axis=1)
                                                                   <= scene.goal.success_radius)),
                                "executed_success": int(ep.success[0]),
                                "executed_final_distance_m": f"{ep.final_distance[0]:.3f}"})
    finally:
        method.subgoal_plan = recorder.plan
        envs.close()

    def share_routed(key):
        return float(np.mean([r[key] is not None for r in rows]))

    summary = {
        "run": run, "env_steps": env_steps, "goals": len(rows), "max_hop_m": max_hop, "nodes": n_nodes,
        "subgoals": len(cem_plan), "pool_cells": len(graphs["pool"].cells), "replay_cells": len(graphs["replay"].cells),
        "goals_routed_in_planner_hops_pool": share_routed("hops_pool"),
        "goals_routed_in_planner_hops_replay": share_routed("hops_replay"),
        "cem_mean_log_R": float(np.mean([float(r["cem_log_R"]) for r in rows])),
        "rem_best_mean_log_R": float(np.mean([float(r["rem_best_log_R"]) for r in rows])),
        "cem_clear": float(np.mean([r["cem_clear"] for r in rows])),
        "rem_best_clear": float(np.mean([r["rem_best_clear"] for r in rows])),
        "cem_leaves_box": float(np.mean([r["cem_leaves_box"] for r in rows])),
        "rem_best_leaves_box": float(np.mean([r["rem_best_leaves_box"] for r in rows])),
    }
    executed = [r for r in rows if "executed_success" in r]
    if execute:
        summary.update({
            "executed_goals": len(executed),
            "executed_success": float(np.mean([r["executed_success"] for r in executed])) if executed else None,
            "executed_mean_final_distance_m": float(np.mean([float(r["executed_final_distance_m"]) for r in executed]))
            if executed else None,
            "executed_subgoals_reached_share": float(np.mean([r["executed_subgoals_reached"] for r in executed])
                                                     / len(cem_plan)) if executed else None,
            "executed_arm_reached_share": float(np.mean([r["executed_arm_reached"] for r in executed])
                                                / len(cem_plan)) if executed else None, "arm": arm})
    return rows, summary


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="REPlan-on-state run folders with their checkpoints")
    parser.add_argument("--csv", help="write one row per evaluation goal here")
    parser.add_argument("--max-hop", type=float, default=0.3, metavar="M", help="the oracle's longest hop (m)")
    parser.add_argument("--nodes", type=int, default=512, help="pool states the chain under REM is chosen from")
    parser.add_argument("--goals", type=int, default=10, help="evaluation goals searched (the first of the run's)")
    parser.add_argument("--execute", action="store_true",
                        help="also play each goal's episode again with the planner's plans replaced by the graph's "
                             "route over the planner's pool (where it has at most N + 1 hops)")
    parser.add_argument("--arm", choices=("nearest", "behind"), default="nearest",
                        help="with --execute, each subgoal's end effector: that of the seen state in the route's cell "
                             "nearest the object, or just behind the object on its hop's push side")
    args = parser.parse_args()
    report(args.runs, lambda run: search(run, args.max_hop, args.nodes, args.goals, args.execute, args.arm),
           args.csv, FIELDS)


if __name__ == "__main__":
    main()
