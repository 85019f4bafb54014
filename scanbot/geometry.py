"""SE(3) helpers and the one equirectangular pixel <-> ray mapping every reader, writer and renderer uses.

Camera frame (docs/formats.md, "Panoramas"): x forward, y left, z up; a level camera at yaw psi has
``world_from_cam = [[R_z(psi), t], [0, 1]]``.

Equirectangular image of W x H pixels; pixel (row i, column j) has its centre at (j + 0.5, i + 0.5):
    azimuth   phi   = pi - 2 pi (j + 0.5) / W      (column W/2 looks along +x; to the right is clockwise)
    elevation theta = pi/2 - pi (i + 0.5) / H      (row 0 looks up)
    ray = (cos theta cos phi, cos theta sin phi, sin theta) in the camera frame.
"""

from __future__ import annotations

import numpy as np


def pixel_to_ray(i, j, width: int, height: int) -> np.ndarray:
    """Unit rays in the camera frame for pixel rows i and columns j (any shape, may be fractional
    pixel centres). Returns (..., 3) float64."""
    phi = np.pi - 2.0 * np.pi * (np.asarray(j, dtype=float) + 0.5) / width
    theta = 0.5 * np.pi - np.pi * (np.asarray(i, dtype=float) + 0.5) / height
    c = np.cos(theta)
    return np.stack([c * np.cos(phi), c * np.sin(phi), np.sin(theta)], axis=-1)


def ray_to_pixel(rays: np.ndarray, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame directions (..., 3) -> fractional (row i, column j), the inverse of pixel_to_ray."""
    rays = np.asarray(rays, dtype=float)
    n = np.linalg.norm(rays, axis=-1)
    phi = np.arctan2(rays[..., 1], rays[..., 0])
    theta = np.arcsin(np.clip(rays[..., 2] / np.where(n > 0, n, 1), -1, 1))
    j = np.mod((np.pi - phi) * width / (2 * np.pi) - 0.5, width)
    i = (0.5 * np.pi - theta) * height / np.pi - 0.5
    return i, j


def pixel_rays(width: int, height: int) -> np.ndarray:
    """(H, W, 3) float32 unit rays of every pixel centre, camera frame."""
    i, j = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
    return pixel_to_ray(i, j, width, height).astype(np.float32)


def rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = R_z(yaw) R_y(pitch) R_x(roll), the SDF/ROS fixed-axis convention."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    return rot_z(yaw) @ ry @ rx


def pose_matrix(rotation: np.ndarray, translation) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = rotation
    t[:3, 3] = translation
    return t


def level_pose(x: float, y: float, z: float, yaw: float = 0.0) -> np.ndarray:
    """world_from_cam of a level camera at (x, y, z) facing yaw."""
    return pose_matrix(rot_z(yaw), [x, y, z])


def invert(t: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform (a_from_b -> b_from_a)."""
    r = t[:3, :3]
    out = np.eye(4)
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ t[:3, 3]
    return out


def transform_points(a_from_b: np.ndarray, points_in_b: np.ndarray) -> np.ndarray:
    """(N, 3) points in frame b -> frame a."""
    return points_in_b @ a_from_b[:3, :3].T + a_from_b[:3, 3]


def rotation_angle_deg(r: np.ndarray) -> float:
    """Angle of a rotation matrix, degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1.0, 1.0))))
