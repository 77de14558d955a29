"""Figures the methods and the training loop draw: the learning curve, Fig. 3's subgoal
sequence, Fig. 5's consistency embeddings and Fig. 6's reachability heatmap; each written
atomically (``rlcore/atomic.py``)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from rlcore.atomic import atomic_path  # noqa: E402

__all__ = ["plt", "save", "learning_curve", "consistency_embeddings", "reachability_heatmap", "subgoal_sequence"]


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


def consistency_embeddings(embeddings: dict, path) -> None:
    """Like the paper's Fig. 5: per sweep (name -> (t-SNE points, planar positions, Spearman rho)),
    the 2-D embedding coloured by the physical x and by the physical y."""
    fig, axes = plt.subplots(len(embeddings), 2, figsize=(7, 3.2 * len(embeddings)), squeeze=False)
    for row, (name, (points, xy, rho)) in zip(axes, embeddings.items()):
        for ax, k, axis in zip(row, (0, 1), "xy"):
            sc = ax.scatter(points[:, 0], points[:, 1], c=xy[:, k], cmap="viridis", s=14)
            fig.colorbar(sc, ax=ax, label=f"{axis} (m)")
            ax.set_title(f"{name}: t-SNE coloured by {axis}\nSpearman(latent, physical distance) = {rho:.2f}",
                         fontsize=8)
            ax.set_xticks([]), ax.set_yticks([])
    save(fig, path)


def reachability_heatmap(scene, xy: np.ndarray, reach: np.ndarray, start_xy, path, metric: str = "REM") -> None:
    """Like the paper's Fig. 6: the subgoal metric's (REM's) reachability from the start state to
    the object at each grid point (robot at its start pose), over the table, with the obstacles."""
    from matplotlib.patches import Circle, Rectangle

    fig, ax = plt.subplots(figsize=(4.6, 4))
    xs, ys = np.unique(xy[:, 0]), np.unique(xy[:, 1])
    image = np.full((len(ys), len(xs)), np.nan)  # grid points left out of the sweep stay blank
    image[np.searchsorted(ys, xy[:, 1]), np.searchsorted(xs, xy[:, 0])] = reach
    dx, dy = (xs[-1] - xs[0]) / max(1, len(xs) - 1) / 2, (ys[-1] - ys[0]) / max(1, len(ys) - 1) / 2
    shown = ax.imshow(image, origin="lower", cmap="viridis", vmin=0, vmax=1,
                      extent=(xs[0] - dx, xs[-1] + dx, ys[0] - dy, ys[-1] + dy))
    fig.colorbar(shown, ax=ax, label="R(start, object here)")
    for o in scene.obstacles:
        (x, y, _), w, qz = o.pose.p, o.pose.q[0], o.pose.q[3]
        if o.shape == "box":
            hx, hy = o.half_size[0], o.half_size[1]
            angle = np.degrees(2 * np.arctan2(qz, w))
            ax.add_patch(Rectangle((x - hx, y - hy), 2 * hx, 2 * hy, angle=angle, rotation_point="center",
                                   color="0.2"))
        else:
            ax.add_patch(Circle((x, y), o.radius, color="0.2"))
    ax.plot(*start_xy, "r*", ms=12, label="object at the start")
    ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal", title=f"{metric} reachability ({scene.name})")
    ax.legend(loc="lower right", fontsize=7)
    save(fig, path)


def subgoal_sequence(method, episode, seen_images: np.ndarray, seen_latents: np.ndarray, path) -> None:
    """Like the paper's Fig. 3: at each replanning step of one episode, the camera image, the subgoal
    the planner chose shown as the seen image with the nearest latent, and the subgoal decoded by
    DRM (robot mask from z^{ro,m}, object centres from z^{obj,where} as crosses); the last column is
    the goal."""
    size = seen_images.shape[1]
    times = list(range(0, method.segment * method.n_subgoals + 1, method.segment))
    goals = episode.goals[0, :, : method.latent_dim]  # the latent targets, without a method's extra columns
    goal_latent = goals[-1]
    columns = [(f"t = {t}", episode.frames[t][:, :size], goals[t]) for t in times if t < len(goals)]
    columns[-1] = (f"t = {times[-1]} (goal)", episode.frames[0][:, size:], goal_latent)
    fig, axes = plt.subplots(3, len(columns), figsize=(1.7 * len(columns), 5.4), squeeze=False)
    rows = ["camera", "subgoal: nearest seen", "subgoal: decoded"]
    for j, (title, frame, latent) in enumerate(columns):
        nearest = int(np.argmin(((seen_latents - latent) ** 2).sum(1)))
        mask, centres = method.drm.decode_state_latent(method.drm_latent(latent), method.spec.n_objects)
        axes[0, j].imshow(frame)
        axes[1, j].imshow(seen_images[nearest])
        axes[2, j].imshow(mask, cmap="gray", vmin=0, vmax=1)
        axes[2, j].plot(centres[:, 0], centres[:, 1], "rx", ms=8, mew=2)
        axes[0, j].set_title(title, fontsize=8)
        for i, ax in enumerate(axes[:, j]):
            ax.set_xticks([]), ax.set_yticks([])
            ax.set_xlim(-0.5, size - 0.5), ax.set_ylim(size - 0.5, -0.5)
            if j == 0:
                ax.set_ylabel(rows[i], fontsize=8)
    save(fig, path)
