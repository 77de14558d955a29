"""Episode sampling, in simulator-agnostic code: the same seed gives the same scene everywhere.

An :class:`Episode` holds everything a backend needs to reset: each object's pose and the goal
(one position per goal target). Rules, all enforced by rejection sampling:

- objects do not overlap each other or the obstacles (footprints plus a 1 cm clearance);
- neither objects nor goals lie under the end effector's start (the goal image shows the robot
  there);
- goals are never inside an obstacle (inflated by the object's footprint), lie at least
  ``goal.min_start_distance`` from the object's start, and with ``goal.must_go_around_obstacle``
  the straight segment from start to goal crosses an obstacle, so a greedy push cannot succeed;
- ``on:`` placements put the goal on top of a fixed object (pick_place: cube on its base).

``object_starts="start_or_goal"`` (a reset option, for data collection) moves each movable object
that has a goal region, with probability ``goal_start_probability`` (default one half), to a free
point of that region instead of its start: in ``pusher_1`` the puck otherwise starts within 1 cm
of one spot, so images of random exploration never show it anywhere else. Episodes moved at a
probability are moved, to the same points, at every higher one (one uniform draw decides).

``object_starts="anywhere"`` (a reset option, for training episodes) moves each such object, with
the same probability, to a free point of the robot's planar workspace instead (inset by the
object's footprint, clear of the obstacles, the other objects and the end effector's start):
corridors, the goal region, the obstacles' far side. Either way the goal stays the one sampled
for the task's start, so a moved object is still asked to reach the task's goal region.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sims.scene import Sampler, Scene

CLEARANCE_M = 0.01
EE_CLEARANCE_M = 0.03  # objects and goals keep this far from the end effector's start
MAX_TRIES = 10_000
OBJECT_STARTS = ("task", "start_or_goal", "anywhere")
GOAL_START_PROBABILITY = 0.5  # how often "start_or_goal" or "anywhere" moves an object, by default


class SamplingError(RuntimeError):
    """No valid episode found: the task's regions are too tight for its rules."""


@dataclass(frozen=True)
class ObjectPose:
    position: tuple[float, float, float]
    quaternion_wxyz: tuple[float, float, float, float]


@dataclass(frozen=True)
class Episode:
    seed: int
    objects: dict[str, ObjectPose]
    goal: np.ndarray = field(repr=False)  # (n_targets, goal_dim)

    @property
    def flat_goal(self) -> np.ndarray:
        return self.goal.reshape(-1).astype(np.float32)


def start_goal_distance(scene: Scene, episode: Episode) -> float:
    """Planar distance (m) from the goal objects' starts to their goals, the largest over them: the
    ``object_goal_distance`` a ``GoalEnv`` reports right after resetting to ``episode``."""
    if scene.goal.target == "ee":
        raise ValueError(f"task {scene.name!r} has an end-effector goal; its start distance needs the robot's start")
    starts = np.array([episode.objects[name].position[:2] for name in scene.goal_targets])
    return float(np.max(np.linalg.norm(starts - episode.goal[:, :2], axis=-1)))


def _yaw_quaternion(yaw_rad: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2))


def _draw_xy(rng: np.random.Generator, sampler: Sampler) -> tuple[float, float]:
    lo, hi = np.array(sampler.uniform.low), np.array(sampler.uniform.high)
    x, y = lo + (hi - lo) * rng.random(2)
    return float(x), float(y)


def _segment_blocked(scene: Scene, a, b, margin: float) -> bool:
    """Does the straight segment a->b (planar) pass through an obstacle inflated by margin?"""
    n = max(2, int(math.dist(a, b) / 0.005))
    for t in np.linspace(0.0, 1.0, n):
        x, y = a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t
        if any(o.contains_xy(x, y, margin) for o in scene.obstacles):
            return True
    return False


def _free(scene: Scene, x, y, radius, placed: dict[str, tuple[float, float, float]]) -> bool:
    if any(o.contains_xy(x, y, radius + CLEARANCE_M) for o in scene.obstacles):
        return False
    return all(math.hypot(x - px, y - py) >= radius + pr + CLEARANCE_M for px, py, pr in placed.values())


