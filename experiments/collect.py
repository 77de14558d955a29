"""Results as data: the small CSV tables under ``results/``, collected from run folders and from
what the experiment scripts print. It trains nothing and writes nothing in the folders it reads.

Question: what did a study's runs and probes measure, as one table a script can read (``replan-bench
report`` prints the same run numbers formatted for Markdown)? Answer: the tables listed in
``results/README.md``, each made by one of these commands (the run folders were kept under
``benchmarks/results/`` in git up to commit 4aab716: ``git archive 4aab716 benchmarks/results | tar -x``,
run in the repository root, puts them back in place):

    .venv/bin/python experiments/collect.py runs --root benchmarks/results FOLDER ... \\
        --csv results/runs_replan_quick.csv --goals-csv results/goals_replan_quick.csv \\
        --evals-csv results/evals_replan_quick.csv
    .venv/bin/python experiments/collect.py lines FILE.jsonl ... --csv results/drm_discovery_probe.csv
    .venv/bin/python experiments/collect.py td3-her DIR ... --root benchmarks/results \\
        --csv results/td3_her_state.csv --curves-csv results/td3_her_state_curves.csv

``runs``: one row per run folder, columns in order:

* ``run``: the folder, relative to ``--root``;
* a folder stopped before any evaluation and never diagnosed, which ``replan-bench report``
  refuses, is listed with what it has (config, representation, provenance);
* what ``studies.report.load_run`` reads (``eval.json``, or for a run stopped early the last
  evaluation in ``metrics.jsonl``), raw: method, task, sim, seed, budget, success_rate,
  final_distance, env_steps, epochs, wall_min; from ``eval.json``'s per-goal lists,
  ``start_distance`` (mean: what a policy that never moves the object ends with; for runs from
  before ``eval.json`` kept it, found from the goal seeds as ``replan-bench compare`` does,
  ``studies.compare.goal_start_distances``) and ``goals_closer_1cm`` (goals whose final distance
  is at least 1 cm below their start distance);
* ``ms_per_env_step:STAGE``: the run's time per RL env step by stage (``eval.json``'s
  ``ms_per_env_step``; ``total`` is their sum), where the run recorded it;
* every key of the runs' ``diagnose.json`` (``studies/diagnose.py``), raw;
* as ``replan-bench report`` reads them: ``latent_scaling``, ``exploration_object_starts`` (a
  folder that predates either ran with ``none`` and ``task``), ``drm_from`` (where a DRM started,
  ``provenance.json``'s ``drm_init``), ``drm_overrides``; then the DRM's ``representation.json``
  record (``drm/...``: cells on, object prototypes, restarts made);
* ``config:FIELD`` for every config field (dotted, e.g. ``config:drm.sigma``) on which some run of
  the set differs from ``harness.config.build_config`` for its method, task, sim, seed and budget
  today; a folder that predates a field leaves it empty;
* provenance: ``code_commit`` (``provenance.json``'s ``git_commit``; ``+dirty``: the checkout had
  uncommitted changes), ``code_commit_date`` (that commit's date, from git), ``results_committed``
  (the date the folder's ``eval.json`` or ``diagnose.json``, failing those its
  ``representation.json`` or ``metrics.jsonl``, first entered git), ``machine``,
  ``cpu_kind`` (recorded since 2026-12-19; a run repeats bit for bit only on one kind), ``torch``.

``--goals-csv``: one row per (run, evaluation goal) of the runs with per-goal results: the goal's
reset seed, start and final object-goal distance, success. ``--evals-csv``: one row per (run,
evaluation during training), from ``metrics.jsonl`` (what ``replan-bench compare``'s learning
curves plot): epoch, env steps, success rate, mean final distance, and REM's logged held-out
accuracy at that epoch where the method has a REM. ``--epochs-csv``: one row per (run, epoch), from
``metrics.jsonl``: env steps and every ``charts/`` and ``train/`` value logged that epoch (plans,
subgoals reached, REM accuracy, moved-object share, curiosity bonus, training success); with
``--epochs-block N``, their means per run and N env steps instead.

``lines``: JSON lines (what ``drm_discovery_probe.py``, ``rem_ceiling.py`` and the other probes
print, one line per measurement) as one CSV, the union of their fields as columns, a ``file``
column naming each line's source file and list values as JSON.

``td3-her``: the ``results.json`` that ``experiments/td3_her_reach.py`` writes, one row per
(results folder, method, seed) with the run's settings, final and best evaluation, how many
evaluations reached a goal, wall-clock, the code commit and the command (``config.command``);
``--curves-csv`` adds every evaluation of every seed (episodes, env steps, success, final distance).
``benchmarks``: the JSON that pytest-benchmark writes (``--benchmark-json=FILE``), one row per
benchmark: the file, its test and parameters, mean / median / standard deviation in milliseconds,
rounds, calls per second, ``extra_info``, and two ratios of the mean to the fastest mean in the same
file (whose benchmarks ran in one process on one machine, so these are the numbers to read):
``ratio_in_test``, among the same test function's parameters (e.g. ours / gemm_floor), and
``ratio_in_params``, among the tests run with the same parameters (e.g. env step / raw step);
then when it ran, the CPU and its cores (``machine_info``) and the commit it ran at.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
from pathlib import Path

CLOSER_M = 0.01
EVAL_KEYS = ["method", "task", "sim", "seed", "budget", "success_rate", "final_distance", "start_distance",
             "goals_closer_1cm", "goals", "env_steps", "epochs", "wall_min"]
PROVENANCE_KEYS = ["code_commit", "code_commit_date", "results_committed", "machine", "cpu_kind", "torch"]


def _cell(value):
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, (list, dict)):
        return json.dumps(value)
    return value


def write_csv(path, header: list[str], rows: list[dict]) -> None:
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, header, lineterminator="\n")
        writer.writeheader()
        writer.writerows({k: _cell(v) for k, v in row.items() if v is not None} for row in rows)
    print(f"wrote {path}: {len(rows)} rows, {len(header)} columns")


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        return ""


def commit_date(commit: str | None) -> str:
    return _git("log", "-1", "--format=%cs", commit.removesuffix("+dirty")) if commit else ""


def first_committed(paths) -> str:
    dates = [line for path in paths for line in _git("log", "--diff-filter=A", "--format=%cs", "--", str(path)).splitlines()]
    return min(dates) if dates else ""


def _relative(path: Path, root: str) -> str:
    return str(path.relative_to(root)) if path.is_relative_to(root) else str(path)


def _add(keys: list[str], key: str) -> None:
    if key not in keys:
        keys.append(key)


# -- runs ------------------------------------------------------------------------------------------

def _flatten(data: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in data.items():
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{prefix}{key}."))
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def config_differences(config: dict) -> dict:
    """{dotted field: the run's value} where a run's config.yaml differs from today's defaults."""
    import yaml

    from harness.config import BUDGETS, build_config, config_to_yaml

    budget = str(config["budget"]["name"]).split("+")[0]
    if budget not in BUDGETS:
        return {}
    defaults = _flatten(yaml.safe_load(config_to_yaml(build_config(
        config["method"], config["task"], config["sim"], config["seed"], budget, num_envs=config.get("num_envs", 1)))))
    return {key: value for key, value in _flatten(config).items()
            if key in defaults and value != defaults[key] and key not in ("num_envs", "budget.name")}


def stopped_early(folder: Path) -> dict:
    """A run stopped before its first evaluation and not measured by ``replan-bench diagnose``
    (``report`` refuses it): its config, and its budget marked with the epoch it stopped at."""
    import yaml

    config = yaml.safe_load((folder / "config.yaml").read_text())
    last = json.loads((folder / "metrics.jsonl").read_text().splitlines()[-1])
    result = {"method": config["method"], "task": Path(config["task"]).stem, "sim": config["sim"], "seed": config["seed"],
              "budget": f"{config['budget']['name']}, stopped at epoch {last['epoch']}/{config['budget']['epochs']} "
                        "(not evaluated, not diagnosed)",
              "env_steps": last.get("env_steps"), "wall_min": last["wall_s"] / 60 if "wall_s" in last else None}
    from studies.report import drm_overrides

    provenance = json.loads((folder / "provenance.json").read_text()) if (folder / "provenance.json").is_file() else {}
    source = provenance.get("drm_init")
    drm_from = f"{source['task']}, {source['sim']}, s{source['seed']}" if source else "scratch"
    return {"eval": result, "diagnose": {}, "config": {**config, "drm_from": drm_from, "drm_overrides": drm_overrides(config)}}


def cmd_runs(args) -> None:
    import yaml

    from studies.compare import goal_start_distances
    from studies.report import ReportError, load_run

    rows, goal_rows, eval_rows, diagnose_keys, repr_keys, diff_keys, time_keys = [], [], [], [], [], [], []
    epoch_rows, epoch_keys = [], ["run", "epoch", "env_steps"]
    for folder in map(Path, args.folders):
        try:
            loaded = load_run(folder)
        except ReportError:  # stopped before any evaluation and never diagnosed: what it has
            loaded = stopped_early(folder)
        result, diagnose, config = loaded["eval"], loaded["diagnose"], loaded["config"]
        row = {"run": _relative(folder, args.root), **{k: result.get(k) for k in EVAL_KEYS}}
        finals, starts = result.get("final_distances"), None
        if finals and "seeds" in result:
            found = goal_start_distances(result, folder)
            starts = None if found is None else [float(v) for v in found]
        if finals:
            row["goals"] = len(finals)
            for i, final in enumerate(finals):
                goal_rows.append({"run": row["run"], "method": result["method"], "task": result["task"],
                                  "sim": result["sim"], "seed": result["seed"], "goal": i,
                                  "reset_seed": result["seeds"][i] if "seeds" in result else None,
                                  "start_distance": starts[i] if starts else None, "final_distance": final,
                                  "success": result["success"][i] if "success" in result else None})
        if starts and finals:
            row["start_distance"] = sum(starts) / len(starts)
            row["goals_closer_1cm"] = sum(f <= s - CLOSER_M for s, f in zip(starts, finals))
        for stage, ms in (result.get("ms_per_env_step") or {}).items():
            row[f"ms_per_env_step:{stage}"] = ms
            _add(time_keys, f"ms_per_env_step:{stage}")
        for key, value in diagnose.items():
            if key not in ("task", "sim", "spearman", "reward_parts"):  # the last two: report's formatted pairs
                row[key] = value
                _add(diagnose_keys, key)
        for key in ("latent_scaling", "exploration_object_starts", "drm_from", "drm_overrides"):
            row[key] = config.get(key, "")
        representation = result.get("representation") or (
            json.loads((folder / "representation.json").read_text()) if (folder / "representation.json").is_file() else {})
        for key, value in representation.items():
            row[key] = value
            _add(repr_keys, key)
        for key, value in config_differences(yaml.safe_load((folder / "config.yaml").read_text())).items():
            row[f"config:{key}"] = value
            _add(diff_keys, f"config:{key}")
        provenance = json.loads((folder / "provenance.json").read_text()) if (folder / "provenance.json").is_file() else {}
        row.update(code_commit=provenance.get("git_commit", ""), code_commit_date=commit_date(provenance.get("git_commit")),
                   results_committed=(first_committed([folder / "eval.json", folder / "diagnose.json"])
                                      or first_committed([folder / "representation.json", folder / "metrics.jsonl"])),
                   machine=provenance.get("machine", ""), cpu_kind=provenance.get("cpu", {}).get("kind", ""),
                   torch=provenance.get("versions", {}).get("torch", ""))
        rows.append(row)
        metrics = folder / "metrics.jsonl"
        for line in (metrics.read_text().splitlines() if metrics.is_file() else []):
            point = json.loads(line) if line.strip() else {}
            logged = {k: v for k, v in point.items() if k.startswith(("charts/", "train/"))}
            if logged:
                epoch_rows.append({"run": row["run"], "epoch": point.get("epoch"), "env_steps": point.get("env_steps"),
                                   **logged})
                for key in logged:
                    _add(epoch_keys, key)
            if "eval/success_rate" in point:
                eval_rows.append({"run": row["run"], "method": result["method"], "task": result["task"],
                                  "sim": result["sim"], "seed": result["seed"], "epoch": point.get("epoch"),
                                  "env_steps": point.get("env_steps"), "success_rate": point["eval/success_rate"],
                                  "final_distance": point.get("eval/final_distance"),
                                  "rem_accuracy_heldout": point.get("charts/rem_accuracy_heldout")})
    write_csv(args.csv, ["run", *EVAL_KEYS, *time_keys, *diagnose_keys, "latent_scaling", "exploration_object_starts", "drm_from",
                         "drm_overrides", *repr_keys, *diff_keys, *PROVENANCE_KEYS], rows)
    if args.goals_csv:
        write_csv(args.goals_csv, list(goal_rows[0]), goal_rows)
    if args.evals_csv:
        write_csv(args.evals_csv, list(eval_rows[0]), eval_rows)
    if args.epochs_csv:
        write_csv(args.epochs_csv, epoch_keys, block_means(epoch_rows, args.epochs_block) if args.epochs_block else epoch_rows)


def block_means(epoch_rows: list[dict], block: int) -> list[dict]:
    """Per run, the mean of each logged value over the epochs in each ``block`` env steps
    ((0, block], (block, 2 block], ...); ``epoch`` is the block's last epoch, ``env_steps`` its end."""
    groups: dict[tuple, list[dict]] = {}
    for row in epoch_rows:
        end = -(-int(row["env_steps"]) // block) * block
        groups.setdefault((row["run"], end), []).append(row)
    means = []
    for (run, end), rows in groups.items():
        mean = {"run": run, "epoch": rows[-1]["epoch"], "env_steps": end}
        for key in {k for r in rows for k in r} - {"run", "epoch", "env_steps"}:
            values = [r[key] for r in rows if isinstance(r.get(key), (int, float))]
            if values:
                mean[key] = round(sum(values) / len(values), 4)
        means.append(mean)
    return means


# -- lines -----------------------------------------------------------------------------------------

def cmd_lines(args) -> None:
    rows, keys = [], ["file"]
    for path in map(Path, args.files):
        for line in path.read_text().splitlines():
            if line.strip():
                row = {"file": path.name, **json.loads(line)}
                rows.append(row)
                for key in row:
                    _add(keys, key)
    write_csv(args.csv, keys, rows)


# -- td3-her ---------------------------------------------------------------------------------------

SETTINGS = ["task", "sim", "episodes", "env_steps", "warmup_episodes", "updates_per_episode", "random_action_p",
            "eval_every", "sb3_normalize"]


def cmd_td3_her(args) -> None:
    rows, curves = [], []
    for folder in map(Path, args.folders):
        data = json.loads((folder / "results.json").read_text())
        config, versions = data["config"], data["versions"]
        for method, seeds in data["runs"].items():
            for seed, run in seeds.items():
                curve = run["curve"]
                goals = len(config["eval_episode_seeds"])
                row = {"results": _relative(folder, args.root), "method": method, "seed": int(seed),
                       **{k: config.get(k) for k in SETTINGS}, "eval_goals": goals, "evaluations": len(curve),
                       "final_success": curve[-1]["success"], "final_distance": curve[-1].get("final_distance"),
                       "best_success": max(p["success"] for p in curve),
                       "evaluations_with_success": sum(p["success"] > 0 for p in curve),
                       "mean_success_over_curve": sum(p["success"] for p in curve) / len(curve),
                       "train_min": run["train_seconds"] / 60, "gradient_steps": run.get("gradient_steps"),
                       "code_commit": versions.get("git_commit"), "code_commit_date": commit_date(versions.get("git_commit")),
                       "results_committed": first_committed([folder / "results.json"]),
                       "stable_baselines3": versions.get("stable_baselines3"), "torch": versions.get("torch"),
                       "command": config.get("command")}
                if row["random_action_p"] is None:  # results from before the option: none
                    row["random_action_p"] = 0.0
                if row["updates_per_episode"] is None:  # the default: one per env step
                    row["updates_per_episode"] = config["horizon"]
                rows.append(row)
                curves += [{"results": row["results"], "method": method, "seed": int(seed), **point} for point in curve]
    write_csv(args.csv, list(rows[0]), rows)
    if args.curves_csv:
        write_csv(args.curves_csv, ["results", "method", "seed", "episodes", "env_steps", "success", "final_distance"],
                  curves)


# -- benchmarks ------------------------------------------------------------------------------------

def cmd_benchmarks(args) -> None:
    rows = []
    for path in map(Path, args.files):
        data = json.loads(path.read_text())
        machine, commit = data.get("machine_info", {}), data.get("commit_info", {})
        benches = [(b, b["name"].split("[")[0], json.dumps(b.get("params") or {})) for b in data["benchmarks"]]
        fastest: dict[tuple, float] = {}
        for bench, test, params in benches:
            for key in (("test", test), ("params", params)):
                fastest[key] = min(fastest.get(key, float("inf")), bench["stats"]["mean"])
        for bench, test, params in benches:
            stats = bench["stats"]
            rows.append({"file": path.name, "test": test, "params": params,
                         "mean_ms": stats["mean"] * 1e3, "median_ms": stats["median"] * 1e3,
                         "stddev_ms": stats["stddev"] * 1e3, "rounds": stats["rounds"], "ops": stats["ops"],
                         "ratio_in_test": stats["mean"] / fastest[("test", test)],
                         "ratio_in_params": stats["mean"] / fastest[("params", params)],
                         "extra_info": json.dumps(bench.get("extra_info") or {}),
                         "datetime": data.get("datetime"), "cpu": machine.get("cpu", {}).get("brand_raw"),
                         "cores": machine.get("cpu", {}).get("count"), "code_commit": commit.get("id"),
                         "dirty": commit.get("dirty")})
    write_csv(args.csv, list(rows[0]), rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    p = sub.add_parser("runs", help="one row per run folder")
    p.add_argument("folders", nargs="+")
    p.add_argument("--root", default=".", help="the run column names folders relative to this")
    p.add_argument("--csv", required=True)
    p.add_argument("--goals-csv", help="also one row per (run, evaluation goal)")
    p.add_argument("--evals-csv", help="also one row per (run, evaluation during training)")
    p.add_argument("--epochs-csv", help="also one row per (run, epoch): its charts/ and train/ values")
    p.add_argument("--epochs-block", type=int, help="with --epochs-csv: one row per run and this many env steps, "
                                                    "the means of its epochs")
    p.set_defaults(func=cmd_runs)
    p = sub.add_parser("lines", help="JSON-lines files as one CSV")
    p.add_argument("files", nargs="+")
    p.add_argument("--csv", required=True)
    p.set_defaults(func=cmd_lines)
    p = sub.add_parser("td3-her", help="td3_her_reach.py's results.json files as one CSV")
    p.add_argument("folders", nargs="+", help="folders holding a results.json")
    p.add_argument("--root", default=".")
    p.add_argument("--csv", required=True)
    p.add_argument("--curves-csv", help="also every evaluation point")
    p.set_defaults(func=cmd_td3_her)
    p = sub.add_parser("benchmarks", help="pytest-benchmark JSON files as one CSV")
    p.add_argument("files", nargs="+")
    p.add_argument("--csv", required=True)
    p.set_defaults(func=cmd_benchmarks)
    args = parser.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
