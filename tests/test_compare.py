"""``replan-bench compare``: every (method, seed) on the same goals, finished runs kept, a table and curves."""

from __future__ import annotations

import json

import pytest

import harness.train as train_module
from cli.main import main
from harness.train import evaluation_seeds
from sims.goal_env import start_distances
from sims.scene import file_sha256
from sims.tasks import load_task, resolve_task
from studies.compare import CLOSER_M, curves, markdown, run_folder, summary


def _fake_run(out, method, seed, success, distance, curve, final_distances=None, task="push", **recorded):
    folder = run_folder(out, method, seed)
    folder.mkdir(parents=True)
    seeds = evaluation_seeds(seed, 4)
    (folder / "eval.json").write_text(json.dumps({
        "success_rate": success, "final_distance": distance, "task": task, "goals": len(seeds), "seeds": seeds,
        "final_distances": final_distances or [distance] * len(seeds), "env_steps": 400, "wall_s": 120.0,
        **recorded}))
    rows = [{"epoch": i + 1, "env_steps": 100 * (i + 1), "eval/success_rate": r, "eval/final_distance": 0.2 - 0.1 * r}
            for i, r in enumerate(curve)]
    (folder / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))


def test_summary_averages_over_seeds_per_method(tmp_path):
    _fake_run(tmp_path, "a", 0, 0.5, 0.10, [0.0, 0.5])
    _fake_run(tmp_path, "a", 1, 1.0, 0.02, [0.5, 1.0])
    _fake_run(tmp_path, "b", 0, 0.0, 0.20, [0.0, 0.0])
    _fake_run(tmp_path, "b", 1, 0.0, 0.30, [0.0, 0.0])
    rows = {r["method"]: r for r in summary(tmp_path, ["a", "b"], [0, 1])}
    assert rows["a"]["success_mean"] == pytest.approx(0.75) and rows["a"]["success_std"] == pytest.approx(0.25)
    assert rows["b"]["final_distance_mean"] == pytest.approx(0.25) and rows["a"]["wall_min"] == pytest.approx(2.0)
    assert "| a | 2 | 75.0 +- 25.0 % | 0.060 +- 0.040 |" in markdown(list(rows.values()))


def test_one_seed_has_no_spread_to_show(tmp_path):
    _fake_run(tmp_path, "a", 0, 0.5, 0.10, [0.0, 0.5])
    rows = summary(tmp_path, ["a"], [0])
    line = markdown(rows).splitlines()[-1]
    assert line == f"| a | 1 | 50.0 % | 0.100 | {rows[0]['start_distance_mean']:.3f} | 4 / 4 | 400 | 2 |"


def test_table_counts_the_goals_that_ended_closer_than_they_started(tmp_path):
    starts = start_distances(load_task("push"), evaluation_seeds(0, 4))
    moved = [starts[0] - 2 * CLOSER_M, starts[1] - 0.5 * CLOSER_M, starts[2], starts[3] + 0.05]
    _fake_run(tmp_path, "a", 0, 0.0, sum(moved) / 4, [0.0], final_distances=moved)
    row = summary(tmp_path, ["a"], [0])[0]
    assert row["start_distance_mean"] == pytest.approx(sum(starts) / 4)
    assert (row["goals_closer"], row["goals"]) == (1, 4)  # half a centimetre is not "closer"
    assert "| 1 / 4 |" in markdown([row])


def test_end_effector_goals_have_no_start_distance(tmp_path):
    _fake_run(tmp_path, "a", 0, 1.0, 0.01, [1.0], task="reach")
    assert markdown(summary(tmp_path, ["a"], [0])).splitlines()[-1] == "| a | 1 | 100.0 % | 0.010 | - | - | 400 | 2 |"


def test_start_distances_recorded_by_the_evaluation_are_used_for_any_goal(tmp_path):
    _fake_run(tmp_path, "a", 0, 0.0, 0.02, [0.0], task="reach", start_distances=[0.1, 0.1, 0.01, 0.02])
    row = summary(tmp_path, ["a"], [0])[0]
    assert row["start_distance_mean"] == pytest.approx(0.0575) and row["goals_closer"] == 2


