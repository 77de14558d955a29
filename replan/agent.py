"""REPlan as a ``Method``: DRM latents, REM-scored CEM subgoals, curiosity bonus, TD3 + HER (Algorithm 1).

- Representation: DRM (Sec. III-A) trained on random-exploration images, then frozen; which cells
  are objects is then learned from their appearance (``DRM.fit_object_appearance``); the state
  latent is ``DRM.state_latent`` (z^{ro,m} and each object's z^{obj,where}).
- Objects under the hand (``drm.hold_unseen_objects``, default on; not in the paper): the camera
  looks down on the arm, so the hand hides the object it pushes, and a frame that does not show
  the object has no cell on it. Through the steps of an episode (``encode_step``) an object that
  DRM does not see in a frame (``DRM.state_latent_seen``) keeps the z^where of the last frame it
  did; the first frame of an episode, goal images and the seen-state pool are read frame by frame.
  Each epoch logs ``charts/objects_held_share``: the encoded steps (and objects) held since the
  last epoch's, training and any evaluation together.
- Planning (Eq. 8-9): at the start of each of the N+1 segments of t_n = T/(N+1) steps, CEM plans
  the remaining subgoals from the current latent to the goal latent with REM's reachability; the
  policy pursues the first one; the last segment pursues the goal itself. Candidate subgoals are
  projected onto the nearest latent of a state seen so far (the data manifold).
- Curiosity (Eq. 10-11): one memory per environment, kept across episodes (``curiosity.
  reset_each_episode`` clears it at each episode's start instead); the bonus is stored with the
  transition. R is the planner's REM's, or with ``curiosity.positive_steps`` a second REM's with
  positives within that many steps (``replan/curiosity.py``).
- Policy (Eq. 12): TD3 + HER on latents, reward -||z_{t+1} - z_g||_1 + b; HER relabels with future
  achieved latents and with generated goals drawn from the latents of seen states.
- What the reward measures (``RunConfig.final_goal_reward``, a choice the paper does not discuss):
  with ``"objects"`` (default), while the policy pursues the task's goal (the last segment) the L1
  distance runs over the object parts of the latent only, as the task's success does; a subgoal's
  runs over the whole latent, robot part included (a subgoal says where the arm should be). The
  goal image shows the arm at its start pose, so over the whole latent the goal's reward would
  pay the policy for bringing the arm back there. The policy's goal is the latent target followed
  by one flag column, 1 for the task's goal and 0 for a subgoal: HER's relabelling replaces the
  target and keeps the flag, so relabelled final goals teach the objects-only reward too. With
  ``"latent"`` (Eq. 12 read literally) there is no flag and every goal is measured on the whole
  latent; so it is for a latent without object parts (``replan-no-drm``'s VAE) and for ``reach``.
- Latent scaling (``RunConfig.latent_scaling``, a choice the paper does not discuss): with
  ``"parts"`` (default) the state latent is multiplied, once DRM is frozen, by one constant per
  part, z^{ro,m} (and its keypoint) and each object's z^{obj,where}, so that the robot's and each
  object's mean L1 distance between random exploration states is 1 (z^{ro,m} and the keypoint
  half each). In the raw latent the robot part's distances are many times
  the object part's (``replan-bench diagnose`` reports both as reward_l1_*, and a run logs its
  drm/latent_scale_*), so the policy would be paid mostly for keeping the arm at the goal image's
  pose and barely for moving the puck. One scalar per part keeps distances within a part in the
  same order (Fig. 5's rank correlations do not change). When DRM
  found no object, the object part (cells that are off) keeps multiplier 1: scaling it to unit
  distance would turn noise into half the reward.
- REM (Eq. 7): trained each epoch on the latest trajectories of the current policy, DRM frozen;
  its positives are pairs at most one planning segment (t_n) apart (``replan/rem.py``). With
  ``rem.attempt_share`` (off by default) part of each batch is the policy's own subgoal attempts,
  labelled reached or not (with ``rem.goal_attempts`` the goal's own segments too, judged on the
  object parts as the task is); the newest ``ATTEMPT_CAPACITY`` are kept (and checkpointed).

Exploration goals (``planner.frontier_goal_p``, off by default; not in the paper): that share of
the training episodes pursues, instead of the task's goal, the seen state whose objects lie where
the seen states are sparsest (``frontier_goal``, MEGA's behaviour goal), so the policy practises
pushing to the edge of what it has seen; evaluation always pursues the task's goals.

Choices where the paper is silent: the seen-state pool (manifold and generated goals) starts as
the exploration latents and keeps the newest ``POOL_CAPACITY`` latents as episodes are collected; REM
trains on the trajectories of the epoch's episodes together with earlier ones still in the
buffer (the last ``REM_EPISODES``), so an epoch of 1-5 episodes still gives varied pairs.

The ablations of Table I (``replan/ablations.py``) swap one piece each through small hooks
(``_init_representation``, ``_make_rem``, ``_subgoal_reachability``, ``_reset_memory``,
``_train_subgoal_metric`` and the ``_*_state`` pairs); REPlan's own behaviour is unchanged.
"""

