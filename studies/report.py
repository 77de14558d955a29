"""Tables of results read from finished run folders (``replan-bench report RUN ...``).

Every number comes from a run folder's ``eval.json`` (evaluation on the fixed goal set; for a run
stopped before its end, the last evaluation in ``metrics.jsonl``, marked so in the budget column)
and ``diagnose.json`` (the method's own measurements, ``studies/diagnose.py``); nothing is typed in.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from harness.methods import METHOD_INFO
from harness.run_folder import CONFIG, EVAL, METRICS, PROVENANCE, REPRESENTATION, RunFolder
from rlcore.stage_timer import run_breakdown
from sims.sampling import GOAL_START_PROBABILITY
from studies.tables import csv_table, markdown_table

# (column title, file, key, format); a missing key prints as "-"
COLUMNS = [
    ("method", "eval", "method", "{}"),
    ("task", "eval", "task", "{}"),
    ("sim", "eval", "sim", "{}"),
    ("seed", "eval", "seed", "{}"),
    ("budget", "eval", "budget", "{}"),
    ("learns from", "config", "representation", "{}"),
    ("latent", "config", "latent_scaling", "{}"),
    ("exploration starts", "config", "exploration_object_starts", "{}"),
    ("DRM from", "config", "drm_from", "{}"),
    ("DRM overrides", "config", "drm_overrides", "{}"),
    ("DRM restarts made", "eval", "drm_restarts", "{:.0f}"),
    ("other settings changed", "config", "other_overrides", "{}"),
    ("success", "eval", "success_rate", "{:.0%}"),
    ("final dist (m)", "eval", "final_distance", "{:.3f}"),
    ("env steps", "eval", "env_steps", "{:,}"),
    ("moved obj.", "eval", "moved_object_share", "{:.0%}"),
    ("wall (min)", "eval", "wall_min", "{:.0f}"),
    ("ms / env step", "eval", "ms_per_step", "{:.1f}"),
    ("held-out images", "diagnose", "heldout_images", "{}"),
    ("robot IoU", "diagnose", "robot_iou", "{:.2f}"),
    ("object IoU", "diagnose", "object_iou", "{:.2f}"),
    ("object pos. err (m)", "diagnose", "object_position_error_m", "{:.3f}"),
    ("no-image err (m)", "diagnose", "object_position_spread_m", "{:.3f}"),
    ("object cell hit", "diagnose", "object_cell_hit_rate", "{:.0%}"),
    ("hit if top z^pres", "diagnose", "object_cell_hit_rate_top_pres", "{:.0%}"),
    ("REM acc.", "diagnose", "rem_accuracy_heldout", "{:.2f}"),
    ("Spearman obj/robot", "diagnose", "spearman", "{}"),
    ("reward L1 robot/object", "diagnose", "reward_parts", "{}"),
]



class ReportError(ValueError):
    """A folder that is not a finished run."""


def _unfinished(path: Path) -> dict:
    """An interrupted run: its last evaluation from metrics.jsonl, the budget marked with where it
    stopped; one stopped before any evaluation but measured by ``replan-bench diagnose`` is listed
    for its diagnostics, with no success rate."""
    import yaml

    config = yaml.safe_load((path / CONFIG).read_text())
    rows = [json.loads(line) for line in (path / METRICS).read_text().splitlines() if line.strip()]
    evaluated = [r for r in rows if "eval/success_rate" in r]
    if not rows or not (evaluated or (path / "diagnose.json").is_file()):
        raise ReportError(f"{path} has no {EVAL} and no evaluation yet: resume it with --resume "
                          "(or measure it with `replan-bench diagnose`)")
    stopped = f"{config['budget']['name']}, stopped at epoch {rows[-1]['epoch']}/{config['budget']['epochs']}"
    result = {"method": config["method"], "task": config["task"], "sim": config["sim"], "seed": config["seed"]}
    if not evaluated:
        return {**result, "budget": f"{stopped} (not evaluated)", "env_steps": rows[-1]["env_steps"],
                "wall_s": rows[-1]["wall_s"]}
    last = evaluated[-1]
    return {**result, "budget": f"{stopped} (evaluated at {last['epoch']})",
            "success_rate": last["eval/success_rate"], "final_distance": last["eval/final_distance"],
            "env_steps": last["env_steps"], "wall_s": last["wall_s"]}


def load_run(folder: str | Path) -> dict[str, dict]:
    import yaml

    path = Path(folder)
    if (path / EVAL).is_file():
        result = json.loads((path / EVAL).read_text())
    elif (path / CONFIG).is_file() and (path / METRICS).is_file():
        result = _unfinished(path)
    else:
        raise ReportError(f"{path} is not a run folder with results ({EVAL}, or {METRICS} with an evaluation)")
    result["task"] = Path(result["task"]).stem
    representation = result.get("representation") or (  # a run stopped before its eval.json
        json.loads((path / REPRESENTATION).read_text()) if (path / REPRESENTATION).is_file() else {})
    if "drm/restarts" in representation:  # drm.restarts: fresh draws made (replan/drm.py)
        result["drm_restarts"] = representation["drm/restarts"]
    result["wall_min"] = result["wall_s"] / 60
    timed = run_breakdown(RunFolder(path).metrics())  # the RL epochs' time per env step (rlcore/stage_timer.py)
    if "total" in timed:
        result["ms_per_step"] = timed["total"]
    diagnose = json.loads((path / "diagnose.json").read_text()) if (path / "diagnose.json").is_file() else {}
    if "object_distance_spearman" in diagnose or "robot_distance_spearman" in diagnose:
        diagnose["spearman"] = "/".join(f"{diagnose[k]:.2f}" if k in diagnose else "-"
                                        for k in ("object_distance_spearman", "robot_distance_spearman"))
    if "reward_l1_robot_part" in diagnose:
        diagnose["reward_parts"] = f"{diagnose['reward_l1_robot_part']:.2f}/{diagnose['reward_l1_object_part']:.2f}"
    config = yaml.safe_load((path / CONFIG).read_text()) if (path / CONFIG).is_file() else {}
    config.setdefault("latent_scaling", "none")  # run folders from before the option: the raw latent
    config.setdefault("exploration_object_starts", "task")  # and before this one: the task's starts
    goal_start_probability = config.get("exploration_goal_start_probability", GOAL_START_PROBABILITY)
    if config["exploration_object_starts"] == "start_or_goal" and goal_start_probability != GOAL_START_PROBABILITY:
        config["exploration_object_starts"] += f" (goal {goal_start_probability:g})"
    config.setdefault("representation", "images")  # run folders from before the option learned from images
    info = METHOD_INFO.get(config.get("method"))
    if info is None or not info.drm_state_latent:
        config.pop("latent_scaling")  # the option scales DRM's state latent only (replan/agent.py)
    if info is not None and info.trains_drm and config["representation"] == "images":  # where its DRM started
        provenance = json.loads((path / PROVENANCE).read_text()) if (path / PROVENANCE).is_file() else {}
        source = provenance.get("drm_init")
        config["drm_from"] = f"{source['task']}, {source['sim']}, s{source['seed']}" if source else "scratch"
        config["drm_overrides"] = drm_overrides(config)
    if "budget" in config and "method" in config:
        config["other_overrides"] = other_overrides(config)
    return {"eval": result, "diagnose": diagnose, "config": config}


def drm_overrides(config: dict) -> str:
    """The run's DRM settings that differ from today's defaults for its method, task and budget, as
    "field=value, ..." ("defaults" when none do). Fields that a run folder lacks (it predates them)
    are not compared."""
    from harness.config import BUDGETS, build_config

    budget = str(config["budget"]["name"]).split("+")[0]
    if budget not in BUDGETS or "drm" not in config:
        return "-"
    defaults = dataclasses.asdict(build_config(config["method"], config["task"], config["sim"], 0, budget).drm)
    changed = [f"{key}={value}" for key, value in config["drm"].items() if key in defaults and value != defaults[key]]
    return ", ".join(changed) or "defaults"


# written by every run but not a setting of its experiment, or shown in a column of their own
_NOT_SETTINGS = {"method", "task", "sim", "seed", "num_envs", "sim_backend", "representation", "drm", "drm_init_from",
                 "latent_scaling", "exploration_object_starts", "exploration_goal_start_probability"}


def other_overrides(config: dict) -> str:
    """The run's settings outside DRM that differ from today's defaults for its method, task and
    budget, as "section.field=value, ..." ("defaults" when none do): what makes an ablation run
    differ from the method's own. The budget's fields that follow from its env steps are not listed
    (its env steps are); fields that a run folder lacks (it predates them) are not compared."""
    from harness.config import BUDGETS, ENV_STEP_DERIVED, build_config

    budget = str(config["budget"]["name"]).split("+")[0]
    if budget not in BUDGETS:
        return "-"
    defaults = build_config(config["method"], config["task"], config["sim"], 0, budget).to_dict()
    changed = []
    for key, value in config.items():
        if key in _NOT_SETTINGS or key not in defaults:
            continue
        if isinstance(value, dict) and isinstance(defaults[key], dict):
            changed += [f"{key}.{field}={v}" for field, v in value.items()
                        if field in defaults[key] and v != defaults[key][field]
                        and not (key == "budget" and field in {"name", *ENV_STEP_DERIVED})]
        elif value != defaults[key]:
            changed.append(f"{key}={value}")
    return ", ".join(changed) or "defaults"


def rows(folders) -> list[list[str]]:
    table = []
    for folder in folders:
        run = load_run(folder)
        table.append([fmt.format(run[source][key]) if key in run[source] else "-"
                      for _, source, key, fmt in COLUMNS])
    return table


def markdown(folders) -> str:
    return markdown_table([c[0] for c in COLUMNS], rows(folders))


def csv_text(folders) -> str:
    return csv_table([c[0] for c in COLUMNS], rows(folders))
