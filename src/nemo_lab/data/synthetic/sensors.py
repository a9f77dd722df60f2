"""What the car's sensors report: IMU odometry (true speed and yaw rate plus noise), monocular
ORB-style odometry (unit translation, rotation noise, association spikes) and the image motion
field of each box region (the analytic optical flow)."""

from __future__ import annotations

import numpy as np

from nemo_lab.data.recording import FLOW_GRID
from nemo_lab.data.synthetic.camera import camera_to_world, project, unproject, world_to_camera
from nemo_lab.data.synthetic.config import CameraConfig, WorldConfig
from nemo_lab.data.synthetic.dynamics import AgentPaths, EgoPath


def roi_motion_field(
    boxes: np.ndarray,
    depth: np.ndarray,
    ego: EgoPath,
    agents: AgentPaths,
    v: int,
    a: int,
    frames: np.ndarray,
    cam: CameraConfig,
) -> np.ndarray:
    """Motion field (T, 5, 5, 2) of the box region between frame t-1 and t, on a 5 x 5 grid.

    Each grid cell's centre is back-projected at the object's depth, carried rigidly with the
    object from t to t-1 and projected with the camera of t-1; flow = position at t minus
    position at t-1. Both the ego's rotation and translation and the object's motion show.
    """
    grid = (np.arange(FLOW_GRID) + 0.5) / FLOW_GRID
    gx, gy = np.meshgrid(grid, grid)  # (5, 5), row = y
    u = boxes[:, None, None, 0] + gx * (boxes[:, None, None, 2] - boxes[:, None, None, 0])
    w = boxes[:, None, None, 1] + gy * (boxes[:, None, None, 3] - boxes[:, None, None, 1])
    uv = np.stack([u, w], axis=-1)  # (T, 5, 5, 2)
    prev = np.maximum(frames - 1, 0)
    cam_pts = unproject(uv, depth[:, None, None], cam)
    e_pos, e_head = ego.pos[v, frames][:, None, None], ego.heading[v, frames][:, None, None]
    world = camera_to_world(cam_pts, e_pos, e_head, cam)
    a_pos, a_head = (
        agents.pos[v, a, frames][:, None, None],
        agents.heading[v, a, frames][:, None, None],
    )
    p_pos, p_head = agents.pos[v, a, prev][:, None, None], agents.heading[v, a, prev][:, None, None]
    rel = world[..., :2] - a_pos
    c, s = np.cos(p_head - a_head), np.sin(p_head - a_head)
    moved = np.stack([c * rel[..., 0] - s * rel[..., 1], s * rel[..., 0] + c * rel[..., 1]], -1)
    world_prev = np.concatenate([p_pos + moved, world[..., 2:]], axis=-1)
    uv_prev = project(
        world_to_camera(
            world_prev, ego.pos[v, prev][:, None, None], ego.heading[v, prev][:, None, None], cam
        ),
        cam,
    )
    flow = uv - uv_prev
    flow[frames == 0] = 0.0
    return flow


def odometry(
    cfg: WorldConfig, rng: np.random.Generator, ego: EgoPath, v: int, n: int
) -> tuple[np.ndarray, np.ndarray]:
    speed, yaw_rate = ego.speed[v, :n], ego.yaw_rate[v, :n]
    imu = np.stack(
        [
            np.maximum(speed + rng.normal(0, cfg.imu_speed_noise_mps, n), 0.0),
            yaw_rate + rng.normal(0, cfg.imu_yaw_rate_noise_rps, n),
        ],
        axis=-1,
    )
    d_yaw = yaw_rate * cfg.dt + rng.normal(0, cfg.orb_yaw_noise_rad, n)
    spikes = rng.random(n) < cfg.orb_spike_probability
    d_yaw = (
        d_yaw + spikes * rng.choice([-1.0, 1.0], n) * rng.uniform(0.3, 1.0, n) * cfg.orb_spike_rad
    )
    # Camera translation from t-1 to t in the camera frame of t-1 (x right, z forward), unit
    # length: monocular odometry knows the direction of travel, not the distance. When standing
    # still the direction is noise.
    chord = yaw_rate * cfg.dt / 2
    direction = np.stack([-np.sin(chord), np.cos(chord)], axis=-1)
    direction = direction + rng.normal(0, cfg.orb_translation_noise, (n, 2))
    still = speed < 0.3
    direction[still] = rng.normal(0, 1.0, (int(still.sum()), 2))
    direction /= np.maximum(np.linalg.norm(direction, axis=-1, keepdims=True), 1e-9)
    orb = np.column_stack([d_yaw, direction])
    orb[0] = 0.0
    return imu, orb
