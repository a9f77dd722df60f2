"""One synthetic video as a user would bring it: a video file (or PNG frames), a tracks CSV and
an IMU CSV, the inputs of ``predict`` and of building a dataset from a video."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import cv2

from nemo_lab.core.files import atomic_path, atomic_write_text
from nemo_lab.core.outputs import guard_output
from nemo_lab.data.synthetic.config import WorldConfig
from nemo_lab.data.synthetic.generate import generate_with_scene
from nemo_lab.data.synthetic.render import render_frames

DEMO_FILES = {"video.mp4", "frames", "tracks.csv", "imu.csv"}


def _is_demo(folder: Path) -> bool:
    """Whether ``folder`` holds only what an earlier demo wrote (so it may be written again)."""
    return {p.name for p in folder.iterdir()} <= DEMO_FILES


def write_video_inputs(
    cfg: WorldConfig, video: int, out: str | Path, scale: float, as_frames: bool = False
) -> dict[str, Path]:
    """One synthetic video as a user would bring it: video file, tracks CSV, IMU CSV."""
    out = guard_output(out, replaceable=_is_demo)
    out.mkdir(parents=True, exist_ok=True)
    recordings, scene = generate_with_scene(cfg)
    rec = recordings[video]
    width, height = round(cfg.camera.width * scale), round(cfg.camera.height * scale)
    paths = {"tracks": out / "tracks.csv", "imu": out / "imu.csv"}
    if as_frames:
        paths["video"] = out / "frames"
        paths["video"].mkdir(exist_ok=True)
        for t, frame in enumerate(render_frames(scene, video, scale)):
            with atomic_path(paths["video"] / f"{t:06d}.png") as tmp:
                cv2.imwrite(str(tmp), frame)
    else:
        paths["video"] = out / "video.mp4"
        with atomic_path(paths["video"]) as tmp:
            fourcc = cv2.VideoWriter_fourcc(*"mp4v")
            writer = cv2.VideoWriter(str(tmp), fourcc, 1.0 / cfg.dt, (width, height))
            for frame in render_frames(scene, video, scale):
                writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
            writer.release()
    tracks = [["frame", "track_id", "x1", "y1", "x2", "y2"]]
    for i, track in enumerate(rec.tracks):
        for frame, box in zip(track.frame_ids, track.boxes * scale, strict=True):
            tracks.append([int(frame), i, *(f"{b:.2f}" for b in box)])
    imu = [["frame_id", "speed_mps", "yaw_rate_rps"]]
    for frame, (speed, yaw_rate) in zip(rec.frame_ids, rec.ego_imu, strict=True):
        imu.append([int(frame), f"{speed:.4f}", f"{yaw_rate:.5f}"])
    for key, rows in (("tracks", tracks), ("imu", imu)):
        text = io.StringIO()
        csv.writer(text).writerows(rows)
        atomic_write_text(paths[key], text.getvalue())
    return paths
