"""The one Gymnasium GoalEnv over both simulators (Gymnasium-Robotics style).

- ``observation_space = Dict(observation, achieved_goal, desired_goal)``; ``obs_mode="rgb"`` gives
  the task camera image (uint8 HxWx3), ``obs_mode="state"`` a privileged float vector, what a
  controller needs and the input of the true-state upper bound (``state_dim``): end-effector
  position, finger opening, each movable object's position and wxyz quaternion, then each one's
  offset from the end effector and its linear velocity (m/s).
- Actions in [-1, 1]: ``ee_delta_xy`` moves the end-effector target by ``action * max_step`` in
  the plane at ``ee_height``; ``ee_delta_xyz_gripper`` adds height and a gripper command
  (> 0 opens). The target is clipped to ``robot.workspace``, kept within
  ``MAX_TARGET_LEAD_STEPS * max_step`` of the measured end effector in the plane, and turned into joint
  targets by the simulator-agnostic IK (``sims/kinematics.py``), so both backends get identical
  commands. The lead limit is an anti-windup: without it an arm held by a wall lets its target
  run on, and when it slips free the stiff joint drives throw it across the table and can launch
  the puck off it (SAPIEN, ``pusher_1``). In free motion the end effector lags its target by
  under one step, so the limit never acts there.
- ``compute_reward`` is sparse (0 on success, -1 otherwise), vectorised over leading axes.
  Success: every goal target within ``success_radius`` of its goal in the plane (and, for ``xyz``
  goals, within ``z_tolerance`` in height). Time limits truncate, never terminate.
- ``info``: ``is_success``, ``object_goal_distance`` (the largest planar distance of a goal
  target to its goal) and ``elapsed_steps``; deterministic, as Gymnasium's checker requires.
  ``render_seconds`` counts the seconds the observations' camera images have taken since the
  environment was made (0 with ``obs_mode="state"``), so a training loop can tell rendering from
  physics (it reads the counter, through ``get_attr`` in worker processes, once per batch of episodes).
- ``reset(options=...)``: ``episode_seed`` (the episode regardless of the generator),
  ``object_starts`` (``"task"``; ``"start_or_goal"``: objects may also start in their goal
  region; ``"anywhere"``: anywhere free in the workspace; ``sims/sampling.py``) and
  ``goal_start_probability`` (how often they move; 0.5).
- ``episode_for_reset`` / ``start_distances``: the episode a reset seed plays and its start
  object-goal distance, found without a simulator (result tables compare final distances with it).
- The goal image is rendered at reset with the goal objects at their goals and the robot at its
  start pose, before the episode's first state is set, so it never disturbs the episode; with
  ``obs_mode="state"`` the same configuration's state vector is ``goal_state``.
  ``goal_observation`` is whichever of the two the observations are.
- ``state_goal_indices(scene)``: where the goal coordinates sit in the state vector
  (``state[..., idx] == achieved_goal``); ``state_latent_indices(scene)``: the robot's and the
  objects' positions in it; ``task_reward(scene, achieved, desired)`` is
  ``compute_reward`` without an environment.
- Evaluation-only extras: :meth:`render_segmentation`, :attr:`camera` (intrinsics/extrinsics),
  :meth:`get_state` / :meth:`set_state`, and privileged positions.
- Hybrid mode (``render_sim``): physics in ``sim``, each rendered state copied into ``render_sim``.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from sims.backend import Backend, SimState
from sims.camera import CameraModel
from sims.choices import check_simulator
from sims.kinematics import GRIPPER_DOWN, SerialChain, pose_matrix
from sims.robot_assets import ARM_JOINTS, BASE_LINK, EE_LINK, FINGER_OPEN_M, panda_urdf
from sims.sampling import GOAL_START_PROBABILITY, Episode, sample_episode, start_goal_distance
from sims.scene import Scene

OBS_MODES = ("rgb", "state")
IK_ITERATIONS_RESET = 200
# One damped-least-squares step a control step: warm-started from the previous command, which is
# at most max_step away, and any residual is corrected on the next step (tracking, not solving).
IK_ITERATIONS_STEP = 1
MAX_TARGET_LEAD_STEPS = 2  # how far (in max_steps) the target may run ahead of the end effector


def _episode_seed(rng: np.random.Generator) -> int:
    return int(rng.integers(2**31 - 1))


def episode_for_reset(scene: Scene, seed: int, object_starts: str = "task",
                      goal_start_probability: float = GOAL_START_PROBABILITY) -> Episode:
    """The episode ``GoalEnv.reset(seed=seed)`` plays, found without a simulator."""
    return sample_episode(scene, _episode_seed(seeding.np_random(seed)[0]), object_starts, goal_start_probability)


def start_distances(scene: Scene, seeds) -> list[float]:
    """Each reset seed's object-goal distance at the episode's start (``sims.sampling.start_goal_distance``):
    what a policy that never moves the objects ends with."""
    return [start_goal_distance(scene, episode_for_reset(scene, int(seed))) for seed in seeds]


def state_dim(scene: Scene) -> int:
    """The length of the ``obs_mode="state"`` vector: end effector (3), finger opening (1), each
    movable object's position (3) and wxyz quaternion (4), then each one's offset from the end
    effector (3) and linear velocity (3)."""
    return 4 + 13 * len(scene.movable_objects)


def state_goal_indices(scene: Scene) -> np.ndarray:
    """The positions in the ``obs_mode="state"`` vector (end effector 0:3, finger opening 3, movable
    object k at 4 + 7k: position then wxyz quaternion) of each goal target's goal coordinates, in
    ``achieved_goal``'s order: ``state[..., state_goal_indices(scene)] == achieved_goal``."""
    d = scene.goal_dim_per_target
    movable = [o.name for o in scene.movable_objects]
    indices = []
    for target in scene.goal_targets:
        first = 0 if target == "ee" else 4 + 7 * movable.index(target)
        indices.extend(range(first, first + d))
    return np.asarray(indices, dtype=np.int64)


