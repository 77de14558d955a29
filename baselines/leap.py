"""LEAP (Nasiriany, Pong, Lin, Levine, NeurIPS 2019, "Planning with Goal-Conditioned Policies") as a ``Method``.

LEAP plans in the latent space of a VAE: it chooses the subgoal latents z_1..z_N between the
current latent z_0 = e(s) and the goal latent z_{N+1} = e(g) that a temporal difference model
says are reachable one after the other, and hands them to a goal-conditioned policy one by one.
On this benchmark's training loop (``harness/train.py``):

- Representation: the beta-VAE of ``rlcore/vae.py``, trained on the random-exploration images
  and then frozen, shared with RIG (``rlcore.vae.VAERepresentation``, which trains with
  ``fit_vae`` and scores with ``vae_health``; ``rlcore.vae_diagnostics.vae_diagnostics``); a
  state or goal image is its posterior mean mu(s). LEAP's latent is 16 wide (docs/references.md): ``build_config`` gives
  ``--method leap`` ``vae.latent_dim = 16`` (the ``vae_latent_dim`` trait of its
  ``@register_method``; RIG keeps 4), and ``vae: {latent_dim: ...}`` still overrides it.
- Distance: a vector-valued TDM (``rlcore/tdm.py``, the run's ``config.tdm``; max_tau 25 per
  100 steps, LEAP's pusher) trained on the replay buffer's relabelled batches.
- Planning (Sec. 4 of the paper): CEM over the N subgoal latents (``LEAPPlanner``, REPlan's
  ``CEMPlanner`` with LEAP's cost) maximises

      J(z_1..N) = min_{k=0..N} V(z_k, z_{k+1}, tau) + lambda * sum_{k=1..N} log N(z_k; 0, I),

  V(s, g, tau) <= 0 the TDM's value (minus the predicted L1 latent distance after tau + 1 steps),
  tau = t_n - 1 for segments of t_n = T / (N + 1) steps (clipped to the TDM's max_tau), lambda =
  ``prior_weight`` = 0.1. The cost minimised is -J: the worst segment of the chain, plus the
  prior's pull towards latents the VAE can decode into realistic images. CEM samples 1000 plans,
  keeps 50 elites, runs 15 iterations (docs/references.md), and is warm-started from the previous plan.
  Subgoals are reprojected, decoded into an image and encoded again (``VAE.reproject``).
- Acting: at the start of each segment the remaining subgoals are replanned from the current
  latent (the first plan has N subgoals, the next N - 1 warm-started from the last N - 1 of the
  previous plan, ...); the policy pursues the first subgoal for t_n steps; the last segment
  pursues the goal itself (as REPlan, Algorithm 1).
- Low-level policy: the shared TD3 (``rlcore/td3.py``, ``config.td3``) + HER (``config.her``;
  future achieved latents, and generated goals from the VAE prior, as RIG's) with the latent
  reward r = -||z_{t+1} - z_g||_1. The released LEAP computed its rewards from the simulator's
  state; here only images -> latents are seen.

Choices where the paper or its code is silent, or where this benchmark departs from them:

- the low-level policy is TD3 + HER on (z, z_g), not the TDM's own tau-conditioned actor (the
  released LEAP acts with the TDM): every planning method of the benchmark then shares one
  low-level learner; the TDM still trains its actor, which its value V needs;
- the reward is the L1 latent distance (REPlan's, Eq. 12), the quantity the vector TDM predicts,
  so that the policy is rewarded for exactly what the planner asks of a segment (RIG uses L2);
- the TDM trains ``tdm.updates_per_epoch`` steps per epoch (default: the budget's
  ``policy_updates_per_epoch``), before TD3's updates, on batches of the same relabelling;
- the prior term is summed over the N subgoals, with the log density's constant (the released
  code's ``realistic_subgoal_weight`` times the summed N(0, I) log density);
- reprojection (``leap.reproject``): ``"plan"`` (default) reprojects the plan CEM returns, so the
  policy pursues and the next plan starts from latents the encoder produces (the released code's
  ``subgoals_reproj``), and CEM scores the raw candidates; ``"candidates"`` reprojects every
  candidate before it is scored, as the released code's cost does: 3,000 decodes and encodes per
  CEM iteration, minutes per plan on a CPU, so it is for a GPU budget. In both the prior term is
  taken at the latents that are scored;
- the first plan of an episode starts CEM from the straight line between z_0 and z_g with a
  standard deviation of 1.5 (the released code starts at the prior's mean with 1.5 x its std);
  the elite std is floored at ``min_std`` (CEMPlanner's guard against early collapse);
- every segment uses the same tau (all segments are t_n steps but the last, which gets the
  T mod (N + 1) extra steps), and the policy is not told how much of its segment is left;
- diagnostics: RIG's VAE measurements, and the subgoals of one fresh episode decoded into images
  (``leap_subgoals.png``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from replan.planner import CEMPlanner, PlannerConfig
from rlcore.errors import ConfigError
from rlcore.method import EnvSpec, Method, PursuesSubgoals
from rlcore.probes import DIAGNOSE_SEED, policy_rollouts
from rlcore.registry import config_section, register_method, register_variant
from rlcore.td3 import TD3
from rlcore.tdm import TDM, max_tau_for
from rlcore.true_state import TrueStateRepresentation
from rlcore.vae import VAERepresentation
from rlcore.vae_diagnostics import decoded_subgoals_figure, vae_diagnostics

if TYPE_CHECKING:  # the harness builds the config; a method only reads it
    from harness.config import RunConfig

REPROJECT_MODES = ("plan", "candidates")


@config_section("leap")
@dataclass(frozen=True)
class LEAPConfig:
    n_subgoals: int = 3  # LEAP's pusher: 100 steps in 4 segments of max_tau = 25
    population: int = 1000
    elites: int = 50
    iterations: int = 15
    init_std: float = 1.5  # the released code: 1.5 x the prior's std
    min_std: float = 0.05
    prior_weight: float = 0.1  # lambda of the log N(z; 0, I) term
    reproject: str = "plan"  # "plan" or "candidates" (see the module docstring)

    def __post_init__(self):  # checked when build_config applies an override, before a run folder is written
        if self.reproject not in REPROJECT_MODES:
            raise ConfigError(f"leap.reproject must be one of {', '.join(REPROJECT_MODES)}, got {self.reproject!r}")


def log_prior(latents: np.ndarray) -> np.ndarray:
    """log N(z; 0, I) of each latent (..., D) -> (...)."""
    z = np.asarray(latents, dtype=np.float64)
    return -0.5 * (z**2 + np.log(2 * np.pi)).sum(-1)


class LEAPPlanner(CEMPlanner):
    """REPlan's CEM (``replan.planner.CEMPlanner``: candidates around a mean, elites, warm start
    from the previous plan shifted by one subgoal) with LEAP's objective and reprojection.

    ``value(z_from, z_to) -> (B,)`` is the TDM's V <= 0 at the planner's tau; CEMPlanner's
    ``weakest`` objective takes the weakest segment, ``score`` adds the prior term. ``reproject`` maps
    latents (B, D) onto the VAE's manifold."""

    def __init__(self, value, latent_dim: int, config: LEAPConfig, reproject, seed: int = 0):
        planner_config = PlannerConfig(n_subgoals=config.n_subgoals, population=config.population,
                                       elites=config.elites, iterations=config.iterations,
                                       init_std=config.init_std, min_std=config.min_std, objective="weakest")
        candidates = config.reproject == "candidates"
        super().__init__(value, latent_dim, planner_config, project=reproject if candidates else None, seed=seed)
        self.prior_weight, self.reproject_mode, self.reproject = config.prior_weight, config.reproject, reproject
        self.last_value = self.last_log_prior = float("nan")  # the terms of the last plan returned

    def segment_values(self, z_start: np.ndarray, plans: np.ndarray, z_goal: np.ndarray) -> np.ndarray:
        """min over the N + 1 segments of V, (P, N, D) -> (P,)."""
        return super().score(z_start, plans, z_goal)

    def score(self, z_start: np.ndarray, plans: np.ndarray, z_goal: np.ndarray) -> np.ndarray:
        """LEAP's objective J of each plan (maximised; the cost is -J), (P, N, D) -> (P,)."""
        return self.segment_values(z_start, plans, z_goal) + self.prior_weight * log_prior(plans).sum(-1)

    def plan(self, z_start: np.ndarray, z_goal: np.ndarray, n_subgoals: int | None = None) -> np.ndarray:
        plan = super().plan(z_start, z_goal, n_subgoals)
        if self.reproject_mode == "plan":
            plan = self.reproject(plan)
            self._previous = plan  # the next plan is warm-started from what the policy pursued
        self.last_value = float(self.segment_values(z_start, plan[None], z_goal)[0])
        self.last_log_prior = float(log_prior(plan).sum())
        return plan


