"""Does DRM read the object on the frames the trained policy produces, not only on random exploration?

DRM trains once, on random-exploration images (Algorithm 1, line 1), and is then frozen. The
policy that learns on its latent pushes the object, so its frames have the arm beside or over the
object far more often than the random frames do. This script reloads an image run (REPlan or an
ablation with DRM), labels frames with the simulator's ground truth (evaluation only: nothing
trains on the labels) and measures DRM's object latent on both distributions:

* ``random``: held-out random-exploration episodes (``rlcore.probes.collect_labelled``, the frames
  ``diagnose`` measures on);
* ``policy``: fresh episodes of the trained policy acting as in training (its exploration noise
  and the run's random actions; ``rlcore.probes.collect_labelled_policy``).

Per distribution: the object position error of the z^where that ``state_latent`` picks, through a
linear map fitted on the even random episodes (so the policy frames are read with the map that
holds on the data DRM trained on), on all frames and on those where the object shows (at least one
pixel of it in the segmentation) and where it shows in full (at least ``--full-px`` of the pixels
it has when nothing hides it); the share of frames where it shows; the chosen cell's hit rate;
and the same error binned by the end effector's planar distance to the object.

``policy (held)`` rows read the same policy frames as REPlan's episodes do, step by step
(``encode_step``): an object DRM does not see in a frame keeps its last seen z^where
(``drm.hold_unseen_objects``). A run from before that option has no appearance radius; its
appearance is fitted again on 512 of its exploration images, as a new run's is.

With ``--finetune-steps S`` a copy of the run's DRM trains S more steps on the run's exploration
images mixed with the frames of further policy episodes (``--finetune-episodes``, their own seeds,
never the measured ones; ``--policy-share`` of each batch), its object appearance is fitted again
on the mix, and the same frames are measured again: whether DRM can read the policy's frames when
it has seen such frames (the online representation training of RIG and Skew-Fit), or whether the
object is simply hidden there.

    OMP_NUM_THREADS=1 .venv/bin/python experiments/drm_policy_frames.py RUN [RUN ...] --csv OUT.csv \
        [--episodes 16] [--finetune-steps 1000]

One CSV row per (run, DRM, frames, bin), and the rows on stdout. A run being trained can be read
(nothing in the folder is written).
"""

from __future__ import annotations

import argparse
import copy
import csv
import dataclasses
import sys

import numpy as np

from harness.run_folder import RunFolder
from harness.train import load_trained, make_envs
from replan.diagnostics import held_object_latents
from replan.drm import train_drm
from rlcore.conv import images_to_tensor
from rlcore.probes import (
    DIAGNOSE_SEED,
    cell_hit_rate,
    collect_labelled,
    collect_labelled_policy,
    linear_probe_error,
)

POLICY_SEED = 81_000  # away from training, evaluation, diagnose's and the other scripts' seeds
FINETUNE_SEED = 82_000
BINS_M = (0.0, 0.06, 0.12, np.inf)  # end effector to object, planar: touching, beside, away
FIELDS = ["run", "drm", "frames", "ee_object_m", "n", "visible_share", "error_m", "error_visible_m",
          "error_full_m", "cell_hit_rate"]


def object_latents(method, images: np.ndarray, batch: int = 128) -> np.ndarray:
    """The object part (every object's z^where x, y) of the state latent, unscaled."""
    n = method.spec.n_objects
    return np.concatenate([method.drm.state_latent(images_to_tensor(images[i: i + batch]), n).numpy()
                           for i in range(0, len(images), batch)])[:, -2 * n:]


def measure(method, random: dict, policy: dict, full_px: float) -> list[dict]:
    """Rows of scores for the random and the policy frames (each frame on its own, and held), all
    and per distance bin."""
    fit = np.r_[random["episode"] % 2 == 0, np.zeros(2 * len(policy["images"]), dtype=bool)]
    features = np.concatenate([object_latents(method, random["images"]), object_latents(method, policy["images"]),
                               held_object_latents(method, policy)])
    targets = np.concatenate([random["object_xy"], policy["object_xy"], policy["object_xy"]])
    full = full_px * np.median(random["object_pixels"][random["object_pixels"].min(1) > 0], axis=0)
    rows = []
    for frames, data, offset in (("random", random, 0), ("policy", policy, len(random["images"])),
                                 ("policy (held)", policy, len(random["images"]) + len(policy["images"]))):
        own = np.zeros(len(fit), dtype=bool)
        own[offset: offset + len(data["images"])] = True
        if frames == "random":
            own &= ~fit  # the odd episodes: the map was fitted on the even ones
        distance = np.linalg.norm(data["ee_xy"][:, None] - data["object_xy"].reshape(len(data["images"]), -1, 2),
                                  axis=-1).min(1)
        visible = (data["object_pixels"] > 0).all(1)
        shown = (data["object_pixels"] >= full).all(1)
        for low, high in [(BINS_M[0], BINS_M[-1]), *zip(BINS_M[:-1], BINS_M[1:])]:
            keep = (distance >= low) & (distance < high)
            if frames == "random":
                keep &= data["episode"] % 2 == 1
            if not keep.any():
                continue
            where = np.zeros(len(fit), dtype=bool)
            where[offset: offset + len(data["images"])] = keep
            row = {"frames": frames, "ee_object_m": "all" if high == np.inf and low == 0 else f"{low:.2f}-{high:.2f}",
                   "n": int(keep.sum()), "visible_share": round(float(visible[keep].mean()), 3),
                   "error_m": round(linear_probe_error(features, targets, fit, measure=where), 4)}
            for name, mask in (("error_visible_m", visible), ("error_full_m", shown)):
                on = np.zeros(len(fit), dtype=bool)
                on[offset: offset + len(data["images"])] = keep & mask
                row[name] = round(linear_probe_error(features, targets, fit, measure=on), 4) if on.any() else ""
            row["cell_hit_rate"] = round(cell_hit_rate(features[offset: offset + len(data["images"])][keep],
                                                       data["objects"][keep]), 3)
            rows.append(row)
    return rows


