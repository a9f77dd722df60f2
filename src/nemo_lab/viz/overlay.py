"""Forecasts drawn on a video: what a person watching a clip needs to read them.

Per frame: the time and frame number, a legend, and for every track forecast at that frame its
current box with the track id, its past centres, and its ``top`` best-ranked futures (the
model's own ranking, rank 1 = most likely) as thick polylines ending in their final boxes.
Colours are by rank, the same in every frame, so the legend holds throughout.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from nemo_lab.core.files import atomic_path

RANK_COLOURS_BGR = [(40, 40, 230), (40, 200, 250), (60, 200, 60), (230, 160, 40), (200, 80, 200)]
WHITE, BLACK = (255, 255, 255), (0, 0, 0)


def _text(canvas: np.ndarray, text: str, at: tuple[int, int], colour, scale: float) -> None:
    """Text with a dark outline, readable on any background."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    thick = max(1, round(2 * scale))
    cv2.putText(canvas, text, at, font, scale, BLACK, thick + 2, cv2.LINE_AA)
    cv2.putText(canvas, text, at, font, scale, colour, thick, cv2.LINE_AA)


def _legend(canvas: np.ndarray, top: int, scale: float) -> None:
    height = canvas.shape[0]
    step = round(22 * scale * 2)
    y0 = height - step * (top + 1) - 8
    _text(canvas, "current box, track id", (12, y0), WHITE, scale)
    for rank in range(top):
        colour = RANK_COLOURS_BGR[rank % len(RANK_COLOURS_BGR)]
        y = y0 + step * (rank + 1)
        cv2.line(canvas, (12, y - 5), (42, y - 5), colour, 3)
        label = "mode 1 (most likely)" if rank == 0 else f"mode {rank + 1}"
        _text(canvas, label, (50, y), colour, scale)


def _centres(boxes: np.ndarray) -> np.ndarray:
    return np.stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2], -1)


def write_overlay(
    path: Path,
    frames: Iterator[np.ndarray],
    track_ids: list[str],
    windows,
    t_obs: int,
    modes: np.ndarray,
    ranks: np.ndarray,
    fps: float,
    top: int,
) -> Path:
    """``modes`` (N, K, T, 4) xyxy px and ``ranks`` (N, K) of the N forecast windows."""
    by_frame: dict[int, list[int]] = {}
    for i in range(len(windows)):
        by_frame.setdefault(int(windows.start_frame[i]) + t_obs - 1, []).append(i)
    top = min(top, modes.shape[1])
    with atomic_path(path) as tmp:
        _draw(tmp, frames, by_frame, track_ids, windows, modes, ranks, fps, top)
    return path


def _draw(path, frames, by_frame, track_ids, windows, modes, ranks, fps, top) -> None:
    from tqdm import tqdm

    writer = None
    for t, frame in enumerate(tqdm(frames, desc="annotated video", unit="frame")):
        canvas = frame.copy() if frame.ndim == 3 else cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR)
        height, width = canvas.shape[:2]
        if writer is None:
            writer = cv2.VideoWriter(
                str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height)
            )
        scale = max(0.4, height / 900)
        line = max(2, round(height / 300))
        for i in by_frame.get(t, []):
            past = windows.boxes[i]
            cv2.polylines(canvas, [_centres(past).astype(np.int32)], False, WHITE, line)
            x1, y1, x2, y2 = past[-1].astype(int)
            cv2.rectangle(canvas, (x1, y1), (x2, y2), WHITE, line)
            _text(canvas, track_ids[int(windows.track[i])], (x1, max(12, y1 - 6)), WHITE, scale)
            for k in np.argsort(ranks[i])[:top][::-1]:  # the most likely drawn last, on top
                colour = RANK_COLOURS_BGR[int(ranks[i, k]) % len(RANK_COLOURS_BGR)]
                future = modes[i, k]
                centres = np.vstack([_centres(past[-1:]), _centres(future)])
                cv2.polylines(canvas, [centres.astype(np.int32)], False, colour, line)
                fx1, fy1, fx2, fy2 = future[-1].astype(int)
                cv2.rectangle(canvas, (fx1, fy1), (fx2, fy2), colour, max(1, line - 1))
        _text(canvas, f"t = {t / fps:5.1f} s   frame {t}", (12, round(30 * scale)), WHITE, scale)
        if by_frame:
            _legend(canvas, top, scale)
        writer.write(canvas)
    if writer is not None:
        writer.release()
