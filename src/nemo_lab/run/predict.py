"""Forecasts for a video: ``python -m nemo_lab.run.predict ckpt=RUN/checkpoints/joint/best-*.ckpt
video=V tracks=T.csv imu=I.csv [out=DIR] [k=10]``.

For every frame where a track has ``t_obs`` consecutive past frames, forecast K modes ``t_pred``
frames ahead. Writes ``forecasts.jsonl`` (one line per frame, track and mode: boxes x1 y1 x2 y2
per future step and the per-step standard deviation of the box centre) and ``forecast.mp4``
(past track, sampled futures coloured by ego mode, final box spread) into ``out=`` (default
``predictions/``). Tracks: ``frame,track_id,x1,y1,x2,y2``; IMU: ``frame_id,speed_mps,
yaw_rate_rps``; frame numbers are 0-based frame positions (``frame_offset=1`` for 1-based).
Other keys: ``k`` (modes), ``fps``, ``flow_preset``, ``flow_downscale``, ``video_out`` (false:
JSON lines only), ``seed``.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from nemo_lab.core.errors import DataError
from nemo_lab.core.geometry import cxcywh_to_xyxy
from nemo_lab.data.recording import Recording
from nemo_lab.data.sources.tables import recording_from_tables
from nemo_lab.data.video import DenseFlow, FlowConfig, read_frames, track_flow, video_fps
from nemo_lab.data.windows import WindowSpec, window_rows
from nemo_lab.run.checkpoint import Trained, load_trained
from nemo_lab.viz.figures import MODE_COLOURS

CHUNK = 256


@dataclass
class PredictConfig:
    ckpt: str
    video: str
    tracks: str
    imu: str
    out: str = "predictions"
    k: int = 10
    fps: float | None = None
    frame_offset: int = 0
    flow_preset: str = "fast"
    flow_downscale: float = 0.5
    video_out: bool = True
    seed: int = 0


@dataclass
class Windows:
    """Every forecastable (track, last observed frame) of a recording, as model inputs."""

    track: list[str]
    frame: np.ndarray  # (N,) last observed frame
    box_past: torch.Tensor  # (N, t_obs, 4) xyxy px of the video
    flow_past: torch.Tensor | None  # (N, t_obs, 50)
    ego_past: torch.Tensor  # (N, t_obs, 2)


def past_windows(rec: Recording, flows: list[np.ndarray] | None, t_obs: int) -> Windows:
    spec = WindowSpec(t_obs, 0, 1)
    names, frames, boxes, flow, ego = [], [], [], [], []
    for i, track in enumerate(rec.tracks):
        rows = window_rows(track.frame_ids, spec)
        if not rows.size:
            continue
        names += [track.track_id] * rows.shape[0]
        frames.append(track.frame_ids[rows[:, -1]])
        boxes.append(track.boxes[rows])
        ego.append(rec.ego_imu[np.searchsorted(rec.frame_ids, track.frame_ids)[rows]])
        if flows is not None:
            flow.append(flows[i][rows].reshape(rows.shape[0], t_obs, -1))
    if not names:
        raise DataError(
            "tracks",
            "frames",
            f"no track has {t_obs} consecutive frames",
            "tracks long enough to observe",
        )
    tensor = lambda parts: torch.as_tensor(np.concatenate(parts), dtype=torch.float32)  # noqa: E731
    return Windows(
        names, np.concatenate(frames), tensor(boxes), tensor(flow) if flows else None, tensor(ego)
    )


@torch.no_grad()
def forecast_windows(
    trained: Trained, windows: Windows, video_size: tuple[int, int], k: int
) -> tuple[np.ndarray, np.ndarray | None]:
    """Modes (N, K, T, 4) xyxy px of the video and centre std (N, K, T, 2) px or None.

    Inputs are rescaled to the image geometry the model was trained in and outputs back.
    """
    task = trained.task
    task.k = k
    sx = trained.image_size[0] / video_size[0]
    sy = trained.image_size[1] / video_size[1]
    to_model = torch.tensor([sx, sy, sx, sy])
    flow_scale = torch.tensor([sx, sy]).repeat(25)
    modes, stds = [], []
    for start in range(0, len(windows.track), CHUNK):
        part = slice(start, start + CHUNK)
        batch = {"box_past": windows.box_past[part] * to_model, "ego_past": windows.ego_past[part]}
        if trained.uses_flow:
            batch["flow_past"] = windows.flow_past[part] * flow_scale
        forecast = task.forecast(batch)
        modes.append(cxcywh_to_xyxy(forecast.values) / to_model)
        if forecast.covs is not None:
            var = torch.diagonal(forecast.covs[..., 0, :, :], dim1=-2, dim2=-1)
            stds.append(var.clamp_min(0).sqrt() / to_model[:2])
    return torch.cat(modes).numpy(), torch.cat(stds).numpy() if stds else None


def write_jsonl(path: Path, windows: Windows, modes: np.ndarray, stds: np.ndarray | None) -> None:
    with path.open("w") as handle:
        for i, (track, frame) in enumerate(zip(windows.track, windows.frame, strict=True)):
            for k in range(modes.shape[1]):
                line = {
                    "frame": int(frame),
                    "track": track,
                    "mode": k,
                    "boxes": np.round(modes[i, k], 2).tolist(),
                    "centre_std_px": None if stds is None else np.round(stds[i, k], 2).tolist(),
                }
                handle.write(json.dumps(line) + "\n")


def write_video(
    path: Path,
    source: str,
    rec: Recording,
    windows: Windows,
    modes: np.ndarray,
    fps: float,
    t_obs: int,
) -> None:
    """Each frame with, per track forecast there, its past centres (white), the K futures
    (colour = ego mode) and their final boxes."""
    from tqdm import tqdm

    by_frame: dict[int, list[int]] = {}
    for i, frame in enumerate(windows.frame.tolist()):
        by_frame.setdefault(frame, []).append(i)
    writer = None
    for t, frame in enumerate(
        tqdm(
            read_frames(source),
            total=int(rec.frame_ids.max()) + 1,
            desc="annotated video",
            unit="frame",
        )
    ):
        if writer is None:
            height, width = frame.shape[:2]
            writer = cv2.VideoWriter(
                str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height)
            )
        canvas = frame.copy()
        for i in by_frame.get(t, []):
            past = windows.box_past[i].numpy()
            centres = np.stack([(past[:, 0] + past[:, 2]) / 2, (past[:, 1] + past[:, 3]) / 2], -1)
            cv2.polylines(canvas, [centres.astype(np.int32)], False, (255, 255, 255), 1)
            for k in range(modes.shape[1]):
                colour = tuple(int(255 * c) for c in MODE_COLOURS(k % 10)[2::-1])
                future = modes[i, k]
                path_k = np.stack(
                    [(future[:, 0] + future[:, 2]) / 2, (future[:, 1] + future[:, 3]) / 2], -1
                )
                cv2.polylines(canvas, [path_k.astype(np.int32)], False, colour, 1)
                x1, y1, x2, y2 = future[-1].astype(int)
                cv2.rectangle(canvas, (x1, y1), (x2, y2), colour, 1)
        writer.write(canvas)
    if writer is not None:
        writer.release()


def predict(cfg: PredictConfig) -> dict[str, Path]:
    torch.manual_seed(cfg.seed)
    trained = load_trained(cfg.ckpt)
    if trained.task.ego is not None and trained.task.ego.dim != 2:
        raise DataError(
            cfg.ckpt,
            "ego.source",
            "this row's ego stream reads ORB odometry",
            "a row whose ego stream reads IMU odometry (predict takes an IMU CSV)",
        )
    first = next(read_frames(cfg.video))
    video_size = (first.shape[1], first.shape[0])
    fps = cfg.fps or video_fps(cfg.video) or 10.0
    rec = recording_from_tables(
        Path(cfg.video).stem, cfg.tracks, cfg.imu, video_size, 1.0 / fps, cfg.frame_offset
    )
    flows = None
    if trained.uses_flow:
        dense = DenseFlow(FlowConfig("dis", cfg.flow_preset, cfg.flow_downscale))
        flows = track_flow(read_frames(cfg.video), list(rec.tracks), dense, progress=True)
    t_obs = int(trained.cfg.data.t_obs)
    windows = past_windows(rec, flows, t_obs)
    modes, stds = forecast_windows(trained, windows, video_size, cfg.k)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"forecasts": out / "forecasts.jsonl"}
    write_jsonl(paths["forecasts"], windows, modes, stds)
    if cfg.video_out:
        paths["video"] = out / "forecast.mp4"
        write_video(paths["video"], cfg.video, rec, windows, modes, fps, t_obs)
    return paths


def parse(argv: list[str]) -> PredictConfig:
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        raise SystemExit(0)
    try:
        given = OmegaConf.from_dotlist(argv)
        return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(PredictConfig), given))
    except OmegaConfBaseException as err:
        raise SystemExit(f"bad arguments: {err}") from err


def main(argv: list[str] | None = None) -> int:
    cfg = parse(sys.argv[1:] if argv is None else argv)
    try:
        paths = predict(cfg)
    except DataError as err:
        print(f"cannot predict: {err}", file=sys.stderr)
        return 1
    print("wrote " + ", ".join(f"{k}: {v}" for k, v in paths.items()))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
