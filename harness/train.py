"""The training run: Algorithm 1's stages over N environments at once, resumable, into a run folder.

    exploration  random-policy episodes; their images train the representation (objects start in
                 their start or their goal region: ``exploration_object_starts``, a choice the
                 paper leaves open)
    representation  DRM (or a baseline's encoder) steps, checkpointed every REPRESENTATION_CHUNK steps;
                 with ``drm_init_from`` DRM starts from another run's (``harness/drm_warm_start.py``);
                 a DRM restarted for having found no object (``DRMConfig.restarts``) gets the
                 full budget of steps again
    epochs       per epoch: ``episodes_per_epoch`` episodes (in batches of ``num_envs``, one per env;
                 objects start where ``training_object_starts`` says), then ``method.train_epoch``;
                 a checkpoint after every epoch
    evaluation   every ``eval_every`` epochs and at the end, on the fixed goal set (the task's starts)

Every epoch's row in ``metrics.jsonl`` has its time by stage, in milliseconds per env step
(``time/<stage>_ms``: ``rlcore/stage_timer.py``), the evaluation and the checkpoint included, so
the stages add up to ``time/total_ms``; ``eval.json`` has the run's breakdown (``ms_per_env_step``)
and ``pre_epochs_s``, the seconds of exploration and representation training before the epochs.

Collection is vectorised from the start: ``num_envs`` copies of the task
(``sims.make_vector``: worker processes on a CPU, one batched ManiSkill GPU simulation for SAPIEN
on a GPU) and every method acts on a batch. A run killed at any point resumes from its last
checkpoint with ``--resume`` and loses at most one epoch (or one representation chunk). The evaluation goal set depends only on the task
and the seed (``evaluation_seeds``), so every method is compared on the same goals.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import time

import gymnasium as gym
import imageio.v2 as imageio
import numpy as np
import torch
from tqdm.auto import tqdm

import sims
from harness.config import RunConfig, build_config, config_from_dict, config_to_yaml
from harness.drm_warm_start import DRMSource, WarmStartError, load_drm_source, warm_start
from harness.methods import method_info
from harness.run_folder import (
    CONFIG,
    EVAL,
    PROVENANCE,
    REPRESENTATION,
    FolderBusy,
    RunError,
    RunFolder,
    provenance,
)
from rlcore.atomic import atomic_path, write_json, write_text
from rlcore.exploration import StickyRandomActions
from rlcore.her import HERReplayBuffer
from rlcore.method import EnvSpec, Method
from rlcore.plots import learning_curve
from rlcore.rollouts import Episodes, run_episodes
from rlcore.stage_timer import ms_per_step, run_breakdown
from sims.goal_env import state_dim, state_goal_indices, state_latent_indices, task_reward
from sims.sampling import GOAL_START_PROBABILITY
from sims.tasks import resolve_task

REPRESENTATION_CHUNK = 250
EVAL_SEED_BASE = 1_000_000
MOVED_M = 0.01  # an object moved in an episode when it went this far (metres, planar)


def evaluation_seeds(seed: int, n: int) -> list[int]:
    """The fixed goal set of run seed ``seed``: the same for every method and both simulators."""
    return [EVAL_SEED_BASE + 1000 * seed + i for i in range(n)]


# -- environments ---------------------------------------------------------------------------------
def task_scene(config: RunConfig):
    scene = sims.load_task(config.task)
    if config.budget.horizon is not None:
        scene = scene.model_copy(update={"horizon": config.budget.horizon})
    return scene


def make_envs(config: RunConfig, scene) -> gym.vector.VectorEnv:
    """The run's ``num_envs`` environments (``sims.make_vector``: worker processes, or SAPIEN's GPU batch),
    observing camera images or, with ``representation: state``, the true state."""
    obs_mode = "rgb" if config.representation == "images" else "state"
    return sims.make_vector(scene, config.sim, config.num_envs, obs_mode=obs_mode, image_size=config.budget.image_size,
                            sim_backend=config.sim_backend)


def env_spec(scene, config: RunConfig) -> EnvSpec:
    n_objects = sum(1 for name in scene.goal_targets if name != "ee")
    return EnvSpec(image_size=config.budget.image_size, action_dim=scene.action_dim, horizon=scene.horizon,
                   n_objects=n_objects, state_dim=state_dim(scene),
                   goal_indices=tuple(int(i) for i in state_goal_indices(scene)),
                   state_latent_indices=tuple(int(i) for i in state_latent_indices(scene)),
                   task_reward=functools.partial(task_reward, scene))


def explore_images(envs, seeds: list[int], horizon: int, rng: np.random.Generator,
                   object_starts: str = "task", goal_start_probability: float = GOAL_START_PROBABILITY) -> np.ndarray:
    obs, _ = envs.reset(seed=seeds, options={"object_starts": object_starts,
                                             "goal_start_probability": goal_start_probability})
    images = [obs["observation"]]
    policy = StickyRandomActions(len(seeds), envs.single_action_space.shape[0], rng)
    for _ in range(horizon):
        obs, *_ = envs.step(policy())
        images.append(obs["observation"])
    return np.concatenate(images, axis=0)


def evaluate(envs, method: Method, config: RunConfig, horizon: int, video: str | None = None) -> dict:
    """The policy on the run's fixed goal set; reproducible: acting is seeded by the run's seed
    (``Method.seeded_acting``), so two evaluations of the same model agree."""
    seeds = evaluation_seeds(config.seed, config.budget.eval_goals)
    n = config.num_envs
    rng = np.random.default_rng(EVAL_SEED_BASE + config.seed)
    success, distance, start_distance, frames = [], [], [], None
    with method.seeded_acting(EVAL_SEED_BASE + config.seed):
        for start in range(0, len(seeds), n):
            batch = seeds[start: start + n]
            batch = batch + [batch[-1]] * (n - len(batch))  # pad the last batch; extras are dropped
            ep = run_episodes(envs, method, batch, horizon, explore=False, random_actions=False, random_action_p=0.0,
                              rng=rng, record=video is not None and start == 0)
            keep = min(n, len(seeds) - start)
            success.extend(ep.success[:keep].tolist())
            distance.extend(ep.final_distance[:keep].tolist())
            start_distance.extend(ep.start_distance[:keep].tolist())
            frames = frames or ep.frames
    if video is not None and frames:
        with atomic_path(video) as tmp:
            imageio.mimwrite(tmp, [np.kron(f, np.ones((4, 4, 1), dtype=np.uint8)) for f in frames], fps=20,
                             format="FFMPEG", macro_block_size=1)
    return {"success_rate": float(np.mean(success)), "final_distance": float(np.mean(distance)),
            "goals": len(seeds), "seeds": seeds, "success": success, "final_distances": distance,
            "start_distances": start_distance}


# -- the run --------------------------------------------------------------------------------------
def make_method(config: RunConfig, spec: EnvSpec) -> Method:
    """The run's method, built from the registry (``harness/methods.py``); ``build_config`` checked its name."""
    return method_info(config.method).class_for(config.representation)(config, spec, config.seed)


