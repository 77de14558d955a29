"""PyBullet and SAPIEN agree: episodes, camera geometry, end-effector motion, free fall, and
hybrid mode (physics in one simulator, images from the other)."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import yaml

import sims
from sims.choices import SIMULATORS
from sims.pybullet_backend import PyBulletBackend
from sims.sapien_backend import SapienBackend
from sims.scene import parse_scene
from sims.tasks import BUNDLED_TASKS_DIR
from tests.helpers import TASKS, label_centroid, seeded_actions, silhouette, top_face_point

CENTROID_TOL_PX = 1.5
CENTROID_BIAS_TOL_PX = 0.25  # mean offset over many bodies: a half-pixel convention error shows here
EE_PATH_TOL_M = 0.005
# tasks with bodies to look at (reach has none; its images are compared in the hybrid test)
TASKS_WITH_BODIES = [t for t in TASKS if sims.load_task(t).objects or sims.load_task(t).obstacles]


# --- episodes --------------------------------------------------------------------------------
@pytest.mark.parametrize("task", TASKS)
def test_same_seed_gives_identical_initial_objects_and_goals_in_both_sims(make_env, task):
    envs = {sim: make_env(task, sim, "state") for sim in SIMULATORS}
    for seed in (0, 1, 2):
        obs = {sim: env.reset(seed=seed)[0] for sim, env in envs.items()}
        pb, sp = envs["pybullet"], envs["sapien"]
        assert pb.episode.objects == sp.episode.objects, f"seed {seed}: sampled object poses differ"
        assert np.array_equal(obs["pybullet"]["desired_goal"], obs["sapien"]["desired_goal"]), (
            f"seed {seed}: goals differ: {obs['pybullet']['desired_goal']} vs {obs['sapien']['desired_goal']}"
        )
        state_pb, state_sp = pb.get_state(), sp.get_state()
        for name, pose in pb.episode.objects.items():
            for sim, state in (("pybullet", state_pb), ("sapien", state_sp)):
                placed = state.objects[name][:7]
                assert np.allclose(placed, [*pose.position, *pose.quaternion_wxyz], atol=1e-6), (
                    f"seed {seed}: {sim} put {name} at {placed}, the episode says {pose}"
                )
        ee = {sim: env.ee_position() for sim, env in envs.items()}
        assert np.allclose(ee["pybullet"], ee["sapien"], atol=1e-5), f"seed {seed}: end effectors start apart: {ee}"


# --- camera geometry -------------------------------------------------------------------------
def _robot_out_of_view(env) -> None:
    """Swing the arm round its base joint, behind the base and out of the camera's view."""
    state = env.get_state()
    state.qpos[0] = 2.8  # panda_joint1 (limit +-2.897 rad)
    state.qvel[:] = 0.0
    env.set_state(state)


def _bodies_with_poses(env):
    state = env.get_state()
    for obj in env.scene.objects:
        yield obj, state.objects[obj.name][:3], state.objects[obj.name][3:7], True
    for obs in env.scene.obstacles:
        yield obs, np.array(obs.pose.p), np.array(obs.pose.q), False


def _centroid_offsets(env, seeds):
    """Rendered segmentation centroid minus expected outline centroid, for every body and seed."""
    rows = []
    for seed in seeds:
        env.reset(seed=seed)
        _robot_out_of_view(env)
        seg = env.render_segmentation()
        robot_pixels = int((seg == env.segmentation_labels["robot"]).sum())
        assert robot_pixels == 0, f"the arm is still in view ({robot_pixels} px); the test cannot see past it"
        for body, p, q, movable in _bodies_with_poses(env):
            centroid, count = label_centroid(seg, env.segmentation_labels[body.name])
            assert count > 0, f"seed {seed}: {body.name} at {p} is not in the image at all"
            expected, _ = silhouette(env.camera, body, p, q)
            top = env.camera.project(top_face_point(body, p))
            rows.append((seed, body.name, movable, centroid, expected, top))
    return rows


@pytest.mark.parametrize("size", [64, 128])
@pytest.mark.parametrize("task,sim", [pytest.param(t, s, id=f"{t}-{s}") for t in TASKS_WITH_BODIES for s in SIMULATORS])
def test_rendered_centroid_matches_the_camera_projection(make_env, task, sim, size):
    # What a top-down camera sees of an upright puck or box is its top face plus a thin band of the
    # side facing the optical axis, so the segmentation centroid approximates the projection of the
    # top face's centre (~0.1 px from it for a 2 cm puck at 64 px), not of the body's centre. The
    # expected centroid is computed exactly as the centroid of the projected outline (the convex
    # hull of the body's projected surface), which also covers 4 cm walls and cubes.
    env = make_env(task, sim, "state", image_size=size)
    rows = _centroid_offsets(env, seeds=range(4))
    for seed, name, movable, centroid, expected, top in rows:
        err = np.linalg.norm(centroid - expected)
        assert err <= CENTROID_TOL_PX, (
            f"seed {seed}: {name}'s rendered centroid {centroid} is {err:.2f} px from the projected "
            f"outline's centroid {expected} ({size}x{size})"
        )
        if movable:
            err_top = np.linalg.norm(centroid - top)
            assert err_top <= CENTROID_TOL_PX, (
                f"seed {seed}: {name}'s rendered centroid {centroid} is {err_top:.2f} px from "
                f"camera.project(top-face centre) = {top} ({size}x{size})"
            )
    # the bias over the objects (obstacles overlap one another at the corners of pusher_1's U)
    offsets = np.array([c - e for _, _, movable, c, e, _ in rows if movable or not env.scene.objects])
    bias = offsets.mean(axis=0)
    assert np.all(np.abs(bias) <= CENTROID_BIAS_TOL_PX), (
        f"{sim} renders objects {bias} px (u, v) off camera.project on average over {len(offsets)} "
        f"objects: the image and the pinhole model disagree on where pixels are"
    )


# --- end-effector motion ---------------------------------------------------------------------
def test_same_ee_actions_give_ee_paths_within_5mm_in_free_space(make_env):
    assert "reach" in TASKS, "the free-space comparison uses the reach task (no objects)"
    paths = {}
    for sim in SIMULATORS:
        env = make_env("reach", sim, "state")
        actions = seeded_actions(env, 40, seed=10)
        env.reset(seed=7)
        path = [env.ee_position()]
        for a in actions:
            env.step(a)
            path.append(env.ee_position())
        paths[sim] = np.array(path)
    gap = np.linalg.norm(paths["pybullet"] - paths["sapien"], axis=1)
    worst = int(gap.argmax())
    assert gap.max() < EE_PATH_TOL_M, (
        f"end-effector paths are {gap.max() * 1000:.1f} mm apart at step {worst} "
        f"(pybullet {paths['pybullet'][worst]}, sapien {paths['sapien'][worst]})"
    )
    travelled = np.linalg.norm(np.diff(paths["pybullet"], axis=0), axis=1).sum()
    assert travelled > 0.1, f"the end effector hardly moved ({travelled:.3f} m): nothing was compared"


# --- free fall -------------------------------------------------------------------------------
FALL_START_M = 0.5
FALL_STEPS = 125  # 0.25 s at dt = 2 ms: the body is still ~0.19 m above the table
FALL_TOL_M = 1e-4


def _fall_scene(body: dict):
    data = yaml.safe_load((BUNDLED_TASKS_DIR / "push.yaml").read_text())
    data = copy.deepcopy(data)
    data["name"] = "free_fall"
    data["objects"] = [{**body, "name": "faller", "mass": 0.1, "rgba": [0.2, 0.2, 0.9, 1.0],
                        "init": {"uniform": {"low": [0.0, 0.0], "high": [0.0, 0.0]}}}]
    data["goal"]["placements"][0]["object"] = "faller"
    return parse_scene(data, "free-fall scene")


@pytest.mark.parametrize("body", [{"shape": "sphere", "radius": 0.02}, {"shape": "box", "half_size": [0.02, 0.03, 0.01]}],
                         ids=["sphere", "box"])
