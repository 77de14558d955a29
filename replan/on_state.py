"""REPlan on the true state (``--method replan --representation state``): REPlan with DRM swapped
for the simulator's positions, everything else unchanged.

This separates what planning gives from what representation learning gives: REM, the CEM
subgoal planner, the curiosity module and TD3 + HER run exactly as in ``replan/agent.py``, on a
latent that is what DRM's latent stands for, read from the state (``rlcore/true_state.py``: the
end effector and finger opening as the robot part, each movable object's position as its part,
standardised by the exploration states).

- The exploration episodes run as for images (Algorithm 1, line 1); their states give the
  standardisation, the seen-state pool (the planner's projection and HER's generated goals) and,
  with ``latent_scaling: parts``, REPlan's per-part scales. No representation steps.
- The reward is REPlan's -||z_{t+1} - z_g||_1 (Eq. 12) over this latent, the task's goal measured
  on the object parts and subgoals on all of it (``final_goal_reward``, ``replan/agent.py``).
- Diagnostics: REM's pair accuracies on fresh episodes and the reward's robot/object split,
  REPlan's own measurements that do not need images (DRM's apply to images only).
- ``drm_init_from`` does not apply (there is no DRM), and ``build_config`` refuses it.
"""

from __future__ import annotations

import numpy as np

from replan.agent import REPlan
from replan.diagnostics import rem_scores, reward_composition
from rlcore.probes import DIAGNOSE_SEED, POLICY_EPISODES
from rlcore.registry import register_variant
from rlcore.true_state import ROBOT_DIMS, TrueStateLatent


@register_variant("replan", "state")
class REPlanOnState(REPlan):
    learns_representation = False  # the exploration episodes still run: their states seed the pool

    # -- representation --------------------------------------------------------------------------
    def _init_representation(self) -> None:
        self.true_state = TrueStateLatent(self.spec)
        self.latent_dim = self.true_state.dim

    def fit_representation(self, images: np.ndarray, steps: int, rng: np.random.Generator) -> dict[str, float]:
        return {}

    def finish_representation(self, images: np.ndarray) -> dict[str, float]:
        """Standardise by the exploration states (``images`` holds them), seed the pool, scale the parts."""
        metrics = self.true_state.fit(images)
        self._freeze()
        self.pool = self.encode(images)
        if self.config.latent_scaling == "parts":
            metrics.update({f"state/{k}": v for k, v in self._scale_parts(self.latent_parts()).items()})
        return metrics

    def _freeze(self) -> None:
        self.frozen = True

    def latent_parts(self) -> dict[str, slice]:
        robot, *objects = self.true_state.parts
        return {"robot": robot, **{f"object{i}": part for i, part in enumerate(objects)}}

    def encode(self, images: np.ndarray) -> np.ndarray:
        """The standardised positions of state vectors, times ``latent_scale``."""
        return (self.true_state.encode(images) * self.latent_scale).astype(np.float32)

    def encode_step(self, observations: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """Step by step as frame by frame: the true state hides no object."""
        return self.encode(observations)

    def diagnose(self, envs, config, images, figures):
        """REM's pair accuracies on fresh episodes, and how the reward splits into robot and objects."""
        episodes = min(POLICY_EPISODES, config.budget.diagnose_episodes)
        scores, _ = rem_scores(self, envs, config, DIAGNOSE_SEED + 1, episodes)
        scores.update(reward_composition(self.pool, ROBOT_DIMS, np.random.default_rng(DIAGNOSE_SEED)))
        scores["policy_episodes"] = episodes
        return scores

    # -- checkpoints ------------------------------------------------------------------------------
    def _representation_state(self) -> dict:
        return {"true_state": self.true_state.state_dict()}

    def _load_representation_state(self, state: dict) -> None:
        self.true_state.load_state_dict(state["true_state"])
