"""KITTI tracking -> canonical ``Recording``s, from either layout a user may have.

- ``official``: the download from the KITTI site, ``[training/]label_02/NNNN.txt``,
  ``oxts/NNNN.txt`` (raw 30-column rows), ``calib/NNNN.txt`` and, when present,
  ``image_02/NNNN/*.png`` (then the box stream gets ROI-pooled OpenCV flow, see ``kitti_flow``).
  It has no visual odometry: ORB rows need ``poses_orbslam3/`` beside it.
- ``derived``: ``label_02/``, ``poses_oxts/`` and ``poses_orbslam3/`` pose files (what
  ``../shared/data/kitti_tracking`` holds).
``layout: auto`` picks by what the folder holds. Odometry conventions: ``kitti_motion``.

Labels (one object per line: ``frame track_id type truncated occluded alpha x1 y1 x2 y2 ...``):
vehicle classes from config; ``DontCare`` rows (track id -1) are skipped; every other line must
have whole-number frame and track ids, a frame inside the pose file, a finite box with x2 > x1
and y2 > y1, and no (frame, track) pair twice; each problem is named by file and line. Frame 0
has no odometry (backward differences): it is kept for boxes but marked not measured, so ego
windows start at frame 1. Files in the label folder not named ``NNNN.txt`` are skipped (with a
warning), hidden ones (``._0000.txt``) silently. Over 250 lines because two layouts share one
label reader and one set of line checks; odometry maths and flow live in their own modules.
"""

from __future__ import annotations

import logging
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.core.files import read_text
from nemo_lab.data.frames import frame_files, image_header_size
from nemo_lab.data.recording import (
    FRAME_ID_MAX,
    Recording,
    Track,
    check_ego_motion,
    check_geometry,
    check_recording,
)
from nemo_lab.data.sources.kitti_motion import (
    imu_from_poses,
    orb_from_camera_poses,
    read_oxts_file,
    read_pose_file,
)
from nemo_lab.data.sources.layouts import layout_hint
from nemo_lab.data.splits import refuse_repeats
from nemo_lab.data.video import FlowConfig, check_flow

log = logging.getLogger(__name__)

LABEL_COLUMNS = 17
LAYOUTS = ("auto", "official", "derived")
# The object types of KITTI labels (tracking writes Person, the object benchmark
# Person_sitting; DontCare rows are skipped, never a track).
KITTI_CLASSES = (
    "Car",
    "Van",
    "Truck",
    "Pedestrian",
    "Person",
    "Person_sitting",
    "Cyclist",
    "Tram",
    "Misc",
)
_SEQUENCE_FILE = re.compile(r"(\d{1,6})\.txt")


@dataclass
class KittiConfig:
    """``data.kitti``: which layout, which classes, how the odometry is derived."""

    layout: str = "auto"  # auto | official (the KITTI download) | derived (pose files)
    classes: list[str] = field(default_factory=lambda: ["Car", "Van", "Truck"])
    smoothing_frames: int = 1
    orb_unit_translation: bool = True
    image_size: list[int] = field(default_factory=lambda: [1242, 375])
    dt: float = 0.1
    images: bool = True  # compute ROI-pooled flow from image_02/ when the folder has it
    flow: FlowConfig = field(default_factory=FlowConfig)


@dataclass(frozen=True)
class KittiLayout:
    """Where a KITTI folder keeps labels, vehicle poses (raw or derived) and the rest."""

    name: str  # official | derived
    labels: Path
    vehicle: Path  # oxts/ (official) or poses_oxts/ (derived)
    orb: Path | None  # poses_orbslam3/ when present
    calib: Path | None
    images: Path | None  # image_02/ when present


def find_layout(root: str | Path, layout: str = "auto") -> KittiLayout:
    """The layout of ``root`` (or of ``root/training``), or a ``DataError`` saying what is
    missing. ``layout`` forces one of ``official`` / ``derived``."""
    root = Path(root)
    if layout not in LAYOUTS:
        raise DataError(str(root), "data.kitti.layout", f"{layout!r}", " | ".join(LAYOUTS))
    if not root.is_dir():
        raise DataError(str(root), "data.root", "no such folder", "a KITTI tracking folder")
    base = root / "training" if (root / "training" / "label_02").is_dir() else root
    official = (base / "oxts").is_dir()
    derived = (base / "poses_oxts").is_dir()
    if not (base / "label_02").is_dir() or not (official or derived):
        raise DataError(
            str(root),
            "data.root",
            "no label_02/ with oxts/ (official) or poses_oxts/ (derived) beside it",
            "a KITTI tracking folder (the download's training/, or label_02 + poses_oxts)"
            + layout_hint(root, "kitti"),
        )
    name = ("official" if official else "derived") if layout == "auto" else layout
    if name == "official" and not official:
        raise DataError(str(base), "oxts", "missing", "the official layout's oxts/ folder")
    if name == "derived" and not derived:
        raise DataError(str(base), "poses_oxts", "missing", "the derived layout's poses_oxts/")

    def optional(folder: str) -> Path | None:
        return base / folder if (base / folder).is_dir() else None

    return KittiLayout(
        name,
        base / "label_02",
        base / ("oxts" if name == "official" else "poses_oxts"),
        optional("poses_orbslam3"),
        optional("calib"),
        optional("image_02") if name == "official" else None,
    )


