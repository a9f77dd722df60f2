"""The canonical in-memory type of a recorded drive: every adapter produces it, every consumer
reads it.

Units and frames (see docs/DATA_LAYOUT.md):
- ``ego_imu[t] = (speed m/s, yaw rate rad/s)``, yaw rate positive when turning left.
- ``ego_orb[t] = (yaw change rad, x, z)``: the camera motion from frame t-1 to t, yaw about the
  camera's vertical axis (positive left), translation in the camera frame of t-1 (x right,
  z forward), unit length when the source is monocular (up to scale); None when the source has
  no visual odometry (rows that need it then refuse the data).
- boxes are ``x1, y1, x2, y2`` in pixels of the source image; flow is ROI-pooled optical flow
  (T, 5, 5, 2) in pixels per frame, ``flow[t]`` being the motion from frame t-1 to t.

Box policy: a box may reach beyond the image (detectors and truncated objects do), but a box
that does not overlap the image at all is refused: nothing of it was seen; so is a box corner or
a flow vector more than ``MAX_SIDES_BEYOND`` image sides beyond it, and visual odometry no camera
gives (a yaw change beyond half a turn, a step longer than ``max_orb_step``): finite values that
are a broken file, and that would overflow float32 once a loss squares them.
Frame ids are whole numbers in [0, 2^31 - 1]; video and track ids name files, so they are
plain names (letters, digits, '.', '_', '-').
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import safe_name

FLOW_GRID = 5
FRAME_ID_MAX = 2**31 - 1  # frame ids count frames: far below int64, so differences never wrap
# What one frame of a track or of a video's odometry can take in any file format we read
# (float64 box, 5 x 5 x 2 flow, ego motion, frame id; twice that for container overhead), and a
# fixed allowance per file: a file bigger than its frames need is refused before it is read.
TRACK_BYTES_PER_FRAME = 2 * 8 * (1 + 4 + FLOW_GRID * FLOW_GRID * 2 + 3)
EGO_BYTES_PER_FRAME = 2 * 8 * (1 + 2 + 3 + 1)
FILE_OVERHEAD_BYTES = 64 * 1024
MAX_VIDEO_FRAMES = 10_000_000  # about 11 days at 10 Hz: the bound when nothing tighter is known
MAX_SIDES_BEYOND = 10  # box corners and flow within this many image sides of the image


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

    def step_rows(self, frame_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Its steps from one frame to the next (none across a gap): ``follows`` (T - 1,),
        whether frame i + 1 follows frame i, and the row in the recording's ``frame_ids`` of
        each step's later frame."""
        follows = np.diff(self.frame_ids) == 1
        return np.searchsorted(frame_ids, self.frame_ids[1:][follows]), follows


@dataclass(frozen=True)
class Recording:
    """One video: per-frame ego odometry from two sources, and the tracks seen in it."""

    video_id: str
    frame_ids: np.ndarray
    ego_imu: np.ndarray
    ego_orb: np.ndarray | None
    image_size: tuple[int, int]
    dt: float
    tracks: tuple[Track, ...] = field(default_factory=tuple)
    ego_valid: np.ndarray | None = None
    """Per frame, False where the odometry is filled in rather than measured (frame 0 of
    differenced poses); ego windows never include such frames. None means all measured."""

    @property
    def has_flow(self) -> bool:
        return bool(self.tracks) and all(t.flow is not None for t in self.tracks)

    @property
    def has_orb(self) -> bool:
        return self.ego_orb is not None

    def with_flow(self, flows: Sequence[np.ndarray]) -> Recording:
        """The same recording with ``flows[i]`` (T_i, 5, 5, 2) as the flow of track i."""
        tracks = tuple(replace(t, flow=f) for t, f in zip(self.tracks, flows, strict=True))
        return replace(self, tracks=tracks)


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
    if frame_ids.dtype.kind not in "iu":
        raise DataError(source, name, f"dtype {frame_ids.dtype}", "integer frame ids")
    if frame_ids.size and (frame_ids.min() < 0 or frame_ids.max() > FRAME_ID_MAX):
        bad = int(frame_ids.min() if frame_ids.min() < 0 else frame_ids.max())
        raise DataError(source, name, f"frame id {bad}", f"frame ids in [0, {FRAME_ID_MAX}]")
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


