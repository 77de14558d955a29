"""How accurate can REM be on a trained policy's pairs? REM on DRM's latents against REM on the true state.

Measured answer (2026-12-19, four ``quick`` runs of seed 0 whose DRM found the puck;
``results/rem_ceiling.csv``, the table in ``docs/results.md``, "How accurate REM can be"): DRM's
latent loses nothing REM needs (a fresh REM on it scores within 0.021 of one on the true state, on
every run), and on ``pusher_1`` such a REM reaches the 0.85 target (0.86) where the runs' own REMs
score 0.76-0.78: their data (the last 50 buffer episodes, the policies of 25 epochs) holds them back,
not their training. On ``push`` (k = 16) even the true state gives only 0.67-0.76: with these
policies the time-based labels themselves cap every REM well below 0.85.

``replan-bench diagnose`` scores REM (``replan/rem.py``, Eq. 7-9) by its pair accuracy on fresh
episodes of the trained policy (the issue's target: >= 0.85). The labels come from time alone:
positive within k steps of one trajectory, negative beyond 2k. When the policy wanders back to
where it was, or leaves the puck where it lies, a negative pair can be two nearly equal states, and
no classifier of states can tell it from a positive. This script asks how much of REM's shortfall
is that, and how much is REM or DRM's latents. It reloads a finished run and rolls its policy out
as in training (exploration noise and random actions) on fresh seeds, recording each step's DRM
latent (REM's input) and the simulator's true state (end-effector xyz and each object's planar
xy, what REM's input stands for; ground truth, for this measurement only), then, on the same
episodes and pairs:

* ``run``: the run's own trained REM;
* ``window``: a fresh REM trained the same way on the episodes the run's REM last trained on
  (the newest ``REM_EPISODES`` of its replay buffer, from the policies of its last epochs; or the
  newest ``--window``): tells the run's incremental training apart from its data;
* ``latent``: a fresh REM (the run's ``REMConfig``, k and step count) trained on the DRM latents;
* ``state``: the same REM trained on the true state (standardised): what the labels allow a
  classifier that sees exactly the physical state;
* ``state_distance_threshold``: "reachable when the two true states are at most t metres apart
  (L1)", t fitted on the training episodes' pairs (one parameter: it cannot overfit);

each scored on held-out episodes and on pairs of the episodes it trained on (the run's REM: the
newest ones of its buffer), to tell under- from overfitting. One JSON line per REM; nothing in
the run folder is written.

    OMP_NUM_THREADS=1 .venv/bin/python experiments/rem_ceiling.py runs/X --episodes 64 --held-out 16
    OMP_NUM_THREADS=1 .venv/bin/python experiments/rem_ceiling.py runs/X --episodes 64 --held-out 16 --window 200
    OMP_NUM_THREADS=1 .venv/bin/python experiments/rem_ceiling.py runs/X --episodes 256 --held-out 16

``runs/X`` must be a finished run folder with its ``checkpoint.pt`` (not kept in git).
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
import torch

from harness.train import load_trained, make_envs, stored_latents
from replan.agent import REM_EPISODES
from replan.rem import REM, sample_pairs
from rlcore.probes import policy_rollouts

EPISODE_SEED_BASE = 70_000  # away from training, evaluation and diagnose's seeds


class TrueStateRecorder:
    """A one-environment vector env that keeps the end effector's xyz and every movable object's
    planar xy after each reset and step (everything else is the wrapped env's)."""

    def __init__(self, envs):
        self.vector = envs
        self.goal_env = envs.envs[0].unwrapped
        self.states: list[np.ndarray] = []

    def __getattr__(self, name):
        return getattr(self.vector, name)

    def _record(self):
        env = self.goal_env
        parts = [env.ee_position()] + [env.object_position(o.name)[:2] for o in env.scene.movable_objects]
        self.states.append(np.concatenate(parts).astype(np.float32))

    def reset(self, **kwargs):
        result = self.vector.reset(**kwargs)
        self._record()
        return result

    def step(self, actions):
        result = self.vector.step(actions)
        self._record()
        return result


def rollouts(method, envs: TrueStateRecorder, config, episodes: int, seed: int):
    """(latents, true states) of ``episodes`` fresh episodes of the policy acting as in training
    (``studies.diagnose.policy_rollouts``, as diagnose's exploring REM score draws them)."""
    episodes_run, _ = policy_rollouts(method, envs, seed, episodes, explore=True, random_action_p=config.random_action_p)
    latents = np.concatenate([ep.latents for ep in episodes_run])
    states = np.stack(envs.states).reshape(episodes, latents.shape[1], -1)  # reset + every step, episode by episode
    return latents.astype(np.float32), states.astype(np.float32)


def last_rem_episodes(run: str, method, config, scene, n: int) -> np.ndarray:
    """The newest ``n`` latent trajectories of the run's checkpointed replay buffer."""
    return stored_latents(run, config, scene, method)[-n:]


def fresh_rem(dim: int, horizon: int, rem_config, k: int, train: np.ndarray, steps: int, seed: int) -> REM:
    """A new REM with the run's config and its k, trained ``steps`` steps on ``train``."""
    torch.manual_seed(seed)
    rem = REM(dim, horizon, dataclasses.replace(rem_config, positive_steps=k))
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        rem.train_step(train, rng)
    return rem


def scores(rem: REM, train: np.ndarray, held_out: np.ndarray, seed: int) -> dict:
    held = rem.pair_scores(held_out, np.random.default_rng(seed), n=4096)
    return {"accuracy_held_out": round(held["accuracy"], 3), "positive_rate_held_out": round(held["positive_rate"], 3),
            "accuracy_training_pairs": round(rem.accuracy(train, np.random.default_rng(seed), n=4096), 3)}


def distance_threshold_scores(train: np.ndarray, held_out: np.ndarray, k: int, negative_factor: float, seed: int) -> dict:
    """The one-parameter classifier "reachable when the L1 distance between the two true states (in
    metres) is at most t", t fitted on the training episodes' pairs: it cannot overfit."""
    zi, zj, y = sample_pairs(train, 8192, k, negative_factor, np.random.default_rng(seed))
    distance = np.abs(zi - zj).sum(-1)
    thresholds = np.unique(np.quantile(distance, np.linspace(0, 1, 401)))
    accuracy = [float(((distance <= t) == (y > 0.5)).mean()) for t in thresholds]
    best = int(np.argmax(accuracy))
    zi, zj, y = sample_pairs(held_out, 4096, k, negative_factor, np.random.default_rng(seed + 1))
    reachable = np.abs(zi - zj).sum(-1) <= thresholds[best]
    return {"threshold_m": round(float(thresholds[best]), 4),
            "accuracy_held_out": round(float((reachable == (y > 0.5)).mean()), 3),
            "positive_rate_held_out": round(float(reachable.mean()), 3),
            "accuracy_training_pairs": round(accuracy[best], 3)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a finished run folder of a method with a REM")
    parser.add_argument("--episodes", type=int, default=64, help="training episodes for the fresh REMs")
    parser.add_argument("--held-out", type=int, default=16, help="held-out episodes all REMs are scored on")
    parser.add_argument("--steps", type=int, default=None,
                        help="fresh REMs' training steps (default: the run's, epochs x rem_steps_per_epoch)")
    parser.add_argument("--window", type=int, default=REM_EPISODES,
                        help="newest buffer episodes the 'window' REM trains on (default: the run's REM's, %(default)s)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)
    config, scene, method = load_trained(args.run)
    if getattr(method, "rem", None) is None:
        raise SystemExit(f"{args.run}: method {config.method!r} has no REM to score")
    envs = make_envs(dataclasses.replace(config, num_envs=1), scene)
    try:
        n = args.episodes + args.held_out
        latents, states = rollouts(method, TrueStateRecorder(envs), config, n, EPISODE_SEED_BASE + 1000 * args.seed)
    finally:
        envs.close()
    steps = args.steps or config.budget.epochs * config.budget.rem_steps_per_epoch
    split = args.episodes
    moved = np.linalg.norm(states[:, -1, 3:5] - states[:, 0, 3:5], axis=-1)  # the first object's planar travel
    flat = states[:split].reshape(-1, states.shape[-1])
    standardised = (states - flat.mean(0)) / np.maximum(flat.std(0), 1e-6)
    window = last_rem_episodes(args.run, method, config, scene, args.window)
    last_trained_on = last_rem_episodes(args.run, method, config, scene, REM_EPISODES)  # the run's REM's last data
    common = {"run": args.run, "episodes": args.episodes, "held_out": args.held_out, "window": len(window), "k": method.rem.k,
              "steps": steps, "seed": args.seed, "object_moved_m_mean": round(float(moved.mean()), 4),
              "episodes_object_moved_over_1cm": int((moved > 0.01).sum())}
    rems = {"run": method.rem,
            "window": fresh_rem(latents.shape[-1], scene.horizon, config.rem, method.rem.k, window, steps, args.seed),
            "latent": fresh_rem(latents.shape[-1], scene.horizon, config.rem, method.rem.k, latents[:split], steps, args.seed),
            "state": fresh_rem(states.shape[-1], scene.horizon, config.rem, method.rem.k, standardised[:split], steps, args.seed)}
    trained_on = {"run": last_trained_on, "window": window, "latent": latents[:split], "state": standardised[:split]}
    held_out = {name: latents[split:] for name in ("run", "window", "latent")} | {"state": standardised[split:]}
    for name, rem in rems.items():
        print(json.dumps({**common, "rem": name, **scores(rem, trained_on[name], held_out[name], args.seed)}), flush=True)
    threshold = distance_threshold_scores(states[:split], states[split:], method.rem.k, config.rem.negative_factor,
                                          args.seed)
    print(json.dumps({**common, "rem": "state_distance_threshold", **threshold}), flush=True)


if __name__ == "__main__":
    main()
