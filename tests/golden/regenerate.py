"""Golden rollouts: one fixed episode per (task, simulator), stored per simulator version and machine kind.

    .venv/bin/python -m tests.golden.regenerate                      # every task, both simulators
    .venv/bin/python -m tests.golden.regenerate --task push --sim sapien

Each file ``tests/golden/<sim>/<sim version>/<machine kind>/<task>.json`` holds a fixed seed's episode
under a fixed, seeded action sequence (:func:`golden_actions`): every object's pose and the end
effector's position at every step, and the per-channel mean and standard deviation of the last frame
and of the goal image. ``tests/test_regression_golden.py`` replays the same rollout (the code below,
so there is one definition of it) and compares. The version folder names the installed simulator, so
an upgrade finds no folder and fails loudly until someone has looked at the change and regenerated.

Why a folder per machine kind: on one machine a rollout repeats bit for bit, but once objects touch,
the last-bit differences between kinds of CPU grow with every contact (on an AMD EPYC with AVX2,
PyBullet's ``push`` rollout matches the first goldens' machine exactly for 9 steps; at step 10, as
the finger starts to push the puck, the puck is 8e-9 m off, and at step 30 3.2 cm). No tolerance separates that from a
changed simulator, so a rollout passes when it reproduces the golden of *some* machine kind, within
TOLERANCES; a behaviour change reproduces none of them.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from importlib.metadata import version
from pathlib import Path

import numpy as np

from harness.machine import machine_description, machine_kind

GOLDEN_DIR = Path(__file__).resolve().parent
EPISODE_SEED = 2024
ACTION_SEED = 7
N_STEPS = 40
# Within one simulator version on one machine the rollout is bit-for-bit repeatable; the tolerances
# leave room for rounding differences that stay small (contact-free motion, images), not for
# behaviour changes. Contact-rich rollouts need a golden of their own per machine kind (see above).
TOLERANCES = {
    "position_m": 1e-4,  # object positions and the end-effector path
    "quaternion": 1e-4,  # object orientations (wxyz, unitless)
    "image_mean": 1.0,  # per-channel mean of a frame, uint8 levels
    "image_std": 1.0,  # per-channel standard deviation of a frame, uint8 levels
}
COMMAND = ".venv/bin/python -m tests.golden.regenerate"


def sim_version(sim: str) -> str:
    """The folder name for the installed simulator's version."""
    if sim == "pybullet":
        import pybullet

        return f"pybullet-{version('pybullet')}-api{pybullet.getAPIVersion()}"
    if sim == "sapien":
        return f"sapien-{version('sapien')}-mani_skill-{version('mani-skill')}"
    raise ValueError(f"unknown simulator {sim!r}")


# The machine kind the goldens first made in this repository came from; its CPU was not recorded.
UNRECORDED_MACHINE = "x86_64-cpu-not-recorded"


def version_dir(sim: str, root: Path = GOLDEN_DIR) -> Path:
    return root / sim / sim_version(sim)


def golden_path(task: str, sim: str, root: Path = GOLDEN_DIR, machine: str | None = None) -> Path:
    """Where the golden of ``task`` made on ``machine`` (default: this machine's kind) lives."""
    return version_dir(sim, root) / (machine or machine_kind()) / f"{task}.json"


class GoldenMissing(LookupError):
    """No usable golden for this task and simulator version; the message says what to run."""


