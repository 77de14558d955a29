"""DR-GRL (Qian, You, Zhou, He, RA-L 2022, "Weakly Supervised Disentangled Representation for
Goal-conditioned Reinforcement Learning", arXiv 2202.13624) as a ``Method``.

There is no public code. What this follows, and nothing else:

- the REPlan paper (``shared/paper/replan-ral2023.tex``): DR-GRL "learns compact representations
  capable of disentangling different attributes of objects, which are then utilized for state
  abstraction and reward function calculation of the GC policies" (Sec. IV-A); it "decomposes
  object representations from the background for robot control", after SPACE / SCALOR (Sec.
  III-A), and only the objects from the background: it "cannot learn robot representations"
  (Sec. II-B, IV-C); it is a greedy goal-reaching policy without planning, "slightly improved
  compared to RIG, due to the learned object-centric representations" (Sec. IV-B); TD3 is the RL
  algorithm of every method (Sec. IV-A);
- DR-GRL's abstract: a Spatial Transform AutoEncoder learns, weakly supervised, a representation
  whose parts correspond to object attributes (shape, colour, position); it can "recombine and
  recode the representations to generate unseen goals" for the agent to practise on; its manifold
  "maintains consistency with the physical position, which is beneficial for reward calculation".

On this benchmark's training loop (``harness/train.py``):

- Representation: REPlan's DRM (``replan/drm.py``, the run's ``config.drm``) with
  ``robot_branch = False`` (``build_config`` sets it for ``--method dr-grl`` and refuses an
  override back to true): the background and the G x G SPACE-style object cells (z^pres, z^where
  through a spatial transformer, z^what for the glimpse's shape and colour) explain every pixel;
  Eq. 1 has two components. Trained on the random-exploration images, then frozen (the latents in
  the replay buffer never go stale). DR-GRL's weak supervision is not reproduced: the paper we
  have does not say what it was, and every method here learns from images alone.
- State abstraction: the cells, grouped into K appearance slots (``drgrl.slots``, 4). After DRM
  is frozen, the z^what of the present cells (z^pres = 1, i.e. logit > 0, as DRM's encoder
  decides) over exploration images are clustered by k-means into K prototypes, ordered by how
  many present cells each holds. In every frame each present cell joins the slot of its nearest
  prototype; slot k is then

      [x_k, y_k, n_k, what_k]:  the mean z^where centre of its present cells (image coords in
      [-1, 1]), their number n_k, and their mean z^what (Z values),

  and the latent is the K slots in prototype order: K * (3 + Z) values (76 at the defaults).
  An empty slot reads centre (0, 0), n = 0 and its prototype's z^what.
- Robot: with no robot branch the cells must explain the arm too, so the robot appears as the
  slots its links' cells fall into (a mean centre of several cells follows its pose). No slot is
  labelled "robot" or "object": both are slots of the same kind, as DR-GRL's representation is
  object-centric throughout.
- Cell identity (docs/references.md hazard 1): which grid cell holds an object changes as it moves,
  and so does the rank of its z^pres; a latent that took the K most present cells in raster
  or z^pres order would swap slots between frames. Here a slot is an appearance class, fixed
  once DRM is frozen, so the puck's slot stays the puck's slot wherever it goes, and averaging
  within a slot makes it indifferent to which (and how many) cells the arm's links occupy. It
  fails when two things look alike (same prototype: their centres are averaged) or when a cell's
  z^what lies near a boundary between prototypes (it can flicker between two slots).
- Policy: TD3 (``rlcore/td3.py``, ``config.td3``) on (z, z_g) with the reward

      r(s_{t+1}, g) = -|| P(z_{t+1}) - P(z_g) ||_2

  P keeping the slots' positions (``drgrl.reward_attributes = ("where",)``): the attribute the
  abstract calls consistent with physical position; shape and colour do not change when the task
  is done, and a goal's z^what differs from the state's mostly by how the glimpse was cut. The
  L2 norm is RIG's (DR-GRL is presented as RIG's successor); ``reward_norm: l1`` gives REPlan's.
  No intrinsic bonus.
- No planning: the policy pursues the goal image's latent z_g for the whole episode.
- Relabelling: the shared ``rlcore.her.HERReplayBuffer`` with the run's ``config.her``: future
  achieved latents (``future_p``) and generated goals (``generated_p``) made as the abstract
  describes, by recombining representations: each slot of a generated goal comes from a
  different seen latent drawn at random (the exploration latents plus the latest collected ones),
  i.e. the scene's things at positions they were seen at, in combinations that may not have been
  seen (``drgrl.generated_goals: recombine``; ``seen`` draws whole seen latents, as REPlan). The
  abstract's "recode" (decode the recombined scene and encode it again) is left out: the decoder
  has no canvas for a recombined background, and the slots are already valid latents.

Diagnostics (``diagnose``, on the same held-out random-exploration images as REPlan's:
``rlcore.probes.collect_labelled``, ``DIAGNOSE_SEED``; the labels are for evaluation only):

- ``reconstruction_mse``; ``foreground_iou``: the present cells' mask (> 0.5) against the robot
  and the goal objects together (everything that moves, which is what the cells must explain
  here); ``robot_coverage``: the fraction of the robot's pixels under a present cell;
- ``robot_iou`` is not reported: without a robot branch there is no robot mask;
- with objects: ``object_position_error_m`` / ``object_position_spread_m`` (the shared linear
  probe, ``rlcore.probes.object_position_scores``, from every slot's centre); the object slot(s)
  are the ``n_objects`` slots whose centres fall on the objects most often on the even
  episodes, and on the odd ones ``object_cell_hit_rate`` (``rlcore.probes.cell_hit_rate``) and
  ``object_iou`` (those slots' cells' mask against the objects) measure them, ``object_slot``
  names the (first) slot;
- Fig. 5 sweeps (``rlcore/consistency.py``): Spearman's rho of latent (slot centres) against
  physical distance over the object sweep and over the robot sweep (the robot is in the slots
  too), and ``drm_consistency.png``; ``drgrl_decomposition.png``: image, reconstruction, cells'
  mask, background, and the slot centres drawn on the image.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
import torch.nn.functional as F

from replan.drm import DRM, decomposition_health, train_drm
from rlcore import consistency
from rlcore.conv import images_to_tensor
from rlcore.errors import ConfigError
from rlcore.method import EnvSpec, Method, PursuesTheGoal, freeze
from rlcore.plots import consistency_embeddings, plt, save
from rlcore.probes import DIAGNOSE_SEED, cell_hit_rate, collect_labelled, iou, object_position_scores
from rlcore.registry import config_section, register_method
from rlcore.td3 import TD3

if TYPE_CHECKING:  # the harness builds the config; a method only reads it
    from harness.config import RunConfig

SLOT_ATTRIBUTES = ("where", "pres", "what")
REWARD_NORMS = ("l2", "l1")
GENERATED_GOALS = ("recombine", "seen")
POOL_CAPACITY = 20_000  # seen latents for generated goals: the exploration ones + the latest collected
ENCODE_BATCH = 64
EMPTY_SLOT_WEIGHT = 1e-3  # an empty slot reads centre 0 and its prototype's z^what


@config_section("drgrl")
@dataclass(frozen=True)
class DRGRLConfig:
    slots: int = 4  # K appearance slots: k-means clusters of the present cells' z^what
    reward_attributes: tuple[str, ...] = ("where",)  # which slot attributes the reward compares
    reward_norm: str = "l2"
    generated_goals: str = "recombine"  # HER's generated goals: slots recombined, or whole seen latents
    appearance_sample: int = 800  # exploration images whose cells the prototypes are fitted on

    def __post_init__(self):  # checked when build_config applies an override, before a run folder is written
        if self.slots < 1:
            raise ConfigError(f"drgrl.slots must be at least 1, got {self.slots}")
        unknown = [a for a in self.reward_attributes if a not in SLOT_ATTRIBUTES]
        if unknown or not self.reward_attributes:
            raise ConfigError(f"drgrl.reward_attributes takes a non-empty list of {', '.join(SLOT_ATTRIBUTES)}, "
                              f"got {list(self.reward_attributes)}")
        if self.reward_norm not in REWARD_NORMS:
            raise ConfigError(f"drgrl.reward_norm must be one of {', '.join(REWARD_NORMS)}, got {self.reward_norm!r}")
        if self.generated_goals not in GENERATED_GOALS:
            raise ConfigError(f"drgrl.generated_goals must be one of {', '.join(GENERATED_GOALS)}, "
                              f"got {self.generated_goals!r}")


def slot_assignment(pres_logit: torch.Tensor, what: torch.Tensor, prototypes: torch.Tensor) -> torch.Tensor:
    """(B, N, K) weights: 1 where cell n is present (logit > 0) and its z^what is nearest prototype k."""
    nearest = torch.cdist(what, prototypes.expand(len(what), -1, -1)).argmin(-1)
    return F.one_hot(nearest, len(prototypes)).float() * (pres_logit > 0).float().unsqueeze(-1)


def slot_latent(pres_logit: torch.Tensor, where: torch.Tensor, what: torch.Tensor,
                prototypes: torch.Tensor) -> torch.Tensor:
    """DR-GRL's state latent from the cells (the module docstring): pres_logit (B, N), where (B, N, 4:
    scale x, y, centre x, y), what (B, N, Z), prototypes (K, Z) -> (B, K * (3 + Z)), slot k being
    [mean centre (2), number of cells, mean z^what] of the present cells nearest prototype k."""
    weights = slot_assignment(pres_logit, what, prototypes)  # B,N,K
    count = weights.sum(1)  # B,K
    denominator = (count + EMPTY_SLOT_WEIGHT).unsqueeze(-1)
    centre = torch.einsum("bnk,bnc->bkc", weights, where[..., 2:]) / denominator
    mean_what = (torch.einsum("bnk,bnz->bkz", weights, what) + EMPTY_SLOT_WEIGHT * prototypes) / denominator
    return torch.cat([centre, count.unsqueeze(-1), mean_what], dim=-1).flatten(1)


def recombined_goals(pool: np.ndarray, n: int, slots: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` goals whose every slot comes from a seen latent of ``pool`` (M, K * W) drawn on its own."""
    by_slot = pool.reshape(len(pool), slots, -1)
    pick = rng.integers(0, len(pool), size=(n, slots))
    return by_slot[pick, np.arange(slots)].reshape(n, -1).astype(np.float32)


