"""The pinhole camera on the ego vehicle: world <-> camera frames, projection and back-projection,
and the 3D corners of a vehicle box. Shared by the world (boxes, motion field) and the renderer."""

from __future__ import annotations

import numpy as np

from nemo_lab.data.synthetic.config import CameraConfig


def box_corners(pos: np.ndarray, heading: np.ndarray, size: np.ndarray) -> np.ndarray:
    """World corners (..., 8, 3) of boxes at pos (..., 2), heading (...), size (..., 3)."""
    sl = np.array([1, 1, -1, -1, 1, 1, -1, -1], float) / 2
    sw = np.array([1, -1, 1, -1, 1, -1, 1, -1], float) / 2
    sh = np.array([0, 0, 0, 0, 1, 1, 1, 1], float)
    length, width, height = size[..., 0:1], size[..., 1:2], size[..., 2:3]
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    dx, dy = sl * length, sw * width
    x = pos[..., 0:1] + c * dx - s * dy
    y = pos[..., 1:2] + s * dx + c * dy
    return np.stack([x, y, np.broadcast_to(sh * height, x.shape)], axis=-1)


def world_to_camera(
    points: np.ndarray, ego_pos: np.ndarray, ego_heading: np.ndarray, cam: CameraConfig
) -> np.ndarray:
    """World points (..., 3) -> camera frame (..., 3): X right, Y down, Z forward."""
    dx = points[..., 0] - ego_pos[..., 0]
    dy = points[..., 1] - ego_pos[..., 1]
    c, s = np.cos(ego_heading), np.sin(ego_heading)
    forward = c * dx + s * dy
    left = -s * dx + c * dy
    return np.stack([-left, cam.mount_height_m - points[..., 2], forward], axis=-1)


def camera_to_world(
    points: np.ndarray, ego_pos: np.ndarray, ego_heading: np.ndarray, cam: CameraConfig
) -> np.ndarray:
    forward, left = points[..., 2], -points[..., 0]
    c, s = np.cos(ego_heading), np.sin(ego_heading)
    x = ego_pos[..., 0] + c * forward - s * left
    y = ego_pos[..., 1] + s * forward + c * left
    return np.stack([x, y, cam.mount_height_m - points[..., 1]], axis=-1)


def project(points: np.ndarray, cam: CameraConfig) -> np.ndarray:
    z = np.maximum(points[..., 2], 1e-6)
    u = cam.focal_px * points[..., 0] / z + cam.width / 2
    v = cam.focal_px * points[..., 1] / z + cam.height / 2
    return np.stack([u, v], axis=-1)


def unproject(uv: np.ndarray, depth: np.ndarray, cam: CameraConfig) -> np.ndarray:
    x = (uv[..., 0] - cam.width / 2) * depth / cam.focal_px
    y = (uv[..., 1] - cam.height / 2) * depth / cam.focal_px
    return np.stack([x, y, np.broadcast_to(depth, x.shape)], axis=-1)


def scaled(cam: CameraConfig, scale: float) -> CameraConfig:
    """The same camera for images resized by ``scale`` (focal length and image size scale)."""
    return CameraConfig(
        cam.width * scale, cam.height * scale, cam.focal_px * scale, cam.mount_height_m
    )


def ground_depth(v: np.ndarray, cam: CameraConfig) -> np.ndarray:
    """Depth (m) of the flat ground seen at image row ``v`` below the horizon."""
    return cam.mount_height_m * cam.focal_px / np.maximum(v - cam.height / 2, 1e-6)