def _rng_state(rng: np.random.Generator) -> dict:
    return {"numpy": rng.bit_generator.state, "torch": torch.get_rng_state()}


def _restore_rng(rng: np.random.Generator, state: dict) -> None:
    rng.bit_generator.state = state["numpy"]
    torch.set_rng_state(state["torch"])


def experiment_identity(config: RunConfig) -> RunConfig:
    """What makes two configs the same experiment: everything but the post-training diagnostics' sizes."""
    return dataclasses.replace(config, budget=dataclasses.replace(config.budget, diagnose_episodes=0, diagnose_grid=0))


def config_differences(saved: dict, new: dict, prefix: str = "", limit: int | None = 4) -> list[str]:
    """The first ``limit`` (None: all) keys whose values differ, as "key (folder: a, now: b)", nested keys dotted."""
    found = []
    for key in saved.keys() | new.keys():
        a, b = saved.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            found += config_differences(a, b, f"{prefix}{key}.", None)
        elif a != b:
            found.append(f"{prefix}{key} (folder: {a}, now: {b})")
    return sorted(found)[:limit]


def _settings_chosen(config: RunConfig) -> set[str]:
    """The dotted keys of ``config`` that differ from today's defaults for its method, task,
    simulator, seed and budget: what its command chose (overrides, --representation, ...)."""
    defaults = build_config(config.method, config.task, config.sim, config.seed, config.budget.name.split("+")[0],
                            config.num_envs)
    return {line.split(" (")[0] for line in config_differences(defaults.to_dict(), config.to_dict(), limit=None)}


