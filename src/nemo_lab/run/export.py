"""``nemo-lab export ckpt=RUN out=forecaster.pt [format=torchscript|onnx]``

The deterministic forecast of a trained Table II row (dropout off, each step's mean fed back)
for use without nemo_lab: ``forecaster(box_past (B, t_obs, 4), flow_past (B, t_obs, 2 x 5 x 5),
ego_past (B, t_obs, 2), or 3 for a row reading ORB odometry) -> (B, t_pred, 4)``, boxes x1 y1 x2
y2 in pixels of the training images in and out (one convention). The TorchScript module refuses
inputs of the wrong shape with a message; the ONNX graph declares its shapes (batch dynamic),
which runtimes check.
"""

from __future__ import annotations

import warnings
import zipfile
from pathlib import Path
from typing import Any

import torch
from torch import nn

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import atomic_write, read_bytes_prefix
from nemo_lab.core.geometry import cxcywh_to_xyxy
from nemo_lab.core.outputs import replaceable_file
from nemo_lab.data.recording import FLOW_GRID
from nemo_lab.lit.box_task import BoxTask
from nemo_lab.models.nemo import forecast_boxes
from nemo_lab.run.checkpoint import final_checkpoint, load_task

FORMATS = ("torchscript", "onnx")
FLOW_SIZE = 2 * FLOW_GRID * FLOW_GRID  # ROI-pooled flow: x and y of each grid cell
EXPORT_CODE = "/code/__torch__/nemo_lab/run/export"  # in every TorchScript archive we write
# What ego_past holds a step, by the odometry the row reads (a row without an ego prior: IMU's
# width, its values unread).
EGO_INPUTS = {
    "imu": (2, "speed m/s, yaw rate rad/s"),
    "orb": (3, "ORB odometry: yaw change rad, unit translation x, z in the previous camera frame"),
}


def _mean_of(ego: nn.Module) -> nn.Module:
    """An ego stream in its deterministic mode: a network's mean path (MC dropout off); a fitted
    one is deterministic already."""
    return ego.eval_mean() if ego.kind == "network" else ego.eval()


class MeanForecaster(nn.Module):
    """The deterministic forecast of a row: ego mean prior -> box mean forecast, xyxy px."""

    def __init__(self, box: nn.Module, ego: nn.Module | None, ego_width: int):
        super().__init__()
        self.box, self.ego = box.eval_mean(), None if ego is None else _mean_of(ego)
        self.ego_width = ego_width  # numbers a step of ego_past holds (EGO_INPUTS)
        self.eval()

    def forward(
        self, box_past: torch.Tensor, flow_past: torch.Tensor, ego_past: torch.Tensor
    ) -> torch.Tensor:
        flow = flow_past if self.box.flow_dim else None
        forecast = forecast_boxes(self.box, self.ego, box_past, flow, ego_past, 1, False, False)
        return cxcywh_to_xyxy(forecast.means[:, 0])


class _ShapeChecked(nn.Module):
    """Checks input shapes (a TorchScript module raises with a message), then forecasts."""

    def __init__(self, core: nn.Module, t_obs: int, ego_width: int):
        super().__init__()
        self.core = core
        self.t_obs = t_obs
        self.flow_size = FLOW_SIZE
        self.ego_width = ego_width

    def _check(self, name: str, value: torch.Tensor, width: int, batch: int) -> None:
        shape = "(B, " + str(self.t_obs) + ", " + str(width) + ")"
        if value.dim() != 3 or value.size(1) != self.t_obs or value.size(2) != width:
            raise ValueError(name + " must be " + shape + ", got " + str(value.shape))
        if value.size(0) != batch:
            raise ValueError(name + " must have the batch size of box_past")

    def forward(
        self, box_past: torch.Tensor, flow_past: torch.Tensor, ego_past: torch.Tensor
    ) -> torch.Tensor:
        batch = box_past.size(0)
        self._check("box_past", box_past, 4, batch)
        self._check("flow_past", flow_past, self.flow_size, batch)
        self._check("ego_past", ego_past, self.ego_width, batch)
        return self.core(box_past, flow_past, ego_past)


