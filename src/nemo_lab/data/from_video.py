"""A dataset in our layout from what a user records: a video (file or folder of frames), its
tracks CSV and the car's IMU CSV, with ROI-pooled OpenCV optical flow for every box."""

from __future__ import annotations

from pathlib import Path

from nemo_lab.core.files import name_from_path
from nemo_lab.core.outputs import guard_output
from nemo_lab.data.frames import count_frames, frame_rate, read_frames, tracks_frame_offset
from nemo_lab.data.sources.store import is_dataset, write_dataset
from nemo_lab.data.sources.tables import recording_from_tables
from nemo_lab.data.video import DenseFlow, FlowConfig, track_flow


def dataset_from_video(
    video: str | Path,
    tracks: str | Path,
    imu: str | Path,
    out: str | Path,
    flow: FlowConfig,
    fps: float | None = None,
    frame_offset: int | None = None,
    progress: bool = True,
) -> Path:
    """Write ``out`` (one video, its tracks with flow). ``out`` is checked before any work: it
    may not be or hold an input, nor be a non-empty folder other than an earlier dataset."""
    out = str(guard_output(out, [video, tracks, imu], replaceable=is_dataset))
    offset = tracks_frame_offset(video, frame_offset)
    first = next(read_frames(video))
    height, width = first.shape[:2]
    rate = frame_rate(video, fps)
    rec = recording_from_tables(
        name_from_path(video, "video"),
        tracks,
        imu,
        (width, height),
        1.0 / rate,
        count_frames(video, progress),
        offset,
    )
    flows = track_flow(read_frames(video), list(rec.tracks), DenseFlow(flow), progress=progress)
    return write_dataset(
        out,
        [rec.with_flow(flows)],
        generator={
            "name": "nemo_lab.data.from_video",
            "video": str(video),
            "method": flow.method,
            "preset": flow.dis_preset,
            "downscale": flow.downscale,
        },
        inputs=[video, tracks, imu],
    )
