"""Box and path geometry, one home for each conversion (numpy and torch alike)."""

from __future__ import annotations

from typing import TypeVar

import numpy as np
import torch

ArrayT = TypeVar("ArrayT", np.ndarray, torch.Tensor)


def _stack(parts: list, like: ArrayT) -> ArrayT:
    if isinstance(like, torch.Tensor):
        return torch.stack(parts, dim=-1)
    return np.stack(parts, axis=-1)


def xyxy_to_cxcywh(boxes: ArrayT) -> ArrayT:
    """(..., 4) corners -> (..., 4) centre x, centre y, width, height."""
    x1, y1, x2, y2 = boxes[..., 0], boxes[..., 1], boxes[..., 2], boxes[..., 3]
    return _stack([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1], boxes)


def cxcywh_to_xyxy(boxes: ArrayT) -> ArrayT:
    """(..., 4) centre x, centre y, width, height -> (..., 4) corners."""
    cx, cy, w, h = boxes[..., 0], boxes[..., 1], boxes[..., 2], boxes[..., 3]
    return _stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], boxes)


def box_iou(a: ArrayT, b: ArrayT) -> ArrayT:
    """IoU of matching boxes (..., 4) xyxy on continuous coordinates; 0 where a box is empty."""
    if isinstance(a, torch.Tensor):
        maximum, minimum, clip = torch.maximum, torch.minimum, torch.clamp
    else:
        maximum, minimum, clip = np.maximum, np.minimum, np.clip
    iw = clip(minimum(a[..., 2], b[..., 2]) - maximum(a[..., 0], b[..., 0]), 0, None)
    ih = clip(minimum(a[..., 3], b[..., 3]) - maximum(a[..., 1], b[..., 1]), 0, None)
    inter = iw * ih
    area_a = clip(a[..., 2] - a[..., 0], 0, None) * clip(a[..., 3] - a[..., 1], 0, None)
    area_b = clip(b[..., 2] - b[..., 0], 0, None) * clip(b[..., 3] - b[..., 1], 0, None)
    union = area_a + area_b - inter
    return inter / clip(union, 1e-12, None)


def wrap_angle(angle: np.ndarray) -> np.ndarray:
    """Angles (radians) wrapped into [-pi, pi)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def path_from_speed_yaw_rate(speed: ArrayT, yaw_rate: ArrayT, dt: float) -> ArrayT:
    """The paper's Eq. 7: the planar path (..., T, 2) in metres from (..., T) speed and yaw rate.

    Step i moves ``speed_i * dt`` along the heading accumulated up to step i-1, then the heading
    turns by ``yaw_rate_i * dt``. The path starts at the origin, heading along +x (x forward,
    y left, right handed), at the last observed frame.
    """
    if isinstance(speed, torch.Tensor):
        turned = torch.cumsum(yaw_rate * dt, dim=-1)
        heading = torch.cat([torch.zeros_like(turned[..., :1]), turned[..., :-1]], dim=-1)
        step = speed * dt
        return torch.cumsum(
            torch.stack([step * torch.cos(heading), step * torch.sin(heading)], dim=-1), dim=-2
        )
    turned = np.cumsum(yaw_rate * dt, axis=-1)
    heading = np.concatenate([np.zeros_like(turned[..., :1]), turned[..., :-1]], axis=-1)
    step = speed * dt
    return np.cumsum(np.stack([step * np.cos(heading), step * np.sin(heading)], axis=-1), axis=-2)
