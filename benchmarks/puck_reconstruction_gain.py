"""What explaining the puck is worth to DRM's likelihood, in each simulator's images.

For the open SAPIEN failure of issue 3 (no DRM cell turns on the puck): if the background draws
the table under the puck, a perfect object cell gains, per image, the Gaussian log-likelihood
sum over the puck's pixels of ||x - table colour||^2 / (2 sigma^2) (Eq. 1, sigma fixed). This
prints that gain for ``--seeds`` resets of a task in PyBullet and SAPIEN, with the puck's pixel
count and colour and the table's median colour; the puck and the table are told by the
simulator's segmentation (ground truth, used here for measurement only). Compare it with what a
present cell costs in the loss: its z^what and z^where KL (``drm_discovery_probe.py`` prints
both) plus z^pres's.

    .venv/bin/python benchmarks/puck_reconstruction_gain.py --task push --sigma 0.15 0.1
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import sims


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="push")
    parser.add_argument("--seeds", type=int, default=24)
    parser.add_argument("--sigma", type=float, nargs="+", default=[0.15])
    args = parser.parse_args()
    for sim in ("pybullet", "sapien"):
        env = sims.make(args.task, sim=sim, obs_mode="rgb")
        try:
            images, segmentations = [], []
            for seed in range(args.seeds):
                obs, _ = env.reset(seed=seed)
                images.append(obs["observation"].astype(np.float32) / 255.0)
                segmentations.append(np.asarray(env.render_segmentation()).reshape(obs["observation"].shape[:2]))
            labels = env.segmentation_labels
        finally:
            env.close()
        images, segmentations = np.stack(images), np.stack(segmentations)
        puck, table = segmentations == labels["puck"], segmentations == labels["table"]
        table_colour = np.median(images[table], axis=0)
        squared = ((images - table_colour) ** 2).sum(-1)
        line = {"task": args.task, "sim": sim, "images": len(images),
                "puck_pixels": round(float(puck.reshape(len(images), -1).sum(1).mean()), 1),
                "puck_colour": [round(float(v), 3) for v in images[puck].mean(0)],
                "table_colour": [round(float(v), 3) for v in table_colour]}
        for sigma in args.sigma:
            gain = (squared * puck).reshape(len(images), -1).sum(1) / (2 * sigma**2)
            line[f"gain_nats_sigma_{sigma}"] = round(float(gain.mean()), 1)
        print(json.dumps(line), flush=True)


if __name__ == "__main__":
    main()
