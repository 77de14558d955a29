"""The ``replan-bench`` command line.

    replan-bench tasks                                   list every task file with its description
    replan-bench validate tasks/my_task.yaml             schema + both backends can build it
    replan-bench render --task pusher_1 --sim both --out scene.png
    replan-bench rollout --task pusher_1 --sim sapien --policy scripted --episodes 10 --video out.mp4
    replan-bench --sim sapien --task pick_place          train + evaluate REPlan (= replan-bench train ...)
    replan-bench diagnose runs/replan-push-pybullet-quick-s0   DRM/REM/planner measured on held-out episodes
    replan-bench transfer --task pusher_1 --train-sim pybullet --eval-sim sapien   robustness matrix
    replan-bench report runs/* --csv results.csv            a table of finished runs
    replan-bench compare --task pusher_1 --methods all --seeds 0 1 2   methods x seeds, table + curves
    replan-bench sweep --methods replan rig --tasks push pusher_1 --sims pybullet sapien --seeds 0 1 2
                                                         the grid, in parallel or on Ray; compare's tables

User errors (a malformed task file, an unknown task or simulator, a bad option) print one line
saying what is wrong and how to fix it, and exit with status 2; no traceback. Output files are
written atomically, so an interrupted command never leaves a half-written file behind.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path

from harness.budgets import BUDGETS
from harness.run_folder import default_run_folder
from rlcore.atomic import atomic_path
from rlcore.method import REPRESENTATIONS
from sims.choices import SIM_BACKEND_CHOICES, SIMULATORS, check_simulator

EXIT_USAGE = 2


class UserError(Exception):
    """A problem with the user's input; printed as one line, exit status 2."""


# ----------------------------------------------------------------------------------------------
REPRESENTATION_HELP = ("what the method learns from: images (the camera) or state (the true state: td3-her, and "
                       "replan, leap, ris on the positions; rig, dr-grl and the ablations refuse it); default: "
                       "the method's own")

def cmd_tasks(args) -> int:
    from sims.tasks import load_task, task_files

    rows = []
    for name, path in task_files().items():
        try:
            scene = load_task(path)
            rows.append((name, scene.robot.control, str(scene.horizon), scene.description))
        except ValueError as exc:
            rows.append((name, "-", "-", f"INVALID: {exc}"))
    width = max(len(r[0]) for r in rows) if rows else 4
    print(f"{'task':<{width}}  {'control':<20} {'horizon':>7}  description")
    for name, control, horizon, description in rows:
        print(f"{name:<{width}}  {control:<20} {horizon:>7}  {description}")
    return 0


def cmd_validate(args) -> int:
    import sims
    from sims.sampling import sample_episode
    from sims.scene import load_scene

    sims_to_check = list(sims.SIMULATORS) if args.sim == "both" else [args.sim]
    for path in args.paths:
        scene = load_scene(path)  # SceneError -> exit 2
        for seed in range(args.episodes):
            sample_episode(scene, seed)
        print(f"{path}: schema OK ({scene.name}: {len(scene.objects)} objects, {len(scene.obstacles)} obstacles); "
              f"{args.episodes} episodes sample")
        for sim in sims_to_check:
            env = sims.make(scene, sim=sim, obs_mode="rgb")
            try:
                env.reset(seed=0)
                env.step(env.action_space.sample() * 0)
            finally:
                env.close()
            print(f"{path}: {sim} builds, resets and steps OK")
    return 0


