"""Figures of a run: the learning curve, and each method's own (REPlan: the DRM decomposition, Fig. 4)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from replan.run_folder import atomic_path  # noqa: E402


def save(fig, path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format=path.suffix.lstrip("."), dpi=120, bbox_inches="tight")
    plt.close(fig)


def learning_curve(rows: list[dict], path, title: str) -> None:
    """Success rate and final object-goal distance against environment steps (training episodes
    per epoch, and the fixed evaluation goals where evaluated)."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    steps = [r["env_steps"] for r in rows]
    evaluated = [r for r in rows if "eval/success_rate" in r]
    for ax, key, label in ((axes[0], "success_rate", "success rate"), (axes[1], "final_distance", "final distance (m)")):
        ax.plot(steps, [r[f"train/{key}"] for r in rows], label="training episodes", alpha=0.6)
        if evaluated:
            ax.plot([r["env_steps"] for r in evaluated], [r[f"eval/{key}"] for r in evaluated], "o-",
                    label="evaluation goals")
        ax.set(xlabel="environment steps", ylabel=label)
        ax.grid(alpha=0.3)
    axes[0].set_ylim(-0.02, 1.02)
    axes[0].legend(loc="upper left", fontsize=8)
    fig.suptitle(title)
    save(fig, path)


def drm_decomposition(drm, images: np.ndarray, path, n: int = 4) -> None:
    """Like the paper's Fig. 4: image, reconstruction, robot mask, object mask, background, top glimpse."""
    from replan.drm import images_to_tensor

    with torch.no_grad():
        out = drm.encode(images_to_tensor(images[:n]))
    columns = ["image", "reconstruction", "robot mask", "object mask", "background", "top glimpse"]
    fig, axes = plt.subplots(n, len(columns), figsize=(1.6 * len(columns), 1.6 * n), squeeze=False)
    top = out.z_pres.argmax(1)
    for i in range(n):
        panels = [
            images[i], out.recon[i].permute(1, 2, 0).clamp(0, 1).numpy(), out.mask_robot[i, 0].numpy(),
            out.mask_objects[i, 0].numpy(), out.rgb_bg[i].permute(1, 2, 0).clamp(0, 1).numpy(),
            out.glimpses[i, top[i]].permute(1, 2, 0).clamp(0, 1).numpy(),
        ]
        for j, (ax, panel) in enumerate(zip(axes[i], panels)):
            ax.imshow(panel, cmap="gray" if panel.ndim == 2 else None, vmin=0, vmax=1 if panel.ndim == 2 else None)
            ax.set_xticks([]), ax.set_yticks([])
            if i == 0:
                ax.set_title(columns[j], fontsize=7)
    save(fig, path)
