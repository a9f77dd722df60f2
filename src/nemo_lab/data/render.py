"""Rendered video of the synthetic world, so OpenCV's flow runs on real texture and parallax.

Each frame: sky above the horizon; the ground plane with a procedural texture (stripes plus
0.5 m tiles of random grey) seen through the camera's ground homography; every vehicle in
front of the camera, far to near, as its projected box filled with a texture fixed to the box.
``python -m nemo_lab.data.render --out DIR [--seed S] [--video I]`` writes one video as
``video.mp4`` (or ``frames/``), ``tracks.csv`` and ``imu.csv``: the inputs ``nemo_lab.predict``
and ``nemo_lab.data.flow`` take.
"""

from __future__ import annotations

import argparse
import csv
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np

from nemo_lab.data.recording import Recording
from nemo_lab.data.synthetic import Scene, WorldConfig, generate_with_scene
from nemo_lab.flow import DenseFlow, FlowConfig, track_flow

SKY = 200
RENDER_FLOW = FlowConfig(method="dis", dis_preset="medium", downscale=1.0)


def _tile_noise(ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
    """A fixed pseudo-random grey per integer tile (hash of its coordinates)."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663)
    return ((h % 251 + 251) % 251).astype(np.float32) / 250.0


def render_frames(scene: Scene, video: int, scale: float) -> Iterator[np.ndarray]:
    """Grey uint8 frames (scale * H, scale * W) of one video of the scene."""
    cam = scene.cfg.camera
    width, height = round(cam.width * scale), round(cam.height * scale)
    focal, cx, cy = cam.focal_px * scale, cam.width * scale / 2, cam.height * scale / 2
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    below = v > cy + 0.5
    depth = np.where(below, cam.mount_height_m * focal / np.maximum(v - cy, 1e-6), np.inf)
    lateral = np.where(below, (u - cx) * depth / focal, 0.0)  # metres to the right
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
    result = []
    for v, rec in enumerate(recordings):
        flows = rendered_track_flow(scene, v, rec, scene.cfg.render_scale)
        tracks = tuple(replace(t, flow=f) for t, f in zip(rec.tracks, flows, strict=True))
        result.append(replace(rec, tracks=tracks))
    return result


def write_video_inputs(
    cfg: WorldConfig, video: int, out: str | Path, scale: float, as_frames: bool = False
) -> dict[str, Path]:
    """One synthetic video as a user would bring it: video file, tracks CSV, IMU CSV."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    recordings, scene = generate_with_scene(cfg)
    rec = recordings[video]
    width, height = round(cfg.camera.width * scale), round(cfg.camera.height * scale)
    paths = {"tracks": out / "tracks.csv", "imu": out / "imu.csv"}
    if as_frames:
        paths["video"] = out / "frames"
        paths["video"].mkdir(exist_ok=True)
        for t, frame in enumerate(render_frames(scene, video, scale)):
            cv2.imwrite(str(paths["video"] / f"{t:06d}.png"), frame)
    else:
        paths["video"] = out / "video.mp4"
        writer = cv2.VideoWriter(
            str(paths["video"]), cv2.VideoWriter_fourcc(*"mp4v"), 1.0 / cfg.dt, (width, height)
        )
        for frame in render_frames(scene, video, scale):
            writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
        writer.release()
    with paths["tracks"].open("w", newline="") as handle:
        rows = csv.writer(handle)
        rows.writerow(["frame", "track_id", "x1", "y1", "x2", "y2"])
        for i, track in enumerate(rec.tracks):
            for frame, box in zip(track.frame_ids, track.boxes * scale, strict=True):
                rows.writerow([int(frame), i, *(f"{b:.2f}" for b in box)])
    with paths["imu"].open("w", newline="") as handle:
        rows = csv.writer(handle)
        rows.writerow(["frame_id", "speed_mps", "yaw_rate_rps"])
        for frame, (speed, yaw_rate) in zip(rec.frame_ids, rec.ego_imu, strict=True):
            rows.writerow([int(frame), f"{speed:.4f}", f"{yaw_rate:.5f}"])
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Render one synthetic video with its CSVs.")
    parser.add_argument("--out", required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--videos", type=int, default=8, help="size of the world to draw from")
    parser.add_argument("--video", type=int, default=0, help="which video of the world")
    parser.add_argument("--scale", type=float, default=0.25, help="of 1920 x 1200")
    parser.add_argument("--frames", action="store_true", help="write PNG frames, not MP4")
    args = parser.parse_args(argv)
    cfg = WorldConfig(videos=args.videos, seed=args.seed)
    paths = write_video_inputs(cfg, args.video, args.out, args.scale, args.frames)
    print("wrote " + ", ".join(f"{k}: {v}" for k, v in paths.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
