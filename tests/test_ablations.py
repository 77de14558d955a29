"""REPlan's ablations of Table I (replan/ablations.py) and the TDM (rlcore/tdm.py).

End to end under the ``smoke`` budget in both simulators, then one test per mechanism, each of
which fails if the ablation kept what it names: w/o CM has no bonus and no memory (REPlan, in
the same setting, has both); w/o DRM never builds DRM and its latents are the VAE's posterior
means; w/o REM&CM never builds REM, plans with the TDM and has no bonus; the TDM's value follows
its horizon input.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import yaml

import replan.agent as agent_module
from cli.main import main
from harness.config import BUDGETS, ConfigError, RunConfig, build_config, config_from_dict, config_to_yaml
from harness.train import make_method
from replan.ablations import REPlanNoCM, REPlanNoDRM, REPlanNoREMCM
from replan.agent import REPlan
from rlcore.her import HERConfig, HERReplayBuffer
from rlcore.rollouts import run_episodes
from rlcore.tdm import TDM, TDMConfig, max_tau_for
from tests.method_helpers import SPEC, FakeEnvs, smoke_run, squares

torch.set_num_threads(1)

ABLATIONS = ("replan-no-cm", "replan-no-drm", "replan-no-rem-cm")


def _method(name: str, overrides: dict | None = None, seed: int = 0):
    """An ablation on SPEC, its seen-state pool seeded with synthetic images (no representation training)."""
    method = make_method(build_config(name, "push", "pybullet", seed, "smoke", overrides=overrides), SPEC)
    method.pool = method.encode(squares(16, seed=7))
    return method


def _episode(method, n: int = 2, explore: bool = True):
    envs = FakeEnvs(n, SPEC.horizon)
    return envs, run_episodes(envs, method, list(range(n)), SPEC.horizon, explore=explore, random_actions=False,
                              random_action_p=0.0, rng=np.random.default_rng(0))


class _Forbidden:
    """Stands in for a class an ablation must never construct."""

    def __init__(self, *args, **kwargs):
        raise AssertionError("constructed a module the ablation removes")


# --- end to end --------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("sim", ["pybullet", "sapien"])
@pytest.mark.parametrize("method", ABLATIONS)
def test_ablation_smoke_run_trains_and_evaluates(tmp_path, method, sim, capsys, monkeypatch):
    if method == "replan-no-drm":
        monkeypatch.setattr(agent_module, "DRM", _Forbidden)  # DRM is never built, nor its diagnostics run
        import replan.diagnostics
        monkeypatch.setattr(replan.diagnostics, "drm_scores", _Forbidden)
        monkeypatch.setattr(agent_module, "drm_decomposition", _Forbidden)
    if method == "replan-no-rem-cm":
        monkeypatch.setattr(agent_module, "REM", _Forbidden)
    if method != "replan-no-drm":
        monkeypatch.setattr(agent_module, "EpisodicCuriosity", _Forbidden)  # no memory built

    run = smoke_run(tmp_path, method, sim, capsys)
    out, result, rows, config, scores = run.out, run.result, run.rows, run.config, run.scores
    assert "losses/qf1_loss" in rows[-1]
    figures = out / "figures"
    if method == "replan-no-drm":
        assert result["representation"]["vae/mse"] > 0 and "charts/rem_accuracy_heldout" in rows[-1]
        assert rows[-1]["train/bonus_mean"] != 0.0  # the curiosity module is still there
        assert scores["reconstruction_mse"] > 0 and 0.0 <= scores["rem_accuracy_heldout"] <= 1.0
        assert 0.0 <= scores["rem_heldout_positive_rate"] <= 1.0 and 0.0 <= scores["rem_accuracy_heldout_exploring"] <= 1.0
        assert (figures / "vae_reconstruction.png").is_file() and not (figures / "drm_decomposition.png").exists()
    else:
        assert config["curiosity_enabled"] is False
        assert all(r["train/bonus_mean"] == 0.0 for r in rows)
        assert 0.0 <= scores["robot_iou"] <= 1.0 and (figures / "subgoals.png").is_file()
    if method == "replan-no-cm":
        assert "charts/rem_accuracy_heldout" in rows[-1] and 0.0 <= scores["rem_accuracy_heldout"] <= 1.0
    if method == "replan-no-rem-cm":
        assert "losses/tdm_qf1_loss" in rows[-1] and not any(k.startswith(("losses/rem", "charts/rem")) for k in rows[-1])
        assert config["tdm"]["max_tau"] is None and config["tdm"]["vectorized"] is True
        assert 0.0 < scores["tdm_reachability_start_mean"] <= 1.0 and "rem_accuracy_heldout" not in scores
        assert (figures / "tdm_heatmap.png").is_file() and not (figures / "rem_heatmap.png").exists()
    if sim == "pybullet":
        (out / "diagnose.json").unlink()
        assert main(["diagnose", str(out), "--episodes", "2", "--grid", "3"]) == 0  # from the checkpoint
        assert json.loads((out / "diagnose.json").read_text())["policy_episodes"] == 2


# --- configuration -------------------------------------------------------------------------------
def test_ablations_are_registered_and_their_configs_round_trip():
    for name, cls in zip(ABLATIONS, (REPlanNoCM, REPlanNoDRM, REPlanNoREMCM)):
        config = build_config(name, "pusher_1", "sapien", 1, "quick", overrides={"tdm": {"max_tau": 12,
                                                                                     "hidden": [64, 64]}})
        assert config_from_dict(yaml.safe_load(config_to_yaml(config))) == config
        assert config.tdm == TDMConfig(max_tau=12, hidden=(64, 64))
        method = make_method(config, SPEC)
        assert type(method) is cls and method.name == name
    assert build_config("replan", "push", "pybullet", 0, "smoke").tdm == TDMConfig()
    assert config_from_dict({"budget": dict(vars(BUDGETS["smoke"]))}).tdm == TDMConfig()  # older config.yaml
    with pytest.raises(ConfigError, match="unknown config key 'tdm.max_horizon'"):
        build_config("replan-no-rem-cm", "push", "pybullet", 0, "smoke", overrides={"tdm": {"max_horizon": 3}})


@pytest.mark.parametrize("name", ["replan-no-cm", "replan-no-rem-cm"])
def test_curiosity_cannot_be_turned_back_on(name):
    assert build_config(name, "push", "pybullet", 0, "smoke").curiosity_enabled is False
    assert build_config(name, "push", "pybullet", 0, "smoke", overrides={"curiosity_enabled": False})
    with pytest.raises(ConfigError, match=f"{name} is REPlan without the curiosity module: curiosity_enabled"):
        build_config(name, "push", "pybullet", 0, "smoke", overrides={"curiosity_enabled": True})
    # built around build_config, with curiosity on: the class still forces it off
    method = make_method(RunConfig(method=name, curiosity_enabled=True), SPEC)
    assert method.use_curiosity is False and np.all(method.bonus(np.zeros((3, method.latent_dim))) == 0)


# --- w/o CM ----------------------------------------------------------------------------------------
def test_no_cm_has_no_bonus_and_no_memory_while_replan_has_both(monkeypatch):
    replan = _method("replan")
    _, ep = _episode(replan)
    assert ep.bonus[:, 0] == pytest.approx(replan.config.curiosity.beta)  # an empty memory: the maximal bonus
    assert len(replan._memories) == 2 and all(m.size > 0 for m in replan._memories)

    monkeypatch.setattr(agent_module, "EpisodicCuriosity", _Forbidden)
    ablation = _method("replan-no-cm")
    assert isinstance(ablation, REPlan) and ablation.rem is not None  # REM stays: the planner needs it
    _, ep = _episode(ablation)
    assert ep.bonus.shape == (2, SPEC.horizon) and np.all(ep.bonus == 0.0)
    assert ablation._memories == []


# --- w/o DRM -------------------------------------------------------------------------------------
def test_no_drm_has_no_drm_and_its_latents_are_the_vae_means(monkeypatch):
    monkeypatch.setattr(agent_module, "DRM", _Forbidden)
    method = _method("replan-no-drm", overrides={"vae": {"latent_dim": 6}})
    assert not hasattr(method, "drm") and method.latent_dim == 6
    assert method.rem.net.net[0].in_features == 3 * 6  # REM, on the VAE latents
    images = squares(24, seed=5)
    method.fit_representation(images, 3, np.random.default_rng(0))
    metrics = method.finish_representation(images)
    assert metrics["vae/mse"] > 0 and method.frozen and not any(p.requires_grad for p in method.vae.parameters())
    np.testing.assert_array_equal(method.pool, method.vae.encode_images(images))  # the seen-state pool
    np.testing.assert_array_equal(method.encode(images), method.vae.encode_images(images))

    envs, ep = _episode(method)
    # an episode encodes each step's frames, one per environment, as a batch: encode them the same way
    # (batched matrix products round differently from frame to frame on some CPUs)
    per_step = np.stack([method.vae.encode_images(np.repeat(frame[None], envs.n, axis=0))[0] for frame in envs.frames])
    np.testing.assert_array_equal(ep.latents[0], per_step)
    assert ep.bonus[:, 0] == pytest.approx(method.config.curiosity.beta)  # curiosity unchanged
    planned = ep.goals[0, :3 * method.segment]  # subgoals come from the pool, as REPlan's
    assert all(any(np.array_equal(g, p) for p in method.pool) for g in planned[:: method.segment])

    restored = _method("replan-no-drm", overrides={"vae": {"latent_dim": 6}}, seed=1)
    state = method.state_dict()
    assert "vae" in state and "drm" not in state
    restored.load_state_dict(state)
    assert restored.frozen
    np.testing.assert_array_equal(restored.encode(images), method.encode(images))


# --- w/o REM&CM ----------------------------------------------------------------------------------
def test_no_rem_cm_plans_with_the_tdm_and_never_builds_rem(monkeypatch):
    monkeypatch.setattr(agent_module, "REM", _Forbidden)
    monkeypatch.setattr(agent_module, "EpisodicCuriosity", _Forbidden)
    method = _method("replan-no-rem-cm")
    assert method.rem is None and isinstance(method.tdm, TDM)
    assert method.tdm.max_tau == max_tau_for(SPEC.horizon) == 3 and method.planning_tau == method.segment - 1
    calls = []
    real = method.tdm.reachability

    def spy(z_from, z_to, tau=None):
        calls.append(tau)
        return real(z_from, z_to, tau)

    monkeypatch.setattr(method.tdm, "reachability", spy)
    _, ep = _episode(method)
    plans = 2 * method.n_subgoals  # every segment but the last, in each of the 2 environments
    assert len(calls) == plans * method.config.planner.iterations and set(calls) == {method.planning_tau}
    assert np.all(ep.bonus == 0.0) and method._memories == []

    horizon, d = SPEC.horizon, method.latent_dim
    buffer = HERReplayBuffer(horizon, d, method.goal_dim, SPEC.action_dim, HERConfig(future_p=0.7, generated_p=0.1),
                             achieved_dim=d)
    assert method.goal_dim == d + 1  # the final-goal flag, which the TDM never sees
    for i in range(2):
        buffer.add_episode(ep.latents[i], ep.latents[i], ep.goals[i], ep.actions[i], ep.bonus[i])
    method.pool = ep.latents.reshape(-1, d)
    before = [p.detach().clone() for p in method.tdm.critic.parameters()]
    metrics = method.train_epoch(buffer, ep.latents, np.random.default_rng(1))
    assert "losses/tdm_qf1_loss" in metrics and not any("rem" in k for k in metrics)
    assert method.tdm.total_updates == method.config.budget.policy_updates_per_epoch
    assert any(not torch.equal(a, b) for a, b in zip(before, method.tdm.critic.parameters()))

    state = method.state_dict()
    assert "tdm" in state and "rem" not in state
    restored = _method("replan-no-rem-cm", seed=1)
    restored.load_state_dict(state)
    z = ep.latents[0]
    np.testing.assert_array_equal(restored.tdm.reachability(z[0], z), real(z[0], z))


# --- the TDM ---------------------------------------------------------------------------------------
def test_tdm_value_follows_its_horizon_on_a_1d_point():
    """s' = clip(s + a, 0, 10), a in [-1, 1]: a goal k units away needs k steps, so the optimal
    Q(s, a, g, tau) = -max(|g - s| - (tau + 1), 0). Without the horizon input every tau would get
    the same value."""
    torch.manual_seed(0)
    max_tau, size = 8, 10.0
    tdm = TDM(1, 1, max_tau, TDMConfig(hidden=(64, 64), lr_actor=1e-3, lr_critic=1e-3, polyak=0.05,
                                       policy_noise=0.1, noise_clip=0.2))
    rng = np.random.default_rng(0)

    def transitions(n):
        s, a, g = rng.uniform(0, size, (n, 1)), rng.uniform(-1, 1, (n, 1)), rng.uniform(0, size, (n, 1))
        return s, a, np.clip(s + a, 0, size), g

    for _ in range(1500):
        s, a, s2, g = transitions(256)
        tdm.train_step({k: torch.as_tensor(v, dtype=torch.float32) for k, v in
                        zip(("obs", "action", "next_obs", "goal"), (s, a, s2, g))}, rng)

    s, a, s2, g = transitions(500)
    inside = (s[:, 0] > 1) & (s[:, 0] < 9)  # away from the walls
    q0 = tdm.q_values(s, a, g, 0).sum(-1)
    assert np.abs(q0 - (-np.abs(s2 - g)[:, 0]))[inside].mean() < 0.15  # tau = 0: the immediate -distance

    k = 5  # the goal 7 is 5 steps from 2: reached after tau + 1 >= k steps
    values = np.array([tdm.value(np.array([2.0]), np.array([7.0]), tau) for tau in range(max_tau + 1)])
    assert values[k - 1:].min() > values[: k - 2].max() + 0.5, values
    assert values[k - 1:].min() > -0.6 and values[0] < -3.0, values
    reach = np.array([tdm.reachability(np.array([2.0]), np.array([7.0]), tau) for tau in range(max_tau + 1)])
    assert np.all((reach > 0) & (reach <= 1)) and reach[k - 1:].min() > reach[: k - 2].max()
    assert tdm.scale == pytest.approx(float(tdm.distance_mean)) and 2.0 < tdm.scale < 5.0  # E|s' - g| ~ 3.3
    with pytest.raises(ValueError, match="tau must be in"):
        tdm.value(np.array([2.0]), np.array([7.0]), max_tau + 1)


def test_tdm_shapes_scalar_variant_and_horizon_scaling():
    assert [max_tau_for(t) for t in (40, 100, 200, 500)] == [10, 25, 50, 125]
    assert max_tau_for(100, TDMConfig(max_tau=7)) == 7
    rng = np.random.default_rng(0)
    for vectorized, out in ((True, 3), (False, 1)):
        tdm = TDM(3, 2, 4, TDMConfig(hidden=(16,), vectorized=vectorized))
        z = rng.normal(size=(5, 3)).astype(np.float32)
        assert tdm.q_values(z, rng.uniform(-1, 1, (5, 2)), z[::-1], 2).shape == (5, out)
        assert tdm.value(z[0], z).shape == (5,) and np.all(tdm.value(z[0], z) <= 0)  # broadcasts z_from
        r = tdm.reachability(z[0], z)
        assert r.shape == (5,) and r.dtype == np.float32 and np.all((r > 0) & (r <= 1))
        assert tdm.select_action(z, z, 1).shape == (5, 2)
        batch = {k: torch.as_tensor(rng.normal(size=(8, d)), dtype=torch.float32)
                 for k, d in (("obs", 3), ("action", 2), ("next_obs", 3), ("goal", 3))}
        batch["action"] = batch["action"].clamp(-1, 1)
        metrics = tdm.train_step(batch, rng)
        assert "losses/tdm_qf1_loss" in metrics and tdm.distance_count == 8
        expected = -(batch["next_obs"] - batch["goal"]).abs()
        assert torch.allclose(tdm.reward(batch["next_obs"], batch["goal"]),
                              expected if vectorized else expected.sum(-1, keepdim=True))
        copy = TDM(3, 2, 1, TDMConfig(hidden=(16,), vectorized=vectorized))
        copy.load_state_dict(tdm.state_dict())
        assert copy.max_tau == 4 and copy.scale == tdm.scale
        np.testing.assert_array_equal(copy.reachability(z[0], z), tdm.reachability(z[0], z))
    assert TDM(3, 2, 4, TDMConfig(distance_scale=2.5)).scale == 2.5
