"""Start a run's DRM from another run's trained DRM (``drm_init_from``; not in the paper).

DRM (Sec. III-A, Eq. 1-6) is trained from scratch on a run's own random-exploration images; this
option starts it instead from the DRM that a finished representation stage of another run left in
that run's ``checkpoint.pt`` (typically the same task in the other simulator), then trains it for
the budget's DRM steps on this run's images as usual. Still no masks or labels: the source DRM saw
only its own run's exploration images.

Why it exists: from a fresh start, whether DRM's object cells find the object is left to the
draw, and on SAPIEN's images they may never turn on (``replan/drm.py``), whereas a DRM trained on
PyBullet's images and then trained on SAPIEN's keeps its cells on the puck. Which parts start
where (choices):

- every weight and the step count come from the source, so the warm-ups and annealing schedules
  (``pres_warmup_steps``, ``object_kl_warmup_steps``, ...) are already over;
- the static background (a learned image of the fixed camera's table) starts again at this run's
  exploration images' median, as a fresh DRM's does (``DRM.init_background``): the table, the
  obstacles and the lighting belong to this scene;
- the optimisers start fresh; which appearance clusters are objects is learned again when DRM is
  frozen (``DRM.fit_object_appearance``).

The source must be a DRM of the same architecture (the run's ``drm`` config: image size, grid,
latent sizes, robot branch); a source that does not fit is refused with one message.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import yaml

from harness.methods import drm_methods
from replan.drm import DRM, DRMConfig, start_background


class WarmStartError(ValueError):
    """The source run cannot start this run's DRM (exit 2)."""


@dataclass(frozen=True)
class DRMSource:
    state: dict  # the source DRM's state_dict
    info: dict  # what provenance.json records: folder, method, task, sim, seed, checkpoint hash


def load_drm_source(run_folder: str, drm_config: DRMConfig) -> DRMSource:
    """The trained DRM of ``run_folder``, checked against this run's DRM architecture."""
    folder = Path(run_folder)
    checkpoint_path, config_path = folder / "checkpoint.pt", folder / "config.yaml"
    if not checkpoint_path.is_file() or not config_path.is_file():
        raise WarmStartError(f"drm_init_from: {run_folder} is not a run folder with a checkpoint (config.yaml and "
                             "checkpoint.pt); give the folder of a run that has trained its DRM")
    source = yaml.safe_load(config_path.read_text())
    checkpoint = torch.load(checkpoint_path, map_location="cpu", weights_only=False)
    if checkpoint["state"]["stage"] == "representation":
        raise WarmStartError(f"drm_init_from: {run_folder} has not finished training its DRM yet (stage "
                             "'representation'); resume it first, or start from another run")
    if "drm" not in checkpoint["method"]:
        raise WarmStartError(f"drm_init_from: {run_folder} is a {source['method']} run, which trains no DRM; "
                             f"give a run of {', '.join(drm_methods())}")
    state = checkpoint["method"]["drm"]
    try:
        DRM(drm_config).load_state_dict(state)
    except RuntimeError as exc:  # torch lists each mismatch on a line of its own: name the last one
        raise WarmStartError(f"drm_init_from: the DRM of {run_folder} does not fit this run's drm config (its "
                             "image size, grid, latent sizes or robot branch differ): "
                             f"{str(exc).splitlines()[-1].strip()}") from None
    info = {"from": str(folder), "method": source["method"], "task": Path(source["task"]).stem, "sim": source["sim"],
            "seed": source["seed"], "drm_steps": int(state["step"]),
            "checkpoint_sha256": hashlib.sha256(checkpoint_path.read_bytes()).hexdigest()}
    return DRMSource(state=state, info=info)


@torch.no_grad()
def warm_start(drm: DRM, source: DRMSource, images: np.ndarray, rng: np.random.Generator) -> None:
    """Load the source's weights and step count into ``drm``; its static background starts again at
    the median of this run's exploration ``images``."""
    drm.load_state_dict(source.state)
    start_background(drm, images, rng)  # as a fresh DRM's starts (replan/drm.py, train_drm)
