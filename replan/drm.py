"""REPlan's Disentangled Representation Module (DRM), Sec. III-A, Eq. 1-6.

Three branches explain an image s:

- background: a small VAE, z^bg -> mu^bg (the whole image);
- robot: z^{ro,m} (mask latent) -> the robot mask m^ro, and [z^{ro,m}, z^{ro,rgb}] -> mu^ro;
- objects: a G x G grid of cells (SPACE, Lin et al. 2020); each cell i has z_i^pres (relaxed
  Bernoulli), z_i^where (scale + shift, decoded through a spatial transformer), z_i^depth and
  z_i^what (glimpse appearance and alpha). Eq. 2: p(z^obj) = prod_i p(z^pres_i) (p(z^where_i)
  p(z^what_i))^{z^pres_i}.

Eq. 1, the pixel-wise mixture, with sigma fixed (0.15 as in SPACE):

    p(s | z) = m^ro N(s; mu^ro, s^2) + m^obj N(s; mu^obj, s^2) + m^bg N(s; mu^bg, s^2),
    m^bg = 1 - m^ro - m^obj.

Loss (Eq. 6) = -ELBO (Eq. 3) + alpha_inter L_inter (Eq. 4) + alpha_intra L_intra (Eq. 5), with
L_inter = || sum_i m^obj_i m^ro ||_1 and L_intra = sum_i sum_k -m_ik log m_ik over the cells'
normalised masks at each pixel.

Choices where the paper is silent (each a field of DRMConfig):
- compositing: the robot is in front (the camera looks down on the gripper), so m^ro is the
  robot branch's mask and the objects share what remains: m^obj = (1 - m^ro) * alpha^fg, where
  alpha^fg = 1 - prod_i (1 - z_i^pres alpha_i) and the cells' colours are mixed by
  z^pres alpha exp(-depth);
- z^where: scale = sigmoid(z_scale) of the image, centre = cell centre + tanh(z_shift) cells;
- the known failure (the background swallows the objects, or no cell turns on) is guarded by
  giving the background no room to draw moving things and by warm-ups that let the glimpses learn
  before they must pay for themselves (each a DRMConfig field):
  * the background is a learned full-resolution static image (``bg_static``, started at the
    per-pixel median of the training images: the table and obstacles under a fixed camera) plus
    a 2-D latent decoded at 4x4 (``bg_decode_px``): it cannot follow the robot or the puck. A
    stock SPACE-style 16x16 background has room to draw the robot, and absorbs it.
    ``bg_static_learned`` False keeps the static image at the median (it then cannot learn a
    puck that rarely moves);
  * the scale head starts at the scale prior (otherwise its KL swamps the first steps and z^what
    collapses);
  * for ``alpha_warmup_steps`` every glimpse is opaque over its box and for
    ``pres_warmup_steps`` every cell is present, so glimpses learn to draw what they see; the
    object branch's KL weight rises 0 -> 1 over ``object_kl_warmup_steps``; without these no cell
    turns on. The foreground learns at 1e-3 (SPACE: 1e-5 over 100k+ steps, too slow for the
    budgets here);
  * a z^pres prior annealed from 0.1 to 0.01 and a Gumbel temperature from 2.5 to 0.5, as SPACE.
    SPACE's lengths (temperature over 20,000 steps, prior over 4,000) are for its long runs; with
    ``anneal: budget`` (the default) a DRM trained for fewer steps than the temperature's length
    (``DRM(config, train_steps=...)``, the budget's DRM steps) shrinks both lengths by the same
    factor, so the temperature reaches its end at the last training step and the prior its end at
    a fifth of the way, as in SPACE's proportions: inference (``sample=False``) thresholds z^pres
    as if annealed, and a 3,000-step DRM would otherwise stop at temperature 2.2. The warm-ups stay
    in absolute steps: they count how long the glimpses need to learn, not where training ends.
    ``anneal: absolute`` keeps SPACE's lengths whatever the budget;
  * ``where_warmup_steps`` (0, off, by default; ours, not SPACE's): before that step every box is
    held at its cell's centre and the prior's scale in training, so z^where's posterior waits at
    its prior instead of drifting while the glimpses learn what to draw;
  * ``restarts`` (0, off, by default; ours): whether a glimpse finds the object from a fresh start
    is left to the draw, so :func:`train_drm` checks at ``restart_check_step`` whether DRM has
    found an object, by the test that says "DRM found no object" after training
    (:meth:`DRM.fit_object_appearance`: a cluster of present cells away from the robot mask, on
    64 training images; cells on the arm alone do not count), and starts a DRM that has not
    again from a fresh draw, at most ``restarts`` times; the run gives the new DRM the whole
    budget of steps;
  * :func:`decomposition_health` reports the foreground fractions and cells on, and
    ``replan/diagnostics.py`` (run by ``replan-bench diagnose``) scores the masks against ground
    truth;
- 64x64 by default (4 x 4 cells of 16 px, 16 px glimpses); 128x128 doubles both;
- ``robot_branch = False`` (DR-GRL, ``baselines/drgrl.py``) builds no robot branch at all: Eq. 1
  keeps two components, m^obj = alpha^fg and m^bg = 1 - m^obj, the robot's KL and L_inter are 0,
  ``DRMOutput.mask_robot`` (and the robot's colours and latents) are None, and the robot is left
  to the object cells. With the default True nothing changes (same parameters, same losses).

Which cells are the objects (``fit_object_appearance``, after training): cells also turn on over
robot parts the robot mask misses (the dark links), so the most present cell is not always the
object; the present cells' z^what are clustered and the clusters away from the robot mask are
the objects. ``state_latent`` takes the present object-like cells first.

When DRM sees an object (``seen_objects``, ours, not the paper's): under the top-down camera the
hand covers the object it pushes, and a frame in which the object is hidden, or only a sliver of
it shows, has no cell that draws it, so the chosen cell's z^where is wherever some other cell lies.
A chosen cell is *seen* when it is present (z^pres > 0.5) and its z^what lies within the object
prototypes' ``seen_what_quantile`` of the distances from the present object cells of the
appearance fit to their prototype (``object_what_radius``, fitted with the prototypes). REPlan
holds an unseen object's last seen z^where (``hold_unseen_objects``, ``replan/agent.py``).

Why discovery depends on the draw: in the warm-ups the 4 x 4 grid's boxes cover only a small
part of a small object such as the puck, so whether a glimpse learns the object before the cells
must pay for themselves is left to chance, and what keeps the glimpse code alive in the warm-up
may instead be a part of the arm the robot branch misses. Once a cell is on the object, the loss
keeps it there (explaining the object gains more than a present cell's z^what + z^where KL
costs): what can fail is finding the object from a fresh start, which is what ``restarts`` and
``where_warmup_steps`` address. The defaults are the settings used across the benchmark's runs;
how DRM's decomposition scores per task and simulator is in ``docs/results.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn
from torch.distributions import Normal, RelaxedBernoulli, kl_divergence

from rlcore.conv import Decoder, VectorEncoder, conv_encoder, images_to_tensor
from rlcore.errors import ConfigError
from rlcore.registry import config_section

ANNEAL_MODES = ("budget", "absolute")  # DRMConfig.anneal


@config_section("drm")
@dataclass(frozen=True)
class DRMConfig:
    image_size: int = 64
    cell_px: int = 16  # G = image_size / cell_px: 4 x 4 cells at 64 px
    glimpse_px: int = 16
    z_bg: int = 2
    z_ro_mask: int = 8
    z_ro_rgb: int = 8
    z_what: int = 16
    sigma: float = 0.15
    alpha_inter: float = 1.0
    alpha_intra: float = 0.1
    pres_prior_start: float = 0.1
    pres_prior_end: float = 0.01
    pres_anneal_steps: int = 4_000
    tau_start: float = 2.5
    tau_end: float = 0.5
    tau_anneal_steps: int = 20_000
    scale_prior_mean: float = -2.0  # pre-sigmoid: ~12% of the image, a puck at 64 px
    scale_prior_std: float = 0.1
    shift_prior_std: float = 1.0
    bg_warmup_steps: int = 0  # background-only steps (SPACE); off: the static background needs none
    object_kl_warmup_steps: int = 2_000  # the object branch's KL weight grows 0 -> 1 (against what-collapse)
    alpha_warmup_steps: int = 400  # each glimpse opaque over its box: patches learn to draw what they see
    pres_warmup_steps: int = 400  # every cell present (z_pres = 1) so glimpses learn what to draw
    # boxes held at their cell's centre and the prior's scale in training before this step (0: off;
    # not in SPACE or the paper): the glimpses cannot leave what they draw badly, and z^where's
    # posterior waits at its prior, so a cell need not pay where-KL before it is useful
    where_warmup_steps: int = 0
    # restart DRM from a fresh draw when it has found no object at restart_check_step (no
    # appearance cluster of present cells away from the robot: fit_object_appearance), at most
    # ``restarts`` times (0: off; ours, not SPACE's or the paper's): finding one is left to the draw
    restarts: int = 0
    restart_check_step: int = 1_250
    bg_decode_px: int = 4
    robot_rgb_decode_px: int = 16  # the robot appearance decoder's resolution (upsampled)
    bg_static: bool = True  # a learned full-resolution image under the background decoder (fixed camera)
    bg_static_learned: bool = True  # False: the static image stays at the exploration images' median
    what_clusters: int = 4  # k-means clusters of z^what that tell object cells from robot-link cells
    object_max_near_robot: float = 0.25  # an object cluster's cells lie mostly away from the robot mask
    lr_fg: float = 1e-3
    lr_bg: float = 1e-3
    grad_clip: float = 1.0
    # False: no robot branch (DR-GRL, baselines/drgrl.py): background + object cells explain every
    # pixel, Eq. 1 has two components and the robot is left to the cells; REPlan keeps it True
    robot_branch: bool = True
    # append the robot mask's centroid (x, y in z^where's [-1, 1] image coordinates, from the mask
    # z^{ro,m} decodes to) to the state latent's robot part (ours, not the paper's): z^{ro,m} codes
    # the arm's whole silhouette and its distances barely follow the end effector's (Spearman
    # 0.17-0.33 over diagnose's robot sweep); the centroid is a position, so its distances do
    # (docs/results.md, "The robot latent")
    robot_keypoint: bool = True
    # through the steps of an episode, an object DRM does not see in a frame (``seen_objects``:
    # hidden under the hand) keeps the z^where it had when last seen (ours, not the paper's; the
    # module docstring and ``REPlan.encode_step``); False: every frame's latent on its own
    hold_unseen_objects: bool = True
    seen_what_quantile: float = 1.0  # of the object cells' z^what distances to their prototype (1: the farthest)
    # "budget": the annealing lengths shrink to fit the DRM's training steps (the module docstring);
    # "absolute": SPACE's lengths as given, whatever the budget
    anneal: str = "budget"

    def __post_init__(self):
        if self.anneal not in ANNEAL_MODES:
            raise ConfigError(f"drm.anneal must be one of {', '.join(ANNEAL_MODES)}, got {self.anneal!r}")
        if not 0.0 < self.seen_what_quantile <= 1.0:
            raise ConfigError(f"drm.seen_what_quantile is a quantile, above 0 and at most 1, got {self.seen_what_quantile!r}")

    @property
    def grid(self) -> int:
        return self.image_size // self.cell_px


def anneal_lengths(config: DRMConfig, train_steps: int | None) -> tuple[int, int]:
    """The (temperature, z^pres prior) annealing lengths in steps for a DRM trained ``train_steps``
    steps: with ``anneal: budget`` and fewer steps than the temperature's length, both shrink by
    ``train_steps / tau_anneal_steps``; otherwise the config's own."""
    tau, pres = config.tau_anneal_steps, config.pres_anneal_steps
    if config.anneal != "budget" or train_steps is None or train_steps >= tau:
        return tau, pres
    factor = train_steps / tau
    return max(1, round(tau * factor)), max(1, round(pres * factor))