def prepare_folder(folder: RunFolder, config: RunConfig, resume: bool) -> RunConfig:
    """A new run writes its config; ``--resume`` continues the folder's experiment and refuses a
    command that asks for another one.

    Another experiment is another method, task, simulator, seed or budget, or a setting the command
    chose (one that differs from today's defaults) that the folder's run did not use. A setting the
    command leaves at today's default is the folder's own: a default changed since the folder was
    written, or an option the folder predates (``config_from_dict`` gives it the value that
    reproduces how the run trained), does not refuse it, and the run resumes as it trained."""
    import yaml

    if folder.exists():
        saved = config_from_dict(yaml.safe_load((folder.path / CONFIG).read_text()))
        if not resume:
            raise RunError(f"{folder.path} already holds a run; pass --resume to continue it or choose another --out")
        compared = _settings_chosen(config) | {"method", "task", "sim", "seed"}
        differences = [line for line in config_differences(experiment_identity(saved).to_dict(),
                                                           experiment_identity(config).to_dict(), limit=None)
                       if line.split(" (")[0] in compared]
        saved_budget, budget = saved.budget.name.split("+")[0], config.budget.name.split("+")[0]
        if saved_budget != budget:
            differences.insert(0, f"budget ({saved_budget} in the folder, now {budget})")
        if differences:
            raise RunError(f"{folder.path} holds a different experiment (its config.yaml differs from this one in "
                           f"{'; '.join(differences[:4])}); resume with the same options (a --config file that sets "
                           "the folder's values), or choose another --out")
        return saved
    if resume and not folder.path.exists():
        raise RunError(f"nothing to resume: {folder.path} does not exist")
    write_text(folder.path / CONFIG, config_to_yaml(config))
    return config


def train(config: RunConfig, out: str, resume: bool = False, progress: bool = True, threads: int = 1) -> dict:
    """Train (or, with ``resume``, continue) the run ``config`` into the folder ``out``; ``threads``
    torch threads (recorded in provenance.json: results repeat bit for bit at one thread count)."""
    folder = RunFolder(out)
    drm_source = None
    if config.drm_init_from and not folder.has_checkpoint():  # checked before anything is written
        try:
            drm_source = load_drm_source(config.drm_init_from, config.drm)
        except WarmStartError as exc:
            raise RunError(str(exc)) from None
    config = prepare_folder(folder, config, resume)
    try:
        with folder.writer_lock():  # one process writes a run folder at a time
            return _train(folder, config, progress, drm_source, threads)
    except FolderBusy as exc:
        raise RunError(str(exc)) from None