def _upscale(img, size: int = 256):
    import numpy as np

    factor = max(1, size // img.shape[0])
    return np.kron(img, np.ones((factor, factor, 1), dtype=img.dtype))


def cmd_render(args) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import sims

    sim_list = list(sims.SIMULATORS) if args.sim == "both" else [args.sim]
    _check_sims(sim_list)
    panels = []
    for sim in sim_list:
        env = sims.make(args.task, sim=sim, obs_mode="rgb", image_size=args.size)
        try:
            obs, _ = env.reset(seed=args.seed)
            panels.append((sim, obs["observation"], env.goal_image))
        finally:
            env.close()
    fig, axes = plt.subplots(len(panels), 2, figsize=(6, 3 * len(panels)), squeeze=False)
    for row, (sim, image, goal) in enumerate(panels):
        for col, (title, img) in enumerate(((f"{sim}: camera", image), (f"{sim}: goal", goal))):
            axes[row][col].imshow(img, interpolation="nearest")
            axes[row][col].set_title(f"{title} (seed {args.seed})", fontsize=9)
            axes[row][col].axis("off")
    fig.tight_layout()
    out = Path(args.out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=100, format=out.suffix.lstrip(".") or "png")
    plt.close(fig)
    print(f"wrote {out} ({', '.join(sim_list)}; task {args.task}, seed {args.seed}, {args.size}x{args.size})")
    return 0


def cmd_rollout(args) -> int:
    import numpy as np
    from tqdm import tqdm

    import sims
    from sims.experts import expert_for

    _check_sims([args.sim])
    env = sims.make(args.task, sim=args.sim, obs_mode="rgb", image_size=args.size)
    rng = np.random.default_rng(args.seed)
    frames = []
    results = []
    try:
        policy = expert_for(env) if args.policy == "scripted" else None
        for episode in tqdm(range(args.episodes), desc=f"{args.task} / {args.sim} / {args.policy}", unit="ep",
                            file=sys.stderr):
            obs, info = env.reset(seed=args.seed + episode)
            if policy is not None and hasattr(policy, "reset"):
                policy.reset()
            record = args.video is not None and episode < args.video_episodes
            steps = 0
            while True:
                if record:
                    frames.append(np.concatenate([_upscale(obs["observation"]), _upscale(env.goal_image)], axis=1))
                if policy is None:
                    action = rng.uniform(-1, 1, size=env.action_space.shape).astype(np.float32)
                else:
                    action = policy(obs)
                obs, reward, terminated, truncated, info = env.step(action)
                steps += 1
                if terminated or truncated:
                    break
            results.append((args.seed + episode, bool(info["is_success"]), info["object_goal_distance"], steps))
    finally:
        env.close()
    print(f"\n{'seed':>6} {'success':>8} {'final distance (m)':>19} {'steps':>6}")
    for seed, success, distance, steps in results:
        print(f"{seed:>6} {'yes' if success else 'no':>8} {distance:>19.4f} {steps:>6}")
    rate = 100.0 * sum(r[1] for r in results) / len(results)
    mean_distance = float(np.mean([r[2] for r in results]))
    print(f"\n{args.task} / {args.sim} / {args.policy}: success {rate:.1f}% over {len(results)} episodes, "
          f"mean final distance {mean_distance:.4f} m")
    if args.video is not None and frames:
        import imageio.v2 as imageio

        out = Path(args.video)
        with atomic_path(out) as tmp:
            imageio.mimwrite(tmp, frames, fps=20, format="FFMPEG" if out.suffix == ".mp4" else None, macro_block_size=1)
        print(f"wrote {out} ({len(frames)} frames: camera | goal)")
    return 0


def cmd_experts(args) -> int:
    """Scripted experts' success over seeded episodes, per task and simulator -> Markdown table."""
    import datetime
    import json
    import platform
    from importlib.metadata import version

    from tqdm import tqdm

    import sims
    from sims.experts import evaluate_expert, expert_for

    task_list = args.tasks or sims.task_names()
    sim_list = args.sims or list(sims.SIMULATORS)
    _check_sims(sim_list)
    seeds = list(range(args.seed, args.seed + args.episodes))
    rows = []
    with tqdm(total=len(task_list) * len(sim_list) * len(seeds), desc="expert episodes", unit="ep",
              file=sys.stderr) as bar:
        for task in task_list:
            for sim in sim_list:
                env = sims.make(task, sim=sim, obs_mode="state")
                try:
                    results = evaluate_expert(env, seeds, policy=expert_for(env), on_episode=lambda _: bar.update())
                finally:
                    env.close()
                rate = 100.0 * sum(r["success"] for r in results) / len(results)
                mean_distance = sum(r["final_distance"] for r in results) / len(results)
                rows.append({"task": task, "sim": sim, "episodes": len(results), "success_pct": rate,
                             "mean_final_distance_m": mean_distance})
    stamp = datetime.date.today().isoformat()
    header = (f"Scripted experts, {args.episodes} seeded episodes (seeds {seeds[0]}-{seeds[-1]}) per task and "
              f"simulator, on {platform.machine()} ({os.cpu_count()} cores), by "
              f"`replan-bench experts --episodes {args.episodes}` "
              f"(pybullet {version('pybullet')}, sapien {version('sapien')}, mani-skill {version('mani-skill')}).")
    from studies.tables import markdown_table

    table = header + "\n\n" + markdown_table(
        ["task", "simulator", "episodes", "success", "mean final distance (m)"],
        [[r["task"], r["sim"], r["episodes"], f"{r['success_pct']:.1f}%", f"{r['mean_final_distance_m']:.4f}"] for r in rows])
    print(table)
    if args.out:
        out = Path(args.out)
        with atomic_path(out) as tmp:
            tmp.write_text(json.dumps({"generated": stamp, "rows": rows}, indent=2))
        print(f"wrote {out}")
    if args.update_readme:
        _replace_section(Path(args.update_readme), "experts", table)
        print(f"updated the experts table in {args.update_readme}")
    return 0


def _section_markers(path: Path, name: str) -> tuple[str, str, str]:
    """The file's text and the section's begin/end markers; a UserError when the file or a marker is missing."""
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    if not path.is_file():
        raise UserError(f"{path} does not exist; --update-readme needs a file holding '{begin}' ... '{end}'")
    text = path.read_text()
    if begin not in text or end not in text:
        raise UserError(f"{path} has no '{begin}' ... '{end}' markers to replace")
    return text, begin, end


def _replace_section(path: Path, name: str, body: str) -> None:
    text, begin, end = _section_markers(path, name)
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    with atomic_path(path) as tmp:
        tmp.write_text(f"{head}{begin}\n{body}\n{end}{tail}")


def _check_sims(sim_list):
    for sim in sim_list:
        try:
            check_simulator(sim)
        except ValueError as exc:
            raise UserError(f"{exc} (or 'both')") from None


def _overrides(args, load_overrides) -> dict | None:
    """The run config overrides of ``--config`` and ``--representation`` (which wins)."""
    overrides = load_overrides(args.config) if args.config else None
    if getattr(args, "representation", None):
        overrides = {**(overrides or {}), "representation": args.representation}
    return overrides


def _all_methods(args) -> list[str]:
    """``--methods all``: every registered method, or those that learn from ``--representation``."""
    from harness.methods import METHOD_INFO

    return [name for name, info in METHOD_INFO.items()
            if args.representation is None or args.representation in info.representations]


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {value}")
    return value


def cmd_train(args) -> int:
    from harness.config import build_config, load_overrides
    from harness.train import train

    _check_sims([args.sim])
    from sims.tasks import load_task

    load_task(args.task)  # an unknown task or a malformed file fails here, before anything is written
    overrides = _overrides(args, load_overrides)
    if args.sim_backend:
        overrides = {**(overrides or {}), "sim_backend": args.sim_backend}
    config = build_config(args.method, args.task, args.sim, args.seed, args.budget, args.num_envs, overrides)
    out = args.out or str(default_run_folder(config))
    result = train(config, out, resume=args.resume, progress=not args.no_progress, threads=args.threads)
    print(f"\n{'method':<10} {'task':<12} {'sim':<9} {'seed':>4} {'success':>8} {'final dist (m)':>15} "
          f"{'env steps':>10} {'wall (s)':>9}")
    print(f"{result['method']:<10} {Path(result['task']).stem:<12} {result['sim']:<9} {result['seed']:>4} "
          f"{100 * result['success_rate']:>7.1f}% {result['final_distance']:>15.4f} {result['env_steps']:>10} "
          f"{result['wall_s']:>9.0f}")
    if result.get("ms_per_env_step"):
        from rlcore.stage_timer import format_breakdown

        print(f"RL epochs, {format_breakdown(result['ms_per_env_step'])}")
    print(f"run folder: {out} (evaluation on {result['goals']} fixed goals)")
    return 0


def cmd_diagnose(args) -> int:
    from studies.diagnose import SCORE_NAMES, diagnose_run

    scores = diagnose_run(args.run, episodes=args.episodes, grid=args.grid)
    print(f"{Path(scores['task']).stem} ({scores['sim']}), {scores.get('heldout_images', 0)} held-out images, "
          f"{scores.get('policy_episodes', 0)} policy episodes:")
    for key, meaning in SCORE_NAMES.items():
        if key in scores:
            print(f"  {key:<30} {scores[key]:8.4f}  {meaning}")
    print(f"wrote {Path(args.run) / 'diagnose.json'} and the figures in {Path(args.run) / 'figures'}")
    return 0


def cmd_compare(args) -> int:
    from harness.config import build_config, load_overrides
    from sims.tasks import load_task
    from studies.compare import CURVES, TABLE_CSV, TABLE_MD, run_all, write_comparison

    _check_sims([args.sim])
    load_task(args.task)
    methods = _all_methods(args) if args.methods == ["all"] else args.methods
    overrides = _overrides(args, load_overrides)
    for method in methods:  # every name and option checked before the first run starts
        build_config(method, args.task, args.sim, args.seeds[0], args.budget, args.num_envs, overrides)
    out = Path(args.out or f"runs/compare-{Path(args.task).stem}-{args.sim}-{args.budget}")
    section = args.section or f"compare-{Path(args.task).stem}-{args.sim}"
    if args.update_readme:  # a README without the markers fails now, not after hours of training
        _section_markers(Path(args.update_readme), section)
    run_all(out, methods, args.seeds, args.task, args.sim, args.budget, args.num_envs, overrides,
            progress=not args.no_progress, log=lambda line: print(line, file=sys.stderr))
    table = write_comparison(out, methods, args.seeds, f"{Path(args.task).stem} ({args.sim}, {args.budget} budget)")
    print(table)
    print(f"wrote {out / TABLE_MD}, {out / TABLE_CSV} and {out / CURVES}")
    if args.update_readme:
        command = (f"replan-bench compare --task {args.task} --sim {args.sim} --methods {' '.join(args.methods)} "
                   f"--seeds {' '.join(map(str, args.seeds))} --budget {args.budget} --out {out}"
                   + (f" --config {args.config}" if args.config else ""))
        body = (f"Generated by `{command}` from the runs' eval.json and metrics.jsonl (finished runs are read, "
                f"not rerun).\n\n{table}")
        _replace_section(Path(args.update_readme), section, body)
        print(f"updated the {section} table in {args.update_readme}")
    return 0


def _positive_number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text}")
    return value