def _linear(start: float, end: float, step: int, steps: int) -> float:
    return end + (start - end) * max(0.0, 1.0 - step / max(1, steps))


@dataclass
class DRMOutput:
    recon: torch.Tensor  # B,3,H,W expected image (mixture mean)
    mask_robot: torch.Tensor | None  # B,1,H,W (None without the robot branch)
    mask_objects: torch.Tensor  # B,1,H,W (all objects)
    mask_cells: torch.Tensor  # B,N,1,H,W (each cell, z_pres * alpha, before the robot occludes)
    rgb_bg: torch.Tensor
    rgb_robot: torch.Tensor | None
    rgb_cells: torch.Tensor  # B,N,3,H,W
    rgb_objects: torch.Tensor  # B,3,H,W the cells' colours composited (mu^obj of Eq. 1)
    glimpses: torch.Tensor  # B,N,3,g,g decoded glimpses
    z_pres: torch.Tensor  # B,N
    z_where: torch.Tensor  # B,N,4 (scale x, scale y, centre x, centre y) in [-1,1] image coords
    z_what: torch.Tensor  # B,N,Z
    z_ro_mask: torch.Tensor | None  # B,Z (mean); None without the robot branch
    z_ro_rgb: torch.Tensor | None
    z_bg: torch.Tensor
    losses: dict


