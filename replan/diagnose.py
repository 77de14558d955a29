"""Measuring whether DRM decomposes a scene, against the simulator's ground truth (evaluation only).

DRM never sees these labels while it trains. Here, on held-out random-exploration images:

- robot IoU: DRM's robot mask (> 0.5) against the ``robot`` segmentation;
- object IoU: DRM's object mask (> 0.5) against the union of the task's goal objects;
- object position error: a linear map (least squares, with bias) from the objects' z^where
  centres to their planar positions, fitted on one half of the images and measured on the other,
  in metres (mean Euclidean error), next to the error of a probe that ignores the image;
- reconstruction error: mean squared error per pixel, images in [0, 1].
"""

from __future__ import annotations

import numpy as np
import torch

from replan.drm import DRM, images_to_tensor
from replan.exploration import StickyRandomActions


def collect_labelled(env, episodes: int, seed: int, every: int = 2) -> dict[str, np.ndarray]:
    """Random-exploration images with their robot/object masks and object positions, every ``every`` steps."""
    labels = env.unwrapped.segmentation_labels
    scene = env.unwrapped.scene
    goal_objects = [n for n in scene.goal_targets if n != "ee"]
    policy = StickyRandomActions(1, env.action_space.shape[0], np.random.default_rng(seed))
    images, robot, objects, xy = [], [], [], []
    for episode in range(episodes):
        env.reset(seed=seed * 10_000 + episode)
        for t in range(scene.horizon):
            if t % every == 0:
                seg = env.unwrapped.render_segmentation()
                images.append(env.unwrapped.render_rgb())
                robot.append(seg == labels["robot"])
                objects.append(np.isin(seg, [labels[n] for n in goal_objects]))
                xy.append([env.unwrapped.object_position(n)[:2] for n in goal_objects])
            env.step(policy()[0])
    return {"images": np.stack(images), "robot": np.stack(robot), "objects": np.stack(objects),
            "object_xy": np.asarray(xy, dtype=np.float64).reshape(len(images), -1)}


def _iou(pred: np.ndarray, truth: np.ndarray) -> float:
    union = np.logical_or(pred, truth).sum()
    return float(np.logical_and(pred, truth).sum() / union) if union else 1.0


@torch.no_grad()
def drm_scores(drm: DRM, data: dict[str, np.ndarray], n_objects: int, batch: int = 64) -> dict[str, float]:
    robot, objects, mse, latents = [], [], [], []
    for i in range(0, len(data["images"]), batch):
        x = images_to_tensor(data["images"][i: i + batch])
        out = drm.encode(x)
        robot.append(out.mask_robot[:, 0].numpy() > 0.5)
        objects.append(out.mask_objects[:, 0].numpy() > 0.5)
        mse.append(((out.recon - x) ** 2).mean(dim=(1, 2, 3)).numpy())
        latents.append(drm.state_latent(x, n_objects).numpy())
    robot, objects, latents = np.concatenate(robot), np.concatenate(objects), np.concatenate(latents)
    scores = {
        "robot_iou": _iou(robot, data["robot"]),
        "object_iou": _iou(objects, data["objects"]) if n_objects else float("nan"),
        "reconstruction_mse": float(np.concatenate(mse).mean()),
    }
    if n_objects:
        where = latents[:, -2 * n_objects:]
        scores["object_position_error_m"] = linear_probe_error(where, data["object_xy"])
        # the same error for a probe that ignores the image (predicts the mean position): what the
        # error above must beat to mean anything (pusher_1's puck starts in a narrow strip)
        scores["object_position_spread_m"] = linear_probe_error(np.zeros((len(where), 0)), data["object_xy"])
    return scores


def linear_probe_error(features: np.ndarray, targets: np.ndarray) -> float:
    """Mean Euclidean error (per object) of a least-squares linear map fitted on the first half."""
    half = len(features) // 2
    design = np.hstack([features, np.ones((len(features), 1))])
    weights, *_ = np.linalg.lstsq(design[:half], targets[:half], rcond=None)
    residual = (design[half:] @ weights - targets[half:]).reshape(len(features) - half, -1, 2)
    return float(np.linalg.norm(residual, axis=-1).mean())


def diagnose_run(run: str, episodes: int = 4, seed: int = 12345) -> dict:
    """DRM's scores for a run folder's trained model, on fresh held-out episodes of its task and simulator."""

    import yaml

    import sims
    from replan.config import config_from_dict
    from replan.figures import drm_decomposition
    from replan.run_folder import CHECKPOINT, CONFIG, RunFolder, write_json
    from replan.train import RunError, env_spec, make_method, task_scene

    folder = RunFolder(run)
    if not (folder.path / CONFIG).is_file() or not folder.has_checkpoint():
        raise RunError(f"{run} is not a run folder with a checkpoint ({CONFIG} and {CHECKPOINT}); "
                       "train one with `replan-bench --task ... --out FOLDER` first")
    config = config_from_dict(yaml.safe_load((folder.path / CONFIG).read_text()))
    scene = task_scene(config)
    spec = env_spec(scene, config)
    method = make_method(config, spec)
    checkpoint = folder.load_checkpoint()
    method.load_state_dict(checkpoint["method"])
    env = sims.make(scene, sim=config.sim, obs_mode="rgb", image_size=config.budget.image_size)
    try:
        data = collect_labelled(env, episodes, seed=seed, every=5)
    finally:
        env.close()
    scores = drm_scores(method.drm, data, spec.n_objects)
    scores.update({"images": len(data["images"]), "representation_step": checkpoint["state"]["representation_step"],
                   "task": config.task, "sim": config.sim})
    write_json(folder.path / "diagnose.json", scores)
    pick = np.linspace(0, len(data["images"]) - 1, 4).astype(int)
    drm_decomposition(method.drm, data["images"][pick], folder.figures / "drm_decomposition_heldout.png")
    return scores
