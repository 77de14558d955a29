"""The convolutional building blocks every image representation here shares (DRM, the beta-VAE),
so that every method's encoder and decoder have the same capacity.

- ``conv_encoder``: stride-2 4x4 convolutions with GroupNorm and CELU (SPACE's encoder style),
  widths 32, 32, 64, 64, 128, 128, then a 1x1 convolution to ``out_channels``;
- ``VectorEncoder``: that stack down to 4x4, then a linear head to (mu, softplus(s) + 1e-4);
- ``Decoder``: a linear map to a 4x4 map, then nearest-upsample + 3x3 convolution per octave;
- ``images_to_tensor``: uint8 (B, H, W, 3) camera images to float (B, 3, H, W) in [0, 1].
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


def conv_encoder(out_channels: int, downsamples: int) -> nn.Sequential:
    layers, c = [], 3
    widths = [32, 32, 64, 64, 128, 128][:downsamples]
    for w in widths:
        layers += [nn.Conv2d(c, w, 4, 2, 1), nn.GroupNorm(4, w), nn.CELU()]
        c = w
    layers += [nn.Conv2d(c, out_channels, 1)]
    return nn.Sequential(*layers)


class VectorEncoder(nn.Module):
    """Image -> (mu, std) of a vector latent."""

    def __init__(self, image_size: int, z_dim: int):
        super().__init__()
        n = int(math.log2(image_size)) - 2  # down to 4x4
        self.conv = conv_encoder(64, n)
        self.fc = nn.Linear(64 * 16, 2 * z_dim)

    def forward(self, x):
        h = self.conv(x).flatten(1)
        mu, s = self.fc(h).chunk(2, dim=-1)
        return mu, F.softplus(s) + 1e-4


class Decoder(nn.Module):
    """Vector -> C x H x W: from 4x4, upsample + 3x3 conv per octave, channels halving as the
    resolution doubles (the full-resolution layers dominate the cost on a CPU)."""

    def __init__(self, z_dim: int, out_channels: int, image_size: int, base_width: int = 64,
                 decode_size: int | None = None):
        super().__init__()
        self.image_size = image_size
        self.decode_size = decode_size or image_size
        n = int(math.log2(self.decode_size)) - 2
        widths = [max(16, base_width >> k) for k in range(n + 1)]
        self.fc = nn.Linear(z_dim, widths[0] * 16)
        self.first = widths[0]
        layers = []
        for k in range(n):
            layers += [nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv2d(widths[k], widths[k + 1], 3, 1, 1),
                       nn.GroupNorm(4, widths[k + 1]), nn.CELU()]
        layers += [nn.Conv2d(widths[-1], out_channels, 3, 1, 1)]
        self.net = nn.Sequential(*layers)

    def forward(self, z):
        out = self.net(self.fc(z).view(-1, self.first, 4, 4))
        if self.decode_size != self.image_size:
            out = F.interpolate(out, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False)
        return out


def images_to_tensor(images: np.ndarray) -> torch.Tensor:
    """uint8 (B,H,W,3) -> float (B,3,H,W) in [0,1]."""
    return torch.as_tensor(images, dtype=torch.float32).permute(0, 3, 1, 2) / 255.0
