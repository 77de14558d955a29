"""Simulator-agnostic forward and inverse kinematics of a serial URDF chain (the Panda arm).

Both backends turn an end-effector target into joint targets with *this* IK, so the two
simulators receive identical joint commands and differ only in how their physics tracks them.
The IK is damped least squares on the 6-D pose error (position + orientation, the gripper
pointing straight down), warm-started from the current joint positions, with a small pull
towards a rest posture in the arm's null space so the elbow does not drift between episodes.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # np.cross is generic over axes and ~10x slower for one pair of 3-vectors (hot path: every step)
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _axis_angle(axis: np.ndarray, angle: float) -> np.ndarray:
    x, y, z = axis
    c, s, C = np.cos(angle), np.sin(angle), 1 - np.cos(angle)
    return np.array(
        [
            [c + x * x * C, x * y * C - z * s, x * z * C + y * s],
            [y * x * C + z * s, c + y * y * C, y * z * C - x * s],
            [z * x * C - y * s, z * y * C + x * s, c + z * z * C],
        ]
    )


@dataclass(frozen=True)
class _Joint:
    name: str
    kind: str  # revolute | fixed
    origin: np.ndarray  # 4x4 parent->joint
    axis: np.ndarray
    lower: float
    upper: float

    @property
    def is_z_axis(self) -> bool:
        return self.axis[0] == 0.0 and self.axis[1] == 0.0 and self.axis[2] == 1.0


class SerialChain:
    """The joints from ``base_link`` to ``tip_link`` of a URDF, for FK, Jacobians and IK."""

    def __init__(self, urdf_path: str | Path, base_link: str, tip_link: str):
        root = ET.parse(urdf_path).getroot()
        by_child = {j.find("child").get("link"): j for j in root.findall("joint")}
        chain: list[_Joint] = []
        link = tip_link
        while link != base_link:
            if link not in by_child:
                raise ValueError(f"{urdf_path}: no joint chain from {base_link!r} to {tip_link!r}")
            j = by_child[link]
            origin = j.find("origin")
            xyz = np.array([float(v) for v in (origin.get("xyz", "0 0 0") if origin is not None else "0 0 0").split()])
            rpy = [float(v) for v in (origin.get("rpy", "0 0 0") if origin is not None else "0 0 0").split()]
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = _rpy_matrix(*rpy), xyz
            axis_el, limit = j.find("axis"), j.find("limit")
            axis = np.array([float(v) for v in axis_el.get("xyz").split()]) if axis_el is not None else np.zeros(3)
            kind = j.get("type")
            if kind not in ("revolute", "fixed", "continuous"):
                raise ValueError(f"{urdf_path}: joint {j.get('name')!r} of type {kind!r} in the arm chain")
            lower = float(limit.get("lower", -np.pi)) if limit is not None else -np.pi
            upper = float(limit.get("upper", np.pi)) if limit is not None else np.pi
            chain.append(_Joint(j.get("name"), "fixed" if kind == "fixed" else "revolute", T, axis, lower, upper))
            link = j.find("parent").get("link")
        self.joints = chain[::-1]
        self.active = [j for j in self.joints if j.kind == "revolute"]
        self.joint_names = [j.name for j in self.active]
        self.lower = np.array([j.lower for j in self.active])
        self.upper = np.array([j.upper for j in self.active])

    def forward(self, q: np.ndarray, base: np.ndarray | None = None) -> tuple[np.ndarray, list[np.ndarray]]:
        """Tip pose (4x4, world frame if ``base`` is the base's 4x4 pose) and each active joint's frame."""
        T = np.eye(4) if base is None else base.copy()
        frames = []
        qi = 0
        for j in self.joints:
            T = T @ j.origin
            if j.kind == "revolute":
                frames.append(T)
                c, s = np.cos(q[qi]), np.sin(q[qi])
                if j.is_z_axis:  # every Panda joint: a rotation about local z is two column mixes
                    T = T.copy()
                    x_col, y_col = T[:3, 0].copy(), T[:3, 1].copy()
                    T[:3, 0] = c * x_col + s * y_col
                    T[:3, 1] = -s * x_col + c * y_col
                else:
                    R = np.eye(4)
                    R[:3, :3] = _axis_angle(j.axis, q[qi])
                    T = T @ R
                qi += 1
        return T, frames

    def jacobian(self, q: np.ndarray, base: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Tip pose and its 6xN geometric Jacobian (linear rows first)."""
        tip, frames = self.forward(q, base)
        J = np.zeros((6, len(self.active)))
        for i, (F, j) in enumerate(zip(frames, self.active)):
            w = F[:3, :3] @ j.axis
            J[:3, i] = _cross(w, tip[:3, 3] - F[:3, 3])
            J[3:, i] = w
        return tip, J

    def inverse(
        self,
        target_pos: np.ndarray,
        target_rot: np.ndarray,
        q_init: np.ndarray,
        base: np.ndarray | None = None,
        q_rest: np.ndarray | None = None,
        iterations: int = 8,
        damping: float = 1e-2,
        rest_gain: float = 0.05,
        tolerance_m: float = 1e-5,
    ) -> np.ndarray:
        """Joint positions placing the tip at ``target_pos`` with rotation ``target_rot`` (DLS)."""
        q = np.clip(np.asarray(q_init, dtype=np.float64).copy(), self.lower, self.upper)
        eye = np.eye(6)
        for _ in range(iterations):
            tip, J = self.jacobian(q, base)
            err_p = target_pos - tip[:3, 3]
            R_err = target_rot @ tip[:3, :3].T
            err_r = 0.5 * np.array([R_err[2, 1] - R_err[1, 2], R_err[0, 2] - R_err[2, 0], R_err[1, 0] - R_err[0, 1]])
            err = np.concatenate([err_p, err_r])
            if np.linalg.norm(err_p) < tolerance_m and np.linalg.norm(err_r) < 1e-4:
                break
            JJt = J @ J.T + (damping**2) * eye
            J_pinv = J.T @ np.linalg.inv(JJt)
            dq = J_pinv @ err
            if q_rest is not None:
                null = np.eye(len(q)) - J_pinv @ J
                dq += null @ (rest_gain * (q_rest - q))
            q = np.clip(q + dq, self.lower, self.upper)
        return q


def pose_matrix(position, rotation=None) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = position
    if rotation is not None:
        T[:3, :3] = rotation
    return T


# The gripper points straight down (tool z axis = -world z), fingers along world y.
GRIPPER_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