def available_sequences(layout: KittiLayout) -> list[int]:
    """Sequence numbers with a label file; other files are skipped (hidden ones silently)."""
    numbers = []
    for path in sorted(layout.labels.iterdir()):
        match = _SEQUENCE_FILE.fullmatch(path.name)
        if match:
            numbers.append(int(match.group(1)))
        elif not path.name.startswith("."):
            log.warning("skipping %s: not a label file named NNNN.txt", path)
    if not numbers:
        raise DataError(str(layout.labels), "files", "no NNNN.txt label file", "KITTI labels")
    return numbers


def _whole(path: Path, line: int, field: str, text: str, low: int, high: int) -> int:
    try:
        value = float(text)
    except ValueError as err:
        raise DataError(f"{path}:{line}", field, f"{text!r} is not a number") from err
    if not np.isfinite(value) or value != round(value) or not low <= value <= high:
        raise DataError(f"{path}:{line}", field, f"{text!r}", f"a whole number in [{low}, {high}]")
    return int(value)


def read_labels(path: Path, classes: Sequence[str], frames: int) -> list[Track]:
    """Vehicle tracks of one label file whose sequence has ``frames`` frames of poses."""
    wanted = set(classes)
    by_track: dict[int, dict[int, tuple[int, list[float]]]] = {}
    for line_no, line in enumerate(read_text(path).splitlines(), 1):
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
        frame = _whole(path, line_no, "frame", parts[0], 0, FRAME_ID_MAX)
        track_id = _whole(path, line_no, "track_id", parts[1], -1, FRAME_ID_MAX)
        if track_id < 0 or parts[2] not in wanted:
            continue
        if frame >= frames:
            raise DataError(
                f"{path}:{line_no}",
                "frame",
                f"{frame}, beyond the {frames} frames of the sequence's poses",
                "a frame the pose file covers",
            )
        try:
            box = [float(v) for v in parts[6:10]]
        except ValueError as err:
            raise DataError(f"{path}:{line_no}", "bbox", "not numbers") from err
        if not all(np.isfinite(box)):
            raise DataError(f"{path}:{line_no}", "bbox", f"{box}", "finite numbers")
        if box[2] <= box[0] or box[3] <= box[1]:
            raise DataError(f"{path}:{line_no}", "bbox", f"{box}", "x2 > x1 and y2 > y1")
        rows = by_track.setdefault(track_id, {})
        if frame in rows:
            raise DataError(
                f"{path}:{line_no}",
                "frame",
                f"track {track_id} at frame {frame} again (first at line {rows[frame][0]})",
                "one box per track and frame",
            )
        rows[frame] = (line_no, box)
    tracks = []
    for track_id, rows in sorted(by_track.items()):
        frame_ids = np.array(sorted(rows), dtype=np.int64)
        boxes = np.array([rows[f][1] for f in frame_ids], dtype=np.float64)
        tracks.append(Track(f"{track_id:04d}", frame_ids, boxes, None))
    return tracks


def read_calib(path: Path) -> dict[str, np.ndarray]:
    """Matrices of a ``calib/NNNN.txt`` (``P2: 12 numbers`` ...); P2 (left colour) required."""
    matrices = {}
    for line_no, line in enumerate(read_text(path).splitlines(), 1):
        parts = line.replace(":", " ", 1).split()
        if not parts:
            continue
        try:
            matrices[parts[0]] = np.array([float(v) for v in parts[1:]])
        except ValueError as err:
            raise DataError(f"{path}:{line_no}", parts[0], "not numbers") from err
    if matrices.get("P2", np.zeros(0)).size != 12:
        raise DataError(str(path), "P2", "missing or not 12 numbers", "a 3 x 4 projection")
    return matrices


def _image_size(
    layout: KittiLayout, name: str, cfg: Any, calib: dict[str, np.ndarray] | None
) -> tuple[int, int]:
    """The pixel geometry of a sequence's labels: its images' size (KITTI's vary, 1224-1242 x
    370-376) read from the first image's header, else ``data.kitti.image_size``. With images
    and a calibration, the left camera's principal point must lie near the image centre: frames
    resized after labelling (half-size frames of full-size labels) are refused, not read with
    boxes and flow in two geometries."""
    folder = None if layout.images is None else layout.images / name
    if folder is None or not cfg.images or not folder.is_dir():
        return tuple(int(v) for v in cfg.image_size)
    first = frame_files(folder)[0]
    width, height = image_header_size(first)
    if calib is not None:
        cx, cy = calib["P2"][2], calib["P2"][6]
        if not (0.35 * width < cx < 0.65 * width and 0.3 * height < cy < 0.7 * height):
            raise DataError(
                str(first),
                "frame",
                f"{width} x {height} px, but calib/{name}.txt puts the principal point at "
                f"({cx:.1f}, {cy:.1f}) px",
                "images of the size the calibration (and the labels) were made for",
            )
    return width, height


