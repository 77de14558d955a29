"""At which REM horizon does REPlan's curiosity bonus mark an object pushed somewhere new?

The bonus (Eq. 10) is beta - alpha * max_m R(z, z_m) over the memory's latents, so it can only
mark a state new where REM calls it unreachable from every remembered one. REM's positives lie
within k steps (``replan/rem.py``; the planner's REM: one planning segment, 50 steps on
``pusher_1``); ``curiosity.positive_steps`` gives the bonus a REM of its own with a smaller k. This
script reads a REPlan-on-state run's replay buffer (nothing in the folder is written), and for the
run's own REM and for fresh REMs with each ``--k`` trained the same way (the run's ``REMConfig``,
``--steps`` steps) on its newest ``--train-episodes`` episodes, it:

1. fills a fresh persistent memory (the run's ``CuriosityConfig``) with the states of
   ``--memory-episodes`` episodes from before those, in the order they were collected;
2. scores, against that memory and without adding to it, up to 200 states drawn from the rest of
   the buffer whose object lies more than ``--new-object`` metres from every object position of
   the memory's episodes (``new``), and as many whose object lies within 1 cm of one (``seen``).

Reported per REM: its held-out pair accuracy, the memory's size, and for ``new`` and ``seen`` states
the mean bonus and the share the memory would take in (bonus above the novelty threshold). A REM
that marks new object positions gives ``new`` states a higher bonus than ``seen`` ones.

Measured answer (PyBullet ``pusher_1``, the REPlan-on-state ``long`` run of seed 0 at 308,400 env
steps; ``results/curiosity_resolution_pusher1.csv``): the planner's REM (k = 50) barely tells them
apart (new -0.54, seen -0.59; 7 % of new states would enter the memory); with k = 10 new states get
+0.08 and 75 % would enter, seen ones -0.31 and 7 %; k = 5 tells them apart a little more (+0.15,
-0.34), k = 20 a little less (-0.03, -0.35).

    OMP_NUM_THREADS=1 .venv/bin/python experiments/curiosity_resolution.py RUN --k 20 10 5 --csv OUT.csv
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json

import numpy as np
import torch
from plan_routes import load_replan_on_state  # the script beside this one

from harness.run_folder import RunFolder
from harness.train import stored_latents
from replan.curiosity import EpisodicCuriosity
from replan.rem import REM
from rlcore.true_state import ROBOT_DIMS

FIELDS = ["run", "env_steps", "rem", "k", "rem_heldout_accuracy", "memory_size", "new_states", "new_bonus_mean",
          "new_share_entering", "seen_states", "seen_bonus_mean", "seen_share_entering"]
SCORED = 200  # new and seen states scored per REM
SEEN_RADIUS = 0.01  # metres: an object position this close to a remembered one counts as seen


def object_xy(method, latents: np.ndarray) -> np.ndarray:
    """The first goal object's planar position in metres, from REPlan-on-state latents."""
    return method.true_state.decode(latents, method.latent_scale)[..., ROBOT_DIMS: ROBOT_DIMS + 2]


def nearest_distance(points: np.ndarray, reference: np.ndarray, chunk: int = 256) -> np.ndarray:
    """Each point's distance to its nearest reference point."""
    return np.concatenate([np.linalg.norm(points[i: i + chunk, None] - reference[None], axis=-1).min(axis=1)
                           for i in range(0, len(points), chunk)])


def resolution(run: str, ks: list[int], steps: int, train_episodes: int, memory_episodes: int,
               new_object: float, seed: int) -> list[dict]:
    config, scene, method = load_replan_on_state(run)
    env_steps = RunFolder(run).load_checkpoint()["state"]["env_steps"]
    latents = stored_latents(run, config, scene, method)
    if len(latents) < train_episodes + memory_episodes + 10:
        raise SystemExit(f"{run}: its buffer holds {len(latents)} episodes; it needs more than "
                         f"{train_episodes + memory_episodes} (--train-episodes + --memory-episodes)")
    rng = np.random.default_rng(seed)
    training = latents[-train_episodes:]
    memory_part = latents[-train_episodes - memory_episodes: -train_episodes]
    rest = latents[: -train_episodes - memory_episodes].reshape(-1, method.latent_dim)
    heldout = latents[-train_episodes - memory_episodes - 10: -train_episodes - memory_episodes]
    remembered_xy = np.unique(np.round(object_xy(method, memory_part).reshape(-1, 2), 3), axis=0)
    distance = nearest_distance(object_xy(method, rest), remembered_xy)
    pools = {"new": rest[distance > new_object], "seen": rest[distance <= SEEN_RADIUS]}
    picks = {name: pool[rng.choice(len(pool), min(SCORED, len(pool)), replace=False)] for name, pool in pools.items()}

    torch.manual_seed(seed)
    rems = [("run", method.rem)]
    for k in ks:
        rem = REM(method.latent_dim, scene.horizon, dataclasses.replace(config.rem, positive_steps=k))
        for _ in range(steps):
            rem.train_step(training, rng)
        rems.append((f"k={k}", rem))
    rows = []
    for name, rem in rems:
        memory = EpisodicCuriosity(rem.reachability, method.latent_dim, config.curiosity, seed=seed)
        for z in memory_part.reshape(-1, method.latent_dim):
            memory.bonus(z)
        row = {"run": run, "env_steps": env_steps, "rem": name, "k": rem.k,
               "rem_heldout_accuracy": f"{rem.accuracy(heldout, rng):.3f}", "memory_size": memory.size}
        for kind, states in picks.items():
            if len(states):
                scores = np.array([rem.reachability(np.repeat(z[None], memory.size, 0), memory.memory[: memory.size]).max()
                                   for z in states])
                bonus = config.curiosity.beta - config.curiosity.alpha * scores
                row.update({f"{kind}_bonus_mean": f"{bonus.mean():.3f}",
                            f"{kind}_share_entering": f"{np.mean(bonus > config.curiosity.novelty_threshold):.3f}"})
            row[f"{kind}_states"] = len(states)
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a REPlan-on-state run folder with its checkpoint")
    parser.add_argument("--k", type=int, nargs="+", default=[20, 10, 5], help="positive horizons of the fresh REMs")
    parser.add_argument("--steps", type=int, default=3000, help="training steps of each fresh REM")
    parser.add_argument("--train-episodes", type=int, default=200, help="newest buffer episodes the fresh REMs train on")
    parser.add_argument("--memory-episodes", type=int, default=50, help="episodes before those that fill the memory")
    parser.add_argument("--new-object", type=float, default=0.05,
                        help="metres from every remembered object position for a state to count as new")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--csv", help="also write the rows here (they are printed as JSON lines)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = resolution(args.run, args.k, args.steps, args.train_episodes, args.memory_episodes, args.new_object,
                      args.seed)
    for row in rows:
        print(json.dumps(row))
    if args.csv:
        with open(args.csv, "w", newline="") as out:
            csv.writer(out).writerows([FIELDS, *([row.get(field, "") for field in FIELDS] for row in rows)])


if __name__ == "__main__":
    main()