def state_latent_indices(scene: Scene) -> np.ndarray:
    """The positions in the ``obs_mode="state"`` vector of the end effector (0:3), the finger
    opening (3) and each movable object's position (4 + 7k : 7 + 7k): the poses without the
    quaternions, offsets and velocities (what a learned latent of the robot and objects encodes)."""
    objects = [range(4 + 7 * k, 7 + 7 * k) for k in range(len(scene.movable_objects))]
    return np.asarray([0, 1, 2, 3, *[i for block in objects for i in block]], dtype=np.int64)


def goal_distances(scene: Scene, achieved_goal, desired_goal) -> tuple[np.ndarray, np.ndarray]:
    """Each goal target's planar distance and height difference (metres), over leading axes."""
    d = scene.goal_dim_per_target
    a = np.asarray(achieved_goal, dtype=np.float64)
    g = np.asarray(desired_goal, dtype=np.float64)
    a = a.reshape(*a.shape[:-1], -1, d)
    g = g.reshape(*g.shape[:-1], -1, d)
    planar = np.linalg.norm(a[..., :2] - g[..., :2], axis=-1)
    height = np.abs(a[..., 2] - g[..., 2]) if d == 3 else np.zeros_like(planar)
    return planar, height


def goal_reached(scene: Scene, achieved_goal, desired_goal) -> np.ndarray:
    """Every goal target within ``success_radius`` in the plane (and ``z_tolerance`` in height)."""
    planar, height = goal_distances(scene, achieved_goal, desired_goal)
    return np.all((planar < scene.goal.success_radius) & (height < scene.goal.z_tolerance), axis=-1)


def task_reward(scene: Scene, achieved_goal, desired_goal) -> np.ndarray:
    """The sparse task reward: 0 when every target is at its goal, -1 otherwise (vectorised)."""
    return goal_reached(scene, achieved_goal, desired_goal).astype(np.float32) - 1.0


