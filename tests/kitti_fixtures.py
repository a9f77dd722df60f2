"""Small KITTI tracking folders written by the tests, in both layouts, from known motion."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from nemo_lab.data.sources.kitti_motion import EARTH_RADIUS_M

LAT0, LON0 = 49.011, 8.423  # Karlsruhe, where KITTI was recorded


def motion(frames: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Speed (m/s) and yaw rate (rad/s) of a smooth drive, frame by frame."""
    t = np.arange(frames) * 0.1
    speed = 8.0 + 2.0 * np.sin(0.3 * t + seed)
    yaw_rate = 0.15 * np.sin(0.5 * t + 2 * seed)
    return speed, yaw_rate


def integrate(speed: np.ndarray, yaw_rate: np.ndarray, dt: float = 0.1) -> np.ndarray:
    """(N, 4, 4) planar vehicle poses (x forward, y left) whose backward differences give back
    ``speed[1:]`` and ``yaw_rate[1:]``."""
    n = speed.size
    yaw = np.concatenate([[0.0], np.cumsum(yaw_rate[1:] * dt)])
    xy = np.zeros((n, 2))
    for i in range(1, n):
        xy[i] = xy[i - 1] + speed[i] * dt * np.array([np.cos(yaw[i - 1]), np.sin(yaw[i - 1])])
    poses = np.tile(np.eye(4), (n, 1, 1))
    c, s = np.cos(yaw), np.sin(yaw)
    poses[:, 0, 0], poses[:, 0, 1], poses[:, 1, 0], poses[:, 1, 1] = c, -s, s, c
    poses[:, :2, 3] = xy
    return poses


def oxts_rows(poses: np.ndarray) -> np.ndarray:
    """Raw 30-column OXTS rows whose devkit conversion gives back ``poses`` (planar)."""
    scale = np.cos(np.deg2rad(LAT0))
    x0 = scale * np.deg2rad(LON0) * EARTH_RADIUS_M
    y0 = scale * EARTH_RADIUS_M * np.log(np.tan(np.deg2rad(90 + LAT0) / 2))
    x, y = x0 + poses[:, 0, 3], y0 + poses[:, 1, 3]
    lon = np.rad2deg(x / (scale * EARTH_RADIUS_M))
    lat = np.rad2deg(2 * np.arctan(np.exp(y / (scale * EARTH_RADIUS_M)))) - 90
    rows = np.zeros((poses.shape[0], 30))
    rows[:, 0], rows[:, 1], rows[:, 2] = lat, lon, 110.0
    rows[:, 3] = np.arctan2(poses[:, 2, 1], poses[:, 2, 2])  # roll
    rows[:, 4] = -np.arcsin(np.clip(poses[:, 2, 0], -1, 1))  # pitch
    rows[:, 5] = np.arctan2(poses[:, 1, 0], poses[:, 0, 0])  # yaw
    rows[:, 23:30] = [0.05, 0.05, 4, 10, 5, 5, 6]
    return rows


def camera_poses(poses: np.ndarray) -> np.ndarray:
    """The left camera's poses (x right, y down, z forward) of a vehicle moving by ``poses``."""
    to_camera = np.array([[0, -1, 0, 0], [0, 0, -1, 0], [1, 0, 0, 0], [0, 0, 0, 1]], float)
    return to_camera @ poses @ np.linalg.inv(to_camera)


def write_pose_lines(path: Path, matrices: np.ndarray) -> None:
    """Each pose's 3 x 4 ``[R | t]`` as one line of 12 numbers, as the derived layout holds it."""
    lines = [" ".join(f"{v:.9g}" for v in m[:3, :].reshape(-1)) for m in matrices]
    path.write_text("\n".join(lines) + "\n")


def label_lines(frames: int, tracks: int = 3, seed: int = 0) -> list[str]:
    """Vehicle boxes drifting across a 1242 x 375 image, plus a DontCare row per frame."""
    rng = np.random.default_rng(seed)
    lines = []
    start = rng.uniform(200, 900, size=tracks)
    for f in range(frames):
        lines.append(f"{f} -1 DontCare -1 -1 -10 10 10 40 40 -1000 -1000 -1000 -10 -1 -1 -1")
        for t in range(tracks):
            x1 = start[t] + 2.0 * f * (t - 1)
            y1 = 150.0 + 0.5 * f
            lines.append(
                f"{f} {t} {'Car' if t % 2 == 0 else 'Van'} 0 0 -1.5 "
                f"{x1:.2f} {y1:.2f} {x1 + 80 + 0.3 * f:.2f} {y1 + 50 + 0.2 * f:.2f} "
                "1.5 1.6 3.9 1.0 1.7 20.0 -1.57"
            )
    return lines


def write_derived(root: Path, sequences: dict[int, int], seed: int = 0) -> Path:
    """The derived layout (label_02, poses_oxts, poses_orbslam3): ``sequences`` maps a sequence
    number to its frame count."""
    for folder in ("label_02", "poses_oxts", "poses_orbslam3"):
        (root / folder).mkdir(parents=True, exist_ok=True)
    for seq, frames in sequences.items():
        name = f"{seq:04d}.txt"
        poses = integrate(*motion(frames, seed + seq))
        write_pose_lines(root / "poses_oxts" / name, poses)
        write_pose_lines(root / "poses_orbslam3" / name, camera_poses(poses))
        (root / "label_02" / name).write_text("\n".join(label_lines(frames, seed=seq)) + "\n")
    return root


def write_official(
    root: Path, sequences: dict[int, int], images: bool = False, seed: int = 0
) -> Path:
    """The official download's layout under ``root/training``: label_02, raw oxts, calib and,
    with ``images``, small rendered PNG frames in image_02/NNNN/ (a textured moving scene)."""
    base = root / "training"
    for folder in ("label_02", "oxts", "calib"):
        (base / folder).mkdir(parents=True, exist_ok=True)
    for seq, frames in sequences.items():
        name = f"{seq:04d}"
        poses = integrate(*motion(frames, seed + seq))
        rows = oxts_rows(poses)
        (base / "oxts" / f"{name}.txt").write_text(
            "\n".join(" ".join(f"{v:.12g}" for v in row) for row in rows) + "\n"
        )
        (base / "label_02" / f"{name}.txt").write_text(
            "\n".join(label_lines(frames, seed=seq)) + "\n"
        )
        calib = ["P0: " + " ".join(["7.2e+02", "0", "6.0e+02", "0"] * 3)]
        calib.append("P2: 721.5 0 609.6 44.9 0 721.5 172.9 0.2 0 0 1 0.003")
        calib.append("R_rect 1 0 0 0 1 0 0 0 1")
        (base / "calib" / f"{name}.txt").write_text("\n".join(calib) + "\n")
        if images:
            folder = base / "image_02" / name
            folder.mkdir(parents=True, exist_ok=True)
            rng = np.random.default_rng(seq)
            texture = (rng.random((375, 1400)) * 255).astype(np.uint8)
            texture = cv2.GaussianBlur(texture, (0, 0), 2.0)
            for f in range(frames):
                shift = 3 * f
                frame = texture[:, shift : shift + 1242]
                cv2.imwrite(str(folder / f"{f:06d}.png"), frame)
    return root
