"""Ego motion of a KITTI sequence: pose files, raw OXTS rows, and the odometry we derive.

Two sources give the vehicle's poses:
- ``poses_oxts/NNNN.txt`` (the derived layout we ship): 12 numbers a line, the 3 x 4 ``[R | t]``
  of the vehicle in the odometry frame of frame 0;
- ``oxts/NNNN.txt`` (the official devkit download): 30 numbers a line, ``lat lon alt roll pitch
  yaw vn ve vf vl vu ax ay az af al au wx wy wz wf wl wu posacc velacc navstat numsats posmode
  velmode orimode``. We turn them into the same poses the devkit does (``convertOxtsToPose``:
  Mercator position scaled by the cosine of the first latitude, rotation Rz(yaw) Ry(pitch)
  Rx(roll), everything relative to frame 0).
From poses, whichever the source: speed_i = |t_i - t_(i-1)| / dt and yaw rate_i =
wrap(yaw_i - yaw_(i-1)) / dt with yaw = atan2(R10, R00) (backward differences; frame 0 copies
frame 1 and is marked not measured). We use positions and heading rather than the velocity
(vf, vl) and angular-rate (wu) columns so both layouts give the same odometry for one drive
(tested by writing the shipped poses as raw rows and reading them back).
ORB: the relative camera motion from frame i-1 to i of ``poses_orbslam3`` (camera x right,
y down, z forward): d_yaw = -atan2(R02, R22), translation (x, z) in the camera frame of i-1,
unit length when monocular-style (standstill below 1 cm gives (0, 0)).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import read_text
from nemo_lab.core.geometry import wrap_angle

EARTH_RADIUS_M = 6378137.0  # the devkit's Mercator radius
OXTS_COLUMNS = 30
STANDSTILL_M = 0.01
# How far a pose's R may be from a rotation: |R^T R - I| per entry (the shipped files, printed
# to 6 decimals, are within 1e-6; a corrupted or scaled matrix is off by far more).
ROTATION_TOLERANCE = 1e-2


def _table(path: Path, columns: int, what: str) -> np.ndarray:
    """A file of ``columns`` finite numbers a line, every problem named by line."""
    rows = []
    for line_no, line in enumerate(read_text(path).splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != columns:
            raise DataError(f"{path}:{line_no}", what, f"{len(parts)} numbers", f"{columns}")
        try:
            values = [float(v) for v in parts]
        except ValueError as err:
            raise DataError(f"{path}:{line_no}", what, "not numbers", f"{columns} numbers") from err
        if not all(np.isfinite(values)):
            raise DataError(f"{path}:{line_no}", what, "non-finite value", "finite numbers")
        rows.append(values)
    if not rows:
        raise DataError(str(path), what, "no lines", "one line per frame")
    return np.asarray(rows, dtype=np.float64)


def read_pose_file(path: Path) -> np.ndarray:
    """(N, 4, 4) homogeneous poses from a file of 12 numbers (3 x 4 ``[R | t]``) a line; an
    ``R`` that is no rotation (a zero, scaled or mirrored matrix, whose yaw and inverse would
    be silently wrong or fail) is named by line."""
    values = _table(path, 12, "poses")
    poses = np.tile(np.eye(4), (values.shape[0], 1, 1))
    poses[:, :3, :] = values.reshape(-1, 3, 4)
    _check_rotations(path, poses[:, :3, :3])
    return poses


def _check_rotations(path: Path, rotations: np.ndarray) -> None:
    """Each (3, 3) matrix orthonormal within ``ROTATION_TOLERANCE`` with determinant +1."""
    gram = np.einsum("nji,njk->nik", rotations, rotations)
    error = np.abs(gram - np.eye(3)).max(axis=(1, 2))
    bad = np.flatnonzero((error > ROTATION_TOLERANCE) | (np.linalg.det(rotations) <= 0))
    if bad.size:
        line = int(bad[0])
        raise DataError(
            f"{path}:{line + 1}",
            "poses",
            f"R = {np.round(rotations[line], 4).tolist()} is not a rotation",
            f"R^T R = I within {ROTATION_TOLERANCE:g} and det R = +1 (row-major [R | t])",
        )


def _rotation(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """(N, 3, 3) Rz(yaw) @ Ry(pitch) @ Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (f(a) for a in (roll, pitch, yaw) for f in (np.cos, np.sin))
    return np.stack(
        [
            np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], -1),
            np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], -1),
            np.stack([-sp, cp * sr, cp * cr], -1),
        ],
        -2,
    )


