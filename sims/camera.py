"""The task camera as a pinhole model shared by both backends (intrinsics, extrinsics, projection).

Conventions: OpenCV camera frame (x right, y down, z forward); pixel (u, v) with u along the
image width; the pixel grid's centre is at ((W-1)/2, (H-1)/2). ``vfov_deg`` is the vertical field
of view. Each backend builds its own camera from the same position / look_at / up / fov, and the
cross-simulator tests check that a body's rendered centroid matches :meth:`project`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sims.scene import Camera


@dataclass(frozen=True)
class CameraModel:
    width: int
    height: int
    vfov_deg: float
    position: np.ndarray
    look_at: np.ndarray
    up: np.ndarray
    near: float
    far: float

    @classmethod
    def from_scene(cls, cam: Camera, width: int, height: int) -> CameraModel:
        return cls(
            width, height, cam.vfov_deg, np.array(cam.position), np.array(cam.look_at), np.array(cam.up), cam.near, cam.far
        )

    @property
    def fy(self) -> float:
        return (self.height / 2) / math.tan(math.radians(self.vfov_deg) / 2)

    @property
    def intrinsics(self) -> np.ndarray:
        """3x3 K (square pixels)."""
        f = self.fy
        return np.array([[f, 0, (self.width - 1) / 2], [0, f, (self.height - 1) / 2], [0, 0, 1.0]])

    @property
    def rotation_world_from_camera(self) -> np.ndarray:
        """Columns: the camera's x (right), y (down), z (forward) axes in world coordinates."""
        forward = self.look_at - self.position
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, self.up)
        if np.linalg.norm(right) < 1e-9:
            raise ValueError("camera.up is parallel to the viewing direction; choose another up vector")
        right /= np.linalg.norm(right)
        down = np.cross(forward, right)
        return np.stack([right, down, forward], axis=1)

    @property
    def extrinsics(self) -> np.ndarray:
        """4x4 world -> camera (OpenCV) transform."""
        R = self.rotation_world_from_camera
        T = np.eye(4)
        T[:3, :3] = R.T
        T[:3, 3] = -R.T @ self.position
        return T

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """(..., 3) world points -> (..., 2) pixel coordinates (u, v)."""
        pts = np.asarray(points_world, dtype=np.float64)
        cam = pts @ self.extrinsics[:3, :3].T + self.extrinsics[:3, 3]
        uvw = cam @ self.intrinsics.T
        return uvw[..., :2] / uvw[..., 2:3]
