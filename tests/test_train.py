"""The training run end to end under the ``smoke`` budget: run folder, resume after a kill, options, errors."""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import stat

import numpy as np
import pytest
import yaml

import harness.train as train_module
from cli.main import main
from harness.config import BUDGETS, ConfigError, build_config, config_from_dict, config_to_yaml
from harness.machine import machine_kind
from harness.run_folder import RunFolder
from harness.train import RunError, evaluation_seeds, prepare_folder, train
from rlcore.atomic import write_json
from rlcore.her import EPISODE_FIELDS, HERConfig, HERReplayBuffer
from sims.goal_env import start_distances
from sims.tasks import load_task

RUN_FILES = ("config.yaml", "provenance.json", "metrics.jsonl", "checkpoint.pt", "representation.json", "eval.json",
             "eval.mp4",
             "diagnose.json", "figures/learning_curve.png", "figures/drm_decomposition.png",
             "figures/drm_decomposition_heldout.png", "figures/drm_consistency.png", "figures/rem_heatmap.png",
             "figures/subgoals.png")


@pytest.mark.parametrize("umask", [0o022, 0o077], ids=["umask-022", "umask-077"])
def test_results_are_written_with_the_permissions_of_the_umask(tmp_path, umask):
    previous = os.umask(umask)
    try:
        write_json(tmp_path / "eval.json", {"success_rate": 0.5})  # through a temporary file and a rename
    finally:
        os.umask(previous)
    assert stat.S_IMODE((tmp_path / "eval.json").stat().st_mode) == 0o666 & ~umask
    assert [p.name for p in tmp_path.iterdir()] == ["eval.json"]  # no temporary file left


@pytest.mark.slow
@pytest.mark.parametrize("sim", ["pybullet", "sapien"])
def test_smoke_run_writes_a_complete_run_folder(tmp_path, sim, capsys):
    out = tmp_path / "run"
    assert main(["--task", "push", "--sim", sim, "--budget", "smoke", "--out", str(out), "--no-progress"]) == 0
    umask = os.umask(0)
    os.umask(umask)
    for name in RUN_FILES:
        assert (out / name).is_file(), name
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o666 & ~umask, name  # as a plain open() would
    result = json.loads((out / "eval.json").read_text())
    assert result["goals"] == BUDGETS["smoke"].eval_goals
    assert result["seeds"] == evaluation_seeds(0, BUDGETS["smoke"].eval_goals)
    assert 0.0 <= result["success_rate"] <= 1.0 and result["final_distance"] > 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2]
    assert all(0.0 <= r["train/moved_object_share"] <= 1.0 for r in rows)  # push's puck: logged every epoch
    assert result["moved_object_share"] == pytest.approx(np.mean([r["train/moved_object_share"] for r in rows]))
    assert rows[-1]["env_steps"] == 2 * BUDGETS["smoke"].horizon
    for row in rows:  # each epoch's time by stage, per env step, adding up to its wall-clock
        stages = {k: v for k, v in row.items() if k.startswith("time/") and k != "time/total_ms"}
        assert {"time/env_step_ms", "time/render_ms", "time/encode_ms", "time/act_ms", "time/plan_ms",
                "time/curiosity_ms", "time/her_sample_ms", "time/policy_update_ms", "time/reachability_ms",
                "time/other_ms"} <= set(stages), sorted(stages)
        assert row["time/render_ms"] > 0 and row["time/policy_update_ms"] > 0 and row["time/plan_ms"] > 0
        assert sum(stages.values()) == pytest.approx(row["time/total_ms"])
    assert "time/evaluation_ms" in rows[-1] and "time/checkpoint_ms" in rows[-1]  # the last epoch evaluates
    for key in ("charts/trivial_plan_share", "charts/subgoals_reached_share"):  # how the plans served the policy
        assert all(0.0 <= r[key] <= 1.0 for r in rows), key
    assert result["ms_per_env_step"]["total"] == pytest.approx(np.mean([r["time/total_ms"] for r in rows]))
    assert result["pre_epochs_s"] > 0
    provenance = json.loads((out / "provenance.json").read_text())
    assert provenance["sim"] == sim and provenance["versions"]["torch"] and len(provenance["task_file_sha256"]) == 64
    assert provenance["cpu"]["kind"] == machine_kind()  # results repeat bit for bit only on one kind
    assert provenance["torch_threads"] == 1  # --threads' default: one run per core
    table = capsys.readouterr().out
    assert "replan" in table and "push" in table and sim in table
    assert "ms per env step: " in table  # train prints where the time went

    scores = json.loads((out / "diagnose.json").read_text())
    for key in ("robot_iou", "object_iou", "object_cell_hit_rate", "rem_accuracy_heldout", "rem_heldout_positive_rate",
                "rem_accuracy_heldout_exploring", "object_visible_share", "object_visible_share_policy"):
        assert 0.0 <= scores[key] <= 1.0, key
    assert scores["object_position_error_policy_m"] >= 0 and scores["object_position_error_policy_held_m"] >= 0
    for key in ("object_distance_spearman", "robot_distance_spearman"):
        assert -1.0 <= scores[key] <= 1.0, key
    assert scores["object_position_error_m"] >= 0 and scores["reconstruction_mse"] > 0
    assert scores.get("object_position_error_visible_m", 0.0) >= 0  # absent only if the arm hid the puck throughout
    assert scores["heldout_images"] == BUDGETS["smoke"].diagnose_episodes * 10  # 10 frames an episode

    (out / "diagnose.json").unlink()
    assert main(["diagnose", str(out), "--episodes", "2", "--grid", "3"]) == 0  # re-measures a finished run
    scores = json.loads((out / "diagnose.json").read_text())
    assert scores["policy_episodes"] == 2
    assert "object_iou" in capsys.readouterr().out

    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- results:begin -->\nold\n<!-- results:end -->\nrest\n")
    assert main(["report", str(out), "--csv", str(tmp_path / "t.csv"), "--update-readme", str(readme)]) == 0
    header, row = (tmp_path / "t.csv").read_text().splitlines()
    cells = dict(zip(header.split(","), row.split(",")))
    assert cells["sim"] == sim and cells["success"] == f"{result['success_rate']:.0%}"
    assert cells["robot IoU"] == f"{scores['robot_iou']:.2f}"
    text = readme.read_text()
    assert "\nold\n" not in text and f"replan-bench report {out}" in text and text.endswith("rest\n")


