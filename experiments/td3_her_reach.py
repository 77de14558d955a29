"""TD3 + HER from the true state (``obs_mode="state"``): our implementation against Stable-Baselines3's.

Questions and measured answers (``results/td3_her_state.csv``, one row per run and seed, its
command in the ``command`` column; ``docs/results.md``, "TD3 + HER from the true state"):

* Is our TD3 + HER (``rlcore.td3``, ``rlcore.her``) sound? On PyBullet ``reach`` (3 seeds x 80
  episodes, 4,000 env steps) its final success is 0.98 +- 0.02 against SB3 2.9.2's 0.92 +- 0.06,
  at or above SB3 at every evaluation (2026-12-13):

      .venv/bin/pip install -e ".[bench]"           # SB3 is a benchmark-only dependency
      .venv/bin/python experiments/td3_her_reach.py  # 3 seeds x 80 episodes per method, ~8 min on 1 core

* How far does the ``quick`` budget get with the true state and the true sparse reward, an upper
  bound for the image methods? Not to a goal: 0 % at the end on ``push`` and ``pusher_1`` (PyBullet,
  ours and SB3, seed 0; ours on seeds 1 and 2 of ``push`` too); with the runs' random actions
  (``--random-action-p 0.2``) 1 of the 10 ``push`` goals on one seed of three. Ten times the
  episodes on ``push`` (300,000 env steps) reach 1 of 10 goals at 12 (ours) and 14 (SB3) of 61
  evaluations and none at the last; with the random actions too, up to 3 of 10, 1 at the last
  (2026-12-16 to 2026-12-20):

      .venv/bin/python experiments/td3_her_reach.py --task pusher_1 --quick-budget --methods ours --seeds 0
      .venv/bin/python experiments/td3_her_reach.py --task push --quick-budget --episodes 3000 --methods sb3 --seeds 0

With ``--task`` (and ``--sim``) the same trainer runs on another task from ground-truth state: an
upper bound for the image-based methods, which see only pixels. ``--quick-budget`` then gives it
the ``quick`` budget's reinforcement-learning part (read from ``harness.config.BUDGETS``: 150
epochs of 2 episodes, the first 3 epochs random, 200 gradient steps per epoch, i.e. 100 per
episode, an evaluation every 25 epochs) and its 10 evaluation goals of seed 0 (reset with
``harness.train.evaluation_seeds(0, 10)``, as ``harness.train.evaluate`` does), so its numbers sit
beside the image runs' (``results/runs_compare_quick.csv``); ``--episodes`` and
``--updates-per-episode`` given with it replace just that number (the 10x-episodes and 4x-updates
runs). Unlike those runs it gets the task's sparse reward from the
true object positions, no exploration or representation stage, and HER's ``future`` goals only
(k = 4, as below; the runs' generated goals are latents); after the warm-up ours acts with
N(0, 0.1) noise alone unless ``--random-action-p`` gives it the runs' epsilon-random actions
(``RunConfig.random_action_p``, 0.2 there; SB3's TD3 has no such option, so it is ours only).

Both methods train, one after the other in one run, on the same env (PyBullet ``reach``, 50-step
episodes that truncate, never terminate) with the same budget and the same hyperparameters where
SB3 has them (REFERENCES.md, "TD3 + HER"):

- the same number of env steps (``--episodes`` x horizon), the first ``--warmup-episodes`` with
  uniform random actions and no updates, then one gradient step per env step (ours does an
  episode's worth after each episode, as its buffer stores whole episodes; SB3 one per step);
- 256-256 MLPs, Adam 3e-4, batch 256, tau 0.005, gamma 0.99, target noise 0.2 clipped at 0.5,
  policy delay 2, exploration N(0, 0.1); time-limit ends bootstrap in both;
- HER ``future`` with k = 4 (SB3 ``n_sampled_goal=4``; ours ``future_p = 1 - 1/(1+k) = 0.8``);
- input normalisation: ours normalises observations and goals by running statistics (its design);
  SB3's TD3 has none of its own, so by default it gets SB3's own ``VecNormalize`` on observations
  (rewards untouched; HER relabels on the raw goals and normalises afterwards), which is what SB3's
  zoo does for goal-conditioned tasks. ``--sb3-normalize none`` runs it raw.

Every ``--eval-every`` episodes (and before training) the deterministic policy runs the same fixed,
seeded evaluation episodes (episode seeds ``EVAL_SEED_BASE + i``, identical for every method and
seed); success is ``info["is_success"]`` at the end of the episode. Writes ``results.json``
(curves per method and seed, final success, wall-clock, versions; rewritten atomically after
every run, so an interrupted run keeps what finished) and ``learning_curve.png`` (mean and
min-max band over seeds, x = env steps) into ``--out`` (default ``runs/td3_her_reach``, or
``runs/td3_her_<task>_<sim>_state``: ``runs/`` is not kept in git; ``experiments/collect.py td3-her``
puts a folder's numbers into ``results/td3_her_state.csv``).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")  # before torch is imported: 1 core is shared here

import argparse
import json
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

import sims
from harness.config import BUDGETS, RunConfig
from harness.train import evaluation_seeds
from rlcore.atomic import atomic_path, write_text
from rlcore.her import HERConfig, HERReplayBuffer
from rlcore.td3 import TD3, TD3Config

EVAL_SEED_BASE = 1_000_000  # evaluation episode seeds; training resets draw from the env's own rng
HIDDEN = (256, 256)
LEARNING_RATE = 3e-4
BATCH_SIZE = 256
EXPLORATION_NOISE = 0.1
N_SAMPLED_GOAL = 4
METHODS = ("ours", "sb3")


def make_env(args):
    return sims.make(args.task, sim=args.sim, obs_mode="state")


def evaluate(policy, eval_env, eval_seeds) -> tuple[float, float]:
    """Success rate and mean final object-goal distance (m) of ``policy(obs_dict) -> action`` over the
    fixed evaluation episodes: ``("episode_seed", seeds)`` picks episodes by their own seeds,
    ``("reset_seed", seeds)`` resets with ``seed=`` as ``harness.train.evaluate`` does."""
    kind, seeds = eval_seeds
    successes, distances = [], []
    for seed in seeds:
        if kind == "reset_seed":
            obs, info = eval_env.reset(seed=int(seed))
        else:
            obs, info = eval_env.reset(options={"episode_seed": int(seed)})
        terminated = truncated = False
        while not (terminated or truncated):
            obs, _, terminated, truncated, info = eval_env.step(policy(obs))
        successes.append(bool(info["is_success"]))
        distances.append(float(info["object_goal_distance"]))
    return float(np.mean(successes)), float(np.mean(distances))


# -- ours ---------------------------------------------------------------------------------------
def train_ours(seed: int, args, eval_seeds, progress: tqdm) -> dict:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    env, eval_env = make_env(args), make_env(args)
    horizon = env.unwrapped.scene.horizon
    space = env.observation_space
    obs_dim, goal_dim = space["observation"].shape[0], space["desired_goal"].shape[0]
    action_dim = env.action_space.shape[0]
    agent = TD3(obs_dim, goal_dim, action_dim, TD3Config(
        hidden=HIDDEN, lr_actor=LEARNING_RATE, lr_critic=LEARNING_RATE, exploration_noise=EXPLORATION_NOISE))
    buffer = HERReplayBuffer(horizon, obs_dim, goal_dim, action_dim, HERConfig(
        capacity_episodes=max(args.episodes, 1), future_p=1.0 - 1.0 / (1 + N_SAMPLED_GOAL)))
    compute_reward = env.unwrapped.compute_reward

    def reward_fn(achieved, goal):
        return compute_reward(achieved, goal, None)

    def policy(obs):
        return agent.select_action(obs["observation"], obs["desired_goal"])

    curve, train_seconds, eval_seconds = [], 0.0, 0.0

    def record(episodes_done: int):
        nonlocal eval_seconds
        t0 = time.perf_counter()
        success, distance = evaluate(policy, eval_env, eval_seeds)
        eval_seconds += time.perf_counter() - t0
        curve.append({"episodes": episodes_done, "env_steps": episodes_done * horizon, "success": success,
                      "final_distance": distance})
        progress.set_postfix(method="ours", seed=seed, success=f"{success:.2f}")

    record(0)
    obs, _ = env.reset(seed=seed)
    for episode in range(args.episodes):
        t0 = time.perf_counter()
        if episode > 0:
            obs, _ = env.reset()
        ep_obs = np.zeros((horizon + 1, obs_dim), np.float32)
        ep_achieved = np.zeros((horizon + 1, goal_dim), np.float32)
        ep_goal = np.zeros((horizon, goal_dim), np.float32)
        ep_action = np.zeros((horizon, action_dim), np.float32)
        ep_obs[0], ep_achieved[0] = obs["observation"], obs["achieved_goal"]
        for t in range(horizon):
            if episode < args.warmup_episodes:
                action = rng.uniform(-1.0, 1.0, size=action_dim).astype(np.float32)
            else:
                action = agent.select_action(obs["observation"], obs["desired_goal"], rng)
                if args.random_action_p > 0 and rng.random() < args.random_action_p:  # as harness.train does
                    action = rng.uniform(-1.0, 1.0, size=action_dim).astype(np.float32)
            ep_goal[t], ep_action[t] = obs["desired_goal"], action
            obs, _, terminated, truncated, _ = env.step(action)
            ep_obs[t + 1], ep_achieved[t + 1] = obs["observation"], obs["achieved_goal"]
            if terminated or (truncated and t != horizon - 1):
                raise RuntimeError(f"{args.task} ended at step {t + 1}, not at its horizon {horizon}")
        buffer.add_episode(ep_obs, ep_achieved, ep_goal, ep_action)
        if episode >= args.warmup_episodes:
            for _ in range(args.updates_per_episode or horizon):
                agent.train(buffer.sample(BATCH_SIZE, reward_fn, rng))
        train_seconds += time.perf_counter() - t0
        progress.update(horizon)
        if (episode + 1) % args.eval_every == 0 or episode + 1 == args.episodes:
            record(episode + 1)
    env.close()
    eval_env.close()
    return {"curve": curve, "train_seconds": train_seconds, "eval_seconds": eval_seconds,
            "gradient_steps": agent.total_updates}


# -- Stable-Baselines3 --------------------------------------------------------------------------
def train_sb3(seed: int, args, eval_seeds, progress: tqdm) -> dict:
    from stable_baselines3 import TD3 as SB3TD3
    from stable_baselines3 import HerReplayBuffer
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.noise import NormalActionNoise
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    # ReplanGoalEnv is already what SB3 needs: a Dict(observation, achieved_goal, desired_goal) of
    # float32 Boxes, a vectorised compute_reward(achieved, desired, infos) that ignores infos, and
    # truncation at the horizon (DummyVecEnv turns it into TimeLimit.truncated, so HER bootstraps).
    train_env = make_env(args)
    horizon = train_env.unwrapped.scene.horizon
    vec_env = DummyVecEnv([lambda: Monitor(train_env)])
    if args.sb3_normalize == "vecnormalize":
        vec_env = VecNormalize(vec_env, norm_obs=True, norm_reward=False, clip_obs=5.0, gamma=0.99)
    eval_env = make_env(args)
    action_dim = train_env.action_space.shape[0]
    model = SB3TD3(
        "MultiInputPolicy", vec_env,
        learning_rate=LEARNING_RATE, buffer_size=args.episodes * horizon + 1,
        learning_starts=args.warmup_episodes * horizon, batch_size=BATCH_SIZE, tau=0.005, gamma=0.99,
        train_freq=(1, "episode") if args.updates_per_episode else 1,
        gradient_steps=args.updates_per_episode or 1,
        action_noise=NormalActionNoise(np.zeros(action_dim), EXPLORATION_NOISE * np.ones(action_dim)),
        replay_buffer_class=HerReplayBuffer,
        replay_buffer_kwargs={"n_sampled_goal": N_SAMPLED_GOAL, "goal_selection_strategy": "future"},
        policy_delay=2, target_policy_noise=0.2, target_noise_clip=0.5,
        policy_kwargs={"net_arch": list(HIDDEN)}, seed=seed, device="cpu", verbose=0,
    )

    def policy(obs):
        if isinstance(vec_env, VecNormalize):
            obs = vec_env.normalize_obs(obs)  # the current statistics, without updating them
        return model.predict(obs, deterministic=True)[0]

    curve, timing = [], {"eval": 0.0, "start": 0.0}

    def record(episodes_done: int):
        t0 = time.perf_counter()
        success, distance = evaluate(policy, eval_env, eval_seeds)
        timing["eval"] += time.perf_counter() - t0
        curve.append({"episodes": episodes_done, "env_steps": episodes_done * horizon, "success": success,
                      "final_distance": distance})
        progress.set_postfix(method="sb3", seed=seed, success=f"{success:.2f}")

    class EvalCallback(BaseCallback):
        episodes = 0

        def _on_step(self) -> bool:
            progress.update(1)
            self.episodes += int(np.sum(self.locals["dones"]))
            if self.locals["dones"].any() and (self.episodes % args.eval_every == 0 or self.episodes == args.episodes):
                record(self.episodes)
            return True

    record(0)
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.episodes * horizon, callback=EvalCallback())
    total = time.perf_counter() - t0
    vec_env.close()
    eval_env.close()
    return {"curve": curve, "train_seconds": total - timing["eval"], "eval_seconds": timing["eval"],
            "gradient_steps": int(model._n_updates)}


TRAINERS = {"ours": train_ours, "sb3": train_sb3}


# -- results ------------------------------------------------------------------------------------
def versions() -> dict:
    from importlib.metadata import version

    import gymnasium

    out = {"python": platform.python_version(), "torch": torch.__version__, "numpy": np.__version__,
           "gymnasium": gymnasium.__version__, "pybullet": version("pybullet")}
    try:
        out["stable_baselines3"] = version("stable-baselines3")
    except Exception:
        out["stable_baselines3"] = None
    try:
        out["git_commit"] = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                                           cwd=Path(__file__).resolve().parent, check=True).stdout.strip()
    except Exception:
        out["git_commit"] = None
    return out


def summarise(runs: dict) -> dict:
    summary = {}
    for method, per_seed in runs.items():
        if not per_seed:
            continue
        finals = [run["curve"][-1]["success"] for run in per_seed.values()]
        curves = np.array([[p["success"] for p in run["curve"]] for run in per_seed.values()])
        summary[method] = {
            "mean_curve": curves.mean(0).tolist(),
            # area under the learning curve, as the mean success over all evaluations (0 included)
            "mean_success_over_curve": float(curves.mean()),
            "seeds": len(finals),
            "final_success_mean": float(np.mean(finals)), "final_success_std": float(np.std(finals)),
            "final_success_per_seed": finals,
            "final_distance_mean": float(np.mean([run["curve"][-1]["final_distance"] for run in per_seed.values()])),
            "env_steps": per_seed[next(iter(per_seed))]["curve"][-1]["env_steps"],
            "train_seconds_mean": float(np.mean([run["train_seconds"] for run in per_seed.values()])),
            "train_seconds_total": float(np.sum([run["train_seconds"] for run in per_seed.values()])),
            "eval_seconds_total": float(np.sum([run["eval_seconds"] for run in per_seed.values()])),
        }
    if "ours" in summary and "sb3" in summary:
        summary["ours_reaches_95"] = summary["ours"]["final_success_mean"] >= 0.95
        summary["ours_no_worse_than_sb3"] = summary["ours"]["final_success_mean"] >= summary["sb3"]["final_success_mean"]
        summary["ours_curve_no_worse_than_sb3"] = (
            summary["ours"]["mean_success_over_curve"] >= summary["sb3"]["mean_success_over_curve"])
    return summary


def plot(runs: dict, path: Path, eval_episodes: int, task: str, sim: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {"ours": "ours (rlcore.td3 + rlcore.her)", "sb3": "Stable-Baselines3 TD3 + HerReplayBuffer"}
    fig, (ax_success, ax_distance) = plt.subplots(1, 2, figsize=(10.0, 4.0))
    for method, per_seed in runs.items():
        if not per_seed:
            continue
        curves = list(per_seed.values())
        steps = np.array([p["env_steps"] for p in curves[0]["curve"]])
        complete = [run["curve"] for run in curves if len(run["curve"]) == len(steps)]
        for ax, key in ((ax_success, "success"), (ax_distance, "final_distance")):
            values = np.array([[p[key] for p in curve] for curve in complete])
            line, = ax.plot(steps, values.mean(0), label=f"{labels[method]} ({len(values)} seeds)")
            ax.fill_between(steps, values.min(0), values.max(0), color=line.get_color(), alpha=0.2)
    if task == "reach":  # the target for our TD3 + HER on reach
        ax_success.axhline(0.95, color="grey", linestyle=":", linewidth=1, label="target on reach (0.95)")
    ax_success.set_ylabel(f"success rate ({eval_episodes} fixed eval episodes)")
    ax_success.set_ylim(-0.02, 1.02)
    ax_distance.set_ylabel("final distance to the goal (m), same episodes")
    for ax in (ax_success, ax_distance):
        ax.set_xlabel("env steps")
        ax.legend(loc="best", fontsize=8)
    fig.suptitle(f"TD3 + HER on {task} ({sim}, state); line: mean, band: min-max over seeds", fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="reach", help="task name or YAML path (default reach)")
    parser.add_argument("--sim", default="pybullet", choices=sims.SIMULATORS)
    parser.add_argument("--episodes", type=int, default=None,
                        help="training episodes per run (one horizon each; default 80, or the quick budget's 300 "
                             "with --quick-budget, where a value given here replaces that number only)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--eval-every", type=int, default=10, help="episodes between evaluations")
    parser.add_argument("--eval-episodes", type=int, default=20, help="fixed, seeded evaluation episodes")
    parser.add_argument("--warmup-episodes", type=int, default=10, help="random-action episodes before updates")
    parser.add_argument("--updates-per-episode", type=int, default=None,
                        help="gradient steps after each episode (default: one per env step)")
    parser.add_argument("--quick-budget", action="store_true",
                        help="the quick budget's RL part and goals (harness.config.BUDGETS['quick']: "
                             "300 episodes, 6 random, 100 updates each, 10 goals every 50; --episodes and "
                             "--updates-per-episode replace those numbers only)")
    parser.add_argument("--random-action-p", type=float, default=0.0,
                        help="ours only: after the warm-up, each action is uniform random with this probability, "
                             f"as the training runs' random_action_p ({RunConfig().random_action_p}) does; default 0, "
                             "SB3's TD3 has no such option")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--sb3-normalize", choices=("vecnormalize", "none"), default="vecnormalize")
    parser.add_argument("--out", type=Path, default=None,
                        help="default runs/td3_her_reach, or runs/td3_her_<task>_<sim>_state for another task")
    args = parser.parse_args(argv)
    if args.quick_budget:
        quick = BUDGETS["quick"]
        per_epoch = quick.episodes_per_epoch
        args.episodes = quick.epochs * per_epoch if args.episodes is None else args.episodes
        args.warmup_episodes = quick.random_epochs * per_epoch
        if args.updates_per_episode is None:
            args.updates_per_episode = quick.policy_updates_per_epoch // per_epoch
        args.eval_every, args.eval_episodes = quick.eval_every * per_epoch, quick.eval_goals
    elif args.episodes is None:
        args.episodes = 80
    if args.out is None:
        name = "td3_her_reach" if (args.task, args.sim) == ("reach", "pybullet") else \
            f"td3_her_{Path(args.task).stem}_{args.sim}_state"
        args.out = Path("runs") / name
    try:
        probe = make_env(args)
    except ValueError as error:  # an unknown task, a malformed YAML
        parser.error(str(error))
    horizon = probe.unwrapped.scene.horizon
    probe.close()
    if args.episodes < 1 or args.eval_every < 1 or args.eval_episodes < 1 or args.warmup_episodes < 0 \
            or (args.updates_per_episode is not None and args.updates_per_episode < 1) \
            or not 0.0 <= args.random_action_p <= 1.0:
        parser.error("--episodes, --eval-every, --eval-episodes and --updates-per-episode must be >= 1, "
                     "--warmup-episodes >= 0, --random-action-p in [0, 1]")
    if args.random_action_p > 0 and "sb3" in args.methods:
        parser.error("--random-action-p applies to ours only (SB3's TD3 has no such option): add --methods ours")
    if "sb3" in args.methods:
        try:
            import stable_baselines3  # noqa: F401
        except ImportError:
            parser.error('SB3 is not installed: .venv/bin/pip install -e ".[bench]" (or pass --methods ours)')

    torch.set_num_threads(1)
    args.out.mkdir(parents=True, exist_ok=True)
    # the quick budget's goals are the training runs' (reset with seed=evaluation_seeds(0, n))
    eval_seeds = (("reset_seed", evaluation_seeds(0, args.eval_episodes)) if args.quick_budget else
                  ("episode_seed", [EVAL_SEED_BASE + i for i in range(args.eval_episodes)]))
    config = {"task": args.task, "sim": args.sim, "obs_mode": "state", "horizon": horizon, "episodes": args.episodes,
              "env_steps": args.episodes * horizon, "warmup_episodes": args.warmup_episodes,
              "updates_per_episode": args.updates_per_episode or horizon,
              "seeds": args.seeds, "eval_every": args.eval_every, "eval_reset": eval_seeds[0], "eval_episode_seeds": eval_seeds[1],
              "hidden": list(HIDDEN), "learning_rate": LEARNING_RATE, "batch_size": BATCH_SIZE,
              "exploration_noise": EXPLORATION_NOISE, "random_action_p": args.random_action_p, "her": {"strategy": "future", "n_sampled_goal": N_SAMPLED_GOAL},
              "sb3_normalize": args.sb3_normalize, "torch_threads": torch.get_num_threads(),
              "command": " ".join([Path(sys.executable).name, *sys.argv])}
    runs = {method: {} for method in args.methods}
    started = time.perf_counter()

    def save():
        results = {"config": config, "versions": versions(), "summary": summarise(runs),
                   "wall_clock_seconds": time.perf_counter() - started, "runs": runs}
        write_text(args.out / "results.json", json.dumps(results, indent=1) + "\n")
        plot(runs, args.out / "learning_curve.png", args.eval_episodes, args.task, args.sim)
        return results

    total_steps = len(args.methods) * len(args.seeds) * args.episodes * horizon
    with tqdm(total=total_steps, unit="step", desc=f"TD3+HER {Path(args.task).stem}", dynamic_ncols=True,
              mininterval=0.1 if sys.stderr.isatty() else 10.0) as progress:
        for seed in args.seeds:
            for method in args.methods:
                runs[method][str(seed)] = TRAINERS[method](seed, args, eval_seeds, progress)
                save()
    results = save()
    for method, s in results["summary"].items():
        if isinstance(s, dict):
            print(f"{method:5s} final success {s['final_success_mean']:.3f} +- {s['final_success_std']:.3f}, "
                  f"final distance {s['final_distance_mean']:.3f} m "
                  f"over {s['seeds']} seeds, {s['env_steps']} env steps, train {s['train_seconds_mean']:.0f} s/seed")
    print(f"wall-clock {results['wall_clock_seconds']:.0f} s; results in {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
