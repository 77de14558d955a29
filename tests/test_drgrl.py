"""DR-GRL (baselines/drgrl.py) and the DRM option it needs (``DRMConfig.robot_branch``).

End to end under the ``smoke`` budget in both simulators, and one test per mechanism, each of
which fails if the mechanism is absent: DRM without its robot branch explains every pixel with
two components (background and object cells); the latent is built from the cells' z^where and
z^what, grouped into appearance slots that keep an object's slot when it changes cells; the slot
prototypes come from the present cells; the reward is the negative L2 distance between the slots'
centres; generated goals recombine seen slots; no planner is ever built and the policy pursues the
goal latent for the whole episode. And REPlan's default DRM is unchanged by the option (golden
losses recorded before the option existed).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
import yaml

from baselines.drgrl import DRGRL, DRGRLConfig, recombined_goals, slot_latent
from cli.main import main
from harness.config import ConfigError, build_config, config_from_dict, config_to_yaml
from harness.machine import machine_kind
from harness.train import make_method
from replan.drm import DRM, DRMConfig, images_to_tensor
from rlcore.her import HERConfig, HERReplayBuffer
from rlcore.rollouts import run_episodes
from tests.golden.regenerate import UNRECORDED_MACHINE
from tests.method_helpers import SPEC, FakeEnvs, smoke_run, squares

torch.set_num_threads(1)

SMALL_DRM = dict(image_size=32, cell_px=16, glimpse_px=8)  # 2 x 2 cells: fast


def _drgrl(seed: int = 0, overrides: dict | None = None) -> DRGRL:
    return DRGRL(build_config("dr-grl", "push", "pybullet", seed, "smoke", overrides=overrides), SPEC, seed)


# --- end to end --------------------------------------------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("sim", ["pybullet", "sapien"])
def test_drgrl_smoke_run_trains_and_evaluates(tmp_path, sim, capsys):
    run = smoke_run(tmp_path, "dr-grl", sim, capsys)
    out, rows, config, scores = run.out, run.rows, run.config, run.scores
    representation = run.result["representation"]
    assert "drgrl/slots_from_present" in representation and "drm/robot_fraction" not in representation
    assert "losses/qf1_loss" in rows[-1]
    assert config["drm"]["robot_branch"] is False and config["drgrl"]["reward_norm"] == "l2"
    assert "robot_iou" not in scores  # no robot mask to score
    assert 0.0 <= scores["foreground_iou"] <= 1.0 and scores["reconstruction_mse"] > 0
    assert scores["object_position_error_m"] >= 0 and 0.0 <= scores["object_cell_hit_rate"] <= 1.0
    assert {"object_iou", "object_distance_spearman", "robot_distance_spearman"} <= set(scores)
    assert (out / "figures" / "drgrl_decomposition.png").is_file()
    if sim == "pybullet":  # a finished run is re-measured from its checkpoint
        (out / "diagnose.json").unlink()
        assert main(["diagnose", str(out), "--episodes", "2"]) == 0
        assert (out / "diagnose.json").is_file()


# --- DRM without its robot branch -----------------------------------------------------------------
def test_drm_without_robot_branch_mixes_only_background_and_object_cells():
    torch.manual_seed(0)
    drm = DRM(DRMConfig(**SMALL_DRM, robot_branch=False))
    assert not [name for name, _ in drm.named_parameters() if name.startswith("ro_")]
    images = images_to_tensor(squares(4, seed=0, size=32))
    drm.eval()
    with torch.no_grad():
        out = drm(images, sample=False)
    assert out.mask_robot is None and out.rgb_robot is None and out.z_ro_mask is None and out.z_ro_rgb is None
    mask_bg = 1 - out.mask_objects
    torch.testing.assert_close(out.recon, out.mask_objects * out.rgb_objects + mask_bg * out.rgb_bg)
    # Eq. 1 with exactly two components: the objects' cells and the background
    normal = torch.distributions.Normal
    two = torch.logsumexp(torch.stack([
        torch.log(out.mask_objects + 1e-5) + normal(out.rgb_objects, 0.15).log_prob(images),
        torch.log(mask_bg.clamp_min(0) + 1e-5) + normal(out.rgb_bg, 0.15).log_prob(images),
    ]), dim=0).flatten(1).sum(1).mean()
    torch.testing.assert_close(out.losses["log_likelihood"], two)
    assert float(out.losses["kl_robot"]) == 0.0 and float(out.losses["loss_inter"]) == 0.0
    metrics = drm.train_step(images, drm.optimizers())
    assert np.isfinite(metrics["drm/loss"]) and metrics["drm/kl_robot"] == 0.0


def test_drgrl_has_no_robot_branch_and_refuses_one():
    config = build_config("dr-grl", "push", "pybullet", 0, "smoke")
    assert config.drm.robot_branch is False and build_config("replan", "push", "pybullet", 0, "smoke").drm.robot_branch
    method = DRGRL(config, SPEC, 0)
    assert not hasattr(method.drm, "ro_encoder") and not hasattr(method.drm, "ro_mask_decoder")
    with pytest.raises(ConfigError, match="robot_branch"):
        build_config("dr-grl", "push", "pybullet", 0, "smoke", overrides={"drm": {"robot_branch": True}})
    with pytest.raises(ConfigError, match="robot_branch"):
        DRGRL(build_config("replan", "push", "pybullet", 0, "smoke"), SPEC, 0)


def _golden_squares(n: int, seed: int, size: int) -> np.ndarray:
    """The images the golden losses below were recorded on (12 px red squares on grey)."""
    rng = np.random.default_rng(seed)
    images = np.full((n, size, size, 3), 200, np.uint8)
    for i, (x, y) in enumerate(rng.integers(0, size - 12, size=(n, 2))):
        images[i, y: y + 12, x: x + 12] = (255, 0, 0)
    return images


# recorded with replan/drm.py before robot_branch existed (commit cacc239; seed 0, 4 steps, 32 px,
# 2 x 2 cells, 1 torch thread), once per kind of machine: the updates' rounding differs between CPUs
# and compounds, so that by step 4 loss_inter is 0.585 on the machine of the first recording and 0.541
# on an AMD EPYC with AVX2 (0.533 with AVX-512: recorded 2026-12-19 with commit cacc239's drm.py on
# that machine, which today's drm.py reproduces bit for bit there). The test passes when the
# default DRM reproduces one kind's losses.
GOLDEN_LOSSES = {
    UNRECORDED_MACHINE: [
        {"loss": 443.37701416015625, "log_likelihood": -422.6446533203125, "kl_robot": 2.8378500938415527,
         "loss_inter": 17.706764221191406, "kl_where": 235.3078155517578},
        {"loss": -328.3898010253906, "log_likelihood": 338.6919250488281, "kl_robot": 6.49214506149292,
         "loss_inter": 1.3901525735855103, "kl_where": 310.9066162109375},
        {"loss": -756.55908203125, "log_likelihood": 770.3947143554688, "kl_robot": 10.631858825683594,
         "loss_inter": 0.9013853669166565, "kl_where": 328.93402099609375},
        {"loss": -1006.7030029296875, "log_likelihood": 1025.1943359375, "kl_robot": 14.994155883789062,
         "loss_inter": 0.5853610038757324, "kl_where": 323.4744873046875},
    ],
    "x86_64-AuthenticAMD-avx2": [
        {"loss": 443.3770751953125, "log_likelihood": -422.64471435546875, "kl_robot": 2.8378498554229736,
         "loss_inter": 17.70676612854004, "kl_where": 235.3078155517578},
        {"loss": -328.3846435546875, "log_likelihood": 338.6868896484375, "kl_robot": 6.4921464920043945,
         "loss_inter": 1.3902817964553833, "kl_where": 310.9071044921875},
        {"loss": -757.0455322265625, "log_likelihood": 770.86279296875, "kl_robot": 10.631719589233398,
         "loss_inter": 0.8832381367683411, "kl_where": 328.91571044921875},
        {"loss": -1009.2732543945312, "log_likelihood": 1027.6910400390625, "kl_robot": 14.985932350158691,
         "loss_inter": 0.5407609939575195, "kl_where": 316.7289123535156},
    ],
    "x86_64-AuthenticAMD-avx512f": [
        {"loss": 443.3770446777344, "log_likelihood": -422.64471435546875, "kl_robot": 2.8378498554229736,
         "loss_inter": 17.70676612854004, "kl_where": 235.3078155517578},
        {"loss": -328.3838195800781, "log_likelihood": 338.6860656738281, "kl_robot": 6.492146015167236,
         "loss_inter": 1.3903043270111084, "kl_where": 310.90728759765625},
        {"loss": -757.0989990234375, "log_likelihood": 770.9127197265625, "kl_robot": 10.631697654724121,
         "loss_inter": 0.8797575235366821, "kl_where": 328.912353515625},
        {"loss": -1009.371337890625, "log_likelihood": 1027.7783203125, "kl_robot": 14.984773635864258,
         "loss_inter": 0.5327418446540833, "kl_where": 316.13458251953125},
    ],
}


def test_default_drm_is_unchanged_by_the_robot_branch_option():
    assert DRMConfig().robot_branch is True
    default = DRM(DRMConfig())
    assert [name for name, _ in default.named_children()] == [
        "bg_encoder", "bg_decoder", "ro_encoder", "ro_mask_decoder", "ro_rgb_decoder", "obj_encoder", "head_pres",
        "head_where", "head_depth", "glimpse_encoder", "glimpse_decoder"]
    assert sum(p.numel() for p in default.parameters()) == 567_690
    torch.manual_seed(0)
    drm = DRM(DRMConfig(**SMALL_DRM))
    optimizers = drm.optimizers()
    images = images_to_tensor(_golden_squares(8, 0, 32))
    drm.init_background(images)
    losses = [drm.train_step(images, optimizers) for _ in range(4)]

    def first_difference(golden: list[dict]) -> str | None:
        for step, (recorded, metrics) in enumerate(zip(golden, losses)):
            for name, value in recorded.items():
                if metrics[f"drm/{name}"] != pytest.approx(value, rel=1e-4):
                    return f"step {step}: {name} {metrics[f'drm/{name}']} vs {value}"
        return None

    differences = {machine: first_difference(golden) for machine, golden in GOLDEN_LOSSES.items()}
    assert None in differences.values(), (
        f"the default DRM reproduces no machine kind's recorded losses (this is {machine_kind()}): {differences}")


# --- the latent: appearance slots of object cells -----------------------------------------------
def _cells(centres, present, whats):
    """A frame's cells as DRM.cell_latents gives them: pres logits (1,N), z^where (1,N,4), z^what (1,N,Z)."""
    centres = torch.as_tensor(centres, dtype=torch.float32)
    where = torch.cat([torch.full_like(centres, 0.2), centres], dim=-1)[None]
    logit = torch.as_tensor([4.0 if p else -4.0 for p in present])[None]
    return logit, where, torch.as_tensor(whats, dtype=torch.float32)[None]


