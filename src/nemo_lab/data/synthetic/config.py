"""The synthetic world's settings: its size, physics, sensor noise and camera (the world is
generated from these and nothing else, so a config is a dataset's identity)."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from typing import Any

from nemo_lab.core.errors import ConfigError
from nemo_lab.core.seeding import check_seed
from nemo_lab.data.recording import FRAME_INTERVAL_S

WORLD_FLOWS = ("analytic", "rendered")  # the motion field itself, or OpenCV's on rendered frames
MANOEUVRES = ("straight", "left", "right", "stop_and_go", "slow_down")
BEHAVIOURS = ("lead", "oncoming", "crossing", "turning", "parked")
# Vehicle classes: (length, width, height) in metres, and how often each appears.
CLASS_SIZES = {"car": (4.5, 1.8, 1.5), "van": (5.2, 2.0, 2.2), "truck": (8.0, 2.5, 3.2)}
CLASS_SHARE = {"car": 0.75, "van": 0.15, "truck": 0.10}


@dataclass
class CameraConfig:
    """Pinhole camera on the ego vehicle, looking forward; principal point at the image centre."""

    width: int = 1920
    height: int = 1200
    focal_px: float = 1000.0
    mount_height_m: float = 1.4


@dataclass
class WorldConfig:
    """Size and physics of the synthetic world. Defaults give an HEV-I-sized dataset."""

    videos: int = 230
    seed: int = 0
    min_frames: int = 100
    max_frames: int = 160
    dt: float = 0.1
    agents_per_video: int = 18
    max_speed_mps: float = 19.0
    imu_speed_noise_mps: float = 0.05
    imu_yaw_rate_noise_rps: float = 0.005
    orb_yaw_noise_rad: float = 0.004
    orb_translation_noise: float = 0.03
    orb_spike_probability: float = 0.03
    orb_spike_rad: float = 0.08
    flow_noise_px: float = 0.3
    min_box_height_px: float = 18.0
    max_distance_m: float = 90.0
    min_track_frames: int = 30
    flow: str = "analytic"  # analytic motion field, or "rendered": OpenCV flow on rendered frames
    render_scale: float = 0.25  # rendered frames are this fraction of the camera resolution
    camera: CameraConfig = field(default_factory=CameraConfig)


def check_world(world: Any, prefix: str, min_videos: int = 1) -> None:
    """Refuse a world that cannot be generated (``prefix``: where its settings live, for the
    error, e.g. ``data.synthetic``); training needs ``min_videos=3`` (train/val/test)."""
    where = f"{prefix}." if prefix else ""
    if isinstance(world.videos, bool) or world.videos < min_videos:
        raise ConfigError(f"{where}videos", f"{world.videos}", f">= {min_videos}")
    if not 1 <= world.min_frames <= world.max_frames:
        raise ConfigError(
            f"{where}min_frames",
            f"{world.min_frames} with max_frames {world.max_frames}",
            "1 <= min_frames <= max_frames",
        )
    if world.flow not in WORLD_FLOWS:
        raise ConfigError(f"{where}flow", f"{world.flow!r}", " | ".join(WORLD_FLOWS))
    check_seed(world.seed, f"{where}seed")
    for key, (low, high, open_low) in _WORLD_RANGES.items():
        value = world
        for part in key.split("."):
            value = getattr(value, part)
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        if not (ok and (value > low if open_low else value >= low) and value <= high):
            span = f"{'(' if open_low else '['}{low:g}, {high:g}]"
            raise ConfigError(f"{where}{key}", f"{value!r}", f"a number in {span}")
    # once its sizes are known to be numbers:
    check_scale(world.render_scale, f"{where}render_scale", world.camera)
    _check_world_fits_memory(world, where)


# What the world's physics and sensors can be (low, high, whether low itself is refused): a
# negative noise or speed used to fail deep in numpy (``scale < 0``) or, worse, generate.
_WORLD_RANGES = {
    "dt": (FRAME_INTERVAL_S[0], 10.0, False),
    "agents_per_video": (0, 1000, False),
    "max_speed_mps": (0.0, 100.0, True),
    "imu_speed_noise_mps": (0.0, 100.0, False),
    "imu_yaw_rate_noise_rps": (0.0, 10.0, False),
    "orb_yaw_noise_rad": (0.0, 3.15, False),
    "orb_translation_noise": (0.0, 10.0, False),
    "orb_spike_probability": (0.0, 1.0, False),
    "orb_spike_rad": (0.0, 3.15, False),
    "flow_noise_px": (0.0, 1000.0, False),
    "min_box_height_px": (0.0, 100_000.0, False),
    "max_distance_m": (0.0, 10_000.0, True),
    "min_track_frames": (1, 1_000_000, False),
    "camera.width": (1, 100_000, False),
    "camera.height": (1, 100_000, False),
    "camera.focal_px": (0.0, 1e6, True),
    "camera.mount_height_m": (0.0, 100.0, True),
}


# The simulation holds every video x agent x frame at once (vectorised): its peak was 0.78 KB a
# cell beyond a 280 MB base (230 and 920 videos of the default world); 1 KB keeps a margin.
WORLD_BYTES_PER_CELL = 1024


def _check_world_fits_memory(world: Any, where: str) -> None:
    """A world larger than this machine's memory is refused before it is simulated: Linux would
    grant the arrays and then kill the process without a word."""
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):  # no such figure on this platform
        return
    cells = int(world.videos) * int(world.agents_per_video) * int(world.max_frames)
    if cells * WORLD_BYTES_PER_CELL > memory:
        raise ConfigError(
            f"{where}videos",
            f"{world.videos} x {world.agents_per_video} agents x {world.max_frames} frames needs "
            f"about {cells * WORLD_BYTES_PER_CELL / 2**30:.0f} GiB, this machine has "
            f"{memory / 2**30:.0f}",
            "fewer videos, agents_per_video or max_frames",
        )


def check_scale(scale: float, key: str, camera: CameraConfig) -> None:
    """A rendering scale is a fraction of the camera's resolution that leaves frames optical
    flow can be computed on (a 2 x 1 px video had been "the writer wrote nothing")."""
    from nemo_lab.data.video import MIN_FLOW_SIDE

    if not 0 < scale <= 1:
        raise ConfigError(key, f"{scale}", "a fraction of the camera resolution in (0, 1]")
    width, height = round(camera.width * scale), round(camera.height * scale)
    if min(width, height) < MIN_FLOW_SIDE:
        least = MIN_FLOW_SIDE / min(camera.width, camera.height)
        raise ConfigError(
            key,
            f"{scale} renders {width} x {height} px frames",
            f"at least {MIN_FLOW_SIDE} px a side: a scale >= {least:.3g} of this camera",
        )
