"""RIS (Chane-Sane, Schmid, Laptev, ICML 2021, "Goal-Conditioned Reinforcement Learning with Imagined
Subgoals") as a ``Method``, with its actor-critic (``RISAgent``).

RIS trains a flat goal-conditioned policy pi(a | s, g) and, beside it, a high-level policy
pi_H(s_g | s, g) that imagines a subgoal halfway to the goal. The subgoals are used only while
training: they define a prior policy towards which the actor is regularised; at test time pi acts
alone, conditioned on the goal. Three learners share one batch per update (Sec. 4 of the paper):

- Critic: twin Q(s, a, g) (an ensemble of 2), TD target r + gamma * min_i Q_targ,i(s', a', g) with
  a' ~ pi(. | s', g) (the current actor, SAC-style), loss 0.5 * sum_i (Q_i - y)^2; V(s, g) =
  min_i Q_i(s, tanh(mean pi(s, g)), g).
- High-level policy: pi_H(s_g | s, g) = Laplace(mu(s, g), b(s, g)) over latents, trained by
  advantage-weighted regression on candidate subgoals s_g drawn uniformly from the states in the
  replay buffer, with the subgoal's "distance"

      D(s, s_g, g) = max(|V(s, s_g)|, |V(s_g, g)|),   A(s_g) = D(s, mu(s, g), g) - D(s, s_g, g),
      L_H = -mean_batch[ w * log pi_H(s_g | s, g) ],  w = softmax_batch(A / lambda),

  so that pi_H moves towards candidates that split the path more evenly than its current mean.
- Actor: a tanh-squashed Gaussian pi(u | s, g), a = tanh(u), with the loss

      L_pi = mean_batch[ alpha * KL(pi(. | s, g) || pi_prior(. | s, g)) - min_i Q_i(s, a, g) ],
      pi_prior(u | s, g) = (1/K) sum_{k=1..K} pi_targ(u | s, s_g^k),  s_g^k ~ pi_H(. | s, g),

  the KL estimated with one reparameterised sample u ~ pi(. | s, g) as log pi(u | s, g) -
  log(pi_prior(u | s, g) + eps) (the tanh Jacobian is the same on both sides and cancels).
  K = 10, alpha = 0.1, lambda = 0.1, eps = 1e-4, Adam at 1e-3 (Q), 1e-4 (pi), 1e-4 (pi_H),
  batch 256 (docs/references.md); gamma 0.99 and Polyak averaging (0.005, every update) of the critic
  and the actor from the released code.

On this benchmark (``harness/train.py``): the representation is RIG's frozen beta-VAE
(``rlcore.vae.VAERepresentation`` and ``rlcore.vae_diagnostics``, shared with RIG), so
states, goals and subgoals are posterior means mu(s); relabelling is the shared
``rlcore.her.HERReplayBuffer`` with the run's ``config.her`` and RIG's generated goals from the
VAE prior N(0, I); the reward is RIG's latent distance r = -||z_{t+1} - z_g||_2. The released
RIS computed a sparse reward from the simulator's state; here only images -> latents are seen.

Choices where the paper or its code is silent, or where this benchmark departs from them:

- the encoder: RIS trains its image encoder end to end with the critic (with random-shift
  augmentation); here it is the VAE of RIG, trained before RL and frozen, so the baselines differ
  in what they do with one representation (the benchmark's choice), and the replay buffer holds
  latents;
- the reward: RIS's -1 per step until the state-space distance falls under a threshold (with a
  terminal flag) needs the simulator's state; the dense latent distance needs nothing but the
  latents, is never terminal (time limits truncate), and keeps every V <= 0, so |V| is still a
  distance-like quantity for D;
- RIS clamps V to [-100, 0] before D (its sparse reward bounds |V| by 1 / (1 - gamma) = 100);
  with a dense reward that bound does not hold, so V is only clamped at 0 unless
  ``ris.distance_clip`` is set;
- subgoal candidates: stored observations drawn uniformly over the buffer
  (``HERReplayBuffer.sample_observations``), as the released code's ``random_state_batch``;
- acting: training episodes sample a ~ pi (plus the loop's epsilon-random actions); evaluation
  and diagnostics act with tanh(mean) (the released code samples at test time too);
- the networks take the raw latents (no running normalisation, as the released code; the VAE's
  latents are pulled towards N(0, I) by its prior), two 256-unit hidden layers each, log std /
  log scale clamped to [-20, 2];
- ``ris.batch_size`` None takes the budget's ``batch_size`` (256, RIS's, under ``quick`` and
  ``paper``; 64 under ``smoke``);
- diagnostics: RIG's VAE measurements, and pi_H's mean subgoal at four moments of one fresh
  episode, decoded into images (``ris_subgoals.png``).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import nn
from torch.distributions import Laplace, Normal

from rlcore.method import EnvSpec, Method
from rlcore.probes import DIAGNOSE_SEED, policy_rollouts
from rlcore.registry import config_section, register_method, register_variant
from rlcore.td3 import mlp
from rlcore.true_state import TrueStateRepresentation
from rlcore.vae import VAERepresentation
from rlcore.vae_diagnostics import decoded_subgoals_figure, vae_diagnostics

if TYPE_CHECKING:  # the harness builds the config; a method only reads it
    from harness.config import RunConfig


@config_section("ris")
@dataclass(frozen=True)
class RISConfig:
    hidden: tuple[int, ...] = (256, 256)
    lr_critic: float = 1e-3
    lr_actor: float = 1e-4
    lr_subgoal: float = 1e-4  # pi_H
    alpha: float = 0.1  # weight of KL(pi || pi_prior) in the actor loss
    lam: float = 0.1  # lambda, the temperature of pi_H's advantage weights
    epsilon: float = 1e-4  # log(pi_prior + eps)
    n_prior_subgoals: int = 10  # K subgoals from pi_H averaged into the prior
    gamma: float = 0.99
    polyak: float = 0.005
    log_std_bounds: tuple[float, float] = (-20.0, 2.0)
    distance_clip: float | None = None  # clamp V to [-clip, 0] in D (the released code: 100); None: only <= 0
    batch_size: int | None = None  # None: the budget's batch_size


class GaussianActor(nn.Module):
    """pi(u | s, g) = N(mu, sigma^2) before the tanh squashing, a = tanh(u)."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...], log_std_bounds: tuple[float, float]):
        super().__init__()
        self.net = mlp(2 * obs_dim, 2 * action_dim, hidden)
        self.log_std_bounds = log_std_bounds

    def forward(self, obs: torch.Tensor, goal: torch.Tensor) -> Normal:
        mean, log_std = self.net(torch.cat([obs, goal], dim=-1)).chunk(2, dim=-1)
        return Normal(mean, log_std.clamp(*self.log_std_bounds).exp())