def make_backend(sim: str, scene: Scene, image_size=None, robot_variant=None, **kwargs) -> Backend:
    if check_simulator(sim) == "pybullet":
        from sims.pybullet_backend import PyBulletBackend

        return PyBulletBackend(scene, image_size, robot_variant)
    from sims.sapien_backend import SapienBackend

    return SapienBackend(scene, image_size, robot_variant, **kwargs)


class ReplanGoalEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        scene: Scene,
        sim: str = "pybullet",
        obs_mode: str = "rgb",
        image_size: int | tuple[int, int] | None = None,
        render_sim: str | None = None,
        robot_variant: str | None = None,
        render_mode: str | None = "rgb_array",
        sim_backend: str | None = None,
        backend: Backend | None = None,
    ):
        if obs_mode not in OBS_MODES:
            raise ValueError(f"unknown obs_mode {obs_mode!r}; choose one of {', '.join(OBS_MODES)}")
        check_simulator(sim)
        if render_sim is not None:
            check_simulator(render_sim, "render simulator")
        if isinstance(image_size, int):
            image_size = (image_size, image_size)
        self.scene, self.sim, self.obs_mode, self.render_mode = scene, sim, obs_mode, render_mode
        extra = {"sim_backend": sim_backend} if sim_backend else {}
        if backend is not None and (backend.sim_name != sim or render_sim not in (None, sim)):
            raise ValueError(f"backend= is a {backend.sim_name} backend: it needs sim={backend.sim_name!r} and no render_sim")
        self.physics: Backend = backend or make_backend(sim, scene, image_size, robot_variant,
                                                        **(extra if sim == "sapien" else {}))
        self.renderer: Backend = self.physics
        if render_sim is not None and render_sim != sim:
            self.renderer = make_backend(render_sim, scene, image_size, robot_variant,
                                         **(extra if render_sim == "sapien" else {}))
        self.render_sim = render_sim or sim
        self._closed = False

        self._chain = SerialChain(panda_urdf(robot_variant or scene.robot.variant), BASE_LINK, EE_LINK)
        self._base = pose_matrix(scene.robot.base)
        self._q_rest = np.array([scene.robot.init_qpos.get(n, 0.0) for n in ARM_JOINTS])
        self._ws_low = np.array(scene.robot.workspace.low)
        self._ws_high = np.array(scene.robot.workspace.high)

        cam = self.physics.camera
        self.action_space = spaces.Box(-1.0, 1.0, shape=(scene.action_dim,), dtype=np.float32)
        goal_len = len(scene.goal_targets) * scene.goal_dim_per_target
        if obs_mode == "rgb":
            observation = spaces.Box(0, 255, shape=(cam.height, cam.width, 3), dtype=np.uint8)
        else:
            observation = spaces.Box(-np.inf, np.inf, shape=(state_dim(scene),), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "observation": observation,
                "achieved_goal": spaces.Box(-np.inf, np.inf, shape=(goal_len,), dtype=np.float32),
                "desired_goal": spaces.Box(-np.inf, np.inf, shape=(goal_len,), dtype=np.float32),
            }
        )
        self.episode: Episode | None = None
        self.goal_image: np.ndarray | None = None
        self.goal_state: np.ndarray | None = None  # obs_mode="state": the goal configuration's state vector
        self._ee_target = np.zeros(3)
        self._gripper_open = scene.robot.gripper == "open"
        self._elapsed = 0
        self.render_seconds = 0.0  # the observations' camera images since the env was made
        self._ik_cache: dict[tuple, np.ndarray] = {}
        self._q_command = self._q_rest.copy()

    # -- geometry helpers -----------------------------------------------------------------------
    @property
    def camera(self) -> CameraModel:
        return self.renderer.camera

    @property
    def segmentation_labels(self) -> dict[str, int]:
        return self.physics.labels

    def _arm_ik(self, target: np.ndarray, q_init: np.ndarray, iterations: int) -> np.ndarray:
        return self._chain.inverse(target, GRIPPER_DOWN, q_init, self._base, q_rest=self._q_rest, iterations=iterations)

    def _finger(self) -> float:
        return FINGER_OPEN_M if self._gripper_open else 0.0

    def _robot_state_at(self, ee_xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        key = tuple(np.round(ee_xyz, 9))
        if key not in self._ik_cache:  # the start pose repeats every episode
            self._ik_cache[key] = self._arm_ik(ee_xyz, self._q_rest, IK_ITERATIONS_RESET)
        q_arm = self._ik_cache[key]
        q = np.concatenate([q_arm, [self._finger(), self._finger()]])
        return q, q.copy()

    def _start_ee(self) -> np.ndarray:
        x, y = self.scene.robot.ee_start
        return np.array([x, y, self.scene.robot.ee_height])

    def _state_for(self, episode: Episode, at_goal: bool) -> SimState:
        objects = {}
        for name, pose in episode.objects.items():
            objects[name] = np.array([*pose.position, *pose.quaternion_wxyz, 0, 0, 0, 0, 0, 0], dtype=np.float64)
        ee = self._start_ee()
        if at_goal:
            if self.scene.goal.target == "ee":
                ee = np.array([*episode.goal[0][:2], self.scene.robot.ee_height])
            for (name, row) in zip(self.scene.goal_targets, episode.goal):
                if name == "ee":
                    continue
                obj = self.scene.object(name)
                z = row[2] if len(row) == 3 else obj.half_height
                objects[name][:3] = [row[0], row[1], z]
        q, targets = self._robot_state_at(ee)
        return SimState(qpos=q, qvel=np.zeros_like(q), joint_targets=targets, objects=objects)

    # -- gymnasium API --------------------------------------------------------------------------
    # reset and step are written as phases so that ``sims.vector.SapienVectorEnv`` can run each
    # phase for all its environments before the next (one batched render, one physics step).
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._begin_reset(seed, options)
        self._take_goal_image()
        self._set_start()
        return self._reset_observation()

    def _begin_reset(self, seed: int | None, options: dict | None) -> None:
        super().reset(seed=seed)
        self._check_open()
        options = options or {}
        episode_seed = _episode_seed(self.np_random)  # drawn either way: the generator moves on alike
        if "episode_seed" in options:
            episode_seed = int(options["episode_seed"])
        self.episode = sample_episode(self.scene, episode_seed, options.get("object_starts", "task"),
                                      float(options.get("goal_start_probability", GOAL_START_PROBABILITY)))
        # before the states below are built: their fingers follow the gripper, not last episode's
        self._gripper_open = self.scene.robot.gripper == "open"
        # goal image first: objects at their goals, robot at its start (or goal) pose
        self._set_all(self._state_for(self.episode, at_goal=True))
        self.goal_state = self.state_vector() if self.obs_mode == "state" else None

    def _take_goal_image(self) -> None:
        self.goal_image = self.renderer.render_rgb()

    def _set_start(self) -> None:
        self._set_all(self._state_for(self.episode, at_goal=False))
        self._ee_target = self._start_ee()
        self._elapsed = 0

    def _reset_observation(self):
        obs = self._observation()
        return obs, self._info(obs)

    def _set_all(self, state: SimState) -> None:
        self._q_command = np.asarray(state.joint_targets[:7], dtype=np.float64).copy()
        self.physics.set_state(state)
        if self.renderer is not self.physics:
            self.renderer.set_state(state)

    def step(self, action):
        self._apply_action(action)
        self.physics.step(self.scene.physics.substeps)
        return self._finish_step()

    def _apply_action(self, action) -> None:
        """Validate the action and hand the backend its joint targets (no physics step)."""
        self._check_open()
        if self.episode is None:
            raise RuntimeError("call reset() before step()")
        action = self._validated(action)
        robot = self.scene.robot
        delta = np.zeros(3)
        delta[: 2] = action[:2] * robot.max_step
        if robot.control == "ee_delta_xyz_gripper":
            delta[2] = action[2] * robot.max_step
            self._gripper_open = bool(action[3] > 0)
        else:
            self._ee_target[2] = robot.ee_height
        self._ee_target = np.clip(self._ee_target + delta, self._ws_low, self._ws_high)
        self._limit_target_lead()
        self._q_command = self._arm_ik(self._ee_target, self._q_command, IK_ITERATIONS_STEP)
        self.physics.set_joint_targets(np.concatenate([self._q_command, [self._finger(), self._finger()]]))

    def _finish_step(self):
        """After the physics step: observation, reward, termination, truncation and info."""
        self._elapsed += 1
        obs = self._observation()
        info = self._info(obs)
        reward = float(self.compute_reward(obs["achieved_goal"], obs["desired_goal"], info))
        truncated = self._elapsed >= self.scene.horizon
        return obs, reward, False, truncated, info

    def _limit_target_lead(self) -> None:
        """Anti-windup: the target stays within MAX_TARGET_LEAD_STEPS steps of the end effector in
        the plane, where walls block the arm (see the module docstring). Height is left alone: the
        workspace bounds it, and a grasp presses the fingers down on purpose."""
        ee = self.physics.ee_position()
        lead = self._ee_target[:2] - ee[:2]
        limit = MAX_TARGET_LEAD_STEPS * self.scene.robot.max_step
        norm = float(np.linalg.norm(lead))
        if norm > limit:
            self._ee_target[:2] = ee[:2] + lead * (limit / norm)

    def _validated(self, action) -> np.ndarray:
        a = np.asarray(action, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"action has shape {a.shape}; task {self.scene.name!r} takes shape {self.action_space.shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action contains NaN or infinity: {a.tolist()}")
        if np.any(a < -1.0 - 1e-6) or np.any(a > 1.0 + 1e-6):
            raise ValueError(f"action {a.tolist()} is outside the action space [-1, 1]")
        return a

    # -- goals and rewards ----------------------------------------------------------------------
    def achieved_goal(self) -> np.ndarray:
        rows = []
        d = self.scene.goal_dim_per_target
        for name in self.scene.goal_targets:
            pos = self.physics.ee_position() if name == "ee" else self.physics.object_position(name)
            rows.append(pos[:d])
        return np.concatenate(rows).astype(np.float32)

    def goal_reached(self, achieved_goal, desired_goal) -> np.ndarray:
        return goal_reached(self.scene, achieved_goal, desired_goal)

    def compute_reward(self, achieved_goal, desired_goal, info):
        """Sparse goal reward: 0 when every target is at its goal, -1 otherwise (vectorised)."""
        return task_reward(self.scene, achieved_goal, desired_goal)

    def compute_terminated(self, achieved_goal, desired_goal, info):
        return np.zeros(np.asarray(achieved_goal).shape[:-1], dtype=bool)

    def compute_truncated(self, achieved_goal, desired_goal, info):
        return np.full(np.asarray(achieved_goal).shape[:-1], self._elapsed >= self.scene.horizon)

    def _info(self, obs) -> dict:
        planar, _ = goal_distances(self.scene, obs["achieved_goal"], obs["desired_goal"])
        return {
            "is_success": bool(self.goal_reached(obs["achieved_goal"], obs["desired_goal"])),
            "object_goal_distance": float(np.max(planar)),
            "elapsed_steps": self._elapsed,
        }

    # -- observations ---------------------------------------------------------------------------
    @property
    def goal_observation(self) -> np.ndarray:
        """The goal configuration as the observations show it: ``goal_image``, or ``goal_state``."""
        return self.goal_image if self.obs_mode == "rgb" else self.goal_state

    def _observation(self) -> dict:
        if self.obs_mode == "rgb":
            started = time.perf_counter()
            observation = self.render_rgb()
            self.render_seconds += time.perf_counter() - started
        else:
            observation = self.state_vector()
        return {
            "observation": observation,
            "achieved_goal": self.achieved_goal(),
            "desired_goal": self.episode.flat_goal.copy(),
        }

    def state_vector(self) -> np.ndarray:
        """The ``obs_mode="state"`` observation (``state_dim``): the poses first, so the layout of
        ``state_goal_indices`` holds, then the offsets and velocities a controller reads."""
        state = self.physics.get_state()
        ee = self.physics.ee_position()
        parts = [ee, [state.qpos[7] + state.qpos[8]]]
        movable = [state.objects[obj.name] for obj in self.scene.movable_objects]
        parts += [body[:7] for body in movable]
        for body in movable:
            parts += [body[:3] - ee, body[7:10]]
        return np.concatenate(parts).astype(np.float32)

    def _sync_renderer(self) -> None:
        if self.renderer is not self.physics:
            self.renderer.set_state(self.physics.get_state())

    def render_rgb(self) -> np.ndarray:
        self._sync_renderer()
        return self.renderer.render_rgb()

    def render_segmentation(self) -> np.ndarray:
        """Ground-truth segmentation (evaluation only), ids from ``segmentation_labels``."""
        self._sync_renderer()
        return self.renderer.render_segmentation()

    def render(self):
        return self.render_rgb()

    # -- privileged access (evaluation, scripted experts) ---------------------------------------
    def get_state(self) -> SimState:
        return self.physics.get_state()

    def set_state(self, state: SimState) -> None:
        self._set_all(state)

    def state_with(self, ee_xyz=None, objects: dict | None = None) -> SimState:
        """The current state with the end effector moved to ``ee_xyz`` (the arm solved by IK, at rest)
        and each named object moved to an (x, y, z) position, at rest; for probes that sweep the
        robot or an object over a grid (apply it with :meth:`set_state`)."""
        state = self.get_state().copy()
        if ee_xyz is not None:
            state.qpos, state.joint_targets = self._robot_state_at(np.asarray(ee_xyz, dtype=np.float64))
            state.qvel = np.zeros_like(state.qpos)
        for name, xyz in (objects or {}).items():
            if name not in state.objects:
                raise KeyError(f"no object {name!r} in task {self.scene.name!r}; it has {sorted(state.objects)}")
            state.objects[name][:3] = xyz
            state.objects[name][7:] = 0.0
        return state

    def get_env_state(self) -> dict:
        """Everything needed to resume this episode exactly: simulator state + controller state."""
        return {
            "sim": self.physics.get_state().as_dict(),
            "ee_target": self._ee_target.tolist(),
            "gripper_open": self._gripper_open,
            "elapsed": self._elapsed,
        }

    def set_env_state(self, env_state: dict) -> None:
        self._set_all(SimState.from_dict(env_state["sim"]))
        self._ee_target = np.asarray(env_state["ee_target"], dtype=np.float64)
        self._gripper_open = bool(env_state["gripper_open"])
        self._elapsed = int(env_state["elapsed"])

    def ee_position(self) -> np.ndarray:
        return self.physics.ee_position()

    def object_position(self, name: str) -> np.ndarray:
        return self.physics.object_position(name)

    @property
    def ee_target(self) -> np.ndarray:
        return self._ee_target.copy()

    @property
    def elapsed_steps(self) -> int:
        return self._elapsed

    # -- lifecycle ------------------------------------------------------------------------------
    def _check_open(self):
        if self._closed:
            raise RuntimeError("this environment is closed; make a new one with sims.make(...)")

    def close(self):
        if self._closed:
            return
        self._closed = True
        if self.renderer is not self.physics:
            self.renderer.close()
        self.physics.close()

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass

