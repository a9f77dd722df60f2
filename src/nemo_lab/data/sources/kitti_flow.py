"""ROI-pooled optical flow for KITTI sequences that come with their images (``image_02/NNNN/``),
through the same OpenCV pipeline as videos (``data.frames``, ``data.video``), cached on disk.

The images are the sequence's frames by number (``frame_files``: ``000010.png`` after
``000009.png``, no gap), one for every frame of its poses, each of the sequence's image size.
The cache key holds what the flow depends on: the sequence, the flow settings, the code that
computes it (this module, ``data.frames`` and ``data.video``), the boxes of its tracks and the
images' content (a digest of their bytes, so an image changed in place recomputes, whatever its
name and size); the cached arrays are read back through the bounded ``.npz`` reader.
"""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import asdict
from pathlib import Path

import numpy as np

import nemo_lab.data.frames
import nemo_lab.data.video
from nemo_lab.core.errors import DataError
from nemo_lab.core.files import atomic_write, read_bytes
from nemo_lab.core.provenance import source_digest
from nemo_lab.data.frames import frame_files, image_header_size, read_frames
from nemo_lab.data.recording import FLOW_GRID, Recording
from nemo_lab.data.sources.arrays import load_npz
from nemo_lab.data.video import DenseFlow, FlowConfig, track_flow

log = logging.getLogger(__name__)


MAX_IMAGE_BYTES = 64 << 20


def _key(rec: Recording, images: list[Path], cfg: FlowConfig) -> str:
    digest = hashlib.sha256()
    modules = (nemo_lab.data.frames, nemo_lab.data.video)
    code = source_digest(Path(__file__), *(Path(m.__file__) for m in modules))
    settings = {"video": rec.video_id, "code": code, **asdict(cfg)}
    digest.update(json.dumps(settings, sort_keys=True).encode())
    for track in rec.tracks:
        digest.update(track.track_id.encode())
        digest.update(np.ascontiguousarray(track.frame_ids).tobytes())
        digest.update(np.ascontiguousarray(track.boxes).tobytes())
    for image in images:
        digest.update(hashlib.sha256(read_bytes(image, MAX_IMAGE_BYTES, "frame")).digest())
    return digest.hexdigest()[:16]


def sequence_images(rec: Recording, image_dir: Path) -> list[Path]:
    """The frames of ``rec`` in ``image_dir``: one image per frame of its poses, numbered from
    0, each of the recording's image size (read from the headers, nothing decoded)."""
    images = frame_files(image_dir)
    frames = len(rec.frame_ids)
    first = int(images[0].stem)
    if first != 0 or len(images) != frames:
        raise DataError(
            str(image_dir),
            "frames",
            f"images {first}..{int(images[-1].stem)}",
            f"frames 0..{frames - 1}, one for every line of the sequence's poses",
        )
    for image in images:
        size = image_header_size(image)
        if size != tuple(rec.image_size):
            raise DataError(
                str(image),
                "frame",
                f"{size[0]} x {size[1]} px",
                f"{rec.image_size[0]} x {rec.image_size[1]} px, the sequence's image size",
            )
    return images


def with_kitti_flow(rec: Recording, image_dir: Path, cfg: FlowConfig, cache_dir: Path) -> Recording:
    """``rec`` with every track's flow from its sequence's images (computed once, then read)."""
    images = sequence_images(rec, image_dir)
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