def poses_from_oxts_rows(rows: np.ndarray) -> np.ndarray:
    """(N, 4, 4) vehicle poses relative to frame 0 from raw OXTS rows (N, 30), as the devkit."""
    lat, lon, alt = rows[:, 0], rows[:, 1], rows[:, 2]
    if np.any(np.abs(lat) >= 90):
        raise ValueError("latitude outside (-90, 90) degrees")
    scale = np.cos(np.deg2rad(lat[0]))
    t = np.stack(
        [
            scale * np.deg2rad(lon) * EARTH_RADIUS_M,
            scale * EARTH_RADIUS_M * np.log(np.tan(np.deg2rad(90 + lat) / 2)),
            alt,
        ],
        -1,
    )
    poses = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    poses[:, :3, :3] = _rotation(rows[:, 3], rows[:, 4], rows[:, 5])
    poses[:, :3, 3] = t
    return np.linalg.inv(poses[0]) @ poses


# What a GPS/INS row can say: degrees of latitude and longitude, angles in radians.
_OXTS_RANGES = {
    "lat": (0, -90.0, 90.0),
    "lon": (1, -180.0, 180.0),
    "roll": (3, -np.pi - 1e-6, np.pi + 1e-6),
    "pitch": (4, -np.pi - 1e-6, np.pi + 1e-6),
    "yaw": (5, -np.pi - 1e-6, np.pi + 1e-6),
}


def read_oxts_file(path: Path) -> np.ndarray:
    """(N, 4, 4) vehicle poses relative to frame 0 from an official ``oxts/NNNN.txt``; a
    latitude, longitude or angle outside what a GPS/INS reports is named by line (a yaw of
    1e30 or a longitude of 368 degrees would otherwise become a "speed" of 1e8 m/s)."""
    rows = _table(path, OXTS_COLUMNS, "oxts")
    for name, (column, low, high) in _OXTS_RANGES.items():
        bad = np.flatnonzero((rows[:, column] < low) | (rows[:, column] > high))
        if bad.size:
            unit = "degrees" if name in ("lat", "lon") else "rad"
            raise DataError(
                f"{path}:{bad[0] + 1}",
                name,
                f"{rows[bad[0], column]:g}",
                f"{unit} in [{low:.4g}, {high:.4g}]",
            )
    lon = np.rad2deg(np.unwrap(np.deg2rad(rows[:, 1])))  # across the antimeridian: no 360 jump
    rows = np.column_stack([rows[:, :1], lon, rows[:, 2:]])
    try:
        return poses_from_oxts_rows(rows)
    except ValueError as err:
        raise DataError(str(path), "oxts", str(err), "GPS latitude/longitude in degrees") from err


def smooth(signal: np.ndarray, frames: int) -> np.ndarray:
    """Centred moving average over ``frames`` frames (1 = unchanged), edges padded."""
    if frames <= 1:
        return signal
    kernel = np.ones(frames) / frames
    padded = np.pad(signal, (frames // 2, frames - 1 - frames // 2), mode="edge")
    return np.convolve(padded, kernel, mode="valid")


def imu_from_poses(poses: np.ndarray, dt: float, smoothing_frames: int = 1) -> np.ndarray:
    """(N, 2) speed and yaw rate by backward differences; row 0 copies row 1."""
    speed = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) / dt
    yaw = np.arctan2(poses[:, 1, 0], poses[:, 0, 0])
    yaw_rate = wrap_angle(np.diff(yaw)) / dt
    imu = np.column_stack([smooth(speed, smoothing_frames), smooth(yaw_rate, smoothing_frames)])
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
