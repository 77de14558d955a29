"""Regression against stored golden rollouts, per task and installed simulator version.

The rollout itself (seed, actions, what is recorded) and the tolerances live in
``tests/golden/regenerate.py``; regenerate with ``.venv/bin/python -m tests.golden.regenerate``.
"""

from __future__ import annotations

import json

import pytest

import tests.golden.regenerate as golden_module
from sims.goal_env import SIMULATORS
from tests.golden.regenerate import (
    COMMAND,
    GoldenMissing,
    compare,
    golden_path,
    load_golden,
    main,
    rollout,
    sim_version,
)
from tests.helpers import TASKS

CHEAPEST_TASK = "reach" if "reach" in TASKS else TASKS[0]


@pytest.mark.parametrize("task,sim", [pytest.param(t, s, id=f"{t}-{s}") for t in TASKS for s in SIMULATORS])
def test_rollout_matches_the_golden_for_this_simulator_version(task, sim):
    try:
        golden = load_golden(task, sim)
    except GoldenMissing as err:
        pytest.fail(str(err), pytrace=False)
    problems = compare(golden, rollout(task, sim))
    assert not problems, (
        f"{task} in {sim} {sim_version(sim)} no longer reproduces {golden_path(task, sim)}:\n  "
        + "\n  ".join(problems)
        + f"\nIf the change is intended, regenerate: {COMMAND} --task {task} --sim {sim}"
    )


@pytest.mark.parametrize("sim", SIMULATORS)
def test_an_upgraded_simulator_fails_loudly_with_the_regenerate_command(monkeypatch, sim):
    real = sim_version(sim)
    monkeypatch.setattr(golden_module, "sim_version", lambda s: f"{real}-upgraded")
    with pytest.raises(GoldenMissing) as info:
        load_golden(CHEAPEST_TASK, sim)
    message = str(info.value)
    assert f"{real}-upgraded" in message and "is missing" in message, message
    assert f"{COMMAND} --sim {sim}" in message, f"the message does not say what to run: {message}"


def test_a_changed_task_file_asks_for_regeneration(tmp_path, monkeypatch):
    task = CHEAPEST_TASK
    stored = json.loads(golden_path(task, "pybullet").read_text())
    stale = golden_path(task, "pybullet", tmp_path)
    stale.parent.mkdir(parents=True)
    stale.write_text(json.dumps({**stored, "task_sha256": "0" * 64}))
    with pytest.raises(GoldenMissing, match=f"changed since its golden.*{COMMAND} --task {task}"):
        load_golden(task, "pybullet", tmp_path)


def test_compare_reports_a_changed_pose_and_a_changed_image():
    # the comparison itself can fail: perturb a rollout and it must say what moved
    golden = rollout(CHEAPEST_TASK, "pybullet")
    changed = json.loads(json.dumps(golden))
    changed["ee_path"][5][0] += 2e-4
    changed["last_frame"]["mean"][1] += 1.5
    problems = compare(golden, changed)
    assert any("end effector" in p and "step 5" in p for p in problems), problems
    assert any("last_frame per-channel mean" in p for p in problems), problems
    assert compare(golden, golden) == []


def test_regenerate_command_writes_the_same_golden_files(tmp_path):
    task = CHEAPEST_TASK
    assert main(["--task", task, "--sim", "pybullet", "--root", str(tmp_path)]) == 0
    written = golden_path(task, "pybullet", tmp_path)
    assert written.is_file(), f"the regenerate command did not write {written}"
    assert not list(written.parent.glob(".*.tmp")), "a temporary file was left behind"
    assert compare(load_golden(task, "pybullet"), load_golden(task, "pybullet", tmp_path)) == []
