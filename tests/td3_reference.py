"""TD3's update written plainly (Fujimoto et al. 2018, sfujim's TD3.py with HER's input
normalisation and target clip): the reference that ``rlcore/td3.py``'s update must equal up to
float rounding (tests/test_replan_components.py) and is timed against (benchmarks/test_td3_update_speed.py)."""

from __future__ import annotations

import copy

import torch
import torch.nn.functional as F

from rlcore.td3 import TD3


class TextbookTD3:
    """A copy of ``agent``'s networks and normalisers, updated the plain way: torch's default Adam,
    the actor's loss through the whole twin critic, and the targets averaged one parameter at a time."""

    def __init__(self, agent: TD3):
        self.ref = copy.deepcopy(agent)
        self.config = agent.config
        self.actor_opt = torch.optim.Adam(self.ref.actor.parameters(), lr=self.config.lr_actor)
        self.critic_opt = torch.optim.Adam(self.ref.critic.parameters(), lr=self.config.lr_critic)
        self.updates = 0

    def train(self, batch: dict[str, torch.Tensor]) -> None:
        ref, config = self.ref, self.config
        self.updates += 1
        ref.obs_normalizer.update(batch["obs"])
        ref.goal_normalizer.update(batch["goal"])
        obs, goal = ref.obs_normalizer(batch["obs"]), ref.goal_normalizer(batch["goal"])
        next_obs = ref.obs_normalizer(batch["next_obs"])
        with torch.no_grad():
            noise = (torch.randn_like(batch["action"]) * config.policy_noise).clamp(-config.noise_clip,
                                                                                    config.noise_clip)
            next_action = (ref.actor_target(next_obs, goal) + noise).clamp(-1, 1)
            target = batch["reward"].reshape(-1, 1) + config.gamma * torch.min(
                *ref.critic_target(next_obs, goal, next_action))
            if config.target_clip is not None:
                target = target.clamp(*config.target_clip)
        q1, q2 = ref.critic(obs, goal, batch["action"])
        self.critic_opt.zero_grad()
        (F.mse_loss(q1, target) + F.mse_loss(q2, target)).backward()
        self.critic_opt.step()
        if self.updates % config.policy_delay == 0:
            pi = ref.actor(obs, goal)
            actor_loss = -ref.critic(obs, goal, pi)[0].mean() + config.action_l2 * (pi**2).mean()
            self.actor_opt.zero_grad()
            actor_loss.backward()
            self.actor_opt.step()
            with torch.no_grad():
                for net, tgt in ((ref.actor, ref.actor_target), (ref.critic, ref.critic_target)):
                    for p, tp in zip(net.parameters(), tgt.parameters(), strict=True):
                        tp.mul_(1 - config.tau).add_(config.tau * p)
