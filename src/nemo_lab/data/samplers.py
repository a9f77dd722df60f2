"""Samplers of the window sets: a fresh shuffle each epoch (of windows, or of whole scenes),
and evaluation batches of whole scenes; each depends on (seed, epoch) alone and splits the
work over DDP processes."""

from __future__ import annotations

import itertools

import torch
from torch.utils.data import Sampler

from nemo_lab.core.seeding import seed_for
from nemo_lab.data.mirror import MirrorDraw


def rank_and_world() -> tuple[int, int]:
    """This process's rank and the number of processes (0, 1 outside DDP)."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


class EpochShuffle(Sampler[int]):
    """A fresh permutation every epoch that depends only on (seed, epoch).

    Lightning calls ``set_epoch`` before each epoch, so a run resumed from a checkpoint sees
    exactly the batches the uninterrupted run saw. Under DDP each process takes every
    world-th index of the permutation, cut to equal length (every process steps alike).
    ``mirror``: each index becomes its window's or its mirror image's (``MirroredWindows``).
    """

    def __init__(self, size: int, seed: int, mirror: MirrorDraw | None = None):
        self.size, self.seed, self.epoch = size, seed, 0
        self.mirror = mirror

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def order(self) -> torch.Tensor:
        """This epoch's permutation of all ``size`` indices (every process's the same)."""
        generator = torch.Generator().manual_seed(seed_for(self.seed, "shuffle", self.epoch))
        return torch.randperm(self.size, generator=generator)

    def __len__(self) -> int:
        return self.size // rank_and_world()[1]

    def __iter__(self):
        rank, world = rank_and_world()
        order = self.order()[rank::world][: len(self)]
        if self.mirror is not None:
            order = order + self.mirror.offsets(self.epoch)[order]
        return iter(order.tolist())


def scene_spans(size: int, scene: torch.Tensor | None) -> list[tuple[int, int]]:
    """The [start, end) rows of each scene (``scene``: the windows of a scene contiguous, as
    ``cut_box_windows`` orders them; None: every window its own scene)."""
    if scene is None or size == 0:
        return [(i, i + 1) for i in range(size)]
    change = torch.nonzero(scene[1:] != scene[:-1]).flatten() + 1
    starts = [0, *change.tolist(), size]
    return list(itertools.pairwise(starts))


def pack_scenes(spans: list[tuple[int, int]], batch_size: int) -> list[list[int]]:
    """Batches of up to ``batch_size`` rows, the scenes ``spans`` in the order given, each batch
    ending at a scene's end where one fits (a scene larger than a batch is split)."""
    batches: list[list[int]] = []
    current: list[int] = []
    for start, end in spans:
        if current and len(current) + end - start > batch_size:
            batches.append(current)
            current = []
        for first in range(start, end, batch_size):
            part = list(range(first, min(first + batch_size, end)))
            if current and len(current) + len(part) > batch_size:
                batches.append(current)
                current = []
            current += part
    return [*batches, current] if current else batches


class SceneBatches(Sampler[list[int]]):
    """Evaluation batches of whole scenes, in order, batches of up to ``batch_size`` windows
    that end at a scene's end where one fits: the agents of one frame are forecast together,
    conditioned on one set of ego futures. ``sharded`` (Lightning's loops, whose metrics sync
    over the processes): under DDP each process takes every world-th scene (``scene_spans``),
    so every window is seen exactly once over all processes (no padding: summed metric states
    equal the single-process result); not sharded, every process sees every window (a pass
    outside Lightning, such as calibration, then fits the same on each)."""

    def __init__(
        self, size: int, batch_size: int, scene: torch.Tensor | None = None, sharded: bool = True
    ):
        if batch_size < 1:
            raise ValueError(f"batch_size must be at least 1, got {batch_size}")
        self.batch_size = batch_size  # the most windows of a batch
        self.spans = scene_spans(size, scene)
        self.sharded = sharded

    def _batches(self) -> list[list[int]]:
        rank, world = rank_and_world() if self.sharded else (0, 1)
        return pack_scenes(self.spans[rank::world], self.batch_size)

    def __len__(self) -> int:
        return len(self._batches())

    def __iter__(self):
        return iter(self._batches())


class ShuffledSceneBatches(SceneBatches):
    """Training batches of whole scenes (``data.train_batches=scenes``): the scenes in a fresh
    order each epoch, packed into batches of up to ``batch_size`` windows, so the joint stage
    decodes the ego stream once for all agents of a frame. The order is an ``EpochShuffle`` of
    the scenes (``sampler``: Lightning sets its epoch, so a resumed run sees the same batches);
    under DDP each process takes every world-th batch, cut to equal count. ``mirror``: as
    ``EpochShuffle``'s."""

    def __init__(
        self,
        size: int,
        batch_size: int,
        scene: torch.Tensor | None,
        seed: int,
        mirror: MirrorDraw | None = None,
    ):
        super().__init__(size, batch_size, scene)
        self.sampler = EpochShuffle(len(self.spans), seed)
        self.mirror = mirror

    def _batches(self) -> list[list[int]]:
        rank, world = rank_and_world()
        spans = [self.spans[i] for i in self.sampler.order().tolist()]
        batches = pack_scenes(spans, self.batch_size)
        batches = batches[rank::world][: len(batches) // world]
        if self.mirror is None:
            return batches
        offsets = self.mirror.offsets(self.sampler.epoch).tolist()
        return [[i + offsets[i] for i in batch] for batch in batches]
