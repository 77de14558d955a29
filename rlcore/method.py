"""What the training loop (``harness/train.py``) asks of a method; REPlan and every baseline implement it.

A method sees only what the GoalEnv shows: camera images, the goal image, and the action space
(``EnvSpec``). The loop drives it through Algorithm 1's stages:

1. ``fit_representation(images, steps, rng)`` then ``finish_representation``: self-supervised
   training on random-exploration images (DRM for REPlan, a VAE for RIG/LEAP); then the representation is frozen, so latents stored in the
   replay buffer never go stale.
2. Per batch of episodes (one per environment): ``encode`` the observations and goal images,
   ``start_episodes``, then each step ``act`` (the action and the goal the policy was
   conditioned on, e.g. the current subgoal) and ``bonus`` (an intrinsic reward stored with the
   transition; zero for methods without one), and ``end_episodes`` with the last latents.
3. ``train_epoch(buffer, trajectories, rng)`` after each epoch's episodes.
4. ``diagnose`` once training is done: the method's own measurements and figures (REPlan's DRM
   against ground truth, REM, subgoals: ``replan/diagnostics.py``), saved as diagnose.json
   (``replan-bench diagnose``, ``studies/diagnose.py``, reruns them on a finished run).

``state_dict`` / ``load_state_dict`` make a run resumable; ``latent_reward`` is the reward the
replay buffer recomputes for relabelled goals; ``goal_sampler`` supplies HER's generated goals.
The goals a method returns from ``act`` are ``goal_dim`` wide: a latent target, then any columns
of the method's own that relabelling keeps (``rlcore/her.py``; REPlan's final-goal flag).
``seeded_acting(seed)`` wraps an evaluation so that it depends only on the trained model and the
seed (CEM's samples would otherwise carry on from wherever training left them). ``timer`` (a
``rlcore/stage_timer.py`` StageTimer) receives the seconds of the method's stages: ``plan``,
``her_sample``, ``policy_update``, ``reachability`` (REM's or a TDM's steps); the loop adds
its own (env step, render, encode, act, curiosity).
"""

from __future__ import annotations

import collections
import contextlib
import functools
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from rlcore.stage_timer import StageTimer

REPRESENTATIONS = ("images", "state")  # what a method's observations are: camera images, or the true state


@dataclass(frozen=True)
class EnvSpec:
    image_size: int
    action_dim: int
    horizon: int
    n_objects: int  # objects that have a goal (0 for reach)
    # with the true state as the observation (representation "state"): its length, where the goal
    # coordinates sit in it (state[..., goal_indices] is the achieved goal), and the task's sparse
    # reward (achieved_goal, desired_goal) -> 0 at the goal, -1 elsewhere
    state_dim: int = 0
    goal_indices: tuple[int, ...] = ()
    # the robot's and the movable objects' positions in the state vector (rlcore/true_state.py)
    state_latent_indices: tuple[int, ...] = ()
    task_reward: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None


