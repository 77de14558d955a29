"""Goal-conditioned TD3 (Fujimoto et al., 2018), as REPlan's low-level policy (Sec. III-C).

Actor pi(s, g) and twin critics Q1, Q2(s, g, a) are MLPs on the concatenation of the state
representation and the goal (both vectors: DRM latents for REPlan, privileged state for sanity
checks). Laid out like sfujim's TD3.py: every hyperparameter is a named field of
:class:`TD3Config` with the reference default (docs/references.md, "TD3 + HER").

Choices where the paper is silent:
- time-limit ends are never terminal: the TD target always bootstraps (REPlan's tasks truncate);
- inputs are normalised by running mean / std (clipped to +-5), updated from every training batch
  (as the HER reference implementation does): goal distances of a few centimetres are invisible
  to an MLP fed raw coordinates;
- ``target_clip``: with sparse rewards in [-1, 0] the return is bounded by [-1/(1-gamma), 0] and
  clipping the TD target to it (as the HER reference code does) stabilises learning; it is off
  (None) when rewards can be positive, e.g. with the curiosity bonus.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class TD3Config:
    """The sparse goal-reaching recipe (docs/references.md, "TD3 + HER"; measured in docs/results.md),
    not TD3's locomotion defaults (2 x 256, Adam 3e-4, tau 0.005, gamma 0.99, noise 0.1, no penalty)."""

    hidden: tuple[int, ...] = (256, 256, 256)  # OpenAI baselines' HER and rl-zoo's push
    lr_actor: float = 1e-3
    lr_critic: float = 1e-3
    tau: float = 0.05  # per update, as rl-zoo (baselines: polyak 0.95 once per 40-update cycle)
    gamma: float = 0.98  # baselines' 1 - 1/T for its 50-step episodes; the value measured on push
    policy_noise: float = 0.2  # TD3's target smoothing, clipped at noise_clip
    noise_clip: float = 0.5
    policy_delay: int = 2
    exploration_noise: float = 0.2  # baselines' noise_eps: Gaussian std as a share of the action range
    action_l2: float = 1.0  # penalty on the actions' square (tanh outputs), as baselines' action_l2
    target_clip: tuple[float, float] | None = None  # td3-her: [-1/(1-gamma), 0]; None = unclipped


def mlp(in_dim: int, out_dim: int, hidden: tuple[int, ...]) -> nn.Sequential:
    layers, last = [], in_dim
    for width in hidden:
        layers += [nn.Linear(last, width), nn.ReLU()]
        last = width
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


class RunningNormalizer(nn.Module):
    """Running mean / std of the inputs (Chan's parallel update), applied as (x - mean) / std, clipped."""

    def __init__(self, dim: int, clip: float = 5.0, eps: float = 1e-2):
        super().__init__()
        self.clip, self.eps = clip, eps
        self.register_buffer("count", torch.zeros(()))
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("var", torch.ones(dim))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        n = x.shape[0]
        batch_mean, batch_var = x.mean(0), x.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * n / total
        self.var = (self.var * self.count + batch_var * n + delta**2 * self.count * n / total) / total
        self.count = total

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return ((x - self.mean) / torch.sqrt(self.var + self.eps**2)).clamp(-self.clip, self.clip)


