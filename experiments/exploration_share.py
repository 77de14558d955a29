"""How often does each exploration scheme move the object, before the policy has learned anything?

Question: HER relabels with achieved goals, so a run learns to move the puck only from episodes
in which the puck moved. With an untrained policy (here: the zero action plus TD3's Gaussian
exploration noise, as TD3's actor outputs near-zero actions before it learns) and each scheme of
random actions (``rlcore/exploration.py``), in what share of episodes does some goal object move
more than 1 cm (``harness.train.moved_object_share``, what every run logs per epoch)?

    .venv/bin/python experiments/exploration_share.py --tasks push pusher_1 --episodes 100

Writes one CSV row per (task, simulator, scheme) to stdout, or to ``--out``.

Measured answer (PyBullet, 50 episodes each, 2026-12-21; results/exploration_share.csv): rarely.
On ``push`` 0 % with no random actions, with epsilon 0.2 (the runs' default then) and with epsilon 0.3,
and 10 % with sticky actions (p 0.06, held 5-14 steps); on ``pusher_1`` 0 %, 4 %, 2 % and 6 %.
"""

from __future__ import annotations

import argparse
import csv
import sys

import numpy as np

import sims
from harness.train import moved_object_share
from rlcore.exploration import PolicyRandomActions

SCHEMES = {  # name: (scheme, p, hold)
    "none": ("epsilon", 0.0, (5, 14)),
    "epsilon 0.2": ("epsilon", 0.2, (5, 14)),
    "epsilon 0.3": ("epsilon", 0.3, (5, 14)),
    "sticky 0.06, hold 5-14": ("sticky", 0.06, (5, 14)),
}


def share(task: str, sim: str, scheme: tuple, episodes: int, noise: float, seed: int) -> float:
    env = sims.make(task, sim=sim, obs_mode="state")
    scene, rng = env.unwrapped.scene, np.random.default_rng(seed)
    achieved = np.zeros((episodes, scene.horizon + 1, env.observation_space["achieved_goal"].shape[0]), np.float32)
    try:
        for e in range(episodes):
            obs, _ = env.reset(seed=seed * 100_000 + e)
            randomise = PolicyRandomActions(scheme[0], scheme[1], 1, rng, scheme[2])
            achieved[e, 0] = obs["achieved_goal"]
            for t in range(scene.horizon):
                action = np.clip(rng.normal(0.0, noise, size=(1, env.action_space.shape[0])), -1, 1).astype(np.float32)
                obs, *_ = env.step(randomise(action)[0])
                achieved[e, t + 1] = obs["achieved_goal"]
    finally:
        env.close()
    return moved_object_share(achieved, scene)["train/moved_object_share"]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["push", "pusher_1"])
    parser.add_argument("--sims", nargs="+", default=["pybullet"])
    parser.add_argument("--episodes", type=int, default=100)
    parser.add_argument("--noise", type=float, default=0.1, help="the policy's Gaussian exploration noise")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    out = open(args.out, "w", newline="") if args.out else sys.stdout
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(["task", "sim", "scheme", "episodes", "noise", "moved_object_share"])
    for task in args.tasks:
        for sim in args.sims:
            for name, scheme in SCHEMES.items():
                writer.writerow([task, sim, name, args.episodes, args.noise,
                                 f"{share(task, sim, scheme, args.episodes, args.noise, args.seed):.3f}"])
                out.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