@register_method("leap", vae_latent_dim=16)
class LEAP(VAERepresentation, PursuesSubgoals, Method):

    def __init__(self, config: RunConfig, spec: EnvSpec, seed: int):
        self._init_representation(config, spec, seed)
        self.tdm = TDM(self.latent_dim, spec.action_dim, max_tau_for(spec.horizon, config.tdm), config.tdm)
        self.td3 = TD3(self.latent_dim, self.latent_dim, spec.action_dim, config.td3)
        self.n_subgoals = config.leap.n_subgoals
        self.segment = max(1, spec.horizon // (self.n_subgoals + 1))
        self.planning_tau = min(self.segment - 1, self.tdm.max_tau)  # V after the t_n steps of a segment
        self._planners: list[LEAPPlanner] = []
        self._plan_terms: list[tuple[float, float]] = []
        self._goal = self._current = None

    # -- planning ---------------------------------------------------------------------------------
    def subgoal_value(self, z_from: np.ndarray, z_to: np.ndarray) -> np.ndarray:
        """The planner's distance: the TDM's V(z_from, z_to, tau) <= 0 after one segment."""
        return self.tdm.value(z_from, z_to, self.planning_tau)

    def reproject(self, latents: np.ndarray) -> np.ndarray:
        """Subgoals onto the VAE's manifold: decode, then encode."""
        return self.vae.reproject(latents)

    def _planner(self, i: int) -> LEAPPlanner:
        while len(self._planners) <= i:
            self._planners.append(LEAPPlanner(self.subgoal_value, self.latent_dim, self.config.leap, self.reproject,
                                              seed=int(self.rng.integers(2**31))))
        return self._planners[i]

    def subgoal_plan(self, i: int, z: np.ndarray, remaining: int) -> np.ndarray:
        planner = self._planner(i)
        plan = planner.plan(z, self._goal[i], remaining)
        self._plan_terms.append((planner.last_value, planner.last_log_prior))
        return plan

    # -- acting -----------------------------------------------------------------------------------
    def start_episodes(self, z: np.ndarray, z_goal: np.ndarray, explore: bool) -> None:
        self._goal = np.asarray(z_goal, dtype=np.float32).copy()
        self._current = self._goal.copy()
        for i in range(len(z)):
            self._planner(i).reset()

    def latent_reward(self, achieved, goal):
        return -np.abs(achieved - goal).sum(axis=-1)

    def goal_sampler(self, rng):
        """Imagined goals: samples of the VAE prior N(0, I), as RIG's."""
        return lambda n: rng.standard_normal((n, self.latent_dim)).astype(np.float32)

    # -- learning ---------------------------------------------------------------------------------
    def train_epoch(self, buffer, trajectories, rng):
        metrics = {}
        if self._plan_terms:  # the plans of this epoch's episodes (and of the evaluations since the last epoch)
            values, log_priors = np.asarray(self._plan_terms).T
            metrics.update({"charts/leap_plan_min_value": float(values.mean()),
                            "charts/leap_plan_log_prior": float(log_priors.mean())})
            self._plan_terms.clear()
        metrics.update(self.relabelled_updates(buffer, rng, lambda batch: self.tdm.train_step(batch, rng),
                                               updates=self.config.tdm.updates_per_epoch, stage="reachability"))
        metrics.update(self.relabelled_updates(buffer, rng, self.td3.train))
        metrics.update(self.plan_metrics())  # this epoch's plans and subgoals
        return metrics

    def diagnose(self, envs, config, images, figures):
        """RIG's VAE measurements, then the decoded subgoals of one fresh episode of the trained policy."""
        scores = vae_diagnostics(self.vae, self.spec.n_objects, envs, config, figures)
        rollouts, _ = policy_rollouts(self, envs, DIAGNOSE_SEED + 1, 1)
        episode, size = rollouts[0], self.spec.image_size
        times = list(range(0, self.segment * self.n_subgoals, self.segment))  # the replanning steps
        images = [episode.frames[t][:, :size] for t in times] + [episode.frames[0][:, size:]]
        latents = [episode.goals[0, t] for t in times] + [episode.goals[0, -1]]  # the last segment: the goal
        decoded_subgoals_figure(self.vae, np.stack(images), np.stack(latents),
                                [f"t = {t}" for t in times] + ["goal"], figures / "leap_subgoals.png",
                                label="LEAP subgoal")
        scores["policy_episodes"] = len(rollouts)
        return scores

    # -- checkpoints ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {**self._representation_state(), "tdm": self.tdm.state_dict(), "td3": self.td3.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self._load_representation_state(state)
        self.tdm.load_state_dict(state["tdm"])
        self.td3.load_state_dict(state["td3"])
        self.planning_tau = min(self.segment - 1, self.tdm.max_tau)


@register_variant("leap", "state")
class LEAPOnState(TrueStateRepresentation, LEAP):
    """LEAP on the true state: the standardised positions of ``rlcore/true_state.py`` for the VAE's
    latent, with the TDM, the CEM planner (the prior term included) and TD3 + HER unchanged.
    There is no decoder to reproject through: subgoals stay as CEM returns them."""

    def reproject(self, latents: np.ndarray) -> np.ndarray:
        return np.asarray(latents, dtype=np.float32)

    def diagnose(self, envs, config, images, figures):
        """The VAE's measurements and decoded subgoals apply to images only; the evaluation is the measurement."""
        return {}
