"""The planning baselines of issue 4: LEAP (baselines/leap.py) and RIS (baselines/ris.py).

End to end under the ``smoke`` budget in both simulators, then one test per mechanism, each of
which fails if the mechanism is absent: LEAP's cost takes the TDM at the segment's horizon, adds
the prior term, reprojects the subgoals through the VAE and warm-starts from the previous plan;
RIS's KL term changes the actor's loss and gradients, its prior is built from pi_H's subgoals,
and pi_H is trained towards the subgoal that minimises D(s, s_g, g).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import yaml

from baselines.leap import LEAP, LEAPConfig, LEAPPlanner, log_prior
from baselines.ris import RIS, RISAgent, RISConfig
from harness.config import BUDGETS, ConfigError, build_config, config_from_dict, config_to_yaml
from harness.train import make_method
from rlcore.her import HERConfig, HERReplayBuffer
from rlcore.rollouts import run_episodes
from rlcore.tdm import TDM
from tests.method_helpers import SPEC, FakeEnvs, smoke_run, squares

torch.set_num_threads(1)

SMALL_CEM = {"population": 64, "elites": 8, "iterations": 3}  # LEAP's 1000 / 50 / 15 where speed matters


def _method(name: str, overrides: dict | None = None, spec=SPEC, seed: int = 0):
    return make_method(build_config(name, "push", "pybullet", seed, "smoke", overrides=overrides), spec)


def _episode(method, n: int = 2, explore: bool = True, horizon: int = SPEC.horizon):
    envs = FakeEnvs(n, horizon)
    return run_episodes(envs, method, list(range(n)), horizon, explore=explore, random_actions=False,
                        random_action_p=0.0, rng=np.random.default_rng(0))


def _buffer(method, ep, her: HERConfig | None = None) -> HERReplayBuffer:
    d = method.latent_dim
    buffer = HERReplayBuffer(SPEC.horizon, d, d, SPEC.action_dim, her or method.config.her)
    for i in range(len(ep.latents)):
        buffer.add_episode(ep.latents[i], ep.latents[i], ep.goals[i], ep.actions[i], ep.bonus[i])
    return buffer


# --- end to end --------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("sim", ["pybullet", "sapien"])
@pytest.mark.parametrize("method", ["leap", "ris"])
def test_leap_and_ris_smoke_runs_train_and_evaluate(tmp_path, method, sim, capsys):
    run = smoke_run(tmp_path, method, sim, capsys)
    out, rows, config, scores = run.out, run.rows, run.config, run.scores
    assert run.result["representation"]["vae/mse"] > 0
    assert scores["reconstruction_mse"] > 0 and scores["policy_episodes"] == 1
    if method == "leap":
        assert config["vae"]["latent_dim"] == 16 and config["leap"]["population"] == 1000
        assert {"losses/tdm_qf1_loss", "losses/qf1_loss", "charts/leap_plan_min_value", "charts/trivial_plan_share",
                "charts/subgoals_reached_share"} <= set(rows[-1])
        assert (out / "figures" / "leap_subgoals.png").is_file()
    else:
        assert config["vae"]["latent_dim"] == 4 and config["ris"]["alpha"] == 0.1
        assert {"losses/ris_qf_loss", "losses/ris_actor_loss", "losses/ris_subgoal_loss", "charts/ris_kl"} <= set(rows[-1])
        assert (out / "figures" / "ris_subgoals.png").is_file()


# --- configuration -------------------------------------------------------------------------------
def test_leap_and_ris_are_registered_with_their_defaults():
    leap = build_config("leap", "pusher_1", "sapien", 1, "quick")
    assert leap.vae.latent_dim == 16 and leap.leap == LEAPConfig() and leap.tdm.max_tau is None
    assert (leap.leap.population, leap.leap.elites, leap.leap.iterations, leap.leap.prior_weight) == (1000, 50, 15, 0.1)
    assert config_from_dict(yaml.safe_load(config_to_yaml(leap))) == leap
    assert build_config("leap", "push", "pybullet", 0, "smoke", overrides={"vae": {"latent_dim": 6}}).vae.latent_dim == 6
    ris = build_config("ris", "push", "pybullet", 0, "quick", overrides={"ris": {"distance_clip": 100}})
    assert ris.vae.latent_dim == 4 and ris.ris == RISConfig(distance_clip=100)
    c = ris.ris
    assert (c.alpha, c.lam, c.epsilon, c.lr_critic, c.lr_actor, c.lr_subgoal, c.n_prior_subgoals) == (
        0.1, 0.1, 1e-4, 1e-3, 1e-4, 1e-4, 10)
    assert ris.ris.batch_size is None and ris.budget.batch_size == 256  # RIS's batch under quick
    assert config_from_dict(yaml.safe_load(config_to_yaml(ris))) == ris
    assert type(make_method(leap, SPEC)) is LEAP and type(make_method(ris, SPEC)) is RIS
    assert config_from_dict({"budget": dict(vars(BUDGETS["smoke"]))}).leap == LEAPConfig()  # an older config.yaml
    with pytest.raises(ConfigError, match="leap.reproject must be one of plan, candidates"):
        build_config("leap", "push", "pybullet", 0, "smoke", overrides={"leap": {"reproject": "everything"}})
    with pytest.raises(ConfigError, match="unknown config key 'ris.beta'"):
        build_config("ris", "push", "pybullet", 0, "smoke", overrides={"ris": {"beta": 1.0}})


# --- LEAP ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("horizon", [12, 20])
def test_leap_cost_uses_the_tdm_at_the_segment_horizon(monkeypatch, horizon):
    spec = dataclasses.replace(SPEC, horizon=horizon)
    method = _method("leap", {"leap": SMALL_CEM}, spec=spec)
    assert isinstance(method.tdm, TDM) and method.segment == horizon // 4
    assert method.planning_tau == method.segment - 1 <= method.tdm.max_tau  # V after the t_n steps of a segment
    taus, real = [], method.tdm.value

    def spy(z, goal, tau=None):
        taus.append(tau)
        return real(z, goal, tau)

    monkeypatch.setattr(method.tdm, "value", spy)
    _episode(method, horizon=horizon)
    assert len(taus) >= 2 * 3 * SMALL_CEM["iterations"] and set(taus) == {method.segment - 1}

    # the cost changes with the horizon: the same plans score differently at another tau
    rng = np.random.default_rng(0)
    z, goal, plans = rng.normal(size=16), rng.normal(size=16), rng.normal(size=(8, 3, 16))
    planner = method._planner(0)
    at_segment = planner.score(z, plans, goal)
    method.planning_tau = 0
    assert not np.allclose(planner.score(z, plans, goal), at_segment)


def test_leap_cost_is_the_weakest_segment_plus_the_prior_term():
    def value(a, b):  # V = -||a - b||_1
        return -np.abs(a - b).sum(-1)

    identity = lambda z: z  # noqa: E731
    rng = np.random.default_rng(1)
    z, goal, plans = np.zeros(2), np.full(2, 3.0), rng.normal(size=(5, 2, 2))
    without = LEAPPlanner(value, 2, LEAPConfig(prior_weight=0.0), identity)
    chain = np.concatenate([np.broadcast_to(z, (5, 1, 2)), plans, np.broadcast_to(goal, (5, 1, 2))], axis=1)
    weakest = (-np.abs(chain[:, 1:] - chain[:, :-1]).sum(-1)).min(1)
    np.testing.assert_allclose(without.score(z, plans, goal), weakest)
    with_prior = LEAPPlanner(value, 2, LEAPConfig(), identity)
    np.testing.assert_allclose(with_prior.score(z, plans, goal) - weakest, 0.1 * log_prior(plans).sum(1))
    assert log_prior(np.zeros(2)) == pytest.approx(-np.log(2 * np.pi))

    # constructed case: a flat value leaves only the prior, which pulls the subgoals to its mode 0
    flat = lambda a, b: np.zeros(len(a))  # noqa: E731
    far, far_goal = np.full(2, 4.0), np.full(2, 4.0)  # the straight-line start is at (4, 4)
    pulled = LEAPPlanner(flat, 2, LEAPConfig(), identity, seed=0).plan(far, far_goal, 2)
    drifted = LEAPPlanner(flat, 2, LEAPConfig(prior_weight=0.0), identity, seed=0).plan(far, far_goal, 2)
    assert np.abs(pulled).max() < 2.5 < np.abs(drifted).min(), (pulled, drifted)


def test_leap_reprojects_subgoals_through_the_vae(monkeypatch):
    method = _method("leap", {"leap": SMALL_CEM})
    z = np.random.default_rng(0).normal(size=(3, method.latent_dim)).astype(np.float32)
    with torch.no_grad():
        expected = method.vae.posterior(method.vae.decode(torch.as_tensor(z)))[0].numpy()
    np.testing.assert_allclose(method.reproject(z), expected, rtol=1e-5, atol=1e-6)  # decode, then encode
    assert not np.allclose(method.reproject(z), z)

    calls, real = [], method.vae.reproject
    monkeypatch.setattr(method.vae, "reproject", lambda latents: calls.append(real(latents)) or calls[-1])
    ep = _episode(method)
    assert len(calls) == 2 * method.n_subgoals and all(c.shape[-1] == method.latent_dim for c in calls)
    # the policy pursues the reprojected plans: env 0's first plan, env 1's first plan, then the replans
    np.testing.assert_array_equal(ep.goals[0, 0], calls[0][0])
    np.testing.assert_array_equal(ep.goals[1, 0], calls[1][0])
    np.testing.assert_array_equal(ep.goals[0, method.segment], calls[2][0])


@pytest.mark.parametrize("mode", ["plan", "candidates"])
def test_leap_planner_reprojection_modes(mode):
    """A stand-in manifold: the integer grid. "plan" snaps the plan CEM returns; "candidates"
    snaps every candidate before it is scored."""
    seen = []

    def snap(latents):
        seen.append(len(latents))
        return np.round(latents)

    config = LEAPConfig(**SMALL_CEM, reproject=mode)
    planner = LEAPPlanner(lambda a, b: -np.abs(a - b).sum(-1), 2, config, snap, seed=0)
    plan = planner.plan(np.zeros(2), np.full(2, 5.0), 3)
    np.testing.assert_array_equal(plan, np.round(plan))
    if mode == "plan":
        assert seen == [3]
    else:
        assert seen == [config.population * 3] * config.iterations
    np.testing.assert_array_equal(planner._previous, plan)  # the warm start of the next plan


def test_leap_plan_is_warm_started_from_the_previous_plan(monkeypatch):
    planner = LEAPPlanner(lambda a, b: -np.abs(a - b).sum(-1), 2, LEAPConfig(**SMALL_CEM), lambda z: z, seed=0)
    first_candidates = []
    real = planner.segment_values

    def spy(z_start, plans, z_goal):
        first_candidates.append(plans[0].copy())  # the CEM mean is always candidate 0
        return real(z_start, plans, z_goal)

    monkeypatch.setattr(planner, "segment_values", spy)
    z, goal = np.zeros(2), np.full(2, 4.0)
    first = planner.plan(z, goal, 3)
    np.testing.assert_allclose(first_candidates[0], [[1, 1], [2, 2], [3, 3]])  # no previous plan: the line
    first_candidates.clear()
    second = planner.plan(np.full(2, 1.0), goal, 2)
    np.testing.assert_array_equal(first_candidates[0], first[-2:])  # warm start: the remaining subgoals
    assert second.shape == (2, 2)
    planner.reset()
    first_candidates.clear()
    planner.plan(z, goal, 3)
    np.testing.assert_allclose(first_candidates[0], [[1, 1], [2, 2], [3, 3]])  # a new episode starts afresh


def test_leap_trains_tdm_and_policy_on_latent_rewards_and_restores(monkeypatch):
    method = _method("leap", {"leap": SMALL_CEM})
    achieved = np.array([[3.0, 4.0] + [0.0] * 14], dtype=np.float32)
    assert method.latent_reward(achieved, np.zeros_like(achieved)) == pytest.approx([-7.0])  # L1
    ep = _episode(method)
    buffer = _buffer(method, ep, HERConfig(future_p=0.0, generated_p=1.0))
    goals = []
    real_td3 = method.td3.train
    monkeypatch.setattr(method.td3, "train", lambda batch: goals.append(batch["goal"]) or real_td3(batch))
    metrics = method.train_epoch(buffer, ep.latents, np.random.default_rng(1))
    budget = method.config.budget
    assert method.tdm.total_updates == budget.policy_updates_per_epoch and len(goals) == budget.policy_updates_per_epoch
    g = torch.cat(goals).numpy()
    assert abs(g.mean()) < 0.1 and abs(g.std() - 1) < 0.1  # HER's generated goals: the VAE prior
    assert {"losses/tdm_qf1_loss", "losses/qf1_loss", "charts/leap_plan_min_value"} <= set(metrics)

    restored = _method("leap", {"leap": SMALL_CEM}, seed=1)
    restored.load_state_dict(method.state_dict())
    z = ep.latents[0]
    np.testing.assert_array_equal(restored.subgoal_value(z[0], z), method.subgoal_value(z[0], z))
    np.testing.assert_array_equal(restored.encode(squares(2, 0)), method.encode(squares(2, 0)))


# --- RIS -------------------------------------------------------------------------------------------
def _ris_batch(n: int = 32, d: int = 4, a: int = 4, seed: int = 0) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(seed)
    batch = {k: torch.as_tensor(rng.normal(size=(n, d)), dtype=torch.float32) for k in ("obs", "next_obs", "goal")}
    batch["action"] = torch.as_tensor(rng.uniform(-1, 1, size=(n, a)), dtype=torch.float32)
    batch["reward"] = -(batch["next_obs"] - batch["goal"]).norm(dim=-1)
    return batch


def test_ris_kl_term_changes_the_actor_loss_and_its_gradients():
    torch.manual_seed(0)
    plain = RISAgent(4, 4, RISConfig(alpha=0.0, hidden=(32, 32)))
    regularised = RISAgent(4, 4, RISConfig(alpha=0.1, hidden=(32, 32)))
    regularised.load_state_dict(plain.state_dict())
    batch = _ris_batch()
    with torch.no_grad():  # a trained actor differs from its target: the prior then differs from pi
        for p in plain.actor.parameters():
            p.add_(0.3 * torch.randn_like(p))
    regularised.actor.load_state_dict(plain.actor.state_dict())
    subgoals = plain.sample_subgoals(batch["obs"], batch["goal"], 10)
    losses, grads = [], []
    for agent in (plain, regularised):
        torch.manual_seed(1)  # the same u ~ pi for both
        loss, kl = agent.actor_loss(batch["obs"], batch["goal"], subgoals)
        agent.actor.zero_grad()
        loss.backward()
        losses.append((loss.item(), kl.detach()))
        grads.append(torch.cat([p.grad.flatten() for p in agent.actor.parameters()]))
    (loss0, kl0), (loss1, kl1) = losses
    torch.testing.assert_close(kl0, kl1)
    assert loss1 - loss0 == pytest.approx(0.1 * kl1.mean().item(), rel=1e-4, abs=1e-6)
    assert abs(kl1.mean().item()) > 1e-3 and not torch.allclose(grads[0], grads[1])


def test_ris_prior_averages_the_target_policy_over_pi_h_subgoals(monkeypatch):
    torch.manual_seed(0)
    agent = RISAgent(4, 4, RISConfig(hidden=(32, 32)))
    batch = _ris_batch(n=8)
    obs, goal = batch["obs"], batch["goal"]
    with torch.no_grad():
        imagined = agent.subgoal_policy(obs, goal)
    drawn = agent.sample_subgoals(obs, goal, 10)
    assert drawn.shape == (8, 10, 4)
    # pi_H's samples, not the goal: each row's draws are spread around that row's pi_H mean
    assert (drawn.mean(1) - imagined.loc).abs().mean() < (drawn.mean(1) - goal).abs().mean()

    prior_inputs = []
    real_forward = agent.actor_target.forward
    monkeypatch.setattr(agent.actor_target, "forward",
                        lambda o, g: prior_inputs.append((o.detach().clone(), g.detach().clone())) or real_forward(o, g))
    torch.manual_seed(2)
    _, kl = agent.actor_loss(obs, goal)
    (o, g), = prior_inputs
    assert o.shape == g.shape == (8, agent.config.n_prior_subgoals, 4)
    torch.testing.assert_close(o, obs.unsqueeze(1).expand(-1, 10, -1))
    torch.manual_seed(2)
    agent.actor(obs, goal).rsample()  # the same u, then the same K draws from pi_H
    torch.testing.assert_close(g, agent.sample_subgoals(obs, goal, 10))

    # a constructed pi_H: a point mass at m makes the prior pi_targ(. | s, m), and the KL follows m
    kls = []
    for m in (goal, obs):
        point = torch.distributions.Laplace(m, torch.full_like(m, 1e-6))
        monkeypatch.setattr(agent, "subgoal_policy", lambda o_, g_, point=point: point)
        torch.manual_seed(3)
        _, kl = agent.actor_loss(obs, goal)
        torch.manual_seed(3)
        dist = agent.actor(obs, goal)
        u = dist.rsample()
        expected = dist.log_prob(u).sum(-1) - torch.log(real_forward(obs, m).log_prob(u).sum(-1).exp() + 1e-4)
        torch.testing.assert_close(kl, expected, rtol=1e-4, atol=1e-5)
        kls.append(kl.detach())
    assert not torch.allclose(kls[0], kls[1])


def test_ris_high_level_policy_learns_the_subgoal_that_minimises_d(monkeypatch):
    """1-D latents, s = 0, g = 10, a constructed value V(a, b) = -|a - b|: D(s, s_g, g) =
    max(|s_g|, |10 - s_g|) is smallest at the midpoint 5. The candidates pile up near 0 (their
    median is 2.5), so pi_H only reaches 5 if it weights them by their advantage."""

    def trained_mean(lam):
        torch.manual_seed(0)
        agent = RISAgent(1, 1, RISConfig(hidden=(32, 32), lr_subgoal=3e-3, lam=lam))
        monkeypatch.setattr(agent, "value", lambda a, b: -(a - b).abs().sum(-1))
        obs, goal = torch.zeros(256, 1), torch.full((256, 1), 10.0)
        assert torch.allclose(agent.distance(obs, torch.full((256, 1), 5.0), goal), torch.full((256,), 5.0))
        rng = np.random.default_rng(0)
        for _ in range(400):
            candidates = torch.as_tensor(10 * rng.random((256, 1)) ** 2, dtype=torch.float32)
            loss, advantage = agent.subgoal_loss(obs, goal, candidates)
            agent.subgoal_optimizer.zero_grad()
            loss.backward()
            agent.subgoal_optimizer.step()
        with torch.no_grad():
            return agent.subgoal_policy(obs[:1], goal[:1]).loc.item()

    assert trained_mean(0.1) == pytest.approx(5.0, abs=0.6)
    assert trained_mean(1e6) == pytest.approx(2.5, abs=0.6)  # uniform weights: the candidates' median


def test_ris_trains_on_relabelled_batches_and_buffer_subgoals_and_restores(monkeypatch):
    method = _method("ris")
    ep = _episode(method)
    z_goal = method.encode(np.stack(FakeEnvs(2, SPEC.horizon).get_attr("goal_image")))
    np.testing.assert_array_equal(ep.goals, np.broadcast_to(z_goal[:, None], ep.goals.shape))  # acts on the goal
    z = ep.latents[:, 0]
    np.testing.assert_array_equal(method.act(z, 0, False, None)[0], method.act(z, 0, False, None)[0])
    assert not np.array_equal(method.act(z, 0, True, np.random.default_rng(0))[0], method.act(z, 0, False, None)[0])

    buffer = _buffer(method, ep, HERConfig(future_p=0.0, generated_p=1.0))
    calls = []
    real = method.agent.train
    monkeypatch.setattr(method.agent, "train", lambda batch, candidates: calls.append((batch, candidates)) or real(batch, candidates))
    metrics = method.train_epoch(buffer, ep.latents, np.random.default_rng(1))
    budget = method.config.budget
    assert len(calls) == budget.policy_updates_per_epoch and method.agent.total_updates == len(calls)
    stored = ep.latents.reshape(-1, method.latent_dim)
    for batch, candidates in calls[:3]:
        assert batch["obs"].shape[0] == candidates.shape[0] == budget.batch_size
        assert all(any(np.array_equal(c, s) for s in stored) for c in candidates.numpy())  # the buffer's states
        np.testing.assert_allclose(batch["reward"].numpy(),
                                   -np.linalg.norm(batch["next_obs"].numpy() - batch["goal"].numpy(), axis=-1), rtol=1e-5)
    g = torch.cat([b["goal"] for b, _ in calls]).numpy()
    assert abs(g.mean()) < 0.1 and abs(g.std() - 1) < 0.1  # generated goals from the VAE prior, as RIG's
    assert {"losses/ris_qf_loss", "losses/ris_actor_loss", "losses/ris_subgoal_loss", "charts/ris_kl"} <= set(metrics)

    restored = _method("ris", seed=1)
    restored.load_state_dict(method.state_dict())
    restored.start_episodes(z, z_goal, explore=False)
    np.testing.assert_array_equal(restored.act(z, 0, False, None)[0], method.act(z, 0, False, None)[0])
    np.testing.assert_array_equal(restored.imagined_subgoal(z, z_goal), method.imagined_subgoal(z, z_goal))
