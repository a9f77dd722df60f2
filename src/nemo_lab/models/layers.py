"""Small building blocks the two streams share."""

from __future__ import annotations

import logging

import torch
from torch import nn

log = logging.getLogger(__name__)
NO_SPREAD = 1e-6  # a feature's training spread at most this is none: the feature was constant


def constant_features(spread: torch.Tensor, what: str) -> torch.Tensor:
    """Which features (``spread``: each one's over the training split) were constant there;
    the fit says so, naming ``what`` and their indices."""
    constant = spread <= NO_SPREAD
    if constant.any():
        log.warning(
            "%s: feature(s) %s constant over the training split",
            what,
            constant.nonzero().flatten().tolist(),
        )
    return constant


class Standardizer(nn.Module):
    """Per-feature ``(x - mean) / std`` with statistics fitted on the training split.

    The statistics are buffers, so they travel with the checkpoint. A feature constant over
    the training split (``std`` clamped to ``NO_SPREAD``, the fit warns, naming ``what``) is
    read unscaled (``input_scale`` 1: a test value that does vary is not multiplied by 1e6),
    while ``inverse`` keeps the clamped spread, so a forecast of it stays the training constant.
    """

    def __init__(self, dim: int, what: str = "features"):
        super().__init__()
        self.what = what
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    def fit(self, samples: torch.Tensor, center: bool = True) -> Standardizer:
        flat = samples.reshape(-1, samples.shape[-1]).double()
        self.mean.copy_(flat.mean(0).float() if center else torch.zeros_like(self.mean))
        std = flat.std(0).float() if center else flat.pow(2).mean(0).sqrt().float()
        constant_features(std, self.what)
        self.std.copy_(std.clamp_min(NO_SPREAD))
        return self

    @property
    def input_scale(self) -> torch.Tensor:
        """What ``forward`` divides by: ``std``, or 1 for a feature constant in training."""
        return torch.where(self.std > NO_SPREAD, self.std, torch.ones_like(self.std))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.input_scale

    def inverse(self, z: torch.Tensor) -> torch.Tensor:
        return z * self.std + self.mean


class ModeDropout(nn.Module):
    """Dropout with one mask per trajectory, reused at every decoder step.

    A mode is one dropout mask: the same units stay dropped for all future steps of a sampled
    trajectory (Gal's variational dropout). Active while training, and at inference too when
    ``mc`` (the epistemic rows, MC dropout); otherwise the identity. ``masks`` (inference; None:
    one per mode): the K modes of an agent share that many masks, mode k mask k mod N, so
    Eq. 4's mixture has N components and the K modes are draws from it (set by the task, not
    stored with the net).
    """

    def __init__(self, p: float, mc: bool):
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise ValueError(f"dropout probability must be in [0, 1), got {p}")
        self.p = p
        self.mc = mc
        self.masks: int | None = None

    @property
    def active(self) -> bool:
        return self.p > 0 and (self.training or self.mc)

    def mask(self, like: torch.Tensor, modes: int = 1) -> torch.Tensor | None:
        """A mask for each row of ``like`` (N, H), its rows agent-major with ``modes`` modes
        each; None when inactive."""
        if not self.active:
            return None
        if self.training or self.masks is None or self.masks >= modes:
            keep = torch.rand_like(like) >= self.p
        else:
            shape = (like.shape[0] // modes, self.masks, like.shape[1])
            drawn = torch.rand(shape, dtype=like.dtype, device=like.device) >= self.p
            of_mode = torch.arange(modes, device=like.device) % self.masks
            keep = drawn[:, of_mode].reshape(like.shape)
        return keep.to(like.dtype) / (1.0 - self.p)

    def forward(self, x: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        return x if mask is None else x * mask


def embedding(in_dim: int, out_dim: int, bias: bool = True) -> nn.Sequential:
    """The MLP that turns an input vector into a GRU input (``bias=False``: zero in, zero out)."""
    return nn.Sequential(nn.Linear(in_dim, out_dim, bias=bias), nn.ReLU())


class PartlyBiasedLinear(nn.Linear):
    """A linear layer whose bias is fixed at zero on the outputs ``unbiased`` marks, so those
    outputs vanish when the input does (a Gaussian head's means), while the others (its
    spreads) keep a bias."""

    def __init__(self, in_dim: int, out_dim: int, unbiased: torch.Tensor):
        super().__init__(in_dim, out_dim)
        if unbiased.shape != (out_dim,):
            raise ValueError(f"unbiased needs shape ({out_dim},), got {tuple(unbiased.shape)}")
        self.register_buffer("bias_mask", (~unbiased).to(torch.float32))
        with torch.no_grad():
            self.bias.mul_(self.bias_mask)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return nn.functional.linear(x, self.weight, self.bias * self.bias_mask)