PROTOTYPES = torch.tensor([[5.0, 5.0], [-5.0, -5.0]])  # slot 0 looks like (5, 5), slot 1 like (-5, -5)


def test_slot_latent_is_the_mean_where_count_and_what_of_each_slots_present_cells():
    centres = [[-0.5, -0.5], [-0.3, -0.5], [0.5, 0.5], [0.0, 0.9]]
    whats = [[5.0, 4.0], [4.0, 5.0], [-5.0, -6.0], [5.0, 5.0]]
    z = slot_latent(*_cells(centres, [True, True, True, False], whats), PROTOTYPES)[0].numpy()
    assert z.shape == (2 * (3 + 2),)
    slot0, slot1 = z[:5], z[5:]
    np.testing.assert_allclose(slot0, [-0.8 / 2.001, -1.0 / 2.001, 2.0, 9.005 / 2.001, 9.005 / 2.001], rtol=1e-5)
    np.testing.assert_allclose(slot1, [0.5 / 1.001, 0.5 / 1.001, 1.0, -5.005 / 1.001, -6.005 / 1.001], rtol=1e-5)
    # a present cell's z^where moves its slot's centre; an absent cell's moves nothing
    moved = [list(c) for c in centres]
    moved[2] = [0.1, -0.7]
    z_moved = slot_latent(*_cells(moved, [True, True, True, False], whats), PROTOTYPES)[0].numpy()
    np.testing.assert_allclose(z_moved[5:7], np.array([0.1, -0.7]) / 1.001, rtol=1e-5)
    np.testing.assert_array_equal(z_moved[:5], slot0)
    moved[3] = [-0.9, -0.9]
    np.testing.assert_array_equal(slot_latent(*_cells(moved, [True, True, True, False], whats), PROTOTYPES)[0].numpy(),
                                  z_moved)
    # an empty slot reads centre 0, no cells, its prototype's look
    empty = slot_latent(*_cells(centres, [True, True, False, False], whats), PROTOTYPES)[0].numpy()
    np.testing.assert_allclose(empty[5:], [0.0, 0.0, 0.0, -5.0, -5.0], atol=1e-6)


