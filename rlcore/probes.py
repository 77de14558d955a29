"""Ground-truth probes of a trained model, for evaluation only (no learned module ever trains on
these labels): labelled held-out frames, mask IoU, linear position probes, cell hit rates, and
fresh rollouts of a trained policy.

The labelled frames are random-exploration episodes from seed ``DIAGNOSE_SEED`` (every method
is measured on the same frames); the linear probes fit on the even episodes and measure on the
odd ones, with a Huber loss so the few frames where the probed cell is not the object (the puck
hidden under the gripper) do not bend the map.
"""

from __future__ import annotations

import numpy as np

from rlcore.exploration import StickyRandomActions
from rlcore.rollouts import run_episodes

DIAGNOSE_SEED = 12345  # the held-out episodes every method's diagnostics (and transfer) measure on
POLICY_EPISODES = 4  # fresh episodes of the trained policy for REM's accuracy and the subgoal figure


def collect_labelled(env, episodes: int, seed: int, every: int | None = None) -> dict[str, np.ndarray]:
    """Random-exploration images with their robot/object masks, object positions and each goal
    object's visible pixel count, every ``every`` steps (default: 10 frames an episode), and the
    episode each frame comes from."""
    labels = env.unwrapped.segmentation_labels
    scene = env.unwrapped.scene
    every = every or max(1, scene.horizon // 10)
    goal_objects = [n for n in scene.goal_targets if n != "ee"]
    policy = StickyRandomActions(1, env.action_space.shape[0], np.random.default_rng(seed))
    images, robot, objects, pixels, xy, episode_of = [], [], [], [], [], []
    for episode in range(episodes):
        env.reset(seed=seed * 10_000 + episode)
        for t in range(scene.horizon):
            if t % every == 0:
                seg = env.unwrapped.render_segmentation()
                images.append(env.unwrapped.render_rgb())
                robot.append(seg == labels["robot"])
                objects.append(np.isin(seg, [labels[n] for n in goal_objects]))
                pixels.append([int((seg == labels[n]).sum()) for n in goal_objects])
                xy.append([env.unwrapped.object_position(n)[:2] for n in goal_objects])
                episode_of.append(episode)
            env.step(policy()[0])
    return {"images": np.stack(images), "robot": np.stack(robot), "objects": np.stack(objects),
            "object_pixels": np.asarray(pixels, dtype=np.int64).reshape(len(images), len(goal_objects)),
            "object_xy": np.asarray(xy, dtype=np.float64).reshape(len(images), -1),
            "episode": np.asarray(episode_of)}


def object_position_scores(features: np.ndarray, data: dict[str, np.ndarray]) -> dict[str, float]:
    """The objects' planar positions read from ``features`` by a linear map fitted on the even
    episodes and measured on the odd ones (the object barely moves within an episode, so a split
    by episode tests positions the map was not fitted on), next to a probe that ignores the image.

    Where ``data`` counts each object's visible pixels (``collect_labelled``), also the share of
    the measured frames in which every goal object shows, and the same probe's error on those
    frames alone: no encoder of a single frame can place an object the arm hides, so the first
    error counts hidden frames and the second says how well the visible ones are read."""
    fit = data["episode"] % 2 == 0
    scores = {"object_position_error_m": linear_probe_error(features, data["object_xy"], fit),
              # what the error above must beat to mean anything (pusher_1's puck starts in a narrow strip)
              "object_position_spread_m": linear_probe_error(np.zeros((len(features), 0)), data["object_xy"], fit)}
    if "object_pixels" in data:
        visible = (data["object_pixels"] > 0).all(axis=1)
        scores["object_visible_share"] = float(visible[~fit].mean())
        if (visible & ~fit).any():
            scores["object_position_error_visible_m"] = linear_probe_error(features, data["object_xy"], fit,
                                                                           measure=visible & ~fit)
    return scores


def iou(pred: np.ndarray, truth: np.ndarray) -> float:
    union = np.logical_or(pred, truth).sum()
    return float(np.logical_and(pred, truth).sum() / union) if union else 1.0


def linear_probe_error(features: np.ndarray, targets: np.ndarray, fit: np.ndarray | None = None,
                       measure: np.ndarray | None = None) -> float:
    """Mean Euclidean error (per object) on the frames in ``measure`` (default: those outside
    ``fit``; ``fit`` defaults to the first half) of a linear map fitted on the frames in ``fit``:
    Huber regression per coordinate, or the mean position when there are no features."""
    from sklearn.linear_model import HuberRegressor

    if fit is None:
        fit = np.arange(len(features)) < len(features) // 2
    measure = ~fit if measure is None else measure
    if features.shape[1] == 0:
        predicted = np.broadcast_to(targets[fit].mean(0), targets[measure].shape)
    else:
        predicted = np.stack([HuberRegressor(alpha=0.0, max_iter=1000).fit(features[fit], targets[fit, j])
                              .predict(features[measure]) for j in range(targets.shape[1])], axis=1)
    residual = (predicted - targets[measure]).reshape(int(measure.sum()), -1, 2)
    return float(np.linalg.norm(residual, axis=-1).mean())


def cell_hit_rate(centres: np.ndarray, object_masks: np.ndarray, tolerance_px: int = 2) -> float:
    """Fraction of frames whose chosen cell centres ((x, y) pairs in [-1, 1]) all lie on the objects'
    ground-truth mask (B,H,W), dilated by ``tolerance_px``."""
    from scipy.ndimage import binary_dilation

    size = object_masks.shape[-1]
    pixels = np.clip(np.round((centres.reshape(len(centres), -1, 2) + 1) / 2 * size - 0.5), 0, size - 1).astype(int)
    structure = np.ones((1, 2 * tolerance_px + 1, 2 * tolerance_px + 1), dtype=bool)
    zone = binary_dilation(object_masks, structure=structure)
    hits = zone[np.arange(len(zone))[:, None], pixels[..., 1], pixels[..., 0]]
    return float(hits.all(axis=1).mean())


def policy_rollouts(method, envs, seed: int, episodes: int, explore: bool = False, random_action_p: float = 0.0,
                    random_action_scheme: str = "epsilon", random_action_hold: tuple[int, int] = (5, 14)):
    """Fresh episodes of the trained policy on seeds the run never trained or evaluated on, the
    first one recorded; and the generator that drove them. Evaluation mode by default; with
    ``explore`` (and the run's ``random_action_p``) the policy acts as it did while training."""
    rng = np.random.default_rng(seed)
    horizon = envs.envs[0].unwrapped.scene.horizon
    with method.seeded_acting(seed):
        rollouts = [run_episodes(envs, method, [seed + e], horizon, explore=explore, random_actions=False,
                                 random_action_p=random_action_p, rng=rng, record=e == 0,
                                 random_action_scheme=random_action_scheme, random_action_hold=random_action_hold)
                    for e in range(episodes)]
    return rollouts, rng
