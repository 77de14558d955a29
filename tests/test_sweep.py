"""``replan-bench sweep``: a grid of real ``smoke`` runs with the local executor and with Ray (the
same tables), finished runs kept, a failing run retried once and then reported, a stopped sweep
stopping its runs, bad input refused."""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from cli.main import main
from harness.run_folder import FolderBusy, RunFolder

METHODS = ["rig", "replan"]
GRID = ["--tasks", "push", "--sims", "pybullet", "--seeds", "0", "--budget", "smoke", "--no-progress"]
RUNS = ["push-pybullet/rig-s0", "push-pybullet/replan-s0"]


def _sweep(out, *extra, methods=METHODS) -> int:
    return main(["sweep", "--methods", *methods, *GRID, "--out", str(out), *extra])


def _table(out) -> list[dict]:
    """sweep.csv without the wall-clock column, which differs from run to run."""
    with open(out / "sweep.csv") as f:
        return [{k: v for k, v in row.items() if k != "wall_min"} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "local"
    assert _sweep(out, "--executor", "local", "--workers", "2") == 0
    return out


@pytest.mark.slow
def test_local_sweep_writes_compare_folders_and_the_sweep_table(local_sweep):
    for name in ("sweep.md", "sweep.csv", "push-pybullet/comparison.md", "push-pybullet/comparison.csv",
                 "push-pybullet/learning_curves.png"):
        assert (local_sweep / name).is_file(), name
    for run in RUNS:
        assert (local_sweep / run / "eval.json").is_file(), run
        assert "=== sweep attempt 1 (new run)" in (local_sweep / run / "train.log").read_text()
    rows = _table(local_sweep)
    assert [(r["task"], r["sim"], r["method"], r["seeds"], r["env_steps"]) for r in rows] == [
        ("push", "pybullet", "rig", "1", "80"), ("push", "pybullet", "replan", "1", "80")]
    assert "| push | pybullet | rig | 1 |" in (local_sweep / "sweep.md").read_text()


@pytest.mark.slow
def test_ray_executor_trains_the_same_run_into_the_same_row(local_sweep, tmp_path):
    import ray  # the `ray` extra, also part of `dev`: this test runs on CI

    out = tmp_path / "ray"
    ray.init(num_cpus=2, log_to_driver=False)
    try:  # one of the grid's runs (the cheaper): the executor, not the grid's size, is what differs
        assert _sweep(out, "--executor", "ray", methods=["rig"]) == 0
    finally:
        ray.shutdown()
    local_rows = [row for row in _table(local_sweep) if row["method"] == "rig"]
    assert _table(out) == local_rows  # success and final distance too: CPU runs are seeded
    run = RUNS[0]  # every evaluation episode, not only the means
    ours, theirs = (json.loads((folder / run / "eval.json").read_text()) for folder in (out, local_sweep))
    assert ours["final_distances"] == theirs["final_distances"], run


@pytest.mark.slow
def test_a_finished_grid_is_not_rerun(local_sweep, capsys):
    stamps = {run: (local_sweep / run / "eval.json").stat().st_mtime_ns for run in RUNS}
    logs = {run: (local_sweep / run / "train.log").read_text() for run in RUNS}
    assert _sweep(local_sweep) == 0
    err = capsys.readouterr().err
    for run in RUNS:
        assert f"{run}: finished, not rerun" in err
        assert (local_sweep / run / "eval.json").stat().st_mtime_ns == stamps[run]
        assert (local_sweep / run / "train.log").read_text() == logs[run]  # no attempt was started


@pytest.mark.slow
def test_a_failing_run_is_retried_once_then_reported_and_the_grid_goes_on(local_sweep, tmp_path, capsys):
    out = tmp_path / "failing"
    shutil.copytree(local_sweep, out)
    # rig-s0: unfinished, and its config.yaml is another experiment's (another seed, as after
    # renaming folders between two sweeps), so resuming it fails every time; replan-s0:
    # unfinished, resumable
    broken = out / "push-pybullet" / "rig-s0"
    (broken / "eval.json").unlink()
    config = yaml.safe_load((broken / "config.yaml").read_text())
    (broken / "config.yaml").write_text(yaml.safe_dump({**config, "seed": 7}, sort_keys=False))
    (out / "push-pybullet" / "replan-s0" / "eval.json").unlink()

    assert _sweep(out, "--workers", "1") == 1
    err = capsys.readouterr().err
    log = (broken / "train.log").read_text()
    assert "=== sweep attempt 1 (resume)" in log and "=== sweep attempt 2 (resume)" in log
    assert "holds a different experiment" in log and "seed (folder: 7, now: 0)" in log
    assert "push-pybullet/rig-s0: failed (exit 2), retrying once" in err
    assert f"push-pybullet/rig-s0: FAILED twice (exit 2); log {broken / 'train.log'}" in err
    assert "holds a different experiment" in err  # the log's last lines are shown
    assert "1 of 2 runs failed after a retry (push-pybullet/rig-s0); left out of the tables: push-pybullet/rig" in err
    assert (out / "push-pybullet" / "replan-s0" / "eval.json").is_file()  # the other run still finished
    assert [r["method"] for r in _table(out)] == ["replan"]


def _being_trained(folder) -> bool:
    try:
        with RunFolder(folder).writer_lock():
            return False
    except FolderBusy:
        return True


def _ignore_sigint():
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # as a shell does to a command it starts in the background


@pytest.mark.slow
@pytest.mark.parametrize("executor, background", [("local", False), ("ray", False), ("ray", True)],
                         ids=["local", "ray", "ray-started-in-background"])
def test_stopping_a_sweep_stops_the_run_it_started(tmp_path, executor, background):
    """SIGTERM to the sweep (as `kill` sends it): its running ``train`` stops too, instead of training
    on unseen and holding its folder against the resume; with Ray, through the cancelled task, also
    when the sweep was started with SIGINT ignored (``&`` in a script), which Ray's cancel relies on."""
    long = tmp_path / "long.yaml"
    long.write_text(yaml.safe_dump({"budget": {"representation_steps": 1_000_000}}))  # runs until stopped
    out = tmp_path / "grid"
    run = out / "push-pybullet" / "rig-s0"
    sweep = subprocess.Popen([sys.executable, "-m", "cli.main", "sweep", "--methods", "rig", *GRID,
                              "--out", str(out), "--config", str(long), "--executor", executor],
                             stderr=subprocess.PIPE, text=True, preexec_fn=_ignore_sigint if background else None)
    try:
        deadline = time.monotonic() + 600  # Ray's start and the run's imports take minutes on a loaded machine
        while not (run / "train.lock").is_file() or not _being_trained(run):
            assert sweep.poll() is None and time.monotonic() < deadline, "the run never started"
            time.sleep(0.5)
        sweep.send_signal(signal.SIGTERM)
        assert sweep.wait(timeout=120) == 128 + signal.SIGTERM
        assert not _being_trained(run)  # the run's process is gone: the same command can resume it
        assert "stopped, and with it 1 running run(s)" in sweep.stderr.read()
        assert "=== stopped (SIGTERM)" in (run / "train.log").read_text()
    finally:
        sweep.kill()
        for cmdline in Path("/proc").glob("[0-9]*/cmdline"):  # the orphan, should this test fail
            try:
                if str(run).encode() in cmdline.read_bytes():
                    os.kill(int(cmdline.parent.name), signal.SIGKILL)
            except OSError:
                pass


@pytest.mark.parametrize("extra, message", [
    (["--sims", "nope"], "unknown simulator 'nope'"),
    (["--methods", "rig", "nope"], "unknown method 'nope'"),
    (["--tasks", "push", "nowhere"], "unknown task 'nowhere'"),
    (["--address", "auto"], "--address and --gpus-per-run are for --executor ray"),
])
def test_bad_input_is_one_line_exit_2_before_any_run(tmp_path, capsys, extra, message):
    out = tmp_path / "s"
    assert main(["sweep", "--methods", *METHODS, *GRID, "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert not out.exists()


def test_ray_executor_without_ray_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    assert main(["sweep", "--methods", *METHODS, *GRID, "--out", str(tmp_path / "s"), "--executor", "ray"]) == 2
    assert "pip install -e '.[ray]'" in capsys.readouterr().err