_SIGTERM_EXIT: list[int] = []  # the exit status a SIGTERM asked for (Ray's wait turns it into SystemExit(1))


def _exit_on_sigterm(signum, frame):
    _SIGTERM_EXIT.append(128 + signum)
    raise SystemExit(128 + signum)


def cmd_sweep(args) -> int:
    import math

    from tqdm import tqdm

    from harness.config import build_config, load_overrides
    from sims.tasks import load_task
    from studies import sweep

    _check_sims(args.sims)
    for task in args.tasks:
        load_task(task)
    methods = _all_methods(args) if args.methods == ["all"] else args.methods
    methods, tasks, sims, seeds = (list(dict.fromkeys(names)) for names in (methods, args.tasks, args.sims, args.seeds))
    stems = [Path(task).stem for task in tasks]
    if len(set(stems)) < len(stems):
        raise UserError(f"two --tasks share a file name ({', '.join(tasks)}); each (task, sim) gets a folder "
                        "named after it: rename one")
    overrides = _overrides(args, load_overrides)
    for method in methods:  # every name and option checked before the first run starts
        for task in tasks:
            for sim in sims:
                build_config(method, task, sim, seeds[0], args.budget, args.num_envs, overrides)
    if args.executor == "local" and (args.address or args.gpus_per_run):
        raise UserError("--address and --gpus-per-run are for --executor ray")
    cpus_per_run = args.cpus_per_run or args.num_envs  # each of a run's environments is a process
    out = Path(args.out or f"runs/sweep-{args.budget}").resolve()
    if args.executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise UserError("--executor ray needs Ray: install the ray extra: pip install -e '.[ray]'") from None
        try:
            executor = sweep.RayExecutor(args.address, cpus_per_run, args.gpus_per_run or 0, args.workers)
        except ConnectionError as exc:
            raise UserError(f"cannot reach Ray at --address {args.address}: {exc}".splitlines()[0]) from None
    else:
        executor = sweep.LocalExecutor(args.workers or max(1, (os.cpu_count() or 1) // math.ceil(cpus_per_run)))
    runs = sweep.grid(methods, tasks, sims, seeds)
    print(f"[sweep] {len(runs)} runs ({len(methods)} methods x {len(tasks)} tasks x {len(sims)} simulators x "
          f"{len(seeds)} seeds, {args.budget} budget) into {out}, up to {executor.capacity} at a time "
          f"({args.executor})", file=sys.stderr)
    options = sweep.Options(str(out), args.budget, args.num_envs, overrides, os.getcwd())
    _SIGTERM_EXIT.clear()
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm)  # so that the runs are stopped too
    try:
        failed = sweep.run_grid(runs, options, executor, progress=not args.no_progress,
                                log=lambda line: tqdm.write(line, file=sys.stderr))
    except (KeyboardInterrupt, SystemExit):
        stopped = executor.stop()
        print(f"[sweep] stopped, and with it {stopped} running run(s), each at its last checkpoint; "
              "the same command resumes the grid", file=sys.stderr)
        if _SIGTERM_EXIT:
            raise SystemExit(_SIGTERM_EXIT[-1]) from None
        raise
    finally:
        signal.signal(signal.SIGTERM, previous)
        executor.close()
    table, missing = sweep.write_tables(out, methods, tasks, sims, seeds, args.budget)
    print(table)
    written = [out / sweep.SWEEP_MD] + ([out / sweep.SWEEP_CSV] if (out / sweep.SWEEP_CSV).is_file() else [])
    print(f"wrote {' and '.join(map(str, written))}, and comparison.md/.csv, learning_curves.png in each "
          "<task>-<sim> folder with a finished method")
    if failed:
        print(f"replan-bench sweep: {len(failed)} of {len(runs)} runs failed after a retry "
              f"({', '.join(a.run.name for a in failed)}); left out of the tables: {', '.join(missing)}",
              file=sys.stderr)
        return 1
    return 0


def cmd_report(args) -> int:
    from studies.report import ReportError, csv_text, markdown

    try:
        table = markdown(args.runs)
        if args.csv:
            with atomic_path(Path(args.csv)) as tmp:
                tmp.write_text(csv_text(args.runs))
    except ReportError as exc:
        raise UserError(str(exc)) from None
    command = "replan-bench report " + " ".join(args.runs)
    body = f"Generated by `{command}` from the run folders' eval.json and diagnose.json.\n\n{table}"
    print(body)
    if args.update_readme:
        _replace_section(Path(args.update_readme), args.section, body)
        print(f"updated the {args.section} table in {args.update_readme}")
    return 0


def cmd_transfer(args) -> int:
    import datetime

    from harness.config import build_config, load_overrides
    from sims.tasks import load_task
    from studies import transfer

    if args.pairs < 2:
        raise UserError(f"--pairs must be at least 2 (a linear map needs several paired states), got {args.pairs}")
    if args.episodes is not None and args.episodes < 2:
        raise UserError(f"--episodes must be at least 2 (the position probe fits on even episodes and measures "
                        f"on odd ones), got {args.episodes}")
    if args.update_readme:  # a README without the markers fails now, not after training and measuring
        _section_markers(Path(args.update_readme), args.section)
    if args.runs:
        given = [flag for flag, value in (("--task", args.task), ("--methods", args.methods),
                                          ("--train-sim", args.train_sim), ("--eval-sim", args.eval_sim),
                                          ("--both-directions", args.both_directions), ("--config", args.config))
                 if value]
        if given:
            raise UserError(f"--runs takes the task, method and simulator from each run's config.yaml; "
                            f"leave out {', '.join(given)}")
        runs = [transfer.load_trained_run(folder) for folder in dict.fromkeys(args.runs)]
        directions = [(run, transfer.other_sim(run.config.sim)) for run in runs]
        command = f"replan-bench transfer --runs {' '.join(args.runs)}"
    else:
        if not args.task:
            raise UserError("say what to measure: --task TASK [--train-sim SIM] (trains the run if needed), "
                            "or --runs FOLDER ...")
        train_sim = args.train_sim or "pybullet"
        _check_sims([train_sim, *([args.eval_sim] if args.eval_sim else [])])
        eval_sim = args.eval_sim or transfer.other_sim(train_sim)
        if eval_sim == train_sim:
            raise UserError(f"--train-sim and --eval-sim are both {train_sim}; transfer measures a run in the "
                            "other simulator")
        for task in args.task:
            load_task(task)
        methods = list(dict.fromkeys(args.methods or ["replan"]))
        overrides = load_overrides(args.config) if args.config else None
        sim_pairs = [(train_sim, eval_sim), *([(eval_sim, train_sim)] if args.both_directions else [])]
        planned = [(build_config(method, task, sim, args.seed, args.budget, args.num_envs, overrides), other)
                   for task in args.task for method in methods for sim, other in sim_pairs]  # all checked first
        on_state = sorted({c.method for c, _ in planned if c.representation != "images"})
        if on_state:
            raise UserError(f"{', '.join(on_state)} learns from the true state, not from images: transfer measures "
                            "image representations across renderers; choose image methods")
        directions = []
        for config, other in planned:
            folder = default_run_folder(config)
            print(f"[transfer] {config.method} on {Path(config.task).stem} ({config.sim}): "
                  f"{'finished run' if (folder / 'eval.json').is_file() else 'training'} in {folder}", file=sys.stderr)
            transfer.ensure_trained(config, folder, progress=not args.no_progress)
            directions.append((transfer.load_trained_run(folder), other))
        command = (f"replan-bench transfer --task {' '.join(args.task)} --train-sim {train_sim} --eval-sim {eval_sim}"
                   f"{' --both-directions' if args.both_directions else ''} --methods {' '.join(methods)} "
                   f"--budget {args.budget} --seed {args.seed}")
    keys = [(Path(run.config.task).stem, run.config.method, run.config.sim) for run, _ in directions]
    if len(set(keys)) < len(keys):
        raise UserError("two runs share a task, method and training simulator; the matrix has one column each")
    if args.pairs != transfer.PAIRS:
        command += f" --pairs {args.pairs}"
    if args.episodes is not None:
        command += f" --episodes {args.episodes}"
    first = directions[0][0].config
    tasks = "-".join(dict.fromkeys(stem for stem, _, _ in keys))
    out = Path(args.out or f"runs/transfer-{tasks}-{first.budget.name}-s{first.seed}")
    measurements = []
    for run, other in directions:
        print(f"[transfer] measuring {run.folder} in {other}", file=sys.stderr)
        measurements.append(transfer.measure_transfer(run, other, pairs=args.pairs, episodes=args.episodes,
                                                      figures=out, progress=not args.no_progress))
    m = measurements[0]
    header = (f"Generated {datetime.date.today().isoformat()} by `{command}`: each run measured in its own "
              f"simulator (in-sim) and in the other; representation rows on {m['labelled_frames']} frames of "
              f"{m['labelled_episodes']} held-out exploration episodes, policy rows on the run's {m['goals']} "
              f"evaluation goals, the alignment map fitted on K = {args.pairs} paired states. n/a: the metric "
              "does not apply to the method (or to the in-sim column).")
    body = transfer.write_transfer(out, measurements, header)
    print(body)
    print(f"wrote {out / transfer.TRANSFER_MD}, {transfer.TRANSFER_CSV}, {transfer.TRANSFER_JSON}, "
          f"{transfer.MATRIX_FIGURE} and the side-by-side images (pairs-*.png) in {out}")
    if args.update_readme:
        _replace_section(Path(args.update_readme), args.section, body)
        print(f"updated the {args.section} section of {args.update_readme}")
    return 0


def _add_train_options(p) -> None:
    p.add_argument("--task", required=True, help="task name (see `replan-bench tasks`) or YAML path")
    p.add_argument("--sim", default="pybullet", help="pybullet or sapien")
    p.add_argument("--method", default="replan")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--budget", default="quick", choices=list(BUDGETS))
    p.add_argument("--num-envs", type=_positive_int, default=1, help="environments collecting at once")
    p.add_argument("--representation", default=None, choices=list(REPRESENTATIONS),
                   help=REPRESENTATION_HELP)
    p.add_argument("--sim-backend", default=None, choices=list(SIM_BACKEND_CHOICES),
                   help="SAPIEN only: physx_cuda simulates all --num-envs in one process on a GPU; "
                        "physx_cpu one per worker process (default auto: physx_cuda where a GPU exists)")
    p.add_argument("--out", default=None, help="run folder (default runs/<method>-<task>-<sim>-<budget>-s<seed>)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--config", default=None, help="YAML file of config overrides (see harness/config.py)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--threads", type=_positive_int, default=1,
                   help="torch threads for the updates (default 1: one run per core; a run alone on the "
                        "machine can take every core)")
    p.set_defaults(func=cmd_train)


# ----------------------------------------------------------------------------------------------
class _Parser(argparse.ArgumentParser):
    def error(self, message):  # exit 2 with one line, like every other user error
        self.print_usage(sys.stderr)
        print(f"{self.prog}: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_USAGE)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="replan-bench", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    p = sub.add_parser("tasks", help="list every task file with a one-line description")
    p.set_defaults(func=cmd_tasks)

    p = sub.add_parser("validate", help="check task files against the schema and both backends")
    p.add_argument("paths", nargs="+", help="task YAML files")
    p.add_argument("--sim", default="both", choices=[*SIMULATORS, "both"])
    p.add_argument("--episodes", type=_positive_int, default=30, help="seeds to sample (checks the sampling rules)")
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("render", help="write the camera image and the goal image for one seed")
    p.add_argument("--task", required=True, help="task name (see `replan-bench tasks`) or YAML path")
    p.add_argument("--sim", default="both", help="pybullet, sapien or both")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size", type=int, default=64, choices=[64, 128], help="image size in pixels")
    p.add_argument("--out", default="scene.png")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("rollout", help="run episodes with a scripted or random policy")
    p.add_argument("--task", required=True)
    p.add_argument("--sim", default="pybullet")
    p.add_argument("--policy", default="scripted", choices=["scripted", "random"])
    p.add_argument("--episodes", type=_positive_int, default=10)
    p.add_argument("--seed", type=int, default=0, help="episode i uses seed + i")
    p.add_argument("--size", type=int, default=64, choices=[64, 128])
    p.add_argument("--video", default=None, help="write a video (camera | goal) of the first episodes here")
    p.add_argument("--video-episodes", type=_positive_int, default=3)
    p.set_defaults(func=cmd_rollout)

    p = sub.add_parser("experts", help="success of the scripted experts per task and simulator")
    p.add_argument("--tasks", nargs="*", default=None, help="default: every task")
    p.add_argument("--sims", nargs="*", default=None, help="default: pybullet sapien")
    p.add_argument("--episodes", type=_positive_int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="also write the numbers as JSON here")
    p.add_argument("--update-readme", default=None, metavar="README.md",
                   help="replace the table between <!-- experts:begin/end --> markers")
    p.set_defaults(func=cmd_experts)

    _add_train_options(sub.add_parser("train", help="train and evaluate a method (the default command)"))

    p = sub.add_parser("compare", help="train several methods x seeds on one task and compare them")
    p.add_argument("--task", required=True)
    p.add_argument("--sim", default="pybullet", help="pybullet or sapien")
    p.add_argument("--methods", nargs="+", default=["all"], help="method names, or all (default)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--budget", default="quick", choices=list(BUDGETS))
    p.add_argument("--num-envs", type=_positive_int, default=1)
    p.add_argument("--out", default=None, help="folder of the runs (default runs/compare-<task>-<sim>-<budget>)")
    p.add_argument("--representation", default=None, choices=list(REPRESENTATIONS),
                   help=REPRESENTATION_HELP)
    p.add_argument("--config", default=None, help="YAML overrides applied to every run")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--update-readme", default=None, metavar="README.md",
                   help="also replace the table between <!-- SECTION:begin/end --> markers")
    p.add_argument("--section", default=None,
                   help="marker name for --update-readme (default: compare-<task>-<sim>)")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("sweep", help="methods x tasks x simulators x seeds, in parallel or on Ray; compare's tables")
    p.add_argument("--methods", nargs="+", default=["all"], help="method names, or all (default)")
    p.add_argument("--tasks", nargs="+", required=True, help="task names or YAML paths")
    p.add_argument("--sims", nargs="+", default=list(SIMULATORS))
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--budget", default="quick", choices=list(BUDGETS))
    p.add_argument("--num-envs", type=_positive_int, default=1)
    p.add_argument("--representation", default=None, choices=list(REPRESENTATIONS),
                   help=REPRESENTATION_HELP)
    p.add_argument("--config", default=None, help="YAML overrides applied to every run")
    p.add_argument("--out", default=None, help="folder of the grid (default runs/sweep-<budget>)")
    p.add_argument("--executor", default="local", choices=["local", "ray"],
                   help="local: processes on this machine (default); ray: one Ray task per run")
    p.add_argument("--address", default=None,
                   help="Ray cluster to join (auto, host:port, ray://host:port); default: start Ray here")
    p.add_argument("--workers", type=_positive_int, default=None,
                   help="runs at once (default: CPUs / --cpus-per-run, of this machine or the Ray cluster)")
    p.add_argument("--cpus-per-run", type=_positive_number, default=None,
                   help="CPUs one run needs (default: --num-envs)")
    p.add_argument("--gpus-per-run", type=_positive_number, default=None, help="GPUs one run asks Ray for")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("report", help="a Markdown (and CSV) table of finished run folders")
    p.add_argument("runs", nargs="+", help="run folders")
    p.add_argument("--csv", default=None, help="also write the table as CSV here")
    p.add_argument("--update-readme", default=None, metavar="README.md",
                   help="replace the table between <!-- SECTION:begin/end --> markers")
    p.add_argument("--section", default="results", help="marker name for --update-readme (default: results)")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("diagnose", help="measure a trained run: DRM against ground truth, latent consistency, "
                                          "REM, subgoals (held-out episodes)")
    p.add_argument("run", help="a run folder written by `replan-bench train`")
    p.add_argument("--episodes", type=_positive_int, default=None, help="held-out episodes (default: the budget's)")
    p.add_argument("--grid", type=_positive_int, default=None, help="n x n sweep grid (default: the budget's)")
    p.set_defaults(func=cmd_diagnose)

    p = sub.add_parser("transfer", help="cross-simulator robustness: a run trained in one simulator measured "
                                          "in the other (rendering shift, physics shift, both, aligned)")
    p.add_argument("--task", nargs="+", default=None, help="task name(s) or YAML path(s)")
    p.add_argument("--train-sim", default=None, help="the simulator the run trains in (default pybullet)")
    p.add_argument("--eval-sim", default=None, help="the simulator it is measured in (default: the other one)")
    p.add_argument("--both-directions", action="store_true",
                   help="also the run trained in --eval-sim, measured in --train-sim")
    p.add_argument("--methods", nargs="+", default=None, help="methods in one table (default replan)")
    p.add_argument("--runs", nargs="+", default=None, metavar="FOLDER",
                   help="measure these run folders instead, each in the simulator it was not trained in")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--budget", default="quick", choices=list(BUDGETS),
                   help="budget of the runs (trained in runs/<method>-<task>-<sim>-<budget>-s<seed> if missing)")
    p.add_argument("--num-envs", type=_positive_int, default=1, help="environments of a run it trains")
    p.add_argument("--config", default=None, help="YAML overrides of the runs it trains")
    p.add_argument("--pairs", type=_positive_int, default=50, help="K paired states for the alignment map")
    p.add_argument("--episodes", type=_positive_int, default=None,
                   help="held-out exploration episodes for the representation rows (default: the budget's)")
    p.add_argument("--out", default=None, help="output folder (default runs/transfer-<tasks>-<budget>-s<seed>)")
    p.add_argument("--update-readme", default=None, metavar="README.md",
                   help="replace the matrix between <!-- SECTION:begin/end --> markers")
    p.add_argument("--section", default="transfer", help="marker name for --update-readme (default: transfer)")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=cmd_transfer)
    return parser



def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0].startswith("--") and argv[0] not in ("--help", "-h"):
        argv = ["train", *argv]  # `replan-bench --sim sapien --task pick_place` trains
    args = build_parser().parse_args(argv)
    from harness.config import ConfigError
    from harness.train import RunError
    from sims.scene import SceneError
    from sims.tasks import UnknownTaskError

    try:
        return args.func(args)
    except (SceneError, UnknownTaskError, UserError, ConfigError, RunError) as exc:
        print(f"replan-bench: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("replan-bench: interrupted; nothing half-written was kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
