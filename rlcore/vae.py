"""A convolutional beta-VAE on camera images: the representation of RIG, LEAP, RIS and REPlan w/o DRM.

Kingma & Welling (2014) with the beta-weighted KL of Higgins et al. (2017), as RIG (Nair et al.
2018, Sec. 4) trains it on random-exploration images and then uses it three ways: the encoder
mean e(s) is the state and goal representation, distances between means are the reward, and the
prior p(z) = N(0, I) is where imagined goals come from. The loss of an image s in [0, 1]^{3xHxW}:

    L(s) = -E_{q(z|s)}[log p(s | z)] + beta * KL(q(z | s) || N(0, I)),
    q(z | s) = N(mu(s), diag(sigma(s)^2)),  p(s | z) = prod_pixels Bernoulli(s_p; sigmoid(logits_p(z))),

one reparameterised sample of z per image, the log-likelihood summed over pixels and channels,
the KL summed over latent dimensions, both averaged over the batch.

The networks are DRM's building blocks (``rlcore/conv.py``), so every method's representation has
the same convolutional capacity: ``VectorEncoder`` (stride-2 4x4 convolutions down to 4x4, a
linear head to mu and a softplus sigma) and ``Decoder`` (a linear map to 4x4, then
nearest-upsample + 3x3 convolution per octave) emitting Bernoulli logits.

Numbers from the reference RIG pusher (rlkit ``examples/rig/pusher/rig.py``, 84x84 images):
latent size 4, ``beta = 10/128`` against a pixel-summed Bernoulli log-likelihood and a
dimension-summed KL, Adam at 1e-3, a sigmoid decoder. Choices where the source is silent or
that differ from it:

- 64x64 images by default (128x128 under the ``paper`` budget: ``build_config`` follows the
  budget's image size, as for DRM). ``beta`` stays 10/128 and is not rescaled by the pixel count
  (at 64 px the likelihood has 0.58x as many terms as at 84 px, so the prior pulls relatively
  harder); it is a field, change it with a ``vae: {beta: ...}`` override;
- the encoder's sigma is ``softplus + 1e-4`` (DRM's head) where rlkit uses ``log_var = log(1e-3) +
  |.|``, a variance floor of 1e-3; both keep q(z|s) from collapsing to a point;
- the decoder emits logits and the loss uses the logits form of the binary cross-entropy (the
  same objective as rlkit's sigmoid + BCE, without its clipping);
- batches are the budget's ``representation_batch`` (16 in ``quick``/``paper``; rlkit: 128),
  drawn with replacement, for the budget's ``representation_steps`` steps (rlkit: 501 epochs
  over 10,000 images); no held-out split and no online fine-tuning: the VAE is frozen before RL,
  as every ``Method`` here (``rlcore/method.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from rlcore.conv import Decoder, VectorEncoder, images_to_tensor
from rlcore.errors import ConfigError
from rlcore.method import EnvSpec, freeze

ENCODE_BATCH = 64
HEALTH_SAMPLE = 512  # exploration images scored after training


@dataclass(frozen=True)
class VAEConfig:
    image_size: int = 64
    latent_dim: int = 4  # rlkit's RIG pusher: representation_size=4
    beta: float = 10.0 / 128  # rlkit's RIG pusher (84 px); not rescaled for 64 px
    lr: float = 1e-3
    decoder_width: int = 64  # channels of the decoder's 4x4 map (DRM's ``Decoder`` default)


class VAE(nn.Module):
    def __init__(self, config: VAEConfig = VAEConfig()):
        super().__init__()
        self.config = config
        self.encoder = VectorEncoder(config.image_size, config.latent_dim)
        self.decoder = Decoder(config.latent_dim, 3, config.image_size, base_width=config.decoder_width)

    def optimizer(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.parameters(), lr=self.config.lr)

    def posterior(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """float (B, 3, H, W) in [0, 1] -> mu, sigma of q(z | s), (B, latent_dim) each."""
        return self.encoder(x)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Latents -> the Bernoulli means of the pixels, (B, 3, H, W) in [0, 1]."""
        return torch.sigmoid(self.decoder(z))

    def losses(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        """The batch-mean negative ELBO terms of images ``x`` (one reparameterised sample each)."""
        mu, sigma = self.posterior(x)
        z = mu + sigma * torch.randn_like(mu)
        logits = self.decoder(z)
        recon = F.binary_cross_entropy_with_logits(logits, x, reduction="none").sum(dim=(1, 2, 3)).mean()
        kl = (0.5 * (mu**2 + sigma**2 - 1.0) - torch.log(sigma)).sum(dim=1).mean()
        with torch.no_grad():
            mse = ((torch.sigmoid(logits) - x) ** 2).mean()
        return {"loss": recon + self.config.beta * kl, "recon": recon, "kl": kl, "mse": mse}

    def train_step(self, x: torch.Tensor, optimizer: torch.optim.Optimizer) -> dict[str, float]:
        self.train()
        losses = self.losses(x)
        optimizer.zero_grad()
        losses["loss"].backward()
        optimizer.step()
        return {f"vae/{k}": float(v.detach()) for k, v in losses.items()}

    @torch.no_grad()
    def encode_images(self, images: np.ndarray) -> np.ndarray:
        """uint8 (B, H, W, 3) -> the posterior means, float32 (B, latent_dim)."""
        self.eval()
        chunks = [self.posterior(images_to_tensor(images[i: i + ENCODE_BATCH]))[0].numpy()
                  for i in range(0, len(images), ENCODE_BATCH)]
        return np.concatenate(chunks).astype(np.float32) if chunks else np.zeros((0, self.config.latent_dim),
                                                                                  dtype=np.float32)

    @torch.no_grad()
    def reproject(self, latents: np.ndarray) -> np.ndarray:
        """Decode, then encode: each latent (..., latent_dim) replaced by the posterior mean of the
        image it decodes to, mu(decode(z)), a point the encoder actually produces (LEAP's subgoal
        reprojection)."""
        self.eval()
        z = torch.as_tensor(np.asarray(latents, dtype=np.float32)).reshape(-1, self.config.latent_dim)
        chunks = [self.posterior(self.decode(z[i: i + ENCODE_BATCH]))[0] for i in range(0, len(z), ENCODE_BATCH)]
        return torch.cat(chunks).numpy().reshape(np.shape(latents)).astype(np.float32)

    @torch.no_grad()
    def reconstruct(self, images: np.ndarray) -> np.ndarray:
        """uint8 (B, H, W, 3) -> the decoded posterior means, float (B, H, W, 3) in [0, 1]."""
        self.eval()
        z = torch.as_tensor(self.encode_images(images))
        return self.decode(z).permute(0, 2, 3, 1).numpy()

    @torch.no_grad()
    def evaluate(self, images: np.ndarray) -> dict[str, float]:
        """Deterministic scores on uint8 images (eval mode, z = mu): the per-image Bernoulli
        negative log-likelihood, the KL, and the per-pixel squared error."""
        self.eval()
        recon, kl, mse = [], [], []
        for i in range(0, len(images), ENCODE_BATCH):
            x = images_to_tensor(images[i: i + ENCODE_BATCH])
            mu, sigma = self.posterior(x)
            logits = self.decoder(mu)
            recon.append(F.binary_cross_entropy_with_logits(logits, x, reduction="none").sum(dim=(1, 2, 3)))
            kl.append((0.5 * (mu**2 + sigma**2 - 1.0) - torch.log(sigma)).sum(dim=1))
            mse.append(((torch.sigmoid(logits) - x) ** 2).mean(dim=(1, 2, 3)))
        return {"recon": float(torch.cat(recon).mean()), "kl": float(torch.cat(kl).mean()),
                "mse": float(torch.cat(mse).mean())}


def fit_vae(vae: VAE, optimizer, images: np.ndarray, steps: int, batch_size: int,
            rng: np.random.Generator) -> dict[str, float]:
    """``steps`` VAE steps on random batches (with replacement) of ``images``; the last step's losses."""
    metrics = {}
    for _ in range(steps):
        batch = images[rng.integers(0, len(images), size=batch_size)]
        metrics = vae.train_step(images_to_tensor(batch), optimizer)
    return metrics


def vae_health(vae: VAE, images: np.ndarray, latents: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
    """A frozen VAE's health on (up to ``HEALTH_SAMPLE`` of) the exploration images: reconstruction,
    KL, and how close the aggregate posterior of the means ``latents`` is to the prior N(0, I)."""
    sample = images[rng.choice(len(images), size=min(len(images), HEALTH_SAMPLE), replace=False)]
    metrics = vae.evaluate(sample)
    metrics["latent_mean_abs"] = float(np.abs(latents.mean(0)).mean())
    metrics["latent_std"] = float(latents.std(0).mean())
    return {f"vae/{k}": v for k, v in metrics.items()}


class VAERepresentation:
    """The representation RIG, LEAP and RIS share: a beta-VAE trained on the exploration images,
    then frozen (``freeze``); a state is its posterior mean; the exploration latents are kept."""

    def _init_representation(self, config, spec: EnvSpec, seed: int) -> None:
        if config.vae.image_size != spec.image_size:
            raise ConfigError(f"vae.image_size is {config.vae.image_size} but the budget's images are "
                              f"{spec.image_size} px; set both to the same size")
        self.config, self.spec = config, spec
        torch.manual_seed(seed)
        self.vae = VAE(config.vae)
        self.vae_optimizer = self.vae.optimizer()
        self.latent_dim = config.vae.latent_dim
        self.exploration_latents = np.zeros((0, self.latent_dim), dtype=np.float32)
        self.rng = np.random.default_rng(seed)
        self.frozen = False

    def fit_representation(self, images: np.ndarray, steps: int, rng: np.random.Generator) -> dict[str, float]:
        """``steps`` more VAE steps on random batches (the budget's ``representation_batch``) of ``images``."""
        return fit_vae(self.vae, self.vae_optimizer, images, steps, self.config.budget.representation_batch, rng)

    def finish_representation(self, images: np.ndarray) -> dict[str, float]:
        """Freeze the VAE and keep the exploration latents; report how well it reconstructs and
        how close the aggregate posterior of the means is to the prior N(0, I)."""
        self._freeze()
        self.exploration_latents = self.encode(images)
        return vae_health(self.vae, images, self.exploration_latents, self.rng)

    def _freeze(self) -> None:
        self.frozen = True
        freeze(self.vae)

    def encode(self, images: np.ndarray) -> np.ndarray:
        """The VAE's posterior means."""
        return self.vae.encode_images(images)

    def _representation_state(self) -> dict:
        return {"vae": self.vae.state_dict(), "vae_optimizer": self.vae_optimizer.state_dict(),
                "exploration_latents": self.exploration_latents, "rng": self.rng.bit_generator.state,
                "frozen": self.frozen}

    def _load_representation_state(self, state: dict) -> None:
        self.vae.load_state_dict(state["vae"])
        self.vae_optimizer.load_state_dict(state["vae_optimizer"])
        self.exploration_latents = state["exploration_latents"]
        self.rng.bit_generator.state = state["rng"]
        if state["frozen"]:
            self._freeze()
