"""A training run's configuration: budgets, method settings and YAML overrides.

A run is (method, task, sim, seed, budget). ``RunConfig`` holds everything that decides what the
run does; it is written to the run folder as ``config.yaml`` and compared on ``--resume`` (a
resumed run must be the same experiment). ``--config overrides.yaml`` changes any field, nested
by section, e.g.::

    budget:
      epochs: 20
    planner:
      n_subgoals: 2
    td3:
      lr_actor: 0.001

The budgets are in ``harness/budgets.py``; each method's own section is registered next to its
class (``rlcore/registry.py``).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from harness.budgets import BUDGETS, LONG_TASKS, Budget
from harness.methods import METHOD_INFO, METHODS, SECTIONS, drm_methods, method_info
from rlcore.errors import ConfigError
from rlcore.exploration import RANDOM_ACTION_SCHEMES
from rlcore.her import HERConfig
from rlcore.method import REPRESENTATIONS
from rlcore.td3 import TD3Config
from rlcore.tdm import TDMConfig
from rlcore.vae import VAEConfig
from sims.choices import SIM_BACKEND_CHOICES
from sims.sampling import GOAL_START_PROBABILITY, OBJECT_STARTS
from sims.tasks import load_task

__all__ = ["BUDGETS", "METHODS", "Budget", "ConfigError", "RunConfig", "build_config", "config_from_dict", "config_to_yaml",
           "load_overrides"]


LATENT_SCALINGS = ("parts", "none")  # RunConfig.latent_scaling
FINAL_GOAL_REWARDS = ("objects", "latent")  # RunConfig.final_goal_reward
# the fields Budget.for_horizon derives, and the env-step field that sets each
ENV_STEP_DERIVED = {"epochs": "budget.env_steps", "policy_updates_per_epoch": "budget.updates_per_env_step",
                    "eval_every": "budget.eval_every_env_steps", "random_epochs": "budget.random_env_steps"}


@dataclass(frozen=True)
class RunSettings:
    """What every run has, whatever its method: the run's identity, its budget, exploration, and the
    shared core's sections (TD3, HER, the VAE, the TDM). ``RunConfig`` adds the methods' own
    sections."""

    method: str = "replan"
    task: str = "push"
    sim: str = "pybullet"
    seed: int = 0
    num_envs: int = 1
    # SAPIEN only (sims/vector.py): "auto" = ManiSkill's GPU simulation with all num_envs in one
    # process where torch sees a CUDA GPU, else one CPU environment per worker process
    sim_backend: str = "auto"
    budget: Budget = BUDGETS["smoke"]
    # what the method learns from (rlcore/method.py): "images" (the camera; the benchmark's task) or
    # "state" (the privileged state vector, obs_mode="state": the upper bound that separates what
    # planning gives from what representation learning gives); build_config sets the method's default
    representation: str = "images"
    # random actions after the warm-up (rlcore/exploration.py): "epsilon" replaces each action
    # with probability random_action_p, as HER does; "sticky" starts, with that probability at each
    # step, a random action held for a uniform number of steps in random_action_hold. The default,
    # sticky at 0.06 for 5-14 steps (about a third of all actions), moves the puck in far more
    # episodes than HER's epsilon 0.3 (docs/results.md, "Exploration that moves objects")
    random_action_scheme: str = "sticky"
    random_action_p: float = 0.06
    random_action_hold: tuple[int, int] = (5, 14)
    # where objects start in the random-exploration episodes that train the representation (the
    # paper does not say): "start_or_goal" moves each object, half the time, to a free point of its
    # goal region (sims/sampling.py), so a puck that always starts in one spot (pusher_1) is seen
    # elsewhere and DRM can tell it from the background; "task" keeps the task's start region
    exploration_object_starts: str = "start_or_goal"
    # with "start_or_goal", the probability that an object starts in its goal region. At 0.5 a
    # seed's coin flips can start most episodes at the task's start, where random actions often
    # leave the puck, and the images' per-pixel median, DRM's first background, may then hold the
    # puck; a higher probability does not make DRM's discovery reliable either (that is left to
    # the draw: replan/drm.py), so the default is the even split
    exploration_goal_start_probability: float = GOAL_START_PROBABILITY
    # where objects start in the training episodes (not the paper's published protocol, which does
    # not say; evaluation always uses the task's starts): "task"; "start_or_goal" as above;
    # "anywhere", a free point of the robot's workspace, so that the data hold the object on the
    # obstacles' far side and in the corridors around them (pusher_1's puck otherwise starts inside
    # its U); each with probability training_start_probability, else at the task's start
    training_object_starts: str = "task"
    training_start_probability: float = GOAL_START_PROBABILITY
    curiosity_enabled: bool = True
    # REPlan's state latent in the reward, REM and the planner (replan/agent.py): "parts" scales the
    # robot part and each object's part so each has mean L1 distance 1 between random exploration
    # states; "none" is the paper's raw latent, whose robot part outweighs the object's many times
    latent_scaling: str = "parts"
    # what REPlan's reward measures while the policy pursues the task's goal (replan/agent.py):
    # "objects", the object parts of the latent only, as the task's success does (the goal image
    # shows the arm at its start pose, which the task does not ask for); "latent", the whole latent,
    # Eq. 12 read literally. Subgoals are measured on the whole latent, the robot part weighted by
    # subgoal_robot_weight (1: Eq. 12 as written; 0: on the object parts only, as the task's goal)
    final_goal_reward: str = "objects"
    subgoal_robot_weight: float = 1.0
    # a run folder whose trained DRM this run's DRM starts from, then trains on this run's images
    # (harness/drm_warm_start.py; e.g. the same task's PyBullet run for a SAPIEN run); "" = from scratch
    drm_init_from: str = ""
    td3: TD3Config = field(default_factory=TD3Config)
    her: HERConfig = field(default_factory=lambda: HERConfig(future_p=0.7, generated_p=0.1))
    vae: VAEConfig = field(default_factory=VAEConfig)  # RIG's, LEAP's, RIS's, replan-no-drm's representation (rlcore/vae.py)
    tdm: TDMConfig = field(default_factory=TDMConfig)  # replan-no-rem-cm's and LEAP's subgoal metric (rlcore/tdm.py)

    def epochs(self) -> int:
        b = self.budget
        if b.epochs_long_tasks is not None and Path(self.task).stem in LONG_TASKS:
            return b.epochs_long_tasks
        return b.epochs

    def to_dict(self) -> dict:
        return _plain(dataclasses.asdict(self))


# The methods' own sections (drm, rem, curiosity, planner, leap, ris, drgrl, ...), each registered
# next to its dataclass (rlcore/registry.py), become fields of RunConfig with their defaults.
RunConfig = dataclasses.make_dataclass(
    "RunConfig", [(name, section, field(default_factory=section)) for name, section in SECTIONS.items()],
    bases=(RunSettings,), frozen=True)
RunConfig.__module__ = __name__
RunConfig.__doc__ = """Everything that decides what a run does: ``RunSettings`` plus each registered method
section (``config.drm``, ``config.leap``, ...)."""


def _plain(value):
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    return value


def _replace(obj, overrides: dict, where: str):
    """dataclasses.replace, recursively, with one clear error per unknown or mistyped key."""
    if not isinstance(overrides, dict):
        raise ConfigError(f"{where or 'the override file'} must be a mapping, got {type(overrides).__name__}")
    fields = {f.name: f for f in dataclasses.fields(obj)}
    changes = {}
    for key, value in overrides.items():
        path = f"{where}.{key}" if where else str(key)
        if key not in fields:
            raise ConfigError(f"unknown config key {path!r}; known keys here: {', '.join(sorted(fields))}")
        current = getattr(obj, key)
        if dataclasses.is_dataclass(current):
            changes[key] = _replace(current, value, path)
            continue
        changes[key] = _coerce(current, value, path)
    return dataclasses.replace(obj, **changes)


def _coerce(current, value, path: str):
    if isinstance(current, bool):
        if not isinstance(value, bool):
            raise ConfigError(f"config key {path!r} takes true or false, got {value!r}")
        return value
    if isinstance(current, int) and not isinstance(value, bool) and isinstance(value, int):
        return value
    if isinstance(current, float) and isinstance(value, int | float) and not isinstance(value, bool):
        return float(value)
    if isinstance(value, list) and (current is None or isinstance(current, tuple)):
        return tuple(value)
    if current is None or value is None or isinstance(value, type(current)):
        return value
    raise ConfigError(f"config key {path!r} takes a {type(current).__name__}, got {value!r}")


def load_overrides(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {str(path)!r} does not exist; pass a YAML file of overrides")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ConfigError(f"config file {str(path)!r} is not valid YAML: {exc}".splitlines()[0]) from None
    return data or {}


def build_config(method: str, task: str, sim: str, seed: int, budget: str, num_envs: int = 1,
                 overrides: dict | None = None) -> RunConfig:
    info = method_info(method)
    if budget not in BUDGETS:
        raise ConfigError(f"unknown budget {budget!r}; choose one of {', '.join(BUDGETS)}")
    if num_envs < 1:
        raise ConfigError(f"--num-envs must be at least 1, got {num_envs}")
    config = RunConfig(method=method, task=task, sim=sim, seed=seed, num_envs=num_envs, budget=BUDGETS[budget],
                       curiosity_enabled=info.curiosity, representation=info.representations[0])
    if info.her is not None:  # before the overrides: a `her: {...}` override still wins
        config = dataclasses.replace(config, her=dataclasses.replace(config.her, future_p=info.her[0],
                                                                     generated_p=info.her[1]))
    if BUDGETS[budget].image_size != config.drm.image_size:
        config = dataclasses.replace(config, drm=dataclasses.replace(
            config.drm, image_size=BUDGETS[budget].image_size,
            cell_px=config.drm.cell_px * BUDGETS[budget].image_size // config.drm.image_size,
            glimpse_px=config.drm.glimpse_px * BUDGETS[budget].image_size // config.drm.image_size,
            robot_rgb_decode_px=config.drm.robot_rgb_decode_px * BUDGETS[budget].image_size // config.drm.image_size))
    if BUDGETS[budget].image_size != config.vae.image_size:
        config = dataclasses.replace(config, vae=dataclasses.replace(config.vae, image_size=BUDGETS[budget].image_size))
    if not info.robot_branch:  # before the overrides, which may not turn it back on
        config = dataclasses.replace(config, drm=dataclasses.replace(config.drm, robot_branch=False))
    if info.vae_latent_dim is not None:  # before the overrides: a `vae: {latent_dim: ...}` override still wins
        config = dataclasses.replace(config, vae=dataclasses.replace(config.vae, latent_dim=info.vae_latent_dim))
    if overrides:
        overrides = dict(overrides)
        if "budget" in overrides:  # a budget override edits the chosen budget's fields
            overrides["budget"] = {"name": f"{budget}+overrides", **overrides["budget"]}
        config = _replace(config, overrides, "")
        derived = sorted(set(overrides.get("budget", {})) & set(ENV_STEP_DERIVED))
        if derived and config.budget.env_steps is not None:
            raise ConfigError(f"budget.{derived[0]} follows from budget.env_steps in the {budget} budget; override "
                              f"{ENV_STEP_DERIVED[derived[0]]} instead (or set budget.env_steps to null)")
    if config.budget.env_steps is not None:  # epochs, updates, evaluations for this task's episode length
        config = dataclasses.replace(config, budget=config.budget.for_horizon(load_task(task).horizon))
    for starts, probability in (("exploration_object_starts", "exploration_goal_start_probability"),
                                ("training_object_starts", "training_start_probability")):
        if getattr(config, starts) not in OBJECT_STARTS:
            raise ConfigError(f"{starts} must be one of {', '.join(OBJECT_STARTS)}, got {getattr(config, starts)!r}")
        if not 0.0 <= getattr(config, probability) <= 1.0:
            raise ConfigError(f"{probability} must be between 0 and 1, got {getattr(config, probability)!r}")
    if config.drm.restarts < 0 or config.drm.restart_check_step < 1:
        raise ConfigError(f"drm.restarts must be >= 0 and drm.restart_check_step >= 1, got "
                          f"{config.drm.restarts} and {config.drm.restart_check_step}")
    if config.drm.restarts and config.drm.restart_check_step > config.budget.representation_steps:
        raise ConfigError(f"drm.restart_check_step ({config.drm.restart_check_step}) is past the {config.budget.name} "
                          f"budget's {config.budget.representation_steps} DRM steps, so drm.restarts would never "
                          "apply: set drm.restart_check_step to at most budget.representation_steps")
    if config.representation not in REPRESENTATIONS:
        raise ConfigError(f"representation must be one of {', '.join(REPRESENTATIONS)}, got {config.representation!r}")
    if config.representation not in info.representations:
        able = [name for name, other in METHOD_INFO.items() if config.representation in other.representations]
        raise ConfigError(f"{method} learns from {' or '.join(info.representations)} only, not from "
                          f"{config.representation}; --representation {config.representation} runs "
                          f"{', '.join(able) or 'no method'}")
    if config.random_action_scheme not in RANDOM_ACTION_SCHEMES:
        raise ConfigError(f"random_action_scheme must be one of {', '.join(RANDOM_ACTION_SCHEMES)}, "
                          f"got {config.random_action_scheme!r}")
    if not 0.0 <= config.random_action_p <= 1.0:
        raise ConfigError(f"random_action_p must be between 0 and 1, got {config.random_action_p!r}")
    low_high = config.random_action_hold
    if len(low_high) != 2 or not 1 <= low_high[0] <= low_high[1]:
        raise ConfigError(f"random_action_hold takes [low, high] steps with 1 <= low <= high, got {list(low_high)}")
    if config.sim_backend not in SIM_BACKEND_CHOICES:
        raise ConfigError(f"sim_backend must be one of {', '.join(SIM_BACKEND_CHOICES)}, got {config.sim_backend!r}")
    if config.latent_scaling not in LATENT_SCALINGS:
        raise ConfigError(f"latent_scaling must be one of {', '.join(LATENT_SCALINGS)}, got {config.latent_scaling!r}")
    if config.final_goal_reward not in FINAL_GOAL_REWARDS:
        raise ConfigError(f"final_goal_reward must be one of {', '.join(FINAL_GOAL_REWARDS)}, "
                          f"got {config.final_goal_reward!r}")
    if not 0.0 <= config.subgoal_robot_weight <= 1.0:
        raise ConfigError(f"subgoal_robot_weight must be between 0 and 1, got {config.subgoal_robot_weight!r}")
    if not info.curiosity and config.curiosity_enabled:
        raise ConfigError(f"{method} is REPlan without the curiosity module: curiosity_enabled cannot be true "
                          "(use --method replan for REPlan with curiosity)")
    if not info.robot_branch and config.drm.robot_branch:
        raise ConfigError(f"{method} has no robot branch: drm.robot_branch cannot be true "
                          "(use --method replan for DRM with its robot branch)")
    if config.drm_init_from and config.representation != "images":
        raise ConfigError(f"drm_init_from starts a DRM from images, and {method} on the {config.representation} "
                          "trains none; drop drm_init_from or use --representation images")
    if config.drm_init_from and not info.trains_drm:
        raise ConfigError(f"drm_init_from starts a DRM, and {method} trains none; it applies to "
                          f"{', '.join(drm_methods())}")
    return config


def config_to_yaml(config: RunConfig) -> str:
    return yaml.safe_dump(config.to_dict(), sort_keys=False)


def config_from_dict(data: dict) -> RunConfig:
    """Inverse of ``to_dict`` (for ``--resume``)."""
    base = RunConfig(budget=BUDGETS["smoke"])
    data = dict(data)
    data.setdefault("latent_scaling", "none")  # a run folder from before the option trained on the raw latent
    data.setdefault("exploration_object_starts", "task")  # ... and explored from the task's object starts
    data.setdefault("random_action_scheme", "epsilon")  # ... and its random actions were HER's epsilon ones
    data.setdefault("random_action_p", 0.2)
    data.setdefault("final_goal_reward", "latent")  # ... and measured the goal on the whole latent
    drm = data.get("drm")
    if isinstance(drm, dict) and "robot_keypoint" not in drm:  # ... and its robot latent was z^{ro,m} alone
        drm = data["drm"] = {**drm, "robot_keypoint": False}
    if isinstance(drm, dict) and "anneal" not in drm:  # ... and annealed over SPACE's lengths, whatever the budget
        drm = data["drm"] = {**drm, "anneal": "absolute"}
    if isinstance(drm, dict) and "hold_unseen_objects" not in drm:  # ... and read every frame on its own
        data["drm"] = {**drm, "hold_unseen_objects": False}
    curiosity = data.get("curiosity")
    if isinstance(curiosity, dict) and "reset_each_episode" not in curiosity:  # ... and cleared its memory each episode
        data["curiosity"] = {**curiosity, "reset_each_episode": True}
    rem = data.get("rem")
    if isinstance(rem, dict) and "cross_episode_negatives" not in rem:  # ... and drew REM's negatives within episodes
        data["rem"] = {**rem, "cross_episode_negatives": 0.0}
    planner = data.get("planner")
    if isinstance(planner, dict) and "objective" not in planner:  # ... and scored its plans by the sum (or min)
        planner = dict(planner)
        planner["objective"] = "weakest" if planner.pop("min_of_hops", False) else "sum"
        data["planner"] = planner
    budget = Budget(**data.pop("budget"))
    return dataclasses.replace(_replace(base, data, ""), budget=budget)
