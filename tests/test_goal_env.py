"""The GoalEnv contract, per simulator and task: Gymnasium's checker, determinism, state round
trips, rewards, action validation, lifecycle, time limits, the goal image, and memory."""

from __future__ import annotations

import gc
import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sims
from sims.choices import SIMULATORS
from sims.goal_env import ReplanGoalEnv, start_distances
from tests.helpers import TASKS, rss_bytes, seeded_actions, task_sim_params

IMAGE_TOL = 1  # uint8 levels
STATE_TOL = 1e-5  # float observations (SAPIEN works in float32)


def _rollout(env: ReplanGoalEnv, seed: int, actions: np.ndarray, look=None):
    """Observations (dicts) and rewards of one episode; ``look(env)`` is called before each step."""
    obs, _ = env.reset(seed=seed)
    observations, rewards = [obs], []
    for a in actions:
        if look is not None:
            look(env)
        obs, reward, terminated, truncated, info = env.step(a)
        observations.append(obs)
        rewards.append(reward)
    return observations, rewards


def _max_obs_difference(a: list[dict], b: list[dict]) -> dict[str, float]:
    return {
        key: max(float(np.abs(x[key].astype(np.float64) - y[key].astype(np.float64)).max()) for x, y in zip(a, b))
        for key in a[0]
    }


def _assert_same_observations(a, b, obs_mode, what):
    diff = _max_obs_difference(a, b)
    tol = {"observation": IMAGE_TOL if obs_mode == "rgb" else STATE_TOL, "achieved_goal": STATE_TOL,
           "desired_goal": 0.0}
    bad = {k: v for k, v in diff.items() if v > tol[k]}
    assert not bad, f"{what}: observations differ by {bad} (tolerances {tol})"


# --- Gymnasium's own checker -----------------------------------------------------------------
@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params(("rgb", "state")))
def test_gymnasium_env_checker_passes(make_env, task, sim, obs_mode):
    env = make_env(task, sim, obs_mode)
    check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("task", TASKS)
def test_every_task_is_registered_with_gymnasium(task):
    env = gym.make(f"replan_bench/{task}-v0", sim="pybullet", obs_mode="state")
    try:
        assert isinstance(env.unwrapped, ReplanGoalEnv), f"gymnasium.make gave {type(env.unwrapped)}"
        assert env.unwrapped.scene.name == sims.load_task(task).name
        obs, _ = env.reset(seed=0)
        assert env.observation_space.contains(obs), "reset's observation is outside observation_space"
    finally:
        env.close()


@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params(tasks=[t for t in TASKS if sims.load_task(t).goal.target != "ee"]))
def test_start_distances_found_without_a_simulator_are_what_reset_reports(make_env, task, sim, obs_mode):
    env = make_env(task, sim, obs_mode)
    seeds = [0, 7, 1_000_000]
    reported = [env.reset(seed=seed)[1]["object_goal_distance"] for seed in seeds]
    assert start_distances(env.scene, seeds) == pytest.approx(reported, abs=1e-6)


# --- determinism -----------------------------------------------------------------------------
@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params(("rgb", "state")))
def test_same_seed_and_actions_give_same_observations_whatever_came_before(make_env, fresh_env, task, sim, obs_mode):
    env = make_env(task, sim, obs_mode)
    actions = seeded_actions(env, 15, seed=1)
    first, rewards_first = _rollout(env, 11, actions)
    other, _ = _rollout(env, 12, seeded_actions(env, 15, seed=2))  # something else in between
    again, rewards_again = _rollout(env, 11, actions)
    new, _ = _rollout(fresh_env(task, sim, obs_mode), 11, actions)  # and an env with no history at all
    _assert_same_observations(first, again, obs_mode, "same env, same seed and actions, after another episode")
    _assert_same_observations(first, new, obs_mode, "a fresh env, same seed and actions")
    assert rewards_first == rewards_again, f"rewards differ: {rewards_first} vs {rewards_again}"
    # the comparison can fail: another seed gives another episode
    assert not np.array_equal(first[0]["desired_goal"], other[0]["desired_goal"]), "seeds 11 and 12 gave one goal"


