"""REPlan, LEAP and RIS on the true state (``--representation state``): the latent read from the
state vector (rlcore/true_state.py), the registry's variants, and each method's run end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from cli.main import main
from harness.config import ConfigError, build_config
from harness.methods import METHOD_INFO
from harness.run_folder import RunFolder
from harness.train import env_spec, load_trained, make_method, stored_latents, task_scene
from rlcore import registry
from rlcore.registry import register_method, register_variant
from rlcore.true_state import MIN_STD, TrueStateLatent


def test_the_true_state_latent_is_standardised_by_the_exploration_states():
    config = build_config("leap", "push", "pybullet", 0, "smoke", overrides={"representation": "state"})
    spec = env_spec(task_scene(config), config)
    latent = TrueStateLatent(spec)
    rng = np.random.default_rng(0)
    states = rng.normal(0.3, 0.1, size=(500, spec.state_dim)).astype(np.float32)
    states[:, 6] = 0.02  # the puck's height: exploration never moves it
    metrics = latent.fit(states)
    z = latent.encode(states)
    assert z.shape == (500, 7) and metrics["state/floored_coordinates"] == 1.0
    np.testing.assert_allclose(z[:, [0, 1, 4, 5]].mean(0), 0.0, atol=1e-5)
    np.testing.assert_allclose(z[:, [0, 1, 4, 5]].std(0), 1.0, atol=1e-3)
    assert latent.std[6] == pytest.approx(MIN_STD) and np.all(z[:, 6] == 0.0)  # floored, not blown up
    np.testing.assert_allclose(z * latent.std + latent.mean, states[:, spec.state_latent_indices], atol=1e-5)
    assert [(p.start, p.stop) for p in latent.parts] == [(0, 4), (4, 7)]  # robot, then the puck


@pytest.mark.parametrize("method, cls", [("replan", "REPlanOnState"), ("leap", "LEAPOnState"),
                                         ("ris", "RISOnState")])
def test_replan_leap_and_ris_learn_from_the_state_through_their_variants(method, cls):
    info = METHOD_INFO[method]
    assert info.representations == ("images", "state")
    assert info.class_for("state").__name__ == cls and info.class_for("images") is info.cls
    config = build_config(method, "push", "pybullet", 0, "smoke", overrides={"representation": "state"})
    built = make_method(config, env_spec(task_scene(config), config))
    assert type(built).__name__ == cls and built.latent_dim == 7
    assert built.explores_first and not built.learns_representation  # exploration states, no representation steps


def test_a_variant_needs_its_method_and_one_class_per_representation(monkeypatch):
    monkeypatch.setattr(registry, "_METHODS", {})  # a registry of this test's own
    with pytest.raises(ValueError, match="not registered"):
        register_variant("no-such-method", "state")(type("Orphan", (), {}))
    register_method("test-variant-owner")(owner := type("Owner", (), {}))
    register_variant("test-variant-owner", "state")(first := type("First", (owner,), {}))
    with pytest.raises(ValueError, match="already learns from state"):
        register_variant("test-variant-owner", "state")(type("Second", (owner,), {}))
    assert first.name == "test-variant-owner"


def test_drm_init_from_is_refused_on_the_true_state():
    with pytest.raises(ConfigError, match="drm_init_from starts a DRM from images"):
        build_config("replan", "push", "pybullet", 0, "smoke",
                     overrides={"representation": "state", "drm_init_from": "runs/some-run"})


FAST_PLANNERS = {"leap": {"leap": {"population": 64, "elites": 8, "iterations": 3}}}


@pytest.mark.parametrize("method", ["replan", "leap", "ris"])
def test_a_state_run_trains_evaluates_resumes_and_reports(method, tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["train", "--task", "push", "--method", method, "--representation", "state", "--budget", "smoke",
            "--out", str(out), "--no-progress"]
    if method in FAST_PLANNERS:
        (tmp_path / "fast.yaml").write_text(yaml.safe_dump(FAST_PLANNERS[method]))
        argv += ["--config", str(tmp_path / "fast.yaml")]
    assert main(argv) == 0
    states = np.load(out / "exploration.npz")["images"]
    assert states.ndim == 2 and states.shape[1] == 4 + 13, "the exploration episodes kept states, not images"
    representation = json.loads((out / "representation.json").read_text())
    assert representation["state/exploration_states"] == len(states)
    result = json.loads((out / "eval.json").read_text())
    assert result["method"] == method and 0.0 <= result["success_rate"] <= 1.0
    assert yaml.safe_load((out / "config.yaml").read_text())["representation"] == "state"
    assert main([*argv, "--resume"]) == 0
    # the experiments read the run's stored episodes back: every one, as latent sequences of the horizon
    config, scene, trained = load_trained(str(out))
    stored = stored_latents(str(out), config, scene, trained)
    checkpoint = RunFolder(out).load_checkpoint()
    assert stored.shape == (min(checkpoint["state"]["replay_episodes"], config.her.capacity_episodes),
                            scene.horizon + 1, trained.latent_dim)
    assert main(["report", str(out)]) == 0
    table = capsys.readouterr().out
    row = next(line for line in table.splitlines() if line.startswith(f"| {method} | push |"))
    assert "| state |" in row and "scratch" not in row, "a state run has no DRM to start from"


def test_decode_inverts_encode_with_a_methods_scale():
    spec = env_spec(task_scene(build_config("replan", "push", "pybullet", 0, "smoke",
                                            overrides={"representation": "state"})),
                    build_config("replan", "push", "pybullet", 0, "smoke", overrides={"representation": "state"}))
    latent = TrueStateLatent(spec)
    states = np.random.default_rng(0).normal(size=(50, spec.state_dim)).astype(np.float32)
    latent.fit(states)
    scale = np.linspace(0.5, 2.0, latent.dim).astype(np.float32)
    np.testing.assert_allclose(latent.decode(latent.encode(states) * scale, scale), states[:, latent.indices],
                               rtol=1e-5, atol=1e-5)


def test_a_replan_run_with_rem_attempt_share_trains_rem_on_its_subgoal_attempts(tmp_path):
    (tmp_path / "attempts.yaml").write_text(yaml.safe_dump({"rem": {"attempt_share": 0.5}}))
    out = tmp_path / "run"
    assert main(["train", "--task", "push", "--method", "replan", "--representation", "state", "--budget", "smoke",
                 "--out", str(out), "--config", str(tmp_path / "attempts.yaml"), "--no-progress"]) == 0
    config, _, trained = load_trained(str(out))
    segments = config.planner.n_subgoals * config.budget.epochs * config.budget.episodes_per_epoch
    assert len(trained.attempts[2]) == segments, "every training subgoal segment is an attempt"
    epochs = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines() if "epoch" in line]
    assert any("charts/rem_R_attempts_missed" in e or "charts/rem_R_attempts_reached" in e for e in epochs)


def test_with_goal_attempts_the_goals_segment_of_every_training_episode_is_an_attempt_too(tmp_path):
    (tmp_path / "attempts.yaml").write_text(yaml.safe_dump({"rem": {"attempt_share": 0.5, "goal_attempts": True}}))
    out = tmp_path / "run"
    assert main(["train", "--task", "push", "--method", "replan", "--representation", "state", "--budget", "smoke",
                 "--out", str(out), "--config", str(tmp_path / "attempts.yaml"), "--no-progress"]) == 0
    config, _, trained = load_trained(str(out))
    episodes = config.budget.epochs * config.budget.episodes_per_epoch
    assert len(trained.attempts[2]) == (config.planner.n_subgoals + 1) * episodes, "N subgoals and the goal each"
