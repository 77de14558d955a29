"""Temporal difference models (Pong, Gu, Dalal, Levine, ICLR 2018, "Temporal Difference Models:
Model-Free Deep RL for Model-Based Control"): a horizon-conditioned goal-conditioned Q function.

Q(s, a, g, tau) is the negative distance to the goal g that the agent is at after tau + 1 more
steps, starting with action a in state s and then acting greedily for the horizon that is left.
It is learned with the paper's TDM target, in its vector-valued form:

    y_j = -|s'_j - g_j|                                  if tau = 0
    y_j = max_{a'} Q_j(s', a', g, tau - 1)               otherwise,   a' = pi(s', g, tau - 1)

one target per latent dimension j (the paper's vector-valued TDM, which gives the critic D
supervised outputs instead of one; ``vectorized=False`` learns the scalar Q against the L1
distance sum_j |s'_j - g_j| instead; the squared errors are summed over the dimensions). The max over the next action is the actor's
action: pi(s, g, tau) is trained to maximise sum_j Q_j(s, pi(s, g, tau), g, tau), as in the
paper's DDPG-style actor. The value of a state for a goal is V(s, g, tau) = sum_j Q_j(s, pi(s, g,
tau), g, tau) <= 0: minus the predicted L1 distance after tau + 1 steps.

Used as the subgoal metric of the ablation REPlan w/o REM&CM (``replan/ablations.py``, "replaces
the subgoal metric with TDMs, which is similar to LEAP", Table I of the paper) and, later, by
LEAP (Nasiriany et al. 2019). It sees only latents and actions, never images or simulator state.

Choices where the sources are silent, or that differ from them (each a ``TDMConfig`` field):

- the actor-critic update is TD3's (Fujimoto et al. 2018; LEAP trains its TDM with TD3): twin
  critics, the elementwise minimum of the two target critics in the target, target-policy
  smoothing noise (0.2, clipped at 0.5), a delayed actor (every 2 critic updates) and Polyak
  averaging of the targets (``polyak = 0.005``; the name avoids the clash with the horizon tau);
  widths and learning rates are the benchmark's TD3 defaults (256x256 MLPs, Adam 3e-4);
- no discount: tau counts down to 0, so the target is a finite-horizon value (the paper's
  formulation); time-limit ends are never terminal; every target is clipped to <= 0, since every
  reward is a negative distance;
- the horizon enters every network as the scalar tau / max_tau next to the normalised latents
  (running mean / std, ``rlcore.td3.RunningNormalizer``); tau is drawn uniformly from
  {0, ..., max_tau} for every sampled transition, independently of the goal (the paper's
  "tau relabelling");
- ``max_tau``: 25 in LEAP's pusher (100-step episodes, docs/references.md), so by default it scales
  with the task horizon as 25 * T / 100 (= T / 4, the segment length of a 3-subgoal plan);
- the distance the CEM planner needs in [0, 1] (``reachability``, the signature of
  ``REM.reachability``) is exp(V(z_from, z_to, tau) / scale): 1 where the TDM predicts the goal
  is reached within tau + 1 steps, falling monotonically with the predicted distance. ``scale``
  is ``distance_scale`` or, by default, the running mean of the L1 distance ||s' - g||_1 over the
  transitions and goals the TDM has trained on (1 before any training), so that a typical goal
  scores about e^-1 whatever the latent's units;
- goals are whatever the replay buffer's sampler gives (the run's HER relabelling: future
  achieved latents, generated goals, stored goals); the stored reward and curiosity bonus of the
  batch are ignored, the TDM computes its own reward from ``next_obs`` and ``goal``.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from rlcore.td3 import RunningNormalizer, mlp

LEAP_HORIZON, LEAP_MAX_TAU = 100, 25


@dataclass(frozen=True)
class TDMConfig:
    hidden: tuple[int, ...] = (256, 256)
    lr_actor: float = 3e-4
    lr_critic: float = 3e-4
    polyak: float = 0.005  # soft target update rate (TD3's tau)
    policy_noise: float = 0.2
    noise_clip: float = 0.5
    policy_delay: int = 2
    max_tau: int | None = None  # None: 25 * horizon / 100 (LEAP's pusher: 25 at 100 steps)
    vectorized: bool = True  # one Q per latent dimension (the paper's vector-valued TDM) or a scalar
    distance_scale: float | None = None  # None: running mean of the training batches' ||s' - g||_1
    updates_per_epoch: int | None = None  # None: the budget's policy_updates_per_epoch (the user decides)


def max_tau_for(horizon: int, config: TDMConfig = TDMConfig()) -> int:
    """The largest horizon the TDM learns: ``config.max_tau``, or 25 per 100 steps of the task."""
    if config.max_tau is not None:
        return int(config.max_tau)
    return max(1, round(LEAP_MAX_TAU * horizon / LEAP_HORIZON))


class TDMActor(nn.Module):
    """pi(s, g, tau) in [-1, 1]^A."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = mlp(2 * obs_dim + 1, action_dim, hidden)

    def forward(self, obs, goal, tau):
        return torch.tanh(self.net(torch.cat([obs, goal, tau], dim=-1)))


