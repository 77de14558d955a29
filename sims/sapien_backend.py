"""SAPIEN 3 backend: each task scene compiled into a ManiSkill3 ``BaseEnv`` task.

``SceneTaskEnv`` is an ordinary ManiSkill task (read top to bottom as an episode's life: sensors,
``_load_agent``, ``_load_scene``, lighting, ``_initialize_episode``, ``evaluate``); goals, rewards
and observations live in the simulator-agnostic GoalEnv, so the task only builds bodies. The robot
is a subclass of ManiSkill's Panda agent loading the same generated URDF as the PyBullet backend
(``ee_link_name = "panda_grasptarget"``); its joint drives (configured by ManiSkill's
``pd_joint_pos`` controller) get the joint targets from ``sims/kinematics.py`` directly.

Choices that keep it comparable with the PyBullet backend:
- ``sim_freq = 1/dt`` and ``control_freq = 1/(dt * substeps)`` from the task file;
- PhysX averages the friction of two touching materials (Bullet multiplies them), so the table,
  obstacles and robot get the mean object friction and each object its own ``friction``;
- ManiSkill disables gravity on the robot links (its "balance passive force"); Bullet's position
  motors hold the arm against gravity, so both arms track the targets;
- colours are sRGB in the task file and converted to SAPIEN's linear shading space; light
  intensities are used as given (PyBullet: diffuse coefficient 1, ambient = mean ambient);
- CPU simulation (``physx_cpu``, one copy of the scene per process) on a CPU machine;
  ``sim_backend="physx_cuda"`` where a GPU exists, with ``num_envs`` copies simulated and
  rendered together in one process (:class:`SapienScenes`; ``sims.make_vector``).
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
import sapien
import torch
from mani_skill.agents.registration import REGISTERED_AGENTS, register_agent
from mani_skill.agents.robots.panda.panda import Panda
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils.structs import Pose
from mani_skill.utils.structs.types import SimConfig

from sims.backend import JOINT_NAMES, Backend, SimState
from sims.choices import SAPIEN_SIM_BACKENDS, check_sim_backend
from sims.robot_assets import EE_LINK, panda_urdf
from sims.scene import Scene

CAMERA_UID = "task_camera"
ARM_STIFFNESS = 1e5
ARM_DAMPING = 1e3
ARM_FORCE_LIMIT_N = 100.0  # as the PyBullet backend's motors
# Rotates SAPIEN's x-aligned cylinders so their axis is world z.
_CYLINDER_UPRIGHT = sapien.Pose(q=[math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0])


def _agent_class(variant: str) -> str:
    """Register (once) a Panda agent that loads our generated URDF; returns its uid."""
    uid = f"replan_panda_{variant}"
    if uid not in REGISTERED_AGENTS:
        cls = type(
            f"ReplanPanda{variant.title()}",
            (Panda,),
            {
                "uid": uid,
                "urdf_path": str(panda_urdf(variant)),
                "ee_link_name": EE_LINK,
                "urdf_config": dict(),
                "keyframes": dict(),
                # Stiff drives, light damping: ManiSkill's defaults (1e3 / 1e2) lag well behind a
                # target moving at max_step per step, where Bullet's position motors track it to
                # about a millimetre; 1e5 / 1e3 tracks at least as closely as Bullet does.
                "arm_stiffness": ARM_STIFFNESS,
                "arm_damping": ARM_DAMPING,
                "arm_force_limit": ARM_FORCE_LIMIT_N,
            },
        )
        register_agent()(cls)
    return uid


def _look_at_pose(position, look_at, up) -> sapien.Pose:
    """SAPIEN camera pose: x forward, y left, z up (in world coordinates)."""
    forward = np.asarray(look_at, dtype=np.float64) - np.asarray(position, dtype=np.float64)
    forward /= np.linalg.norm(forward)
    left = np.cross(np.asarray(up, dtype=np.float64), forward)
    left /= np.linalg.norm(left)
    upv = np.cross(forward, left)
    mat = np.eye(4)
    mat[:3, :3] = np.stack([forward, left, upv], axis=1)
    mat[:3, 3] = position
    return sapien.Pose(mat)


class SceneTaskEnv(BaseEnv):
    """
    **Task Description:** any replan-bench task scene (``tasks/*.yaml``): a Panda, a table, the
    scene's objects and obstacles. Goals and success live in ``sims.goal_env``.

    **Randomizations:** none here; object poses and goals are sampled in simulator-agnostic code
    (``sims/sampling.py``) and set through :class:`SapienBackend`.

    **Success Conditions:** decided by the GoalEnv (planar object-goal distance).
    """

    SUPPORTED_ROBOTS = ["replan_panda_light", "replan_panda_full"]
    SUPPORTED_REWARD_MODES = ("none",)

    def __init__(self, *args, task_scene: Scene, image_size, **kwargs):
        self.task_scene = task_scene
        self.image_size = image_size
        super().__init__(*args, **kwargs)

    @property
    def _default_sim_config(self):
        physics = self.task_scene.physics
        return SimConfig(sim_freq=physics.sim_freq, control_freq=round(1.0 / physics.control_dt))

    @property
    def _default_sensor_configs(self):
        cam = self.task_scene.camera
        width, height = self.image_size
        return [
            CameraConfig(
                CAMERA_UID,
                pose=_look_at_pose(cam.position, cam.look_at, cam.up),
                width=width,
                height=height,
                fov=math.radians(cam.vfov_deg),
                near=cam.near,
                far=cam.far,
            )
        ]

    @property
    def _default_human_render_camera_configs(self):
        return []

    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=list(self.task_scene.robot.base)))

    def _load_scene(self, options: dict):
        scene = self.task_scene
        frictions = [o.friction for o in scene.objects] or [0.5]
        self.surface_friction = float(np.mean(frictions))
        self.bodies = {}
        t = scene.table
        half = [s / 2 for s in t.size]
        self.bodies["table"] = self._build(
            "table", "box", dict(half_size=half), t.rgba, self.surface_friction, None,
            sapien.Pose(p=[t.center[0], t.center[1], -half[2]]), "static",
        )
        for o in scene.obstacles:
            self.bodies[o.name] = self._build(
                o.name, o.shape, _dims(o), o.rgba, self.surface_friction, None,
                sapien.Pose(p=list(o.pose.p), q=list(o.pose.q)), "static",
            )
        for o in scene.objects:
            self.bodies[o.name] = self._build(
                o.name, o.shape, _dims(o), o.rgba, o.friction, o.mass,
                sapien.Pose(p=[0, 0, o.half_height]), "kinematic" if o.fixed else "dynamic",
            )
        # the robot's own contact material matches the surfaces
        material = sapien.physx.PhysxMaterial(self.surface_friction, self.surface_friction, 0.0)
        for link in self.agent.robot.links:
            for shape in link._objs[0].collision_shapes:
                shape.physical_material = material

    def _build(self, name, shape, dims, rgba, friction, mass, pose, body_type):
        builder = self.scene.create_actor_builder()
        material = sapien.physx.PhysxMaterial(friction, friction, 0.0)
        visual = sapien.render.RenderMaterial(base_color=_srgb_to_linear(rgba))
        if shape == "box":
            volume = 8 * np.prod(dims["half_size"])
            density = (mass / volume) if mass else 1000.0
            builder.add_box_collision(half_size=dims["half_size"], material=material, density=density)
            builder.add_box_visual(half_size=dims["half_size"], material=visual)
        elif shape == "cylinder":
            volume = math.pi * dims["radius"] ** 2 * dims["height"]
            density = (mass / volume) if mass else 1000.0
            builder.add_cylinder_collision(
                pose=_CYLINDER_UPRIGHT, radius=dims["radius"], half_length=dims["height"] / 2,
                material=material, density=density,
            )
            builder.add_cylinder_visual(
                pose=_CYLINDER_UPRIGHT, radius=dims["radius"], half_length=dims["height"] / 2, material=visual
            )
        else:
            volume = 4 / 3 * math.pi * dims["radius"] ** 3
            density = (mass / volume) if mass else 1000.0
            builder.add_sphere_collision(radius=dims["radius"], material=material, density=density)
            builder.add_sphere_visual(radius=dims["radius"], material=visual)
        builder.initial_pose = pose
        if body_type == "static":
            return builder.build_static(name=name)
        if body_type == "kinematic":
            return builder.build_kinematic(name=name)
        return builder.build(name=name)

    def _load_lighting(self, options: dict):
        lighting = self.task_scene.lighting
        self.scene.set_ambient_light(list(lighting.ambient))
        for light in lighting.directional:
            self.scene.add_directional_light(list(light.direction), list(light.color), shadow=False)

    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        """Poses are set by SapienBackend.set_state after each reset."""

    def evaluate(self):
        return {}

    def _get_obs_extra(self, info: dict):
        return {}


def _srgb_to_linear(rgba) -> list[float]:
    """Task colours are sRGB (as PyBullet shows them); SAPIEN shades in linear space."""
    return [((c / 12.92) if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4) for c in rgba[:3]] + [rgba[3]]


def _dims(body) -> dict:
    if body.shape == "box":
        return {"half_size": list(body.half_size)}
    if body.shape == "cylinder":
        return {"radius": body.radius, "height": body.height}
    return {"radius": body.radius}


class SapienScenes:
    """``num_envs`` copies of one task scene in one ManiSkill environment, with batched verbs.

    Rows are environment indices. On ``physx_cuda`` ManiSkill simulates every copy at once on the
    GPU and renders all their cameras in one batched call; ``physx_cpu`` holds one copy (ManiSkill
    refuses ``num_envs > 1`` on its CPU backend), and a CPU machine runs several in worker
    processes (``sims.vector``). Both go through this class, so the code a GPU runs with N copies is
    the code the CPU tests run with one.

    Writes (``set_state``, ``set_joint_targets``) are buffered on the GPU and applied once before
    the next read, step or render; every read is cached until the state changes, so N environments
    reading their row after one step cost one transfer and one render, not N.
    """

    def __init__(
        self,
        scene: Scene,
        image_size: tuple[int, int],
        robot_variant: str | None = None,
        sim_backend: str = "physx_cpu",
        num_envs: int = 1,
    ):
        check_sim_backend(sim_backend, SAPIEN_SIM_BACKENDS, role="SAPIEN sim_backend")
        if sim_backend == "physx_cuda" and not torch.cuda.is_available():
            raise ValueError("sim_backend='physx_cuda' needs a CUDA GPU and none is visible to torch; "
                             "use sim_backend='physx_cpu' (one environment per process)")
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        if sim_backend == "physx_cpu" and num_envs > 1:
            raise ValueError(f"ManiSkill's CPU backend simulates one environment per process, got num_envs={num_envs}; "
                             "use sim_backend='physx_cuda' on a GPU, or sims.make_vector (worker processes)")
        self.scene, self.num_envs, self.sim_backend, self.image_size = scene, num_envs, sim_backend, tuple(image_size)
        uid = _agent_class(robot_variant or scene.robot.variant)
        self.env: SceneTaskEnv | None = SceneTaskEnv(
            task_scene=scene,
            image_size=image_size,
            robot_uids=uid,
            obs_mode="none",
            reward_mode="none",
            control_mode="pd_joint_pos",
            sim_backend=sim_backend,
            render_backend="gpu" if sim_backend == "physx_cuda" else "cpu",
            num_envs=num_envs,
        )
        env = self.env
        env.reset(seed=0)
        self.gpu = bool(env.gpu_sim_enabled)
        self.device = env.device
        self._robot = env.agent.robot
        names = [j.name for j in self._robot.get_active_joints()]
        self._order = [names.index(n) for n in JOINT_NAMES]  # our order -> ManiSkill's
        joints = {j.name: j for j in self._robot.get_active_joints()}
        self._joints = [joints[n] for n in JOINT_NAMES]
        # CPU PhysX: drive targets set on the joints directly (ManiSkill's controller costs ~0.4 ms a step)
        self._physx_joints = None if self.gpu else [joint._objs[0] for joint in self._joints]
        self._ee = next(link for link in self._robot.links if link.name == EE_LINK)
        self._sensor = env._sensors[CAMERA_UID]
        self.movable = [o.name for o in scene.objects]
        self._targets = np.zeros((num_envs, len(JOINT_NAMES)))
        self._state_dirty = False  # GPU: written rows not yet applied to the simulation
        self._targets_dirty = False  # GPU: drive targets not yet applied
        self._cache: dict = {}  # reads of the current state (cleared whenever it changes)

    def segmentation_lookup(self, labels: dict[str, int]) -> np.ndarray:
        """SAPIEN per-scene ids -> our segmentation labels (identical in every row)."""
        ids = {name: int(actor.per_scene_id[0]) for name, actor in self.env.bodies.items()}
        link_ids = [int(link.per_scene_id[0]) for link in self._robot.links]
        lookup = np.zeros(max([*ids.values(), *link_ids]) + 1, dtype=np.int32)
        for name, sid in ids.items():
            lookup[sid] = labels[name]
        lookup[link_ids] = labels["robot"]
        return lookup

    def views(self) -> list[SapienBackend]:
        """One :class:`SapienBackend` per row; closing them leaves the batch open."""
        return [SapienBackend(self.scene, self.image_size, scenes=self, row=row) for row in range(self.num_envs)]

    # -- writes ----------------------------------------------------------------------------------
    @contextlib.contextmanager
    def _only_rows(self, rows: list[int]):
        """ManiSkill's setters write the rows flagged in ``scene._reset_mask`` (as its partial reset does)."""
        scene = self.env.scene
        previous = scene._reset_mask.clone()
        scene._reset_mask[:] = False
        scene._reset_mask[rows] = True
        try:
            yield
        finally:
            scene._reset_mask = previous

    def _changed(self) -> None:
        self._cache.clear()

    def _to_ms(self, values: np.ndarray) -> torch.Tensor:
        values = np.atleast_2d(values)
        out = np.zeros((len(values), len(JOINT_NAMES)))
        out[:, self._order] = values
        return torch.as_tensor(out, dtype=torch.float32, device=self.device)

    def _drop_contact_cache(self) -> None:
        """PhysX keeps each touching pair's contact patches (and the friction anchors and impulses
        that warm-start its solver) across teleports, so the step after ``set_state`` depended on
        where bodies had been before. Moving the robot and objects apart and out of reach and
        taking one physics step releases every pair; ``set_state`` then overwrites all poses and
        velocities, so the step leaves no other trace. CPU backend only: on the GPU a step would
        move every row, and teleported rows start from the state they are given."""
        root = self._robot.pose
        self._robot.set_root_pose(Pose.create_from_pq(p=torch.tensor([1000.0, 1000.0, 1000.0])))
        for i, name in enumerate(self.movable):
            far = torch.tensor([1000.0 + 10.0 * (i + 1), 1000.0, 1000.0])
            self.env.bodies[name].set_pose(Pose.create_from_pq(p=far))
        self.env.scene.step()
        self._robot.set_root_pose(root)

    def set_state(self, row: int, state: SimState) -> None:
        if not self.gpu:
            self._drop_contact_cache()

        def vec(values):
            return torch.as_tensor(np.asarray(values), dtype=torch.float32, device=self.device).unsqueeze(0)

        with self._only_rows([row]):
            self._robot.set_qpos(self._to_ms(state.qpos))
            self._robot.set_qvel(self._to_ms(state.qvel))
            for name, s in state.objects.items():
                actor = self.env.bodies[name]
                actor.set_pose(Pose.create_from_pq(p=vec(s[:3]), q=vec(s[3:7])))
                if self.scene.object(name).fixed:
                    continue
                actor.set_linear_velocity(vec(s[7:10]))
                actor.set_angular_velocity(vec(s[10:13]))
        self._state_dirty = self.gpu
        self._changed()
        self.set_joint_targets(row, state.joint_targets)

    def set_joint_targets(self, row: int, targets: np.ndarray) -> None:
        self._targets[row] = np.asarray(targets, dtype=np.float64)
        if self._physx_joints is not None:
            for joint, target in zip(self._physx_joints, self._targets[row]):
                joint.set_drive_target(float(target))
        else:
            self._targets_dirty = True

    def _flush_state(self) -> None:
        if self._state_dirty:
            scene = self.env.scene
            scene._gpu_apply_all()
            scene.px.gpu_update_articulation_kinematics()
            scene._gpu_fetch_all()
            self._state_dirty = False

    def _flush_targets(self) -> None:
        if self._targets_dirty:
            targets = torch.as_tensor(self._targets, dtype=torch.float32, device=self.device)
            self._robot.set_joint_drive_targets(targets, joints=self._joints)
            self.env.scene.px.gpu_apply_articulation_target_position()
            self._targets_dirty = False

    def step(self, substeps: int) -> None:
        """Advance every row by ``substeps`` physics steps (one control step)."""
        self._flush_state()
        self._flush_targets()
        scene = self.env.scene
        for _ in range(substeps):
            scene.step()
        if self.gpu:
            scene._gpu_fetch_all()
        self._changed()

    # -- reads (cached until the state changes) --------------------------------------------------
    def _read(self, key, compute):
        if key not in self._cache:
            self._flush_state()
            self._cache[key] = compute()
        return self._cache[key]

    def targets(self, row: int) -> np.ndarray:
        return self._targets[row].copy()

    def qpos(self) -> np.ndarray:
        return self._read("qpos", lambda: self._robot.get_qpos().cpu().numpy().astype(np.float64)[:, self._order])

    def qvel(self) -> np.ndarray:
        return self._read("qvel", lambda: self._robot.get_qvel().cpu().numpy().astype(np.float64)[:, self._order])

    def ee_positions(self) -> np.ndarray:
        return self._read("ee", lambda: self._ee.pose.p.cpu().numpy().astype(np.float64))

    def object_states(self, name: str) -> np.ndarray:
        """(N, 13) pose (position, wxyz quaternion) and linear + angular velocity of one object."""

        def compute():
            actor = self.env.bodies[name]
            pose = actor.pose.raw_pose.cpu().numpy()
            if self.scene.object(name).fixed:
                vel = np.zeros((self.num_envs, 6))
            else:
                vel = np.concatenate([actor.linear_velocity.cpu().numpy(), actor.angular_velocity.cpu().numpy()], axis=1)
            return np.concatenate([pose, vel], axis=1).astype(np.float64)

        return self._read(("object", name), compute)

    def _capture(self, rgb: bool, segmentation: bool) -> dict:
        self.env.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        self._sensor.capture()
        return self._sensor.get_obs(rgb=rgb, depth=False, position=False, segmentation=segmentation)

    def rgb(self) -> np.ndarray:
        """(N, H, W, 3) uint8 camera images of every row, one batched render."""
        return self._read("rgb", lambda: self._capture(rgb=True, segmentation=False)["rgb"].cpu().numpy().astype(np.uint8))

    def segmentation(self) -> np.ndarray:
        """(N, H, W) SAPIEN per-scene ids of every row."""
        return self._read("seg", lambda: self._capture(rgb=False, segmentation=True)["segmentation"][..., 0]
                          .cpu().numpy().astype(np.int64))

    def close(self) -> None:
        if self.env is not None:
            try:
                self.env.close()
            finally:
                self.env = None


class SapienBackend(Backend):
    """One environment of the SAPIEN backend: row ``row`` of a :class:`SapienScenes`.

    Built alone (``SapienBackend(scene, ...)``) it owns a one-row batch; ``SapienScenes.views()``
    gives one per row of a larger batch, which only the batch may step (all rows at once).
    """

    sim_name = "sapien"

    def __init__(
        self,
        scene: Scene,
        image_size: tuple[int, int] | None = None,
        robot_variant: str | None = None,
        sim_backend: str = "physx_cpu",
        *,
        scenes: SapienScenes | None = None,
        row: int = 0,
    ):
        super().__init__(scene, image_size)
        self._owns = scenes is None
        if scenes is None:
            scenes = SapienScenes(scene, (self.camera.width, self.camera.height), robot_variant, sim_backend)
        self._scenes: SapienScenes | None = scenes
        self.row = row
        self._label_lookup = scenes.segmentation_lookup(self.labels)

    @property
    def maniskill_env(self) -> SceneTaskEnv:
        return self.scenes.env

    @property
    def scenes(self) -> SapienScenes:
        if self._scenes is None:
            raise RuntimeError("this SAPIEN backend is closed")
        return self._scenes

    # -- verbs -----------------------------------------------------------------------------------
    def set_state(self, state: SimState) -> None:
        self.scenes.set_state(self.row, state)

    def get_state(self) -> SimState:
        scenes = self.scenes
        objects = {name: scenes.object_states(name)[self.row].copy() for name in self.movable}
        return SimState(qpos=scenes.qpos()[self.row].copy(), qvel=scenes.qvel()[self.row].copy(),
                        joint_targets=scenes.targets(self.row), objects=objects)

    def set_joint_targets(self, targets: np.ndarray) -> None:
        self.scenes.set_joint_targets(self.row, targets)

    def step(self, substeps: int) -> None:
        scenes = self.scenes
        if scenes.num_envs > 1:
            raise RuntimeError(f"this SAPIEN environment is one of {scenes.num_envs} simulated together; "
                               "step them all at once through sims.make_vector(...).step(actions)")
        scenes.step(substeps)

    def object_position(self, name: str) -> np.ndarray:
        return self.scenes.object_states(name)[self.row, :3].copy()

    def ee_position(self) -> np.ndarray:
        return self.scenes.ee_positions()[self.row].copy()

    def render_rgb(self) -> np.ndarray:
        return self.scenes.rgb()[self.row].copy()

    def render_segmentation(self) -> np.ndarray:
        seg = self.scenes.segmentation()[self.row]
        out = np.zeros(seg.shape, dtype=np.int32)
        known = seg < len(self._label_lookup)
        out[known] = self._label_lookup[seg[known]]
        return out

    def close(self) -> None:
        if self._scenes is not None and self._owns:
            self._scenes.close()
        self._scenes = None
