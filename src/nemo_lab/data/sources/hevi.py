"""HEV-I in the public FOL code's layout, plus the per-video IMU odometry NEMO added.

::

    ROOT/<video>/imu.csv            header ``frame_id,speed_mps,yaw_rate_rps``; one row per frame
    ROOT/<video>/tracks/<id>.pkl    dict: frame_id (T,), bbox (T, 4) normalised [cx, cy, w, h],
                                    flow (T, 5, 5, 2) px/frame, ego_motion (T, 3) ORB-SLAM2
                                    [yaw, x, z] pose of each frame (monocular, up to scale)

Pickles are read through the restricted unpickler (no code runs). The image size is not in the
files: it comes from config (1280 x 640 in the public FOL code, 1920 x 1200 in the paper).
ORB odometry becomes per-step (yaw change, unit translation in the previous camera frame),
differenced within each track as the FOL code does: a step between two frames one track holds
does not depend on where that track's poses start, so tracks whose poses have different origins
give the same steps. A frame no track holds together with its previous one has no step and holds
zeros (a video whose tracks carry no ``ego_motion`` has no ORB odometry at all). Tracks that
disagree on a step are logged and the first in name order is kept.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import list_folder
from nemo_lab.core.geometry import cxcywh_to_xyxy, wrap_angle
from nemo_lab.data.recording import (
    FILE_OVERHEAD_BYTES,
    TRACK_BYTES_PER_FRAME,
    Recording,
    Track,
    check_geometry,
    check_recording,
    check_track,
)
from nemo_lab.data.sources.arrays import numeric
from nemo_lab.data.sources.layouts import is_hevi, layout_hint
from nemo_lab.data.sources.safe_pickle import load_restricted_pickle
from nemo_lab.data.sources.tables import read_imu_csv
from nemo_lab.data.yaw_sign import warn_if_yaw_against_image

log = logging.getLogger(__name__)
ORB_AGREEMENT = 1e-6  # two tracks' steps at one frame differing more: their poses disagree


@dataclass
class HeviConfig:
    """``data.hevi``: the image geometry and frame interval, which the files do not hold."""

    image_width: int = 1280
    image_height: int = 640
    dt: float = 0.1


def _orb_steps(poses: np.ndarray) -> np.ndarray:
    """Absolute [yaw, x, z] poses (N, 3) -> per-step (d_yaw, unit x, unit z) (N, 3)."""
    d_yaw = wrap_angle(np.diff(poses[:, 0]))
    step = np.diff(poses[:, 1:], axis=0)
    yaw = poses[:-1, 0]
    c, s = np.cos(yaw), np.sin(yaw)
    local = np.column_stack([c * step[:, 0] - s * step[:, 1], s * step[:, 0] + c * step[:, 1]])
    norm = np.linalg.norm(local, axis=1, keepdims=True)
    local = np.where(norm > 1e-9, local / np.maximum(norm, 1e-9), 0.0)
    return np.vstack([np.zeros((1, 3)), np.column_stack([d_yaw, local])])


def _read_track(
    path: Path, frame_ids: np.ndarray, image_size: tuple[int, int]
) -> tuple[Track, np.ndarray | None]:
    """One FOL track pickle: the track in pixels and its ORB poses (or None)."""
    limit = frame_ids.size * TRACK_BYTES_PER_FRAME + FILE_OVERHEAD_BYTES
    payload = load_restricted_pickle(path, limit)
    if not isinstance(payload, dict):
        raise DataError(str(path), "pickle", f"holds a {type(payload).__name__}", "a dict")
    for key in ("frame_id", "bbox"):
        if key not in payload:
            raise DataError(str(path), key, "missing", "FOL keys frame_id, bbox, flow")
    frames = numeric(payload["frame_id"], str(path), "frame_id", integer=True).reshape(-1)
    bbox = numeric(payload["bbox"], str(path), "bbox")
    if bbox.shape != (frames.size, 4):
        raise DataError(str(path), "bbox", f"shape {bbox.shape}", f"({frames.size}, 4) cx cy w h")
    flow = payload.get("flow")
    flow = None if flow is None else numeric(flow, str(path), "flow").astype(np.float32)
    width, height = image_size
    scale = np.array([width, height, width, height], dtype=np.float64)
    track = Track(path.stem, frames, cxcywh_to_xyxy(bbox * scale), flow)
    check_track(track, frame_ids, str(path), image_size)
    motion = None
    if "ego_motion" in payload:
        motion = numeric(payload["ego_motion"], str(path), "ego_motion")
        if motion.shape != (frames.size, 3) or not np.all(np.isfinite(motion)):
            raise DataError(
                str(path),
                "ego_motion",
                f"shape {motion.shape} or non-finite",
                f"({frames.size}, 3) finite [yaw, x, z]",
            )
    return track, motion


def _video_orb(
    frame_ids: np.ndarray, motions: list[tuple[Track, np.ndarray]], source: str
) -> np.ndarray:
    """The video's per-step ORB odometry (F, 3) from its tracks' poses, each track differenced
    over the frames it holds with their previous frame; the first track holding a step gives it."""
    orb = np.zeros((frame_ids.size, 3))
    giver = np.full(frame_ids.size, -1)  # which track gave each frame's step
    worst = None  # the largest disagreement: (by how much, its row, the later track)
    for number, (track, poses) in enumerate(motions):
        rows, follows = track.step_rows(frame_ids)  # a gap in the track: no step across it
        steps = _orb_steps(poses)[1:][follows]
        new = giver[rows] < 0
        orb[rows[new]], giver[rows[new]] = steps[new], number
        gaps = np.abs(orb[rows] - steps).max(1, initial=0.0)
        if gaps.size and (worst is None or gaps.max() > worst[0]):
            worst = (float(gaps.max()), int(rows[gaps.argmax()]), track.track_id)
    if worst is not None and worst[0] > ORB_AGREEMENT:
        gap, row, later = worst
        kept = motions[giver[row]][0].track_id
        log.warning(
            "%s: tracks %s and %s disagree on the ORB step at frame %d by %.3g (%s's is kept)",
            source,
            kept,
            later,
            int(frame_ids[row]),
            gap,
            kept,
        )
    return orb


def read_hevi_video(
    video_dir: Path, image_size: tuple[int, int], dt: float, drop_bad_tracks: bool = False
) -> Recording:
    frame_ids, imu = read_imu_csv(video_dir / "imu.csv")
    tracks, motions, dropped = [], [], []
    for path in list_folder(video_dir / "tracks", "tracks", (".pkl",)):
        try:
            track, motion = _read_track(path, frame_ids, image_size)
        except DataError as err:
            if not drop_bad_tracks:
                raise
            dropped.append(str(err))
            continue
        tracks.append(track)
        if motion is not None:
            motions.append((track, motion))
    if dropped:
        log.warning(
            "dropped %d bad track file(s) of %s; first: %s", len(dropped), video_dir, dropped[0]
        )
    orb = _video_orb(frame_ids, motions, str(video_dir)) if motions else None
    rec = Recording(video_dir.name, frame_ids, imu, orb, image_size, dt, tuple(tracks))
    check_recording(rec, source=str(video_dir))
    warn_if_yaw_against_image(rec, str(video_dir / "imu.csv"))
    return rec


def read_hevi(root: str | Path, cfg: Any, drop_bad_tracks: bool = False) -> tuple[Recording, ...]:
    """Every video folder under ``root``; ``cfg`` holds image_width, image_height, dt."""
    check_geometry("data.hevi", (cfg.image_width, cfg.image_height), cfg.dt)
    root = Path(root)
    if not root.is_dir():
        raise DataError(str(root), "data.root", "no such folder", "an HEV-I folder")
    videos = list_folder(root, "videos", dirs=True)
    if not videos:
        raise DataError(
            str(root),
            "videos",
            "the folder holds no video folders",
            "a folder per video" + layout_hint(root, "hevi"),
        )
    if not is_hevi(root):
        raise DataError(
            str(videos[0]),
            "imu.csv, tracks/",
            "missing",
            "the FOL layout's imu.csv and tracks/ in every video folder"
            + layout_hint(root, "hevi"),
        )
    size = (int(cfg.image_width), int(cfg.image_height))
    return tuple(read_hevi_video(v, size, float(cfg.dt), drop_bad_tracks) for v in videos)