def _train(folder: RunFolder, config: RunConfig, progress: bool, drm_source: DRMSource | None = None,
           threads: int = 1) -> dict:
    torch.set_num_threads(threads)
    scene = task_scene(config)
    spec = env_spec(scene, config)
    record = provenance(resolve_task(config.task), scene, config.seed, config.sim, config.sim_backend)
    record["torch_threads"] = threads
    if drm_source is not None:
        record["drm_init"] = drm_source.info
    elif config.drm_init_from:  # resumed: the DRM came from the source when the run started
        record["drm_init"] = json.loads((folder.path / PROVENANCE).read_text())["drm_init"]
    write_json(folder.path / PROVENANCE, record)
    rng = np.random.default_rng(config.seed)
    torch.manual_seed(config.seed)
    method = make_method(config, spec)
    budget, horizon = config.budget, scene.horizon
    buffer = HERReplayBuffer(horizon, method.latent_dim, method.goal_dim, spec.action_dim, config.her,
                             achieved_dim=method.latent_dim)
    state = {"stage": "representation", "representation_step": 0, "epoch": 0, "env_steps": 0, "wall_s": 0.0}
    if folder.has_checkpoint():
        checkpoint = folder.load_checkpoint()
        method.load_state_dict(checkpoint["method"])
        _restore_rng(rng, checkpoint["rng"])
        state = checkpoint["state"]
        folder.restore_replay(buffer, checkpoint)
        folder.discard_unsaved_replay(state.get("replay_episodes", 0))
        folder.truncate_metrics(state["epoch"])
    started = time.monotonic() - state["wall_s"]

    def checkpoint_now() -> None:
        state["wall_s"] = time.monotonic() - started
        state["replay_episodes"] = folder.save_replay(buffer, state.get("replay_episodes", 0))
        folder.save_checkpoint({"method": method.state_dict(), "rng": _rng_state(rng), "state": state})
        folder.prune_replay(buffer)

    envs = make_envs(config, scene)
    try:
        if method.explores_first:
            images = _exploration_images(folder, envs, config, horizon, rng, progress)
        else:  # no exploration episodes (Algorithm 1, line 1)
            images = np.zeros((0, *envs.single_observation_space["observation"].shape), np.float32)
        if state["stage"] == "representation":
            if drm_source is not None and state["representation_step"] == 0:
                warm_start(method.drm, drm_source, images, rng)
            if method.learns_representation:
                _fit_representation(method, images, state, budget, rng, checkpoint_now, progress)
            metrics = method.finish_representation(images)
            state["stage"] = "epochs"
            state["pre_epochs_s"] = time.monotonic() - started
            state["representation"] = metrics
            write_json(folder.path / REPRESENTATION, metrics)
            checkpoint_now()
        epochs = config.epochs()
        result = None
        bar = tqdm(total=epochs, initial=state["epoch"], desc="RL epochs", unit="epoch", disable=not progress)
        timer = method.timer
        timer.take()  # the epochs' stages only
        since = time.perf_counter()
        while state["epoch"] < epochs:
            epoch = state["epoch"] + 1
            row = _train_one_epoch(envs, method, buffer, config, scene, epoch, rng)
            state["env_steps"] += row["episodes"] * horizon
            if epoch % budget.eval_every == 0 or epoch == epochs:
                video = str(folder.path / "eval.mp4") if epoch == epochs else None
                with timer.stage("evaluation", absorb=True):
                    result = evaluate(envs, method, config, horizon, video=video)
                row.update({"eval/success_rate": result["success_rate"], "eval/final_distance": result["final_distance"]})
            state["epoch"] = epoch
            now = time.perf_counter()  # this epoch's time, with the last epoch's checkpoint
            row.update(ms_per_step(timer.take(), now - since, row["episodes"] * horizon))
            since = now
            row.update({"epoch": epoch, "env_steps": state["env_steps"], "wall_s": time.monotonic() - started})
            with timer.stage("checkpoint"):
                folder.log_metrics(row)
                checkpoint_now()
            bar.update(1)
            bar.set_postfix(success=f"{row['train/success_rate']:.2f}")
        bar.close()
        if result is None:  # resumed after the last epoch: its evaluation was not kept
            result = evaluate(envs, method, config, horizon, video=str(folder.path / "eval.mp4"))
    finally:
        envs.close()
        folder.close()
    result.update({"method": config.method, "task": config.task, "sim": config.sim, "seed": config.seed,
                   "budget": budget.name, "env_steps": state["env_steps"], "epochs": state["epoch"],
                   "wall_s": time.monotonic() - started, "representation": state.get("representation", {})})
    rows = folder.metrics()
    result["ms_per_env_step"] = run_breakdown(rows)
    if "pre_epochs_s" in state:  # runs from before the timings lack it
        result["pre_epochs_s"] = state["pre_epochs_s"]
    moved = [r["train/moved_object_share"] for r in rows if "train/moved_object_share" in r]
    if moved:  # over all the run's exploring episodes, the warm-up's random ones included
        result["moved_object_share"] = float(np.mean(moved))
    write_json(folder.path / EVAL, result)
    learning_curve(rows, folder.figures / "learning_curve.png",
                   f"{config.method} on {config.task} ({config.sim})")
    write_diagnostics(method, config, scene, folder, images)
    return result


