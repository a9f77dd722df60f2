"""The on-disk dataset layout (HEV-I / FOL style) and its one writer and one reader.

::

    DIR/manifest.json                  format version, image size, dt, camera, counts, generator
    DIR/<video>/ego.npz                frame_id (F,), imu (F, 2), orb (F, 3)
    DIR/<video>/tracks/<track>.npz     frame_id (T,), bbox (T, 4) xyxy px, ego_motion (T, 3),
                                       flow (T, 5, 5, 2) when the dataset has flow
    DIR/<video>/tracks/<track>.pkl     legacy: a dict with the same keys, read restricted

Full description with units: docs/DATA_LAYOUT.md.
"""

from __future__ import annotations

import json
import logging
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import atomic_directory, atomic_write, atomic_write_json
from nemo_lab.data.recording import (
    Recording,
    Track,
    all_have_flow,
    check_recording,
    check_track,
)
from nemo_lab.data.sources.safe_pickle import load_restricted_pickle

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
MANIFEST = "manifest.json"
EGO_FILE = "ego.npz"
TRACK_DIR = "tracks"


@dataclass(frozen=True)
class Dataset:
    """A folder's manifest and its recordings, as read (and validated) from disk."""

    root: Path
    manifest: dict[str, Any]
    recordings: tuple[Recording, ...]
    dropped: tuple[str, ...] = ()

    @property
    def has_flow(self) -> bool:
        return all_have_flow(self.recordings)


def _save_npz(path: Path, **arrays: np.ndarray) -> None:
    atomic_write(path, lambda handle: np.savez(handle, **arrays))


def write_dataset(
    root: str | Path,
    recordings: Iterable[Recording],
    *,
    camera: dict[str, Any] | None = None,
    generator: dict[str, Any] | None = None,
) -> Path:
    """Write recordings in our layout. The folder appears only once it is complete."""
    recordings = list(recordings)
    if not recordings:
        raise ValueError("write_dataset: no recordings to write")
    sizes = {tuple(rec.image_size) for rec in recordings}
    dts = {float(rec.dt) for rec in recordings}
    if len(sizes) != 1 or len(dts) != 1:
        raise ValueError(f"write_dataset: recordings disagree on image size {sizes} or dt {dts}")
    root = Path(root)
    with atomic_directory(root) as tmp:
        for rec in recordings:
            check_recording(rec)
            video_dir = tmp / rec.video_id
            (video_dir / TRACK_DIR).mkdir(parents=True)
            ego = {"frame_id": rec.frame_ids, "imu": rec.ego_imu, "orb": rec.ego_orb}
            if rec.ego_valid is not None:
                ego["valid"] = rec.ego_valid
            _save_npz(video_dir / EGO_FILE, **ego)
            index = {int(f): i for i, f in enumerate(rec.frame_ids)}
            for track in rec.tracks:
                rows = np.array([index[int(f)] for f in track.frame_ids], dtype=np.int64)
                arrays = {
                    "frame_id": track.frame_ids,
                    "bbox": track.boxes,
                    "ego_motion": rec.ego_orb[rows],
                }
                if track.flow is not None:
                    arrays["flow"] = track.flow
                _save_npz(video_dir / TRACK_DIR / f"{track.track_id}.npz", **arrays)
        manifest = {
            "format_version": FORMAT_VERSION,
            "image_size": list(sizes.pop()),
            "dt": dts.pop(),
            "bbox_format": "xyxy_px",
            "has_flow": all_have_flow(recordings),
            "camera": camera or {},
            "generator": generator or {},
            "counts": {
                "videos": len(recordings),
                "tracks": sum(len(rec.tracks) for rec in recordings),
                "frames": int(sum(rec.frame_ids.size for rec in recordings)),
                "track_frames": int(sum(len(t) for rec in recordings for t in rec.tracks)),
            },
        }
        atomic_write_json(tmp / MANIFEST, manifest)
    return root