def load_goldens(task: str, sim: str, root: Path = GOLDEN_DIR) -> dict[str, dict]:
    """The stored goldens of ``task`` for the installed ``sim`` version, by the machine kind they were
    made on; goldens of an older version of the task file are left out (raises GoldenMissing if none remain)."""
    from sims.scene import file_sha256
    from sims.tasks import resolve_task

    folder = version_dir(sim, root)
    if not folder.is_dir():
        raise GoldenMissing(
            f"no golden results for {sim} version {sim_version(sim)} ({folder} is missing): the "
            f"simulator was upgraded, or goldens were never made for it. Check what the new version "
            f"changes, then run: {COMMAND} --sim {sim}"
        )
    paths = sorted(folder.glob(f"*/{task}.json"))
    if not paths:
        raise GoldenMissing(f"no golden for task {task!r} in {folder}; run: {COMMAND} --task {task} --sim {sim}")
    current = file_sha256(resolve_task(task))
    goldens = {path.parent.name: json.loads(path.read_text()) for path in paths}
    fresh = {machine: golden for machine, golden in goldens.items() if golden.get("task_sha256") == current}
    if not fresh:
        raise GoldenMissing(
            f"{resolve_task(task)} changed since its goldens ({', '.join(map(str, paths))}) were made; if the "
            f"change is meant, run: {COMMAND} --task {task}"
        )
    return fresh


def _image_stats(image: np.ndarray) -> dict:
    pixels = image.reshape(-1, image.shape[-1]).astype(np.float64)
    return {"mean": pixels.mean(axis=0).tolist(), "std": pixels.std(axis=0).tolist()}


def golden_actions(env) -> np.ndarray:
    """The fixed action sequence: seeded noise on top of a heading towards the first goal target
    (the first object to move, or the end effector's goal), so that the episode makes contact and
    the golden covers pushing, not just the arm. Computed once from the reset episode: open loop."""
    rng = np.random.default_rng(ACTION_SEED)
    noise = rng.uniform(-1.0, 1.0, size=(N_STEPS, *env.action_space.shape))
    scene = env.scene
    first = scene.goal_targets[0]
    target = env.episode.goal[0][:2] if first == "ee" else np.array(env.episode.objects[first].position[:2])
    heading = np.zeros(env.action_space.shape)
    d = target - np.array(scene.robot.ee_start)
    heading[:2] = d / max(np.linalg.norm(d), 1e-9)
    if scene.robot.control == "ee_delta_xyz_gripper":
        heading[2] = -0.3  # and down towards the table
    return np.clip(0.7 * heading + 0.5 * noise, -1.0, 1.0).astype(np.float32)


def rollout(task: str, sim: str) -> dict:
    """The golden episode of ``task`` in ``sim``, in a fresh environment (no other episode's history)."""
    import sims
    from sims.scene import file_sha256
    from sims.tasks import resolve_task

    env = sims.make(task, sim=sim, obs_mode="rgb")
    try:
        obs, _ = env.reset(seed=EPISODE_SEED)
        actions = golden_actions(env)
        objects = {o.name: [] for o in env.scene.objects}
        ee_path, rewards = [], []

        def record():
            state = env.get_state()
            for name in objects:
                objects[name].append(state.objects[name][:7].tolist())
            ee_path.append(env.ee_position().tolist())

        record()
        goal_image = env.goal_image.copy()
        for a in actions:
            obs, reward, _, _, _ = env.step(a)
            rewards.append(float(reward))
            record()
        return {
            "task": task,
            "sim": sim,
            "sim_version": sim_version(sim),
            "task_sha256": file_sha256(resolve_task(task)),
            "episode_seed": EPISODE_SEED,
            "action_seed": ACTION_SEED,
            "n_steps": N_STEPS,
            "desired_goal": obs["desired_goal"].tolist(),
            "rewards": rewards,
            "objects": objects,
            "ee_path": ee_path,
            "last_frame": _image_stats(obs["observation"]),
            "goal_image": _image_stats(goal_image),
        }
    finally:
        env.close()


