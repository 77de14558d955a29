"""The `replan-bench` command line: what a user types and what they get back.

User errors exit with status 2 and print one line (no traceback); outputs are written atomically.
The subprocess tests run the installed console script, exactly as a user would.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import imageio.v2 as imageio
import pytest
import yaml

from cli.main import main
from sims.tasks import BUNDLED_TASKS_DIR, task_names

SCRIPT = shutil.which("replan-bench") or str(Path(sys.executable).parent / "replan-bench")


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([SCRIPT, *args], capture_output=True, text=True, timeout=300)


def _assert_user_error(result: subprocess.CompletedProcess, *words: str):
    assert result.returncode == 2, f"exit {result.returncode}, expected 2; stderr:\n{result.stderr}"
    assert "Traceback" not in result.stderr, f"a user error printed a traceback:\n{result.stderr}"
    message = result.stderr.strip().splitlines()[-1]
    for word in words:
        assert word in message, f"the error does not mention {word!r}: {message!r}"


def test_tasks_lists_every_task_file_with_its_description(capsys):
    assert main(["tasks"]) == 0
    out = capsys.readouterr().out
    for name in task_names():
        description = yaml.safe_load((BUNDLED_TASKS_DIR / f"{name}.yaml").read_text())["description"]
        assert name in out and description in out, f"`replan-bench tasks` misses {name!r}:\n{out}"


def test_a_task_added_to_an_extra_folder_is_listed(tmp_path, monkeypatch, capsys):
    data = yaml.safe_load((BUNDLED_TASKS_DIR / "push.yaml").read_text())
    data["name"], data["description"] = "my_push", "A user's own push task."
    (tmp_path / "my_push.yaml").write_text(yaml.safe_dump(data))
    monkeypatch.setenv("REPLAN_BENCH_TASKS", str(tmp_path))
    assert main(["tasks"]) == 0
    assert "my_push" in capsys.readouterr().out


def test_validate_accepts_a_good_file_in_both_backends(capsys):
    assert main(["validate", str(BUNDLED_TASKS_DIR / "push.yaml"), "--episodes", "3"]) == 0
    out = capsys.readouterr().out
    assert "schema OK" in out and "pybullet builds" in out and "sapien builds" in out, out


def test_validate_rejects_a_malformed_file_with_exit_2_and_one_line(tmp_path):
    data = yaml.safe_load((BUNDLED_TASKS_DIR / "push.yaml").read_text())
    data["objects"][0]["radius"] = -0.03
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump(data))
    _assert_user_error(run_cli("validate", str(bad)), str(bad), "objects[0].radius")


def test_unknown_task_and_unknown_simulator_exit_2_without_traceback():
    _assert_user_error(run_cli("render", "--task", "no_such_task", "--out", "/tmp/x.png"), "no_such_task", "known tasks")
    _assert_user_error(run_cli("rollout", "--task", "push", "--sim", "mujoco"), "mujoco", "pybullet")


def test_bad_option_exits_2():
    result = run_cli("rollout", "--task", "push", "--episodes", "0")
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr


def test_render_both_writes_one_png_with_both_simulators(tmp_path, capsys):
    out = tmp_path / "scene.png"
    assert main(["render", "--task", "push", "--sim", "both", "--out", str(out)]) == 0
    image = imageio.imread(out)
    assert image.ndim == 3 and image.shape[0] > 400 and image.shape[1] > 400, image.shape
    assert not list(tmp_path.glob(".scene*")), "a temporary file was left behind"


def test_render_does_not_overwrite_the_output_when_it_fails(tmp_path):
    out = tmp_path / "scene.png"
    out.write_bytes(b"keep me")
    assert main(["render", "--task", "no_such_task", "--out", str(out)]) == 2
    assert out.read_bytes() == b"keep me"


@pytest.mark.parametrize("policy", ["scripted", "random"])
def test_rollout_prints_a_success_table_and_writes_a_video(tmp_path, capsys, policy):
    video = tmp_path / "out.mp4"
    assert main(["rollout", "--task", "reach", "--sim", "pybullet", "--policy", policy, "--episodes", "2",
                 "--video", str(video), "--video-episodes", "1"]) == 0
    out = capsys.readouterr().out
    assert "success" in out and "over 2 episodes" in out, out
    frames = imageio.mimread(video)
    assert len(frames) == 50, f"one reach episode is 50 frames, the video has {len(frames)}"
    if policy == "scripted":
        assert "success 100.0%" in out, f"the scripted reach expert should always succeed:\n{out}"
