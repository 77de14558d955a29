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

from rlcore.exploration import PolicyRandomActions, StickyRandomActions
from rlcore.rollouts import run_episodes

DIAGNOSE_SEED = 12345  # the held-out episodes every method's diagnostics (and transfer) measure on
POLICY_EPISODES = 4  # fresh episodes of the trained policy for REM's accuracy and the subgoal figure


def collect_labelled(env, episodes: int, seed: int, every: int | None = None) -> dict[str, np.ndarray]:
    """Random-exploration images with their robot/object masks, object positions, the end
    effector's planar position and each goal object's visible pixel count, every ``every`` steps
    (default: 10 frames an episode), and the episode each frame comes from."""
    scene = env.unwrapped.scene
    every = every or max(1, scene.horizon // 10)
    policy = StickyRandomActions(1, env.action_space.shape[0], np.random.default_rng(seed))
    frames = _LabelledFrames(env.unwrapped)
    for episode in range(episodes):
        env.reset(seed=seed * 10_000 + episode)
        for t in range(scene.horizon):
            if t % every == 0:
                frames.add(episode)
            env.step(policy()[0])
    return frames.arrays()


def collect_labelled_policy(envs, method, episodes: int, seed: int, config, every: int = 1) -> dict[str, np.ndarray]:
    """``collect_labelled``'s labelled frames from fresh episodes of a trained method acting as in
    training (its exploration noise and the run's random actions, ``config.random_action_*``), on
    a one-environment vector env, every ``every`` steps (default: all); seeds ``seed + e``."""
    env = envs.envs[0].unwrapped
    horizon = env.scene.horizon
    rng = np.random.default_rng(seed)
    frames = _LabelledFrames(env)
    with method.seeded_acting(seed):
        for episode in range(episodes):
            obs, _ = envs.reset(seed=[seed + episode])
            z = method.encode(obs["observation"])
            method.start_episodes(z, method.encode(np.stack(envs.get_attr("goal_observation"))), True)
            randomise = PolicyRandomActions(config.random_action_scheme, config.random_action_p, 1, rng,
                                            config.random_action_hold)
            for t in range(horizon):
                if t % every == 0:
                    frames.add(episode)
                action, _ = method.act(z, t, True, rng)
                obs, *_ = envs.step(randomise(action))
                z = method.encode_step(obs["observation"], z)
    return frames.arrays()


class _LabelledFrames:
    """The frames of ``collect_labelled*`` with their ground truth, gathered one at a time."""

    def __init__(self, env):
        self.env, self.labels = env, env.segmentation_labels
        self.goal_objects = [n for n in env.scene.goal_targets if n != "ee"]
        self.columns = {k: [] for k in ("images", "robot", "objects", "object_pixels", "object_xy", "ee_xy", "episode")}

    def add(self, episode: int) -> None:
        env, labels, c = self.env, self.labels, self.columns
        seg = env.render_segmentation()
        c["images"].append(env.render_rgb())
        c["robot"].append(seg == labels["robot"])
        c["objects"].append(np.isin(seg, [labels[n] for n in self.goal_objects]))
        c["object_pixels"].append([int((seg == labels[n]).sum()) for n in self.goal_objects])
        c["object_xy"].append([env.object_position(n)[:2] for n in self.goal_objects])
        c["ee_xy"].append(env.ee_position()[:2])
        c["episode"].append(episode)

    def arrays(self) -> dict[str, np.ndarray]:
        c, n, k = self.columns, len(self.columns["images"]), len(self.goal_objects)
        return {"images": np.stack(c["images"]), "robot": np.stack(c["robot"]), "objects": np.stack(c["objects"]),
                "object_pixels": np.asarray(c["object_pixels"], dtype=np.int64).reshape(n, k),
                "object_xy": np.asarray(c["object_xy"], dtype=np.float64).reshape(n, -1),
                "ee_xy": np.asarray(c["ee_xy"], dtype=np.float64).reshape(n, 2),
                "episode": np.asarray(c["episode"])}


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
