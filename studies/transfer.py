"""The cross-simulator robustness study (``replan-bench transfer``): a run trained in one simulator,
measured in the other, with what rendering changes separated from what physics changes.

A trained run (``config.sim`` = the training simulator A) is measured under five conditions; the
other simulator is B. Hybrid mode (``sims.make(..., render_sim=...)``: one simulator's physics,
each state copied into the other and rendered there) gives the two shifts one at a time:

    condition   physics  images
    in-sim      A        A        the reference column of every row
    images      A        B        rendering shift only (hybrid mode)
    physics     B        A        physics shift only (the reverse hybrid)
    both        B        B        zero-shot transfer
    aligned     B        B        the same, every latent passed through the alignment map first

Rendering shift, on the same states rendered by both simulators (``collect_labelled_pairs``: the
frames ``rlcore.probes.collect_labelled`` takes, same seed, actions and frames, so the in-sim
column is measured on exactly the frames of the run's diagnose.json): DRM's robot / object mask
IoU, the object position read from the latent by a linear probe refitted on these images and by
the probe fitted on the training simulator's images, the reconstruction error, and the distance
between the latents of the same state in both renderers (the method's own reward distance, and
that over the mean distance between two different frames in the training renderer: below 1, a
state moves less than states differ); REM's pair accuracy on the in-sim policy's trajectories,
re-rendered by B. Policy conditions (the run's fixed evaluation goals,
``harness.train.evaluation_seeds``): success rate, final object-goal distance and REM's accuracy on
the policy's own trajectories.

Alignment (the paper's sim-to-real recipe, Sec. IV-G): "a simple linear mapping of robot
representations with the same pose and object representations with the same position". K paired
states (``paired_states``, K = ``PAIRS`` by default) are rendered by both simulators and encoded;
a linear map with bias from B's latents to A's is fitted by least squares per part of the latent
(``latent_parts``: DRM's robot latent, z^{ro,m} with its keypoint, and each object's z^{obj,where}; a latent without
parts, a VAE's, is one part), and the policy is evaluated in B end to end with the map applied to
every encoded latent (``AlignedMethod``: observations and goal images alike).

Choices where the paper is silent:

- the K paired states: the end effector at a uniformly random point of the workspace (at the
  task's end-effector height) and every goal object at rest at a uniformly random free point (not
  in an obstacle, clear of the gripper), each state set in both simulators; random exploration
  alone would give too few object positions (it rarely moves the puck);
- the map is fitted on centred latents with a ridge penalty of ``RIDGE`` times the mean input
  variance (negligible when K is well above the part's size; it keeps the fit finite when a part
  is nearly constant, e.g. z^where of a DRM that found no object);
- the latent shift is measured with the method's own ``latent_reward`` (REPlan: L1; RIG: L2), so
  it is the change in the reward the policy was trained on; its parts (REPlan) with L1;
- REM's pairs are drawn with the same seed for the in-sim and the re-rendered trajectories (the
  same pairs, so the two accuracies differ only by the images);
- the policy is also evaluated under the rendering shift alone (beside the physics shift and
  both); the hybrid environments are the simulators' own
  ``render_sim`` mode, so nothing here is simulator code;
- the representation rows use the budget's ``diagnose_episodes`` held-out episodes (16 under
  ``quick``), the policy rows the budget's ``eval_goals`` (10 under ``quick``);
- metrics that do not apply to a method (mask IoU without DRM's robot branch, REM for RIG, latent
  parts for a VAE, any shift in the in-sim column) are None, shown as n/a.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
import yaml
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from tqdm.auto import tqdm

import sims
from harness.config import config_from_dict
from harness.run_folder import CONFIG, EVAL
from harness.train import EVAL_SEED_BASE, RunError, evaluation_seeds, load_trained, train
from replan.diagnostics import drm_decomposition, drm_scores
from rlcore.atomic import write_json, write_text
from rlcore.conv import images_to_tensor
from rlcore.exploration import StickyRandomActions
from rlcore.plots import plt, save
from rlcore.probes import DIAGNOSE_SEED, linear_probe_error, object_position_scores
from rlcore.rollouts import run_episodes
from rlcore.vae_diagnostics import vae_figure
from sims.choices import check_simulator
from studies.tables import csv_table, markdown_table

PAIRS = 50  # K paired states for the alignment map
RIDGE = 1e-4  # the alignment fit's penalty, relative to the mean input variance
PAIRS_SEED = 54321
REM_PAIRS_SEED = 777
PAIR_FIGURE_FRAMES = 4
TRANSFER_JSON, TRANSFER_MD, TRANSFER_CSV, MATRIX_FIGURE = "transfer.json", "transfer.md", "transfer.csv", "transfer_matrix.png"

# (key, condition, what the row measures, format): the rows of the robustness matrix, in order
ROWS = [
    ("robot_iou", "images", "DRM robot mask IoU", "2f"),
    ("object_iou", "images", "DRM object mask IoU", "2f"),
    ("object_position_error_m", "images", "object position error, probe refitted (m)", "3f"),
    ("object_position_error_train_probe_m", "images", "object position error, training sim's probe (m)", "3f"),
    ("reconstruction_mse", "images", "reconstruction error (MSE per pixel)", "4f"),
    ("latent_shift", "images", "latent distance, same state in both renderers", "3f"),
    ("relative_latent_shift", "images", "... over the distance between different states", "2f"),
    ("relative_latent_shift_robot", "images", "... robot part (z^ro,m)", "2f"),
    ("relative_latent_shift_objects", "images", "... object part (z^where)", "2f"),
    ("rem_accuracy_rerendered", "images", "REM accuracy, in-sim trajectories re-rendered", "2f"),
    ("images/success_rate", "images", "policy success", "pct"),
    ("images/final_distance", "images", "policy final distance (m)", "3f"),
    ("physics/rem_accuracy", "physics", "REM accuracy, the policy's trajectories", "2f"),
    ("physics/success_rate", "physics", "policy success", "pct"),
    ("physics/final_distance", "physics", "policy final distance (m)", "3f"),
    ("both/rem_accuracy", "both", "REM accuracy, the policy's trajectories", "2f"),
    ("both/success_rate", "both", "policy success", "pct"),
    ("both/final_distance", "both", "policy final distance (m)", "3f"),
    ("aligned/relative_latent_shift", "both + alignment", "relative latent shift after the map", "2f"),
    ("aligned/success_rate", "both + alignment", "policy success", "pct"),
    ("aligned/final_distance", "both + alignment", "policy final distance (m)", "3f"),
]
POLICY_CONDITIONS = ("images", "physics", "both", "aligned")


def other_sim(sim: str) -> str:
    """The simulator a run trained in ``sim`` is measured in (there are two)."""
    check_simulator(sim)
    return next(s for s in sims.SIMULATORS if s != sim)


# -- run folders ------------------------------------------------------------------------------------
def ensure_trained(config, folder: str | Path, progress: bool = True) -> Path:
    """``folder`` holding a finished run of ``config``: reused when it has an evaluation, resumed
    when it was interrupted, trained otherwise (``harness.train.train``)."""
    folder = Path(folder)
    if (folder / EVAL).is_file() and (folder / CONFIG).is_file():
        saved = config_from_dict(yaml.safe_load((folder / CONFIG).read_text()))
        identity = lambda c: (c.method, Path(c.task).stem, c.sim, c.seed, c.budget.name)  # noqa: E731
        if identity(saved) != identity(config):
            raise RunError(f"{folder} holds another run ({', '.join(map(str, identity(saved)))}), not "
                           f"{', '.join(map(str, identity(config)))}; pass its folder with --runs or move it")
        return folder
    train(config, str(folder), resume=(folder / CONFIG).is_file(), progress=progress)
    return folder


@dataclass
class TrainedRun:
    folder: Path
    config: object  # RunConfig
    scene: object  # the task's Scene with the budget's horizon
    method: object  # Method, with the run's trained weights


def load_trained_run(folder: str | Path) -> TrainedRun:
    """A run folder's config and trained method (``harness.train.load_trained``); a run on the true
    state is refused: the study measures what a representation learned from one renderer's images
    keeps in the other's, and such a run has none."""
    config, scene, method = load_trained(str(folder))
    if config.representation != "images":
        raise RunError(f"{folder} learned from the {config.representation}, not from images: transfer measures "
                       "image representations across renderers; give it a run of an image method")
    return TrainedRun(Path(folder), config, scene, method)


