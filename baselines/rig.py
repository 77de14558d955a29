"""RIG (Nair et al., NeurIPS 2018, "Visual Reinforcement Learning with Imagined Goals") as a ``Method``.

RIG's Algorithm 1 on this benchmark's training loop (``harness/train.py``):

- Representation: a beta-VAE (``rlcore/vae.py``) trained on the random-exploration images,
  then frozen; the latents of the exploration images are kept (``exploration_latents``, their
  statistics are the representation's health metrics). A state or goal image s is represented
  by the encoder mean, z = e(s) = mu(s).
- Policy: TD3 (``rlcore/td3.py``, the run's ``config.td3``) on (z, z_g), with RIG's latent-distance
  reward (Sec. 4: -||e(s) - e(g)||_A, A = I), the plain Euclidean norm

      r(s_{t+1}, g) = -||z_{t+1} - z_g||_2      (REPlan: the L1 norm, Eq. 12)

  and no intrinsic bonus.
- No planning: the policy pursues the goal image's latent z_g for the whole episode (no subgoals).
- Relabelling: the shared ``rlcore.her.HERReplayBuffer`` with the run's ``config.her``: future
  achieved latents (``future_p``), and generated goals (``generated_p``) drawn from the VAE prior
  N(0, I), RIG's "imagined goals" (rlkit: ``sample_from_true_prior=True``).

Choices where the paper is silent, or where this benchmark departs from the reference code
(rlkit ``examples/rig/pusher/rig.py``):

- rollout goals: RIG practises on goals imagined from the prior during training; here, as for
  every method of the benchmark, each training episode pursues the environment's goal image (the
  same goal distribution REPlan gets), and the prior enters through relabelling only;
- relabelling fractions: the run's shared ``config.her`` (future 0.7, prior 0.1, stored 0.2) so
  that RIG and REPlan relabel alike; rlkit's pusher uses future 0.4, prior 0.5, stored 0.1,
  i.e. the override ``her: {future_p: 0.4, generated_p: 0.5}``;
- TD3 and exploration: the run's ``config.td3`` (256x256 MLPs, Gaussian noise 0.1) and the
  loop's epsilon-random actions, shared with REPlan; rlkit uses 400x300 MLPs and OU noise 0.2;
  the reward is unbounded below, so ``target_clip`` stays as configured (None by default);
- the VAE is trained once, before RL, and never fine-tuned online (the ``Method`` contract: the
  latents in the replay buffer never go stale);
- diagnostics (``diagnose``): on the same held-out random-exploration images as REPlan's
  (``rlcore.probes.collect_labelled``, ``DIAGNOSE_SEED``): the reconstruction error, a linear
  probe from the latent to the objects' planar positions (next to the probe that ignores the
  image), and a figure of reconstructions and decoded prior samples (``vae_reconstruction.png``);
  ``fit_vae``, ``vae_health`` and ``VAERepresentation`` (``rlcore/vae.py``) and
  ``vae_diagnostics`` (``rlcore/vae_diagnostics.py``) are shared with the other VAE methods
  (LEAP, RIS, REPlan w/o DRM in ``replan/ablations.py``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from rlcore.method import EnvSpec, Method, PursuesTheGoal
from rlcore.registry import register_method
from rlcore.td3 import TD3
from rlcore.vae import VAERepresentation
from rlcore.vae_diagnostics import vae_diagnostics

if TYPE_CHECKING:  # the harness builds the config; a method only reads it
    from harness.config import RunConfig


@register_method("rig")
class RIG(VAERepresentation, PursuesTheGoal, Method):

    def __init__(self, config: RunConfig, spec: EnvSpec, seed: int):
        self._init_representation(config, spec, seed)
        self.td3 = TD3(self.latent_dim, self.latent_dim, spec.action_dim, config.td3)
        self._goal: np.ndarray | None = None

    # -- reward and goals (acting: PursuesTheGoal) ---------------------------------------------------
    def latent_reward(self, achieved, goal):
        return -np.linalg.norm(achieved - goal, axis=-1)

    def goal_sampler(self, rng):
        """Imagined goals: samples of the VAE prior N(0, I)."""
        return lambda n: rng.standard_normal((n, self.latent_dim)).astype(np.float32)

    # -- learning ---------------------------------------------------------------------------------
    def train_epoch(self, buffer, trajectories, rng):
        return self.relabelled_updates(buffer, rng, self.td3.train)

    def diagnose(self, envs, config, images, figures):
        return vae_diagnostics(self.vae, self.spec.n_objects, envs, config, figures)

    # -- checkpoints ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {**self._representation_state(), "td3": self.td3.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self._load_representation_state(state)
        self.td3.load_state_dict(state["td3"])