@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params(("rgb",)))
def test_reset_state_and_goal_image_do_not_depend_on_the_previous_episode(make_env, fresh_env, task, sim, obs_mode):
    env = make_env(task, sim, obs_mode)
    env.reset(seed=21)
    actions = seeded_actions(env, 10, seed=9)
    if env.scene.robot.control == "ee_delta_xyz_gripper":
        actions[:, 3] = -1.0  # end the episode with the gripper closed
    for a in actions:
        env.step(a)
    env.reset(seed=22)
    new = fresh_env(task, sim, obs_mode)
    new.reset(seed=22)
    a, b = env.get_state(), new.get_state()
    for key in ("qpos", "qvel", "joint_targets"):
        diff = np.abs(getattr(a, key) - getattr(b, key)).max()
        assert diff < 1e-6, f"after another episode, reset gives {key} {diff:.2e} off a fresh env's"
    for name in b.objects:
        assert np.allclose(a.objects[name], b.objects[name], atol=1e-6), f"reset places {name} differently"
    goal_diff = np.abs(env.goal_image.astype(int) - new.goal_image.astype(int)).max()
    assert goal_diff <= IMAGE_TOL, f"the goal image depends on the previous episode (up to {goal_diff} levels)"


# --- get_env_state / set_env_state -----------------------------------------------------------
# PyBullet's solver warm-starts each step from the contact points it cached on the previous one
# (and builds a cylinder's contact manifold over several steps); a restored state starts without
# that cache, as a reset does. A resting puck then tilts by ~3e-4 (quaternion units) and moves by
# ~1e-5 m differently from the uninterrupted run. Anything the state forgot (controller target,
# velocities, the step counter) shows up as millimetres or more.
ROUND_TRIP_POSITION_TOL_M = 1e-4
ROUND_TRIP_QUATERNION_TOL = 1e-3
ROUND_TRIP_JOINT_TOL_RAD = 1e-4


@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params())
def test_env_state_round_trip_resumes_the_episode(make_env, task, sim, obs_mode):
    env = make_env(task, sim, obs_mode)
    actions = seeded_actions(env, 14, seed=3)
    env.reset(seed=5)
    for a in actions[:8]:
        env.step(a)
    saved = json.loads(json.dumps(env.get_env_state()))  # it must survive being written to disk
    continued = []
    for a in actions[8:11]:
        continued.append((env.step(a), env.get_state(), env.ee_target))
    for a in actions[11:]:  # wander further off before going back
        env.step(a)

    env.set_env_state(saved)
    restored = env.get_env_state()
    assert restored["elapsed"] == saved["elapsed"] == 8, f"step counter not restored: {restored['elapsed']}"
    assert np.allclose(restored["ee_target"], saved["ee_target"]), "end-effector target not restored"
    assert restored["gripper_open"] == saved["gripper_open"]
    for key in ("qpos", "qvel", "joint_targets"):
        assert np.allclose(restored["sim"][key], saved["sim"][key], atol=1e-6), f"{key} not restored"
    for name, s in saved["sim"]["objects"].items():
        assert np.allclose(restored["sim"]["objects"][name], s, atol=1e-6), f"object {name} not restored"

    for i, a in enumerate(actions[8:11]):
        (_, reward, _, truncated, info), state, target = env.step(a), env.get_state(), env.ee_target
        (_, reward0, _, truncated0, info0), state0, target0 = continued[i]
        where = f"step {i + 1} after restoring"
        assert reward == reward0 and truncated == truncated0, f"{where}: reward/truncation differ"
        assert info["elapsed_steps"] == info0["elapsed_steps"], f"{where}: elapsed_steps differ"
        assert np.allclose(target, target0, atol=1e-9), f"{where}: end-effector targets differ"
        dq = np.abs(state.qpos - state0.qpos).max()
        assert dq < ROUND_TRIP_JOINT_TOL_RAD, f"{where}: joints differ by {dq:.2e} rad"
        for name in state0.objects:
            dp = np.abs(state.objects[name][:3] - state0.objects[name][:3]).max()
            dr = np.abs(state.objects[name][3:7] - state0.objects[name][3:7]).max()
            assert dp < ROUND_TRIP_POSITION_TOL_M, f"{where}: {name} is {dp:.2e} m off the uninterrupted run"
            assert dr < ROUND_TRIP_QUATERNION_TOL, f"{where}: {name}'s orientation differs by {dr:.2e}"