def check_track(
    track: Track, video_frames: np.ndarray, source: str, image_size: tuple[int, int] | None = None
) -> None:
    """Raise ``DataError`` unless the track is well formed, lies inside its video's frames and
    (given ``image_size``) every box overlaps the image."""
    safe_name(track.track_id, source, "track_id")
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
    if np.all(np.abs(track.boxes) <= 1.0):  # no vehicle is seen within one pixel all along
        raise DataError(
            source,
            "bbox",
            f"every box of track {track.track_id} lies within [-1, 1] px: normalised "
            "coordinates (a YOLO-style file, say), read as pixels",
            "boxes in pixels of the image, x1 y1 x2 y2",
        )
    if image_size is not None:
        _within_image(track, source, image_size)
    if track.flow is not None:
        _shape(source, "flow", track.flow, (n, FLOW_GRID, FLOW_GRID, 2))
        _finite(source, "flow", track.flow)
        if image_size is not None:
            sides = np.asarray(image_size, dtype=np.float64)
            far = np.abs(track.flow) > MAX_SIDES_BEYOND * sides
            if np.any(far):
                at = int(np.argwhere(far)[0][0])
                raise DataError(
                    source,
                    "flow",
                    f"{np.abs(track.flow[at]).max():.4g} px a frame at frame "
                    f"{int(track.frame_ids[at])}",
                    f"flow within {MAX_SIDES_BEYOND} image sides ({image_size[0]} x "
                    f"{image_size[1]} image)",
                )
    missing = np.setdiff1d(track.frame_ids, video_frames)
    if missing.size:
        raise DataError(
            source,
            "frame_id",
            f"{missing.size} frame(s) the video has no ego odometry for, first {int(missing[0])}",
            f"frames within the video's {video_frames.size} odometry frames",
        )


def _within_image(track: Track, source: str, image_size: tuple[int, int]) -> None:
    """Every box overlaps the image, its corners within ``MAX_SIDES_BEYOND`` sides of it."""
    width, height = image_size
    b = track.boxes
    outside = (b[:, 2] <= 0) | (b[:, 0] >= width) | (b[:, 3] <= 0) | (b[:, 1] >= height)
    sides = np.array([width, height, width, height], dtype=np.float64)
    far = np.any((b < -MAX_SIDES_BEYOND * sides) | (b > (MAX_SIDES_BEYOND + 1) * sides), 1)
    for wrong, what, expected in (
        (outside, "lies wholly outside", "boxes that overlap the image"),
        (far, "reaches beyond", f"box corners within {MAX_SIDES_BEYOND} image sides of it"),
    ):
        if np.any(wrong):
            at = int(np.argmax(wrong))
            raise DataError(
                source,
                "bbox",
                f"box {b[at].tolist()} at frame {int(track.frame_ids[at])} {what} the "
                f"{width} x {height} image",
                expected,
            )


# Beyond these an ego "motion" is a broken pose or IMU file, not a car: 100 m/s is 360 km/h;
# a yaw rate of 3 rad/s turns a car through half a circle in a second.
MAX_EGO_SPEED_MPS = 100.0
MAX_EGO_YAW_RATE_RPS = 3.0


def _motion_within(
    source: str, name: str, values: np.ndarray, limit: float, unit: str, valid: np.ndarray | None
) -> None:
    """Refuse the first measured frame (``valid``; None: all) whose |value| exceeds ``limit``."""
    wrong = ~(np.abs(values) <= limit)
    if valid is not None:
        wrong &= valid
    bad = np.flatnonzero(wrong)
    if bad.size:
        frame = int(bad[0])
        raise DataError(
            source,
            name,
            f"{values[frame]:.4g} {unit} at frame {frame}",
            f"at most {limit:.4g} {unit}: the motion jumps between frames "
            f"{max(frame - 1, 0)} and {frame}",
        )


