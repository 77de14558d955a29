"""Does REPlan's curiosity bonus mark new states? The per-episode memory against the persistent one.

Question (issue 37): REPlan's curiosity module (``replan/curiosity.py``, Eq. 10-11) keeps an
episodic memory of latents; should it be cleared at every episode (episodic curiosity, Savinov et
al. 2019; the default) or persist across episodes with random replacement when full (the paper's
"states visited by the agent in previous episodes")? This script reloads a finished REPlan run,
rolls its policy out as in training (exploration noise and random actions) on fresh seeds, and
replays the same latent sequence through a fresh memory of each kind, with the run's own REM and
curiosity settings. The bonus depends only on the latents and the memory, so both memories score
exactly the states the policy visited.

Measured answer (2026-12-23, ``results/curiosity_signal.csv``, docs/results.md "What the curiosity
bonus marks"; PyBullet ``push`` from the true state, seed 0, 40 episodes): neither memory marks new
puck positions. In REPlan's ``quick`` run (3 subgoals, k = 25) the per-episode memory holds 2
latents on average and 3 % of the steps are new; its bonus falls as the puck's position gets newer
(Spearman -0.12). The persistent one holds 12 latents after 40 episodes, 0.4 % of the steps are
new, and its bonus rises slightly with the puck's novelty (+0.08). REM tells states apart (mean R
0.25 over random pairs), but almost every visited state is reachable from one already remembered,
so the bonus sits near beta - alpha = -0.6 in both. In the run without subgoals (k = 49, the cap
for a 100-step episode) REM calls nearly every pair reachable (mean R 0.95), so its bonus is a
constant. The default became the persistent memory, the paper's description.

For each memory it reports:

* ``bonus_mean`` and ``novel_share``: the mean bonus and the share of steps whose bonus is above
  the novelty threshold (the latent enters the memory);
* ``memory_mean_size``: how full the memory is, on average over the steps;
* ``reachability_random_pairs``: REM's mean R over random pairs of the visited states (the same
  for both memories): a bonus can mark a state new only where R falls below (beta -
  threshold) / alpha, 0.25 at the defaults;
* ``bonus_spearman_puck_novelty``: the rank correlation between a step's bonus and how new the
  puck's position is, measured on the true positions (ground truth, for this measurement only) as
  the distance from the puck to the nearest puck position of every earlier episode (what
  "novel" means to an agent that must learn to move the puck); and the same over the steps on
  which the puck is more than ``--new-puck`` metres from all earlier ones
  (``bonus_mean_new_puck``) and the rest (``bonus_mean_seen_puck``).

One JSON line per memory; nothing in the run folder is written.

    OMP_NUM_THREADS=1 .venv/bin/python experiments/curiosity_signal.py runs/X --episodes 40

``runs/X`` must be a finished REPlan run folder (images or state) with its ``checkpoint.pt``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import numpy as np
from scipy.stats import spearmanr

from harness.train import load_trained, make_envs
from replan.curiosity import EpisodicCuriosity
from rlcore.probes import policy_rollouts

EPISODE_SEED_BASE = 80_000  # away from training, evaluation, diagnose's and rem_ceiling's seeds


def replay(latents: np.ndarray, reachability, config, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Each step's bonus and the memory's size before it, for episodes of latents (E, T+1, D) fed
    in order to one memory (``config.reset_each_episode`` says whether it is cleared between them);
    the first latent of an episode is its reset state, which earns no bonus (as in training)."""
    memory = EpisodicCuriosity(reachability, latents.shape[-1], config, seed=seed)
    bonus, size = np.zeros(latents[:, 1:].shape[:2]), np.zeros(latents[:, 1:].shape[:2])
    for e, episode in enumerate(latents):
        memory.reset()
        for t, z in enumerate(episode[1:]):
            size[e, t] = memory.size
            bonus[e, t] = memory.bonus(z)
    return bonus, size


def puck_novelty(puck: np.ndarray) -> np.ndarray:
    """For each step (E, T), the distance from the puck to its nearest position in every earlier
    episode (inf in the first episode)."""
    episodes = len(puck)
    novelty = np.full(puck[:, 1:, 0].shape, np.inf)
    for e in range(1, episodes):
        earlier = puck[:e].reshape(-1, puck.shape[-1])
        gaps = np.linalg.norm(puck[e, 1:, None, :] - earlier[None], axis=-1)
        novelty[e] = gaps.min(axis=1)
    return novelty


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a finished REPlan run folder")
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--new-puck", type=float, default=0.02, help="metres from every earlier puck position")
    args = parser.parse_args()
    config, scene, method = load_trained(args.run)
    envs = make_envs(dataclasses.replace(config, num_envs=1), scene)
    rollouts, _ = policy_rollouts(method, envs, EPISODE_SEED_BASE, args.episodes, explore=True,
                                  random_action_p=config.random_action_p,
                                  random_action_scheme=config.random_action_scheme,
                                  random_action_hold=config.random_action_hold)
    envs.close()
    latents = np.concatenate([r.latents for r in rollouts])  # E, T+1, D
    puck = np.concatenate([r.achieved for r in rollouts])[..., :2]  # E, T+1, 2: the first object's planar position
    novelty = puck_novelty(puck)[1:].ravel()  # from the second episode on: the first has nothing earlier
    flat = latents.reshape(-1, latents.shape[-1])
    pairs = np.random.default_rng(config.seed).integers(0, len(flat), size=(2, 4096))
    random_pairs = float(np.mean(method.rem.reachability(flat[pairs[0]], flat[pairs[1]])))
    for persistent in (False, True):
        curiosity = dataclasses.replace(config.curiosity, reset_each_episode=not persistent)
        bonus, size = replay(latents, method.rem.reachability, curiosity, seed=config.seed)
        later = bonus[1:].ravel()
        new = novelty > args.new_puck
        print(json.dumps({
            "run": args.run, "memory": "persistent" if persistent else "per-episode",
            "capacity": curiosity.capacity, "episodes": args.episodes,
            "bonus_mean": round(float(bonus.mean()), 4),
            "novel_share": round(float((bonus > curiosity.novelty_threshold).mean()), 4),
            "memory_mean_size": round(float(size.mean()), 1),
            "reachability_random_pairs": round(random_pairs, 3),
            "bonus_spearman_puck_novelty": round(float(spearmanr(later, novelty).statistic), 3),
            "new_puck_share": round(float(new.mean()), 4),
            "bonus_mean_new_puck": round(float(later[new].mean()), 4) if new.any() else None,
            "bonus_mean_seen_puck": round(float(later[~new].mean()), 4) if (~new).any() else None,
        }), flush=True)


if __name__ == "__main__":
    main()
