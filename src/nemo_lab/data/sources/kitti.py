"""KITTI tracking -> canonical ``Recording``s (and, through the CLI, our on-disk layout).

Sources (see the data folder's README): ``label_02/NNNN.txt`` boxes of every object per frame,
``poses_oxts/NNNN.txt`` GPS/IMU vehicle poses (the "IMU" odometry), ``poses_orbslam3/NNNN.txt``
stereo ORB-SLAM3 camera poses (the "ORB" odometry). Conventions:
- speed_i = |t_i - t_(i-1)| / dt and yaw rate_i = wrap(yaw_i - yaw_(i-1)) / dt (backward
  differences, yaw = atan2(R10, R00)); frame 0 has none, so its odometry is a copy of frame 1's,
  marked not measured (``ego_valid``): ego windows start at frame 1, box windows may start at 0.
- optional centred moving average of speed and yaw rate over ``smoothing_frames`` frames.
- ORB: relative camera motion from frame i-1 to i: d_yaw = -atan2(R02, R22) (same sign as the
  OXTS yaw), translation (x, z) in the camera frame of i-1, unit length when
  ``orb_unit_translation`` (monocular, up to scale; standstill below 1 cm gives (0, 0)).
- vehicle classes from config (Car, Van, Truck); DontCare rows (track id -1) are skipped.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from nemo_lab.core.errors import DataError
from nemo_lab.core.geometry import wrap_angle
from nemo_lab.data.recording import Recording, Track
from nemo_lab.data.sources.store import write_dataset

log = logging.getLogger(__name__)

IMAGE_SIZE = (1242, 375)
DT = 0.1
LABEL_COLUMNS = 17
STANDSTILL_M = 0.01


def _read_poses(path: Path) -> np.ndarray:
    """(N, 4, 4) homogeneous poses from a file of 12 numbers a line."""
    if not path.is_file():
        raise DataError(str(path), "file", "missing", "a pose file beside the labels")
    try:
        values = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as err:
        raise DataError(str(path), "poses", f"unreadable ({err})", "12 numbers a line") from err
    if values.shape[1] != 12:
        raise DataError(str(path), "poses", f"{values.shape[1]} numbers a line", "12 (3x4 [R|t])")
    if not np.all(np.isfinite(values)):
        raise DataError(str(path), "poses", "non-finite value", "finite numbers")
    poses = np.tile(np.eye(4), (values.shape[0], 1, 1))
    poses[:, :3, :] = values.reshape(-1, 3, 4)
    return poses


def _smooth(signal: np.ndarray, frames: int) -> np.ndarray:
    if frames <= 1:
        return signal
    kernel = np.ones(frames) / frames
    padded = np.pad(signal, (frames // 2, frames - 1 - frames // 2), mode="edge")
    return np.convolve(padded, kernel, mode="valid")


def imu_from_oxts(poses: np.ndarray, dt: float, smoothing_frames: int = 1) -> np.ndarray:
    """(N, 2) speed and yaw rate by backward differences; row 0 copies row 1."""
    speed = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) / dt
    yaw = np.arctan2(poses[:, 1, 0], poses[:, 0, 0])
    yaw_rate = wrap_angle(np.diff(yaw)) / dt
    imu = np.column_stack([_smooth(speed, smoothing_frames), _smooth(yaw_rate, smoothing_frames)])
    return np.vstack([imu[:1], imu])


def orb_from_camera_poses(poses: np.ndarray, unit_translation: bool) -> np.ndarray:
    """(N, 3) per-step (d_yaw, x, z) in the previous camera frame; row 0 is zeros."""
    relative = np.linalg.inv(poses[:-1]) @ poses[1:]
    d_yaw = -np.arctan2(relative[:, 0, 2], relative[:, 2, 2])
    xz = relative[:, [0, 2], 3]
    if unit_translation:
        norm = np.linalg.norm(xz, axis=1, keepdims=True)
        xz = np.where(norm > STANDSTILL_M, xz / np.maximum(norm, STANDSTILL_M), 0.0)
    return np.vstack([np.zeros((1, 3)), np.column_stack([d_yaw, xz])])


def _read_labels(path: Path, classes: Sequence[str]) -> list[Track]:
    wanted = set(classes)
    by_track: dict[int, list[tuple[int, list[float]]]] = {}
    with path.open() as handle:
        for line_no, line in enumerate(handle, 1):
            parts = line.split()
            if not parts:
                continue
            if len(parts) < LABEL_COLUMNS:
                raise DataError(
                    f"{path}:{line_no}",
                    "label",
                    f"{len(parts)} columns",
                    f"{LABEL_COLUMNS} (frame track_id type ... x1 y1 x2 y2 ...)",
                )
            track_id, kind = int(parts[1]), parts[2]
            if track_id < 0 or kind not in wanted:
                continue
            try:
                box = [float(v) for v in parts[6:10]]
            except ValueError as err:
                raise DataError(f"{path}:{line_no}", "bbox", "not numbers") from err
            by_track.setdefault(track_id, []).append((int(parts[0]), box))
    tracks = []
    for track_id, rows in sorted(by_track.items()):
        rows.sort(key=lambda r: r[0])
        frames = np.array([r[0] for r in rows], dtype=np.int64)
        boxes = np.array([r[1] for r in rows], dtype=np.float64)
        tracks.append(Track(f"{track_id:04d}", frames, boxes, None))
    return tracks


def available_sequences(root: str | Path) -> list[int]:
    root = Path(root)
    if not (root / "label_02").is_dir():
        raise DataError(
            str(root),
            "data.root",
            "no label_02/ folder",
            "a KITTI tracking folder with label_02/, poses_oxts/, poses_orbslam3/",
        )
    return sorted(int(p.stem) for p in (root / "label_02").glob("*.txt"))


def read_sequence(
    root: str | Path,
    sequence: int,
    classes: Sequence[str] = ("Car", "Van", "Truck"),
    smoothing_frames: int = 1,
    orb_unit_translation: bool = True,
) -> Recording:
    """One KITTI sequence as a ``Recording`` (video id ``NNNN``)."""
    root = Path(root)
    name = f"{sequence:04d}"
    oxts = _read_poses(root / "poses_oxts" / f"{name}.txt")
    orb_poses = _read_poses(root / "poses_orbslam3" / f"{name}.txt")
    if orb_poses.shape[0] != oxts.shape[0]:
        raise DataError(
            str(root / "poses_orbslam3" / f"{name}.txt"),
            "poses",
            f"{orb_poses.shape[0]} lines",
            f"{oxts.shape[0]}, as poses_oxts",
        )
    tracks = _read_labels(root / "label_02" / f"{name}.txt", classes)
    valid = np.ones(oxts.shape[0], dtype=bool)
    valid[0] = False
    return Recording(
        video_id=name,
        frame_ids=np.arange(oxts.shape[0], dtype=np.int64),
        ego_imu=imu_from_oxts(oxts, DT, smoothing_frames),
        ego_orb=orb_from_camera_poses(orb_poses, orb_unit_translation),
        image_size=IMAGE_SIZE,
        dt=DT,
        tracks=tuple(tracks),
        ego_valid=valid,
    )


def read_kitti(
    root: str | Path, cfg: Any, sequences: Iterable[int] | None = None
) -> tuple[Recording, ...]:
    """Every (or the given) sequence of a KITTI tracking folder. ``cfg``: classes,
    smoothing_frames, orb_unit_translation (the ``data.kitti`` config node)."""
    present = available_sequences(root)
    wanted = present if sequences is None else list(sequences)
    missing = sorted(set(wanted) - set(present))
    if missing:
        raise DataError(str(root), "sequences", f"{missing} not found", f"some of {present}")
    return tuple(
        read_sequence(
            root, s, list(cfg.classes), int(cfg.smoothing_frames), bool(cfg.orb_unit_translation)
        )
        for s in wanted
    )


def main(argv: list[str] | None = None) -> int:
    from types import SimpleNamespace

    parser = argparse.ArgumentParser(description="Convert KITTI tracking to nemo_lab's layout.")
    parser.add_argument("--root", required=True, help="folder with label_02/, poses_oxts/, ...")
    parser.add_argument("--out", required=True, help="dataset folder to write")
    parser.add_argument("--sequences", type=int, nargs="*", help="default: all")
    parser.add_argument("--classes", nargs="*", default=["Car", "Van", "Truck"])
    parser.add_argument("--smoothing-frames", type=int, default=1)
    parser.add_argument(
        "--metric-orb",
        action="store_true",
        help="keep ORB translation in metres (default: unit length)",
    )
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    cfg = SimpleNamespace(
        classes=args.classes,
        smoothing_frames=args.smoothing_frames,
        orb_unit_translation=not args.metric_orb,
    )
    start = time.perf_counter()
    try:
        recordings = read_kitti(args.root, cfg, args.sequences)
    except DataError as err:
        print(f"cannot convert: {err}")
        return 1
    generator = {
        "name": "nemo_lab.data.sources.kitti",
        "root": str(Path(args.root).resolve()),
        "classes": args.classes,
        "smoothing_frames": args.smoothing_frames,
        "orb_unit_translation": cfg.orb_unit_translation,
    }
    write_dataset(
        args.out, recordings, camera={"name": "KITTI left colour camera (02)"}, generator=generator
    )
    print(
        f"wrote {args.out}: {len(recordings)} sequences, "
        f"{sum(len(r.tracks) for r in recordings)} tracks in {time.perf_counter() - start:.1f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
