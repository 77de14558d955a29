"""``replan-bench diagnose RUN``: re-measure a run folder's trained model.

Each method measures itself (``Method.diagnose``: REPlan's in ``replan/diagnostics.py``, the
VAE methods' in ``rlcore/vae_diagnostics.py``, DR-GRL's in ``baselines/drgrl.py``) against the
simulator's ground truth; this module reloads a finished run, reruns those measurements with
optional larger sizes, and names the scores for the report.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from harness.run_folder import RunFolder
from harness.train import RunError, load_trained, write_diagnostics

SCORE_NAMES = {
    "robot_iou": "DRM robot mask vs ground truth (target >= 0.7)",
    "object_iou": "DRM object mask vs ground truth (target >= 0.6)",
    "object_position_error_m": "object position from the latent (REPlan: z^where), linear probe (target <= 0.02 m)",
    "object_position_spread_m": "the same for a probe that ignores the image",
    "object_visible_share": "measured frames in which every goal object shows (the arm hides the rest)",
    "object_position_error_visible_m": "the position probe's error on those frames alone",
    "object_position_error_policy_m": "the same probe on fresh episodes of the policy acting as in training",
    "object_position_error_policy_held_m": "... read as the episodes read them (drm.hold_unseen_objects)",
    "object_visible_share_policy": "those frames in which every goal object shows",
    "object_cell_hit_rate": "frames whose chosen cell is on the object",
    "object_cell_hit_rate_top_pres": "the same had the most present cell been chosen",
    "reconstruction_mse": "per pixel, images in [0, 1]",
    "object_distance_spearman": "latent vs physical distance, object sweep (Fig. 5; target >= 0.8)",
    "robot_distance_spearman": "latent vs physical distance, robot sweep (Fig. 5; target >= 0.8)",
    "robot_mask_distance_spearman": "the same for z^{ro,m} alone (with drm.robot_keypoint)",
    "robot_keypoint_distance_spearman": "the same for the robot mask's centroid alone (drm.robot_keypoint)",
    "rem_accuracy_heldout": "REM pair accuracy, fresh policy episodes (target >= 0.85)",
    "rem_heldout_positive_rate": "the share of those pairs REM calls reachable (0 or 1: it tells none apart)",
    "rem_accuracy_heldout_exploring": "REM pair accuracy, fresh episodes of the policy acting as in training",
    "reward_l1_robot_part": "L1 latent distance between seen states: the robot's part",
    "reward_l1_object_part": "... and the objects' part",
}


def diagnose_run(run: str, episodes: int | None = None, grid: int | None = None) -> dict:
    """Re-measure a run folder's trained model (``replan-bench diagnose RUN``): writes diagnose.json
    and the figures; ``episodes`` / ``grid`` override the budget's diagnose sizes."""
    if episodes is not None and episodes < 2:
        raise RunError(f"--episodes must be at least 2 (the position probe fits on even episodes and "
                       f"measures on odd ones), got {episodes}")
    config, scene, method = load_trained(run)
    budget = dataclasses.replace(config.budget, diagnose_episodes=episodes or config.budget.diagnose_episodes,
                                 diagnose_grid=grid or config.budget.diagnose_grid)
    config = dataclasses.replace(config, budget=budget)
    folder = RunFolder(run)
    exploration = folder.path / "exploration.npz"  # none for a method that learns no representation
    images = np.load(exploration)["images"] if exploration.is_file() else np.zeros((0,), np.float32)
    return write_diagnostics(method, config, scene, folder, images)
