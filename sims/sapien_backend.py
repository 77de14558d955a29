"""SAPIEN 3 backend: each task scene compiled into a ManiSkill3 ``BaseEnv`` task.

``SceneTaskEnv`` is an ordinary ManiSkill task (read top to bottom as an episode's life: sensors,
``_load_agent``, ``_load_scene``, lighting, ``_initialize_episode``, ``evaluate``); goals, rewards
and observations live in the simulator-agnostic GoalEnv, so the task only builds bodies. The robot
is a subclass of ManiSkill's Panda agent loading the same generated URDF as the PyBullet backend
(``ee_link_name = "panda_grasptarget"``), driven by ManiSkill's ``pd_joint_pos`` controller with
the joint targets from ``sims/kinematics.py``.

Choices that keep it comparable with the PyBullet backend:
- ``sim_freq = 1/dt`` and ``control_freq = 1/(dt * substeps)`` from the task file;
- PhysX averages the friction of two touching materials (Bullet multiplies them), so the table,
  obstacles and robot get the mean object friction and each object its own ``friction``;
- ManiSkill disables gravity on the robot links (its "balance passive force"); Bullet's position
  motors hold the arm against gravity, so both arms track the targets;
- colours are sRGB in the task file and converted to SAPIEN's linear shading space; light
  intensities are used as given (PyBullet: diffuse coefficient 1, ambient = mean ambient);
- CPU simulation (``physx_cpu``) here; ``sim_backend="physx_cuda"`` where a GPU exists.
"""

from __future__ import annotations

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
                # Stiff drives, light damping: ManiSkill's defaults (1e3 / 1e2) lag ~13 mm behind a
                # target moving at max_step per step, where Bullet's position motors track to ~1 mm;
                # 1e5 / 1e3 tracks to ~0.4 mm (measured on `reach` with random actions).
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


