"""Forecasts drawn on a video: what a person watching a clip needs to read them.

Per frame: the time and frame number, a legend, and for every track forecast at that frame its
current box with the track id, its past centres, and its ``top`` best-ranked futures (the
model's own ranking, rank 1 = most likely) as polylines, the most likely one ending in its final
box labelled with the track id (the other modes end in a dot: one box per car, so the boxes of
nearby cars can be told apart). Colours are by rank, the same in every frame, so the legend
holds throughout; text sits on a dark plate, readable at any video size and background.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from nemo_lab.core.files import atomic_path

# by rank: red, cyan, yellow, magenta, orange (BGR), each bright on the dark plates
RANK_COLOURS_BGR = [(60, 60, 255), (255, 220, 60), (60, 230, 255), (230, 90, 230), (40, 150, 255)]
WHITE, PLATE = (255, 255, 255), (30, 30, 30)


def _text(canvas: np.ndarray, text: str, at: tuple[int, int], colour, scale: float) -> None:
    """Text on a filled dark plate (an outline smears at small sizes), kept inside the frame."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    thick = max(1, round(1.6 * scale))
    (w, h), base = cv2.getTextSize(text, font, scale, thick)
    pad = max(2, round(3 * scale))
    x = int(np.clip(at[0], 0, max(0, canvas.shape[1] - w - 2 * pad)))
    y = int(np.clip(at[1], h + 2 * pad, canvas.shape[0] - base - pad))
    cv2.rectangle(canvas, (x, y - h - pad), (x + w + 2 * pad, y + base + pad), PLATE, -1)
    cv2.putText(canvas, text, (x + pad, y), font, scale, colour, thick, cv2.LINE_AA)


def _legend(canvas: np.ndarray, top: int, scale: float) -> None:
    height = canvas.shape[0]
    step = round(22 * scale * 2)
    y0 = height - step * (top + 1) - 8
    _text(canvas, "current box, track id", (12, y0), WHITE, scale)
    for rank in range(top):
        colour = RANK_COLOURS_BGR[rank % len(RANK_COLOURS_BGR)]
        y = y0 + step * (rank + 1)
        label = "mode 1 (most likely), its final box" if rank == 0 else f"mode {rank + 1}"
        _text(canvas, f"-- {label}", (12, y), colour, scale)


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
        scale = max(0.35, height / 900)
        line = max(1, round(height / 300))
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
                if ranks[i, k] == 0:  # one final box per car: its most likely one, named
                    fx1, fy1, fx2, fy2 = future[-1].astype(int)
                    cv2.rectangle(canvas, (fx1, fy1), (fx2, fy2), colour, line)
                    name = track_ids[int(windows.track[i])]
                    _text(canvas, name, (fx2 + 2, fy1 + 2), colour, 0.8 * scale)
                else:
                    end = tuple(int(v) for v in centres[-1])
                    cv2.circle(canvas, end, line + 1, colour, -1)
        _text(canvas, f"t = {t / fps:5.1f} s   frame {t}", (12, round(30 * scale)), WHITE, scale)
        if by_frame:
            _legend(canvas, top, scale)
        writer.write(canvas)
    if writer is not None:
        writer.release()
