"""Which cells are objects, decided again: a finished REPlan run's DRM re-scored with today's
``DRM.fit_object_appearance``.

Question: when a run's ``diagnose.json`` says DRM found no object (object IoU 0) while its chosen
cell sits on the puck (``object_cell_hit_rate`` near 1), is the decomposition at fault or only the
step that names the object cells? This reloads each run (nothing in its folder is written), fits
the appearance prototypes again on 800 of its exploration images (a fixed draw), and scores DRM
as ``replan-bench diagnose`` does, on the same held-out labelled frames (``collect_labelled`` at
``DIAGNOSE_SEED``): robot and object mask IoU, the object position probe's error, the chosen
cell's hit rate. DRM's weights are the run's; only the prototypes change. One JSON line per run:
the run's own ``diagnose.json`` scores (``before_*``) next to the refitted ones, and whether
each meets the discovery criterion (robot IoU >= 0.7, object IoU >= 0.6, position error <= 0.02 m);
also the share of those frames in which the object shows and the position error on them alone
(``discovered_on_visible_frames``: the criterion with that error).

    OMP_NUM_THREADS=1 .venv/bin/python experiments/refit_object_appearance.py RUN [RUN ...]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np
import torch

from harness.train import load_trained, make_envs
from replan.agent import APPEARANCE_SAMPLE
from replan.diagnostics import drm_scores
from rlcore.conv import images_to_tensor
from rlcore.probes import DIAGNOSE_SEED, collect_labelled

KEYS = ("robot_iou", "object_iou", "object_position_error_m", "object_cell_hit_rate")


def discovered(scores: dict) -> bool:
    return bool(scores["robot_iou"] >= 0.7 and scores["object_iou"] >= 0.6 and scores["object_position_error_m"] <= 0.02)


def refit(run: str) -> dict:
    config, scene, method = load_trained(run)
    images = np.load(Path(run) / "exploration.npz")["images"]
    pick = np.random.default_rng(0).choice(len(images), size=min(len(images), APPEARANCE_SAMPLE), replace=False)
    found = method.drm.fit_object_appearance(images_to_tensor(images[pick]))
    envs = make_envs(dataclasses.replace(config, num_envs=1), scene)  # as write_diagnostics
    try:
        data = collect_labelled(envs.envs[0], config.budget.diagnose_episodes, seed=DIAGNOSE_SEED)
    finally:
        envs.close()
    after = drm_scores(method.drm, data, method.spec.n_objects)
    before = json.loads((Path(run) / "diagnose.json").read_text())
    line = {"run": run, "task": config.task, "sim": config.sim, "seed": config.seed,
            "drm_init_from": config.drm_init_from or None, "object_prototypes": found["object_prototypes"]}
    line.update({f"before_{k}": before[k] for k in KEYS})
    line["before_discovered"] = discovered(before)
    line.update({k: after[k] for k in KEYS})
    line["discovered"] = discovered(after)
    # the frames the arm does not hide the object in (``rlcore.probes.object_position_scores``)
    line.update({k: after.get(k) for k in ("object_visible_share", "object_position_error_visible_m")})
    line["discovered_on_visible_frames"] = discovered({**after, "object_position_error_m":
                                                       after.get("object_position_error_visible_m", np.inf)})
    return line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="finished REPlan run folders (images, with diagnose.json)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    for run in args.runs:
        print(json.dumps(refit(run)), flush=True)


if __name__ == "__main__":
    main()
