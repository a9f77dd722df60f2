"""ROI-pooled optical flow for KITTI sequences that come with their images (``image_02/NNNN/``),
through the same OpenCV pipeline as videos (``data.video``), cached on disk.

The cache key holds what the flow depends on: the sequence, the flow settings, the boxes of
its tracks (a digest) and the images (their count, names and sizes in bytes), so a change in
any of them recomputes; the cached arrays are read back through the bounded ``.npz`` reader.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict
from pathlib import Path

import numpy as np

from nemo_lab.core.files import atomic_write
from nemo_lab.data.recording import FLOW_GRID, Recording
from nemo_lab.data.sources.arrays import load_npz
from nemo_lab.data.video import IMAGE_SUFFIXES, DenseFlow, FlowConfig, read_frames, track_flow

log = logging.getLogger(__name__)


def _key(rec: Recording, images: list[Path], cfg: FlowConfig) -> str:
    digest = hashlib.sha256()
    digest.update(json.dumps({"video": rec.video_id, **asdict(cfg)}, sort_keys=True).encode())
    for track in rec.tracks:
        digest.update(track.track_id.encode())
        digest.update(np.ascontiguousarray(track.frame_ids).tobytes())
        digest.update(np.ascontiguousarray(track.boxes).tobytes())
    for image in images:
        digest.update(f"{image.name}:{image.stat().st_size}".encode())
    return digest.hexdigest()[:16]


def with_kitti_flow(rec: Recording, image_dir: Path, cfg: FlowConfig, cache_dir: Path) -> Recording:
    """``rec`` with every track's flow from its sequence's images (computed once, then read)."""
    images = sorted(p for p in image_dir.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    path = (
        Path(cache_dir).expanduser() / "kitti-flow" / f"{rec.video_id}-{_key(rec, images, cfg)}.npz"
    )
    if path.exists():
        frames = max((len(t) for t in rec.tracks), default=0)
        widths = {t.track_id: FLOW_GRID * FLOW_GRID * 2 * len(t) for t in rec.tracks}
        limit = 64 * 1024 + sum(widths.values()) * 4 * 2
        cached = load_npz(path, widths or {"_": 1}, limit)
        if set(cached) == set(widths) and frames:
            flows = [cached[t.track_id].astype(np.float32) for t in rec.tracks]
            return rec.with_flow(flows)
    log.info("optical flow of KITTI sequence %s (%d images)", rec.video_id, len(images))
    flows = track_flow(read_frames(image_dir), list(rec.tracks), DenseFlow(cfg), progress=True)
    arrays = {t.track_id: f for t, f in zip(rec.tracks, flows, strict=True)}
    atomic_write(path, lambda handle: np.savez(handle, **arrays))
    return rec.with_flow(flows)