def test_an_objects_slot_follows_its_appearance_not_its_grid_cell():
    """Hazard 1: the puck moves from cell 0 to cell 3 and the arm the other way; the puck's slot
    (its appearance class) still holds the puck, where a latent in raster order would swap them."""
    puck, arm = [5.0, 5.0], [-5.0, -5.0]
    before = slot_latent(*_cells([[-0.5, -0.5], [0, 0], [0, 0], [0.5, 0.5]], [1, 0, 0, 1], [puck, arm, arm, arm]),
                         PROTOTYPES)[0].numpy()
    after = slot_latent(*_cells([[-0.5, -0.5], [0, 0], [0, 0], [0.6, 0.4]], [1, 0, 0, 1], [arm, arm, arm, puck]),
                        PROTOTYPES)[0].numpy()
    np.testing.assert_allclose(before[:2], np.array([-0.5, -0.5]) / 1.001, rtol=1e-5)  # slot 0: the puck, in cell 0
    np.testing.assert_allclose(after[:2], np.array([0.6, 0.4]) / 1.001, rtol=1e-5)  # slot 0: the puck, in cell 3
    np.testing.assert_allclose(after[5:7], np.array([-0.5, -0.5]) / 1.001, rtol=1e-5)  # slot 1: the arm


def test_encode_reads_only_the_object_cells(monkeypatch):
    method = _drgrl()
    Z = method.config.drm.z_what
    method.prototypes = torch.zeros(method.n_slots, Z)
    method.prototypes[0], method.prototypes[1] = 5.0, -5.0
    method.prototypes[2], method.prototypes[3] = 20.0, -20.0
    n = method.drm.n_cells
    state = {"centre": [0.25, -0.5]}

    def cells(images):
        B = len(images)
        logit = torch.full((B, n), -4.0)
        logit[:, 0] = 4.0
        where = torch.zeros(B, n, 4)
        where[:, 0, 2:] = torch.tensor(state["centre"])
        what = torch.full((B, n, Z), -5.0)
        what[:, 0] = 5.0
        return logit, where, what

    monkeypatch.setattr(method.drm, "cell_latents", cells)
    images = squares(2, seed=0)
    z = method.encode(images)
    np.testing.assert_array_equal(z[0], z[1])  # different images, same cells: nothing else enters
    np.testing.assert_allclose(z[0, :3], [0.25 / 1.001, -0.5 / 1.001, 1.0], rtol=1e-5)
    state["centre"] = [-0.75, 0.5]
    np.testing.assert_allclose(method.encode(images)[0, :2], np.array([-0.75, 0.5]) / 1.001, rtol=1e-5)
    assert method.latent_dim == 4 * (3 + Z)


