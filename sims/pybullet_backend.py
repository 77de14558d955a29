"""PyBullet backend: DIRECT mode, TinyRenderer, bodies kept by name (panda-gym style).

Choices that keep it comparable with the SAPIEN backend:
- the integrator step is ``scene.physics.dt`` with no internal sub-stepping; one control step is
  ``substeps`` calls of ``stepSimulation``;
- joint PD targets go to Bullet's position motors with force limits from the URDF;
- Bullet multiplies the friction coefficients of two touching bodies, so the table, obstacles and
  robot get friction 1.0 and each object's ``friction`` is its coefficient against them;
- the camera is built from the task's position / look_at / up / vfov (see ``sims/camera.py``).
"""

from __future__ import annotations

import numpy as np
import pybullet
from pybullet_utils.bullet_client import BulletClient

from sims.backend import JOINT_NAMES, Backend, SimState
from sims.robot_assets import EE_LINK, panda_urdf
from sims.scene import Scene

ARM_FORCE_LIMIT_N = 100.0
FINGER_FORCE_LIMIT_N = 100.0
POSITION_GAIN = 0.3
VELOCITY_GAIN = 1.0


def _xyzw(q_wxyz):
    w, x, y, z = q_wxyz
    return (x, y, z, w)


def _wxyz(q_xyzw):
    x, y, z, w = q_xyzw
    return (w, x, y, z)


