"""The one window cutter: observe ``t_obs`` frames, predict ``t_pred``, consecutive frames only.

Ego windows (Table I) are cut from each video's ego odometry; box windows (Table II) from each
track, with the ego odometry of the same frames attached.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from nemo_lab.core.errors import ConfigError
from nemo_lab.data.recording import Recording

MIN_OBSERVED = 2  # frames a window observes at least: a velocity needs two


def is_whole_at_least(value: object, low: int) -> bool:
    """Whether a setting is a whole number (not a bool) of at least ``low``: the one rule for
    horizons, strides and batch sizes."""
    return not isinstance(value, bool) and isinstance(value, int | np.integer) and value >= low


def check_horizons(t_obs: object, t_pred: object, prefix: str = "") -> None:
    """Refuse horizons no window can have (the keys named ``prefix`` + ``t_obs`` / ``t_pred``):
    fewer than two observed frames, or no frame to predict."""
    for key, value, low, why in (
        ("t_obs", t_obs, MIN_OBSERVED, " (a velocity needs two frames)"),
        ("t_pred", t_pred, 1, ""),
    ):
        if not is_whole_at_least(value, low):
            raise ConfigError(f"{prefix}{key}", f"{value!r}", f">= {low}{why}")


@dataclass(frozen=True)
class WindowSpec:
    t_obs: int = 10
    t_pred: int = 20
    stride: int = 1

    @property
    def length(self) -> int:
        return self.t_obs + self.t_pred


def window_rows(frame_ids: np.ndarray, spec: WindowSpec, origin: int | None = None) -> np.ndarray:
    """Row indices (N, length) of every window of consecutive frames, starts on a stride grid.

    A start is kept when the window's frames are consecutive and its first frame id is a multiple
    of ``stride`` away from ``origin`` (default: the sequence's first frame), so gaps never
    shift the grid; box windows use their video's first frame, so every track seen at a frame
    has its window there (the agents of one scene).
    """
    n = frame_ids.shape[0]
    if n < spec.length:
        return np.zeros((0, spec.length), dtype=np.int64)
    starts = np.arange(n - spec.length + 1)
    consecutive = frame_ids[starts + spec.length - 1] - frame_ids[starts] == spec.length - 1
    origin = frame_ids[0] if origin is None else origin
    on_grid = (frame_ids[starts] - origin) % spec.stride == 0
    starts = starts[consecutive & on_grid]
    return starts[:, None] + np.arange(spec.length)[None, :]


@dataclass(frozen=True)
class EgoWindows:
    imu: np.ndarray  # (N, L, 2)
    orb: np.ndarray | None  # (N, L, 3); None when a recording has no visual odometry
    video: np.ndarray  # (N,) index into the recordings
    start_frame: np.ndarray  # (N,)

    def __len__(self) -> int:
        return int(self.video.shape[0])


@dataclass(frozen=True)
class BoxWindows:
    boxes: np.ndarray  # (N, L, 4) xyxy px
    flow: np.ndarray | None  # (N, L, 5, 5, 2)
    imu: np.ndarray  # (N, L, 2) ego odometry of the same frames
    orb: np.ndarray | None  # (N, L, 3); None when a recording has no visual odometry
    video: np.ndarray  # (N,)
    track: np.ndarray  # (N,) index of the track inside its video
    start_frame: np.ndarray  # (N,)

    def __len__(self) -> int:
        return int(self.video.shape[0])


def _concat_or_none(parts: list[np.ndarray | None]) -> np.ndarray | None:
    return None if any(p is None for p in parts) else np.concatenate(parts)


def cut_ego_windows(
    recordings: Sequence[Recording], indices: Sequence[int], spec: WindowSpec
) -> EgoWindows:
    imu, orb, video, start = [], [], [], []
    for i in indices:
        rec = recordings[i]
        if rec.ego_valid is None:
            rows = window_rows(rec.frame_ids, spec)
        else:
            measured = np.flatnonzero(rec.ego_valid)
            rows = measured[window_rows(rec.frame_ids[measured], spec)]
        imu.append(rec.ego_imu[rows])
        orb.append(None if rec.ego_orb is None else rec.ego_orb[rows])
        video.append(np.full(rows.shape[0], i))
        start.append(rec.frame_ids[rows[:, 0]] if rows.size else np.zeros(0, np.int64))
    if not imu:
        return EgoWindows(
            np.zeros((0, spec.length, 2)),
            np.zeros((0, spec.length, 3)),
            np.zeros(0, np.int64),
            np.zeros(0, np.int64),
        )
    return EgoWindows(
        np.concatenate(imu),
        _concat_or_none(orb),
        np.concatenate(video).astype(np.int64),
        np.concatenate(start).astype(np.int64),
    )


def cut_box_windows(
    recordings: Sequence[Recording],
    indices: Sequence[int],
    spec: WindowSpec,
    with_flow: bool = True,
) -> BoxWindows:
    """Every track's windows, ordered by scene (video, first frame), then track: the agents
    seen in one frame are neighbours, so an evaluation batch holds whole scenes."""
    boxes, flow, imu, orb, video, track, start = [], [], [], [], [], [], []
    for i in indices:
        rec = recordings[i]
        for j, trk in enumerate(rec.tracks):
            rows = window_rows(trk.frame_ids, spec, origin=int(rec.frame_ids[0]))
            if not rows.size:
                continue
            ego_rows = np.searchsorted(rec.frame_ids, trk.frame_ids)[rows]
            boxes.append(trk.boxes[rows])
            if with_flow:
                flow.append(trk.flow[rows])
            imu.append(rec.ego_imu[ego_rows])
            orb.append(None if rec.ego_orb is None else rec.ego_orb[ego_rows])
            video.append(np.full(rows.shape[0], i))
            track.append(np.full(rows.shape[0], j))
            start.append(trk.frame_ids[rows[:, 0]])
    L = spec.length
    if not boxes:
        empty = np.zeros(0, np.int64)
        return BoxWindows(
            np.zeros((0, L, 4)),
            np.zeros((0, L, 5, 5, 2), np.float32) if with_flow else None,
            np.zeros((0, L, 2)),
            np.zeros((0, L, 3)),
            empty,
            empty,
            empty,
        )
    video_, track_, start_ = (np.concatenate(a).astype(np.int64) for a in (video, track, start))
    order = np.lexsort((track_, start_, video_))  # by scene: the agents of a frame together
    orb_ = _concat_or_none(orb)
    return BoxWindows(
        boxes=np.concatenate(boxes)[order],
        flow=np.concatenate(flow)[order] if with_flow else None,
        imu=np.concatenate(imu)[order],
        orb=None if orb_ is None else orb_[order],
        video=video_[order],
        track=track_[order],
        start_frame=start_[order],
    )
