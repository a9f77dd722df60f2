"""Data-side figures: the synthetic world, window cutting, KITTI conversion, OpenCV flow."""

from __future__ import annotations

import itertools
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from nemo_lab.bench.timing import median_ms
from nemo_lab.data.synthetic.config import WorldConfig
from nemo_lab.data.synthetic.generate import generate_with_scene, generate_world
from nemo_lab.data.windows import WindowSpec, cut_box_windows, cut_ego_windows


def _kitti_root() -> Path | None:
    from nemo_lab.run.schema import project_root

    default = Path(project_root()).parent / "shared/data/kitti_tracking"
    root = Path(os.environ.get("NEMO_LAB_KITTI") or default)
    return root if root.is_dir() else None


def bench_data(quick: bool) -> list[dict[str, Any]]:
    results = []
    cfg = WorldConfig(videos=40) if quick else WorldConfig()
    start = time.perf_counter()
    world = generate_world(cfg)
    results.append(
        {
            "what": f"synthetic world generation ({cfg.videos} videos)",
            "seconds": round(time.perf_counter() - start, 2),
            "tracks": sum(len(r.tracks) for r in world),
        }
    )
    spec = WindowSpec(10, 20, 1)
    start = time.perf_counter()
    ego = cut_ego_windows(world, range(len(world)), spec)
    box = cut_box_windows(world, range(len(world)), spec)
    results.append(
        {
            "what": "window cutting (stride 1)",
            "seconds": round(time.perf_counter() - start, 2),
            "ego_windows": len(ego),
            "box_windows": len(box),
        }
    )
    root = _kitti_root()
    if root is not None:
        from nemo_lab.data.commands import kitti

        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            kitti(
                str(root), str(Path(tmp) / "kitti"), None, "auto", ["Car", "Van", "Truck"], 1, False
            )
            results.append(
                {"what": "KITTI conversion", "seconds": round(time.perf_counter() - start, 2)}
            )
    return results


def bench_flow(repeats: int) -> list[dict[str, Any]]:
    """OpenCV dense flow + ROI pooling on rendered 1920 x 1200 frames: frames per second."""
    from nemo_lab.data.synthetic.render import render_frames
    from nemo_lab.data.video import DenseFlow, FlowConfig

    _, scene = generate_with_scene(WorldConfig(videos=2, min_frames=40, max_frames=40))
    frames = list(itertools.islice(render_frames(scene, 0, 1.0), 4))
    boxes = np.array([[800.0, 500.0, 1000.0, 650.0]] * 10)
    rows = []
    for preset in ("ultrafast", "fast", "medium"):
        for downscale in (1.0, 0.5):
            dense = DenseFlow(FlowConfig("dis", preset, downscale))

            def step(dense=dense):
                for a, b in itertools.pairwise(frames):
                    dense.pooled(a, b, boxes)

            ms = median_ms(step, repeats, warmup=1) / (len(frames) - 1)
            rows.append(
                {
                    "method": f"DIS {preset}",
                    "downscale": downscale,
                    "resolution": f"{frames[0].shape[1]}x{frames[0].shape[0]}",
                    "ms_per_frame": round(ms, 1),
                    "fps": round(1000 / ms, 1),
                }
            )
    return rows
