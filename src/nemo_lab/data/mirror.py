"""Left-right mirror images of training windows (``data.mirror``): augmentation for small data.

A window seen in a mirror is a window of the same world driven with left and right exchanged:
each box reflected about the image's vertical centre line, its flow grid's columns reversed and
their horizontal component negated, the ego's turn reversed (IMU: yaw rate; ORB: yaw change and
sideways translation); speeds, heights and times unchanged. The reflection is about the image
centre, so it assumes the camera's principal point near it (KITTI's left colour camera: 609.6
of 1242 px). Only training batches are mirrored: every fit on the training split (normalisers,
ridge) and every evaluation sees the windows as recorded.

Which windows an epoch sees mirrored depends only on (seed, epoch): a resumed run sees the same
batches. The windows of one scene (the agents of one frame, one ego past) are mirrored alike.
"""

from __future__ import annotations

import torch
from torch.utils.data import Dataset

from nemo_lab.core.seeding import seed_for
from nemo_lab.data.batch import Batch
from nemo_lab.data.recording import FLOW_GRID

# Each odometry feature's sign in the mirror (recording.py: IMU speed, yaw rate; ORB yaw
# change, x right, z forward).
ODOMETRY_SIGNS = {"imu": (1.0, -1.0), "orb": (-1.0, -1.0, 1.0)}


def mirrored(batch: Batch, rows: torch.Tensor, image_width: float, source: str | None) -> Batch:
    """``batch`` with the windows where ``rows`` (bool, (B,)) is set seen in a mirror;
    ``source``: the odometry of its ego fields (imu | orb; None: it has none)."""

    def pick(field: torch.Tensor | None, reflected) -> torch.Tensor | None:
        if field is None:
            return None
        where = rows.view(-1, *[1] * (field.dim() - 1))
        return torch.where(where, reflected(field), field)

    def boxes(b: torch.Tensor) -> torch.Tensor:
        x1, y1, x2, y2 = b.unbind(-1)
        return torch.stack([image_width - x2, y1, image_width - x1, y2], -1)

    def flow(f: torch.Tensor) -> torch.Tensor:
        n, t, features = f.shape
        cells = f.reshape(n, t, FLOW_GRID, FLOW_GRID, 2).flip(3)  # [row, column, (x, y)]
        return (cells * cells.new_tensor([-1.0, 1.0])).reshape(n, t, features)

    signs = None
    if batch.ego_past is not None:
        if source not in ODOMETRY_SIGNS:
            raise ValueError(f"mirrored ego fields need odometry imu or orb, got {source!r}")
        signs = batch.ego_past.new_tensor(ODOMETRY_SIGNS[source])
    ego = lambda e: e * signs  # noqa: E731
    return Batch(
        ego_past=pick(batch.ego_past, ego),
        ego_future=pick(batch.ego_future, ego),
        box_past=pick(batch.box_past, boxes),
        box_future=pick(batch.box_future, boxes),
        flow_past=pick(batch.flow_past, flow),
        video=batch.video,
        scene=batch.scene,
    )


class MirrorDraw:
    """Which of ``size`` training windows an epoch sees mirrored: each scene (``spans``, its
    [start, end) rows) with ``probability``, drawn from (seed, epoch) alone. ``offsets``: the
    amount to add to each window's index, 0 or ``size`` (``MirroredWindows``'s indices)."""

    def __init__(self, spans: list[tuple[int, int]], probability: float, seed: int):
        lengths = torch.tensor([end - start for start, end in spans], dtype=torch.long)
        self.scenes = len(spans)
        self.scene_of = torch.repeat_interleave(torch.arange(self.scenes), lengths)
        self.size = len(self.scene_of)
        self.probability, self.seed = probability, seed

    def offsets(self, epoch: int) -> torch.Tensor:
        generator = torch.Generator().manual_seed(seed_for(self.seed, "mirror", epoch))
        scenes = torch.rand(self.scenes, generator=generator)
        return (scenes < self.probability).long()[self.scene_of] * self.size


class MirroredWindows(Dataset):
    """The training windows and their mirror images: index i < N is window i as recorded,
    N + i its mirror (a sampler with a ``MirrorDraw`` picks one of the two)."""

    def __init__(self, windows: Batch, image_width: float, source: str | None):
        self.windows, self.image_width, self.source = windows, image_width, source

    def __len__(self) -> int:
        return 2 * len(self.windows)

    def __getitem__(self, index: int) -> Batch:
        return self.__getitems__([index])

    def __getitems__(self, indices: list[int]) -> Batch:
        index = torch.as_tensor(indices, dtype=torch.long)
        size = len(self.windows)
        batch = self.windows.select(index % size)
        return mirrored(batch, index >= size, self.image_width, self.source)