class Method(ABC):
    name = "method"
    latent_dim: int
    # False for a method that learns from the true state as it is: the loop then runs no
    # exploration episodes and no representation steps before the RL epochs
    learns_representation = True
    # random-exploration episodes before the RL epochs (Algorithm 1, line 1): their observations
    # train the representation, or, on the true state, seed what the method keeps of seen states
    explores_first = True

    @property
    def goal_dim(self) -> int:
        """The width of the goals ``act`` returns and the buffer stores: the latent, unless the method
        adds columns after it."""
        return self.latent_dim

    @abstractmethod
    def fit_representation(self, images: np.ndarray, steps: int, rng: np.random.Generator) -> dict[str, float]:
        """``steps`` more self-supervised training steps on the exploration images."""

    @abstractmethod
    def finish_representation(self, images: np.ndarray) -> dict[str, float]:
        """Freeze the representation; return its health metrics."""

    @abstractmethod
    def encode(self, images: np.ndarray) -> np.ndarray:
        """uint8 (B, H, W, 3) -> float32 (B, latent_dim)."""

    def encode_step(self, observations: np.ndarray, previous: np.ndarray) -> np.ndarray:
        """The latents (N, latent_dim) after an env step, given the same episodes' latents one step
        before (``previous``): ``encode`` of the observations alone by default; a method whose
        latent carries over what a frame cannot show (REPlan's objects under the hand) overrides it."""
        return self.encode(observations)

    @abstractmethod
    def start_episodes(self, z: np.ndarray, z_goal: np.ndarray, explore: bool) -> None:
        """New episodes begin in every environment: first latents and goal latents, (N, D) each."""

    @abstractmethod
    def act(self, z: np.ndarray, t: int, explore: bool, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(actions (N, A), policy goals (N, goal_dim)) for step t of the current episodes."""

    def end_episodes(self, z: np.ndarray, explore: bool) -> None:
        """The episodes ended; ``z`` (N, D): the latents after their last action. Nothing by default."""
        return

    def bonus(self, z_next: np.ndarray) -> np.ndarray:
        """The intrinsic reward of each environment's new latent, stored with the transition."""
        return np.zeros(len(z_next), dtype=np.float32)

    @abstractmethod
    def latent_reward(self, achieved: np.ndarray, goal: np.ndarray) -> np.ndarray:
        """The extrinsic reward of reaching ``achieved`` when pursuing ``goal`` (batched latents)."""

    def goal_sampler(self, rng: np.random.Generator):
        """HER's generated goals: ``n -> (n, D)`` latents, or None for future goals only."""
        return None

    @abstractmethod
    def train_epoch(self, buffer, trajectories: np.ndarray, rng: np.random.Generator) -> dict[str, float]:
        """Learn from the replay buffer and this epoch's latent trajectories (E, T+1, D)."""

    def diagnose(self, envs, config, images: np.ndarray, figures) -> dict[str, float]:
        """After training: the method's own measurements on fresh episodes of ``envs`` (a 1-env
        vector env) and its figures, written into the folder ``figures``; returns the scores."""
        return {}

    @functools.cached_property
    def timer(self) -> StageTimer:
        """Seconds per stage of this method's work; the harness reads them once an epoch."""
        return StageTimer()

    def relabelled_updates(self, buffer, rng: np.random.Generator, step, updates: int | None = None,
                           batch_size: int | None = None, stage: str = "policy_update") -> dict[str, float]:
        """``updates`` (default: the budget's ``policy_updates_per_epoch``) calls of ``step(batch)`` on
        HER batches relabelled with this method's ``latent_reward`` and ``goal_sampler``; the last
        metrics, as floats (a step may return 0-d tensors: they are read once, here). The steps are
        timed as ``stage``, the sampling as ``her_sample``."""
        budget = self.config.budget
        sampler = self.goal_sampler(rng)
        metrics = {}
        for _ in range(budget.policy_updates_per_epoch if updates is None else updates):
            with self.timer.stage("her_sample"):
                batch = buffer.sample(batch_size or budget.batch_size, self.latent_reward, rng, goal_generator=sampler)
            with self.timer.stage(stage):
                metrics.update(step(batch))
        return {key: float(value) for key, value in metrics.items()}

    @contextlib.contextmanager
    def seeded_acting(self, seed: int):
        """Acting inside depends only on the trained model and ``seed``: the method's generator
        ``self.rng`` (planner seeds, projection samples) and torch's are reseeded and fresh planners
        are made (``self._planners``); all three are put back afterwards, so an evaluation is
        reproducible and leaves what training draws next unchanged."""
        saved_rng, saved_planners = getattr(self, "rng", None), getattr(self, "_planners", None)
        saved_torch = torch.random.get_rng_state()
        if saved_rng is not None:
            self.rng = np.random.default_rng(seed)
        if saved_planners is not None:
            self._planners = []
        torch.manual_seed(seed)
        try:
            yield
        finally:
            if saved_rng is not None:
                self.rng = saved_rng
            if saved_planners is not None:
                self._planners = saved_planners
            torch.random.set_rng_state(saved_torch)

    @abstractmethod
    def state_dict(self) -> dict:
        """Everything a resumed run needs (networks, optimisers, pools, generators)."""

    @abstractmethod
    def load_state_dict(self, state: dict) -> None:
        """Restore what ``state_dict`` saved."""


def freeze(module) -> None:
    """A trained representation stops learning (eval mode, no gradients): stored latents stay valid."""
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)


class PursuesTheGoal:
    """Acting without planning (RIG, DR-GRL): the TD3 policy (``self.td3``) pursues the goal latent
    for the whole episode."""

    def start_episodes(self, z: np.ndarray, z_goal: np.ndarray, explore: bool) -> None:
        self._goal = np.asarray(z_goal, dtype=np.float32).copy()

    def act(self, z, t, explore, rng):
        action = self.td3.select_action(z, self._goal, rng if explore else None)
        return action, self._goal.copy()


