"""Ours against Stable-Baselines3: flat TD3 + HER from the true state on the same env, budget and
goals, in one command, with the recipe's settings where SB3 has them.

    .venv/bin/pip install -e ".[bench]"            # SB3 is a benchmark-only dependency
    .venv/bin/python benchmarks/sb3_td3_her.py --root /tmp/runs/sb3_vs_ours --task push --sim pybullet --seeds 0
    .venv/bin/python benchmarks/sb3_td3_her.py --root /tmp/runs/sb3_vs_ours --table-only

- **ours**: ``replan-bench train --method td3-her --budget quick`` (``harness.train.train``) into
  ``ROOT/<task>-<sim>/ours-s<seed>``, the run folder every other result reads.
- **SB3**: ``stable_baselines3.TD3`` with ``HerReplayBuffer`` (``future``, k = 4) on
  ``sims.make(task, sim, obs_mode="state")``, with the fields of ``TD3Config`` (the recipe) that
  SB3 has: the MLP widths, one learning rate (actor and critic share 1e-3), tau per update,
  gamma, batch 256, target noise 0.2 clipped at 0.5, policy delay 2, Gaussian action noise of the
  recipe's std; ``learning_starts`` the budget's random warm-up steps; 0.4 gradient steps per env
  step, given as ``updates_per_env_step x horizon`` steps after each episode (ours trains after
  every two episodes); observations normalised by SB3's ``VecNormalize`` (clipped to +-5), its
  counterpart of our running normaliser. SB3's TD3 has no action L2 penalty, no TD-target
  clipping and no held random actions: those stay ours, so the comparison is our recipe against
  the most of it SB3 can express. Into ``ROOT/<task>-<sim>/sb3-s<seed>``, checkpointed (model,
  replay buffer, normaliser, curve) at every evaluation, so an interrupted run resumes there.
- Both are evaluated on the runs' goal set of the seed (``harness.train.evaluation_seeds``, the
  budget's 30 goals), deterministically, every ``eval_every_env_steps``.

The table (``results/td3_her_vs_sb3.md`` and ``.csv``): per method and seed, success at each
evaluation so far, the best, and the env steps at which it first reached 50 %.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import yaml

import sims
from harness.config import build_config, load_overrides
from harness.run_folder import RunFolder
from harness.train import evaluation_seeds
from rlcore.atomic import write_text
from studies.tables import csv_table, markdown_table

REPO = Path(__file__).resolve().parents[1]
N_SAMPLED_GOAL = 4  # HER future, k = 4: ours future_p = 0.8
CROSSING = 0.5
CURVE = "curve.json"


def run_ours(folder: Path, task: str, sim: str, seed: int, overrides: Path | None) -> None:
    command = [sys.executable, "-m", "cli.main", "train", "--task", task, "--sim", sim, "--method", "td3-her",
               "--budget", "quick", "--seed", str(seed), "--out", str(folder), "--no-progress"]
    if overrides is not None:
        command += ["--config", str(overrides)]
    if (folder / "config.yaml").is_file():
        command.append("--resume")
    subprocess.run(command, cwd=REPO, check=True)


def run_sb3(folder: Path, task: str, sim: str, seed: int, overrides: Path | None) -> None:
    from stable_baselines3 import TD3 as SB3TD3
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    config = build_config("td3-her", task, sim, seed, "quick", overrides=load_overrides(overrides) if overrides else None)
    budget, td3 = config.budget, config.td3
    env = sims.make(task, sim=sim, obs_mode="state")
    horizon = env.unwrapped.scene.horizon
    eval_env = sims.make(task, sim=sim, obs_mode="state")
    folder.mkdir(parents=True, exist_ok=True)
    model_path, buffer_path, norm_path = folder / "model.zip", folder / "replay_buffer.pkl", folder / "vecnormalize.pkl"
    curve = json.loads((folder / CURVE).read_text()) if (folder / CURVE).is_file() else []
    vec_env = DummyVecEnv([lambda: env])
    action_dim = env.action_space.shape[0]
    if model_path.is_file():
        vec_env = VecNormalize.load(str(norm_path), vec_env)
        model = SB3TD3.load(str(model_path), env=vec_env, device="cpu")
        model.load_replay_buffer(str(buffer_path))
    else:
        vec_env = VecNormalize(vec_env, norm_obs=True, norm_reward=False, clip_obs=5.0, gamma=td3.gamma)
        model = SB3TD3(
            "MultiInputPolicy", vec_env, learning_rate=td3.lr_actor, buffer_size=budget.env_steps + horizon,
            learning_starts=budget.random_env_steps, batch_size=budget.batch_size, tau=td3.tau, gamma=td3.gamma,
            train_freq=(1, "episode"), gradient_steps=round(budget.updates_per_env_step * horizon),
            action_noise=NormalActionNoise(np.zeros(action_dim), td3.exploration_noise * np.ones(action_dim)),
            replay_buffer_class=HerReplayBuffer,
            replay_buffer_kwargs={"n_sampled_goal": N_SAMPLED_GOAL, "goal_selection_strategy": "future"},
            policy_delay=td3.policy_delay, target_policy_noise=td3.policy_noise, target_noise_clip=td3.noise_clip,
            policy_kwargs={"net_arch": list(td3.hidden)}, seed=seed, device="cpu", verbose=0)
    goals = evaluation_seeds(seed, budget.eval_goals)

    def evaluate() -> tuple[float, float]:
        successes, distances = [], []
        for goal_seed in goals:
            obs, info = eval_env.reset(seed=goal_seed)
            for _ in range(horizon):
                action = model.predict(vec_env.normalize_obs(obs), deterministic=True)[0]
                obs, _, _, _, info = eval_env.step(action)
            successes.append(bool(info["is_success"]))
            distances.append(float(info["object_goal_distance"]))
        return float(np.mean(successes)), float(np.mean(distances))

    class EvaluateAndCheckpoint(BaseCallback):
        def _on_step(self) -> bool:
            steps = self.model.num_timesteps
            if steps % budget.eval_every_env_steps == 0 or steps == budget.env_steps:
                success, distance = evaluate()
                curve.append({"env_steps": steps, "success": success, "final_distance": distance})
                self.model.save(str(model_path))
                self.model.save_replay_buffer(str(buffer_path))
                vec_env.save(str(norm_path))
                write_text(folder / CURVE, json.dumps(curve, indent=1) + "\n")
            return True

    remaining = budget.env_steps - (curve[-1]["env_steps"] if curve else 0)
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=EvaluateAndCheckpoint(), reset_num_timesteps=not curve)
    env.close()
    eval_env.close()


def seed_curve(folder: Path) -> dict | None:
    """(env steps, success) at each evaluation of an ours or an SB3 folder so far."""
    if (folder / CURVE).is_file():
        points = [(p["env_steps"], p["success"]) for p in json.loads((folder / CURVE).read_text())]
    else:
        points = [(r["env_steps"], r["eval/success_rate"]) for r in RunFolder(folder).metrics() if "eval/success_rate" in r]
    return {"steps": np.array([p[0] for p in points]), "success": np.array([p[1] for p in points])} if points else None


def write_table(root: Path, command: str) -> str:
    header = ["task, sim", "method", "seed", "success at each evaluation", "best", f"env steps to {CROSSING:.0%}"]
    rows = []
    for group in sorted(p for p in root.iterdir() if p.is_dir()):
        for run in sorted(p for p in group.iterdir() if p.is_dir()):
            curve = seed_curve(run)
            if curve is None:
                continue
            method, seed = run.name.rsplit("-s", 1)
            crossed = curve["success"] >= CROSSING
            rows.append([group.name, method, seed, " ".join(f"{s:.0%}" for s in curve["success"]),
                         f"{curve['success'].max():.0%}",
                         f"{int(curve['steps'][np.argmax(crossed)]):,}" if crossed.any() else "-"])
    md = f"Generated by `{command}` from the run folders.\n\n{markdown_table(header, rows)}\n"
    write_text(REPO / "results" / "td3_her_vs_sb3.md", md)
    write_text(REPO / "results" / "td3_her_vs_sb3.csv", csv_table(header, rows))
    return md


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", required=True, help="where the runs go (outside the work tree)")
    parser.add_argument("--task", default="push")
    parser.add_argument("--sim", default="pybullet")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--methods", nargs="+", default=["ours", "sb3"], choices=["ours", "sb3"])
    parser.add_argument("--env-steps", type=int, default=None,
                        help="fewer env steps than quick's 200,000 (an evaluation every tenth of them), for a check")
    parser.add_argument("--table-only", action="store_true", help="write the table from the runs so far")
    args = parser.parse_args(argv)
    root = Path(args.root)
    group = root / f"{args.task}-{args.sim}" if args.env_steps is None else \
        root / f"{args.task}-{args.sim}-{args.env_steps}steps"
    overrides = None
    if args.env_steps is not None:
        overrides = group / "overrides.yaml"
        group.mkdir(parents=True, exist_ok=True)
        write_text(overrides, yaml.safe_dump({"budget": {"env_steps": args.env_steps,
                                                         "eval_every_env_steps": max(1, args.env_steps // 10)}}))
    if not args.table_only:
        for seed in args.seeds:
            for method in args.methods:
                (run_ours if method == "ours" else run_sb3)(group / f"{method}-s{seed}", args.task, args.sim, seed,
                                                             overrides)
    print(write_table(root, "python benchmarks/sb3_td3_her.py --root ROOT --table-only"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