from __future__ import annotations

import dataclasses
import warnings
from typing import TYPE_CHECKING

import numpy as np
import torch

from replan.curiosity import EpisodicCuriosity, bonuses
from replan.diagnostics import drm_decomposition, replan_diagnostics
from replan.drm import DRM, decomposition_health, train_drm
from replan.planner import CEMPlanner, nearest
from replan.rem import REM
from rlcore.conv import images_to_tensor
from rlcore.method import EnvSpec, Method, PursuesSubgoals, freeze
from rlcore.registry import register_method
from rlcore.td3 import TD3

if TYPE_CHECKING:  # the harness builds the config; a method only reads it
    from harness.config import RunConfig

POOL_CAPACITY = 20_000
ATTEMPT_CAPACITY = 20_000
REM_EPISODES = 50
PROJECTION_SAMPLE = 4_096
ENCODE_BATCH = 64
FRONTIER_CANDIDATES, FRONTIER_REFERENCE = 256, 2_048  # planner.frontier_goal_p: latents scored, latents scored against
FRONTIER_BANDWIDTH = 0.1  # the kernel's width; a part's mean L1 between random seen states is 1 (latent_scaling: parts)
APPEARANCE_SAMPLE = 800  # exploration images whose cells are clustered by appearance
# below this fraction of the exploration images' pixels the robot branch has taken no arm: a
# robot mask that found the arm covers several percent of them (a run logs it as
# drm/robot_fraction), so this floor is far below any real arm
ROBOT_MASK_FLOOR = 0.005


