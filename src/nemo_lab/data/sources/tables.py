"""The CSV inputs a user brings: tracks from a detector/tracker and the car's IMU log.

- tracks: ``frame,track_id,x1,y1,x2,y2`` (MOT style; boxes in pixels; ``frame`` the 0-based
  index of the frame in the video unless an offset is given; ``track_id`` kept as written);
- IMU: ``frame_id,speed_mps,yaw_rate_rps``, one row per video frame (``frame_id`` the
  0-based frame of the video).
Every problem is reported as ``file:line: field: what is wrong (expected ...)``; the recording
they make then passes the same ``check_recording`` as every other source.
"""

from __future__ import annotations

import logging
from array import array
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import safe_name
from nemo_lab.core.tables import csv_rows
from nemo_lab.data.recording import FRAME_ID_MAX, Recording, Track, check_recording
from nemo_lab.data.yaw_sign import warn_if_yaw_against_image

TRACK_HEADER = ["frame", "track_id", "x1", "y1", "x2", "y2"]
IMU_HEADER = ["frame_id", "speed_mps", "yaw_rate_rps"]
IMU_FRAMES = (
    "one row per frame of the video, by its 0-based frame (rows past its end: trim them; a log "
    "at another rate, numbered by its own samples: resample it)"
)
TRACK_FRAMES = "frames of the video (frame_offset=1 for a file that numbers them from 1)"
log = logging.getLogger(__name__)


def _rows(path: Path, header: list[str]) -> Iterator[tuple[int, list[str]]]:
    """(line number, fields) of every data row, streamed, the header checked."""
    _, rows = csv_rows(path, "csv", header)
    seen = False
    for line, row in rows:
        seen = True
        yield line, row
    if not seen:
        raise DataError(str(path), "rows", "no data rows")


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
    frames, values = array("q"), array("d")  # compact: a row costs 24 bytes, not ~200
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
        values.extend(
            _number(path, line, n, v) for n, v in zip(IMU_HEADER[1:], row[1:], strict=True)
        )
    return np.asarray(frames, dtype=np.int64), np.asarray(values, dtype=np.float64).reshape(-1, 2)


def read_tracks_csv(path: str | Path, frame_offset: int = 0) -> list[Track]:
    """Tracks (sorted by id, frames sorted) from a MOT-style CSV; a (frame, track) pair given
    twice, or a box with x2 <= x1 or y2 <= y1, is an error naming the line. Rows are kept as
    numbers (a track id as the index of its name), so memory is a small multiple of the file."""
    path = Path(path)
    names: dict[str, int] = {}
    frames, tracks, lines, boxes = array("q"), array("q"), array("q"), array("d")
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
        frames.append(frame)
        tracks.append(names.setdefault(track_id, len(names)))
        lines.append(line)
        boxes.extend(box)
    frame_of = np.asarray(frames, dtype=np.int64)
    track_of = np.asarray(tracks, dtype=np.int64)
    line_of = np.asarray(lines, dtype=np.int64)
    box_of = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    order = np.lexsort((line_of, frame_of, track_of))
    frame_of, track_of, line_of, box_of = (a[order] for a in (frame_of, track_of, line_of, box_of))
    again = np.flatnonzero((np.diff(track_of) == 0) & (np.diff(frame_of) == 0))
    if again.size:
        i = int(again[0])
        name = next(n for n, k in names.items() if k == track_of[i])
        raise DataError(
            f"{path}:{line_of[i + 1]}",
            "frame",
            f"track {name} at frame {frame_of[i] + frame_offset} again (first at line "
            f"{line_of[i]})",
            "one box per track and frame",
        )
    out = []
    for name, k in sorted(names.items()):
        mine = track_of == k
        out.append(Track(name, frame_of[mine], box_of[mine]))
    return out


def _within_video(
    path: str | Path, field: str, last: int, offset: int, frames: int, expected: str
) -> None:
    """Refuse a file whose last frame (``last``, 0-based in the video; written ``+ offset``)
    is past the end of a video of ``frames`` frames."""
    if last >= frames:
        numbered = f"frame {last + offset}" + (f" (the video's {last})" if offset else "")
        raise DataError(
            str(path),
            field,
            f"{numbered}, but the video has {frames} frames (0..{frames - 1})",
            expected,
        )


def _warn_if_in_a_corner(
    path: str | Path, tracks: list[Track], image_size: tuple[int, int]
) -> None:
    """Log tracks whose every box lies in the top-left quarter of the image: what the boxes of
    a video at half the size or less give (a vehicle's bottom edge lies below the horizon, near
    the middle row; on KITTI and the synthetic world some box of every video reaches past 0.58
    of the height or 0.63 of the width)."""
    if not tracks:
        return
    width, height = image_size
    right = max(float(t.boxes[:, 2].max()) for t in tracks)
    bottom = max(float(t.boxes[:, 3].max()) for t in tracks)
    if right <= width / 2 and bottom <= height / 2:
        log.warning(
            "%s: every box lies in the top-left quarter of the %d x %d video (right edges up to "
            "%.1f px, bottoms up to %.1f px): boxes in the pixels of a smaller video? (expected "
            "boxes in this video's pixels)",
            path,
            width,
            height,
            right,
            bottom,
        )


def recording_from_tables(
    video_id: str,
    tracks_csv: str | Path,
    imu_csv: str | Path,
    image_size: tuple[int, int],
    dt: float,
    video_frames: int,
    frame_offset: int = 0,
) -> Recording:
    """A ``Recording`` from a tracks CSV and an IMU CSV (no visual odometry: ``ego_orb`` None)
    of a video of ``video_frames`` frames: a frame number past its end is refused, not read
    (an IMU log numbered by its own samples at 100 Hz against a 10 Hz video had given every
    frame the odometry of a tenth of its time)."""
    frame_ids, imu = read_imu_csv(Path(imu_csv))
    if frame_ids.size:
        _within_video(imu_csv, "frame_id", int(frame_ids[-1]), 0, video_frames, IMU_FRAMES)
    tracks = read_tracks_csv(tracks_csv, frame_offset)
    if tracks:
        last = max(int(track.frame_ids[-1]) for track in tracks)
        _within_video(tracks_csv, "frame", last, frame_offset, video_frames, TRACK_FRAMES)
    rec = Recording(video_id, frame_ids, imu, None, image_size, dt, tuple(tracks))
    check_recording(rec, source=f"{tracks_csv} with {imu_csv}")
    warn_if_yaw_against_image(rec, str(imu_csv))
    _warn_if_in_a_corner(tracks_csv, tracks, image_size)
    if frame_ids.size < video_frames:  # a short log, or one at a lower rate: only one is right
        log.warning(
            "%s: rows for %d of the video's %d frames: a frame without one has no ego odometry, "
            "and a log at a lower rate numbered by its own samples is read at the wrong times "
            "(resample it to the video's frames)",
            imu_csv,
            frame_ids.size,
            video_frames,
        )
    return rec