@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params())
def test_restoring_a_state_twice_gives_identical_steps(make_env, task, sim, obs_mode):
    # a restored state is all the next step depends on (no history leaks in through the simulator)
    env = make_env(task, sim, obs_mode)
    actions = seeded_actions(env, 12, seed=4)
    env.reset(seed=6)
    for a in actions[:6]:
        env.step(a)
    saved = env.get_env_state()
    runs = []
    for _ in range(2):
        env.set_env_state(saved)
        runs.append([env.step(a)[0] for a in actions[6:]])
    _assert_same_observations(runs[0], runs[1], obs_mode, "two restores of one state")


# --- rewards ---------------------------------------------------------------------------------
@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params())
def test_reward_is_compute_reward_of_the_observation(make_env, task, sim, obs_mode):
    env = make_env(task, sim, obs_mode)
    obs, info = env.reset(seed=7)
    assert info["is_success"] is False, "a fresh episode starts solved"
    for a in seeded_actions(env, 10, seed=5):
        obs, reward, terminated, truncated, info = env.step(a)
        expected = env.compute_reward(obs["achieved_goal"], obs["desired_goal"], info)
        assert reward == float(expected), f"step reward {reward} != compute_reward {expected}"
        assert reward == (0.0 if info["is_success"] else -1.0), f"reward {reward} vs is_success {info['is_success']}"


@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params(simulators=("pybullet",)))
def test_compute_reward_vectorises_over_leading_axes(make_env, task, sim, obs_mode):
    # compute_reward is simulator-independent: one simulator is enough
    env = make_env(task, sim, obs_mode)
    obs, info = env.reset(seed=8)
    achieved = obs["achieved_goal"]
    radius = env.scene.goal.success_radius
    rng = np.random.default_rng(0)
    # a batch of goals: half on the achieved goal (within the radius), half far away
    near = achieved + rng.uniform(-0.3, 0.3, size=(6, achieved.size)) * radius
    far = achieved + 5 * radius
    goals = np.concatenate([near, np.repeat(far[None], 6, axis=0)]).astype(np.float32)
    batch_achieved = np.repeat(achieved[None], len(goals), axis=0)
    rewards = env.compute_reward(batch_achieved, goals, [info] * len(goals))
    assert rewards.shape == (len(goals),), f"batched rewards have shape {rewards.shape}"
    one_by_one = np.array([env.compute_reward(batch_achieved[i], goals[i], info) for i in range(len(goals))])
    assert np.array_equal(rewards, one_by_one), f"batched {rewards} != one by one {one_by_one}"
    assert np.all(rewards[:6] == 0.0) and np.all(rewards[6:] == -1.0), f"rewards {rewards}"
    grid = env.compute_reward(batch_achieved.reshape(3, 4, -1), goals.reshape(3, 4, -1), None)
    assert grid.shape == (3, 4) and np.array_equal(grid.reshape(-1), rewards), "leading axes (3, 4) not kept"


def _steer(env, target_xy, steps):
    for _ in range(steps):
        a = np.zeros(env.action_space.shape, dtype=np.float32)
        a[:2] = np.clip((target_xy - env.ee_target[:2]) / env.scene.robot.max_step, -1, 1)
        env.step(a)