def load_trained(folder: str) -> tuple[RunConfig, object, Method]:
    """A run folder's config, task scene and trained method, for re-measuring it
    (``replan-bench diagnose`` and ``transfer``)."""
    run = RunFolder(folder)
    if not (run.path / CONFIG).is_file() or not run.has_checkpoint():
        raise RunError(f"{folder} is not a run folder with a checkpoint ({CONFIG} and checkpoint.pt); "
                       "train one with `replan-bench train --task ... --out FOLDER` first")
    import yaml

    config = config_from_dict(yaml.safe_load((run.path / CONFIG).read_text()))
    scene = task_scene(config)
    method = make_method(config, env_spec(scene, config))
    checkpoint = run.load_checkpoint()
    if checkpoint["state"]["stage"] == "representation":
        raise RunError(f"{folder} stopped while training its representation; finish it with --resume first")
    method.load_state_dict(checkpoint["method"])
    return config, scene, method


def stored_latents(folder: str, config: RunConfig, scene, method: Method) -> np.ndarray:
    """A run folder's checkpointed replay buffer as (episodes, T+1, latent_dim) observation
    sequences, oldest first (read only: the folder is unchanged)."""
    buffer = HERReplayBuffer(scene.horizon, method.latent_dim, method.goal_dim, scene.action_dim, config.her,
                             achieved_dim=method.latent_dim)
    run = RunFolder(folder)
    run.restore_replay(buffer, run.load_checkpoint())
    return buffer.latest_observations(len(buffer))


def write_diagnostics(method: Method, config: RunConfig, scene, folder: RunFolder, images: np.ndarray) -> dict:
    """The method's own measurements and figures after training, on one fresh environment, into
    diagnose.json (``replan-bench diagnose RUN`` reruns them)."""
    envs = make_envs(dataclasses.replace(config, num_envs=1), scene)
    try:
        scores = method.diagnose(envs, config, images, folder.figures)
    finally:
        envs.close()
    scores.update({"task": config.task, "sim": config.sim})
    write_json(folder.path / "diagnose.json", scores)
    return scores


def _exploration_images(folder: RunFolder, envs, config: RunConfig, horizon: int, rng, progress: bool) -> np.ndarray:
    """The random-exploration images, collected once and kept in the run folder for resuming."""
    path = folder.path / "exploration.npz"
    if path.is_file():
        return np.load(path)["images"]
    n, episodes = config.num_envs, config.budget.exploration_episodes
    batches = []
    seed_rng = np.random.default_rng([config.seed, 1])
    for _ in tqdm(range(0, episodes, n), desc="exploration", unit="batch", disable=not progress):
        seeds = [int(s) for s in seed_rng.integers(0, 2**31 - 1, size=n)]
        batches.append(explore_images(envs, seeds, horizon, rng, config.exploration_object_starts,
                                      config.exploration_goal_start_probability))
    images = np.concatenate(batches)
    with atomic_path(path) as tmp:
        np.savez(tmp, images=images)
    return images


