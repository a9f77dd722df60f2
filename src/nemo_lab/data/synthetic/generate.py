"""The world as a dataset: recordings with analytic or rendered flow, written in our layout."""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from nemo_lab.data.recording import Recording
from nemo_lab.data.sources.store import write_dataset
from nemo_lab.data.synthetic.config import WorldConfig, check_world
from nemo_lab.data.synthetic.render import with_rendered_flow
from nemo_lab.data.synthetic.world import Scene, simulate


def generate_with_scene(cfg: WorldConfig) -> tuple[list[Recording], Scene]:
    """The recordings and the scene (ego and agents over time) they were made from; with
    ``cfg.flow == "rendered"`` every track's flow is OpenCV's on the rendered frames."""
    check_world(cfg, "data.synthetic")
    recordings, scene = simulate(cfg)
    if cfg.flow == "rendered":
        recordings = with_rendered_flow(scene, recordings)
    return recordings, scene


def generate_world(cfg: WorldConfig) -> list[Recording]:
    """Generate every video of the world; deterministic for a given config (seed included)."""
    return generate_with_scene(cfg)[0]


def write_world(cfg: WorldConfig, out: str | Path) -> Path:
    """Generate the world and write it in our on-disk layout (atomically)."""
    recordings = generate_world(cfg)
    camera = {
        "model": "pinhole",
        "focal_px": cfg.camera.focal_px,
        "principal_point": [cfg.camera.width / 2, cfg.camera.height / 2],
        "mount_height_m": cfg.camera.mount_height_m,
    }
    generator = {
        "name": "nemo_lab.synthetic",
        **{k: v for k, v in asdict(cfg).items() if k != "camera"},
    }
    return write_dataset(out, recordings, camera=camera, generator=generator)