@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params())
def test_success_gives_zero_reward_and_does_not_terminate(make_env, task, sim, obs_mode):
    env = make_env(task, sim, obs_mode)
    obs, _ = env.reset(seed=9)
    scene = env.scene
    goals_xy = env.episode.goal[:, :2]
    if scene.goal.target == "ee":
        _steer(env, goals_xy[0], 40)
    else:
        # Sampling does not keep goals off the end effector's start (pusher_1's goal region contains
        # it), and an object teleported into the fingers is shoved off its goal; so first move the end
        # effector sideways, to the workspace edge farther from the goals, then put the objects there.
        x, lo_y, hi_y = scene.robot.ee_start[0], scene.robot.workspace.low[1], scene.robot.workspace.high[1]
        aside = max([np.array([x, lo_y]), np.array([x, hi_y])], key=lambda c: np.linalg.norm(goals_xy - c, axis=1).min())
        _steer(env, aside, 30)
        clearance = np.linalg.norm(goals_xy - env.ee_position()[:2], axis=1).min()
        assert clearance > 0.08, f"could not get the end effector clear of the goals ({clearance:.3f} m)"
        state = env.get_state()
        for name, row in zip(scene.goal_targets, env.episode.goal):
            state.objects[name][:3] = [row[0], row[1], row[2] if len(row) == 3 else scene.object(name).half_height]
            state.objects[name][7:] = 0.0
        env.set_state(state)
    obs, reward, terminated, truncated, info = env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    assert info["is_success"], f"goal not reached (distance {info['object_goal_distance']:.3f} m)"
    assert reward == 0.0, f"success earns reward {reward}, not 0"
    assert terminated is False, "success terminated the episode; only the time limit ends one (truncation)"


# --- actions ---------------------------------------------------------------------------------
@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params())
def test_invalid_actions_raise_a_clear_value_error_and_change_nothing(make_env, task, sim, obs_mode):
    env = make_env(task, sim, obs_mode)
    env.reset(seed=10)
    before = env.get_env_state()
    n = env.action_space.shape[0]
    nan = np.zeros(n, dtype=np.float32)
    nan[0] = np.nan
    inf = np.zeros(n, dtype=np.float32)
    inf[-1] = np.inf
    cases = [
        (nan, "NaN"),
        (inf, "infinity"),
        (np.full(n, 1.5, dtype=np.float32), "outside the action space"),
        (-np.full(n, 1.01, dtype=np.float32), "outside the action space"),
        (np.zeros(n + 1, dtype=np.float32), "shape"),
        (np.zeros((1, n), dtype=np.float32), "shape"),
        (np.float32(0.0), "shape"),
    ]
    for action, words in cases:
        with pytest.raises(ValueError) as info:
            env.step(action)
        assert words in str(info.value), f"action {action!r}: message {str(info.value)!r} does not say {words!r}"
    after = env.get_env_state()
    assert after["elapsed"] == 0 and after["ee_target"] == before["ee_target"], "a refused action changed the env"
    assert np.allclose(after["sim"]["qpos"], before["sim"]["qpos"]), "a refused action moved the robot"
    env.step(np.ones(n, dtype=np.float32))  # the bounds themselves are valid


# --- lifecycle -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "sim,render_sim", [("pybullet", None), ("sapien", None), ("pybullet", "sapien"), ("sapien", "pybullet")]
)
def test_close_twice_is_fine_and_a_closed_env_refuses_to_step(sim, render_sim):
    env = sims.make(TASKS[0], sim=sim, render_sim=render_sim, obs_mode="state")
    env.reset(seed=0)
    env.step(np.zeros(env.action_space.shape, dtype=np.float32))
    env.close()
    env.close()
    with pytest.raises(RuntimeError, match="closed"):
        env.reset(seed=0)
    with pytest.raises(RuntimeError, match="closed"):
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))


@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params())
def test_step_before_reset_is_refused(fresh_env, task, sim, obs_mode):
    env = fresh_env(task, sim, obs_mode)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(env.action_space.shape, dtype=np.float32))


@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params())
def test_truncates_exactly_at_the_horizon_and_never_terminates(make_env, task, sim, obs_mode):
    env = make_env(task, sim, obs_mode)
    horizon = env.scene.horizon
    actions = seeded_actions(env, horizon, seed=6)
    env.reset(seed=12)
    for t, a in enumerate(actions, start=1):
        obs, reward, terminated, truncated, info = env.step(a)
        assert terminated is False, f"terminated at step {t}; only truncation ends an episode"
        assert truncated == (t == horizon), f"truncated={truncated} at step {t} of horizon {horizon}"
        assert info["elapsed_steps"] == t
    assert np.all(np.isfinite(obs["observation"].astype(np.float64))), "the state blew up over an episode"


