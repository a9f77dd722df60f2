"""``python -m nemo_lab.data.from_video --video V --tracks T.csv --imu I.csv --out DIR``: build a
dataset in our layout from a video, its tracks and the car's IMU log, with ROI-pooled OpenCV
optical flow for every box (see ``nemo_lab.data.video``)."""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

from nemo_lab.core.errors import DataError
from nemo_lab.data.sources.store import write_dataset
from nemo_lab.data.sources.tables import recording_from_tables
from nemo_lab.data.video import (
    DIS_PRESETS,
    DenseFlow,
    FlowConfig,
    read_frames,
    track_flow,
    video_fps,
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--video", required=True, help="video file or folder of frames")
    parser.add_argument("--tracks", required=True, help="CSV frame,track_id,x1,y1,x2,y2")
    parser.add_argument("--imu", required=True, help="CSV frame_id,speed_mps,yaw_rate_rps")
    parser.add_argument("--out", required=True, help="dataset folder to write")
    parser.add_argument("--method", default="dis", choices=["dis", "farneback"])
    parser.add_argument("--preset", default="fast", choices=sorted(DIS_PRESETS))
    parser.add_argument("--downscale", type=float, default=0.5)
    parser.add_argument("--fps", type=float, help="frame rate (default: the video's, else 10)")
    parser.add_argument(
        "--frame-offset",
        type=int,
        default=0,
        help="subtract from the CSVs' frame numbers (1 for 1-based MOT files)",
    )
    args = parser.parse_args(argv)
    start = time.perf_counter()
    try:
        first = next(read_frames(args.video))
        height, width = first.shape[:2]
        fps = args.fps or video_fps(args.video) or 10.0
        rec = recording_from_tables(
            Path(args.video).stem,
            args.tracks,
            args.imu,
            (width, height),
            1.0 / fps,
            args.frame_offset,
        )
        flows = track_flow(
            read_frames(args.video),
            list(rec.tracks),
            DenseFlow(FlowConfig(args.method, args.preset, args.downscale)),
            progress=True,
        )
    except DataError as err:
        print(f"cannot build the dataset: {err}")
        return 1
    tracks = tuple(replace(t, flow=f) for t, f in zip(rec.tracks, flows, strict=True))
    write_dataset(
        args.out,
        [replace(rec, tracks=tracks)],
        generator={
            "name": "nemo_lab.data.from_video",
            "video": str(args.video),
            "method": args.method,
            "preset": args.preset,
            "downscale": args.downscale,
        },
    )
    print(
        f"wrote {args.out}: {len(tracks)} tracks with flow in {time.perf_counter() - start:.1f} s"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
