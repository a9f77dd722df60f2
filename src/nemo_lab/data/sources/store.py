"""The on-disk dataset layout (HEV-I / FOL style) and its one writer and one reader.

::

    DIR/manifest.json                  format version, image size, dt, camera, counts, generator
    DIR/<video>/ego.npz                frame_id (F,), imu (F, 2), orb (F, 3)
    DIR/<video>/tracks/<track>.npz     frame_id (T,), bbox (T, 4) xyxy px, ego_motion (T, 3),
                                       flow (T, 5, 5, 2) when the dataset has flow
    DIR/<video>/tracks/<track>.pkl     legacy: a dict with the same keys, read restricted

Full description with units: docs/DATA_LAYOUT.md. Near 300 lines because the writer and the
reader of one format belong together, and the reader carries every bound and check a hostile
folder needs (sizes before reading, counts against the manifest, names) next to what it reads.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import (
    atomic_directory,
    atomic_write,
    atomic_write_json,
    list_folder,
    read_json,
)
from nemo_lab.core.outputs import guard_output
from nemo_lab.data.recording import (
    EGO_BYTES_PER_FRAME,
    FILE_OVERHEAD_BYTES,
    MAX_VIDEO_FRAMES,
    TRACK_BYTES_PER_FRAME,
    Recording,
    Track,
    all_have_flow,
    check_geometry,
    check_recording,
    check_track,
)
from nemo_lab.data.sources.arrays import load_npz, numeric
from nemo_lab.data.sources.layouts import MANIFEST, layout_hint
from nemo_lab.data.sources.safe_pickle import load_restricted_pickle

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
EGO_FILE = "ego.npz"
TRACK_DIR = "tracks"
BBOX_FORMAT = "xyxy_px"  # the one box format of the layout: x1, y1, x2, y2 in pixels
# Numbers per frame of each array a track file may hold (bounds what a file may declare).
TRACK_WIDTHS = {"frame_id": 1, "bbox": 4, "flow": 50, "ego_motion": 3}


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
    inputs: Iterable[str | Path] = (),
) -> Path:
    """Write recordings in our layout. The folder appears only once it is complete; it may
    replace only an earlier dataset of ours, never a folder that is, holds or lies inside one
    of ``inputs`` (what the recordings were read from)."""
    guard_output(root, inputs, replaceable=is_dataset)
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
            ego = {"frame_id": rec.frame_ids, "imu": rec.ego_imu}
            if rec.ego_orb is not None:
                ego["orb"] = rec.ego_orb
            if rec.ego_valid is not None:
                ego["valid"] = rec.ego_valid
            _save_npz(video_dir / EGO_FILE, **ego)
            index = {int(f): i for i, f in enumerate(rec.frame_ids)}
            for track in rec.tracks:
                rows = np.array([index[int(f)] for f in track.frame_ids], dtype=np.int64)
                arrays = {"frame_id": track.frame_ids, "bbox": track.boxes}
                if rec.ego_orb is not None:
                    arrays["ego_motion"] = rec.ego_orb[rows]
                if track.flow is not None:
                    arrays["flow"] = track.flow
                _save_npz(video_dir / TRACK_DIR / f"{track.track_id}.npz", **arrays)
        manifest = {
            "format_version": FORMAT_VERSION,
            "image_size": list(sizes.pop()),
            "dt": dts.pop(),
            "bbox_format": BBOX_FORMAT,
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


def _load_arrays(path: Path, frames: int, widths: dict[str, int]) -> dict[str, np.ndarray]:
    """The arrays of one file of a video with ``frames`` frames; ``widths`` numbers per frame."""
    limit = frames * TRACK_BYTES_PER_FRAME + FILE_OVERHEAD_BYTES
    if path.suffix == ".pkl":
        payload = load_restricted_pickle(path, limit)
        if not isinstance(payload, dict):
            raise DataError(str(path), "pickle", f"holds a {type(payload).__name__}", "a dict")
        return {str(k): v for k, v in payload.items()}
    return load_npz(path, {k: w * frames for k, w in widths.items()}, limit)


def _require(path: Path, arrays: dict[str, object], name: str, integer: bool = False) -> np.ndarray:
    if name not in arrays:
        raise DataError(str(path), name, "missing", f"keys {sorted(arrays)} to include '{name}'")
    return numeric(arrays[name], str(path), name, integer=integer)


def is_dataset(root: Path) -> bool:
    """Whether ``root`` holds a dataset we wrote (its manifest names our format)."""
    try:
        return read_manifest(root).get("format_version") == FORMAT_VERSION
    except DataError:
        return False


def read_manifest(root: str | Path) -> dict[str, Any]:
    """The manifest of a dataset folder, its fields checked (types, ranges, counts' shape)."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(str(root), "data root", "no such folder", "a dataset folder")
    path = root / MANIFEST
    if not path.exists():
        raise DataError(
            str(path),
            "file",
            "missing",
            f"a {MANIFEST} at the dataset root{layout_hint(root, 'folder')}",
        )
    manifest = read_json(path)
    if not isinstance(manifest, dict):
        raise DataError(str(path), "file", f"holds a {type(manifest).__name__}", "a JSON object")
    version = manifest.get("format_version")
    if version != FORMAT_VERSION:
        raise DataError(str(path), "format_version", f"{version!r}", f"{FORMAT_VERSION}")
    for key in ("image_size", "dt"):
        if key not in manifest:
            raise DataError(str(path), key, "missing")
    size = manifest["image_size"]
    check_geometry(str(path), tuple(size) if isinstance(size, list) else size, manifest["dt"])
    # Boxes of another format, or a flow flag that is not a flag, would be read wrongly, silently.
    if manifest.get("bbox_format", BBOX_FORMAT) != BBOX_FORMAT:
        raise DataError(
            str(path), "bbox_format", f"{manifest['bbox_format']!r}", f"{BBOX_FORMAT!r}"
        )
    if not isinstance(manifest.get("generator", {}), dict | None):  # recorded with each run
        raise DataError(str(path), "generator", f"{manifest['generator']!r}"[:80], "a JSON object")
    if not isinstance(manifest.get("has_flow", False), bool):
        raise DataError(str(path), "has_flow", f"{manifest['has_flow']!r}", "true or false")
    counts = manifest.get("counts", {})
    if not isinstance(counts, dict) or not all(
        isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in counts.values()
    ):
        raise DataError(str(path), "counts", f"{counts!r}", "non-negative whole numbers")
    return manifest


def _check_counts(path: Path, counts: dict[str, int], found: dict[str, int]) -> None:
    for key, value in found.items():
        if key in counts and counts[key] != value:
            raise DataError(
                str(path), f"counts.{key}", f"says {counts[key]}", f"{value}, as the files hold"
            )


def read_recording(
    video_dir: Path,
    image_size: tuple[int, int],
    dt: float,
    drop_bad_tracks: bool = False,
    max_frames: int = MAX_VIDEO_FRAMES,
    need_flow: bool = False,
) -> tuple[Recording, list[str]]:
    """Read one video folder (ego odometry and its tracks) into a validated ``Recording``.

    A bad track raises ``DataError``, or with ``drop_bad_tracks`` is left out and its problem
    returned in the list (the caller counts and logs them). ``max_frames`` bounds the odometry
    file; every track file is then bounded by the frames the video has. ``need_flow`` (the
    manifest's ``has_flow``): a track without flow is a bad track, not a dataset that quietly
    trains every row without flow.
    """
    ego_path = video_dir / EGO_FILE
    if not ego_path.exists():
        raise DataError(str(ego_path), "file", "missing", "per-video ego odometry")
    ego = load_npz(
        ego_path,
        {"frame_id": max_frames, "imu": 2 * max_frames, "orb": 3 * max_frames, "valid": max_frames},
        max_frames * EGO_BYTES_PER_FRAME + FILE_OVERHEAD_BYTES,
    )
    valid = None
    if "valid" in ego:
        if ego["valid"].dtype != np.bool_:
            raise DataError(str(ego_path), "valid", f"dtype {ego['valid'].dtype}", "booleans")
        valid = ego["valid"]
    video = Recording(
        video_id=video_dir.name,
        frame_ids=_require(ego_path, ego, "frame_id", integer=True),
        ego_imu=_require(ego_path, ego, "imu"),
        ego_orb=_require(ego_path, ego, "orb") if "orb" in ego else None,
        image_size=image_size,
        dt=dt,
        ego_valid=valid,
    )
    check_recording(video, source=str(ego_path))
    tracks = []
    track_dir = video_dir / TRACK_DIR
    dropped: list[str] = []
    paths = list_folder(track_dir, "tracks", (".npz", ".pkl")) if track_dir.is_dir() else []
    stems = [p.stem for p in paths]
    twice = sorted({s for s in stems if stems.count(s) > 1})
    if twice:
        raise DataError(
            str(track_dir), "tracks", f"track {twice[0]} as both .npz and .pkl", "one file a track"
        )
    for path in paths:
        try:
            tracks.append(_read_track(path, video, need_flow))
        except DataError as err:
            if not drop_bad_tracks:
                raise
            dropped.append(str(err))
    return replace(video, tracks=tuple(tracks)), dropped


def _read_track(path: Path, video: Recording, need_flow: bool) -> Track:
    """One track file; its ``ego_motion`` (the FOL key, not read) must be the video's ``orb``
    rows at its frames where ``ego.npz`` has them: a track saying otherwise contradicts the
    odometry that is used."""
    video_frames, image_size = video.frame_ids, video.image_size
    arrays = _load_arrays(path, video_frames.size, TRACK_WIDTHS)
    if need_flow and "flow" not in arrays:
        raise DataError(
            str(path), "flow", "missing", "ROI-pooled flow in every track (manifest: has_flow)"
        )
    frame_ids = _require(path, arrays, "frame_id", integer=True)
    flow = _require(path, arrays, "flow").astype(np.float32) if "flow" in arrays else None
    track = Track(path.stem, frame_ids, _require(path, arrays, "bbox"), flow)
    check_track(track, video_frames, str(path), image_size)
    if "ego_motion" in arrays:
        motion = _require(path, arrays, "ego_motion")
        if motion.shape != (len(track), 3):
            raise DataError(str(path), "ego_motion", f"shape {motion.shape}", f"({len(track)}, 3)")
        if video.ego_orb is not None:
            orb = video.ego_orb[np.searchsorted(video_frames, frame_ids)]
            differs = ~np.isclose(motion, orb, rtol=1e-6, atol=1e-9).all(1)
            if differs.any():
                frame = int(frame_ids[differs.argmax()])
                raise DataError(
                    str(path),
                    "ego_motion",
                    f"differs from ego.npz's orb at frame {frame}",
                    "the video's orb rows at the track's frames",
                )
    return track


def read_dataset(root: str | Path, drop_bad_tracks: bool = False) -> Dataset:
    """Read and validate every video of a dataset folder; the first problem raises ``DataError``.

    With ``drop_bad_tracks`` a broken track file is left out instead (counted and logged); a
    broken video-level file still raises.
    """
    root = Path(root)
    manifest = read_manifest(root)
    width, height = manifest["image_size"]
    dt = float(manifest["dt"])
    counts = manifest.get("counts", {})
    max_frames = min(counts.get("frames", MAX_VIDEO_FRAMES), MAX_VIDEO_FRAMES)
    video_dirs = list_folder(root, "videos", dirs=True)
    if not video_dirs:
        raise DataError(str(root), "videos", "the folder holds no video folders")
    recordings, dropped = [], []
    for video_dir in video_dirs:
        rec, bad = read_recording(
            video_dir,
            (width, height),
            dt,
            drop_bad_tracks,
            max_frames,
            manifest.get("has_flow", False),
        )
        recordings.append(rec)
        dropped.extend(bad)
    _check_counts(
        root / MANIFEST,
        counts,
        {
            "videos": len(recordings),
            "tracks": sum(len(r.tracks) for r in recordings) + len(dropped),
            "frames": sum(int(r.frame_ids.size) for r in recordings),
        },
    )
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