def test_slot_prototypes_are_fitted_on_present_cells_largest_first(monkeypatch):
    method = _drgrl(overrides={"drgrl": {"slots": 2}})
    n, Z = method.drm.n_cells, method.config.drm.z_what
    rng = np.random.default_rng(0)

    def cells(images):  # per frame: 3 present cells that look like (5, ...), 1 like (-5, ...), the rest absent ~0
        B = len(images)
        logit = torch.full((B, n), -4.0)
        logit[:, :4] = 4.0
        what = torch.as_tensor(rng.normal(0, 0.1, size=(B, n, Z)), dtype=torch.float32)
        what[:, :3] += 5.0
        what[:, 3] -= 5.0
        return logit, torch.zeros(B, n, 4), what

    monkeypatch.setattr(method.drm, "cell_latents", cells)
    metrics = method.fit_slots(squares(10, seed=1))
    assert metrics == {"drgrl/slots_from_present": 1.0, "drgrl/present_cells_per_image": 4.0}
    np.testing.assert_allclose(method.prototypes[0].numpy(), 5.0, atol=0.1)  # the larger class first
    np.testing.assert_allclose(method.prototypes[1].numpy(), -5.0, atol=0.1)  # the absent cells' ~0 is no slot


# --- reward, generated goals ---------------------------------------------------------------------
def test_reward_is_the_negative_l2_distance_between_slot_centres():
    method = _drgrl()
    D, W = method.latent_dim, method.slot_width
    rng = np.random.default_rng(0)
    achieved, goal = rng.normal(size=(5, D)).astype(np.float32), rng.normal(size=(5, D)).astype(np.float32)
    where = np.zeros(W, dtype=bool)
    where[:2] = True
    where = np.tile(where, method.n_slots)
    expected = -np.linalg.norm(achieved[:, where] - goal[:, where], axis=-1)
    np.testing.assert_allclose(method.latent_reward(achieved, goal), expected, rtol=1e-5)
    changed = achieved.copy()
    changed[:, ~where] += 3.0  # counts and appearance do not enter
    np.testing.assert_allclose(method.latent_reward(changed, goal), expected, rtol=1e-5)
    l1 = _drgrl(overrides={"drgrl": {"reward_norm": "l1", "reward_attributes": ["where", "what"]}})
    mask = l1.attribute_mask(("where", "what"))
    np.testing.assert_allclose(l1.latent_reward(achieved, goal), -np.abs(achieved - goal)[:, mask].sum(-1), rtol=1e-5)


