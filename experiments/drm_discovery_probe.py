"""Does DRM's object branch turn on? Train DRM alone on a run folder's exploration images.

Question: why does DRM find the puck from scratch in PyBullet's images and not in SAPIEN's, and
which settings make it? Measured answer (2026-12-14 to 2026-12-20; every line in
``results/drm_discovery_probe.csv``, the settings per tag in ``docs/results.md``, "DRM object
discovery"): at the defaults (sigma 0.15) no cell turns on the puck in SAPIEN's images, the glimpses'
appearance code collapsing by step 500; not with longer warm-ups, larger or cell-sized boxes, an 8 x 8
grid, a frozen background, SAPIEN's images brightened to PyBullet's table, or free bits on z^what.
SAPIEN's loss does pay for the puck (74 nats per image) and a DRM that found it in PyBullet keeps it
on SAPIEN's images: what fails is finding it. Sigma 0.1 with a 400-step where warm-up finds it in
SAPIEN's ``push`` images (step 1,000, both probe seeds); on ``pusher_1``'s it takes sigma 0.07 and
then depends on the draw (2 of 3 probe seeds). In PyBullet at the defaults, too, discovery is a draw:
3 of 8 weight draws on seed 1's images with the puck in its goal region three times in four, 1 of 7
at the default one in two. Hence ``drm.restarts`` (a fresh draw when no object is found at a check).

A diagnostic for the open failure of issue 3 (in SAPIEN no DRM cell turns on): it trains a fresh
DRM (``replan/drm.py``, Eq. 1-6) on the ``exploration.npz`` that a training run saved, with
``DRMConfig`` fields overridden on the command line, and every ``--every`` steps prints one JSON
line: cells on per image (z^pres > 0.5, ``decomposition_health``), the z^what KL of the last
batch (summed over cells weighted by their z^pres, as in the loss: near 0 when no cell is present
or the glimpses' appearance code has collapsed), how much of the red pixels (R - G > 0.3: the
pucks of ``push`` and ``pusher_1``; a colour rule, not a label) the object and robot masks cover
on 128 held-out exploration frames, and at how much of them the background itself is red (it
has drawn the puck). ``--set`` values are YAML (``bg_static_learned=false``).

``--per-cell`` adds, per (frame, cell) of the held-out frames, the z^what KL of the cell's glimpse
(its posterior means and spreads, every cell counted whether present or not) split by what lies in
the cell's box: robot pixels that the robot mask (> 0.5) misses, and red pixels. Robot pixels are
told without labels, as the pixels more than 0.1 (summed over channels) off the exploration
images' median that are not red: in ``pusher_1``'s PyBullet images this finds the ground-truth
robot mask (recall 0.99998, precision 1.0), as nothing but the robot and the puck ever
moves there; in SAPIEN's it is the same rule.
``--init RUN`` starts from that run's trained DRM (fresh optimisers, the static background restarted
at the given images' median): does a decomposition found elsewhere survive training on these images?
``replan-bench diagnose`` scores a real
run's masks against the simulator's segmentation; this is the quick look in between.

    .venv/bin/python experiments/drm_discovery_probe.py runs/X/exploration.npz --sigma 0.1 \
        --steps 1500 --tag sapien-s010 --set pres_warmup_steps=1000

``exploration.npz`` is written by ``replan-bench train`` into its run folder (stop it after its
exploration stage to probe the images alone). One JSON line per measurement on stdout;
``experiments/collect.py lines`` makes a CSV of them.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np
import torch
import torch.nn.functional as F
import yaml
from torch.distributions import Normal, kl_divergence

from harness.drm_warm_start import WarmStartError, load_drm_source, warm_start
from replan.drm import DRM, DRMConfig, decomposition_health, images_to_tensor, train_drm


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("exploration", help="a run folder's exploration.npz")
    parser.add_argument("--sigma", type=float, default=DRMConfig().sigma)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--every", type=int, default=250)
    parser.add_argument("--tag", default="probe")
    parser.add_argument("--train-mode", action="store_true",
                        help="measure as training sees it: the warm-ups on (every cell present, every box opaque)")
    parser.add_argument("--per-cell", action="store_true",
                        help="also split the glimpses' z^what KL by what their boxes hold (missed robot pixels, red pixels)")
    parser.add_argument("--init", metavar="RUN_FOLDER",
                        help="start from this training run's DRM instead of a fresh one (its background restarted "
                             "at these images' median); prints a step-0 line first")
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="DRMConfig overrides")
    parser.add_argument("--seed", type=int, default=0, help="torch seed (DRM initialisation and batches)")
    parser.add_argument("--save", metavar="PATH", help="write the trained DRM (config and state dict) here at the end")
    args = parser.parse_args()
    torch.set_num_threads(1)
    defaults = DRMConfig()
    overrides = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.set)}
    images = np.load(args.exploration)["images"]
    rng = np.random.default_rng(0)
    torch.manual_seed(args.seed)
    held_out = images_to_tensor(images[rng.choice(len(images), 128, replace=False)])
    drm = DRM(dataclasses.replace(defaults, sigma=args.sigma, **overrides), train_steps=args.steps)
    optimizers = drm.optimizers()
    red = (held_out[:, 0] - held_out[:, 1] > 0.3)[:, None]
    median = images_to_tensor(np.median(images[::4], axis=0, keepdims=True).astype(np.uint8))
    robot = ((held_out - median).abs().sum(1, keepdim=True) > 0.1) & ~red
    if args.init:
        start_from_run(drm, args.init, images)
    start, done = time.time(), 0
    measure = dict(drm=drm, held_out=held_out, red=red, robot=robot, train_mode=args.train_mode, per_cell=args.per_cell)
    if args.init:
        print(json.dumps({"tag": args.tag, "step": 0, "s": 0, **held_out_line(**measure)}), flush=True)
    while done < args.steps:
        metrics = train_drm(drm, optimizers, images, args.every, 16, rng)
        done += args.every
        print(json.dumps({
            "tag": args.tag, "step": done, "s": round(time.time() - start), **held_out_line(**measure),
            "loss": round(metrics["drm/loss"], 1), "kl_what": round(metrics["drm/kl_what"], 1),
            "kl_where": round(metrics["drm/kl_where"], 1),
        }), flush=True)
    if args.save:
        torch.save({"config": dataclasses.asdict(drm.config), "state_dict": drm.state_dict()}, args.save)


def start_from_run(drm: DRM, run_folder: str, images: np.ndarray) -> None:
    """A training run's DRM (``harness/drm_warm_start.py``, as ``drm_init_from`` starts one): the
    glimpses, the robot branch and the step count (so the warm-ups and annealing are over) are the
    run's; the static background starts again at these images' median."""
    try:
        source = load_drm_source(run_folder, drm.config)
    except WarmStartError as exc:
        raise SystemExit(str(exc)) from None
    warm_start(drm, source, images, np.random.default_rng(1))


@torch.no_grad()
def held_out_line(drm: DRM, held_out: torch.Tensor, red: torch.Tensor, robot: torch.Tensor, train_mode: bool,
                  per_cell: bool) -> dict:
    drm.train(train_mode)
    out = drm(held_out, sample=False)
    drm.train(True)
    return {
        "cells_on": round(decomposition_health(out)["cells_on"], 2),
        "red_in_obj": round(float(out.mask_objects[red].mean()), 3),
        "red_in_robot": None if out.mask_robot is None else round(float(out.mask_robot[red].mean()), 3),
        "red_drawn_by_bg": round(float((out.rgb_bg[:, :1] - out.rgb_bg[:, 1:2] > 0.3)[red].float().mean()), 3),
        **(glimpse_kl_by_content(drm, held_out, robot, out.mask_robot, red) if per_cell else {}),
    }


@torch.no_grad()
def glimpse_kl_by_content(drm: DRM, images: torch.Tensor, robot: torch.Tensor, mask_robot: torch.Tensor,
                          red: torch.Tensor) -> dict:
    """Mean z^what KL per (frame, cell), for the cells whose box holds missed robot / red pixels
    and for the others, the share of cells that hold them, and the share of robot pixels missed."""
    missed_robot = robot & (mask_robot < 0.5)
    B, N, g = images.shape[0], drm.n_cells, drm.config.glimpse_px
    where_params = drm.head_where(drm.obj_encoder(images)).flatten(2).transpose(1, 2)
    where = drm._where(where_params[..., :4])
    mu, std = drm.glimpse_encoder(drm._glimpses(images, where))
    kl = kl_divergence(Normal(mu, std), Normal(0.0, 1.0)).sum(-1).view(B, N)
    grid_back = F.affine_grid(drm._theta_inverse(where.reshape(B * N, 4)), (B * N, 1, *images.shape[2:]),
                              align_corners=False)
    box = F.grid_sample(torch.ones(B * N, 1, g, g), grid_back, align_corners=False).view(B, N, *images.shape[2:]) > 0.5
    result = {"robot_missed": round(float(missed_robot.sum() / robot.sum().clamp(min=1)), 3)}
    for name, pixels in (("missed_robot", missed_robot), ("red", red)):
        holds = (box & pixels).flatten(2).any(-1)
        result[f"cells_with_{name}"] = round(float(holds.float().mean()), 3)
        result[f"kl_what_cell_{name}"] = round(float(kl[holds].mean()), 2) if holds.any() else None
        result[f"kl_what_cell_no_{name}"] = round(float(kl[~holds].mean()), 2)
    return result


if __name__ == "__main__":
    main()