@register_method("dr-grl", trains_drm=True, robot_branch=False)
class DRGRL(PursuesTheGoal, Method):

    def __init__(self, config: RunConfig, spec: EnvSpec, seed: int):
        if config.drm.robot_branch:
            raise ConfigError("dr-grl has no robot branch: drm.robot_branch must be false "
                              "(build_config sets it for --method dr-grl)")
        if config.drm.image_size != spec.image_size:
            raise ConfigError(f"drm.image_size is {config.drm.image_size} but the budget's images are "
                              f"{spec.image_size} px; set both to the same size")
        self.config, self.spec, self.settings = config, spec, config.drgrl
        torch.manual_seed(seed)
        self.drm = DRM(config.drm, train_steps=config.budget.representation_steps)
        self.drm_optimizers = self.drm.optimizers()
        self.n_slots = self.settings.slots
        self.slot_width = 3 + config.drm.z_what
        self.latent_dim = self.n_slots * self.slot_width
        self.prototypes = torch.zeros(self.n_slots, config.drm.z_what)
        self.reward_mask = self.attribute_mask(self.settings.reward_attributes)
        self.td3 = TD3(self.latent_dim, self.latent_dim, spec.action_dim, config.td3)
        self.pool = np.zeros((0, self.latent_dim), dtype=np.float32)
        self.rng = np.random.default_rng(seed)
        self._goal: np.ndarray | None = None
        self.frozen = False

    def attribute_mask(self, attributes) -> np.ndarray:
        """(D,) booleans: which entries of the latent are the slots' ``attributes`` (where, pres, what)."""
        columns = {"where": [0, 1], "pres": [2], "what": list(range(3, self.slot_width))}
        slot = np.zeros(self.slot_width, dtype=bool)
        for name in attributes:
            slot[columns[name]] = True
        return np.tile(slot, self.n_slots)

    # -- representation --------------------------------------------------------------------------
    def fit_representation(self, images: np.ndarray, steps: int, rng: np.random.Generator) -> dict[str, float]:
        """``steps`` more DRM steps (no robot branch) on random batches of ``images``, as REPlan's."""
        return train_drm(self.drm, self.drm_optimizers, images, steps, self.config.budget.representation_batch, rng)

    def finish_representation(self, images: np.ndarray) -> dict[str, float]:
        """Freeze DRM, fit the slots' appearance prototypes, and keep the exploration latents."""
        self._freeze()
        sample = images[self.rng.choice(len(images), size=min(len(images), self.settings.appearance_sample),
                                        replace=False)]
        metrics = self.fit_slots(sample)
        self.pool = self.encode(images)
        metrics.update({f"drm/{k}": v for k, v in decomposition_health(self.drm.encode(images_to_tensor(images[:64]))).items()})
        metrics["drgrl/slot_cells_mean"] = float(self.pool.reshape(len(self.pool), self.n_slots, -1)[..., 2].mean())
        return metrics

    @torch.no_grad()
    def fit_slots(self, images: np.ndarray) -> dict[str, float]:
        """k-means (K = ``drgrl.slots``) on the z^what of the present cells of ``images``, the clusters
        ordered by how many present cells they hold. When fewer cells are present than K (no cell
        turned on: DRM's known failure), every cell is clustered instead, and
        ``drgrl/slots_from_present`` reports 0."""
        from sklearn.cluster import KMeans

        logits, whats = [], []
        for i in range(0, len(images), ENCODE_BATCH):
            pres_logit, _, what = self.drm.cell_latents(images_to_tensor(images[i: i + ENCODE_BATCH]))
            logits.append(pres_logit.flatten())
            whats.append(what.reshape(-1, what.shape[-1]))
        present, what = torch.cat(logits) > 0, torch.cat(whats)
        from_present = int(present.sum()) >= self.n_slots
        points = (what[present] if from_present else what).numpy().astype(np.float64)
        kmeans = KMeans(self.n_slots, n_init=10, random_state=0).fit(points)
        sizes = np.bincount(kmeans.labels_, minlength=self.n_slots)
        order = np.argsort(-sizes, kind="stable")
        self.prototypes = torch.as_tensor(kmeans.cluster_centers_[order], dtype=torch.float32)
        return {"drgrl/slots_from_present": float(from_present),
                "drgrl/present_cells_per_image": float(present.sum()) / len(images)}

    def _freeze(self) -> None:
        self.frozen = True
        freeze(self.drm)

    @torch.no_grad()
    def encode(self, images: np.ndarray) -> np.ndarray:
        """The slots (module docstring) from DRM's object encoders alone: uint8 (B,H,W,3) -> (B, K * (3 + Z))."""
        chunks = []
        for i in range(0, len(images), ENCODE_BATCH):
            self.drm.eval()
            pres_logit, where, what = self.drm.cell_latents(images_to_tensor(images[i: i + ENCODE_BATCH]))
            chunks.append(slot_latent(pres_logit, where, what, self.prototypes).numpy())
        return np.concatenate(chunks).astype(np.float32)

    def slot_centres(self, latents: np.ndarray) -> np.ndarray:
        """(B, K * 2): every slot's mean z^where centre (x, y) in [-1, 1]."""
        return np.asarray(latents).reshape(len(latents), self.n_slots, -1)[..., :2].reshape(len(latents), -1)

    # -- reward and goals (acting: PursuesTheGoal) ---------------------------------------------------
    def latent_reward(self, achieved, goal):
        difference = (np.asarray(achieved) - np.asarray(goal))[..., self.reward_mask]
        if self.settings.reward_norm == "l1":
            return -np.abs(difference).sum(axis=-1)
        return -np.linalg.norm(difference, axis=-1)

    def goal_sampler(self, rng):
        """Generated goals: seen slots recombined (``recombine``), or whole seen latents (``seen``)."""
        if self.settings.generated_goals == "seen":
            return lambda n: self.pool[rng.integers(0, len(self.pool), size=n)]
        return lambda n: recombined_goals(self.pool, n, self.n_slots, rng)

    # -- learning ---------------------------------------------------------------------------------
    def train_epoch(self, buffer, trajectories, rng):
        self.pool = np.concatenate([self.pool, trajectories.reshape(-1, self.latent_dim)])[-POOL_CAPACITY:]
        return self.relabelled_updates(buffer, rng, self.td3.train)

    @torch.no_grad()
    def diagnose(self, envs, config, images, figures):
        """The measurements of the module docstring, on one environment (``envs``: a 1-env vector env)."""
        env = envs.envs[0]
        data = collect_labelled(env, config.budget.diagnose_episodes, seed=DIAGNOSE_SEED)
        latents = self.encode(data["images"])
        cells, slot_masks, mse = [], [], []
        for i in range(0, len(data["images"]), ENCODE_BATCH):
            x = images_to_tensor(data["images"][i: i + ENCODE_BATCH])
            out = self.drm.encode(x)
            pres_logit, _, what = self.drm.cell_latents(x)
            weights = slot_assignment(pres_logit, what, self.prototypes)  # B,N,K
            alpha = out.mask_cells[:, :, 0].clamp(0, 1 - 1e-5)  # B,N,H,W (z^pres already applied)
            slot_masks.append(torch.stack([1 - torch.prod(1 - alpha * weights[:, :, k, None, None], dim=1)
                                           for k in range(self.n_slots)], dim=1).numpy() > 0.5)  # B,K,H,W
            cells.append(out.mask_objects[:, 0].numpy() > 0.5)
            mse.append(((out.recon - x) ** 2).mean(dim=(1, 2, 3)).numpy())
        cells, slot_masks = np.concatenate(cells), np.concatenate(slot_masks)
        moving = data["robot"] | data["objects"]
        scores = {"reconstruction_mse": float(np.concatenate(mse).mean()), "heldout_images": len(data["images"]),
                  "foreground_iou": iou(cells, moving),
                  "robot_coverage": float((cells & data["robot"]).sum() / max(1, data["robot"].sum())),
                  "policy_episodes": 0}
        n_objects = self.spec.n_objects
        if n_objects:
            centres = self.slot_centres(latents)
            scores.update(object_position_scores(centres, data))
            fit = data["episode"] % 2 == 0
            per_slot = [cell_hit_rate(centres[fit][:, 2 * k: 2 * k + 2], data["objects"][fit])
                        for k in range(self.n_slots)]
            chosen = np.sort(np.argsort(-np.asarray(per_slot), kind="stable")[:n_objects])
            columns = np.stack([[2 * k, 2 * k + 1] for k in chosen]).ravel()
            scores["object_slot"] = int(chosen[0])
            scores["object_cell_hit_rate"] = cell_hit_rate(centres[~fit][:, columns], data["objects"][~fit])
            scores["object_iou"] = iou(slot_masks[~fit][:, chosen].any(axis=1), data["objects"][~fit])
        scores.update(self._consistency(env, DIAGNOSE_SEED, config.budget.diagnose_grid, figures))
        pick = np.linspace(0, len(data["images"]) - 1, min(4, len(data["images"]))).astype(int)
        self._decomposition_figure(data["images"][pick], latents[pick], figures / "drgrl_decomposition.png")
        return scores

    def _consistency(self, env, seed: int, n: int, figures) -> dict[str, float]:
        """Fig. 5 on the slot centres: the object sweep (when the task has objects) and the robot sweep."""
        sweeps = {"robot (slot centres)": consistency.robot_sweep(env, seed, n)}
        if self.spec.n_objects:
            sweeps = {"object (slot centres)": consistency.object_sweep(env, seed, n), **sweeps}
        scores, embeddings = {}, {}
        for name, (sweep_images, xy) in sweeps.items():
            key = name.split()[0]
            centres = self.slot_centres(self.encode(sweep_images))
            if len(np.unique(centres, axis=0)) < 2:  # one latent for the whole sweep (no cell on): no ranks, and
                scores[f"{key}_distance_spearman"] = float("nan")  # t-SNE of identical points crashes sklearn
                embeddings[name] = (np.zeros((len(centres), 2)), xy, float("nan"))
                continue
            scores[f"{key}_distance_spearman"] = consistency.distance_rank_correlation(centres, xy)
            embeddings[name] = (consistency.embed_2d(centres, seed), xy, scores[f"{key}_distance_spearman"])
        consistency_embeddings(embeddings, figures / "drm_consistency.png")
        return scores

    def _decomposition_figure(self, images: np.ndarray, latents: np.ndarray, path) -> None:
        """Per image: the image, DRM's reconstruction, the cells' mask, the background, and the slots'
        centres on the image (one colour a slot, marker size by its number of cells; empty slots not drawn)."""
        with torch.no_grad():
            out = self.drm.encode(images_to_tensor(images))
        size = images.shape[1]
        slots = latents.reshape(len(latents), self.n_slots, -1)
        columns = ["image", "reconstruction", "cells' mask", "background", "slots"]
        fig, axes = plt.subplots(len(images), len(columns), figsize=(1.6 * len(columns), 1.6 * len(images)),
                                 squeeze=False)
        for i in range(len(images)):
            panels = [images[i], out.recon[i].permute(1, 2, 0).clamp(0, 1).numpy(), out.mask_objects[i, 0].numpy(),
                      out.rgb_bg[i].permute(1, 2, 0).clamp(0, 1).numpy(), images[i]]
            for j, (ax, panel) in enumerate(zip(axes[i], panels)):
                ax.imshow(panel, cmap="gray" if panel.ndim == 2 else None, vmin=0, vmax=1 if panel.ndim == 2 else None)
                ax.set_xticks([]), ax.set_yticks([])
                if i == 0:
                    ax.set_title(columns[j], fontsize=7)
            for k in range(self.n_slots):
                x, y, count = slots[i, k, :3]
                if count > 0.5:
                    axes[i, -1].scatter([(x + 1) / 2 * size - 0.5], [(y + 1) / 2 * size - 0.5], s=12 * count,
                                        color=f"C{k}", edgecolors="white", linewidths=0.5)
        save(fig, path)

    # -- checkpoints ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {"drm": self.drm.state_dict(), "drm_optimizers": [o.state_dict() for o in self.drm_optimizers],
                "prototypes": self.prototypes.clone(), "td3": self.td3.state_dict(), "pool": self.pool,
                "rng": self.rng.bit_generator.state, "frozen": self.frozen}

    def load_state_dict(self, state: dict) -> None:
        self.drm.load_state_dict(state["drm"])
        for optimizer, s in zip(self.drm_optimizers, state["drm_optimizers"]):
            optimizer.load_state_dict(s)
        self.prototypes = torch.as_tensor(state["prototypes"], dtype=torch.float32).clone()
        self.td3.load_state_dict(state["td3"])
        self.pool = state["pool"]
        self.rng.bit_generator.state = state["rng"]
        if state["frozen"]:
            self._freeze()