@pytest.mark.parametrize("backend_class", [PyBulletBackend, SapienBackend], ids=SIMULATORS)
def test_a_free_falling_body_follows_z0_minus_half_g_t_squared(backend_class, body):
    # Both integrators are semi-implicit (symplectic) Euler: v_n = -g n dt, z_n = z0 - g dt^2 n(n+1)/2,
    # which trails the analytic z0 - g t^2 / 2 by exactly g dt t / 2 (2.5 mm at 0.25 s). So: within
    # 0.1 mm of the discrete solution at every step, and within g dt t / 2 + 0.1 mm of the analytic
    # one. Any drag (Bullet damps bodies by default) or a wrong gravity or time step breaks the first.
    scene = _fall_scene(body)
    backend = backend_class(scene)
    try:
        state = backend.get_state()
        state.objects["faller"] = np.array([0.0, 0.0, FALL_START_M, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0], dtype=np.float64)
        backend.set_state(state)
        dt, g = scene.physics.dt, -scene.physics.gravity[2]
        z, xy = [], []
        for _ in range(FALL_STEPS):
            backend.step(1)
            p = backend.object_position("faller")
            z.append(p[2])
            xy.append(p[:2])
        n = np.arange(1, FALL_STEPS + 1)
        t = n * dt
        z = np.array(z)
        analytic = FALL_START_M - g * t**2 / 2
        discrete = FALL_START_M - g * dt**2 * n * (n + 1) / 2
        worst = int(np.abs(z - discrete).argmax())
        assert np.abs(z - discrete).max() < FALL_TOL_M, (
            f"z deviates {abs(z - discrete)[worst] * 1000:.2f} mm from free fall at t={t[worst]:.3f} s "
            f"(z={z[worst]:.5f} m, semi-implicit Euler {discrete[worst]:.5f} m, analytic {analytic[worst]:.5f} m)"
        )
        assert np.all(np.abs(z - analytic) <= g * dt * t / 2 + FALL_TOL_M), "z is off the analytic free fall"
        assert np.abs(np.array(xy)).max() < 1e-6, "the body drifted sideways while falling"
    finally:
        backend.close()


# --- hybrid mode -----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "task,sim,render_sim",
    [pytest.param(t, s, r, id=f"{t}-{s}-render-{r}") for t in TASKS for s in SIMULATORS for r in SIMULATORS if r != s],
)
def test_hybrid_mode_renders_the_other_simulators_image_of_the_same_state(make_env, task, sim, render_sim):
    hybrid = make_env(task, sim, "rgb", render_sim=render_sim)
    assert hybrid.physics.sim_name == sim and hybrid.renderer.sim_name == render_sim
    obs, _ = hybrid.reset(seed=3)
    for a in seeded_actions(hybrid, 8, seed=11):
        obs, *_ = hybrid.step(a)
    state = hybrid.get_state()

    # the image is render_sim's picture of sim's state ...
    renderer_alone = make_env(task, render_sim, "rgb")
    renderer_alone.reset(seed=3)
    renderer_alone.set_state(state)
    expected = renderer_alone.render_rgb().astype(int)
    for what, image in (("observation", obs["observation"]), ("render()", hybrid.render())):
        diff = np.abs(image.astype(int) - expected).max()
        assert diff <= 1, f"hybrid {what} differs from {render_sim}'s own render of the state by {diff} levels"
    # ... and not sim's own (the two renderers differ, so this comparison can tell them apart)
    physics_alone = make_env(task, sim, "rgb")
    physics_alone.reset(seed=3)
    physics_alone.set_state(state)
    own = np.abs(physics_alone.render_rgb().astype(int) - expected).mean()
    assert own > 2, f"{sim} and {render_sim} render this state alike ({own:.2f} levels): the check is blind"

    # and where it draws each object is where the camera model projects it (arm out of the way)
    _robot_out_of_view(hybrid)
    state = hybrid.get_state()
    seg = hybrid.render_segmentation()
    for obj in hybrid.scene.objects:
        centroid, count = label_centroid(seg, hybrid.segmentation_labels[obj.name])
        assert count > 0, f"{obj.name} is not in the hybrid render at all"
        expected_uv, _ = silhouette(hybrid.camera, obj, state.objects[obj.name][:3], state.objects[obj.name][3:7])
        err = np.linalg.norm(centroid - expected_uv)
        assert err <= CENTROID_TOL_PX, f"{obj.name}: hybrid centroid {centroid} is {err:.2f} px from {expected_uv}"