def _load_arrays(path: Path) -> dict[str, np.ndarray]:
    if path.suffix == ".pkl":
        payload = load_restricted_pickle(path)
        if not isinstance(payload, dict):
            raise DataError(str(path), "pickle", f"holds a {type(payload).__name__}", "a dict")
        return {str(k): np.asarray(v) for k, v in payload.items()}
    try:
        with np.load(path, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as err:
        raise DataError(str(path), "file", f"unreadable or truncated ({err})") from err


def _require(path: Path, arrays: dict[str, np.ndarray], name: str, dtype: type) -> np.ndarray:
    if name not in arrays:
        raise DataError(str(path), name, "missing", f"keys {sorted(arrays)} to include '{name}'")
    value = arrays[name]
    if not np.issubdtype(value.dtype, np.number):
        raise DataError(str(path), name, f"dtype {value.dtype}", "a numeric array")
    return value.astype(dtype, copy=False)


def read_manifest(root: str | Path) -> dict[str, Any]:
    root = Path(root)
    if not root.is_dir():
        raise DataError(str(root), "data root", "no such folder", "a dataset folder")
    path = root / MANIFEST
    if not path.is_file():
        raise DataError(str(path), "file", "missing", f"a {MANIFEST} at the dataset root")
    try:
        manifest = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DataError(str(path), "file", f"not valid JSON ({err})") from err
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise DataError(str(path), "format_version", f"{version!r}", f"{FORMAT_VERSION}")
    for key in ("image_size", "dt"):
        if key not in manifest:
            raise DataError(str(path), key, "missing")
    return manifest


def read_recording(
    video_dir: Path, image_size: tuple[int, int], dt: float, drop_bad_tracks: bool = False
) -> tuple[Recording, list[str]]:
    """Read one video folder (ego odometry and its tracks) into a validated ``Recording``.

    A bad track raises ``DataError``, or with ``drop_bad_tracks`` is left out and its problem
    returned in the list (the caller counts and logs them).
    """
    ego_path = video_dir / EGO_FILE
    if not ego_path.is_file():
        raise DataError(str(ego_path), "file", "missing", "per-video ego odometry")
    ego = _load_arrays(ego_path)
    video = Recording(
        video_id=video_dir.name,
        frame_ids=_require(ego_path, ego, "frame_id", np.int64),
        ego_imu=_require(ego_path, ego, "imu", np.float64),
        ego_orb=_require(ego_path, ego, "orb", np.float64),
        image_size=image_size,
        dt=dt,
        ego_valid=ego["valid"].astype(bool) if "valid" in ego else None,
    )
    check_recording(video, source=str(ego_path))
    tracks = []
    track_dir = video_dir / TRACK_DIR
    dropped: list[str] = []
    for path in sorted(track_dir.glob("*.npz")) + sorted(track_dir.glob("*.pkl")):
        try:
            tracks.append(_read_track(path, video.frame_ids))
        except DataError as err:
            if not drop_bad_tracks:
                raise
            dropped.append(str(err))
    return replace(video, tracks=tuple(tracks)), dropped


def _read_track(path: Path, video_frames: np.ndarray) -> Track:
    arrays = _load_arrays(path)
    frame_ids = _require(path, arrays, "frame_id", np.int64)
    flow = _require(path, arrays, "flow", np.float32) if "flow" in arrays else None
    track = Track(path.stem, frame_ids, _require(path, arrays, "bbox", np.float64), flow)
    check_track(track, video_frames, str(path))
    if "ego_motion" in arrays:
        motion = _require(path, arrays, "ego_motion", np.float64)
        if motion.shape != (len(track), 3):
            raise DataError(str(path), "ego_motion", f"shape {motion.shape}", f"({len(track)}, 3)")
    return track


def read_dataset(root: str | Path, drop_bad_tracks: bool = False) -> Dataset:
    """Read and validate every video of a dataset folder; the first problem raises ``DataError``.

    With ``drop_bad_tracks`` a broken track file is left out instead (counted and logged); a
    broken video-level file still raises.
    """
    root = Path(root)
    manifest = read_manifest(root)
    width, height = (int(v) for v in manifest["image_size"])
    dt = float(manifest["dt"])
    video_dirs = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not video_dirs:
        raise DataError(str(root), "videos", "the folder holds no video folders")
    recordings, dropped = [], []
    for video_dir in video_dirs:
        rec, bad = read_recording(video_dir, (width, height), dt, drop_bad_tracks)
        recordings.append(rec)
        dropped.extend(bad)
    if dropped:
        log.warning(
            "dropped %d bad track file(s) from %s; first: %s", len(dropped), root, dropped[0]
        )
    log.info(
        "read %d videos, %d tracks from %s",
        len(recordings),
        sum(len(r.tracks) for r in recordings),
        root,
    )
    return Dataset(root, manifest, tuple(recordings), tuple(dropped))