def example_inputs(
    t_obs: int, batch: int = 4, ego_width: int = 2
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    corner = torch.rand(batch, 1, 2, generator=g) * 800 + 100
    steps = torch.arange(t_obs, dtype=torch.float32)[None, :, None]
    x1y1 = corner + steps * torch.randn(batch, 1, 2, generator=g)
    boxes = torch.cat([x1y1, x1y1 + 60], -1)
    flow = torch.randn(batch, t_obs, FLOW_SIZE, generator=g)
    return boxes, flow, torch.randn(batch, t_obs, ego_width, generator=g).abs()


def _ego_input(task: BoxTask, meta: dict[str, Any]) -> tuple[int, str]:
    """``EGO_INPUTS`` of the odometry the row's ego stream reads (none: IMU's, unread)."""
    return EGO_INPUTS[meta["odometry"] if task.ego is not None else "imu"]


def forecaster(ckpt: str | Path) -> tuple[MeanForecaster, int]:
    task, meta = load_task(ckpt)
    if not isinstance(task, BoxTask) or not task.learned:
        raise DataError(str(ckpt), "ckpt", "not a learned Table II row", "an RNN box row")
    return MeanForecaster(task.box, task.ego, _ego_input(task, meta)[0]), int(meta["t_obs"])


def export(ckpt: str | Path, out: str | Path, format: str = "torchscript") -> Path:
    """Write the row's mean forecaster; returns the path. ``out`` appears whole or not at all,
    and replaces only an earlier export: never the checkpoint read (given as a file or as its
    run folder, named as such) nor any other file."""
    if format not in FORMATS:
        raise DataError(str(out), "format", f"{format!r}", " | ".join(FORMATS))
    if (format == "onnx") != (Path(out).suffix.lower() == ".onnx"):
        found, wanted = (
            ("does not end in .onnx", "an ONNX model's name, ending in .onnx")
            if format == "onnx"
            else ("ends in .onnx", "a TorchScript file's name, not .onnx (or format=onnx)")
        )
        raise DataError(str(out), "out", found, wanted)
    if Path(out).expanduser().resolve() == final_checkpoint(ckpt).resolve():
        raise DataError(str(out), "out", "is the checkpoint read", "another file")
    out = replaceable_file(out, "out", _is_export, "exported forecaster")
    model, t_obs = forecaster(ckpt)
    inputs = example_inputs(t_obs, ego_width=model.ego_width)
    out.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad(), warnings.catch_warnings():
        # The trace fixes t_obs and the branches on it; the shapes are checked at the door.
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        warnings.filterwarnings("ignore", message="Exporting a model to ONNX with a batch_size")
        if format == "torchscript":
            traced = torch.jit.trace(model, inputs, check_trace=True)
            scripted = torch.jit.script(_ShapeChecked(traced, t_obs, model.ego_width))
            atomic_write(out, lambda handle: torch.jit.save(scripted, handle))
        else:
            atomic_write(out, lambda handle: _onnx(model, t_obs, handle))
    return out


def _is_export(path: Path) -> bool:
    """An earlier export: our TorchScript archive (its code names this module) or an ONNX
    model from torch (field 1, the IR version, then producer "pytorch")."""
    try:
        head = read_bytes_prefix(path, 16)  # a regular file only (a FIFO would block)
        if head.startswith(b"\x08") and b"\x12\x07pytorch" in head:
            return True
        with zipfile.ZipFile(path) as archive:
            return any(EXPORT_CODE in n for n in archive.namelist())
    except (DataError, OSError, zipfile.BadZipFile):
        return False


def _onnx(model: MeanForecaster, t_obs: int, handle: Any) -> None:
    torch.onnx.export(  # batch 1 traced, so the GRUs' batch stays dynamic
        model,
        example_inputs(t_obs, batch=1, ego_width=model.ego_width),
        handle,
        input_names=["box_past", "flow_past", "ego_past"],
        output_names=["box_future"],
        dynamic_axes={n: {0: "batch"} for n in ("box_past", "flow_past", "ego_past", "box_future")},
        dynamo=False,
    )


def interface(ckpt: str | Path) -> str:
    """What the exported forecaster takes and gives, with this checkpoint's sizes."""
    task, meta = load_task(ckpt)
    t_obs, t_pred = int(meta["t_obs"]), int(task.box.t_pred)
    width, height = (int(v) for v in task.box.image_scale[:2])
    dt = float(meta["dt"])
    flow = "used" if task.reads_flow else "not used by this row (any values)"
    ego = "used" if task.ego is not None else "not used by this row (any values)"
    ego_width, ego_holds = _ego_input(task, meta)
    return "\n".join(
        [
            f"inputs (batch B, the last {t_obs} frames at {dt:g} s, oldest first), in the image "
            f"geometry the model was trained in, {width} x {height} px (rescale x by "
            f"{width} / your width and y by {height} / your height, flow too):",
            f"  box_past  (B, {t_obs}, 4)  x1 y1 x2 y2, px",
            f"  flow_past (B, {t_obs}, {FLOW_SIZE}) ROI-pooled optical flow of the box, px per "
            f"frame, x and y of each of {FLOW_GRID} x {FLOW_GRID} cells (x, y interleaved, row "
            f"by row): {flow}",
            f"  ego_past  (B, {t_obs}, {ego_width})  {ego_holds}: {ego}",
            f"output: box_future (B, {t_pred}, 4) x1 y1 x2 y2 px, the mean forecast of the next "
            f"{t_pred} frames (ONNX: the batch dimension is named 'batch')",
        ]
    )


def export_command(ckpt: str, out: str, format: str) -> int:
    print(f"wrote {export(ckpt, out, format)} ({format})")
    print(interface(ckpt))
    return 0