def finetuned(method, config, scene, run: str, steps: int, episodes: int, policy_share: float):
    """A copy of the method whose DRM trained ``steps`` more on exploration and policy images."""
    exploration = np.load(RunFolder(run).path / "exploration.npz")["images"]
    envs = make_envs(dataclasses.replace(config, num_envs=1), scene)
    try:
        extra = collect_labelled_policy(envs, method, episodes, FINETUNE_SEED, config, every=1)["images"]
    finally:
        envs.close()
    tuned = copy.deepcopy(method)
    for p in tuned.drm.parameters():
        p.requires_grad_(True)
    tuned.drm.train()
    rng = np.random.default_rng(FINETUNE_SEED)
    batch = config.budget.representation_batch
    per_policy = max(1, round(batch * policy_share))
    optimizers = tuned.drm.optimizers()
    for _ in range(steps):  # each batch: exploration images and policy images in the set share
        mix = np.concatenate([exploration[rng.choice(len(exploration), batch - per_policy)],
                              extra[rng.choice(len(extra), per_policy)]])
        train_drm(tuned.drm, optimizers, mix, 1, batch, rng)
    tuned._freeze()
    sample = np.concatenate([exploration[rng.choice(len(exploration), 256)], extra[rng.choice(len(extra), 256)]])
    tuned.drm.fit_object_appearance(images_to_tensor(sample))
    return tuned


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("runs", nargs="+", help="image run folders with a DRM and a checkpoint")
    parser.add_argument("--csv", default=None, help="write the rows here")
    parser.add_argument("--episodes", type=int, default=16, help="policy episodes measured (every step of each)")
    parser.add_argument("--random-episodes", type=int, default=32, help="random-exploration episodes (10 frames each)")
    parser.add_argument("--full-px", type=float, default=0.8,
                        help="'shows in full': this share of the object's median visible pixels on random frames")
    parser.add_argument("--finetune-steps", type=int, default=0, help="also a DRM trained this many more steps")
    parser.add_argument("--finetune-episodes", type=int, default=40, help="policy episodes whose frames it trains on")
    parser.add_argument("--policy-share", type=float, default=0.5, help="policy frames' share of each batch")
    args = parser.parse_args()
    rows = []
    for run in args.runs:
        config, scene, method = load_trained(run)
        if not hasattr(method, "drm") or not method.spec.n_objects:
            sys.exit(f"{run}: give an image run with DRM (REPlan or one of its ablations) on a task with objects")
        envs = make_envs(dataclasses.replace(config, num_envs=1), scene)
        try:
            random = collect_labelled(envs.envs[0], args.random_episodes, DIAGNOSE_SEED)
            policy = collect_labelled_policy(envs, method, args.episodes, POLICY_SEED, config, every=1)
        finally:
            envs.close()
        if not np.isfinite(float(method.drm.object_what_radius)):  # a run from before the appearance radius
            exploration = np.load(RunFolder(run).path / "exploration.npz")["images"]
            sample = exploration[np.random.default_rng(0).choice(len(exploration), 512, replace=False)]
            method.drm.fit_object_appearance(images_to_tensor(sample))
        method.config = dataclasses.replace(method.config,
                                            drm=dataclasses.replace(method.config.drm, hold_unseen_objects=True))
        drms = [("run", method)]
        if args.finetune_steps:
            drms.append((f"finetuned {args.finetune_steps}", finetuned(method, config, scene, run, args.finetune_steps,
                                                                   args.finetune_episodes, args.policy_share)))
        for name, m in drms:
            for row in measure(m, random, policy, args.full_px):
                rows.append({"run": run.rstrip("/").split("/")[-1], "drm": name, **row})
                print(" ".join(f"{k}={rows[-1][k]}" for k in FIELDS), flush=True)
    if args.csv:
        from rlcore.atomic import atomic_path

        with atomic_path(args.csv) as tmp, open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=FIELDS)
            writer.writeheader()
            writer.writerows(rows)


if __name__ == "__main__":
    main()
