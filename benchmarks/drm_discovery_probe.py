"""Does DRM's object branch turn on? Train DRM alone on a run folder's exploration images.

A diagnostic for the open failure of issue 3 (in SAPIEN no DRM cell turns on): it trains a fresh
DRM (``replan/drm.py``, Eq. 1-6) on the ``exploration.npz`` that a training run saved, with
``DRMConfig`` fields overridden on the command line, and every ``--every`` steps prints one JSON
line: cells on per image (z^pres > 0.5, ``decomposition_health``), the z^what KL of the last
batch (summed over cells weighted by their z^pres, as in the loss: near 0 when no cell is present
or the glimpses' appearance code has collapsed), how much of the red pixels (R - G > 0.3: the
pucks of ``push`` and ``pusher_1``; a colour rule, not a label) the object and robot masks cover
on 128 held-out exploration frames, and at how much of them the background itself is red (it
has drawn the puck). ``--set`` values are YAML (``bg_static_learned=false``).
``replan-bench diagnose`` scores a real
run's masks against the simulator's segmentation; this is the quick look in between.

    .venv/bin/python benchmarks/drm_discovery_probe.py runs/X/exploration.npz --sigma 0.1 \
        --steps 1500 --tag sapien-s010 --set pres_warmup_steps=1000

Measured lines are in ``benchmarks/results/drm_discovery_probe/``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import numpy as np
import torch
import yaml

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
    parser.add_argument("--set", nargs="*", default=[], metavar="FIELD=VALUE", help="DRMConfig overrides")
    args = parser.parse_args()
    torch.set_num_threads(1)
    defaults = DRMConfig()
    overrides = {k: yaml.safe_load(v) for k, v in (item.split("=", 1) for item in args.set)}
    images = np.load(args.exploration)["images"]
    rng = np.random.default_rng(0)
    torch.manual_seed(0)
    held_out = images_to_tensor(images[rng.choice(len(images), 128, replace=False)])
    drm = DRM(dataclasses.replace(defaults, sigma=args.sigma, **overrides))
    optimizers = drm.optimizers()
    red = (held_out[:, 0] - held_out[:, 1] > 0.3)[:, None]
    start, done = time.time(), 0
    while done < args.steps:
        metrics = train_drm(drm, optimizers, images, args.every, 16, rng)
        done += args.every
        drm.train(args.train_mode)
        with torch.no_grad():
            out = drm(held_out, sample=False)
        health = decomposition_health(out)
        print(json.dumps({
            "tag": args.tag, "step": done, "s": round(time.time() - start), "cells_on": round(health["cells_on"], 2),
            "red_in_obj": round(float(out.mask_objects[red].mean()), 3),
            "red_in_robot": None if out.mask_robot is None else round(float(out.mask_robot[red].mean()), 3),
            "red_drawn_by_bg": round(float((out.rgb_bg[:, :1] - out.rgb_bg[:, 1:2] > 0.3)[red].float().mean()), 3),
            "loss": round(metrics["drm/loss"], 1), "kl_what": round(metrics["drm/kl_what"], 1),
            "kl_where": round(metrics["drm/kl_where"], 1),
        }), flush=True)


if __name__ == "__main__":
    main()