def test_diagnose_needs_a_run_folder(tmp_path, capsys):
    assert main(["diagnose", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "is not a run folder" in err and len(err.splitlines()) == 1


def test_report_needs_run_folders_with_an_evaluation(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "is not a run folder with results" in err and len(err.splitlines()) == 1


def test_report_shows_where_an_unfinished_run_stopped(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    config = build_config("replan", "push", "pybullet", 0, "quick")
    (run / "config.yaml").write_text(config_to_yaml(config))
    rows = [{"epoch": 1, "env_steps": 200, "wall_s": 60.0},
            {"epoch": 2, "env_steps": 400, "wall_s": 120.0, "eval/success_rate": 0.5, "eval/final_distance": 0.04},
            {"epoch": 3, "env_steps": 600, "wall_s": 180.0}]
    (run / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert main(["report", str(run)]) == 0
    row = capsys.readouterr().out.strip().splitlines()[-1]
    assert f"quick, stopped at epoch 3/{config.epochs()} (evaluated at 2) | images | parts |" in row
    assert "| 50% | 0.040 | 400 |" in row


def test_report_names_the_drm_settings_a_run_changed(tmp_path, capsys):
    rows = [{"epoch": 1, "env_steps": 200, "wall_s": 60.0, "eval/success_rate": 0.0, "eval/final_distance": 0.2}]
    for name, overrides in [("tuned", {"drm": {"sigma": 0.1, "where_warmup_steps": 400},
                                       "exploration_goal_start_probability": 0.75}), ("stock", None)]:
        run = tmp_path / name
        run.mkdir()
        config = build_config("replan", "push", "sapien", 0, "quick", overrides=overrides)
        (run / "config.yaml").write_text(config_to_yaml(config))
        (run / "metrics.jsonl").write_text(json.dumps(rows[0]) + "\n")
    write_json(tmp_path / "tuned" / "eval.json", {  # finished, and its DRM restarted once
        "method": "replan", "task": "push", "sim": "sapien", "seed": 0, "budget": "quick", "success_rate": 0.0,
        "final_distance": 0.2, "env_steps": 200, "wall_s": 60.0, "representation": {"drm/restarts": 1.0}})
    assert main(["report", str(tmp_path / "tuned"), str(tmp_path / "stock")]) == 0
    table = capsys.readouterr().out.strip().splitlines()
    header = [c.strip() for c in next(line for line in table if line.startswith("| method")).split("|")]
    cells = [[c.strip() for c in row.split("|")] for row in table[-2:]]
    column = header.index("DRM overrides")
    assert [row[column] for row in cells] == ["sigma=0.1, where_warmup_steps=400", "defaults"]
    column = header.index("DRM restarts made")
    assert [row[column] for row in cells] == ["1", "-"]  # the stock run stopped before its eval.json
    column = header.index("exploration starts")
    assert [row[column] for row in cells] == ["start_or_goal (goal 0.75)", "start_or_goal"]


def test_report_names_the_other_settings_an_ablation_run_changed(tmp_path, capsys):
    row = {"epoch": 1, "env_steps": 200, "wall_s": 60.0, "eval/success_rate": 0.0, "eval/final_distance": 0.2}
    for name, overrides in [("ablation", {"planner": {"n_subgoals": 0}, "curiosity_enabled": False,
                                          "budget": {"env_steps": 140_000}, "drm": {"sigma": 0.1}}),
                            ("stock", None)]:
        run = tmp_path / name
        run.mkdir()
        config = build_config("replan", "push", "pybullet", 0, "quick", overrides=overrides)
        (run / "config.yaml").write_text(config_to_yaml(config))
        (run / "metrics.jsonl").write_text(json.dumps(row) + "\n")
    assert main(["report", str(tmp_path / "ablation"), str(tmp_path / "stock")]) == 0
    table = capsys.readouterr().out.strip().splitlines()
    header = [c.strip() for c in next(line for line in table if line.startswith("| method")).split("|")]
    column = header.index("other settings changed")
    # the env steps, not the epochs and updates that follow from them; DRM's in its own column
    assert [[c.strip() for c in line.split("|")][column] for line in table[-2:]] == [
        "budget.env_steps=140000, curiosity_enabled=False, planner.n_subgoals=0", "defaults"]


def test_report_lists_a_run_stopped_before_its_first_evaluation_by_its_diagnostics(tmp_path, capsys):
    run = tmp_path / "stopped"
    run.mkdir()
    config = build_config("replan", "pusher_1", "sapien", 1, "quick")
    (run / "config.yaml").write_text(config_to_yaml(config))
    (run / "metrics.jsonl").write_text(json.dumps({"epoch": 11, "env_steps": 4400, "wall_s": 1500.0}) + "\n")
    assert main(["report", str(run)]) == 2  # nothing measured yet: said, not listed
    assert "no evaluation yet" in capsys.readouterr().err
    write_json(run / "diagnose.json", {"robot_iou": 0.88, "object_iou": 0.0})  # replan-bench diagnose
    write_json(run / "representation.json", {"drm/restarts": 2.0})  # written when DRM was frozen
    assert main(["report", str(run)]) == 0
    table = capsys.readouterr().out.strip().splitlines()
    header = [c.strip() for c in next(line for line in table if line.startswith("| method")).split("|")]
    row = dict(zip(header, [c.strip() for c in table[-1].split("|")]))
    assert row["budget"] == f"quick, stopped at epoch 11/{config.epochs()} (not evaluated)"
    assert (row["success"], row["robot IoU"], row["object IoU"], row["env steps"]) == ("-", "0.88", "0.00", "4,400")
    assert row["DRM restarts made"] == "2"


@pytest.mark.slow
def test_a_killed_run_resumes_and_loses_at_most_one_epoch(tmp_path, monkeypatch):
    config = build_config("replan", "push", "pybullet", 3, "smoke")
    real_epoch = train_module._train_one_epoch
    calls = []

    def dies_in_epoch_two(envs, method, buffer, config, horizon, epoch, rng):
        calls.append(epoch)
        if epoch == 2:
            raise KeyboardInterrupt  # killed mid-epoch
        return real_epoch(envs, method, buffer, config, horizon, epoch, rng)

    monkeypatch.setattr(train_module, "_train_one_epoch", dies_in_epoch_two)
    with pytest.raises(KeyboardInterrupt):
        train(config, str(tmp_path), progress=False)
    assert not (tmp_path / "eval.json").exists()
    assert [json.loads(line)["epoch"] for line in (tmp_path / "metrics.jsonl").read_text().splitlines()] == [1]

    monkeypatch.setattr(train_module, "_train_one_epoch", real_epoch)
    with pytest.raises(RunError, match="--resume"):
        train(config, str(tmp_path), progress=False)  # never silently overwritten
    result = train(config, str(tmp_path), resume=True, progress=False)
    assert calls == [1, 2]  # epoch 1 was not trained again
    assert result["epochs"] == 2 and result["env_steps"] == 2 * BUDGETS["smoke"].horizon
    assert [json.loads(line)["epoch"] for line in (tmp_path / "metrics.jsonl").read_text().splitlines()] == [1, 2]
    assert "buffer" not in RunFolder(str(tmp_path)).load_checkpoint(), "the replay buffer lives in replay/"
    assert sorted(p.name for p in (tmp_path / "replay").iterdir()) == ["000000000-000000001.npz", "000000001-000000002.npz"]


def _buffer() -> HERReplayBuffer:
    return HERReplayBuffer(horizon=2, obs_dim=1, goal_dim=1, action_dim=1, config=HERConfig(capacity_episodes=5))


def _add_numbered_episodes(buffer: HERReplayBuffer, n: int) -> None:
    """Episodes whose every field holds the episode's number, so a misplaced one shows."""
    for _ in range(n):
        i = float(buffer.episodes_added)
        buffer.add_episode(np.full((3, 1), i), np.full((3, 1), -i), np.full((2, 1), i), np.full((2, 1), i), np.full(2, i))


def _assert_same_buffer(restored: HERReplayBuffer, original: HERReplayBuffer) -> None:
    assert (restored.size, restored.next_index, restored.episodes_added) == (original.size, original.next_index,
                                                                             original.episodes_added)
    for key in EPISODE_FIELDS:
        np.testing.assert_array_equal(getattr(restored, key), getattr(original, key), err_msg=key)


def test_the_replay_buffer_is_checkpointed_in_files_of_new_episodes_that_restore_it_exactly(tmp_path):
    folder, buffer, saved = RunFolder(tmp_path), _buffer(), 0
    for _ in range(6):  # 2 episodes per checkpoint into a ring of 5: it wraps twice
        _add_numbered_episodes(buffer, 2)
        saved = folder.save_replay(buffer, saved)
        folder.prune_replay(buffer)
        restored = _buffer()
        folder.load_replay(restored, saved)
        _assert_same_buffer(restored, buffer)
    # each file holds one checkpoint's episodes; those the ring has overwritten are gone
    assert sorted(p.name for p in (tmp_path / "replay").iterdir()) == [
        "000000006-000000008.npz", "000000008-000000010.npz", "000000010-000000012.npz"]


def test_replay_files_written_after_the_last_checkpoint_are_skipped_on_reading_and_dropped_on_resume(tmp_path):
    folder, buffer = RunFolder(tmp_path), _buffer()
    _add_numbered_episodes(buffer, 3)
    saved = folder.save_replay(buffer, 0)
    at_checkpoint = _buffer()
    folder.load_replay(at_checkpoint, saved)
    _add_numbered_episodes(buffer, 2)
    folder.save_replay(buffer, saved)  # killed before checkpoint.pt counted these two
    (tmp_path / "replay" / ".000000005-000000007.x1y2.npz").write_bytes(b"half")  # and a writer killed mid-file
    restored = _buffer()
    folder.load_replay(restored, saved)  # reads only: a folder being trained can be read
    _assert_same_buffer(restored, at_checkpoint)
    assert len(list((tmp_path / "replay").iterdir())) == 3
    folder.discard_unsaved_replay(saved)  # what the resuming run does
    assert [p.name for p in (tmp_path / "replay").iterdir()] == ["000000000-000000003.npz"]


def test_a_missing_replay_file_is_one_clear_error(tmp_path):
    folder, buffer = RunFolder(tmp_path), _buffer()
    _add_numbered_episodes(buffer, 2)
    saved = folder.save_replay(buffer, 0)
    _add_numbered_episodes(buffer, 2)
    saved = folder.save_replay(buffer, saved)
    (tmp_path / "replay" / "000000000-000000002.npz").unlink()
    with pytest.raises(RunError, match="lacks episodes 0-2"):
        folder.load_replay(_buffer(), saved)


def test_a_whole_buffer_checkpoint_from_before_the_replay_files_still_loads(tmp_path):
    buffer = _buffer()
    _add_numbered_episodes(buffer, 7)  # slots hold episodes 5, 6, 2, 3, 4
    old_format = {key: getattr(buffer, key)[:buffer.size] for key in EPISODE_FIELDS}
    old_format.update(size=buffer.size, next_index=buffer.next_index)
    restored = _buffer()
    RunFolder(tmp_path).restore_replay(restored, {"buffer": old_format, "state": {}})
    assert restored.oldest_episode == 2 and restored.episodes(2, 7)["obs"][:, 0, 0].tolist() == [2, 3, 4, 5, 6]
    _add_numbered_episodes(restored, 1)
    _add_numbered_episodes(buffer, 1)
    _assert_same_buffer(restored, buffer)


@pytest.mark.filterwarnings("ignore:DRM found no object")  # a smoke DRM: 10 steps find nothing
def test_a_drm_restarted_for_having_found_no_object_gets_the_whole_representation_budget_again(tmp_path, monkeypatch,
                                                                                           capsys):
    """drm.restarts: no object found at drm.restart_check_step (here never: no cluster can lie far
    enough from the robot) restarts DRM from a fresh draw; the run says so, counts it, and trains the
    new DRM for all its steps."""
    config = build_config("replan", "push", "pybullet", 0, "smoke", overrides={
        "drm": {"restarts": 1, "restart_check_step": 10, "object_max_near_robot": -1.0}})

    def stop_at_the_first_epoch(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(train_module, "_train_one_epoch", stop_at_the_first_epoch)
    with pytest.raises(KeyboardInterrupt):
        train(config, str(tmp_path), progress=False)
    checkpoint = RunFolder(str(tmp_path)).load_checkpoint()
    steps = BUDGETS["smoke"].representation_steps
    assert checkpoint["state"]["representation_step"] == steps
    assert int(checkpoint["method"]["drm"]["step"]) == steps, "the restarted DRM must get the whole budget"
    assert int(checkpoint["method"]["drm"]["restarts"]) == 1, "one restart only: drm.restarts is 1"
    assert checkpoint["state"]["representation"]["drm/restarts"] == 1.0
    assert json.loads((tmp_path / "representation.json").read_text())["drm/restarts"] == 1.0  # before any epoch
    assert "DRM found no object at drm.restart_check_step" in capsys.readouterr().out


@pytest.mark.slow
def test_two_environments_collect_in_parallel(tmp_path):
    config = build_config("replan", "push", "pybullet", 0, "smoke", num_envs=2,
                          overrides={"budget": {"episodes_per_epoch": 2, "epochs": 1, "random_epochs": 0}})
    result = train(config, str(tmp_path), progress=False)
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert rows[0]["episodes"] == 2 and result["env_steps"] == 2 * config.budget.horizon
    assert result["goals"] == config.budget.eval_goals


def test_config_round_trips_through_its_yaml():
    config = build_config("replan", "pusher_1", "sapien", 4, "quick", overrides={"planner": {"n_subgoals": 2}})
    assert config_from_dict(yaml.safe_load(config_to_yaml(config))) == config
    assert config.planner.n_subgoals == 2 and config.budget.name == "quick"


def test_paper_budget_follows_the_paper():
    assert build_config("replan", "pusher_1", "sapien", 0, "paper").epochs() == 1500
    long = build_config("replan", "pick_place", "sapien", 0, "paper")
    assert long.epochs() == 2000 and long.budget.horizon == 500 and long.budget.episodes_per_epoch == 5
    assert long.budget.eval_goals == 30 and long.drm.image_size == 128 and long.drm.grid == 4


@pytest.mark.parametrize("overrides, message", [
    ({"planner": {"n_subgoal": 2}}, "unknown config key 'planner.n_subgoal'"),
    ({"td3": {"lr_actor": "fast"}}, "config key 'td3.lr_actor' takes a float"),
    ({"curiosity_enabled": 1}, "takes true or false"),
    ({"drm": {"restarts": -1}}, "drm.restarts must be >= 0"),
    ({"drm": {"restarts": 1, "restart_check_step": 11}}, "past the smoke budget's 10 DRM steps"),
    ({"random_action_scheme": "ou"}, "random_action_scheme must be one of epsilon, sticky"),
    ({"random_action_hold": [6, 3]}, "random_action_hold takes \\[low, high\\] steps"),
    ({"random_action_p": 1.5}, "random_action_p must be between 0 and 1"),
])
def test_bad_overrides_name_the_key(overrides, message):
    with pytest.raises(ConfigError, match=message):
        build_config("replan", "push", "pybullet", 0, "smoke", overrides=overrides)


@pytest.mark.parametrize("argv, message", [
    (["--task", "nope", "--budget", "smoke"], "unknown task 'nope'"),
    (["--task", "push", "--sim", "mujoco"], "unknown simulator 'mujoco'"),
    (["--task", "push", "--method", "magic", "--budget", "smoke"], "unknown method 'magic'"),
    (["--task", "push", "--config", "missing.yaml"], "config file 'missing.yaml' does not exist"),
    (["--task", "push", "--resume"], "nothing to resume"),
])
def test_train_errors_are_one_line_and_exit_2(tmp_path, argv, message, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--out", str(tmp_path / "run"), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1 and "Traceback" not in err


def test_a_folder_being_trained_is_not_trained_by_a_second_process(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(config_to_yaml(build_config("replan", "push", "pybullet", 0, "smoke")))
    with open(run / "train.lock", "w") as first_process:  # a training process holds the folder
        fcntl.flock(first_process, fcntl.LOCK_EX | fcntl.LOCK_NB)
        argv = ["--task", "push", "--budget", "smoke", "--resume", "--out", str(run), "--no-progress"]
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert f"another process is training {run}" in err and len(err.splitlines()) == 1
        assert sorted(p.name for p in run.iterdir()) == ["config.yaml", "train.lock"]  # nothing written
    with RunFolder(run).writer_lock():  # released with its holder: the resume is accepted now
        pass


def test_a_malformed_override_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("planner: [1, 2\n")
    assert main(["--task", "push", "--config", str(bad), "--out", str(tmp_path / "run")]) == 2
    err = capsys.readouterr().err.strip()
    assert "is not valid YAML" in err and len(err.splitlines()) == 1


def test_diagnostic_sizes_are_not_part_of_the_experiment():
    """A run folder stays resumable when only the post-training diagnostics' sizes change."""
    import dataclasses

    from harness.train import experiment_identity

    config = build_config("replan", "push", "pybullet", 0, "quick")
    measured_more = dataclasses.replace(config, budget=dataclasses.replace(config.budget, diagnose_episodes=32))
    trained_longer = dataclasses.replace(config, budget=dataclasses.replace(config.budget, epochs=151))
    assert experiment_identity(measured_more) == experiment_identity(config)
    assert experiment_identity(trained_longer) != experiment_identity(config)


@pytest.mark.slow
def test_evaluation_is_reproducible_and_leaves_training_draws_alone():
    """Two evaluations of the same REPlan agree episode by episode (CEM's samples are seeded per
    evaluation), and evaluating does not move the generators training draws from next."""
    import numpy as np
    import torch

    from replan.agent import REPlan

    config = build_config("replan", "push", "pybullet", 0, "smoke", overrides={"budget": {"eval_goals": 2}})
    scene = train_module.task_scene(config)
    method = REPlan(config, train_module.env_spec(scene, config), seed=0)
    envs = train_module.make_envs(config, scene)
    try:
        images = train_module.explore_images(envs, [7], scene.horizon, np.random.default_rng(0))
        method.finish_representation(images)
        first = train_module.evaluate(envs, method, config, scene.horizon)
        method._planner(0).plan(method.pool[0], method.pool[1], 2)  # training carries on between evaluations
        before = (method.rng.bit_generator.state, torch.random.get_rng_state())
        second = train_module.evaluate(envs, method, config, scene.horizon)
    finally:
        envs.close()
    assert first["final_distances"] == second["final_distances"]
    assert first["start_distances"] == pytest.approx(start_distances(scene, evaluation_seeds(0, 2)), abs=1e-6)
    assert method.rng.bit_generator.state == before[0] and torch.equal(torch.random.get_rng_state(), before[1])


def test_moved_object_share_counts_episodes_whose_object_went_more_than_a_centimetre():
    from harness.train import moved_object_share

    push = load_task("push")
    achieved = np.zeros((4, 11, 2), np.float32)
    achieved[1, 5:] = [0.02, 0.0]  # moved 2 cm and stayed
    achieved[2, 3] = [0.0, 0.011]  # moved 1.1 cm and came back: it still moved
    achieved[3, 1:] = [0.005, 0.005]  # 7 mm: not a move
    assert moved_object_share(achieved, push) == {"train/moved_object_share": 0.5}
    assert moved_object_share(achieved, load_task("reach")) == {}  # the end effector is no object


@pytest.mark.parametrize("budget, steps", [("quick", 200_000), ("long", 1_000_000)])
@pytest.mark.parametrize("task", ["push", "pusher_1", "pick_place"])
def test_quick_and_long_budgets_are_counted_in_environment_steps(budget, steps, task):
    b = build_config("replan", task, "pybullet", 0, budget).budget
    per_epoch = b.episodes_per_epoch * load_task(task).horizon
    assert b.epochs * per_epoch == steps
    assert b.policy_updates_per_epoch == pytest.approx(0.4 * per_epoch, abs=0.5)
    assert b.eval_goals == 30 and b.eval_every * per_epoch == b.eval_every_env_steps
    assert b.random_epochs * per_epoch >= b.random_env_steps


def test_an_env_step_budget_is_overridden_by_its_env_steps_not_its_epochs():
    config = build_config("td3-her", "push", "pybullet", 0, "quick", overrides={"budget": {"env_steps": 20_000}})
    assert config.budget.epochs == 100 and config.budget.name == "quick+overrides"
    with pytest.raises(ConfigError, match="budget.epochs follows from budget.env_steps in the quick budget"):
        build_config("td3-her", "push", "pybullet", 0, "quick", overrides={"budget": {"epochs": 20}})
    assert build_config("td3-her", "push", "pybullet", 0, "quick",
                        overrides={"budget": {"env_steps": None, "epochs": 20}}).budget.epochs == 20


@pytest.mark.parametrize("min_of_hops, objective", [(False, "sum"), (True, "weakest")])
def test_a_run_folder_from_before_the_planner_objective_resumes_with_the_score_it_planned_with(min_of_hops,
                                                                                             objective):
    saved = yaml.safe_load(config_to_yaml(build_config("replan", "push", "pybullet", 0, "smoke")))
    del saved["planner"]["objective"]
    saved["planner"]["min_of_hops"] = min_of_hops  # the option the objective replaced
    assert config_from_dict(saved).planner.objective == objective
    assert build_config("replan", "push", "pybullet", 0, "smoke").planner.objective == "log_product"


def test_a_refused_resume_names_what_differs(tmp_path):
    config = build_config("td3-her", "push", "pybullet", 0, "smoke")
    folder = RunFolder(tmp_path / "run")
    prepare_folder(folder, config, resume=False)
    other = dataclasses.replace(config, random_action_p=0.5, td3=dataclasses.replace(config.td3, gamma=0.9))
    with pytest.raises(RunError, match=r"differs from this one in random_action_p \(folder: 0.06, now: 0.5\); "
                                       r"td3.gamma \(folder: 0.98, now: 0.9\)\); resume with the same options"):
        prepare_folder(folder, other, resume=True)
    assert prepare_folder(folder, config, resume=True) == config


def test_resume_continues_the_folders_experiment_and_refuses_only_what_the_command_chose(tmp_path):
    config = build_config("td3-her", "push", "pybullet", 0, "smoke")
    folder = RunFolder(tmp_path / "run")
    prepare_folder(folder, config, resume=False)
    saved = yaml.safe_load((folder.path / "config.yaml").read_text())
    del saved["drm"]["anneal"], saved["final_goal_reward"]  # written before these options existed
    saved["td3"]["gamma"] = 0.95  # and when the default was another
    (folder.path / "config.yaml").write_text(yaml.safe_dump(saved, sort_keys=False))
    resumed = prepare_folder(folder, config, resume=True)  # the command leaves them at today's defaults
    assert resumed.drm.anneal == "absolute" and resumed.final_goal_reward == "latent"  # the folder's run, as it trained
    assert resumed.td3.gamma == 0.95
    chosen = dataclasses.replace(config, td3=dataclasses.replace(config.td3, gamma=0.9))
    with pytest.raises(RunError, match=r"td3.gamma \(folder: 0.95, now: 0.9\)\); resume"):
        prepare_folder(folder, chosen, resume=True)  # a setting the command chose still counts
    with pytest.raises(RunError, match=r"budget \(smoke in the folder, now quick\)"):
        prepare_folder(folder, build_config("td3-her", "push", "pybullet", 0, "quick"), resume=True)
    with pytest.raises(RunError, match=r"seed \(folder: 0, now: 1\)"):
        prepare_folder(folder, build_config("td3-her", "push", "pybullet", 1, "smoke"), resume=True)