class Actor(nn.Module):
    def __init__(self, obs_dim: int, goal_dim: int, action_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.net = mlp(obs_dim + goal_dim, action_dim, hidden)

    def forward(self, obs: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.net(torch.cat([obs, goal], dim=-1)))


class Critic(nn.Module):
    """Twin Q networks."""

    def __init__(self, obs_dim: int, goal_dim: int, action_dim: int, hidden: tuple[int, ...]):
        super().__init__()
        self.q1 = mlp(obs_dim + goal_dim + action_dim, 1, hidden)
        self.q2 = mlp(obs_dim + goal_dim + action_dim, 1, hidden)

    def forward(self, obs, goal, action):
        x = torch.cat([obs, goal, action], dim=-1)
        return self.q1(x), self.q2(x)

    def q1_value(self, obs, goal, action):
        """Q1 alone: what the actor ascends (TD3's deterministic policy gradient)."""
        return self.q1(torch.cat([obs, goal, action], dim=-1))


def _adam(params, lr: float, device: torch.device) -> torch.optim.Adam:
    """Adam with its fused kernel (one pass over all parameters; the same update up to float rounding)."""
    return torch.optim.Adam(params, lr=lr, fused=device.type in ("cpu", "cuda"))


class TD3:
    def __init__(self, obs_dim: int, goal_dim: int, action_dim: int, config: TD3Config = TD3Config(),
                 device: str | torch.device = "cpu"):
        self.config, self.device, self.action_dim = config, torch.device(device), action_dim
        self.actor = Actor(obs_dim, goal_dim, action_dim, config.hidden).to(self.device)
        self.actor_target = copy.deepcopy(self.actor)
        self.actor_optimizer = _adam(self.actor.parameters(), config.lr_actor, self.device)
        self.critic = Critic(obs_dim, goal_dim, action_dim, config.hidden).to(self.device)
        self.critic_target = copy.deepcopy(self.critic)
        self.critic_optimizer = _adam(self.critic.parameters(), config.lr_critic, self.device)
        self.obs_normalizer = RunningNormalizer(obs_dim).to(self.device)
        self.goal_normalizer = RunningNormalizer(goal_dim).to(self.device)
        self.total_updates = 0

    def _normalized(self, obs: torch.Tensor, goal: torch.Tensor):
        return self.obs_normalizer(obs), self.goal_normalizer(goal)

    @torch.no_grad()
    def select_action(self, obs: np.ndarray, goal: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Deterministic action, plus Gaussian exploration noise when ``rng`` is given. Batched or not."""
        o = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        g = torch.as_tensor(goal, dtype=torch.float32, device=self.device)
        action = self.actor(*self._normalized(o, g)).cpu().numpy()
        if rng is not None:
            action = action + rng.normal(0.0, self.config.exploration_noise, size=action.shape)
        return np.clip(action, -1.0, 1.0).astype(np.float32)

    def train(self, batch: dict[str, torch.Tensor]) -> dict[str, float]:
        """One TD3 update from a batch with keys obs, action, reward, next_obs, goal. The losses come
        back as 0-d tensors, read on the host only when logged (no sync per update on a GPU)."""
        c = self.config
        self.total_updates += 1
        obs, action, reward = batch["obs"], batch["action"], batch["reward"].reshape(-1, 1)
        self.obs_normalizer.update(batch["obs"])
        self.goal_normalizer.update(batch["goal"])
        obs, goal = self._normalized(obs, batch["goal"])
        next_obs = self.obs_normalizer(batch["next_obs"])
        with torch.no_grad():
            noise = (torch.randn_like(action) * c.policy_noise).clamp(-c.noise_clip, c.noise_clip)
            next_action = (self.actor_target(next_obs, goal) + noise).clamp(-1.0, 1.0)
            tq1, tq2 = self.critic_target(next_obs, goal, next_action)
            target_q = reward + c.gamma * torch.min(tq1, tq2)  # time limits are not terminal
            if c.target_clip is not None:
                target_q = target_q.clamp(*c.target_clip)
        q1, q2 = self.critic(obs, goal, action)
        qf1_loss, qf2_loss = F.mse_loss(q1, target_q), F.mse_loss(q2, target_q)
        self.critic_optimizer.zero_grad()
        (qf1_loss + qf2_loss).backward()
        self.critic_optimizer.step()
        losses = {"losses/qf1_loss": qf1_loss.detach(), "losses/qf2_loss": qf2_loss.detach(),
                  "losses/qf1_values": q1.detach().mean()}
        if self.total_updates % c.policy_delay == 0:
            pi = self.actor(obs, goal)
            self.critic.requires_grad_(False)  # the actor's gradient flows through Q1; Q's own weights need none
            actor_loss = -self.critic.q1_value(obs, goal, pi).mean() + c.action_l2 * (pi**2).mean()
            self.actor_optimizer.zero_grad()
            actor_loss.backward()
            self.critic.requires_grad_(True)
            self.actor_optimizer.step()
            losses["losses/actor_loss"] = actor_loss.detach()
            with torch.no_grad():
                for net, target in ((self.actor, self.actor_target), (self.critic, self.critic_target)):
                    torch._foreach_lerp_(list(target.parameters()), list(net.parameters()), c.tau)
        return losses

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(), "actor_target": self.actor_target.state_dict(),
            "critic": self.critic.state_dict(), "critic_target": self.critic_target.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(), "total_updates": self.total_updates,
            "obs_normalizer": self.obs_normalizer.state_dict(), "goal_normalizer": self.goal_normalizer.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "actor_target", "critic", "critic_target", "actor_optimizer", "critic_optimizer",
                     "obs_normalizer", "goal_normalizer"):
            getattr(self, name).load_state_dict(state[name])
        self.total_updates = int(state["total_updates"])