# -- rendering the same state in both simulators -----------------------------------------------------
def hybrid_env(scene, config, physics: str, images: str):
    """One environment whose physics is ``physics`` and whose observations ``images`` renders."""
    return sims.make(scene, sim=physics, render_sim=images, obs_mode="rgb", image_size=config.budget.image_size)


def render_pair(env) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The current state of a hybrid env (``hybrid_env``) as its physics simulator renders it and as
    the other renders it: (rgb, segmentation) of the physics' renderer, then of the other."""
    base = env.unwrapped
    other_rgb, other_seg = base.render_rgb(), base.render_segmentation()  # these copy the state across
    return base.physics.render_rgb(), base.physics.render_segmentation(), other_rgb, other_seg


def collect_labelled_pairs(env, episodes: int, seed: int, every: int | None = None) -> tuple[dict, dict]:
    """``rlcore.probes.collect_labelled``'s frames (same seeds, actions and frames) of a hybrid env,
    each rendered by both simulators: (the physics simulator's data, the other's). Both share the
    object and end-effector positions and episode numbers; only the images, masks and visible
    pixel counts differ."""
    base = env.unwrapped
    labels, scene = base.segmentation_labels, base.scene
    every = every or max(1, scene.horizon // 10)
    goal_objects = [n for n in scene.goal_targets if n != "ee"]
    object_ids = [labels[n] for n in goal_objects]
    policy = StickyRandomActions(1, env.action_space.shape[0], np.random.default_rng(seed))
    frames = {"own": [], "other": []}
    xy, ee_xy, episode_of = [], [], []
    for episode in range(episodes):
        env.reset(seed=seed * 10_000 + episode)
        for t in range(scene.horizon):
            if t % every == 0:
                own_rgb, own_seg, other_rgb, other_seg = render_pair(env)
                frames["own"].append((own_rgb, own_seg))
                frames["other"].append((other_rgb, other_seg))
                xy.append([base.object_position(n)[:2] for n in goal_objects])
                ee_xy.append(base.ee_position()[:2])
                episode_of.append(episode)
            env.step(policy()[0])
    shared = {"object_xy": np.asarray(xy, dtype=np.float64).reshape(len(episode_of), -1),
              "ee_xy": np.asarray(ee_xy, dtype=np.float64).reshape(len(episode_of), 2),
              "episode": np.asarray(episode_of)}
    data = []
    for key in ("own", "other"):
        segs = np.stack([seg for _, seg in frames[key]])
        data.append({"images": np.stack([rgb for rgb, _ in frames[key]]), "robot": segs == labels["robot"],
                     "objects": np.isin(segs, object_ids),
                     "object_pixels": np.stack([(segs == i).sum(axis=(1, 2)) for i in object_ids], axis=1)
                     .astype(np.int64), **shared})
    return data[0], data[1]


def paired_states(env, k: int, seed: int) -> list:
    """K states for the alignment map: the end effector at a uniformly random point of the workspace
    (at the task's end-effector height) and every goal object at rest at a uniformly random free
    point (outside the obstacles, clear of the gripper and of the other objects)."""
    base = env.unwrapped
    scene = base.scene
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    low, high = np.array(scene.robot.workspace.low[:2]), np.array(scene.robot.workspace.high[:2])
    goal_objects = [scene.object(n) for n in scene.goal_targets if n != "ee"]
    states = []
    for _ in range(k):
        ee = rng.uniform(low, high)
        placed: dict[str, list[float]] = {}
        taken = [(ee, 0.03)]  # the gripper's footprint
        for obj in goal_objects:
            margin = obj.footprint_radius + 0.005
            for _attempt in range(1000):
                p = rng.uniform(low, high)
                free = not any(o.contains_xy(*p, margin=margin) for o in scene.obstacles)
                if free and all(np.hypot(*(p - q)) > margin + r for q, r in taken):
                    break
            else:
                raise ValueError(f"no free place for {obj.name} in the workspace of {scene.name!r}")
            placed[obj.name] = [float(p[0]), float(p[1]), obj.half_height]
            taken.append((p, obj.footprint_radius))
        states.append(base.state_with(ee_xyz=[ee[0], ee[1], scene.robot.ee_height], objects=placed))
    return states


def render_states(env, states: list) -> tuple[np.ndarray, np.ndarray]:
    """Each state set in a hybrid env and rendered by both simulators: (own images, other images)."""
    base = env.unwrapped
    own, other = [], []
    for state in states:
        base.set_state(state)
        own_rgb, _, other_rgb, _ = render_pair(env)
        own.append(own_rgb)
        other.append(other_rgb)
    return np.stack(own), np.stack(other)


# -- the alignment map (Sec. IV-G) ------------------------------------------------------------------
@dataclass
class LinearMap:
    weight: np.ndarray  # (d_in, d_out)
    bias: np.ndarray  # (d_out,)

    def __call__(self, z: np.ndarray) -> np.ndarray:
        return np.asarray(z, dtype=np.float64) @ self.weight + self.bias


def fit_linear_map(source: np.ndarray, target: np.ndarray, ridge: float = RIDGE) -> LinearMap:
    """Least squares ``target ~ source @ W + b`` on centred data, with a ridge penalty of ``ridge``
    times the mean input variance on W (b is not penalised)."""
    source, target = np.asarray(source, dtype=np.float64), np.asarray(target, dtype=np.float64)
    mean_in, mean_out = source.mean(0), target.mean(0)
    x, y = source - mean_in, target - mean_out
    gram = x.T @ x
    penalty = ridge * max(np.trace(gram) / max(1, gram.shape[0]), 1e-12)
    weight = np.linalg.solve(gram + penalty * np.eye(len(gram)), x.T @ y)
    return LinearMap(weight, mean_out - mean_in @ weight)


def latent_parts(method) -> dict[str, slice]:
    """The parts of a method's latent the map treats separately: the robot (REPlan's robot parts
    together: z^{ro,m} and its keypoint) and each object's z^{obj,where}, as the method's own
    ``latent_parts`` lays them out; the whole latent for a latent without a DRM robot branch."""
    drm = getattr(method, "drm", None)
    if drm is None or not drm.config.robot_branch or not hasattr(method, "latent_parts"):
        return {"latent": slice(0, method.latent_dim)}
    own = method.latent_parts()
    robot = [part for name, part in own.items() if name.startswith("robot")]
    parts = {"robot": slice(robot[0].start, robot[-1].stop)}
    parts.update({f"object {name.removeprefix('object')}": part for name, part in own.items()
                  if name.startswith("object")})
    return parts


@dataclass
class Alignment:
    """Latents of the evaluation simulator's images -> the training simulator's, part by part."""

    maps: dict[str, tuple[slice, LinearMap]]
    pairs: int

    def __call__(self, z: np.ndarray) -> np.ndarray:
        z = np.asarray(z, dtype=np.float32)
        out = z.copy()
        for part, fitted in self.maps.values():
            out[:, part] = fitted(z[:, part])
        return out


def fit_alignment(source: np.ndarray, target: np.ndarray, parts: dict[str, slice], ridge: float = RIDGE) -> Alignment:
    """One ``fit_linear_map`` per part, from ``source`` latents to ``target`` latents of the same states."""
    maps = {name: (part, fit_linear_map(source[:, part], target[:, part], ridge)) for name, part in parts.items()}
    return Alignment(maps, len(source))


class AlignedMethod:
    """A trained method whose every encoded latent goes through ``alignment`` first; everything else
    (acting, planning, REM) is the method's own."""

    def __init__(self, method, alignment: Alignment):
        self._method, self.alignment = method, alignment

    def encode(self, images: np.ndarray) -> np.ndarray:
        return self.alignment(self._method.encode(images))

    def __getattr__(self, name):
        return getattr(self._method, name)


# -- measurements -----------------------------------------------------------------------------------
def _finite(value) -> float | None:
    return None if value is None or not math.isfinite(value) else float(value)


def position_features(method, latents: np.ndarray) -> np.ndarray:
    """The part of a latent that carries the objects' positions: REPlan's z^where, DR-GRL's slot
    centres, or the whole latent (a VAE's), as ``studies.diagnose`` reads positions from it."""
    if hasattr(method, "slot_centres"):
        return method.slot_centres(latents)
    parts = latent_parts(method)
    if "robot" in parts:
        return latents[:, parts["robot"].stop:]
    return latents


def reconstruction_mse(method, images: np.ndarray, batch: int = 64) -> float | None:
    if getattr(method, "drm", None) is not None:
        with torch.no_grad():
            errors = [((method.drm.encode(x).recon - x) ** 2).mean(dim=(1, 2, 3)).numpy()
                      for x in (images_to_tensor(images[i: i + batch]) for i in range(0, len(images), batch))]
        return float(np.concatenate(errors).mean())
    if getattr(method, "vae", None) is not None:
        return float(method.vae.evaluate(images)["mse"])
    return None


def representation_scores(method, data: dict, latents: np.ndarray) -> dict:
    """Mask IoU (DRM with a robot branch), the object position probe and the reconstruction error
    of one renderer's images (``data`` as ``collect_labelled`` returns it)."""
    n_objects = method.spec.n_objects
    scores = {"robot_iou": None, "object_iou": None, "object_position_error_m": None,
              "reconstruction_mse": reconstruction_mse(method, data["images"])}
    drm = getattr(method, "drm", None)
    if drm is not None and drm.config.robot_branch and "robot" in latent_parts(method):
        masks = drm_scores(drm, data, n_objects)
        scores["robot_iou"], scores["object_iou"] = masks["robot_iou"], _finite(masks["object_iou"])
    if n_objects:
        scores["object_position_error_m"] = object_position_scores(position_features(method, latents),
                                                                   data)["object_position_error_m"]
    return scores


def probe_transfer_error(own: np.ndarray, other: np.ndarray, data: dict) -> float:
    """The object position error of the linear probe fitted on the training renderer's features of
    the even episodes, read from the other renderer's features of the odd ones."""
    fit = data["episode"] % 2 == 0
    features = np.concatenate([own[fit], other[~fit]])
    targets = np.concatenate([data["object_xy"][fit], data["object_xy"][~fit]])
    return linear_probe_error(features, targets, np.arange(len(features)) < int(fit.sum()))


def latent_distance(method, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The method's own distance between latents (minus its reward for reaching b when pursuing a)."""
    return -np.asarray(method.latent_reward(a, b), dtype=np.float64)


def latent_shift_scores(method, own: np.ndarray, other: np.ndarray, rng: np.random.Generator) -> dict:
    """How far a state's latent moves when the other simulator renders it: the mean distance, and that
    over the mean distance between two different states in the training renderer (per part too)."""
    partner = (np.arange(len(own)) + rng.integers(1, len(own))) % len(own)  # another frame for each
    spread = latent_distance(method, own, own[partner]).mean()
    scores = {"latent_shift": float(latent_distance(method, own, other).mean()), "latent_spread": float(spread)}
    scores["relative_latent_shift"] = _finite(scores["latent_shift"] / spread) if spread > 0 else None
    parts = latent_parts(method)
    for key, names in (("robot", ["robot"]), ("objects", [n for n in parts if n.startswith("object")])):
        columns = [i for n in names if n in parts for i in range(parts[n].start, parts[n].stop)]
        if "robot" not in parts or not columns:
            scores[f"relative_latent_shift_{key}"] = None
            continue
        gap = np.abs(own[:, columns] - other[:, columns]).sum(1).mean()
        part_spread = np.abs(own[:, columns] - own[partner][:, columns]).sum(1).mean()
        scores[f"relative_latent_shift_{key}"] = _finite(gap / part_spread) if part_spread > 0 else None
    return scores


class RecordStates(gym.Wrapper):
    """Keeps the physical state after every reset and step, so a trajectory can be rendered again."""

    def __init__(self, env):
        super().__init__(env)
        self.states = []

    def reset(self, **kwargs):
        out = self.env.reset(**kwargs)
        self.states.append(self.env.unwrapped.get_state().copy())
        return out

    def step(self, action):
        out = self.env.step(action)
        self.states.append(self.env.unwrapped.get_state().copy())
        return out


def run_policy(method, env, seeds: list[int], horizon: int, acting_seed: int = 0) -> dict:
    """Evaluation-mode episodes of the trained policy on ``seeds`` (one env), acting seeded by
    ``acting_seed`` (``Method.seeded_acting``): success rate, mean final distance, the latent
    trajectories (E, T+1, D) and REM's pair accuracy on them."""
    envs = SyncVectorEnv([lambda: env], autoreset_mode=AutoresetMode.DISABLED)
    rng = np.random.default_rng(acting_seed)
    with method.seeded_acting(acting_seed):
        episodes = [run_episodes(envs, method, [seed], horizon, explore=False, random_actions=False,
                                 random_action_p=0.0, rng=rng) for seed in seeds]
    latents = np.concatenate([e.latents for e in episodes])
    return {"success_rate": float(np.mean([e.success[0] for e in episodes])),
            "final_distance": float(np.mean([e.final_distance[0] for e in episodes])),
            "rem_accuracy": rem_accuracy(method, latents), "latents": latents}


def rem_accuracy(method, latents: np.ndarray) -> float | None:
    rem = getattr(method, "rem", None)
    return None if rem is None else rem.accuracy(latents, np.random.default_rng(REM_PAIRS_SEED))


def measure_transfer(run: TrainedRun, eval_sim: str, pairs: int = PAIRS, episodes: int | None = None,
                     figures: str | Path | None = None, progress: bool = False) -> dict:
    """The run measured in-sim (``reference``) and under each shift towards ``eval_sim``
    (``transfer``): the rows of ``ROWS``, None where a metric does not apply."""
    torch.set_num_threads(1)
    config, scene, method = run.config, run.scene, run.method
    train_sim = config.sim
    if eval_sim == train_sim:
        raise ValueError(f"the evaluation simulator must differ from the training one ({train_sim})")
    episodes = episodes or config.budget.diagnose_episodes
    seeds = evaluation_seeds(config.seed, config.budget.eval_goals)
    acting_seed = EVAL_SEED_BASE + config.seed  # as harness.train.evaluate: every condition acts on the same draws
    reference, transfer = {}, {}
    stages = tqdm(total=7, desc=f"{method.name} {train_sim} -> {eval_sim}", unit="stage", disable=not progress)
    done = []

    def stage(name: str) -> None:  # the previous stage is finished; ``name`` starts
        stages.update(len(done) - stages.n)
        done.append(name)
        stages.set_postfix_str(name)

    hybrid = hybrid_env(scene, config, physics=train_sim, images=eval_sim)
    try:
        # rendering shift, representation: the same states, rendered by both simulators
        stage("same states, both renderers")
        own, other = collect_labelled_pairs(hybrid, episodes, seed=DIAGNOSE_SEED)
        z_own, z_other = method.encode(own["images"]), method.encode(other["images"])
        reference.update(representation_scores(method, own, z_own))
        transfer.update(representation_scores(method, other, z_other))
        if method.spec.n_objects:
            f_own, f_other = position_features(method, z_own), position_features(method, z_other)
            reference["object_position_error_train_probe_m"] = reference["object_position_error_m"]
            transfer["object_position_error_train_probe_m"] = probe_transfer_error(f_own, f_other, own)
        else:
            reference["object_position_error_train_probe_m"] = transfer["object_position_error_train_probe_m"] = None
        shift = latent_shift_scores(method, z_own, z_other, np.random.default_rng(DIAGNOSE_SEED))
        transfer.update(shift)
        reference.update(dict.fromkeys(shift))
        reference["latent_spread"] = shift["latent_spread"]

        # alignment (Sec. IV-G): K paired states -> a linear map from eval-sim latents to train-sim latents
        stage(f"alignment map on {pairs} paired states")
        pair_own, pair_other = render_states(hybrid, paired_states(hybrid, pairs, seed=PAIRS_SEED))
        alignment = fit_alignment(method.encode(pair_other), method.encode(pair_own), latent_parts(method))
        aligned = latent_shift_scores(method, z_own, alignment(z_other), np.random.default_rng(DIAGNOSE_SEED))
        transfer["aligned/relative_latent_shift"] = aligned["relative_latent_shift"]
        reference["aligned/relative_latent_shift"] = None

        # the in-sim policy (the reference of every policy row), its states re-rendered by the other simulator
        stage("policy in-sim")
        recorder = RecordStates(hybrid_env(scene, config, physics=train_sim, images=train_sim))
        try:
            in_sim = run_policy(method, recorder, seeds, scene.horizon, acting_seed)
            rerendered = render_states(hybrid, recorder.states)[1]
        finally:
            recorder.close()
        reference["rem_accuracy_rerendered"] = in_sim["rem_accuracy"]
        transfer["rem_accuracy_rerendered"] = (
            rem_accuracy(method, method.encode(rerendered).reshape(in_sim["latents"].shape))
            if in_sim["rem_accuracy"] is not None else None)

        stage("policy, rendering shift")
        results = {"images": run_policy(method, hybrid, seeds, scene.horizon, acting_seed)}
        figure = None
        if figures is not None:
            pick = np.linspace(0, len(own["images"]) - 1, PAIR_FIGURE_FRAMES).astype(int)
            figure = Path(figures) / f"pairs-{method.name}-{Path(config.task).stem}-{train_sim}-to-{eval_sim}.png"
            pair_figure(method, own["images"][pick], other["images"][pick], train_sim, eval_sim, figure)
    finally:
        hybrid.close()
    for condition, physics, images in (("physics", eval_sim, train_sim), ("both", eval_sim, eval_sim)):
        stage(f"policy, {condition} shift")
        env = hybrid_env(scene, config, physics=physics, images=images)
        try:
            results[condition] = run_policy(method, env, seeds, scene.horizon, acting_seed)
            if condition == "both":
                stage("policy, both + alignment")
                results["aligned"] = run_policy(AlignedMethod(method, alignment), env, seeds, scene.horizon, acting_seed)
        finally:
            env.close()
    stages.update(len(done) - stages.n)
    stages.close()
    for condition, result in results.items():
        for key in ("success_rate", "final_distance", "rem_accuracy"):
            transfer[f"{condition}/{key}"] = result[key]
            reference[f"{condition}/{key}"] = in_sim[key]
    return {"task": Path(config.task).stem, "method": config.method, "train_sim": train_sim, "eval_sim": eval_sim,
            "run": str(run.folder), "seed": config.seed, "budget": config.budget.name, "pairs": pairs,
            "labelled_frames": len(own["images"]), "labelled_episodes": episodes, "goals": len(seeds),
            "alignment_parts": list(alignment.maps), "figure": str(figure) if figure else None,
            "reference": reference, "transfer": transfer}


# -- figures ----------------------------------------------------------------------------------------
def pair_figure(method, own: np.ndarray, other: np.ndarray, train_sim: str, eval_sim: str, path: Path) -> None:
    """The same states as each simulator renders them, side by side, each with the method's own
    picture of them: DRM's decomposition (``replan.diagnostics.drm_decomposition``), a VAE's
    reconstructions (``rlcore.vae_diagnostics.vae_figure``), or the images alone."""
    import tempfile

    import imageio.v2 as imageio

    panels = []
    with tempfile.TemporaryDirectory() as tmp:
        for sim, images in ((train_sim, own), (eval_sim, other)):
            panel = Path(tmp) / f"{sim}.png"
            drm = getattr(method, "drm", None)
            if drm is not None and drm.config.robot_branch:
                drm_decomposition(drm, images, panel, n=len(images))
            elif getattr(method, "vae", None) is not None:
                vae_figure(method.vae, images, panel, seed=DIAGNOSE_SEED)
            else:
                fig, axes = plt.subplots(len(images), 1, figsize=(1.6, 1.6 * len(images)), squeeze=False)
                for ax, image in zip(axes[:, 0], images):
                    ax.imshow(image)
                    ax.axis("off")
                save(fig, panel)
            panels.append(imageio.imread(panel))
    height = max(p.shape[0] for p in panels)
    width = sum(p.shape[1] for p in panels)
    fig, axes = plt.subplots(1, 2, figsize=(width / 120, height / 120 + 0.4),
                             gridspec_kw={"width_ratios": [p.shape[1] for p in panels]})
    titles = (f"{train_sim} renders (training simulator)", f"{eval_sim} renders, same states")
    for ax, panel, title in zip(axes, panels, titles):
        ax.imshow(panel)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    fig.suptitle(f"{method.name}: the same states in both simulators", fontsize=10)
    save(fig, path)


# -- the robustness matrix --------------------------------------------------------------------------
def columns(measurements: list[dict]) -> list[tuple[str, str, str]]:
    """(heading, training sim, 'reference' | 'transfer'), for each training simulator measured."""
    trained = {m["train_sim"]: m["eval_sim"] for m in measurements}
    out = []
    for sim in sims.SIMULATORS:
        if sim in trained:
            out += [(f"{sim} (in-sim)", sim, "reference"), (f"{sim} -> {trained[sim]}", sim, "transfer")]
    return out


def matrix_rows(measurements: list[dict]) -> list[dict]:
    """One row per (task, method, metric): the values of every column (None: n/a; missing: not measured)."""
    by_key = {(m["task"], m["method"], m["train_sim"]): m for m in measurements}
    tasks = list(dict.fromkeys(m["task"] for m in measurements))
    methods = list(dict.fromkeys(m["method"] for m in measurements))
    rows = []
    for task in tasks:
        for method in methods:
            if not any((task, method, s) in by_key for s in sims.SIMULATORS):
                continue
            for key, condition, label, fmt in ROWS:
                values = {}
                for heading, sim, side in columns(measurements):
                    m = by_key.get((task, method, sim))
                    if m is not None:
                        values[heading] = m[side].get(key)
                rows.append({"task": task, "method": method, "condition": condition, "metric": label, "key": key,
                             "format": fmt, "values": values})
    return rows


def format_value(value, fmt: str, measured: bool = True) -> str:
    if not measured:
        return ""
    if value is None:
        return "n/a"
    return f"{100 * value:.0f}%" if fmt == "pct" else f"{value:.{fmt}}"


def markdown(measurements: list[dict]) -> str:
    headings = [h for h, _, _ in columns(measurements)]
    return markdown_table(["task", "method", "shift", "metric", *headings],
                          [[row["task"], row["method"], row["condition"], row["metric"],
                            *(format_value(row["values"].get(h), row["format"], h in row["values"]) for h in headings)]
                           for row in matrix_rows(measurements)])


def csv_text(measurements: list[dict]) -> str:
    headings = [h for h, _, _ in columns(measurements)]
    return csv_table(["task", "method", "shift", "metric", "key", *headings],
                     [[row["task"], row["method"], row["condition"], row["metric"], row["key"],
                       *("" if h not in row["values"] else "n/a" if row["values"][h] is None else f"{row['values'][h]:.6g}"
                         for h in headings)]
                      for row in matrix_rows(measurements)])


def matrix_figure(measurements: list[dict], path: Path) -> None:
    """The matrix as a heatmap, each row's colours normalised to its own range (n/a grey, blank
    where not measured), annotated with the values."""
    from matplotlib.colors import ListedColormap

    headings = [h for h, _, _ in columns(measurements)]
    rows = matrix_rows(measurements)
    shade = np.full((len(rows), len(headings)), np.nan)
    for i, row in enumerate(rows):
        values = np.array([np.nan if row["values"].get(h) is None else row["values"][h] for h in headings], float)
        finite = np.isfinite(values)
        if finite.any():
            low, high = values[finite].min(), values[finite].max()
            shade[i] = np.where(finite, (values - low) / (high - low) if high > low else 0.5, np.nan)
    fig, ax = plt.subplots(figsize=(2.0 + 1.5 * len(headings) + 3.5, 0.28 * len(rows) + 1.2))
    cmap = ListedColormap(plt.get_cmap("viridis")(np.linspace(0.15, 0.95, 256))).with_extremes(bad="0.85")
    ax.imshow(np.ma.masked_invalid(shade), cmap=cmap, vmin=0, vmax=1, aspect="auto")
    for i, row in enumerate(rows):
        for j, h in enumerate(headings):
            text = format_value(row["values"].get(h), row["format"], h in row["values"])
            ax.text(j, i, text, ha="center", va="center", fontsize=6.5, color="black")
    ax.set_xticks(range(len(headings)), headings, fontsize=8)
    ax.xaxis.tick_top()
    ax.set_yticks(range(len(rows)), [f"{r['task']} / {r['method']} / {r['condition']}: {r['metric']}" for r in rows],
                  fontsize=6.5)
    ax.set_title("cross-simulator robustness (each row coloured by its own range)", fontsize=9, pad=24)
    save(fig, path)


def write_transfer(out: str | Path, measurements: list[dict], header: str) -> str:
    """transfer.json, transfer.md, transfer.csv and the matrix figure in ``out``; returns the Markdown."""
    out = Path(out)
    body = f"{header}\n\n{markdown(measurements)}"
    write_json(out / TRANSFER_JSON, {"header": header, "pairs": sorted({m["pairs"] for m in measurements}),
                                     "columns": [h for h, _, _ in columns(measurements)],
                                     "measurements": measurements})
    write_text(out / TRANSFER_MD, body + "\n")
    write_text(out / TRANSFER_CSV, csv_text(measurements))
    matrix_figure(measurements, out / MATRIX_FIGURE)
    return body

