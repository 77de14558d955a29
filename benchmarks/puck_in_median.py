"""Is the puck part of DRM's starting background? A check on a run's exploration images.

DRM's static background starts at the per-pixel median of the exploration images
(``replan.drm.start_background``). With ``exploration_object_starts: start_or_goal`` each
exploration episode starts the puck, on a coin flip, at the task's start or at a free point of its
goal region, and random actions often leave it where it started. When the start-spot episodes
are the majority, the puck sits at its start in about half of all frames, and the median, so the
background DRM starts from, has the puck drawn in. This script prints, per ``exploration.npz``,
how many pixels of the median (of every fourth image; ``start_background`` takes 512 random
ones, and the probes' ``red_drawn_by_bg`` shows DRM's first background red there too) are red
(R - G > 0.3: the pucks of ``push`` and ``pusher_1``; a colour rule, not a label), how many
episodes start the puck at its most common first position (within 1.5 px), and in what share of
all frames it is there. ``--keep-start N --out PATH`` writes the same images with only the first
N start-spot episodes kept (and every other episode, or the first ``--keep-other M``), for
``benchmarks/drm_discovery_probe.py``.

    .venv/bin/python benchmarks/puck_in_median.py runs/*/exploration.npz
    .venv/bin/python benchmarks/puck_in_median.py runs/X/exploration.npz --keep-start 8 --out /tmp/fewstart.npz

Measured lines are in ``benchmarks/results/drm_discovery_probe/``.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

SPOT_PX = 1.5


def red_mask(images: np.ndarray) -> np.ndarray:
    rgb = images.astype(np.float32) / 255.0
    return rgb[..., 0] - rgb[..., 1] > 0.3


def red_px_in_median(images: np.ndarray) -> int:
    """Red pixels of the per-pixel median of every fourth of the uint8 (N, H, W, 3) ``images``."""
    return int(red_mask(np.median(images[::4], axis=0).astype(np.uint8)).sum())


def puck_centres(red: np.ndarray) -> np.ndarray:
    """(..., H, W) red masks -> (..., 2) centroids (x, y) in pixels."""
    ys, xs = np.mgrid[: red.shape[-2], : red.shape[-1]]
    count = red.sum((-2, -1)).clip(min=1)
    return np.stack([(red * xs).sum((-2, -1)) / count, (red * ys).sum((-2, -1)) / count], -1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("exploration", nargs="+", help="exploration.npz files of run folders")
    parser.add_argument("--horizon", type=int, default=200, help="the task's episode length (pusher_1: 200)")
    parser.add_argument("--keep-start", type=int, help="keep only this many start-spot episodes ...")
    parser.add_argument("--keep-other", type=int, help="... and this many of the others (default: all)")
    parser.add_argument("--out", help="... and write the images here (one input file only)")
    args = parser.parse_args()
    if (args.keep_start is None) != (args.out is None) or (args.out and len(args.exploration) != 1):
        raise SystemExit("--keep-start and --out go together, with one exploration file")
    for path in args.exploration:
        images = np.load(path)["images"]
        frames = args.horizon + 1
        if len(images) % frames:
            raise SystemExit(f"{path}: {len(images)} images are not whole episodes of {frames} frames (--horizon)")
        episodes = images.reshape(-1, frames, *images.shape[1:])
        red = red_mask(episodes)
        centres = puck_centres(red)
        first = centres[:, 0]
        near = np.linalg.norm(first[:, None] - first[None], axis=-1) < SPOT_PX
        spot = first[near.sum(1).argmax()]
        starts_there = np.linalg.norm(first - spot, axis=-1) < SPOT_PX
        print(json.dumps({
            "exploration": path, "episodes": len(episodes), "red_px_in_median": red_px_in_median(images),
            "episodes_starting_at_start_spot": int(starts_there.sum()),
            "frames_puck_at_start_spot": round(float((np.linalg.norm(centres - spot, axis=-1) < SPOT_PX).mean()), 3),
        }), flush=True)
        if args.out:
            keep = np.sort(np.concatenate([np.flatnonzero(starts_there)[: args.keep_start],
                                           np.flatnonzero(~starts_there)[: args.keep_other]]))
            subset = episodes[keep].reshape(-1, *images.shape[1:])
            np.savez(args.out, images=subset)
            print(json.dumps({"wrote": args.out, "episodes": len(keep),
                              "start_spot_episodes": min(args.keep_start, int(starts_there.sum())),
                              "red_px_in_median": red_px_in_median(subset)}), flush=True)


if __name__ == "__main__":
    main()
