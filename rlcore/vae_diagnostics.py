"""What every VAE representation is measured by after training (RIG's, LEAP's, RIS's and REPlan
w/o DRM's ``diagnose``), on the same held-out random-exploration frames as REPlan's
(``rlcore/probes.py``): the reconstruction error, a linear probe from the posterior mean to the
objects' planar positions (next to the probe that ignores the image), and the figures of
reconstructions, decoded prior samples and decoded subgoals. Nothing here needs DRM."""

from __future__ import annotations

import numpy as np
import torch

from rlcore.plots import plt, save
from rlcore.probes import DIAGNOSE_SEED, collect_labelled, object_position_scores
from rlcore.vae import VAE


def vae_diagnostics(vae: VAE, n_objects: int, envs, config, figures) -> dict[str, float]:
    """The measurements of a VAE representation after training (RIG's ``diagnose``), on the same
    held-out random-exploration images as REPlan's (``rlcore.probes.collect_labelled``, seed
    ``DIAGNOSE_SEED``): the reconstruction error, a linear probe from the posterior mean to the
    objects' planar positions (next to the probe that ignores the image), and
    ``vae_reconstruction.png``. Nothing here needs DRM."""
    data = collect_labelled(envs.envs[0], config.budget.diagnose_episodes, seed=DIAGNOSE_SEED)
    scores = {"reconstruction_mse": vae.evaluate(data["images"])["mse"],
              "heldout_images": len(data["images"]), "policy_episodes": 0}
    if n_objects:
        latents = vae.encode_images(data["images"])
        scores.update(object_position_scores(latents, data))
    pick = np.linspace(0, len(data["images"]) - 1, min(4, len(data["images"]))).astype(int)
    vae_figure(vae, data["images"][pick], figures / "vae_reconstruction.png", seed=DIAGNOSE_SEED)
    return scores


def vae_figure(vae: VAE, images: np.ndarray, path, seed: int, n_prior: int = 4) -> None:
    """Three rows: held-out images, their reconstructions from z = mu, and decoded prior samples
    z ~ N(0, I) (what RIG's imagined goals look like)."""
    recon = vae.reconstruct(images)
    z = torch.as_tensor(np.random.default_rng(seed).standard_normal((n_prior, vae.config.latent_dim)),
                        dtype=torch.float32)
    with torch.no_grad():
        prior = vae.decode(z).permute(0, 2, 3, 1).numpy()
    cols = max(len(images), n_prior)
    fig, axes = plt.subplots(3, cols, figsize=(1.8 * cols, 5.6), squeeze=False)
    rows = (("image", images / 255.0), ("reconstruction", recon), ("prior sample", prior))
    for r, (label, row) in enumerate(rows):
        for c in range(cols):
            ax = axes[r, c]
            ax.axis("off")
            if c < len(row):
                ax.imshow(np.clip(row[c], 0, 1))
        axes[r, 0].set_title(label, fontsize=8, loc="left")
    save(fig, path)


def decoded_subgoals_figure(vae: VAE, images: np.ndarray, latents: np.ndarray, titles: list[str], path,
                            label: str = "subgoal") -> None:
    """Two rows: camera images (B, H, W, 3), and under each a latent (B, D) decoded by the VAE (the
    subgoal a planning method pursued or imagined at that moment: LEAP's plan, RIS's pi_H)."""
    with torch.no_grad():
        decoded = vae.decode(torch.as_tensor(np.asarray(latents, dtype=np.float32))).permute(0, 2, 3, 1).numpy()
    fig, axes = plt.subplots(2, len(images), figsize=(1.8 * len(images), 3.9), squeeze=False)
    for c, (image, subgoal, title) in enumerate(zip(images, decoded, titles)):
        axes[0, c].imshow(image)
        axes[1, c].imshow(np.clip(subgoal, 0, 1))
        axes[0, c].set_title(title, fontsize=8)
        for ax in axes[:, c]:
            ax.axis("off")
    axes[1, 0].set_title(f"{label}, decoded", fontsize=8, loc="left")
    save(fig, path)
