"""The one batch type every data module yields and every task reads (physical units).

Windows of ``t_obs`` observed and ``t_pred`` future frames; a field a row does not use is None:
- ``ego_past`` (B, t_obs, D), ``ego_future`` (B, t_pred, D): D = 2 (IMU: speed m/s, yaw rate
  rad/s) or 3 (ORB: yaw change, unit x, z);
- ``box_past`` (B, t_obs, 4), ``box_future`` (B, t_pred, 4): x1 y1 x2 y2 in pixels;
- ``flow_past`` (B, t_obs, 2 x 5 x 5): ROI-pooled flow (x, y of each grid cell), px/frame,
  when the data has flow;
- ``video`` (B,): index of the window's recording (per-sequence breakdowns);
- ``scene`` (B,): the window's scene, its video and last observed frame: the agents of one
  scene share one ego past, so one set of ego futures (box windows).
Models normalise with statistics fitted on the training split; nothing else rescales.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import torch


@dataclass
class Batch:
    ego_past: torch.Tensor | None = None
    ego_future: torch.Tensor | None = None
    box_past: torch.Tensor | None = None
    box_future: torch.Tensor | None = None
    flow_past: torch.Tensor | None = None
    video: torch.Tensor | None = None
    scene: torch.Tensor | None = None

    def _present(self) -> dict[str, torch.Tensor]:
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        return {k: v for k, v in values.items() if v is not None}

    def __len__(self) -> int:
        return next(iter(self._present().values())).shape[0]

    def select(self, index: torch.Tensor) -> Batch:
        """The windows at ``index`` (one ``index_select`` per present field)."""
        return Batch(**{k: v.index_select(0, index) for k, v in self._present().items()})

    def check(self) -> None:
        lengths = {k: v.shape[0] for k, v in self._present().items()}
        if not lengths or len(set(lengths.values())) != 1:
            raise ValueError(f"batch fields disagree in length (or none is set): {lengths}")