# --- the goal image --------------------------------------------------------------------------
def _drive_ee_to(env, goal_xy, steps=60, tol=0.003):
    zero_rest = np.zeros(env.action_space.shape, dtype=np.float32)
    for _ in range(steps):
        a = zero_rest.copy()
        a[:2] = np.clip((goal_xy - env.ee_target[:2]) / env.scene.robot.max_step, -1, 1)
        env.step(a)
        if np.linalg.norm(env.ee_position()[:2] - goal_xy) < tol:
            return
    raise AssertionError(f"could not drive the end effector to {goal_xy} (at {env.ee_position()[:2]})")


@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params(("rgb",)))
def test_goal_image_shows_the_goal_targets_at_their_goals(make_env, task, sim, obs_mode):
    env = make_env(task, sim, obs_mode)
    obs, _ = env.reset(seed=13)
    goal_image, start_image = env.goal_image.astype(np.int16), obs["observation"].astype(np.int16)
    assert goal_image.shape == start_image.shape and env.goal_image.dtype == np.uint8
    scene = env.scene
    if scene.goal.target == "ee":
        # the robot drives its end effector to the goal: close to the goal image, not to the start
        _drive_ee_to(env, env.episode.goal[0][:2])
        at_goal = env.render_rgb().astype(np.int16)
        to_goal, to_start = np.abs(at_goal - goal_image).mean(), np.abs(start_image - goal_image).mean()
        assert to_goal < 0.25 * to_start, (
            f"the goal image does not show the end effector at the goal: it differs from the robot there "
            f"by {to_goal:.2f} levels on average, from the start frame by {to_start:.2f}"
        )
    else:
        # teleport the goal objects to their goals: the render must be the goal image
        state = env.get_state()
        for name, row in zip(scene.goal_targets, env.episode.goal):
            state.objects[name][:3] = [row[0], row[1], row[2] if len(row) == 3 else scene.object(name).half_height]
        env.set_state(state)
        at_goal = env.render_rgb().astype(np.int16)
        diff = np.abs(at_goal - goal_image)
        assert diff.max() <= IMAGE_TOL, (
            f"the goal image differs from a render with {scene.goal_targets} at their goals by up to "
            f"{diff.max()} levels at {int((diff > IMAGE_TOL).sum())} pixels"
        )
        assert np.abs(start_image - goal_image).max() > 30, "the goal image is the start frame"


def _physical_trajectory(observations) -> np.ndarray:
    return np.array([np.concatenate([o["observation"].ravel(), o["achieved_goal"]]) for o in observations])


@pytest.mark.parametrize("task,sim,obs_mode", task_sim_params())
def test_the_goal_image_does_not_disturb_the_episode(make_env, task, sim, obs_mode):
    env = make_env(task, sim, obs_mode)
    actions = seeded_actions(env, 12, seed=7)
    # reset renders the goal image (objects at their goals) before setting the start state
    with_goal_image, _ = _rollout(env, 14, actions)
    start = env.episode
    env.reset(seed=15)  # elsewhere, then straight to the same start without any goal rendering
    robot = env.scene.robot
    env.set_env_state({"sim": _start_state(env, start), "ee_target": [*robot.ee_start, robot.ee_height],
                       "gripper_open": robot.gripper == "open", "elapsed": 0})
    never_looked = [None]
    for a in actions:
        never_looked.append(env.step(a)[0])
    a, b = _physical_trajectory(with_goal_image[1:]), _physical_trajectory(never_looked[1:])
    assert np.abs(a - b).max() <= STATE_TOL, f"the goal image changed the episode by {np.abs(a - b).max():.2e}"


def _start_state(env, episode) -> dict:
    state = env.get_state()  # robot: the start pose of the reset just made (same every episode)
    for name, pose in episode.objects.items():
        state.objects[name] = np.array([*pose.position, *pose.quaternion_wxyz, *np.zeros(6)])
    return state.as_dict()


