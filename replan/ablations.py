"""REPlan's ablations (Sec. IV, "Ablation Study of Each Component", Table I of the paper), each a ``--method`` of ``replan-bench``.

Each one is REPlan (``replan/agent.py``) with one piece removed or swapped through REPlan's hooks;
everything else (CEM over N subgoals replanned every t_n = T/(N+1) steps, subgoals projected onto
seen latents, TD3 + HER with future and generated goals from the seen-state pool, the L1 latent
reward of Eq. 12) is REPlan's, with the run's config sections.

- ``replan-no-cm`` (``REPlanNoCM``), "REPlan w/o CM": no curiosity module. The bonus b of Eq.
  10-11 is always 0 and no episodic memory is ever built; ``curiosity_enabled`` is false in its
  config and ``build_config`` refuses an override that sets it true (the class ignores the flag
  in any case). DRM, REM (trained as in REPlan: the planner still needs it) and the planner stay.
- ``replan-no-drm`` (``REPlanNoDRM``), "REPlan w/o DRM uses VAE as the encoder": the beta-VAE of
  ``rlcore/vae.py`` (the run's ``config.vae``, trained on the same exploration images and
  then frozen) replaces DRM; the state latent is the VAE posterior mean mu(s), which REM,
  the planner, the curiosity module and TD3 + HER use exactly as REPlan uses DRM's latent.
- ``replan-no-rem-cm`` (``REPlanNoREMCM``), "REPlan w/o REM&CM replaces the subgoal metric with
  TDMs, which is similar to LEAP": no REM and no curiosity; the CEM planner scores subgoal chains
  with a temporal difference model (``rlcore/tdm.py``, the run's ``config.tdm``) trained on
  the replay buffer; DRM, the planner and TD3 + HER stay.

Choices where the paper is silent:

- every ablation measures the task's goal as REPlan does (``final_goal_reward``: on the object
  parts of the latent), except w/o DRM, whose VAE latent has no object part: there every goal is
  measured on the whole latent;
- w/o DRM: the VAE is RIG's (latent size 4, beta 10/128, ``config.vae``), not resized to DRM's
  latent (8 + 2 per object); ``vae: {latent_dim: 10}`` gives push the same width. Its reward is
  REPlan's L1 distance (Eq. 12), not RIG's L2, and its generated goals are seen latents (REPlan's
  pool), not prior samples: only the encoder changes. Its diagnostics are RIG's
  (``rlcore.vae_diagnostics.vae_diagnostics``: nothing DRM-specific) plus REM's pair accuracy on fresh
  episodes of the trained policy, as REPlan's;
- w/o REM&CM: the TDM trains for ``tdm.updates_per_epoch`` steps per epoch (default: the
  budget's ``policy_updates_per_epoch``; the TDM is an actor-critic like the policy, where REM
  is a classifier with ``rem_steps_per_epoch``) on the run's HER batches (future, generated and
  stored goals); a hop of the plan is worth ``TDM.reachability`` at tau = t_n - 1 (the distance
  after the t_n steps of a segment; tau = 0 is one step), clipped to the TDM's ``max_tau``, so
  Eq. 8's sum of reachabilities becomes a sum of exp(-predicted distance / scale). The TDM's own
  actor is not used to act: the TD3 + HER policy pursues the subgoals, as in REPlan. Its
  diagnostics are REPlan's DRM measurements (decomposition, consistency, subgoals) without REM's
  accuracy; the heatmap of Fig. 6 shows the TDM's reachability (``tdm_heatmap.png``, score
  ``tdm_reachability_start_mean``).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from replan.agent import REPlan
from replan.diagnostics import rem_scores
from rlcore.errors import ConfigError
from rlcore.method import EnvSpec, freeze
from rlcore.probes import DIAGNOSE_SEED, POLICY_EPISODES
from rlcore.registry import register_method
from rlcore.tdm import TDM, max_tau_for
from rlcore.vae import VAE, fit_vae, vae_health
from rlcore.vae_diagnostics import vae_diagnostics

if TYPE_CHECKING:  # the harness builds the config; a method only reads it
    from harness.config import RunConfig


@register_method("replan-no-cm", trains_drm=True, drm_state_latent=True, curiosity=False)
class REPlanNoCM(REPlan):
    """REPlan w/o CM: the bonus is always 0 and no episodic memory is built."""

    def __init__(self, config: RunConfig, spec: EnvSpec, seed: int):
        super().__init__(config, spec, seed)
        self.use_curiosity = False  # whatever config.curiosity_enabled says (build_config keeps it false)

    def _reset_memory(self, i: int) -> None:
        """No curiosity memory: nothing to build or reset."""

    def bonus(self, z_next):
        return np.zeros(len(z_next), dtype=np.float32)


@register_method("replan-no-drm")
class REPlanNoDRM(REPlan):
    """REPlan w/o DRM: the beta-VAE's posterior mean is the state latent."""

    # -- representation --------------------------------------------------------------------------
    def _init_representation(self) -> None:
        if self.config.vae.image_size != self.spec.image_size:
            raise ConfigError(f"vae.image_size is {self.config.vae.image_size} but the budget's images are "
                              f"{self.spec.image_size} px; set both to the same size")
        self.vae = VAE(self.config.vae)
        self.vae_optimizer = self.vae.optimizer()
        self.latent_dim = self.config.vae.latent_dim

    def fit_representation(self, images: np.ndarray, steps: int, rng: np.random.Generator) -> dict[str, float]:
        """``steps`` more VAE steps on random batches of ``images``."""
        return fit_vae(self.vae, self.vae_optimizer, images, steps, self.config.budget.representation_batch, rng)

    def finish_representation(self, images: np.ndarray) -> dict[str, float]:
        """Freeze the VAE and seed the seen-state pool with the exploration images' latents."""
        self._freeze()
        self.pool = self.encode(images)
        return vae_health(self.vae, images, self.pool, self.rng)

    def _freeze(self) -> None:
        self.frozen = True
        freeze(self.vae)

    def _final_goal_weights(self) -> None:
        """The VAE's latent has no object part: every goal is measured on the whole latent."""
        return None

    def subgoal_parts(self) -> dict:
        """No robot or object columns to count reaching by: the VAE's latent is one part."""
        return {}

    def encode(self, images: np.ndarray) -> np.ndarray:
        """The VAE's posterior means."""
        return self.vae.encode_images(images)

    def encode_step(self, observations: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """Frame by frame: the VAE's latent has no object part to hold."""
        return self.encode(observations)

    def diagnose(self, envs, config, images, figures):
        """RIG's VAE measurements, then REM's pair accuracy on fresh episodes of the trained policy."""
        scores = vae_diagnostics(self.vae, self.spec.n_objects, envs, config, figures)
        episodes = min(POLICY_EPISODES, config.budget.diagnose_episodes)
        scores.update(rem_scores(self, envs, config, DIAGNOSE_SEED + 1, episodes)[0], policy_episodes=episodes)
        return scores

    # -- checkpoints ------------------------------------------------------------------------------
    def _representation_state(self) -> dict:
        return {"vae": self.vae.state_dict(), "vae_optimizer": self.vae_optimizer.state_dict()}

    def _load_representation_state(self, state: dict) -> None:
        self.vae.load_state_dict(state["vae"])
        self.vae_optimizer.load_state_dict(state["vae_optimizer"])


@register_method("replan-no-rem-cm", trains_drm=True, drm_state_latent=True, curiosity=False)
class REPlanNoREMCM(REPlanNoCM):
    """REPlan w/o REM&CM: no REM (never constructed), no curiosity; the planner's metric is a TDM."""
    subgoal_metric = "tdm"  # REPlan's diagnostics draw Fig. 6 with the TDM (tdm_heatmap.png)

    def __init__(self, config: RunConfig, spec: EnvSpec, seed: int):
        super().__init__(config, spec, seed)
        self.tdm = TDM(self.latent_dim, spec.action_dim, max_tau_for(spec.horizon, config.tdm), config.tdm)
        self.planning_tau = min(self.segment - 1, self.tdm.max_tau)

    def _make_rem(self):
        return None

    def _subgoal_reachability(self, z_from: np.ndarray, z_to: np.ndarray) -> np.ndarray:
        """The TDM's reachability after one segment of t_n steps."""
        return self.tdm.reachability(z_from, z_to, self.planning_tau)

    def _train_subgoal_metric(self, buffer, trajectories, rng):
        def step(batch):  # the TDM reaches latents: the goal's target, without REPlan's final-goal flag
            return self.tdm.train_step({**batch, "goal": batch["goal"][:, : self.latent_dim]}, rng)

        return self.relabelled_updates(buffer, rng, step, updates=self.config.tdm.updates_per_epoch, stage="reachability")

    def _metric_state(self) -> dict:
        return {"tdm": self.tdm.state_dict()}

    def _load_metric_state(self, state: dict) -> None:
        self.tdm.load_state_dict(state["tdm"])
        self.planning_tau = min(self.segment - 1, self.tdm.max_tau)