class SapienBackend(Backend):
    sim_name = "sapien"

    def __init__(
        self,
        scene: Scene,
        image_size: tuple[int, int] | None = None,
        robot_variant: str | None = None,
        sim_backend: str = "physx_cpu",
    ):
        super().__init__(scene, image_size)
        uid = _agent_class(robot_variant or scene.robot.variant)
        self._env: SceneTaskEnv | None = SceneTaskEnv(
            task_scene=scene,
            image_size=(self.camera.width, self.camera.height),
            robot_uids=uid,
            obs_mode="none",
            reward_mode="none",
            control_mode="pd_joint_pos",
            sim_backend=sim_backend,
            render_backend="gpu" if sim_backend == "physx_cuda" else "cpu",
            num_envs=1,
        )
        env = self._env
        env.reset(seed=0)
        self._robot = env.agent.robot
        names = [j.name for j in self._robot.get_active_joints()]
        self._order = [names.index(n) for n in JOINT_NAMES]  # our order -> ManiSkill's
        self._ee = next(link for link in self._robot.links if link.name == EE_LINK)
        self._sensor = env._sensors[CAMERA_UID]
        self._targets = np.zeros(len(JOINT_NAMES))
        self._label_lookup = self._segmentation_lookup()
        joints = {j.name: j for j in self._robot.get_active_joints()}
        self._physx_joints = None if env.gpu_sim_enabled else [joints[n]._objs[0] for n in JOINT_NAMES]
        # pd_joint_pos without interpolation does nothing between substeps: skip the hook then
        self._interpolating = any(
            getattr(c.config, "interpolate", False) for c in env.agent.controller.controllers.values()
        )

    def _segmentation_lookup(self) -> np.ndarray:
        env = self._env
        ids = {name: int(actor.per_scene_id[0]) for name, actor in env.bodies.items()}
        link_ids = [int(link.per_scene_id[0]) for link in self._robot.links]
        lookup = np.zeros(max([*ids.values(), *link_ids]) + 1, dtype=np.int32)
        for name, sid in ids.items():
            lookup[sid] = self.labels[name]
        lookup[link_ids] = self.labels["robot"]
        return lookup

    @property
    def maniskill_env(self) -> SceneTaskEnv:
        return self._env

    # -- verbs -----------------------------------------------------------------------------------
    def _to_ms(self, values: np.ndarray) -> torch.Tensor:
        out = np.zeros(len(JOINT_NAMES))
        out[self._order] = values
        return torch.as_tensor(out, dtype=torch.float32).unsqueeze(0)

    def _drop_contact_cache(self) -> None:
        """PhysX keeps each touching pair's contact patches (and the friction anchors and impulses
        that warm-start its solver) across teleports, so the step after ``set_state`` depended on
        where bodies had been before. Moving the robot and objects apart and out of reach and
        taking one physics step releases every pair; ``set_state`` then overwrites all poses and
        velocities, so the step leaves no other trace. CPU backend only (the GPU backend resets
        whole scenes)."""
        if self._env.gpu_sim_enabled:
            return
        root = self._robot.pose
        self._robot.set_root_pose(Pose.create_from_pq(p=torch.tensor([1000.0, 1000.0, 1000.0])))
        for i, name in enumerate(self.movable):
            far = torch.tensor([1000.0 + 10.0 * (i + 1), 1000.0, 1000.0])
            self._env.bodies[name].set_pose(Pose.create_from_pq(p=far))
        self._env.scene.step()
        self._robot.set_root_pose(root)

    def set_state(self, state: SimState) -> None:
        self._drop_contact_cache()
        self._robot.set_qpos(self._to_ms(state.qpos))
        self._robot.set_qvel(self._to_ms(state.qvel))
        for name, s in state.objects.items():
            actor = self._env.bodies[name]
            actor.set_pose(Pose.create_from_pq(p=torch.as_tensor(s[:3]).float(), q=torch.as_tensor(s[3:7]).float()))
            if self.scene.object(name).fixed:
                continue
            actor.set_linear_velocity(torch.as_tensor(s[7:10]).float().unsqueeze(0))
            actor.set_angular_velocity(torch.as_tensor(s[10:13]).float().unsqueeze(0))
        self.set_joint_targets(state.joint_targets)

    def get_state(self) -> SimState:
        qpos = self._robot.get_qpos()[0].cpu().numpy().astype(np.float64)[self._order]
        qvel = self._robot.get_qvel()[0].cpu().numpy().astype(np.float64)[self._order]
        objects = {}
        for name in self.movable:
            actor = self._env.bodies[name]
            pose = actor.pose.raw_pose[0].cpu().numpy()
            if self.scene.object(name).fixed:
                vel = np.zeros(6)
            else:
                vel = np.concatenate([actor.linear_velocity[0].cpu().numpy(), actor.angular_velocity[0].cpu().numpy()])
            objects[name] = np.concatenate([pose, vel]).astype(np.float64)
        return SimState(qpos=qpos, qvel=qvel, joint_targets=self._targets.copy(), objects=objects)

    def set_joint_targets(self, targets: np.ndarray) -> None:
        self._targets = np.asarray(targets, dtype=np.float64).copy()
        if self._physx_joints is not None:
            # CPU PhysX: set the drives directly; ManiSkill's controller path costs ~0.4 ms a step
            for joint, target in zip(self._physx_joints, self._targets):
                joint.set_drive_target(float(target))
            return
        # pd_joint_pos action: 7 absolute arm joint targets + one (mimicked) finger target, which
        # ManiSkill's gripper controller takes normalised to [-1, 1] over its [-0.01, 0.04] m range
        gripper = self._env.agent.controller.controllers["gripper"].config
        finger = 2 * (self._targets[7] - gripper.lower) / (gripper.upper - gripper.lower) - 1
        action = np.concatenate([self._targets[:7], [finger]]).astype(np.float32)
        self._env.agent.set_action(torch.as_tensor(action).unsqueeze(0))

    def step(self, substeps: int) -> None:
        env = self._env
        for _ in range(substeps):
            if self._interpolating:
                env.agent.before_simulation_step()
            env.scene.step()

    def object_position(self, name: str) -> np.ndarray:
        return self._env.bodies[name].pose.p[0].numpy().astype(np.float64)

    def ee_position(self) -> np.ndarray:
        return self._ee.pose.p[0].cpu().numpy().astype(np.float64)

    def _capture(self, rgb: bool, segmentation: bool) -> dict:
        self._env.scene.update_render(update_sensors=True, update_human_render_cameras=False)
        self._sensor.capture()
        return self._sensor.get_obs(rgb=rgb, depth=False, position=False, segmentation=segmentation)

    def render_rgb(self) -> np.ndarray:
        return self._capture(rgb=True, segmentation=False)["rgb"][0].cpu().numpy().astype(np.uint8)

    def render_segmentation(self) -> np.ndarray:
        seg = self._capture(rgb=False, segmentation=True)["segmentation"][0, ..., 0].cpu().numpy().astype(np.int64)
        out = np.zeros(seg.shape, dtype=np.int32)
        known = seg < len(self._label_lookup)
        out[known] = self._label_lookup[seg[known]]
        return out

    def close(self) -> None:
        if self._env is not None:
            try:
                self._env.close()
            finally:
                self._env = None
