"""Optical flow from video with OpenCV, and ROI pooling of it to 5 x 5 x 2 per box.

Dense flow between consecutive frames (DIS with a preset, or Farneback), optionally computed
on downscaled frames and rescaled to full-resolution pixels; then each box's region is cut
into a 5 x 5 grid and the flow averaged per cell (summed-area table, vectorised over boxes).
``flow[t]`` is the motion from frame t-1 to frame t, as everywhere in nemo_lab.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.data.recording import FLOW_GRID

DIS_PRESETS = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}
# OpenCV 5.1's DIS refuses small frames and crashes the process (a segfault) on short wide ones
# (fast preset: any height under 32 px once the width is 100 px); 32 a side ran every shape tried.
MIN_FLOW_SIDE = 32


@dataclass
class FlowConfig:
    method: str = "dis"  # dis | farneback
    dis_preset: str = "fast"  # ultrafast | fast | medium
    downscale: float = 0.5  # flow is computed on frames resized by this factor (0 < s <= 1)


FLOW_METHODS = ("dis", "farneback")


def check_flow(cfg: Any, prefix: str) -> None:
    """Refuse flow settings OpenCV cannot run (``prefix``: where they live, for the error)."""
    where = f"{prefix}." if prefix else ""
    if not 0 < cfg.downscale <= 1:
        raise ConfigError(f"{where}downscale", f"{cfg.downscale}", "a factor in (0, 1]")
    if cfg.method not in FLOW_METHODS:
        raise ConfigError(f"{where}method", f"{cfg.method!r}", " | ".join(FLOW_METHODS))
    if cfg.method == "dis" and cfg.dis_preset not in DIS_PRESETS:
        raise ConfigError(f"{where}dis_preset", f"{cfg.dis_preset!r}", " | ".join(DIS_PRESETS))


class DenseFlow:
    """Dense flow between consecutive grey frames, in full-resolution pixels per frame.

    Frames are resized to a whole number of pixels, so the factor a side really shrinks by is
    that side's own (375 px at 0.5 is 188, a factor of 0.5013); boxes and flow are mapped with
    it. Frames that end up smaller than OpenCV's flow takes are refused, naming the setting.
    """

    def __init__(self, cfg: FlowConfig):
        check_flow(cfg, "flow")
        if cfg.method == "dis":
            self._dis = cv2.DISOpticalFlow_create(DIS_PRESETS[cfg.dis_preset])
        self.cfg = cfg

    def _flow_size(self, frame: np.ndarray) -> tuple[int, int]:
        """(width, height) in whole pixels that ``frame``'s flow is computed at."""
        height, width = frame.shape[:2]
        size = (round(width * self.cfg.downscale), round(height * self.cfg.downscale))
        if min(size) < MIN_FLOW_SIDE:
            raise DataError(
                "video",
                "frames",
                f"{width} x {height} px, {size[0]} x {size[1]} px at flow.downscale "
                f"{self.cfg.downscale}",
                f"at least {MIN_FLOW_SIDE} px a side to compute flow on (a larger downscale "
                "factor, or a larger video)",
            )
        return size

    def _flow(self, previous: np.ndarray, current: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The flow at the computed size and its (x, y) factors from the frames' size."""
        size = self._flow_size(current)
        a, b = (self._grey(frame, size) for frame in (previous, current))
        if self.cfg.method == "dis":
            flow = self._dis.calc(a, b, None)
        else:
            flow = cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 15, 3, 5, 1.2, 0)
        height, width = current.shape[:2]
        return flow, np.array([size[0] / width, size[1] / height], np.float32)

    @staticmethod
    def _grey(frame: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        grey = frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        if size != (grey.shape[1], grey.shape[0]):
            grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
        return np.ascontiguousarray(grey)

    def pooled(self, previous: np.ndarray, current: np.ndarray, boxes: np.ndarray) -> np.ndarray:
        """ROI-pooled flow (N, 5, 5, 2) of ``boxes`` (N, 4) xyxy px of the full frame, in
        full-resolution pixels; pooled on the downscaled flow, so no full-size field is built."""
        flow, scale = self._flow(previous, current)
        return roi_pool(flow, boxes * np.tile(scale, 2)) / scale

    def __call__(self, previous: np.ndarray, current: np.ndarray) -> np.ndarray:
        """(H, W, 2) flow of each pixel of ``current``'s size, from ``previous`` to ``current``."""
        flow, scale = self._flow(previous, current)
        height, width = current.shape[:2]
        if flow.shape[:2] != (height, width):
            flow = cv2.resize(flow, (width, height), interpolation=cv2.INTER_LINEAR) / scale
        return flow


def roi_pool(flow: np.ndarray, boxes: np.ndarray, grid: int = FLOW_GRID) -> np.ndarray:
    """Average ``flow`` (H, W, 2) over a grid x grid split of each box (N, 4) xyxy px.

    Returns (N, grid, grid, 2); cell [i, j] is row i from the top, column j from the left.
    Cells are at least one pixel and clipped to the image.
    """
    height, width = flow.shape[:2]
    table = cv2.integral(np.ascontiguousarray(flow, dtype=np.float32), sdepth=cv2.CV_64F)
    steps = np.linspace(0.0, 1.0, grid + 1)
    # Cell edges (N, grid+1), rounded so float noise cannot push an integer edge to the next pixel.
    xs = np.round(boxes[:, 0:1] + (boxes[:, 2:3] - boxes[:, 0:1]) * steps, 6)
    ys = np.round(boxes[:, 1:2] + (boxes[:, 3:4] - boxes[:, 1:2]) * steps, 6)
    x0 = np.clip(np.floor(xs[:, :-1]), 0, width - 1).astype(int)
    x1 = np.clip(np.maximum(np.ceil(xs[:, 1:]), x0 + 1), 1, width).astype(int)
    y0 = np.clip(np.floor(ys[:, :-1]), 0, height - 1).astype(int)
    y1 = np.clip(np.maximum(np.ceil(ys[:, 1:]), y0 + 1), 1, height).astype(int)
    Y0, X0 = y0[:, :, None], x0[:, None, :]
    Y1, X1 = y1[:, :, None], x1[:, None, :]
    sums = table[Y1, X1] - table[Y0, X1] - table[Y1, X0] + table[Y0, X0]
    area = ((Y1 - Y0) * (X1 - X0))[..., None]
    return (sums / area).astype(np.float32)


def track_flow(
    frames: Iterator[np.ndarray],
    tracks: list,
    flow: DenseFlow,
    progress: bool = False,
    frame_scale: float = 1.0,
) -> list[np.ndarray]:
    """ROI-pooled flow (T, 5, 5, 2) for each track (frame ids = 0-based frame positions).

    Dense flow is computed only for frames some track is seen in; a track's value at the
    video's first frame is zero (no previous frame). ``frame_scale``: the frames' size as a
    fraction of the pixel geometry of the tracks' boxes (and of the flow returned).
    """
    wanted: dict[int, list[tuple[int, int]]] = {}
    for t, track in enumerate(tracks):
        for row, frame in enumerate(track.frame_ids.tolist()):
            wanted.setdefault(frame, []).append((t, row))
    out = [np.zeros((len(track), FLOW_GRID, FLOW_GRID, 2), np.float32) for track in tracks]
    last = max(wanted) if wanted else -1
    previous = None
    iterator = enumerate(frames)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, total=last + 1, desc="optical flow", unit="frame")
    seen = -1
    for index, frame in iterator:
        seen = index
        if index > last:
            break
        if index in wanted and previous is not None:
            members = wanted[index]
            boxes = np.stack([tracks[t].boxes[row] for t, row in members])
            pooled = flow.pooled(previous, frame, boxes * frame_scale) / frame_scale
            for (t, row), value in zip(members, pooled, strict=True):
                out[t][row] = value
        previous = frame
    if seen < last:
        raise DataError(
            "video",
            "frames",
            f"ends after {seen + 1} frames",
            f"at least {last + 1} (the tracks reach frame {last})",
        )
    return out
