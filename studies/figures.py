"""Figures of a comparison: Fig. 2's success curves over methods and seeds."""

from __future__ import annotations

import numpy as np

from rlcore.plots import plt, save


def comparison_curves(curves: dict, path, title: str, start_distance: float | None = None) -> None:
    """Like the paper's Fig. 2: per method, the evaluation success rate against environment steps,
    mean over seeds with a band of one standard deviation; beside it the mean final object-goal
    distance on the same goals (it moves before the success rate does), with the goals' mean start
    distance as a dashed line (where a policy that never moves the object stays)."""
    fig, (ax_success, ax_distance) = plt.subplots(1, 2, figsize=(10, 3.6), layout="constrained")
    for method, curve in curves.items():
        steps, seeds = curve["steps"], len(curve["success"])
        for ax, key, low, high in ((ax_success, "success", 0.0, 1.0), (ax_distance, "final_distance", 0.0, np.inf)):
            mean, std = curve[key].mean(0), curve[key].std(0)
            ax.plot(steps, mean, label=f"{method} ({seeds} seed{'s' if seeds > 1 else ''})")
            ax.fill_between(steps, np.clip(mean - std, low, high), np.clip(mean + std, low, high), alpha=0.2)
    if start_distance is not None:
        start = ax_distance.axhline(start_distance, color="0.3", linestyle="--", linewidth=1)
        ax_distance.legend([start], ["start distance (not moving the object)"], fontsize=7)
    ax_success.set(xlabel="environment steps", ylabel="success rate (evaluation goals)", ylim=(-0.02, 1.02), title=title)
    ax_distance.set(xlabel="environment steps", ylabel="final object-goal distance (m)", title="mean over the goals")
    for ax in (ax_success, ax_distance):
        ax.grid(alpha=0.3)
    ax_success.legend(fontsize=7)
    save(fig, path)
