"""Rendered video of the synthetic world, so OpenCV's flow runs on real texture and parallax.

Each frame: sky above the horizon; the ground plane with a procedural texture (stripes plus
0.5 m tiles of random grey) seen through the camera's ground homography; every vehicle in
front of the camera, far to near, as its projected box filled with a texture fixed to the box.
Ground points are back-projected with the camera module's ``unproject`` (depth from the
ground homography), so the renderer and the world share one camera model.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

from nemo_lab.data.recording import Recording
from nemo_lab.data.synthetic.camera import ground_depth, scaled, unproject
from nemo_lab.data.synthetic.world import Scene
from nemo_lab.data.video import DenseFlow, FlowConfig, track_flow

SKY = 200
RENDER_FLOW = FlowConfig(method="dis", dis_preset="medium", downscale=1.0)


def _tile_noise(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """A fixed pseudo-random grey per integer tile (hash of its coordinates)."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663)
    return ((h % 251 + 251) % 251).astype(np.float32) / 250.0


def render_frames(scene: Scene, video: int, scale: float) -> Iterator[np.ndarray]:
    """Grey uint8 frames (scale * H, scale * W) of one video of the scene."""
    cam = scaled(scene.cfg.camera, scale)
    width, height = round(cam.width), round(cam.height)
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    below = v > cam.height / 2 + 0.5
    depth = np.where(below, ground_depth(v, cam), np.inf)
    lateral = np.where(below, unproject(np.stack([u, v], -1), depth, cam)[..., 0], 0.0)  # right
    fade = np.clip(1.0 - depth / 120.0, 0.0, 1.0)
    ego, agents = scene.ego, scene.agents
    order = np.arange(agents.pos.shape[1])
    for t in range(int(scene.lengths[video])):
        x0, y0 = ego.pos[video, t]
        psi = ego.heading[video, t]
        c, s = np.cos(psi), np.sin(psi)
        forward = np.where(below, depth, 0.0)
        wx = x0 + c * forward + s * lateral
        wy = y0 + s * forward - c * lateral
        texture = (
            0.45
            + 0.25 * _tile_noise(np.floor(wx * 2), np.floor(wy * 2))
            + 0.15 * np.sin(wx * 1.7) * np.sin(wy * 2.3)
        )
        ground = 60 + 150 * (texture * fade + 0.5 * (1 - fade))
        image = np.where(below, ground, SKY).astype(np.float32)
        boxes = scene.raw_boxes[video, :, t] * scale
        visible = scene.in_front[video, :, t]
        centre = agents.pos[video, :, t] - ego.pos[video, t]
        dist = np.hypot(centre[:, 0], centre[:, 1])
        for a in order[visible][np.argsort(-dist[visible])]:
            x1, y1, x2, y2 = boxes[a]
            ix1, iy1 = max(int(np.floor(x1)), 0), max(int(np.floor(y1)), 0)
            ix2, iy2 = min(int(np.ceil(x2)), width), min(int(np.ceil(y2)), height)
            if ix2 - ix1 < 2 or iy2 - iy1 < 2:
                continue
            bu = (u[iy1:iy2, ix1:ix2] - x1) / max(x2 - x1, 1e-6)
            bv = (v[iy1:iy2, ix1:ix2] - y1) / max(y2 - y1, 1e-6)
            pattern = _tile_noise(np.floor(bu * 8) + 31 * a, np.floor(bv * 6) + 17 * a)
            image[iy1:iy2, ix1:ix2] = 30 + 170 * pattern * (0.7 + 0.3 * np.cos(bu * 9.0))
        yield np.clip(image, 0, 255).astype(np.uint8)


def rendered_track_flow(scene: Scene, video: int, rec: Recording, scale: float) -> list[np.ndarray]:
    """ROI-pooled OpenCV flow on the rendered frames, in full-resolution pixels."""
    frames = render_frames(scene, video, scale)
    return track_flow(frames, list(rec.tracks), DenseFlow(RENDER_FLOW), frame_scale=scale)


def with_rendered_flow(scene: Scene, recordings: list[Recording]) -> list[Recording]:
    """The same recordings with every track's flow from OpenCV on rendered frames."""
    scale = scene.cfg.render_scale
    return [
        rec.with_flow(rendered_track_flow(scene, v, rec, scale)) for v, rec in enumerate(recordings)
    ]
