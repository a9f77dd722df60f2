"""The canonical in-memory type of a recorded drive: every adapter produces it, every consumer
reads it.

Units and frames (see docs/DATA_LAYOUT.md):
- ``ego_imu[t] = (speed m/s, yaw rate rad/s)``, yaw rate positive when turning left.
- ``ego_orb[t] = (yaw change rad, x, z)``: the camera motion from frame t-1 to t, yaw about the
  camera's vertical axis (positive left), translation in the camera frame of t-1 (x right,
  z forward), unit length when the source is monocular (up to scale).
- boxes are ``x1, y1, x2, y2`` in pixels of the source image; flow is ROI-pooled optical flow
  (T, 5, 5, 2) in pixels per frame, ``flow[t]`` being the motion from frame t-1 to t.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from nemo_lab.core.errors import DataError

FLOW_GRID = 5


@dataclass(frozen=True)
class Track:
    """One vehicle seen in consecutive or gapped frames of a video."""

    track_id: str
    frame_ids: np.ndarray
    boxes: np.ndarray
    flow: np.ndarray | None = None
    category: str = "vehicle"

    def __len__(self) -> int:
        return int(self.frame_ids.shape[0])


@dataclass(frozen=True)
class Recording:
    """One video: per-frame ego odometry from two sources, and the tracks seen in it."""

    video_id: str
    frame_ids: np.ndarray
    ego_imu: np.ndarray
    ego_orb: np.ndarray
    image_size: tuple[int, int]
    dt: float
    tracks: tuple[Track, ...] = field(default_factory=tuple)
    ego_valid: np.ndarray | None = None
    """Per frame, False where the odometry is filled in rather than measured (frame 0 of
    differenced poses); ego windows never include such frames. None means all measured."""

    @property
    def has_flow(self) -> bool:
        return bool(self.tracks) and all(t.flow is not None for t in self.tracks)


def all_have_flow(recordings: Iterable[Recording]) -> bool:
    """Whether every track of every recording (that has tracks) carries ROI-pooled flow."""
    return all(rec.has_flow for rec in recordings if rec.tracks)


def _finite(source: str, name: str, array: np.ndarray) -> None:
    if not np.all(np.isfinite(array)):
        bad = np.argwhere(~np.isfinite(array))[0].tolist()
        raise DataError(source, name, f"non-finite value at index {bad}", "finite numbers")


def _increasing(source: str, name: str, frame_ids: np.ndarray) -> None:
    if frame_ids.ndim != 1:
        raise DataError(source, name, f"shape {frame_ids.shape}", "a 1-D array of frame ids")
    steps = np.diff(frame_ids)
    if np.any(steps <= 0):
        at = int(np.argmax(steps <= 0)) + 1
        raise DataError(
            source,
            name,
            f"frame ids not strictly increasing at position {at} "
            f"({int(frame_ids[at - 1])} then {int(frame_ids[at])})",
            "strictly increasing frame ids (no duplicates)",
        )


def _shape(source: str, name: str, array: np.ndarray, expected: tuple[int | None, ...]) -> None:
    ok = array.ndim == len(expected) and all(
        e is None or s == e for s, e in zip(array.shape, expected, strict=True)
    )
    if not ok:
        want = "(" + ", ".join("N" if e is None else str(e) for e in expected) + ")"
        raise DataError(source, name, f"shape {tuple(array.shape)}", f"shape {want}")


def check_track(track: Track, video_frames: np.ndarray, source: str) -> None:
    """Raise ``DataError`` unless the track is well formed and lies inside its video's frames."""
    _increasing(source, "frame_id", track.frame_ids)
    n = len(track)
    _shape(source, "bbox", track.boxes, (n, 4))
    _finite(source, "bbox", track.boxes)
    widths = track.boxes[:, 2] - track.boxes[:, 0]
    heights = track.boxes[:, 3] - track.boxes[:, 1]
    if np.any(widths <= 0) or np.any(heights <= 0):
        at = int(np.argmax((widths <= 0) | (heights <= 0)))
        raise DataError(
            source,
            "bbox",
            f"degenerate box {track.boxes[at].tolist()} at frame {int(track.frame_ids[at])}",
            "x2 > x1 and y2 > y1",
        )
    if track.flow is not None:
        _shape(source, "flow", track.flow, (n, FLOW_GRID, FLOW_GRID, 2))
        _finite(source, "flow", track.flow)
    missing = np.setdiff1d(track.frame_ids, video_frames)
    if missing.size:
        raise DataError(
            source,
            "frame_id",
            f"{missing.size} frame(s) the video has no ego odometry for, first {int(missing[0])}",
            f"frames within the video's {video_frames.size} odometry frames",
        )


def check_recording(rec: Recording, source: str | None = None) -> None:
    """Raise ``DataError`` naming file and field for the first problem found in ``rec``."""
    source = source or rec.video_id
    _increasing(source, "frame_id", rec.frame_ids)
    n = rec.frame_ids.shape[0]
    _shape(source, "imu", rec.ego_imu, (n, 2))
    _finite(source, "imu", rec.ego_imu)
    _shape(source, "orb", rec.ego_orb, (n, 3))
    _finite(source, "orb", rec.ego_orb)
    if rec.ego_valid is not None:
        _shape(source, "valid", rec.ego_valid, (n,))
        if rec.ego_valid.dtype != np.bool_:
            raise DataError(source, "valid", f"dtype {rec.ego_valid.dtype}", "booleans")
    width, height = rec.image_size
    if width <= 0 or height <= 0:
        raise DataError(source, "image_size", f"{rec.image_size}", "positive width and height")
    if not (rec.dt > 0 and np.isfinite(rec.dt)):
        raise DataError(source, "dt", f"{rec.dt}", "a positive frame interval in seconds")
    for track in rec.tracks:
        check_track(track, rec.frame_ids, f"{source}/{track.track_id}")