def sample_episode(scene: Scene, seed: int, object_starts: str = "task",
                   goal_start_probability: float = GOAL_START_PROBABILITY) -> Episode:
    """The episode of ``seed``: initial object poses and the goal. Deterministic, sim-agnostic."""
    if object_starts not in OBJECT_STARTS:
        raise ValueError(f"unknown object_starts {object_starts!r}; choose one of {', '.join(OBJECT_STARTS)}")
    if not 0.0 <= goal_start_probability <= 1.0:
        raise ValueError(f"goal_start_probability must be in [0, 1], got {goal_start_probability!r}")
    rng = np.random.default_rng(seed)
    placed: dict[str, tuple[float, float, float]] = {}  # name -> (x, y, footprint radius)
    poses: dict[str, ObjectPose] = {}
    # Fixed objects first (bases), then movable ones, so movables avoid the bases.
    ordered = sorted(scene.objects, key=lambda o: not o.fixed)
    ee_xy = scene.robot.ee_start
    for obj in ordered:
        for _ in range(MAX_TRIES):
            x, y = _draw_xy(rng, obj.init)
            yaw = math.radians(obj.init.yaw_deg[0] + (obj.init.yaw_deg[1] - obj.init.yaw_deg[0]) * rng.random())
            clear_of_ee = math.hypot(x - ee_xy[0], y - ee_xy[1]) > obj.footprint_radius + EE_CLEARANCE_M
            if clear_of_ee and _free(scene, x, y, obj.footprint_radius, placed):
                break
        else:
            raise SamplingError(f"task {scene.name!r}: no free spot for object {obj.name!r} after {MAX_TRIES} tries")
        placed[obj.name] = (x, y, obj.footprint_radius)
        poses[obj.name] = ObjectPose((x, y, obj.half_height), _yaw_quaternion(yaw))

    goal_rows = []
    if scene.goal.target == "ee":
        goal_rows.append(_sample_ee_goal(scene, rng))
    for placement in scene.goal.placements:
        obj = scene.object(placement.object)
        start = poses[obj.name].position
        if placement.on is not None:
            base = scene.object(placement.on)
            bx, by, bz = poses[base.name].position
            row = [bx, by, bz + base.half_height + obj.half_height]
        else:
            for _ in range(MAX_TRIES):
                gx, gy = _draw_xy(rng, placement.sample)
                if any(o.contains_xy(gx, gy, obj.footprint_radius + CLEARANCE_M) for o in scene.obstacles):
                    continue
                if math.hypot(gx - ee_xy[0], gy - ee_xy[1]) < obj.footprint_radius + EE_CLEARANCE_M:
                    continue  # the goal image would show the object inside the fingers
                if math.hypot(gx - start[0], gy - start[1]) < scene.goal.min_start_distance:
                    continue
                if scene.goal.must_go_around_obstacle and not _segment_blocked(
                    scene, start[:2], (gx, gy), obj.footprint_radius
                ):
                    continue
                break
            else:
                raise SamplingError(f"task {scene.name!r}: no valid goal for {obj.name!r} after {MAX_TRIES} tries")
            row = [gx, gy, obj.half_height]
        goal_rows.append(row[: scene.goal_dim_per_target])
    if object_starts != "task":
        _move_starts(scene, seed, poses, placed, goal_start_probability, object_starts)
    return Episode(seed=seed, objects=poses, goal=np.array(goal_rows, dtype=np.float64))


def _move_starts(scene: Scene, seed: int, poses: dict, placed: dict, probability: float, object_starts: str) -> None:
    """``object_starts`` other than ``"task"``: each movable object with a goal region moves, with
    ``probability``, to a free point of its goal region (``"start_or_goal"``) or of the robot's
    planar workspace inset by its footprint (``"anywhere"``). Each mode draws from its own
    generator, so the episode's other draws and its goal stay those of ``"task"`` (the goal was
    sampled for the original start)."""
    rng = np.random.default_rng([seed, 2 if object_starts == "start_or_goal" else 3])
    ee_xy = scene.robot.ee_start
    for placement in scene.goal.placements:
        obj = scene.object(placement.object)
        if obj.fixed or placement.sample is None or rng.random() >= probability:
            continue
        r = obj.footprint_radius
        if object_starts == "start_or_goal":
            low, high = np.array(placement.sample.uniform.low), np.array(placement.sample.uniform.high)
        else:
            low = np.array(scene.robot.workspace.low[:2]) + r
            high = np.array(scene.robot.workspace.high[:2]) - r
        others = {name: spot for name, spot in placed.items() if name != obj.name}
        for _ in range(MAX_TRIES):
            x, y = (float(c) for c in low + (high - low) * rng.random(2))
            if math.hypot(x - ee_xy[0], y - ee_xy[1]) > r + EE_CLEARANCE_M and _free(scene, x, y, r, others):
                placed[obj.name] = (x, y, r)
                poses[obj.name] = ObjectPose((x, y, obj.half_height), poses[obj.name].quaternion_wxyz)
                break


def _sample_ee_goal(scene: Scene, rng: np.random.Generator) -> list[float]:
    for _ in range(MAX_TRIES):
        gx, gy = _draw_xy(rng, scene.goal.ee_sample)
        far_enough = math.hypot(gx - scene.robot.ee_start[0], gy - scene.robot.ee_start[1]) >= scene.goal.min_start_distance
        if far_enough and not any(o.contains_xy(gx, gy, 0.03) for o in scene.obstacles):
            return [gx, gy, scene.robot.ee_height][: scene.goal_dim_per_target]
    raise SamplingError(f"task {scene.name!r}: no valid end-effector goal after {MAX_TRIES} tries")