def check_ego_motion(imu: np.ndarray, source: str, valid: np.ndarray | None = None) -> None:
    """Refuse a speed or yaw rate no road vehicle has (a GPS jump, an angle of 1e30), naming
    ``source`` and the first frame (frames marked not measured are not checked)."""
    limits = (("speed", MAX_EGO_SPEED_MPS, "m/s"), ("yaw rate", MAX_EGO_YAW_RATE_RPS, "rad/s"))
    for column, (name, limit, unit) in enumerate(limits):
        _motion_within(source, name, imu[:, column], limit, unit, valid)


def max_orb_step(dt: float) -> float:
    """The longest visual-odometry step (x, z) a frame can hold: a unit step with its noise
    (monocular, up to scale) or the metric step at ``MAX_EGO_SPEED_MPS``, whichever is longer."""
    return max(2.0, MAX_EGO_SPEED_MPS * dt)


def check_orb_motion(orb: np.ndarray, source: str, dt: float, valid: np.ndarray | None) -> None:
    """Refuse a yaw change beyond half a turn or a step longer than ``max_orb_step`` (a pose
    jump, a translation of 1e30), naming ``source`` and the first frame."""
    _motion_within(source, "orb yaw change", orb[:, 0], np.pi, "rad", valid)
    step = np.hypot(orb[:, 1], orb[:, 2])
    _motion_within(source, "orb translation", step, max_orb_step(dt), "a frame", valid)


def check_recording(rec: Recording, source: str | None = None) -> None:
    """Raise ``DataError`` naming file and field for the first problem found in ``rec``."""
    source = source or rec.video_id
    safe_name(rec.video_id, source, "video_id")
    _increasing(source, "frame_id", rec.frame_ids)
    n = rec.frame_ids.shape[0]
    if n == 0:
        raise DataError(source, "frame_id", "no frames", "at least one frame")
    _shape(source, "imu", rec.ego_imu, (n, 2))
    _finite(source, "imu", rec.ego_imu)
    check_ego_motion(rec.ego_imu, source, rec.ego_valid)
    if rec.ego_valid is not None:
        _shape(source, "valid", rec.ego_valid, (n,))
        if rec.ego_valid.dtype != np.bool_:
            raise DataError(source, "valid", f"dtype {rec.ego_valid.dtype}", "booleans")
    check_geometry(source, rec.image_size, rec.dt)
    if rec.ego_orb is not None:
        _shape(source, "orb", rec.ego_orb, (n, 3))
        _finite(source, "orb", rec.ego_orb)
        check_orb_motion(rec.ego_orb, source, rec.dt, rec.ego_valid)
    for track in rec.tracks:
        check_track(track, rec.frame_ids, f"{source}, track {track.track_id}", rec.image_size)


def same_frame_interval(dt: float, trained: float) -> bool:
    """Whether frames ``dt`` s apart are the model's steps of ``trained`` s (within 1 %)."""
    return abs(float(dt) - float(trained)) <= 0.01 * float(trained)


# The frame intervals (s) data may have: a step under 1 ms (1000 frames a second) no driving
# camera records (fps=1e9 had made a dataset of 1 ns steps, every metre near 0), and a video is
# not one frame an hour.
FRAME_INTERVAL_S = (1e-3, 3600.0)


def check_geometry(source: str, image_size: object, dt: object) -> None:
    """Image size: two positive whole numbers of pixels; dt: a frame interval in
    ``FRAME_INTERVAL_S``."""
    ok = (
        isinstance(image_size, tuple | list)
        and len(image_size) == 2
        and all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in image_size)
        and all(0 < v <= 100_000 for v in image_size)
    )
    if not ok:
        raise DataError(source, "image_size", f"{image_size!r}", "[width, height] in pixels")
    low, high = FRAME_INTERVAL_S
    if isinstance(dt, bool) or not isinstance(dt, int | float) or not (low <= dt < high):
        raise DataError(source, "dt", f"{dt!r}", f"a frame interval in [{low}, {high}) s")
