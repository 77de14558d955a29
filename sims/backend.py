"""The verbs every simulator backend implements, and the simulator-agnostic state they exchange.

A backend compiles a :class:`~sims.scene.Scene` into its simulator and knows nothing of goals,
rewards or learning; :class:`~sims.goal_env.ReplanGoalEnv` is written once on top of these verbs.
States are plain arrays keyed by name (joint order of ``ARM_JOINTS + FINGER_JOINTS``, object
poses as position + wxyz quaternion), so a state taken in one simulator can be set in the other:
that is how hybrid mode renders one simulator's physics with the other's renderer.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

from sims.camera import CameraModel
from sims.robot_assets import ARM_JOINTS, FINGER_JOINTS
from sims.scene import Scene

JOINT_NAMES = ARM_JOINTS + FINGER_JOINTS


@dataclass
class SimState:
    """Full physical state, simulator-agnostic. Velocities in world frame, m/s and rad/s."""

    qpos: np.ndarray  # (9,) arm + fingers
    qvel: np.ndarray  # (9,)
    joint_targets: np.ndarray  # (9,) PD targets the controller holds
    objects: dict[str, np.ndarray] = field(default_factory=dict)  # name -> (13,) p, q_wxyz, v, w

    def copy(self) -> SimState:
        return SimState(
            self.qpos.copy(), self.qvel.copy(), self.joint_targets.copy(), {k: v.copy() for k, v in self.objects.items()}
        )

    def as_dict(self) -> dict:
        return {
            "qpos": self.qpos.tolist(),
            "qvel": self.qvel.tolist(),
            "joint_targets": self.joint_targets.tolist(),
            "objects": {k: v.tolist() for k, v in self.objects.items()},
        }

    @classmethod
    def from_dict(cls, d: dict) -> SimState:
        return cls(
            np.asarray(d["qpos"], dtype=np.float64),
            np.asarray(d["qvel"], dtype=np.float64),
            np.asarray(d["joint_targets"], dtype=np.float64),
            {k: np.asarray(v, dtype=np.float64) for k, v in d["objects"].items()},
        )


def segmentation_labels(scene: Scene) -> dict[str, int]:
    """Ground-truth segmentation ids, identical in every backend (0 = nothing/background)."""
    labels = {"background": 0, "table": 1, "robot": 2}
    for body in [*scene.objects, *scene.obstacles]:
        labels[body.name] = len(labels)
    return labels


class Backend(ABC):
    """One simulator holding one scene. Subclasses: PyBulletBackend, SapienBackend."""

    sim_name: str

    def __init__(self, scene: Scene, image_size: tuple[int, int] | None = None):
        self.scene = scene
        width, height = image_size or (scene.camera.width, scene.camera.height)
        self.camera = CameraModel.from_scene(scene.camera, width, height)
        self.labels = segmentation_labels(scene)
        self.movable = [o.name for o in scene.objects]

    # -- episode -----------------------------------------------------------------------------
    @abstractmethod
    def set_state(self, state: SimState) -> None:
        """Teleport everything to ``state`` (no physics step)."""

    @abstractmethod
    def get_state(self) -> SimState: ...

    # -- control -----------------------------------------------------------------------------
    @abstractmethod
    def set_joint_targets(self, targets: np.ndarray) -> None:
        """PD position targets for the 9 joints (arm + both fingers)."""

    @abstractmethod
    def step(self, substeps: int) -> None:
        """Advance the physics by ``substeps`` integrator steps of ``scene.physics.dt``."""

    # -- observation -------------------------------------------------------------------------
    @abstractmethod
    def ee_position(self) -> np.ndarray:
        """World position of the Panda's grasp target (the end effector), metres."""

    @abstractmethod
    def render_rgb(self) -> np.ndarray:
        """HxWx3 uint8 image from the task camera."""

    @abstractmethod
    def render_segmentation(self) -> np.ndarray:
        """HxW int32 map of :func:`segmentation_labels` ids from the task camera."""

    def object_position(self, name: str) -> np.ndarray:
        return self.get_state().objects[name][:3].copy()

    @abstractmethod
    def close(self) -> None:
        """Release the simulator; safe to call twice."""