class PyBulletBackend(Backend):
    sim_name = "pybullet"

    def __init__(self, scene: Scene, image_size: tuple[int, int] | None = None, robot_variant: str | None = None):
        super().__init__(scene, image_size)
        self._client: BulletClient | None = BulletClient(connection_mode=pybullet.DIRECT)
        c = self._client
        c.setTimeStep(scene.physics.dt)
        c.setPhysicsEngineParameter(numSubSteps=0, deterministicOverlappingPairs=1)
        c.setGravity(*scene.physics.gravity)
        self.bodies: dict[str, int] = {}
        self._build_table()
        for obstacle in scene.obstacles:
            self.bodies[obstacle.name] = self._create_shape(obstacle, mass=0.0, pose=obstacle.pose.p, quat=obstacle.pose.q)
            c.changeDynamics(self.bodies[obstacle.name], -1, lateralFriction=1.0)
        for obj in scene.objects:
            self.bodies[obj.name] = self._create_shape(
                obj, mass=0.0 if obj.fixed else obj.mass, pose=(0, 0, obj.half_height), quat=(1, 0, 0, 0)
            )
            # Bullet's default damping (0.04 linear, plus a quadratic term) is a drag PhysX does not apply
            c.changeDynamics(self.bodies[obj.name], -1, lateralFriction=obj.friction, spinningFriction=0.0,
                             rollingFriction=0.0, linearDamping=0.0)
        self._load_robot(robot_variant or scene.robot.variant)
        self._targets = np.zeros(len(JOINT_NAMES))
        self._label_of_body = np.zeros(max(self.bodies.values()) + 2, dtype=np.int32)
        for name, body in self.bodies.items():
            self._label_of_body[body] = self.labels["robot" if name == "robot" else name]
        self._view = c.computeViewMatrix(self.camera.position, self.camera.look_at, self.camera.up)
        proj = list(c.computeProjectionMatrixFOV(
            self.camera.vfov_deg, self.camera.width / self.camera.height, self.camera.near, self.camera.far
        ))
        # TinyRenderer samples pixel i at viewport coordinate i from the image edge, not at the pixel
        # centre i + 1/2 that sims/camera.py (and SAPIEN) assume: shift its image by half a pixel.
        proj[8] += 1.0 / self.camera.width
        proj[9] += 1.0 / self.camera.height
        self._proj = proj
        light = scene.lighting.directional[0]
        self._light = dict(
            lightDirection=[-d for d in light.direction],  # TinyRenderer points *towards* the light
            lightColor=list(light.color),
            lightAmbientCoeff=float(np.mean(scene.lighting.ambient)),
            lightDiffuseCoeff=1.0,
            lightSpecularCoeff=0.05,
            shadow=0,
        )

    # -- building ------------------------------------------------------------------------------
    def _build_table(self) -> None:
        t = self.scene.table
        half = [s / 2 for s in t.size]
        c = self._client
        col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half)
        vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=half, rgbaColor=list(t.rgba))
        self.bodies["table"] = c.createMultiBody(0, col, vis, basePosition=[t.center[0], t.center[1], -half[2]])
        c.changeDynamics(self.bodies["table"], -1, lateralFriction=1.0)

    def _create_shape(self, body, mass: float, pose, quat) -> int:
        c = self._client
        if body.shape == "box":
            col = c.createCollisionShape(pybullet.GEOM_BOX, halfExtents=list(body.half_size))
            vis = c.createVisualShape(pybullet.GEOM_BOX, halfExtents=list(body.half_size), rgbaColor=list(body.rgba))
        elif body.shape == "cylinder":
            col = c.createCollisionShape(pybullet.GEOM_CYLINDER, radius=body.radius, height=body.height)
            vis = c.createVisualShape(pybullet.GEOM_CYLINDER, radius=body.radius, length=body.height,
                                      rgbaColor=list(body.rgba))
        else:
            col = c.createCollisionShape(pybullet.GEOM_SPHERE, radius=body.radius)
            vis = c.createVisualShape(pybullet.GEOM_SPHERE, radius=body.radius, rgbaColor=list(body.rgba))
        return c.createMultiBody(mass, col, vis, basePosition=list(pose), baseOrientation=_xyzw(quat))

    def _load_robot(self, variant: str) -> None:
        c = self._client
        robot = c.loadURDF(
            str(panda_urdf(variant)), basePosition=list(self.scene.robot.base), useFixedBase=True,
            flags=pybullet.URDF_USE_INERTIA_FROM_FILE,
        )
        self.bodies["robot"] = robot
        self._robot_base_pose = c.getBasePositionAndOrientation(robot)  # inertial frame, as reset takes it
        by_name = {c.getJointInfo(robot, j)[1].decode(): j for j in range(c.getNumJoints(robot))}
        links = {c.getJointInfo(robot, j)[12].decode(): j for j in range(c.getNumJoints(robot))}
        self._joint_ids = [by_name[n] for n in JOINT_NAMES]
        self._ee_link = links[EE_LINK]
        self._forces = [ARM_FORCE_LIMIT_N] * 7 + [FINGER_FORCE_LIMIT_N] * 2
        for j in range(-1, c.getNumJoints(robot)):
            c.changeDynamics(robot, j, lateralFriction=1.0, linearDamping=0.0, angularDamping=0.0)
        # The URDF's <mimic> is ignored by Bullet: two independent finger motors at their force
        # limit let a held cube slide along the finger axis (up to +-1.8 cm). A gear constraint
        # couples them as PhysX's mimic drive does (pybullet's own Panda example does the same).
        left, right = self._joint_ids[7], self._joint_ids[8]
        gear = c.createConstraint(robot, left, robot, right, pybullet.JOINT_GEAR, [1, 0, 0], [0, 0, 0], [0, 0, 0])
        c.changeConstraint(gear, gearRatio=-1, erp=0.1, maxForce=50)

    # -- verbs -----------------------------------------------------------------------------------
    def _drop_contact_cache(self, objects) -> None:
        """Bullet keeps each touching pair's contact points, with the impulses that warm-start the
        solver, across teleports, so the step after ``set_state`` depended on where bodies had been
        before. Moving the robot and objects out of everything's reach and running collision detection
        releases those pairs; ``set_state`` then puts every body back."""
        c = self._client
        for i, name in enumerate(["robot", *objects]):
            c.resetBasePositionAndOrientation(self.bodies[name], [1000.0 + 10.0 * i, 1000.0, 1000.0], [0, 0, 0, 1])
        c.performCollisionDetection()
        c.resetBasePositionAndOrientation(self.bodies["robot"], *self._robot_base_pose)

    def set_state(self, state: SimState) -> None:
        c, robot = self._client, self.bodies["robot"]
        self._drop_contact_cache(state.objects)
        for j, q, v in zip(self._joint_ids, state.qpos, state.qvel):
            c.resetJointState(robot, j, float(q), float(v))
        for name, s in state.objects.items():
            body = self.bodies[name]
            c.resetBasePositionAndOrientation(body, s[:3].tolist(), _xyzw(s[3:7]))
            c.resetBaseVelocity(body, s[7:10].tolist(), s[10:13].tolist())
        self.set_joint_targets(state.joint_targets)

    def get_state(self) -> SimState:
        c, robot = self._client, self.bodies["robot"]
        joints = c.getJointStates(robot, self._joint_ids)
        objects = {}
        for name in self.movable:
            p, q = c.getBasePositionAndOrientation(self.bodies[name])
            v, w = c.getBaseVelocity(self.bodies[name])
            objects[name] = np.array([*p, *_wxyz(q), *v, *w])
        return SimState(
            qpos=np.array([j[0] for j in joints]), qvel=np.array([j[1] for j in joints]),
            joint_targets=self._targets.copy(), objects=objects,
        )

    def set_joint_targets(self, targets: np.ndarray) -> None:
        self._targets = np.asarray(targets, dtype=np.float64).copy()
        self._client.setJointMotorControlArray(
            self.bodies["robot"], self._joint_ids, pybullet.POSITION_CONTROL,
            targetPositions=self._targets.tolist(), targetVelocities=[0.0] * len(self._joint_ids),
            forces=self._forces, positionGains=[POSITION_GAIN] * 9, velocityGains=[VELOCITY_GAIN] * 9,
        )

    def step(self, substeps: int) -> None:
        for _ in range(substeps):
            self._client.stepSimulation()

    def object_position(self, name: str) -> np.ndarray:
        return np.array(self._client.getBasePositionAndOrientation(self.bodies[name])[0])

    def ee_position(self) -> np.ndarray:
        return np.array(self._client.getLinkState(self.bodies["robot"], self._ee_link, computeForwardKinematics=1)[4])

    def _camera_image(self, segmentation: bool):
        flags = 0 if segmentation else pybullet.ER_NO_SEGMENTATION_MASK
        return self._client.getCameraImage(
            self.camera.width, self.camera.height, self._view, self._proj,
            renderer=pybullet.ER_TINY_RENDERER, flags=flags, **self._light,
        )

    def render_rgb(self) -> np.ndarray:
        _, _, rgba, _, _ = self._camera_image(segmentation=False)
        return np.asarray(rgba, dtype=np.uint8).reshape(self.camera.height, self.camera.width, 4)[..., :3].copy()

    def render_segmentation(self) -> np.ndarray:
        _, _, _, _, seg = self._camera_image(segmentation=True)
        seg = np.asarray(seg, dtype=np.int64).reshape(self.camera.height, self.camera.width)
        out = np.zeros(seg.shape, dtype=np.int32)
        hit = seg >= 0
        out[hit] = self._label_of_body[seg[hit] & ((1 << 24) - 1)]
        return out

    def close(self) -> None:
        if self._client is not None:
            try:
                self._client.disconnect()
            finally:
                self._client = None
