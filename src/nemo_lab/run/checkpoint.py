"""Rebuild a trained row's models from its checkpoint and run folder (for predict and export)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.errors import DataError
from nemo_lab.lit.box_task import BoxTask
from nemo_lab.models.build import make_box, make_ego
from nemo_lab.run.train import make_box_task


@dataclass
class Trained:
    cfg: DictConfig
    task: BoxTask
    image_size: tuple[int, int]  # the image geometry the models were trained in

    @property
    def uses_flow(self) -> bool:
        return bool(self.task.box.flow_dim)


def _part(state: dict[str, torch.Tensor], prefix: str) -> dict[str, torch.Tensor]:
    return {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}


def load_trained(ckpt: str | Path) -> Trained:
    """A ``BoxTask`` (box stream and, when the row has one, its ego stream) from a checkpoint
    ``RUN/checkpoints/<joint|box>/*.ckpt``; sizes and uncertainty come from ``RUN/.hydra``."""
    ckpt = Path(ckpt)
    if not ckpt.is_file():
        raise DataError(
            str(ckpt),
            "ckpt",
            "no such checkpoint file",
            "RUN/checkpoints/joint/best-*.ckpt (or .../box/ for rows without ego)",
        )
    config_path = ckpt.parents[2] / ".hydra" / "config.yaml"
    if not config_path.is_file():
        raise DataError(str(config_path), "config", "missing", "the run folder of the checkpoint")
    cfg = OmegaConf.load(config_path)
    state = torch.load(ckpt, map_location="cpu", weights_only=True)["state_dict"]
    box_state, ego_state = _part(state, "box."), _part(state, "ego.")
    if not box_state:
        raise DataError(
            str(ckpt), "state_dict", "holds no box stream", "a Table II row's checkpoint"
        )
    scale = box_state["image_scale"]
    image_size = (int(scale[0]), int(scale[1]))
    ego = None
    if ego_state:
        ego = make_ego(cfg)
        ego.load_state_dict(ego_state)
    flow_dim = box_state["flow_norm.mean"].shape[0] if "flow_norm.mean" in box_state else 0
    box = make_box(cfg, image_size, flow_dim, ego.dim if ego is not None else 0)
    box.load_state_dict(box_state)
    task = make_box_task(cfg, box, ego)
    return Trained(cfg, task.eval(), image_size)
