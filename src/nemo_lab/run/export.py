"""``python -m nemo_lab.run.export ckpt=RUN/checkpoints/joint/best-*.ckpt out=forecaster.pt``

A TorchScript forecaster of a trained Table II row in deterministic mode (dropout off, each
step's mean fed back: the mean forecast), traced with ``torch.jit.trace``:
``forecaster(box_past (B, t_obs, 4) xyxy px, flow_past (B, t_obs, 50), ego_past (B, t_obs, 2))
-> (B, t_pred, 4)`` centre x, centre y, width, height in pixels of the training images.
Load it with ``torch.jit.load`` (no nemo_lab needed).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import torch
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException
from torch import nn

from nemo_lab.core.errors import DataError
from nemo_lab.models.ego import EgoMotionNet
from nemo_lab.models.fol import FOLNet
from nemo_lab.run.checkpoint import load_trained


class MeanForecaster(nn.Module):
    """The deterministic forecast of a row: ego mean prior -> box mean forecast."""

    def __init__(self, box: FOLNet, ego: EgoMotionNet | None):
        super().__init__()
        self.box, self.ego = box, ego
        for model in (box, ego):
            if model is not None:
                model.dropout.mc = False
        self.eval()

    def forward(
        self, box_past: torch.Tensor, flow_past: torch.Tensor, ego_past: torch.Tensor
    ) -> torch.Tensor:
        prior = None if self.ego is None else self.ego(ego_past).values
        flow = flow_past if self.box.flow_dim else None
        out = self.box(box_past, flow, prior)
        return self.box.forecast(out, box_past, stochastic=False).values[:, 0]


def example_inputs(t_obs: int, batch: int = 4) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    corner = torch.rand(batch, 1, 2, generator=g) * 800 + 100
    steps = torch.arange(t_obs, dtype=torch.float32)[None, :, None]
    x1y1 = corner + steps * torch.randn(batch, 1, 2, generator=g)
    boxes = torch.cat([x1y1, x1y1 + 60], -1)
    return (
        boxes,
        torch.randn(batch, t_obs, 50, generator=g),
        torch.randn(batch, t_obs, 2, generator=g),
    )


def export(ckpt: str | Path, out: str | Path) -> Path:
    trained = load_trained(ckpt)
    model = MeanForecaster(trained.task.box, trained.task.ego)
    inputs = example_inputs(int(trained.cfg.data.t_obs))
    with torch.no_grad():
        traced = torch.jit.trace(model, inputs, check_trace=True)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    traced.save(str(out))
    return out


@dataclass
class ExportConfig:
    ckpt: str
    out: str = "forecaster.pt"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print(__doc__)
        return 0
    try:
        cfg = OmegaConf.to_object(
            OmegaConf.merge(OmegaConf.structured(ExportConfig), OmegaConf.from_dotlist(argv))
        )
        path = export(cfg.ckpt, cfg.out)
    except OmegaConfBaseException as err:
        print(f"bad arguments: {err}", file=sys.stderr)
        return 2
    except DataError as err:
        print(f"cannot export: {err}", file=sys.stderr)
        return 1
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