@pytest.mark.parametrize(
    "task,sim,render_sim",
    [pytest.param(t, s, r, id=f"{t}-{s}-render-{r or s}") for t in TASKS for s in SIMULATORS for r in (None, *SIMULATORS)
     if r != s],
)
def test_rendering_between_steps_does_not_change_the_trajectory(make_env, task, sim, render_sim):
    env = make_env(task, sim, "state", render_sim=render_sim)
    actions = seeded_actions(env, 12, seed=8)

    def look(e):
        e.render()
        e.render_segmentation()

    plain, _ = _rollout(env, 16, actions)
    looked, _ = _rollout(env, 16, actions, look=look)
    a, b = _physical_trajectory(plain), _physical_trajectory(looked)
    assert np.abs(a - b).max() <= STATE_TOL, f"rendering changed the trajectory by {np.abs(a - b).max():.2e}"


# --- memory ----------------------------------------------------------------------------------
def _busiest_task() -> str:
    return max(TASKS, key=lambda t: (len(sims.load_task(t).objects) + len(sims.load_task(t).obstacles), t))


# 1,000 resets for both simulators: a reset is a few milliseconds in either (two renders in SAPIEN
# on the CPU), so SAPIEN needs no smaller number. rgb mode, so every reset also renders twice.
RESETS = {"pybullet": 1000, "sapien": 1000}
GROWTH_LIMIT_MB = 30


@pytest.mark.parametrize("sim", SIMULATORS)
def test_memory_stays_flat_over_many_resets(make_env, sim):
    task = _busiest_task()
    env = make_env(task, sim, "rgb")
    for i in range(50):  # warm-up: caches, allocator pools
        env.reset(seed=i)
    gc.collect()
    before = rss_bytes()
    for i in range(RESETS[sim]):
        env.reset(seed=1000 + i)
    gc.collect()
    growth_mb = (rss_bytes() - before) / 2**20
    assert growth_mb < GROWTH_LIMIT_MB, (
        f"{task} in {sim}: resident memory grew by {growth_mb:.1f} MB over {RESETS[sim]} resets"
    )


@pytest.mark.parametrize("sim", SIMULATORS)
def test_state_with_places_the_end_effector_and_objects(make_env, sim):
    env = make_env("push", sim, obs_mode="rgb")
    env.reset(seed=0)
    target_ee, target_puck = np.array([-0.1, 0.12, 0.02]), np.array([0.05, -0.1, 0.01])
    env.set_state(env.state_with(ee_xyz=target_ee, objects={"puck": target_puck}))
    assert np.linalg.norm(env.ee_position() - target_ee) < 0.005
    np.testing.assert_allclose(env.object_position("puck"), target_puck, atol=1e-4)
    seg = env.render_segmentation()
    ys, xs = np.nonzero(seg == env.segmentation_labels["puck"])
    u, v = env.camera.project(target_puck)
    assert abs(xs.mean() - u) < 1.5 and abs(ys.mean() - v) < 1.5, "the rendered puck is where it was put"
    with pytest.raises(KeyError, match="no object 'cube'"):
        env.state_with(objects={"cube": target_puck})


@pytest.mark.parametrize("sim", SIMULATORS)
def test_a_blocked_arm_does_not_wind_up_its_target(make_env, sim):
    """Pushed into pusher_1's U wall, the end-effector target stays within two steps of the end
    effector (no windup), so the arm backs off as soon as the action reverses. A wound-up target
    once threw the arm across the table when it slipped free and launched the puck (SAPIEN)."""
    from sims.goal_env import MAX_TARGET_LEAD_STEPS

    env = make_env("pusher_1", sim, "state")
    env.reset(seed=0)
    limit = MAX_TARGET_LEAD_STEPS * env.unwrapped.scene.robot.max_step
    for _ in range(30):  # +x from the start runs into the U's left wall at x = -0.17
        env.step(np.array([1.0, 0.0], dtype=np.float32))
        lead = env.unwrapped.ee_target[:2] - env.unwrapped.ee_position()[:2]
        assert np.linalg.norm(lead) <= limit + 0.005  # limited before the physics step; the arm then settles
    pressed = env.unwrapped.ee_position()
    assert pressed[0] < -0.15, "the wall should have stopped the end effector"
    for _ in range(3):
        env.step(np.array([-1.0, 0.0], dtype=np.float32))
    assert env.unwrapped.ee_position()[0] < pressed[0] - 0.01