def compare(golden: dict, result: dict) -> list[str]:
    """What differs between a golden rollout and a fresh one beyond TOLERANCES (empty: all fine)."""
    problems = []

    def worst(a, b) -> tuple[float, int]:
        d = np.abs(np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64))
        d = d.reshape(len(d), -1).max(axis=1) if d.ndim > 1 else d
        return float(d.max()), int(d.argmax())

    if set(golden["objects"]) != set(result["objects"]):
        problems.append(f"objects {sorted(result['objects'])}, golden has {sorted(golden['objects'])}")
    for name in sorted(set(golden["objects"]) & set(result["objects"])):
        g, r = np.array(golden["objects"][name]), np.array(result["objects"][name])
        if g.shape != r.shape:
            problems.append(f"{name}: {r.shape[0]} poses, golden has {g.shape[0]}")
            continue
        dp, step = worst(g[:, :3], r[:, :3])
        if dp > TOLERANCES["position_m"]:
            problems.append(f"{name}: position {dp:.2e} m off the golden at step {step} ({r[step, :3]} vs {g[step, :3]})")
        dq, step = worst(g[:, 3:], r[:, 3:])
        if dq > TOLERANCES["quaternion"]:
            problems.append(f"{name}: orientation {dq:.2e} off the golden at step {step}")
    if len(golden["ee_path"]) != len(result["ee_path"]):
        problems.append(f"end-effector path of {len(result['ee_path'])} points, golden has {len(golden['ee_path'])}")
    else:
        de, step = worst(golden["ee_path"], result["ee_path"])
        if de > TOLERANCES["position_m"]:
            problems.append(f"end effector {de:.2e} m off the golden path at step {step}")
    if not np.allclose(golden["desired_goal"], result["desired_goal"], atol=1e-9):
        problems.append(f"goal {result['desired_goal']}, golden {golden['desired_goal']}")
    if golden["rewards"] != result["rewards"]:
        problems.append(f"rewards {result['rewards']} differ from the golden {golden['rewards']}")
    for frame in ("last_frame", "goal_image"):
        for stat in ("mean", "std"):
            dm = float(np.abs(np.array(golden[frame][stat]) - np.array(result[frame][stat])).max())
            if dm > TOLERANCES[f"image_{stat}"]:
                problems.append(
                    f"{frame} per-channel {stat} {np.round(result[frame][stat], 2).tolist()} vs golden "
                    f"{np.round(golden[frame][stat], 2).tolist()} (off by {dm:.2f} levels)"
                )
    return problems


def reproduced_by(goldens: dict[str, dict], result: dict) -> tuple[str | None, dict[str, list[str]]]:
    """The machine kind whose golden ``result`` reproduces (None: no kind's), and what differs from each."""
    problems = {machine: compare(golden, result) for machine, golden in goldens.items()}
    return next((machine for machine, found in problems.items() if not found), None), problems


def write_atomically(path: Path, data: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(data, fh, indent=1, sort_keys=True)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def regenerate(tasks, simulators, root: Path = GOLDEN_DIR) -> list[Path]:
    """Write this machine kind's golden of each task, and remove goldens made for an older task file
    (they can never pass again, on any machine)."""
    written = []
    for sim in simulators:
        for task in tasks:
            path = golden_path(task, sim, root)
            result = rollout(task, sim)
            write_atomically(path, {**result, "made_on": {**machine_description(), "python": sys.version.split()[0]}})
            written.append(path)
            print(f"wrote {path}", flush=True)
            for other in sorted(version_dir(sim, root).glob(f"*/{task}.json")):
                if other != path and json.loads(other.read_text()).get("task_sha256") != result["task_sha256"]:
                    other.unlink()
                    print(f"removed {other}: made for an older {task} task file", flush=True)
    return written


def main(argv=None) -> int:
    from sims.choices import SIMULATORS
    from sims.tasks import task_names

    parser = argparse.ArgumentParser(prog="python -m tests.golden.regenerate", description=__doc__.split("\n")[0])
    parser.add_argument("--task", action="append", choices=task_names(), help="a task (repeatable); default: all")
    parser.add_argument("--sim", action="append", choices=SIMULATORS, help="a simulator (repeatable); default: both")
    parser.add_argument("--root", type=Path, default=GOLDEN_DIR, help=argparse.SUPPRESS)  # for the tests
    args = parser.parse_args(argv)
    regenerate(args.task or task_names(), args.sim or list(SIMULATORS), args.root)
    return 0


if __name__ == "__main__":
    sys.exit(main())