class PursuesSubgoals:
    """Acting with a planner (REPlan, LEAP): at the start of each of the N+1 segments of
    ``self.segment`` steps the policy's goal becomes the first subgoal of a fresh plan
    (``self.subgoal_plan(i, z, remaining)``), the last segment's the goal itself (Algorithm 1).
    With ``advance_on_reach`` a row moves on as soon as it comes within ``NEAR_SHARE`` of the hop's
    length of its subgoal (replanning the rest from there), so t_n is the most a hop may take (the
    paper's "maximum horizon between adjacent subgoals") and the time a reached subgoal leaves over
    goes to the goal; each row keeps its own schedule.

    Over the training episodes it also counts how the plans serve the policy (``plan_metrics``,
    logged each epoch; distances are Euclidean in the planner's latent):
    - ``charts/trivial_plan_share``: plans whose every subgoal lies within ``NEAR_SHARE`` of the
      start-goal distance of the start, or every one as near the goal (the piles a planner makes
      when it games its score);
    - ``charts/subgoals_reached_share``: subgoal segments in which the latent came within
      ``NEAR_SHARE`` of the hop's length (its distance at the segment's start) of the subgoal;
    - ``charts/subgoals_reached_share_<part>`` for each group of latent columns that
      ``subgoal_parts`` names (REPlan: ``robot`` and ``objects``): the same, over that part's
      columns alone, with the same radius, so a missed subgoal says whether the arm or the
      objects missed it.

    Each training segment that ends is passed to ``record_attempts`` (its start latent, its
    target, reached or not): a subgoal's when it is replaced, the goal's own last segment when
    the episode ends (``end_episodes``), with ``final=True``. The goal counts as reached when the
    latent came within ``NEAR_SHARE`` of the segment's starting distance of it over
    ``goal_columns`` (the columns the task's goal is measured on), its last latent included.
    """

    NEAR_SHARE = 0.2
    advance_on_reach = False  # a method sets it from its config (REPlan: planner.advance_on_reach)

    def subgoal_parts(self) -> dict[str, np.ndarray]:
        """Groups of latent columns whose reaching is also counted alone (none by default)."""
        return {}

    def goal_columns(self) -> np.ndarray | None:
        """The latent columns on which the task's goal counts as reached (None: the whole latent)."""
        return None

    def policy_goals(self, targets: np.ndarray, final) -> np.ndarray:
        """What the policy is conditioned on when pursuing ``targets`` (N, D): each row's subgoal, or
        the goal itself where ``final`` (one bool, or one per row); the latents as they are unless a
        method adds columns."""
        return targets

    def act(self, z, t, explore, rng):
        if t == 0:
            self._start_schedule(len(z))
        gap = np.linalg.norm(self._current - z, axis=-1)
        if explore and t > 0:
            self._follow_subgoals(z, gap)
        due = t >= self._due
        if self.advance_on_reach:
            due |= gap <= self.NEAR_SHARE * self._hop  # False where the goal is pursued (hop NaN)
        if due.any():
            if explore and t > 0:
                self._count_segments(due & ~np.isnan(self._hop))
            with self.timer.stage("plan"):
                for i in np.flatnonzero(due):
                    self._next_target(i, z[i], t, explore)
        goals = self.policy_goals(self._current.copy(), np.isnan(self._hop))
        action = self.td3.select_action(z, goals, rng if explore else None)
        return action, goals

    def _start_schedule(self, n: int) -> None:
        self._left = np.full(n, self.n_subgoals)  # subgoals each row has still to pursue
        self._due = np.zeros(n, dtype=np.int64)  # the step at which each row's next target is chosen
        self._hop = np.full(n, np.nan)  # distance to the subgoal when it was set; NaN: the goal
        self._closest = np.full(n, np.inf)
        self._closest_parts = {name: np.full(n, np.inf) for name in self.subgoal_parts()}
        self._segment_start = np.zeros_like(self._current)  # each row's latent when its target was set
        self._goal_hop = np.full(n, np.nan)  # over goal_columns, the distance to the goal when it became the target
        self._closest_goal = np.full(n, np.inf)

    def _next_target(self, i: int, z: np.ndarray, t: int, explore: bool) -> None:
        """Row ``i``'s next target: the first subgoal of a fresh plan for its remaining subgoals, or,
        once none remain, the goal itself, pursued to the episode's end."""
        plan = self.subgoal_plan(i, z, int(self._left[i])) if self._left[i] > 0 else None
        if plan is None:
            self._current[i], self._hop[i], self._due[i] = self._goal[i], np.nan, np.iinfo(np.int64).max
            self._segment_start[i], self._goal_hop[i] = z, np.linalg.norm(self._goal_gaps(z[None], [i])[0])
            self._closest_goal[i] = np.inf
        else:
            self._current[i], self._segment_start[i] = plan[0], z
            self._hop[i], self._due[i] = np.linalg.norm(plan[0] - z), t + self.segment
            self._left[i] -= 1
            if explore:
                self._count_plan(z, plan, self._goal[i])
        self._closest[i] = np.inf
        for closest in self._closest_parts.values():
            closest[i] = np.inf

    def _count_plan(self, z, plan, goal) -> None:
        span = float(np.linalg.norm(goal - z))
        if span <= 0:
            return
        near = self.NEAR_SHARE * span
        piled = (np.linalg.norm(plan - z, axis=-1) <= near).all() or (np.linalg.norm(plan - goal, axis=-1) <= near).all()
        self._plan_counts["plans"] += 1
        self._plan_counts["trivial"] += int(piled)

    def _goal_gaps(self, z, rows) -> np.ndarray:
        """``z`` minus the goal of ``rows``, over ``goal_columns``."""
        columns = self.goal_columns()
        gaps = self._goal[rows] - z
        return gaps if columns is None else gaps[:, columns]

    def _follow_subgoals(self, z, gap) -> None:
        """Track how near each row has come to its subgoal (``gap``: its distance now), and to the
        goal over ``goal_columns``."""
        self._closest = np.minimum(self._closest, gap)
        goal_gap = np.linalg.norm(self._goal_gaps(z, np.arange(len(z))), axis=-1)
        self._closest_goal = np.minimum(self._closest_goal, goal_gap)
        for name, columns in self.subgoal_parts().items():
            part_gap = np.linalg.norm(self._current[:, columns] - z[:, columns], axis=-1)
            self._closest_parts[name] = np.minimum(self._closest_parts[name], part_gap)

    def _count_segments(self, ended: np.ndarray) -> None:
        """Count the subgoal segments of the rows ``ended`` (whose subgoal is being replaced)."""
        radius = self.NEAR_SHARE * self._hop[ended]
        reached = self._closest[ended] <= radius
        self._plan_counts["subgoals"] += int(ended.sum())
        self._plan_counts["reached"] += int(reached.sum())
        self.record_attempts(self._segment_start[ended], self._current[ended], reached)
        for name, closest in self._closest_parts.items():
            self._plan_counts[f"reached_{name}"] += int((closest[ended] <= radius).sum())

    def end_episodes(self, z, explore):
        """A training episode's last segment, the goal's own, is an attempt too (``final=True``)."""
        if not explore or getattr(self, "_hop", None) is None:  # no training episode yet
            return
        self._follow_subgoals(z, np.linalg.norm(self._current - z, axis=-1))
        pursued = np.isnan(self._hop)  # the rows pursuing the goal (every row, once its subgoals are done)
        if pursued.any():
            reached = self._closest_goal[pursued] <= self.NEAR_SHARE * self._goal_hop[pursued]
            self.record_attempts(self._segment_start[pursued], self._goal[pursued], reached, final=True)

    def record_attempts(self, starts: np.ndarray, targets: np.ndarray, reached: np.ndarray,
                        final: bool = False) -> None:
        """Training segments that ended: each one's latent at its start, its target, and whether it
        was reached (a subgoal as ``charts/subgoals_reached_share`` counts it; with ``final`` the
        goal's own segment, over ``goal_columns``). Kept by a method that learns from them
        (REPlan's ``rem.attempt_share``); ignored by default."""

    @functools.cached_property
    def _plan_counts(self) -> dict[str, int]:
        return collections.Counter(dict.fromkeys(("plans", "trivial", "subgoals", "reached"), 0))

    def plan_metrics(self) -> dict[str, float]:
        """The shares since the last call (training episodes only), then start counting again."""
        counts, metrics = self._plan_counts, {}
        if counts["plans"]:
            metrics["charts/trivial_plan_share"] = counts["trivial"] / counts["plans"]
        if counts["subgoals"]:
            metrics["charts/subgoals_reached_share"] = counts["reached"] / counts["subgoals"]
            for name in self.subgoal_parts():
                metrics[f"charts/subgoals_reached_share_{name}"] = counts[f"reached_{name}"] / counts["subgoals"]
        del self._plan_counts  # counting starts again
        return metrics
