"""Regression against stored golden rollouts, per task, installed simulator version and machine kind.

The rollout itself (seed, actions, what is recorded), the tolerances and why there is a golden per
kind of machine live in ``tests/golden/regenerate.py``; regenerate with
``.venv/bin/python -m tests.golden.regenerate``.
"""

from __future__ import annotations

import json

import pytest

import tests.golden.regenerate as golden_module
from harness.machine import machine_kind
from sims.choices import SIMULATORS
from tests.golden.regenerate import (
    COMMAND,
    GoldenMissing,
    compare,
    golden_path,
    load_goldens,
    main,
    reproduced_by,
    rollout,
    sim_version,
)
from tests.helpers import TASKS

CHEAPEST_TASK = "reach" if "reach" in TASKS else TASKS[0]


@pytest.mark.parametrize("task,sim", [pytest.param(t, s, id=f"{t}-{s}") for t in TASKS for s in SIMULATORS])
def test_rollout_matches_the_golden_for_this_simulator_version(task, sim):
    try:
        goldens = load_goldens(task, sim)
    except GoldenMissing as err:
        pytest.fail(str(err), pytrace=False)
    machine, problems = reproduced_by(goldens, rollout(task, sim))
    here = machine_kind()
    advice = (
        f"This machine's kind ({here}) has a golden of its own, so the behaviour changed. If that is intended, "
        f"regenerate on each kind of machine: {COMMAND} --task {task} --sim {sim}"
        if here in goldens else
        f"No golden was made on this kind of machine ({here}) yet. If the code and {sim} are unchanged (check "
        f"that this test passes on a machine of a kind listed above), add this kind's: {COMMAND} --task {task} "
        f"--sim {sim}"
    )
    assert machine is not None, (
        f"{task} in {sim} {sim_version(sim)} reproduces none of its goldens:\n"
        + "\n".join(f"  {golden_path(task, sim, machine=m)}:\n    " + "\n    ".join(p) for m, p in problems.items())
        + f"\n{advice}"
    )


@pytest.mark.parametrize("sim", SIMULATORS)
def test_an_upgraded_simulator_fails_loudly_with_the_regenerate_command(monkeypatch, sim):
    real = sim_version(sim)
    monkeypatch.setattr(golden_module, "sim_version", lambda s: f"{real}-upgraded")
    with pytest.raises(GoldenMissing) as info:
        load_goldens(CHEAPEST_TASK, sim)
    message = str(info.value)
    assert f"{real}-upgraded" in message and "is missing" in message, message
    assert f"{COMMAND} --sim {sim}" in message, f"the message does not say what to run: {message}"


def test_a_changed_task_file_asks_for_regeneration(tmp_path):
    task = CHEAPEST_TASK
    stored = next(iter(load_goldens(task, "pybullet").values()))
    stale = golden_path(task, "pybullet", tmp_path)
    stale.parent.mkdir(parents=True)
    stale.write_text(json.dumps({**stored, "task_sha256": "0" * 64}))
    with pytest.raises(GoldenMissing, match=f"changed since its goldens.*{COMMAND} --task {task}"):
        load_goldens(task, "pybullet", tmp_path)
    # beside a current golden from another machine kind, the stale one is left out
    current = golden_path(task, "pybullet", tmp_path, machine="other-kind")
    current.parent.mkdir(parents=True)
    current.write_text(json.dumps(stored))
    assert list(load_goldens(task, "pybullet", tmp_path)) == ["other-kind"]


def test_a_rollout_passes_on_the_golden_of_any_machine_kind_and_fails_on_none():
    result = rollout(CHEAPEST_TASK, "pybullet")
    elsewhere = json.loads(json.dumps(result))
    elsewhere["ee_path"][12][1] += 3e-3  # another machine kind's rounding, grown through contact
    assert reproduced_by({"kind-a": elsewhere, "kind-b": result}, result)[0] == "kind-b"
    machine, problems = reproduced_by({"kind-a": elsewhere}, result)
    assert machine is None and any("step 12" in p for p in problems["kind-a"]), problems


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
    new = json.loads(written.read_text())
    assert new["made_on"]["kind"] == machine_kind() == written.parent.name
    assert reproduced_by(load_goldens(task, "pybullet"), new)[0] is not None


def test_the_machine_kind_names_architecture_vendor_and_widest_vector_unit():
    amd = {"vendor_id": "AuthenticAMD", "model name": "AMD EPYC", "flags": "fpu sse4_2 avx fma avx2 bmi2"}
    assert machine_kind(amd, "x86_64") == "x86_64-AuthenticAMD-avx2"
    intel = {"vendor_id": "GenuineIntel", "flags": "sse4_2 avx avx2 avx512f avx512bw"}
    assert machine_kind(intel, "x86_64") == "x86_64-GenuineIntel-avx512f"
    arm = {"CPU implementer": "0x41", "Features": "fp asimd evtstrm aes"}
    assert machine_kind(arm, "aarch64") == "aarch64-implementer0x41-asimd"
    assert machine_kind({}, "riscv64") == "riscv64-unknown-scalar"