class TDMCritic(nn.Module):
    """Twin Q(s, a, g, tau) -> (B, out_dim) each (out_dim = latent dimensions, or 1)."""

    def __init__(self, obs_dim: int, action_dim: int, out_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.q1 = mlp(2 * obs_dim + action_dim + 1, out_dim, hidden)
        self.q2 = mlp(2 * obs_dim + action_dim + 1, out_dim, hidden)

    def forward(self, obs, action, goal, tau):
        x = torch.cat([obs, goal, action, tau], dim=-1)
        return self.q1(x), self.q2(x)


class TDM:
    """A vector-valued TDM over latents of ``obs_dim`` (goals live in the same space)."""

    def __init__(self, obs_dim: int, action_dim: int, max_tau: int, config: TDMConfig = TDMConfig(),
                 device: str | torch.device = "cpu"):
        if max_tau < 0:
            raise ValueError(f"max_tau must be >= 0, got {max_tau}")
        self.config, self.device = config, torch.device(device)
        self.obs_dim, self.action_dim, self.max_tau = obs_dim, action_dim, int(max_tau)
        self.out_dim = obs_dim if config.vectorized else 1
        self.actor = TDMActor(obs_dim, action_dim, config.hidden).to(self.device)
        self.actor_target = copy.deepcopy(self.actor)
        self.actor_optimizer = torch.optim.Adam(self.actor.parameters(), lr=config.lr_actor)
        self.critic = TDMCritic(obs_dim, action_dim, self.out_dim, config.hidden).to(self.device)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=config.lr_critic)
        self.obs_normalizer = RunningNormalizer(obs_dim).to(self.device)
        self.goal_normalizer = RunningNormalizer(obs_dim).to(self.device)
        self.total_updates = 0
        # running mean of ||s' - g||_1 (the scale), a tensor so that an update never waits on it
        self.distance_count = 0
        self.distance_mean = torch.zeros((), dtype=torch.float64, device=self.device)

    # -- evaluation -------------------------------------------------------------------------------
    def _tau(self, tau, n: int) -> torch.Tensor:
        """Integer horizons (scalar or (n,)) -> the networks' input column tau / max_tau."""
        t = torch.as_tensor(tau, dtype=torch.float32, device=self.device).reshape(-1, 1)
        return t.expand(n, 1) / max(1, self.max_tau)

    def _inputs(self, obs: np.ndarray, goal: np.ndarray):
        o = torch.as_tensor(np.ascontiguousarray(obs, dtype=np.float32), device=self.device)
        g = torch.as_tensor(np.ascontiguousarray(goal, dtype=np.float32), device=self.device)
        o, g = torch.broadcast_tensors(o, g)
        shape = o.shape[:-1]
        return o.reshape(-1, self.obs_dim), g.reshape(-1, self.obs_dim), shape

    def _check_tau(self, tau: int | None) -> int:
        tau = self.max_tau if tau is None else int(tau)
        if not 0 <= tau <= self.max_tau:
            raise ValueError(f"tau must be in [0, {self.max_tau}], got {tau}")
        return tau

    @torch.no_grad()
    def q_values(self, obs: np.ndarray, action: np.ndarray, goal: np.ndarray, tau: int) -> np.ndarray:
        """Q(s, a, g, tau) per output dimension, (B, out_dim): the minimum of the twin critics."""
        o, g, _ = self._inputs(obs, goal)
        a = torch.as_tensor(np.ascontiguousarray(action, dtype=np.float32), device=self.device).reshape(len(o), -1)
        t = self._tau(self._check_tau(tau), len(o))
        q1, q2 = self.critic(self.obs_normalizer(o), a, self.goal_normalizer(g), t)
        return torch.minimum(q1, q2).cpu().numpy()

    @torch.no_grad()
    def value(self, z: np.ndarray, goal: np.ndarray, tau: int | None = None) -> np.ndarray:
        """V(s, g, tau) = sum_j Q_j(s, pi(s, g, tau), g, tau) <= 0, broadcasting ``z`` over ``goal``."""
        o, g, shape = self._inputs(z, goal)
        t = self._tau(self._check_tau(tau), len(o))
        on, gn = self.obs_normalizer(o), self.goal_normalizer(g)
        q1, q2 = self.critic(on, self.actor(on, gn, t), gn, t)
        return torch.minimum(q1, q2).sum(-1).clamp(max=0.0).reshape(shape).cpu().numpy()

    @property
    def scale(self) -> float:
        return float(self._scale_tensor())

    def _scale_tensor(self) -> torch.Tensor:
        """The distance scale as a 0-d tensor (the update's metric reads it without a host sync):
        ``distance_scale`` if set, else the running mean (1 before any update)."""
        if self.config.distance_scale is not None:
            return torch.tensor(float(self.config.distance_scale))
        return torch.where(self.distance_mean > 0, self.distance_mean, torch.ones_like(self.distance_mean))

    def reachability(self, z_from: np.ndarray, z_to: np.ndarray, tau: int | None = None) -> np.ndarray:
        """exp(V(z_from, z_to, tau) / scale) in (0, 1], the drop-in for ``REM.reachability``;
        ``tau`` defaults to ``max_tau``."""
        return np.exp(self.value(z_from, z_to, tau) / self.scale).astype(np.float32)

    @torch.no_grad()
    def select_action(self, obs: np.ndarray, goal: np.ndarray, tau: int, rng: np.random.Generator | None = None,
                      noise: float = 0.1) -> np.ndarray:
        """The TDM's own greedy action pi(s, g, tau), plus Gaussian noise when ``rng`` is given (LEAP's policy)."""
        o, g, shape = self._inputs(obs, goal)
        t = self._tau(self._check_tau(tau), len(o))
        action = self.actor(self.obs_normalizer(o), self.goal_normalizer(g), t).cpu().numpy()
        if rng is not None:
            action = action + rng.normal(0.0, noise, size=action.shape)
        return np.clip(action, -1.0, 1.0).astype(np.float32).reshape(*shape, self.action_dim)

    # -- learning ---------------------------------------------------------------------------------
    def reward(self, next_obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """The tau = 0 target: -|s' - g| per dimension, or its sum for a scalar TDM."""
        r = -(next_obs - goal).abs()
        return r if self.config.vectorized else r.sum(-1, keepdim=True)

    def train_step(self, batch: dict[str, torch.Tensor], rng: np.random.Generator) -> dict[str, torch.Tensor]:
        """One update from transitions with keys obs, action, next_obs, goal (e.g.
        ``HERReplayBuffer.sample``); each gets a horizon tau ~ U{0, ..., max_tau}."""
        c = self.config
        self.total_updates += 1
        obs, action, next_obs, goal = (batch[k].to(self.device) for k in ("obs", "action", "next_obs", "goal"))
        n = len(obs)
        tau_int = torch.as_tensor(rng.integers(0, self.max_tau + 1, size=n), device=self.device)
        tau, tau_next = self._tau(tau_int, n), self._tau((tau_int - 1).clamp(min=0), n)
        distance = (next_obs - goal).abs().sum(-1)
        self.distance_mean = self.distance_mean + (distance.detach().mean().double() - self.distance_mean) * (
            n / (self.distance_count + n))
        self.distance_count += n
        self.obs_normalizer.update(obs)
        self.goal_normalizer.update(goal)
        o, no, g = self.obs_normalizer(obs), self.obs_normalizer(next_obs), self.goal_normalizer(goal)
        with torch.no_grad():
            noise = (torch.randn_like(action) * c.policy_noise).clamp(-c.noise_clip, c.noise_clip)
            next_action = (self.actor_target(no, g, tau_next) + noise).clamp(-1.0, 1.0)
            tq1, tq2 = self.critic_target(no, next_action, g, tau_next)
            bootstrap = torch.minimum(tq1, tq2)
            terminal = (tau_int == 0).reshape(-1, 1)
            target = torch.where(terminal, self.reward(next_obs, goal), bootstrap).clamp(max=0.0)
        q1, q2 = self.critic(o, action, g, tau)
        loss1 = ((q1 - target) ** 2).sum(-1).mean()  # summed over the dimensions
        loss2 = ((q2 - target) ** 2).sum(-1).mean()
        self.critic_optimizer.zero_grad()
        (loss1 + loss2).backward()
        self.critic_optimizer.step()
        # 0-d tensors, read once by the caller (Method.relabelled_updates): no host sync per update
        metrics = {"losses/tdm_qf1_loss": loss1.detach(), "losses/tdm_qf2_loss": loss2.detach(),
                   "losses/tdm_values": q1.detach().sum(-1).mean(), "charts/tdm_distance_scale": self._scale_tensor()}
        if self.total_updates % c.policy_delay == 0:
            actor_loss = -self.critic(o, self.actor(o, g, tau), g, tau)[0].sum(-1).mean()
            self.actor_optimizer.zero_grad()
            actor_loss.backward()
            self.actor_optimizer.step()
            metrics["losses/tdm_actor_loss"] = actor_loss.detach()
            with torch.no_grad():
                for net, target_net in ((self.actor, self.actor_target), (self.critic, self.critic_target)):
                    for p, tp in zip(net.parameters(), target_net.parameters()):
                        tp.mul_(1 - c.polyak).add_(c.polyak * p)
        return metrics

    # -- checkpoints ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        state = {name: getattr(self, name).state_dict() for name in (
            "actor", "actor_target", "critic", "critic_target", "actor_optimizer", "critic_optimizer",
            "obs_normalizer", "goal_normalizer")}
        state.update({"total_updates": self.total_updates, "max_tau": self.max_tau,
                      "distance_count": self.distance_count, "distance_mean": float(self.distance_mean)})
        return state

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "actor_target", "critic", "critic_target", "actor_optimizer", "critic_optimizer",
                     "obs_normalizer", "goal_normalizer"):
            getattr(self, name).load_state_dict(state[name])
        self.total_updates, self.max_tau = int(state["total_updates"]), int(state["max_tau"])
        self.distance_count = int(state["distance_count"])
        self.distance_mean = torch.tensor(float(state["distance_mean"]), dtype=torch.float64, device=self.device)