class LaplaceSubgoalPolicy(nn.Module):
    """pi_H(s_g | s, g) = Laplace(mu, b) over latents."""

    def __init__(self, obs_dim: int, hidden: tuple[int, ...], log_scale_bounds: tuple[float, float]):
        super().__init__()
        self.net = mlp(2 * obs_dim, 2 * obs_dim, hidden)
        self.log_scale_bounds = log_scale_bounds

    def forward(self, obs: torch.Tensor, goal: torch.Tensor) -> Laplace:
        mean, log_scale = self.net(torch.cat([obs, goal], dim=-1)).chunk(2, dim=-1)
        return Laplace(mean, log_scale.clamp(*self.log_scale_bounds).exp())


class EnsembleCritic(nn.Module):
    """Q_i(s, a, g), i = 1, 2 -> (..., 2)."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...], n: int = 2):
        super().__init__()
        self.qs = nn.ModuleList(mlp(2 * obs_dim + action_dim, 1, hidden) for _ in range(n))

    def forward(self, obs: torch.Tensor, action: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, action, goal], dim=-1)
        return torch.cat([q(x) for q in self.qs], dim=-1)


class RISAgent:
    """RIS's actor-critic and high-level policy over latents of ``obs_dim`` (goals and subgoals alike)."""

    def __init__(self, obs_dim: int, action_dim: int, config: RISConfig = RISConfig(),
                 device: str | torch.device = "cpu"):
        self.config, self.device, self.obs_dim, self.action_dim = config, torch.device(device), obs_dim, action_dim
        self.actor = GaussianActor(obs_dim, action_dim, config.hidden, config.log_std_bounds).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.lr_actor)
        self.critic = EnsembleCritic(obs_dim, action_dim, config.hidden).to(self.device)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=config.lr_critic)
        self.subgoal_policy = LaplaceSubgoalPolicy(obs_dim, config.hidden, config.log_std_bounds).to(self.device)
        self.subgoal_optimizer = torch.optim.Adam(self.subgoal_policy.parameters(), lr=config.lr_subgoal)
        self.total_updates = 0

    # -- evaluation -------------------------------------------------------------------------------
    def _tensor(self, x) -> torch.Tensor:
        return torch.as_tensor(np.ascontiguousarray(x, dtype=np.float32), device=self.device)

    @torch.no_grad()
    def select_action(self, obs: np.ndarray, goal: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """tanh(mean) of pi(. | s, g), or tanh(u) for a sample u ~ pi(. | s, g) when ``rng`` is given."""
        dist = self.actor(self._tensor(obs), self._tensor(goal))
        u = dist.mean
        if rng is not None:
            u = u + dist.stddev * torch.as_tensor(rng.standard_normal(u.shape), dtype=torch.float32, device=self.device)
        return torch.tanh(u).cpu().numpy().astype(np.float32)

    def value(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """V(s, g) = min_i Q_i(s, tanh(mean pi(s, g)), g), (...,)."""
        action = torch.tanh(self.actor(obs, goal).mean)
        return self.critic(obs, action, goal).min(dim=-1).values

    def distance(self, obs: torch.Tensor, subgoal: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """D(s, s_g, g) = max(|V(s, s_g)|, |V(s_g, g)|), V clamped to <= 0 (and >= -distance_clip)."""
        clip = self.config.distance_clip
        low = -float("inf") if clip is None else -clip
        first = self.value(obs, subgoal).clamp(low, 0.0).abs()
        second = self.value(subgoal, goal).clamp(low, 0.0).abs()
        return torch.maximum(first, second)

    @torch.no_grad()
    def sample_subgoals(self, obs: torch.Tensor, goal: torch.Tensor, n: int) -> torch.Tensor:
        """n subgoals from pi_H(. | s, g) per row, (B, D) -> (B, n, D)."""
        return self.subgoal_policy(obs, goal).sample((n,)).transpose(0, 1)

    # -- the losses ---------------------------------------------------------------------------------
    def critic_loss(self, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
        """0.5 * sum_i (Q_i(s, a, g) - y)^2, batch mean; and the Q values."""
        obs, action, next_obs, goal = (batch[k].to(self.device) for k in ("obs", "action", "next_obs", "goal"))
        reward = batch["reward"].to(self.device).reshape(-1, 1)
        with torch.no_grad():
            next_action = torch.tanh(self.actor(next_obs, goal).sample())
            target = reward + self.config.gamma * self.critic_target(next_obs, next_action, goal).min(-1, keepdim=True).values
        q = self.critic(obs, action, goal)
        return 0.5 * ((q - target) ** 2).sum(-1).mean(), q

    def subgoal_loss(self, obs: torch.Tensor, goal: torch.Tensor, candidates: torch.Tensor):
        """pi_H's advantage-weighted loss on candidate subgoals (B, D); and the advantages."""
        dist = self.subgoal_policy(obs, goal)
        with torch.no_grad():
            advantage = self.distance(obs, dist.loc, goal) - self.distance(obs, candidates, goal)
            weight = torch.softmax(advantage / self.config.lam, dim=0)
        return -(dist.log_prob(candidates).sum(-1) * weight).mean(), advantage

    def actor_loss(self, obs: torch.Tensor, goal: torch.Tensor, subgoals: torch.Tensor | None = None):
        """alpha * KL(pi || pi_prior) - min_i Q, batch mean; and the KL estimates (B,). ``subgoals``
        (B, K, D) defaults to K fresh samples of pi_H."""
        c = self.config
        dist = self.actor(obs, goal)
        u = dist.rsample()
        if subgoals is None:
            subgoals = self.sample_subgoals(obs, goal, c.n_prior_subgoals)
        k = subgoals.shape[1]
        prior = self.actor_target(obs.unsqueeze(1).expand(-1, k, -1), subgoals)
        prior_density = prior.log_prob(u.unsqueeze(1).expand(-1, k, -1)).sum(-1).exp().mean(1)
        kl = dist.log_prob(u).sum(-1) - torch.log(prior_density + c.epsilon)
        q = self.critic(obs, torch.tanh(u), goal).min(-1).values
        return (c.alpha * kl - q).mean(), kl

    # -- learning ---------------------------------------------------------------------------------
    def train(self, batch: dict[str, torch.Tensor], candidates: torch.Tensor) -> dict[str, float]:
        """One update of the critic, pi_H and the actor from a batch with keys obs, action, reward,
        next_obs, goal, and subgoal candidates (B, D) drawn from the buffer's states."""
        c = self.config
        self.total_updates += 1
        critic_loss, q = self.critic_loss(batch)
        self.critic_optimizer.zero_grad()
        critic_loss.backward()
        self.critic_optimizer.step()

        obs, goal = batch["obs"].to(self.device), batch["goal"].to(self.device)
        subgoal_loss, advantage = self.subgoal_loss(obs, goal, candidates.to(self.device))
        self.subgoal_optimizer.zero_grad()
        subgoal_loss.backward()
        self.subgoal_optimizer.step()

        actor_loss, kl = self.actor_loss(obs, goal)
        self.actor_optimizer.zero_grad()
        actor_loss.backward()
        self.actor_optimizer.step()
        self.critic_optimizer.zero_grad()  # the actor loss's gradients on Q are not the critic's

        with torch.no_grad():
            for net, target in ((self.critic, self.critic_target), (self.actor, self.actor_target)):
                for p, tp in zip(net.parameters(), target.parameters()):
                    tp.mul_(1 - c.polyak).add_(c.polyak * p)
        # 0-d tensors, read once by the caller (Method.relabelled_updates): no host sync per update
        return {"losses/ris_qf_loss": critic_loss.detach(), "losses/ris_qf_values": q.detach().mean(),
                "losses/ris_actor_loss": actor_loss.detach(), "losses/ris_subgoal_loss": subgoal_loss.detach(),
                "charts/ris_kl": kl.detach().mean(), "charts/ris_advantage": advantage.detach().mean(),
                "charts/ris_advantage_positive": advantage.detach().ge(0).float().mean()}

    # -- checkpoints ------------------------------------------------------------------------------
    NETS = ("actor", "actor_target", "critic", "critic_target", "subgoal_policy", "actor_optimizer",
            "critic_optimizer", "subgoal_optimizer")

    def state_dict(self) -> dict:
        return {**{name: getattr(self, name).state_dict() for name in self.NETS}, "total_updates": self.total_updates}

    def load_state_dict(self, state: dict) -> None:
        for name in self.NETS:
            getattr(self, name).load_state_dict(state[name])
        self.total_updates = int(state["total_updates"])


@register_method("ris")
class RIS(VAERepresentation, Method):

    def __init__(self, config: RunConfig, spec: EnvSpec, seed: int):
        self._init_representation(config, spec, seed)
        self.agent = RISAgent(self.latent_dim, spec.action_dim, config.ris)
        self._goal: np.ndarray | None = None

    # -- acting: the flat policy, conditioned on the goal (pi_H only shapes training) ----------------
    def start_episodes(self, z: np.ndarray, z_goal: np.ndarray, explore: bool) -> None:
        self._goal = np.asarray(z_goal, dtype=np.float32).copy()

    def act(self, z, t, explore, rng):
        return self.agent.select_action(z, self._goal, rng if explore else None), self._goal.copy()

    def latent_reward(self, achieved, goal):
        return -np.linalg.norm(achieved - goal, axis=-1)

    def goal_sampler(self, rng):
        """Imagined goals: samples of the VAE prior N(0, I), as RIG's."""
        return lambda n: rng.standard_normal((n, self.latent_dim)).astype(np.float32)

    # -- learning ---------------------------------------------------------------------------------
    def train_epoch(self, buffer, trajectories, rng):
        batch_size = self.config.ris.batch_size or self.config.budget.batch_size
        return self.relabelled_updates(
            buffer, rng, lambda batch: self.agent.train(batch, buffer.sample_observations(batch_size, rng)),
            batch_size=batch_size)

    @torch.no_grad()
    def imagined_subgoal(self, z: np.ndarray, z_goal: np.ndarray) -> np.ndarray:
        """pi_H's mean subgoal for (z, z_g), batched latents."""
        return self.agent.subgoal_policy(self.agent._tensor(z), self.agent._tensor(z_goal)).mean.cpu().numpy()

    def diagnose(self, envs, config, images, figures):
        """RIG's VAE measurements, then pi_H's subgoals along one fresh episode of the trained policy."""
        scores = vae_diagnostics(self.vae, self.spec.n_objects, envs, config, figures)
        rollouts, _ = policy_rollouts(self, envs, DIAGNOSE_SEED + 1, 1)
        episode, size, horizon = rollouts[0], self.spec.image_size, self.spec.horizon
        times = list(range(0, horizon, max(1, horizon // 4)))[:4]
        z_goal = episode.goals[0, 0]
        subgoals = self.imagined_subgoal(episode.latents[0, times], np.broadcast_to(z_goal, (len(times), len(z_goal))))
        decoded_subgoals_figure(self.vae, np.stack([episode.frames[t][:, :size] for t in times] + [episode.frames[0][:, size:]]),
                                np.concatenate([subgoals, z_goal[None]]), [f"t = {t}" for t in times] + ["goal"],
                                figures / "ris_subgoals.png", label="pi_H subgoal")
        scores["policy_episodes"] = len(rollouts)
        return scores

    # -- checkpoints ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {**self._representation_state(), "ris": self.agent.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self._load_representation_state(state)
        self.agent.load_state_dict(state["ris"])


@register_variant("ris", "state")
class RISOnState(TrueStateRepresentation, RIS):
    """RIS on the true state: the standardised positions of ``rlcore/true_state.py`` for the VAE's
    latent, with pi_H, the critic ensemble and the actor unchanged."""

    def diagnose(self, envs, config, images, figures):
        """The VAE's measurements and decoded subgoals apply to images only; the evaluation is the measurement."""
        return {}