def read_sequence(layout: KittiLayout, sequence: int, cfg: Any) -> Recording:
    """One KITTI sequence as a ``Recording`` (video id ``NNNN``). ``cfg``: the ``data.kitti``
    node (classes, smoothing_frames, orb_unit_translation, image_size, dt)."""
    name = f"{sequence:04d}"
    if layout.name == "official":
        vehicle = read_oxts_file(layout.vehicle / f"{name}.txt")
    else:
        vehicle = read_pose_file(layout.vehicle / f"{name}.txt")
    orb = None
    orb_path = None if layout.orb is None else layout.orb / f"{name}.txt"
    if orb_path is not None and orb_path.exists():
        orb_poses = read_pose_file(orb_path)
        if orb_poses.shape[0] != vehicle.shape[0]:
            raise DataError(
                str(orb_path), "poses", f"{orb_poses.shape[0]} lines", f"{vehicle.shape[0]}"
            )
        orb = orb_from_camera_poses(orb_poses, bool(cfg.orb_unit_translation))
    calib = None
    if layout.calib is not None and (layout.calib / f"{name}.txt").exists():
        calib = read_calib(layout.calib / f"{name}.txt")
    image_size = _image_size(layout, name, cfg, calib)
    frames = vehicle.shape[0]
    if frames < 2:
        raise DataError(str(layout.vehicle / f"{name}.txt"), "poses", f"{frames} line(s)", ">= 2")
    if int(cfg.smoothing_frames) > frames:  # a mean over more than the drive: its motion gone
        raise ConfigError(
            "data.kitti.smoothing_frames",
            f"{cfg.smoothing_frames} frames, more than sequence {name}'s {frames}",
            "a window within every sequence",
        )
    dt = float(cfg.dt)
    valid = np.ones(frames, dtype=bool)
    valid[0] = False
    imu = imu_from_poses(vehicle, dt, int(cfg.smoothing_frames))
    check_ego_motion(imu, str(layout.vehicle / f"{name}.txt"), valid)
    rec = Recording(
        video_id=name,
        frame_ids=np.arange(frames, dtype=np.int64),
        ego_imu=imu,
        ego_orb=orb,
        image_size=image_size,
        dt=dt,
        tracks=tuple(read_labels(layout.labels / f"{name}.txt", list(cfg.classes), frames)),
        ego_valid=valid,
    )
    check_recording(rec, source=str(layout.labels / f"{name}.txt"))
    return rec


def check_kitti(cfg: Any) -> None:
    """Refuse ``data.kitti`` settings that would read nothing or nonsense, silently: no class, a
    class KITTI labels never hold, a smoothing window under one frame, an image size or frame
    interval that is none, a bad flow setting."""
    classes = list(cfg.classes)
    unknown = [c for c in classes if c not in KITTI_CLASSES]
    if not classes or unknown:
        problem = f"{unknown}: no KITTI label holds them" if unknown else "none"
        raise ConfigError("data.kitti.classes", problem, f"some of {list(KITTI_CLASSES)}")
    if isinstance(cfg.smoothing_frames, bool) or not cfg.smoothing_frames >= 1:
        raise ConfigError(
            "data.kitti.smoothing_frames", f"{cfg.smoothing_frames}", ">= 1 frame (1: no smoothing)"
        )
    check_geometry("data.kitti", list(cfg.image_size), cfg.dt)
    check_flow(cfg.flow, "data.kitti.flow")


def read_kitti(
    root: str | Path,
    cfg: Any,
    sequences: Iterable[int] | None = None,
    cache_dir: str | Path | None = None,
) -> tuple[Recording, ...]:
    """Every (or the given) sequence of a KITTI tracking folder (``cfg``: ``data.kitti``).
    With images (official layout, ``cfg.images``) and a ``cache_dir``, tracks get their flow."""
    check_kitti(cfg)
    layout = find_layout(root, str(cfg.layout))
    present = available_sequences(layout)
    wanted = present if sequences is None else list(sequences)
    refuse_repeats(wanted, str(root), "sequences")
    missing = sorted(set(wanted) - set(present))
    if missing or not wanted:
        problem = f"{missing} not found" if missing else "none given"
        raise DataError(str(root), "sequences", problem, f"some of {present}")
    recordings = [read_sequence(layout, s, cfg) for s in wanted]
    if layout.images is not None and cfg.images and cache_dir is not None:
        from nemo_lab.data.sources.kitti_flow import with_kitti_flow

        flow = cfg.flow if isinstance(cfg.flow, FlowConfig) else FlowConfig(**dict(cfg.flow))
        for i, rec in enumerate(recordings):
            folder = layout.images / rec.video_id
            if not folder.is_dir():
                raise DataError(str(folder), "images", "missing", "image_02/NNNN/ per sequence")
            recordings[i] = with_kitti_flow(rec, folder, flow, Path(cache_dir))
    log.info("KITTI %s layout: %d sequences from %s", layout.name, len(recordings), root)
    return tuple(recordings)