def test_generated_goals_recombine_seen_slots_and_train_td3_with_the_reward(monkeypatch):
    method = _drgrl()
    K, W, D = method.n_slots, method.slot_width, method.latent_dim
    rng = np.random.default_rng(0)
    method.pool = (np.arange(50)[:, None] * 1.0 + np.zeros((1, D))).astype(np.float32)  # latent i is all i
    goals = recombined_goals(method.pool, 400, K, rng).reshape(400, K, W)
    assert (goals == goals[..., :1]).all()  # each slot is one seen latent's slot, whole
    assert (np.ptp(goals[..., 0], axis=1) > 0).mean() > 0.9  # slots from different seen latents
    # train_epoch: HER batches with DR-GRL's reward and recombined generated goals
    horizon = SPEC.horizon
    buffer = HERReplayBuffer(horizon, D, D, SPEC.action_dim, HERConfig(future_p=0.0, generated_p=1.0))
    for _ in range(3):
        latents = rng.normal(size=(horizon + 1, D)).astype(np.float32)
        buffer.add_episode(latents, latents, np.full((horizon, D), 1e3, np.float32),
                           rng.uniform(-1, 1, size=(horizon, SPEC.action_dim)).astype(np.float32))
    batches = []
    monkeypatch.setattr(method.td3, "train", lambda batch: batches.append(batch) or {"losses/qf1_loss": 0.0})
    method.train_epoch(buffer, np.full((1, horizon + 1, D), 60.0, np.float32), np.random.default_rng(1))
    assert len(batches) == method.config.budget.policy_updates_per_epoch
    assert method.pool[-1, 0] == 60.0  # this epoch's latents join the pool
    for batch in batches[:3]:
        goal = batch["goal"].numpy().reshape(-1, K, W)
        assert (goal == goal[..., :1]).all() and goal.max() <= 60.0  # never the stored goal (1e3)
        np.testing.assert_allclose(batch["reward"].numpy(),
                                   method.latent_reward(batch["next_obs"].numpy(), batch["goal"].numpy()), rtol=1e-5)
    seen = _drgrl(overrides={"drgrl": {"generated_goals": "seen"}})
    seen.pool = method.pool
    assert all((g == g[0]).all() for g in seen.goal_sampler(rng)(20))  # whole seen latents


