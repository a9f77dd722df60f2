"""The CSV inputs a user brings: tracks from a detector/tracker and the car's IMU log.

- tracks: ``frame,track_id,x1,y1,x2,y2`` (MOT style; boxes in pixels; ``frame`` the 0-based
  index of the frame in the video unless an offset is given; ``track_id`` kept as written);
- IMU: ``frame_id,speed_mps,yaw_rate_rps``, one row per video frame.
Every problem is reported as ``file:line: field: what is wrong (expected ...)``; the recording
they make then passes the same ``check_recording`` as every other source.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import read_text, safe_name
from nemo_lab.data.recording import FRAME_ID_MAX, Recording, Track, check_recording

TRACK_HEADER = ["frame", "track_id", "x1", "y1", "x2", "y2"]
IMU_HEADER = ["frame_id", "speed_mps", "yaw_rate_rps"]


def _rows(path: Path, header: list[str]) -> list[tuple[int, list[str]]]:
    """(line number, fields) of every data row, the header checked."""
    text = read_text(path)
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or [c.strip() for c in rows[0]] != header:
        raise DataError(
            f"{path}:1", "header", f"{rows[0] if rows else 'empty file'}", ",".join(header)
        )
    out = []
    for line_no, row in enumerate(rows[1:], 2):
        if not row or all(not c.strip() for c in row):
            continue
        if len(row) != len(header):
            raise DataError(f"{path}:{line_no}", "row", f"{len(row)} fields", f"{len(header)}")
        out.append((line_no, [c.strip() for c in row]))
    if not out:
        raise DataError(str(path), "rows", "no data rows")
    return out


def _number(path: Path, line: int, field: str, text: str, whole: bool = False) -> float:
    try:
        value = float(text)
    except ValueError as err:
        raise DataError(f"{path}:{line}", field, f"{text!r} is not a number") from err
    if not np.isfinite(value):
        raise DataError(f"{path}:{line}", field, f"{text!r}", "a finite number")
    if whole and (value != round(value) or not 0 <= value <= FRAME_ID_MAX):
        raise DataError(
            f"{path}:{line}", field, f"{text!r}", f"a whole number in [0, {FRAME_ID_MAX}]"
        )
    return value


def read_imu_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Frame ids (F,) and (speed m/s, yaw rate rad/s) (F, 2) from an IMU CSV, validated."""
    path = Path(path)
    frames, values = [], []
    for line, row in _rows(path, IMU_HEADER):
        frame = int(_number(path, line, "frame_id", row[0], whole=True))
        if frames and frame <= frames[-1]:
            raise DataError(
                f"{path}:{line}",
                "frame_id",
                f"{frame} after {frames[-1]}",
                "strictly increasing frame ids (no duplicates)",
            )
        frames.append(frame)
        values.append(
            [_number(path, line, name, v) for name, v in zip(IMU_HEADER[1:], row[1:], strict=True)]
        )
    return np.asarray(frames, dtype=np.int64), np.asarray(values, dtype=np.float64)


def read_tracks_csv(path: str | Path, frame_offset: int = 0) -> list[Track]:
    """Tracks (sorted by id, frames sorted) from a MOT-style CSV; a (frame, track) pair given
    twice, or a box with x2 <= x1 or y2 <= y1, is an error naming the line."""
    path = Path(path)
    by_track: dict[str, dict[int, tuple[int, list[float]]]] = {}
    for line, row in _rows(path, TRACK_HEADER):
        frame = int(_number(path, line, "frame", row[0], whole=True)) - frame_offset
        if frame < 0:
            raise DataError(
                f"{path}:{line}", "frame", f"{frame + frame_offset} - offset {frame_offset} < 0"
            )
        track_id = safe_name(row[1], f"{path}:{line}", "track_id")
        box = [
            _number(path, line, name, v) for name, v in zip(TRACK_HEADER[2:], row[2:], strict=True)
        ]
        if box[2] <= box[0] or box[3] <= box[1]:
            raise DataError(f"{path}:{line}", "bbox", f"{box}", "x2 > x1 and y2 > y1")
        rows = by_track.setdefault(track_id, {})
        if frame in rows:
            raise DataError(
                f"{path}:{line}",
                "frame",
                f"track {track_id} at frame {row[0]} again (first at line {rows[frame][0]})",
                "one box per track and frame",
            )
        rows[frame] = (line, box)
    tracks = []
    for track_id, rows in sorted(by_track.items()):
        frames = sorted(rows)
        boxes = np.asarray([rows[f][1] for f in frames], dtype=np.float64)
        tracks.append(Track(track_id, np.asarray(frames, dtype=np.int64), boxes))
    return tracks


def recording_from_tables(
    video_id: str,
    tracks_csv: str | Path,
    imu_csv: str | Path,
    image_size: tuple[int, int],
    dt: float,
    frame_offset: int = 0,
) -> Recording:
    """A ``Recording`` from a tracks CSV and an IMU CSV (no visual odometry: ``ego_orb`` None)."""
    frame_ids, imu = read_imu_csv(Path(imu_csv))
    tracks = read_tracks_csv(tracks_csv, frame_offset)
    rec = Recording(video_id, frame_ids, imu, None, image_size, dt, tuple(tracks))
    check_recording(rec, source=f"{tracks_csv} with {imu_csv}")
    return rec
