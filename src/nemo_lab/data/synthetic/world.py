"""The synthetic world assembled: simulate the drives, see every vehicle through the camera, keep
the runs where it is visible as tracks, attach the sensors' readings. Deterministic for a config."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from nemo_lab.data.recording import Recording, Track
from nemo_lab.data.synthetic.camera import box_corners, project, world_to_camera
from nemo_lab.data.synthetic.config import BEHAVIOURS, MANOEUVRES, WorldConfig
from nemo_lab.data.synthetic.dynamics import AgentPaths, EgoPath, simulate_agents, simulate_ego
from nemo_lab.data.synthetic.sensors import odometry, roi_motion_field


def visible_runs(mask: np.ndarray, min_length: int) -> list[tuple[int, int]]:
    """Maximal runs [start, stop) of True in a 1-D mask that are at least ``min_length`` long."""
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(a, b) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a >= min_length]


@dataclass
class Scene:
    """The simulated world before it is turned into recordings (the renderer draws from it)."""

    cfg: WorldConfig
    lengths: np.ndarray  # (V,) frames per video
    ego: EgoPath
    agents: AgentPaths
    raw_boxes: np.ndarray  # (V, A, S, 4) projected box bounds, unclipped, px
    in_front: np.ndarray  # (V, A, S) every corner at least 3 m in front of the camera


def simulate(cfg: WorldConfig) -> tuple[list[Recording], Scene]:
    """The recordings (analytic flow) and the scene (ego and agents over time) they come from."""
    rng = np.random.default_rng(cfg.seed)
    cam = cfg.camera
    steps = cfg.max_frames
    lengths = rng.integers(cfg.min_frames, cfg.max_frames + 1, cfg.videos)
    ego = simulate_ego(cfg, rng, steps + 40)
    agents = simulate_agents(cfg, rng, ego, steps)
    ego_pos, ego_head = ego.pos[:, :steps], ego.heading[:, :steps]
    corners = box_corners(agents.pos, agents.heading, agents.size[:, :, None, :])  # V,A,S,8,3
    cam_pts = world_to_camera(
        corners, ego_pos[:, None, :, None, :], ego_head[:, None, :, None], cam
    )
    in_front = np.all(cam_pts[..., 2] > 3.0, axis=-1)
    uv = project(cam_pts, cam)
    raw = np.concatenate([uv.min(axis=-2), uv.max(axis=-2)], axis=-1)  # V,A,S,4
    clipped = np.stack(
        [
            np.clip(raw[..., 0], 0, cam.width),
            np.clip(raw[..., 1], 0, cam.height),
            np.clip(raw[..., 2], 0, cam.width),
            np.clip(raw[..., 3], 0, cam.height),
        ],
        axis=-1,
    )
    area = lambda b: np.maximum(b[..., 2] - b[..., 0], 0) * np.maximum(b[..., 3] - b[..., 1], 0)  # noqa: E731
    inside = area(clipped) / np.maximum(area(raw), 1e-9)
    centre_depth = world_to_camera(
        np.concatenate(
            [agents.pos, agents.size[:, :, None, 2:3] / 2 * np.ones_like(agents.pos[..., :1])], -1
        ),
        ego_pos[:, None],
        ego_head[:, None],
        cam,
    )[..., 2]
    visible = (
        in_front
        & (inside > 0.6)
        & (clipped[..., 3] - clipped[..., 1] >= cfg.min_box_height_px)
        & (clipped[..., 2] - clipped[..., 0] >= 0.5 * cfg.min_box_height_px)
        & (centre_depth < cfg.max_distance_m)
    )
    recordings = []
    for v in range(cfg.videos):
        n = int(lengths[v])
        imu, orb = odometry(cfg, rng, ego, v, n)
        tracks = []
        for a in range(cfg.agents_per_video):
            for run, (start, stop) in enumerate(
                visible_runs(visible[v, a, :n], cfg.min_track_frames)
            ):
                frames = np.arange(start, stop)
                boxes = clipped[v, a, start:stop]
                flow = roi_motion_field(
                    boxes, centre_depth[v, a, start:stop], ego, agents, v, a, frames, cam
                )
                flow = (flow + rng.normal(0, cfg.flow_noise_px, flow.shape)).astype(np.float32)
                behaviour = BEHAVIOURS[int(agents.behaviour[v, a])]
                tracks.append(
                    Track(
                        f"{a:02d}_{run}_{behaviour}",
                        frames.astype(np.int64),
                        boxes.astype(np.float64),
                        flow,
                        behaviour,
                    )
                )
        recordings.append(
            Recording(
                video_id=f"video_{v:04d}_{MANOEUVRES[int(ego.manoeuvre[v])]}",
                frame_ids=np.arange(n, dtype=np.int64),
                ego_imu=imu,
                ego_orb=orb,
                image_size=(cam.width, cam.height),
                dt=cfg.dt,
                tracks=tuple(tracks),
            )
        )
    return recordings, Scene(cfg, lengths, ego, agents, raw, in_front)