# --- no planning -----------------------------------------------------------------------------------
@pytest.mark.parametrize("explore", [True, False])
def test_no_planner_and_the_policy_pursues_the_goal_latent_all_episode(monkeypatch, explore):
    import replan.planner

    def no_planner(*args, **kwargs):
        raise AssertionError("DR-GRL built a planner")

    monkeypatch.setattr(replan.planner.CEMPlanner, "__init__", no_planner)
    method = _drgrl()
    frames = squares(20, seed=5)
    method.finish_representation(frames)
    conditioned = []
    select = method.td3.select_action
    monkeypatch.setattr(method.td3, "select_action",
                        lambda z, g, rng=None: conditioned.append(np.array(g)) or select(z, g, rng))
    envs = FakeEnvs(2, SPEC.horizon)
    ep = run_episodes(envs, method, [0, 1], SPEC.horizon, explore=explore, random_actions=False, random_action_p=0.0,
                      rng=np.random.default_rng(0))
    z_goal = method.encode(np.stack(envs.get_attr("goal_image")))
    np.testing.assert_array_equal(ep.goals, np.broadcast_to(z_goal[:, None], ep.goals.shape))
    assert len(conditioned) == SPEC.horizon and all((g == z_goal).all() for g in conditioned)
    np.testing.assert_array_equal(ep.latents[0], method.encode(envs.frames))
    assert np.ptp(ep.latents[0], axis=0).max() > 0  # while the observed latent does move
    assert not [k for k in vars(method) if "plan" in k.lower()]


def test_consistency_survives_a_latent_that_never_moves(monkeypatch, tmp_path):
    """No cell on (DRM's known failure): every sweep image has the same latent; the scores say so
    (NaN) instead of t-SNE crashing on identical points."""
    import rlcore.consistency

    method = _drgrl()
    sweep = (squares(6, seed=0), np.random.default_rng(0).uniform(size=(6, 2)))
    monkeypatch.setattr(rlcore.consistency, "object_sweep", lambda env, seed, n: sweep)
    monkeypatch.setattr(rlcore.consistency, "robot_sweep", lambda env, seed, n: sweep)
    monkeypatch.setattr(method, "encode", lambda images: np.zeros((len(images), method.latent_dim), np.float32))
    scores = method._consistency(None, 0, 3, tmp_path)
    assert np.isnan(scores["object_distance_spearman"]) and np.isnan(scores["robot_distance_spearman"])
    assert (tmp_path / "drm_consistency.png").is_file()


# --- configuration, registration, checkpoints ----------------------------------------------------
def test_drgrl_is_registered_and_its_config_round_trips():
    config = build_config("dr-grl", "pusher_1", "sapien", 2, "quick",
                          overrides={"drgrl": {"slots": 3, "reward_attributes": ["where", "pres"]}})
    assert config_from_dict(yaml.safe_load(config_to_yaml(config))) == config
    assert config.drgrl == DRGRLConfig(slots=3, reward_attributes=("where", "pres"))
    method = make_method(config, SPEC)
    assert isinstance(method, DRGRL) and method.name == "dr-grl" and method.latent_dim == 3 * (3 + 16)
    assert build_config("dr-grl", "pick_place", "sapien", 0, "paper").drm.image_size == 128
    for bad in ({"reward_norm": "l3"}, {"reward_attributes": ["colour"]}, {"generated_goals": "prior"},
                {"slots": 0}):
        with pytest.raises(ConfigError, match="drgrl"):
            build_config("dr-grl", "push", "pybullet", 0, "smoke", overrides={"drgrl": bad})


def test_drgrl_state_dict_restores_the_method():
    method = _drgrl(seed=0)
    images = squares(16, seed=4)
    method.fit_representation(images, 2, np.random.default_rng(0))
    method.finish_representation(images)
    assert method.frozen and not any(p.requires_grad for p in method.drm.parameters())
    assert method.pool.shape == (16, method.latent_dim)
    restored = _drgrl(seed=1)
    restored.load_state_dict(method.state_dict())
    assert restored.frozen
    torch.testing.assert_close(restored.prototypes, method.prototypes)
    np.testing.assert_array_equal(restored.encode(images), method.encode(images))
    z = method.encode(images[:2])
    method.start_episodes(z, z[::-1], explore=False)
    restored.start_episodes(z, z[::-1], explore=False)
    np.testing.assert_array_equal(restored.act(z, 0, False, None)[0], method.act(z, 0, False, None)[0])
