"""How much does diagnose's REM held-out accuracy move with nothing changed that should matter?

``replan-bench diagnose`` scores REM (``replan/rem.py``, Eq. 7-8) on the pairs of a few fresh
episodes of the trained policy (``studies.diagnose.rem_scores``, 4 episodes at every budget). This
script reloads a finished REPlan (or ablation) run and measures that score again:

* on diagnose's own episode seeds, as loaded (what ``replan-bench diagnose`` writes);
* after multiplying every weight of the policy's actor by (1 + eps * N(0, 1)), eps 1e-6 by
  default: a float-level change, the size of what another thread count or memory alignment
  does to a matrix product, which the closed loop (policy -> physics -> DRM -> planner) may grow;
* on other episode seeds, as loaded (the sampling spread of 4 episodes).

One JSON line per measurement; nothing in the run folder is written.

    OMP_NUM_THREADS=1 .venv/bin/python benchmarks/rem_heldout_sensitivity.py runs/X --draws 2 --seeds 2

Measured lines are in ``benchmarks/results/rem_heldout_sensitivity/``.
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json

import torch

from harness.train import load_trained, make_envs
from replan.diagnostics import rem_scores
from rlcore.probes import POLICY_EPISODES

DIAGNOSE_POLICY_SEED = 12346  # replan_diagnostics' seed (12345) + 1, as policy_scores gets it


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a finished run folder of a method with a REM")
    parser.add_argument("--eps", type=float, default=1e-6, help="relative size of the actor's weight perturbation")
    parser.add_argument("--draws", type=int, default=2, help="perturbations to draw")
    parser.add_argument("--seeds", type=int, default=2, help="other episode seeds to measure, unperturbed")
    args = parser.parse_args()

    config, scene, method = load_trained(args.run)
    if getattr(method, "rem", None) is None:
        raise SystemExit(f"{args.run}: method {config.method!r} has no REM to score")
    envs = make_envs(dataclasses.replace(config, num_envs=1), scene)
    actor = method.td3.actor
    original = copy.deepcopy(actor.state_dict())

    def measure(label: str, seed: int, **extra) -> None:
        scores, _ = rem_scores(method, envs, config, seed, POLICY_EPISODES)
        print(json.dumps({"run": args.run, "measure": label, "episode_seed": seed, **extra, **scores}), flush=True)

    try:
        measure("as loaded", DIAGNOSE_POLICY_SEED)
        for draw in range(args.draws):
            generator = torch.Generator().manual_seed(draw)
            with torch.no_grad():
                for name, p in actor.named_parameters():
                    p.copy_(original[name] * (1 + args.eps * torch.randn(p.shape, generator=generator)))
            measure("actor perturbed", DIAGNOSE_POLICY_SEED, eps=args.eps, draw=draw)
        actor.load_state_dict(original)
        for k in range(1, args.seeds + 1):
            measure("other episode seed", DIAGNOSE_POLICY_SEED + 1000 * k)
    finally:
        envs.close()


if __name__ == "__main__":
    main()
