"""Where did the objects go in a run's training episodes? Read from its replay buffer.

HER can only teach goals that some stored episode reached. So a run that never pushed its object
near the goal region cannot learn to, whatever its planner or its critic. This script reads a run's
checkpointed replay buffer (the last ``her.capacity_episodes`` training episodes) and reports, per
block of episodes in the order they were collected:

* ``moved_1cm``, ``moved_5cm``: the share of episodes in which some goal object went that far from
  where it started (``moved_1cm`` is what ``train/moved_object_share`` logs per epoch);
* ``near_goal_region``: the share in which some goal object came within the task's success radius
  of its goal region (``goal.placements``: the box the evaluation goals are drawn from);
* ``closest_to_goal_region_m``: the closest any episode of the block came to it, and the mean over
  episodes of each one's closest, in metres;
* ``object_y_range_m``: the lowest and highest planar y the object reached;
* ``left_obstacle_box``: the share in which some goal object's centre left the box holding every
  obstacle, grown by the object's radius (``Scene.obstacle_bounds``; in ``pusher_1``: pushed out
  of the U); empty for a task without obstacles;
* ``task_starts``, ``left_obstacle_box_from_task_start``: the share of episodes whose goal objects
  all started in the task's own start regions (below 1 with ``training_object_starts``), and the
  share of those that left the obstacle box: whether the policy gets the object out from where
  the evaluation starts it.

Measured answer (PyBullet ``pusher_1``, seed 0; results/object_coverage_pusher1.csv):
never near. In ``td3-her``'s last 2,000 episodes of its ``long`` run (600,000 to 1,000,000 env
steps) and in REPlan-on-state's first 230 (to 46,000), no puck came within 3 cm of the goal region:
the closest was 7.4 cm, the puck held against the inside of the U's closed wall (y at most 0.116 m;
the region starts at 0.19). REPlan moved the puck more (29-57 % of episodes, against 4-15 %).

Objects are read in metres: a ``representation: state`` run's buffer holds the state vector
(``td3-her``) or its standardised, scaled positions (REPlan, LEAP, RIS on the state), which are
mapped back; image runs are refused (their buffer holds DRM latents, not positions).

    .venv/bin/python experiments/object_coverage.py RUN [RUN ...] --block 200 --csv OUT.csv
"""

from __future__ import annotations

import argparse
import csv
import sys

import numpy as np

from harness.train import load_trained, stored_latents
from rlcore.true_state import TrueStateLatent

FIELDS = ["run", "method", "task", "sim", "seed", "episodes", "moved_1cm", "moved_5cm", "near_goal_region",
          "closest_to_goal_region_m", "mean_closest_to_goal_region_m", "object_y_low_m", "object_y_high_m",
          "left_obstacle_box", "task_starts", "left_obstacle_box_from_task_start"]


def object_positions(observations: np.ndarray, method, spec_indices: list[int]) -> np.ndarray:
    """Each goal object's planar position, (episodes, T+1, objects, 2), in metres."""
    true_state = getattr(method, "true_state", None)
    if isinstance(true_state, TrueStateLatent):  # standardised positions, times the method's scale
        state = true_state.decode(observations, np.asarray(getattr(method, "latent_scale", 1.0), dtype=np.float32))
        columns = {index: i for i, index in enumerate(true_state.indices)}
    else:  # td3-her: the state vector itself
        state, columns = observations, {index: index for index in range(observations.shape[-1])}
    xy = [[columns[spec_indices[2 * k]], columns[spec_indices[2 * k + 1]]] for k in range(len(spec_indices) // 2)]
    return np.stack([state[..., pair] for pair in xy], axis=-2)


def distance_to_box(points: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """Planar distance of each point to an axis-aligned box (0 inside it)."""
    return np.linalg.norm(np.maximum(np.maximum(low - points, points - high), 0.0), axis=-1)


def coverage(run: str, block: int) -> list[dict]:
    config, scene, method = load_trained(run)
    if config.representation != "state":
        raise SystemExit(f"{run}: a {config.representation} run's buffer holds no positions; give a state run")
    observations = stored_latents(run, config, scene, method)
    positions = object_positions(observations, method, list(method.spec.goal_indices))
    boxes = [(np.array(p.sample.uniform.low), np.array(p.sample.uniform.high)) for p in scene.goal.placements]
    to_region = np.stack([distance_to_box(positions[:, :, k], *boxes[k]) for k in range(len(boxes))], axis=-1)
    moved = np.linalg.norm(positions - positions[:, :1], axis=-1).max(axis=(1, 2))
    closest = to_region.min(axis=(1, 2))
    bounds = scene.obstacle_bounds(max(scene.object(p.object).footprint_radius for p in scene.goal.placements))
    if bounds is not None:
        low, high = (np.asarray(corner) for corner in bounds)
        left = ((positions < low) | (positions > high)).any(axis=-1).any(axis=(1, 2))
    inits = [scene.object(p.object).init.uniform for p in scene.goal.placements]
    at_task_start = np.all([np.all((positions[:, 0, k] >= np.array(u.low) - 1e-4)
                                   & (positions[:, 0, k] <= np.array(u.high) + 1e-4), axis=-1)
                            for k, u in enumerate(inits)], axis=0)
    rows = []
    for start in range(0, len(observations), block):
        part = slice(start, min(start + block, len(observations)))
        rows.append({
            "run": run, "method": config.method, "task": config.task, "sim": config.sim, "seed": config.seed,
            "episodes": f"{part.start}-{part.stop}", "moved_1cm": f"{np.mean(moved[part] > 0.01):.3f}",
            "moved_5cm": f"{np.mean(moved[part] > 0.05):.3f}",
            "near_goal_region": f"{np.mean(closest[part] <= scene.goal.success_radius):.3f}",
            "closest_to_goal_region_m": f"{closest[part].min():.3f}",
            "mean_closest_to_goal_region_m": f"{closest[part].mean():.3f}",
            "object_y_low_m": f"{positions[part][..., 1].min():.3f}",
            "object_y_high_m": f"{positions[part][..., 1].max():.3f}",
            "left_obstacle_box": "" if bounds is None else f"{np.mean(left[part]):.3f}",
            "task_starts": f"{np.mean(at_task_start[part]):.3f}",
            "left_obstacle_box_from_task_start": "" if bounds is None or not at_task_start[part].any()
            else f"{np.mean(left[part][at_task_start[part]]):.3f}"})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="run folders of representation: state runs")
    parser.add_argument("--block", type=int, default=200, help="episodes per row, oldest first")
    parser.add_argument("--csv", help="write the rows here (default: stdout)")
    args = parser.parse_args()
    rows = [row for run in args.runs for row in coverage(run, args.block)]
    out = open(args.csv, "w", newline="") if args.csv else sys.stdout
    writer = csv.DictWriter(out, fieldnames=FIELDS)
    writer.writeheader()
    writer.writerows(rows)


if __name__ == "__main__":
    main()