def test_older_run_whose_task_file_changed_is_refused_with_one_message(tmp_path, capsys):
    task = tmp_path / "my_push.yaml"
    task.write_text(resolve_task("push").read_text())
    _fake_run(tmp_path / "cmp", "rig", 0, 0.0, 0.2, [0.0], task=str(task))
    used = file_sha256(task)
    (run_folder(tmp_path / "cmp", "rig", 0) / "provenance.json").write_text(json.dumps({"task_file_sha256": used}))
    args = ["compare", "--task", str(task), "--sim", "pybullet", "--methods", "rig", "--seeds", "0",
            "--budget", "smoke", "--out", str(tmp_path / "cmp"), "--no-progress"]
    assert main(args) == 0
    task.write_text(task.read_text() + "\n# edited\n")
    assert main(args) == 2
    err = capsys.readouterr().err
    assert str(task) in err and "changed since the run" in err and "Traceback" not in err


@pytest.mark.slow
def test_compare_trains_each_seed_once_and_resumes_an_unfinished_one(tmp_path, monkeypatch, capsys):
    out = tmp_path / "cmp"
    args = ["compare", "--task", "push", "--sim", "pybullet", "--methods", "rig", "--seeds", "0", "1",
            "--budget", "smoke", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    for name in ("comparison.md", "comparison.csv", "learning_curves.png", "rig-s0/eval.json", "rig-s1/eval.json"):
        assert (out / name).is_file(), name
    assert "| rig | 2 |" in capsys.readouterr().out
    # run again: finished runs are not retrained; one whose evaluation is missing is resumed
    (out / "rig-s1" / "eval.json").unlink()
    calls = []
    real_train = train_module.train
    monkeypatch.setattr(train_module, "train", lambda config, folder, resume, progress: calls.append(
        (config.seed, resume)) or real_train(config, folder, resume=resume, progress=progress))
    assert main(args) == 0
    assert calls == [(1, True)]


def test_compare_checks_every_method_before_training(tmp_path, capsys):
    assert main(["compare", "--task", "push", "--methods", "rig", "nope", "--out", str(tmp_path / "c")]) == 2
    assert "unknown method 'nope'" in capsys.readouterr().err
    assert not (tmp_path / "c").exists()


def test_curves_carry_success_and_final_distance_per_seed(tmp_path):
    _fake_run(tmp_path, "a", 0, 0.5, 0.10, [0.0, 0.5])
    _fake_run(tmp_path, "a", 1, 1.0, 0.02, [0.5, 1.0, 1.0])  # one more evaluation: cut to the common length
    curve = curves(tmp_path, ["a"], [0, 1])["a"]
    assert curve["steps"].tolist() == [100, 200]
    assert curve["success"].tolist() == [[0.0, 0.5], [0.5, 1.0]]
    assert curve["final_distance"].ravel().tolist() == pytest.approx([0.2, 0.15, 0.15, 0.1])


def test_compare_of_finished_runs_updates_the_readme_without_training(tmp_path, monkeypatch, capsys):
    out = tmp_path / "cmp"
    for method in ("rig", "ris"):
        for seed in (0, 1):
            success = 0.1 * seed if method == "ris" else 0.0
            _fake_run(out, method, seed, success, 0.15, [0.0, success])
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- compare-push-pybullet:begin -->\nold\n<!-- compare-push-pybullet:end -->\nrest\n")
    monkeypatch.setattr(train_module, "train", lambda *a, **k: pytest.fail("a finished run was retrained"))
    args = ["compare", "--task", "push", "--sim", "pybullet", "--methods", "rig", "ris", "--seeds", "0", "1",
            "--out", str(out), "--update-readme", str(readme), "--no-progress"]
    assert main(args) == 0
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith("rest\n") and "old" not in text
    assert f"`replan-bench compare --task push --sim pybullet --methods rig ris --seeds 0 1 --budget quick --out {out}`" in text
    assert "| rig | 2 | 0.0 +- 0.0 % | 0.150 +- 0.000 |" in text and "| ris | 2 | 5.0 +- 5.0 % |" in text
    assert (out / "learning_curves.png").stat().st_size > 0


def test_compare_refuses_a_readme_without_its_markers_before_training(tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    args = ["compare", "--task", "push", "--methods", "rig", "--out", str(tmp_path / "c"), "--update-readme", str(readme)]
    assert main(args) == 2
    assert "<!-- compare-push-pybullet:begin -->" in capsys.readouterr().err
    assert not (tmp_path / "c").exists() and readme.read_text() == "no markers here\n"
