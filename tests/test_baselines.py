"""The baselines of issue 4 as ``Method``s: RIG (baselines/rig.py) and its beta-VAE (rlcore/vae.py).

End to end under the ``smoke`` budget in both simulators, and one test per mechanism, each of
which fails if the mechanism is absent: the VAE learns, the reward is the negative L2 latent
distance, HER's generated goals come from the prior N(0, I), and the policy pursues the goal
image's latent for the whole episode (no subgoals).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import yaml

from baselines.rig import RIG
from cli.main import main
from harness.config import ConfigError, RunConfig, build_config, config_from_dict, config_to_yaml
from harness.train import make_method
from rlcore.conv import images_to_tensor
from rlcore.her import HERConfig, HERReplayBuffer
from rlcore.method import EnvSpec
from rlcore.rollouts import run_episodes
from rlcore.vae import VAE, VAEConfig
from tests.method_helpers import SPEC, FakeEnvs, smoke_run, squares

torch.set_num_threads(1)


def _rig(config: RunConfig | None = None, spec: EnvSpec = SPEC, seed: int = 0) -> RIG:
    return RIG(config or build_config("rig", "push", "pybullet", seed, "smoke"), spec, seed)


# --- end to end --------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("sim", ["pybullet", "sapien"])
def test_rig_smoke_run_trains_and_evaluates(tmp_path, sim, capsys):
    run = smoke_run(tmp_path, "rig", sim, capsys)
    assert run.result["representation"]["vae/mse"] > 0 and run.result["representation"]["vae/latent_std"] > 0
    assert "losses/qf1_loss" in run.rows[-1] and run.config["vae"]["latent_dim"] == 4
    assert run.scores["reconstruction_mse"] > 0 and run.scores["object_position_error_m"] >= 0
    assert (run.out / "figures" / "vae_reconstruction.png").is_file()
    (run.out / "diagnose.json").unlink()
    assert main(["diagnose", str(run.out), "--episodes", "2"]) == 0  # re-measures a finished RIG run
    assert (run.out / "diagnose.json").is_file()


# --- the VAE -----------------------------------------------------------------------------------
def test_vae_reconstruction_loss_falls_on_synthetic_images():
    torch.manual_seed(0)
    images = squares(32, seed=0)
    vae = VAE(VAEConfig())
    optimizer = vae.optimizer()
    before = vae.evaluate(images)
    rng = np.random.default_rng(0)
    for _ in range(60):
        metrics = vae.train_step(images_to_tensor(images[rng.integers(0, len(images), size=8)]), optimizer)
    after = vae.evaluate(images)
    assert after["recon"] < 0.8 * before["recon"], (before, after)
    assert after["mse"] < 0.5 * before["mse"], (before, after)
    assert set(metrics) == {"vae/loss", "vae/recon", "vae/kl", "vae/mse"}
    # the loss is the beta-weighted negative ELBO
    assert metrics["vae/loss"] == pytest.approx(metrics["vae/recon"] + (10 / 128) * metrics["vae/kl"], rel=1e-5)


def test_vae_builds_at_128_px_and_encodes_to_the_posterior_mean():
    vae = VAE(VAEConfig(image_size=128, latent_dim=3))
    images = squares(3, seed=1, size=128)
    z = vae.encode_images(images)
    assert z.shape == (3, 3) and z.dtype == np.float32
    with torch.no_grad():
        mu, sigma = vae.posterior(images_to_tensor(images))
    np.testing.assert_allclose(z, mu.numpy(), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(z, vae.encode_images(images))  # deterministic: no sampling
    assert vae.reconstruct(images).shape == (3, 128, 128, 3)


# --- RIG's mechanisms --------------------------------------------------------------------------
def test_rig_reward_is_the_negative_l2_latent_distance():
    rig = _rig()
    achieved = np.array([[3.0, 4.0, 0.0, 0.0], [1.0, 1.0, 1.0, 1.0]], dtype=np.float32)
    goal = np.zeros_like(achieved)
    np.testing.assert_allclose(rig.latent_reward(achieved, goal), [-5.0, -2.0])  # L1 would give -7, -4


def test_rig_generated_goals_come_from_the_prior_and_reach_td3(monkeypatch):
    rig = _rig()
    rig.exploration_latents = np.full((100, rig.latent_dim), 5.0, dtype=np.float32)  # far from the prior
    goals = rig.goal_sampler(np.random.default_rng(0))(20_000)
    assert goals.shape == (20_000, rig.latent_dim) and goals.dtype == np.float32
    assert np.abs(goals.mean(0)).max() < 0.05 and np.abs(goals.std(0) - 1).max() < 0.05

    # train_epoch samples HER batches with RIG's reward and the prior as the goal generator
    horizon, d = SPEC.horizon, rig.latent_dim
    buffer = HERReplayBuffer(horizon, d, d, SPEC.action_dim, HERConfig(future_p=0.0, generated_p=1.0))
    rng = np.random.default_rng(1)
    for _ in range(4):
        latents = rng.normal(3.0, 0.1, size=(horizon + 1, d)).astype(np.float32)
        buffer.add_episode(latents, latents, np.full((horizon, d), 10.0, np.float32),
                           rng.uniform(-1, 1, size=(horizon, SPEC.action_dim)).astype(np.float32))
    batches = []
    monkeypatch.setattr(rig.td3, "train", lambda batch: batches.append(batch) or {"losses/qf1_loss": 0.0})
    rig.train_epoch(buffer, np.zeros((1, horizon + 1, d), np.float32), np.random.default_rng(2))
    budget = rig.config.budget
    assert len(batches) == budget.policy_updates_per_epoch
    g = torch.cat([b["goal"] for b in batches]).numpy()
    assert np.abs(g.mean(0)).max() < 0.1 and np.abs(g.std(0) - 1).max() < 0.1  # not the stored goals (10)
    for b in batches[:3]:
        expected = -np.linalg.norm(b["next_obs"].numpy() - b["goal"].numpy(), axis=-1)
        np.testing.assert_allclose(b["reward"].numpy(), expected, rtol=1e-5)


@pytest.mark.parametrize("explore", [True, False])
def test_rig_policy_goal_is_the_goal_latent_for_the_whole_episode(explore):
    rig = _rig()
    envs = FakeEnvs(2, SPEC.horizon)
    ep = run_episodes(envs, rig, [0, 1], SPEC.horizon, explore=explore, random_actions=False, random_action_p=0.0,
                      rng=np.random.default_rng(0))
    z_goal = rig.encode(np.stack(envs.get_attr("goal_image")))
    assert ep.goals.shape == (2, SPEC.horizon, rig.latent_dim)
    np.testing.assert_array_equal(ep.goals, np.broadcast_to(z_goal[:, None], ep.goals.shape))  # no subgoals
    assert np.ptp(ep.latents[0], axis=0).max() > 0  # while the observed latent does move
    np.testing.assert_array_equal(ep.latents[0], rig.encode(envs.frames))


# --- configuration, registration, checkpoints ----------------------------------------------------
def test_rig_is_registered_and_its_vae_config_round_trips():
    config = build_config("rig", "pusher_1", "sapien", 2, "quick", overrides={"vae": {"latent_dim": 8, "beta": 0.5}})
    assert config_from_dict(yaml.safe_load(config_to_yaml(config))) == config
    assert config.vae == VAEConfig(latent_dim=8, beta=0.5) and config.her == RunConfig().her
    method = make_method(config, SPEC)
    assert isinstance(method, RIG) and method.name == "rig" and method.latent_dim == 8
    assert build_config("rig", "pick_place", "sapien", 0, "paper").vae.image_size == 128
    with pytest.raises(ConfigError, match="unknown config key 'vae.latent'"):
        build_config("rig", "push", "pybullet", 0, "smoke", overrides={"vae": {"latent": 2}})
    with pytest.raises(ConfigError, match="vae.image_size"):
        RIG(config, dataclasses.replace(SPEC, image_size=128), 0)


def test_rig_state_dict_restores_the_method():
    rig = _rig(seed=0)
    images = squares(16, seed=4)
    rig.fit_representation(images, 2, np.random.default_rng(0))
    rig.finish_representation(images)
    assert rig.frozen and rig.exploration_latents.shape == (16, rig.latent_dim)
    assert not any(p.requires_grad for p in rig.vae.parameters())
    restored = _rig(seed=1)
    restored.load_state_dict(rig.state_dict())
    assert restored.frozen
    np.testing.assert_array_equal(restored.encode(images), rig.encode(images))
    np.testing.assert_array_equal(restored.exploration_latents, rig.exploration_latents)
    z = rig.encode(images[:2])
    rig.start_episodes(z, z[::-1], explore=False)
    restored.start_episodes(z, z[::-1], explore=False)
    np.testing.assert_array_equal(restored.act(z, 0, False, None)[0], rig.act(z, 0, False, None)[0])
