"""The ``nemo-lab data ...`` commands: thin wrappers that print; the work is in the modules
they call. Each returns the process exit status (0 on success)."""

from __future__ import annotations

import logging
import time
from pathlib import Path

from nemo_lab.data.recording import Recording
from nemo_lab.data.windows import (
    WindowSpec,
    check_horizons,
    cut_box_windows,
    cut_ego_windows,
    is_whole_at_least,
)


def _logging() -> None:
    logging.basicConfig(level=logging.INFO, format="%(message)s")


def synthetic(out: str, seed: int, videos: int) -> int:
    from nemo_lab.data.sources.store import read_manifest
    from nemo_lab.data.synthetic.config import WorldConfig, check_world
    from nemo_lab.data.synthetic.generate import write_world

    _logging()
    start = time.perf_counter()
    world = WorldConfig(videos=videos, seed=seed)
    check_world(world, "")
    root = write_world(world, out)
    counts = read_manifest(root)["counts"]
    print(f"wrote {root}: {counts} in {time.perf_counter() - start:.1f} s")
    return 0


def render(out: str, seed: int, videos: int, video: int, scale: float, frames: bool) -> int:
    from nemo_lab.core.errors import ConfigError
    from nemo_lab.data.synthetic.config import WorldConfig, check_scale, check_world
    from nemo_lab.data.synthetic.demo import write_video_inputs

    world = WorldConfig(videos=videos, seed=seed)
    check_world(world, "")
    if not 0 <= video < videos:
        raise ConfigError("video", f"{video}", f"an index of the world's {videos} videos")
    check_scale(scale, "scale", world.camera)
    paths = write_video_inputs(world, video, out, scale, frames)
    print("wrote " + ", ".join(f"{k}: {v}" for k, v in paths.items()))
    return 0


def kitti(
    root: str,
    out: str,
    sequences: list[int] | None,
    layout: str,
    classes: list[str],
    smoothing_frames: int,
    metric_orb: bool,
) -> int:
    from nemo_lab.core.outputs import guard_output
    from nemo_lab.data.sources.kitti import KittiConfig, read_kitti
    from nemo_lab.data.sources.store import is_dataset, write_dataset

    _logging()
    out = str(guard_output(out, [root], replaceable=is_dataset))  # before reading anything
    cfg = KittiConfig(
        layout=layout,
        classes=classes,
        smoothing_frames=smoothing_frames,
        orb_unit_translation=not metric_orb,
    )
    start = time.perf_counter()
    recordings = read_kitti(root, cfg, sequences)
    generator = {
        "name": "nemo_lab.data.kitti",
        "root": str(Path(root).resolve()),
        "layout": layout,
        "classes": classes,
        "smoothing_frames": smoothing_frames,
        "orb_unit_translation": cfg.orb_unit_translation,
    }
    write_dataset(
        out,
        recordings,
        camera={"name": "KITTI left colour camera (02)"},
        generator=generator,
        inputs=[root],
    )
    tracks = sum(len(r.tracks) for r in recordings)
    took = time.perf_counter() - start
    print(f"wrote {out}: {len(recordings)} sequences, {tracks} tracks in {took:.1f} s")
    return 0


def from_video(
    video: str,
    tracks: str,
    imu: str,
    out: str,
    method: str,
    preset: str,
    downscale: float,
    fps: float | None,
    frame_offset: int | None,
) -> int:
    from nemo_lab.data.from_video import dataset_from_video
    from nemo_lab.data.video import FlowConfig

    start = time.perf_counter()
    try:
        flow = FlowConfig(method, preset, downscale)
    except ValueError as err:
        print(f"bad flow settings: {err}")
        return 2
    root = dataset_from_video(video, tracks, imu, out, flow, fps, frame_offset)
    print(f"wrote {root} with flow in {time.perf_counter() - start:.1f} s")
    return 0


def summarise(recordings: tuple[Recording, ...], spec: WindowSpec) -> dict[str, int | bool]:
    """What a run would see of these recordings with window ``spec``."""
    everything = range(len(recordings))
    return {
        "videos": len(recordings),
        "tracks": sum(len(r.tracks) for r in recordings),
        "frames": sum(int(r.frame_ids.size) for r in recordings),
        "track_frames": sum(len(t) for r in recordings for t in r.tracks),
        "ego_windows": len(cut_ego_windows(recordings, everything, spec)),
        "box_windows": len(cut_box_windows(recordings, everything, spec, with_flow=False)),
        "has_flow": all(r.has_flow for r in recordings if r.tracks),
        "has_orb": all(r.has_orb for r in recordings),
    }


def validate(root: str, t_obs: int, t_pred: int, stride: int) -> int:
    """Exit 0 with a summary when every file is valid; a DataError names the first problem."""
    from nemo_lab.core.errors import ConfigError
    from nemo_lab.data.sources.store import read_dataset

    check_horizons(t_obs, t_pred)
    if not is_whole_at_least(stride, 1):
        raise ConfigError("stride", f"{stride!r}", ">= 1 frame")
    dataset = read_dataset(root)
    print(f"valid dataset {root}")
    for key, value in summarise(dataset.recordings, WindowSpec(t_obs, t_pred, stride)).items():
        print(f"  {key:<13} {value}")
    return 0