@register_method("replan", trains_drm=True, drm_state_latent=True)
class REPlan(PursuesSubgoals, Method):
    subgoal_metric = "rem"  # what scores subgoals (the no-REM ablation: "tdm")

    def __init__(self, config: RunConfig, spec: EnvSpec, seed: int):
        self.config, self.spec = config, spec
        torch.manual_seed(seed)
        self.n_subgoals = config.planner.n_subgoals
        self.segment = max(1, spec.horizon // (self.n_subgoals + 1))
        self.advance_on_reach = config.planner.advance_on_reach
        self._init_representation()
        self.final_goal_weights = self._final_goal_weights()
        self._goal_columns = None if self.final_goal_weights is None else np.flatnonzero(self.final_goal_weights)
        self.rem = self._make_rem()
        self.curiosity_rem = self._make_curiosity_rem()
        self.td3 = TD3(self.latent_dim, self.goal_dim, spec.action_dim, config.td3)
        self.pool = np.zeros((0, self.latent_dim), dtype=np.float32)
        self.attempts = self._no_attempts()
        self.rng = np.random.default_rng(seed)
        self.use_curiosity = config.curiosity_enabled
        self._planners: list[CEMPlanner] = []
        self._memories: list[EpisodicCuriosity] = []
        self._goal = self._current = None
        self._subgoal_columns = None
        self.frozen = False
        self.latent_scale = np.ones(self.latent_dim, dtype=np.float32)  # set when DRM is frozen
        self.subgoal_weights = self._subgoal_weights()
        self._held_counts = np.zeros(2, dtype=np.int64)  # (objects held, objects encoded): held_metrics

    # -- hooks the ablations (replan/ablations.py) override ------------------------------------------
    def _init_representation(self) -> None:
        """Build the encoder and set ``latent_dim``: DRM and its optimisers."""
        self.drm = DRM(self.config.drm, train_steps=self.config.budget.representation_steps)
        self.drm_optimizers = self.drm.optimizers()
        self.latent_dim = self.drm.robot_latent_dim + 2 * self.spec.n_objects

    def _final_goal_weights(self) -> np.ndarray | None:
        """Which latent dimensions the reward measures while the policy pursues the task's goal:
        1 on the object parts, 0 on the robot part; None for the whole latent (no flag column)."""
        if self.config.final_goal_reward != "objects" or not self.spec.n_objects:
            return None
        weights = np.zeros(self.latent_dim, dtype=np.float32)
        for name, part in self.latent_parts().items():
            weights[part] = float(name.startswith("object"))
        return weights

    def _subgoal_weights(self) -> np.ndarray:
        """Each latent dimension's weight in a subgoal's reward: ``subgoal_robot_weight`` on the robot
        part, 1 on the object parts (1 everywhere for a latent without parts)."""
        weights = np.ones(self.latent_dim, dtype=np.float32)
        weights[self.subgoal_parts().get("robot", [])] = self.config.subgoal_robot_weight
        return weights

    def _make_rem(self) -> REM | None:
        return REM(self.latent_dim, self.spec.horizon, self.config.rem, segment=self.segment)

    def _make_curiosity_rem(self) -> REM | None:
        """The REM of the curiosity bonus when ``curiosity.positive_steps`` gives it a k of its own
        (``replan/curiosity.py``), else None: the planner's REM scores the bonus."""
        k = self.config.curiosity.positive_steps
        if k is None or not self.config.curiosity_enabled:
            return None
        return REM(self.latent_dim, self.spec.horizon, dataclasses.replace(self.config.rem, positive_steps=k))

    @property
    def curiosity_reachability(self):
        """R in Eq. 10: the curiosity REM's, or the planner's REM's."""
        return (self.curiosity_rem or self.rem).reachability

    def _subgoal_reachability(self, z_from: np.ndarray, z_to: np.ndarray) -> np.ndarray:
        """The planner's metric (Eq. 8's R): REM's reachability."""
        return self.rem.reachability(z_from, z_to)

    def _reset_memory(self, i: int) -> None:
        """A new episode in environment ``i``: empty its curiosity memory."""
        self._memory(i).reset()

    def _train_subgoal_metric(self, buffer, trajectories: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
        """REM's share of an epoch: held-out accuracy on this epoch's trajectories (and, with
        ``rem.attempt_share``, R's mean on the attempts kept, reached and missed), then its steps."""
        recent = buffer.latest_observations(REM_EPISODES)
        attempts = self.attempts if self.config.rem.attempt_share > 0 else None
        # held out: this epoch's trajectories of the current policy, before REM trains on them
        with self.timer.stage("reachability"):
            metrics = {"charts/rem_accuracy_heldout": self.rem.accuracy(trajectories, rng, n=512)}
            if len(recent) > 1:
                metrics["charts/rem_cross_episode_positive_rate"] = self.rem.cross_episode_positive_rate(recent, rng)
            if attempts is not None and len(attempts[2]):
                metrics.update(self._attempt_scores(attempts, rng))
            for _ in range(self.config.budget.rem_steps_per_epoch):
                metrics.update(self.rem.train_step(recent, rng, attempts))
        return {key: float(value) for key, value in metrics.items()}  # the last step's, read once

    def _attempt_scores(self, attempts, rng, n: int = 512) -> dict[str, float]:
        pick = rng.integers(0, len(attempts[2]), size=min(n, len(attempts[2])))
        r, reached = self.rem.reachability(attempts[0][pick], attempts[1][pick]), attempts[2][pick]
        metrics = {"charts/rem_attempts_reached_share": float(reached.mean())}
        for name, rows in (("reached", reached), ("missed", ~reached)):
            if rows.any():
                metrics[f"charts/rem_R_attempts_{name}"] = float(r[rows].mean())
        return metrics

    def _no_attempts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        empty = np.zeros((0, self.latent_dim), dtype=np.float32)
        return empty, empty.copy(), np.zeros(0, dtype=bool)

    def goal_columns(self) -> np.ndarray | None:
        """The object parts when the final goal's reward measures them (``final_goal_weights``)."""
        return self._goal_columns

    def record_attempts(self, starts, subgoals, reached, final=False) -> None:
        rem = self.config.rem
        if rem.attempt_share > 0 and (rem.goal_attempts or not final):
            self.attempts = tuple(np.concatenate([kept, new])[-ATTEMPT_CAPACITY:] for kept, new in
                                  zip(self.attempts, (starts, subgoals, reached), strict=True))

    def _train_curiosity_rem(self, buffer, trajectories: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
        """The curiosity REM's share of an epoch, as REM's: held-out accuracy, then as many steps."""
        recent = buffer.latest_observations(REM_EPISODES)
        with self.timer.stage("curiosity"):
            metrics = {"charts/curiosity_rem_accuracy_heldout": self.curiosity_rem.accuracy(trajectories, rng, n=512)}
            for _ in range(self.config.budget.rem_steps_per_epoch):
                step = self.curiosity_rem.train_step(recent, rng)
        metrics.update({f"{key}_curiosity": float(value) for key, value in step.items()})
        return metrics

    def _representation_state(self) -> dict:
        return {"drm": self.drm.state_dict(), "drm_optimizers": [o.state_dict() for o in self.drm_optimizers]}

    def _load_representation_state(self, state: dict) -> None:
        self.drm.load_state_dict(state["drm"])
        for optimizer, s in zip(self.drm_optimizers, state["drm_optimizers"]):
            optimizer.load_state_dict(s)

    def _metric_state(self) -> dict:
        return {"rem": self.rem.state_dict()}

    def _load_metric_state(self, state: dict) -> None:
        self.rem.load_state_dict(state["rem"])

    # -- representation --------------------------------------------------------------------------
    def fit_representation(self, images: np.ndarray, steps: int, rng: np.random.Generator) -> dict[str, float]:
        """``steps`` more DRM training steps on random batches of ``images``."""
        return train_drm(self.drm, self.drm_optimizers, images, steps, self.config.budget.representation_batch, rng)

    def finish_representation(self, images: np.ndarray) -> dict[str, float]:
        """Freeze DRM, learn which cells are objects (``DRM.fit_object_appearance``), and seed the
        seen-state pool with the latents of the exploration images."""
        self._freeze()
        sample = images[self.rng.choice(len(images), size=min(len(images), APPEARANCE_SAMPLE), replace=False)]
        metrics = self.drm.fit_object_appearance(images_to_tensor(sample))
        found_objects = not self.spec.n_objects or metrics["object_prototypes"] > 0
        self.pool = self.encode(images)
        if self.config.latent_scaling == "parts":
            parts = self.latent_parts()
            metrics.update(self._scale_parts(parts if found_objects else
                                             {k: v for k, v in parts.items() if not k.startswith("object")}))
        metrics.update(decomposition_health(self.drm.encode(images_to_tensor(images[:64]))))
        metrics["restarts"] = float(self.drm.restarts)
        if not found_objects:  # the known failure, said out loud
            warnings.warn(f"DRM found no object: {metrics['cells_on']:.1f} cells on per image, no appearance "
                          "cluster away from the robot; the object latent carries no object position and is "
                          "left unscaled (the background absorbed the objects, or no glimpse learned to "
                          "draw them: exploration that shows them in more places, e.g. "
                          "exploration_object_starts: start_or_goal, more DRM steps, or drm.restarts: "
                          f"fresh draws when no object is found at a check; {int(self.drm.restarts)} made here)",
                          stacklevel=2)
        if metrics.get("robot_fraction", 1.0) < ROBOT_MASK_FLOOR:  # the other known failure
            warnings.warn(f"DRM's robot branch took no arm: its mask covers {metrics['robot_fraction']:.1%} of "
                          f"the exploration images' pixels, so the robot part of the latent carries no robot "
                          f"pose (the object cells or the background drew the arm: {metrics['cells_on']:.1f} "
                          "cells on per image); DRM has found the arm in other runs, so train again with "
                          "another --seed", stacklevel=2)
        return {f"drm/{k}": v for k, v in metrics.items()}

    def _scale_parts(self, parts: dict[str, slice]) -> dict[str, float]:
        """``latent_scale`` from the seen-state pool (``part_scales`` over ``parts``), applied to the
        pool; returns every part's multiplier (robot, object0, ...). The robot weighs as much as
        one object: with its keypoint, z^{ro,m} and the keypoint have half each."""
        robot_parts = sum(name.startswith("robot") for name in parts)
        targets = [1.0 / robot_parts if name.startswith("robot") else 1.0 for name in parts]
        self.latent_scale = part_scales(self.pool, list(parts.values()), self.rng, targets=targets)
        self.pool = self.pool * self.latent_scale
        return {f"latent_scale_{name}": float(self.latent_scale[part][0]) for name, part in self.latent_parts().items()}

    def _freeze(self) -> None:
        self.frozen = True
        freeze(self.drm)

    def latent_parts(self) -> dict[str, slice]:
        """The latent's parts by name: ``robot`` (z^{ro,m}), ``robot_keypoint`` (its mask's centroid,
        with ``drm.robot_keypoint``), then ``object<i>`` (each object's z^{obj,where}: x, y)."""
        mask, robot = self.config.drm.z_ro_mask, self.drm.robot_latent_dim
        parts = {"robot": slice(0, mask)}
        if robot > mask:
            parts["robot_keypoint"] = slice(mask, robot)
        parts.update({f"object{i}": slice(robot + 2 * i, robot + 2 * i + 2) for i in range(self.spec.n_objects)})
        return parts

    def subgoal_parts(self) -> dict[str, np.ndarray]:
        """The robot's columns and the objects' (``PursuesSubgoals``: which of them a subgoal missed)."""
        if self._subgoal_columns is None:
            parts = self.latent_parts()
            columns = {"robot": [], "objects": []}
            for name, part in parts.items():
                columns["robot" if name.startswith("robot") else "objects"] += range(part.start, part.stop)
            self._subgoal_columns = {name: np.array(c) for name, c in columns.items() if c}
        return self._subgoal_columns

    @torch.no_grad()
    def encode(self, images: np.ndarray) -> np.ndarray:
        """DRM's state latent of uint8 images, times ``latent_scale``."""
        return self._encode_seen(images)[0]

    @torch.no_grad()
    def _encode_seen(self, images: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``encode`` and whether DRM sees each object in each image (B, n_objects)."""
        latents, seen = [], []
        for i in range(0, len(images), ENCODE_BATCH):
            z, s = self.drm.state_latent_seen(images_to_tensor(images[i: i + ENCODE_BATCH]), self.spec.n_objects)
            latents.append(z.numpy())
            seen.append(s.numpy())
        return (np.concatenate(latents) * self.latent_scale).astype(np.float32), np.concatenate(seen)

    def encode_step(self, observations: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """``encode``, with each object DRM does not see in a frame kept where it was a step before
        (``drm.hold_unseen_objects``; the module docstring)."""
        if not self.config.drm.hold_unseen_objects or not self.spec.n_objects:
            return self.encode(observations)
        z, seen = self._encode_seen(observations)
        objects = [part for name, part in self.latent_parts().items() if name.startswith("object")]
        for i, part in enumerate(objects):
            z[~seen[:, i], part] = previous[~seen[:, i], part]
        self._held_counts += (int((~seen).sum()), seen.size)
        return z

    def held_metrics(self) -> dict[str, float]:
        """``charts/objects_held_share`` since the last call, then counting starts again."""
        held, encoded = self._held_counts
        self._held_counts = np.zeros(2, dtype=np.int64)
        return {"charts/objects_held_share": float(held / encoded)} if encoded else {}

    def drm_latent(self, latent: np.ndarray) -> np.ndarray:
        """A latent of ``encode`` (or a planned subgoal) back in DRM's own units, for decoding."""
        return np.asarray(latent, dtype=np.float32) / self.latent_scale

    # -- acting -----------------------------------------------------------------------------------
    def _project(self, latents: np.ndarray) -> np.ndarray:
        pool = self.pool
        if len(pool) > PROJECTION_SAMPLE:
            pool = pool[self.rng.integers(0, len(pool), size=PROJECTION_SAMPLE)]
        return nearest(latents, pool)

    def _planner(self, i: int) -> CEMPlanner:
        while len(self._planners) <= i:
            self._planners.append(CEMPlanner(self._subgoal_reachability, self.latent_dim, self.config.planner,
                                             project=self._project, seed=int(self.rng.integers(2**31))))
        return self._planners[i]

    def _memory(self, i: int) -> EpisodicCuriosity:
        while len(self._memories) <= i:
            self._memories.append(EpisodicCuriosity(self.curiosity_reachability, self.latent_dim, self.config.curiosity,
                                                    seed=int(self.rng.integers(2**31))))
        return self._memories[i]

    def start_episodes(self, z: np.ndarray, z_goal: np.ndarray, explore: bool) -> None:
        self._goal = z_goal.astype(np.float32)
        if explore and self.config.planner.frontier_goal_p > 0 and len(self.pool):
            for i in np.flatnonzero(self.rng.random(len(z)) < self.config.planner.frontier_goal_p):
                self._goal[i] = self.frontier_goal()
        self._current = self._goal.copy()
        for i in range(len(z)):
            self._planner(i).reset()
            self._reset_memory(i)

    def frontier_goal(self) -> np.ndarray:
        """Of ``FRONTIER_CANDIDATES`` seen latents, the one whose object parts lie where the seen
        states are sparsest: the least Gaussian kernel density (bandwidth ``FRONTIER_BANDWIDTH``, in
        the scaled latent's units) over ``FRONTIER_REFERENCE`` others (MEGA's behaviour goal,
        Pitis et al. 2020); the whole latent without object parts."""
        columns = self.subgoal_parts().get("objects", np.arange(self.latent_dim))
        candidates = self.pool[self.rng.integers(0, len(self.pool), size=FRONTIER_CANDIDATES)]
        reference = self.pool[self.rng.integers(0, len(self.pool), size=FRONTIER_REFERENCE)][:, columns]
        squared = ((candidates[:, None, columns] - reference[None]) ** 2).sum(axis=-1)
        density = np.exp(-squared / (2 * FRONTIER_BANDWIDTH**2)).sum(axis=1)
        return candidates[int(np.argmin(density))]

    def subgoal_plan(self, i: int, z: np.ndarray, remaining: int) -> np.ndarray:
        return self._planner(i).plan(z, self._goal[i], remaining)

    def bonus(self, z_next):
        if not self.use_curiosity:
            return np.zeros(len(z_next), dtype=np.float32)
        return bonuses([self._memory(i) for i in range(len(z_next))], z_next, self.curiosity_reachability)

    @property
    def goal_dim(self) -> int:
        """The latent, then the final-goal flag when the task's goal is measured on its objects."""
        return self.latent_dim + (self.final_goal_weights is not None)

    def policy_goals(self, targets: np.ndarray, final: bool) -> np.ndarray:
        if self.final_goal_weights is None:
            return targets
        flags = np.broadcast_to(np.asarray(final, dtype=np.float32), (len(targets),))[:, None]
        return np.concatenate([targets, flags], axis=1)

    def latent_reward(self, achieved, goal):
        """-L1 to the goal's target (Eq. 12), over the object parts for a goal flagged final, else
        the robot part weighted by ``subgoal_robot_weight`` (without a flag column: every goal)."""
        distance = np.abs(achieved - goal[..., : self.latent_dim])
        if goal.shape[-1] == self.latent_dim:  # no flag: the whole latent
            return -(distance * self.subgoal_weights).sum(axis=-1)
        final = goal[..., self.latent_dim:] > 0.5
        return -(distance * np.where(final, self.final_goal_weights, self.subgoal_weights)).sum(axis=-1)

    def goal_sampler(self, rng):
        return lambda n: self.pool[rng.integers(0, len(self.pool), size=n)]

    # -- learning ---------------------------------------------------------------------------------
    def train_epoch(self, buffer, trajectories, rng):
        self.pool = np.concatenate([self.pool, trajectories.reshape(-1, self.latent_dim)])[-POOL_CAPACITY:]
        metrics = self._train_subgoal_metric(buffer, trajectories, rng)
        if self.curiosity_rem is not None:
            metrics.update(self._train_curiosity_rem(buffer, trajectories, rng))
        metrics.update(self.relabelled_updates(buffer, rng, self.td3.train))
        metrics.update(self.plan_metrics())  # this epoch's plans and subgoals
        metrics.update(self.held_metrics())
        return metrics

    def diagnose(self, envs, config, images, figures):
        pick = np.linspace(0, len(images) - 1, 4).astype(int)
        drm_decomposition(self.drm, images[pick], figures / "drm_decomposition.png")
        return replan_diagnostics(self, envs, config, images, figures, reachability=self._subgoal_reachability,
                                  metric=self.subgoal_metric)

    # -- checkpoints ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            **self._representation_state(), **self._metric_state(),
            "td3": self.td3.state_dict(), "pool": self.pool, "latent_scale": self.latent_scale,
            "rng": self.rng.bit_generator.state, "frozen": self.frozen, "attempts": self.attempts,
            **({"curiosity_rem": self.curiosity_rem.state_dict()} if self.curiosity_rem is not None else {}),
        }

    def load_state_dict(self, state: dict) -> None:
        self._load_representation_state(state)
        self._load_metric_state(state)
        self.td3.load_state_dict(state["td3"])
        if self.curiosity_rem is not None:
            self.curiosity_rem.load_state_dict(state["curiosity_rem"])
        self.pool = state["pool"]
        self.attempts = tuple(state.get("attempts", self._no_attempts()))
        self.latent_scale = state.get("latent_scale", np.ones(self.latent_dim, dtype=np.float32))
        self.rng.bit_generator.state = state["rng"]
        if state["frozen"]:
            self._freeze()


def part_scales(latents: np.ndarray, parts: list[slice], rng: np.random.Generator, pairs: int = 4096,
                targets: list[float] | None = None) -> np.ndarray:
    """One multiplier per part of the latent so that each part's mean L1 distance between random
    pairs of ``latents`` is its target (1 unless ``targets`` says; a part that does not vary keeps
    multiplier 1: nothing to weigh)."""
    i, j = rng.integers(0, len(latents), size=(2, pairs))
    gap = np.abs(latents[i] - latents[j])
    scale = np.ones(latents.shape[1], dtype=np.float32)
    for part, target in zip(parts, targets or [1.0] * len(parts), strict=True):
        mean_distance = float(gap[:, part].sum(1).mean())
        if mean_distance > 1e-6:
            scale[part] = target / mean_distance
    return scale