def _fit_representation(method, images, state, budget, rng, checkpoint_now, progress) -> None:
    bar = tqdm(total=budget.representation_steps, initial=state["representation_step"], desc="representation",
               unit="step", disable=not progress)
    while state["representation_step"] < budget.representation_steps:
        steps = min(REPRESENTATION_CHUNK, budget.representation_steps - state["representation_step"])
        metrics = method.fit_representation(images, steps, rng)
        if metrics.get("drm/restarted"):  # DRMConfig.restarts: no object found at the check, a fresh DRM
            state["representation_step"] = 0
            checkpoint_now()
            restart = int(metrics["drm/restarts"])
            tqdm.write(f"DRM found no object at drm.restart_check_step ({metrics['drm/cells_on_at_check']:.2f} cells "
                       f"on per image, none away from the robot): restarted from a fresh draw (restart {restart})")
            bar.reset()
            bar.set_description(f"representation (restart {restart})")
            bar.set_postfix_str("")  # the old DRM's loss
            continue
        state["representation_step"] += steps
        checkpoint_now()
        bar.update(steps)
        if "drm/loss" in metrics:
            bar.set_postfix(loss=f"{metrics['drm/loss']:.1f}")
    bar.close()


def _train_one_epoch(envs, method, buffer, config: RunConfig, scene, epoch: int, rng) -> dict:
    horizon = scene.horizon
    budget, n = config.budget, config.num_envs
    random_actions = epoch <= budget.random_epochs
    collected: list[Episodes] = []
    for _ in range(0, budget.episodes_per_epoch, n):
        seeds = [int(s) for s in rng.integers(0, 2**31 - 1, size=n)]
        ep = run_episodes(envs, method, seeds, horizon, explore=True, random_actions=random_actions,
                          random_action_p=config.random_action_p, rng=rng,
                          random_action_scheme=config.random_action_scheme,
                          random_action_hold=config.random_action_hold,
                          reset_options={"object_starts": config.training_object_starts,
                                         "goal_start_probability": config.training_start_probability})
        with method.timer.stage("replay_add"):
            for i in range(n):
                buffer.add_episode(ep.latents[i], ep.latents[i], ep.goals[i], ep.actions[i], ep.bonus[i])
        collected.append(ep)
    trajectories = np.concatenate([e.latents for e in collected])
    metrics = method.train_epoch(buffer, trajectories, rng)
    return {
        **metrics,
        "episodes": len(trajectories),
        "train/success_rate": float(np.mean(np.concatenate([e.success for e in collected]))),
        "train/final_distance": float(np.mean(np.concatenate([e.final_distance for e in collected]))),
        "train/bonus_mean": float(np.mean(np.concatenate([e.bonus for e in collected]))),
        **moved_object_share(np.concatenate([e.achieved for e in collected]), scene),
    }


def moved_object_share(achieved: np.ndarray, scene, threshold_m: float = MOVED_M) -> dict[str, float]:
    """``train/moved_object_share``: the share of episodes (E, T+1, G achieved goals) in which some
    goal object's planar position moved more than ``threshold_m`` from where the episode started,
    at any step (none for tasks whose goal is the end effector). Read from the env's true
    positions, for logging only: how often exploration moves what HER's relabelled goals are made of."""
    d = scene.goal_dim_per_target
    objects = [i for i, name in enumerate(scene.goal_targets) if name != "ee"]
    if not objects:
        return {}
    xy = achieved.reshape(*achieved.shape[:2], -1, d)[:, :, objects, :2]
    moved = np.linalg.norm(xy - xy[:, :1], axis=-1).max(axis=(1, 2)) > threshold_m
    return {"train/moved_object_share": float(moved.mean())}
