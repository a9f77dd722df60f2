"""The CSV inputs a user brings: tracks from a detector/tracker and the car's IMU log.

- tracks: ``frame,track_id,x1,y1,x2,y2`` (MOT style; boxes in pixels; ``frame`` the 0-based
  index of the frame in the video unless an offset is given);
- IMU: ``frame_id,speed_mps,yaw_rate_rps``, one row per video frame.
Every problem is reported as ``file:line: field: what is wrong (expected ...)``.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from nemo_lab.core.errors import DataError
from nemo_lab.data.recording import Recording, Track, check_recording

TRACK_HEADER = ["frame", "track_id", "x1", "y1", "x2", "y2"]
IMU_HEADER = ["frame_id", "speed_mps", "yaw_rate_rps"]


def _rows(path: Path, header: list[str]) -> list[list[float]]:
    if not path.is_file():
        raise DataError(str(path), "file", "missing", f"a CSV with header {','.join(header)}")
    try:
        with path.open(newline="") as handle:
            rows = list(csv.reader(handle))
    except (OSError, UnicodeDecodeError) as err:
        raise DataError(str(path), "file", f"unreadable ({err})") from err
    if not rows or [c.strip() for c in rows[0]] != header:
        raise DataError(
            str(path), "header", f"{rows[0] if rows else 'empty file'}", ",".join(header)
        )
    values = []
    for line_no, row in enumerate(rows[1:], 2):
        if not row:
            continue
        if len(row) != len(header):
            raise DataError(f"{path}:{line_no}", "row", f"{len(row)} fields", f"{len(header)}")
        try:
            numbers = [float(v) for v in row]
        except ValueError as err:
            raise DataError(f"{path}:{line_no}", "row", f"not numbers: {row}") from err
        if not all(np.isfinite(numbers)):
            raise DataError(
                f"{path}:{line_no}", "row", f"non-finite value in {row}", "finite numbers"
            )
        values.append(numbers)
    if not values:
        raise DataError(str(path), "rows", "no data rows")
    return values


def read_imu_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Frame ids (F,) and (speed m/s, yaw rate rad/s) (F, 2) from an IMU CSV, validated."""
    table = np.asarray(_rows(Path(path), IMU_HEADER))
    return table[:, 0].astype(np.int64), table[:, 1:]


def read_tracks_csv(path: str | Path, frame_offset: int = 0) -> list[Track]:
    """Tracks (sorted by id, frames sorted) from a MOT-style CSV."""
    path = Path(path)
    table = np.asarray(_rows(path, TRACK_HEADER))
    frames = table[:, 0].astype(np.int64) - frame_offset
    ids = table[:, 1].astype(np.int64)
    tracks = []
    for track_id in np.unique(ids):
        rows = np.flatnonzero(ids == track_id)
        rows = rows[np.argsort(frames[rows], kind="stable")]
        tracks.append(Track(f"{track_id:06d}", frames[rows], table[rows, 2:6].astype(np.float64)))
    return tracks


def recording_from_tables(
    video_id: str,
    tracks_csv: str | Path,
    imu_csv: str | Path,
    image_size: tuple[int, int],
    dt: float,
    frame_offset: int = 0,
) -> Recording:
    """A ``Recording`` from a tracks CSV and an IMU CSV (no ORB source: its odometry is zero)."""
    frame_ids, imu = read_imu_csv(Path(imu_csv))
    tracks = read_tracks_csv(tracks_csv, frame_offset)
    rec = Recording(
        video_id, frame_ids, imu, np.zeros((frame_ids.size, 3)), image_size, dt, tuple(tracks)
    )
    check_recording(rec, source=f"{tracks_csv} with {imu_csv}")
    return rec