class DRM(nn.Module):
    def __init__(self, config: DRMConfig = DRMConfig(), train_steps: int | None = None):
        """``train_steps``: how many steps this DRM will train (the budget's), which sets the
        annealing lengths under ``anneal: budget`` (:func:`anneal_lengths`); None keeps the config's."""
        super().__init__()
        c = self.config = config
        self.train_steps = train_steps
        self.tau_anneal_steps, self.pres_anneal_steps = anneal_lengths(config, train_steps)
        G, n_cells = c.grid, c.grid * c.grid
        self.n_cells = n_cells
        # background and robot branches
        self.bg_encoder = VectorEncoder(c.image_size, c.z_bg)
        # the background is smooth and the robot's colour nearly flat: decode them at a quarter /
        # half resolution and upsample (the full-resolution layers cost ~50 ms per 16 images on a CPU)
        self.bg_decoder = Decoder(c.z_bg, 3, c.image_size, decode_size=c.bg_decode_px)
        self.bg_static = nn.Parameter(torch.zeros(1, 3, c.image_size, c.image_size),
                                      requires_grad=c.bg_static_learned) if c.bg_static else None
        if c.robot_branch:  # kept here, between the other branches: the default draws the same initial weights
            self.ro_encoder = VectorEncoder(c.image_size, c.z_ro_mask + c.z_ro_rgb)
            self.ro_mask_decoder = Decoder(c.z_ro_mask, 1, c.image_size, decode_size=c.image_size // 2)
            self.ro_rgb_decoder = Decoder(c.z_ro_mask + c.z_ro_rgb, 3, c.image_size,
                                           decode_size=c.robot_rgb_decode_px)
        # object branch: image -> G x G feature map -> per-cell heads
        downsamples = int(math.log2(c.cell_px))
        self.obj_encoder = conv_encoder(128, downsamples)
        self.head_pres = nn.Conv2d(128, 1, 1)
        self.head_where = nn.Conv2d(128, 8, 1)  # mean/std of scale(2), shift(2)
        with torch.no_grad():  # start at the scale prior, or its KL (~6,000 nats) swamps the first steps
            self.head_where.bias[:2].fill_(c.scale_prior_mean)
        self.head_depth = nn.Conv2d(128, 2, 1)
        self.glimpse_encoder = VectorEncoder(c.glimpse_px, c.z_what)
        self.glimpse_decoder = Decoder(c.z_what, 4, c.glimpse_px, base_width=32)  # rgb + alpha logit
        ys, xs = torch.meshgrid(torch.arange(G), torch.arange(G), indexing="ij")
        centres = torch.stack([(xs + 0.5) / G * 2 - 1, (ys + 0.5) / G * 2 - 1], dim=-1).reshape(-1, 2)
        self.register_buffer("cell_centres", centres.float())  # N,2 in [-1,1] (x, y)
        self.register_buffer("step", torch.zeros((), dtype=torch.long))
        self.register_buffer("restarts", torch.zeros((), dtype=torch.long))  # fresh draws so far (train_drm)
        # appearance prototypes of the cells (fit_object_appearance): which cells are objects
        self.register_buffer("what_prototypes", torch.zeros(c.what_clusters, c.z_what))
        self.register_buffer("prototype_is_object", torch.zeros(c.what_clusters, dtype=torch.bool))
        # an object cell's z^what within this distance of an object prototype is the object seen
        self.register_buffer("object_what_radius", torch.tensor(math.inf))

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # checkpoints written before ``restarts`` existed had none: no restart had happened
        state_dict.setdefault(prefix + "restarts", torch.zeros((), dtype=torch.long))
        # ... and before ``object_what_radius``: every present object-like cell counts as seen
        state_dict.setdefault(prefix + "object_what_radius", torch.tensor(math.inf))
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    @torch.no_grad()
    def init_background(self, images: torch.Tensor) -> None:
        """Start the static background at the per-pixel median of training images (B,3,H,W in [0,1]):
        with a fixed camera that is the table and the obstacles, which moving things rarely cover."""
        if self.bg_static is not None:
            median = images.median(dim=0, keepdim=True).values.clamp(0.02, 0.98)
            self.bg_static.copy_(torch.log(median / (1 - median)))

    # -- parameter groups: SPACE trains the foreground slower than the background ----------------
    def optimizers(self):
        bg = list(self.bg_encoder.parameters()) + list(self.bg_decoder.parameters())
        if self.bg_static is not None:
            bg.append(self.bg_static)
        bg_ids = {id(p) for p in bg}
        fg = [p for p in self.parameters() if id(p) not in bg_ids]
        return torch.optim.Adam(fg, lr=self.config.lr_fg), torch.optim.Adam(bg, lr=self.config.lr_bg)

    # -- spatial transformer ------------------------------------------------------------------------
    def _theta(self, where: torch.Tensor) -> torch.Tensor:
        """Glimpse -> image affine (B*N, 2, 3) from (scale x, scale y, centre x, centre y)."""
        sx, sy, cx, cy = where.unbind(-1)
        zeros = torch.zeros_like(sx)
        return torch.stack([torch.stack([sx, zeros, cx], -1), torch.stack([zeros, sy, cy], -1)], -2)

    def _theta_inverse(self, where: torch.Tensor) -> torch.Tensor:
        sx, sy, cx, cy = where.unbind(-1)
        zeros = torch.zeros_like(sx)
        return torch.stack([torch.stack([1 / sx, zeros, -cx / sx], -1),
                            torch.stack([zeros, 1 / sy, -cy / sy], -1)], -2)

    def _where(self, raw: torch.Tensor) -> torch.Tensor:
        """Pre-activation (scale x, scale y, shift x, shift y) -> (scale, centre) in image coordinates."""
        scale = torch.sigmoid(raw[..., :2])
        centre = self.cell_centres + torch.tanh(raw[..., 2:4]) * (2.0 / self.config.grid)
        return torch.cat([scale, centre], dim=-1)

    def _glimpses(self, images: torch.Tensor, where: torch.Tensor) -> torch.Tensor:
        """The B*N glimpses (g x g) that the cells' z^where cut out of the images."""
        B, N, g = images.shape[0], self.n_cells, self.config.glimpse_px
        grid = F.affine_grid(self._theta(where.reshape(B * N, 4)), (B * N, 3, g, g), align_corners=False)
        return F.grid_sample(images.repeat_interleave(N, 0), grid, align_corners=False)

    # -- forward ------------------------------------------------------------------------------------
    def forward(self, images: torch.Tensor, sample: bool = True) -> DRMOutput:
        """images: B,3,H,W in [0,1]."""
        c = self.config
        B, _, H, W = images.shape
        N, g = self.n_cells, c.glimpse_px
        step = int(self.step)
        tau = _linear(c.tau_start, c.tau_end, step, self.tau_anneal_steps)
        pres_prior = _linear(c.pres_prior_start, c.pres_prior_end, step, self.pres_anneal_steps)

        def draw(mu, std):
            return mu + std * torch.randn_like(std) if sample else mu

        # background
        bg_mu, bg_std = self.bg_encoder(images)
        z_bg = draw(bg_mu, bg_std)
        bg_logits = self.bg_decoder(z_bg)
        if self.bg_static is not None:
            bg_logits = bg_logits + self.bg_static
        rgb_bg = torch.sigmoid(bg_logits)
        # robot
        robot = c.robot_branch
        ro_mu = ro_std = mask_robot = rgb_robot = None
        if robot:
            ro_mu, ro_std = self.ro_encoder(images)
            z_ro = draw(ro_mu, ro_std)
            z_ro_mask, z_ro_rgb = z_ro.split([c.z_ro_mask, c.z_ro_rgb], dim=-1)
            mask_robot = torch.sigmoid(self.ro_mask_decoder(z_ro_mask))
            rgb_robot = torch.sigmoid(self.ro_rgb_decoder(z_ro))
        # objects
        feat = self.obj_encoder(images)  # B,128,G,G
        pres_logit = (8.8 * torch.tanh(self.head_pres(feat))).flatten(2).transpose(1, 2).squeeze(-1)  # B,N
        where_params = self.head_where(feat).flatten(2).transpose(1, 2)  # B,N,8
        where_mu, where_s = where_params[..., :4], F.softplus(where_params[..., 4:]) + 1e-4
        depth_params = self.head_depth(feat).flatten(2).transpose(1, 2)
        depth_mu, depth_s = depth_params[..., :1], F.softplus(depth_params[..., 1:]) + 1e-4
        where = self._where(draw(where_mu, where_s))  # B,N,4
        if self.training and step < c.where_warmup_steps:
            held = torch.tensor([c.scale_prior_mean] * 2 + [0.0, 0.0], device=images.device)
            where = self._where(held.expand_as(where_mu))
        z_depth = draw(depth_mu, depth_s)
        if sample:
            z_pres = RelaxedBernoulli(torch.tensor(tau), logits=pres_logit).rsample()
        else:
            z_pres = (pres_logit > 0).float()
        if self.training and step < c.pres_warmup_steps:
            z_pres = torch.ones_like(z_pres)
        # glimpses through the spatial transformer
        what_mu, what_std = self.glimpse_encoder(self._glimpses(images, where))
        z_what = draw(what_mu, what_std)
        glimpse_out = torch.sigmoid(self.glimpse_decoder(z_what))  # B*N,4,g,g
        inv = self._theta_inverse(where.reshape(B * N, 4))
        grid_back = F.affine_grid(inv, (B * N, 4, H, W), align_corners=False)
        pasted = F.grid_sample(glimpse_out, grid_back, align_corners=False).view(B, N, 4, H, W)
        rgb_cells, alpha_cells = pasted[:, :, :3], pasted[:, :, 3:]
        if self.training and step < c.alpha_warmup_steps:
            box = torch.ones(B * N, 1, g, g, device=images.device)
            alpha_cells = F.grid_sample(box, grid_back, align_corners=False).view(B, N, 1, H, W)
        alpha_cells = alpha_cells * z_pres.view(B, N, 1, 1, 1)
        # compositing
        alpha_fg = 1 - torch.prod(1 - alpha_cells.clamp(0, 1 - 1e-5), dim=1)  # B,1,H,W
        importance = alpha_cells * torch.exp(-z_depth.view(B, N, 1, 1, 1).clamp(-10, 10)) + 1e-8
        weights = importance / importance.sum(dim=1, keepdim=True)
        rgb_fg = (weights * rgb_cells).sum(dim=1)
        if self.training and step < c.bg_warmup_steps:
            if robot:
                mask_robot = mask_robot * 0.0
            alpha_fg = alpha_fg * 0.0
        if robot:
            mask_objects = (1 - mask_robot) * alpha_fg
            mask_bg = 1 - mask_robot - mask_objects
            recon = mask_robot * rgb_robot + mask_objects * rgb_fg + mask_bg * rgb_bg
        else:  # two components: the objects' cells and the background
            mask_objects = alpha_fg
            mask_bg = 1 - mask_objects
            recon = mask_objects * rgb_fg + mask_bg * rgb_bg

        # Eq. 1 likelihood, Eq. 3 KLs
        def log_normal(mu):
            return Normal(mu, c.sigma).log_prob(images)

        components = [torch.log(mask_robot + 1e-5) + log_normal(rgb_robot)] if robot else []
        components += [torch.log(mask_objects + 1e-5) + log_normal(rgb_fg),
                       torch.log(mask_bg.clamp_min(0) + 1e-5) + log_normal(rgb_bg)]
        log_mix = torch.logsumexp(torch.stack(components), dim=0)
        log_likelihood = log_mix.flatten(1).sum(1)
        standard = Normal(0.0, 1.0)
        kl_bg = kl_divergence(Normal(bg_mu, bg_std), standard).sum(-1)
        kl_robot = kl_divergence(Normal(ro_mu, ro_std), standard).sum(-1) if robot else torch.zeros_like(kl_bg)
        q_pres = torch.sigmoid(pres_logit).clamp(1e-5, 1 - 1e-5)
        kl_pres = (q_pres * torch.log(q_pres / pres_prior) + (1 - q_pres) * torch.log((1 - q_pres) / (1 - pres_prior))).sum(-1)
        where_prior = Normal(
            torch.tensor([c.scale_prior_mean] * 2 + [0.0, 0.0], device=images.device),
            torch.tensor([c.scale_prior_std] * 2 + [c.shift_prior_std] * 2, device=images.device),
        )
        kl_where = (kl_divergence(Normal(where_mu, where_s), where_prior).sum(-1) * z_pres).sum(-1)
        kl_depth = (kl_divergence(Normal(depth_mu, depth_s), standard).sum(-1) * z_pres).sum(-1)
        kl_what = (kl_divergence(Normal(what_mu, what_std), standard).sum(-1).view(B, N) * z_pres).sum(-1)
        # Eq. 4 inter-branch and Eq. 5 intra-branch entropy
        if robot:
            loss_inter = (alpha_cells.sum(dim=1) * mask_robot).flatten(1).sum(1)
        else:  # no robot mask to overlap with
            loss_inter = torch.zeros_like(kl_bg)
        p_cells = alpha_cells / (alpha_cells.sum(dim=1, keepdim=True) + 1e-8)
        loss_intra = (-(p_cells * torch.log(p_cells + 1e-8)).sum(dim=1) * alpha_fg).flatten(1).sum(1)
        kl_weight = min(1.0, step / c.object_kl_warmup_steps) if (self.training and c.object_kl_warmup_steps) else 1.0
        elbo = log_likelihood - kl_bg - kl_robot - kl_weight * (kl_pres + kl_where + kl_depth + kl_what)
        loss = (-elbo + c.alpha_inter * loss_inter + c.alpha_intra * loss_intra).mean()
        losses = {
            "loss": loss, "elbo": elbo.mean(), "log_likelihood": log_likelihood.mean(),
            "kl_bg": kl_bg.mean(), "kl_robot": kl_robot.mean(), "kl_pres": kl_pres.mean(),
            "kl_where": kl_where.mean(), "kl_what": kl_what.mean(), "kl_depth": kl_depth.mean(),
            "loss_inter": loss_inter.mean(), "loss_intra": loss_intra.mean(),
            "tau": torch.tensor(tau), "pres_prior": torch.tensor(pres_prior),
        }
        return DRMOutput(
            recon=recon, mask_robot=mask_robot, mask_objects=mask_objects, mask_cells=alpha_cells,
            rgb_bg=rgb_bg, rgb_robot=rgb_robot, rgb_cells=rgb_cells, rgb_objects=rgb_fg,
            glimpses=glimpse_out.view(B, N, 4, g, g)[:, :, :3], z_pres=z_pres, z_where=where, z_what=z_what,
            z_ro_mask=ro_mu[..., : c.z_ro_mask] if robot else None, z_ro_rgb=ro_mu[..., c.z_ro_mask:] if robot else None,
            z_bg=bg_mu, losses=losses,
        )

    def train_step(self, images: torch.Tensor, optimizers) -> dict[str, float]:
        self.train()
        out = self(images, sample=True)
        for opt in optimizers:
            opt.zero_grad()
        out.losses["loss"].backward()
        torch.nn.utils.clip_grad_norm_(self.parameters(), self.config.grad_clip)
        for opt in optimizers:
            opt.step()
        self.step += 1
        return {f"drm/{k}": float(v.detach()) for k, v in out.losses.items()}

    @torch.no_grad()
    def cell_latents(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The object branch's encoders alone (no decoding): each cell's z^pres logit (B,N), z^where
        (B,N,4, means) and z^what (B,N,Z, means)."""
        B = images.shape[0]
        feat = self.obj_encoder(images)
        pres_logit = (8.8 * torch.tanh(self.head_pres(feat))).flatten(2).transpose(1, 2).squeeze(-1)
        where = self._where(self.head_where(feat).flatten(2).transpose(1, 2)[..., :4])
        what, _ = self.glimpse_encoder(self._glimpses(images, where))
        return pres_logit, where, what.view(B, self.n_cells, -1)

    def _object_like(self, what: torch.Tensor) -> torch.Tensor:
        """1 where a cell's z^what is nearest an object prototype, else 0 (all 0 before fitting)."""
        nearest_prototype = torch.cdist(what, self.what_prototypes.expand(len(what), -1, -1)).argmin(-1)
        return self.prototype_is_object[nearest_prototype].float()

    @torch.no_grad()
    def object_mask(self, images: torch.Tensor, out: DRMOutput) -> torch.Tensor:
        """The objects' mask (B,1,H,W) from the cells that look like objects (``out`` = encode(images)),
        behind the robot: the cells over robot parts the robot mask missed are left out."""
        cells = out.mask_cells * self._object_like(self.cell_latents(images)[2])[:, :, None, None, None]
        behind = 1 - torch.prod(1 - cells.clamp(0, 1 - 1e-5), dim=1)
        return behind if out.mask_robot is None else (1 - out.mask_robot) * behind

    @torch.no_grad()
    def fit_object_appearance(self, images: torch.Tensor, near_px: int = 3, batch: int = 64) -> dict[str, float]:
        """Which cells are objects, learned from the trained model's own decompositions (no labels).

        A cell can turn on over a part of the robot that the robot mask misses (its dark links), and
        then z^pres alone does not say which cell is the object. Here the present cells' (z^pres >
        0.5) z^what over ``images`` (B,3,H,W) are clustered (k-means, ``what_clusters``); a cluster
        is an object prototype when its cells' masks lie mostly away from the robot mask (within
        ``near_px`` pixels of it, less than ``object_max_near_robot`` of their mass). z^pres says
        which cells are foreground; the clusters only tell the objects from the robot's links. The
        absent cells are left out: their z^what is whatever the encoder makes of empty table, and
        when k-means puts many of them with the object's cells, a test on the cluster's present
        share would reject the object. With fewer present cells than clusters no object is found.
        ``replan-bench diagnose`` reports how often the chosen cell is on the object next to how
        often the most present cell would have been (``object_cell_hit_rate[_top_pres]``).
        """
        from sklearn.cluster import KMeans

        what, present, near = [], [], []
        for i in range(0, len(images), batch):
            out = self.encode(images[i: i + batch])
            alpha = out.mask_cells[:, :, 0]
            if out.mask_robot is None:  # no robot branch: no robot mask to keep away from
                near.append(torch.zeros_like(out.z_pres))
            else:
                robot_zone = F.max_pool2d((out.mask_robot > 0.5).float(), 2 * near_px + 1, 1, near_px)
                near.append((alpha * robot_zone).flatten(2).sum(-1) / (alpha.flatten(2).sum(-1) + 1e-6))
            present.append(out.z_pres > 0.5)
            what.append(out.z_what)
        present = torch.cat(present).flatten().numpy()
        what = torch.cat(what).reshape(-1, self.config.z_what).numpy()[present]
        near = torch.cat(near).flatten().numpy()[present]
        k = self.config.what_clusters
        is_object = torch.zeros(k, dtype=torch.bool)
        if len(what) < k:  # (almost) no cell on: nothing to tell apart
            self.object_what_radius.fill_(math.inf)
            self.what_prototypes.zero_()
            self.prototype_is_object.copy_(is_object)
            return {"object_prototypes": 0.0}
        labels = KMeans(k, n_init=10, random_state=0).fit(what)
        for j in range(k):
            is_object[j] = bool(near[labels.labels_ == j].mean() < self.config.object_max_near_robot)
        self.what_prototypes.copy_(torch.as_tensor(labels.cluster_centers_, dtype=torch.float32))
        self.prototype_is_object.copy_(is_object)
        metrics = {"object_prototypes": float(is_object.sum())}
        on_object = is_object.numpy()[labels.labels_]
        self.object_what_radius.fill_(math.inf)
        if on_object.any():  # how far an object cell's look strays from its prototype when it is seen
            spread = np.linalg.norm(what - labels.cluster_centers_[labels.labels_], axis=1)[on_object]
            metrics["object_what_radius"] = float(np.quantile(spread, self.config.seen_what_quantile))
            self.object_what_radius.fill_(metrics["object_what_radius"])
        return metrics

    @torch.no_grad()
    def state_latent(self, images: torch.Tensor, n_objects: int) -> torch.Tensor:
        """REPlan's state latent (Sec. III-B: REM's input), from the encoders alone: the robot mask
        latent z^{ro,m} (mean) followed by z^{obj,where} (x, y centre, mean) of ``n_objects`` cells.

        The cells are the present ones (z^pres > 0.5) whose appearance is nearest an object
        prototype (:meth:`fit_object_appearance`), the most present first; before the prototypes
        are fitted, or when a frame has too few present object-like cells, the most present of the
        others fill in.

        Choice (docs/references.md hazard 1, object-cell identity): the chosen cells are ordered by
        their place in the grid's raster order, not tracked, so with several objects two can swap
        slots when they cross a row; with one object (the pushers) there is nothing to swap.
        """
        return self.state_latent_seen(images, n_objects)[0]

    @torch.no_grad()
    def state_latent_seen(self, images: torch.Tensor, n_objects: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``state_latent`` and, per frame and object, whether DRM sees the object (B, n_objects
        bool): its chosen cell is present and looks like an object (the module docstring)."""
        self.eval()
        parts, seen = [], torch.ones(len(images), n_objects, dtype=torch.bool)
        if self.config.robot_branch:  # without it, the objects' z^where alone
            ro_mu, _ = self.ro_encoder(images)
            parts.append(ro_mu[..., : self.config.z_ro_mask])
            if self.config.robot_keypoint:
                parts.append(self.robot_keypoint(parts[-1]))
        if n_objects > 0:
            pres_logit, where, what = self.cell_latents(images)
            cells = self._choose_cells(pres_logit, what, n_objects)
            parts.append(torch.gather(where[..., 2:], 1, cells.unsqueeze(-1).expand(-1, -1, 2)).flatten(1))
            if self.prototype_is_object.any():  # with no object found there is nothing to see
                chosen_what = torch.gather(what, 1, cells.unsqueeze(-1).expand(-1, -1, what.shape[-1]))
                look = torch.cdist(chosen_what, self.what_prototypes[self.prototype_is_object].expand(len(what), -1, -1))
                seen = (torch.gather(pres_logit, 1, cells) > 0) & (look.min(-1).values <= self.object_what_radius)
        return torch.cat(parts, dim=1), seen

    @property
    def robot_latent_dim(self) -> int:
        """The width of ``state_latent``'s robot part: z^{ro,m}, then the keypoint (x, y) if
        ``robot_keypoint``; 0 without the robot branch."""
        c = self.config
        return c.z_ro_mask + 2 * c.robot_keypoint if c.robot_branch else 0

    def robot_keypoint(self, z_ro_mask: torch.Tensor) -> torch.Tensor:
        """The centroid (B, 2: x, y) of the robot mask that ``z_ro_mask`` decodes to, in z^where's
        [-1, 1] image coordinates (pixel i's centre at 2 (i + 0.5) / size - 1)."""
        mask = torch.sigmoid(self.ro_mask_decoder(z_ro_mask))[:, 0]  # B,H,W
        size = mask.shape[-1]
        coords = (torch.arange(size, dtype=mask.dtype, device=mask.device) + 0.5) * 2 / size - 1
        total = mask.sum((1, 2)).clamp_min(1e-6)
        return torch.stack([(mask.sum(1) * coords).sum(1) / total, (mask.sum(2) * coords).sum(1) / total], dim=1)

    def _object_cells(self, images: torch.Tensor, n_objects: int) -> tuple[torch.Tensor, torch.Tensor]:
        """The indices (B, n_objects, raster order) of the cells taken as the objects, and every cell's z^where."""
        pres_logit, where, what = self.cell_latents(images)
        return self._choose_cells(pres_logit, what, n_objects), where

    def _choose_cells(self, pres_logit: torch.Tensor, what: torch.Tensor, n_objects: int) -> torch.Tensor:
        # |logit| <= 8.8: present object-like cells first, then the other present ones, then the
        # absent (an absent cell draws nothing, so its z^where says nothing, whatever its look)
        score = pres_logit + 20.0 * self._object_like(what) * (pres_logit > 0)
        return torch.topk(score, n_objects, dim=1).indices.sort(dim=1).values

    @torch.no_grad()
    def object_cells(self, images: torch.Tensor, n_objects: int) -> torch.Tensor:
        """The cells :meth:`state_latent` takes as the objects: (B, n_objects) indices."""
        self.eval()
        return self._object_cells(images, n_objects)[0]

    @torch.no_grad()
    def decode_state_latent(self, latent: np.ndarray, n_objects: int) -> tuple[np.ndarray, np.ndarray]:
        """A state latent made visible: the robot mask decoded from z^{ro,m} (H, W) and the objects'
        z^where centres in pixels (n_objects, 2: x, y)."""
        c, robot = self.config, self.robot_latent_dim
        z = torch.as_tensor(np.asarray(latent, dtype=np.float32))
        mask = torch.sigmoid(self.ro_mask_decoder(z[None, : c.z_ro_mask]))[0, 0].numpy()
        centres = (z[robot: robot + 2 * n_objects].view(-1, 2).numpy() + 1) / 2 * c.image_size - 0.5
        return mask, centres

    @torch.no_grad()
    def encode(self, images: torch.Tensor) -> DRMOutput:
        self.eval()
        return self(images, sample=False)


def train_drm(drm: DRM, optimizers, images: np.ndarray, steps: int, batch: int, rng: np.random.Generator) -> dict:
    """``steps`` more training steps on random batches of the uint8 ``images``; the static
    background starts at their median on the very first step.

    With ``DRMConfig.restarts``, at ``restart_check_step`` a DRM that has found no object on 64 of
    ``images`` (no object prototype, :meth:`DRM.fit_object_appearance`) is restarted from a fresh
    draw (:func:`restart_drm`) and this call returns at once with ``drm/restarted`` 1: the caller's
    step count starts again from 0."""
    metrics = {}
    if int(drm.step) == 0:
        start_background(drm, images, rng)
    c = drm.config
    for _ in range(steps):
        metrics = drm.train_step(images_to_tensor(images[rng.integers(0, len(images), size=batch)]), optimizers)
        if int(drm.step) == c.restart_check_step and int(drm.restarts) < c.restarts:
            sample = images_to_tensor(images[rng.choice(len(images), size=min(len(images), 64), replace=False)])
            if not drm.fit_object_appearance(sample)["object_prototypes"]:
                cells_on = decomposition_health(drm.encode(sample))["cells_on"]
                restart_drm(drm, optimizers)
                return {**metrics, "drm/restarted": 1.0, "drm/restarts": float(drm.restarts),
                        "drm/cells_on_at_check": cells_on}
    return metrics


@torch.no_grad()
def restart_drm(drm: DRM, optimizers) -> None:
    """Every weight of ``drm`` from a fresh initialisation (the next draw of torch's generator),
    its step at 0 (the warm-ups and annealing start again) and its optimisers' moments cleared;
    ``drm.restarts`` counts the restarts."""
    restarts = int(drm.restarts) + 1
    drm.load_state_dict(DRM(drm.config, drm.train_steps).state_dict())
    drm.restarts.fill_(restarts)
    for optimizer in optimizers:
        optimizer.state.clear()


def start_background(drm: DRM, images: np.ndarray, rng: np.random.Generator, sample: int = 512) -> None:
    """The static background at the per-pixel median of up to ``sample`` random uint8 ``images``."""
    drm.init_background(images_to_tensor(images[rng.choice(len(images), size=min(len(images), sample), replace=False)]))


def decomposition_health(out: DRMOutput) -> dict[str, float]:
    """Detects the known failure modes: no cell on, or the background explaining everything."""
    health = {"robot_fraction": float(out.mask_robot.mean())} if out.mask_robot is not None else {}
    health.update({
        "object_fraction": float(out.mask_objects.mean()),
        "cells_on": float(out.z_pres.sum(1).float().mean()),
    })
    return health

