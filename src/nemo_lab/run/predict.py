"""``nemo-lab predict ckpt=RUN video=V tracks=T.csv imu=I.csv [out=DIR] [k=10] [top_modes=3]``

For every frame where a track has ``t_obs`` consecutive past frames, forecast K modes
``t_pred`` frames ahead with a trained Table II row. Writes into ``out``:
- ``forecasts.jsonl``: one line per (frame, track, mode): the frame as the video's 0-based
  position (the IMU's numbering; a tracks file read with ``frame_offset`` numbers its frames
  that much higher), the input's track id, the mode's rank
  (0 = the model's most likely, its own ranking), boxes x1 y1 x2 y2 per future step and the
  per-step standard deviation of the box centre, all in pixels of the video rounded to 0.01;
- ``forecast.mp4``: each frame with the current box and track id, the past centres, the
  ``top_modes`` best-ranked futures and their final boxes, the time and a legend.
Windows are cut by the one window cutter; inputs are rescaled to the image geometry the model
was trained in and forecasts back.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
import torch

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import atomic_write_text, name_from_path
from nemo_lab.core.geometry import cxcywh_to_xyxy
from nemo_lab.core.outputs import writable_output
from nemo_lab.core.seeding import check_seed
from nemo_lab.data.config import DataConfig
from nemo_lab.data.datamodule import agents_per_batch, box_batch
from nemo_lab.data.frames import count_frames, frame_rate, read_frames, tracks_frame_offset
from nemo_lab.data.recording import same_frame_interval
from nemo_lab.data.samplers import SceneBatches
from nemo_lab.data.sources.tables import IMU_HEADER, recording_from_tables
from nemo_lab.data.video import DenseFlow, FlowConfig, track_flow
from nemo_lab.data.windows import BoxWindows, WindowSpec, cut_box_windows
from nemo_lab.lit.box_task import BoxTask
from nemo_lab.models.layers import Standardizer
from nemo_lab.run.checkpoint import load_task

CHUNK = 256
TOP_MODES = 3  # modes drawn per track in the video unless top_modes says (at most k)
FLOW_PRESET = "fast"  # DIS's preset unless flow_preset says
log = logging.getLogger(__name__)
# An IMU channel whose median lies further than this many of the training data's standard
# deviations from its training mean is logged: the model extrapolates there, and a log in other
# units (the scale each would read at beside the field) looks so, yet stays within any bound.
FAR_FROM_TRAINING_SIGMAS = 4.0
OTHER_UNITS = {"speed_mps": "km/h reads 3.6x, mph 2.24x", "yaw_rate_rps": "deg/s reads 57.3x"}


def warn_far_from_training(norm: Standardizer, imu: np.ndarray, source: str) -> None:
    """Log each IMU channel of ``imu`` (F, 2) whose median lies more than
    ``FAR_FROM_TRAINING_SIGMAS`` training standard deviations from its training mean (``norm``,
    the ego stream's statistics of its training split)."""
    mean, std = norm.mean.double().numpy(), norm.std.double().numpy()
    for i, field in enumerate(IMU_HEADER[1:]):
        median = float(np.median(imu[:, i]))
        sigmas = abs(median - mean[i]) / std[i]
        if sigmas > FAR_FROM_TRAINING_SIGMAS:
            log.warning(
                "%s: %s: median %.4g, %.1f standard deviations from the model's training data "
                "(%.4g +- %.3g): the forecasts extrapolate; check the log's units (%s)",
                source,
                field,
                median,
                sigmas,
                mean[i],
                std[i],
                OTHER_UNITS[field],
            )


def forecast_windows(
    task: BoxTask, windows: BoxWindows, spec: WindowSpec, use_flow: bool, k: int, chunk: int
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Modes (N, K, T, 4) xyxy px, centre std (N, K, T, 2) px or None, rank of each mode (N, K)
    (0 = the model's own most likely mode); at most ``chunk`` windows a forecast, whole scenes
    (the agents of one frame share its K ego futures)."""
    batch = box_batch(windows, spec, "imu" if task.ego is not None else None, use_flow)
    task.k = k
    modes, stds, ranks = [], [], []
    with torch.inference_mode():
        for rows in SceneBatches(len(batch), chunk, batch.scene):
            part = batch.select(torch.as_tensor(rows))
            forecast = task.forecast(part)
            modes.append(cxcywh_to_xyxy(forecast.values))
            order = torch.argsort(forecast.mode_scores(task.min_variance), 1, descending=True)
            ranks.append(torch.argsort(order, 1))
            if forecast.covs is not None:
                var = torch.diagonal(forecast.covs[..., 0, :, :], dim1=-2, dim2=-1)
                stds.append(var.clamp_min(0).sqrt())
    std = torch.cat(stds).numpy() if stds else None
    return torch.cat(modes).numpy(), std, torch.cat(ranks).numpy()


def write_jsonl(
    path: Path,
    rec_tracks: list[str],
    windows: BoxWindows,
    t_obs: int,
    modes: np.ndarray,
    stds: np.ndarray | None,
    ranks: np.ndarray,
) -> None:
    lines = []
    for i in range(len(windows)):
        frame = int(windows.start_frame[i]) + t_obs - 1
        track = rec_tracks[int(windows.track[i])]
        for k in np.argsort(ranks[i]):
            line = {
                "frame": frame,
                "track": track,
                "mode": int(k),
                "rank": int(ranks[i, k]),
                "boxes": np.round(modes[i, k].astype(np.float64), 2).tolist(),
                "centre_std_px": None
                if stds is None
                else np.round(stds[i, k].astype(np.float64), 2).tolist(),
            }
            lines.append(json.dumps(line))
    atomic_write_text(path, "\n".join(lines) + "\n")


FLOW_DOWNSCALE = 0.5  # DIS on frames at half size, for a video of the training image size


def flow_resolution(task: BoxTask, width: int) -> float:
    """The downscale of a video's flow: ``FLOW_DOWNSCALE`` at the training image width, less
    (up to the full frame) for a smaller video, so a car covers as many flow pixels as it would
    at the training size. The box rescaling itself is exact (tested: the same flow gives the
    same forecast at any size); a small video's flow is not: the rendered world at a quarter of
    the training size gave top-1 ADE 75.2 px at downscale 0.5 and 69.6 px at 1.0, 58.2 px at
    full size (README, From a video to a forecast)."""
    trained_width = float(task.box.image_scale[0]) if hasattr(task.box, "image_scale") else width
    return min(1.0, FLOW_DOWNSCALE * trained_width / width)


def predict(
    ckpt: str,
    video: str,
    tracks: str,
    imu: str,
    out: str,
    k: int,
    top_modes: int | None,
    fps: float | None,
    frame_offset: int | None,
    flow_preset: str | None,
    flow_downscale: float | None,
    video_out: bool,
    seed: int,
) -> dict[str, Path]:
    """Forecast every track of the video; returns the paths written."""
    if top_modes is not None and not video_out:  # it is the video's alone
        raise DataError(
            "arguments", "top_modes", f"{top_modes} with video_out=false", "none: the video's"
        )
    top_modes = min(TOP_MODES, k) if top_modes is None else top_modes
    if k < 1 or top_modes < 1:
        raise DataError("arguments", "k / top_modes", f"{k} / {top_modes}", ">= 1")
    if top_modes > k:  # more futures drawn than forecast: the video would show fewer
        raise DataError("arguments", "top_modes", f"{top_modes}", f"at most k = {k}")
    check_seed(seed)
    chunk = agents_per_batch(CHUNK, k, DataConfig.eval_rollouts)
    if chunk < 1:
        raise DataError("arguments", "k", f"{k}", f"<= {DataConfig.eval_rollouts} modes")
    out_dir = writable_output(out, "out", folder=True)  # now, not after the whole video's flow
    written = {"forecasts": out_dir / "forecasts.jsonl", "video": out_dir / "forecast.mp4"}
    inputs = {Path(p).resolve() for p in (ckpt, video, tracks, imu)}
    for path in written.values():
        if path.resolve() in inputs:
            raise DataError(str(path), "out", "would overwrite an input", "another out folder")
    task, meta = load_task(ckpt)
    if not isinstance(task, BoxTask):
        raise DataError(ckpt, "ckpt", "a Table I (ego-only) row", "a Table II row's checkpoint")
    if task.ego is not None and meta["odometry"] != "imu":
        raise DataError(
            ckpt,
            "ego.odometry",
            "this row's ego stream reads ORB odometry",
            "a row whose ego stream reads IMU odometry (predict takes an IMU CSV)",
        )
    flow_settings = {"flow_preset": flow_preset, "flow_downscale": flow_downscale}
    for key, value in flow_settings.items() if not task.reads_flow else ():
        if value is not None:  # it had been taken and unread
            raise DataError(ckpt, key, f"{value!r}, but this row reads no flow", f"no {key}")
    offset = tracks_frame_offset(video, frame_offset)  # before the video is read
    torch.manual_seed(seed)
    first = next(read_frames(video))
    size = (first.shape[1], first.shape[0])
    dt = float(meta["dt"])
    rate = frame_rate(video, fps, assumed=1.0 / dt)  # a folder of frames: the model's rate
    if not same_frame_interval(1.0 / rate, dt):
        raise DataError(
            video,
            "fps",
            f"{rate:g} frames/s (a step of {1.0 / rate:.4g} s)",
            f"{1.0 / dt:g} frames/s, the rate the model was trained at (dt {dt:g} s): each of "
            "its steps is one such interval; resample the video, or give fps= its true rate",
        )
    rec = recording_from_tables(
        name_from_path(video, "video"),
        tracks,
        imu,
        size,
        1.0 / rate,
        count_frames(video, progress=True),
        offset,
    )
    if task.ego is not None:
        warn_far_from_training(task.ego.norm, rec.ego_imu, imu)
    use_flow = task.reads_flow
    if use_flow:
        # 0 is a value (FlowConfig refuses it), not "unset": None is the automatic scale
        downscale = flow_downscale if flow_downscale is not None else flow_resolution(task, size[0])
        preset = FLOW_PRESET if flow_preset is None else flow_preset  # '' is no preset
        dense = DenseFlow(FlowConfig("dis", preset, downscale))
        flows = track_flow(read_frames(video), list(rec.tracks), dense, progress=True)
        rec = rec.with_flow(flows)
    t_obs = int(meta["t_obs"])
    spec = WindowSpec(t_obs, 0, 1)
    windows = cut_box_windows([rec], [0], spec, with_flow=use_flow)
    if len(windows) == 0:
        raise DataError(
            tracks, "frames", f"no track has {t_obs} consecutive frames", "longer tracks"
        )
    task.use_image_size(size)
    modes, stds, ranks = forecast_windows(task, windows, spec, use_flow, k, chunk)
    out_dir.mkdir(parents=True, exist_ok=True)
    track_ids = [t.track_id for t in rec.tracks]
    write_jsonl(written["forecasts"], track_ids, windows, t_obs, modes, stds, ranks)
    if not video_out:
        return {"forecasts": written["forecasts"]}
    from nemo_lab.viz.overlay import write_overlay

    frames = read_frames(video)
    write_overlay(
        written["video"], frames, track_ids, windows, t_obs, modes, ranks, rate, top_modes
    )
    return written


def predict_command(**settings) -> int:
    paths = predict(**settings)
    print("wrote " + ", ".join(f"{k}: {v}" for k, v in paths.items()))
    return 0
